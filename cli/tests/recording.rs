//! `sph run` ends cleanly on SIGINT and SIGTERM, leaves a recoverable file on SIGKILL, and
//! refuses bad input without writing anything.

use sph_io::Recording;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn sph() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sph"))
}

fn temp(name: &str) -> PathBuf {
    // Emptied at the first use in this process: a folder an earlier test process of the
    // same id left would otherwise hand its recordings and checkpoints to this one.
    static FRESH: std::sync::Once = std::sync::Once::new();
    let dir = std::env::temp_dir().join(format!("sph-cli-test-{}", std::process::id()));
    FRESH.call_once(|| {
        std::fs::remove_dir_all(&dir).ok();
    });
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The file a run writes its recording to until it ends.
fn partial_of(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

/// Starts a long run and waits until `frames` frames can be read from the recording it is
/// writing.
fn start_run(out: &Path, frames: usize) -> Child {
    let mut child = sph()
        .args([
            "run",
            "dam-break",
            "--particle-radius",
            "0.04",
            "--duration",
            "60",
            "--quiet",
        ])
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // A bound against a hung run, not a timing assertion: a frame takes well under a second.
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        if let Ok(r) = Recording::open(&partial_of(out))
            && r.frames().take(frames).filter(|f| f.is_ok()).count() >= frames
        {
            return child;
        }
        if Instant::now() > deadline || child.try_wait().unwrap().is_some() {
            child.kill().ok();
            child.wait().ok();
            panic!("the run ended or hung before writing {frames} frames");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

#[test]
fn sigint_and_sigterm_close_the_recording() {
    for sig in ["-INT", "-TERM"] {
        let out = temp(&format!("signal{sig}.mcap"));
        let mut child = start_run(&out, 3);
        signal(&child, sig);
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(130), "{sig}");
        let r = Recording::open(&out).unwrap();
        assert!(r.is_complete(), "{sig}: the file has its summary");
        assert!(
            !partial_of(&out).exists(),
            "{sig}: the scratch file was left"
        );
        let all = r.read_all();
        assert!(all.error.is_none(), "{sig}: {:?}", all.error);
        assert!(all.frames.len() >= 3);
    }
}

/// A run of a few frames of the dam break at a tenth of a metre, into `out`.
fn tiny_run(out: &Path) -> std::process::Output {
    sph()
        .args([
            "run",
            "dam-break",
            "--particle-radius",
            "0.1",
            "--duration",
            "0.1",
        ])
        .args(["--quiet", "--checkpoint-every", "0", "--out"])
        .arg(out)
        .output()
        .unwrap()
}

/// Interrupted before its first frame is done, a run leaves an earlier recording at `--out`
/// as it was (it once put frame 0 alone in its place), and its resume still ends whole.
#[test]
fn an_interrupt_in_the_first_frame_leaves_the_earlier_recording() {
    let out = temp("early.mcap");
    let earlier = [b"\x89MCAP0\r\n".as_slice(), b"an earlier recording"].concat();
    std::fs::write(&out, &earlier).unwrap();
    // The reference dam break, 59,319 particles: a frame takes a second or so, frame 0 is
    // written at once.
    let mut child = sph()
        .args([
            "run",
            "dam-break",
            "--particle-radius",
            "0.0125",
            "--duration",
        ])
        .args(["0.0667", "--quiet", "--checkpoint-every", "0", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(300);
    while !Recording::open(&partial_of(&out)).is_ok_and(|r| r.frames().next().is_some()) {
        assert!(Instant::now() < deadline && child.try_wait().unwrap().is_none());
        std::thread::sleep(Duration::from_millis(5));
    }
    signal(&child, "-INT");
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    if !err.contains("before this run's first frame") {
        // The machine finished frame 1 before the signal landed: nothing to check.
        println!("frame 1 was done before the interrupt: {err}");
        return;
    }
    assert_eq!(std::fs::read(&out).unwrap(), earlier);
    // Another scene's frames where the resume looks for its own are refused, not deleted.
    let ours = temp("early-frame-0.mcap");
    std::fs::rename(partial_of(&out), &ours).unwrap();
    let o = tiny_run(&partial_of(&out));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let foreign = std::fs::read(partial_of(&out)).unwrap();
    let resume = || {
        sph()
            .args(["run", "--resume"])
            .arg(out.with_extension("ckpt"))
            .arg("--quiet")
            .output()
            .unwrap()
    };
    let o = resume();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("another scene"), "{err}");
    assert_eq!(std::fs::read(partial_of(&out)).unwrap(), foreign);
    std::fs::rename(&ours, partial_of(&out)).unwrap();
    let o = resume();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = Recording::open(&out).unwrap().read_all();
    assert!(r.error.is_none() && r.frames.len() == 3, "{:?}", r.error);
    assert!(!partial_of(&out).exists());
}

/// A recording reached through a symbolic link is written where the link points, and the
/// link stays a link (writing beside `--out` and renaming put a file in its place), whether
/// or not the file it points to exists yet.
#[cfg(unix)]
#[test]
fn a_recording_behind_a_link_is_written_through_it() {
    let dir = temp("linked");
    std::fs::create_dir_all(&dir).unwrap();
    let (target, link) = (dir.join("runs-today.mcap"), dir.join("latest.mcap"));
    std::fs::write(&target, b"").unwrap();
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let o = tiny_run(&link);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    let r = Recording::open(&target).unwrap().read_all();
    assert!(r.error.is_none() && r.frames.len() == 4, "{:?}", r.error);
    // A link to a file not there yet, by a relative path, creates that file.
    let dangling = dir.join("next.mcap");
    std::os::unix::fs::symlink("later/run.mcap", &dangling).unwrap();
    std::fs::create_dir_all(dir.join("later")).unwrap();
    let o = tiny_run(&dangling);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let kept = std::fs::symlink_metadata(&dangling).unwrap().file_type();
    assert!(kept.is_symlink());
    assert!(Recording::open(&dir.join("later/run.mcap")).is_ok());
}

#[test]
fn sigkill_leaves_frames_that_repair_recovers() {
    let dest = temp("killed.mcap");
    let earlier = [b"\x89MCAP0\r\n".as_slice(), b"an earlier recording"].concat();
    std::fs::write(&dest, &earlier).unwrap();
    let mut child = start_run(&dest, 3);
    // While the run writes its scratch file, nothing replaces it: a repair in place once
    // did, and the run then moved the repaired file, short of the frames since, over its
    // recording. `sph info` says it is being written.
    let under_way = partial_of(&dest);
    let o = sph().arg("repair").arg(&under_way).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("another process is writing"), "{err}");
    let info = sph().arg("info").arg(&under_way).output().unwrap();
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(text.contains("being written by another process"), "{text}");
    child.kill().unwrap();
    child.wait().unwrap();
    // What was at --out is as it was; the frames are in the scratch file.
    assert_eq!(std::fs::read(&dest).unwrap(), earlier);
    let out = partial_of(&dest);
    let damaged = Recording::open(&out).unwrap();
    assert!(!damaged.is_complete());
    let got = damaged.read_all();
    assert!(got.frames.len() >= 3);
    assert!(got.error.is_some(), "an unclosed file is reported");
    drop(damaged);
    // `sph info` shows the frames but fails, naming the damage.
    let info = sph().arg("info").arg(&out).output().unwrap();
    assert_eq!(info.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&info.stderr).contains("truncated"));
    let fixed = temp("killed-fixed.mcap");
    let status = sph()
        .arg("repair")
        .arg(&out)
        .arg("-o")
        .arg(&fixed)
        .status()
        .unwrap();
    assert!(status.success());
    let r = Recording::open(&fixed).unwrap();
    assert!(r.is_complete());
    let back = r.read_all();
    assert!(back.error.is_none());
    assert!(back.frames.len() >= got.frames.len());
    assert!(back.frames[..got.frames.len()] == got.frames[..]);
    assert!(sph().arg("info").arg(&fixed).status().unwrap().success());
}

/// The PLY header's vertex count and property names.
fn ply_header(path: &Path) -> (usize, Vec<String>) {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("a PLY header");
    let header = String::from_utf8_lossy(&bytes[..end]).into_owned();
    let count = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    let names = header
        .lines()
        .filter_map(|l| l.strip_prefix("property float "))
        .map(String::from)
        .collect::<Vec<_>>();
    assert_eq!(
        bytes.len() - end - 11,
        4 * count * names.len(),
        "{}",
        path.display()
    );
    (count, names)
}

#[test]
fn ply_frames_and_the_report_hold_the_recorded_fields_and_the_diffuse_particles() {
    let out = temp("ply.mcap");
    let dir = temp("ply");
    let o = sph()
        .args([
            "run",
            "moving-cylinders",
            "--particle-radius",
            "3",
            "--duration",
            "0.8",
        ])
        .args(["--quiet", "--fields", "position,density", "--out"])
        .arg(&out)
        .arg("--ply")
        .arg(&dir)
        .arg("--report")
        .arg(temp("ply-report.json"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let frames = Recording::open(&out).unwrap().read_all().frames;
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(temp("ply-report.json")).unwrap()).unwrap();
    let entries = report["frames"].as_array().unwrap();
    assert_eq!(entries.len(), frames.len());
    for (e, f) in entries.iter().zip(&frames) {
        let d = &f.stats.diffuse;
        assert_eq!(e["diffuse"]["spray"], d.spray);
        assert_eq!(e["diffuse"]["foam"], d.foam);
        assert_eq!(e["diffuse"]["bubble"], d.bubble);
    }
    let mut diffuse_seen = 0;
    for (k, f) in frames.iter().enumerate() {
        let (n, names) = ply_header(&dir.join(format!("frame_{k:05}.ply")));
        assert_eq!(n, f.fluid.as_ref().unwrap().positions.len());
        assert_eq!(names, ["x", "y", "z", "density"]);
        let d = f.diffuse.as_ref().unwrap();
        let (n, names) = ply_header(&dir.join(format!("diffuse_{k:05}.ply")));
        assert_eq!(n, d.positions.len(), "frame {k}");
        assert_eq!(names, ["x", "y", "z", "vx", "vy", "vz", "lifetime", "kind"]);
        diffuse_seen += n;
    }
    assert!(diffuse_seen > 0, "the run made diffuse particles");
}

#[test]
fn files_that_are_not_recordings_are_named_so() {
    let empty = temp("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let text = temp("text.mcap");
    std::fs::write(&text, b"[simulation]\nparticle_radius = 0.05\n").unwrap();
    let out = temp("never-diffuse.mcap");
    let folder = temp("a-folder.mcap");
    std::fs::create_dir_all(&folder).unwrap();
    // A named pipe: opening it would wait for a writer.
    let fifo = temp("a-pipe.mcap");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    for (file, why) in [
        (&empty, "the file is empty"),
        (&text, "it does not begin with MCAP's magic bytes"),
        (&folder, "it is not a regular file"),
        (&fifo, "it is not a regular file"),
    ] {
        for args in [
            vec!["info".to_string()],
            vec!["repair".to_string()],
            vec![
                "diffuse".to_string(),
                "--output".to_string(),
                out.display().to_string(),
            ],
        ] {
            let o = sph().args(&args).arg(file).output().unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert!(err.contains("is not an MCAP recording"), "{args:?}: {err}");
            assert!(err.contains(why), "{args:?}: {err}");
            assert!(!out.exists(), "{args:?} wrote a file");
        }
    }
    // A valid MCAP file without a frame is not taken for an empty run.
    let frameless = temp("frameless.mcap");
    let meta = sph_io::SceneMeta {
        name: "nothing".into(),
        config: String::new(),
        program_version: String::new(),
    };
    sph_io::Recorder::create(&frameless, &meta, Default::default())
        .unwrap()
        .finish()
        .unwrap();
    let o = sph().arg("info").arg(&frameless).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("holds no frame"));
}

/// A length field damaged inside a record (a metadata record's name, a chunk's compression)
/// is damage named by its record, not a request for up to 4 GiB: the MCAP parser reserved a
/// string's claimed length before reading it, which aborted where memory is limited.
#[test]
fn a_damaged_length_is_named_not_allocated() {
    let good = temp("lengths.mcap");
    assert!(tiny_run(&good).status.success());
    let bytes = std::fs::read(&good).unwrap();
    // The top-level records: opcode, 8-byte length, body.
    let mut at = 8;
    let mut found = Vec::new();
    while at + 9 <= bytes.len() && found.len() < 2 {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        // A metadata record's name length opens its body; a chunk's compression follows 28
        // bytes of times, size and CRC.
        match op {
            0x0C if !found.iter().any(|f: &(u8, usize)| f.0 == op) => found.push((op, at + 9)),
            0x06 if !found.iter().any(|f: &(u8, usize)| f.0 == op) => found.push((op, at + 9 + 28)),
            _ => {}
        }
        at += 9 + len;
    }
    assert_eq!(found.len(), 2, "a metadata record and a chunk");
    for (op, field) in found {
        let bad = temp(&format!("lengths-{op:02x}.mcap"));
        let mut b = bytes.clone();
        b[field..field + 4].copy_from_slice(&0xffff_fff0_u32.to_le_bytes());
        std::fs::write(&bad, &b).unwrap();
        let repaired = temp(&format!("lengths-{op:02x}-repaired.mcap"));
        for cmd in ["info", "repair"] {
            let o = Command::new("sh")
                .arg("-c")
                .arg(format!(
                    "ulimit -v 1000000 && exec \"$0\" {cmd} \"$1\" {} 2>&1",
                    if cmd == "repair" { "-o \"$2\"" } else { "" }
                ))
                .arg(env!("CARGO_BIN_EXE_sph"))
                .arg(&bad)
                .arg(&repaired)
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&o.stdout);
            assert_eq!(o.status.code(), Some(2), "{cmd} {op:#04x}: {text}");
            assert!(
                text.contains("4294967280") && text.contains("overruns"),
                "{cmd} {op:#04x}: {text}"
            );
        }
    }
}

#[test]
fn bad_input_is_refused_and_writes_nothing() {
    let out = temp("never.mcap");
    for args in [
        vec!["run", "no-such-scene"],
        vec!["run", "dam-break", "--fields", "position,colour"],
        vec!["run", "dam-break", "--particle-radius=-1"],
        vec!["run", "dam-break", "--duration", "0"],
        vec!["run", "dam-break", "--fps", "nan"],
    ] {
        let o = sph().args(&args).arg("--out").arg(&out).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.starts_with("error:"), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote a file");
    }
    let o = sph()
        .args(["run", "dam-break", "--fields", "position,colour"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("colour"));
    let o = sph()
        .args(["run", "dam-break", "--particle-radius=-1"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("`--particle-radius`"));
    // A file that is not a recording.
    let junk = temp("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let o = sph().arg("info").arg(&junk).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let o = sph().arg("repair").arg(&junk).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(std::fs::read(&junk).unwrap(), b"not an mcap file at all");
}

/// No output of a command replaces its input, another of its outputs or a file of another
/// kind, and a finished run deletes no checkpoint it did not write. (Each of these once lost
/// a file: `--out scene.toml` wrote the recording over the scene, a run too short for a
/// checkpoint deleted whatever lay at the checkpoint's path, `sph diffuse X.partial -o X`
/// used its input as its scratch file.)
#[test]
fn outputs_never_replace_inputs_or_files_of_another_kind() {
    let dir = temp("outputs");
    std::fs::create_dir_all(&dir).unwrap();
    let scene = dir.join("s.toml");
    let text = String::from_utf8(
        sph()
            .args(["scene", "moving-cylinders"])
            .output()
            .unwrap()
            .stdout,
    )
    .unwrap()
    .replace("particle_radius = 1.0", "particle_radius = 3.0");
    let text = text
        .lines()
        .map(|l| {
            if l.starts_with("duration") {
                "duration = 0.1"
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&scene, &text).unwrap();
    let p = |name: &str| dir.join(name).to_string_lossy().into_owned();
    let s = scene.to_string_lossy().into_owned();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--out".into(), s.clone()], "--out"),
        (
            vec![
                "--out".into(),
                p("a.mcap"),
                "--checkpoint".into(),
                p("a.mcap"),
            ],
            "same file",
        ),
        (
            vec![
                "--out".into(),
                p("b.mcap"),
                "--checkpoint".into(),
                s.clone(),
            ],
            "--checkpoint",
        ),
        (
            vec!["--out".into(), p("c.mcap"), "--report".into(), p("c.mcap")],
            "same file",
        ),
        (
            vec!["--out".into(), p("d.mcap"), "--report".into(), s.clone()],
            "--report",
        ),
        (
            vec![
                "--out".into(),
                p("e.mcap"),
                "--report".into(),
                p("no/r.json"),
            ],
            "does not exist",
        ),
        // Another program's JSON file (any file starting with `{` was overwritten).
        (
            vec![
                "--out".into(),
                p("k.mcap"),
                "--report".into(),
                p("theirs.json"),
            ],
            "is not a JSON report",
        ),
        // Spelled another way before either exists; the resumed run's own scratch file.
        (
            vec![
                "--out".into(),
                p("h.mcap"),
                "--checkpoint".into(),
                p("sub/../h.mcap"),
            ],
            "same file",
        ),
        (
            vec![
                "--out".into(),
                p("i.mcap"),
                "--checkpoint".into(),
                p("i.mcap.partial"),
            ],
            "scratch",
        ),
    ];
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    std::fs::write(dir.join("theirs.json"), "{\"theirs\": true}").unwrap();
    for (args, named) in cases {
        let o = sph()
            .args(["run", &s, "--quiet"])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(named), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read_to_string(&scene).unwrap(), text);
    assert_eq!(
        std::fs::read_to_string(dir.join("theirs.json")).unwrap(),
        "{\"theirs\": true}"
    );
    for name in [
        "a.mcap", "b.mcap", "c.mcap", "d.mcap", "e.mcap", "h.mcap", "i.mcap", "k.mcap",
    ] {
        assert!(!dir.join(name).exists(), "{name} was written");
    }
    // Into `--ply`: no other output among its frame files, and no file of another kind
    // under one of their names (a run once went to its end and then lost its recording to
    // the clash, wrote a frame over its report, or deleted a frame with its checkpoint).
    let ply = p("ply");
    for (flag, name) in [
        ("--out", "frame_00003.ply"),
        ("--report", "frame_00001.ply"),
        ("--checkpoint", "diffuse_00002.ply"),
    ] {
        let mut args: Vec<String> = vec![s.clone(), "--ply".into(), ply.clone()];
        if flag != "--out" {
            args.extend(["--out".into(), p("j.mcap")]);
        }
        args.extend([flag.into(), format!("{ply}/{name}")]);
        let o = sph().args(["run", "--quiet"]).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag}: {err}");
        assert!(err.contains("frame files --ply writes"), "{flag}: {err}");
    }
    std::fs::create_dir_all(dir.join("ply")).unwrap();
    std::fs::write(dir.join("ply/frame_00001.ply"), "mine").unwrap();
    let o = sph()
        .args(["run", &s, "--quiet", "--out", &p("j.mcap"), "--ply", &ply])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("not a PLY point cloud"), "{err}");
    assert_eq!(
        std::fs::read_to_string(dir.join("ply/frame_00001.ply")).unwrap(),
        "mine"
    );
    assert!(!dir.join("j.mcap").exists());
    // A file of another kind at the checkpoint's path stops the run before it starts; an
    // earlier checkpoint there is left alone by a run that writes none (3 frames, fewer
    // than --checkpoint-every).
    std::fs::write(dir.join("f.ckpt"), "notes").unwrap();
    let o = sph()
        .args(["run", &s, "--quiet", "--out", &p("f.mcap")])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        std::fs::read_to_string(dir.join("f.ckpt")).unwrap(),
        "notes"
    );
    let o = sph()
        .args(["run", &s, "--quiet", "--out", &p("g.mcap")])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let old = [b"SPHCKPT1".as_slice(), b"an older run's"].concat();
    std::fs::write(dir.join("g.ckpt"), &old).unwrap();
    let o = sph()
        .args(["run", &s, "--quiet", "--out", &p("g.mcap")])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(dir.join("g.ckpt")).unwrap(), old);
    // The offline pass and repair: never into their input's scratch name, never over a
    // scene file.
    let rec = dir.join("g.mcap");
    let copy = dir.join("g.mcap.partial");
    std::fs::copy(&rec, &copy).unwrap();
    let o = sph()
        .arg("diffuse")
        .arg(&copy)
        .arg("-o")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(copy.exists(), "the input was consumed");
    // Nor over the input itself, however it is spelled (it replaced the recording's own
    // `/diffuse` channel).
    let before = std::fs::read(&rec).unwrap();
    let o = sph()
        .arg("diffuse")
        .arg(&rec)
        .arg("-o")
        .arg(dir.join("sub/../g.mcap"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--output") && err.contains("input"), "{err}");
    assert_eq!(
        std::fs::read(&rec).unwrap(),
        before,
        "the input was rewritten"
    );
    for cmd in ["diffuse", "repair"] {
        let o = sph()
            .arg(cmd)
            .arg(&rec)
            .arg("-o")
            .arg(&scene)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{cmd}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("not an MCAP recording"));
    }
    assert_eq!(std::fs::read_to_string(&scene).unwrap(), text);
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// Where every frame is one step, the offline pass sees the fluid the live pass saw and
/// reproduces its `/diffuse` channel exactly, with either solver: the recording holds the
/// velocities the particles moved with, which eq. 23 and the emitters' earlier places use.
/// (It recorded DFSPH's own velocities, which keep only part of the density correction, and
/// the offline pass of a DFSPH run emitted 5 particles in the first step where the live
/// run emitted 37.)
#[test]
fn offline_diffuse_rerun_of_one_step_frames_matches_the_live_run() {
    // Frames shorter than either solver's steps (WCSPH's about 0.7 ms here).
    for (solver, fps) in [("wcsph", "2000"), ("dfsph", "1000")] {
        let src = temp(&format!("offline-live-{solver}.mcap"));
        let o = sph()
            .args(["run", "dam-break", "--particle-radius", "0.04"])
            .args(["--duration", "0.4", "--fps", fps, "--solver", solver])
            .args(["--quiet", "--k-max", "400", "--out"])
            .arg(&src)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let live = Recording::open(&src).unwrap().read_all();
        let steps: Vec<u64> = live.frames.iter().skip(1).map(|f| f.stats.steps).collect();
        assert!(
            steps.iter().all(|&n| n == 1),
            "{solver}: steps a frame {steps:?}"
        );
        let out = temp(&format!("offline-rerun-{solver}.mcap"));
        let o = sph()
            .arg("diffuse")
            .arg(&src)
            .arg("-o")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let rerun = Recording::open(&out).unwrap().read_all();
        assert_eq!(rerun.frames.len(), live.frames.len());
        let emitted: usize = live
            .frames
            .iter()
            .map(|f| f.diffuse.as_ref().map_or(0, |d| d.positions.len()))
            .max()
            .unwrap();
        assert!(
            emitted > 100,
            "{solver}: {emitted} diffuse particles at most"
        );
        for (k, (a, b)) in rerun.frames.iter().zip(&live.frames).enumerate() {
            assert!(
                a.diffuse == b.diffuse,
                "{solver}: frame {k}'s /diffuse differs"
            );
        }
    }
}

#[test]
fn offline_diffuse_rerun_rewrites_only_the_diffuse_channel() {
    let src = temp("offline-src.mcap");
    let status = sph()
        .args([
            "run",
            "dam-break",
            "--particle-radius",
            "0.04",
            "--duration",
            "0.7",
            "--quiet",
        ])
        .args(["--diffuse-rule", "none"])
        .arg("--out")
        .arg(&src)
        .status()
        .unwrap();
    assert!(status.success());
    let original = Recording::open(&src).unwrap().read_all();
    assert!(original.frames.iter().all(|f| f.diffuse.is_none()));
    let rerun = |out: &Path| {
        let o = sph()
            .arg("diffuse")
            .arg(&src)
            .arg("-o")
            .arg(out)
            .args(["--k-max", "200", "--energy", "0.5,3"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        Recording::open(out).unwrap().read_all()
    };
    let a = rerun(&temp("offline-a.mcap"));
    // A scratch file that a re-run killed by SIGKILL left beside its output goes with the
    // next re-run there.
    let mut child = std::process::Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let stale = temp(&format!("offline-b.mcap.{dead}.tmp"));
    std::fs::write(&stale, b"\x89MCAP0\r\ncut short").unwrap();
    let b = rerun(&temp("offline-b.mcap"));
    assert!(
        !stale.exists() || Path::new(&format!("/proc/{dead}")).exists(),
        "{} is left",
        stale.display()
    );
    assert!(a.complete && a.error.is_none());
    assert_eq!(a.frames.len(), original.frames.len());
    for (new, old) in a.frames.iter().zip(&original.frames) {
        assert!(new.fluid == old.fluid, "the fluid is copied unchanged");
        assert_eq!(new.time_ns, old.time_ns);
        assert!(new.diffuse.is_some());
    }
    let live: usize = a
        .frames
        .iter()
        .map(|f| f.diffuse.as_ref().unwrap().positions.len())
        .max()
        .unwrap();
    assert!(live > 0, "the re-run emitted diffuse particles");
    // Timings differ between runs; the particles must not.
    let diffuse = |r: &sph_io::Recovered| {
        r.frames
            .iter()
            .map(|f| f.diffuse.clone())
            .collect::<Vec<_>>()
    };
    assert!(diffuse(&a) == diffuse(&b), "the re-run is deterministic");

    // A positions-only recording cannot drive the diffuse pass.
    let bare = temp("offline-bare.mcap");
    assert!(
        sph()
            .args([
                "run",
                "dam-break",
                "--particle-radius",
                "0.05",
                "--duration",
                "0.1",
                "--quiet"
            ])
            .args(["--fields", "position"])
            .arg("--out")
            .arg(&bare)
            .status()
            .unwrap()
            .success()
    );
    let out = temp("offline-never.mcap");
    let o = sph()
        .arg("diffuse")
        .arg(&bare)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("velocit"));
    assert!(!out.exists());
}
