//! `grainflow sweep`: runs the launches of a sweep file, several at once,
//! each as a child `grainflow launch` in `DIR/<run>/`, and after each run
//! (and at the end) the fit across the completed runs
//! (`grainflow analyze fit ... --out DIR`).
//!
//! The sweep directory `DIR` (`--dir`, default `<run_dir>/<name>`) holds:
//! * `<run>/`: the run's launch outputs (as `grainflow launch --run-dir`),
//!   its `launcher.log` (the child launcher's stderr) and, once it ended,
//!   `sweep-run.json`: the completion marker (`status`, `exit_status`,
//!   `wall_seconds`, `steps`, `settings_sha1` and `settings`).
//! * `inputs/<run>/launch.toml`, `inputs/<run>/scene.toml`: the
//!   materialised files the run was launched from; `inputs/sweep.toml`: the
//!   sweep file of the last invocation.
//! * `table.json`, `table.md`, `points.csv` (...): the fit across runs;
//!   `fit.log`: its output.
//! * `<run>.incomplete-N/`, `<run>.changed-N/`: runs moved aside by
//!   `--resume` (never deleted).
//! * `sweep.lock`: held while a sweep (or a process it started) uses DIR.
//!
//! A run is complete when its launch exited 0. `--resume` keeps complete
//! runs whose settings are those of the sweep file, moves aside and redoes
//! the others; a complete run whose settings changed is refused unless
//! `--redo-changed` (then it is moved aside and redone too).
//!
//! Exit status: 0 every run completed; 1 sweep error (bad sweep file, DIR
//! refused or in use, a changed completed run); 20 one or more runs failed
//! (the others ran to their ends); 130 interrupted (every running launch got
//! SIGTERM and finalised its outputs; no new run was started).

use crate::sweepfile::{self, Run, Sweep, INPUTS_DIR};
use anyhow::{bail, Context, Result};
use std::io::Write;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Exit status: one or more runs failed.
pub const EXIT_RUNS_FAILED: i32 = 20;
/// The completion marker in each run directory.
pub const MARKER: &str = "sweep-run.json";
/// The child launcher's stderr, in the run directory once it ended.
pub const LAUNCHER_LOG: &str = "launcher.log";

/// Arguments of `grainflow sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// The sweep file.
    pub file: PathBuf,
    /// Runs at once (default: the cores divided by a run's simulator
    /// threads, at least 1; `threads = 0` counts as all cores).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: Option<u64>,
    /// The sweep directory (default `<run_dir>/<name>` of the sweep file).
    #[arg(long, value_name = "DIR")]
    pub dir: Option<PathBuf>,
    /// Continue a sweep in DIR: keep its completed runs, redo the others
    /// (moved aside to `<run>.incomplete-N`).
    #[arg(long)]
    pub resume: bool,
    /// With --resume: redo completed runs whose settings differ from the
    /// sweep file's (moved aside to `<run>.changed-N`) instead of refusing.
    #[arg(long, requires = "resume")]
    pub redo_changed: bool,
    /// Run only these runs: names or patterns with `*`, comma-separated
    /// (`--only '09-*,12-*'`). The other runs are left as they are (not
    /// started, not moved aside); the fit still takes every completed run
    /// of the sweep in DIR. A pattern that names no run is an error.
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    pub only: Vec<String>,
    /// Only check the sweep file (every run materialised and its scene
    /// checked), print the runs, start nothing.
    #[arg(long, conflicts_with_all = ["resume", "dir", "jobs"])]
    pub check: bool,
}

/// The default number of runs at once: the cores over the most threads a
/// run's simulator uses (0: all cores), at least 1.
pub fn default_jobs(cores: usize, runs: &[Run]) -> usize {
    let cores = cores.max(1);
    let per_run = runs
        .iter()
        .map(|r| if r.threads == 0 { cores } else { r.threads })
        .max()
        .unwrap_or(1)
        .max(1);
    (cores / per_run).max(1)
}

