//! Steady-state detection (SPEC §7).
//!
//! The energy imbalance is `Ė = ∫(P − χ)dy / ∫(P + χ)dy` (P production, χ
//! dissipation); a run is steady when the average of `|Ė|` over the last 100
//! steps is below 0.1. Two sources:
//! - [`energy_imbalance`] from coarse-grained profiles of P and χ;
//! - [`SteadyDetector`] from the global ledger in the thermo records (wall
//!   power W in place of `∫P dy`, the dissipation rate in place of `∫χ dy`),
//!   which needs no frames.

use std::collections::VecDeque;

use serde::Serialize;

/// SPEC §7 window, in steps.
pub const DEFAULT_WINDOW_STEPS: u64 = 100;
/// SPEC §7 threshold on `|Ė|`.
pub const DEFAULT_THRESHOLD: f64 = 0.1;
/// Fewest samples the detector's window holds, whatever their spacing.
pub const MIN_WINDOW_SAMPLES: usize = 2;

/// `Ė = ∫(P − χ)dy / ∫(P + χ)dy` from profiles on a uniform grid of spacing `dy`.
///
/// The integrals are midpoint (bin) sums `Σ f_b dy`: each value stands for the
/// bin of width `dy` centred on it, so for bins that tile the cell the sum is
/// the cell integral (the same one the χ check of SPEC §6 uses). With a
/// uniform `dy` the factor cancels in the ratio; it is still required to be
/// finite and positive.
///
/// Returns `None` for empty or unequal slices, a bad `dy`, non-finite values,
/// or `∫(P + χ)dy ≤ 0`.
pub fn energy_imbalance(production: &[f64], dissipation: &[f64], dy: f64) -> Option<f64> {
    if production.is_empty()
        || production.len() != dissipation.len()
        || !(dy.is_finite() && dy > 0.0)
    {
        return None;
    }
    let (mut diff, mut total) = (0.0, 0.0);
    for (&p, &x) in production.iter().zip(dissipation) {
        diff += (p - x) * dy;
        total += (p + x) * dy;
    }
    (diff.is_finite() && total.is_finite() && total > 0.0).then(|| diff / total)
}

/// One thermo sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
struct Sample {
    step: u64,
    wall_power: f64,
    dissipation_rate: f64,
}

/// Steady-state detector on the thermo ledger (SPEC §7).
///
/// The window holds the samples of the last `window_steps` steps, i.e. those
/// with `latest_step − step < window_steps`, and never fewer than
/// [`MIN_WINDOW_SAMPLES`] (2): when thermo samples are sparser than the
/// window, it holds the last two samples. The imbalance is the ratio of the
/// window means, `(ΣW − Σχ)/(ΣW + Σχ)`, samples weighted equally (thermo
/// samples are equally spaced), rather than the mean of per-sample ratios:
/// the instantaneous wall power fluctuates strongly and `W + χ` of a single
/// sample can be near zero. The run is steady when `|imbalance| <
/// threshold` and the samples seen so far span at least `window_steps` steps
/// (so the very first samples cannot declare steadiness).
///
/// A step earlier than the latest one starts a new run: the detector is
/// cleared, including [`first_steady_step`](Self::first_steady_step).
/// Samples with a non-finite value are ignored and counted.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SteadyDetector {
    window_steps: u64,
    threshold: f64,
    window: VecDeque<Sample>,
    sum_power: f64,
    sum_dissipation: f64,
    first_step: Option<u64>,
    first_steady: Option<u64>,
    rejected: u64,
}

impl Default for SteadyDetector {
    /// The SPEC §7 detector: 100 steps, threshold 0.1.
    fn default() -> Self {
        Self::new(DEFAULT_WINDOW_STEPS, DEFAULT_THRESHOLD)
    }
}

impl SteadyDetector {
    /// A detector over the last `window_steps` steps (at least 1) with
    /// threshold `threshold` on `|Ė|`.
    pub fn new(window_steps: u64, threshold: f64) -> Self {
        SteadyDetector {
            window_steps: window_steps.max(1),
            threshold,
            window: VecDeque::new(),
            sum_power: 0.0,
            sum_dissipation: 0.0,
            first_step: None,
            first_steady: None,
            rejected: 0,
        }
    }

    /// The window length in steps.
    pub fn window_steps(&self) -> u64 {
        self.window_steps
    }

