//! Reading a recording back into typed frames, from whole files and from damaged ones.
//!
//! Frames are read in file order without the summary section, so a file cut short (a run
//! killed with SIGKILL) or damaged (bytes flipped) is read up to its last intact frame, and
//! what follows is reported as one [`ReadError`]. Chunk CRCs are checked. Nothing here panics
//! on bad input.

use crate::channels::{self, BODIES, DIFFUSE, FLUID, SCENE_METADATA, STATS, TF};
use crate::frame::{FRAME_TOPICS, Frame, FrameStats};
use crate::recorder::{RecordError, RecordOptions, Recorder, SceneMeta};
use crate::records::Records;
use foxglove::Decode;
use foxglove::messages::{PointCloud, SceneUpdate};
use std::collections::{HashMap, VecDeque};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// What went wrong reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or mapped.
    #[error("{path}: {cause}")]
    Io {
        /// The recording's path.
        path: PathBuf,
        /// The cause (in the message, not a separate source, so that it is printed once).
        cause: std::io::Error,
    },
    /// The file is damaged or cut short after `frames` complete frames.
    #[error("damaged or truncated after {frames} complete frame(s): {detail}")]
    Damaged {
        /// Complete frames before the damage.
        frames: u64,
        /// What the MCAP reader found.
        detail: String,
    },
    /// The file is not an MCAP file at all.
    #[error("{path} is not an MCAP recording: {reason}")]
    NotMcap {
        /// The file's path.
        path: PathBuf,
        /// Why not.
        reason: &'static str,
    },
    /// A message could not be decoded.
    #[error("frame at t = {time_ns} ns, channel {topic}: {detail}")]
    Decode {
        /// The message's `log_time`.
        time_ns: u64,
        /// The message's topic.
        topic: String,
        /// What is wrong with it.
        detail: String,
    },
}

/// A recording opened for reading: a memory-mapped file, or bytes in memory.
pub struct Recording {
    path: PathBuf,
    map: Bytes,
}

enum Bytes {
    Mapped(memmap2::Mmap),
    Owned(Vec<u8>),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Mapped(m) => m,
            Bytes::Owned(v) => v,
        }
    }
}

/// Everything that could be read from a recording.
#[derive(Debug, Default)]
pub struct Recovered {
    /// The scene metadata, if it was read.
    pub scene: Option<SceneMeta>,
    /// Every complete frame, in order.
    pub frames: Vec<Frame>,
    /// Whether the file ends with a valid summary and footer (was closed cleanly).
    pub complete: bool,
    /// What stopped the reading early, if anything.
    pub error: Option<ReadError>,
}

