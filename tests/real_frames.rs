//! The analyzer on real simulator frames of a steady 3D simple shear (issue
//! 4, validation item 3): the quickstart scene (1427 grains, P = 1e−5,
//! I ≈ 1e−2) for 100 000 steps through the launcher, frames every 100 steps.
//! Each identity compares the coarse-grained fields with a quantity the
//! analyzer does not derive from the grain records: the plates' forces from
//! the frame headers (same frames) and the simulator's own dissipation rate
//! and wall power from the thermo ledger (same accepted interval).

mod common;

use common::procs::*;
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
#[ignore = "slow group: cargo test --release --workspace -- --ignored"]
fn steady_simple_shear_identities_on_real_frames() {
    let dir = scratch("real-frames").join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_grainflow"))
        .env("GRAINFLOW_CACHE", cache_dir())
        .arg("launch")
        .arg(root().join("tests/launch/steady_shear.toml"))
        .arg("--run-dir")
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    assert_eq!(
        wait(&mut child, "launcher", Duration::from_secs(900)),
        0,
        "{}",
        text(&dir.join("analyzer.log"))
    );
    let r: serde_json::Value = serde_json::from_str(&text(&dir.join("report.json"))).unwrap();
    let bulk: Vec<&serde_json::Value> = r["profiles"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| b["bulk"] == true)
        .collect();
    assert!(bulk.len() >= 8, "{} bulk bins", bulk.len());
    let comp = |k: usize| -> Vec<f64> {
        bulk.iter()
            .map(|b| b["stress"][k].as_f64().unwrap())
            .collect()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (sxy, syy) = (comp(1), comp(4));
    let (mxy, myy) = (mean(&sxy), mean(&syy));
    let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} missing"));
    let (pxy, pyy) = (f("plate_stress_xy"), f("plate_stress_yy"));
    let chi = f("dissipation_total");
    let chi_sim = f("dissipation_rate_thermo");
    let wall = f("wall_power_thermo");
    let spread = sxy
        .iter()
        .map(|x| (x / mxy - 1.0).abs())
        .fold(0.0, f64::max);
    let rel = |a: f64, b: f64| (a / b - 1.0).abs();
    println!(
        "frames used {}, steady from step {}",
        r["frames"]["used"], r["steady"]["steady_from_step"]
    );
    println!(
        "σ_xy bulk {mxy:.5e}, spread {spread:.4}, bottom plate {pxy:.5e} ({:+.4})",
        mxy / pxy - 1.0
    );
    println!(
        "σ_yy bulk {myy:.5e}, top plate {pyy:.5e} ({:+.4})",
        myy / pyy - 1.0
    );
    println!(
        "∫χ {chi:.5e}, simulator {chi_sim:.5e} ({:+.4}), wall power {wall:.5e} ({:+.4})",
        chi / chi_sim - 1.0,
        wall / chi_sim - 1.0
    );
    let rr = r["bulk"]["residual_ratio_rms"].as_f64().unwrap();
    println!("bulk |R|/χ rms {rr:.4}");
    assert!(r["frames"]["used"].as_u64().unwrap() > 500);
    // Tolerances of the issue (validation item 3).
    assert!(rel(chi, chi_sim) < 0.01, "∫χ against the simulator's rate");
    assert!(spread < 0.03, "σ_xy uniform within 3 %");
    assert!(rel(mxy, pxy) < 0.02, "σ_xy against the bottom plate");
    assert!(rel(myy, pyy) < 0.02, "σ_yy against the top plate");
    assert!(rel(wall, chi_sim) < 0.03, "wall power against dissipation");
    assert!(rr < 0.1, "bulk |R|/χ");
    // 𝒳 = μ² g d̄/√T where D ≈ 0. From the definitions (g = γ̇/μ,
    // μ = σ_xy/p, 𝒳 = χ d̄/(p√T)), 𝒳 / (μ² g d̄/√T) = χ/(σ_xy γ̇) exactly,
    // and σ_xy γ̇ is the production P up to the σ_yy, σ_zy terms of the
    // (near zero) mean u_y, u_z gradients: so the identity holds to
    // (χ − P)/P = (D − R)/P. Check the exact relation, recomputed here from
    // the reported stress and shear rate, in every bulk bin, and count the
    // bins where D ≈ 0.
    let mut checked = 0;
    let mut near = 0;
    for b in &bulk {
        let v = |k: &str| {
            b[k].as_f64()
                .unwrap_or_else(|| panic!("bulk bin without {k}: {b}"))
        };
        let (x, mu, g, c) = (
            v("dissipation_scaled"),
            v("friction"),
            v("fluidity_scaled"),
            v("dissipation"),
        );
        let sxy_gd = b["stress"][1].as_f64().unwrap() * v("shear_rate");
        let pred = mu * mu * g;
        assert!(
            rel(x / pred, c / sxy_gd) < 1e-9,
            "𝒳/(μ² g) = χ/(σ_xy γ̇): {x} {pred} {c} {sxy_gd}"
        );
        checked += 1;
        if (v("diffusion") / c).abs() < 0.05 {
            near += 1;
        }
    }
    assert_eq!(checked, bulk.len());
    println!(
        "𝒳 = μ² g d̄/√T · χ/(σ_xy γ̇) exact in {checked} bulk bins; {near} of them have |D|/χ < 0.05"
    );
}
