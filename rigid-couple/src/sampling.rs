//! Surface sampling of collider shapes into boundary particles (Akinci et al. 2012, §3: one
//! layer of particles on the solid's surface, their volumes `Ψ` correcting for the spacing).
//!
//! Every shape is sampled on its *inset* surface, `inset` inside the collider's own surface,
//! with neighbouring samples at most `spacing` apart along it. `sph-core`'s fluid keeps its
//! first particle layer `rest_distance` from a boundary layer, which puts the fluid's
//! effective surface `rest_distance − r` in front of the layer ([`sph_core::World::boundary_inset`]);
//! sampling that far inside makes the fluid see the collider's own surface, so the body
//! displaces its own volume and Archimedes' force comes out right.
//!
//! **Spacing.** [`crate::Coupling`] uses `spacing = 2r`, the fluid's particle diameter: no
//! gap between samples lets a fluid particle (radius `r`) through. The primitives are sampled
//! in rings (spheres, capsules, cylinders, cones) or on a lattice (boxes) whose rows and
//! points are at most `spacing` apart; triangle meshes and convex polyhedra on a barycentric
//! lattice per triangle, moved inward along the surface normal. Every point of the collider's
//! surface is then within `spacing` of a sample where the surface is flat or smoothly
//! curved (the coverage the tests check for each shape kind). Insetting rounds edges off: at
//! an edge of interior angle `θ` the nearest sample is up to
//! about `√((inset / sin(θ/2))² + (spacing/2)²)` away, at a box's corner `√3·inset`. Parts thinner
//! than twice the inset — a thin plate, a cone's tip, a sharp vertex — collapse onto a single
//! sheet, line or point rather than inverting.

use crate::CouplingError;
use rapier3d::math::{Pose, Vector};
use rapier3d::parry::shape::{
    Ball, Capsule, Compound, Cone, ConvexPolyhedron, Cuboid, Cylinder, Shape, ShapeType, TriMesh,
};
use std::collections::HashMap;
use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// How a surface is sampled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampling {
    /// Largest distance between neighbouring samples along the surface (m).
    pub spacing: f32,
    /// How far inside the collider's surface the samples lie (m).
    pub inset: f32,
}

/// Samples `shape` (in its own frame) as described in the module documentation; the points
/// are in the shape's frame.
pub fn sample_shape(shape: &dyn Shape, sampling: &Sampling) -> Result<Vec<Vector>, CouplingError> {
    let s = sampling.spacing;
    let e = sampling.inset;
    if !(s > 0.0 && s.is_finite()) {
        return Err(CouplingError::Sampling(format!(
            "spacing {s} must be positive and finite"
        )));
    }
    if !(e >= 0.0 && e.is_finite()) {
        return Err(CouplingError::Sampling(format!(
            "inset {e} must be non-negative and finite"
        )));
    }
    check_dimensions(shape)?;
    // A size near `f32::MAX` can make the count not a number (∞ − ∞): more than any.
    let planned = Some(planned_samples(shape, s))
        .filter(|p| !p.is_nan())
        .unwrap_or(f64::INFINITY);
    if planned > sph_core::MAX_PARTICLES as f64 {
        return Err(CouplingError::Sampling(format!(
            "the shape would take some {planned:.3e} samples at spacing {s}, more than the {} \
             a world can index",
            sph_core::MAX_PARTICLES
        )));
    }
    let mut points = Vec::new();
    match shape.shape_type() {
        ShapeType::Ball => {
            let b: &Ball = shape.as_ball().expect("ball");
            sample_ball(Vector::ZERO, (b.radius - e).max(0.0), s, &mut points);
        }
        ShapeType::Cuboid => {
            let c: &Cuboid = shape.as_cuboid().expect("cuboid");
            sample_cuboid(
                (c.half_extents - Vector::splat(e)).max(Vector::ZERO),
                s,
                &mut points,
            );
        }
        ShapeType::Cylinder => {
            let c: &Cylinder = shape.as_cylinder().expect("cylinder");
            sample_cylinder(
                (c.half_height - e).max(0.0),
                (c.radius - e).max(0.0),
                s,
                &mut points,
            );
        }
        ShapeType::Cone => {
            let c: &Cone = shape.as_cone().expect("cone");
            sample_cone(c.half_height, c.radius, e, s, &mut points);
        }
        ShapeType::Capsule => {
            let c: &Capsule = shape.as_capsule().expect("capsule");
            sample_capsule(
                c.segment.a,
                c.segment.b,
                (c.radius - e).max(0.0),
                s,
                &mut points,
            );
        }
        ShapeType::ConvexPolyhedron => {
            let c: &ConvexPolyhedron = shape.as_convex_polyhedron().expect("convex polyhedron");
            let (vertices, triangles) = c.to_trimesh();
            sample_mesh(&vertices, &triangles, e, s, &mut points)?;
        }
        ShapeType::TriMesh => {
            let m: &TriMesh = shape.as_trimesh().expect("trimesh");
            sample_mesh(m.vertices(), m.indices(), e, s, &mut points)?;
        }
        ShapeType::Compound => {
            let c: &Compound = shape.as_compound().expect("compound");
            for (pose, part) in c.shapes() {
                let local = sample_shape(part.as_ref(), sampling)?;
                points.extend(local.into_iter().map(|p| pose.transform_point(p)));
            }
        }
        other => {
            return Err(CouplingError::UnsupportedShape(format!("{other:?}")));
        }
    }
    Ok(points)
}