impl Recording {
    /// Opens the file at `path`.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let io_err = |source| ReadError::Io {
            path: path.to_path_buf(),
            cause: source,
        };
        // Before opening: opening a FIFO would wait for a writer.
        if !std::fs::metadata(path).map_err(io_err)?.is_file() {
            return Err(ReadError::NotMcap {
                path: path.to_path_buf(),
                reason: "it is not a regular file",
            });
        }
        let file = File::open(path).map_err(io_err)?;
        // Safety: the map is read-only; a recording being appended to by another process
        // only grows, and every read below is bounds-checked by the MCAP reader.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io_err)?;
        // MCAP's magic; a file cut inside it is a recording cut short, anything else is not a
        // recording.
        const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
        let reason = if map.is_empty() {
            Some("the file is empty")
        } else if !MAGIC.starts_with(&map[..map.len().min(MAGIC.len())]) {
            Some("it does not begin with MCAP's magic bytes")
        } else {
            None
        };
        if let Some(reason) = reason {
            return Err(ReadError::NotMcap {
                path: path.to_path_buf(),
                reason,
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            map: Bytes::Mapped(map),
        })
    }

    /// A recording held in memory.
    pub fn from_bytes(bytes: Vec<u8>) -> Self {
        Self {
            path: PathBuf::new(),
            map: Bytes::Owned(bytes),
        }
    }

    /// The path the recording was opened from (empty for one held in memory).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The `scene` metadata record, read from the data section (no summary needed).
    pub fn scene(&self) -> Option<SceneMeta> {
        for record in Records::of_file(&self.map).ok()? {
            match record {
                Ok(mcap::records::Record::Metadata(m)) if m.name == SCENE_METADATA => {
                    return Some(SceneMeta::from_map(&m.metadata));
                }
                Ok(_) => {}
                Err(_) => return None,
            }
        }
        None
    }

    /// Whether the file ends with a readable summary and footer, the summary matching the
    /// footer's CRC (a damaged chunk index read as complete, though readers that seek by it,
    /// Foxglove's among them, could not read the file).
    pub fn is_complete(&self) -> bool {
        summary_crc_holds(&self.map)
            && summary_fields_fit(&self.map)
            && matches!(mcap::read::Summary::read(&self.map), Ok(Some(_)))
    }

    /// The frames, in order. After an error the iterator ends.
    pub fn frames(&self) -> Frames<'_> {
        Frames {
            stream: Records::of_file(&self.map).map(|records| Messages {
                buf: &self.map,
                records,
                topics: HashMap::new(),
                queue: VecDeque::new(),
                last_sequence: HashMap::new(),
                data_end: false,
            }),
            pending: None,
            frames: 0,
            last_frame: None,
            channels: None,
            held: None,
            ready: None,
            deferred: None,
            cut: None,
            done: false,
        }
    }

    /// Reads everything that can be read, every frame held in memory at once (stream
    /// [`Recording::frames`] instead to visit a long recording).
    pub fn read_all(&self) -> Recovered {
        let mut out = Recovered {
            scene: self.scene(),
            complete: self.is_complete(),
            ..Default::default()
        };
        for frame in self.frames() {
            match frame {
                Ok(f) => out.frames.push(f),
                Err(e) => out.error = Some(e),
            }
        }
        out
    }
}

/// A chunk may expand to at most this many times its compressed size plus 1 MiB; a chunk that
/// claims more is treated as damaged rather than allocated. Point clouds compress by 2–10×.
const MAX_EXPANSION: u64 = 1024;

/// A message: topic, `log_time`, payload.
struct RawMessage {
    topic: String,
    log_time: u64,
    data: Vec<u8>,
}

/// The messages of a recording in file order, chunks decompressed one at a time with their
/// sizes and CRCs checked before use.
///
/// The recorder numbers each channel's messages 1, 2, 3, … (as MCAP numbers them: per
/// channel); recordings of earlier versions numbered them across channels. Either way each
/// channel's numbers must increase (0, "not set", is not checked), so a recording filtered by
/// channel (`mcap filter`) still reads, while messages out of order are reported.
/// A lost message is caught by [`Frames`]: frame numbers must follow one another and every
/// frame must hold the channels the first one held. Messages of other channels (another
/// tool's, merged in) are passed over; so are `/tf`'s once checked.
struct Messages<'a> {
    buf: &'a [u8],
    records: Records<'a>,
    topics: HashMap<u16, String>,
    queue: VecDeque<RawMessage>,
    last_sequence: HashMap<u16, u32>,
    data_end: bool,
}

