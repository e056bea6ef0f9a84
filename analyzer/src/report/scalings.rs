//! The sweep's Fig. 2 (the paper's): the four transport coefficients
//! `g d̄/√T`, `𝒳 = χ d̄/(p√T)`, `𝒦 = κ√T/(p d̄)` and `μ` against `φ`, one
//! panel each (2 × 2), from the points of every run of a set
//! ([`ScalingPoint`], one per homogeneous run or per bin of a heterogeneous
//! one) and the fitted lines ([`ScalingFit`]). Points are coloured by the
//! run's family ([`FAMILIES`] first, others after, in order of name) with
//! ± one standard error bars in both directions; a fit is a black line over
//! the `φ` range it was fitted on; `φ₀` is a dashed vertical line in every
//! panel and `μ₀` a dashed horizontal one in the `μ` panel. The SVG
//! ([`scalings_svg`]) depends on its input only; the PNG
//! ([`scalings_png`]) is the same drawing rasterised with a system font
//! ([`super::plot::FONT_FILES`]).

use super::plot::{
    axis_range, centre_note, legend, render_png, render_svg, tick_label, title, DrawResult, Mark,
    PlotError, FONT,
};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// One point of the fits: a homogeneous run's bulk, or one bin of a
/// heterogeneous run.
#[derive(Clone, Debug, PartialEq)]
pub struct ScalingPoint {
    /// The run's name.
    pub run: String,
    /// The run's family: `simple-shear`, `shear-gravity`, `chute`,
    /// `moving-plate` (any other name is drawn too, in a colour of its own).
    pub family: String,
    /// Packing fraction `φ`.
    pub phi: f64,
    /// Its standard error.
    pub phi_se: Option<f64>,
    /// `g d̄/√T`, `𝒳`, `𝒦`, `μ` (see [`QUANTITIES`]), each as (value,
    /// standard error), `None` where undefined.
    pub values: [Option<(f64, Option<f64>)>; 4],
}

/// A fitted line `a + b φ` over `φ_min ≤ φ ≤ φ_max`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScalingFit {
    /// Intercept.
    pub a: f64,
    /// Slope.
    pub b: f64,
    /// The lowest `φ` of the fitted points.
    pub phi_min: f64,
    /// The highest.
    pub phi_max: f64,
}

/// The four quantities, in the order of [`ScalingPoint::values`].
pub const QUANTITIES: [&str; 4] = ["g d̄/√T", "𝒳 = χ d̄/(p√T)", "𝒦 = κ√T/(p d̄)", "μ"];

/// The value axes' labels.
const SYMBOLS: [&str; 4] = ["g d̄/√T", "𝒳", "𝒦", "μ"];

/// [`QUANTITIES`] and [`SYMBOLS`] in the glyphs DejaVu Sans has, without
/// combining marks (ab_glyph places none): the PNG's, `d` for `d̄`.
const QUANTITIES_PLAIN: [&str; 4] = ["g d/√T", "X = χ d/(p√T)", "K = κ√T/(p d)", "μ"];
const SYMBOLS_PLAIN: [&str; 4] = ["g d/√T", "X", "K", "μ"];

/// The families of runs, in the legend's order, and their colours.
pub const FAMILIES: [&str; 4] = ["simple-shear", "shear-gravity", "chute", "moving-plate"];

const FAMILY_COLORS: [RGBColor; 4] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xd6, 0x27, 0x28),
];

/// Colours of other families, in order of name.
const OTHER_COLORS: [RGBColor; 4] = [
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
    RGBColor(0xe3, 0x77, 0xc2),
    RGBColor(0x17, 0xbe, 0xcf),
];

/// The fitted lines' colour (near black: the axes are black).
pub(crate) const FIT: RGBColor = RGBColor(0x1a, 0x1a, 0x1a);
/// `φ₀`'s and `μ₀`'s dashes.
pub(crate) const REFERENCE: RGBColor = RGBColor(0x60, 0x60, 0x60);

/// Size in pixels of the figure (SVG and PNG).
pub const SCALINGS_SIZE: (u32, u32) = (1000, 840);

