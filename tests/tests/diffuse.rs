//! The diffuse pass against physics: ballistic spray, rising bubbles that become foam, foam
//! that rides the surface and expires, no emission from still water, the cap, emission at
//! the impact of a dam break, bodies kept clear, and thread-count independence.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, World, sample_box_surface};
use sph_diffuse::wave_crest::{potential, surface_normals};
use sph_diffuse::{DiffuseConfig, DiffuseSystem, FluidState, Kind, Range};
use sph_tests::StillPool;

const G: f32 = 9.81;

fn pool() -> StillPool {
    StillPool::new(
        0.005,
        Aabb::new([0.0; 3], [0.1, 0.08, 0.1]),
        Aabb::new([0.0; 3], [0.1, 0.5, 0.1]),
    )
}

#[test]
fn spray_follows_the_ballistic_parabola() {
    let pool = pool();
    let fluid = pool.state(G);
    let mut sys = DiffuseSystem::new(DiffuseConfig {
        lifetime: 10.0,
        ..Default::default()
    })
    .unwrap();
    let x0 = Vector3::new(0.02, 0.2, 0.05);
    let v0 = Vector3::new(0.05, 1.0, 0.02);
    assert!(sys.insert(x0, v0, 10.0));
    let dt = 1e-3_f32;
    for n in 1..=150 {
        sys.step(&fluid, dt).unwrap();
        assert_eq!(sys.particles().kinds()[0], Kind::Spray);
        let t = n as f32 * dt;
        let g = Vector3::new(0.0, -G, 0.0);
        let exact = x0 + v0 * t + g * (0.5 * t * t);
        // Symplectic Euler lands ½·g·t·Δt below the parabola; nothing else may differ.
        let expected = exact + g * (0.5 * t * dt);
        let x = sys.particles().positions()[0];
        assert!(
            (x - expected).norm() < 2e-5,
            "t = {t}: {x:?} against {expected:?}"
        );
        assert!((x - exact).norm() <= 0.5 * G * t * dt + 2e-5);
    }
}

#[test]
fn a_bubble_rises_to_the_surface_and_turns_into_foam() {
    let pool = pool();
    let fluid = pool.state(G);
    // Scene 2's coupling: k_b = 5.6.
    let config = DiffuseConfig::default();
    assert_eq!(config.bubble.k_b, 5.6);
    let mut sys = DiffuseSystem::new(config).unwrap();
    let start = Vector3::new(0.05, 0.03, 0.05);
    assert!(sys.insert(start, Vector3::zeros(), 3.0));
    let dt = 1e-3;
    let h = 4.0 * pool.radius;
    let mut was_bubble = false;
    let mut became_foam_at = None;
    for n in 0..3000 {
        sys.step(&fluid, dt).unwrap();
        let p = sys.particles();
        assert_eq!(p.len(), 1, "alive after {n} steps");
        let (y, kind) = (p.positions()[0].y, p.kinds()[0]);
        match kind {
            Kind::Bubble => {
                assert!(
                    became_foam_at.is_none(),
                    "foam does not sink back into a bubble"
                );
                was_bubble = true;
            }
            Kind::Foam => {
                became_foam_at.get_or_insert(n);
                // It stays in the surface layer.
                assert!((y - pool.surface()).abs() < h, "foam at y = {y}");
            }
            Kind::Spray => panic!("a bubble in still water never becomes spray (y = {y})"),
        }
        if became_foam_at.is_some_and(|f| n > f + 200) {
            break;
        }
    }
    assert!(was_bubble, "released 5 cm deep it starts as a bubble");
    let f = became_foam_at.expect("it reached the surface and became foam");
    let y = sys.particles().positions()[0].y;
    assert!(y > start.y + 0.03, "it rose from {} to {y}", start.y);
    println!("bubble became foam after {f} steps at y = {y}");
}

