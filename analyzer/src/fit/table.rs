//! Fits across runs (analyzer/README.md, Fits across runs): the points of
//! every steady run pooled and fitted once ([`aggregate`]), and the three
//! files `grainflow-analyze fit` writes from the result: table.json
//! ([`Table`] serialised), table.md ([`Table::markdown`], the paper's
//! Table layout with the paper's rows beside ours) and points.csv
//! ([`Table::points_csv`]). Pure functions; reading profiles.json and
//! writing the files is the command's (`cli/fit.rs`).
//!
//! The reference follows the fit ([`fit_coefficients`]): a given one, else
//! the lowest-I homogeneous point among the pooled points (a homogeneous
//! run's bulk), else the lowest-I point of all (status
//! `reference-not-homogeneous`); its source names the run.

use super::coefficients::{
    fit_coefficients, CoefficientFit, CoefficientPoint, CoefficientReport, FitSettings,
    GivenReference, ReferenceKind, ResidualFilter,
};
use super::paper::{paper_fits, PaperFit};
use super::points::RunPoint;
use serde::Serialize;
use std::fmt::Write as _;

/// Version of table.json.
pub const TABLE_VERSION: u32 = 1;

/// One run's input: its points and what its profiles.json says about it.
#[derive(Clone, Debug, PartialEq)]
pub struct RunPoints {
    /// The run's name (unique among the runs, see [`unique_names`]).
    pub name: String,
    /// The profiles.json it came from, as given.
    pub file: String,
    /// 2 or 3.
    pub dim: u32,
    /// Its family (`simple-shear`, …).
    pub family: String,
    /// The steady-state verdict.
    pub steady: bool,
    /// Why not steady, when not.
    pub why_not: Option<String>,
    /// The convergence flag.
    pub converged: bool,
    /// The points the run feeds to the fits.
    pub points: Vec<RunPoint>,
}

/// One run in table.json.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TableRun {
    /// Name.
    pub name: String,
    /// profiles.json.
    pub file: String,
    /// Family.
    pub family: String,
    /// Steady by the three criteria; only steady runs' points are fitted
    /// (unless [`aggregate_all`] pools every run: see `pooled`).
    pub steady: bool,
    /// Whether the run's points were pooled into the fits.
    pub pooled: bool,
    /// Why not steady.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub why_not: Option<String>,
    /// Converged.
    pub converged: bool,
    /// The run's points.
    pub points: usize,
    /// Of those, the points in at least one central fit.
    pub points_used: usize,
}

