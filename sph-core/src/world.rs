//! The fluid world: particles, boundary, and the step of Algorithm 1, lines 2–11.

use crate::boundary::{
    BodyId, Boundary, BoundaryState, box_surface_count, rest_distance, sample_box_surface,
};
use crate::dfsph;
use crate::grid::Grid;
use crate::time_step::{cfl_time_step, cut_to_frame};
use crate::wcsph::{self, BoundaryLayer, MIN_CHUNK, Neighbourhood, Params};
use crate::{Config, ConfigError, CubicSpline, Dfsph, Solver, StepError};
use nalgebra::Vector3;
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// Wall-clock time spent in each phase of a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhaseTimes {
    /// Grid rebuild and Z-order re-sort.
    pub neighbours: Duration,
    /// Density and pressure.
    pub density: Duration,
    /// Accelerations and boundary reactions.
    pub forces: Duration,
    /// Time step, integration and checks.
    pub integration: Duration,
}

impl PhaseTimes {
    /// The sum of all phases.
    pub fn total(&self) -> Duration {
        self.neighbours + self.density + self.forces + self.integration
    }
}

impl std::ops::AddAssign for PhaseTimes {
    fn add_assign(&mut self, o: Self) {
        self.neighbours += o.neighbours;
        self.density += o.density;
        self.forces += o.forces;
        self.integration += o.integration;
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepInfo {
    /// The step size taken (s).
    pub dt: f32,
    /// Whether the step ended exactly on an output frame time.
    pub ends_frame: bool,
    /// Largest speed before the step (m/s), of the fluid particles and of the moving
    /// bodies' boundary particles: the speed the CFL condition bounds the step by.
    pub v_max: f32,
    /// Largest density error `(ρ − ρ0)/ρ0` in the step.
    pub max_density_error: f32,
    /// Conjugate-gradient updates of DFSPH's velocity projection (0 with WCSPH).
    pub projection_iterations: u32,
    /// Conjugate-gradient updates of DFSPH's constant-density solve (0 with WCSPH).
    pub density_iterations: u32,
    /// Conjugate-gradient updates of DFSPH's implicit Newtonian viscosity (0 with WCSPH or
    /// without the viscosity).
    pub viscosity_iterations: u32,
    /// Time in each phase.
    pub times: PhaseTimes,
}

/// An SPH fluid (WCSPH or DFSPH, [`Config::solver`]) in a box, with boundary bodies.
///
/// ```
/// use sph_core::{Aabb, Config, World};
/// let mut config = Config::new(0.02, Aabb::new([0.0; 3], [0.6, 0.6, 0.6]));
/// config.fluid.push(Aabb::new([0.0; 3], [0.2, 0.4, 0.2]));
/// let mut world = World::new(config).unwrap();
/// for _ in 0..10 {
///     world.step().unwrap();
/// }
/// // 0.2 m / 0.04 m = 5 particles across, 10 up.
/// assert_eq!(world.positions().len(), 5 * 10 * 5);
/// ```
#[derive(Clone, Debug)]
pub struct World {
    config: Config,
    params: Params,
    diameter: f32,
    /// How far a fluid particle may go past a domain face: to the wall layer.
    escape_margin: f32,
    domain_min: Vector3<f32>,
    domain_max: Vector3<f32>,
    positions: Vec<Vector3<f32>>,
    velocities: Vec<Vector3<f32>>,
    accelerations: Vec<Vector3<f32>>,
    densities: Vec<f32>,
    pressure_terms: Vec<f32>,
    boundary: Boundary,
    grid: Grid,
    /// The DFSPH solver's per-particle arrays; empty with WCSPH.
    solve: dfsph::Scratch,
    /// Each boundary layer's no-slip velocities at the step's start
    /// ([`wcsph::ghost_velocities`]); empty without the Newtonian boundary viscosity.
    ghosts: [Vec<Vector3<f32>>; 2],
    /// Whether `solve.projected` holds the velocities the particles moved with over the last
    /// step (after a DFSPH step; see [`World::step_velocities`]).
    displaced: bool,
    /// Whether the last DFSPH density solve stopped at its cap of iterations, which the
    /// error of a compressed step then names as a remedy.
    density_capped: bool,
    time: f64,
    steps: u64,
    frames: u64,
    failure: Option<StepError>,
    /// Whether the velocities were handed out ([`World::velocities_mut`]) since they were
    /// last checked for finite values.
    velocities_edited: bool,
}

/// The most particles a world holds, fluid or boundary: they are indexed by `u32`, and the
/// grid keeps `u32::MAX` for an empty slot.
pub const MAX_PARTICLES: usize = u32::MAX as usize - 1;

/// How far outside the domain's faces the walls sit, so that fluid filling the domain up to
/// its faces starts at rest density; a particle past the wall layer has left the domain.
fn wall_offset(config: &Config) -> f32 {
    let r = config.particle_radius;
    rest_distance(&CubicSpline::new(config.support()), 2.0 * r) - r
}

/// The explicit Newtonian viscosity's step bound `Δt ≤ VISCOUS_STEP·d²/ν` (with `d = 2r`;
/// WCSPH's, as DFSPH solves the viscosity implicitly). Monaghan
/// (1992) gives 0.125 with his smoothing length, here `d`; a Fourier analysis of this
/// Laplacian on the cubic lattice puts explicit Euler's limit at 0.14, and DFSPH's steps grew
/// unstable at 0.11 (a Taylor–Green cell at 5 cm/s with `ν` = 0.005 m²/s and `d` = 1 cm,
/// without gravity, measured 2026-12-17; stable at 0.10 and below). **\[choice\]** 0.05, half
/// of the largest step seen stable.
pub const VISCOUS_STEP: f32 = 0.05;

/// Checks fluid particles given to a world: one velocity a particle, every position and
/// velocity finite, every position within `lo..=hi`; the error names the entry.
fn check_particles(
    positions: &[Vector3<f32>],
    velocities: &[Vector3<f32>],
    lo: &Vector3<f32>,
    hi: &Vector3<f32>,
) -> Result<(), ConfigError> {
    if velocities.len() != positions.len() {
        return Err(ConfigError::new(
            "velocities",
            format!(
                "{} velocities for {} particles",
                velocities.len(),
                positions.len()
            ),
        ));
    }
    for (i, (x, v)) in positions.iter().zip(velocities).enumerate() {
        if !x.iter().all(|c| c.is_finite()) {
            return Err(ConfigError::new(format!("positions[{i}]"), "is not finite"));
        }
        if !v.iter().all(|c| c.is_finite()) {
            return Err(ConfigError::new(
                format!("velocities[{i}]"),
                "is not finite",
            ));
        }
        if (0..3).any(|a| x[a] < lo[a] || x[a] > hi[a]) {
            return Err(ConfigError::new(
                format!("positions[{i}]"),
                format!("({}, {}, {}) is outside the domain", x.x, x.y, x.z),
            ));
        }
    }
    Ok(())
}

/// Refuses saved walls (body 0) that are not the ones `config` samples: another count of
/// particles or another box than [`wall_box`] at spacing `2r` (a state whose domain,
/// particle radius or support radius was edited, or whose `walls` was switched on).
fn check_saved_walls(config: &Config, walls: Option<&[Vector3<f32>]>) -> Result<(), ConfigError> {
    let (min, max) = wall_box(config);
    let count = box_surface_count(min, max, 2.0 * config.particle_radius);
    let Some(walls) = walls.filter(|w| !w.is_empty()) else {
        return Err(ConfigError::new(
            "walls",
            "is on, but the state holds no walls",
        ));
    };
    let (lo, hi) = walls.iter().fold(
        (Vector3::repeat(f32::MAX), Vector3::repeat(f32::MIN)),
        |(lo, hi), x| (lo.inf(x), hi.sup(x)),
    );
    let tolerance = 1e-3 * config.particle_radius;
    let same_box =
        (0..3).all(|a| (lo[a] - min[a]).abs() <= tolerance && (hi[a] - max[a]).abs() <= tolerance);
    if walls.len() as f64 != count || !same_box {
        return Err(ConfigError::new(
            "walls",
            format!(
                "the state's walls ({} particles from {:?} to {:?}) are not the ones of its \
                 domain, particle_radius and support_radius ({count} from {min:?} to {max:?}): \
                 a saved state's domain and particle sizes cannot be changed",
                walls.len(),
                [lo.x, lo.y, lo.z],
                [hi.x, hi.y, hi.z]
            ),
        ));
    }
    Ok(())
}

/// The box whose surface the walls sample: the domain grown by [`wall_offset`].
fn wall_box(config: &Config) -> ([f32; 3], [f32; 3]) {
    let offset = wall_offset(config);
    (
        config.domain.min.map(|m| m - offset),
        config.domain.max.map(|m| m + offset),
    )
}

/// Particles along each axis of [`sample_block`]'s lattice, `⌊L/2r⌋`, as floats so that a
/// block far too large for the radius does not overflow.
fn block_lattice(min: [f32; 3], max: [f32; 3], particle_radius: f32) -> [f64; 3] {
    let d = 2.0 * particle_radius;
    std::array::from_fn(|a| (((max[a] - min[a]) / d + 1e-4).floor() as f64).max(0.0))
}

/// Fluid particle centres filling `block` on a lattice of spacing `2r`, the first layer `r`
/// inside each face: `⌊L/2r⌋` particles along an edge of length `L`.
///
/// # Panics
/// If `particle_radius` is not positive and finite, or the block holds more than
/// [`MAX_PARTICLES`] particles ([`World::planned_particles`] counts them beforehand).
pub fn sample_block(min: [f32; 3], max: [f32; 3], particle_radius: f32) -> Vec<Vector3<f32>> {
    assert!(
        particle_radius.is_finite() && particle_radius > 0.0,
        "sample_block: particle radius {particle_radius} is not positive and finite"
    );
    let count = block_lattice(min, max, particle_radius)
        .iter()
        .product::<f64>();
    assert!(
        count <= MAX_PARTICLES as f64,
        "sample_block: {count:.3e} particles, more than MAX_PARTICLES"
    );
    let d = 2.0 * particle_radius;
    let n = block_lattice(min, max, particle_radius).map(|n| n as usize);
    let mut points = Vec::with_capacity(n[0] * n[1] * n[2]);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                points.push(Vector3::new(
                    min[0] + particle_radius + i as f32 * d,
                    min[1] + particle_radius + j as f32 * d,
                    min[2] + particle_radius + k as f32 * d,
                ));
            }
        }
    }
    points
}

/// Everything a [`World`] needs to continue bit-identically: the configuration with its
/// resolved speed of sound, the particles in their current (Z-sorted) order, the boundary,
/// and the clock. Grids, densities and forces are rebuilt from these at the next step exactly
/// as they would have been. Serialise it with any serde format.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct WorldState {
    config: Config,
    speed_of_sound: f32,
    positions: Vec<Vector3<f32>>,
    velocities: Vec<Vector3<f32>>,
    /// DFSPH's pressures (`p/ρ²`), where the next step's solve starts; empty with WCSPH,
    /// whose pressures follow from the positions.
    #[serde(default)]
    pressures: Vec<f32>,
    /// DFSPH's last implicit viscosity change, where the next solve starts; empty with WCSPH,
    /// without a Newtonian viscosity and before the first step.
    #[serde(default)]
    viscous_warm_start: Vec<Vector3<f32>>,
    boundary: BoundaryState,
    time: f64,
    steps: u64,
    frames: u64,
}

impl World {
    /// The state to checkpoint (see [`WorldState`]).
    pub fn state(&self) -> WorldState {
        WorldState {
            config: self.config.clone(),
            speed_of_sound: self.params.speed_of_sound,
            positions: self.positions.clone(),
            velocities: self.velocities.clone(),
            pressures: match self.config.solver {
                Solver::Wcsph => Vec::new(),
                Solver::Dfsph(_) => self.pressure_terms.clone(),
            },
            viscous_warm_start: self.solve.viscous.warm.clone(),
            boundary: self.boundary.state(),
            time: self.time,
            steps: self.steps,
            frames: self.frames,
        }
    }

