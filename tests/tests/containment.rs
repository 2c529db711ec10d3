//! A high-speed dam break: a tall column thrown at a wall loses no particle through any wall.
//! Both solvers.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Solver, World, sample_block, sample_box_surface};

#[test]
fn fast_dam_break_loses_no_particle_wcsph() {
    dam_break(Solver::Wcsph);
}

#[test]
fn fast_dam_break_loses_no_particle_dfsph() {
    dam_break(Solver::Dfsph(Default::default()));
}

fn dam_break(solver: Solver) {
    let r = 0.01_f32;
    let domain = Aabb::new([0.0; 3], [0.6, 0.6, 0.2]);
    let mut config = Config::new(r, domain);
    config.frame_interval = Some(0.02);
    config.solver = solver;
    // A 0.5 m column thrown sideways at 6 m/s, on top of its own fall: it hits the far wall
    // at about 7 m/s, runs up it and crashes back.
    let positions = sample_block([0.0; 3], [0.15, 0.5, 0.2], r);
    let velocities = vec![Vector3::new(6.0, 0.0, 0.0); positions.len()];
    let n = positions.len();
    let mut world = World::with_fluid(config, positions, velocities).expect("valid");
    let wall_gap = sph_core::rest_distance(world.kernel(), 2.0 * r) - r;
    // The closest any particle came to a wall layer, and how far the surge reached.
    let (mut closest, mut reach_x, mut reach_y) = (f32::MAX, 0.0_f32, 0.0_f32);
    while world.time() < 1.0 - 1e-9 {
        world.advance_frame().expect("no particle leaves the tank");
        assert_eq!(world.positions().len(), n);
        for x in world.positions() {
            for a in 0..3 {
                let lo = x[a] - (domain.min[a] - wall_gap);
                let hi = domain.max[a] + wall_gap - x[a];
                closest = closest.min(lo).min(hi);
            }
            reach_x = reach_x.max(x.x);
            reach_y = reach_y.max(x.y);
        }
    }
    println!("closest to a wall layer {closest:.5} m, surge to x = {reach_x:.3}, y = {reach_y:.3}");
    // The column hits the far wall (0.6 m) and runs up it past its own height (0.5 m)...
    assert!(
        reach_x > 0.55 && reach_y > 0.5,
        "the surge: x {reach_x}, y {reach_y}"
    );
    // ...and no particle comes within a radius of a wall layer's centres (measured: 1.5r
    // with either solver, against a rest distance of 2.2r), which the step's own check, a
    // particle past the layer, would let through.
    assert!(closest > r, "a particle {closest} m from a wall layer");
}

/// A lone particle dropped onto a table standing out of a pool at rest, with DFSPH: its
/// compression on landing hardly moves the pool's mean density error, so a solve held to
/// the mean alone never started and let it sink into the table until it was compressed by
/// 30% (scene 3 at its default size failed so at 3.99 s, a particle falling onto a floating
/// cylinder). The solve's bound on the largest error (`sph_core::dfsph::WORST_DENSITY_ERROR`,
/// 1%) holds it on the table top, no denser than the bound and the next step's flow allow.
#[test]
fn a_lone_drop_lands_on_a_table_beside_a_pool_dfsph() {
    let r = 0.005_f32;
    let domain = Aabb::new([0.0; 3], [0.3, 0.5, 0.3]);
    let mut config = Config::new(r, domain);
    config.solver = Solver::Dfsph(Default::default());
    let mut positions = sample_block([0.0; 3], [0.3, 0.06, 0.3], r);
    let (lo, hi) = ([0.1, 0.0, 0.1], [0.2, 0.1, 0.2]);
    // It lands at 2.6 m/s, 0.26 s after the pool has settled.
    let drop = Vector3::new(0.15, 0.45, 0.15);
    positions.push(drop);
    let velocities = vec![Vector3::zeros(); positions.len()];
    let mut world = World::with_fluid(config, positions, velocities).expect("valid");
    world
        .remove_fluid(|x| (0..3).all(|a| x[a] > lo[a] - 2.0 * r && x[a] < hi[a] + 2.0 * r))
        .unwrap();
    world
        .add_boundary_body(&sample_box_surface(lo, hi, 2.0 * r), true)
        .unwrap();
    let pool = world.positions().len() - 1;
    // A 30% error over this many particles is a mean below the default tolerance, 10⁻⁴.
    assert!(pool > 3_000, "the pool dilutes the drop's error: {pool}");
    let lone = |w: &World| {
        w.positions()
            .iter()
            .position(|x| x.y > 0.09)
            .expect("the drop stays on the table")
    };
    let mut lowest = f32::MAX;
    while world.time() < 0.5 {
        world.step().expect("the drop does not sink into the table");
        lowest = lowest.min(world.positions()[lone(&world)].y);
    }
    let i = lone(&world);
    let (x, rho) = (world.positions()[i], world.densities()[i]);
    println!("drop at {x:?}, lowest {lowest}, density {rho}");
    // The table's top layer is at 0.1 m, and the drop comes to rest a radius above it. Held
    // to the mean, it sank to a third of a radius from the layer and was thrown back up
    // 20 cm, to fall again.
    assert!(lowest > hi[1] + 0.5 * r, "it sank into the table: {lowest}");
    assert!(x.y < hi[1] + 2.0 * r, "it rests on the table: {x:?}");
    assert!(rho < 1.05 * 1000.0, "compressed: {rho}");
}