/// table.json: the pooled fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Table {
    /// [`TABLE_VERSION`].
    pub version: u32,
    /// 2 or 3.
    pub dim: u32,
    /// The runs, in input order.
    pub runs: Vec<TableRun>,
    /// Points of the steady runs that passed the fit's filters.
    pub n_points: usize,
    /// The residual of the steadiness filter: `closed` (`|R + D^spin|/χ`)
    /// or `paper` (`|R|/χ`).
    pub residual_filter: ResidualFilter,
    /// `μ₀`.
    pub mu0: Option<f64>,
    /// `φ₀` (refined).
    pub phi0: Option<f64>,
    /// Its error, `√(stat² + cut²)`.
    pub phi0_error: Option<f64>,
    /// Its statistical part.
    pub phi0_stat: Option<f64>,
    /// Its α-cut part.
    pub phi0_cut: Option<f64>,
    /// `m_g`.
    pub m_g: Option<f64>,
    /// Its error.
    pub m_g_error: Option<f64>,
    /// Its statistical part.
    pub m_g_stat: Option<f64>,
    /// Its α-cut part.
    pub m_g_cut: Option<f64>,
    /// `m_X`.
    #[serde(rename = "m_X")]
    pub m_x: Option<f64>,
    /// Its error.
    #[serde(rename = "m_X_error")]
    pub m_x_error: Option<f64>,
    /// Its statistical part.
    #[serde(rename = "m_X_stat")]
    pub m_x_stat: Option<f64>,
    /// Its α-cut part.
    #[serde(rename = "m_X_cut")]
    pub m_x_cut: Option<f64>,
    /// `m_K`.
    #[serde(rename = "m_K")]
    pub m_k: Option<f64>,
    /// Its error.
    #[serde(rename = "m_K_error")]
    pub m_k_error: Option<f64>,
    /// Its statistical part.
    #[serde(rename = "m_K_stat")]
    pub m_k_stat: Option<f64>,
    /// Its α-cut part.
    #[serde(rename = "m_K_cut")]
    pub m_k_cut: Option<f64>,
    /// `m_μ`.
    pub m_mu: Option<f64>,
    /// Its error.
    pub m_mu_error: Option<f64>,
    /// Its statistical part.
    pub m_mu_stat: Option<f64>,
    /// Its α-cut part.
    pub m_mu_cut: Option<f64>,
    /// r.
    pub r: Option<f64>,
    /// Its error.
    pub r_error: Option<f64>,
    /// Its statistical part.
    pub r_stat: Option<f64>,
    /// Its α-cut part.
    pub r_cut: Option<f64>,
    /// Where `μ₀`, `φ₀` came from, in words.
    pub reference: Option<String>,
    /// Runs not steady by the criteria whose points were pooled all the
    /// same ([`aggregate_all`]); empty for [`aggregate`].
    pub unsteady_pooled: Vec<String>,
    /// `ok`, `insufficient-data` or `reference-not-homogeneous`.
    pub status: String,
    /// Why the status is not `ok`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The whole fit report.
    pub fits: CoefficientReport,
    /// Per run (parallel to `runs`), whether each of its points entered a
    /// central fit (points.csv's `used`; not serialised).
    #[serde(skip)]
    pub used: Vec<Vec<bool>>,
    /// The runs' points (not serialised; points.csv).
    #[serde(skip)]
    pub points: Vec<Vec<RunPoint>>,
}

/// Why no table could be made.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AggregateError {
    /// No run given.
    #[error("no run given")]
    NoRuns,
    /// Runs of different dimensions.
    #[error("runs of different dimensions: {first} is {first_dim}D, {other} is {other_dim}D")]
    MixedDims {
        /// The first run's name.
        first: String,
        /// Its dimension.
        first_dim: u32,
        /// A run of another dimension.
        other: String,
        /// Its dimension.
        other_dim: u32,
    },
}

