//! A sphere (and a disk) launched sliding without spin on a flat frictional
//! floor reaches pure rolling at 5/7 (sphere) or 2/3 (disk) of its initial
//! speed (validation item 3; rigid-body mechanics: `v = v0/(1 + I/(m r²))`).
//!
//! The contact point sits at the middle of the overlap, so the lever arm is
//! `r' = r − δ/2` and the exact soft-contact prediction is
//! `v = v0/(1 + I/(m r'²))`; the test checks both (the rigid value within 1 %,
//! the soft one within 0.1 %), with `δ/r` about 0.4 %.

use grainflow_sim::material::Material;
use grainflow_sim::math::{Dim, Vect, D2, D3};
use grainflow_sim::setup::{Drive, GrainInit, Kind, Setup, Wall};
use grainflow_sim::system::System;

/// Final x speed over initial speed, the final slip velocity at the contact
/// point over v0, and the soft-contact prediction of the speed ratio.
fn roll<D: Dim>() -> (f64, f64, f64) {
    let (g, v0, r) = (1e-4, 1e-3, 0.5);
    let m = Material::default();
    let mass = m.density * D::grain_volume(r);
    // Start at the static overlap under the grain's weight (wall: R* = r, m* = m).
    let delta = (mass * g / (4.0 / 3.0 * m.effective_youngs_modulus * r.sqrt())).powf(2.0 / 3.0);
    let mut pos = D::Vector::default();
    pos.set(0, 5.0);
    pos.set(1, r - delta);
    if D::DIM == 3 {
        pos.set(2, 2.5);
    }
    let mut lengths = D::Vector::from_slice(&[20.0, 5.0, 5.0]);
    lengths.set(1, 5.0);
    let mut drive = Drive::<D>::default();
    drive.gravity.set(1, -g);
    let setup = Setup {
        material: m,
        dt: 0.01,
        box_lengths: lengths,
        periodic: [true, false, true],
        walls: vec![Wall {
            axis: 1,
            min_side: true,
        }],
        grains: vec![GrainInit {
            id: 0,
            kind: Kind::Free,
            diameter: 2.0 * r,
            position: pos,
            velocity: D::unit(0) * v0,
            angular_velocity: D::AngVector::default(),
        }],
        drive,
        skin: 0.15,
    };
    let mut s = System::new(&setup, 1).unwrap();
    // Sliding lasts (2/7) v0/(mu g) = 19 (sphere), (1/3) v0/(mu g) = 22 (disk).
    // Rolling then carries a lightly damped tangential "rocking" of the
    // Mindlin spring (period about 15): average over t = 100 to 300.
    let (mut vsum, mut slipsum, mut armsum, mut n) = (0.0, 0.0, 0.0, 0.0);
    for step in 0..30_000 {
        s.step().unwrap();
        if step >= 10_000 {
            // Contact-point velocity: v + ω × ℓ with ℓ = −(r − δ/2) ŷ.
            let overlap = r - s.pos[0].get(1);
            let arm = r - 0.5 * overlap;
            vsum += s.vel[0].get(0);
            slipsum += (s.vel[0] + D::ang_cross(s.omega[0], D::unit(1) * (-arm))).get(0);
            armsum += arm;
            n += 1.0;
        }
    }
    let (vx, slip, arm) = (vsum / n, slipsum / n, armsum / n);
    let soft = 1.0 / (1.0 + D::INERTIA_FACTOR * r * r / (arm * arm));
    (vx / v0, slip / v0, soft)
}

fn check(name: &str, ratio: f64, slip: f64, soft: f64, rigid: f64) {
    println!("{name}: v_final/v0 = {ratio:.5} (rigid {rigid:.5}, soft contact {soft:.5}), slip/v0 {slip:.2e}");
    assert!(
        (ratio / rigid - 1.0).abs() < 0.01,
        "{name}: {ratio} vs rigid {rigid}"
    );
    assert!(
        (ratio / soft - 1.0).abs() < 1e-3,
        "{name}: {ratio} vs soft contact {soft}"
    );
    assert!(slip.abs() < 1e-3, "{name} still slipping: {slip}");
}

#[test]
fn sliding_sphere_reaches_rolling_at_five_sevenths() {
    let (ratio, slip, soft) = roll::<D3>();
    check("sphere", ratio, slip, soft, 5.0 / 7.0);
}

#[test]
fn sliding_disk_reaches_rolling_at_two_thirds() {
    let (ratio, slip, soft) = roll::<D2>();
    check("disk", ratio, slip, soft, 2.0 / 3.0);
}
