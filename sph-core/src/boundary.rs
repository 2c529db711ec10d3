//! Boundary particles (Akinci, Ihmsen, Akinci, Solenthaler, Teschner 2012, "Versatile
//! rigid-fluid coupling for incompressible SPH").
//!
//! Every solid — the domain's walls, a static obstacle, a moving rigid body — is a set of
//! boundary particles on its surface. Each particle `b` carries the volume
//! `V_b = 1 / Σ_k W_bk`, the sum over the particles `k` of its own body, as scheme.md §1
//! reads (Akinci 2012's eq. 4 sums over every boundary neighbour; here two bodies that touch
//! keep the volumes of their own sampling, so the fluid in the gap between them sees both in
//! full), so that `Ψ_b = ρ0·V_b` (eq. 5) corrects for irregular or sparse sampling. The fluid sees
//! `Σ_b Ψ_b W_ib` in its density and `−Σ_b Ψ_b (p_i/ρ_i²) ∇W_ib` in its pressure
//! acceleration (scheme.md §1); the opposite force on each boundary particle is gathered into
//! [`Boundary::body_forces`] so that a rigid-body engine can apply it.
//!
//! A movable body keeps its particle count; its owner rewrites positions and velocities
//! every step through [`Boundary::body_motion_mut`]. Volumes are computed once, when
//! the body is added, over its own particles; they are invariant under its rigid motion.

use crate::{ConfigError, CubicSpline, Grid};
use nalgebra::Vector3;
use rayon::prelude::*;
use std::ops::Range;

/// Handle to one body's boundary particles in a [`Boundary`], as [`crate::World`] hands it
/// out when the body is added (its index in the order of adding; a removed body's index is
/// never reused). Only a world makes them; the `Boundary` and `World` methods that take one
/// panic on a handle from another world that this one never handed out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct BodyId(pub(crate) usize);

