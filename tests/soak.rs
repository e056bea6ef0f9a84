//! The soak test (issue 24, slow group: `cargo test --release -- --ignored`):
//! a million frames of a two-grain scene published to two subscribers at
//! once, the live analyzer (every frame accepted, so that every per-run
//! series grows with the run) and a recorder process, then a replay of the
//! recording. The analyzer's and the recorder's memory stay flat, no frame is
//! lost, and the replay gives the live run's profiles.json byte for byte.
//! The recorder ends a chunk after every frame (a killed recorder loses no
//! whole frame) and keeps the chunks' index records for the file's summary
//! in a temporary file, not in memory (analyzer/src/record/chunked.rs):
//! measured, 6.6 MiB at the first sample and 8.6 MiB over both the second
//! quarter and the second half of the run (the analyzer: 12.3 and 12.6 MiB),
//! the million frames live in 72 s.

mod common;

use common::procs::{bin, scratch, text, wait};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const FRAMES: u64 = 1_000_000;

/// Resident set size of `pid` in bytes (`VmRSS` of /proc/PID/status).
fn rss(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

#[test]
#[ignore = "slow: a million frames live, recorded and replayed (about 3 min)"]
fn a_million_frames_keep_the_analyzers_memory_flat_and_lose_nothing() {
    let dir = scratch("soak");
    let scene = dir.join("two.toml");
    std::fs::write(
        &scene,
        include_str!("scenes/two_grains_3d.toml")
            .replace("steps = 400", &format!("steps = {FRAMES}"))
            .replace(
                "periodic = [false, false, false]",
                "periodic = [true, true, true]",
            )
            .replace("thermo_every = 50", "thermo_every = 10000"),
    )
    .unwrap();
    let run = common::procs::run_id("soak");
    let live = dir.join("live");
    let rec = dir.join("run.mcap");
    let analysis = ["--start", "frame:0", "--quiet"];
    let mut an = Command::new(bin("grainflow-analyze"))
        .args(["live", "--run-id", &run, "--wait", "120", "--out"])
        .arg(&live)
        .args(analysis)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("an.err")).unwrap())
        .spawn()
        .unwrap();
    let mut recorder = Command::new(bin("grainflow-analyze"))
        .args(["record", "--run-id", &run, "--wait", "120"])
        .arg(&rec)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("rec.err")).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let mut sim = Command::new(bin("grainflow-sim"))
        .arg("run")
        .arg(&scene)
        .args(["--publish", "--run-id", &run, "--frames-every", "1"])
        .args(["--subscribers", "2", "--wait-subscribers", "60"])
        .args(["--quiet", "--threads", "1", "--send-timeout", "120"])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("sim.err")).unwrap())
        .spawn()
        .unwrap();
    // The analyzer's and the recorder's resident memory every 100 ms while
    // the simulator runs.
    let (pid, rpid, t0) = (an.id(), recorder.id(), Instant::now());
    let mut samples: Vec<(f64, u64)> = Vec::new();
    let mut rec_samples: Vec<(f64, u64)> = Vec::new();
    while sim.try_wait().unwrap().is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(900),
            "the live run took over 15 min"
        );
        if let Some(r) = rss(pid) {
            samples.push((t0.elapsed().as_secs_f64(), r));
        }
        if let Some(r) = rss(rpid) {
            rec_samples.push((t0.elapsed().as_secs_f64(), r));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let t_end = t0.elapsed().as_secs_f64();
    assert_eq!(
        wait(&mut sim, "simulator", Duration::from_secs(60)),
        0,
        "{}",
        text(&dir.join("sim.err"))
    );
    assert_eq!(
        wait(&mut an, "analyzer", Duration::from_secs(300)),
        0,
        "{}",
        text(&dir.join("an.err"))
    );
    assert_eq!(
        wait(&mut recorder, "recorder", Duration::from_secs(300)),
        0,
        "{}",
        text(&dir.join("rec.err"))
    );
    // Flat: the largest RSS over the last half of the run is within 16 MB
    // of the largest over its second quarter (after start-up). Keeping
    // every frame's bulk values (64 bytes per series and frame, as before
    // the bounded series) would add about 100 MB between the two.
    let max_in = |samples: &[(f64, u64)], a: f64, b: f64| {
        samples
            .iter()
            .filter(|(t, _)| *t >= a * t_end && *t < b * t_end)
            .map(|s| s.1)
            .max()
            .expect("samples in the window")
    };
    let (early, late) = (max_in(&samples, 0.25, 0.5), max_in(&samples, 0.5, 1.0));
    let (rec_early, rec_late) = (
        max_in(&rec_samples, 0.25, 0.5),
        max_in(&rec_samples, 0.5, 1.0),
    );
    let mib = |b: u64| b as f64 / 1048576.0;
    eprintln!(
        "soak: {FRAMES} frames in {t_end:.1} s; analyzer RSS {:.1} MiB (second quarter) -> {:.1} MiB (second half), {} samples; recorder RSS {:.1} MiB (first sample) -> {:.1} MiB (second quarter) -> {:.1} MiB (second half) -> {:.1} MiB (last sample), {} samples",
        mib(early),
        mib(late),
        samples.len(),
        mib(rec_samples.first().map_or(0, |s| s.1)),
        mib(rec_early),
        mib(rec_late),
        mib(rec_samples.last().map_or(0, |s| s.1)),
        rec_samples.len(),
    );
    assert!(
        late <= early + 16 * 1048576,
        "the analyzer's memory grew: {:.1} MiB -> {:.1} MiB",
        mib(early),
        mib(late)
    );
    // The recorder's too, within 8 MiB: its buffers (a frame's chunk,
    // compressed and not, the file buffer) reach their size in the first
    // frames, and a frame here is the same size throughout. Over the last
    // half (500 000 frames) 8 MiB is 17 bytes a frame: an index entry kept
    // per chunk in memory (mcap's writer kept about 270 bytes, 130 MiB
    // between the two windows) fails this.
    assert!(
        rec_late <= rec_early + 8 * 1048576,
        "the recorder's memory grew: {:.1} MiB -> {:.1} MiB",
        mib(rec_early),
        mib(rec_late)
    );
    // Nothing lost: every frame received and used.
    let profiles = std::fs::read(live.join("profiles.json")).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&profiles).unwrap();
    let s = &v["summary"];
    assert_eq!(s["frames_received"], FRAMES, "{s}");
    assert_eq!(s["frames_used"], FRAMES, "{s}");
    assert_eq!(s["frames_missed"], 0, "{s}");
    // The replay of the recording gives the same profiles, byte for byte.
    let replayed = dir.join("replayed");
    let st = Command::new(bin("grainflow-analyze"))
        .arg("replay")
        .arg(&rec)
        .arg("--out")
        .arg(&replayed)
        .args(analysis)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("replay.err")).unwrap())
        .status()
        .unwrap();
    assert!(st.success(), "{}", text(&dir.join("replay.err")));
    assert_eq!(
        std::fs::read(replayed.join("profiles.json")).unwrap(),
        profiles,
        "live and replayed profiles.json differ"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
