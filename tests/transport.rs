//! Multi-process tests of the iceoryx2 frame transport (issue 3): real
//! `grainflow-sim run --publish` and `grainflow-analyze live` processes.
//!
//! Content check: the simulator writes a checksum of every payload into the
//! frame header (`--checksum`); the analyzer recomputes it from the records it
//! received; and the last frame's grain records are compared, value by value,
//! with the simulator's `--final-state` file (written from the simulator's own
//! arrays, not from shared memory).

mod common;

use common::procs::*;
use std::time::Duration;

const T: Duration = Duration::from_secs(240);

/// Waits until the simulator of `run` says it is publishing; returns its
/// stderr file.
fn wait_publishing(dir: &std::path::Path, run: &str) -> std::path::PathBuf {
    let err = dir.join(format!("{run}-sim.err"));
    let t0 = std::time::Instant::now();
    while !text(&err).contains("publishing run") {
        assert!(t0.elapsed() < T, "simulator did not start: {}", text(&err));
        std::thread::sleep(Duration::from_millis(20));
    }
    err
}

/// Frame lines of a frame log (without the first and the last line).
fn frames(log: &[serde_json::Value]) -> Vec<&serde_json::Value> {
    log.iter().filter(|v| v.get("frame").is_some()).collect()
}

fn end_line(log: &[serde_json::Value]) -> &serde_json::Value {
    log.last().expect("frame log has an end line")
}

#[test]
fn lossless_500_frames_arrive_in_order_and_intact() {
    let dir = scratch("lossless");
    let run = run_id("lossless");
    let fin = dir.join("final.json");
    let (mut an, mut sim) = spawn_analyzer_then_sim(
        &run,
        &dir,
        &["--last-frame", dir.join("last.json").to_str().unwrap()],
        &[
            "--frames-every",
            "1",
            "--steps",
            "500",
            "--checksum",
            "--final-state",
            fin.to_str().unwrap(),
        ],
    );
    assert_eq!(
        wait(&mut sim, "simulator", T),
        0,
        "{}",
        text(&dir.join(format!("{run}-sim.err")))
    );
    assert_eq!(
        wait(&mut an, "analyzer", T),
        0,
        "{}",
        text(&dir.join(format!("{run}-an.err")))
    );
    let log = json_lines(&dir.join(format!("{run}-frames.jsonl")));
    let fr = frames(&log);
    assert_eq!(fr.len(), 500);
    for (k, f) in fr.iter().enumerate() {
        assert_eq!(f["frame"], k as u64, "frame order");
        assert_eq!(f["step"], k as u64 + 1, "one frame per step");
        assert_ne!(
            f["header_checksum"], 0u64,
            "the simulator computed a checksum"
        );
        assert_eq!(
            f["checksum"], f["header_checksum"],
            "frame {k}: payload changed in transit"
        );
    }
    let end = end_line(&log);
    assert_eq!(end["missed"], 0);
    assert_eq!(end["checksum_errors"], 0);
    assert!(end["end"].as_str().unwrap().contains("completed"), "{end}");
    // Last frame (step 500) against the simulator's own final state.
    let last: serde_json::Value =
        serde_json::from_str(&text(&dir.join("last.json"))).expect("last frame JSON");
    let fin: serde_json::Value = serde_json::from_str(&text(&fin)).expect("final state JSON");
    assert_eq!(last["step"], 500);
    let mut lg: Vec<&serde_json::Value> = last["grains"].as_array().unwrap().iter().collect();
    lg.sort_by_key(|g| g["id"].as_u64().unwrap());
    let fg = fin["grains"].as_array().unwrap();
    assert_eq!(lg.len(), fg.len());
    let mut compared = 0;
    for (a, b) in lg.iter().zip(fg) {
        assert_eq!(a["id"], b["id"]);
        assert_eq!(a["position"], b["position"], "grain {}", a["id"]);
        assert_eq!(a["velocity"], b["velocity"], "grain {}", a["id"]);
        let w = a["angular_velocity"].as_array().unwrap();
        assert_eq!(w.len(), 3);
        assert_eq!(
            serde_json::Value::Array(w.clone()),
            b["angular_velocity"],
            "grain {}",
            a["id"]
        );
        assert_eq!(
            a["radius"].as_f64().unwrap() * 2.0,
            b["diameter"].as_f64().unwrap()
        );
        compared += 1;
    }
    assert!(compared > 150);
    // Contacts of the last frame: as many as the simulator counted at the end.
    let summary: serde_json::Value =
        serde_json::from_str(&text(&dir.join(format!("{run}-summary.json")))).unwrap();
    let touching = last["contacts"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["overlap"].as_f64().unwrap() > 0.0)
        .count();
    assert_eq!(touching as u64, summary["contacts"].as_u64().unwrap());
    assert_eq!(summary["publish"]["frames"], 500);
}

