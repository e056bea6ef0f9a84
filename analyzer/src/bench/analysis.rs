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
//!
//! A second table says where a frame's time goes, in nanoseconds per
//! record: the phases of [`crate::stats::ensemble::Ensemble::process`]
//! (its own clock, [`PhaseTimes`], read only in benchmarks) and the rest of
//! the frame's analysis. Next to the moment passes stand two floors of
//! their arithmetic: the register-blocked accumulation alone on one tile
//! in the L1 cache ([`crate::stats::ensemble::Ensemble::accumulation_floor`]),
//! and its multiply-adds at this core's measured peak rate
//! ([`peak_multiply_add`]), the least time any code could take for them.

use crate::analysis::{Analysis, Settings, StartPolicy};
use crate::bench::synth::SplitMix64;
use crate::source::{Consumer, Frame, RunInfo};
use crate::stats::ensemble::{AccumulationFloor, PhaseTimes};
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
    /// Where the time of a frame goes, per record (the best ISA's timed
    /// run).
    pub phases: PhaseRow,
}

/// The phases of one frame's analysis in nanoseconds per record: those of
/// [`crate::stats::ensemble::PhaseTimes`], the rest of the frame's
/// analysis outside the ensemble, and the arithmetic floor of the moment
/// passes.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct PhaseRow {
    /// Pre-pass, per grain record.
    pub pre_pass_ns_per_grain: f64,
    /// Contact loop, per contact record.
    pub contacts_ns_per_contact: f64,
    /// Moment passes, per grain record.
    pub moments_ns_per_grain: f64,
    /// The rest of `Ensemble::process`, per grain record.
    pub rest_ns_per_grain: f64,
    /// The frame's analysis outside `Ensemble::process` (steady state,
    /// block averages, bulk values), per grain record.
    pub outside_ns_per_grain: f64,
    /// [`crate::stats::ensemble::Ensemble::accumulation_floor`], per grain
    /// (the least of five).
    pub accumulation_floor_ns_per_grain: f64,
    /// The multiply-adds of the accumulation per grain.
    pub accumulation_multiply_adds_per_grain: usize,
    /// This core's peak rate ([`peak_multiply_add`], the least of five
    /// timings, each beside one of the accumulation floor's), nanoseconds
    /// per `f64` multiply-add.
    pub peak_ns_per_multiply_add: f64,
    /// That peak times the accumulation's multiply-adds: the least time any
    /// code could take for them on this core.
    pub accumulation_at_peak_ns_per_grain: f64,
}

/// One timed run: seconds per frame, the phase times, the accumulation
/// floor (seconds per grain) and the core's peak (seconds per multiply-add).
struct Timed {
    seconds: f64,
    phases: PhaseTimes,
    accumulation_floor: AccumulationFloor,
    peak: f64,
}

impl PhaseRow {
    fn new(t: &Timed, grains: usize, contacts: usize) -> Self {
        let p = &t.phases;
        let per_frame = 1e9 / p.frames.max(1) as f64;
        let per_grain = per_frame / grains as f64;
        let process = p.total();
        Self {
            pre_pass_ns_per_grain: p.pre_pass * per_grain,
            contacts_ns_per_contact: p.contacts * per_frame / contacts.max(1) as f64,
            moments_ns_per_grain: p.moments * per_grain,
            rest_ns_per_grain: p.rest * per_grain,
            outside_ns_per_grain: (t.seconds * p.frames as f64 - process) * per_grain,
            accumulation_floor_ns_per_grain: 1e9 * t.accumulation_floor.seconds_per_grain,
            accumulation_multiply_adds_per_grain: t.accumulation_floor.multiply_adds_per_grain,
            peak_ns_per_multiply_add: 1e9 * t.peak,
            accumulation_at_peak_ns_per_grain: 1e9
                * t.peak
                * t.accumulation_floor.multiply_adds_per_grain as f64,
        }
    }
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
    let Ok((best, ())) = best_of_three::<(), std::convert::Infallible>(|| {
        let t0 = Instant::now();
        let mut sum = 0u64;
        for _ in 0..frames {
            sum = sum.wrapping_add(words(
                std::hint::black_box(&f.grains),
                std::hint::black_box(&f.contacts),
            ));
        }
        std::hint::black_box(sum);
        Ok((t0.elapsed().as_secs_f64() / frames as f64, ()))
    });
    best
}

