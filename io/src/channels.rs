//! The recording's channels and their encoding in Foxglove's well-known protobuf schemas
//! (`foxglove.PointCloud`, `foxglove.SceneUpdate`) and our own JSON schema for `/stats`.
//!
//! | topic | schema | content |
//! |---|---|---|
//! | `/fluid` | `foxglove.PointCloud` | float32 `x y z` and, as chosen, `vx vy vz density pressure` |
//! | `/diffuse` | `foxglove.PointCloud` | float32 `x y z vx vy vz lifetime`, uint8 `kind` (0 spray, 1 foam, 2 bubble) and `red green blue alpha` ([`KIND_COLOURS`]) |
//! | `/bodies` | `foxglove.SceneUpdate` | one entity per body (id = name) and the domain box as lines |
//! | `/stats` | JSON ([`STATS_SCHEMA`]) | [`FrameStats`](crate::FrameStats) |
//! | `/tf` | `foxglove.FrameTransforms` | `world` in the frame `z_up` ([`up_transform`]) |
//!
//! Frame id `world`, `y` up. Foxglove's 3D panel lays its grid in the x-y plane of the frame
//! it displays and orbits about that frame's `z`, so `/tf` places `world` in a frame `z_up`
//! turned by 90° about `x`: displayed in `z_up`, the simulation's `y` points up. Each body
//! entity carries its name, shape and pose in its metadata (`body`, JSON) so that the reader
//! recovers them exactly; the reader passes over `/tf`.

use crate::frame::{BodyFrame, DiffuseFrame, DiffuseKind, FluidFields, FluidFrame, Shape};
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms, KeyValuePair,
    LinePrimitive, PackedElementField, Point3, PointCloud, Pose, Quaternion, SceneEntity,
    SceneUpdate, SpherePrimitive, Timestamp, TriangleListPrimitive, Vector3, line_primitive,
    packed_element_field::NumericType,
};

/// Topic of the fluid particles.
pub const FLUID: &str = "/fluid";
/// Topic of the diffuse particles.
pub const DIFFUSE: &str = "/diffuse";
/// Topic of the bodies and the domain box.
pub const BODIES: &str = "/bodies";
/// Topic of the per-frame statistics.
pub const STATS: &str = "/stats";
/// Name of the metadata record that holds the scene.
pub const SCENE_METADATA: &str = "scene";
/// The frame of reference of every message.
pub const FRAME_ID: &str = "world";
/// Entity id of the domain box in `/bodies`.
pub const DOMAIN_ENTITY: &str = "domain";
/// The colour of each diffuse kind (spray, foam, bubble) in `/diffuse`'s `red green blue
/// alpha` fields. Foxglove's 3D panel draws a point cloud with these four fields in their
/// colours without any setting; coloured by `kind` instead, it maps each message's own range
/// of values, so the colours of the kinds change from frame to frame as kinds appear and go.
/// **\[choice\]** spray white, foam amber, bubbles blue, all opaque.
pub const KIND_COLOURS: [[u8; 4]; 3] = [
    [255, 255, 255, 255],
    [255, 190, 60, 255],
    [60, 150, 255, 255],
];

/// Topic of the transform that shows `y` up in Foxglove.
pub const TF: &str = "/tf";
/// The frame, `z` up, in which [`up_transform`] places `world`.
pub const UP_FRAME: &str = "z_up";

