//! Errors: a configuration that cannot be simulated, and a step that went wrong.

/// A configuration value that cannot be simulated. `field` names it as it is spelled in
/// [`crate::Config`] (for example `fluid[1].max`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid `{field}`: {reason}")]
pub struct ConfigError {
    /// The offending field.
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

impl ConfigError {
    pub(crate) fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// A step that produced a state the solver must not carry on from. The world keeps
/// returning this error from then on.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StepError {
    /// A position, velocity, density or pressure became NaN or infinite.
    #[error("step {step} (t = {time:.6} s): particle {particle} has a non-finite {quantity}")]
    NonFinite {
        /// Steps completed before the failing one.
        step: u64,
        /// Simulated time at the start of the failing step, in seconds.
        time: f64,
        /// Index of the first offending fluid particle (in the current order).
        particle: usize,
        /// Which quantity: `position`, `velocity`, `density` or `pressure`.
        quantity: &'static str,
    },
    /// A particle was compressed past the configured bound (`Config::max_density_error`):
    /// the weakly compressible model no longer holds, or DFSPH's density solve did not reach
    /// it within its step.
    #[error(
        "step {step} (t = {time:.6} s): particle {particle} is compressed by {error_percent:.2}% \
         (bound {bound_percent:.2}%); {remedy}"
    )]
    DensityError {
        /// Steps completed before the failing one.
        step: u64,
        /// Simulated time at the start of the failing step, in seconds.
        time: f64,
        /// Index of the most compressed fluid particle.
        particle: usize,
        /// Its density error `(ρ − ρ0)/ρ0`, in percent.
        error_percent: f32,
        /// The configured bound, in percent.
        bound_percent: f32,
        /// What to change, for the solver in use: with WCSPH a shorter step or a stiffer
        /// fluid (`dt_max`, `speed_of_sound`); with DFSPH a shorter step or more solver
        /// iterations (`dt_max`, `solver.max_iterations`).
        remedy: &'static str,
    },
    /// A value written between steps — a fluid velocity ([`crate::World::velocities_mut`]),
    /// a movable body's boundary position or velocity ([`crate::World::body_motion_mut`]) — is
    /// NaN or infinite. The step is refused before it starts, the world left as it was; unlike
    /// the other errors this one does not stick: the step is taken once the value is written
    /// anew.
    #[error(
        "step {step} (t = {time:.6} s) not taken: {} has a non-finite {quantity}, written \
         between steps",
        input_particle(*.body, *.particle)
    )]
    NonFiniteInput {
        /// Steps completed.
        step: u64,
        /// Simulated time, in seconds.
        time: f64,
        /// The body whose particle it is ([`crate::BodyId::index`]); `None` for the fluid.
        body: Option<usize>,
        /// Index of the particle: in the fluid's current order, or among the body's particles.
        particle: usize,
        /// Which quantity: `position` or `velocity`.
        quantity: &'static str,
    },
    /// A fluid particle went through a wall of the domain.
    #[error(
        "step {step} (t = {time:.6} s): particle {particle} left the domain at \
         ({:.4}, {:.4}, {:.4})",
        position[0], position[1], position[2]
    )]
    LeftDomain {
        /// Steps completed before the failing one.
        step: u64,
        /// Simulated time at the start of the failing step, in seconds.
        time: f64,
        /// Index of the first particle outside.
        particle: usize,
        /// Where it ended up.
        position: [f32; 3],
    },
}

/// The particle a [`StepError::NonFiniteInput`] names.
fn input_particle(body: Option<usize>, particle: usize) -> String {
    match body {
        Some(b) => format!("particle {particle} of body {b}"),
        None => format!("fluid particle {particle}"),
    }
}
