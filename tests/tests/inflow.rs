//! Fluid added between steps (an engine's emitter, `World::add_fluid`) is fluid like the rest:
//! a block released above a pool falls in, and the settled water is one hydrostatic column
//! of the two blocks' combined height, its pressure `ρ0·g·depth` within the hydrostatic
//! test's 3%. Both solvers.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Solver, World, sample_block};

#[test]
fn poured_fluid_settles_into_one_hydrostatic_column_wcsph() {
    pour(Solver::Wcsph);
}

#[test]
fn poured_fluid_settles_into_one_hydrostatic_column_dfsph() {
    pour(Solver::Dfsph(Default::default()));
}

fn pour(solver: Solver) {
    let r = 0.005_f32;
    let (width, pool, block) = (0.1_f32, 0.15_f32, 0.15_f32);
    let g = 9.81_f32;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [width, 0.45, width]));
    config.fluid.push(Aabb::new([0.0; 3], [width, pool, width]));
    // Set for the poured block's fall, not the pool's: the speed of sound stays the first.
    config.speed_of_sound = Some(10.0 * (2.0 * g * 0.4).sqrt());
    config.viscosity = 0.1;
    config.frame_interval = Some(0.05);
    config.solver = solver;
    let mut world = World::new(config).expect("valid scene");
    let first = world.positions().len();
    world.advance_frame().expect("stable");
    // The block, 5 cm above the pool's surface, as the pool was sampled.
    let (y0, y1) = (pool + 0.05, pool + 0.05 + block);
    let poured = sample_block([0.0, y0, 0.0], [width, y1, width], r);
    let added = poured.len();
    assert!(added > 1000);
    world
        .add_fluid(&poured, &vec![Vector3::zeros(); added])
        .expect("inside the domain");
    assert_eq!(world.positions().len(), first + added);
    while world.time() < 2.5 - 1e-9 {
        world.advance_frame().expect("stable run");
    }
    assert_eq!(world.positions().len(), first + added);
    let v_max = world
        .velocities()
        .iter()
        .map(|v| v.norm())
        .fold(0.0, f32::max);
    let height = (first + added) as f32 * (2.0 * r).powi(3) / (width * width);
    assert!(
        v_max < 0.03 * (g * height).sqrt(),
        "the water still moves at {v_max} m/s"
    );
    // As in the hydrostatic test: the layers whose support lies wholly in fluid.
    let h = world.kernel().support_radius();
    let (rho0, bottom) = (1000.0_f64, 1000.0 * g as f64 * height as f64);
    let mut bins = vec![(0.0_f64, 0.0_f64, 0usize); 10];
    for (x, p) in world.positions().iter().zip(world.pressures()) {
        let depth = height - x.y;
        let side = x.x.min(width - x.x).min(x.z).min(width - x.z);
        if depth < 1.5 * h || x.y < 1.5 * h || side < h {
            continue;
        }
        let k = ((x.y / height) * bins.len() as f32).min(9.0) as usize;
        bins[k].0 += depth as f64;
        bins[k].1 += p as f64;
        bins[k].2 += 1;
    }
    assert!(bins.iter().filter(|b| b.2 > 0).count() >= 6);
    for (depth, p, count) in bins.into_iter().filter(|b| b.2 > 0) {
        let (depth, p) = (depth / count as f64, p / count as f64);
        let expected = rho0 * g as f64 * depth;
        println!("depth {depth:.3} m: p = {p:.1} Pa, ρ0·g·depth = {expected:.1} Pa");
        assert!(
            (p - expected).abs() < 0.03 * bottom,
            "at depth {depth:.3} m: {p:.1} Pa against {expected:.1} Pa"
        );
    }
}