    /// The threshold on `|Ė|`.
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// Add the thermo sample of `step`: wall power W and dissipation rate χ
    /// (both in the simulator's energy-per-time units).
    pub fn push(&mut self, step: u64, wall_power: f64, dissipation_rate: f64) {
        if !(wall_power.is_finite() && dissipation_rate.is_finite()) {
            self.rejected += 1;
            return;
        }
        if self.window.back().is_some_and(|s| step < s.step) {
            *self = Self::new(self.window_steps, self.threshold);
        }
        self.first_step.get_or_insert(step);
        self.window.push_back(Sample {
            step,
            wall_power,
            dissipation_rate,
        });
        while self.window.len() > MIN_WINDOW_SAMPLES
            && step - self.window[0].step >= self.window_steps
        {
            self.window.pop_front();
        }
        // Re-summing the (short) window avoids drift of running sums.
        self.sum_power = self.window.iter().map(|s| s.wall_power).sum();
        self.sum_dissipation = self.window.iter().map(|s| s.dissipation_rate).sum();
        if self.first_steady.is_none() && self.is_steady() {
            self.first_steady = Some(step);
        }
    }

    /// Number of samples in the window.
    pub fn window_len(&self) -> usize {
        self.window.len()
    }

    /// Number of samples ignored for a non-finite value.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The latest step pushed.
    pub fn latest_step(&self) -> Option<u64> {
        self.window.back().map(|s| s.step)
    }

    /// `(ΣW − Σχ)/(ΣW + Σχ)` over the window; `None` when empty or when
    /// `ΣW + Σχ ≤ 0`.
    pub fn imbalance(&self) -> Option<f64> {
        let total = self.sum_power + self.sum_dissipation;
        (!self.window.is_empty() && total > 0.0)
            .then(|| (self.sum_power - self.sum_dissipation) / total)
    }

    /// Whether the run is steady now: `|imbalance| < threshold`, with at
    /// least two samples spanning `window_steps` steps seen.
    pub fn is_steady(&self) -> bool {
        self.is_steady_at(self.threshold)
    }

    /// [`is_steady`](Self::is_steady) with another threshold.
    pub fn is_steady_at(&self, threshold: f64) -> bool {
        let seen_enough = match (self.first_step, self.latest_step()) {
            (Some(first), Some(latest)) => {
                self.window.len() >= MIN_WINDOW_SAMPLES && latest - first >= self.window_steps
            }
            _ => false,
        };
        seen_enough && self.imbalance().is_some_and(|e| e.abs() < threshold)
    }