/// Names made unique in order: the second `a` becomes `a-2`, the third
/// `a-3` (skipping names already taken).
pub fn unique_names(names: &[String]) -> Vec<String> {
    let mut taken = std::collections::BTreeSet::new();
    let mut out = Vec::with_capacity(names.len());
    for n in names {
        let mut name = n.clone();
        let mut k = 2;
        while taken.contains(&name) {
            name = format!("{n}-{k}");
            k += 1;
        }
        taken.insert(name.clone());
        out.push(name);
    }
    out
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The steady runs' points pooled in input order and fitted once with
/// `settings` ([`fit_coefficients`]); the runs that are not steady are
/// listed with why and contribute no point.
///
/// # Errors
/// [`AggregateError`] without runs or with runs of different dimensions.
pub fn aggregate(runs: &[RunPoints], settings: &FitSettings) -> Result<Table, AggregateError> {
    pool(runs, settings, false)
}

/// [`aggregate`] with every run's points pooled, steady or not
/// (`grainflow-analyze fit --include-unsteady`): the table's
/// `unsteady_pooled` names the runs that are not steady by the criteria and
/// still gave points, and its markdown row says so.
///
/// # Errors
/// As [`aggregate`].
pub fn aggregate_all(runs: &[RunPoints], settings: &FitSettings) -> Result<Table, AggregateError> {
    pool(runs, settings, true)
}

fn pool(runs: &[RunPoints], settings: &FitSettings, all: bool) -> Result<Table, AggregateError> {
    let first = runs.first().ok_or(AggregateError::NoRuns)?;
    if let Some(other) = runs.iter().find(|r| r.dim != first.dim) {
        return Err(AggregateError::MixedDims {
            first: first.name.clone(),
            first_dim: first.dim,
            other: other.name.clone(),
            other_dim: other.dim,
        });
    }
    // (run index) of each pooled point.
    let mut owner = Vec::new();
    let mut pooled: Vec<CoefficientPoint> = Vec::new();
    for (k, r) in runs.iter().enumerate().filter(|(_, r)| all || r.steady) {
        for p in &r.points {
            owner.push(k);
            pooled.push(p.coefficient_point());
        }
    }
    let mut fits = fit_coefficients(&pooled, settings);
    if let Some(reference) = fits.reference.as_mut() {
        let run = reference.point.map(|i| &runs[owner[i]].name);
        match (reference.kind, run) {
            (ReferenceKind::Homogeneous, Some(name)) => {
                reference.source = format!("homogeneous run {name}");
            }
            (ReferenceKind::LowestIHeterogeneous, Some(name)) => {
                reference.source = format!("lowest-I point of a heterogeneous run ({name})");
            }
            _ => {}
        }
    }
    let mut used: Vec<Vec<bool>> = runs.iter().map(|r| vec![false; r.points.len()]).collect();
    let mut next = vec![0usize; runs.len()];
    for (i, &k) in owner.iter().enumerate() {
        used[k][next[k]] = fits.used.get(i).copied().unwrap_or(false);
        next[k] += 1;
    }
    let table_runs = runs
        .iter()
        .zip(&used)
        .map(|(r, u)| TableRun {
            name: r.name.clone(),
            file: r.file.clone(),
            family: r.family.clone(),
            steady: r.steady,
            pooled: all || r.steady,
            why_not: if r.steady {
                None
            } else {
                Some(r.why_not.clone().unwrap_or_else(|| "not steady".into()))
            },
            converged: r.converged,
            points: r.points.len(),
            points_used: u.iter().filter(|&&x| x).count(),
        })
        .collect();
    let part = |f: &Option<CoefficientFit>| {
        f.as_ref().map_or([None; 4], |f| {
            [
                finite(f.m),
                finite(f.m_error),
                finite(f.m_stat),
                finite(f.m_cut),
            ]
        })
    };
    let [m_g, m_g_error, m_g_stat, m_g_cut] = part(&fits.fluidity);
    let [m_x, m_x_error, m_x_stat, m_x_cut] = part(&fits.dissipation);
    let [m_k, m_k_error, m_k_stat, m_k_cut] = part(&fits.conductivity);
    let [m_mu, m_mu_error, m_mu_stat, m_mu_cut] = part(&fits.friction);
    let mut reason = fits.status.reason().map(str::to_string);
    if fits.status.name() == "ok" && fits.r.is_none() {
        reason = fits.r_message.clone();
    }
    Ok(Table {
        version: TABLE_VERSION,
        dim: first.dim,
        runs: table_runs,
        n_points: fits.n_points,
        residual_filter: settings.residual,
        mu0: fits.mu0,
        phi0: fits.phi0,
        phi0_error: fits.phi0_error,
        phi0_stat: fits.phi0_stat,
        phi0_cut: fits.phi0_cut,
        m_g,
        m_g_error,
        m_g_stat,
        m_g_cut,
        m_x,
        m_x_error,
        m_x_stat,
        m_x_cut,
        m_k,
        m_k_error,
        m_k_stat,
        m_k_cut,
        m_mu,
        m_mu_error,
        m_mu_stat,
        m_mu_cut,
        r: fits.r,
        r_error: fits.r_error,
        r_stat: fits.r_stat,
        r_cut: fits.r_cut,
        reference: fits.reference.as_ref().map(|r| r.source.clone()),
        unsteady_pooled: runs
            .iter()
            .filter(|r| all && !r.steady)
            .map(|r| r.name.clone())
            .collect(),
        status: fits.status.name().to_string(),
        reason,
        fits,
        used,
        points: runs.iter().map(|r| r.points.clone()).collect(),
    })
}

/// `value ± error` with `digits` decimals; `—` without a value, `± ?`
/// without an error.
fn pm(v: Option<f64>, e: Option<f64>, digits: usize) -> String {
    match (v, e) {
        (Some(v), Some(e)) => format!("{v:.digits$} ± {e:.digits$}"),
        (Some(v), None) => format!("{v:.digits$} ± ?"),
        _ => "—".to_string(),
    }
}

/// A markdown table cell: `|` escaped, newlines as spaces.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// A CSV field (RFC 4180): quoted when it holds a comma, a quote or a line
/// break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn csv_num(x: Option<f64>) -> String {
    x.filter(|x| x.is_finite())
        .map_or(String::new(), |x| x.to_string())
}

