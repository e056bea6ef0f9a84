//! Throughput of the analysis (coarse graining, one-pass ensemble,
//! profiles): `cargo bench -p grainflow-analyzer --bench analysis [--
//! OPTIONS]` (`-- --quick` for 2 000 and 30 000 grains only; `-- --help`).
//!
//! Synthetic sheared frames ([`grainflow_testkit::frames::sheared_lattice`])
//! of 2 000, 30 000 and 100 000 grains, in grain and contact records per
//! second on one core, and its cost against the simulator's time per frame
//! at the default cadence (100 steps per frame at the simulator's
//! grain-steps/s per core: `--sim-rate`, by default 4.5 M). Every frame is
//! accepted (`start = step:0`), the step advancing by 100 per frame.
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
//! record: the phases of `Ensemble::process` (its own clock,
//! [`PhaseTimes`], compiled only with the analyzer's `timing` feature,
//! which the benchmarks turn on) and the rest of the frame's analysis.
//! Next to the moment passes stand two floors of their arithmetic: the
//! register-blocked accumulation alone on one tile in the L1 cache
//! (`Ensemble::accumulation_floor`), and its multiply-adds at this core's
//! measured peak rate ([`peak_multiply_add`]), the least time any code
//! could take for them.
//!
//! Output: the tables on stderr, the rows as JSON on stdout, and the same
//! JSON in a dated file under `analyzer/benches/results/`.
// The unit tests of these modules run in `analyzer/tests/benches.rs`
// (a bench has no test harness).
#![cfg_attr(test, allow(unused_imports, dead_code))]

#[allow(dead_code)]
use clap::Parser;
use grainflow_analyzer::analysis::{Analysis, Settings, StartPolicy};
use grainflow_analyzer::source::{Consumer, Frame, RunInfo};
use grainflow_analyzer::stats::ensemble::timing::{
    peak_multiply_add, AccumulationFloor, PhaseTimes,
};
use grainflow_analyzer::stats::isa::Isa;
use grainflow_schemas::{ContactRecord, GrainRecord};
use grainflow_testkit::frames::{sheared_lattice, ShearedLattice};
use grainflow_testkit::rng::seeded;
use std::time::Instant;

/// Simulator grain-steps per second per core used for the cost ratio when
/// `--sim-rate` is not given.
pub const SIM_GRAIN_STEPS_PER_CORE: f64 = 4.5e6;
/// Steps per frame at the default cadence.
const STEPS_PER_FRAME: f64 = 100.0;

/// Options of the analysis benchmark.
#[derive(Clone, Debug, clap::Parser)]
#[command(
    name = "analysis",
    about = "Throughput of the analysis on synthetic frames"
)]
pub struct AnalysisBenchArgs {
    /// Smaller frames (2 000 and 30 000 grains; a quick look).
    #[arg(long)]
    pub quick: bool,
    /// The simulator's grain-steps per second per core on this machine
    /// (the simulator's throughput benchmark, one thread), for the cost
    /// column.
    #[arg(long, default_value_t = SIM_GRAIN_STEPS_PER_CORE)]
    pub sim_rate: f64,
    /// Passed by `cargo bench` (no effect).
    #[arg(long, hide = true)]
    pub bench: bool,
}

fn main() {
    let args = AnalysisBenchArgs::parse();
    let r = rows(args.quick, args.sim_rate).and_then(|rows| {
        eprint!("{}", tables(&rows, args.sim_rate));
        let json = serde_json::to_string_pretty(&rows)?;
        println!("{json}");
        let file = grainflow_testkit::bench::write_result(
            env!("CARGO_MANIFEST_DIR"),
            "analysis",
            args.quick,
            serde_json::from_str(&json)?,
        )
        .map_err(anyhow::Error::msg)?;
        eprintln!("results written to {}", file.display());
        Ok(())
    });
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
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
/// [`PhaseTimes`], the rest of the frame's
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
    /// `Ensemble::accumulation_floor`, per grain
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
fn read_floor(f: &ShearedLattice, frames: usize) -> f64 {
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
fn time_frames(f: &mut ShearedLattice, frames: usize) -> anyhow::Result<Timed> {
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

fn time_frames_once(f: &mut ShearedLattice, frames: usize) -> anyhow::Result<Timed> {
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

/// Times every frame size: one row each.
pub fn rows(quick: bool, sim_rate: f64) -> anyhow::Result<Vec<AnalysisRow>> {
    anyhow::ensure!(
        sim_rate.is_finite() && sim_rate > 0.0,
        "--sim-rate {sim_rate}: the simulator's grain-steps per second must be a positive number"
    );
    const { assert!(grainflow_analyzer::stats::block::DEFER == 16) };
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
        let mut rng = seeded(7);
        let mut f = sheared_lattice(n, &mut rng);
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
    Ok(rows)
}

/// The two tables of `rows` (Markdown).
pub fn tables(rows: &[AnalysisRow], sim_rate: f64) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| grains | contacts | isa | ms/frame | baseline ms/frame (speed-up) | read floor ms/frame (analysis ÷ floor) | grain records/s | contact records/s | cost vs simulator (100 steps/frame at {sim_rate:.3e} grain-steps/s) |");
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let _ = writeln!(
        t,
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
    let _ = writeln!(
        t,
        "targets: at least 2.0e7 grain records/s per core; cost under 2 % of the simulator's time per frame");
    t.push('\n');
    let _ = writeln!(
        t,
        "where a frame's time goes, ns per record (20 M grain records/s is 50 ns a grain record, its contacts included):");
    let _ = writeln!(
        t,
        "| grains | pre-pass /grain | contact loop /contact (/grain) | moment passes /grain | of which the accumulation alone, in L1 (at this core's peak) /grain | rest of process /grain | outside the ensemble /grain | total /grain |");
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|");
    for r in rows {
        let p = &r.phases;
        let _ = writeln!(
            t,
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
        let _ = writeln!(
        t,
            "this core's peak ({}), measured beside each row's floor: {} ns per f64 multiply-add; the accumulation has {} a grain",
            r.isa,
            peaks.join(", "),
            r.phases.accumulation_multiply_adds_per_grain
        );
    }
    t
}
