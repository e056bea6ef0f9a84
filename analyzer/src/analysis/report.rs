//! What is reported: the [`Report`] (report.json, and the source of
//! profiles.json and the dashboard in [`crate::report`]) assembled from the
//! ensemble profile and the parts of the analysis that own each figure;
//! and the coefficient points handed to the fits (analyzer/README.md, Fits and the exponent r).

use super::acceptance::{Acceptance, Steadiness};
use super::bulk::{bulk_values, Bulk, BulkSeries, BulkValues, Convergence, PlateSums, ThermoSums};
use super::errors::{BinErrors, BinSeries};
use super::verdict::{steady_state, Family, SteadyState};
use crate::cg::{BinProfile, Grid};
use crate::fit::coefficients::{
    fit_coefficients, CoefficientPoint, CoefficientReport, FitSettings, ReferenceKind,
};
use crate::fit::points::RunPoint;
use crate::source::End;
use crate::stats::ensemble::Fluctuation;
use crate::stats::steady::energy_imbalance;
use serde::Serialize;

/// Frame counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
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
    /// The run's family (from the frames: plates, gravity, bottom plate).
    pub family: Option<Family>,
    /// The steady-state verdict (three criteria with their figures).
    pub steady_state: SteadyState,
    /// The points fed to the fits, with their errors.
    pub points: Vec<RunPoint>,
    /// Live coefficients and r (analyzer/README.md, Fits and the exponent r).
    pub coefficients: Option<CoefficientReport>,
    /// Per-bin ensemble profiles.
    pub profiles: Vec<BinProfile>,
    /// Per-bin standard errors, parallel to `profiles`.
    pub profile_errors: Vec<BinErrors>,
    /// How the stream ended, once it has.
    pub end: Option<String>,
}

/// What a report is assembled from: the run's description and the parts of
/// the analysis, borrowed.
pub(super) struct Parts<'a> {
    pub(super) run_id: &'a str,
    pub(super) dim: u32,
    pub(super) fluctuation: Fluctuation,
    pub(super) grid: Option<&'a Grid>,
    pub(super) homogeneous: bool,
    pub(super) counts: FrameCounts,
    pub(super) last_step: Option<u64>,
    pub(super) acceptance: &'a Acceptance,
    pub(super) bulk: &'a BulkSeries,
    pub(super) bins: &'a BinSeries,
    pub(super) thermo: &'a ThermoSums,
    pub(super) plates: &'a PlateSums,
    pub(super) convergence_targets: super::bulk::Targets,
    pub(super) end: Option<&'a End>,
    pub(super) family: Option<Family>,
    pub(super) fit: &'a FitSettings,
    /// Whether to compute the bins' error bars (`profile_errors`).
    pub(super) bin_errors: bool,
}

/// The report of the ensemble `profile` (empty before the grid is fixed or
/// an accepted frame).
pub(super) fn assemble(p: Parts<'_>, profile: Vec<BinProfile>) -> Report {
    let grid = p.grid;
    let d = grid.map_or(1.0, |g| g.mean_diameter);
    let bv = bulk_values(&profile, d);
    let bulk: Bulk = p.bulk.bulk(&bv, &profile);
    let inside: Vec<&BinProfile> = profile.iter().filter(|b| b.inside_gap).collect();
    let imbalance_ensemble = grid.and_then(|g| {
        let prod: Vec<f64> = inside
            .iter()
            .map(|b| b.production.get().unwrap_or(0.0))
            .collect();
        let x: Vec<f64> = inside.iter().map(|b| b.dissipation).collect();
        energy_imbalance(&prod, &x, g.bin_spacing)
    });
    let dissipation_total = grid
        .filter(|_| !profile.is_empty())
        .map(|g| profile.iter().map(|b| b.dissipation).sum::<f64>() * g.bin_spacing * g.plane_size);
    let profile_errors = if p.bin_errors {
        p.bins.errors(&profile, d)
    } else {
        Vec::new()
    };
    let points = if profile.is_empty() {
        Vec::new()
    } else {
        run_points(p.homogeneous, &profile, &profile_errors, &bv, &bulk, d)
    };
    let coefficients = (!profile.is_empty()).then(|| {
        let fit_points: Vec<CoefficientPoint> =
            points.iter().map(RunPoint::coefficient_point).collect();
        let mut c = fit_coefficients(&fit_points, p.fit);
        if let Some(r) = c.reference.as_mut() {
            if r.kind == ReferenceKind::Homogeneous {
                r.source = format!("homogeneous run {}", p.run_id);
            }
        }
        c
    });
    let used = p.counts.used;
    let plates = grid
        .filter(|_| used > 0)
        .map(|g| p.plates.stresses(used, g.plane_size));
    let thermo = p.thermo.means();
    let steady: Steadiness = p.acceptance.steadiness(imbalance_ensemble);
    let convergence: Convergence = p
        .bulk
        .convergence(&bv, &p.bulk.drifts(), p.convergence_targets);
    let pressure_mismatch = grid.and_then(|g| p.plates.pressure_mismatch(used, g.plane_size));
    let steady_state = steady_state(&convergence, &bulk, &steady, pressure_mismatch);
    Report {
        run_id: p.run_id.to_string(),
        dim: p.dim,
        fluctuation: p.fluctuation,
        mean_diameter: grid.map(|g| g.mean_diameter),
        bin_spacing: grid.map(|g| g.bin_spacing),
        plane_size: grid.map(|g| g.plane_size),
        homogeneous: p.homogeneous,
        frames: p.counts,
        last_step: p.last_step,
        steady,
        bulk,
        dissipation_total,
        plate_stress_xy: plates.map(|s| s.0),
        plate_stress_yy: plates.map(|s| s.1),
        dissipation_rate_thermo: thermo.map(|r| r.dissipation),
        wall_power_thermo: thermo.map(|r| r.wall),
        gravity_power_thermo: thermo.map(|r| r.gravity),
        convergence,
        family: p.family,
        steady_state,
        points,
        coefficients,
        profiles: profile,
        profile_errors,
        end: p.end.map(end_name),
    }
}

