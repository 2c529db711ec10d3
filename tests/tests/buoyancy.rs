//! Archimedes with two-way coupled Rapier bodies: a body of density `ρ_b < ρ0` settles with
//! the fraction `ρ_b/ρ0` of its volume below the free surface; a denser one sinks to the
//! floor.
//!
//! Tolerance: ±0.04 of the volume fraction. The free surface is found from the top particle
//! layer, which sits lower than the rest surface by the column's compression: WCSPH keeps the
//! density error near 1% (c = 10·v_max), 2.5 mm over the 0.25 m pool, 2% of the box's height
//! and 1.6% of the sphere's diameter; the body still bobs by about 1% over the averaging
//! window. Rapier's linear damping on the body shortens the settling; it vanishes at rest and
//! does not move the equilibrium.

use rapier3d::prelude::*;
use sph_core::{Aabb, Config, Solver, World};
use sph_rigid_couple::Coupling;

const R: f32 = 0.0125;
const WIDTH: f32 = 0.6;
const DEPTH: f32 = 0.25;
const RHO0: f32 = 1000.0;

struct Run {
    fluid: World,
    coupling: Coupling,
    handle: RigidBodyHandle,
}

fn pool(collider: ColliderBuilder, density: f32, start_y: f32, solver: Solver) -> Run {
    let domain = Aabb::new([0.0; 3], [WIDTH, 0.5, WIDTH]);
    let mut config = Config::new(R, domain);
    config
        .fluid
        .push(Aabb::new([0.0; 3], [WIDTH, DEPTH, WIDTH]));
    config.frame_interval = Some(0.02);
    config.solver = solver;
    let mut fluid = World::new(config).expect("valid");
    let mut coupling = Coupling::new(PhysicsWorld::new(), &fluid);
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(0.5 * WIDTH, start_y, 0.5 * WIDTH))
            .lock_rotations()
            .linear_damping(4.0),
        collider.density(density),
    );
    coupling
        .add_body(&mut fluid, "body", handle)
        .expect("coupled");
    coupling.add_domain_walls(&fluid);
    Run {
        fluid,
        coupling,
        handle,
    }
}

/// The free surface away from the body: the top particles plus a radius.
fn level(fluid: &World) -> f32 {
    let c = 0.5 * WIDTH;
    fluid
        .positions()
        .iter()
        .filter(|x| (x.x - c).abs() > 0.2 || (x.z - c).abs() > 0.2)
        .map(|x| x.y)
        .fold(f32::MIN, f32::max)
        + R
}

/// Runs for 1.6 s; the submerged volume fraction averaged over the last 0.5 s, and its
/// largest deviation there. `submerged(y, level)` is the volume below `level` with the
/// body's centre at height `y`.
fn settle(run: Run, volume: f32, submerged: impl Fn(f32, f32) -> f32) -> (f32, f32) {
    settle_for(1.6, run, volume, submerged)
}

/// [`settle`] over `t_end` seconds.
fn settle_for(
    t_end: f64,
    mut run: Run,
    volume: f32,
    submerged: impl Fn(f32, f32) -> f32,
) -> (f32, f32) {
    let mut samples = Vec::new();
    while run.fluid.time() < t_end - 1e-9 {
        run.coupling.advance_frame(&mut run.fluid).expect("stable");
        let y = run.coupling.physics().bodies[run.handle].translation().y;
        if run.fluid.time() > t_end - 0.5 {
            samples.push(submerged(y, level(&run.fluid)) / volume);
        }
    }
    let mean = samples.iter().sum::<f32>() / samples.len() as f32;
    let spread = samples.iter().map(|f| (f - mean).abs()).fold(0.0, f32::max);
    (mean, spread)
}

fn check(what: &str, density: f32, (fraction, spread): (f32, f32)) {
    let expected = density / RHO0;
    println!(
        "{what} at {density} kg/m³: submerged {fraction:.3} ± {spread:.3}, expected {expected}"
    );
    assert!(
        (fraction - expected).abs() < 0.04,
        "{what} at {density} kg/m³: submerged fraction {fraction:.3}, expected {expected}"
    );
}

