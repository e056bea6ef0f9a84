//! `grainflow`: the launcher. It runs the simulator and the analyzer as two
//! processes on one run id, side by side.
//!
//! * `grainflow` (no arguments): the embedded quickstart launch file.
//! * `grainflow launch FILE [--steps N] [--run-dir DIR] [--stop-when converged]`.
//! * `grainflow check FILE`: the launch file parses and its scene passes
//!   `grainflow-sim check`.
//! * `grainflow sweep FILE [--jobs N] [--dir DIR] [--resume]`: the runs of a
//!   sweep file, each a launch of its own, and the fit across them
//!   (`sweepfile.rs` reads the file, `sweep.rs` runs it).
//! * `grainflow sim ...` and `grainflow analyze ...`: the simulator's and the
//!   analyzer's own command lines (`grainflow-sim`, `grainflow-analyze`); the
//!   launcher starts its two processes this way, so one binary is enough.
//!
//! Before anything starts, the launch file and its scene get the same checks
//! as `grainflow check` (the simulator's own, errors naming the user's
//! files), and the run directory is a new one: `<run_dir>/<name>-<unix
//! time>` (`-2`, `-3`, ... when that exists), or `--run-dir DIR` if DIR is
//! missing or empty; a run never writes into another run's outputs.
//!
//! Exit status: 0 both processes succeeded; 1 a launcher error (bad launch
//! file, cannot start a process); 10 the simulator failed; 11 the analyzer
//! failed (the launcher then stops the simulator, which finalises its
//! outputs); 12 both failed; 130 interrupted (both finalised their outputs).
//!
//! The command line is parsed by clap; the launcher's reports go through
//! `tracing` to stderr (`RUST_LOG`, default `info`); signals to the children
//! are sent with rustix.

mod launchfile;
mod resume;
mod sweep;
mod sweepfile;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use grainflow_sim::scene::Scene;
use launchfile::LaunchFile;
use rustix::process::Signal;
use std::io::{BufRead, IsTerminal, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

const QUICKSTART_LAUNCH: &str = include_str!("../quickstart.toml");
const QUICKSTART_SCENE: &str = include_str!("../scenes/quickstart.toml");

const EXIT_SIM_FAILED: i32 = 10;
const EXIT_ANALYZER_FAILED: i32 = 11;
const EXIT_BOTH_FAILED: i32 = 12;
const EXIT_INTERRUPTED: i32 = 130;

fn main() {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // --help and --version go to stdout with status 0; a bad command
            // line is a launcher error (1), with clap's message and usage.
            let code = if e.use_stderr() { 1 } else { 0 };
            let _ = e.print();
            std::process::exit(code);
        }
    };
    let la = match cli.command {
        Some(Cmd::Sim { args }) => grainflow_sim::cli::main_with(
            std::iter::once(std::ffi::OsString::from("grainflow-sim")).chain(args),
        ),
        Some(Cmd::Analyze { args }) => grainflow_analyzer::cli::main_with(
            std::iter::once(std::ffi::OsString::from("grainflow-analyze")).chain(args),
        ),
        Some(Cmd::Sweep(a)) => {
            grainflow_schemas::logging::init();
            let code = std::env::current_exe()
                .context("locating the grainflow executable")
                .and_then(|exe| sweep::run(&a, &exe));
            match code {
                Ok(code) => std::process::exit(code),
                Err(e) => {
                    eprintln!("error: {e:#}");
                    std::process::exit(1);
                }
            }
        }
        Some(Cmd::Launch(a)) => Launch {
            check_only: false,
            exit_with_parent: a.exit_with_parent,
            file: Some(a.file),
            steps: a.steps,
            run_dir: a.run_dir,
            stop_when_converged: a.stop_when == Some(StopWhen::Converged),
            resume: a.resume,
        },
        Some(Cmd::Check { file }) => Launch {
            check_only: true,
            file: Some(file),
            ..Launch::default()
        },
        None => Launch::default(),
    };
    grainflow_schemas::logging::init();
    match real_main(&la) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}

