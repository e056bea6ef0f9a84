//! The pair contact law of simulator/README.md, Contact law as a pure kernel, composed of named
//! sub-models as in LAMMPS GRANULAR: a normal model ([`normal`]: `hertz`), a
//! damping model ([`damping`]: `tsuji`) and a tangential model
//! ([`tangential`]: `mindlin`, or `none`), composed by [`Law`] into a
//! [`ContactModel`] that the system's loops are monomorphized over (no
//! per-contact branching on scene flags). Today's law is
//! [`HertzTsujiMindlin`]; frictionless scenes run [`HertzTsuji`]. A scene
//! selects the sub-models by name (`[contact]`, [`Models::from_names`]).
//! Also here: the flat-wall contact ([`wall`]) and the per-contact
//! dissipation booking.
//!
//! Dissipation is booked consistently with velocity Verlet: over a step the
//! energy a force exchanges with the grains is half its old value times the
//! half-step contact velocity *seen through the old branch vectors* plus half
//! its new value times the same velocity through the new branch vectors
//! (that is exactly what the translational and rotational half-kicks do with
//! the old and new forces and torques). With `F_d` the applied damping force
//! (normal after the clamp, plus `−γ_t v_t` while stuck), `v°` the contact
//! velocity with the old branch vectors and `v` with the new ones:
//! - dashpot `χ_dash Δt = −½ (F_d(t)·v° + F_d(t+Δt)·v) Δt`;
//! - slip (sliding only) `χ_slip Δt = −½ (F_te(t)·v° + F_t(t+Δt)·v) Δt − ΔU_t`,
//!   where `F_te(t)` is the old spring force (the old applied tangential force
//!   less its damping part, which the dashpot term already books; this avoids
//!   counting the old dashpot twice on a stuck→sliding step) and
//!   `ΔU_t = |F_te(t+Δt)|²/2k_t − |F_res|²/2k_t`;
//! - stiffness change `|F_te(t)|²/2k_t(t) − |F_res|²/2k_t(t+Δt)` (simulator/README.md, Contact law),
//!   plus, while stuck, `−½ (F_te(t)·v° − F_res·v) Δt`: the grains felt the old
//!   spring force, not the rescaled one, over the first half-step. This term
//!   is of relative order `|ΔF_te|/|F_te|` per step; without it (and without
//!   the old branch vectors in `v°`) the ledger error of a frictional
//!   collision falls only at first order in `Δt`.
//!
//! On the step a contact opens, the dashpot work of the old force
//! (`−½ F_d(t)·v° Δt`) and the spring energy that vanishes are booked, then
//! the state is forgotten.
//!
//! All energies here are per step (`χ Δt`); divide by `Δt` for rates.

pub mod batch;
pub mod damping;
pub mod normal;
pub mod tangential;
pub mod wall;

pub use damping::{DampingModel, Tsuji};
pub use normal::{Hertz, NormalModel};
pub use tangential::{Frictionless, Mindlin, Spring, TangentialModel};

use crate::math::Vect;
use std::marker::PhantomData;

/// A contact law: one normal, one damping and one tangential sub-model.
pub trait ContactModel: 'static {
    /// Normal sub-model.
    type Normal: NormalModel;
    /// Damping sub-model.
    type Damping: DampingModel;
    /// Tangential sub-model.
    type Tangential: TangentialModel;
    /// Whether the law has a tangential force (torques, rotation and
    /// tangential history are simulated).
    const FRICTION: bool;
}

/// The composition of sub-models `N`, `Dm` and `T` (a type, never a value).
pub struct Law<N, Dm, T>(PhantomData<(N, Dm, T)>);

impl<N: NormalModel, Dm: DampingModel, T: TangentialModel> ContactModel for Law<N, Dm, T> {
    type Normal = N;
    type Damping = Dm;
    type Tangential = T;
    const FRICTION: bool = T::ACTIVE;
}

/// The law of simulator/README.md, Contact law: Hertz, Tsuji, Mindlin with the Coulomb cap.
pub type HertzTsujiMindlin = Law<Hertz, Tsuji, Mindlin>;
/// The frictionless law: Hertz and Tsuji, no tangential force.
pub type HertzTsuji = Law<Hertz, Tsuji, Frictionless>;

/// Names of the normal sub-models a scene can select.
pub const NORMAL_MODELS: [&str; 1] = [Hertz::NAME];
/// Names of the damping sub-models a scene can select.
pub const DAMPING_MODELS: [&str; 1] = [Tsuji::NAME];
/// Names of the tangential sub-models a scene can select.
pub const TANGENTIAL_MODELS: [&str; 2] = [Mindlin::NAME, Frictionless::NAME];

