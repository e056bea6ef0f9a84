//! The figures of a run, drawn with plotters: `terms.svg` and `profiles.svg`
//! of a profiles.json value, and the kit the sweep's Fig. 2
//! ([`super::scalings`]) shares with them (font, PNG encoding, tick labels,
//! legends).
//!
//! `terms.svg` shows the terms of the temperature equation (production `P`,
//! diffusion `D`, `−χ`, residual `R`) over the mean dissipation `⟨χ⟩` of the
//! bins inside the gap (the paper's Fig. 1b,c); `profiles.svg` has one panel
//! each for the packing fraction `φ`, the mean velocity `⟨u_x⟩`, the granular
//! temperature `T`, the pressure `p` and the friction `μ = |σ_xy|/p`.
//! Everything is against `y/d̄` (vertical), with ± one standard error as a
//! band (the bins' `f_se`), the bulk bins shaded, the outer edges of the bins
//! inside the gap dashed and a zero line where 0 lies on the value axis.
//! Values are in the simulator's units as the data are: lengths in `d̄`,
//! stresses in units of `E*`, velocities in `√(E*/ρ)`, `T` in `E*/ρ`
//! (simulator/README.md, Units). An undefined value (`null`) or one without
//! an error is a gap in its line or band, never a NaN.
//!
//! Text: the SVG files name the font family (`sans-serif`) and leave the
//! glyphs to the viewer; no plotters call used here measures text, so the
//! SVG bytes depend on the report only, not on the fonts of the machine.
//! The PNG figures ([`super::scalings::scalings_png`]) rasterise text with `ab_glyph`
//! from a font file found on the system ([`FONT_FILES`], or
//! `GRAINFLOW_FONT`); without one it fails with [`PlotError::Font`].

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde_json::Value as Json;
use std::fmt::Display;
use std::path::PathBuf;
use std::sync::OnceLock;

/// The font family named in the figures.
pub(crate) const FONT: &str = "sans-serif";

/// Where the PNG figures look for their font, in order, after the file
/// named by the environment variable `GRAINFLOW_FONT`: DejaVu Sans as
/// Debian/Ubuntu (`fonts-dejavu-core`), Arch and Fedora install it.
pub const FONT_FILES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Why the PNG figures have no font.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FontError {
    /// None of the candidate files exists.
    #[error(
        "no font for the PNG figures: none of {tried} exists (Debian: apt-get install \
         fonts-dejavu-core, or set GRAINFLOW_FONT to a .ttf file); the SVG figures need none"
    )]
    Missing {
        /// The files tried, comma-separated.
        tried: String,
    },
    /// The file exists but is not a font ab_glyph reads.
    #[error("the font file {} is not a TrueType/OpenType font", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
    },
}