/// Refuses a primitive whose dimensions are NaN, infinite or negative, or all zero (a
/// point, which no fluid particle would feel and which gives a dynamic body no mass); a
/// zero thickness on some axes is a sheet or a line, sampled as such. Meshes are checked by
/// their sampling, compounds part by part.
fn check_dimensions(shape: &dyn Shape) -> Result<(), CouplingError> {
    let (kind, dims): (&str, Vec<(&str, f32)>) = match shape.shape_type() {
        ShapeType::Ball => (
            "ball",
            vec![("radius", shape.as_ball().expect("ball").radius)],
        ),
        ShapeType::Cuboid => {
            let h = shape.as_cuboid().expect("cuboid").half_extents;
            (
                "cuboid",
                vec![
                    ("half extent x", h.x),
                    ("half extent y", h.y),
                    ("half extent z", h.z),
                ],
            )
        }
        ShapeType::Cylinder => {
            let c = shape.as_cylinder().expect("cylinder");
            (
                "cylinder",
                vec![("half height", c.half_height), ("radius", c.radius)],
            )
        }
        ShapeType::Cone => {
            let c = shape.as_cone().expect("cone");
            (
                "cone",
                vec![("half height", c.half_height), ("radius", c.radius)],
            )
        }
        ShapeType::Capsule => {
            let c = shape.as_capsule().expect("capsule");
            let length = (c.segment.b - c.segment.a).length();
            (
                "capsule",
                vec![("segment length", length), ("radius", c.radius)],
            )
        }
        ShapeType::ConvexPolyhedron | ShapeType::TriMesh => {
            let v: &[Vector] = match shape.as_trimesh() {
                Some(m) => m.vertices(),
                None => shape.as_convex_polyhedron().expect("polyhedron").points(),
            };
            if let Some(i) = v.iter().position(|p| !p.is_finite()) {
                return Err(CouplingError::Mesh(format!(
                    "vertex {i} is not finite: {:?}",
                    v[i]
                )));
            }
            return Ok(());
        }
        _ => return Ok(()),
    };
    if let Some((name, d)) = dims.iter().find(|(_, d)| !(d.is_finite() && *d >= 0.0)) {
        return Err(CouplingError::Shape(format!(
            "{kind} {name} {d} must be non-negative and finite"
        )));
    }
    if dims.iter().all(|(_, d)| *d == 0.0) {
        return Err(CouplingError::Shape(format!(
            "{kind} has no extent: every dimension is 0"
        )));
    }
    Ok(())
}

