//! profiles.json: `{bins: [...], summary: {...}}` (issue 4, "Reporting").
//!
//! Every bin is an object with `y`, `inside_gap`, `bulk`, the fields `phi`,
//! `u` (three components), `T`, `p`, `sigma`, `sigma_con`, `sigma_kin` (nine
//! components each, row-major `σ_ij`, `i` the force component), `q_y` (with
//! `q_y_contact`, `q_y_kinetic`), `chi`, `rho`, `shear_rate`, `dT_dy`,
//! `production`, `diffusion`, `residual`, `alpha`, `kappa`, `mu`, `I`,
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

use crate::analysis::{BinErrors, Estimate, Report};
use crate::cg::{BinProfile, Value};
use serde_json::{json, Map, Value as Json};

fn num(x: f64) -> Json {
    if x.is_finite() {
        json!(x)
    } else {
        Json::Null
    }
}

fn opt(x: Option<f64>) -> Json {
    x.map_or(Json::Null, num)
}

fn put(m: &mut Map<String, Json>, key: &str, v: Value, se: Option<f64>) {
    match v {
        Value::Defined(x) => {
            m.insert(key.into(), num(x));
        }
        Value::Undefined(reason) => {
            m.insert(key.into(), Json::Null);
            m.insert(format!("{key}_reason"), json!(reason));
        }
    }
    // `se` is already none where `v` is undefined
    // (`BinErrors::only_where_defined`).
    m.insert(format!("{key}_se"), opt(se));
}

fn bin_json(b: &BinProfile, e: &BinErrors) -> Json {
    let mut m = Map::new();
    m.insert("y".into(), num(b.y));
    m.insert("inside_gap".into(), json!(b.inside_gap));
    m.insert("bulk".into(), json!(b.bulk));
    let d = Value::Defined;
    put(&mut m, "phi", d(b.packing_fraction), e.packing_fraction);
    m.insert(
        "u".into(),
        Json::Array(b.velocity.iter().map(|v| opt(v.get())).collect()),
    );
    if let Some(r) = b.velocity[0].reason() {
        m.insert("u_reason".into(), json!(r));
    }
    m.insert(
        "u_se".into(),
        Json::Array(e.velocity.iter().map(|&x| opt(x)).collect()),
    );
    put(&mut m, "T", b.granular_temperature, e.granular_temperature);
    put(&mut m, "p", d(b.pressure), e.pressure);
    let arr = |a: &[f64; 9]| Json::Array(a.iter().map(|&x| num(x)).collect());
    m.insert("sigma".into(), arr(&b.stress));
    m.insert("sigma_con".into(), arr(&b.contact_stress));
    m.insert("sigma_kin".into(), arr(&b.kinetic_stress));
    let arr_se = |a: &[Option<f64>; 9]| Json::Array(a.iter().map(|&x| opt(x)).collect());
    m.insert("sigma_se".into(), arr_se(&e.stress));
    m.insert("sigma_con_se".into(), arr_se(&e.contact_stress));
    m.insert("sigma_kin_se".into(), arr_se(&e.kinetic_stress));
    put(&mut m, "q_y", d(b.energy_flux), e.energy_flux);
    put(
        &mut m,
        "q_y_contact",
        d(b.energy_flux_contact),
        e.energy_flux_contact,
    );
    put(
        &mut m,
        "q_y_kinetic",
        d(b.energy_flux_kinetic),
        e.energy_flux_kinetic,
    );
    put(&mut m, "chi", d(b.dissipation), e.dissipation);
    put(&mut m, "rho", b.grain_density, e.grain_density);
    put(&mut m, "shear_rate", b.shear_rate, e.shear_rate);
    put(
        &mut m,
        "dT_dy",
        b.temperature_derivative,
        e.temperature_derivative,
    );
    put(&mut m, "production", b.production, e.production);
    put(&mut m, "diffusion", b.diffusion, e.diffusion);
    put(&mut m, "residual", b.residual, e.residual);
    put(&mut m, "alpha", b.relative_diffusion, e.relative_diffusion);
    put(&mut m, "kappa", b.conductivity, e.conductivity);
    put(&mut m, "mu", b.friction, e.friction);
    put(&mut m, "I", b.inertial_number, e.inertial_number);
    put(&mut m, "Theta", b.scaled_temperature, e.scaled_temperature);
    put(&mut m, "gd_sqrtT", b.fluidity_scaled, e.fluidity_scaled);
    put(&mut m, "X", b.dissipation_scaled, e.dissipation_scaled);
    put(&mut m, "K", b.conductivity_scaled, e.conductivity_scaled);
    put(
        &mut m,
        "grad_T_ratio",
        b.temperature_gradient_ratio,
        e.temperature_gradient_ratio,
    );
    Json::Object(m)
}

