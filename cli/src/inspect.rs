//! `sph info` and `sph repair`: what a recording holds, and making a damaged one whole.

use anyhow::{Context, Result, bail};
use sph_io::{Frame, ReadError, Recording, repair_with_stop};
use std::path::Path;

/// What `info` counts, one frame at a time: a recording of any length is read in the memory
/// of its largest frame.
#[derive(Default)]
struct Tally {
    frames: usize,
    /// Frames with `/fluid`, and the first one's particle count.
    fluid: (usize, Option<usize>),
    diffuse: usize,
    bodies: usize,
    last: Option<Frame>,
    error: Option<ReadError>,
}

impl Tally {
    fn of(recording: &Recording) -> Self {
        let mut t = Tally::default();
        for frame in recording.frames() {
            let f = match frame {
                Ok(f) => f,
                Err(e) => {
                    t.error = Some(e);
                    break;
                }
            };
            t.frames += 1;
            if let Some(fluid) = &f.fluid {
                t.fluid.0 += 1;
                t.fluid.1.get_or_insert(fluid.positions.len());
            }
            t.diffuse += f.diffuse.is_some() as usize;
            t.bodies += (!f.bodies.is_empty() || f.domain.is_some()) as usize;
            t.last = Some(f);
        }
        t
    }
}

/// Prints what the recording at `path` holds. A damaged file is reported up to its last
/// intact frame and then fails with the reason.
pub fn info(path: &Path, json: bool) -> Result<()> {
    let recording = Recording::open(path)?;
    let all = Tally::of(&recording);
    let (complete, scene) = (recording.is_complete(), recording.scene());
    let last = all.last.as_ref();
    let (fluid, diffuse, bodies) = (all.fluid, all.diffuse, all.bodies);
    let duration = last.map_or(0.0, |f| f.time_ns as f64 * 1e-9);
    let body_names: Vec<&str> = last.map_or(Vec::new(), |f| {
        f.bodies.iter().map(|b| b.name.as_str()).collect()
    });
    if json {
        let v = serde_json::json!({
            "path": path,
            "complete": complete,
            "scene": scene.as_ref().map(|s| &s.name),
            "program_version": scene.as_ref().map(|s| &s.program_version),
            "frames": all.frames,
            "duration_s": duration,
            "fluid_particles": fluid.1,
            "channels": {"/fluid": fluid.0, "/diffuse": diffuse, "/bodies": bodies, "/stats": all.frames},
            "bodies": body_names,
            "error": all.error.as_ref().map(|e| e.to_string()),
        });
        say!("{v}");
    } else {
        say!("{}", path.display());
        match &scene {
            Some(s) => say!("  scene            {} (sph {})", s.name, s.program_version),
            None => say!("  scene            (no scene record)"),
        }
        say!(
            "  state            {}",
            if complete {
                "complete"
            } else if sph_io::files::check_not_being_written(path).is_err() {
                "being written by another process (a run under way)"
            } else {
                "not closed, or its summary damaged: run `sph repair`"
            }
        );
        say!("  frames           {}", all.frames);
        say!("  duration         {duration:.4} s");
        if let Some(n) = fluid.1 {
            say!("  fluid particles  {n}");
        }
        say!(
            "  channels         /fluid {} · /diffuse {} · /bodies {} · /stats {} messages",
            fluid.0,
            diffuse,
            bodies,
            all.frames
        );
        if !body_names.is_empty() {
            say!("  bodies           {}", body_names.join(", "));
        }
        if let Some(f) = last {
            let d = f.stats.diffuse;
            say!(
                "  last frame       t = {:.4} s, diffuse spray {} foam {} bubble {}",
                f.stats.time,
                d.spray,
                d.foam,
                d.bubble
            );
        }
    }
    if let Some(e) = all.error {
        bail!("{}: {e}", path.display());
    }
    if all.frames == 0 {
        bail!(
            "{}: an MCAP file, but it holds no frame of an sph recording",
            path.display()
        );
    }
    Ok(())
}

/// Rewrites the intact frames of `source` into a complete recording at `dest`. Ctrl-C or
/// SIGTERM stops it between frames, removing its scratch file and leaving `dest` as it was.
pub fn repair_file(source: &Path, dest: &Path) -> Result<()> {
    let stop = crate::run::stop_flag()?;
    let report = repair_with_stop(source, dest, stop)
        .with_context(|| format!("cannot repair {}", source.display()))?;
    say!("{}: {} frames recovered", dest.display(), report.frames);
    if let Some(e) = report.dropped {
        say!("  dropped what followed: {e}");
    }
    Ok(())
}
