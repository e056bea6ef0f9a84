//! Exact streaming ensemble averages of the bin fields (SPEC §6, §7).
//!
//! # Two fluctuation definitions
//! `u'_g = u_g − ⟨u⟩(y_g)`, the mean profile evaluated at the grain centre
//! with the hat basis of [`crate::cg::streamlines`] (linear between bin
//! centres, constant beyond the ends; a node whose bin holds no grain takes
//! the value of the nearest filled node, the lower one on a tie):
//! * [`Fluctuation::Ensemble`] (default, the paper's): `⟨u⟩` is the time
//!   average over all accepted frames of the frames' bin values,
//!   `⟨u⟩_b = Σ_f Σ_g W̃_gb u_g / Σ_f Σ_g W̃_gb` with the per-mass weights
//!   `W̃` of [`crate::cg::streamlines`] (`Σ_g W̃_gb = 1` in a frame whose bin
//!   holds a grain);
//! * [`Fluctuation::Frame`]: `⟨u⟩` is the same frame's profile.
//!
//! Ensemble averages: per-volume fields are the mean over accepted frames of
//! the frame's `[f]_b`; per-mass fields the mean over the accepted frames in
//! which the bin holds a grain of the frame's `{f}_b`,
//! `Σ_f Σ_g W̃_gb f_g / Σ_f Σ_g W̃_gb`.
//!
//! # One pass, exactly
//! The ensemble mean is not known while streaming, but it is a combination of
//! the hat functions, so every fluctuation moment expands into raw moments
//! weighted by polynomials in the grain's interval fraction `t`. Velocities
//! are first shifted by a reference profile `R(y)` (the shift the first
//! accepted frame used, in the same basis; see [`Ensemble`]):
//! `v_g = u_g − R(y_g)`, so with
//! `δ_b = ⟨u⟩_b − R_b`, `u'_g = v_g − a − t b` where, for the grain's
//! interval `j`, `a = δ_j`, `b = δ_{j+1} − δ_j`. Per bin `B` and interval `j`
//! the accumulator holds, with `W = W_gB` and `ρ = m_g/V_g`,
//! `ΣW̃ t^k (k ≤ 2)`, `ΣW̃ t^k v (k ≤ 1)`, `ΣW̃|v|²`, `ΣW̃ρ` (per-mass
//! weights: `⟨u⟩`, `T`, the grain density); `ΣW`, `ΣρW t^k (k ≤ 3)`,
//! `ΣρW t^k v (k ≤ 2)`, `ΣρW v⊗v`, `ΣρW t v v_y`, `ΣρW t^k |v|² (k ≤ 1)`,
//! `ΣρW|v|² v_y`; `ΣW σ_iy v_i`, `ΣW t^k σ_iy (k ≤ 1)` — 47 numbers, enough
//! for `φ`, `T` (quadratic), the kinetic stress (quadratic), the kinetic
//! part of `q_y` (cubic) and its contact part (linear). At report time `δ`
//! is formed from the same moments and contracted with them ([`contract`]).
//! Seven plain sums share the rows (`ΣW σ_ij` for the six components other
//! than `σ_iy`, and `ΣW χ/V`), so that one pass over the grains gives every
//! per-bin sum of the frame: 54 numbers per (bin, interval). The per-mass
//! weights need the frame's plane totals, from a first, lighter pass over
//! the grains (their slices only).
//!
//! Numerics: within a frame the moments are plain `f64` sums of shifted
//! (small) velocities, summed plainly over blocks of `FOLD_EVERY` (32) frames;
//! the run totals are Neumaier-compensated sums of those block totals, so
//! the result does not degrade with the number of frames or
//! with the size of the mean velocity relative to the fluctuations.
//! [`TwoPass`] is the straightforward two-pass reference used by the tests.
//!
//! Frame mode uses the same moments: each frame's are contracted with that
//! frame's own `δ` and the contracted values are summed over frames.

use crate::cg::streamlines::{
    plane_weights, CommonPlanes, PlaneTable, PLANES_PER_BIN, WEIGHT_LANES,
};
use crate::cg::{GrainTerms, Grid, Primary};
use crate::source::Frame;
use crate::stats::isa::{dispatched, Isa};
use crate::stats::Neumaier;
use grainflow_schemas::records::kind;
use std::time::Instant;

/// Which mean the fluctuations are taken about.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fluctuation {
    /// About the time-averaged profile (the paper's choice).
    #[default]
    Ensemble,
    /// About the same frame's profile.
    Frame,
}

/// Errors of the accumulation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnsembleError {
    /// A grain larger than the band of the accumulators allows (twice the
    /// largest radius of the first frame).
    #[error("frame {frame}: grain {id} has radius {radius}, more than the bound {bound} fixed from the first frame")]
    RadiusTooLarge {
        /// Frame index.
        frame: u64,
        /// Grain id.
        id: u32,
        /// Its radius.
        radius: f64,
        /// The bound.
        bound: f64,
    },
}

// Moment layout per (bin, interval). The first `MASS_MOMENTS` are
// weighted by the per-mass weights `W̃` (velocity, temperature, grain
// density), the others by the per-volume weights `W`.
const W0: usize = 0;
const WV0: usize = 3;
const WV1: usize = 6;
const WE: usize = 9;
/// `ΣW̃ ρ` (the per-mass grain density).
const WRHO: usize = 10;
/// Moments weighted by `W̃`.
const MASS_MOMENTS: usize = 11;
/// `ΣW` (the packing fraction).
const WVOL: usize = 11;
const R0: usize = 12;
const RV0: usize = 16;
const RV1: usize = 19;
const RV2: usize = 22;
const RVV: usize = 25;
const RVVY1: usize = 34;
const RE0: usize = 37;
const RE1: usize = 38;
const REY: usize = 39;
const SV: usize = 40;
const SY0: usize = 41;
const SY1: usize = 44;
/// `ΣW σ_ij` for the six components that are not `σ_iy`, in the order of
/// [`SIGMA_OTHER`], then `ΣW χ_g/V_g`: the plain per-bin sums, kept in the
/// same rows so one accumulation serves both.
const SO: usize = 47;
const CHI: usize = 53;
/// The row-major `σ` indices of `SO..SO + 6`.
const SIGMA_OTHER: [usize; 6] = [0, 2, 3, 5, 6, 8];
/// Moments per (bin, interval).
pub const MOMENTS: usize = 54;
/// Plain per-bin sums: `ΣW σ_g` (9) and `ΣW χ_g/V_g`.
const PLAIN: usize = 10;
/// Frame-mode contracted values per bin: T numerator, K (9), q_kin, q_con.
const FRAME_VALUES: usize = 12;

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
    /// their flux terms ([`GrainTerms`]).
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
struct Laps(Option<Instant>);

