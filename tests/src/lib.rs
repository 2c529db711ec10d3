//! Cross-crate physical validation: hydrostatics, the Martin & Moyce dam break, momentum
//! conservation, containment, thread-count independence and the diffuse pass. The tests live
//! in `tests/`; this library holds what they share.
#![warn(missing_docs)]

use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, CubicSpline, Grid, sample_block};
use sph_diffuse::FluidState;

/// A pool of fluid frozen at rest on a lattice: still water for the diffuse pass alone.
pub struct StillPool {
    /// Fluid particle radius.
    pub radius: f32,
    /// The pool's block.
    pub block: Aabb,
    /// The domain.
    pub domain: Aabb,
    positions: Vec<Vector3<f32>>,
    velocities: Vec<Vector3<f32>>,
    grid: Grid,
}

impl StillPool {
    /// Water filling `block` at radius `r` (support `4r`) in `domain`.
    pub fn new(r: f32, block: Aabb, domain: Aabb) -> Self {
        Self::of_points(r, sample_block(block.min, block.max, r), block, domain)
    }

    /// A ball of water of radius `radius` about `centre`: the sites of `block`'s lattice
    /// within it (a drop, for the wave-crest rule's curvature).
    pub fn ball(r: f32, centre: Vector3<f32>, radius: f32, domain: Aabb) -> Self {
        let block = Aabb::new(
            (centre.add_scalar(-radius)).into(),
            (centre.add_scalar(radius)).into(),
        );
        let mut positions = sample_block(block.min, block.max, r);
        positions.retain(|x| (x - centre).norm() <= radius);
        Self::of_points(r, positions, block, domain)
    }

    fn of_points(r: f32, positions: Vec<Vector3<f32>>, block: Aabb, domain: Aabb) -> Self {
        let velocities = vec![Vector3::zeros(); positions.len()];
        let mut grid = Grid::new(4.0 * r);
        grid.build(&positions);
        Self {
            radius: r,
            block,
            domain,
            positions,
            velocities,
            grid,
        }
    }

    /// The same pool frozen in the flow `v(x)`: each particle moves with the field at its
    /// place (the positions stay where they are).
    pub fn with_velocity(mut self, v: impl Fn(&Vector3<f32>) -> Vector3<f32>) -> Self {
        self.velocities = self.positions.iter().map(v).collect();
        self
    }

    /// The height of the free surface.
    pub fn surface(&self) -> f32 {
        self.block.max[1]
    }

    /// The pool as the diffuse pass sees it, under gravity `g` (m/s², down).
    pub fn state(&self, g: f32) -> FluidState<'_> {
        let d = 2.0 * self.radius;
        FluidState {
            positions: &self.positions,
            velocities: &self.velocities,
            densities: None,
            rest_density: 1000.0,
            grid: &self.grid,
            kernel: CubicSpline::new(4.0 * self.radius),
            particle_radius: self.radius,
            particle_mass: 1000.0 * d * d * d,
            gravity: Vector3::new(0.0, -g, 0.0),
            domain: self.domain,
            // The pool stands in a tank: the domain's faces are its walls.
            walls: Some(self.domain),
            obstacles: None,
        }
    }
}