/// The families of `points` in the legend's order with their colours.
pub(crate) fn family_colors(points: &[ScalingPoint]) -> Vec<(String, RGBColor)> {
    let mut out: Vec<(String, RGBColor)> = FAMILIES
        .iter()
        .zip(FAMILY_COLORS)
        .filter(|(f, _)| points.iter().any(|p| p.family == **f))
        .map(|(f, c)| (f.to_string(), c))
        .collect();
    let mut others: Vec<&str> = points
        .iter()
        .map(|p| p.family.as_str())
        .filter(|f| !FAMILIES.contains(f))
        .collect();
    others.sort_unstable();
    others.dedup();
    for (k, f) in others.into_iter().enumerate() {
        out.push((f.to_string(), OTHER_COLORS[k % OTHER_COLORS.len()]));
    }
    out
}

fn finite(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

/// The drawable points of quantity `q`: `(φ, φ error, value, value error,
/// colour)`.
fn samples(
    points: &[ScalingPoint],
    q: usize,
    colors: &[(String, RGBColor)],
) -> Vec<(f64, f64, f64, f64, RGBColor)> {
    points
        .iter()
        .filter(|p| p.phi.is_finite())
        .filter_map(|p| {
            let (v, se) = p.values[q]?;
            let v = finite(Some(v))?;
            let color = colors.iter().find(|(f, _)| *f == p.family)?.1;
            let ve = finite(se).map_or(0.0, f64::abs);
            let pe = finite(p.phi_se).map_or(0.0, f64::abs);
            Some((p.phi, pe, v, ve, color))
        })
        .collect()
}

/// A fit that can be drawn: finite, with `φ_min ≤ φ_max`.
fn usable(fit: &Option<ScalingFit>) -> Option<ScalingFit> {
    let f = (*fit)?;
    ([f.a, f.b, f.phi_min, f.phi_max]
        .iter()
        .all(|v| v.is_finite())
        && f.phi_min <= f.phi_max)
        .then_some(f)
}

fn draw_quantity<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (name, symbol): (&str, &str),
    samples: &[(f64, f64, f64, f64, RGBColor)],
    fit: Option<ScalingFit>,
    phi0: Option<f64>,
    reference: Option<(f64, &str)>,
) -> Result<(), String> {
    let (head, body) = area.split_vertically(26);
    title(&head, name, 15, 6)?;
    let fit_ends = fit.map(|f| {
        [
            (f.phi_min, f.a + f.b * f.phi_min),
            (f.phi_max, f.a + f.b * f.phi_max),
        ]
    });
    let phis = samples
        .iter()
        .flat_map(|s| [s.0 - s.1, s.0 + s.1])
        .chain(fit_ends.iter().flatten().map(|e| e.0))
        .chain(phi0);
    let values = samples
        .iter()
        .flat_map(|s| [s.2 - s.3, s.2 + s.3])
        .chain(fit_ends.iter().flatten().map(|e| e.1))
        .chain(reference.map(|r| r.0));
    let empty = samples.is_empty();
    let (x0, x1) = axis_range(phis, 0.06).unwrap_or((0.5, 0.9));
    let (y0, y1) = axis_range(values, 0.08).unwrap_or((0.0, 1.0));
    let mut chart = ChartBuilder::on(&body)
        .margin_right(16)
        .margin_top(4)
        .margin_bottom(8)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .ds()?;
    let x_fmt = |v: &f64| tick_label(*v, x1 - x0);
    let y_fmt = |v: &f64| tick_label(*v, y1 - y0);
    chart
        .configure_mesh()
        .x_labels(6)
        .y_labels(6)
        .x_desc("packing fraction φ")
        .y_desc(symbol)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 12))
        .axis_desc_style((FONT, 13))
        .bold_line_style(BLACK.mix(0.08))
        .light_line_style(TRANSPARENT)
        .draw()
        .ds()?;
    if y0 < 0.0 && 0.0 < y1 {
        chart
            .draw_series(LineSeries::new(
                [(x0, 0.0), (x1, 0.0)],
                BLACK.mix(0.5).stroke_width(1),
            ))
            .ds()?;
    }
    let label = TextStyle::from((FONT, 12).into_font()).color(&REFERENCE);
    if let Some(p0) = phi0.filter(|p| p.is_finite()) {
        chart
            .draw_series(DashedLineSeries::new(
                [(p0, y0), (p0, y1)],
                7,
                5,
                REFERENCE.stroke_width(2),
            ))
            .ds()?;
        chart
            .draw_series(std::iter::once(Text::new(
                "φ₀".to_string(),
                (p0, y1),
                label.pos(Pos::new(HPos::Left, VPos::Top)),
            )))
            .ds()?;
    }
    if let Some((m0, text)) = reference.filter(|r| r.0.is_finite()) {
        chart
            .draw_series(DashedLineSeries::new(
                [(x0, m0), (x1, m0)],
                7,
                5,
                REFERENCE.stroke_width(2),
            ))
            .ds()?;
        chart
            .draw_series(std::iter::once(Text::new(
                text.to_string(),
                (x0, m0),
                label.pos(Pos::new(HPos::Left, VPos::Bottom)),
            )))
            .ds()?;
    }
    for &(phi, pe, v, ve, color) in samples {
        let bar = color.mix(0.6).stroke_width(1);
        if ve > 0.0 {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(phi, v - ve), (phi, v + ve)],
                    bar,
                )))
                .ds()?;
        }
        if pe > 0.0 {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(phi - pe, v), (phi + pe, v)],
                    bar,
                )))
                .ds()?;
        }
    }
    chart
        .draw_series(
            samples
                .iter()
                .map(|&(phi, _, v, _, color)| Circle::new((phi, v), 4, color.filled())),
        )
        .ds()?;
    if let Some(ends) = fit_ends {
        chart
            .draw_series(LineSeries::new(ends, FIT.stroke_width(2)))
            .ds()?;
    }
    if empty {
        centre_note(&body, "no points")?;
    }
    Ok(())
}

