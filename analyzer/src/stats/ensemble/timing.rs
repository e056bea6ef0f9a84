//! The analysis's own instrumentation, compiled only with the `timing`
//! feature (off by default; the benchmarks and the analyzer's tests turn it
//! on): the phase clock of [`Ensemble::process`] ([`PhaseTimes`]), the
//! floor of its accumulation ([`Ensemble::accumulation_floor`]), this
//! core's multiply-add peak ([`peak_multiply_add`]), and the choice of the
//! instruction set of the grain passes ([`Ensemble::set_isa`]).

use super::Ensemble;
use crate::cg::frame::{accumulate, reach, TILE};
use crate::cg::isa::{dispatched, Isa};
use crate::cg::moments::STRIDE;
use std::time::Instant;

/// Wall time of each phase of [`Ensemble::process`], summed over the
/// frames processed since [`Ensemble::set_phase_timing`] turned it on
/// (benchmarks: off by default, and then no clock is read). Seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct PhaseTimes {
    /// Frames timed.
    pub frames: u64,
    /// The pre-pass over the grain records: keys, the counting sort, the
    /// plane totals (`pre_pass`).
    pub pre_pass: f64,
    /// The contact loop: the per-grain contact stress, dissipation and
    /// their flux terms ([`crate::cg::GrainTerms`]).
    pub contacts: f64,
    /// The moment passes over the grains (two on the first frame).
    pub moments: f64,
    /// The rest: the frame's bin sums, the frame-mode contraction, the
    /// run totals.
    pub rest: f64,
}

impl PhaseTimes {
    /// The four phases together: all of [`Ensemble::process`] timed.
    pub fn total(&self) -> f64 {
        self.pre_pass + self.contacts + self.moments + self.rest
    }
}

/// [`Ensemble::accumulation_floor`]'s figures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AccumulationFloor {
    /// Seconds per grain.
    pub seconds_per_grain: f64,
    /// Its multiply-adds per grain (rows of the window × padded moments).
    pub multiply_adds_per_grain: usize,
}

/// Reads the clock only when timing is on: `lap` returns the seconds since
/// the last lap (0 when off).
pub(crate) struct Laps(pub(crate) Option<Instant>);

impl Laps {
    pub(crate) fn lap(&mut self) -> f64 {
        match &mut self.0 {
            Some(t) => {
                let now = Instant::now();
                let d = now.duration_since(*t).as_secs_f64();
                *t = now;
                d
            }
            None => 0.0,
        }
    }
}

impl Ensemble {
    /// Chooses the instruction set of the grain passes (tests and
    /// benchmarks); `false` and no change when this CPU cannot run it.
    pub fn set_isa(&mut self, isa: Isa) -> bool {
        let ok = isa.supported();
        if ok {
            self.terms.isa = Some(isa);
        }
        ok
    }

    /// Turns the phase clock of [`Ensemble::process`] on (from zero) or
    /// off.
    pub fn set_phase_timing(&mut self, on: bool) {
        self.phase_times = on.then(PhaseTimes::default);
    }

    /// The phase times so far, when the clock is on.
    pub fn phase_times(&self) -> Option<PhaseTimes> {
        self.phase_times
    }

    /// The floor of the moment pass's arithmetic: the time `accumulate`
    /// alone takes to add one grain's units into the
    /// window of rows of the last frame's largest grain (`None` before a
    /// frame), timed over `reps` repetitions of one full tile whose units
    /// and weights sit in the L1 cache, with the accumulators of this
    /// instruction set. Only the multiply-adds every grain needs; no weight,
    /// unit moment or record is computed or read.
    pub fn accumulation_floor(&self, reps: usize) -> Option<AccumulationFloor> {
        let r_max = self.scratch.largest_radius()?;
        let (_, window) = reach(&self.grid, r_max);
        // Values near 1, so that no sum of the repetitions leaves the
        // normal range.
        let units: Vec<[f64; STRIDE]> = (0..TILE)
            .map(|g| std::array::from_fn(|m| 1.0 + 1e-3 * ((g * STRIDE + m) % 97) as f64))
            .collect();
        let weights: Vec<f64> = (0..2 * TILE * window)
            .map(|k| 1e-2 * (1 + k % 89) as f64)
            .collect();
        let mut rows = vec![0.0; window * STRIDE];
        let isa = self.isa();
        let t0 = Instant::now();
        accumulate_reps_isa(
            isa,
            &units,
            &weights,
            window,
            &mut rows,
            reps,
            isa == Isa::Avx512,
        );
        let seconds = t0.elapsed().as_secs_f64();
        std::hint::black_box(&rows);
        Some(AccumulationFloor {
            seconds_per_grain: seconds / (reps * TILE) as f64,
            multiply_adds_per_grain: window * STRIDE,
        })
    }
}

