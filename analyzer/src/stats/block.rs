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
//! # Numerics
//! Samples are stored shifted by the first finite sample and all sums are
//! Neumaier-compensated, so a mean of 1e6 with unit fluctuations keeps its
//! digits. Non-finite samples are not used; [`BlockAverager::rejected`] counts
//! them.

use serde::{Deserialize, Serialize};

/// Fewest blocks a level needs to enter the plateau choice.
pub const MIN_BLOCKS: u64 = 32;

/// Standard normal 99 % quantile used in the χ² quantile approximation.
const Z_99: f64 = 2.326_347_874_040_841;

/// Neumaier-compensated sum.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct CompensatedSum {
    sum: f64,
    compensation: f64,
}

impl CompensatedSum {
    fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.compensation += (self.sum - t) + x;
        } else {
            self.compensation += (x - t) + self.sum;
        }
        self.sum = t;
    }

    fn value(&self) -> f64 {
        self.sum + self.compensation
    }
}

/// Running statistics of the block means of one level (shifted values).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Level {
    count: u64,
    sum: CompensatedSum,
    sum_sq: CompensatedSum,
    /// `Σ m_i m_{i+1}` over consecutive block means.
    sum_lag: CompensatedSum,
    first: f64,
    last: f64,
    /// A block mean waiting for its partner to form a block of the next level.
    pending: Option<f64>,
}

impl Level {
    /// Add a block mean; returns the next level's block mean when a pair completes.
    fn add(&mut self, m: f64) -> Option<f64> {
        if self.count == 0 {
            self.first = m;
        } else {
            self.sum_lag.add(self.last * m);
        }
        self.last = m;
        self.count += 1;
        self.sum.add(m);
        self.sum_sq.add(m * m);
        match self.pending.take() {
            Some(p) => Some(0.5 * (p + m)),
            None => {
                self.pending = Some(m);
                None
            }
        }
    }

    /// `(m̄, σ̂²)` of the shifted block means, `σ̂²` with the 1/n normalisation.
    fn mean_and_variance(&self) -> (f64, f64) {
        let n = self.count as f64;
        let mean = self.sum.value() / n;
        let var = ((self.sum_sq.value() - mean * self.sum.value()) / n).max(0.0);
        (mean, var)
    }

    /// `γ̂(1) = (1/n) Σ_{i<n} (m_i − m̄)(m_{i+1} − m̄)`.
    fn lag1_autocovariance(&self) -> f64 {
        let n = self.count as f64;
        let (mean, _) = self.mean_and_variance();
        let s = self.sum.value();
        let inner = (s - self.last) + (s - self.first);
        (self.sum_lag.value() - mean * inner + (n - 1.0) * mean * mean) / n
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
        Some(self.shift? + l.sum.value() / l.count as f64)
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
                let n = l.count as f64;
                let (_, var) = l.mean_and_variance();
                let std_error = (var / (n - 1.0)).sqrt();
                BlockLevel {
                    level: k,
                    block_size: 1u64 << k,
                    blocks: l.count,
                    std_error,
                    std_error_error: std_error / (2.0 * (n - 1.0)).sqrt(),
                    lag1_correlation: if var > 0.0 {
                        l.lag1_autocovariance() / var
                    } else {
                        0.0
                    },
                }
            })
            .collect()
    }

    /// The plateau level (module documentation); `None` before
    /// [`MIN_BLOCKS`] samples.
    pub fn plateau(&self) -> Option<Plateau> {
        let eligible: Vec<BlockLevel> = self
            .levels()
            .into_iter()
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
        let mut rng = Rng(99);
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
        let mut rng = Rng(1);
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
        let mut rng = Rng(2024);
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
        let mut rng = Rng(5);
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
        let mut rng = Rng(8);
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
}
