//! Stationarity of a time series: its first half against its second half.
//!
//! A standard error under its target does not make a mean converged while
//! the signal still drifts (a slow transient, a servo still settling): the
//! blocking error of a trending series measures the scatter, not the trend.
//! [`HalfSeries`] keeps the series as block means of every level with their
//! prefix sums (about 64 bytes per base block), so that the mean and the
//! blocking standard error of any block-aligned sub-range can be had in
//! `O(log N)`; [`HalfSeries::drift`] compares the halves `[0, N/2)` and
//! `[N/2, N)`:
//!
//! `z = (x̄₂ − x̄₁) / √(SE₁² + SE₂²)`,
//!
//! each `SE` the blocking plateau of its half ([`super::block`], Jonsson's
//! test, levels with at least [`MIN_BLOCKS`] blocks). For a stationary
//! series the halves are (nearly) independent and `z` is approximately
//! standard normal; the series is called stationary when `|z| < z_max`
//! ([`DEFAULT_DRIFT_Z`] = 3: a 0.27 % false alarm per signal for Gaussian
//! `z`, under 1 % for the three signals of the convergence flag, where 2
//! would give 4.6 % per signal and about 13 % for three). A linear trend of
//! total size `Δ` gives `x̄₂ − x̄₁ = Δ/2`, detected once `Δ/2` exceeds `z_max`
//! combined half errors.
//!
//! Blocks are aligned to the start of the series; the blocking of a range
//! `[a, b)` at level `k` uses the level-`k` blocks that lie wholly inside
//! it (at most one block lost at each end), its mean the mean of the
//! samples. Values are stored shifted by the first finite sample; non-finite
//! samples are ignored and counted.
//!
//! Memory is bounded: up to [`DEFAULT_BASE_BLOCKS`] (4096) samples every
//! sample is a base block and the test is exact; beyond, the base blocks
//! double in size whenever there are more than 4096 of them (the finest
//! level is dropped), so the series holds 2048–4096 base blocks, under
//! 0.6 MB in all levels with the vectors' spare capacity, however long the
//! run. Two things then differ from
//! keeping every sample: the halves are cut at a multiple of the base
//! block (the cut moves by less than one block, under 1/2048 of the
//! series), and the blocking starts at the base level, so a plateau that
//! would lie at a finer level is read at the base level, where the
//! blocking error has already reached it (a correlation time shorter than
//! the block) with a statistical error of about `1/√(2·1024)` ≈ 2 %
//! (each half has at least 1024 base blocks).

use super::block::{level_estimate, plateau_of, BlockLevel, LevelSums, MIN_BLOCKS};
use serde::Serialize;

/// Default limit on `|z|` for a stationary series.
pub const DEFAULT_DRIFT_Z: f64 = 3.0;

/// The block means of one level with their prefix sums.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct PrefixLevel {
    means: Vec<f64>,
    /// `Σ_{i<j} m_i` at index `j` (length `n + 1`).
    sum: Vec<f64>,
    /// `Σ_{i<j} m_i²`.
    sum_sq: Vec<f64>,
    /// `Σ_{1 ≤ i < j} m_{i−1} m_i`.
    sum_lag: Vec<f64>,
}

impl PrefixLevel {
    fn new() -> Self {
        Self {
            means: Vec::new(),
            sum: vec![0.0],
            sum_sq: vec![0.0],
            sum_lag: vec![0.0],
        }
    }

    fn add(&mut self, m: f64) {
        let n = self.means.len();
        let lag = if n == 0 { 0.0 } else { self.means[n - 1] * m };
        self.sum.push(self.sum[n] + m);
        self.sum_sq.push(self.sum_sq[n] + m * m);
        self.sum_lag.push(self.sum_lag[n] + lag);
        self.means.push(m);
    }

