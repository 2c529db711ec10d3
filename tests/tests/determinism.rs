//! The same run on 1 and on 2 threads is bit-identical, with either solver.

use sph_core::{Aabb, Config, Solver, World};

fn run(threads: usize, solver: Solver) -> World {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let r = 0.01;
        let mut config = Config::new(r, Aabb::new([0.0; 3], [0.8, 0.4, 0.2]));
        config.fluid.push(Aabb::new([0.0; 3], [0.2, 0.3, 0.2]));
        config.sort_interval = 7;
        config.solver = solver;
        let mut world = World::new(config).unwrap();
        for _ in 0..300 {
            world.step().unwrap();
        }
        world
    })
}

#[test]
fn one_and_two_threads_give_identical_results_wcsph() {
    identical(Solver::Wcsph);
}

#[test]
fn one_and_two_threads_give_identical_results_dfsph() {
    identical(Solver::Dfsph(Default::default()));
}

fn identical(solver: Solver) {
    let a = run(1, solver);
    let b = run(2, solver);
    assert!(a.time() > 0.05, "the column is collapsing");
    assert_eq!(a.time().to_bits(), b.time().to_bits());
    let bits = |w: &World| {
        w.positions()
            .iter()
            .chain(w.velocities())
            .flat_map(|v| v.iter().map(|c| c.to_bits()).collect::<Vec<_>>())
            .chain(w.densities().iter().map(|d| d.to_bits()))
            .chain(w.pressures().map(|p| p.to_bits()))
            .collect::<Vec<u32>>()
    };
    assert_eq!(bits(&a), bits(&b));
}
