//! The points a run feeds to the fits, as profiles.json's `points` array
//! carries them (analyzer/README.md, profiles.json): a
//! [`CoefficientPoint`] with its bin centre, `Θ` and standard errors, and
//! the reading of that array back (for `grainflow-analyze fit`). Pure
//! functions of plain data and JSON values; the files are the caller's.
//!
//! A value that is not a finite number is written as `null`; read back, a
//! `null` fit input becomes NaN (the fit's filters drop the point as they
//! would have dropped the non-finite value), a `null` `K` stays undefined.
//! So a point written and read back gives the fit the same result.

use super::coefficients::CoefficientPoint;
use serde::Serialize;
use serde_json::Value as Json;

/// One point of profiles.json's `points`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RunPoint {
    /// Bin centre; null for a homogeneous run's bulk point.
    pub y: Option<f64>,
    /// Packing fraction φ.
    pub phi: Option<f64>,
    /// Its standard error.
    pub phi_se: Option<f64>,
    /// Inertial number I.
    #[serde(rename = "I")]
    pub inertial_number: Option<f64>,
    /// Its standard error.
    #[serde(rename = "I_se")]
    pub inertial_number_se: Option<f64>,
    /// Relative diffusion α = D/χ.
    pub alpha: Option<f64>,
    /// Its standard error.
    pub alpha_se: Option<f64>,
    /// Steadiness residual `|R|/χ`.
    #[serde(rename = "R_chi")]
    pub residual_ratio: Option<f64>,
    /// Its standard error: the error of R over χ (χ's own error neglected).
    #[serde(rename = "R_chi_se")]
    pub residual_ratio_se: Option<f64>,
    /// The closed budget's `|R + D^spin|/χ`.
    #[serde(rename = "R_closed_chi")]
    pub closed_residual_ratio: Option<f64>,
    /// Its standard error (as `R_chi_se`).
    #[serde(rename = "R_closed_chi_se")]
    pub closed_residual_ratio_se: Option<f64>,
    /// Scaled fluidity `g d̄/√T`.
    #[serde(rename = "gd_sqrtT")]
    pub fluidity_scaled: Option<f64>,
    /// Its standard error.
    #[serde(rename = "gd_sqrtT_se")]
    pub fluidity_scaled_se: Option<f64>,
    /// Scaled dissipation `𝒳`.
    #[serde(rename = "X")]
    pub dissipation_scaled: Option<f64>,
    /// Its standard error.
    #[serde(rename = "X_se")]
    pub dissipation_scaled_se: Option<f64>,
    /// Scaled conductivity `𝒦` (null where κ is undefined).
    #[serde(rename = "K")]
    pub conductivity_scaled: Option<f64>,
    /// Its standard error.
    #[serde(rename = "K_se")]
    pub conductivity_scaled_se: Option<f64>,
    /// Stress ratio μ.
    pub mu: Option<f64>,
    /// Its standard error.
    pub mu_se: Option<f64>,
    /// Scaled temperature `Θ = ρT/p` (not a fit input).
    #[serde(rename = "Theta")]
    pub scaled_temperature: Option<f64>,
    /// Its standard error.
    #[serde(rename = "Theta_se")]
    pub scaled_temperature_se: Option<f64>,
    /// `|dT/dy| d̄/T`.
    #[serde(rename = "grad_T_ratio")]
    pub temperature_gradient_ratio: Option<f64>,
    /// Its standard error.
    #[serde(rename = "grad_T_ratio_se")]
    pub temperature_gradient_ratio_se: Option<f64>,
    /// A homogeneous run's bulk point (a candidate reference).
    pub homogeneous: bool,
}

fn finite(x: Option<f64>) -> Option<f64> {
    x.filter(|x| x.is_finite())
}

