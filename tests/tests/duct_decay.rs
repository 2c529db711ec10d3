//! The Newtonian boundary viscosity (`Config::boundary_kinematic_viscosity`) against the
//! exact decay of a flow in a square duct with no-slip walls. A block of water fills the
//! duct's cross-section (side `W`, its floor, lid and two side walls) over part of its length
//! and starts sliding along it at `U`, without gravity; its ends are free surfaces clear of the
//! duct's end walls. The walls brake it: `u(y, z, t) = U f(y, t) f(z, t)`, where
//! `f = Σ_{n odd} (4/nπ) sin(nπy/W) exp(−n²π²νt/W²)` is the plane channel's solution (Stokes'
//! first problem between two walls), so the block's mean velocity falls as `U F(νt/W²)²` with
//! `F(s) = Σ_{n odd} 8/(n²π²) exp(−n²π²s)`. Only the walls take momentum out: the end walls
//! are not touched and every fluid pair force cancels, so without the walls' shear the mean
//! velocity stays `U` (measured: 1.0000 after 0.3 s with `ν_b = 0`).
//!
//! Which viscosity the flow should show: SPH's Laplacian (Monaghan 2005) on the cubic
//! lattice the block starts on is 0.698 times the exact one for velocity along a lattice axis,
//! whatever the direction it varies in (computed here from the kernel, as in
//! `viscous_decay.rs`), and the flow only slides the lattice's rows along that axis. So with
//! walls that hold the fluid to them as the exact condition does, the decay is the exact one
//! at `0.698ν`. The bound on the fitted viscosity against that, 0.865–1.169, is where a
//! discrete wall leaves its no-slip plane: anywhere within 1.5 particle radii of the fluid's
//! edge on each side, a width `W ± 3r`, which scales the rate by `(1 ± 3r/W)⁻²`.
//!
//! Measured 2026-12-17 (r = 2.5 mm, `W` = 0.1 m, `ν = ν_b` = 0.002 m²/s, 0–0.3 s): 1.04
//! (WCSPH, explicit, 528 steps within `0.05·d²/ν` = 6.25·10⁻⁴ s) and 1.05 (DFSPH, whose
//! implicit solve took 32 steps of 0.01 s, 16 times that bound; 1.03 with the explicit term
//! at WCSPH's steps). With the wall particles' own velocity in place of their no-slip
//! velocity (`sph_core::wcsph`'s ghost velocities), 0.77 and 0.77; with `ν_b`'s term twice
//! too strong 1.23 and 1.22, half as strong 0.77 and 0.77: all outside (the explicit
//! term's figures). What the test checks is that the walls hold the fluid: a wall term off by
//! a factor of two either way, or without the no-slip velocity, fails it, but one 30% too
//! weak or 50% too strong moves the no-slip plane by less than the bound allows and passes
//! (measured by the review with the explicit term: 0.91 and 1.15–1.16), as a penalty that holds the fluid does not
//! hold it much better for being stronger. The term's coefficient itself is checked against
//! its formula by `sph-core`'s brute-force test of the force pass.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, CubicSpline, Solver, World, sample_block};

#[test]
fn a_block_sliding_along_a_square_duct_slows_at_the_viscous_rate_wcsph() {
    duct(Solver::Wcsph);
}

#[test]
fn a_block_sliding_along_a_square_duct_slows_at_the_viscous_rate_dfsph() {
    duct(Solver::Dfsph(Default::default()));
}

/// The plane channel's mean velocity over `U` at `s = νt/W²`.
fn channel_mean(s: f64) -> f64 {
    let pi2 = std::f64::consts::PI.powi(2);
    (0..200)
        .map(|k| {
            let n = (2 * k + 1) as f64;
            8.0 / (n * n * pi2) * (-n * n * pi2 * s).exp()
        })
        .sum()
}

