//! Streaming error bars of a time series by binary blocking (Flyvbjerg–Petersen).
//!
//! Successive frames (or thermo samples) are correlated, so the naive standard
//! error `s/√N` is too small. [`BlockAverager`] keeps, for each blocking level
//! k = 0, 1, 2, … (blocks of `2^k` consecutive samples), the count, sum, sum of
//! squares and sum of lag-1 products of the block means seen so far, plus one
//! pending value waiting for its partner; two level-k means make one level-k+1
//! mean. Memory is O(log N), each `push` O(1) amortised.
//!
//! # Estimates at level k
//! With `n` block means `m_i`, mean `m̄`, `σ̂² = (1/n)Σ(m_i − m̄)²`:
//! - standard error of the mean `SE_k = √(σ̂²/(n − 1))` (Flyvbjerg & Petersen,
//!   J. Chem. Phys. 91, 461 (1989)), with its own error `SE_k/√(2(n − 1))`;
//! - lag-1 autocovariance `γ̂_k = (1/n)Σ_{i<n}(m_i − m̄)(m_{i+1} − m̄)`.
//!
//! # Plateau criterion
//! `SE_k` grows with k until the blocks are longer than the correlation time,
//! then stays flat. The plateau level is chosen by the automated test of
//! M. Jonsson, Phys. Rev. E 98, 043304 (2018): with
//! `M_j = Σ_{k ≥ j} n_k (γ̂_k/σ̂_k²)²`, which for uncorrelated block means is
//! χ²-distributed with one degree of freedom per level, the plateau is the
//! smallest level j with `M_j` below the 99 % quantile of χ² with that many
//! degrees of freedom (Wilson–Hilferty approximation). Only levels with at
//! least [`MIN_BLOCKS`] (32) blocks take part, so the chosen error bar is
//! itself known to ≤ 13 %. If no level passes (the series is correlated over
//! more than `N/64` samples, or, rarely, chance outliers of the coarse levels
//! fail the test), the eligible level with the largest standard error is
//! returned with [`Plateau::converged`] false: for a series that is still
//! correlated at the coarsest levels this is a lower bound.
//!
//! From the plateau, `τ_int = ½(SE_plateau/SE_0)²` (samples; 0.5 for
//! uncorrelated data) and `N_eff = N/(2τ_int)`.
//!
//! # Functions of several means
//! [`BlockCovariance`] blocks several series sampled together (the inputs of
//! a ratio such as `μ = σ_xy/p`) and gives the delta-method error of any
//! function of their means: the blocking error of the linearised series
//! `Σ_i c_i x_i`, `c` the function's gradient at the means, with the same
//! plateau test. [`crate::stats::drift`] blocks sub-ranges of one series.
//!
//! # Numerics
//! Samples are stored shifted by the first finite sample and all sums are
//! Neumaier-compensated sums of plain partial sums of 32 block means, so a
//! mean of 1e6 with unit fluctuations keeps its digits, and a push costs
//! plain additions. Non-finite samples are not used; [`BlockAverager::rejected`] counts
//! them.

use super::Neumaier;
use serde::{Deserialize, Serialize};

/// Fewest blocks a level needs to enter the plateau choice.
pub const MIN_BLOCKS: u64 = 32;

/// Standard normal 99 % quantile used in the χ² quantile approximation.
const Z_99: f64 = 2.326_347_874_040_841;

/// Running statistics of the block means of one level (shifted values).
///
/// What every mean touches (`count`, `last`, `pending`, `partial`) comes
/// first, in one 64-byte line; the compensated sums and `first`, touched
/// once per [`FOLD`] means, in the next.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[repr(C, align(64))]
struct Level {
    count: u64,
    last: f64,
    /// A block mean waiting for its partner to form a block of the next level.
    pending: Option<f64>,
    /// Plain sums (`Σm`, `Σm²`, `Σ m_i m_{i+1}`) of the block means since the
    /// last fold into the compensated sums, which happens every [`FOLD`]
    /// means: a push costs plain additions, and the compensated sums still
    /// see only [`FOLD`]-term partial sums.
    #[serde(default)]
    partial: [f64; 3],
    sum: Neumaier,
    sum_sq: Neumaier,
    /// `Σ m_i m_{i+1}` over consecutive block means.
    sum_lag: Neumaier,
    first: f64,
}

const _: () = assert!(std::mem::size_of::<Level>() == 128);

/// Block means summed plainly before their sums enter the compensated ones.
const FOLD: u64 = 32;

impl Level {
    /// Add a block mean; returns the next level's block mean when a pair completes.
    fn add(&mut self, m: f64) -> Option<f64> {
        if self.count == 0 {
            self.first = m;
        } else {
            self.partial[2] += self.last * m;
        }
        self.last = m;
        self.count += 1;
        self.partial[0] += m;
        self.partial[1] += m * m;
        if self.count.is_multiple_of(FOLD) {
            self.sum.add(self.partial[0]);
            self.sum_sq.add(self.partial[1]);
            self.sum_lag.add(self.partial[2]);
            self.partial = [0.0; 3];
        }
        match self.pending.take() {
            Some(p) => Some(0.5 * (p + m)),
            None => {
                self.pending = Some(m);
                None
            }
        }
    }

