//! The touching-pair kernel on a batch of [`LANES`](crate::math::lanes::LANES) contacts at once: the
//! contact velocity through the current and the previous branch vectors,
//! the composed law ([`super::evaluate`]'s normal, damping and tangential
//! sub-models in their lane forms), the torques and the dissipation
//! booking, for pairs already known to overlap.
//!
//! Every branch of the scalar path (a new or a continuing contact, the
//! rotation's series or exact form, stuck or sliding, the clamp) is a select
//! of both results, so a lane computes bit for bit what the scalar path
//! ([`pair`], the reference) computes for the same contact; the tests below
//! check it on random and on edge-case contacts. The pair pass gathers the
//! batch from the neighbour list, calls [`evaluate`] and scatters the
//! results in a fixed order (`crate::system`).

use super::{ContactLaw, ContactModel, DampingModel, NormalModel, TangentialModel};
use super::{Dissipation, History, PairConst, Spring};
use crate::math::lanes::{Lane, LaneMask, LaneVect};
use crate::math::Dim;

pub use super::tangential::SpringLanes;

/// Inputs of a batch (lane `l` is one contact with `δ > 0`).
#[derive(Clone, Copy, Debug)]
pub struct Input<D: Dim, L: Lane> {
    /// Separation `x_i − x_j` at the minimum image.
    pub dx: D::LaneVector<L>,
    /// Distance `|dx|` (less than `r_i + r_j`).
    pub d: L,
    /// Radii.
    pub ri: L,
    /// Radii.
    pub rj: L,
    /// Half-step velocities.
    pub vi: D::LaneVector<L>,
    /// Half-step velocities.
    pub vj: D::LaneVector<L>,
    /// Angular velocities.
    pub wi: D::LaneAng<L>,
    /// Angular velocities.
    pub wj: D::LaneAng<L>,
    /// `R*` ([`PairConst`]).
    pub rstar: L,
    /// Damping prefactor ([`PairConst`]).
    pub damping_prefactor: L,
    /// Last step's overlap (0: a new contact).
    pub old_overlap: L,
    /// Last step's applied damping force.
    pub old_damping: D::LaneVector<L>,
    /// Last step's spring.
    pub spring: SpringLanes<D::LaneVector<L>>,
}

/// Results of a batch.
#[derive(Clone, Copy, Debug)]
pub struct Output<D: Dim, L: Lane> {
    /// Total force on i.
    pub force: D::LaneVector<L>,
    /// Torque on i.
    pub torque_i: D::LaneAng<L>,
    /// Torque on j.
    pub torque_j: D::LaneAng<L>,
    /// Dashpot work.
    pub dashpot: L,
    /// Slip work.
    pub slip: L,
    /// Stiffness-change loss.
    pub stiffness: L,
    /// Stored normal energy.
    pub normal_energy: L,
    /// Stored tangential energy.
    pub tangential_energy: L,
    /// New overlap.
    pub overlap: L,
    /// New applied damping force.
    pub damping: D::LaneVector<L>,
    /// Lanes that slid.
    pub sliding: L::Mask,
    /// New spring.
    pub spring: SpringLanes<D::LaneVector<L>>,
}

/// One touching pair through the scalar path: what the pair pass computes
/// for a contact with `δ = r_i + r_j − d > 0` (the reference of
/// [`evaluate`]). Returns the outcome and the torques on i and j.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn pair<D: Dim, M: ContactModel>(
    law: &ContactLaw,
    dx: D::Vector,
    d: f64,
    (ri, rj): (f64, f64),
    (vi, vj): (D::Vector, D::Vector),
    (wi, wj): (D::AngVector, D::AngVector),
    pc: PairConst,
    h: &mut History<D::Vector>,
    spring: &mut Spring<D::Vector>,
) -> (super::PairOutcome<D::Vector>, D::AngVector, D::AngVector) {
    let rs = ri + rj;
    let n = dx * (1.0 / d);
    let delta = rs - d;
    let vtr = vi - vj;
    let mut v = vtr;
    // Branch vectors ℓ_i = −b_i n, ℓ_j = b_j n.
    let bi = ri - 0.5 * delta;
    let bj = rj - 0.5 * delta;
    if M::FRICTION {
        v -= D::ang_cross(wi * bi + wj * bj, n);
    }
    let v_old = if M::FRICTION && h.overlap > 0.0 {
        through_old::<D>(law.dt, dx, rs, (ri, rj), vtr, (wi, wj), h.overlap)
    } else {
        v
    };
    let o = super::evaluate::<D::Vector, M>(law, n, delta, pc, v, v_old, h, spring);
    let (mut ti, mut tj) = (D::AngVector::default(), D::AngVector::default());
    if M::FRICTION {
        // ℓ_i × F = −b_i (n × F); −ℓ_j × F = −b_j (n × F).
        let nf = D::moment(n, o.force);
        ti = -(nf * bi);
        tj = -(nf * bj);
    }
    (o, ti, tj)
}

