//! `sph diffuse`: the diffuse pass re-run over a recorded fluid, without re-simulating it.
//!
//! Each recorded frame stands for the fluid over the interval that ends at it: the frame's
//! generation rates are computed once and the diffuse particles are stepped as many times as
//! the fluid stepped in that interval (`/stats.steps`), so per-step constants such as `k_cp`
//! act as they do in a live run. What differs from a live run is that the fluid is held at
//! the frame's state through the interval. Bodies are rebuilt from `/bodies`: each recorded
//! shape sampled as the live run samples it, at the frame's pose, so diffuse particles are
//! kept out of them as they were live.

use crate::DiffuseArgs;
use crate::frames::{add_diffuse_stats, diffuse_frame};
use crate::scene::{Diffuse, Scene};
use anyhow::{Context, Result, bail};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::parry::shape::SharedShape;
use sph_core::nalgebra::Vector3;
use sph_core::{CubicSpline, Grid};
use sph_diffuse::{DiffuseConfig, DiffuseSystem, FluidState, ObstacleSet, Obstacles};
use sph_io::{RecordOptions, Recorder, Recording, SceneMeta, Shape};
use sph_rigid_couple::{Sampling, sample_shape};
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

/// A recorded body's boundary particles in its own frame.
fn sample_recorded(shape: &Shape, sampling: &Sampling) -> Result<Vec<Vector3<f32>>> {
    let shape = match shape {
        Shape::Ball { radius } => SharedShape::ball(*radius),
        Shape::Cuboid { half_extents: h } => SharedShape::cuboid(h[0], h[1], h[2]),
        Shape::Cylinder {
            half_height,
            radius,
        } => SharedShape::cylinder(*half_height, *radius),
        Shape::Cone {
            half_height,
            radius,
        } => SharedShape::cone(*half_height, *radius),
        Shape::Capsule {
            half_height,
            radius,
        } => SharedShape::capsule_y(*half_height, *radius),
        Shape::Mesh {
            vertices,
            triangles,
        } => crate::sim::mesh_shape(
            vertices.iter().map(|&v| Vector::from(v)).collect(),
            triangles.clone(),
        )
        .map_err(|e| anyhow::anyhow!("its recorded mesh: {e}"))?,
    };
    Ok(sample_shape(shape.as_ref(), sampling)?
        .into_iter()
        .map(|p| Vector3::new(p.x, p.y, p.z))
        .collect())
}

/// The scene a recording was made from, as a scene file.
pub fn recorded_scene(input: &Path, recording: &Recording) -> Result<Scene> {
    let meta = recording
        .scene()
        .with_context(|| format!("{}: no scene record", input.display()))?;
    Scene::parse(
        &meta.config,
        &format!("{} (its scene record)", input.display()),
    )
}

/// `flags` over the recorded scene's own diffuse parameters (or the defaults, if it had
/// none); `None` for `--diffuse-rule none`.
pub fn rerun_config(input: &Path, flags: &DiffuseArgs) -> Result<Option<DiffuseConfig>> {
    let recording = Recording::open(input)?;
    let mut scene = recorded_scene(input, &recording)?;
    let base = match &scene.diffuse {
        Some(d) => d
            .config()
            .map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?,
        None => None,
    };
    scene.diffuse = Some(Diffuse::from_config(Some(&base.unwrap_or_default())));
    flags.apply_to(&mut scene)?;
    let config = scene
        .diffuse
        .as_ref()
        .expect("set above")
        .config()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(config)
}