    /// A world that continues from `state` exactly as the world it was taken from would.
    /// What a step computes and the state does not hold reads differently until the next
    /// step: the densities are `ρ0`, and the pressures, accelerations, DFSPH's
    /// [`World::step_velocities`] and the bodies' forces those of no step; the next step
    /// computes them all again from the state, as the original's did. Renderers and the
    /// diffuse pass should read a restored world after a step.
    pub fn from_state(state: WorldState) -> Result<Self, ConfigError> {
        let pressures_fit = match state.config.solver {
            Solver::Wcsph => state.pressures.is_empty(),
            Solver::Dfsph(_) => state.pressures.len() == state.positions.len(),
        };
        let warm_fits = match state.config.solver {
            Solver::Wcsph => state.viscous_warm_start.is_empty(),
            Solver::Dfsph(_) => {
                state.viscous_warm_start.is_empty()
                    || state.viscous_warm_start.len() == state.positions.len()
            }
        };
        if state.velocities.len() != state.positions.len() || !pressures_fit || !warm_fits {
            return Err(ConfigError::new(
                "state",
                "particle arrays of different lengths",
            ));
        }
        state.boundary.check()?;
        if let Some(i) = state.pressures.iter().position(|p| !p.is_finite()) {
            return Err(ConfigError::new(
                "pressures",
                format!(
                    "particle {i}'s pressure {} is not finite",
                    state.pressures[i]
                ),
            ));
        }
        if let Some(i) =
            (state.viscous_warm_start.iter()).position(|v| !v.iter().all(|c| c.is_finite()))
        {
            return Err(ConfigError::new(
                "viscous_warm_start",
                format!(
                    "particle {i}'s {:?} is not finite",
                    state.viscous_warm_start[i]
                ),
            ));
        }
        // Steps end frames by cutting the step to the next frame's end: a clock already past
        // it (a state whose `frame_interval` was edited) would never end one.
        if let Some(interval) = state.config.frame_interval
            && (state.time.is_nan()
                || state.time > (state.frames + 1) as f64 * interval * (1.0 + 1e-9))
        {
            return Err(ConfigError::new(
                "frame_interval",
                format!(
                    "the state's time {} s is past the end of its frame {} at this interval",
                    state.time,
                    state.frames + 1
                ),
            ));
        }
        let mut config = state.config;
        config.speed_of_sound = Some(state.speed_of_sound);
        let mut world = Self::build(
            config,
            state.positions,
            state.velocities,
            Some(state.boundary),
        )?;
        if !state.pressures.is_empty() {
            world.pressure_terms = state.pressures;
        }
        world.solve.viscous.warm = state.viscous_warm_start;
        world.time = state.time;
        world.steps = state.steps;
        world.frames = state.frames;
        Ok(world)
    }

    /// The fluid particles [`World::new`] samples in `config`'s blocks and the particles of
    /// its walls (none when `walls` is off), counted without sampling them: as floats, so
    /// that a radius far too small for the scene gives a count rather than an overflow.
    /// Bodies later take away the fluid they overlap and add their own boundary particles.
    pub fn planned_particles(config: &Config) -> (f64, f64) {
        let r = config.particle_radius;
        let fluid = config
            .fluid
            .iter()
            .map(|b| block_lattice(b.min, b.max, r).iter().product::<f64>())
            .sum();
        let walls = if config.walls {
            let (min, max) = wall_box(config);
            box_surface_count(min, max, 2.0 * r)
        } else {
            0.0
        };
        (fluid, walls)
    }

    /// A world whose fluid fills the configuration's `fluid` blocks, at rest.
    pub fn new(config: Config) -> Result<Self, ConfigError> {
        config.validate()?;
        let (fluid, _) = Self::planned_particles(&config);
        if fluid.is_nan() || fluid > MAX_PARTICLES as f64 {
            return Err(ConfigError::new(
                "particle_radius",
                format!(
                    "the fluid blocks would hold {fluid:.3e} particles at {}, more than the \
                     {MAX_PARTICLES} a world can index",
                    config.particle_radius
                ),
            ));
        }
        let mut positions = Vec::new();
        for (k, block) in config.fluid.iter().enumerate() {
            let pts = sample_block(block.min, block.max, config.particle_radius);
            if pts.is_empty() {
                return Err(ConfigError::new(
                    format!("fluid[{k}]"),
                    "block is thinner than one particle diameter on some axis",
                ));
            }
            positions.extend(pts);
        }
        let n = positions.len();
        Self::build(config, positions, vec![Vector3::zeros(); n], None)
    }

    /// A world with the given fluid particles (an engine's own sampling). The configuration's
    /// `fluid` blocks are ignored, neither checked nor kept (the world's [`World::config`]
    /// has none). Every particle has the mass `ρ0·(2r)³`, so the particles must sample the
    /// fluid at its rest density: about one per `(2r)³`, no two closer than about `2r`, and
    /// at least `r` inside the domain's walls, as [`sample_block`](crate::sample_block)
    /// places them. Closer ones start compressed (a particle given twice, a lattice finer than
    /// `2r`), and past `max_density_error` the first step fails with
    /// [`StepError::DensityError`]. With DFSPH, the first step treats the particles' density
    /// error as their sampling's and moves them out of it without keeping a velocity (as for
    /// [`World::new`]'s lattice); particles taken mid-flow from another simulation should
    /// come with a checkpoint ([`World::from_state`]) instead.
    pub fn with_fluid(
        config: Config,
        positions: Vec<Vector3<f32>>,
        velocities: Vec<Vector3<f32>>,
    ) -> Result<Self, ConfigError> {
        let config = Config {
            fluid: Vec::new(),
            ..config
        };
        Self::build(config, positions, velocities, None)
    }

    /// A world over the given particles, in the given order when the boundary is `saved`
    /// (a checkpoint), re-sorted along the Z-order curve otherwise.
    fn build(
        config: Config,
        positions: Vec<Vector3<f32>>,
        velocities: Vec<Vector3<f32>>,
        saved: Option<BoundaryState>,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        // A saved state's walls are not sampled again: one whose domain, particle radius or
        // support radius was edited would keep the old ones, spaced for another fluid.
        if let Some(state) = &saved
            && config.walls
        {
            check_saved_walls(&config, state.static_body(0))?;
        }
        if positions.is_empty() {
            return Err(ConfigError::new("fluid", "there is no fluid particle"));
        }
        let domain_min = Vector3::from(config.domain.min);
        let domain_max = Vector3::from(config.domain.max);
        // New particles must lie inside the domain; a saved world's may also lie in the
        // wall layer, where a step leaves them ([`World::step`]'s own check).
        let margin = if saved.is_some() {
            wall_offset(&config).max(config.particle_radius)
        } else {
            0.0
        };
        check_particles(
            &positions,
            &velocities,
            &domain_min.add_scalar(-margin),
            &domain_max.add_scalar(margin),
        )?;
        let r = config.particle_radius;
        let h = config.support();
        let d = 2.0 * r;
        let rest_density = config.rest_density;
        let gravity = Vector3::from(config.gravity);
        // What set the speed of sound, for an error it causes: the setting, or the motion
        // it was estimated from.
        let mut sound_from = "speed_of_sound";
        let speed_of_sound = match config.speed_of_sound {
            Some(c) => c,
            None => {
                let g = gravity.norm();
                let fall = if g > 0.0 {
                    let up = -gravity / g;
                    let corners = (0..8).map(|k| {
                        Vector3::new(
                            if k & 1 == 0 {
                                domain_min.x
                            } else {
                                domain_max.x
                            },
                            if k & 2 == 0 {
                                domain_min.y
                            } else {
                                domain_max.y
                            },
                            if k & 4 == 0 {
                                domain_min.z
                            } else {
                                domain_max.z
                            },
                        )
                    });
                    let floor = corners.map(|c| c.dot(&up)).fold(f32::MAX, f32::min);
                    let top = positions
                        .iter()
                        .map(|x| x.dot(&up))
                        .fold(f32::MIN, f32::max);
                    (2.0 * g * (top - floor).max(0.0)).sqrt()
                } else {
                    0.0
                };
                let v0 = velocities.iter().map(|v| v.norm()).fold(0.0, f32::max);
                let v_max = fall.max(v0);
                sound_from = if fall >= v0 { "gravity" } else { "velocities" };
                if v_max <= 0.0 {
                    return Err(ConfigError::new(
                        "speed_of_sound",
                        "must be given when there is neither gravity nor initial velocity \
                         to estimate it from",
                    ));
                }
                10.0 * v_max
            }
        };
        // The viscous step bound must stay above the least step: below it the steps would be
        // `dt_min` regardless and the explicit term unstable.
        if let Some(bound) = config.viscous_step_bound()
            && bound < config.dt_min
            && config.solver == Solver::Wcsph
        {
            let (field, nu) = config.binding_viscosity();
            return Err(ConfigError::new(
                field,
                format!(
                    "{nu} m²/s needs steps of at most {bound:.3e} s for particles {d} m across \
                     ({VISCOUS_STEP}·d²/ν), below the least step, {} s: lower it below {:.3e} \
                     m²/s or use larger particles",
                    config.dt_min,
                    VISCOUS_STEP * d * d / config.dt_min
                ),
            ));
        }
        // DFSPH's implicit solve, in single precision, holds up to `νΔt/d²` ≈ 10⁵.
        if matches!(config.solver, Solver::Dfsph(_)) {
            let (field, nu) = config.binding_viscosity();
            let g = gravity.norm();
            let step = if g > 0.0 {
                config.dt_max.min(dfsph::STEP_BOUND * (d / g).sqrt())
            } else {
                config.dt_max
            };
            let stiffness = nu * step / (d * d);
            if stiffness > dfsph::IMPLICIT_VISCOSITY_LIMIT {
                return Err(ConfigError::new(
                    field,
                    format!(
                        "{nu} m²/s with steps of up to {step:.3e} s for particles {d} m across \
                         gives νΔt/d² = {stiffness:.3e}, past the {:.0e} to which DFSPH's \
                         implicit viscosity stays accurate: lower it below {:.3e} m²/s, lower \
                         max_dt or use larger particles",
                        dfsph::IMPLICIT_VISCOSITY_LIMIT,
                        dfsph::IMPLICIT_VISCOSITY_LIMIT * d * d / step
                    ),
                ));
            }
        }
        // The particle mass, ρ0² (pressures enter as p/ρ²) and the pressure stiffness ρ0·c²/7
        // must be normal numbers in f32, or the first step fails on a non-finite value that
        // names no setting.
        let stiffness = rest_density * speed_of_sound * speed_of_sound / 7.0;
        let density_fits =
            (rest_density * d * d * d).is_normal() && (rest_density * rest_density).is_normal();
        if !density_fits || !stiffness.is_normal() {
            // A density that fits with a speed of sound that does not: blame what set that.
            let field = if density_fits {
                sound_from
            } else {
                "rest_density"
            };
            return Err(ConfigError::new(
                field,
                format!(
                    "rest_density {rest_density} kg/m³ with a speed of sound of {speed_of_sound} \
                     m/s and particles {d} m across is out of single precision's range"
                ),
            ));
        }
        let kernel = CubicSpline::new(h);
        let params = Params {
            kernel,
            h,
            h2: h * h,
            mass: rest_density * d * d * d,
            rest_density,
            stiffness: rest_density * speed_of_sound * speed_of_sound / 7.0,
            speed_of_sound,
            alpha: config.viscosity,
            nu: config.kinematic_viscosity,
            nu_boundary: config.boundary_kinematic_viscosity,
            alpha_boundary: config.boundary_viscosity,
            alpha_body: config.body_viscosity,
            gravity,
        };
        let wall_offset = wall_offset(&config);
        let resort = saved.is_none();
        let mut boundary = match saved {
            Some(state) => Boundary::from_state(state, h),
            None => Boundary::new(h),
        };
        if config.walls && resort {
            let (min, max) = wall_box(&config);
            let count = box_surface_count(min, max, d);
            if count.is_nan() || count > MAX_PARTICLES as f64 {
                return Err(ConfigError::new(
                    "particle_radius",
                    format!(
                        "the domain's walls would hold {count:.3e} particles at {}, more than \
                         the {MAX_PARTICLES} a world can index",
                        config.particle_radius
                    ),
                ));
            }
            let walls = sample_box_surface(min, max, d);
            boundary.add_body(&walls, false, &kernel);
        }
        let n = positions.len();
        let mut world = Self {
            config,
            params,
            diameter: d,
            escape_margin: wall_offset.max(r),
            domain_min,
            domain_max,
            positions,
            velocities,
            accelerations: vec![Vector3::zeros(); n],
            densities: vec![rest_density; n],
            pressure_terms: vec![0.0; n],
            boundary,
            grid: Grid::new(h),
            solve: dfsph::Scratch::default(),
            ghosts: Default::default(),
            displaced: false,
            density_capped: false,
            time: 0.0,
            steps: 0,
            frames: 0,
            failure: None,
            velocities_edited: false,
        };
        if matches!(world.config.solver, Solver::Dfsph(_)) {
            world.solve.resize(n);
        }
        world.sort_and_rebuild(resort);
        Ok(world)
    }

