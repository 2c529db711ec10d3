//! `sph run`: builds a scene (a preset or a TOML file), steps it frame by frame, records every
//! frame to MCAP, shows progress, writes checkpoints, and resumes from one.

use crate::DiffuseArgs;
use crate::checkpoint::{self, Checkpoint, Settings};
use crate::frames::FrameSteps;
use crate::scene::{Scene, SceneError, line_of};
use crate::sim::Simulation;
use anyhow::{Context, Result, anyhow, bail};
use indicatif::{ProgressBar, ProgressStyle};
use sph_io::{
    BackgroundRecorder, FluidFields, Frame, RecordError, RecordOptions, RecordSummary, Recorder,
    Recording, SceneMeta,
};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What to run: the command line.
pub struct RunOptions {
    /// A preset name or a scene file; `None` with `resume`.
    pub scene: Option<String>,
    pub resume: Option<PathBuf>,
    pub paper_resolution: bool,
    pub particle_radius: Option<f32>,
    pub duration: Option<f64>,
    pub fps: Option<f64>,
    pub solver: Option<String>,
    pub out: Option<PathBuf>,
    pub fields: Option<String>,
    pub ply: Option<PathBuf>,
    pub report: Option<PathBuf>,
    pub quiet: bool,
    /// Recorded frames between checkpoints; `None` for the default, 30.
    pub checkpoint_every: Option<u64>,
    pub checkpoint: Option<PathBuf>,
    pub diffuse: DiffuseArgs,
}

/// How a run ended.
pub enum Outcome {
    Finished,
    Interrupted,
}

/// Set by SIGINT and SIGTERM: the run stops at the next step, closes its recording and writes
/// a checkpoint. Installed once per process (`sph compare` runs several scenes).
pub(crate) fn stop_flag() -> Result<&'static AtomicBool> {
    static STOP: AtomicBool = AtomicBool::new(false);
    static INSTALLED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    INSTALLED
        .get_or_init(|| {
            ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst)).map_err(|e| e.to_string())
        })
        .clone()
        .map_err(|e| anyhow!("cannot install the Ctrl-C handler: {e}"))?;
    Ok(&STOP)
}

/// A command stopped by Ctrl-C or SIGTERM before it was done; `sph` exits with status 130
/// for it, as for an interrupted run.
#[derive(Debug)]
pub(crate) struct Interrupted(pub String);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted: {}", self.0)
    }
}

impl std::error::Error for Interrupted {}

/// Frames queued for the recording thread: a few frames' worth of memory at most.
const QUEUE_FRAMES: usize = 2;

/// A scene error with the file and line it points at.
fn located(origin: &str, text: Option<&str>, e: SceneError) -> anyhow::Error {
    match text.and_then(|t| line_of(t, &e.key)) {
        Some(line) => anyhow!("{origin}:{line}: `{}`: {}", e.key, e.reason),
        None => anyhow!("{origin}: `{}`: {}", e.key, e.reason),
    }
}

/// The scene keys the command line's flags set, with their flags: an error in one of them
/// names the flag, not the scene file's line.
fn overridden(opts: &RunOptions) -> Vec<(&'static str, &'static str)> {
    [
        (
            opts.particle_radius.is_some(),
            "simulation.particle_radius",
            "--particle-radius",
        ),
        (opts.duration.is_some(), "simulation.duration", "--duration"),
        (opts.solver.is_some(), "simulation.solver", "--solver"),
        (opts.fps.is_some(), "simulation.fps", "--fps"),
        (opts.out.is_some(), "output.path", "--out"),
        (opts.fields.is_some(), "output.fields", "--fields"),
        (
            opts.diffuse.diffuse_cap.is_some(),
            "diffuse.cap",
            "--diffuse-cap",
        ),
    ]
    .into_iter()
    .filter_map(|(given, key, flag)| given.then_some((key, flag)))
    .collect()
}

/// [`located`], unless the error is in a key a flag set: then it names the flag. A key a
/// flag set that the reason mentions is named as the flag too (`--fps 7` with a scene's
/// duration shorter than a frame was named `simulation.fps = 7`).
fn located_or_flag(
    origin: &str,
    text: Option<&str>,
    flags: &[(&str, &str)],
    mut e: SceneError,
) -> anyhow::Error {
    for (key, flag) in flags {
        if e.key != *key {
            e.reason = e.reason.replace(key, flag);
        }
    }
    match flags.iter().find(|(key, _)| e.key == *key) {
        Some((_, flag)) => anyhow!("`{flag}`: {}", e.reason),
        None => located(origin, text, e),
    }
}