fn paper_row(p: &PaperFit) -> String {
    format!(
        "| {}D paper | {} | {} ± {} | {} ± {} | {} ± {} | {} ± {} | {} ± {} | {} ± {} |",
        p.dim,
        p.mu0,
        p.phi0,
        p.phi0_error,
        p.m_x,
        p.m_x_error,
        p.m_k,
        p.m_k_error,
        p.m_g,
        p.m_g_error,
        p.m_mu,
        p.m_mu_error,
        p.r,
        p.r_error
    )
}

impl Table {
    /// Our row in the paper's layout: μ₀, φ₀, m_X, m_K, m_g, m_μ, r.
    pub fn row(&self) -> String {
        format!(
            "| {}D ours{} | {} | {} | {} | {} | {} | {} | {} |",
            self.dim,
            if self.unsteady_pooled.is_empty() {
                ""
            } else {
                " (with unsteady runs)"
            },
            self.mu0.map_or("—".into(), |m| format!("{m:.3}")),
            pm(self.phi0, self.phi0_error, 4),
            pm(self.m_x, self.m_x_error, 1),
            pm(self.m_k, self.m_k_error, 1),
            pm(self.m_g, self.m_g_error, 1),
            pm(self.m_mu, self.m_mu_error, 1),
            pm(self.r, self.r_error, 3),
        )
    }

    /// table.md: the paper's Table of fits with our row beside the paper's
    /// of the same dimension, the status and reference, and the runs.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# Fits across runs ({}D)\n", self.dim);
        let _ = writeln!(s, "| | μ₀ | φ₀ | m_X | m_K | m_g | m_μ | r |");
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
        let mut paper = paper_fits();
        paper.sort_by_key(|p| std::cmp::Reverse(p.dim));
        for p in &paper {
            let _ = writeln!(s, "{}", paper_row(p));
            if p.dim == self.dim {
                let _ = writeln!(s, "{}", self.row());
            }
        }
        let _ = writeln!(
            s,
            "\nErrors: the jackknife (leave one point out) standard error of each fit and the \
             spread over the α cut-offs, in quadrature (table.json gives both parts: `_stat`, \
             `_cut`). The paper's errors are as printed.\n"
        );
        let _ = writeln!(s, "- status: {}", self.status);
        if let Some(r) = &self.reason {
            let _ = writeln!(s, "- reason: {}", cell(r));
        }
        let _ = writeln!(
            s,
            "- reference (μ₀, φ₀): {}",
            self.reference.as_deref().unwrap_or("none")
        );
        if !self.unsteady_pooled.is_empty() {
            let _ = writeln!(
                s,
                "- pooled although not steady by the criteria (--include-unsteady): {}",
                self.unsteady_pooled.join(", ")
            );
        }
        let budget = if self.residual_filter == ResidualFilter::Paper {
            "|R|/χ < 0.1, the paper's budget"
        } else {
            "|R + D^spin|/χ < 0.1, the budget closed with the spin flux"
        };
        let _ = writeln!(
            s,
            "- points passing the filters ({budget}): {}",
            self.n_points
        );
        let _ = writeln!(s, "\n## Runs\n");
        let _ = writeln!(
            s,
            "| run | family | steady | converged | points | used | why not steady |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|");
        for r in &self.runs {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} |",
                cell(&r.name),
                cell(&r.family),
                if r.steady { "yes" } else { "no" },
                if r.converged { "yes" } else { "no" },
                r.points,
                r.points_used,
                cell(r.why_not.as_deref().unwrap_or(""))
            );
        }
        s
    }

    /// points.csv: one row per point of every run, used or not.
    pub fn points_csv(&self) -> String {
        let mut s = String::from("run,family,used,y");
        for (key, _, _) in RunPoint::new(&dummy(), None, None).columns() {
            let _ = write!(s, ",{key},{key}_se");
        }
        s.push('\n');
        for ((run, points), used) in self.runs.iter().zip(&self.points).zip(&self.used) {
            for (p, &u) in points.iter().zip(used) {
                let _ = write!(
                    s,
                    "{},{},{},{}",
                    csv_field(&run.name),
                    csv_field(&run.family),
                    u,
                    csv_num(p.y)
                );
                for (_, v, e) in p.columns() {
                    let _ = write!(s, ",{},{}", csv_num(v), csv_num(e));
                }
                s.push('\n');
            }
        }
        s
    }

    /// The command's stdout: one line per run, then our row and the
    /// paper's.
    pub fn summary_text(&self) -> String {
        let mut s = String::new();
        for r in &self.runs {
            let _ = writeln!(
                s,
                "{}  {}  {}  converged {}  points {} used {}{}",
                r.name,
                r.family,
                if r.steady { "steady" } else { "NOT STEADY" },
                if r.converged { "yes" } else { "no" },
                r.points,
                r.points_used,
                r.why_not
                    .as_ref()
                    .map_or(String::new(), |w| format!("  ({w})"))
            );
        }
        let _ = writeln!(s, "| | μ₀ | φ₀ | m_X | m_K | m_g | m_μ | r |");
        let _ = writeln!(s, "{}", self.row());
        if let Some(p) = paper_fits().iter().find(|p| p.dim == self.dim) {
            let _ = writeln!(s, "{}", paper_row(p));
        }
        let _ = writeln!(
            s,
            "status {}{}; reference {}; {} points",
            self.status,
            self.reason
                .as_ref()
                .map_or(String::new(), |r| format!(" ({r})")),
            self.reference.as_deref().unwrap_or("none"),
            self.n_points
        );
        s
    }
}

