//! Command-line arguments and entry points of `record`, `replay` and `info`,
//! and the `--record FILE` options of `live`. Each entry point returns the
//! process exit status: 0 a complete stream, 1 an error (returned as `Err`),
//! 3 the simulator vanished without an end-of-run marker, 4 the simulator
//! reported a failed run (as `live`), [`EXIT_TRUNCATED`] a replayed
//! recording was truncated or incomplete (frames dropped as incomplete, or
//! fewer frames than its end record counts), and for `info` a truncated or
//! incomplete recording. A closed stdout (`info FILE | head`) ends `info` quietly.
//!
//! Durations on the command line (`--wait SECS`) are parsed by
//! [`parse_seconds`]: a negative, non-finite or too large value is a
//! command-line error naming the option (exit 2).

use crate::record::writer::Compression;
use crate::record::{
    info::info as read_info, McapRecorder, RecordOptions, ReplaySource, EXIT_PUBLISHER_LOST,
    EXIT_SIMULATOR_FAILED, EXIT_TRUNCATED,
};
use crate::source::live::{LiveOptions, LiveSource};
use crate::source::{Consumer, End, FrameSource, StreamError};
use anyhow::Context;
use grainflow_schemas::RunId;
use std::path::PathBuf;
use std::time::Duration;

/// Recording options (shared by `record` and `live --record`).
#[derive(clap::Args, Clone, Debug)]
pub struct RecordOptionArgs {
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = Compression::Zstd)]
    pub compression: Compression,
    /// Compression level (zstd; lz4: 0 = its default).
    #[arg(long, default_value_t = 1)]
    pub compression_level: u32,
    /// Compression worker threads (zstd; 0 = in the recording thread).
    #[arg(long, default_value_t = 1)]
    pub compression_threads: u32,
    /// Also record the grains as foxglove.PointCloud (for Foxglove's 3D panel).
    #[arg(long)]
    pub point_cloud: bool,
    /// Embed this scene file's text in the recording's metadata.
    #[arg(long, value_name = "FILE")]
    pub scene_file: Option<PathBuf>,
    /// Replace the recording file (and, with `live`, the --frame-log and
    /// --last-frame files) if it exists; without it an existing file is
    /// refused, so that nothing written earlier is lost.
    #[arg(long)]
    pub overwrite: bool,
}

impl RecordOptionArgs {
    /// The recorder options (reads the scene file).
    pub fn options(&self) -> anyhow::Result<RecordOptions> {
        let scene_text = match &self.scene_file {
            Some(p) => Some(
                std::fs::read_to_string(p)
                    .with_context(|| format!("reading scene file {}", p.display()))?,
            ),
            None => None,
        };
        Ok(RecordOptions {
            compression: self.compression,
            compression_level: self.compression_level,
            compression_threads: self.compression_threads,
            point_cloud: self.point_cloud,
            scene_text,
            defer_close: false,
            overwrite: self.overwrite,
        })
    }
}

/// `live --record FILE` and its options (flatten into `live`'s arguments).
#[derive(clap::Args, Clone, Debug)]
pub struct RecordOutputArgs {
    /// Record the stream into this MCAP file (lossless, finalised at the end
    /// of the run, on Ctrl-C and on SIGTERM). An existing file is refused
    /// unless --overwrite is given.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Recording options.
    #[command(flatten)]
    pub options: RecordOptionArgs,
}

impl RecordOutputArgs {
    /// Refuses an existing `--record` file (unless `--overwrite`): checked
    /// before waiting for a run.
    pub fn check_target(&self) -> anyhow::Result<()> {
        match &self.record {
            Some(p) => Ok(McapRecorder::check_target(p, self.options.overwrite)?),
            None => Ok(()),
        }
    }

    /// The recorder, if `--record` was given. Its closing is deferred: the
    /// caller adds its reports before finalising it (`live --record`).
    pub fn recorder(&self) -> anyhow::Result<Option<McapRecorder>> {
        match &self.record {
            Some(p) => {
                let mut o = self.options.options()?;
                o.defer_close = true;
                Ok(Some(McapRecorder::create(p, o)?))
            }
            None => Ok(None),
        }
    }
}

/// `record`: a recorder process of its own beside the analyzer.
#[derive(clap::Args, Clone, Debug)]
pub struct RecordArgs {
    /// Run id to record (default: the only run publishing).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Give up waiting for the simulator after SECS (default: wait forever).
    #[arg(long, value_name = "SECS", value_parser = parse_seconds)]
    pub wait: Option<Duration>,
    /// Frames to queue in shared memory (capped by the simulator's --buffer).
    #[arg(long, default_value_t = 4)]
    pub buffer: usize,
    /// The MCAP file to write (an existing file is refused unless
    /// --overwrite is given).
    pub file: PathBuf,
    /// Recording options.
    #[command(flatten)]
    pub options: RecordOptionArgs,
}

