//! The fluid as the diffuse pass sees it: read-only slices and the fluid's own neighbour
//! grid, from a live [`World`] or from a recorded frame.

use sph_core::grid::cell_coord;
use sph_core::lanes::GridColumns;
use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, Boundary, CubicSpline, Grid, MAX_SUPPORT, MIN_SUPPORT, World};

/// Boundary particles with the grid over them, of which those from `first` on are tested
/// (a world's static layer starts with the domain's walls, which the domain test handles),
/// and the box that holds those.
#[derive(Clone, Copy)]
pub struct ObstacleSet<'a> {
    grid: &'a Grid,
    positions: &'a [Vector3<f32>],
    first: usize,
    bounds: (Vector3<f32>, Vector3<f32>),
}

impl<'a> ObstacleSet<'a> {
    /// The particles `positions[first..]`, with `grid` over all of `positions` (cell size
    /// `h`); `None` if there is none.
    pub fn new(grid: &'a Grid, positions: &'a [Vector3<f32>], first: usize) -> Option<Self> {
        use rayon::prelude::*;
        let tested = positions.get(first..).filter(|p| !p.is_empty())?;
        let bounds = tested
            .par_iter()
            .with_min_len(4096)
            .map(|x| (*x, *x))
            .reduce(
                || (Vector3::repeat(f32::MAX), Vector3::repeat(f32::MIN)),
                |a, b| (a.0.inf(&b.0), a.1.sup(&b.1)),
            );
        Some(Self {
            grid,
            positions,
            first,
            bounds,
        })
    }

    /// The grid over the positions.
    pub fn grid(&self) -> &'a Grid {
        self.grid
    }

    /// All the positions, untested ones included.
    pub fn positions(&self) -> &'a [Vector3<f32>] {
        self.positions
    }

    /// Whether particle `j` of the grid is tested.
    #[inline]
    pub fn is_tested(&self, j: usize) -> bool {
        j >= self.first
    }

    /// The box of the tested particles: lowest and highest corners.
    pub fn bounds(&self) -> (Vector3<f32>, Vector3<f32>) {
        self.bounds
    }
}

/// Boundary particles a diffuse particle must not enter (bodies; the walls lie outside the
/// domain and are handled by the domain test), in up to two sets — a world's static and
/// moving layers.
#[derive(Clone, Copy)]
pub struct Obstacles<'a> {
    /// The sets.
    pub sets: [Option<ObstacleSet<'a>>; 2],
}

impl Obstacles<'_> {
    /// Whether the segment `a → b` comes within `reach` of a body's boundary particle. With
    /// `reach = 2r`, the sampling spacing, a path through a body's surface is always caught:
    /// every point of a surface sampled at spacing `2r` lies within `2r` of a sample
    /// (`rigid-couple`'s coverage bound; `√2·r` on a square lattice). A set whose bodies'
    /// box is out of reach is skipped; otherwise only the boundary cells that overlap the
    /// segment's box grown by `reach` are looked up (one to eight for a step's path), and
    /// the exact distance from each of their tested particles to the segment is computed,
    /// stopping at the first hit. The domain's walls are not tested: they lie outside the
    /// domain, whose own test deletes a particle that leaves it. (Points sampled every `r`
    /// along the path, each with a 27-cell query of every boundary particle, walls included,
    /// took about half of the advection in the scenes with bodies.)
    pub fn path_hits(&self, a: &Vector3<f32>, b: &Vector3<f32>, reach: f32) -> bool {
        let (lo, hi) = (a.inf(b).add_scalar(-reach), a.sup(b).add_scalar(reach));
        self.sets.iter().flatten().any(|set| {
            let (set_lo, set_hi) = set.bounds();
            if (0..3).any(|k| hi[k] < set_lo[k] || lo[k] > set_hi[k]) {
                return false;
            }
            let cell = set.grid().cell_size();
            // Pieces no longer than a cell, so that each box spans at most three cells an axis.
            let pieces = ((b - a).norm() / cell).ceil().clamp(1.0, 1.0e6) as usize;
            (0..pieces).any(|k| {
                let p = a.lerp(b, k as f32 / pieces as f32);
                let q = a.lerp(b, (k + 1) as f32 / pieces as f32);
                set.segment_hits(&p, &q, reach)
            })
        })
    }
}

impl ObstacleSet<'_> {
    /// Whether a tested particle lies within `reach` of the segment `a → b`.
    fn segment_hits(&self, a: &Vector3<f32>, b: &Vector3<f32>, reach: f32) -> bool {
        let ab = b - a;
        let len2 = ab.norm_squared();
        let inv_len2 = if len2 > 0.0 { 1.0 / len2 } else { 0.0 };
        let near = |x: &Vector3<f32>| {
            let t = ((x - a).dot(&ab) * inv_len2).clamp(0.0, 1.0);
            (x - (a + ab * t)).norm_squared() < reach * reach
        };
        let inv = 1.0 / self.grid.cell_size();
        let c0 = cell_coord(&a.inf(b).add_scalar(-reach), inv);
        let c1 = cell_coord(&a.sup(b).add_scalar(reach), inv);
        (c0[2]..=c1[2]).any(|z| {
            (c0[1]..=c1[1]).any(|y| {
                (c0[0]..=c1[0]).any(|x| {
                    self.grid.find(&[x, y, z]).is_some_and(|c| {
                        self.grid
                            .points_in(c)
                            .any(|j| self.is_tested(j) && near(&self.positions[j]))
                    })
                })
            })
        })
    }
}

