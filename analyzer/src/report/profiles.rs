//! profiles.json: `{bins: [...], points: [...], summary: {...}}` (issue 4,
//! "Reporting"; the points and the summary's `family` and `steady_state`,
//! issue 22).
//!
//! `points` are exactly the points the run feeds to the fits
//! ([`RunPoint`]: one per inside-gap bin with its fit inputs defined, or a
//! homogeneous run's one bulk point), with their standard errors.
//!
//! Every bin is an object with `y`, `inside_gap`, `bulk`, the fields `phi`,
//! `u` (three components), `T`, `p`, `sigma`, `sigma_con`, `sigma_kin` (nine
//! components each, row-major `σ_ij`, `i` the force component), `q_y` (with
//! `q_y_contact`, `q_y_kinetic`), `omega` (the mean spin, three
//! components), `q_y_spin` (the spin part of the contact energy flux, not in
//! `q_y`), `chi`, `rho`, `shear_rate`, `dT_dy`,
//! `production`, `diffusion`, `residual`, `diffusion_spin`,
//! `residual_closed` (`residual + diffusion_spin`), `alpha`, `kappa`, `mu`, `I`,
//! `Theta`, `gd_sqrtT`, `X`, `K`, `grad_T_ratio`. Each scalar field `f` comes
//! with `f_se`, its block-averaged standard error from the accepted frames'
//! own profiles: for the fields and `production`, `diffusion`, `residual`
//! the blocking error of the frame values; for the ratios `alpha`, `kappa`,
//! `mu`, `I`, `Theta`, `gd_sqrtT`, `X`, `K`, `grad_T_ratio` the delta-method
//! error (their inputs blocked together, see [`crate::analysis`]). `f_se`
//! is `null` where `f` is undefined or fewer than 32 frames gave the
//! inputs; the vectors and tensors `u`, `sigma`, `sigma_con`, `sigma_kin`
//! have one error per component (`u_se`, `sigma_se`, …). An
//! undefined value is `null` with `f_reason`. No NaN is ever written. Keys are sorted (serde_json's map), numbers are shortest
//! round-trip decimals, so the same report gives the same bytes.
//!
//! The file is typed: `BinEntry` per bin and `Summary`, serialised
//! through a [`serde_json::Value`], whose map sorts the keys (also those of
//! the nested `convergence` and `fits`), whatever the order of the fields.

use crate::analysis::{BinErrors, Convergence, Fluctuation, Report, SteadyState};
use crate::cg::BinProfile;
use crate::fit::coefficients::CoefficientReport;
use crate::fit::points::RunPoint;
use serde::Serialize;
use serde_json::Value as Json;

/// A number of profiles.json: `null` for none, and for NaN or infinity.
type Num = Option<f64>;

fn num(x: f64) -> Num {
    x.is_finite().then_some(x)
}

fn opt(x: Option<f64>) -> Num {
    x.and_then(num)
}

