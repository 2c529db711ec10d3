//! The frame types a recording holds: what one output frame of a run writes, and what the
//! reader gives back. Plain arrays, so that `io` depends on no solver crate.

use serde::{Deserialize, Serialize};

/// Fluid particles of one frame. `positions` is always present; the other columns are
/// present when they were recorded (see [`FluidFields`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FluidFrame {
    /// Positions (m).
    pub positions: Vec<[f32; 3]>,
    /// Velocities (m/s).
    pub velocities: Option<Vec<[f32; 3]>>,
    /// Densities (kg/m³).
    pub densities: Option<Vec<f32>>,
    /// Pressures (Pa).
    pub pressures: Option<Vec<f32>>,
}

/// Which fluid columns a recording keeps besides the positions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FluidFields {
    /// `vx, vy, vz`.
    pub velocity: bool,
    /// `density`.
    pub density: bool,
    /// `pressure`.
    pub pressure: bool,
}

impl FluidFields {
    /// Every column.
    pub const ALL: Self = Self {
        velocity: true,
        density: true,
        pressure: true,
    };

    /// Positions only: the smallest files.
    pub const POSITIONS: Self = Self {
        velocity: false,
        density: false,
        pressure: false,
    };

    /// Parses a comma-separated list of `position`, `velocity`, `density`, `pressure`
    /// (`position` may be left out; it is always recorded). The error names the bad entry.
    pub fn parse(list: &str) -> Result<Self, String> {
        let mut f = Self::POSITIONS;
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match name {
                "position" => {}
                "velocity" => f.velocity = true,
                "density" => f.density = true,
                "pressure" => f.pressure = true,
                other => {
                    return Err(format!(
                        "unknown fluid field `{other}` (known: position, velocity, density, \
                         pressure)"
                    ));
                }
            }
        }
        Ok(f)
    }

    /// Bytes per fluid point per frame before compression.
    pub fn bytes_per_point(&self) -> usize {
        4 * (3 + 3 * self.velocity as usize + self.density as usize + self.pressure as usize)
    }
}

/// The kind of a diffuse particle, by its number of fluid neighbours (scheme.md §3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum DiffuseKind {
    /// Few fluid neighbours: ballistic.
    Spray = 0,
    /// On the surface.
    Foam = 1,
    /// Inside the fluid.
    Bubble = 2,
}

impl DiffuseKind {
    /// The kind recorded as `code` (0 spray, 1 foam, 2 bubble).
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Spray),
            1 => Some(Self::Foam),
            2 => Some(Self::Bubble),
            _ => None,
        }
    }
}

/// Diffuse particles of one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DiffuseFrame {
    /// Positions (m).
    pub positions: Vec<[f32; 3]>,
    /// Velocities (m/s).
    pub velocities: Vec<[f32; 3]>,
    /// Remaining lifetimes (s).
    pub lifetimes: Vec<f32>,
    /// Kinds.
    pub kinds: Vec<DiffuseKind>,
}

/// A body's shape in its own frame, `y` up (the axis of cylinders, cones and capsules).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// A box with the given half extents (m).
    Cuboid {
        /// Half extents along x, y, z.
        half_extents: [f32; 3],
    },
    /// A sphere.
    Ball {
        /// Radius (m).
        radius: f32,
    },
    /// A cylinder along y.
    Cylinder {
        /// Half its height (m).
        half_height: f32,
        /// Radius (m).
        radius: f32,
    },
    /// A cone along y, apex up.
    Cone {
        /// Half its height (m).
        half_height: f32,
        /// Radius of the base (m).
        radius: f32,
    },
    /// A capsule along y: a cylinder capped by two half spheres.
    Capsule {
        /// Half the height of the cylindrical part (m).
        half_height: f32,
        /// Radius (m).
        radius: f32,
    },
    /// A triangle mesh.
    Mesh {
        /// Vertices (m).
        vertices: Vec<[f32; 3]>,
        /// Three vertex indices per triangle.
        triangles: Vec<[u32; 3]>,
    },
}