impl Messages<'_> {
    fn take_record(&mut self, record: mcap::records::Record<'_>) -> Result<bool, String> {
        use mcap::records::Record;
        match record {
            Record::Channel(c) => {
                self.topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                let topic = self
                    .topics
                    .get(&header.channel_id)
                    .ok_or_else(|| format!("message on unknown channel {}", header.channel_id))?;
                if ![FLUID, DIFFUSE, BODIES, STATS, TF].contains(&topic.as_str()) {
                    return Ok(true);
                }
                if header.sequence != 0 {
                    let last = self.last_sequence.entry(header.channel_id).or_insert(0);
                    if header.sequence <= *last {
                        return Err(format!(
                            "{topic} message {} follows its message {}: the records are out of \
                             order",
                            header.sequence, last
                        ));
                    }
                    *last = header.sequence;
                }
                if topic == TF {
                    return Ok(true);
                }
                self.queue.push_back(RawMessage {
                    topic: topic.clone(),
                    log_time: header.log_time,
                    data: data.into_owned(),
                });
            }
            Record::Chunk { header, data } => self.unpack_chunk(&header, &data)?,
            Record::DataEnd(end) => {
                // A damaged record between chunks (a chunk's opcode, say) can read as another
                // valid record and be passed over; the data section's CRC catches it.
                if end.data_section_crc != 0 {
                    let at =
                        data_end_offset(self.buf).ok_or("the data-end record cannot be located")?;
                    if crc32fast::hash(&self.buf[..at]) != end.data_section_crc {
                        return Err("the data section's CRC does not match: a record outside \
                                    the chunks is damaged"
                            .into());
                    }
                }
                self.data_end = true;
                return Ok(false);
            }
            Record::Unknown { opcode, .. } => {
                return Err(format!("unknown record opcode {opcode:#04x}"));
            }
            _ => {}
        }
        Ok(true)
    }

    fn unpack_chunk(
        &mut self,
        header: &mcap::records::ChunkHeader,
        data: &[u8],
    ) -> Result<(), String> {
        let size = header.uncompressed_size;
        if size > MAX_EXPANSION * data.len() as u64 + (1 << 20) {
            return Err(format!(
                "a chunk of {} bytes claims to expand to {size} bytes",
                data.len()
            ));
        }
        let owned;
        let plain: &[u8] = match header.compression.as_str() {
            "" => data,
            "zstd" => {
                owned = zstd::bulk::decompress(data, size as usize)
                    .map_err(|e| format!("chunk does not decompress: {e}"))?;
                &owned
            }
            other => return Err(format!("unsupported chunk compression `{other}`")),
        };
        if plain.len() as u64 != size {
            return Err(format!(
                "chunk holds {} bytes, its header says {size}",
                plain.len()
            ));
        }
        if header.uncompressed_crc != 0 && crc32fast::hash(plain) != header.uncompressed_crc {
            return Err("chunk CRC mismatch".into());
        }
        for record in Records::of_section(plain, 0) {
            let record = record.map_err(|e| format!("inside a chunk: {e}"))?;
            self.take_record(record)?;
        }
        Ok(())
    }

    fn next_message(&mut self) -> Option<Result<RawMessage, String>> {
        loop {
            if let Some(m) = self.queue.pop_front() {
                return Some(Ok(m));
            }
            if self.data_end {
                return None;
            }
            let Some(record) = self.records.next() else {
                return Some(Err(
                    "the file ends before its data-end record: it was cut short".into(),
                ));
            };
            let taken = record.and_then(|r| self.take_record(r));
            if let Err(e) = taken {
                return Some(Err(e));
            }
        }
    }
}

/// The offset of the top-level data-end record, found by walking the records' framing
/// (opcode, 8-byte length) from the end of the leading magic.
fn data_end_offset(buf: &[u8]) -> Option<usize> {
    const DATA_END: u8 = 0x0F;
    let mut at = mcap::MAGIC.len();
    loop {
        let op = *buf.get(at)?;
        if op == DATA_END {
            return Some(at);
        }
        let len = u64::from_le_bytes(buf.get(at + 1..at + 9)?.try_into().ok()?);
        at = at.checked_add(9)?.checked_add(usize::try_from(len).ok()?)?;
    }
}

/// Iterator over a recording's frames; see [`Recording::frames`].
pub struct Frames<'a> {
    stream: Result<Messages<'a>, String>,
    pending: Option<Frame>,
    frames: u64,
    last_frame: Option<u64>,
    /// Which of `/fluid`, `/diffuse`, `/bodies` every frame holds, once frames 0 and 1 agree.
    channels: Option<[bool; 3]>,
    /// Frame 0, until frame 1 is read.
    held: Option<Frame>,
    /// Frame 1, to follow frame 0.
    ready: Option<Frame>,
    /// The error that follows frame 0.
    deferred: Option<ReadError>,
    /// The channels read of the frame the recording breaks off in (every route to an error
    /// sets it).
    cut: Option<[bool; 3]>,
    done: bool,
}

impl Frames<'_> {
    fn damaged(&mut self, detail: String) -> Option<Result<Frame, ReadError>> {
        self.done = true;
        if self.cut.is_none() {
            self.cut = self.pending.as_ref().map(Frame::channels);
        }
        Some(Err(ReadError::Damaged {
            frames: self.frames,
            detail,
        }))
    }
}