/// One bin of profiles.json.
#[derive(Serialize)]
struct BinEntry {
    /// `y`, the bin centre.
    y: Num,
    /// Whether the bin lies inside the gap.
    inside_gap: bool,
    /// Whether the bin is in the bulk.
    bulk: bool,
    /// `⟨u⟩`.
    u: [Num; 3],
    /// Why `u` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    u_reason: Option<&'static str>,
    /// Errors of `u`.
    u_se: [Num; 3],
    /// `σ`, row-major.
    sigma: [Num; 9],
    /// Errors of `σ`.
    sigma_se: [Num; 9],
    /// `σ^con`, row-major.
    sigma_con: [Num; 9],
    /// Errors of `σ^con`.
    sigma_con_se: [Num; 9],
    /// `σ^kin`, row-major.
    sigma_kin: [Num; 9],
    /// Errors of `σ^kin`.
    sigma_kin_se: [Num; 9],
    /// `phi`.
    phi: Num,
    /// Error of `phi`.
    phi_se: Num,
    /// `T`.
    #[serde(rename = "T")]
    temperature: Num,
    /// Why `T` is undefined.
    #[serde(rename = "T_reason", skip_serializing_if = "Option::is_none")]
    temperature_reason: Option<&'static str>,
    /// Error of `T`.
    #[serde(rename = "T_se")]
    temperature_se: Num,
    /// `p`.
    p: Num,
    /// Error of `p`.
    p_se: Num,
    /// `q_y`.
    q_y: Num,
    /// Error of `q_y`.
    q_y_se: Num,
    /// `q_y_contact`.
    q_y_contact: Num,
    /// Error of `q_y_contact`.
    q_y_contact_se: Num,
    /// `q_y_kinetic`.
    q_y_kinetic: Num,
    /// Error of `q_y_kinetic`.
    q_y_kinetic_se: Num,
    /// `omega`: the mean spin `⟨ω⟩`.
    omega: [Num; 3],
    /// Errors of `omega`.
    omega_se: [Num; 3],
    /// `q_y_spin`: the spin part of the contact energy flux (not in `q_y`).
    q_y_spin: Num,
    /// Error of `q_y_spin`.
    q_y_spin_se: Num,
    /// `chi`.
    chi: Num,
    /// Error of `chi`.
    chi_se: Num,
    /// `rho`.
    rho: Num,
    /// Why `rho` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    rho_reason: Option<&'static str>,
    /// Error of `rho`.
    rho_se: Num,
    /// `shear_rate`.
    shear_rate: Num,
    /// Why `shear_rate` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    shear_rate_reason: Option<&'static str>,
    /// Error of `shear_rate`.
    shear_rate_se: Num,
    /// `dT_dy`.
    #[serde(rename = "dT_dy")]
    dt_dy: Num,
    /// Why `dT_dy` is undefined.
    #[serde(rename = "dT_dy_reason", skip_serializing_if = "Option::is_none")]
    dt_dy_reason: Option<&'static str>,
    /// Error of `dT_dy`.
    #[serde(rename = "dT_dy_se")]
    dt_dy_se: Num,
    /// `production`.
    production: Num,
    /// Why `production` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    production_reason: Option<&'static str>,
    /// Error of `production`.
    production_se: Num,
    /// `diffusion`.
    diffusion: Num,
    /// Why `diffusion` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    diffusion_reason: Option<&'static str>,
    /// Error of `diffusion`.
    diffusion_se: Num,
    /// `residual`.
    residual: Num,
    /// Why `residual` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    residual_reason: Option<&'static str>,
    /// Error of `residual`.
    residual_se: Num,
    /// `diffusion_spin = −d q_y_spin/dy`.
    diffusion_spin: Num,
    /// Why `diffusion_spin` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    diffusion_spin_reason: Option<&'static str>,
    /// Error of `diffusion_spin`.
    diffusion_spin_se: Num,
    /// `residual_closed = residual + diffusion_spin`.
    residual_closed: Num,
    /// Why `residual_closed` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    residual_closed_reason: Option<&'static str>,
    /// Error of `residual_closed`.
    residual_closed_se: Num,
    /// `alpha`.
    alpha: Num,
    /// Why `alpha` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    alpha_reason: Option<&'static str>,
    /// Error of `alpha`.
    alpha_se: Num,
    /// `kappa`.
    kappa: Num,
    /// Why `kappa` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    kappa_reason: Option<&'static str>,
    /// Error of `kappa`.
    kappa_se: Num,
    /// `mu`.
    mu: Num,
    /// Why `mu` is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    mu_reason: Option<&'static str>,
    /// Error of `mu`.
    mu_se: Num,
    /// `I`.
    #[serde(rename = "I")]
    inertial: Num,
    /// Why `I` is undefined.
    #[serde(rename = "I_reason", skip_serializing_if = "Option::is_none")]
    inertial_reason: Option<&'static str>,
    /// Error of `I`.
    #[serde(rename = "I_se")]
    inertial_se: Num,
    /// `Theta`.
    #[serde(rename = "Theta")]
    theta: Num,
    /// Why `Theta` is undefined.
    #[serde(rename = "Theta_reason", skip_serializing_if = "Option::is_none")]
    theta_reason: Option<&'static str>,
    /// Error of `Theta`.
    #[serde(rename = "Theta_se")]
    theta_se: Num,
    /// `gd_sqrtT`.
    #[serde(rename = "gd_sqrtT")]
    gd_sqrt_t: Num,
    /// Why `gd_sqrtT` is undefined.
    #[serde(rename = "gd_sqrtT_reason", skip_serializing_if = "Option::is_none")]
    gd_sqrt_t_reason: Option<&'static str>,
    /// Error of `gd_sqrtT`.
    #[serde(rename = "gd_sqrtT_se")]
    gd_sqrt_t_se: Num,
    /// `X`.
    #[serde(rename = "X")]
    x: Num,
    /// Why `X` is undefined.
    #[serde(rename = "X_reason", skip_serializing_if = "Option::is_none")]
    x_reason: Option<&'static str>,
    /// Error of `X`.
    #[serde(rename = "X_se")]
    x_se: Num,
    /// `K`.
    #[serde(rename = "K")]
    k: Num,
    /// Why `K` is undefined.
    #[serde(rename = "K_reason", skip_serializing_if = "Option::is_none")]
    k_reason: Option<&'static str>,
    /// Error of `K`.
    #[serde(rename = "K_se")]
    k_se: Num,
    /// `grad_T_ratio`.
    #[serde(rename = "grad_T_ratio")]
    grad_t_ratio: Num,
    /// Why `grad_T_ratio` is undefined.
    #[serde(
        rename = "grad_T_ratio_reason",
        skip_serializing_if = "Option::is_none"
    )]
    grad_t_ratio_reason: Option<&'static str>,
    /// Error of `grad_T_ratio`.
    #[serde(rename = "grad_T_ratio_se")]
    grad_t_ratio_se: Num,
}

