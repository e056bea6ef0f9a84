//! Material parameters and the normal damping conventions (simulator/README.md, Units and default material; Normal damping).
//!
//! The normal dashpot is `γ_n = c · A(e) · √(m* k_n)` with the SI's polynomial
//! `A(e)`. The damping convention fixes `c`:
//! `paper` (`c = 1`, the SI literally, effective restitution 0.7877 at
//! `e = 0.7`), `tsuji` (`c = √2`), `exact` (`c·A` solved so that the clamped
//! binary collision restitutes exactly `e`) and `none` (elastic).
//!
//! Because `γ_n ∝ δ^{1/4}` for a Hertz spring, the collision reduces to the
//! universal equation `x'' = min(0, −x^{3/2} − β x^{1/4} x')`, `x(0) = 0`,
//! `x'(0) = 1`, with `β = c·A`; its restitution depends on `β` only (not on
//! the impact speed, the masses or the stiffness). [`restitution_of_beta`]
//! integrates it; [`beta_for_restitution`] inverts it.

use thiserror::Error;

/// Which normal damping coefficient to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DampingConvention {
    /// `c = 1`: the SI as printed (default).
    Paper,
    /// `c = √2`: Tsuji et al.'s coefficient; unclamped restitution equals `e`.
    Tsuji,
    /// `c·A` solved so that the clamped collision restitutes `e` exactly.
    Exact,
    /// No dashpot (elastic; for tests).
    None,
}

impl DampingConvention {
    /// Name as written in scene files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Tsuji => "tsuji",
            Self::Exact => "exact",
            Self::None => "none",
        }
    }
    /// Parses a scene-file name.
    pub fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "paper" => Self::Paper,
            "tsuji" => Self::Tsuji,
            "exact" => Self::Exact,
            "none" => Self::None,
            _ => return None,
        })
    }
}

/// Grain material (the defaults of simulator/README.md, Units and default material).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Coefficient of restitution `e` (the target; see [`DampingConvention`]).
    pub restitution: f64,
    /// Damping convention.
    pub damping: DampingConvention,
    /// Tangential damping ratio `A_t` (`γ_t = A_t γ_n`).
    pub tangential_damping_ratio: f64,
    /// Grain–grain (and grain–wall) friction coefficient `μ_g`.
    pub friction: f64,
    /// Effective Young's modulus `E*`.
    pub effective_youngs_modulus: f64,
    /// Poisson ratio `ν`.
    pub poisson_ratio: f64,
    /// Grain density `ρ`.
    pub density: f64,
    /// The contact law's sub-models (`[contact]` of a scene; the default is
    /// the law of simulator/README.md, Contact law). Carried with the material because the law's
    /// constants derive from it.
    pub contact: crate::contact::Models,
}

impl Default for Material {
    fn default() -> Self {
        Self {
            restitution: 0.7,
            damping: DampingConvention::Paper,
            tangential_damping_ratio: 0.25,
            friction: 0.15,
            effective_youngs_modulus: 1.0,
            poisson_ratio: 0.3,
            density: 6.0 / std::f64::consts::PI,
            contact: crate::contact::Models::default(),
        }
    }
}

impl Material {
    /// The contact law's constants for this material and a time step.
    pub fn contact_law(&self, dt: f64) -> crate::contact::ContactLaw {
        crate::contact::ContactLaw {
            e_star: self.effective_youngs_modulus,
            kt_factor: 8.0 * self.effective_shear_modulus(),
            beta: self.damping_beta(),
            tangential_damping_ratio: self.tangential_damping_ratio,
            friction: self.friction,
            dt,
        }
    }
}

/// An unphysical material.
#[derive(Debug, Error, PartialEq)]
pub enum MaterialError {
    /// A parameter outside its admissible range.
    #[error("material.{key} = {value} is outside {range}")]
    OutOfRange {
        /// The scene key.
        key: &'static str,
        /// Its value.
        value: f64,
        /// The admissible range, in words.
        range: &'static str,
    },
}

impl Material {
    /// Checks the physical ranges: `e ∈ (0, 1]`, `ν ∈ (−1, 0.5)`, positive
    /// modulus and density, non-negative friction and damping ratio.
    pub fn validate(&self) -> Result<(), MaterialError> {
        let check = |key, value: f64, ok: bool, range| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(MaterialError::OutOfRange { key, value, range })
            }
        };
        let e = self.restitution;
        check("restitution", e, e > 0.0 && e <= 1.0, "(0, 1]")?;
        let nu = self.poisson_ratio;
        check("poisson_ratio", nu, nu > -1.0 && nu < 0.5, "(-1, 0.5)")?;
        let em = self.effective_youngs_modulus;
        check("effective_youngs_modulus", em, em > 0.0, "(0, inf)")?;
        check("density", self.density, self.density > 0.0, "(0, inf)")?;
        check("friction", self.friction, self.friction >= 0.0, "[0, inf)")?;
        let at = self.tangential_damping_ratio;
        check("tangential_damping_ratio", at, at >= 0.0, "[0, inf)")?;
        Ok(())
    }

    /// Effective shear modulus `G* = E*(1 − ν)/(2(2 − ν))` (simulator/README.md, Contact law, fix).
    pub fn effective_shear_modulus(&self) -> f64 {
        let nu = self.poisson_ratio;
        self.effective_youngs_modulus * (1.0 - nu) / (2.0 * (2.0 - nu))
    }

    /// The normal damping prefactor `β = c·A(e)` of `γ_n = β √(m* k_n)`.
    pub fn damping_beta(&self) -> f64 {
        let a = tsuji_polynomial(self.restitution);
        match self.damping {
            DampingConvention::Paper => a,
            DampingConvention::Tsuji => std::f64::consts::SQRT_2 * a,
            DampingConvention::Exact => beta_for_restitution(self.restitution),
            DampingConvention::None => 0.0,
        }
    }

    /// The binary-collision restitution this material actually produces
    /// (clamped dashpot), from the universal collision equation.
    pub fn effective_restitution(&self) -> f64 {
        restitution_of_beta(self.damping_beta(), true)
    }
}

