//! [`ChunkedWriter`]: the MCAP writer of [`McapRecorder`](super::McapRecorder),
//! whose memory does not grow with the file.
//!
//! The recorder ends a chunk after every frame ([`ChunkedWriter::flush`]):
//! the chunk is compressed in memory and written whole with its message
//! indexes, then the file buffer is flushed, so a recorder killed at any
//! moment leaves every earlier frame readable: the file ends at most inside
//! the chunk (or the message indexes) being written. The summary of a finished file holds one
//! chunk index record per chunk (the chunk's offset, times, sizes and the
//! offsets of its message indexes: about 110 bytes for a frame's chunk).
//! mcap's own `Writer` keeps them all in memory until it writes the summary,
//! whatever its `emit_chunk_indexes` option says (about 270 bytes a chunk with
//! their maps and the vector's slack); this writer appends each one,
//! serialised, to an unlinked temporary file in the recording's directory
//! (created after the first chunk was flushed, so a write error of the
//! recording itself comes first) and copies them into the summary when the
//! file is finished. The temporary file has no name: it vanishes with the
//! writer, also when the process is killed.
//!
//! What the writer holds is bounded by the largest chunk and the number of
//! channels and metadata records: the open chunk's records (uncompressed, in
//! memory, compressed when the chunk ends), the compressed chunk, its message
//! index entries, the schemas and channels, a message count per channel and
//! one metadata index entry per metadata record.
//!
//! Otherwise it writes what mcap's `Writer` (0.26, default options, no chunk
//! size limit) writes for the same calls, record for record, so every MCAP
//! reader reads the file as before: schemas and channels inside the open
//! chunk (one is opened for them), metadata outside chunks (ending the open
//! chunk), a message index record per channel after each chunk, chunk and data
//! section CRCs, and a summary of the schemas, channels, statistics, chunk
//! indexes and metadata indexes with its offsets, footer and CRC. With
//! compression `none` the bytes are the same (a unit test compares them);
//! zstd and lz4 compress each chunk in one call instead of streaming it, so
//! their compressed bytes may differ (zstd picks its parameters from the
//! chunk's size: a chunk of a few hundred bytes comes out about 7 bytes
//! larger, a chunk of a megabyte the same). Schemas and channels are not
//! deduplicated (the recorder adds each once). After an I/O error the file
//! is left as far as it got and the writer must not be used again (the
//! recorder refuses every later call).

use binrw::BinWrite;
use mcap::records::{
    self, op, ChunkHeader, ChunkIndex, DataEnd, MessageHeader, MessageIndex, MessageIndexEntry,
    Metadata, MetadataIndex, SchemaHeader, Statistics, SummaryOffset,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Cursor, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// How chunks are compressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ChunkCompression {
    /// Stored as they are (compression `""`).
    None,
    /// zstd at `level` (0: zstd's default) with `threads` worker threads
    /// (0: in the calling thread).
    Zstd { level: i32, threads: u32 },
    /// lz4 frames at `level` (0: lz4's default), without block checksums
    /// (the chunk CRC covers the data), as mcap's writer makes them.
    Lz4 { level: u32 },
}

enum Compressor {
    None,
    Zstd(Box<zstd::bulk::Compressor<'static>>),
    Lz4 { level: u32 },
}

impl Compressor {
    fn new(c: ChunkCompression) -> io::Result<Self> {
        Ok(match c {
            ChunkCompression::None => Compressor::None,
            ChunkCompression::Zstd { level, threads } => {
                let mut z = zstd::bulk::Compressor::new(level)?;
                z.set_parameter(zstd::zstd_safe::CParameter::NbWorkers(threads))?;
                // No content size in the frame header, as in mcap's
                // streamed chunks: the chunk header has it.
                z.set_parameter(zstd::zstd_safe::CParameter::ContentSizeFlag(false))?;
                Compressor::Zstd(Box::new(z))
            }
            ChunkCompression::Lz4 { level } => Compressor::Lz4 { level },
        })
    }

    /// The chunk record's `compression` field.
    fn name(&self) -> &'static str {
        match self {
            Compressor::None => "",
            Compressor::Zstd(_) => "zstd",
            Compressor::Lz4 { .. } => "lz4",
        }
    }