/// A point only for the column names.
fn dummy() -> CoefficientPoint {
    CoefficientPoint::default()
}

#[cfg(test)]
mod tests {
    use super::*;

    const PHI0: f64 = 0.611;
    const MU0: f64 = 0.32;
    const M3D: [f64; 4] = [33.4, 37.6, 39.4, 12.3];
    const F0: [f64; 4] = [0.8, 1.5, 2.0, MU0];

    fn eval(k: usize, phi: f64) -> f64 {
        let b = -M3D[k] * F0[k] / PHI0;
        F0[k] - b * PHI0 + b * phi
    }

    fn point(phi: f64, alpha: f64, homogeneous: bool, i: f64) -> RunPoint {
        let p = CoefficientPoint {
            phi,
            inertial_number: i,
            relative_diffusion: alpha,
            residual_ratio: 0.02,
            closed_residual_ratio: 0.01,
            fluidity_scaled: eval(0, phi),
            dissipation_scaled: eval(1, phi),
            conductivity_scaled: Some(eval(2, phi)),
            temperature_gradient_ratio: 0.3,
            mu: eval(3, phi),
            homogeneous,
        };
        RunPoint::new(&p, (!homogeneous).then_some(phi * 10.0), Some(0.01))
    }

    fn run(name: &str, steady: bool, points: Vec<RunPoint>) -> RunPoints {
        RunPoints {
            name: name.into(),
            file: format!("{name}/profiles.json"),
            dim: 3,
            family: "shear-gravity".into(),
            steady,
            why_not: (!steady).then(|| "drifting".into()),
            converged: steady,
            points,
        }
    }

    fn runs() -> Vec<RunPoints> {
        let het = |off: f64| {
            (0..20)
                .map(|i| {
                    point(
                        0.612 + 0.001 * i as f64 + off,
                        [0.1, 0.4, 0.7][i % 3],
                        false,
                        1e-3,
                    )
                })
                .collect::<Vec<_>>()
        };
        vec![
            run("low", true, vec![point(PHI0, 0.0, true, 1e-4)]),
            run("grav-a", true, het(0.0)),
            run("grav-b", true, het(0.0005)),
            // Not steady, and off the laws: must not count.
            run(
                "chute",
                false,
                (0..10)
                    .map(|i| {
                        let mut p = point(0.62 + 0.001 * i as f64, 0.3, false, 1e-3);
                        p.mu = Some(5.0);
                        p
                    })
                    .collect(),
            ),
        ]
    }

