//! Where the tools write: a scratch name beside a destination, written first and renamed
//! onto it, so a destination never holds half a file; and which destinations may be
//! replaced, so no command overwrites a file that is not its own kind.

use std::io::Read;
use std::path::{Path, PathBuf};

/// A path beside `dest` that no file holds: `dest` with `.<process id>.tmp`, and a counter
/// after it if that is taken (never an input of the command, which exists).
pub fn scratch_path(dest: &Path) -> PathBuf {
    let pid = std::process::id();
    let mut path = beside(dest, &format!(".{pid}.tmp"));
    let mut k = 1;
    while path.exists() {
        path = beside(dest, &format!(".{pid}.tmp.{k}"));
        k += 1;
    }
    path
}

/// Removes the scratch files beside `dest` ([`scratch_path`]'s names, `.<pid>.tmp` and
/// `.<pid>.tmp.<k>`) that a process killed outright left (SIGKILL, a power cut: no chance to
/// remove its own): those whose process no longer runs and that no process holds locked (a
/// [`crate::Recorder`] locks the file it writes), other than the `inputs` of the command
/// (a killed run's scratch recording is a readable partial one, which `sph repair` may be
/// recovering). Called once a command has written `dest`, never while checking it, so a
/// refused command removes nothing. Only where a process's liveness can be read (`/proc` on
/// Linux, in this process's view: a process of another PID namespace looks gone, so only
/// unlocked files are taken); elsewhere nothing is removed. Errors are ignored: a file that
/// cannot be removed stays as it was.
pub fn remove_stale_scratch(dest: &Path, inputs: &[&Path]) {
    #[cfg(target_os = "linux")]
    {
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            let Some((pid, k)) = name.to_str().and_then(scratch_pid) else {
                continue;
            };
            let path = entry.path();
            // The name must be exactly one `scratch_path(dest)` gives for that process.
            let suffix = match k {
                Some(k) => format!(".{pid}.tmp.{k}"),
                None => format!(".{pid}.tmp"),
            };
            let matches = beside(dest, &suffix).file_name() == Some(name.as_os_str());
            if !matches
                || inputs.iter().any(|i| same_file(i, &path))
                || pid == std::process::id()
                || Path::new("/proc").join(pid.to_string()).exists()
                || !entry.file_type().is_ok_and(|t| t.is_file())
            {
                continue;
            }
            let unlocked = std::fs::File::open(&path).is_ok_and(|f| f.try_lock().is_ok());
            if unlocked {
                std::fs::remove_file(&path).ok();
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (dest, inputs);
}

/// The process id and counter in a scratch file's name, `….<pid>.tmp` or `….<pid>.tmp.<k>`.
#[cfg(target_os = "linux")]
fn scratch_pid(name: &str) -> Option<(u32, Option<&str>)> {
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    let (stem, k) = match name.rsplit_once(".tmp.") {
        Some((stem, k)) if digits(k) => (stem, Some(k)),
        _ => (name.strip_suffix(".tmp")?, None),
    };
    let (_, pid) = stem.rsplit_once('.')?;
    if !digits(pid) {
        return None;
    }
    Some((pid.parse().ok()?, k))
}

/// Writes `bytes` to `dest` under a scratch name beside it ([`scratch_path`]) and renames
/// that into place, so `dest` holds either its old contents or all of `bytes`; the scratch
/// file is removed if either fails.
pub fn write_replacing(dest: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = scratch_path(dest);
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, dest));
    if written.is_err() {
        std::fs::remove_file(&tmp).ok();
    }
    written
}