/// A PNG figure that could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No usable font.
    #[error(transparent)]
    Font(#[from] FontError),
    /// plotters refused to draw.
    #[error("drawing the figure: {0}")]
    Draw(String),
    /// The PNG encoder failed.
    #[error("encoding the PNG: {0}")]
    Encode(#[from] png::EncodingError),
}

/// The first readable file of `candidates`, with its bytes.
pub(crate) fn find_font(candidates: &[PathBuf]) -> Result<(PathBuf, Vec<u8>), FontError> {
    for path in candidates {
        if let Ok(bytes) = std::fs::read(path) {
            return Ok((path.clone(), bytes));
        }
    }
    Err(FontError::Missing {
        tried: candidates
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    })
}

/// Registers the bitmap font with plotters, once per process (its bytes
/// are kept for the process's life: plotters wants them `'static`).
pub(crate) fn bitmap_font() -> Result<(), FontError> {
    static STATE: OnceLock<Result<(), FontError>> = OnceLock::new();
    STATE
        .get_or_init(|| {
            let mut candidates: Vec<PathBuf> = std::env::var_os("GRAINFLOW_FONT")
                .map(PathBuf::from)
                .into_iter()
                .collect();
            candidates.extend(FONT_FILES.iter().map(PathBuf::from));
            let (path, bytes) = find_font(&candidates)?;
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font(FONT, FontStyle::Normal, bytes)
                .map_err(|_| FontError::Invalid { path })
        })
        .clone()
}

/// Display errors as strings (plotters' error types differ by backend).
pub(crate) trait DrawResult<T> {
    /// The error as its message.
    fn ds(self) -> Result<T, String>;
}

impl<T, E: Display> DrawResult<T> for Result<T, E> {
    fn ds(self) -> Result<T, String> {
        self.map_err(|e| e.to_string())
    }
}

/// An SVG document of `size` drawn by `draw`; a figure that fails to draw
/// becomes a valid SVG saying why.
pub(crate) fn render_svg(
    size: (u32, u32),
    draw: impl for<'a> FnOnce(&DrawingArea<SVGBackend<'a>, Shift>) -> Result<(), String>,
) -> String {
    let mut out = String::new();
    let result = {
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        let r = draw(&root).and_then(|()| root.present().ds());
        drop(root);
        r
    };
    match result {
        Ok(()) => {
            out.push('\n');
            out
        }
        Err(e) => format!(
            r#"<svg width="{w}" height="{h}" xmlns="http://www.w3.org/2000/svg"><text x="10" y="20" font-family="{FONT}">figure failed: {}</text></svg>
"#,
            xml_escape(&e),
            w = size.0,
            h = size.1
        ),
    }
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A PNG image (8-bit RGB) of `size` drawn by `draw`, text in the bitmap
/// font ([`bitmap_font`]).
pub(crate) fn render_png(
    size: (u32, u32),
    draw: impl for<'a> FnOnce(&DrawingArea<BitMapBackend<'a>, Shift>) -> Result<(), String>,
) -> Result<Vec<u8>, PlotError> {
    bitmap_font()?;
    let mut rgb = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        draw(&root).map_err(PlotError::Draw)?;
        root.present().ds().map_err(PlotError::Draw)?;
    }
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, size.0, size.1);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(&rgb)?;
    writer.finish()?;
    Ok(out)
}

/// A tick label of `v` on an axis spanning `span`: fixed decimals fine
/// enough for a fifth of the span (the first digit of the step), scientific for magnitudes below 1e−3 or
/// from 1e5; never `-0`.
pub(crate) fn tick_label(v: f64, span: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    let span = span.abs();
    if v == 0.0 || (span > 0.0 && v.abs() < span * 1e-9) {
        return "0".to_string();
    }
    let magnitude = v.abs().max(span);
    if !(1e-3..1e5).contains(&magnitude) {
        return format!("{v:.1e}");
    }
    // plotters' steps are 1, 2 or 5 times a power of 10, at least a fifth
    // of the span: the decimals of a fifth show every tick apart.
    let step = span / 5.0;
    let decimals = if step > 0.0 {
        (-step.log10().floor()).clamp(0.0, 6.0) as usize
    } else {
        3
    };
    format!("{v:.decimals$}")
}

/// The range of the finite `values`, padded by `pad` of its width on each
/// side; a single value gets a width of 10 % of itself (2 at 0).
pub(crate) fn axis_range(values: impl IntoIterator<Item = f64>, pad: f64) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc: Option<(f64, f64)>, v| {
            Some(acc.map_or((v, v), |(a, b)| (a.min(v), b.max(v))))
        })?;
    if hi > lo {
        let w = hi - lo;
        return Some((lo - pad * w, hi + pad * w));
    }
    let half = if lo == 0.0 { 1.0 } else { 0.05 * lo.abs() };
    Some((lo - half, lo + half))
}

/// A legend swatch.
#[derive(Clone, Copy)]
pub(crate) enum Mark {
    /// A solid line.
    Line(RGBColor),
    /// A dashed line.
    Dashed(RGBColor),
    /// A filled square (a translucent one for a band or a region).
    Square(RGBAColor),
}

