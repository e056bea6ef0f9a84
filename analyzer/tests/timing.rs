//! `replay --timing` of a build with the `timing` feature (the analyzer's
//! tests turn it on; a default build refuses the option): the breakdown
//! of the analysis's time, and no change to the results. Moved here from
//! the workspace's `tests/analyzer_cli.rs`, so that it runs the binary of
//! this build (`CARGO_BIN_EXE_grainflow-analyze`), whose features are
//! known.

use grainflow_testkit::recordings::tiny_recording as recording;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// `grainflow-analyze ARGS` under `timeout 120`.
fn analyze(args: &[&str]) -> Command {
    let mut c = Command::new("timeout");
    c.arg("120")
        .arg(env!("CARGO_BIN_EXE_grainflow-analyze"))
        .args(args);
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

/// An empty directory for the test `name` of this process.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grainflow-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `replay --timing` prints the breakdown of the analysis's time at the
/// end, even with `--quiet`: one row per part, in milliseconds per frame,
/// counting every frame but the first (which fixes the grid); the parts
/// add up to the total. Its results are those of the same replay without
/// it, byte for byte.
#[test]
fn replay_timing_prints_the_breakdown_and_changes_no_result() {
    let dir = scratch("cli-timing");
    let file = dir.join("run.mcap");
    recording(&file, 40);
    let f = file.to_str().unwrap();
    let (plain, timed) = (dir.join("plain"), dir.join("timed"));
    let replay = |out: &Path, timing: bool| {
        let out = out.to_str().unwrap();
        let mut args = vec!["replay", "--quiet", "--start", "frame:0", "--out", out, f];
        if timing {
            args.push("--timing");
        }
        run(analyze(&args))
    };
    let (st, _, err) = replay(&plain, false);
    assert_eq!(st, Some(0), "{err}");
    assert!(!err.contains("analysis timing"), "{err}");
    let (st, _, err) = replay(&timed, true);
    assert_eq!(st, Some(0), "{err}");
    assert!(
        err.contains("analysis timing: 39 frames")
            && err.contains("4 grain and 2 contact records a frame"),
        "{err}"
    );
    let ms = |part: &str| -> f64 {
        let line = err
            .lines()
            .find(|l| l.starts_with(&format!("| {part}")))
            .unwrap_or_else(|| panic!("no row {part:?} in {err}"));
        line.split('|').nth(2).unwrap().trim().parse().unwrap()
    };
    let parts = [
        "pre-pass",
        "contact loop",
        "moment passes",
        "rest of the coarse-graining",
        "outside the coarse-graining",
        "reports and output files",
    ]
    .map(ms);
    assert!(parts.iter().all(|&x| x >= 0.0), "{err}");
    // The rows are rounded to 1e-4 ms.
    let total = ms("total");
    assert!((parts.iter().sum::<f64>() - total).abs() <= 1e-3, "{err}");
    let profiles = |d: &Path| std::fs::read(d.join("profiles.json")).unwrap();
    assert_eq!(profiles(&plain), profiles(&timed));
}
