//! End-to-end tests of `grainflow sweep`, real processes: bad sweep files
//! refused before anything starts (file, line, key), the tiny sweep of
//! three short runs (every run's outputs, the run lines, the fit across
//! runs), `--resume` after a killed and after an interrupted sweep (the
//! completed run untouched, the incomplete one moved aside and redone), a
//! run that fails while the others finish, and the launch files' reference
//! keys.

mod common;

use common::procs::*;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

const T: Duration = Duration::from_secs(300);

/// Runs `grainflow sweep` to its end: (exit code, stderr).
fn sweep(file: &Path, dir: &Path, extra: &[&str]) -> (i32, String) {
    let err = dir.with_extension("stderr");
    let mut child = grainflow()
        .arg("sweep")
        .arg(file)
        .arg("--dir")
        .arg(dir)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let code = wait(&mut child, "grainflow sweep", T);
    (code, text(&err))
}

/// The 1-based line of the first line of `text` containing `needle`
/// (computed from the file, independently of the launcher).
fn line_with(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("{needle:?} not in the file"))
        + 1
}

/// A sweep file in `dir` over the small test scene, `[simulator]` defaults
/// for short runs, and the given `[[run]]` tables.
fn sweep_file(dir: &Path, name: &str, runs: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!(
            "version = 1\nname = {name:?}\n[simulator]\nthreads = 1\nframes_every = 10\nsteps = 3000\n[analyzer]\nstart = \"step:500\"\n{runs}"
        ),
    )
    .unwrap();
    p
}

fn scene() -> String {
    format!("{:?}", small_scene().display().to_string())
}

#[test]
fn bad_sweep_files_are_refused_naming_file_line_and_key() {
    let scratch = scratch("sweep-bad");
    let s = scene();
    // (case, [[run]] tables, extra [analyzer] keys, text on the offending
    // line, the message)
    let cases: Vec<(&str, String, &str, &str, &str)> = vec![
        (
            "unknown-key",
            format!("[[run]]\nname = \"a\"\nscene = {s}\nsetp = {{ \"time.steps\" = 10 }}\n"),
            "",
            "setp",
            "unknown field `setp`",
        ),
        (
            "missing-scene",
            "[[run]]\nname = \"a\"\nscene = \"no-such-scene.toml\"\n".to_string(),
            "",
            "no-such-scene",
            "run \"a\": scene: cannot read the scene",
        ),
        (
            "bad-set-key",
            format!("[[run]]\nname = \"a\"\nscene = {s}\nset = {{ \"drive.presure\" = 1e-6 }}\n"),
            "",
            "presure",
            "has no key drive.presure",
        ),
        (
            "bad-set-type",
            format!(
                "[[run]]\nname = \"a\"\nscene = {s}\n[run.set]\n\"drive.pressure\" = \"high\"\n"
            ),
            "",
            "\"high\"",
            "drive.pressure is a number in",
        ),
        (
            "set-fails-the-check",
            format!("[[run]]\nname = \"a\"\nscene = {s}\nset = {{ \"cell.grains\" = 0 }}\n"),
            "",
            "cell.grains",
            "cell.grains`: must be at least 1",
        ),
        (
            "duplicate-name",
            format!(
                "[[run]]\nname = \"a\"\nscene = {s}\n[[run]]\nname = \"a\"  # again\nscene = {s}\n"
            ),
            "",
            "# again",
            "duplicate run name",
        ),
        (
            "unsafe-name",
            format!("[[run]]\nname = \"../a\"\nscene = {s}\n"),
            "",
            "../a",
            "use letters, digits, - and _",
        ),
        (
            "reserved-name",
            format!("[[run]]\nname = \"inputs\"\nscene = {s}\n"),
            "",
            "\"inputs\"",
            "(not \"inputs\"",
        ),
        (
            "missing-reference",
            format!("[[run]]\nname = \"a\"\nscene = {s}\n"),
            "reference = \"no-table.json\"\n",
            "[analyzer]",
            "analyzer.reference: no such file",
        ),
        (
            "bad-fit-reference",
            format!("[[run]]\nname = \"a\"\nscene = {s}\n[fit]\nreference = \"lowest\"\n"),
            "",
            "reference = \"lowest\"",
            "unknown variant `lowest`",
        ),
        (
            "bad-run-analyzer-key",
            format!("[[run]]\nname = \"a\"\nscene = {s}\nanalyzer = {{ strat = \"auto\" }}\n"),
            "",
            "strat",
            "strat",
        ),
        (
            "bad-run-analyzer-start",
            format!("[[run]]\nname = \"a\"\nscene = {s}\nanalyzer = {{ start = \"soon\" }}\n"),
            "",
            "soon",
            "use auto, step:N or frame:N",
        ),
        (
            "mu0-without-phi0",
            format!("[[run]]\nname = \"a\"\nscene = {s}\n"),
            "mu0 = 0.3\n",
            "[analyzer]",
            "analyzer.mu0 without analyzer.phi0",
        ),
    ];
    for (name, runs, analyzer, needle, want) in cases {
        let file = sweep_file(&scratch, name, &runs);
        let t = text(&file).replace("[analyzer]\n", &format!("[analyzer]\n{analyzer}"));
        std::fs::write(&file, &t).unwrap();
        let dir = scratch.join(format!("{name}-out"));
        let (code, err) = sweep(&file, &dir, &[]);
        assert_eq!(code, 1, "{name}: {err}");
        assert!(err.contains(want), "{name}: wanted {want:?} in:\n{err}");
        let head = format!("{}:{}: ", file.display(), line_with(&t, needle));
        assert!(err.contains(&head), "{name}: wanted {head:?} in:\n{err}");
        assert!(!dir.exists(), "{name}: the sweep directory was created");
    }
}