/// Runs the simulator and the analyzer side by side on one run id; without a
/// command, the embedded quickstart.
#[derive(Debug, Parser)]
#[command(name = "grainflow", version)]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a launch file: the simulator and the analyzer on one run id.
    Launch(LaunchArgs),
    /// Run a sweep file: its runs, several at once, and the fit across them.
    Sweep(sweep::SweepArgs),
    /// Validate a launch file and its scene.
    Check {
        /// The launch file.
        file: PathBuf,
    },
    /// The simulator's command line (`grainflow-sim`).
    #[command(disable_help_flag = true)]
    Sim {
        /// Arguments of `grainflow-sim`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// The analyzer's command line (`grainflow-analyze`).
    #[command(disable_help_flag = true)]
    Analyze {
        /// Arguments of `grainflow-analyze`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
}

/// Arguments of `grainflow launch`.
#[derive(Debug, clap::Args)]
struct LaunchArgs {
    /// The launch file.
    file: PathBuf,
    /// Steps to run (overrides the launch file's and the scene's).
    #[arg(long, value_name = "N")]
    steps: Option<u64>,
    /// The run directory (created if missing; must be empty); default a new
    /// `<run_dir>/<name>-<unix time>` under the launch file's `run_dir`.
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    /// Go on with the killed or interrupted run in DIR (launched from this
    /// launch file) from the newest step at which both the simulator and
    /// the analyzer left a checkpoint in DIR/checkpoints.
    #[arg(long, value_name = "DIR", conflicts_with = "run_dir")]
    resume: Option<PathBuf>,
    /// Stop both processes once the analyzer's targets are met.
    #[arg(long, value_enum, value_name = "CONDITION")]
    stop_when: Option<StopWhen>,
    /// (For `grainflow sweep`.) Get SIGTERM when the process PID (the
    /// sweep) ends, killed or not: a killed sweep leaves no launch running
    /// on without it.
    #[arg(long, value_name = "PID", hide = true)]
    exit_with_parent: Option<i32>,
}

/// `--stop-when` conditions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum StopWhen {
    /// The analyzer converged (its target errors are met).
    Converged,
}

/// What the launcher does: a launch or a check of one launch file (none:
/// the embedded quickstart).
#[derive(Debug, Default)]
struct Launch {
    check_only: bool,
    file: Option<PathBuf>,
    steps: Option<u64>,
    run_dir: Option<PathBuf>,
    stop_when_converged: bool,
    exit_with_parent: Option<i32>,
    resume: Option<PathBuf>,
}

