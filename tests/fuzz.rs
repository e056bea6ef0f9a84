//! The fuzz harness (issue 24): generated mutations of valid inputs (scenes,
//! launch files, sweep files, MCAP recordings), each fed to the code that
//! reads it, for a bounded time per target: `GRAINFLOW_FUZZ_SECONDS`
//! (default 8; `.ci/run` gives 60; longer by hand). Every input must be
//! accepted or refused with a message; a panic, an abort or a hang (a
//! reader past 20 s) fails the target, and proptest shrinks the mutation
//! to a minimal one, printed and written to `target/fuzz-failures/` (make
//! it a regression test).
//!
//! Mutations (several per case): a number replaced by an extreme one (0,
//! −1, 1e300, NaN, inf, 2³², …), a line deleted or duplicated, the text cut,
//! bytes flipped or inserted. Scenes are read in-process (parse, the
//! derived numbers, the limits and, for explicit scenes of at most 300
//! grains, the setup and 20 steps); launch and sweep files by `grainflow check` and
//! `grainflow sweep --check`; recordings by `grainflow-analyze info` and
//! `replay`.

use grainflow_sim::check;
use grainflow_sim::math::{Dim, D2, D3};
use grainflow_sim::scene::Scene;
use grainflow_sim::system::System;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const GRAINFLOW: &str = env!("CARGO_BIN_EXE_grainflow");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn budget() -> Duration {
    let secs = std::env::var("GRAINFLOW_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .unwrap_or(8.0);
    Duration::from_secs_f64(secs)
}

/// Numbers that break naive code.
const EXTREMES: &[&str] = &[
    "0",
    "-1",
    "1e300",
    "-1e300",
    "1e-300",
    "nan",
    "inf",
    "-inf",
    "4294967296",
    "18446744073709551616",
    "0.5",
    "1e12",
    "\"x\"",
    "[]",
];

#[derive(Clone, Debug)]
enum Mutation {
    Number { nth: usize, with: usize },
    DeleteLine(usize),
    DuplicateLine(usize),
    Cut(usize),
    Flip { at: usize, bits: u8 },
    Insert { at: usize, bytes: Vec<u8> },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<usize>(), 0..EXTREMES.len()).prop_map(|(nth, with)| Mutation::Number { nth, with }),
        1 => any::<usize>().prop_map(Mutation::DeleteLine),
        1 => any::<usize>().prop_map(Mutation::DuplicateLine),
        1 => any::<usize>().prop_map(Mutation::Cut),
        1 => (any::<usize>(), 1u8..=255).prop_map(|(at, bits)| Mutation::Flip { at, bits }),
        1 => (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
    ]
}

/// Byte ranges of the numbers in `text` (a digit run with sign, point and
/// exponent).
fn numbers(text: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < text.len() {
        if text[i].is_ascii_digit() {
            let mut a = i;
            if a > 0 && text[a - 1] == b'-' {
                a -= 1;
            }
            let mut b = i;
            while b < text.len() && (text[b].is_ascii_alphanumeric() || b".+-".contains(&text[b])) {
                b += 1;
            }
            out.push((a, b));
            i = b;
        } else {
            i += 1;
        }
    }
    out
}

fn apply(base: &[u8], muts: &[Mutation]) -> Vec<u8> {
    let mut t = base.to_vec();
    for m in muts {
        match m {
            Mutation::Number { nth, with } => {
                let ns = numbers(&t);
                if !ns.is_empty() {
                    let (a, b) = ns[nth % ns.len()];
                    t.splice(a..b, EXTREMES[*with].bytes());
                }
            }
            Mutation::DeleteLine(k) | Mutation::DuplicateLine(k) => {
                let starts: Vec<usize> = std::iter::once(0)
                    .chain(
                        t.iter()
                            .enumerate()
                            .filter(|(_, &c)| c == b'\n')
                            .map(|(i, _)| i + 1),
                    )
                    .filter(|&i| i < t.len())
                    .collect();
                if starts.is_empty() {
                    continue;
                }
                let a = starts[k % starts.len()];
                let b = t[a..]
                    .iter()
                    .position(|&c| c == b'\n')
                    .map_or(t.len(), |p| a + p + 1);
                if matches!(m, Mutation::DeleteLine(_)) {
                    t.drain(a..b);
                } else {
                    let line = t[a..b].to_vec();
                    t.splice(a..a, line);
                }
            }
            Mutation::Cut(k) => {
                let at = k % (t.len() + 1);
                t.truncate(at);
            }
            Mutation::Flip { at, bits } => {
                if !t.is_empty() {
                    let n = t.len();
                    t[at % n] ^= bits;
                }
            }
            Mutation::Insert { at, bytes } => {
                let at = at % (t.len() + 1);
                t.splice(at..at, bytes.iter().copied());
            }
        }
    }
    t
}

/// Runs `test` on mutations of the `bases` until the time budget is spent;
/// a failure is shrunk, written to target/fuzz-failures/ and reported.
fn fuzz(target: &str, bases: &[Vec<u8>], test: impl Fn(&[u8]) -> Result<(), String>) {
    assert!(!bases.is_empty());
    let strategy = (0..bases.len(), proptest::collection::vec(mutation(), 1..4));
    let mut runner = TestRunner::new(Config {
        failure_persistence: None,
        ..Config::default()
    });
    let deadline = Instant::now() + budget();
    let mut cases = 0u64;
    while Instant::now() < deadline || cases == 0 {
        let tree = strategy.new_tree(&mut runner).expect("a case");
        let result = runner.run_one(tree, |(b, muts)| {
            let input = apply(&bases[b], &muts);
            // Written before the case runs, so that a panic leaves it too;
            // the last one written is the shrunk failure.
            let dir = root().join("target/fuzz-failures");
            let _ = std::fs::create_dir_all(&dir);
            let _ = std::fs::write(dir.join(format!("{target}.bin")), &input);
            test(&input).map_err(TestCaseError::fail)
        });
        if let Err(e) = result {
            panic!("{target}: {e}");
        }
        cases += 1;
    }
    eprintln!("fuzz {target}: {cases} cases in {:?}, no failure", budget());
}

