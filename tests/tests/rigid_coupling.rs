//! Two-way rigid coupling beyond statics: momentum exchange, a dam break pushing a body
//! downstream, and fluid that never passes through a body — a fast falling one, a moving
//! paddle, one placed overlapping the fluid.

use rapier3d::prelude::*;
use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Dfsph, Solver, World, sample_block};
use sph_rigid_couple::Coupling;

/// The deepest a fluid particle is inside coupled body `i`'s collider, beyond its boundary
/// layer (which lies `inset` inside the surface): 0 if none has passed the layer.
fn deepest_past_layer(fluid: &World, coupling: &Coupling, i: usize) -> f32 {
    deepest_inside(fluid, coupling, coupling.bodies()[i].handle())
}

/// The same for the Rapier body `handle`, coupled or not.
fn deepest_inside(fluid: &World, coupling: &Coupling, handle: RigidBodyHandle) -> f32 {
    let physics = coupling.physics();
    let inset = fluid.boundary_inset();
    let mut worst = 0.0f32;
    for &ch in physics.bodies[handle].colliders() {
        let c = &physics.colliders[ch];
        for x in fluid.positions() {
            let p = Vector::new(x.x, x.y, x.z);
            let depth = -c.shape().distance_to_point(c.position(), p, false);
            worst = worst.max(depth - inset);
        }
    }
    worst
}

#[test]
fn momentum_of_fluid_and_body_changes_only_by_gravity() {
    // No walls: a blob of water thrown at a floating ball, both falling freely. The fluid's
    // pressure and friction on the ball and the ball's on the fluid cancel, so the total
    // momentum changes by the weight's impulse alone.
    let r = 0.0125_f32;
    let domain = Aabb::new([-1.0; 3], [1.0; 3]);
    let mut config = Config::new(r, domain);
    config.walls = false;
    config.speed_of_sound = Some(30.0);
    let positions = sample_block([-0.45, 0.0, -0.1], [-0.25, 0.2, 0.1], r);
    let v0 = Vector3::new(2.0, 0.0, 0.0);
    let velocities = vec![v0; positions.len()];
    let mut fluid = World::with_fluid(config, positions, velocities).expect("valid");
    let mut coupling = Coupling::new(PhysicsWorld::new(), &fluid);
    let (ball, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(0.0, 0.1, 0.0)),
        ColliderBuilder::ball(0.1).density(500.0),
    );
    coupling
        .add_body(&mut fluid, "ball", ball)
        .expect("coupled");
    let m = fluid.particle_mass() as f64;
    let fluid_mass = m * fluid.positions().len() as f64;
    let ball_mass = coupling.physics().bodies[ball].mass() as f64;
    let momentum = |fluid: &World, coupling: &Coupling| {
        let p_fluid = fluid
            .velocities()
            .iter()
            .fold(Vector3::<f64>::zeros(), |s, v| s + v.cast::<f64>() * m);
        let vb = coupling.physics().bodies[ball].linvel();
        p_fluid + Vector3::new(vb.x as f64, vb.y as f64, vb.z as f64) * ball_mass
    };
    let p0 = momentum(&fluid, &coupling);
    let g = Vector3::new(0.0, -9.81, 0.0);
    while fluid.time() < 0.25 {
        coupling.step(&mut fluid).expect("stable");
    }
    let t = fluid.time();
    let p = momentum(&fluid, &coupling);
    let expected = p0 + g * ((fluid_mass + ball_mass) * t);
    let vb = coupling.physics().bodies[ball].linvel();
    println!("momentum {p:?}, expected {expected:?}, ball velocity {vb:?}");
    // The ball was hit: it took a good share of the blob's horizontal momentum.
    assert!(
        vb.x as f64 * ball_mass > 0.1 * p0.x,
        "ball barely moved: {vb:?}"
    );
    // Balance to f32 round-off of the step's sums (relative 1e-4 of the initial momentum).
    let error = (p - expected).norm();
    assert!(
        error < 1e-3 * p0.norm(),
        "momentum off by {error} kg·m/s of {}",
        p0.norm()
    );
}