#[test]
fn tiny_sweep_runs_every_run_and_fits_across_them() {
    let scratch = scratch("sweep-tiny");
    let dir = scratch.join("out");
    let file = root().join("tests/sweeps/tiny.toml");
    let (code, err) = sweep(&file, &dir, &["--jobs", "2"]);
    assert_eq!(code, 0, "{err}");
    for (run, steps, pressure) in [
        ("shear-fast", 3000, 1e-5),
        ("shear-slow", 3000, 1e-5),
        ("shear-low-p", 2500, 5e-6),
    ] {
        let rd = dir.join(run);
        for f in [
            "scene.toml",
            "launch.toml",
            "thermo.jsonl",
            "summary.json",
            "profiles.json",
            "report.json",
            "simulator.log",
            "analyzer.log",
            "launcher.log",
            "sweep-run.json",
        ] {
            assert!(rd.join(f).exists(), "{run}/{f} missing:\n{err}");
        }
        assert_eq!(json(&rd.join("summary.json"))["steps"], steps, "{run}");
        let marker = json(&rd.join("sweep-run.json"));
        assert_eq!(marker["status"], "completed", "{run}");
        assert_eq!(marker["exit_status"], 0, "{run}");
        assert_eq!(marker["steps"], steps, "{run}");
        let scene: toml::Table = toml::from_str(&text(&rd.join("scene.toml"))).unwrap();
        assert_eq!(
            scene["drive"]["pressure"].as_float(),
            Some(pressure),
            "{run}"
        );
        assert_eq!(
            text(&rd.join("scene.toml")),
            text(&dir.join("inputs").join(run).join("scene.toml"))
        );
        assert!(err.contains(&format!("start {run} ")), "{err}");
        assert!(err.contains(&format!("end {run}: completed in ")), "{err}");
    }
    let slow: toml::Table = toml::from_str(&text(&dir.join("shear-slow/scene.toml"))).unwrap();
    assert_eq!(slow["drive"]["bottom_velocity"].as_float(), Some(1.5e-4));
    let seed: toml::Table = toml::from_str(&text(&dir.join("shear-low-p/scene.toml"))).unwrap();
    assert_eq!(seed["cell"]["seed"].as_integer(), Some(2));
    // A run's own analyzer keys win over the sweep's (start = "step:500").
    for (run, start) in [("shear-fast", "step:500"), ("shear-low-p", "step:700")] {
        let l: toml::Table = toml::from_str(&text(&dir.join(run).join("launch.toml"))).unwrap();
        assert_eq!(l["analyzer"]["start"].as_str(), Some(start), "{run}");
    }
    assert!(err.contains("3 of 3 runs completed, 0 failed"), "{err}");
    // The fit across runs: table.json lists the three runs, and it is the
    // table a direct `grainflow analyze fit` of the same profiles writes.
    let table = json(&dir.join("table.json"));
    let names: Vec<&str> = table["runs"]
        .as_array()
        .expect("table.json runs")
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["shear-fast", "shear-slow", "shear-low-p"],
        "{table}"
    );
    for k in ["status", "n_points", "mu0", "phi0", "m_mu", "r", "r_error"] {
        assert!(table.get(k).is_some(), "table.json has no {k}: {table}");
    }
    assert!(dir.join("table.md").exists() && dir.join("points.csv").exists());
    assert!(err.contains("the table across 3 completed run(s)"), "{err}");
    assert!(
        err.contains("shear-low-p  simple-shear"),
        "the fit's summary: {err}"
    );
    let direct = scratch.join("direct");
    let st = grainflow()
        .args(["analyze", "fit"])
        .args(
            ["shear-fast", "shear-slow", "shear-low-p"].map(|r| dir.join(r).join("profiles.json")),
        )
        .arg("--out")
        .arg(&direct)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    assert_eq!(
        text(&direct.join("table.json")),
        text(&dir.join("table.json")),
        "the sweep's table differs from a direct fit of its runs"
    );
    assert_eq!(
        text(&direct.join("points.csv")),
        text(&dir.join("points.csv"))
    );
    // A second sweep into the same directory without --resume is refused
    // and leaves it as it was.
    let before = text(&dir.join("shear-fast/sweep-run.json"));
    let (code, err) = sweep(&file, &dir, &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("is not empty; continue it with --resume"),
        "{err}"
    );
    assert_eq!(text(&dir.join("shear-fast/sweep-run.json")), before);
}

