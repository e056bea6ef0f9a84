//! Command-line integration tests of `grainflow-sim` (`check` and `run`).
//!
//! Every test runs the real binary. Scenes are written to a fresh directory
//! under `std::env::temp_dir()`; the bad-input scenes live in
//! `tests/fixtures/*.toml`, each starting with one or more
//! `# expect: <substring>` comment lines that must all appear on stderr.
//!

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

const BIN: &str = env!("CARGO_BIN_EXE_grainflow-sim");

/// A fresh scratch directory, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let dir = std::env::temp_dir().join(format!(
            "grainflow-cli-{tag}-{}-{n}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).expect("create temp dir");
        Self(dir)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).expect("write scene");
        p
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs the binary with `args` (no backtrace variable, so that a panic would
/// print its `RUST_BACKTRACE` hint).
fn sim(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .expect("run grainflow-sim")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Asserts a clean failure: non-zero exit that is not a panic (101), a
/// message on stderr, and no panic or backtrace text.
fn assert_clean_failure(o: &Output, what: &str) {
    let err = stderr(o);
    assert!(
        !o.status.success(),
        "{what}: expected failure, got {:?}\nstdout:\n{}\nstderr:\n{err}",
        o.status,
        stdout(o)
    );
    assert_ne!(
        o.status.code(),
        Some(101),
        "{what}: exit 101 is a panic\n{err}"
    );
    assert!(!err.trim().is_empty(), "{what}: no message on stderr");
    assert!(!err.contains("panicked"), "{what}: panic on stderr:\n{err}");
    assert!(
        !err.contains("RUST_BACKTRACE"),
        "{what}: backtrace hint on stderr:\n{err}"
    );
}

/// The number that follows the first occurrence of `key` in `text`.
fn number_after(text: &str, key: &str) -> f64 {
    let i = text
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} not found in:\n{text}"));
    let rest = text[i + key.len()..].trim_start();
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c)))
        .unwrap_or(rest.len());
    rest[..end]
        .parse()
        .unwrap_or_else(|e| panic!("no number after {key:?} ({e}) in:\n{text}"))
}

/// The number just before the first occurrence of `key` in `text`.
fn number_before(text: &str, key: &str) -> f64 {
    let i = text
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} not found in:\n{text}"));
    let head = text[..i].trim_end();
    let start = head
        .rfind(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c)))
        .map_or(0, |k| k + 1);
    head[start..]
        .parse()
        .unwrap_or_else(|e| panic!("no number before {key:?} ({e}) in:\n{text}"))
}

fn num(v: &Value, path: &str) -> f64 {
    let mut cur = v;
    for k in path.split('.') {
        cur = cur
            .get(k)
            .unwrap_or_else(|| panic!("missing field {path} in {v}"));
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("field {path} is not a number: {cur}"))
}

fn read_json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: invalid JSON: {e}", p.display()))
}

/// Checks `energy.drift = (final + dissipated - external_work - initial)/initial`
/// to 1e-12 relative, from the summary's own numbers; returns (initial, drift).
///
/// The numbers are read from the JSON text with Rust's correctly rounded
/// `str::parse` rather than through `serde_json::Value`: without its
/// `float_roundtrip` feature serde_json may parse a float 1 ulp off, which the
/// cancellation in the drift amplifies far beyond 1e-12.
fn assert_drift_consistent(summary: &Path) -> (f64, f64) {
    let text = std::fs::read_to_string(summary).expect("summary file");
    let energy = &text[text.find("\"energy\"").expect("energy field")..];
    let get = |k: &str| number_after(energy, &format!("\"{k}\":"));
    let (initial, fin, dissipated, work, drift) = (
        get("initial"),
        get("final"),
        get("dissipated"),
        get("external_work"),
        get("drift"),
    );
    assert!(initial > 0.0, "initial energy {initial}");
    let recomputed = (fin + dissipated - work - initial) / initial;
    assert!(
        (drift - recomputed).abs() <= 1e-12 * recomputed.abs(),
        "drift {drift} vs recomputed {recomputed}"
    );
    (initial, drift)
}

/// Two unit grains on the x axis approaching at relative speed 0.2 (P = 0,
/// g = 0), default material (E* = 1, rho = 6/pi, e = 0.7, paper damping);
/// also tests/soak.rs's scene (periodic, a million steps). The tests count
/// its lines: no header comment.
const TWO_GRAINS: &str = include_str!("../../tests/scenes/two_grains_3d.toml");

/// A small generated shear cell (3D, 200 free grains).
const CELL: &str = r#"version = 1
name = "small-cell"
dim = 3
[time]
dt = 0.2
steps = 300
[cell]
cross_section = [6.0, 6.0]
grains = 200
[drive]
pressure = 1e-5
bottom_velocity = 1e-4
[output]
thermo_every = 50
"#;

const RHO: f64 = 6.0 / std::f64::consts::PI;

fn fixtures() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    v
}

/// The `# expect:` lines at the top of a fixture.
fn expectations(p: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(p).expect("read fixture");
    text.lines()
        .take_while(|l| l.starts_with('#'))
        .filter_map(|l| l.strip_prefix("# expect:"))
        .map(|e| e.trim().to_string())
        .collect()
}