    /// Level estimate over the blocks `ja..jb` (at least 2).
    fn estimate(&self, level: usize, ja: usize, jb: usize) -> BlockLevel {
        level_estimate(
            level,
            (jb - ja) as u64,
            LevelSums {
                sum: self.sum[jb] - self.sum[ja],
                sum_sq: self.sum_sq[jb] - self.sum_sq[ja],
                sum_lag: self.sum_lag[jb] - self.sum_lag[ja + 1],
                first: self.means[ja],
                last: self.means[jb - 1],
            },
        )
    }
}

/// Mean and blocking standard error of one range of the series.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RangeEstimate {
    /// Samples in the range.
    pub count: u64,
    /// Their mean.
    pub mean: f64,
    /// Blocking standard error of the mean (plateau).
    pub std_error: f64,
    /// Whether the plateau test passed (else the largest eligible error).
    pub plateau_converged: bool,
}

/// The half-against-half comparison of [`HalfSeries::drift`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Drift {
    /// The first half `[0, N/2)`.
    pub first: RangeEstimate,
    /// The second half `[N/2, N)`.
    pub second: RangeEstimate,
    /// `(x̄₂ − x̄₁)/√(SE₁² + SE₂²)`; 0 when both errors are 0 and the means
    /// equal, infinite when the errors are 0 and the means differ.
    pub z: f64,
}

impl Drift {
    /// `|z| < z_max`.
    pub fn is_stationary(&self, z_max: f64) -> bool {
        self.z.abs() < z_max
    }
}

/// Base blocks a [`HalfSeries`] keeps at most before it doubles their size
/// ([`HalfSeries::with_capacity`]).
pub const DEFAULT_BASE_BLOCKS: usize = 4096;

/// A series kept as block means for sub-range blocking, in bounded memory;
/// see the module documentation.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HalfSeries {
    shift: Option<f64>,
    /// `levels[i]` holds the blocks of `base << i` samples.
    levels: Vec<PrefixLevel>,
    /// Samples per base block, a power of 2.
    base: usize,
    /// Most base blocks kept before `base` doubles.
    cap: usize,
    /// Sum and count of the samples after the last whole base block.
    partial: (f64, usize),
    count: u64,
    rejected: u64,
}

impl Default for HalfSeries {
    fn default() -> Self {
        Self::with_capacity(DEFAULT_BASE_BLOCKS)
    }
}

impl HalfSeries {
    /// An empty series keeping at most [`DEFAULT_BASE_BLOCKS`] base blocks.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty series keeping at most `cap` (at least 64) base blocks:
    /// every sample while there are at most `cap` of them, then blocks of
    /// 2, 4, ... samples, so that it holds between `cap/2` and `cap` base
    /// blocks (about `64 cap` bytes in all levels).
    pub fn with_capacity(cap: usize) -> Self {
        HalfSeries {
            shift: None,
            levels: Vec::new(),
            base: 1,
            cap: cap.max(64),
            partial: (0.0, 0),
            count: 0,
            rejected: 0,
        }
    }

    /// Append one sample; a non-finite one is counted and ignored.
    pub fn push(&mut self, x: f64) {
        if !x.is_finite() {
            self.rejected += 1;
            return;
        }
        let shift = *self.shift.get_or_insert(x);
        self.count += 1;
        self.partial.0 += x - shift;
        self.partial.1 += 1;
        if self.partial.1 < self.base {
            return;
        }
        // With one sample per block the partial sum is that sample exactly.
        let mut m = self.partial.0 / self.base as f64;
        self.partial = (0.0, 0);
        let mut k = 0;
        loop {
            if k == self.levels.len() {
                self.levels.push(PrefixLevel::new());
            }
            let level = &mut self.levels[k];
            level.add(m);
            let n = level.means.len();
            if !n.is_multiple_of(2) {
                break;
            }
            m = 0.5 * (level.means[n - 2] + level.means[n - 1]);
            k += 1;
        }
        if self.levels[0].means.len() > self.cap {
            self.coarsen();
        }
    }