/// One rigid body in one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyFrame {
    /// The body's name, unique in the scene.
    pub name: String,
    /// Its shape.
    pub shape: Shape,
    /// Position of its frame's origin (m).
    pub position: [f32; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`.
    pub rotation: [f32; 4],
    /// Whether the body moves.
    pub dynamic: bool,
}

/// Live diffuse particles by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiffuseCounts {
    /// Spray particles.
    pub spray: u64,
    /// Foam particles.
    pub foam: u64,
    /// Bubbles.
    pub bubble: u64,
}

/// Milliseconds of wall time spent in each phase during one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseMs {
    /// Grid rebuild and Z-order sort.
    pub neighbours: f64,
    /// Density and pressure.
    pub density: f64,
    /// Accelerations and boundary reactions.
    pub forces: f64,
    /// Time step, integration, checks.
    pub integration: f64,
    /// Diffuse particle generation.
    pub diffuse_generation: f64,
    /// Diffuse particle advection.
    pub diffuse_advection: f64,
    /// Rigid-body coupling and Rapier.
    pub rigid_coupling: f64,
    /// Handing the previous frame to the recorder, on the simulation thread.
    pub recording: f64,
    /// The two-way cross search between fluid and diffuse particles, when it is timed (a
    /// baseline, the paper's Figure 16; not part of `frame_ms`).
    pub two_way_search: f64,
}

impl PhaseMs {
    /// The sum of all phases.
    pub fn total(&self) -> f64 {
        self.neighbours
            + self.density
            + self.forces
            + self.integration
            + self.diffuse_generation
            + self.diffuse_advection
            + self.rigid_coupling
            + self.recording
    }
}

/// Statistics of one frame: the `/stats` channel.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FrameStats {
    /// Simulated time at the end of the frame (s).
    pub time: f64,
    /// Frame number, 0 for the initial state.
    pub frame: u64,
    /// Steps taken in this frame.
    pub steps: u64,
    /// Smallest step in this frame (s).
    pub dt_min: f64,
    /// Mean step (s).
    pub dt_mean: f64,
    /// Largest step (s).
    pub dt_max: f64,
    /// Largest density error `(ρ − ρ0)/ρ0` in this frame.
    pub max_density_error: f64,
    /// Conjugate-gradient updates of DFSPH's velocity projection over the frame's steps (0
    /// with WCSPH, and in recordings made before it was recorded).
    #[serde(default)]
    pub projection_iterations: u64,
    /// Conjugate-gradient updates of DFSPH's density solve over the frame's steps.
    #[serde(default)]
    pub density_iterations: u64,
    /// Conjugate-gradient updates of DFSPH's implicit viscosity over the frame's steps.
    #[serde(default)]
    pub viscosity_iterations: u64,
    /// Fluid particles.
    pub fluid_count: u64,
    /// Live diffuse particles by kind.
    pub diffuse: DiffuseCounts,
    /// Diffuse particles emitted in this frame.
    pub emitted: u64,
    /// Diffuse particles deleted in this frame.
    pub deleted: u64,
    /// Wall time per phase in this frame.
    pub phase_ms: PhaseMs,
    /// The frame's total wall time, the sum of `phase_ms` (ms): the paper's Figure 16.
    pub frame_ms: f64,
}

/// Everything one output frame records. `log_time` of every message is `time_ns`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    /// Simulated time in nanoseconds.
    pub time_ns: u64,
    /// Fluid particles (`/fluid`).
    pub fluid: Option<FluidFrame>,
    /// Diffuse particles (`/diffuse`).
    pub diffuse: Option<DiffuseFrame>,
    /// Rigid bodies, static and dynamic (`/bodies`).
    pub bodies: Vec<BodyFrame>,
    /// The domain box as `(min, max)` (`/bodies`, drawn as lines).
    pub domain: Option<([f32; 3], [f32; 3])>,
    /// Statistics (`/stats`), written last: a frame is complete when they are read.
    pub stats: FrameStats,
}

impl Frame {
    /// Whether the frame holds `/fluid`, `/diffuse` and `/bodies` (written when there are
    /// bodies or a domain). Every frame of a recording holds the same ones.
    pub(crate) fn channels(&self) -> [bool; 3] {
        [
            self.fluid.is_some(),
            self.diffuse.is_some(),
            !self.bodies.is_empty() || self.domain.is_some(),
        ]
    }
}

/// The topics of [`Frame::channels`].
pub(crate) const FRAME_TOPICS: [&str; 3] = [
    crate::channels::FLUID,
    crate::channels::DIFFUSE,
    crate::channels::BODIES,
];

/// Seconds to the nanoseconds of a `log_time`.
pub fn seconds_to_ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}