impl RunPoint {
    /// The point of `p` at bin centre `y` with `Θ`; every error unknown
    /// (set them on the result). Non-finite values become none.
    pub fn new(p: &CoefficientPoint, y: Option<f64>, theta: Option<f64>) -> Self {
        RunPoint {
            y: finite(y),
            phi: finite(Some(p.phi)),
            phi_se: None,
            inertial_number: finite(Some(p.inertial_number)),
            inertial_number_se: None,
            alpha: finite(Some(p.relative_diffusion)),
            alpha_se: None,
            residual_ratio: finite(Some(p.residual_ratio)),
            residual_ratio_se: None,
            closed_residual_ratio: finite(Some(p.closed_residual_ratio)),
            closed_residual_ratio_se: None,
            fluidity_scaled: finite(Some(p.fluidity_scaled)),
            fluidity_scaled_se: None,
            dissipation_scaled: finite(Some(p.dissipation_scaled)),
            dissipation_scaled_se: None,
            conductivity_scaled: finite(p.conductivity_scaled),
            conductivity_scaled_se: None,
            mu: finite(Some(p.mu)),
            mu_se: None,
            scaled_temperature: finite(theta),
            scaled_temperature_se: None,
            temperature_gradient_ratio: finite(Some(p.temperature_gradient_ratio)),
            temperature_gradient_ratio_se: None,
            homogeneous: p.homogeneous,
        }
    }

    /// The fit's point (a missing fit input is NaN, see the module
    /// documentation).
    pub fn coefficient_point(&self) -> CoefficientPoint {
        let v = |x: Option<f64>| x.unwrap_or(f64::NAN);
        CoefficientPoint {
            phi: v(self.phi),
            inertial_number: v(self.inertial_number),
            relative_diffusion: v(self.alpha),
            residual_ratio: v(self.residual_ratio),
            closed_residual_ratio: v(self.closed_residual_ratio),
            fluidity_scaled: v(self.fluidity_scaled),
            dissipation_scaled: v(self.dissipation_scaled),
            conductivity_scaled: self.conductivity_scaled,
            temperature_gradient_ratio: v(self.temperature_gradient_ratio),
            mu: v(self.mu),
            homogeneous: self.homogeneous,
        }
    }

    /// The point's values with their errors in profiles.json's key order of
    /// points.csv: `(key, value, se)` for `phi, I, alpha, R_chi,
    /// R_closed_chi, gd_sqrtT, X, K, mu, Theta`.
    pub fn columns(&self) -> [(&'static str, Option<f64>, Option<f64>); 10] {
        [
            ("phi", self.phi, self.phi_se),
            ("I", self.inertial_number, self.inertial_number_se),
            ("alpha", self.alpha, self.alpha_se),
            ("R_chi", self.residual_ratio, self.residual_ratio_se),
            (
                "R_closed_chi",
                self.closed_residual_ratio,
                self.closed_residual_ratio_se,
            ),
            ("gd_sqrtT", self.fluidity_scaled, self.fluidity_scaled_se),
            ("X", self.dissipation_scaled, self.dissipation_scaled_se),
            ("K", self.conductivity_scaled, self.conductivity_scaled_se),
            ("mu", self.mu, self.mu_se),
            ("Theta", self.scaled_temperature, self.scaled_temperature_se),
        ]
    }
}

/// A key of a JSON document that is missing or of the wrong type.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("key {key}: {problem}")]
pub struct KeyError {
    /// The key's path, e.g. `points[3].phi`.
    pub key: String,
    /// What is wrong with it.
    pub problem: String,
}

impl KeyError {
    /// An error at `key`.
    pub fn new(key: impl Into<String>, problem: impl Into<String>) -> Self {
        KeyError {
            key: key.into(),
            problem: problem.into(),
        }
    }
}

/// The value at `key` of the object `v`: a number or null; `path` names
/// the object in errors.
pub fn number_or_null(v: &Json, path: &str, key: &str) -> Result<Option<f64>, KeyError> {
    let at = || format!("{path}{key}");
    match v.get(key) {
        None => Err(KeyError::new(at(), "missing")),
        Some(Json::Null) => Ok(None),
        Some(Json::Number(n)) => n
            .as_f64()
            .map(Some)
            .ok_or_else(|| KeyError::new(at(), "not a number")),
        Some(other) => Err(KeyError::new(
            at(),
            format!("expected a number or null, found {}", type_name(other)),
        )),
    }
}

/// The boolean at `key` of the object `v`.
pub fn boolean(v: &Json, path: &str, key: &str) -> Result<bool, KeyError> {
    match v.get(key) {
        None => Err(KeyError::new(format!("{path}{key}"), "missing")),
        Some(Json::Bool(b)) => Ok(*b),
        Some(other) => Err(KeyError::new(
            format!("{path}{key}"),
            format!("expected true or false, found {}", type_name(other)),
        )),
    }
}

/// The JSON type of `v`, in words.
pub fn type_name(v: &Json) -> &'static str {
    match v {
        Json::Null => "null",
        Json::Bool(_) => "a boolean",
        Json::Number(_) => "a number",
        Json::String(_) => "a string",
        Json::Array(_) => "an array",
        Json::Object(_) => "an object",
    }
}

