//! The `grainflow-analyze` command line: attach to a running simulator and
//! analyse its frames. The `grainflow-analyze` binary and the launcher's
//! `grainflow analyze ...` both call [`main_with`].
//!
//! Exit status: 0 the run ended with the simulator's end-of-run marker
//! (completed or interrupted), the user stopped the analyzer, or a replay
//! read a complete recording; 1 an error (bad input, schema mismatch,
//! transport failure); 2 bad command line; 3 the simulator vanished without
//! an end-of-run marker (killed); 4 the simulator reported a failed run;
//! 5 a replayed recording was truncated (every complete chunk was read) or
//! incomplete (frames dropped, or fewer than its end record counts; a
//! warning says which). A command-line value that cannot be used (a
//! negative or non-finite `--wait`) is a command-line error (2). A closed
//! stdout (`info FILE | head`) is not an error: the output is unwanted.

use crate::analysis::{Analysis, Fluctuation, Report, Settings, StartPolicy, Targets};
use crate::framelog::FrameLog;
use crate::record::republish::{RepublishOptions, Republisher};
use crate::record::writer::refuse_existing;
use crate::report;
use crate::source::live::{LiveOptions, LiveSource};
use crate::source::{
    Consumer, End, Flow, Frame, FrameSource, RunInfo, SourceProgress, SourceStats, StreamError,
};
use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use grainflow_schemas::{service, RunId, ThermoRecord};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Duration;
use std::time::Instant;

pub mod fit;
mod recording;
mod stdout;
mod timing;

use recording as reccli;
pub use recording::{exit_code, replay_exit_code};
pub use stdout::print_stdout;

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
    /// Record a run into an MCAP file (a recorder process beside the analyzer).
    Record(reccli::RecordArgs),
    /// Run the analyzer on a recording, as fast as it can.
    Replay(ReplayCmd),
    /// Describe a recording: channels, counts, frames, time range, run, scene,
    /// schema version.
    Info(reccli::InfoArgs),
    /// Fit the transport coefficients and r across runs: the points of the
    /// steady runs' profiles.json files pooled; writes table.json, table.md
    /// and points.csv.
    Fit(fit::FitArgs),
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
    #[arg(long, value_name = "SECS", value_parser = reccli::parse_seconds)]
    wait: Option<Duration>,
    /// Frames to queue in shared memory (capped by the simulator's --buffer).
    #[arg(long, default_value_t = 4)]
    buffer: usize,
    /// Write one JSON line per received frame (index, step, counts,
    /// checksum). An existing file is refused unless --overwrite is given.
    #[arg(long, value_name = "FILE")]
    frame_log: Option<PathBuf>,
    /// Write the last frame's grain and contact records as JSON at the end.
    /// An existing file is refused unless --overwrite is given.
    #[arg(long, value_name = "FILE")]
    last_frame: Option<PathBuf>,
    #[command(flatten)]
    analysis: AnalysisArgs,
    #[command(flatten)]
    record: reccli::RecordOutputArgs,
    /// Sleep this many milliseconds after every frame (a deliberately slow
    /// subscriber, for testing lossy delivery).
    #[arg(long, value_name = "MS", hide = true)]
    delay_ms: Option<u64>,
    /// Save the analysis at every checkpoint marker of the stream (the
    /// simulator's `--checkpoint-every`) as DIR/analyzer-<step>.gfack, the
    /// newest two kept (analyzer/README.md, Checkpoints).
    #[arg(long, value_name = "DIR")]
    checkpoint_dir: Option<PathBuf>,
    /// Go on from an analyzer checkpoint: attach to the run resumed from
    /// the simulator's checkpoint of the same step (`grainflow-sim resume`),
    /// with the analysis options the checkpoint was made with.
    #[arg(long, value_name = "FILE")]
    resume: Option<PathBuf>,
}