    #[test]
    fn the_table_is_the_direct_fit_of_the_steady_runs_points() {
        let rs = runs();
        let t = aggregate(&rs, &FitSettings::default()).unwrap();
        let direct: Vec<CoefficientPoint> = rs
            .iter()
            .filter(|r| r.steady)
            .flat_map(|r| r.points.iter().map(RunPoint::coefficient_point))
            .collect();
        let mut d = fit_coefficients(&direct, &FitSettings::default());
        d.reference.as_mut().unwrap().source = "homogeneous run low".into();
        assert_eq!(t.fits, d);
        assert_eq!(t.status, "ok");
        assert_eq!(t.reference.as_deref(), Some("homogeneous run low"));
        assert!((t.m_x.unwrap() - 37.6).abs() < 1e-8);
        assert!((t.r.unwrap() - 0.157).abs() < 5e-4);
        assert_eq!(t.n_points, 41);
        assert_eq!(t.runs[3].points_used, 0);
        assert_eq!(t.runs[3].why_not.as_deref(), Some("drifting"));
        assert!(t.runs[1].points_used > 0);
        let json = serde_json::to_value(&t).unwrap();
        for key in [
            "version",
            "dim",
            "runs",
            "n_points",
            "mu0",
            "phi0",
            "phi0_error",
            "m_g",
            "m_g_error",
            "m_X",
            "m_X_error",
            "m_X_stat",
            "m_X_cut",
            "m_K",
            "m_mu",
            "r",
            "r_error",
            "reference",
            "status",
            "fits",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert!(json.get("reason").is_none());
        // points.csv: a header and one row per point of every run.
        let csv = t.points_csv();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 1 + 1 + 20 + 20 + 10);
        assert!(lines[0].starts_with("run,family,used,y,phi,phi_se,I,I_se,alpha"));
        assert!(lines[0].ends_with("mu,mu_se,Theta,Theta_se"));
        assert!(
            lines[1].starts_with("low,shear-gravity,true,,0.611,"),
            "{}",
            lines[1]
        );
        assert!(lines
            .last()
            .unwrap()
            .starts_with("chute,shear-gravity,false,"));
        assert!(lines.iter().all(|l| l.split(',').count() == 24));
        // table.md: both paper rows and ours under the 3D one.
        let md = t.markdown();
        let i3 = md
            .find("| 3D paper | 0.32 | 0.611 ± 0.002 | 37.6 ± 15.7")
            .unwrap();
        let ours = md.find("| 3D ours | 0.320 | 0.6110 ± ").unwrap();
        let i2 = md.find("| 2D paper | 0.23 | 0.825 ± 0.001").unwrap();
        assert!(i3 < ours && ours < i2, "{md}");
        assert!(
            md.contains("| chute | shear-gravity | no | no | 10 | 0 | drifting |"),
            "{md}"
        );
    }

    #[test]
    fn without_a_homogeneous_run_the_status_says_so() {
        let rs: Vec<RunPoints> = runs().into_iter().skip(1).collect();
        let t = aggregate(&rs, &FitSettings::default()).unwrap();
        assert_eq!(t.status, "reference-not-homogeneous");
        assert!(t.reason.is_some());
        assert_eq!(
            t.reference.as_deref(),
            Some("lowest-I point of a heterogeneous run (grav-a)")
        );
    }

    #[test]
    fn mixed_dimensions_and_no_runs_are_errors() {
        let mut rs = runs();
        rs[2].dim = 2;
        let e = aggregate(&rs, &FitSettings::default()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "runs of different dimensions: low is 3D, grav-b is 2D"
        );
        assert_eq!(
            aggregate(&[], &FitSettings::default()).unwrap_err(),
            AggregateError::NoRuns
        );
    }

