//! grainflow against LAMMPS: a setup exported by `grainflow_sim::export`
//! (the `export-lammps` command) and run by LAMMPS's `lmp` does what
//! grainflow does with the same setup.
//!
//! Every test needs `lmp` (the Debian package `lammps`, which CI installs;
//! or `$GRAINFLOW_LMP`) and fails with that message without it. Tolerances,
//! and why (the measured figures are those of LAMMPS 29 Sep 2021 update 2 on
//! x86-64):
//! - where the two laws are the same law (no friction; head-on collisions;
//!   collisions that slide throughout, 45°–80°) the engines agree to
//!   rounding: rebound velocities to 1e-10 of the impact speed (measured
//!   below 1e-15), a sheared or fully periodic cell's energies, contacts,
//!   mean overlap and plate figures to 1e-9 relative over 1000 steps
//!   (measured 4e-11): the export maps the normal law, damping, clamp,
//!   masses (2D disks included), plates, servo, gravity, walls and
//!   integrator exactly, and 1000 steps are too few for the rounding
//!   differences to grow;
//! - with friction the laws differ in two documented ways no LAMMPS keyword
//!   changes (simulator/src/export.rs, What LAMMPS does differently): a
//!   collision that sticks and slips (15°, 30°) rebounds within 1e-2 of the
//!   impact speed (measured 7.3e-3 at 15°, 2.6e-3 at 30°), and over 1000
//!   steps of a frictional sheared cell (thermo every 100) the kinetic
//!   energy, mean overlap, contact count and plate figures stay within 1e-2
//!   relative (measured in 3D 2.8e-3, 4.0e-3, 4.0e-3, 2.7e-3; in 2D 4.5e-4,
//!   2.1e-3, 2.1e-3, 1.2e-4), the rotational energy within 1e-1 (3.2e-2;
//!   the spins feel the sticking contacts most). These are the laws'
//!   differences, not chaos: the frictionless cells agree to 1e-11 over the
//!   same steps, and the first differences appear within 10 steps.

use grainflow_sim::export::{export_lammps, ExportOptions};
use grainflow_sim::material::{DampingConvention, Material};
use grainflow_sim::math::{Dim, Vect, D2, D3};
use grainflow_sim::packing::{cell, Cell};
use grainflow_sim::setup::{Drive, GrainInit, Kind, Setup};
use grainflow_sim::system::System;
use grainflow_testkit::lammps;
use grainflow_testkit::rng::{Random, Rng};
use grainflow_testkit::sim::{cell_params, sheared_setup};
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_grainflow-sim");

/// Fails the test, saying why, when LAMMPS is not installed.
fn require_lmp() {
    if let Err(e) = lammps::lmp() {
        panic!("{e}: these tests compare grainflow with LAMMPS");
    }
}

/// A fresh directory for one export.
fn work_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("lammps")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn packings() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("packings")
}

/// Two `d = 1` grains meeting at relative speed `speed`, at `theta_deg`
/// from their line of centres (along x at first touch), after an approach
/// of 0.05 along x; and the steps to well past their separation.
fn collision<D: Dim>(theta_deg: f64, speed: f64, dt: f64, material: Material) -> (Setup<D>, u64) {
    let th = theta_deg.to_radians();
    let touch = [[3.5, 4.0, 4.0], [4.5, 4.0, 4.0]];
    let vrel = [speed * th.cos(), speed * th.sin(), 0.0];
    let t0 = 0.05 / speed;
    let grains = [(0u32, 1.0), (1, -1.0)]
        .iter()
        .map(|&(id, sign)| {
            let v: Vec<f64> = vrel.iter().map(|c| sign * 0.5 * c).collect();
            let x: Vec<f64> = (0..3).map(|k| touch[id as usize][k] - v[k] * t0).collect();
            GrainInit::<D> {
                id,
                kind: Kind::Free,
                diameter: 1.0,
                position: D::Vector::from_slice(&x),
                velocity: D::Vector::from_slice(&v),
                angular_velocity: D::AngVector::default(),
            }
        })
        .collect();
    // Three Hertz contact times (3.21 (m*²/(R* E*² v_n))^(1/5)) after touching.
    let mstar = 0.5 * Material::default().density * D::grain_volume(0.5);
    let tc = 3.21 * (mstar * mstar / (0.25 * speed * th.cos())).powf(0.2);
    let steps = ((t0 + 3.0 * tc) / dt).ceil() as u64;
    let setup = Setup {
        material,
        dt,
        box_lengths: D::Vector::from_slice(&[8.0, 8.0, 8.0]),
        periodic: [false; 3],
        walls: Vec::new(),
        grains,
        drive: Drive::default(),
        skin: 0.15,
    };
    (setup, steps)
}

