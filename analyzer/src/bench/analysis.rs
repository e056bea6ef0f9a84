//! `grainflow-analyze bench-analysis`: throughput of the analysis (coarse
//! graining, one-pass ensemble, profiles) on synthetic sheared frames of
//! 2 000, 30 000 and 100 000 grains, in grain and contact records per second
//! on one core, and its cost against the simulator's time per frame at the
//! default cadence (100 steps per frame at the simulator's grain-steps/s per
//! core: `--sim-rate`, by default the 4.5 M of the README's simulator
//! benchmark).
//!
//! A frame is a jittered cubic lattice of spacing 1 in a periodic
//! `L × H × L` box, the bottom and top layers being plate grains, with three
//! contacts per grain (to its +x, +y, +z neighbours, compressive along the
//! branch with a small tangential part), a linear shear profile plus noise,
//! and the step advancing by 100 per frame. Every frame is accepted
//! (`start = step:0`). Like the simulator's frames, the records are in
//! spatial order and the grain ids are not: the ids are a random
//! permutation of the record indices (the simulator sorts its grains by
//! position once and keeps the packing's ids), so the contact loop maps
//! ids to records as it does on real frames.
//!
//! Each size is timed with the grain loops built for the CPU's best
//! instruction set ([`Isa::detect`]) and for the baseline, the best of three
//! repetitions of each (wall time).
//!
//! The baseline of the ratio: the *read floor*, the time to read every
//! word of the frame's grain and contact records once (a vectorised sum,
//! timed the same way on the same frame), which no analysis of the records
//! can beat. `analysis ÷ floor` tells how far the analysis is from being
//! limited by the records' size alone.

use crate::analysis::{Analysis, Settings, StartPolicy};
use crate::bench::synth::SplitMix64;
use crate::source::{Consumer, Frame, RunInfo};
use crate::stats::isa::Isa;
use grainflow_schemas::records::kind;
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, SCHEMA_VERSION};
use std::time::Instant;

/// Simulator grain-steps per second per core used for the cost ratio when
/// `--sim-rate` is not given.
pub const SIM_GRAIN_STEPS_PER_CORE: f64 = 4.5e6;
/// Steps per frame at the default cadence.
const STEPS_PER_FRAME: f64 = 100.0;

struct Synthetic {
    header: FrameHeader,
    grains: Vec<GrainRecord>,
    contacts: Vec<ContactRecord>,
}

fn frame(n: usize, rng: &mut SplitMix64) -> Synthetic {
    // L × L cross-section, H layers: n ≈ L² H.
    let h = ((n as f64).cbrt() * 1.5).round().max(4.0) as usize;
    let l = ((n as f64 / h as f64).sqrt().round() as usize).max(2);
    let idx = |x: usize, y: usize, z: usize| (y * l + z) * l + x;
    // Grain id of the record at lattice index k: a Fisher–Yates shuffle,
    // from its own stream (the frame's other values are those of `rng`).
    let mut ids: Vec<u32> = (0..(l * l * h) as u32).collect();
    let mut shuffle = SplitMix64::new(0x1d5);
    for k in (1..ids.len()).rev() {
        let j = shuffle.below(k as u32 + 1) as usize;
        ids.swap(k, j);
    }
    let mut grains = Vec::with_capacity(l * l * h);
    for y in 0..h {
        for z in 0..l {
            for x in 0..l {
                let k = if y == 0 {
                    kind::BOTTOM_PLATE
                } else if y == h - 1 {
                    kind::TOP_PLATE
                } else {
                    kind::FREE
                };
                let r = 0.5 * rng.range(0.9, 1.0);
                let ux = -1e-4 * (1.0 - y as f64 / (h - 1) as f64);
                grains.push(GrainRecord {
                    id: ids[idx(x, y, z)],
                    kind: k,
                    radius: r,
                    mass: 1.909859317 * 4.0 / 3.0 * std::f64::consts::PI * r * r * r,
                    position: [
                        x as f64 + 0.5 + rng.range(-0.02, 0.02),
                        y as f64 + 0.5,
                        z as f64 + 0.5 + rng.range(-0.02, 0.02),
                    ],
                    velocity: [
                        ux + rng.range(-1e-5, 1e-5),
                        rng.range(-1e-5, 1e-5),
                        rng.range(-1e-5, 1e-5),
                    ],
                    angular_velocity: [0.0; 3],
                });
            }
        }
    }
    let mut contacts = Vec::with_capacity(3 * grains.len());
    for y in 0..h {
        for z in 0..l {
            for x in 0..l {
                let i = idx(x, y, z);
                for (dir, j) in [
                    (0usize, idx((x + 1) % l, y, z)),
                    (
                        1,
                        if y + 1 < h {
                            idx(x, y + 1, z)
                        } else {
                            usize::MAX
                        },
                    ),
                    (2, idx(x, y, (z + 1) % l)),
                ] {
                    if j == usize::MAX {
                        continue;
                    }
                    let mut branch_i = [0.0; 3];
                    branch_i[dir] = 0.5;
                    let mut branch_j = [0.0; 3];
                    branch_j[dir] = -0.5;
                    let mut force = [rng.range(-1e-7, 1e-7), 0.0, rng.range(-1e-7, 1e-7)];
                    force[dir] = -1e-5 * rng.range(0.5, 1.5);
                    let d = 1e-12 * rng.unit();
                    contacts.push(ContactRecord {
                        i: ids[i],
                        j: ids[j],
                        force,
                        branch_i,
                        branch_j,
                        overlap: 1e-4,
                        dissipation: d,
                        dissipation_dashpot: d,
                        ..Default::default()
                    });
                }
            }
        }
    }
    let header = FrameHeader {
        schema_version: SCHEMA_VERSION,
        dim: 3,
        box_lengths: [l as f64, h as f64, l as f64],
        plate_gap: (h - 2) as f64,
        grain_count: grains.len() as u64,
        contact_count: contacts.len() as u64,
        dt: 0.2,
        ..Default::default()
    };
    Synthetic {
        header,
        grains,
        contacts,
    }
}