/// Contact velocity through the previous step's branch vectors (for the
/// Verlet-consistent booking of the old forces): the old separation is
/// exactly `dx − (v_i − v_j) Δt` and its length `r_i + r_j − δ_old`.
#[inline(always)]
pub fn through_old<D: Dim>(
    dt: f64,
    dx: D::Vector,
    rs: f64,
    (ri, rj): (f64, f64),
    vtr: D::Vector,
    (wi, wj): (D::AngVector, D::AngVector),
    old_overlap: f64,
) -> D::Vector {
    let dxo = dx - vtr * dt;
    let inv_d_old = 1.0 / (rs - old_overlap);
    let half = 0.5 * old_overlap;
    // ω_i × ℓ_i − ω_j × ℓ_j with ℓ_i = −c_i x, ℓ_j = c_j x is
    // −(c_i ω_i + c_j ω_j) × x: one cross product.
    let w = wi * ((ri - half) * inv_d_old) + wj * ((rj - half) * inv_d_old);
    vtr - D::ang_cross(w, dxo)
}

/// [`pair`] on a batch, lane by lane bit for bit.
#[inline(always)]
pub fn evaluate<D: Dim, M: ContactModel, L: Lane>(
    law: &ContactLaw,
    b: &Input<D, L>,
) -> Output<D, L> {
    let zero = L::splat(0.0);
    let half = L::splat(0.5);
    let dt = L::splat(law.dt);
    let rs = b.ri + b.rj;
    let n = b.dx * (L::splat(1.0) / b.d);
    let delta = rs - b.d;
    let vtr = b.vi - b.vj;
    let bi = b.ri - half * delta;
    let bj = b.rj - half * delta;
    let mut v = vtr;
    let mut v_old = vtr;
    if M::FRICTION {
        v = v - D::lane_ang_cross(b.wi * bi + b.wj * bj, n);
        // Through the previous branch vectors, for continuing contacts.
        let dxo = b.dx - vtr * dt;
        let inv_d_old = L::splat(1.0) / (rs - b.old_overlap);
        let h = half * b.old_overlap;
        let w = b.wi * ((b.ri - h) * inv_d_old) + b.wj * ((b.rj - h) * inv_d_old);
        let through = vtr - D::lane_ang_cross(w, dxo);
        v_old = D::LaneVector::<L>::select(b.old_overlap.gt(zero), through, v);
    }
    // super::evaluate
    let vn = v.dot(n);
    let [a, elastic, normal_energy] = M::Normal::elastic_lanes(law.e_star, delta, b.rstar);
    let gn = M::Damping::normal_coefficient_lanes(b.damping_prefactor, a);
    let magnitude = (elastic - gn * vn).max(zero);
    let mut force = n * magnitude;
    let mut damping = n * (magnitude - elastic);
    let (mut slip, mut stiffness, mut tangential_energy) = (zero, zero, zero);
    let mut sliding = L::Mask::none();
    let mut spring = b.spring;
    let (mut torque_i, mut torque_j) = (D::LaneAng::<L>::zero(), D::LaneAng::<L>::zero());
    if M::FRICTION {
        let vt = v - n * vn;
        let old_spring = b.spring.force;
        let t = M::Tangential::force_lanes(
            b.spring,
            a,
            L::splat(1.0) / a,
            law.kt_factor,
            M::Damping::tangential_coefficient_lanes(law.tangential_damping_ratio, gn),
            law.friction,
            magnitude,
            n,
            vt,
            law.dt,
        );
        force = force + t.force;
        damping = damping + t.damping_part;
        let old_work = old_spring.dot(v_old);
        let slid = -half * (old_work + t.force.dot(v)) * dt - (t.energy - t.rescaled_energy);
        let stuck = t.stiffness_loss - half * (old_work - t.rescaled.dot(v)) * dt;
        slip = L::select(t.sliding, slid, zero);
        stiffness = L::select(t.sliding, t.stiffness_loss, stuck);
        tangential_energy = t.energy;
        sliding = t.sliding;
        spring = t.spring;
        let nf = D::lane_moment(n, force);
        torque_i = -(nf * bi);
        torque_j = -(nf * bj);
    }
    let dashpot = -half * (b.old_damping.dot(v_old) + damping.dot(v)) * dt;
    Output {
        force,
        torque_i,
        torque_j,
        dashpot,
        slip,
        stiffness,
        normal_energy,
        tangential_energy,
        overlap: delta,
        damping,
        sliding,
        spring,
    }
}