/// The scene the options name, with the command line's overrides applied.
/// Creates `dir` and the folders above it that are missing; returns those it created, the
/// outermost first.
fn create_folder(dir: &Path) -> Result<Vec<PathBuf>> {
    let missing: Vec<PathBuf> = dir
        .ancestors()
        .take_while(|d| !d.as_os_str().is_empty() && !d.exists())
        .map(Path::to_path_buf)
        .collect();
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(missing.into_iter().rev().collect())
}

/// The bytes of the regular file `path`: a pipe or a device is refused rather than read
/// forever or until memory runs out.
pub fn read_regular(path: &Path) -> Result<Vec<u8>> {
    // Asked before opening: opening a pipe waits for a writer.
    let meta =
        std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
    if !meta.is_file() {
        bail!("cannot read {}: not a regular file", path.display());
    }
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

fn load_scene(opts: &RunOptions, target: &str) -> Result<(Scene, String, PathBuf, Option<String>)> {
    let is_file = target.ends_with(".toml") || Path::new(target).is_file();
    let (mut scene, name, base_dir, text) = if is_file {
        let path = Path::new(target);
        let text = String::from_utf8(read_regular(path)?)
            .map_err(|_| anyhow!("scene file {target} is not UTF-8 text"))?;
        let scene = Scene::parse(&text, target)?;
        if opts.paper_resolution {
            bail!(
                "--resolution paper applies to presets; set `simulation.particle_radius` in {target}"
            );
        }
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into());
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        (scene, stem, dir, Some(text))
    } else {
        let preset = crate::presets::find(target).ok_or_else(|| {
            anyhow!(
                "unknown scene `{target}`: not a file, and not a preset ({})",
                crate::presets::names()
            )
        })?;
        // A preset is built at the radius asked for, so that its cap on diffuse particles
        // scales with the particle count at `--particle-radius` as at the other sizes.
        let r = match (opts.particle_radius, opts.paper_resolution) {
            (Some(r), _) => r,
            (None, true) => preset.paper_radius,
            (None, false) => preset.default_radius,
        };
        (
            preset.scene(r),
            preset.name.to_string(),
            PathBuf::from("."),
            None,
        )
    };
    if let Some(r) = opts.particle_radius {
        scene.simulation.particle_radius = r;
    }
    if let Some(d) = opts.duration {
        scene.simulation.duration = d;
    }
    if let Some(s) = &opts.solver {
        scene.simulation.solver = s.clone();
    }
    if let Some(f) = opts.fps {
        scene.simulation.fps = f;
        scene.output.fps = None;
    }
    if let Some(o) = &opts.out {
        scene.output.path = Some(o.clone());
    }
    if let Some(f) = &opts.fields {
        scene.output.fields = Some(f.split(',').map(|s| s.trim().to_string()).collect());
    }
    opts.diffuse.apply_to(&mut scene)?;
    Ok((scene, name, base_dir, text))
}

/// Where a run starts: its settings, scene and simulation, and for a resumed run the frame it
/// recorded last and the part of the next frame already stepped.
struct Start {
    settings: Settings,
    resolved: crate::scene::Resolved,
    sim: Simulation,
    /// The last frame in the recording; `None` for a new run.
    recorded: Option<u64>,
    /// The steps already taken in the frame under way.
    steps: FrameSteps,
    /// The recording thread's hand-off time for the last recorded frame.
    handoff: Duration,
}

impl Start {
    /// A resumed run: the checkpoint at `path`, which holds everything but `--quiet`,
    /// `--threads` and `--report`.
    fn resumed(opts: &RunOptions, path: &Path) -> Result<Self> {
        if opts.particle_radius.is_some()
            || opts.duration.is_some()
            || opts.fps.is_some()
            || opts.solver.is_some()
            || opts.out.is_some()
            || opts.fields.is_some()
            || opts.paper_resolution
            || opts.diffuse.any()
            || opts.ply.is_some()
            || opts.checkpoint.is_some()
            || opts.checkpoint_every.is_some()
        {
            bail!(
                "--resume continues the run as it was set up: only --quiet, --threads and \
                 --report apply"
            );
        }
        let ckpt = checkpoint::read(path)?;
        let scene = Scene::parse(&ckpt.settings.scene_toml, "checkpoint")?;
        let resolved = scene
            .resolve(&ckpt.settings.default_name, &ckpt.settings.base_dir)
            .map_err(|e| located("checkpoint", None, e))?;
        let domain = (resolved.fluid.domain.min, resolved.fluid.domain.max);
        let sim = Simulation::from_state(ckpt.sim, domain)
            .with_context(|| format!("cannot restore {}", path.display()))?;
        Ok(Self {
            settings: ckpt.settings,
            resolved,
            sim,
            recorded: Some(ckpt.recorded),
            steps: ckpt.partial,
            handoff: ckpt.handoff,
        })
    }

