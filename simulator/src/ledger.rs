//! The energy ledger (simulator/README.md, Energy ledger): what is stored ([`Stored`]), what has
//! been dissipated and worked since the start ([`Cumulative`]), and how one
//! step is booked into it.
//!
//! Closure: `E(t) + dissipated(t) − external_work(t) = E(0)` up to the
//! integrator's second-order error. The external work is the plates' work
//! `−½ (F_p(t) + F_p(t+Δt))·v_p Δt` (force of the grains on the plate, plate
//! velocity over the step); gravity enters through its potential `−m g·x`
//! evaluated at unwrapped positions (periodic image counts are kept), so chute
//! flows along a periodic axis keep a continuous ledger. The per-contact
//! dissipation booking is the contact law's ([`crate::contact`]).

use crate::contact::Dissipation;
use crate::math::{Dim, Vect};
use crate::setup::Kind;

/// Cumulative ledger terms since the start.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cumulative {
    /// Energy dissipated by dashpots.
    pub dashpot: f64,
    /// Energy dissipated by frictional slip.
    pub slip: f64,
    /// Energy lost by tangential stiffness changes.
    pub stiffness: f64,
    /// Work done by the bottom plate on the grains.
    pub work_bottom: f64,
    /// Work done by the top plate on the grains.
    pub work_top: f64,
}

impl Cumulative {
    /// Total dissipated energy.
    pub fn dissipated(&self) -> f64 {
        self.dashpot + self.slip + self.stiffness
    }
    /// Friction dissipation (slip plus stiffness change).
    pub fn friction(&self) -> f64 {
        self.slip + self.stiffness
    }
    /// Total external work.
    pub fn external_work(&self) -> f64 {
        self.work_bottom + self.work_top
    }

    /// Books one step: the plates' work `−½ (F(t) + F(t+Δt))·v Δt` along
    /// their direction of motion (x for the bottom plate at x velocity
    /// `bottom_velocity`, y for the top plate at `top_velocity`), then the
    /// step's dissipation by mechanism.
    #[inline]
    pub fn book_step(
        &mut self,
        plate_force_x: (f64, f64),
        bottom_velocity: f64,
        plate_force_y: (f64, f64),
        top_velocity: f64,
        dt: f64,
        diss: Dissipation,
    ) {
        self.work_bottom -= 0.5 * (plate_force_x.0 + plate_force_x.1) * bottom_velocity * dt;
        self.work_top -= 0.5 * (plate_force_y.0 + plate_force_y.1) * top_velocity * dt;
        self.dashpot += diss.dashpot;
        self.slip += diss.slip;
        self.stiffness += diss.stiffness;
    }
}

/// Stored energies at one instant (free grains and contacts).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Stored {
    /// Translational kinetic energy `Σ ½ m |v|²`.
    pub kinetic: f64,
    /// Rotational kinetic energy `Σ ½ I |ω|²`.
    pub rotational: f64,
    /// Gravitational potential `−Σ m g·x` (unwrapped, origin at the box corner).
    pub gravitational: f64,
    /// Hertz energy `Σ (2/5) k_n δ²`.
    pub normal_elastic: f64,
    /// Tangential spring energy `Σ |F_te|²/(2 k_t)`.
    pub tangential_elastic: f64,
}

impl Stored {
    /// Sum of all stored energies.
    pub fn total(&self) -> f64 {
        self.kinetic
            + self.rotational
            + self.gravitational
            + self.normal_elastic
            + self.tangential_elastic
    }
}

/// Gravitational potential `−Σ m g·x` of the free grains at unwrapped
/// positions (`x + n L` per axis with the image counts `n`), summed over
/// fixed chunks of `chunk` grains in a fixed order (the same sum for any
/// thread count).
pub fn gravitational_energy<D: Dim>(
    g: D::Vector,
    box_lengths: D::Vector,
    kind: &[Kind],
    mass: &[f64],
    pos: &[D::Vector],
    image_count: &[[i32; 3]],
    chunk: usize,
) -> f64 {
    let l = box_lengths;
    let n = pos.len();
    let mut total = 0.0;
    for c0 in (0..n).step_by(chunk) {
        let mut s = 0.0;
        for i in c0..(c0 + chunk).min(n) {
            if kind[i] != Kind::Free {
                continue;
            }
            let mut x = pos[i];
            for k in 0..D::DIM {
                x.set(k, x.get(k) + image_count[i][k] as f64 * l.get(k));
            }
            s -= mass[i] * g.dot(x);
        }
        total += s;
    }
    total
}