#[test]
fn a_box_floats_at_its_density_ratio_wcsph() {
    box_floats(Solver::Wcsph);
}

#[test]
fn a_box_floats_at_its_density_ratio_dfsph() {
    box_floats(Solver::Dfsph(Default::default()));
}

fn box_floats(solver: Solver) {
    let (hx, hy, hz) = (0.1_f32, 0.0625_f32, 0.1_f32);
    for density in [500.0_f32, 800.0] {
        let run = pool(
            ColliderBuilder::cuboid(hx, hy, hz),
            density,
            DEPTH + hy + 0.01,
            solver,
        );
        let settled = settle(run, 8.0 * hx * hy * hz, |y, level| {
            4.0 * hx * hz * (level - (y - hy)).clamp(0.0, 2.0 * hy)
        });
        check("box", density, settled);
    }
}

#[test]
fn a_light_box_released_on_the_floor_rises_and_floats_wcsph() {
    box_rises_from_the_floor(Solver::Wcsph);
}

#[test]
fn a_light_box_released_on_the_floor_rises_and_floats_dfsph() {
    box_rises_from_the_floor(Solver::Dfsph(Default::default()));
}

/// A box of half the water's density placed flush on the pool's floor. Water is under it
/// only if its contact with the floor leaves room for a layer (`Coupling::add_body`'s
/// contact skin); sealed, it stayed on the floor with both solvers, the water above pressing
/// it down.
fn box_rises_from_the_floor(solver: Solver) {
    let (hx, hy, hz) = (0.08_f32, 0.05_f32, 0.08_f32);
    let density = 500.0;
    let run = pool(ColliderBuilder::cuboid(hx, hy, hz), density, hy, solver);
    let settled = settle_for(3.0, run, 8.0 * hx * hy * hz, |y, level| {
        4.0 * hx * hz * (level - (y - hy)).clamp(0.0, 2.0 * hy)
    });
    check("box from the floor", density, settled);
}

#[test]
fn a_sphere_floats_at_its_density_ratio() {
    let radius = 0.1_f32;
    let cap = |h: f32| {
        let h = h.clamp(0.0, 2.0 * radius);
        std::f32::consts::PI * h * h * (3.0 * radius - h) / 3.0
    };
    for density in [400.0_f32, 750.0] {
        let run = pool(
            ColliderBuilder::ball(radius),
            density,
            DEPTH + radius + 0.01,
            Solver::Wcsph,
        );
        let volume = 4.0 / 3.0 * std::f32::consts::PI * radius.powi(3);
        let settled = settle(run, volume, |y, level| cap(level - (y - radius)));
        check("sphere", density, settled);
    }
}

#[test]
fn a_denser_box_sinks_to_the_floor() {
    let (hx, hy, hz) = (0.08_f32, 0.05_f32, 0.08_f32);
    let mut run = pool(
        ColliderBuilder::cuboid(hx, hy, hz),
        1500.0,
        DEPTH - hy - 0.02,
        Solver::Wcsph,
    );
    while run.fluid.time() < 1.6 - 1e-9 {
        run.coupling.advance_frame(&mut run.fluid).expect("stable");
    }
    let body = &run.coupling.physics().bodies[run.handle];
    let bottom = body.translation().y - hy;
    println!(
        "dense box: bottom at {bottom:.4} m, speed {:.4} m/s",
        body.linvel().length()
    );
    // Down from just below the surface to the floor, on a squeezed film of at most one
    // particle layer (2r) that drains slowly, as a real squeeze film does; not into the floor
    // (solids in contact keep a particle diameter between their layers: measured 2r), and at
    // rest there, against the 1.1 m/s it would reach sinking the pool's 0.2 m without drag
    // (at g(1 − ρ0/ρ_b) = 3.3 m/s²).
    assert!(bottom > R && bottom < 4.0 * R, "bottom at {bottom} m");
    let speed = body.linvel().length();
    assert!(speed < 0.01, "still moving at {speed} m/s");
}
