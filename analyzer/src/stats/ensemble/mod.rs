//! Exact streaming ensemble averages of the bin fields (analyzer/README.md, Ensemble averages): the
//! accumulator of a run ([`Ensemble`]), its run totals and their
//! contraction into the averaged primary fields. A frame's moment rows come
//! from `crate::cg::frame` (layout: `crate::cg::moments`); the
//! contraction is [`contract`]'s; the instrumentation benchmarks use is in
//! `timing` (the `timing` feature).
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
//! The integration tests check it against a straightforward two-pass
//! reference (`analyzer/tests/common/reference.rs`).
//!
//! Frame mode uses the same moments: each frame's are contracted with that
//! frame's own `δ` and the contracted values are summed over frames.

use crate::cg::band::Band;
use crate::cg::frame::{frame_sums, moment_pass_isa, pre_pass_isa, Scratch};
use crate::cg::isa::Isa;
use crate::cg::moments::*;
use crate::cg::{GrainTerms, Grid, Primary};
use crate::source::Frame;
use crate::stats::Neumaier;

mod contract;
#[cfg(feature = "timing")]
pub mod timing;

pub use crate::cg::moments::MOMENTS;
use contract::contract_bin;

crate::cg::isa::dispatched! {
/// Adds the moment rows `rows` to `block`, row by row, each row's moments
/// before the plain sums (`..SIGMA_REST`): the same additions in the same
/// order on every instruction set.
fn add_moment_rows / add_moment_rows_isa(block: &mut [f64], rows: &[f64]) -> () {
    for (b, m) in block.chunks_exact_mut(STRIDE).zip(rows.chunks_exact(STRIDE)) {
        for (r, &x) in b[..SIGMA_REST].iter_mut().zip(&m[..SIGMA_REST]) {
            *r += x;
        }
    }
}
}
pub use contract::{contract, Contracted};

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

/// Plain per-bin sums: `ΣW σ_g` (9) and `ΣW χ_g/V_g`.
const PLAIN: usize = 10;
/// Frame-mode contracted values per bin: T numerator, K (9), q_kin, q_con,
/// q_spin.
const FRAME_VALUES: usize = 13;

/// Frames summed in plain `f64` before their block total enters the
/// compensated run sum.
const FOLD_EVERY: u32 = 32;

/// Without the `timing` feature the phase clock is this: no clock is read
/// and every lap is 0 (the compiler removes the sums).
#[cfg(not(feature = "timing"))]
struct NoClock;

#[cfg(not(feature = "timing"))]
impl NoClock {
    #[inline(always)]
    fn lap(&mut self) -> f64 {
        0.0
    }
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

/// What [`Ensemble::snapshot`] keeps of an accumulator.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnsembleState {
    grid: Grid,
    radius_bound: f64,
    totals: Totals,
}