/// `replay`: the recording to play back (the analysis options are added
/// beside it by the caller).
#[derive(clap::Args, Clone, Debug)]
pub struct ReplayArgs {
    /// The MCAP recording.
    pub file: PathBuf,
}

/// `info`: describe a recording.
#[derive(clap::Args, Clone, Debug)]
pub struct InfoArgs {
    /// The MCAP recording.
    pub file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A duration option's value: seconds, finite, at least 0 and within what a
/// [`Duration`] holds (clap names the option in the error).
pub fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if !v.is_finite() || v < 0.0 {
        return Err(format!("{s} seconds: must be a finite number, at least 0"));
    }
    Duration::try_from_secs_f64(v).map_err(|_| format!("{s} seconds: too long"))
}

/// Exit status for how a stream ended (analyzer/README.md, Exit statuses).
pub fn exit_code(end: &End) -> i32 {
    match end {
        End::PublisherLost { .. } => EXIT_PUBLISHER_LOST,
        End::Marker { reason, .. } if reason == "failed" => EXIT_SIMULATOR_FAILED,
        End::EndOfFile { complete: false } => EXIT_TRUNCATED,
        _ => 0,
    }
}

/// Runs `record`.
pub fn record(a: &RecordArgs) -> anyhow::Result<i32> {
    let opts = a.options.options()?;
    // An existing file is refused before waiting for a run.
    McapRecorder::check_target(&a.file, opts.overwrite)?;
    let live = LiveOptions {
        run_id: a.run_id.as_deref().map(RunId::new).transpose()?,
        wait: a.wait,
        buffer: a.buffer,
        ..Default::default()
    };
    let mut source = LiveSource::connect(live)?;
    let mut rec = McapRecorder::create(&a.file, opts)?;
    tracing::info!(
        "recording run {} (scene {:?}) into {}",
        source.run_id(),
        source.info().scene,
        a.file.display()
    );
    let (end, stats) = source
        .run(&mut rec)
        .map_err(StreamError::into_error::<anyhow::Error>)?;
    let w = rec.stats();
    tracing::info!(
        "run {} ended: {}; recorded {} frames ({} missed by the transport), {} thermo records into {}",
        source.run_id(),
        end,
        w.frames,
        stats.missed,
        w.thermo,
        a.file.display()
    );
    Ok(exit_code(&end))
}

/// Opens the recording of `replay` (printing what it holds on stderr).
pub fn open_replay(a: &ReplayArgs) -> anyhow::Result<ReplaySource> {
    let src = ReplaySource::open(&a.file)?;
    let i = src.run_info();
    tracing::info!(
        "replaying {}: run {} (scene {:?}, {}D, schema v{})",
        a.file.display(),
        i.run_id,
        i.scene,
        i.dim,
        i.schema_version
    );
    Ok(src)
}

/// Runs `replay` into `consumer` (the caller composes the analysis and any
/// other consumers).
pub fn replay<C>(a: &ReplayArgs, consumer: &mut C) -> anyhow::Result<i32>
where
    C: Consumer + ?Sized,
    C::Error: Into<anyhow::Error>,
{
    let mut src = open_replay(a)?;
    let (end, stats) = src
        .run(consumer)
        .map_err(StreamError::into_error::<anyhow::Error>)?;
    tracing::info!(
        "replay of {} ended: {}; {} frames, {} thermo records{}",
        a.file.display(),
        end,
        stats.frames,
        stats.thermo,
        src.incomplete()
            .map_or(String::new(), |m| format!(" (INCOMPLETE: {m})"))
    );
    Ok(replay_exit_code(&end, src.incomplete().is_some()))
}

/// Exit status of a replay: [`exit_code`], and [`EXIT_TRUNCATED`] for a
/// recording read to its end that is `incomplete` (frames missing).
pub fn replay_exit_code(end: &End, incomplete: bool) -> i32 {
    match exit_code(end) {
        0 if incomplete => EXIT_TRUNCATED,
        c => c,
    }
}

/// Runs `info` (prints to stdout).
pub fn info(a: &InfoArgs) -> anyhow::Result<i32> {
    let r = read_info(&a.file)?;
    let text = if a.json {
        format!("{}\n", serde_json::to_string_pretty(&r)?)
    } else {
        r.to_string()
    };
    super::stdout::print_stdout(&text)?;
    Ok(if r.complete && r.incomplete.is_none() {
        0
    } else {
        EXIT_TRUNCATED
    })
}