/// An upper bound on the samples [`sample_shape`] places on `shape` at spacing `s` (the
/// inset only removes some), counted without placing them, in floating point so that a
/// shape far too large for its spacing gives a count rather than an overflow.
fn planned_samples(shape: &dyn Shape, s: f32) -> f64 {
    // Intervals over a length, as `intervals` counts them (in `f32`).
    let n = |length: f32| ((length / s).ceil() as f64).max(0.0);
    // A ring's points as `ring` counts them, one more for the rounding of its radius, and a
    // disc's (its centre and rings).
    let ring = |rho: f32| ((TAU * rho / s).ceil() as f64).max(3.0) + 1.0;
    let disc = |rho: f32| 1.0 + n(rho) * ring(rho);
    match shape.shape_type() {
        ShapeType::Ball => {
            let r = shape.as_ball().expect("ball").radius;
            (n(PI * r).max(2.0) + 1.0) * ring(r)
        }
        ShapeType::Cuboid => {
            let h = shape.as_cuboid().expect("cuboid").half_extents;
            let m = [h.x, h.y, h.z].map(|e| n(2.0 * e) + 1.0);
            if m.contains(&1.0) {
                m.iter().product()
            } else {
                // The lattice's points less its interior's, expanded as in `sph_core`.
                2.0 * (m[0] * m[1] + m[0] * m[2] + m[1] * m[2]) - 4.0 * (m[0] + m[1] + m[2]) + 8.0
            }
        }
        ShapeType::Cylinder => {
            let c = shape.as_cylinder().expect("cylinder");
            (n(2.0 * c.half_height) + 1.0) * ring(c.radius) + 2.0 * disc(c.radius)
        }
        ShapeType::Cone => {
            let c = shape.as_cone().expect("cone");
            let height = 2.0 * c.half_height;
            let slant = (height * height + c.radius * c.radius).sqrt();
            (n(slant) + 1.0) * ring(c.radius) + n(height) + 1.0 + disc(c.radius)
        }
        ShapeType::Capsule => {
            let c = shape.as_capsule().expect("capsule");
            let length = (c.segment.b - c.segment.a).length();
            (n(length) + 1.0) * ring(c.radius)
                + 2.0 * n(FRAC_PI_2 * c.radius).max(1.0) * ring(c.radius)
                + ring(c.radius).max(1.0)
        }
        ShapeType::ConvexPolyhedron | ShapeType::TriMesh => {
            let (vertices, triangles) = match shape.as_trimesh() {
                Some(m) => (m.vertices().to_vec(), m.indices().to_vec()),
                None => shape
                    .as_convex_polyhedron()
                    .expect("polyhedron")
                    .to_trimesh(),
            };
            // The vertices, then each triangle's interior lattice and half of its edges'
            // (a closed mesh's edge has two triangles; an edge's intervals are at most those
            // of its triangle's longest edge; an open mesh is refused before sampling).
            vertices.len() as f64
                + triangles
                    .iter()
                    .map(|t| {
                        let p =
                            t.map(|i| vertices.get(i as usize).copied().unwrap_or(Vector::ZERO));
                        let longest = (p[1] - p[0])
                            .length()
                            .max((p[2] - p[1]).length())
                            .max((p[0] - p[2]).length());
                        let k = n(longest).max(1.0);
                        1.5 * (k - 1.0) + (k - 1.0) * (k - 2.0).max(0.0) / 2.0
                    })
                    .sum::<f64>()
        }
        ShapeType::Compound => shape
            .as_compound()
            .expect("compound")
            .shapes()
            .iter()
            .map(|(_, part)| planned_samples(part.as_ref(), s))
            .sum(),
        _ => 0.0,
    }
}

/// A circle of radius `rho` about `centre` in the plane spanned by `u` and `w`, with points
/// at most `s` apart (one point if `rho` is below half a spacing), starting at angle `phase`
/// (radians).
fn ring(centre: Vector, u: Vector, w: Vector, rho: f32, s: f32, phase: f32, out: &mut Vec<Vector>) {
    if rho < 0.5 * s * 1e-3 {
        out.push(centre);
        return;
    }
    let n = ((TAU * rho / s).ceil() as usize).max(3);
    for k in 0..n {
        let a = phase + TAU * k as f32 / n as f32;
        out.push(centre + rho * (a.cos() * u + a.sin() * w));
    }
}

/// A flat disc of radius `rho` about `centre` (normal ⟂ `u`, `w`), without its rim: the
/// centre and concentric rings at most `s` apart.
fn disc_without_rim(centre: Vector, u: Vector, w: Vector, rho: f32, s: f32, out: &mut Vec<Vector>) {
    let n = (rho / s).ceil() as usize;
    out.push(centre);
    for k in 1..n {
        let r = rho * k as f32 / n as f32;
        ring(centre, u, w, r, s, 0.5 * k as f32, out);
    }
}

