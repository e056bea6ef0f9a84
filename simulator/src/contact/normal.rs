//! Hertz normal force with the Tsuji dashpot ([`super::damping`]) and the
//! no-attraction clamp (SPEC §2).

use super::damping;
pub use super::damping::damping_prefactor;

/// Normal part of one contact at overlap `δ > 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalForce {
    /// Contact radius `a = √(R* δ)`.
    pub contact_radius: f64,
    /// Dashpot coefficient `γ_n = β √(m* k_n)`.
    pub damping: f64,
    /// Applied normal force magnitude `max(0, k_n δ − γ_n v·n)` (along `n`, on i).
    pub magnitude: f64,
    /// Applied damping part (after the clamp): `magnitude − k_n δ`.
    pub damping_part: f64,
    /// Stored Hertz energy `(2/5) k_n δ²`.
    pub energy: f64,
}

/// Hertz–Tsuji normal force, `k_n = (4/3) E* a`. `vn = v·n` (negative on
/// approach); `damping_prefactor = β √((4/3) E* m*)`, so that
/// `γ_n = β √(m* k_n) = damping_prefactor · √a`.
#[inline(always)]
pub fn hertz_tsuji(
    e_star: f64,
    damping_prefactor: f64,
    delta: f64,
    rstar: f64,
    vn: f64,
) -> NormalForce {
    let a = (rstar * delta).sqrt();
    let kn = (4.0 / 3.0) * e_star * a;
    let elastic = kn * delta;
    let gn = damping::normal_coefficient(damping_prefactor, a);
    let magnitude = (elastic - gn * vn).max(0.0);
    NormalForce {
        contact_radius: a,
        damping: gn,
        magnitude,
        damping_part: magnitude - elastic,
        energy: 0.4 * kn * delta * delta,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hertz_force_and_energy_match_closed_forms() {
        let (e, r, d) = (1.0, 0.25, 1e-3);
        let f = hertz_tsuji(e, 0.0, d, r, 0.0);
        let hertz = 4.0 / 3.0 * e * r.sqrt() * d.powf(1.5);
        assert!((f.magnitude - hertz).abs() < 1e-15);
        let u = 8.0 / 15.0 * e * r.sqrt() * d.powf(2.5);
        assert!((f.energy - u).abs() < 1e-18);
    }

    #[test]
    fn dashpot_coefficient_is_beta_sqrt_mk() {
        let (e, r, d, m, beta) = (1.0, 0.25, 1e-3, 0.5, 0.6);
        let f = hertz_tsuji(e, damping_prefactor(beta, e, m), d, r, 0.0);
        let kn = 4.0 / 3.0 * e * (r * d).sqrt();
        assert!((f.damping - beta * (m * kn).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn clamp_prevents_attraction() {
        // Fast separation: the dashpot would pull; the clamp gives zero force.
        let f = hertz_tsuji(1.0, damping_prefactor(1.0, 1.0, 0.5), 1e-4, 0.25, 10.0);
        assert_eq!(f.magnitude, 0.0);
        assert!(f.damping_part < 0.0);
    }
}