impl BodyId {
    /// The body's index in the order bodies were added to its world (the walls, when on,
    /// are 0).
    pub fn index(self) -> usize {
        self.0
    }
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct Body {
    /// [`Boundary::STATIC`] or [`Boundary::MOVING`].
    pub(crate) layer: usize,
    /// Its particles in the layer; empty once the body is removed (a body is never added
    /// without particles).
    pub(crate) range: Range<usize>,
}

/// Boundary particles that share a grid: all static bodies, or all movable ones.
#[derive(Clone, Debug)]
pub struct Layer {
    positions: Vec<Vector3<f32>>,
    velocities: Vec<Vector3<f32>>,
    volumes: Vec<f32>,
    forces: Vec<Vector3<f32>>,
    grid: Grid,
    dirty: bool,
    /// Whether motion was handed out ([`Boundary::body_motion_mut`]) since its values were
    /// last checked ([`Boundary::check_motion`]).
    edited: bool,
}

impl Layer {
    fn new(cell_size: f32) -> Self {
        Self {
            positions: Vec::new(),
            velocities: Vec::new(),
            volumes: Vec::new(),
            forces: Vec::new(),
            grid: Grid::new(cell_size),
            dirty: true,
            edited: false,
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the layer holds no particle.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Positions (m).
    pub fn positions(&self) -> &[Vector3<f32>] {
        &self.positions
    }

    /// Velocities (m/s), used by the boundary viscosity; empty in the static layer, whose
    /// particles are at rest.
    pub fn velocities(&self) -> &[Vector3<f32>] {
        &self.velocities
    }

    /// The volumes `V_b` (m³); `Ψ_b = ρ0·V_b`.
    pub fn volumes(&self) -> &[f32] {
        &self.volumes
    }

    /// The fluid's force (N) on each particle in the last step; empty in the static layer,
    /// whose forces no one applies.
    pub fn forces(&self) -> &[Vector3<f32>] {
        &self.forces
    }

    /// The grid over the positions (cell size `h`), current after each step.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The grid, positions, velocities and volumes to read and the forces to write.
    #[allow(clippy::type_complexity)]
    pub(crate) fn reaction_parts(
        &mut self,
    ) -> (
        &Grid,
        &[Vector3<f32>],
        &[Vector3<f32>],
        &[f32],
        &mut [Vector3<f32>],
    ) {
        (
            &self.grid,
            &self.positions,
            &self.velocities,
            &self.volumes,
            &mut self.forces,
        )
    }
}

/// All boundary particles of a world, in two layers: the static bodies (the domain's walls,
/// fixed obstacles), whose grid is built once, and the movable bodies, whose grid is rebuilt
/// after they move — so a moving body never costs a rebuild over the walls.
#[derive(Clone, Debug)]
pub struct Boundary {
    layers: [Layer; 2],
    bodies: Vec<Body>,
}

impl Boundary {
    /// The layer of static bodies.
    pub const STATIC: usize = 0;
    /// The layer of movable bodies.
    pub const MOVING: usize = 1;

    pub(crate) fn new(cell_size: f32) -> Self {
        Self {
            layers: [Layer::new(cell_size), Layer::new(cell_size)],
            bodies: Vec::new(),
        }
    }

    /// Adds a body sampled as `points`, computing each particle's volume over the body's own
    /// particles with `kernel`. A static body's particles are stored in the Z-order of its
    /// own grid rather than as given (**\[choice\]**): nothing moves them later, and a layer
    /// that holds one static body (the domain's walls) then has its points in grid order,
    /// which spares its grid 8 bytes a particle. Movable bodies keep their order, which
    /// their owner's pose updates rely on.
    pub(crate) fn add_body(
        &mut self,
        points: &[Vector3<f32>],
        movable: bool,
        kernel: &CubicSpline,
    ) -> BodyId {
        let mut grid = Grid::new(kernel.support_radius());
        grid.build(points);
        let h = kernel.support_radius();
        let volumes: Vec<f32> = points
            .par_iter()
            .map(|x| {
                let mut delta = 0.0;
                grid.for_each_neighbor(x, h, points, |_, xk| delta += kernel.w((x - xk).norm()));
                1.0 / delta
            })
            .collect();
        let order = match grid.order() {
            Some(order) if !movable => order.to_vec(),
            _ => Vec::new(),
        };
        drop(grid);
        let index = if movable { Self::MOVING } else { Self::STATIC };
        let layer = &mut self.layers[index];
        let start = layer.positions.len();
        if order.is_empty() {
            layer.positions.extend_from_slice(points);
            layer.volumes.extend(volumes);
        } else {
            let sorted = order.iter().map(|&j| j as usize);
            layer.positions.extend(sorted.clone().map(|j| points[j]));
            layer.volumes.extend(sorted.map(|j| volumes[j]));
        }
        // Static particles keep no velocity (zero) and no force (never applied).
        if movable {
            layer
                .velocities
                .extend(std::iter::repeat_n(Vector3::zeros(), points.len()));
            layer
                .forces
                .extend(std::iter::repeat_n(Vector3::zeros(), points.len()));
        }
        layer.dirty = true;
        self.bodies.push(Body {
            layer: index,
            range: start..layer.positions.len(),
        });
        BodyId(self.bodies.len() - 1)
    }

    /// Number of boundary particles.
    pub fn len(&self) -> usize {
        self.layers.iter().map(Layer::len).sum()
    }

    /// Whether there is no boundary particle.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of bodies ever added, removed ones included (the bound of [`BodyId::index`]).
    pub fn body_count(&self) -> usize {
        self.bodies.len()
    }

    /// Whether body `id` is here and not removed (false for an id of another world's that
    /// this one never handed out).
    pub fn contains(&self, id: BodyId) -> bool {
        self.bodies.get(id.0).is_some_and(|b| !b.range.is_empty())
    }

    /// Removes body `id`'s particles; the other bodies keep their ids and their particles'
    /// order. A removed body has no particles: the methods that take its id see empty
    /// slices. Removing it again does nothing.
    pub(crate) fn remove_body(&mut self, id: BodyId) {
        let Body { layer: k, range } = self.bodies[id.0].clone();
        if range.is_empty() {
            return;
        }
        let layer = &mut self.layers[k];
        layer.positions.drain(range.clone());
        layer.volumes.drain(range.clone());
        if k == Self::MOVING {
            layer.velocities.drain(range.clone());
            layer.forces.drain(range.clone());
        }
        layer.dirty = true;
        for b in self.bodies.iter_mut().filter(|b| b.layer == k) {
            if b.range.start >= range.end {
                b.range = b.range.start - range.len()..b.range.end - range.len();
            }
        }
        self.bodies[id.0].range = 0..0;
    }

    /// The two layers, [`Boundary::STATIC`] and [`Boundary::MOVING`].
    pub fn layers(&self) -> &[Layer; 2] {
        &self.layers
    }

    /// Whether body `id` may move (and so has its reaction forces gathered); for a removed
    /// body, whether it could.
    ///
    /// # Panics
    /// If this boundary's world never handed out `id` ([`BodyId`]).
    pub fn is_movable(&self, id: BodyId) -> bool {
        self.bodies[id.0].layer == Self::MOVING
    }

    /// Whether any body may move.
    pub fn has_movable(&self) -> bool {
        !self.layers[Self::MOVING].is_empty()
    }

    fn part<'a, T>(&'a self, id: BodyId, f: impl Fn(&'a Layer) -> &'a [T]) -> &'a [T] {
        let b = &self.bodies[id.0];
        let column = f(&self.layers[b.layer]);
        if column.is_empty() {
            &[]
        } else {
            &column[b.range.clone()]
        }
    }

    /// Body `id`'s particle positions (m): for a movable body in the order they were given,
    /// for a static one in the Z-order of its own grid.
    ///
    /// # Panics
    /// If this boundary's world never handed out `id` ([`BodyId`]).
    pub fn body_positions(&self, id: BodyId) -> &[Vector3<f32>] {
        self.part(id, |l| &l.positions)
    }

    /// Body `id`'s particle velocities (m/s); empty for a static body (at rest).
    ///
    /// # Panics
    /// If this boundary's world never handed out `id` ([`BodyId`]).
    pub fn body_velocities(&self, id: BodyId) -> &[Vector3<f32>] {
        self.part(id, |l| &l.velocities)
    }

    /// Body `id`'s particle volumes (m³).
    ///
    /// # Panics
    /// If this boundary's world never handed out `id` ([`BodyId`]).
    pub fn body_volumes(&self, id: BodyId) -> &[f32] {
        self.part(id, |l| &l.volumes)
    }

    /// The force (N) the fluid exerted on each of body `id`'s particles in the last step:
    /// pressure and viscous reaction, the exact opposite of what the particle did to the
    /// fluid. Gathered for movable bodies only; empty for static ones.
    ///
    /// # Panics
    /// If this boundary's world never handed out `id` ([`BodyId`]).
    pub fn body_forces(&self, id: BodyId) -> &[Vector3<f32>] {
        self.part(id, |l| &l.forces)
    }

    /// Positions and velocities of a movable body's particles, to be overwritten with the
    /// body's new pose (e.g. `x = R·x_body + t`, `v = ω × (x − c) + v_c`). The grid is
    /// rebuilt before the next step.
    ///
    /// # Panics
    /// If the body is not movable, or this boundary's world never handed out `id`.
    pub fn body_motion_mut(&mut self, id: BodyId) -> (&mut [Vector3<f32>], &mut [Vector3<f32>]) {
        let body = &self.bodies[id.0];
        assert!(body.layer == Self::MOVING, "body {} is static", id.0);
        let layer = &mut self.layers[Self::MOVING];
        layer.dirty = true;
        layer.edited = true;
        let r = body.range.clone();
        (&mut layer.positions[r.clone()], &mut layer.velocities[r])
    }

    /// The first movable body's particle whose position or velocity is not finite, as
    /// `(body, particle of the body, quantity)`, among motion handed out by
    /// [`Boundary::body_motion_mut`] since the last check that found none (which clears the
    /// mark).
    pub(crate) fn check_motion(&mut self) -> Option<(BodyId, usize, &'static str)> {
        let layer = &self.layers[Self::MOVING];
        if !layer.edited {
            return None;
        }
        let finite = |v: &Vector3<f32>| v.iter().all(|c| c.is_finite());
        for (b, body) in self.bodies.iter().enumerate() {
            if body.layer != Self::MOVING {
                continue;
            }
            for (quantity, values) in [
                ("position", &layer.positions[body.range.clone()]),
                ("velocity", &layer.velocities[body.range.clone()]),
            ] {
                if let Some(k) = values.iter().position(|v| !finite(v)) {
                    return Some((BodyId(b), k, quantity));
                }
            }
        }
        self.layers[Self::MOVING].edited = false;
        None
    }

    /// The particles and bodies without the grids (rebuilt from them), for a checkpoint.
    pub(crate) fn state(&self) -> BoundaryState {
        BoundaryState {
            layers: self.layers.clone().map(|l| LayerState {
                positions: l.positions,
                velocities: l.velocities,
                volumes: l.volumes,
            }),
            bodies: self.bodies.clone(),
        }
    }

    pub(crate) fn from_state(state: BoundaryState, cell_size: f32) -> Self {
        let layers = state.layers.map(|l| {
            let n = l.velocities.len();
            Layer {
                positions: l.positions,
                velocities: l.velocities,
                volumes: l.volumes,
                forces: vec![Vector3::zeros(); n],
                grid: Grid::new(cell_size),
                dirty: true,
                edited: false,
            }
        });
        let mut b = Self {
            layers,
            bodies: state.bodies,
        };
        b.update_grid();
        b
    }

    /// Rebuilds the grids of layers whose bodies moved or were added; returns whether any
    /// was rebuilt.
    pub(crate) fn update_grid(&mut self) -> bool {
        let mut rebuilt = false;
        for (k, layer) in self.layers.iter_mut().enumerate() {
            if layer.dirty {
                layer.grid.build(&layer.positions);
                layer.dirty = false;
                if k == Self::STATIC {
                    layer.grid.release_scratch();
                }
                rebuilt = true;
            }
        }
        rebuilt
    }

    /// The largest speed of a movable body's particle (m/s).
    pub(crate) fn max_movable_speed(&self) -> f32 {
        self.layers[Self::MOVING]
            .velocities
            .iter()
            .map(|v| v.norm_squared())
            .fold(0.0, f32::max)
            .sqrt()
    }

    pub(crate) fn layer_mut(&mut self, k: usize) -> &mut Layer {
        &mut self.layers[k]
    }
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct LayerState {
    pub(crate) positions: Vec<Vector3<f32>>,
    pub(crate) velocities: Vec<Vector3<f32>>,
    pub(crate) volumes: Vec<f32>,
}

/// A boundary's particles and bodies, as a checkpoint holds them.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct BoundaryState {
    pub(crate) layers: [LayerState; 2],
    pub(crate) bodies: Vec<Body>,
}

impl BoundaryState {
    /// The particles of body `k`, if it exists and is static.
    pub(crate) fn static_body(&self, k: usize) -> Option<&[Vector3<f32>]> {
        let b = self.bodies.get(k).filter(|b| b.layer == Boundary::STATIC)?;
        self.layers[b.layer].positions.get(b.range.clone())
    }