/// Equal intervals of at most `s` over `length`: the number of intervals (0 for a point).
fn intervals(length: f32, s: f32) -> usize {
    if length <= 1e-6 * s {
        0
    } else {
        (length / s).ceil() as usize
    }
}

fn sample_ball(centre: Vector, radius: f32, s: f32, out: &mut Vec<Vector>) {
    if radius <= 0.0 {
        out.push(centre);
        return;
    }
    // Latitude rings from pole to pole, at most `s` apart along a meridian.
    let n = intervals(PI * radius, s).max(2);
    for k in 0..=n {
        let polar = PI * k as f32 / n as f32;
        let c = centre + Vector::new(0.0, radius * polar.cos(), 0.0);
        ring(
            c,
            Vector::X,
            Vector::Z,
            radius * polar.sin(),
            s,
            0.5 * k as f32,
            out,
        );
    }
}

fn sample_cuboid(half: Vector, s: f32, out: &mut Vec<Vector>) {
    let n = [
        intervals(2.0 * half.x, s),
        intervals(2.0 * half.y, s),
        intervals(2.0 * half.z, s),
    ];
    let coord = |a: usize, i: usize| -> f32 {
        if n[a] == 0 {
            0.0
        } else {
            -half[a] + 2.0 * half[a] * i as f32 / n[a] as f32
        }
    };
    for k in 0..=n[2] {
        for j in 0..=n[1] {
            let on_face = j == 0 || j == n[1] || k == 0 || k == n[2];
            for i in 0..=n[0] {
                // A lattice point is on the surface if it is on an outer layer of any axis
                // (an axis of zero thickness makes every point a surface point).
                if on_face || i == 0 || i == n[0] {
                    out.push(Vector::new(coord(0, i), coord(1, j), coord(2, k)));
                }
            }
        }
    }
}

fn sample_cylinder(half_height: f32, radius: f32, s: f32, out: &mut Vec<Vector>) {
    let n = intervals(2.0 * half_height, s);
    for j in 0..=n {
        let y = if n == 0 {
            0.0
        } else {
            -half_height + 2.0 * half_height * j as f32 / n as f32
        };
        ring(
            Vector::new(0.0, y, 0.0),
            Vector::X,
            Vector::Z,
            radius,
            s,
            0.5 * j as f32,
            out,
        );
    }
    if radius > 0.0 {
        disc_without_rim(
            Vector::new(0.0, -half_height, 0.0),
            Vector::X,
            Vector::Z,
            radius,
            s,
            out,
        );
        if n > 0 {
            disc_without_rim(
                Vector::new(0.0, half_height, 0.0),
                Vector::X,
                Vector::Z,
                radius,
                s,
                out,
            );
        }
    }
}

/// A cone of apex `+half_height` and base radius `radius` at `−half_height`, inset by `e`:
/// the base rises by `e` and the slanted side moves `e` inward, which keeps the cone similar,
/// its apex lowered by `e / sin α` (`α` the half-angle at the apex).
fn sample_cone(half_height: f32, radius: f32, e: f32, s: f32, out: &mut Vec<Vector>) {
    let height = 2.0 * half_height;
    let slant = (height * height + radius * radius).sqrt();
    let sin_alpha = if slant > 0.0 { radius / slant } else { 1.0 };
    let base = -half_height + e;
    let apex = half_height - if sin_alpha > 0.0 { e / sin_alpha } else { e };
    let h = apex - base;
    if h <= 0.0 {
        // Too small to inset: the centroid stands for it.
        out.push(Vector::new(0.0, -0.5 * half_height, 0.0));
        return;
    }
    let rho = radius * h / height;
    let n = intervals((h * h + rho * rho).sqrt(), s).max(1);
    for j in 0..n {
        let t = j as f32 / n as f32;
        let c = Vector::new(0.0, base + t * h, 0.0);
        ring(
            c,
            Vector::X,
            Vector::Z,
            rho * (1.0 - t),
            s,
            0.5 * j as f32,
            out,
        );
    }
    // The tip, narrower than twice the inset, collapses onto its axis: a spine of samples
    // from the inset apex up to `e` below the true apex.
    let top = half_height - e;
    let m = intervals(top - apex, s);
    for k in 0..=m {
        let y = if m == 0 {
            apex
        } else {
            apex + (top - apex) * k as f32 / m as f32
        };
        out.push(Vector::new(0.0, y, 0.0));
    }
    disc_without_rim(
        Vector::new(0.0, base, 0.0),
        Vector::X,
        Vector::Z,
        rho,
        s,
        out,
    );
}