    #[test]
    fn names_are_made_unique() {
        let n: Vec<String> = ["a", "b", "a", "a-2", "a"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(unique_names(&n), ["a", "b", "a-2", "a-2-2", "a-3"]);
    }

    #[test]
    fn csv_fields_are_quoted() {
        assert_eq!(csv_field("a,b"), "\"a,b\"");
        assert_eq!(csv_field("say \"x\""), "\"say \"\"x\"\"\"");
        assert_eq!(csv_field("plain"), "plain");
    }
}

/// The reference point extrapolated to `I → 0`: least-squares lines
/// `μ = μ₀ + a I` and `φ = φ₀ + b I` through the homogeneous points of the
/// steady runs, evaluated at `I = 0`. For sweeps whose lowest affordable `I`
/// is above the paper's `O(10⁻⁴)` (a strain of a few at `I = 10⁻⁴` is about
/// 10⁸ steps): the dense limit of `μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I)` is
/// linear in `I`. Needs two or more points at distinct `I`.
///
/// `include_unsteady`: also the runs that are not steady (as
/// [`aggregate_all`] pools them).
pub fn extrapolated_reference(
    runs: &[RunPoints],
    include_unsteady: bool,
) -> Result<GivenReference, String> {
    let pts: Vec<(f64, f64, f64)> = runs
        .iter()
        .filter(|r| include_unsteady || r.steady)
        .flat_map(|r| &r.points)
        .filter(|p| p.homogeneous)
        .filter_map(|p| Some((p.inertial_number?, p.mu?, p.phi?)))
        .filter(|(i, m, f)| i.is_finite() && m.is_finite() && f.is_finite() && *i > 0.0)
        .collect();
    let n = pts.len() as f64;
    let mean = |f: &dyn Fn(&(f64, f64, f64)) -> f64| pts.iter().map(f).sum::<f64>() / n;
    let (mi, mm, mf) = (mean(&|p| p.0), mean(&|p| p.1), mean(&|p| p.2));
    let sii: f64 = pts.iter().map(|p| (p.0 - mi).powi(2)).sum();
    if pts.len() < 2 || sii.is_nan() || sii <= 0.0 {
        return Err(format!(
            "extrapolating the reference to I -> 0 needs homogeneous points (of steady runs, unless --include-unsteady) at two or more inertial numbers; found {}",
            pts.len()
        ));
    }
    let slope = |y: &dyn Fn(&(f64, f64, f64)) -> f64, my: f64| {
        pts.iter().map(|p| (p.0 - mi) * (y(p) - my)).sum::<f64>() / sii
    };
    let (a, b) = (slope(&|p| p.1, mm), slope(&|p| p.2, mf));
    let (mu0, phi0) = (mm - a * mi, mf - b * mi);
    let lo = pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let hi = pts.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    Ok(GivenReference {
        mu0,
        phi0,
        source: format!(
            "extrapolated to I -> 0 from {} homogeneous runs (I {lo:.2e} to {hi:.2e}; dmu/dI {a:.3}, dphi/dI {b:.3})",
            pts.len()
        ),
    })
}

#[cfg(test)]
mod extrapolation_tests {
    use super::*;

    fn run(i: f64, steady: bool) -> RunPoints {
        let p = RunPoint {
            inertial_number: Some(i),
            mu: Some(0.32 + 0.8 * i),
            phi: Some(0.611 - 0.27 * i),
            homogeneous: true,
            ..RunPoint::default()
        };
        RunPoints {
            name: format!("ss-{i}"),
            file: String::new(),
            dim: 3,
            family: "simple-shear".into(),
            steady,
            why_not: None,
            converged: true,
            points: vec![p],
        }
    }

    /// Points on the lines `μ = 0.32 + 0.8 I`, `φ = 0.611 − 0.27 I` give
    /// back their intercepts (analytic); a non-steady run is left out; one
    /// inertial number is not enough.
    #[test]
    fn the_intercepts_of_exact_lines() {
        let runs = [
            run(1e-2, true),
            run(3e-3, true),
            run(1e-3, true),
            run(0.5, false),
        ];
        let r = extrapolated_reference(&runs, false).unwrap();
        assert!((r.mu0 - 0.32).abs() < 1e-12, "{r:?}");
        assert!((r.phi0 - 0.611).abs() < 1e-12, "{r:?}");
        assert!(r.source.contains("from 3 homogeneous runs"), "{}", r.source);
        let e = extrapolated_reference(&runs[..1], false).unwrap_err();
        // With the non-steady run (off the lines) pooled, the intercepts move.
        let all = extrapolated_reference(&runs, true).unwrap();
        assert!(
            all.source.contains("from 4 homogeneous runs"),
            "{}",
            all.source
        );
        assert!(e.contains("two or more"), "{e}");
    }
}