    /// A new run of the preset or scene file `target`, with the command line's overrides.
    fn fresh(opts: &RunOptions, target: &str) -> Result<Self> {
        let (scene, default_name, base_dir, text) = load_scene(opts, target)?;
        let origin = if text.is_some() { target } else { "preset" };
        let flags = overridden(opts);
        let resolved = scene
            .resolve(&default_name, &base_dir)
            .map_err(|e| located_or_flag(origin, text.as_deref(), &flags, e))?;
        let sim = Simulation::build(&resolved)
            .map_err(|e| located_or_flag(origin, text.as_deref(), &flags, e))?;
        let checkpoint = opts
            .checkpoint
            .clone()
            .unwrap_or_else(|| resolved.out.with_extension("ckpt"));
        let checkpoint =
            sph_io::files::through_links(&checkpoint).map_err(|e| anyhow!("--checkpoint: {e}"))?;
        let settings = Settings {
            scene_toml: scene.to_toml(),
            default_name,
            base_dir,
            fields: fields_list(resolved.fields),
            ply: opts.ply.clone(),
            checkpoint_every: opts.checkpoint_every.unwrap_or(30),
            checkpoint,
        };
        Ok(Self {
            settings,
            resolved,
            sim,
            recorded: None,
            steps: FrameSteps::default(),
            handoff: Duration::ZERO,
        })
    }
}