/// The SI's polynomial `A(e)`.
pub fn tsuji_polynomial(e: f64) -> f64 {
    let c = [1.2728, -4.2783, 11.087, -22.348, 27.467, -18.022, 4.8218];
    c.iter().rev().fold(0.0, |acc, &k| acc * e + k)
}

/// Restitution of the universal Hertz–dashpot collision
/// `x'' = −x^{3/2} − β x^{1/4} x'` (clamped to `x'' ≤ 0` when `clamp`).
///
/// Integrated with classical RK4 at step 1e-4 of the unit contact time scale,
/// with the exit crossing located by linear interpolation; the result is
/// converged to better than 1e-7 (checked against step 5e-5 in the tests).
pub fn restitution_of_beta(beta: f64, clamp: bool) -> f64 {
    restitution_of_beta_with_step(beta, clamp, 1e-4)
}

fn restitution_of_beta_with_step(beta: f64, clamp: bool, h: f64) -> f64 {
    let acc = |x: f64, v: f64| -> f64 {
        if x <= 0.0 {
            return 0.0;
        }
        let a = -x * x.sqrt() - beta * x.sqrt().sqrt() * v;
        if clamp {
            a.min(0.0)
        } else {
            a
        }
    };
    let (mut x, mut v) = (0.0f64, 1.0f64);
    for _ in 0..100_000_000u64 {
        let (k1x, k1v) = (v, acc(x, v));
        let (k2x, k2v) = (v + 0.5 * h * k1v, acc(x + 0.5 * h * k1x, v + 0.5 * h * k1v));
        let (k3x, k3v) = (v + 0.5 * h * k2v, acc(x + 0.5 * h * k2x, v + 0.5 * h * k2v));
        let (k4x, k4v) = (v + h * k3v, acc(x + h * k3x, v + h * k3v));
        let nx = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        let nv = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        if nx <= 0.0 && v < 0.0 {
            // Exit between x and nx: interpolate the velocity at x = 0.
            let s = x / (x - nx);
            return -(v + s * (nv - v));
        }
        if nv >= 0.0 && nx <= 0.0 {
            // Fully damped: never returns.
            return 0.0;
        }
        x = nx;
        v = nv;
    }
    0.0
}

/// The damping prefactor `β` whose clamped collision restitutes `e`
/// (bisection on the monotone `restitution_of_beta`, to 1e-10 in `β`).
pub fn beta_for_restitution(e: f64) -> f64 {
    if e >= 1.0 {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while restitution_of_beta(hi, true) > e {
        hi *= 2.0;
        if hi > 1e3 {
            break;
        }
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if restitution_of_beta(mid, true) > e {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-10 {
            break;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_and_tsuji_effective_restitution_match_spec() {
        // simulator/README.md, Contact law: paper 0.7877 clamped (0.7777 unclamped); tsuji 0.7182 clamped, 0.6999 unclamped.
        let a = tsuji_polynomial(0.7);
        assert!((restitution_of_beta(a, true) - 0.7877).abs() < 5e-4);
        assert!((restitution_of_beta(a, false) - 0.7777).abs() < 5e-4);
        let t = std::f64::consts::SQRT_2 * a;
        assert!((restitution_of_beta(t, true) - 0.7182).abs() < 5e-4);
        assert!((restitution_of_beta(t, false) - 0.6999).abs() < 5e-4);
    }

    #[test]
    fn universal_collision_is_converged_in_its_step() {
        let b = tsuji_polynomial(0.7);
        let coarse = restitution_of_beta_with_step(b, true, 1e-4);
        let fine = restitution_of_beta_with_step(b, true, 5e-5);
        assert!((coarse - fine).abs() < 1e-7, "{coarse} vs {fine}");
    }

    #[test]
    fn exact_convention_inverts_restitution() {
        for &e in &[0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99] {
            let b = beta_for_restitution(e);
            assert!((restitution_of_beta(b, true) - e).abs() < 1e-6, "e = {e}");
        }
    }

    #[test]
    fn unphysical_materials_are_rejected() {
        let mut m = Material {
            restitution: 1.2,
            ..Material::default()
        };
        assert!(matches!(
            m.validate(),
            Err(MaterialError::OutOfRange {
                key: "restitution",
                ..
            })
        ));
        m.restitution = 0.7;
        m.poisson_ratio = 0.5;
        assert!(m.validate().is_err());
        m.poisson_ratio = 0.3;
        assert!(m.validate().is_ok());
    }
}
