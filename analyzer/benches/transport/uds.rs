//! The baseline: the same frame serialised ([`codec`](super::codec)) and
//! written to a Unix domain stream socket; the peer reads it fully and
//! deserialises it into a `FrameHeader`, `Vec<GrainRecord>` and
//! `Vec<ContactRecord>`. On the wire a frame is a little-endian `u64` byte
//! count followed by the encoded frame.
//!
//! The sender takes its timestamp before serialising (into a reused buffer,
//! which flatters the baseline a little); the receiver takes its time after
//! deserialising and reading the last records of the fresh vectors.

use super::clock;
use super::codec::{decode_frame, encode_frame};
use super::payload::{checksum_of, Payload};
use super::peer::Recorder;
use anyhow::{bail, Context};
use grainflow_schemas::records::message;
use grainflow_schemas::{FrameHeader, SCHEMA_VERSION};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The sending end: a listening socket file and, once the peer connected,
/// its stream. Dropping it removes the socket file.
pub struct UdsSender {
    listener: UnixListener,
    stream: Option<UnixStream>,
    path: PathBuf,
    buf: Vec<u8>,
    timeout: Duration,
}

impl UdsSender {
    /// Binds a socket at `path` (removing a stale file first).
    pub fn bind(path: &Path, timeout: Duration) -> anyhow::Result<Self> {
        let _ = std::fs::remove_file(path);
        let listener =
            UnixListener::bind(path).with_context(|| format!("binding {}", path.display()))?;
        listener.set_nonblocking(true)?;
        Ok(UdsSender {
            listener,
            stream: None,
            path: path.to_path_buf(),
            buf: Vec::new(),
            timeout,
        })
    }

    /// Waits for the peer to connect.
    pub fn accept(&mut self) -> anyhow::Result<()> {
        let t0 = Instant::now();
        loop {
            match self.listener.accept() {
                Ok((s, _)) => {
                    s.set_nonblocking(false)?;
                    s.set_write_timeout(Some(self.timeout))?;
                    self.stream = Some(s);
                    return Ok(());
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    if t0.elapsed() >= self.timeout {
                        bail!(
                            "baseline peer did not connect within {:.1} s",
                            self.timeout.as_secs_f64()
                        );
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(e) => return Err(e).context("accepting the baseline peer"),
            }
        }
    }

    fn write(&mut self, h: &FrameHeader, frame: Option<&Payload>) -> anyhow::Result<()> {
        let Some(stream) = self.stream.as_mut() else {
            bail!("baseline peer not connected");
        };
        self.buf.clear();
        self.buf.extend_from_slice(&0u64.to_le_bytes());
        match frame {
            Some(f) => encode_frame(&mut self.buf, h, &f.grains, &f.contacts),
            None => encode_frame(&mut self.buf, h, &[], &[]),
        }
        let n = (self.buf.len() - 8) as u64;
        self.buf[..8].copy_from_slice(&n.to_le_bytes());
        stream
            .write_all(&self.buf)
            .context("writing a frame to the baseline socket")
    }

    /// Stamps, serialises and writes `frame`.
    pub fn send(&mut self, frame: &Payload, index: u64) -> anyhow::Result<()> {
        let h = FrameHeader {
            schema_version: SCHEMA_VERSION,
            dim: 3,
            message: message::FRAME,
            frame_index: index,
            step: index,
            time: clock::now_s(),
            grain_count: frame.grains.len() as u64,
            contact_count: frame.contacts.len() as u64,
            checksum: frame.checksum,
            ..Default::default()
        };
        self.write(&h, Some(frame))
    }

    /// Writes the end-of-run marker.
    pub fn end(&mut self, index: u64) -> anyhow::Result<()> {
        let h = FrameHeader {
            schema_version: SCHEMA_VERSION,
            message: message::END_OF_RUN,
            frame_index: index,
            ..Default::default()
        };
        self.write(&h, None)
    }
}

impl Drop for UdsSender {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The peer: connects to `path` and records frames until the end-of-run
/// marker; every read times out after `timeout`.
pub fn receive(path: &Path, rec: &mut Recorder, timeout: Duration) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let mut stream = loop {
        match UnixStream::connect(path) {
            Ok(s) => break s,
            Err(e) if t0.elapsed() >= timeout => {
                return Err(e).with_context(|| format!("connecting to {}", path.display()))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
    };
    stream.set_read_timeout(Some(timeout))?;
    rec.ready()?;
    let mut buf: Vec<u8> = Vec::new();
    loop {
        let mut len = [0u8; 8];
        stream
            .read_exact(&mut len)
            .context("reading a frame length")?;
        let len = usize::try_from(u64::from_le_bytes(len))?;
        buf.resize(len, 0);
        stream.read_exact(&mut buf).context("reading a frame")?;
        let (h, grains, contacts) = decode_frame(&buf)?;
        if h.message == message::END_OF_RUN {
            return Ok(());
        }
        std::hint::black_box((
            grains.last().map(|g| g.mass),
            contacts.last().map(|c| c.dissipation),
        ));
        let t = clock::now_s();
        let ack = rec.frame(h.time, t, || checksum_of(&grains, &contacts) == h.checksum);
        drop((grains, contacts));
        if ack {
            rec.ack()?;
        }
    }
}
