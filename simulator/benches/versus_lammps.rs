//! grainflow against LAMMPS on the same physics: figures, not tests.
//!
//! Run with `cargo bench -p grainflow-sim --bench versus_lammps` (add
//! `-- --quick` or set `GRAINFLOW_BENCH_QUICK=1` for 1 000-grain cells and
//! 1 000 steps: a quick look, not the reported figures; `-- --cache-dir DIR`
//! for the packing cache, default as for `grainflow-sim run`; `-- --no-save`
//! to write no file).
//!
//! Scenes (the cells of `benches/throughput.rs`, `P = 1e-5`, `dt = 0.2`):
//! (a) the 3D 8 000-free-grain packing with every grain free and every axis
//!     periodic (the packing was made in a fully periodic box, so this is
//!     exact), velocities of rms 1e-5 (seeded, no net momentum), NVE: a
//!     jammed packing of about 4.9 contacts per grain;
//! (b) the 3D 8 000 cell sheared between its rough plates with the servo,
//!     after a warm-up of 2 000 steps in grainflow;
//! (c) the 2D 8 000 cell sheared the same way.
//! Each scene runs 5 000 steps from one setup (after the warm-up, its state
//! as a setup: both engines start with fresh contact histories, which a
//! LAMMPS data file cannot carry), exported by `grainflow_sim::export`:
//! LAMMPS on one rank and, with `mpirun`, on two (`lmp -in in.lammps -log
//! log.lammps -screen none`), timed by its own `Loop time` line; grainflow's
//! `System::advance` on one and two threads, timed around the call.
//! Grain-steps per second count every grain, plates included, as LAMMPS
//! counts atoms.
//!
//! The physics check: a separate run of 100 steps of each scene in both
//! engines; their free-grain kinetic energy must agree within 3e-2 and
//! their mean overlap within 1e-2 relative (the frictional law's documented
//! differences, `simulator/tests/lammps.rs`; frictionless they agree to
//! 1e-11). A check
//! outside it makes the bench fail after writing its figures.
//!
//! Without `lmp` it says so and prints grainflow's figures alone. The
//! tables go to stdout (Markdown); the figures are written as JSON to
//! `simulator/benches/results/versus-lammps-<UTC date and time>[-quick].json`.

use grainflow_sim::export::{export_lammps, ExportOptions};
use grainflow_sim::math::{Dim, Vect, D2, D3};
use grainflow_sim::packing::{cell, Cell};
use grainflow_sim::setup::{Drive, Kind, Setup};
use grainflow_sim::system::System;
use grainflow_testkit::bench::row;
use grainflow_testkit::lammps;
use grainflow_testkit::rng::{Random, Rng};
use grainflow_testkit::sim::{cell_params, sheared_setup, snapshot};
use serde_json::{json, Value};
use std::path::Path;
use std::time::Instant;

/// Relative tolerance of the physics check (kinetic energy, mean overlap).
const TOLERANCE: f64 = 1e-2;
/// Relative tolerance of the kinetic energy. The frictional laws differ in
/// two documented points (`simulator/tests/lammps.rs`: 7.3e-3 of the
/// impact speed on a stick-slip collision); in the jammed packing of scene
/// (a), whose kinetic energy is a few thousandths of its elastic energy,
/// they show in it at 1.5e-2 (frictionless, the engines agree to 1e-11).
/// The mean overlap checks the packing itself at [`TOLERANCE`].
const KINETIC_TOLERANCE: f64 = 3e-2;
/// Steps of the physics check.
const CHECK_STEPS: u64 = 100;
/// Velocities of scene (a): far below the velocity that opens a contact
/// (its overlap over the contact time, 5e-4/14 = 3.5e-5; 1e-4 already
/// opened four contacts in five), so that the packing stays jammed (about 4.9 contacts
/// per grain) instead of melting into a collisional gas.
const NVE_RMS: f64 = 1e-5;
/// Time steps of the speed-against-error table (scene (b)).
const STUDY_DTS: [f64; 5] = [0.1, 0.2, 0.4, 0.8, 1.6];