fn real_main(la: &Launch) -> Result<i32> {
    if let Some(parent) = la.exit_with_parent {
        rustix::process::set_parent_process_death_signal(Some(Signal::TERM))
            .context("asking for SIGTERM when the sweep ends")?;
        // The sweep may have ended before the request was in place.
        if rustix::process::getppid().map(|p| p.as_raw_nonzero().get()) != Some(parent) {
            tracing::warn!("grainflow: the sweep that started this launch has ended; not starting");
            return Ok(EXIT_INTERRUPTED);
        }
    }
    let (launch, launch_text, scene_text, scene_origin, scene_file) = match &la.file {
        None => {
            let l = LaunchFile::parse(QUICKSTART_LAUNCH, "launch/quickstart.toml (embedded)")?;
            (
                l,
                QUICKSTART_LAUNCH.to_string(),
                QUICKSTART_SCENE.to_string(),
                "launch/scenes/quickstart.toml (embedded)".to_string(),
                None,
            )
        }
        Some(p) => {
            let text = LaunchFile::read(p)?;
            let l = LaunchFile::parse(&text, &p.display().to_string())?;
            let (scene, origin, scene_path) = match (&l.scene, &l.scene_inline) {
                (Some(s), _) => {
                    let sp = p.parent().unwrap_or(Path::new(".")).join(s);
                    let text = std::fs::read_to_string(&sp).with_context(|| {
                        format!(
                            "{}: scene = {:?}: cannot read {}",
                            p.display(),
                            s,
                            sp.display()
                        )
                    })?;
                    (text, sp.display().to_string(), Some(sp))
                }
                (None, Some(inline)) => (
                    inline.clone(),
                    format!("{} (scene_inline)", p.display()),
                    None,
                ),
                (None, None) => unreachable!("checked by LaunchFile::parse"),
            };
            (l, text, scene, origin, scene_path)
        }
    };
    // The reference point of the live fits (a file relative to the launch
    // file, which must exist, or mu0/phi0).
    let launch_base = la
        .file
        .as_deref()
        .and_then(Path::parent)
        .unwrap_or(Path::new("launch"));
    let launch_origin = la
        .file
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| "launch/quickstart.toml (embedded)".into());
    let reference_args = launch
        .analyzer
        .reference_args(launch_base, &launch_origin)?;
    // The scene must pass the simulator's checks before anything starts;
    // errors name the user's scene file (or the launch file's scene_inline).
    let scene = validate_scene(&scene_text, &scene_origin)?;
    let exe = std::env::current_exe().context("locating the grainflow executable")?;
    if la.check_only {
        // An inline scene is checked from a copy named after the launch file.
        let (path, tmp) = match &scene_file {
            Some(p) => (p.clone(), None),
            None => {
                let t = std::env::temp_dir().join(format!(
                    "{}-scene_inline-{}.toml",
                    launch.name,
                    std::process::id()
                ));
                std::fs::write(&t, &scene_text)
                    .with_context(|| format!("writing {}", t.display()))?;
                (t.clone(), Some(t))
            }
        };
        let st = Command::new(&exe)
            .arg("sim")
            .arg("check")
            .arg(&path)
            .status();
        if let Some(t) = tmp {
            let _ = std::fs::remove_file(t);
        }
        let st = st.context("running the scene check")?;
        return Ok(if st.success() {
            println!("launch file {} ({}): valid", launch.name, scene_origin);
            0
        } else {
            tracing::error!(
                "grainflow: {}: its scene {scene_origin} failed the check",
                launch.name
            );
            1
        });
    }
    // The launcher's SIGINT/SIGTERM capture, before any child exists.
    let mut interrupt = Interrupt::install();
    let (dir, resume, run_id) = match &la.resume {
        Some(d) => {
            let r = resume::find(d, &launch_text, &scene_text)?;
            tracing::info!(
                "grainflow: resuming the run in {} at step {}",
                d.display(),
                r.step
            );
            let id = r.run_id.clone();
            (d.clone(), Some(r), id)
        }
        None => {
            let dir = match &la.run_dir {
                Some(d) => claim_run_dir(d)?,
                None => {
                    let stamp = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map(|d| d.as_secs())
                        .unwrap_or(0);
                    create_run_dir(&launch.run_dir, &format!("{}-{stamp}", launch.name))?
                }
            };
            write_new(&dir.join("launch.toml"), &launch_text)?;
            write_new(&dir.join("scene.toml"), &scene_text)?;
            (dir, None, grainflow_schemas::RunId::generate())
        }
    };
    tracing::info!(
        "grainflow: run {run_id}, scene {:?} ({}D), outputs in {}",
        scene.file.name,
        scene.file.dim,
        dir.display()
    );
    let steps = la.steps.or(launch.simulator.steps);
    let mut an = spawn_analyzer(
        &exe,
        &launch,
        &run_id,
        &dir,
        la.stop_when_converged,
        &reference_args,
        resume.as_ref(),
    )?;
    let mut sim = spawn_simulator(&exe, &launch, &run_id, &dir, steps, resume.as_ref())?;
    let append = resume.is_some();
    let an_log = forward_stderr(an.stderr.take(), dir.join("analyzer.log"), true, append);
    let sim_log = forward_stderr(sim.stderr.take(), dir.join("simulator.log"), false, append);
    let ended = supervise(&mut sim, &mut an, la.stop_when_converged, &mut || {
        interrupt.poll()
    });
    let _ = an_log.join();
    let _ = sim_log.join();
    // After an interrupt, a process that ended otherwise than an
    // interrupted one does is reported too (the exit status stays 130).
    let failed = if ended.interrupted {
        "ended after the interrupt"
    } else {
        "failed"
    };
    if !ended.sim_ok() {
        tracing::error!(
            "grainflow: the simulator {failed} (status {}):\n{}",
            fmt_status(ended.sim),
            tail(&dir.join("simulator.log"), 8)
        );
    }
    if !ended.an_ok() {
        tracing::error!(
            "grainflow: the analyzer {failed} (status {}):\n{}",
            fmt_status(ended.an),
            tail(&dir.join("analyzer.log"), 8)
        );
        if ended.sim_stopped && ended.sim_ok() {
            tracing::info!("grainflow: the simulator was stopped (its outputs are finalised)");
        }
    }
    let code = ended.exit_code();
    if ended.interrupted {
        if ended.sim_ok() && ended.an_ok() {
            tracing::warn!(
                "grainflow: interrupted; the simulator and the analyzer finalised their outputs"
            );
        } else {
            tracing::warn!("grainflow: interrupted");
        }
    }
    // The run's result (what it wrote), printed whatever RUST_LOG says.
    eprintln!("grainflow: outputs in {}:", dir.display());
    let record = launch
        .record
        .enabled
        .then(|| record_name(&launch, resume.as_ref()));
    for f in launchfile::RUN_OUTPUTS
        .iter()
        .map(|f| f.to_string())
        .chain(record)
    {
        if dir.join(&f).exists() {
            eprintln!("  {f}");
        }
    }
    Ok(code)
}

