//! The `grainflow-sim` command line (check, run, resume, export-lammps): the input/output
//! edge of the simulator. The `grainflow-sim` binary and the launcher's
//! `grainflow sim ...` both call [`main_with`].

use crate::checkpoint;
use crate::math::{Dim, D2, D3};
use crate::publish::{self, FramePublisher, PublishOptions};
use crate::run::{self, Observer, RunOptions};
use crate::scene::{default_cache_dir, Scene};
use crate::system::System;
use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use grainflow_schemas::records::end_reason;
use grainflow_schemas::{Delivery, RunId};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "grainflow-sim",
    version,
    about = "Discrete element simulator of dense granular flows"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scene file (TOML).
    scene: PathBuf,
    #[command(flatten)]
    flags: RunFlags,
}

#[derive(clap::Args)]
struct ResumeArgs {
    /// Checkpoint file (`checkpoint-<step>.gfck` of a run's
    /// `--checkpoint-dir`).
    checkpoint: PathBuf,
    #[command(flatten)]
    flags: RunFlags,
}

/// Options of `run` and `resume`.
#[derive(clap::Args)]
struct RunFlags {
    /// Steps: the step the run ends at, counted from its start (default:
    /// the scene's `time.steps`; on resume, the checkpointed run's end).
    #[arg(long)]
    steps: Option<u64>,
    /// Write a checkpoint every N steps (0: none); the newest two are kept.
    #[arg(long, value_name = "N", default_value_t = 0)]
    checkpoint_every: u64,
    /// Directory of the checkpoints (created if needed).
    #[arg(long, value_name = "DIR", default_value = "checkpoints")]
    checkpoint_dir: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Thermo records as JSON lines.
    #[arg(long)]
    thermo: Option<PathBuf>,
    /// Run summary as JSON (also printed on stdout).
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Final grain states as JSON.
    #[arg(long)]
    final_state: Option<PathBuf>,
    #[command(flatten)]
    limits: Limits,
    /// Blow-up guard: fail when the energy ledger drifts by more than this
    /// fraction of its scale (checked on every thermo record, with the
    /// overlaps); 0 turns it off.
    #[arg(long, value_name = "X", default_value_t = crate::run::DEFAULT_MAX_DRIFT, value_parser = nonnegative)]
    max_drift: f64,
    /// Directory of cached packings (default: $GRAINFLOW_CACHE or ~/.cache/grainflow).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    publish: PublishArgs,
}

/// What `check`, `run` and `resume` refuse before anything runs.
#[derive(clap::Args)]
struct Limits {
    /// Accept a time step above a tenth of the contact time.
    #[arg(long)]
    allow_large_dt: bool,
    /// Refuse scenes whose memory estimate exceeds this many GiB (default:
    /// the machine's memory).
    #[arg(long, value_name = "GIB", value_parser = positive)]
    max_memory: Option<f64>,
}

#[derive(clap::Args)]
struct DtStudyArgs {
    /// Also run the scene briefly at a few time steps and print the wall
    /// time per unit simulated time against the energy ledger's drift.
    #[arg(long)]
    dt_study: bool,
    /// The time steps of the study (default: the scene's dt times 1/4, 1/2,
    /// 1, 2 and 4).
    #[arg(long, value_name = "DT,...", value_delimiter = ',', value_parser = positive, requires = "dt_study")]
    dt_values: Option<Vec<f64>>,
    /// Wall-time budget of the study in seconds (the preparation of a cell
    /// comes on top, once, and is cached).
    #[arg(long, value_name = "S", default_value_t = 30.0, value_parser = positive, requires = "dt_study")]
    study_seconds: f64,
    /// Instead of a wall-time budget: this simulated time at every dt
    /// (reproducible from machine to machine).
    #[arg(long, value_name = "T", value_parser = positive, requires = "dt_study", conflicts_with = "study_seconds")]
    study_time: Option<f64>,
    /// Worker threads of the study (0: all cores).
    #[arg(long, default_value_t = 0, requires = "dt_study")]
    threads: usize,
    /// Packing cache directory.
    #[arg(long, value_name = "DIR", requires = "dt_study")]
    cache_dir: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, requires = "dt_study")]
    quiet: bool,
}