/// One row of the table.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AnalysisRow {
    /// Grain records per frame.
    pub grains: usize,
    /// Contact records per frame.
    pub contacts: usize,
    /// Frames analysed.
    pub frames: usize,
    /// Milliseconds per frame.
    pub ms_per_frame: f64,
    /// Grain records per second (one core).
    pub grain_records_per_s: f64,
    /// Contact records per second (one core).
    pub contact_records_per_s: f64,
    /// Analysis time over the simulator's time per frame at the default cadence.
    pub cost_fraction: f64,
    /// Instruction set of the grain loops.
    pub isa: &'static str,
    /// Milliseconds per frame of the baseline (SSE2) build of the same loops.
    pub baseline_ms_per_frame: f64,
    /// Milliseconds per frame to read every record word once (the floor).
    pub read_floor_ms_per_frame: f64,
}

/// Seconds per frame to read every 64-bit word of the frame's records once,
/// the best of three repetitions of `frames` reads.
fn read_floor(f: &Synthetic, frames: usize) -> f64 {
    let words = |g: &[GrainRecord], c: &[ContactRecord]| {
        let a: &[u64] = bytemuck::cast_slice(g);
        let b: &[u64] = bytemuck::cast_slice(c);
        // Eight independent lanes, so the sum vectorises and the loop is
        // limited by the loads.
        let mut acc = [0u64; 8];
        for w in [a, b] {
            let mut chunks = w.chunks_exact(8);
            for ch in &mut chunks {
                for (s, &x) in acc.iter_mut().zip(ch) {
                    *s = s.wrapping_add(x);
                }
            }
            for (s, &x) in acc.iter_mut().zip(chunks.remainder()) {
                *s = s.wrapping_add(x);
            }
        }
        acc.iter().fold(0u64, |s, &x| s.wrapping_add(x))
    };
    let Ok(best) = best_of_three::<std::convert::Infallible>(|| {
        let t0 = Instant::now();
        let mut sum = 0u64;
        for _ in 0..frames {
            sum = sum.wrapping_add(words(
                std::hint::black_box(&f.grains),
                std::hint::black_box(&f.contacts),
            ));
        }
        std::hint::black_box(sum);
        Ok(t0.elapsed().as_secs_f64() / frames as f64)
    });
    best
}

/// The least of three runs of `once` (interference from other processes
/// only ever adds time).
fn best_of_three<E>(mut once: impl FnMut() -> Result<f64, E>) -> Result<f64, E> {
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        best = best.min(once()?);
    }
    Ok(best)
}

/// Seconds per frame of `frames` analysed frames (after one warm-up frame),
/// the best of three repetitions (interference from other processes only
/// ever adds time). Wall time: the kernel's per-thread CPU time
/// (`/proc/thread-self/schedstat`) advances in scheduler ticks here, too
/// coarse for 20 frames of 0.4 ms.
fn time_frames(f: &mut Synthetic, frames: usize) -> anyhow::Result<f64> {
    best_of_three(|| time_frames_once(f, frames))
}