/// Normal sub-model selected by a scene.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum NormalChoice {
    /// [`Hertz`].
    #[default]
    Hertz,
}

/// Damping sub-model selected by a scene.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DampingChoice {
    /// [`Tsuji`].
    #[default]
    Tsuji,
}

/// Tangential sub-model selected by a scene.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TangentialChoice {
    /// [`Mindlin`] (frictionless all the same when `μ_g = 0`).
    #[default]
    Mindlin,
    /// [`Frictionless`].
    None,
}

/// The sub-models of a run's contact law, as selected by name (defaults:
/// `hertz`, `tsuji`, `mindlin`). The system picks the [`ContactModel`] type
/// from it once, at the dispatch of its passes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Models {
    /// Normal sub-model.
    pub normal: NormalChoice,
    /// Damping sub-model.
    pub damping: DampingChoice,
    /// Tangential sub-model.
    pub tangential: TangentialChoice,
}

/// A sub-model name that no sub-model has.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown {slot} model {name:?} (known: {})", known.join(", "))]
pub struct UnknownModel {
    /// `normal`, `damping` or `tangential`.
    pub slot: &'static str,
    /// The name given.
    pub name: String,
    /// The names there are.
    pub known: &'static [&'static str],
}

impl Models {
    /// Maps the three names to sub-models.
    pub fn from_names(normal: &str, damping: &str, tangential: &str) -> Result<Self, UnknownModel> {
        let unknown = |slot, name: &str, known| UnknownModel {
            slot,
            name: name.to_string(),
            known,
        };
        let normal = match normal {
            n if n == Hertz::NAME => NormalChoice::Hertz,
            n => return Err(unknown("normal", n, &NORMAL_MODELS)),
        };
        let damping = match damping {
            n if n == Tsuji::NAME => DampingChoice::Tsuji,
            n => return Err(unknown("damping", n, &DAMPING_MODELS)),
        };
        let tangential = match tangential {
            n if n == Mindlin::NAME => TangentialChoice::Mindlin,
            n if n == Frictionless::NAME => TangentialChoice::None,
            n => return Err(unknown("tangential", n, &TANGENTIAL_MODELS)),
        };
        Ok(Self {
            normal,
            damping,
            tangential,
        })
    }
}

/// Constants of the contact law, derived once per run from the material
/// ([`crate::material::Material::contact_law`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactLaw {
    /// `E*`.
    pub e_star: f64,
    /// `8 G*` (so that `k_t = 8 G* a`).
    pub kt_factor: f64,
    /// `β = c·A(e)`.
    pub beta: f64,
    /// `A_t`.
    pub tangential_damping_ratio: f64,
    /// `μ_g`.
    pub friction: f64,
    /// `Δt`.
    pub dt: f64,
}

/// Per-contact state carried between steps. A zero state is "no contact".
/// The tangential state ([`Spring`]) is kept apart so that frictionless
/// scenes carry no tangential history at all.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct History<V> {
    /// Applied damping force of the last step (for the dissipation booking).
    pub damping: V,
    /// Overlap of the last step (0: not in contact).
    pub overlap: f64,
    /// Whether the contact slid on the last step.
    pub sliding: bool,
}

/// Energy dissipated by one contact over one step, by mechanism (`χ_c Δt`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Dissipation {
    /// Dashpots (normal and, while stuck, tangential).
    pub dashpot: f64,
    /// Frictional slip.
    pub slip: f64,
    /// Tangential stiffness change (rotation and unloading rescale).
    pub stiffness: f64,
}

impl Dissipation {
    /// Sum of the three parts.
    #[inline(always)]
    pub fn total(&self) -> f64 {
        self.dashpot + self.slip + self.stiffness
    }
}

/// Outcome of one contact evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairOutcome<V> {
    /// Total force on i (`−force` on j).
    pub force: V,
    /// Dissipation over the step.
    pub dissipation: Dissipation,
    /// Stored normal elastic energy after the step.
    pub normal_energy: f64,
    /// Stored tangential elastic energy after the step.
    pub tangential_energy: f64,
}

/// Constants of one pair, computed when the neighbour list is built.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairConst {
    /// `R* = r_i r_j/(r_i + r_j)` (`r_i` against a wall).
    pub rstar: f64,
    /// `β √((4/3) E* m*)` (so that `γ_n = β √(m* k_n)`).
    pub damping_prefactor: f64,
}