    /// `(Σm, Σm², Σ m_i m_{i+1})`: the compensated sums plus the open
    /// partial ones.
    fn sums(&self) -> [f64; 3] {
        [
            self.sum.value() + self.partial[0],
            self.sum_sq.value() + self.partial[1],
            self.sum_lag.value() + self.partial[2],
        ]
    }

    /// `(m̄, σ̂²)` of the shifted block means, `σ̂²` with the 1/n normalisation.
    fn mean_and_variance(&self) -> (f64, f64) {
        let n = self.count as f64;
        let [sum, sum_sq, _] = self.sums();
        let mean = sum / n;
        let var = ((sum_sq - mean * sum) / n).max(0.0);
        (mean, var)
    }
}

/// Estimates from the block means of one level.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BlockLevel {
    /// Level k.
    pub level: usize,
    /// Samples per block, `2^k`.
    pub block_size: u64,
    /// Number of complete blocks.
    pub blocks: u64,
    /// `SE_k = √(σ̂²/(n − 1))`.
    pub std_error: f64,
    /// Error of `SE_k`, `SE_k/√(2(n − 1))`.
    pub std_error_error: f64,
    /// Lag-1 autocorrelation of the block means, `γ̂_k/σ̂_k²` (0 when σ̂ = 0).
    pub lag1_correlation: f64,
}

/// The plateau level chosen by the criterion in the module documentation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Plateau {
    /// The chosen level's estimates.
    pub level: BlockLevel,
    /// Whether the decorrelation test passed at this level; false means the
    /// eligible level with the largest error was taken (a lower bound if the
    /// series is still correlated there).
    pub converged: bool,
}

/// Streaming mean with a blocking error bar; see the module documentation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BlockAverager {
    /// The first finite sample; every stored value is `x − shift`.
    shift: Option<f64>,
    levels: Vec<Level>,
    rejected: u64,
}

impl BlockAverager {
    /// An empty averager.
    pub fn new() -> Self {
        Self::default()
    }

    /// Add one sample. Non-finite samples are counted in
    /// [`rejected`](Self::rejected) and otherwise ignored.
    pub fn push(&mut self, x: f64) {
        if !x.is_finite() {
            self.rejected += 1;
            return;
        }
        let shift = *self.shift.get_or_insert(x);
        let mut value = Some(x - shift);
        let mut k = 0;
        while let Some(m) = value {
            if k == self.levels.len() {
                self.levels.push(Level::default());
            }
            value = self.levels[k].add(m);
            k += 1;
        }
    }

    /// Number of samples used.
    pub fn count(&self) -> u64 {
        self.levels.first().map_or(0, |l| l.count)
    }

    /// Number of non-finite samples ignored.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Mean of all samples; `None` when empty.
    pub fn mean(&self) -> Option<f64> {
        let l = self.levels.first()?;
        Some(self.shift? + l.sums()[0] / l.count as f64)
    }

    /// Unbiased sample variance `s² = Σ(x − x̄)²/(N − 1)`; `None` for N < 2.
    pub fn variance(&self) -> Option<f64> {
        let l = self.levels.first().filter(|l| l.count >= 2)?;
        let (_, var) = l.mean_and_variance();
        Some(var * l.count as f64 / (l.count - 1) as f64)
    }

    /// Naive standard error `s/√N`, correct only for uncorrelated samples;
    /// `None` for N < 2.
    pub fn naive_std_error(&self) -> Option<f64> {
        Some((self.variance()? / self.count() as f64).sqrt())
    }

    /// Estimates of every level with at least two blocks, finest first.
    pub fn levels(&self) -> Vec<BlockLevel> {
        self.levels
            .iter()
            .enumerate()
            .filter(|(_, l)| l.count >= 2)
            .map(|(k, l)| {
                let [sum, sum_sq, sum_lag] = l.sums();
                level_estimate(
                    k,
                    l.count,
                    LevelSums {
                        sum,
                        sum_sq,
                        sum_lag,
                        first: l.first,
                        last: l.last,
                    },
                )
            })
            .collect()
    }

    /// The plateau level (module documentation); `None` before
    /// [`MIN_BLOCKS`] samples.
    pub fn plateau(&self) -> Option<Plateau> {
        plateau_of(&self.levels())
    }

    /// Standard error of the mean at the plateau; `None` before
    /// [`MIN_BLOCKS`] samples. A lower bound when the plateau did not
    /// converge (see [`plateau`](Self::plateau)).
    pub fn std_error(&self) -> Option<f64> {
        self.plateau().map(|p| p.level.std_error)
    }

    /// Integrated autocorrelation time in samples, `½(SE_plateau/SE_0)²`
    /// (0.5 for uncorrelated samples); `None` before [`MIN_BLOCKS`] samples
    /// or for constant data.
    pub fn tau_int(&self) -> Option<f64> {
        let se = self.std_error()?;
        let se0 = self.levels().first()?.std_error;
        (se0 > 0.0).then(|| 0.5 * (se / se0).powi(2))
    }

