//! The linearised coefficient slopes `m_f` and the exponent r of `μΘ^r = f(I)` (analyzer/README.md, Fits and the exponent r).
//!
//! Responsibilities, all pure functions of plain data:
//! - [`m_f`]: a linear fit `f = a + bφ` rewritten around `φ₀` as
//!   `f/f₀ = 1 − m_f (φ/φ₀ − 1)` with `f₀ = a + bφ₀`, hence
//!   `m_f = −bφ₀/(a + bφ₀)` (SI, "Linear fits");
//! - [`exponent_r`]: with `m̃_X = m_X/m_μ`, `m̃_K = m_K/m_μ`, r is the positive
//!   root of
//!   `W(r) = ½(1 − m̃_X + 2m̃_K(m̃_X − 1)) r² + ½(m̃_X − m̃_K) r − 1/8`
//!   (note the quadratic coefficient factorises as `½(1 − m̃_X)(1 − 2m̃_K)`);
//!
//! # Choice of root
//! Write `W(r) = A r² + B r + C` with `C = −1/8`. For `A > 0` the product of
//! the roots `C/A` is negative and exactly one root is positive. For `A < 0`,
//! `B > 0` and a non-negative discriminant `B² + A/2`, both roots are
//! positive; [`exponent_r`] then returns the **smaller** one. That root,
//! `C/q` with `q = −½(B + sign(B)√(B² − 4AC))`, is the one that varies
//! continuously through `A = 0` (where W is linear and r = 1/(8B)) into the
//! `A > 0` region, which contains the reference point `m̃_X = m̃_K = 0`
//! (r = ½, SI "Details of the derivation"); the larger root runs off to
//! +∞ as `A → 0⁻`. It is also the weaker Θ-dependence `μ ∝ Θ^{−r}`. The
//! SI's least-dissipation argument only separates the positive from the
//! negative root, so this tie-break is our choice, not the paper's; the
//! paper's own sets (analyzer/README.md, Fits and the exponent r) have `A > 0` and a single positive root.
//!
//! The fit pipeline that produces the slopes is [`super::coefficients`].

use serde::Serialize;

/// `m_f = −bφ₀/(a + bφ₀)`: the slope of the fit `f = a + bφ` in the rescaled
/// form `f/f₀ = 1 − m_f(φ/φ₀ − 1)`, `f₀ = a + bφ₀` (analyzer/README.md, Fits and the exponent r).
///
/// Infinite or NaN when `a + bφ₀ = 0`; [`fit_coefficients`](super::coefficients::fit_coefficients) reports such a fit
/// as absent.
pub fn m_f(a: f64, b: f64, phi0: f64) -> f64 {
    -b * phi0 / (a + b * phi0)
}

/// The coefficients `(A, B, C)` of `W(r) = A r² + B r + C` (analyzer/README.md, Fits and the exponent r):
/// `A = ½(1 − m̃_X + 2m̃_K(m̃_X − 1))`, `B = ½(m̃_X − m̃_K)`, `C = −1/8`,
/// with `m̃_X = m_x/m_mu`, `m̃_K = m_k/m_mu`.
pub fn w_coefficients(m_x: f64, m_k: f64, m_mu: f64) -> (f64, f64, f64) {
    let (mx, mk) = (m_x / m_mu, m_k / m_mu);
    (
        0.5 * (1.0 - mx + 2.0 * mk * (mx - 1.0)),
        0.5 * (mx - mk),
        -0.125,
    )
}

/// `W(r)` of analyzer/README.md, Fits and the exponent r for the slopes `(m_x, m_k, m_mu)`.
pub fn w_polynomial(r: f64, m_x: f64, m_k: f64, m_mu: f64) -> f64 {
    let (a, b, c) = w_coefficients(m_x, m_k, m_mu);
    (a * r + b) * r + c
}

