//! Orthogonal-distance (total least squares) straight-line fits `y = a + b x`.
//!
//! analyzer/README.md, Fits and the exponent r asks for "orthogonal-distance linear fits `a + bφ`" of the scaled
//! transport coefficients against the packing fraction. The two variables have
//! different units and very different spreads (φ varies by ~0.02 around 0.6,
//! `𝒳` or `𝒦` by orders of magnitude more), so a distance "orthogonal to the
//! line" is only defined once a scale is chosen for each axis. This module
//! offers the general fit and fixes one scaling for [`odr_line`].
//!
//! # The estimator (Deming regression)
//! With sample means `x̄, ȳ` and centred co-moments
//! `s_xx = Σ(x−x̄)²`, `s_yy = Σ(y−ȳ)²`, `s_xy = Σ(x−x̄)(y−ȳ)`, the line that
//! minimises `Σ [ (x_i − X_i)² + (y_i − Y_i)²/δ ]` over points `(X_i, Y_i)` on
//! the line (δ = ratio of the y-error variance to the x-error variance) has
//!
//! ```text
//! b = (s_yy − δ s_xx + √((s_yy − δ s_xx)² + 4 δ s_xy²)) / (2 s_xy),   a = ȳ − b x̄
//! ```
//!
//! (evaluated in the algebraically equal form `2δ s_xy / (√(…) − (s_yy − δ s_xx))`
//! when `s_yy − δ s_xx < 0`, which avoids cancellation). `δ = 1` is the plain
//! orthogonal fit in raw units ([`odr_line_unscaled`]); this is what
//! `scipy.odr` computes for `RealData(x, y)` without `sx`/`sy` (unit weights).
//!
//! # The scaling used by [`odr_line`]
//! Each variable is divided by its own sample standard deviation, the
//! orthogonal (`δ = 1`) fit is made in those dimensionless variables, and the
//! line is transformed back. That is Deming regression with
//! `δ = s_yy/s_xx`, for which the formula reduces to
//! `b = sign(s_xy) · √(s_yy/s_xx)`: the *standardised (reduced) major axis*.
//! It is invariant under a change of units of either variable and symmetric
//! under swapping x and y (the slope inverts, the line is the same), which is
//! why it is the default here. A `scipy.odr` user obtains the same line by
//! passing `sx = std(x)` and `sy = std(y)` to `RealData` (equal relative
//! weights per axis); the unweighted `scipy.odr` result is
//! [`odr_line_unscaled`], which, when `s_yy ≫ s_xx` as for the coefficient
//! fits, tends to the regression of x on y and gives a steeper slope.
//! Note that the standardised major axis slope does not shrink with the
//! correlation: for weakly correlated data `|b| = s_y/s_x` still.
//!
//! # Uncertainties
//! `sigma_a`, `sigma_b` are delete-one jackknife standard errors,
//! `σ_θ² = (n−1)/n Σ_i (θ_(i) − θ̄_(·))²`, where `θ_(i)` is the fit with
//! point i left out (the scaled fit re-derives its scales from each subset)
//! and `θ̄_(·)` their mean. The leave-one-out co-moments are down-dated in
//! O(1) each, so the whole fit is O(n). For large n this agrees with the
//! asymptotic formula of the standardised major axis,
//! `σ_b ≈ |b| √((1 − ρ²)/n)` (ρ the correlation coefficient); unlike that
//! formula it needs no normality assumption. With n = 2, or when a
//! leave-one-out subset is degenerate, the uncertainties are `f64::INFINITY`
//! (no estimate is possible, and a comparison `sigma < tol` is then false).

use serde::Serialize;

/// A fitted straight line `y = a + b x` with jackknife standard errors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LineFit {
    /// Intercept `a`.
    pub a: f64,
    /// Slope `b`.
    pub b: f64,
    /// Number of points fitted.
    pub n: usize,
    /// Jackknife standard error of `a` (`f64::INFINITY` when not estimable).
    pub sigma_a: f64,
    /// Jackknife standard error of `b` (`f64::INFINITY` when not estimable).
    pub sigma_b: f64,
}

impl LineFit {
    /// The line's value `a + b x`.
    pub fn value_at(&self, x: f64) -> f64 {
        self.a + self.b * x
    }

    /// The abscissa where the line takes the value `y`, `(y − a)/b`; `None`
    /// for a horizontal line.
    pub fn x_at(&self, y: f64) -> Option<f64> {
        if self.b == 0.0 || !self.b.is_finite() {
            None
        } else {
            Some((y - self.a) / self.b)
        }
    }
}