/// The bytes of every file under `d`, by relative path.
fn snapshot(d: &Path) -> Vec<(PathBuf, Vec<u8>, std::time::SystemTime)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(d).unwrap() {
        let p = e.unwrap().path();
        let m = std::fs::metadata(&p).unwrap();
        out.push((p.clone(), std::fs::read(&p).unwrap(), m.modified().unwrap()));
    }
    out.sort();
    out
}

#[test]
fn resume_after_a_killed_and_an_interrupted_sweep() {
    let scratch = scratch("sweep-resume");
    let dir = scratch.join("out");
    let s = scene();
    let long = format!(
        "[[run]]\nname = \"first\"\nscene = {s}\n[[run]]\nname = \"second\"\nscene = {s}\nsteps = 100000000\n"
    );
    let short = long.replace("steps = 100000000", "steps = 2000");
    let file = sweep_file(&scratch, "resume", &long);
    let start = |extra: &[&str]| {
        grainflow()
            .arg("sweep")
            .arg(&file)
            .arg("--dir")
            .arg(&dir)
            .args(["--jobs", "1"])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    // 1. Killed (SIGKILL) during its second run: the launch it started gets
    // SIGTERM from the kernel and finalises.
    let mut child = start(&[]);
    wait_lines(&dir.join("second/thermo.jsonl"), 20, T);
    kill("-KILL", &child.id().to_string());
    let _ = wait(&mut child, "killed sweep", T);
    let first = snapshot(&dir.join("first"));
    assert_eq!(
        json(&dir.join("first/sweep-run.json"))["status"],
        "completed"
    );
    // 2. Resumed and interrupted (SIGINT) during the redone second run:
    // exit 130, the run's outputs finalised, no new run started.
    let mut child = start(&["--resume"]);
    let killed = dir.join("second.incomplete-1");
    let t0 = std::time::Instant::now();
    while !killed.exists() {
        assert!(t0.elapsed() < T, "the killed run was not moved aside");
        std::thread::sleep(Duration::from_millis(20));
    }
    wait_lines(&dir.join("second/thermo.jsonl"), 20, T);
    kill("-INT", &child.id().to_string());
    assert_eq!(wait(&mut child, "interrupted sweep", T), 130);
    let m = json(&dir.join("second/sweep-run.json"));
    assert_eq!(m["status"], "interrupted", "{m}");
    assert_eq!(
        json(&dir.join("second/summary.json"))["stopped_early"],
        true
    );
    assert!(
        killed.join("thermo.jsonl").exists(),
        "the killed run was not moved aside"
    );
    assert!(killed.join("launcher.log").exists());
    // 3. Resumed with a sweep file whose (incomplete) second run is short:
    // it is redone, the first kept byte for byte.
    std::fs::write(&file, text(&file).replace(&long, &short)).unwrap();
    let (code, err) = sweep(&file, &dir, &["--resume", "--jobs", "1"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("second: incomplete, moved aside to"), "{err}");
    assert!(!err.contains("start first"), "{err}");
    assert!(dir.join("second.incomplete-2/thermo.jsonl").exists());
    assert_eq!(
        json(&dir.join("second/sweep-run.json"))["status"],
        "completed"
    );
    assert_eq!(json(&dir.join("second/summary.json"))["steps"], 2000);
    assert!(
        snapshot(&dir.join("first")) == first,
        "the completed run was touched"
    );
    // 4. A completed run whose settings changed is refused, naming the key;
    // nothing is moved.
    std::fs::write(
        &file,
        text(&file).replace(
            "name = \"first\"\n",
            "name = \"first\"\nset = { \"drive.pressure\" = 2e-5 }\n",
        ),
    )
    .unwrap();
    let (code, err) = sweep(&file, &dir, &["--resume"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("first (line") && err.contains("changed scene.drive.pressure"),
        "{err}"
    );
    assert!(snapshot(&dir.join("first")) == first);
    assert!(!dir.join("first.changed-1").exists());
}

#[test]
fn a_failed_run_is_reported_while_the_others_finish() {
    let scratch = scratch("sweep-fail");
    let dir = scratch.join("out");
    let s = scene();
    // A cross-section below twice the neighbour cut-off passes the scene
    // check and fails when the simulator builds the cell.
    let file = sweep_file(
        &scratch,
        "failing",
        &format!(
            "[[run]]\nname = \"good-1\"\nscene = {s}\n[[run]]\nname = \"bad\"\nscene = {s}\nset = {{ \"cell.cross_section\" = [0.5, 0.5] }}\n[[run]]\nname = \"good-2\"\nscene = {s}\nsteps = 2000\n"
        ),
    );
    let (code, err) = sweep(&file, &dir, &["--jobs", "1"]);
    assert_eq!(code, 20, "{err}");
    assert!(
        err.contains("end bad: failed (exit 10: the simulator failed)"),
        "{err}"
    );
    assert!(err.contains("generating the cell"), "{err}");
    assert!(
        err.contains("2 of 3 runs completed, 1 failed (bad)"),
        "{err}"
    );
    for run in ["good-1", "good-2"] {
        assert_eq!(
            json(&dir.join(run).join("sweep-run.json"))["status"],
            "completed"
        );
    }
    let m = json(&dir.join("bad/sweep-run.json"));
    assert_eq!(m["status"], "failed");
    assert_eq!(m["exit_status"], 10);
}

#[test]
fn launch_file_reference_keys_are_checked() {
    let scratch = scratch("launch-reference");
    let write = |name: &str, extra: &str| {
        let p = scratch.join(name);
        std::fs::write(
            &p,
            format!(
                "version = 1\nname = \"r\"\nscene = {}\n[analyzer]\n{extra}",
                scene()
            ),
        )
        .unwrap();
        p
    };
    let check = |p: &Path| {
        let o = grainflow().arg("check").arg(p).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let p = write("mu0.toml", "mu0 = 0.3\n");
    let (code, err) = check(&p);
    assert_eq!(code, Some(1));
    assert!(
        err.contains(&format!(
            "{}: analyzer.mu0 without analyzer.phi0",
            p.display()
        )),
        "{err}"
    );
    let p = write(
        "both.toml",
        "reference = \"t.json\"\nmu0 = 0.3\nphi0 = 0.6\n",
    );
    let (code, err) = check(&p);
    assert_eq!(code, Some(1));
    assert!(err.contains("give the reference point one way"), "{err}");
    let p = write("missing.toml", "reference = \"no-table.json\"\n");
    let (code, err) = check(&p);
    assert_eq!(code, Some(1));
    assert!(
        err.contains(&format!(
            "{}: analyzer.reference = \"no-table.json\": no such file {}",
            p.display(),
            scratch.join("no-table.json").display()
        )),
        "{err}"
    );
    std::fs::write(scratch.join("table.json"), "{}").unwrap();
    let p = write("ok.toml", "reference = \"table.json\"\n");
    let (code, err) = check(&p);
    assert_eq!(code, Some(0), "{err}");
    let p = write("values.toml", "mu0 = 0.3\nphi0 = 0.6\n");
    assert_eq!(check(&p).0, Some(0));
    // Run end to end: the analyzer gets the reference and says where it
    // came from.
    std::fs::write(scratch.join("table.json"), "{\"mu0\": 0.3, \"phi0\": 0.6}").unwrap();
    for (lf, source) in [
        (
            scratch.join("ok.toml"),
            format!("--reference {}", scratch.join("table.json").display()),
        ),
        (p, "--mu0/--phi0".to_string()),
    ] {
        let t = text(&lf).replace(
            "[analyzer]\n",
            "[simulator]\nthreads = 1\nframes_every = 10\nsteps = 1000\n[analyzer]\nstart = \"step:500\"\n",
        );
        std::fs::write(&lf, t).unwrap();
        let run = lf.with_extension("run");
        let st = grainflow()
            .arg("launch")
            .arg(&lf)
            .arg("--run-dir")
            .arg(&run)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .unwrap();
        assert!(st.success(), "{}", text(&run.join("analyzer.log")));
        let r = &json(&run.join("profiles.json"))["summary"]["fits"]["reference"];
        assert_eq!(r["kind"], "given", "{r}");
        assert!(r["source"].as_str().unwrap().contains(&source), "{r}");
    }
}

/// The shipped sweeps (launch/sweeps/) parse and every run's scene, with
/// its overrides, passes the simulator's checks.
#[test]
fn every_shipped_sweep_passes_the_check() {
    for (file, runs) in [
        ("paper-3d", 24),
        ("paper-2d", 24),
        ("quick-3d", 5),
        ("quick-2d", 5),
    ] {
        let p = root().join("launch/sweeps").join(format!("{file}.toml"));
        let o = grainflow()
            .arg("sweep")
            .arg(&p)
            .arg("--check")
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{file}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(out.contains(&format!(": {runs} runs, ")), "{file}: {out}");
    }
}

/// A `launch =` run: the launch file's keys over the sweep's defaults, the
/// run's `steps` over both; `set` applies to the launch file's scene.
#[test]
fn launch_runs_merge_their_sections_over_the_sweep_defaults() {
    let scratch = scratch("sweep-launch-runs");
    let small = format!(
        "{:?}",
        root().join("tests/launch/small.toml").display().to_string()
    );
    // The sweep's default steps: 100 (tests/launch/small.toml says 3000).
    let file = sweep_file(
        &scratch,
        "launches",
        &format!(
            "[[run]]\nname = \"from-launch\"\nlaunch = {small}\n[[run]]\nname = \"own-steps\"\nlaunch = {small}\nsteps = 1234\nset = {{ \"drive.pressure\" = 2e-5 }}\n[[run]]\nname = \"defaults\"\nscene = {}\n",
            scene()
        ),
    );
    std::fs::write(&file, text(&file).replace("steps = 3000", "steps = 100")).unwrap();
    let o = grainflow()
        .arg("sweep")
        .arg(&file)
        .arg("--check")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // tests/launch/small.toml has [simulator] steps = 3000.
    assert!(out.contains("  from-launch (3000 steps, "), "{out}");
    assert!(out.contains("  own-steps (1234 steps, "), "{out}");
    assert!(out.contains("  defaults (100 steps, "), "{out}");
}

/// Wall stress ratio of the chutes' scaled gravity (launch/README.md, Chutes).
const CHUTE_RATIO_2D: f64 = 0.375;
const CHUTE_RATIO_3D: f64 = 0.5;

/// The paper sweeps are the SI's rows scaled as launch/README.md says:
/// each row's comment carries the SI's P, U, g, psi; its `set` must keep P
/// and psi, scale U by s = H/H_SI and g by 1/s (H = 16 d in 3D, 30 d in 2D;
/// H_SI = 41 / 29 d in 3D, 150 / 68 d in 2D for gravity / simple-shear
/// rows), except the chutes' g, set for a wall stress ratio, and the
/// moving-plate rows' g, at most that ratio's, to the 4 digits written
/// (relative 1e-3).
#[test]
fn paper_sweeps_are_the_si_rows_scaled() {
    let num = |line: &str, key: &str| -> f64 {
        let at = line
            .find(&format!(" {key} = "))
            .map(|a| a + 1)
            .unwrap_or_else(|| panic!("{key} in {line}"));
        line[at + key.len() + 3..]
            .split(',')
            .next()
            .unwrap_or_default()
            .trim()
            .trim_end_matches('.')
            .parse()
            .unwrap_or_else(|e| panic!("{key} in {line}: {e}"))
    };
    for (dim, h, h_grav, h_shear) in [(3, 16.0, 41.0, 29.0), (2, 30.0, 150.0, 68.0)] {
        let p = root().join(format!("launch/sweeps/paper-{dim}d.toml"));
        let t = text(&p);
        let sweep: toml::Table = toml::from_str(&t).unwrap();
        let runs = sweep["run"].as_array().unwrap();
        let rows: Vec<&str> = t
            .lines()
            .filter(|l| l.starts_with(&format!("# SI {dim}D row ")))
            .collect();
        assert_eq!(rows.len(), 24);
        assert_eq!(runs.len(), 24);
        for (row, run) in rows.iter().zip(runs) {
            let set = run["set"].as_table().unwrap();
            let get = |k: &str| {
                set[k]
                    .as_float()
                    .or(set[k].as_integer().map(|i| i as f64))
                    .unwrap()
            };
            let s = if row.contains("simple-shear") {
                h / h_shear
            } else {
                h / h_grav
            };
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-3 * b.abs();
            let (p_si, u_si, g_si) = (num(row, "P"), num(row, "U"), num(row, "g"));
            assert!(close(get("drive.pressure"), p_si), "{row}: {set:?}");
            assert!(
                close(get("drive.bottom_velocity"), u_si * s),
                "{row}: {set:?}"
            );
            let ratio = if dim == 3 {
                CHUTE_RATIO_3D
            } else {
                CHUTE_RATIO_2D
            };
            // The gravity of wall stress ratio `ratio` at the row's P and
            // psi, G = m_A g / P with m_A the free grains' mass per plate
            // area (N m̄ / A, uniform diameters d̄(1 ± 0.15), ρ = 6/π).
            let ratio_gravity = || {
                let (n, area, m) = if dim == 3 {
                    (1170.0, 64.0, 1.0 + 0.15f64.powi(2))
                } else {
                    (1220.0, 40.0, 1.5 * (1.0 + 0.15f64.powi(2) / 3.0))
                };
                let psi = num(row, "psi").to_radians();
                2.0 * ratio / (psi.sin() - ratio * psi.cos()) * p_si / (n * m / area)
            };
            if row.contains(": chute,") {
                // Chutes: the gravity of the wall stress ratio (launch/README.md, Chutes).
                assert!(
                    close(get("drive.gravity"), ratio_gravity()),
                    "{row}: {set:?}"
                );
            } else if g_si > 0.0 && u_si > 0.0 && num(row, "psi") > 0.0 {
                // Moving plate: the scaled g, at most the chutes' ratio's.
                let g = (g_si / s).min(ratio_gravity());
                assert!(close(get("drive.gravity"), g), "{row}: {set:?}");
            } else {
                assert!(close(get("drive.gravity"), g_si / s), "{row}: {set:?}");
            }
            if g_si > 0.0 {
                assert_eq!(get("drive.gravity_angle_deg"), num(row, "psi"), "{row}");
            }
        }
    }
}

/// Ctrl-C at a terminal reaches the whole process group (the sweep, its
/// launches, their simulators and analyzers) at once: the sweep exits 130
/// and the run is marked interrupted (not failed), its outputs finalised.
#[test]
fn ctrl_c_to_the_process_group_interrupts_the_sweep() {
    use std::os::unix::process::CommandExt;
    let scratch = scratch("sweep-ctrl-c-group");
    let dir = scratch.join("out");
    let s = scene();
    let file = sweep_file(
        &scratch,
        "group",
        &format!("[[run]]\nname = \"long\"\nscene = {s}\nsteps = 100000000\n[[run]]\nname = \"never\"\nscene = {s}\n"),
    );
    let err = scratch.join("stderr");
    let mut child = grainflow()
        .arg("sweep")
        .arg(&file)
        .arg("--dir")
        .arg(&dir)
        .args(["--jobs", "1"])
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    wait_lines(&dir.join("long/thermo.jsonl"), 20, T);
    kill("-INT", &format!("-{}", child.id()));
    assert_eq!(
        wait(&mut child, "sweep after Ctrl-C", T),
        130,
        "{}",
        text(&err)
    );
    let m = json(&dir.join("long/sweep-run.json"));
    assert_eq!(m["status"], "interrupted", "{m}\n{}", text(&err));
    assert_eq!(json(&dir.join("long/summary.json"))["stopped_early"], true);
    assert!(
        !dir.join("never").exists(),
        "a new run started after Ctrl-C"
    );
    let e = text(&err);
    assert!(e.contains("end long: interrupted"), "{e}");
    assert!(e.contains("0 failed"), "{e}");
}

/// Issue 24: a killed sweep's run that left a checkpoint pair is resumed
/// from it by `--resume` (not redone), its launch log kept and continued,
/// and ends with the thermo records of every step once; `--only` runs the
/// runs it names and leaves the others.
#[test]
fn resume_continues_a_checkpointed_run_and_only_selects_runs() {
    let scratch = scratch("sweep-resume-checkpoint");
    let dir = scratch.join("out");
    let s = scene();
    let file = sweep_file(
        &scratch,
        "ckpt",
        &format!(
            "[[run]]\nname = \"long\"\nscene = {s}\nsteps = 8000\n[[run]]\nname = \"other\"\nscene = {s}\nsteps = 1000\n"
        ),
    );
    std::fs::write(
        &file,
        text(&file).replace("steps = 3000\n", "steps = 3000\ncheckpoint_every = 1000\n"),
    )
    .unwrap();
    // --only: a name that matches no run is refused, naming the runs.
    let (code, err) = sweep(&file, &dir, &["--only", "lon"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("--only \"lon\" matches no run") && err.contains("long, other"),
        "{err}"
    );
    let mut child = grainflow()
        .arg("sweep")
        .arg(&file)
        .arg("--dir")
        .arg(&dir)
        .args(["--only", "l*"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !dir
        .join("long/checkpoints/analyzer-000000002000.gfack")
        .exists()
    {
        assert!(t0.elapsed() < T, "no analyzer checkpoint at step 2000");
        std::thread::sleep(Duration::from_millis(20));
    }
    kill("-KILL", &child.id().to_string());
    let _ = wait(&mut child, "killed sweep", T);
    let (code, err) = sweep(&file, &dir, &["--resume", "--only", "long"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("long: incomplete, resumes from its checkpoints at step"),
        "{err}"
    );
    assert!(!err.contains("moved aside"), "{err}");
    assert!(!dir.join("other").exists(), "--only started another run");
    assert_eq!(
        json(&dir.join("long/sweep-run.json"))["status"],
        "completed"
    );
    let steps: Vec<u64> = json_lines(&dir.join("long/thermo.jsonl"))
        .iter()
        .map(|r| r["step"].as_u64().unwrap())
        .collect();
    assert_eq!(steps.last(), Some(&8000));
    assert!(
        steps.windows(2).all(|w| w[0] < w[1]),
        "a step twice or out of order"
    );
    let log = text(&dir.join("long/launcher.log"));
    assert!(log.contains("resuming the run in"), "{log}");
}