#[test]
fn momentum_with_walls_changes_by_gravity_and_the_walls_push() {
    // A dam break in a tank that is itself a coupled (kinematic, unmoving) body, so the
    // fluid's force on its walls is read back: a floating box is pushed downstream, and fluid
    // plus box gain exactly gravity's impulse plus the walls' (minus the fluid's force on
    // them), step by step.
    let r = 0.0125_f32;
    let (lx, ly, lz) = (1.2_f32, 0.5_f32, 0.3_f32);
    let mut config = Config::new(r, Aabb::new([-0.2; 3], [lx + 0.2, ly + 0.2, lz + 0.2]));
    config.walls = false;
    config.speed_of_sound = Some(30.0);
    config.fluid.push(Aabb::new([0.0; 3], [0.3, 0.3, lz]));
    // The tank stands for the walls, so the bodies have the walls' friction.
    config.body_viscosity = config.boundary_viscosity;
    // A 0.12 m layer downstream for the box to float on, clear of the floor by more than the
    // 2r that the solids' contact skins keep between them, even as the wave presses it down.
    config
        .fluid
        .push(Aabb::new([0.3, 0.0, 0.0], [lx, 0.12, lz]));
    let mut fluid = World::new(config).expect("valid");
    let mut coupling = Coupling::new(PhysicsWorld::new(), &fluid);
    // The tank: floor and four walls, 0.1 m thick, inner faces on the water's box.
    let t = 0.05_f32;
    let tank = coupling
        .physics_mut()
        .insert_body(RigidBodyBuilder::kinematic_velocity_based());
    for (c, h) in [
        (
            [0.5 * lx, -t, 0.5 * lz],
            [0.5 * lx + 2.0 * t, t, 0.5 * lz + 2.0 * t],
        ),
        ([-t, 0.5 * ly, 0.5 * lz], [t, 0.5 * ly, 0.5 * lz + 2.0 * t]),
        (
            [lx + t, 0.5 * ly, 0.5 * lz],
            [t, 0.5 * ly, 0.5 * lz + 2.0 * t],
        ),
        ([0.5 * lx, 0.5 * ly, -t], [0.5 * lx, 0.5 * ly, t]),
        ([0.5 * lx, 0.5 * ly, lz + t], [0.5 * lx, 0.5 * ly, t]),
    ] {
        let physics = coupling.physics_mut();
        let collider = ColliderBuilder::cuboid(h[0], h[1], h[2])
            .translation(Vector::from(c))
            .build();
        physics
            .colliders
            .insert_with_parent(collider, tank, &mut physics.bodies);
    }
    // Draft 0.04 m at 400 kg/m³: it floats 8 cm above the floor.
    let (boxed, box_collider) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(0.7, 0.13, 0.5 * lz)),
        ColliderBuilder::cuboid(0.05, 0.05, 0.08).density(400.0),
    );
    coupling
        .add_body(&mut fluid, "tank", tank)
        .expect("coupled");
    coupling
        .add_body(&mut fluid, "box", boxed)
        .expect("coupled");
    let m = fluid.particle_mass() as f64;
    let box_mass = coupling.physics().bodies[boxed].mass() as f64;
    let total_mass = m * fluid.positions().len() as f64 + box_mass;
    let momentum = |fluid: &World, coupling: &Coupling| {
        let v = coupling.physics().bodies[boxed].linvel();
        fluid
            .velocities()
            .iter()
            .fold(Vector3::<f64>::zeros(), |s, u| s + u.cast::<f64>() * m)
            + Vector3::new(v.x as f64, v.y as f64, v.z as f64) * box_mass
    };
    let p0 = momentum(&fluid, &coupling);
    let g = Vector3::new(0.0, -9.81f64, 0.0);
    let mut walls_impulse = Vector3::<f64>::zeros();
    let mut gravity_impulse = Vector3::<f64>::zeros();
    let x0 = coupling.physics().bodies[boxed].translation().x;
    while fluid.time() < 0.5 {
        let info = coupling.step(&mut fluid).expect("stable");
        // The balance below holds while Rapier's contacts play no part: none pushes (with
        // the solids' contact skins Rapier keeps speculative contacts from 2r apart, which
        // push nothing until they touch).
        assert!(
            !coupling
                .physics()
                .contact_pairs_with(box_collider)
                .any(|c| c.total_impulse() != Vector::ZERO),
            "the box touched the tank at t = {}, at {:?}",
            fluid.time(),
            coupling.physics().bodies[boxed].position()
        );
        // What the fluid did to the tank in this step; the tank did the opposite to it.
        let f = coupling.bodies()[0].fluid_force();
        walls_impulse -= Vector3::new(f.x as f64, f.y as f64, f.z as f64) * info.dt as f64;
        gravity_impulse += g * (total_mass * info.dt as f64);
    }
    let p = momentum(&fluid, &coupling);
    let expected = p0 + gravity_impulse + walls_impulse;
    let moved = coupling.physics().bodies[boxed].translation().x - x0;
    println!(
        "momentum {p:?}, expected {expected:?} (gravity {gravity_impulse:?}, walls \
         {walls_impulse:?}); the box moved {moved:.3} m"
    );
    assert!(moved > 0.05, "the box moved only {moved} m");
    let error = (p - expected).norm();
    assert!(
        error < 1e-3 * gravity_impulse.norm(),
        "momentum off by {error} kg·m/s against a gravity impulse of {}",
        gravity_impulse.norm()
    );
}

