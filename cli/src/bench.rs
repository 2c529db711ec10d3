//! `sph bench`: the reference dam break for a fixed number of steps, timed phase by phase.

use crate::frames::{FrameSteps, frame_of};
use crate::presets::reference_dam_break_config as reference_dam_break;
use anyhow::Result;
use sph_core::{Config, PhaseTimes, Solver, World};
use sph_diffuse::{DiffuseConfig, DiffuseSystem, FluidState, Range};
use sph_io::{BackgroundRecorder, RecordOptions, Recorder, SceneMeta};
use std::time::{Duration, Instant};

/// The cost of recording at 30 frames per simulated second.
pub struct RecordingCost {
    pub frames: u64,
    pub wall_s_without: f64,
    pub wall_s_with: f64,
    pub bytes_per_fluid_point: f64,
    pub write_ms_per_frame: f64,
    /// Wall time the simulation thread spent building and handing over frames (s).
    pub handoff_s: f64,
    /// Wall time the recording thread spent encoding, compressing and writing (s).
    pub write_s: f64,
}

impl RecordingCost {
    /// The measured difference in wall time; on a shared machine it is as noisy as the
    /// machine.
    fn overhead_percent(&self) -> f64 {
        100.0 * (self.wall_s_with / self.wall_s_without - 1.0)
    }

    /// An upper bound on the cost that noise does not blur: all the time either thread spent
    /// on recording, as if none of it overlapped the simulation.
    fn bound_percent(&self) -> f64 {
        100.0 * (self.handoff_s + self.write_s) / self.wall_s_without
    }
}

/// What to time.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    pub particle_radius: f32,
    /// Steps to time, unless `duration` is given.
    pub steps: usize,
    /// Simulated seconds to time instead of a number of steps.
    pub duration: Option<f64>,
    pub solver: Solver,
    /// Also time the same steps while recording.
    pub record: bool,
    /// Also time the diffuse pass after the impact.
    pub diffuse: bool,
}

impl Options {
    /// The reference dam break with the chosen solver, refused (naming `--particle-radius`)
    /// when the radius makes no valid scene or one this machine's memory cannot hold.
    fn config(&self) -> Result<Config> {
        let flag = |e: crate::scene::SceneError| {
            anyhow::anyhow!("`--particle-radius` {}: {}", self.particle_radius, e.reason)
        };
        let mut config = reference_dam_break(self.particle_radius).map_err(flag)?;
        config.solver = self.solver;
        let n = World::planned_particles(&config).0 as usize;
        crate::sim::check_memory(&config, self.diffuse.then_some(n)).map_err(flag)?;
        Ok(config)
    }
}

/// What the benchmark measured.
pub struct Report {
    pub solver: Solver,
    /// Wall time of the timed steps (s).
    pub wall_s: f64,
    pub fluid_particles: usize,
    pub boundary_particles: usize,
    pub threads: usize,
    pub steps: usize,
    pub ms_per_step_median: f64,
    pub particle_steps_per_s: f64,
    pub dt_mean: f64,
    /// Mean conjugate-gradient updates per step of DFSPH's velocity projection and density
    /// solve (0 with WCSPH).
    pub iterations_mean: [f64; 2],
    pub simulated_s: f64,
    pub phase_ms: PhaseTimes,
    /// Peak resident memory over the fluid particle count.
    pub bytes_per_fluid_particle: Option<f64>,
    /// The same less the process's resident memory before the world was built (code,
    /// libraries, thread stacks): what the simulation itself takes per particle.
    pub simulation_bytes_per_fluid_particle: Option<f64>,
    pub recording: Option<RecordingCost>,
    pub diffuse: Option<DiffuseCost>,
}