/// Runs `setup` for `steps` steps in both engines; the largest difference
/// of a final velocity component or surface speed `ω r` over `scale`.
fn final_states_differ<D: Dim>(setup: &Setup<D>, steps: u64, name: &str, scale: f64) -> f64 {
    let dir = work_dir(name);
    let options = ExportOptions {
        thermo_every: steps.max(1),
        title: name.into(),
    };
    export_lammps(setup, steps, &dir, &options).unwrap();
    lammps::run(&dir, 1).unwrap();
    let atoms = lammps::final_state(&dir).unwrap();
    let mut sys = System::new(setup, 1).unwrap();
    for _ in 0..steps {
        sys.step().unwrap();
    }
    let mut worst = 0.0f64;
    for i in 0..sys.len() {
        let a = atoms[&sys.id[i]];
        let (v, w) = (sys.vel[i].to_array3(), sys.omega[i].to_array3());
        for k in 0..3 {
            worst = worst.max((a.velocity[k] - v[k]).abs() / scale);
            worst = worst.max((a.omega[k] - w[k]).abs() * sys.radius[i] / scale);
        }
    }
    worst
}

fn collision_difference<D: Dim>(theta: f64, material: Material) -> f64 {
    let speed = 0.01;
    let (setup, steps) = collision::<D>(theta, speed, 0.002, material);
    let damping = material.damping.name();
    let name = format!(
        "collision-{}d-{theta}-{damping}-{}",
        D::DIM,
        material.restitution
    );
    let d = final_states_differ(&setup, steps, &name, speed);
    println!(
        "{}D collision at {theta} degrees, speed {speed}, {damping} damping (e = {}): largest rebound difference {d:.3e} of the impact speed",
        D::DIM,
        material.restitution
    );
    d
}

#[test]
fn head_on_and_sliding_collisions_rebound_as_in_lammps() {
    require_lmp();
    let paper = Material::default();
    for theta in [0.0, 45.0, 60.0, 80.0] {
        let d3 = collision_difference::<D3>(theta, paper);
        assert!(d3 < 1e-10, "3D, {theta} degrees");
        let d2 = collision_difference::<D2>(theta, paper);
        assert!(d2 < 1e-10, "2D, {theta} degrees");
    }
    // The other damping conventions, through LAMMPS's tsuji damping at a
    // solved restitution (negative for exact at e = 0.05) or none at all.
    for (damping, e) in [
        (DampingConvention::Tsuji, 0.7),
        (DampingConvention::Exact, 0.05),
        (DampingConvention::Exact, 0.9),
        (DampingConvention::None, 0.7),
    ] {
        let m = Material {
            damping,
            restitution: e,
            ..Material::default()
        };
        for theta in [0.0, 60.0] {
            let d = collision_difference::<D3>(theta, m);
            assert!(d < 1e-10, "{damping:?}, e = {e}, {theta} degrees");
        }
    }
}

#[test]
fn stick_slip_collisions_differ_only_by_the_documented_law_differences() {
    require_lmp();
    let paper = Material::default();
    for theta in [15.0, 30.0] {
        assert!(
            collision_difference::<D3>(theta, paper) < 1e-2,
            "3D, {theta} degrees"
        );
        assert!(
            collision_difference::<D2>(theta, paper) < 1e-2,
            "2D, {theta} degrees"
        );
    }
}

/// The largest relative differences, over the thermo lines every `every`
/// steps, of kinetic energy, rotational energy and mean overlap (and the
/// plate figures, and whether the contacts were equal), printed.
struct Differences {
    kinetic: f64,
    rotational: f64,
    overlap: f64,
    plates: f64,
    contacts_equal: bool,
    contacts: f64,
}