/// A wall holds water as more water would: a diffuse particle under water beside a wall, on
/// the floor or in a corner is a bubble, as in open water, and one at the free surface
/// beside a wall is foam, as at the open surface. (Counting fluid neighbours alone, half
/// the support solid made bubbles on the floor foam: 71% of scene 1's foam lay under some
/// 30 m of water, a review found.) Without walls (an open domain) the count is the fluid's.
#[test]
fn beside_a_wall_the_class_is_that_of_open_water() {
    let pool = pool();
    let (r, surface) = (pool.radius, pool.surface());
    let cases = [
        (
            "under water, mid-pool",
            Vector3::new(0.05, 0.04, 0.05),
            Kind::Bubble,
        ),
        (
            "on the floor",
            Vector3::new(0.05, 0.6 * r, 0.05),
            Kind::Bubble,
        ),
        (
            "beside a side wall",
            Vector3::new(0.6 * r, 0.04, 0.05),
            Kind::Bubble,
        ),
        (
            "in a corner of the floor",
            Vector3::new(0.6 * r, 0.6 * r, 0.6 * r),
            Kind::Bubble,
        ),
        (
            "at the surface, mid-pool",
            Vector3::new(0.05, surface, 0.05),
            Kind::Foam,
        ),
        // Foam by the fluid alone (14 neighbours on this lattice), a bubble with its images.
        (
            "along the floor's edge",
            Vector3::new(0.6 * r, 0.6 * r, 0.05),
            Kind::Bubble,
        ),
        (
            "at the surface beside a wall",
            Vector3::new(1.6 * r, surface, 0.05),
            Kind::Foam,
        ),
        (
            "in the air beside a wall",
            Vector3::new(0.6 * r, 0.2, 0.05),
            Kind::Spray,
        ),
    ];
    let classes = |fluid: &FluidState| -> Vec<Kind> {
        cases
            .iter()
            .map(|(_, x, _)| {
                let mut sys = DiffuseSystem::new(DiffuseConfig::default()).unwrap();
                assert!(sys.insert(*x, Vector3::zeros(), 1.0));
                sys.step(fluid, 1e-6).unwrap();
                sys.particles().kinds()[0]
            })
            .collect()
    };
    let walled = classes(&pool.state(G));
    for ((what, x, kind), got) in cases.iter().zip(&walled) {
        assert_eq!(got, kind, "{what} at {x:?}");
    }
    // An open domain counts the fluid alone: in the corner seven-eighths of the support are
    // empty (7 neighbours on this lattice; on the floor 24 of open water's 33 are left, still
    // a bubble here, fewer in a flow that has left the lattice).
    let open = classes(&FluidState {
        walls: None,
        ..pool.state(G)
    });
    assert_eq!(open[0], Kind::Bubble);
    assert_eq!(open[3], Kind::Foam, "in a corner of an open domain");
    assert_eq!(
        open[5],
        Kind::Foam,
        "along the floor's edge in an open domain"
    );
}

#[test]
fn foam_on_a_still_pool_stays_on_the_surface_and_expires() {
    let pool = pool();
    let fluid = pool.state(G);
    let mut sys = DiffuseSystem::new(DiffuseConfig::default()).unwrap();
    let start = Vector3::new(0.05, pool.surface(), 0.05);
    let lifetime = 0.5;
    assert!(sys.insert(start, Vector3::zeros(), lifetime));
    let dt = 1e-3;
    let mut steps = 0;
    let mut expired = 0;
    while steps < 2000 {
        let s = sys.step(&fluid, dt).unwrap();
        steps += 1;
        expired += s.removed.expired;
        if sys.particles().is_empty() {
            break;
        }
        assert_eq!(sys.particles().kinds()[0], Kind::Foam);
        assert!(
            (sys.particles().positions()[0] - start).norm() < 1e-6,
            "foam drifted"
        );
    }
    assert_eq!(expired, 1);
    // Foam ages at k_t = 1: it dies in the step where t passes its lifetime.
    assert_eq!(steps, (lifetime / dt).ceil() as usize + 1);
}

/// The fluid particle nearest to `x`.
fn nearest(fluid: &FluidState, x: Vector3<f32>) -> Vector3<f32> {
    *fluid
        .positions
        .iter()
        .min_by(|a, b| (*a - x).norm().total_cmp(&(*b - x).norm()))
        .unwrap()
}