    /// `src` compressed into `dst` (replacing its contents); `false` for
    /// no compression (`dst` untouched: the chunk is stored as it is).
    fn compress(&mut self, src: &[u8], dst: &mut Vec<u8>) -> io::Result<bool> {
        dst.clear();
        match self {
            Compressor::None => return Ok(false),
            Compressor::Zstd(z) => {
                dst.reserve(zstd::zstd_safe::compress_bound(src.len()));
                z.compress_to_buffer(src, dst)?;
            }
            Compressor::Lz4 { level } => {
                let mut e = lz4::EncoderBuilder::new()
                    .level(*level)
                    .block_checksum(lz4::liblz4::BlockChecksum::NoBlockChecksum)
                    .build(std::mem::take(dst))?;
                e.write_all(src)?;
                let (buf, r) = e.finish();
                *dst = buf;
                r?;
            }
        }
        Ok(true)
    }
}

/// The output stream with the bytes written so far and the CRC of the
/// current section (data, then summary).
struct Out<W: Write> {
    w: W,
    position: u64,
    crc: crc32fast::Hasher,
}

impl<W: Write> Out<W> {
    fn put(&mut self, b: &[u8]) -> io::Result<()> {
        self.w.write_all(b)?;
        self.crc.update(b);
        self.position += b.len() as u64;
        Ok(())
    }

    /// The CRC so far; the next section's starts from nothing.
    fn take_crc(&mut self) -> u32 {
        std::mem::take(&mut self.crc).finalize()
    }
}

/// The chunk index records, serialised, in an unlinked temporary file.
struct IndexSpill {
    /// Where the file is created (the recording's directory).
    dir: PathBuf,
    file: Option<BufWriter<File>>,
    /// Bytes written to it.
    len: u64,
}

impl IndexSpill {
    fn push(&mut self, record: &[u8]) -> io::Result<()> {
        let f = match &mut self.file {
            Some(f) => f,
            None => {
                let f = tempfile::tempfile_in(&self.dir).map_err(|e| {
                    io::Error::new(
                        e.kind(),
                        format!(
                            "creating the temporary chunk index file in {}: {e}",
                            self.dir.display()
                        ),
                    )
                })?;
                self.file.insert(BufWriter::with_capacity(64 << 10, f))
            }
        };
        f.write_all(record)?;
        self.len += record.len() as u64;
        Ok(())
    }

    /// Copies the records into `out` and closes the file.
    fn copy_to<W: Write>(&mut self, out: &mut Out<W>) -> io::Result<()> {
        let Some(f) = self.file.take() else {
            return Ok(());
        };
        let mut f = f.into_inner().map_err(|e| e.into_error())?;
        f.seek(SeekFrom::Start(0))?;
        let mut buf = vec![0u8; 64 << 10];
        let mut copied = 0u64;
        loop {
            let n = match f.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            out.put(&buf[..n])?;
            copied += n as u64;
        }
        if copied != self.len {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                format!(
                    "the temporary chunk index file holds {copied} of the {} bytes written to it",
                    self.len
                ),
            ));
        }
        Ok(())
    }
}

/// A schema as the summary repeats it.
struct SchemaRecord {
    header: SchemaHeader,
    data: Vec<u8>,
}

/// Writes an MCAP file front to back, a chunk per [`flush`](Self::flush);
/// see the [module doc](self).
pub(crate) struct ChunkedWriter<W: Write> {
    out: Out<W>,
    compressor: Compressor,
    /// Whether a chunk is open (it may hold only schemas and channels).
    chunk_open: bool,
    /// The open chunk's records, uncompressed.
    chunk: Vec<u8>,
    /// First and last log time of the open chunk's messages.
    chunk_times: Option<(u64, u64)>,
    /// The open chunk's message index entries, by channel id.
    chunk_entries: Vec<Vec<MessageIndexEntry>>,
    /// The last chunk compressed.
    compressed: Vec<u8>,
    /// A record being serialised.
    record: Vec<u8>,
    /// The last chunk's chunk index record, until it is stored (after the
    /// chunk was flushed: an error of the recording's own writes comes
    /// first).
    pending_index: Vec<u8>,
    schemas: Vec<SchemaRecord>,
    channels: Vec<records::Channel>,
    message_counts: BTreeMap<u16, u64>,
    message_times: Option<(u64, u64)>,
    chunk_count: u64,
    metadata_indexes: Vec<MetadataIndex>,
    chunk_indexes: IndexSpill,
    finished: bool,
}

