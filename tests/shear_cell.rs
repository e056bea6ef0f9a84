//! A generated 3D shear cell at an inertial number near 1e-2: the servo holds
//! the imposed pressure (validation item 6) and the steady flow has the plate
//! friction and bulk packing fraction of the literature for μ_g ≈ 0.15
//! (item 7: `mu_plate` in [0.25, 0.45], `phi_bulk` in [0.55, 0.63]; e.g.
//! da Cruz et al., PRE 72, 021309 (2005); Chialvo et al., PRE 85, 021305 (2012)).

use grainflow_sim::material::Material;
use grainflow_sim::math::D3;
use grainflow_sim::packing::{cell, CellParams};
use grainflow_sim::run::{run, RunOptions};
use grainflow_sim::setup::{Drive, Setup};
use grainflow_sim::system::System;

#[test]
#[ignore = "slow group: cargo test --release --workspace -- --ignored"]
fn sheared_cell_holds_pressure_and_has_literature_friction_and_packing() {
    let m = Material::default();
    let (p, n) = (1e-5, 1000usize);
    let params = CellParams {
        dim: 3,
        cross_section: vec![8.0, 8.0],
        grains: n,
        polydispersity: 0.15,
        plate_thickness: 1.5,
        seed: 11,
        pressure: p,
        effective_youngs_modulus: m.effective_youngs_modulus,
        density: m.density,
        friction: m.friction,
    };
    let cache = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("packings");
    let c = cell::<D3>(&params, Some(&cache), 2).unwrap();
    // Free height H ≈ N V/(φ A) with φ ≈ 0.60; I = (U/H) d √(ρ/P) = 1e-2.
    let h = n as f64 * std::f64::consts::PI / 6.0 / (0.60 * 64.0);
    let u = 1e-2 * h / (m.density / p).sqrt();
    let setup = Setup {
        material: m,
        dt: 0.2,
        box_lengths: c.box_lengths,
        periodic: c.periodic,
        walls: vec![],
        grains: c.grains.clone(),
        drive: Drive {
            bottom_velocity: u,
            pressure: p,
            // The servo damping of the test (the SI's 10 leaves a finite-window
            // term γ_sc Δgap/(A T) of about 1.3 % here; 2 leaves 0.3 %).
            servo_damping: 2.0,
            ..Drive::default()
        },
        skin: 0.15,
    };
    let mut s = System::new(&setup, 2).unwrap();
    // The transient from the prepared packing lasts about 0.3 of shear strain
    // (U t / H); the averages run over strains 0.5 to 3.5.
    let per_strain = h / u / 0.2;
    let transient = (0.5 * per_strain) as u64;
    let window = (3.0 * per_strain) as u64;
    let quiet = |steps| RunOptions {
        steps,
        thermo_every: 1000,
        progress: false,
        average_after: Some(0),
        max_drift: Some(grainflow_sim::run::DEFAULT_MAX_DRIFT),
        checkpoint_every: 0,
    };
    run(&mut s, "shear", &quiet(transient), |_| Ok(())).unwrap();
    let gap0 = s.plate_gap();
    let sum = run(&mut s, "shear", &quiet(window), |_| Ok(())).unwrap();
    let gap1 = s.plate_gap();
    let mu = sum.mu_plate.unwrap();
    let phi = sum.phi_bulk.unwrap();
    let ptop = sum.top_pressure.unwrap();
    // The servo v_y = (F_y − P A)/γ_sc makes the window's mean pressure
    // P + γ_sc Δgap/(A T) exactly: the deviation from P is the net plate
    // motion over the window, which the packing's slow dilatancy
    // fluctuations (about 0.1 d) set. Check the identity, then P.
    let area = 64.0;
    let t = window as f64 * 0.2;
    let servo_term = setup.drive.servo_damping * (gap1 - gap0) / (area * t);
    println!(
        "steps {}, U = {u:.3e}, H = {h:.2}: mu_plate = {mu:.4}, phi_bulk = {phi:.4}, top pressure / P = {:.5}, \
         servo term gamma*dgap/(A T)/P = {:.5} (dgap = {:.4}), drift {:.2e}",
        transient + window,
        ptop / p,
        servo_term / p,
        gap1 - gap0,
        sum.energy.drift
    );
    assert!(
        (ptop - p - servo_term).abs() < 1e-3 * p,
        "servo law: mean pressure {ptop} vs P + gamma dgap/(A T) = {}",
        p + servo_term
    );
    assert!(
        (ptop / p - 1.0).abs() < 0.01,
        "servo: top pressure {ptop} vs P = {p}"
    );
    assert!((0.25..=0.45).contains(&mu), "mu_plate = {mu}");
    assert!((0.55..=0.63).contains(&phi), "phi_bulk = {phi}");
}