/// Orthogonal-distance fit of `y = a + b x` after scaling each variable by its
/// sample standard deviation (the standardised major axis, see the module
/// documentation).
///
/// Returns `None` for fewer than 2 points, slices of different lengths,
/// non-finite values, zero spread in x or in y, or zero covariance (no
/// preferred direction).
pub fn odr_line(x: &[f64], y: &[f64]) -> Option<LineFit> {
    fit(x, y, Scaling::StandardDeviation)
}

/// Orthogonal-distance fit of `y = a + b x` in raw units (Deming regression
/// with error-variance ratio `δ = 1`; `scipy.odr` with unit weights).
///
/// Returns `None` in the same cases as [`odr_line`].
pub fn odr_line_unscaled(x: &[f64], y: &[f64]) -> Option<LineFit> {
    fit(x, y, Scaling::ErrorVarianceRatio(1.0))
}

/// Deming regression of `y = a + b x` with a fixed ratio
/// `delta = var(y errors)/var(x errors)`: the orthogonal fit after dividing y
/// by `√delta`. `delta → 0` is ordinary least squares of y on x, `delta → ∞`
/// that of x on y.
///
/// Returns `None` in the same cases as [`odr_line`], and for a `delta` that is
/// not finite and positive.
pub fn deming_line(x: &[f64], y: &[f64], delta: f64) -> Option<LineFit> {
    if !(delta.is_finite() && delta > 0.0) {
        return None;
    }
    fit(x, y, Scaling::ErrorVarianceRatio(delta))
}

/// The standardised-major-axis lines `(a, b)` of [`odr_line`] with each
/// point left out in turn (the jackknife replicates behind `sigma_a`,
/// `sigma_b`), in the order of the points: entry `i` is the fit without
/// point `i`, `None` where that subset has no defined line. O(n) by
/// down-dating the co-moments.
///
/// Returns `None` when [`odr_line`] of all the points would, or for fewer
/// than 3 points.
pub fn leave_one_out_lines(x: &[f64], y: &[f64]) -> Option<Vec<Option<(f64, f64)>>> {
    let n = x.len();
    if n < 3 || y.len() != n || x.iter().chain(y).any(|v| !v.is_finite()) {
        return None;
    }
    let all = Moments::of(x, y);
    all.line(Scaling::StandardDeviation)?;
    Some(
        x.iter()
            .zip(y)
            .map(|(&xi, &yi)| all.without(xi, yi).line(Scaling::StandardDeviation))
            .collect(),
    )
}

/// How the two axes are weighted against each other.
#[derive(Clone, Copy, Debug)]
enum Scaling {
    /// δ = s_yy/s_xx of the data being fitted.
    StandardDeviation,
    /// A fixed δ.
    ErrorVarianceRatio(f64),
}

/// Sufficient statistics of a point set: count, means and centred co-moments.
#[derive(Clone, Copy, Debug)]
struct Moments {
    n: f64,
    mx: f64,
    my: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
}

impl Moments {
    /// Two-pass computation (means first, then centred sums).
    fn of(x: &[f64], y: &[f64]) -> Self {
        let n = x.len() as f64;
        let mx = x.iter().sum::<f64>() / n;
        let my = y.iter().sum::<f64>() / n;
        let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
        for (&xi, &yi) in x.iter().zip(y) {
            let (dx, dy) = (xi - mx, yi - my);
            sxx += dx * dx;
            syy += dy * dy;
            sxy += dx * dy;
        }
        Moments {
            n,
            mx,
            my,
            sxx,
            syy,
            sxy,
        }
    }

    /// The moments with the point `(x, y)` removed (Welford down-date).
    fn without(&self, x: f64, y: f64) -> Self {
        let n = self.n - 1.0;
        let (dx, dy) = (x - self.mx, y - self.my);
        let f = self.n / n;
        Moments {
            n,
            mx: self.mx - dx / n,
            my: self.my - dy / n,
            sxx: (self.sxx - dx * dx * f).max(0.0),
            syy: (self.syy - dy * dy * f).max(0.0),
            sxy: self.sxy - dx * dy * f,
        }
    }