#[derive(clap::Args)]
struct PublishArgs {
    /// Publish frames and thermo records over iceoryx2 shared memory.
    #[arg(long)]
    publish: bool,
    /// Run id that scopes the services (default: unique per run, printed).
    #[arg(long, requires = "publish")]
    run_id: Option<String>,
    /// A frame every K steps.
    #[arg(long, value_name = "K", default_value_t = 100, requires = "publish")]
    frames_every: u64,
    /// lossless: wait for slow subscribers; lossy: never wait.
    #[arg(long, value_parser = ["lossless", "lossy"], default_value = "lossless", requires = "publish")]
    delivery: String,
    /// Subscribers to wait for before the first frame (default: 1 lossless, 0 lossy).
    #[arg(long, requires = "publish")]
    subscribers: Option<usize>,
    /// Seconds to wait for them.
    #[arg(
        long,
        value_name = "SECS",
        default_value_t = 60.0,
        requires = "publish"
    )]
    wait_subscribers: f64,
    /// Lossless: seconds a frame may wait for a full subscriber before the run fails.
    #[arg(
        long,
        value_name = "SECS",
        default_value_t = 30.0,
        requires = "publish"
    )]
    send_timeout: f64,
    /// Most subscribers at once (sizes the shared memory).
    #[arg(long, default_value_t = 2, requires = "publish")]
    max_subscribers: usize,
    /// Frames a subscriber can queue.
    #[arg(long, default_value_t = 4, requires = "publish")]
    buffer: usize,
    /// Contacts a frame can hold (default: max(4 N in 3D / 3 N in 2D, twice the initial contacts)).
    #[arg(long, requires = "publish")]
    contact_capacity: Option<u64>,
    /// Put a checksum of every frame's payload into its header.
    #[arg(long, requires = "publish")]
    checksum: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a scene and print its derived numbers.
    Check {
        /// Scene file (TOML).
        scene: PathBuf,
        #[command(flatten)]
        limits: Limits,
        #[command(flatten)]
        study: DtStudyArgs,
    },
    /// Run a scene.
    Run(Box<RunArgs>),
    /// Continue a run from a checkpoint, bitwise as if it had not stopped
    /// (the scene is the one saved in the checkpoint; any thread count).
    Resume(Box<ResumeArgs>),
    /// Write a LAMMPS data file and input script that run the scene's
    /// physics (DIR/data.lammps, DIR/in.lammps; run with `lmp -in in.lammps`
    /// in DIR).
    ExportLammps {
        /// Scene file (TOML).
        scene: PathBuf,
        /// Directory of the two files (created if needed).
        dir: PathBuf,
        /// Steps of the LAMMPS run (default: the scene's `time.steps`).
        #[arg(long)]
        steps: Option<u64>,
        /// Directory of cached packings (default: $GRAINFLOW_CACHE or ~/.cache/grainflow).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
        /// Replace a data.lammps or in.lammps already in DIR (refused
        /// otherwise: an edited input script is not lost).
        #[arg(long)]
        overwrite: bool,
    },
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
        Command::Check {
            scene,
            limits,
            study,
        } => check(&scene, &limits, &study),
        Command::Run(args) => run_cmd(*args),
        Command::Resume(args) => resume_cmd(*args),
        Command::ExportLammps {
            scene,
            dir,
            steps,
            cache_dir,
            overwrite,
        } => export_lammps_cmd(&scene, &dir, steps, cache_dir, overwrite),
    };
    if let Err(e) = r {
        // The command's one error line, printed whatever the log filter.
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
    std::process::exit(0)
}

pub use grainflow_schemas::logging::init as init_logging;