fn tank(r: f32, size: [f32; 3], water: Aabb) -> (World, Coupling) {
    let mut config = Config::new(r, Aabb::new([0.0; 3], size));
    config.fluid.push(water);
    config.frame_interval = Some(0.02);
    let fluid = World::new(config).expect("valid");
    let coupling = Coupling::new(PhysicsWorld::new(), &fluid);
    (fluid, coupling)
}

#[test]
fn a_dam_break_pushes_a_body_downstream() {
    let (mut fluid, mut coupling) = tank(
        0.0125,
        [1.6, 0.6, 0.4],
        Aabb::new([0.0; 3], [0.4, 0.4, 0.4]),
    );
    let (hx, hy, hz) = (0.05_f32, 0.05_f32, 0.1_f32);
    let x0 = 1.0_f32;
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(x0, hy, 0.2)),
        ColliderBuilder::cuboid(hx, hy, hz).density(400.0),
    );
    coupling
        .add_body(&mut fluid, "box", handle)
        .expect("coupled");
    coupling.add_domain_walls(&fluid);
    let mut worst = 0.0f32;
    let mut push = 0.0f32;
    while fluid.time() < 1.0 - 1e-9 {
        coupling.advance_frame(&mut fluid).expect("stable");
        worst = worst.max(deepest_past_layer(&fluid, &coupling, 0));
        push = push.max(coupling.bodies()[0].fluid_force().x);
    }
    let x = coupling.physics().bodies[handle].translation().x;
    println!(
        "box moved {:.3} m downstream; largest push {push:.2} N; deepest {worst:.4} m",
        x - x0
    );
    assert!(push > 0.0);
    assert!(x - x0 > 0.1, "the box moved only {} m", x - x0);
    assert!(x + hx <= 1.6 + 1e-3, "the box left the tank: x = {x}");
    assert!(
        worst == 0.0,
        "fluid got {worst} m past the box's boundary layer"
    );
}

#[test]
fn a_light_box_the_flow_throws_to_the_floor_floats_up_again_wcsph() {
    box_thrown_to_the_floor(Solver::Wcsph);
}

#[test]
fn a_light_box_the_flow_throws_to_the_floor_floats_up_again_dfsph() {
    box_thrown_to_the_floor(Solver::Dfsph(Dfsph::default()));
}

/// A 500 kg/m³ box hangs in the path of a collapsing column, falls and is thrown to the floor
/// under the water. Fluid caught under it is squeezed out (with DFSPH the largest density
/// error went 9% → 21% → 19% → 32% and failed the step before `dfsph::ERROR_GUARD`), and
/// once the water has come to rest, 10 cm deep, the box floats: its centre 4 cm below the
/// surface at Archimedes' 0.5, where one sealed flat on the floor stayed at 4 cm (before
/// `Coupling::add_body` gave the solids a contact skin).
fn box_thrown_to_the_floor(solver: Solver) {
    let mut config = Config::new(0.01, Aabb::new([0.0; 3], [0.6, 0.4, 0.2]));
    config.fluid.push(Aabb::new([0.0; 3], [0.2, 0.3, 0.2]));
    config.frame_interval = Some(0.02);
    config.solver = solver;
    let mut fluid = World::new(config).expect("valid");
    let mut coupling = Coupling::new(PhysicsWorld::new(), &fluid);
    let h = 0.04_f32;
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(0.35, 0.15, 0.1)),
        ColliderBuilder::cuboid(h, h, h).density(500.0),
    );
    coupling
        .add_body(&mut fluid, "box", handle)
        .expect("coupled");
    coupling.add_domain_walls(&fluid);
    let (mut worst, mut lowest) = (0.0f32, f32::MAX);
    while fluid.time() < 2.5 - 1e-9 {
        let steps = coupling.advance_frame(&mut fluid).expect("stable");
        worst = steps.iter().fold(worst, |w, s| w.max(s.max_density_error));
        lowest = lowest.min(coupling.physics().bodies[handle].translation().y);
    }
    let y = coupling.physics().bodies[handle].translation().y;
    println!(
        "{solver:?}: lowest {lowest:.4} m, at 2.5 s {y:.4} m; largest density error {worst:.3}"
    );
    // The water, 0.012 m³ over 0.6 × 0.2 m, is 0.1 m deep; floating at 0.5 the centre is at
    // the surface, about 0.1 m; on the floor it would be at 0.04 m and the skin's 0.01.
    assert!(
        (y - 0.1).abs() < 0.02,
        "the box's centre is at {y} m, the surface at about 0.1 m"
    );
    // Four times the guard's 5%: the fluid under the box is squeezed out, not crushed.
    assert!(worst < 0.2, "density error {worst}");
}

