//! The streaming analysis: a frame consumer that coarse-grains, averages and
//! reports (issue 4).
//!
//! Per frame: the grid is fixed from the first frame with free grains
//! ([`Grid::from_frame`](crate::cg::Grid::from_frame)); the frame is coarse-grained by
//! [`Ensemble::process`](crate::stats::ensemble::Ensemble::process), which returns the frame's own profile; that profile
//! feeds the steady-state detector and, for accepted frames, the per-frame
//! time series behind the error bars. Accepted frames are folded into the
//! exact ensemble totals; transient frames are counted, never mixed in.
//!
//! # Steady state (analyzer/README.md, Steady state) and the automatic start
//! Two imbalances `Ė`: from the thermo records (wall power against the
//! dissipation rate, [`SteadyDetector`](crate::stats::steady::SteadyDetector)) and from the profiles (the frames'
//! `∫P dy` against `∫χ dy`, through a second [`SteadyDetector`](crate::stats::steady::SteadyDetector); the report
//! also gives [`energy_imbalance`](crate::stats::steady::energy_imbalance) of the ensemble profiles). With
//! [`StartPolicy::Auto`] a frame is accepted once, as of the data received
//! *before* the frame,
//! 1. the detector says steady (analyzer/README.md, Steady state, unchanged): the thermo-based one
//!    when any thermo record arrived, else the profile-based one; and
//! 2. a pressure servo on the top plate has settled ([`ServoSettling`](crate::stats::steady::ServoSettling)):
//!    the mean top-plate pressure over the trailing
//!    [`Settings::servo_window_steps`] (10 000) steps, exact from the gap's
//!    change through simulator/README.md, Scenes servo law, is within
//!    [`Settings::servo_tolerance`] (10 %) of the imposed `P`, from the frame
//!    headers.
//!
//! The second condition is ours, not analyzer/README.md, Steady state: the energy balance is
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
//! The bulk is the middle half of the gap ([`Grid::is_bulk`](crate::cg::Grid::is_bulk)). Bulk values of
//! the ensemble profile: `φ`, `T`, `ρ`, `p`, `σ_xy`, `γ̇`, `χ`, `R` are averaged
//! over the bulk bins (defined values only), then `μ = σ_xy/p`,
//! `I = γ̇ d̄ √(ρ/p)`, `Θ = ρT/p`. The same bulk values are formed for every
//! accepted frame from its own profile (frame fluctuations: the ensemble mean
//! is not final while streaming) and pushed into [`BlockAverager`](crate::stats::block::BlockAverager)s, whose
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
//!   blocked together ([`BlockCovariance`](crate::stats::block::BlockCovariance)); each ratio is a power product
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
//! kept as block means ([`HalfSeries`](crate::stats::drift::HalfSeries):
//! every frame up to 4096, then blocks of 2, 4, ... frames, under 0.6 MB
//! each however long the run) and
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
//! bulk values) marked homogeneous, which [`fit_coefficients`](crate::fit::coefficients::fit_coefficients) reports as
//! insufficient data. Otherwise every bin inside the gap with all inputs
//! defined is a point; analyzer/README.md, Fits and the exponent r filters are applied by the fit.
//! The points go into the report with their errors (profiles.json's
//! `points`), and the fit takes the [`FitSettings`] set with
//! [`Analysis::set_fit_settings`] (a given reference `μ₀`, `φ₀`). The
//! report also carries the run's [`Family`] and its [`SteadyState`]
//! verdict (`verdict`).
//!
//! # Modules
//! `acceptance` decides which frames enter the ensemble, `verdict` names
//! the family and judges the steady state, `bulk` keeps
//! the bulk series, their convergence and the thermo and plate sums,
//! `errors` the per-bin error bars, `report` assembles the [`Report`];
//! [`Analysis`] here feeds them frame by frame.

mod acceptance;
mod bulk;
mod errors;
mod report;
mod verdict;

pub use crate::stats::ensemble::Fluctuation;
pub use acceptance::{StartPolicy, Steadiness};
pub use bulk::{Bulk, Convergence, Estimate, Targets};
pub use errors::BinErrors;
pub use report::{FrameCounts, Report};
pub use verdict::{Criterion, Family, SteadyState, STEADY_PRESSURE_MISMATCH, STEADY_RESIDUAL_RMS};