fn time_frames_once(f: &mut Synthetic, frames: usize) -> anyhow::Result<f64> {
    let mut a = Analysis::new(Settings {
        start: StartPolicy::Step(0),
        ..Settings::default()
    });
    a.begin(&RunInfo {
        run_id: "bench".into(),
        dim: 3,
        ..Default::default()
    })?;
    // One warm-up frame (fixes the grid, allocates the buffers).
    f.header.frame_index = 0;
    f.header.step = 0;
    a.frame(&Frame {
        header: &f.header,
        grains: &f.grains,
        contacts: &f.contacts,
    })?;
    let t0 = Instant::now();
    for k in 0..frames {
        f.header.frame_index = k as u64 + 1;
        f.header.step = 100 * (k as u64 + 1);
        f.header.time = 0.2 * f.header.step as f64;
        a.frame(&Frame {
            header: &f.header,
            grains: &f.grains,
            contacts: &f.contacts,
        })?;
    }
    Ok(t0.elapsed().as_secs_f64() / frames as f64)
}

/// Runs the benchmark and prints the table (stderr) and JSON (stdout).
pub fn run(quick: bool, sim_rate: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        sim_rate.is_finite() && sim_rate > 0.0,
        "--sim-rate {sim_rate}: the simulator's grain-steps per second must be a positive number"
    );
    let sizes: &[(usize, usize)] = if quick {
        &[(2000, 20), (30000, 3)]
    } else {
        &[(2000, 200), (30000, 20), (100000, 8)]
    };
    let mut rows = Vec::new();
    for &(n, frames) in sizes {
        let mut rng = SplitMix64::new(7);
        let mut f = frame(n, &mut rng);
        let best = Isa::detect();
        Isa::set_process_default(Isa::Baseline);
        let base = time_frames(&mut f, frames)?;
        Isa::set_process_default(best);
        let s = time_frames(&mut f, frames)?;
        let floor = read_floor(&f, frames);
        let sim = STEPS_PER_FRAME * f.grains.len() as f64 / sim_rate;
        rows.push(AnalysisRow {
            grains: f.grains.len(),
            contacts: f.contacts.len(),
            frames,
            ms_per_frame: 1e3 * s,
            grain_records_per_s: f.grains.len() as f64 / s,
            contact_records_per_s: f.contacts.len() as f64 / s,
            cost_fraction: s / sim,
            isa: best.name(),
            baseline_ms_per_frame: 1e3 * base,
            read_floor_ms_per_frame: 1e3 * floor,
        });
    }
    eprintln!("| grains | contacts | isa | ms/frame | baseline ms/frame (speed-up) | read floor ms/frame (analysis ÷ floor) | grain records/s | contact records/s | cost vs simulator (100 steps/frame at {sim_rate:.3e} grain-steps/s) |");
    eprintln!("|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        eprintln!(
            "| {} | {} | {} | {:.3} | {:.3} ({:.2}×) | {:.4} ({:.1}×) | {:.3e} | {:.3e} | {:.2} % |",
            r.grains,
            r.contacts,
            r.isa,
            r.ms_per_frame,
            r.baseline_ms_per_frame,
            r.baseline_ms_per_frame / r.ms_per_frame,
            r.read_floor_ms_per_frame,
            r.ms_per_frame / r.read_floor_ms_per_frame,
            r.grain_records_per_s,
            r.contact_records_per_s,
            100.0 * r.cost_fraction
        );
    }
    eprintln!("targets: at least 2.0e7 grain records/s per core; cost under 2 % of the simulator's time per frame");
    crate::cli::print_stdout(&format!("{}\n", serde_json::to_string_pretty(&rows)?))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_frame_is_consistent() {
        let mut rng = SplitMix64::new(1);
        let f = frame(2000, &mut rng);
        assert_eq!(f.header.grain_count as usize, f.grains.len());
        assert_eq!(f.header.contact_count as usize, f.contacts.len());
        let n = f.grains.len();
        assert!(f
            .contacts
            .iter()
            .all(|c| (c.i as usize) < n && (c.j as usize) < n));
        // The ids are a permutation of the record indices, not the identity.
        let mut ids: Vec<u32> = f.grains.iter().map(|g| g.id).collect();
        assert!(ids.iter().enumerate().any(|(k, &id)| id as usize != k));
        ids.sort_unstable();
        assert!(ids.iter().enumerate().all(|(k, &id)| id as usize == k));
        assert!(f.grains.iter().any(|g| g.kind == kind::FREE));
        assert!(f.contacts.len() > 2 * n);
    }
}