#[test]
fn a_fast_falling_body_does_not_let_fluid_through() {
    let r = 0.0125_f32;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [0.6, 1.0, 0.6]));
    config.fluid.push(Aabb::new([0.0; 3], [0.6, 0.2, 0.6]));
    // Ten times the impact speed, as for any fluid speed (scheme.md §1).
    config.speed_of_sound = Some(60.0);
    config.frame_interval = Some(0.01);
    let mut fluid = World::new(config).expect("valid");
    let mut coupling = Coupling::new(PhysicsWorld::new(), &fluid);
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(0.3, 0.6, 0.3))
            .linvel(Vector::new(0.0, -5.0, 0.0)),
        ColliderBuilder::ball(0.07).density(3000.0),
    );
    coupling
        .add_body(&mut fluid, "ball", handle)
        .expect("coupled");
    coupling.add_domain_walls(&fluid);
    let mut worst = 0.0f32;
    // The ball's speed and height when its surface first comes within a support radius of
    // the water's (0.2 m), before the fluid can feel it.
    let mut entry: Option<(f32, f32)> = None;
    let reach = 0.2 + 0.07 + fluid.config().support();
    while fluid.time() < 0.3 - 1e-9 {
        coupling.step(&mut fluid).expect("stable");
        let body = &coupling.physics().bodies[handle];
        let y = body.translation().y;
        if entry.is_none() && y <= reach {
            entry = Some((-body.linvel().y, y));
        }
        worst = worst.max(deepest_past_layer(&fluid, &coupling, 0));
    }
    let y = coupling.physics().bodies[handle].translation().y;
    let (speed, at) = entry.expect("the ball reached the water");
    // Free fall from 0.6 m at 5 m/s: v² = 5² + 2g(0.6 − y), about 5.5 m/s (a fall from
    // 1.5 m), to Rapier's step error. (The test once checked the largest speed of the step,
    // which includes the ball's own and so held from the start.)
    let free_fall = (25.0 + 2.0 * 9.81 * (0.6 - at)).sqrt();
    println!(
        "ball at {y:.3} m after entering at {speed:.3} m/s (free fall {free_fall:.3}); \
         deepest {worst:.4} m"
    );
    assert!(
        (speed - free_fall).abs() < 0.01 * free_fall,
        "entered at {speed} m/s, free fall gives {free_fall}"
    );
    assert!(y < 0.2 - 0.07, "the ball did not go under: y = {y}");
    assert!(
        worst == 0.0,
        "fluid got {worst} m past the ball's boundary layer"
    );
}

#[test]
fn a_paddle_sweeps_fluid_without_letting_it_through() {
    let (mut fluid, mut coupling) = tank(
        0.0125,
        [1.0, 0.5, 0.3],
        Aabb::new([0.0; 3], [1.0, 0.2, 0.3]),
    );
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::kinematic_velocity_based()
            .translation(Vector::new(0.2, 0.2, 0.15))
            .linvel(Vector::new(1.5, 0.0, 0.0)),
        ColliderBuilder::cuboid(0.03, 0.2, 0.13),
    );
    coupling
        .add_body(&mut fluid, "paddle", handle)
        .expect("coupled");
    let mut worst = 0.0f32;
    while fluid.time() < 0.3 - 1e-9 {
        coupling.advance_frame(&mut fluid).expect("stable");
        worst = worst.max(deepest_past_layer(&fluid, &coupling, 0));
    }
    let x = coupling.physics().bodies[handle].translation().x;
    println!("paddle at {x:.3} m; deepest {worst:.4} m");
    assert!((x - (0.2 + 1.5 * 0.3)).abs() < 1e-3);
    assert!(
        worst == 0.0,
        "fluid got {worst} m past the paddle's boundary layer"
    );
}