    /// The step at which the run first became steady (latched; it stays set if
    /// the imbalance later rises again).
    pub fn first_steady_step(&self) -> Option<u64> {
        self.first_steady
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_profiles_give_zero() {
        let p = [1.0, 2.0, 3.0];
        assert_eq!(energy_imbalance(&p, &p, 0.1), Some(0.0));
    }

    #[test]
    fn imbalance_is_the_ratio_of_bin_sums() {
        // ∫P = 6 dy, ∫χ = 4 dy → Ė = 2/10, independent of dy.
        let p = [1.0, 2.0, 3.0];
        let x = [1.0, 1.0, 2.0];
        for dy in [0.2, 1.0, 7.0] {
            let e = energy_imbalance(&p, &x, dy).unwrap();
            assert!((e - 0.2).abs() < 1e-15, "{e}");
        }
        // Midpoint, not trapezoid: the end bins count fully. Trapezoid would
        // give (0.5·1 + 2 + 0.5·3 − (0.5 + 1 + 1))/(4 + 2.5) = 1.5/6.5.
        let e = energy_imbalance(&p, &x, 1.0).unwrap();
        assert!((e - 1.5 / 6.5).abs() > 1e-3);
        // Dissipation exceeding production is negative.
        assert!(energy_imbalance(&x, &p, 1.0).unwrap() < 0.0);
    }

    #[test]
    fn bad_inputs_give_none() {
        assert!(energy_imbalance(&[], &[], 1.0).is_none());
        assert!(energy_imbalance(&[1.0], &[1.0, 2.0], 1.0).is_none());
        assert!(energy_imbalance(&[1.0], &[1.0], 0.0).is_none());
        assert!(energy_imbalance(&[1.0], &[1.0], f64::NAN).is_none());
        assert!(
            energy_imbalance(&[1.0], &[-1.0], 1.0).is_none(),
            "zero denominator"
        );
        assert!(energy_imbalance(&[f64::NAN], &[1.0], 1.0).is_none());
    }

    /// First step s ≥ W at which the 100-step window mean satisfies
    /// `A G/(2W + A G) < 0.1`, `G = Σ_{t=s−W+1}^{s} e^{−t/τ}` summed in closed
    /// form as a geometric series, for χ = 1, W(t) = 1 + A e^{−t/τ}.
    fn expected_first_steady(a: f64, tau: f64, w: u64) -> u64 {
        let q = (-1.0 / tau).exp();
        (w..)
            .find(|&s| {
                let g = (-((s - w + 1) as f64) / tau).exp() * (1.0 - q.powi(w as i32)) / (1.0 - q);
                let e = a * g / (2.0 * w as f64 + a * g);
                e.abs() < 0.1
            })
            .unwrap()
    }

    #[test]
    fn decaying_transient_becomes_steady_at_the_predicted_step() {
        // One sample per step; W − χ = A e^{−t/τ} with A = 5, τ = 300.
        let (a, tau) = (5.0, 300.0);
        let expected = expected_first_steady(a, tau, 100);
        let mut d = SteadyDetector::default();
        let mut became = None;
        for t in 0..3000u64 {
            d.push(t, 1.0 + a * (-(t as f64) / tau).exp(), 1.0);
            if became.is_none() && d.is_steady() {
                became = Some(t);
            }
            assert!(d.window_len() <= 100);
        }
        assert_eq!(d.first_steady_step(), Some(expected));
        assert_eq!(became, Some(expected));
        // Sanity: the window mean lags the instantaneous |Ė| by about half a
        // window (e^{50/300} ≈ 1.18), so the latter is already below 0.1 there.
        let inst = a * (-(expected as f64) / tau).exp();
        let inst = inst / (2.0 + inst);
        assert!(inst > 0.08 && inst < 0.1, "{inst}");
        assert!(d.is_steady());
        assert!(d.imbalance().unwrap().abs() < 1e-3);
    }

    #[test]
    fn negative_transient_uses_the_absolute_value() {
        // Dissipation above wall power (a cooling start): χ = 1 + A e^{−t/τ}.
        let mut d = SteadyDetector::default();
        for t in 0..2000u64 {
            d.push(t, 1.0, 1.0 + 5.0 * (-(t as f64) / 300.0).exp());
        }
        // |Ė| is the same as for the positive transient of equal amplitude.
        assert_eq!(
            d.first_steady_step(),
            Some(expected_first_steady(5.0, 300.0, 100))
        );
        assert!(d.imbalance().unwrap() < 0.0);
    }

    #[test]
    fn sparse_samples_keep_the_last_two() {
        // Thermo every 1000 steps: the window holds the last two samples.
        let mut d = SteadyDetector::default();
        d.push(0, 3.0, 1.0);
        assert_eq!(d.window_len(), 1);
        assert!(!d.is_steady(), "one sample cannot be steady");
        d.push(1000, 1.0, 1.0);
        assert_eq!(d.window_len(), 2);
        // (3 + 1 − 2)/(4 + 2) = 1/3.
        assert!((d.imbalance().unwrap() - 1.0 / 3.0).abs() < 1e-15);
        d.push(2000, 1.05, 1.0);
        assert_eq!(d.window_len(), 2);
        // (2.05 − 2)/(4.05) < 0.1.
        assert!(d.is_steady());
        assert_eq!(d.first_steady_step(), Some(2000));
    }

    #[test]
    fn balanced_start_is_not_steady_before_a_full_window() {
        let mut d = SteadyDetector::default();
        for t in 0..100u64 {
            d.push(t, 1.0, 1.0);
            assert!(!d.is_steady(), "step {t}");
        }
        d.push(100, 1.0, 1.0);
        assert!(d.is_steady());
        assert_eq!(d.first_steady_step(), Some(100));
    }

    #[test]
    fn first_steady_step_is_latched_and_restart_clears() {
        let mut d = SteadyDetector::new(10, 0.1);
        for t in 0..20u64 {
            d.push(t, 1.0, 1.0);
        }
        assert_eq!(d.first_steady_step(), Some(10));
        for t in 20..40u64 {
            d.push(t, 5.0, 1.0);
        }
        assert!(!d.is_steady());
        assert!(d.is_steady_at(0.7), "imbalance 4/6");
        assert_eq!(d.first_steady_step(), Some(10));
        // Step goes back: a new run.
        d.push(0, 1.0, 1.0);
        assert_eq!(d.first_steady_step(), None);
        assert_eq!(d.window_len(), 1);
    }

    #[test]
    fn non_finite_samples_are_ignored() {
        let mut d = SteadyDetector::default();
        d.push(0, f64::NAN, 1.0);
        d.push(1, 1.0, f64::INFINITY);
        assert_eq!((d.window_len(), d.rejected()), (0, 2));
        assert!(d.imbalance().is_none() && !d.is_steady());
    }

    #[test]
    fn never_steady_signal() {
        // W = 2χ throughout: Ė = 1/3.
        let mut d = SteadyDetector::default();
        for t in 0..1000u64 {
            d.push(t, 2.0, 1.0);
        }
        assert!(d.first_steady_step().is_none());
        assert!((d.imbalance().unwrap() - 1.0 / 3.0).abs() < 1e-12);
    }
}