/// `W(r)` has no positive real root for these slopes (the paper notes such
/// sets exist, e.g. `m̃_X = m̃_K = 1`).
#[derive(Clone, Debug, PartialEq, Serialize, thiserror::Error)]
#[error(
    "no positive root of W(r) for m_X = {m_x}, m_K = {m_k}, m_mu = {m_mu}: {}",
    why(*.discriminant, .roots)
)]
pub struct NoPositiveRoot {
    /// The input `m_X`.
    pub m_x: f64,
    /// The input `m_K`.
    pub m_k: f64,
    /// The input `m_μ`.
    pub m_mu: f64,
    /// `B² − 4AC = B² + A/2` of `W = Ar² + Br + C` (NaN for non-finite
    /// inputs or `m_μ = 0`).
    pub discriminant: f64,
    /// The real roots, ascending (empty when complex or W is constant).
    pub roots: Vec<f64>,
}

fn why(discriminant: f64, roots: &[f64]) -> String {
    if !discriminant.is_finite() {
        "the slopes are not finite or m_mu is zero".to_string()
    } else if discriminant < 0.0 {
        format!("the discriminant {discriminant} is negative (complex roots)")
    } else if roots.is_empty() {
        "W(r) reduces to the constant -1/8".to_string()
    } else {
        format!("the real roots {roots:?} are not positive")
    }
}