dispatched! {
/// [`accumulate`], `reps` times over the same tile (the benchmark of
/// [`Ensemble::accumulation_floor`]).
fn accumulate_reps / accumulate_reps_isa(
    units: &[[f64; STRIDE]],
    weights: &[f64],
    window: usize,
    rows: &mut [f64],
    reps: usize,
    wide: bool,
) -> () {
    for _ in 0..reps {
        if wide {
            accumulate::<16>(units, weights, window, rows);
        } else {
            accumulate::<8>(units, weights, window, rows);
        }
        std::hint::black_box(&mut *rows);
    }
}
}

/// Independent accumulators of [`peak_kernel`]: more than the adds'
/// latency times their throughput, and, with their weights, within the 32
/// AVX-512 registers.
const PEAK_ACCUMULATORS: usize = 12;

dispatched! {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cg::Grid;
    use crate::source::Frame;
    use grainflow_schemas::records::kind;
    use grainflow_schemas::{FrameHeader, GrainRecord};

    #[test]
    fn the_phase_clock_changes_no_result_and_times_every_frame() {
        // The same frames through two accumulators, one with the phase
        // clock on: bit-identical fields (the first frame has two moment
        // passes, the later ones one; two frames are transient); every
        // frame timed once, each phase a non-negative time, and their sum
        // within the wall time around the calls.
        let grid = Grid::new(3, 1.0, 0.5, 0.0, 6.0, 16.0, true).unwrap();
        let grains = |shift: f64| -> Vec<GrainRecord> {
            (0..24)
                .map(|k| GrainRecord {
                    id: k,
                    kind: kind::FREE,
                    radius: 0.5,
                    mass: 0.25,
                    position: [0.0, 0.25 * k as f64 + 0.1, 0.0],
                    velocity: [shift + 0.01 * k as f64, 0.002 * k as f64, -0.003],
                    ..Default::default()
                })
                .collect()
        };
        let header = FrameHeader::default();
        let frames: Vec<Vec<GrainRecord>> = (0..6).map(|f| grains(0.1 * f as f64)).collect();
        let mut plain = Ensemble::new(grid.clone(), 0.5);
        let mut timed = Ensemble::new(grid, 0.5);
        assert_eq!(timed.phase_times(), None);
        assert_eq!(timed.accumulation_floor(1), None, "no frame yet");
        timed.set_phase_timing(true);
        let mut wall = 0.0;
        for (f, g) in frames.iter().enumerate() {
            let frame = Frame {
                header: &header,
                grains: g,
                contacts: &[],
            };
            let accept = f >= 2;
            let a = plain.process(&frame, accept).unwrap().to_vec();
            let t0 = Instant::now();
            let b = timed.process(&frame, accept).unwrap().to_vec();
            wall += t0.elapsed().as_secs_f64();
            assert_eq!(a, b, "frame {f}");
        }
        let p = timed.phase_times().unwrap();
        assert_eq!(p.frames, 6);
        let phases = [p.pre_pass, p.contacts, p.moments, p.rest];
        assert!(phases.iter().all(|&x| x >= 0.0), "{p:?}");
        assert!(phases.iter().sum::<f64>() <= wall, "{p:?} against {wall} s");
        assert!(p.moments > 0.0, "{p:?}");
        // d̄ = 1, bin spacing 1/2, radius 1/2: a grain reaches the bins
        // j − 3 ..= j + 4 of its interval j, 8 rows of 64 moments.
        let floor = timed.accumulation_floor(2).unwrap();
        assert_eq!(floor.multiply_adds_per_grain, 8 * 64);
        assert!(floor.seconds_per_grain > 0.0 && floor.seconds_per_grain.is_finite());
        timed.set_phase_timing(false);
        assert_eq!(timed.phase_times(), None);
    }
}