/// Which glyphs the labels use.
#[derive(Clone, Copy)]
enum Glyphs {
    /// `𝒳`, `𝒦` (SVG: the viewer's fonts).
    Script,
    /// `X`, `K` (PNG: DejaVu Sans).
    Plain,
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    glyphs: Glyphs,
    dim: u32,
    points: &[ScalingPoint],
    fits: &[Option<ScalingFit>; 4],
    phi0: Option<f64>,
    mu0: Option<f64>,
) -> Result<(), String> {
    root.fill(&WHITE).ds()?;
    let (top, body) = root.split_vertically(62);
    let colors = family_colors(points);
    let mut runs: Vec<&str> = points.iter().map(|p| p.run.as_str()).collect();
    runs.sort_unstable();
    runs.dedup();
    let dim_text = if dim > 0 {
        format!("{dim}D")
    } else {
        "dimension unknown".into()
    };
    let heading = if points.is_empty() {
        format!("transport coefficients against φ ({dim_text}): no points")
    } else {
        format!(
            "transport coefficients against φ ({dim_text}): {} points from {} runs",
            points.len(),
            runs.len()
        )
    };
    title(&top, &heading, 16, 6)?;
    let mut entries: Vec<(String, Mark)> = colors
        .iter()
        .map(|(f, c)| {
            let n = points.iter().filter(|p| p.family == *f).count();
            (format!("{f} ({n})"), Mark::Square(c.to_rgba()))
        })
        .collect();
    if fits.iter().any(|f| usable(f).is_some()) {
        entries.push(("fit a + bφ over its φ range".into(), Mark::Line(FIT)));
    }
    if let Some(p) = phi0.filter(|p| p.is_finite()) {
        entries.push((format!("φ₀ = {p:.4}"), Mark::Dashed(REFERENCE)));
    }
    if let Some(m) = mu0.filter(|m| m.is_finite()) {
        entries.push((format!("μ₀ = {m:.4}"), Mark::Dashed(REFERENCE)));
    }
    legend(&top, (16, 44), &entries)?;
    let (names, symbols) = match glyphs {
        Glyphs::Script => (QUANTITIES, SYMBOLS),
        Glyphs::Plain => (QUANTITIES_PLAIN, SYMBOLS_PLAIN),
    };
    let areas = body.split_evenly((2, 2));
    for (q, area) in areas.iter().enumerate() {
        let reference = if q == 3 {
            mu0.map(|m| (m, "μ₀"))
        } else {
            None
        };
        draw_quantity(
            area,
            (names[q], symbols[q]),
            &samples(points, q, &colors),
            usable(&fits[q]),
            phi0,
            reference,
        )?;
    }
    Ok(())
}

