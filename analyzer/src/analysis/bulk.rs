//! The bulk (middle half of the gap): bulk values of a profile, the
//! accepted frames' bulk series with their blocking errors and drift
//! halves, the convergence test against the targets; and the sums over the
//! accepted part of the run that the frames' profiles do not give (thermo
//! rates, plate forces).

use crate::cg::BinProfile;
use crate::stats::block::BlockAverager;
use crate::stats::drift::{Drift, HalfSeries, DEFAULT_DRIFT_Z};
use crate::stats::Neumaier;
use grainflow_schemas::{FrameHeader, ThermoRecord};
use serde::Serialize;

/// Indices of the bulk series of the accepted frames.
const BULK_PHI: usize = 0;
const BULK_MU: usize = 1;
const BULK_I: usize = 2;
const BULK_THETA: usize = 3;
const BULK_T: usize = 4;
const BULK_RESIDUAL: usize = 5;

/// Convergence targets on relative standard errors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct Targets {
    /// On `se(μ_bulk)/|μ_bulk|` (default 0.05).
    pub rel_err_mu: f64,
    /// On `se(T_bulk)/T_bulk` (default 0.05).
    pub rel_err_t: f64,
    /// On `se(R_bulk)/χ_bulk` (default 0.1, the analyzer/README.md, Fits and the exponent r `|R|/χ` cut).
    pub rel_err_residual: f64,
    /// Limit on `|z|` of the half-against-half drift test of bulk `μ`, `T`
    /// and `R` (default 3, see [`crate::stats::drift`]).
    pub drift_z: f64,
}

impl Default for Targets {
    fn default() -> Self {
        Self {
            rel_err_mu: 0.05,
            rel_err_t: 0.05,
            rel_err_residual: 0.1,
            drift_z: DEFAULT_DRIFT_Z,
        }
    }
}

/// A value with its block-averaging error bar.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Estimate {
    /// The ensemble value.
    pub value: Option<f64>,
    /// Its standard error (plateau of the blocking analysis).
    pub se: Option<f64>,
    /// Integrated autocorrelation time of the per-frame series, in frames.
    pub tau_int: Option<f64>,
    /// Effective number of independent frames.
    pub n_eff: Option<f64>,
}

/// Bulk values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Bulk {
    /// Packing fraction `φ`.
    pub packing_fraction: Estimate,
    /// Friction `μ = σ_xy/p`.
    pub friction: Estimate,
    /// Inertial number `I`.
    pub inertial_number: Estimate,
    /// Scaled temperature `Θ = ρT/p`.
    pub scaled_temperature: Estimate,
    /// Granular temperature `T`.
    pub granular_temperature: Estimate,
    /// Bulk-mean residual `R`.
    pub residual: Estimate,
    /// Bulk-mean dissipation `χ`.
    pub dissipation: Option<f64>,
    /// Bulk pressure `p`.
    pub pressure: Option<f64>,
    /// rms of `|R|/χ` over the bulk bins.
    pub residual_ratio_rms: Option<f64>,
    /// max of `|R|/χ` over the bulk bins.
    pub residual_ratio_max: Option<f64>,
    /// rms of `|R + D^spin|/χ` over the bulk bins: the budget with the
    /// spin part of the contact energy flux.
    pub closed_residual_ratio_rms: Option<f64>,
    /// max of `|R + D^spin|/χ` over the bulk bins.
    pub closed_residual_ratio_max: Option<f64>,
}

/// Convergence flags.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Convergence {
    /// `se(μ)/|μ|`.
    pub rel_err_mu: Option<f64>,
    /// `se(T)/T`.
    pub rel_err_t: Option<f64>,
    /// `se(R)/χ` in the bulk.
    pub rel_err_residual: Option<f64>,
    /// `rel_err_mu` under its target.
    pub mu: bool,
    /// `rel_err_t` under its target.
    pub temperature: bool,
    /// `rel_err_residual` under its target.
    pub residual: bool,
    /// Drift of bulk `μ`: second-half mean minus first-half mean of the
    /// accepted frames' values, in combined standard errors (`z`).
    pub drift_mu: Option<f64>,
    /// Drift of bulk `T` (as `drift_mu`).
    pub drift_t: Option<f64>,
    /// Drift of the bulk residual (as `drift_mu`).
    pub drift_residual: Option<f64>,
    /// All three drifts computed and under `targets.drift_z` in magnitude.
    pub stationary: bool,
    /// The three error targets met and stationary.
    pub converged: bool,
    /// The targets.
    pub targets: Targets,
}

