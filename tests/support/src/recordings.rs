//! Small recordings built in-process (no simulator), for the command-line
//! tests of the analyzer.

use grainflow_analyzer::record::{McapRecorder, RecordOptions};
use grainflow_analyzer::source::{Consumer, End, Frame, RunInfo, SourceStats};
use grainflow_schemas::records::{self as rec, run_id_bytes};
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, ThermoRecord, SCHEMA_VERSION};
use std::path::Path;

/// A small finalised recording: `frames` frames of 4 grains and 2 contacts,
/// a thermo record before each.
pub fn tiny_recording(path: &Path, frames: u64) {
    let mut r =
        McapRecorder::create(path, RecordOptions::default()).expect("writing the tiny recording");
    r.begin(&RunInfo {
        run_id: "cli-test".into(),
        dim: 3,
        scene: "tiny".into(),
        schema_version: SCHEMA_VERSION,
        delivery: "lossless".into(),
    })
    .expect("writing the tiny recording");
    for k in 0..frames {
        let grains: Vec<GrainRecord> = (0..4u32)
            .map(|i| GrainRecord {
                id: i,
                radius: 0.5,
                mass: 0.52,
                position: [i as f64, 1.0 + k as f64 * 1e-3, 0.0],
                velocity: [1e-3 * i as f64, 0.0, 0.0],
                ..Default::default()
            })
            .collect();
        let contacts: Vec<ContactRecord> = (0..2u32)
            .map(|i| ContactRecord {
                i,
                j: i + 1,
                force: [1e-6, 0.0, 0.0],
                ..Default::default()
            })
            .collect();
        let h = FrameHeader {
            schema_version: SCHEMA_VERSION,
            dim: 3,
            message: rec::message::FRAME,
            run_id: run_id_bytes("cli-test"),
            frame_index: k,
            step: 100 * k,
            time: 0.1 * k as f64,
            dt: 1e-3,
            box_lengths: [4.0, 4.0, 4.0],
            grain_count: 4,
            contact_count: 2,
            ..Default::default()
        };
        r.thermo(&ThermoRecord {
            schema_version: SCHEMA_VERSION,
            dim: 3,
            step: h.step,
            time: h.time,
            ..Default::default()
        })
        .expect("writing the tiny recording");
        r.frame(&Frame {
            header: &h,
            grains: &grains,
            contacts: &contacts,
        })
        .expect("writing the tiny recording");
    }
    r.finish(
        &End::Marker {
            step: 100 * frames,
            reason: "completed".into(),
        },
        &SourceStats {
            frames,
            ..Default::default()
        },
    )
    .expect("writing the tiny recording");
}
