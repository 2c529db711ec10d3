//! The Newtonian viscosity (`Config::kinematic_viscosity`) against the decay of a Taylor–Green
//! cell. In a square tank of side `L` with walls the water slides along, the depth-uniform
//! horizontal flow `u = U sin(kx) cos(kz)`, `w = −U cos(kx) sin(kz)`, `k = π/L`, is an exact
//! solution of the Navier–Stokes equations: it meets the free-slip walls exactly, its
//! nonlinear term is balanced by the pressure, and it decays as `exp(−2νk²t)`. Gravity is off,
//! so the walls bear no load and the free surface stays flat: without viscosity the same run
//! keeps 91% (DFSPH) and 94% (WCSPH) of its kinetic energy over 2 s, so what decays here is
//! the viscosity's work. Both solvers.
//!
//! The bound is the operator's own accuracy, not a tuning. At our support of two particle
//! spacings the SPH Laplacian (Monaghan 2005, `sph_core::wcsph`) of a divergence-free field
//! depends on how the particles lie: on a cubic lattice it is 0.70 times the exact one for
//! shear along a lattice axis and 1.43 times along a diagonal (a Taylor–Green cell in a
//! lattice plane), from the kernel's fourth moments; so the rate must lie within 0.70–1.43
//! times the exact one. It is fitted over the first 0.4 s, while the lattice the run starts
//! from has turned by less than 20° at the cell's centre. Later the decay slows, as the
//! vortex turns the lattice towards its axis orientation and the layers near the walls, the
//! floor and the free surface (which have no viscous term beyond the fluid) take over:
//! measured 2026-12-17 over 0.2–1.2 s, 0.76 (DFSPH) and 0.79 (WCSPH) times the exact rate,
//! against 1.07 and 1.08 over the first 0.4 s (DFSPH solves the term implicitly, WCSPH
//! applies it explicitly; 1.06 for DFSPH since its solve starts from the last step's change). With the term's factor changed, twice too strong gave 1.81 and
//! 1.82 and half as strong 0.62 and 0.64: both fall outside.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Solver, World, sample_block};

#[test]
fn a_taylor_green_cell_decays_at_the_viscous_rate_wcsph() {
    decay(Solver::Wcsph);
}

#[test]
fn a_taylor_green_cell_decays_at_the_viscous_rate_dfsph() {
    decay(Solver::Dfsph(Default::default()));
}

fn decay(solver: Solver) {
    let r = 0.005_f32;
    let (l, depth) = (0.2_f32, 0.1_f32);
    let nu = 0.00125_f32;
    let u0 = 0.05_f64;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [l, 2.0 * depth, l]));
    config.gravity = [0.0; 3];
    config.viscosity = 0.0;
    config.boundary_viscosity = 0.0;
    config.kinematic_viscosity = nu;
    config.frame_interval = Some(0.02);
    config.solver = solver;
    let k = std::f64::consts::PI / l as f64;
    let mode = |p: &Vector3<f32>| {
        let (x, z) = (k * p.x as f64, k * p.z as f64);
        (x.sin() * z.cos(), -x.cos() * z.sin())
    };
    let positions = sample_block([0.0; 3], [l, depth, l], r);
    let velocities: Vec<Vector3<f32>> = positions
        .iter()
        .map(|p| {
            let (u, w) = mode(p);
            Vector3::new((u0 * u) as f32, 0.0, (u0 * w) as f32)
        })
        .collect();
    let mut world = World::with_fluid(config, positions, velocities).expect("valid scene");
    // The mode's amplitude: the velocity field projected on the mode, over `U`.
    let amplitude = |w: &World| {
        let (mut along, mut norm) = (0.0, 0.0);
        for (p, v) in w.positions().iter().zip(w.velocities()) {
            let (u, ww) = mode(p);
            along += v.x as f64 * u + v.z as f64 * ww;
            norm += u * u + ww * ww;
        }
        along / norm / u0
    };
    let energy = |w: &World| {
        w.velocities()
            .iter()
            .map(|v| v.norm_squared() as f64)
            .sum::<f64>()
    };
    let e0 = energy(&world);
    let mut samples = vec![(0.0, amplitude(&world).ln())];
    while world.time() < 0.4 - 1e-9 {
        world.advance_frame().expect("stable run");
        samples.push((world.time(), amplitude(&world).ln()));
    }
    // Least-squares slope of ln(amplitude) over 0–0.4 s.
    let n = samples.len() as f64;
    let (st, sa) = samples
        .iter()
        .fold((0.0, 0.0), |s, p| (s.0 + p.0, s.1 + p.1));
    let (mt, ma) = (st / n, sa / n);
    let (cov, var) = samples.iter().fold((0.0, 0.0), |s, p| {
        (s.0 + (p.0 - mt) * (p.1 - ma), s.1 + (p.0 - mt).powi(2))
    });
    let rate = -cov / var;
    let exact = 2.0 * nu as f64 * k * k;
    let e1 = energy(&world);
    println!(
        "decay rate {rate:.4}/s against 2νk² = {exact:.4}/s ({:.2}×); kinetic energy {:.3} of \
         its start",
        rate / exact,
        e1 / e0
    );
    assert!(e1 < e0, "the kinetic energy grew: {e1} against {e0}");
    assert!(
        rate > 0.70 * exact && rate < 1.43 * exact,
        "decay rate {rate}/s, {:.2} times the exact {exact}/s",
        rate / exact
    );
}