/// The checks before a run: the time step (unless `--allow-large-dt`),
/// the grain count and the memory estimate against `--max-memory` or the
/// machine's memory.
fn preflight(scene: &Scene, limits: &Limits) -> Result<crate::check::Derived> {
    let d = crate::check::derive(scene);
    if let Some(max) = d.max_dt {
        if scene.file.time.dt > max && !limits.allow_large_dt {
            bail!(
                "{}: time.dt = {} is above a tenth of the contact time {:.4} ({}); use dt <= {:.4} or pass --allow-large-dt",
                scene.path,
                scene.file.time.dt,
                d.contact_time.unwrap_or(0.0),
                d.contact_time_basis,
                max
            );
        }
    }
    if let Err(e) = crate::check::check_limits(&d, memory_limit(limits)) {
        bail!("{}: {e}", scene.path);
    }
    Ok(d)
}

/// The memory a run may use, with what set it: `--max-memory`, else the
/// machine's.
fn memory_limit(limits: &Limits) -> Option<(f64, &'static str)> {
    match limits.max_memory {
        Some(g) => Some((g * 1024.0 * 1024.0 * 1024.0, "--max-memory")),
        None => crate::check::machine_memory().map(|m| (m, "the machine's memory")),
    }
}

fn check(path: &std::path::Path, limits: &Limits, study: &DtStudyArgs) -> Result<()> {
    let scene = Scene::load(path)?;
    let d = preflight(&scene, limits)?;
    // Explicit scenes: build the setup first so that grain errors are reported.
    if scene.file.box_.is_some() {
        match scene.file.dim {
            2 => drop(scene.setup::<D2>(None, 1)?),
            _ => drop(scene.setup::<D3>(None, 1)?),
        }
    }
    let f = &scene.file;
    let mut text = String::new();
    macro_rules! say {
        ($($t:tt)*) => {{
            use std::fmt::Write as _;
            writeln!(text, $($t)*).expect("writing to a String");
        }};
    }
    say!(
        "scene {:?} ({}D) from {}: valid",
        f.name,
        f.dim,
        path.display()
    );
    say!(
        "  material: damping {} (beta = c*A = {:.5}), effective restitution {:.4} (target e = {})",
        f.material.damping,
        d.damping_beta,
        d.effective_restitution,
        f.material.restitution
    );
    match d.contact_time {
        Some(tc) => say!(
            "  contact time {:.4} ({}), dt = {} -> {:.1} steps per contact (limit dt <= {:.4})",
            tc,
            d.contact_time_basis,
            f.time.dt,
            d.steps_per_contact.unwrap_or(0.0),
            d.max_dt.unwrap_or(0.0)
        ),
        None => say!("  contact time: {}", d.contact_time_basis),
    }
    if let Some(i) = d.expected_inertial_number {
        say!("  expected inertial number I = U/H d sqrt(rho/P) = {i:.3e}");
    }
    say!(
        "  about {:.0} grains, memory about {:.1} MiB, {} steps",
        d.estimated_grains,
        d.memory_bytes / (1024.0 * 1024.0),
        f.time.steps
    );
    if !print_stdout(&text)? || !study.dt_study {
        return Ok(());
    }
    let dts = study
        .dt_values
        .clone()
        .unwrap_or_else(|| [0.25, 0.5, 1.0, 2.0, 4.0].map(|k| k * f.time.dt).to_vec());
    let cache = study.cache_dir.clone().or_else(default_cache_dir);
    let st = match f.dim {
        2 => dt_study_dim::<D2>(&scene, &dts, study, cache.as_deref())?,
        _ => dt_study_dim::<D3>(&scene, &dts, study, cache.as_deref())?,
    };
    print_stdout(&dt_study_table(&st, d.contact_time, d.max_dt))?;
    Ok(())
}

