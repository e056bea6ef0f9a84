//! The receiving peer: a second process (this benchmark's executable,
//! started as `transport --peer ROLE ...`) and the line protocol between it
//! and the parent.
//!
//! The peer prints on stdout `ready` once it is attached, `ack` after each
//! warm-up and latency frame (so that the parent sends the next frame only
//! when the previous one is fully processed: unloaded latency), and finally
//! `result <json>` ([`PeerResult`]). The acknowledgements travel through the
//! stdout pipe, outside the measured path. Frames are numbered: the first
//! `warmup` are checked against their checksum (not timed), the next
//! `latency` are timed one by one, the last `throughput` are streamed; an
//! end-of-run marker ends the peer. Every wait of either side has a timeout,
//! and the parent kills a peer it no longer needs ([`PeerProcess`]'s `Drop`).

use anyhow::{anyhow, bail, Context};
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// Frames of one peer run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    /// Untimed frames, checked against their checksum.
    pub warmup: u64,
    /// Frames timed one at a time.
    pub latency: u64,
    /// Frames streamed as fast as the sender can.
    pub throughput: u64,
}

/// What the peer reports at the end.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct PeerResult {
    /// Send-to-receive latencies of the latency frames, seconds.
    pub latencies_s: Vec<f64>,
    /// Throughput frames received.
    pub throughput_frames: u64,
    /// Monotonic time when the last throughput frame was processed, seconds.
    pub throughput_last_s: f64,
    /// Warm-up frames whose checksum matched.
    pub verified: u64,
    /// Warm-up frames whose checksum did not match.
    pub mismatched: u64,
    /// Times the peer woke up without data (iceoryx2 listener timeouts).
    pub idle_wakeups: u64,
}

/// The peer's bookkeeping: which phase a frame belongs to, and the figures.
pub struct Recorder {
    plan: Plan,
    next: u64,
    /// The figures so far.
    pub result: PeerResult,
}

impl Recorder {
    /// A recorder for a plan.
    pub fn new(plan: Plan) -> Self {
        Recorder {
            plan,
            next: 0,
            result: PeerResult::default(),
        }
    }

    /// Records a frame sent at `sent_s` and processed at `received_s`;
    /// `verify` is called for warm-up frames only. Returns whether the parent
    /// waits for an acknowledgement ([`Recorder::ack`]).
    pub fn frame(&mut self, sent_s: f64, received_s: f64, verify: impl FnOnce() -> bool) -> bool {
        let i = self.next;
        self.next += 1;
        if i < self.plan.warmup {
            if verify() {
                self.result.verified += 1;
            } else {
                self.result.mismatched += 1;
            }
            true
        } else if i < self.plan.warmup + self.plan.latency {
            self.result.latencies_s.push(received_s - sent_s);
            true
        } else {
            self.result.throughput_frames += 1;
            self.result.throughput_last_s = received_s;
            false
        }
    }

    /// Tells the parent that the peer is attached.
    pub fn ready(&self) -> anyhow::Result<()> {
        line("ready")
    }

    /// Acknowledges a frame.
    pub fn ack(&self) -> anyhow::Result<()> {
        line("ack")
    }

    /// Prints the result line.
    pub fn finish(&self) -> anyhow::Result<()> {
        line(&format!("result {}", serde_json::to_string(&self.result)?))
    }
}

fn line(s: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{s}")?;
    out.flush()?;
    Ok(())
}

/// A running peer process, seen from the parent. Dropping it kills the
/// process if it is still running.
pub struct PeerProcess {
    child: Child,
    lines: Receiver<String>,
    role: String,
}

impl PeerProcess {
    /// Starts `current_exe() --peer ROLE --peer-endpoint E ...`.
    pub fn spawn(
        role: &str,
        endpoint: &str,
        plan: Plan,
        timeout: Duration,
    ) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("locating this executable")?;
        let mut child = Command::new(exe)
            .args(["--peer", role, "--peer-endpoint", endpoint])
            .args(["--peer-warmup", &plan.warmup.to_string()])
            .args(["--peer-latency", &plan.latency.to_string()])
            .args(["--peer-throughput", &plan.throughput.to_string()])
            .args(["--timeout", &timeout.as_secs_f64().to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the {role} peer"))?;
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| anyhow!("peer stdout not captured"))?;
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines() {
                match l {
                    Ok(l) => {
                        if tx.send(l).is_err() {
                            break;
                        }
                    }
                    Err(_) => break,
                }
            }
        });
        Ok(PeerProcess {
            child,
            lines,
            role: role.to_string(),
        })
    }

    /// The peer's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits for the next line, which must start with `word`; returns the
    /// rest of it.
    pub fn expect(&self, word: &str, timeout: Duration) -> anyhow::Result<String> {
        match self.lines.recv_timeout(timeout) {
            Ok(l) => match l.strip_prefix(word) {
                Some(rest) => Ok(rest.trim().to_string()),
                None => bail!("{} peer: expected {word:?}, got {l:?}", self.role),
            },
            Err(RecvTimeoutError::Timeout) => bail!(
                "{} peer: no {word:?} within {:.1} s",
                self.role,
                timeout.as_secs_f64()
            ),
            Err(RecvTimeoutError::Disconnected) => {
                bail!("{} peer exited before sending {word:?}", self.role)
            }
        }
    }

    /// Waits for the result line and for the process to exit successfully.
    pub fn finish(mut self, timeout: Duration) -> anyhow::Result<PeerResult> {
        let json = self.expect("result", timeout)?;
        let r: PeerResult = serde_json::from_str(&json)
            .with_context(|| format!("{} peer: reading its result", self.role))?;
        let status = wait_with_timeout(&mut self.child, timeout)?
            .ok_or_else(|| anyhow!("{} peer did not exit", self.role))?;
        if !status.success() {
            bail!("{} peer exited with {status}", self.role);
        }
        Ok(r)
    }
}

impl Drop for PeerProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits up to `timeout` for a child to exit; `None` if it is still running.
pub fn wait_with_timeout(
    child: &mut Child,
    timeout: Duration,
) -> anyhow::Result<Option<std::process::ExitStatus>> {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(Some(s));
        }
        if t0.elapsed() >= timeout {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