/// Parses `text` and runs the checks `grainflow-sim check` runs (the
/// time-step guard; for explicit scenes, the grains through the setup), so
/// that a scene the simulator would refuse is refused before anything
/// starts, with `origin` (the user's file) in the message.
fn validate_scene(text: &str, origin: &str) -> Result<Scene> {
    let scene = Scene::parse(text, origin)?;
    let d = grainflow_sim::check::derive(&scene);
    if let Some(max) = d.max_dt {
        if scene.file.time.dt > max {
            bail!(
                "{origin}: time.dt = {} is above a tenth of the contact time {:.4} ({}); use dt <= {max:.4}",
                scene.file.time.dt,
                d.contact_time.unwrap_or(0.0),
                d.contact_time_basis,
            );
        }
    }
    if scene.file.box_.is_some() {
        match scene.file.dim {
            2 => drop(scene.setup::<grainflow_sim::math::D2>(None, 1)?),
            _ => drop(scene.setup::<grainflow_sim::math::D3>(None, 1)?),
        }
    }
    Ok(scene)
}

/// Creates a new run directory `parent/base`, or `parent/base-2`,
/// `base-3`, ... if that exists (two launches in the same second): each
/// launch gets a directory of its own.
fn create_run_dir(parent: &Path, base: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(parent)
        .with_context(|| format!("creating the runs directory {}", parent.display()))?;
    for n in 1..=10_000u32 {
        let d = match n {
            1 => parent.join(base),
            n => parent.join(format!("{base}-{n}")),
        };
        match std::fs::create_dir(&d) {
            Ok(()) => return Ok(d),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => bail!("creating run directory {}: {e}", d.display()),
        }
    }
    bail!(
        "{}: {base} and 9999 numbered variants exist already; clean up or choose --run-dir",
        parent.display()
    )
}