impl<D: Dim, L: Lane> Output<D, L> {
    /// The dissipation of lane `l`.
    #[inline(always)]
    pub fn dissipation(&self, l: usize) -> Dissipation {
        Dissipation {
            dashpot: self.dashpot.lane(l),
            slip: self.slip.lane(l),
            stiffness: self.stiffness.lane(l),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::{HertzTsuji, HertzTsujiMindlin};
    use crate::math::lanes::{F, LANES};
    use crate::math::{Vect, D2, D3};
    use rand_core::RngCore;

    /// Uniform in `[lo, hi)`.
    struct Uniform(rand_xoshiro::SplitMix64);
    impl Uniform {
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * ((self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
        }
        fn below(&mut self, n: u64) -> u64 {
            self.0.next_u64() % n
        }
    }

    /// Random contacts of every kind the scalar path distinguishes: new and
    /// continuing, stuck and sliding, unloading and loading, springs
    /// along the normal (the rotation's exact and zero branches), tiny
    /// tilts (its series), zero springs, and clamped normal forces.
    fn check<D: Dim, M: ContactModel, L: Lane>(seed: u64) {
        let law = crate::material::Material::default().contact_law(0.2);
        let mut rng = Uniform(crate::packing::seeded(seed));
        let vec = |rng: &mut Uniform, s: f64| {
            let mut v = D::Vector::default();
            for k in 0..D::DIM {
                v.set(k, s * rng.range(-1.0, 1.0));
            }
            v
        };
        // Cases met: sliding, stuck, new, clamped, series, exact, along n.
        let mut met = [0usize; 7];
        for _round in 0..400 {
            let mut inp = Input::<D, L> {
                dx: D::LaneVector::zero(),
                d: L::splat(0.0),
                ri: L::splat(0.0),
                rj: L::splat(0.0),
                vi: D::LaneVector::zero(),
                vj: D::LaneVector::zero(),
                wi: D::LaneAng::zero(),
                wj: D::LaneAng::zero(),
                rstar: L::splat(0.0),
                damping_prefactor: L::splat(0.0),
                old_overlap: L::splat(0.0),
                old_damping: D::LaneVector::zero(),
                spring: SpringLanes {
                    force: D::LaneVector::zero(),
                    inv_radius: L::splat(0.0),
                },
            };
            let mut scalar = Vec::new();
            for l in 0..LANES {
                let ri = rng.range(0.4, 0.6);
                let rj = rng.range(0.4, 0.6);
                let delta = 10f64.powf(rng.range(-6.0, -2.0));
                let mut dx = vec(&mut rng, 1.0);
                while dx.norm2() < 1e-6 {
                    dx = vec(&mut rng, 1.0);
                }
                let d = ri + rj - delta;
                let dx = dx * (d / dx.norm());
                let d = dx.norm();
                let vs = 10f64.powf(rng.range(-5.0, -1.0));
                let vi = vec(&mut rng, vs);
                let vj = vec(&mut rng, vs);
                let mut wi = D::AngVector::default();
                let mut wj = D::AngVector::default();
                for k in 0..D::AngVector::LEN {
                    wi.set(k, vs * rng.range(-1.0, 1.0));
                    wj.set(k, vs * rng.range(-1.0, 1.0));
                }
                let pc = PairConst::new::<M>(&law, ri, rj, 1.0, rng.range(0.0, 1.5));
                let continuing = rng.range(0.0, 1.0) < 0.8;
                let old_overlap = if continuing {
                    delta * rng.range(0.5, 1.5)
                } else {
                    0.0
                };
                let n = dx * (1.0 / d);
                let fscale = 10f64.powf(rng.range(-9.0, -3.0));
                let spring_force = match rng.below(5) {
                    0 => D::Vector::default(),
                    1 => n * fscale,
                    2 => {
                        let t = vec(&mut rng, fscale);
                        t - n * t.dot(n) + n * (fscale * 1e-3)
                    }
                    3 => n * fscale + vec(&mut rng, fscale * 1e-4),
                    _ => vec(&mut rng, fscale),
                };
                let a_old = (pc.rstar * old_overlap.max(1e-7)).sqrt();
                let h = History {
                    damping: vec(&mut rng, fscale),
                    overlap: old_overlap,
                    sliding: false,
                };
                let s = Spring {
                    force: if continuing {
                        spring_force
                    } else {
                        D::Vector::default()
                    },
                    inv_radius: if continuing { 1.0 / a_old } else { 0.0 },
                };
                inp.dx.set_lane(l, dx);
                inp.d.set_lane(l, d);
                inp.ri.set_lane(l, ri);
                inp.rj.set_lane(l, rj);
                inp.vi.set_lane(l, vi);
                inp.vj.set_lane(l, vj);
                inp.wi.set_lane(l, wi);
                inp.wj.set_lane(l, wj);
                inp.rstar.set_lane(l, pc.rstar);
                inp.damping_prefactor.set_lane(l, pc.damping_prefactor);
                inp.old_overlap.set_lane(l, h.overlap);
                inp.old_damping.set_lane(l, h.damping);
                inp.spring.force.set_lane(l, s.force);
                inp.spring.inv_radius.set_lane(l, s.inv_radius);
                if continuing && s.force.norm2() > 0.0 {
                    let fnrm = s.force.dot(n);
                    let x = fnrm * fnrm / s.force.norm2();
                    met[4 + usize::from(x >= 1e-4) + usize::from(x >= 1.0 - 1e-12)] += 1;
                }
                met[2] += usize::from(!continuing);
                let (mut h2, mut s2) = (h, s);
                let r = pair::<D, M>(
                    &law,
                    dx,
                    d,
                    (ri, rj),
                    (vi, vj),
                    (wi, wj),
                    pc,
                    &mut h2,
                    &mut s2,
                );
                met[3] += usize::from(r.0.normal_energy > 0.0 && (r.0.force.dot(n) <= 0.0));
                if M::FRICTION {
                    met[usize::from(!h2.sliding)] += 1;
                }
                scalar.push((r, h2, s2));
            }
            let out = evaluate::<D, M, L>(&law, &inp);
            for (l, ((o, ti, tj), h, s)) in scalar.into_iter().enumerate() {
                let bits = |v: D::Vector| v.to_array3().map(f64::to_bits);
                let abits = |v: D::AngVector| v.to_array3().map(f64::to_bits);
                assert_eq!(bits(out.force.lane(l)), bits(o.force), "force, lane {l}");
                assert_eq!(abits(out.torque_i.lane(l)), abits(ti), "torque i");
                assert_eq!(abits(out.torque_j.lane(l)), abits(tj), "torque j");
                let dd = out.dissipation(l);
                assert_eq!(dd.dashpot.to_bits(), o.dissipation.dashpot.to_bits());
                assert_eq!(dd.slip.to_bits(), o.dissipation.slip.to_bits());
                assert_eq!(dd.stiffness.to_bits(), o.dissipation.stiffness.to_bits());
                assert_eq!(
                    out.normal_energy.lane(l).to_bits(),
                    o.normal_energy.to_bits()
                );
                assert_eq!(
                    out.tangential_energy.lane(l).to_bits(),
                    o.tangential_energy.to_bits()
                );
                assert_eq!(out.overlap.lane(l).to_bits(), h.overlap.to_bits());
                assert_eq!(bits(out.damping.lane(l)), bits(h.damping));
                if M::FRICTION {
                    assert_eq!(out.sliding.to_array()[l], h.sliding);
                    assert_eq!(bits(out.spring.force.lane(l)), bits(s.force));
                    assert_eq!(
                        out.spring.inv_radius.lane(l).to_bits(),
                        s.inv_radius.to_bits()
                    );
                }
            }
        }
        let need = if M::FRICTION { 0 } else { 2 };
        assert!(met[need..].iter().all(|&c| c > 0), "cases met {met:?}");
    }

    /// [`check`] in the portable lanes and, where the CPU has AVX-512F, in
    /// the AVX-512 ones.
    fn check_all<D: Dim, M: ContactModel>(seed: u64) {
        check::<D, M, F>(seed);
        #[cfg(target_arch = "x86_64")]
        {
            if !crate::isa::Isa::Avx512.supported() {
                eprintln!("no AVX-512F on this CPU: the AVX-512 lanes are not tested");
                return;
            }
            #[target_feature(enable = "avx512f")]
            fn run<D: Dim, M: ContactModel>(seed: u64) {
                check::<D, M, crate::math::lanes::F512>(seed);
            }
            #[allow(unsafe_code)]
            // SAFETY: the CPU has AVX-512F (checked above).
            unsafe {
                run::<D, M>(seed)
            }
        }
    }

    #[test]
    fn a_batch_is_the_scalar_path_bit_for_bit_3d() {
        check_all::<D3, HertzTsujiMindlin>(1);
        check_all::<D3, HertzTsuji>(2);
    }

    #[test]
    fn a_batch_is_the_scalar_path_bit_for_bit_2d() {
        check_all::<D2, HertzTsujiMindlin>(3);
        check_all::<D2, HertzTsuji>(4);
    }
}
