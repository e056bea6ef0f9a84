//! The errors of recording, reading and republishing a run: each names the
//! file (or the republished run), and the channel or frame where one is
//! known.

use super::replay::SchemaVersionMismatch;
use std::path::PathBuf;

/// Why reading or writing a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be opened.
    #[error("opening recording {}", path.display())]
    Open {
        /// The recording.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Reading the file failed.
    #[error("reading recording {}: {error}", path.display())]
    Read {
        /// The recording.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// Not an MCAP file, not a grainflow recording, damaged data or
    /// metadata.
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// The recording.
        path: PathBuf,
        /// What is wrong (names the channel or frame).
        reason: String,
    },
    /// A recording that ends inside a record before its run metadata or
    /// first frame header: truncated, with nothing to recover (exit status
    /// [`super::EXIT_TRUNCATED`], as every truncated recording).
    #[error("{}: {reason}", path.display())]
    CutBeforeRun {
        /// The recording.
        path: PathBuf,
        /// What was found before the end.
        reason: String,
    },
    /// A message that does not decode.
    #[error("{}: corrupted message on {topic}: {detail}", path.display())]
    Corrupted {
        /// The recording.
        path: PathBuf,
        /// Its channel.
        topic: String,
        /// The decoder's message.
        detail: String,
    },
    /// Recorded with another schema version.
    #[error(transparent)]
    SchemaVersion(#[from] SchemaVersionMismatch),
    /// A replay ended by an error after some frames.
    #[error("replay stopped after {frames} complete frames")]
    ReplayStopped {
        /// Frames delivered before the error.
        frames: u64,
        /// The error.
        source: Box<RecordingError>,
    },
    /// An output file exists and `--overwrite` was not given.
    #[error("{what} {}: the file exists; remove it or choose another name (or pass --overwrite to replace it)", path.display())]
    Exists {
        /// What the file would have been ("recording", "frame log", …).
        what: String,
        /// The file.
        path: PathBuf,
    },
    /// The recording could not be created.
    #[error("creating recording {}", path.display())]
    Create {
        /// The recording.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer could not start.
    #[error("starting recording {}", path.display())]
    Start {
        /// The recording.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A write to the recording failed (`what`: "writing a message", …).
    #[error("recording {}: {what}", path.display())]
    Write {
        /// The recording.
        path: PathBuf,
        /// What was being written.
        what: &'static str,
        /// The cause.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A call after a failed write: the first error again.
    #[error("{first} (the recording stopped at that error; {} holds what was written before it)", path.display())]
    Stopped {
        /// The recording.
        path: PathBuf,
        /// The first error, with its causes.
        first: String,
    },
    /// A write after the recording was closed.
    #[error("recording {}: already closed", path.display())]
    Closed {
        /// The recording.
        path: PathBuf,
    },
    /// A report name that cannot be a channel.
    #[error("recording {}: invalid report name {name:?} (letters, digits, '_', '-'; not a frame channel)", path.display())]
    ReportName {
        /// The recording.
        path: PathBuf,
        /// The name.
        name: String,
    },
    /// The source delivers another schema version than the recorder writes.
    #[error("recording {}: the source delivers schema version {theirs}, this recorder writes schema version {ours}", path.display())]
    SourceSchema {
        /// The recording.
        path: PathBuf,
        /// The source's.
        theirs: u32,
        /// Ours.
        ours: u32,
    },
}

impl RecordingError {
    /// The error's message with its causes, "a: b: c".
    pub fn chain(&self) -> String {
        let mut s = self.to_string();
        let mut cause = std::error::Error::source(self);
        while let Some(c) = cause {
            s.push_str(": ");
            s.push_str(&c.to_string());
            cause = c.source();
        }
        s
    }
}

/// Why republishing a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RepublishError {
    /// Creating or using the iceoryx2 ports failed (the error names the
    /// run).
    #[error(transparent)]
    Ports(#[from] grainflow_schemas::publisher::PortError),
    /// Not enough subscribers connected in time.
    #[error("run {run}: waited {seconds:.1} s for {wanted} subscriber(s), {connected} connected")]
    NoSubscribers {
        /// The republished run.
        run: String,
        /// How long.
        seconds: f64,
        /// Subscribers waited for.
        wanted: usize,
        /// Subscribers connected.
        connected: usize,
    },
    /// A `--realtime` wait too long to sleep.
    #[error("--realtime: frame {frame} (time {time}) is due in {due} s, longer than a wait can be (--seconds-per-time-unit {seconds_per_time_unit})")]
    Pacing {
        /// Frame index.
        frame: u64,
        /// Its simulation time.
        time: f64,
        /// Seconds until it is due.
        due: f64,
        /// The pace.
        seconds_per_time_unit: f64,
    },
}