    /// Adds a boundary body sampled as `points` (world coordinates), at spacing `2r` as
    /// the `sph-rigid-couple` crate's sampler places them. Fluid within
    /// about `2r` of the points is left where it is and compressed at the next step, which
    /// fails as a [`StepError::DensityError`] if the body was placed in the fluid: remove the
    /// fluid it overlaps first ([`World::remove_fluid`]; `Coupling::add_body` does). A movable body's
    /// particles keep the order given; they are then moved by its owner through
    /// [`World::body_motion_mut`], and the fluid's force on them is read from
    /// [`Boundary::body_forces`]. A static body's particles are stored in Z-order instead
    /// (see [`Boundary::body_positions`]).
    pub fn add_boundary_body(
        &mut self,
        points: &[Vector3<f32>],
        movable: bool,
    ) -> Result<BodyId, ConfigError> {
        if points.is_empty() {
            return Err(ConfigError::new("body", "has no boundary particle"));
        }
        if let Some(k) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(ConfigError::new(
                format!("body.points[{k}]"),
                "is not finite",
            ));
        }
        let id = self.boundary.add_body(points, movable, &self.params.kernel);
        self.refresh_boundary();
        Ok(id)
    }

    /// Removes body `id`'s boundary particles, so the fluid no longer feels it; every other
    /// body keeps its id. Removing a body twice does nothing. Fails for the domain's walls
    /// and for an id this world did not hand out.
    pub fn remove_boundary_body(&mut self, id: BodyId) -> Result<(), ConfigError> {
        if id.0 >= self.boundary.body_count() {
            return Err(ConfigError::new(
                "body",
                format!("no body {} was added to this world", id.0),
            ));
        }
        if self.walls() == Some(id) {
            return Err(ConfigError::new(
                "body",
                "the domain's walls cannot be removed",
            ));
        }
        self.boundary.remove_body(id);
        self.refresh_boundary();
        Ok(())
    }

    /// How far inside a solid's surface its boundary particles belong: `rest_distance − r`.
    ///
    /// Fluid at rest keeps its first layer [`rest_distance`] from a layer of boundary
    /// particles, that is `r` (a particle radius) outside a surface lying `rest_distance − r`
    /// in front of the layer. The domain's walls are sampled this far outside its faces; a
    /// body sampled this far inside its own surface displaces exactly its own volume, which is
    /// what makes buoyancy come out right.
    pub fn boundary_inset(&self) -> f32 {
        rest_distance(&self.params.kernel, self.diameter) - self.config.particle_radius
    }

    /// Positions and velocities of a movable body's boundary particles, to be overwritten
    /// with its new pose before the next step. The boundary grid is rebuilt at the next step
    /// or [`World::refresh_boundary`], whichever comes first.
    ///
    /// # Panics
    /// If the body is static, or this world never handed out `id` ([`BodyId`]).
    pub fn body_motion_mut(&mut self, id: BodyId) -> (&mut [Vector3<f32>], &mut [Vector3<f32>]) {
        self.boundary.body_motion_mut(id)
    }

    /// Rebuilds the boundary grid after bodies moved, so that [`World::boundary`] is current
    /// for passes that run between steps (the diffuse pass). [`World::step`] does this itself
    /// when needed.
    pub fn refresh_boundary(&mut self) {
        self.boundary.update_grid();
    }

    /// Adds fluid particles between steps (an emitter's, an engine's own inflow), at the
    /// positions and velocities given; they take part from the next step on. Like
    /// [`World::with_fluid`]'s, each has the mass `ρ0·(2r)³`, so they must sample the fluid
    /// at its rest density, about `2r` apart and as far from the fluid and the boundary
    /// already there: a particle placed closer starts compressed and is pushed out at the
    /// next step. The speed of sound stays the one the world was built with (set
    /// [`Config::speed_of_sound`] for fluid that will enter faster or fall farther than the
    /// first fluid, or WCSPH compresses it by about `(v/c)²`). The particles are re-sorted
    /// with the rest at once, so no index is returned. Fails, adding nothing, if a position
    /// or velocity is not finite, a position lies outside the domain, the two lists differ in
    /// length, or the world would hold more than [`MAX_PARTICLES`]; the error names the
    /// entry.
    pub fn add_fluid(
        &mut self,
        positions: &[Vector3<f32>],
        velocities: &[Vector3<f32>],
    ) -> Result<(), ConfigError> {
        check_particles(positions, velocities, &self.domain_min, &self.domain_max)?;
        if positions.is_empty() {
            return Ok(());
        }
        if positions.len() > MAX_PARTICLES - self.positions.len() {
            return Err(ConfigError::new(
                "positions",
                format!(
                    "{} more particles would make {}, more than the {MAX_PARTICLES} a world can \
                     index",
                    positions.len(),
                    self.positions.len() as u64 + positions.len() as u64
                ),
            ));
        }
        let n = self.positions.len() + positions.len();
        self.positions.extend_from_slice(positions);
        self.velocities.extend_from_slice(velocities);
        self.accelerations.resize(n, Vector3::zeros());
        // Until their first step the new particles read the rest density and no pressure.
        self.densities.resize(n, self.config.rest_density);
        self.pressure_terms.resize(n, 0.0);
        // The last step's velocities of the fluid already there are kept (the diffuse pass
        // reads them); the new particles moved with none but their own.
        if self.displaced {
            self.solve.projected.extend_from_slice(velocities);
        }
        if !self.solve.viscous.warm.is_empty() {
            self.solve.viscous.warm.resize(n, Vector3::zeros());
        }
        if matches!(self.config.solver, Solver::Dfsph(_)) {
            self.solve.resize(n);
        }
        self.sort_and_rebuild(true);
        Ok(())
    }

    /// Removes the fluid particles for which `inside(x)` holds (e.g. those a newly placed
    /// body overlaps); returns how many. Fails, removing nothing, if no particle would be
    /// left.
    pub fn remove_fluid(
        &mut self,
        inside: impl Fn(&Vector3<f32>) -> bool + Sync,
    ) -> Result<usize, ConfigError> {
        let keep: Vec<bool> = self.positions.par_iter().map(|x| !inside(x)).collect();
        let kept = keep.iter().filter(|&&k| k).count();
        if kept == 0 {
            return Err(ConfigError::new("fluid", "no fluid particle would be left"));
        }
        let removed = keep.len() - kept;
        if removed == 0 {
            return Ok(0);
        }
        fn retain<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
            let mut k = keep.iter();
            v.retain(|_| *k.next().unwrap());
        }
        retain(&mut self.positions, &keep);
        retain(&mut self.velocities, &keep);
        retain(&mut self.accelerations, &keep);
        retain(&mut self.densities, &keep);
        retain(&mut self.pressure_terms, &keep);
        self.displaced = false;
        self.solve.viscous.warm.clear();
        if matches!(self.config.solver, Solver::Dfsph(_)) {
            self.solve.resize(self.positions.len());
        }
        self.sort_and_rebuild(true);
        Ok(removed)
    }

    /// The boundary particles of all bodies (the domain's walls are body 0 when `walls`);
    /// the fluid's force on a movable body's particles in the last step is
    /// [`Boundary::body_forces`].
    pub fn boundary(&self) -> &Boundary {
        &self.boundary
    }

    /// The configuration the world was built from.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Fluid particle positions (m). The order changes at each Z-order re-sort.
    pub fn positions(&self) -> &[Vector3<f32>] {
        &self.positions
    }

    /// Fluid particle velocities (m/s).
    pub fn velocities(&self) -> &[Vector3<f32>] {
        &self.velocities
    }

    /// Fluid particle velocities to change between steps (an engine's own forcing: an impulse,
    /// wind, an emitter's jet); the next step starts from them. In the order of
    /// [`World::positions`], which a step may re-sort. The speed of sound stays the one the
    /// world was built with, so WCSPH compresses the fluid by about `(v/c)²` (1% at a tenth of
    /// it). Read [`World::step_velocities`] (the diffuse pass does) before changing these:
    /// under WCSPH they are the same array.
    pub fn velocities_mut(&mut self) -> &mut [Vector3<f32>] {
        self.velocities_edited = true;
        &mut self.velocities
    }

    /// The velocities the particles moved with over the last step, `(x(t+Δt) − x(t))/Δt` to
    /// rounding (m/s): the velocity the paper's eq. 23 asks of the fluid. Under WCSPH's
    /// symplectic Euler they are [`World::velocities`]. Under DFSPH the positions move with
    /// the whole of the density solve's velocity change, of which the velocities keep only
    /// [`crate::dfsph::DRIFT_KEPT`], so the two differ by the rest of it. Before the first
    /// step, after it (its density correction relaxes the starting lattice, keeping none of
    /// its change, and is no motion of the fluid) and after [`World::remove_fluid`] (which a
    /// coupled body's placement calls), the velocities. Adding or removing a boundary body
    /// changes nothing of the fluid's last step, so it leaves them as they were.
    pub fn step_velocities(&self) -> &[Vector3<f32>] {
        if self.displaced {
            &self.solve.projected
        } else {
            &self.velocities
        }
    }

    /// Fluid particle accelerations of the last step (m/s²).
    pub fn accelerations(&self) -> &[Vector3<f32>] {
        &self.accelerations
    }

    /// Fluid densities of the last step (kg/m³).
    pub fn densities(&self) -> &[f32] {
        &self.densities
    }

    /// Fluid pressures of the last step (Pa). With WCSPH the equation of state of
    /// [`World::densities`], evaluated here rather than stored (4 bytes a particle), the same
    /// values the step used; with DFSPH the velocity projection's pressure, which is what
    /// holds the fluid up (the density solve's only corrects the drift of a step).
    pub fn pressures(&self) -> impl ExactSizeIterator<Item = f32> + '_ {
        let (rho0, b) = (self.params.rest_density, self.params.stiffness);
        let dfsph = matches!(self.config.solver, Solver::Dfsph(_));
        self.densities
            .iter()
            .zip(&self.pressure_terms)
            .map(move |(&d, &k)| {
                if dfsph {
                    k * d * d
                } else {
                    wcsph::tait_pressure(d, rho0, b)
                }
            })
    }

    /// Mass of one fluid particle, `ρ0·(2r)³` (kg).
    pub fn particle_mass(&self) -> f32 {
        self.params.mass
    }

    /// The speed of sound in force (m/s).
    pub fn speed_of_sound(&self) -> f32 {
        self.params.speed_of_sound
    }

    /// The kernel.
    pub fn kernel(&self) -> &CubicSpline {
        &self.params.kernel
    }

    /// The grid over the fluid particles' current positions, for neighbour queries by code
    /// that runs after a step (diffuse particles, for one).
    pub fn fluid_grid(&self) -> &Grid {
        &self.grid
    }

    /// The body that holds the domain's walls, if `walls` is on.
    pub fn walls(&self) -> Option<BodyId> {
        self.config.walls.then_some(BodyId(0))
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Output frames completed (steps that ended on a frame time).
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Advances by one adaptive step (Algorithm 1, lines 2–11): density and pressure,
    /// accelerations, a CFL step cut to the next frame time, symplectic Euler (velocity, then
    /// position with the new velocity), then the neighbour grid over the new positions. With
    /// DFSPH the pressure comes from its two solves instead ([`crate::dfsph`]).
    pub fn step(&mut self) -> Result<StepInfo, StepError> {
        if let Some(e) = &self.failure {
            return Err(e.clone());
        }
        self.check_inputs()?;
        let result = self.try_step();
        if let Err(e) = &result {
            self.failure = Some(e.clone());
        }
        result
    }

    /// Steps until the next output frame time; returns the steps.
    ///
    /// # Panics
    /// If the configuration has no `frame_interval`.
    pub fn advance_frame(&mut self) -> Result<Vec<StepInfo>, StepError> {
        assert!(
            self.config.frame_interval.is_some(),
            "advance_frame needs Config::frame_interval"
        );
        let mut infos = Vec::new();
        loop {
            let info = self.step()?;
            infos.push(info);
            if info.ends_frame {
                return Ok(infos);
            }
        }
    }

    /// Refuses, without failing the world, values written between steps that are not
    /// finite ([`StepError::NonFiniteInput`]): a NaN velocity once failed the world for good,
    /// and a body's NaN position was named as a fluid particle's velocity. Only what was
    /// handed out since the last check is looked at.
    fn check_inputs(&mut self) -> Result<(), StepError> {
        let refuse = |body, particle, quantity| StepError::NonFiniteInput {
            step: self.steps,
            time: self.time,
            body,
            particle,
            quantity,
        };
        if self.velocities_edited
            && let Some(i) = self
                .velocities
                .par_iter()
                .position_first(|v| !v.iter().all(|c| c.is_finite()))
        {
            return Err(refuse(None, i, "velocity"));
        }
        if let Some((body, k, quantity)) = self.boundary.check_motion() {
            return Err(refuse(Some(body.index()), k, quantity));
        }
        self.velocities_edited = false;
        Ok(())
    }

    fn try_step(&mut self) -> Result<StepInfo, StepError> {
        let mut times = PhaseTimes::default();
        let t0 = Instant::now();
        self.refresh_boundary();
        times.neighbours = t0.elapsed();
        let info = match self.config.solver {
            Solver::Wcsph => self.wcsph_step(&mut times)?,
            Solver::Dfsph(settings) => self.dfsph_step(settings, &mut times)?,
        };
        let t3 = Instant::now();
        let resort = self.steps.is_multiple_of(self.config.sort_interval as u64);
        self.sort_and_rebuild(resort);
        times.neighbours += t3.elapsed();
        Ok(StepInfo { times, ..info })
    }

    /// The WCSPH step: density and pressure, accelerations, CFL step, symplectic Euler.
    fn wcsph_step(&mut self, times: &mut PhaseTimes) -> Result<StepInfo, StepError> {
        let t0 = Instant::now();
        self.update_ghosts();
        let nb = neighbourhood(&self.grid, &self.boundary, &self.ghosts);
        wcsph::density_pressure(
            &self.params,
            &nb,
            &self.positions,
            &mut self.densities,
            &mut self.pressure_terms,
        );
        let max_density_error = self.check_densities()?;
        let t1 = Instant::now();
        times.density = t1 - t0;

        let (a_max, v_fluid_max) = wcsph::accelerations(
            &self.params,
            &nb,
            &self.positions,
            &self.velocities,
            &self.densities,
            &self.pressure_terms,
            true,
            &mut self.accelerations,
        );
        if self.boundary.has_movable() {
            react_on_bodies(
                &self.params,
                &self.grid,
                &mut self.boundary,
                &self.positions,
                &self.velocities,
                &self.densities,
                &self.pressure_terms,
                &[],
                &self.ghosts[Boundary::MOVING],
            );
        }
        let t2 = Instant::now();
        times.forces = t2 - t1;

        // A moving body's particles must not cross more of the fluid in a step than a fluid
        // particle may: their speed enters the CFL condition too.
        let v_max = v_fluid_max.max(self.boundary.max_movable_speed());
        let (dt, ends_frame) = self.step_size(self.params.speed_of_sound, v_max, a_max, 0.0);
        self.integrate(dt, ends_frame, false)?;
        times.integration = t2.elapsed();
        Ok(StepInfo {
            dt,
            ends_frame,
            v_max,
            max_density_error,
            projection_iterations: 0,
            density_iterations: 0,
            viscosity_iterations: 0,
            times: PhaseTimes::default(),
        })
    }

    /// The DFSPH step in the split form of [`crate::dfsph`]: density, the solver's geometry
    /// and the neighbour lists at the current positions; the step size; gravity, viscosity
    /// and the last step's pressure (the warm start, on the projection's particles only) in
    /// WCSPH's force pass; the velocity projection; the density solve; the body reactions;
    /// then the positions with the final velocities, of which the density solve's share is
    /// kept only in part.
    fn dfsph_step(
        &mut self,
        settings: Dfsph,
        times: &mut PhaseTimes,
    ) -> Result<StepInfo, StepError> {
        let t0 = Instant::now();
        self.update_ghosts();
        let p = &self.params;
        let nb = neighbourhood(&self.grid, &self.boundary, &self.ghosts);
        dfsph::density_geometry(
            p,
            &nb,
            &self.positions,
            &mut self.densities,
            &mut self.solve,
        );
        let max_density_error = self.check_densities()?;
        let t1 = Instant::now();
        times.density = t1 - t0;

        // Incompressible: the step is bounded by the flow's speed, by gravity's acceleration
        // (Ihmsen et al. 2010's conditions without the speed of sound) and by the measured
        // bound of the split solve.
        let v_max = max_speed(&self.velocities).max(self.boundary.max_movable_speed());
        let g = self.params.gravity.norm();
        let (dt, ends_frame) = self.step_size(0.0, v_max, g, max_density_error);
        let p = &self.params;
        // The Newtonian viscosity is solved implicitly below; the force pass leaves it out.
        let implicit = p.nu > 0.0 || p.nu_boundary > 0.0;
        let explicit = Params {
            nu: 0.0,
            nu_boundary: 0.0,
            ..p.clone()
        };
        let forces = if implicit { &explicit } else { p };
        let solve = &mut self.solve;
        let (x, v) = (&self.positions, &mut self.velocities);
        solve.start_velocity.copy_from_slice(v);
        let geometry = &solve.geometry;
        self.pressure_terms
            .par_iter_mut()
            .zip(geometry.par_iter())
            .with_min_len(MIN_CHUNK)
            .for_each(|(k, geo)| {
                if !geo.interior {
                    *k = 0.0;
                }
            });
        wcsph::accelerations(
            forces,
            &nb,
            x,
            v,
            &self.densities,
            &self.pressure_terms,
            false,
            &mut self.accelerations,
        );
        dfsph::add_fluid_forces(
            forces,
            solve,
            x,
            v,
            &self.densities,
            &self.pressure_terms,
            &mut self.accelerations,
        );
        v.par_iter_mut()
            .zip(self.accelerations.par_iter())
            .with_min_len(MIN_CHUNK)
            .for_each(|(v, a)| *v += a * dt);
        let mut viscosity_iterations = 0;
        if implicit {
            let walls = p.nu_boundary > 0.0;
            solve.resize_viscous(x.len(), walls);
            if walls {
                dfsph::viscous_walls(p, &nb, x, &self.densities, solve);
            }
            viscosity_iterations = dfsph::viscosity_solve(
                p,
                solve,
                x,
                &self.densities,
                v,
                walls,
                dt,
                dfsph::VISCOSITY_MAX_ITERATIONS,
            );
        }
        let mut fields = dfsph::Fields {
            density: &self.densities,
            v,
            dv: &mut self.accelerations,
        };
        let projection_iterations = dfsph::solve(
            p,
            &mut fields,
            Some(&mut self.pressure_terms),
            solve,
            dfsph::Constraint::Divergence,
            dt,
            settings.velocity_tolerance,
            1,
            settings.max_iterations,
        );
        solve.projected.copy_from_slice(fields.v);
        let density_iterations = dfsph::solve(
            p,
            &mut fields,
            None,
            solve,
            dfsph::Constraint::Density,
            dt,
            if self.steps == 0 {
                settings
                    .density_tolerance
                    .min(dfsph::START_DENSITY_TOLERANCE)
            } else {
                settings.density_tolerance
            },
            0,
            settings.max_iterations,
        );
        self.density_capped = density_iterations >= settings.max_iterations;
        if self.boundary.has_movable() {
            // The bodies feel the pressure the fluid keeps, and the wall friction at the
            // step's start velocities, which the force pass gave the fluid.
            let kept = self.drift_kept();
            let solve = &mut self.solve;
            let (pressure, start_velocity, viscous) =
                solve.body_pressure(&self.pressure_terms, kept);
            react_on_bodies(
                p,
                &self.grid,
                &mut self.boundary,
                x,
                start_velocity,
                &self.densities,
                pressure,
                if implicit { viscous } else { &[] },
                &self.ghosts[Boundary::MOVING],
            );
        }
        let t2 = Instant::now();
        times.forces = t2 - t1;
        self.integrate(dt, ends_frame, true)?;
        times.integration = t2.elapsed();
        Ok(StepInfo {
            dt,
            ends_frame,
            v_max,
            max_density_error,
            projection_iterations,
            density_iterations,
            viscosity_iterations,
            times: PhaseTimes::default(),
        })
    }

    /// Each boundary layer's no-slip velocities from the fluid's current positions and
    /// velocities, where the Newtonian boundary viscosity needs them.
    fn update_ghosts(&mut self) {
        if self.params.nu_boundary <= 0.0 {
            return;
        }
        for (k, layer) in self.boundary.layers().iter().enumerate() {
            wcsph::ghost_velocities(
                &self.params,
                &self.grid,
                &self.positions,
                &self.velocities,
                layer.grid(),
                layer.positions(),
                layer.velocities(),
                &mut self.ghosts[k],
            );
        }
    }

    /// Fails the step if a density is not finite or exceeds the configured bound; returns the
    /// largest density error.
    fn check_densities(&self) -> Result<f32, StepError> {
        let rho0 = self.params.rest_density;
        if let Some(i) = first_non_finite(&self.densities) {
            return Err(self.non_finite(i, "density"));
        }
        let (max_err, worst) = self
            .densities
            .par_iter()
            .enumerate()
            .with_min_len(MIN_CHUNK)
            .map(|(i, &d)| (d, i))
            .reduce(|| (f32::MIN, 0), max_by_value);
        let max_density_error = (max_err - rho0) / rho0;
        if max_density_error > self.config.max_density_error {
            return Err(StepError::DensityError {
                step: self.steps,
                time: self.time,
                particle: worst,
                error_percent: 100.0 * max_density_error,
                bound_percent: 100.0 * self.config.max_density_error,
                remedy: match self.config.solver {
                    Solver::Wcsph => "lower dt_max (scene: max_dt) or raise speed_of_sound",
                    // More iterations help only a solve that ran out of them.
                    Solver::Dfsph(_) if self.density_capped => {
                        "lower dt_max (scene: max_dt) or raise solver.max_iterations \
                         (scene: simulation.dfsph.max_iterations)"
                    }
                    Solver::Dfsph(_) => "lower dt_max (scene: max_dt)",
                },
            });
        }
        Ok(max_density_error)
    }

    /// The share of the density solve's velocity change that DFSPH's velocities keep:
    /// [`dfsph::DRIFT_KEPT`], except in a world's first step, which keeps none of it and
    /// solves to [`dfsph::START_DENSITY_TOLERANCE`] (or to `max_iterations`). That solve
    /// removes the starting
    /// lattice's own compression (about 0.5% in the layers along walls, where the lattice and
    /// the walls' sampling do not match), not one the flow made, so it is a correction of
    /// positions alone. Kept in part, it became a velocity of that error over `Δt`, and
    /// left to later steps by the usual tolerance, it became one there: in the first 3.3 ms
    /// step of scene 2 at `r` = 2 m the fluid reached 3.4 m/s (0.43 on average), and with
    /// only this step's share dropped 2.6 m/s in the next, against `g·Δt` = 0.033 m/s
    /// (2026-12-17, found by a review).
    fn drift_kept(&self) -> f32 {
        if self.steps == 0 {
            0.0
        } else {
            dfsph::DRIFT_KEPT
        }
    }

    /// The CFL step for signal speed `c + v_max` and acceleration `a_max`, with DFSPH's
    /// bound `Δt ≤ λ·√(d/|g|)` ([`crate::dfsph`]), DFSPH's shortening by the density error
    /// `density_error` the step starts with ([`dfsph::ERROR_GUARD`]; WCSPH passes 0) and the
    /// viscous bound, cut to the next frame time.
    fn step_size(&self, c: f32, v_max: f32, a_max: f32, density_error: f32) -> (f32, bool) {
        let mut dt = cfl_time_step(
            self.config.cfl,
            self.diameter,
            c,
            v_max,
            a_max,
            self.config.dt_min,
            self.config.dt_max,
        );
        let g = self.params.gravity.norm();
        if matches!(self.config.solver, Solver::Dfsph(_)) && g > 0.0 {
            let bound = dfsph::STEP_BOUND * (self.diameter / g).sqrt();
            dt = dt.min(bound.max(self.config.dt_min));
        }
        if density_error > dfsph::ERROR_GUARD {
            dt = (dt * dfsph::ERROR_GUARD / density_error).max(self.config.dt_min);
        }
        if let Some(bound) = self.config.viscous_step_bound()
            && self.config.solver == Solver::Wcsph
        {
            // The explicit viscous term's stability (DFSPH solves it implicitly).
            dt = dt.min(bound.max(self.config.dt_min));
        }
        match self.config.frame_interval {
            Some(interval) => cut_to_frame(self.time, dt, (self.frames + 1) as f64 * interval),
            None => (dt, false),
        }
    }

    /// Moves the particles and advances the clock. WCSPH's symplectic Euler updates the
    /// velocity from the acceleration first. DFSPH's velocities are final already
    /// (`solved`): the positions move with them, then only [`dfsph::DRIFT_KEPT`] of the
    /// density solve's change stays in them, and the reported acceleration becomes the
    /// step's whole change of velocity over `dt`. Checks the result in the same pass: the
    /// first particle (lowest index) with a non-finite velocity, with a non-finite position,
    /// and outside the domain and its wall layer.
    fn integrate(&mut self, dt: f32, ends_frame: bool, solved: bool) -> Result<(), StepError> {
        let margin = self.escape_margin;
        let (lo, hi) = (
            self.domain_min.add_scalar(-margin),
            self.domain_max.add_scalar(margin),
        );
        let finite = |x: &Vector3<f32>| x.iter().all(|c| c.is_finite());
        let first = |a: Option<usize>, b: Option<usize>| match (a, b) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        if solved {
            let kept = self.drift_kept();
            // The velocities to keep, into `projected`; swapped with the velocities after the
            // positions have moved with the whole change, which `projected` then holds.
            let v = &self.velocities;
            self.solve
                .projected
                .par_iter_mut()
                .enumerate()
                .with_min_len(MIN_CHUNK)
                .for_each(|(i, p)| *p += (v[i] - *p) * kept);
        }
        let (start, kept) = (&self.solve.start_velocity, &self.solve.projected);
        let (bad_v, bad_x, outside) = self
            .velocities
            .par_iter_mut()
            .zip(self.positions.par_iter_mut())
            .zip(self.accelerations.par_iter_mut())
            .enumerate()
            .with_min_len(MIN_CHUNK)
            .fold(
                || (None, None, None),
                |(bv, bx, out), (i, ((v, x), a))| {
                    if solved {
                        *x += *v * dt;
                        *a = (kept[i] - start[i]) / dt;
                    } else {
                        *v += *a * dt;
                        *x += *v * dt;
                    }
                    let leaves = (0..3).any(|a| x[a] < lo[a] || x[a] > hi[a]);
                    (
                        first(bv, (!finite(v)).then_some(i)),
                        first(bx, (!finite(x)).then_some(i)),
                        first(out, leaves.then_some(i)),
                    )
                },
            )
            .reduce(
                || (None, None, None),
                |a, b| (first(a.0, b.0), first(a.1, b.1), first(a.2, b.2)),
            );
        if solved {
            std::mem::swap(&mut self.velocities, &mut self.solve.projected);
        }
        // The first step's density correction relaxes the starting lattice (`drift_kept`):
        // not motion, so the velocities it leaves are the step's.
        self.displaced = solved && self.steps > 0;
        if let Some(i) = bad_v {
            return Err(self.non_finite(i, "velocity"));
        }
        if let Some(i) = bad_x {
            return Err(self.non_finite(i, "position"));
        }
        if let Some(i) = outside {
            let x = self.positions[i];
            return Err(StepError::LeftDomain {
                step: self.steps,
                time: self.time,
                particle: i,
                position: [x.x, x.y, x.z],
            });
        }
        self.steps += 1;
        if ends_frame {
            self.frames += 1;
            self.time = self.frames as f64 * self.config.frame_interval.unwrap_or(0.0);
        } else {
            self.time += dt as f64;
        }
        Ok(())
    }

    fn non_finite(&self, particle: usize, quantity: &'static str) -> StepError {
        StepError::NonFinite {
            step: self.steps,
            time: self.time,
            particle,
            quantity,
        }
    }

    /// Rebuilds the fluid grid over the current positions; with `resort`, first re-orders the
    /// particle arrays along the grid's Z-order so that neighbours sit close in memory.
    fn sort_and_rebuild(&mut self, resort: bool) {
        // The boundary first: the static grid's sort scratch is freed before the fluid's is
        // allocated, so the two never add up to the peak.
        self.boundary.update_grid();
        if !resort {
            self.grid.build(&self.positions);
            return;
        }
        // Every per-particle array, so that the last step's densities and accelerations still
        // belong to the particles they are read with: in place along the permutation's
        // cycles, all arrays in one walk, the permutation's own scratch marking the places
        // done.
        let mut perm = self.grid.build_sorted(&self.positions);
        let (x, v, a) = (
            &mut self.positions,
            &mut self.velocities,
            &mut self.accelerations,
        );
        let (d, pt) = (&mut self.densities, &mut self.pressure_terms);
        // DFSPH's step velocities, when a step left them (an empty slice otherwise).
        let u: &mut [Vector3<f32>] = if self.displaced {
            &mut self.solve.projected
        } else {
            &mut []
        };
        let moved = !u.is_empty();
        // The implicit viscosity's warm start, when a step left one.
        let w: &mut [Vector3<f32>] = &mut self.solve.viscous.warm;
        let warm = !w.is_empty();
        for start in 0..perm.len() {
            if perm.is_marked(start) {
                continue;
            }
            let first = (x[start], v[start], a[start], d[start], pt[start]);
            let first_u = if moved { u[start] } else { Vector3::zeros() };
            let first_w = if warm { w[start] } else { Vector3::zeros() };
            let mut k = start;
            loop {
                perm.mark(k);
                let src = perm.source(k);
                if src == start {
                    (x[k], v[k], a[k], d[k], pt[k]) = first;
                    if moved {
                        u[k] = first_u;
                    }
                    if warm {
                        w[k] = first_w;
                    }
                    break;
                }
                (x[k], v[k], a[k], d[k], pt[k]) = (x[src], v[src], a[src], d[src], pt[src]);
                if moved {
                    u[k] = u[src];
                }
                if warm {
                    w[k] = w[src];
                }
                k = src;
            }
        }
    }
}