/// The entry of bin `b` with its errors `e` (already none where a value
/// is undefined: [`BinErrors::only_where_defined`]).
fn bin_entry(b: &BinProfile, e: &BinErrors) -> BinEntry {
    BinEntry {
        y: num(b.y),
        inside_gap: b.inside_gap,
        bulk: b.bulk,
        u: b.velocity.map(|v| opt(v.get())),
        u_reason: b.velocity[0].reason(),
        u_se: e.velocity.map(opt),
        sigma: b.stress.map(num),
        sigma_se: e.stress.map(opt),
        sigma_con: b.contact_stress.map(num),
        sigma_con_se: e.contact_stress.map(opt),
        sigma_kin: b.kinetic_stress.map(num),
        sigma_kin_se: e.kinetic_stress.map(opt),
        phi: num(b.packing_fraction),
        phi_se: opt(e.packing_fraction),
        temperature: opt(b.granular_temperature.get()),
        temperature_reason: b.granular_temperature.reason(),
        temperature_se: opt(e.granular_temperature),
        p: num(b.pressure),
        p_se: opt(e.pressure),
        q_y: num(b.energy_flux),
        q_y_se: opt(e.energy_flux),
        q_y_contact: num(b.energy_flux_contact),
        q_y_contact_se: opt(e.energy_flux_contact),
        q_y_kinetic: num(b.energy_flux_kinetic),
        q_y_kinetic_se: opt(e.energy_flux_kinetic),
        omega: b.spin.map(|v| opt(v.get())),
        omega_se: e.spin.map(opt),
        q_y_spin: num(b.energy_flux_spin),
        q_y_spin_se: opt(e.energy_flux_spin),
        chi: num(b.dissipation),
        chi_se: opt(e.dissipation),
        rho: opt(b.grain_density.get()),
        rho_reason: b.grain_density.reason(),
        rho_se: opt(e.grain_density),
        shear_rate: opt(b.shear_rate.get()),
        shear_rate_reason: b.shear_rate.reason(),
        shear_rate_se: opt(e.shear_rate),
        dt_dy: opt(b.temperature_derivative.get()),
        dt_dy_reason: b.temperature_derivative.reason(),
        dt_dy_se: opt(e.temperature_derivative),
        production: opt(b.production.get()),
        production_reason: b.production.reason(),
        production_se: opt(e.production),
        diffusion: opt(b.diffusion.get()),
        diffusion_reason: b.diffusion.reason(),
        diffusion_se: opt(e.diffusion),
        residual: opt(b.residual.get()),
        residual_reason: b.residual.reason(),
        residual_se: opt(e.residual),
        diffusion_spin: opt(b.spin_diffusion.get()),
        diffusion_spin_reason: b.spin_diffusion.reason(),
        diffusion_spin_se: opt(e.spin_diffusion),
        residual_closed: opt(b.residual_closed.get()),
        residual_closed_reason: b.residual_closed.reason(),
        residual_closed_se: opt(e.residual_closed),
        alpha: opt(b.relative_diffusion.get()),
        alpha_reason: b.relative_diffusion.reason(),
        alpha_se: opt(e.relative_diffusion),
        kappa: opt(b.conductivity.get()),
        kappa_reason: b.conductivity.reason(),
        kappa_se: opt(e.conductivity),
        mu: opt(b.friction.get()),
        mu_reason: b.friction.reason(),
        mu_se: opt(e.friction),
        inertial: opt(b.inertial_number.get()),
        inertial_reason: b.inertial_number.reason(),
        inertial_se: opt(e.inertial_number),
        theta: opt(b.scaled_temperature.get()),
        theta_reason: b.scaled_temperature.reason(),
        theta_se: opt(e.scaled_temperature),
        gd_sqrt_t: opt(b.fluidity_scaled.get()),
        gd_sqrt_t_reason: b.fluidity_scaled.reason(),
        gd_sqrt_t_se: opt(e.fluidity_scaled),
        x: opt(b.dissipation_scaled.get()),
        x_reason: b.dissipation_scaled.reason(),
        x_se: opt(e.dissipation_scaled),
        k: opt(b.conductivity_scaled.get()),
        k_reason: b.conductivity_scaled.reason(),
        k_se: opt(e.conductivity_scaled),
        grad_t_ratio: opt(b.temperature_gradient_ratio.get()),
        grad_t_ratio_reason: b.temperature_gradient_ratio.reason(),
        grad_t_ratio_se: opt(e.temperature_gradient_ratio),
    }
}