    /// Effective number of independent samples `N/(2τ_int)`.
    pub fn n_eff(&self) -> Option<f64> {
        Some(self.count() as f64 / (2.0 * self.tau_int()?))
    }
}

/// Sums of the (shifted) block means of one level: `Σm`, `Σm²`,
/// `Σ m_i m_{i+1}`, the first and the last mean.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LevelSums {
    pub(crate) sum: f64,
    pub(crate) sum_sq: f64,
    pub(crate) sum_lag: f64,
    pub(crate) first: f64,
    pub(crate) last: f64,
}

/// The estimates of level `level` from `n ≥ 2` block means with these sums
/// (the formulas of the module documentation).
pub(crate) fn level_estimate(level: usize, n: u64, s: LevelSums) -> BlockLevel {
    let nf = n as f64;
    let mean = s.sum / nf;
    let var = ((s.sum_sq - mean * s.sum) / nf).max(0.0);
    // γ̂(1) = (1/n) Σ_{i<n} (m_i − m̄)(m_{i+1} − m̄).
    let inner = (s.sum - s.last) + (s.sum - s.first);
    let gamma = (s.sum_lag - mean * inner + (nf - 1.0) * mean * mean) / nf;
    let std_error = (var / (nf - 1.0)).sqrt();
    BlockLevel {
        level,
        block_size: 1u64 << level,
        blocks: n,
        std_error,
        std_error_error: std_error / (2.0 * (nf - 1.0)).sqrt(),
        lag1_correlation: if var > 0.0 { gamma / var } else { 0.0 },
    }
}

/// The plateau of a blocking analysis given its levels (finest first), by
/// the criterion of the module documentation; `None` when no level has
/// [`MIN_BLOCKS`] blocks.
pub(crate) fn plateau_of(levels: &[BlockLevel]) -> Option<Plateau> {
    let eligible: Vec<BlockLevel> = levels
        .iter()
        .copied()
        .filter(|l| l.blocks >= MIN_BLOCKS)
        .collect();
    // Fallback: the eligible level with the largest standard error.
    let largest = *eligible
        .iter()
        .max_by(|a, b| a.std_error.total_cmp(&b.std_error))?;
    // M_j accumulated from the coarsest level down.
    let mut m = 0.0;
    let mut chosen = None;
    for (dof, l) in eligible.iter().rev().enumerate() {
        m += l.blocks as f64 * l.lag1_correlation * l.lag1_correlation;
        if m < chi_squared_99(dof as f64 + 1.0) {
            chosen = Some(*l);
        }
    }
    Some(match chosen {
        Some(level) => Plateau {
            level,
            converged: true,
        },
        None => Plateau {
            level: largest,
            converged: false,
        },
    })
}

/// Running sums of one level of a [`BlockCovariance`] (shifted values;
/// symmetric matrices packed by rows of the upper triangle).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct CovarianceLevel<const K: usize> {
    count: u64,
    #[serde(with = "crate::stats::array")]
    sum: [f64; K],
    /// `Σ m_i m_j`, `i ≤ j`.
    sum_prod: Vec<f64>,
    /// `Σ_t m_{i,t} m_{i,t+1}` on the diagonal, `Σ_t (m_{i,t} m_{j,t+1} +
    /// m_{j,t} m_{i,t+1})` off it: the symmetric part of the lag-1 sums,
    /// all a quadratic form needs.
    sum_lag: Vec<f64>,
    #[serde(with = "crate::stats::array")]
    first: [f64; K],
    #[serde(with = "crate::stats::array")]
    last: [f64; K],
    #[serde(with = "crate::stats::array::option")]
    pending: Option<[f64; K]>,
}

impl<const K: usize> CovarianceLevel<K> {
    fn new() -> Self {
        let tri = K * (K + 1) / 2;
        Self {
            count: 0,
            sum: [0.0; K],
            sum_prod: vec![0.0; tri],
            sum_lag: vec![0.0; tri],
            first: [0.0; K],
            last: [0.0; K],
            pending: None,
        }
    }

    fn add(&mut self, m: &[f64; K]) -> Option<[f64; K]> {
        let mut t = 0;
        for i in 0..K {
            self.sum[i] += m[i];
            for j in i..K {
                self.sum_prod[t] += m[i] * m[j];
                t += 1;
            }
        }
        if self.count > 0 {
            let mut t = 0;
            for i in 0..K {
                self.sum_lag[t] += self.last[i] * m[i];
                t += 1;
                for j in i + 1..K {
                    self.sum_lag[t] += self.last[i] * m[j] + self.last[j] * m[i];
                    t += 1;
                }
            }
        } else {
            self.first = *m;
        }
        self.last = *m;
        self.count += 1;
        match self.pending.take() {
            Some(p) => Some(std::array::from_fn(|i| 0.5 * (p[i] + m[i]))),
            None => {
                self.pending = Some(*m);
                None
            }
        }
    }