/// Two unit vectors spanning the plane normal to `axis`.
fn normal_plane(axis: Vector) -> (Vector, Vector) {
    let u = axis.any_orthonormal_vector();
    (u, axis.cross(u))
}

fn sample_capsule(a: Vector, b: Vector, radius: f32, s: f32, out: &mut Vec<Vector>) {
    let length = (b - a).length();
    if length <= 1e-6 * s {
        sample_ball(0.5 * (a + b), radius, s, out);
        return;
    }
    let axis = (b - a) / length;
    let (u, w) = normal_plane(axis);
    let n = intervals(length, s);
    for j in 0..=n {
        let c = a + axis * (length * j as f32 / n as f32);
        ring(c, u, w, radius, s, 0.5 * j as f32, out);
    }
    if radius <= 0.0 {
        return;
    }
    // Half spheres: latitude rings from the pole down to (not including) the equator, which
    // is the cylinder's end ring.
    let m = intervals(FRAC_PI_2 * radius, s).max(1);
    for (end, dir) in [(b, axis), (a, -axis)] {
        for k in 0..m {
            let polar = FRAC_PI_2 * k as f32 / m as f32;
            let c = end + dir * (radius * polar.cos());
            ring(c, u, w, radius * polar.sin(), s, 0.5 * k as f32, out);
        }
    }
}

/// Turns a closed triangle mesh's triangles outward (each wound anticlockwise seen from
/// outside), if they are wound the other way round: by the sign of the volume they enclose.
/// Parry answers whether a point lies inside a mesh (`contains_point`) only for a mesh built
/// with pseudo-normals (`TriMeshFlags::ORIENTED`) and by its winding.
pub fn orient_outward(vertices: &[Vector], triangles: &mut [[u32; 3]]) {
    let signed_volume: f32 = triangles
        .iter()
        .filter(|tri| tri.iter().all(|&i| (i as usize) < vertices.len()))
        .map(|tri| {
            let [a, b, c] = tri.map(|i| vertices[i as usize]);
            a.dot(b.cross(c))
        })
        .sum();
    if signed_volume < 0.0 {
        for tri in triangles {
            tri.swap(1, 2);
        }
    }
}

