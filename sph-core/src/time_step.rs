//! Adaptive time step (Ihmsen, Akinci, Gissler, Teschner 2010, "Boundary handling and adaptive
//! time-stepping for PCISPH"), and the cut that makes steps end on output frames.

/// The CFL step: the largest `Δt` for which no particle moves more than a fraction `λ` of a
/// particle diameter `d` per step at the signal speed `c + v_max` (Ihmsen et al. 2010's
/// advective condition, written for PCISPH with `v_max` alone, with the speed of sound added
/// as a weakly compressible fluid needs: Monaghan 1992, Becker & Teschner 2007), nor further
/// than `λ/2 · d` through acceleration alone (`Δt ≤ λ/2·√(d/a_max)`, Ihmsen et al.'s force
/// condition). Clamped to `[dt_min, dt_max]`. **\[choice\]** `d = 2r`, half the support
/// radius at the default `h = 4r`: steps twice as short as the same `λ` over `h`.
pub fn cfl_time_step(
    cfl: f32,
    diameter: f32,
    speed_of_sound: f32,
    v_max: f32,
    a_max: f32,
    dt_min: f32,
    dt_max: f32,
) -> f32 {
    let advective = cfl * diameter / (speed_of_sound + v_max);
    let force = if a_max > 0.0 {
        0.5 * cfl * (diameter / a_max).sqrt()
    } else {
        f32::INFINITY
    };
    advective.min(force).clamp(dt_min, dt_max)
}

/// Shortens `dt` so that stepping from `time` lands exactly on `frame_end`: the remaining
/// interval is split into `⌈remaining/dt⌉` equal steps, so the last step before a frame is
/// never a sliver. Returns the step and whether it ends the frame.
pub fn cut_to_frame(time: f64, dt: f32, frame_end: f64) -> (f32, bool) {
    let remaining = frame_end - time;
    if remaining <= 0.0 {
        return (dt, false);
    }
    let steps = (remaining / dt as f64 * (1.0 - 1e-9)).ceil().max(1.0);
    if steps <= 1.0 {
        (remaining as f32, true)
    } else {
        ((remaining / steps) as f32, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acoustic_condition_dominates_in_still_water() {
        // d = 0.02 m, c = 40 m/s, λ = 0.4: Δt = 0.4·0.02/40 = 2e-4 s.
        let dt = cfl_time_step(0.4, 0.02, 40.0, 0.0, 9.81, 1e-6, 1e-2);
        assert!((dt - 2e-4).abs() < 1e-9);
        // Moving at 10 m/s: 0.4·0.02/50.
        let dt = cfl_time_step(0.4, 0.02, 40.0, 10.0, 9.81, 1e-6, 1e-2);
        assert!((dt - 1.6e-4).abs() < 1e-9);
    }

    #[test]
    fn force_condition_and_clamps() {
        // a = 1e6 m/s²: 0.2·√(0.02/1e6) ≈ 2.83e-5 < acoustic 2e-4.
        let dt = cfl_time_step(0.4, 0.02, 40.0, 0.0, 1e6, 1e-6, 1e-2);
        assert!((dt - 2.828_427e-5).abs() < 1e-10);
        // a = 1e10: 0.2·√(2e-12) ≈ 2.8e-7, clamped up to 1e-6.
        assert_eq!(cfl_time_step(0.4, 0.02, 40.0, 0.0, 1e10, 1e-6, 1e-2), 1e-6);
        // a = 1e4: 0.2·√(2e-6) ≈ 2.83e-4 > acoustic 2e-4.
        let dt = cfl_time_step(0.4, 0.02, 40.0, 0.0, 1e4, 1e-6, 1e-2);
        assert!((dt - 2e-4).abs() < 1e-9);
        assert_eq!(cfl_time_step(0.4, 1.0, 1.0, 0.0, 0.0, 1e-6, 1e-2), 1e-2);
    }

    #[test]
    fn steps_land_on_frames() {
        let frame = 1.0 / 30.0;
        let mut t = 0.0_f64;
        let mut steps = 0;
        loop {
            let (dt, ends) = cut_to_frame(t, 7e-4, frame);
            steps += 1;
            if ends {
                t = frame;
                break;
            }
            t += dt as f64;
            assert!(dt <= 7e-4 && dt > 6e-4, "no sliver steps: {dt}");
        }
        // ⌈(1/30)/7e-4⌉ = 48 equal steps.
        assert_eq!(steps, 48);
        assert_eq!(t, frame);
    }
}