/// A legend in one row from `(x, y)` (the row's vertical centre): each
/// entry's swatch and name, spaced by an estimate of the text's width (6 px
/// a character at 12 px; no font is measured, so the SVG stays the same on
/// every machine).
pub(crate) fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    entries: &[(String, Mark)],
) -> Result<(), String> {
    let style = TextStyle::from((FONT, 12).into_font())
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let (mut x, y) = at;
    for (name, mark) in entries {
        match *mark {
            Mark::Line(c) => area
                .draw(&PathElement::new(
                    vec![(x, y), (x + 22, y)],
                    c.stroke_width(2),
                ))
                .ds()?,
            Mark::Dashed(c) => {
                for k in 0..3 {
                    area.draw(&PathElement::new(
                        vec![(x + 8 * k, y), (x + 8 * k + 5, y)],
                        c.stroke_width(2),
                    ))
                    .ds()?;
                }
            }
            Mark::Square(c) => area
                .draw(&Rectangle::new(
                    [(x + 5, y - 6), (x + 17, y + 6)],
                    c.filled(),
                ))
                .ds()?,
        }
        area.draw_text(name, &style, (x + 27, y)).ds()?;
        x += 27 + 6 * name.chars().count() as i32 + 22;
    }
    Ok(())
}

/// Draws `text` centred at the top of `area`, `dy` pixels down.
pub(crate) fn title<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
    size: u32,
    dy: i32,
) -> Result<(), String> {
    let style = TextStyle::from((FONT, size).into_font())
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Top));
    let w = area.dim_in_pixel().0 as i32;
    area.draw_text(text, &style, (w / 2, dy)).ds()
}

/// The colour of a note.
const NOTE: RGBColor = RGBColor(0x66, 0x66, 0x66);

/// Draws `text` in the middle of `area`.
pub(crate) fn centre_note<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
) -> Result<(), String> {
    let style = TextStyle::from((FONT, 14).into_font())
        .color(&NOTE)
        .pos(Pos::new(HPos::Center, VPos::Center));
    let (w, h) = area.dim_in_pixel();
    area.draw_text(text, &style, (w as i32 / 2, h as i32 / 2))
        .ds()
}

// ---- the per-run figures ----

const BLUE_: RGBColor = RGBColor(0x1f, 0x77, 0xb4);
const ORANGE_: RGBColor = RGBColor(0xff, 0x7f, 0x0e);
const GREEN_: RGBColor = RGBColor(0x2c, 0xa0, 0x2c);
const RED_: RGBColor = RGBColor(0xd6, 0x27, 0x28);
const PURPLE_: RGBColor = RGBColor(0x94, 0x67, 0xbd);
const GREY_: RGBColor = RGBColor(0x7f, 0x7f, 0x7f);
/// The bulk bins' shading.
const BULK: RGBAColor = RGBAColor(0xe8, 0xc5, 0x4a, 0.18);
/// The gap faces' dashes.
const FACE: RGBColor = RGBColor(0x55, 0x55, 0x55);

/// A value with its standard error, at one `y`.
type Sample = Option<(f64, Option<f64>)>;

/// One quantity against `y/d̄`.
struct Curve {
    name: &'static str,
    color: RGBColor,
    /// `(y/d̄, value and error)` bottom to top.
    samples: Vec<(f64, Sample)>,
}

/// One panel: a title, the value axis' label and its curves.
struct Panel {
    title: &'static str,
    x_desc: &'static str,
    curves: Vec<Curve>,
    /// Whether the value range includes 0.
    with_zero: bool,
}

/// What every panel of a figure shares: the `y` axis and the regions.
struct Frame {
    y_desc: String,
    y_range: (f64, f64),
    /// The outer edges of the bins inside the gap.
    gap: Option<(f64, f64)>,
    /// The outer edges of the bulk bins.
    bulk: Option<(f64, f64)>,
    /// A heading: run, dimension, frames.
    heading: String,
}

/// The bins of a profiles.json value, each with its `y/d̄` (finite).
struct Bins<'a> {
    bins: Vec<(f64, &'a Json)>,
    frame: Frame,
}