/// Serialises `body` as a record with `opcode` into `buf` (replacing its
/// contents).
fn record_into<T>(buf: &mut Vec<u8>, opcode: u8, body: &T) -> io::Result<()>
where
    T: for<'a> BinWrite<Args<'a> = ()>,
{
    buf.clear();
    buf.push(opcode);
    buf.extend_from_slice(&[0; 8]);
    let mut c = Cursor::new(&mut *buf);
    c.set_position(9);
    body.write_le_args(&mut c, ()).map_err(io::Error::other)?;
    let len = (buf.len() - 9) as u64;
    buf[1..9].copy_from_slice(&len.to_le_bytes());
    Ok(())
}

/// Extends a time range by `t`.
fn widen(r: &mut Option<(u64, u64)>, t: u64) {
    *r = Some(match *r {
        None => (t, t),
        Some((a, b)) => (a.min(t), b.max(t)),
    });
}

impl<W: Write> ChunkedWriter<W> {
    /// Starts the file on `w` (the magic and the header record: `profile`,
    /// `library`). Chunk index records are kept in a temporary file created
    /// in `spill_dir` at the first chunk.
    pub(crate) fn new(
        w: W,
        spill_dir: &Path,
        compression: ChunkCompression,
        profile: &str,
        library: &str,
    ) -> io::Result<Self> {
        let mut s = ChunkedWriter {
            out: Out {
                w,
                position: 0,
                crc: crc32fast::Hasher::new(),
            },
            compressor: Compressor::new(compression)?,
            chunk_open: false,
            chunk: Vec::new(),
            chunk_times: None,
            chunk_entries: Vec::new(),
            compressed: Vec::new(),
            record: Vec::new(),
            pending_index: Vec::new(),
            schemas: Vec::new(),
            channels: Vec::new(),
            message_counts: BTreeMap::new(),
            message_times: None,
            chunk_count: 0,
            metadata_indexes: Vec::new(),
            chunk_indexes: IndexSpill {
                dir: spill_dir.to_path_buf(),
                file: None,
                len: 0,
            },
            finished: false,
        };
        s.out.put(mcap::MAGIC)?;
        let header = records::Header {
            profile: profile.to_string(),
            library: library.to_string(),
        };
        record_into(&mut s.record, op::HEADER, &header)?;
        s.out.put(&s.record)?;
        Ok(s)
    }

    fn check_open(&self) -> io::Result<()> {
        if self.finished {
            return Err(io::Error::other("the MCAP file is already finished"));
        }
        Ok(())
    }

    /// Adds a schema (written into the open chunk, one is opened if none
    /// is) and returns its id (1, 2, …).
    pub(crate) fn add_schema(
        &mut self,
        name: &str,
        encoding: &str,
        data: &[u8],
    ) -> io::Result<u16> {
        self.check_open()?;
        let id = u16::try_from(self.schemas.len() + 1)
            .map_err(|_| io::Error::other("too many schemas (65535 at most)"))?;
        let header = SchemaHeader {
            id,
            name: name.to_string(),
            encoding: encoding.to_string(),
        };
        // The schema record: its header, then the data as a u32-prefixed
        // byte array.
        record_into(&mut self.record, op::SCHEMA, &header)?;
        let data_len =
            u32::try_from(data.len()).map_err(|_| io::Error::other("schema data over 4 GiB"))?;
        self.record.extend_from_slice(&data_len.to_le_bytes());
        self.record.extend_from_slice(data);
        let len = (self.record.len() - 9) as u64;
        self.record[1..9].copy_from_slice(&len.to_le_bytes());
        self.chunk_open = true;
        self.chunk.extend_from_slice(&self.record);
        self.schemas.push(SchemaRecord {
            header,
            data: data.to_vec(),
        });
        Ok(id)
    }

    /// Adds a channel of the schema `schema_id` (0: none; written into the
    /// open chunk) and returns its id (1, 2, …).
    pub(crate) fn add_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> io::Result<u16> {
        self.check_open()?;
        if usize::from(schema_id) > self.schemas.len() {
            return Err(io::Error::other(format!(
                "channel {topic}: unknown schema {schema_id}"
            )));
        }
        let id = u16::try_from(self.channels.len() + 1)
            .map_err(|_| io::Error::other("too many channels (65535 at most)"))?;
        let channel = records::Channel {
            id,
            schema_id,
            topic: topic.to_string(),
            message_encoding: message_encoding.to_string(),
            metadata: metadata.clone(),
        };
        record_into(&mut self.record, op::CHANNEL, &channel)?;
        self.chunk_open = true;
        self.chunk.extend_from_slice(&self.record);
        self.channels.push(channel);
        Ok(id)
    }

