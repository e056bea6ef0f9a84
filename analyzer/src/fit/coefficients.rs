//! The fit pipeline (analyzer/README.md, Fits and the exponent r): coarse-grained
//! points to the fits of `g d̄/√T`, `𝒳`, `𝒦` and `μ` against φ, their slopes
//! `m` ([`m_f`]), the exponent r ([`exponent_r`]) and the error bars from the
//! α cut-offs. Pure functions of plain data.
//!
//! 1. Points (one per y-bin of a heterogeneous run, one per homogeneous run)
//!    are kept when all their fields used are finite, `0 ≤ α ≤ 1`,
//!    `I > 1e-6` and `|R|/χ < 0.1`. For `𝒦` also `α > 0.05`,
//!    `|dT/dy| d̄/T > 0.05` and `𝒦` defined. The steadiness filter reads
//!    the budget closed with the spin part of the contact energy flux,
//!    `|R + D^spin|/χ`, by default, or the paper's `|R|/χ`
//!    ([`FitSettings::residual`]; analyzer/README.md, Fits and the
//!    exponent r, says why).
//! 2. `μ₀` and a first `φ₀` come from a given reference
//!    ([`FitSettings::reference`]) when there is one, else from the kept
//!    homogeneous point of lowest I; if no homogeneous point is kept, from the
//!    kept point of lowest I, and the status is then
//!    [`FitStatus::ReferenceNotHomogeneous`], not `Ok`
//!    ([`CoefficientReport::reference`] says where the reference came from).
//! 3. For each α cut-off — central `α < alpha_central` (0.8), tight
//!    `α < alpha_tight` (0.6), all `α ≤ 1` — the points with `φ ≥ φ₀`
//!    (first estimate; the paper uses it "to exclude subcritical data") are
//!    fitted with [`odr_line`] (orthogonal distance after scaling both axes by
//!    their standard deviations). The fit of `μ(φ)` at that cut-off gives the
//!    refined `φ₀ = (μ₀ − a)/b`, the φ where the fit equals `μ₀`, and every
//!    `m_f` of that cut-off uses this refined `φ₀` (the paper's
//!    "self-consistent set of coefficients"; the selection itself is not
//!    repeated with the refined value).
//! 4. Reported: the central fits and two parts of each error bar:
//!    - the statistical part (`m_stat`, `phi0_stat`, `r_stat`): the
//!      delete-one jackknife of the *whole* central cut-off fit. Each point
//!      that enters any of the four fits is left out in turn, every fit it
//!      belongs to is redone without it ([`leave_one_out_lines`]), `φ₀` is
//!      refined again from the replicate `μ(φ)` line, and `m_f` and r are
//!      recomputed from the replicate lines and `φ₀`;
//!      `σ² = (n−1)/n Σ_j (θ_(j) − θ̄)²` over the n points. The errors of the
//!      slopes and of `φ₀` and their correlations (all fits share the
//!      points, and every `m_f` shares `φ₀`) are thus propagated to `m_f`
//!      and r without linearisation;
//!    - the cut-off part (`m_cut`, `phi0_cut`, `r_cut`): the largest
//!      `|θ_central − θ|` over the tight and the all-α fits;
//!    - `m_error`, `phi0_error`, `r_error`: the two in quadrature, present
//!      only when both are.
//! 5. A fit needs `min_points` points spanning at least `min_phi_span` in φ
//!    and a defined line; otherwise it is absent and the status says why.
//!    The status is [`FitStatus::Ok`] when all four central fits exist.

use serde::{Deserialize, Serialize};

use super::exponent::{exponent_r, m_f, NoPositiveRoot};
use super::odr::{leave_one_out_lines, odr_line, LineFit};

/// Points with `I` at or below this are dropped ("sparsity", analyzer/README.md, Fits and the exponent r).
pub const MIN_INERTIAL_NUMBER: f64 = 1e-6;
/// Points with `|R|/χ` at or above this are dropped (not steady, analyzer/README.md, Fits and the exponent r).
pub const MAX_RESIDUAL_RATIO: f64 = 0.1;
/// `𝒦` is used only where `α` exceeds this (analyzer/README.md, Fits and the exponent r).
pub const CONDUCTIVITY_MIN_ALPHA: f64 = 0.05;
/// `𝒦` is used only where `|dT/dy| d̄/T` exceeds this (analyzer/README.md, Fits and the exponent r).
pub const CONDUCTIVITY_MIN_GRADIENT: f64 = 0.05;

/// Which residual the steadiness filter `|R|/χ < 0.1` reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ResidualFilter {
    /// `R + D^spin`: the budget closed with the spin part of the contact
    /// energy flux (the default).
    #[default]
    Closed,
    /// The paper's `R = P + D − χ`.
    Paper,
}

impl ResidualFilter {
    /// `closed` or `paper`.
    pub fn name(self) -> &'static str {
        match self {
            ResidualFilter::Closed => "closed",
            ResidualFilter::Paper => "paper",
        }
    }

    /// The ratio of `p` this filter reads.
    pub fn ratio(self, p: &CoefficientPoint) -> f64 {
        match self {
            ResidualFilter::Closed => p.closed_residual_ratio,
            ResidualFilter::Paper => p.residual_ratio,
        }
    }
}

/// A reference point `(μ₀, φ₀)` given from outside the fitted points: a
/// table.json of an earlier `fit`, or numbers on the command line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct GivenReference {
    /// `μ₀`.
    pub mu0: f64,
    /// `φ₀`: the first estimate, which selects `φ ≥ φ₀` (the fit refines it).
    pub phi0: f64,
    /// Where it came from, in words: `given (--reference FILE)` or
    /// `given (--mu0/--phi0)`.
    pub source: String,
}

/// Settings of [`fit_coefficients`]; the analyzer/README.md, Fits and the exponent r filter thresholds are the
/// module constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct FitSettings {
    /// Central α cut-off, points with `α < alpha_central` (0.8).
    pub alpha_central: f64,
    /// Tight α cut-off for the error bar, `α < alpha_tight` (0.6).
    pub alpha_tight: f64,
    /// Fewest points a fit accepts (default 5; values below 2 act as 2).
    pub min_points: usize,
    /// Smallest φ range (max − min) a fit accepts (default 0.005).
    pub min_phi_span: f64,
    /// A given reference `(μ₀, φ₀)`, used instead of the lowest-I point
    /// (default none).
    pub reference: Option<GivenReference>,
    /// The residual of the steadiness filter (default the closed budget).
    pub residual: ResidualFilter,
}

impl Default for FitSettings {
    fn default() -> Self {
        FitSettings {
            alpha_central: 0.8,
            alpha_tight: 0.6,
            min_points: 5,
            min_phi_span: 0.005,
            reference: None,
            residual: ResidualFilter::Closed,
        }
    }
}