/// The summary of profiles.json.
#[derive(Serialize)]
struct Summary<'a> {
    /// Run id.
    run_id: &'a str,
    /// Dimension.
    dim: u32,
    /// Fluctuation definition.
    fluctuation: Fluctuation,
    /// `d̄`.
    mean_diameter: Num,
    /// Bin spacing.
    bin_spacing: Num,
    /// Plane size `A`.
    plane_size: Num,
    /// Homogeneous shear.
    homogeneous: bool,
    /// The family (`simple-shear`, `shear-gravity`, `chute`,
    /// `moving-plate`, `other`), null before the first frame.
    family: Option<&'static str>,
    /// The steady-state verdict.
    steady_state: &'a SteadyState,
    /// Frames received.
    frames_received: u64,
    /// Frames used.
    frames_used: u64,
    /// Frames missed.
    frames_missed: u64,
    /// Frames transient.
    frames_transient: u64,
    /// Frames unusable.
    frames_unusable: u64,
    /// Step of the first accepted frame.
    steady_from_step: Option<u64>,
    /// Servo mismatch.
    servo_mismatch: Num,
    /// `Ė` of the ensemble profiles.
    imbalance_ensemble: Num,
    /// Bulk value `phi_bulk`.
    phi_bulk: Num,
    /// Its standard error.
    phi_bulk_se: Num,
    /// Its integrated autocorrelation time.
    phi_bulk_tau_int: Num,
    /// Its effective number of frames.
    phi_bulk_n_eff: Num,
    /// Bulk value `mu_bulk`.
    mu_bulk: Num,
    /// Its standard error.
    mu_bulk_se: Num,
    /// Its integrated autocorrelation time.
    mu_bulk_tau_int: Num,
    /// Its effective number of frames.
    mu_bulk_n_eff: Num,
    /// Bulk value `I_bulk`.
    #[serde(rename = "I_bulk")]
    i_bulk: Num,
    /// Its standard error.
    #[serde(rename = "I_bulk_se")]
    i_bulk_se: Num,
    /// Its integrated autocorrelation time.
    #[serde(rename = "I_bulk_tau_int")]
    i_bulk_tau_int: Num,
    /// Its effective number of frames.
    #[serde(rename = "I_bulk_n_eff")]
    i_bulk_n_eff: Num,
    /// Bulk value `Theta_bulk`.
    #[serde(rename = "Theta_bulk")]
    theta_bulk: Num,
    /// Its standard error.
    #[serde(rename = "Theta_bulk_se")]
    theta_bulk_se: Num,
    /// Its integrated autocorrelation time.
    #[serde(rename = "Theta_bulk_tau_int")]
    theta_bulk_tau_int: Num,
    /// Its effective number of frames.
    #[serde(rename = "Theta_bulk_n_eff")]
    theta_bulk_n_eff: Num,
    /// Bulk value `T_bulk`.
    #[serde(rename = "T_bulk")]
    t_bulk: Num,
    /// Its standard error.
    #[serde(rename = "T_bulk_se")]
    t_bulk_se: Num,
    /// Its integrated autocorrelation time.
    #[serde(rename = "T_bulk_tau_int")]
    t_bulk_tau_int: Num,
    /// Its effective number of frames.
    #[serde(rename = "T_bulk_n_eff")]
    t_bulk_n_eff: Num,
    /// Bulk value `residual_bulk`.
    residual_bulk: Num,
    /// Its standard error.
    residual_bulk_se: Num,
    /// Its integrated autocorrelation time.
    residual_bulk_tau_int: Num,
    /// Its effective number of frames.
    residual_bulk_n_eff: Num,
    /// Bulk `χ`.
    chi_bulk: Num,
    /// Bulk `p`.
    p_bulk: Num,
    /// rms of `|R|/χ` in the bulk.
    residual_rms_bulk: Num,
    /// max of `|R|/χ` in the bulk.
    residual_max_bulk: Num,
    /// rms of `|R + D^spin|/χ` in the bulk.
    residual_closed_rms_bulk: Num,
    /// max of `|R + D^spin|/χ` in the bulk.
    residual_closed_max_bulk: Num,
    /// `A ∫χ dy`.
    dissipation_total: Num,
    /// `σ_xy` at the bottom plate.
    plate_stress_xy: Num,
    /// `σ_yy` at the top plate.
    plate_stress_yy: Num,
    /// The convergence flag.
    converged: bool,
    /// The convergence figures.
    convergence: &'a Convergence,
    /// The coefficient fits.
    fits: Option<&'a CoefficientReport>,
    /// The exponent r.
    r: Num,
    /// Its error.
    r_error: Num,
}

