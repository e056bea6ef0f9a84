//! The analysis as a frame consumer: steady-state gating, determinism of
//! profiles.json, degenerate frames, error bars and the convergence flag,
//! the dashboard (issue 4 validation item 4 and "Reporting").

mod common;

use common::{analyse, begun, from_frame_zero, sheared_slab, thermo, Owned, Random, Rng};
use grainflow_analyzer::analysis::{Analysis, Settings, StartPolicy, Targets};
use grainflow_analyzer::report::{dashboard, log_line, profiles_json};
use grainflow_analyzer::source::{Consumer, End, SourceStats};
use grainflow_schemas::records::kind;
use grainflow_schemas::{ContactRecord, FrameHeader, GrainRecord, ThermoRecord};

/// A sheared slab (see [`common::sheared_slab`]): radii 0.425..0.575 drawn
/// per grain, density 6/π, no shear offset.
fn frame(index: u64, n: usize, seed: u64) -> Owned {
    let mut rng = Rng::new(seed.wrapping_mul(31).wrapping_add(index));
    sheared_slab(
        index,
        n,
        &mut rng,
        |_, rng| 0.5 * (0.85 + 0.3 * rng.uniform()),
        |r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3) * 6.0 / std::f64::consts::PI,
        0.0,
        0.0,
    )
}

/// Frames every 100 steps, thermo every 50; the ledger is out of balance
/// (Ė = 0.5) until step 2000, balanced after.
fn run(settings: Settings, frames: u64) -> Analysis {
    let mut a = begun(settings, "test-run");
    for k in 0..frames {
        for s in [100 * k, 100 * k + 50] {
            let (p, d) = if s < 2000 { (3.0, 1.0) } else { (1.0, 1.0) };
            a.thermo(&thermo(s, p, d)).unwrap();
        }
        a.frame(&frame(k, 60, 5).frame()).unwrap();
    }
    a.finish(
        &End::Marker {
            step: 100 * frames,
            reason: "completed".into(),
        },
        &SourceStats {
            frames,
            missed: 3,
            ..Default::default()
        },
    )
    .unwrap();
    a
}

#[test]
fn auto_start_waits_for_the_thermo_ledger_and_counts_transient_frames() {
    let mut a = run(Settings::default(), 60);
    let r = a.report();
    assert_eq!(r.frames.received, 60);
    assert_eq!(r.frames.missed, 3, "from finish()");
    // Steady once the 100-step window holds only balanced samples: the
    // thermo records of steps 2000 and 2050, pushed before the frame of
    // step 2000, which is the first one used.
    let from = r.steady.steady_from_step.unwrap();
    assert_eq!(from, 2000, "steady from step {from}");
    assert_eq!(r.frames.transient + r.frames.used, 60);
    assert_eq!(r.frames.used, (6000 - from) / 100);
    assert!(r.steady.steady);
    assert!(r.steady.imbalance_thermo.unwrap().abs() < 1e-12);
}

#[test]
fn explicit_start_policies() {
    let r = run(
        Settings {
            start: StartPolicy::Step(1000),
            ..Settings::default()
        },
        30,
    )
    .report();
    assert_eq!((r.frames.transient, r.frames.used), (10, 20));
    let r = run(
        Settings {
            start: StartPolicy::Frame(25),
            ..Settings::default()
        },
        30,
    )
    .report();
    assert_eq!((r.frames.transient, r.frames.used), (25, 5));
}