/// Scene (a): every grain of the packing free, every axis periodic,
/// velocities of rms `rms` with no net momentum.
fn periodic_nve<D: Dim>(c: &Cell<D>, rms: f64, seed: u64) -> Setup<D> {
    let mut s = sheared_setup(c, 0.15);
    s.periodic = [true; 3];
    s.drive = Drive::default();
    let mut rng = Rng::new(seed);
    let sigma = rms / (D::DIM as f64).sqrt();
    let mut mean = vec![0.0; D::DIM];
    let mut v: Vec<Vec<f64>> = Vec::with_capacity(s.grains.len());
    for _ in &s.grains {
        let u: Vec<f64> = (0..D::DIM).map(|_| sigma * rng.normal()).collect();
        for k in 0..D::DIM {
            mean[k] += u[k] / s.grains.len() as f64;
        }
        v.push(u);
    }
    for (g, mut u) in s.grains.iter_mut().zip(v) {
        for k in 0..D::DIM {
            u[k] -= mean[k];
        }
        g.kind = Kind::Free;
        g.velocity = D::Vector::from_slice(&u);
    }
    s
}

/// A sheared setup after `warm` steps of grainflow, as a setup.
fn warmed<D: Dim>(c: &Cell<D>, warm: u64) -> Result<Setup<D>, String> {
    let base = sheared_setup(c, 0.15);
    let mut sys = System::new(&base, 2).map_err(|e| e.to_string())?;
    sys.advance(warm, |_| {}).map_err(|e| e.to_string())?;
    Ok(snapshot(&sys, &base))
}

/// grainflow's grain-steps per second over `steps` steps on `threads` threads.
/// Also the contacts per grain at the end.
fn grainflow_rate<D: Dim>(
    setup: &Setup<D>,
    threads: usize,
    steps: u64,
) -> Result<(f64, f64), String> {
    let mut s = System::new(setup, threads).map_err(|e| e.to_string())?;
    let t = Instant::now();
    s.advance(steps, |_| {}).map_err(|e| e.to_string())?;
    let rate = steps as f64 * s.len() as f64 / t.elapsed().as_secs_f64();
    Ok((rate, 2.0 * s.contact_count() as f64 / s.len() as f64))
}

/// The physics check: kinetic energy and mean overlap after [`CHECK_STEPS`]
/// in both engines.
struct Check {
    kinetic: f64,
    kinetic_difference: f64,
    overlap: f64,
    overlap_difference: f64,
}

impl Check {
    fn agrees(&self) -> bool {
        self.kinetic_difference.abs() <= KINETIC_TOLERANCE
            && self.overlap_difference.abs() <= TOLERANCE
    }
}

fn check<D: Dim>(setup: &Setup<D>, dir: &Path) -> Result<Check, String> {
    let options = ExportOptions {
        thermo_every: CHECK_STEPS,
        title: "versus_lammps check".into(),
    };
    export_lammps(setup, CHECK_STEPS, dir, &options).map_err(|e| e.to_string())?;
    let log = lammps::run(dir, 1)?;
    let mut sys = System::new(setup, 1).map_err(|e| e.to_string())?;
    sys.advance(CHECK_STEPS, |_| {})
        .map_err(|e| e.to_string())?;
    let kinetic = sys.stored().kinetic;
    let (_, overlap) = lammps::mean_overlap(&sys);
    Ok(Check {
        kinetic,
        kinetic_difference: (log.get(CHECK_STEPS, "v_kinetic")? - kinetic) / kinetic,
        overlap,
        overlap_difference: (log.get(CHECK_STEPS, "v_mean_overlap")? - overlap) / overlap,
    })
}

/// What one scene measured.
struct Figures {
    atoms: usize,
    grainflow: [f64; 2],
    /// Contacts per grain at the end of the run (each contact counted
    /// for both of its grains): grainflow's and LAMMPS's.
    contacts: (f64, Option<f64>),
    lammps: [Option<f64>; 2],
    check: Option<Check>,
    /// The version LAMMPS printed.
    lammps_version: Option<String>,
}