impl PairConst {
    /// Constants of a pair of radii and inverse masses (0 for a plate or
    /// wall) under contact model `M`.
    #[inline]
    pub fn new<M: ContactModel>(
        law: &ContactLaw,
        ri: f64,
        rj: f64,
        inv_mi: f64,
        inv_mj: f64,
    ) -> Self {
        let rstar = if rj.is_finite() {
            ri * rj / (ri + rj)
        } else {
            ri
        };
        let mstar = 1.0 / (inv_mi + inv_mj);
        Self {
            rstar,
            damping_prefactor: M::Damping::prefactor(law.beta, law.e_star, mstar),
        }
    }
}

/// Evaluates one contact with `δ > 0`: `n` points from j to i, `v` is the
/// relative contact velocity (half step) through the current branch vectors
/// and `v_old` through the previous step's (equal to `v` for a new or a
/// frictionless contact), `h` and the tangential state
/// `spring` are updated in place. A model without a tangential force
/// (`M::FRICTION = false`) skips the tangential law entirely and never
/// touches `spring`.
#[inline(always)]
pub fn evaluate<V: Vect, M: ContactModel>(
    law: &ContactLaw,
    n: V,
    delta: f64,
    pc: PairConst,
    v: V,
    v_old: V,
    h: &mut History<V>,
    spring: &mut Spring<V>,
) -> PairOutcome<V> {
    let vn = v.dot(n);
    let nf = normal::normal_force::<M::Normal, M::Damping>(
        law.e_star,
        pc.damping_prefactor,
        delta,
        pc.rstar,
        vn,
    );
    let mut force = n * nf.magnitude;
    let mut damping = n * nf.damping_part;
    let mut diss = Dissipation::default();
    let mut tangential_energy = 0.0;
    let dt = law.dt;
    if M::FRICTION {
        let vt = v - n * vn;
        let a = nf.contact_radius;
        let old_spring = spring.force;
        let t = M::Tangential::force(
            spring,
            a,
            1.0 / a,
            law.kt_factor,
            M::Damping::tangential_coefficient(law.tangential_damping_ratio, nf.damping),
            law.friction,
            nf.magnitude,
            n,
            vt,
            dt,
        );
        force += t.force;
        damping += t.damping_part;
        diss.stiffness = t.stiffness_loss;
        if t.sliding {
            diss.slip = -0.5 * (old_spring.dot(v_old) + t.force.dot(v)) * dt
                - (t.energy - t.rescaled_energy);
        } else {
            diss.stiffness -= 0.5 * (old_spring.dot(v_old) - t.rescaled.dot(v)) * dt;
        }
        tangential_energy = t.energy;
        h.sliding = t.sliding;
    }
    diss.dashpot = damping::dashpot_work(h.damping, v_old, damping, v, dt);
    h.damping = damping;
    h.overlap = delta;
    PairOutcome {
        force,
        dissipation: diss,
        normal_energy: nf.energy,
        tangential_energy,
    }
}

/// Books the step on which a contact opens (`δ ≤ 0` with a live history) and
/// resets the history. `v_old` is the relative contact velocity through the
/// previous step's branch vectors.
#[inline(never)]
pub fn open<V: Vect, M: ContactModel>(
    law: &ContactLaw,
    v_old: V,
    h: &mut History<V>,
    spring: &mut Spring<V>,
) -> Dissipation {
    let mut d = Dissipation {
        dashpot: damping::opening_work(h.damping, v_old, law.dt),
        ..Dissipation::default()
    };
    if M::FRICTION {
        d.stiffness = spring.force.norm2() * spring.inv_radius * (0.5 / law.kt_factor);
        *spring = Spring::default();
    }
    *h = History::default();
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::V3;

    #[test]
    fn frictionless_evaluation_has_no_tangential_force() {
        let law = crate::material::Material::default().contact_law(0.2);
        let mut h = History::default();
        let n = V3::new(1.0, 0.0, 0.0);
        let v = V3::new(-0.01, 0.02, 0.0);
        let mut s = Spring::default();
        let pc = PairConst::new::<HertzTsujiMindlin>(&law, 0.5, 0.5, 1.0, 1.0);
        let o = evaluate::<V3, HertzTsuji>(&law, n, 1e-3, pc, v, v, &mut h, &mut s);
        assert_eq!(o.force.y, 0.0);
        assert!(o.force.x > 0.0);
        let o = evaluate::<V3, HertzTsujiMindlin>(
            &law,
            n,
            1e-3,
            pc,
            v,
            v,
            &mut History::default(),
            &mut s,
        );
        assert!(o.force.y < 0.0, "friction opposes the tangential motion");
    }
}
