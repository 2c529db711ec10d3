//! `sph`: runs scenes to MCAP recordings, inspects and repairs recordings, and benchmarks.

/// `println!` that does not panic when standard output cannot be written: the command goes
/// on to finish its work, and where the output was lost for another reason than a reader
/// that went away (`sph run … | head`), such as a full disk, `main` reports it and fails.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout(), $($t)*) {
            $crate::stdout_failed(e);
        }
    }};
}

/// The first error writing standard output other than a broken pipe.
static STDOUT_ERROR: std::sync::Mutex<Option<std::io::Error>> = std::sync::Mutex::new(None);

/// Keeps `e` for `main` to report, unless the reader went away or an error is kept already.
fn stdout_failed(e: std::io::Error) {
    if e.kind() != std::io::ErrorKind::BrokenPipe {
        let mut kept = STDOUT_ERROR.lock().unwrap_or_else(|p| p.into_inner());
        kept.get_or_insert(e);
    }
}

mod bench;
mod checkpoint;
mod frames;
mod inspect;
mod offline;
mod plot;
mod presets;
mod run;
mod scene;
mod sim;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "sph",
    version,
    about = "Large-scale diffuse fluids on an SPH fluid"
)]
struct Cli {
    /// Worker threads (default: one per core).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

// Parsed once per process: the size of the largest variant costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Run a scene — a preset or a TOML scene file — and record every frame to MCAP
    /// (Foxglove plays it as it is).
    Run {
        /// A preset (`sph scene` lists them) or a scene file (`.toml`).
        scene: Option<String>,
        /// Continue the run a checkpoint was written from (give no scene).
        #[arg(long, value_name = "CHECKPOINT")]
        resume: Option<PathBuf>,
        /// Particle size of a preset: `default` (a few minutes on 2 cores) or `paper`.
        #[arg(long, default_value = "default")]
        resolution: String,
        /// Fluid particle radius in metres (overrides the scene).
        #[arg(long)]
        particle_radius: Option<f32>,
        /// Simulated seconds (overrides the scene).
        #[arg(long)]
        duration: Option<f64>,
        /// Frames per simulated second (overrides the scene).
        #[arg(long)]
        fps: Option<f64>,
        /// Pressure solver, `wcsph` (the paper's) or `dfsph` (overrides the scene).
        #[arg(long)]
        solver: Option<String>,
        /// The recording (default: the scene's `output.path`, else `out/<scene>.mcap`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Fluid fields to record: any of `position,velocity,density,pressure`.
        #[arg(long)]
        fields: Option<String>,
        /// Also write each frame as a binary PLY point cloud into this folder.
        #[arg(long)]
        ply: Option<PathBuf>,
        /// Write a JSON report of the run (per-frame counts and first points) here.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Print nothing but errors (no progress bar, no summary).
        #[arg(long)]
        quiet: bool,
        /// Write a checkpoint every N recorded frames (default 30; 0: only when interrupted).
        #[arg(long)]
        checkpoint_every: Option<u64>,
        /// The checkpoint file (default: the recording's path with `.ckpt`).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        #[command(flatten)]
        diffuse: DiffuseArgs,
    },
    /// Print a preset as a TOML scene file to start from; with no preset, list them.
    Scene {
        /// The preset.
        preset: Option<String>,
        /// Particle size: `default` or `paper`.
        #[arg(long, default_value = "default")]
        resolution: String,
    },
    /// Re-run the diffuse pass over a recorded fluid, without re-simulating it, and write a
    /// new recording with the new `/diffuse` channel.
    Diffuse {
        /// A recording with fluid positions and velocities.
        input: PathBuf,
        /// The new recording.
        #[arg(long, short)]
        output: PathBuf,
        #[command(flatten)]
        diffuse: DiffuseArgs,
    },
    /// Plot the paper's evaluation figures from recordings' `/stats` (PNG and SVG): live
    /// diffuse particles by kind (Figure 14), time per frame with and without the diffuse
    /// pass (Figure 16), time by phase; with several recordings, their diffuse counts
    /// compared (Figure 10).
    Plot {
        /// One or more recordings.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// The folder to write the plots into.
        #[arg(long, default_value = "out/plots")]
        out: PathBuf,
    },
    /// Run scene 1 with the entropy rule (timing the two-way search too), the wave-crest rule
    /// and without coupling parameters, then plot them all.
    Compare {
        /// The preset to compare on.
        #[arg(long, default_value = "dam-break-cylinder")]
        scene: String,
        /// Fluid particle radius in metres (default: the preset's).
        #[arg(long)]
        particle_radius: Option<f32>,
        /// Simulated seconds (default: the preset's).
        #[arg(long)]
        duration: Option<f64>,
        /// The folder for the recordings and plots.
        #[arg(long, default_value = "out/compare")]
        out: PathBuf,
        /// Print nothing but errors.
        #[arg(long)]
        quiet: bool,
    },
    /// Show what a recording holds; fails on a damaged file after showing what is readable.
    Info {
        /// The recording.
        file: PathBuf,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Rewrite the intact frames of a damaged or unfinished recording into a valid one.
    Repair {
        /// The damaged recording.
        file: PathBuf,
        /// Where to write the repaired one (default: replace the input).
        #[arg(long, short)]
        output: Option<PathBuf>,
    },
    /// Time the reference dam break (59,319 particles at the default radius).
    Bench {
        /// Steps to time.
        #[arg(long, default_value_t = 200)]
        steps: usize,
        /// Simulated seconds to time instead of a number of steps.
        #[arg(long, conflicts_with = "steps")]
        duration: Option<f64>,
        /// Pressure solver: `wcsph` or `dfsph`.
        #[arg(long, default_value = "wcsph")]
        solver: String,
        /// Fluid particle radius in metres.
        #[arg(long, default_value_t = 0.0125)]
        particle_radius: f32,
        /// Also time the same steps while recording at 30 frames/s, and print the cost.
        #[arg(long)]
        record: bool,
        /// Also time the diffuse pass after the impact, with as many diffuse as fluid
        /// particles, against the fluid step and the two-way cross search.
        #[arg(long)]
        diffuse: bool,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// The diffuse pass's main parameters, each overriding the scene's `[diffuse]` (or, for
/// `sph diffuse`, the paper's scene-2 constants).
#[derive(clap::Args, Default)]
pub struct DiffuseArgs {
    /// Generation rule: `entropy` (the paper), `wave-crest` (Ihmsen 2012) or `none`.
    #[arg(long)]
    diffuse_rule: Option<String>,
    /// Sampling frequency k_max (1/s).
    #[arg(long)]
    k_max: Option<f32>,
    /// Most live diffuse particles.
    #[arg(long)]
    diffuse_cap: Option<usize>,
    /// Kinetic-energy thresholds φE min,max (J/kg).
    #[arg(long)]
    energy: Option<String>,
    /// Velocity-difference thresholds φv min,max.
    #[arg(long)]
    velocity_difference: Option<String>,
    /// Advect every diffuse particle as spray (the paper's Figure 11 baseline).
    #[arg(long)]
    no_coupling: bool,
    /// Also time a two-way fluid/diffuse cross search each step (Figure 16 baseline).
    #[arg(long)]
    time_two_way: bool,
    /// Seed of the diffuse random numbers.
    #[arg(long)]
    seed: Option<u64>,
}

impl DiffuseArgs {
    /// Whether any flag was given.
    pub fn any(&self) -> bool {
        self.diffuse_rule.is_some()
            || self.k_max.is_some()
            || self.diffuse_cap.is_some()
            || self.energy.is_some()
            || self.velocity_difference.is_some()
            || self.no_coupling
            || self.time_two_way
            || self.seed.is_some()
    }

    fn rule(&self) -> Result<Option<sph_diffuse::Rule>> {
        use sph_diffuse::Rule;
        Ok(match self.diffuse_rule.as_deref() {
            None => None,
            Some("entropy") => Some(Rule::Entropy),
            Some("wave-crest") => Some(Rule::WaveCrest),
            Some("none") => Some(Rule::None),
            Some(other) => {
                bail!("--diffuse-rule: unknown rule `{other}` (entropy, wave-crest, none)")
            }
        })
    }

    /// `base` with the flags applied; `None` for `--diffuse-rule none`.
    fn config(
        &self,
        base: sph_diffuse::DiffuseConfig,
    ) -> Result<Option<sph_diffuse::DiffuseConfig>> {
        use sph_diffuse::{Range, Rule};
        let range = |flag: &str, s: &str| -> Result<Range> {
            let v: Vec<f32> = s
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|e| anyhow::anyhow!("{flag}: `{s}`: {e}"))?;
            match v[..] {
                [min, max] => Ok(Range { min, max }),
                _ => bail!("{flag}: expected `min,max`, got `{s}`"),
            }
        };
        let mut c = base;
        if let Some(rule) = self.rule()? {
            if rule == Rule::None {
                return Ok(None);
            }
            c.rule = rule;
        }
        if let Some(k) = self.k_max {
            c.k_max = k;
        }
        if let Some(n) = self.diffuse_cap {
            c.cap = n;
        }
        if let Some(e) = &self.energy {
            c.kinetic_energy = range("--energy", e)?;
        }
        if let Some(v) = &self.velocity_difference {
            c.velocity_difference = range("--velocity-difference", v)?;
        }
        if self.no_coupling {
            c.coupling = false;
        }
        if self.time_two_way {
            c.time_two_way = true;
        }
        if let Some(s) = self.seed {
            c.seed = s;
        }
        c.validate().map_err(|e| {
            // The flag that set the field, when one did.
            let flags = [
                ("kinetic_energy", "--energy", self.energy.is_some()),
                (
                    "velocity_difference",
                    "--velocity-difference",
                    self.velocity_difference.is_some(),
                ),
                ("k_max", "--k-max", self.k_max.is_some()),
                ("cap", "--diffuse-cap", self.diffuse_cap.is_some()),
            ];
            match flags
                .iter()
                .find(|(field, _, given)| *given && e.field.starts_with(field))
            {
                Some((_, flag, _)) => anyhow::anyhow!("`{flag}`: {}", e.reason),
                None => anyhow::anyhow!("diffuse flags: {e}"),
            }
        })?;
        Ok(Some(c))
    }

    /// Applies the flags to a scene's `[diffuse]` table, adding one if a flag needs it.
    pub fn apply_to(&self, scene: &mut scene::Scene) -> Result<()> {
        if !self.any() {
            return Ok(());
        }
        let base = match &scene.diffuse {
            Some(d) => d
                .config()
                .map_err(|e| anyhow::anyhow!("`{}`: {}", e.key, e.reason))?,
            None => None,
        };
        if base.is_none() && self.rule()?.is_none() {
            bail!("the scene has no diffuse pass: give --diffuse-rule to add one");
        }
        let config = self.config(base.unwrap_or_default())?;
        scene.diffuse = Some(scene::Diffuse::from_config(config.as_ref()));
        Ok(())
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = dispatch(cli);
    if let Err(e) = std::io::Write::flush(&mut std::io::stdout()) {
        stdout_failed(e);
    }
    let lost = STDOUT_ERROR
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take();
    match result {
        Ok(_) if lost.is_some() => {
            eprintln!(
                "error: cannot write to standard output: {}",
                lost.expect("an error")
            );
            ExitCode::from(2)
        }
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            let stopped = e.chain().any(|c| {
                c.is::<run::Interrupted>()
                    || matches!(
                        c.downcast_ref::<sph_io::RepairError>(),
                        Some(sph_io::RepairError::Stopped { .. })
                    )
            });
            ExitCode::from(if stopped { 130 } else { 2 })
        }
    }
}

fn paper_resolution(s: &str) -> Result<bool> {
    match s {
        "default" => Ok(false),
        "paper" => Ok(true),
        other => bail!("--resolution: `{other}` is neither `default` nor `paper`"),
    }
}

fn dispatch(cli: Cli) -> Result<ExitCode> {
    if let Some(n) = cli.threads {
        if n == 0 || n > 1024 {
            bail!("--threads must be between 1 and 1024, got {n}");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("could not start the thread pool")?;
    }
    match cli.command {
        Command::Run {
            scene,
            resume,
            resolution,
            particle_radius,
            duration,
            fps,
            solver,
            out,
            fields,
            ply,
            report,
            quiet,
            checkpoint_every,
            checkpoint,
            diffuse,
        } => {
            let outcome = run::run(run::RunOptions {
                scene,
                resume,
                paper_resolution: paper_resolution(&resolution)?,
                particle_radius,
                duration,
                fps,
                solver,
                out,
                fields,
                ply,
                report,
                quiet,
                checkpoint_every,
                checkpoint,
                diffuse,
            })?;
            Ok(match outcome {
                run::Outcome::Finished => ExitCode::SUCCESS,
                // The conventional status of a program ended by SIGINT.
                run::Outcome::Interrupted => ExitCode::from(130),
            })
        }
        Command::Scene { preset, resolution } => {
            let paper = paper_resolution(&resolution)?;
            match preset {
                None => {
                    for p in presets::PRESETS {
                        say!("{:<20} {}", p.name, p.about);
                    }
                }
                Some(name) => {
                    let p = presets::find(&name).ok_or_else(|| {
                        anyhow::anyhow!("unknown preset `{name}` (known: {})", presets::names())
                    })?;
                    let r = if paper {
                        p.paper_radius
                    } else {
                        p.default_radius
                    };
                    say!(
                        "# {}: {}\n{}",
                        p.name,
                        p.about,
                        p.scene(r).to_toml().trim_end()
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Diffuse {
            input,
            output,
            diffuse,
        } => {
            let Some(config) = offline::rerun_config(&input, &diffuse)? else {
                bail!("--diffuse-rule none: there is nothing to re-run");
            };
            let output = sph_io::files::through_links(&output)
                .map_err(|e| anyhow::anyhow!("--output: {e}"))?;
            crate::offline::rerun(&input, &output, config).map(|_| ExitCode::SUCCESS)
        }
        Command::Plot { files, out } => {
            for p in plot::plot(&files, &out)? {
                say!("{}.{{svg,png}}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Compare {
            scene,
            particle_radius,
            duration,
            out,
            quiet,
        } => {
            let runs: [(&str, &str, bool, bool); 3] = [
                ("entropy", "entropy", false, true),
                ("wave-crest", "wave-crest", false, false),
                ("no-coupling", "entropy", true, false),
            ];
            let mut files = Vec::new();
            for (name, rule, no_coupling, two_way) in runs {
                let path = out.join(format!("{name}.mcap"));
                if !quiet {
                    say!("== {name}");
                }
                let outcome = run::run(run::RunOptions {
                    scene: Some(scene.clone()),
                    resume: None,
                    paper_resolution: false,
                    particle_radius,
                    duration,
                    fps: None,
                    solver: None,
                    out: Some(path.clone()),
                    fields: Some("position,velocity".into()),
                    ply: None,
                    report: None,
                    quiet,
                    checkpoint_every: Some(0),
                    checkpoint: None,
                    diffuse: DiffuseArgs {
                        diffuse_rule: Some(rule.into()),
                        no_coupling,
                        time_two_way: two_way,
                        ..Default::default()
                    },
                })?;
                if let run::Outcome::Interrupted = outcome {
                    return Ok(ExitCode::from(130));
                }
                files.push(path);
            }
            for p in plot::plot(&files, &out.join("plots"))? {
                say!("{}.{{svg,png}}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Info { file, json } => inspect::info(&file, json).map(|_| ExitCode::SUCCESS),
        Command::Repair { file, output } => {
            let dest = output.unwrap_or_else(|| file.clone());
            let dest = sph_io::files::through_links(&dest).map_err(anyhow::Error::msg)?;
            inspect::repair_file(&file, &dest).map(|_| ExitCode::SUCCESS)
        }
        Command::Bench {
            steps,
            duration,
            solver,
            particle_radius,
            record,
            diffuse,
            json,
        } => {
            if steps == 0 {
                bail!("--steps must be at least 1");
            }
            if let Some(d) = duration
                && !(d.is_finite() && d > 0.0)
            {
                bail!("--duration must be positive, got {d}");
            }
            let solver = match solver.as_str() {
                "wcsph" => sph_core::Solver::Wcsph,
                "dfsph" => sph_core::Solver::Dfsph(Default::default()),
                other => bail!("--solver: unknown solver `{other}` (known: wcsph, dfsph)"),
            };
            let report = bench::run(&bench::Options {
                particle_radius,
                steps,
                duration,
                solver,
                record,
                diffuse,
            })?;
            if json {
                say!("{}", report.to_json());
            } else {
                report.print_table();
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
