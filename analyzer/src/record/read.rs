//! One linear pass over a recording, shared by replay and `info`.
//!
//! Reads the file front to back through mcap's sans-io `LinearReader` with a
//! bounded buffer (memory scales with one chunk, not the file). Every chunk's
//! CRC is checked before any of its messages is handed out, so a chunk is
//! delivered whole or not at all. The pass ends:
//! * [`ReadEnd::Complete`]: at the end magic of a finalised file;
//! * [`ReadEnd::Truncated`]: the file ends inside a record (a recorder
//!   killed mid-write, a copy cut short): everything before the cut record
//!   was delivered;
//! * [`ReadEnd::Stopped`]: the callback asked to stop;
//! * an error naming the file: not an MCAP file, or corrupted data (a CRC
//!   mismatch, an unparsable record, a failed decompression), or not a
//!   grainflow recording (a channel of a grainflow topic whose message
//!   encoding or schema is not grainflow's: a foreign MCAP file that happens
//!   to use the same topic names).

use super::error::RecordingError;
use super::topics;
use crate::source::Flow;
use grainflow_schemas::proto::names;
use mcap::records::{Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::McapError;
use std::collections::HashMap;
use std::fs::File;
use std::io::Read;
use std::path::Path;
use std::sync::mpsc;
use std::sync::Arc;

/// The error for a message on `topic` of the recording `path` that does not
/// decode: "{path}: corrupted message on {topic}: {e}".
pub(crate) fn corrupted(path: &Path, topic: &str, e: impl std::fmt::Display) -> RecordingError {
    RecordingError::Corrupted {
        path: path.to_path_buf(),
        topic: topic.to_string(),
        detail: e.to_string(),
    }
}

/// "{path}: {reason}".
pub(crate) fn invalid(path: &Path, reason: String) -> RecordingError {
    RecordingError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}

/// The protobuf message a grainflow recording carries on `topic`, for the
/// topics the readers decode (`None`: another topic, not checked).
fn expected_schema(topic: &str) -> Option<&'static str> {
    match topic {
        topics::HEADER => Some(names::FRAME_HEADER),
        topics::GRAINS | topics::CONTACTS => Some(names::PACKED_RECORDS),
        topics::THERMO => Some(names::THERMO),
        topics::POINT_CLOUD => Some(names::POINT_CLOUD),
        _ => None,
    }
}

/// Refuses a channel on a grainflow topic that does not carry grainflow's
/// protobuf message (`schema`: the channel's schema name and encoding, if
/// it has one).
fn check_channel(
    path: &Path,
    topic: &str,
    message_encoding: &str,
    schema: Option<&(String, String)>,
) -> Result<(), RecordingError> {
    let Some(want) = expected_schema(topic) else {
        return Ok(());
    };
    let ok = message_encoding == "protobuf"
        && schema.is_some_and(|(name, enc)| name == want && enc == "protobuf");
    if !ok {
        let schema = match schema {
            Some((name, enc)) => format!("schema {name:?} ({enc})"),
            None => "no schema".to_string(),
        };
        return Err(invalid(path, format!(
            "not a grainflow recording: channel {topic} has message encoding {message_encoding:?} and {schema}; a grainflow recording carries protobuf {want} messages there"
        )));
    }
    Ok(())
}

/// One item of the pass.
pub(crate) enum Item<'a> {
    /// A metadata record.
    Metadata(Metadata),
    /// A message on `topic`.
    Message {
        topic: &'a str,
        log_time: u64,
        data: &'a [u8],
    },
}

/// How a pass ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum ReadEnd {
    Complete,
    Truncated { reason: String },
    Stopped,
}

