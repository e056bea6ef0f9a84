//! `profiles.svg`: the y-profiles of a report as a self-contained SVG, so
//! that a run directory can be looked at without any plotting tool. Panels:
//! packing fraction `φ`, mean velocity `⟨u_x⟩`, granular temperature `T`,
//! friction `μ = σ_xy/p`, pressure `p`, and the terms of the temperature
//! equation (production `P`, diffusion `D`, `−χ`, residual `R`) over the mean
//! dissipation of the bins inside the gap (the paper's Fig. 1b,c), each
//! against `y`. Undefined values (`null` in profiles.json) are gaps.

use serde_json::Value as Json;
use std::fmt::Write;

const W: f64 = 230.0;
const H: f64 = 300.0;
const PAD: f64 = 44.0;

type Series<'a> = (&'a str, &'a str, Vec<(f64, Option<f64>)>);

fn series<'a>(
    bins: &[Json],
    name: &'a str,
    color: &'a str,
    get: impl Fn(&Json) -> Option<f64>,
) -> Series<'a> {
    let pts = bins
        .iter()
        .filter_map(|b| {
            b["y"]
                .as_f64()
                .map(|y| (y, get(b).filter(|v| v.is_finite())))
        })
        .collect();
    (name, color, pts)
}

fn panel(out: &mut String, x0: f64, title: &str, lines: &[Series<'_>]) {
    let vals: Vec<f64> = lines
        .iter()
        .flat_map(|l| l.2.iter().filter_map(|p| p.1))
        .collect();
    let ys: Vec<f64> = lines.iter().flat_map(|l| l.2.iter().map(|p| p.0)).collect();
    let _ = write!(
        out,
        r#"<g transform="translate({x0},0)"><rect x="{PAD}" y="20" width="{}" height="{}" fill="none" stroke="gray"/><text x="{}" y="14" font-size="12" text-anchor="middle">{title}</text>"#,
        W - PAD - 6.0,
        H - 60.0,
        (W + PAD) / 2.0
    );
    if vals.is_empty() || ys.is_empty() {
        let _ = write!(
            out,
            r#"<text x="{}" y="{}" font-size="11" text-anchor="middle">no data</text></g>"#,
            (W + PAD) / 2.0,
            H / 2.0
        );
        return;
    }
    let (mut lo, mut hi) = vals
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    if hi <= lo {
        hi = lo + 1.0;
        lo -= 1.0;
    }
    let (ylo, yhi) = ys
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let yspan = (yhi - ylo).max(1e-12);
    let px = |v: f64| PAD + (v - lo) / (hi - lo) * (W - PAD - 6.0);
    let py = |y: f64| 20.0 + (yhi - y) / yspan * (H - 60.0);
    for (name, color, pts) in lines {
        let mut d = String::new();
        let mut pen = false;
        for &(y, v) in pts {
            match v {
                Some(v) => {
                    let _ = write!(
                        d,
                        "{}{:.2},{:.2} ",
                        if pen { "L" } else { "M" },
                        px(v),
                        py(y)
                    );
                    pen = true;
                }
                None => pen = false,
            }
        }
        let _ = write!(
            out,
            r#"<path d="{d}" fill="none" stroke="{color}" stroke-width="1.5"><title>{name}</title></path>"#
        );
    }
    let _ = write!(
        out,
        r#"<text x="{PAD}" y="{}" font-size="9">{lo:.3e}</text><text x="{}" y="{}" font-size="9" text-anchor="end">{hi:.3e}</text><text x="{}" y="{}" font-size="9" text-anchor="end">y={yhi:.1}</text><text x="{}" y="{}" font-size="9" text-anchor="end">y={ylo:.1}</text>"#,
        H - 28.0,
        W - 6.0,
        H - 28.0,
        PAD - 2.0,
        26.0,
        PAD - 2.0,
        H - 40.0
    );
    let mut lx = PAD;
    for (name, color, _) in lines {
        let _ = write!(
            out,
            r#"<text x="{lx}" y="{}" font-size="10" fill="{color}">{name}</text>"#,
            H - 12.0
        );
        lx += 34.0;
    }
    out.push_str("</g>");
}

/// The SVG of a profiles.json value (see [`crate::report::profiles`]).
pub fn profiles_svg(profiles: &Json) -> String {
    let empty = Vec::new();
    let bins = profiles["bins"].as_array().unwrap_or(&empty);
    let f = |k: &'static str| move |b: &Json| b[k].as_f64();
    // The terms of the temperature equation are shown over the mean
    // dissipation of the bins inside the gap (the paper's Fig. 1b,c).
    let chis: Vec<f64> = bins
        .iter()
        .filter(|b| b["inside_gap"].as_bool().unwrap_or(true))
        .filter_map(|b| b["chi"].as_f64())
        .filter(|v| v.is_finite())
        .collect();
    let chi_mean = if chis.is_empty() {
        1.0
    } else {
        let m = chis.iter().sum::<f64>() / chis.len() as f64;
        if m != 0.0 {
            m
        } else {
            1.0
        }
    };
    let panels: Vec<(&str, Vec<Series<'_>>)> = vec![
        (
            "packing fraction φ",
            vec![series(bins, "φ", "#1f77b4", f("phi"))],
        ),
        (
            "velocity ⟨u_x⟩",
            vec![series(bins, "u_x", "#1f77b4", |b| b["u"][0].as_f64())],
        ),
        ("temperature T", vec![series(bins, "T", "#d62728", f("T"))]),
        ("friction μ", vec![series(bins, "μ", "#2ca02c", f("mu"))]),
        ("pressure p", vec![series(bins, "p", "#9467bd", f("p"))]),
        (
            "P, D, −χ, R over ⟨χ⟩",
            vec![
                series(bins, "P", "#1f77b4", move |b| {
                    b["production"].as_f64().map(|v| v / chi_mean)
                }),
                series(bins, "D", "#ff7f0e", move |b| {
                    b["diffusion"].as_f64().map(|v| v / chi_mean)
                }),
                series(bins, "−χ", "#d62728", move |b| {
                    b["chi"].as_f64().map(|v| -v / chi_mean)
                }),
                series(bins, "R", "#7f7f7f", move |b| {
                    b["residual"].as_f64().map(|v| v / chi_mean)
                }),
            ],
        ),
    ];
    let width = W * panels.len() as f64 + 10.0;
    let mut out = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{H}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>"#
    );
    for (k, (title, lines)) in panels.iter().enumerate() {
        panel(&mut out, k as f64 * W, title, lines);
    }
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_has_one_path_per_series_and_gaps_for_nulls() {
        let p = serde_json::json!({"bins": [
            {"y": 0.0, "phi": 0.5, "u": [0.0, 0.0, 0.0], "T": 1.0, "mu": 0.3, "p": 1.0,
             "production": 1.0, "diffusion": 0.0, "chi": 1.0, "residual": 0.0},
            {"y": 1.0, "phi": 0.6, "u": [1.0, 0.0, 0.0], "T": null, "mu": 0.3, "p": 1.0,
             "production": 1.0, "diffusion": 0.0, "chi": 1.0, "residual": 0.0},
            {"y": 2.0, "phi": 0.6, "u": [2.0, 0.0, 0.0], "T": 2.0, "mu": 0.3, "p": 1.0,
             "production": 1.0, "diffusion": 0.0, "chi": 1.0, "residual": 0.0}
        ]});
        let s = profiles_svg(&p);
        assert!(s.starts_with("<svg") && s.ends_with("</svg>\n"));
        assert_eq!(s.matches("<path").count(), 9);
        // T has a null in the middle: two separate moves, no line across it.
        let t = s.split("<title>T</title>").next().unwrap();
        let d = t.rsplit("d=\"").next().unwrap();
        assert_eq!(d.matches('M').count(), 2, "{d}");
        assert!(profiles_svg(&serde_json::json!({})).contains("no data"));
    }
}
