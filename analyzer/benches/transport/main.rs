//! The frame transport benchmark, with real processes:
//! `cargo bench -p grainflow-analyzer --bench transport [-- OPTIONS]`
//! (`-- --help` lists them; `-- --quick` for a quick look).
//!
//! For frames of 1 000, 10 000 and 100 000 grains (3 contacts per grain,
//! [`payload`]), the parent publishes and a peer process (this executable,
//! `--peer ROLE`, [`peer`]) receives, once over iceoryx2 shared memory
//! configured like the real run ([`shm`]) and once through the baseline,
//! serialisation plus a Unix domain socket ([`uds`], [`codec`]). Figures:
//! publish-to-receive latency of frames sent one at a time (the next frame
//! only after the peer acknowledged the previous one and a pause), and
//! delivered frames per second with the sender going as fast as it can
//! (lossless). Latencies are differences of `CLOCK_MONOTONIC` readings in
//! the two processes ([`clock`]). Then the idle CPU of a subscriber
//! ([`idle`]). Output: a table on stderr, one JSON object on stdout
//! ([`report`]), and the same JSON in a dated file under
//! `analyzer/benches/results/`.
// The unit tests of these modules run in `analyzer/tests/benches.rs`
// (a bench has no test harness).
#![cfg_attr(test, allow(unused_imports, dead_code))]

pub mod clock;
pub mod codec;
pub mod idle;
pub mod payload;
pub mod peer;
pub mod report;
pub mod shm;
pub mod uds;

use anyhow::{bail, Context};
use clap::Parser;
use grainflow_testkit::frames::CONTACTS_PER_GRAIN;
use payload::Payload;
use peer::{PeerProcess, Plan, Recorder};
use report::{BenchResults, LatencySummary, SizeFigures, TransportFigures};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Options of the transport benchmark.
#[derive(Clone, Debug, clap::Parser)]
#[command(
    name = "transport",
    about = "Frame transport: iceoryx2 against a Unix-socket baseline"
)]
pub struct TransportBenchArgs {
    /// Internal: run as the receiving peer process (`shm` or `uds`).
    #[arg(long, hide = true)]
    pub peer: Option<String>,
    /// Internal: the peer's service name or socket path.
    #[arg(long, hide = true)]
    pub peer_endpoint: Option<String>,
    /// Internal: the peer's warm-up frames.
    #[arg(long, hide = true, default_value_t = 0)]
    pub peer_warmup: u64,
    /// Internal: the peer's latency frames.
    #[arg(long, hide = true, default_value_t = 0)]
    pub peer_latency: u64,
    /// Internal: the peer's throughput frames.
    #[arg(long, hide = true, default_value_t = 0)]
    pub peer_throughput: u64,
    /// Smaller and fewer frames (1 000 and 10 000 grains; a quick look).
    #[arg(long)]
    pub quick: bool,
    /// Pause after each acknowledged latency frame, milliseconds.
    #[arg(long, value_name = "MS", default_value_t = 1.0)]
    pub pause_ms: f64,
    /// Seconds over which the idle subscribers' CPU use is measured.
    #[arg(long, value_name = "SECS", default_value_t = 5.0)]
    pub idle_seconds: f64,
    /// Skip the idle CPU measurements.
    #[arg(long)]
    pub no_idle: bool,
    /// Give up any single wait (peer start, acknowledgement, send, exit)
    /// after SECS.
    #[arg(long, value_name = "SECS", default_value_t = 60.0)]
    pub timeout: f64,
    /// Passed by `cargo bench` (no effect).
    #[arg(long, hide = true)]
    pub bench: bool,
}