fn dt_study_dim<D: Dim>(
    scene: &Scene,
    dts: &[f64],
    args: &DtStudyArgs,
    cache: Option<&std::path::Path>,
) -> Result<crate::dt_study::DtStudy> {
    let setup = scene.setup::<D>(cache, args.threads)?;
    let bar = (!args.quiet && std::io::stderr().is_terminal()).then(|| {
        let b =
            indicatif::ProgressBar::with_draw_target(None, indicatif::ProgressDrawTarget::stderr());
        b.set_style(
            indicatif::ProgressStyle::with_template("dt study [{bar:30}] {percent:>3}% {msg}")
                .expect("a valid template")
                .progress_chars("= "),
        );
        b
    });
    let mut progress = |done: u64, total: u64| {
        if let Some(b) = &bar {
            b.set_length(total);
            b.set_position(done);
        }
    };
    let length = match args.study_time {
        Some(t) => crate::dt_study::Length::SimulatedTime(t),
        None => crate::dt_study::Length::WallSeconds(args.study_seconds),
    };
    let st = crate::dt_study::study(&setup, dts, length, args.threads, &mut progress)?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(st)
}

/// The study as the table `check --dt-study` prints.
fn dt_study_table(st: &crate::dt_study::DtStudy, tc: Option<f64>, max_dt: Option<f64>) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    let w = |t: &mut String, s: String| writeln!(t, "{s}").expect("writing to a String");
    w(
        &mut t,
        format!(
            "dt study: {:.4e} time units at each dt on {} thread(s)",
            st.simulated_time, st.threads
        ),
    );
    w(
        &mut t,
        "| dt | steps/contact | steps | wall s | wall s per unit time | max ledger drift | stable |".into(),
    );
    w(&mut t, "|---|---|---|---|---|---|---|".into());
    for p in &st.points {
        let per_contact = tc.map_or("-".into(), |tc| format!("{:.1}", tc / p.dt));
        let guard = match max_dt {
            Some(m) if p.dt > m => " (above the guard)",
            _ => "",
        };
        w(
            &mut t,
            format!(
                "| {}{guard} | {per_contact} | {} | {:.2} | {:.4} | {} | {} |",
                p.dt,
                p.steps,
                p.wall_seconds,
                p.wall_per_unit_time,
                p.max_abs_drift.map_or("-".into(), |x| format!("{x:.2e}")),
                p.unstable
                    .as_deref()
                    .map_or("yes".to_string(), |e| format!("no: {e}"))
            ),
        );
    }
    match st.largest_stable_dt() {
        Some(dt) => w(&mut t, format!("largest stable dt of the study: {dt}")),
        None => w(&mut t, "no time step of the study was stable".into()),
    }
    t
}

/// Prints `text` on stdout. A closed stdout (the reader of the pipe is gone,
/// as in `grainflow-sim check SCENE | head -1`) is no error: the rest of the
/// text is not wanted; `Ok(false)` says so, and the caller carries on (a run
/// still writes its files and keeps its exit status).
fn print_stdout(text: &str) -> Result<bool> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(false),
        Err(e) => Err(e).context("writing to stdout"),
    }
}

fn export_lammps_cmd(
    path: &std::path::Path,
    dir: &std::path::Path,
    steps: Option<u64>,
    cache_dir: Option<PathBuf>,
    overwrite: bool,
) -> Result<()> {
    if !overwrite {
        for name in [crate::export::DATA_FILE, crate::export::INPUT_FILE] {
            let f = dir.join(name);
            if f.exists() {
                bail!(
                    "{} exists; pass --overwrite to replace it (or choose another directory)",
                    f.display()
                );
            }
        }
    }
    let scene = Scene::load(path)?;
    let cache = cache_dir.or_else(default_cache_dir);
    let steps = steps.unwrap_or(scene.file.time.steps);
    let options = crate::export::ExportOptions {
        thermo_every: scene.file.output.thermo_every,
        title: format!("scene {:?} from {}", scene.file.name, path.display()),
    };
    let exported = match scene.file.dim {
        2 => {
            let setup = scene.setup::<D2>(cache.as_deref(), 0)?;
            crate::export::export_lammps(&setup, steps, dir, &options)?
        }
        _ => {
            let setup = scene.setup::<D3>(cache.as_deref(), 0)?;
            crate::export::export_lammps(&setup, steps, dir, &options)?
        }
    };
    for n in &exported.notes {
        tracing::info!("LAMMPS differs: {n}");
    }
    print_stdout(&format!(
        "wrote {} ({} atoms) and {} for {steps} steps; run with: cd {} && lmp -in {}\n",
        exported.data.display(),
        exported.atoms,
        exported.input.display(),
        dir.display(),
        crate::export::INPUT_FILE
    ))?;
    Ok(())
}

