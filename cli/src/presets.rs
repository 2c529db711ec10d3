//! The built-in scenes: the paper's three (scheme.md §5, Tables 1–3) and the reference dam
//! break of the benchmark. Each is a [`Scene`], so `sph scene <preset>` prints it as a file to
//! start from.
//!
//! **\[choice\]** where the paper is silent: scene 1's static sphere (radius 14 m) and cylinder
//! (radius 10 m, 40 m tall) stand on the floor at x = 70 m in the middle of the tank's depth,
//! 31.6 m downstream of the water; scene 2's water is centred in the tank's depth and its two
//! cylinders (radius 5 m, 20 m tall, 500 kg/m³) stand upright 37 m downstream, 40 m apart;
//! scene 3's nine bodies (box, sphere, cylinder, capsule, cone, torus, convex polyhedron,
//! plate, small sphere; 300–2,500 kg/m³, 4–14 m across) hang, centres 12–24 m above the water, on a
//! 3 × 3 grid, tilted, over a pool held by a static basin (four 4 m walls rising 6 m above the
//! water; the sheet says only "pool"). Scene 1 keeps the diffuse pass's default kind constants (its table
//! gives none). Default sizes keep the paper's geometry at a coarser particle radius, to
//! within a particle spacing per edge (a block holds whole layers), with the cap on diffuse
//! particles scaled to the particle count ([`scaled_cap`]); scenes 2 and 3 then run at its
//! floor of one per fluid particle. Scene 1's 38.4 m block holds 38 layers at its paper
//! spacing of 1 m: 184,832 fluid particles against the printed 1.887·10⁵.

use crate::scene::{Block, Body, Diffuse, Domain, KindSpec, Output, Scene, ShapeKind, Simulation};
use sph_diffuse::Rule;

/// A preset: its name, what it is, the default and the paper's particle radius.
pub struct Preset {
    pub name: &'static str,
    pub about: &'static str,
    pub default_radius: f32,
    pub paper_radius: f32,
    build: fn(f32) -> Scene,
}

impl Preset {
    /// The scene at particle radius `r`.
    pub fn scene(&self, r: f32) -> Scene {
        (self.build)(r)
    }
}

pub const PRESETS: &[Preset] = &[
    Preset {
        name: "dam-break-sphere",
        about: "scene 1 (Figure 1): a dam break hits a static sphere",
        default_radius: 1.0,
        paper_radius: 0.5,
        build: |r| scene_one(r, "dam-break-sphere", sphere_obstacle()),
    },
    Preset {
        name: "dam-break-cylinder",
        about: "scene 1 (Figures 10, 11): a dam break hits a static cylinder",
        default_radius: 1.0,
        paper_radius: 0.5,
        build: |r| scene_one(r, "dam-break-cylinder", cylinder_obstacle()),
    },
    Preset {
        name: "moving-cylinders",
        about: "scene 2: a dam break hits two movable cylinders",
        default_radius: 1.0,
        paper_radius: 0.25,
        build: moving_cylinders,
    },
    Preset {
        name: "falling-bodies",
        about: "scene 3 (Figure 14): nine bodies of different shapes fall into a pool",
        default_radius: 0.75,
        paper_radius: 0.025,
        build: falling_bodies,
    },
    Preset {
        name: "dam-break",
        about: "the reference dam break of the benchmark (4 × 3 × 1.5 m tank, 59,319 particles)",
        default_radius: 0.0125,
        paper_radius: 0.0125,
        build: reference_dam_break,
    },
];

/// The preset called `name`.
pub fn find(name: &str) -> Option<&'static Preset> {
    PRESETS.iter().find(|p| p.name == name)
}

/// The names of all presets, for messages.
pub fn names() -> String {
    PRESETS
        .iter()
        .map(|p| p.name)
        .collect::<Vec<_>>()
        .join(", ")
}

