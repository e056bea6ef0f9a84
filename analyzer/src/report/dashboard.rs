//! The terminal dashboard and the one-line log form of a report. Rates
//! (frames/s, steps/s) are wall-clock figures the binary adds; a report holds
//! only what the frames determine.

use crate::analysis::{Estimate, Fluctuation, Report};
use crate::fit::coefficients::{CoefficientReport, FilterCounts, FitStatus};
use std::fmt::Write;

fn fluctuation_name(f: Fluctuation) -> &'static str {
    match f {
        Fluctuation::Ensemble => "ensemble",
        Fluctuation::Frame => "frame",
    }
}

/// "1 point with α outside [0, 1], 2 points with I ≤ 1e-6": the points the
/// filters removed, in words (none: "no point").
fn excluded_words(x: &FilterCounts) -> String {
    x.to_string()
}

/// The fit status in words. When no point passed the filters, the fit's
/// reason ends in its counters' debug form: say what was removed instead.
fn status_words(c: &CoefficientReport) -> String {
    match &c.status {
        FitStatus::Ok => "ok".to_string(),
        FitStatus::InsufficientData { .. } if c.n_points == 0 => {
            let x = &c.excluded;
            let total = x.non_finite + x.alpha_out_of_range + x.low_inertial_number + x.not_steady;
            format!(
                "INSUFFICIENT DATA (no point passes the filters; of {total}: {})",
                excluded_words(x)
            )
        }
        FitStatus::InsufficientData { reason } => format!("INSUFFICIENT DATA ({reason})"),
        FitStatus::ReferenceNotHomogeneous { .. } => "REFERENCE NOT HOMOGENEOUS".to_string(),
    }
}

/// Width of the dashboard's coefficients line, its label included: it
/// fits a 160-column terminal.
pub const COEFFICIENTS_WIDTH: usize = 160;

/// `x` with about three significant digits (fixed point).
fn sig3(x: f64) -> String {
    let a = x.abs();
    if !x.is_finite() {
        "?".to_string()
    } else if a >= 100.0 {
        format!("{x:.0}")
    } else if a >= 10.0 {
        format!("{x:.1}")
    } else if a >= 1.0 {
        format!("{x:.2}")
    } else {
        format!("{x:.3}")
    }
}

/// `value±error` (`±?` for an unknown error).
fn with_error(x: f64, e: Option<f64>) -> String {
    match e.filter(|e| e.is_finite()) {
        Some(e) => format!("{}±{}", sig3(x), sig3(e)),
        None => format!("{}±?", sig3(x)),
    }
}

/// The coefficients line: r and the four slopes with their errors first,
/// then `φ₀`, `μ₀`, where the reference came from, the point count and the
/// status; cut to fit [`COEFFICIENTS_WIDTH`] with its label.
fn coefficients(r: &Report) -> String {
    coefficients_line(r.coefficients.as_ref())
}

/// [`coefficients`] of a fit report.
fn coefficients_line(c: Option<&CoefficientReport>) -> String {
    let Some(c) = c else {
        return "no profile yet".into();
    };
    let m = |f: &Option<crate::fit::coefficients::CoefficientFit>| {
        f.as_ref()
            .map_or("—".into(), |f| with_error(f.m, Some(f.m_error)))
    };
    let r_text = match c.r {
        Some(x) => format!(
            "{:.3}±{}",
            x,
            c.r_error.map_or("?".into(), |e| format!("{e:.3}"))
        ),
        None => "—".into(),
    };
    let phi0 = c.phi0.map_or("—".into(), |p| match c.phi0_error {
        Some(e) => format!("{p:.4}±{e:.4}"),
        None => format!("{p:.4}±?"),
    });
    let mu0 = c.mu0.map_or("—".into(), |m| format!("{m:.3}"));
    let source = c
        .reference
        .as_ref()
        .map_or("none".to_string(), |x| x.source.clone());
    let line = format!(
        "r {r_text}  m_X {} m_K {} m_μ {} m_g {}  φ0 {phi0} μ0 {mu0} (ref {source})  {} pts  {}",
        m(&c.dissipation),
        m(&c.conductivity),
        m(&c.friction),
        m(&c.fluidity),
        c.n_points,
        status_words(c)
    );
    let room = COEFFICIENTS_WIDTH - "coeffs   ".len();
    if line.chars().count() > room {
        let mut cut: String = line.chars().take(room - 1).collect();
        cut.push('…');
        cut
    } else {
        line
    }
}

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

