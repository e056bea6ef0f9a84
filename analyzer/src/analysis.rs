//! The streaming analysis: a frame consumer that coarse-grains, averages and
//! reports (issue 4).
//!
//! Per frame: the grid is fixed from the first frame with free grains
//! ([`Grid::from_frame`]); the frame is coarse-grained by
//! [`Ensemble::process`], which returns the frame's own profile; that profile
//! feeds the steady-state detector and, for accepted frames, the per-frame
//! time series behind the error bars. Accepted frames are folded into the
//! exact ensemble totals; transient frames are counted, never mixed in.
//!
//! # Steady state (SPEC §7) and the automatic start
//! Two imbalances `Ė`: from the thermo records (wall power against the
//! dissipation rate, [`SteadyDetector`]) and from the profiles (the frames'
//! `∫P dy` against `∫χ dy`, through a second [`SteadyDetector`]; the report
//! also gives [`energy_imbalance`] of the ensemble profiles). With
//! [`StartPolicy::Auto`] a frame is accepted once, as of the data received
//! *before* the frame,
//! 1. the detector says steady (SPEC §7, unchanged): the thermo-based one
//!    when any thermo record arrived, else the profile-based one; and
//! 2. a pressure servo on the top plate has settled ([`ServoSettling`]):
//!    the mean top-plate pressure over the trailing
//!    [`Settings::servo_window_steps`] (10 000) steps, exact from the gap's
//!    change through SPEC §4's servo law, is within
//!    [`Settings::servo_tolerance`] (10 %) of the imposed `P`, from the frame
//!    headers.
//!
//! The second condition is ours, not SPEC §7's: the energy balance is
//! reached within a few hundred steps, while the gap (and with it `φ`, `p`,
//! `μ`) relaxes over a shear strain of order 0.1–1 (in the quickstart the
//! ledger is balanced from step 3000, the gap compacts until step ~30 000 and
//! dilates until ~60 000, and the mean top-plate pressure over steps
//! 3000–100 000 is 6 % under `P`); DEM users wait for the wall to settle
//! before sampling. It adds nothing for a fixed gap or without plates
//! (always settled) and delays by at least one window a run that has a
//! servo. Acceptance is latched: once the run is steady every later frame
//! is used. `Step(n)` accepts frames with `step ≥ n`, `Frame(n)` those with
//! `frame_index ≥ n` (neither looks at the servo).
//!
//! # Bulk, error bars, convergence
//! The bulk is the middle half of the gap ([`Grid::is_bulk`]). Bulk values of
//! the ensemble profile: `φ`, `T`, `ρ`, `p`, `σ_xy`, `γ̇`, `χ`, `R` are averaged
//! over the bulk bins (defined values only), then `μ = σ_xy/p`,
//! `I = γ̇ d̄ √(ρ/p)`, `Θ = ρT/p`. The same bulk values are formed for every
//! accepted frame from its own profile (frame fluctuations: the ensemble mean
//! is not final while streaming) and pushed into [`BlockAverager`]s, whose
//! plateau standard error, integrated autocorrelation time and effective
//! number of frames are reported with the ensemble values.
//!
//! Per bin (`*_se` in the profiles), from the accepted frames' own profiles:
//! - the fields `φ`, `u` (3), `T`, `p`, `σ`, `σ^con`, `σ^kin` (9 each), `q_y`
//!   and its two parts, `χ`, and `P`, `D`, `R`: the blocking error of the
//!   frame values;
//! - the ratios `μ`, `α`, `κ`, `I`, `Θ`, `g d̄/√T`, `𝒳`, `𝒦`, `|dT/dy| d̄/T`:
//!   the delta-method error of the ratio of the ensemble inputs. The inputs
//!   `q_y`, `dT/dy`, `T`, `p`, `χ`, `D`, `γ̇`, `σ_xy`, `ρ` of each frame are
//!   blocked together ([`BlockCovariance`]); each ratio is a power product
//!   `c Π x_i^{e_i}`, its gradient at the ensemble inputs gives the
//!   linearised series whose blocking error is the ratio's error, with the
//!   inputs' correlations (e.g. `σ_xy` and `p`, which move together) taken
//!   into account. Frame ratios themselves are not averaged: a frame's
//!   `dT/dy` (the denominator of `κ`) crosses zero. `μ`, `Θ`, `𝒳` and `ρ`
//!   use a second block of the bin's own inputs only, so that they have an
//!   error where the derivatives are undefined. `γ̇`, `dT/dy`, `ρ` come from
//!   the same blocks. Linearisation holds while the relative errors of the
//!   inputs are small; for `κ`, `𝒦` with `dT/dy` ≈ 0 (homogeneous shear) the
//!   value itself is noise and so is its error bar.
//!
//! A bin value's error is `None` (null) before 32 frames gave its inputs,
//! and wherever the value itself is undefined (in report.json as in
//! profiles.json: [`BinErrors::only_where_defined`]).
//!
//! Convergence: `se(μ)/|μ| < rel_err_mu`, `se(T)/T < rel_err_t`, and
//! `se(R_bulk)/χ_bulk < rel_err_residual` (the residual is near zero, so
//! its error is measured against the dissipation), **and** the three
//! series are stationary: the accepted frames' bulk `μ`, `T` and `R` are
//! kept whole ([`HalfSeries`], about 200 bytes per frame for the three) and
//! the mean of the second half must lie within `drift_z` (3) combined
//! blocking errors of the first half's ([`crate::stats::drift`]; `|z| < 3`
//! is a 0.3 % false alarm per stationary Gaussian signal, 2 would be 4.6 %).
//! A trend that moves a mean by many of its errors over the run (the
//! quickstart's bulk μ rising from 0.29 to 0.34 while the servo settled)
//! thus keeps the flag off even when the whole run's error is under target.
//! Fewer than 64 accepted frames (32 per half) are not stationary.
//!
//! # Coefficients
//! A run with zero gravity and plates is homogeneous shear: one point (the
//! bulk values) marked homogeneous, which [`fit_coefficients`] reports as
//! insufficient data. Otherwise every bin inside the gap with all inputs
//! defined is a point; SPEC §8's filters are applied by the fit.

