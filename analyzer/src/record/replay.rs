//! [`ReplaySource`]: plays a recording back into a [`Consumer`], as fast as
//! the consumer takes it.
//!
//! Opening reads the run metadata at the start of the file (run id, scene,
//! dimension, schema version) and refuses a recording of another schema
//! version than this build's with a [`SchemaVersionMismatch`] naming both;
//! a missing, non-MCAP or non-grainflow file is an error naming the file.
//!
//! Running makes one linear pass (see the `read` module), its reading
//! (file reads, decompression, CRC checks) on a second thread a few frames
//! ahead of the consumer (`read_recording_ahead`), so that on two cores
//! decoding and analysis overlap: frames are
//! reassembled from their header, grain and contact messages (joined by
//! `frame_index`) and handed over, with the thermo records, in recorded order,
//! which is the order the recording source delivered them. The records are
//! decoded without copying their bytes ([`PackedRecords::decode_borrowed`])
//! and unpacked by one copy of the message bytes into reusable
//! `Vec<GrainRecord>` / `Vec<ContactRecord>` buffers (so they are correctly
//! aligned whatever the alignment of the message data), lent to the consumer
//! as slices.
//!
//! Ending: [`End::EndOfFile`] with `complete: true` for a finalised file; a
//! truncated file (no summary: the recorder was killed, a copy cut short)
//! delivers every complete chunk, i.e. every frame before the cut, prints a
//! warning with the number of frames recovered on stderr and ends with
//! `complete: false`. A finalised file whose frames are not all whole
//! (a frame's header, grain or contact message missing, so the frame is
//! dropped) or whose end record ([`META_END`]) counts other frames than were
//! read ends with `complete: true` but is *incomplete*: a warning naming the
//! file on stderr and [`ReplaySource::incomplete`] say so (`replay` then
//! exits with [`EXIT_TRUNCATED`](super::EXIT_TRUNCATED), as for a truncated
//! file). Corrupted data (a chunk CRC mismatch, an undecodable
//! message) ends the stream too (the consumer's `finish` sees
//! `complete: false`) and is returned as an error naming the file.

use super::error::RecordingError;
use super::read::{corrupted, invalid, read_recording, read_recording_ahead, Item, ReadEnd};
use super::{topics, META_END, META_RUN};
use crate::source::{Consumer, End, Flow, Frame, FrameSource, RunInfo, SourceStats, StreamError};
use grainflow_schemas::proto::{self, PackedRecords};
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, SCHEMA_VERSION};
use prost::Message;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A recording of another schema version than this build reads.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{path}: recorded with schema version {recorded}, this build reads schema version {ours}; {hint}", path = path.display(), hint = if recorded > ours { "the recording is newer: replay it with a newer grainflow" } else { "replay it with the grainflow version that recorded it" })]
pub struct SchemaVersionMismatch {
    /// The recording.
    pub path: PathBuf,
    /// Its schema version.
    pub recorded: u32,
    /// This build's.
    pub ours: u32,
}

/// An opened recording; see the [module doc](self).
pub struct ReplaySource {
    path: PathBuf,
    info: RunInfo,
    metadata: BTreeMap<String, String>,
    /// Print the truncation and incompleteness warnings on stderr (default
    /// true).
    pub warn: bool,
    /// What the last run found missing in a finalised file.
    incomplete: Option<String>,
}

fn decode<M: Message + Default>(
    path: &Path,
    topic: &str,
    data: &[u8],
) -> Result<M, RecordingError> {
    M::decode(data).map_err(|e| corrupted(path, topic, e))
}

fn check_version(path: &Path, recorded: u32) -> Result<(), RecordingError> {
    if recorded != SCHEMA_VERSION {
        return Err(SchemaVersionMismatch {
            path: path.to_path_buf(),
            recorded,
            ours: SCHEMA_VERSION,
        }
        .into());
    }
    Ok(())
}