/// `--run-dir DIR`: DIR is created if missing and used if empty; a
/// directory with files in it (another run's outputs) is refused.
fn claim_run_dir(d: &Path) -> Result<PathBuf> {
    match std::fs::read_dir(d) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                bail!(
                    "--run-dir {}: the directory exists and is not empty (another run's outputs would be overwritten); give a new or empty directory, or leave --run-dir out for a fresh one under the launch file's run_dir",
                    d.display()
                );
            }
            Ok(d.to_path_buf())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::create_dir_all(d)
                .with_context(|| format!("creating run directory {}", d.display()))?;
            Ok(d.to_path_buf())
        }
        Err(e) if d.exists() && !d.is_dir() => {
            bail!(
                "--run-dir {}: exists and is not a directory ({e})",
                d.display()
            )
        }
        Err(e) => bail!("--run-dir {}: {e}", d.display()),
    }
}

/// Writes a file that must not exist yet (two launches racing for one
/// empty `--run-dir`: the second stops here).
fn write_new(p: &Path, text: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(p)
        .with_context(|| {
            format!(
                "creating {} (is another launch using this run directory?)",
                p.display()
            )
        })?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("writing {}", p.display()))
}

fn fmt_status(st: ExitStatus) -> String {
    match (st.code(), st.signal()) {
        (Some(c), _) => c.to_string(),
        (None, Some(s)) => format!("killed by signal {s}"),
        (None, None) => st.to_string(),
    }
}

fn tail(p: &Path, n: usize) -> String {
    let t = std::fs::read_to_string(p).unwrap_or_default();
    let lines: Vec<&str> = t.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// The recording's file name: the launch file's, or for a resumed run
/// `<stem>-from-<step>.mcap` (the first file keeps what was recorded up to
/// the kill).
fn record_name(l: &LaunchFile, resume: Option<&resume::Resume>) -> String {
    let name = l.record.file_name();
    match resume {
        Some(r) => format!(
            "{}-from-{}.mcap",
            name.strip_suffix(".mcap").unwrap_or(name),
            r.step
        ),
        None => name.to_string(),
    }
}

fn spawn_simulator(
    exe: &Path,
    l: &LaunchFile,
    run: &grainflow_schemas::RunId,
    dir: &Path,
    steps: Option<u64>,
    resume: Option<&resume::Resume>,
) -> Result<Child> {
    let mut c = Command::new(exe);
    c.arg("sim");
    match resume {
        Some(r) => c.arg("resume").arg(&r.simulator),
        None => c.arg("run").arg(dir.join("scene.toml")),
    };
    if l.simulator.checkpoint_every > 0 {
        c.args([
            "--checkpoint-every",
            &l.simulator.checkpoint_every.to_string(),
        ])
        .arg("--checkpoint-dir")
        .arg(dir.join(resume::CHECKPOINTS));
    }
    c.args(["--publish", "--run-id", run.as_str(), "--quiet"])
        .args(["--frames-every", &l.simulator.frames_every.to_string()])
        .args(["--delivery", &l.simulator.delivery])
        .args(["--threads", &l.simulator.threads.to_string()])
        .arg("--thermo")
        .arg(dir.join("thermo.jsonl"))
        .arg("--summary")
        .arg(dir.join("summary.json"));
    if let Some(n) = steps {
        c.args(["--steps", &n.to_string()]);
    }
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c.spawn().context("starting the simulator")
}

fn spawn_analyzer(
    exe: &Path,
    l: &LaunchFile,
    run: &grainflow_schemas::RunId,
    dir: &Path,
    stop_when_converged: bool,
    reference_args: &[String],
    resume: Option<&resume::Resume>,
) -> Result<Child> {
    let a = &l.analyzer;
    let mut c = Command::new(exe);
    c.arg("analyze")
        .arg("live")
        .args(["--run-id", run.as_str(), "--wait", "600"])
        .arg("--out")
        .arg(dir)
        .args(["--fluctuation", &a.fluctuation, "--start", &a.start])
        .args(["--bin-spacing", &a.bin_spacing.to_string()])
        .args(["--target-mu", &a.target_mu.to_string()])
        .args(["--target-temperature", &a.target_temperature.to_string()])
        .args(["--target-residual", &a.target_residual.to_string()])
        .args(["--report-every", &a.report_every.to_string()])
        .args(["--residual-filter", a.residual_filter.name()])
        .args(reference_args);
    if l.record.enabled {
        // A plain .mcap name that is none of the other outputs (checked by
        // LaunchFile::parse).
        c.arg("--record").arg(dir.join(record_name(l, resume)));
    }
    if l.simulator.checkpoint_every > 0 {
        c.arg("--checkpoint-dir").arg(dir.join(resume::CHECKPOINTS));
    }
    if let Some(r) = resume {
        c.arg("--resume").arg(&r.analyzer);
    }
    if stop_when_converged {
        c.arg("--stop-when-converged");
    }
    // On a terminal the analyzer draws its dashboard there itself and
    // appends its log lines to analyzer.log; otherwise its stderr is copied
    // into analyzer.log and onto ours.
    if std::io::stderr().is_terminal() {
        c.arg("--log-file").arg(dir.join("analyzer.log"));
        c.stdout(Stdio::null()).stderr(Stdio::inherit());
    } else {
        c.stdout(Stdio::null()).stderr(Stdio::piped());
    }
    c.spawn().context("starting the analyzer")
}

/// Copies a child's stderr into a log file and (for the analyzer) onto ours.
fn forward_stderr(
    src: Option<std::process::ChildStderr>,
    log: PathBuf,
    echo: bool,
    append: bool,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let Some(src) = src else { return };
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(&log)
            .ok();
        for line in std::io::BufReader::new(src).lines() {
            let Ok(line) = line else { break };
            if let Some(f) = f.as_mut() {
                let _ = writeln!(f, "{line}");
            }
            if echo {
                eprintln!("{line}");
            }
        }
    })
}