/// Parses `args` (the first is the program name) and runs the command;
/// exits the process with its status.
pub fn main_with<I, T>(args: I) -> !
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    init_logging();
    let cli = Cli::parse_from(args);
    let r = match cli.command {
        Command::Live(a) => live(a),
        Command::Record(a) => reccli::record(&a),
        Command::Replay(a) => replay(a),
        Command::Info(a) => reccli::info(&a),
        Command::Fit(a) => fit::fit(&a),
    };
    match r {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            // A recording truncated before anything recoverable is still a
            // truncated recording (analyzer/README.md, Exit statuses).
            let cut = e.chain().any(|c| {
                matches!(
                    c.downcast_ref::<crate::record::RecordingError>(),
                    Some(crate::record::RecordingError::CutBeforeRun { .. })
                )
            });
            std::process::exit(if cut {
                crate::record::EXIT_TRUNCATED
            } else {
                1
            });
        }
    }
}

pub use grainflow_schemas::logging::init as init_logging;

/// Default seconds between dashboard refreshes (`--report-every`).
pub const DEFAULT_REPORT_EVERY: f64 = 1.0;

/// Analysis options shared by `live` and `replay`.
#[derive(clap::Args, Clone, Debug)]
pub struct AnalysisArgs {
    /// Directory for profiles.json, terms.svg, profiles.svg and report.json
    /// (replaced every 5 s during the run and at the end, each by a complete
    /// new file renamed over the old one).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Fluctuation definition: about the time-averaged profile (ensemble) or
    /// the same frame's profile (frame).
    #[arg(long, value_parser = ["ensemble", "frame"], default_value = "ensemble")]
    pub fluctuation: String,
    /// When frames enter the ensemble: auto (once steady), step:N, frame:N.
    #[arg(long, default_value = "auto")]
    pub start: String,
    /// Bin spacing in mean diameters.
    #[arg(long, default_value_t = crate::cg::streamlines::DEFAULT_BIN_SPACING)]
    pub bin_spacing: f64,
    /// Target relative standard error of the bulk μ.
    #[arg(long, default_value_t = Targets::default().rel_err_mu)]
    pub target_mu: f64,
    /// Target relative standard error of the bulk T.
    #[arg(long, default_value_t = Targets::default().rel_err_t)]
    pub target_temperature: f64,
    /// Target standard error of the bulk residual over the bulk χ.
    #[arg(long, default_value_t = Targets::default().rel_err_residual)]
    pub target_residual: f64,
    /// Steady when |Ė| averaged over 100 steps is below this (analyzer/README.md, Steady state).
    #[arg(long, default_value_t = Settings::default().steady_threshold)]
    pub steady_threshold: f64,
    /// Converged also needs the bulk μ, T and residual stationary: the
    /// second half's mean within this many combined standard errors of the
    /// first half's.
    #[arg(long, default_value_t = crate::stats::drift::DEFAULT_DRIFT_Z)]
    pub drift_z: f64,
    /// Auto start also waits for a pressure servo to settle: the trailing
    /// window (steps) over which the mean top-plate pressure is compared
    /// with the imposed one.
    #[arg(long, value_name = "STEPS", default_value_t = crate::stats::steady::DEFAULT_SERVO_WINDOW_STEPS)]
    pub servo_window: u64,
    /// Relative tolerance of that comparison (see --servo-window).
    #[arg(long, default_value_t = crate::stats::steady::DEFAULT_SERVO_TOLERANCE)]
    pub servo_tolerance: f64,
    /// Seconds between dashboard refreshes (at least 1).
    #[arg(long, default_value_t = DEFAULT_REPORT_EVERY)]
    pub report_every: f64,
    /// End the stream once the convergence targets are met.
    #[arg(long)]
    pub stop_when_converged: bool,
    /// No dashboard or log lines.
    #[arg(long)]
    pub quiet: bool,
    /// Also append the log lines (one per refresh) to this file.
    #[arg(long, value_name = "FILE")]
    pub log_file: Option<PathBuf>,
    /// Append one JSON line per report (every refresh and at the end) with
    /// the full report, profiles included (an existing file is kept and
    /// appended to).
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// At the end, print where the analysis's time went (stderr): the
    /// phases of the coarse-graining, the rest of each frame's analysis and
    /// the reports, per frame and per grain record (only in a build with
    /// the `timing` feature).
    #[arg(long)]
    pub timing: bool,
    /// The reference point of the live fits.
    #[command(flatten)]
    pub reference: fit::FitOptions,
}