    /// The fitted `(a, b)`, or `None` when the direction is undefined.
    fn line(&self, scaling: Scaling) -> Option<(f64, f64)> {
        // Relative tolerance for "zero" spread or covariance after down-dates.
        let tiny = 1e-14;
        let spread = self.sxx.max(self.syy);
        if !(self.sxx > tiny * spread && self.syy > tiny * spread) {
            return None;
        }
        if self.sxy.abs() <= tiny * (self.sxx * self.syy).sqrt() {
            return None;
        }
        let b = match scaling {
            Scaling::StandardDeviation => self.sxy.signum() * (self.syy / self.sxx).sqrt(),
            Scaling::ErrorVarianceRatio(delta) => {
                let d = self.syy - delta * self.sxx;
                let root = (d * d + 4.0 * delta * self.sxy * self.sxy).sqrt();
                if d >= 0.0 {
                    (d + root) / (2.0 * self.sxy)
                } else {
                    2.0 * delta * self.sxy / (root - d)
                }
            }
        };
        let a = self.my - b * self.mx;
        (a.is_finite() && b.is_finite()).then_some((a, b))
    }
}

fn fit(x: &[f64], y: &[f64], scaling: Scaling) -> Option<LineFit> {
    let n = x.len();
    if n < 2 || y.len() != n || x.iter().chain(y).any(|v| !v.is_finite()) {
        return None;
    }
    let all = Moments::of(x, y);
    let (a, b) = all.line(scaling)?;
    let (sigma_a, sigma_b) =
        jackknife(&all, x, y, scaling).unwrap_or((f64::INFINITY, f64::INFINITY));
    Some(LineFit {
        a,
        b,
        n,
        sigma_a,
        sigma_b,
    })
}