/// One data point of the analyzer/README.md, Fits and the exponent r fits: a y-bin of a heterogeneous run, or the
/// bin average of a homogeneous-shear run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CoefficientPoint {
    /// Packing fraction φ.
    pub phi: f64,
    /// Inertial number `I = γ̇ d̄ √(ρ/p)`.
    pub inertial_number: f64,
    /// Relative diffusion `α = D/χ`.
    pub relative_diffusion: f64,
    /// Steadiness residual `|R|/χ`, `R = P + D − χ` (the paper's).
    pub residual_ratio: f64,
    /// The closed budget's `|R + D^spin|/χ`.
    pub closed_residual_ratio: f64,
    /// Scaled fluidity `g d̄/√T`.
    pub fluidity_scaled: f64,
    /// Scaled dissipation `𝒳 = χ d̄/(p√T)`.
    pub dissipation_scaled: f64,
    /// Scaled conductivity `𝒦 = κ√T/(p d̄)`; `None` where κ is undefined.
    pub conductivity_scaled: Option<f64>,
    /// `|dT/dy| d̄/T`.
    pub temperature_gradient_ratio: f64,
    /// Stress ratio `μ = σ_xy/p`.
    pub mu: f64,
    /// Whether the point is a homogeneous-shear run (candidates for `μ₀`).
    pub homogeneous: bool,
}

/// Whether the fits could be made.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum FitStatus {
    /// All four central fits exist.
    Ok,
    /// At least one central fit is missing; `reason` names each and why.
    InsufficientData {
        /// Human-readable explanation (point counts, φ span, degeneracy).
        reason: String,
    },
    /// All four central fits exist, but `μ₀` and `φ₀` come from the lowest-I
    /// point of a heterogeneous run, not from a homogeneous shear or a given
    /// reference (the paper takes them from the lowest-I homogeneous shear).
    ReferenceNotHomogeneous {
        /// Which point was taken.
        reason: String,
    },
}

impl FitStatus {
    /// `ok`, `insufficient-data` or `reference-not-homogeneous`.
    pub fn name(&self) -> &'static str {
        match self {
            FitStatus::Ok => "ok",
            FitStatus::InsufficientData { .. } => "insufficient-data",
            FitStatus::ReferenceNotHomogeneous { .. } => "reference-not-homogeneous",
        }
    }

    /// The reason, unless the status is `Ok`.
    pub fn reason(&self) -> Option<&str> {
        match self {
            FitStatus::Ok => None,
            FitStatus::InsufficientData { reason }
            | FitStatus::ReferenceNotHomogeneous { reason } => Some(reason),
        }
    }
}

/// What kind of point `μ₀`, `φ₀` came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceKind {
    /// The lowest-I homogeneous point among the fitted points.
    Homogeneous,
    /// [`FitSettings::reference`].
    Given,
    /// The lowest-I point of all, none being homogeneous.
    LowestIHeterogeneous,
}

/// Where `μ₀` and the first `φ₀` came from.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FitReference {
    /// The kind of point.
    pub kind: ReferenceKind,
    /// In words: `homogeneous point` / `lowest-I point of a heterogeneous
    /// run` (a caller that knows the runs names them, see
    /// [`crate::fit::table`]), or the given reference's source.
    pub source: String,
    /// Index of the reference point in the input points (none when given).
    pub point: Option<usize>,
}

/// One coefficient's central fit `a + bφ` and its slope `m_f`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CoefficientFit {
    /// Intercept of the central fit.
    pub a: f64,
    /// Slope of the central fit.
    pub b: f64,
    /// `m_f = −bφ₀/(a + bφ₀)` with the central refined `φ₀`.
    pub m: f64,
    /// `√(m_stat² + m_cut²)` (`f64::INFINITY`, serialised as null, when
    /// either part is unknown).
    pub m_error: f64,
    /// Jackknife standard error of `m` over the points of the central fits
    /// (module documentation, step 4; `f64::INFINITY` when not estimable).
    pub m_stat: f64,
    /// Largest `|m − m_alt|` over the tight and all-α fits present
    /// (`f64::INFINITY` when neither exists).
    pub m_cut: f64,
    /// Number of points in the central fit.
    pub n: usize,
    /// Jackknife standard error of `a` (see [`crate::fit::odr`]).
    pub sigma_a: f64,
    /// Jackknife standard error of `b`.
    pub sigma_b: f64,
    /// Smallest φ among the fitted points.
    pub phi_min: f64,
    /// Largest φ among the fitted points.
    pub phi_max: f64,
    /// `m_f` of the tight-cut-off fit (`α < alpha_tight`), if it exists.
    pub m_tight: Option<f64>,
    /// `m_f` of the all-α fit (`α ≤ 1`), if it exists.
    pub m_all: Option<f64>,
}

/// How many points the analyzer/README.md, Fits and the exponent r filters removed, by the first filter failed.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FilterCounts {
    /// φ, I, α, |R|/χ or μ not finite.
    pub non_finite: usize,
    /// α outside `[0, 1]`.
    pub alpha_out_of_range: usize,
    /// `I ≤ 1e-6`.
    pub low_inertial_number: usize,
    /// `|R|/χ ≥ 0.1`.
    pub not_steady: usize,
}

impl std::fmt::Display for FilterCounts {
    /// What the filters removed, in words ("2 points with α outside [0, 1],
    /// 1 point with |R|/χ ≥ 0.1"; "no point" when none).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = [
            (self.non_finite, "with a value not finite"),
            (self.alpha_out_of_range, "with α outside [0, 1]"),
            (self.low_inertial_number, "with I ≤ 1e-6"),
            (self.not_steady, "with |R|/χ ≥ 0.1"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|&(n, what)| format!("{n} point{} {what}", if n == 1 { "" } else { "s" }))
        .collect();
        if parts.is_empty() {
            f.write_str("no point")
        } else {
            f.write_str(&parts.join(", "))
        }
    }
}

/// Result of [`fit_coefficients`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CoefficientReport {
    /// Whether all four central fits exist.
    pub status: FitStatus,
    /// Points that passed the filters.
    pub n_points: usize,
    /// `φ₀`: refined from the central `μ(φ)` fit when it exists, else the first
    /// estimate (the reference point's φ); `None` without any point.
    pub phi0: Option<f64>,
    /// `μ₀`, the reference point's μ.
    pub mu0: Option<f64>,
    /// Central fit of `g d̄/√T` (slope `m_g`, not used for r).
    pub fluidity: Option<CoefficientFit>,
    /// Central fit of `𝒳` (slope `m_X`).
    pub dissipation: Option<CoefficientFit>,
    /// Central fit of `𝒦` (slope `m_K`).
    pub conductivity: Option<CoefficientFit>,
    /// Central fit of `μ` (slope `m_μ`).
    pub friction: Option<CoefficientFit>,
    /// r from the central `m_X, m_K, m_μ`.
    pub r: Option<f64>,
    /// `√(r_stat² + r_cut²)`, when both are known.
    pub r_error: Option<f64>,
    /// Jackknife standard error of r over the points of the central fits
    /// (none when a replicate has no positive root).
    pub r_stat: Option<f64>,
    /// Largest `|r − r_alt|` over the alternative cut-offs that give a root.
    pub r_cut: Option<f64>,
    /// Why r or an alternative r is missing, if it is.
    pub r_message: Option<String>,
    /// The first `φ₀` estimate (reference point's φ), used to select `φ ≥ φ₀`.
    pub phi0_initial: Option<f64>,
    /// `√(phi0_stat² + phi0_cut²)`, when both are known.
    pub phi0_error: Option<f64>,
    /// Jackknife standard error of the refined `φ₀`.
    pub phi0_stat: Option<f64>,
    /// Largest `|φ₀ − φ₀_alt|` over the alternative cut-offs' `μ(φ)` fits.
    pub phi0_cut: Option<f64>,
    /// Whether `μ₀`, `φ₀` came from a homogeneous point (else from a given
    /// reference or the lowest-I point of all).
    pub mu0_from_homogeneous: bool,
    /// Where `μ₀`, `φ₀` came from (none without any point or reference).
    pub reference: Option<FitReference>,
    /// r with the tight cut-off's slopes.
    pub r_tight: Option<f64>,
    /// r with the all-α slopes.
    pub r_all: Option<f64>,
    /// Points removed by the filters.
    pub excluded: FilterCounts,
    /// Per input point, whether it entered one of the central fits (not
    /// serialised).
    #[serde(skip)]
    pub used: Vec<bool>,
}

