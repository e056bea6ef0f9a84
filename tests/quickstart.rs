//! The embedded quickstart (`cargo run --release`, i.e. `grainflow` without
//! arguments) end to end: 3D shear with gravity, the coefficients fitted
//! live to the run's own bins against the launch file's reference point,
//! shown on the dashboard (its log line when stderr is not a terminal).
//! Slow group: about 1.5–3 minutes here (`cargo test --release -- --ignored`).

mod common;

use common::procs::*;
use std::process::Stdio;
use std::time::Duration;

#[test]
#[ignore = "slow: the whole quickstart, 600 000 steps"]
fn the_quickstart_shows_live_coefficients() {
    let cwd = scratch("quickstart-e2e");
    let mut child = grainflow()
        .current_dir(&cwd)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let code = wait(&mut child, "quickstart", Duration::from_secs(1200));
    assert_eq!(code, 0);
    let runs: Vec<_> = std::fs::read_dir(cwd.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    let run = &runs[0];
    assert!(run
        .file_name()
        .unwrap()
        .to_string_lossy()
        .starts_with("quickstart-"));
    // The dashboard's last refresh (the log line: stderr was not a
    // terminal) shows the coefficients with their errors and where the
    // reference came from.
    let log = text(&run.join("analyzer.log"));
    let last = log
        .lines()
        .rfind(|l| l.starts_with("step="))
        .expect("a dashboard line");
    let coeffs = last.split("coeffs: ").nth(1).expect("a coefficients field");
    assert!(coeffs.contains("(ref given (--mu0/--phi0))"), "{coeffs}");
    for m in ["m_X ", "m_K ", "m_μ ", "m_g "] {
        let value = coeffs
            .split(m)
            .nth(1)
            .unwrap_or_else(|| panic!("{m}: {coeffs}"));
        let number: String = value
            .chars()
            .take_while(|c| c.is_ascii_digit() || "-.e".contains(*c))
            .collect();
        assert!(
            number.parse::<f64>().is_ok_and(f64::is_finite)
                && value[number.len()..].starts_with('±'),
            "{m} has no value with an error bar: {coeffs}"
        );
    }
    assert!(
        coeffs.starts_with("r ") && !coeffs.starts_with("r —"),
        "{coeffs}"
    );
    // The same in profiles.json: the given reference, all four fits.
    let p = json(&run.join("profiles.json"));
    let fits = &p["summary"]["fits"];
    assert_eq!(
        fits["reference"]["source"], "given (--mu0/--phi0)",
        "{fits}"
    );
    assert_eq!(fits["mu0"], 0.314);
    assert_eq!(fits["status"], "Ok", "{fits}");
    assert!(fits["n_points"].as_u64().unwrap() >= 5, "{fits}");
}