fn finite(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

impl<'a> Bins<'a> {
    fn of(profiles: &'a Json) -> Self {
        let summary = &profiles["summary"];
        let d = finite(summary["mean_diameter"].as_f64()).filter(|&d| d > 0.0);
        let scale = d.unwrap_or(1.0);
        let bins: Vec<(f64, &Json)> = profiles["bins"]
            .as_array()
            .map_or(&[][..], |v| v.as_slice())
            .iter()
            .filter_map(|b| finite(b["y"].as_f64()).map(|y| (y / scale, b)))
            .collect();
        let spacing = finite(summary["bin_spacing"].as_f64())
            .filter(|&h| h > 0.0)
            .map(|h| h / scale)
            .or_else(|| {
                bins.windows(2)
                    .map(|w| (w[1].0 - w[0].0).abs())
                    .filter(|h| *h > 0.0)
                    .reduce(f64::min)
            })
            .unwrap_or(0.0);
        let extent = |pick: &dyn Fn(&Json) -> bool| {
            axis_range(bins.iter().filter(|(_, b)| pick(b)).map(|&(y, _)| y), 0.0).map(
                |(lo, hi)| {
                    if bins.iter().filter(|(_, b)| pick(b)).count() == 1 {
                        let y = (lo + hi) / 2.0;
                        (y - spacing / 2.0, y + spacing / 2.0)
                    } else {
                        (lo - spacing / 2.0, hi + spacing / 2.0)
                    }
                },
            )
        };
        let y_range = extent(&|_| true).unwrap_or((0.0, 1.0));
        let y_range = if y_range.1 > y_range.0 {
            y_range
        } else {
            (y_range.0 - 0.5, y_range.0 + 0.5)
        };
        let gap = extent(&|b| b["inside_gap"].as_bool().unwrap_or(false));
        let bulk = extent(&|b| b["bulk"].as_bool().unwrap_or(false));
        let y_desc = if d.is_some() {
            "y / d̄".to_string()
        } else {
            "y (simulation length units)".to_string()
        };
        let mut heading = summary["run_id"].as_str().unwrap_or("run").to_string();
        if let Some(dim) = summary["dim"].as_u64().filter(|&d| d > 0) {
            heading.push_str(&format!(" · {dim}D"));
        }
        if let Some(n) = summary["frames_used"].as_u64() {
            heading.push_str(&format!(" · {n} frames in the ensemble"));
        }
        Bins {
            bins,
            frame: Frame {
                y_desc,
                y_range,
                gap,
                bulk,
                heading,
            },
        }
    }

    /// The curve of the value `get` with the error `get_se`, both scaled
    /// by `scale`.
    fn curve(
        &self,
        name: &'static str,
        color: RGBColor,
        scale: f64,
        get: impl Fn(&Json) -> Option<f64>,
        get_se: impl Fn(&Json) -> Option<f64>,
    ) -> Curve {
        let samples = self
            .bins
            .iter()
            .map(|&(y, b)| {
                let v = finite(get(b).map(|v| v * scale));
                let se = finite(get_se(b).map(|s| (s * scale).abs()));
                (y, v.map(|v| (v, se)))
            })
            .collect();
        Curve {
            name,
            color,
            samples,
        }
    }
}

/// The runs of consecutive samples for which `keep` gives a value.
fn runs<T>(samples: &[(f64, Sample)], keep: impl Fn(f64, Sample) -> Option<T>) -> Vec<Vec<T>> {
    let mut out: Vec<Vec<T>> = Vec::new();
    let mut open = false;
    for &(y, s) in samples {
        match keep(y, s) {
            Some(t) => {
                if !open {
                    out.push(Vec::new());
                    open = true;
                }
                if let Some(last) = out.last_mut() {
                    last.push(t);
                }
            }
            None => open = false,
        }
    }
    out
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    frame: &Frame,
) -> Result<(), String> {
    let (head, body) = area.split_vertically(26);
    title(&head, panel.title, 14, 6)?;
    let values = panel.curves.iter().flat_map(|c| {
        c.samples.iter().filter_map(|s| s.1).flat_map(|(v, se)| {
            let e = se.unwrap_or(0.0);
            [v - e, v + e]
        })
    });
    let defined = panel
        .curves
        .iter()
        .any(|c| c.samples.iter().any(|s| s.1.is_some()));
    let zero = panel.with_zero.then_some(0.0);
    let range = axis_range(values.chain(zero), 0.06).filter(|_| defined);
    let Some((x0, x1)) = range else {
        return centre_note(&body, "no data");
    };
    let (y0, y1) = frame.y_range;
    let mut chart = ChartBuilder::on(&body)
        .margin_right(14)
        .margin_top(4)
        .x_label_area_size(46)
        .y_label_area_size(54)
        .build_cartesian_2d(x0..x1, y0..y1)
        .ds()?;
    if let Some((b0, b1)) = frame.bulk {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x0, b0.max(y0)), (x1, b1.min(y1))],
                BULK.filled(),
            )))
            .ds()?;
    }
    let x_fmt = |v: &f64| tick_label(*v, x1 - x0);
    let y_fmt = |v: &f64| tick_label(*v, y1 - y0);
    chart
        .configure_mesh()
        .x_labels(5)
        .y_labels(8)
        .x_desc(panel.x_desc)
        .y_desc(frame.y_desc.as_str())
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 11))
        .axis_desc_style((FONT, 12))
        .bold_line_style(BLACK.mix(0.08))
        .light_line_style(TRANSPARENT)
        .draw()
        .ds()?;
    if x0 < 0.0 && 0.0 < x1 {
        chart
            .draw_series(LineSeries::new(
                [(0.0, y0), (0.0, y1)],
                BLACK.mix(0.7).stroke_width(1),
            ))
            .ds()?;
    }
    if let Some((g0, g1)) = frame.gap {
        for g in [g0, g1] {
            chart
                .draw_series(DashedLineSeries::new(
                    [(x0, g), (x1, g)],
                    6,
                    4,
                    FACE.stroke_width(1),
                ))
                .ds()?;
        }
    }
    for c in &panel.curves {
        let bands = runs(&c.samples, |y, s| {
            s.and_then(|(v, se)| se.map(|e| (y, v, e)))
        });
        for band in bands {
            if band.len() == 1 {
                let (y, v, e) = band[0];
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(v - e, y), (v + e, y)],
                        c.color.mix(0.5).stroke_width(3),
                    )))
                    .ds()?;
                continue;
            }
            let outline: Vec<(f64, f64)> = band
                .iter()
                .map(|&(y, v, e)| (v - e, y))
                .chain(band.iter().rev().map(|&(y, v, e)| (v + e, y)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    c.color.mix(0.22).filled(),
                )))
                .ds()?;
        }
        for line in runs(&c.samples, |y, s| s.map(|(v, _)| (v, y))) {
            if line.len() == 1 {
                chart
                    .draw_series(std::iter::once(Circle::new(line[0], 3, c.color.filled())))
                    .ds()?;
            } else {
                chart
                    .draw_series(LineSeries::new(line, c.color.stroke_width(2)))
                    .ds()?;
            }
        }
    }
    Ok(())
}

