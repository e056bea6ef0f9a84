//! A consumer that logs one JSON line per frame: index, step, record counts
//! and the payload checksum recomputed from the received records (to compare
//! with the header's checksum and with what the simulator published).

use crate::source::{Consumer, End, Flow, Frame, RunInfo, SourceStats};
use grainflow_schemas::payload_checksum;
use std::io::Write;
use std::time::Duration;

/// Why the frame log failed.
#[derive(Debug, thiserror::Error)]
pub enum FrameLogError {
    /// Writing the log failed.
    #[error("writing the frame log: {0}")]
    Log(#[from] std::io::Error),
    /// Writing the last frame's records failed.
    #[error("writing {}: {error}", path.display())]
    LastFrame {
        /// The `--last-frame` file.
        path: std::path::PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
}

/// Writes the frame log.
pub struct FrameLog<W: Write> {
    out: W,
    /// Sleep after every frame (a deliberately slow subscriber, for tests of
    /// lossy delivery).
    pub delay: Duration,
    /// Frames whose recomputed checksum differs from the header's.
    pub checksum_errors: u64,
    /// Where to write the last frame's records (JSON) at the end.
    pub last_frame_path: Option<std::path::PathBuf>,
    last: Option<serde_json::Value>,
    words: Vec<u64>,
}

impl<W: Write> FrameLog<W> {
    /// A log writing to `out`.
    pub fn new(out: W) -> Self {
        FrameLog {
            out,
            delay: Duration::ZERO,
            checksum_errors: 0,
            last_frame_path: None,
            last: None,
            words: Vec::new(),
        }
    }
}

impl<W: Write> Consumer for FrameLog<W> {
    type Error = FrameLogError;

    fn begin(&mut self, info: &RunInfo) -> Result<(), FrameLogError> {
        writeln!(
            self.out,
            "{}",
            serde_json::json!({"run": info.run_id, "dim": info.dim, "scene": info.scene,
                "schema_version": info.schema_version, "delivery": info.delivery})
        )?;
        Ok(())
    }

    fn frame(&mut self, f: &Frame<'_>) -> Result<Flow, FrameLogError> {
        // The checksum is defined over the payload words; rebuild them from
        // the borrowed records (the same bytes).
        self.words.clear();
        self.words
            .extend_from_slice(bytemuck::cast_slice::<_, u64>(f.grains));
        self.words
            .extend_from_slice(bytemuck::cast_slice::<_, u64>(f.contacts));
        let sum = payload_checksum(&self.words);
        let h = f.header;
        if h.checksum != 0 && h.checksum != sum {
            self.checksum_errors += 1;
        }
        writeln!(
            self.out,
            "{}",
            serde_json::json!({"frame": h.frame_index, "step": h.step, "grains": h.grain_count,
                "contacts": h.contact_count, "checksum": sum, "header_checksum": h.checksum})
        )?;
        if self.last_frame_path.is_some() {
            let grains: Vec<_> = f
                .grains
                .iter()
                .map(|g| {
                    serde_json::json!({"id": g.id, "kind": g.kind, "radius": g.radius, "mass": g.mass,
                        "position": g.position, "velocity": g.velocity,
                        "angular_velocity": g.angular_velocity})
                })
                .collect();
            let contacts: Vec<_> = f
                .contacts
                .iter()
                .map(|c| {
                    serde_json::json!({"i": c.i, "j": c.j, "sliding": c.sliding(), "force": c.force,
                        "branch_i": c.branch_i, "branch_j": c.branch_j, "overlap": c.overlap,
                        "dissipation": c.dissipation})
                })
                .collect();
            self.last = Some(serde_json::json!({"frame": h.frame_index, "step": h.step,
                "grains": grains, "contacts": contacts}));
        }
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        Ok(Flow::Continue)
    }

    fn finish(&mut self, end: &End, stats: &SourceStats) -> Result<(), FrameLogError> {
        writeln!(
            self.out,
            "{}",
            serde_json::json!({"end": end.to_string(), "frames": stats.frames,
                "missed": stats.missed, "first_frame": stats.first_frame,
                "thermo": stats.thermo, "checksum_errors": self.checksum_errors})
        )?;
        self.out.flush()?;
        if let (Some(p), Some(v)) = (&self.last_frame_path, &self.last) {
            std::fs::write(p, v.to_string()).map_err(|error| FrameLogError::LastFrame {
                path: p.clone(),
                error,
            })?;
        }
        Ok(())
    }
}
