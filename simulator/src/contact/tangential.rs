//! The tangential sub-model (simulator/README.md, Contact law, steps 1–5): Mindlin's tangential force
//! with history, unloading rescale and the Coulomb cap on the total
//! tangential force ([`Mindlin`]), or none at all ([`Frictionless`]).
//!
//! With `k_t = 8G* a` and `a = √(R* δ)`, the unloading factor is
//! `B = min(1, √(δ/δ_old)) = min(1, a/a_old)`, so the history keeps `1/a` and
//! every stiffness ratio becomes a product. The rotation onto the tangent
//! plane rescales the projection by `(1 − x)^{−1/2}`, `x = (F·n)²/|F|²`, by its
//! series to `x³` when `x < 1e-4` (truncation below 3e-17) and exactly otherwise.

use crate::math::lanes::{Lane, LaneMask, LaneVect};
use crate::math::Vect;

/// Tangential state of one contact (frictional scenes only).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Spring<V> {
    /// Elastic spring force `F_te`.
    pub force: V,
    /// `1/a` of the last step (0 when there is no contact).
    pub inv_radius: f64,
}

/// Result of the tangential update of one contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TangentialForce<V> {
    /// Applied tangential force on i.
    pub force: V,
    /// Applied tangential damping force (`−γ_t v_t` while stuck, zero while sliding).
    pub damping_part: V,
    /// Spring force after rotation and rescale, `F_res = B F_te`.
    pub rescaled: V,
    /// True when the Coulomb cap is active.
    pub sliding: bool,
    /// Energy lost by the rotation/rescale (stiffness change), `≥ 0`.
    pub stiffness_loss: f64,
    /// Stored tangential energy `|F_te|²/(2 k_t)` after the update.
    pub energy: f64,
    /// Stored energy of the rescaled spring, `|F_res|²/(2 k_t)`.
    pub rescaled_energy: f64,
}

/// A tangential sub-model: the tangential force of a contact and its
/// history.
pub trait TangentialModel: 'static {
    /// The scene-file name (`[contact] tangential = "..."`).
    const NAME: &'static str;
    /// Whether the model exerts a tangential force at all. Without one
    /// (`false`) there is no tangential history, no torque and no rotation:
    /// the system skips all three, and never calls [`TangentialModel::force`].
    const ACTIVE: bool;
    /// One step of the tangential force, updating `spring` in place
    /// (arguments as for [`mindlin`]).
    fn force<V: Vect>(
        spring: &mut Spring<V>,
        a: f64,
        inv_a: f64,
        kt_factor: f64,
        gt: f64,
        mu: f64,
        fn_mag: f64,
        n: V,
        vt: V,
        dt: f64,
    ) -> TangentialForce<V>;
    /// [`TangentialModel::force`] of a batch: `spring` is the old state
    /// of every lane, the result holds the new one; lane by lane bit for bit
    /// the scalar result.
    fn force_lanes<L: Lane, V: LaneVect<L = L>>(
        spring: SpringLanes<V>,
        a: L,
        inv_a: L,
        kt_factor: f64,
        gt: L,
        mu: f64,
        fn_mag: L,
        n: V,
        vt: V,
        dt: f64,
    ) -> TangentialLanes<V>;
}

/// [`Spring`] of a batch of contacts.
#[derive(Clone, Copy, Debug)]
pub struct SpringLanes<V: LaneVect> {
    /// Elastic spring force `F_te`.
    pub force: V,
    /// `1/a` of the last step.
    pub inv_radius: V::L,
}

/// [`TangentialForce`] of a batch, with the new spring state.
#[derive(Clone, Copy, Debug)]
pub struct TangentialLanes<V: LaneVect> {
    /// Applied tangential force on i.
    pub force: V,
    /// Applied tangential damping force.
    pub damping_part: V,
    /// Spring force after rotation and rescale.
    pub rescaled: V,
    /// Lanes that slid.
    pub sliding: <V::L as Lane>::Mask,
    /// Energy lost to the stiffness change.
    pub stiffness_loss: V::L,
    /// Stored spring energy after the step.
    pub energy: V::L,
    /// Spring energy after the rescale.
    pub rescaled_energy: V::L,
    /// The new spring state.
    pub spring: SpringLanes<V>,
}

/// Mindlin's tangential spring with history, the unloading rescale and the
/// Coulomb cap ([`mindlin`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct Mindlin;

