//! [`McapRecorder`]: records a frame stream into an MCAP file (layout in the
//! [module doc](super)).
//!
//! Lossless: every frame and thermo record the source delivers is written.
//! Each frame ends its chunk (`flush`, which also flushes the file buffer), so
//! what was recorded survives a SIGKILL of the process up to the last whole
//! frame; [`Consumer::finish`] finalises the file (summary, indexes) whatever
//! ended the stream, including Ctrl-C and SIGTERM, on which the live source
//! ends the stream. Compression (zstd level 1 by default, lz4, none) runs on
//! [`RecordOptions::compression_threads`] threads. The MCAP writer underneath
//! (`super::chunked`) holds one chunk at a time and keeps the summary's chunk
//! indexes in an unlinked temporary file beside the recording, so the
//! recorder's memory does not grow with the frames written.
//!
//! Errors name the file and carry their cause (`No space left on device`).
//! After an error the recorder refuses further writes (the file then reads as
//! a truncated recording); every later call fails with the first error's
//! message, so that error is the one a user sees whatever is called next.
//!
//! An existing file is refused (nothing recorded before is replaced) unless
//! [`RecordOptions::overwrite`] is set.

use super::chunked::{ChunkCompression, ChunkedWriter};
use super::error::RecordingError;
use super::{topics, META_END, META_RUN};
use crate::source::{Consumer, End, Flow, Frame, RunInfo, SourceStats};
use grainflow_schemas::proto::{self, foxglove, names, NumericType, Packed, PackedRecords};
use grainflow_schemas::{FrameHeader, GrainRecord, ThermoRecord, SCHEMA_VERSION};
use mcap::records::{MessageHeader, Metadata};
use prost::Message;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::mem::offset_of;
use std::path::{Path, PathBuf};

/// Chunk compression.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Compression {
    /// zstd (level [`RecordOptions::compression_level`]).
    #[default]
    Zstd,
    /// lz4.
    Lz4,
    /// None.
    None,
}

/// Options of a recording.
#[derive(Clone, Debug)]
pub struct RecordOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// Compression level (zstd: 1 by default; lz4: 0 = default).
    pub compression_level: u32,
    /// zstd worker threads (0: compress in the calling thread). Default 1.
    pub compression_threads: u32,
    /// Also write the grains as `foxglove.PointCloud` (doubles the grain
    /// data in the file).
    pub point_cloud: bool,
    /// The scene file's full text, stored in the run metadata.
    pub scene_text: Option<String>,
    /// When true, [`Consumer::finish`] only ends the current chunk and
    /// records how the stream ended; the caller then adds reports with
    /// [`McapRecorder::write_report`] and finalises with
    /// [`McapRecorder::close`] (or the drop does, ignoring errors).
    pub defer_close: bool,
    /// Replace an existing file at the path (default: refuse it).
    pub overwrite: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions {
            compression: Compression::Zstd,
            compression_level: 1,
            compression_threads: 1,
            point_cloud: false,
            scene_text: None,
            defer_close: false,
            overwrite: false,
        }
    }
}

/// What a recorder wrote.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// Frames written.
    pub frames: u64,
    /// Thermo records written.
    pub thermo: u64,
    /// Raw record bytes of the frames (header + grain + contact records).
    pub raw_bytes: u64,
}

#[derive(Clone, Copy, Debug)]
struct Channels {
    header: u16,
    grains: u16,
    contacts: u16,
    thermo: u16,
    point_cloud: Option<u16>,
    report_schema: u16,
}

/// Records a stream into an MCAP file; see the [module doc](self).
pub struct McapRecorder {
    path: PathBuf,
    opts: RecordOptions,
    writer: Option<ChunkedWriter<BufWriter<File>>>,
    channels: Option<Channels>,
    reports: BTreeMap<String, u16>,
    sequence: u32,
    last_time_ns: u64,
    buf: Vec<u8>,
    stats: RecorderStats,
    /// The first error (its full message), once a write failed.
    failed: Option<String>,
}