impl Iterator for Frames<'_> {
    type Item = Result<Frame, ReadError>;

    /// The next frame, its channels checked: frame 0 is held back until frame 1 shows which
    /// channels the recording has (a message lost from frame 0 shows there), and every later
    /// frame must hold the same.
    fn next(&mut self) -> Option<Self::Item> {
        if let Some(f) = self.ready.take() {
            return Some(Ok(f));
        }
        if let Some(e) = self.deferred.take() {
            return Some(Err(e));
        }
        loop {
            let frame = match self.assemble() {
                Some(Ok(f)) => f,
                // What comes after frame 0 is damaged or missing: frame 0 is all there is,
                // unless what was read of frame 1 holds a channel frame 0 lacks.
                Some(Err(e)) => {
                    return match self.held.take() {
                        Some(f0) => {
                            let first = f0.channels();
                            let seen = self.cut.take().unwrap_or(first);
                            if let Some(k) = (0..3).find(|&k| seen[k] && !first[k]) {
                                return Some(Err(ReadError::Damaged {
                                    frames: 0,
                                    detail: format!(
                                        "frame 0 has no {} message, which frame 1 has: it is \
                                         lost",
                                        FRAME_TOPICS[k]
                                    ),
                                }));
                            }
                            self.deferred = Some(e);
                            Some(Ok(f0))
                        }
                        None => Some(Err(e)),
                    };
                }
                None => return self.held.take().map(Ok),
            };
            let Some(expected) = self.channels else {
                let Some(f0) = self.held.take() else {
                    self.held = Some(frame);
                    continue;
                };
                let (first, second) = (f0.channels(), frame.channels());
                if let Some(k) = (0..3).find(|&k| first[k] != second[k]) {
                    let topic = FRAME_TOPICS[k];
                    self.done = true;
                    if second[k] {
                        return Some(Err(ReadError::Damaged {
                            frames: 0,
                            detail: format!(
                                "frame 0 has no {topic} message, which frame 1 has: it is lost"
                            ),
                        }));
                    }
                    self.deferred = Some(ReadError::Damaged {
                        frames: 1,
                        detail: format!("frame 1 has no {topic} message: it is lost"),
                    });
                    return Some(Ok(f0));
                }
                self.channels = Some(first);
                self.ready = Some(frame);
                return Some(Ok(f0));
            };
            let held = frame.channels();
            if let Some(k) = (0..3).find(|&k| held[k] != expected[k]) {
                let (topic, number) = (FRAME_TOPICS[k], frame.stats.frame);
                let detail = if expected[k] {
                    format!("frame {number} has no {topic} message: it is lost")
                } else {
                    format!("frame {number} has a {topic} message, which the frames before had not")
                };
                self.frames -= 1;
                return self.damaged(detail);
            }
            return Some(Ok(frame));
        }
    }
}