/// Fig. 2 as an SVG document: the same input gives the same bytes.
pub fn scalings_svg(
    dim: u32,
    points: &[ScalingPoint],
    fits: &[Option<ScalingFit>; 4],
    phi0: Option<f64>,
    mu0: Option<f64>,
) -> String {
    render_svg(SCALINGS_SIZE, |root| {
        draw(root, Glyphs::Script, dim, points, fits, phi0, mu0)
    })
}

/// Fig. 2 as a PNG image of [`SCALINGS_SIZE`] (8-bit RGB); fails with
/// [`PlotError::Font`] when no font file is found (the caller writes the
/// SVG anyway and says the PNG was skipped).
pub fn scalings_png(
    dim: u32,
    points: &[ScalingPoint],
    fits: &[Option<ScalingFit>; 4],
    phi0: Option<f64>,
    mu0: Option<f64>,
) -> Result<Vec<u8>, PlotError> {
    render_png(SCALINGS_SIZE, |root| {
        draw(root, Glyphs::Plain, dim, points, fits, phi0, mu0)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(c: RGBColor) -> String {
        format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
    }

    /// The SVG's circles filled with `c`: the point markers of one family.
    fn markers(svg: &str, c: RGBColor) -> usize {
        let fill = format!("fill=\"{}\"", hex(c));
        svg.lines()
            .filter(|l| l.starts_with("<circle") && l.contains(&fill))
            .count()
    }

    /// `<polyline>`s stroked with `c`.
    fn polylines(svg: &str, c: RGBColor) -> Vec<&str> {
        let stroke = format!("stroke=\"{}\"", hex(c));
        svg.lines()
            .filter(|l| l.starts_with("<polyline") && l.contains(&stroke))
            .collect()
    }

    /// Points of three families (one of them unknown), some quantities
    /// undefined, one with a NaN.
    fn points() -> Vec<ScalingPoint> {
        let mut out = Vec::new();
        for k in 0..7 {
            let phi = 0.58 + 0.004 * k as f64;
            let family = ["simple-shear", "chute", "shear-gravity", "tilted-box"][k % 4];
            out.push(ScalingPoint {
                run: format!("run-{}", k % 3),
                family: family.into(),
                phi,
                phi_se: Some(0.001),
                values: [
                    Some((30.0 * (0.611 - phi), Some(0.05))),
                    if k == 2 {
                        None
                    } else {
                        Some((1.0 + 37.6 * (0.611 - phi), None))
                    },
                    if k == 5 {
                        Some((f64::NAN, None))
                    } else {
                        Some((2.0, Some(0.1)))
                    },
                    Some((0.32 + 12.3 * (0.611 - phi), Some(0.004))),
                ],
            });
        }
        out
    }

    fn fits() -> [Option<ScalingFit>; 4] {
        let line = |a: f64, b: f64| {
            Some(ScalingFit {
                a,
                b,
                phi_min: 0.58,
                phi_max: 0.6,
            })
        };
        [line(18.3, -30.0), line(24.0, -37.6), None, line(7.8, -12.3)]
    }

    #[test]
    fn the_svg_holds_every_point_fit_and_reference() {
        let pts = points();
        let svg = scalings_svg(3, &pts, &fits(), Some(0.611), Some(0.32));
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        for (family, color) in family_colors(&pts) {
            // One marker per defined, finite value of the family's points.
            let expected: usize = pts
                .iter()
                .filter(|p| p.family == family)
                .map(|p| {
                    p.values
                        .iter()
                        .filter(|v| v.is_some_and(|(v, _)| v.is_finite()))
                        .count()
                })
                .sum();
            assert_eq!(markers(&svg, color), expected, "{family}");
        }
        assert_eq!(family_colors(&pts).len(), 4);
        // Three fitted lines of two points each, and the legend's swatch
        // (horizontal). Every slope is negative: the lines fall to the right,
        // pixel y growing with x.
        let fit_lines = polylines(&svg, FIT);
        assert_eq!(fit_lines.len(), 3 + 1, "{fit_lines:?}");
        let mut falling = 0;
        for l in &fit_lines {
            let pts: Vec<(i32, i32)> = l
                .split("points=\"")
                .nth(1)
                .unwrap()
                .trim_end_matches(" \"/>")
                .split_whitespace()
                .map(|p| {
                    let (x, y) = p.split_once(',').unwrap();
                    (x.parse().unwrap(), y.parse().unwrap())
                })
                .collect();
            assert_eq!(pts.len(), 2, "{l}");
            if pts[0].1 != pts[1].1 {
                assert!(pts[1].0 > pts[0].0 && pts[1].1 > pts[0].1, "{l}");
                falling += 1;
            }
        }
        assert_eq!(falling, 3);
        // φ₀ in four panels, μ₀ in one: dashes, labels and legend entries.
        assert!(!polylines(&svg, REFERENCE).is_empty());
        assert_eq!(svg.matches("\nφ₀\n").count(), 4);
        assert_eq!(svg.matches("\nμ₀\n").count(), 1);
        assert!(svg.contains("φ₀ = 0.6110") && svg.contains("μ₀ = 0.3200"));
        let none = scalings_svg(3, &pts, &[None; 4], None, None);
        assert!(polylines(&none, FIT).is_empty() && polylines(&none, REFERENCE).is_empty());
        assert!(!none.contains("φ₀"));
        // Axis labels and titles.
        for label in [
            "packing fraction φ",
            "g d̄/√T",
            "𝒳 = χ d̄/(p√T)",
            "𝒦",
            "7 points from 3 runs",
        ] {
            assert!(svg.contains(label), "{label}");
        }
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        assert_eq!(scalings_svg(3, &pts, &fits(), Some(0.611), Some(0.32)), svg);
    }

    #[test]
    fn a_fit_with_a_reversed_or_nan_range_is_not_drawn() {
        let bad = [
            Some(ScalingFit {
                a: 1.0,
                b: 1.0,
                phi_min: 0.6,
                phi_max: 0.5,
            }),
            Some(ScalingFit {
                a: f64::NAN,
                b: 1.0,
                phi_min: 0.5,
                phi_max: 0.6,
            }),
            None,
            None,
        ];
        let svg = scalings_svg(2, &points(), &bad, None, None);
        assert!(polylines(&svg, FIT).is_empty());
        assert!(!svg.contains("NaN"));
    }

    #[test]
    fn no_points_is_a_valid_figure_saying_so() {
        let svg = scalings_svg(2, &[], &[None; 4], None, None);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("\nno points\n").count(), 4);
        assert!(!svg.contains("<circle"));
        assert!(!svg.contains("NaN"));
    }

    /// The PNG's width and height from its IHDR chunk, after checking the
    /// signature, and the image decoded whole by the png crate's decoder.
    #[test]
    fn the_png_decodes_to_the_figure_size() {
        let bytes =
            scalings_png(3, &points(), &fits(), Some(0.611), Some(0.32)).unwrap_or_else(|e| {
                panic!("{e} (the PNG test needs a font: apt-get install fonts-dejavu-core)")
            });
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(&bytes[12..16], b"IHDR");
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), SCALINGS_SIZE);
        let mut reader = png::Decoder::new(std::io::Cursor::new(&bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), SCALINGS_SIZE);
        let rgb = &buf[..info.buffer_size()];
        // Not blank: the point colours are there, and dark text pixels.
        let has = |c: RGBColor| rgb.chunks(3).any(|p| p == [c.0, c.1, c.2]);
        assert!(has(FAMILY_COLORS[0]) && has(FAMILY_COLORS[2]));
        assert!(rgb.chunks(3).filter(|p| p.iter().all(|&v| v < 80)).count() > 1000);
        // Drawing the PNG (which registers the font) leaves the SVG as it was.
        let svg = scalings_svg(3, &points(), &fits(), Some(0.611), Some(0.32));
        assert_eq!(
            svg,
            scalings_svg(3, &points(), &fits(), Some(0.611), Some(0.32))
        );
    }
}
