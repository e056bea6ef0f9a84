//! The terminal dashboard and the one-line log form of a report. Rates
//! (frames/s, steps/s) are wall-clock figures the binary adds; a report holds
//! only what the frames determine.

use crate::analysis::{Estimate, Report};
use crate::fit::exponent::FitStatus;
use std::fmt::Write;

fn g(x: Option<f64>) -> String {
    match x {
        Some(x) if x.is_finite() => format!("{x:.4e}"),
        _ => "—".to_string(),
    }
}

fn pm(e: &Estimate) -> String {
    match (e.value, e.se) {
        (Some(v), Some(s)) => format!("{v:.4e}±{s:.1e}"),
        (Some(v), None) => format!("{v:.4e}±?"),
        _ => "—".to_string(),
    }
}

fn pct(x: Option<f64>) -> String {
    x.map_or("—".into(), |x| format!("{:.2}%", 100.0 * x))
}

fn z(x: Option<f64>) -> String {
    x.map_or("—".into(), |x| format!("{x:+.1}"))
}

fn flag(b: bool) -> &'static str {
    if b {
        "ok"
    } else {
        "no"
    }
}

fn coefficients(r: &Report) -> String {
    let Some(c) = &r.coefficients else {
        return "no profile yet".into();
    };
    let m = |f: &Option<crate::fit::exponent::CoefficientFit>| {
        f.as_ref()
            .map_or("—".into(), |f| format!("{:.3}±{:.2}", f.m, f.m_error))
    };
    let status = match &c.status {
        FitStatus::Ok => "ok".to_string(),
        FitStatus::InsufficientData { reason } => format!("INSUFFICIENT DATA ({reason})"),
    };
    let r_text = match (c.r, c.r_error) {
        (Some(x), Some(e)) => format!("{x:.3}±{e:.3}"),
        (Some(x), None) => format!("{x:.3}"),
        _ => c.r_message.clone().unwrap_or_else(|| "—".into()),
    };
    format!(
        "{status}; {} points; m_X {} m_K {} m_mu {} r {r_text}",
        c.n_points,
        m(&c.dissipation),
        m(&c.conductivity),
        m(&c.friction)
    )
}

/// A compact multi-line dashboard for a terminal.
pub fn dashboard(r: &Report) -> String {
    let mut s = String::new();
    let f = &r.frames;
    let _ = writeln!(
        s,
        "run {}  {}D  fluctuations: {:?}  step {}",
        if r.run_id.is_empty() { "?" } else { &r.run_id },
        r.dim,
        r.fluctuation,
        r.last_step.map_or("—".into(), |x| x.to_string())
    );
    let _ = writeln!(
        s,
        "frames   received {}  used {}  missed {}  transient {}  thermo {}",
        f.received, f.used, f.missed, f.transient, f.thermo
    );
    let st = &r.steady;
    let _ = writeln!(
        s,
        "steady   {}{}  Ė thermo {}  frames {}  ensemble {}  servo Δp/p {}{}",
        if st.steady { "yes" } else { "no" },
        st.steady_from_step
            .map_or(String::new(), |x| format!(" (from step {x})")),
        g(st.imbalance_thermo),
        g(st.imbalance_frames),
        g(st.imbalance_ensemble),
        pct(st.servo_mismatch),
        if st.servo_settled { "" } else { " (settling)" }
    );
    let b = &r.bulk;
    let _ = writeln!(
        s,
        "bulk     φ {}  μ {}  I {}  Θ {}",
        pm(&b.packing_fraction),
        pm(&b.friction),
        pm(&b.inertial_number),
        pm(&b.scaled_temperature)
    );
    let _ = writeln!(
        s,
        "|R|/χ    rms {}  max {}  (bulk)   ∫χ {}  thermo χ {}  wall power {}  gravity power {}",
        g(b.residual_ratio_rms),
        g(b.residual_ratio_max),
        g(r.dissipation_total),
        g(r.dissipation_rate_thermo),
        g(r.wall_power_thermo),
        g(r.gravity_power_thermo)
    );
    let bulk: Vec<&[f64; 9]> = r
        .profiles
        .iter()
        .filter(|b| b.bulk)
        .map(|b| &b.stress)
        .collect();
    let mean = |k: usize| {
        (!bulk.is_empty()).then(|| bulk.iter().map(|x| x[k]).sum::<f64>() / bulk.len() as f64)
    };
    let _ = writeln!(
        s,
        "stress   σ_xy {} (bottom plate {})  σ_yy {} (top plate {})",
        g(mean(1)),
        g(r.plate_stress_xy),
        g(mean(4)),
        g(r.plate_stress_yy)
    );
    let _ = writeln!(s, "coeffs   {}", coefficients(r));
    let c = &r.convergence;
    let _ = write!(
        s,
        "converge μ {} {} (<{})  T {} {} (<{})  R {} {} (<{})  drift z μ {} T {} R {} (<{}) {}  => {}",
        flag(c.mu),
        pct(c.rel_err_mu),
        pct(Some(c.targets.rel_err_mu)),
        flag(c.temperature),
        pct(c.rel_err_t),
        pct(Some(c.targets.rel_err_t)),
        flag(c.residual),
        pct(c.rel_err_residual),
        pct(Some(c.targets.rel_err_residual)),
        z(c.drift_mu),
        z(c.drift_t),
        z(c.drift_residual),
        c.targets.drift_z,
        if c.stationary { "stationary" } else { "drifting" },
        if c.converged {
            "CONVERGED"
        } else {
            "not converged"
        }
    );
    if let Some(e) = &r.end {
        let _ = write!(s, "\nend      {e}");
    }
    s
}

/// One line for a log (stderr not a terminal).
pub fn log_line(r: &Report) -> String {
    let f = &r.frames;
    let b = &r.bulk;
    format!(
        "step={} frames={} used={} missed={} transient={} steady={} dE_thermo={} dE_frames={} servo_dp={} phi={} mu={} I={} Theta={} R/chi_rms={} R/chi_max={} r={} drift_z_mu={} drift_z_T={} drift_z_R={} stationary={} converged={}",
        r.last_step.map_or("-".into(), |x| x.to_string()),
        f.received,
        f.used,
        f.missed,
        f.transient,
        r.steady.steady,
        g(r.steady.imbalance_thermo),
        g(r.steady.imbalance_frames),
        g(r.steady.servo_mismatch),
        pm(&b.packing_fraction),
        pm(&b.friction),
        pm(&b.inertial_number),
        pm(&b.scaled_temperature),
        g(b.residual_ratio_rms),
        g(b.residual_ratio_max),
        g(r.coefficients.as_ref().and_then(|c| c.r)),
        z(r.convergence.drift_mu),
        z(r.convergence.drift_t),
        z(r.convergence.drift_residual),
        r.convergence.stationary,
        r.convergence.converged
    )
}
