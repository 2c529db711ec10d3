//! What can go wrong when coupling bodies.

use sph_core::StepError;

/// A coupling error; each names what it is about.
#[derive(Clone, Debug, thiserror::Error)]
pub enum CouplingError {
    /// A body could not be coupled, or failed during a step.
    #[error("body '{name}': {reason}")]
    Body {
        /// The body's name.
        name: String,
        /// Why.
        reason: String,
    },
    /// A shape kind that has no surface sampling (a half-space, height field, polyline, …).
    #[error("shape {0} cannot be sampled into boundary particles")]
    UnsupportedShape(String),
    /// A shape whose dimensions are NaN, infinite or negative, or all zero.
    #[error("shape: {0}")]
    Shape(String),
    /// Sampling parameters out of range, or a shape too large to sample at its spacing.
    #[error("sampling: {0}")]
    Sampling(String),
    /// A triangle mesh that is not a closed surface, or an OBJ file that could not be read.
    #[error("mesh: {0}")]
    Mesh(String),
    /// A coupling parameter out of range.
    #[error("{name}: {reason}")]
    Parameter {
        /// The parameter.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// The fluid's step failed.
    #[error(transparent)]
    Fluid(StepError),
}