impl Laps {
    fn lap(&mut self) -> f64 {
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

/// Fluctuation sums of one bin after contraction (before normalisation).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Contracted {
    /// `ΣW ½|u'|²`.
    pub temperature: f64,
    /// `ΣρW u'_i u'_j`.
    pub kinetic: [f64; 9],
    /// `ΣρW ½|u'|² u'_y`.
    pub flux_kinetic: f64,
    /// `−ΣW σ_iy u'_i`.
    pub flux_contact: f64,
}

/// Contracts the moments `m` of one (bin, interval) entry with the interval's
/// mean-minus-reference `a + t b`, adding to `out`.
pub fn contract(m: &[f64], a: [f64; 3], b: [f64; 3], out: &mut Contracted) {
    let dot = |x: [f64; 3], y: [f64; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
    let (aa, ab, bb) = (dot(a, a), dot(a, b), dot(b, b));
    let mut t = m[WE] + aa * m[W0] + 2.0 * ab * m[W0 + 1] + bb * m[W0 + 2];
    for i in 0..3 {
        t -= 2.0 * (a[i] * m[WV0 + i] + b[i] * m[WV1 + i]);
    }
    out.temperature += 0.5 * t;
    for i in 0..3 {
        for j in 0..3 {
            out.kinetic[3 * i + j] += m[RVV + 3 * i + j]
                - a[j] * m[RV0 + i]
                - b[j] * m[RV1 + i]
                - a[i] * m[RV0 + j]
                - b[i] * m[RV1 + j]
                + a[i] * a[j] * m[R0]
                + (a[i] * b[j] + b[i] * a[j]) * m[R0 + 1]
                + b[i] * b[j] * m[R0 + 2];
        }
    }
    // ½ Σ ρW |v − c|² (v_y − c_y), c = a + t b.
    let (ay, by) = (a[1], b[1]);
    let t1 = m[REY];
    let t2 = ay * m[RE0] + by * m[RE1];
    let mut t3 = 0.0;
    let mut t4 = 0.0;
    for i in 0..3 {
        t3 += a[i] * m[RVV + 3 * i + 1] + b[i] * m[RVVY1 + i];
        t4 +=
            a[i] * ay * m[RV0 + i] + (a[i] * by + b[i] * ay) * m[RV1 + i] + b[i] * by * m[RV2 + i];
    }
    let t5 = aa * m[RV0 + 1] + 2.0 * ab * m[RV1 + 1] + bb * m[RV2 + 1];
    let t6 = aa * ay * m[R0]
        + (aa * by + 2.0 * ab * ay) * m[R0 + 1]
        + (2.0 * ab * by + bb * ay) * m[R0 + 2]
        + bb * by * m[R0 + 3];
    out.flux_kinetic += 0.5 * (t1 - t2 - 2.0 * t3 + 2.0 * t4 + t5 - t6);
    let mut c = m[SV];
    for i in 0..3 {
        c -= a[i] * m[SY0 + i] + b[i] * m[SY1 + i];
    }
    out.flux_contact -= c;
}

/// Fills the nodes whose weight is zero with the nearest filled node (the
/// lower one on a tie). Returns false when no node is filled.
pub fn fill_empty_nodes(nodes: &mut [[f64; 3]], weight: &[f64]) -> bool {
    fill_empty(nodes, |b| weight[b] > 0.0)
}

/// [`fill_empty_nodes`] with the filled nodes given by `filled`; one sweep,
/// no allocation.
fn fill_empty(nodes: &mut [[f64; 3]], filled: impl Fn(usize) -> bool) -> bool {
    let n = nodes.len();
    let next_filled = |from: usize| (from..n).find(|&k| filled(k));
    let Some(first) = next_filled(0) else {
        return false;
    };
    // `lo`: the last filled node below `b`; `hi`: the first filled at or
    // above `b` (filled nodes are never overwritten).
    let (mut lo, mut hi) = (None, Some(first));
    for b in 0..n {
        if hi.is_some_and(|h| h < b) {
            hi = next_filled(b);
        }
        if filled(b) {
            lo = Some(b);
            continue;
        }
        let pick = match (lo, hi) {
            (Some(l), Some(h)) if h - b < b - l => h,
            (Some(l), _) => l,
            (None, Some(h)) => h,
            (None, None) => unreachable!("a filled node exists"),
        };
        nodes[b] = nodes[pick];
    }
    true
}

/// Row stride of the moment arrays (54 moments padded to 56, so that rows
/// are whole vector registers: seven of AVX-512, fourteen of AVX2).
const STRIDE: usize = 56;
/// Rows of the accumulator blocks of [`accumulate`].
const ACC_ROWS: usize = 4;
/// Grains are sorted by interval in chunks of this many records, so that a
/// chunk's records stay in the L2 cache while its intervals are visited.
const CHUNK: usize = 4096;
/// Grains of one interval whose units and weights are formed, then added,
/// together: a tile of units (448 bytes a grain) and weights stays in the
/// L1 cache while the accumulator blocks pass over it.
const TILE: usize = 32;
/// Per-bin sums of a frame, from its moment rows: `ΣW`, `ΣW̃ρ`, `ΣW σ` (9),
/// `ΣW χ/V`, `ΣW̃`.
const BIN_SUMS: usize = 13;
const B_W: usize = 0;
const B_RHO: usize = 1;
const B_SIGMA: usize = 2;
const B_CHI: usize = 11;
const B_MASS: usize = 12;
/// Frames summed in plain `f64` before their block total enters the
/// compensated run sum.
const FOLD_EVERY: u32 = 32;

/// Per-frame scratch of the moment pass.
#[derive(Clone, Debug, Default)]
struct Scratch {
    /// Interval of each record (`u32::MAX`: not a free grain).
    key: Vec<u32>,
    /// Interval fraction `t` of each record.
    t: Vec<f64>,
    /// Largest free-grain radius of each chunk.
    chunk_radius: Vec<f64>,
    /// Per chunk of [`CHUNK`] records, the start of each interval's grains
    /// in the chunk's part of `order` (`intervals + 1` entries a chunk).
    start: Vec<u32>,
    /// Next free place of each interval in `order` (the sort's cursor).
    fill: Vec<u32>,
    /// Per chunk, its free grains' record indices (within the chunk)
    /// sorted by interval, at the chunk's own records' places.
    order: Vec<u32>,
    /// Height and radius of the grains of one interval whose slices are
    /// summed on the common grid of the planes.
    on_grid: Vec<[f64; 2]>,
    /// Unit moments of one tile of an interval's grains.
    units: Vec<[f64; STRIDE]>,
    /// Window weights of one interval's grains: per grain `window` weights
    /// `W`, then `window` per-mass weights `W̃`.
    weights: Vec<f64>,
    /// Height and radius of the grains of one interval whose slices are
    /// summed bin by bin: all of them without a common grid of the planes,
    /// else those of an end interval that lie beyond the grid.
    by_bins: Vec<[f64; 2]>,
    /// The planes' heights ([`PlaneTable::heights`]).
    plane_heights: PlaneTable,
    /// The frame's plane totals `D_bk`.
    plane_totals: PlaneTable,
    /// With a common grid of the planes ([`CommonPlanes`]), the frame's
    /// totals of its points from [`Scratch::grid_first`] on.
    grid_totals: Vec<f64>,
    /// The common grid's point of `grid_totals[0]`.
    grid_first: i64,
    /// The frame's per-mass plane coefficients `c_bk`.
    plane_coefficients: PlaneTable,
}

/// The streaming accumulator of one run.
///
/// Moments are stored interval-major: row `j·slots + q` holds the moments
/// of the grains of interval `j` in bin `b = j + q − half_band`, so the
/// bins a grain reaches are consecutive rows. The rows also hold the plain
/// per-bin sums (`ΣW σ`, `ΣW χ/V`), so a frame is one pass over the grains
/// (`moment_pass`); the frame's moments are added to a plain block sum,
/// and every `FOLD_EVERY` (32) frames the block enters the
/// Neumaier-compensated run totals.
///
/// The shift `R(y)` of a frame's velocities is the run's reference for an
/// accepted frame, fixed at the first accepted frame to the shift that frame
/// used; otherwise the previous frame's own profile; and for the very first
/// frame its own profile, found by a first pass with no shift. Any shift
/// gives the same results up to rounding (the contraction removes it
/// exactly); one close to the profile keeps the moments small.
#[derive(Clone, Debug)]
pub struct Ensemble {
    grid: Grid,
    half_band: usize,
    radius_bound: f64,
    terms: GrainTerms,
    // Per-frame scratch, reused.
    scratch: Scratch,
    frame_moments: Vec<f64>,
    /// The slots the last moment pass may have written (all other rows of
    /// `frame_moments` are zero).
    frame_band: Band,
    frame_bins: Vec<[f64; BIN_SUMS]>,
    frame_profile: Vec<[f64; 3]>,
    shift: Vec<[f64; 3]>,
    frame_primary: Vec<Primary>,
    /// The last frame's own profile (filled), the next transient frame's
    /// shift.
    previous_profile: Option<Vec<[f64; 3]>>,
    // Run totals.
    reference: Option<Vec<[f64; 3]>>,
    block_moments: Vec<f64>,
    block_frames: u32,
    run_moments: Vec<Neumaier>,
    run_plain: Vec<Neumaier>,
    run_frame_values: Vec<Neumaier>,
    frames: u64,
    phase_times: Option<PhaseTimes>,
}

impl Ensemble {
    /// An empty accumulator on `grid`; `max_radius` is the largest free-grain
    /// radius of the first frame (grains up to twice it are accepted).
    pub fn new(grid: Grid, max_radius: f64) -> Self {
        let radius_bound = (2.0 * max_radius).max(grid.mean_diameter);
        // + 3: the moment pass's window of a grain of radius up to the bound
        // ends at most three slots past its reach (see `moment_pass_in`).
        let half_band =
            ((grid.mean_diameter + radius_bound) / grid.bin_spacing).ceil() as usize + 3;
        let n = grid.n_bins;
        let points = grid_points(&grid, radius_bound);
        let slots = 2 * half_band + 1;
        let rows = (n - 1) * slots;
        Self {
            half_band,
            radius_bound,
            terms: GrainTerms::with_isa(Isa::detect_cached()),
            scratch: Scratch {
                plane_heights: PlaneTable::heights(&grid, half_band, half_band + 8),
                plane_totals: PlaneTable::new(n, half_band, half_band + 8),
                plane_coefficients: PlaneTable::new(n, half_band, half_band + 8),
                grid_totals: vec![0.0; points.map_or(0, |(_, len)| len)],
                grid_first: points.map_or(0, |(first, _)| first),
                ..Scratch::default()
            },
            frame_moments: vec![0.0; rows * STRIDE],
            frame_band: Band::empty(half_band),
            frame_bins: vec![[0.0; BIN_SUMS]; n],
            frame_profile: vec![[0.0; 3]; n],
            shift: vec![[0.0; 3]; n],
            frame_primary: vec![Primary::default(); n],
            previous_profile: None,
            reference: None,
            block_moments: vec![0.0; rows * STRIDE],
            block_frames: 0,
            run_moments: vec![Neumaier::default(); rows * STRIDE],
            run_plain: vec![Neumaier::default(); n * PLAIN],
            run_frame_values: vec![Neumaier::default(); n * FRAME_VALUES],
            frames: 0,
            phase_times: None,
            grid,
        }
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The instruction set of the grain passes ([`Isa::detect`] by default).
    pub fn isa(&self) -> Isa {
        self.terms.isa()
    }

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
        let r_max = self.scratch.chunk_radius.iter().copied().reduce(f64::max)?;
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

    /// Accepted frames so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The per-grain contact terms of the last processed frame.
    pub fn grain_terms(&self) -> &GrainTerms {
        &self.terms
    }

    /// Coarse-grains `frame`; when `accept`, folds it into the run totals.
    /// Returns the frame's own primary fields (frame fluctuations).
    pub fn process(
        &mut self,
        frame: &Frame<'_>,
        accept: bool,
    ) -> Result<&[Primary], EnsembleError> {
        let grid = &self.grid;
        let n = grid.n_bins;
        let isa = self.terms.isa();
        let mut laps = Laps(self.phase_times.is_some().then(Instant::now));
        // The grain records' keys and the frame's plane totals first (they
        // depend on positions alone, so the very first frame's two moment
        // passes share them); the same pass checks that the contact loop's id
        // map still fits the records, so the contact loop does not read the
        // grain records again.
        let fits = pre_pass_isa(
            isa,
            grid,
            frame,
            &self.terms,
            self.radius_bound,
            &mut self.scratch,
        )
        .map_err(|(id, radius)| EnsembleError::RadiusTooLarge {
            frame: frame.header.frame_index,
            id,
            radius,
            bound: self.radius_bound,
        })?;
        let pre = laps.lap();
        self.terms.compute_with_map_check(frame, fits);
        let contacts = laps.lap();
        let (mut moments, mut rest) = (0.0, 0.0);
        let first_pass = match (accept, &self.reference, &self.previous_profile) {
            (true, Some(r), _) | (_, _, Some(r)) => {
                self.shift.copy_from_slice(r);
                false
            }
            _ => {
                self.shift.iter_mut().for_each(|x| *x = [0.0; 3]);
                true
            }
        };
        let mut any = false;
        for pass in 0..=usize::from(first_pass) {
            rest += laps.lap();
            moment_pass_isa(
                isa,
                grid,
                frame,
                &self.terms,
                &self.shift,
                &mut self.scratch,
                &mut self.frame_moments,
                &mut self.frame_band,
                isa == Isa::Avx512,
            );
            moments += laps.lap();
            let (bins, profile) = (&mut self.frame_bins, &mut self.frame_profile);
            frame_sums(
                &self.frame_moments,
                &self.shift,
                self.frame_band,
                bins,
                profile,
            );
            any = fill_empty(profile, |b| bins[b][B_MASS] > 0.0);
            if !any {
                break;
            }
            if pass == 0 && first_pass {
                // The very first frame: again, shifted by its own profile.
                self.shift.copy_from_slice(&self.frame_profile);
            }
        }
        if any {
            if accept && self.reference.is_none() {
                self.reference = Some(self.shift.clone());
            }
            match &mut self.previous_profile {
                Some(p) => p.copy_from_slice(&self.frame_profile),
                None => self.previous_profile = Some(self.frame_profile.clone()),
            }
        } else {
            // No grain in any bin: the frame adds no moments (cleared, so
            // that not even 0 · ∞ from a non-finite record far outside the
            // bins reaches the totals).
            self.frame_band.clear(&mut self.frame_moments, n - 1);
        }
        // Frame-mode contraction: δ = frame profile − shift.
        let area = grid.plane_size;
        for b in 0..n {
            let mut c = Contracted::default();
            if any {
                contract_bin(
                    &self.frame_moments,
                    b,
                    self.frame_band,
                    n,
                    |j| sub(self.frame_profile[j], self.shift[j]),
                    &mut c,
                );
            }
            let s = &self.frame_bins[b];
            let wm = s[B_MASS];
            let mut contact = [0.0; 9];
            for i in 0..9 {
                contact[i] = s[B_SIGMA + i] / area;
            }
            self.frame_primary[b] = Primary {
                y: grid.bin_centre(b),
                packing_fraction: s[B_W] / area,
                grain_density: (wm > 0.0).then(|| s[B_RHO] / wm),
                velocity: (wm > 0.0).then_some(self.frame_profile[b]),
                granular_temperature: (wm > 0.0).then(|| c.temperature / wm),
                contact_stress: contact,
                kinetic_stress: c.kinetic.map(|x| -x / area),
                flux_contact: c.flux_contact / area,
                flux_kinetic: c.flux_kinetic / area,
                dissipation: s[B_CHI] / area,
            };
            if accept {
                let fv = &mut self.run_frame_values[b * FRAME_VALUES..(b + 1) * FRAME_VALUES];
                fv[0].add(c.temperature);
                for i in 0..9 {
                    fv[1 + i].add(c.kinetic[i]);
                }
                fv[10].add(c.flux_kinetic);
                fv[11].add(c.flux_contact);
                let rp = &mut self.run_plain[b * PLAIN..(b + 1) * PLAIN];
                for i in 0..9 {
                    rp[i].add(s[B_SIGMA + i]);
                }
                rp[9].add(s[B_CHI]);
            }
        }
        if accept {
            // Only the rows the frame may have written (the others are 0),
            // and only the moments before the plain sums `SO..=CHI`: the run
            // takes those from `run_plain`, and nothing reads them from the
            // run totals.
            for range in self.frame_band.row_ranges(n - 1) {
                let (block, rows) = (
                    &mut self.block_moments[range.clone()],
                    &self.frame_moments[range],
                );
                for (b, m) in block
                    .chunks_exact_mut(STRIDE)
                    .zip(rows.chunks_exact(STRIDE))
                {
                    for (r, &x) in b[..SO].iter_mut().zip(&m[..SO]) {
                        *r += x;
                    }
                }
            }
            self.block_frames += 1;
            if self.block_frames == FOLD_EVERY {
                self.fold_block();
            }
            self.frames += 1;
        }
        rest += laps.lap();
        if let Some(p) = &mut self.phase_times {
            p.frames += 1;
            p.pre_pass += pre;
            p.contacts += contacts;
            p.moments += moments;
            p.rest += rest;
        }
        Ok(&self.frame_primary)
    }

    /// Adds the block sum to the compensated run totals and clears it.
    fn fold_block(&mut self) {
        for (r, x) in self
            .run_moments
            .iter_mut()
            .zip(self.block_moments.iter_mut())
        {
            if *x != 0.0 {
                r.add(*x);
                *x = 0.0;
            }
        }
        self.block_frames = 0;
    }

    /// The run's moment totals (compensated totals plus the open block).
    fn moment_totals(&self) -> Vec<f64> {
        self.run_moments
            .iter()
            .zip(&self.block_moments)
            .map(|(r, &x)| {
                let mut r = *r;
                r.add(x);
                r.value()
            })
            .collect()
    }

    /// The rows `(j, row index)` of bin `b`: intervals `j ∈ [b − h, b + h]`
    /// that exist (`0 ≤ j ≤ n − 2`).
    fn bin_rows(&self, b: usize) -> impl Iterator<Item = (usize, usize)> {
        Band::full(self.half_band).bin_rows(b, self.grid.n_bins)
    }

    /// The primary fields of the last processed frame (frame fluctuations).
    pub fn frame_primary(&self) -> &[Primary] {
        &self.frame_primary
    }

    /// The ensemble mean profile on the bin centres (`None` before the first
    /// accepted frame or when no bin ever held a grain), empty nodes filled.
    pub fn mean_profile(&self) -> Option<Vec<[f64; 3]>> {
        let moments = self.moment_totals();
        let delta = self.mean_offset(&moments)?;
        let r = self.reference.as_ref()?;
        Some(
            (0..self.grid.n_bins)
                .map(|b| add(r[b], delta.0[b]))
                .collect(),
        )
    }

    /// `δ_b = ⟨u⟩_b − R_b` from the moment totals, and the bin weights.
    fn mean_offset(&self, moments: &[f64]) -> Option<(Vec<[f64; 3]>, Vec<f64>)> {
        let r = self.reference.as_ref()?;
        let n = self.grid.n_bins;
        let mut delta = vec![[0.0; 3]; n];
        let mut weight = vec![0.0; n];
        for b in 0..n {
            let mut num = [Neumaier::default(); 3];
            let mut w = Neumaier::default();
            for (j, row) in self.bin_rows(b) {
                let m = &moments[row * STRIDE..row * STRIDE + MOMENTS];
                let (w0, w1) = (m[W0], m[W0 + 1]);
                w.add(w0);
                for i in 0..3 {
                    num[i].add(m[WV0 + i]);
                    num[i].add((r[j][i] - r[b][i]) * w0);
                    num[i].add((r[j + 1][i] - r[j][i]) * w1);
                }
            }
            weight[b] = w.value();
            if weight[b] > 0.0 {
                delta[b] = num.map(|x| x.value() / weight[b]);
            }
        }
        fill_empty_nodes(&mut delta, &weight).then_some((delta, weight))
    }

    /// The ensemble-averaged primary fields of the accepted frames with the
    /// chosen fluctuation definition (`None` before the first accepted frame).
    pub fn primary(&self, mode: Fluctuation) -> Option<Vec<Primary>> {
        if self.frames == 0 {
            return None;
        }
        let n = self.grid.n_bins;
        let nf = self.frames as f64;
        let area = self.grid.plane_size;
        let r = self.reference.as_ref()?;
        let moments = self.moment_totals();
        let (delta, weight) = self.mean_offset(&moments)?;
        Some(
            (0..n)
                .map(|b| {
                    let c = match mode {
                        Fluctuation::Ensemble => {
                            let mut c = Contracted::default();
                            let band = Band::full(self.half_band);
                            contract_bin(&moments, b, band, n, |j| delta[j], &mut c);
                            c
                        }
                        Fluctuation::Frame => {
                            let fv =
                                &self.run_frame_values[b * FRAME_VALUES..(b + 1) * FRAME_VALUES];
                            let mut kinetic = [0.0; 9];
                            for i in 0..9 {
                                kinetic[i] = fv[1 + i].value();
                            }
                            Contracted {
                                temperature: fv[0].value(),
                                kinetic,
                                flux_kinetic: fv[10].value(),
                                flux_contact: fv[11].value(),
                            }
                        }
                    };
                    let w = weight[b];
                    let (mut rho, mut volume) = (0.0, 0.0);
                    for (_, row) in self.bin_rows(b) {
                        rho += moments[row * STRIDE + WRHO];
                        volume += moments[row * STRIDE + WVOL];
                    }
                    let p = &self.run_plain[b * PLAIN..(b + 1) * PLAIN];
                    let mut contact = [0.0; 9];
                    for i in 0..9 {
                        contact[i] = p[i].value() / (nf * area);
                    }
                    Primary {
                        y: self.grid.bin_centre(b),
                        packing_fraction: volume / (nf * area),
                        grain_density: (w > 0.0).then(|| rho / w),
                        velocity: (w > 0.0).then(|| add(r[b], delta[b])),
                        granular_temperature: (w > 0.0).then(|| c.temperature / w),
                        contact_stress: contact,
                        kinetic_stress: c.kinetic.map(|x| -x / (nf * area)),
                        flux_contact: c.flux_contact / (nf * area),
                        flux_kinetic: c.flux_kinetic / (nf * area),
                        dissipation: p[9].value() / (nf * area),
                    }
                })
                .collect(),
        )
    }
}

/// A frame's per-bin sums and its own velocity profile from its moment
/// rows (moments of velocities shifted by `shift`): `ΣW`, `ΣWρ`, `ΣW σ`,
/// `ΣW χ/V`, and `⟨u⟩_b = R_b + Σ_j [ΣW v + (R_j − R_b) ΣW + (R_{j+1} − R_j)
/// ΣW t] / ΣW` (0 where the bin holds no grain).
fn frame_sums(
    moments: &[f64],
    shift: &[[f64; 3]],
    band: Band,
    bins: &mut [[f64; BIN_SUMS]],
    profile: &mut [[f64; 3]],
) {
    let n = bins.len();
    for b in 0..n {
        let mut x = [0.0; BIN_SUMS];
        let mut num = [0.0; 3];
        for (j, row) in band.bin_rows(b, n) {
            let m = &moments[row * STRIDE..row * STRIDE + MOMENTS];
            let (w0, w1) = (m[W0], m[W0 + 1]);
            x[B_MASS] += w0;
            x[B_W] += m[WVOL];
            x[B_RHO] += m[WRHO];
            for i in 0..3 {
                num[i] += m[WV0 + i]
                    + (shift[j][i] - shift[b][i]) * w0
                    + (shift[j + 1][i] - shift[j][i]) * w1;
                x[B_SIGMA + 3 * i + 1] += m[SY0 + i];
            }
            for (k, &c) in SIGMA_OTHER.iter().enumerate() {
                x[B_SIGMA + c] += m[SO + k];
            }
            x[B_CHI] += m[CHI];
        }
        let w = x[B_MASS];
        profile[b] = if w > 0.0 {
            [
                shift[b][0] + num[0] / w,
                shift[b][1] + num[1] / w,
                shift[b][2] + num[2] / w,
            ]
        } else {
            [0.0; 3]
        };
        bins[b] = x;
    }
}

/// How far the grains of one interval reach, for a chunk whose largest
/// free radius is `r_max`: a grain of interval `j` reaches the bins
/// `j − f ..= j + 1 + f`, `f = ⌊(d̄ + r_max)/s + 10⁻⁹⌋`, so its window of
/// the moment pass is `2f + 2` rows rounded up to whole accumulator blocks.
/// The margin keeps in the window a bin whose outermost plane a grain meets
/// by rounding alone: where `(d̄ + r_max)/s` is a whole number computed a
/// little below it, or a grain a little below `y_j` is counted in interval
/// `j`. Such a plane may be a grid point that bins inside the window share
/// ([`CommonPlanes`]), whose total then holds the grain's slice, so the
/// moment pass must weigh the grain in that bin too (or its per-mass
/// weights would not sum to 1). Returns `(f, window)`.
#[inline(always)]
fn reach(grid: &Grid, r_max: f64) -> (usize, usize) {
    let f = ((grid.mean_diameter + r_max) / grid.bin_spacing + 1e-9) as usize;
    (f, (2 * f + 2).next_multiple_of(ACC_ROWS))
}

/// The points of the common grid of `grid`'s planes ([`CommonPlanes`])
/// that an interval's grains reach, for grains up to radius `r_max`:
/// `(e, lanes)`, the window of interval `j` being the `lanes` points from
/// `n_s j − e` (`e` steps beyond `r_max`, and one more; a whole number of
/// [`WEIGHT_LANES`]).
#[inline(always)]
fn grid_reach(c: CommonPlanes, r_max: f64) -> (i64, usize) {
    let e = (r_max / c.step).ceil() as i64 + 1;
    (
        e,
        ((c.per_bin + 2 * e + 1) as usize).next_multiple_of(WEIGHT_LANES),
    )
}

/// The first point and the number of points of [`Scratch::grid_totals`]
/// for grains up to radius `radius_bound` (`None`: no common grid): every
/// interval's window and every plane of a real bin.
fn grid_points(grid: &Grid, radius_bound: f64) -> Option<(i64, usize)> {
    let c = grid.common_planes()?;
    let (e, _) = grid_reach(c, radius_bound);
    // The planes of the real bins reach 5 n_h = d̄/δ ≤ e points beyond the
    // first and the last bin centre (radius_bound ≥ d̄).
    let first = -e.max(5 * c.per_plane);
    // A window of interval j ends before n_s (j + 1) + e' + 8 for its
    // chunk's e' ≤ e.
    let last = c.per_bin * (grid.n_bins as i64 - 1) + e.max(5 * c.per_plane) + WEIGHT_LANES as i64;
    Some((first, (last - first) as usize))
}

dispatched! {
/// The pass over the grain records that the moment passes need first: every
/// free grain's interval and fraction (its key), each chunk's records
/// sorted by interval (a counting sort), the largest free radius of each
/// chunk, and the frame's plane totals, from which the per-mass plane
/// coefficients follow (the per-mass weights need them before any grain's
/// moments): the slices of an interval's grains with the planes of the bins
/// they reach, j − f ..= j + 1 + f for the chunk's largest grain
/// ([`reach`]), summed in registers; with a common grid of the planes
/// ([`CommonPlanes`]) the slices with the grid's points the interval's
/// grains reach ([`grid_reach`]), each taken once, from which the bins'
/// totals are read at the end. The same
/// pass checks the records against the contact loop's id map
/// ([`GrainTerms::map_fits`]). Returns whether the map fits, or the id and
/// radius of a free grain over the radius bound.
fn pre_pass / pre_pass_isa(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    radius_bound: f64,
    scratch: &mut Scratch,
) -> Result<bool, (u32, f64)> {
    if grid.dim == 3 {
        pre_pass_in::<3>(grid, frame, terms, radius_bound, scratch)
    } else {
        pre_pass_in::<2>(grid, frame, terms, radius_bound, scratch)
    }
}
}

/// [`pre_pass`] in dimension `DIM` (the grid's), fixed at compile time.
#[inline(always)]
fn pre_pass_in<const DIM: u32>(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    radius_bound: f64,
    sc: &mut Scratch,
) -> Result<bool, (u32, f64)> {
    let intervals = grid.n_bins - 1;
    let mut fits = terms.map_len() == frame.grains.len();
    sc.plane_totals.clear();
    sc.grid_totals.iter_mut().for_each(|x| *x = 0.0);
    sc.key.clear();
    sc.t.clear();
    sc.chunk_radius.clear();
    sc.start.clear();
    sc.order.clear();
    sc.order.resize(frame.grains.len(), 0);
    for (c, chunk) in frame.grains.chunks(CHUNK).enumerate() {
        let base = c * CHUNK;
        let mut r_max: f64 = 0.0;
        let s0 = sc.start.len();
        sc.start.resize(s0 + intervals + 1, 0);
        for (i, g) in chunk.iter().enumerate() {
            fits &= terms.map_fits(base + i, g);
            if g.kind == kind::FREE && g.radius > 0.0 {
                if g.radius > radius_bound {
                    return Err((g.id, g.radius));
                }
                r_max = r_max.max(g.radius);
                let (j, t) = grid.interval(g.position[1]);
                sc.key.push(j as u32);
                sc.t.push(t);
                sc.start[s0 + j + 1] += 1;
            } else {
                sc.key.push(u32::MAX);
                sc.t.push(0.0);
            }
        }
        sc.chunk_radius.push(r_max);
        // The chunk's records by interval (a counting sort).
        let start = &mut sc.start[s0..];
        for j in 0..intervals {
            start[j + 1] += start[j];
        }
        sc.fill.clear();
        sc.fill.extend_from_slice(&start[..intervals]);
        let order = &mut sc.order[base..base + chunk.len()];
        for (i, &key) in sc.key[base..].iter().enumerate() {
            if key != u32::MAX {
                let f = &mut sc.fill[key as usize];
                order[*f as usize] = i as u32;
                *f += 1;
            }
        }
        // The plane totals, interval by interval: its grains share the
        // window of the moment pass (bins j − f ..= j + 1 + f for the
        // chunk's largest grain, `reach`), whose planes hold all their
        // slices. With a common grid of the planes, the slices with the
        // interval's window of grid points instead; only grains of the end
        // intervals beyond the grid (clamped into them) take the bins'
        // planes.
        let (f, _) = reach(grid, r_max);
        let common = grid.common_planes().map(|c| (c, grid_reach(c, r_max)));
        for j in 0..intervals {
            let (a, b) = (start[j] as usize, start[j + 1] as usize);
            if a == b {
                continue;
            }
            sc.on_grid.clear();
            sc.by_bins.clear();
            let grains = order[a..b].iter().map(|&i| {
                let g = &chunk[i as usize];
                [g.position[1], g.radius]
            });
            match common {
                // No common grid: every grain takes the bins' planes.
                None => sc.by_bins.extend(grains),
                Some((c, (e, lanes))) => {
                    let p0 = c.per_bin * j as i64 - e;
                    if j == 0 || j + 1 == intervals {
                        // The window covers [y_j − (e − 1)δ, y_{j+1} + (e − 1)δ]
                        // and more: a grain within half a step of the
                        // interval has its slices in it.
                        let (lo, hi) = (
                            grid.bin_centre(j) - 0.5 * c.step,
                            grid.bin_centre(j + 1) + 0.5 * c.step,
                        );
                        for [y, r] in grains {
                            if y >= lo && y <= hi {
                                sc.on_grid.push([y, r]);
                            } else {
                                sc.by_bins.push([y, r]);
                            }
                        }
                    } else {
                        sc.on_grid.extend(grains);
                    }
                    let at = (p0 - sc.grid_first) as usize;
                    grid.add_group_grid_slices::<DIM>(
                        c,
                        p0,
                        &sc.on_grid,
                        &mut sc.grid_totals[at..at + lanes],
                    );
                }
            }
            if !sc.by_bins.is_empty() {
                grid.add_group_plane_slices::<DIM>(
                    j as i64 - f as i64,
                    2 * f + 2,
                    &sc.by_bins,
                    &sc.plane_heights,
                    &mut sc.plane_totals,
                );
            }
        }
    }
    if let Some(c) = grid.common_planes() {
        sc.plane_totals
            .add_grid_totals(c, &sc.grid_totals, sc.grid_first);
    }
    sc.plane_coefficients
        .set_coefficients(&sc.plane_totals, &plane_weights());
    Ok(fits)
}

dispatched! {
/// The frame's moment rows: each free grain's unit moments (velocities
/// shifted by `shift`) times its bin weights, added to the rows of its
/// interval, from the keys, the sorted chunks and the plane coefficients of
/// [`pre_pass`]. The grains of one interval share a window of consecutive
/// rows, wide enough for their chunk's largest grain; they are taken in
/// tiles of [`TILE`], whose units and weights are formed and then added by
/// [`accumulate`] with the accumulators in registers. `band`: on entry the
/// slots the last pass may have written (cleared here, every other row being
/// zero); on return a superset of the slots this pass wrote.
fn moment_pass / moment_pass_isa(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    shift: &[[f64; 3]],
    scratch: &mut Scratch,
    moments: &mut [f64],
    band: &mut Band,
    wide: bool,
) -> () {
    if grid.dim == 3 {
        moment_pass_in::<3>(grid, frame, terms, shift, scratch, moments, band, wide)
    } else {
        moment_pass_in::<2>(grid, frame, terms, shift, scratch, moments, band, wide)
    }
}
}

/// [`moment_pass`] in dimension `DIM` (the grid's), fixed at compile time.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn moment_pass_in<const DIM: u32>(
    grid: &Grid,
    frame: &Frame<'_>,
    terms: &GrainTerms,
    shift: &[[f64; 3]],
    sc: &mut Scratch,
    moments: &mut [f64],
    band: &mut Band,
    wide: bool,
) {
    let h = band.h;
    let slots = band.slots();
    let intervals = grid.n_bins - 1;
    // Clear what the last pass wrote; then `band` grows to this pass's
    // windows (a superset of the rows it writes).
    band.clear(moments, intervals);
    for (c, chunk) in frame.grains.chunks(CHUNK).enumerate() {
        let base = c * CHUNK;
        let start = &sc.start[c * (intervals + 1)..(c + 1) * (intervals + 1)];
        let order = &sc.order[base..base + chunk.len()];
        let r_max = sc.chunk_radius[c];
        // A grain of interval j reaches the bins j − f ..= j + 1 + f,
        // f = ⌊(d̄ + r)/s⌋: 2f + 2 rows, rounded up to whole accumulator
        // blocks, so at most 2f + 4 rows from slot h − f, the last being
        // h + f + 3 ≤ 2h since r ≤ radius_bound gives f ≤ h − 3.
        let (f, window) = reach(grid, r_max);
        debug_assert!(f + 3 <= h);
        band.include(h - f..h - f + window);
        for j in 0..intervals {
            let (a, b) = (start[j] as usize, start[j + 1] as usize);
            if a == b {
                continue;
            }
            // Rows (j, q), q = b − j + h, for the bins j − f ..
            let row0 = j * slots + h - f;
            let rows = &mut moments[row0 * STRIDE..(row0 + window) * STRIDE];
            let first_bin = j as i64 - f as i64;
            // The interval's grains in tiles of at most `TILE`, so that a
            // tile's units and weights stay in the L1 cache while the
            // accumulator blocks pass over them. Both buffers only grow, and
            // every element a tile uses is overwritten below (the units'
            // padding stays 0), so they are neither cleared nor copied into.
            if sc.units.len() < TILE {
                sc.units.resize(TILE, [0.0; STRIDE]);
            }
            if sc.weights.len() < 2 * TILE * window {
                sc.weights.resize(2 * TILE * window, 0.0);
            }
            for tile in order[a..b].chunks(TILE) {
                let count = tile.len();
                for (p, &i) in tile.iter().enumerate() {
                    let g = &chunk[i as usize];
                    let k = base + i as usize;
                    let y = g.position[1];
                    let t = sc.t[k];
                    let r = Grid::interpolate_at(shift, j, t);
                    let v = [
                        g.velocity[0] - r[0],
                        g.velocity[1] - r[1],
                        g.velocity[2] - r[2],
                    ];
                    let vol = Grid::volume_in::<DIM>(g.radius);
                    let inv = 1.0 / vol;
                    unit_moments(
                        &mut sc.units[p],
                        v,
                        t,
                        g.mass / vol,
                        &terms.stress(k, inv),
                        terms.dissipation[k] / vol,
                    );
                    let (w, w_mass) =
                        sc.weights[2 * p * window..2 * (p + 1) * window].split_at_mut(window);
                    grid.window_weights_with_mass::<DIM>(
                        first_bin,
                        y,
                        g.radius,
                        &sc.plane_heights,
                        &sc.plane_coefficients,
                        w,
                        w_mass,
                    );
                }
                let (units, weights) = (&sc.units[..count], &sc.weights[..2 * count * window]);
                if wide {
                    accumulate::<16>(units, weights, window, rows);
                } else {
                    accumulate::<8>(units, weights, window, rows);
                }
            }
        }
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

/// `rows[q] += Σ_g W_gq · units[g]` for the `window` rows of one
/// interval, the first [`MASS_MOMENTS`] columns with `W̃_gq` instead
/// (`weights`: per grain the `window` weights `W`, then the `window`
/// weights `W̃`): [`ACC_ROWS`] rows by `COLS` columns at a time, so that
/// the accumulators stay in registers while the interval's grains stream
/// past: `COLS` = 16 (eight AVX-512 registers; two unit loads and four
/// weight broadcasts per grain feed sixteen products, so the loop is bound
/// by arithmetic rather than by loads), or 8 (for AVX2 and the baseline,
/// whose fewer or narrower registers would not hold sixteen columns). Per
/// element the additions are in grain order, whatever `COLS`: the results
/// are the same in every build.
#[inline(always)]
fn accumulate<const COLS: usize>(
    units: &[[f64; STRIDE]],
    weights: &[f64],
    window: usize,
    rows: &mut [f64],
) {
    debug_assert!(window.is_multiple_of(ACC_ROWS) && rows.len() == window * STRIDE);
    debug_assert_eq!(weights.len(), 2 * window * units.len());
    // The column blocks below are written for this layout.
    const { assert!(STRIDE == 56 && MASS_MOMENTS == 11 && (COLS == 8 || COLS == 16)) };
    for (group, rows) in rows.chunks_exact_mut(ACC_ROWS * STRIDE).enumerate() {
        let block = |col| Block {
            units,
            weights,
            window,
            q0: group * ACC_ROWS,
            col,
        };
        if COLS == 16 {
            block(0).add::<11, 16>(rows);
            block(16).add::<0, 16>(rows);
            block(32).add::<0, 16>(rows);
            block(48).add::<0, 8>(rows);
        } else {
            block(0).add::<8, 8>(rows);
            block(8).add::<3, 8>(rows);
            for col in (16..STRIDE).step_by(8) {
                block(col).add::<0, 8>(rows);
            }
        }
    }
}

/// One block of [`ACC_ROWS`] rows of [`accumulate`].
struct Block<'a> {
    units: &'a [[f64; STRIDE]],
    weights: &'a [f64],
    window: usize,
    q0: usize,
    col: usize,
}

impl Block<'_> {
    /// Adds the block of `COLS` columns, its first `MASS` columns with the
    /// per-mass weights (a choice fixed at compile time, so each lane's
    /// weight is a plain load).
    #[inline(always)]
    fn add<const MASS: usize, const COLS: usize>(&self, rows: &mut [f64]) {
        let (q0, col) = (self.q0, self.col);
        let mut acc = [[0.0; COLS]; ACC_ROWS];
        for (r, a) in acc.iter_mut().enumerate() {
            a.copy_from_slice(&rows[r * STRIDE + col..r * STRIDE + col + COLS]);
        }
        let window = self.window;
        for (u, ww) in self.units.iter().zip(self.weights.chunks_exact(2 * window)) {
            let u = &u[col..col + COLS];
            let w = &ww[q0..q0 + ACC_ROWS];
            let wm = &ww[window + q0..window + q0 + ACC_ROWS];
            for (r, a) in acc.iter_mut().enumerate() {
                for (x, (ax, &uk)) in a.iter_mut().zip(u).enumerate() {
                    let wq = if x < MASS { wm[r] } else { w[r] };
                    *ax += wq * uk;
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            rows[r * STRIDE + col..r * STRIDE + col + COLS].copy_from_slice(a);
        }
    }
}

/// The slots `lo..hi` of the interval-major rows (half band `h`, `2h + 1`
/// slots per interval) that may be non-zero: every row of another slot is
/// zero, so the passes over the rows skip them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Band {
    h: usize,
    lo: usize,
    hi: usize,
}

impl Band {
    /// Every slot.
    fn full(h: usize) -> Self {
        Self {
            h,
            lo: 0,
            hi: 2 * h + 1,
        }
    }

    /// No slot.
    fn empty(h: usize) -> Self {
        Self { h, lo: 0, hi: 0 }
    }

    /// Slots per interval.
    fn slots(self) -> usize {
        2 * self.h + 1
    }

    /// Grows the band to the smallest one holding itself and the slots `q`.
    fn include(&mut self, q: std::ops::Range<usize>) {
        if self.lo >= self.hi {
            (self.lo, self.hi) = (q.start, q.end);
        } else {
            self.lo = self.lo.min(q.start);
            self.hi = self.hi.max(q.end);
        }
    }

    /// Zeroes the band's rows of `moments` (`intervals` intervals), so that
    /// every row is zero, and empties the band.
    fn clear(&mut self, moments: &mut [f64], intervals: usize) {
        for range in self.row_ranges(intervals) {
            moments[range].iter_mut().for_each(|x| *x = 0.0);
        }
        *self = Band::empty(self.h);
    }

    /// The element ranges of the band's rows in a moment array of
    /// `intervals` intervals (one range per interval; none when empty).
    fn row_ranges(self, intervals: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
        let slots = self.slots();
        let (lo, hi) = (self.lo, self.hi);
        (0..intervals)
            .filter(move |_| lo < hi)
            .map(move |j| (j * slots + lo) * STRIDE..(j * slots + hi) * STRIDE)
    }

    /// The rows of bin `b` in the band: `(j, j·slots + q)` for the
    /// intervals `j ∈ [0, n − 2]` with `q = b − j + h ∈ lo..hi` (which
    /// implies `j ∈ [b − h, b + h]`).
    fn bin_rows(self, b: usize, n: usize) -> impl Iterator<Item = (usize, usize)> {
        let slots = self.slots();
        let top = b + self.h;
        // q < hi ⇔ j > top − hi; q ≥ lo ⇔ j ≤ top − lo.
        let j_lo = (top + 1).saturating_sub(self.hi);
        let j_hi = if self.lo > top {
            None
        } else {
            Some((top - self.lo).min(n - 2))
        };
        j_hi.into_iter()
            .flat_map(move |j_hi| j_lo..=j_hi)
            .map(move |j| (j, j * slots + (top - j)))
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// Contracts all intervals of bin `b` with the node offsets `delta(j)`.
fn contract_bin(
    moments: &[f64],
    b: usize,
    band: Band,
    n: usize,
    delta: impl Fn(usize) -> [f64; 3],
    out: &mut Contracted,
) {
    for (j, row) in band.bin_rows(b, n) {
        let m = &moments[row * STRIDE..row * STRIDE + MOMENTS];
        if m[W0] == 0.0 {
            continue;
        }
        let a = delta(j);
        let bb = sub(delta(j + 1), a);
        contract(m, a, bb, out);
    }
}

/// The 54 moments of one grain with unit bin weights (`chi`: `χ_g/V_g`).
#[inline(always)]
fn unit_moments(u: &mut [f64; STRIDE], v: [f64; 3], t: f64, rho: f64, sigma: &[f64; 9], chi: f64) {
    const { assert!(MASS_MOMENTS == WVOL && WRHO < MASS_MOMENTS) };
    // Every moment 0..MOMENTS is written below; the padding is never
    // written (it stays 0).
    debug_assert!(u[MOMENTS..].iter().all(|&x| x == 0.0));
    let t2 = t * t;
    let vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    u[W0] = 1.0;
    u[W0 + 1] = t;
    u[W0 + 2] = t2;
    u[WE] = vv;
    u[WRHO] = rho;
    u[WVOL] = 1.0;
    u[R0] = rho;
    u[R0 + 1] = rho * t;
    u[R0 + 2] = rho * t2;
    u[R0 + 3] = rho * t2 * t;
    u[RE0] = rho * vv;
    u[RE1] = rho * t * vv;
    u[REY] = rho * vv * v[1];
    let mut sv = 0.0;
    for i in 0..3 {
        u[WV0 + i] = v[i];
        u[WV1 + i] = t * v[i];
        u[RV0 + i] = rho * v[i];
        u[RV1 + i] = rho * t * v[i];
        u[RV2 + i] = rho * t2 * v[i];
        for j in 0..3 {
            u[RVV + 3 * i + j] = rho * v[i] * v[j];
        }
        u[RVVY1 + i] = rho * t * v[i] * v[1];
        let siy = sigma[3 * i + 1];
        sv += siy * v[i];
        u[SY0 + i] = siy;
        u[SY1 + i] = t * siy;
    }
    u[SV] = sv;
    for (k, &c) in SIGMA_OTHER.iter().enumerate() {
        u[SO + k] = sigma[c];
    }
    u[CHI] = chi;
}

/// Every bin's weight by the direct 11-plane sum (the reference's own
/// route, independent of [`Grid::window_weights_with_mass`]).
fn direct_weights(grid: &Grid, y: f64, r: f64, out: &mut Vec<(u32, f64)>) {
    out.clear();
    for b in 0..grid.n_bins {
        let w = grid.bin_weight_direct(b, y, r);
        if w > 0.0 {
            out.push((b as u32, w));
        }
    }
}

/// The frame's plane totals `D_bk = Σ_g S_g(y_b + (k − 5) h)` over its free
/// grains, by direct sums of the slice sizes (the reference's own route).
fn direct_plane_totals(grid: &Grid, frame: &Frame<'_>) -> Vec<[f64; PLANES_PER_BIN]> {
    let mut totals = vec![[0.0; PLANES_PER_BIN]; grid.n_bins];
    for g in frame
        .grains
        .iter()
        .filter(|g| g.kind == kind::FREE && g.radius > 0.0)
    {
        for (b, t) in totals.iter_mut().enumerate() {
            for (k, tk) in t.iter_mut().enumerate() {
                let ys = grid.plane_y(b as i64, k);
                *tk += grid.slice_size(g.radius, ys - g.position[1]);
            }
        }
    }
    totals
}

/// A grain's per-mass bin weights by the definition: `Σ_k w_k S_g/D_bk`
/// over the planes with `D_bk > 0`, divided by the sum of their `w_k`
/// (bins with a non-zero weight only).
fn direct_mass_weights(
    grid: &Grid,
    totals: &[[f64; PLANES_PER_BIN]],
    y: f64,
    r: f64,
    out: &mut Vec<(u32, f64)>,
) {
    out.clear();
    let w = plane_weights();
    for (b, t) in totals.iter().enumerate() {
        let (mut sum, mut filled) = (0.0, 0.0);
        for k in 0..PLANES_PER_BIN {
            if t[k] > 0.0 {
                let ys = grid.plane_y(b as i64, k);
                sum += w[k] * grid.slice_size(r, ys - y) / t[k];
                filled += w[k];
            }
        }
        if sum > 0.0 {
            out.push((b as u32, sum / filled));
        }
    }
}

/// The straightforward two-pass reference (for tests): pass 1 sums the mean
/// profile over all frames, pass 2 (the caller replays the same frames)
/// evaluates each grain's fluctuation about it and sums the fluctuation
/// statistics directly, with compensated sums. In frame mode pass 1 is not
/// needed and pass 2 uses each frame's own profile.
#[derive(Clone, Debug)]
pub struct TwoPass {
    grid: Grid,
    mode: Fluctuation,
    terms: GrainTerms,
    weights: Vec<(u32, f64)>,
    mass_weights: Vec<(u32, f64)>,
    mean_w: Vec<Neumaier>,
    mean_wu: Vec<[Neumaier; 3]>,
    mean: Option<Vec<[f64; 3]>>,
    w: Vec<Neumaier>,
    wm: Vec<Neumaier>,
    rho: Vec<Neumaier>,
    plain: Vec<[Neumaier; PLAIN]>,
    values: Vec<[Neumaier; FRAME_VALUES]>,
    frames: u64,
}

impl TwoPass {
    /// An empty reference on `grid` with fluctuation definition `mode`.
    pub fn new(grid: Grid, mode: Fluctuation) -> Self {
        let n = grid.n_bins;
        Self {
            mode,
            terms: GrainTerms::new(),
            weights: Vec::new(),
            mass_weights: Vec::new(),
            mean_w: vec![Neumaier::default(); n],
            mean_wu: vec![[Neumaier::default(); 3]; n],
            mean: None,
            w: vec![Neumaier::default(); n],
            wm: vec![Neumaier::default(); n],
            rho: vec![Neumaier::default(); n],
            plain: vec![[Neumaier::default(); PLAIN]; n],
            values: vec![[Neumaier::default(); FRAME_VALUES]; n],
            frames: 0,
            grid,
        }
    }

    /// Per-mass profile sums of one frame into `w`, `wu`.
    fn profile_sums(&mut self, frame: &Frame<'_>, w: &mut [Neumaier], wu: &mut [[Neumaier; 3]]) {
        let totals = direct_plane_totals(&self.grid, frame);
        for g in frame
            .grains
            .iter()
            .filter(|g| g.kind == kind::FREE && g.radius > 0.0)
        {
            direct_mass_weights(
                &self.grid,
                &totals,
                g.position[1],
                g.radius,
                &mut self.weights,
            );
            for &(b, x) in &self.weights {
                w[b as usize].add(x);
                for i in 0..3 {
                    wu[b as usize][i].add(x * g.velocity[i]);
                }
            }
        }
    }

    fn nodes(w: &[Neumaier], wu: &[[Neumaier; 3]]) -> Option<Vec<[f64; 3]>> {
        let weight: Vec<f64> = w.iter().map(Neumaier::value).collect();
        let mut nodes: Vec<[f64; 3]> = (0..w.len())
            .map(|b| {
                if weight[b] > 0.0 {
                    wu[b].map(|x| x.value() / weight[b])
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        fill_empty_nodes(&mut nodes, &weight).then_some(nodes)
    }

    /// Pass 1: the mean profile.
    pub fn pass1(&mut self, frame: &Frame<'_>) {
        let mut w = std::mem::take(&mut self.mean_w);
        let mut wu = std::mem::take(&mut self.mean_wu);
        self.profile_sums(frame, &mut w, &mut wu);
        self.mean_w = w;
        self.mean_wu = wu;
    }

    /// Pass 2: the fluctuation statistics (replay the frames of pass 1).
    pub fn pass2(&mut self, frame: &Frame<'_>) {
        let n = self.grid.n_bins;
        let profile = match self.mode {
            Fluctuation::Ensemble => {
                if self.mean.is_none() {
                    self.mean = Self::nodes(&self.mean_w, &self.mean_wu);
                }
                self.mean.clone()
            }
            Fluctuation::Frame => {
                let mut w = vec![Neumaier::default(); n];
                let mut wu = vec![[Neumaier::default(); 3]; n];
                self.profile_sums(frame, &mut w, &mut wu);
                Self::nodes(&w, &wu)
            }
        };
        self.terms.compute(frame);
        self.frames += 1;
        let totals = direct_plane_totals(&self.grid, frame);
        for (k, g) in frame.grains.iter().enumerate() {
            if g.kind != kind::FREE || g.radius <= 0.0 {
                continue;
            }
            direct_weights(&self.grid, g.position[1], g.radius, &mut self.weights);
            direct_mass_weights(
                &self.grid,
                &totals,
                g.position[1],
                g.radius,
                &mut self.mass_weights,
            );
            let vol = self.grid.volume(g.radius);
            let rho = g.mass / vol;
            let sigma = self.terms.stress(k, 1.0 / vol);
            let up = profile.as_ref().map(|p| {
                let m = self.grid.interpolate(p, g.position[1]);
                sub(g.velocity, m)
            });
            for &(b, x) in &self.mass_weights {
                let b = b as usize;
                self.wm[b].add(x);
                self.rho[b].add(x * rho);
                if let Some(u) = up {
                    let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
                    self.values[b][0].add(0.5 * x * uu);
                }
            }
            for &(b, x) in &self.weights {
                let b = b as usize;
                self.w[b].add(x);
                for i in 0..9 {
                    self.plain[b][i].add(x * sigma[i]);
                }
                self.plain[b][9].add(x * self.terms.dissipation[k] / vol);
                if let Some(u) = up {
                    let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
                    let v = &mut self.values[b];
                    for i in 0..3 {
                        for j in 0..3 {
                            v[1 + 3 * i + j].add(x * rho * u[i] * u[j]);
                        }
                    }
                    v[10].add(0.5 * x * rho * uu * u[1]);
                    for i in 0..3 {
                        v[11].add(-x * sigma[3 * i + 1] * u[i]);
                    }
                }
            }
        }
    }

    /// The averaged primary fields after pass 2.
    pub fn primary(&self) -> Vec<Primary> {
        let nf = self.frames.max(1) as f64;
        let area = self.grid.plane_size;
        // The reported mean profile is the pass-1 mean in both modes.
        let mean = Self::nodes(&self.mean_w, &self.mean_wu);
        (0..self.grid.n_bins)
            .map(|b| {
                let w = self.w[b].value();
                let wm = self.wm[b].value();
                let v = &self.values[b];
                let p = &self.plain[b];
                let mut kinetic = [0.0; 9];
                let mut contact = [0.0; 9];
                for i in 0..9 {
                    kinetic[i] = -v[1 + i].value() / (nf * area);
                    contact[i] = p[i].value() / (nf * area);
                }
                Primary {
                    y: self.grid.bin_centre(b),
                    packing_fraction: w / (nf * area),
                    grain_density: (wm > 0.0).then(|| self.rho[b].value() / wm),
                    velocity: (wm > 0.0).then(|| mean.as_ref().map(|m| m[b]).unwrap_or([0.0; 3])),
                    granular_temperature: (wm > 0.0).then(|| v[0].value() / wm),
                    contact_stress: contact,
                    kinetic_stress: kinetic,
                    flux_contact: v[11].value() / (nf * area),
                    flux_kinetic: v[10].value() / (nf * area),
                    dissipation: p[9].value() / (nf * area),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use grainflow_schemas::{FrameHeader, GrainRecord};

    #[test]
    fn band_rows_are_the_rows_of_the_bin_in_the_band_slots() {
        // Against the definition, by enumeration: row (j, q) belongs to bin
        // b = j + q − h, for every interval j ∈ [0, n − 2] and slot q of
        // the band; every half band, band and bin of small grids.
        for h in 1..6 {
            let slots = 2 * h + 1;
            for n in 2..12 {
                for lo in 0..=slots {
                    for hi in lo..=slots {
                        let band = Band { h, lo, hi };
                        for b in 0..n {
                            let got: Vec<_> = band.bin_rows(b, n).collect();
                            let want: Vec<_> = (0..n - 1)
                                .flat_map(|j| (lo..hi).map(move |q| (j, q)))
                                .filter(|&(j, q)| j + q == b + h)
                                .map(|(j, q)| (j, j * slots + q))
                                .collect();
                            assert_eq!(got, want, "h {h} n {n} band {lo}..{hi} bin {b}");
                        }
                    }
                }
            }
        }
        let mut band = Band::empty(4);
        assert_eq!(band.row_ranges(3).count(), 0);
        band.include(3..7);
        band.include(1..4);
        assert_eq!((band.lo, band.hi), (1, 7));
        let r: Vec<_> = band.row_ranges(2).collect();
        assert_eq!(r, vec![STRIDE..7 * STRIDE, 10 * STRIDE..16 * STRIDE]);
    }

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
        // j − 3 ..= j + 4 of its interval j, 8 rows of 56 padded moments.
        let floor = timed.accumulation_floor(2).unwrap();
        assert_eq!(floor.multiply_adds_per_grain, 8 * 56);
        assert!(floor.seconds_per_grain > 0.0 && floor.seconds_per_grain.is_finite());
        timed.set_phase_timing(false);
        assert_eq!(timed.phase_times(), None);
    }

    #[test]
    fn rows_of_a_wider_band_do_not_outlive_their_frame() {
        // Frame A holds a grain at the radius bound (a window of 12 rows),
        // frame B only small grains (8 rows): B's fields after A must be
        // those of B alone (a fresh accumulator), so the rows only A wrote
        // were cleared. The two differ in their velocity shift, so they
        // agree to rounding (1e-12 of each field's scale), φ exactly.
        let grid = Grid::new(3, 1.0, 0.5, 0.0, 6.0, 16.0, true).unwrap();
        let grain = |id: u32, y: f64, r: f64, u: f64| GrainRecord {
            id,
            kind: kind::FREE,
            radius: r,
            mass: 2.0 * r * r * r,
            position: [0.0, y, 0.0],
            velocity: [u, 0.1 * u, -0.2 * u],
            ..Default::default()
        };
        let mut a: Vec<_> = (0..12)
            .map(|k| grain(k, 0.5 * k as f64, 0.5, 0.3 * k as f64))
            .collect();
        a.push(grain(12, 3.1, 1.0, 5.0));
        let b: Vec<_> = (0..24)
            .map(|k| grain(k, 0.25 * k as f64 + 0.1, 0.3, 1.0 - 0.05 * k as f64))
            .collect();
        let header = FrameHeader::default();
        fn frame<'a>(header: &'a FrameHeader, grains: &'a [GrainRecord]) -> Frame<'a> {
            Frame {
                header,
                grains,
                contacts: &[],
            }
        }
        // The band's invariant: every row of a slot outside it is zero.
        let outside_is_zero = |e: &Ensemble| {
            let band = e.frame_band;
            e.frame_moments.chunks(STRIDE).enumerate().all(|(row, m)| {
                (band.lo..band.hi).contains(&(row % band.slots())) || m.iter().all(|&x| x == 0.0)
            })
        };
        let mut reused = Ensemble::new(grid.clone(), 0.5);
        reused.process(&frame(&header, &a), false).unwrap();
        assert!(outside_is_zero(&reused));
        let wide = reused.frame_band;
        let after = reused.process(&frame(&header, &b), false).unwrap().to_vec();
        assert!(outside_is_zero(&reused));
        let narrow = reused.frame_band;
        assert!(
            wide.lo < narrow.lo && wide.hi > narrow.hi,
            "{wide:?} {narrow:?}"
        );
        let mut fresh = Ensemble::new(grid, 0.5);
        let alone = fresh.process(&frame(&header, &b), false).unwrap().to_vec();
        let close = |x: f64, y: f64, scale: f64| (x - y).abs() <= 1e-12 * scale;
        for (p, q) in after.iter().zip(&alone) {
            assert_eq!(p.packing_fraction, q.packing_fraction, "y {}", p.y);
            match (p.velocity, q.velocity) {
                (Some(u), Some(v)) => {
                    assert!(
                        (0..3).all(|i| close(u[i], v[i], 1.0)),
                        "y {}: {u:?} {v:?}",
                        p.y
                    )
                }
                (u, v) => assert_eq!(u.is_some(), v.is_some(), "y {}", p.y),
            }
            match (p.granular_temperature, q.granular_temperature) {
                (Some(x), Some(y)) => assert!(close(x, y, 1.0), "y {}: T {x} {y}", p.y),
                (x, y) => assert_eq!(x.is_some(), y.is_some(), "y {}", p.y),
            }
        }
    }

    #[test]
    fn a_grain_at_the_radius_bound_in_the_last_interval_fits_the_rows() {
        // Regression: d̄ = 1, s = d̄/2, bound 2 × 0.5 = 1, so a grain of
        // radius 1 has (d̄ + r)/s = 4, even: its window of 12 rows ended one
        // row past the last interval's slots (a slice panic).
        let grid = Grid::new(3, 1.0, 0.5, 0.0, 4.0, 16.0, true).unwrap();
        let top = grid.bin_centre(grid.n_bins - 1);
        let mut e = Ensemble::new(grid, 0.5);
        let grain = |id: u32, y: f64, r: f64| GrainRecord {
            id,
            kind: kind::FREE,
            radius: r,
            mass: 1.0,
            position: [0.0, y, 0.0],
            velocity: [1.0, 0.0, 0.0],
            ..Default::default()
        };
        let grains = [grain(0, 2.0, 0.5), grain(1, top - 0.01, 1.0)];
        let header = FrameHeader::default();
        let frame = Frame {
            header: &header,
            grains: &grains,
            contacts: &[],
        };
        let p = e.process(&frame, true).unwrap();
        assert!(p.iter().all(|b| b.packing_fraction.is_finite()));
        assert!(p.iter().any(|b| b.packing_fraction > 0.0));
    }

    #[test]
    fn empty_nodes_take_the_nearest_filled_node_lower_on_a_tie() {
        // Brute force over every pattern of 9 nodes: the nearest filled
        // node by distance, the lower one on a tie.
        let n = 9;
        for mask in 0u32..(1 << n) {
            let weight: Vec<f64> = (0..n).map(|b| f64::from((mask >> b) & 1)).collect();
            let mut nodes: Vec<[f64; 3]> = (0..n).map(|b| [b as f64, 0.0, 0.0]).collect();
            let any = fill_empty_nodes(&mut nodes, &weight);
            assert_eq!(any, mask != 0);
            if !any {
                continue;
            }
            for b in 0..n {
                let nearest = (0..n)
                    .filter(|&k| weight[k] > 0.0)
                    .min_by_key(|&k| (k.abs_diff(b), k))
                    .unwrap();
                assert_eq!(nodes[b][0], nearest as f64, "mask {mask:b} node {b}");
            }
        }
    }

    /// SPEC §6's per-mass bin value, by hand: per plane `{f}_s = Σ_g f_g
    /// S_g / Σ_g S_g`, the bin the triangular-weighted mean of its planes
    /// that cross a grain, the ensemble value the mean over the frames of
    /// the frames' bin values. Three grains of different sizes and heights
    /// (so that the planes' contents differ), two frames of different
    /// contents (no plane is tangent to a grain: the planes every 0.2 and
    /// the grain surfaces are at least 0.003 apart, so that no plane's
    /// content hangs on rounding); the velocity, grain density and
    /// temperature (ensemble
    /// fluctuations) agree with the hand values to 1e-12, and differ from
    /// the ratio of the pooled sums by more than 1e-3.
    #[test]
    fn per_mass_values_are_the_mean_of_the_planes_and_of_the_frames() {
        let grid = Grid::new(3, 1.0, 0.5, 0.0, 6.0, 4.0, true).unwrap();
        let grain = |id: u32, y: f64, r: f64, u: [f64; 3], m: f64| GrainRecord {
            id,
            kind: kind::FREE,
            radius: r,
            mass: m,
            position: [0.0, y, 0.0],
            velocity: u,
            ..Default::default()
        };
        let frames = [
            vec![
                grain(0, 2.013, 0.5, [1.0, 0.0, 0.2], 1.0),
                grain(1, 2.617, 0.31, [3.0, 0.1, 0.0], 0.2),
                grain(2, 1.709, 0.45, [-1.0, 0.5, 0.0], 0.6),
            ],
            vec![
                grain(0, 2.127, 0.5, [1.5, 0.0, -0.1], 1.0),
                grain(1, 2.883, 0.31, [2.0, -0.2, 0.0], 0.2),
            ],
        ];
        let w: Vec<f64> = (0..11)
            .map(|k| (6 - (k - 5i32).abs()) as f64 / 36.0)
            .collect();
        let n = grid.n_bins;
        // Per frame and bin: Σ_k w_k {f}_s / Σ_k w_k over planes with
        // grains, for f = (u, ρ) and any per-grain function.
        let bin_value = |grains: &[GrainRecord], b: usize, f: &dyn Fn(&GrainRecord) -> f64| {
            let (mut num, mut den) = (0.0, 0.0);
            for k in 0..11 {
                let ys = grid.bin_centre(b) + (k as f64 - 5.0) * 0.2;
                let (mut sf, mut ss) = (0.0, 0.0);
                for g in grains {
                    let s2 = g.radius * g.radius - (ys - g.position[1]).powi(2);
                    if s2 > 0.0 {
                        let size = std::f64::consts::PI * s2;
                        sf += size * f(g);
                        ss += size;
                    }
                }
                if ss > 0.0 {
                    num += w[k] * sf / ss;
                    den += w[k];
                }
            }
            (den > 0.0).then(|| num / den)
        };
        let time_mean = |b: usize, f: &dyn Fn(&GrainRecord) -> f64| {
            let v: Vec<f64> = frames.iter().filter_map(|g| bin_value(g, b, f)).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        let mut nodes = vec![[0.0; 3]; n];
        let mut weight = vec![0.0; n];
        for b in 0..n {
            for i in 0..3 {
                if let Some(u) = time_mean(b, &|g| g.velocity[i]) {
                    nodes[b][i] = u;
                    weight[b] = 1.0;
                }
            }
        }
        assert!(fill_empty_nodes(&mut nodes, &weight));
        let header = FrameHeader::default();
        let mut e = Ensemble::new(grid.clone(), 0.5);
        for g in &frames {
            let frame = Frame {
                header: &header,
                grains: g,
                contacts: &[],
            };
            e.process(&frame, true).unwrap();
        }
        let p = e.primary(Fluctuation::Ensemble).unwrap();
        let mut checked = 0;
        let mut pooled_differs = false;
        for b in 0..n {
            let Some(u) = p[b].velocity else {
                assert!(time_mean(b, &|_| 1.0).is_none(), "bin {b}");
                continue;
            };
            for i in 0..3 {
                let hand = time_mean(b, &|g| g.velocity[i]).unwrap();
                assert!(
                    (u[i] - hand).abs() <= 1e-12,
                    "bin {b} u_{i}: {} vs {hand}",
                    u[i]
                );
            }
            let rho = time_mean(b, &|g| g.mass / grid.volume(g.radius)).unwrap();
            let got = p[b].grain_density.unwrap();
            assert!(
                (got - rho).abs() <= 1e-12 * rho,
                "bin {b} ρ: {got} vs {rho}"
            );
            let temperature = time_mean(b, &|g| {
                let m = grid.interpolate(&nodes, g.position[1]);
                0.5 * (0..3).map(|i| (g.velocity[i] - m[i]).powi(2)).sum::<f64>()
            })
            .unwrap();
            let got = p[b].granular_temperature.unwrap();
            assert!(
                (got - temperature).abs() <= 1e-12 * temperature.max(1e-3),
                "bin {b} T: {got} vs {temperature}"
            );
            // The pooled ratio Σ_f Σ_g W u / Σ_f Σ_g W of the per-volume
            // weights W (the definition before SPEC §6 was read as above).
            let (mut num, mut den) = (0.0, 0.0);
            for g in frames.iter().flatten() {
                let x = grid.bin_weight_direct(b, g.position[1], g.radius);
                num += x * g.velocity[0];
                den += x;
            }
            pooled_differs |= (num / den - u[0]).abs() > 1e-3;
            checked += 1;
        }
        assert!(checked >= 6, "{checked} bins");
        assert!(
            pooled_differs,
            "the test does not tell the definitions apart"
        );
    }
}