fn simulation(r: f32, gravity: f32, duration: f64) -> Simulation {
    Simulation {
        particle_radius: r,
        support_radius: None,
        rest_density: 1000.0,
        gravity: [0.0, -gravity, 0.0],
        viscosity: 0.02,
        kinematic_viscosity: None,
        boundary_kinematic_viscosity: None,
        boundary_viscosity: None,
        body_viscosity: None,
        speed_of_sound: None,
        duration,
        fps: 30.0,
        max_dt: None,
        solver: "wcsph".into(),
        dfsph: None,
    }
}

fn body(name: &str, shape: ShapeKind, position: [f32; 3]) -> Body {
    Body {
        name: name.into(),
        shape,
        radius: None,
        half_extents: None,
        half_height: None,
        tube_radius: None,
        points: None,
        file: None,
        scale: None,
        position,
        rotation: [0.0; 3],
        velocity: [0.0; 3],
        dynamic: false,
        density: None,
    }
}

/// The paper's cap on live diffuse particles, for a run at radius `r` of a scene whose paper
/// size is `r_paper` and whose fluid has `fluid` particles at `r`: scaled with the particle
/// count, `cap·(r_paper/r)³`, so a coarser run keeps the paper's ratio of diffuse to fluid
/// particles — but never below one per fluid particle (at its paper size scene 3 has 1,300
/// fluid particles per diffuse one, which would leave a coarse run nothing to show) nor above
/// the paper's cap.
fn scaled_cap(cap: usize, r_paper: f32, r: f32, fluid: f64) -> usize {
    let scaled = cap as f64 * (r_paper as f64 / r as f64).powi(3);
    scaled.max(fluid).min(cap as f64).round() as usize
}

/// Fluid particles a block of `volume` m³ holds at radius `r`.
fn count(volume: f64, r: f32) -> f64 {
    volume / (2.0 * r as f64).powi(3)
}

fn diffuse(v: [f32; 2], e: [f32; 2], k_max: f32, cap: usize) -> Diffuse {
    Diffuse {
        rule: Rule::Entropy,
        velocity_difference: Some(v),
        kinetic_energy: Some(e),
        wave_crest: None,
        k_max: Some(k_max),
        cap: Some(cap),
        emission_range: None,
        lifetime: None,
        coupling: None,
        seed: None,
        time_two_way: None,
        spray: None,
        foam: None,
        bubble: None,
    }
}

fn kind(k_b: Option<f32>, k_cp: f32, k_t: f32) -> Option<KindSpec> {
    Some(KindSpec {
        k_b,
        k_cp: Some(k_cp),
        k_t: Some(k_t),
    })
}

fn sphere_obstacle() -> Body {
    Body {
        radius: Some(14.0),
        ..body("sphere", ShapeKind::Sphere, [70.0, 14.0, 64.0])
    }
}

fn cylinder_obstacle() -> Body {
    Body {
        radius: Some(10.0),
        half_height: Some(20.0),
        ..body("cylinder", ShapeKind::Cylinder, [70.0, 20.0, 64.0])
    }
}

/// Scene 1 (Table 1): a 128 m tank, a 38.4 m × 38.4 m column of water across its depth,
/// gravity 25 m/s².
fn scene_one(r: f32, name: &str, obstacle: Body) -> Scene {
    Scene {
        name: Some(name.into()),
        simulation: simulation(r, 25.0, 2.0),
        domain: Domain {
            min: [0.0; 3],
            max: [128.0; 3],
        },
        fluid: vec![Block {
            min: [0.0; 3],
            max: [38.4, 38.4, 128.0],
        }],
        body: vec![obstacle],
        diffuse: Some(diffuse(
            [2.5, 10.0],
            [0.0, 60.0],
            200.0,
            scaled_cap(990_000, 0.5, r, count(38.4 * 38.4 * 128.0, r)),
        )),
        output: Output::default(),
    }
}