/// The points of the coefficient fits with their errors: one, the bulk
/// values `bv`, for homogeneous shear (errors: the bulk estimates' for `φ`,
/// `μ`, `I`, `Θ` and `|R|/χ`, the others unknown); else every bin inside
/// the gap with all inputs defined (errors: the bin's, `|R|/χ` from that of
/// `R` over `χ`).
fn run_points(
    homogeneous: bool,
    profile: &[BinProfile],
    errors: &[BinErrors],
    bv: &BulkValues,
    bulk: &Bulk,
    d: f64,
) -> Vec<RunPoint> {
    if homogeneous {
        let Some(point) = homogeneous_point(bv, d) else {
            return Vec::new();
        };
        let mut rp = RunPoint::new(&point, None, bulk.scaled_temperature.value);
        rp.phi_se = bulk.packing_fraction.se;
        rp.mu_se = bulk.friction.se;
        rp.inertial_number_se = bulk.inertial_number.se;
        rp.scaled_temperature_se = bulk.scaled_temperature.se;
        rp.residual_ratio_se = bulk
            .residual
            .se
            .zip(bv.dissipation.filter(|&c| c > 0.0))
            .map(|(s, c)| s / c);
        return vec![rp];
    }
    let none = BinErrors::default();
    profile
        .iter()
        .enumerate()
        .filter(|(_, b)| b.inside_gap)
        .filter_map(|(k, b)| {
            let point = bin_point(b)?;
            let e = errors.get(k).unwrap_or(&none);
            let mut rp = RunPoint::new(&point, Some(b.y), b.scaled_temperature.get());
            rp.phi_se = e.packing_fraction;
            rp.inertial_number_se = e.inertial_number;
            rp.alpha_se = e.relative_diffusion;
            let over_chi = |se: Option<f64>| {
                se.filter(|_| b.dissipation > 0.0)
                    .map(|s| s / b.dissipation)
            };
            rp.residual_ratio_se = over_chi(e.residual);
            rp.closed_residual_ratio_se = over_chi(e.residual_closed);
            rp.fluidity_scaled_se = e.fluidity_scaled;
            rp.dissipation_scaled_se = e.dissipation_scaled;
            rp.conductivity_scaled_se = e
                .conductivity_scaled
                .filter(|_| point.conductivity_scaled.is_some());
            rp.mu_se = e.friction;
            rp.scaled_temperature_se = e.scaled_temperature;
            rp.temperature_gradient_ratio_se = e.temperature_gradient_ratio;
            Some(rp)
        })
        .collect()
}

/// A bin's point, when all its fit inputs are defined.
fn bin_point(b: &BinProfile) -> Option<CoefficientPoint> {
    Some(CoefficientPoint {
        phi: b.packing_fraction,
        inertial_number: b.inertial_number.get()?,
        relative_diffusion: b.relative_diffusion.get()?,
        residual_ratio: (b.residual.get()? / b.dissipation).abs(),
        closed_residual_ratio: (b.residual_closed.get()? / b.dissipation).abs(),
        fluidity_scaled: b.fluidity_scaled.get()?,
        dissipation_scaled: b.dissipation_scaled.get()?,
        conductivity_scaled: b.conductivity_scaled.get(),
        temperature_gradient_ratio: b.temperature_gradient_ratio.get()?,
        mu: b.friction.get()?,
        homogeneous: false,
    })
}

/// A homogeneous run's one point: the bulk values `bv`.
fn homogeneous_point(bv: &BulkValues, d: f64) -> Option<CoefficientPoint> {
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
        // Homogeneous shear has no gradients: D vanishes identically and
        // α = 0 (the paper's homogeneous α₁ = 0.0). The measured bulk D is
        // sampling noise about 0, negative half the time, and the
        // 0 ≤ α ≤ 1 filter would then drop the run's only point.
        relative_diffusion: 0.0,
        residual_ratio: (bv.residual?).abs() / chi,
        closed_residual_ratio: (bv.residual_closed?).abs() / chi,
        fluidity_scaled: g / mu * d / t.sqrt(),
        dissipation_scaled: chi * d / (p * t.sqrt()),
        conductivity_scaled: kappa.map(|k| k * t.sqrt() / (p * d)),
        temperature_gradient_ratio: bv.temperature_derivative.map_or(0.0, |x| x.abs() * d / t),
        mu,
        homogeneous: true,
    })
}

/// How a stream ended, in words.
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