#[test]
fn foam_and_bubbles_take_the_fluid_velocity_of_eq_23() {
    // Without gravity eq. 24 leaves v_d = k_cp·ṽ_f after one step from rest. ṽ_f (eq. 23),
    // a normalised kernel average, is exact for a uniform flow anywhere and for a linear flow
    // at a point about which the neighbours are symmetric (a lattice site inside the pool).
    let config = DiffuseConfig::default();
    let (k_foam, k_bubble) = (config.foam.k_cp, config.bubble.k_cp);
    let dt = 1e-3_f32;
    let uniform = Vector3::new(0.3, -0.1, 0.2);
    let linear = |x: &Vector3<f32>| Vector3::new(0.3 + 5.0 * (x.y - 0.04), 0.0, 0.2 - 3.0 * x.x);
    type Field<'a> = &'a dyn Fn(&Vector3<f32>) -> Vector3<f32>;
    let cases: [(&str, Field); 2] = [("uniform", &|_| uniform), ("linear", &linear)];
    for (name, field) in cases {
        let pool = pool().with_velocity(field);
        let fluid = pool.state(0.0);
        let site = nearest(&fluid, Vector3::new(0.05, 0.04, 0.05));
        let mut starts = vec![(site, Kind::Bubble, k_bubble)];
        if name == "uniform" {
            // Off the lattice inside, and on the surface as foam.
            starts.push((Vector3::new(0.0413, 0.0327, 0.0581), Kind::Bubble, k_bubble));
            starts.push((Vector3::new(0.05, pool.surface(), 0.05), Kind::Foam, k_foam));
        }
        let mut sys = DiffuseSystem::new(config.clone()).unwrap();
        for (x, _, _) in &starts {
            assert!(sys.insert(*x, Vector3::zeros(), 1.0));
        }
        let stats = sys.step(&fluid, dt).unwrap();
        assert_eq!(stats.emitted, 0, "{name}: a smooth slow flow emits nothing");
        let p = sys.particles();
        assert_eq!(p.len(), starts.len());
        for (x0, kind, k_cp) in starts {
            // The system sorts its particles by cell: find this one by where it started.
            let k = (0..p.len())
                .min_by(|&a, &b| {
                    let d = |i: usize| (p.positions()[i] - x0).norm();
                    d(a).total_cmp(&d(b))
                })
                .unwrap();
            let expected = field(&x0) * k_cp;
            assert_eq!(p.kinds()[k], kind, "{name} at {x0:?}");
            assert!(
                (p.velocities()[k] - expected).norm() < 1e-5,
                "{name} at {x0:?}: v = {:?}, k_cp·v_f = {expected:?}",
                p.velocities()[k]
            );
            assert!((p.positions()[k] - (x0 + expected * dt)).norm() < 1e-7);
        }
    }
}

#[test]
fn without_coupling_everything_is_spray_on_the_ballistic_parabola() {
    // The paper's Figure 11, left: a particle 5 cm deep in still water, a bubble with the
    // coupling constants (it rises), falls through the water as spray without them.
    let pool = pool();
    let fluid = pool.state(G);
    let x0 = Vector3::new(0.05, 0.03, 0.05);
    let mut coupled = DiffuseSystem::new(DiffuseConfig::default()).unwrap();
    let mut uncoupled = DiffuseSystem::new(DiffuseConfig {
        coupling: false,
        ..Default::default()
    })
    .unwrap();
    assert!(coupled.insert(x0, Vector3::zeros(), 3.0));
    assert!(uncoupled.insert(x0, Vector3::zeros(), 3.0));
    let dt = 1e-3_f32;
    for n in 1..=50 {
        coupled.step(&fluid, dt).unwrap();
        uncoupled.step(&fluid, dt).unwrap();
        let t = n as f32 * dt;
        assert_eq!(uncoupled.particles().kinds()[0], Kind::Spray);
        assert_eq!(coupled.particles().kinds()[0], Kind::Bubble);
        // Symplectic Euler: ½·g·t·(t + Δt) below the start.
        let expected = x0.y - 0.5 * G * t * (t + dt);
        let y = uncoupled.particles().positions()[0].y;
        assert!((y - expected).abs() < 2e-5, "t = {t}: y = {y}, {expected}");
        assert!(
            coupled.particles().positions()[0].y > x0.y,
            "the bubble rises"
        );
    }
}

