//! Error bars of the derived per-bin values, the drift test of the
//! convergence flag and the servo-settling condition of the automatic start
//! (issue 4, "Statistical error bars ..."), through [`Analysis`] on
//! synthetic frames.

mod common;

use common::{begun, from_frame_zero, sheared_slab, thermo, MidpointRng, Owned, Random};
use grainflow_analyzer::analysis::{Analysis, Settings, StartPolicy, Targets};
use grainflow_analyzer::report::{dashboard, profiles_json};
use grainflow_analyzer::source::Consumer;

/// A sheared slab (see [`common::sheared_slab`]) of `n` free grains (radii
/// 0.425..0.575 by index, mass `8 r³`) with the tangential contact force
/// offset by `shear_offset`: `μ` is about `0.35 + shear_offset` times a
/// constant. Frames every 100 steps, time 20 a frame.
fn frame(index: u64, n: usize, seed: u64, shear_offset: f64) -> Owned {
    let mut rng = MidpointRng::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ index);
    sheared_slab(
        index,
        n,
        &mut rng,
        // The same radii in every frame: d̄, hence the grid, is the same in
        // every run.
        |i, _| 0.5 * (0.85 + 0.3 * (i as f64 + 0.5) / n as f64),
        |r| 8.0 * r.powi(3),
        shear_offset,
        20.0 * index as f64,
    )
}

fn analysis(settings: Settings) -> Analysis {
    begun(settings, "convergence")
}

/// The scalar bin fields whose `_se` the issue asks for.
const SCALARS: [&str; 22] = [
    "phi",
    "T",
    "p",
    "q_y",
    "q_y_contact",
    "q_y_kinetic",
    "chi",
    "rho",
    "shear_rate",
    "dT_dy",
    "production",
    "diffusion",
    "residual",
    "alpha",
    "kappa",
    "mu",
    "I",
    "Theta",
    "gd_sqrtT",
    "X",
    "K",
    "grad_T_ratio",
];

#[test]
fn every_defined_bin_value_has_an_error_bar_once_32_frames_are_used() {
    // 31 accepted frames: no blocking level has 32 blocks, every `_se` is
    // null. 40 frames: every defined scalar of every bin has a finite,
    // non-negative `_se`; every undefined one is null with a reason and a
    // null `_se`.
    let mut a = analysis(from_frame_zero());
    for k in 0..40 {
        a.frame(&frame(k, 60, 1, 0.0).frame()).unwrap();
        if k == 30 {
            let v = profiles_json(&a.report());
            for b in v["bins"].as_array().unwrap() {
                for key in SCALARS {
                    assert!(b[format!("{key}_se")].is_null(), "{key} at 31 frames");
                }
            }
        }
    }
    let v = profiles_json(&a.report());
    let bins = v["bins"].as_array().unwrap();
    let (mut defined, mut undefined) = (0, 0);
    for b in bins {
        for key in SCALARS {
            let se = &b[format!("{key}_se")];
            if b[key].is_null() {
                assert!(se.is_null(), "{key}: undefined value with an se");
                assert!(b[format!("{key}_reason")].is_string(), "{key}: no reason");
                undefined += 1;
            } else {
                let s = se
                    .as_f64()
                    .unwrap_or_else(|| panic!("{key} = {} has no se at y = {}", b[key], b["y"]));
                assert!(s.is_finite() && s >= 0.0, "{key}_se {s}");
                defined += 1;
            }
        }
    }
    // Vectors and tensors: one error per component, wherever the bin holds
    // grains (u defined).
    let mut components = 0;
    for b in bins.iter().filter(|b| !b["u"][0].is_null()) {
        for (key, n) in [("u", 3), ("sigma", 9), ("sigma_con", 9), ("sigma_kin", 9)] {
            let se = b[format!("{key}_se")].as_array().unwrap();
            assert_eq!(se.len(), n, "{key}_se");
            for (i, x) in se.iter().enumerate() {
                let s = x
                    .as_f64()
                    .unwrap_or_else(|| panic!("{key}[{i}] has no se at y = {}", b["y"]));
                assert!(s.is_finite() && s >= 0.0, "{key}_se[{i}] {s}");
                components += 1;
            }
        }
    }
    eprintln!(
        "{defined} defined values with an se, {undefined} undefined, {components} tensor components with an se"
    );
    assert!(defined > 20 * SCALARS.len(), "{defined}");
    assert!(components > 20 * 30, "{components}");
    // The derived ratios in the bulk have non-zero errors.
    let bulk: Vec<_> = bins.iter().filter(|b| b["bulk"] == true).collect();
    for key in ["alpha", "mu", "I", "Theta", "gd_sqrtT", "X"] {
        assert!(
            bulk.iter()
                .all(|b| b[format!("{key}_se")].as_f64().is_some_and(|s| s > 0.0)),
            "{key}"
        );
    }
}