impl AnalysisArgs {
    /// The analysis settings these options give; errors name the option.
    pub fn settings(&self) -> Result<Settings> {
        let start: StartPolicy = self
            .start
            .parse()
            .map_err(|e| anyhow::anyhow!("--start {e}"))?;
        timing::check_flag(self.timing)?;
        if self.servo_window == 0 {
            anyhow::bail!("--servo-window 0: must be at least 1 step");
        }
        for (k, v) in [
            ("--bin-spacing", self.bin_spacing),
            ("--target-mu", self.target_mu),
            ("--target-temperature", self.target_temperature),
            ("--target-residual", self.target_residual),
            ("--steady-threshold", self.steady_threshold),
            ("--drift-z", self.drift_z),
            ("--servo-tolerance", self.servo_tolerance),
            ("--report-every", self.report_every),
        ] {
            if !(v.is_finite() && v > 0.0) {
                anyhow::bail!("{k} {v}: must be positive");
            }
        }
        if Duration::try_from_secs_f64(self.report_every).is_err() {
            anyhow::bail!("--report-every {}: too long", self.report_every);
        }
        Ok(Settings {
            fluctuation: if self.fluctuation == "frame" {
                Fluctuation::Frame
            } else {
                Fluctuation::Ensemble
            },
            start,
            bin_spacing: Some(self.bin_spacing),
            targets: Targets {
                rel_err_mu: self.target_mu,
                rel_err_t: self.target_temperature,
                rel_err_residual: self.target_residual,
                drift_z: self.drift_z,
            },
            steady_threshold: self.steady_threshold,
            servo_window_steps: self.servo_window,
            servo_tolerance: self.servo_tolerance,
        })
    }
}

/// How often `--out DIR` is rewritten during a run.
const OUTPUT_REFRESH: Duration = Duration::from_secs(5);

/// The analysis with its live dashboard and its output files.
pub struct LiveReport {
    /// The analysis.
    pub analysis: Analysis,
    out: Option<PathBuf>,
    every: Duration,
    last: Option<Instant>,
    tty: bool,
    quiet: bool,
    log_file: Option<std::fs::File>,
    report_file: Option<std::io::BufWriter<std::fs::File>>,
    last_outputs: Option<Instant>,
    stop_when_converged: bool,
    redraw: report::dashboard::Redraw,
    t0: Instant,
    first_step: Option<u64>,
    /// The report built at the end of the run, and its profiles JSON when
    /// the output files needed it, for the recorder to reuse.
    final_report: Option<(Report, Option<serde_json::Value>)>,
    /// With `--timing`: the time of the frames' analysis and of the reports.
    timing: Option<timing::Timing>,
    /// `--checkpoint-dir`.
    checkpoint_dir: Option<PathBuf>,
    /// The run (from the stream), for the checkpoints.
    info: RunInfo,
}