/// Samples a closed triangle mesh: its vertices, points along each edge and a barycentric
/// lattice inside each triangle, all at most `s` apart, then moves every sample `e` inward
/// along the surface normal (the face's, or the normalised sum of the faces' normals for
/// points on edges and vertices). The mesh must be closed (each edge shared by exactly two
/// triangles) so that "inward" and the mass properties Rapier computes for it mean
/// something; its winding may be either way round.
fn sample_mesh(
    vertices: &[Vector],
    triangles: &[[u32; 3]],
    e: f32,
    s: f32,
    out: &mut Vec<Vector>,
) -> Result<(), CouplingError> {
    if triangles.is_empty() {
        return Err(CouplingError::Mesh("the mesh has no triangle".into()));
    }
    if let Some(t) = triangles
        .iter()
        .position(|t| t.iter().any(|&i| i as usize >= vertices.len()))
    {
        return Err(CouplingError::Mesh(format!(
            "triangle {t} refers to a vertex that does not exist"
        )));
    }
    let mut edges: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (t, tri) in triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push(t);
        }
    }
    if let Some(((a, b), faces)) = edges.iter().find(|(_, f)| f.len() != 2) {
        return Err(CouplingError::Mesh(format!(
            "the mesh is not closed: edge {a}–{b} belongs to {} triangle(s), not 2",
            faces.len()
        )));
    }
    // Outward orientation: a closed mesh wound outward has positive signed volume.
    let volume: f32 = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| vertices[i as usize]);
            a.dot(b.cross(c))
        })
        .sum::<f32>()
        / 6.0;
    let sign = if volume < 0.0 { -1.0 } else { 1.0 };
    let normals: Vec<Vector> = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| vertices[i as usize]);
            (sign * (b - a).cross(c - a)).normalize_or_zero()
        })
        .collect();
    let inward = |sum: Vector| -> Vector { -sum.normalize_or_zero() * e };
    // Vertices.
    let mut vertex_normals = vec![Vector::ZERO; vertices.len()];
    for (t, tri) in triangles.iter().enumerate() {
        for &i in tri {
            vertex_normals[i as usize] += normals[t];
        }
    }
    let mut used = vec![false; vertices.len()];
    for tri in triangles {
        for &i in tri {
            used[i as usize] = true;
        }
    }
    // A vertex moves along the normalised sum of its faces' normals. At a vertex so sharp
    // that this direction leaves through one of its own faces no inward point exists; it
    // gets no sample of its own and its edges' samples stand for it.
    let mut clears = vec![true; vertices.len()];
    for (t, tri) in triangles.iter().enumerate() {
        for &i in tri {
            if normals[t].dot(vertex_normals[i as usize]) < 0.0 {
                clears[i as usize] = false;
            }
        }
    }
    for (i, v) in vertices.iter().enumerate() {
        if used[i] && clears[i] {
            out.push(*v + inward(vertex_normals[i]));
        }
    }
    // Edge interiors, in a fixed order.
    let mut edge_list: Vec<_> = edges.into_iter().collect();
    edge_list.sort_unstable_by_key(|(k, _)| *k);
    for ((a, b), faces) in &edge_list {
        let (pa, pb) = (vertices[*a as usize], vertices[*b as usize]);
        let n = intervals((pb - pa).length(), s);
        let shift = inward(normals[faces[0]] + normals[faces[1]]);
        for k in 1..n {
            out.push(pa + (pb - pa) * (k as f32 / n as f32) + shift);
        }
    }
    // Triangle interiors.
    for (t, tri) in triangles.iter().enumerate() {
        let [a, b, c] = tri.map(|i| vertices[i as usize]);
        let longest = (b - a).length().max((c - b).length()).max((a - c).length());
        let n = intervals(longest, s);
        let shift = inward(normals[t]);
        for i in 1..n {
            for j in 1..n - i {
                let k = n - i - j;
                let p = (a * i as f32 + b * j as f32 + c * k as f32) / n as f32;
                out.push(p + shift);
            }
        }
    }
    Ok(())
}

