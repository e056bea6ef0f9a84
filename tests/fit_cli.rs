//! Fits across runs and the given reference, as a user runs them (real
//! processes): profiles.json's `points` of real tiny runs against the bins
//! and bulk values they come from; `grainflow-analyze fit` on synthetic
//! profiles.json files against a direct fit of the same points; non-steady
//! runs excluded; bad input named; `replay --mu0/--phi0` and `--reference
//! table.json` reported as the fits' reference (analyzer/README.md, Fits
//! across runs).

mod common;

use common::procs::{bin, run_id, scratch, small_scene, spawn_analyzer, spawn_sim, wait};
use grainflow_analyzer::fit::coefficients::{
    fit_coefficients, CoefficientPoint, FitSettings, ResidualFilter,
};
use grainflow_testkit::recordings::tiny_recording;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

const T: Duration = Duration::from_secs(180);

fn read_json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

fn analyze(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new("timeout")
        .arg("120")
        .arg(bin("grainflow-analyze"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("running grainflow-analyze");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Runs the small scene (its text edited by `edit`) for 500 steps, a frame
/// every 5, with the analyzer accepting every frame; its profiles.json.
fn tiny_run(name: &str, edit: impl Fn(String) -> String) -> Value {
    let dir = scratch(&format!("fit-run-{name}"));
    let scene = dir.join("scene.toml");
    std::fs::write(
        &scene,
        edit(std::fs::read_to_string(small_scene()).unwrap()),
    )
    .unwrap();
    let run = run_id(&format!("fit-{name}"));
    let out = dir.join("out");
    let mut an = spawn_analyzer(
        &run,
        &dir,
        &[
            "--quiet",
            "--start",
            "frame:0",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    std::thread::sleep(Duration::from_millis(300));
    let mut sim = spawn_sim(&scene, &run, &dir, &["--frames-every", "5"]);
    assert_eq!(wait(&mut sim, "simulator", T), 0);
    assert_eq!(wait(&mut an, "analyzer", T), 0);
    read_json(&out.join("profiles.json"))
}

fn close(a: &Value, b: Option<f64>, what: &str) {
    match (a.as_f64(), b) {
        (Some(x), Some(y)) => assert!(
            (x - y).abs() <= 1e-12 * y.abs().max(1e-300),
            "{what}: {x} vs {y}"
        ),
        (None, None) => {}
        (x, y) => panic!("{what}: {x:?} vs {y:?}"),
    }
}

/// The point keys and the bin keys they copy.
const SAME_AS_BIN: [&str; 9] = [
    "phi",
    "I",
    "alpha",
    "gd_sqrtT",
    "X",
    "K",
    "mu",
    "Theta",
    "grad_T_ratio",
];

#[test]
fn points_of_real_runs_agree_with_their_bins_and_bulk() {
    // Homogeneous simple shear: one point, the bulk values.
    let h = tiny_run("homogeneous", |s| s);
    let s = &h["summary"];
    assert_eq!(s["family"], "simple-shear");
    assert_eq!(s["homogeneous"], true);
    let pts = h["points"].as_array().unwrap();
    assert_eq!(pts.len(), 1, "{pts:?}");
    let p = &pts[0];
    assert_eq!(p["y"], Value::Null);
    assert_eq!(p["homogeneous"], true);
    // No gradients, no diffusion: α is 0 by homogeneity (the paper's
    // α₁ = 0.0), whatever the sampled bulk D.
    assert_eq!(p["alpha"], 0.0);
    for (key, bulk) in [
        ("phi", "phi_bulk"),
        ("mu", "mu_bulk"),
        ("I", "I_bulk"),
        ("Theta", "Theta_bulk"),
    ] {
        close(&p[key], s[bulk].as_f64(), key);
        close(
            &p[format!("{key}_se")],
            s[format!("{bulk}_se")].as_f64(),
            key,
        );
    }
    let chi = s["chi_bulk"].as_f64().unwrap();
    close(
        &p["R_chi"],
        Some(s["residual_bulk"].as_f64().unwrap().abs() / chi),
        "R_chi",
    );
    close(
        &p["R_chi_se"],
        s["residual_bulk_se"].as_f64().map(|e| e / chi),
        "R_chi_se",
    );
    // The closed budget's ratio: the bulk bins' mean R + D^spin over χ.
    let closed: Vec<f64> = h["bins"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| b["bulk"] == true)
        .map(|b| b["residual_closed"].as_f64().unwrap())
        .collect();
    let mean_closed = closed.iter().sum::<f64>() / closed.len() as f64;
    close(
        &p["R_closed_chi"],
        Some(mean_closed.abs() / chi),
        "R_closed_chi",
    );
    // The verdict has its three criteria with their figures.
    let v = &s["steady_state"];
    for c in ["stationary", "residual", "pressure"] {
        assert!(
            v[c]["holds"].is_boolean() && v[c]["limit"].is_number(),
            "{v}"
        );
    }
    // The residual criterion is on the budget closed with the spin flux;
    // the paper's rms is beside it.
    assert_eq!(v["residual"]["value"], s["residual_closed_rms_bulk"]);
    assert_eq!(v["paper_residual"], s["residual_rms_bulk"]);
    assert_eq!(v["pressure"]["limit"], 0.05);
    assert_eq!(
        v["holds"].as_bool().unwrap(),
        ["stationary", "residual", "pressure"]
            .iter()
            .all(|c| v[c]["holds"] == true)
    );

    // Shear with gravity along −y: one point per inside-gap bin with its
    // fit inputs defined, the bin's values and errors.
    let g = tiny_run("gravity", |s| s.replace("gravity = 0.0", "gravity = 1e-6"));
    assert_eq!(g["summary"]["family"], "shear-gravity");
    let bins: Vec<&Value> = g["bins"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| {
            b["inside_gap"] == true
                && [
                    "I",
                    "alpha",
                    "residual",
                    "residual_closed",
                    "gd_sqrtT",
                    "X",
                    "grad_T_ratio",
                    "mu",
                ]
                .iter()
                .all(|k| b[k].is_number())
        })
        .collect();
    let pts = g["points"].as_array().unwrap();
    assert!(!pts.is_empty());
    assert_eq!(pts.len(), bins.len());
    for (p, b) in pts.iter().zip(&bins) {
        assert_eq!(p["y"], b["y"]);
        assert_eq!(p["homogeneous"], false);
        for key in SAME_AS_BIN {
            close(&p[key], b[key].as_f64(), key);
            let se = format!("{key}_se");
            close(&p[&se], b[&se].as_f64(), &se);
        }
        let chi = b["chi"].as_f64().unwrap();
        close(
            &p["R_chi"],
            Some((b["residual"].as_f64().unwrap() / chi).abs()),
            "R_chi",
        );
        close(
            &p["R_chi_se"],
            b["residual_se"].as_f64().map(|e| e / chi),
            "R_chi_se",
        );
        close(
            &p["R_closed_chi"],
            Some((b["residual_closed"].as_f64().unwrap() / chi).abs()),
            "R_closed_chi",
        );
        close(
            &p["R_closed_chi_se"],
            b["residual_closed_se"].as_f64().map(|e| e / chi),
            "R_closed_chi_se",
        );
    }
    println!(
        "tiny runs: homogeneous 1 point, shear-gravity {} points; verdicts {} / {}",
        pts.len(),
        v["why_not"],
        g["summary"]["steady_state"]["why_not"]
    );
}

// ---- fit on synthetic profiles.json ---------------------------------------

const PHI0: f64 = 0.611;
const MU0: f64 = 0.32;
const M: [f64; 4] = [33.4, 37.6, 39.4, 12.3];
const F0: [f64; 4] = [0.8, 1.5, 2.0, MU0];

/// `f_k(φ)` on the line with `f(φ₀) = F0[k]` and slope `m_k`, plus `noise`.
fn law(k: usize, phi: f64, noise: f64) -> f64 {
    let b = -M[k] * F0[k] / PHI0;
    F0[k] + b * (phi - PHI0) + noise
}

/// A point of profiles.json and the same point for the library's fit.
fn point(phi: f64, alpha: f64, i: f64, homogeneous: bool, j: usize) -> (Value, CoefficientPoint) {
    // Deterministic "noise" so that the jackknife errors are not zero.
    let n = |k: usize| 0.01 * F0[k] * (((j * 7 + k * 3) % 11) as f64 - 5.0) / 5.0;
    let c = CoefficientPoint {
        phi,
        inertial_number: i,
        relative_diffusion: alpha,
        // Every fifth heterogeneous point is not steady by the paper's
        // budget but steady when it is closed (the filters must differ).
        residual_ratio: if !homogeneous && j.is_multiple_of(5) {
            0.2
        } else {
            0.03
        },
        closed_residual_ratio: 0.02,
        fluidity_scaled: law(0, phi, n(0)),
        dissipation_scaled: law(1, phi, n(1)),
        conductivity_scaled: Some(law(2, phi, n(2))),
        temperature_gradient_ratio: 0.2,
        mu: if homogeneous { MU0 } else { law(3, phi, n(3)) },
        homogeneous,
    };
    let v = json!({
        "y": if homogeneous { Value::Null } else { json!(j as f64 * 0.5) },
        "phi": c.phi, "phi_se": 1e-4,
        "I": c.inertial_number, "I_se": null,
        "alpha": c.relative_diffusion, "alpha_se": 0.01,
        "R_chi": c.residual_ratio, "R_chi_se": 0.01,
        "R_closed_chi": c.closed_residual_ratio, "R_closed_chi_se": 0.01,
        "gd_sqrtT": c.fluidity_scaled, "gd_sqrtT_se": 0.01,
        "X": c.dissipation_scaled, "X_se": 0.01,
        "K": c.conductivity_scaled, "K_se": 0.1,
        "mu": c.mu, "mu_se": 0.001,
        "Theta": 0.01, "Theta_se": null,
        "grad_T_ratio": c.temperature_gradient_ratio, "grad_T_ratio_se": null,
        "homogeneous": homogeneous,
    });
    (v, c)
}

/// Writes `dir/name/profiles.json`.
fn profiles(
    dir: &Path,
    name: &str,
    dim: u32,
    family: &str,
    steady: bool,
    points: &[Value],
) -> PathBuf {
    let d = dir.join(name);
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("profiles.json");
    let doc = json!({
        "bins": [],
        "points": points,
        "summary": {
            "dim": dim,
            "family": family,
            "converged": steady,
            "steady_state": {
                "holds": steady,
                "why_not": if steady { Value::Null } else { json!("drifting (largest |z| 9.00 >= 3)") },
            },
        },
    });
    std::fs::write(&p, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    p
}

/// Three steady runs (a low-I homogeneous shear, two with gravity) and a
/// chute that is not steady; the points the fit must see.
fn synthetic_runs(dir: &Path) -> (Vec<PathBuf>, Vec<CoefficientPoint>) {
    let mut direct = Vec::new();
    let (hv, hc) = point(PHI0, 0.0, 1e-4, true, 0);
    direct.push(hc);
    let mut files = vec![profiles(dir, "shear-low", 3, "simple-shear", true, &[hv])];
    for (k, name) in ["gravity-a", "gravity-b"].iter().enumerate() {
        let mut pts = Vec::new();
        for j in 0..15 {
            let phi = 0.612 + 0.0013 * j as f64 + 0.0004 * k as f64;
            let (v, c) = point(phi, [0.1, 0.4, 0.7, 0.9][j % 4], 2e-3, false, j + 20 * k);
            pts.push(v);
            direct.push(c);
        }
        files.push(profiles(dir, name, 3, "shear-gravity", true, &pts));
    }
    // Off the laws: would change every slope if it were used.
    let chute: Vec<Value> = (0..8)
        .map(|j| {
            let (mut v, _) = point(0.615 + 0.002 * j as f64, 0.3, 1e-2, false, j);
            v["mu"] = json!(2.0);
            v["X"] = json!(-5.0);
            v
        })
        .collect();
    files.push(profiles(dir, "chute", 3, "chute", false, &chute));
    (files, direct)
}

fn strs(files: &[PathBuf]) -> Vec<&str> {
    files.iter().map(|f| f.to_str().unwrap()).collect()
}

#[test]
fn fit_equals_a_direct_fit_of_the_steady_runs_points() {
    let dir = scratch("fit-synthetic");
    let (files, direct) = synthetic_runs(&dir);
    let out = dir.join("table");
    let mut args = vec!["fit"];
    args.extend(strs(&files));
    args.extend(["--out", out.to_str().unwrap()]);
    let (st, stdout, err) = analyze(&args);
    assert_eq!(st, Some(0), "{err}");
    let t = read_json(&out.join("table.json"));
    let d = fit_coefficients(&direct, &FitSettings::default());
    assert_eq!(t["version"], 1);
    assert_eq!(t["dim"], 3);
    assert_eq!(t["status"], "ok", "{t}");
    assert_eq!(t["reference"], "homogeneous run shear-low");
    assert_eq!(t["n_points"], d.n_points);
    let fits = [
        ("m_g", &d.fluidity),
        ("m_X", &d.dissipation),
        ("m_K", &d.conductivity),
        ("m_mu", &d.friction),
    ];
    for (key, f) in fits {
        let f = f.as_ref().unwrap();
        close(&t[key], Some(f.m), key);
        close(&t[format!("{key}_error")], Some(f.m_error), key);
        close(&t[format!("{key}_stat")], Some(f.m_stat), key);
        close(&t[format!("{key}_cut")], Some(f.m_cut), key);
        assert!(f.m_stat > 0.0 && f.m_error >= f.m_stat);
    }
    close(&t["r"], d.r, "r");
    close(&t["r_error"], d.r_error, "r_error");
    close(&t["phi0"], d.phi0, "phi0");
    close(&t["phi0_error"], d.phi0_error, "phi0_error");
    close(&t["mu0"], Some(MU0), "mu0");
    // The slopes are near the laws' (the noise is 1 %).
    assert!(
        (t["m_mu"].as_f64().unwrap() - 12.3).abs() < 2.0,
        "{}",
        t["m_mu"]
    );
    // Runs: the chute listed, not used, with why.
    let runs = t["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    let names: Vec<&str> = runs.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["shear-low", "gravity-a", "gravity-b", "chute"]);
    let chute = &runs[3];
    assert_eq!(chute["steady"], false);
    assert_eq!(chute["points"], 8);
    assert_eq!(chute["points_used"], 0);
    assert!(chute["why_not"].as_str().unwrap().contains("drifting"));
    assert_eq!(runs[0]["points_used"], 1);
    assert_eq!(runs[1]["family"], "shear-gravity");
    // table.md and points.csv.
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("| 3D paper | 0.32 | 0.611 ± 0.002 |"), "{md}");
    assert!(md.contains("| 3D ours | 0.320 |"), "{md}");
    assert!(md.contains("| 2D paper | 0.23 |"), "{md}");
    let csv = std::fs::read_to_string(out.join("points.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + 1 + 15 + 15 + 8);
    assert_eq!(
        lines[0],
        "run,family,used,y,phi,phi_se,I,I_se,alpha,alpha_se,R_chi,R_chi_se,R_closed_chi,\
         R_closed_chi_se,gd_sqrtT,\
         gd_sqrtT_se,X,X_se,K,K_se,mu,mu_se,Theta,Theta_se"
    );
    assert!(lines[1].starts_with("shear-low,simple-shear,true,,0.611,0.0001,0.0001,,"));
    assert_eq!(
        lines
            .iter()
            .filter(|l| l.starts_with("chute,chute,false,"))
            .count(),
        8
    );
    // stdout: a line per run, then the table row.
    assert_eq!(
        stdout
            .lines()
            .filter(|l| l.starts_with("chute  chute  NOT STEADY"))
            .count(),
        1,
        "{stdout}"
    );
    assert!(stdout.contains("| 3D ours |"), "{stdout}");
    // Fig. 2 holds every point of the steady runs: one marker per defined
    // value of g d/sqrt(T), X, K and mu, counted from the input files; the
    // not-steady chute's points are not drawn.
    let expected: usize = files
        .iter()
        .map(|f| read_json(f))
        .filter(|v| v["summary"]["steady_state"]["holds"] == true)
        .map(|v| {
            v["points"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| {
                    ["gd_sqrtT", "X", "K", "mu"]
                        .iter()
                        .filter(|k| p[**k].is_number())
                        .count()
                })
                .sum::<usize>()
        })
        .sum();
    assert!(expected >= 3 * 31, "{expected}");
    let svg = std::fs::read_to_string(out.join("scalings.svg")).unwrap();
    let markers = svg.lines().filter(|l| l.starts_with("<circle")).count();
    assert_eq!(markers, expected);
    let png = std::fs::read(out.join("scalings.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // --extrapolate-reference with one homogeneous run: the lowest-I
    // homogeneous run instead, said on stderr; the same table.
    let out_x = dir.join("table-extrapolated");
    let mut args_x = vec!["fit", "--extrapolate-reference"];
    args_x.extend(strs(&files));
    args_x.extend(["--out", out_x.to_str().unwrap()]);
    let (st, _, err) = analyze(&args_x);
    assert_eq!(st, Some(0), "{err}");
    assert!(err.contains("two or more"), "{err}");
    let tx = read_json(&out_x.join("table.json"));
    assert_eq!(tx["reference"], "homogeneous run shear-low");
    assert_eq!(tx["m_mu"], t["m_mu"]);
    // --residual-filter paper: the paper's |R|/chi drops every fifth
    // point, as the direct fit with that filter does.
    let out_p = dir.join("table-paper");
    let mut args_p = vec!["fit", "--residual-filter", "paper"];
    args_p.extend(strs(&files));
    args_p.extend(["--out", out_p.to_str().unwrap()]);
    let (st, _, err) = analyze(&args_p);
    assert_eq!(st, Some(0), "{err}");
    let tp = read_json(&out_p.join("table.json"));
    let paper = FitSettings {
        residual: ResidualFilter::Paper,
        ..FitSettings::default()
    };
    let dp = fit_coefficients(&direct, &paper);
    assert_eq!(t["residual_filter"], "closed");
    assert_eq!(tp["residual_filter"], "paper");
    assert_eq!(tp["n_points"], dp.n_points);
    assert_eq!(dp.n_points + 6, d.n_points);
    close(
        &tp["m_mu"],
        dp.friction.as_ref().map(|f| f.m),
        "m_mu (paper)",
    );
    assert_ne!(tp["m_mu"], t["m_mu"]);
    let md_p = std::fs::read_to_string(out_p.join("table.md")).unwrap();
    assert!(md_p.contains("|R|/χ < 0.1, the paper's budget"), "{md_p}");
    // --include-unsteady pools the chute's points too, and says so.
    let out_u = dir.join("table-unsteady");
    let mut args_u = vec!["fit", "--include-unsteady"];
    args_u.extend(strs(&files));
    args_u.extend(["--out", out_u.to_str().unwrap()]);
    let (st, _, err) = analyze(&args_u);
    assert_eq!(st, Some(0), "{err}");
    let tu = read_json(&out_u.join("table.json"));
    assert_eq!(tu["unsteady_pooled"], json!(["chute"]));
    assert_eq!(tu["runs"][3]["pooled"], true);
    assert_eq!(t["runs"][3]["pooled"], false);
    assert_eq!(tu["runs"][3]["steady"], false);
    assert!(tu["n_points"].as_u64() > t["n_points"].as_u64(), "{tu}");
    let md_u = std::fs::read_to_string(out_u.join("table.md")).unwrap();
    assert!(md_u.contains("| 3D ours (with unsteady runs) |"), "{md_u}");
    // Same input, same bytes.
    let first = std::fs::read(out.join("table.json")).unwrap();
    assert_eq!(analyze(&args).0, Some(0));
    assert_eq!(std::fs::read(out.join("table.json")).unwrap(), first);
    let left: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");

    // Without the homogeneous run the table is labelled, not ok; two runs
    // named alike get a suffix.
    let other = dir.join("elsewhere");
    std::fs::create_dir_all(&other).unwrap();
    let copy = other.join("gravity-a");
    std::fs::create_dir_all(&copy).unwrap();
    std::fs::copy(&files[1], copy.join("profiles.json")).unwrap();
    let out2 = dir.join("table2");
    let (st, _, err) = analyze(&[
        "fit",
        files[1].to_str().unwrap(),
        copy.join("profiles.json").to_str().unwrap(),
        files[2].to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_eq!(st, Some(0), "{err}");
    let t2 = read_json(&out2.join("table.json"));
    assert_eq!(t2["status"], "reference-not-homogeneous");
    assert!(t2["reason"].is_string());
    let names: Vec<&str> = t2["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["gravity-a", "gravity-a-2", "gravity-b"]);
    println!(
        "fit: m_X {} ± {} (stat {}, cut {}), r {} ± {}",
        t["m_X"], t["m_X_error"], t["m_X_stat"], t["m_X_cut"], t["r"], t["r_error"]
    );
}

#[test]
fn bad_input_is_an_error_naming_the_file_and_the_key() {
    let dir = scratch("fit-bad");
    let (files, _) = synthetic_runs(&dir);
    let good = files[0].to_str().unwrap();
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let missing = dir.join("nope/profiles.json");
    let bad_json = dir.join("bad/profiles.json");
    std::fs::create_dir_all(bad_json.parent().unwrap()).unwrap();
    std::fs::write(&bad_json, "{\"summary\": ").unwrap();
    let mut doc = read_json(&files[1]);
    doc["points"][2].as_object_mut().unwrap().remove("mu");
    let no_mu = dir.join("nomu/profiles.json");
    std::fs::create_dir_all(no_mu.parent().unwrap()).unwrap();
    std::fs::write(&no_mu, doc.to_string()).unwrap();
    let mut doc = read_json(&files[1]);
    doc["summary"].as_object_mut().unwrap().remove("dim");
    let no_dim = dir.join("nodim/profiles.json");
    std::fs::create_dir_all(no_dim.parent().unwrap()).unwrap();
    std::fs::write(&no_dim, doc.to_string()).unwrap();
    let mut doc = read_json(&files[1]);
    doc["summary"]["dim"] = json!(2);
    let two_d = dir.join("twod/profiles.json");
    std::fs::create_dir_all(two_d.parent().unwrap()).unwrap();
    std::fs::write(&two_d, doc.to_string()).unwrap();
    for (file, words) in [
        (&missing, vec!["reading", "nope/profiles.json"]),
        (&bad_json, vec!["bad/profiles.json", "not a JSON document"]),
        (
            &no_mu,
            vec!["nomu/profiles.json", "key points[2].mu: missing"],
        ),
        (
            &no_dim,
            vec!["nodim/profiles.json", "key summary.dim: missing"],
        ),
        (&two_d, vec!["twod/profiles.json", "same dim"]),
    ] {
        let (st, _, err) = analyze(&["fit", good, file.to_str().unwrap(), "--out", o]);
        assert_eq!(st, Some(1), "{}: {err}", file.display());
        for w in words {
            assert!(err.contains(w), "{}: {err}", file.display());
        }
        assert!(!err.contains("panicked"), "{err}");
        assert!(
            !out.join("table.json").exists(),
            "a refused fit wrote its table"
        );
    }
    // The reference options: both or neither, not with --reference.
    let (st, _, err) = analyze(&["fit", good, "--out", o, "--mu0", "0.3"]);
    assert_eq!(st, Some(2), "{err}");
    assert!(err.contains("--phi0"), "{err}");
    let (st, _, err) = analyze(&["fit", good, "--out", o, "--mu0", "0.3", "--phi0", "1.5"]);
    assert_eq!(st, Some(1), "{err}");
    assert!(err.contains("--phi0 1.5"), "{err}");
    let (st, _, err) = analyze(&[
        "fit",
        good,
        "--out",
        o,
        "--reference",
        good,
        "--mu0",
        "0.3",
        "--phi0",
        "0.6",
    ]);
    assert_eq!(st, Some(2), "{err}");
    // A --reference file without mu0 (a profiles.json, not a table.json).
    let (st, _, err) = analyze(&["fit", good, "--out", o, "--reference", good]);
    assert_eq!(st, Some(1), "{err}");
    assert!(
        err.contains(good) && err.contains("key mu0: missing"),
        "{err}"
    );
}

#[test]
fn a_replay_with_a_given_reference_says_where_it_came_from() {
    let dir = scratch("fit-reference");
    let rec = dir.join("tiny.mcap");
    tiny_recording(&rec, 40);
    let r = rec.to_str().unwrap();
    let out = dir.join("given");
    let (st, _, err) = analyze(&[
        "replay",
        r,
        "--quiet",
        "--start",
        "frame:0",
        "--mu0",
        "0.3",
        "--phi0",
        "0.6",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(st, Some(0), "{err}");
    let fits = &read_json(&out.join("profiles.json"))["summary"]["fits"];
    assert_eq!(
        fits["reference"]["source"], "given (--mu0/--phi0)",
        "{fits}"
    );
    assert_eq!(fits["reference"]["kind"], "given");
    assert_eq!(fits["mu0"], 0.3);
    assert_eq!(fits["phi0_initial"], 0.6);

    // From a table.json written by `fit`.
    let (files, _) = synthetic_runs(&dir);
    let table = dir.join("table");
    let mut args = vec!["fit"];
    args.extend(strs(&files));
    args.extend(["--out", table.to_str().unwrap()]);
    assert_eq!(analyze(&args).0, Some(0));
    let table_json = table.join("table.json");
    let t = read_json(&table_json);
    let out = dir.join("from-table");
    let (st, _, err) = analyze(&[
        "replay",
        r,
        "--quiet",
        "--start",
        "frame:0",
        "--reference",
        table_json.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(st, Some(0), "{err}");
    let fits = &read_json(&out.join("profiles.json"))["summary"]["fits"];
    assert_eq!(
        fits["reference"]["source"],
        format!("given (--reference {})", table_json.display())
    );
    assert_eq!(fits["mu0"], t["mu0"]);
    assert_eq!(fits["phi0_initial"], t["phi0"]);
    // A table whose fit had no reference: the key is named.
    let mut bad = t.clone();
    bad["phi0"] = Value::Null;
    let bad_file = dir.join("bad-table.json");
    std::fs::write(&bad_file, bad.to_string()).unwrap();
    let (st, _, err) = analyze(&[
        "replay",
        r,
        "--quiet",
        "--reference",
        bad_file.to_str().unwrap(),
    ]);
    assert_eq!(st, Some(1), "{err}");
    assert!(
        err.contains("bad-table.json") && err.contains("key phi0: null"),
        "{err}"
    );
}
