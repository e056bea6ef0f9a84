//! `terms.svg` and `profiles.svg`: the y-profiles of a report as
//! self-contained SVG files, so that a run directory can be looked at
//! without any plotting tool. `terms.svg` shows the terms of the temperature
//! equation (production `P`, diffusion `D`, `−χ`, residual `R`) over the
//! mean dissipation of the bins inside the gap (the paper's Fig. 1b,c);
//! `profiles.svg` has one panel each for the packing fraction `φ`, the mean
//! velocity `⟨u_x⟩`, the granular temperature `T`, the pressure `p` and the
//! friction `μ = σ_xy/p`; everything against `y`. Undefined values (`null`
//! in profiles.json) are gaps. **Choice**: a small SVG writer of our own
//! (polylines, axes, ticks, legends) rather than plotters, whose text
//! rendering pulls in font handling; the files are plain SVG 1.1.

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

fn bins_of(profiles: &Json) -> &[Json] {
    profiles["bins"].as_array().map_or(&[], |v| v.as_slice())
}

fn document(panels: &[(&str, Vec<Series<'_>>)]) -> String {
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

/// `profiles.svg` of a profiles.json value (see [`crate::report::profiles`]):
/// `φ`, `⟨u_x⟩`, `T`, `p`, `μ` against `y`.
pub fn profiles_svg(profiles: &Json) -> String {
    let bins = bins_of(profiles);
    let f = |k: &'static str| move |b: &Json| b[k].as_f64();
    document(&[
        (
            "packing fraction φ",
            vec![series(bins, "φ", "#1f77b4", f("phi"))],
        ),
        (
            "velocity ⟨u_x⟩",
            vec![series(bins, "u_x", "#1f77b4", |b| b["u"][0].as_f64())],
        ),
        ("temperature T", vec![series(bins, "T", "#d62728", f("T"))]),
        ("pressure p", vec![series(bins, "p", "#9467bd", f("p"))]),
        ("friction μ", vec![series(bins, "μ", "#2ca02c", f("mu"))]),
    ])
}

/// `terms.svg` of a profiles.json value: `P`, `D`, `−χ` and `R` against `y`,
/// over the mean `χ` of the bins inside the gap (1 when it is 0 or unknown).
pub fn terms_svg(profiles: &Json) -> String {
    let bins = bins_of(profiles);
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
    let over = move |k: &'static str, sign: f64| {
        move |b: &Json| b[k].as_f64().map(|v| sign * v / chi_mean)
    };
    document(&[(
        "P, D, −χ, R over ⟨χ⟩",
        vec![
            series(bins, "P", "#1f77b4", over("production", 1.0)),
            series(bins, "D", "#ff7f0e", over("diffusion", 1.0)),
            series(bins, "−χ", "#d62728", over("chi", -1.0)),
            series(bins, "R", "#7f7f7f", over("residual", 1.0)),
        ],
    )])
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
        assert_eq!(s.matches("<path").count(), 5);
        let terms = terms_svg(&p);
        assert!(terms.starts_with("<svg") && terms.ends_with("</svg>\n"));
        assert_eq!(terms.matches("<path").count(), 4);
        assert!(terms.contains("<title>−χ</title>"));
        // T has a null in the middle: two separate moves, no line across it.
        let t = s.split("<title>T</title>").next().unwrap();
        let d = t.rsplit("d=\"").next().unwrap();
        assert_eq!(d.matches('M').count(), 2, "{d}");
        assert!(profiles_svg(&serde_json::json!({})).contains("no data"));
        assert!(terms_svg(&serde_json::json!({})).contains("no data"));
    }
}