impl LiveReport {
    /// From the options and the settings they give
    /// ([`AnalysisArgs::settings`]).
    pub fn new(a: &AnalysisArgs, settings: Settings) -> Result<Self> {
        if let Some(d) = &a.out {
            std::fs::create_dir_all(d)
                .with_context(|| format!("creating output directory {}", d.display()))?;
        }
        let mut analysis = Analysis::new(settings);
        analysis.set_fit_settings(a.reference.fit_settings()?);
        Ok(LiveReport {
            analysis,
            out: a.out.clone(),
            every: Duration::try_from_secs_f64(a.report_every.max(1.0))
                .map_err(|_| anyhow::anyhow!("--report-every {}: too long", a.report_every))?,
            last: None,
            tty: std::io::stderr().is_terminal(),
            quiet: a.quiet,
            log_file: match &a.log_file {
                Some(p) => Some(
                    std::fs::OpenOptions::new()
                        .create(true)
                        .append(true)
                        .open(p)
                        .with_context(|| format!("opening log file {}", p.display()))?,
                ),
                None => None,
            },
            report_file: match &a.report {
                Some(p) => Some(std::io::BufWriter::new(
                    std::fs::OpenOptions::new()
                        .create(true)
                        .append(true)
                        .open(p)
                        .with_context(|| format!("opening report file {}", p.display()))?,
                )),
                None => None,
            },
            last_outputs: None,
            stop_when_converged: a.stop_when_converged,
            redraw: Default::default(),
            t0: Instant::now(),
            first_step: None,
            final_report: None,
            timing: timing::Timing::from_flag(a.timing),
            checkpoint_dir: None,
            info: RunInfo::default(),
        })
    }

    /// Whether [`LiveReport::draw`] has anywhere to draw.
    fn draws(&self) -> bool {
        !(self.quiet && self.log_file.is_none() && self.report_file.is_none())
    }

    fn draw(&mut self, r: &Report, last_step: u64) {
        if !self.draws() {
            return;
        }
        let el = self.t0.elapsed().as_secs_f64().max(1e-9);
        let rates = format!(
            "rates: {:.1} frames/s, {:.0} simulator steps/s",
            r.frames.received as f64 / el,
            (last_step - self.first_step.unwrap_or(last_step)) as f64 / el
        );
        if let Some(f) = self.report_file.as_mut() {
            if let Ok(j) = serde_json::to_string(r) {
                let _ = writeln!(f, "{j}");
                let _ = f.flush();
            }
        }
        let line = format!("{} | {rates}", report::dashboard::log_line(r));
        if let Some(f) = self.log_file.as_mut() {
            let _ = writeln!(f, "{line}");
        }
        if self.quiet {
            return;
        }
        if self.tty {
            let text = format!("{}\n{rates}", report::dashboard::dashboard(r));
            let _ = self
                .redraw
                .draw_on_terminal(&mut std::io::stderr().lock(), &text);
        } else {
            tracing::info!("{line}");
        }
    }

    /// Writes profiles.json, terms.svg, profiles.svg and report.json of
    /// the report `r` into the output directory, each replaced atomically
    /// ([`report::write_atomic`]).
    pub fn write_outputs(&self, r: &Report) -> Result<()> {
        let Some(d) = &self.out else { return Ok(()) };
        self.write_files(d, r, &report::profiles::profiles_json(r))
    }

    /// [`LiveReport::write_outputs`] with the profiles JSON of `r` given.
    fn write_files(
        &self,
        d: &std::path::Path,
        r: &Report,
        profiles: &serde_json::Value,
    ) -> Result<()> {
        for (name, text) in [
            ("profiles.json", serde_json::to_string_pretty(profiles)?),
            ("terms.svg", report::plot::terms_svg(profiles)),
            ("profiles.svg", report::plot::profiles_svg(profiles)),
            ("report.json", serde_json::to_string_pretty(r)?),
        ] {
            report::write_atomic(&d.join(name), text.as_bytes())?;
        }
        Ok(())
    }
}

impl Consumer for LiveReport {
    type Error = anyhow::Error;