/// The grids a step's passes read.
fn neighbourhood<'a>(
    grid: &'a Grid,
    boundary: &'a Boundary,
    ghosts: &'a [Vec<Vector3<f32>>; 2],
) -> Neighbourhood<'a> {
    let layers = boundary.layers();
    let layer = |k: usize| BoundaryLayer {
        grid: layers[k].grid(),
        x: layers[k].positions(),
        v: layers[k].velocities(),
        volume: layers[k].volumes(),
        ghost: &ghosts[k],
    };
    Neighbourhood {
        fluid: grid,
        boundary: [layer(Boundary::STATIC), layer(Boundary::MOVING)],
    }
}

/// The fluid's pressure and friction forces on the movable bodies' particles
/// ([`wcsph::boundary_reactions`]), from the fluid at positions `x` and velocities `v` with
/// pressure terms `pressure`, into the moving layer's force column (`v_newtonian`: the fluid
/// velocities of the Newtonian term, empty for `v`; `ghost`: the layer's no-slip
/// velocities, empty without the Newtonian boundary viscosity).
#[allow(clippy::too_many_arguments)]
fn react_on_bodies(
    p: &Params,
    fluid_grid: &Grid,
    boundary: &mut Boundary,
    x: &[Vector3<f32>],
    v: &[Vector3<f32>],
    density: &[f32],
    pressure: &[f32],
    v_newtonian: &[Vector3<f32>],
    ghost: &[Vector3<f32>],
) {
    let (grid, bx, bv, bvol, forces) = boundary.layer_mut(Boundary::MOVING).reaction_parts();
    wcsph::boundary_reactions(
        p,
        grid,
        fluid_grid,
        x,
        v,
        density,
        pressure,
        v_newtonian,
        bx,
        bv,
        ghost,
        bvol,
        forces,
    );
}

