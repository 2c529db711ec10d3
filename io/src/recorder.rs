//! Writing a run to MCAP: one message per channel per output frame, zstd-compressed chunks,
//! a chunk closed and flushed after every frame.
//!
//! Memory stays bounded however long the run: a frame is encoded, compressed and written
//! before the next. Closing a chunk per frame means that a process killed at any moment
//! leaves a file whose frames up to the last complete one are readable
//! ([`crate::reader::Recording`] recovers them, [`crate::reader::repair`] makes the file whole).

use crate::channels::{self, BODIES, DIFFUSE, FLUID, SCENE_METADATA, STATS, STATS_SCHEMA, TF};
use crate::frame::{FRAME_TOPICS, FluidFields, Frame};
use foxglove::Encode;
use foxglove::messages::{FrameTransforms, PointCloud, SceneUpdate};
use mcap::records::{MessageHeader, Metadata};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What a recording failed at.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created or written.
    #[error("{path}: {cause}")]
    Io {
        /// The recording's path.
        path: PathBuf,
        /// The cause (in the message, not a separate source, so that it is printed once).
        cause: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{path}: {cause}")]
    Mcap {
        /// The recording's path.
        path: PathBuf,
        /// The cause (in the message, not a separate source, so that it is printed once).
        cause: mcap::McapError,
    },
    /// A frame that cannot be recorded as given: nothing of it is written.
    #[error("frame {frame}: {reason}")]
    Frame {
        /// The frame's number (`FrameStats::frame`).
        frame: u64,
        /// What is wrong with it.
        reason: String,
    },
    /// The background writer stopped (after an error, reported by `finish`).
    #[error("the recording thread has stopped")]
    Stopped,
}

/// The scene a recording holds, stored in its `scene` metadata record.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneMeta {
    /// The scene's name (a preset or file name).
    pub name: String,
    /// The full scene configuration (TOML or JSON text).
    pub config: String,
    /// The version of the program that made the recording.
    pub program_version: String,
}

impl SceneMeta {
    pub(crate) fn to_map(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("name".to_string(), self.name.clone()),
            ("config".to_string(), self.config.clone()),
            ("program_version".to_string(), self.program_version.clone()),
        ])
    }

    pub(crate) fn from_map(map: &BTreeMap<String, String>) -> Self {
        let get = |k: &str| map.get(k).cloned().unwrap_or_default();
        Self {
            name: get("name"),
            config: get("config"),
            program_version: get("program_version"),
        }
    }
}

/// How to record.
#[derive(Clone, Copy, Debug)]
pub struct RecordOptions {
    /// The fluid columns to keep.
    pub fields: FluidFields,
    /// zstd level (1–19; 0 is zstd's default, 3).
    pub compression_level: u32,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            fields: FluidFields::ALL,
            compression_level: 0,
        }
    }
}

/// What a finished recording holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecordSummary {
    /// Frames written.
    pub frames: u64,
    /// Size of the file (bytes).
    pub bytes: u64,
    /// Fluid points written, summed over frames.
    pub fluid_points: u64,
    /// Wall time spent encoding, compressing and writing.
    pub write_time: Duration,
}

impl RecordSummary {
    /// File bytes per fluid point per frame (after compression, all channels included).
    pub fn bytes_per_fluid_point(&self) -> f64 {
        self.bytes as f64 / self.fluid_points.max(1) as f64
    }
}

struct Channels {
    fluid: u16,
    diffuse: u16,
    bodies: u16,
    stats: u16,
    tf: u16,
}

/// A recording being written, on the caller's thread. See [`BackgroundRecorder`] to move
/// the work off the simulation thread.
pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: Channels,
    options: RecordOptions,
    /// The last sequence number of each channel, by channel id: MCAP numbers messages per
    /// channel, so a recording filtered by channel keeps consecutive numbers.
    sequences: Vec<u32>,
    frames: u64,
    /// The number of the last frame written.
    /// The last frame's number and time.
    last_frame: Option<(u64, u64)>,
    /// Which of `/fluid`, `/diffuse` and `/bodies` the first frame held.
    first_channels: Option<[bool; 3]>,
    fluid_points: u64,
    write_time: Duration,
    buf: Vec<u8>,
}