pub fn run(mut opts: RunOptions) -> Result<Outcome> {
    // Files reached through symbolic links are written where the links point (as `--out`).
    if let Some(report) = &opts.report {
        opts.report =
            Some(sph_io::files::through_links(report).map_err(|e| anyhow!("--report: {e}"))?);
    }
    // Everything the user gave is checked, and the scene built, before any file is touched.
    // A resumed run also continues the frame under way: its steps so far and the previous
    // frame's hand-off time.
    let start = match (&opts.resume, &opts.scene) {
        (Some(_), Some(_)) => bail!("--resume continues a checkpoint's own scene: give no scene"),
        (None, None) => bail!("give a scene (a preset or a .toml file) or --resume CHECKPOINT"),
        (Some(path), None) => Start::resumed(&opts, path)?,
        (None, Some(target)) => Start::fresh(&opts, target)?,
    };
    let Start {
        settings,
        resolved,
        mut sim,
        recorded,
        steps: partial_steps,
        handoff: resumed_handoff,
    } = start;
    // A recording reached through a symbolic link is written where the link points; the
    // link stays.
    let out = sph_io::files::through_links(&resolved.out).map_err(|e| anyhow!("--out: {e}"))?;
    let frames = ((resolved.duration * resolved.fluid.frame_interval.map_or(30.0, |i| 1.0 / i))
        / resolved.record_every as f64)
        .round()
        .max(1.0) as u64;
    // The folders the outputs need are made for the checks, and taken away again if the
    // run is refused.
    let mut made = Vec::new();
    let folders = out.parent().filter(|d| !d.as_os_str().is_empty());
    let named = folders
        .map(|d| ("--out", d))
        .into_iter()
        .chain(settings.ply.as_deref().map(|d| ("--ply", d)));
    for (flag, dir) in named {
        match create_folder(dir) {
            Ok(new) => made.extend(new),
            Err(e) => {
                for dir in made.iter().rev() {
                    std::fs::remove_dir(dir).ok();
                }
                return Err(e.context(flag));
            }
        }
    }
    if let Err(e) = check_outputs(&opts, &settings, &out) {
        for dir in made.iter().rev() {
            std::fs::remove_dir(dir).ok();
        }
        return Err(e);
    }
    let stop = stop_flag()?;
    let meta = SceneMeta {
        name: resolved.name.clone(),
        config: settings.scene_toml.clone(),
        program_version: env!("CARGO_PKG_VERSION").to_string(),
    };
    let record_options = RecordOptions {
        fields: resolved.fields,
        ..Default::default()
    };
    // Every run writes beside the recording and renames its file over it when it ends, so
    // the file at `out` stays whole whatever happens to this run, and a run that fails before
    // it has simulated a frame leaves it as it was.
    let partial = partial_path(&out);
    // The report lists every frame of the recording, those a resumed run copies included.
    let mut report = Vec::new();
    let (recorder, first_frame) = match recorded {
        None => (Recorder::create(&partial, &meta, record_options)?, 0),
        Some(k) => (
            resume_recording(&out, &partial, k, &meta, record_options, &mut report)?,
            k + 1,
        ),
    };
    let mut recorder = BackgroundRecorder::spawn(recorder, QUEUE_FRAMES);
    let interactive = !opts.quiet && std::io::stderr().is_terminal();
    if !opts.quiet {
        let bodies = sim.coupling.bodies().len();
        let config = sim.fluid.config();
        let (nu, nu_b) = (
            config.kinematic_viscosity,
            config.boundary_kinematic_viscosity,
        );
        // The viscous bound on the step, when it binds before `dt_max`.
        let explicit = config.solver == sph_core::Solver::Wcsph;
        let viscosity = match config.viscous_step_bound() {
            Some(bound) if bound < config.dt_max && explicit => {
                format!(", ν = {nu}, ν_b = {nu_b} m²/s (steps ≤ {bound:.2e} s)")
            }
            Some(_) => format!(", ν = {nu}, ν_b = {nu_b} m²/s"),
            None => String::new(),
        };
        say!(
            "{}: {} fluid, {} boundary particles, {bodies} bodies, c = {:.1} m/s{viscosity}, \
             {frames} frames at {:.4} s → {}",
            resolved.name,
            sim.fluid.positions().len(),
            sim.fluid.boundary().len(),
            sim.fluid.speed_of_sound(),
            resolved.record_every as f64 * sim.fluid.config().frame_interval.unwrap_or(0.0),
            out.display()
        );
        let thin = thin_bodies(&sim);
        if !thin.is_empty() {
            let list: Vec<String> = thin
                .iter()
                .map(|(name, across)| format!("`{name}` {across:.1}"))
                .collect();
            say!(
                "note: bodies under {THIN_BODY} particle spacings across at their thinnest \
                 ({}): their buoyancy is resolved only roughly (README, Coupling Rapier \
                 bodies); a finer --particle-radius resolves it",
                list.join(", ")
            );
        }
    }
    let bar = if interactive {
        let bar = ProgressBar::new(frames);
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] frame {pos}/{len}  {msg}  ETA {eta}",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar.set_position(first_frame.saturating_sub(1));
        bar
    } else {
        ProgressBar::hidden()
    };
    let start = Instant::now();
    let mut outcome = Outcome::Finished;
    let mut last = first_frame.saturating_sub(1);
    let mut steps_done = 0u64;
    let mut steps = partial_steps;
    let mut handoff = resumed_handoff;
    // A finished run deletes only a checkpoint it wrote or resumed from.
    let mut wrote_checkpoint = opts
        .resume
        .as_ref()
        .is_some_and(|p| sph_io::files::same_file(p, &settings.checkpoint));
    let looped = (|| -> Result<()> {
        if first_frame == 0 {
            let f = sim.frame(&FrameSteps::default(), 0, handoff, resolved.fields);
            report.push(report_entry(&f));
            write_ply(&settings.ply, &f, 0, resolved.fields)?;
            handoff = recorder.send(f)?;
        }
        'frames: for frame in first_frame.max(1)..=frames {
            // Counted in the fluid's own frames, so a run resumed mid-frame ends where this
            // one would have.
            while sim.fluid.frames() < frame * resolved.record_every {
                if stop.load(Ordering::SeqCst) {
                    outcome = Outcome::Interrupted;
                    break 'frames;
                }
                sim.step(&mut steps)
                    .with_context(|| format!("simulation failed in frame {frame}"))?;
                steps_done += 1;
            }
            let t = Instant::now();
            let f = sim.frame(&std::mem::take(&mut steps), frame, handoff, resolved.fields);
            report.push(report_entry(&f));
            write_ply(&settings.ply, &f, frame, resolved.fields)?;
            let d = f.stats.diffuse;
            recorder.send(f)?;
            handoff = t.elapsed();
            last = frame;
            let elapsed = start.elapsed().as_secs_f64();
            bar.set_position(frame);
            bar.set_message(format!(
                "t {:.3} s  {:.0} steps/s  fluid {}  diffuse {}",
                sim.fluid.time(),
                steps_done as f64 / elapsed.max(1e-9),
                sim.fluid.positions().len(),
                d.spray + d.foam + d.bubble
            ));
            if !opts.quiet && !interactive && (frame % (frames / 10).max(1) == 0 || frame == frames)
            {
                eprintln!(
                    "frame {frame}/{frames}  t = {:.3} s  {:.1} s elapsed  diffuse {}/{}/{}",
                    sim.fluid.time(),
                    elapsed,
                    d.spray,
                    d.foam,
                    d.bubble
                );
            }
            if settings.checkpoint_every > 0
                && frame % settings.checkpoint_every == 0
                && frame < frames
            {
                recorder.sync()?;
                save_checkpoint(&settings, &sim, frame, &FrameSteps::default(), handoff)?;
                wrote_checkpoint = true;
            }
        }
        Ok(())
    })();
    if let Err(e) = looped {
        bar.finish_and_clear();
        // The recording is closed either way, with every frame sent before the error. If the
        // writer had stopped, its own error is the cause, and its file stays where it is.
        let closed = recorder.finish();
        let stopped = matches!(e.downcast_ref(), Some(RecordError::Stopped));
        return Err(match closed {
            Err(cause) if stopped => anyhow::Error::new(cause).context(format!(
                "the recording failed: the frames written before it are in {} (`sph repair` \
                 recovers them) and {} is left as it was",
                partial.display(),
                out.display()
            )),
            Err(cause) => e.context(format!(
                "the recording failed too ({cause}): the frames written before it are in {} and \
                 {} is left as it was",
                partial.display(),
                out.display()
            )),
            // Frames this run simulated replace the recording; frame 0 alone, or the frames
            // a resumed run copied, do not.
            Ok(_) if last >= first_frame.max(1) => match std::fs::rename(&partial, &out) {
                Ok(()) => e.context(format!(
                    "{} holds the frames recorded before the error",
                    out.display()
                )),
                Err(cause) => e.context(format!(
                    "{} holds the frames recorded before the error (it cannot be moved to \
                     {}: {cause})",
                    partial.display(),
                    out.display()
                )),
            },
            Ok(_) => {
                std::fs::remove_file(&partial).ok();
                let was = if out.exists() {
                    "is left as it was"
                } else {
                    "was not written"
                };
                e.context(format!(
                    "the run failed before its first frame: {} {was}",
                    out.display()
                ))
            }
        });
    }
    bar.finish_and_clear();
    let summary = recorder.finish().context("the recording failed")?;
    // Stopped before a frame of its own, a run leaves the recording at `out` as it was; what
    // it recorded (the frames it copied, or frame 0) stays in `partial` for the resume.
    let replaces = last >= first_frame.max(1);
    let written = if replaces {
        std::fs::rename(&partial, &out)
            .with_context(|| format!("cannot move {} to {}", partial.display(), out.display()))?;
        &out
    } else {
        &partial
    };
    let wall = start.elapsed().as_secs_f64();
    if !opts.quiet {
        print_summary(&sim, written, &summary, wall, steps_done, resolved.fields);
    }
    // The checkpoint first: a report that cannot be written must not cost the run its resume.
    if let Outcome::Interrupted = outcome {
        // The state is mid-frame: the resumed run finishes that frame.
        save_checkpoint(&settings, &sim, last, &steps, handoff)?;
    }
    if let Some(path) = &opts.report {
        write_report(path, written, &summary, &report)?;
    }
    match outcome {
        Outcome::Interrupted if !replaces => {
            let was = if out.exists() {
                "is left as it was"
            } else {
                "is not written yet"
            };
            eprintln!(
                "interrupted at t = {:.4} s, before this run's first frame: {} {was}; `sph run \
                 --resume {}` continues",
                sim.fluid.time(),
                out.display(),
                settings.checkpoint.display()
            );
        }
        Outcome::Interrupted => {
            eprintln!(
                "interrupted at t = {:.4} s: {} frames recorded, {} is complete; \
                 `sph run --resume {}` continues",
                sim.fluid.time(),
                summary.frames,
                out.display(),
                settings.checkpoint.display()
            );
        }
        Outcome::Finished => {
            // The checkpoints this run wrote, or the one it resumed from, are stale now.
            if wrote_checkpoint && settings.checkpoint.exists() {
                std::fs::remove_file(&settings.checkpoint).ok();
            }
        }
    }
    Ok(outcome)
}