/// The four fitted quantities, in report order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Quantity {
    Fluidity,
    Dissipation,
    Conductivity,
    Friction,
}

impl Quantity {
    const ALL: [Quantity; 4] = [
        Quantity::Fluidity,
        Quantity::Dissipation,
        Quantity::Conductivity,
        Quantity::Friction,
    ];

    fn name(self) -> &'static str {
        match self {
            Quantity::Fluidity => "fluidity g d/sqrt(T)",
            Quantity::Dissipation => "dissipation X",
            Quantity::Conductivity => "conductivity K",
            Quantity::Friction => "friction mu",
        }
    }

    /// The quantity's value at a point, `None` when it is not used there.
    fn value(self, p: &CoefficientPoint) -> Option<f64> {
        let v = match self {
            Quantity::Fluidity => Some(p.fluidity_scaled),
            Quantity::Dissipation => Some(p.dissipation_scaled),
            Quantity::Friction => Some(p.mu),
            Quantity::Conductivity => {
                if p.relative_diffusion > CONDUCTIVITY_MIN_ALPHA
                    && p.temperature_gradient_ratio.abs() > CONDUCTIVITY_MIN_GRADIENT
                {
                    p.conductivity_scaled
                } else {
                    None
                }
            }
        };
        v.filter(|v| v.is_finite())
    }
}

/// An α cut-off: `α < limit`, or `α ≤ 1` for the all-data fit.
#[derive(Clone, Copy, Debug)]
enum Cutoff {
    Below(f64),
    All,
}

impl Cutoff {
    fn admits(self, alpha: f64) -> bool {
        match self {
            Cutoff::Below(limit) => alpha < limit,
            Cutoff::All => true,
        }
    }

    fn describe(self) -> String {
        match self {
            Cutoff::Below(limit) => format!("alpha < {limit}"),
            Cutoff::All => "alpha <= 1".to_string(),
        }
    }
}

/// One line fit with its φ range, its points and its leave-one-out lines.
#[derive(Clone, Debug)]
struct RawFit {
    line: LineFit,
    phi_min: f64,
    phi_max: f64,
    /// Indices (into the kept points, ascending) of the fitted points.
    members: Vec<usize>,
    /// The line without each member, parallel to `members`.
    loo: Vec<Option<(f64, f64)>>,
}

impl RawFit {
    /// The line without kept point `j`: the full line when `j` is not a
    /// member; `None` when that subset has no line.
    fn line_without(&self, j: usize) -> Option<(f64, f64)> {
        match self.members.binary_search(&j) {
            Ok(k) => self.loo.get(k).copied().flatten(),
            Err(_) => Some((self.line.a, self.line.b)),
        }
    }
}

/// The jackknife standard errors of one cut-off's whole fit (module
/// documentation, step 4).
#[derive(Clone, Debug, Default)]
struct Jackknife {
    phi0: Option<f64>,
    m: [Option<f64>; 4],
    r: Option<f64>,
}

/// Fits of one cut-off: `φ₀` from `μ(φ)` and the slopes of each quantity.
#[derive(Clone, Debug)]
struct CutoffFits {
    phi0: Option<f64>,
    fits: [Result<(RawFit, f64), String>; 4],
    stat: Jackknife,
}

impl CutoffFits {
    fn m(&self, q: Quantity) -> Option<f64> {
        self.fits[q as usize].as_ref().ok().map(|(_, m)| *m)
    }

    fn r(&self) -> Option<Result<f64, NoPositiveRoot>> {
        let mx = self.m(Quantity::Dissipation)?;
        let mk = self.m(Quantity::Conductivity)?;
        let mmu = self.m(Quantity::Friction)?;
        Some(exponent_r(mx, mk, mmu))
    }
}

/// Whether a point passes the common analyzer/README.md, Fits and the exponent r filters; counts the failures.
fn passes(p: &CoefficientPoint, residual: ResidualFilter, counts: &mut FilterCounts) -> bool {
    let ratio = residual.ratio(p);
    let finite = [p.phi, p.inertial_number, p.relative_diffusion, ratio, p.mu]
        .iter()
        .all(|v| v.is_finite());
    if !finite {
        counts.non_finite += 1;
        false
    } else if !(0.0..=1.0).contains(&p.relative_diffusion) {
        counts.alpha_out_of_range += 1;
        false
    } else if p.inertial_number <= MIN_INERTIAL_NUMBER {
        counts.low_inertial_number += 1;
        false
    } else if ratio.abs() >= MAX_RESIDUAL_RATIO {
        counts.not_steady += 1;
        false
    } else {
        true
    }
}

/// Fit one quantity over the kept points with `φ ≥ phi0_initial` admitted by
/// the cut-off; `Err` explains a missing fit.
fn fit_quantity(
    kept: &[&CoefficientPoint],
    q: Quantity,
    cutoff: Cutoff,
    phi0_initial: f64,
    settings: &FitSettings,
) -> Result<RawFit, String> {
    let (mut xs, mut ys, mut members) = (Vec::new(), Vec::new(), Vec::new());
    for (j, p) in kept.iter().enumerate() {
        if p.phi >= phi0_initial && cutoff.admits(p.relative_diffusion) {
            if let Some(v) = q.value(p) {
                xs.push(p.phi);
                ys.push(v);
                members.push(j);
            }
        }
    }
    let min_points = settings.min_points.max(2);
    let what = format!(
        "{}: {} points with phi >= phi0 = {phi0_initial:.5} and {}",
        q.name(),
        xs.len(),
        cutoff.describe()
    );
    if xs.len() < min_points {
        return Err(format!("{what} (need {min_points})"));
    }
    let phi_min = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let phi_max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if phi_max - phi_min < settings.min_phi_span {
        return Err(format!(
            "{what} span phi over {:.3e} < min-phi-span {:.3e}",
            phi_max - phi_min,
            settings.min_phi_span
        ));
    }
    let line = odr_line(&xs, &ys)
        .ok_or_else(|| format!("{what} have no defined line (no spread or no correlation)"))?;
    let loo = leave_one_out_lines(&xs, &ys).unwrap_or_else(|| vec![None; xs.len()]);
    Ok(RawFit {
        line,
        phi_min,
        phi_max,
        members,
        loo,
    })
}

/// The refined `φ₀ = (μ₀ − a)/b` of a `μ(φ)` line, if finite.
fn refined_phi0(a: f64, b: f64, mu0: f64) -> Option<f64> {
    let phi0 = (mu0 - a) / b;
    (b != 0.0 && phi0.is_finite()).then_some(phi0)
}

