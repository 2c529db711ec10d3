//! Bad input and failing steps end in errors that say what went wrong, never a panic.

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Config, Dfsph, Solver, StepError, World};

fn base() -> Config {
    let mut c = Config::new(0.01, Aabb::new([0.0; 3], [0.5, 0.5, 0.5]));
    c.fluid.push(Aabb::new([0.0; 3], [0.1, 0.1, 0.1]));
    c
}

fn field_of(config: Config) -> String {
    World::new(config).expect_err("invalid").field
}

#[test]
fn invalid_configurations_name_the_field() {
    assert_eq!(
        field_of(Config {
            particle_radius: 0.0,
            ..base()
        }),
        "particle_radius"
    );
    assert_eq!(
        field_of(Config {
            particle_radius: -1.0,
            ..base()
        }),
        "particle_radius"
    );
    assert_eq!(
        field_of(Config {
            support_radius: Some(0.015),
            ..base()
        }),
        "support_radius"
    );
    assert_eq!(
        field_of(Config {
            rest_density: f32::NAN,
            ..base()
        }),
        "rest_density"
    );
    // A viscosity whose stable step (0.05·d²/ν) lies below `dt_min`: at 200 m²/s a run once
    // stepped at `dt_min` and failed in its sixth step with advice that could not help.
    for nu in [-1e-3, f32::NAN, 200.0, 1e38] {
        assert_eq!(
            field_of(Config {
                kinematic_viscosity: nu,
                ..base()
            }),
            "kinematic_viscosity"
        );
        assert_eq!(
            field_of(Config {
                boundary_kinematic_viscosity: nu,
                ..base()
            }),
            "boundary_kinematic_viscosity"
        );
    }
    // DFSPH solves the viscosity implicitly, at any step, but not past `νΔt/d²` = 10⁵
    // (`sph_core::dfsph::IMPLICIT_VISCOSITY_LIMIT`): at 10⁶ m²/s a column was compressed by
    // 40% in its third step, and a wall term of 10⁶ alone made 427 m/s.
    let dfsph = || Config {
        solver: Solver::Dfsph(Default::default()),
        ..base()
    };
    for nu in [1e6, 1e38] {
        let viscous = Config {
            kinematic_viscosity: nu,
            ..dfsph()
        };
        assert_eq!(field_of(viscous), "kinematic_viscosity");
        let sticky = Config {
            boundary_kinematic_viscosity: nu,
            ..dfsph()
        };
        assert_eq!(field_of(sticky), "boundary_kinematic_viscosity");
    }
    // What WCSPH refuses for its explicit step, DFSPH takes.
    let honey = Config {
        kinematic_viscosity: 200.0,
        ..dfsph()
    };
    assert!(World::new(honey).is_ok());
    // Values each of which once passed validation and failed at the first step on a
    // non-finite velocity that named no setting, or hung finding the walls' rest distance.
    assert_eq!(
        field_of(Config {
            support_radius: Some(1.0),
            ..base()
        }),
        "support_radius"
    );
    for rho in [1e38, 1e-38] {
        assert_eq!(
            field_of(Config {
                rest_density: rho,
                ..base()
            }),
            "rest_density"
        );
    }
    assert_eq!(
        field_of(Config {
            speed_of_sound: Some(1e30),
            ..base()
        }),
        "speed_of_sound"
    );
    // Values that once named the wrong setting or failed only at the first step: gravity
    // whose magnitude overflows (it read as no gravity at all) and artificial viscosities of
    // 10³⁸ (a non-finite velocity in the first step), past `MAX_ARTIFICIAL_VISCOSITY`.
    for (config, field) in [
        (
            Config {
                gravity: [0.0, -1e36, 0.0],
                ..base()
            },
            "gravity",
        ),
        (
            Config {
                viscosity: 1e38,
                ..base()
            },
            "viscosity",
        ),
        (
            Config {
                boundary_viscosity: 1e38,
                ..base()
            },
            "boundary_viscosity",
        ),
        (
            Config {
                body_viscosity: 1e38,
                solver: Solver::Dfsph(Default::default()),
                ..base()
            },
            "body_viscosity",
        ),
    ] {
        assert_eq!(field_of(config), field);
    }
    assert!(
        World::new(Config {
            viscosity: sph_core::MAX_ARTIFICIAL_VISCOSITY,
            ..base()
        })
        .is_ok()
    );
    // Support radii at which the starting lattice is compressed (155% at 2r, where every
    // world failed its first step; 9% at 3r), below `MIN_SUPPORT`.
    for h in [0.02, 0.03] {
        assert_eq!(
            field_of(Config {
                support_radius: Some(h),
                ..base()
            }),
            "support_radius"
        );
    }
    let mut lower = base();
    lower.support_radius = Some(sph_core::MIN_SUPPORT * lower.particle_radius);
    assert!(World::new(lower).is_ok());
    // A support radius of exactly ten radii, whatever its rounding (the bound is `10r`).
    for r in [0.0125_f32, 0.013, 0.017, 0.011] {
        let mut c = Config::new(r, Aabb::new([0.0; 3], [0.5, 0.5, 0.5]));
        c.fluid.push(Aabb::new([0.0; 3], [0.1, 0.1, 0.1]));
        c.support_radius = Some(format!("{}", 10.0 * r as f64).parse().unwrap());
        assert!(c.validate().is_ok(), "h = 10 × {r}");
    }
    let mut twice = base();
    twice.fluid.push(Aabb::new([0.05; 3], [0.15; 3]));
    assert_eq!(field_of(twice), "fluid[1]");
    assert_eq!(
        field_of(Config {
            gravity: [0.0, f32::NAN, 0.0],
            ..base()
        }),
        "gravity"
    );
    assert_eq!(
        field_of(Config {
            viscosity: f32::INFINITY,
            ..base()
        }),
        "viscosity"
    );
    assert_eq!(
        field_of(Config {
            dt_min: 1.0,
            ..base()
        }),
        "dt_min"
    );
    assert_eq!(
        field_of(Config {
            sort_interval: 0,
            ..base()
        }),
        "sort_interval"
    );
    assert_eq!(
        field_of(Config {
            frame_interval: Some(f64::NAN),
            ..base()
        }),
        "frame_interval"
    );
    let mut outside = base();
    outside.fluid.push(Aabb::new([0.4; 3], [0.6; 3]));
    assert_eq!(field_of(outside), "fluid[1]");
    let mut nan_block = base();
    nan_block.fluid[0].max[2] = f32::NAN;
    assert_eq!(field_of(nan_block), "fluid[0].max");
    assert_eq!(
        field_of(Config {
            fluid: vec![],
            ..base()
        }),
        "fluid"
    );
    let mut thin = base();
    thin.fluid[0].max[1] = 0.005;
    assert_eq!(field_of(thin), "fluid[0]");
    let e = World::with_fluid(
        base(),
        vec![Vector3::new(0.1, f32::NAN, 0.1)],
        vec![Vector3::zeros()],
    )
    .expect_err("NaN position");
    assert_eq!(e.field, "positions[0]");
    // The blocks `with_fluid` ignores are not checked (one outside the domain was refused).
    let mut outside = base();
    outside.fluid[0].max[0] = 5.0;
    let world = World::with_fluid(
        outside,
        vec![Vector3::new(0.1, 0.1, 0.1)],
        vec![Vector3::zeros()],
    )
    .expect("the blocks are ignored");
    assert!(world.config().fluid.is_empty());
    let mut still = base();
    still.gravity = [0.0; 3];
    assert_eq!(field_of(still), "speed_of_sound");
    // The message names the field too.
    let msg = World::new(Config {
        particle_radius: 0.0,
        ..base()
    })
    .unwrap_err()
    .to_string();
    assert!(msg.contains("particle_radius"), "{msg}");
}