/// `world` (`y` up) in the frame [`UP_FRAME`] (`z` up): a rotation by +90° about `x`, which
/// takes `world`'s `y` to `z_up`'s `z` and its `z` to `−y`.
pub fn up_transform(time_ns: u64) -> FrameTransforms {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    FrameTransforms {
        transforms: vec![FrameTransform {
            timestamp: Some(timestamp(time_ns)),
            parent_frame_id: UP_FRAME.to_string(),
            child_frame_id: FRAME_ID.to_string(),
            translation: Some(Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            rotation: Some(Quaternion {
                x: h,
                y: 0.0,
                z: 0.0,
                w: h,
            }),
        }],
    }
}

/// JSON schema of the `/stats` messages.
pub const STATS_SCHEMA: &str = r#"{
  "title": "sph.FrameStats",
  "description": "Statistics of one output frame of an sph run",
  "type": "object",
  "properties": {
    "time": {"type": "number", "description": "simulated time at the end of the frame (s)"},
    "frame": {"type": "integer"},
    "steps": {"type": "integer", "description": "steps taken in the frame"},
    "dt_min": {"type": "number"},
    "dt_mean": {"type": "number"},
    "dt_max": {"type": "number"},
    "max_density_error": {"type": "number"},
    "projection_iterations": {"type": "integer",
      "description": "CG updates of DFSPH's velocity projection in the frame (0 with WCSPH)"},
    "density_iterations": {"type": "integer",
      "description": "CG updates of DFSPH's density solve in the frame (0 with WCSPH)"},
    "viscosity_iterations": {"type": "integer",
      "description": "CG updates of DFSPH's implicit Newtonian viscosity in the frame (0 with WCSPH or without it)"},
    "fluid_count": {"type": "integer"},
    "diffuse": {"type": "object", "properties": {
      "spray": {"type": "integer"}, "foam": {"type": "integer"}, "bubble": {"type": "integer"}}},
    "emitted": {"type": "integer"},
    "deleted": {"type": "integer"},
    "phase_ms": {"type": "object", "description": "wall time per phase in the frame (ms)",
      "properties": {
        "neighbours": {"type": "number"}, "density": {"type": "number"},
        "forces": {"type": "number"}, "integration": {"type": "number"},
        "diffuse_generation": {"type": "number"}, "diffuse_advection": {"type": "number"},
        "rigid_coupling": {"type": "number"}, "recording": {"type": "number"},
        "two_way_search": {"type": "number", "description": "timed baseline, not in frame_ms"}}},
    "frame_ms": {"type": "number", "description": "total wall time of the frame (ms)"}
  }
}"#;

pub(crate) fn timestamp(time_ns: u64) -> Timestamp {
    Timestamp::new(
        (time_ns / 1_000_000_000) as u32,
        (time_ns % 1_000_000_000) as u32,
    )
}

fn identity_pose() -> Pose {
    pose([0.0; 3], [0.0, 0.0, 0.0, 1.0])
}

fn pose(p: [f32; 3], q: [f32; 4]) -> Pose {
    Pose {
        position: Some(Vector3 {
            x: p[0] as f64,
            y: p[1] as f64,
            z: p[2] as f64,
        }),
        orientation: Some(Quaternion {
            x: q[0] as f64,
            y: q[1] as f64,
            z: q[2] as f64,
            w: q[3] as f64,
        }),
    }
}

fn field(name: &str, offset: u32, ty: NumericType) -> PackedElementField {
    PackedElementField {
        name: name.to_string(),
        offset,
        r#type: ty as i32,
    }
}