    /// Refuses a saved boundary that no world could have written: arrays of different
    /// lengths, bodies whose particle ranges overlap, leave a gap or lie outside their layer
    /// (each layer's particles are its bodies', one after another in the order they were
    /// added), and positions, velocities or volumes that are not finite (volumes positive).
    pub(crate) fn check(&self) -> Result<(), ConfigError> {
        let [fixed, moving] = &self.layers;
        let sizes_agree = fixed.velocities.is_empty()
            && fixed.volumes.len() == fixed.positions.len()
            && moving.velocities.len() == moving.positions.len()
            && moving.volumes.len() == moving.positions.len();
        if !sizes_agree {
            return Err(ConfigError::new(
                "boundary.layers",
                "particle arrays of different lengths",
            ));
        }
        for (k, layer) in self.layers.iter().enumerate() {
            let mut end = 0;
            for (b, body) in self.bodies.iter().enumerate() {
                if body.layer >= 2 {
                    return Err(ConfigError::new(
                        format!("boundary.bodies[{b}].layer"),
                        format!("{} is not a layer (0 static, 1 movable)", body.layer),
                    ));
                }
                if body.layer != k {
                    continue;
                }
                // A removed body's range is `0..0`; no other empty one is written, and a
                // reversed or out-of-layer one panicked when sliced.
                if body.range.is_empty() {
                    if body.range != (0..0) {
                        return Err(ConfigError::new(
                            format!("boundary.bodies[{b}].range"),
                            format!("{:?} is empty but not a removed body's 0..0", body.range),
                        ));
                    }
                    continue;
                }
                if body.range.start != end || body.range.end > layer.positions.len() {
                    return Err(ConfigError::new(
                        format!("boundary.bodies[{b}].range"),
                        format!(
                            "particles {:?} do not follow the layer's previous body, which \
                             ends at {end}, within its {} particles",
                            body.range,
                            layer.positions.len()
                        ),
                    ));
                }
                end = body.range.end;
            }
            if end != layer.positions.len() {
                return Err(ConfigError::new(
                    format!("boundary.layers[{k}]"),
                    format!(
                        "its bodies hold {end} of its {} particles",
                        layer.positions.len()
                    ),
                ));
            }
            let finite = |v: &Vector3<f32>| v.iter().all(|c| c.is_finite());
            for (name, values) in [
                ("positions", &layer.positions),
                ("velocities", &layer.velocities),
            ] {
                if let Some(i) = values.iter().position(|v| !finite(v)) {
                    return Err(ConfigError::new(
                        format!("boundary.layers[{k}].{name}"),
                        format!("particle {i} is not finite: {:?}", values[i]),
                    ));
                }
            }
            if let Some(i) = layer
                .volumes
                .iter()
                .position(|v| !(v.is_finite() && *v > 0.0))
            {
                return Err(ConfigError::new(
                    format!("boundary.layers[{k}].volumes"),
                    format!(
                        "particle {i}'s volume {} is not positive and finite",
                        layer.volumes[i]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The distance between a flat wall of boundary particles and the first layer of a fluid
/// lattice, both of spacing `d`, at which that layer is at rest density.
///
/// A single Akinci layer stands in for the whole missing half-space, so fluid placed half a
/// spacing from it is some 50% too dense (for `h = 2d`); the layer must sit about `1.1·d`
/// away (the value this returns for `h = 2d`). [`crate::World`] samples the domain's walls
/// this far outside the first fluid layer, so a block that fills the domain starts at rest.
/// Solved by bisection on the kernel sums over an infinite plane and half-lattice.
pub fn rest_distance(kernel: &CubicSpline, d: f32) -> f32 {
    let h = kernel.support_radius() as f64;
    let d = d as f64;
    let m = (h / d).ceil() as i64 + 1;
    let w = |x: f64, y: f64, z: f64| kernel.w((x * x + y * y + z * z).sqrt() as f32) as f64;
    let mut plane_self = 0.0;
    for i in -m..=m {
        for k in -m..=m {
            plane_self += w(i as f64 * d, 0.0, k as f64 * d);
        }
    }
    let volume = 1.0 / plane_self;
    let relative_density = |gap: f64| {
        let mut fluid = 0.0;
        let mut wall = 0.0;
        for i in -m..=m {
            for k in -m..=m {
                let (x, z) = (i as f64 * d, k as f64 * d);
                wall += w(x, gap, z);
                for j in 0..=m {
                    fluid += w(x, j as f64 * d, z);
                }
            }
        }
        fluid * d * d * d + wall * volume
    };
    let (mut lo, mut hi) = (0.5 * d, h);
    if relative_density(lo) <= 1.0 {
        return lo as f32;
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if relative_density(mid) > 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (0.5 * (lo + hi)) as f32
}

/// Samples the surface of the box `min`–`max` on a lattice of spacing at most `spacing`:
/// each edge of length `L` is cut into `⌈L/spacing⌉` equal intervals and every lattice point
/// on one of the six faces is kept once. No gap on the surface is wider than `spacing`.
///
/// # Panics
/// If `spacing` is not positive and finite, or the surface holds more than
/// [`crate::MAX_PARTICLES`] points ([`box_surface_count`] tells beforehand): a spacing of 0
/// once allocated until the process was killed.
pub fn sample_box_surface(min: [f32; 3], max: [f32; 3], spacing: f32) -> Vec<Vector3<f32>> {
    assert!(
        spacing.is_finite() && spacing > 0.0,
        "sample_box_surface: spacing {spacing} is not positive and finite"
    );
    let count = box_surface_count(min, max, spacing);
    assert!(
        count <= crate::MAX_PARTICLES as f64,
        "sample_box_surface: {count:.3e} points, more than MAX_PARTICLES"
    );
    let n = surface_lattice(min, max, spacing).map(|n| n as usize);
    let step: [f32; 3] = std::array::from_fn(|a| (max[a] - min[a]) / n[a] as f32);
    let mut points = Vec::new();
    for k in 0..=n[2] {
        for j in 0..=n[1] {
            // Inside the y and z faces only the two x faces hold points.
            let on_face_jk = j == 0 || j == n[1] || k == 0 || k == n[2];
            let stride = if on_face_jk { 1 } else { n[0] };
            for i in (0..=n[0]).step_by(stride) {
                points.push(Vector3::new(
                    min[0] + i as f32 * step[0],
                    min[1] + j as f32 * step[1],
                    min[2] + k as f32 * step[2],
                ));
            }
        }
    }
    points
}

/// Intervals along each edge of [`sample_box_surface`]'s lattice, `⌈L/spacing⌉` and at
/// least one, as floats so that a spacing far too small for the box does not overflow.
fn surface_lattice(min: [f32; 3], max: [f32; 3], spacing: f32) -> [f64; 3] {
    std::array::from_fn(|a| (((max[a] - min[a]) / spacing).ceil() as f64).max(1.0))
}

/// The number of points [`sample_box_surface`] places, without placing them: the lattice's
/// `(n_x + 1)(n_y + 1)(n_z + 1)` points less its interior's `(n_x − 1)(n_y − 1)(n_z − 1)`.
pub fn box_surface_count(min: [f32; 3], max: [f32; 3], spacing: f32) -> f64 {
    let n = surface_lattice(min, max, spacing);
    // Π(n + 1) − Π(n − 1) expanded, so that a box far larger than its spacing does not
    // cancel to 0 in floating point: 2·Σ_{i<j} m_i·m_j − 4·Σ m_i + 8 with m = n + 1.
    let m = n.map(|n| n + 1.0);
    2.0 * (m[0] * m[1] + m[0] * m[2] + m[1] * m[2]) - 4.0 * (m[0] + m[1] + m[2]) + 8.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_surface_count_is_the_sampled_count() {
        for (max, spacing) in [
            ([1.0, 0.5, 0.3], 0.1),
            ([2.0, 0.05, 1.3], 0.1),
            ([0.3, 0.3, 0.3], 0.07),
        ] {
            let points = sample_box_surface([0.0; 3], max, spacing);
            assert_eq!(
                box_surface_count([0.0; 3], max, spacing),
                points.len() as f64,
                "{max:?} at {spacing}"
            );
        }
        // A spacing far too small counts without overflowing, and a box far too large
        // without cancelling to 0 (it once let a domain of 10¹⁸ m past the memory check).
        assert!(box_surface_count([0.0; 3], [128.0; 3], 1e-9) > 1e22);
        let huge = box_surface_count([0.0; 3], [1e18; 3], 0.1);
        assert!((huge / 6e38 - 1.0).abs() < 1e-6, "{huge}");
    }

    #[test]
    fn box_surface_has_no_duplicates_and_no_gaps() {
        let points = sample_box_surface([0.0, 0.0, 0.0], [1.0, 0.5, 0.3], 0.1);
        // 11 × 6 × 4 lattice, minus the 9 × 4 × 2 interior.
        assert_eq!(points.len(), 11 * 6 * 4 - 9 * 4 * 2);
        let mut keys: Vec<_> = points
            .iter()
            .map(|p| ((p.x * 1e4) as i64, (p.y * 1e4) as i64, (p.z * 1e4) as i64))
            .collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), points.len());
        // Every point of the top face is within spacing·√2/2 of a sample.
        for u in 0..50 {
            for v in 0..30 {
                let q = Vector3::new(u as f32 / 49.0, 0.5, 0.3 * v as f32 / 29.0);
                let d = points
                    .iter()
                    .map(|p| (p - q).norm())
                    .fold(f32::MAX, f32::min);
                assert!(
                    d <= 0.1 * std::f32::consts::FRAC_1_SQRT_2 + 1e-5,
                    "{q:?}: {d}"
                );
            }
        }
    }

    #[test]
    fn rest_distance_for_the_default_support() {
        // h = 2d: the first fluid layer is at rest density 1.09–1.10 d from the wall (the
        // kernel sums worked out independently in double precision).
        let d = 0.05;
        let gap = rest_distance(&CubicSpline::new(2.0 * d), d) / d;
        assert!((1.09..1.10).contains(&gap), "gap {gap} d");
        // A wider support sees more of the missing half-space; still beyond half a spacing.
        let gap3 = rest_distance(&CubicSpline::new(3.0 * d), d) / d;
        assert!(gap3 > 0.5 && gap3 < 3.0, "gap {gap3} d");
    }

    #[test]
    fn volume_of_a_dense_plane_matches_its_area_density() {
        // On a large plane sampled at spacing s with a support much larger than s, the kernel
        // sum approaches the area density times the kernel's planar integral; checking the
        // ratio between two spacings avoids the integral: V ∝ s² up to discretisation.
        let kernel = CubicSpline::new(0.2);
        let plane = |s: f32| -> f32 {
            let n = (2.0 / s) as i32;
            let pts: Vec<_> = (-n..=n)
                .flat_map(|i| (-n..=n).map(move |k| Vector3::new(i as f32 * s, 0.0, k as f32 * s)))
                .collect();
            let mut b = Boundary::new(0.2);
            let id = b.add_body(&pts, false, &kernel);
            // The particle at the centre (a static body is stored in Z-order).
            let centre = pts[pts.len() / 2];
            let k = b.body_positions(id).iter().position(|x| *x == centre);
            b.body_volumes(id)[k.expect("the centre particle")]
        };
        let ratio = plane(0.02) / plane(0.04);
        assert!((ratio - 0.25).abs() < 0.01, "ratio {ratio}");
    }
}