#[test]
fn simulator_first_waits_for_its_subscriber() {
    let dir = scratch("simfirst");
    let run = run_id("simfirst");
    let mut sim = spawn_sim(
        &small_scene(),
        &run,
        &dir,
        &["--frames-every", "5", "--steps", "300", "--checksum"],
    );
    // The simulator is up and waiting before the analyzer starts.
    let err = wait_publishing(&dir, &run);
    std::thread::sleep(Duration::from_millis(500));
    let mut an = spawn_analyzer(&run, &dir, &[]);
    assert_eq!(wait(&mut sim, "simulator", T), 0, "{}", text(&err));
    assert_eq!(wait(&mut an, "analyzer", T), 0);
    let log = json_lines(&dir.join(format!("{run}-frames.jsonl")));
    let fr = frames(&log);
    assert_eq!(fr.len(), 60, "every frame of a lossless run arrives");
    assert_eq!(fr[0]["frame"], 0);
    assert_eq!(end_line(&log)["checksum_errors"], 0);
}

#[test]
fn subscriber_joining_midway_gets_the_rest_and_ctrl_c_ends_the_run() {
    let dir = scratch("midway");
    let run = run_id("midway");
    // Lossless, but the simulator does not wait for anyone; it runs until
    // interrupted.
    let mut sim = spawn_sim(
        &small_scene(),
        &run,
        &dir,
        &[
            "--frames-every",
            "1",
            "--steps",
            "100000000",
            "--subscribers",
            "0",
        ],
    );
    let err = wait_publishing(&dir, &run);
    std::thread::sleep(Duration::from_millis(300));
    let mut an = spawn_analyzer(&run, &dir, &[]);
    let log = dir.join(format!("{run}-frames.jsonl"));
    wait_lines(&log, 200, T);
    // Ctrl-C: the simulator finishes its step, publishes the end-of-run
    // marker, writes its summary and exits with 130.
    kill("-INT", &sim.id().to_string());
    assert_eq!(wait(&mut sim, "simulator", T), 130, "{}", text(&err));
    assert_eq!(
        wait(&mut an, "analyzer", T),
        0,
        "{}",
        text(&dir.join(format!("{run}-an.err")))
    );
    let l = json_lines(&log);
    let fr = frames(&l);
    let first = fr[0]["frame"].as_u64().unwrap();
    let end = end_line(&l);
    assert!(first > 0, "joined after the first frame");
    assert!(
        end["end"].as_str().unwrap().contains("interrupted"),
        "{end}"
    );
    assert_eq!(end["first_frame"], first);
    assert_eq!(end["missed"], 0, "lossless after joining");
    let summary: serde_json::Value =
        serde_json::from_str(&text(&dir.join(format!("{run}-summary.json")))).unwrap();
    assert_eq!(summary["stopped_early"], true);
    let published = summary["publish"]["frames"].as_u64().unwrap();
    assert_eq!(fr.len() as u64, published - first);
    for w in fr.windows(2) {
        assert_eq!(
            w[1]["frame"].as_u64().unwrap(),
            w[0]["frame"].as_u64().unwrap() + 1
        );
    }
}