/// A scene read as the simulator reads it, and, when small, set up and run.
fn scene_case(bytes: &[u8]) -> Result<(), String> {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return Ok(()); // read_to_string refuses it first
    };
    let Ok(scene) = Scene::parse(text, "fuzz.toml") else {
        return Ok(());
    };
    let d = check::derive(&scene);
    if d.max_dt.is_some_and(|m| scene.file.time.dt > m) {
        return Ok(());
    }
    // Set up and stepped: explicit scenes of at most 300 grains. Generated
    // cells are not packed here: a mutated cell's packing can take minutes
    // (one took most of a 12-minute CI run), which a time-bounded harness
    // cannot afford; their parse, derived numbers and limits are checked.
    if check::check_limits(&d, Some((1024.0 * 1024.0 * 1024.0, "1 GiB"))).is_err()
        || d.estimated_grains > 300.0
        || scene.file.cell.is_some()
    {
        return Ok(());
    }
    fn run<D: Dim>(scene: &Scene) {
        let Ok(setup) = scene.setup::<D>(None, 1) else {
            return;
        };
        let Ok(mut s) = System::new(&setup, 1) else {
            return;
        };
        for _ in 0..20 {
            if s.step().is_err() {
                return;
            }
        }
    }
    match scene.file.dim {
        2 => run::<D2>(&scene),
        _ => run::<D3>(&scene),
    }
    Ok(())
}

fn tomls(dir: &Path) -> Vec<Vec<u8>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    v.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

#[test]
fn fuzz_scenes() {
    let mut bases = tomls(&root().join("launch/scenes"));
    bases.extend(tomls(&root().join("tests/scenes")));
    // tests/scenes/walled_3d.toml, an explicit scene, lets mutations reach
    // the grain and wall keys.
    fuzz("scene", &bases, scene_case);
}

/// Runs `cmd`, at most 20 s; a panic, a signal, a hang or a failure with
/// no message (on stdout or stderr) is the failure.
fn no_crash(cmd: &mut Command, what: &str) -> Result<(), String> {
    // One output file per target (the targets run at once).
    let tag: String = what.chars().filter(|c| c.is_ascii_alphanumeric()).collect();
    let log = std::env::temp_dir().join(format!("grainflow-fuzz-out-{tag}-{}", std::process::id()));
    let f = std::fs::File::create(&log).map_err(|e| e.to_string())?;
    let g = f.try_clone().map_err(|e| e.to_string())?;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(f)
        .stderr(g)
        .env_remove("RUST_BACKTRACE")
        .spawn()
        .map_err(|e| format!("{what}: {e}"))?;
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().map_err(|e| e.to_string())? {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("{what}: still running after 20 s"));
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let out = std::fs::read_to_string(&log).unwrap_or_default();
    match status.code() {
        Some(101) => Err(format!("{what}: panicked\n{out}")),
        None => Err(format!("{what}: killed by a signal ({status})\n{out}")),
        Some(_) if out.contains("panicked") => Err(format!("{what}: panicked\n{out}")),
        Some(0) => Ok(()),
        Some(_) if out.trim().is_empty() => Err(format!("{what}: failed with no message")),
        Some(_) => Ok(()),
    }
}

/// A scratch tree beside which `presets/` and `sweeps/` files find
/// `../scenes/` and `../presets/` (symlinks to the repository's).
fn scratch_tree(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grainflow-fuzz-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("files")).unwrap();
    for sub in ["scenes", "presets"] {
        std::os::unix::fs::symlink(root().join("launch").join(sub), d.join(sub)).unwrap();
    }
    d
}

#[test]
fn fuzz_launch_and_sweep_files() {
    let d = scratch_tree("launch");
    let launches = tomls(&root().join("launch/presets"));
    let sweeps = tomls(&root().join("launch/sweeps"));
    let file = d.join("files/fuzz.toml");
    fuzz("launch", &launches, |bytes| {
        std::fs::write(&file, bytes).unwrap();
        no_crash(
            Command::new(GRAINFLOW).arg("check").arg(&file),
            "grainflow check",
        )
    });
    let out = d.join("sweep-out");
    fuzz("sweep", &sweeps, |bytes| {
        std::fs::write(&file, bytes).unwrap();
        no_crash(
            Command::new(GRAINFLOW)
                .args(["sweep", "--check", "--dir"])
                .arg(&out)
                .arg(&file),
            "grainflow sweep --check",
        )
    });
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn fuzz_recordings() {
    let d = std::env::temp_dir().join(format!("grainflow-fuzz-mcap-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let good = d.join("good.mcap");
    grainflow_testkit::recordings::tiny_recording(&good, 12);
    let bases = vec![std::fs::read(&good).unwrap()];
    let file = d.join("fuzz.mcap");
    let out = d.join("out");
    fuzz("recording", &bases, |bytes| {
        std::fs::write(&file, bytes).unwrap();
        no_crash(
            Command::new(GRAINFLOW).args(["analyze", "info"]).arg(&file),
            "grainflow analyze info",
        )?;
        no_crash(
            Command::new(GRAINFLOW)
                .args(["analyze", "replay", "--quiet", "--out"])
                .arg(&out)
                .arg(&file),
            "grainflow analyze replay",
        )
    });
    let _ = std::fs::remove_dir_all(&d);
}