/// Couples a 0.2 × 0.12 × 0.2 m box of half the water's density, half under the surface of
/// the 0.25 m pool of `tank(0.0125, [0.6, 0.5, 0.6], …)` (its equilibrium), and the walls.
fn float_box(fluid: &mut World, coupling: &mut Coupling) -> RigidBodyHandle {
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(0.3, 0.25, 0.3)),
        ColliderBuilder::cuboid(0.1, 0.06, 0.1).density(500.0),
    );
    coupling.add_body(fluid, "box", handle).expect("coupled");
    coupling.add_domain_walls(fluid);
    handle
}

/// A sensor collider on a body stops nothing, in Rapier or in the fluid: a box carrying a
/// large sensor ball is sampled and displaces fluid as the box alone does, and a body with
/// only a sensor is refused. (Sensors were sampled as solid: a 0.14 m trigger ball turned a
/// body's 10 boundary particles into 131 and the fluid collided with it.)
#[test]
fn sensors_are_not_sampled() {
    let couple = |sensor: bool| {
        let (mut fluid, mut coupling) = tank(
            0.0125,
            [0.6, 0.5, 0.6],
            Aabb::new([0.0; 3], [0.6, 0.25, 0.6]),
        );
        let before = fluid.positions().len();
        let (handle, _) = coupling.physics_mut().insert(
            RigidBodyBuilder::dynamic().translation(Vector::new(0.3, 0.25, 0.3)),
            ColliderBuilder::cuboid(0.1, 0.06, 0.1).density(500.0),
        );
        if sensor {
            coupling.physics_mut().insert_collider(
                ColliderBuilder::ball(0.2).sensor(true).density(0.0),
                Some(handle),
            );
        }
        coupling
            .add_body(&mut fluid, "box", handle)
            .expect("coupled");
        let id = coupling.bodies()[0].boundary();
        let samples = fluid.boundary().body_positions(id).len();
        (samples, before - fluid.positions().len())
    };
    let (alone, with_sensor) = (couple(false), couple(true));
    assert!(alone.0 > 0 && alone.1 > 0, "{alone:?}");
    assert_eq!(with_sensor, alone, "samples and fluid removed");
    let (mut fluid, mut coupling) = tank(
        0.0125,
        [0.6, 0.5, 0.6],
        Aabb::new([0.0; 3], [0.6, 0.25, 0.6]),
    );
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(0.3, 0.4, 0.3)),
        ColliderBuilder::ball(0.05).sensor(true),
    );
    let e = coupling
        .add_body(&mut fluid, "trigger", handle)
        .unwrap_err()
        .to_string();
    assert!(e.contains("trigger") && e.contains("sensors"), "{e}");
}

#[test]
fn a_body_placed_in_the_fluid_does_not_blow_it_up() {
    // The same pool with and without a box placed half under water from the start (at its
    // equilibrium for ρ_b = ρ0/2): the box must add no blast to the pool's own start-up
    // transient (the column settling under gravity from uniform density).
    let run = |with_box: bool| {
        let (mut fluid, mut coupling) = tank(
            0.0125,
            [0.6, 0.5, 0.6],
            Aabb::new([0.0; 3], [0.6, 0.25, 0.6]),
        );
        let before = fluid.positions().len();
        if with_box {
            float_box(&mut fluid, &mut coupling);
        }
        let removed = before - fluid.positions().len();
        let (mut fastest, mut densest) = (0.0f32, 0.0f32);
        while fluid.time() < 0.5 - 1e-9 {
            let info = coupling.step(&mut fluid).expect("stable");
            densest = densest.max(info.max_density_error);
            let v = fluid
                .velocities()
                .iter()
                .map(|v| v.norm())
                .fold(0.0, f32::max);
            fastest = fastest.max(v);
        }
        println!(
            "box {with_box}: removed {removed}; fastest {fastest:.3} m/s; density error up to {:.2}%",
            100.0 * densest
        );
        (removed, fastest, densest)
    };
    let (_, calm_speed, calm_density) = run(false);
    let (removed, fastest, densest) = run(true);
    // The particles where the box is: 0.2 × 0.06 × 0.2 m³ below the surface is 154 lattice
    // sites, and those within a radius of its faces.
    assert!((154..400).contains(&removed), "{removed} particles removed");
    // Overlapping particles would be thrown out at a fair fraction of the speed of sound
    // (~22 m/s here). Without them the fluid only settles around the box as it finds its
    // hydrostatic pressure: slower than a fall through the box's draft, √(2·g·0.06 m).
    let settling = (2.0 * 9.81 * 0.06f32).sqrt();
    assert!(
        fastest < settling,
        "fluid reached {fastest} m/s (the pool alone: {calm_speed}; bound {settling})"
    );
    assert!(
        densest < calm_density + 0.02,
        "density error reached {densest} (the pool alone: {calm_density})"
    );
}