impl TangentialModel for Mindlin {
    const NAME: &'static str = "mindlin";
    const ACTIVE: bool = true;
    #[inline(always)]
    fn force<V: Vect>(
        spring: &mut Spring<V>,
        a: f64,
        inv_a: f64,
        kt_factor: f64,
        gt: f64,
        mu: f64,
        fn_mag: f64,
        n: V,
        vt: V,
        dt: f64,
    ) -> TangentialForce<V> {
        mindlin(spring, a, inv_a, kt_factor, gt, mu, fn_mag, n, vt, dt)
    }
    #[inline(always)]
    fn force_lanes<L: Lane, V: LaneVect<L = L>>(
        spring: SpringLanes<V>,
        a: L,
        inv_a: L,
        kt_factor: f64,
        gt: L,
        mu: f64,
        fn_mag: L,
        n: V,
        vt: V,
        dt: f64,
    ) -> TangentialLanes<V> {
        mindlin_lanes(spring, a, inv_a, kt_factor, gt, mu, fn_mag, n, vt, dt)
    }
}

/// No tangential force (frictionless grains): what a scene with
/// `material.friction = 0` runs.
#[derive(Clone, Copy, Debug, Default)]
pub struct Frictionless;

impl TangentialModel for Frictionless {
    const NAME: &'static str = "none";
    const ACTIVE: bool = false;
    #[inline(always)]
    fn force<V: Vect>(
        _spring: &mut Spring<V>,
        _a: f64,
        _inv_a: f64,
        _kt_factor: f64,
        _gt: f64,
        _mu: f64,
        _fn_mag: f64,
        _n: V,
        _vt: V,
        _dt: f64,
    ) -> TangentialForce<V> {
        TangentialForce {
            force: V::default(),
            damping_part: V::default(),
            rescaled: V::default(),
            sliding: false,
            stiffness_loss: 0.0,
            energy: 0.0,
            rescaled_energy: 0.0,
        }
    }
    #[inline(always)]
    fn force_lanes<L: Lane, V: LaneVect<L = L>>(
        spring: SpringLanes<V>,
        _a: L,
        _inv_a: L,
        _kt_factor: f64,
        _gt: L,
        _mu: f64,
        _fn_mag: L,
        _n: V,
        _vt: V,
        _dt: f64,
    ) -> TangentialLanes<V> {
        let zero = L::splat(0.0);
        TangentialLanes {
            force: V::zero(),
            damping_part: V::zero(),
            rescaled: V::zero(),
            sliding: L::Mask::none(),
            stiffness_loss: zero,
            energy: zero,
            rescaled_energy: zero,
            spring,
        }
    }
}

/// One Mindlin step, updating `spring` in place. `a` is the contact radius and
/// `inv_a` its inverse, `kt_factor = 8G*`, `gt = γ_t`, `fn_mag` the applied
/// normal force magnitude, `vt` the tangential relative velocity (half step).
#[inline(always)]
pub fn mindlin<V: Vect>(
    spring: &mut Spring<V>,
    a: f64,
    inv_a: f64,
    kt_factor: f64,
    gt: f64,
    mu: f64,
    fn_mag: f64,
    n: V,
    vt: V,
    dt: f64,
) -> TangentialForce<V> {
    let half_inv_kf = 0.5 / kt_factor;
    let old = spring.force;
    let mag2 = old.norm2();
    let mut rescaled = V::default();
    let mut stiffness_loss = 0.0;
    let mut rescaled_energy = 0.0;
    if mag2 > 0.0 {
        // 1. rotate onto the current tangent plane, keeping the magnitude;
        // 2. unloading rescale B = min(1, a/a_old).
        let fnrm = old.dot(n);
        let x = fnrm * fnrm / mag2;
        let ratio = a * spring.inv_radius;
        let b = if ratio < 1.0 { ratio } else { 1.0 };
        if x < 1e-4 {
            let scale = 1.0 + x * (0.5 + x * (0.375 + x * 0.3125));
            rescaled = (old - n * fnrm) * (b * scale);
        } else if x < 1.0 - 1e-12 {
            rescaled = (old - n * fnrm) * (b / (1.0 - x).sqrt());
        }
        let res2 = if x < 1.0 - 1e-12 { b * b * mag2 } else { 0.0 };
        stiffness_loss = (half_inv_kf * (mag2 * spring.inv_radius - res2 * inv_a)).max(0.0);
        rescaled_energy = half_inv_kf * res2 * inv_a;
    }
    // 3.–4. incremental update and dashpot.
    let kt = kt_factor * a;
    let trial_elastic = rescaled - vt * (kt * dt);
    let damping = vt * (-gt);
    let trial = trial_elastic + damping;
    spring.inv_radius = inv_a;
    // 5. Coulomb on the total tangential force.
    let cap = mu * fn_mag;
    let t2 = trial.norm2();
    if t2 <= cap * cap {
        spring.force = trial_elastic;
        TangentialForce {
            force: trial,
            damping_part: damping,
            rescaled,
            sliding: false,
            stiffness_loss,
            energy: half_inv_kf * trial_elastic.norm2() * inv_a,
            rescaled_energy,
        }
    } else {
        let force = if t2 > 0.0 {
            trial * (cap / t2.sqrt())
        } else {
            V::default()
        };
        spring.force = force;
        TangentialForce {
            force,
            damping_part: V::default(),
            rescaled,
            sliding: true,
            stiffness_loss,
            energy: half_inv_kf * cap * cap * inv_a,
            rescaled_energy,
        }
    }
}