use crate::cg::{derive_profile, BinProfile, Grid, GridError};
use crate::fit::coefficients::FitSettings;
use crate::source::{Consumer, End, Flow, Frame, RunInfo, SourceStats};
use crate::stats::ensemble::{Ensemble, EnsembleError};
use crate::stats::steady::{
    DEFAULT_SERVO_TOLERANCE, DEFAULT_SERVO_WINDOW_STEPS, DEFAULT_THRESHOLD,
};
use acceptance::Acceptance;
use bulk::{bulk_values, BulkSeries, PlateSums, ThermoSums};
use errors::BinSeries;
use grainflow_schemas::records::kind;
use grainflow_schemas::ThermoRecord;
use serde::Serialize;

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
    /// Threshold on `|Ė|` (default 0.1, analyzer/README.md, Steady state).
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
            steady_threshold: DEFAULT_THRESHOLD,
            servo_window_steps: DEFAULT_SERVO_WINDOW_STEPS,
            servo_tolerance: DEFAULT_SERVO_TOLERANCE,
        }
    }
}

/// Why a frame could not be analysed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    /// The grid could not be fixed from the frame.
    #[error(transparent)]
    Grid(#[from] GridError),
    /// The ensemble refused the frame.
    #[error(transparent)]
    Ensemble(#[from] EnsembleError),
}

/// The frame consumer: coarse-grains each frame, feeds the acceptance
/// test, and folds accepted frames into the ensemble and the series behind
/// the error bars.
#[derive(Debug)]
pub struct Analysis {
    settings: Settings,
    info: RunInfo,
    ensemble: Option<Ensemble>,
    bins: BinSeries,
    run: Accumulated,
    end: Option<End>,
    /// The settings of the live coefficient fits (a given reference).
    fit: FitSettings,
}

/// What the analysis accumulates besides the ensemble and the bins' error
/// series: plain data, kept whole in a checkpoint ([`AnalysisState`]).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct Accumulated {
    counts: FrameCounts,
    /// Dimension (0 before the grid is fixed).
    dim: u32,
    /// Homogeneous shear (no gravity, plates), from the first frame.
    homogeneous: bool,
    last_step: Option<u64>,
    acceptance: Acceptance,
    bulk: BulkSeries,
    thermo: ThermoSums,
    plates: PlateSums,
    /// Plates and gravity from the first frame with free grains.
    scene: Option<(bool, [f64; 3])>,
    /// Whether the bottom plate moved in any frame.
    bottom_moving: bool,
}

impl Analysis {
    /// A new analysis.
    pub fn new(settings: Settings) -> Self {
        Self {
            settings,
            info: RunInfo::default(),
            ensemble: None,
            bins: BinSeries::default(),
            run: Accumulated {
                counts: FrameCounts::default(),
                dim: 0,
                homogeneous: false,
                last_step: None,
                acceptance: Acceptance::new(
                    settings.start,
                    settings.steady_threshold,
                    settings.servo_window_steps,
                    settings.servo_tolerance,
                ),
                bulk: BulkSeries::default(),
                thermo: ThermoSums::default(),
                plates: PlateSums::default(),
                scene: None,
                bottom_moving: false,
            },
            end: None,
            fit: FitSettings::default(),
        }
    }

    /// The settings of the live coefficient fits (default
    /// [`FitSettings::default`]; a given reference goes here).
    pub fn set_fit_settings(&mut self, fit: FitSettings) {
        self.fit = fit;
    }

    /// The settings of the live coefficient fits.
    pub fn fit_settings(&self) -> &FitSettings {
        &self.fit
    }