fn main() {
    let args = TransportBenchArgs::parse();
    if let Err(e) = transport(&args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// Frame counts of one frame size.
#[derive(Clone, Copy, Debug)]
struct SizePlan {
    grains: usize,
    plan: Plan,
}

fn plans(quick: bool) -> Vec<SizePlan> {
    let p = |grains, warmup, latency, throughput| SizePlan {
        grains,
        plan: Plan {
            warmup,
            latency,
            throughput,
        },
    };
    if quick {
        vec![p(1_000, 5, 50, 200), p(10_000, 5, 50, 50)]
    } else {
        vec![
            p(1_000, 20, 200, 2000),
            p(10_000, 10, 200, 500),
            p(100_000, 5, 100, 100),
        ]
    }
}

/// Runs the transport benchmark and prints its table.
pub fn transport(args: &TransportBenchArgs) -> anyhow::Result<()> {
    for (option, secs) in [
        ("--timeout", args.timeout),
        ("--pause-ms", args.pause_ms * 1e-3),
        ("--idle-seconds", args.idle_seconds),
    ] {
        if !(secs.is_finite() && secs >= 0.0) || Duration::try_from_secs_f64(secs).is_err() {
            anyhow::bail!(
                "{option}: must be a finite, non-negative and representable time (got {secs} s)"
            );
        }
    }
    let timeout = Duration::from_secs_f64(args.timeout.max(1.0));
    if let Some(role) = &args.peer {
        return run_peer(role, args, timeout);
    }
    let pause = Duration::from_secs_f64(args.pause_ms.max(0.0) * 1e-3);
    let mut sizes = Vec::new();
    for sp in plans(args.quick) {
        let frame = Payload::new(sp.grains, 0x6752_6169_6E66_6C6F ^ sp.grains as u64);
        let contacts = sp.grains * CONTACTS_PER_GRAIN;
        let bytes = codec::encoded_len(sp.grains, contacts);
        eprintln!(
            "{} grains, {} contacts, {:.2} MB per frame: {} warm-up, {} latency, {} throughput frames",
            sp.grains,
            contacts,
            bytes as f64 / 1e6,
            sp.plan.warmup,
            sp.plan.latency,
            sp.plan.throughput
        );
        let ice = run_shm(&frame, sp.plan, pause, timeout, bytes)
            .with_context(|| format!("iceoryx2 at {} grains", sp.grains))?;
        eprintln!(
            "  iceoryx2: median {:.1} µs, p99 {:.1} µs, {:.0} frames/s",
            ice.latency_us.median, ice.latency_us.p99, ice.frames_per_s
        );
        let base = run_uds(&frame, sp.plan, pause, timeout, bytes)
            .with_context(|| format!("baseline at {} grains", sp.grains))?;
        eprintln!(
            "  baseline: median {:.1} µs, p99 {:.1} µs, {:.0} frames/s",
            base.latency_us.median, base.latency_us.p99, base.frames_per_s
        );
        sizes.push(SizeFigures::new(sp.grains, contacts, bytes, ice, base));
    }
    let (idle_peer, idle_analyzer) = if args.no_idle {
        (None, None)
    } else {
        eprintln!("idle CPU: {:.1} s per subscriber", args.idle_seconds);
        let p = idle::peer(args.idle_seconds, timeout)
            .context("idle CPU of the benchmark subscriber")?;
        let a = idle::analyzer(args.idle_seconds, timeout)
            .context("idle CPU of grainflow-analyze live")?;
        (Some(p), Some(a))
    };
    let mut results = BenchResults {
        quick: args.quick,
        cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
        clock: "CLOCK_MONOTONIC via clock_gettime in both processes (ns resolution)".into(),
        baseline: "field-by-field little-endian encoding into a Vec<u8>, u64 length prefix, Unix domain stream socket, full read, decoding into Vec<GrainRecord>/Vec<ContactRecord>".into(),
        pause_ms: args.pause_ms,
        sizes,
        idle_peer,
        idle_analyzer,
        targets: report::Targets::default(),
    };
    results.targets = results.targets();
    eprint!("\n{}", results.table());
    let json = serde_json::to_string_pretty(&results)?;
    println!("{json}");
    let file = grainflow_testkit::bench::write_result(
        env!("CARGO_MANIFEST_DIR"),
        "transport",
        args.quick,
        serde_json::from_str(&json)?,
    )
    .map_err(anyhow::Error::msg)?;
    eprintln!("results written to {}", file.display());
    Ok(())
}

fn run_peer(role: &str, args: &TransportBenchArgs, timeout: Duration) -> anyhow::Result<()> {
    let Some(endpoint) = args.peer_endpoint.as_deref() else {
        bail!("--peer needs --peer-endpoint");
    };
    let mut rec = Recorder::new(Plan {
        warmup: args.peer_warmup,
        latency: args.peer_latency,
        throughput: args.peer_throughput,
    });
    match role {
        "shm" => shm::receive(endpoint, &mut rec, timeout)?,
        "uds" => uds::receive(Path::new(endpoint), &mut rec, timeout)?,
        _ => bail!("unknown peer role {role:?}"),
    }
    rec.finish()
}

/// What a transport sends: one frame, or the end-of-run marker.
trait Sender {
    fn send(&mut self, frame: &Payload, index: u64) -> anyhow::Result<()>;
    fn end(&mut self, index: u64) -> anyhow::Result<()>;
}

impl Sender for shm::ShmSender {
    fn send(&mut self, frame: &Payload, index: u64) -> anyhow::Result<()> {
        shm::ShmSender::send(self, frame, index)
    }
    fn end(&mut self, index: u64) -> anyhow::Result<()> {
        shm::ShmSender::end(self, index)
    }
}

impl Sender for uds::UdsSender {
    fn send(&mut self, frame: &Payload, index: u64) -> anyhow::Result<()> {
        uds::UdsSender::send(self, frame, index)
    }
    fn end(&mut self, index: u64) -> anyhow::Result<()> {
        uds::UdsSender::end(self, index)
    }
}

fn run_shm(
    frame: &Payload,
    plan: Plan,
    pause: Duration,
    timeout: Duration,
    bytes: usize,
) -> anyhow::Result<TransportFigures> {
    let name = format!(
        "grainflow-bench/{}/{}/frames",
        std::process::id(),
        frame.grains.len()
    );
    let words = grainflow_schemas::payload_words(frame.grains.len(), frame.contacts.len());
    let mut tx = shm::ShmSender::create(&name, words, timeout)?;
    let peer = PeerProcess::spawn("shm", &name, plan, timeout)?;
    peer.expect("ready", timeout)?;
    tx.wait_for_subscriber(timeout)?;
    drive(&mut tx, peer, frame, plan, pause, timeout, bytes)
}

fn run_uds(
    frame: &Payload,
    plan: Plan,
    pause: Duration,
    timeout: Duration,
    bytes: usize,
) -> anyhow::Result<TransportFigures> {
    let path = PathBuf::from(format!(
        "/tmp/grainflow-bench-{}-{}.sock",
        std::process::id(),
        frame.grains.len()
    ));
    let mut tx = uds::UdsSender::bind(&path, timeout)?;
    let peer = PeerProcess::spawn("uds", &path.to_string_lossy(), plan, timeout)?;
    tx.accept()?;
    peer.expect("ready", timeout)?;
    drive(&mut tx, peer, frame, plan, pause, timeout, bytes)
}

/// Warm-up and latency frames one at a time (each acknowledged), then the
/// throughput frames back to back, then the end marker; collects the peer's
/// figures.
fn drive(
    tx: &mut dyn Sender,
    peer: PeerProcess,
    frame: &Payload,
    plan: Plan,
    pause: Duration,
    timeout: Duration,
    bytes: usize,
) -> anyhow::Result<TransportFigures> {
    let mut index = 0;
    for _ in 0..plan.warmup + plan.latency {
        tx.send(frame, index)?;
        index += 1;
        peer.expect("ack", timeout)?;
        std::thread::sleep(pause);
    }
    let t0 = clock::now_s();
    for _ in 0..plan.throughput {
        tx.send(frame, index)?;
        index += 1;
    }
    tx.end(index)?;
    let r = peer.finish(timeout)?;
    if r.mismatched > 0 || r.verified != plan.warmup {
        bail!(
            "peer verified {} of {} warm-up frames ({} checksum mismatches)",
            r.verified,
            plan.warmup,
            r.mismatched
        );
    }
    if r.latencies_s.len() as u64 != plan.latency || r.throughput_frames != plan.throughput {
        bail!(
            "peer received {} latency and {} throughput frames, {} and {} were sent",
            r.latencies_s.len(),
            r.throughput_frames,
            plan.latency,
            plan.throughput
        );
    }
    let secs = r.throughput_last_s - t0;
    let fps = if plan.throughput > 0 && secs > 0.0 {
        plan.throughput as f64 / secs
    } else {
        f64::NAN
    };
    Ok(TransportFigures {
        latency_us: LatencySummary::from_seconds(&r.latencies_s),
        throughput_frames: plan.throughput,
        frames_per_s: fps,
        gb_per_s: fps * bytes as f64 / 1e9,
        verified_frames: r.verified,
    })
}
