//! `sph-diffuse`: the one-way diffuse-material pass of "A Symmetric Particle-Based
//! Simulation Scheme towards Large Scale Diffuse Fluids" (Symmetry 2018), section 4 and
//! Algorithm 1, lines 12–26 (`scheme.md` §§2–4).
//!
//! After each fluid step, [`DiffuseSystem::step`] reads the fluid ([`FluidState`], from a
//! live `sph_core::World` or a recorded frame) and
//! 1. computes every fluid particle's generation rate `R_D` ([`generation`]: the paper's
//!    velocity difference with the approach weight, or the wave-crest baseline of
//!    [`wave_crest`]) and emits `n_d = R_D·k_max·Δt` particles per emitter into a cylinder
//!    along its path;
//! 2. advects every diffuse particle one way through the fluid's own grid ([`advection`]):
//!    spray, foam or bubble by its fluid-neighbour count, eqs. 23–25 and 29;
//! 3. deletes expired particles, those that left the domain and those that hit a body.
//!
//! It never writes to the fluid. Random numbers are counter-based ([`rng`]), so a run is
//! bit-identical for any number of threads. Parallel loops run in the caller's rayon pool.
#![warn(missing_docs)]

pub mod advection;
mod config;
mod fluid;
pub mod generation;
mod particles;
pub mod rng;
pub mod two_way;
pub mod wave_crest;

pub use config::{
    DiffuseConfig, DiffuseConfigError, KindParams, MAX_EMISSION_RANGE, MAX_SAMPLING_FREQUENCY,
    Range, Rule,
};
pub use fluid::{FluidColumns, FluidState, FluidStateError, ObstacleSet, Obstacles};
pub use particles::{DiffuseParticles, Fate, Kind, Removed};

use generation::NewParticle;
use std::time::{Duration, Instant};

/// Live particles by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct KindCounts {
    /// Spray.
    pub spray: u64,
    /// Foam.
    pub foam: u64,
    /// Bubbles.
    pub bubble: u64,
}

/// What one diffuse step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DiffuseStepStats {
    /// Particles emitted, those placed inside a body included (they count as removed by
    /// [`Removed::hit_boundary`] in the same step, so that the live count changes by
    /// `emitted − removed`).
    pub emitted: u64,
    /// Particles not emitted because the cap was reached.
    pub capped: u64,
    /// Particles deleted, by cause.
    pub removed: Removed,
    /// Live particles by kind after the step.
    pub live: KindCounts,
    /// Time computing rates and emitting.
    pub generation: Duration,
    /// Time advecting and deleting.
    pub advection: Duration,
    /// Time of the two-way cross search, when it is timed.
    pub two_way: Option<Duration>,
}

/// What [`DiffuseSystem::state`] returns; serialise it with any serde format.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct DiffuseState {
    config: DiffuseConfig,
    particles: DiffuseParticles,
    steps: u64,
}

/// The diffuse particles of a run and the state of their generator.
///
/// An engine's loop: step the fluid, then the diffuse pass over the fluid it left.
///
/// ```
/// use sph_core::{Aabb, Config, World};
/// use sph_diffuse::{DiffuseConfig, DiffuseSystem, FluidState};
///
/// let mut config = Config::new(0.02, Aabb::new([0.0; 3], [0.8, 0.4, 0.2]));
/// config.fluid.push(Aabb::new([0.0; 3], [0.2, 0.3, 0.2]));
/// let mut world = World::new(config).unwrap();
/// let mut diffuse = DiffuseSystem::new(DiffuseConfig {
///     // Emit from slower flow than scene 2's thresholds, so that this short run emits.
///     kinetic_energy: sph_diffuse::Range { min: 0.05, max: 1.0 },
///     velocity_difference: sph_diffuse::Range { min: 0.1, max: 1.0 },
///     k_max: 500.0,
///     ..Default::default()
/// })
/// .unwrap();
/// for _ in 0..300 {
///     let info = world.step().unwrap();
///     let stats = diffuse.step(&FluidState::of_world(&world), info.dt).unwrap();
///     assert!(stats.live.spray + stats.live.foam + stats.live.bubble <= 650_000);
/// }
/// let spray_foam_bubbles = diffuse.particles().positions();
/// assert!(!spray_foam_bubbles.is_empty(), "the collapsing column emitted");
/// ```
#[derive(Clone, Debug)]
pub struct DiffuseSystem {
    config: DiffuseConfig,
    particles: DiffuseParticles,
    rates: Vec<f32>,
    new: Vec<NewParticle>,
    steps: u64,
    two_way_grid: Option<sph_core::Grid>,
    two_way_counts: Vec<u32>,
    sort_keys: Vec<u64>,
    columns: FluidColumns,
    sort_spare: Vec<u64>,
}