/// A figure: a heading, a legend row, then `panels` side by side.
fn figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    heading: &str,
    entries: &[(String, Mark)],
    panels: &[Panel],
    frame: &Frame,
) -> Result<(), String> {
    root.fill(&WHITE).ds()?;
    let (top, body) = root.split_vertically(58);
    title(&top, heading, 15, 6)?;
    legend(&top, (16, 42), entries)?;
    let areas = body.split_evenly((1, panels.len().max(1)));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel, frame)?;
    }
    Ok(())
}

/// The entries of the regions and the bands.
fn region_entries(frame: &Frame) -> Vec<(String, Mark)> {
    let mut e = vec![(
        "± 1 standard error".to_string(),
        Mark::Square(GREY_.mix(0.3)),
    )];
    if frame.bulk.is_some() {
        e.push(("bulk bins".to_string(), Mark::Square(BULK)));
    }
    if frame.gap.is_some() {
        e.push((
            "edges of the bins inside the gap".to_string(),
            Mark::Dashed(FACE),
        ));
    }
    e
}

/// Width of one profiles.svg panel, and the figures' height.
const PANEL_W: u32 = 260;
const FIG_H: u32 = 520;

/// `profiles.svg` of a profiles.json value (see [`crate::report::profiles`]):
/// `φ`, `⟨u_x⟩`, `T`, `p`, `μ` against `y/d̄`, each with its error band.
pub fn profiles_svg(profiles: &Json) -> String {
    let bins = Bins::of(profiles);
    let f = |k: &'static str| move |b: &Json| b[k].as_f64();
    let panels = vec![
        Panel {
            title: "packing fraction φ",
            x_desc: "φ",
            curves: vec![bins.curve("φ", BLUE_, 1.0, f("phi"), f("phi_se"))],
            with_zero: false,
        },
        Panel {
            title: "mean velocity ⟨u_x⟩",
            x_desc: "⟨u_x⟩  [√(E*/ρ)]",
            curves: vec![bins.curve(
                "⟨u_x⟩",
                ORANGE_,
                1.0,
                |b| b["u"][0].as_f64(),
                |b| b["u_se"][0].as_f64(),
            )],
            with_zero: false,
        },
        Panel {
            title: "granular temperature T",
            x_desc: "T  [E*/ρ]",
            curves: vec![bins.curve("T", RED_, 1.0, f("T"), f("T_se"))],
            with_zero: false,
        },
        Panel {
            title: "pressure p",
            x_desc: "p  [E*]",
            curves: vec![bins.curve("p", PURPLE_, 1.0, f("p"), f("p_se"))],
            with_zero: false,
        },
        Panel {
            title: "friction μ = |σ_xy|/p",
            x_desc: "μ",
            curves: vec![bins.curve("μ", GREEN_, 1.0, f("mu"), f("mu_se"))],
            with_zero: false,
        },
    ];
    let entries = region_entries(&bins.frame);
    let heading = format!("{} · profiles against y", bins.frame.heading);
    let w = PANEL_W * panels.len() as u32;
    render_svg((w, FIG_H), |root| {
        figure(root, &heading, &entries, &panels, &bins.frame)
    })
}

