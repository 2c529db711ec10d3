//! The first sloshing mode of a rectangular tank against linear water-wave theory: a
//! standing wave of length `2L` in water of depth `H` has `ω² = g·k·tanh(k·H)`, `k = π/L`
//! (Lamb, Hydrodynamics, §257). Nothing of the solvers was tuned on it (the wall friction
//! and DFSPH's constants were chosen on the Martin–Moyce surge, `martin_moyce.rs`), so it is
//! a held-out check of how the pressure solve carries a gravity wave. Both solvers.
//!
//! The theory is inviscid, with walls the water slides along, so the run is too: no artificial
//! viscosity and no wall friction. With the default `viscosity = 0.02` the same wave runs
//! 6.5% fast (both solvers, measured 2026-12-17), faster still at smaller amplitudes (13%
//! at `a = H/60`, DFSPH at `r` = 6 mm); with the default wall friction as well, 10–12% fast,
//! its first swing damped to 61% of the theory's. It is not the artificial term's form: the
//! Newtonian viscosity (`viscosity = 0`, `kinematic_viscosity` 10⁻⁴ and 10⁻³ m²/s) runs the
//! wave 6.0% and 9.1% fast with DFSPH, 6.4% and 6.3% with WCSPH, where theory moves the period
//! by far less than 1%. The README's validation table records this.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Solver, World, sample_block};

#[test]
fn first_sloshing_mode_has_the_linear_theory_period_wcsph() {
    sloshing_period(Solver::Wcsph);
}

#[test]
fn first_sloshing_mode_has_the_linear_theory_period_dfsph() {
    sloshing_period(Solver::Dfsph(Default::default()));
}

fn sloshing_period(solver: Solver) {
    // A slab 0.36 m long, filled 0.12 m deep, six particles thick; every side a whole number
    // of particle diameters, so the lattice fills the tank evenly.
    let r = 0.005_f32;
    let (l, depth, width) = (0.36_f32, 0.12_f32, 0.06_f32);
    let g = 9.81_f64;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [l, 0.3, width]));
    config.frame_interval = Some(0.005);
    config.viscosity = 0.0;
    config.boundary_viscosity = 0.0;
    config.solver = solver;
    let k = std::f64::consts::PI / l as f64;
    let h = depth as f64;
    let omega = (g * k * (k * h).tanh()).sqrt();
    let theory = 2.0 * std::f64::consts::PI / omega;
    // The mode's potential flow at the instant its surface is flat, `φ = A·cosh(k·y)·cos(k·x)`,
    // the surface at the end walls rising at `a·ω` for an amplitude `a = H/15` (k·a = 0.07,
    // so the theory's neglected terms, of order (k·a)², are below 1%).
    let a = h / 15.0;
    let amp = a * omega / (k * (k * h).sinh());
    let positions = sample_block([0.0; 3], [l, depth, width], r);
    let velocities: Vec<Vector3<f32>> = positions
        .iter()
        .map(|p| {
            let (x, y) = (p.x as f64, p.y as f64);
            Vector3::new(
                (-amp * k * (k * y).cosh() * (k * x).sin()) as f32,
                (amp * k * (k * y).sinh() * (k * x).cos()) as f32,
                0.0,
            )
        })
        .collect();
    let n = positions.len() as f64;
    let mut world = World::with_fluid(config, positions, velocities).expect("valid scene");
    // The centre of mass sloshes along x at the mode's frequency, by `2aL/(π²H)` = 4.9 mm.
    let centre = |w: &World| w.positions().iter().map(|x| x.x as f64).sum::<f64>() / n;
    let rest = centre(&world);
    let mut samples = vec![(0.0_f64, 0.0_f64)];
    while world.time() < 2.5 * theory {
        world.advance_frame().expect("stable run");
        samples.push((world.time(), centre(&world) - rest));
    }
    // The displacement's zero crossings after the start, interpolated linearly, half a
    // period apart.
    let crossings: Vec<f64> = samples
        .windows(2)
        .filter(|w| w[0].0 > 0.0 && w[0].1.signum() != w[1].1.signum())
        .map(|w| w[0].0 + (w[1].0 - w[0].0) * w[0].1 / (w[0].1 - w[1].1))
        .collect();
    let largest = samples.iter().map(|s| s.1.abs()).fold(0.0, f64::max);
    assert!(crossings.len() >= 4, "{} zero crossings", crossings.len());
    let measured =
        2.0 * (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64;
    let error = measured / theory - 1.0;
    println!(
        "period {measured:.4} s against {theory:.4} s ({:+.2}%), over {} half periods; \
         largest displacement {:.2} mm",
        100.0 * error,
        crossings.len() - 1,
        1e3 * largest
    );
    // Within 5%: the linear theory's own error is below 1% here, and SPH's at six support
    // radii of depth is a few per cent (WCSPH measured −1.6, −0.8 and −0.7% at r = 6, 5 and
    // 3 mm; DFSPH −3.2, −4.7 and −3.8%, and −3.8, −3.8 and −3.6% before its first step kept
    // none of its density correction, 2026-12-17).
    assert!(
        error.abs() < 0.05,
        "period {measured} s, theory {theory} s: {:+.1}%",
        100.0 * error
    );
    // The wave is the mode's, not noise: the first swing reaches the theory's 4.9 mm within
    // the first half period's losses.
    let expected = 2.0 * a * l as f64 / (std::f64::consts::PI.powi(2) * h);
    assert!(
        largest > 0.8 * expected && largest < 1.05 * expected,
        "largest displacement {largest} m against {expected} m"
    );
}