#[test]
fn the_wave_crest_potential_measures_curvature_along_the_motion() {
    // Ihmsen et al. 2012, eqs. 2–4, on frozen drops: the normals point out of the drop, the
    // curvature κ̃ goes as 1/R (κ̃·R the same for every drop to the lattice's roughness),
    // a flat surface has none, and only a surface moving along its normal counts (δ).
    let r = 0.005_f32;
    let domain = Aabb::new([-1.0; 3], [1.0; 3]);
    let centre = Vector3::new(0.0013, 0.0007, 0.0011);
    let mut curvature_times_radius = Vec::new();
    for radius in [6.0 * r, 9.0 * r, 12.0 * r, 18.0 * r] {
        let drop = |speed: f32| {
            StillPool::ball(r, centre, radius, domain).with_velocity(|x| (x - centre) * speed)
        };
        let (outward, inward) = (drop(10.0), drop(-10.0));
        let (out, inw) = (outward.state(0.0), inward.state(0.0));
        let normals = surface_normals(&out);
        let mut kappa = 0.0;
        let mut surface = 0;
        for (i, n) in normals.iter().enumerate() {
            let Some(n) = n else { continue };
            surface += 1;
            let radial = (out.positions[i] - centre).normalize();
            assert!(
                n.dot(&radial) > 0.85,
                "R = {radius}: normal {n:?} at {radial:?}"
            );
            kappa += potential(&out, &normals, i);
            assert_eq!(potential(&inw, &normals, i), 0.0, "moving inwards, δ = 0");
        }
        assert!(surface > 0);
        curvature_times_radius.push(kappa / surface as f32 * radius);
    }
    let mean = curvature_times_radius.iter().sum::<f32>() / 4.0;
    for k in &curvature_times_radius {
        assert!(
            (k / mean - 1.0).abs() < 0.25,
            "κ̃·R {curvature_times_radius:?}"
        );
    }
    // The flat top of a block rising along its normal: no curvature away from the edges.
    let pool = pool().with_velocity(|_| Vector3::new(0.0, 1.0, 0.0));
    let fluid = pool.state(0.0);
    let normals = surface_normals(&fluid);
    let top = Vector3::new(0.05, pool.surface() - pool.radius, 0.05);
    let i = (0..fluid.len())
        .min_by(|&a, &b| {
            let d = |k: usize| (fluid.positions[k] - top).norm();
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    let n = normals[i].expect("the top layer is surface");
    assert!((n - Vector3::y()).norm() < 1e-4, "normal {n:?}");
    let flat = potential(&fluid, &normals, i);
    assert!(flat < 1e-3 * mean / (18.0 * r), "flat κ̃ {flat}");
}

/// An engine that fills a `FluidState` itself gets an error naming the part that does not
/// fit, where a mismatch once indexed out of bounds or gave wrong neighbours silently; a
/// particle inserted at NaN is deleted rather than kept forever.
#[test]
fn a_fluid_state_that_does_not_fit_is_an_error_naming_its_field() {
    let pool = pool();
    let good = pool.state(G);
    let mut sys = DiffuseSystem::new(DiffuseConfig::default()).unwrap();
    let short = &good.velocities[..good.len() - 1];
    let field = |sys: &mut DiffuseSystem, f: &FluidState, dt: f32| {
        sys.step(f, dt).expect_err("refused").field
    };
    let bad = FluidState {
        velocities: short,
        ..good
    };
    assert_eq!(field(&mut sys, &bad, 1e-3), "velocities");
    let few = [1000.0_f32; 3];
    let bad = FluidState {
        densities: Some(&few),
        ..good
    };
    assert_eq!(field(&mut sys, &bad, 1e-3), "densities");
    let mut coarse = sph_core::Grid::new(2.0 * good.kernel.support_radius());
    coarse.build(good.positions);
    let bad = FluidState {
        grid: &coarse,
        ..good
    };
    assert_eq!(field(&mut sys, &bad, 1e-3), "grid");
    // A kernel outside the bounds a world holds it to, with a grid to match (a support radius
    // of NaN once passed, and a pool's particles were classed as spray).
    for h in [
        f32::NAN,
        0.0,
        f32::INFINITY,
        2.0 * good.particle_radius,
        20.0 * good.particle_radius,
    ] {
        let mut grid = sph_core::Grid::new(h);
        grid.build(good.positions);
        let bad = FluidState {
            kernel: sph_core::CubicSpline::new(h),
            grid: &grid,
            ..good
        };
        assert_eq!(field(&mut sys, &bad, 1e-3), "kernel", "h = {h}");
    }
    let bad = FluidState {
        rest_density: 0.0,
        ..good
    };
    assert_eq!(field(&mut sys, &bad, 1e-3), "rest_density");
    let bad = FluidState {
        gravity: Vector3::new(0.0, f32::NAN, 0.0),
        ..good
    };
    assert_eq!(field(&mut sys, &bad, 1e-3), "gravity");
    let bad = FluidState {
        domain: Aabb::new([1.0; 3], [0.0; 3]),
        ..good
    };
    assert_eq!(field(&mut sys, &bad, 1e-3), "domain");
    let bad = FluidState {
        walls: Some(Aabb::new([0.0; 3], [f32::NAN, 1.0, 1.0])),
        ..good
    };
    assert_eq!(field(&mut sys, &bad, 1e-3), "walls");
    for dt in [0.0, -1e-3, f32::NAN] {
        assert_eq!(field(&mut sys, &good, dt), "dt");
    }
    assert!(sys.insert(Vector3::new(f32::NAN, 0.0, 0.0), Vector3::zeros(), 1.0));
    let s = sys.step(&good, 1e-3).unwrap();
    assert_eq!((s.removed.left_domain, sys.particles().len()), (1, 0));
    // A lifetime that is not a number expires at once (it once never did, holding a slot of
    // the cap for good).
    let inside = Vector3::new(0.05, 0.05, 0.05);
    assert!(sys.insert(inside, Vector3::zeros(), f32::NAN));
    let s = sys.step(&good, 1e-3).unwrap();
    assert_eq!((s.removed.expired, sys.particles().len()), (1, 0));
}

fn dam_break(r: f32) -> World {
    let mut config = Config::new(r, Aabb::new([0.0; 3], [0.8, 0.4, 0.1]));
    config.fluid.push(Aabb::new([0.0; 3], [0.2, 0.3, 0.1]));
    World::new(config).unwrap()
}

#[test]
fn a_pool_at_rest_emits_nothing() {
    let mut config = Config::new(0.01, Aabb::new([0.0; 3], [0.4, 0.3, 0.2]));
    config.fluid.push(Aabb::new([0.0; 3], [0.4, 0.15, 0.2]));
    let mut world = World::new(config).unwrap();
    // Scene 1's thresholds admit any motion through the energy map (φE from 0).
    let scene1 = DiffuseConfig {
        velocity_difference: Range {
            min: 2.5,
            max: 10.0,
        },
        kinetic_energy: Range {
            min: 0.0,
            max: 60.0,
        },
        k_max: 200.0,
        ..Default::default()
    };
    let mut systems = [
        DiffuseSystem::new(DiffuseConfig::default()).unwrap(),
        DiffuseSystem::new(scene1).unwrap(),
    ];
    for _ in 0..300 {
        let dt = world.step().unwrap().dt;
        for s in &mut systems {
            let stats = s.step(&FluidState::of_world(&world), dt).unwrap();
            assert_eq!(stats.emitted, 0);
        }
    }
}

#[test]
fn the_live_count_never_exceeds_the_cap() {
    let mut world = dam_break(0.01);
    let cap = 500;
    let config = DiffuseConfig {
        k_max: 5000.0,
        cap,
        kinetic_energy: Range { min: 0.1, max: 1.0 },
        velocity_difference: Range { min: 0.1, max: 1.0 },
        ..Default::default()
    };
    let mut sys = DiffuseSystem::new(config).unwrap();
    let mut capped = 0;
    for _ in 0..800 {
        let dt = world.step().unwrap().dt;
        let s = sys.step(&FluidState::of_world(&world), dt).unwrap();
        capped += s.capped;
        assert!(sys.particles().len() <= cap);
    }
    assert!(capped > 0, "the cap was reached");
}

/// Particles added by hand and a lowered cap keep the bound too (a restored state: the
/// crate's unit test).
#[test]
fn the_cap_holds_for_inserts_and_reconfiguration() {
    let config = DiffuseConfig {
        cap: 3,
        ..Default::default()
    };
    let mut sys = DiffuseSystem::new(config.clone()).unwrap();
    let x = Vector3::new(0.1, 0.1, 0.1);
    let added: Vec<bool> = (0..5)
        .map(|_| sys.insert(x, Vector3::zeros(), 1.0))
        .collect();
    assert_eq!(added, [true, true, true, false, false]);
    assert_eq!(sys.particles().len(), 3);
    let lowered = DiffuseConfig { cap: 2, ..config };
    let err = sys.reconfigure(lowered).unwrap_err();
    assert_eq!(err.field, "cap", "{err}");
    assert_eq!(
        sys.config().cap,
        3,
        "the refused configuration is not taken"
    );
}

#[test]
fn at_the_cap_emission_is_spread_over_all_emitters() {
    use sph_diffuse::generation::{Rates, emit};
    let pool = pool();
    // Every particle an emitter asking for 10 particles (n_d = 1 · 1000 · 0.01); room for a
    // tenth of them.
    let v = vec![Vector3::new(1.0, 0.0, 0.0); pool.state(G).len()];
    let fluid = FluidState {
        velocities: &v,
        ..pool.state(G)
    };
    let config = DiffuseConfig {
        k_max: 1000.0,
        ..Default::default()
    };
    let rates = vec![1.0; fluid.len()];
    let room = fluid.len();
    let mut out = Vec::new();
    let dropped = emit(
        &fluid,
        &config,
        Rates::Known(&rates),
        0.01,
        7,
        room,
        &mut out,
    );
    // Exactly the room is kept.
    assert_eq!(out.len(), room);
    assert_eq!(dropped.capped as usize, 10 * fluid.len() - out.len());
    // Each eighth of the pool gets its eighth of the room. (Keeping the first particles
    // asked for would fill the room from the first emitters alone.)
    let (lo, hi) = (pool.block.min, pool.block.max);
    let mut octants = [0usize; 8];
    for p in &out {
        let o = (0..3)
            .map(|a| ((p.position[a] > 0.5 * (lo[a] + hi[a])) as usize) << a)
            .sum::<usize>();
        octants[o] += 1;
    }
    // About 100 ± 10 each (binomial); four standard deviations.
    let share = out.len() as f64 / 8.0;
    for (o, &n) in octants.iter().enumerate() {
        assert!(
            (n as f64 - share).abs() < 4.0 * share.sqrt(),
            "octant {o}: {n} of {room} ({octants:?})"
        );
    }
}

/// With the little room a scene at its cap has (what the last step deleted, a few particles),
/// every emitter still gets its share: the kept particles are a uniform choice among all
/// asked for. (Keeping each with probability room/asked and cutting the excess from the end
/// gave the last tenth of the emitters in the fluid's order 0.58 of the first tenth's share at
/// a room of 5, and filled the room 18% short.)
#[test]
fn at_the_cap_a_small_room_is_shared_by_all_emitters() {
    use sph_diffuse::generation::{Rates, emit};
    let pool = pool();
    // Slow emitters, so that a particle lies within `r` of its emitter's earlier place and
    // nearer it than any other emitter (`2r` apart).
    let v = vec![Vector3::new(1e-3, 0.0, 0.0); pool.state(G).len()];
    let fluid = FluidState {
        velocities: &v,
        ..pool.state(G)
    };
    let config = DiffuseConfig {
        k_max: 1000.0,
        ..Default::default()
    };
    let (n, dt, room, steps) = (fluid.len(), 0.01, 5, 2000);
    let rates = vec![1.0; n];
    let earlier: Vec<Vector3<f32>> = (0..n).map(|i| fluid.positions[i] - v[i] * dt).collect();
    let mut tenths = [0usize; 10];
    let mut out = Vec::new();
    for step in 0..steps {
        let dropped = emit(
            &fluid,
            &config,
            Rates::Known(&rates),
            dt,
            step,
            room,
            &mut out,
        );
        assert_eq!(out.len(), room, "step {step}");
        assert_eq!(dropped.capped as usize, 10 * n - room);
        for p in &out {
            let emitter = (0..n)
                .min_by(|&a, &b| {
                    let (da, db) = (
                        (p.position - earlier[a]).norm(),
                        (p.position - earlier[b]).norm(),
                    );
                    da.total_cmp(&db)
                })
                .unwrap();
            tenths[emitter * 10 / n] += 1;
        }
    }
    // 1000 ± 30 each (binomial); four standard deviations.
    let share = (room * steps as usize) as f64 / 10.0;
    for (t, &k) in tenths.iter().enumerate() {
        assert!(
            (k as f64 - share).abs() < 4.0 * (share * 0.9).sqrt(),
            "tenth {t} of the emitters: {k} against {share} ({tenths:?})"
        );
    }
}

#[test]
fn no_diffuse_particle_is_born_inside_a_body() {
    use sph_diffuse::generation::{Rates, emit};
    let r = 0.01;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [1.0, 0.6, 0.3]));
    config
        .fluid
        .push(Aabb::new([0.3, 0.0, 0.0], [0.46, 0.1, 0.3]));
    let mut world = World::new(config).unwrap();
    let (lo, hi) = ([0.5, 0.0, 0.0], [0.6, 0.3, 0.3]);
    world
        .add_boundary_body(&sample_box_surface(lo, hi, 2.0 * r), false)
        .unwrap();
    world.step().unwrap();
    // Every fluid particle emits towards the block, with scene 2's emission range (K_h = K_r
    // = 20): places up to 20 r off the emitter's path and up to 20 paths along it.
    let v = vec![Vector3::new(2.0, 0.0, 0.0); world.positions().len()];
    let fluid = FluidState {
        velocities: &v,
        ..FluidState::of_world(&world)
    };
    let config = DiffuseConfig {
        k_max: 500.0,
        emission_range: [20.0, 20.0],
        ..Default::default()
    };
    let rates = vec![1.0; fluid.len()];
    let mut out = Vec::new();
    let dropped = emit(
        &fluid,
        &config,
        Rates::Known(&rates),
        0.01,
        3,
        usize::MAX,
        &mut out,
    );
    for p in &out {
        let x = p.position;
        let inside = (0..3).all(|a| x[a] > lo[a] && x[a] < hi[a]);
        assert!(!inside, "a diffuse particle born inside the block at {x:?}");
    }
    println!(
        "born: {}, inside the block: {}",
        out.len(),
        dropped.inside_body
    );
    assert!(out.len() > 1000, "particles were born: {}", out.len());
    assert!(dropped.inside_body > 1000, "{}", dropped.inside_body);
}