fn measure<D: Dim>(
    setup: &Setup<D>,
    steps: u64,
    dir: &Path,
    with_lammps: bool,
) -> Result<Figures, String> {
    let (one, contacts) = grainflow_rate(setup, 1, steps)?;
    let (two, _) = grainflow_rate(setup, 2, steps)?;
    let mut f = Figures {
        atoms: setup.grains.len(),
        grainflow: [one, two],
        contacts: (contacts, None),
        lammps: [None, None],
        check: None,
        lammps_version: None,
    };
    if !with_lammps {
        return Ok(f);
    }
    f.check = Some(check(setup, &dir.join("check"))?);
    let run_dir = dir.join("run");
    let options = ExportOptions {
        thermo_every: steps,
        title: "versus_lammps".into(),
    };
    export_lammps(setup, steps, &run_dir, &options).map_err(|e| e.to_string())?;
    let log = lammps::run(&run_dir, 1)?;
    f.lammps[0] = Some(log.atom_steps_per_second());
    f.contacts.1 = Some(2.0 * log.get(steps, "v_contacts")? / log.atoms as f64);
    f.lammps_version = Some(log.version);
    if lammps::mpirun().is_some() {
        f.lammps[1] = Some(lammps::run(&run_dir, 2)?.atom_steps_per_second());
    }
    Ok(f)
}

/// One time step of the speed-against-error table.
struct StudyPoint {
    dt: f64,
    grainflow: grainflow_sim::dt_study::DtPoint,
    /// LAMMPS's wall seconds per unit time, or why its run failed.
    lammps: Option<Result<f64, String>>,
}

/// Scene `setup` over `time` at each of [`STUDY_DTS`] in both engines,
/// from the same state, one thread and one rank.
fn speed_against_error<D: Dim>(
    setup: &Setup<D>,
    time: f64,
    dir: &Path,
    with_lammps: bool,
) -> Result<Vec<StudyPoint>, String> {
    let mut out = Vec::new();
    for dt in STUDY_DTS {
        // The study's budget makes it run `time` for this single dt.
        let steps = (time / dt).round() as u64;
        let at = Setup {
            dt,
            ..setup.clone()
        };
        let grainflow = grainflow_sim::dt_study::point(&at, steps, 1, &mut |_| {})
            .map_err(|e| e.to_string())?;
        let lammps = with_lammps.then(|| {
            let run_dir = dir.join(format!("dt-{dt}"));
            let options = ExportOptions {
                thermo_every: steps,
                title: format!("versus_lammps speed against error, dt {dt}"),
            };
            export_lammps(&at, steps, &run_dir, &options).map_err(|e| e.to_string())?;
            lammps::run(&run_dir, 1).map(|log| log.loop_seconds / (steps as f64 * dt))
        });
        out.push(StudyPoint {
            dt,
            grainflow,
            lammps,
        });
    }
    Ok(out)
}

fn rate(x: Option<f64>) -> String {
    x.map_or("-".into(), |r| format!("{r:.3e}"))
}

fn ratio(a: f64, b: Option<f64>) -> String {
    b.map_or("-".into(), |b| format!("{:.2}", a / b))
}

