//! `sph-io` records a run to MCAP — the format Foxglove plays with no setup — and reads it
//! back; it also writes single frames as PLY point clouds for renderers.
//!
//! - [`channels`]: the topics `/fluid`, `/diffuse`, `/bodies`, `/stats` and the `scene`
//!   metadata record, in Foxglove's well-known protobuf schemas.
//! - [`recorder`]: [`Recorder`] writes frames (zstd chunks, one closed per frame);
//!   [`BackgroundRecorder`] does it on a thread of its own.
//! - [`reader`]: [`Recording`] gives typed [`Frame`]s back, from damaged files too;
//!   [`repair`] rewrites a damaged file into a valid one.
//! - [`ply`]: binary PLY point clouds.
//! - [`files`]: scratch names and which destinations may be replaced.
#![warn(missing_docs)]

pub mod channels;
pub mod files;
pub mod frame;
pub mod ply;
pub mod reader;
pub mod recorder;
mod records;

pub use frame::{
    BodyFrame, DiffuseCounts, DiffuseFrame, DiffuseKind, FluidFields, FluidFrame, Frame,
    FrameStats, PhaseMs, Shape, seconds_to_ns,
};
pub use reader::{
    ReadError, Recording, Recovered, RepairError, Repaired, repair, repair_with_stop,
};
pub use recorder::{
    BackgroundRecorder, RecordError, RecordOptions, RecordSummary, Recorder, SceneMeta,
};
