//! Checkpoint files: everything a run needs to continue bitwise as if it
//! had not stopped (simulator/README.md, Checkpoint and restart).
//!
//! A file is `MAGIC`, a little-endian `u32` header length, the header
//! ([`Header`]: format, writer version, dimension, step, scene name), the
//! body ([`Body`]: the scene's text, the system's [`SystemState`], the run
//! loop's [`RunProgress`]), both in postcard's serde encoding, and a
//! little-endian CRC-32 of everything before it. A reader checks the magic,
//! the CRC (a damaged or truncated file), then the header's format and
//! version (a checkpoint of another version is refused: the state layout
//! and the floating-point order of operations may differ), then decodes the
//! body.
//!
//! [`write()`] is atomic: the file is written beside its final name, synced,
//! renamed, and the directory synced; then all but the newest
//! [`KEEP`] checkpoints of that directory are removed. A crash at any point
//! leaves the previous checkpoints intact.

use crate::run::RunProgress;
use crate::system::SystemState;
use grainflow_schemas::container;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The first bytes of every checkpoint file.
pub const MAGIC: &[u8; 16] = b"grainflow-ckpt\n\0";
/// The file layout this build writes and reads.
pub const FORMAT: u32 = 1;
/// Checkpoints kept per directory.
pub const KEEP: usize = 2;
/// The simulator version that writes checkpoints (and the only one whose
/// checkpoints it reads).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// What a reader checks before it decodes the state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// [`FORMAT`] of the writer.
    pub format: u32,
    /// [`VERSION`] of the writer.
    pub version: String,
    /// 2 or 3.
    pub dim: u32,
    /// The step the state is at.
    pub step: u64,
    /// The scene's name.
    pub scene_name: String,
}

/// The state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Body {
    /// The scene file as the run read it (whole text).
    pub scene_text: String,
    /// Where that scene was read from (messages only).
    pub scene_origin: String,
    /// The system.
    pub system: SystemState,
    /// The run loop's accumulators.
    pub progress: RunProgress,
}

/// A checkpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Its header.
    pub header: Header,
    /// Its state.
    pub body: Body,
}

/// A checkpoint that cannot be read or written, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing failed.
    #[error("{file}: {what}: {error}")]
    Io {
        /// The file.
        file: String,
        /// What was being done.
        what: &'static str,
        /// The error.
        error: std::io::Error,
    },
    /// Not a checkpoint, damaged, truncated or of another version.
    #[error("{file}: {problem}")]
    Invalid {
        /// The file.
        file: String,
        /// What is wrong.
        problem: String,
    },
}

fn invalid(file: &Path, problem: impl Into<String>) -> CheckpointError {
    CheckpointError::Invalid {
        file: file.display().to_string(),
        problem: problem.into(),
    }
}

fn io(file: &Path, what: &'static str) -> impl FnOnce(std::io::Error) -> CheckpointError {
    let file = file.display().to_string();
    move |error| CheckpointError::Io { file, what, error }
}

impl Checkpoint {
    /// A checkpoint of this build.
    pub fn new(scene_name: &str, body: Body) -> Self {
        Checkpoint {
            header: Header {
                format: FORMAT,
                version: VERSION.to_string(),
                dim: body.system.dim,
                step: body.system.step,
                scene_name: scene_name.to_string(),
            },
            body,
        }
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = postcard::to_stdvec(&self.header).expect("a header always encodes");
        let body = postcard::to_stdvec(&self.body).expect("a state always encodes");
        container::encode(MAGIC, &header, &body)
    }

    /// Decodes a file's bytes; `file` names it in errors.
    ///
    /// # Errors
    /// Not a checkpoint (magic), damaged or truncated (CRC), of another
    /// format or version, or undecodable.
    pub fn from_bytes(bytes: &[u8], file: &Path) -> Result<Self, CheckpointError> {
        let (head, body) = container::decode(MAGIC, bytes, "grainflow checkpoint")
            .map_err(|e| invalid(file, e))?;
        let header: Header =
            postcard::from_bytes(head).map_err(|e| invalid(file, format!("header: {e}")))?;
        if header.format != FORMAT || header.version != VERSION {
            return Err(invalid(
                file,
                format!(
                    "written by grainflow-sim {} (checkpoint format {}); this is {VERSION} (format {FORMAT}), which resumes only its own checkpoints: resume with the version that wrote it",
                    header.version, header.format
                ),
            ));
        }
        let body: Body =
            postcard::from_bytes(body).map_err(|e| invalid(file, format!("state: {e}")))?;
        if body.system.step != header.step || body.system.dim != header.dim {
            return Err(invalid(file, "header and state disagree"));
        }
        Ok(Checkpoint { header, body })
    }
}

/// Reads a checkpoint file.
///
/// # Errors
/// As [`Checkpoint::from_bytes`], or the file cannot be read.
pub fn read(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let bytes = std::fs::read(path).map_err(io(path, "reading the checkpoint"))?;
    Checkpoint::from_bytes(&bytes, path)
}

