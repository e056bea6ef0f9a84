//! Velocity Verlet with rotation (simulator/README.md, Integration): the half-kicks and the drift.
//!
//! One step of the free grains is
//! 1. half-kick `v += F(t) Δt/2m`, `ω += T(t) Δt/2I`, then drift
//!    `x += v Δt` ([`drift`]; the plates move rigidly at their imposed
//!    velocities);
//! 2. new forces `F(t+Δt)`, `T(t+Δt)` (the caller's, with the half-step
//!    velocities `v(t + Δt/2)` in the velocity-dependent forces, as LAMMPS);
//! 3. half-kick with the new forces ([`kick`], called from the force gather).
//!
//! The kernels are `#[inline(always)]` so that the fused passes of
//! [`crate::system`] compile to the same floating-point operations as when
//! they were written inline.

use crate::math::{Dim, Vect};
use crate::setup::Kind;
use crate::team::Team;

/// Half-kick (or any kick of duration `h`): `v += f (inv_m h)`. The same
/// kernel kicks angular velocities with torques and inverse moments of inertia.
#[inline(always)]
pub fn kick<V: Vect>(v: &mut V, f: V, inv_m: f64, h: f64) {
    *v += f * (inv_m * h);
}

/// Drift: `x += v Δt`.
#[inline(always)]
pub fn drift_position<V: Vect>(x: &mut V, v: V, dt: f64) {
    *x += v * dt;
}

/// Read-only inputs of the first half of a step.
pub struct DriftInputs<'a, D: Dim> {
    /// Forces `F(t)`.
    pub force: &'a [D::Vector],
    /// Torques `T(t)` (empty or unused when there is no friction).
    pub torque: &'a [D::AngVector],
    /// Grain kinds (free grains are kicked, plate grains move rigidly).
    pub kind: &'a [Kind],
    /// Inverse masses.
    pub inv_mass: &'a [f64],
    /// Inverse moments of inertia.
    pub inv_inertia: &'a [f64],
    /// Positions at the last neighbour-list build.
    pub pos_at_build: &'a [D::Vector],
    /// Velocity of the bottom plate's grains.
    pub bottom_velocity: D::Vector,
    /// Velocity of the top plate's grains.
    pub top_velocity: D::Vector,
    /// Time step `Δt`.
    pub dt: f64,
}

/// Half-kick and drift of the free grains, rigid motion of the plate grains,
/// over chunks of `CHUNK` grains (each thread of `team` its own range of
/// chunks, [`Team::bounds`], whose grains are whole chunks); writes each
/// chunk's largest squared displacement since the last list build into
/// `max_disp2` (one entry per chunk). `FRICTION = false` leaves `omega` alone.
pub fn drift<D: Dim, const FRICTION: bool, const CHUNK: usize>(
    inp: &DriftInputs<'_, D>,
    pos: &mut [D::Vector],
    vel: &mut [D::Vector],
    omega: &mut [D::AngVector],
    max_disp2: &mut [f64],
    team: &Team,
) {
    let dt = inp.dt;
    let h = 0.5 * dt;
    let (force, torque, kind, inv_mass, inv_inertia, pab) = (
        inp.force,
        inp.torque,
        inp.kind,
        inp.inv_mass,
        inp.inv_inertia,
        inp.pos_at_build,
    );
    let (vb, vt) = (inp.bottom_velocity, inp.top_velocity);
    type Slices<'a, D> = (
        (
            (&'a mut [<D as Dim>::Vector], &'a mut [<D as Dim>::Vector]),
            &'a mut [<D as Dim>::AngVector],
        ),
        &'a mut f64,
    );
    let body = |(c, (((p, v), w), d)): (usize, Slices<'_, D>)| {
        let base = c * CHUNK;
        let mut m = 0.0f64;
        for k in 0..p.len() {
            let i = base + k;
            match kind[i] {
                Kind::Free => {
                    kick(&mut v[k], force[i], inv_mass[i], h);
                    if FRICTION {
                        kick(&mut w[k], torque[i], inv_inertia[i], h);
                    }
                }
                Kind::BottomPlate => v[k] = vb,
                Kind::TopPlate => v[k] = vt,
            }
            drift_position(&mut p[k], v[k], dt);
            m = m.max((p[k] - pab[i]).norm2());
        }
        *d = m;
    };
    let shares = team
        .split(pos, 1)
        .zip(team.split(vel, 1))
        .zip(team.split(omega, 1))
        .zip(team.split_at(max_disp2, |g| g.div_ceil(CHUNK)))
        .into_shares();
    let bounds = team.bounds();
    team.run(|t| {
        let Some((((pos, vel), omega), max_disp2)) = shares.take(t) else {
            return;
        };
        let c0 = bounds[t] / CHUNK;
        pos.chunks_mut(CHUNK)
            .zip(vel.chunks_mut(CHUNK))
            .zip(omega.chunks_mut(CHUNK))
            .zip(max_disp2.iter_mut())
            .enumerate()
            .for_each(|(c, slices)| body((c0 + c, slices)));
    });
}