use crate::cg::{derive_profile, BinProfile, Grid};
use crate::fit::exponent::{fit_coefficients, CoefficientPoint, CoefficientReport, FitSettings};
use crate::source::{Consumer, End, Flow, Frame, RunInfo, SourceStats};
use crate::stats::block::{BlockAverager, BlockCovariance, Deferred, Samples};
use crate::stats::drift::{Drift, HalfSeries, DEFAULT_DRIFT_Z};
use crate::stats::ensemble::Ensemble;
pub use crate::stats::ensemble::Fluctuation;
use crate::stats::steady::{
    energy_imbalance, ServoSettling, SteadyDetector, DEFAULT_SERVO_TOLERANCE,
    DEFAULT_SERVO_WINDOW_STEPS, DEFAULT_WINDOW_STEPS,
};
use crate::stats::Neumaier;
use grainflow_schemas::records::kind;
use grainflow_schemas::ThermoRecord;
use serde::Serialize;

/// Indices of the bulk series of the accepted frames.
const BULK_PHI: usize = 0;
const BULK_MU: usize = 1;
const BULK_I: usize = 2;
const BULK_THETA: usize = 3;
const BULK_T: usize = 4;
const BULK_RESIDUAL: usize = 5;

/// When frames start to enter the ensemble.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartPolicy {
    /// Once the flow is steady (SPEC §7).
    #[default]
    Auto,
    /// From this simulation step on.
    Step(u64),
    /// From this frame index on.
    Frame(u64),
}

impl std::str::FromStr for StartPolicy {
    type Err = String;

    /// `auto`, `step:N` or `frame:N`; the error says what is accepted.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?}: use auto, step:N or frame:N");
        let n = |n: &str| n.parse::<u64>().map_err(|_| bad());
        if s == "auto" {
            Ok(StartPolicy::Auto)
        } else if let Some(x) = s.strip_prefix("step:") {
            Ok(StartPolicy::Step(n(x)?))
        } else if let Some(x) = s.strip_prefix("frame:") {
            Ok(StartPolicy::Frame(n(x)?))
        } else {
            Err(bad())
        }
    }
}

/// Convergence targets on relative standard errors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct Targets {
    /// On `se(μ_bulk)/|μ_bulk|` (default 0.05).
    pub rel_err_mu: f64,
    /// On `se(T_bulk)/T_bulk` (default 0.05).
    pub rel_err_t: f64,
    /// On `se(R_bulk)/χ_bulk` (default 0.1, the SPEC §8 `|R|/χ` cut).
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

/// Settings of an [`Analysis`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct Settings {
    /// Fluctuation definition (default ensemble).
    pub fluctuation: Fluctuation,
    /// Start of the accumulation (default auto).
    pub start: StartPolicy,
    /// Bin spacing in units of `d̄` (default 0.5).
    pub bin_spacing: Option<f64>,
    /// Convergence targets.
    pub targets: Targets,
    /// Threshold on `|Ė|` (default 0.1, SPEC §7).
    pub steady_threshold: f64,
    /// Trailing window of the servo-settling test, in steps (default
    /// 10 000; see the module documentation).
    pub servo_window_steps: u64,
    /// Tolerance on the relative mismatch of the mean top-plate pressure
    /// over that window (default 0.1).
    pub servo_tolerance: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            fluctuation: Fluctuation::Ensemble,
            start: StartPolicy::Auto,
            bin_spacing: None,
            targets: Targets::default(),
            steady_threshold: crate::stats::steady::DEFAULT_THRESHOLD,
            servo_window_steps: DEFAULT_SERVO_WINDOW_STEPS,
            servo_tolerance: DEFAULT_SERVO_TOLERANCE,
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

/// Frame counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FrameCounts {
    /// Frames received.
    pub received: u64,
    /// Frames in the ensemble.
    pub used: u64,
    /// Frames the source knows missing.
    pub missed: u64,
    /// Frames discarded as transient.
    pub transient: u64,
    /// Frames without a free grain before the grid could be fixed.
    pub unusable: u64,
    /// Thermo records received.
    pub thermo: u64,
    /// Contacts naming unknown grains (all frames).
    pub unknown_contacts: u64,
}

/// Steady-state figures (SPEC §7).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Steadiness {
    /// `Ė` of the thermo ledger over the detector window.
    pub imbalance_thermo: Option<f64>,
    /// `Ė` of the frames' profiles over the detector window.
    pub imbalance_frames: Option<f64>,
    /// `Ė` of the ensemble profiles (bins inside the gap).
    pub imbalance_ensemble: Option<f64>,
    /// Relative mismatch of the mean top-plate pressure over the servo
    /// window (`None` without a servo or before a full window).
    pub servo_mismatch: Option<f64>,
    /// Whether the servo has settled (true without a servo).
    pub servo_settled: bool,
    /// Whether frames are being accepted.
    pub steady: bool,
    /// Step of the first accepted frame.
    pub steady_from_step: Option<u64>,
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

/// Standard errors of one bin (block averages of the frame values).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct BinErrors {
    /// Of `φ`.
    pub packing_fraction: Option<f64>,
    /// Of `⟨u⟩` (three components).
    pub velocity: [Option<f64>; 3],
    /// Of `T`.
    pub granular_temperature: Option<f64>,
    /// Of `p`.
    pub pressure: Option<f64>,
    /// Of `σ` (nine components, row-major like the stress).
    pub stress: [Option<f64>; 9],
    /// Of `σ^con`.
    pub contact_stress: [Option<f64>; 9],
    /// Of `σ^kin`.
    pub kinetic_stress: [Option<f64>; 9],
    /// Of `q_y`.
    pub energy_flux: Option<f64>,
    /// Of the contact part of `q_y`.
    pub energy_flux_contact: Option<f64>,
    /// Of the kinetic part of `q_y`.
    pub energy_flux_kinetic: Option<f64>,
    /// Of `ρ`.
    pub grain_density: Option<f64>,
    /// Of `γ̇`.
    pub shear_rate: Option<f64>,
    /// Of `dT/dy`.
    pub temperature_derivative: Option<f64>,
    /// Of `χ`.
    pub dissipation: Option<f64>,
    /// Of `μ`.
    pub friction: Option<f64>,
    /// Of `P`.
    pub production: Option<f64>,
    /// Of `D`.
    pub diffusion: Option<f64>,
    /// Of `R`.
    pub residual: Option<f64>,
    /// Of `α = D/χ`.
    pub relative_diffusion: Option<f64>,
    /// Of `κ`.
    pub conductivity: Option<f64>,
    /// Of `I`.
    pub inertial_number: Option<f64>,
    /// Of `Θ`.
    pub scaled_temperature: Option<f64>,
    /// Of `g d̄/√T`.
    pub fluidity_scaled: Option<f64>,
    /// Of `𝒳`.
    pub dissipation_scaled: Option<f64>,
    /// Of `𝒦`.
    pub conductivity_scaled: Option<f64>,
    /// Of `|dT/dy| d̄/T`.
    pub temperature_gradient_ratio: Option<f64>,
}