#[test]
fn bad_input_fixtures_fail_cleanly_naming_file_and_problem() {
    let tmp = TempDir::new("fixtures");
    let cache = tmp.path("cache");
    let all = fixtures();
    assert!(
        all.len() >= 14,
        "expected at least 14 fixtures, found {}",
        all.len()
    );
    for f in &all {
        let name = f.file_name().unwrap().to_str().unwrap();
        let expect = expectations(f);
        assert!(!expect.is_empty(), "{name}: no `# expect:` line");
        for args in [
            vec!["check", s(f)],
            vec!["run", s(f), "--quiet", "--cache-dir", s(&cache)],
        ] {
            let o = sim(&args);
            let what = format!("{name} ({})", args[0]);
            assert_clean_failure(&o, &what);
            let err = stderr(&o);
            assert!(
                err.contains(name),
                "{what}: stderr does not name the file:\n{err}"
            );
            for e in &expect {
                assert!(
                    err.contains(e.as_str()),
                    "{what}: stderr lacks {e:?}:\n{err}"
                );
            }
        }
    }
}

#[test]
fn missing_scene_file_is_a_clean_error() {
    let tmp = TempDir::new("missing");
    let p = tmp.path("does-not-exist.toml");
    let o = sim(&["check", s(&p)]);
    assert_clean_failure(&o, "missing file");
    assert!(stderr(&o).contains("does-not-exist.toml"), "{}", stderr(&o));
}

#[test]
fn check_two_grain_scene_prints_derived_numbers() {
    let tmp = TempDir::new("check-two");
    let p = tmp.write("two.toml", TWO_GRAINS);
    let o = sim(&["check", s(&p)]);
    let out = stdout(&o);
    assert!(o.status.success(), "{:?}\n{out}\n{}", o.status, stderr(&o));
    assert!(out.contains("valid"), "{out}");

    // Paper damping at e = 0.7: effective (clamped) restitution 0.7877.
    let e_eff = number_after(&out, "effective restitution");
    assert!(
        (e_eff - 0.7877).abs() < 5e-4,
        "effective restitution {e_eff}"
    );

    // Hertz collision time t_c = 2.868 (m*^2 / (R* E*^2 v))^(1/5) at the
    // relative speed v = 0.2, m* = m/2 = 1/2, R* = 1/4, E* = 1.
    let tc = number_after(&out, "contact time");
    let (mstar, rstar, v) = (0.5f64, 0.25, 0.2);
    let tc_hertz = 2.868 * (mstar * mstar / (rstar * v)).powf(0.2);
    assert!(
        (tc - tc_hertz).abs() < 1e-3 * tc_hertz,
        "contact time {tc} vs Hertz {tc_hertz}"
    );

    let spc = number_before(&out, "steps per contact");
    assert!(
        (spc - tc / 0.05).abs() < 0.1,
        "steps per contact {spc} vs {}",
        tc / 0.05
    );
    let limit = number_after(&out, "limit dt <=");
    assert!((limit - tc / 10.0).abs() < 1e-4, "dt limit {limit}");

    let mib = number_after(&out, "memory about");
    assert!(mib >= 0.0 && out.contains("MiB"), "{out}");
    // No plates, no pressure: no inertial number.
    assert!(!out.contains("inertial number"), "{out}");
}

#[test]
fn check_cell_scene_prints_derived_numbers() {
    let tmp = TempDir::new("check-cell");
    let p = tmp.write("cell.toml", CELL);
    let o = sim(&["check", s(&p)]);
    let out = stdout(&o);
    assert!(o.status.success(), "{:?}\n{out}\n{}", o.status, stderr(&o));

    let e_eff = number_after(&out, "effective restitution");
    assert!(
        (e_eff - 0.7877).abs() < 5e-4,
        "effective restitution {e_eff}"
    );

    // Contact time of the Hertz spring linearised at the force P d^2 (d = 1):
    // delta = (F / (4/3 E* sqrt(R*)))^(2/3), k = 2 E* sqrt(R* delta), t_c = pi sqrt(m*/k).
    let (pressure, u) = (1e-5, 1e-4);
    let (rstar, mstar) = (0.25f64, 0.5 * RHO * std::f64::consts::PI / 6.0);
    let delta = (pressure / (4.0 / 3.0 * rstar.sqrt())).powf(2.0 / 3.0);
    let k = 2.0 * (rstar * delta).sqrt();
    let tc_expected = std::f64::consts::PI * (mstar / k).sqrt();
    let tc = number_after(&out, "contact time");
    assert!(
        (tc - tc_expected).abs() < 1e-3 * tc_expected,
        "contact time {tc} vs {tc_expected}"
    );
    let spc = number_before(&out, "steps per contact");
    assert!((spc - tc / 0.2).abs() < 0.1, "steps per contact {spc}");

    // Expected inertial number I = U/H d sqrt(rho/P), H = N (pi/6) d^3 / (phi Lx Lz).
    // The packing fraction of a sheared dense packing lies between loose
    // (~0.55) and random close packing (~0.64); with phi = 0.6 as the nominal
    // value, H (and I) is then within +-10 %; a factor 1.15 covers it.
    let i_printed = number_after(&out, "sqrt(rho/P) =");
    let h = 200.0 * std::f64::consts::PI / 6.0 / (0.6 * 36.0);
    let i_analytic = u / h * (RHO / pressure).sqrt();
    assert!(i_printed > 0.0, "{out}");
    let ratio = i_printed / i_analytic;
    assert!(
        (1.0 / 1.15..1.15).contains(&ratio),
        "I = {i_printed} vs analytic {i_analytic}"
    );

    let mib = number_after(&out, "memory about");
    assert!(mib > 0.0 && out.contains("MiB"), "{out}");
    let grains = number_before(&out, "grains,");
    assert!(grains >= 200.0, "estimated grains {grains}");
}

