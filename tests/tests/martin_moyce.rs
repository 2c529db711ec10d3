//! The collapse of a water column (Martin & Moyce 1952): the surge front against the
//! published measurements.
//!
//! J. C. Martin and W. J. Moyce, "Part IV. An experimental study of the collapse of liquid
//! columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244 (1952) 312–324,
//! Tables 2 and 6: a column `a` wide and `2a` high (`n² = 2`, `a` = 2.25 in); surge front
//! `Z = x/a` against `T = t·√(2g/a)` (the paper's `T = n·t·√(g/a)`). The Z values are the
//! half-inch marks of the tank floor, 0.5 in / 2.25 in = 0.222 apart.
//!
//! Run with the default configuration, whose wall friction (`boundary_viscosity = 0.5`)
//! stands in for the experiment's no-slip floor; with free-slip walls the simulated front
//! runs 10–19% ahead of the measurements.
//!
//! What this test is and is not. The friction is one value for every wall, so the slab's two
//! side walls, `a/2` apart, drag on the flow as the floor does, where the experiment's side
//! walls hardly did (a viscous boundary layer of `√(νt)` ≈ 0.5 mm in its 0.2 s). The default
//! friction and DFSPH's constants (`sph_core::dfsph`) were chosen with this test, so it is a
//! calibration case that guards them, not an independent validation. A probe of this set-up
//! at other depths and friction (WCSPH; 2026-12-17) put the worst error at 8.8% with 10
//! layers and `α_b` = 0.5 (this test), 18.9% with 10 layers and `α_b` = 0, 10.6% with 30
//! layers and `α_b` = 0.5 (DFSPH 10.9%) and 19.1% with 30 layers and `α_b` = 0: the thinner
//! the slab, the more of the agreement comes from the side walls. The 10% bound is the
//! agreement this calibration reaches, not a figure from the measurements' own uncertainty.

use sph_core::{Aabb, Config, Solver, World};

/// (T, Z) from Martin & Moyce 1952, Tables 2 and 6 (`n² = 2`, `a` = 2.25 in).
const MARTIN_MOYCE: [(f64, f64); 15] = [
    (0.41, 1.11),
    (0.84, 1.22),
    (1.19, 1.44),
    (1.43, 1.67),
    (1.63, 1.89),
    (1.83, 2.11),
    (1.98, 2.33),
    (2.20, 2.56),
    (2.32, 2.78),
    (2.51, 3.00),
    (2.65, 3.22),
    (2.83, 3.44),
    (2.98, 3.67),
    (3.11, 3.89),
    (3.33, 4.11),
];

#[test]
fn surge_front_follows_martin_and_moyce_wcsph() {
    surge_front(Solver::Wcsph);
}

#[test]
fn surge_front_follows_martin_and_moyce_dfsph() {
    surge_front(Solver::Dfsph(Default::default()));
}

fn surge_front(solver: Solver) {
    let a = 0.1_f32;
    let g = 9.81_f32;
    let r = a / 40.0;
    // A slab 10 particles deep stands in for the 2-D experiment; its side walls have the
    // floor's friction (see the module's note).
    let depth = 20.0 * r;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [5.0 * a, 2.2 * a, depth]));
    config.fluid.push(Aabb::new([0.0; 3], [a, 2.0 * a, depth]));
    config.gravity = [0.0, -g, 0.0];
    let time_scale = (2.0 * g as f64 / a as f64).sqrt();
    let t_end = MARTIN_MOYCE.last().unwrap().0 / time_scale;
    config.frame_interval = Some(t_end / 200.0);
    config.solver = solver;
    let mut world = World::new(config).expect("valid scene");

    let front =
        |w: &World| w.positions().iter().map(|x| x.x).fold(f32::MIN, f32::max) as f64 + r as f64;
    let mut samples = vec![(0.0, front(&world) / a as f64)];
    while world.time() < t_end - 1e-9 {
        world.advance_frame().expect("stable run");
        samples.push((world.time() * time_scale, front(&world) / a as f64));
    }

    let mut worst = 0.0_f64;
    for &(t_exp, z_exp) in &MARTIN_MOYCE {
        // Linear interpolation of the simulated front at the measured time.
        let k = samples
            .partition_point(|s| s.0 < t_exp)
            .clamp(1, samples.len() - 1);
        let (t0, z0) = samples[k - 1];
        let (t1, z1) = samples[k];
        let z_sim = z0 + (z1 - z0) * (t_exp - t0) / (t1 - t0);
        let err = (z_sim - z_exp) / z_exp;
        println!(
            "T = {t_exp:.2}: Z measured {z_exp:.2}, simulated {z_sim:.3} ({:+.1}%)",
            100.0 * err
        );
        worst = worst.max(err.abs());
    }
    assert!(
        worst <= 0.10,
        "surge front off by {:.1}% at worst",
        100.0 * worst
    );
}