/// The file name of the checkpoint at `step`.
pub fn file_name(step: u64) -> String {
    container::file_name(PREFIX, SUFFIX, step)
}

const PREFIX: &str = "checkpoint-";
const SUFFIX: &str = ".gfck";

/// The checkpoints of `dir`, oldest first (by step).
///
/// # Errors
/// The directory cannot be listed.
pub fn list(dir: &Path) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
    container::list(dir, PREFIX, SUFFIX).map_err(io(dir, "listing checkpoints"))
}

/// Writes `c` into `dir` (created if needed) atomically and keeps the
/// newest [`KEEP`] checkpoints there; returns the file and its size.
///
/// # Errors
/// Creating, writing, syncing or renaming failed (the previous checkpoints
/// are then untouched; a partial temporary file is removed).
pub fn write(dir: &Path, c: &Checkpoint) -> Result<(PathBuf, u64), CheckpointError> {
    let bytes = c.to_bytes();
    let path =
        container::write_atomic(dir, PREFIX, SUFFIX, c.header.step, &bytes, KEEP).map_err(|e| {
            CheckpointError::Io {
                file: e.path.display().to_string(),
                what: e.what,
                error: e.error,
            }
        })?;
    Ok((path, bytes.len() as u64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ledger::Cumulative;
    use crate::system::{HistoryState, SpringState};

    fn sample(step: u64) -> Checkpoint {
        let system = SystemState {
            dim: 2,
            step,
            time: 0.5,
            rebuilds: 3,
            ids: vec![0, 1],
            radius: vec![0.5, 0.55],
            pos: vec![1.0, 2.0, 3.0, 4.0],
            vel: vec![0.1; 4],
            omega: vec![0.2; 2],
            force: vec![0.0; 4],
            torque: vec![0.0; 2],
            image_count: vec![[0; 3]; 2],
            pos_at_build: vec![1.0, 2.0, 3.0, 4.0],
            nl_start: vec![0, 1, 1],
            nl_j: vec![1],
            nl_image: vec![13],
            hist: HistoryState::default(),
            spring: SpringState::default(),
            wall_hist: HistoryState::default(),
            wall_spring: SpringState::default(),
            box_lengths: vec![6.0, 6.0],
            plates: vec![0.0; 9],
            plates_present: false,
            cumulative: [0.0; 5],
            last: vec![0.0; 11],
            last_contacts: 0,
        };
        Checkpoint::new(
            "two",
            Body {
                scene_text: "name = \"two\"\n".into(),
                scene_origin: "two.toml".into(),
                system,
                progress: RunProgress {
                    start: 0,
                    end: 100,
                    half: 50,
                    initial: 1.0,
                    c0: Cumulative::default(),
                    fx: 0.0,
                    fy: 0.0,
                    nsamp: 0,
                    phi: 0.0,
                    nphi: 0,
                    faces: None,
                    top0: 0.0,
                    wall_seconds: 0.25,
                },
            },
        )
    }

    #[test]
    fn a_checkpoint_reads_back_equal_and_damage_is_refused() {
        let c = sample(40);
        let bytes = c.to_bytes();
        let f = Path::new("x.gfck");
        assert_eq!(Checkpoint::from_bytes(&bytes, f).unwrap(), c);
        // Every truncation and a flipped bit in every byte: refused with
        // the file's name, never a panic.
        for cut in 0..bytes.len() {
            let e = Checkpoint::from_bytes(&bytes[..cut], f)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("x.gfck: "), "{e}");
        }
        for k in 0..bytes.len() {
            let mut b = bytes.clone();
            b[k] ^= 0x10;
            assert!(Checkpoint::from_bytes(&b, f).is_err(), "byte {k}");
        }
        // Another version: refused by name, with both versions.
        let mut other = c.clone();
        other.header.version = "0.0.0-other".into();
        let e = Checkpoint::from_bytes(&other.to_bytes(), f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("0.0.0-other") && e.contains(VERSION), "{e}");
        let mut other = c;
        other.header.format = FORMAT + 1;
        assert!(Checkpoint::from_bytes(&other.to_bytes(), f).is_err());
    }

    #[test]
    fn writing_keeps_the_newest_two_and_leaves_other_files() {
        let dir = std::env::temp_dir().join(format!("gf-ckpt-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        for step in [100, 200, 300] {
            let (p, size) = write(&dir, &sample(step)).unwrap();
            assert_eq!(std::fs::metadata(&p).unwrap().len(), size);
            assert_eq!(read(&p).unwrap().header.step, step);
        }
        let steps: Vec<u64> = list(&dir).unwrap().iter().map(|(s, _)| *s).collect();
        assert_eq!(steps, [200, 300]);
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                "checkpoint-000000000200.gfck",
                "checkpoint-000000000300.gfck",
                "notes.txt"
            ]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
