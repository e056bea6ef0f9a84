//! Helpers for the multi-process tests: locate (or build) the workspace's
//! binaries, run them with a private packing cache, read their JSON lines.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Once;
use std::time::{Duration, Instant};

/// The launcher (`grainflow`) with the tests' private packing cache.
pub fn grainflow() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_grainflow"));
    c.env("GRAINFLOW_CACHE", cache_dir());
    c
}

/// A JSON file, parsed (a panic names the file).
pub fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&text(p)).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `target/<profile>` of the running test binary.
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf()
}

static BUILD: Once = Once::new();

/// Path of a workspace binary, built on first use if missing.
pub fn bin(name: &str) -> PathBuf {
    let dir = profile_dir();
    BUILD.call_once(|| {
        let need = ["grainflow-sim", "grainflow-analyze"]
            .iter()
            .any(|b| !dir.join(b).exists());
        if need {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let release = dir.file_name().is_some_and(|n| n == "release");
            let mut c = Command::new(cargo);
            c.current_dir(root())
                .args(["build", "--bins", "--workspace"]);
            if release {
                c.arg("--release");
            }
            let st = c.status().expect("running cargo build");
            assert!(st.success(), "cargo build --bins failed");
        }
    });
    let p = dir.join(name);
    assert!(p.exists(), "{} not built", p.display());
    p
}

/// A scratch directory unique to this test.
pub fn scratch(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grainflow-test-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The packing cache shared by the tests (packings are deterministic).
pub fn cache_dir() -> PathBuf {
    let d = std::env::temp_dir().join("grainflow-test-cache");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A unique run id for this test.
pub fn run_id(test: &str) -> String {
    let mut s = format!("t{}-{test}", std::process::id());
    s.truncate(32);
    s
}

/// The small 3D shear scene of the transport tests.
pub fn small_scene() -> PathBuf {
    root().join("tests/scenes/small_shear_3d.toml")
}

/// Starts the simulator publishing `scene` with extra arguments.
pub fn spawn_sim(scene: &Path, run: &str, dir: &Path, args: &[&str]) -> Child {
    Command::new(bin("grainflow-sim"))
        .arg("run")
        .arg(scene)
        .args(["--publish", "--run-id", run, "--quiet", "--threads", "1"])
        .arg("--cache-dir")
        .arg(cache_dir())
        .arg("--summary")
        .arg(dir.join(format!("{run}-summary.json")))
        .args(args)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(format!("{run}-sim.err"))).unwrap())
        .spawn()
        .expect("starting grainflow-sim")
}

/// Starts the analyzer on `run` writing its frame log into `dir`.
pub fn spawn_analyzer(run: &str, dir: &Path, args: &[&str]) -> Child {
    Command::new(bin("grainflow-analyze"))
        .args(["live", "--run-id", run, "--wait", "120"])
        .arg("--frame-log")
        .arg(dir.join(format!("{run}-frames.jsonl")))
        .args(args)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(format!("{run}-an.err"))).unwrap())
        .spawn()
        .expect("starting grainflow-analyze")
}

/// Starts the analyzer on `run` (extra arguments `analyzer`) and, once it
/// has had 300 ms to subscribe, the simulator publishing the small scene
/// (extra arguments `sim`): the subscriber first, so the run's first frame
/// finds it.
pub fn spawn_analyzer_then_sim(
    run: &str,
    dir: &Path,
    analyzer: &[&str],
    sim: &[&str],
) -> (Child, Child) {
    let an = spawn_analyzer(run, dir, analyzer);
    std::thread::sleep(Duration::from_millis(300));
    (an, spawn_sim(&small_scene(), run, dir, sim))
}

/// Waits for a child with a generous timeout (a hung process fails the
/// test instead of hanging CI). Returns the exit code.
pub fn wait(child: &mut Child, what: &str, timeout: Duration) -> i32 {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            return st.code().unwrap_or(-1);
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            panic!("{what} did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// JSON lines of a file.
pub fn json_lines(p: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}: {l}", p.display())))
        .collect()
}

/// Text of a file (empty if missing).
pub fn text(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

/// Waits until `p` holds at least `n` lines.
pub fn wait_lines(p: &Path, n: usize, timeout: Duration) {
    let t0 = Instant::now();
    while text(p).lines().count() < n {
        assert!(
            t0.elapsed() < timeout,
            "{} has fewer than {n} lines after {timeout:?}",
            p.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends `sig` (e.g. `-INT`, as for kill(1)) to `pid` (a negative one: a
/// process group) with rustix; the test fails if the signal cannot be sent.
pub fn kill(sig: &str, pid: &str) {
    use rustix::process::{kill_process, kill_process_group, Pid, Signal};
    let signal = match sig.trim_start_matches('-') {
        "INT" => Signal::INT,
        "TERM" => Signal::TERM,
        "KILL" => Signal::KILL,
        "STOP" => Signal::STOP,
        "CONT" => Signal::CONT,
        other => panic!("kill: signal {other:?} is not one the tests use"),
    };
    let n: i32 = pid
        .parse()
        .unwrap_or_else(|e| panic!("kill: pid {pid:?}: {e}"));
    let target = Pid::from_raw(n.abs()).unwrap_or_else(|| panic!("kill: pid {pid:?}"));
    let r = if n < 0 {
        kill_process_group(target, signal)
    } else {
        kill_process(target, signal)
    };
    assert!(r.is_ok(), "kill {sig} {pid}: {r:?}");
}