impl ReplaySource {
    /// Opens the recording at `path` and checks its schema version.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let mut metadata = None;
        let mut first_header = None;
        let end = read_recording(path, |item| {
            Ok(match item {
                Item::Metadata(m) if m.name == META_RUN => {
                    metadata = Some(m.metadata);
                    Flow::Stop
                }
                Item::Message { topic, data, .. } if topic == topics::HEADER => {
                    first_header = Some(decode::<proto::FrameHeader>(path, topic, data)?);
                    Flow::Stop
                }
                _ => Flow::Continue,
            })
        })?;
        let info = if let Some(m) = &metadata {
            let v = m.get("schema_version").ok_or_else(|| {
                invalid(path, "run metadata without a schema version".to_string())
            })?;
            let v: u32 = v.parse().map_err(|_| {
                invalid(
                    path,
                    format!("run metadata: schema version {v:?} is not a number"),
                )
            })?;
            check_version(path, v)?;
            RunInfo {
                run_id: m.get("run_id").cloned().unwrap_or_default(),
                dim: m.get("dim").and_then(|d| d.parse().ok()).unwrap_or(0),
                scene: m.get("scene").cloned().unwrap_or_default(),
                schema_version: v,
                delivery: "recorded".to_string(),
            }
        } else if let Some(h) = &first_header {
            check_version(path, h.schema_version)?;
            RunInfo {
                run_id: h.run_id.clone(),
                dim: h.dim,
                scene: String::new(),
                schema_version: h.schema_version,
                delivery: "recorded".to_string(),
            }
        } else if let ReadEnd::Truncated { reason } = &end {
            return Err(RecordingError::CutBeforeRun {
                path: path.to_path_buf(),
                reason: format!(
                    "truncated before its run metadata or first frame ({reason}): nothing to recover (was the recorder killed as it started?)"
                ),
            });
        } else {
            return Err(invalid(
                path,
                "an MCAP file without grainflow run metadata or frames (not a grainflow recording?)"
                    .to_string(),
            ));
        };
        Ok(ReplaySource {
            path: path.to_path_buf(),
            info,
            metadata: metadata.unwrap_or_default(),
            warn: true,
            incomplete: None,
        })
    }

    /// The recording.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The run as recorded (`delivery` is `recorded`).
    pub fn run_info(&self) -> &RunInfo {
        &self.info
    }

    /// After [`run`](FrameSource::run): what is missing from a recording
    /// that was read to its end (frames dropped as incomplete, or fewer or
    /// more frames than its end record counts); `None` when nothing is.
    pub fn incomplete(&self) -> Option<&str> {
        self.incomplete.as_deref()
    }

    /// The run metadata record (software and schema version, scene text…).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }
}

/// A frame being reassembled.
struct Pending {
    header: FrameHeader,
    grains: bool,
    contacts: bool,
}

impl FrameSource for ReplaySource {
    type Error = RecordingError;

