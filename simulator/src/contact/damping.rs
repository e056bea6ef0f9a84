//! The damping sub-model (simulator/README.md, Contact law), Tsuji's dashpot ([`Tsuji`]): normal damping `γ_n = β √(m* k_n)` with the
//! Hertz stiffness `k_n = (4/3) E* a`, tangential damping `γ_t = A_t γ_n`,
//! and the work a dashpot force does over a step (the dissipation booking of
//! [`super`]).
//!
//! `β = c·A(e)` comes from the material (`Material::damping_beta`); with
//! `damping_prefactor = β √((4/3) E* m*)`, computed once per pair, the
//! coefficient is `γ_n = damping_prefactor · √a`.

use crate::math::lanes::Lane;
use crate::math::Vect;

/// A damping sub-model: the dashpot coefficients of a contact.
pub trait DampingModel: 'static {
    /// The scene-file name (`[contact] damping = "..."`).
    const NAME: &'static str;
    /// The part of the normal coefficient fixed per pair (computed when the
    /// neighbour list is built) from `β`, `E*` and the reduced mass `m*`.
    fn prefactor(beta: f64, e_star: f64, mstar: f64) -> f64;
    /// Normal coefficient `γ_n` at contact radius `a`.
    fn normal_coefficient(prefactor: f64, a: f64) -> f64;
    /// [`DampingModel::normal_coefficient`] of a batch, lane by lane.
    fn normal_coefficient_lanes<L: Lane>(prefactor: L, a: L) -> L;
    /// [`DampingModel::tangential_coefficient`] of a batch, lane by lane.
    fn tangential_coefficient_lanes<L: Lane>(tangential_damping_ratio: f64, gn: L) -> L;
    /// Tangential coefficient `γ_t` from the normal one and `A_t`.
    fn tangential_coefficient(tangential_damping_ratio: f64, gn: f64) -> f64;
}

/// Tsuji's dashpot `γ_n = β √(m* k_n)` on the Hertz stiffness, `γ_t = A_t γ_n`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Tsuji;

impl DampingModel for Tsuji {
    const NAME: &'static str = "tsuji";
    #[inline(always)]
    fn prefactor(beta: f64, e_star: f64, mstar: f64) -> f64 {
        damping_prefactor(beta, e_star, mstar)
    }
    #[inline(always)]
    fn normal_coefficient(prefactor: f64, a: f64) -> f64 {
        normal_coefficient(prefactor, a)
    }
    #[inline(always)]
    fn tangential_coefficient(tangential_damping_ratio: f64, gn: f64) -> f64 {
        tangential_coefficient(tangential_damping_ratio, gn)
    }
    #[inline(always)]
    fn normal_coefficient_lanes<L: Lane>(prefactor: L, a: L) -> L {
        prefactor * a.sqrt()
    }
    #[inline(always)]
    fn tangential_coefficient_lanes<L: Lane>(tangential_damping_ratio: f64, gn: L) -> L {
        L::splat(tangential_damping_ratio) * gn
    }
}

/// `β √((4/3) E* m*)` of a pair.
#[inline(always)]
pub fn damping_prefactor(beta: f64, e_star: f64, mstar: f64) -> f64 {
    beta * ((4.0 / 3.0) * e_star * mstar).sqrt()
}

/// Normal dashpot coefficient `γ_n = damping_prefactor · √a` at contact
/// radius `a`.
#[inline(always)]
pub fn normal_coefficient(damping_prefactor: f64, a: f64) -> f64 {
    damping_prefactor * a.sqrt()
}

/// Tangential dashpot coefficient `γ_t = A_t γ_n`.
#[inline(always)]
pub fn tangential_coefficient(tangential_damping_ratio: f64, gn: f64) -> f64 {
    tangential_damping_ratio * gn
}

/// Energy a dashpot dissipates over a step, Verlet-consistent:
/// `−½ (F_d(t)·v° + F_d(t+Δt)·v) Δt`, with `v°` the contact velocity through
/// the old branch vectors and `v` through the new ones.
#[inline(always)]
pub fn dashpot_work<V: Vect>(old: V, v_old: V, new: V, v: V, dt: f64) -> f64 {
    -0.5 * (old.dot(v_old) + new.dot(v)) * dt
}

/// The same on the step a contact opens: only the old force's half,
/// `−½ F_d(t)·v° Δt`.
#[inline(always)]
pub fn opening_work<V: Vect>(old: V, v_old: V, dt: f64) -> f64 {
    -0.5 * old.dot(v_old) * dt
}