impl BinErrors {
    /// The errors with none where the bin's value is undefined (an error
    /// bar belongs to a number; the value's `null` and reason say why there
    /// is none). Applied once, where a report's errors are assembled, so
    /// report.json and profiles.json agree.
    pub fn only_where_defined(mut self, b: &BinProfile) -> Self {
        let keep = |e: &mut Option<f64>, v: crate::cg::Value| {
            if v.get().is_none() {
                *e = None;
            }
        };
        keep(&mut self.grain_density, b.grain_density);
        for (e, &v) in self.velocity.iter_mut().zip(&b.velocity) {
            keep(e, v);
        }
        keep(&mut self.granular_temperature, b.granular_temperature);
        keep(&mut self.shear_rate, b.shear_rate);
        keep(&mut self.temperature_derivative, b.temperature_derivative);
        keep(&mut self.production, b.production);
        keep(&mut self.diffusion, b.diffusion);
        keep(&mut self.residual, b.residual);
        keep(&mut self.relative_diffusion, b.relative_diffusion);
        keep(&mut self.conductivity, b.conductivity);
        keep(&mut self.friction, b.friction);
        keep(&mut self.inertial_number, b.inertial_number);
        keep(&mut self.scaled_temperature, b.scaled_temperature);
        keep(&mut self.fluidity_scaled, b.fluidity_scaled);
        keep(&mut self.dissipation_scaled, b.dissipation_scaled);
        keep(&mut self.conductivity_scaled, b.conductivity_scaled);
        keep(
            &mut self.temperature_gradient_ratio,
            b.temperature_gradient_ratio,
        );
        self
    }
}

/// Everything the dashboard and profiles.json show.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// Run id.
    pub run_id: String,
    /// Dimension (0 before the first frame).
    pub dim: u32,
    /// Fluctuation definition.
    pub fluctuation: Fluctuation,
    /// Mean diameter `d̄`.
    pub mean_diameter: Option<f64>,
    /// Bin spacing (absolute).
    pub bin_spacing: Option<f64>,
    /// Plane size `A`.
    pub plane_size: Option<f64>,
    /// Whether the run is homogeneous shear (no gravity, plates).
    pub homogeneous: bool,
    /// Frame counters.
    pub frames: FrameCounts,
    /// Last step seen (frames or thermo).
    pub last_step: Option<u64>,
    /// Steady state.
    pub steady: Steadiness,
    /// Bulk values.
    pub bulk: Bulk,
    /// Cell integral `A ∫χ dy` of the ensemble dissipation (bin sum).
    pub dissipation_total: Option<f64>,
    /// The plates' stresses over the accepted frames, from the frame
    /// headers (independent of the grain records): `σ_xy` at the bottom
    /// plate (its x-force per area) and `σ_yy` at the top plate (minus its
    /// y-force per area), to compare with the bulk `σ_xy`, `σ_yy`.
    pub plate_stress_xy: Option<f64>,
    /// See [`Report::plate_stress_xy`].
    pub plate_stress_yy: Option<f64>,
    /// Mean thermo dissipation rate over the accepted part of the run.
    pub dissipation_rate_thermo: Option<f64>,
    /// Mean thermo wall power (the plates' power on the grains) over the
    /// accepted part of the run.
    pub wall_power_thermo: Option<f64>,
    /// Mean power of gravity on the grains over the accepted part of the
    /// run (minus the rate of change of their potential energy): with
    /// [`Report::wall_power_thermo`], the power put in.
    pub gravity_power_thermo: Option<f64>,
    /// Convergence.
    pub convergence: Convergence,
    /// Live coefficients and r (SPEC §8).
    pub coefficients: Option<CoefficientReport>,
    /// Per-bin ensemble profiles.
    pub profiles: Vec<BinProfile>,
    /// Per-bin standard errors, parallel to `profiles`.
    pub profile_errors: Vec<BinErrors>,
    /// How the stream ended, once it has.
    pub end: Option<String>,
}

/// Per-bin series block-averaged one by one, at these offsets: φ, u (3), T,
/// p, σ (9), σ^con (9), σ^kin (9), q_y, its contact and kinetic parts, χ, P,
/// D, R.
const S_PHI: usize = 0;
const S_VELOCITY: usize = 1;
const S_TEMPERATURE: usize = 4;
const S_PRESSURE: usize = 5;
const S_STRESS: usize = 6;
const S_CONTACT: usize = 15;
const S_KINETIC: usize = 24;
const S_FLUX: usize = 33;
const S_FLUX_CONTACT: usize = 34;
const S_FLUX_KINETIC: usize = 35;
const S_DISSIPATION: usize = 36;
const S_PRODUCTION: usize = 37;
const S_DIFFUSION: usize = 38;
const S_RESIDUAL: usize = 39;
const BIN_SERIES: usize = 40;

/// The inputs of the derived ratios, blocked together per bin
/// ([`BlockCovariance`]), in this order.
#[derive(Clone, Copy)]
enum Input {
    Flux,
    TemperatureDerivative,
    Temperature,
    Pressure,
    Dissipation,
    Diffusion,
    ShearRate,
    StressXy,
    Density,
}
const INPUTS: usize = 9;

/// Mean rates over a thermo interval (energy per time).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Rates {
    /// The plates' power on the grains.
    wall: f64,
    /// Gravity's power on the grains.
    gravity: f64,
    /// The dissipation rate.
    dissipation: f64,
}