/// The exponent r: the positive real root of `W(r)` (analyzer/README.md, Fits and the exponent r), the smallest
/// one if there are two (see the module documentation for why).
///
/// # Errors
/// [`NoPositiveRoot`] when the inputs are not finite, `m_mu = 0`, the roots
/// are complex, W is constant, or no real root is positive.
pub fn exponent_r(m_x: f64, m_k: f64, m_mu: f64) -> Result<f64, NoPositiveRoot> {
    let fail = |discriminant: f64, roots: Vec<f64>| NoPositiveRoot {
        m_x,
        m_k,
        m_mu,
        discriminant,
        roots,
    };
    if !(m_x.is_finite() && m_k.is_finite() && m_mu.is_finite()) || m_mu == 0.0 {
        return Err(fail(f64::NAN, Vec::new()));
    }
    let (a, b, c) = w_coefficients(m_x, m_k, m_mu);
    let discriminant = b * b - 4.0 * a * c;
    let mut roots = if a == 0.0 {
        if b == 0.0 {
            Vec::new()
        } else {
            vec![-c / b]
        }
    } else if discriminant < 0.0 {
        return Err(fail(discriminant, Vec::new()));
    } else {
        // q ≠ 0 here: q = 0 needs b = 0 and discriminant = −4ac = a/2 = 0.
        let q = -0.5 * (b + discriminant.sqrt().copysign(b));
        vec![q / a, c / q]
    };
    roots.sort_by(f64::total_cmp);
    match roots.iter().copied().find(|&r| r > 0.0) {
        Some(r) => Ok(r),
        None => Err(fail(discriminant, roots)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_test_vectors() {
        // analyzer/README.md, Fits and the exponent r: (37.6, 39.4, 12.3) → 0.157 and (101.5, 701.0, 27.6) → 0.174, ±0.0005.
        let r3 = exponent_r(37.6, 39.4, 12.3).unwrap();
        let r2 = exponent_r(101.5, 701.0, 27.6).unwrap();
        assert!((r3 - 0.157).abs() < 5e-4, "3D r = {r3}");
        assert!((r2 - 0.174).abs() < 5e-4, "2D r = {r2}");
        for (r, m) in [(r3, (37.6, 39.4, 12.3)), (r2, (101.5, 701.0, 27.6))] {
            let w = w_polynomial(r, m.0, m.1, m.2);
            assert!(w.abs() < 1e-14, "W(r) = {w}");
        }
    }

    #[test]
    fn paper_alternative_cutoffs_give_positive_roots_with_w_zero() {
        // Sets with one positive root (A > 0): W vanishes there to 1e-14.
        for (mx, mk, mmu) in [(20.0, 25.0, 11.0), (60.0, 55.0, 14.0), (2.0, 3.0, 1.0)] {
            let r = exponent_r(mx, mk, mmu).unwrap();
            assert!(r > 0.0);
            assert!(w_polynomial(r, mx, mk, mmu).abs() < 1e-14);
        }
    }

    #[test]
    fn zero_slopes_give_one_half() {
        // m_X = m_K = 0: W = ½r² − 1/8, r = ½ (SI).
        let r = exponent_r(0.0, 0.0, 5.0).unwrap();
        assert!((r - 0.5).abs() < 1e-15, "{r}");
    }

    #[test]
    fn linear_case_a_zero() {
        // m̃_X = 1 makes A = 0; m̃_K = 0 gives B = ½, so r = 1/(8B) = ¼.
        let r = exponent_r(10.0, 0.0, 10.0).unwrap();
        assert!((r - 0.25).abs() < 1e-15, "{r}");
    }

    #[test]
    fn two_positive_roots_choose_smallest() {
        // m̃_X = 2, m̃_K = ¼: A = −¼, B = 7/8, roots (7/8 ∓ √0.640625)/½.
        let r = exponent_r(20.0, 2.5, 10.0).unwrap();
        let expected = (0.875 - 0.640625f64.sqrt()) / 0.5;
        assert!((r - expected).abs() < 1e-14, "{r} vs {expected}");
        assert!(w_polynomial(r, 20.0, 2.5, 10.0).abs() < 1e-15);
        // The other root is positive too and larger.
        let other = (0.875 + 0.640625f64.sqrt()) / 0.5;
        assert!(w_polynomial(other, 20.0, 2.5, 10.0).abs() < 1e-13 && other > r);
    }

    #[test]
    fn no_positive_root_cases() {
        // Two negative real roots: m̃_X = ½, m̃_K = 2 → A = −¾, B = −¾.
        let e = exponent_r(5.0, 20.0, 10.0).unwrap_err();
        assert_eq!(e.roots.len(), 2);
        assert!(e.roots.iter().all(|&r| r < 0.0), "{e:?}");
        assert!((e.discriminant - 0.1875).abs() < 1e-14);
        for &r in &e.roots {
            assert!(w_polynomial(r, 5.0, 20.0, 10.0).abs() < 1e-14);
        }
        assert!(e.to_string().contains("not positive"), "{e}");
        assert!(e.to_string().contains("m_X = 5"), "{e}");

        // Complex roots: m̃_X = m̃_K = ¾ → A = −1/16, B = 0, discriminant −1/32.
        let e = exponent_r(7.5, 7.5, 10.0).unwrap_err();
        assert!(e.roots.is_empty());
        assert!((e.discriminant + 1.0 / 32.0).abs() < 1e-15);
        assert!(e.to_string().contains("complex"), "{e}");

        // The paper's example m̃_X = m̃_K = 1: W = −1/8, no root at all.
        let e = exponent_r(3.0, 3.0, 3.0).unwrap_err();
        assert!(e.roots.is_empty());
        assert!(e.to_string().contains("constant"), "{e}");

        // Bad inputs.
        let e = exponent_r(1.0, 1.0, 0.0).unwrap_err();
        assert!(e.discriminant.is_nan());
        assert!(e.to_string().contains("m_mu is zero"), "{e}");
        assert!(exponent_r(f64::NAN, 1.0, 1.0).is_err());
    }

    #[test]
    fn m_f_is_the_rescaled_slope() {
        // f = a + bφ equals f₀(1 − m(φ/φ₀ − 1)) for every φ.
        let (a, b, phi0) = (5.0, -7.0, 0.611);
        let m = m_f(a, b, phi0);
        let f0 = a + b * phi0;
        for phi in [0.58, 0.611, 0.63, 0.65] {
            let lhs = a + b * phi;
            let rhs = f0 * (1.0 - m * (phi / phi0 - 1.0));
            assert!((lhs - rhs).abs() < 1e-12, "{lhs} vs {rhs}");
        }
        assert!(m_f(-1.0, 1.0, 1.0).is_infinite());
    }
}