    fn run<C: Consumer + ?Sized>(
        &mut self,
        consumer: &mut C,
    ) -> Result<(End, SourceStats), StreamError<RecordingError, C::Error>> {
        // Spans: the run at `info`, each frame at `trace`.
        let _run = tracing::info_span!("run", run_id = %self.info.run_id).entered();
        let mut stats = SourceStats::default();
        if let Err(e) = consumer.begin(&self.info) {
            let _ = consumer.finish(&End::Stopped, &stats);
            return Err(StreamError::Consumer(e));
        }
        let path = self.path.clone();
        let mut pending: Option<Pending> = None;
        let mut grains: Vec<GrainRecord> = Vec::new();
        let mut contacts: Vec<ContactRecord> = Vec::new();
        let mut last_index: Option<u64> = None;
        let mut consumer_err: Option<C::Error> = None;
        let mut dropped = 0u64;
        let mut orphan: Option<u64> = None;
        let mut end_frames: Option<String> = None;
        self.incomplete = None;
        let flow_of = |r: Result<Flow, C::Error>, err: &mut Option<C::Error>| match r {
            Ok(f) => f,
            Err(e) => {
                *err = Some(e);
                Flow::Stop
            }
        };
        let read = read_recording_ahead(&path, |item| {
            let (topic, data) = match item {
                Item::Message { topic, data, .. } => (topic, data),
                Item::Metadata(m) if m.name == META_END => {
                    end_frames = m.metadata.get("frames").cloned();
                    return Ok(Flow::Continue);
                }
                Item::Metadata(_) => return Ok(Flow::Continue),
            };
            match topic {
                topics::HEADER => {
                    let h = decode::<proto::FrameHeader>(&path, topic, data)?
                        .to_record()
                        .map_err(|e| invalid(&path, e.to_string()))?;
                    check_version(&path, h.schema_version)?;
                    if pending.is_some() {
                        dropped += 1;
                    }
                    pending = Some(Pending {
                        header: h,
                        grains: false,
                        contacts: false,
                    });
                }
                topics::GRAINS | topics::CONTACTS => {
                    let (p, records) = PackedRecords::decode_borrowed(data)
                        .map_err(|e| corrupted(&path, topic, e))?;
                    let Some(pend) = pending
                        .as_mut()
                        .filter(|q| q.header.frame_index == p.frame_index)
                    else {
                        // Records without their header (never written so):
                        // one dropped frame per frame index.
                        if orphan != Some(p.frame_index) {
                            dropped += 1;
                            orphan = Some(p.frame_index);
                        }
                        return Ok(Flow::Continue);
                    };
                    let r = if topic == topics::GRAINS {
                        pend.grains = true;
                        p.unpack_data_into(records, &mut grains)
                    } else {
                        pend.contacts = true;
                        p.unpack_data_into(records, &mut contacts)
                    };
                    r.map_err(|e| invalid(&path, e.to_string()))?;
                    if pend.grains && pend.contacts {
                        let pend = pending.take().expect("checked above");
                        let h = pend.header;
                        if grains.len() as u64 != h.grain_count
                            || contacts.len() as u64 != h.contact_count
                        {
                            return Err(invalid(&path, format!(
                                "frame {}: the header announces {} grains and {} contacts, the recording holds {} and {}",
                                h.frame_index,
                                h.grain_count,
                                h.contact_count,
                                grains.len(),
                                contacts.len()
                            )));
                        }
                        if let Some(l) = last_index {
                            if h.frame_index > l + 1 {
                                stats.missed += h.frame_index - l - 1;
                            }
                        }
                        last_index = Some(h.frame_index);
                        if stats.frames == 0 {
                            stats.first_frame = Some(h.frame_index);
                        }
                        stats.frames += 1;
                        let _frame =
                            tracing::trace_span!("frame", index = h.frame_index, step = h.step)
                                .entered();
                        let r = consumer.frame(&Frame {
                            header: &h,
                            grains: &grains,
                            contacts: &contacts,
                        });
                        return Ok(flow_of(r, &mut consumer_err));
                    }
                }
                topics::THERMO => {
                    let t = decode::<proto::Thermo>(&path, topic, data)?
                        .to_record()
                        .map_err(|e| invalid(&path, e.to_string()))?;
                    stats.thermo += 1;
                    let r = consumer.thermo(&t);
                    return Ok(flow_of(r, &mut consumer_err));
                }
                _ => {}
            }
            Ok(Flow::Continue)
        });
        if pending.is_some() {
            dropped += 1;
        }
        let (end, failure) = match read {
            Ok(ReadEnd::Complete) => {
                let mut missing = Vec::new();
                if dropped > 0 {
                    missing.push(format!(
                        "{dropped} incomplete frame(s) dropped (a header, grain or contact message missing)"
                    ));
                }
                match end_frames.as_deref().map(str::parse::<u64>) {
                    Some(Ok(n)) if n != stats.frames => missing.push(format!(
                        "its end record counts {n} frames, {} were read",
                        stats.frames
                    )),
                    Some(Err(_)) => missing.push(format!(
                        "its end record's frame count {:?} is not a number",
                        end_frames.as_deref().unwrap_or_default()
                    )),
                    _ => {}
                }
                if !missing.is_empty() {
                    let m = missing.join("; ");
                    if self.warn {
                        tracing::warn!(
                            "warning: {} is incomplete: {m}; the results cover the {} complete frames read",
                            self.path.display(),
                            stats.frames
                        );
                    }
                    self.incomplete = Some(m);
                }
                (End::EndOfFile { complete: true }, None)
            }
            Ok(ReadEnd::Stopped) => (End::Stopped, None),
            Ok(ReadEnd::Truncated { reason }) => {
                if self.warn {
                    tracing::warn!(
                        "warning: {} is truncated ({reason}; no summary: was the recorder killed?): recovered {} complete frames and {} thermo records{}",
                        self.path.display(),
                        stats.frames,
                        stats.thermo,
                        if dropped > 0 { format!("; {dropped} incomplete frame(s) dropped") } else { String::new() }
                    );
                }
                (End::EndOfFile { complete: false }, None)
            }
            Err(e) => (
                End::EndOfFile { complete: false },
                Some(RecordingError::ReplayStopped {
                    frames: stats.frames,
                    source: Box::new(e),
                }),
            ),
        };
        let fin = consumer.finish(&end, &stats);
        if let Some(e) = consumer_err {
            return Err(StreamError::Consumer(e));
        }
        if let Some(e) = failure {
            return Err(StreamError::Source(e));
        }
        fin.map_err(StreamError::Consumer)?;
        Ok((end, stats))
    }
}