#[test]
fn an_unstable_step_is_an_error_with_step_time_and_particle() {
    // Forcing a step 100× the CFL limit makes the fluid blow up.
    let mut config = base();
    config.dt_min = 0.01;
    config.dt_max = 0.01;
    let domain = config.domain;
    let mut world = World::new(config).unwrap();
    let (mut completed, mut start) = (0, 0.0);
    let err = (0..200)
        .find_map(|_| {
            start = world.time();
            let e = world.step().err();
            completed += e.is_none() as u64;
            e
        })
        .expect("a step 100× too large fails");
    // The error names the failing step by the steps completed before it and its start time,
    // and its particle by what is wrong with it.
    match &err {
        StepError::NonFinite {
            step,
            time,
            particle,
            ..
        } => {
            assert!((*step, *time) == (completed, start), "{err}");
            assert!(*particle < world.positions().len());
        }
        StepError::DensityError {
            step,
            time,
            particle,
            error_percent,
            bound_percent,
            ..
        } => {
            assert!((*step, *time) == (completed, start), "{err}");
            assert!(*particle < world.positions().len() && error_percent > bound_percent);
        }
        StepError::LeftDomain {
            step,
            time,
            particle,
            position,
        } => {
            assert!((*step, *time) == (completed, start), "{err}");
            assert!(*particle < world.positions().len());
            let inside =
                (0..3).all(|a| position[a] >= domain.min[a] && position[a] <= domain.max[a]);
            assert!(!inside, "{err}");
        }
        StepError::NonFiniteInput { .. } => panic!("nothing was written between steps: {err}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("step") && msg.contains("particle"), "{msg}");
    // The world does not carry on.
    assert_eq!(world.step().unwrap_err(), err);
}

/// A NaN or infinite value an engine writes between steps — a fluid velocity, a movable
/// body's particle position or velocity — is refused by the next step, naming the particle
/// and the quantity, before anything moves; written anew, the step is taken. (A NaN velocity
/// once failed the world for good; a body's NaN position was named as fluid particle 0's
/// velocity, and its infinite velocity was taken, every later step then at `dt_min`.)
#[test]
fn non_finite_values_written_between_steps_are_refused_and_do_not_stick() {
    let mut world = World::new(base()).unwrap();
    let post = sph_core::sample_box_surface([0.3, 0.02, 0.02], [0.35, 0.2, 0.07], 0.02);
    let body = world.add_boundary_body(&post, true).unwrap();
    world.step().unwrap();
    let before = (world.positions().to_vec(), world.time());
    let refused = |world: &mut World| match world.step() {
        Err(StepError::NonFiniteInput {
            body,
            particle,
            quantity,
            ..
        }) => (body, particle, quantity),
        other => panic!("not refused: {other:?}"),
    };
    let i = world.positions().len() / 2;
    world.velocities_mut()[i].y = f32::NAN;
    assert_eq!(refused(&mut world), (None, i, "velocity"));
    assert_eq!((world.positions().to_vec(), world.time()), before);
    world.velocities_mut()[i].y = 0.0;
    world.step().expect("taken once the velocity is finite");
    for (k, quantity) in [(3, "position"), (5, "velocity")] {
        let (x, v) = world.body_motion_mut(body);
        let saved = (x[k], v[k]);
        match quantity {
            "position" => x[k].x = f32::NAN,
            _ => v[k].z = f32::INFINITY,
        }
        assert_eq!(refused(&mut world), (Some(body.index()), k, quantity));
        let (x, v) = world.body_motion_mut(body);
        (x[k], v[k]) = saved;
        world
            .step()
            .expect("taken once the body's motion is finite");
    }
    let msg = {
        world.velocities_mut()[0].x = f32::INFINITY;
        world.step().unwrap_err().to_string()
    };
    assert!(
        msg.contains("fluid particle 0 has a non-finite velocity"),
        "{msg}"
    );
}

#[test]
fn a_density_error_names_the_remedy_of_its_solver() {
    // A bound far below the hydrostatic compression of the column (about g·H/c² with WCSPH,
    // the solve's tolerance with DFSPH) is crossed within a few steps.
    // DFSPH names its iterations only where its density solve ran out of them: here the
    // first step's check, before any solve, and a solve held to one iteration.
    let capped = Dfsph {
        max_iterations: 1,
        ..Dfsph::default()
    };
    for (solver, step, bound, remedy, not) in [
        (Solver::Wcsph, None, 1e-6, "speed_of_sound", None),
        (
            Solver::Dfsph(Dfsph::default()),
            None,
            1e-6,
            "max_dt",
            Some("max_iterations"),
        ),
        // Steps of 20 ms, five times the bound of DFSPH's own step.
        (
            Solver::Dfsph(capped),
            Some(0.02),
            0.05,
            "solver.max_iterations",
            None,
        ),
    ] {
        let mut config = base();
        config.max_density_error = bound;
        config.solver = solver;
        if let Some(dt) = step {
            (config.dt_min, config.dt_max) = (dt, dt);
        }
        let mut world = World::new(config).unwrap();
        let err = (0..100)
            .find_map(|_| world.step().err())
            .expect("the bound is crossed");
        assert!(
            matches!(err, StepError::DensityError { .. }),
            "{solver:?}: {err}"
        );
        let msg = err.to_string();
        assert!(msg.contains("max_dt") && msg.contains(remedy), "{msg}");
        assert!(not.is_none_or(|not| !msg.contains(not)), "{msg}");
    }
}

/// Fluid added between steps that the world cannot take is refused by name, adding nothing:
/// a position or velocity that is not finite, a position outside the domain, lists of
/// different lengths.
#[test]
fn added_fluid_is_checked_and_named() {
    let mut world = World::new(base()).unwrap();
    world.step().unwrap();
    let before = (world.positions().to_vec(), world.velocities().to_vec());
    let x = vec![Vector3::new(0.3, 0.3, 0.3), Vector3::new(0.32, 0.3, 0.3)];
    let v = vec![Vector3::zeros(); 2];
    let mut nan = x.clone();
    nan[1].y = f32::NAN;
    let mut fast = v.clone();
    fast[0].x = f32::INFINITY;
    let mut outside = x.clone();
    outside[1].z = 0.6;
    for (xs, vs, field, why) in [
        (&nan, &v, "positions[1]", "not finite"),
        (&x, &fast, "velocities[0]", "not finite"),
        (&outside, &v, "positions[1]", "outside the domain"),
        (&x, &v[..1].to_vec(), "velocities", "1 velocities for 2"),
    ] {
        let e = world.add_fluid(xs, vs).unwrap_err();
        assert_eq!(e.field, field, "{e}");
        assert!(e.to_string().contains(why), "{e}");
    }
    // Nothing was added, and the world steps on as before.
    assert!(world.positions() == &before.0[..] && world.velocities() == &before.1[..]);
    world.add_fluid(&x, &v).unwrap();
    assert_eq!(world.positions().len(), before.0.len() + 2);
    world.step().unwrap();
}