/// `dest` with `suffix` after its file name. A name too long to take it (a file name holds
/// at most 255 bytes) is shortened first, always the same way, and marked with a hash of the
/// whole name, so that a destination with the longest name the system allows still has its
/// scratch and partial files, and two such names that differ only at their ends do not share
/// them.
pub fn beside(dest: &Path, suffix: &str) -> PathBuf {
    const NAME_MAX: usize = 255;
    let Some(name) = dest.file_name() else {
        let mut path = dest.as_os_str().to_owned();
        path.push(suffix);
        return PathBuf::from(path);
    };
    let mut name = name.to_owned();
    if name.len() + suffix.len() > NAME_MAX {
        let lossy = name.to_string_lossy().into_owned();
        // FNV-1a over the whole name: the same name always gives the same mark.
        let hash = lossy.bytes().fold(0x811c_9dc5_u32, |h, b| {
            (h ^ b as u32).wrapping_mul(0x0100_0193)
        });
        let mark = format!("~{hash:08x}");
        let mut keep = NAME_MAX
            .saturating_sub(suffix.len() + mark.len())
            .min(lossy.len());
        while !lossy.is_char_boundary(keep) {
            keep -= 1;
        }
        name = format!("{}{mark}", &lossy[..keep]).into();
    }
    name.push(suffix);
    dest.with_file_name(name)
}

/// Where a file written at `path` belongs: `path` itself, or, if it is a symbolic link, the
/// file it points to (followed through further links, existing or not), so that writing
/// beside it and renaming replaces that file and keeps the link. Fails on a loop of links.
pub fn through_links(path: &Path) -> Result<PathBuf, String> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let target = std::fs::read_link(&p)
                    .map_err(|e| format!("{}: cannot read the link: {e}", p.display()))?;
                p = match p.parent() {
                    Some(dir) if target.is_relative() => dir.join(target),
                    _ => target,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(format!(
        "{}: too many levels of symbolic links (a loop?)",
        path.display()
    ))
}

/// Whether `a` and `b` name the same file: the same file on disk when both exist (hard links
/// included), otherwise the same path once the folder that holds each is resolved (`..` and
/// symbolic links), so `sub/../a.mcap` and `a.mcap` are one file before either exists.
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    if let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(b)) {
        use std::os::unix::fs::MetadataExt;
        return (x.dev(), x.ino()) == (y.dev(), y.ino());
    }
    resolved(a) == resolved(b)
}

/// `path` with its folder resolved: the file itself if it exists, else its canonical folder
/// joined with its name, else the absolute path as written.
fn resolved(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = path.canonicalize() {
        return Some(p);
    }
    let name = path.file_name()?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    match parent.canonicalize() {
        Ok(dir) => Some(dir.join(name)),
        Err(_) => std::path::absolute(path).ok(),
    }
}

/// Checks that `dest` may be replaced by a file whose contents start with `magic`: its
/// folder exists and takes new files (one is created beside it and removed), and it does
/// not exist, is empty, or already starts with `magic` (an earlier output of the same kind,
/// damaged or not). Otherwise names what is there: a directory, or a file of another kind
/// (a scene file given as `--out`, say), which is never overwritten.
pub fn check_replaceable(dest: &Path, magic: &[u8], kind: &str) -> Result<(), String> {
    // `dir/` names a folder, though `Path` reads it as the file `dir`.
    if dest
        .as_os_str()
        .to_string_lossy()
        .ends_with(std::path::is_separator)
    {
        return Err(format!(
            "{} names a folder: give a file name",
            dest.display()
        ));
    }
    let parent = dest.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = parent.filter(|p| !p.is_dir()) {
        let what = if dir.exists() {
            "is not a directory"
        } else {
            "does not exist"
        };
        return Err(format!(
            "cannot write {}: {} {what}",
            dest.display(),
            dir.display()
        ));
    }
    let meta = match std::fs::metadata(dest) {
        Ok(meta) => meta,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return probe_folder(dest),
        // A name too long, say: the file could not be written either.
        Err(e) => return Err(format!("cannot write {}: {e}", dest.display())),
    };
    if meta.is_dir() {
        return Err(format!("{} is a directory", dest.display()));
    }
    if !meta.is_file() {
        return Err(format!("{} is not a regular file", dest.display()));
    }
    let mut head = Vec::with_capacity(magic.len());
    std::fs::File::open(dest)
        .and_then(|f| f.take(magic.len() as u64).read_to_end(&mut head))
        .map_err(|e| format!("{}: {e}", dest.display()))?;
    if head.is_empty() || head == magic {
        probe_folder(dest)
    } else {
        Err(format!(
            "{} exists and is not {kind}: it is not overwritten",
            dest.display()
        ))
    }
}