/// `terms.svg` of a profiles.json value: `P`, `D`, `−χ` and `R` against
/// `y/d̄`, over the mean `χ` of the bins inside the gap (1 when it is 0 or
/// unknown), each with its error band.
pub fn terms_svg(profiles: &Json) -> String {
    let bins = Bins::of(profiles);
    let chis: Vec<f64> = bins
        .bins
        .iter()
        .filter(|(_, b)| b["inside_gap"].as_bool().unwrap_or(true))
        .filter_map(|(_, b)| finite(b["chi"].as_f64()))
        .collect();
    let chi_mean = (!chis.is_empty())
        .then(|| chis.iter().sum::<f64>() / chis.len() as f64)
        .filter(|&m| m != 0.0);
    let scale = 1.0 / chi_mean.unwrap_or(1.0);
    let f = |k: &'static str| move |b: &Json| b[k].as_f64();
    let se = |k: &'static str| move |b: &Json| b[&format!("{k}_se")].as_f64();
    let curves = vec![
        bins.curve("P", BLUE_, scale, f("production"), se("production")),
        bins.curve("D", ORANGE_, scale, f("diffusion"), se("diffusion")),
        bins.curve("−χ", RED_, -scale, f("chi"), se("chi")),
        bins.curve("R", GREY_, scale, f("residual"), se("residual")),
    ];
    let mut entries: Vec<(String, Mark)> = curves
        .iter()
        .map(|c| (c.name.to_string(), Mark::Line(c.color)))
        .collect();
    entries.extend(region_entries(&bins.frame));
    let panels = [Panel {
        title: "terms of the temperature equation",
        x_desc: if chi_mean.is_some() {
            "term / ⟨χ⟩ of the bins inside the gap (dimensionless)"
        } else {
            "term  [simulation units: no ⟨χ⟩ to scale by]"
        },
        curves,
        with_zero: true,
    }];
    let heading = match chi_mean {
        Some(m) => format!("{} · P + D − χ = R, over ⟨χ⟩ = {m:.4e}", bins.frame.heading),
        None => format!("{} · P + D − χ = R", bins.frame.heading),
    };
    render_svg((720, FIG_H + 40), |root| {
        figure(root, &heading, &entries, &panels, &bins.frame)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A profiles.json value of `n` bins with smooth profiles; bin 0 is
    /// outside the gap, the middle third is the bulk; `T` is null in bin
    /// `hole` (if any).
    fn profiles(n: usize, hole: Option<usize>) -> Json {
        let bins: Vec<Json> = (0..n)
            .map(|k| {
                let y = 0.5 + k as f64;
                let t = if Some(k) == hole {
                    Json::Null
                } else {
                    (1e-4 * (1.0 + 0.1 * y)).into()
                };
                serde_json::json!({
                    "y": y, "inside_gap": k > 0 && k + 1 < n,
                    "bulk": k >= n / 3 && k < 2 * n / 3,
                    "phi": 0.6 - 0.001 * y, "phi_se": 0.002,
                    "u": [0.01 * y - 0.05, 0.0, 0.0], "u_se": [1e-4, 0.0, 0.0],
                    "T": t, "T_se": 1e-6, "p": 1e-3, "p_se": 1e-5,
                    "mu": 0.3, "mu_se": 0.01,
                    "production": 2e-6, "production_se": 1e-7,
                    "diffusion": -0.5e-6, "diffusion_se": 1e-7,
                    "chi": 1.5e-6, "chi_se": 1e-7,
                    "residual": 0.0, "residual_se": 2e-7,
                })
            })
            .collect();
        serde_json::json!({"bins": bins, "summary": {"run_id": "test-run", "dim": 3,
            "mean_diameter": 1.0, "bin_spacing": 1.0, "frames_used": 100}})
    }

    fn count_fill(svg: &str, color: RGBColor) -> usize {
        let hex = format!("#{:02X}{:02X}{:02X}", color.0, color.1, color.2);
        svg.lines()
            .filter(|l| l.starts_with("<polygon") && l.contains(&format!("fill=\"{hex}\"")))
            .count()
    }

    #[test]
    fn profiles_and_terms_have_axes_bands_and_no_nan() {
        let p = profiles(12, None);
        let s = profiles_svg(&p);
        assert!(
            s.starts_with("<svg") && s.trim_end().ends_with("</svg>"),
            "{s}"
        );
        for label in [
            "y / d̄",
            "⟨u_x⟩  [√(E*/ρ)]",
            "T  [E*/ρ]",
            "p  [E*]",
            "bulk bins",
        ] {
            assert!(s.contains(label), "{label} missing");
        }
        // One band per quantity, in its colour.
        for c in [BLUE_, ORANGE_, RED_, PURPLE_, GREEN_] {
            assert_eq!(count_fill(&s, c), 1, "{c:?}");
        }
        assert!(!s.contains("NaN") && !s.contains("inf"));
        let t = terms_svg(&p);
        for c in [BLUE_, ORANGE_, RED_, GREY_] {
            assert_eq!(count_fill(&t, c), 1, "{c:?}");
        }
        assert!(t.contains("over ⟨χ⟩ = 1.5000e-6"), "{t}");
        assert!(!t.contains("NaN") && !t.contains("inf"));
        // The same report gives the same bytes.
        assert_eq!(profiles_svg(&p), s);
        assert_eq!(terms_svg(&p), t);
    }

    #[test]
    fn a_null_splits_the_line_and_the_band() {
        let s = profiles_svg(&profiles(12, Some(5)));
        assert_eq!(count_fill(&s, RED_), 2);
        assert_eq!(count_fill(&s, BLUE_), 1);
        assert!(!s.contains("NaN"));
    }

    #[test]
    fn empty_profiles_say_no_data() {
        for s in [
            profiles_svg(&serde_json::json!({})),
            terms_svg(&serde_json::json!({})),
        ] {
            assert!(s.starts_with("<svg") && s.contains("no data"), "{s}");
            assert!(!s.contains("NaN"));
        }
    }

    #[test]
    fn tick_labels_are_short_and_never_negative_zero() {
        assert_eq!(tick_label(0.25, 2.0), "0.2");
        assert_eq!(tick_label(30.0, 30.0), "30");
        assert_eq!(tick_label(-1e-12, 1.0), "0");
        assert_eq!(tick_label(2e-5, 1e-4), "2.0e-5");
        assert_eq!(tick_label(0.6, 0.05), "0.60");
        assert_eq!(tick_label(f64::NAN, 1.0), "");
        assert_eq!(axis_range([1.0, f64::NAN, 3.0], 0.0), Some((1.0, 3.0)));
        assert_eq!(axis_range([0.0], 0.0), Some((-1.0, 1.0)));
        assert_eq!(axis_range([f64::INFINITY], 0.0), None);
    }

    #[test]
    fn a_missing_font_is_an_error_naming_the_files() {
        let e = find_font(&[PathBuf::from("/nonexistent/a.ttf")]).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("/nonexistent/a.ttf") && msg.contains("fonts-dejavu-core"),
            "{msg}"
        );
    }
}
