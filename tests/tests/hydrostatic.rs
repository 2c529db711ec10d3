//! A water column at rest: after settling, pressure grows with depth as `ρ0·g·depth`, the
//! density error stays within the weakly compressible model's few percent (DFSPH's within a
//! tenth of that), and no particle leaves. Both solvers.

use sph_core::{Aabb, Config, Solver, World};

#[test]
fn column_at_rest_is_hydrostatic_wcsph() {
    column_at_rest(Solver::Wcsph, 0.02);
}

/// DFSPH's steps here are 2.8 ms, fifteen times WCSPH's.
#[test]
fn column_at_rest_is_hydrostatic_dfsph() {
    column_at_rest(Solver::Dfsph(Default::default()), 0.002);
}

fn column_at_rest(solver: Solver, density_bound: f32) {
    let r = 0.005_f32;
    let (width, height) = (0.1_f32, 0.3_f32);
    let g = 9.81_f32;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [width, 0.4, width]));
    config
        .fluid
        .push(Aabb::new([0.0; 3], [width, height, width]));
    // Extra viscosity damps the start-up sloshing; it does no work once the column is still.
    config.viscosity = 0.1;
    config.frame_interval = Some(0.05);
    config.solver = solver;
    let mut world = World::new(config).expect("valid scene");
    let n = world.positions().len();
    let rho0 = 1000.0_f32;

    // Settle for 1 s, several times the column's acoustic and sloshing periods.
    while world.time() < 1.0 - 1e-9 {
        world.advance_frame().expect("stable run");
    }
    assert_eq!(world.positions().len(), n);
    let v_max = world
        .velocities()
        .iter()
        .map(|v| v.norm())
        .fold(0.0, f32::max);
    // At rest: every particle slower than 3% of the column's wave speed √(gH) ≈ 1.7 m/s.
    assert!(
        v_max < 0.03 * (g * height).sqrt(),
        "column still moving at {v_max} m/s"
    );

    // The free surface of the settled column: `height` holds the whole mass at ρ0.
    let h = world.kernel().support_radius();
    let mut bins = vec![(0.0_f64, 0.0_f64, 0usize); 10];
    for (x, p) in world.positions().iter().zip(world.pressures()) {
        assert!(x.y > -r && x.y < height + 2.0 * r, "particle at {x:?}");
        let depth = height - x.y;
        // Skip the kernel-deficient layers at the surface, and the particles within one support
        // radius of a wall: Akinci's boundary term mirrors a particle's own pressure into the
        // wall, so it carries no pressure gradient and particles beside a side wall read an
        // equation-of-state pressure up to ~12% above hydrostatic (their neighbours share
        // the load). The particles whose support lies wholly in fluid are the column's true
        // pressure.
        let side = x.x.min(width - x.x).min(x.z).min(width - x.z);
        if depth < 1.5 * h || x.y < 1.5 * h || side < h {
            continue;
        }
        let k = ((x.y / height) * bins.len() as f32) as usize;
        bins[k].0 += depth as f64;
        bins[k].1 += p as f64;
        bins[k].2 += 1;
    }
    let bottom = rho0 as f64 * g as f64 * height as f64;
    for (depth, p, count) in bins.into_iter().filter(|b| b.2 > 0) {
        let (depth, p) = (depth / count as f64, p / count as f64);
        let expected = rho0 as f64 * g as f64 * depth;
        println!("depth {depth:.3} m: p = {p:.1} Pa, ρ0·g·depth = {expected:.1} Pa");
        // A few percent of the column's full hydrostatic range.
        assert!(
            (p - expected).abs() < 0.03 * bottom,
            "at depth {depth:.3} m: {p:.1} Pa against {expected:.1} Pa"
        );
    }

    let max_compression = world
        .densities()
        .iter()
        .map(|d| (d - rho0) / rho0)
        .fold(f32::MIN, f32::max);
    println!("max density error {:.2}%", 100.0 * max_compression);
    assert!(
        max_compression < density_bound,
        "density error {:.2}%",
        100.0 * max_compression
    );
}