/// Bulk values of one profile: φ, μ, I, Θ, T, R, χ, p and the inputs of
/// the homogeneous coefficient point.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct BulkValues {
    pub(super) phi: Option<f64>,
    pub(super) mu: Option<f64>,
    pub(super) inertial: Option<f64>,
    pub(super) theta: Option<f64>,
    pub(super) temperature: Option<f64>,
    pub(super) residual: Option<f64>,
    pub(super) residual_closed: Option<f64>,
    pub(super) dissipation: Option<f64>,
    pub(super) pressure: Option<f64>,
    pub(super) shear_rate: Option<f64>,
    pub(super) temperature_derivative: Option<f64>,
    pub(super) energy_flux: Option<f64>,
}

fn mean_of(it: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in it.flatten() {
        s += x;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

/// The bulk values of `profile` (mean diameter `d`): bulk bins' means of
/// the defined values, then the ratios of those means.
pub(super) fn bulk_values(profile: &[BinProfile], d: f64) -> BulkValues {
    let bulk = || profile.iter().filter(|b| b.bulk);
    let phi = mean_of(bulk().map(|b| Some(b.packing_fraction)));
    let temperature = mean_of(bulk().map(|b| b.granular_temperature.get()));
    let rho = mean_of(bulk().map(|b| b.grain_density.get()));
    let pressure = mean_of(bulk().map(|b| Some(b.pressure)));
    // Magnitudes, as the bins' `μ` and `I` (see `derive_profile`): in a
    // chute `σ_xy` and `γ̇` change sign in the middle of the gap.
    let sxy = mean_of(bulk().map(|b| Some(b.stress[1].abs())));
    let shear_rate = mean_of(bulk().map(|b| b.shear_rate.get().map(f64::abs)));
    let residual = mean_of(bulk().map(|b| b.residual.get()));
    let residual_closed = mean_of(bulk().map(|b| b.residual_closed.get()));
    let dissipation = mean_of(bulk().map(|b| Some(b.dissipation)));
    let temperature_derivative = mean_of(bulk().map(|b| b.temperature_derivative.get()));
    let energy_flux = mean_of(bulk().map(|b| Some(b.energy_flux)));
    let p = pressure.filter(|&p| p > 0.0);
    let mu = p.zip(sxy).map(|(p, s)| s / p);
    let inertial = p
        .zip(shear_rate)
        .zip(rho)
        .map(|((p, g), r)| g * d * (r / p).sqrt());
    let theta = p.zip(temperature).zip(rho).map(|((p, t), r)| r * t / p);
    BulkValues {
        phi,
        mu,
        inertial,
        theta,
        temperature,
        residual,
        residual_closed,
        dissipation,
        pressure,
        shear_rate,
        temperature_derivative,
        energy_flux,
    }
}

fn estimate(value: Option<f64>, series: &BlockAverager) -> Estimate {
    Estimate {
        value: value.filter(|x| x.is_finite()),
        se: series.std_error(),
        tau_int: series.tau_int(),
        n_eff: series.n_eff(),
    }
}

/// The accepted frames' bulk series: φ, μ, I, Θ, T, R blocked, and μ, T, R
/// kept whole for the drift test.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct BulkSeries {
    /// Indices `BULK_*`.
    blocked: [BlockAverager; 6],
    /// Bulk μ, T, R.
    drift: [HalfSeries; 3],
}

impl BulkSeries {
    /// Adds an accepted frame's bulk values (the defined ones).
    pub(super) fn push(&mut self, bv: &BulkValues) {
        // In the order of the `BULK_*` indices.
        for (s, x) in self.blocked.iter_mut().zip([
            bv.phi,
            bv.mu,
            bv.inertial,
            bv.theta,
            bv.temperature,
            bv.residual,
        ]) {
            if let Some(x) = x {
                s.push(x);
            }
        }
        for (s, x) in self
            .drift
            .iter_mut()
            .zip([bv.mu, bv.temperature, bv.residual])
        {
            if let Some(x) = x {
                s.push(x);
            }
        }
    }

    /// Whether bulk μ, T and R have blocking errors yet.
    pub(super) fn has_errors(&self) -> bool {
        [BULK_MU, BULK_T, BULK_RESIDUAL]
            .iter()
            .all(|&i| self.blocked[i].std_error().is_some())
    }

    /// The drift estimates of bulk μ, T, R.
    pub(super) fn drifts(&self) -> [Option<Drift>; 3] {
        self.drift.each_ref().map(|s| s.drift())
    }

    /// The stationarity test of `converged`: every drift series has a drift
    /// estimate with `|z|` under `z_max`.
    pub(super) fn is_stationary(drifts: &[Option<Drift>; 3], z_max: f64) -> bool {
        drifts
            .iter()
            .all(|d| d.as_ref().is_some_and(|d| d.is_stationary(z_max)))
    }

    /// The convergence flags of the ensemble bulk values `bv`.
    pub(super) fn convergence(
        &self,
        bv: &BulkValues,
        drifts: &[Option<Drift>; 3],
        t: Targets,
    ) -> Convergence {
        let rel = |se: Option<f64>, v: Option<f64>| {
            se.zip(v.filter(|v| *v != 0.0)).map(|(s, v)| s / v.abs())
        };
        let s = &self.blocked;
        let rel_err_mu = rel(s[BULK_MU].std_error(), bv.mu);
        let rel_err_t = rel(s[BULK_T].std_error(), bv.temperature);
        let rel_err_residual = rel(s[BULK_RESIDUAL].std_error(), bv.dissipation);
        let under = |x: Option<f64>, target: f64| x.is_some_and(|x| x < target);
        let mu = under(rel_err_mu, t.rel_err_mu);
        let temperature = under(rel_err_t, t.rel_err_t);
        let residual = under(rel_err_residual, t.rel_err_residual);
        let z = drifts.each_ref().map(|d| d.as_ref().map(|d| d.z));
        let stationary = Self::is_stationary(drifts, t.drift_z);
        let finite = |z: Option<f64>| z.filter(|z| z.is_finite());
        Convergence {
            rel_err_mu,
            rel_err_t,
            rel_err_residual,
            mu,
            temperature,
            residual,
            drift_mu: finite(z[0]),
            drift_t: finite(z[1]),
            drift_residual: finite(z[2]),
            stationary,
            converged: mu && temperature && residual && stationary,
            targets: t,
        }
    }

    /// The reported bulk of the ensemble `profile`, whose bulk values are
    /// `bv`.
    pub(super) fn bulk(&self, bv: &BulkValues, profile: &[BinProfile]) -> Bulk {
        let ratios = |of: fn(&BinProfile) -> crate::cg::Value| -> (Option<f64>, Option<f64>) {
            let r: Vec<f64> = profile
                .iter()
                .filter(|b| b.bulk && b.dissipation > 0.0)
                .filter_map(|b| of(b).get().map(|r| (r / b.dissipation).abs()))
                .collect();
            let rms = (!r.is_empty())
                .then(|| (r.iter().map(|x| x * x).sum::<f64>() / r.len() as f64).sqrt());
            (rms, r.iter().copied().reduce(f64::max))
        };
        let (residual_ratio_rms, residual_ratio_max) = ratios(|b| b.residual);
        let (closed_residual_ratio_rms, closed_residual_ratio_max) = ratios(|b| b.residual_closed);
        let s = &self.blocked;
        Bulk {
            packing_fraction: estimate(bv.phi, &s[BULK_PHI]),
            friction: estimate(bv.mu, &s[BULK_MU]),
            inertial_number: estimate(bv.inertial, &s[BULK_I]),
            scaled_temperature: estimate(bv.theta, &s[BULK_THETA]),
            granular_temperature: estimate(bv.temperature, &s[BULK_T]),
            residual: estimate(bv.residual, &s[BULK_RESIDUAL]),
            dissipation: bv.dissipation,
            pressure: bv.pressure,
            residual_ratio_rms,
            residual_ratio_max,
            closed_residual_ratio_rms,
            closed_residual_ratio_max,
        }
    }
}

/// Mean rates over a thermo interval (energy per time).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Rates {
    /// The plates' power on the grains.
    pub(super) wall: f64,
    /// Gravity's power on the grains.
    pub(super) gravity: f64,
    /// The dissipation rate.
    pub(super) dissipation: f64,
}