/// The points of `shape` sampled in the frame of the body it is attached to at `pose`.
pub(crate) fn sample_collider(
    shape: &dyn Shape,
    pose: &Pose,
    sampling: &Sampling,
) -> Result<Vec<Vector>, CouplingError> {
    Ok(sample_shape(shape, sampling)?
        .into_iter()
        .map(|p| pose.transform_point(p))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rapier3d::parry::shape::{SharedShape, TriMeshFlags};

    /// Test shapes with the interior angle of their sharpest edge (π where there is none).
    fn shapes() -> Vec<(&'static str, SharedShape, f32)> {
        let octahedron = SharedShape::convex_hull(&[
            Vector::new(0.25, 0.0, 0.0),
            Vector::new(-0.25, 0.0, 0.0),
            Vector::new(0.0, 0.25, 0.0),
            Vector::new(0.0, -0.25, 0.0),
            Vector::new(0.0, 0.0, 0.25),
            Vector::new(0.0, 0.0, -0.25),
        ])
        .unwrap();
        let (tv, tt) = crate::torus(0.3, 0.1, 48, 16);
        let right = FRAC_PI_2;
        vec![
            ("ball", SharedShape::ball(0.2), PI),
            ("cuboid", SharedShape::cuboid(0.3, 0.1, 0.2), right),
            ("thin cuboid", SharedShape::cuboid(0.3, 0.01, 0.2), right),
            ("cylinder", SharedShape::cylinder(0.2, 0.15), right),
            // The base rim: a right angle less the half-angle at the apex.
            (
                "cone",
                SharedShape::cone(0.2, 0.15),
                right - (0.15f32 / 0.4).atan(),
            ),
            (
                "capsule",
                SharedShape::capsule(
                    Vector::new(-0.1, -0.1, 0.0),
                    Vector::new(0.1, 0.2, 0.05),
                    0.1,
                ),
                PI,
            ),
            // Dihedral angle arccos(−1/3).
            ("convex polyhedron", octahedron, (-1.0f32 / 3.0).acos()),
            (
                "torus mesh",
                SharedShape::trimesh_with_flags(tv, tt, TriMeshFlags::ORIENTED).unwrap(),
                PI,
            ),
            (
                "compound",
                SharedShape::compound(vec![
                    (Pose::IDENTITY, SharedShape::cuboid(0.2, 0.05, 0.05)),
                    (Pose::translation(0.0, 0.1, 0.0), SharedShape::ball(0.08)),
                ]),
                right,
            ),
        ]
    }

    /// Deterministic points spread over a shape's surface: a lattice around it projected
    /// onto the surface.
    fn surface_points(shape: &dyn Shape) -> Vec<Vector> {
        let aabb = shape.compute_local_aabb();
        let (lo, hi) = (
            aabb.mins - Vector::splat(0.05),
            aabb.maxs + Vector::splat(0.05),
        );
        let n = 14;
        let mut out = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                for k in 0..=n {
                    let t = Vector::new(i as f32, j as f32, k as f32) / n as f32;
                    // Skew the lattice a little so it does not line up with the sampling.
                    let q = lo + (hi - lo) * (t * 0.97 + Vector::splat(0.013));
                    out.push(shape.project_local_point(q, false).point);
                }
            }
        }
        out
    }

    #[test]
    fn every_surface_point_is_within_the_spacing_of_a_sample() {
        let sampling = Sampling {
            spacing: 0.04,
            inset: 0.024,
        };
        let (s, e) = (sampling.spacing, sampling.inset);
        for (name, shape, angle) in shapes() {
            let samples = sample_shape(shape.as_ref(), &sampling).unwrap();
            assert!(samples.len() > 10, "{name}: {} samples", samples.len());
            let mut worst = 0.0f32;
            for q in surface_points(shape.as_ref()) {
                let d = samples
                    .iter()
                    .map(|p| (*p - q).length())
                    .fold(f32::MAX, f32::min);
                worst = worst.max(d);
            }
            // The bounds of the module documentation.
            let edge = if angle < PI {
                ((e / (0.5 * angle).sin()).powi(2) + 0.25 * s * s).sqrt()
            } else {
                0.0
            };
            let corner = if angle <= FRAC_PI_2 + 1e-6 {
                3f32.sqrt() * e
            } else {
                0.0
            };
            // 2% for where rings of different point counts meet.
            let bound = s.max(edge).max(corner) * 1.02;
            assert!(
                worst <= bound,
                "{name}: a surface point is {worst} m from the nearest sample (bound {bound})"
            );
        }
    }

    #[test]
    fn samples_lie_inside_by_the_inset() {
        // Every sample is inside the shape, at most the inset from its surface (deeper only
        // where a part thinner than twice the inset collapsed).
        let sampling = Sampling {
            spacing: 0.04,
            inset: 0.024,
        };
        for (name, shape, _) in shapes() {
            let samples = sample_shape(shape.as_ref(), &sampling).unwrap();
            let mut total_depth = 0.0;
            for &p in &samples {
                assert!(
                    shape.contains_local_point(p),
                    "{name}: sample {p:?} is outside"
                );
                if name == "compound" {
                    continue; // the nearest surface may be another part's
                }
                let depth = (shape.project_local_point(p, false).point - p).length();
                assert!(
                    depth <= sampling.inset * 1.001 + 1e-5,
                    "{name}: sample {p:?} is {depth} m deep (inset {})",
                    sampling.inset
                );
                total_depth += depth;
            }
            // Shallower samples only near edges and where a part is thinner than twice the
            // inset: sharp tips and vertices, and the whole of the thin cuboid.
            let mean = total_depth / samples.len() as f32;
            assert!(
                name == "thin cuboid" || name == "compound" || mean > 0.85 * sampling.inset,
                "{name}: mean depth {mean}, inset {}",
                sampling.inset
            );
        }
    }

    #[test]
    fn no_two_samples_coincide() {
        let sampling = Sampling {
            spacing: 0.04,
            inset: 0.024,
        };
        for (name, shape, _) in shapes() {
            if name == "compound" {
                continue; // its parts overlap by construction
            }
            let samples = sample_shape(shape.as_ref(), &sampling).unwrap();
            for (i, a) in samples.iter().enumerate() {
                for b in &samples[i + 1..] {
                    assert!(
                        (*a - *b).length() > 0.05 * sampling.spacing,
                        "{name}: {a:?} and {b:?} coincide"
                    );
                }
            }
        }
    }

    /// The count bound holds for every test shape and is not loose by more than a small
    /// factor, so that it refuses only shapes truly too large.
    #[test]
    fn planned_samples_bound_the_samples() {
        for spacing in [0.04, 0.013] {
            for (name, shape, _) in shapes() {
                let sampling = Sampling {
                    spacing,
                    inset: 0.01,
                };
                let placed = sample_shape(shape.as_ref(), &sampling).unwrap().len() as f64;
                let planned = planned_samples(shape.as_ref(), spacing);
                assert!(
                    planned >= placed && planned <= 4.0 * placed + 64.0,
                    "{name} at {spacing}: {planned} planned for {placed} placed"
                );
            }
        }
        // Without an inset, at a radius whose rings `f32`'s rounding of 2π lengthens by a
        // point (the bound once counted them in `f64`: 123,384 planned for 125,402 placed).
        let sampling = Sampling {
            spacing: 0.04,
            inset: 0.0,
        };
        for shape in [
            SharedShape::cylinder(50.0, 0.311_943_68),
            SharedShape::capsule_y(50.0, 0.311_943_68),
        ] {
            let placed = sample_shape(shape.as_ref(), &sampling).unwrap().len() as f64;
            let planned = planned_samples(shape.as_ref(), 0.04);
            assert!(planned >= placed, "{planned} planned for {placed} placed");
        }
    }

    /// Shapes with a NaN, infinite, negative or all-zero size are refused, naming the
    /// dimension (they were sampled into one point: a dynamic body of no or negative mass); a
    /// sheet of zero thickness is sampled; a shape far too large for its spacing is refused
    /// before anything is placed (a ball of 10⁴ m asked for 9 TB).
    #[test]
    fn degenerate_and_oversized_shapes_are_refused() {
        let sampling = Sampling {
            spacing: 0.04,
            inset: 0.01,
        };
        let refused = |shape: SharedShape, says: &str| {
            let e = sample_shape(shape.as_ref(), &sampling)
                .unwrap_err()
                .to_string();
            assert!(e.contains(says), "{e}");
        };
        refused(SharedShape::ball(-0.1), "ball radius -0.1");
        refused(SharedShape::ball(f32::NAN), "ball radius NaN");
        refused(SharedShape::ball(0.0), "ball has no extent");
        refused(SharedShape::cuboid(0.0, 0.0, 0.0), "cuboid has no extent");
        refused(
            SharedShape::cuboid(0.1, f32::INFINITY, 0.1),
            "half extent y inf",
        );
        refused(SharedShape::cylinder(0.0, 0.0), "cylinder has no extent");
        refused(SharedShape::cone(-1.0, 0.2), "cone half height -1");
        refused(SharedShape::ball(1.0e4), "more than");
        refused(SharedShape::cuboid(1.0e4, 1.0e4, 1.0e4), "more than");
        // Twice its half extent overflows: the count was ∞ − ∞, which passed the bound.
        refused(SharedShape::cuboid(2.0e38, 0.1, 0.1), "more than");
        let sheet = sample_shape(SharedShape::cuboid(0.2, 0.0, 0.2).as_ref(), &sampling).unwrap();
        assert!(sheet.len() > 50, "{}", sheet.len());
    }

    #[test]
    fn open_meshes_and_unsupported_shapes_are_refused() {
        let sampling = Sampling {
            spacing: 0.04,
            inset: 0.01,
        };
        let open = SharedShape::trimesh(
            vec![Vector::ZERO, Vector::X, Vector::Y, Vector::Z],
            vec![[0, 1, 2], [0, 2, 3]],
        )
        .unwrap();
        let e = sample_shape(open.as_ref(), &sampling)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not closed"), "{e}");
        let plane = SharedShape::halfspace(Vector::Y);
        let e = sample_shape(plane.as_ref(), &sampling)
            .unwrap_err()
            .to_string();
        assert!(e.contains("HalfSpace"), "{e}");
        let bad = Sampling {
            spacing: 0.0,
            inset: 0.0,
        };
        assert!(sample_shape(SharedShape::ball(1.0).as_ref(), &bad).is_err());
    }
}