/// Whether `name` matches `pattern`, in which `*` stands for any run of
/// characters (possibly empty) and everything else for itself.
fn glob_match(pattern: &str, name: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == name;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if name.len() < first.len() + last.len() || !name.starts_with(first) || !name.ends_with(last) {
        return false;
    }
    let mut rest = &name[first.len()..name.len() - last.len()];
    for mid in &parts[1..parts.len() - 1] {
        match rest.find(mid) {
            Some(k) => rest = &rest[k + mid.len()..],
            None => return false,
        }
    }
    true
}

/// Which runs `--only` selects (all when it is empty); an error names each
/// pattern that matches no run, with the run names.
fn select(runs: &[Run], only: &[String], file: &Path) -> Result<Vec<bool>> {
    if only.is_empty() {
        return Ok(vec![true; runs.len()]);
    }
    let unmatched: Vec<&str> = only
        .iter()
        .filter(|p| !runs.iter().any(|r| glob_match(p, &r.name)))
        .map(|p| p.as_str())
        .collect();
    if !unmatched.is_empty() {
        bail!(
            "{}: --only {} matches no run; the runs are: {}",
            file.display(),
            unmatched
                .iter()
                .map(|p| format!("{p:?}"))
                .collect::<Vec<_>>()
                .join(", "),
            runs.iter()
                .map(|r| r.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(runs
        .iter()
        .map(|r| only.iter().any(|p| glob_match(p, &r.name)))
        .collect())
}

/// What `--resume` found for a run.
#[derive(Debug, PartialEq)]
enum Found {
    /// No directory (or an empty one): run it.
    Fresh,
    /// Completed with the same settings: keep.
    Complete,
    /// Completed with other settings (the changed keys).
    Changed(Vec<String>),
    /// Started, not completed: move aside and redo.
    Incomplete,
    /// Started from the sweep file's inputs, not completed, with a
    /// checkpoint pair (of this step): resume it (`launch --resume`).
    Resumable(u64),
}

fn read_marker(dir: &Path) -> Option<serde_json::Value> {
    let t = std::fs::read_to_string(dir.join(MARKER)).ok()?;
    serde_json::from_str(&t).ok()
}

fn inspect(dir: &Path, run: &Run) -> Found {
    let Ok(mut entries) = std::fs::read_dir(dir) else {
        return Found::Fresh;
    };
    if entries.next().is_none() {
        return Found::Fresh;
    }
    match read_marker(dir) {
        Some(m) if m["status"] == "completed" => {
            if m["settings_sha1"].as_str() == Some(run.settings_sha1.as_str()) {
                Found::Complete
            } else {
                Found::Changed(sweepfile::changed_keys(&m["settings"], &run.settings))
            }
        }
        _ => {
            // Launched from these very inputs and checkpointed: resumable.
            let same = |name: &str, want: &str| {
                std::fs::read_to_string(dir.join(name)).is_ok_and(|t| t == want)
            };
            match crate::resume::newest_pair(dir) {
                Some((step, _, _))
                    if same("launch.toml", &run.launch_toml)
                        && same("scene.toml", &run.scene_toml) =>
                {
                    Found::Resumable(step)
                }
                _ => Found::Incomplete,
            }
        }
    }
}

/// Moves `dir` aside to `<dir>.<what>-N` (the first free N), returning the
/// new path.
fn move_aside(dir: &Path, what: &str) -> Result<PathBuf> {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    for n in 1..10_000 {
        let to = dir.with_file_name(format!("{name}.{what}-{n}"));
        if to.exists() {
            continue;
        }
        std::fs::rename(dir, &to)
            .with_context(|| format!("moving {} aside to {}", dir.display(), to.display()))?;
        return Ok(to);
    }
    bail!("{}: too many runs moved aside already", dir.display())
}

/// Writes `p` whole (temporary file and rename: a reader or a kill never
/// leaves half a file).
fn write_atomic(p: &Path, text: &str) -> Result<()> {
    let tmp = p.with_extension("tmp-sweep");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, p).with_context(|| format!("writing {}", p.display()))
}

/// Takes `DIR/sweep.lock` (an flock held by this sweep and, through the
/// inherited descriptor, by every process it starts: a sweep killed with
/// SIGKILL keeps DIR locked until its launches have finalised). Waits up to
/// `wait` for a previous holder.
fn lock(dir: &Path, wait: Duration) -> Result<std::fs::File> {
    let p = dir.join("sweep.lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&p)
        .with_context(|| format!("opening {}", p.display()))?;
    let t0 = Instant::now();
    let mut said = false;
    loop {
        match f.try_lock() {
            Ok(()) => break,
            Err(std::fs::TryLockError::WouldBlock) => {
                if t0.elapsed() >= wait {
                    bail!(
                        "{}: another sweep (or the launches of a killed one) is still using this directory",
                        dir.display()
                    );
                }
                if !said {
                    eprintln!(
                        "sweep: {} is in use (the launches of a previous sweep are finalising?); waiting up to {} s",
                        dir.display(),
                        wait.as_secs()
                    );
                    said = true;
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(std::fs::TryLockError::Error(e)) => {
                bail!("locking {}: {e}", p.display())
            }
        }
    }
    // Inherited by the launches (std opens files close-on-exec).
    rustix::io::fcntl_setfd(&f, rustix::io::FdFlags::empty())
        .with_context(|| format!("sharing the lock {} with the runs", p.display()))?;
    Ok(f)
}

/// A run being launched.
struct Running {
    idx: usize,
    child: Child,
    started: Instant,
    started_unix: u64,
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

fn fmt_status(st: ExitStatus) -> String {
    fmt_status_with(st, launch_code_meaning)
}

/// `st` in words, exit codes read with `meaning`.
fn fmt_status_with(st: ExitStatus, meaning: fn(i32) -> &'static str) -> String {
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit {c}{}", meaning(c)),
        (None, Some(s)) => format!("killed by signal {s}"),
        (None, None) => st.to_string(),
    }
}

/// What `grainflow analyze fit`'s exit codes mean.
fn fit_code_meaning(c: i32) -> &'static str {
    match c {
        1 => ": bad input",
        2 => ": bad command line",
        _ => "",
    }
}

/// What `grainflow launch`'s exit codes mean.
fn launch_code_meaning(c: i32) -> &'static str {
    match c {
        0 => "",
        1 => ": launcher error",
        10 => ": the simulator failed",
        11 => ": the analyzer failed",
        12 => ": the simulator and the analyzer failed",
        130 => ": interrupted",
        _ => "",
    }
}

fn tail(p: &Path, n: usize) -> String {
    let t = std::fs::read_to_string(p).unwrap_or_default();
    let lines: Vec<&str> = t.lines().collect();
    lines[lines.len().saturating_sub(n)..]
        .iter()
        .map(|l| format!("    {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// What a finished run's profiles say: steady (the analyzer's verdict,
/// `summary.steady_state`, or where its steady-state detection started),
/// converged, and its points for the fits (`points`, or the points of its
/// own coefficient fit in older profiles).
fn run_result(dir: &Path) -> String {
    let Some(v) = std::fs::read_to_string(dir.join("profiles.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    else {
        return "no profiles.json".into();
    };
    let s = &v["summary"];
    let steady = match (
        s["steady_state"]["holds"].as_bool(),
        s["steady_from_step"].as_u64(),
    ) {
        (Some(true), _) => "steady".to_string(),
        (Some(false), _) => match s["steady_state"]["why_not"].as_str() {
            Some(w) => format!("not steady ({w})"),
            None => "not steady".into(),
        },
        (None, Some(n)) => format!("steady from step {n}"),
        (None, None) => "not steady".into(),
    };
    let conv = match s["converged"].as_bool() {
        Some(true) => "converged",
        Some(false) => "not converged",
        None => "convergence ?",
    };
    let points = match (v["points"].as_array(), s["fits"]["n_points"].as_u64()) {
        (Some(p), _) => format!("{} points", p.len()),
        (None, Some(n)) => format!("{n} fit points"),
        (None, None) => "points ?".into(),
    };
    format!("{steady}, {conv}, {points}")
}

/// Runs a sweep; returns the exit status.
pub fn run(args: &SweepArgs, exe: &Path) -> Result<i32> {
    // Ctrl-C/SIGTERM captured from the start: one before the first run
    // starts none.
    let mut interrupt = crate::Interrupt::install();
    let sweep = Sweep::load(&args.file, &|text, origin| {
        crate::validate_scene(text, origin).map(drop)
    })?;
    let selected = select(&sweep.runs, &args.only, &sweep.path)?;
    if args.check {
        let chosen: Vec<&Run> = sweep
            .runs
            .iter()
            .zip(&selected)
            .filter(|(_, s)| **s)
            .map(|(r, _)| r)
            .collect();
        let steps: u64 = chosen.iter().map(|r| r.steps).sum();
        let mut out = format!(
            "sweep file {} ({}): {} runs{}, {steps} steps in all, valid\n",
            sweep.path.display(),
            sweep.name,
            chosen.len(),
            if chosen.len() < sweep.runs.len() {
                format!(" selected of {}", sweep.runs.len())
            } else {
                String::new()
            }
        );
        for r in chosen {
            out += &format!("  {} ({} steps, {})\n", r.name, r.steps, r.scene_origin);
        }
        // A closed stdout (`| head`) is not an error.
        let _ = std::io::stdout().write_all(out.as_bytes());
        return Ok(0);
    }
    let dir = args
        .dir
        .clone()
        .unwrap_or_else(|| sweep.run_dir.join(&sweep.name));
    if !args.resume {
        if let Ok(mut e) = std::fs::read_dir(&dir) {
            if e.next().is_some() {
                bail!(
                    "{}: the sweep directory exists and is not empty; continue it with --resume, or give a new --dir",
                    dir.display()
                );
            }
        }
    }
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("creating the sweep directory {}", dir.display()))?;
    let wait = if args.resume {
        Duration::from_secs(120)
    } else {
        Duration::ZERO
    };
    let _lock = lock(&dir, wait)?;
    // What is there already.
    let mut done = vec![false; sweep.runs.len()];
    let mut resumes = vec![None; sweep.runs.len()];
    let mut changed = Vec::new();
    let mut aside = Vec::new();
    for (i, r) in sweep.runs.iter().enumerate() {
        let rd = dir.join(&r.name);
        match inspect(&rd, r) {
            Found::Fresh => {}
            Found::Complete => done[i] = true,
            // Runs --only leaves out are left as they are.
            _ if !selected[i] => {}
            Found::Changed(keys) => changed.push((i, keys)),
            Found::Incomplete => aside.push((i, "incomplete")),
            Found::Resumable(step) => {
                eprintln!(
                    "sweep: {}: incomplete, resumes from its checkpoints at step {step}",
                    r.name
                );
                resumes[i] = Some(step);
            }
        }
    }
    if !changed.is_empty() && !args.redo_changed {
        let list = changed
            .iter()
            .map(|(i, keys)| {
                format!(
                    "  {} (line {}): {}",
                    sweep.runs[*i].name,
                    sweep.runs[*i].line,
                    if keys.is_empty() {
                        "settings differ".to_string()
                    } else {
                        format!("changed {}", keys.join(", "))
                    }
                )
            })
            .collect::<Vec<_>>()
            .join("\n");
        bail!(
            "{}: completed runs in {} were made with other settings than the sweep file's:\n{list}\nrestore the sweep file, use another --dir, or add --redo-changed to move them aside and redo them",
            sweep.path.display(),
            dir.display()
        );
    }
    aside.extend(changed.iter().map(|(i, _)| (*i, "changed")));
    for (i, what) in aside {
        let r = &sweep.runs[i];
        let to = move_aside(&dir.join(&r.name), what)?;
        // A log the killed sweep left behind goes with its run.
        let log = dir.join(INPUTS_DIR).join(&r.name).join(LAUNCHER_LOG);
        if log.exists() && !to.join(LAUNCHER_LOG).exists() {
            let _ = std::fs::rename(&log, to.join(LAUNCHER_LOG));
        }
        eprintln!("sweep: {}: {what}, moved aside to {}", r.name, to.display());
    }
    // The materialised inputs of the runs to do.
    let inputs = dir.join(INPUTS_DIR);
    std::fs::create_dir_all(&inputs).with_context(|| format!("creating {}", inputs.display()))?;
    if let Ok(t) = std::fs::read_to_string(&sweep.path) {
        write_atomic(&inputs.join("sweep.toml"), &t)?;
    }
    for (i, r) in sweep.runs.iter().enumerate() {
        if done[i] || !selected[i] {
            continue;
        }
        let d = inputs.join(&r.name);
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        write_atomic(&d.join("launch.toml"), &r.launch_toml)?;
        write_atomic(&d.join("scene.toml"), &r.scene_toml)?;
    }
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let jobs = args
        .jobs
        .map(|j| j as usize)
        .unwrap_or_else(|| default_jobs(cores, &sweep.runs));
    let total = sweep.runs.len();
    let kept = done.iter().filter(|d| **d).count();
    let chosen = selected.iter().filter(|s| **s).count();
    eprintln!(
        "sweep {}: {total} runs ({kept} completed before, kept{}), {jobs} at once, in {}",
        sweep.name,
        if chosen < total {
            format!("; --only selects {chosen}")
        } else {
            String::new()
        },
        dir.display()
    );
    let mut pending: std::collections::VecDeque<usize> =
        (0..total).filter(|i| !done[*i] && selected[*i]).collect();
    let mut running: Vec<Running> = Vec::new();
    let mut failed: Vec<String> = Vec::new();
    let mut stopped = false;
    let mut fit_warned = false;
    let me = rustix::process::getpid().as_raw_nonzero().get();
    loop {
        if !stopped && interrupt.poll() {
            stopped = true;
            stop_all(&running);
        }
        while !stopped && running.len() < jobs {
            let Some(i) = pending.pop_front() else { break };
            let r = &sweep.runs[i];
            let d = inputs.join(&r.name);
            // A resumed run's log goes on (the killed launch's lines kept).
            let log = std::fs::OpenOptions::new()
                .create(true)
                .write(true)
                .append(resumes[i].is_some())
                .truncate(resumes[i].is_none())
                .open(d.join(LAUNCHER_LOG))
                .with_context(|| format!("creating {}", d.join(LAUNCHER_LOG).display()))?;
            let how = if resumes[i].is_some() {
                "--resume"
            } else {
                "--run-dir"
            };
            let child = Command::new(exe)
                .arg("launch")
                .arg(d.join("launch.toml"))
                .arg(how)
                .arg(dir.join(&r.name))
                .args(["--exit-with-parent", &me.to_string()])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .with_context(|| format!("starting the launch of run {}", r.name))?;
            eprintln!(
                "sweep: [{}/{total}] start {} ({} steps, {})",
                i + 1,
                r.name,
                r.steps,
                r.scene_origin
            );
            running.push(Running {
                idx: i,
                child,
                started: Instant::now(),
                started_unix: unix_now(),
            });
        }
        if running.is_empty() {
            break;
        }
        let mut k = 0;
        while k < running.len() {
            let st = match running[k].child.try_wait() {
                Ok(Some(st)) => st,
                _ => {
                    k += 1;
                    continue;
                }
            };
            // A Ctrl-C at a terminal reaches the launches too: look at the
            // sweep's own interrupt before judging one that just ended.
            if !stopped && interrupt.poll() {
                stopped = true;
                stop_all(&running);
            }
            let run = running.swap_remove(k);
            let r = &sweep.runs[run.idx];
            let ok = finish_run(&dir, &inputs, r, &run, st, total, stopped)?;
            if ok {
                done[run.idx] = true;
            } else if !(stopped && matches!(st.code(), Some(130))) {
                failed.push(r.name.clone());
            }
            if ok {
                fit(exe, &dir, &sweep, &done, &mut fit_warned);
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let completed = done.iter().filter(|d| **d).count();
    if completed > 0 {
        fit(exe, &dir, &sweep, &done, &mut fit_warned);
    }
    let not_run = total - completed - failed.len();
    eprintln!(
        "sweep {}: {completed} of {total} runs completed, {} failed{}, {not_run} not completed; outputs in {}",
        sweep.name,
        failed.len(),
        if failed.is_empty() {
            String::new()
        } else {
            format!(" ({})", failed.join(", "))
        },
        dir.display()
    );
    Ok(if stopped {
        crate::EXIT_INTERRUPTED
    } else if !failed.is_empty() {
        EXIT_RUNS_FAILED
    } else {
        0
    })
}

/// The sweep was interrupted: SIGTERM to every running launch (each
/// forwards it to its simulator and analyzer, which finalise).
fn stop_all(running: &[Running]) {
    eprintln!(
        "sweep: interrupted; stopping {} running launch(es), starting no new run",
        running.len()
    );
    for r in running {
        let _ = rustix::process::kill_process(
            rustix::process::Pid::from_child(&r.child),
            rustix::process::Signal::TERM,
        );
    }
}

/// A launch ended: its marker, its log into its directory, its line.
/// Returns whether it completed.
fn finish_run(
    dir: &Path,
    inputs: &Path,
    r: &Run,
    run: &Running,
    st: ExitStatus,
    total: usize,
    interrupted: bool,
) -> Result<bool> {
    let wall = run.started.elapsed().as_secs_f64();
    let rd = dir.join(&r.name);
    let ok = st.success();
    let log_src = inputs.join(&r.name).join(LAUNCHER_LOG);
    let log = if rd.is_dir() && !rd.join(LAUNCHER_LOG).exists() {
        match std::fs::rename(&log_src, rd.join(LAUNCHER_LOG)) {
            Ok(()) => rd.join(LAUNCHER_LOG),
            Err(_) => log_src,
        }
    } else if rd.is_dir() {
        // A resumed run: its log goes on after the earlier launch's.
        let appended = std::fs::read(&log_src).and_then(|t| {
            std::fs::OpenOptions::new()
                .append(true)
                .open(rd.join(LAUNCHER_LOG))?
                .write_all(&t)
        });
        match appended {
            Ok(()) => {
                let _ = std::fs::remove_file(&log_src);
                rd.join(LAUNCHER_LOG)
            }
            Err(_) => log_src,
        }
    } else {
        log_src
    };
    let status = if ok {
        "completed"
    } else if interrupted && st.code() == Some(130) {
        "interrupted"
    } else {
        "failed"
    };
    if rd.is_dir() {
        let steps = std::fs::read_to_string(rd.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["steps"].as_u64());
        let marker = serde_json::json!({
            "run": r.name,
            "status": status,
            "exit_status": st.code(),
            "exit_signal": st.signal(),
            "wall_seconds": wall,
            "started_unix": run.started_unix,
            "steps": steps,
            "settings_sha1": r.settings_sha1,
            "settings": r.settings,
        });
        let text = serde_json::to_string_pretty(&marker).unwrap_or_default();
        write_atomic(&rd.join(MARKER), &(text + "\n"))?;
    }
    let n = run.idx + 1;
    if ok {
        eprintln!(
            "sweep: [{n}/{total}] end {}: completed in {wall:.1} s; {}",
            r.name,
            run_result(&rd)
        );
    } else if status == "interrupted" {
        eprintln!(
            "sweep: [{n}/{total}] end {}: interrupted after {wall:.1} s (outputs finalised; --resume redoes it)",
            r.name
        );
    } else {
        eprintln!(
            "sweep: [{n}/{total}] end {}: {status} ({}) after {wall:.1} s; the last lines of {}:\n{}",
            r.name,
            fmt_status(st),
            log.display(),
            tail(&log, 12)
        );
    }
    Ok(ok)
}

/// The fit across the completed runs: `<exe> analyze fit
/// DIR/<run>/profiles.json... --out DIR`, its output in `DIR/fit.log`; a
/// failure is a warning (the sweep goes on).
fn fit(exe: &Path, dir: &Path, sweep: &Sweep, done: &[bool], warned: &mut bool) {
    let files: Vec<PathBuf> = sweep
        .runs
        .iter()
        .zip(done)
        .filter(|(_, d)| **d)
        .map(|(r, _)| dir.join(&r.name).join("profiles.json"))
        .filter(|p| p.exists())
        .collect();
    if files.is_empty() {
        return;
    }
    let out = Command::new(exe)
        .args(["analyze", "fit"])
        .args(&files)
        .arg("--out")
        .arg(dir)
        .args(
            (sweep.fit_reference == crate::sweepfile::FitReference::Extrapolate)
                .then_some("--extrapolate-reference"),
        )
        .args(["--residual-filter", sweep.fit_residual_filter.name()])
        .stdin(Stdio::null())
        .output();
    let log = dir.join("fit.log");
    let Ok(out) = out else {
        eprintln!("sweep: warning: cannot run the fit across runs");
        return;
    };
    if let Ok(mut f) = std::fs::File::create(&log) {
        let _ = f.write_all(&out.stdout);
        let _ = f.write_all(&out.stderr);
    }
    if out.status.success() {
        // The fit's own summary (its stdout); table.md if it printed none.
        let summary = String::from_utf8_lossy(&out.stdout).into_owned();
        let shown = if summary.trim().is_empty() {
            std::fs::read_to_string(dir.join("table.md")).unwrap_or_default()
        } else {
            summary
        };
        eprintln!(
            "sweep: the table across {} completed run(s) ({}):\n{}",
            files.len(),
            dir.join("table.json").display(),
            shown.trim_end()
        );
    } else if !*warned {
        *warned = true;
        eprintln!(
            "sweep: warning: the fit across runs failed ({}); the sweep goes on. {}:\n{}",
            fmt_status_with(out.status, fit_code_meaning),
            log.display(),
            tail(&log, 4)
        );
    } else {
        eprintln!(
            "sweep: warning: the fit across runs failed again ({})",
            fmt_status_with(out.status, fit_code_meaning)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_with_threads(t: usize) -> Run {
        Run {
            name: "r".into(),
            line: 1,
            scene_origin: String::new(),
            launch_toml: String::new(),
            scene_toml: String::new(),
            threads: t,
            steps: 1,
            settings: serde_json::Value::Null,
            settings_sha1: String::new(),
        }
    }

    #[test]
    fn only_patterns_match_names_with_stars() {
        for (p, n, m) in [
            ("09-chute", "09-chute", true),
            ("09-chute", "09-chute-2", false),
            ("09-*", "09-chute-P2e-6", true),
            ("*-psi90", "13-chute-P5e-6-U0-psi90", true),
            ("*-psi90", "13-chute-P5e-6-U0-psi75", false),
            ("1*-chute-*-psi6*", "15-chute-P5e-6-U0-psi60", true),
            ("*chute*", "07-shear-gravity", false),
            ("*", "anything", true),
            ("a*a", "a", false),
            ("a**b", "ab", true),
        ] {
            assert_eq!(glob_match(p, n), m, "{p} against {n}");
        }
    }

    #[test]
    fn default_jobs_divide_the_cores_by_a_runs_threads() {
        let r = |ts: &[usize]| ts.iter().map(|t| run_with_threads(*t)).collect::<Vec<_>>();
        assert_eq!(default_jobs(2, &r(&[1, 1])), 2);
        assert_eq!(default_jobs(2, &r(&[1, 2])), 1);
        assert_eq!(default_jobs(2, &r(&[0])), 1);
        assert_eq!(default_jobs(8, &r(&[2, 1])), 4);
        assert_eq!(default_jobs(2, &r(&[4])), 1);
        assert_eq!(default_jobs(0, &r(&[1])), 1);
    }

    #[test]
    fn moving_aside_never_overwrites() {
        let d = std::env::temp_dir().join(format!("grainflow-unit-aside-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("a")).unwrap();
        std::fs::write(d.join("a/x"), "1").unwrap();
        assert_eq!(
            move_aside(&d.join("a"), "incomplete").unwrap(),
            d.join("a.incomplete-1")
        );
        std::fs::create_dir_all(d.join("a")).unwrap();
        std::fs::write(d.join("a/x"), "2").unwrap();
        assert_eq!(
            move_aside(&d.join("a"), "incomplete").unwrap(),
            d.join("a.incomplete-2")
        );
        assert_eq!(
            std::fs::read_to_string(d.join("a.incomplete-1/x")).unwrap(),
            "1"
        );
        assert_eq!(
            std::fs::read_to_string(d.join("a.incomplete-2/x")).unwrap(),
            "2"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