#[test]
fn check_refuses_large_dt_unless_allowed() {
    let tmp = TempDir::new("large-dt");
    let p = tmp.write("cell.toml", &CELL.replace("dt = 0.2", "dt = 5.0"));
    let good = tmp.write("good.toml", CELL);
    let tc = number_after(&stdout(&sim(&["check", s(&good)])), "contact time");

    let o = sim(&["check", s(&p)]);
    assert_clean_failure(&o, "check dt = 5");
    let err = stderr(&o);
    assert!(
        err.contains("cell.toml") && err.contains("time.dt"),
        "{err}"
    );
    assert!(err.contains("--allow-large-dt"), "{err}");
    let suggested = number_after(&err, "use dt <=");
    assert!(
        (suggested - tc / 10.0).abs() < 1e-3,
        "suggested dt {suggested}, t_c {tc}"
    );

    // `run` has the same guard (refused before any packing is generated).
    let cache = tmp.path("cache");
    let o = sim(&["run", s(&p), "--quiet", "--cache-dir", s(&cache)]);
    assert_clean_failure(&o, "run dt = 5");
    assert!(stderr(&o).contains("--allow-large-dt"), "{}", stderr(&o));
    assert!(
        !cache.exists(),
        "the packing was generated before the dt guard"
    );

    let o = sim(&["check", s(&p), "--allow-large-dt"]);
    let out = stdout(&o);
    assert!(o.status.success(), "{:?}\n{out}\n{}", o.status, stderr(&o));
    let spc = number_before(&out, "steps per contact");
    assert!((spc - tc / 5.0).abs() < 0.1, "steps per contact {spc}");
}

#[test]
fn run_two_grains_writes_thermo_summary_and_final_state() {
    let tmp = TempDir::new("run-two");
    let p = tmp.write("two.toml", TWO_GRAINS);
    let (thermo, summary, fin) = (
        tmp.path("thermo.jsonl"),
        tmp.path("summary.json"),
        tmp.path("final.json"),
    );
    let steps = 400u64;
    let o = sim(&[
        "run",
        s(&p),
        "--steps",
        &steps.to_string(),
        "--threads",
        "1",
        "--thermo",
        s(&thermo),
        "--summary",
        s(&summary),
        "--final-state",
        s(&fin),
    ]);
    assert!(o.status.success(), "{:?}\n{}", o.status, stderr(&o));
    assert!(!stderr(&o).contains("panicked"));

    // Thermo: JSON lines, strictly increasing step, from 0 to the last step.
    let text = std::fs::read_to_string(&thermo).expect("thermo file");
    let records: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("bad thermo line {l:?}: {e}")))
        .collect();
    assert!(records.len() >= 3, "{} thermo records", records.len());
    let st: Vec<u64> = records
        .iter()
        .map(|r| r["step"].as_u64().expect("step"))
        .collect();
    assert!(
        st.windows(2).all(|w| w[0] < w[1]),
        "steps not increasing: {st:?}"
    );
    assert_eq!(st[0], 0);
    assert_eq!(*st.last().unwrap(), steps);

    // Summary: all fields; drift recomputed from its own numbers.
    let sm = read_json(&summary);
    assert_eq!(sm["steps"].as_u64(), Some(steps), "{sm}");
    assert!(
        (num(&sm, "time") - steps as f64 * 0.05).abs() < 1e-9,
        "{sm}"
    );
    assert!(num(&sm, "wall_seconds") >= 0.0);
    assert_eq!(sm["threads"].as_u64(), Some(1), "{sm}");
    assert!(num(&sm, "grain_steps_per_second") > 0.0);
    let (initial, drift) = assert_drift_consistent(&summary);
    let dissipated = num(&sm, "energy.dissipated");
    assert!(num(&sm, "energy.final").is_finite() && num(&sm, "energy.external_work") == 0.0);
    // Initial kinetic energy: 2 * 1/2 m v^2 with m = rho pi/6 = 1, v = 0.1.
    assert!((initial - 0.01).abs() < 1e-12, "initial energy {initial}");
    assert!(drift.abs() < 1e-3, "energy drift {drift}");
    assert!(dissipated > 0.0, "the collision dissipates: {sm}");
    // The summary is also printed on stdout.
    let printed: Value = serde_json::from_str(&stdout(&o)).expect("summary on stdout");
    assert_eq!(printed, sm);

    // Final state: both grains, all fields.
    let fs = read_json(&fin);
    let grains = fs["grains"].as_array().expect("grains array");
    assert_eq!(grains.len(), 2, "{fs}");
    let ids: Vec<u64> = grains
        .iter()
        .map(|g| g["id"].as_u64().expect("id"))
        .collect();
    assert_eq!(ids, [0, 1]);
    for g in grains {
        assert_eq!(g["kind"].as_str(), Some("free"), "{g}");
        assert_eq!(g["diameter"].as_f64(), Some(1.0), "{g}");
        for k in ["position", "velocity", "angular_velocity"] {
            let a = g[k]
                .as_array()
                .unwrap_or_else(|| panic!("{k} missing in {g}"));
            assert_eq!(a.len(), 3, "{k} in {g}");
            assert!(
                a.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)),
                "{g}"
            );
        }
    }
    // After the head-on collision the grains separate with speed e_eff * 0.1.
    let e_eff = number_after(&stdout(&sim(&["check", s(&p)])), "effective restitution");
    let v0 = grains[0]["velocity"][0].as_f64().unwrap();
    let v1 = grains[1]["velocity"][0].as_f64().unwrap();
    assert!(v0 < 0.0 && v1 > 0.0, "grains did not bounce: {v0}, {v1}");
    let e_sim = (v1 - v0) / 0.2;
    assert!(
        (e_sim - e_eff).abs() < 3e-3,
        "simulated restitution {e_sim} vs {e_eff}"
    );
}

