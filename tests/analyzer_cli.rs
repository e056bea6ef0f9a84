//! `grainflow-analyze` as a user runs it (real processes, small recordings
//! built in-process, no simulator): regression tests for what a review found.
//! Every process runs under `timeout`, so a command that would wait for a
//! simulator fails the test instead of hanging it.

mod common;

use common::procs::{bin, run_id, scratch};
use common::recordings::filtered;
use grainflow_analyzer::record;
use grainflow_testkit::recordings::tiny_recording as recording;
use std::path::Path;
use std::process::{Command, Output, Stdio};

/// `grainflow-analyze ARGS` under `timeout 120`.
fn analyze(args: &[&str]) -> Command {
    let mut c = Command::new("timeout");
    c.arg("120").arg(bin("grainflow-analyze")).args(args);
    c.stdin(Stdio::null());
    c
}

fn run(mut c: Command) -> (Option<i32>, String, String) {
    let o: Output = c.output().expect("running grainflow-analyze");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Regression: `Duration::from_secs_f64` on unchecked values panicked
/// (exit 101) for `--wait=-1`, `--wait nan`, `--wait 1e30`,
/// `--wait-subscribers 1e30`, and `--report-every 1e30`. Now they are
/// command-line errors naming the option, before any waiting. (The
/// benchmarks' options, once subcommands, are checked in
/// `analyzer/tests/benches.rs`.)
#[test]
fn bad_durations_are_errors_naming_the_option_not_panics() {
    let dir = scratch("cli-durations");
    let file = dir.join("r.mcap");
    recording(&file, 2);
    let f = file.to_str().unwrap();
    let out = dir.join("never.mcap");
    let o = out.to_str().unwrap();
    for (args, option, code) in [
        (vec!["live", "--wait=-1"], "--wait", 2),
        (vec!["live", "--wait", "nan"], "--wait", 2),
        (vec!["live", "--wait", "inf"], "--wait", 2),
        (vec!["record", "--wait", "1e30", o], "--wait", 2),
        (
            vec!["replay", "--publish", "--wait-subscribers", "1e30", f],
            "--wait-subscribers",
            2,
        ),
        (
            vec!["replay", "--publish", "--wait-subscribers=-0.5", f],
            "--wait-subscribers",
            2,
        ),
        (
            vec!["replay", "--quiet", "--report-every", "1e30", f],
            "--report-every",
            1,
        ),
        (
            vec!["live", "--run-id", "no-such-run", "--report-every", "1e30"],
            "--report-every",
            1,
        ),
    ] {
        let (st, _, err) = run(analyze(&args));
        assert_eq!(st, Some(code), "{args:?}: {err}");
        assert!(err.contains(option), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    assert!(!out.exists(), "a refused command created its file");
}

/// Regression: `live --record FILE` and `record FILE` replaced an existing
/// recording of another run without asking. Now an existing file is refused
/// before waiting for a run, naming it, and left intact; `--overwrite` is
/// the explicit way to replace it.
#[test]
fn record_refuses_an_existing_file_before_waiting() {
    let dir = scratch("cli-existing");
    let file = dir.join("earlier.mcap");
    recording(&file, 3);
    let before = std::fs::read(&file).unwrap();
    let f = file.to_str().unwrap();
    for args in [
        vec!["record", "--run-id", "no-such-run", f],
        vec!["live", "--run-id", "no-such-run", "--quiet", "--record", f],
    ] {
        let (st, _, err) = run(analyze(&args));
        assert_eq!(st, Some(1), "{args:?}: {err}");
        assert!(
            err.contains(f) && err.contains("exists") && err.contains("--overwrite"),
            "{args:?}: {err}"
        );
        assert_eq!(
            std::fs::read(&file).unwrap(),
            before,
            "{args:?}: file touched"
        );
    }
    // --overwrite is accepted (the run then is waited for: --wait bounds it;
    // the file is only replaced once a run is attached).
    let (st, _, err) = run(analyze(&[
        "record",
        "--overwrite",
        "--run-id",
        "no-such-run",
        "--wait",
        "0.5",
        f,
    ]));
    assert_ne!(st, Some(2), "--overwrite is an option: {err}");
    assert!(!err.contains("exists;"), "{err}");
}

/// Regression: `live --frame-log FILE` truncated an existing file (and
/// `--last-frame FILE` replaced one at the end). Both are now refused before
/// waiting for a run, the file untouched, unless `--overwrite`.
#[test]
fn live_refuses_existing_frame_log_and_last_frame_files() {
    let dir = scratch("cli-existing-logs");
    for option in ["--frame-log", "--last-frame"] {
        let file = dir.join(format!("{}.json", &option[2..]));
        std::fs::write(&file, "{\"earlier\": 1}\n").unwrap();
        let f = file.to_str().unwrap();
        let (st, _, err) = run(analyze(&[
            "live",
            "--run-id",
            "no-such-run",
            "--quiet",
            "--wait",
            "5",
            option,
            f,
        ]));
        assert_eq!(st, Some(1), "{option}: {err}");
        assert!(
            err.contains(f) && err.contains("exists") && err.contains("--overwrite"),
            "{option}: {err}"
        );
        assert_eq!(
            std::fs::read_to_string(&file).unwrap(),
            "{\"earlier\": 1}\n",
            "{option}: file touched"
        );
        // With --overwrite the file is accepted (the run is then waited for,
        // bounded by --wait).
        let (st, _, err) = run(analyze(&[
            "live",
            "--run-id",
            "no-such-run",
            "--quiet",
            "--overwrite",
            "--wait",
            "0.5",
            option,
            f,
        ]));
        assert_ne!(st, Some(2), "{option} --overwrite: {err}");
        assert!(!err.contains("exists;"), "{option}: {err}");
    }
}

/// Regression: `replay` of a finalised recording with incomplete frames
/// (every second contacts message removed) said `complete: true`, exit 0,
/// no warning. Now it warns naming the file and exits 5, as for a
/// truncated recording.
#[test]
fn replay_of_an_incomplete_recording_warns_and_exits_5() {
    let dir = scratch("cli-partial");
    let full = dir.join("full.mcap");
    recording(&full, 6);
    let (st, _, err) = run(analyze(&["replay", "--quiet", full.to_str().unwrap()]));
    assert_eq!(st, Some(0), "{err}");
    assert!(!err.contains("warning"), "{err}");
    let half = dir.join("half.mcap");
    // Every second contacts message dropped (odd positions).
    filtered(&full, &half, |t, k| {
        t != record::topics::CONTACTS || k % 2 == 0
    });
    let h = half.to_str().unwrap();
    let (st, _, err) = run(analyze(&["replay", "--quiet", h]));
    assert_eq!(st, Some(record::EXIT_TRUNCATED), "{err}");
    assert!(
        err.contains(&format!("warning: {h} is incomplete"))
            && err.contains("3 incomplete frame(s) dropped")
            && err.contains("counts 6 frames, 3 were read"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // info says so too, with the same status.
    let (st, out, err) = run(analyze(&["info", h]));
    assert_eq!(st, Some(record::EXIT_TRUNCATED), "{out}{err}");
    assert!(out.contains("INCOMPLETE (3 incomplete frame(s)"), "{out}");
}

/// Regression (issue 24): a recording cut at 100 or 1000 bytes, before its
/// run metadata, exited 1 ("not a grainflow recording?"), not the
/// documented 5 of a truncated recording. Now both `replay` and `info` say
/// it is truncated, with the byte count, and exit 5; a file too short for
/// an MCAP header stays an error (1).
#[test]
fn a_recording_cut_before_its_run_metadata_is_truncated() {
    let dir = scratch("cli-cut-early");
    let full = dir.join("full.mcap");
    recording(&full, 2);
    let bytes = std::fs::read(&full).unwrap();
    for n in [100, 1000] {
        let cut = dir.join(format!("cut{n}.mcap"));
        std::fs::write(&cut, &bytes[..n]).unwrap();
        let c = cut.to_str().unwrap();
        for cmd in ["replay", "info"] {
            let (st, out, err) = run(analyze(&[cmd, c]));
            assert_eq!(st, Some(record::EXIT_TRUNCATED), "{cmd} {n}: {out}{err}");
            assert!(
                err.contains(c)
                    && err.contains("truncated before its run metadata")
                    && err.contains(&format!("after {n} bytes")),
                "{cmd} {n}: {err}"
            );
            assert!(!err.contains("panicked"), "{err}");
        }
    }
    let tiny = dir.join("tiny.mcap");
    std::fs::write(&tiny, &bytes[..30]).unwrap();
    let (st, _, err) = run(analyze(&["replay", tiny.to_str().unwrap()]));
    assert_eq!(st, Some(1), "{err}");
}

/// Regression: `info FILE | head` panicked ("failed printing to stdout:
/// Broken pipe", exit 101, a backtrace hint). A closed stdout now ends the
/// program quietly with the status it would have had.
#[test]
fn info_into_a_closed_pipe_ends_quietly() {
    let dir = scratch("cli-pipe");
    let file = dir.join("r.mcap");
    recording(&file, 2);
    for json in [false, true] {
        // A pipe whose reading end is already closed: the write end of a
        // `true` process's stdin, once `true` has exited.
        let mut reader = Command::new("true").stdin(Stdio::piped()).spawn().unwrap();
        let closed = reader.stdin.take().unwrap();
        reader.wait().unwrap();
        let mut args = vec!["info", file.to_str().unwrap()];
        if json {
            args.push("--json");
        }
        let mut c = analyze(&args);
        c.stdout(Stdio::from(closed)).stderr(Stdio::piped());
        let o = c.spawn().unwrap().wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "json {json}: {err}");
        assert!(err.is_empty(), "json {json}: {err}");
    }
}

/// Regression: `info` of an MCAP file that is not a grainflow recording
/// exited 0 with empty fields. Now it is an error naming the file.
#[test]
fn info_of_a_foreign_mcap_file_fails() {
    let dir = scratch("cli-foreign");
    let other = dir.join("other.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&other).unwrap(),
        ))
        .unwrap();
        w.finish().unwrap();
    }
    let o = other.to_str().unwrap();
    let (st, out, err) = run(analyze(&["info", o]));
    assert_eq!(st, Some(1), "{out}{err}");
    assert!(
        err.contains(o) && err.contains("not a grainflow recording"),
        "{err}"
    );
}

/// Regression: `live --record /dev/full` printed only "recording /dev/full:
/// an earlier write failed": the first write error (with "No space left on
/// device") was replaced by the error of the report written after it. A
/// recording republished over iceoryx2 stands in for the simulator.
#[test]
fn live_record_write_error_shows_its_cause() {
    let full = Path::new("/dev/full");
    if !full.exists() {
        eprintln!("no /dev/full here: skipped");
        return;
    }
    let dir = scratch("cli-devfull");
    let file = dir.join("r.mcap");
    recording(&file, 4);
    let run = run_id("devfull");
    let mut live = analyze(&[
        "live",
        "--run-id",
        &run,
        "--wait",
        "60",
        "--quiet",
        "--overwrite",
        "--record",
        "/dev/full",
    ]);
    let live = live
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut publish = analyze(&[
        "replay",
        file.to_str().unwrap(),
        "--publish",
        "--run-id",
        &run,
        "--wait-subscribers",
        "60",
    ]);
    let publisher = publish
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let o = live.wait_with_output().unwrap();
    // The publisher may still wait for a subscriber: it has served its
    // purpose. SIGTERM to our own `timeout` child, by its id, which passes
    // it on to the publisher.
    let mut publisher = publisher;
    let _ = rustix::process::kill_process(
        rustix::process::Pid::from_child(&publisher),
        rustix::process::Signal::TERM,
    );
    let _ = publisher.wait();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("error: recording /dev/full") && err.contains("No space left on device"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
