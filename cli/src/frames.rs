//! Frames of a run for the recorder: the fluid and diffuse state with the statistics of the
//! steps that led to it.

use serde::{Deserialize, Serialize};
use sph_core::nalgebra::Vector3;
use sph_core::{StepInfo, World};
use sph_diffuse::{DiffuseParticles, DiffuseStepStats, DiffuseSystem, Kind};
use sph_io::{
    DiffuseCounts, DiffuseFrame, DiffuseKind, FluidFields, FluidFrame, Frame, FrameStats, PhaseMs,
    seconds_to_ns,
};
use std::time::Duration;

/// The steps of one frame (in a checkpoint, those of the frame under way when a run was
/// interrupted, so that the resumed run's frame counts all of its steps).
#[derive(Clone, Default, Serialize, Deserialize)]
pub struct FrameSteps {
    pub fluid: Vec<StepInfo>,
    pub diffuse: Vec<DiffuseStepStats>,
    /// Time of the rigid-body half of the steps.
    pub rigid: Duration,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub fn arrays(v: &[Vector3<f32>]) -> Vec<[f32; 3]> {
    v.iter().map(|x| [x.x, x.y, x.z]).collect()
}

/// The diffuse particles as recorded.
pub fn diffuse_frame(p: &DiffuseParticles) -> DiffuseFrame {
    DiffuseFrame {
        positions: arrays(p.positions()),
        velocities: arrays(p.velocities()),
        lifetimes: p.lifetimes().to_vec(),
        kinds: p
            .kinds()
            .iter()
            .map(|k| match k {
                Kind::Spray => DiffuseKind::Spray,
                Kind::Foam => DiffuseKind::Foam,
                Kind::Bubble => DiffuseKind::Bubble,
            })
            .collect(),
    }
}

/// Adds the diffuse steps' counts and times to a frame's statistics.
pub fn add_diffuse_stats(
    stats: &mut FrameStats,
    system: &DiffuseSystem,
    steps: &[DiffuseStepStats],
) {
    let c = system.counts();
    stats.diffuse = DiffuseCounts {
        spray: c.spray,
        foam: c.foam,
        bubble: c.bubble,
    };
    for s in steps {
        stats.emitted += s.emitted;
        stats.deleted += s.removed.expired + s.removed.left_domain + s.removed.hit_boundary;
        stats.phase_ms.diffuse_generation += ms(s.generation);
        stats.phase_ms.diffuse_advection += ms(s.advection);
        stats.phase_ms.two_way_search += s.two_way.map_or(0.0, ms);
    }
    stats.frame_ms = stats.phase_ms.total();
}

/// The frame the world (and the diffuse system) is at, with the fluid's positions and the
/// columns of `fields`: a frame is a copy handed to the recording thread, and copying the
/// columns it does not record cost a run 20 bytes a fluid particle at each frame.
pub fn frame_of(
    world: &World,
    steps: &FrameSteps,
    diffuse: Option<&DiffuseSystem>,
    domain: ([f32; 3], [f32; 3]),
    frame: u64,
    handoff: Duration,
    fields: FluidFields,
) -> Frame {
    let fluid = &steps.fluid;
    // `+ 0.0`: an empty sum is −0.0, which frame 0 (no steps) recorded.
    let total = |f: fn(&StepInfo) -> Duration| fluid.iter().map(|s| ms(f(s))).sum::<f64>() + 0.0;
    let dts = fluid.iter().map(|s| s.dt as f64);
    let n = fluid.len().max(1) as f64;
    let dt_min = if fluid.is_empty() {
        0.0
    } else {
        dts.clone().fold(f64::INFINITY, f64::min)
    };
    let mut stats = FrameStats {
        time: world.time(),
        frame,
        steps: fluid.len() as u64,
        dt_min,
        dt_mean: dts.clone().sum::<f64>() / n + 0.0,
        dt_max: dts.fold(0.0, f64::max),
        max_density_error: fluid
            .iter()
            .map(|s| s.max_density_error as f64)
            .fold(0.0, f64::max),
        projection_iterations: fluid.iter().map(|s| s.projection_iterations as u64).sum(),
        density_iterations: fluid.iter().map(|s| s.density_iterations as u64).sum(),
        viscosity_iterations: fluid.iter().map(|s| s.viscosity_iterations as u64).sum(),
        fluid_count: world.positions().len() as u64,
        phase_ms: PhaseMs {
            neighbours: total(|s| s.times.neighbours),
            density: total(|s| s.times.density),
            forces: total(|s| s.times.forces),
            integration: total(|s| s.times.integration),
            rigid_coupling: ms(steps.rigid),
            recording: ms(handoff),
            ..Default::default()
        },
        ..Default::default()
    };
    stats.frame_ms = stats.phase_ms.total();
    if let Some(d) = diffuse {
        add_diffuse_stats(&mut stats, d, &steps.diffuse);
    }
    Frame {
        time_ns: seconds_to_ns(world.time()),
        fluid: Some(FluidFrame {
            positions: arrays(world.positions()),
            // The velocities the particles moved with over the step that ended the frame
            // (`World::step_velocities`): what a renderer's motion blur and the offline
            // diffuse pass (eq. 23's `v_f(t+Δt)`) need. Under DFSPH they hold all of the
            // density solve's change, of which the solver's own velocities keep a share.
            velocities: fields.velocity.then(|| arrays(world.step_velocities())),
            densities: fields.density.then(|| world.densities().to_vec()),
            pressures: fields.pressure.then(|| world.pressures().collect()),
        }),
        diffuse: diffuse.map(|d| diffuse_frame(d.particles())),
        bodies: Vec::new(),
        domain: Some(domain),
        stats,
    }
}