    /// Appends a message on an added channel to the open chunk (one is
    /// opened if none is).
    pub(crate) fn write_message(&mut self, h: &MessageHeader, data: &[u8]) -> io::Result<()> {
        self.check_open()?;
        let ch = usize::from(h.channel_id);
        if ch == 0 || ch > self.channels.len() {
            return Err(io::Error::other(format!(
                "a message on unknown channel {}",
                h.channel_id
            )));
        }
        widen(&mut self.message_times, h.log_time);
        widen(&mut self.chunk_times, h.log_time);
        *self.message_counts.entry(h.channel_id).or_insert(0) += 1;
        if self.chunk_entries.len() <= ch {
            self.chunk_entries.resize_with(ch + 1, Vec::new);
        }
        self.chunk_entries[ch].push(MessageIndexEntry {
            log_time: h.log_time,
            offset: self.chunk.len() as u64,
        });
        self.chunk_open = true;
        let c = &mut self.chunk;
        c.push(op::MESSAGE);
        c.extend_from_slice(&(22 + data.len() as u64).to_le_bytes());
        c.extend_from_slice(&h.channel_id.to_le_bytes());
        c.extend_from_slice(&h.sequence.to_le_bytes());
        c.extend_from_slice(&h.log_time.to_le_bytes());
        c.extend_from_slice(&h.publish_time.to_le_bytes());
        c.extend_from_slice(data);
        Ok(())
    }

    /// Writes a metadata record outside chunks (ending the open chunk).
    pub(crate) fn write_metadata(&mut self, m: &Metadata) -> io::Result<()> {
        self.check_open()?;
        self.end_chunk()?;
        self.store_index()?;
        let offset = self.out.position;
        record_into(&mut self.record, op::METADATA, m)?;
        self.out.put(&self.record)?;
        self.metadata_indexes.push(MetadataIndex {
            offset,
            length: self.out.position - offset,
            name: m.name.clone(),
        });
        Ok(())
    }

    /// Ends the open chunk, if any (the chunk record and its message
    /// indexes), and flushes the output.
    pub(crate) fn flush(&mut self) -> io::Result<()> {
        self.check_open()?;
        self.end_chunk()?;
        self.out.w.flush()?;
        self.store_index()
    }

    /// Appends the pending chunk index record, if any, to the temporary
    /// file.
    fn store_index(&mut self) -> io::Result<()> {
        if self.pending_index.is_empty() {
            return Ok(());
        }
        self.chunk_indexes.push(&self.pending_index)?;
        self.pending_index.clear();
        Ok(())
    }

    /// Writes the open chunk and its message indexes; its chunk index
    /// record waits in `pending_index` for [`store_index`](Self::store_index).
    fn end_chunk(&mut self) -> io::Result<()> {
        if !self.chunk_open {
            return Ok(());
        }
        self.store_index()?;
        let uncompressed_crc = crc32fast::hash(&self.chunk);
        let data: &[u8] = if self
            .compressor
            .compress(&self.chunk, &mut self.compressed)?
        {
            &self.compressed
        } else {
            &self.chunk
        };
        let (start, end) = self.chunk_times.unwrap_or((0, 0));
        let header = ChunkHeader {
            message_start_time: start,
            message_end_time: end,
            uncompressed_size: self.chunk.len() as u64,
            uncompressed_crc,
            compression: self.compressor.name().to_string(),
            compressed_size: data.len() as u64,
        };
        // The chunk record: its header, whose last field is the length of
        // the records that follow it.
        record_into(&mut self.record, op::CHUNK, &header)?;
        let len = (self.record.len() - 9 + data.len()) as u64;
        self.record[1..9].copy_from_slice(&len.to_le_bytes());
        let chunk_start = self.out.position;
        self.out.put(&self.record)?;
        self.out.put(data)?;
        let chunk_length = self.out.position - chunk_start;
        let indexes_start = self.out.position;
        let mut offsets = BTreeMap::new();
        for ch in 0..self.chunk_entries.len() {
            if self.chunk_entries[ch].is_empty() {
                continue;
            }
            offsets.insert(ch as u16, self.out.position);
            let index = MessageIndex {
                channel_id: ch as u16,
                records: std::mem::take(&mut self.chunk_entries[ch]),
            };
            let r = record_into(&mut self.record, op::MESSAGE_INDEX, &index);
            // The entries' vector goes back, emptied, for the next chunk.
            let mut entries = index.records;
            entries.clear();
            self.chunk_entries[ch] = entries;
            r?;
            self.out.put(&self.record)?;
        }
        let index = ChunkIndex {
            message_start_time: start,
            message_end_time: end,
            chunk_start_offset: chunk_start,
            chunk_length,
            message_index_offsets: offsets,
            message_index_length: self.out.position - indexes_start,
            compression: header.compression,
            compressed_size: header.compressed_size,
            uncompressed_size: header.uncompressed_size,
        };
        record_into(&mut self.pending_index, op::CHUNK_INDEX, &index)?;
        self.chunk_count += 1;
        self.chunk.clear();
        self.chunk_times = None;
        self.chunk_open = false;
        Ok(())
    }