#[test]
fn dam_break_emission_concentrates_at_the_impact() {
    let mut world = dam_break(0.005);
    // The paper's thresholds are for columns tens of metres high; this one is 0.3 m, so its
    // speeds (≤ √(2gH) ≈ 2.4 m/s) call for an energy map from 0.5 to 2 J/kg, and for scene
    // 2's velocity-difference map scaled as its speeds are, by √(0.3 m / 64 m) = 0.068
    // (Froude): 0.1 to 0.35 for 1.5 to 5.
    let mut sys = DiffuseSystem::new(DiffuseConfig {
        kinetic_energy: Range { min: 0.5, max: 2.0 },
        velocity_difference: Range {
            min: 0.1,
            max: 0.35,
        },
        ..Default::default()
    })
    .unwrap();
    // Where emission happens: the expected count R_D·k_max·Δt per fluid particle and step,
    // near the far wall (x > 0.6 m, where the surge hits and runs up) and at the foot of the
    // column (x < 0.1 m, y < 0.15 m, which the collapse leaves nearly still).
    let (mut wall, mut column, mut total) = ([0.0_f64; 2], [0.0_f64; 2], 0.0_f64);
    let mut rates = Vec::new();
    while world.time() < 0.6 {
        let dt = world.step().unwrap().dt;
        let fluid = FluidState::of_world(&world);
        let columns = sph_diffuse::FluidColumns::of(&fluid);
        sph_diffuse::generation::emission_rates(&fluid, &columns, sys.config(), &mut rates);
        for (x, &r) in fluid.positions.iter().zip(&rates) {
            let n = (r * sys.config().k_max * dt) as f64;
            total += n;
            if x.x > 0.6 {
                wall[0] += n;
                wall[1] += 1.0;
            }
            if x.x < 0.1 && x.y < 0.15 {
                column[0] += n;
                column[1] += 1.0;
            }
        }
        sys.step(&fluid, dt).unwrap();
    }
    let per = |r: [f64; 2]| r[0] / r[1].max(1.0);
    println!(
        "expected emission: total {total:.1}; per particle-step at the far wall {:.2e}, \
         at the column's foot {:.2e}; live diffuse {}",
        per(wall),
        per(column),
        sys.particles().len()
    );
    assert!(total > 50.0, "a dam break emits");
    assert!(wall[1] > 0.0 && column[1] > 0.0);
    assert!(
        per(wall) > 20.0 * per(column).max(1e-9),
        "impact against column"
    );
}