impl Recorder {
    /// Creates (or truncates) the file at `path` and writes the header, the channels and the
    /// `scene` metadata record. The file stays locked (an advisory lock) until the recorder is
    /// finished or dropped; one that another recorder holds is refused and left as it is.
    pub fn create(
        path: &Path,
        scene: &SceneMeta,
        options: RecordOptions,
    ) -> Result<Self, RecordError> {
        let io_err = |source| RecordError::Io {
            path: path.to_path_buf(),
            cause: source,
        };
        let mcap_err = |source| RecordError::Mcap {
            path: path.to_path_buf(),
            cause: source,
        };
        // Locked before it is emptied: another run writing the same file keeps it.
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(io_err)?;
        file.try_lock().map_err(|e| {
            io_err(match e {
                std::fs::TryLockError::WouldBlock => std::io::Error::new(
                    std::io::ErrorKind::ResourceBusy,
                    "another process is writing this file",
                ),
                std::fs::TryLockError::Error(e) => e,
            })
        })?;
        file.set_len(0).map_err(io_err)?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.compression_level)
            .compression_threads(0)
            .profile("")
            .library(format!(
                "{}{}",
                crate::files::LIBRARY,
                env!("CARGO_PKG_VERSION")
            ))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_err)?;
        let mut schema_of = |schema: Option<foxglove::Schema>| -> Result<u16, RecordError> {
            let s = schema.expect("foxglove message types carry their schema");
            writer
                .add_schema(&s.name, &s.encoding, &s.data)
                .map_err(mcap_err)
        };
        let cloud = schema_of(PointCloud::get_schema())?;
        let scene_schema = schema_of(SceneUpdate::get_schema())?;
        let tf_schema = schema_of(FrameTransforms::get_schema())?;
        let stats = writer
            .add_schema("sph.FrameStats", "jsonschema", STATS_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let none = BTreeMap::new();
        let mut channel = |schema, topic, encoding| {
            writer
                .add_channel(schema, topic, encoding, &none)
                .map_err(mcap_err)
        };
        let channels = Channels {
            fluid: channel(cloud, FLUID, "protobuf")?,
            diffuse: channel(cloud, DIFFUSE, "protobuf")?,
            bodies: channel(scene_schema, BODIES, "protobuf")?,
            stats: channel(stats, STATS, "json")?,
            tf: channel(tf_schema, TF, "protobuf")?,
        };
        writer
            .write_metadata(&Metadata {
                name: SCENE_METADATA.to_string(),
                metadata: scene.to_map(),
            })
            .map_err(mcap_err)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels,
            options,
            sequences: Vec::new(),
            frames: 0,
            last_frame: None,
            first_channels: None,
            fluid_points: 0,
            write_time: Duration::ZERO,
            buf: Vec::new(),
        })
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            cause: source,
        }
    }

    fn write(&mut self, channel: u16, time_ns: u64) -> Result<(), RecordError> {
        let k = channel as usize;
        if self.sequences.len() <= k {
            self.sequences.resize(k + 1, 0);
        }
        self.sequences[k] += 1;
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequences[k],
            log_time: time_ns,
            publish_time: time_ns,
        };
        let result = self.writer.write_to_known_channel(&header, &self.buf);
        result.map_err(|e| self.mcap_err(e))
    }

    /// Writes one frame — `/fluid`, `/diffuse` (if present), `/bodies`, then `/stats` — and
    /// closes the chunk, so the frame survives the process being killed. Refuses, writing
    /// nothing of it, what the reader would take for damage: a frame whose columns differ in
    /// length; whose number (`FrameStats::frame`) does not follow the last one's (a lost
    /// frame) or whose time is before the last one's; which holds two bodies of one name (a
    /// body is its name in `/bodies`), a value that is not finite, or a body it could not rebuild (a
    /// size below 0 or every size 0, a mesh triangle past its vertices); or whose channels
    /// differ from the first frame's (a lost message). Every frame holds the same channels:
    /// `/fluid` when [`Frame::fluid`] is set, `/diffuse` when [`Frame::diffuse`] is, and
    /// `/bodies` when there are bodies or a [`Frame::domain`], so a recording whose bodies
    /// come and go sets the domain in every frame.
    pub fn write_frame(&mut self, frame: &Frame) -> Result<(), RecordError> {
        check_frame(frame, self.last_frame, self.first_channels)?;
        self.last_frame = Some((frame.stats.frame, frame.time_ns));
        self.first_channels.get_or_insert(frame.channels());
        let start = Instant::now();
        let t = frame.time_ns;
        if let Some(f) = &frame.fluid {
            self.buf.clear();
            channels::fluid_cloud(t, f, self.options.fields)
                .encode(&mut self.buf)
                .expect("a Vec grows as needed");
            self.write(self.channels.fluid, t)?;
            self.fluid_points += f.positions.len() as u64;
        }
        if let Some(d) = &frame.diffuse {
            self.buf.clear();
            channels::diffuse_cloud(t, d)
                .encode(&mut self.buf)
                .expect("a Vec grows as needed");
            self.write(self.channels.diffuse, t)?;
        }
        if !frame.bodies.is_empty() || frame.domain.is_some() {
            self.buf.clear();
            channels::scene_update(t, &frame.bodies, frame.domain)
                .encode(&mut self.buf)
                .expect("a Vec grows as needed");
            self.write(self.channels.bodies, t)?;
        }
        self.buf.clear();
        channels::up_transform(t)
            .encode(&mut self.buf)
            .expect("a Vec grows as needed");
        self.write(self.channels.tf, t)?;
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &frame.stats).expect("stats serialise");
        self.write(self.channels.stats, t)?;
        let flushed = self.writer.flush();
        flushed.map_err(|e| self.mcap_err(e))?;
        self.frames += 1;
        self.write_time += start.elapsed();
        Ok(())
    }

    /// Writes the summary section and the footer, and syncs the file.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        let start = Instant::now();
        let finished = self.writer.finish();
        finished.map_err(|e| self.mcap_err(e))?;
        let io_err = |source| RecordError::Io {
            path: self.path.clone(),
            cause: source,
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| io_err(e.into_error()))?;
        file.sync_all().map_err(io_err)?;
        let bytes = file.metadata().map_err(io_err)?.len();
        Ok(RecordSummary {
            frames: self.frames,
            bytes,
            fluid_points: self.fluid_points,
            write_time: self.write_time + start.elapsed(),
        })
    }
}

