//! `grainflow-sim bench`: figures, not tests.
//!
//! 1. Grain-steps per second (all grains, plates included, as LAMMPS counts
//!    atoms) of dense sheared cells: 3D with 8 000 and 32 000 free grains, a 2D
//!    cell of 8 000, a frictionless 3D variant and a 3D variant with gravity
//!    (what friction and gravity cost), each at 1 and 2 threads, after a
//!    shear warm-up. The 32 000 cell is the 8 000 cell tiled 2 × 2 in
//!    x and z (a periodic packing tiles exactly), which saves its preparation.
//! 2. Speed against error: the SI settling test at `dt` ∈ {0.8, 0.4, 0.2, 0.1},
//!    its ledger drift and the wall time per unit simulated time.

use crate::material::Material;
use crate::math::{Dim, Vect, D2, D3};
use crate::packing::{cell, Cell, CellParams};
use crate::setup::{gravity_vector, Drive, Kind, Setup};
use crate::system::System;
use std::path::Path;
use std::time::Instant;

/// Tiles a periodic cell `nx × nz` times along x and z.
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

/// A sheared-cell setup at inertial number about 1e-2 (`P = 1e-5`).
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

fn measure<D: Dim>(
    setup: &Setup<D>,
    threads: usize,
    warm: u64,
    steps: u64,
) -> Result<(f64, f64, f64), String> {
    let mut s = System::new(setup, threads).map_err(|e| e.to_string())?;
    for _ in 0..warm {
        s.step().map_err(|e| e.to_string())?;
    }
    let t = Instant::now();
    let r0 = s.rebuilds;
    for _ in 0..steps {
        s.step().map_err(|e| e.to_string())?;
    }
    let el = t.elapsed().as_secs_f64();
    Ok((
        steps as f64 * s.len() as f64 / el,
        s.contact_count() as f64 / s.len() as f64,
        (s.rebuilds - r0) as f64 / steps as f64,
    ))
}

/// Cell parameters of the benchmark cells (default material, `P = 1e-5`, seed 1).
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

/// Prints one line of the tables on stdout; a closed stdout (`| head`) ends
/// the benchmark quietly: nobody reads the rest.
macro_rules! row {
    ($($t:tt)*) => {
        match crate::cli::print_stdout(&format!("{}\n", format_args!($($t)*))) {
            Ok(true) => {}
            Ok(false) => return Ok(()),
            Err(e) => return Err(format!("{e:#}")),
        }
    };
}

/// Runs every benchmark and prints the tables (Markdown).
pub fn run_all(quick: bool, cache: Option<&Path>) -> Result<(), String> {
    let (n3, l3, n2, l2, warm, steps) = if quick {
        (1000, 8.0, 1000, 60.0, 200, 300)
    } else {
        (8000, 20.0, 8000, 200.0, 2000, 2000)
    };
    eprintln!("preparing cells (cached after the first run)...");
    let c3 = cell::<D3>(&cell_params(3, vec![l3, l3], n3), cache, 2)?;
    let c3big = tile(&c3, 2, 2);
    let c2 = cell::<D2>(&cell_params(2, vec![l2], n2), cache, 2)?;
    row!(
        "| case | grains (all) | contacts/grain | threads | grain-steps/s | per core | speed-up |"
    );
    row!("|---|---|---|---|---|---|---|");
    type Case<'a> = (
        String,
        Box<dyn Fn(usize) -> Result<(f64, f64, f64, usize), String> + 'a>,
    );
    let cases: Vec<Case> = vec![
        (
            format!("3D sheared, {n3} free"),
            Box::new(|t| {
                let s = sheared_setup(&c3, 0.15);
                measure(&s, t, warm, steps).map(|r| (r.0, r.1, r.2, s.grains.len()))
            }),
        ),
        (
            format!("3D sheared, {} free (tiled 2x2)", 4 * n3),
            Box::new(|t| {
                let s = sheared_setup(&c3big, 0.15);
                measure(&s, t, warm / 2, steps / 2).map(|r| (r.0, r.1, r.2, s.grains.len()))
            }),
        ),
        (
            format!("2D sheared, {n2} free"),
            Box::new(|t| {
                let s = sheared_setup(&c2, 0.15);
                measure(&s, t, warm, steps).map(|r| (r.0, r.1, r.2, s.grains.len()))
            }),
        ),
        (
            format!("3D sheared frictionless, {n3} free"),
            Box::new(|t| {
                let s = sheared_setup(&c3, 0.0);
                measure(&s, t, warm, steps).map(|r| (r.0, r.1, r.2, s.grains.len()))
            }),
        ),
        (
            format!("3D sheared with gravity (g = 1e-7, psi = 0), {n3} free"),
            Box::new(|t| {
                let mut s = sheared_setup(&c3, 0.15);
                s.drive.gravity = gravity_vector::<D3>(1e-7, 0.0);
                measure(&s, t, warm, steps).map(|r| (r.0, r.1, r.2, s.grains.len()))
            }),
        ),
    ];
    for (name, f) in &cases {
        let mut base = 0.0;
        for t in [1usize, 2] {
            let (rate, cpg, _rb, n) = f(t)?;
            if t == 1 {
                base = rate;
            }
            row!(
                "| {name} | {n} | {cpg:.2} | {t} | {rate:.3e} | {:.3e} | {:.2} |",
                rate / t as f64,
                rate / base
            );
        }
    }
    row!("");
    row!("Speed against error: SI settling test (200 grains, g = 1e-7, t = 5e4)");
    row!("");
    row!("| dt | ledger drift | observed order | wall s per unit time |");
    row!("|---|---|---|---|");
    let mut prev: Option<(f64, f64)> = None;
    for dt in [0.8, 0.4, 0.2, 0.1] {
        let (drift, wall_per_time) = settling_drift(dt, 5e4)?;
        let order = prev.map(|(pd, pdt)| (pd.abs() / drift.abs()).ln() / (pdt / dt).ln());
        row!(
            "| {dt} | {drift:.3e} | {} | {wall_per_time:.3e} |",
            order.map_or("-".to_string(), |o| format!("{o:.2}"))
        );
        prev = Some((drift, dt));
    }
    Ok(())
}

/// Ledger drift of the SI settling test after simulated time `t_end`, and the
/// wall time per unit simulated time (1 thread).
pub fn settling_drift(dt: f64, t_end: f64) -> Result<(f64, f64), String> {
    let setup = crate::scenarios::settling::<D3>(200, dt, 7);
    let mut s = System::new(&setup, 1).map_err(|e| e.to_string())?;
    let e0 = s.stored().total();
    let steps = (t_end / dt).round() as u64;
    let t = Instant::now();
    for _ in 0..steps {
        s.step().map_err(|e| e.to_string())?;
    }
    let el = t.elapsed().as_secs_f64();
    let e1 = s.stored().total();
    let drift = (e1 + s.cumulative.dissipated() - s.cumulative.external_work() - e0) / e0;
    Ok((drift, el / s.time))
}