/// Scene 2 (Table 2): a 240 m tank, a 33 × 64 × 96 m block against one wall, two dynamic
/// cylinders in its path.
fn moving_cylinders(r: f32) -> Scene {
    let cylinder = |name: &str, z: f32| Body {
        radius: Some(5.0),
        half_height: Some(10.0),
        dynamic: true,
        density: Some(500.0),
        ..body(name, ShapeKind::Cylinder, [70.0, 10.0, z])
    };
    let cap = scaled_cap(650_000, 0.25, r, count(33.0 * 64.0 * 96.0, r));
    let mut d = diffuse([1.5, 5.0], [2.0, 7.0], 30.0, cap);
    d.emission_range = Some([20.0, 20.0]);
    d.spray = kind(None, 0.0, 0.5);
    d.foam = kind(None, 0.5, 1.0);
    d.bubble = kind(Some(5.6), 0.5, 0.33);
    Scene {
        name: Some("moving-cylinders".into()),
        simulation: simulation(r, 9.8, 4.0),
        domain: Domain {
            min: [0.0; 3],
            max: [240.0; 3],
        },
        fluid: vec![Block {
            min: [0.0, 0.0, 72.0],
            max: [33.0, 64.0, 168.0],
        }],
        body: vec![
            cylinder("cylinder-left", 100.0),
            cylinder("cylinder-right", 140.0),
        ],
        diffuse: Some(d),
        output: Output::default(),
    }
}

/// Scene 3 (Table 3): a 96 × 10 × 96 m pool centred on a 240 m tank's floor, gravity
/// 50 m/s², nine dynamic bodies dropped into it.
fn falling_bodies(r: f32) -> Scene {
    let dynamic = |b: Body, density: f32, rotation: [f32; 3]| Body {
        dynamic: true,
        density: Some(density),
        rotation,
        ..b
    };
    let octahedron = vec![
        [5.0, 0.0, 0.0],
        [-4.0, 0.0, 0.0],
        [0.0, 5.0, 0.0],
        [0.0, -3.5, 0.0],
        [0.0, 0.0, 4.5],
        [0.0, 0.0, -4.0],
    ];
    let bodies = vec![
        dynamic(
            Body {
                half_extents: Some([4.0, 3.0, 5.0]),
                ..body("box", ShapeKind::Box, [96.0, 26.0, 96.0])
            },
            600.0,
            [20.0, 30.0, 0.0],
        ),
        dynamic(
            Body {
                radius: Some(4.0),
                ..body("sphere", ShapeKind::Sphere, [120.0, 30.0, 96.0])
            },
            400.0,
            [0.0; 3],
        ),
        dynamic(
            Body {
                radius: Some(3.0),
                half_height: Some(5.0),
                ..body("cylinder", ShapeKind::Cylinder, [144.0, 24.0, 96.0])
            },
            800.0,
            [90.0, 0.0, 20.0],
        ),
        dynamic(
            Body {
                radius: Some(2.5),
                half_height: Some(4.0),
                ..body("capsule", ShapeKind::Capsule, [96.0, 32.0, 120.0])
            },
            700.0,
            [0.0, 0.0, 60.0],
        ),
        dynamic(
            Body {
                radius: Some(4.0),
                half_height: Some(4.0),
                ..body("cone", ShapeKind::Cone, [120.0, 22.0, 120.0])
            },
            500.0,
            [180.0, 0.0, 15.0],
        ),
        dynamic(
            Body {
                radius: Some(5.0),
                tube_radius: Some(1.8),
                ..body("torus", ShapeKind::Torus, [144.0, 28.0, 120.0])
            },
            900.0,
            [30.0, 0.0, 0.0],
        ),
        dynamic(
            Body {
                points: Some(octahedron),
                ..body("gem", ShapeKind::Convex, [96.0, 24.0, 144.0])
            },
            1500.0,
            [10.0, 45.0, 0.0],
        ),
        dynamic(
            Body {
                half_extents: Some([6.0, 1.0, 4.0]),
                ..body("plate", ShapeKind::Box, [120.0, 34.0, 144.0])
            },
            300.0,
            [-15.0, 0.0, 10.0],
        ),
        dynamic(
            Body {
                radius: Some(2.5),
                ..body("pebble", ShapeKind::Sphere, [144.0, 30.0, 144.0])
            },
            2500.0,
            [0.0; 3],
        ),
    ];
    // The basin holding the pool: four static walls, 4 m thick, rising 6 m above the water.
    let wall = |name: &str, position: [f32; 3], half_extents: [f32; 3]| Body {
        half_extents: Some(half_extents),
        ..body(name, ShapeKind::Box, position)
    };
    let mut bodies = bodies;
    bodies.extend([
        wall("basin-west", [70.0, 8.0, 120.0], [2.0, 8.0, 52.0]),
        wall("basin-east", [170.0, 8.0, 120.0], [2.0, 8.0, 52.0]),
        wall("basin-south", [120.0, 8.0, 70.0], [48.0, 8.0, 2.0]),
        wall("basin-north", [120.0, 8.0, 170.0], [48.0, 8.0, 2.0]),
    ]);
    let cap = scaled_cap(550_000, 0.025, r, count(96.0 * 10.0 * 96.0, r));
    let mut d = diffuse([2.0, 8.0], [2.0, 8.0], 30.0, cap);
    d.emission_range = Some([8.5, 8.5]);
    d.spray = kind(None, 0.0, 0.67);
    d.foam = kind(None, 0.6, 1.0);
    d.bubble = kind(Some(0.3), 0.6, 0.33);
    Scene {
        name: Some("falling-bodies".into()),
        simulation: simulation(r, 50.0, 4.0),
        domain: Domain {
            min: [0.0; 3],
            max: [240.0; 3],
        },
        fluid: vec![Block {
            min: [72.0, 0.0, 72.0],
            max: [168.0, 10.0, 168.0],
        }],
        body: bodies,
        diffuse: Some(d),
        output: Output::default(),
    }
}