/// `√((n−1)/n Σ (θ_j − θ̄)²)` of the replicates; `None` when one is missing
/// or there are fewer than 2.
fn jackknife_error(replicates: &[Option<f64>]) -> Option<f64> {
    let values: Option<Vec<f64>> = replicates
        .iter()
        .map(|v| v.filter(|v| v.is_finite()))
        .collect();
    let values = values?;
    let n = values.len();
    if n < 2 {
        return None;
    }
    let nf = n as f64;
    let mean = values.iter().sum::<f64>() / nf;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() * (nf - 1.0) / nf;
    Some(var.sqrt())
}

/// The jackknife of a cut-off's whole fit: each point of any fit left out
/// in turn, `φ₀`, every `m_f` and r recomputed.
fn jackknife(raw: &[Result<RawFit, String>; 4], mu0: f64) -> Jackknife {
    let mut union: Vec<usize> = raw
        .iter()
        .flatten()
        .flat_map(|f| f.members.iter().copied())
        .collect();
    union.sort_unstable();
    union.dedup();
    let mut phi0s = Vec::with_capacity(union.len());
    let mut ms: [Vec<Option<f64>>; 4] = Default::default();
    let mut rs = Vec::with_capacity(union.len());
    for &j in &union {
        let lines: [Option<(f64, f64)>; 4] =
            std::array::from_fn(|q| raw[q].as_ref().ok().and_then(|f| f.line_without(j)));
        let phi0 = lines[Quantity::Friction as usize].and_then(|(a, b)| refined_phi0(a, b, mu0));
        phi0s.push(phi0);
        let m: [Option<f64>; 4] = std::array::from_fn(|q| {
            let (a, b) = lines[q]?;
            Some(m_f(a, b, phi0?)).filter(|m| m.is_finite())
        });
        for q in 0..4 {
            ms[q].push(m[q]);
        }
        rs.push(
            m[Quantity::Dissipation as usize]
                .zip(m[Quantity::Conductivity as usize])
                .zip(m[Quantity::Friction as usize])
                .and_then(|((x, k), mu)| exponent_r(x, k, mu).ok()),
        );
    }
    Jackknife {
        phi0: jackknife_error(&phi0s),
        m: std::array::from_fn(|q| raw[q].is_ok().then(|| jackknife_error(&ms[q])).flatten()),
        r: jackknife_error(&rs),
    }
}

/// All fits of one cut-off.
fn fit_cutoff(
    kept: &[&CoefficientPoint],
    cutoff: Cutoff,
    mu0: f64,
    phi0_initial: f64,
    settings: &FitSettings,
) -> CutoffFits {
    let raw = Quantity::ALL.map(|q| fit_quantity(kept, q, cutoff, phi0_initial, settings));
    let phi0 = match &raw[Quantity::Friction as usize] {
        Ok(f) => refined_phi0(f.line.a, f.line.b, mu0),
        Err(_) => None,
    };
    let stat = jackknife(&raw, mu0);
    let fits = std::array::from_fn(|i| {
        let name = Quantity::ALL[i].name();
        let f = raw[i].clone()?;
        let phi0 = phi0.ok_or_else(|| {
            format!("{name}: phi0 undefined (the mu(phi) fit is missing or flat)")
        })?;
        let m = m_f(f.line.a, f.line.b, phi0);
        if m.is_finite() {
            Ok((f, m))
        } else {
            Err(format!("{name}: a + b phi0 = 0 at phi0 = {phi0}"))
        }
    });
    CutoffFits { phi0, fits, stat }
}

fn max_abs_diff(center: f64, others: impl IntoIterator<Item = Option<f64>>) -> Option<f64> {
    others
        .into_iter()
        .flatten()
        .map(|v| (v - center).abs())
        .reduce(f64::max)
}

/// `√(a² + b²)` when both parts are known.
fn quadrature(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    a.zip(b).map(|(a, b)| a.hypot(b)).filter(|e| e.is_finite())
}