/// The run of least time of three runs of `once`, which returns a time and
/// what goes with it (interference from other processes only ever adds
/// time).
fn best_of_three<T, E>(mut once: impl FnMut() -> Result<(f64, T), E>) -> Result<(f64, T), E> {
    let mut best = once()?;
    for _ in 0..2 {
        let run = once()?;
        if run.0 < best.0 {
            best = run;
        }
    }
    Ok(best)
}

/// Seconds per frame of `frames` analysed frames (after one warm-up frame),
/// the best of three repetitions (interference from other processes only
/// ever adds time). Wall time: the kernel's per-thread CPU time
/// (`/proc/thread-self/schedstat`) advances in scheduler ticks here, too
/// coarse for 20 frames of 0.4 ms.
fn time_frames(f: &mut Synthetic, frames: usize) -> anyhow::Result<Timed> {
    let (_, timed) = best_of_three(|| {
        let t = time_frames_once(f, frames)?;
        anyhow::Ok((t.seconds, t))
    })?;
    Ok(timed)
}

/// Repetitions of the accumulation floor's tile (about 1 µs each).
const FLOOR_REPS: usize = 20_000;
/// Timings of the accumulation floor, of which the least is kept.
const FLOOR_TRIES: usize = 5;

/// Independent accumulators of [`peak_kernel`]: more than the adds'
/// latency times their throughput, and, with their weights, within the 32
/// AVX-512 registers.
const PEAK_ACCUMULATORS: usize = 12;

crate::stats::isa::dispatched! {
/// `rounds` rounds of `a_k += w_k · u` on [`PEAK_ACCUMULATORS`] independent
/// rows of eight `f64` (a multiply and an add, not fused, as in the moment
/// accumulation). `u` grows by `du` every round, so that no product is
/// hoisted out of the loop: one add more per [`PEAK_ACCUMULATORS`]
/// multiply-adds, which makes the measured peak at most 1/12 slower than
/// the core's (when the adds alone bound the loop). With AVX2 the
/// accumulators and weights need more than its 16 registers, so some
/// weights are read from L1 every round.
fn peak_kernel / peak_kernel_isa(
    rounds: usize,
    w: &[[f64; 8]; PEAK_ACCUMULATORS],
    u: [f64; 8],
    du: [f64; 8],
) -> f64 {
    let mut acc = [[0.0; 8]; PEAK_ACCUMULATORS];
    let mut u = u;
    for _ in 0..rounds {
        for (x, d) in u.iter_mut().zip(&du) {
            *x += d;
        }
        for (a, w) in acc.iter_mut().zip(w) {
            for ((x, &wk), &uk) in a.iter_mut().zip(w).zip(&u) {
                *x += wk * uk;
            }
        }
    }
    acc.iter().flatten().sum()
}
}

/// This core's rate of `f64` multiply-adds (multiply, then add) with the
/// instruction set `isa`, in seconds per multiply-add, from one timing of
/// a kernel of independent multiply-adds (about 20 ms on a 2.6 GHz AVX-512
/// core); its least over several timings is the core's peak.
pub fn peak_multiply_add(isa: Isa) -> f64 {
    const ROUNDS: usize = 2_000_000;
    let w: [[f64; 8]; PEAK_ACCUMULATORS] =
        std::array::from_fn(|k| std::array::from_fn(|l| 1.0 + 1e-3 * (8 * k + l) as f64));
    let t0 = Instant::now();
    let (u, du) = std::hint::black_box(([1e-9; 8], [1e-16; 8]));
    std::hint::black_box(peak_kernel_isa(isa, ROUNDS, &w, u, du));
    t0.elapsed().as_secs_f64() / (ROUNDS * PEAK_ACCUMULATORS * 8) as f64
}