/// Checks that a file can be created beside `dest` (where its scratch file will be) and
/// under its own name, by creating and removing one: a read-only folder or a name the file
/// system refuses is found before a run, not when its output is written.
fn probe_folder(dest: &Path) -> Result<(), String> {
    let probe = scratch_path(dest);
    std::fs::File::create_new(&probe)
        .map_err(|e| format!("cannot write beside {}: {e}", dest.display()))?;
    std::fs::remove_file(&probe).ok();
    if !dest.exists() {
        std::fs::File::create_new(dest)
            .map_err(|e| format!("cannot write {}: {e}", dest.display()))?;
        std::fs::remove_file(dest).ok();
    }
    Ok(())
}

/// [`check_replaceable`] for a JSON file this program writes: an existing one must also hold
/// a JSON object for which `ours` holds. (Any file that starts with `{` once passed, so a
/// `--report` naming another program's JSON file overwrote it.) This program writes such
/// files whole under a scratch name, so one of its own is never cut short.
pub fn check_json_replaceable(
    dest: &Path,
    ours: impl Fn(&serde_json::Map<String, serde_json::Value>) -> bool,
    kind: &str,
) -> Result<(), String> {
    check_replaceable(dest, b"{", kind)?;
    let Ok(bytes) = std::fs::read(dest) else {
        return Ok(());
    };
    let is_ours = bytes.is_empty()
        || serde_json::from_slice::<serde_json::Value>(&bytes)
            .ok()
            .and_then(|v| v.as_object().map(&ours))
            .unwrap_or(false);
    if is_ours {
        Ok(())
    } else {
        Err(format!(
            "{} exists and is not {kind}: it is not overwritten",
            dest.display()
        ))
    }
}

/// [`check_replaceable`] for an MCAP recording, which must also be this program's (its
/// header names `sph-io` as its library; a file cut short before its header ends counts as
/// ours) and not be one a recorder is writing ([`check_not_being_written`]). Another
/// program's MCAP file, which has the same magic, was once overwritten.
pub fn check_recording_replaceable(dest: &Path) -> Result<(), String> {
    check_replaceable(dest, mcap::MAGIC, "an MCAP recording")?;
    check_own_recording(dest)?;
    check_not_being_written(dest)
}

/// The library name a [`crate::Recorder`]'s header starts with.
pub(crate) const LIBRARY: &str = "sph-io ";

/// Refuses an MCAP file whose header names another library than this program's: rewritten
/// in place (`sph repair` without `-o`), its other channels, attachments and metadata would
/// be lost. A file whose header cannot be read (cut short) passes.
pub fn check_own_recording(path: &Path) -> Result<(), String> {
    match recording_library(path) {
        Some(library) if !library.starts_with(LIBRARY) => Err(format!(
            "{} is an MCAP recording of another program (its header names `{library}`): it is \
             left as it is",
            path.display()
        )),
        _ => Ok(()),
    }
}

/// The library named by the header record of the MCAP file at `path`, if the file holds a
/// whole one: after the magic, opcode 0x01, its length, then the profile and the library,
/// each a 32-bit length and UTF-8 bytes.
fn recording_library(path: &Path) -> Option<String> {
    let mut head = Vec::new();
    std::fs::File::open(path)
        .ok()?
        .take(64 * 1024)
        .read_to_end(&mut head)
        .ok()?;
    let rest = head.strip_prefix(mcap::MAGIC)?;
    let (&opcode, rest) = rest.split_first()?;
    let len = u64::from_le_bytes(rest.get(..8)?.try_into().ok()?);
    let record = rest.get(8..8_usize.checked_add(usize::try_from(len).ok()?)?)?;
    if opcode != 0x01 {
        return None;
    }
    let string = |at: usize| -> Option<(&[u8], usize)> {
        let n = u32::from_le_bytes(record.get(at..at + 4)?.try_into().ok()?) as usize;
        Some((record.get(at + 4..at + 4 + n)?, at + 4 + n))
    };
    let (_, after_profile) = string(0)?;
    let (library, _) = string(after_profile)?;
    Some(String::from_utf8_lossy(library).into_owned())
}