/// A body decoupled with `Coupling::remove_body` is gone for the fluid and the fluid for it:
/// from floating it falls at exactly `g` (Rapier alone), and water fills where it is. A body
/// removed from Rapier behind the coupling's back, or a world the coupling was not built
/// with, is an error naming the body, not a panic.
#[test]
fn a_decoupled_body_falls_freely_and_the_fluid_no_longer_feels_it() {
    let (mut fluid, mut coupling) = tank(
        0.0125,
        [0.6, 0.5, 0.6],
        Aabb::new([0.0; 3], [0.6, 0.25, 0.6]),
    );
    let mut other = fluid.clone();
    let handle = float_box(&mut fluid, &mut coupling);
    while fluid.time() < 0.3 - 1e-9 {
        coupling.step(&mut fluid).expect("stable");
    }
    let vy = |c: &Coupling| c.physics().bodies[handle].linvel().y;
    let floating = vy(&coupling);
    // Stepping another world is refused before anything moves.
    let t = other.time();
    let e = coupling.step(&mut other).unwrap_err().to_string();
    assert!(e.contains("box") && e.contains("world"), "{e}");
    assert_eq!(other.time(), t);
    assert_eq!(coupling.body(handle).map(|b| b.name()), Some("box"));
    let removed = coupling.remove_body(&mut fluid, handle).expect("decoupled");
    assert_eq!(removed.name(), "box");
    assert!(coupling.body(handle).is_none());
    assert!(coupling.bodies().is_empty());
    assert!(!fluid.boundary().contains(removed.boundary()));
    let start = fluid.time();
    while fluid.time() < start + 0.12 - 1e-9 {
        coupling.step(&mut fluid).expect("stable");
    }
    let fell = vy(&coupling) - floating;
    let free = -9.81 * (fluid.time() - start) as f32;
    let inside = deepest_inside(&fluid, &coupling, handle);
    println!(
        "floating at {floating:.4} m/s; after decoupling Δv = {fell:.4} m/s (free fall {free:.4}); \
         water {inside:.4} m inside it"
    );
    // Rapier's symplectic Euler gives free fall's velocity exactly, up to f32 round-off.
    assert!((fell - free).abs() < 1e-4, "Δv = {fell}, free fall {free}");
    // Water stands where the box is, past its boundary layer by more than a particle
    // spacing (while coupled it never passes the layer: the tests above).
    assert!(
        inside > 0.025,
        "water only {inside} m inside the decoupled box"
    );
    // Decoupling twice, and removing a coupled body from Rapier, are errors.
    assert!(coupling.remove_body(&mut fluid, handle).is_err());
    let (ball, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(0.3, 0.4, 0.3)),
        ColliderBuilder::ball(0.04).density(500.0),
    );
    coupling
        .add_body(&mut fluid, "ball", ball)
        .expect("coupled");
    coupling
        .physics_mut()
        .remove_body_with_colliders(ball, true);
    let t = fluid.time();
    let e = coupling.step(&mut fluid).unwrap_err().to_string();
    assert!(
        e.contains("ball") && e.contains("removed from Rapier"),
        "{e}"
    );
    assert_eq!(fluid.time(), t);
    // Decoupling it afterwards, as the error says, mends the coupling.
    coupling.remove_body(&mut fluid, ball).expect("decoupled");
    coupling.step(&mut fluid).expect("steps again");
}