/// The error for an existing file where a recording would go.
fn exists(what: &str, path: &Path) -> RecordingError {
    RecordingError::Exists {
        what: what.to_string(),
        path: path.to_path_buf(),
    }
}

/// Refuses an existing file at `path` unless `overwrite`, naming it as the
/// `what` ("recording", "frame log", …): the rule of every output that
/// `--overwrite` governs, checked before a command waits for a run.
pub fn refuse_existing(what: &str, path: &Path, overwrite: bool) -> Result<(), RecordingError> {
    if !overwrite && std::fs::symlink_metadata(path).is_ok() {
        return Err(exists(what, path));
    }
    Ok(())
}

/// `round(time × 1e9)`, 0 for a negative or non-finite time, saturating.
pub fn sim_time_ns(time: f64) -> u64 {
    if time.is_finite() && time > 0.0 {
        let ns = (time * 1e9).round();
        if ns >= u64::MAX as f64 {
            u64::MAX
        } else {
            ns as u64
        }
    } else {
        0
    }
}

impl McapRecorder {
    /// Refuses an existing file at `path` unless `overwrite`: the check a
    /// command makes before it waits for a run (then [`create`](Self::create)
    /// refuses it again, atomically).
    pub fn check_target(path: &Path, overwrite: bool) -> Result<(), RecordingError> {
        refuse_existing("recording", path, overwrite)
    }