/// Particle spacings across a floating body below which the fluid's pressure does not
/// resolve its displaced volume. **\[choice\]** 6: a horizontal cylinder of density 800
/// (lying in a pool, its rotation held; DFSPH) floated 0.872 submerged at 4 spacings across,
/// 0.820 at 8 and 0.814 at 16, against 0.8 (2026-12-17); 6 lies where its error, by those
/// figures, passes the 0.04 of the volume that `tests/tests/buoyancy.rs` allows.
const THIN_BODY: f32 = 6.0;

/// The movable bodies thinner than [`THIN_BODY`] spacings, with that width in spacings: each
/// collider's smallest extent along its principal axes of inertia (so that a slab tilted in
/// its own coordinates reads as thin as it is), the body's largest. A hollow or concave shape
/// (a bowl, a hull) reads as thick as its whole, not as its walls.
fn thin_bodies(sim: &Simulation) -> Vec<(String, f32)> {
    let d = 2.0 * sim.fluid.config().particle_radius;
    let physics = sim.coupling.physics();
    sim.coupling
        .bodies()
        .iter()
        .filter(|b| b.is_movable())
        .filter_map(|b| {
            let across = physics.bodies[b.handle()]
                .colliders()
                .iter()
                .map(|&c| {
                    let shape = physics.colliders[c].shape();
                    let mass = shape.mass_properties(1.0);
                    let axes = rapier3d::math::Pose::from_parts(
                        mass.local_com,
                        mass.principal_inertia_local_frame,
                    );
                    let e = shape.compute_aabb(&axes.inverse()).extents();
                    e.x.min(e.y).min(e.z)
                })
                .fold(0.0_f32, f32::max)
                / d;
            (across < THIN_BODY).then(|| (b.name().to_string(), across))
        })
        .collect()
}

