//! The scenes: every preset runs end to end at a tiny size with either solver and records
//! its bodies; scene files round-trip through `sph scene`; every kind of bad scene file gets
//! an error naming its key and line, exit code 2 and no file; a run killed at any moment and
//! resumed from its checkpoint ends bit-identical to an uninterrupted one.

use sph_io::{Frame, FrameStats, Recording};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn sph() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sph"))
}

fn temp(name: &str) -> PathBuf {
    // Emptied at the first use in this process: a folder an earlier test process of the
    // same id left would otherwise hand its recordings and checkpoints to this one.
    static FRESH: std::sync::Once = std::sync::Once::new();
    let dir = std::env::temp_dir().join(format!("sph-scenes-test-{}", std::process::id()));
    FRESH.call_once(|| {
        std::fs::remove_dir_all(&dir).ok();
    });
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn frames(path: &Path) -> Vec<Frame> {
    let r = Recording::open(path).unwrap();
    let all = r.read_all();
    assert!(all.error.is_none(), "{}: {:?}", path.display(), all.error);
    all.frames
}

/// Runs the scene file `file` into `out`.
fn run_file(file: &Path, out: &Path) -> std::process::Output {
    sph()
        .arg("run")
        .arg(file)
        .arg("--quiet")
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// Runs the scene file `file` into `out`, which must succeed.
fn run_quietly(file: &Path, out: &Path) {
    let o = run_file(file, out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Tiny sizes: each preset's geometry at a coarse radius, for a few frames.
const TINY: &[(&str, &str, &str)] = &[
    ("dam-break-sphere", "4", "0.3"),
    ("dam-break-cylinder", "4", "0.3"),
    ("moving-cylinders", "4", "0.5"),
    ("falling-bodies", "1.5", "0.8"),
    ("dam-break", "0.05", "0.3"),
];

#[test]
fn every_preset_runs_and_records_its_bodies() {
    for (&(preset, r, duration), solver) in TINY.iter().flat_map(|t| [(t, "wcsph"), (t, "dfsph")]) {
        let out = temp(&format!("{preset}-{solver}.mcap"));
        let o = sph()
            .args([
                "run",
                preset,
                "--particle-radius",
                r,
                "--duration",
                duration,
                "--solver",
                solver,
                "--quiet",
            ])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{preset} ({solver}): {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let got = frames(&out);
        let expected = (duration.parse::<f64>().unwrap() * 30.0).round() as usize + 1;
        assert_eq!(got.len(), expected, "{preset}");
        // The bodies the preset prints are the bodies recorded, in every frame.
        let toml =
            String::from_utf8(sph().args(["scene", preset]).output().unwrap().stdout).unwrap();
        let names: Vec<&str> = toml
            .lines()
            .filter_map(|l| l.strip_prefix("name = \""))
            .map(|l| l.trim_end_matches('"'))
            .skip(1) // the scene's own name
            .collect();
        for f in &got {
            let recorded: Vec<&str> = f.bodies.iter().map(|b| b.name.as_str()).collect();
            assert_eq!(recorded, names, "{preset}");
        }
        // Each DFSPH step projects at least once (its minimum); WCSPH solves nothing.
        for f in &got[1..] {
            let (steps, cg) = (f.stats.steps, f.stats.projection_iterations);
            match solver {
                "dfsph" => assert!(cg >= steps && steps > 0, "{preset}: {cg} in {steps}"),
                _ => assert_eq!(cg + f.stats.density_iterations, 0, "{preset}"),
            }
        }
        if preset == "falling-bodies" {
            // Dynamic bodies fell; the basin's walls stayed put.
            let (first, last) = (&got[0], got.last().unwrap());
            for (a, b) in first.bodies.iter().zip(&last.bodies) {
                let dy = b.position[1] - a.position[1];
                if a.dynamic {
                    assert!(dy < -5.0, "{} fell only {dy} m", a.name);
                } else {
                    assert_eq!(a.position, b.position, "{}", a.name);
                }
            }
        }
    }
}

/// Output that cannot be written (standard output on a full disk) is an error, where
/// printing a scene once panicked (status 101) and `sph info --json` exited 0 with nothing
/// written; a reader that goes away (`| head`) is not.
#[test]
fn standard_output_that_cannot_be_written_is_an_error() {
    let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
        eprintln!("no /dev/full here: skipped");
        return;
    };
    let o = sph()
        .args(["scene", "dam-break"])
        .stdout(full)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot write to standard output"), "{err}");
    // A pipe whose reader is gone before the command writes: its writes fail as broken.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = sph()
        .args(["scene", "dam-break"])
        .stdout(writer)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_printed_preset_runs_as_a_scene_file() {
    let file = temp("printed.toml");
    let toml = sph()
        .args(["scene", "moving-cylinders"])
        .output()
        .unwrap()
        .stdout;
    std::fs::write(&file, &toml).unwrap();
    let from_file = temp("from-file.mcap");
    let from_preset = temp("from-preset.mcap");
    for (scene, out) in [
        (file.to_str().unwrap(), &from_file),
        ("moving-cylinders", &from_preset),
    ] {
        let o = sph()
            .args([
                "run",
                scene,
                "--particle-radius",
                "4",
                "--duration",
                "0.2",
                "--quiet",
            ])
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (a, b) = (frames(&from_file), frames(&from_preset));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.fluid, y.fluid);
        assert_eq!(x.diffuse, y.diffuse);
        assert_eq!(x.bodies, y.bodies);
    }
}

const GOOD: &str = r#"
[simulation]
particle_radius = 0.05
duration = 0.2

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 1.0]

[[fluid]]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.4, 0.4]

[[body]]
name = "ball"
shape = "sphere"
radius = 0.1
position = [0.7, 0.1, 0.5]
"#;

#[test]
fn bad_scene_files_name_the_key_and_line() {
    let dir = temp("bad");
    std::fs::create_dir_all(&dir).unwrap();
    // (what to change in GOOD, what the error must mention, its line)
    let cases: &[(&str, &str, &[&str], Option<usize>)] = &[
        (
            "unknown key",
            "duration = 0.2",
            &["duration = 0.2\ncolour = 3"],
            Some(5),
        ),
        (
            "wrong type",
            "duration = 0.2",
            &["duration = \"long\""],
            Some(4),
        ),
        ("syntax", "[domain]", &["[domain"], Some(6)),
        (
            "a name that is not a file name (`.` made the checkpoint a folder)",
            "[simulation]",
            &["name = \".\"\n[simulation]"],
            Some(2),
        ),
        (
            "negative radius",
            "particle_radius = 0.05",
            &["particle_radius = -0.05"],
            Some(3),
        ),
        (
            "fluid outside the domain",
            "max = [0.4, 0.4, 0.4]",
            &["max = [0.4, 1.4, 0.4]"],
            Some(10),
        ),
        (
            "unknown shape",
            "shape = \"sphere\"",
            &["shape = \"blob\""],
            Some(16),
        ),
        ("missing dimension", "radius = 0.1\n", &[""], Some(14)),
        (
            "dimension of another shape",
            "radius = 0.1",
            &["radius = 0.1\nhalf_height = 0.1"],
            Some(18),
        ),
        (
            "dynamic without density",
            "position = [0.7, 0.1, 0.5]",
            &["position = [0.7, 0.1, 0.5]\ndynamic = true"],
            Some(14),
        ),
        (
            "dynamic body smaller than a particle",
            "radius = 0.1",
            &["radius = 0.001\ndynamic = true\ndensity = 500.0"],
            None,
        ),
        (
            "unknown solver",
            "duration = 0.2",
            &["duration = 0.2\nsolver = \"pcisph\""],
            Some(5),
        ),
        (
            "zero DFSPH iterations",
            "duration = 0.2",
            &["duration = 0.2\nsolver = \"dfsph\"\n[simulation.dfsph]\nmax_iterations = 0"],
            Some(7),
        ),
        (
            "unknown DFSPH key",
            "duration = 0.2",
            &["duration = 0.2\nsolver = \"dfsph\"\n[simulation.dfsph]\niterations = 50"],
            Some(7),
        ),
        (
            "a step bound below the solver's least step",
            "duration = 0.2",
            &["duration = 0.2\nmax_dt = 1e-8"],
            Some(5),
        ),
        (
            "foam buoyancy, which eq. 27 does not have",
            "duration = 0.2",
            &["duration = 0.2\n[diffuse.foam]\nk_b = 0.5"],
            Some(6),
        ),
        (
            "output fps",
            "duration = 0.2",
            &["duration = 0.2\n[output]\nfps = 7"],
            Some(6),
        ),
        (
            "missing mesh file",
            "shape = \"sphere\"\nradius = 0.1",
            &["shape = \"mesh\"\nfile = \"nowhere.obj\""],
            Some(17),
        ),
        (
            "a domain too large for memory (its walls once cancelled to no particle)",
            "max = [1.0, 1.0, 1.0]",
            &["max = [1e18, 1e18, 1e18]"],
            Some(8),
        ),
        (
            "a vector of four numbers (its fourth was once dropped)",
            "min = [0.0, 0.0, 0.0]",
            &["min = [0.0, 0.0, 0.0, 1.0]"],
            Some(7),
        ),
        (
            "a support radius of more than ten particle radii",
            "duration = 0.2",
            &["duration = 0.2\nsupport_radius = 5.0"],
            Some(5),
        ),
        (
            "a negative kinematic viscosity",
            "duration = 0.2",
            &["duration = 0.2\nkinematic_viscosity = -1e-3"],
            Some(5),
        ),
        (
            "a negative boundary kinematic viscosity",
            "duration = 0.2",
            &["duration = 0.2\nboundary_kinematic_viscosity = -1e-3"],
            Some(5),
        ),
        (
            "a duration shorter than one frame",
            "duration = 0.2",
            &["duration = 0.001"],
            Some(4),
        ),
        (
            "overlapping fluid blocks",
            "max = [0.4, 0.4, 0.4]",
            &["max = [0.4, 0.4, 0.4]\n[[fluid]]\nmin = [0.2, 0.2, 0.2]\nmax = [0.5, 0.5, 0.5]"],
            Some(13),
        ),
        (
            "a body outside the domain",
            "position = [0.7, 0.1, 0.5]",
            &["position = [5.0, 0.1, 0.5]"],
            Some(18),
        ),
        (
            "a body too large for memory",
            "radius = 0.1",
            &["radius = 1e6"],
            Some(14),
        ),
        (
            "a body named as the domain's box",
            "name = \"ball\"",
            &["name = \"domain\""],
            Some(15),
        ),
        (
            "gravity whose magnitude overflows (it read as no gravity)",
            "duration = 0.2",
            &["duration = 0.2\ngravity = [0.0, -1e36, 0.0]"],
            Some(5),
        ),
        (
            "an artificial viscosity of 1e38 (it failed in the first step)",
            "duration = 0.2",
            &["duration = 0.2\nviscosity = 1e38"],
            Some(5),
        ),
        (
            "a body so fast that the speed of sound overflows (it named speed_of_sound)",
            "position = [0.7, 0.1, 0.5]",
            &[
                "position = [0.7, 0.1, 0.5]\ndynamic = true\ndensity = 500.0\nvelocity = [1e30, 0.0, 0.0]",
            ],
            Some(21),
        ),
        (
            "a sampling frequency of 1e30 (a step ran for good, deaf to Ctrl-C)",
            "position = [0.7, 0.1, 0.5]",
            &["position = [0.7, 0.1, 0.5]\n\n[diffuse]\nk_max = 1e30"],
            Some(21),
        ),
        (
            "an emission range of 1e30 (a step ran for good, deaf to Ctrl-C)",
            "position = [0.7, 0.1, 0.5]",
            &["position = [0.7, 0.1, 0.5]\n\n[diffuse]\nemission_range = [1e30, 1.0]"],
            Some(21),
        ),
        (
            "duplicate name",
            "position = [0.7, 0.1, 0.5]",
            &[
                "position = [0.7, 0.1, 0.5]\n[[body]]\nname = \"ball\"\nshape = \"sphere\"\nradius = 0.05\nposition = [0.2, 0.8, 0.2]",
            ],
            Some(20),
        ),
    ];
    let out = dir.join("never.mcap");
    // Runs a scene text that must be refused: exit 2, an error, nothing written.
    let refused = |what: &str, text: &str| -> String {
        let file = dir.join(format!("{}.toml", what.replace(' ', "-")));
        std::fs::write(&file, text).unwrap();
        let o = sph()
            .arg("run")
            .arg(&file)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        assert!(err.starts_with("error:"), "{what}: {err}");
        assert!(!out.exists(), "{what}: a file was written");
        assert!(
            !out.with_extension("ckpt").exists(),
            "{what}: a checkpoint was written"
        );
        err
    };
    for (what, from, to, line) in cases {
        let text = GOOD.replacen(from, to[0], 1);
        assert_ne!(text, GOOD, "{what}: the case changes nothing");
        let err = refused(what, &text);
        if let Some(line) = line {
            assert!(
                err.contains(&format!(":{line}:")) || err.contains(&format!("line {line}")),
                "{what}: no line {line} in: {err}"
            );
        }
    }
    // A rest density out of range is named as such, not as a dynamic body's speed (the
    // speed-of-sound check on bodies named the body).
    let text = GOOD
        .replacen("duration = 0.2", "duration = 0.2\nrest_density = 1e36", 1)
        .replacen(
            "position = [0.7, 0.1, 0.5]",
            "position = [0.7, 0.1, 0.5]\ndynamic = true\ndensity = 500.0",
            1,
        );
    let err = refused("dense", &text);
    assert!(err.contains("`simulation.rest_density`"), "{err}");
    // Convex points out of range are named so, not as spanning no volume.
    let text = GOOD.replacen(
        "shape = \"sphere\"\nradius = 0.1",
        "shape = \"convex\"\npoints = [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 1e30]]",
        1,
    );
    let err = refused("huge convex", &text);
    assert!(
        err.contains("`body[0].points[3]`") && err.contains("out of range") && err.contains(":17:"),
        "{err}"
    );
    // The good file itself runs.
    let file = dir.join("good.toml");
    std::fs::write(&file, GOOD).unwrap();
    run_quietly(&file, &out);
}

/// A refused run leaves no folder behind: the folders its outputs would have gone to are
/// taken away again (a run refused for an `--out` equal to its `--report` created them).
#[test]
fn a_refused_run_makes_no_folder() {
    let dir = temp("nofolder");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("good.toml");
    std::fs::write(&file, GOOD).unwrap();
    let new = dir.join("new");
    let out = new.join("deeper").join("a.mcap");
    let o = sph()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .arg("--report")
        .arg(&out)
        .arg("--ply")
        .arg(dir.join("ply"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("same file"), "{err}");
    assert!(!new.exists() && !dir.join("ply").exists(), "folders left");
}

/// A pipe given as a scene file or a checkpoint is refused, not read until it closes (the
/// run hung).
#[test]
fn a_pipe_is_not_read_as_a_scene_or_a_checkpoint() {
    let dir = temp("pipe");
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("scene.toml");
    std::fs::remove_file(&fifo).ok();
    let made = Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        println!("no mkfifo here: skipped");
        return;
    }
    for args in [vec!["run"], vec!["run", "--resume"]] {
        let o = sph().args(&args).arg(&fifo).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("not a regular file"), "{args:?}: {err}");
    }
}

#[test]
fn a_run_that_fails_mid_way_leaves_a_complete_recording_of_the_frames_before() {
    // Sound at 0.5 m/s cannot hold a 0.8 m column: a particle is compressed past 30% within
    // a few frames.
    let text = GOOD
        .replacen("duration = 0.2", "duration = 1.0\nspeed_of_sound = 0.5", 1)
        .replacen("max = [0.4, 0.4, 0.4]", "max = [0.4, 0.8, 0.4]", 1);
    let file = temp("fails.toml");
    std::fs::write(&file, text).unwrap();
    let out = temp("fails.mcap");
    let o = run_file(&file, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("compressed by"), "{err}");
    assert!(
        err.contains("holds the frames recorded before the error"),
        "{err}"
    );
    let recorded = frames(&out);
    assert!(
        !recorded.is_empty() && recorded.len() < 30,
        "{} frames",
        recorded.len()
    );
    assert!(!partial_of(&out).exists(), "the scratch file was left");
}

/// The file a run writes its recording to until it ends.
fn partial_of(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

#[test]
fn a_run_that_fails_before_its_first_frame_leaves_the_recording_as_it_was() {
    let out = temp("kept.mcap");
    let file = temp("kept.toml");
    std::fs::write(&file, GOOD).unwrap();
    run_quietly(&file, &out);
    let before = std::fs::read(&out).unwrap();
    // Sound at 0.05 m/s under 2000 m/s² of gravity: compressed past 30% in the first frame.
    let text = GOOD.replacen(
        "duration = 0.2",
        "duration = 0.2\nspeed_of_sound = 0.05\ngravity = [0, -2000, 0]",
        1,
    );
    std::fs::write(&file, text).unwrap();
    let o = run_file(&file, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("in frame 1"), "{err}");
    assert!(err.contains("is left as it was"), "{err}");
    assert!(
        std::fs::read(&out).unwrap() == before,
        "the recording changed"
    );
    assert!(!partial_of(&out).exists(), "the scratch file was left");
}

/// Runs `sph run <scene> <flag>=<value> --out <out>` and checks that it is refused: exit
/// status 2, an error that begins by naming the flag, and no file written. Returns the error.
fn refused_flag(scene: &Path, flag: &str, value: &str, out: &Path) -> String {
    let o = sph()
        .arg("run")
        .arg(scene)
        .arg("--quiet")
        .arg(format!("{flag}={value}"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{flag} {value}: {err}");
    assert!(
        err.starts_with(&format!("error: `{flag}`:")),
        "{flag} {value}: {err}"
    );
    assert!(!out.exists(), "{flag} {value}: a file was written");
    err
}

#[test]
fn a_bad_flag_is_named_not_the_scene_file() {
    let file = temp("flags.toml");
    std::fs::write(&file, GOOD).unwrap();
    let out = temp("flags.mcap");
    for (flag, value) in [
        ("--particle-radius", "-1"),
        ("--duration", "0"),
        ("--fps", "0"),
        ("--solver", "sph"),
    ] {
        refused_flag(&file, flag, value, &out);
    }
    // A flag that makes another key wrong is named where the error mentions it: the scene's
    // 0.2 s are shorter than a frame at 4 frames a second.
    let o = sph()
        .arg("run")
        .arg(&file)
        .args(["--fps", "4", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("simulation.duration") && err.contains("at --fps = 4"),
        "{err}"
    );
    assert!(!out.exists());
}

/// Checks that the command behind `o` was refused, status 2, for want of memory, naming `flag`.
fn refused_for_memory(o: &std::process::Output, flag: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(flag) && err.contains("more than"), "{err}");
}

/// A run far too large for the machine (or for a world's `u32` indices) is refused before
/// anything is built or written, naming the flag that made it so; at r = 0.05 m scene 1
/// once built 1.9·10⁸ fluid particles and was killed for memory part-way, and at
/// r = 10⁻⁹ m it panicked on a capacity overflow.
#[test]
fn a_run_too_large_is_refused_before_writing() {
    let out = temp("too-large.mcap");
    for (flag, value) in [
        ("--particle-radius", "0.01"),
        ("--particle-radius", "1e-9"),
        ("--diffuse-cap", "100000000000"),
    ] {
        let err = refused_flag(Path::new("dam-break-sphere"), flag, value, &out);
        assert!(err.contains("more than"), "{flag} {value}: {err}");
    }
    // The offline pass too, over a recording: a cap it cannot hold is refused before it
    // starts, as a live run's is, not met part-way as the particles grow.
    let file = temp("too-large.toml");
    std::fs::write(&file, GOOD).unwrap();
    let recorded = temp("too-large-source.mcap");
    run_quietly(&file, &recorded);
    let o = sph()
        .arg("diffuse")
        .arg(&recorded)
        .args(["--diffuse-cap", "100000000000", "--output"])
        .arg(&out)
        .output()
        .unwrap();
    refused_for_memory(&o, "--diffuse-cap");
    assert!(!out.exists(), "the offline pass wrote {}", out.display());
    // Under an address-space limit (`ulimit -v`) the limit counts: the reference dam break at
    // r = 3 mm (0.6 GiB) under 500 MB aborted on a failed allocation (status 134).
    let o = Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 500000 && exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_sph"))
        .args([
            "run",
            "dam-break",
            "--particle-radius",
            "0.003",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    refused_for_memory(&o, "--particle-radius");
    assert!(!out.exists() && !partial_of(&out).exists());
}

#[test]
fn a_preset_at_another_radius_scales_its_diffuse_cap() {
    // Scene 2's cap, 650,000 at r = 0.25 m, scaled by (0.25/2)³ to 1,270, but never below
    // one per fluid particle: 33·64·96/4³ = 3,168. Built at its default radius (1 m) and then
    // given r = 2 m, it kept the default's 25,344.
    let out = temp("radius-cap.mcap");
    let o = sph()
        .args([
            "run",
            "moving-cylinders",
            "--particle-radius",
            "2",
            "--duration",
            "0.05",
        ])
        .args(["--quiet", "--checkpoint-every", "0", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let scene = Recording::open(&out).unwrap().scene().unwrap().config;
    assert!(scene.contains("\ncap = 3168\n"), "{scene}");
}

#[test]
fn resume_refuses_the_options_of_a_new_run() {
    for flags in [
        &["--checkpoint-every", "5"][..],
        &["--ply", "frames"],
        &["--checkpoint", "other.ckpt"],
        &["--duration", "2"],
    ] {
        let o = sph()
            .args(["run", "--resume", "nowhere.ckpt"])
            .args(flags)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flags:?}: {err}");
        assert!(
            err.contains("--resume continues the run as it was set up"),
            "{err}"
        );
    }
}

#[test]
fn dfsph_settings_in_a_scene_reach_the_solver() {
    // One CG update a solve at most: each step's projection takes exactly one (its minimum),
    // the density solve at most one.
    let dir = temp("dfsph-keys");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("capped.toml");
    let text = GOOD.replacen(
        "duration = 0.2",
        "duration = 0.2\nsolver = \"dfsph\"\n[simulation.dfsph]\nmax_iterations = 1",
        1,
    );
    std::fs::write(&file, text).unwrap();
    let out = dir.join("capped.mcap");
    let o = sph()
        .arg("run")
        .arg(&file)
        .args(["--particle-radius", "0.02", "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in &frames(&out)[1..] {
        let s = &f.stats;
        assert!(s.steps > 0);
        assert_eq!(s.projection_iterations, s.steps, "frame {}", s.frame);
        assert!(s.density_iterations <= s.steps, "frame {}", s.frame);
    }
}

#[test]
fn a_mesh_body_from_an_obj_file() {
    // A closed octahedron written inward (clockwise from outside): it is turned round.
    let dir = temp("mesh");
    std::fs::create_dir_all(&dir).unwrap();
    let obj = "v 1 0 0\nv -1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nv 0 0 -1\n\
               f 1 5 3\nf 3 5 2\nf 2 5 4\nf 4 5 1\nf 1 3 6\nf 3 2 6\nf 2 4 6\nf 4 1 6\n";
    std::fs::write(dir.join("gem.obj"), obj).unwrap();
    let scene = GOOD.replacen(
        "shape = \"sphere\"\nradius = 0.1",
        "shape = \"mesh\"\nfile = \"gem.obj\"\nscale = 0.12\ndynamic = true\ndensity = 700",
        1,
    );
    let file = dir.join("mesh.toml");
    std::fs::write(&file, scene).unwrap();
    let out = dir.join("mesh.mcap");
    run_quietly(&file, &out);
    let got = frames(&out);
    match &got[0].bodies[0].shape {
        sph_io::Shape::Mesh {
            vertices,
            triangles,
        } => {
            assert_eq!((vertices.len(), triangles.len()), (6, 8));
        }
        other => panic!("recorded as {other:?}"),
    }
    // An OBJ with each face's corners written apart (split normals) runs, and the offline
    // pass rebuilds its body from the recording the same way.
    let mut split = String::new();
    let corners = [
        [1, 5, 3],
        [3, 5, 2],
        [2, 5, 4],
        [4, 5, 1],
        [1, 3, 6],
        [3, 2, 6],
        [2, 4, 6],
        [4, 1, 6],
    ];
    let points = ["1 0 0", "-1 0 0", "0 1 0", "0 -1 0", "0 0 1", "0 0 -1"];
    for (f, face) in corners.iter().enumerate() {
        for &c in face {
            split += &format!("v {}\n", points[c - 1]);
        }
        split += &format!("f {} {} {}\n", 3 * f + 1, 3 * f + 2, 3 * f + 3);
    }
    std::fs::write(dir.join("gem.obj"), split).unwrap();
    run_quietly(&file, &out);
    let o = sph()
        .arg("diffuse")
        .arg(&out)
        .arg("--output")
        .arg(dir.join("mesh-offline.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // An open mesh is refused, naming the body.
    std::fs::write(dir.join("gem.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let o = sph()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(dir.join("open.mcap"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("body[0]") && err.contains("not closed"),
        "{err}"
    );
}

/// A small coupled scene with diffuse material, long enough to be killed mid-run.
const RESUMABLE: [&str; 7] = [
    "run",
    "moving-cylinders",
    "--particle-radius",
    "2.5",
    "--duration",
    "3",
    "--quiet",
];

fn same_data(a: &[Frame], b: &[Frame]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.time_ns, y.time_ns);
        assert!(x.fluid == y.fluid, "fluid differs at t = {} ns", x.time_ns);
        assert!(
            x.diffuse == y.diffuse,
            "diffuse differs at t = {} ns",
            x.time_ns
        );
        assert!(
            x.bodies == y.bodies,
            "bodies differ at t = {} ns",
            x.time_ns
        );
        // The statistics of what was simulated, the frame a run was interrupted in included
        // (its steps before and after the interruption); the wall times differ.
        let simulated = |f: &Frame| FrameStats {
            phase_ms: Default::default(),
            frame_ms: 0.0,
            ..f.stats.clone()
        };
        assert_eq!(simulated(x), simulated(y), "at t = {} ns", x.time_ns);
    }
}

/// The frames of the run never interrupted.
fn uninterrupted(name: &str) -> Vec<Frame> {
    let full = temp(name);
    let o = sph()
        .args(RESUMABLE)
        .args(["--checkpoint-every", "0"])
        .arg("--out")
        .arg(&full)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    frames(&full)
}

#[test]
fn killed_and_resumed_runs_end_bit_identical() {
    let reference = uninterrupted("full.mcap");
    // Killed early (just after the second checkpoint), in the middle and late; a kill before
    // the first checkpoint would leave nothing to resume.
    for (k, wait_frames) in [12usize, 40, 75].into_iter().enumerate() {
        let out = temp(&format!("killed-{k}.mcap"));
        let ckpt = out.with_extension("ckpt");
        let mut child = sph()
            .args(RESUMABLE)
            .args(["--checkpoint-every", "5"])
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let n = Recording::open(&partial_of(&out))
                .map(|r| r.frames().take_while(Result::is_ok).count())
                .unwrap_or(0);
            if n >= wait_frames || child.try_wait().unwrap().is_some() {
                break;
            }
            assert!(Instant::now() < deadline, "the run hung");
            std::thread::sleep(Duration::from_millis(20));
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        assert!(ckpt.exists(), "no checkpoint after {wait_frames} frames");
        // Resumed, and killed again once, then resumed to the end.
        let mut again = sph()
            .args(["run", "--resume"])
            .arg(&ckpt)
            .arg("--quiet")
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(700));
        again.kill().ok();
        again.wait().unwrap();
        if ckpt.exists() {
            let o = sph()
                .args(["run", "--resume"])
                .arg(&ckpt)
                .arg("--quiet")
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        same_data(&reference, &frames(&out));
        assert!(!ckpt.exists(), "a finished run removes its checkpoint");
    }
}

#[test]
fn ctrl_c_writes_a_checkpoint_that_resumes() {
    let reference = uninterrupted("full-int.mcap");
    let out = temp("interrupted.mcap");
    let mut child = sph()
        .args(RESUMABLE)
        .args(["--checkpoint-every", "0"])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(300);
    while Recording::open(&partial_of(&out))
        .map(|r| r.frames().take_while(Result::is_ok).count())
        .unwrap_or(0)
        < 20
    {
        assert!(Instant::now() < deadline && child.try_wait().unwrap().is_none());
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    let partial = frames(&out);
    assert!(partial.len() >= 20 && partial.len() < 91);
    // Onto a recording cut short before its scene record, the resume says so (it said the
    // scene differed) and leaves both files as they were.
    let whole = std::fs::read(&out).unwrap();
    std::fs::write(&out, &whole[..1000]).unwrap();
    let ckpt = std::fs::read(out.with_extension("ckpt")).unwrap();
    let o = sph()
        .args(["run", "--resume"])
        .arg(out.with_extension("ckpt"))
        .arg("--quiet")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("no readable scene record"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), &whole[..1000]);
    assert_eq!(std::fs::read(out.with_extension("ckpt")).unwrap(), ckpt);
    std::fs::write(&out, &whole).unwrap();
    let report = temp("interrupted.json");
    let o = sph()
        .args(["run", "--resume"])
        .arg(out.with_extension("ckpt"))
        .arg("--quiet")
        .arg("--report")
        .arg(&report)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    same_data(&reference, &frames(&out));
    // The resumed run's report lists the whole recording, the copied frames included.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let listed: Vec<u64> = report["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["frame"].as_u64().unwrap())
        .collect();
    assert_eq!(listed, (0..reference.len() as u64).collect::<Vec<_>>());
    assert_eq!(report["frames_recorded"], reference.len());
}

#[test]
fn damaged_checkpoints_are_refused() {
    let bad = temp("bad.ckpt");
    std::fs::write(&bad, b"SPHCKPT6 but then nothing sensible").unwrap();
    let o = sph().args(["run", "--resume"]).arg(&bad).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.ckpt"), "{err}");
    // Checkpoints of the formats before `kinematic_viscosity`, `boundary_kinematic_viscosity`,
    // `StepInfo::viscosity_iterations`, the viscosity's warm start and `body_viscosity` are
    // refused by their format, not decoded with their fields out of place.
    let old = temp("old.ckpt");
    for format in ['1', '2', '3', '4', '5'] {
        let bytes = format!("SPHCKPT{format} and then a payload of format {format}");
        std::fs::write(&old, bytes).unwrap();
        let o = sph().args(["run", "--resume"]).arg(&old).output().unwrap();
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("old.ckpt") && err.contains(&format!("format {format}")),
            "{err}"
        );
    }
    let o = sph()
        .args(["run", "--resume"])
        .arg(&bad)
        .args(["--duration", "3"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// `sph run` names the movable bodies too thin for their buoyancy to be resolved (under six
/// particle spacings across along their principal axes): at scene 3's default size its
/// torus (a tube 2.4 spacings thick), plate (1.3) and box (4.0); none of scene 2's cylinders
/// once they are 6.25 spacings across.
#[test]
fn the_header_names_bodies_too_thin_for_their_buoyancy() {
    let header = |args: &[&str]| {
        let out = temp("thin.mcap");
        let o = sph()
            .args(["run"])
            .args(args)
            .args(["--duration", "0.04", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr)
    };
    let text = header(&["falling-bodies"]);
    for thin in ["torus", "plate", "box"] {
        assert!(text.contains(&format!("`{thin}` ")), "{thin}: {text}");
    }
    let text = header(&["moving-cylinders", "--particle-radius", "0.8"]);
    assert!(!text.contains("note: bodies"), "{text}");
}