#[test]
fn diffuse_particles_never_end_up_inside_a_body() {
    let r = 0.01;
    let mut config = Config::new(r, Aabb::new([0.0; 3], [1.0, 0.6, 0.3]));
    config.fluid.push(Aabb::new([0.0; 3], [0.06, 0.06, 0.3]));
    let mut world = World::new(config).unwrap();
    let (lo, hi) = ([0.5, 0.0, 0.0], [0.6, 0.3, 0.3]);
    world
        .add_boundary_body(&sample_box_surface(lo, hi, 2.0 * r), false)
        .unwrap();
    let mut sys = DiffuseSystem::new(DiffuseConfig {
        lifetime: 10.0,
        ..Default::default()
    })
    .unwrap();
    // A fan of spray thrown at the block.
    for k in 0..200 {
        let a = k as f32 / 200.0;
        assert!(sys.insert(
            Vector3::new(0.2, 0.3, 0.02 + 0.26 * a),
            Vector3::new(3.0, 1.0 - 2.0 * a, 0.0),
            10.0,
        ));
    }
    let mut hits = 0;
    for _ in 0..400 {
        let dt = world.step().unwrap().dt;
        hits += sys
            .step(&FluidState::of_world(&world), dt)
            .unwrap()
            .removed
            .hit_boundary;
        for x in sys.particles().positions() {
            let inside = (0..3).all(|a| x[a] > lo[a] && x[a] < hi[a]);
            assert!(!inside, "a diffuse particle inside the block at {x:?}");
        }
    }
    assert!(hits > 100, "most of the fan hit the block: {hits}");
}

