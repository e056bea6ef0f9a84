//! MCAP recording and replay of a run.
//!
//! * [`writer`]: [`McapRecorder`], a [`Consumer`](crate::source::Consumer)
//!   that records the stream into an MCAP file;
//! * [`replay`]: [`ReplaySource`], a [`FrameSource`](crate::source::FrameSource)
//!   that plays a recording back (also a truncated one);
//! * [`mod@info`]: what a recording holds ([`info()`]);
//! * [`error`]: what they fail with ([`RecordingError`], [`RepublishError`]);
//! * `read` (private): the linear file reader they share;
//! * `chunked` (private): the recorder's MCAP writer, a chunk per frame
//!   in memory that does not grow with the file.
//!
//! The `record`, `replay` and `info` commands are the binary's edge, in
//! `crate::cli` (its `recording` module); this layer has no CLI.
//!
//! # File layout
//! Channels (all `protobuf`, schemas from
//! [`grainflow_schemas::proto::FILE_DESCRIPTOR_SET`], see `schemas/proto/`):
//!
//! | topic | message | per |
//! |---|---|---|
//! | [`topics::HEADER`] | `grainflow.FrameHeader` | frame |
//! | [`topics::GRAINS`] | `grainflow.PackedRecords` (grain records) | frame |
//! | [`topics::CONTACTS`] | `grainflow.PackedRecords` (contact records) | frame |
//! | [`topics::THERMO`] | `grainflow.Thermo` | thermo record |
//! | [`topics::PROFILES`], [`topics::SUMMARY`] | `grainflow.Report` (JSON) | report |
//! | [`topics::POINT_CLOUD`] (optional) | `foxglove.PointCloud` | frame |
//!
//! A frame is written header, grains, contacts (the three share
//! `frame_index`), and every frame ends its chunk, so a chunk holds the thermo
//! records received since the previous frame and one whole frame: a file cut
//! off anywhere loses at most the frame being written.
//!
//! Times: `log_time` = `publish_time` = `round(time × 1e9)` where `time` is
//! the simulation time in simulation units (simulator/README.md, Units and default material): one simulation time
//! unit is shown as one second by MCAP tools. Clamped to be non-decreasing
//! over the file (a thermo record and the frame of the same step share a
//! time) and to 0 for a negative or non-finite time.
//!
//! Metadata record [`META_RUN`] (written first): `software_version`,
//! `schema_version`, `run_id`, `scene`, `dim`, `delivery`, `time_unit` and,
//! when given, `scene_text` (the scene file's full text). Metadata record
//! [`META_END`] (written last): how the recorded stream ended and the
//! source's counters.

mod chunked;
pub mod error;
pub mod info;
mod read;
pub mod replay;
pub mod republish;
pub mod writer;

pub use error::{RecordingError, RepublishError};
pub use info::{info, InfoReport};
pub use replay::{ReplaySource, SchemaVersionMismatch};
pub use writer::{Compression, McapRecorder, RecordOptions, RecorderStats};

/// The channel topics of a recording.
pub mod topics {
    /// Frame headers.
    pub const HEADER: &str = "/grainflow/header";
    /// Grain records.
    pub const GRAINS: &str = "/grainflow/grains";
    /// Contact records.
    pub const CONTACTS: &str = "/grainflow/contacts";
    /// Thermo records.
    pub const THERMO: &str = "/grainflow/thermo";
    /// The analyzer's profiles report.
    pub const PROFILES: &str = "/grainflow/profiles";
    /// The analyzer's summary report.
    pub const SUMMARY: &str = "/grainflow/summary";
    /// Grains as a `foxglove.PointCloud` (optional).
    pub const POINT_CLOUD: &str = "/grainflow/grains_pointcloud";
    /// Prefix of the report topics (`/grainflow/<name>`).
    pub const REPORT_PREFIX: &str = "/grainflow/";
    /// The frame channels: no report may take their names.
    pub const FRAME_CHANNELS: [&str; 5] = [HEADER, GRAINS, CONTACTS, THERMO, POINT_CLOUD];

    /// The report name of a report topic (`/grainflow/<name>` → `<name>`).
    pub fn report_name(topic: &str) -> &str {
        topic.strip_prefix(REPORT_PREFIX).unwrap_or(topic)
    }
}

/// Name of the run metadata record.
pub const META_RUN: &str = "grainflow";
/// Name of the end-of-stream metadata record.
pub const META_END: &str = "grainflow.end";

/// Exit status when the publisher vanished without an end-of-run marker.
pub const EXIT_PUBLISHER_LOST: i32 = 3;
/// Exit status when the simulator reported a failed run.
pub const EXIT_SIMULATOR_FAILED: i32 = 4;
/// Exit status of `replay` for a truncated recording (the results cover the
/// frames recovered).
pub const EXIT_TRUNCATED: i32 = 5;