impl Frames<'_> {
    /// The next frame as the messages make it up, numbered after the last one.
    fn assemble(&mut self) -> Option<Result<Frame, ReadError>> {
        if self.done {
            return None;
        }
        let stream = match &mut self.stream {
            Ok(s) => s,
            Err(e) => {
                let e = e.clone();
                return self.damaged(e);
            }
        };
        loop {
            let message = match stream.next_message() {
                None => {
                    self.done = true;
                    self.cut = self.pending.as_ref().map(Frame::channels);
                    return self.pending.take().map(|f| {
                        Err(ReadError::Damaged {
                            frames: self.frames,
                            detail: format!(
                                "the recording ends inside the frame at t = {} ns",
                                f.time_ns
                            ),
                        })
                    });
                }
                Some(Err(e)) => return self.damaged(e.to_string()),
                Some(Ok(m)) => m,
            };
            let t = message.log_time;
            let topic = message.topic.as_str();
            let frame = match &mut self.pending {
                Some(f) if f.time_ns == t => f,
                Some(f) => {
                    let detail = format!(
                        "the frame at t = {} ns has no /stats before the next frame",
                        f.time_ns
                    );
                    return self.damaged(detail);
                }
                None => self.pending.insert(Frame {
                    time_ns: t,
                    ..Default::default()
                }),
            };
            let decode_err = |detail: String| ReadError::Decode {
                time_ns: t,
                topic: topic.to_string(),
                detail,
            };
            let data: &[u8] = &message.data;
            let decoded = match topic {
                FLUID => PointCloud::decode(data)
                    .map_err(|e| e.to_string())
                    .and_then(|c| channels::decode_fluid(&c))
                    .map(|f| frame.fluid = Some(f)),
                DIFFUSE => PointCloud::decode(data)
                    .map_err(|e| e.to_string())
                    .and_then(|c| channels::decode_diffuse(&c))
                    .map(|d| frame.diffuse = Some(d)),
                BODIES => SceneUpdate::decode(data)
                    .map_err(|e| e.to_string())
                    .and_then(|u| channels::decode_scene(&u))
                    .map(|(b, d)| {
                        frame.bodies = b;
                        frame.domain = d;
                    }),
                STATS => match serde_json::from_slice::<FrameStats>(data) {
                    Ok(s) => {
                        let mut f = self.pending.take().expect("a pending frame");
                        // Numbered from 0: a recording that begins later lost its start.
                        let expected = self.last_frame.map_or(0, |last| last + 1);
                        if s.frame != expected {
                            let detail = match self.last_frame {
                                Some(last) => format!("frame {} follows frame {last}", s.frame),
                                None => format!(
                                    "the first frame is frame {}: the frames before it are lost",
                                    s.frame
                                ),
                            };
                            self.cut = Some(f.channels());
                            return self.damaged(detail);
                        }
                        self.last_frame = Some(s.frame);
                        f.stats = s;
                        self.frames += 1;
                        return Some(Ok(f));
                    }
                    Err(e) => Err(e.to_string()),
                },
                // No other topic is queued ([`Messages`]).
                _ => Ok(()),
            };
            if let Err(detail) = decoded {
                self.done = true;
                self.cut = self.pending.as_ref().map(Frame::channels);
                return Some(Err(decode_err(detail)));
            }
        }
    }
}

/// What [`repair`] did.
#[derive(Debug)]
pub struct Repaired {
    /// Frames copied.
    pub frames: u64,
    /// Why the source could not be read further, if it could not be read to its end.
    pub dropped: Option<ReadError>,
}