fn run_with_threads(threads: usize) -> (Vec<u32>, u64) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut world = dam_break(0.01);
        let mut sys = DiffuseSystem::new(DiffuseConfig {
            kinetic_energy: Range { min: 0.2, max: 2.0 },
            // Scaled to the 0.3 m column as in `dam_break_emission_concentrates_at_the_impact`.
            velocity_difference: Range {
                min: 0.1,
                max: 0.35,
            },
            k_max: 300.0,
            ..Default::default()
        })
        .unwrap();
        let mut emitted = 0;
        for _ in 0..500 {
            let dt = world.step().unwrap().dt;
            emitted += sys.step(&FluidState::of_world(&world), dt).unwrap().emitted;
        }
        let p = sys.particles();
        let bits = p
            .positions()
            .iter()
            .chain(p.velocities())
            .flat_map(|v| v.iter().map(|c| c.to_bits()).collect::<Vec<_>>())
            .chain(p.lifetimes().iter().map(|l| l.to_bits()))
            .collect();
        (bits, emitted)
    })
}

#[test]
fn one_and_two_threads_give_identical_diffuse_particles() {
    let (a, emitted) = run_with_threads(1);
    let (b, _) = run_with_threads(2);
    assert!(emitted > 100, "particles were emitted: {emitted}");
    assert!(a == b, "diffuse state differs between 1 and 2 threads");
}