#[test]
fn profiles_json_is_deterministic_and_free_of_nan() {
    let settings = from_frame_zero();
    let a = profiles_json(&run(settings, 40).report()).to_string();
    let b = profiles_json(&run(settings, 40).report()).to_string();
    assert_eq!(a, b, "same frames, same bytes");
    assert!(!a.contains("NaN") && !a.contains("inf"));
    let v: serde_json::Value = serde_json::from_str(&a).unwrap();
    let bins = v["bins"].as_array().unwrap();
    assert!(bins.len() > 10);
    for key in [
        "y",
        "phi",
        "u",
        "T",
        "p",
        "sigma",
        "q_y",
        "chi",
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
        "phi_se",
        "mu_se",
    ] {
        assert!(bins[10].get(key).is_some(), "bin lacks {key}");
    }
    let s = &v["summary"];
    for key in [
        "frames_used",
        "frames_missed",
        "frames_transient",
        "steady_from_step",
        "mu_bulk",
        "phi_bulk",
        "I_bulk",
        "residual_rms_bulk",
        "dissipation_total",
        "converged",
        "fits",
        "r",
    ] {
        assert!(s.get(key).is_some(), "summary lacks {key}");
    }
    assert_eq!(s["frames_used"], 40);
    assert!(s["mu_bulk"].as_f64().unwrap() > 0.0);
    // Homogeneous shear: one point at most, marked insufficient.
    assert!(
        s["fits"]["status"].get("InsufficientData").is_some(),
        "{}",
        s["fits"]
    );
}

/// A report adds the frames the error series hold back before it reads
/// them; the results must not depend on when reports were taken. And the
/// dashboard's report, which skips the bins' error bars, must show what
/// the full report shows.
#[test]
fn reports_change_nothing_and_the_dashboard_report_matches_the_full_one() {
    let settings = from_frame_zero();
    let mut once = run(settings, 45);
    // 45 frames with a balanced ledger, a report after every third one
    // (`often`) or none (`plain`).
    let feed = |reports: bool| {
        let mut a = begun(settings, "test-run");
        for k in 0..45u64 {
            for s in [100 * k, 100 * k + 50] {
                a.thermo(&thermo(s, 1.0, 1.0)).unwrap();
            }
            a.frame(&frame(k, 60, 5).frame()).unwrap();
            if reports && k % 3 == 1 {
                let _ = a.report();
            }
        }
        a
    };
    let (mut often, mut plain) = (feed(true), feed(false));
    let (a, b) = (often.report(), plain.report());
    assert!(a
        .profile_errors
        .iter()
        .any(|e| e.packing_fraction.is_some()));
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap(),
        "reports taken along the way changed the result"
    );

    let dash = once.dashboard_report();
    let full = once.report();
    assert!(dash.profile_errors.is_empty());
    assert!(!full.profile_errors.is_empty());
    assert_eq!(log_line(&dash), log_line(&full));
    assert_eq!(dashboard(&dash), dashboard(&full));
    assert_eq!(json(&dash.bulk), json(&full.bulk));
    assert_eq!(json(&dash.coefficients), json(&full.coefficients));
    assert_eq!(json(&dash.steady_state), json(&full.steady_state));
    assert_eq!(dash.points.len(), full.points.len());
    for (d, f) in dash.points.iter().zip(&full.points) {
        assert_eq!(json(&d.coefficient_point()), json(&f.coefficient_point()));
    }
}

/// A value as its JSON text, to compare values holding NaN.
fn json<T: serde::Serialize>(x: &T) -> String {
    serde_json::to_string(x).unwrap()
}

#[test]
fn error_bars_and_convergence() {
    let settings = Settings {
        targets: Targets {
            rel_err_mu: 0.05,
            rel_err_t: 0.05,
            rel_err_residual: 10.0,
            ..Targets::default()
        },
        ..from_frame_zero()
    };
    let mut a = run(settings, 300);
    let r = a.report();
    let mu = r.bulk.friction;
    let (v, se) = (mu.value.unwrap(), mu.se.unwrap());
    eprintln!(
        "mu {v} ± {se}, tau_int {:?}, n_eff {:?}",
        mu.tau_int, mu.n_eff
    );
    // Independent frames: τ_int ≈ ½ (within the blocking estimate's ~25 %).
    let tau = mu.tau_int.unwrap();
    assert!(tau > 0.25 && tau < 1.0, "tau_int {tau}");
    assert!(se > 0.0 && se / v < 0.05, "relative error {}", se / v);
    assert!(
        r.convergence.mu && r.convergence.temperature,
        "{:?}",
        r.convergence
    );
    assert!(a.is_converged());
    // A target of zero is never met.
    let strict = run(
        Settings {
            targets: Targets {
                rel_err_mu: 0.0,
                ..Targets::default()
            },
            ..from_frame_zero()
        },
        50,
    );
    assert!(!strict.is_converged());
    let text = dashboard(&r);
    assert!(
        text.contains("used 300") && text.contains("missed 3"),
        "{text}"
    );
    assert!(text.contains("INSUFFICIENT DATA"), "{text}");
    let line = log_line(&r);
    assert!(!line.contains('\n') && line.contains("used=300"), "{line}");
}