    /// Drops the base level: the next one becomes the base, and an unpaired
    /// last base block goes back into the partial sum.
    fn coarsen(&mut self) {
        let old = self.levels.remove(0);
        if !old.means.len().is_multiple_of(2) {
            let last = old.means[old.means.len() - 1];
            self.partial.0 += last * self.base as f64;
            self.partial.1 += self.base;
        }
        self.base *= 2;
    }

    /// Samples used.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Samples per base block: ranges start and end on multiples of it.
    pub fn block_size(&self) -> usize {
        self.base
    }

    /// Non-finite samples ignored.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Mean and blocking error of the samples `a..b`, `a` and `b` multiples
    /// of [`HalfSeries::block_size`] (`b` may also be the count); `None`
    /// when the range is out of bounds or not so aligned, or holds fewer
    /// than [`MIN_BLOCKS`] samples or blocks at the base level.
    pub fn range(&self, a: usize, b: usize) -> Option<RangeEstimate> {
        let n = self.count() as usize;
        let base = self.base;
        if b > n || b < a || ((b - a) as u64) < MIN_BLOCKS || !a.is_multiple_of(base) {
            return None;
        }
        if !b.is_multiple_of(base) && b != n {
            return None;
        }
        let l0 = self.levels.first()?;
        let (ja, jb) = (a / base, (b / base).min(l0.means.len()));
        let mut sum = (l0.sum[jb] - l0.sum[ja]) * base as f64;
        if b == n && !b.is_multiple_of(base) {
            sum += self.partial.0;
        }
        let mean = self.shift? + sum / (b - a) as f64;
        let levels: Vec<BlockLevel> = self
            .levels
            .iter()
            .enumerate()
            .filter_map(|(k, l)| {
                let size = base << k;
                let ja = a.div_ceil(size);
                let jb = (b / size).min(l.means.len());
                (jb >= ja + 2).then(|| l.estimate(base.trailing_zeros() as usize + k, ja, jb))
            })
            .collect();
        let p = plateau_of(&levels)?;
        Some(RangeEstimate {
            count: (b - a) as u64,
            mean,
            std_error: p.level.std_error,
            plateau_converged: p.converged,
        })
    }

    /// First half against second half: `[0, h)` and `[h, N)` with `h` the
    /// largest multiple of the block size not above `N/2` (`N/2` itself
    /// while every sample is kept); `None` before `2 MIN_BLOCKS` (64)
    /// samples.
    pub fn drift(&self) -> Option<Drift> {
        let n = self.count() as usize;
        let h = n / 2 / self.base * self.base;
        let first = self.range(0, h)?;
        let second = self.range(h, n)?;
        let diff = second.mean - first.mean;
        let se = first.std_error.hypot(second.std_error);
        let z = if se > 0.0 {
            diff / se
        } else if diff == 0.0 {
            0.0
        } else {
            f64::INFINITY.copysign(diff)
        };
        Some(Drift { first, second, z })
    }