#[test]
fn skipping_hopeless_emitters_changes_nothing() {
    use sph_diffuse::generation::{Rates, emission_rates, emit};
    let mut world = dam_break(0.01);
    let config = DiffuseConfig {
        kinetic_energy: Range { min: 0.2, max: 2.0 },
        // Scaled to the 0.3 m column as in `dam_break_emission_concentrates_at_the_impact`.
        velocity_difference: Range {
            min: 0.1,
            max: 0.35,
        },
        k_max: 1500.0,
        ..Default::default()
    };
    let (mut rates, mut known, mut lazy) = (Vec::new(), Vec::new(), Vec::new());
    let mut total = 0;
    for step in 0..400 {
        let dt = world.step().unwrap().dt;
        let fluid = FluidState::of_world(&world);
        let columns = sph_diffuse::FluidColumns::of(&fluid);
        emission_rates(&fluid, &columns, &config, &mut rates);
        emit(
            &fluid,
            &config,
            Rates::Known(&rates),
            dt,
            step,
            usize::MAX,
            &mut known,
        );
        emit(
            &fluid,
            &config,
            Rates::OnDemand {
                normals: None,
                columns: &columns,
            },
            dt,
            step,
            usize::MAX,
            &mut lazy,
        );
        assert!(known == lazy, "step {step}");
        total += known.len();
    }
    assert!(total > 100, "emission happened: {total}");
}

/// The two-way search's timing grid follows the fluid it is given: one system stepped over
/// a fluid of twice the support radius of the last one's (it panicked, its grid's cells
/// smaller than the new radius).
#[test]
fn the_two_way_timing_follows_a_fluid_of_another_resolution() {
    let mut sys = DiffuseSystem::new(DiffuseConfig {
        time_two_way: true,
        ..Default::default()
    })
    .unwrap();
    for r in [0.01, 0.02, 0.01] {
        let mut world = dam_break(r);
        let dt = world.step().unwrap().dt;
        let stats = sys.step(&FluidState::of_world(&world), dt).unwrap();
        assert!(stats.two_way.is_some());
    }
}