#[test]
fn lossy_slow_subscriber_counts_its_gaps() {
    let dir = scratch("lossy");
    let run = run_id("lossy");
    let (mut an, mut sim) = spawn_analyzer_then_sim(
        &run,
        &dir,
        &["--delay-ms", "3"],
        &[
            "--frames-every",
            "1",
            "--steps",
            "3000",
            "--delivery",
            "lossy",
            "--subscribers",
            "1",
        ],
    );
    assert_eq!(wait(&mut sim, "simulator", T), 0);
    assert_eq!(
        wait(&mut an, "analyzer", T),
        0,
        "{}",
        text(&dir.join(format!("{run}-an.err")))
    );
    let log = json_lines(&dir.join(format!("{run}-frames.jsonl")));
    let fr = frames(&log);
    let end = end_line(&log);
    let missed = end["missed"].as_u64().unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&text(&dir.join(format!("{run}-summary.json")))).unwrap();
    let published = summary["publish"]["frames"].as_u64().unwrap();
    assert_eq!(published, 3000);
    // A subscriber cannot tell frames lost before its first one from frames
    // published before it attached: those are reported as `first_frame`, the
    // gaps after it as `missed`.
    let first = end["first_frame"].as_u64().unwrap();
    assert_eq!(fr[0]["frame"], first);
    // A 3 ms reader cannot keep up with ~0.1 ms steps: frames were lost...
    assert!(missed > 0, "the slow subscriber lost nothing?");
    // ...and the gap count is exactly what did not arrive after the first.
    assert_eq!(first + fr.len() as u64 + missed, published);
    let mut expect_missing = 0;
    for w in fr.windows(2) {
        expect_missing += w[1]["frame"].as_u64().unwrap() - w[0]["frame"].as_u64().unwrap() - 1;
    }
    expect_missing += published - 1 - fr.last().unwrap()["frame"].as_u64().unwrap();
    assert_eq!(missed, expect_missing);
    println!(
        "lossy: published {published}, first received {first}, received {}, missed {missed}; simulator {} steps/s",
        fr.len(),
        summary["grain_steps_per_second"].as_f64().unwrap() / summary["grains"].as_f64().unwrap()
    );
}

#[test]
fn killed_simulator_is_noticed_and_the_next_run_starts_clean() {
    let dir = scratch("sigkill");
    let run = run_id("sigkill");
    let (mut an, mut sim) = spawn_analyzer_then_sim(
        &run,
        &dir,
        &[],
        &["--frames-every", "10", "--steps", "100000000"],
    );
    let log = dir.join(format!("{run}-frames.jsonl"));
    wait_lines(&log, 6, T);
    kill("-KILL", &sim.id().to_string());
    let _ = sim.wait();
    let t_kill = std::time::Instant::now();
    let code = wait(&mut an, "analyzer after SIGKILL", Duration::from_secs(30));
    let noticed = t_kill.elapsed();
    let err = text(&dir.join(format!("{run}-an.err")));
    assert_eq!(
        code, 3,
        "distinct exit status for a vanished simulator: {err}"
    );
    assert!(err.contains("vanished"), "{err}");
    let l = json_lines(&log);
    assert!(end_line(&l)["end"]
        .as_str()
        .unwrap()
        .contains("publisher lost"));
    println!("SIGKILL noticed after {:.2} s", noticed.as_secs_f64());
    // The same run id again: the dead process's resources are cleaned up.
    let dir2 = scratch("sigkill2");
    let (mut an, mut sim) = spawn_analyzer_then_sim(
        &run,
        &dir2,
        &[],
        &["--frames-every", "10", "--steps", "200"],
    );
    assert_eq!(
        wait(&mut sim, "second simulator", T),
        0,
        "{}",
        text(&dir2.join(format!("{run}-sim.err")))
    );
    assert_eq!(wait(&mut an, "second analyzer", T), 0);
    let l = json_lines(&dir2.join(format!("{run}-frames.jsonl")));
    assert_eq!(frames(&l).len(), 20);
}

#[test]
fn two_concurrent_runs_stay_separate() {
    let dir = scratch("two");
    let (ra, rb) = (run_id("two-a"), run_id("two-b"));
    let mut aa = spawn_analyzer(&ra, &dir, &[]);
    let mut ab = spawn_analyzer(&rb, &dir, &[]);
    std::thread::sleep(Duration::from_millis(300));
    let mut sa = spawn_sim(
        &small_scene(),
        &ra,
        &dir,
        &["--frames-every", "2", "--steps", "400"],
    );
    let mut sb = spawn_sim(
        &small_scene(),
        &rb,
        &dir,
        &["--frames-every", "5", "--steps", "400"],
    );
    for (c, w) in [
        (&mut sa, "sim a"),
        (&mut sb, "sim b"),
        (&mut aa, "an a"),
        (&mut ab, "an b"),
    ] {
        assert_eq!(wait(c, w, T), 0, "{w}");
    }
    for (r, n, every) in [(&ra, 200, 2), (&rb, 80, 5)] {
        let l = json_lines(&dir.join(format!("{r}-frames.jsonl")));
        assert_eq!(l[0]["run"], r.as_str());
        let fr = frames(&l);
        assert_eq!(fr.len(), n, "run {r}");
        assert!(fr.iter().all(|f| f["step"].as_u64().unwrap() % every == 0));
    }
}