fn compare_cell<D: Dim>(setup: &Setup<D>, name: &str, steps: u64, every: u64) -> Differences {
    let dir = work_dir(name);
    let options = ExportOptions {
        thermo_every: every,
        title: name.into(),
    };
    export_lammps(setup, steps, &dir, &options).unwrap();
    let log = lammps::run(&dir, 1).unwrap();
    let mut sys = System::new(setup, 1).unwrap();
    let rel = |a: f64, b: f64| {
        if a == b {
            0.0
        } else {
            ((a - b) / b).abs()
        }
    };
    let mut d = Differences {
        kinetic: 0.0,
        rotational: 0.0,
        overlap: 0.0,
        plates: 0.0,
        contacts_equal: true,
        contacts: 0.0,
    };
    let top = setup.grains.iter().any(|g| g.kind == Kind::TopPlate);
    for step in 1..=steps {
        sys.step().unwrap();
        if step % every != 0 {
            continue;
        }
        let st = sys.stored();
        let (n, overlap) = lammps::mean_overlap(&sys);
        let get = |c: &str| log.get(step, c).unwrap();
        d.kinetic = d.kinetic.max(rel(get("v_kinetic"), st.kinetic));
        d.rotational = d.rotational.max(rel(get("v_rotational"), st.rotational));
        d.overlap = d.overlap.max(rel(get("v_mean_overlap"), overlap));
        d.contacts_equal &= get("v_contacts") == n as f64;
        d.contacts = d.contacts.max(rel(get("v_contacts"), n as f64));
        if top {
            // Against their scales: the servo's target force P A and its
            // velocity scale P A/gamma_sc (the top velocity crosses zero).
            let target = sys.plates.target_force;
            let v_scale = target / setup.drive.servo_damping;
            d.plates = d
                .plates
                .max((get("v_top_force") - sys.plates.top_force.get(1)).abs() / target)
                .max((get("v_top_velocity") - sys.plates.top_velocity).abs() / v_scale)
                .max(rel(get("v_plate_gap"), sys.plate_gap()));
        }
    }
    println!(
        "{name}: over {steps} steps, largest relative differences: kinetic {:.3e}, rotational {:.3e}, mean overlap {:.3e}, plates {:.3e}, contacts {:.3e}",
        d.kinetic, d.rotational, d.overlap, d.plates, d.contacts
    );
    d
}

fn sheared_cell<D: Dim>(cross: f64, friction: f64) -> Cell<D> {
    let cross = if D::DIM == 3 {
        vec![cross, cross]
    } else {
        vec![cross]
    };
    let mut p = cell_params(D::DIM, cross, 300);
    p.friction = friction;
    cell::<D>(&p, Some(&packings()), 2).unwrap()
}

/// The cell with every grain free and every axis periodic (the packing was
/// made in a fully periodic box), velocities of rms `rms` (seeded).
fn periodic_nve<D: Dim>(c: &Cell<D>, friction: f64, rms: f64, seed: u64) -> Setup<D> {
    let mut s = sheared_setup(c, friction);
    s.periodic = [true; 3];
    s.drive = Drive::default();
    let mut rng = Rng::new(seed);
    let sigma = rms / (D::DIM as f64).sqrt();
    for g in &mut s.grains {
        g.kind = Kind::Free;
        let v: Vec<f64> = (0..D::DIM).map(|_| sigma * rng.normal()).collect();
        g.velocity = D::Vector::from_slice(&v);
    }
    s
}

#[test]
fn frictionless_cells_run_as_in_lammps() {
    require_lmp();
    let c3 = sheared_cell::<D3>(5.0, 0.0);
    let c2 = sheared_cell::<D2>(30.0, 0.0);
    let cases = [
        compare_cell(
            &sheared_setup(&c3, 0.0),
            "sheared-3d-frictionless",
            1000,
            100,
        ),
        compare_cell(
            &sheared_setup(&c2, 0.0),
            "sheared-2d-frictionless",
            1000,
            100,
        ),
        compare_cell(
            &periodic_nve(&c3, 0.0, 1e-3, 5),
            "periodic-3d-frictionless",
            1000,
            100,
        ),
    ];
    for d in cases {
        assert!(d.kinetic < 1e-9 && d.overlap < 1e-9 && d.plates < 1e-9);
        assert!(d.contacts_equal);
    }
}