/// Reads profiles.json's `points` array (the value of that key).
///
/// # Errors
/// A [`KeyError`] naming `points[i].key` for a missing key or a value of
/// the wrong type.
pub fn parse_points(v: &Json) -> Result<Vec<RunPoint>, KeyError> {
    let items = v.as_array().ok_or_else(|| {
        KeyError::new(
            "points",
            format!("expected an array, found {}", type_name(v)),
        )
    })?;
    items
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let path = format!("points[{i}].");
            if !p.is_object() {
                return Err(KeyError::new(
                    format!("points[{i}]"),
                    format!("expected an object, found {}", type_name(p)),
                ));
            }
            let n = |key: &str| number_or_null(p, &path, key);
            Ok(RunPoint {
                y: n("y")?,
                phi: n("phi")?,
                phi_se: n("phi_se")?,
                inertial_number: n("I")?,
                inertial_number_se: n("I_se")?,
                alpha: n("alpha")?,
                alpha_se: n("alpha_se")?,
                residual_ratio: n("R_chi")?,
                residual_ratio_se: n("R_chi_se")?,
                closed_residual_ratio: n("R_closed_chi")?,
                closed_residual_ratio_se: n("R_closed_chi_se")?,
                fluidity_scaled: n("gd_sqrtT")?,
                fluidity_scaled_se: n("gd_sqrtT_se")?,
                dissipation_scaled: n("X")?,
                dissipation_scaled_se: n("X_se")?,
                conductivity_scaled: n("K")?,
                conductivity_scaled_se: n("K_se")?,
                mu: n("mu")?,
                mu_se: n("mu_se")?,
                scaled_temperature: n("Theta")?,
                scaled_temperature_se: n("Theta_se")?,
                temperature_gradient_ratio: n("grad_T_ratio")?,
                temperature_gradient_ratio_se: n("grad_T_ratio_se")?,
                homogeneous: boolean(p, &path, "homogeneous")?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point() -> CoefficientPoint {
        CoefficientPoint {
            phi: 0.6123456789012345,
            inertial_number: 1.2345e-3,
            relative_diffusion: 0.3,
            residual_ratio: 0.02,
            closed_residual_ratio: 0.01,
            fluidity_scaled: 0.8,
            dissipation_scaled: 1.5,
            conductivity_scaled: None,
            temperature_gradient_ratio: 0.25,
            mu: 0.33,
            homogeneous: false,
        }
    }

    #[test]
    fn a_point_written_and_read_back_is_the_same_fit_point() {
        let mut rp = RunPoint::new(&point(), Some(3.5), Some(0.01));
        rp.phi_se = Some(1e-4);
        let json = serde_json::to_string(&vec![rp.clone()]).unwrap();
        let back = parse_points(&serde_json::from_str(&json).unwrap()).unwrap();
        assert_eq!(back, vec![rp]);
        assert_eq!(back[0].coefficient_point(), point());
    }

    #[test]
    fn a_non_finite_value_is_null_and_reads_back_as_nan() {
        let mut p = point();
        p.residual_ratio = f64::INFINITY;
        let rp = RunPoint::new(&p, None, None);
        let v = serde_json::to_value(vec![rp]).unwrap();
        assert_eq!(v[0]["R_chi"], Json::Null);
        assert!(parse_points(&v).unwrap()[0]
            .coefficient_point()
            .residual_ratio
            .is_nan());
    }

    #[test]
    fn bad_points_name_the_key() {
        let rp = RunPoint::new(&point(), Some(1.0), None);
        let mut v = serde_json::to_value(vec![rp.clone(), rp]).unwrap();
        v[1].as_object_mut().unwrap().remove("mu");
        assert_eq!(
            parse_points(&v).unwrap_err().to_string(),
            "key points[1].mu: missing"
        );
        v[1]["mu"] = Json::String("x".into());
        let e = parse_points(&v).unwrap_err().to_string();
        assert!(e.contains("points[1].mu") && e.contains("a string"), "{e}");
        v[1]["mu"] = Json::Null;
        v[0]["homogeneous"] = Json::Null;
        let e = parse_points(&v).unwrap_err().to_string();
        assert!(e.contains("points[0].homogeneous"), "{e}");
        let e = parse_points(&Json::Null).unwrap_err().to_string();
        assert!(e.contains("key points: expected an array"), "{e}");
    }
}