    /// Ends the open chunk and writes the data end record, the summary,
    /// the footer and the closing magic, then flushes the output.
    pub(crate) fn finish(&mut self) -> io::Result<()> {
        self.check_open()?;
        self.end_chunk()?;
        self.store_index()?;
        self.finished = true;
        let data_section_crc = self.out.take_crc();
        record_into(
            &mut self.record,
            op::DATA_END,
            &DataEnd { data_section_crc },
        )?;
        self.out.put(&self.record)?;
        // The summary section's CRC starts here.
        self.out.crc = crc32fast::Hasher::new();
        let summary_start = self.out.position;
        let mut groups: Vec<SummaryOffset> = Vec::new();
        let mut group = |out: &Out<W>, opcode: u8, start: u64| {
            if out.position > start {
                groups.push(SummaryOffset {
                    group_opcode: opcode,
                    group_start: start,
                    group_length: out.position - start,
                });
            }
        };
        let start = self.out.position;
        for s in &self.schemas {
            record_into(&mut self.record, op::SCHEMA, &s.header)?;
            self.record
                .extend_from_slice(&(s.data.len() as u32).to_le_bytes());
            self.record.extend_from_slice(&s.data);
            let len = (self.record.len() - 9) as u64;
            self.record[1..9].copy_from_slice(&len.to_le_bytes());
            self.out.put(&self.record)?;
        }
        group(&self.out, op::SCHEMA, start);
        let start = self.out.position;
        for c in &self.channels {
            record_into(&mut self.record, op::CHANNEL, c)?;
            self.out.put(&self.record)?;
        }
        group(&self.out, op::CHANNEL, start);
        let start = self.out.position;
        let (message_start_time, message_end_time) = self.message_times.unwrap_or((0, 0));
        let stats = Statistics {
            message_count: self.message_counts.values().sum(),
            schema_count: self.schemas.len() as u16,
            channel_count: self.channels.len() as u32,
            attachment_count: 0,
            metadata_count: self.metadata_indexes.len() as u32,
            chunk_count: u32::try_from(self.chunk_count).unwrap_or(u32::MAX),
            message_start_time,
            message_end_time,
            channel_message_counts: std::mem::take(&mut self.message_counts),
        };
        record_into(&mut self.record, op::STATISTICS, &stats)?;
        self.out.put(&self.record)?;
        group(&self.out, op::STATISTICS, start);
        let start = self.out.position;
        self.chunk_indexes.copy_to(&mut self.out)?;
        group(&self.out, op::CHUNK_INDEX, start);
        let start = self.out.position;
        for m in &self.metadata_indexes {
            record_into(&mut self.record, op::METADATA_INDEX, m)?;
            self.out.put(&self.record)?;
        }
        group(&self.out, op::METADATA_INDEX, start);
        let summary_offset_start = self.out.position;
        for g in &groups {
            record_into(&mut self.record, op::SUMMARY_OFFSET, g)?;
            self.out.put(&self.record)?;
        }
        let summary_start = if summary_offset_start > summary_start {
            summary_start
        } else {
            0
        };
        // The footer; its CRC covers the summary and the footer up to the
        // CRC field.
        let mut footer = Vec::with_capacity(29);
        footer.push(op::FOOTER);
        footer.extend_from_slice(&20u64.to_le_bytes());
        footer.extend_from_slice(&summary_start.to_le_bytes());
        footer.extend_from_slice(&summary_offset_start.to_le_bytes());
        self.out.put(&footer)?;
        let summary_crc = self.out.take_crc();
        self.out.put(&summary_crc.to_le_bytes())?;
        self.out.put(mcap::MAGIC)?;
        self.out.w.flush()
    }

