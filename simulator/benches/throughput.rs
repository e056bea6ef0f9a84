//! Throughput benchmark of the simulator: figures, not tests.
//!
//! Run with `cargo bench -p grainflow-sim --bench throughput` (add
//! `-- --quick` or set `GRAINFLOW_BENCH_QUICK=1` for small cells: a quick
//! look, not the reported figures; `-- --cache-dir DIR` for the packing
//! cache, default as for `grainflow-sim run`; `-- --no-save` to write no file).
//!
//! 1. Grain-steps per second (all grains, plates included, as LAMMPS counts
//!    atoms) of dense sheared cells: 3D with 8 000 and 32 000 free grains, a 2D
//!    cell of 8 000, a frictionless 3D variant and a 3D variant with gravity
//!    (what friction and gravity cost), each at 1 and 2 threads, after a
//!    shear warm-up. The 32 000 cell is the 8 000 cell tiled 2 × 2 in
//!    x and z (a periodic packing tiles exactly), which saves its preparation.
//! 2. Speed against error: the SI settling test at `dt` ∈ {0.8, 0.4, 0.2, 0.1},
//!    its ledger drift and the wall time per unit simulated time.
//!
//! The tables go to stdout (Markdown); the same figures are written as JSON
//! to `simulator/benches/results/throughput-<UTC date and time>[-quick].json`.

use grainflow_sim::math::{D2, D3};
use grainflow_sim::packing::cell;
use grainflow_sim::setup::{gravity_vector, Setup};
use grainflow_sim::system::System;
use grainflow_testkit::bench::row;
use grainflow_testkit::sim::{cell_params, settling_drift, sheared_setup, tile};
use serde_json::{json, Value};
use std::time::Instant;

/// Grain-steps per second, contacts per grain and rebuilds per step of
/// `steps` steps after `warm` warm-up steps.
fn measure<D: grainflow_sim::math::Dim>(
    setup: &Setup<D>,
    threads: usize,
    warm: u64,
    steps: u64,
) -> Result<(f64, f64, f64), String> {
    let mut s = System::new(setup, threads).map_err(|e| e.to_string())?;
    s.advance(warm, |_| {}).map_err(|e| e.to_string())?;
    let t = Instant::now();
    let r0 = s.rebuilds;
    s.advance(steps, |_| {}).map_err(|e| e.to_string())?;
    let el = t.elapsed().as_secs_f64();
    Ok((
        steps as f64 * s.len() as f64 / el,
        s.contact_count() as f64 / s.len() as f64,
        (s.rebuilds - r0) as f64 / steps as f64,
    ))
}

fn run() -> Result<(), String> {
    let o = grainflow_testkit::bench::sim_bench_options()?;
    let (n3, l3, n2, l2, warm, steps) = if o.quick {
        (1000, 8.0, 1000, 60.0, 200, 300)
    } else {
        (8000, 20.0, 8000, 200.0, 2000, 2000)
    };
    let cache = o.cache.as_deref();
    eprintln!("preparing cells (cached after the first run)...");
    let c3 = cell::<D3>(&cell_params(3, vec![l3, l3], n3), cache, 2)?;
    let c3big = tile(&c3, 2, 2);
    let c2 = cell::<D2>(&cell_params(2, vec![l2], n2), cache, 2)?;
    let mut open = true;
    row(
        &mut open,
        "| case | grains (all) | contacts/grain | threads | grain-steps/s | per core | speed-up |",
    );
    row(&mut open, "|---|---|---|---|---|---|---|");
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
    let mut throughput = Vec::new();
    for (name, f) in &cases {
        let mut base = 0.0;
        for t in [1usize, 2] {
            let (rate, cpg, rebuilds, n) = f(t)?;
            if t == 1 {
                base = rate;
            }
            row(
                &mut open,
                &format!(
                    "| {name} | {n} | {cpg:.2} | {t} | {rate:.3e} | {:.3e} | {:.2} |",
                    rate / t as f64,
                    rate / base
                ),
            );
            throughput.push(json!({
                "case": name,
                "grains": n,
                "threads": t,
                "contacts_per_grain": cpg,
                "rebuilds_per_step": rebuilds,
                "grain_steps_per_second": rate,
                "per_core": rate / t as f64,
                "speed_up": rate / base,
            }));
        }
    }
    row(&mut open, "");
    row(
        &mut open,
        "Speed against error: SI settling test (200 grains, g = 1e-7, t = 5e4)",
    );
    row(&mut open, "");
    row(
        &mut open,
        "| dt | ledger drift | observed order | wall s per unit time |",
    );
    row(&mut open, "|---|---|---|---|");
    let mut prev: Option<(f64, f64)> = None;
    let mut settling = Vec::new();
    for dt in [0.8, 0.4, 0.2, 0.1] {
        let (drift, wall_per_time) = settling_drift(dt, 5e4)?;
        let order = prev.map(|(pd, pdt)| (pd.abs() / drift.abs()).ln() / (pdt / dt).ln());
        row(
            &mut open,
            &format!(
                "| {dt} | {drift:.3e} | {} | {wall_per_time:.3e} |",
                order.map_or("-".to_string(), |o| format!("{o:.2}"))
            ),
        );
        settling.push(json!({
            "dt": dt,
            "ledger_drift": drift,
            "observed_order": order,
            "wall_seconds_per_unit_time": wall_per_time,
        }));
        prev = Some((drift, dt));
    }
    if o.save {
        let figures: Value = json!({
            "throughput": throughput,
            "settling": settling,
        });
        let path = grainflow_testkit::bench::write_result(
            env!("CARGO_MANIFEST_DIR"),
            "throughput",
            o.quick,
            figures,
        )?;
        eprintln!("results written to {}", path.display());
    }
    Ok(())
}

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