#[test]
fn derived_error_bars_match_the_scatter_of_independent_runs() {
    // 48 independent runs of 64 frames: for each ratio, the spread of the
    // ensemble value across runs against the mean reported `_se`, pooled
    // over the bulk bins as rms ratios. The delta-method error is
    // first-order; the ratios here have small relative input errors (a few
    // per cent), so it should hold to the statistical precision of the
    // check: the spread of 48 runs is known to ±10 % per bin, pooled over
    // ~10 correlated bins to roughly ±5 %; the se itself to ~15 % per run,
    // averaged over the runs. Asserted: each pooled ratio within 0.75..1.33;
    // measured 0.89 (I) to 1.18 (dT/dy). The grains' radii are the same in
    // every run: d̄ (and the grid) is fixed from the first frame, and a d̄
    // varying by 1 % between runs made the spread of 𝒳 ∝ d̄ 1.33 times its
    // se (the se is that of a run, at its own d̄).
    // κ, 𝒦 and |dT/dy| d̄/T are left out: in homogeneous shear dT/dy is
    // zero up to noise, a denominator (or |·|) the linearisation does not
    // cover.
    let runs = 48;
    let keys = [
        "alpha", "mu", "I", "Theta", "gd_sqrtT", "X", "dT_dy", "chi", "p", "T", "phi",
    ];
    let mut values: Vec<Vec<Vec<f64>>> = Vec::new(); // [run][bin][key]
    let mut ses: Vec<Vec<Vec<f64>>> = Vec::new();
    let mut bulk_bins = Vec::new();
    for run in 0..runs {
        let mut a = analysis(from_frame_zero());
        for k in 0..64 {
            a.frame(&frame(k, 60, 1000 + run, 0.0).frame()).unwrap();
        }
        let v = profiles_json(&a.report());
        let bins = v["bins"].as_array().unwrap();
        if run == 0 {
            bulk_bins = (0..bins.len())
                .filter(|&i| bins[i]["bulk"] == true)
                .collect();
        }
        let get = |i: usize, k: &str| bins[i][k].as_f64().unwrap_or(f64::NAN);
        values.push(
            bulk_bins
                .iter()
                .map(|&i| keys.iter().map(|k| get(i, k)).collect())
                .collect(),
        );
        ses.push(
            bulk_bins
                .iter()
                .map(|&i| keys.iter().map(|k| get(i, &format!("{k}_se"))).collect())
                .collect(),
        );
    }
    for (q, key) in keys.iter().enumerate() {
        let (mut num, mut den) = (0.0, 0.0);
        for b in 0..bulk_bins.len() {
            let xs: Vec<f64> = values.iter().map(|r| r[b][q]).collect();
            let m = xs.iter().sum::<f64>() / runs as f64;
            let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (runs - 1) as f64;
            let se = ses.iter().map(|r| r[b][q]).sum::<f64>() / runs as f64;
            num += var;
            den += se * se;
        }
        let ratio = (num / den).sqrt();
        eprintln!(
            "{key}: spread / se = {ratio:.3} over {} bulk bins",
            bulk_bins.len()
        );
        assert!((0.75..1.33).contains(&ratio), "{key}: {ratio}");
    }
}

/// Runs `frames` frames whose tangential contact force is offset by
/// `offset(k)`, with generous targets for T and R so that μ decides.
fn run_offsets(frames: u64, offset: impl Fn(u64) -> f64) -> Analysis {
    let mut a = analysis(Settings {
        targets: Targets {
            rel_err_mu: 0.05,
            rel_err_t: 0.05,
            rel_err_residual: 10.0,
            ..Targets::default()
        },
        ..from_frame_zero()
    });
    for k in 0..frames {
        a.frame(&frame(k, 60, 7, offset(k)).frame()).unwrap();
    }
    a
}

#[test]
fn a_drifting_friction_is_not_converged_though_its_error_is_under_target() {
    // μ grows linearly by ~10 % over 256 frames: its blocking error stays
    // under the 5 % target (measured below), but the second half's mean is
    // many combined errors above the first's, so the run is not stationary
    // and not converged. The same frames without the trend converge.
    let n = 256;
    let trend = run_offsets(n, |k| 0.04 * k as f64 / n as f64).report();
    let c = trend.convergence;
    eprintln!(
        "trend: μ {:?} ± {:?}, rel err {:?}, drift z μ {:?} T {:?} R {:?}",
        trend.bulk.friction.value,
        trend.bulk.friction.se,
        c.rel_err_mu,
        c.drift_mu,
        c.drift_t,
        c.drift_residual
    );
    assert!(c.mu && c.temperature && c.residual, "{c:?}");
    assert!(c.drift_mu.unwrap() > c.targets.drift_z, "{c:?}");
    assert!(!c.stationary && !c.converged, "{c:?}");
    let text = dashboard(&trend);
    assert!(
        text.contains("drifting") && text.contains("not converged"),
        "{text}"
    );

    let flat = run_offsets(n, |_| 0.0).report();
    let c = flat.convergence;
    eprintln!(
        "flat: drift z μ {:?} T {:?} R {:?}",
        c.drift_mu, c.drift_t, c.drift_residual
    );
    assert!(c.stationary && c.converged, "{c:?}");
    assert!(dashboard(&flat).contains("stationary"));
}