/// The summary of report `r`.
fn summary(r: &Report) -> Summary<'_> {
    let c = r.coefficients.as_ref();
    Summary {
        run_id: &r.run_id,
        dim: r.dim,
        fluctuation: r.fluctuation,
        mean_diameter: opt(r.mean_diameter),
        bin_spacing: opt(r.bin_spacing),
        plane_size: opt(r.plane_size),
        homogeneous: r.homogeneous,
        family: r.family.map(|f| f.name()),
        steady_state: &r.steady_state,
        frames_received: r.frames.received,
        frames_used: r.frames.used,
        frames_missed: r.frames.missed,
        frames_transient: r.frames.transient,
        frames_unusable: r.frames.unusable,
        steady_from_step: r.steady.steady_from_step,
        servo_mismatch: opt(r.steady.servo_mismatch),
        imbalance_ensemble: opt(r.steady.imbalance_ensemble),
        phi_bulk: opt(r.bulk.packing_fraction.value),
        phi_bulk_se: opt(r.bulk.packing_fraction.se),
        phi_bulk_tau_int: opt(r.bulk.packing_fraction.tau_int),
        phi_bulk_n_eff: opt(r.bulk.packing_fraction.n_eff),
        mu_bulk: opt(r.bulk.friction.value),
        mu_bulk_se: opt(r.bulk.friction.se),
        mu_bulk_tau_int: opt(r.bulk.friction.tau_int),
        mu_bulk_n_eff: opt(r.bulk.friction.n_eff),
        i_bulk: opt(r.bulk.inertial_number.value),
        i_bulk_se: opt(r.bulk.inertial_number.se),
        i_bulk_tau_int: opt(r.bulk.inertial_number.tau_int),
        i_bulk_n_eff: opt(r.bulk.inertial_number.n_eff),
        theta_bulk: opt(r.bulk.scaled_temperature.value),
        theta_bulk_se: opt(r.bulk.scaled_temperature.se),
        theta_bulk_tau_int: opt(r.bulk.scaled_temperature.tau_int),
        theta_bulk_n_eff: opt(r.bulk.scaled_temperature.n_eff),
        t_bulk: opt(r.bulk.granular_temperature.value),
        t_bulk_se: opt(r.bulk.granular_temperature.se),
        t_bulk_tau_int: opt(r.bulk.granular_temperature.tau_int),
        t_bulk_n_eff: opt(r.bulk.granular_temperature.n_eff),
        residual_bulk: opt(r.bulk.residual.value),
        residual_bulk_se: opt(r.bulk.residual.se),
        residual_bulk_tau_int: opt(r.bulk.residual.tau_int),
        residual_bulk_n_eff: opt(r.bulk.residual.n_eff),
        chi_bulk: opt(r.bulk.dissipation),
        p_bulk: opt(r.bulk.pressure),
        residual_rms_bulk: opt(r.bulk.residual_ratio_rms),
        residual_max_bulk: opt(r.bulk.residual_ratio_max),
        residual_closed_rms_bulk: opt(r.bulk.closed_residual_ratio_rms),
        residual_closed_max_bulk: opt(r.bulk.closed_residual_ratio_max),
        dissipation_total: opt(r.dissipation_total),
        plate_stress_xy: opt(r.plate_stress_xy),
        plate_stress_yy: opt(r.plate_stress_yy),
        converged: r.convergence.converged,
        convergence: &r.convergence,
        fits: r.coefficients.as_ref(),
        r: opt(c.and_then(|c| c.r)),
        r_error: opt(c.and_then(|c| c.r_error)),
    }
}

/// The whole file.
#[derive(Serialize)]
struct Profiles<'a> {
    /// The bins, bottom to top.
    bins: Vec<BinEntry>,
    /// The points fed to the fits.
    points: &'a [RunPoint],
    /// The run's figures.
    summary: Summary<'a>,
}

/// profiles.json of a report.
pub fn profiles_json(r: &Report) -> Json {
    let default_errors = BinErrors::default();
    let bins = r
        .profiles
        .iter()
        .enumerate()
        .map(|(k, b)| bin_entry(b, r.profile_errors.get(k).unwrap_or(&default_errors)))
        .collect();
    let profiles = Profiles {
        bins,
        points: &r.points,
        summary: summary(r),
    };
    // Nothing here can fail to serialise (string keys, no custom code).
    serde_json::to_value(profiles).unwrap_or(Json::Null)
}
