//! `sph-core`: a weakly compressible SPH fluid (Becker & Teschner 2007) with compact-hashing
//! neighbour search (Ihmsen et al. 2011), Akinci et al. 2012 boundary particles and a CFL
//! time step (Ihmsen et al. 2010) — the fluid half of "A Symmetric Particle-Based Simulation
//! Scheme towards Large Scale Diffuse Fluids" (Symmetry 2018), sections 3 and 5 — and, as a
//! second [`Solver`], divergence-free SPH ([`dfsph`], Bender & Koschier 2015/2017), whose
//! steps are not bounded by the speed of sound.
//!
//! Build a [`World`] from a [`Config`], call [`World::step`], read the state as slices
//! (WCSPH's pressures are evaluated from the densities when read). Particles are stored as
//! structure-of-arrays in `f32` and re-sorted along a Z-order curve every
//! [`Config::sort_interval`] steps; each particle gathers its own sums, so results are
//! bit-identical whatever the number of rayon threads. There is no global state and no
//! thread of the crate's own: parallel loops run in the caller's rayon pool.
#![warn(missing_docs)]

mod boundary;
mod config;
pub mod dfsph;
mod error;
pub mod grid;
pub mod kernel;
pub mod lanes;
pub mod time_step;
pub mod wcsph;
mod world;

pub use boundary::{BodyId, Boundary, Layer, box_surface_count, rest_distance, sample_box_surface};
pub use config::{
    Aabb, Config, Dfsph, MAX_ARTIFICIAL_VISCOSITY, MAX_SUPPORT, MIN_SUPPORT, Solver,
    support_in_bounds,
};
pub use error::{ConfigError, StepError};
pub use grid::{CellBlock, Grid};
pub use kernel::CubicSpline;
pub use nalgebra;
pub use wide;
pub use world::{
    MAX_PARTICLES, PhaseTimes, StepInfo, VISCOUS_STEP, World, WorldState, sample_block,
};