/// Delete-one jackknife standard errors of `(a, b)`; `None` when n < 3 or a
/// leave-one-out subset has no defined line.
fn jackknife(all: &Moments, x: &[f64], y: &[f64], scaling: Scaling) -> Option<(f64, f64)> {
    let n = x.len();
    if n < 3 {
        return None;
    }
    let mut fits = Vec::with_capacity(n);
    for (&xi, &yi) in x.iter().zip(y) {
        fits.push(all.without(xi, yi).line(scaling)?);
    }
    let nf = n as f64;
    let mean_a = fits.iter().map(|f| f.0).sum::<f64>() / nf;
    let mean_b = fits.iter().map(|f| f.1).sum::<f64>() / nf;
    let var_a = fits.iter().map(|f| (f.0 - mean_a).powi(2)).sum::<f64>() * (nf - 1.0) / nf;
    let var_b = fits.iter().map(|f| (f.1 - mean_b).powi(2)).sum::<f64>() * (nf - 1.0) / nf;
    Some((var_a.sqrt(), var_b.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Rng;

    /// Noisy points around `y = a + b x`, x uniform in [x0, x0 + w].
    fn noisy(
        rng: &mut Rng,
        n: usize,
        a: f64,
        b: f64,
        x0: f64,
        w: f64,
        ex: f64,
        ey: f64,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut xs = Vec::with_capacity(n);
        let mut ys = Vec::with_capacity(n);
        for _ in 0..n {
            let t = x0 + w * rng.uniform();
            xs.push(t + ex * rng.normal());
            ys.push(a + b * t + ey * rng.normal());
        }
        (xs, ys)
    }

    /// Independent TLS slope: the principal axis angle of the 2×2 covariance,
    /// `θ = ½ atan2(2 s_xy, s_xx − s_yy)`.
    fn principal_axis_slope(x: &[f64], y: &[f64]) -> f64 {
        let n = x.len() as f64;
        let mx = x.iter().sum::<f64>() / n;
        let my = y.iter().sum::<f64>() / n;
        let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
        let syy: f64 = y.iter().map(|v| (v - my).powi(2)).sum();
        let sxy: f64 = x.iter().zip(y).map(|(u, v)| (u - mx) * (v - my)).sum();
        (0.5 * (2.0 * sxy).atan2(sxx - syy)).tan()
    }

    fn std_dev(v: &[f64]) -> f64 {
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    }

    #[test]
    fn exact_line_is_recovered_to_1e12() {
        // Units as in the coefficient fits: φ ≈ 0.6, y with a steep slope.
        let x: Vec<f64> = (0..20).map(|i| 0.58 + 0.003 * i as f64).collect();
        let y: Vec<f64> = x.iter().map(|&p| 250.0 - 400.0 * p).collect();
        for f in [
            odr_line(&x, &y).unwrap(),
            odr_line_unscaled(&x, &y).unwrap(),
            deming_line(&x, &y, 1e-3).unwrap(),
        ] {
            assert!((f.b + 400.0).abs() < 1e-12 * 400.0, "b = {}", f.b);
            assert!((f.a - 250.0).abs() < 1e-12 * 250.0, "a = {}", f.a);
            assert_eq!(f.n, 20);
            // Exact data: every leave-one-out fit is the same line.
            assert!(f.sigma_b < 1e-9 && f.sigma_a < 1e-9, "{f:?}");
        }
    }

    #[test]
    fn exact_line_with_positive_slope_and_two_points() {
        let f = odr_line(&[1.0, 3.0], &[2.0, 8.0]).unwrap();
        assert!(
            (f.b - 3.0).abs() < 1e-12 && (f.a + 1.0).abs() < 1e-12,
            "{f:?}"
        );
        assert_eq!(f.sigma_a, f64::INFINITY);
        assert_eq!(f.sigma_b, f64::INFINITY);
        assert!((f.value_at(2.0) - 5.0).abs() < 1e-12);
        assert!((f.x_at(5.0).unwrap() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn unscaled_fit_matches_principal_axis_and_closed_form_on_noisy_data() {
        let mut rng = Rng::new(7);
        let (x, y) = noisy(&mut rng, 500, 1.0, 2.0, 0.0, 3.0, 0.3, 0.3);
        let f = odr_line_unscaled(&x, &y).unwrap();
        let b_axis = principal_axis_slope(&x, &y);
        assert!(
            (f.b - b_axis).abs() < 1e-10 * b_axis.abs(),
            "{} vs {}",
            f.b,
            b_axis
        );
        // Closed form for equal error variances, written out independently.
        let n = x.len() as f64;
        let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
        let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
        let syy: f64 = y.iter().map(|v| (v - my).powi(2)).sum();
        let sxy: f64 = x.iter().zip(&y).map(|(u, v)| (u - mx) * (v - my)).sum();
        let b_cf = (syy - sxx + ((syy - sxx).powi(2) + 4.0 * sxy * sxy).sqrt()) / (2.0 * sxy);
        assert!((f.b - b_cf).abs() < 1e-12 * b_cf.abs());
        assert!((f.a - (my - b_cf * mx)).abs() < 1e-10);
        // And the true slope is recovered within a few standard errors.
        assert!((f.b - 2.0).abs() < 4.0 * f.sigma_b, "{f:?}");
    }

    #[test]
    fn negative_slope_with_small_covariance_uses_stable_branch() {
        // s_yy < s_xx: the cancellation-free branch of the formula.
        let mut rng = Rng::new(11);
        let (x, y) = noisy(&mut rng, 300, 0.5, -0.1, 0.0, 10.0, 0.05, 0.05);
        let f = odr_line_unscaled(&x, &y).unwrap();
        let b_axis = principal_axis_slope(&x, &y);
        assert!(
            (f.b - b_axis).abs() < 1e-10 * b_axis.abs(),
            "{} vs {}",
            f.b,
            b_axis
        );
    }

    #[test]
    fn scaled_fit_is_tls_of_standardised_data_transformed_back() {
        let mut rng = Rng::new(3);
        // φ-like x with small spread, y of large magnitude and spread.
        let (x, y) = noisy(&mut rng, 400, 40.0, -60.0, 0.60, 0.04, 0.002, 0.3);
        let f = odr_line(&x, &y).unwrap();
        let (sx, sy) = (std_dev(&x), std_dev(&y));
        let xs: Vec<f64> = x.iter().map(|v| v / sx).collect();
        let ys: Vec<f64> = y.iter().map(|v| v / sy).collect();
        let b_scaled = principal_axis_slope(&xs, &ys);
        let b_back = b_scaled * sy / sx;
        assert!(
            (f.b - b_back).abs() < 1e-10 * b_back.abs(),
            "{} vs {}",
            f.b,
            b_back
        );
        let n = x.len() as f64;
        let a_back = y.iter().sum::<f64>() / n - b_back * x.iter().sum::<f64>() / n;
        assert!((f.a - a_back).abs() < 1e-9 * a_back.abs());
        // Unit invariance: rescaling x by 100 scales b by 1/100, same line.
        let x100: Vec<f64> = x.iter().map(|v| 100.0 * v).collect();
        let g = odr_line(&x100, &y).unwrap();
        assert!((g.b * 100.0 - f.b).abs() < 1e-10 * f.b.abs());
        assert!((g.a - f.a).abs() < 1e-9 * f.a.abs());
    }

    #[test]
    fn scaled_fit_is_symmetric_under_swapping_axes() {
        let mut rng = Rng::new(5);
        let (x, y) = noisy(&mut rng, 200, 3.0, 7.0, 0.0, 1.0, 0.05, 0.4);
        let f = odr_line(&x, &y).unwrap();
        let g = odr_line(&y, &x).unwrap();
        assert!((f.b * g.b - 1.0).abs() < 1e-12, "{} * {}", f.b, g.b);
        // Same line: x = (y − a)/b.
        assert!((g.a + f.a / f.b).abs() < 1e-10 * (f.a / f.b).abs().max(1.0));
    }

    #[test]
    fn jackknife_error_agrees_with_asymptotic_formula() {
        // σ_b ≈ |b| √((1 − ρ²)/n) for the standardised major axis; 15 % tolerance.
        let mut rng = Rng::new(17);
        let (x, y) = noisy(&mut rng, 4000, 1.0, 2.0, 0.0, 1.0, 0.05, 0.2);
        let f = odr_line(&x, &y).unwrap();
        let n = x.len() as f64;
        let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
        let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
        let syy: f64 = y.iter().map(|v| (v - my).powi(2)).sum();
        let sxy: f64 = x.iter().zip(&y).map(|(u, v)| (u - mx) * (v - my)).sum();
        let rho2 = sxy * sxy / (sxx * syy);
        let expected = f.b.abs() * ((1.0 - rho2) / n).sqrt();
        let rel = f.sigma_b / expected - 1.0;
        assert!(
            rel.abs() < 0.15,
            "jackknife {} vs asymptotic {}",
            f.sigma_b,
            expected
        );
    }

    #[test]
    fn jackknife_error_matches_scatter_over_replicas() {
        // The jackknife σ_b of one data set vs the spread of b over 200
        // replicas of 100 points: agree within 25 %.
        let mut rng = Rng::new(23);
        let mut bs = Vec::new();
        let mut sig = Vec::new();
        for _ in 0..200 {
            let (x, y) = noisy(&mut rng, 100, 0.0, 1.0, 0.0, 1.0, 0.05, 0.05);
            let f = odr_line_unscaled(&x, &y).unwrap();
            bs.push(f.b);
            sig.push(f.sigma_b);
        }
        let spread = std_dev(&bs);
        let mean_sig = sig.iter().sum::<f64>() / sig.len() as f64;
        assert!(
            (mean_sig / spread - 1.0).abs() < 0.25,
            "jackknife {mean_sig} vs replica spread {spread}"
        );
    }

    #[test]
    fn degenerate_inputs_give_none() {
        assert!(odr_line(&[], &[]).is_none());
        assert!(odr_line(&[1.0], &[2.0]).is_none());
        assert!(odr_line(&[1.0, 2.0], &[2.0]).is_none(), "length mismatch");
        assert!(
            odr_line(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_none(),
            "no x spread"
        );
        assert!(
            odr_line(&[1.0, 2.0, 3.0], &[5.0, 5.0, 5.0]).is_none(),
            "no y spread"
        );
        assert!(
            odr_line(&[0.0, 1.0, 0.0, 1.0], &[0.0, 0.0, 1.0, 1.0]).is_none(),
            "zero covariance"
        );
        assert!(
            odr_line(&[0.0, f64::NAN, 2.0], &[0.0, 1.0, 2.0]).is_none(),
            "NaN"
        );
        assert!(odr_line_unscaled(&[1.0, 1.0], &[1.0, 2.0]).is_none());
        assert!(
            deming_line(&[0.0, 1.0, 2.0], &[0.0, 1.0, 2.0], 0.0).is_none(),
            "δ = 0"
        );
        assert!(deming_line(&[0.0, 1.0, 2.0], &[0.0, 1.0, 2.0], f64::NAN).is_none());
    }

    #[test]
    fn leave_one_out_degeneracy_gives_infinite_errors() {
        // Three points, two of which share x: leaving out the third leaves no x spread.
        let f = odr_line(&[0.0, 0.0, 1.0], &[0.0, 1.0, 2.0]).unwrap();
        assert!(f.b.is_finite());
        assert_eq!(f.sigma_b, f64::INFINITY);
    }

    #[test]
    fn large_offset_is_handled() {
        // x around 1e6 with unit spread: two-pass moments keep full precision.
        let x: Vec<f64> = (0..50).map(|i| 1e6 + i as f64).collect();
        let y: Vec<f64> = x.iter().map(|v| 2.0 * (v - 1e6) + 1.0).collect();
        let f = odr_line(&x, &y).unwrap();
        assert!((f.b - 2.0).abs() < 1e-12, "{}", f.b);
        assert!((f.value_at(1e6) - 1.0).abs() < 1e-6);
    }
}