/// The thermo rates summed over the accepted part of the run.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct ThermoSums {
    wall: Neumaier,
    gravity: Neumaier,
    dissipation: Neumaier,
    accepted: u64,
    #[serde(with = "crate::stats::pod_option")]
    last: Option<ThermoRecord>,
}

impl ThermoSums {
    /// Takes a thermo record: its interval's rates (returned), summed when
    /// `accepting` and finite.
    pub(super) fn push(&mut self, t: &ThermoRecord, accepting: bool) -> Rates {
        let rates = self.interval_rates(t);
        self.last = Some(*t);
        if accepting
            && [rates.wall, rates.gravity, rates.dissipation]
                .iter()
                .all(|x| x.is_finite())
        {
            self.wall.add(rates.wall);
            self.gravity.add(rates.gravity);
            self.dissipation.add(rates.dissipation);
            self.accepted += 1;
        }
        rates
    }

    /// Wall power, gravity's power and dissipation rate over the interval
    /// since the previous thermo record, from the cumulative work and
    /// dissipation and the change of the gravitational potential energy
    /// (exact means over every step of the interval, where the
    /// instantaneous `wall_power`/`dissipation_rate` are one step's values).
    /// Without a usable previous record: the instantaneous values, and
    /// gravity's power unknown (NaN) unless the potential energy is zero (no
    /// gravity); a NaN sample is counted as rejected by the detector.
    fn interval_rates(&self, t: &ThermoRecord) -> Rates {
        let inst = Rates {
            wall: t.wall_power,
            gravity: if t.gravitational == 0.0 {
                0.0
            } else {
                f64::NAN
            },
            dissipation: t.dissipation_rate,
        };
        let Some(p) = &self.last else {
            return inst;
        };
        let dt = t.time - p.time;
        if t.step <= p.step || dt.is_nan() || dt <= 0.0 {
            return inst;
        }
        let work = (t.work_bottom + t.work_top) - (p.work_bottom + p.work_top);
        // Gravity's work is minus the change of its potential (the
        // simulator's is unwrapped, so grains crossing the periodic x
        // boundary keep it continuous).
        let gravity = p.gravitational - t.gravitational;
        let diss = (t.dissipated_dashpot + t.dissipated_friction)
            - (p.dissipated_dashpot + p.dissipated_friction);
        if !(work.is_finite() && gravity.is_finite() && diss.is_finite())
            || work == 0.0 && gravity == 0.0 && diss == 0.0
        {
            return inst;
        }
        Rates {
            wall: work / dt,
            gravity: gravity / dt,
            dissipation: diss / dt,
        }
    }