    fn begin(&mut self, info: &RunInfo) -> Result<()> {
        self.info = info.clone();
        Ok(self.analysis.begin(info)?)
    }
    fn checkpoint(&mut self, step: u64, at: &SourceProgress) -> Result<()> {
        let Some(dir) = &self.checkpoint_dir else {
            return Ok(());
        };
        let t0 = Instant::now();
        let body = crate::checkpoint::Body {
            analysis: self.analysis.snapshot(),
            progress: *at,
        };
        let (path, size) = crate::checkpoint::write(dir, step, &self.info, &body)?;
        tracing::info!(
            "checkpoint at step {step}: {} ({:.2} MiB, {:.3} s)",
            path.display(),
            size as f64 / 1048576.0,
            t0.elapsed().as_secs_f64()
        );
        Ok(())
    }
    fn frame(&mut self, f: &Frame<'_>) -> Result<Flow> {
        let clock = self.timing.as_ref().map(|t| t.frame_start(&self.analysis));
        let flow = self.analysis.frame(f)?;
        if let (Some(timing), Some(clock)) = (&mut self.timing, clock) {
            timing.frame_end(clock, f, &mut self.analysis);
        }
        let t_report = self.timing.is_some().then(Instant::now);
        self.first_step.get_or_insert(f.header.step);
        let draw_due = self.last.is_none_or(|t| t.elapsed() >= self.every);
        if draw_due {
            self.last = Some(Instant::now());
        }
        // The output files are refreshed every few seconds during the run.
        let outputs_due = self.out.is_some()
            && self
                .last_outputs
                .is_none_or(|t| t.elapsed() >= OUTPUT_REFRESH);
        if outputs_due {
            self.last_outputs = Some(Instant::now());
        }
        let mut converged = None;
        if (draw_due && self.draws()) || outputs_due {
            // The bins' error bars go only into the files (and the
            // `--report` lines), not into the dashboard.
            let r = if outputs_due || self.report_file.is_some() {
                self.analysis.report()
            } else {
                self.analysis.dashboard_report()
            };
            if draw_due {
                self.draw(&r, f.header.step);
            }
            if outputs_due {
                self.write_outputs(&r)?;
            }
            // The report's flag is `is_converged()` (same profile, same
            // drifts): no second ensemble profile on a refresh frame.
            converged = Some(r.convergence.converged);
        }
        if let (Some(timing), Some(t)) = (&mut self.timing, t_report) {
            timing.add_report(t);
        }
        if self.stop_when_converged && converged.unwrap_or_else(|| self.analysis.is_converged()) {
            tracing::info!("converged: stopping");
            return Ok(Flow::Stop);
        }
        Ok(flow)
    }
    fn thermo(&mut self, t: &ThermoRecord) -> Result<Flow> {
        Ok(self.analysis.thermo(t)?)
    }
    fn finish(&mut self, end: &End, stats: &SourceStats) -> Result<()> {
        self.analysis.finish(end, stats)?;
        let t_report = Instant::now();
        let r = self.analysis.report();
        if let Some(s) = self.analysis.last_step() {
            self.draw(&r, s);
        }
        let profiles = self
            .out
            .is_some()
            .then(|| report::profiles::profiles_json(&r));
        let written = match (&self.out, &profiles) {
            (Some(d), Some(p)) => self.write_files(d, &r, p),
            _ => Ok(()),
        };
        self.final_report = Some((r, profiles));
        if let Some(timing) = &mut self.timing {
            timing.add_report(t_report);
            eprint!("{}", timing.table(&self.analysis));
        }
        written
    }
}

/// `replay FILE [analysis options]`.
#[derive(clap::Args)]
struct ReplayCmd {
    #[command(flatten)]
    replay: reccli::ReplayArgs,
    #[command(flatten)]
    analysis: AnalysisArgs,
    /// Republish the recorded frames over iceoryx2 (lossless) instead of
    /// analysing them, for a live analyzer or another tool.
    #[arg(long)]
    publish: bool,
    /// Run id of the republished stream (default: a new one, printed).
    #[arg(long, requires = "publish")]
    run_id: Option<String>,
    /// Subscribers to wait for before the first frame.
    #[arg(long, default_value_t = 1, requires = "publish")]
    subscribers: usize,
    /// Seconds to wait for them.
    #[arg(
        long,
        value_name = "SECS",
        default_value = "60",
        value_parser = reccli::parse_seconds,
        requires = "publish"
    )]
    wait_subscribers: Duration,
    /// Pace the frames by their simulation time (see --seconds-per-time-unit)
    /// instead of as fast as the subscribers read.
    #[arg(long, requires = "publish")]
    realtime: bool,
    /// With --realtime: wall seconds per unit of simulation time.
    #[arg(long, default_value_t = 1e-3, requires = "realtime")]
    seconds_per_time_unit: f64,
}

