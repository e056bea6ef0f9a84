//! Frame sources push frames into a [`Consumer`] (the ripgrep `Sink` pattern).
//!
//! A source calls [`Consumer::begin`] once with what it knows about the run,
//! then [`Consumer::frame`] and [`Consumer::thermo`] in arrival order, then
//! [`Consumer::finish`] exactly once, also when the source stops early (the
//! publisher died, Ctrl-C, a consumer error): a consumer always gets the
//! chance to finalise what it has. Records are borrowed from the source (for
//! the live source, straight from shared memory) for the duration of one call
//! only; a consumer that needs them later copies what it needs.
//!
//! Stop behaviour: a consumer returning `Ok(Flow::Stop)` ends the stream
//! cleanly (the source still calls `finish`); a consumer error ends it too
//! and is returned by the source after `finish`.

pub mod live;

use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, ThermoRecord};

/// One frame, borrowed.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    /// The header.
    pub header: &'a FrameHeader,
    /// Grain records (free and plate grains).
    pub grains: &'a [GrainRecord],
    /// Contact records.
    pub contacts: &'a [ContactRecord],
}

/// What a source knows when the stream begins.
#[derive(Clone, Debug, Default)]
pub struct RunInfo {
    /// Run id.
    pub run_id: String,
    /// Dimension (2 or 3).
    pub dim: u32,
    /// Scene name.
    pub scene: String,
    /// Schema version of the writer.
    pub schema_version: u32,
    /// `lossless`, `lossy` or `recorded`.
    pub delivery: String,
}

/// Whether to go on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Keep the frames coming.
    Continue,
    /// Stop the stream (the source then calls `finish`).
    Stop,
}

/// How a stream ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum End {
    /// The simulator's end-of-run marker: final step and reason
    /// (`completed`, `interrupted`, `failed`).
    Marker {
        /// Final step.
        step: u64,
        /// Reason name.
        reason: String,
    },
    /// The publisher vanished without an end-of-run marker.
    PublisherLost {
        /// Last step received.
        last_step: Option<u64>,
    },
    /// The consumer asked to stop, or the user interrupted.
    Stopped,
    /// A recording ended (replay); `complete` is false for a truncated file.
    EndOfFile {
        /// Whether the file was finalised.
        complete: bool,
    },
}

/// Counters a source keeps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct SourceStats {
    /// Frames delivered to the consumer.
    pub frames: u64,
    /// Frames known missing (gaps in the frame index).
    pub missed: u64,
    /// Frame index of the first frame received (a subscriber that joined
    /// midway starts above 0; those earlier frames are not "missed").
    pub first_frame: Option<u64>,
    /// Thermo records delivered.
    pub thermo: u64,
    /// Thermo records known missing (gaps in the step sequence are not
    /// counted; only iceoryx2-reported losses).
    pub thermo_missed: u64,
}

/// Receives a stream of frames.
pub trait Consumer {
    /// Once, before any frame.
    fn begin(&mut self, info: &RunInfo) -> anyhow::Result<()>;
    /// Every frame, in frame-index order (gaps possible in lossy mode).
    fn frame(&mut self, frame: &Frame<'_>) -> anyhow::Result<Flow>;
    /// Every thermo record.
    fn thermo(&mut self, _t: &ThermoRecord) -> anyhow::Result<Flow> {
        Ok(Flow::Continue)
    }
    /// Once, at the end, whatever ended the stream.
    fn finish(&mut self, end: &End, stats: &SourceStats) -> anyhow::Result<()>;
}

/// Something that pushes frames into a consumer.
pub trait FrameSource {
    /// Runs the stream to its end. Returns how it ended and the counters.
    fn run(&mut self, consumer: &mut dyn Consumer) -> anyhow::Result<(End, SourceStats)>;
}