#[test]
fn run_small_cell_reports_plate_friction_and_packing_fraction() {
    let tmp = TempDir::new("run-cell");
    let p = tmp.write("cell.toml", CELL);
    let cache = tmp.path("cache");
    let summary = tmp.path("summary.json");
    let o = sim(&[
        "run",
        s(&p),
        "--steps",
        "300",
        "--quiet",
        "--cache-dir",
        s(&cache),
        "--summary",
        s(&summary),
    ]);
    assert!(o.status.success(), "{:?}\n{}", o.status, stderr(&o));
    let sm = read_json(&summary);
    assert_eq!(sm["steps"].as_u64(), Some(300));
    let mu = num(&sm, "mu_plate");
    let phi = num(&sm, "phi_bulk");
    assert!(mu.is_finite(), "mu_plate {mu}");
    assert!((0.4..0.75).contains(&phi), "phi_bulk {phi}");
    assert_drift_consistent(&summary);
    // The packing went to the given cache directory.
    let cached = std::fs::read_dir(&cache).map(|d| d.count()).unwrap_or(0);
    assert!(cached > 0, "no packing cached in {}", cache.display());
}

/// Two unit grains overlapping by 0.9 in a periodic box with dt = 50 (far
/// above the contact time): the energy grows without bound until it overflows.
const BLOW_UP: &str = r#"version = 1
name = "blow-up"
dim = 3
[time]
dt = 50.0
steps = 500
[box]
lengths = [6.0, 6.0, 6.0]
periodic = [true, true, true]
[[grain]]
position = [2.0, 3.0, 3.0]
diameter = 1.0
[[grain]]
position = [2.1, 3.0, 3.0]
diameter = 1.0
[output]
thermo_every = 1
"#;

#[test]
fn a_blow_up_stops_the_run_naming_step_and_grain_with_its_summary() {
    let tmp = TempDir::new("nan");
    let p = tmp.write("blowup.toml", BLOW_UP);
    let (thermo, summary) = (tmp.path("thermo.jsonl"), tmp.path("summary.json"));
    let o = sim(&[
        "run",
        s(&p),
        "--allow-large-dt",
        "--quiet",
        "--thermo",
        s(&thermo),
        "--summary",
        s(&summary),
    ]);
    assert_clean_failure(&o, "blow-up run");
    let err = stderr(&o);
    // The blow-up guard stops it before anything is non-finite: grain 0
    // (or 1) moved farther than the skin in the first step.
    assert!(
        err.contains("blowup.toml")
            && err.contains("blow-up at step")
            && err.contains("more than the skin"),
        "{err}"
    );
    let step = number_after(&err, "blow-up at step");
    assert!(
        (1.0..=500.0).contains(&step) && step.fract() == 0.0,
        "step {step}: {err}"
    );
    let grain = number_after(&err, "grain id");
    assert!(grain == 0.0 || grain == 1.0, "grain id {grain}: {err}");
    // The summary of a failed run says why; the thermo records stop before
    // the failure.
    let sum: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert!(
        sum["failure"].as_str().unwrap().contains("blow-up"),
        "{sum}"
    );
    let text = std::fs::read_to_string(&thermo).expect("thermo file");
    let last: Value = serde_json::from_str(text.lines().last().expect("thermo lines")).unwrap();
    assert!((last["step"].as_u64().unwrap() as f64) < step, "{last}");
}

// ---------------------------------------------------------------------------
// Behaviour that does not (yet) meet the issue's specification.

#[test]
fn grain_errors_name_the_line() {
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/negative_diameter.toml");
    let o = sim(&["check", s(&f)]);
    let err = stderr(&o);
    assert!(
        !err.contains("negative_diameter.toml:0:"),
        "line 0 reported:\n{err}"
    );
    // The negative diameter is on line 14 of the fixture.
    assert!(err.contains(":14:"), "{err}");
}

#[test]
fn errors_are_not_repeated() {
    let tmp = TempDir::new("repeat");
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/same_position.toml");
    let missing = tmp.path("missing.toml");
    for (p, needle) in [
        (f.as_path(), "at the same position"),
        (missing.as_path(), "No such file"),
    ] {
        let err = stderr(&sim(&["check", s(p)]));
        assert_eq!(err.matches(needle).count(), 1, "repeated message:\n{err}");
    }
}

#[test]
fn check_does_not_call_an_invalid_scene_valid() {
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/same_position.toml");
    let o = sim(&["check", s(&f)]);
    assert!(!o.status.success());
    assert!(!stdout(&o).contains("valid"), "{}", stdout(&o));
}

#[test]
fn setup_errors_name_key_and_line() {
    let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/wall_on_periodic_axis.toml");
    let err = stderr(&sim(&["check", s(&f)]));
    assert!(err.contains("box.walls") && err.contains(":11:"), "{err}");
}