    /// Creates the file at `path`; an existing file is an error naming it,
    /// unless [`RecordOptions::overwrite`] (then it is truncated).
    pub fn create(path: &Path, opts: RecordOptions) -> Result<Self, RecordingError> {
        let file = if opts.overwrite {
            File::create(path)
        } else {
            std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(path)
        };
        let file = match file {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(exists("recording", path))
            }
            Err(source) => {
                return Err(RecordingError::Create {
                    path: path.to_path_buf(),
                    source,
                })
            }
        };
        let compression = match opts.compression {
            Compression::Zstd => ChunkCompression::Zstd {
                level: i32::try_from(opts.compression_level).unwrap_or(i32::MAX),
                threads: opts.compression_threads,
            },
            Compression::Lz4 => ChunkCompression::Lz4 {
                level: opts.compression_level,
            },
            Compression::None => ChunkCompression::None,
        };
        // The chunk index records wait for the summary in a temporary file
        // beside the recording (chunked.rs).
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let writer = ChunkedWriter::new(
            BufWriter::with_capacity(1 << 20, file),
            dir,
            compression,
            "grainflow",
            concat!("grainflow-analyzer/", env!("CARGO_PKG_VERSION")),
        )
        .map_err(|source| RecordingError::Start {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(McapRecorder {
            path: path.to_path_buf(),
            opts,
            writer: Some(writer),
            channels: None,
            reports: BTreeMap::new(),
            sequence: 0,
            last_time_ns: 0,
            buf: Vec::new(),
            stats: RecorderStats::default(),
            failed: None,
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What was written so far.
    pub fn stats(&self) -> RecorderStats {
        self.stats
    }

    /// The first error, if a write failed (then every later call fails).
    pub fn failure(&self) -> Option<&str> {
        self.failed.as_deref()
    }

    /// "recording {path}: {what}: {e}" with `e`'s causes (an mcap I/O error
    /// says which: `No space left on device`).
    fn err<E>(&self, what: &'static str, e: E) -> RecordingError
    where
        E: std::error::Error + Send + Sync + 'static,
    {
        RecordingError::Write {
            path: self.path.clone(),
            what,
            source: Box::new(e),
        }
    }

    /// The error of a call after a failed write: the first error again.
    fn earlier(&self, first: &str) -> RecordingError {
        RecordingError::Stopped {
            path: self.path.clone(),
            first: first.to_string(),
        }
    }

    fn writer(&mut self) -> Result<&mut ChunkedWriter<BufWriter<File>>, RecordingError> {
        if let Some(first) = &self.failed {
            return Err(self.earlier(first));
        }
        match self.writer.as_mut() {
            Some(w) => Ok(w),
            None => Err(RecordingError::Closed {
                path: self.path.clone(),
            }),
        }
    }

    fn check<T>(&mut self, what: &'static str, r: std::io::Result<T>) -> Result<T, RecordingError> {
        r.map_err(|e| {
            let e = self.err(what, e);
            self.failed.get_or_insert_with(|| e.chain());
            e
        })
    }

    fn add_channels(&mut self) -> Result<Channels, RecordingError> {
        if let Some(c) = self.channels {
            return Ok(c);
        }
        let fds = proto::FILE_DESCRIPTOR_SET;
        let no_meta = BTreeMap::new();
        let point_cloud = self.opts.point_cloud;
        let w = self.writer()?;
        let r = (|| -> std::io::Result<Channels> {
            let header_s = w.add_schema(names::FRAME_HEADER, "protobuf", fds)?;
            let packed_s = w.add_schema(names::PACKED_RECORDS, "protobuf", fds)?;
            let thermo_s = w.add_schema(names::THERMO, "protobuf", fds)?;
            let report_s = w.add_schema(names::REPORT, "protobuf", fds)?;
            let header = w.add_channel(header_s, topics::HEADER, "protobuf", &no_meta)?;
            let grains = w.add_channel(packed_s, topics::GRAINS, "protobuf", &no_meta)?;
            let contacts = w.add_channel(packed_s, topics::CONTACTS, "protobuf", &no_meta)?;
            let thermo = w.add_channel(thermo_s, topics::THERMO, "protobuf", &no_meta)?;
            let point_cloud = if point_cloud {
                let s = w.add_schema(names::POINT_CLOUD, "protobuf", fds)?;
                Some(w.add_channel(s, topics::POINT_CLOUD, "protobuf", &no_meta)?)
            } else {
                None
            };
            Ok(Channels {
                header,
                grains,
                contacts,
                thermo,
                point_cloud,
                report_schema: report_s,
            })
        })();
        let c = self.check("adding the channels", r)?;
        self.channels = Some(c);
        Ok(c)
    }

    fn time_ns(&mut self, time: f64) -> u64 {
        self.last_time_ns = self.last_time_ns.max(sim_time_ns(time));
        self.last_time_ns
    }

    /// Encodes `msg` and writes it on `channel` at `log_time`.
    fn put(
        &mut self,
        channel: u16,
        log_time: u64,
        msg: &impl Message,
    ) -> Result<(), RecordingError> {
        self.buf.clear();
        let r = msg.encode(&mut self.buf);
        r.map_err(|e| self.err("encoding a message", e))?;
        self.put_encoded(channel, log_time)
    }

    /// Encodes `records` of the frame `h` as [`PackedRecords`] straight into
    /// `self.buf` and writes them on `channel` at `log_time`.
    fn put_packed<T: Packed>(
        &mut self,
        channel: u16,
        log_time: u64,
        h: &FrameHeader,
        records: &[T],
    ) -> Result<(), RecordingError> {
        self.buf.clear();
        PackedRecords::encode_packed(h.frame_index, h.step, records, &mut self.buf);
        self.put_encoded(channel, log_time)
    }

    /// Writes the message already encoded in `self.buf`.
    fn put_encoded(&mut self, channel: u16, log_time: u64) -> Result<(), RecordingError> {
        let buf = std::mem::take(&mut self.buf);
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let w = self.writer()?;
        let r = w.write_message(&header, &buf);
        self.buf = buf;
        self.check("writing a message", r)
    }

    fn metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        let w = self.writer()?;
        let r = w.write_metadata(&Metadata {
            name: name.to_string(),
            metadata,
        });
        self.check("writing metadata", r)
    }

    /// Adds an analyzer report (`name`: `profiles`, `summary` or another
    /// `[A-Za-z0-9_-]` name) as a `grainflow.Report` message on topic
    /// `/grainflow/<name>`, at the time of the last frame. Before
    /// [`close`](Self::close) (see [`RecordOptions::defer_close`]).
    pub fn write_report(
        &mut self,
        name: &str,
        json: &serde_json::Value,
    ) -> Result<(), RecordingError> {
        let valid = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            && !topics::FRAME_CHANNELS
                .iter()
                .any(|t| topics::report_name(t) == name);
        if !valid {
            return Err(RecordingError::ReportName {
                path: self.path.clone(),
                name: name.to_string(),
            });
        }
        let c = self.add_channels()?;
        let channel = match self.reports.get(name) {
            Some(&id) => id,
            None => {
                let topic = format!("{}{name}", topics::REPORT_PREFIX);
                let w = self.writer()?;
                let r = w.add_channel(c.report_schema, &topic, "protobuf", &BTreeMap::new());
                let id = self.check("adding a report channel", r)?;
                self.reports.insert(name.to_string(), id);
                id
            }
        };
        let msg = proto::Report {
            name: name.to_string(),
            json: serde_json::to_string(json).map_err(|e| self.err("serialising a report", e))?,
        };
        let t = self.last_time_ns;
        self.put(channel, t, &msg)?;
        let r = self.writer()?.flush();
        self.check("flushing", r)
    }

    /// Finalises the file (summary, indexes) if not done yet. Idempotent.
    pub fn close(&mut self) -> Result<(), RecordingError> {
        if let Some(first) = &self.failed {
            self.writer = None;
            return Err(self.earlier(first));
        }
        if let Some(mut w) = self.writer.take() {
            let r = w.finish();
            self.check("writing the summary", r)?;
            let mut inner = w.into_inner();
            let r = std::io::Write::flush(&mut inner);
            if let Err(e) = r {
                let e = self.err("flushing", e);
                self.failed = Some(e.chain());
                return Err(e);
            }
        }
        Ok(())
    }

    fn point_cloud(&self, h_time: f64, grains: &[GrainRecord]) -> foxglove::PointCloud {
        let f = |name: &str, offset: usize, t: NumericType| foxglove::PackedElementField {
            name: name.to_string(),
            offset: offset as u32,
            r#type: t as i32,
        };
        let p = offset_of!(GrainRecord, position);
        let v = offset_of!(GrainRecord, velocity);
        let w = offset_of!(GrainRecord, angular_velocity);
        use NumericType::{Float64, Uint32};
        let secs = h_time.max(0.0).floor();
        foxglove::PointCloud {
            timestamp: Some(foxglove::Timestamp {
                seconds: secs as i64,
                nanos: ((h_time.max(0.0) - secs) * 1e9).round().min(999_999_999.0) as i32,
            }),
            frame_id: "grainflow".to_string(),
            pose: None,
            point_stride: std::mem::size_of::<GrainRecord>() as u32,
            fields: vec![
                f("x", p, Float64),
                f("y", p + 8, Float64),
                f("z", p + 16, Float64),
                f("id", offset_of!(GrainRecord, id), Uint32),
                f("kind", offset_of!(GrainRecord, kind), Uint32),
                f("radius", offset_of!(GrainRecord, radius), Float64),
                f("mass", offset_of!(GrainRecord, mass), Float64),
                f("vx", v, Float64),
                f("vy", v + 8, Float64),
                f("vz", v + 16, Float64),
                f("wx", w, Float64),
                f("wy", w + 8, Float64),
                f("wz", w + 16, Float64),
            ],
            data: bytemuck::cast_slice(grains).to_vec(),
        }
    }
}

impl Drop for McapRecorder {
    fn drop(&mut self) {
        if self.writer.is_some() && self.failed.is_none() {
            if let Err(e) = self.close() {
                tracing::warn!("warning: {}", e.chain());
            }
        }
    }
}

impl Consumer for McapRecorder {
    type Error = RecordingError;

    fn begin(&mut self, info: &RunInfo) -> Result<(), RecordingError> {
        self.add_channels()?;
        let mut m = BTreeMap::new();
        m.insert(
            "software_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        m.insert("schema_version".to_string(), SCHEMA_VERSION.to_string());
        m.insert("run_id".to_string(), info.run_id.clone());
        m.insert("scene".to_string(), info.scene.clone());
        m.insert("dim".to_string(), info.dim.to_string());
        m.insert("delivery".to_string(), info.delivery.clone());
        m.insert(
            "time_unit".to_string(),
            "log_time = round(simulation time x 1e9); 1 simulation time unit shows as 1 s"
                .to_string(),
        );
        if let Some(t) = &self.opts.scene_text {
            m.insert("scene_text".to_string(), t.clone());
        }
        if info.schema_version != 0 && info.schema_version != SCHEMA_VERSION {
            return Err(RecordingError::SourceSchema {
                path: self.path.clone(),
                theirs: info.schema_version,
                ours: SCHEMA_VERSION,
            });
        }
        self.metadata(META_RUN, m)
    }

    fn frame(&mut self, f: &Frame<'_>) -> Result<Flow, RecordingError> {
        let c = self.add_channels()?;
        let h = f.header;
        let t = self.time_ns(h.time);
        self.put(c.header, t, &proto::FrameHeader::from(h))?;
        // The records go from the frame into the message buffer once.
        self.put_packed(c.grains, t, h, f.grains)?;
        self.put_packed(c.contacts, t, h, f.contacts)?;
        if let Some(pc) = c.point_cloud {
            let msg = self.point_cloud(h.time, f.grains);
            self.put(pc, t, &msg)?;
        }
        let r = self.writer()?.flush();
        self.check("ending a chunk", r)?;
        self.stats.frames += 1;
        self.stats.raw_bytes += (std::mem::size_of_val(h)
            + std::mem::size_of_val(f.grains)
            + std::mem::size_of_val(f.contacts)) as u64;
        Ok(Flow::Continue)
    }

    fn thermo(&mut self, rec: &ThermoRecord) -> Result<Flow, RecordingError> {
        let c = self.add_channels()?;
        let t = self.time_ns(rec.time);
        self.put(c.thermo, t, &proto::Thermo::from(rec))?;
        self.stats.thermo += 1;
        Ok(Flow::Continue)
    }

    fn finish(&mut self, end: &End, stats: &SourceStats) -> Result<(), RecordingError> {
        if self.writer.is_none() || self.failed.is_some() {
            return self.close();
        }
        let mut m = BTreeMap::new();
        let (kind, step, reason) = match end {
            End::Marker { step, reason } => ("marker", Some(*step), reason.clone()),
            End::PublisherLost { last_step } => ("publisher_lost", *last_step, String::new()),
            End::Stopped => ("stopped", None, String::new()),
            End::EndOfFile { complete } => (
                "end_of_file",
                None,
                if *complete { "complete" } else { "truncated" }.to_string(),
            ),
        };
        m.insert("end".to_string(), kind.to_string());
        if let Some(s) = step {
            m.insert("step".to_string(), s.to_string());
        }
        m.insert("reason".to_string(), reason);
        m.insert("frames".to_string(), self.stats.frames.to_string());
        m.insert("thermo".to_string(), self.stats.thermo.to_string());
        m.insert("source_frames".to_string(), stats.frames.to_string());
        m.insert("missed".to_string(), stats.missed.to_string());
        if let Some(f) = stats.first_frame {
            m.insert("first_frame".to_string(), f.to_string());
        }
        m.insert("thermo_missed".to_string(), stats.thermo_missed.to_string());
        self.metadata(META_END, m)?;
        let r = self.writer()?.flush();
        self.check("flushing", r)?;
        if self.opts.defer_close {
            Ok(())
        } else {
            self.close()
        }
    }
}