fn degenerate(grains: Vec<GrainRecord>, contacts: Vec<ContactRecord>, index: u64) -> Owned {
    let header = FrameHeader {
        dim: 3,
        frame_index: index,
        step: index,
        box_lengths: [4.0, 6.0, 4.0],
        ..Default::default()
    };
    Owned::new(header, grains, contacts)
}

#[test]
fn degenerate_frames_give_nulls_with_reasons_never_nan() {
    let single = GrainRecord {
        id: 3,
        kind: kind::FREE,
        radius: 0.5,
        mass: 0.5,
        position: [1.0, 2.0, 1.0],
        velocity: [0.1, 0.0, 0.0],
        ..Default::default()
    };
    let frames = vec![
        degenerate(vec![], vec![], 0),
        degenerate(vec![single], vec![], 1),
        degenerate(
            vec![single],
            vec![ContactRecord {
                i: 3,
                j: 99,
                ..Default::default()
            }],
            2,
        ),
        degenerate(vec![], vec![], 3),
    ];
    let mut a = analyse(from_frame_zero(), &frames);
    let r = a.report();
    assert_eq!(
        r.frames.unusable, 1,
        "the empty first frame cannot fix the grid"
    );
    assert_eq!(r.frames.unknown_contacts, 1);
    let text = profiles_json(&a.report()).to_string();
    assert!(!text.contains("NaN"));
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let bins = v["bins"].as_array().unwrap();
    // A single grain at rest relative to itself: T = 0, so Θ, 𝒳 ... are null
    // with a reason; no contacts: p = 0, μ null.
    let b = bins
        .iter()
        .find(|b| !b["T"].is_null())
        .expect("a bin with the grain");
    assert_eq!(b["mu"], serde_json::Value::Null);
    assert_eq!(b["mu_reason"], "p <= 0");
    assert!(b["kappa_reason"].is_string());
    let empty = bins
        .iter()
        .find(|b| b["T"].is_null())
        .expect("an empty bin");
    assert_eq!(empty["T_reason"], "empty bin");
    let _ = dashboard(&r);
    // An analysis that never saw a frame reports too.
    let none = Analysis::new(Settings::default()).report();
    assert!(none.profiles.is_empty() && none.bulk.friction.value.is_none());
    assert!(dashboard(&none).contains("received 0"));
}

/// The thermo-based steady state uses the interval means of the cumulative
/// work and dissipation, not one step's instantaneous values: here the
/// instantaneous fields say "out of balance" (power 3, dissipation 1) all
/// along, while the cumulative ledger balances from step 3000 on (work and
/// dissipation grow at the same rate), so the run is steady from there.
#[test]
fn steady_state_uses_interval_means_of_the_cumulative_ledger() {
    let mut a = begun(Settings::default(), "test-run");
    let (mut work, mut diss) = (0.0, 0.0);
    for k in 0..60u64 {
        for s in [100 * k, 100 * k + 50] {
            let rec = ThermoRecord {
                dim: 3,
                step: s,
                time: 0.2 * s as f64,
                wall_power: 3.0,
                dissipation_rate: 1.0,
                work_bottom: work,
                dissipated_dashpot: diss,
                ..Default::default()
            };
            a.thermo(&rec).unwrap();
            // Over the next 50 steps (time 10): work 10 × 2, dissipation
            // 10 × 1 before step 3000, both 10 × 1 after.
            work += if s < 3000 { 20.0 } else { 10.0 };
            diss += 10.0;
        }
        a.frame(&frame(k, 60, 5).frame()).unwrap();
    }
    let r = a.report();
    let from = r.steady.steady_from_step.expect("became steady");
    assert!((3000..=3100).contains(&from), "steady from step {from}");
    assert!(r.steady.imbalance_thermo.unwrap().abs() < 1e-12);
}