/// Error of [`repair`].
#[derive(Debug, thiserror::Error)]
pub enum RepairError {
    /// The source could not be opened.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The repaired file could not be written.
    #[error(transparent)]
    Write(#[from] RecordError),
    /// The repaired file could not be put in place.
    #[error("{path}: {cause}")]
    Rename {
        /// The destination.
        path: PathBuf,
        /// The cause (in the message, not a separate source, so that it is printed once).
        cause: std::io::Error,
    },
    /// The destination holds something that is not a recording.
    #[error("{0}")]
    Destination(String),
    /// Nothing in the source can be recovered.
    #[error("no complete frame can be recovered: {0}")]
    Nothing(String),
    /// Stopped by [`repair_with_stop`]'s flag; the destination is as it was.
    #[error("stopped after {frames} frames: {} is left as it was", path.display())]
    Stopped {
        /// The destination.
        path: PathBuf,
        /// Frames copied before the stop.
        frames: u64,
    },
}

/// Whether the footer's summary CRC (MCAP: over the summary section up to the footer's own
/// CRC field; 0 for none) matches the bytes. A file too short for a footer, or without a
/// summary, passes: the summary's reader decides.
fn summary_crc_holds(bytes: &[u8]) -> bool {
    let Some(f) = footer(bytes) else {
        return true;
    };
    if f.summary_start == 0 || f.summary_crc == 0 {
        return true;
    }
    let Some(summary) = usize::try_from(f.summary_start)
        .ok()
        .and_then(|s| bytes.get(s..f.at + 25))
    else {
        return false;
    };
    crc32fast::hash(summary) == f.summary_crc
}

/// Whether every record of the summary section (from the footer's `summary_start` to the
/// footer) has its length fields inside it ([`Records`]), so that the summary's parser never
/// reserves a damaged length. A file without a footer or a summary passes: the parser decides.
fn summary_fields_fit(bytes: &[u8]) -> bool {
    let Some(f) = footer(bytes) else {
        return true;
    };
    match usize::try_from(f.summary_start)
        .ok()
        .filter(|&s| s > 0 && s <= f.at)
    {
        Some(s) => Records::of_section(&bytes[s..f.at], s).all(|r| r.is_ok()),
        None => f.summary_start == 0,
    }
}

/// The footer record at a file's end: where it starts, `summary_start` and `summary_crc`.
struct Footer {
    at: usize,
    summary_start: u64,
    summary_crc: u32,
}

/// The footer record before the closing magic (opcode 0x02, length 20, then summary_start,
/// summary_offset_start and summary_crc), if the file ends with one.
fn footer(bytes: &[u8]) -> Option<Footer> {
    const FOOTER: usize = 1 + 8 + 20;
    let at = bytes.len().checked_sub(mcap::MAGIC.len() + FOOTER)?;
    let footer = &bytes[at..at + FOOTER];
    let u64_at = |k: usize| u64::from_le_bytes(footer[k..k + 8].try_into().expect("8 bytes"));
    if footer[0] != 0x02 || u64_at(1) != 20 {
        return None;
    }
    Some(Footer {
        at,
        summary_start: u64_at(9),
        summary_crc: u32::from_le_bytes(footer[25..29].try_into().expect("4 bytes")),
    })
}

/// Copies every intact frame of the recording at `source`, and its scene, into a new,
/// complete recording at `dest` (written under a temporary name and renamed when done, so
/// `dest` never holds a partial file; `dest` may be `source`). Frames are copied one at a
/// time, so a recording of any length is repaired in the memory of its largest frame.
pub fn repair(source: &Path, dest: &Path) -> Result<Repaired, RepairError> {
    repair_with_stop(source, dest, &AtomicBool::new(false))
}

/// [`repair`] that checks `stop` before each frame and, once it is set, removes its scratch
/// file and fails with [`RepairError::Stopped`], `dest` untouched (for a Ctrl-C handler).
pub fn repair_with_stop(
    source: &Path,
    dest: &Path,
    stop: &AtomicBool,
) -> Result<Repaired, RepairError> {
    let recording = Recording::open(source)?;
    let mut frames = recording.frames();
    let first = match frames.next() {
        Some(Ok(f)) => f,
        Some(Err(e)) => return Err(RepairError::Nothing(e.to_string())),
        None => return Err(RepairError::Nothing("the recording holds no frame".into())),
    };
    let scene = recording.scene().unwrap_or(SceneMeta {
        name: String::new(),
        config: String::new(),
        program_version: String::new(),
    });
    if crate::files::same_file(source, dest) {
        crate::files::check_own_recording(dest).map_err(RepairError::Destination)?;
        crate::files::check_not_being_written(dest).map_err(RepairError::Destination)?;
    } else {
        crate::files::check_recording_replaceable(dest).map_err(RepairError::Destination)?;
    }
    let tmp = crate::files::scratch_path(dest);
    let mut copied = 0;
    let mut dropped = None;
    let written = (|| -> Result<(), RepairError> {
        let mut out = Recorder::create(&tmp, &scene, RecordOptions::default())?;
        out.write_frame(&first)?;
        copied += 1;
        for frame in frames {
            if stop.load(Ordering::SeqCst) {
                return Err(RepairError::Stopped {
                    path: dest.to_path_buf(),
                    frames: copied,
                });
            }
            match frame {
                Ok(f) => {
                    out.write_frame(&f)?;
                    copied += 1;
                }
                Err(e) => dropped = Some(e),
            }
        }
        Ok(out.finish().map(drop)?)
    })();
    if let Err(e) = written {
        std::fs::remove_file(&tmp).ok();
        return Err(e);
    }
    drop(recording);
    std::fs::rename(&tmp, dest).map_err(|cause| RepairError::Rename {
        path: dest.to_path_buf(),
        cause,
    })?;
    Ok(Repaired {
        frames: copied,
        dropped,
    })
}
