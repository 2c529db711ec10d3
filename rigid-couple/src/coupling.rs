//! Two-way rigid–fluid coupling (Akinci, Ihmsen, Akinci, Solenthaler, Teschner 2012,
//! "Versatile rigid-fluid coupling for incompressible SPH", §4).
//!
//! Each coupled Rapier body is sampled once, in its own frame, into boundary particles of
//! the fluid world. A step of [`Coupling::step`]:
//!
//! 1. steps the fluid ([`World::step`]); the fluid sees every body's particles at their
//!    current pose and velocity, and gathers the opposite of its pressure and viscous force
//!    on each particle of a movable body (Akinci 2012, eqs. 10–11, 13–14);
//! 2. sums those forces into a force `F = Σ_b F_b` and a torque `τ = Σ_b (x_b − c) × F_b`
//!    about the body's centre of mass `c` (eqs. 15–16) and sets them as the body's user
//!    force and torque;
//! 3. steps Rapier over the same interval — split into equal substeps no longer than
//!    [`Coupling::max_rigid_step`] — so gravity, the fluid's force and the contacts between
//!    bodies (Rapier's own) act together;
//! 4. moves each movable body's particles to the new pose, `x_b = R·x_b⁰ + t`, with the
//!    velocity `v_b = v + ω × (x_b − c)` the boundary viscosity uses.
//!
//! The fluid's force acts on the body over the interval for which the fluid felt the body at
//! its start pose — an explicit (staggered) coupling, as in Akinci 2012. Momentum leaves the
//! fluid and enters the body in equal amounts each step.
//!
//! **\[choice\]** Rapier's gravity is set to the fluid's, so that one scene has one gravity.
//! Fluid particles that a body overlaps when it is added — inside it, closer than a particle
//! radius to its surface, or closer than a particle diameter to one of its boundary particles
//! — are removed: they stand where the solid is.

use crate::CouplingError;
use crate::sampling::{Sampling, sample_collider};
use rapier3d::math::{Pose, Vector};
use rapier3d::prelude::*;
use sph_core::nalgebra::Vector3;
use sph_core::{BodyId, StepInfo, World};

/// The shortest [`Coupling::max_rigid_step`] (s): 10⁻⁵ s, 167 times shorter than the default.
/// **\[choice\]** A bound, so that a fluid step is never split into an unbounded number of
/// Rapier steps (10⁻¹² s once asked for 8.5·10⁸ of them in a step); even DFSPH's longest
/// steps, a frame of 1/30 s, then take at most 3,334.
pub const MIN_RIGID_STEP: f32 = 1.0e-5;

/// A Rapier body coupled to the fluid.
#[derive(Clone, Debug)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CoupledBody {
    name: String,
    handle: RigidBodyHandle,
    boundary: BodyId,
    movable: bool,
    /// Boundary particles in the body's frame.
    local: Vec<Vector>,
    force: Vector,
    torque: Vector,
}

impl CoupledBody {
    /// The body's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its Rapier handle.
    pub fn handle(&self) -> RigidBodyHandle {
        self.handle
    }

    /// Its boundary particles in the fluid world.
    pub fn boundary(&self) -> BodyId {
        self.boundary
    }

    /// Whether it moves (a dynamic or kinematic body); a fixed body's particles are static.
    pub fn is_movable(&self) -> bool {
        self.movable
    }

    /// Its boundary particles in its own frame (m).
    pub fn local_points(&self) -> &[Vector] {
        &self.local
    }

    /// The fluid's force (N) on it in the last step. Zero for a fixed body, whose boundary
    /// particles are static and carry no force (a static layer keeps positions and volumes
    /// only); to read the fluid's force on a body that never moves, couple it as a kinematic
    /// body that is never moved (`RigidBodyBuilder::kinematic_velocity_based()`).
    pub fn fluid_force(&self) -> Vector {
        self.force
    }

    /// The fluid's torque (N·m) about its centre of mass in the last step; zero for a fixed
    /// body, as [`CoupledBody::fluid_force`].
    pub fn fluid_torque(&self) -> Vector {
        self.torque
    }
}

