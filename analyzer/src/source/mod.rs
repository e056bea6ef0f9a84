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
//!
//! Errors: a consumer names its own error type ([`Consumer::Error`], as
//! ripgrep's `Sink::Error`), a source its own ([`FrameSource::Error`]);
//! [`FrameSource::run`] returns either, as a [`StreamError`].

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
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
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

/// Where a source is in its stream: its counters and the last frame's
/// index and step (a checkpoint's part, so that a resumed stream counts on).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SourceProgress {
    /// The counters.
    pub stats: SourceStats,
    /// Index of the last frame received.
    pub last_index: Option<u64>,
    /// Step of the last frame received.
    pub last_step: Option<u64>,
}

/// Receives a stream of frames.
pub trait Consumer {
    /// What the consumer's calls fail with.
    type Error;
    /// Once, before any frame.
    fn begin(&mut self, info: &RunInfo) -> Result<(), Self::Error>;
    /// Every frame, in frame-index order (gaps possible in lossy mode).
    fn frame(&mut self, frame: &Frame<'_>) -> Result<Flow, Self::Error>;
    /// Every thermo record.
    fn thermo(&mut self, _t: &ThermoRecord) -> Result<Flow, Self::Error> {
        Ok(Flow::Continue)
    }
    /// A checkpoint marker of the live stream: the simulator saved its
    /// state at `step`, every record up to it has been delivered and none
    /// after; `at` is where the source is. A consumer that keeps state may
    /// save it here (the analysis does, with `--checkpoint-dir`).
    fn checkpoint(&mut self, _step: u64, _at: &SourceProgress) -> Result<(), Self::Error> {
        Ok(())
    }
    /// Once, at the end, whatever ended the stream.
    fn finish(&mut self, end: &End, stats: &SourceStats) -> Result<(), Self::Error>;
}

/// Something that pushes frames into a consumer.
pub trait FrameSource {
    /// What the source itself fails with (transport, file).
    type Error;
    /// Runs the stream to its end. Returns how it ended and the counters.
    /// When both the source and the consumer failed, the consumer's error
    /// is returned (it ended the stream).
    fn run<C: Consumer + ?Sized>(
        &mut self,
        consumer: &mut C,
    ) -> Result<(End, SourceStats), StreamError<Self::Error, C::Error>>;
}

/// Why a stream failed: the source (`S`) or the consumer (`C`).
#[derive(Debug)]
pub enum StreamError<S, C> {
    /// The source failed.
    Source(S),
    /// The consumer failed.
    Consumer(C),
}

impl<S, C> StreamError<S, C> {
    /// Either error as one type (`anyhow::Error` at the binary's edge).
    pub fn into_error<E>(self) -> E
    where
        S: Into<E>,
        C: Into<E>,
    {
        match self {
            StreamError::Source(s) => s.into(),
            StreamError::Consumer(c) => c.into(),
        }
    }
}

impl<S: std::fmt::Display, C: std::fmt::Display> std::fmt::Display for StreamError<S, C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StreamError::Source(s) => s.fmt(f),
            StreamError::Consumer(c) => c.fmt(f),
        }
    }
}

impl<S, C> std::error::Error for StreamError<S, C>
where
    S: std::error::Error,
    C: std::error::Error,
{
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            StreamError::Source(s) => s.source(),
            StreamError::Consumer(c) => c.source(),
        }
    }
}

impl std::fmt::Display for End {
    /// In words: "end-of-run marker at step 200000 (completed)".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            End::Marker { step, reason } => {
                write!(f, "end-of-run marker at step {step} ({reason})")
            }
            End::PublisherLost { last_step: Some(s) } => write!(
                f,
                "publisher lost without an end-of-run marker after step {s}"
            ),
            End::PublisherLost { last_step: None } => {
                write!(
                    f,
                    "publisher lost without an end-of-run marker before any frame"
                )
            }
            End::Stopped => write!(f, "stopped"),
            End::EndOfFile { complete: true } => write!(f, "end of the recording"),
            End::EndOfFile { complete: false } => write!(f, "end of a truncated recording"),
        }
    }
}