/// A [`Recorder`] on a thread of its own, so that encoding and compression overlap the
/// simulation. This is the one place the library starts a thread, and only when asked to:
/// frames go through a queue of `capacity` frames, so memory stays bounded and the
/// simulation waits when the disk cannot keep up.
pub struct BackgroundRecorder {
    sender: Option<mpsc::SyncSender<Message>>,
    thread: Option<JoinHandle<Result<RecordSummary, RecordError>>>,
}

enum Message {
    Frame(Box<Frame>),
    Sync(mpsc::SyncSender<()>),
}

impl BackgroundRecorder {
    /// Starts the writer thread.
    pub fn spawn(mut recorder: Recorder, capacity: usize) -> Self {
        let (sender, receiver) = mpsc::sync_channel::<Message>(capacity);
        let thread = std::thread::Builder::new()
            .name("sph-recorder".into())
            .spawn(move || {
                for message in receiver {
                    match message {
                        Message::Frame(frame) => recorder.write_frame(&frame)?,
                        // Every frame before it is written and flushed: acknowledge.
                        Message::Sync(ack) => {
                            let _ = ack.send(());
                        }
                    }
                }
                recorder.finish()
            })
            .expect("the recording thread starts");
        Self {
            sender: Some(sender),
            thread: Some(thread),
        }
    }

    /// Queues a frame; waits while the queue is full. Returns how long it waited. After a
    /// write error the thread stops and this returns [`RecordError::Stopped`]; `finish`
    /// then reports the error itself.
    pub fn send(&mut self, frame: Frame) -> Result<Duration, RecordError> {
        let start = Instant::now();
        let sender = self.sender.as_ref().ok_or(RecordError::Stopped)?;
        sender
            .send(Message::Frame(Box::new(frame)))
            .map_err(|_| RecordError::Stopped)?;
        Ok(start.elapsed())
    }

    /// Waits until every frame sent so far is written to the file (flushed to the operating
    /// system, so it survives the process being killed): a checkpoint taken now never runs
    /// ahead of the recording.
    pub fn sync(&mut self) -> Result<(), RecordError> {
        let sender = self.sender.as_ref().ok_or(RecordError::Stopped)?;
        let (ack, done) = mpsc::sync_channel(1);
        sender
            .send(Message::Sync(ack))
            .map_err(|_| RecordError::Stopped)?;
        done.recv().map_err(|_| RecordError::Stopped)
    }