/// Sends `sig` to a child (one that has ended already is not an error).
fn signal(child: &Child, sig: Signal) {
    let _ = rustix::process::kill_process(rustix::process::Pid::from_child(child), sig);
}

/// The launcher's own SIGINT/SIGTERM, latched (iceoryx2's flag is
/// cleared by each read).
struct Interrupt(bool);

impl Interrupt {
    /// Installs the capture (iceoryx2 installs its handler on first use).
    fn install() -> Self {
        Interrupt(grainflow_analyzer::source::live::termination_requested())
    }

    /// True once the launcher was interrupted.
    fn poll(&mut self) -> bool {
        if !self.0 {
            self.0 = grainflow_analyzer::source::live::termination_requested();
        }
        self.0
    }
}

/// How the two processes ended, and what the launcher did to them.
#[derive(Clone, Copy, Debug)]
struct Ended {
    sim: ExitStatus,
    an: ExitStatus,
    /// The launcher itself got SIGINT/SIGTERM (and forwarded it).
    interrupted: bool,
    /// The launcher stopped the simulator (SIGINT): the analyzer converged
    /// under `--stop-when converged`, or it failed.
    sim_stopped: bool,
    /// The launcher stopped the analyzer (SIGTERM) because the simulator
    /// was gone without it noticing.
    an_stopped: bool,
}

/// A process ended the way an interrupted one does: 130/143 after
/// finalising, or killed by SIGINT/SIGTERM.
fn ended_by_interrupt(st: ExitStatus) -> bool {
    matches!(st.code(), Some(130 | 143)) || matches!(st.signal(), Some(2 | 15))
}

impl Ended {
    fn sim_ok(&self) -> bool {
        self.sim.success()
            || ((self.interrupted || self.sim_stopped) && ended_by_interrupt(self.sim))
    }

    fn an_ok(&self) -> bool {
        self.an.success() || self.an_stopped || (self.interrupted && ended_by_interrupt(self.an))
    }