/// A Rapier world coupled two ways to an SPH fluid world.
///
/// ```
/// use rapier3d::prelude::*;
/// use sph_core::{Aabb, Config, World};
/// use sph_rigid_couple::Coupling;
///
/// let mut config = Config::new(0.02, Aabb::new([0.0; 3], [0.4, 0.4, 0.4]));
/// config.fluid.push(Aabb::new([0.0; 3], [0.4, 0.2, 0.4]));
/// let mut fluid = World::new(config).unwrap();
/// let mut coupling = Coupling::new(PhysicsWorld::new(), &fluid);
/// let (ball, _) = coupling.physics_mut().insert(
///     RigidBodyBuilder::dynamic().translation(Vector::new(0.2, 0.3, 0.2)),
///     ColliderBuilder::ball(0.06).density(500.0),
/// );
/// coupling.add_body(&mut fluid, "ball", ball).unwrap();
/// coupling.add_domain_walls(&fluid);
/// for _ in 0..5 {
///     coupling.step(&mut fluid).unwrap();
/// }
/// ```
///
/// With the `serde` feature a `Coupling` serialises whole (Rapier's world through its own
/// snapshot support), so a checkpoint continues bit-identically.
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Coupling {
    physics: PhysicsWorld,
    bodies: Vec<CoupledBody>,
    max_rigid_step: f32,
    #[cfg_attr(feature = "serde", serde(skip))]
    rigid_time: std::time::Duration,
}

impl Coupling {
    /// Couples `physics` to `fluid`, whose gravity it takes. No body is coupled yet. The
    /// coupling owns the Rapier world and steps it, every body in it, over each fluid step
    /// ([`Coupling::step`]), setting `integration_parameters.dt` to each substep; the other
    /// integration parameters stay as given. Rapier's contact tolerances scale with its
    /// `length_unit` (default 1 m): `sph run` sets it to `10·r` so that contacts are as
    /// precise at every scene scale, and an engine may do the same before this call. An
    /// engine that must step its own Rapier world couples by hand instead, through
    /// [`sph_core::Boundary::body_motion_mut`] and [`sph_core::Boundary::body_forces`].
    pub fn new(mut physics: PhysicsWorld, fluid: &World) -> Self {
        let g = fluid.config().gravity;
        physics.gravity = Vector::new(g[0], g[1], g[2]);
        Self {
            physics,
            bodies: Vec::new(),
            max_rigid_step: 1.0 / 600.0,
            rigid_time: std::time::Duration::ZERO,
        }
    }

    /// The Rapier world.
    pub fn physics(&self) -> &PhysicsWorld {
        &self.physics
    }

    /// The Rapier world, to add bodies, joints or set kinematic targets. A body added here
    /// interacts with the fluid only once passed to [`Coupling::add_body`].
    pub fn physics_mut(&mut self) -> &mut PhysicsWorld {
        &mut self.physics
    }

    /// The coupled bodies, in the order they were added. [`Coupling::remove_body`] takes one
    /// out as `Vec::remove` does, so the bodies after it move down one place: keep a body's
    /// Rapier handle and look it up with [`Coupling::body`] rather than keep its index.
    pub fn bodies(&self) -> &[CoupledBody] {
        &self.bodies
    }

    /// The coupled body of the Rapier body `handle`, if it is coupled.
    pub fn body(&self, handle: RigidBodyHandle) -> Option<&CoupledBody> {
        self.bodies.iter().find(|b| b.handle == handle)
    }

    /// The longest Rapier step (s); a longer fluid step is split into equal substeps.
    /// Default 1/600 s.
    pub fn max_rigid_step(&self) -> f32 {
        self.max_rigid_step
    }

    /// Sets [`Coupling::max_rigid_step`], from [`MIN_RIGID_STEP`] up (and finite).
    pub fn set_max_rigid_step(&mut self, dt: f32) -> Result<(), CouplingError> {
        if !(dt >= MIN_RIGID_STEP && dt.is_finite()) {
            return Err(CouplingError::Parameter {
                name: "max_rigid_step",
                reason: format!("{dt} must be finite and at least {MIN_RIGID_STEP} s"),
            });
        }
        self.max_rigid_step = dt;
        Ok(())
    }

    /// The sampling the coupling uses for `fluid`: spacing `2r`, inset
    /// [`World::boundary_inset`] (see [`crate::sampling`]).
    pub fn sampling(fluid: &World) -> Sampling {
        Sampling {
            spacing: 2.0 * fluid.config().particle_radius,
            inset: fluid.boundary_inset(),
        }
    }