/// Reads `path` front to back, calling `f` for every metadata record and
/// message, in file order.
pub(crate) fn read_recording(
    path: &Path,
    mut f: impl FnMut(Item<'_>) -> Result<Flow, RecordingError>,
) -> Result<ReadEnd, RecordingError> {
    let mut file = File::open(path).map_err(|source| RecordingError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let file_len = file.metadata().map(|m| m.len()).unwrap_or(0);
    // A chunk (or record) is never larger than the file, and a chunk
    // decompresses to at most 256× its size here: a length field beyond that
    // is corruption, refused before any allocation.
    let limit = usize::try_from(file_len.saturating_mul(256).max(64 << 20)).unwrap_or(usize::MAX);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_record_length_limit(limit),
    );
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut schemas: HashMap<u16, (String, String)> = HashMap::new();
    let mut bytes_read: u64 = 0;
    let mut seen_header = false;
    let fail = |e: McapError,
                bytes_read: u64,
                seen_header: bool|
     -> Result<ReadEnd, RecordingError> {
        match e {
            McapError::UnexpectedEof if seen_header => Ok(ReadEnd::Truncated {
                reason: format!("the file ends inside a record after {bytes_read} bytes"),
            }),
            // A writer killed while writing its last chunk, where that chunk
            // was streamed after a placeholder header whose lengths and CRC
            // are filled in when the chunk ends (mcap's own writer does so;
            // grainflow's recorder writes a chunk whole, so its killed
            // chunks end the file inside a record, above): the killed
            // chunk's records end early, wherever in the file the reader is
            // when it notices (a damaged chunk that was finished fails its
            // CRC first: chunk CRCs are validated before its records are
            // read).
            McapError::UnexpectedEoc if seen_header => Ok(ReadEnd::Truncated {
                reason: format!(
                    "the last chunk is incomplete after {bytes_read} of {file_len} bytes (a recorder stopped while writing it)"
                ),
            }),
            McapError::UnexpectedEof if !seen_header => Err(invalid(
                path,
                format!(
                    "not an MCAP file (only {bytes_read} bytes, shorter than an MCAP header)"
                ),
            )),
            McapError::BadMagic => Err(invalid(
                path,
                format!(
                    "not an MCAP file (it does not start with the MCAP magic bytes{})",
                    if seen_header {
                        " or its end magic is damaged"
                    } else {
                        ""
                    }
                ),
            )),
            e => Err(invalid(
                path,
                format!("corrupted MCAP data (after {bytes_read} bytes read): {e}"),
            )),
        }
    };
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(ev) => ev,
            Err(e) => return fail(e, bytes_read, seen_header),
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let buf = reader.insert(need);
                let n = loop {
                    match file.read(buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(error) => {
                            return Err(RecordingError::Read {
                                path: path.to_path_buf(),
                                error,
                            })
                        }
                    }
                };
                bytes_read += n as u64;
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => {
                let rec = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => return fail(e, bytes_read, seen_header),
                };
                let flow = match rec {
                    Record::Header(_) => {
                        seen_header = true;
                        Flow::Continue
                    }
                    Record::Schema { header, .. } => {
                        schemas.insert(header.id, (header.name, header.encoding));
                        Flow::Continue
                    }
                    Record::Channel(c) => {
                        check_channel(
                            path,
                            &c.topic,
                            &c.message_encoding,
                            schemas.get(&c.schema_id),
                        )?;
                        topics.insert(c.id, c.topic);
                        Flow::Continue
                    }
                    Record::Metadata(m) => f(Item::Metadata(m))?,
                    Record::Message { header, data } => {
                        let Some(topic) = topics.get(&header.channel_id) else {
                            return Err(invalid(
                                path,
                                format!(
                                    "corrupted MCAP data: a message on unknown channel {}",
                                    header.channel_id
                                ),
                            ));
                        };
                        f(Item::Message {
                            topic,
                            log_time: header.log_time,
                            data: &data,
                        })?
                    }
                    _ => Flow::Continue,
                };
                if flow == Flow::Stop {
                    return Ok(ReadEnd::Stopped);
                }
            }
        }
    }
    Ok(ReadEnd::Complete)
}

/// Messages [`read_recording_ahead`]'s reader thread may hold ready (a few
/// frames' worth: each frame is a header, a grain and a contact message).
const AHEAD: usize = 16;

/// An [`Item`] owned, to cross threads.
enum OwnedItem {
    Metadata(Metadata),
    Message {
        topic: Arc<str>,
        log_time: u64,
        data: Vec<u8>,
    },
}

/// [`read_recording`] with the reading (file reads, decompression, CRC
/// checks) on a second thread, up to [`AHEAD`] messages ahead of `f`,
/// which runs on the calling thread: the same items in the same order, the
/// same end and the same errors. The reader only hands out the messages of
/// a chunk whose CRC it has checked, as [`read_recording`] does; when `f`
/// stops or fails, what the reader had read ahead is dropped, and an error
/// the reader met there is not reported (`f` never saw its chunk).
pub(crate) fn read_recording_ahead(
    path: &Path,
    mut f: impl FnMut(Item<'_>) -> Result<Flow, RecordingError>,
) -> Result<ReadEnd, RecordingError> {
    let (items, received) = mpsc::sync_channel::<OwnedItem>(AHEAD);
    // Message buffers back to the reader, so that they are reused.
    let (spent, buffers) = mpsc::channel::<Vec<u8>>();
    std::thread::scope(|scope| {
        let reader = scope.spawn(move || {
            let mut names: Vec<Arc<str>> = Vec::new();
            read_recording(path, |item| {
                let owned = match item {
                    Item::Metadata(m) => OwnedItem::Metadata(m),
                    Item::Message {
                        topic,
                        log_time,
                        data,
                    } => {
                        let topic = match names.iter().find(|n| &***n == topic) {
                            Some(n) => n.clone(),
                            None => {
                                names.push(Arc::from(topic));
                                names[names.len() - 1].clone()
                            }
                        };
                        let mut buf = buffers.try_recv().unwrap_or_default();
                        buf.clear();
                        buf.extend_from_slice(data);
                        OwnedItem::Message {
                            topic,
                            log_time,
                            data: buf,
                        }
                    }
                };
                // The receiving end gone: `f` stopped or failed.
                Ok(if items.send(owned).is_ok() {
                    Flow::Continue
                } else {
                    Flow::Stop
                })
            })
        });
        let mut outcome = None;
        for item in received.iter() {
            let (flow, buf) = match item {
                OwnedItem::Metadata(m) => (f(Item::Metadata(m)), None),
                OwnedItem::Message {
                    topic,
                    log_time,
                    data,
                } => {
                    let flow = f(Item::Message {
                        topic: &topic,
                        log_time,
                        data: &data,
                    });
                    (flow, Some(data))
                }
            };
            match flow {
                Ok(Flow::Continue) => {
                    if let Some(b) = buf {
                        let _ = spent.send(b);
                    }
                }
                Ok(Flow::Stop) => {
                    outcome = Some(Ok(ReadEnd::Stopped));
                    break;
                }
                Err(e) => {
                    outcome = Some(Err(e));
                    break;
                }
            }
        }
        // A reader blocked on a full channel now fails to send and stops.
        drop(received);
        let read = reader
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        outcome.unwrap_or(read)
    })
}