/// The reference dam break (the SPlisHSPlasH `DamBreakModel` geometry): a 4 × 3 × 1.5 m tank
/// (x, y up, z) with a cube of water in the corner at the origin. The cube's edge is
/// `⌊1 m / 2r⌋ − 1` particle spacings, which gives SPlisHSPlasH's 39³ = 59,319 particles at
/// `r = 0.0125` m.
fn reference_dam_break(r: f32) -> Scene {
    let d = 2.0 * r;
    let per_edge = ((1.0 / d + 1e-4).floor() - 1.0).max(1.0);
    let edge = per_edge * d;
    Scene {
        name: Some("dam-break".into()),
        simulation: simulation(r, 9.81, 1.0),
        domain: Domain {
            min: [0.0; 3],
            max: [4.0, 3.0, 1.5],
        },
        fluid: vec![Block {
            min: [0.0; 3],
            max: [edge, edge, edge],
        }],
        body: Vec::new(),
        diffuse: Some(diffuse(
            REFERENCE_VELOCITY_DIFFERENCE,
            REFERENCE_KINETIC_ENERGY,
            30.0,
            650_000,
        )),
        output: Output::default(),
    }
}

/// The reference dam break's velocity-difference thresholds: scene 2's (1.5 to 5) scaled as
/// its speeds, by the square root of the columns' heights (Froude), `√(1 m / 64 m)` = 1/8,
/// since eq. 13 sums velocities.
pub const REFERENCE_VELOCITY_DIFFERENCE: [f32; 2] = [1.5 / 8.0, 5.0 / 8.0];

/// The reference dam break's kinetic-energy thresholds: scene 2's (2 to 7 J/kg) scaled as
/// energies per unit mass, by the columns' heights, 1/64.
pub const REFERENCE_KINETIC_ENERGY: [f32; 2] = [2.0 / 64.0, 7.0 / 64.0];

/// The benchmark's fluid: the reference dam break at radius `r`, without output frames.
pub fn reference_dam_break_config(r: f32) -> Result<sph_core::Config, crate::scene::SceneError> {
    let mut config = reference_dam_break(r)
        .resolve("dam-break", std::path::Path::new("."))?
        .fluid;
    config.frame_interval = None;
    Ok(config)
}