    /// 130 whenever the launcher was interrupted; otherwise 0, 10, 11 or 12.
    fn exit_code(&self) -> i32 {
        if self.interrupted {
            return EXIT_INTERRUPTED;
        }
        match (self.sim_ok(), self.an_ok()) {
            (true, true) => 0,
            (false, true) => EXIT_SIM_FAILED,
            (true, false) => EXIT_ANALYZER_FAILED,
            (false, false) => EXIT_BOTH_FAILED,
        }
    }
}

/// Waits for both processes. The launcher's Ctrl-C/SIGTERM (`interrupted`
/// turns true) is forwarded to both (each finalises its outputs), and is
/// looked at before the children's statuses are judged: a Ctrl-C at a
/// terminal reaches the whole process group, the children may end before
/// the launcher's next look. A simulator that ends without the analyzer
/// noticing (it failed before publishing) gets the analyzer a SIGTERM after
/// a grace period. An analyzer that ends while the simulator runs, having
/// failed or (with `stop_when_converged`) converged, stops the simulator
/// with SIGINT.
fn supervise(
    sim: &mut Child,
    an: &mut Child,
    stop_when_converged: bool,
    interrupted: &mut dyn FnMut() -> bool,
) -> Ended {
    let mut sim_st: Option<ExitStatus> = None;
    let mut an_st: Option<ExitStatus> = None;
    let mut sim_end: Option<Instant> = None;
    let mut intr = false;
    let mut sim_stopped = false;
    let mut an_stopped = false;
    loop {
        if sim_st.is_none() {
            if let Ok(Some(st)) = sim.try_wait() {
                sim_st = Some(st);
                sim_end = Some(Instant::now());
            }
        }
        if an_st.is_none() {
            if let Ok(Some(st)) = an.try_wait() {
                an_st = Some(st);
            }
        }
        if !intr && interrupted() {
            intr = true;
            if sim_st.is_none() {
                signal(sim, Signal::TERM);
            }
            if an_st.is_none() {
                signal(an, Signal::TERM);
            }
        }
        if let (Some(a), None, false, false) = (an_st, sim_st, sim_stopped, intr) {
            if !a.success() || stop_when_converged {
                signal(sim, Signal::INT);
                sim_stopped = true;
            }
        }
        if let (Some(sim), Some(an)) = (sim_st, an_st) {
            return Ended {
                sim,
                an,
                interrupted: intr,
                sim_stopped,
                an_stopped,
            };
        }
        // The simulator is gone but the analyzer is still waiting: if it
        // never connected (the simulator failed first), stop it.
        if let (Some(t), None, false) = (sim_end, an_st, an_stopped) {
            if t.elapsed() > Duration::from_secs(3) {
                signal(an, Signal::TERM);
                an_stopped = true;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str) -> Child {
        Command::new("sh").args(["-c", script]).spawn().unwrap()
    }

    /// Waits until `c` has exited, without reaping it (a zombie): the next
    /// `try_wait` sees it ended.
    fn until_exited(c: &Child) {
        let stat = format!("/proc/{}/stat", c.id());
        for _ in 0..2000 {
            let s = std::fs::read_to_string(&stat).unwrap_or_default();
            if s.rsplit_once(") ").is_some_and(|(_, r)| r.starts_with('Z')) {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        panic!("process {} did not exit", c.id());
    }

    /// Regression: Ctrl-C at a terminal reaches the whole process group; when
    /// both children had ended (simulator 130, analyzer 0) by the launcher's
    /// next look, it returned before reading its interrupt flag and reported
    /// a simulator failure (exit 10).
    #[test]
    fn interrupt_is_read_before_judging_children_that_ended_together() {
        let mut sim = sh("exit 130");
        let mut an = sh("exit 0");
        until_exited(&sim);
        until_exited(&an);
        let e = supervise(&mut sim, &mut an, false, &mut || true);
        assert!(e.interrupted, "{e:?}");
        assert!(e.sim_ok() && e.an_ok(), "{e:?}");
        assert_eq!(e.exit_code(), EXIT_INTERRUPTED);
    }

    #[test]
    fn interrupted_children_are_the_expected_outcome_of_an_interrupt() {
        let st = |script: &str| {
            let mut c = sh(script);
            c.wait().unwrap()
        };
        for (sim, an) in [
            ("exit 130", "exit 0"),
            ("exit 143", "exit 130"),
            ("kill -INT $$", "kill -TERM $$"),
            ("exit 0", "exit 0"),
        ] {
            let e = Ended {
                sim: st(sim),
                an: st(an),
                interrupted: true,
                sim_stopped: false,
                an_stopped: false,
            };
            assert_eq!(e.exit_code(), EXIT_INTERRUPTED, "{sim} / {an}: {e:?}");
        }
        // Not interrupted, a simulator ending with 130 did fail; after an
        // interrupt, one that ended with an error is reported (not ok), the
        // launch still ends with 130.
        let e = Ended {
            sim: st("exit 130"),
            an: st("exit 0"),
            interrupted: false,
            sim_stopped: false,
            an_stopped: false,
        };
        assert_eq!(e.exit_code(), EXIT_SIM_FAILED);
        let e = Ended {
            interrupted: true,
            sim: st("exit 1"),
            ..e
        };
        assert!(!e.sim_ok());
        assert_eq!(e.exit_code(), EXIT_INTERRUPTED);
    }

    /// Regression: a failed analyzer left the simulator running to the end
    /// of its steps.
    #[test]
    fn failed_analyzer_stops_the_simulator() {
        let mut sim = sh("exec sleep 20");
        let mut an = sh("exit 1");
        let e = supervise(&mut sim, &mut an, false, &mut || false);
        assert!(e.sim_stopped, "{e:?}");
        assert_eq!(e.sim.signal(), Some(2), "the simulator got SIGINT: {e:?}");
        assert!(e.sim_ok() && !e.an_ok(), "{e:?}");
        assert_eq!(e.exit_code(), EXIT_ANALYZER_FAILED);
    }

    /// Regression: two launches in the same second shared `<name>-<secs>`.
    #[test]
    fn default_run_directories_are_never_shared() {
        let parent =
            std::env::temp_dir().join(format!("grainflow-unit-rundir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&parent);
        let a = create_run_dir(&parent, "x-100").unwrap();
        let b = create_run_dir(&parent, "x-100").unwrap();
        let c = create_run_dir(&parent, "x-100").unwrap();
        assert_eq!(a, parent.join("x-100"));
        assert_eq!(b, parent.join("x-100-2"));
        assert_eq!(c, parent.join("x-100-3"));
        // An explicit directory: missing or empty is taken, one with files
        // in it is refused, and its files are left alone.
        let d = parent.join("explicit");
        assert_eq!(claim_run_dir(&d).unwrap(), d);
        assert_eq!(claim_run_dir(&d).unwrap(), d);
        std::fs::write(d.join("thermo.jsonl"), "mine\n").unwrap();
        let e = claim_run_dir(&d).unwrap_err().to_string();
        assert!(
            e.contains(&d.display().to_string()) && e.contains("not empty"),
            "{e}"
        );
        assert_eq!(
            std::fs::read_to_string(d.join("thermo.jsonl")).unwrap(),
            "mine\n"
        );
        // Two launches racing for the same empty directory: the second one
        // cannot create launch.toml.
        write_new(&a.join("launch.toml"), "first").unwrap();
        assert!(write_new(&a.join("launch.toml"), "second").is_err());
        assert_eq!(
            std::fs::read_to_string(a.join("launch.toml")).unwrap(),
            "first"
        );
        let _ = std::fs::remove_dir_all(&parent);
    }
}
