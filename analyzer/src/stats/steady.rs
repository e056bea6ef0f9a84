//! Steady-state detection (analyzer/README.md, Steady state).
//!
//! The energy imbalance is `Ė = ∫(P − χ)dy / ∫(P + χ)dy` (P production, χ
//! dissipation); a run is steady when the average of `|Ė|` over the last 100
//! steps is below 0.1. Two sources:
//! - [`energy_imbalance`] from coarse-grained profiles of P and χ;
//! - [`SteadyDetector`] from the global ledger in the thermo records (the
//!   power put in, W, in place of `∫P dy`: the plates' power plus gravity's,
//!   minus the rate of change of the potential energy; the dissipation rate
//!   in place of `∫χ dy`), which needs no frames.
//!
//! Beyond analyzer/README.md, Steady state, [`ServoSettling`] says whether the top plate's servo has
//! settled (see there): the energy balance of analyzer/README.md, Steady state, is reached within a few
//! hundred steps, while the gap under a pressure servo relaxes (compaction,
//! then shear dilation) over a shear strain of order 0.1–1.

use std::collections::VecDeque;

use serde::Serialize;

/// analyzer/README.md, Steady state window, in steps.
pub const DEFAULT_WINDOW_STEPS: u64 = 100;
/// analyzer/README.md, Steady state threshold on `|Ė|`.
pub const DEFAULT_THRESHOLD: f64 = 0.1;
/// Fewest samples the detector's window holds, whatever their spacing.
pub const MIN_WINDOW_SAMPLES: usize = 2;

/// `Ė = ∫(P − χ)dy / ∫(P + χ)dy` from profiles on a uniform grid of spacing `dy`.
///
/// The integrals are midpoint (bin) sums `Σ f_b dy`: each value stands for the
/// bin of width `dy` centred on it, so for bins that tile the cell the sum is
/// the cell integral (the same one the χ check of analyzer/README.md, Coarse-graining uses). With a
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
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
struct Sample {
    step: u64,
    wall_power: f64,
    dissipation_rate: f64,
}

/// Steady-state detector on the thermo ledger (analyzer/README.md, Steady state).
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
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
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
    /// The analyzer/README.md, Steady state detector: 100 steps, threshold 0.1.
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

    /// Add the thermo sample of `step`: power put in W (plates and gravity)
    /// and dissipation rate χ (both in the simulator's energy-per-time
    /// units).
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

/// Default trailing window of [`ServoSettling`], in steps.
pub const DEFAULT_SERVO_WINDOW_STEPS: u64 = 10_000;
/// Default tolerance of [`ServoSettling`] on the relative pressure mismatch.
pub const DEFAULT_SERVO_TOLERANCE: f64 = 0.1;

/// One frame header's plate data.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
struct PlateSample {
    step: u64,
    time: f64,
    gap: f64,
}

/// Whether a pressure-servo top plate has settled.
///
/// simulator/README.md, Scenes servo moves the top plate with `v_y = (F_y − F_target)/γ_sc`,
/// so over any interval the mean force of the grains on the plate is
/// exactly `⟨F_y⟩ = F_target + γ_sc Δgap/Δt`: the gap's change gives the
/// mean pressure without the noise of the instantaneous force. The relative
/// mismatch over the trailing window of `window_steps` steps is
/// `m = γ_sc Δgap/(Δt F_target)`; the servo is settled while `|m| <
/// tolerance` (defaults 10 000 steps and 0.1). `γ_sc` is not a record
/// field: it is the least-squares slope of `F_y − F_target` against `v_y`
/// over all samples (exact where the servo law holds; the samples lie on
/// that line).
///
/// Inputs are the frame headers' plate gap, top-plate force and velocity
/// and the target force `P A`. Without plates (gap 0), without a target
/// (`P A ≤ 0`) or without plate motion (`Σ v_y² = 0`: a fixed plate) there
/// is nothing to settle and [`is_settled`](Self::is_settled) is true. Before
/// the samples span a window it is false. A step earlier than the latest
/// one starts a new run (the detector is cleared); non-finite samples are
/// ignored.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct ServoSettling {
    window_steps: u64,
    tolerance: f64,
    window: VecDeque<PlateSample>,
    target_force: Option<f64>,
    sum_fv: f64,
    sum_vv: f64,
    plates: bool,
}

impl Default for ServoSettling {
    fn default() -> Self {
        Self::new(DEFAULT_SERVO_WINDOW_STEPS, DEFAULT_SERVO_TOLERANCE)
    }
}

impl ServoSettling {
    /// A detector over `window_steps` (at least 1) with this tolerance on
    /// `|m|`.
    pub fn new(window_steps: u64, tolerance: f64) -> Self {
        Self {
            window_steps: window_steps.max(1),
            tolerance,
            window: VecDeque::new(),
            target_force: None,
            sum_fv: 0.0,
            sum_vv: 0.0,
            plates: false,
        }
    }