/// A compact multi-line dashboard for a terminal.
pub fn dashboard(r: &Report) -> String {
    let mut s = String::new();
    let f = &r.frames;
    let _ = writeln!(
        s,
        "run {}  {}D  fluctuations: {}  step {}",
        if r.run_id.is_empty() { "?" } else { &r.run_id },
        r.dim,
        fluctuation_name(r.fluctuation),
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
        "|R|/χ    rms {}  max {}  with spin flux rms {}  (bulk)   ∫χ {}  thermo χ {}  wall power {}  gravity power {}",
        g(b.residual_ratio_rms),
        g(b.residual_ratio_max),
        g(b.closed_residual_ratio_rms),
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
        "step={} frames={} used={} missed={} transient={} steady={} dE_thermo={} dE_frames={} servo_dp={} phi={} mu={} I={} Theta={} R/chi_rms={} R/chi_max={} R_closed/chi_rms={} r={} drift_z_mu={} drift_z_T={} drift_z_R={} stationary={} converged={} coeffs: {}",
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
        g(b.closed_residual_ratio_rms),
        g(r.coefficients.as_ref().and_then(|c| c.r)),
        z(r.convergence.drift_mu),
        z(r.convergence.drift_t),
        z(r.convergence.drift_residual),
        r.convergence.stationary,
        r.convergence.converged,
        coefficients_line(r.coefficients.as_ref())
    )
}

/// Redraws the dashboard in place on a terminal: each refresh moves the
/// cursor up over the rows the previous one took and clears them. Lines
/// are wrapped at the terminal's width here, so that the rows counted are
/// the rows drawn whatever the width (a line the terminal wrapped itself
/// would take a row more than counted and leave a stale row behind), and
/// cut to the terminal's height, which the cursor cannot move above.
#[derive(Debug, Default)]
pub struct Redraw {
    /// Rows drawn by the last refresh.
    rows: u16,
}

/// `line` in pieces of at most `width` characters (one empty piece for an
/// empty line).
fn wrap(line: &str, width: usize) -> Vec<String> {
    let chars: Vec<char> = line.chars().collect();
    if chars.is_empty() {
        return vec![String::new()];
    }
    chars
        .chunks(width.max(1))
        .map(|c| c.iter().collect())
        .collect()
}

impl Redraw {
    /// Replaces the previous refresh's rows on `out` by `text`, for a
    /// terminal of `width` columns and `height` rows.
    pub fn draw(
        &mut self,
        out: &mut impl std::io::Write,
        text: &str,
        (width, height): (u16, u16),
    ) -> std::io::Result<()> {
        use crossterm::{cursor, queue, style, terminal};
        if self.rows > 0 {
            queue!(
                out,
                cursor::MoveToPreviousLine(self.rows),
                terminal::Clear(terminal::ClearType::FromCursorDown)
            )?;
        }
        let max_rows = usize::from(height.saturating_sub(1).max(1));
        let rows: Vec<String> = text
            .lines()
            .flat_map(|l| wrap(l, usize::from(width)))
            .take(max_rows)
            .collect();
        for r in &rows {
            queue!(out, style::Print(r), style::Print("\n"))?;
        }
        out.flush()?;
        self.rows = rows.len() as u16;
        Ok(())
    }

