//! The flat-wall contact (simulator/README.md, Scenes): a static wall of infinite mass and
//! radius at `x_axis = 0` (`min_side`) or `x_axis = L_axis`, against one
//! grain, with the same law and booking as a grain pair (`R* = r`,
//! `m* = m`, branch vector `ℓ = −(r − δ/2) n`).

use super::{ContactLaw, ContactModel, Dissipation, History, PairConst, PairOutcome, Spring};
use crate::math::{Dim, Vect};
use crate::setup::Wall;

/// What one grain–wall pair did over a step.
#[derive(Clone, Copy, Debug)]
pub enum WallContact<D: Dim> {
    /// Not touching, and not touching on the previous step either.
    Apart,
    /// The contact opened on this step: its booking (the history is reset).
    Opened(Dissipation),
    /// In contact.
    Touching {
        /// Force, dissipation and stored energies.
        outcome: PairOutcome<D::Vector>,
        /// Torque on the grain, `ℓ × F` (zero without friction).
        torque: D::AngVector,
    },
}

/// Evaluates the contact of a grain of radius `r` at `x` with velocity `v`
/// and angular velocity `w` (half step) and inverse mass `inv_m` with `wall`
/// in a box of length `box_length` along the wall's axis; `hst` and `spring`
/// are the pair's history (updated in place; `spring` is untouched without
/// friction).
#[inline(always)]
pub fn wall_contact<D: Dim, M: ContactModel>(
    law: &ContactLaw,
    wall: &Wall,
    box_length: f64,
    r: f64,
    x: D::Vector,
    v: D::Vector,
    w: D::AngVector,
    inv_m: f64,
    hst: &mut History<D::Vector>,
    spring: &mut Spring<D::Vector>,
) -> WallContact<D> {
    let x = x.get(wall.axis);
    let (dist, sign) = if wall.min_side {
        (x, 1.0)
    } else {
        (box_length - x, -1.0)
    };
    let nrm = D::unit(wall.axis) * sign;
    let delta = r - dist;
    if delta <= 0.0 {
        if hst.overlap > 0.0 {
            let mut vc = v;
            if M::FRICTION {
                vc += D::ang_cross(w, nrm * (-(r - 0.5 * hst.overlap)));
            }
            return WallContact::Opened(super::open::<D::Vector, M>(law, vc, hst, spring));
        }
        return WallContact::Apart;
    }
    let li = nrm * (-(r - 0.5 * delta));
    let mut vc = v;
    if M::FRICTION {
        vc += D::ang_cross(w, li);
    }
    let mut vc_old = vc;
    if M::FRICTION && hst.overlap > 0.0 {
        vc_old = v + D::ang_cross(w, nrm * (-(r - 0.5 * hst.overlap)));
    }
    let pc = PairConst::new::<M>(law, r, f64::INFINITY, inv_m, 0.0);
    let outcome = super::evaluate::<D::Vector, M>(law, nrm, delta, pc, vc, vc_old, hst, spring);
    let torque = if M::FRICTION {
        D::moment(li, outcome.force)
    } else {
        D::AngVector::default()
    };
    WallContact::Touching { outcome, torque }
}
