//! End-to-end tests of the launcher (`grainflow launch`), real processes:
//! simulator and analyzer side by side, the run directory's outputs, Ctrl-C,
//! a failing simulator, every launch file in `launch/`, and the MCAP
//! recording replayed offline into the same analysis (identical
//! profiles.json, issue 5).

mod common;

use common::procs::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

const T: Duration = Duration::from_secs(300);

fn grainflow() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_grainflow"));
    c.env("GRAINFLOW_CACHE", cache_dir());
    c
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&text(p)).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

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
    assert!(text(&dir.join("terms.svg")).contains("<title>−χ</title>"));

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
    let st = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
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

#[test]
fn failing_simulator_fails_the_launch_without_hanging_the_analyzer() {
    let dir = scratch("launch-fail").join("run");
    let o = grainflow()
        .arg("launch")
        .arg(root().join("tests/launch/bad_dt.toml"))
        .arg("--run-dir")
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(10), "{err}");
    assert!(err.contains("the simulator failed"), "{err}");
    assert!(err.contains("above a tenth of the contact time"), "{err}");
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