    /// The level sums of the series `Σ_i c_i x_i`.
    fn combination(&self, c: &[f64; K]) -> LevelSums {
        let dot = |v: &[f64; K]| v.iter().zip(c).map(|(a, b)| a * b).sum::<f64>();
        let (mut sum_sq, mut sum_lag, mut t) = (0.0, 0.0, 0);
        for i in 0..K {
            for j in i..K {
                let w = c[i] * c[j];
                // Off the diagonal the packed products stand for (i, j) and
                // (j, i); the packed lag sums already hold both orders.
                let twice = if i == j { 1.0 } else { 2.0 };
                sum_sq += twice * w * self.sum_prod[t];
                sum_lag += w * self.sum_lag[t];
                t += 1;
            }
        }
        LevelSums {
            sum: dot(&self.sum),
            sum_sq,
            sum_lag,
            first: dot(&self.first),
            last: dot(&self.last),
        }
    }
}

/// Streaming blocking of `K` series sampled together, for the error bar of
/// any function of their means by the delta method.
///
/// A ratio or product `v = f(x̄)` of the means is, to first order,
/// `f(x̄) + ∇f·(x − x̄)`: its standard error is the blocking error of the
/// single series `Σ_i c_i x_{i,t}` with `c = ∇f(x̄)`, which needs, per level,
/// the sums, the products `Σ m_i m_j` and the lag-1 products of the block
/// means. [`BlockCovariance::std_error`] forms that series' level
/// estimates and takes its plateau with the same test as [`BlockAverager`],
/// so correlations between the inputs (a ratio of two correlated fields has
/// a smaller error than either alone) and in time are both accounted for.
/// Memory and the cost of a push are `O(K²)` per level (`K(K + 1)` sums,
/// allocated once per level). Values are shifted by the first sample; sums
/// are plain (the shift keeps them of the size of the fluctuations).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BlockCovariance<const K: usize> {
    #[serde(with = "crate::stats::array::option")]
    shift: Option<[f64; K]>,
    levels: Vec<CovarianceLevel<K>>,
    rejected: u64,
}

impl<const K: usize> Default for BlockCovariance<K> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const K: usize> BlockCovariance<K> {
    /// Empty.
    pub fn new() -> Self {
        Self {
            shift: None,
            levels: Vec::new(),
            rejected: 0,
        }
    }

    /// Add one sample of every series; a sample with a non-finite value is
    /// counted in [`rejected`](Self::rejected) and otherwise ignored.
    pub fn push(&mut self, x: &[f64; K]) {
        if x.iter().any(|v| !v.is_finite()) {
            self.rejected += 1;
            return;
        }
        let shift = *self.shift.get_or_insert(*x);
        let mut value: Option<[f64; K]> = Some(std::array::from_fn(|i| x[i] - shift[i]));
        let mut level = 0;
        while let Some(m) = value {
            if level == self.levels.len() {
                self.levels.push(CovarianceLevel::new());
            }
            value = self.levels[level].add(&m);
            level += 1;
        }
    }

    /// Samples used.
    pub fn count(&self) -> u64 {
        self.levels.first().map_or(0, |l| l.count)
    }

    /// Samples ignored.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Mean of series `i` (`i < K`).
    pub fn mean(&self, i: usize) -> Option<f64> {
        let l = self.levels.first()?;
        Some(self.shift?.get(i)? + l.sum[i] / l.count as f64)
    }

    /// The level estimates of the series `Σ_i c_i x_i`, finest first.
    pub fn levels_of(&self, c: &[f64; K]) -> Vec<BlockLevel> {
        self.levels
            .iter()
            .enumerate()
            .filter(|(_, l)| l.count >= 2)
            .map(|(level, l)| level_estimate(level, l.count, l.combination(c)))
            .collect()
    }

    /// Plateau standard error of the mean of `Σ_i c_i x_i` (with `c` the
    /// gradient of `f` at the means: the delta-method error of `f`); `None`
    /// before [`MIN_BLOCKS`] samples or for a `c` with a non-finite entry.
    pub fn std_error(&self, c: &[f64; K]) -> Option<f64> {
        if c.iter().any(|x| !x.is_finite()) {
            return None;
        }
        plateau_of(&self.levels_of(c)).map(|p| p.level.std_error)
    }
}

/// An accumulator that takes one sample per frame, for [`Deferred`].
pub trait Accumulate: Clone {
    /// One frame's sample.
    type Sample: Copy;
    /// Adds one frame's sample.
    fn add_sample(&mut self, sample: &Self::Sample);
    /// Hints the CPU to fetch the state the next samples will touch (no
    /// effect on results).
    fn prefetch(&self) {}
}

/// Levels of a [`BlockAverager`] whose hot line [`Accumulate::prefetch`]
/// asks for: 1 + 1/2 + 1/4 + … of a sample's work is in them.
const PREFETCH_LEVELS: usize = 5;

/// Frames whose samples a [`Deferred`] holds before adding them.
pub const DEFER: usize = 16;

/// One sample of `S` series, each present or not (`S ≤ 64`).
#[derive(Clone, Copy, Debug)]
pub struct Samples<const S: usize> {
    values: [f64; S],
    /// Bit `i`: whether series `i` has a value.
    present: u64,
}

