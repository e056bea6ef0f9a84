//! Simulator scenes shared by the tests, the examples and the throughput
//! benchmark: the benchmark's cell parameters, periodic tiling of a packed
//! cell, the dense sheared cell at inertial number about 1e-2, a system's
//! state as a setup, and the SI settling test's ledger drift.

use grainflow_sim::material::Material;
use grainflow_sim::math::{Dim, Vect};
use grainflow_sim::packing::{Cell, CellParams};
use grainflow_sim::setup::{gravity_vector, Drive, GrainInit, Kind, Setup};
use grainflow_sim::system::System;
use std::time::Instant;

/// Tiles a periodic cell `nx × nz` times along x and z (a periodic packing
/// tiles exactly; `nz` is ignored in 2D). Grains are renumbered kind by kind
/// (free, bottom plate, top plate).
pub fn tile<D: Dim>(c: &Cell<D>, nx: usize, nz: usize) -> Cell<D> {
    let mut grains = Vec::new();
    let mut id = 0u32;
    let nz = if D::DIM == 3 { nz } else { 1 };
    for kind in [Kind::Free, Kind::BottomPlate, Kind::TopPlate] {
        for ix in 0..nx {
            for iz in 0..nz {
                for g in c.grains.iter().filter(|g| g.kind == kind) {
                    let mut g = *g;
                    g.position
                        .set(0, g.position.get(0) + ix as f64 * c.box_lengths.get(0));
                    if D::DIM == 3 {
                        g.position
                            .set(2, g.position.get(2) + iz as f64 * c.box_lengths.get(2));
                    }
                    g.id = id;
                    id += 1;
                    grains.push(g);
                }
            }
        }
    }
    let mut l = c.box_lengths;
    l.set(0, l.get(0) * nx as f64);
    if D::DIM == 3 {
        l.set(2, l.get(2) * nz as f64);
    }
    Cell {
        box_lengths: l,
        periodic: c.periodic,
        grains,
    }
}

/// A sheared-cell setup at inertial number about 1e-2 (`P = 1e-5`, `Δt = 0.2`,
/// skin 0.15, no gravity) with grain friction `friction`.
pub fn sheared_setup<D: Dim>(c: &Cell<D>, friction: f64) -> Setup<D> {
    let free = c.grains.iter().filter(|g| g.kind == Kind::Free).count();
    let cross: f64 = (0..D::DIM)
        .filter(|&k| k != 1)
        .map(|k| c.box_lengths.get(k))
        .product();
    let phi = if D::DIM == 3 { 0.6 } else { 0.8 };
    let h = free as f64 * D::grain_volume(0.5) / (phi * cross);
    let p = 1e-5;
    let rho = Material::default().density;
    let u = 1e-2 * h / (rho / p).sqrt();
    Setup {
        material: Material {
            friction,
            ..Material::default()
        },
        dt: 0.2,
        box_lengths: c.box_lengths,
        periodic: c.periodic,
        walls: Vec::new(),
        grains: c.grains.clone(),
        drive: Drive {
            bottom_velocity: u,
            pressure: p,
            servo_damping: 10.0,
            gravity: gravity_vector::<D>(0.0, 0.0),
        },
        skin: 0.15,
    }
}

/// The setup of `sys`'s state now: `base`'s material, time step, box,
/// walls, drive and skin, with every grain where it is and the free grains'
/// velocities and spins (a system sets the plate grains' own from the
/// drive). A setup holds no contact history: a system built from it starts
/// with fresh tangential springs.
pub fn snapshot<D: Dim>(sys: &System<D>, base: &Setup<D>) -> Setup<D> {
    let grains = (0..sys.len())
        .map(|i| GrainInit {
            id: sys.id[i],
            kind: sys.kind[i],
            diameter: 2.0 * sys.radius[i],
            position: sys.pos[i],
            velocity: sys.vel[i],
            angular_velocity: sys.omega[i],
        })
        .collect();
    Setup {
        grains,
        ..base.clone()
    }
}

/// Cell parameters of the benchmark cells (default material, `P = 1e-5`,
/// polydispersity 0.15, plates 1.5 thick, seed 1): `dim`, the cross-section
/// lengths (x, and z in 3D) and `n` free grains.
pub fn cell_params(dim: usize, cross: Vec<f64>, n: usize) -> CellParams {
    let m = Material::default();
    CellParams {
        dim,
        cross_section: cross,
        grains: n,
        polydispersity: 0.15,
        plate_thickness: 1.5,
        seed: 1,
        pressure: 1e-5,
        effective_youngs_modulus: m.effective_youngs_modulus,
        density: m.density,
        friction: m.friction,
    }
}

/// Ledger drift `(E + dissipated − work − E0)/E0` of the SI settling test
/// (200 grains, 3D, seed 7) after simulated time `t_end` at time step `dt`,
/// and the wall time per unit simulated time (1 thread; a figure for the
/// benchmark, never asserted on).
pub fn settling_drift(dt: f64, t_end: f64) -> Result<(f64, f64), String> {
    let setup = grainflow_sim::scenarios::settling::<grainflow_sim::math::D3>(200, dt, 7);
    let mut s = System::new(&setup, 1).map_err(|e| e.to_string())?;
    let e0 = s.stored().total();
    let steps = (t_end / dt).round() as u64;
    let t = Instant::now();
    s.advance(steps, |_| {}).map_err(|e| e.to_string())?;
    let el = t.elapsed().as_secs_f64();
    let e1 = s.stored().total();
    let drift = (e1 + s.cumulative.dissipated() - s.cumulative.external_work() - e0) / e0;
    Ok((drift, el / s.time))
}
