//! Scene files: the TOML a user writes (or `sph scene <preset>` prints), checked whole before
//! anything runs. Every error names its key and, for a file, its line.

use anyhow::{Result, anyhow};
use serde::{Deserialize, Serialize};
use sph_core::{Aabb, Config, Dfsph, Solver};
use sph_diffuse::{DiffuseConfig, KindParams, Range, Rule};
use sph_io::FluidFields;
use std::path::{Path, PathBuf};

/// A whole scene.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// The scene's name (default: the file's stem); names the default output file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    pub simulation: Simulation,
    pub domain: Domain,
    #[serde(default)]
    pub fluid: Vec<Block>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub body: Vec<Body>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diffuse: Option<Diffuse>,
    #[serde(default)]
    pub output: Output,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Simulation {
    pub particle_radius: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support_radius: Option<f32>,
    #[serde(default = "defaults::rest_density")]
    pub rest_density: f32,
    #[serde(default = "defaults::gravity", deserialize_with = "three::exact")]
    pub gravity: [f32; 3],
    #[serde(default = "defaults::viscosity")]
    pub viscosity: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kinematic_viscosity: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boundary_kinematic_viscosity: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boundary_viscosity: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_viscosity: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_of_sound: Option<f32>,
    pub duration: f64,
    #[serde(default = "defaults::fps")]
    pub fps: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_dt: Option<f32>,
    #[serde(default = "defaults::solver")]
    pub solver: String,
    /// DFSPH's settings, read only with `solver = "dfsph"` (so `--solver` can switch a file
    /// either way); each left out keeps `sph_core::Dfsph`'s default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dfsph: Option<DfsphKeys>,
}

/// `[simulation.dfsph]`.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DfsphKeys {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_tolerance: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub density_tolerance: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_iterations: Option<u32>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Domain {
    #[serde(deserialize_with = "three::exact")]
    pub min: [f32; 3],
    #[serde(deserialize_with = "three::exact")]
    pub max: [f32; 3],
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Block {
    #[serde(deserialize_with = "three::exact")]
    pub min: [f32; 3],
    #[serde(deserialize_with = "three::exact")]
    pub max: [f32; 3],
}

/// The shapes a body can have.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum ShapeKind {
    Sphere,
    Box,
    Cylinder,
    Capsule,
    Cone,
    Torus,
    Convex,
    Mesh,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Body {
    pub name: String,
    pub shape: ShapeKind,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f32>,
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "three::optional"
    )]
    pub half_extents: Option<[f32; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub half_height: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tube_radius: Option<f32>,
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "three::list"
    )]
    pub points: Option<Vec<[f32; 3]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f32>,
    #[serde(deserialize_with = "three::exact")]
    pub position: [f32; 3],
    #[serde(default, deserialize_with = "three::exact")]
    pub rotation: [f32; 3],
    #[serde(
        default,
        skip_serializing_if = "is_zero",
        deserialize_with = "three::exact"
    )]
    pub velocity: [f32; 3],
    #[serde(default)]
    pub dynamic: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub density: Option<f32>,
}

/// Vectors of exactly three numbers (and pairs of exactly two): serde's arrays take the first
/// three of a longer list and drop the rest, so `gravity = [0, -9.81, 0, 42]` ran without a
/// word.
mod three {
    use serde::de::{Deserialize, Deserializer, Error};

    fn of<E: Error>(v: Vec<f32>) -> Result<[f32; 3], E> {
        let n = v.len();
        v.try_into()
            .map_err(|_| E::invalid_length(n, &"a vector of three numbers"))
    }

    /// A pair `[min, max]` of exactly two numbers (the `[diffuse]` ranges).
    pub fn pair<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f32; 2]>, D::Error> {
        let v: Vec<f32> = Vec::deserialize(d)?;
        let n = v.len();
        v.try_into()
            .map(Some)
            .map_err(|_| D::Error::invalid_length(n, &"a pair of numbers"))
    }

    pub fn exact<'de, D: Deserializer<'de>>(d: D) -> Result<[f32; 3], D::Error> {
        of(Vec::deserialize(d)?)
    }

    pub fn optional<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f32; 3]>, D::Error> {
        of(Vec::deserialize(d)?).map(Some)
    }

    pub fn list<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<[f32; 3]>>, D::Error> {
        let points: Vec<Vec<f32>> = Vec::deserialize(d)?;
        points
            .into_iter()
            .map(of)
            .collect::<Result<_, _>>()
            .map(Some)
    }
}