/// What an accumulator carries from frame to frame: the run totals and the
/// profiles the next frame's shift comes from.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct Totals {
    /// The last frame's own profile (filled), the next transient frame's
    /// shift.
    previous_profile: Option<Vec<[f64; 3]>>,
    reference: Option<Vec<[f64; 3]>>,
    block_moments: Vec<f64>,
    block_frames: u32,
    run_moments: Vec<Neumaier>,
    run_plain: Vec<Neumaier>,
    run_frame_values: Vec<Neumaier>,
    frames: u64,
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
    /// The frame's own mean spin profile (filled).
    frame_spin: Vec<[f64; 3]>,
    shift: Vec<[f64; 3]>,
    frame_primary: Vec<Primary>,
    /// The run totals.
    t: Totals,
    #[cfg(feature = "timing")]
    phase_times: Option<timing::PhaseTimes>,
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
        let slots = 2 * half_band + 1;
        let rows = (n - 1) * slots;
        Self {
            half_band,
            radius_bound,
            terms: GrainTerms::with_isa(Isa::detect_cached()),
            scratch: Scratch::new(&grid, half_band, radius_bound),
            frame_moments: vec![0.0; rows * STRIDE],
            frame_band: Band::empty(half_band),
            frame_bins: vec![[0.0; BIN_SUMS]; n],
            frame_profile: vec![[0.0; 3]; n],
            frame_spin: vec![[0.0; 3]; n],
            shift: vec![[0.0; 3]; n],
            frame_primary: vec![Primary::default(); n],
            t: Totals {
                previous_profile: None,
                reference: None,
                block_moments: vec![0.0; rows * STRIDE],
                block_frames: 0,
                run_moments: vec![Neumaier::default(); rows * STRIDE],
                run_plain: vec![Neumaier::default(); n * PLAIN],
                run_frame_values: vec![Neumaier::default(); n * FRAME_VALUES],
                frames: 0,
            },
            #[cfg(feature = "timing")]
            phase_times: None,
            grid,
        }
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The run totals and what the next frame needs from the last one
    /// (a checkpoint's part; the per-frame scratch is not in it).
    pub fn snapshot(&self) -> EnsembleState {
        EnsembleState {
            grid: self.grid.clone(),
            radius_bound: self.radius_bound,
            totals: self.t.clone(),
        }
    }

    /// The accumulator of a [`snapshot`](Self::snapshot): it goes on as the
    /// one the snapshot was taken of, to the bit.
    ///
    /// # Errors
    /// The snapshot's arrays do not fit its grid (a damaged state).
    pub fn restore(state: EnsembleState) -> Result<Self, String> {
        // new(grid, r) bounds radii at max(2 r, d̄): radius_bound ≥ d̄ comes
        // back exactly from half of it.
        let mut e = Self::new(state.grid, 0.5 * state.radius_bound);
        let (t, fresh, n) = (&state.totals, &e.t, e.grid.n_bins);
        let profiles = [&t.previous_profile, &t.reference];
        for (what, got, want) in [
            (
                "block moments",
                t.block_moments.len(),
                fresh.block_moments.len(),
            ),
            ("run moments", t.run_moments.len(), fresh.run_moments.len()),
            ("run sums", t.run_plain.len(), fresh.run_plain.len()),
            (
                "frame values",
                t.run_frame_values.len(),
                fresh.run_frame_values.len(),
            ),
        ]
        .into_iter()
        .chain(
            profiles
                .iter()
                .flat_map(|p| p.as_ref())
                .map(|p| ("a profile", p.len(), n)),
        ) {
            if got != want {
                return Err(format!("{what}: {got} values, the grid needs {want}"));
            }
        }
        e.t = state.totals;
        Ok(e)
    }

    /// The instruction set of the grain passes ([`Isa::detect`] by default).
    pub fn isa(&self) -> Isa {
        self.terms.isa()
    }

    /// Accepted frames so far.
    pub fn frames(&self) -> u64 {
        self.t.frames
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
        #[cfg(feature = "timing")]
        let mut laps = timing::Laps(self.phase_times.is_some().then(std::time::Instant::now));
        #[cfg(not(feature = "timing"))]
        let mut laps = NoClock;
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
        let first_pass = match (accept, &self.t.reference, &self.t.previous_profile) {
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
                &mut self.frame_spin,
            );
            any = fill_empty(profile, |b| bins[b][B_MASS] > 0.0);
            fill_empty(&mut self.frame_spin, |b| bins[b][B_MASS] > 0.0);
            if !any {
                break;
            }
            if pass == 0 && first_pass {
                // The very first frame: again, shifted by its own profile.
                self.shift.copy_from_slice(&self.frame_profile);
            }
        }
        if any {
            if accept && self.t.reference.is_none() {
                self.t.reference = Some(self.shift.clone());
            }
            match &mut self.t.previous_profile {
                Some(p) => p.copy_from_slice(&self.frame_profile),
                None => self.t.previous_profile = Some(self.frame_profile.clone()),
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
                    &self.frame_spin,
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
                spin: (wm > 0.0).then_some(self.frame_spin[b]),
                granular_temperature: (wm > 0.0).then(|| c.temperature / wm),
                contact_stress: contact,
                kinetic_stress: c.kinetic.map(|x| -x / area),
                flux_contact: c.flux_contact / area,
                flux_kinetic: c.flux_kinetic / area,
                flux_spin: c.flux_spin / area,
                dissipation: s[B_CHI] / area,
            };
            if accept {
                let fv = &mut self.t.run_frame_values[b * FRAME_VALUES..(b + 1) * FRAME_VALUES];
                fv[0].add(c.temperature);
                for i in 0..9 {
                    fv[1 + i].add(c.kinetic[i]);
                }
                fv[10].add(c.flux_kinetic);
                fv[11].add(c.flux_contact);
                fv[12].add(c.flux_spin);
                let rp = &mut self.t.run_plain[b * PLAIN..(b + 1) * PLAIN];
                for i in 0..9 {
                    rp[i].add(s[B_SIGMA + i]);
                }
                rp[9].add(s[B_CHI]);
            }
        }
        if accept {
            // Only the rows the frame may have written (the others are 0),
            // and only the moments before the plain sums `SIGMA_REST..=CHI`: the run
            // takes those from `run_plain`, and nothing reads them from the
            // run totals.
            for range in self.frame_band.row_ranges(n - 1) {
                add_moment_rows_isa(
                    isa,
                    &mut self.t.block_moments[range.clone()],
                    &self.frame_moments[range],
                );
            }
            self.t.block_frames += 1;
            if self.t.block_frames == FOLD_EVERY {
                self.fold_block();
            }
            self.t.frames += 1;
        }
        rest += laps.lap();
        #[cfg(not(feature = "timing"))]
        let _ = (pre, contacts, moments, rest);
        #[cfg(feature = "timing")]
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
            .t
            .run_moments
            .iter_mut()
            .zip(self.t.block_moments.iter_mut())
        {
            if *x != 0.0 {
                r.add(*x);
                *x = 0.0;
            }
        }
        self.t.block_frames = 0;
    }

    /// The run's moment totals (compensated totals plus the open block).
    fn moment_totals(&self) -> Vec<f64> {
        self.t
            .run_moments
            .iter()
            .zip(&self.t.block_moments)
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
        let r = self.t.reference.as_ref()?;
        Some(
            (0..self.grid.n_bins)
                .map(|b| add(r[b], delta.0[b]))
                .collect(),
        )
    }

    /// `δ_b = ⟨u⟩_b − R_b` from the moment totals, and the bin weights.
    fn mean_offset(&self, moments: &[f64]) -> Option<(Vec<[f64; 3]>, Vec<f64>)> {
        let r = self.t.reference.as_ref()?;
        let n = self.grid.n_bins;
        let mut delta = vec![[0.0; 3]; n];
        let mut weight = vec![0.0; n];
        for b in 0..n {
            let mut num = [Neumaier::default(); 3];
            let mut w = Neumaier::default();
            for (j, row) in self.bin_rows(b) {
                let m = &moments[row * STRIDE..row * STRIDE + MOMENTS];
                let (w0, w1) = (m[MASS_T], m[MASS_T + 1]);
                w.add(w0);
                for i in 0..3 {
                    num[i].add(m[MASS_V + i]);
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

    /// The mean spin `⟨ω⟩_b = ΣW̃ ω / ΣW̃` on the bin centres from the moment
    /// totals and the bin weights of [`Ensemble::mean_offset`], empty nodes
    /// filled (all 0 when no bin holds a grain).
    fn mean_spin(&self, moments: &[f64], weight: &[f64]) -> Vec<[f64; 3]> {
        let mut spin: Vec<[f64; 3]> = (0..self.grid.n_bins)
            .map(|b| {
                let mut num = [Neumaier::default(); 3];
                for (_, row) in self.bin_rows(b) {
                    for (k, x) in num.iter_mut().enumerate() {
                        x.add(moments[row * STRIDE + MASS_W + k]);
                    }
                }
                if weight[b] > 0.0 {
                    num.map(|x| x.value() / weight[b])
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        fill_empty_nodes(&mut spin, weight);
        spin
    }

    /// The ensemble-averaged primary fields of the accepted frames with the
    /// chosen fluctuation definition (`None` before the first accepted frame).
    pub fn primary(&self, mode: Fluctuation) -> Option<Vec<Primary>> {
        if self.t.frames == 0 {
            return None;
        }
        let n = self.grid.n_bins;
        let nf = self.t.frames as f64;
        let area = self.grid.plane_size;
        let r = self.t.reference.as_ref()?;
        let moments = self.moment_totals();
        let (delta, weight) = self.mean_offset(&moments)?;
        let spin = self.mean_spin(&moments, &weight);
        Some(
            (0..n)
                .map(|b| {
                    let c = match mode {
                        Fluctuation::Ensemble => {
                            let mut c = Contracted::default();
                            let band = Band::full(self.half_band);
                            contract_bin(&moments, b, band, n, |j| delta[j], &spin, &mut c);
                            c
                        }
                        Fluctuation::Frame => {
                            let fv =
                                &self.t.run_frame_values[b * FRAME_VALUES..(b + 1) * FRAME_VALUES];
                            let mut kinetic = [0.0; 9];
                            for i in 0..9 {
                                kinetic[i] = fv[1 + i].value();
                            }
                            Contracted {
                                temperature: fv[0].value(),
                                kinetic,
                                flux_kinetic: fv[10].value(),
                                flux_contact: fv[11].value(),
                                flux_spin: fv[12].value(),
                            }
                        }
                    };
                    let w = weight[b];
                    let (mut rho, mut volume) = (0.0, 0.0);
                    for (_, row) in self.bin_rows(b) {
                        rho += moments[row * STRIDE + MASS_RHO];
                        volume += moments[row * STRIDE + VOLUME];
                    }
                    let p = &self.t.run_plain[b * PLAIN..(b + 1) * PLAIN];
                    let mut contact = [0.0; 9];
                    for i in 0..9 {
                        contact[i] = p[i].value() / (nf * area);
                    }
                    Primary {
                        y: self.grid.bin_centre(b),
                        packing_fraction: volume / (nf * area),
                        grain_density: (w > 0.0).then(|| rho / w),
                        velocity: (w > 0.0).then(|| add(r[b], delta[b])),
                        spin: (w > 0.0).then_some(spin[b]),
                        granular_temperature: (w > 0.0).then(|| c.temperature / w),
                        contact_stress: contact,
                        kinetic_stress: c.kinetic.map(|x| -x / (nf * area)),
                        flux_contact: c.flux_contact / (nf * area),
                        flux_kinetic: c.flux_kinetic / (nf * area),
                        flux_spin: c.flux_spin / (nf * area),
                        dissipation: p[9].value() / (nf * area),
                    }
                })
                .collect(),
        )
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use grainflow_schemas::records::kind;
    use grainflow_schemas::{FrameHeader, GrainRecord};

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

    /// analyzer/README.md, Coarse-graining per-mass bin value, by hand: per plane `{f}_s = Σ_g f_g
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
            // weights W (the definition before analyzer/README.md, Coarse-graining was read as above).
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
