//! The analyzer's checkpoints (analyzer/README.md, Checkpoints): at each
//! checkpoint marker of a live stream, `live --checkpoint-dir DIR` saves
//! the analysis ([`Analysis::snapshot`](crate::analysis::Analysis::snapshot))
//! and where the stream is ([`SourceProgress`]) as
//! `DIR/analyzer-<step>.gfack`, beside the simulator's
//! `checkpoint-<step>.gfck` of the same step; `live --resume FILE` goes on
//! from one, so that the resumed run's profiles.json is the uninterrupted
//! run's. The file is the container of `grainflow_schemas::container`
//! (magic, header, body, CRC-32) with postcard encoding; the newest
//! [`KEEP`] are kept.

use crate::analysis::AnalysisState;
use crate::source::SourceProgress;
use grainflow_schemas::container;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The first bytes of every analyzer checkpoint.
pub const MAGIC: &[u8; 16] = b"grainflow-ackpt\n";
/// The layout this build writes and reads (2: the analysis's plain
/// accumulated data as one record after the ensemble and the bins' series).
pub const FORMAT: u32 = 2;
/// Checkpoints kept per directory.
pub const KEEP: usize = 2;
/// The analyzer version whose checkpoints this build reads.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
const PREFIX: &str = "analyzer-";
const SUFFIX: &str = ".gfack";

/// What a reader checks first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// [`FORMAT`] of the writer.
    pub format: u32,
    /// [`VERSION`] of the writer.
    pub version: String,
    /// The step of the checkpoint marker.
    pub step: u64,
    /// The run's scene name.
    pub scene: String,
    /// The run id of the stream (a launcher resuming the run reuses it).
    pub run_id: String,
}

/// The state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Body {
    /// The analysis.
    pub analysis: AnalysisState,
    /// The stream's counters.
    pub progress: SourceProgress,
}

/// Writes the checkpoint at `step` into `dir` atomically, keeping the
/// newest [`KEEP`]; returns its path and size.
///
/// # Errors
/// Naming the file and what failed.
pub fn write(
    dir: &Path,
    step: u64,
    info: &crate::source::RunInfo,
    body: &Body,
) -> anyhow::Result<(PathBuf, u64)> {
    let header = Header {
        format: FORMAT,
        version: VERSION.into(),
        step,
        scene: info.scene.clone(),
        run_id: info.run_id.clone(),
    };
    let bytes = container::encode(
        MAGIC,
        &postcard::to_stdvec(&header)?,
        &postcard::to_stdvec(body)?,
    );
    let path = container::write_atomic(dir, PREFIX, SUFFIX, step, &bytes, KEEP)
        .map_err(|e| anyhow::anyhow!("{}: {}: {}", e.path.display(), e.what, e.error))?;
    Ok((path, bytes.len() as u64))
}

/// Reads an analyzer checkpoint.
///
/// # Errors
/// Naming the file: unreadable, not an analyzer checkpoint, damaged or
/// truncated, of another version.
pub fn read(path: &Path) -> anyhow::Result<(Header, Body)> {
    let bytes = read_bytes(path)?;
    let (header, body) = checked_header(path, &bytes)?;
    let body: Body = postcard::from_bytes(body)
        .map_err(|e| anyhow::anyhow!("{}: state: {e}", path.display()))?;
    Ok((header, body))
}

/// The header of an analyzer checkpoint, the file checked as [`read`]
/// checks it (magic, CRC, version) but its state not decoded.
///
/// # Errors
/// As [`read`]'s, but for the state's own decoding.
pub fn read_header(path: &Path) -> anyhow::Result<Header> {
    let bytes = read_bytes(path)?;
    Ok(checked_header(path, &bytes)?.0)
}

fn read_bytes(path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path)
        .map_err(|e| anyhow::anyhow!("{}: reading the checkpoint: {e}", path.display()))
}

/// The header of a checkpoint's `bytes` and its encoded state, once the
/// container and the version are checked.
fn checked_header<'a>(path: &Path, bytes: &'a [u8]) -> anyhow::Result<(Header, &'a [u8])> {
    let bad = |p: String| anyhow::anyhow!("{}: {p}", path.display());
    let (head, body) =
        container::decode(MAGIC, bytes, "grainflow analyzer checkpoint").map_err(bad)?;
    let header: Header = postcard::from_bytes(head).map_err(|e| bad(format!("header: {e}")))?;
    if header.format != FORMAT || header.version != VERSION {
        return Err(bad(format!(
            "written by grainflow-analyze {} (checkpoint format {}); this is {VERSION} (format {FORMAT}), which resumes only its own checkpoints",
            header.version, header.format
        )));
    }
    Ok((header, body))
}

/// The analyzer checkpoints of `dir`, oldest first (by step).
///
/// # Errors
/// The directory cannot be listed.
pub fn list(dir: &Path) -> std::io::Result<Vec<(u64, PathBuf)>> {
    container::list(dir, PREFIX, SUFFIX)
}