fn replay(a: ReplayCmd) -> Result<i32> {
    if a.publish {
        if !(a.seconds_per_time_unit.is_finite() && a.seconds_per_time_unit > 0.0) {
            anyhow::bail!(
                "--seconds-per-time-unit {}: must be positive",
                a.seconds_per_time_unit
            );
        }
        let run_id = match &a.run_id {
            Some(r) => RunId::new(r)?,
            None => RunId::generate(),
        };
        let mut rp = Republisher::new(RepublishOptions {
            run_id,
            subscribers: a.subscribers,
            wait_subscribers: a.wait_subscribers,
            realtime: a.realtime,
            seconds_per_time_unit: a.seconds_per_time_unit,
        });
        return reccli::replay(&a.replay, &mut rp);
    }
    let mut report = LiveReport::new(&a.analysis, a.analysis.settings()?)?;
    reccli::replay(&a.replay, &mut report)
}

/// A consumer whose errors are `anyhow` errors (the binary's edge), so that
/// consumers of different error types share a [`Tee`].
struct Anyhow<'a, C>(&'a mut C);

impl<C> Consumer for Anyhow<'_, C>
where
    C: Consumer,
    C::Error: Into<anyhow::Error>,
{
    type Error = anyhow::Error;

    fn begin(&mut self, info: &RunInfo) -> Result<()> {
        self.0.begin(info).map_err(Into::into)
    }
    fn frame(&mut self, f: &Frame<'_>) -> Result<Flow> {
        self.0.frame(f).map_err(Into::into)
    }
    fn thermo(&mut self, t: &ThermoRecord) -> Result<Flow> {
        self.0.thermo(t).map_err(Into::into)
    }
    fn checkpoint(&mut self, step: u64, at: &SourceProgress) -> Result<()> {
        self.0.checkpoint(step, at).map_err(Into::into)
    }
    fn finish(&mut self, end: &End, stats: &SourceStats) -> Result<()> {
        self.0.finish(end, stats).map_err(Into::into)
    }
}

/// Several consumers fed by one source, in order.
struct Tee<'a>(Vec<&'a mut dyn Consumer<Error = anyhow::Error>>);