fn save_checkpoint(
    settings: &Settings,
    sim: &Simulation,
    recorded: u64,
    partial: &FrameSteps,
    handoff: Duration,
) -> Result<()> {
    checkpoint::write(
        &settings.checkpoint,
        &Checkpoint {
            program_version: env!("CARGO_PKG_VERSION").to_string(),
            settings: settings.clone(),
            recorded,
            partial: partial.clone(),
            handoff,
            sim: sim.state(),
        },
    )
}

/// Checks, before anything is written, that the run's outputs are distinct files and that
/// none would replace a file of another kind: the recording, the checkpoint, the report and
/// the scene file (or the checkpoint resumed from).
fn check_outputs(opts: &RunOptions, settings: &Settings, out: &Path) -> Result<()> {
    use sph_io::files::{check_recording_replaceable, same_file};
    let input = opts.resume.clone().or_else(|| {
        opts.scene
            .as_ref()
            .map(PathBuf::from)
            .filter(|p| p.is_file())
    });
    let partial = partial_path(out);
    let mut named: Vec<(&str, &Path)> = vec![
        ("--out (or the scene's output.path)", out),
        ("the recording's scratch file", &partial),
        ("--checkpoint", &settings.checkpoint),
    ];
    if let Some(report) = &opts.report {
        named.push(("--report", report));
    }
    for (k, (flag, path)) in named.iter().enumerate() {
        if let Some(input) = &input
            && same_file(path, input)
            && !(opts.resume.is_some() && *flag == "--checkpoint")
        {
            bail!("{flag} {} is the input of the run", path.display());
        }
        for (other, path2) in &named[..k] {
            if same_file(path, path2) {
                bail!("{flag} and {other} are the same file, {}", path.display());
            }
        }
    }
    if let Some(dir) = &settings.ply {
        check_ply_folder(dir, &named)?;
    }
    check_recording_replaceable(out).map_err(|e| anyhow!("--out: {e}"))?;
    check_recording_replaceable(&partial)
        .map_err(|e| anyhow!("the recording's scratch file: {e}"))?;
    checkpoint::check_writable(&settings.checkpoint).map_err(|e| anyhow!("--checkpoint: {e}"))?;
    if let Some(report) = &opts.report {
        let ours = |o: &serde_json::Map<_, _>| o.contains_key("frames") && o.contains_key("bytes");
        sph_io::files::check_json_replaceable(report, ours, "a JSON report of sph run")
            .map_err(|e| anyhow!("--report: {e}"))?;
    }
    Ok(())
}