#[test]
fn subscriber_of_another_schema_version_refuses_to_connect() {
    use grainflow_analyzer::source::live::{LiveError, LiveOptions, LiveSource};
    use grainflow_schemas::{RunId, SCHEMA_VERSION};
    let dir = scratch("schema");
    let run = run_id("schema");
    let mut sim = spawn_sim(
        &small_scene(),
        &run,
        &dir,
        &[
            "--frames-every",
            "10",
            "--steps",
            "100",
            "--wait-subscribers",
            "60",
        ],
    );
    let opts = LiveOptions {
        run_id: Some(RunId::new(&run).unwrap()),
        wait: Some(Duration::from_secs(120)),
        schema_version: SCHEMA_VERSION + 1,
        ..Default::default()
    };
    let e = match LiveSource::connect(opts) {
        Ok(_) => panic!("connected despite a schema mismatch"),
        Err(e) => e,
    };
    let LiveError::Schema(m) = &e else {
        panic!("a SchemaMismatch error: {e}");
    };
    assert_eq!((m.ours, m.theirs), (SCHEMA_VERSION + 1, SCHEMA_VERSION));
    let msg = e.to_string();
    assert!(
        msg.contains(&format!("schema version {SCHEMA_VERSION}"))
            && msg.contains(&format!("schema version {}", SCHEMA_VERSION + 1)),
        "{msg}"
    );
    // The simulator is still waiting for a subscriber; a matching one finishes the run.
    let mut an = spawn_analyzer(&run, &dir, &[]);
    assert_eq!(wait(&mut sim, "simulator", T), 0);
    assert_eq!(wait(&mut an, "analyzer", T), 0);
}

#[test]
fn a_frame_over_the_contact_capacity_stops_the_run_with_the_capacity_to_use() {
    // The frame service's capacity is checked where frames are sent
    // (`FramePorts::send_frame`); the simulator turns the error into the
    // `--contact-capacity` to rerun with.
    let dir = scratch("capacity");
    let run = run_id("capacity");
    let mut sim = spawn_sim(
        &small_scene(),
        &run,
        &dir,
        &[
            "--subscribers",
            "0",
            "--delivery",
            "lossy",
            "--contact-capacity",
            "1",
            "--frames-every",
            "5",
            "--steps",
            "50",
        ],
    );
    let code = wait(&mut sim, "simulator", T);
    let err = text(&dir.join(format!("{run}-sim.err")));
    assert_ne!(code, 0, "{err}");
    assert!(
        err.contains("frame 0 at step") && err.contains("rerun with --contact-capacity"),
        "{err}"
    );
}

/// Simulator arguments of an endless run sending every step's frame, with
/// a lossless send timeout of `timeout` seconds and `extra` arguments.
fn endless_lossless<'a>(timeout: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "--frames-every",
        "1",
        "--steps",
        "100000000",
        "--send-timeout",
        timeout,
    ];
    a.extend_from_slice(extra);
    a
}

/// Regression: a lossless simulator whose subscriber stalls (stopped here
/// with SIGSTOP, as a SIGKILLed one with a full queue) ignored SIGINT while
/// it waited for room: the wait ended only after `--send-timeout`, and then
/// as a failure. Now a stop request shortens every wait to the publisher's
/// `STOP_GRACE` (2 s) and the run stops as interrupted (exit 130,
/// `stopped_early`), here with a send timeout of 600 s that the test's
/// timeout would otherwise catch.
#[test]
fn ctrl_c_ends_a_lossless_run_waiting_for_a_stalled_subscriber() {
    let dir = scratch("stalled");
    let run = run_id("stalled");
    let (mut an, mut sim) = spawn_analyzer_then_sim(&run, &dir, &[], &endless_lossless("600", &[]));
    let log = dir.join(format!("{run}-frames.jsonl"));
    wait_lines(&log, 20, T);
    kill("-STOP", &an.id().to_string());
    // The analyzer's queue fills within a few frames; then every send waits.
    std::thread::sleep(Duration::from_millis(1500));
    kill("-INT", &sim.id().to_string());
    let err = dir.join(format!("{run}-sim.err"));
    assert_eq!(
        wait(&mut sim, "simulator waiting for a stalled subscriber", T),
        130,
        "{}",
        text(&err)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&text(&dir.join(format!("{run}-summary.json")))).unwrap();
    assert_eq!(summary["stopped_early"], true);
    kill("-KILL", &an.id().to_string());
    kill("-CONT", &an.id().to_string());
    let _ = an.wait();
}