impl Consumer for Tee<'_> {
    type Error = anyhow::Error;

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
    fn checkpoint(&mut self, step: u64, at: &SourceProgress) -> Result<()> {
        self.0.iter_mut().try_for_each(|c| c.checkpoint(step, at))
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
        let mut text = String::new();
        if runs.is_empty() {
            text.push_str("no runs publishing\n");
        }
        for r in runs {
            use std::fmt::Write as _;
            let _ = match r.info {
                Ok(i) => writeln!(
                    text,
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
                Err(e) => writeln!(text, "{}  (unreadable: {e})", r.run_id),
            };
        }
        print_stdout(&text)?;
        return Ok(0);
    }
    let opts = LiveOptions {
        run_id: a.run_id.as_deref().map(RunId::new).transpose()?,
        wait: a.wait,
        buffer: a.buffer,
        ..Default::default()
    };
    // Bad analysis options, and an existing --record file, fail before
    // waiting for a run.
    let settings = a.analysis.settings()?;
    a.record.check_target()?;
    // The diagnostic outputs follow the recording's rule: an existing file
    // is refused unless --overwrite, before waiting for a run.
    let overwrite = a.record.options.overwrite;
    for (what, p) in [("frame log", &a.frame_log), ("last frame", &a.last_frame)] {
        if let Some(p) = p {
            refuse_existing(what, p, overwrite)?;
        }
    }
    let mut source = LiveSource::connect(opts)?;
    tracing::info!(
        "attached to run {} (scene {:?}, {}D, {})",
        source.run_id(),
        source.info().scene,
        source.info().dim,
        source.info().delivery.name()
    );
    let mut log = match &a.frame_log {
        Some(p) => Some(FrameLog::new(std::io::BufWriter::new(
            std::fs::OpenOptions::new()
                .write(true)
                .truncate(true)
                .create(overwrite)
                .create_new(!overwrite)
                .open(p)
                .with_context(|| format!("creating frame log {}", p.display()))?,
        ))),
        None => None,
    };
    let mut report = LiveReport::new(&a.analysis, settings)?;
    report.checkpoint_dir = a.checkpoint_dir.clone();
    if let Some(p) = &a.resume {
        let (header, body) = crate::checkpoint::read(p)?;
        if header.scene != source.info().scene {
            anyhow::bail!(
                "{}: a checkpoint of scene {:?}; run {} runs scene {:?}",
                p.display(),
                header.scene,
                source.run_id(),
                source.info().scene
            );
        }
        let fit = report.analysis.fit_settings().clone();
        report.analysis = Analysis::restore(settings, fit, body.analysis)
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        source.resume_from(body.progress);
        tracing::info!(
            "resuming the analysis at step {} from {}",
            header.step,
            p.display()
        );
    }
    let mut recorder = a.record.recorder()?;
    let mut log_any = log.as_mut().map(|l| {
        l.delay = Duration::from_millis(a.delay_ms.unwrap_or(0));
        l.last_frame_path = a.last_frame.clone();
        Anyhow(l)
    });
    let mut recorder_any = recorder.as_mut().map(Anyhow);
    let mut consumers: Vec<&mut dyn Consumer<Error = anyhow::Error>> = vec![&mut report];
    if let Some(l) = log_any.as_mut() {
        consumers.push(l);
    }
    if let Some(r) = recorder_any.as_mut() {
        consumers.push(r);
    }
    let mut tee = Tee(consumers);
    let result = source
        .run(&mut tee)
        .map_err(StreamError::into_error::<anyhow::Error>);
    drop(tee);
    let recorded = match recorder {
        Some(r) => finish_recording(r, &mut report),
        None => Ok(()),
    };
    // The first error is the one shown: the run's (which is the recorder's
    // own first write error when that ended the run), then the recorder's.
    let (end, stats) = match (result, recorded) {
        (Err(e), Err(later)) => {
            let (first, later) = (format!("{e:#}"), format!("{later:#}"));
            if !later.contains(&first) && !first.contains(&later) {
                tracing::error!("error: {later}");
            }
            return Err(e);
        }
        (Err(e), Ok(())) | (Ok(_), Err(e)) => return Err(e),
        (Ok(x), Ok(())) => x,
    };
    tracing::info!(
        "run {} ended: {}; {} frames received, {} missed, {} thermo records",
        source.run_id(),
        end,
        stats.frames,
        stats.missed,
        stats.thermo
    );
    if let End::PublisherLost { last_step } = &end {
        tracing::error!(
            "error: the simulator of run {} vanished without an end-of-run marker (last step received: {}); results cover the frames received",
            source.run_id(),
            last_step.map_or("none".to_string(), |s| s.to_string())
        );
    }
    Ok(reccli::exit_code(&end))
}