    /// The output stream (after [`finish`](Self::finish), a complete MCAP
    /// file; before, a truncated one).
    pub(crate) fn into_inner(self) -> W {
        self.out.w
    }

    /// Bytes of memory the writer holds beyond its fixed parts: buffer
    /// capacities and table entries. Bounded by the largest chunk and the
    /// numbers of channels and metadata records, not by the number of
    /// chunks (the unit tests check it).
    #[cfg(test)]
    pub(crate) fn retained_bytes(&self) -> usize {
        self.chunk.capacity()
            + self.compressed.capacity()
            + self.record.capacity()
            + self.pending_index.capacity()
            + self
                .chunk_entries
                .iter()
                .map(|e| e.capacity() * std::mem::size_of::<MessageIndexEntry>())
                .sum::<usize>()
            + self
                .schemas
                .iter()
                .map(|s| s.data.capacity())
                .sum::<usize>()
            + self.channels.len() * std::mem::size_of::<records::Channel>()
            + self.message_counts.len() * 16
            + self.metadata_indexes.len() * std::mem::size_of::<MetadataIndex>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PROFILE: &str = "grainflow";
    const LIBRARY: &str = "grainflow-analyzer/test";

    /// The calls both writers are given.
    trait Calls {
        fn schema(&mut self, name: &str, data: &[u8]) -> u16;
        fn channel(&mut self, schema: u16, topic: &str, meta: &BTreeMap<String, String>) -> u16;
        fn message(&mut self, channel: u16, sequence: u32, time: u64, data: &[u8]);
        fn metadata(&mut self, name: &str, kv: &[(&str, &str)]);
        fn flush(&mut self);
    }

    fn header(channel: u16, sequence: u32, time: u64) -> MessageHeader {
        MessageHeader {
            channel_id: channel,
            sequence,
            log_time: time,
            publish_time: time,
        }
    }

    fn meta(name: &str, kv: &[(&str, &str)]) -> Metadata {
        Metadata {
            name: name.to_string(),
            metadata: kv
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
        }
    }

    impl<W: Write> Calls for ChunkedWriter<W> {
        fn schema(&mut self, name: &str, data: &[u8]) -> u16 {
            self.add_schema(name, "protobuf", data).unwrap()
        }
        fn channel(&mut self, schema: u16, topic: &str, m: &BTreeMap<String, String>) -> u16 {
            self.add_channel(schema, topic, "protobuf", m).unwrap()
        }
        fn message(&mut self, channel: u16, sequence: u32, time: u64, data: &[u8]) {
            self.write_message(&header(channel, sequence, time), data)
                .unwrap()
        }
        fn metadata(&mut self, name: &str, kv: &[(&str, &str)]) {
            self.write_metadata(&meta(name, kv)).unwrap()
        }
        fn flush(&mut self) {
            ChunkedWriter::flush(self).unwrap()
        }
    }

    impl<W: Write + Seek> Calls for mcap::Writer<W> {
        fn schema(&mut self, name: &str, data: &[u8]) -> u16 {
            self.add_schema(name, "protobuf", data).unwrap()
        }
        fn channel(&mut self, schema: u16, topic: &str, m: &BTreeMap<String, String>) -> u16 {
            self.add_channel(schema, topic, "protobuf", m).unwrap()
        }
        fn message(&mut self, channel: u16, sequence: u32, time: u64, data: &[u8]) {
            self.write_to_known_channel(&header(channel, sequence, time), data)
                .unwrap()
        }
        fn metadata(&mut self, name: &str, kv: &[(&str, &str)]) {
            self.write_metadata(&meta(name, kv)).unwrap()
        }
        fn flush(&mut self) {
            mcap::Writer::flush(self).unwrap()
        }
    }

    /// A recording's pattern of calls: schemas and channels, run metadata,
    /// `frames` frames of three messages (with a thermo message before
    /// every third), each frame ending its chunk, a channel added in an
    /// open chunk, a report, end metadata.
    fn calls(w: &mut impl Calls, frames: u32) {
        let fds: Vec<u8> = (0..3000u32).map(|i| (i * 7 % 251) as u8).collect();
        let s1 = w.schema("grainflow.FrameHeader", &fds);
        let s2 = w.schema("grainflow.PackedRecords", &fds);
        let none = BTreeMap::new();
        let mut with_meta = BTreeMap::new();
        with_meta.insert("k".to_string(), "v".to_string());
        let h = w.channel(s1, "/grainflow/header", &none);
        let g = w.channel(s2, "/grainflow/grains", &with_meta);
        let c = w.channel(s2, "/grainflow/contacts", &none);
        let t = w.channel(s1, "/grainflow/thermo", &none);
        w.metadata("grainflow", &[("run_id", "r"), ("scene", "s")]);
        let mut seq = 0;
        let mut msg = |w: &mut dyn Calls, ch: u16, time: u64, len: usize| {
            let data: Vec<u8> = (0..len).map(|i| (i as u64 * 31 + time) as u8).collect();
            w.message(ch, seq, time, &data);
            seq += 1;
        };
        for k in 0..frames {
            let time = u64::from(k) * 1000;
            if k.is_multiple_of(3) {
                msg(w, t, time, 40);
            }
            msg(w, h, time, 120);
            msg(w, g, time, 96 * (1 + k as usize % 5));
            msg(w, c, time, 128 * (k as usize % 4));
            w.flush();
        }
        // A thermo message opens a chunk; a channel joins it.
        msg(w, t, u64::from(frames) * 1000, 40);
        let r = w.channel(s1, "/grainflow/profiles", &none);
        msg(w, r, u64::from(frames) * 1000, 500);
        w.flush();
        w.metadata("grainflow.end", &[("end", "marker"), ("frames", "7")]);
        w.flush();
    }

    fn ours(compression: ChunkCompression, frames: u32) -> Vec<u8> {
        let mut w = ChunkedWriter::new(
            Vec::new(),
            &std::env::temp_dir(),
            compression,
            PROFILE,
            LIBRARY,
        )
        .unwrap();
        calls(&mut w, frames);
        w.finish().unwrap();
        w.into_inner()
    }

    fn theirs(compression: Option<mcap::Compression>, frames: u32) -> Vec<u8> {
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .compression_level(1)
            .compression_threads(1)
            .chunk_size(None)
            .profile(PROFILE)
            .library(LIBRARY)
            .create(Cursor::new(Vec::new()))
            .unwrap();
        calls(&mut w, frames);
        w.finish().unwrap();
        w.into_inner().into_inner()
    }

    #[test]
    fn without_compression_the_bytes_are_mcaps_writers() {
        let a = ours(ChunkCompression::None, 7);
        let b = theirs(None, 7);
        assert_eq!(a.len(), b.len());
        let first = a.iter().zip(&b).position(|(x, y)| x != y);
        assert_eq!(first, None, "the files differ from byte {first:?}");
    }

    /// The messages of a file in file order (linear reading, every CRC
    /// checked).
    fn messages(file: &[u8]) -> Vec<(String, u32, u64, Vec<u8>)> {
        mcap::MessageStream::new(file)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                (
                    m.channel.topic.clone(),
                    m.sequence,
                    m.log_time,
                    m.data.to_vec(),
                )
            })
            .collect()
    }

    /// What the summary says, with the file offsets left out (compressed
    /// sizes differ): statistics, schemas, channels, and per chunk index its
    /// times, uncompressed size, channels and message index entries, and
    /// the messages read through it.
    fn summary_view(file: &[u8]) -> Vec<String> {
        let s = mcap::Summary::read(file).unwrap().expect("a summary");
        let mut v = vec![format!("{:?}", s.stats.as_ref().unwrap())];
        let mut schemas: Vec<_> = s.schemas.values().map(|x| format!("{x:?}")).collect();
        schemas.sort();
        v.extend(schemas);
        let mut channels: Vec<_> = s.channels.values().map(|c| format!("{c:?}")).collect();
        channels.sort();
        v.extend(channels);
        for ci in &s.chunk_indexes {
            let mut idx: Vec<_> = match s.read_message_indexes(file, ci) {
                Ok(m) => m
                    .into_iter()
                    .map(|(c, e)| format!("{} {e:?}", c.topic))
                    .collect(),
                Err(_) => vec!["no message index".to_string()],
            };
            idx.sort();
            let msgs: Vec<_> = s
                .stream_chunk(file, ci)
                .unwrap()
                .map(|m| {
                    let m = m.unwrap();
                    format!(
                        "{} {} {} {:?}",
                        m.channel.topic, m.sequence, m.log_time, m.data
                    )
                })
                .collect();
            v.push(format!(
                "chunk {}..{} {} {:?} {:?} {idx:?} {msgs:?}",
                ci.message_start_time,
                ci.message_end_time,
                ci.uncompressed_size,
                ci.compression,
                ci.message_index_offsets.keys().collect::<Vec<_>>()
            ));
        }
        let mut md: Vec<_> = s
            .metadata_indexes
            .iter()
            .map(|i| format!("{:?}", mcap::read::metadata(file, i).unwrap()))
            .collect();
        md.sort();
        v.extend(md);
        v
    }

    #[test]
    fn compressed_files_read_as_mcaps_writers_do() {
        for (c, theirs_c) in [
            (
                ChunkCompression::Zstd {
                    level: 1,
                    threads: 1,
                },
                mcap::Compression::Zstd,
            ),
            (
                ChunkCompression::Zstd {
                    level: 1,
                    threads: 0,
                },
                mcap::Compression::Zstd,
            ),
            (ChunkCompression::Lz4 { level: 0 }, mcap::Compression::Lz4),
        ] {
            let a = ours(c, 25);
            let b = theirs(Some(theirs_c), 25);
            assert_eq!(messages(&a), messages(&b), "{c:?}");
            assert_eq!(summary_view(&a), summary_view(&b), "{c:?}");
            // Every chunk and message index where the chunk index says.
            let s = mcap::Summary::read(&a).unwrap().unwrap();
            assert_eq!(s.chunk_indexes.len(), 27, "{c:?}");
            for ci in &s.chunk_indexes {
                let at = &a[ci.chunk_start_offset as usize..];
                assert_eq!(at[0], op::CHUNK);
                for &o in ci.message_index_offsets.values() {
                    assert_eq!(a[o as usize], op::MESSAGE_INDEX);
                }
            }
        }
    }

    /// The regression test of the recorder's memory: what the writer holds
    /// after 20 000 more chunks of the same sizes is what it held before
    /// them (mcap's writer held about 270 bytes more per chunk).
    #[test]
    fn the_writer_holds_nothing_per_chunk() {
        let dir = std::env::temp_dir();
        let mut w = ChunkedWriter::new(
            std::io::sink(),
            &dir,
            ChunkCompression::Zstd {
                level: 1,
                threads: 0,
            },
            PROFILE,
            LIBRARY,
        )
        .unwrap();
        let s = w.add_schema("s", "protobuf", b"schema").unwrap();
        let chans: Vec<u16> = ["/a", "/b", "/c", "/d"]
            .iter()
            .map(|t| w.add_channel(s, t, "protobuf", &BTreeMap::new()).unwrap())
            .collect();
        w.write_metadata(&meta("grainflow", &[("a", "b")])).unwrap();
        let data: Vec<u8> = (0..2000u32).map(|i| (i % 13) as u8).collect();
        let frame = |w: &mut ChunkedWriter<std::io::Sink>, k: u64| {
            for (i, &c) in chans.iter().enumerate() {
                if i < 3 || k.is_multiple_of(10) {
                    w.write_message(&header(c, k as u32, k), &data[..500 * (i + 1)])
                        .unwrap();
                }
            }
            w.flush().unwrap();
        };
        for k in 0..200 {
            frame(&mut w, k);
        }
        let before = w.retained_bytes();
        for k in 200..20_200 {
            frame(&mut w, k);
        }
        assert_eq!(w.retained_bytes(), before);
        // The frames' chunks and the first, of the schema and channels.
        assert_eq!(w.chunk_count, 20_201);
        // Their chunk index records went to the temporary file.
        assert!(
            w.chunk_indexes.len >= 20_201 * 100,
            "{}",
            w.chunk_indexes.len
        );
        w.finish().unwrap();
    }

    #[test]
    fn a_chunk_index_file_that_cannot_be_created_is_an_error_naming_the_directory() {
        let dir = std::env::temp_dir().join("grainflow-no-such-dir-for-chunk-indexes");
        let _ = std::fs::remove_dir_all(&dir);
        let mut w =
            ChunkedWriter::new(Vec::new(), &dir, ChunkCompression::None, PROFILE, LIBRARY).unwrap();
        let s = w.add_schema("s", "protobuf", b"x").unwrap();
        let c = w
            .add_channel(s, "/a", "protobuf", &BTreeMap::new())
            .unwrap();
        w.write_message(&header(c, 0, 0), b"m").unwrap();
        let e = w.flush().unwrap_err().to_string();
        assert!(
            e.contains("temporary chunk index file") && e.contains(&dir.display().to_string()),
            "{e}"
        );
    }
}