    /// Couples the Rapier body `handle` to the fluid under `name`: samples all its solid
    /// colliders (not its sensors, which Rapier lets everything pass through) into one
    /// boundary body (fixed bodies into static particles, dynamic and kinematic ones
    /// into movable particles) and removes the fluid particles it overlaps. Returns the
    /// body's index in [`Coupling::bodies`], which holds until a body added before it is
    /// removed ([`Coupling::body`] finds it by handle at any time).
    ///
    /// Each of the body's colliders gets a Rapier contact skin of at least a particle radius
    /// `r` (as do [`Coupling::add_domain_walls`]' walls), so that two coupled solids in contact
    /// stay `2r` apart: one layer of fluid fits between them at its rest spacing and carries
    /// the water's pressure to both. Without it a body resting flush on the floor or on
    /// another body seals the water out from under itself and the water above holds it
    /// down: a 500 kg/m³ box placed on a pool's floor stayed there, with both solvers
    /// (`tests/tests/buoyancy.rs`; found by a review, 2026-12-18). The price is a gap of one
    /// particle diameter between bodies at rest on each other.
    pub fn add_body(
        &mut self,
        fluid: &mut World,
        name: impl Into<String>,
        handle: RigidBodyHandle,
    ) -> Result<usize, CouplingError> {
        let name = name.into();
        if self.bodies.iter().any(|b| b.name == name) {
            return Err(CouplingError::Body {
                name,
                reason: "another coupled body has this name".into(),
            });
        }
        if self.bodies.iter().any(|b| b.handle == handle) {
            return Err(CouplingError::Body {
                name,
                reason: "this Rapier body is already coupled".into(),
            });
        }
        let body = self
            .physics
            .bodies
            .get(handle)
            .ok_or_else(|| CouplingError::Body {
                name: name.clone(),
                reason: "no such Rapier body".into(),
            })?;
        // Sensors detect overlaps and stop nothing, in Rapier as for the fluid.
        let solid: Vec<ColliderHandle> = body
            .colliders()
            .iter()
            .copied()
            .filter(|&ch| !self.physics.colliders[ch].is_sensor())
            .collect();
        if solid.is_empty() {
            return Err(CouplingError::Body {
                name,
                reason: "the body has no collider to sample (sensors are not sampled)".into(),
            });
        }
        let sampling = Self::sampling(fluid);
        let mut local = Vec::new();
        for &ch in &solid {
            let collider = &self.physics.colliders[ch];
            let pose = collider
                .position_wrt_parent()
                .copied()
                .unwrap_or(Pose::IDENTITY);
            local.extend(
                sample_collider(collider.shape(), &pose, &sampling).map_err(|e| {
                    CouplingError::Body {
                        name: name.clone(),
                        reason: e.to_string(),
                    }
                })?,
            );
        }
        // The mass Rapier gives the body at its next step, its `additional_mass` included
        // (which `mass()` holds only from then on), computed on a copy.
        let mass = {
            let mut probe = body.clone();
            probe.recompute_mass_properties_from_colliders(&self.physics.colliders);
            probe.mass()
        };
        if body.is_dynamic() && !(mass.is_finite() && mass > 0.0) {
            return Err(CouplingError::Body {
                name,
                reason: format!(
                    "a dynamic body's mass must be positive and finite, got {mass} kg (its \
                     colliders' volume times density, and its additional mass)"
                ),
            });
        }
        let movable = !body.is_fixed();
        let pose = *body.position();
        let world_points: Vec<Vector3<f32>> = local
            .iter()
            .map(|&p| to_na(pose.transform_point(p)))
            .collect();
        // Fluid where the solid is would be compressed to an explosion: remove what lies
        // inside or within a radius of the shape, and what is nearer one of its boundary
        // particles than fluid particles are to each other (a part thinner than twice the
        // inset is sampled as a sheet that may stand off its surface).
        let r = fluid.config().particle_radius;
        let d = 2.0 * r;
        let mut sample_grid = sph_core::Grid::new(d);
        sample_grid.build(&world_points);
        let mut solids = Vec::new();
        for &ch in &solid {
            let c = &self.physics.colliders[ch];
            let pose = pose * c.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY);
            solid_parts(pose, c.shared_shape(), &mut solids);
        }
        let shapes: Vec<(Pose, SharedShape, rapier3d::parry::bounding_volume::Aabb)> = solids
            .into_iter()
            .map(|(pose, shape)| {
                let aabb = shape.compute_aabb(&pose).loosened(r);
                (pose, shape, aabb)
            })
            .collect();
        fluid
            .remove_fluid(|x| {
                let p = Vector::new(x.x, x.y, x.z);
                // Inside by `contains_point`: a triangle mesh's solid distance is its
                // distance to the surface even inside (parry 0.31), which left the water
                // inside a torus deeper than its boundary samples (`solid_parts`).
                let near_shape = shapes.iter().any(|(pose, shape, aabb)| {
                    aabb.contains_local_point(p)
                        && (shape.contains_point(pose, p)
                            || shape.distance_to_point(pose, p, true) < r)
                });
                near_shape || {
                    let mut near = false;
                    sample_grid.for_each_neighbor(x, d, &world_points, |_, _| near = true);
                    near
                }
            })
            .map_err(|e| CouplingError::Body {
                name: name.clone(),
                reason: format!("it would displace all the fluid ({e})"),
            })?;
        let boundary = fluid
            .add_boundary_body(&world_points, movable)
            .map_err(|e| CouplingError::Body {
                name: name.clone(),
                reason: e.to_string(),
            })?;
        for ch in solid {
            let c = &mut self.physics.colliders[ch];
            c.set_contact_skin(c.contact_skin().max(r));
        }
        self.bodies.push(CoupledBody {
            name,
            handle,
            boundary,
            movable,
            local,
            force: Vector::ZERO,
            torque: Vector::ZERO,
        });
        let index = self.bodies.len() - 1;
        if movable {
            self.move_particles(fluid, index);
            fluid.refresh_boundary();
        }
        Ok(index)
    }

    /// Decouples the Rapier body `handle`: removes its boundary particles from `fluid`, so the
    /// fluid no longer feels it, clears the fluid's force and torque on it in Rapier, and
    /// returns what the coupling held for it. The body stays in Rapier: remove it there
    /// afterwards with [`PhysicsWorld::remove_body`]. Removed there first, or its particles
    /// removed from `fluid` with [`World::remove_boundary_body`], it makes
    /// [`Coupling::step`] fail until it is decoupled here.
    pub fn remove_body(
        &mut self,
        fluid: &mut World,
        handle: RigidBodyHandle,
    ) -> Result<CoupledBody, CouplingError> {
        let index = self
            .bodies
            .iter()
            .position(|b| b.handle == handle)
            .ok_or_else(|| CouplingError::Body {
                name: format!("{handle:?}"),
                reason: "this Rapier body is not coupled".into(),
            })?;
        // Not whether it is still in Rapier: removing it there first is what this repairs;
        // nor whether the world still holds it: removed there with
        // `World::remove_boundary_body`, it is decoupled here all the same.
        if fluid.boundary().contains(self.bodies[index].boundary) {
            self.check_fluid(fluid, &self.bodies[index])?;
            fluid
                .remove_boundary_body(self.bodies[index].boundary)
                .map_err(|e| CouplingError::Body {
                    name: self.bodies[index].name.clone(),
                    reason: e.to_string(),
                })?;
        }
        // Rapier keeps a user force until it is reset: the fluid's last push would go on.
        if let Some(rb) = self.physics.bodies.get_mut(handle)
            && rb.is_dynamic()
        {
            rb.reset_forces(true);
            rb.reset_torques(true);
        }
        Ok(self.bodies.remove(index))
    }

    /// Checks that `body` is still in Rapier, as fixed or as movable as it was coupled, and
    /// that `fluid` holds its particles, so that a step does not index a body removed from
    /// Rapier behind the coupling's back, or a world that is not the one the coupling was
    /// built with.
    fn check_world(&self, fluid: &World, body: &CoupledBody) -> Result<(), CouplingError> {
        let Some(rb) = self.physics.bodies.get(body.handle) else {
            return Err(CouplingError::Body {
                name: body.name.clone(),
                reason: "it was removed from Rapier while coupled (decouple it with \
                         Coupling::remove_body)"
                    .into(),
            });
        };
        // Its particles are static or movable as it was when coupled: a fixed body made
        // dynamic in Rapier would move away from particles that stay.
        if rb.is_fixed() == body.movable {
            return Err(CouplingError::Body {
                name: body.name.clone(),
                reason: "it was made fixed or movable in Rapier while coupled (decouple it \
                         with Coupling::remove_body and couple it again)"
                    .into(),
            });
        }
        self.check_fluid(fluid, body)
    }

    /// Checks that `fluid` holds `body`'s particles.
    fn check_fluid(&self, fluid: &World, body: &CoupledBody) -> Result<(), CouplingError> {
        let boundary = fluid.boundary();
        let id = body.boundary;
        if !boundary.contains(id)
            || boundary.is_movable(id) != body.movable
            || boundary.body_positions(id).len() != body.local.len()
        {
            return Err(CouplingError::Body {
                name: body.name.clone(),
                reason: "the fluid world does not hold its particles: a coupling steps the \
                         world its bodies were added to"
                    .into(),
            });
        }
        Ok(())
    }

    /// Adds fixed Rapier cuboids just outside the fluid domain's six faces, so bodies touch
    /// the same walls the fluid does (the fluid's walls are `sph-core`'s own boundary
    /// particles; these colliders are not sampled again). Each slab is as thick as a tenth of
    /// the domain's largest side and has a contact skin of a particle radius: a body at rest
    /// on a wall stands a particle diameter off it, with a layer of fluid between
    /// ([`Coupling::add_body`]).
    pub fn add_domain_walls(&mut self, fluid: &World) {
        let domain = fluid.config().domain;
        let min = Vector::from(domain.min);
        let max = Vector::from(domain.max);
        let size = max - min;
        let centre = 0.5 * (min + max);
        let t = 0.05 * size.max_element();
        let walls = self.physics.insert_body(RigidBodyBuilder::fixed());
        for axis in 0..3 {
            for side in [-1.0f32, 1.0] {
                let mut half = 0.5 * size + Vector::splat(2.0 * t);
                half[axis] = t;
                let mut c = centre;
                c[axis] = if side < 0.0 {
                    min[axis] - t
                } else {
                    max[axis] + t
                };
                let collider = ColliderBuilder::cuboid(half.x, half.y, half.z)
                    .translation(c)
                    .contact_skin(fluid.config().particle_radius)
                    .build();
                self.physics.colliders.insert_with_parent(
                    collider,
                    walls,
                    &mut self.physics.bodies,
                );
            }
        }
    }

    /// One coupled step (see the module documentation); returns the fluid's step. Fails,
    /// changing nothing, if a coupled body was removed from Rapier or made fixed or movable
    /// there, or `fluid` is not the world the bodies were added to.
    pub fn step(&mut self, fluid: &mut World) -> Result<StepInfo, CouplingError> {
        for body in &self.bodies {
            self.check_world(fluid, body)?;
        }
        let info = fluid.step().map_err(CouplingError::Fluid)?;
        let start = std::time::Instant::now();
        self.gather_forces(fluid);
        let substeps = (info.dt / self.max_rigid_step).ceil().max(1.0) as usize;
        self.physics.integration_parameters.dt = info.dt / substeps as f32;
        // Rapier takes a position-based kinematic body to its target in one step and leaves
        // it at rest for the others, which would give its particles no velocity: the
        // target is spread over the substeps instead.
        let targets: Vec<(RigidBodyHandle, Pose, Pose)> = self
            .bodies
            .iter()
            .filter_map(|b| {
                let rb = &self.physics.bodies[b.handle];
                (rb.body_type() == RigidBodyType::KinematicPositionBased)
                    .then(|| (b.handle, *rb.position(), *rb.next_position()))
            })
            .collect();
        for k in 1..=substeps {
            for (handle, from, to) in &targets {
                let target = if k == substeps {
                    *to
                } else {
                    from.lerp(to, k as f32 / substeps as f32)
                };
                self.physics.bodies[*handle].set_next_kinematic_position(target);
            }
            self.physics.step();
        }
        for i in 0..self.bodies.len() {
            let body = &self.bodies[i];
            if !body.movable {
                continue;
            }
            let rb = &self.physics.bodies[body.handle];
            if !(rb.position().is_finite() && rb.linvel().is_finite() && rb.angvel().is_finite()) {
                return Err(CouplingError::Body {
                    name: body.name.clone(),
                    reason: format!(
                        "its pose or velocity became non-finite at t = {:.6} s",
                        fluid.time()
                    ),
                });
            }
            self.move_particles(fluid, i);
        }
        fluid.refresh_boundary();
        self.rigid_time = start.elapsed();
        Ok(info)
    }

    /// Wall-clock time of the rigid half of the last step: summing forces, Rapier, moving
    /// the boundary particles and rebuilding the boundary grid over them.
    pub fn last_rigid_time(&self) -> std::time::Duration {
        self.rigid_time
    }

    /// Steps until the fluid's next output frame.
    ///
    /// # Panics
    /// If the fluid has no `Config::frame_interval` (no step would end a frame), as
    /// [`World::advance_frame`] does.
    pub fn advance_frame(&mut self, fluid: &mut World) -> Result<Vec<StepInfo>, CouplingError> {
        assert!(
            fluid.config().frame_interval.is_some(),
            "advance_frame needs Config::frame_interval"
        );
        let mut infos = Vec::new();
        loop {
            let info = self.step(fluid)?;
            infos.push(info);
            if info.ends_frame {
                return Ok(infos);
            }
        }
    }

    /// Sums the fluid's forces on each dynamic body's particles into its user force and
    /// torque (in `f64`, in particle order: the same result on any number of threads).
    fn gather_forces(&mut self, fluid: &World) {
        let boundary = fluid.boundary();
        for body in &mut self.bodies {
            if !body.movable {
                continue;
            }
            let rb = &mut self.physics.bodies[body.handle];
            let c = rb.center_of_mass();
            let (mut f, mut tau) = ([0.0f64; 3], [0.0f64; 3]);
            let positions = boundary.body_positions(body.boundary);
            let forces = boundary.body_forces(body.boundary);
            for (x, fb) in positions.iter().zip(forces) {
                let arm = Vector::new(x.x, x.y, x.z) - c;
                let t = arm.cross(Vector::new(fb.x, fb.y, fb.z));
                for a in 0..3 {
                    f[a] += fb[a] as f64;
                    tau[a] += t[a] as f64;
                }
            }
            body.force = Vector::new(f[0] as f32, f[1] as f32, f[2] as f32);
            body.torque = Vector::new(tau[0] as f32, tau[1] as f32, tau[2] as f32);
            if rb.is_dynamic() {
                rb.reset_forces(false);
                rb.reset_torques(false);
                rb.add_force(body.force, true);
                rb.add_torque(body.torque, true);
            }
        }
    }

    /// Moves body `i`'s particles to its Rapier pose and velocity.
    fn move_particles(&mut self, fluid: &mut World, i: usize) {
        let body = &self.bodies[i];
        let rb = &self.physics.bodies[body.handle];
        let pose = *rb.position();
        let (v, w, c) = (rb.linvel(), rb.angvel(), rb.center_of_mass());
        let (xs, vs) = fluid.body_motion_mut(body.boundary);
        for ((x, u), &p) in xs.iter_mut().zip(vs.iter_mut()).zip(&body.local) {
            let xw = pose.transform_point(p);
            *x = to_na(xw);
            *u = to_na(v + w.cross(xw - c));
        }
    }
}

