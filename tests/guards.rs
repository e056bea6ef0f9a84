//! The blow-up guards of `grainflow-sim run` (issue 24; simulator/README.md,
//! Failures and signals): a grain that moves farther than the neighbour
//! list follows, a grain out of a box on a non-periodic axis, an energy
//! ledger past `--max-drift`. Each stops the run with exit 1 and an error
//! naming the step, the grain and the cause, and still writes the summary
//! (with `failure`) and the final state. Before the guards these runs
//! exited 0 (a drift of 10⁹ and more), allocated until they aborted, or
//! let a grain leave the box silently.

mod common;

use common::procs::{bin, cache_dir, json, json_lines, root, scratch};
use std::path::Path;
use std::process::Command;

/// Runs `grainflow-sim run SCENE ARGS` with a summary, a final state and a
/// thermo file in `dir`; returns the exit code and stderr.
fn run(dir: &Path, scene: &Path, args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(bin("grainflow-sim"))
        .arg("run")
        .arg(scene)
        .args(["--quiet", "--threads", "1"])
        .arg("--cache-dir")
        .arg(cache_dir())
        .arg("--summary")
        .arg(dir.join("summary.json"))
        .arg("--final-state")
        .arg(dir.join("final.json"))
        .arg("--thermo")
        .arg(dir.join("thermo.jsonl"))
        .args(args)
        .output()
        .expect("running grainflow-sim");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A box scene of two grains, the second at `second` with velocity `v`.
fn two_grains(dir: &Path, dt: f64, periodic: bool, second: f64, v: f64) -> std::path::PathBuf {
    let p = dir.join("two.toml");
    std::fs::write(
        &p,
        format!(
            "version = 1\nname = \"two\"\ndim = 3\n[time]\ndt = {dt}\nsteps = 100000\n[box]\n\
             lengths = [6.0, 6.0, 6.0]\nperiodic = [{periodic}, {periodic}, {periodic}]\n\
             [[grain]]\nposition = [2.0, 3.0, 3.0]\ndiameter = 1.0\n\
             [[grain]]\nposition = [{second}, 3.0, 3.0]\ndiameter = 1.0\nvelocity = [{v}, 0.0, 0.0]\n"
        ),
    )
    .unwrap();
    p
}

/// The outputs a failed run must leave: the summary with its failure, the
/// final state of both grains (or all), the thermo file.
fn outputs_of_a_failed_run(dir: &Path) -> serde_json::Value {
    let summary = json(&dir.join("summary.json"));
    assert!(summary["failure"].as_str().is_some(), "{summary}");
    let state = json(&dir.join("final.json"));
    assert_eq!(
        state["grains"].as_array().unwrap().len() as u64,
        summary["grains"].as_u64().unwrap()
    );
    assert!(!json_lines(&dir.join("thermo.jsonl")).is_empty());
    summary
}

#[test]
fn two_grains_overlapping_at_a_huge_dt_stop_at_the_first_step() {
    // Half a diameter of overlap at dt = 100 (500 times the default): the
    // first step flings them 843 d apart. Before: 13.5 GB by step 2.
    let dir = scratch("guard-overlap");
    let scene = two_grains(&dir, 100.0, true, 2.5, 0.0);
    let (code, err) = run(&dir, &scene, &["--allow-large-dt"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("blow-up at step 1: grain id")
            && err.contains("more than the skin")
            && err.contains("per step"),
        "{err}"
    );
    let s = outputs_of_a_failed_run(&dir);
    assert!(s["failure"].as_str().unwrap().contains("blow-up at step 1"));
    assert_eq!(s["steps"], 0);
}

#[test]
fn a_grain_leaving_a_closed_box_without_walls_stops_the_run() {
    // A grain drifting at 0.01 toward x = 6 in a box that is not periodic
    // and has no walls: it crosses the face at t = 150 (step 750), and the
    // first neighbour-list build after that reports it.
    let dir = scratch("guard-leave");
    let scene = two_grains(&dir, 0.2, false, 4.5, 0.01);
    let (code, err) = run(&dir, &scene, &[]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("grain id 1 left the box at step")
            && err.contains("outside [0, 6] on a non-periodic axis"),
        "{err}"
    );
    let s = outputs_of_a_failed_run(&dir);
    let steps = s["steps"].as_u64().unwrap();
    assert!((750..100_000).contains(&steps), "{s}");
}

#[test]
fn a_sheared_cell_at_25_times_its_dt_stops_with_the_grain_that_blew_up() {
    // The small test cell at dt = 5 (its contact time allows 0.2): before,
    // such a run exited 0 with a ledger drift of 10⁹.
    let dir = scratch("guard-large-dt");
    let text = std::fs::read_to_string(root().join("tests/scenes/small_shear_3d.toml")).unwrap();
    let scene = dir.join("large-dt.toml");
    std::fs::write(
        &scene,
        text.replace("dt = 0.2", "dt = 5.0")
            .replace("steps = 500", "steps = 100000"),
    )
    .unwrap();
    let (code, err) = run(&dir, &scene, &["--allow-large-dt"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("blow-up at step"), "{err}");
    let s = outputs_of_a_failed_run(&dir);
    assert!(s["steps"].as_u64().unwrap() < 100_000, "{s}");
}

#[test]
fn the_ledger_guard_fails_past_its_limit_and_is_off_at_zero() {
    // The same cell at its own dt drifts by about 1e-6 of its scale: a limit
    // of 1e-12 stops it at the first thermo record past that, with the
    // ledger's terms; --max-drift 0 turns the guard off.
    let dir = scratch("guard-drift");
    let scene = root().join("tests/scenes/small_shear_3d.toml");
    let (code, err) = run(&dir, &scene, &["--max-drift", "1e-12"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("the energy ledger drifted by")
            && err.contains("limit 1e-12")
            && err.contains("against"),
        "{err}"
    );
    outputs_of_a_failed_run(&dir);
    let (code, err) = run(&dir, &scene, &["--max-drift", "0"]);
    assert_eq!(code, Some(0), "{err}");
    let s = json(&dir.join("summary.json"));
    assert!(s.get("failure").is_none(), "{s}");
    let (code, err) = run(&dir, &scene, &["--max-drift=-1"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("at least 0"), "{err}");
}

#[test]
fn an_overlap_of_more_than_a_quarter_diameter_is_a_blow_up() {
    // Two grains set 0.3 d into each other (a state no stable step
    // reaches) fail the overlap guard, with both ids and the fraction;
    // 0.2 d passes it.
    use grainflow_sim::material::DampingConvention;
    use grainflow_sim::math::D3;
    use grainflow_sim::system::{StepError, System, MAX_OVERLAP_FRACTION};
    for (gap, fails) in [(0.7, true), (0.8, false)] {
        let setup = common::open_box::<D3>(
            6.0,
            0.2,
            DampingConvention::Paper,
            0.7,
            vec![
                common::grain(4, 1.0, &[2.0, 3.0, 3.0], &[0.0; 3]),
                common::grain(9, 1.0, &[2.0 + gap, 3.0, 3.0], &[0.0; 3]),
            ],
        );
        let s = System::new(&setup, 1).unwrap();
        match s.check_overlaps() {
            Err(StepError::Overlap { a, b, fraction, .. }) => {
                assert!(fails, "gap {gap}");
                assert_eq!((a.min(b), a.max(b)), (4, 9));
                assert!((fraction - (1.0 - gap)).abs() < 1e-12, "{fraction}");
                assert!(fraction > MAX_OVERLAP_FRACTION);
            }
            Ok(()) => assert!(!fails, "gap {gap}"),
            Err(e) => panic!("{e}"),
        }
    }
}

#[test]
fn a_periodic_box_of_a_trillion_diameters_runs() {
    // Regression (issue 24): a periodic box of 10¹² per side asked the
    // neighbour list for 10³⁶ cells ("capacity overflow" panic, exit 101).
    // The cells now grow to at most max(8 N, 4096); two grains that collide
    // in it meet as in a box of 6 d: the same energies to the last bit.
    let dir = scratch("guard-huge-box");
    let mut energy = Vec::new();
    for l in ["1e12", "6.0"] {
        let scene = dir.join("box.toml");
        std::fs::write(
            &scene,
            format!(
                "version = 1\nname = \"box\"\ndim = 3\n[time]\ndt = 0.2\nsteps = 2000\n[box]\n\
                 lengths = [{l}, {l}, {l}]\nperiodic = [true, true, true]\n\
                 [[grain]]\nposition = [2.0, 3.0, 3.0]\ndiameter = 1.0\nvelocity = [0.01, 0.0, 0.0]\n\
                 [[grain]]\nposition = [3.1, 3.0, 3.0]\ndiameter = 1.0\n"
            ),
        )
        .unwrap();
        let (code, err) = run(&dir, &scene, &[]);
        assert_eq!(code, Some(0), "box {l}: {err}");
        let s = json(&dir.join("summary.json"));
        assert_eq!(s["steps"], 2000);
        assert!(s["energy"]["dissipated"].as_f64().unwrap() > 0.0, "{s}");
        energy.push(s["energy"].clone());
    }
    assert_eq!(energy[0], energy[1]);
}