/// The inputs of a bin profile, when all are defined. `local`: only those
/// of the bin itself (the derivatives `dT/dy`, `D`, `γ̇`, undefined next to
/// empty bins, are set to 0), for the ratios that do not need them.
fn inputs(b: &BinProfile, local: bool) -> Option<[f64; INPUTS]> {
    let derivative = |v: crate::cg::Value| if local { Some(0.0) } else { v.get() };
    Some([
        b.energy_flux,
        derivative(b.temperature_derivative)?,
        b.granular_temperature.get()?,
        b.pressure,
        b.dissipation,
        derivative(b.diffusion)?,
        derivative(b.shear_rate)?,
        b.stress[1],
        b.grain_density.get()?,
    ])
}

/// `c Π x_i^{e_i}` over the inputs; its gradient at `x`,
/// `∂/∂x_i = c e_i x_i^{e_i − 1} Π_{j≠i} x_j^{e_j}` (no division by a zero
/// numerator).
fn power_gradient(x: &[f64; INPUTS], c: f64, powers: &[(Input, f64)]) -> [f64; INPUTS] {
    let mut g = [0.0; INPUTS];
    for (i, &(vi, ei)) in powers.iter().enumerate() {
        let mut d = c * ei * x[vi as usize].powf(ei - 1.0);
        for (j, &(vj, ej)) in powers.iter().enumerate() {
            if j != i {
                d *= x[vj as usize].powf(ej);
            }
        }
        g[vi as usize] = d;
    }
    g
}

/// The frame consumer.
#[derive(Debug)]
pub struct Analysis {
    settings: Settings,
    info: RunInfo,
    ensemble: Option<Ensemble>,
    counts: FrameCounts,
    thermo_steady: SteadyDetector,
    frame_steady: SteadyDetector,
    accepting: bool,
    steady_from_step: Option<u64>,
    homogeneous: bool,
    dim: u32,
    last_step: Option<u64>,
    /// Bulk φ, μ, I, Θ, T, R of the accepted frames (indices `BULK_*`).
    bulk_series: [BlockAverager; 6],
    /// Per bin: its value series, and the inputs of its derived values
    /// (of all frames, and of the frames where the bin is inside the gap),
    /// added in bursts of [`crate::stats::block::DEFER`] frames.
    bin_series: Deferred<[BlockAverager; BIN_SERIES]>,
    bin_inputs: Deferred<(BlockCovariance<INPUTS>, BlockCovariance<INPUTS>)>,
    /// Bulk μ, T, R of the accepted frames, whole, for the drift test.
    drift_series: [HalfSeries; 3],
    servo: ServoSettling,
    thermo_power: Neumaier,
    thermo_gravity_power: Neumaier,
    thermo_dissipation: Neumaier,
    thermo_accepted: u64,
    last_thermo: Option<ThermoRecord>,
    plate_force_x: Neumaier,
    plate_force_y: Neumaier,
    end: Option<End>,
}

/// Bulk values of one profile: φ, μ, I, Θ, T, R, χ, p.
#[derive(Clone, Copy, Debug, Default)]
struct BulkValues {
    phi: Option<f64>,
    mu: Option<f64>,
    inertial: Option<f64>,
    theta: Option<f64>,
    temperature: Option<f64>,
    residual: Option<f64>,
    dissipation: Option<f64>,
    pressure: Option<f64>,
    shear_rate: Option<f64>,
    diffusion: Option<f64>,
    temperature_derivative: Option<f64>,
    energy_flux: Option<f64>,
}