/// The cost of the diffuse pass after the impact, against the fluid step and the two-way
/// cross search.
pub struct DiffuseCost {
    pub warmup_s: f64,
    pub diffuse_particles: f64,
    pub fluid_ms_per_step: f64,
    pub diffuse_ms_per_step: f64,
    pub generation_ms_per_step: f64,
    pub advection_ms_per_step: f64,
    pub two_way_ms_per_step: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// Runs the dam break past its impact on the far wall (t = 0.6 s) with emission raised until
/// there are as many diffuse as fluid particles, then times `steps` steps of each part with
/// the paper's emission rate.
fn diffuse_cost(opts: &Options, steps: usize) -> Result<DiffuseCost> {
    let mut world = World::new(opts.config()?)?;
    let n = world.positions().len();
    let config = DiffuseConfig {
        k_max: 2000.0,
        cap: n,
        // Above the reference dam break's scaled energy map (0.031–0.11 J/kg), so that the
        // nearly still fluid is left out and emission is the impact's.
        kinetic_energy: Range { min: 0.5, max: 3.0 },
        velocity_difference: Range {
            min: crate::presets::REFERENCE_VELOCITY_DIFFERENCE[0],
            max: crate::presets::REFERENCE_VELOCITY_DIFFERENCE[1],
        },
        lifetime: 10.0,
        time_two_way: true,
        ..Default::default()
    };
    let mut diffuse = DiffuseSystem::new(config)?;
    let start = Instant::now();
    while world.time() < 0.6 || diffuse.particles().len() < n * 9 / 10 {
        let dt = world.step()?.dt;
        diffuse.step(&FluidState::of_world(&world), dt)?;
        if world.time() > 2.0 {
            anyhow::bail!(
                "the diffuse count stayed at {} of {n} until t = 2 s",
                diffuse.particles().len()
            );
        }
    }
    let warmup_s = start.elapsed().as_secs_f64();
    // Emission at the paper's rate from here on (scene 2's k_max), the count held by the cap.
    diffuse.reconfigure(DiffuseConfig {
        k_max: DiffuseConfig::default().k_max,
        ..diffuse.config().clone()
    })?;
    let (mut fluid, mut one_way, mut two_way, mut live) = (Vec::new(), Vec::new(), Vec::new(), 0.0);
    let (mut generation, mut advection) = (Vec::new(), Vec::new());
    for _ in 0..steps {
        let t = Instant::now();
        let dt = world.step()?.dt;
        fluid.push(t.elapsed().as_secs_f64() * 1e3);
        let s = diffuse.step(&FluidState::of_world(&world), dt)?;
        one_way.push((s.generation + s.advection).as_secs_f64() * 1e3);
        generation.push(s.generation.as_secs_f64() * 1e3);
        advection.push(s.advection.as_secs_f64() * 1e3);
        two_way.push(s.two_way.unwrap_or_default().as_secs_f64() * 1e3);
        live += diffuse.particles().len() as f64;
    }
    Ok(DiffuseCost {
        warmup_s,
        diffuse_particles: live / steps as f64,
        fluid_ms_per_step: median(fluid),
        diffuse_ms_per_step: median(one_way),
        generation_ms_per_step: median(generation),
        advection_ms_per_step: median(advection),
        two_way_ms_per_step: median(two_way),
    })
}

/// The benchmark scene, cut into 30 frames/s so that runs with and without recording take
/// the same steps.
fn world(opts: &Options) -> Result<World> {
    let mut config = opts.config()?;
    config.frame_interval = Some(1.0 / 30.0);
    Ok(World::new(config)?)
}

/// Runs `steps` steps twice, the second time recording every frame on the recorder's thread.
fn recording_cost(opts: &Options, steps: usize, wall_without: f64) -> Result<RecordingCost> {
    let mut world = world(opts)?;
    let config = opts.config()?;
    let domain = (config.domain.min, config.domain.max);
    let path = std::env::temp_dir().join(format!("sph-bench-{}.mcap", std::process::id()));
    let scene = SceneMeta {
        name: "bench".into(),
        config: serde_json::to_string(&config)?,
        program_version: env!("CARGO_PKG_VERSION").into(),
    };
    let start = Instant::now();
    let options = RecordOptions::default();
    let fields = options.fields;
    let recorder = Recorder::create(&path, &scene, options)?;
    // Never read: its name is removed at once and the recorder writes on through its open
    // file, so the file is gone however the benchmark ends, killed included (it was left in
    // the temporary folder).
    std::fs::remove_file(&path)?;
    let mut recorder = BackgroundRecorder::spawn(recorder, 2);
    let mut handoff = Duration::ZERO;
    let mut handoff_total = Duration::ZERO;
    let mut since_frame = FrameSteps::default();
    recorder.send(frame_of(
        &world,
        &since_frame,
        None,
        domain,
        0,
        handoff,
        fields,
    ))?;
    for _ in 0..steps {
        let info = world.step()?;
        since_frame.fluid.push(info);
        if info.ends_frame {
            let t = Instant::now();
            let f = frame_of(
                &world,
                &since_frame,
                None,
                domain,
                world.frames(),
                handoff,
                fields,
            );
            recorder.send(f)?;
            handoff = t.elapsed();
            handoff_total += handoff;
            since_frame = FrameSteps::default();
        }
    }
    let summary = recorder.finish()?;
    let wall_s_with = start.elapsed().as_secs_f64();
    Ok(RecordingCost {
        frames: summary.frames,
        wall_s_without: wall_without,
        wall_s_with,
        bytes_per_fluid_point: summary.bytes_per_fluid_point(),
        write_ms_per_frame: summary.write_time.as_secs_f64() * 1e3 / summary.frames.max(1) as f64,
        handoff_s: handoff_total.as_secs_f64(),
        write_s: summary.write_time.as_secs_f64(),
    })
}

/// Times the reference dam break as `opts` says; with `record`, times the same steps again
/// while recording.
pub fn run(opts: &Options) -> Result<Report> {
    let before = rss_bytes("VmRSS:");
    let mut world = world(opts)?;
    let n = world.positions().len();
    let mut step_times = Vec::new();
    let mut phases = PhaseTimes::default();
    let mut dt_sum = 0.0;
    let mut iterations = [0u64; 2];
    let start = Instant::now();
    let more = |w: &World, done: usize| match opts.duration {
        Some(d) => w.time() < d - 1e-9,
        None => done < opts.steps,
    };
    while more(&world, step_times.len()) {
        let t = Instant::now();
        let info = world.step()?;
        step_times.push(t.elapsed());
        phases += info.times;
        dt_sum += info.dt as f64;
        iterations[0] += info.projection_iterations as u64;
        iterations[1] += info.density_iterations as u64;
    }
    let wall = start.elapsed();
    let steps = step_times.len();
    if steps == 0 {
        let d = opts.duration.unwrap_or(0.0);
        anyhow::bail!("`--duration` {d} s is shorter than one step: nothing was timed");
    }
    let peak = rss_bytes("VmHWM:");
    let bytes_per_fluid_particle = peak.map(|b| b as f64 / n as f64);
    let simulation_bytes_per_fluid_particle = peak
        .zip(before)
        .map(|(p, b)| p.saturating_sub(b) as f64 / n as f64);
    let recording = if opts.record {
        Some(recording_cost(opts, steps, wall.as_secs_f64())?)
    } else {
        None
    };
    let diffuse = if opts.diffuse {
        Some(diffuse_cost(opts, steps)?)
    } else {
        None
    };
    step_times.sort();
    let median = step_times.get(steps / 2).copied().unwrap_or_default();
    let per_step = |d: Duration| d.as_secs_f64() * 1e3 / steps.max(1) as f64;
    Ok(Report {
        solver: opts.solver,
        wall_s: wall.as_secs_f64(),
        fluid_particles: n,
        boundary_particles: world.boundary().len(),
        threads: rayon::current_num_threads(),
        steps,
        ms_per_step_median: median.as_secs_f64() * 1e3,
        particle_steps_per_s: (n * steps) as f64 / wall.as_secs_f64(),
        dt_mean: dt_sum / steps.max(1) as f64,
        iterations_mean: iterations.map(|i| i as f64 / steps.max(1) as f64),
        simulated_s: world.time(),
        phase_ms: PhaseTimes {
            neighbours: Duration::from_secs_f64(per_step(phases.neighbours) / 1e3),
            density: Duration::from_secs_f64(per_step(phases.density) / 1e3),
            forces: Duration::from_secs_f64(per_step(phases.forces) / 1e3),
            integration: Duration::from_secs_f64(per_step(phases.integration) / 1e3),
        },
        bytes_per_fluid_particle,
        simulation_bytes_per_fluid_particle,
        recording,
        diffuse,
    })
}

/// A resident-memory figure of this process from `/proc/self/status` (`VmHWM:` the peak,
/// `VmRSS:` now), in bytes.
fn rss_bytes(field: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

impl Report {
    /// The report as one JSON object.
    pub fn to_json(&self) -> serde_json::Value {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        serde_json::json!({
            "solver": solver_name(self.solver),
            "wall_s": self.wall_s,
            "fluid_particles": self.fluid_particles,
            "boundary_particles": self.boundary_particles,
            "threads": self.threads,
            "steps": self.steps,
            "ms_per_step_median": self.ms_per_step_median,
            "particle_steps_per_s": self.particle_steps_per_s,
            "dt_mean": self.dt_mean,
            "projection_iterations_mean": self.iterations_mean[0],
            "density_iterations_mean": self.iterations_mean[1],
            "simulated_s": self.simulated_s,
            "phase_ms": {
                "neighbours": ms(self.phase_ms.neighbours),
                "density": ms(self.phase_ms.density),
                "forces": ms(self.phase_ms.forces),
                "integration": ms(self.phase_ms.integration),
            },
            "bytes_per_fluid_particle": self.bytes_per_fluid_particle,
            "simulation_bytes_per_fluid_particle": self.simulation_bytes_per_fluid_particle,
            "diffuse_particles": self.diffuse.as_ref().map(|d| d.diffuse_particles),
            "diffuse_ms_per_step": self.diffuse.as_ref().map(|d| d.diffuse_ms_per_step),
            "two_way_ms_per_step": self.diffuse.as_ref().map(|d| d.two_way_ms_per_step),
            "diffuse_fluid_ms_per_step": self.diffuse.as_ref().map(|d| d.fluid_ms_per_step),
            "recording": self.recording.as_ref().map(|r| serde_json::json!({
                "frames": r.frames,
                "wall_s_without": r.wall_s_without,
                "wall_s_with": r.wall_s_with,
                "overhead_percent": r.overhead_percent(),
                "overhead_bound_percent": r.bound_percent(),
                "bytes_per_fluid_point": r.bytes_per_fluid_point,
                "write_ms_per_frame": r.write_ms_per_frame,
            })),
        })
    }

    /// The report as a table.
    pub fn print_table(&self) {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        let total = ms(self.phase_ms.total()).max(1e-12);
        say!(
            "reference dam break (4 × 3 × 1.5 m tank, {})",
            solver_name(self.solver).to_uppercase()
        );
        say!("  fluid particles        {:>12}", self.fluid_particles);
        say!("  boundary particles     {:>12}", self.boundary_particles);
        say!("  threads                {:>12}", self.threads);
        say!("  steps                  {:>12}", self.steps);
        say!("  ms per step (median)   {:>12.2}", self.ms_per_step_median);
        say!(
            "  particle-steps per s   {:>12.3e}",
            self.particle_steps_per_s
        );
        say!("  mean dt (s)            {:>12.3e}", self.dt_mean);
        if let Solver::Dfsph(_) = self.solver {
            say!(
                "  CG updates per step    {:>12}",
                format!(
                    "{:.1} + {:.1}",
                    self.iterations_mean[0], self.iterations_mean[1]
                )
            );
        }
        say!("  simulated time (s)     {:>12.4}", self.simulated_s);
        say!("  wall time (s)          {:>12.2}", self.wall_s);
        say!("  phase split (mean ms per step):");
        for (name, d) in [
            ("neighbours", self.phase_ms.neighbours),
            ("density", self.phase_ms.density),
            ("forces", self.phase_ms.forces),
            ("integration", self.phase_ms.integration),
        ] {
            say!(
                "    {name:<20} {:>8.2}  ({:>4.1}%)",
                ms(d),
                100.0 * ms(d) / total
            );
        }
        match (
            self.bytes_per_fluid_particle,
            self.simulation_bytes_per_fluid_particle,
        ) {
            (Some(b), Some(s)) => say!(
                "  peak bytes per fluid particle {b:>7.0}  ({s:.0} above the process's footprint \
                 before the world was built)"
            ),
            _ => say!("  peak bytes per fluid particle  unavailable (no /proc)"),
        }
        if let Some(d) = &self.diffuse {
            say!(
                "  diffuse pass after the impact ({:.0} s to get there):",
                d.warmup_s
            );
            say!("    live diffuse particles {:>9.0}", d.diffuse_particles);
            say!("    fluid step (median)    {:>9.2} ms", d.fluid_ms_per_step);
            say!(
                "    one-way diffuse pass   {:>9.2} ms  ({:.1}% of the fluid step)",
                d.diffuse_ms_per_step,
                100.0 * d.diffuse_ms_per_step / d.fluid_ms_per_step
            );
            say!(
                "      generation / advection {:.2} / {:.2} ms",
                d.generation_ms_per_step,
                d.advection_ms_per_step
            );
            say!(
                "    two-way cross search   {:>9.2} ms  ({:.1}× the one-way pass)",
                d.two_way_ms_per_step,
                d.two_way_ms_per_step / d.diffuse_ms_per_step
            );
        }
        if let Some(r) = &self.recording {
            say!("  recording at 30 frames/s ({} frames):", r.frames);
            say!(
                "    wall without / with    {:.2} s / {:.2} s",
                r.wall_s_without,
                r.wall_s_with
            );
            say!("    overhead, measured     {:>7.1}%", r.overhead_percent());
            say!(
                "    overhead, upper bound  {:>7.2}%  (all time spent recording, either thread)",
                r.bound_percent()
            );
            say!(
                "    bytes per fluid point  {:>7.2} per frame",
                r.bytes_per_fluid_point
            );
            say!(
                "    writer thread          {:>7.1} ms per frame",
                r.write_ms_per_frame
            );
        }
    }
}

/// The solver's name as scene files and flags spell it.
pub fn solver_name(solver: Solver) -> &'static str {
    match solver {
        Solver::Wcsph => "wcsph",
        Solver::Dfsph(_) => "dfsph",
    }
}
