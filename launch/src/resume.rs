//! `grainflow launch FILE --resume DIR`: the checkpoint pair a killed run
//! goes on from. With `[simulator] checkpoint_every = N`, the simulator
//! writes `DIR/checkpoints/checkpoint-<step>.gfck` every N steps and sends a
//! checkpoint marker; the analyzer, on the marker, writes
//! `DIR/checkpoints/analyzer-<step>.gfack` (both keep their newest two). A
//! resume takes the newest step both have: the simulator resumes from its
//! checkpoint (`grainflow-sim resume`, the thermo file kept up to the
//! step) and the analyzer from its own (`grainflow-analyze live --resume`),
//! on the run id the analyzer's checkpoint names, so that the run's
//! outputs are those of the uninterrupted run.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// The checkpoint directory inside a run directory.
pub const CHECKPOINTS: &str = "checkpoints";

/// The pair a run resumes from.
#[derive(Clone, Debug)]
pub struct Resume {
    /// The step.
    pub step: u64,
    /// The simulator's checkpoint.
    pub simulator: PathBuf,
    /// The analyzer's checkpoint.
    pub analyzer: PathBuf,
    /// The run id of the interrupted run.
    pub run_id: grainflow_schemas::RunId,
}

/// The newest step of `dir`'s checkpoints at which both processes left one,
/// with the files.
pub fn newest_pair(dir: &Path) -> Option<(u64, PathBuf, PathBuf)> {
    let d = dir.join(CHECKPOINTS);
    let sim = grainflow_sim::checkpoint::list(&d).ok()?;
    let an = grainflow_analyzer::checkpoint::list(&d).ok()?;
    sim.into_iter().rev().find_map(|(step, s)| {
        an.iter()
            .find(|(k, _)| *k == step)
            .map(|(_, a)| (step, s, a.clone()))
    })
}

/// What resuming the run in `dir` takes: its launch and scene files must
/// be `launch_text` and `scene_text` (the run was launched from them), and
/// a checkpoint pair must exist.
///
/// # Errors
/// Naming the directory: not a run directory, launched from other files,
/// no checkpoint pair (none written yet, or checkpoints off), an
/// unreadable analyzer checkpoint.
pub fn find(dir: &Path, launch_text: &str, scene_text: &str) -> Result<Resume> {
    for (name, want) in [("launch.toml", launch_text), ("scene.toml", scene_text)] {
        let p = dir.join(name);
        let have = std::fs::read_to_string(&p).with_context(|| {
            format!(
                "--resume {}: not a run directory (cannot read {})",
                dir.display(),
                p.display()
            )
        })?;
        if have != want {
            bail!(
                "--resume {}: the run was launched from another {} than this launch file gives; resume it with the launch file it was started from",
                dir.display(),
                if name == "launch.toml" { "launch file" } else { "scene" }
            );
        }
    }
    let Some((step, simulator, analyzer)) = newest_pair(dir) else {
        bail!(
            "--resume {}: no step at which both the simulator and the analyzer left a checkpoint in {} (checkpoint_every = 0, or the run ended before its first); start the run again",
            dir.display(),
            dir.join(CHECKPOINTS).display()
        );
    };
    let header = grainflow_analyzer::checkpoint::read_header(&analyzer)?;
    let run_id = grainflow_schemas::RunId::new(&header.run_id)
        .map_err(|e| anyhow::anyhow!("{}: run id: {e}", analyzer.display()))?;
    Ok(Resume {
        step,
        simulator,
        analyzer,
        run_id,
    })
}