/// Whether `name` is one the run writes into `--ply`: `frame_NNNNN.ply`, `diffuse_NNNNN.ply`,
/// or either's scratch file (`….ply.partial`).
fn is_ply_frame_name(name: &str) -> bool {
    let stem = name
        .strip_suffix(".ply")
        .or_else(|| name.strip_suffix(".ply.partial"));
    stem.and_then(|s| {
        s.strip_prefix("frame_")
            .or_else(|| s.strip_prefix("diffuse_"))
    })
    .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// Refuses a `--ply` folder where the run's frame files would overwrite another of its
/// outputs (`named`) or a file that is not a PLY point cloud under one of their names: the
/// run ran to its end and then lost its recording to the name clash, or wrote a frame over
/// the report.
fn check_ply_folder(dir: &Path, named: &[(&str, &Path)]) -> Result<()> {
    let same_dir = |p: &Path| {
        let p = if p.as_os_str().is_empty() {
            Path::new(".")
        } else {
            p
        };
        matches!((p.canonicalize(), dir.canonicalize()), (Ok(a), Ok(b)) if a == b)
    };
    for (flag, path) in named {
        if path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(is_ply_frame_name)
            && path.parent().is_some_and(same_dir)
        {
            bail!(
                "{flag} {} is one of the frame files --ply writes into {}",
                path.display(),
                dir.display()
            );
        }
    }
    let entries = std::fs::read_dir(dir).map_err(|e| anyhow!("--ply {}: {e}", dir.display()))?;
    for entry in entries.flatten() {
        let path = entry.path();
        if entry.file_name().to_str().is_some_and(is_ply_frame_name) {
            sph_io::files::check_replaceable(&path, b"ply\n", "a PLY point cloud")
                .map_err(|e| anyhow!("--ply: {e}"))?;
        }
    }
    Ok(())
}

fn partial_path(out: &Path) -> PathBuf {
    sph_io::files::beside(out, ".partial")
}

/// Intact frames of a recording of the run `meta` describes, up to the first without fluid
/// (0 if it cannot be opened or records another scene).
fn frames_of_run(path: &Path, meta: &SceneMeta) -> u64 {
    match Recording::open(path) {
        Ok(r) if r.scene().is_some_and(|s| s.config == meta.config) => r
            .frames()
            .take_while(|f| f.as_ref().is_ok_and(|f| f.fluid.is_some()))
            .count() as u64,
        _ => 0,
    }
}

/// A recorder for a resumed run: frames `0..=k` copied from the recording (or from the
/// partial file a killed run left, if that holds more of this run's frames), ready for frame
/// `k + 1`; the copied frames' entries are added to `report`.
fn resume_recording(
    out: &Path,
    partial: &Path,
    k: u64,
    meta: &SceneMeta,
    options: RecordOptions,
    report: &mut Vec<serde_json::Value>,
) -> Result<Recorder> {
    if partial.exists() {
        // The frames of a run killed before it ended, or an older scratch file (a recording:
        // `check_outputs` refused anything else). Another scene's frames are not this run's
        // to delete.
        let ours = frames_of_run(partial, meta);
        let foreign = Recording::open(partial).is_ok_and(|r| {
            r.scene().is_some_and(|s| s.config != meta.config)
                && r.frames().next().is_some_and(|f| f.is_ok())
        });
        if ours == 0 && foreign {
            bail!(
                "{} holds the frames of another scene's run: move it away to resume this one",
                partial.display()
            );
        }
        if ours > frames_of_run(out, meta) {
            sph_io::repair(partial, out)
                .with_context(|| format!("cannot recover {}", partial.display()))?;
        }
        std::fs::remove_file(partial).ok();
    }
    let source = Recording::open(out)
        .with_context(|| format!("cannot continue the recording {}", out.display()))?;
    match source.scene() {
        None => bail!(
            "{} holds no readable scene record (damaged or cut short before it): it is left \
             as it is",
            out.display()
        ),
        Some(s) if s.config != meta.config => bail!(
            "{} is not the recording of the checkpoint's run (its scene differs): it is left \
             as it is",
            out.display()
        ),
        Some(_) => {}
    }
    let mut recorder = Recorder::create(partial, meta, options)?;
    let mut copied = 0;
    // Frames without fluid (a recording filtered by channel) cannot be continued.
    for frame in source.frames().take((k + 1) as usize) {
        match frame {
            Ok(f) if f.fluid.is_some() => {
                recorder.write_frame(&f)?;
                report.push(report_entry(&f));
                copied += 1;
            }
            _ => break,
        }
    }
    if copied < k + 1 {
        drop(recorder);
        std::fs::remove_file(partial).ok();
        bail!(
            "{} holds {copied} intact frames with fluid but the checkpoint is at frame {k}: it \
             cannot be continued",
            out.display()
        );
    }
    Ok(recorder)
}

fn fields_list(f: FluidFields) -> String {
    let mut v = vec!["position"];
    if f.velocity {
        v.push("velocity");
    }
    if f.density {
        v.push("density");
    }
    if f.pressure {
        v.push("pressure");
    }
    v.join(",")
}

fn report_entry(f: &Frame) -> serde_json::Value {
    let first_point = f.fluid.as_ref().and_then(|fluid| fluid.positions.first());
    serde_json::json!({
        "frame": f.stats.frame,
        "time_ns": f.time_ns,
        "fluid_count": f.stats.fluid_count,
        "diffuse": {
            "spray": f.stats.diffuse.spray,
            "foam": f.stats.diffuse.foam,
            "bubble": f.stats.diffuse.bubble,
        },
        "first_point": first_point,
        "bodies": f.bodies.iter().map(|b| &b.name).collect::<Vec<_>>(),
    })
}

fn write_report(
    path: &Path,
    out: &Path,
    summary: &RecordSummary,
    frames: &[serde_json::Value],
) -> Result<()> {
    let json = serde_json::json!({
        "recording": out,
        "frames_recorded": summary.frames,
        "bytes": summary.bytes,
        "bytes_per_fluid_point": summary.bytes_per_fluid_point(),
        "frames": frames,
    });
    // Under a scratch name, then renamed: a full disk leaves the last report whole.
    sph_io::files::write_replacing(path, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Writes frame `frame` as PLY point clouds into `dir`: the fluid's recorded `fields`
/// (`frame_NNNNN.ply`) and, when there is a diffuse pass, the diffuse particles
/// (`diffuse_NNNNN.ply`: `x y z vx vy vz lifetime kind`, `kind` 0 spray, 1 foam, 2 bubble).
fn write_ply(dir: &Option<PathBuf>, f: &Frame, frame: u64, fields: FluidFields) -> Result<()> {
    let Some(dir) = dir else { return Ok(()) };
    let write = |name: String, columns: &[(&str, Vec<f32>)]| {
        let fields: Vec<sph_io::ply::Field> = columns
            .iter()
            .map(|(name, values)| sph_io::ply::Field { name, values })
            .collect();
        let path = dir.join(name);
        sph_io::ply::write_points(&path, &fields)
            .with_context(|| format!("cannot write {}", path.display()))
    };
    let col = |k: usize, v: &[[f32; 3]]| v.iter().map(|p| p[k]).collect::<Vec<f32>>();
    let fluid = f.fluid.as_ref().expect("every frame has fluid");
    let mut columns: Vec<(&str, Vec<f32>)> = vec![
        ("x", col(0, &fluid.positions)),
        ("y", col(1, &fluid.positions)),
        ("z", col(2, &fluid.positions)),
    ];
    if let Some(v) = fluid.velocities.as_ref().filter(|_| fields.velocity) {
        columns.extend([("vx", col(0, v)), ("vy", col(1, v)), ("vz", col(2, v))]);
    }
    if let Some(d) = fluid.densities.as_ref().filter(|_| fields.density) {
        columns.push(("density", d.clone()));
    }
    if let Some(p) = fluid.pressures.as_ref().filter(|_| fields.pressure) {
        columns.push(("pressure", p.clone()));
    }
    write(format!("frame_{frame:05}.ply"), &columns)?;
    if let Some(d) = &f.diffuse {
        let columns = [
            ("x", col(0, &d.positions)),
            ("y", col(1, &d.positions)),
            ("z", col(2, &d.positions)),
            ("vx", col(0, &d.velocities)),
            ("vy", col(1, &d.velocities)),
            ("vz", col(2, &d.velocities)),
            ("lifetime", d.lifetimes.clone()),
            ("kind", d.kinds.iter().map(|&k| k as u8 as f32).collect()),
        ];
        write(format!("diffuse_{frame:05}.ply"), &columns)?;
    }
    Ok(())
}

fn print_summary(
    sim: &Simulation,
    out: &Path,
    s: &RecordSummary,
    wall: f64,
    steps: u64,
    fields: FluidFields,
) {
    let frames = s.frames.saturating_sub(1).max(1);
    let diffuse = sim.diffuse.as_ref().map(|d| d.counts());
    say!(
        "done: {steps} steps in {wall:.1} s wall, {:.2} s per frame; {} fluid particles, {} \
         diffuse (spray/foam/bubble {}), {} bodies",
        wall / frames as f64,
        sim.fluid.positions().len(),
        diffuse.map_or(0, |c| c.spray + c.foam + c.bubble),
        diffuse.map_or("-".into(), |c| format!(
            "{}/{}/{}",
            c.spray, c.foam, c.bubble
        )),
        sim.coupling.bodies().len(),
    );
    say!(
        "recording: {} frames, {:.1} MB, {:.2} bytes per fluid point per frame ({} before \
         compression), {:.1} ms writing per frame on its own thread → {}",
        s.frames,
        s.bytes as f64 / 1e6,
        s.bytes_per_fluid_point(),
        fields.bytes_per_point(),
        s.write_time.as_secs_f64() * 1e3 / s.frames.max(1) as f64,
        out.display()
    );
}
