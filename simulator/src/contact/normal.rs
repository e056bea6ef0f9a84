//! The normal sub-model (simulator/README.md, Contact law): Hertz's elastic force ([`Hertz`]), and the
//! normal force it makes with a damping sub-model ([`super::damping`]) and
//! the no-attraction clamp ([`normal_force`]).

pub use super::damping::damping_prefactor;
use super::damping::{DampingModel, Tsuji};
use crate::math::lanes::Lane;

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

/// Elastic part of a normal force at overlap `δ > 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Elastic {
    /// Contact radius `a`.
    pub contact_radius: f64,
    /// Elastic force magnitude (repulsive, along `n`).
    pub force: f64,
    /// Stored elastic energy.
    pub energy: f64,
}

/// A normal sub-model: the elastic normal force of a pair with reduced
/// radius `R*` and effective modulus `E*` at overlap `δ`.
pub trait NormalModel: 'static {
    /// The scene-file name (`[contact] normal = "..."`).
    const NAME: &'static str;
    /// Elastic force, contact radius and stored energy at overlap `δ > 0`.
    fn elastic(e_star: f64, delta: f64, rstar: f64) -> Elastic;
    /// [`NormalModel::elastic`] of a batch of contacts: contact radius,
    /// force and energy, lane by lane bit for bit the scalar values.
    fn elastic_lanes<L: Lane>(e_star: f64, delta: L, rstar: L) -> [L; 3];
}

/// Hertz: `a = √(R* δ)`, `k_n = (4/3) E* a`, force `k_n δ`, energy
/// `(2/5) k_n δ²`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Hertz;

impl NormalModel for Hertz {
    const NAME: &'static str = "hertz";
    #[inline(always)]
    fn elastic(e_star: f64, delta: f64, rstar: f64) -> Elastic {
        let a = (rstar * delta).sqrt();
        let kn = (4.0 / 3.0) * e_star * a;
        Elastic {
            contact_radius: a,
            force: kn * delta,
            energy: 0.4 * kn * delta * delta,
        }
    }
    #[inline(always)]
    fn elastic_lanes<L: Lane>(e_star: f64, delta: L, rstar: L) -> [L; 3] {
        let a = (rstar * delta).sqrt();
        let kn = L::splat((4.0 / 3.0) * e_star) * a;
        [a, kn * delta, L::splat(0.4) * kn * delta * delta]
    }
}

/// Normal force of normal model `N` with damping model `Dm` and the
/// no-attraction clamp: `max(0, F_el − γ_n v·n)`. `vn = v·n` (negative on
/// approach); `damping_prefactor` is the pair's ([`DampingModel::prefactor`]).
#[inline(always)]
pub fn normal_force<N: NormalModel, Dm: DampingModel>(
    e_star: f64,
    damping_prefactor: f64,
    delta: f64,
    rstar: f64,
    vn: f64,
) -> NormalForce {
    let el = N::elastic(e_star, delta, rstar);
    let gn = Dm::normal_coefficient(damping_prefactor, el.contact_radius);
    let magnitude = (el.force - gn * vn).max(0.0);
    NormalForce {
        contact_radius: el.contact_radius,
        damping: gn,
        magnitude,
        damping_part: magnitude - el.force,
        energy: el.energy,
    }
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
    normal_force::<Hertz, Tsuji>(e_star, damping_prefactor, delta, rstar, vn)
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
