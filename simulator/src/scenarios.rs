//! Reference scenarios shared by the validation tests and the benchmark
//! (`benches/throughput.rs`, through `grainflow_testkit::sim`).

use crate::material::Material;
use crate::math::{Dim, Vect};
use crate::packing::{seeded, Uniform};
use crate::setup::{Drive, GrainInit, Kind, Setup, Wall};

/// The SI's time-step calibration (simulator/README.md, Integration): `n` grains (200 in the SI),
/// periodic x and z, settling under `g = 1e-7` onto a flat floor at `y = 0`,
/// initially not touching, velocity components uniform with mean 0 and
/// standard deviation 1e-4; default material. Grains start on a loose lattice
/// of spacing 1.25 in a 5 × 5 cross-section (4 × 4 per layer).
pub fn settling<D: Dim>(n: usize, dt: f64, seed: u64) -> Setup<D> {
    let mut rng = seeded(seed);
    let l = 5.0;
    let per_row = 4usize;
    let spacing = l / per_row as f64;
    let per_layer = if D::DIM == 3 {
        per_row * per_row
    } else {
        per_row
    };
    let amp = 1e-4 * 3f64.sqrt();
    let grains = (0..n)
        .map(|i| {
            let layer = i / per_layer;
            let r = i % per_layer;
            let mut x = D::Vector::default();
            x.set(0, (r % per_row) as f64 * spacing + 0.5 * spacing);
            x.set(1, 0.7 + layer as f64 * spacing);
            if D::DIM == 3 {
                x.set(2, (r / per_row) as f64 * spacing + 0.5 * spacing);
            }
            let mut v = D::Vector::default();
            for k in 0..D::DIM {
                v.set(k, amp * (2.0 * rng.uniform() - 1.0));
            }
            GrainInit {
                id: i as u32,
                kind: Kind::Free,
                diameter: 1.0 + 0.15 * (2.0 * rng.uniform() - 1.0),
                position: x,
                velocity: v,
                angular_velocity: D::AngVector::default(),
            }
        })
        .collect();
    let layers = n.div_ceil(per_layer);
    let mut lengths = D::Vector::default();
    for k in 0..D::DIM {
        lengths.set(k, l);
    }
    lengths.set(1, 2.0 + layers as f64 * spacing);
    let mut periodic = [false; 3];
    periodic[0] = true;
    periodic[2] = D::DIM == 3;
    let mut drive = Drive::<D>::default();
    drive.gravity.set(1, -1e-7);
    Setup {
        material: Material::default(),
        dt,
        box_lengths: lengths,
        periodic,
        walls: vec![Wall {
            axis: 1,
            min_side: true,
        }],
        grains,
        drive,
        skin: 0.15,
    }
}