#[test]
fn a_stationary_correlated_friction_converges() {
    // The frames' shear force follows an AR(1) process in the frame index
    // (ρ = 0.8, τ_int = 4.5 frames of that part, amplitude 0.02 ≈ 6 % of
    // the tangential force): the error bars widen with τ_int, but 1024
    // frames meet the 5 % target and the halves agree, so the run is
    // converged. (With 512 frames the halves can be blocked only up to
    // blocks of 8 frames, short against the correlation, and |z| came out
    // 3.09: too few frames to tell stationarity, reported as not
    // stationary.)
    let mut rng = MidpointRng::new(31);
    let rho: f64 = 0.8;
    let mut x = 0.0;
    let ar: Vec<f64> = (0..1024)
        .map(|_| {
            x = rho * x + (1.0 - rho * rho).sqrt() * rng.normal();
            0.02 * x
        })
        .collect();
    let r = run_offsets(1024, |k| ar[k as usize]).report();
    let c = r.convergence;
    let mu = r.bulk.friction;
    eprintln!(
        "AR(1): μ {:?} ± {:?}, τ_int {:?}, drift z μ {:?} T {:?} R {:?}",
        mu.value, mu.se, mu.tau_int, c.drift_mu, c.drift_t, c.drift_residual
    );
    assert!(
        mu.tau_int.unwrap() > 1.5,
        "correlated frames: {:?}",
        mu.tau_int
    );
    assert!(c.stationary && c.converged, "{c:?}");
}

/// Frames whose headers carry a servo (simulator/README.md, Scenes, γ_sc = 10, target force
/// `P A` = 1e-3 on the 6 × 6 plates) with a gap relaxing as `12 + δ e^{−t/τ}`, τ = 20 000 steps,
/// δ = −0.15; balanced thermo records from step 0, every 50 steps.
fn run_servo(settings: Settings, frames: u64) -> Analysis {
    let (gamma, target, dt, tau, delta) = (10.0, 1e-3, 0.2, 2e4, -0.15);
    let p = target / 36.0;
    let mut a = analysis(settings);
    for k in 0..frames {
        for s in [100 * k, 100 * k + 50] {
            a.thermo(&thermo(s, 1.0, 1.0)).unwrap();
        }
        let mut f = frame(k, 30, 3, 0.0);
        let step = 100 * k;
        let e = (-(step as f64) / tau).exp();
        let v = -delta * e / (tau * dt);
        f.header.time = step as f64 * dt;
        f.header.plate_gap = 12.0 + delta * e;
        f.header.pressure = p;
        f.header.top_velocity = [0.0, v, 0.0];
        f.header.top_force = [0.0, target + gamma * v, 0.0];
        a.frame(&f.frame()).unwrap();
    }
    a
}

#[test]
fn auto_start_waits_for_a_relaxing_servo() {
    // The ledger is balanced from the start (analyzer/README.md, Steady state alone would accept
    // from step 100), but the gap dilates and the mean top-plate pressure
    // over the trailing 10 000 steps is 0.4865 e^{−s/τ} above P: under 10 % from step 31 700
    // (stats::steady's unit test solves it), so with the frame of step 31 700
    // pushed the frame of step 31 800 is the first one used.
    let r = run_servo(Settings::default(), 400).report();
    assert_eq!(r.steady.steady_from_step, Some(31_800), "{:?}", r.steady);
    assert_eq!(r.frames.transient, 318);
    assert!(r.steady.servo_settled);
    let m = r.steady.servo_mismatch.unwrap();
    assert!(m > 0.0 && m < 0.1, "{m}");
    // Without the servo condition (an enormous tolerance over a 1-step
    // window) the ledger decides: steady from step 100 on, and the servo's
    // window spans a step once two frames are in, so from step 200.
    let loose = run_servo(
        Settings {
            servo_tolerance: 1e9,
            servo_window_steps: 1,
            ..Settings::default()
        },
        400,
    )
    .report();
    assert_eq!(loose.steady.steady_from_step, Some(200));
    // Explicit starts ignore the servo.
    let step = run_servo(
        Settings {
            start: StartPolicy::Step(500),
            ..Settings::default()
        },
        40,
    )
    .report();
    assert_eq!(step.steady.steady_from_step, Some(500));
    // While settling, the dashboard says so.
    let early = run_servo(Settings::default(), 200).report();
    assert!(!early.steady.servo_settled && !early.steady.steady);
    assert!(dashboard(&early).contains("(settling)"));
}