impl DiffuseSystem {
    /// A system with no particles yet.
    pub fn new(config: DiffuseConfig) -> Result<Self, DiffuseConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            particles: DiffuseParticles::default(),
            rates: Vec::new(),
            new: Vec::new(),
            steps: 0,
            two_way_grid: None,
            two_way_counts: Vec::new(),
            sort_keys: Vec::new(),
            columns: FluidColumns::default(),
            sort_spare: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DiffuseConfig {
        &self.config
    }

    /// Replaces the parameters mid-run (live particles and the step counter are kept).
    /// Refuses a `cap` below the live count, which would break the cap's bound.
    pub fn reconfigure(&mut self, config: DiffuseConfig) -> Result<(), DiffuseConfigError> {
        config.validate()?;
        check_cap(&config, self.particles.len())?;
        self.config = config;
        Ok(())
    }

    /// The state to checkpoint: configuration, live particles and the step counter that
    /// keys the random numbers (the rest is scratch).
    pub fn state(&self) -> DiffuseState {
        DiffuseState {
            config: self.config.clone(),
            particles: self.particles.clone(),
            steps: self.steps,
        }
    }

    /// A system that continues from `state` exactly as the one it was taken from would.
    pub fn from_state(state: DiffuseState) -> Result<Self, DiffuseConfigError> {
        if !state.particles.is_consistent() {
            return Err(DiffuseConfigError {
                field: "state".into(),
                reason: "particle columns of different lengths".into(),
            });
        }
        check_cap(&state.config, state.particles.len())?;
        let mut system = Self::new(state.config)?;
        system.particles = state.particles;
        system.steps = state.steps;
        Ok(system)
    }

    /// The live particles.
    pub fn particles(&self) -> &DiffuseParticles {
        &self.particles
    }

    /// Steps taken: the counter the random numbers are keyed by.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Live particles by kind.
    pub fn counts(&self) -> KindCounts {
        let mut c = KindCounts::default();
        for k in self.particles.kinds() {
            match k {
                Kind::Spray => c.spray += 1,
                Kind::Foam => c.foam += 1,
                Kind::Bubble => c.bubble += 1,
            }
        }
        c
    }

    /// Adds a particle by hand (tests, seeding an engine's own emitters) and returns whether
    /// it was added: it counts against the cap like any other, so at the cap it is not. A
    /// particle whose position or lifetime is not a number is deleted by the next step, as
    /// having left the domain or expired.
    #[must_use = "a particle is not added once the cap is reached"]
    pub fn insert(
        &mut self,
        position: sph_core::nalgebra::Vector3<f32>,
        velocity: sph_core::nalgebra::Vector3<f32>,
        lifetime: f32,
    ) -> bool {
        let room = self.particles.len() < self.config.cap;
        if room {
            self.particles
                .push(position, velocity, lifetime, Kind::Spray);
        }
        room
    }

    /// One diffuse step after a fluid step of length `dt`: generation, then advection of all
    /// particles (the new ones included, as Algorithm 1 does), then deletion. Refuses a
    /// `fluid` that fails [`FluidState::validate`] and a `dt` that is not positive and finite,
    /// changing nothing.
    pub fn step(
        &mut self,
        fluid: &FluidState,
        dt: f32,
    ) -> Result<DiffuseStepStats, FluidStateError> {
        check_step(fluid, dt)?;
        let start = Instant::now();
        let mut columns = std::mem::take(&mut self.columns);
        columns.gather(fluid);
        let stats = if self.config.rule == Rule::None {
            self.advance(fluid, &columns, dt, start, None)
        } else {
            let normals = generation::normals_for(fluid, &self.config);
            let rates = generation::Rates::OnDemand {
                normals: normals.as_deref(),
                columns: &columns,
            };
            self.advance(fluid, &columns, dt, start, Some(rates))
        };
        self.columns = columns;
        Ok(stats)
    }

    /// Computes the generation rates of the fluid's current state, for [`Self::advance_with_rates`].
    pub fn compute_rates(&mut self, fluid: &FluidState) -> Result<(), FluidStateError> {
        fluid.validate()?;
        match self.config.rule {
            Rule::None => {
                self.rates.clear();
                self.rates.resize(fluid.len(), 0.0);
            }
            _ => {
                self.columns.gather(fluid);
                generation::emission_rates(fluid, &self.columns, &self.config, &mut self.rates)
            }
        }
        Ok(())
    }

