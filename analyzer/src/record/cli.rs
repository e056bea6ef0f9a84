//! Command-line arguments and entry points of `record`, `replay` and `info`,
//! and the `--record FILE` options of `live`. Each entry point returns the
//! process exit status: 0 a complete stream, 1 an error (returned as `Err`),
//! 3 the simulator vanished without an end-of-run marker, 4 the simulator
//! reported a failed run (as `live`), [`EXIT_TRUNCATED`] a replayed
//! recording was truncated.

use super::writer::Compression;
use super::{
    info::info as read_info, McapRecorder, RecordOptions, ReplaySource, EXIT_PUBLISHER_LOST,
    EXIT_SIMULATOR_FAILED, EXIT_TRUNCATED,
};
use crate::source::live::{LiveOptions, LiveSource};
use crate::source::{Consumer, End, FrameSource};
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
        })
    }
}

/// `live --record FILE` and its options (flatten into `live`'s arguments).
#[derive(clap::Args, Clone, Debug)]
pub struct RecordOutputArgs {
    /// Record the stream into this MCAP file (lossless, finalised at the end
    /// of the run, on Ctrl-C and on SIGTERM).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Recording options.
    #[command(flatten)]
    pub options: RecordOptionArgs,
}

impl RecordOutputArgs {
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
    #[arg(long, value_name = "SECS")]
    pub wait: Option<f64>,
    /// Frames to queue in shared memory (capped by the simulator's --buffer).
    #[arg(long, default_value_t = 4)]
    pub buffer: usize,
    /// The MCAP file to write.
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

/// Exit status for how a stream ended (see the [module doc](self)).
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
    let live = LiveOptions {
        run_id: a.run_id.as_deref().map(RunId::new).transpose()?,
        wait: a.wait.map(Duration::from_secs_f64),
        buffer: a.buffer,
        ..Default::default()
    };
    let mut source = LiveSource::connect(live)?;
    let mut rec = McapRecorder::create(&a.file, opts)?;
    eprintln!(
        "recording run {} (scene {:?}) into {}",
        source.run_id(),
        source.info().scene,
        a.file.display()
    );
    let (end, stats) = source.run(&mut rec)?;
    let w = rec.stats();
    eprintln!(
        "run {} ended: {:?}; recorded {} frames ({} missed by the transport), {} thermo records into {}",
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
    eprintln!(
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
pub fn replay(a: &ReplayArgs, consumer: &mut dyn Consumer) -> anyhow::Result<i32> {
    let mut src = open_replay(a)?;
    let (end, stats) = src.run(consumer)?;
    eprintln!(
        "replay of {} ended: {:?}; {} frames, {} thermo records",
        a.file.display(),
        end,
        stats.frames,
        stats.thermo
    );
    Ok(exit_code(&end))
}

/// Runs `info` (prints to stdout).
pub fn info(a: &InfoArgs) -> anyhow::Result<i32> {
    let r = read_info(&a.file)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{r}");
    }
    Ok(if r.complete { 0 } else { EXIT_TRUNCATED })
}
