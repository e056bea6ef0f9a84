//! End-to-end tests of the launcher (`grainflow launch`), real processes:
//! simulator and analyzer side by side, the run directory's outputs, Ctrl-C
//! (to the launcher and to its process group), a failing simulator, a
//! failing analyzer, bad input refused before anything starts (scene,
//! `record.file`, a used run directory), every launch file in `launch/`, and
//! the MCAP recording replayed offline into the same analysis (identical
//! profiles.json, issue 5).

mod common;

use common::procs::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

const T: Duration = Duration::from_secs(300);

#[test]
fn launch_file_runs_both_processes_and_leaves_every_output() {
    let dir = scratch("launch-e2e").join("run");
    let mut child = grainflow()
        .arg("launch")
        .arg(root().join("tests/launch/small.toml"))
        .arg("--run-dir")
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let code = wait(&mut child, "launcher", T);
    let mut err = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(code, 0, "{err}");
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
        assert!(dir.join(f).exists(), "{f} missing; launcher said:\n{err}");
    }
    assert_eq!(
        text(&dir.join("launch.toml")),
        text(&root().join("tests/launch/small.toml"))
    );
    let thermo = json_lines(&dir.join("thermo.jsonl"));
    assert_eq!(thermo.last().unwrap()["step"], 3000);
    let summary = json(&dir.join("summary.json"));
    assert_eq!(summary["steps"], 3000);
    assert_eq!(summary["publish"]["frames"], 300);
    let report = json(&dir.join("report.json"));
    assert_eq!(report["frames"]["received"], 300);
    assert_eq!(report["frames"]["missed"], 0);
    // start = "step:500": frames from step 500 on are used.
    assert_eq!(report["frames"]["used"], 251);
    let profiles = json(&dir.join("profiles.json"));
    let bins = profiles["bins"].as_array().expect("bins");
    assert!(bins.len() > 10);
    let phi_max = bins
        .iter()
        .filter_map(|b| b["phi"].as_f64())
        .fold(0.0, f64::max);
    assert!((0.4..0.75).contains(&phi_max), "phi {phi_max}");
    assert!(text(&dir.join("analyzer.log")).contains("completed"));
    assert!(text(&dir.join("profiles.svg")).starts_with("<svg"));
    // The legend of terms.svg names −χ (plotters writes text lines alone).
    assert!(text(&dir.join("terms.svg")).contains("\n−χ\n"));

    // Replay of the recording with the same analysis settings: the same
    // profiles.json, byte for byte.
    let out2 = dir.join("replayed");
    let st = grainflow()
        .args(["analyze", "replay"])
        .arg(dir.join("run.mcap"))
        .args(["--start", "step:500", "--quiet", "--out"])
        .arg(&out2)
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    assert_eq!(
        text(&out2.join("profiles.json")),
        text(&dir.join("profiles.json")),
        "replay differs from live"
    );
    // Republished over iceoryx2 into a live analyzer: the same again.
    let run = run_id("republish");
    let out3 = dir.join("republished");
    let mut an = Command::new(bin("grainflow-analyze"))
        .args(["live", "--run-id", &run, "--wait", "120"])
        .args(["--start", "step:500", "--quiet", "--out"])
        .arg(&out3)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let st = grainflow()
        .args(["analyze", "replay"])
        .arg(dir.join("run.mcap"))
        .args(["--publish", "--run-id", &run])
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    assert_eq!(wait(&mut an, "live analyzer of the republished run", T), 0);
    // The same numbers; only the run id differs (the republished stream
    // has its own).
    let strip = |p: &Path| {
        let mut v = json(p);
        let id = v["summary"]["run_id"].take();
        (v, id)
    };
    let (live, live_id) = strip(&dir.join("profiles.json"));
    let (repub, repub_id) = strip(&out3.join("profiles.json"));
    assert_eq!(repub_id, run.as_str());
    assert_ne!(live_id, repub_id);
    assert!(live == repub, "republished run differs from live");
    // `info` sees the frames.
    let o = grainflow()
        .args(["analyze", "info", "--json"])
        .arg(dir.join("run.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success());
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(info["frames"], 300, "{info}");
}

#[test]
fn ctrl_c_finalises_both_processes() {
    let dir = scratch("launch-ctrlc").join("run");
    let mut child = grainflow()
        .arg("launch")
        .arg(root().join("tests/launch/small.toml"))
        .args(["--steps", "100000000", "--run-dir"])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_lines(&dir.join("thermo.jsonl"), 300, T);
    kill("-INT", &child.id().to_string());
    let code = wait(&mut child, "launcher after Ctrl-C", T);
    assert_eq!(code, 130, "{}", text(&dir.join("analyzer.log")));
    let summary = json(&dir.join("summary.json"));
    assert_eq!(summary["stopped_early"], true);
    let steps = summary["steps"].as_u64().unwrap();
    assert!(steps >= 3000, "{steps}");
    let report = json(&dir.join("report.json"));
    let received = report["frames"]["received"].as_u64().unwrap();
    assert!(received > 0 && received <= steps / 10);
    assert!(json(&dir.join("profiles.json"))["bins"].is_array());
    let last = json_lines(&dir.join("thermo.jsonl"));
    assert_eq!(last.last().unwrap()["step"].as_u64().unwrap(), steps);
    // The recording was finalised (summary and indexes written): `info`
    // reads it as complete, with every frame the analyzer received.
    let o = grainflow()
        .args(["analyze", "info", "--json"])
        .arg(dir.join("run.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(info["frames"].as_u64().unwrap(), received, "{info}");
}

#[test]
fn killed_recorder_leaves_a_replayable_file() {
    let dir = scratch("recorder-kill");
    let run = run_id("reckill");
    let file = dir.join("killed.mcap");
    let mut rec = Command::new(bin("grainflow-analyze"))
        .args(["record", "--run-id", &run, "--wait", "120"])
        .arg(&file)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let mut sim = spawn_sim(
        &small_scene(),
        &run,
        &dir,
        &["--frames-every", "5", "--steps", "100000000"],
    );
    // Let some frames be recorded, then kill the recorder without warning.
    let t0 = std::time::Instant::now();
    while std::fs::metadata(&file).map_or(0, |m| m.len()) < 400_000 {
        assert!(t0.elapsed() < T, "nothing recorded");
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = rec.kill();
    let _ = rec.wait();
    let _ = sim.kill();
    let _ = sim.wait();
    let o = grainflow()
        .args(["analyze", "replay", "--quiet"])
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(5),
        "truncated-recording status: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    let o = grainflow()
        .args(["analyze", "info", "--json"])
        .arg(&file)
        .output()
        .unwrap();
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(info["complete"], false);
    let n = info["frames"].as_u64().unwrap();
    assert!(n >= 1, "{info}");
    println!(
        "killed recorder: {n} frames recovered from {} bytes",
        std::fs::metadata(&file).unwrap().len()
    );
}

/// The launcher's child processes (pid, command line).
fn children_of(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(child) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let stat = text(&e.path().join("stat"));
        // pid (comm) state ppid ...
        let ppid = stat
            .rsplit_once(") ")
            .and_then(|(_, r)| r.split(' ').nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(pid) {
            let cmd = text(&e.path().join("cmdline")).replace('\0', " ");
            out.push((child, cmd));
        }
    }
    out
}

/// Waits for the launcher's child whose command line contains `what`.
fn child_running(launcher: u32, what: &str) -> u32 {
    let t0 = std::time::Instant::now();
    loop {
        if let Some((pid, _)) = children_of(launcher)
            .into_iter()
            .find(|(_, c)| c.contains(what))
        {
            return pid;
        }
        assert!(t0.elapsed() < T, "no {what:?} child of the launcher");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A launch file in `dir` for the small scene with `extra` appended.
fn small_launch_file(dir: &Path, extra: &str) -> std::path::PathBuf {
    let p = dir.join("launch.toml");
    std::fs::write(
        &p,
        format!(
            "version = 1\nname = \"small\"\nscene = {:?}\nrun_dir = {:?}\n{extra}",
            small_scene().display().to_string(),
            dir.join("runs").display().to_string()
        ),
    )
    .unwrap();
    p
}

/// A simulator that fails after it started (killed while it packs its
/// cell, before it publishes): exit 10, and the analyzer that was waiting
/// for it is stopped instead of waiting out its timeout.
#[test]
fn failing_simulator_fails_the_launch_without_hanging_the_analyzer() {
    let scratch = scratch("launch-fail");
    let dir = scratch.join("run");
    // An empty packing cache: the simulator packs (seconds) before it
    // publishes.
    let cache = scratch.join("cache");
    let err = std::fs::File::create(scratch.join("stderr")).unwrap();
    let mut child = grainflow()
        .env("GRAINFLOW_CACHE", &cache)
        .arg("launch")
        .arg(root().join("tests/launch/small.toml"))
        .arg("--run-dir")
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap();
    let sim = child_running(child.id(), " sim run ");
    kill("-KILL", &sim.to_string());
    let code = wait(&mut child, "launcher with a killed simulator", T);
    let err = text(&scratch.join("stderr"));
    assert_eq!(code, 10, "{err}");
    assert!(
        err.contains("the simulator failed (status killed by signal 9)"),
        "{err}"
    );
    assert!(!err.contains("the analyzer failed"), "{err}");
    assert!(
        !text(&dir.join("simulator.log")).contains("publishing run"),
        "the simulator published before it was killed: the test did not test the waiting analyzer"
    );
}

/// Regression: scene errors were found by the simulator after both
/// processes had started, naming the run directory's copy of the scene.
/// They are found before anything starts (no run directory), naming the
/// user's scene file or the launch file of an inline scene.
#[test]
fn scene_errors_are_refused_before_anything_starts_naming_the_users_file() {
    let scratch = scratch("launch-scene-errors");
    let dir = scratch.join("run");
    let launch = |file: &Path| {
        let o = grainflow()
            .arg("launch")
            .arg(file)
            .arg("--run-dir")
            .arg(&dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(!dir.exists(), "a run directory was created: {err}");
        assert!(!err.contains("the simulator failed"), "{err}");
        err
    };
    // An inline scene: the launch file is named.
    let bad_dt = root().join("tests/launch/bad_dt.toml");
    let err = launch(&bad_dt);
    assert!(
        err.contains(&format!("{} (scene_inline): time.dt = 5", bad_dt.display())),
        "{err}"
    );
    assert!(err.contains("above a tenth of the contact time"), "{err}");
    // A scene file: that file is named.
    let scene = scratch.join("bad_dt_scene.toml");
    std::fs::write(&scene, text(&small_scene()).replace("dt = 0.2", "dt = 5.0")).unwrap();
    let lf = scratch.join("uses_bad_scene.toml");
    std::fs::write(
        &lf,
        "version = 1\nname = \"bad\"\nscene = \"bad_dt_scene.toml\"\n",
    )
    .unwrap();
    let err = launch(&lf);
    assert!(
        err.contains(&format!("{}: time.dt = 5", scene.display())),
        "{err}"
    );
    // A grain error that only the setup finds (two grains at one place).
    let scene = scratch.join("same_position.toml");
    std::fs::write(
        &scene,
        "version = 1\nname = \"same\"\ndim = 3\n[time]\ndt = 0.05\nsteps = 10\n[box]\nlengths = [6.0, 6.0, 6.0]\nperiodic = [false, false, false]\n[[grain]]\nposition = [2.0, 3.0, 3.0]\ndiameter = 1.0\n[[grain]]\nposition = [2.0, 3.0, 3.0]\ndiameter = 1.0\n",
    )
    .unwrap();
    std::fs::write(
        &lf,
        "version = 1\nname = \"bad\"\nscene = \"same_position.toml\"\n",
    )
    .unwrap();
    let err = launch(&lf);
    assert!(err.contains(&scene.display().to_string()), "{err}");
    assert!(err.contains("grain[1].position"), "{err}");
    // And `check` agrees.
    let o = grainflow().arg("check").arg(&lf).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("grain[1].position"));
}

/// Regression: `[record] file = "profiles.json"` ran (exit 0) and the
/// recording replaced the analyzer's profiles.json; `../x` and absolute
/// paths wrote outside the run directory.
#[test]
fn record_file_that_is_not_a_plain_mcap_name_is_refused_at_load() {
    let scratch = scratch("launch-record-file");
    let dir = scratch.join("run");
    for bad in [
        "profiles.json",
        "summary.json",
        "../x.mcap",
        "/tmp/x.mcap",
        "x",
    ] {
        let lf = small_launch_file(
            &scratch,
            &format!("[record]\nenabled = true\nfile = {bad:?}\n"),
        );
        let o = grainflow()
            .arg("launch")
            .arg(&lf)
            .arg("--run-dir")
            .arg(&dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{bad}: {err}");
        assert!(
            err.contains(&format!("{}: record.file = {bad:?}", lf.display())),
            "{bad}: {err}"
        );
        assert!(!dir.exists(), "{bad}: something started: {err}");
        assert!(!scratch.join("x.mcap").exists());
    }
}

/// Regression: `--run-dir` into a directory holding another run's outputs
/// silently replaced them; two launches in the same second shared
/// `<name>-<secs>`.
#[test]
fn run_directories_are_never_reused() {
    let scratch = scratch("launch-run-dir");
    let used = scratch.join("used");
    std::fs::create_dir_all(&used).unwrap();
    std::fs::write(used.join("thermo.jsonl"), "earlier run\n").unwrap();
    let o = grainflow()
        .arg("launch")
        .arg(root().join("tests/launch/small.toml"))
        .arg("--run-dir")
        .arg(&used)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&used.display().to_string()) && err.contains("not empty"),
        "{err}"
    );
    assert_eq!(text(&used.join("thermo.jsonl")), "earlier run\n");
    assert_eq!(std::fs::read_dir(&used).unwrap().count(), 1, "{err}");
    // Two launches at once with the default directory names: two
    // directories, each with its own complete outputs.
    let lf = small_launch_file(
        &scratch,
        "[simulator]\nthreads = 1\nframes_every = 10\nsteps = 100\n",
    );
    let spawn = || {
        grainflow()
            .arg("launch")
            .arg(&lf)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let (mut a, mut b) = (spawn(), spawn());
    assert_eq!(wait(&mut a, "first launcher", T), 0);
    assert_eq!(wait(&mut b, "second launcher", T), 0);
    let runs: Vec<_> = std::fs::read_dir(scratch.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(runs.len(), 2, "{runs:?}");
    for r in &runs {
        let thermo = json_lines(&r.join("thermo.jsonl"));
        assert_eq!(thermo.first().unwrap()["step"], 0, "{}", r.display());
        assert_eq!(thermo.last().unwrap()["step"], 100, "{}", r.display());
        assert_eq!(json(&r.join("report.json"))["frames"]["received"], 10);
    }
    // An empty --run-dir is taken.
    let empty = scratch.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = grainflow()
        .arg("launch")
        .arg(&lf)
        .arg("--run-dir")
        .arg(&empty)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(empty.join("summary.json").exists());
}

/// Regression: Ctrl-C at a terminal reaches the whole process group; when
/// both children had ended by the launcher's next look it reported a
/// simulator failure (exit 10) instead of an interrupt.
#[test]
fn ctrl_c_to_the_process_group_is_an_interrupt_not_a_failure() {
    use std::os::unix::process::CommandExt;
    let scratch = scratch("launch-ctrlc-group");
    let dir = scratch.join("run");
    let err = std::fs::File::create(scratch.join("stderr")).unwrap();
    let mut child = grainflow()
        .arg("launch")
        .arg(root().join("tests/launch/small.toml"))
        .args(["--steps", "100000000", "--run-dir"])
        .arg(&dir)
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap();
    wait_lines(&dir.join("thermo.jsonl"), 30, T);
    // The terminal's SIGINT goes to every process of the foreground group.
    kill("-INT", &format!("-{}", child.id()));
    let code = wait(&mut child, "launcher after a group Ctrl-C", T);
    let err = text(&scratch.join("stderr"));
    assert_eq!(code, 130, "{err}");
    assert!(err.contains("grainflow: interrupted"), "{err}");
    assert!(!err.contains("failed"), "{err}");
    assert_eq!(json(&dir.join("summary.json"))["stopped_early"], true);
}

/// Regression: a failed analyzer left the simulator running to the end of
/// its steps. Now the simulator is stopped (it finalises its outputs) and
/// the launch reports the analyzer's failure (exit 11). Lossy delivery: a
/// lossless simulator would wait for the killed analyzer's full queue.
#[test]
fn failed_analyzer_stops_the_simulator() {
    let scratch = scratch("launch-analyzer-fails");
    let dir = scratch.join("run");
    let lf = small_launch_file(
        &scratch,
        "[simulator]\nthreads = 1\nframes_every = 10\ndelivery = \"lossy\"\n",
    );
    let err = std::fs::File::create(scratch.join("stderr")).unwrap();
    let mut child = grainflow()
        .arg("launch")
        .arg(&lf)
        .args(["--steps", "100000000", "--run-dir"])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap();
    wait_lines(&dir.join("thermo.jsonl"), 30, T);
    let an = child_running(child.id(), " analyze live ");
    kill("-KILL", &an.to_string());
    let code = wait(
        &mut child,
        "launcher after its analyzer died (the simulator was not stopped)",
        Duration::from_secs(60),
    );
    let err = text(&scratch.join("stderr"));
    assert_eq!(code, 11, "{err}");
    assert!(
        err.contains("the analyzer failed (status killed by signal 9)"),
        "{err}"
    );
    assert!(err.contains("the simulator was stopped"), "{err}");
    assert!(!err.contains("the simulator failed"), "{err}");
    let summary = json(&dir.join("summary.json"));
    assert_eq!(summary["stopped_early"], true);
}

#[test]
fn every_launch_file_passes_the_check() {
    let mut n = 0;
    let files = ["launch", "launch/presets"]
        .iter()
        .flat_map(|d| std::fs::read_dir(root().join(d)).unwrap())
        .map(|e| e.unwrap().path());
    for p in files {
        if p.extension().is_some_and(|x| x == "toml") {
            let o = grainflow().arg("check").arg(&p).output().unwrap();
            assert!(
                o.status.success(),
                "{}: {}",
                p.display(),
                String::from_utf8_lossy(&o.stderr)
            );
            n += 1;
        }
    }
    assert!(n >= 13, "{n} launch files");
    // And a broken one is refused with the file and the key named.
    let o = grainflow()
        .arg("check")
        .arg(root().join("tests/launch/bad_dt.toml"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("time.dt"));
}

#[test]
fn stop_when_converged_ends_the_run() {
    let dir = scratch("launch-converged").join("run");
    let mut child = grainflow()
        .arg("launch")
        .arg(root().join("tests/launch/small.toml"))
        .args([
            "--steps",
            "100000000",
            "--stop-when",
            "converged",
            "--run-dir",
        ])
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let code = wait(&mut child, "launcher with --stop-when converged", T);
    assert_eq!(code, 0, "{}", text(&dir.join("analyzer.log")));
    let report = json(&dir.join("report.json"));
    assert_eq!(report["convergence"]["converged"], true);
    let summary = json(&dir.join("summary.json"));
    assert_eq!(summary["stopped_early"], true, "the simulator was stopped");
    assert!(text(&dir.join("analyzer.log")).contains("converged"));
}

/// profiles.json without its run id (two launches are two runs).
fn profiles_without_run_id(dir: &Path) -> serde_json::Value {
    let mut v = json(&dir.join("profiles.json"));
    let id = v["summary"]["run_id"].take();
    assert!(id.is_string(), "run_id where expected");
    v
}

/// Issue 24: a launch killed by SIGKILL (the launcher, the simulator and
/// the analyzer at once, as a crash would) and resumed with `--resume DIR`
/// from its newest checkpoint pair ends with the thermo file and the
/// profiles.json of the same launch run uninterrupted (only the run id,
/// the timings and the publisher's own counters differ), on another
/// thread count. A run dir without a checkpoint pair, or resumed from
/// another launch file, is refused with a message naming it.
#[test]
fn a_killed_launch_resumes_from_its_checkpoints_to_the_uninterrupted_outputs() {
    use std::os::unix::process::CommandExt;
    let scratch = scratch("launch-resume");
    let sim =
        "[simulator]\nthreads = 2\nframes_every = 10\nsteps = 12000\ncheckpoint_every = 2000\n\
               [analyzer]\nstart = \"step:500\"\n";
    let file = small_launch_file(&scratch, sim);
    let full = scratch.join("full");
    let st = grainflow()
        .arg("launch")
        .arg(&file)
        .arg("--run-dir")
        .arg(&full)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    // Checkpoints of both processes, the newest two of each.
    let names = |d: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(d.join("checkpoints"))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        names(&full),
        [
            "analyzer-000000008000.gfack",
            "analyzer-000000010000.gfack",
            "checkpoint-000000008000.gfck",
            "checkpoint-000000010000.gfck"
        ]
    );
    // The same launch on one thread, killed once both processes have saved
    // step 6000 (the simulator is past it by then).
    let cut = scratch.join("cut");
    std::fs::create_dir_all(scratch.join("one")).unwrap();
    let one = small_launch_file(
        &scratch.join("one"),
        &sim.replace("threads = 2", "threads = 1"),
    );
    let mut child = grainflow()
        .arg("launch")
        .arg(&one)
        .arg("--run-dir")
        .arg(&cut)
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !cut.join("checkpoints/analyzer-000000006000.gfack").exists() {
        assert!(t0.elapsed() < T, "no analyzer checkpoint at step 6000");
        std::thread::sleep(Duration::from_millis(20));
    }
    kill("-KILL", &format!("-{}", child.id()));
    let _ = child.wait();
    // (A kill can leave a partial last line: the resume keeps the records
    // up to the checkpoint's step.)
    let before = text(&cut.join("thermo.jsonl")).lines().count();
    assert!(before < 1201, "the run was not cut ({before} thermo lines)");
    // Another launch file than the run's: refused, naming the directory.
    let out = grainflow()
        .arg("launch")
        .arg(&file)
        .arg("--resume")
        .arg(&cut)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("another launch file"), "{err}");
    // Resumed with the launch file it was started from (one thread; the
    // uninterrupted run had two).
    let st = grainflow()
        .arg("launch")
        .arg(&one)
        .arg("--resume")
        .arg(&cut)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    assert_eq!(
        text(&cut.join("thermo.jsonl")),
        text(&full.join("thermo.jsonl"))
    );
    assert_eq!(
        profiles_without_run_id(&cut),
        profiles_without_run_id(&full)
    );
    assert_eq!(json(&cut.join("summary.json"))["steps"], 12000);
    // No checkpoint pair: refused.
    let bare = scratch.join("bare");
    std::fs::create_dir_all(bare.join("checkpoints")).unwrap();
    std::fs::copy(cut.join("launch.toml"), bare.join("launch.toml")).unwrap();
    std::fs::copy(cut.join("scene.toml"), bare.join("scene.toml")).unwrap();
    let out = grainflow()
        .arg("launch")
        .arg(&one)
        .arg("--resume")
        .arg(&bare)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no step at which both"), "{err}");
}
