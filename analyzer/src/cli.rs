//! The `grainflow-analyze` command line: attach to a running simulator and
//! analyse its frames. The `grainflow-analyze` binary and the launcher's
//! `grainflow analyze ...` both call [`main_with`].
//!
//! Exit status: 0 the run ended with the simulator's end-of-run marker
//! (completed or interrupted) or the user stopped the analyzer; 1 an error
//! (bad input, schema mismatch, transport failure); 2 bad command line;
//! 3 the simulator vanished without an end-of-run marker (killed); 4 the
//! simulator reported a failed run.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use crate::framelog::FrameLog;
use crate::source::live::{LiveOptions, LiveSource};
use crate::source::{Consumer, End, Flow, Frame, FrameSource, RunInfo, SourceStats};
use grainflow_schemas::{service, RunId, ThermoRecord};
use std::path::PathBuf;
use std::time::Duration;

/// Exit status when the publisher vanished without an end-of-run marker.
const EXIT_PUBLISHER_LOST: i32 = 3;
/// Exit status when the simulator reported a failed run.
const EXIT_SIMULATOR_FAILED: i32 = 4;

#[derive(Parser)]
#[command(
    name = "grainflow-analyze",
    version,
    about = "Streaming analyzer of grainflow frames"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Attach to a running (or not yet started) simulator.
    Live(LiveArgs),
    /// Benchmark the frame transport against a Unix-socket baseline.
    BenchTransport(crate::bench::TransportBenchArgs),
}

#[derive(clap::Args)]
struct LiveArgs {
    /// Run id to attach to (default: the only run publishing).
    #[arg(long)]
    run_id: Option<String>,
    /// List the runs currently publishing and exit.
    #[arg(long)]
    list: bool,
    /// Give up waiting for the simulator after SECS (default: wait forever).
    #[arg(long, value_name = "SECS")]
    wait: Option<f64>,
    /// Frames to queue in shared memory (capped by the simulator's --buffer).
    #[arg(long, default_value_t = 4)]
    buffer: usize,
    /// Write one JSON line per received frame (index, step, counts, checksum).
    #[arg(long, value_name = "FILE")]
    frame_log: Option<PathBuf>,
    /// Write the last frame's grain and contact records as JSON at the end.
    #[arg(long, value_name = "FILE")]
    last_frame: Option<PathBuf>,
    /// Sleep this many milliseconds after every frame (a deliberately slow
    /// subscriber, for testing lossy delivery).
    #[arg(long, value_name = "MS", hide = true)]
    delay_ms: Option<u64>,
}

/// Parses `args` (the first is the program name) and runs the command;
/// exits the process with its status.
pub fn main_with<I, T>(args: I) -> !
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = Cli::parse_from(args);
    let r = match cli.command {
        Command::Live(a) => live(a),
        Command::BenchTransport(a) => crate::bench::transport(&a).map(|()| 0),
    };
    match r {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}

/// Several consumers fed by one source, in order.
struct Tee<'a>(Vec<&'a mut dyn Consumer>);

impl Consumer for Tee<'_> {
    fn begin(&mut self, info: &RunInfo) -> Result<()> {
        self.0.iter_mut().try_for_each(|c| c.begin(info))
    }
    fn frame(&mut self, f: &Frame<'_>) -> Result<Flow> {
        let mut flow = Flow::Continue;
        for c in self.0.iter_mut() {
            if c.frame(f)? == Flow::Stop {
                flow = Flow::Stop;
            }
        }
        Ok(flow)
    }
    fn thermo(&mut self, t: &ThermoRecord) -> Result<Flow> {
        let mut flow = Flow::Continue;
        for c in self.0.iter_mut() {
            if c.thermo(t)? == Flow::Stop {
                flow = Flow::Stop;
            }
        }
        Ok(flow)
    }
    fn finish(&mut self, end: &End, stats: &SourceStats) -> Result<()> {
        // Every consumer finalises, even if an earlier one fails.
        let mut first_err = None;
        for c in self.0.iter_mut() {
            if let Err(e) = c.finish(end, stats) {
                first_err.get_or_insert(e);
            }
        }
        first_err.map_or(Ok(()), Err)
    }
}

fn live(a: LiveArgs) -> Result<i32> {
    if a.list {
        let runs = service::list_runs(&service::config()).map_err(anyhow::Error::msg)?;
        if runs.is_empty() {
            println!("no runs publishing");
        }
        for r in runs {
            match r.info {
                Ok(i) => println!(
                    "{}  scene {:?}  {}D  {}  {} grains  schema v{}  pid {}  {} process(es) attached",
                    r.run_id,
                    i.scene,
                    i.dim,
                    i.delivery.name(),
                    i.grain_capacity,
                    i.schema_version,
                    i.pid,
                    r.nodes
                ),
                Err(e) => println!("{}  (unreadable: {e})", r.run_id),
            }
        }
        return Ok(0);
    }
    let opts = LiveOptions {
        run_id: a.run_id.as_deref().map(RunId::new).transpose()?,
        wait: a.wait.map(Duration::from_secs_f64),
        buffer: a.buffer,
        ..Default::default()
    };
    let mut source = LiveSource::connect(opts)?;
    eprintln!(
        "attached to run {} (scene {:?}, {}D, {})",
        source.run_id(),
        source.info().scene,
        source.info().dim,
        source.info().delivery.name()
    );
    let mut log = match &a.frame_log {
        Some(p) => Some(FrameLog::new(std::io::BufWriter::new(
            std::fs::File::create(p)
                .with_context(|| format!("creating frame log {}", p.display()))?,
        ))),
        None => None,
    };
    let mut consumers: Vec<&mut dyn Consumer> = Vec::new();
    if let Some(l) = log.as_mut() {
        l.delay = Duration::from_millis(a.delay_ms.unwrap_or(0));
        l.last_frame_path = a.last_frame.clone();
        consumers.push(l);
    }
    let mut tee = Tee(consumers);
    let (end, stats) = source.run(&mut tee)?;
    eprintln!(
        "run {} ended: {:?}; {} frames received, {} missed, {} thermo records",
        source.run_id(),
        end,
        stats.frames,
        stats.missed,
        stats.thermo
    );
    Ok(match end {
        End::PublisherLost { last_step } => {
            eprintln!(
                "error: the simulator of run {} vanished without an end-of-run marker (last step received: {}); results cover the frames received",
                source.run_id(),
                last_step.map_or("none".to_string(), |s| s.to_string())
            );
            EXIT_PUBLISHER_LOST
        }
        End::Marker { reason, .. } if reason == "failed" => EXIT_SIMULATOR_FAILED,
        _ => 0,
    })
}