/// A triangle-mesh body (a torus or an OBJ mesh in a scene) placed in the water takes the
/// water inside it away, not only what lies near its surface, however the mesh was built:
/// a closed mesh 16 spacings thick in a tank of water, wound outward with pseudo-normals, as
/// Rapier builds one by default (no pseudo-normals), and wound inward. (Triangle meshes'
/// solid distance is their distance to the surface even inside, so the water deeper inside
/// than the boundary layer once stayed: 25 m³ in the scene-3 torus at `r` = 0.375; and
/// parry's `contains_point` sees no inside without pseudo-normals, and the outside as inside
/// for a mesh wound inward.)
#[test]
fn a_mesh_body_placed_in_the_water_leaves_no_water_inside() {
    use rapier3d::parry::shape::{Cuboid, SharedShape, TriMeshFlags};
    let (vertices, triangles) = Cuboid::new(Vector::new(0.1, 0.1, 0.1)).to_trimesh();
    let inward: Vec<[u32; 3]> = triangles.iter().map(|&[a, b, c]| [a, c, b]).collect();
    let meshes = [
        (
            "outward",
            SharedShape::trimesh_with_flags(
                vertices.clone(),
                triangles.clone(),
                TriMeshFlags::ORIENTED,
            ),
        ),
        (
            "plain",
            SharedShape::trimesh(vertices.clone(), triangles.clone()),
        ),
        (
            "inward",
            SharedShape::trimesh_with_flags(vertices.clone(), inward, TriMeshFlags::ORIENTED),
        ),
    ];
    let reference = SharedShape::trimesh_with_flags(
        vertices.clone(),
        triangles.clone(),
        TriMeshFlags::ORIENTED,
    )
    .unwrap();
    let mut counts = Vec::new();
    for (what, mesh) in meshes {
        let (mut fluid, mut coupling) = tank(
            0.0125,
            [0.5, 0.4, 0.5],
            Aabb::new([0.0; 3], [0.5, 0.35, 0.5]),
        );
        let (handle, _) = coupling.physics_mut().insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.25, 0.17, 0.25)),
            ColliderBuilder::new(mesh.expect("a closed mesh")),
        );
        let before = fluid.positions().len();
        coupling
            .add_body(&mut fluid, "mesh", handle)
            .expect("coupled");
        let removed = before - fluid.positions().len();
        // Measured against the outward mesh: an inward one reads its outside as inside.
        let pose = Pose::from_translation(Vector::new(0.25, 0.17, 0.25));
        let inset = fluid.boundary_inset();
        let deepest = fluid
            .positions()
            .iter()
            .map(|x| -reference.distance_to_point(&pose, Vector::new(x.x, x.y, x.z), false) - inset)
            .fold(0.0_f32, f32::max);
        println!("{what}: removed {removed}; deepest past the boundary layer {deepest:.4} m");
        // 0.2 m / 2r = 8 lattice sites a side inside the mesh: 512, and those near its faces.
        assert!(removed >= 512, "{what}: {removed} particles removed");
        assert!(
            deepest == 0.0,
            "{what}: water {deepest} m past the mesh's boundary layer"
        );
        counts.push(removed);
    }
    // The same water goes, none outside the mesh's reach.
    assert!(counts.iter().all(|&n| n == counts[0]), "removed {counts:?}");
}

/// A position-based kinematic body driven by targets, at steps that take Rapier several
/// substeps: its particles move with the velocity of its motion over the step (Rapier alone
/// reached the target in the first substep and left them at rest, 0 m/s instead of 1.2).
#[test]
fn a_kinematic_body_driven_by_targets_moves_its_particles_at_its_speed() {
    let mut config = Config::new(0.01, Aabb::new([0.0; 3], [0.6, 0.4, 0.2]));
    config.fluid.push(Aabb::new([0.0; 3], [0.2, 0.3, 0.2]));
    // DFSPH's steps of about 4 ms, each several of Rapier's.
    config.solver = Solver::Dfsph(Dfsph::default());
    let mut fluid = World::new(config).expect("valid");
    let mut coupling = Coupling::new(PhysicsWorld::new(), &fluid);
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::kinematic_position_based().translation(Vector::new(0.45, 0.1, 0.1)),
        ColliderBuilder::ball(0.04),
    );
    coupling
        .add_body(&mut fluid, "paddle", handle)
        .expect("coupled");
    let id = coupling.bodies()[0].boundary();
    let (step, mut x) = (0.005_f32, 0.45_f32);
    for _ in 0..5 {
        x += step;
        coupling.physics_mut().bodies[handle]
            .set_next_kinematic_translation(Vector::new(x, 0.1, 0.1));
        let info = coupling.step(&mut fluid).expect("stable");
        let dt = info.dt;
        assert!(
            dt > coupling.max_rigid_step(),
            "the step ({dt} s) takes several substeps"
        );
        let expected = step / dt;
        for u in fluid.boundary().body_velocities(id) {
            assert!(
                (u.x - expected).abs() < 1e-3 * expected && u.y.abs() < 1e-4 && u.z.abs() < 1e-4,
                "a particle moves at {u:?}, the body at {expected} m/s"
            );
        }
        let at = coupling.physics().bodies[handle].translation().x;
        assert!((at - x).abs() < 1e-6, "the body is at {at}, its target {x}");
    }
}