    /// The run's family, once a frame fixed the grid.
    pub fn family(&self) -> Option<Family> {
        self.run
            .scene
            .map(|(plates, g)| Family::classify(plates, g, self.run.bottom_moving))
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

    /// Fixes the grid from `frame` unless it is fixed; `false` if the frame
    /// has no free grain (the grid waits for a later frame).
    fn fix_grid(&mut self, frame: &Frame<'_>) -> Result<bool, AnalysisError> {
        if self.ensemble.is_some() {
            return Ok(true);
        }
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
                self.run.dim = grid.dim;
                self.run.homogeneous =
                    grid.plates && frame.header.gravity.iter().all(|&g| g == 0.0);
                self.run.scene = Some((grid.plates, frame.header.gravity));
                self.bins = BinSeries::new(grid.n_bins);
                self.ensemble = Some(Ensemble::new(grid, rmax));
                Ok(true)
            }
            Err(GridError::NoFreeGrains { .. }) => Ok(false),
            Err(e) => Err(e.into()),
        }
    }

    /// Coarse-grains one frame (the body of [`Consumer::frame`]).
    pub fn push_frame(&mut self, frame: &Frame<'_>) -> Result<(), AnalysisError> {
        self.run.counts.received += 1;
        self.run.last_step = Some(
            self.run
                .last_step
                .map_or(frame.header.step, |s| s.max(frame.header.step)),
        );
        if frame.header.bottom_velocity.iter().any(|&v| v != 0.0) {
            self.run.bottom_moving = true;
        }
        if !self.fix_grid(frame)? {
            self.run.counts.unusable += 1;
            return Ok(());
        }
        let accept = self
            .run
            .acceptance
            .accepts(frame, self.run.counts.thermo > 0);
        let ens = self.ensemble.as_mut().expect("grid fixed above");
        ens.process(frame, accept)?;
        let grid = ens.grid();
        let profile = derive_profile(ens.frame_primary(), grid);
        self.run.counts.unknown_contacts += ens.grain_terms().unknown_contacts;
        self.run.acceptance.observe_frame(frame, &profile, grid);
        if !accept {
            self.run.counts.transient += 1;
            return Ok(());
        }
        self.run.acceptance.latch(frame.header.step);
        self.run.counts.used += 1;
        self.run.plates.push(frame.header);
        self.run
            .bulk
            .push(&bulk_values(&profile, grid.mean_diameter));
        self.bins.push(&profile);
        Ok(())
    }

    /// Takes one thermo record (the body of [`Consumer::thermo`]).
    pub fn push_thermo(&mut self, t: &ThermoRecord) {
        self.run.counts.thermo += 1;
        self.run.last_step = Some(self.run.last_step.map_or(t.step, |s| s.max(t.step)));
        let rates = self.run.thermo.push(t, self.run.acceptance.is_accepting());
        // The energy put in is the plates' work and gravity's: a chute,
        // driven by gravity alone, has no wall power at all.
        self.run
            .acceptance
            .observe_thermo(t.step, rates.wall + rates.gravity, rates.dissipation);
    }

    /// Whether bulk `μ`, `T` and the residual meet their error targets and
    /// the run is stationary.
    ///
    /// Called on every frame by `--stop-when-converged`: the conditions that
    /// need no ensemble profile (stationarity, error bars available) are
    /// tested first, and the profile is built only when they hold.
    pub fn is_converged(&self) -> bool {
        let drifts = self.run.bulk.drifts();
        let targets = self.settings.targets;
        if !(BulkSeries::is_stationary(&drifts, targets.drift_z) && self.run.bulk.has_errors()) {
            return false;
        }
        let d = self.grid().map_or(1.0, |g| g.mean_diameter);
        self.run
            .bulk
            .convergence(&bulk_values(&self.ensemble_profile(), d), &drifts, targets)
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

    /// The current report. It first adds the frames the error series hold
    /// back (no change to any result), so that it reads them in place.
    pub fn report(&mut self) -> Report {
        self.bins.settle();
        self.report_in(true)
    }

    /// The current report without the bins' error bars (`profile_errors`
    /// empty, the points' `_se` unknown), which take most of a report's
    /// time: what the dashboard line shows needs none of them (its bulk
    /// errors, fits and steadiness are the full report's, to the bit).
    pub fn dashboard_report(&self) -> Report {
        self.report_in(false)
    }

    fn report_in(&self, bin_errors: bool) -> Report {
        let parts = report::Parts {
            run_id: &self.info.run_id,
            dim: self.run.dim,
            fluctuation: self.settings.fluctuation,
            grid: self.grid(),
            homogeneous: self.run.homogeneous,
            counts: self.run.counts,
            last_step: self.run.last_step,
            acceptance: &self.run.acceptance,
            bulk: &self.run.bulk,
            bins: &self.bins,
            thermo: &self.run.thermo,
            plates: &self.run.plates,
            convergence_targets: self.settings.targets,
            end: self.end.as_ref(),
            family: self.family(),
            fit: &self.fit,
            bin_errors,
        };
        report::assemble(parts, self.ensemble_profile())
    }

    /// The last step seen (frames or thermo records).
    pub fn last_step(&self) -> Option<u64> {
        self.run.last_step
    }

    /// Everything the analysis has accumulated (a checkpoint's part): an
    /// analysis [restored](Self::restore) from it and fed the same later
    /// frames and thermo records reports what this one would, to the bit.
    pub fn snapshot(&self) -> AnalysisState {
        AnalysisState {
            settings: settings_key(&self.settings, &self.fit),
            ensemble: self.ensemble.as_ref().map(Ensemble::snapshot),
            bins: self.bins.snapshot(),
            run: self.run.clone(),
        }
    }

    /// The analysis of a [`snapshot`](Self::snapshot), with these settings
    /// and fit settings, which must be those it was made with.
    ///
    /// # Errors
    /// Other settings than the snapshot's (naming both), or a damaged state.
    pub fn restore(
        settings: Settings,
        fit: FitSettings,
        state: AnalysisState,
    ) -> Result<Self, String> {
        let ours = settings_key(&settings, &fit);
        if ours != state.settings {
            return Err(format!(
                "made with other analysis settings ({}) than these ({ours}): resume with the options it was made with",
                state.settings
            ));
        }
        let mut a = Self::new(settings);
        a.fit = fit;
        a.ensemble = state.ensemble.map(Ensemble::restore).transpose()?;
        a.bins = BinSeries::restore(state.bins)?;
        a.run = state.run;
        Ok(a)
    }
}

