//! Idle CPU of a subscriber: a publisher that publishes nothing, a
//! subscriber attached to it, and the subscriber's CPU time over an interval
//! read from `/proc/PID/stat` (utime + stime, clock ticks) and
//! `/proc/PID/task/*/schedstat` (time on CPU, nanoseconds).
//!
//! Two subscribers are measured: the benchmark's own peer (the live source's
//! wait loop: listener with a 500 ms timeout, then a liveness check), and the
//! real `grainflow-analyze live --run-id ID` attached to an idle publisher
//! that holds the run's services under the real naming scheme and attributes
//! (frame, thermo and event service as the simulator creates them). After
//! the interval the publisher is dropped without an end-of-run marker, and
//! the analyzer must notice and exit with status 3 (publisher lost).

use super::peer::{wait_with_timeout, PeerProcess, Plan};
use super::report::{AnalyzerIdle, IdleCpu};
use super::shm::ShmSender;
use anyhow::{anyhow, bail, Context};
use grainflow_schemas::publisher::{FramePorts, Sizing};
use grainflow_schemas::{payload_words, Delivery, FrameServiceInfo, RunId, SCHEMA_VERSION};
use iceoryx2_bb_posix::system_configuration::SystemInfo;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// CPU time of a process: (utime + stime in clock ticks, schedstat ns).
fn cpu_time(pid: u32) -> anyhow::Result<(u64, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .with_context(|| format!("reading /proc/{pid}/stat"))?;
    // The command name may contain spaces; the fields after it start at the
    // state (field 3); utime and stime are fields 14 and 15.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, r)| r)
        .ok_or_else(|| anyhow!("/proc/{pid}/stat: no command field"))?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| -> anyhow::Result<u64> {
        f.get(i)
            .ok_or_else(|| anyhow!("/proc/{pid}/stat: field {} missing", i + 3))?
            .parse::<u64>()
            .map_err(|e| anyhow!("/proc/{pid}/stat: field {}: {e}", i + 3))
    };
    let ticks = ticks(11)? + ticks(12)?;
    let mut ns = 0u64;
    for t in std::fs::read_dir(format!("/proc/{pid}/task"))? {
        let p = t?.path().join("schedstat");
        if let Ok(s) = std::fs::read_to_string(&p) {
            ns += s
                .split_whitespace()
                .next()
                .and_then(|x| x.parse::<u64>().ok())
                .unwrap_or(0);
        }
    }
    Ok((ticks, ns))
}

/// Measures the CPU use of `pid` over `seconds`.
pub fn measure(process: &str, pid: u32, seconds: f64) -> anyhow::Result<IdleCpu> {
    let hz = (SystemInfo::NumberOfClockTicksPerSecond.value() as u64).max(1);
    let (t0, n0) = cpu_time(pid)?;
    let w0 = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (t1, n1) = cpu_time(pid)?;
    let wall = w0.elapsed().as_secs_f64();
    let stat = (t1 - t0) as f64 / hz as f64;
    let sched = (n1 - n0) as f64 * 1e-9;
    Ok(IdleCpu {
        process: process.to_string(),
        seconds: wall,
        cpu_seconds_stat: stat,
        core_fraction_stat: stat / wall,
        cpu_seconds_schedstat: sched,
        core_fraction_schedstat: sched / wall,
        clock_ticks_per_s: hz,
    })
}

/// The benchmark's own subscriber on a silent publisher.
pub fn peer(seconds: f64, timeout: Duration) -> anyhow::Result<IdleCpu> {
    let name = format!("grainflow-bench/{}/idle/frames", std::process::id());
    let mut tx = ShmSender::create(&name, payload_words(1000, 3000), timeout)?;
    let plan = Plan {
        warmup: 0,
        latency: 0,
        throughput: 0,
    };
    let peer = PeerProcess::spawn("shm", &name, plan, timeout)?;
    peer.expect("ready", timeout)?;
    tx.wait_for_subscriber(timeout)?;
    std::thread::sleep(Duration::from_millis(500));
    let cpu = measure(
        "the benchmark subscriber (live-source wait loop)",
        peer.pid(),
        seconds,
    )?;
    tx.end(0)?;
    peer.finish(timeout)?;
    Ok(cpu)
}

/// A publisher holding a run's services open, as the simulator creates them
/// (the same `FramePorts`), without publishing.
fn idle_run(run: &RunId, timeout: Duration) -> anyhow::Result<FramePorts> {
    let info = FrameServiceInfo {
        schema_version: SCHEMA_VERSION,
        dim: 3,
        delivery: Delivery::Lossless,
        grain_capacity: 1000,
        contact_capacity: 4000,
        scene: "bench-transport-idle".to_string(),
        pid: std::process::id(),
    };
    Ok(FramePorts::create(
        run,
        "grainflow-bench-idle",
        &info,
        Sizing {
            max_subscribers: 2,
            buffer: 4,
            send_timeout: timeout,
        },
    )?)
}

/// The real `grainflow-analyze live` (the package's binary, built by
/// `cargo bench`) on an idle run.
pub fn analyzer(seconds: f64, timeout: Duration) -> anyhow::Result<AnalyzerIdle> {
    let run = RunId::new(&format!("bench-idle-{}", std::process::id()))?;
    let publisher = idle_run(&run, timeout)?;
    let mut child = Command::new(env!("CARGO_BIN_EXE_grainflow-analyze"))
        .args(["live", "--run-id", run.as_str(), "--wait", "60"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("starting grainflow-analyze live")?;
    let result = (|| {
        let t0 = Instant::now();
        while publisher.subscribers() == 0 {
            if t0.elapsed() >= timeout {
                bail!(
                    "grainflow-analyze live did not subscribe within {:.1} s",
                    timeout.as_secs_f64()
                );
            }
            if let Some(s) = child.try_wait()? {
                bail!("grainflow-analyze live exited early with {s}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(500));
        let cpu = measure(
            &format!("grainflow-analyze live --run-id {run}"),
            child.id(),
            seconds,
        )?;
        drop(publisher);
        let t_drop = Instant::now();
        let status = wait_with_timeout(&mut child, timeout)?;
        Ok(AnalyzerIdle {
            cpu,
            exit_code: status.and_then(|s| s.code()),
            exit_after_s: t_drop.elapsed().as_secs_f64(),
        })
    })();
    if let Ok(None) = child.try_wait() {
        let _ = child.kill();
        let _ = child.wait();
    }
    result
}