    /// [`Redraw::draw`] at the size of the terminal (80 × 24 when it
    /// cannot be read).
    pub fn draw_on_terminal(
        &mut self,
        out: &mut impl std::io::Write,
        text: &str,
    ) -> std::io::Result<()> {
        let size = crossterm::terminal::size().unwrap_or((80, 24));
        self.draw(out, text, size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::coefficients::{fit_coefficients, CoefficientPoint, FitSettings};

    #[test]
    fn excluded_points_are_told_in_words_not_debug_text() {
        let p = CoefficientPoint {
            phi: 0.5,
            inertial_number: 1e-3,
            relative_diffusion: 2.0,
            residual_ratio: 0.0,
            closed_residual_ratio: 0.0,
            fluidity_scaled: 1.0,
            dissipation_scaled: 1.0,
            conductivity_scaled: Some(1.0),
            temperature_gradient_ratio: 0.1,
            mu: 0.3,
            homogeneous: false,
        };
        let c = fit_coefficients(&[p], &FitSettings::default());
        let s = status_words(&c);
        assert!(!s.contains("FilterCounts") && !s.contains('{'), "{s}");
        assert!(s.contains("1 point with α outside [0, 1]"), "{s}");
    }

    /// Regression: a line wider than the terminal wrapped, took a row more
    /// than the cursor went back over, and each refresh left a stale row.
    #[test]
    fn a_refresh_goes_back_over_every_row_it_drew() {
        let mut r = Redraw::default();
        let mut out = Vec::new();
        let text = format!("short\n{}\nend", "x".repeat(25));
        r.draw(&mut out, &text, (10, 45)).unwrap();
        assert_eq!(r.rows, 5, "1 + 3 wrapped + 1");
        let first = String::from_utf8(out.clone()).unwrap();
        assert!(first.lines().all(|l| l.chars().count() <= 10), "{first}");
        out.clear();
        r.draw(&mut out, "a\nb", (10, 45)).unwrap();
        let second = String::from_utf8(out).unwrap();
        assert!(second.starts_with("\x1b[5F\x1b[J"), "{second:?}");
        assert_eq!(r.rows, 2);
        // Never more rows than the terminal has (the cursor cannot go
        // above its top).
        let mut out = Vec::new();
        r.draw(&mut out, &"line\n".repeat(100), (80, 24)).unwrap();
        assert_eq!(r.rows, 23);
    }

    #[test]
    fn the_coefficients_line_fits_160_columns_with_the_errors() {
        use crate::fit::coefficients::{FitReference, ReferenceKind};
        // The paper's 3D laws, exact: every slope and r with an error.
        let law = |phi: f64, f0: f64, m: f64| f0 * (1.0 - m * (phi / 0.611 - 1.0));
        let pts: Vec<CoefficientPoint> = (0..30)
            .map(|i| {
                let phi = 0.611 + 0.0007 * i as f64;
                CoefficientPoint {
                    phi,
                    inertial_number: if i == 0 { 1e-4 } else { 1e-3 },
                    relative_diffusion: [0.1, 0.5, 0.7][i % 3],
                    residual_ratio: 0.01,
                    closed_residual_ratio: 0.01,
                    fluidity_scaled: law(phi, 0.8, 33.4),
                    dissipation_scaled: law(phi, 1.5, 37.6),
                    conductivity_scaled: Some(law(phi, 2.0, 39.4)),
                    temperature_gradient_ratio: 0.2,
                    mu: law(phi, 0.32, 12.3),
                    homogeneous: i == 0,
                }
            })
            .collect();
        let mut c = fit_coefficients(&pts, &FitSettings::default());
        let line = format!("coeffs   {}", coefficients_line(Some(&c)));
        assert!(line.chars().count() <= COEFFICIENTS_WIDTH, "{line}");
        for part in [
            "r 0.157±0.000",
            "m_X 37.6±0.0",
            "m_K 39.4±0.0",
            "m_μ 12.3±0.0",
            "m_g 33.4±0.0",
        ] {
            assert!(line.contains(part), "{part}: {line}");
        }
        assert!(
            line.contains("(ref homogeneous point)") && line.ends_with(" ok"),
            "{line}"
        );
        // Large slopes, a long reference path and a long reason: cut, the
        // numbers first.
        for f in [&mut c.dissipation, &mut c.conductivity] {
            let f = f.as_mut().unwrap();
            f.m = -7731.234;
            f.m_error = 21134.5;
        }
        c.reference = Some(FitReference {
            kind: ReferenceKind::Given,
            source: format!(
                "given (--reference /{}/table.json)",
                "very-long-dir/".repeat(10)
            ),
            point: None,
        });
        c.status = FitStatus::InsufficientData {
            reason: "x".repeat(300),
        };
        let line = format!("coeffs   {}", coefficients_line(Some(&c)));
        assert_eq!(line.chars().count(), COEFFICIENTS_WIDTH, "{line}");
        assert!(
            line.contains("m_X -7731±21134 m_K -7731±21134 m_μ 12.3±0.000"),
            "{line}"
        );
        assert!(line.ends_with('…'));
    }
}