/// The largest speed among `v`.
fn max_speed(v: &[Vector3<f32>]) -> f32 {
    v.par_iter()
        .with_min_len(MIN_CHUNK)
        .map(|v| v.norm_squared())
        .reduce(|| 0.0, f32::max)
        .sqrt()
}

fn max_by_value(a: (f32, usize), b: (f32, usize)) -> (f32, usize) {
    // Ties go to the lower index, so the result does not depend on how work was split.
    if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
        b
    } else {
        a
    }
}

fn first_non_finite(v: &[f32]) -> Option<usize> {
    v.par_iter().position_first(|x| !x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Aabb;

    /// Water at rest in a closed tank stays at rest through DFSPH's first steps: no speed
    /// beyond the free fall `g·t` that the solve's free surface allows. The starting
    /// lattice is 0.74% compressed along the walls here; its correction once stayed in the
    /// velocities, 1.33 m/s at most and 0.60 m/s on average after the first 3.3 ms step
    /// (`g·t` = 0.033 m/s), lasting for steps. At `d` = 1 m the correction over `Δt` is large
    /// beside `g·Δt`, as in the paper's scenes at their default sizes.
    #[test]
    fn dfsph_water_at_rest_starts_without_spurious_speed() {
        let mut config = Config::new(0.5, Aabb::new([0.0; 3], [10.0, 20.0, 10.0]));
        config.fluid = vec![Aabb::new([0.0; 3], [10.0, 10.0, 10.0])];
        config.frame_interval = Some(1.0 / 300.0);
        config.solver = Solver::Dfsph(Default::default());
        let mut world = World::new(config).unwrap();
        let n = world.positions().len() as f32;
        for _ in 0..3 {
            world.step().unwrap();
            let gt = 9.81 * world.time() as f32;
            let speeds = world.velocities().iter().map(|v| v.norm());
            let max = speeds.clone().fold(0.0, f32::max);
            let mean = speeds.sum::<f32>() / n;
            println!(
                "t {:.4} s: max {max:.4}, mean {mean:.4} m/s; g·t {gt:.4}",
                world.time()
            );
            assert!(
                max <= 1.1 * gt && mean <= gt,
                "max {max}, mean {mean} against g·t {gt}"
            );
        }
    }

    /// DFSPH's implicit viscosity starts each solve from the last one's change, which the
    /// state carries (with the particles in their re-sorted order): a viscous world restored
    /// mid-run continues exactly; restored without it, it would not.
    #[test]
    fn a_viscous_dfsph_state_restores_its_warm_start_and_continues_exactly() {
        let mut config = Config::new(0.02, Aabb::new([0.0; 3], [0.6, 0.5, 0.3]));
        config.fluid = vec![Aabb::new([0.0; 3], [0.3, 0.3, 0.3])];
        config.kinematic_viscosity = 0.02;
        config.boundary_kinematic_viscosity = 0.01;
        config.solver = Solver::Dfsph(Default::default());
        let mut world = World::new(config).unwrap();
        let mut updates = 0;
        for _ in 0..8 {
            updates += world.step().unwrap().viscosity_iterations;
        }
        assert!(
            updates > 8,
            "{updates} viscosity updates: nothing to warm-start"
        );
        let state = world.state();
        assert_eq!(state.viscous_warm_start.len(), world.positions().len());
        let mut restored = World::from_state(state.clone()).expect("restores");
        let mut cold = state;
        cold.viscous_warm_start.clear();
        let mut cold = World::from_state(cold).expect("restores");
        let (mut warm_updates, mut cold_updates) = (0, 0);
        for _ in 0..5 {
            warm_updates += world.step().unwrap().viscosity_iterations;
            restored.step().unwrap();
            cold_updates += cold.step().unwrap().viscosity_iterations;
        }
        assert_eq!(world.positions(), restored.positions());
        assert_eq!(world.velocities(), restored.velocities());
        assert_ne!(
            world.velocities(),
            cold.velocities(),
            "the warm start made no difference"
        );
        println!("5 steps: {warm_updates} updates warm, {cold_updates} cold-started");
        assert!(
            warm_updates < cold_updates,
            "{warm_updates} against {cold_updates}"
        );
        // It stays with its particles through the re-sort, here of the arrays reversed.
        let mut w = World::from_state(world.state()).unwrap();
        let key = |x: &Vector3<f32>| x.map(f32::to_bits);
        let before: std::collections::HashMap<_, _> = w
            .positions
            .iter()
            .zip(&w.solve.viscous.warm)
            .map(|(x, c)| (key(x), *c))
            .collect();
        w.positions.reverse();
        w.velocities.reverse();
        w.solve.viscous.warm.reverse();
        w.sort_and_rebuild(true);
        assert!(
            w.positions
                .iter()
                .zip(&w.solve.viscous.warm)
                .all(|(x, c)| before[&key(x)] == *c)
        );
        // A warm start of the wrong length is refused.
        let mut state = world.state();
        state.viscous_warm_start.pop();
        assert!(World::from_state(state).is_err());
    }

    /// A step leaves particles in the wall layer, just outside the domain's faces; a world
    /// saved then restores and continues exactly (restoring once refused such a state, so an
    /// interrupted run could not be resumed).
    #[test]
    fn a_state_with_particles_in_the_wall_layer_restores_and_continues_exactly() {
        // The reference dam break at eight times its particle radius.
        let mut config = Config::new(0.1, Aabb::new([0.0; 3], [4.0, 3.0, 1.5]));
        config.fluid = vec![Aabb::new([0.0; 3], [1.0, 1.0, 1.0])];
        let mut world = World::new(config).unwrap();
        let (lo, hi) = (world.domain_min, world.domain_max);
        let outside = |w: &World| {
            w.positions()
                .iter()
                .any(|x| (0..3).any(|a| x[a] < lo[a] || x[a] > hi[a]))
        };
        let mut steps = 0;
        while !outside(&world) {
            world.step().unwrap();
            steps += 1;
            assert!(steps < 2000, "no particle reached the wall layer");
        }
        let mut restored = World::from_state(world.state()).expect("restores");
        for _ in 0..5 {
            world.step().unwrap();
            restored.step().unwrap();
        }
        assert_eq!(world.positions(), restored.positions());
        assert_eq!(world.velocities(), restored.velocities());
        // Past the wall layer is still refused.
        let mut state = world.state();
        state.positions[0].y = lo.y - 2.0 * world.escape_margin;
        let Err(e) = World::from_state(state) else {
            panic!("restored a particle past the walls")
        };
        assert_eq!(e.field, "positions[0]");
        println!("a particle entered the wall layer after {steps} steps");
    }

    /// A state whose frame interval was shortened under a clock already past the new frame's
    /// end is refused by name: its steps would never end a frame, and `advance_frame` would
    /// not return.
    #[test]
    fn a_state_past_its_frame_end_is_refused() {
        let mut config = Config::new(0.05, Aabb::new([0.0; 3], [1.0, 1.0, 0.5]));
        config.fluid = vec![Aabb::new([0.0; 3], [0.4, 0.4, 0.4])];
        config.frame_interval = Some(0.01);
        let mut world = World::new(config).unwrap();
        world.advance_frame().unwrap();
        world.advance_frame().unwrap();
        world.step().unwrap();
        assert!(World::from_state(world.state()).is_ok());
        let mut state = world.state();
        state.config.frame_interval = Some(0.004);
        let Err(e) = World::from_state(state) else {
            panic!("restored a clock past its frame's end")
        };
        assert_eq!(e.field, "frame_interval");
    }

    /// A state whose domain, particle radius or support radius was edited, or whose walls
    /// were switched on, is refused by name: its saved walls are spaced and placed for the
    /// old configuration. Without walls a state is taken as it is.
    #[test]
    fn a_state_with_walls_of_another_configuration_is_refused() {
        let mut config = Config::new(0.05, Aabb::new([0.0; 3], [1.0, 1.0, 0.5]));
        config.fluid = vec![Aabb::new([0.0; 3], [0.4, 0.4, 0.4])];
        let mut world = World::new(config.clone()).unwrap();
        world.step().unwrap();
        assert!(World::from_state(world.state()).is_ok());
        let edits: [fn(&mut Config); 4] = [
            |c| c.particle_radius = 0.04,
            |c| c.support_radius = Some(0.25),
            |c| c.domain.max[0] = 1.2,
            |c| c.domain.min[1] = -0.1,
        ];
        for edit in edits {
            let mut state = world.state();
            edit(&mut state.config);
            let Err(e) = World::from_state(state) else {
                panic!("restored walls of another configuration")
            };
            assert_eq!(e.field, "walls", "{e}");
        }
        let open = World::new(Config {
            walls: false,
            ..config
        })
        .unwrap();
        let mut state = open.state();
        state.config.walls = true;
        assert_eq!(World::from_state(state).unwrap_err().field, "walls");
    }

    /// A saved boundary no world could have written is refused by name: bodies whose
    /// particles overlap or leave a gap, a body moved to the other layer, values that are not
    /// finite, and DFSPH's pressures too. (An overlapping range was taken, and a later call
    /// panicked out of bounds; an infinite volume failed the next step naming a fluid
    /// particle.) A state with a removed body restores.
    #[test]
    fn a_state_with_an_impossible_boundary_is_refused() {
        let mut config = Config::new(0.05, Aabb::new([0.0; 3], [1.0, 1.0, 0.5]));
        config.fluid = vec![Aabb::new([0.0; 3], [0.4, 0.4, 0.4])];
        config.solver = Solver::Dfsph(Default::default());
        let mut world = World::new(config).unwrap();
        let [a, b, c] = [0.5_f32, 0.7, 0.85].map(|x| {
            let points = sample_box_surface([x, 0.05, 0.05], [x + 0.1, 0.2, 0.2], 0.1);
            world.add_boundary_body(&points, true).unwrap()
        });
        world.remove_boundary_body(b).unwrap();
        world.step().unwrap();
        let good = world.state();
        World::from_state(good.clone()).expect("restores");
        let c_start = good.boundary.bodies[c.index()].range.start;
        type Edit = fn(&mut WorldState, usize);
        let edits: [(Edit, &str); 9] = [
            (
                |s, c| s.boundary.bodies[c].range.start -= 1,
                "boundary.bodies[3].range",
            ),
            (
                |s, c| s.boundary.bodies[c].range.start += 1,
                "boundary.bodies[3].range",
            ),
            (
                |s, _| s.boundary.bodies[1].layer = 0,
                "boundary.bodies[1].range",
            ),
            (
                |s, k| s.boundary.layers[1].positions[k].x = f32::NAN,
                "boundary.layers[1].positions",
            ),
            (
                |s, k| s.boundary.layers[1].velocities[k].y = f32::INFINITY,
                "boundary.layers[1].velocities",
            ),
            (
                |s, k| s.boundary.layers[0].volumes[k] = f32::INFINITY,
                "boundary.layers[0].volumes",
            ),
            (|s, k| s.pressures[k] = f32::NAN, "pressures"),
            // A removed body's range reversed, or past its layer (both panicked when sliced).
            (
                |s, _| s.boundary.bodies[2].range = std::ops::Range { start: 9, end: 4 },
                "boundary.bodies[2].range",
            ),
            (
                |s, _| s.boundary.bodies[2].range = 900..900,
                "boundary.bodies[2].range",
            ),
        ];
        for (edit, field) in edits {
            let mut state = good.clone();
            edit(
                &mut state,
                if field.ends_with("range") {
                    c.index()
                } else {
                    c_start
                },
            );
            let Err(e) = World::from_state(state) else {
                panic!("restored an impossible boundary ({field})")
            };
            assert_eq!(e.field, field, "{e}");
        }
        assert_eq!(a.index(), 1);
    }

    /// A body removed from a world leaves nothing behind: the world steps bit for bit as one
    /// it was never added to, and the other bodies keep their ids and particles.
    #[test]
    fn a_removed_body_leaves_the_world_as_if_never_added() {
        let mut config = Config::new(0.1, Aabb::new([0.0; 3], [4.0, 3.0, 1.5]));
        config.fluid = vec![Aabb::new([0.0; 3], [1.0, 1.0, 1.0])];
        // All three within a support radius of the water's face.
        let post = sample_box_surface([1.1, 0.0, 0.5], [1.3, 1.0, 0.8], 0.2);
        let rock = sample_box_surface([1.2, 0.0, 0.0], [1.4, 0.3, 0.3], 0.2);
        let raft = sample_box_surface([1.1, 0.2, 0.1], [1.3, 0.4, 0.4], 0.2);
        let mut a = World::new(config.clone()).unwrap();
        let ids: Vec<BodyId> = [(&post, false), (&rock, false), (&raft, true)]
            .into_iter()
            .map(|(points, movable)| a.add_boundary_body(points, movable).unwrap())
            .collect();
        a.remove_boundary_body(ids[0]).unwrap();
        a.remove_boundary_body(ids[0]).unwrap();
        let mut b = World::new(config).unwrap();
        let rock_b = b.add_boundary_body(&rock, false).unwrap();
        let raft_b = b.add_boundary_body(&raft, true).unwrap();
        assert!(!a.boundary().contains(ids[0]) && a.boundary().contains(ids[1]));
        assert!(a.boundary().body_positions(ids[0]).is_empty());
        assert_eq!(
            a.boundary().body_positions(ids[1]),
            b.boundary().body_positions(rock_b)
        );
        let sail = |w: &mut World, id: BodyId| {
            for v in w.body_motion_mut(id).1 {
                *v = Vector3::new(-0.3, 0.0, 0.0);
            }
        };
        for _ in 0..40 {
            sail(&mut a, ids[2]);
            sail(&mut b, raft_b);
            a.step().unwrap();
            b.step().unwrap();
        }
        assert_eq!(a.positions(), b.positions());
        assert_eq!(
            a.boundary().body_forces(ids[2]),
            b.boundary().body_forces(raft_b)
        );
        // The movable one too, then each world steps without bodies.
        a.remove_boundary_body(ids[2]).unwrap();
        b.remove_boundary_body(raft_b).unwrap();
        assert!(a.body_motion_mut(ids[2]).0.is_empty());
        for _ in 0..10 {
            a.step().unwrap();
            b.step().unwrap();
        }
        assert_eq!(a.positions(), b.positions());
        // The walls stay; an id this world never handed out is refused, not a panic.
        let walls = a.walls().unwrap();
        assert!(a.remove_boundary_body(walls).is_err());
        assert!(b.remove_boundary_body(ids[2]).is_err());
    }

    #[test]
    fn planned_particles_are_the_sampled_ones() {
        let mut config = Config::new(0.02, Aabb::new([0.0; 3], [0.5, 0.4, 0.3]));
        config.fluid = vec![
            Aabb::new([0.0; 3], [0.2, 0.3, 0.3]),
            Aabb::new([0.3, 0.0, 0.0], [0.5, 0.1, 0.25]),
        ];
        let (fluid, walls) = World::planned_particles(&config);
        let world = World::new(config).unwrap();
        assert_eq!(fluid, world.positions().len() as f64);
        assert_eq!(walls, world.boundary().len() as f64);
    }

    /// A radius far too small for the blocks is refused before anything is allocated (it
    /// once overflowed a capacity and panicked), naming the field.
    #[test]
    fn too_many_particles_is_an_error_naming_the_radius() {
        let mut config = Config::new(1e-9, Aabb::new([0.0; 3], [128.0; 3]));
        config.fluid = vec![Aabb::new([0.0; 3], [38.4, 38.4, 128.0])];
        let Err(e) = World::new(config.clone()) else {
            panic!("built")
        };
        assert_eq!(e.field, "particle_radius");
        assert!(e.reason.contains("more than"), "{}", e.reason);
        // The walls alone, with a block the world can hold.
        config.fluid = vec![Aabb::new([0.0; 3], [1e-7; 3])];
        let Err(e) = World::new(config) else {
            panic!("built")
        };
        assert_eq!(e.field, "particle_radius");
        assert!(e.reason.contains("walls"), "{}", e.reason);
    }

    /// A domain whose extent overflows `f32` is refused by name: its walls' count was not a
    /// number, which passed the count check and panicked in the sampling.
    #[test]
    fn an_overflowing_domain_is_an_error_naming_it() {
        let mut config = Config::new(0.02, Aabb::new([-3e38, 0.0, 0.0], [3e38, 0.4, 0.4]));
        config.fluid = vec![Aabb::new([0.0; 3], [0.1; 3])];
        let Err(e) = World::new(config) else {
            panic!("built")
        };
        assert_eq!(e.field, "domain.max");
        assert!(e.reason.contains("overflows"), "{}", e.reason);
    }

    /// A block of fluid jittered by up to ±0.15h, so that pair distances take every value,
    /// against the walls, with a moving body in it; with kinematic viscosities `nu` (fluid)
    /// and `nu_b` (boundary).
    fn disordered_world(nu: f32, nu_b: f32) -> World {
        let mut config = Config::new(0.02, Aabb::new([0.0; 3], [0.5, 0.4, 0.3]));
        config.speed_of_sound = Some(20.0);
        config.kinematic_viscosity = nu;
        config.boundary_kinematic_viscosity = nu_b;
        // The movable body's friction differs from the walls', so that the pass must tell
        // the layers apart.
        config.body_viscosity = 0.3;
        // Jitter packs some pairs closely: this world tests the passes, not the physics.
        config.max_density_error = 2.0;
        let mut positions = sample_block([0.0; 3], [0.3, 0.3, 0.3], 0.02);
        let mut s = 12345_u32;
        let mut jitter = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1 << 24) as f32 * 0.03 - 0.015
        };
        for x in &mut positions {
            *x += Vector3::new(jitter(), jitter(), jitter());
            *x = x.sup(&Vector3::repeat(0.001));
        }
        let velocities = positions
            .iter()
            .map(|x| Vector3::new(x.y - 0.15, 0.3 * x.z, -x.x))
            .collect();
        let mut world = World::with_fluid(config, positions, velocities).unwrap();
        let body = sample_box_surface([0.32, 0.05, 0.05], [0.42, 0.2, 0.2], 0.04);
        let id = world.add_boundary_body(&body, true).unwrap();
        for v in world.body_motion_mut(id).1 {
            *v = Vector3::new(-0.5, 0.2, 0.0);
        }
        world.refresh_boundary();
        world.update_ghosts();
        world
    }

    /// The packed, lane-wise density and force passes against a brute-force sum over every
    /// pair, written from the formulas: equal to `f32` round-off. Without and with the
    /// Newtonian viscosities (`ν = 0.2` and `ν_b = 0.3` m²/s: either term 10% off fails the
    /// comparison; and `ν_b = 20`, large enough that padding lanes of no-slip velocities at
    /// `FAR` once overflowed to NaN).
    #[test]
    fn packed_passes_match_brute_force() {
        for (nu, nu_b) in [(0.0, 0.0), (0.2, 0.3), (0.2, 20.0)] {
            packed_passes_match_brute_force_with(nu, nu_b);
        }
    }

    fn packed_passes_match_brute_force_with(nu: f32, nu_b: f32) {
        let w = disordered_world(nu, nu_b);
        let n = w.positions.len();
        let nb = neighbourhood(&w.grid, &w.boundary, &w.ghosts);
        let (mut rho, mut pr) = (vec![0.0; n], vec![0.0; n]);
        wcsph::density_pressure(&w.params, &nb, &w.positions, &mut rho, &mut pr);
        let mut acc = vec![Vector3::zeros(); n];
        wcsph::accelerations(
            &w.params,
            &nb,
            &w.positions,
            &w.velocities,
            &rho,
            &pr,
            true,
            &mut acc,
        );

        let p = &w.params;
        let k = &p.kernel;
        let layers = w.boundary.layers();
        let alpha = [p.alpha_boundary, p.alpha_body];
        let boundary: Vec<(Vector3<f32>, Vector3<f32>, f32, f32)> = (0..2)
            .flat_map(|l| {
                let layer = &layers[l];
                (0..layer.len()).map(move |b| {
                    let v = layer.velocities().get(b).copied().unwrap_or_default();
                    (layer.positions()[b], v, layer.volumes()[b], alpha[l])
                })
            })
            .collect();
        let (x, v) = (&w.positions, &w.velocities);
        // Adami et al. 2012, eqs. 22–23, over every fluid particle.
        let ghosts: Vec<Vector3<f32>> = boundary
            .iter()
            .map(|(xb, vb, _, _)| {
                let (mut sw, mut swv) = (0.0, Vector3::zeros());
                for j in 0..n {
                    let w_bj = k.w((x[j] - xb).norm());
                    sw += w_bj;
                    swv += v[j] * w_bj;
                }
                if sw > 0.0 { vb * 2.0 - swv / sw } else { *vb }
            })
            .collect();
        let mut checked_boundary = 0;
        for i in 0..n {
            let mut d = 0.0_f64;
            for j in 0..n {
                d += (p.mass * k.w((x[i] - x[j]).norm())) as f64;
            }
            let mut near_boundary = false;
            for (xb, _, vol, _) in &boundary {
                let w_ib = k.w((x[i] - xb).norm());
                near_boundary |= w_ib > 0.0;
                d += (p.rest_density * vol * w_ib) as f64;
            }
            checked_boundary += near_boundary as usize;
            assert!(
                (rho[i] as f64 - d).abs() < 2e-5 * d,
                "ρ[{i}] {} vs {d}",
                rho[i]
            );

            // Written out, not taken from the solver: `2αhc` (Monaghan's `Π_ij` with the
            // kernel's `h`) and the Newtonian pair's `4(d + 2)ν = 20ν`.
            let visc = 2.0 * w.config().viscosity * p.h * p.speed_of_sound;
            let nu_pair = 20.0 * nu;
            let mut a = p.gravity.cast::<f64>();
            for j in (0..n).filter(|&j| j != i) {
                let xij = x[i] - x[j];
                let r = xij.norm();
                let mut s = pr[i] + pr[j];
                let vx = (v[i] - v[j]).dot(&xij);
                if vx < 0.0 {
                    s += -(visc / (rho[i] + rho[j])) * vx / (r * r + p.viscosity_softening());
                }
                s += -(nu_pair / (rho[i] + rho[j])) * vx / (r * r + p.viscosity_softening());
                a -= (k.grad(&xij, r) * (p.mass * s)).cast::<f64>();
            }
            // Akinci 2012, eqs. 10–12, and the Newtonian boundary term with `Ψ_b` for `m_j`,
            // `ρ_i` for `ρ_j` and the no-slip velocity `2v_b − ṽ_b` for `v_j`.
            for ((xb, vb, vol, alpha_b), ghost) in boundary.iter().zip(&ghosts) {
                let nu_art = alpha_b * p.h * p.speed_of_sound / (2.0 * rho[i]);
                let xib = x[i] - xb;
                let r = xib.norm();
                if r >= p.h {
                    continue;
                }
                let psi = p.rest_density * vol;
                let vx = (v[i] - vb).dot(&xib);
                let mut s = pr[i];
                if vx < 0.0 {
                    s += -nu_art * vx / (r * r + p.viscosity_softening());
                }
                let vx = (v[i] - ghost).dot(&xib);
                s += -10.0 * nu_b * vx / (rho[i] * (r * r + p.viscosity_softening()));
                a -= (k.grad(&xib, r) * (psi * s)).cast::<f64>();
            }
            let err = (acc[i].cast::<f64>() - a).norm();
            assert!(
                err < 1e-4 * a.norm().max(1.0),
                "a[{i}] {:?} vs {a:?}",
                acc[i]
            );
        }
        // The case covers the walls and the moving body, not only the fluid.
        assert!(
            checked_boundary > n / 4,
            "{checked_boundary} of {n} near a boundary"
        );
    }

    /// The re-sort moves every per-particle array together: after a step has moved the
    /// particles out of grid order, each particle's velocity, acceleration, density and
    /// pressure term arrive where its position does, in the order a plain grid lists.
    #[test]
    fn arrays_stay_aligned_through_the_sort() {
        let mut w = disordered_world(0.0, 0.0);
        w.step().unwrap();
        // Moved by the step's integration after its re-sort? Make sure of disorder.
        w.positions.reverse();
        let n = w.positions.len();
        for i in 0..n {
            w.densities[i] = i as f32;
            w.pressure_terms[i] = -(i as f32);
            w.velocities[i] = Vector3::new(i as f32, 0.0, 0.0);
            w.accelerations[i] = Vector3::new(0.0, i as f32, 0.0);
        }
        let before = w.positions.clone();
        let mut plain = Grid::new(w.grid.cell_size());
        plain.build(&before);
        let order = plain
            .order()
            .expect("reversed points are out of grid order")
            .to_vec();
        w.sort_and_rebuild(true);
        assert_eq!(w.grid.order(), None);
        for (k, &j) in order.iter().enumerate() {
            let j = j as usize;
            assert_eq!(w.positions[k], before[j]);
            assert_eq!(
                (w.densities[k], w.pressure_terms[k]),
                (j as f32, -(j as f32))
            );
            assert_eq!(w.velocities[k].x, j as f32);
            assert_eq!(w.accelerations[k].y, j as f32);
        }
        for c in 0..w.grid.cell_count() {
            assert_eq!(
                w.grid.points_in(c).collect::<Vec<_>>(),
                plain
                    .points_in(c)
                    .map(|j| order.iter().position(|&o| o as usize == j).unwrap())
                    .collect::<Vec<_>>()
            );
        }
    }

    /// Under DFSPH the step velocities are the displacement over the step divided by `Δt`
    /// (to the rounding of `x + v·Δt`), through the re-sort after each step, and they differ
    /// from the kept velocities by the half of the density solve's change not kept. After
    /// the first step, whose correction relaxes the starting lattice, they are the velocities.
    #[test]
    fn dfsph_step_velocities_are_the_displacement_over_the_step() {
        let mut config = Config::new(0.01, Aabb::new([0.0; 3], [0.4, 0.3, 0.1]));
        config.fluid.push(Aabb::new([0.0; 3], [0.1, 0.2, 0.1]));
        config.solver = Solver::Dfsph(Dfsph::default());
        let mut w = World::new(config).unwrap();
        let n = w.positions().len();
        let (mut worst, mut drift) = (0.0_f32, 0.0_f32);
        for step in 0..40 {
            let before = w.positions().to_vec();
            let dt = w.step().unwrap().dt;
            if step == 0 {
                assert_eq!(w.step_velocities(), w.velocities());
                continue;
            }
            // The particles were re-sorted after the step: match each to where it started.
            let mut plain = Grid::new(w.grid.cell_size());
            plain.build(&before);
            for k in 0..n {
                let (x, u, v) = (w.positions()[k], w.step_velocities()[k], w.velocities()[k]);
                let start = x - u * dt;
                let mut nearest = f32::MAX;
                plain.for_each_neighbor(&start, 0.01, &before, |_, y| {
                    nearest = nearest.min((y - start).norm());
                });
                worst = worst.max(nearest);
                drift = drift.max((u - v).norm() * dt);
            }
        }
        println!("start found within {worst:e} m; kept velocities off by up to {drift:e} m a step");
        assert!(worst < 1e-6, "{worst}");
        assert!(
            drift > 10.0 * 1e-6,
            "the kept velocities would fail the same test: {drift}"
        );
    }

    /// The boundary particles of both layers as (position, velocity, volume), in `f64`.
    fn boundary_points(w: &World) -> Vec<(Vector3<f64>, Vector3<f64>, f64)> {
        let layers = w.boundary.layers();
        (0..2)
            .flat_map(|l| {
                let layer = &layers[l];
                (0..layer.len()).map(move |b| {
                    let v = layer.velocities().get(b).copied().unwrap_or_default();
                    (
                        layer.positions()[b].cast(),
                        v.cast(),
                        layer.volumes()[b] as f64,
                    )
                })
            })
            .collect()
    }

    /// The disordered world with DFSPH's densities, geometry and neighbour lists.
    fn dfsph_world() -> (World, Vec<f32>, dfsph::Scratch) {
        dfsph_world_with(0.0)
    }

    fn dfsph_world_with(nu: f32) -> (World, Vec<f32>, dfsph::Scratch) {
        let w = disordered_world(nu, 1.5 * nu);
        let n = w.positions.len();
        let nb = neighbourhood(&w.grid, &w.boundary, &w.ghosts);
        let mut rho = vec![0.0; n];
        let mut s = dfsph::Scratch::default();
        s.resize(n);
        dfsph::density_geometry(&w.params, &nb, &w.positions, &mut rho, &mut s);
        (w, rho, s)
    }

    /// DFSPH's density, and its rate of density change through the neighbour lists, against
    /// the brute-force density sum and its central difference in time along the velocities
    /// (fluid and body): the rate is the derivative the solves assume.
    #[test]
    fn dfsph_density_rate_is_the_derivative_of_the_density() {
        let (w, rho, s) = dfsph_world();
        let n = w.positions.len();
        let mut rate = vec![0.0; n];
        dfsph::for_tests::density_rate(&w.params, &s, &w.velocities, &mut rate);
        let p = &w.params;
        let boundary = boundary_points(&w);
        let density_at = |i: usize, t: f64| {
            let xi = w.positions[i].cast::<f64>() + w.velocities[i].cast::<f64>() * t;
            let mut d = 0.0;
            for j in 0..n {
                let xj = w.positions[j].cast::<f64>() + w.velocities[j].cast::<f64>() * t;
                d += p.mass as f64 * p.kernel.w((xi - xj).norm() as f32) as f64;
            }
            for (xb, vb, vol) in &boundary {
                let xb = xb + vb * t;
                d += p.rest_density as f64 * vol * p.kernel.w((xi - xb).norm() as f32) as f64;
            }
            d
        };
        let eps = 1e-3;
        let mut worst = 0.0_f64;
        for i in (0..n).step_by(7) {
            let fd = (density_at(i, eps) - density_at(i, -eps)) / (2.0 * eps);
            worst = worst.max((rate[i] as f64 - fd).abs() / (1.0 + fd.abs()));
            let exact = density_at(i, 0.0);
            assert!(
                (rho[i] as f64 - exact).abs() < 1e-4 * exact,
                "density {} against {exact}",
                rho[i]
            );
        }
        // The central difference's own error is O(ε²·v²/h²) ≈ 1e-4 relative here.
        assert!(worst < 1e-2, "rate off by {worst}");
    }

    /// DFSPH's implicit viscosity against the explicit Newtonian term of WCSPH's lane pass
    /// (itself checked against brute force above), fluid and walls and the moving body: the
    /// solution `u` satisfies `u = v* + Δt a(u)` to the solve's tolerance (plus the round-off
    /// between the list and the lane pass), and the velocities
    /// it leaves are `v* + Δt a(u)` to round-off, at a step where the explicit term would be
    /// far past its stability bound.
    #[test]
    fn dfsph_implicit_viscosity_is_backward_euler_of_the_explicit_term() {
        let (nu, nu_b) = (0.2, 0.3);
        let (w, rho, mut s) = dfsph_world_with(nu);
        assert!((w.params.nu_boundary - 1.5 * nu).abs() < 1e-6 && nu_b > nu);
        let n = w.positions.len();
        let x = &w.positions;
        // 30 times the explicit bound 0.05·d²/ν_b.
        let d = 2.0 * w.config.particle_radius;
        let dt = 30.0 * VISCOUS_STEP * d * d / w.params.nu_boundary;
        let nb = neighbourhood(&w.grid, &w.boundary, &w.ghosts);
        s.resize_viscous(n, true);
        dfsph::viscous_walls(&w.params, &nb, x, &rho, &mut s);
        let v_star = w.velocities.clone();
        let mut v = v_star.clone();
        let iterations = dfsph::viscosity_solve(&w.params, &mut s, x, &rho, &mut v, true, dt, 500);
        assert!(iterations > 2 && iterations < 500, "{iterations} updates");
        // The Newtonian acceleration alone, by the lane pass: no pressure, gravity or
        // artificial terms.
        let newtonian = Params {
            alpha: 0.0,
            alpha_boundary: 0.0,
            alpha_body: 0.0,
            gravity: Vector3::zeros(),
            ..w.params.clone()
        };
        let acceleration = |u: &[Vector3<f32>]| {
            let mut a = vec![Vector3::zeros(); n];
            let zero = vec![0.0; n];
            wcsph::accelerations(&newtonian, &nb, x, u, &rho, &zero, true, &mut a);
            a
        };
        // |u − (v* + Δt a(u))|, relative to the velocity change |u − v*| the solve found.
        let fixed_point_error = |u: &[Vector3<f32>], v_star: &[Vector3<f32>]| {
            let a = acceleration(u);
            let (mut residual, mut change) = (0.0_f32, 0.0_f32);
            for i in 0..n {
                residual += (u[i] - (v_star[i] + a[i] * dt)).norm_squared();
                change += (u[i] - v_star[i]).norm_squared();
            }
            (residual / change).sqrt()
        };
        let u = s.viscous.solution.clone();
        let a_u = acceleration(&u);
        let scale = v_star.iter().map(|v| v.norm_squared()).sum::<f32>().sqrt();
        let mut applied = 0.0_f32;
        for i in 0..n {
            let err = (v[i] - (v_star[i] + a_u[i] * dt)).norm();
            applied = applied.max(err / (a_u[i] * dt).norm().max(1e-3));
        }
        let fixed_point = fixed_point_error(&u, &v_star);
        assert!(
            fixed_point < 1.5 * dfsph::VISCOSITY_TOLERANCE,
            "u − (v* + Δt a(u)): {fixed_point} of |u − v*|"
        );
        // The system's right-hand side `v* − Δt q`, where `−q` is the acceleration at `u = 0`
        // (the walls' no-slip velocities alone).
        let a_0 = acceleration(&vec![Vector3::zeros(); n]);
        let b = (0..n)
            .map(|i| (v_star[i] + a_0[i] * dt).norm_squared())
            .sum::<f32>()
            .sqrt();
        assert!(applied < 1e-3, "v against v* + Δt a(u): {applied}");
        // The step is far from explicit: Δt a(v*) is larger than v* itself.
        let a_star = acceleration(&v_star);
        let explicit_change = a_star
            .iter()
            .map(|a| (a * dt).norm_squared())
            .sum::<f32>()
            .sqrt();
        assert!(explicit_change > scale, "{explicit_change} against {scale}");

        // Warm-started from that change, a solve over the next step's v* (here v* after a
        // velocity change of 1% of it) reaches the same fixed point in fewer updates.
        let warm_change: Vec<Vector3<f32>> = (0..n).map(|i| u[i] - v_star[i]).collect();
        assert_eq!(s.viscous.warm, warm_change, "the warm start left");
        let next: Vec<Vector3<f32>> = (0..n)
            .map(|i| v_star[i] + v_star[(i * 7919) % n] * 0.01)
            .collect();
        let solve_next = |s: &mut dfsph::Scratch, warm: bool| {
            if !warm {
                s.viscous.warm.clear();
            } else {
                s.viscous.warm.clone_from(&warm_change);
            }
            let mut v = next.clone();
            let its = dfsph::viscosity_solve(&w.params, s, x, &rho, &mut v, true, dt, 500);
            (its, s.viscous.solution.clone())
        };
        let (cold_its, _) = solve_next(&mut s, false);
        let (warm_its, warm) = solve_next(&mut s, true);
        let warm_fixed_point = fixed_point_error(&warm, &next);
        println!(
            "next step: {cold_its} updates cold, {warm_its} warm, fixed point {warm_fixed_point}"
        );
        assert!(
            warm_fixed_point < 1.5 * dfsph::VISCOSITY_TOLERANCE,
            "warm: u − (v* + Δt a(u)): {warm_fixed_point} of |u − v*|"
        );
        assert!(
            warm_its < cold_its,
            "{warm_its} updates warm, {cold_its} cold"
        );

        // Stopped after one update, far from its tolerance, the solve leaves its solution,
        // not the explicit form, which would add the whole residual.
        s.viscous.warm.clear();
        let mut v1 = v_star.clone();
        let one = dfsph::viscosity_solve(&w.params, &mut s, x, &rho, &mut v1, true, dt, 1);
        assert_eq!(one, 1);
        let solution = &s.viscous.solution;
        assert!((0..n).all(|i| v1[i] == solution[i]), "not the solution");
        let norm = |v: &[Vector3<f32>]| v.iter().map(|v| v.norm_squared()).sum::<f32>().sqrt();
        println!(
            "one update: |v| {} against |v*| {scale} and |b| {b}",
            norm(&v1)
        );
        assert!(norm(&v1) < b, "|v| {} against |b| {b}", norm(&v1));

        // Without walls the viscous change does not depend on a uniform drift (the solve once
        // stopped relative to `|b|`, so that a drift of 10 m/s left a 32% error).
        let fluid_change = |drift: Vector3<f32>, s: &mut dfsph::Scratch| {
            let start: Vec<Vector3<f32>> = v_star.iter().map(|v| v + drift).collect();
            let mut v = start.clone();
            s.viscous.warm.clear();
            dfsph::viscosity_solve(&w.params, s, x, &rho, &mut v, false, dt, 1000);
            (0..n).map(|i| v[i] - start[i]).collect::<Vec<_>>()
        };
        let still = fluid_change(Vector3::zeros(), &mut s);
        let drifting = fluid_change(Vector3::new(10.0, 0.0, 0.0), &mut s);
        let diff = (0..n)
            .map(|i| (drifting[i] - still[i]).norm_squared())
            .sum::<f32>()
            .sqrt();
        let drift_error = diff / norm(&still);
        assert!(
            drift_error < 0.1 * dfsph::VISCOSITY_TOLERANCE,
            "a 10 m/s drift changes the viscous change by {drift_error} of it"
        );
    }

    /// DFSPH's force pass, with the fluid pairs taken from its neighbour lists, against the
    /// grid's lane pass over every candidate (itself checked against brute force above):
    /// pressure terms and viscosities, with the disordered world's approaching and receding
    /// pairs, equal to `f32` round-off. (The Newtonian viscosity is solved implicitly, not in
    /// this pass: `dfsph_implicit_viscosity_is_backward_euler_of_the_explicit_term`.)
    #[test]
    fn dfsph_force_pass_over_the_lists_matches_the_grid_pass() {
        let (w, rho, s) = dfsph_world();
        let n = w.positions.len();
        let pr: Vec<f32> = (0..n).map(|i| 1e-3 * ((i * 7919) % 13) as f32).collect();
        let nb = neighbourhood(&w.grid, &w.boundary, &w.ghosts);
        let (x, v) = (&w.positions, &w.velocities);
        let mut grid = vec![Vector3::zeros(); n];
        wcsph::accelerations(&w.params, &nb, x, v, &rho, &pr, true, &mut grid);
        let mut lists = vec![Vector3::zeros(); n];
        wcsph::accelerations(&w.params, &nb, x, v, &rho, &pr, false, &mut lists);
        dfsph::add_fluid_forces(&w.params, &s, x, v, &rho, &pr, &mut lists);
        let mut moved = 0;
        for i in 0..n {
            let err = (lists[i] - grid[i]).norm();
            assert!(
                err < 1e-4 * grid[i].norm().max(1.0),
                "a[{i}] {:?} against {:?}",
                lists[i],
                grid[i]
            );
            moved += usize::from((grid[i] - w.params.gravity).norm() > 1.0);
        }
        // The fluid pairs matter in the comparison: most particles feel more than gravity.
        assert!(moved > n / 2, "{moved} of {n}");
    }

    /// DFSPH's pressure velocity change through the neighbour lists against the brute-force
    /// sum of its formula over every pair, fluid and boundary.
    #[test]
    fn dfsph_pressure_velocity_matches_brute_force() {
        let (w, _, s) = dfsph_world();
        let n = w.positions.len();
        let k: Vec<f32> = (0..n).map(|i| 1e-3 * ((i * 7919) % 13) as f32).collect();
        let mut dv = vec![Vector3::zeros(); n];
        let dt = 0.002;
        dfsph::for_tests::pressure_velocity(&w.params, &s, &k, dt, &mut dv);
        let p = &w.params;
        let boundary = boundary_points(&w);
        for i in 0..n {
            let xi = w.positions[i].cast::<f64>();
            let mut a = Vector3::<f64>::zeros();
            for j in 0..n {
                let xij = w.positions[i] - w.positions[j];
                let g = p.kernel.grad(&xij, xij.norm()).cast::<f64>();
                a -= g * (p.mass as f64 * (k[i] + k[j]) as f64);
            }
            for (xb, _, vol) in &boundary {
                let xib = (xi - xb).cast::<f32>();
                let g = p.kernel.grad(&xib, xib.norm()).cast::<f64>();
                a -= g * (p.rest_density as f64 * vol * k[i] as f64);
            }
            let expect = a * dt as f64;
            let err = (dv[i].cast::<f64>() - expect).norm();
            assert!(
                err < 1e-4 * expect.norm().max(1e-6),
                "dv[{i}] {:?} against {expect:?}",
                dv[i]
            );
        }
    }
}