fn run() -> Result<bool, String> {
    let o = grainflow_testkit::bench::sim_bench_options()?;
    let (n3, l3, n2, l2, warm, steps) = if o.quick {
        (1000, 8.0, 1000, 60.0, 200, 1000)
    } else {
        (8000, 20.0, 8000, 200.0, 2000, 5000)
    };
    let lmp = lammps::lmp();
    let has_lmp = match &lmp {
        Ok(p) => {
            eprintln!("LAMMPS: {}", p.display());
            true
        }
        Err(e) => {
            eprintln!("{e}; grainflow's figures alone");
            false
        }
    };
    let cache = o.cache.as_deref();
    eprintln!("preparing cells (cached after the first run) and warming up the sheared ones...");
    let c3 = cell::<D3>(&cell_params(3, vec![l3, l3], n3), cache, 2)?;
    let c2 = cell::<D2>(&cell_params(2, vec![l2], n2), cache, 2)?;
    let scratch = Path::new(env!("CARGO_TARGET_TMPDIR")).join("versus-lammps");
    let _ = std::fs::remove_dir_all(&scratch);
    let a = periodic_nve(&c3, NVE_RMS, 11);
    let b = warmed(&c3, warm)?;
    let c = warmed(&c2, warm)?;
    let names = [
        format!(
            "(a) 3D periodic NVE, {} free, rms v {NVE_RMS:e}",
            a.grains.len()
        ),
        format!("(b) 3D sheared, {n3} free, plates + servo"),
        format!("(c) 2D sheared, {n2} free, plates + servo"),
    ];
    let mut figures = Vec::new();
    for (k, name) in names.iter().enumerate() {
        eprintln!("{name}: {steps} steps...");
        let dir = scratch.join(["a", "b", "c"][k]);
        let f = match k {
            0 => measure(&a, steps, &dir, has_lmp)?,
            1 => measure(&b, steps, &dir, has_lmp)?,
            _ => measure(&c, steps, &dir, has_lmp)?,
        };
        figures.push(f);
    }
    let mut open = true;
    row(
        &mut open,
        &format!(
            "grain-steps/s over {steps} steps at dt = 0.2 (every grain counted, plates included)"
        ),
    );
    row(&mut open, "");
    row(
        &mut open,
        "| scene | grains | contacts/grain (grainflow, LAMMPS) | grainflow 1 thread | grainflow 2 threads | LAMMPS 1 rank | LAMMPS 2 ranks | grainflow/LAMMPS, 1 | grainflow/LAMMPS, 2 |",
    );
    row(&mut open, "|---|---|---|---|---|---|---|---|---|");
    let mut results = Vec::new();
    let mut all_agree = true;
    for (name, f) in names.iter().zip(&figures) {
        row(
            &mut open,
            &format!(
                "| {name} | {} | {:.2}, {} | {:.3e} | {:.3e} | {} | {} | {} | {} |",
                f.atoms,
                f.contacts.0,
                f.contacts.1.map_or("-".into(), |c| format!("{c:.2}")),
                f.grainflow[0],
                f.grainflow[1],
                rate(f.lammps[0]),
                rate(f.lammps[1]),
                ratio(f.grainflow[0], f.lammps[0]),
                ratio(f.grainflow[1], f.lammps[1]),
            ),
        );
        let check = f.check.as_ref().map(|c| {
            all_agree &= c.agrees();
            json!({
                "steps": CHECK_STEPS,
                "kinetic": c.kinetic,
                "kinetic_relative_difference": c.kinetic_difference,
                "mean_overlap": c.overlap,
                "mean_overlap_relative_difference": c.overlap_difference,
                "tolerance_kinetic": KINETIC_TOLERANCE,
                "tolerance_mean_overlap": TOLERANCE,
                "agree": c.agrees(),
            })
        });
        results.push(json!({
            "scene": name,
            "grains": f.atoms,
            "contacts_per_grain": {"grainflow": f.contacts.0, "lammps": f.contacts.1},
            "steps": steps,
            "grainflow_grain_steps_per_second": {"threads_1": f.grainflow[0], "threads_2": f.grainflow[1]},
            "lammps_atom_steps_per_second": {"ranks_1": f.lammps[0], "ranks_2": f.lammps[1]},
            "ratio_grainflow_over_lammps": {
                "1": f.lammps[0].map(|l| f.grainflow[0] / l),
                "2": f.lammps[1].map(|l| f.grainflow[1] / l),
            },
            "physics_check": check,
        }));
    }
    if has_lmp {
        row(&mut open, "");
        row(
            &mut open,
            &format!("Physics check: {CHECK_STEPS} steps in both engines, free-grain kinetic energy and mean overlap (LAMMPS - grainflow)/grainflow, tolerance {KINETIC_TOLERANCE:e} (kinetic) and {TOLERANCE:e} (overlap)"),
        );
        row(&mut open, "");
        row(
            &mut open,
            "| scene | kinetic | relative difference | mean overlap | relative difference | agree |",
        );
        row(&mut open, "|---|---|---|---|---|---|");
        for (name, f) in names.iter().zip(&figures) {
            if let Some(c) = &f.check {
                row(
                    &mut open,
                    &format!(
                        "| {name} | {:.6e} | {:+.2e} | {:.6e} | {:+.2e} | {} |",
                        c.kinetic,
                        c.kinetic_difference,
                        c.overlap,
                        c.overlap_difference,
                        if c.agrees() { "yes" } else { "NO" }
                    ),
                );
            }
        }
    }
    // Speed against error, scene (b).
    let study_time = if o.quick { 40.0 } else { 160.0 };
    eprintln!("speed against error: scene (b) over {study_time} time units at dt {STUDY_DTS:?}...");
    let study = speed_against_error(&b, study_time, &scratch.join("dt"), has_lmp)?;
    row(&mut open, "");
    row(
        &mut open,
        &format!("Speed against error, scene (b), {study_time} time units from the same state, 1 thread / 1 rank: wall seconds per unit simulated time; grainflow's ledger drift (largest |drift|; LAMMPS books no dissipation, so it has no ledger)"),
    );
    row(&mut open, "");
    row(
        &mut open,
        "| dt | grainflow s per unit time | grainflow ledger drift | grainflow stable | LAMMPS s per unit time | LAMMPS ran |",
    );
    row(&mut open, "|---|---|---|---|---|---|");
    for p in &study {
        row(
            &mut open,
            &format!(
                "| {} | {:.4} | {} | {} | {} | {} |",
                p.dt,
                p.grainflow.wall_per_unit_time,
                p.grainflow
                    .max_abs_drift
                    .map_or("-".into(), |d| format!("{d:.2e}")),
                p.grainflow
                    .unstable
                    .as_deref()
                    .map_or("yes".into(), |e| format!("no: {e}")),
                p.lammps.as_ref().map_or("-".into(), |l| match l {
                    Ok(x) => format!("{x:.4}"),
                    Err(_) => "-".into(),
                }),
                p.lammps.as_ref().map_or("-".into(), |l| match l {
                    Ok(_) => "yes".into(),
                    Err(e) => format!("no: {e}"),
                }),
            ),
        );
    }
    let study_json: Vec<Value> = study
        .iter()
        .map(|p| {
            json!({
                "dt": p.dt,
                "grainflow": p.grainflow,
                "lammps_wall_seconds_per_unit_time": p.lammps.as_ref().and_then(|l| l.as_ref().ok()),
                "lammps_failed": p.lammps.as_ref().and_then(|l| l.as_ref().err()),
            })
        })
        .collect();
    if o.save {
        let lammps_info: Value = match &lmp {
            Ok(p) => json!({
                "executable": p.display().to_string(),
                "version": figures.iter().find_map(|f| f.lammps_version.clone()),
                "mpirun": lammps::mpirun().map(|m| m.display().to_string()),
            }),
            Err(e) => json!({"missing": e}),
        };
        let doc: Value = json!({
            "dt": 0.2,
            "steps": steps,
            "warm_up_steps": warm,
            "lammps": lammps_info,
            "scenes": results,
            "speed_against_error": {"scene": names[1], "simulated_time": study_time, "points": study_json},
        });
        let path = grainflow_testkit::bench::write_result(
            env!("CARGO_MANIFEST_DIR"),
            "versus-lammps",
            o.quick,
            doc,
        )?;
        eprintln!("results written to {}", path.display());
    }
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(all_agree)
}

fn main() {
    match run() {
        Ok(true) => {}
        Ok(false) => {
            eprintln!("error: the engines disagree beyond the tolerances (table above)");
            std::process::exit(1);
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