    /// One sample: `step`, `time`, the plate gap, the grains' y-force on the
    /// top plate `F_y`, the plate's y velocity `v_y` and `F_target = P A`.
    pub fn push(
        &mut self,
        step: u64,
        time: f64,
        gap: f64,
        force_y: f64,
        velocity_y: f64,
        target_force: f64,
    ) {
        if ![time, gap, force_y, velocity_y, target_force]
            .iter()
            .all(|x| x.is_finite())
        {
            return;
        }
        if self.window.back().is_some_and(|s| step < s.step) {
            *self = Self::new(self.window_steps, self.tolerance);
        }
        self.plates = gap > 0.0;
        self.target_force = (target_force > 0.0).then_some(target_force);
        self.sum_fv += (force_y - target_force) * velocity_y;
        self.sum_vv += velocity_y * velocity_y;
        self.window.push_back(PlateSample { step, time, gap });
        // Keep the latest sample at least `window_steps` old as the front.
        while self.window.len() > 2 && step - self.window[1].step >= self.window_steps {
            self.window.pop_front();
        }
    }

    /// Whether there is a servo to wait for (plates, a target, motion).
    pub fn active(&self) -> bool {
        self.plates && self.target_force.is_some() && self.sum_vv > 0.0
    }

    /// `γ_sc` from the samples; `None` when inactive.
    pub fn servo_damping(&self) -> Option<f64> {
        self.active().then(|| self.sum_fv / self.sum_vv)
    }

    /// The relative mismatch `m` of the mean top-plate pressure over the
    /// trailing window; `None` when inactive or before the samples span
    /// `window_steps`.
    pub fn mismatch(&self) -> Option<f64> {
        let (first, last) = (self.window.front()?, self.window.back()?);
        let dt = last.time - first.time;
        if !self.active() || last.step - first.step < self.window_steps || dt.is_nan() || dt <= 0.0
        {
            return None;
        }
        let m = self.servo_damping()? * (last.gap - first.gap) / (dt * self.target_force?);
        m.is_finite().then_some(m)
    }

    /// Settled: inactive, or `|m| < tolerance`.
    pub fn is_settled(&self) -> bool {
        if self.window.is_empty() {
            return false;
        }
        !self.active() || self.mismatch().is_some_and(|m| m.abs() < self.tolerance)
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

    /// Frames every 100 steps (Δt 0.2) of a servo with γ_sc = 10, target
    /// force 1e-3: the gap relaxes as `g(t) = g_∞ + δ e^{−t/τ}`, so the
    /// plate velocity is `ġ` and the force `F = F_t + γ ġ`.
    fn relaxing_servo(delta: f64, tau_steps: f64, steps: u64) -> (ServoSettling, Option<u64>) {
        let (gamma, ft, dt) = (10.0, 1e-3, 0.2);
        let mut s = ServoSettling::default();
        let mut settled = None;
        for k in 0..=steps / 100 {
            let step = 100 * k;
            let t = step as f64;
            let e = (-t / tau_steps).exp();
            let gap = 12.0 + delta * e;
            let v = -delta * e / (tau_steps * dt);
            s.push(step, t * dt, gap, ft + gamma * v, v, ft);
            if settled.is_none() && s.is_settled() {
                settled = Some(step);
            }
        }
        (s, settled)
    }

    #[test]
    fn a_relaxing_servo_settles_when_the_window_mismatch_falls_below_tolerance() {
        // δ = −0.15 (a dilating gap), τ = 20 000 steps: over the window [s − W, s]
        // the mismatch is γ δ e^{−s/τ}(e^{W/τ} − 1)/(W Δt F_t); with W = 10⁴
        // that is 0.4865 e^{−s/τ}, below 0.1 from s = τ ln 4.865 = 31 640
        // steps: the first frame after it is step 31 700.
        let (gamma, ft, dt, w, tau, delta) = (10.0, 1e-3, 0.2, 1e4, 2e4, -0.15);
        let expected = (0..)
            .map(|k| 100 * k)
            .find(|&s| {
                let s = s as f64;
                s >= w
                    && (gamma * delta * (-s / tau).exp() * ((w / tau).exp() - 1.0) / (w * dt * ft))
                        .abs()
                        < 0.1
            })
            .unwrap();
        let (s, settled) = relaxing_servo(delta, tau, 200_000);
        assert_eq!(settled, Some(expected));
        assert_eq!(expected, 31_700);
        assert!((s.servo_damping().unwrap() - gamma).abs() < 1e-9);
        assert!(s.mismatch().unwrap().abs() < 1e-3);
    }

    #[test]
    fn a_fixed_gap_or_no_plates_needs_no_settling() {
        let mut s = ServoSettling::default();
        assert!(!s.is_settled(), "no sample yet");
        s.push(0, 0.0, 12.0, 5e-4, 0.0, 1e-3);
        assert!(s.is_settled() && !s.active() && s.mismatch().is_none());
        let mut none = ServoSettling::default();
        none.push(0, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert!(none.is_settled());
    }

    #[test]
    fn a_servo_is_not_settled_before_a_full_window() {
        // A balanced servo (F = F_t + γ v with tiny v): settled only once the
        // samples span 10 000 steps; a restart clears.
        let mut s = ServoSettling::default();
        for k in 0..=100u64 {
            let v = 1e-9 * if k % 2 == 0 { 1.0 } else { -1.0 };
            s.push(
                100 * k,
                20.0 * k as f64,
                12.0 + if k % 2 == 0 { 0.0 } else { 2e-8 },
                1e-3 + 10.0 * v,
                v,
                1e-3,
            );
            assert_eq!(s.is_settled(), k == 100, "step {}", 100 * k);
        }
        s.push(0, 0.0, 12.0, 1e-3, 1e-9, 1e-3);
        assert!(!s.is_settled());
        s.push(100, f64::NAN, 12.0, 1e-3, 1e-9, 1e-3);
        assert_eq!(s.window.len(), 1);
    }
}