pub fn rerun(input: &Path, output: &Path, config: DiffuseConfig) -> Result<()> {
    let recording = Recording::open(input)?;
    // No command writes over its input: the re-run would replace the recording's own
    // `/diffuse` channel, which nothing could give back.
    if sph_io::files::same_file(input, output) {
        bail!(
            "--output {} is the input recording; write the re-run to another file",
            output.display()
        );
    }
    sph_io::files::check_recording_replaceable(output).map_err(anyhow::Error::msg)?;
    let mut scene = recorded_scene(input, &recording)?;
    let fluid_config = scene
        .resolve("recording", Path::new("."))
        .map_err(|e| anyhow::anyhow!("{} (its scene record): {e}", input.display()))?
        .fluid;
    let fluid_count = sph_core::World::planned_particles(&fluid_config).0;
    crate::sim::check_offline_memory(fluid_count, config.cap, &[]).map_err(|e| {
        let what = if e.key == "diffuse.cap" {
            "`--diffuse-cap` (or the recorded scene's `diffuse.cap`)"
        } else {
            "the recorded fluid"
        };
        anyhow::anyhow!("{what}: {}", e.reason)
    })?;
    let h = fluid_config.support();
    let r = fluid_config.particle_radius;
    let d = 2.0 * r;
    let kernel = CubicSpline::new(h);
    let sampling = Sampling {
        spacing: d,
        inset: sph_core::rest_distance(&kernel, d) - r,
    };
    scene.diffuse = Some(Diffuse::from_config(Some(&config)));
    let new_scene = SceneMeta {
        name: recording.scene().map(|s| s.name).unwrap_or_default(),
        config: format!(
            "# The diffuse pass re-run over the fluid of {}\n{}",
            input.display(),
            scene.to_toml()
        ),
        program_version: env!("CARGO_PKG_VERSION").to_string(),
    };
    // Each body's boundary particles in its own frame, sampled once.
    let mut body_points: HashMap<String, Vec<Vector3<f32>>> = HashMap::new();
    let mut body_bounds: Vec<f64> = Vec::new();
    let cap = config.cap;
    let mut system = DiffuseSystem::new(config)?;
    let tmp = sph_io::files::scratch_path(output);
    // Ctrl-C or SIGTERM stops between frames, removing the scratch file and leaving the
    // output as it was.
    let stop = crate::run::stop_flag()?;
    let start = Instant::now();
    let result = (|| -> Result<u64> {
        let mut out = Recorder::create(&tmp, &new_scene, RecordOptions::default())?;
        let mut grid = Grid::new(h);
        let mut obstacle_grid = Grid::new(h);
        let mut obstacles: Vec<Vector3<f32>> = Vec::new();
        let mut previous: Option<f64> = None;
        let mut frames = 0;
        for frame in recording.frames() {
            if stop.load(std::sync::atomic::Ordering::SeqCst) {
                return Err(crate::run::Interrupted(format!(
                    "{} is left as it was",
                    output.display()
                ))
                .into());
            }
            let mut f = frame.with_context(|| format!("reading {}", input.display()))?;
            let fluid = f.fluid.as_ref().context("a frame has no /fluid message")?;
            let Some(velocities) = &fluid.velocities else {
                bail!(
                    "{}: the recording holds no fluid velocities; record with --fields \
                     including velocity",
                    input.display()
                );
            };
            let positions: Vec<Vector3<f32>> =
                fluid.positions.iter().map(|p| Vector3::from(*p)).collect();
            let velocities: Vec<Vector3<f32>> =
                velocities.iter().map(|v| Vector3::from(*v)).collect();
            grid.build(&positions);
            obstacles.clear();
            for b in &f.bodies {
                if !body_points.contains_key(&b.name) {
                    // Sampled only if the memory holds it, with the bodies before it.
                    body_bounds.push(crate::sim::box_surface_bound(extents(&b.shape), d));
                    crate::sim::check_offline_memory(fluid_count, cap, &body_bounds).map_err(
                        |e| anyhow::anyhow!("{}: body `{}`: {}", input.display(), b.name, e.reason),
                    )?;
                    let points = sample_recorded(&b.shape, &sampling)
                        .with_context(|| format!("body `{}`", b.name))?;
                    body_points.insert(b.name.clone(), points);
                }
                let pose = Pose::from_parts(b.position.into(), Rotation::from_array(b.rotation));
                obstacles.extend(body_points[&b.name].iter().map(|p| {
                    let q = pose.transform_point(Vector::new(p.x, p.y, p.z));
                    Vector3::new(q.x, q.y, q.z)
                }));
            }
            obstacle_grid.build(&obstacles);
            let state = FluidState {
                positions: &positions,
                velocities: &velocities,
                densities: fluid.densities.as_deref(),
                rest_density: fluid_config.rest_density,
                grid: &grid,
                kernel: CubicSpline::new(h),
                particle_radius: r,
                particle_mass: fluid_config.rest_density * d * d * d,
                gravity: Vector3::from(fluid_config.gravity),
                domain: fluid_config.domain,
                walls: fluid_config.walls.then_some(fluid_config.domain),
                obstacles: ObstacleSet::new(&obstacle_grid, &obstacles, 0).map(|set| Obstacles {
                    sets: [Some(set), None],
                }),
            };
            let mut steps = Vec::new();
            if let Some(t0) = previous {
                let n = f.stats.steps.max(1);
                let dt = ((f.stats.time - t0) / n as f64) as f32;
                if dt > 0.0 {
                    system.compute_rates(&state).context("the recorded fluid")?;
                    for _ in 0..n {
                        steps.push(
                            system
                                .advance_with_rates(&state, dt)
                                .context("the recorded fluid")?,
                        );
                    }
                }
            }
            previous = Some(f.stats.time);
            f.stats.emitted = 0;
            f.stats.deleted = 0;
            f.stats.phase_ms.diffuse_generation = 0.0;
            f.stats.phase_ms.diffuse_advection = 0.0;
            f.stats.phase_ms.two_way_search = 0.0;
            add_diffuse_stats(&mut f.stats, &system, &steps);
            f.diffuse = Some(diffuse_frame(system.particles()));
            out.write_frame(&f)?;
            frames += 1;
        }
        if frames == 0 {
            bail!(
                "{} holds no frame to re-run the diffuse pass over",
                input.display()
            );
        }
        out.finish()?;
        Ok(frames)
    })();
    match result {
        Ok(frames) => {
            if let Err(e) = std::fs::rename(&tmp, output) {
                std::fs::remove_file(&tmp).ok();
                return Err(e).with_context(|| format!("cannot write {}", output.display()));
            }
            // What an earlier re-run killed outright left beside the output.
            sph_io::files::remove_stale_scratch(output, &[input]);
            let c = system.counts();
            say!(
                "{}: {frames} frames, diffuse re-run in {:.1} s; live at the end: spray {} foam {} \
                 bubble {}",
                output.display(),
                start.elapsed().as_secs_f64(),
                c.spray,
                c.foam,
                c.bubble
            );
            Ok(())
        }
        Err(e) => {
            std::fs::remove_file(&tmp).ok();
            Err(e)
        }
    }
}

/// The sides of a recorded shape's bounding box in its own frame.
fn extents(shape: &Shape) -> [f32; 3] {
    match shape {
        Shape::Cuboid { half_extents } => half_extents.map(|h| 2.0 * h),
        Shape::Ball { radius } => [2.0 * radius; 3],
        Shape::Cylinder {
            half_height,
            radius,
        }
        | Shape::Cone {
            half_height,
            radius,
        } => [2.0 * radius, 2.0 * half_height, 2.0 * radius],
        Shape::Capsule {
            half_height,
            radius,
        } => [2.0 * radius, 2.0 * (half_height + radius), 2.0 * radius],
        Shape::Mesh { vertices, .. } => {
            let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
            for v in vertices {
                for a in 0..3 {
                    lo[a] = lo[a].min(v[a]);
                    hi[a] = hi[a].max(v[a]);
                }
            }
            std::array::from_fn(|a| (hi[a] - lo[a]).max(0.0))
        }
    }
}
