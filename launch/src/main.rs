//! `grainflow`: the launcher. It runs the simulator and the analyzer as two
//! processes on one run id, side by side.
//!
//! * `grainflow` (no arguments): the embedded quickstart launch file.
//! * `grainflow launch FILE [--steps N] [--run-dir DIR] [--stop-when converged]`.
//! * `grainflow check FILE`: the launch file parses and its scene passes
//!   `grainflow-sim check`.
//! * `grainflow sim ...` and `grainflow analyze ...`: the simulator's and the
//!   analyzer's own command lines (`grainflow-sim`, `grainflow-analyze`); the
//!   launcher starts its two processes this way, so one binary is enough.
//!
//! Exit status: 0 both processes succeeded; 1 a launcher error (bad launch
//! file, cannot start a process); 10 the simulator failed; 11 the analyzer
//! failed; 12 both failed; 130 interrupted (both finalised their outputs).

mod launchfile;

use anyhow::{bail, Context, Result};
use launchfile::LaunchFile;
use std::io::{BufRead, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const QUICKSTART_LAUNCH: &str = include_str!("../quickstart.toml");
const QUICKSTART_SCENE: &str = include_str!("../scenes/quickstart.toml");

const EXIT_SIM_FAILED: i32 = 10;
const EXIT_ANALYZER_FAILED: i32 = 11;
const EXIT_BOTH_FAILED: i32 = 12;
const EXIT_INTERRUPTED: i32 = 130;

fn main() {
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    match args.get(1).and_then(|a| a.to_str()) {
        Some("sim") => grainflow_sim::cli::main_with(
            std::iter::once("grainflow-sim".into()).chain(args[2..].iter().cloned()),
        ),
        Some("analyze") => grainflow_analyzer::cli::main_with(
            std::iter::once("grainflow-analyze".into()).chain(args[2..].iter().cloned()),
        ),
        _ => {}
    }
    match real_main(&args) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}

/// Options of `grainflow launch`.
#[derive(Debug, Default)]
struct LaunchArgs {
    check_only: bool,
    file: Option<PathBuf>,
    steps: Option<u64>,
    run_dir: Option<PathBuf>,
    stop_when_converged: bool,
}

const USAGE: &str = "usage: grainflow [launch FILE [--steps N] [--run-dir DIR] [--stop-when converged]]\n       grainflow check FILE   (validate a launch file and its scene)\n       grainflow sim ...      (the simulator's command line)\n       grainflow analyze ...  (the analyzer's command line)";

fn parse_args(args: &[std::ffi::OsString]) -> Result<Option<LaunchArgs>> {
    let a: Vec<String> = args
        .iter()
        .skip(1)
        .map(|s| s.to_string_lossy().into_owned())
        .collect();
    let mut out = LaunchArgs::default();
    if a.is_empty() {
        return Ok(Some(out));
    }
    match a[0].as_str() {
        "-h" | "--help" | "help" => {
            println!("{USAGE}");
            return Ok(None);
        }
        "launch" => {}
        "check" => out.check_only = true,
        other => bail!("unknown command {other:?}\n{USAGE}"),
    }
    let mut i = 1;
    while i < a.len() {
        let val = |i: usize| -> Result<&String> {
            a.get(i + 1)
                .with_context(|| format!("{} needs a value", a[i]))
        };
        match a[i].as_str() {
            "--steps" => {
                out.steps = Some(val(i)?.parse().context("--steps")?);
                i += 1;
            }
            "--run-dir" => {
                out.run_dir = Some(PathBuf::from(val(i)?));
                i += 1;
            }
            "--stop-when" => {
                if val(i)? != "converged" {
                    bail!(
                        "--stop-when {}: the only condition is \"converged\"",
                        a[i + 1]
                    );
                }
                out.stop_when_converged = true;
                i += 1;
            }
            s if s.starts_with('-') => bail!("unknown option {s}\n{USAGE}"),
            s => {
                if out.file.is_some() {
                    bail!("one launch file at a time ({s})");
                }
                out.file = Some(PathBuf::from(s));
            }
        }
        i += 1;
    }
    if out.file.is_none() {
        bail!("{} needs a FILE\n{USAGE}", a[0]);
    }
    Ok(Some(out))
}

fn real_main(args: &[std::ffi::OsString]) -> Result<i32> {
    let Some(la) = parse_args(args)? else {
        return Ok(0);
    };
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
    // The scene must parse before anything starts.
    let scene = grainflow_sim::scene::Scene::parse(&scene_text, &scene_origin)?;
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
            eprintln!(
                "grainflow: {}: its scene {scene_origin} failed the check",
                launch.name
            );
            1
        });
    }
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let dir = la
        .run_dir
        .clone()
        .unwrap_or_else(|| launch.run_dir.join(format!("{}-{stamp}", launch.name)));
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("creating run directory {}", dir.display()))?;
    std::fs::write(dir.join("scene.toml"), &scene_text).context("writing scene.toml")?;
    std::fs::write(dir.join("launch.toml"), &launch_text).context("writing launch.toml")?;
    let run_id = grainflow_schemas::RunId::generate();
    eprintln!(
        "grainflow: run {run_id}, scene {:?} ({}D), outputs in {}",
        scene.file.name,
        scene.file.dim,
        dir.display()
    );
    let steps = la.steps.or(launch.simulator.steps);
    let mut an = spawn_analyzer(&exe, &launch, &run_id, &dir, la.stop_when_converged)?;
    let mut sim = spawn_simulator(&exe, &launch, &run_id, &dir, steps)?;
    let an_log = forward_stderr(an.stderr.take(), dir.join("analyzer.log"), true);
    let sim_log = forward_stderr(sim.stderr.take(), dir.join("simulator.log"), false);
    let (sim_code, an_code, interrupted, an_stopped) =
        supervise(&mut sim, &mut an, la.stop_when_converged);
    let _ = an_log.join();
    let _ = sim_log.join();
    let sim_ok = matches!(sim_code, Some(0)) || (la.stop_when_converged && sim_code == Some(130));
    // An analyzer the launcher stopped because the simulator was gone
    // without ever publishing has not failed.
    let an_ok = matches!(an_code, Some(0)) || an_stopped;
    if !sim_ok && !interrupted {
        eprintln!(
            "grainflow: the simulator failed (status {}):\n{}",
            fmt_code(sim_code),
            tail(&dir.join("simulator.log"), 8)
        );
    }
    if !an_ok && !interrupted {
        eprintln!(
            "grainflow: the analyzer failed (status {}):\n{}",
            fmt_code(an_code),
            tail(&dir.join("analyzer.log"), 8)
        );
    }
    eprintln!("grainflow: outputs in {}:", dir.display());
    for f in [
        "scene.toml",
        "launch.toml",
        "thermo.jsonl",
        "summary.json",
        "profiles.json",
        "terms.svg",
        "profiles.svg",
        "report.json",
        "run.mcap",
        "simulator.log",
        "analyzer.log",
    ] {
        if dir.join(f).exists() {
            eprintln!("  {f}");
        }
    }
    Ok(if interrupted {
        EXIT_INTERRUPTED
    } else {
        match (sim_ok, an_ok) {
            (true, true) => 0,
            (false, true) => EXIT_SIM_FAILED,
            (true, false) => EXIT_ANALYZER_FAILED,
            (false, false) => EXIT_BOTH_FAILED,
        }
    })
}