/// Refuses a file that a [`crate::Recorder`] is writing (it holds an advisory lock on it until
/// it is finished): replaced under a running run — its `.partial` file repaired in place, say
/// — the run went on writing into the unlinked file and then moved the replacement over its
/// recording, losing the frames since. A file that does not exist passes.
pub fn check_not_being_written(path: &Path) -> Result<(), String> {
    let Ok(file) = std::fs::File::open(path) else {
        return Ok(());
    };
    match file.try_lock_shared() {
        Ok(()) => Ok(()),
        Err(std::fs::TryLockError::WouldBlock) => Err(format!(
            "{}: another process is writing this recording",
            path.display()
        )),
        // A file system without locks: nothing to learn.
        Err(std::fs::TryLockError::Error(_)) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_absent_empty_or_same_kind_files_are_replaceable() {
        let dir = std::env::temp_dir().join(format!("sph-io-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (scene, rec, empty) = (dir.join("s.toml"), dir.join("r.mcap"), dir.join("e"));
        std::fs::write(&scene, "name = \"x\"\n").unwrap();
        std::fs::write(&rec, [mcap::MAGIC, b"rest"].concat()).unwrap();
        std::fs::write(&empty, b"").unwrap();
        assert!(check_recording_replaceable(&dir.join("absent.mcap")).is_ok());
        assert!(check_recording_replaceable(&rec).is_ok());
        assert!(check_recording_replaceable(&empty).is_ok());
        let e = check_recording_replaceable(&scene).unwrap_err();
        assert!(e.contains("s.toml") && e.contains("not an MCAP"), "{e}");
        assert!(
            check_recording_replaceable(&dir)
                .unwrap_err()
                .contains("directory")
        );
        let folder = PathBuf::from(format!("{}/", dir.join("later").display()));
        assert!(
            check_recording_replaceable(&folder)
                .unwrap_err()
                .contains("names a folder")
        );
        let nowhere = dir.join("missing").join("x.mcap");
        assert!(
            check_recording_replaceable(&nowhere)
                .unwrap_err()
                .contains("does not exist")
        );
        // Another program's MCAP file is not overwritten; one this program wrote, or one cut
        // short in its header, is.
        let write = |path: &Path, library: &str| {
            let file = std::fs::File::create(path).unwrap();
            let mut w = mcap::WriteOptions::new()
                .library(library)
                .create(std::io::BufWriter::new(file))
                .unwrap();
            w.finish().unwrap();
        };
        let (foreign, own) = (dir.join("foreign.mcap"), dir.join("own.mcap"));
        write(&foreign, "rosbag2");
        write(&own, &format!("{LIBRARY}0.0.1"));
        let e = check_recording_replaceable(&foreign).unwrap_err();
        assert!(
            e.contains("another program") && e.contains("`rosbag2`"),
            "{e}"
        );
        // Nor repaired in place (its other channels would be lost): a recording with a frame
        // whose header names another library.
        let framed = dir.join("framed.mcap");
        let meta = crate::SceneMeta {
            name: "x".into(),
            config: String::new(),
            program_version: String::new(),
        };
        let mut recorder = crate::Recorder::create(&framed, &meta, Default::default()).unwrap();
        recorder
            .write_frame(&crate::Frame {
                fluid: Some(crate::FluidFrame {
                    positions: vec![[0.0; 3]],
                    velocities: None,
                    densities: None,
                    pressures: None,
                }),
                ..Default::default()
            })
            .unwrap();
        recorder.finish().unwrap();
        let mut bytes = std::fs::read(&framed).unwrap();
        let at = bytes
            .windows(LIBRARY.len())
            .position(|w| w == LIBRARY.as_bytes())
            .unwrap();
        bytes[at..at + 6].copy_from_slice(b"rosbag");
        std::fs::write(&framed, &bytes).unwrap();
        let e = crate::reader::repair(&framed, &framed)
            .unwrap_err()
            .to_string();
        assert!(e.contains("another program"), "{e}");
        assert_eq!(std::fs::read(&framed).unwrap(), bytes);
        assert!(check_recording_replaceable(&own).is_ok());
        let cut = std::fs::read(&own).unwrap();
        std::fs::write(&foreign, &cut[..cut.len().min(20)]).unwrap();
        assert!(check_recording_replaceable(&foreign).is_ok());
        // A header length that overflows: not a header this program wrote, nor a panic.
        let huge = [mcap::MAGIC, &[0x01], &u64::MAX.to_le_bytes()].concat();
        std::fs::write(&foreign, huge).unwrap();
        assert!(check_recording_replaceable(&foreign).is_ok());
        let tmp = scratch_path(&rec);
        assert!(!tmp.exists() && tmp.parent() == rec.parent());
        // The longest name a file may have still has a scratch file beside it.
        let long = dir.join(format!("{}.mcap", "é".repeat(125)));
        std::fs::write(&long, b"").unwrap();
        let beside_long = scratch_path(&long);
        std::fs::write(&beside_long, b"").unwrap();
        assert!(beside_long.parent() == long.parent() && beside_long != long);
        assert_eq!(beside(&long, ".partial"), beside(&long, ".partial"));
        let other = dir.join(format!("{}.mcax", "é".repeat(125)));
        assert_ne!(beside(&long, ".partial"), beside(&other, ".partial"));
        std::fs::write(&tmp, b"").unwrap();
        let next = scratch_path(&rec);
        assert!(next != tmp && !next.exists());
        // A killed process's scratch files are removed, not a live one's nor a locked one's
        // nor other files.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let left = [".tmp", ".tmp.3"].map(|s| beside(&rec, &format!(".{dead}{s}")));
        let (locked, foreign) = (
            beside(&rec, &format!(".{}.tmp", dead + 1_000_000)),
            beside(&rec, &format!(".{dead}x.tmp")),
        );
        let odd = dir.join(format!("a.tmp.mcap.{dead}.tmp"));
        for p in left.iter().chain([&locked, &foreign, &odd]) {
            std::fs::write(p, b"").unwrap();
        }
        let lock = std::fs::File::open(&locked).unwrap();
        lock.lock().unwrap();
        if !std::path::Path::new(&format!("/proc/{dead}")).exists() {
            // Not while a destination is only checked or its scratch name chosen.
            scratch_path(&rec);
            assert!(check_recording_replaceable(&rec).is_ok());
            assert!(left.iter().all(|p| p.exists()), "{left:?}");
            // Not a command's own input.
            remove_stale_scratch(&rec, &[&left[0]]);
            assert!(left[0].exists() && !left[1].exists());
            remove_stale_scratch(&rec, &[]);
            assert!(left.iter().all(|p| !p.exists()), "{left:?}");
            assert!(tmp.exists() && locked.exists() && foreign.exists() && odd.exists());
            remove_stale_scratch(&dir.join("a.tmp.mcap"), &[]);
            assert!(!odd.exists());
        }
        drop(lock);
        assert!(same_file(&rec, &dir.join(".").join("r.mcap")));
        assert!(!same_file(&rec, &scene));
        // Not yet written, spelled through `..`; and a hard link.
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        assert!(same_file(
            &dir.join("new.mcap"),
            &dir.join("sub/../new.mcap")
        ));
        assert!(!same_file(&dir.join("new.mcap"), &dir.join("sub/new.mcap")));
        std::fs::hard_link(&scene, dir.join("link.toml")).unwrap();
        assert!(same_file(&scene, &dir.join("link.toml")));
        // Links are followed to the file they name, existing or not; a loop is refused.
        #[cfg(unix)]
        {
            use std::os::unix::fs::symlink;
            symlink("sub/later.mcap", dir.join("dangling.mcap")).unwrap();
            symlink("dangling.mcap", dir.join("twice.mcap")).unwrap();
            assert_eq!(
                through_links(&dir.join("twice.mcap")).unwrap(),
                dir.join("sub/later.mcap")
            );
            assert_eq!(through_links(&rec).unwrap(), rec);
            symlink("loop-b", dir.join("loop-a")).unwrap();
            symlink("loop-a", dir.join("loop-b")).unwrap();
            assert!(
                through_links(&dir.join("loop-a"))
                    .unwrap_err()
                    .contains("loop")
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