/// The fluid's positions and velocities column by column in its grid's order (the points of
/// a cell are contiguous), for the passes that read them eight at a time: the velocity
/// difference of the emitters and the advection. Gathered once a step; 24 bytes a fluid
/// particle, kept from step to step so that a step allocates nothing once warm.
#[derive(Clone, Debug, Default)]
pub struct FluidColumns(GridColumns<6>);

impl FluidColumns {
    /// The columns of `fluid`.
    pub fn of(fluid: &FluidState) -> Self {
        let mut c = Self::default();
        c.gather(fluid);
        c
    }

    /// Fills the columns from `fluid`, reusing their memory.
    pub fn gather(&mut self, fluid: &FluidState) {
        self.0.gather(fluid.grid, |i| {
            let (x, v) = (fluid.positions[i], fluid.velocities[i]);
            [x.x, x.y, x.z, v.x, v.y, v.z]
        });
    }

    /// The columns.
    pub(crate) fn columns(&self) -> &GridColumns<6> {
        &self.0
    }
}

/// The fluid after a step: positions and velocities at `t + Δt` and the grid over them.
#[derive(Clone, Copy)]
pub struct FluidState<'a> {
    /// Fluid positions.
    pub positions: &'a [Vector3<f32>],
    /// Fluid velocities over the step, `(x(t+Δt) − x(t))/Δt`: the velocity eq. 23 asks for,
    /// also used for the emitters' energy, velocity difference and path (eqs. 9–22). From a
    /// world, [`World::step_velocities`], which under DFSPH include the part of the density
    /// solve's correction the stored velocities do not keep.
    pub velocities: &'a [Vector3<f32>],
    /// Fluid densities, for the colour field of the wave-crest rule; `None` uses `ρ0`.
    pub densities: Option<&'a [f32]>,
    /// Rest density `ρ0`.
    pub rest_density: f32,
    /// Grid over `positions`, cell size `h`.
    pub grid: &'a Grid,
    /// The fluid's kernel (support radius `h`).
    pub kernel: CubicSpline,
    /// Fluid particle radius `r`.
    pub particle_radius: f32,
    /// Mass of a fluid particle.
    pub particle_mass: f32,
    /// Gravity.
    pub gravity: Vector3<f32>,
    /// The domain; diffuse particles that leave it are deleted.
    pub domain: Aabb,
    /// The box whose faces are walls holding the fluid (a world's domain when it has walls),
    /// or `None` for an open domain. Its faces are the planes the fluid's first layer rests
    /// `r` inside (the domain's faces), not the layer of wall particles beyond them, so that
    /// the mirrored fluid continues the fluid's own lattice. A wall holds water as more water would: a diffuse
    /// particle's neighbour count for its class takes the fluid mirrored in each face within
    /// `h` of it too ([`crate::advection::advect`]), so a bubble beside a wall or on the floor
    /// under deep water is a bubble, not foam.
    pub walls: Option<Aabb>,
    /// Bodies to keep diffuse particles out of.
    pub obstacles: Option<Obstacles<'a>>,
}

/// A [`FluidState`] or step the diffuse pass cannot use; `field` names the part.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid `{field}`: {reason}")]
pub struct FluidStateError {
    /// The offending field of [`FluidState`], or `dt`.
    pub field: String,
    /// Why.
    pub reason: String,
}

impl FluidStateError {
    pub(crate) fn new(field: &str, reason: String) -> Self {
        Self {
            field: field.into(),
            reason,
        }
    }
}

