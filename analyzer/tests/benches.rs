//! The benchmarks' own tests (a `harness = false` bench has no test
//! runner): their modules compiled here, so that the unit tests inside them
//! run, and the checks the workspace's CLI tests made of the former
//! `bench-analysis` and `bench-transport` subcommands: bad options are
//! errors naming the option, and the analysis bench's rows are consistent.

// Both benches load their shared `common` module.
#![allow(clippy::duplicate_mod)]

#[path = "../benches/analysis.rs"]
mod analysis;
#[path = "../benches/transport/main.rs"]
mod transport;

use clap::Parser;

/// Regression (once `grainflow-analyze bench-*`): `Duration::from_secs_f64`
/// on unchecked values panicked; a benchmark's rate must be positive. Now
/// each is an error naming the option, before anything runs.
#[test]
fn bad_options_are_errors_naming_the_option() {
    for (args, option) in [
        (&["--timeout", "1e30"][..], "--timeout"),
        (&["--pause-ms", "nan"], "--pause-ms"),
        (&["--idle-seconds=-1"], "--idle-seconds"),
    ] {
        let a = transport::TransportBenchArgs::try_parse_from(
            std::iter::once("transport").chain(args.iter().copied()),
        )
        .unwrap_or_else(|e| panic!("{args:?}: {e}"));
        let e = format!("{:#}", transport::transport(&a).unwrap_err());
        assert!(e.contains(option), "{args:?}: {e}");
    }
    for rate in [0.0, f64::NAN, -4e6] {
        let e = format!("{:#}", analysis::rows(true, rate).unwrap_err());
        assert!(e.contains("--sim-rate"), "{rate}: {e}");
    }
    let a = analysis::AnalysisBenchArgs::try_parse_from(["analysis", "--sim-rate=-4e6", "--bench"])
        .unwrap();
    assert!(a.bench && a.sim_rate == -4e6);
}

/// The quick analysis bench's rows describe the frames it timed: the
/// synthetic frames' sizes (about 2 000 and 30 000 grains, three contacts
/// a grain less the top layer's +y ones), rates that are the record counts
/// over the time per frame, and the phase breakdown in the same units: its
/// phases, none negative, add up to the frame's time. No figure is
/// compared with a speed.
#[test]
fn analysis_rows_are_consistent() {
    let rows = analysis::rows(true, analysis::SIM_GRAIN_STEPS_PER_CORE).unwrap();
    let tables = analysis::tables(&rows, analysis::SIM_GRAIN_STEPS_PER_CORE);
    assert!(tables.contains("where a frame's time goes"), "{tables}");
    let rows = serde_json::to_value(&rows).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2, "{rows:?}");
    for (row, n) in rows.iter().zip([2000.0, 30000.0]) {
        let f = |k: &str| row[k].as_f64().unwrap_or_else(|| panic!("{k} in {row}"));
        let (grains, contacts, ms) = (f("grains"), f("contacts"), f("ms_per_frame"));
        assert!((grains / n - 1.0).abs() < 0.1, "{row}");
        assert!(contacts > 2.5 * grains && contacts < 3.0 * grains, "{row}");
        let rel = |x: f64, y: f64| (x / y - 1.0).abs() < 1e-9;
        assert!(rel(f("grain_records_per_s"), grains / (1e-3 * ms)), "{row}");
        assert!(
            rel(f("contact_records_per_s"), contacts / (1e-3 * ms)),
            "{row}"
        );
        let p = &row["phases"];
        let g = |k: &str| p[k].as_f64().unwrap_or_else(|| panic!("{k} in {p}"));
        let per_grain = g("pre_pass_ns_per_grain")
            + g("contacts_ns_per_contact") * contacts / grains
            + g("moments_ns_per_grain")
            + g("rest_ns_per_grain")
            + g("outside_ns_per_grain");
        assert!(
            rel(per_grain, 1e6 * ms / grains),
            "{per_grain} ns against {row}"
        );
        // Each phase is timed inside the frame's time: none is negative,
        // so neither is the remainder outside the ensemble.
        for k in [
            "pre_pass_ns_per_grain",
            "contacts_ns_per_contact",
            "moments_ns_per_grain",
            "rest_ns_per_grain",
            "outside_ns_per_grain",
        ] {
            assert!(g(k) >= 0.0, "{k} in {p}");
        }
        // d̄ ≈ 0.95, spacing d̄/2, radii up to 0.5: 8 rows of 64 moments.
        assert_eq!(p["accumulation_multiply_adds_per_grain"], 512, "{p}");
        for k in [
            "accumulation_floor_ns_per_grain",
            "accumulation_at_peak_ns_per_grain",
        ] {
            assert!(g(k) > 0.0 && g(k).is_finite(), "{k} in {p}");
        }
    }
}