impl<const S: usize> Samples<S> {
    /// The sample of the series that have a value.
    pub fn new(values: [Option<f64>; S]) -> Self {
        const { assert!(S <= 64, "a Samples mask holds 64 series") };
        let mut present = 0;
        for (i, v) in values.iter().enumerate() {
            present |= u64::from(v.is_some()) << i;
        }
        Self {
            values: values.map(|v| v.unwrap_or(0.0)),
            present,
        }
    }
}

impl<const S: usize> Accumulate for [BlockAverager; S] {
    type Sample = Samples<S>;
    fn add_sample(&mut self, sample: &Samples<S>) {
        for (i, (b, &x)) in self.iter_mut().zip(&sample.values).enumerate() {
            if sample.present >> i & 1 != 0 {
                b.push(x);
            }
        }
    }
    fn prefetch(&self) {
        for b in self {
            for l in b.levels.iter().take(PREFETCH_LEVELS) {
                super::prefetch(&l.count);
            }
        }
    }
}

/// Two accumulators that take their samples together (one buffer and one
/// burst for both).
impl<A: Accumulate, B: Accumulate> Accumulate for (A, B) {
    type Sample = (A::Sample, B::Sample);
    fn add_sample(&mut self, sample: &Self::Sample) {
        self.0.add_sample(&sample.0);
        self.1.add_sample(&sample.1);
    }
    fn prefetch(&self) {
        self.0.prefetch();
        self.1.prefetch();
    }
}

impl<const K: usize> Accumulate for BlockCovariance<K> {
    type Sample = Option<[f64; K]>;
    fn add_sample(&mut self, sample: &Option<[f64; K]>) {
        if let Some(x) = sample {
            self.push(x);
        }
    }
}

/// Many accumulators that each take one sample per frame (one per bin, say),
/// with the samples of up to [`DEFER`] frames held in one contiguous buffer
/// and then added accumulator by accumulator.
///
/// Each accumulator's state is scattered over its levels (a bin's 40
/// [`BlockAverager`]s are 40 heap vectors), so adding every frame's samples
/// at once touches a few cache lines per series and frame, most of them
/// fetched from beyond L2 once the frame's records have passed through it.
/// Held back, a frame costs one sequential write, and each accumulator's
/// lines are fetched once per [`DEFER`] frames (on the quickstart replay,
/// 31 bins, the analysis' read misses of a simulated 1 MiB L2 fell by two
/// thirds).
/// Every accumulator sees its samples in the order they came, so the
/// results are those of adding each frame at once, to the bit; readers see
/// the held samples too ([`Deferred::current`]).
#[derive(Clone, Debug)]
pub struct Deferred<A: Accumulate> {
    accumulators: Vec<A>,
    /// The held frames' samples, frame by frame.
    held: Vec<A::Sample>,
}

impl<A: Accumulate> Default for Deferred<A> {
    fn default() -> Self {
        Self::new(Vec::new())
    }
}

impl<A: Accumulate> Deferred<A> {
    /// These accumulators, nothing held.
    pub fn new(accumulators: Vec<A>) -> Self {
        let held = Vec::with_capacity(DEFER * accumulators.len());
        Self { accumulators, held }
    }

    /// Adds one frame's samples, one per accumulator in order.
    ///
    /// # Panics
    /// If `samples` does not yield one sample per accumulator.
    pub fn push(&mut self, samples: impl IntoIterator<Item = A::Sample>) {
        let before = self.held.len();
        self.held.extend(samples);
        assert_eq!(
            self.held.len() - before,
            self.accumulators.len(),
            "one sample per accumulator"
        );
        if self.held.len() == DEFER * self.accumulators.len() {
            add_held(&mut self.accumulators, &self.held);
            self.held.clear();
        }
    }

    /// Adds the held frames now (the results are the same bits: each
    /// accumulator still sees its samples in order), so that
    /// [`current`](Self::current) borrows instead of copying.
    pub fn settle(&mut self) {
        if !self.held.is_empty() {
            add_held(&mut self.accumulators, &self.held);
            self.held.clear();
        }
    }

    /// The accumulators with every sample pushed so far: borrowed when no
    /// frame is held, else a copy that has the held frames added.
    pub fn current(&self) -> std::borrow::Cow<'_, [A]> {
        if self.held.is_empty() {
            return std::borrow::Cow::Borrowed(&self.accumulators);
        }
        let mut copy = self.accumulators.clone();
        add_held(&mut copy, &self.held);
        std::borrow::Cow::Owned(copy)
    }
}

/// Adds the held frames' samples (frame-major) to their accumulators.
fn add_held<A: Accumulate>(accumulators: &mut [A], held: &[A::Sample]) {
    let n = accumulators.len();
    for k in 0..n {
        // The next accumulator's state arrives while this one works.
        if let Some(next) = accumulators.get(k + 1) {
            next.prefetch();
        }
        for sample in held.iter().skip(k).step_by(n) {
            accumulators[k].add_sample(sample);
        }
    }
}