fn run_cmd(args: RunArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    preflight(&scene, &args.flags.limits)?;
    let cache = args.flags.cache_dir.clone().or_else(default_cache_dir);
    match scene.file.dim {
        2 => run_dim::<D2>(&scene, &args.flags, cache, None),
        _ => run_dim::<D3>(&scene, &args.flags, cache, None),
    }
}

fn resume_cmd(args: ResumeArgs) -> Result<()> {
    let ck = checkpoint::read(&args.checkpoint)?;
    let origin = format!(
        "{} (the scene {} saved in it)",
        args.checkpoint.display(),
        ck.body.scene_origin
    );
    let scene = Scene::parse(&ck.body.scene_text, &origin)?;
    preflight(&scene, &args.flags.limits)?;
    let cache = args.flags.cache_dir.clone().or_else(default_cache_dir);
    let resume = Some((args.checkpoint.as_path(), ck));
    match scene.file.dim {
        2 => run_dim::<D2>(&scene, &args.flags, cache, resume),
        _ => run_dim::<D3>(&scene, &args.flags, cache, resume),
    }
}

/// Opens the thermo file of a resumed run at `step`: the records after
/// `step` are redone, so an existing file keeps its whole records up to
/// `step` (in order) and the rest is replaced (rewritten atomically, then
/// appended to).
fn reopen_thermo(p: &std::path::Path, step: u64) -> Result<std::fs::File> {
    let kept = match std::fs::read_to_string(p) {
        Ok(text) => {
            let mut kept = String::new();
            for line in text.lines() {
                let s = serde_json::from_str::<serde_json::Value>(line)
                    .ok()
                    .and_then(|v| v.get("step").and_then(|s| s.as_u64()));
                match s {
                    Some(s) if s <= step => {
                        kept.push_str(line);
                        kept.push('\n');
                    }
                    _ => break,
                }
            }
            kept
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e).with_context(|| format!("reading thermo file {}", p.display())),
    };
    let tmp = p.with_extension("jsonl.resume-tmp");
    std::fs::write(&tmp, kept).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, p).with_context(|| format!("replacing thermo file {}", p.display()))?;
    std::fs::OpenOptions::new()
        .append(true)
        .open(p)
        .with_context(|| format!("opening thermo file {}", p.display()))
}

fn publish_options(a: &PublishArgs) -> Result<PublishOptions> {
    let run_id = match &a.run_id {
        Some(id) => RunId::new(id)?,
        None => RunId::generate(),
    };
    let delivery = Delivery::parse(&a.delivery).context("--delivery")?;
    if a.frames_every == 0 {
        bail!("--frames-every must be at least 1");
    }
    let secs = |v: f64, name: &str| -> Result<Duration> {
        match Duration::try_from_secs_f64(v) {
            Ok(d) => Ok(d),
            Err(_) if v.is_finite() && v >= 0.0 => {
                bail!(
                    "{name} = {v:e}: too many seconds (at most {:e})",
                    Duration::MAX.as_secs_f64()
                )
            }
            Err(_) => bail!("{name} = {v}: use a non-negative number of seconds"),
        }
    };
    let mut o = PublishOptions::new(run_id, delivery);
    o.frames_every = a.frames_every;
    if let Some(n) = a.subscribers {
        o.subscribers = n;
    }
    o.wait_subscribers = secs(a.wait_subscribers, "--wait-subscribers")?;
    o.send_timeout = secs(a.send_timeout, "--send-timeout")?;
    if a.max_subscribers == 0 || a.buffer == 0 {
        bail!("--max-subscribers and --buffer must be at least 1");
    }
    if o.subscribers > a.max_subscribers {
        bail!(
            "--subscribers {} exceeds --max-subscribers {}",
            o.subscribers,
            a.max_subscribers
        );
    }
    o.max_subscribers = a.max_subscribers;
    o.buffer = a.buffer;
    o.contact_capacity = a.contact_capacity;
    o.checksum = a.checksum;
    Ok(o)
}