/// Adds the final reports to a `live --record` recording and finalises it.
/// A recorder whose writes failed is only closed: its error (the first one,
/// with its cause) is what it returns.
fn finish_recording(mut r: crate::record::McapRecorder, report: &mut LiveReport) -> Result<()> {
    use crate::record::topics::{report_name, PROFILES, SUMMARY};
    if r.failure().is_none() {
        // The report finish built, unless the run ended before it.
        let (summary, profiles) = match report.final_report.take() {
            Some(f) => f,
            None => (report.analysis.report(), None),
        };
        let profiles = profiles.unwrap_or_else(|| report::profiles::profiles_json(&summary));
        r.write_report(report_name(PROFILES), &profiles)?;
        r.write_report(report_name(SUMMARY), &serde_json::to_value(summary)?)?;
    }
    Ok(r.close()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Parser)]
    struct Args {
        #[command(flatten)]
        analysis: AnalysisArgs,
    }

    fn analysis_args(args: &[&str]) -> AnalysisArgs {
        Args::try_parse_from(std::iter::once("test").chain(args.iter().copied()))
            .unwrap()
            .analysis
    }

    fn dir(name: &str) -> PathBuf {
        crate::test_dir::scratch(&format!("cli-{name}"))
    }

    /// Regression: `--report FILE` ("Append one JSON line per report") was
    /// opened with `File::create`, destroying the lines already there.
    #[test]
    fn report_file_is_appended_to_not_truncated() {
        let d = dir("report-append");
        let p = d.join("reports.jsonl");
        std::fs::write(&p, "{\"earlier\": 1}\n").unwrap();
        let a = analysis_args(&["--quiet", "--report", p.to_str().unwrap()]);
        let mut lr = LiveReport::new(&a, a.settings().unwrap()).unwrap();
        let r = lr.analysis.report();
        lr.draw(&r, 0);
        drop(lr);
        let text = std::fs::read_to_string(&p).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2, "{text}");
        assert_eq!(lines[0], "{\"earlier\": 1}");
        serde_json::from_str::<serde_json::Value>(lines[1]).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }

    /// Regression: profiles.json, report.json and the SVGs were rewritten in
    /// place (`std::fs::write`), so a kill mid-write truncated the last good
    /// copy. Each is now a new file renamed over the old one: a hard link
    /// to the old file keeps the old content whole.
    #[test]
    fn outputs_are_replaced_by_rename_not_rewritten_in_place() {
        let d = dir("outputs");
        let a = analysis_args(&["--quiet", "--out", d.to_str().unwrap()]);
        let mut lr = LiveReport::new(&a, a.settings().unwrap()).unwrap();
        let r = lr.analysis.report();
        let names = ["profiles.json", "terms.svg", "profiles.svg", "report.json"];
        for n in names {
            std::fs::write(d.join(n), "last good copy").unwrap();
            std::fs::hard_link(d.join(n), d.join(format!("{n}.old"))).unwrap();
        }
        lr.write_outputs(&r).unwrap();
        for n in names {
            let old = std::fs::read_to_string(d.join(format!("{n}.old"))).unwrap();
            assert_eq!(old, "last good copy", "{n} was rewritten in place");
            let new = std::fs::read_to_string(d.join(n)).unwrap();
            assert_ne!(new, "last good copy", "{n} not written");
        }
        serde_json::from_str::<serde_json::Value>(
            &std::fs::read_to_string(d.join("profiles.json")).unwrap(),
        )
        .unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }

    /// Regression: `--report-every 1e30` passed the positivity check and
    /// then panicked in `Duration::from_secs_f64`.
    #[test]
    fn report_every_too_long_is_an_error_naming_the_option() {
        let a = analysis_args(&["--report-every", "1e30"]);
        let e = format!("{:#}", a.settings().unwrap_err());
        assert!(e.contains("--report-every"), "{e}");
    }

    /// Regression: durations were unchecked (`--wait=-1`, `--wait nan`,
    /// `--wait-subscribers 1e30` panicked): clap now refuses them, naming
    /// the option, with the command-line error status.
    #[test]
    fn bad_durations_are_command_line_errors() {
        for args in [
            &["grainflow-analyze", "live", "--wait=-1"][..],
            &["grainflow-analyze", "live", "--wait", "nan"],
            &["grainflow-analyze", "record", "--wait", "1e30", "x.mcap"],
            &[
                "grainflow-analyze",
                "replay",
                "--publish",
                "--wait-subscribers",
                "1e30",
                "x.mcap",
            ],
        ] {
            let e = Cli::try_parse_from(args).err().expect("refused");
            assert_eq!(e.exit_code(), 2, "{args:?}");
            assert!(e.to_string().contains("--wait"), "{args:?}: {e}");
        }
        let ok = Cli::try_parse_from(["grainflow-analyze", "live", "--wait", "0.5"]);
        assert!(ok.is_ok());
    }
}