/// A body whose particles were removed from the world directly can still be decoupled (it
/// used to fail, and every step after it, with no way out).
#[test]
fn a_body_removed_from_the_world_directly_can_be_decoupled() {
    let (mut fluid, mut coupling) =
        tank(0.02, [0.6, 0.4, 0.4], Aabb::new([0.0; 3], [0.2, 0.2, 0.2]));
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic().translation(Vector::new(0.4, 0.3, 0.2)),
        ColliderBuilder::ball(0.05).density(500.0),
    );
    coupling
        .add_body(&mut fluid, "ball", handle)
        .expect("coupled");
    fluid
        .remove_boundary_body(coupling.bodies()[0].boundary())
        .expect("removed");
    assert!(coupling.step(&mut fluid).is_err(), "a step notices");
    coupling
        .remove_body(&mut fluid, handle)
        .expect("decoupled all the same");
    coupling.step(&mut fluid).expect("steps again");
}

/// A fixed body made dynamic in Rapier after it was coupled is refused by the next step (it
/// fell in Rapier while its static particles stayed), and can be decoupled.
#[test]
fn a_body_whose_type_changed_in_rapier_is_refused() {
    let (mut fluid, mut coupling) =
        tank(0.02, [0.6, 0.4, 0.4], Aabb::new([0.0; 3], [0.2, 0.2, 0.2]));
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::fixed().translation(Vector::new(0.4, 0.3, 0.2)),
        ColliderBuilder::ball(0.05).density(500.0),
    );
    coupling
        .add_body(&mut fluid, "ball", handle)
        .expect("coupled");
    coupling.physics_mut().bodies[handle].set_body_type(RigidBodyType::Dynamic, true);
    let e = coupling.step(&mut fluid).unwrap_err();
    assert!(e.to_string().contains("made fixed or movable"), "{e}");
    coupling
        .remove_body(&mut fluid, handle)
        .expect("decoupled all the same");
    coupling.step(&mut fluid).expect("steps again");
}

/// A Rapier step below `MIN_RIGID_STEP` is refused by name (10⁻¹² s was taken, and the next
/// step ran 8.5·10⁸ Rapier substeps); the bound itself is taken.
#[test]
fn a_rigid_step_below_the_bound_is_refused() {
    let (_, mut coupling) = tank(0.02, [0.4, 0.4, 0.4], Aabb::new([0.0; 3], [0.1; 3]));
    for dt in [
        1e-12,
        0.5 * sph_rigid_couple::MIN_RIGID_STEP,
        f32::NAN,
        f32::INFINITY,
    ] {
        let e = coupling.set_max_rigid_step(dt).unwrap_err();
        assert!(e.to_string().starts_with("max_rigid_step"), "{e}");
    }
    assert_eq!(coupling.max_rigid_step(), 1.0 / 600.0, "unchanged");
    coupling
        .set_max_rigid_step(sph_rigid_couple::MIN_RIGID_STEP)
        .expect("the bound");
}

/// Bodies that cannot be simulated are refused by `add_body`, naming why, and nothing is
/// added: a negative or zero size (sampled into one point, a dynamic body of negative or no
/// mass), a dynamic body of zero density (a mass of 0 kg, which never moved).
#[test]
fn degenerate_bodies_are_refused() {
    let (mut fluid, mut coupling) =
        tank(0.02, [0.6, 0.4, 0.4], Aabb::new([0.0; 3], [0.2, 0.2, 0.2]));
    let boundary = fluid.boundary().len();
    for (collider, says) in [
        (ColliderBuilder::ball(-0.1), "ball radius -0.1"),
        (ColliderBuilder::ball(0.0), "ball has no extent"),
        (
            ColliderBuilder::ball(0.05).density(0.0),
            "mass must be positive",
        ),
    ] {
        let (handle, _) = coupling.physics_mut().insert(
            RigidBodyBuilder::dynamic().translation(Vector::new(0.4, 0.3, 0.2)),
            collider,
        );
        let e = coupling.add_body(&mut fluid, "b", handle).unwrap_err();
        assert!(e.to_string().contains(says), "{e}");
        assert!(coupling.bodies().is_empty());
        assert_eq!(fluid.boundary().len(), boundary);
    }
    // A mass given as Rapier's `additional_mass` counts, though Rapier adds it to `mass()`
    // only at its next step (the check once refused such a body as massless).
    let (handle, _) = coupling.physics_mut().insert(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(0.4, 0.3, 0.2))
            .additional_mass(5.0),
        ColliderBuilder::ball(0.05).density(0.0),
    );
    coupling
        .add_body(&mut fluid, "weighted", handle)
        .expect("a body of 5 kg");
}