/// The analyzer/README.md, Fits and the exponent r pipeline: filters, `μ₀`/`φ₀`, the orthogonal-distance fits
/// at the three α cut-offs, the slopes `m_f`, r and their error bars (see the
/// module documentation for each step and the choices made).
///
/// Never panics on data: too few points, too small a φ span or degenerate
/// data give [`FitStatus::InsufficientData`] with the reason.
pub fn fit_coefficients(points: &[CoefficientPoint], settings: &FitSettings) -> CoefficientReport {
    let mut excluded = FilterCounts::default();
    let (kept_index, kept): (Vec<usize>, Vec<&CoefficientPoint>) = points
        .iter()
        .enumerate()
        .filter(|(_, p)| passes(p, settings.residual, &mut excluded))
        .unzip();
    let lowest_i = |homogeneous_only: bool| {
        kept.iter()
            .filter(|p| p.homogeneous || !homogeneous_only)
            .min_by(|p, q| p.inertial_number.total_cmp(&q.inertial_number))
            .copied()
    };
    let index_of = |p: &CoefficientPoint| points.iter().position(|q| std::ptr::eq(q, p));
    let homogeneous_ref = lowest_i(true);
    // (μ₀, φ₀, where from).
    let reference: Option<(f64, f64, FitReference)> = match &settings.reference {
        Some(g) => Some((
            g.mu0,
            g.phi0,
            FitReference {
                kind: ReferenceKind::Given,
                source: g.source.clone(),
                point: None,
            },
        )),
        None => match homogeneous_ref {
            Some(p) => Some((
                p.mu,
                p.phi,
                FitReference {
                    kind: ReferenceKind::Homogeneous,
                    source: "homogeneous point".to_string(),
                    point: index_of(p),
                },
            )),
            None => lowest_i(false).map(|p| {
                (
                    p.mu,
                    p.phi,
                    FitReference {
                        kind: ReferenceKind::LowestIHeterogeneous,
                        source: "lowest-I point of a heterogeneous run".to_string(),
                        point: index_of(p),
                    },
                )
            }),
        },
    };
    let mut report = CoefficientReport {
        status: FitStatus::Ok,
        n_points: kept.len(),
        phi0: reference.as_ref().map(|r| r.1),
        mu0: reference.as_ref().map(|r| r.0),
        fluidity: None,
        dissipation: None,
        conductivity: None,
        friction: None,
        r: None,
        r_error: None,
        r_stat: None,
        r_cut: None,
        r_message: None,
        phi0_initial: reference.as_ref().map(|r| r.1),
        phi0_error: None,
        phi0_stat: None,
        phi0_cut: None,
        mu0_from_homogeneous: reference
            .as_ref()
            .is_some_and(|r| r.2.kind == ReferenceKind::Homogeneous),
        reference: reference.as_ref().map(|r| r.2.clone()),
        r_tight: None,
        r_all: None,
        excluded,
        used: vec![false; points.len()],
    };
    let Some((mu0, phi0_initial, _)) = reference else {
        report.status = FitStatus::InsufficientData {
            reason: format!(
                "no point passes the filters (0 <= alpha <= 1, I > {MIN_INERTIAL_NUMBER:e}, \
                 |R|/chi < {MAX_RESIDUAL_RATIO}, {} residual) out of {}: {}",
                settings.residual.name(),
                points.len(),
                report.excluded
            ),
        };
        report.r_message = Some("no data".to_string());
        return report;
    };

    let central = fit_cutoff(
        &kept,
        Cutoff::Below(settings.alpha_central),
        mu0,
        phi0_initial,
        settings,
    );
    let tight = fit_cutoff(
        &kept,
        Cutoff::Below(settings.alpha_tight),
        mu0,
        phi0_initial,
        settings,
    );
    let all = fit_cutoff(&kept, Cutoff::All, mu0, phi0_initial, settings);

    for f in central.fits.iter().flatten() {
        for &j in &f.0.members {
            report.used[kept_index[j]] = true;
        }
    }
    if let Some(phi0) = central.phi0 {
        report.phi0 = Some(phi0);
        report.phi0_cut = max_abs_diff(phi0, [tight.phi0, all.phi0]);
        report.phi0_stat = central.stat.phi0;
        report.phi0_error = quadrature(report.phi0_stat, report.phi0_cut);
    }

    let mut reasons = Vec::new();
    for q in Quantity::ALL {
        let fit = match &central.fits[q as usize] {
            Ok((raw, m)) => {
                let (m_tight, m_all) = (tight.m(q), all.m(q));
                let m_cut = max_abs_diff(*m, [m_tight, m_all]);
                let m_stat = central.stat.m[q as usize];
                Some(CoefficientFit {
                    a: raw.line.a,
                    b: raw.line.b,
                    m: *m,
                    m_error: quadrature(m_stat, m_cut).unwrap_or(f64::INFINITY),
                    m_stat: m_stat.unwrap_or(f64::INFINITY),
                    m_cut: m_cut.unwrap_or(f64::INFINITY),
                    n: raw.line.n,
                    sigma_a: raw.line.sigma_a,
                    sigma_b: raw.line.sigma_b,
                    phi_min: raw.phi_min,
                    phi_max: raw.phi_max,
                    m_tight,
                    m_all,
                })
            }
            Err(why) => {
                reasons.push(why.clone());
                None
            }
        };
        match q {
            Quantity::Fluidity => report.fluidity = fit,
            Quantity::Dissipation => report.dissipation = fit,
            Quantity::Conductivity => report.conductivity = fit,
            Quantity::Friction => report.friction = fit,
        }
    }
    if !reasons.is_empty() {
        report.status = FitStatus::InsufficientData {
            reason: reasons.join("; "),
        };
    } else if report
        .reference
        .as_ref()
        .is_some_and(|r| r.kind == ReferenceKind::LowestIHeterogeneous)
    {
        report.status = FitStatus::ReferenceNotHomogeneous {
            reason: format!(
                "mu0 = {mu0}, phi0 = {phi0_initial} from the lowest-I point (I = {:e}) of a \
                 heterogeneous run: no homogeneous run and no given reference",
                lowest_i(false).map_or(f64::NAN, |p| p.inertial_number)
            ),
        };
    }

    let mut messages = Vec::new();
    let mut alternative = |label: &str, fits: &CutoffFits| match fits.r() {
        Some(Ok(r)) => Some(r),
        Some(Err(e)) => {
            messages.push(format!("{label}: {e}"));
            None
        }
        None => {
            messages.push(format!(
                "{label}: r not computed (a fit of X, K or mu is missing)"
            ));
            None
        }
    };
    let r_central = alternative("central", &central);
    report.r_tight = alternative("tight", &tight);
    report.r_all = alternative("all alpha", &all);
    report.r = r_central;
    if let Some(r) = r_central {
        report.r_cut = max_abs_diff(r, [report.r_tight, report.r_all]);
        report.r_stat = central.stat.r;
        if report.r_stat.is_none() {
            messages.push("r_stat: a jackknife replicate has no positive root of W(r)".to_string());
        }
        report.r_error = quadrature(report.r_stat, report.r_cut);
    }
    if !messages.is_empty() {
        report.r_message = Some(messages.join("; "));
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    // ---- fit_coefficients --------------------------------------------------

    const PHI0: f64 = 0.611;
    const MU0: f64 = 0.32;
    /// m_g, m_X, m_K, m_μ of the paper's 3D table.
    const M3D: [f64; 4] = [33.4, 37.6, 39.4, 12.3];
    /// Values at φ₀ of g d/√T, 𝒳, 𝒦, μ.
    const F0: [f64; 4] = [0.8, 1.5, 2.0, MU0];

    /// `(a, b)` of `f = a + bφ` with `f(φ₀) = f0`, slope `m`.
    fn law(f0: f64, m: f64) -> (f64, f64) {
        let b = -m * f0 / PHI0;
        (f0 - b * PHI0, b)
    }

    fn eval(f0: f64, m: f64, phi: f64) -> f64 {
        let (a, b) = law(f0, m);
        a + b * phi
    }

    /// A heterogeneous point on the laws with slopes `ms`.
    fn point(phi: f64, alpha: f64, ms: [f64; 4]) -> CoefficientPoint {
        CoefficientPoint {
            phi,
            inertial_number: 1e-3,
            relative_diffusion: alpha,
            residual_ratio: 0.02,
            closed_residual_ratio: 0.01,
            fluidity_scaled: eval(F0[0], ms[0], phi),
            dissipation_scaled: eval(F0[1], ms[1], phi),
            conductivity_scaled: Some(eval(F0[2], ms[2], phi)),
            temperature_gradient_ratio: 0.3,
            mu: eval(F0[3], ms[3], phi),
            homogeneous: false,
        }
    }

    /// 40 points φ ∈ [0.612, 0.6315] on the 3D laws, α cycling 0.1…0.9, 12
    /// sub-critical points φ < φ₀ on different laws, two homogeneous points
    /// (the lowest-I one exactly at (φ₀, μ₀)).
    fn synthetic() -> Vec<CoefficientPoint> {
        let alphas = [0.1, 0.3, 0.5, 0.7, 0.9];
        let mut pts = Vec::new();
        for i in 0..40 {
            let phi = 0.612 + 0.0005 * i as f64;
            pts.push(point(phi, alphas[i % 5], M3D));
        }
        for i in 0..12 {
            // Kinetic-regime points: another law entirely, lower I than the
            // reference, must be excluded by φ ≥ φ₀.
            let phi = 0.59 + 0.0015 * i as f64;
            let mut p = point(phi, alphas[i % 5], [5.0, -3.0, 8.0, 2.0]);
            p.inertial_number = 1e-5;
            pts.push(p);
        }
        let mut h = point(PHI0, 0.0, M3D);
        h.homogeneous = true;
        h.inertial_number = 1e-4;
        pts.push(h);
        let mut h2 = point(0.615, 0.0, M3D);
        h2.homogeneous = true;
        h2.inertial_number = 1e-2;
        pts.push(h2);
        pts
    }

    fn fits(r: &CoefficientReport) -> [&CoefficientFit; 4] {
        [
            r.fluidity.as_ref().unwrap(),
            r.dissipation.as_ref().unwrap(),
            r.conductivity.as_ref().unwrap(),
            r.friction.as_ref().unwrap(),
        ]
    }

    #[test]
    fn exact_linear_laws_are_recovered() {
        let rep = fit_coefficients(&synthetic(), &FitSettings::default());
        assert_eq!(rep.status, FitStatus::Ok, "{rep:?}");
        assert_eq!(rep.n_points, 54);
        assert!(rep.mu0_from_homogeneous);
        assert!((rep.mu0.unwrap() - MU0).abs() < 1e-12);
        assert_eq!(rep.phi0_initial, Some(PHI0));
        assert!((rep.phi0.unwrap() - PHI0).abs() < 1e-12, "{:?}", rep.phi0);
        assert!(rep.phi0_error.unwrap() < 1e-12);
        for (k, f) in fits(&rep).iter().enumerate() {
            let (a, b) = law(F0[k], M3D[k]);
            assert!(
                (f.a - a).abs() < 1e-9 * a.abs().max(1.0),
                "{k}: a {} vs {a}",
                f.a
            );
            assert!((f.b - b).abs() < 1e-9 * b.abs(), "{k}: b {} vs {b}", f.b);
            assert!((f.m - M3D[k]).abs() < 1e-8, "{k}: m {} vs {}", f.m, M3D[k]);
            assert!(f.m_error < 1e-8, "{k}: m_error {}", f.m_error);
            assert!(f.phi_min >= PHI0);
        }
        // Central α < 0.8: 40·4/5 = 32 heterogeneous + 2 homogeneous points;
        // 𝒦 (α > 0.05 only) drops the two homogeneous α = 0 points.
        let [g, x, k, mu] = fits(&rep);
        assert_eq!((g.n, x.n, mu.n), (34, 34, 34));
        assert_eq!(k.n, 32);
        let r = rep.r.unwrap();
        let expected = exponent_r(37.6, 39.4, 12.3).unwrap();
        assert!(
            (r - expected).abs() < 1e-9 && (r - 0.157).abs() < 5e-4,
            "r = {r}"
        );
        assert!(rep.r_error.unwrap() < 1e-9);
        assert!(rep.r_message.is_none(), "{:?}", rep.r_message);
    }

    #[test]
    fn error_bars_are_the_largest_difference_to_the_alternative_cutoffs() {
        // Points with α ≥ 0.8 follow a steeper 𝒳 law: central and tight fits
        // recover m_X = 37.6, the all-α fit differs; m_error and r_error are
        // that difference.
        let mut pts = synthetic();
        for p in pts
            .iter_mut()
            .filter(|p| p.relative_diffusion >= 0.8 && p.phi >= PHI0)
        {
            p.dissipation_scaled = eval(F0[1], 60.0, p.phi);
        }
        let rep = fit_coefficients(&pts, &FitSettings::default());
        assert_eq!(rep.status, FitStatus::Ok);
        let x = rep.dissipation.as_ref().unwrap();
        assert!((x.m - 37.6).abs() < 1e-8);
        assert!((x.m_tight.unwrap() - 37.6).abs() < 1e-8);
        // Independent all-α fit.
        let sel: Vec<&CoefficientPoint> = pts
            .iter()
            .filter(|p| p.phi >= PHI0 && p.relative_diffusion >= 0.0)
            .collect();
        let xs: Vec<f64> = sel.iter().map(|p| p.phi).collect();
        let ys: Vec<f64> = sel.iter().map(|p| p.dissipation_scaled).collect();
        let line = odr_line(&xs, &ys).unwrap();
        let m_all = m_f(line.a, line.b, PHI0);
        assert!(m_all > 40.0, "the mixed fit is steeper: {m_all}");
        assert!((x.m_all.unwrap() - m_all).abs() < 1e-8);
        assert!(
            (x.m_cut - (m_all - 37.6)).abs() < 1e-8,
            "{} vs {}",
            x.m_cut,
            m_all - 37.6
        );
        // The central fit is exact: its jackknife part vanishes and the
        // error is the cut-off part.
        assert!(x.m_stat < 1e-8, "m_stat {}", x.m_stat);
        assert!((x.m_error - x.m_cut).abs() < 1e-8);
        // Other coefficients are unaffected.
        assert!(rep.friction.as_ref().unwrap().m_error < 1e-8);
        // r error from r at the all-α slopes.
        let r_all = exponent_r(m_all, 39.4, 12.3).unwrap();
        assert!((rep.r_all.unwrap() - r_all).abs() < 1e-9);
        assert!((rep.r_cut.unwrap() - (r_all - rep.r.unwrap()).abs()).abs() < 1e-9);
        assert!(rep.r_stat.unwrap() < 1e-9);
        assert!((rep.r_error.unwrap() - rep.r_cut.unwrap()).abs() < 1e-9);
        assert!(rep.r_error.unwrap() > 0.01);
    }

    #[test]
    fn phi0_is_refined_from_the_mu_fit() {
        // Homogeneous reference slightly above the μ line: φ₀ moves to where the
        // μ fit equals μ₀ and m_μ = −bφ₀/μ₀.
        let mut pts = synthetic();
        let h = pts
            .iter_mut()
            .find(|p| p.homogeneous && p.inertial_number == 1e-4)
            .unwrap();
        h.mu += 0.002;
        let mu0 = h.mu;
        let rep = fit_coefficients(&pts, &FitSettings::default());
        assert_eq!(rep.phi0_initial, Some(PHI0));
        assert_eq!(rep.mu0, Some(mu0));
        let phi0 = rep.phi0.unwrap();
        assert!((phi0 - PHI0).abs() > 1e-5, "refined {phi0}");
        let mu = rep.friction.as_ref().unwrap();
        assert!((mu.a + mu.b * phi0 - mu0).abs() < 1e-12);
        assert!((mu.m - (-mu.b * phi0 / mu0)).abs() < 1e-9);
        let x = rep.dissipation.as_ref().unwrap();
        assert!((x.m - m_f(x.a, x.b, phi0)).abs() < 1e-12);
    }

    #[test]
    fn lowest_i_homogeneous_point_is_the_reference() {
        // A heterogeneous point with lower I is not chosen while a homogeneous
        // one exists; without homogeneous points the lowest-I point is.
        let pts = synthetic();
        let rep = fit_coefficients(&pts, &FitSettings::default());
        assert_eq!(rep.phi0_initial, Some(PHI0));
        let mut het: Vec<CoefficientPoint> = pts.clone();
        for p in &mut het {
            p.homogeneous = false;
        }
        let rep = fit_coefficients(&het, &FitSettings::default());
        assert!(!rep.mu0_from_homogeneous);
        // The lowest I is 1e-5, shared by the 12 kinetic points: the first one.
        assert_eq!(rep.phi0_initial, Some(0.59));
    }

    #[test]
    fn filters_exclude_points() {
        let base = synthetic();
        let reference = fit_coefficients(&base, &FitSettings::default());
        let wild = |p: &mut CoefficientPoint| {
            p.fluidity_scaled = 1e3;
            p.dissipation_scaled = -1e3;
            p.conductivity_scaled = Some(1e4);
            p.mu = 5.0;
        };
        let mut pts = base.clone();
        let mut add = |f: &dyn Fn(&mut CoefficientPoint)| {
            for i in 0..6 {
                let mut p = point(0.615 + 0.002 * i as f64, 0.3, M3D);
                wild(&mut p);
                f(&mut p);
                pts.push(p);
            }
        };
        add(&|p| p.relative_diffusion = -0.1);
        add(&|p| p.relative_diffusion = 1.2);
        add(&|p| p.inertial_number = 1e-6);
        add(&|p| p.closed_residual_ratio = 0.1);
        add(&|p| p.closed_residual_ratio = -0.3);
        add(&|p| p.phi = f64::NAN);
        let rep = fit_coefficients(&pts, &FitSettings::default());
        assert_eq!(
            rep.excluded,
            FilterCounts {
                non_finite: 6,
                alpha_out_of_range: 12,
                low_inertial_number: 6,
                not_steady: 12,
            }
        );
        assert_eq!(rep.n_points, reference.n_points);
        assert_eq!(rep.fluidity, reference.fluidity);
        assert_eq!(rep.dissipation, reference.dissipation);
        assert_eq!(rep.conductivity, reference.conductivity);
        assert_eq!(rep.friction, reference.friction);
        assert_eq!(rep.r, reference.r);
    }

    #[test]
    fn the_residual_filter_reads_the_chosen_budget() {
        // Wild points steady by one budget and not by the other: each
        // filter drops exactly the points its own ratio marks.
        let base = synthetic();
        let reference = fit_coefficients(&base, &FitSettings::default());
        let paper = FitSettings {
            residual: ResidualFilter::Paper,
            ..FitSettings::default()
        };
        assert_eq!(fit_coefficients(&base, &paper).friction, reference.friction);
        let mut pts = base.clone();
        for i in 0..6 {
            let mut p = point(0.615 + 0.002 * i as f64, 0.3, M3D);
            p.mu = 5.0;
            // Not steady by the paper's budget, steady when closed.
            p.residual_ratio = 0.15;
            pts.push(p.clone());
            // The other way round.
            p.residual_ratio = 0.05;
            p.closed_residual_ratio = -0.12;
            pts.push(p);
        }
        for settings in [FitSettings::default(), paper] {
            let rep = fit_coefficients(&pts, &settings);
            assert_eq!(rep.excluded.not_steady, 6, "{:?}", settings.residual);
            assert_eq!(rep.n_points, reference.n_points + 6);
            assert_ne!(rep.friction, reference.friction);
            // The points kept are those whose chosen ratio is below 0.1.
            for (p, used) in pts.iter().zip(&rep.used) {
                if *used {
                    assert!(settings.residual.ratio(p).abs() < MAX_RESIDUAL_RATIO);
                }
            }
        }
    }

    #[test]
    fn conductivity_filters_exclude_only_from_the_k_fit() {
        let base = synthetic();
        let reference = fit_coefficients(&base, &FitSettings::default());
        let mut pts = base.clone();
        for i in 0..5 {
            let phi = 0.615 + 0.003 * i as f64;
            // α ≤ 0.05, small gradient, κ undefined, κ NaN: each with a wild 𝒦.
            let mut p = point(phi, 0.05, M3D);
            p.conductivity_scaled = Some(1e4);
            pts.push(p);
            let mut p = point(phi, 0.4, M3D);
            p.temperature_gradient_ratio = -0.05;
            p.conductivity_scaled = Some(-1e4);
            pts.push(p);
            let mut p = point(phi, 0.4, M3D);
            p.conductivity_scaled = None;
            pts.push(p);
            let mut p = point(phi, 0.4, M3D);
            p.conductivity_scaled = Some(f64::NAN);
            pts.push(p);
        }
        let rep = fit_coefficients(&pts, &FitSettings::default());
        let (k, k0) = (
            rep.conductivity.as_ref().unwrap(),
            reference.conductivity.as_ref().unwrap(),
        );
        assert_eq!(k.n, k0.n);
        assert!((k.m - k0.m).abs() < 1e-9 && (k.a - k0.a).abs() < 1e-9);
        // The same points do enter the other fits (they lie on the laws).
        assert_eq!(
            rep.dissipation.as_ref().unwrap().n,
            reference.dissipation.as_ref().unwrap().n + 20
        );
        assert!((rep.dissipation.as_ref().unwrap().m - 37.6).abs() < 1e-8);
        // A negative temperature gradient ratio is used through |·|.
        let mut p = point(0.62, 0.4, M3D);
        p.temperature_gradient_ratio = -0.3;
        pts.push(p);
        let rep = fit_coefficients(&pts, &FitSettings::default());
        assert_eq!(rep.conductivity.as_ref().unwrap().n, k0.n + 1);
    }

    fn insufficient(rep: &CoefficientReport) -> &str {
        match &rep.status {
            FitStatus::InsufficientData { reason } => reason,
            _ => panic!("expected insufficient data: {rep:?}"),
        }
    }

    #[test]
    fn single_homogeneous_point_is_insufficient() {
        let mut h = point(PHI0, 0.0, M3D);
        h.homogeneous = true;
        let rep = fit_coefficients(&[h], &FitSettings::default());
        let reason = insufficient(&rep);
        assert!(
            reason.contains("1 points") && reason.contains("need 5"),
            "{reason}"
        );
        assert_eq!(rep.n_points, 1);
        assert!((rep.mu0.unwrap() - MU0).abs() < 1e-12);
        assert!(rep.r.is_none() && rep.friction.is_none());
        assert!(rep.r_message.is_some());
    }

    #[test]
    fn no_points_is_insufficient() {
        let rep = fit_coefficients(&[], &FitSettings::default());
        assert!(insufficient(&rep).contains("no point passes"));
        assert_eq!(rep.n_points, 0);
        assert!(rep.phi0.is_none() && rep.mu0.is_none() && rep.r.is_none());
    }

    #[test]
    fn small_phi_span_is_insufficient() {
        // 20 points within 0.002 of φ₀ (span below 0.005).
        let pts: Vec<CoefficientPoint> = (0..20)
            .map(|i| {
                let mut p = point(PHI0 + 0.0001 * i as f64, 0.3, M3D);
                p.homogeneous = i == 0;
                p
            })
            .collect();
        let rep = fit_coefficients(&pts, &FitSettings::default());
        let reason = insufficient(&rep);
        assert!(reason.contains("span"), "{reason}");
        assert!(rep.friction.is_none() && rep.r.is_none());
        // The same points pass with a smaller required span.
        let loose = FitSettings {
            min_phi_span: 0.001,
            ..FitSettings::default()
        };
        let rep = fit_coefficients(&pts, &loose);
        assert_eq!(rep.status, FitStatus::Ok, "{rep:?}");
        assert!((rep.dissipation.as_ref().unwrap().m - 37.6).abs() < 1e-6);
    }

    #[test]
    fn too_few_conductivity_points_is_insufficient_but_others_fit() {
        // Only 3 points with a usable 𝒦: the 𝒦 fit and r are missing,
        // the other fits are reported.
        let mut pts = synthetic();
        let mut kept = 0;
        for p in pts.iter_mut() {
            if p.phi >= PHI0 && p.relative_diffusion > 0.05 && p.relative_diffusion < 0.8 {
                kept += 1;
                if kept > 3 {
                    p.conductivity_scaled = None;
                }
            }
        }
        let rep = fit_coefficients(&pts, &FitSettings::default());
        let reason = insufficient(&rep);
        assert!(reason.starts_with("conductivity"), "{reason}");
        assert!(rep.conductivity.is_none());
        assert!((rep.dissipation.as_ref().unwrap().m - 37.6).abs() < 1e-8);
        assert!(rep.r.is_none());
        assert!(rep.r_message.as_ref().unwrap().contains("central"));
    }

    #[test]
    fn no_positive_root_is_reported_not_panicked() {
        // Laws with m̃_X = ½, m̃_K = 2 (two negative roots).
        let ms = [33.4, 6.15, 24.6, 12.3];
        let mut pts: Vec<CoefficientPoint> = (0..30)
            .map(|i| point(0.612 + 0.001 * i as f64, 0.3, ms))
            .collect();
        let mut h = point(PHI0, 0.0, ms);
        h.homogeneous = true;
        pts.push(h);
        let rep = fit_coefficients(&pts, &FitSettings::default());
        assert_eq!(rep.status, FitStatus::Ok);
        assert!(rep.r.is_none() && rep.r_error.is_none());
        assert!(
            rep.r_message.as_ref().unwrap().contains("not positive"),
            "{:?}",
            rep.r_message
        );
    }

    #[test]
    fn report_serialises() {
        let rep = fit_coefficients(&synthetic(), &FitSettings::default());
        let json = serde_json::to_string(&rep).unwrap();
        assert!(
            json.contains("\"status\":\"Ok\"") && json.contains("\"r\":0.15"),
            "{json}"
        );
        let s: FitSettings = serde_json::from_str(r#"{"alpha-central": 0.7}"#).unwrap();
        assert_eq!(s.alpha_central, 0.7);
        assert_eq!(s.min_points, 5);
        assert!(serde_json::from_str::<FitSettings>(r#"{"alpha_central": 0.7}"#).is_err());
    }

    // ---- reference and statistical errors ----------------------------------

    #[test]
    fn a_heterogeneous_reference_is_not_ok() {
        let mut het = synthetic();
        for p in &mut het {
            p.homogeneous = false;
        }
        let rep = fit_coefficients(&het, &FitSettings::default());
        assert!(rep.friction.is_some() && rep.dissipation.is_some());
        match &rep.status {
            FitStatus::ReferenceNotHomogeneous { reason } => {
                assert!(reason.contains("lowest-I point"), "{reason}")
            }
            s => panic!("status {s:?}"),
        }
        assert_eq!(rep.status.name(), "reference-not-homogeneous");
        let r = rep.reference.as_ref().unwrap();
        assert_eq!(r.kind, ReferenceKind::LowestIHeterogeneous);
        assert_eq!(r.source, "lowest-I point of a heterogeneous run");
        // The first kinetic point (index 40) has the lowest I.
        assert_eq!(r.point, Some(40));
    }

    #[test]
    fn a_given_reference_replaces_the_lowest_i_point() {
        // Heterogeneous points only, the true (μ₀, φ₀) given: the laws are
        // recovered and the status is Ok.
        let het: Vec<CoefficientPoint> =
            synthetic().into_iter().filter(|p| !p.homogeneous).collect();
        let settings = FitSettings {
            reference: Some(GivenReference {
                mu0: MU0,
                phi0: PHI0,
                source: "given (--mu0/--phi0)".into(),
            }),
            ..FitSettings::default()
        };
        let rep = fit_coefficients(&het, &settings);
        assert_eq!(rep.status, FitStatus::Ok, "{rep:?}");
        let r = rep.reference.as_ref().unwrap();
        assert_eq!(r.kind, ReferenceKind::Given);
        assert_eq!(r.source, "given (--mu0/--phi0)");
        assert_eq!(r.point, None);
        assert!(!rep.mu0_from_homogeneous);
        assert_eq!((rep.mu0, rep.phi0_initial), (Some(MU0), Some(PHI0)));
        assert!((rep.phi0.unwrap() - PHI0).abs() < 1e-12);
        for (k, f) in fits(&rep).iter().enumerate() {
            assert!((f.m - M3D[k]).abs() < 1e-8, "{k}: {}", f.m);
        }
        // A given φ₀ off the μ line: the refined φ₀ is where the line is μ₀.
        let mut off = settings.clone();
        off.reference.as_mut().unwrap().phi0 = 0.613;
        let rep = fit_coefficients(&het, &off);
        assert_eq!(rep.phi0_initial, Some(0.613));
        assert!((rep.phi0.unwrap() - PHI0).abs() < 1e-9, "{:?}", rep.phi0);
    }

    /// Monte-Carlo check of the statistical error bars: 60 points on the 3D
    /// laws (φ uniform in [0.612, 0.632], α = 0.3 so that the three
    /// cut-offs select the same points and the cut-off part is zero), each
    /// coefficient with Gaussian noise of 3 % of its change over the φ
    /// range, the homogeneous reference exact. Over 400 realisations the
    /// standard deviation of each m, of φ₀ and of r must match the mean
    /// reported `*_stat` within 20 %.
    #[test]
    fn jackknife_errors_match_the_monte_carlo_spread() {
        let mut rng = crate::test_rng::Rng::new(20260101);
        let realisations = 400;
        let (lo, hi) = (0.612, 0.632);
        let scale: Vec<f64> = (0..4)
            .map(|k| 0.03 * (eval(F0[k], M3D[k], lo) - eval(F0[k], M3D[k], hi)).abs())
            .collect();
        let mut ms: [Vec<f64>; 4] = Default::default();
        let mut m_stats: [Vec<f64>; 4] = Default::default();
        let (mut rs, mut r_stats, mut phis, mut phi_stats) = (vec![], vec![], vec![], vec![]);
        for _ in 0..realisations {
            let mut pts: Vec<CoefficientPoint> = (0..60)
                .map(|_| {
                    let phi = lo + (hi - lo) * rng.uniform();
                    let mut p = point(phi, 0.3, M3D);
                    p.fluidity_scaled += scale[0] * rng.normal();
                    p.dissipation_scaled += scale[1] * rng.normal();
                    p.conductivity_scaled =
                        p.conductivity_scaled.map(|v| v + scale[2] * rng.normal());
                    p.mu += scale[3] * rng.normal();
                    p
                })
                .collect();
            let mut h = point(PHI0, 0.0, M3D);
            h.homogeneous = true;
            h.inertial_number = 1e-4;
            pts.push(h);
            let rep = fit_coefficients(&pts, &FitSettings::default());
            assert_eq!(rep.status, FitStatus::Ok);
            for (k, f) in fits(&rep).iter().enumerate() {
                assert!(f.m_cut < 1e-12, "the cut-offs select the same points");
                assert!((f.m_error - f.m_stat).abs() < 1e-12);
                ms[k].push(f.m);
                m_stats[k].push(f.m_stat);
            }
            rs.push(rep.r.unwrap());
            r_stats.push(rep.r_stat.unwrap());
            phis.push(rep.phi0.unwrap());
            phi_stats.push(rep.phi0_stat.unwrap());
        }
        let sd = |v: &[f64]| {
            let n = v.len() as f64;
            let m = v.iter().sum::<f64>() / n;
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        };
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let names = ["m_g", "m_X", "m_K", "m_mu"];
        let mut rows: Vec<(&str, f64, f64)> = (0..4)
            .map(|k| (names[k], sd(&ms[k]), mean(&m_stats[k])))
            .collect();
        rows.push(("phi0", sd(&phis), mean(&phi_stats)));
        rows.push(("r", sd(&rs), mean(&r_stats)));
        for (name, spread, reported) in rows {
            let ratio = reported / spread;
            println!("{name}: Monte-Carlo sd {spread:.4e}, mean jackknife se {reported:.4e}, ratio {ratio:.3}");
            assert!((0.8..1.25).contains(&ratio), "{name}: ratio {ratio}");
        }
    }
}