    /// A step that reuses the rates of the last [`Self::compute_rates`]: the offline pass runs
    /// several steps against one recorded fluid frame this way. Refuses what [`Self::step`]
    /// refuses, and rates computed for a fluid of another size (or not computed).
    pub fn advance_with_rates(
        &mut self,
        fluid: &FluidState,
        dt: f32,
    ) -> Result<DiffuseStepStats, FluidStateError> {
        check_step(fluid, dt)?;
        if self.rates.len() != fluid.len() {
            return Err(FluidStateError::new(
                "positions",
                format!(
                    "{} fluid particles, but the rates were computed for {} (compute_rates first)",
                    fluid.len(),
                    self.rates.len()
                ),
            ));
        }
        let start = Instant::now();
        let rates = std::mem::take(&mut self.rates);
        let mut columns = std::mem::take(&mut self.columns);
        columns.gather(fluid);
        let stats = self.advance(
            fluid,
            &columns,
            dt,
            start,
            Some(generation::Rates::Known(&rates)),
        );
        self.rates = rates;
        self.columns = columns;
        Ok(stats)
    }

    /// Generation, advection and deletion, with the fluid's `columns` gathered.
    fn advance(
        &mut self,
        fluid: &FluidState,
        columns: &FluidColumns,
        dt: f32,
        start: Instant,
        rates: Option<generation::Rates>,
    ) -> DiffuseStepStats {
        let mut stats = DiffuseStepStats::default();
        let room = self.config.cap.saturating_sub(self.particles.len());
        let mut inside_body = 0;
        if let Some(rates) = rates {
            let dropped = generation::emit(
                fluid,
                &self.config,
                rates,
                dt,
                self.steps,
                room,
                &mut self.new,
            );
            for p in &self.new {
                self.particles
                    .push(p.position, p.velocity, p.lifetime, Kind::Spray);
            }
            stats.capped = dropped.capped;
            inside_body = dropped.inside_body;
            stats.emitted = self.new.len() as u64 + inside_body;
        }
        let generated = Instant::now();
        stats.generation = generated - start;
        self.particles.sort_by_cell(
            fluid.kernel.support_radius(),
            &mut self.sort_keys,
            &mut self.sort_spare,
        );
        advection::advect(&mut self.particles, fluid, columns, &self.config, dt);
        stats.removed = self.particles.compact();
        stats.removed.hit_boundary += inside_body;
        stats.live = self.counts();
        let advected = Instant::now();
        stats.advection = advected - generated;
        if self.config.time_two_way {
            let h = fluid.kernel.support_radius();
            // A fluid of another support radius than the last step's needs a grid of its own.
            if self
                .two_way_grid
                .as_ref()
                .is_some_and(|g| g.cell_size() != h)
            {
                self.two_way_grid = None;
            }
            let grid = self
                .two_way_grid
                .get_or_insert_with(|| sph_core::Grid::new(h));
            let t = Instant::now();
            two_way::cross_search(
                fluid,
                self.particles.positions(),
                grid,
                &mut self.two_way_counts,
            );
            stats.two_way = Some(t.elapsed());
        }
        self.steps += 1;
        stats
    }
}

/// The checks of a step: the fluid's ([`FluidState::validate`]) and a positive, finite `dt`.
fn check_step(fluid: &FluidState, dt: f32) -> Result<(), FluidStateError> {
    fluid.validate()?;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(FluidStateError::new(
            "dt",
            format!("must be positive and finite, got {dt}"),
        ));
    }
    Ok(())
}

/// Refuses a configuration whose cap is below `live` particles.
fn check_cap(config: &DiffuseConfig, live: usize) -> Result<(), DiffuseConfigError> {
    if live > config.cap {
        return Err(DiffuseConfigError {
            field: "cap".into(),
            reason: format!("{} is below the {live} live particles", config.cap),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A state with more live particles than its configuration's cap is refused by name.
    #[test]
    fn a_state_over_its_cap_is_refused() {
        let config = DiffuseConfig {
            cap: 2,
            ..Default::default()
        };
        let mut sys = DiffuseSystem::new(config).unwrap();
        let x = sph_core::nalgebra::Vector3::new(0.1, 0.1, 0.1);
        assert!(sys.insert(x, x, 1.0) && sys.insert(x, x, 1.0));
        let mut state = sys.state();
        assert!(DiffuseSystem::from_state(state.clone()).is_ok());
        state.config.cap = 1;
        let err = DiffuseSystem::from_state(state).unwrap_err();
        assert_eq!(err.field, "cap", "{err}");
    }
}