/// Regression (issue 24, item 4): a lossless simulator whose subscriber was
/// killed failed only after twice `--send-timeout` (the end-of-run marker
/// waited again) and wrote no summary, no final state and no stdout
/// summary. Now it fails after one timeout (here 2 s; the marker is not
/// sent after a failed send) with exit 1, and its
/// summary (with `failure` naming the step and the send) and final state
/// are written; the thermo file reaches the failing step.
#[test]
fn a_killed_lossless_subscriber_fails_the_run_after_one_timeout_with_its_outputs() {
    let dir = scratch("killed-sub");
    let run = run_id("killedsub");
    let final_state = dir.join("final.json");
    let thermo = dir.join("thermo.jsonl");
    let outputs = [
        "--final-state",
        final_state.to_str().unwrap(),
        "--thermo",
        thermo.to_str().unwrap(),
    ];
    let (mut an, mut sim) =
        spawn_analyzer_then_sim(&run, &dir, &[], &endless_lossless("2", &outputs));
    let log = dir.join(format!("{run}-frames.jsonl"));
    wait_lines(&log, 20, T);
    kill("-KILL", &an.id().to_string());
    let _ = an.wait();
    let err = dir.join(format!("{run}-sim.err"));
    assert_eq!(wait(&mut sim, "simulator", T), 1, "{}", text(&err));
    let e = text(&err);
    // The failed send is the only wait: the marker is not sent after it.
    assert!(
        e.contains("run failed at step") && e.contains("no end-of-run marker sent"),
        "{e}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&text(&dir.join(format!("{run}-summary.json")))).unwrap();
    let failure = summary["failure"].as_str().unwrap_or_default();
    assert!(failure.starts_with("step "), "{summary}");
    let steps = summary["steps"].as_u64().unwrap();
    assert!(steps >= 20, "{summary}");
    let state: serde_json::Value = serde_json::from_str(&text(&final_state)).unwrap();
    assert!(!state["grains"].as_array().unwrap().is_empty());
    // The thermo file's last record is the failing step.
    let last = json_lines(&thermo).last().cloned().unwrap();
    assert_eq!(last["step"].as_u64(), Some(steps), "{last}");
}

/// Regression: a stop request ended a lossless send's wait at once, so a
/// subscriber that was reading but behind (its queue full at that moment)
/// lost the frame in flight and the end-of-run marker, and reported the
/// simulator as vanished (exit 3; seen once in CI in
/// `subscriber_joining_midway_gets_the_rest_and_ctrl_c_ends_the_run`). A
/// subscriber slowed to 5 ms a frame keeps its queue full; after Ctrl-C it
/// must still get the marker and end as interrupted, with no frame missed.
#[test]
fn ctrl_c_still_delivers_the_end_marker_to_a_slow_lossless_subscriber() {
    let dir = scratch("slowstop");
    let run = run_id("slowstop");
    let (mut an, mut sim) = spawn_analyzer_then_sim(
        &run,
        &dir,
        &["--delay-ms", "5"],
        &["--frames-every", "1", "--steps", "100000000"],
    );
    let log = dir.join(format!("{run}-frames.jsonl"));
    wait_lines(&log, 100, T);
    kill("-INT", &sim.id().to_string());
    let err = dir.join(format!("{run}-sim.err"));
    assert_eq!(wait(&mut sim, "simulator", T), 130, "{}", text(&err));
    assert_eq!(
        wait(&mut an, "analyzer", T),
        0,
        "{}\n{}",
        text(&dir.join(format!("{run}-an.err"))),
        text(&err)
    );
    let l = json_lines(&log);
    let end = end_line(&l);
    assert!(
        end["end"].as_str().unwrap().contains("interrupted"),
        "{end}"
    );
    assert_eq!(end["missed"], 0, "{end}");
}