/// Interleaves `columns` (each one value per point, `width` floats per value) into packed
/// point data with float32 fields named `names`, plus optional trailing uint8 bytes.
fn pack(
    time_ns: u64,
    columns: &[(&[&str], &[f32])],
    n: usize,
    bytes: Option<(&[&str], &[u8])>,
) -> PointCloud {
    let mut fields = Vec::new();
    let mut offset = 0;
    for (names, _) in columns {
        for name in *names {
            fields.push(field(name, offset, NumericType::Float32));
            offset += 4;
        }
    }
    if let Some((names, _)) = bytes {
        for name in names {
            fields.push(field(name, offset, NumericType::Uint8));
            offset += 1;
        }
    }
    let stride = offset as usize;
    let mut data = Vec::with_capacity(stride * n);
    for i in 0..n {
        for (names, values) in columns {
            let w = names.len();
            for v in &values[i * w..(i + 1) * w] {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        if let Some((names, b)) = bytes {
            let w = names.len();
            data.extend_from_slice(&b[i * w..(i + 1) * w]);
        }
    }
    PointCloud {
        timestamp: Some(timestamp(time_ns)),
        frame_id: FRAME_ID.to_string(),
        pose: Some(identity_pose()),
        point_stride: stride as u32,
        fields,
        data: data.into(),
    }
}

fn flat3(v: &[[f32; 3]]) -> &[f32] {
    v.as_flattened()
}

/// `/fluid`: positions and the chosen columns that the frame holds.
pub fn fluid_cloud(time_ns: u64, f: &FluidFrame, fields: FluidFields) -> PointCloud {
    let mut columns: Vec<(&[&str], &[f32])> = vec![(&["x", "y", "z"], flat3(&f.positions))];
    if let (true, Some(v)) = (fields.velocity, &f.velocities) {
        columns.push((&["vx", "vy", "vz"], flat3(v)));
    }
    if let (true, Some(d)) = (fields.density, &f.densities) {
        columns.push((&["density"], d));
    }
    if let (true, Some(p)) = (fields.pressure, &f.pressures) {
        columns.push((&["pressure"], p));
    }
    pack(time_ns, &columns, f.positions.len(), None)
}

/// `/diffuse`: every column, with the kind and its colour ([`KIND_COLOURS`]) as uint8 fields.
pub fn diffuse_cloud(time_ns: u64, d: &DiffuseFrame) -> PointCloud {
    let kinds: Vec<u8> = d
        .kinds
        .iter()
        .flat_map(|&k| {
            let [r, g, b, a] = KIND_COLOURS[k as usize];
            [k as u8, r, g, b, a]
        })
        .collect();
    pack(
        time_ns,
        &[
            (&["x", "y", "z"], flat3(&d.positions)),
            (&["vx", "vy", "vz"], flat3(&d.velocities)),
            (&["lifetime"], &d.lifetimes),
        ],
        d.positions.len(),
        Some((&["kind", "red", "green", "blue", "alpha"], &kinds)),
    )
}

/// Reads float32 (or uint8) columns out of a point cloud by field name.
struct Unpacked<'a> {
    cloud: &'a PointCloud,
    n: usize,
}

impl<'a> Unpacked<'a> {
    fn new(cloud: &'a PointCloud) -> Result<Self, String> {
        let stride = cloud.point_stride as usize;
        if stride == 0 {
            return Err("point_stride is 0".into());
        }
        if !cloud.data.len().is_multiple_of(stride) {
            return Err(format!(
                "{} data bytes are not a multiple of the stride {stride}",
                cloud.data.len()
            ));
        }
        for f in &cloud.fields {
            let size = if f.r#type == NumericType::Uint8 as i32 {
                1
            } else {
                4
            };
            if f.offset as usize + size > stride {
                return Err(format!("field `{}` lies outside the point stride", f.name));
            }
        }
        Ok(Self {
            cloud,
            n: cloud.data.len() / stride,
        })
    }

    fn find(&self, name: &str, ty: NumericType) -> Result<Option<usize>, String> {
        match self.cloud.fields.iter().find(|f| f.name == name) {
            None => Ok(None),
            Some(f) if f.r#type == ty as i32 => Ok(Some(f.offset as usize)),
            Some(f) => Err(format!(
                "field `{name}` has type {}, expected {ty:?}",
                f.r#type
            )),
        }
    }

    fn floats(&self, name: &str) -> Result<Option<Vec<f32>>, String> {
        let stride = self.cloud.point_stride as usize;
        Ok(self.find(name, NumericType::Float32)?.map(|off| {
            (0..self.n)
                .map(|i| {
                    let at = i * stride + off;
                    f32::from_le_bytes(self.cloud.data[at..at + 4].try_into().unwrap())
                })
                .collect()
        }))
    }

    fn vec3(&self, names: [&str; 3]) -> Result<Option<Vec<[f32; 3]>>, String> {
        let cols = [
            self.floats(names[0])?,
            self.floats(names[1])?,
            self.floats(names[2])?,
        ];
        match cols {
            [Some(x), Some(y), Some(z)] => {
                Ok(Some((0..self.n).map(|i| [x[i], y[i], z[i]]).collect()))
            }
            [None, None, None] => Ok(None),
            _ => Err(format!("only some of the fields {names:?} are present")),
        }
    }

    fn bytes(&self, name: &str) -> Result<Option<Vec<u8>>, String> {
        let stride = self.cloud.point_stride as usize;
        Ok(self.find(name, NumericType::Uint8)?.map(|off| {
            (0..self.n)
                .map(|i| self.cloud.data[i * stride + off])
                .collect()
        }))
    }
}

