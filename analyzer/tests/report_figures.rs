//! terms.svg and profiles.svg of a real report (the analysis run over a
//! synthetic sheared slab): the axes with their units, one error band per
//! contiguous stretch of bins where a quantity and its error are defined
//! (counted here from profiles.json), the zero line of the terms, no NaN,
//! the same bytes for the same report.

mod common;

use common::{begun, from_frame_zero, sheared_slab, thermo, Random, Rng};
use grainflow_analyzer::report::plot::{profiles_svg, terms_svg};
use grainflow_analyzer::report::profiles_json;
use grainflow_analyzer::source::{Consumer, End, SourceStats};
use serde_json::Value as Json;

/// profiles.json of 64 frames (more than the 32 an error needs) of a
/// sheared slab of 120 grains.
fn profiles() -> Json {
    let mut a = begun(from_frame_zero(), "figures");
    for k in 0..64u64 {
        a.thermo(&thermo(100 * k, 1.0, 1.0)).unwrap();
        let mut rng = Rng::new(7 + 31 * k);
        let f = sheared_slab(
            k,
            120,
            &mut rng,
            |_, rng| 0.5 * (0.85 + 0.3 * rng.uniform()),
            |r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3) * 6.0 / std::f64::consts::PI,
            0.0,
            0.0,
        );
        a.frame(&f.frame()).unwrap();
    }
    a.finish(
        &End::Marker {
            step: 6400,
            reason: "completed".into(),
        },
        &SourceStats {
            frames: 64,
            ..Default::default()
        },
    )
    .unwrap();
    profiles_json(&a.report())
}

/// The stretches of two or more consecutive bins where `value(bin)` and
/// `error(bin)` are both numbers: each is one band (a single bin is an
/// error bar, not a band).
fn stretches(p: &Json, value: impl Fn(&Json) -> &Json, error: impl Fn(&Json) -> &Json) -> usize {
    let mut count = 0;
    let mut run = 0;
    for b in p["bins"].as_array().unwrap() {
        if value(b).is_f64() && error(b).is_f64() {
            run += 1;
        } else {
            count += usize::from(run >= 2);
            run = 0;
        }
    }
    count + usize::from(run >= 2)
}

/// The `<polygon>`s filled with `hex`: the bands of one quantity.
fn bands(svg: &str, hex: &str) -> usize {
    let fill = format!("fill=\"{hex}\"");
    svg.lines()
        .filter(|l| l.starts_with("<polygon") && l.contains(&fill))
        .count()
}

/// A bin's value or error.
type Pick = Box<dyn Fn(&Json) -> &Json>;

fn key(k: &'static str) -> impl Fn(&Json) -> &Json {
    move |b| &b[k]
}

#[test]
fn figures_of_a_report_have_axes_bands_and_no_nan() {
    let p = profiles();
    let s = profiles_svg(&p);
    let t = terms_svg(&p);
    for svg in [&s, &t] {
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        assert!(svg.contains("\ny / d̄\n"), "y axis label");
        assert!(svg.contains("figures · 3D · 64 frames in the ensemble"));
        // Tick labels: more than one number per axis.
        let numbers = svg
            .split("\n")
            .filter(|l| !l.is_empty() && l.parse::<f64>().is_ok())
            .count();
        assert!(numbers >= 8, "{numbers} tick labels");
    }
    for label in ["\nφ\n", "⟨u_x⟩  [√(E*/ρ)]", "T  [E*/ρ]", "p  [E*]", "\nμ\n"] {
        assert!(s.contains(label), "{label}");
    }
    assert!(t.contains("term / ⟨χ⟩ of the bins inside the gap (dimensionless)"));
    // One band per stretch of defined values with errors, per quantity.
    let quantities: [(&str, &str, Pick, Pick); 9] = [
        (&s, "#1F77B4", Box::new(key("phi")), Box::new(key("phi_se"))),
        (
            &s,
            "#FF7F0E",
            Box::new(|b| &b["u"][0]),
            Box::new(|b| &b["u_se"][0]),
        ),
        (&s, "#D62728", Box::new(key("T")), Box::new(key("T_se"))),
        (&s, "#9467BD", Box::new(key("p")), Box::new(key("p_se"))),
        (&s, "#2CA02C", Box::new(key("mu")), Box::new(key("mu_se"))),
        (
            &t,
            "#1F77B4",
            Box::new(key("production")),
            Box::new(key("production_se")),
        ),
        (
            &t,
            "#FF7F0E",
            Box::new(key("diffusion")),
            Box::new(key("diffusion_se")),
        ),
        (&t, "#D62728", Box::new(key("chi")), Box::new(key("chi_se"))),
        (
            &t,
            "#7F7F7F",
            Box::new(key("residual")),
            Box::new(key("residual_se")),
        ),
    ];
    for (svg, hex, value, error) in quantities {
        let expected = stretches(&p, value, error);
        assert!(expected >= 1, "{hex}: no errors in the report");
        assert_eq!(bands(svg, hex), expected, "{hex}");
    }
    // The zero line of the terms: one vertical line.
    let zero: Vec<&str> = t
        .lines()
        .filter(|l| l.starts_with("<polyline") && l.contains("opacity=\"0.7\""))
        .collect();
    assert_eq!(zero.len(), 1, "{zero:?}");
    let xs: Vec<&str> = zero[0]
        .split("points=\"")
        .nth(1)
        .unwrap()
        .trim_end_matches("\"/>")
        .split_whitespace()
        .filter_map(|p| p.split(',').next())
        .collect();
    assert!(xs.len() == 2 && xs[0] == xs[1], "{}", zero[0]);
    // The same report, the same bytes.
    assert_eq!(profiles_svg(&p), s);
    assert_eq!(terms_svg(&p), t);
}