#[test]
fn header_comment_keeps_the_line() {
    let tmp = TempDir::new("header");
    let text = TWO_GRAINS.replace("[time]", "[material] # glass\nrestitution = 1.5\n[time]");
    let p = tmp.write("hdr.toml", &text);
    let err = stderr(&sim(&["check", s(&p)]));
    assert!(
        err.contains("hdr.toml:5: key `material.restitution`"),
        "{err}"
    );
}

#[test]
fn overflowing_initial_velocity_names_a_real_grain() {
    let tmp = TempDir::new("overflow");
    let text = TWO_GRAINS.replace("velocity = [0.1, 0.0, 0.0]", "velocity = [1e300, 0.0, 0.0]");
    let p = tmp.write("overflow.toml", &text);
    let o = sim(&["run", s(&p), "--allow-large-dt", "--quiet"]);
    assert_clean_failure(&o, "overflow");
    let err = stderr(&o);
    assert!(!err.contains("4294967295"), "sentinel grain id:\n{err}");
    // Refused before the run, naming the grain entry and its key.
    assert!(
        err.contains("overflow.toml:12: key `grain[0].velocity`"),
        "{err}"
    );
}

#[test]
fn cached_packing_reproduces_the_fresh_run() {
    let tmp = TempDir::new("cache-repro");
    let p = tmp.write("cell.toml", CELL);
    let cache = tmp.path("cache");
    let mut states = Vec::new();
    for n in 0..2 {
        let out = tmp.path(&format!("state{n}.json"));
        let o = sim(&[
            "run",
            s(&p),
            "--steps",
            "0",
            "--quiet",
            "--cache-dir",
            s(&cache),
            "--final-state",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        states.push(std::fs::read_to_string(&out).expect("final state"));
    }
    assert!(states[0] == states[1], "fresh and cached packings differ");
}

/// `[contact]` selects the law by name: writing today's sub-models out
/// (`hertz`, `tsuji`, `mindlin`) runs the same law bit for bit as leaving the
/// table out, and `tangential = "none"` is the frictionless law of
/// `material.friction = 0`.
#[test]
fn contact_table_names_the_law_and_defaults_to_todays() {
    let tmp = TempDir::new("contact-table");
    let cache = tmp.path("cache");
    let run = |name: &str, text: &str| -> String {
        let p = tmp.write(&format!("{name}.toml"), text);
        let out = tmp.path(&format!("{name}.json"));
        let o = sim(&[
            "run",
            s(&p),
            "--steps",
            "60",
            "--threads",
            "1",
            "--quiet",
            "--cache-dir",
            s(&cache),
            "--final-state",
            s(&out),
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        std::fs::read_to_string(&out).expect("final state")
    };
    let named = "[contact]\nnormal = \"hertz\"\ndamping = \"tsuji\"\ntangential = \"mindlin\"\n";
    let plain = run("plain", CELL);
    assert!(plain == run("named", &format!("{CELL}{named}")));
    let frictionless = format!("{CELL}[material]\nfriction = 0.0\n");
    let f0 = run("frictionless", &frictionless);
    assert!(f0 != plain, "friction = 0 changed nothing");
    assert!(
        f0 == run(
            "none",
            &format!("{frictionless}[contact]\ntangential = \"none\"\n")
        )
    );
}

/// Two grains for as long as anyone waits (stopped by a signal).
fn endless_two_grains() -> String {
    // Periodic: in the closed box without walls the grains, once bounced
    // apart, would leave it (which stops a run).
    TWO_GRAINS
        .replace("steps = 400", "steps = 1000000000")
        .replace("thermo_every = 50", "thermo_every = 200")
        .replace(
            "periodic = [false, false, false]",
            "periodic = [true, true, true]",
        )
}

/// Waits for `child` to exit, at most `secs` seconds (then kills it and panics).
fn wait_at_most(
    child: &mut std::process::Child,
    secs: u64,
    what: &str,
) -> std::process::ExitStatus {
    for _ in 0..secs * 100 {
        if let Some(st) = child.try_wait().expect("try_wait") {
            return st;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();
    panic!("{what}: still running after {secs} s");
}

// Regression: without --publish a SIGINT/SIGTERM killed the run with its
// thermo buffer unflushed (half a JSON line) and no summary.
#[test]
fn interrupted_run_without_publish_closes_every_output() {
    for signal in ["TERM", "INT"] {
        let tmp = TempDir::new("interrupt");
        let p = tmp.write("long.toml", &endless_two_grains());
        let (thermo, summary, fin) = (
            tmp.path("thermo.jsonl"),
            tmp.path("summary.json"),
            tmp.path("final.json"),
        );
        let mut child = Command::new(BIN)
            .args([
                "run",
                s(&p),
                "--quiet",
                "--threads",
                "1",
                "--thermo",
                s(&thermo),
                "--summary",
                s(&summary),
                "--final-state",
                s(&fin),
            ])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn grainflow-sim");
        // Running: the thermo buffer has reached the file at least once.
        let mut polls = 0;
        while std::fs::metadata(&thermo).map_or(0, |m| m.len()) == 0 {
            assert!(
                child.try_wait().expect("try_wait").is_none(),
                "the run ended by itself"
            );
            polls += 1;
            assert!(polls < 6000, "no thermo output after 60 s");
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let sig = match signal {
            "INT" => rustix::process::Signal::INT,
            "TERM" => rustix::process::Signal::TERM,
            other => panic!("signal {other} is not sent here"),
        };
        let k = rustix::process::kill_process(rustix::process::Pid::from_child(&child), sig);
        assert!(k.is_ok(), "kill -{signal} failed: {k:?}");
        let status = wait_at_most(&mut child, 60, &format!("SIG{signal}"));
        let out = child.wait_with_output().expect("collect output");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            status.code(),
            Some(130),
            "SIG{signal}: expected exit 130 (interrupted), got {status:?}\n{err}"
        );
        let text = std::fs::read_to_string(&thermo).expect("thermo file");
        assert!(text.ends_with('\n'), "SIG{signal}: thermo file torn");
        let records: Vec<Value> = text
            .lines()
            .map(|l| {
                serde_json::from_str(l)
                    .unwrap_or_else(|e| panic!("SIG{signal}: torn thermo line {l:?}: {e}"))
            })
            .collect();
        let sm = read_json(&summary);
        assert_eq!(sm["stopped_early"], true, "SIG{signal}: {sm}");
        let steps = num(&sm, "steps");
        assert!(steps > 0.0 && steps < 1e9, "SIG{signal}: steps {steps}");
        // The last thermo record is the step the run stopped at.
        assert_eq!(
            num(records.last().expect("thermo records"), "step"),
            steps,
            "SIG{signal}"
        );
        assert_eq!(
            serde_json::from_str::<Value>(&stdout(&out)).expect("summary on stdout"),
            sm
        );
        let grains = read_json(&fin);
        assert_eq!(grains["grains"].as_array().map(Vec::len), Some(2));
        assert!(err.contains("interrupted at step"), "{err}");
    }
}

// Regression: `--wait-subscribers 1e30` panicked in Duration::from_secs_f64.
#[test]
fn overflowing_publish_durations_are_command_line_errors() {
    let tmp = TempDir::new("durations");
    let p = tmp.write("two.toml", TWO_GRAINS);
    for option in ["--wait-subscribers", "--send-timeout"] {
        for value in ["1e30", "inf", "-1"] {
            let what = format!("{option}={value}");
            let o = sim(&["run", s(&p), "--quiet", "--publish", &what]);
            assert_clean_failure(&o, &what);
            assert!(stderr(&o).contains(option), "{what}: {}", stderr(&o));
        }
    }
}

/// A pipe whose reader is already closed: every write to it fails with EPIPE.
fn closed_pipe() -> std::io::PipeWriter {
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader);
    writer
}

// Regression: `grainflow-sim check SCENE | head -1` panicked ("failed
// printing to stdout: Broken pipe") with a backtrace hint.
#[test]
fn closed_stdout_ends_check_and_run_quietly() {
    let tmp = TempDir::new("epipe");
    let p = tmp.write("two.toml", TWO_GRAINS);
    let summary = tmp.path("summary.json");
    for args in [
        vec!["check", s(&p)],
        vec!["run", s(&p), "--quiet", "--summary", s(&summary)],
    ] {
        let o = Command::new(BIN)
            .args(&args)
            .env_remove("RUST_BACKTRACE")
            .env_remove("RUST_LIB_BACKTRACE")
            .stdout(closed_pipe())
            .output()
            .expect("run grainflow-sim");
        let err = stderr(&o);
        assert!(o.status.success(), "{args:?}: {:?}\n{err}", o.status);
        assert!(
            !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
            "{args:?}: {err}"
        );
    }
    // The run's own files do not depend on anyone reading stdout.
    assert_eq!(read_json(&summary)["steps"], 400);
}

// ---- checkpoint and restart ------------------------------------------------

/// Grains falling onto a floor wall in a box periodic along x and z
/// (wall contact histories, gravity at an angle).
const WALLED: &str = include_str!("../../tests/scenes/walled_3d.toml");

/// The scenes the continuation test runs: a sheared 3D cell with plates,
/// servo and gravity at an angle, the same in 2D, and the walled box.
fn continuation_scenes() -> Vec<(&'static str, String, u64)> {
    let sheared = CELL.replace("steps = 300", "steps = 3000").replace(
        "[drive]",
        "[drive]\ngravity = 1e-6\ngravity_angle_deg = 30.0",
    );
    let flat = sheared
        .replace("dim = 3", "dim = 2")
        .replace("cross_section = [6.0, 6.0]", "cross_section = [12.0]")
        .replace("grains = 200", "grains = 150");
    vec![
        ("cell-3d", sheared, 3000),
        ("cell-2d", flat, 3000),
        ("walled", WALLED.to_string(), 3000),
    ]
}

#[test]
fn a_resumed_run_continues_bitwise_on_any_thread_count() {
    let t = TempDir::new("resume");
    for (name, text, steps) in continuation_scenes() {
        let scene = t.write(&format!("{name}.toml"), &text);
        let out = |tag: &str, file: &str| t.path(&format!("{name}-{tag}-{file}"));
        // Uninterrupted, one thread.
        let o = sim(&[
            "run",
            s(&scene),
            "--threads",
            "1",
            "--quiet",
            "--thermo",
            s(&out("full", "thermo.jsonl")),
            "--final-state",
            s(&out("full", "final.json")),
            "--summary",
            s(&out("full", "summary.json")),
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        // With checkpoints every 700 steps (the newest two kept: 2100 and
        // 2800), two threads.
        let ck = out("ck", "dir");
        let o = sim(&[
            "run",
            s(&scene),
            "--threads",
            "2",
            "--quiet",
            "--thermo",
            s(&out("ck", "thermo.jsonl")),
            "--checkpoint-every",
            "700",
            "--checkpoint-dir",
            s(&ck),
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let mut kept: Vec<String> = std::fs::read_dir(&ck)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        kept.sort();
        assert_eq!(
            kept,
            [
                "checkpoint-000000002100.gfck",
                "checkpoint-000000002800.gfck"
            ],
            "{name}"
        );
        assert_eq!(
            std::fs::read(out("ck", "thermo.jsonl")).unwrap(),
            std::fs::read(out("full", "thermo.jsonl")).unwrap(),
            "{name}: checkpoints change nothing"
        );
        // Resumed from step 2100 on 1, 2 and 3 threads into the thermo file
        // of the checkpointed run (its records after 2100 are redone).
        for threads in ["1", "2", "3"] {
            let thermo = out(threads, "thermo.jsonl");
            std::fs::copy(out("ck", "thermo.jsonl"), &thermo).unwrap();
            let o = sim(&[
                "resume",
                s(&ck.join("checkpoint-000000002100.gfck")),
                "--threads",
                threads,
                "--quiet",
                "--thermo",
                s(&thermo),
                "--final-state",
                s(&out(threads, "final.json")),
                "--summary",
                s(&out(threads, "summary.json")),
            ]);
            assert!(o.status.success(), "{name} resume: {}", stderr(&o));
            assert_eq!(
                std::fs::read(&thermo).unwrap(),
                std::fs::read(out("full", "thermo.jsonl")).unwrap(),
                "{name}, {threads} threads: thermo records"
            );
            assert_eq!(
                std::fs::read(out(threads, "final.json")).unwrap(),
                std::fs::read(out("full", "final.json")).unwrap(),
                "{name}, {threads} threads: final state"
            );
            // The summary is the uninterrupted run's but for the timings
            // and the thread count.
            let (mut a, mut b) = (
                read_json(&out("full", "summary.json")),
                read_json(&out(threads, "summary.json")),
            );
            for v in [&mut a, &mut b] {
                let o = v.as_object_mut().unwrap();
                for k in ["wall_seconds", "grain_steps_per_second", "threads"] {
                    o.remove(k);
                }
            }
            assert_eq!(a, b, "{name}, {threads} threads: summary");
            assert_eq!(num(&b, "steps"), steps as f64);
        }
        // A longer run than the checkpointed one's: --steps is the end,
        // counted from the start.
        let o = sim(&[
            "resume",
            s(&ck.join("checkpoint-000000002800.gfck")),
            "--quiet",
            "--steps",
            "3500",
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert_eq!(
            num(&serde_json::from_str(&stdout(&o)).unwrap(), "steps"),
            3500.0
        );
        // An end before the checkpoint: refused, naming the file.
        let o = sim(&[
            "resume",
            s(&ck.join("checkpoint-000000002100.gfck")),
            "--steps",
            "1000",
        ]);
        assert_clean_failure(&o, "resume before the checkpoint");
        assert!(stderr(&o).contains("past the run's end"), "{}", stderr(&o));
    }
}

#[test]
fn damaged_checkpoints_are_refused_naming_the_file() {
    let t = TempDir::new("resume-bad");
    let scene = t.write("walled.toml", WALLED);
    let ck = t.path("ck");
    let o = sim(&[
        "run",
        s(&scene),
        "--quiet",
        "--steps",
        "300",
        "--checkpoint-every",
        "200",
        "--checkpoint-dir",
        s(&ck),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let good = std::fs::read(ck.join("checkpoint-000000000200.gfck")).unwrap();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty", Vec::new(), "not a grainflow checkpoint"),
        (
            "scene",
            WALLED.as_bytes().to_vec(),
            "not a grainflow checkpoint",
        ),
        (
            "truncated",
            good[..good.len() / 2].to_vec(),
            "damaged or truncated",
        ),
        (
            "flipped",
            {
                let mut b = good.clone();
                b[good.len() / 3] ^= 1;
                b
            },
            "damaged or truncated",
        ),
    ];
    for (tag, bytes, expect) in cases {
        let p = t.write(&format!("{tag}.gfck"), "");
        std::fs::write(&p, bytes).unwrap();
        let o = sim(&["resume", s(&p)]);
        assert_clean_failure(&o, tag);
        let e = stderr(&o);
        assert!(e.contains(s(&p)) && e.contains(expect), "{tag}: {e}");
    }
    let o = sim(&["resume", s(&t.path("missing.gfck"))]);
    assert_clean_failure(&o, "missing");
    assert!(stderr(&o).contains("missing.gfck"), "{}", stderr(&o));
}

#[test]
fn scenes_too_large_for_the_machine_are_refused_before_they_run() {
    let t = TempDir::new("limits");
    // 1e7 grains: about 11 GiB, more than a --max-memory of 1 GiB.
    let big = t.write(
        "big.toml",
        &CELL.replace("grains = 200", "grains = 10000000"),
    );
    // A 1e12 x 1e12 cross-section: more grains than 32-bit ids can name,
    // whatever the machine.
    let wide = t.write(
        "wide.toml",
        &CELL.replace("cross_section = [6.0, 6.0]", "cross_section = [1e12, 1e12]"),
    );
    for cmd in ["check", "run"] {
        let o = sim(&[cmd, s(&big), "--max-memory", "1"]);
        assert_clean_failure(&o, "big");
        let e = stderr(&o);
        assert!(
            e.contains("big.toml") && e.contains("GiB, more than --max-memory (1.0 GiB)"),
            "{e}"
        );
        let o = sim(&[cmd, s(&wide)]);
        assert_clean_failure(&o, "wide");
        let e = stderr(&o);
        assert!(
            e.contains("wide.toml") && e.contains("grains, more than the 4294967295"),
            "{e}"
        );
    }
    // Found by tests/fuzz.rs: a cross-section of 1e-300 made the packing's
    // grid overflow (a capacity-overflow panic); now refused by name.
    let thin = t.write(
        "thin.toml",
        &CELL.replace(
            "cross_section = [6.0, 6.0]",
            "cross_section = [1e-300, 6.0]",
        ),
    );
    let o = sim(&["run", s(&thin), "--quiet"]);
    assert_clean_failure(&o, "thin");
    assert!(
        stderr(&o).contains("cell.cross_section[0] = 1e-300 is below twice the largest diameter"),
        "{}",
        stderr(&o)
    );
    // The small cell passes the same limit.
    let small = t.write("small.toml", CELL);
    let o = sim(&["check", s(&small), "--max-memory", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = sim(&["check", s(&small), "--max-memory", "0"]);
    assert_clean_failure(&o, "zero limit");
    // 300 grains heaped in one place: every pair is listed (44 850), which
    // the estimate (8 a grain) does not foresee; under a --max-memory of
    // 0.002 GiB (13 421 pairs at 160 bytes) the neighbour list refuses to
    // grow past it, naming its budget, instead of the allocation aborting.
    let mut heap = String::from(
        "version = 1\nname = \"heap\"\ndim = 3\n[time]\ndt = 0.05\nsteps = 10\n[box]\nlengths = [6.0, 6.0, 6.0]\nperiodic = [false, false, false]\n",
    );
    for k in 0..300 {
        let x = 2.5 + 0.001 * (k % 10) as f64;
        let y = 2.5 + 0.001 * (k / 10 % 10) as f64;
        let z = 2.5 + 0.001 * (k / 100) as f64;
        heap += &format!("[[grain]]\nposition = [{x}, {y}, {z}]\ndiameter = 1.0\n");
    }
    let heap = t.write("heap.toml", &heap);
    let o = sim(&["run", s(&heap), "--quiet", "--max-memory", "0.002"]);
    assert_clean_failure(&o, "heap");
    let e = stderr(&o);
    assert!(
        e.contains("heap.toml")
            && e.contains("the neighbour list needs more than 13421 pairs")
            && e.contains("--max-memory"),
        "{e}"
    );
}

/// `check --dt-study`: one row per time step over the same simulated time
/// (steps ∝ 1/dt), the ledger's drift second order in dt (velocity Verlet:
/// the ratio of drifts at dt 0.4 and 0.2 is about 4; accepted 2.5–6.5), and
/// a bad value or the study's options without `--dt-study` refused cleanly.
#[test]
fn check_dt_study_prints_cost_against_drift() {
    let tmp = TempDir::new("dt-study");
    let p = tmp.write("cell.toml", CELL);
    let cache = tmp.path("cache");
    let o = sim(&[
        "check",
        s(&p),
        "--dt-study",
        "--dt-values",
        "0.4,0.1,0.2",
        "--study-time",
        "200",
        "--threads",
        "1",
        "--cache-dir",
        s(&cache),
    ]);
    let out = stdout(&o);
    assert!(o.status.success(), "{:?}\n{out}\n{}", o.status, stderr(&o));
    let rows: Vec<Vec<String>> = out
        .lines()
        .filter(|l| l.starts_with("| 0."))
        .map(|l| l.split('|').map(|c| c.trim().to_string()).collect())
        .collect();
    assert_eq!(rows.len(), 3, "{out}");
    let col = |r: &Vec<String>, k: usize| -> f64 { r[k].parse().unwrap_or(f64::NAN) };
    let dts: Vec<f64> = rows.iter().map(|r| col(r, 1)).collect();
    assert_eq!(dts, [0.1, 0.2, 0.4], "{out}");
    let steps: Vec<f64> = rows.iter().map(|r| col(r, 3)).collect();
    for k in 0..3 {
        assert!(
            (steps[k] * dts[k] - steps[0] * dts[0]).abs() <= dts[k] + 1e-9,
            "same simulated time: {out}"
        );
        assert!(col(&rows[k], 5) > 0.0, "wall time per unit time: {out}");
        assert_eq!(rows[k][7], "yes", "{out}");
    }
    let drift: Vec<f64> = rows.iter().map(|r| col(r, 6)).collect();
    let ratio = drift[2] / drift[1];
    assert!((2.5..6.5).contains(&ratio), "drift ratio {ratio}: {out}");
    assert!(out.contains("largest stable dt of the study: 0.4"), "{out}");

    let o = sim(&["check", s(&p), "--dt-study", "--dt-values", "0.2,0"]);
    assert_clean_failure(&o, "a zero dt");
    assert!(stderr(&o).contains("--dt-values"), "{}", stderr(&o));
    let o = sim(&["check", s(&p), "--dt-values", "0.2"]);
    assert_clean_failure(&o, "--dt-values without --dt-study");
    assert!(stderr(&o).contains("--dt-study"), "{}", stderr(&o));
}