impl<'a> FluidState<'a> {
    /// Checks what the pass relies on: one velocity (and density, if given) a particle, a
    /// grid over as many points as there are positions, with cells of the kernel's support
    /// radius, a positive particle radius, mass and rest density, a support radius of
    /// [`MIN_SUPPORT`] to [`MAX_SUPPORT`] particle radii, a finite gravity, a domain (and
    /// walls) whose corners are finite and ordered, and each obstacle set's grid over as many points
    /// as its positions. An engine that fills the fields itself gets an error naming the
    /// field, where a mismatch would otherwise index out of bounds or give wrong neighbours
    /// silently. Only the counts are checked, not where each point lies: a grid built over
    /// other positions of the same number passes (checking each point would cost a pass over
    /// the fluid every step).
    pub fn validate(&self) -> Result<(), FluidStateError> {
        let n = self.positions.len();
        if self.velocities.len() != n {
            return Err(FluidStateError::new(
                "velocities",
                format!("{} velocities for {n} positions", self.velocities.len()),
            ));
        }
        if let Some(d) = self.densities
            && d.len() != n
        {
            return Err(FluidStateError::new(
                "densities",
                format!("{} densities for {n} positions", d.len()),
            ));
        }
        if self.grid.len() != n {
            return Err(FluidStateError::new(
                "grid",
                format!(
                    "built over {} points, not the {n} positions",
                    self.grid.len()
                ),
            ));
        }
        for (field, v) in [
            ("particle_radius", self.particle_radius),
            ("particle_mass", self.particle_mass),
            ("rest_density", self.rest_density),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(FluidStateError::new(
                    field,
                    format!("must be positive and finite, got {v}"),
                ));
            }
        }
        // The bounds a world's configuration holds `h` to.
        let (h, r) = (self.kernel.support_radius(), self.particle_radius);
        let (lo, hi) = (MIN_SUPPORT * r, MAX_SUPPORT * r);
        if !sph_core::support_in_bounds(h, r) {
            return Err(FluidStateError::new(
                "kernel",
                format!(
                    "support radius {h} must lie between {MIN_SUPPORT}·particle_radius = {lo} \
                     and {MAX_SUPPORT}·particle_radius = {hi}"
                ),
            ));
        }
        if (self.grid.cell_size() - h).abs() > 1e-6 * h {
            return Err(FluidStateError::new(
                "grid",
                format!(
                    "cells of {} where the kernel's support radius is {h}",
                    self.grid.cell_size()
                ),
            ));
        }
        if !self.gravity.iter().all(|g| g.is_finite()) {
            return Err(FluidStateError::new(
                "gravity",
                format!("must be finite, got {:?}", self.gravity),
            ));
        }
        for (field, b) in [("domain", Some(self.domain)), ("walls", self.walls)] {
            let Some(Aabb { min: lo, max: hi }) = b else {
                continue;
            };
            if !(0..3).all(|a| lo[a].is_finite() && hi[a].is_finite() && lo[a] < hi[a]) {
                return Err(FluidStateError::new(
                    field,
                    format!("must have finite corners, min below max, got {lo:?} to {hi:?}"),
                ));
            }
        }
        for set in self.obstacles.iter().flat_map(|o| o.sets.iter().flatten()) {
            if set.grid().len() != set.positions().len() {
                return Err(FluidStateError::new(
                    "obstacles",
                    format!(
                        "a grid built over {} points for {} positions",
                        set.grid().len(),
                        set.positions().len()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The state of `world` after its last step.
    pub fn of_world(world: &'a World) -> Self {
        let boundary = world.boundary();
        let walls = world.walls().is_some() as usize;
        Self {
            positions: world.positions(),
            velocities: world.step_velocities(),
            densities: Some(world.densities()),
            rest_density: world.config().rest_density,
            grid: world.fluid_grid(),
            kernel: *world.kernel(),
            particle_radius: world.config().particle_radius,
            particle_mass: world.particle_mass(),
            gravity: Vector3::from(world.config().gravity),
            domain: world.config().domain,
            walls: world.config().walls.then_some(world.config().domain),
            obstacles: (boundary.body_count() > walls).then(|| Obstacles {
                sets: std::array::from_fn(|k| {
                    let layer = &boundary.layers()[k];
                    // The walls, body 0 of the static layer, come first in it.
                    let first = match world.walls() {
                        Some(id) if k == Boundary::STATIC => boundary.body_positions(id).len(),
                        _ => 0,
                    };
                    ObstacleSet::new(layer.grid(), layer.positions(), first)
                }),
            }),
        }
    }

    /// Number of fluid particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there is no fluid.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Calls `f(j, x_j)` for every fluid particle within the support radius of the point `x`.
    #[inline]
    pub fn for_each_neighbor_of_point(
        &self,
        x: &Vector3<f32>,
        f: impl FnMut(usize, &Vector3<f32>),
    ) {
        let h = self.kernel.support_radius();
        self.grid.for_each_neighbor(x, h, self.positions, f);
    }

    /// Calls `f(j, x_ij, r)` for every fluid neighbour `j ≠ i` of fluid particle `i` within
    /// the support radius, with `x_ij = x_i − x_j`, `r = |x_ij| > 0`.
    #[inline]
    pub fn for_each_neighbor(&self, i: usize, mut f: impl FnMut(usize, Vector3<f32>, f32)) {
        let h2 = self.kernel.support_radius_squared();
        let xi = self.positions[i];
        let coord = self.grid.coord(self.grid.cell_of(i));
        self.grid
            .for_each_point_in(&self.grid.cells_around(coord), |j| {
                let xij = xi - self.positions[j];
                let r2 = xij.norm_squared();
                if r2 < h2 && r2 > 0.0 {
                    f(j, xij, r2.sqrt());
                }
            });
    }
}
