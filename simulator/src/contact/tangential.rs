//! Mindlin tangential force with history, unloading rescale and the Coulomb cap
//! on the total tangential force (SPEC §2, steps 1–5).

use crate::math::Vect;

/// Result of the tangential update of one contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TangentialForce<V> {
    /// Applied tangential force on i.
    pub force: V,
    /// New elastic spring force `F_te`.
    pub elastic: V,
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

/// One Mindlin step. `fte_old` is the previous spring force (zero for a new
/// contact), `delta_old` the previous overlap, `kt_old` its stiffness, `n` the
/// current normal, `vt` the tangential relative velocity (half step),
/// `fn_mag` the applied normal force magnitude.
#[inline(always)]
pub fn mindlin<V: Vect>(
    fte_old: V,
    delta_old: f64,
    kt_old: f64,
    delta: f64,
    kt: f64,
    gt: f64,
    mu: f64,
    fn_mag: f64,
    n: V,
    vt: V,
    dt: f64,
) -> TangentialForce<V> {
    // 1. rotate onto the current tangent plane, keeping the magnitude.
    let mag2 = fte_old.norm2();
    let mut rescaled = V::default();
    let mut stiffness_loss = 0.0;
    if mag2 > 0.0 {
        let p = fte_old - n * fte_old.dot(n);
        let pm2 = p.norm2();
        if pm2 > 0.0 {
            // 2. unloading rescale B = min(1, √(δ/δ_old)).
            let b = if delta < delta_old { (delta / delta_old).sqrt() } else { 1.0 };
            rescaled = p * (b * (mag2 / pm2).sqrt());
        }
        stiffness_loss = (mag2 / (2.0 * kt_old) - rescaled.norm2() / (2.0 * kt)).max(0.0);
    }
    let rescaled_energy = rescaled.norm2() / (2.0 * kt);
    // 3.–4. incremental update and dashpot.
    let trial_elastic = rescaled - vt * (kt * dt);
    let damping = vt * (-gt);
    let trial = trial_elastic + damping;
    // 5. Coulomb on the total tangential force.
    let cap = mu * fn_mag;
    let t2 = trial.norm2();
    if t2 <= cap * cap {
        TangentialForce {
            force: trial,
            elastic: trial_elastic,
            damping_part: damping,
            rescaled,
            sliding: false,
            stiffness_loss,
            energy: trial_elastic.norm2() / (2.0 * kt),
            rescaled_energy,
        }
    } else {
        let force = if t2 > 0.0 { trial * (cap / t2.sqrt()) } else { V::default() };
        TangentialForce {
            force,
            elastic: force,
            damping_part: V::default(),
            rescaled,
            sliding: true,
            stiffness_loss,
            energy: force.norm2() / (2.0 * kt),
            rescaled_energy,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::V3;

    #[test]
    fn coulomb_caps_the_total_force() {
        let n = V3 { x: 1.0, y: 0.0, z: 0.0 };
        let vt = V3 { x: 0.0, y: 1.0, z: 0.0 };
        let t = mindlin(V3::default(), 0.0, 1.0, 1e-3, 0.05, 0.1, 0.15, 1e-3, n, vt, 0.2);
        assert!(t.sliding);
        assert!((t.force.norm() - 0.15e-3).abs() < 1e-18);
        assert_eq!(t.elastic, t.force);
    }

    #[test]
    fn rotation_keeps_the_magnitude_and_unloading_scales_it() {
        let n = V3 { x: 0.0, y: 0.0, z: 1.0 };
        let old = V3 { x: 1e-4, y: 0.0, z: 1e-4 };
        let t = mindlin(old, 1e-3, 0.1, 0.25e-3, 0.05, 0.0, 10.0, 1.0, n, V3::default(), 0.2);
        assert!(t.rescaled.z.abs() < 1e-20);
        assert!((t.rescaled.norm() - 0.5 * old.norm()).abs() < 1e-18);
        assert!(t.stiffness_loss >= 0.0);
    }
}