    /// Bytes held by the block means and their prefix sums.
    pub fn heap_bytes(&self) -> usize {
        self.levels
            .iter()
            .map(|l| {
                8 * (l.means.capacity()
                    + l.sum.capacity()
                    + l.sum_sq.capacity()
                    + l.sum_lag.capacity())
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::block::BlockAverager;
    use crate::test_rng::Rng;

    fn ar1(rng: &mut Rng, rho: f64, n: usize) -> Vec<f64> {
        let mut x = rng.normal() / (1.0 - rho * rho).sqrt();
        (0..n)
            .map(|_| {
                let y = x;
                x = rho * x + rng.normal();
                y
            })
            .collect()
    }

    #[test]
    fn whole_range_equals_the_streaming_averager() {
        // The range [0, N) is the streaming blocking analysis: same mean and
        // standard error to rounding (1e-9 relative; prefix sums against
        // compensated running sums).
        let mut rng = Rng::new(11);
        let xs = ar1(&mut rng, 0.8, 5000);
        let (mut h, mut b) = (HalfSeries::new(), BlockAverager::new());
        for &x in &xs {
            h.push(x + 10.0);
            b.push(x + 10.0);
        }
        let r = h.range(0, xs.len()).unwrap();
        assert!((r.mean - b.mean().unwrap()).abs() < 1e-12);
        let se = b.std_error().unwrap();
        assert!(
            (r.std_error / se - 1.0).abs() < 1e-9,
            "{} vs {se}",
            r.std_error
        );
    }

    #[test]
    fn a_sub_range_equals_an_averager_of_that_range() {
        // A range starting on a block boundary of every level used is
        // exactly the blocking analysis of the sub-series (1e-9 relative).
        let mut rng = Rng::new(12);
        let xs = ar1(&mut rng, 0.5, 4096);
        let mut h = HalfSeries::new();
        xs.iter().for_each(|&x| h.push(x));
        let mut b = BlockAverager::new();
        xs[2048..].iter().for_each(|&x| b.push(x));
        let r = h.range(2048, 4096).unwrap();
        assert!((r.mean - b.mean().unwrap()).abs() < 1e-12);
        assert!((r.std_error / b.std_error().unwrap() - 1.0).abs() < 1e-9);
        // Too short or out of bounds.
        assert!(h.range(0, 31).is_none() && h.range(10, 5000).is_none());
    }

    #[test]
    fn stationary_ar1_series_pass_at_the_expected_rate() {
        // 400 independent AR(1) series, ρ = 0.9 (τ_int = 9.5), N = 4096:
        // z should be near standard normal. Measured here: see the eprintln;
        // asserted: |z| ≥ 3 in at most 3 % (Gaussian 0.27 %, the blocking
        // errors are themselves uncertain by ~15 %), |z| ≥ 2 in at most 12 %
        // (Gaussian 4.6 %), and the rms of z within 0.75..1.35.
        let mut rng = Rng::new(2026);
        let (mut over3, mut over2, mut sq) = (0, 0, 0.0);
        let trials = 400;
        for _ in 0..trials {
            let mut h = HalfSeries::new();
            ar1(&mut rng, 0.9, 4096).iter().for_each(|&x| h.push(x));
            let z = h.drift().unwrap().z;
            over3 += usize::from(z.abs() >= 3.0);
            over2 += usize::from(z.abs() >= 2.0);
            sq += z * z;
        }
        let rms = (sq / trials as f64).sqrt();
        eprintln!(
            "AR(1) ρ = 0.9: |z| ≥ 3 in {over3}/{trials}, ≥ 2 in {over2}/{trials}, rms z {rms:.3}"
        );
        assert!(over3 <= trials * 3 / 100, "{over3}");
        assert!(over2 <= trials * 12 / 100, "{over2}");
        assert!((0.75..1.35).contains(&rms), "rms z {rms}");
    }

    #[test]
    fn a_trend_of_several_errors_is_detected() {
        // AR(1) noise (ρ = 0.9, σ_x² = 5.26, τ_int = 9.5) plus a linear
        // trend of total size Δ = 2, N = 8192. Each half's error is about
        // √(5.26·19/4096) = 0.156, so the halves' difference Δ/2 = 1 is
        // z ≈ 1/(0.156·√2) ≈ 4.5 combined errors: detected at z_max = 3.
        // The same noise without the trend passes.
        let mut rng = Rng::new(77);
        let noise = ar1(&mut rng, 0.9, 8192);
        let n = noise.len() as f64;
        let (mut trend, mut flat) = (HalfSeries::new(), HalfSeries::new());
        let mut whole = BlockAverager::new();
        for (i, &e) in noise.iter().enumerate() {
            let x = 2.0 * i as f64 / n + e;
            trend.push(x);
            whole.push(x);
            flat.push(e);
        }
        let d = trend.drift().unwrap();
        eprintln!(
            "trend: z {:.2}, halves {:.3} ± {:.3}, {:.3} ± {:.3}, whole SE {:.3}",
            d.z,
            d.first.mean,
            d.first.std_error,
            d.second.mean,
            d.second.std_error,
            whole.std_error().unwrap()
        );
        assert!(d.z > DEFAULT_DRIFT_Z && !d.is_stationary(DEFAULT_DRIFT_Z));
        // The halves' difference is Δ/2 plus noise of one combined error.
        let diff = d.second.mean - d.first.mean;
        let se = d.first.std_error.hypot(d.second.std_error);
        assert!((diff - 1.0).abs() < 3.0 * se, "{diff}");
        let f = flat.drift().unwrap();
        assert!(f.is_stationary(DEFAULT_DRIFT_Z), "flat z {}", f.z);
    }

    #[test]
    fn bounded_memory_gives_the_whole_series_drift_within_its_statistics() {
        // Series of 20 000 to 200 000 samples (AR(1), τ_int from 1 to 99,
        // with and without a trend), each through a series keeping every
        // sample (capacity above its length) and one of the default
        // capacity: |Δz| stays a small fraction of z's own unit spread, and
        // the verdict at z_max = 3 is the same. Memory: under 0.6 MB
        // however long the series; exact up to 4096 samples.
        let mut rng = Rng::new(4242);
        let mut worst: f64 = 0.0;
        let mut sum_sq = 0.0;
        let mut cases = 0;
        for &n in &[20_000usize, 65_537, 200_000] {
            for &rho in &[0.0, 0.5, 0.9, 0.98] {
                for &trend in &[0.0, 1.0] {
                    let xs = ar1(&mut rng, rho, n);
                    let mut exact = HalfSeries::with_capacity(n + 1);
                    let mut bounded = HalfSeries::new();
                    for (i, &x) in xs.iter().enumerate() {
                        let v = x * 0.1 + trend * i as f64 / n as f64;
                        exact.push(v);
                        bounded.push(v);
                    }
                    assert_eq!(exact.block_size(), 1);
                    assert!(bounded.block_size() > 1);
                    assert!(bounded.heap_bytes() < 600_000, "{}", bounded.heap_bytes());
                    let (ze, zb) = (exact.drift().unwrap().z, bounded.drift().unwrap().z);
                    let dz = (zb - ze).abs();
                    worst = worst.max(dz / ze.abs().max(1.0));
                    sum_sq += dz * dz;
                    cases += 1;
                    assert_eq!(
                        ze.abs() < DEFAULT_DRIFT_Z,
                        zb.abs() < DEFAULT_DRIFT_Z,
                        "n {n} rho {rho} trend {trend}: z {ze} against {zb}"
                    );
                }
            }
        }
        let rms = (sum_sq / cases as f64).sqrt();
        eprintln!("bounded against whole: |dz| rms {rms:.4}, worst |dz|/max(|z|, 1) {worst:.4}");
        assert!(worst < 0.1 && rms < 0.1, "rms {rms}, worst {worst}");
        // Up to the capacity it is the whole-series test, to the bit.
        let xs = ar1(&mut rng, 0.9, 4096);
        let (mut a, mut b) = (HalfSeries::new(), HalfSeries::with_capacity(1 << 20));
        xs.iter().for_each(|&x| {
            a.push(x);
            b.push(x)
        });
        assert_eq!(a.drift(), b.drift());
    }

    #[test]
    fn short_constant_and_non_finite_series() {
        let mut h = HalfSeries::new();
        for _ in 0..63 {
            h.push(2.0);
        }
        assert!(h.drift().is_none(), "63 samples: a half has 31 < 32");
        h.push(2.0);
        let d = h.drift().unwrap();
        assert_eq!((d.z, d.first.std_error), (0.0, 0.0));
        assert!(d.is_stationary(DEFAULT_DRIFT_Z));
        h.push(f64::NAN);
        assert_eq!((h.count(), h.rejected()), (64, 1));
        // A step between two constant halves: zero errors, infinite z.
        let mut s = HalfSeries::new();
        (0..64).for_each(|i| s.push(if i < 32 { 1.0 } else { 2.0 }));
        let d = s.drift().unwrap();
        assert!(d.z.is_infinite() && !d.is_stationary(DEFAULT_DRIFT_Z));
    }
}