    /// Mean rates over the accepted intervals (none before one).
    pub(super) fn means(&self) -> Option<Rates> {
        let n = self.accepted as f64;
        (n > 0.0).then(|| Rates {
            wall: self.wall.value() / n,
            gravity: self.gravity.value() / n,
            dissipation: self.dissipation.value() / n,
        })
    }
}

/// The plates' forces summed over the accepted frames, from the headers.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct PlateSums {
    bottom_x: Neumaier,
    top_y: Neumaier,
    /// The imposed pressure `P` of the last accepted frame (0: none).
    pressure: f64,
}

impl PlateSums {
    /// Adds an accepted frame's plate forces.
    pub(super) fn push(&mut self, h: &FrameHeader) {
        self.bottom_x.add(h.bottom_force[0]);
        self.top_y.add(h.top_force[1]);
        self.pressure = h.pressure;
    }

    /// The relative mismatch `p̄/P − 1` of the mean top-plate pressure over
    /// `frames` accepted frames (`p̄` the mean of the headers' top-plate
    /// y-forces over the plane size) against the imposed `P`; `None`
    /// without an imposed pressure or a frame.
    pub(super) fn pressure_mismatch(&self, frames: u64, plane_size: f64) -> Option<f64> {
        let p = self.pressure;
        (frames > 0 && p > 0.0 && p.is_finite() && plane_size > 0.0)
            .then(|| self.top_y.value() / frames as f64 / plane_size / p - 1.0)
            .filter(|m| m.is_finite())
    }

    /// `σ_xy` at the bottom plate and `σ_yy` at the top plate, means over
    /// `frames` accepted frames of plane size `plane_size`.
    pub(super) fn stresses(&self, frames: u64, plane_size: f64) -> (f64, f64) {
        let n = frames as f64;
        (
            self.bottom_x.value() / n / plane_size,
            -self.top_y.value() / n / plane_size,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pressure criterion's figure is the mean of the headers' top-plate
    /// force over the plane size, against the imposed pressure: frames
    /// alternating 0.9 P A and 1.3 P A average to 1.1 P A, a mismatch of
    /// +10 % (analytic); without a frame or an imposed P there is none.
    #[test]
    fn pressure_mismatch_is_the_mean_top_force_over_p() {
        let (p, area) = (2e-6, 64.0);
        let mut sums = PlateSums::default();
        assert_eq!(sums.pressure_mismatch(0, area), None);
        let mut h: FrameHeader = bytemuck::Zeroable::zeroed();
        h.pressure = p;
        for k in 0..10 {
            h.top_force[1] = if k % 2 == 0 { 0.9 } else { 1.3 } * p * area;
            sums.push(&h);
        }
        let m = sums.pressure_mismatch(10, area).unwrap();
        assert!((m - 0.1).abs() < 1e-12, "{m}");
        let mut none = PlateSums::default();
        h.pressure = 0.0;
        none.push(&h);
        assert_eq!(none.pressure_mismatch(1, area), None);
    }
}