/// Where and how often checkpoints are written.
struct Checkpoints {
    dir: PathBuf,
    scene_name: String,
    scene_text: String,
    scene_origin: String,
}

/// Thermo file, frame publishing and checkpoints, as one run observer.
struct Outputs {
    thermo: Option<std::io::BufWriter<std::fs::File>>,
    publisher: Option<FramePublisher>,
    checkpoints: Option<Checkpoints>,
    /// A send failed (the subscriber stalled past `--send-timeout` or
    /// vanished): nothing more is published, not even the end-of-run
    /// marker, which would only wait out the timeout again.
    publish_failed: bool,
}

impl<D: Dim> Observer<D> for Outputs {
    fn quiet_steps(&self, s: &System<D>) -> u64 {
        match self.publisher.as_ref().filter(|_| !self.publish_failed) {
            // Until the step before the next frame's, whose `before_step`
            // switches the records on; none while they are on (the next
            // `before_step` switches them off).
            Some(p) if !s.recording() => {
                let every = p.frames_every().max(1);
                let frame = (s.step / every + 1) * every;
                frame.saturating_sub(1).saturating_sub(s.step)
            }
            Some(_) => 0,
            None => u64::MAX,
        }
    }
    fn before_step(&mut self, s: &mut System<D>) {
        if let Some(p) = &self.publisher {
            // Per-contact dissipation only for the step that produces a frame.
            s.set_record((s.step + 1).is_multiple_of(p.frames_every()));
        }
    }
    fn after_step(&mut self, s: &System<D>) -> std::result::Result<bool, String> {
        if let Some(p) = self.publisher.as_mut().filter(|_| !self.publish_failed) {
            if s.step.is_multiple_of(p.frames_every()) {
                if let Err(e) = p.publish_frame(s) {
                    // A stop request ends a lossless send's wait for a
                    // stalled subscriber: that is the interrupt, not a
                    // failure (the frame is not delivered).
                    if publish::termination_requested() {
                        tracing::warn!("frame at step {} not delivered: {e}", s.step);
                        return Ok(true);
                    }
                    self.publish_failed = true;
                    return Err(e.to_string());
                }
            }
        }
        // SIGINT/SIGTERM (the handler is installed for every run): stop at
        // this step boundary, so that every output is closed whole. The flag
        // sits behind an uncontended mutex (tens of nanoseconds, against
        // microseconds for the smallest step).
        Ok(publish::termination_requested())
    }
    fn checkpoint(
        &mut self,
        s: &System<D>,
        p: &run::RunProgress,
    ) -> std::result::Result<(), String> {
        let Some(c) = &self.checkpoints else {
            return Ok(());
        };
        // The thermo records so far on disk first: a resume keeps them.
        if let Some(w) = self.thermo.as_mut() {
            w.flush()
                .map_err(|e| format!("writing thermo output: {e}"))?;
        }
        let t0 = std::time::Instant::now();
        let ck = checkpoint::Checkpoint::new(
            &c.scene_name,
            checkpoint::Body {
                scene_text: c.scene_text.clone(),
                scene_origin: c.scene_origin.clone(),
                system: s.snapshot(),
                progress: p.clone(),
            },
        );
        let (path, size) = checkpoint::write(&c.dir, &ck).map_err(|e| e.to_string())?;
        // Subscribers that keep state (the analyzer) save theirs at the
        // same step.
        if let Some(p) = self.publisher.as_mut().filter(|_| !self.publish_failed) {
            if let Err(e) = p.checkpoint_marker(s.step, s.time) {
                self.publish_failed = true;
                return Err(e.to_string());
            }
        }
        tracing::info!(
            "checkpoint at step {}: {} ({:.2} MiB, {:.3} s)",
            s.step,
            path.display(),
            size as f64 / 1048576.0,
            t0.elapsed().as_secs_f64()
        );
        Ok(())
    }
    fn thermo(&mut self, t: &run::Thermo) -> std::result::Result<(), String> {
        if let Some(w) = self.thermo.as_mut() {
            run::write_thermo_line(w, t).map_err(|e| format!("writing thermo output: {e}"))?;
        }
        if let Some(p) = self.publisher.as_mut().filter(|_| !self.publish_failed) {
            if let Err(e) = p.publish_thermo(t) {
                self.publish_failed = true;
                return Err(e.to_string());
            }
        }
        Ok(())
    }
}