fn fmt_code(c: Option<i32>) -> String {
    c.map_or("killed by a signal".to_string(), |c| c.to_string())
}

fn tail(p: &Path, n: usize) -> String {
    let t = std::fs::read_to_string(p).unwrap_or_default();
    let lines: Vec<&str> = t.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn spawn_simulator(
    exe: &Path,
    l: &LaunchFile,
    run: &grainflow_schemas::RunId,
    dir: &Path,
    steps: Option<u64>,
) -> Result<Child> {
    let mut c = Command::new(exe);
    c.arg("sim")
        .arg("run")
        .arg(dir.join("scene.toml"))
        .args(["--publish", "--run-id", run.as_str(), "--quiet"])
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
        .args(["--report-every", &a.report_every.to_string()]);
    if l.record.enabled {
        let f = l.record.file.clone().unwrap_or_else(|| "run.mcap".into());
        c.arg("--record").arg(dir.join(f));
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
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let Some(src) = src else { return };
        let mut f = std::fs::File::create(&log).ok();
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

fn signal(child: &Child, sig: &str) {
    let _ = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .stderr(Stdio::null())
        .status();
}

/// Waits for both processes. Ctrl-C/SIGTERM to the launcher is forwarded to
/// both (each finalises its outputs); a simulator that ends without the
/// analyzer noticing (it failed before publishing) gets the analyzer a
/// SIGTERM after a grace period; with `stop_when_converged`, an analyzer that
/// ends first stops the simulator with SIGINT.
fn supervise(
    sim: &mut Child,
    an: &mut Child,
    stop: bool,
) -> (Option<i32>, Option<i32>, bool, bool) {
    let mut sim_code: Option<Option<i32>> = None;
    let mut an_code: Option<Option<i32>> = None;
    let mut sim_end: Option<Instant> = None;
    let mut interrupted = false;
    let mut forwarded = false;
    let mut term_sent = false;
    loop {
        if sim_code.is_none() {
            if let Ok(Some(st)) = sim.try_wait() {
                sim_code = Some(st.code());
                sim_end = Some(Instant::now());
            }
        }
        if an_code.is_none() {
            if let Ok(Some(st)) = an.try_wait() {
                an_code = Some(st.code());
                if stop && sim_code.is_none() && st.code() == Some(0) {
                    signal(sim, "-INT");
                }
            }
        }
        if let (Some(s), Some(a)) = (sim_code, an_code) {
            return (s, a, interrupted, term_sent);
        }
        if !forwarded && grainflow_analyzer::source::live::termination_requested() {
            interrupted = true;
            forwarded = true;
            for c in [&*sim, &*an] {
                signal(c, "-TERM");
            }
        }
        // The simulator is gone but the analyzer is still waiting: if it
        // never connected (the simulator failed first), stop it.
        if let (Some(t), None, false) = (sim_end, an_code, term_sent) {
            if t.elapsed() > Duration::from_secs(3) {
                signal(an, "-TERM");
                term_sent = true;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