fn est(m: &mut Map<String, Json>, key: &str, e: &Estimate) {
    m.insert(key.into(), opt(e.value));
    m.insert(format!("{key}_se"), opt(e.se));
    m.insert(format!("{key}_tau_int"), opt(e.tau_int));
    m.insert(format!("{key}_n_eff"), opt(e.n_eff));
}

/// profiles.json of a report.
pub fn profiles_json(r: &Report) -> Json {
    let default_errors = BinErrors::default();
    let bins: Vec<Json> = r
        .profiles
        .iter()
        .enumerate()
        .map(|(k, b)| bin_json(b, r.profile_errors.get(k).unwrap_or(&default_errors)))
        .collect();
    let mut s = Map::new();
    s.insert("run_id".into(), json!(r.run_id));
    s.insert("dim".into(), json!(r.dim));
    s.insert("fluctuation".into(), json!(r.fluctuation));
    s.insert("mean_diameter".into(), opt(r.mean_diameter));
    s.insert("bin_spacing".into(), opt(r.bin_spacing));
    s.insert("plane_size".into(), opt(r.plane_size));
    s.insert("homogeneous".into(), json!(r.homogeneous));
    s.insert("frames_received".into(), json!(r.frames.received));
    s.insert("frames_used".into(), json!(r.frames.used));
    s.insert("frames_missed".into(), json!(r.frames.missed));
    s.insert("frames_transient".into(), json!(r.frames.transient));
    s.insert("frames_unusable".into(), json!(r.frames.unusable));
    s.insert("steady_from_step".into(), json!(r.steady.steady_from_step));
    s.insert("servo_mismatch".into(), opt(r.steady.servo_mismatch));
    s.insert(
        "imbalance_ensemble".into(),
        opt(r.steady.imbalance_ensemble),
    );
    est(&mut s, "phi_bulk", &r.bulk.packing_fraction);
    est(&mut s, "mu_bulk", &r.bulk.friction);
    est(&mut s, "I_bulk", &r.bulk.inertial_number);
    est(&mut s, "Theta_bulk", &r.bulk.scaled_temperature);
    est(&mut s, "T_bulk", &r.bulk.granular_temperature);
    est(&mut s, "residual_bulk", &r.bulk.residual);
    s.insert("chi_bulk".into(), opt(r.bulk.dissipation));
    s.insert("p_bulk".into(), opt(r.bulk.pressure));
    s.insert("residual_rms_bulk".into(), opt(r.bulk.residual_ratio_rms));
    s.insert("residual_max_bulk".into(), opt(r.bulk.residual_ratio_max));
    s.insert("dissipation_total".into(), opt(r.dissipation_total));
    s.insert("plate_stress_xy".into(), opt(r.plate_stress_xy));
    s.insert("plate_stress_yy".into(), opt(r.plate_stress_yy));
    s.insert("converged".into(), json!(r.convergence.converged));
    s.insert(
        "convergence".into(),
        serde_json::to_value(r.convergence).unwrap_or(Json::Null),
    );
    let fits = r.coefficients.as_ref().map_or(Json::Null, |c| {
        serde_json::to_value(c).unwrap_or(Json::Null)
    });
    s.insert("fits".into(), fits);
    let c = r.coefficients.as_ref();
    s.insert("r".into(), opt(c.and_then(|c| c.r)));
    s.insert("r_error".into(), opt(c.and_then(|c| c.r_error)));
    json!({ "bins": bins, "summary": Json::Object(s) })
}