/// [`mindlin`] of a batch: every branch of the scalar code is a
/// [`Lane::select`] of both of its results, so that each lane is bit for bit
/// the scalar result.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn mindlin_lanes<L: Lane, V: LaneVect<L = L>>(
    spring: SpringLanes<V>,
    a: L,
    inv_a: L,
    kt_factor: f64,
    gt: L,
    mu: f64,
    fn_mag: L,
    n: V,
    vt: V,
    dt: f64,
) -> TangentialLanes<V> {
    let zero = L::splat(0.0);
    let one = L::splat(1.0);
    let half_inv_kf = L::splat(0.5 / kt_factor);
    let old = spring.force;
    let mag2 = old.norm2();
    let loaded = mag2.gt(zero);
    let fnrm = old.dot(n);
    let x = fnrm * fnrm / mag2;
    let ratio = a * spring.inv_radius;
    let b = L::select(ratio.lt(one), ratio, one);
    let series = x.lt(L::splat(1e-4));
    let tilted = x.lt(L::splat(1.0 - 1e-12));
    let scale = one + x * (L::splat(0.5) + x * (L::splat(0.375) + x * L::splat(0.3125)));
    let projected = old - n * fnrm;
    let rescaled = V::select(
        loaded.and(series),
        projected * (b * scale),
        V::select(
            loaded.and(tilted),
            projected * (b / (one - x).sqrt()),
            V::zero(),
        ),
    );
    let res2 = L::select(tilted, b * b * mag2, zero);
    let stiffness_loss = L::select(
        loaded,
        (half_inv_kf * (mag2 * spring.inv_radius - res2 * inv_a)).max(zero),
        zero,
    );
    let rescaled_energy = L::select(loaded, half_inv_kf * res2 * inv_a, zero);
    let kt = L::splat(kt_factor) * a;
    let trial_elastic = rescaled - vt * (kt * L::splat(dt));
    let damping = vt * (-gt);
    let trial = trial_elastic + damping;
    let cap = L::splat(mu) * fn_mag;
    let t2 = trial.norm2();
    let stuck = t2.le(cap * cap);
    let capped = V::select(t2.gt(zero), trial * (cap / t2.sqrt()), V::zero());
    let force = V::select(stuck, trial, capped);
    TangentialLanes {
        force,
        damping_part: V::select(stuck, damping, V::zero()),
        rescaled,
        sliding: !stuck,
        stiffness_loss,
        energy: L::select(
            stuck,
            half_inv_kf * trial_elastic.norm2() * inv_a,
            half_inv_kf * cap * cap * inv_a,
        ),
        rescaled_energy,
        spring: SpringLanes {
            force: V::select(stuck, trial_elastic, force),
            inv_radius: inv_a,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::V3;

    #[test]
    fn coulomb_caps_the_total_force() {
        let n = V3::new(1.0, 0.0, 0.0);
        let vt = V3::new(0.0, 1.0, 0.0);
        let mut s = Spring::default();
        let t = mindlin(&mut s, 0.03, 1.0 / 0.03, 1.647, 0.1, 0.15, 1e-3, n, vt, 0.2);
        assert!(t.sliding);
        assert!((t.force.norm() - 0.15e-3).abs() < 1e-18);
        assert_eq!(s.force, t.force);
    }

    #[test]
    fn rotation_keeps_the_magnitude_and_unloading_scales_it() {
        // Old force partly along the new normal, contact radius halved.
        let n = V3::new(0.0, 0.0, 1.0);
        for old in [V3::new(1e-4, 0.0, 1e-4), V3::new(1e-4, 2e-5, 1e-7)] {
            let mut s = Spring {
                force: old,
                inv_radius: 1.0 / 0.02,
            };
            let t = mindlin(
                &mut s,
                0.01,
                100.0,
                1.647,
                0.0,
                10.0,
                1.0,
                n,
                V3::default(),
                0.2,
            );
            assert!(s.force.z.abs() < 1e-20);
            assert!((s.force.norm() / (0.5 * old.norm()) - 1.0).abs() < 1e-14);
            // Stiffness loss: |F|²/(2 kt_old) − |B F|²/(2 kt).
            let want =
                old.norm2() / (2.0 * 1.647 * 0.02) - 0.25 * old.norm2() / (2.0 * 1.647 * 0.01);
            assert!((t.stiffness_loss - want).abs() < 1e-14 * want);
        }
    }
}