fn to_na(v: Vector) -> Vector3<f32> {
    Vector3::new(v.x, v.y, v.z)
}

/// The parts of a collider's shape that [`Coupling::add_body`] tests fluid against, with
/// their poses: a triangle mesh rebuilt wound outward with pseudo-normals
/// ([`crate::orient_outward`]), so that `contains_point` answers for it whatever flags and
/// winding it was built with (without them parry finds no point inside; wound inward, the
/// points outside); the parts of a compound each so; any other shape as it is. A mesh that
/// cannot be rebuilt so (not a closed manifold) is tested as it is.
fn solid_parts(pose: Pose, shape: &SharedShape, out: &mut Vec<(Pose, SharedShape)>) {
    if let Some(mesh) = shape.as_trimesh() {
        let vertices = mesh.vertices().to_vec();
        let mut triangles = mesh.indices().to_vec();
        crate::orient_outward(&vertices, &mut triangles);
        let solid = SharedShape::trimesh_with_flags(
            vertices,
            triangles,
            rapier3d::parry::shape::TriMeshFlags::ORIENTED,
        );
        out.push((pose, solid.unwrap_or_else(|_| shape.clone())));
    } else if let Some(compound) = shape.as_compound() {
        for (part_pose, part) in compound.shapes() {
            solid_parts(pose * *part_pose, part, out);
        }
    } else {
        out.push((pose, shape.clone()));
    }
}