/// A finite number above 0 (clap value parser).
fn positive(s: &str) -> std::result::Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{s:?}: use a finite number above 0")),
    }
}

/// A finite number, at least 0 (clap value parser).
fn nonnegative(s: &str) -> std::result::Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("{s:?}: use a finite number, at least 0")),
    }
}

fn run_dim<D: Dim>(
    scene: &Scene,
    args: &RunFlags,
    cache: Option<PathBuf>,
    resume: Option<(&std::path::Path, checkpoint::Checkpoint)>,
) -> Result<()> {
    let publish_opts = if args.publish.publish {
        Some(publish_options(&args.publish)?)
    } else {
        None
    };
    let setup = scene.setup::<D>(cache.as_deref(), args.threads)?;
    let mut sys = System::with_memory(&setup, args.threads, memory_limit(&args.limits))
        .with_context(|| format!("{}: setting up", scene.path))?;
    let mut opts = RunOptions {
        steps: args.steps.unwrap_or(scene.file.time.steps),
        thermo_every: scene.file.output.thermo_every,
        progress: !args.quiet,
        average_after: None,
        max_drift: (args.max_drift > 0.0).then_some(args.max_drift),
        checkpoint_every: args.checkpoint_every,
    };
    // A resumed run: the saved state and accumulators, the thermo file
    // kept up to the checkpoint's step.
    let progress = match &resume {
        Some((file, ck)) => {
            sys.restore(&ck.body.system)
                .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
            let mut p = ck.body.progress.clone();
            if let Some(n) = args.steps {
                p.end = p.start + n;
            }
            if p.end < sys.step {
                bail!(
                    "{}: the checkpoint is at step {}, past the run's end at step {} (--steps {})",
                    file.display(),
                    sys.step,
                    p.end,
                    p.end - p.start
                );
            }
            opts.steps = p.end - p.start;
            tracing::info!(
                "resuming {} at step {} of {} from {}",
                scene.file.name,
                sys.step,
                p.end,
                file.display()
            );
            Some(p)
        }
        None => None,
    };
    let thermo = match (&args.thermo, &progress) {
        (Some(p), Some(_)) => Some(std::io::BufWriter::new(reopen_thermo(p, sys.step)?)),
        (Some(p), None) => Some(std::io::BufWriter::new(
            std::fs::File::create(p)
                .with_context(|| format!("creating thermo file {}", p.display()))?,
        )),
        (None, _) => None,
    };
    let checkpoints = (args.checkpoint_every > 0).then(|| Checkpoints {
        dir: args.checkpoint_dir.clone(),
        scene_name: scene.file.name.clone(),
        scene_text: scene.text.clone(),
        scene_origin: scene.path.clone(),
    });
    let publisher = match publish_opts {
        Some(o) => {
            let p = FramePublisher::create(&sys, &scene.file.name, o)
                .with_context(|| format!("{}: publishing", scene.path))?;
            let (slot, slots) = p.shared_memory();
            tracing::info!(
                "publishing run {} ({} grains, up to {} contacts per frame, {} slots of {:.2} MiB = {:.1} MiB of shared memory); analyze with: grainflow-analyze live --run-id {}",
                p.run_id(),
                sys.len(),
                p.contact_capacity(),
                slots,
                slot as f64 / 1048576.0,
                (slot * slots) as f64 / 1048576.0,
                p.run_id()
            );
            p.wait_for_subscribers()?;
            let mut p = p;
            if let Some(pr) = &progress {
                // Frames go out after the steps that are multiples of the
                // cadence, from the run's start on.
                let every = p.frames_every();
                p.continue_from(sys.step / every - pr.start / every);
            }
            Some(p)
        }
        None => None,
    };
    let mut out = Outputs {
        thermo,
        publisher,
        checkpoints,
        publish_failed: false,
    };
    // From here on SIGINT and SIGTERM stop the run at a step boundary
    // instead of killing the process: the thermo file ends with a whole
    // record, the summary (stopped_early: true) and the final state are
    // written, and the exit status is 130.
    publish::install_termination_handler();
    let result = match progress {
        Some(p) => run::run_resumed(&mut sys, &scene.file.name, &opts, &mut out, p),
        None => run::run_observed(&mut sys, &scene.file.name, &opts, &mut out),
    };
    if let Some(w) = out.thermo.as_mut() {
        w.flush().context("writing thermo file")?;
    }
    let mut publish_stats = None;
    if let Some(p) = out.publisher.as_mut() {
        let reason = match &result {
            Ok(s) if s.stopped_early => end_reason::INTERRUPTED,
            Ok(_) => end_reason::COMPLETED,
            Err(_) => end_reason::FAILED,
        };
        let marker = if out.publish_failed {
            tracing::warn!(
                "{}: no end-of-run marker sent: the subscriber took no frame within --send-timeout",
                scene.path
            );
            Ok(())
        } else {
            p.end_of_run(sys.step, sys.time, reason)
        };
        publish_stats = Some(p.stats());
        match (&result, marker) {
            // Interrupted while a subscriber stalls: it cannot take the
            // marker either; the run's outputs are still closed whole.
            (Ok(s), Err(e)) if s.stopped_early => {
                tracing::warn!("{}: end-of-run marker not delivered: {e}", scene.path)
            }
            (Ok(_), r) => {
                r.with_context(|| format!("{}: publishing the end-of-run marker", scene.path))?
            }
            (Err(_), _) => {}
        }
    }
    // A failed run writes what it has (the summary with its `failure`, the
    // final state) before it reports the error.
    let (s, failed) = match result {
        Ok(s) => (s, None),
        Err(f) => (*f.summary, Some(f.error)),
    };
    let mut v = serde_json::to_value(&s)?;
    if let (Some(st), Some(obj)) = (publish_stats, v.as_object_mut()) {
        let mut pj = serde_json::to_value(st)?;
        if let Some(o) = pj.as_object_mut() {
            o.insert(
                "fraction_of_wall_time".into(),
                serde_json::json!(st.seconds / s.wall_seconds.max(1e-12)),
            );
        }
        obj.insert("publish".into(), pj);
    }
    let json = serde_json::to_string_pretty(&v)?;
    print_stdout(&format!("{json}\n"))?;
    if let Some(p) = &args.summary {
        std::fs::write(p, &json).with_context(|| format!("writing summary {}", p.display()))?;
    }
    if let Some(p) = &args.final_state {
        let v = serde_json::json!({ "grains": run::final_state(&sys) });
        std::fs::write(p, serde_json::to_string(&v)?)
            .with_context(|| format!("writing final state {}", p.display()))?;
    }
    if let Some(e) = failed {
        return Err(e).with_context(|| format!("{}: run failed at step {}", scene.path, sys.step));
    }
    if s.stopped_early {
        tracing::warn!("interrupted at step {}", sys.step);
        std::process::exit(130);
    }
    Ok(())
}