#[test]
fn frictional_cells_agree_with_lammps_within_the_law_differences() {
    require_lmp();
    let c3 = sheared_cell::<D3>(5.0, 0.15);
    let c2 = sheared_cell::<D2>(30.0, 0.15);
    let cases = [
        compare_cell(
            &sheared_setup(&c3, 0.15),
            "sheared-3d-frictional",
            1000,
            100,
        ),
        compare_cell(
            &sheared_setup(&c2, 0.15),
            "sheared-2d-frictional",
            1000,
            100,
        ),
    ];
    for d in cases {
        assert!(d.kinetic < 1e-2, "kinetic {}", d.kinetic);
        assert!(d.rotational < 1e-1, "rotational {}", d.rotational);
        assert!(d.overlap < 1e-2, "overlap {}", d.overlap);
        assert!(d.contacts < 1e-2, "contacts {}", d.contacts);
        assert!(d.plates < 1e-2, "plates {}", d.plates);
    }
}

#[test]
fn a_frictionless_walled_box_with_tilted_gravity_runs_as_in_lammps() {
    require_lmp();
    // tests/scenes/walled_3d.toml without friction: walls y-min and y-max,
    // gravity 1e-3 at 20 degrees, three grains in a box periodic in x and z.
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/scenes/walled_3d.toml"),
    )
    .unwrap()
    .replace("[drive]", "[material]\nfriction = 0.0\n[drive]");
    let scene = grainflow_sim::scene::Scene::parse(&text, "walled_3d.toml").unwrap();
    let setup = scene.setup::<D3>(None, 1).unwrap();
    let d = final_states_differ(&setup, scene.file.time.steps, "walled-3d", 0.1);
    println!("walled box: largest final velocity difference {d:.3e} of 0.1");
    assert!(d < 1e-10);
}

fn run_bin(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("run grainflow-sim")
}

#[test]
fn the_export_lammps_command_reproduces_the_run_command() {
    require_lmp();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/scenes/two_grains_3d.toml");
    let dir = work_dir("cli-two-grains");
    let out = run_bin(&[
        "export-lammps",
        scene.to_str().unwrap(),
        dir.to_str().unwrap(),
        "--steps",
        "400",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("(2 atoms)") && stdout.contains("lmp -in in.lammps"),
        "{stdout}"
    );
    // A second export into the same directory is refused (an edited
    // in.lammps is not lost), unless --overwrite is given.
    let input = dir.join("in.lammps");
    let edited = std::fs::read_to_string(&input).unwrap() + "# edited by hand\n";
    std::fs::write(&input, &edited).unwrap();
    let args = [
        "export-lammps",
        scene.to_str().unwrap(),
        dir.to_str().unwrap(),
        "--steps",
        "400",
    ];
    let again = run_bin(&args);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("data.lammps exists; pass --overwrite"),
        "{stderr}"
    );
    assert_eq!(std::fs::read_to_string(&input).unwrap(), edited);
    let again = run_bin(&[&args[..], &["--overwrite"]].concat());
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(!std::fs::read_to_string(&input)
        .unwrap()
        .contains("edited by hand"));
    lammps::run(&dir, 1).unwrap();
    let atoms = lammps::final_state(&dir).unwrap();
    let state = dir.join("grainflow-final.json");
    let out = run_bin(&[
        "run",
        scene.to_str().unwrap(),
        "--quiet",
        "--threads",
        "1",
        "--final-state",
        state.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    for g in v["grains"].as_array().unwrap() {
        let id = g["id"].as_u64().unwrap() as u32;
        let a = atoms[&id];
        for k in 0..3 {
            let x = g["position"][k].as_f64().unwrap();
            let u = g["velocity"][k].as_f64().unwrap();
            assert!(
                (a.position[k] - x).abs() < 1e-12,
                "grain {id} x{k}: {} vs {x}",
                a.position[k]
            );
            assert!(
                (a.velocity[k] - u).abs() < 1e-12,
                "grain {id} v{k}: {} vs {u}",
                a.velocity[k]
            );
        }
    }
    // What LAMMPS cannot do is refused, naming the file.
    let walled = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/scenes/walled_3d.toml");
    let dir = work_dir("cli-walled");
    let out = run_bin(&[
        "export-lammps",
        walled.to_str().unwrap(),
        dir.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("in.lammps: cannot export to LAMMPS: frictional flat walls"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}
