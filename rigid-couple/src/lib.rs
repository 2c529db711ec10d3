//! `sph-rigid-couple`: Rapier rigid bodies coupled both ways to the `sph-core` fluid through
//! Akinci et al. 2012 boundary particles — the rigid half of the paper's scenes 2 and 3
//! (movable cylinders hit by a dam break, bodies falling into water) and the sampling of
//! scene 1's static obstacles.
//!
//! [`Coupling`] owns a Rapier [`rapier3d::prelude::PhysicsWorld`]; [`Coupling::add_body`]
//! samples a body's colliders ([`sampling`]) into the fluid world's boundary, and
//! [`Coupling::step`] steps fluid and bodies in lockstep. Meshes come from OBJ files through
//! [`load_obj`].
#![warn(missing_docs)]

mod coupling;
mod error;
mod obj;
pub mod sampling;

pub use coupling::{CoupledBody, Coupling, MIN_RIGID_STEP};
pub use error::CouplingError;
pub use obj::{load_obj, parse_obj, torus};
pub use rapier3d;
pub use sampling::{Sampling, orient_outward, sample_shape};