fn mean_of(it: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in it.flatten() {
        s += x;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

fn bulk_values(profile: &[BinProfile], d: f64) -> BulkValues {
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
    let dissipation = mean_of(bulk().map(|b| Some(b.dissipation)));
    let diffusion = mean_of(bulk().map(|b| b.diffusion.get()));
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
        dissipation,
        pressure,
        shear_rate,
        diffusion,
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

impl Analysis {
    /// A new analysis.
    pub fn new(settings: Settings) -> Self {
        let steady = || SteadyDetector::new(DEFAULT_WINDOW_STEPS, settings.steady_threshold);
        Self {
            settings,
            info: RunInfo::default(),
            ensemble: None,
            counts: FrameCounts::default(),
            thermo_steady: steady(),
            frame_steady: steady(),
            accepting: false,
            steady_from_step: None,
            homogeneous: false,
            dim: 0,
            last_step: None,
            bulk_series: Default::default(),
            bin_series: Deferred::default(),
            bin_inputs: Deferred::default(),
            drift_series: Default::default(),
            servo: ServoSettling::new(settings.servo_window_steps, settings.servo_tolerance),
            thermo_power: Default::default(),
            thermo_gravity_power: Default::default(),
            thermo_dissipation: Default::default(),
            thermo_accepted: 0,
            last_thermo: None,
            plate_force_x: Neumaier::default(),
            plate_force_y: Neumaier::default(),
            end: None,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// The grid, once fixed.
    pub fn grid(&self) -> Option<&Grid> {
        self.ensemble.as_ref().map(Ensemble::grid)
    }

    /// The ensemble accumulator, once the grid is fixed.
    pub fn ensemble(&self) -> Option<&Ensemble> {
        self.ensemble.as_ref()
    }

    /// The ensemble accumulator, mutably (its phase clock), once the grid
    /// is fixed.
    pub fn ensemble_mut(&mut self) -> Option<&mut Ensemble> {
        self.ensemble.as_mut()
    }

    fn accept(&self, frame: &Frame<'_>) -> bool {
        match self.settings.start {
            StartPolicy::Step(n) => frame.header.step >= n,
            StartPolicy::Frame(n) => frame.header.frame_index >= n,
            StartPolicy::Auto => {
                self.accepting || (self.energy_steady() && self.servo.is_settled())
            }
        }
    }

    /// SPEC §7 on the data so far: the thermo-based detector when any
    /// thermo record arrived, else the profile-based one.
    fn energy_steady(&self) -> bool {
        if self.counts.thermo > 0 {
            self.thermo_steady.is_steady()
        } else {
            self.frame_steady.is_steady()
        }
    }

    /// Coarse-grains one frame (the body of [`Consumer::frame`]).
    pub fn push_frame(&mut self, frame: &Frame<'_>) -> anyhow::Result<()> {
        self.counts.received += 1;
        self.last_step = Some(
            self.last_step
                .map_or(frame.header.step, |s| s.max(frame.header.step)),
        );
        if self.ensemble.is_none() {
            let spacing = self
                .settings
                .bin_spacing
                .unwrap_or(crate::cg::streamlines::DEFAULT_BIN_SPACING);
            match Grid::from_frame(frame, spacing) {
                Ok(grid) => {
                    let rmax = frame
                        .grains
                        .iter()
                        .filter(|g| g.kind == kind::FREE)
                        .map(|g| g.radius)
                        .fold(0.0, f64::max);
                    self.dim = grid.dim;
                    self.homogeneous =
                        grid.plates && frame.header.gravity.iter().all(|&g| g == 0.0);
                    self.bin_series =
                        Deferred::new(vec![
                            std::array::from_fn(|_| BlockAverager::new());
                            grid.n_bins
                        ]);
                    self.bin_inputs =
                        Deferred::new(vec![
                            (BlockCovariance::new(), BlockCovariance::new());
                            grid.n_bins
                        ]);
                    self.ensemble = Some(Ensemble::new(grid, rmax));
                }
                Err(crate::cg::GridError::NoFreeGrains { .. }) => {
                    self.counts.unusable += 1;
                    return Ok(());
                }
                Err(e) => return Err(e.into()),
            }
        }
        let accept = self.accept(frame);
        let ens = self.ensemble.as_mut().expect("grid fixed above");
        ens.process(frame, accept)?;
        let grid = ens.grid();
        let profile = derive_profile(ens.frame_primary(), grid);
        self.counts.unknown_contacts += ens.grain_terms().unknown_contacts;
        // Profile-based imbalance of this frame (bins inside the gap).
        let area_s = grid.plane_size * grid.bin_spacing;
        let (mut p_int, mut chi_int) = (0.0, 0.0);
        for b in profile.iter().filter(|b| b.inside_gap) {
            p_int += b.production.get().unwrap_or(0.0) * area_s;
            chi_int += b.dissipation * area_s;
        }
        self.frame_steady.push(frame.header.step, p_int, chi_int);
        let h = frame.header;
        self.servo.push(
            h.step,
            h.time,
            h.plate_gap,
            h.top_force[1],
            h.top_velocity[1],
            h.pressure * grid.plane_size,
        );
        if !accept {
            self.counts.transient += 1;
            return Ok(());
        }
        if !self.accepting {
            self.accepting = true;
            self.steady_from_step = Some(frame.header.step);
        }
        self.counts.used += 1;
        self.plate_force_x.add(frame.header.bottom_force[0]);
        self.plate_force_y.add(frame.header.top_force[1]);
        let bv = bulk_values(&profile, grid.mean_diameter);
        // In the order of the `BULK_*` indices.
        for (s, x) in self.bulk_series.iter_mut().zip([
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
            .drift_series
            .iter_mut()
            .zip([bv.mu, bv.temperature, bv.residual])
        {
            if let Some(x) = x {
                s.push(x);
            }
        }
        self.bin_inputs
            .push(profile.iter().map(|b| (inputs(b, false), inputs(b, true))));
        self.bin_series.push(profile.iter().map(|b| {
            let mut values = [None; BIN_SERIES];
            values[S_PHI] = Some(b.packing_fraction);
            for i in 0..3 {
                values[S_VELOCITY + i] = b.velocity[i].get();
            }
            values[S_TEMPERATURE] = b.granular_temperature.get();
            values[S_PRESSURE] = Some(b.pressure);
            for i in 0..9 {
                values[S_STRESS + i] = Some(b.stress[i]);
                values[S_CONTACT + i] = Some(b.contact_stress[i]);
                values[S_KINETIC + i] = Some(b.kinetic_stress[i]);
            }
            values[S_FLUX] = Some(b.energy_flux);
            values[S_FLUX_CONTACT] = Some(b.energy_flux_contact);
            values[S_FLUX_KINETIC] = Some(b.energy_flux_kinetic);
            values[S_DISSIPATION] = Some(b.dissipation);
            values[S_PRODUCTION] = b.production.get();
            values[S_DIFFUSION] = b.diffusion.get();
            values[S_RESIDUAL] = b.residual.get();
            Samples::new(values)
        }));
        Ok(())
    }

    /// Takes one thermo record (the body of [`Consumer::thermo`]).
    pub fn push_thermo(&mut self, t: &ThermoRecord) {
        self.counts.thermo += 1;
        self.last_step = Some(self.last_step.map_or(t.step, |s| s.max(t.step)));
        let rates = self.interval_rates(t);
        self.last_thermo = Some(*t);
        // The energy put in is the plates' work and gravity's: a chute,
        // driven by gravity alone, has no wall power at all.
        self.thermo_steady
            .push(t.step, rates.wall + rates.gravity, rates.dissipation);
        if self.accepting
            && [rates.wall, rates.gravity, rates.dissipation]
                .iter()
                .all(|x| x.is_finite())
        {
            self.thermo_power.add(rates.wall);
            self.thermo_gravity_power.add(rates.gravity);
            self.thermo_dissipation.add(rates.dissipation);
            self.thermo_accepted += 1;
        }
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
        let Some(p) = &self.last_thermo else {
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

    /// Whether bulk `μ`, `T` and the residual meet their error targets and
    /// the run is stationary.
    ///
    /// Called on every frame by `--stop-when-converged`: the conditions that
    /// need no ensemble profile (stationarity, error bars available) are
    /// tested first, and the profile is built only when they hold.
    pub fn is_converged(&self) -> bool {
        let errors = [BULK_MU, BULK_T, BULK_RESIDUAL]
            .iter()
            .all(|&i| self.bulk_series[i].std_error().is_some());
        let drifts = self.drifts();
        if !(self.is_stationary(&drifts) && errors) {
            return false;
        }
        let d = self.grid().map_or(1.0, |g| g.mean_diameter);
        self.report_convergence(&bulk_values(&self.ensemble_profile(), d), &drifts)
            .converged
    }

    fn ensemble_profile(&self) -> Vec<BinProfile> {
        self.ensemble
            .as_ref()
            .and_then(|e| {
                e.primary(self.settings.fluctuation)
                    .map(|p| derive_profile(&p, e.grid()))
            })
            .unwrap_or_default()
    }

    /// The drift estimates of the drift series (bulk μ, T, R).
    fn drifts(&self) -> [Option<Drift>; 3] {
        self.drift_series.each_ref().map(|s| s.drift())
    }

    /// The stationarity test of `converged`: every drift series has a drift
    /// estimate (`drifts`, from [`Analysis::drifts`]) with `|z|` under
    /// `--drift-z`.
    fn is_stationary(&self, drifts: &[Option<Drift>; 3]) -> bool {
        let z = self.settings.targets.drift_z;
        drifts
            .iter()
            .all(|d| d.as_ref().is_some_and(|d| d.is_stationary(z)))
    }

    fn report_convergence(&self, bv: &BulkValues, drifts: &[Option<Drift>; 3]) -> Convergence {
        let rel = |se: Option<f64>, v: Option<f64>| {
            se.zip(v.filter(|v| *v != 0.0)).map(|(s, v)| s / v.abs())
        };
        let t = self.settings.targets;
        let s = &self.bulk_series;
        let rel_err_mu = rel(s[BULK_MU].std_error(), bv.mu);
        let rel_err_t = rel(s[BULK_T].std_error(), bv.temperature);
        let rel_err_residual = rel(s[BULK_RESIDUAL].std_error(), bv.dissipation);
        let under = |x: Option<f64>, target: f64| x.is_some_and(|x| x < target);
        let mu = under(rel_err_mu, t.rel_err_mu);
        let temperature = under(rel_err_t, t.rel_err_t);
        let residual = under(rel_err_residual, t.rel_err_residual);
        let z = drifts.each_ref().map(|d| d.as_ref().map(|d| d.z));
        let stationary = self.is_stationary(drifts);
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

    /// The current report.
    pub fn report(&self) -> Report {
        let profile = self.ensemble_profile();
        let grid = self.grid();
        let d = grid.map_or(1.0, |g| g.mean_diameter);
        let bv = bulk_values(&profile, d);
        let ratios: Vec<f64> = profile
            .iter()
            .filter(|b| b.bulk && b.dissipation > 0.0)
            .filter_map(|b| b.residual.get().map(|r| (r / b.dissipation).abs()))
            .collect();
        let residual_ratio_rms = (!ratios.is_empty())
            .then(|| (ratios.iter().map(|x| x * x).sum::<f64>() / ratios.len() as f64).sqrt());
        let residual_ratio_max = ratios.iter().copied().reduce(f64::max);
        let s = &self.bulk_series;
        let bulk = Bulk {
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
        };
        let inside: Vec<&BinProfile> = profile.iter().filter(|b| b.inside_gap).collect();
        let imbalance_ensemble = grid.and_then(|g| {
            let p: Vec<f64> = inside
                .iter()
                .map(|b| b.production.get().unwrap_or(0.0))
                .collect();
            let x: Vec<f64> = inside.iter().map(|b| b.dissipation).collect();
            energy_imbalance(&p, &x, g.bin_spacing)
        });
        let dissipation_total = grid.filter(|_| !profile.is_empty()).map(|g| {
            profile.iter().map(|b| b.dissipation).sum::<f64>() * g.bin_spacing * g.plane_size
        });
        let n_thermo = self.thermo_accepted as f64;
        let coefficients = (!profile.is_empty()).then(|| {
            let points = self.coefficient_points(&profile, &bv, d);
            fit_coefficients(&points, &FitSettings::default())
        });
        let (series, inputs) = (self.bin_series.current(), self.bin_inputs.current());
        let profile_errors = series
            .iter()
            .zip(inputs.iter())
            .zip(&profile)
            .map(|((s, (all, local)), b)| {
                let mut e = derived_errors(b, all, local, d);
                e.packing_fraction = s[S_PHI].std_error();
                for i in 0..3 {
                    e.velocity[i] = s[S_VELOCITY + i].std_error();
                }
                e.granular_temperature = s[S_TEMPERATURE].std_error();
                e.pressure = s[S_PRESSURE].std_error();
                for i in 0..9 {
                    e.stress[i] = s[S_STRESS + i].std_error();
                    e.contact_stress[i] = s[S_CONTACT + i].std_error();
                    e.kinetic_stress[i] = s[S_KINETIC + i].std_error();
                }
                e.energy_flux = s[S_FLUX].std_error();
                e.energy_flux_contact = s[S_FLUX_CONTACT].std_error();
                e.energy_flux_kinetic = s[S_FLUX_KINETIC].std_error();
                e.dissipation = s[S_DISSIPATION].std_error();
                e.production = s[S_PRODUCTION].std_error();
                e.diffusion = s[S_DIFFUSION].std_error();
                e.residual = s[S_RESIDUAL].std_error();
                e.only_where_defined(b)
            })
            .collect();
        Report {
            run_id: self.info.run_id.clone(),
            dim: self.dim,
            fluctuation: self.settings.fluctuation,
            mean_diameter: grid.map(|g| g.mean_diameter),
            bin_spacing: grid.map(|g| g.bin_spacing),
            plane_size: grid.map(|g| g.plane_size),
            homogeneous: self.homogeneous,
            frames: self.counts,
            last_step: self.last_step,
            steady: Steadiness {
                imbalance_thermo: self.thermo_steady.imbalance(),
                imbalance_frames: self.frame_steady.imbalance(),
                imbalance_ensemble,
                servo_mismatch: self.servo.mismatch(),
                servo_settled: self.servo.is_settled(),
                steady: self.accepting,
                steady_from_step: self.steady_from_step,
            },
            bulk,
            dissipation_total,
            plate_stress_xy: grid
                .filter(|_| self.counts.used > 0)
                .map(|g| self.plate_force_x.value() / self.counts.used as f64 / g.plane_size),
            plate_stress_yy: grid
                .filter(|_| self.counts.used > 0)
                .map(|g| -self.plate_force_y.value() / self.counts.used as f64 / g.plane_size),
            dissipation_rate_thermo: (n_thermo > 0.0)
                .then(|| self.thermo_dissipation.value() / n_thermo),
            wall_power_thermo: (n_thermo > 0.0).then(|| self.thermo_power.value() / n_thermo),
            gravity_power_thermo: (n_thermo > 0.0)
                .then(|| self.thermo_gravity_power.value() / n_thermo),
            convergence: self.report_convergence(&bv, &self.drifts()),
            coefficients,
            profiles: profile,
            profile_errors,
            end: self.end.as_ref().map(end_name),
        }
    }

    fn coefficient_points(
        &self,
        profile: &[BinProfile],
        bv: &BulkValues,
        d: f64,
    ) -> Vec<CoefficientPoint> {
        if self.homogeneous {
            // One point: the bulk averages.
            let point = (|| {
                let p = bv.pressure.filter(|&p| p > 0.0)?;
                let t = bv.temperature.filter(|&t| t > 0.0)?;
                let chi = bv.dissipation.filter(|&c| c > 0.0)?;
                let mu = bv.mu.filter(|&m| m != 0.0)?;
                let g = bv.shear_rate?;
                let kappa = bv
                    .temperature_derivative
                    .filter(|&dt| dt != 0.0)
                    .zip(bv.energy_flux)
                    .map(|(dt, q)| -q / dt);
                Some(CoefficientPoint {
                    phi: bv.phi?,
                    inertial_number: bv.inertial?,
                    relative_diffusion: bv.diffusion? / chi,
                    residual_ratio: (bv.residual?).abs() / chi,
                    fluidity_scaled: g / mu * d / t.sqrt(),
                    dissipation_scaled: chi * d / (p * t.sqrt()),
                    conductivity_scaled: kappa.map(|k| k * t.sqrt() / (p * d)),
                    temperature_gradient_ratio: bv
                        .temperature_derivative
                        .map_or(0.0, |x| x.abs() * d / t),
                    mu,
                    homogeneous: true,
                })
            })();
            return point.into_iter().collect();
        }
        profile
            .iter()
            .filter(|b| b.inside_gap)
            .filter_map(|b| {
                Some(CoefficientPoint {
                    phi: b.packing_fraction,
                    inertial_number: b.inertial_number.get()?,
                    relative_diffusion: b.relative_diffusion.get()?,
                    residual_ratio: (b.residual.get()? / b.dissipation).abs(),
                    fluidity_scaled: b.fluidity_scaled.get()?,
                    dissipation_scaled: b.dissipation_scaled.get()?,
                    conductivity_scaled: b.conductivity_scaled.get(),
                    temperature_gradient_ratio: b.temperature_gradient_ratio.get()?,
                    mu: b.friction.get()?,
                    homogeneous: false,
                })
            })
            .collect()
    }

    /// The last step seen (frames or thermo records).
    pub fn last_step(&self) -> Option<u64> {
        self.last_step
    }

    /// profiles.json of the current report (see [`crate::report::profiles`]);
    /// deterministic.
    pub fn profiles_json(&self) -> serde_json::Value {
        crate::report::profiles::profiles_json(&self.report())
    }
}

/// The delta-method errors of a bin's derived values (module
/// documentation): the gradient of each at the ensemble inputs, applied to
/// the blocked frame inputs (the caller blanks those of undefined values,
/// [`BinErrors::only_where_defined`]).
fn derived_errors(
    b: &BinProfile,
    all: &BlockCovariance<INPUTS>,
    local: &BlockCovariance<INPUTS>,
    d: f64,
) -> BinErrors {
    use Input::*;
    let mut e = BinErrors::default();
    let unit = |c: &BlockCovariance<INPUTS>, i: Input| {
        let mut g = [0.0; INPUTS];
        g[i as usize] = 1.0;
        c.std_error(&g)
    };
    // `se(k, powers)`: the delta-method error of the power product
    // `k Π x_i^{e_i}` of the inputs `x` blocked in the covariance (errors of
    // undefined values are blanked later: `BinErrors::only_where_defined`).
    if let Some(x) = inputs(b, true) {
        let se = |k, powers: &[(Input, f64)]| local.std_error(&power_gradient(&x, k, powers));
        e.grain_density = unit(local, Density);
        e.friction = se(1.0, &[(StressXy, 1.0), (Pressure, -1.0)]);
        e.scaled_temperature = se(1.0, &[(Density, 1.0), (Temperature, 1.0), (Pressure, -1.0)]);
        e.dissipation_scaled = se(
            d,
            &[(Dissipation, 1.0), (Pressure, -1.0), (Temperature, -0.5)],
        );
    }
    let Some(x) = inputs(b, false) else {
        return e;
    };
    let se = |k, powers: &[(Input, f64)]| all.std_error(&power_gradient(&x, k, powers));
    e.shear_rate = unit(all, ShearRate);
    e.temperature_derivative = unit(all, TemperatureDerivative);
    e.relative_diffusion = se(1.0, &[(Diffusion, 1.0), (Dissipation, -1.0)]);
    e.conductivity = se(-1.0, &[(Flux, 1.0), (TemperatureDerivative, -1.0)]);
    e.inertial_number = se(d, &[(ShearRate, 1.0), (Density, 0.5), (Pressure, -0.5)]);
    e.fluidity_scaled = se(
        d,
        &[
            (ShearRate, 1.0),
            (Pressure, 1.0),
            (StressXy, -1.0),
            (Temperature, -0.5),
        ],
    );
    e.conductivity_scaled = se(
        -1.0 / d,
        &[
            (Flux, 1.0),
            (TemperatureDerivative, -1.0),
            (Temperature, 0.5),
            (Pressure, -1.0),
        ],
    );
    let sign = x[TemperatureDerivative as usize].signum();
    e.temperature_gradient_ratio = se(
        d * sign,
        &[(TemperatureDerivative, 1.0), (Temperature, -1.0)],
    );
    e
}

fn end_name(e: &End) -> String {
    match e {
        End::Marker { step, reason } => format!("end-of-run at step {step} ({reason})"),
        End::PublisherLost { last_step } => match last_step {
            Some(s) => format!("publisher lost after step {s}"),
            None => "publisher lost".to_string(),
        },
        End::Stopped => "stopped".to_string(),
        End::EndOfFile { complete } => {
            if *complete {
                "end of recording".to_string()
            } else {
                "truncated recording".to_string()
            }
        }
    }
}

impl Consumer for Analysis {
    fn begin(&mut self, info: &RunInfo) -> anyhow::Result<()> {
        self.info = info.clone();
        Ok(())
    }

    fn frame(&mut self, frame: &Frame<'_>) -> anyhow::Result<Flow> {
        self.push_frame(frame)?;
        Ok(Flow::Continue)
    }

    fn thermo(&mut self, t: &ThermoRecord) -> anyhow::Result<Flow> {
        self.push_thermo(t);
        Ok(Flow::Continue)
    }

    fn finish(&mut self, end: &End, stats: &SourceStats) -> anyhow::Result<()> {
        self.end = Some(end.clone());
        self.counts.missed = stats.missed;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cg::{derive_profile, Grid, Primary};

    /// An error for every value (a struct literal without `..`: a new field
    /// breaks this test until it is listed).
    fn all_errors() -> BinErrors {
        let e = Some(1.0);
        BinErrors {
            packing_fraction: e,
            velocity: [e; 3],
            granular_temperature: e,
            pressure: e,
            stress: [e; 9],
            contact_stress: [e; 9],
            kinetic_stress: [e; 9],
            energy_flux: e,
            energy_flux_contact: e,
            energy_flux_kinetic: e,
            grain_density: e,
            shear_rate: e,
            temperature_derivative: e,
            dissipation: e,
            friction: e,
            production: e,
            diffusion: e,
            residual: e,
            relative_diffusion: e,
            conductivity: e,
            inertial_number: e,
            scaled_temperature: e,
            fluidity_scaled: e,
            dissipation_scaled: e,
            conductivity_scaled: e,
            temperature_gradient_ratio: e,
        }
    }

    #[test]
    fn errors_are_kept_exactly_where_the_value_is_defined() {
        // Each BinErrors field against the BinProfile field of the same
        // name, through their JSON: null value (or component) ⇒ null error,
        // number ⇒ the error kept. Empty bins (every derived value
        // undefined) and filled bins of a sheared profile.
        let grid = Grid::new(3, 1.0, 0.5, 0.0, 4.0, 1.0, true).unwrap();
        let n = grid.n_bins;
        let mut primary = vec![Primary::default(); n];
        for (b, p) in primary.iter_mut().enumerate().filter(|(b, _)| b % 4 != 0) {
            let y = grid.bin_centre(b);
            p.y = y;
            p.packing_fraction = 0.5;
            p.grain_density = Some(1.0);
            p.velocity = Some([0.1 * y, 0.0, 0.0]);
            p.granular_temperature = Some(1e-3 * (1.0 + y * y));
            p.contact_stress = [-1.0, 0.3, 0.0, 0.3, -1.0, 0.0, 0.0, 0.0, -1.0];
            p.dissipation = 1e-3;
            p.flux_contact = 1e-4 * y;
        }
        let (mut kept, mut blanked) = (0, 0);
        for b in derive_profile(&primary, &grid) {
            let v = serde_json::to_value(b).unwrap();
            let e = serde_json::to_value(all_errors().only_where_defined(&b)).unwrap();
            for (key, se) in e.as_object().unwrap() {
                let value = &v[key];
                assert!(
                    !value.is_null() || v.get(key).is_some(),
                    "{key}: no such value"
                );
                let pairs: Vec<(&serde_json::Value, &serde_json::Value)> = match (value, se) {
                    (serde_json::Value::Array(a), serde_json::Value::Array(s)) => {
                        a.iter().zip(s).collect()
                    }
                    _ => vec![(value, se)],
                };
                for (x, s) in pairs {
                    if x.is_null() {
                        assert!(s.is_null(), "{key} undefined at y = {} has se {s}", b.y);
                        blanked += 1;
                    } else {
                        assert_eq!(s.as_f64(), Some(1.0), "{key} defined at y = {}", b.y);
                        kept += 1;
                    }
                }
            }
        }
        assert!(kept > 0 && blanked > 0, "kept {kept}, blanked {blanked}");
    }

    /// Thermo records of a gravity-driven steady flow: the plates do no
    /// work, gravity's power (minus the rate of change of the potential
    /// energy) equals the dissipation rate. With the plates' power only, the
    /// imbalance would be −1 and the run never steady.
    #[test]
    fn a_flow_driven_by_gravity_alone_is_steady_from_the_thermo_records() {
        let mut a = Analysis::new(Settings::default());
        let (power, dt) = (2.5, 1e-3);
        for k in 0..40u64 {
            let time = (k * 100) as f64 * dt;
            let dissipated = power * time;
            a.push_thermo(&ThermoRecord {
                step: k * 100,
                time,
                gravitational: -1.0e4 - power * time,
                dissipated_dashpot: 0.4 * dissipated,
                dissipated_friction: 0.6 * dissipated,
                wall_power: 0.0,
                dissipation_rate: power,
                ..Default::default()
            });
        }
        let e = a.thermo_steady.imbalance().expect("samples in the window");
        // The interval rates are exact differences: Ė = 0 up to rounding of
        // the cumulative values (|Δ| ~ 1e-16 · 1e4 / 0.25 per interval).
        assert!(e.abs() < 1e-9, "imbalance {e}");
        assert!(a.thermo_steady.is_steady());
        // The first record has no interval: gravity's power is unknown
        // there and the sample is rejected, not read as Ė = −1.
        assert_eq!(a.thermo_steady.rejected(), 1);
        // Plate power and gravity's are reported apart.
        a.accepting = true;
        let t = |k: u64| (k * 100) as f64 * dt;
        a.push_thermo(&ThermoRecord {
            step: 4000,
            time: t(40),
            gravitational: -1.0e4 - power * t(40),
            dissipated_dashpot: 0.4 * power * t(40),
            dissipated_friction: 0.6 * power * t(40),
            ..Default::default()
        });
        let r = a.report();
        assert_eq!(r.wall_power_thermo, Some(0.0));
        let g = r.gravity_power_thermo.expect("one accepted interval");
        assert!((g - power).abs() < 1e-9 * power, "{g}");
    }
}
