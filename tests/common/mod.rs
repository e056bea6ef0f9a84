//! Helpers shared by the validation tests: small explicit setups.
#![allow(dead_code)]

pub mod procs;
pub mod recordings;

use grainflow_sim::material::{DampingConvention, Material};
use grainflow_sim::math::{Dim, Vect};
use grainflow_sim::setup::{Drive, GrainInit, Kind, Setup, Wall};

/// A free grain.
pub fn grain<D: Dim>(id: u32, d: f64, pos: &[f64], vel: &[f64]) -> GrainInit<D> {
    GrainInit {
        id,
        kind: Kind::Free,
        diameter: d,
        position: D::Vector::from_slice(pos),
        velocity: D::Vector::from_slice(vel),
        angular_velocity: D::AngVector::default(),
    }
}

/// A setup in a non-periodic box of side `l` (grains placed by the caller).
pub fn open_box<D: Dim>(
    l: f64,
    dt: f64,
    damping: DampingConvention,
    e: f64,
    grains: Vec<GrainInit<D>>,
) -> Setup<D> {
    Setup {
        material: Material {
            damping,
            restitution: e,
            ..Material::default()
        },
        dt,
        box_lengths: D::Vector::from_slice(&[l, l, l]),
        periodic: [false; 3],
        walls: Vec::<Wall>::new(),
        grains,
        drive: Drive::default(),
        skin: 0.15,
    }
}