    /// Writes the queued frames and the summary, and joins the thread.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        self.sender.take();
        let thread = self.thread.take().expect("finish is called once");
        match thread.join() {
            Ok(result) => result,
            Err(panic) => std::panic::resume_unwind(panic),
        }
    }
}

/// [`Recorder::write_frame`]'s checks: every column as long as the positions, and frame
/// numbers that follow one another, times that never go back, body names used once.
fn check_frame(
    frame: &Frame,
    last: Option<(u64, u64)>,
    first_channels: Option<[bool; 3]>,
) -> Result<(), RecordError> {
    let number = frame.stats.frame;
    let refuse = |reason: String| {
        Err(RecordError::Frame {
            frame: number,
            reason,
        })
    };
    if number != last.map_or(0, |(last, _)| last + 1) {
        let after = last.map_or("is the first".to_string(), |(l, _)| {
            format!("follows frame {l}")
        });
        return refuse(format!(
            "{after}: frames are numbered 0, 1, 2, … in FrameStats::frame"
        ));
    }
    if let Some((l, t)) = last.filter(|&(_, t)| frame.time_ns < t) {
        return refuse(format!(
            "its time {} ns is before frame {l}'s, {t} ns: a recording's time never goes back",
            frame.time_ns
        ));
    }
    if let Some(f) = &frame.fluid {
        let n = f.positions.len();
        for (name, len) in [
            ("velocities", f.velocities.as_ref().map(Vec::len)),
            ("densities", f.densities.as_ref().map(Vec::len)),
            ("pressures", f.pressures.as_ref().map(Vec::len)),
        ] {
            if let Some(len) = len.filter(|&len| len != n) {
                return refuse(format!("fluid {name}: {len} for {n} positions"));
            }
        }
        // The reader takes a value that is not finite for damage.
        if let Err(e) = crate::channels::fluid_values_finite(f) {
            return refuse(format!("fluid {e}"));
        }
    }
    if let Some(d) = &frame.diffuse {
        let n = d.positions.len();
        for (name, len) in [
            ("velocities", d.velocities.len()),
            ("lifetimes", d.lifetimes.len()),
            ("kinds", d.kinds.len()),
        ] {
            if len != n {
                return refuse(format!("diffuse {name}: {len} for {n} positions"));
            }
        }
        if let Err(e) = crate::channels::diffuse_values_finite(d) {
            return refuse(format!("diffuse {e}"));
        }
    }
    // `/stats` and `/bodies` carry JSON, which has no NaN or infinity: serde_json would
    // write `null`, and the reader would stop at that frame.
    if let Some(field) = non_finite(&frame.stats, "stats") {
        return refuse(format!("{field} is not finite"));
    }
    let mut names = std::collections::HashSet::new();
    for body in &frame.bodies {
        // A body is its name in `/bodies` (the entity's id): two would be drawn as one.
        if !names.insert(body.name.as_str()) {
            return refuse(format!("two bodies are named {:?}", body.name));
        }
        if let Some(field) = non_finite(body, &format!("body {:?}", body.name)) {
            return refuse(format!("{field} is not finite"));
        }
        // The reader takes a body it cannot rebuild for damage.
        if let Err(e) = crate::channels::check_body(body) {
            return refuse(format!("body {:?}: {e}", body.name));
        }
    }
    if let Some(first) = first_channels {
        let held = frame.channels();
        if let Some(k) = (0..3).find(|&k| held[k] != first[k]) {
            let (has, topic) = (if held[k] { "has" } else { "has no" }, FRAME_TOPICS[k]);
            return refuse(format!(
                "{has} {topic}, unlike the first frame: every frame of a recording holds the \
                 same channels"
            ));
        }
    }
    Ok(())
}

/// The path, as `path.field[index]…`, of the first number in `value` that JSON cannot hold
/// (serde_json writes a NaN or an infinity as `null`).
fn non_finite(value: &impl serde::Serialize, path: &str) -> Option<String> {
    fn walk(value: &serde_json::Value, path: &str) -> Option<String> {
        use serde_json::Value;
        match value {
            Value::Null => Some(path.to_string()),
            Value::Array(items) => items
                .iter()
                .enumerate()
                .find_map(|(k, v)| walk(v, &format!("{path}[{k}]"))),
            Value::Object(fields) => fields
                .iter()
                .find_map(|(k, v)| walk(v, &format!("{path}.{k}"))),
            _ => None,
        }
    }
    walk(&serde_json::to_value(value).ok()?, path)
}