/// SPH's Laplacian of `x̂ sin(ky)` over the exact `−k²x̂ sin(ky)` on a cubic lattice of
/// spacing `d` at small `k`: `2(d+2) Σ_j V (v_ij·x_ij)/(|x_ij|² + 0.01h²) ∇W_ij` with `V = d³`,
/// summed over the lattice.
fn lattice_factor(kernel: &CubicSpline, d: f64) -> f64 {
    let h = kernel.support_radius() as f64;
    let k = 1e-2 / d;
    let reach = (h / d).ceil() as i32;
    let mut sum = 0.0;
    for i in -reach..=reach {
        for j in -reach..=reach {
            for l in -reach..=reach {
                let x = Vector3::new(i as f64, j as f64, l as f64) * d;
                let r = x.norm();
                if r == 0.0 || r >= h {
                    continue;
                }
                // ∇W = W'(r) x/r, from the kernel's gradient along x.
                let grad = kernel.grad(&x.cast::<f32>(), r as f32).cast::<f64>();
                let dw = grad.dot(&x) / r;
                let v = 1.0 - (k * x.y).cos();
                sum += 10.0 * d.powi(3) * x.x * x.x * v * dw / (r * (r * r + 0.01 * h * h));
            }
        }
    }
    -sum / (k * k)
}

fn duct(solver: Solver) {
    let r = 0.0025_f32;
    let w = 0.1_f32;
    let nu = 0.002_f32;
    let u0 = 0.1_f32;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [0.4, w, w]));
    config.gravity = [0.0; 3];
    config.viscosity = 0.0;
    config.boundary_viscosity = 0.0;
    config.kinematic_viscosity = nu;
    config.boundary_kinematic_viscosity = nu;
    config.frame_interval = Some(0.02);
    config.solver = solver;
    let positions = sample_block([0.1, 0.0, 0.0], [0.3, w, w], r);
    let velocities = vec![Vector3::new(u0, 0.0, 0.0); positions.len()];
    let n = positions.len() as f64;
    let mut world = World::with_fluid(config, positions, velocities).expect("valid scene");
    let kernel = CubicSpline::new(world.config().support());
    let factor = lattice_factor(&kernel, 2.0 * r as f64);
    assert!((factor - 0.698).abs() < 0.002, "lattice factor {factor}");

    let mut samples = Vec::new();
    let mut longest = 0.0_f32;
    while world.time() < 0.3 - 1e-9 {
        let steps = world.advance_frame().expect("stable run");
        longest = steps.iter().map(|s| s.dt).fold(longest, f32::max);
        let mean = world.velocities().iter().map(|v| v.x as f64).sum::<f64>() / n;
        samples.push((world.time(), mean / u0 as f64));
    }
    // The viscosity whose exact decay fits the samples best, by golden-section search.
    let w2 = (w as f64).powi(2);
    let misfit = |nu: f64| {
        samples
            .iter()
            .map(|&(t, m)| (m - channel_mean(nu * t / w2).powi(2)).powi(2))
            .sum::<f64>()
    };
    let (mut lo, mut hi) = (0.05 * nu as f64, 5.0 * nu as f64);
    let g = (5.0_f64.sqrt() - 1.0) / 2.0;
    for _ in 0..100 {
        let (a, b) = (hi - g * (hi - lo), lo + g * (hi - lo));
        if misfit(a) < misfit(b) {
            hi = b;
        } else {
            lo = a;
        }
    }
    let fitted = 0.5 * (lo + hi);
    let expected = factor * nu as f64;
    let ratio = fitted / expected;
    let last = samples.last().expect("frames").1;
    println!(
        "fitted ν {fitted:.3e} m²/s: {ratio:.3} times the lattice's {expected:.3e} ({:.3} times \
         ν); mean velocity {last:.4} U at {:.2} s; steps up to {longest:.2e} s",
        fitted / nu as f64,
        world.time()
    );
    // WCSPH's steps obey the explicit term's bound; DFSPH's implicit solve goes past it.
    let bound = world.config().viscous_step_bound().expect("a viscosity");
    if matches!(world.config().solver, Solver::Dfsph(_)) {
        assert!(
            longest > 10.0 * bound,
            "the longest step, {longest} s, is not past the explicit bound {bound} s"
        );
    } else {
        assert!(
            longest <= bound,
            "a step of {longest} s, past the bound {bound} s"
        );
    }
    let spread = 3.0 * (r / w) as f64;
    assert!(
        ratio > (1.0 + spread).powi(-2) && ratio < (1.0 - spread).powi(-2),
        "the duct's flow decays as with ν = {fitted:.3e} m²/s, {ratio:.3} times {expected:.3e}"
    );
}