fn is_zero(v: &[f32; 3]) -> bool {
    v.iter().all(|&x| x == 0.0)
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct KindSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k_b: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k_cp: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k_t: Option<f32>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Diffuse {
    #[serde(default = "defaults::rule")]
    pub rule: Rule,
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "three::pair"
    )]
    pub velocity_difference: Option<[f32; 2]>,
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "three::pair"
    )]
    pub kinetic_energy: Option<[f32; 2]>,
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "three::pair"
    )]
    pub wave_crest: Option<[f32; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k_max: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cap: Option<usize>,
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "three::pair"
    )]
    pub emission_range: Option<[f32; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lifetime: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coupling: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Also time a two-way cross search each step (the Figure 16 baseline).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_two_way: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spray: Option<KindSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub foam: Option<KindSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bubble: Option<KindSpec>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Output {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fields: Option<Vec<String>>,
}

mod defaults {
    use sph_diffuse::Rule;
    pub fn rest_density() -> f32 {
        1000.0
    }
    pub fn gravity() -> [f32; 3] {
        [0.0, -9.81, 0.0]
    }
    pub fn viscosity() -> f32 {
        0.02
    }
    pub fn fps() -> f64 {
        30.0
    }
    pub fn solver() -> String {
        "wcsph".into()
    }
    pub fn rule() -> Rule {
        Rule::Entropy
    }
}

/// A scene error: the key it is about and why.
#[derive(Debug)]
pub struct SceneError {
    pub key: String,
    pub reason: String,
}

impl std::fmt::Display for SceneError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}`: {}", self.key, self.reason)
    }
}

impl std::error::Error for SceneError {}

impl SceneError {
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            reason: reason.into(),
        }
    }
}

/// What a scene resolves to: everything the simulation is built from.
pub struct Resolved {
    pub name: String,
    pub fluid: Config,
    pub bodies: Vec<Body>,
    pub diffuse: Option<DiffuseConfig>,
    pub duration: f64,
    /// Simulation frames per recorded frame.
    pub record_every: u64,
    pub out: PathBuf,
    pub fields: FluidFields,
    /// Where relative mesh paths are found.
    pub base_dir: PathBuf,
}

impl Scene {
    /// Parses TOML; errors name the file, the line and the key.
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| anyhow!("{origin}: {e}"))
    }

    /// The scene as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a scene serialises")
    }

    /// Checks everything and resolves defaults. `base_dir` is where relative mesh paths and
    /// the default output folder are taken from.
    pub fn resolve(&self, default_name: &str, base_dir: &Path) -> Result<Resolved, SceneError> {
        let s = &self.simulation;
        let name = self
            .name
            .clone()
            .unwrap_or_else(|| default_name.to_string());
        // It names the output files (`<name>.mcap`, `<name>.ckpt`): `.` and `..` named
        // folders, and a NUL no file at all.
        if name.is_empty() || name.contains(['/', '\\', '\0']) || name == "." || name == ".." {
            return Err(SceneError::new(
                "name",
                "must be a file name: non-empty, without slashes or NUL, not `.` or `..`",
            ));
        }
        let solver = match s.solver.as_str() {
            "wcsph" => Solver::Wcsph,
            "dfsph" => {
                let keys = s.dfsph.unwrap_or_default();
                let d = Dfsph::default();
                Solver::Dfsph(Dfsph {
                    velocity_tolerance: keys.velocity_tolerance.unwrap_or(d.velocity_tolerance),
                    density_tolerance: keys.density_tolerance.unwrap_or(d.density_tolerance),
                    max_iterations: keys.max_iterations.unwrap_or(d.max_iterations),
                })
            }
            other => {
                return Err(SceneError::new(
                    "simulation.solver",
                    format!("unknown solver `{other}` (known: wcsph, dfsph)"),
                ));
            }
        };
        positive("simulation.duration", s.duration)?;
        positive("simulation.fps", s.fps)?;
        // A run records at least one whole frame, and frames no closer than the least step.
        if s.duration < 1.0 / s.fps {
            return Err(SceneError::new(
                "simulation.duration",
                format!(
                    "{} s is shorter than one frame at simulation.fps = {} ({} s)",
                    s.duration,
                    s.fps,
                    1.0 / s.fps
                ),
            ));
        }
        let mut config = Config::new(
            s.particle_radius,
            Aabb::new(self.domain.min, self.domain.max),
        );
        config.support_radius = s.support_radius;
        config.rest_density = s.rest_density;
        config.gravity = s.gravity;
        config.viscosity = s.viscosity;
        if let Some(nu) = s.kinematic_viscosity {
            config.kinematic_viscosity = nu;
        }
        if let Some(nu) = s.boundary_kinematic_viscosity {
            config.boundary_kinematic_viscosity = nu;
        }
        if let Some(b) = s.boundary_viscosity {
            config.boundary_viscosity = b;
        }
        if let Some(b) = s.body_viscosity {
            config.body_viscosity = b;
        }
        config.speed_of_sound = s.speed_of_sound;
        if let Some(dt) = s.max_dt {
            config.dt_max = dt;
        }
        config.frame_interval = Some(1.0 / s.fps);
        if 1.0 / s.fps < config.dt_min as f64 {
            return Err(SceneError::new(
                "simulation.fps",
                format!(
                    "frames {} s apart are closer than the least step the solver takes ({} s)",
                    1.0 / s.fps,
                    config.dt_min
                ),
            ));
        }
        config.solver = solver;
        if self.fluid.is_empty() {
            return Err(SceneError::new(
                "fluid",
                "a scene needs at least one [[fluid]] block",
            ));
        }
        config.fluid = self.fluid.iter().map(|b| Aabb::new(b.min, b.max)).collect();
        config
            .validate()
            .map_err(|e| SceneError::new(config_key(&e.field), e.reason))?;
        let mut names = std::collections::HashSet::new();
        for (k, b) in self.body.iter().enumerate() {
            b.validate(&format!("body[{k}]"))?;
            let (lo, hi) = (self.domain.min, self.domain.max);
            if (0..3).any(|a| !(lo[a]..=hi[a]).contains(&b.position[a])) {
                return Err(SceneError::new(
                    format!("body[{k}].position"),
                    format!(
                        "{:?} is outside the domain {lo:?}–{hi:?}: the body would never meet \
                         the fluid",
                        b.position
                    ),
                ));
            }
            if b.name == sph_io::channels::DOMAIN_ENTITY {
                return Err(SceneError::new(
                    format!("body[{k}].name"),
                    format!(
                        "`{}` names the domain's box in the recording's /bodies",
                        b.name
                    ),
                ));
            }
            if !names.insert(b.name.as_str()) {
                return Err(SceneError::new(
                    format!("body[{k}].name"),
                    format!("`{}` is used by an earlier body", b.name),
                ));
            }
        }
        // The speed of sound must exceed ten times the fastest motion: a dynamic body falls
        // from its start to the floor as well as the fluid does (scheme.md §1).
        if config.speed_of_sound.is_none() {
            config.speed_of_sound = body_speed_of_sound(&config, &self.body)?;
        }
        let diffuse = match &self.diffuse {
            None => None,
            Some(d) => d.config()?,
        };
        let o = &self.output;
        let record_every = match o.fps {
            None => 1,
            Some(fps) => {
                positive("output.fps", fps)?;
                let ratio = s.fps / fps;
                if (ratio - ratio.round()).abs() > 1e-9 || ratio.round() < 1.0 {
                    return Err(SceneError::new(
                        "output.fps",
                        format!("must divide simulation.fps = {} evenly, got {fps}", s.fps),
                    ));
                }
                ratio.round() as u64
            }
        };
        let fields = match &o.fields {
            None => FluidFields::ALL,
            Some(list) => FluidFields::parse(&list.join(","))
                .map_err(|e| SceneError::new("output.fields", e.to_string()))?,
        };
        let out = o
            .path
            .clone()
            .unwrap_or_else(|| PathBuf::from("out").join(format!("{name}.mcap")));
        Ok(Resolved {
            name,
            fluid: config,
            bodies: self.body.clone(),
            diffuse,
            duration: s.duration,
            record_every,
            out,
            fields,
            base_dir: base_dir.to_path_buf(),
        })
    }
}

fn positive(key: &str, v: f64) -> Result<(), SceneError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SceneError::new(key, format!("must be positive, got {v}")))
    }
}

/// The scene key of an `sph_core::Config` field.
pub fn config_key(field: &str) -> String {
    let simulation = [
        "particle_radius",
        "support_radius",
        "rest_density",
        "gravity",
        "viscosity",
        "kinematic_viscosity",
        "boundary_kinematic_viscosity",
        "boundary_viscosity",
        "body_viscosity",
        "speed_of_sound",
    ];
    if simulation.contains(&field) {
        format!("simulation.{field}")
    } else if field == "dt_max" || field == "dt_min" {
        // A scene sets no `dt_min`: a bound below it is `max_dt`'s fault.
        "simulation.max_dt".into()
    } else if field == "frame_interval" {
        "simulation.fps".into()
    } else if let Some(key) = field.strip_prefix("solver.") {
        format!("simulation.dfsph.{key}")
    } else if let Some(rest) = field.strip_prefix("domain") {
        format!("domain{rest}")
    } else {
        field.to_string()
    }
}

/// `10 × ` the fastest a dynamic body gets by falling to the floor from where it starts,
/// when that exceeds the fluid's own estimate; `None` leaves the fluid's estimate. Refuses a
/// body so fast that the pressure stiffness `ρ0·c²/7` would leave single precision, naming
/// its velocity, or gravity for a body at rest (the world would name the speed of sound,
/// which the scene did not set); a rest density out of range itself is left to the world.
fn body_speed_of_sound(config: &Config, bodies: &[Body]) -> Result<Option<f32>, SceneError> {
    let g = config.gravity;
    let gn = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    if gn == 0.0 || !gn.is_finite() {
        // Without gravity nothing falls; an overflowing one is the world's to refuse.
        return Ok(None);
    }
    let up = g.map(|x| -x / gn);
    let height = |p: [f32; 3]| p[0] * up[0] + p[1] * up[1] + p[2] * up[2];
    let floor = (0..8)
        .map(|k| {
            let c = std::array::from_fn(|a| {
                if k >> a & 1 == 0 {
                    config.domain.min[a]
                } else {
                    config.domain.max[a]
                }
            });
            height(c)
        })
        .fold(f32::MAX, f32::min);
    let fluid_top = config
        .fluid
        .iter()
        .map(|b| height(b.max).max(height(b.min)))
        .fold(f32::MIN, f32::max);
    let fall = |h: f32| (2.0 * gn * (h - floor).max(0.0)).sqrt();
    let (mut fastest, mut body) = (0, 0.0_f32);
    for (k, b) in bodies.iter().enumerate().filter(|(_, b)| b.dynamic) {
        let speed = fall(height(b.position)) + b.velocity.iter().map(|v| v * v).sum::<f32>().sqrt();
        if speed > body {
            (fastest, body) = (k, speed);
        }
    }
    if body <= fall(fluid_top) {
        return Ok(None);
    }
    let c = 10.0 * body;
    let (rho0, d) = (config.rest_density, 2.0 * config.particle_radius);
    // A rest density out of range is the world's to name.
    let density_fits = (rho0 * d * d * d).is_normal() && (rho0 * rho0).is_normal();
    if density_fits && !(rho0 * c * c / 7.0).is_normal() {
        // Its own velocity, or else the fall that gravity gives it.
        let field = if bodies[fastest].velocity.iter().any(|&v| v != 0.0) {
            format!("body[{fastest}].velocity")
        } else {
            "simulation.gravity".into()
        };
        return Err(SceneError::new(
            field,
            format!(
                "gives a speed of sound of {c:.3e} m/s (ten times the fastest speed of \
                 body[{fastest}]), out of single precision's range with rest_density {} kg/m³",
                config.rest_density
            ),
        ));
    }
    Ok(Some(c))
}

impl Body {
    fn validate(&self, key: &str) -> Result<(), SceneError> {
        let k = |f: &str| format!("{key}.{f}");
        if self.name.is_empty() {
            return Err(SceneError::new(k("name"), "must not be empty"));
        }
        let need_positive = |f: &str, v: Option<f32>| -> Result<(), SceneError> {
            match v {
                None => Err(SceneError::new(
                    k(f),
                    format!("a {:?} needs `{f}`", self.shape).to_lowercase(),
                )),
                Some(x) if x.is_finite() && x > 0.0 => Ok(()),
                Some(x) => Err(SceneError::new(k(f), format!("must be positive, got {x}"))),
            }
        };
        let uses: &[&str] = match self.shape {
            ShapeKind::Sphere => &["radius"],
            ShapeKind::Box => &["half_extents"],
            ShapeKind::Cylinder | ShapeKind::Capsule | ShapeKind::Cone => {
                &["radius", "half_height"]
            }
            ShapeKind::Torus => &["radius", "tube_radius"],
            ShapeKind::Convex => &["points"],
            ShapeKind::Mesh => &["file", "scale"],
        };
        let given = [
            ("radius", self.radius.is_some()),
            ("half_extents", self.half_extents.is_some()),
            ("half_height", self.half_height.is_some()),
            ("tube_radius", self.tube_radius.is_some()),
            ("points", self.points.is_some()),
            ("file", self.file.is_some()),
            ("scale", self.scale.is_some()),
        ];
        for (f, is_given) in given {
            if is_given && !uses.contains(&f) {
                return Err(SceneError::new(
                    k(f),
                    format!("does not apply to a {:?}", self.shape).to_lowercase(),
                ));
            }
        }
        for f in uses {
            match *f {
                "radius" => need_positive("radius", self.radius)?,
                "half_height" => need_positive("half_height", self.half_height)?,
                "tube_radius" => {
                    need_positive("tube_radius", self.tube_radius)?;
                    if self.tube_radius >= self.radius {
                        return Err(SceneError::new(
                            k("tube_radius"),
                            "must be smaller than `radius`",
                        ));
                    }
                }
                "half_extents" => match self.half_extents {
                    None => {
                        return Err(SceneError::new(
                            k("half_extents"),
                            "a box needs `half_extents`",
                        ));
                    }
                    Some(h) => {
                        if let Some(a) = h.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
                            return Err(SceneError::new(
                                format!("{key}.half_extents[{a}]"),
                                format!("must be positive, got {}", h[a]),
                            ));
                        }
                    }
                },
                "points" => match &self.points {
                    Some(p) if p.len() >= 4 => {
                        if let Some(i) = p.iter().position(|q| !q.iter().all(|x| x.is_finite())) {
                            return Err(SceneError::new(
                                format!("{key}.points[{i}]"),
                                "is not finite",
                            ));
                        }
                        // The hull is built in single precision from volumes, cubes of the
                        // coordinates, which overflow beyond about 7·10¹² m.
                        if let Some(i) = p.iter().position(|q| q.iter().any(|x| x.abs() > 1e12)) {
                            return Err(SceneError::new(
                                format!("{key}.points[{i}]"),
                                format!(
                                    "{:?} is out of range: a coordinate must lie within ±10¹² m",
                                    p[i]
                                ),
                            ));
                        }
                    }
                    _ => {
                        return Err(SceneError::new(
                            k("points"),
                            "a convex body needs at least four points",
                        ));
                    }
                },
                "file" => {
                    if self.file.is_none() {
                        return Err(SceneError::new(
                            k("file"),
                            "a mesh needs `file` (an OBJ file)",
                        ));
                    }
                }
                "scale" => {
                    if let Some(s) = self.scale
                        && !(s.is_finite() && s > 0.0)
                    {
                        return Err(SceneError::new(
                            k("scale"),
                            format!("must be positive, got {s}"),
                        ));
                    }
                }
                _ => unreachable!(),
            }
        }
        for (f, v) in [
            ("position", self.position),
            ("rotation", self.rotation),
            ("velocity", self.velocity),
        ] {
            if let Some(a) = v.iter().position(|x| !x.is_finite()) {
                return Err(SceneError::new(format!("{key}.{f}[{a}]"), "is not finite"));
            }
        }
        match (self.dynamic, self.density) {
            (true, None) => Err(SceneError::new(
                k("density"),
                "a dynamic body needs `density`",
            )),
            (_, Some(d)) if !(d.is_finite() && d > 0.0) => Err(SceneError::new(
                k("density"),
                format!("must be positive, got {d}"),
            )),
            (false, Some(_)) => Err(SceneError::new(
                k("density"),
                "applies to dynamic bodies only (`dynamic = true`)",
            )),
            (false, None) if self.velocity != [0.0; 3] => Err(SceneError::new(
                k("velocity"),
                "applies to dynamic bodies only (`dynamic = true`)",
            )),
            _ => Ok(()),
        }
    }
}

impl Diffuse {
    /// The table that gives `config` (`rule = "none"` for `None`).
    pub fn from_config(config: Option<&DiffuseConfig>) -> Self {
        let Some(c) = config else {
            return Self {
                rule: Rule::None,
                ..Self::from_config(Some(&DiffuseConfig::default()))
            };
        };
        let kind = |p: &KindParams| {
            Some(KindSpec {
                k_b: Some(p.k_b),
                k_cp: Some(p.k_cp),
                k_t: Some(p.k_t),
            })
        };
        Self {
            rule: c.rule,
            velocity_difference: Some([c.velocity_difference.min, c.velocity_difference.max]),
            kinetic_energy: Some([c.kinetic_energy.min, c.kinetic_energy.max]),
            wave_crest: Some([c.wave_crest.min, c.wave_crest.max]),
            k_max: Some(c.k_max),
            cap: Some(c.cap),
            emission_range: Some(c.emission_range),
            lifetime: Some(c.lifetime),
            coupling: Some(c.coupling),
            seed: Some(c.seed),
            time_two_way: c.time_two_way.then_some(true),
            spray: kind(&c.spray),
            foam: kind(&c.foam),
            bubble: kind(&c.bubble),
        }
    }

    /// The diffuse configuration, defaults from [`DiffuseConfig::default`]; `None` for
    /// `rule = "none"`.
    pub fn config(&self) -> Result<Option<DiffuseConfig>, SceneError> {
        if self.rule == Rule::None {
            return Ok(None);
        }
        let mut c = DiffuseConfig {
            rule: self.rule,
            ..Default::default()
        };
        let range = |r: [f32; 2]| Range {
            min: r[0],
            max: r[1],
        };
        if let Some(r) = self.velocity_difference {
            c.velocity_difference = range(r);
        }
        if let Some(r) = self.kinetic_energy {
            c.kinetic_energy = range(r);
        }
        if let Some(r) = self.wave_crest {
            c.wave_crest = range(r);
        }
        if let Some(k) = self.k_max {
            c.k_max = k;
        }
        if let Some(n) = self.cap {
            c.cap = n;
        }
        if let Some(e) = self.emission_range {
            c.emission_range = e;
        }
        if let Some(l) = self.lifetime {
            c.lifetime = l;
        }
        if let Some(b) = self.coupling {
            c.coupling = b;
        }
        if let Some(s) = self.seed {
            c.seed = s;
        }
        if let Some(t) = self.time_two_way {
            c.time_two_way = t;
        }
        let apply = |p: &mut KindParams, s: &Option<KindSpec>| {
            if let Some(s) = s {
                if let Some(v) = s.k_b {
                    p.k_b = v;
                }
                if let Some(v) = s.k_cp {
                    p.k_cp = v;
                }
                if let Some(v) = s.k_t {
                    p.k_t = v;
                }
            }
        };
        apply(&mut c.spray, &self.spray);
        apply(&mut c.foam, &self.foam);
        apply(&mut c.bubble, &self.bubble);
        c.validate()
            .map_err(|e| SceneError::new(diffuse_key(&e.field), e.reason))?;
        Ok(Some(c))
    }
}

/// The scene key of a `DiffuseConfig` field (`velocity_difference.min` is the array's first
/// element in a scene file).
fn diffuse_key(field: &str) -> String {
    let f = field.replace(".min", "[0]").replace(".max", "[1]");
    format!("diffuse.{f}")
}

/// The 1-based line of `key` (`a.b[2].c`) in `text`, or of the nearest enclosing key that is
/// present (a defaulted key has no line of its own).
pub fn line_of(text: &str, key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    // `body[2].radius` → name `body`, index 2, name `radius`.
    let mut segments: Vec<Result<&str, usize>> = Vec::new();
    for part in key.split('.') {
        let mut pieces = part.split('[');
        segments.push(Ok(pieces.next().unwrap_or("")));
        for idx in pieces {
            segments.push(Err(idx.trim_end_matches(']').parse().ok()?));
        }
    }
    let mut span = None;
    let mut table = Some(root.get_ref());
    let mut array = None;
    for segment in segments {
        let next = match segment {
            Ok(name) => table.and_then(|t| t.get(name)),
            Err(i) => array.and_then(|a: &toml::de::DeArray| a.get(i)),
        };
        let Some(v) = next else { break };
        span = Some(v.span());
        (table, array) = match v.get_ref() {
            DeValue::Table(t) => (Some(t), None),
            DeValue::Array(a) => (None, Some(a)),
            _ => (None, None),
        };
    }
    let start = span?.start;
    Some(text[..start.min(text.len())].matches('\n').count() + 1)
}