/// 99 % quantile of χ² with `k` degrees of freedom (Wilson–Hilferty; within
/// 1 % of the exact value for k ≥ 1).
fn chi_squared_99(k: f64) -> f64 {
    let c = 2.0 / (9.0 * k);
    k * (1.0 - c + Z_99 * c.sqrt()).powi(3)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Rng;

    #[test]
    fn block_means_of_a_known_sequence() {
        // 1..8: level 1 means 1.5, 3.5, 5.5, 7.5 → SE = √((20/3)/4).
        let mut b = BlockAverager::new();
        for i in 1..=8 {
            b.push(i as f64);
        }
        assert_eq!(b.count(), 8);
        assert_eq!(b.mean(), Some(4.5));
        assert!((b.variance().unwrap() - 6.0).abs() < 1e-14);
        let levels = b.levels();
        assert_eq!(levels.len(), 3, "levels with ≥ 2 blocks: 8, 4, 2 blocks");
        assert_eq!((levels[1].block_size, levels[1].blocks), (2, 4));
        assert!((levels[1].std_error - (20.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-14);
        // Level 2: means 2.5, 6.5 → SE = √(8/1/2) = 2.
        assert!((levels[2].std_error - 2.0).abs() < 1e-14);
        // Lag-1 correlation of 1.5..7.5: γ̂ = (−3·−1 + −1·1 + 1·3)/4 = 5/4, σ̂² = 5.
        assert!((levels[1].lag1_correlation - 0.25).abs() < 1e-14);
        // Fewer than 32 samples: no plateau yet.
        assert!(b.std_error().is_none() && b.tau_int().is_none());
    }

    #[test]
    fn lag1_correlation_matches_direct_computation() {
        let mut rng = Rng::new(99);
        let xs: Vec<f64> = (0..1000)
            .map(|_| rng.normal() + 0.3 * rng.uniform())
            .collect();
        let mut b = BlockAverager::new();
        xs.iter().for_each(|&x| b.push(x));
        let n = xs.len() as f64;
        let m = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
        let gamma = xs.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum::<f64>() / n;
        let l0 = b.levels()[0];
        assert!((l0.lag1_correlation - gamma / var).abs() < 1e-12);
        assert!((l0.std_error - (var / (n - 1.0)).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn uncorrelated_samples() {
        // σ = 2, N = 2^18: SE within 10 % of σ/√N, τ_int = 0.5 ± 0.1.
        let mut rng = Rng::new(1);
        let n = 1 << 18;
        let mut b = BlockAverager::new();
        for _ in 0..n {
            b.push(3.0 + 2.0 * rng.normal());
        }
        let expected = 2.0 / (n as f64).sqrt();
        let se = b.std_error().unwrap();
        assert!((se / expected - 1.0).abs() < 0.10, "SE {se} vs {expected}");
        let tau = b.tau_int().unwrap();
        assert!((tau - 0.5).abs() < 0.1, "tau {tau}");
        let p = b.plateau().unwrap();
        assert!(p.converged);
        let n_eff = b.n_eff().unwrap();
        assert!((n_eff / n as f64 - 1.0).abs() < 0.25, "N_eff {n_eff}");
        assert!((b.mean().unwrap() - 3.0).abs() < 4.0 * se);
    }

    #[test]
    fn ar1_process_with_rho_0_9() {
        // x_{t+1} = ρ x_t + ε, ρ = 0.9, ε ~ N(0, 1), N = 2^20:
        // τ_int = (1 + ρ)/(2(1 − ρ)) = 9.5 within 20 %;
        // SE = √(σ_x² 2τ_int/N), σ_x² = 1/(1 − ρ²), within 10 %.
        let rho: f64 = 0.9;
        let mut rng = Rng::new(2024);
        let n = 1 << 20;
        let mut x = rng.normal() / (1.0 - rho * rho).sqrt();
        let mut b = BlockAverager::new();
        for _ in 0..n {
            b.push(x);
            x = rho * x + rng.normal();
        }
        let tau = b.tau_int().unwrap();
        let tau_exact = (1.0 + rho) / (2.0 * (1.0 - rho));
        assert!(
            (tau / tau_exact - 1.0).abs() < 0.2,
            "tau {tau} vs {tau_exact}"
        );
        let se_exact = (2.0 * tau_exact / (1.0 - rho * rho) / n as f64).sqrt();
        let se = b.std_error().unwrap();
        assert!((se / se_exact - 1.0).abs() < 0.10, "SE {se} vs {se_exact}");
        assert!(b.plateau().unwrap().converged);
        // The naive error is √(2τ) ≈ 4.4 times too small.
        assert!(b.naive_std_error().unwrap() < 0.3 * se);
        assert!(b.mean().unwrap().abs() < 4.0 * se);
        let n_eff = b.n_eff().unwrap();
        assert!(
            (n_eff / (n as f64 / 19.0) - 1.0).abs() < 0.25,
            "N_eff {n_eff}"
        );
    }

    #[test]
    fn large_mean_with_unit_fluctuations() {
        // Mean 1e6, fluctuations 1: the same statistics as without the offset.
        let mut rng = Rng::new(5);
        let noise: Vec<f64> = (0..100_000).map(|_| rng.normal()).collect();
        let (mut off, mut plain) = (BlockAverager::new(), BlockAverager::new());
        for &e in &noise {
            off.push(1e6 + e);
            plain.push(e);
        }
        // 1e6 + e rounds e to ~1e-10; the mean is accurate to that.
        let m_plain = plain.mean().unwrap();
        assert!((off.mean().unwrap() - 1e6 - m_plain).abs() < 1e-9);
        let (s_off, s_plain) = (off.std_error().unwrap(), plain.std_error().unwrap());
        assert!((s_off / s_plain - 1.0).abs() < 1e-6, "{s_off} vs {s_plain}");
        assert!((off.variance().unwrap() / plain.variance().unwrap() - 1.0).abs() < 1e-8);
    }

    #[test]
    fn constant_series_has_zero_error_and_no_tau() {
        let mut b = BlockAverager::new();
        for _ in 0..1000 {
            b.push(7.25);
        }
        assert_eq!(b.mean(), Some(7.25));
        assert_eq!(b.std_error(), Some(0.0));
        assert!(b.tau_int().is_none() && b.n_eff().is_none());
    }

    #[test]
    fn non_finite_samples_are_rejected() {
        let mut b = BlockAverager::new();
        assert!(b.mean().is_none() && b.variance().is_none());
        b.push(f64::NAN);
        b.push(1.0);
        b.push(f64::INFINITY);
        b.push(3.0);
        assert_eq!((b.count(), b.rejected()), (2, 2));
        assert_eq!(b.mean(), Some(2.0));
    }

    #[test]
    fn random_walk_does_not_converge() {
        // A random walk never decorrelates: the plateau test fails and the
        // reported error is the largest of the eligible levels (a lower bound).
        let mut rng = Rng::new(8);
        let mut x = 0.0;
        let mut b = BlockAverager::new();
        for _ in 0..(1 << 16) {
            x += rng.normal();
            b.push(x);
        }
        let p = b.plateau().unwrap();
        assert!(!p.converged, "{p:?}");
        let eligible: Vec<BlockLevel> = b
            .levels()
            .into_iter()
            .filter(|l| l.blocks >= MIN_BLOCKS)
            .collect();
        assert!(eligible.iter().all(|l| l.std_error <= p.level.std_error));
        assert!(p.level.block_size >= 256, "{p:?}");
    }

    /// Pairs `(a, b)` with `a = A + σ_a ε₁`, `b = B + σ_b(ρ ε₁ + √(1 − ρ²) ε₂)`.
    fn correlated_pair(rng: &mut Rng, rho: f64) -> [f64; 2] {
        let (e1, e2) = (rng.normal(), rng.normal());
        [
            2.0 + 0.3 * e1,
            5.0 + 0.4 * (rho * e1 + (1.0 - rho * rho).sqrt() * e2),
        ]
    }

    #[test]
    fn covariance_blocking_of_one_series_is_the_averager() {
        // A unit combination is the series itself: same levels (1e-9).
        let mut rng = Rng::new(3);
        let (mut c, mut b) = (BlockCovariance::<2>::new(), BlockAverager::new());
        let mut x = 0.0;
        for _ in 0..3000 {
            x = 0.7 * x + rng.normal();
            c.push(&[x, rng.normal()]);
            b.push(x);
        }
        let (lc, lb) = (c.levels_of(&[1.0, 0.0]), b.levels());
        assert_eq!(lc.len(), lb.len());
        for (p, q) in lc.iter().zip(&lb) {
            assert!(
                (p.std_error / q.std_error - 1.0).abs() < 1e-9,
                "{p:?} {q:?}"
            );
            assert!((p.lag1_correlation - q.lag1_correlation).abs() < 1e-9);
        }
        assert!((c.std_error(&[1.0, 0.0]).unwrap() / b.std_error().unwrap() - 1.0).abs() < 1e-9);
        assert!((c.mean(0).unwrap() - b.mean().unwrap()).abs() < 1e-12);
        c.push(&[f64::NAN, 1.0]);
        assert_eq!((c.count(), c.rejected()), (3000, 1));
        assert!(c.std_error(&[f64::NAN, 1.0]).is_none());
    }

    #[test]
    fn delta_method_error_of_a_ratio() {
        // v = ā/b̄ with A = 2, B = 5, σ_a = 0.3, σ_b = 0.4, correlation ρ,
        // iid, N = 4096. Delta method:
        // SE² = (σ_a²/B² + A²σ_b²/B⁴ − 2Aρσ_aσ_b/B³)/N. The blocking estimate
        // is within 10 % of it (its own error ~ 1/√(2·N/2^k) at the plateau
        // level; 5 % for the mean over the trials), and within 15 % of the
        // spread of ā/b̄ over 200 independent trials (the spread is itself
        // known to 5 %: 3 σ; measured +2.3 % at both ρ). ρ = 0.9 makes the ratio's error 2.2
        // times smaller than with independent inputs: the cross term counts.
        let (a, b, sa, sb, n) = (2.0f64, 5.0f64, 0.3f64, 0.4f64, 4096usize);
        for rho in [0.0, 0.9] {
            let exact = ((sa * sa / (b * b) + a * a * sb * sb / b.powi(4)
                - 2.0 * a * rho * sa * sb / b.powi(3))
                / n as f64)
                .sqrt();
            let mut rng = Rng::new(42);
            let (mut ratios, mut ses) = (Vec::new(), Vec::new());
            for _ in 0..200 {
                let mut c = BlockCovariance::<2>::new();
                for _ in 0..n {
                    c.push(&correlated_pair(&mut rng, rho));
                }
                let (ma, mb) = (c.mean(0).unwrap(), c.mean(1).unwrap());
                let v = ma / mb;
                ratios.push(v);
                ses.push(c.std_error(&[1.0 / mb, -v / mb]).unwrap());
            }
            let m = ratios.iter().sum::<f64>() / 200.0;
            let spread = (ratios.iter().map(|r| (r - m).powi(2)).sum::<f64>() / 199.0).sqrt();
            let se = ses.iter().sum::<f64>() / 200.0;
            eprintln!(
                "ρ = {rho}: delta-method SE {exact:.4e}, blocked {se:.4e}, spread {spread:.4e}"
            );
            assert!((ses[0] / exact - 1.0).abs() < 0.10, "{} vs {exact}", ses[0]);
            assert!((se / exact - 1.0).abs() < 0.05, "{se} vs {exact}");
            assert!((spread / exact - 1.0).abs() < 0.15, "{spread} vs {exact}");
        }
    }

    #[test]
    fn chi_squared_quantile_is_close() {
        // Exact 99 % quantiles for k = 1, 5, 20: 6.635, 15.086, 37.566 (2 % tolerance).
        for (k, q) in [(1.0, 6.635), (5.0, 15.086), (20.0, 37.566)] {
            assert!(
                (chi_squared_99(k) / q - 1.0).abs() < 0.02,
                "k = {k}: {}",
                chi_squared_99(k)
            );
        }
    }

    /// Held-back samples reach each accumulator in their order, so a
    /// [`Deferred`] equals adding every frame at once, to the bit, at every
    /// frame (held frames included, through `current`), with absent and
    /// non-finite values and frame counts that are not multiples of DEFER.
    #[test]
    fn deferred_equals_adding_each_frame_at_once() {
        let mut rng = Rng::new(5);
        let bins = 3;
        let mut direct_series =
            vec![std::array::from_fn::<_, 4, _>(|_| BlockAverager::new()); bins];
        let mut direct_cov = vec![BlockCovariance::<2>::new(); bins];
        let mut series = Deferred::new(direct_series.clone());
        // The covariance blocks in pairs: the second takes the first's
        // sample with its components swapped.
        let mut cov = Deferred::new(vec![
            (BlockCovariance::<2>::new(), BlockCovariance::new());
            bins
        ]);
        let mut direct_swapped = direct_cov.clone();
        for frame in 0..5 * DEFER + 3 {
            let mut values = Vec::new();
            let mut pairs = Vec::new();
            for b in 0..bins {
                let v: [Option<f64>; 4] = std::array::from_fn(|i| {
                    let u = rng.uniform();
                    match i {
                        // Series 1 is sometimes absent, series 2 sometimes NaN.
                        1 if u < 0.3 => None,
                        2 if u < 0.1 => Some(f64::NAN),
                        _ => Some(1e3 + rng.normal() + b as f64),
                    }
                });
                let pair = (rng.uniform() < 0.8).then(|| [rng.normal(), 2.0 + rng.normal()]);
                for (d, x) in direct_series[b].iter_mut().zip(v) {
                    if let Some(x) = x {
                        d.push(x);
                    }
                }
                let swapped = pair.map(|[x, y]| [y, x]);
                if let (Some(x), Some(y)) = (pair, swapped) {
                    direct_cov[b].push(&x);
                    direct_swapped[b].push(&y);
                }
                values.push(Samples::new(v));
                pairs.push((pair, swapped));
            }
            series.push(values);
            cov.push(pairs);
            assert_eq!(*series.current(), direct_series[..], "frame {frame}");
            let (firsts, seconds): (Vec<_>, Vec<_>) = cov.current().iter().cloned().unzip();
            assert_eq!(firsts, direct_cov, "frame {frame}");
            assert_eq!(seconds, direct_swapped, "frame {frame}");
        }
        assert!(direct_series[0][1].count() < direct_series[0][0].count());
        assert!(direct_series[0][2].rejected() > 0);
        assert!(direct_series[0][0].std_error().is_some());
    }

    #[test]
    fn deferred_without_accumulators_takes_empty_frames() {
        let mut d = Deferred::<BlockCovariance<2>>::default();
        for _ in 0..2 * DEFER {
            d.push(std::iter::empty());
        }
        assert!(d.current().is_empty());
    }

    #[test]
    #[should_panic(expected = "one sample per accumulator")]
    fn deferred_refuses_a_frame_of_the_wrong_size() {
        let mut d = Deferred::new(vec![BlockCovariance::<2>::new(); 2]);
        d.push([Some([1.0, 2.0])]);
    }
}