/// Refuses a column with a value that is not finite (NaN is refused where `nan_only`): a
/// run never records one (its step fails first), so it is damage, which readers such as the
/// offline pass would otherwise carry through.
fn finite<'a>(
    name: &str,
    values: impl IntoIterator<Item = &'a f32>,
    per_point: usize,
    nan_only: bool,
) -> Result<(), String> {
    match values
        .into_iter()
        .position(|v| v.is_nan() || (!nan_only && v.is_infinite()))
    {
        Some(i) => Err(format!("point {}'s {name} is not finite", i / per_point)),
        None => Ok(()),
    }
}

/// Decodes a `/fluid` point cloud; a value that is not finite is damage.
pub fn decode_fluid(cloud: &PointCloud) -> Result<FluidFrame, String> {
    let u = Unpacked::new(cloud)?;
    let f = FluidFrame {
        positions: u
            .vec3(["x", "y", "z"])?
            .ok_or("the fields x, y, z are missing")?,
        velocities: u.vec3(["vx", "vy", "vz"])?,
        densities: u.floats("density")?,
        pressures: u.floats("pressure")?,
    };
    fluid_values_finite(&f)?;
    Ok(f)
}

/// Refuses a fluid frame with a value that is not finite (see [`finite`]); the recorder
/// refuses to write one.
pub(crate) fn fluid_values_finite(f: &FluidFrame) -> Result<(), String> {
    finite("position", f.positions.iter().flatten(), 3, false)?;
    finite(
        "velocity",
        f.velocities.iter().flatten().flatten(),
        3,
        false,
    )?;
    finite("density", f.densities.iter().flatten(), 1, false)?;
    finite("pressure", f.pressures.iter().flatten(), 1, false)
}

/// Refuses a diffuse frame with a position or velocity that is not finite, or a lifetime
/// that is not a number (an engine may insert a particle that never expires).
pub(crate) fn diffuse_values_finite(d: &DiffuseFrame) -> Result<(), String> {
    finite("position", d.positions.iter().flatten(), 3, false)?;
    finite("velocity", d.velocities.iter().flatten(), 3, false)?;
    finite("lifetime", &d.lifetimes, 1, true)
}

/// Decodes a `/diffuse` point cloud; a position or velocity that is not finite, or a lifetime
/// that is not a number, is damage.
pub fn decode_diffuse(cloud: &PointCloud) -> Result<DiffuseFrame, String> {
    let u = Unpacked::new(cloud)?;
    let missing = |what: &str| format!("the field(s) {what} are missing");
    let kinds = u
        .bytes("kind")?
        .ok_or_else(|| missing("kind"))?
        .into_iter()
        .map(|k| DiffuseKind::from_code(k).ok_or(format!("unknown diffuse kind {k}")))
        .collect::<Result<_, _>>()?;
    let d = DiffuseFrame {
        positions: u.vec3(["x", "y", "z"])?.ok_or_else(|| missing("x, y, z"))?,
        velocities: u
            .vec3(["vx", "vy", "vz"])?
            .ok_or_else(|| missing("vx, vy, vz"))?,
        lifetimes: u.floats("lifetime")?.ok_or_else(|| missing("lifetime"))?,
        kinds,
    };
    diffuse_values_finite(&d)?;
    Ok(d)
}