fn time_frames_once(f: &mut Synthetic, frames: usize) -> anyhow::Result<Timed> {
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
    let no_grid = || anyhow::anyhow!("the warm-up frame fixed no grid");
    a.ensemble_mut().ok_or_else(no_grid)?.set_phase_timing(true);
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
    let seconds = t0.elapsed().as_secs_f64() / frames as f64;
    let ensemble = a.ensemble().ok_or_else(no_grid)?;
    // The floor and the peak alternately, so that the least of each comes
    // from the same minutes of a machine whose speed drifts.
    let (mut accumulation_floor, mut peak) = (None::<AccumulationFloor>, f64::INFINITY);
    for _ in 0..FLOOR_TRIES {
        let floor = ensemble
            .accumulation_floor(FLOOR_REPS)
            .ok_or_else(no_grid)?;
        if accumulation_floor.is_none_or(|a| floor.seconds_per_grain < a.seconds_per_grain) {
            accumulation_floor = Some(floor);
        }
        peak = peak.min(peak_multiply_add(ensemble.isa()));
    }
    let accumulation_floor = accumulation_floor.ok_or_else(no_grid)?;
    Ok(Timed {
        seconds,
        phases: ensemble.phase_times().unwrap_or_default(),
        accumulation_floor,
        peak,
    })
}

/// Runs the benchmark and prints the table (stderr) and JSON (stdout).
pub fn run(quick: bool, sim_rate: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        sim_rate.is_finite() && sim_rate > 0.0,
        "--sim-rate {sim_rate}: the simulator's grain-steps per second must be a positive number"
    );
    const { assert!(crate::stats::block::DEFER == 16) };
    let sizes: &[(usize, usize)] = if quick {
        &[(2000, 20), (30000, 3)]
    } else {
        // Whole multiples of the error-bar series' bursts
        // (`stats::block::DEFER` frames), so that each timed run carries
        // its share of them: with 8 frames of 100 000 grains no burst was
        // timed at all.
        &[(2000, 192), (30000, 32), (100000, 32)]
    };
    let mut rows = Vec::new();
    for &(n, frames) in sizes {
        let mut rng = SplitMix64::new(7);
        let mut f = frame(n, &mut rng);
        let best = Isa::detect();
        Isa::set_process_default(Isa::Baseline);
        let base = time_frames(&mut f, frames)?.seconds;
        Isa::set_process_default(best);
        let timed = time_frames(&mut f, frames)?;
        let s = timed.seconds;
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
            phases: PhaseRow::new(&timed, f.grains.len(), f.contacts.len()),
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
    eprintln!();
    eprintln!("where a frame's time goes, ns per record (20 M grain records/s is 50 ns a grain record, its contacts included):");
    eprintln!("| grains | pre-pass /grain | contact loop /contact (/grain) | moment passes /grain | of which the accumulation alone, in L1 (at this core's peak) /grain | rest of process /grain | outside the ensemble /grain | total /grain |");
    eprintln!("|---|---|---|---|---|---|---|---|");
    for r in &rows {
        let p = &r.phases;
        eprintln!(
            "| {} | {:.1} | {:.1} ({:.1}) | {:.1} | {:.1} ({:.1}) | {:.1} | {:.1} | {:.1} |",
            r.grains,
            p.pre_pass_ns_per_grain,
            p.contacts_ns_per_contact,
            p.contacts_ns_per_contact * r.contacts as f64 / r.grains as f64,
            p.moments_ns_per_grain,
            p.accumulation_floor_ns_per_grain,
            p.accumulation_at_peak_ns_per_grain,
            p.rest_ns_per_grain,
            p.outside_ns_per_grain,
            1e9 / r.grain_records_per_s
        );
    }
    if let Some(r) = rows.first() {
        let peaks: Vec<String> = rows
            .iter()
            .map(|r| format!("{:.3}", r.phases.peak_ns_per_multiply_add))
            .collect();
        eprintln!(
            "this core's peak ({}), measured beside each row's floor: {} ns per f64 multiply-add; the accumulation has {} a grain",
            r.isa,
            peaks.join(", "),
            r.phases.accumulation_multiply_adds_per_grain
        );
    }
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
