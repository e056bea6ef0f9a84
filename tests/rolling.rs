//! A sphere (and a disk) launched sliding without spin on a flat frictional
//! floor reaches pure rolling at 5/7 (sphere) or 2/3 (disk) of its initial
//! speed (validation item 3; rigid-body mechanics: `v = v0/(1 + m r²/I)`).

use grainflow_sim::material::Material;
use grainflow_sim::math::{Dim, Vect, D2, D3};
use grainflow_sim::setup::{Drive, GrainInit, Kind, Setup, Wall};
use grainflow_sim::system::System;

/// Final x speed over initial speed, and the final slip velocity at the contact point.
fn roll<D: Dim>() -> (f64, f64) {
    let (g, v0, r) = (1e-3, 1e-2, 0.5);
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
    // Sliding lasts (2/7) v0/(mu g) = 19 (sphere), (1/3) v0/(mu g) = 22 (disk); run to t = 150.
    for _ in 0..15_000 {
        s.step().unwrap();
    }
    let vx = s.vel[0].get(0);
    // Contact-point velocity: v + ω × (−r ŷ).
    let slip = (s.vel[0] + D::ang_cross(s.omega[0], D::unit(1) * (-r))).get(0);
    (vx / v0, slip)
}

#[test]
fn sliding_sphere_reaches_rolling_at_five_sevenths() {
    let (ratio, slip) = roll::<D3>();
    println!(
        "sphere: v_final/v0 = {ratio:.5} (5/7 = {:.5}), slip velocity {slip:.2e}",
        5.0 / 7.0
    );
    assert!((ratio / (5.0 / 7.0) - 1.0).abs() < 0.01);
    assert!(slip.abs() < 1e-3 * 1e-2, "still slipping: {slip}");
}

#[test]
fn sliding_disk_reaches_rolling_at_two_thirds() {
    let (ratio, slip) = roll::<D2>();
    println!(
        "disk: v_final/v0 = {ratio:.5} (2/3 = {:.5}), slip velocity {slip:.2e}",
        2.0 / 3.0
    );
    assert!((ratio / (2.0 / 3.0) - 1.0).abs() < 0.01);
    assert!(slip.abs() < 1e-3 * 1e-2, "still slipping: {slip}");
}