fn vec3(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// Rotates a Foxglove primitive's `z` axis onto the body's `y` axis: `q ⊗ R_x(−90°)`.
fn z_to_y(q: [f32; 4]) -> [f32; 4] {
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let (bx, by, bz, bw) = (-s, 0.0, 0.0, s);
    let [ax, ay, az, aw] = q;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// Rotates `v` by the unit quaternion `q = [x, y, z, w]`.
fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    let [x, y, z, w] = q;
    let t = [
        2.0 * (y * v[2] - z * v[1]),
        2.0 * (z * v[0] - x * v[2]),
        2.0 * (x * v[1] - y * v[0]),
    ];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

/// A cylinder primitive along the body's `y` axis (Foxglove's cylinders stand along `z`);
/// `top_scale` 0 makes it a cone.
fn cylinder(
    b: &BodyFrame,
    half_height: f32,
    radius: f32,
    top_scale: f64,
    color: Option<Color>,
) -> CylinderPrimitive {
    let d = 2.0 * radius as f64;
    CylinderPrimitive {
        pose: Some(pose(b.position, z_to_y(b.rotation))),
        size: vec3(d, d, 2.0 * half_height as f64),
        bottom_scale: 1.0,
        top_scale,
        color,
    }
}

fn body_entity(time_ns: u64, b: &BodyFrame) -> SceneEntity {
    let tint = if b.dynamic {
        color(0.85, 0.45, 0.2, 1.0)
    } else {
        color(0.6, 0.6, 0.65, 1.0)
    };
    let mut e = SceneEntity {
        timestamp: Some(timestamp(time_ns)),
        frame_id: FRAME_ID.to_string(),
        id: b.name.clone(),
        ..Default::default()
    };
    let at = pose(b.position, b.rotation);
    match &b.shape {
        Shape::Cuboid { half_extents: h } => e.cubes.push(CubePrimitive {
            pose: Some(at),
            size: vec3(2.0 * h[0] as f64, 2.0 * h[1] as f64, 2.0 * h[2] as f64),
            color: tint,
        }),
        Shape::Ball { radius } => {
            let d = 2.0 * *radius as f64;
            e.spheres.push(SpherePrimitive {
                pose: Some(at),
                size: vec3(d, d, d),
                color: tint,
            })
        }
        Shape::Cylinder {
            half_height,
            radius,
        }
        | Shape::Cone {
            half_height,
            radius,
        } => {
            let top = if matches!(b.shape, Shape::Cone { .. }) {
                0.0
            } else {
                1.0
            };
            e.cylinders
                .push(cylinder(b, *half_height, *radius, top, tint))
        }
        Shape::Capsule {
            half_height,
            radius,
        } => {
            let d = 2.0 * *radius as f64;
            e.cylinders
                .push(cylinder(b, *half_height, *radius, 1.0, tint));
            for sign in [-1.0, 1.0] {
                let off = rotate(b.rotation, [0.0, sign * half_height, 0.0]);
                let c = [
                    b.position[0] + off[0],
                    b.position[1] + off[1],
                    b.position[2] + off[2],
                ];
                e.spheres.push(SpherePrimitive {
                    pose: Some(pose(c, b.rotation)),
                    size: vec3(d, d, d),
                    color: tint,
                });
            }
        }
        Shape::Mesh {
            vertices,
            triangles,
        } => e.triangles.push(TriangleListPrimitive {
            pose: Some(at),
            points: vertices
                .iter()
                .map(|v| Point3 {
                    x: v[0] as f64,
                    y: v[1] as f64,
                    z: v[2] as f64,
                })
                .collect(),
            color: tint,
            colors: Vec::new(),
            indices: triangles.as_flattened().to_vec(),
        }),
    }
    // The body itself, for the reader; a mesh's geometry is in its triangle primitive.
    let mut meta = b.clone();
    if let Shape::Mesh { .. } = meta.shape {
        meta.shape = Shape::Mesh {
            vertices: Vec::new(),
            triangles: Vec::new(),
        };
    }
    e.metadata.push(KeyValuePair {
        key: "body".into(),
        value: serde_json::to_string(&meta).expect("bodies serialise"),
    });
    e
}

fn domain_entity(time_ns: u64, min: [f32; 3], max: [f32; 3]) -> SceneEntity {
    let corner = |k: usize| Point3 {
        x: if k & 1 == 0 { min[0] } else { max[0] } as f64,
        y: if k & 2 == 0 { min[1] } else { max[1] } as f64,
        z: if k & 4 == 0 { min[2] } else { max[2] } as f64,
    };
    // The 12 edges: corner pairs that differ in one bit.
    let mut points = Vec::with_capacity(24);
    for a in 0..8 {
        for bit in [1, 2, 4] {
            if a & bit == 0 {
                points.push(corner(a));
                points.push(corner(a | bit));
            }
        }
    }
    SceneEntity {
        timestamp: Some(timestamp(time_ns)),
        frame_id: FRAME_ID.to_string(),
        id: DOMAIN_ENTITY.to_string(),
        lines: vec![LinePrimitive {
            r#type: line_primitive::Type::LineList as i32,
            pose: Some(identity_pose()),
            thickness: 2.0,
            scale_invariant: true,
            points,
            color: color(0.3, 0.7, 1.0, 1.0),
            colors: Vec::new(),
            indices: Vec::new(),
        }],
        metadata: vec![KeyValuePair {
            key: "domain".into(),
            value: serde_json::to_string(&(min, max)).expect("arrays serialise"),
        }],
        ..Default::default()
    }
}

/// `/bodies`: every body and the domain box.
pub fn scene_update(
    time_ns: u64,
    bodies: &[BodyFrame],
    domain: Option<([f32; 3], [f32; 3])>,
) -> SceneUpdate {
    let mut entities: Vec<SceneEntity> = bodies.iter().map(|b| body_entity(time_ns, b)).collect();
    if let Some((min, max)) = domain {
        entities.push(domain_entity(time_ns, min, max));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// The bodies and domain of a `/bodies` scene update.
pub type DecodedScene = (Vec<BodyFrame>, Option<([f32; 3], [f32; 3])>);

/// Decodes a `/bodies` scene update.
pub fn decode_scene(update: &SceneUpdate) -> Result<DecodedScene, String> {
    let mut bodies = Vec::new();
    let mut domain = None;
    for e in &update.entities {
        let meta = |key: &str| {
            e.metadata
                .iter()
                .find(|kv| kv.key == key)
                .map(|kv| &kv.value)
        };
        if let Some(v) = meta("domain") {
            domain = Some(serde_json::from_str(v).map_err(|err| format!("domain: {err}"))?);
        } else if let Some(v) = meta("body") {
            let mut b: BodyFrame =
                serde_json::from_str(v).map_err(|err| format!("body `{}`: {err}", e.id))?;
            if let Shape::Mesh { .. } = b.shape {
                let t = e
                    .triangles
                    .first()
                    .ok_or_else(|| format!("mesh body `{}` has no triangles", e.id))?;
                if t.indices.len() % 3 != 0 {
                    return Err(format!(
                        "mesh body `{}`: index count not a multiple of 3",
                        e.id
                    ));
                }
                b.shape = Shape::Mesh {
                    vertices: t
                        .points
                        .iter()
                        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
                        .collect(),
                    triangles: t
                        .indices
                        .chunks_exact(3)
                        .map(|c| [c[0], c[1], c[2]])
                        .collect(),
                };
            }
            check_body(&b).map_err(|reason| format!("body `{}`: {reason}", e.id))?;
            bodies.push(b);
        } else {
            return Err(format!("entity `{}` carries neither body nor domain", e.id));
        }
    }
    Ok((bodies, domain))
}

/// Whether a recorded body can be rebuilt: a finite pose; for a primitive, sizes that are
/// finite and not negative, not all zero (as `rigid-couple` samples them: a cuboid of zero
/// thickness is a sheet); for a mesh, finite vertices and triangles that index them. The
/// recorder refuses to write what this refuses.
pub(crate) fn check_body(b: &BodyFrame) -> Result<(), String> {
    let finite = |v: &[f32]| v.iter().all(|c| c.is_finite());
    if !finite(&b.position) || !finite(&b.rotation) {
        return Err("its pose is not finite".into());
    }
    let sizes: Vec<f32> = match &b.shape {
        Shape::Cuboid { half_extents } => half_extents.to_vec(),
        Shape::Ball { radius } => vec![*radius],
        Shape::Cylinder {
            half_height,
            radius,
        }
        | Shape::Cone {
            half_height,
            radius,
        }
        | Shape::Capsule {
            half_height,
            radius,
        } => vec![*half_height, *radius],
        Shape::Mesh {
            vertices,
            triangles,
        } => {
            if !vertices.iter().all(|v| finite(v)) {
                return Err("a mesh vertex is not finite".into());
            }
            if let Some(t) = triangles
                .iter()
                .find(|t| t.iter().any(|&i| i as usize >= vertices.len()))
            {
                return Err(format!(
                    "triangle {t:?} indexes past the mesh's {} vertices",
                    vertices.len()
                ));
            }
            Vec::new()
        }
    };
    if let Some(s) = sizes.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        return Err(format!(
            "a size of its shape is {s}, not finite and at least 0"
        ));
    }
    if !sizes.is_empty() && sizes.iter().all(|&s| s == 0.0) {
        return Err("its shape has no extent: every size is 0".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn z_to_y_maps_the_primitive_axis_onto_y() {
        let q = z_to_y([0.0, 0.0, 0.0, 1.0]);
        let z = rotate(q, [0.0, 0.0, 1.0]);
        assert!((z[0]).abs() < 1e-6 && (z[1] - 1.0).abs() < 1e-6 && z[2].abs() < 1e-6);
    }

    /// A recorded body a reader could not rebuild is refused by name: a triangle past its
    /// mesh's vertices (parry panicked on it), a size that is not positive, a pose that is
    /// not finite.
    #[test]
    fn bodies_that_cannot_be_rebuilt_are_refused() {
        let body = |shape: Shape, position: [f32; 3]| BodyFrame {
            name: "b".into(),
            shape,
            position,
            rotation: [0.0, 0.0, 0.0, 1.0],
            dynamic: true,
        };
        let mesh = |index: u32| Shape::Mesh {
            vertices: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            triangles: vec![[0, 1, 2], [0, 2, index]],
        };
        let decoded = |b: BodyFrame| decode_scene(&scene_update(0, &[b], None));
        assert!(decoded(body(mesh(3), [0.0; 3])).is_ok());
        let e = decoded(body(mesh(999), [0.0; 3])).unwrap_err();
        assert!(
            e.contains("body `b`") && e.contains("past the mesh's 4 vertices"),
            "{e}"
        );
        let e = decoded(body(Shape::Ball { radius: -1.0 }, [0.0; 3])).unwrap_err();
        assert!(e.contains("at least 0"), "{e}");
        let e = decoded(body(Shape::Ball { radius: 0.0 }, [0.0; 3])).unwrap_err();
        assert!(e.contains("no extent"), "{e}");
        // A sheet, as rigid-couple samples one.
        let sheet = Shape::Cuboid {
            half_extents: [1.0, 0.0, 1.0],
        };
        assert!(decoded(body(sheet, [0.0; 3])).is_ok());
        assert!(decoded(body(Shape::Ball { radius: 1.0 }, [f32::NAN, 0.0, 0.0])).is_err());
    }

    #[test]
    fn domain_has_twelve_edges_of_the_box() {
        let e = domain_entity(0, [0.0; 3], [4.0, 3.0, 1.5]);
        let pts = &e.lines[0].points;
        assert_eq!(pts.len(), 24);
        let mut total = 0.0;
        for pair in pts.chunks(2) {
            let d = ((pair[0].x - pair[1].x).powi(2)
                + (pair[0].y - pair[1].y).powi(2)
                + (pair[0].z - pair[1].z).powi(2))
            .sqrt();
            total += d;
        }
        assert!((total - 4.0 * (4.0 + 3.0 + 1.5)).abs() < 1e-9);
    }
}
