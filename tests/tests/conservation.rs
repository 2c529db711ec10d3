//! Free fluid with no gravity and no walls: the pairwise forces cancel exactly and act along
//! the line between the particles, so total linear and angular momentum are constant up to
//! round-off. Both solvers, with and without the Newtonian viscosity.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Solver, World};

/// A deterministic pseudo-random sequence in [−1, 1) (SplitMix64).
fn noise(state: &mut u64) -> f32 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 23) as f32 - 1.0
}

#[test]
fn momentum_is_conserved_without_gravity_and_walls_wcsph() {
    momentum(Solver::Wcsph, 0.0);
}

#[test]
fn momentum_is_conserved_without_gravity_and_walls_dfsph() {
    momentum(Solver::Dfsph(Default::default()), 0.0);
}

/// With a kinematic viscosity of 0.01 m²/s (its term, `Config::kinematic_viscosity`, is the
/// largest force here after the pressure). A viscous term along `v_ij` instead of `x_ij`
/// (Morris et al. 1997) conserves linear momentum but not angular: it spun a free cube rotating
/// at 1 rad/s down by 65% in one second at 0.005 m²/s.
#[test]
fn momentum_is_conserved_with_the_newtonian_viscosity_wcsph() {
    momentum(Solver::Wcsph, 0.01);
}

#[test]
fn momentum_is_conserved_with_the_newtonian_viscosity_dfsph() {
    momentum(Solver::Dfsph(Default::default()), 0.01);
}

fn momentum(solver: Solver, kinematic_viscosity: f32) {
    let r = 0.01_f32;
    let d = 2.0 * r;
    let mut config = Config::new(r, Aabb::new([-1.0; 3], [1.0; 3]));
    config.walls = false;
    config.gravity = [0.0; 3];
    config.speed_of_sound = Some(20.0);
    config.solver = solver;
    config.kinematic_viscosity = kinematic_viscosity;
    let mut seed = 7;
    let mut positions = Vec::new();
    let mut velocities = Vec::new();
    // A compressed, jittered ball of fluid with random velocities: strong pressure and
    // viscous forces in every direction.
    for i in -10..10 {
        for j in -10..10 {
            for k in -10..10 {
                let p = Vector3::new(i as f32, j as f32, k as f32) * (0.97 * d);
                if p.norm() < 9.0 * d {
                    positions.push(
                        p + Vector3::new(noise(&mut seed), noise(&mut seed), noise(&mut seed))
                            * (0.05 * d),
                    );
                    velocities.push(
                        Vector3::new(noise(&mut seed), noise(&mut seed), noise(&mut seed)) * 0.5,
                    );
                }
            }
        }
    }
    let mut world = World::with_fluid(config, positions, velocities).expect("valid");
    let m = world.particle_mass() as f64;
    let momentum = |w: &World| {
        w.velocities()
            .iter()
            .fold(Vector3::<f64>::zeros(), |p, v| p + v.cast::<f64>() * m)
    };
    let scale = |w: &World| {
        w.velocities()
            .iter()
            .map(|v| v.norm() as f64 * m)
            .sum::<f64>()
    };
    // About the origin, which the centre of mass keeps to round-off.
    let angular = |w: &World| {
        w.positions()
            .iter()
            .zip(w.velocities())
            .fold(Vector3::<f64>::zeros(), |l, (x, v)| {
                l + x.cast::<f64>().cross(&v.cast::<f64>()) * m
            })
    };
    let angular_scale = |w: &World| {
        w.positions()
            .iter()
            .zip(w.velocities())
            .map(|(x, v)| x.norm() as f64 * v.norm() as f64 * m)
            .sum::<f64>()
    };
    let p0 = momentum(&world);
    let s0 = scale(&world);
    let (l0, ls0) = (angular(&world), angular_scale(&world));
    let mut max_force = 0.0_f64;
    // 0.15 s: about 400 WCSPH steps, 30 of DFSPH's, before the ball spreads to the domain.
    while world.time() < 0.15 {
        world.step().expect("stable");
        let f = world
            .accelerations()
            .iter()
            .map(|a| a.norm() as f64)
            .fold(0.0, f64::max);
        max_force = max_force.max(f);
    }
    let drift = (momentum(&world) - p0).norm();
    let angular_drift = (angular(&world) - l0).norm();
    println!(
        "Σ m|v| = {s0:.4e}, |ΔP| = {drift:.3e}, Σ m|x||v| = {ls0:.4e}, |ΔL| = \
         {angular_drift:.3e}, max |a| = {max_force:.1}"
    );
    // The interactions are strong: a particle's acceleration reaches hundreds of m/s².
    assert!(max_force > 50.0);
    // f32 round-off: each velocity update rounds at ~6e-8 relative; some 400 steps of ~3,000
    // particles accumulate ≲ 1e-6 of Σ m|v|. A force that does not cancel pairwise drifts by
    // orders of magnitude more.
    assert!(
        drift < 1e-5 * s0,
        "momentum drifted by {:.3e} of Σ m|v|",
        drift / s0
    );
    // The same round-off bound for `Σ m x × v`, whose positions round too; WCSPH keeps it
    // (measured 5e-7 of the scale without the viscosity, 3e-8 with it). DFSPH's positions
    // move with the whole of the density solve's velocity change while only `DRIFT_KEPT`
    // (half) of it stays in the velocities (`sph_core::dfsph`), so each particle moves with a
    // velocity it does not keep, and `Σ m x × v` drifts: 2.4e-4 of the scale without the
    // viscosity, 3.3e-4 with it, and 1e-8 with all of the change kept (measured 2026-12-17).
    let angular_bound = match solver {
        Solver::Wcsph => 1e-5,
        Solver::Dfsph(_) => 1e-3,
    };
    assert!(
        angular_drift < angular_bound * ls0,
        "angular momentum drifted by {:.3e} of Σ m|x||v|",
        angular_drift / ls0
    );
}

/// An impulse an engine gives through `World::velocities_mut` becomes the fluid's motion:
/// a free ball pushed at 0.3 m/s after it was built moves its centre of mass at 0.3 m/s,
/// the internal forces cancelling, with both solvers.
#[test]
fn an_impulse_through_velocities_mut_moves_the_centre_of_mass() {
    for solver in [Solver::Wcsph, Solver::Dfsph(Default::default())] {
        let r = 0.01_f32;
        let mut config = Config::new(r, Aabb::new([-1.0; 3], [1.0; 3]));
        config.walls = false;
        config.gravity = [0.0; 3];
        config.speed_of_sound = Some(20.0);
        config.solver = solver;
        let positions: Vec<Vector3<f32>> = sph_core::sample_block([-0.1; 3], [0.1; 3], r);
        let velocities = vec![Vector3::zeros(); positions.len()];
        let mut world = World::with_fluid(config, positions, velocities).expect("valid");
        let centre = |w: &World| {
            w.positions()
                .iter()
                .fold(Vector3::<f64>::zeros(), |c, x| c + x.cast::<f64>())
                / w.positions().len() as f64
        };
        let c0 = centre(&world);
        for v in world.velocities_mut() {
            v.x += 0.3;
        }
        while world.time() < 0.1 {
            world.step().expect("stable");
        }
        let moved = (centre(&world) - c0) / world.time();
        println!("{solver:?}: centre of mass moved at {moved:?} m/s");
        assert!((moved.x - 0.3).abs() < 1e-4, "{solver:?}: {moved:?}");
        assert!(
            moved.y.abs() < 1e-4 && moved.z.abs() < 1e-4,
            "{solver:?}: {moved:?}"
        );
    }
}