/// The settings a snapshot records, to refuse a resume with others.
fn settings_key(settings: &Settings, fit: &FitSettings) -> String {
    format!(
        "{}; fit {}",
        serde_json::to_string(settings).unwrap_or_default(),
        serde_json::to_string(fit).unwrap_or_default()
    )
}

/// What [`Analysis::snapshot`] keeps.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct AnalysisState {
    settings: String,
    ensemble: Option<crate::stats::ensemble::EnsembleState>,
    bins: errors::BinSeriesState,
    run: Accumulated,
}

impl Consumer for Analysis {
    type Error = AnalysisError;

    fn begin(&mut self, info: &RunInfo) -> Result<(), AnalysisError> {
        self.info = info.clone();
        Ok(())
    }

    fn frame(&mut self, frame: &Frame<'_>) -> Result<Flow, AnalysisError> {
        self.push_frame(frame)?;
        Ok(Flow::Continue)
    }

    fn thermo(&mut self, t: &ThermoRecord) -> Result<Flow, AnalysisError> {
        self.push_thermo(t);
        Ok(Flow::Continue)
    }

    fn finish(&mut self, end: &End, stats: &SourceStats) -> Result<(), AnalysisError> {
        self.end = Some(end.clone());
        self.run.counts.missed = stats.missed;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let e = a
            .run
            .acceptance
            .thermo_steady
            .imbalance()
            .expect("samples in the window");
        // The interval rates are exact differences: Ė = 0 up to rounding of
        // the cumulative values (|Δ| ~ 1e-16 · 1e4 / 0.25 per interval).
        assert!(e.abs() < 1e-9, "imbalance {e}");
        assert!(a.run.acceptance.thermo_steady.is_steady());
        // The first record has no interval: gravity's power is unknown
        // there and the sample is rejected, not read as Ė = −1.
        assert_eq!(a.run.acceptance.thermo_steady.rejected(), 1);
        // Plate power and gravity's are reported apart.
        a.run.acceptance.latch(0);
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
