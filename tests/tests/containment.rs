//! A high-speed dam break: a tall column thrown at a wall loses no particle through any wall.
//! Both solvers.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Solver, World, sample_block};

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
    let mut peak_speed = 0.0_f32;
    while world.time() < 1.0 - 1e-9 {
        let steps = world.advance_frame().expect("no particle leaves the tank");
        peak_speed = steps.iter().map(|s| s.v_max).fold(peak_speed, f32::max);
        assert_eq!(world.positions().len(), n);
        for x in world.positions() {
            for a in 0..3 {
                assert!(
                    x[a] >= domain.min[a] - wall_gap && x[a] <= domain.max[a] + wall_gap,
                    "particle through a wall at {x:?}, t = {}",
                    world.time()
                );
            }
        }
    }
    assert!(peak_speed > 6.0, "the column was fast: {peak_speed} m/s");
}
