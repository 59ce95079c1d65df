//! SVG figures (plotters, SVG backend): stacked panels of per-measurement
//! series, and on top of them the scalar-error figure of paper Figs. 4–7
//! (scalar error of each measurement before and after calibration).
//!
//! The functions return the SVG document as a string; writing it is the
//! caller's business.

use crate::error::{Error, Result};
use crate::model::metrics::{self, rms_eq8};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::fmt::Write;

/// One series of a panel: a value per measurement, drawn as a line with
/// markers, in measurement order.
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// Legend text.
    pub label: &'a str,
    /// The values, one per measurement (x = 1, 2, ...).
    pub values: &'a [f64],
    /// Colour as RGB.
    pub rgb: (u8, u8, u8),
}

/// One panel: series sharing an x axis (measurement number) and a y axis.
#[derive(Debug, Clone)]
pub struct Panel<'a> {
    /// Caption above the panel.
    pub caption: String,
    /// Label of the y axis, with its unit, e.g. `scalar error (nT)`.
    pub y_label: String,
    /// The series.
    pub series: Vec<Series<'a>>,
}

/// Size of a figure and the label of its shared x axis.
#[derive(Debug, Clone)]
pub struct Figure<'a> {
    /// Title of the whole figure.
    pub title: String,
    /// Label of the x axis, e.g. `measurement number`.
    pub x_label: String,
    /// Panels, top to bottom.
    pub panels: Vec<Panel<'a>>,
    /// Width and height in pixels.
    pub size: (u32, u32),
}

/// Colour of "before calibration" series.
pub const BEFORE_RGB: (u8, u8, u8) = (200, 40, 40);
/// Colour of "after calibration" series.
pub const AFTER_RGB: (u8, u8, u8) = (30, 80, 200);

fn plot_err<E: std::fmt::Debug>(e: E) -> Error {
    Error::Plot {
        plot: "figure".into(),
        message: format!("{e:?}"),
    }
}

/// Draws `figure` as SVG: panels stacked vertically, each with a zero line,
/// its series as lines with markers, and a legend.
pub fn figure_svg(figure: &Figure) -> Result<String> {
    if figure.panels.is_empty() {
        return Err(Error::Plot {
            plot: figure.title.to_string(),
            message: "a figure needs at least one panel".into(),
        });
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, figure.size).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let root = root
            .titled(&figure.title, ("sans-serif", 22))
            .map_err(plot_err)?;
        let areas = root.split_evenly((figure.panels.len(), 1));
        for (area, panel) in areas.iter().zip(&figure.panels) {
            draw_panel(area, panel, &figure.x_label)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(svg)
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
    x_label: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let n = panel
        .series
        .iter()
        .map(|s| s.values.len())
        .max()
        .unwrap_or(0)
        .max(1);
    let peak = panel
        .series
        .iter()
        .flat_map(|s| s.values.iter())
        .filter(|v| v.is_finite())
        .fold(0.0f64, |a, v| a.max(v.abs()));
    let y = if peak > 0.0 {
        nice_ceil(peak * 1.15)
    } else {
        1.0
    };
    let x_max = n as f64 + 0.5;
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.caption, ("sans-serif", 17))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(70)
        .build_cartesian_2d(0.5f64..x_max, -y..y)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(&panel.y_label)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .light_line_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 15))
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(LineSeries::new(
            [(0.5, 0.0), (x_max, 0.0)],
            BLACK.mix(0.5).stroke_width(1),
        ))
        .map_err(plot_err)?;
    // Markers only when they stay readable.
    let marker = if n <= 120 { 3 } else { 0 };
    for s in &panel.series {
        let color = RGBColor(s.rgb.0, s.rgb.1, s.rgb.2);
        let pts: Vec<(f64, f64)> = s
            .values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(i, v)| ((i + 1) as f64, *v))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(1)))
            .map_err(plot_err)?
            .label(s.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        if marker > 0 {
            chart
                .draw_series(
                    pts.iter()
                        .map(|&(x, y)| Circle::new((x, y), marker, color.filled())),
                )
                .map_err(plot_err)?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(plot_err)?;
    Ok(())
}

/// The smallest of 1, 2, 2.5, 5, 7.5 × 10ⁿ at or above `x` (a tidy axis limit).
fn nice_ceil(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 7.5, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|v| *v >= x)
        .unwrap_or(10.0 * p)
}

/// What [`scalar_error_svg`] draws.
#[derive(Debug, Clone, Copy)]
pub struct ScalarErrors<'a> {
    /// Figure title.
    pub title: &'a str,
    /// Scalar errors `|m_k| - F_k` before calibration, one per measurement.
    pub before: &'a [f64],
    /// Scalar errors `|B(m_k)| - F_k` after calibration.
    pub after: &'a [f64],
    /// What "after" is, e.g. `after linear calibration`.
    pub after_label: &'a str,
    /// Unit of the errors, e.g. `nT`.
    pub unit: &'a str,
}

/// The figure of paper Figs. 4–7: scalar error per measurement before
/// calibration (top) and after it (bottom), each with its eq. 8 RMS in the
/// legend. Two panels, because the errors after are an order of magnitude
/// smaller than before.
pub fn scalar_error_svg(e: &ScalarErrors) -> Result<String> {
    let before_label = format!(
        "raw |m| - F: RMS {:.1} {}",
        rms_eq8(e.before.iter().copied()),
        e.unit
    );
    let after_label = format!(
        "calibrated |B| - F: RMS {:.1} {}",
        rms_eq8(e.after.iter().copied()),
        e.unit
    );
    let y_label = format!("scalar error |B| - F ({})", e.unit);
    let figure = Figure {
        title: e.title.to_string(),
        x_label: "measurement number".into(),
        panels: vec![
            Panel {
                caption: "Before calibration".into(),
                y_label: y_label.clone(),
                series: vec![Series {
                    label: &before_label,
                    values: e.before,
                    rgb: BEFORE_RGB,
                }],
            },
            Panel {
                caption: capitalise(e.after_label),
                y_label,
                series: vec![Series {
                    label: &after_label,
                    values: e.after,
                    rgb: AFTER_RGB,
                }],
            },
        ],
        size: (900, 700),
    };
    figure_svg(&figure)
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
}

// ---- Quality plots of `fluxcal report` (see crate::report) ----

/// Most points drawn per scatter series: above this every k-th sample is drawn
/// (all samples still enter the histogram and the figures).
pub const MAX_POINTS: usize = 5000;

/// An error maker naming the plot.
fn named_err(plot: &str) -> impl Fn(String) -> Error + '_ {
    move |message| Error::Plot {
        plot: plot.into(),
        message,
    }
}

/// `(lo, hi)` of finite values, padded by 5 % (and widened when flat).
fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05)
        .max(hi.abs().max(lo.abs()) * 1e-9)
        .max(1e-12);
    (lo - pad, hi + pad)
}

/// Indices of the samples drawn: all, or every k-th up to [`MAX_POINTS`].
fn drawn(n: usize) -> (Vec<usize>, usize) {
    let step = n.div_ceil(MAX_POINTS).max(1);
    ((0..n).step_by(step).collect(), step)
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// Axis label text: no trailing `.0`, at most 4 significant digits.
fn label(v: &f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1000.0 || (v.fract() == 0.0 && a < 1e15) {
        format!("{v:.0}")
    } else if a >= 0.01 {
        let digits = (3 - a.log10().floor() as i32).max(0) as usize;
        let t = format!("{v:.digits$}");
        if t.contains('.') {
            t.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            t
        }
    } else {
        format!("{v:.2e}")
    }
}

/// A y range for residuals that keeps the bulk readable: median ± 8 robust
/// standard deviations when some samples lie beyond it (those are drawn at
/// the edge, in red), else the full range. Returns the range and the number
/// of samples outside it.
fn residual_range(vals: &[f64]) -> ((f64, f64), usize) {
    let full = range(vals.iter().copied());
    let s = crate::calibrate::robust::robust_scale(vals);
    let mut sorted: Vec<f64> = vals.iter().copied().filter(|x| x.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    if sorted.is_empty() || s.is_nan() || s <= 0.0 {
        return (full, 0);
    }
    let med = sorted[sorted.len() / 2];
    let (lo, hi) = (med - 8.0 * s, med + 8.0 * s);
    let out = vals.iter().filter(|x| **x < lo || **x > hi).count();
    if out == 0 {
        (full, 0)
    } else {
        ((lo, hi), out)
    }
}

/// A scatter panel. With `clip`, the y range is [`residual_range`] and the
/// samples beyond it are drawn as red triangles at the edge.
#[allow(clippy::too_many_arguments)]
fn scatter_panel(
    area: &Area,
    caption: &str,
    x_desc: &str,
    y_desc: &str,
    pts: &[(f64, f64)],
    color: RGBColor,
    zero_line: bool,
    clip: bool,
) -> std::result::Result<(), String> {
    let (x0, x1) = range(pts.iter().map(|p| p.0));
    let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
    let ((y0, y1), outside) = if clip {
        residual_range(&ys)
    } else {
        (range(ys.iter().copied()), 0)
    };
    let caption = if outside > 0 {
        format!("{caption}; {outside} beyond the axis drawn at its edge (red)")
    } else {
        caption.to_string()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_labels(6)
        .y_labels(8)
        .x_label_formatter(&label)
        .y_label_formatter(&label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| e.to_string())?;
    if zero_line && y0 < 0.0 && y1 > 0.0 {
        chart
            .draw_series(LineSeries::new([(x0, 0.0), (x1, 0.0)], BLACK.mix(0.5)))
            .map_err(|e| e.to_string())?;
    }
    chart
        .draw_series(
            pts.iter()
                .filter(|p| p.1 >= y0 && p.1 <= y1)
                .map(|p| Circle::new(*p, 2, color.filled())),
        )
        .map_err(|e| e.to_string())?;
    if outside > 0 {
        chart
            .draw_series(
                pts.iter()
                    .filter(|p| p.1 < y0 || p.1 > y1)
                    .map(|p| TriangleMarker::new((p.0, p.1.clamp(y0, y1)), 5, RED.filled())),
            )
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Histogram of the residuals after calibration over the clipped range of
/// the residual plots (median ± 8 robust standard deviations when needed),
/// with the normal density of the robust standard deviation (MAD · 1.4826)
/// over it: tails above the curve are outliers.
pub fn plot_histogram(after: &[f64], units: &str) -> Result<String> {
    plot_histogram_noted(after, units, "")
}

/// [`plot_histogram`] with `note` after the sample count in the caption
/// (e.g. which samples of a larger set `after` holds).
pub fn plot_histogram_noted(after: &[f64], units: &str, note: &str) -> Result<String> {
    let err = named_err("residual histogram");
    let finite: Vec<f64> = after.iter().copied().filter(|x| x.is_finite()).collect();
    let n = finite.len();
    let ((lo, hi), outside) = residual_range(&finite);
    let shown: Vec<f64> = finite
        .iter()
        .copied()
        .filter(|x| *x >= lo && *x <= hi)
        .collect();
    let bins = ((2.0 * (shown.len() as f64).sqrt()).ceil() as usize).clamp(10, 80);
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0usize; bins];
    for x in &shown {
        counts[(((x - lo) / width) as usize).min(bins - 1)] += 1;
    }
    let rms = metrics::rms_eq8(finite.iter().copied());
    let sigma = crate::calibrate::robust::robust_scale(&finite);
    let peak = counts.iter().copied().max().unwrap_or(1) as f64;
    let gauss_peak = n as f64 * width / (sigma * (std::f64::consts::TAU).sqrt());
    let top = if gauss_peak.is_finite() {
        peak.max(gauss_peak)
    } else {
        peak
    } * 1.1;
    let mut caption = format!(
        "Residuals after calibration: {n} samples{note}, RMS {rms:.3} {units}, robust σ {sigma:.3} {units} (curve: normal density of σ)"
    );
    if outside > 0 {
        let _ = write!(caption, "; {outside} beyond the axis not shown");
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 15))
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(lo..hi, 0.0..top.max(1.0))
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc(format!("|B(m)| - F ({units})"))
            .y_desc("samples")
            .x_labels(10)
            .x_label_formatter(&label)
            .y_label_formatter(&label)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series(counts.iter().enumerate().map(|(b, &c)| {
                let x0 = lo + b as f64 * width;
                Rectangle::new(
                    [(x0, 0.0), (x0 + width, c as f64)],
                    RGBColor(30, 90, 200).mix(0.6).filled(),
                )
            }))
            .map_err(|e| err(e.to_string()))?;
        if sigma > 0.0 && sigma.is_finite() {
            let curve = (0..=200).map(|k| {
                let x = lo + (hi - lo) * k as f64 / 200.0;
                (x, gauss_peak * (-0.5 * (x / sigma).powi(2)).exp())
            });
            chart
                .draw_series(LineSeries::new(
                    curve,
                    RGBColor(200, 60, 40).stroke_width(2),
                ))
                .map_err(|e| err(e.to_string()))?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}

/// Residual after calibration against each axis's raw reading.
pub fn plot_residual_vs_axis(m: &[[f64; 3]], after: &[f64], units: &str) -> Result<String> {
    let err = named_err("residual against axis reading");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1200, 400)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let panels = root.split_evenly((1, 3));
        let (idx, _) = drawn(m.len());
        for (axis, area) in panels.iter().enumerate() {
            let name = ["x", "y", "z"][axis];
            let pts: Vec<(f64, f64)> = idx.iter().map(|&i| (m[i][axis], after[i])).collect();
            scatter_panel(
                area,
                &format!("Residual against raw m_{name}"),
                &format!("m_{name} ({units})"),
                &format!("|B| - F ({units})"),
                &pts,
                RGBColor(30, 90, 200),
                true,
                true,
            )
            .map_err(&err)?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}

/// Lambert azimuthal equal-area projection of a hemisphere's direction:
/// `r = √(2(1 - |u_z|))` at the direction's azimuth.
pub fn lambert(u: [f64; 3]) -> (f64, f64) {
    let r = (2.0 * (1.0 - u[2].abs())).max(0.0).sqrt();
    let h = (u[0] * u[0] + u[1] * u[1]).sqrt();
    if h == 0.0 {
        (0.0, 0.0)
    } else {
        (r * u[0] / h, r * u[1] / h)
    }
}

/// Calibrated field directions on the two hemispheres (equal-area).
pub fn plot_directions(dirs: &[[f64; 3]], title: &str) -> Result<String> {
    let err = named_err("directions on the sphere");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 540)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let root = root
            .titled(title, ("sans-serif", 16))
            .map_err(|e| err(e.to_string()))?;
        let panels = root.split_evenly((1, 2));
        let (idx, _) = drawn(dirs.len());
        let lim = 1.5;
        for (k, area) in panels.iter().enumerate() {
            let upper = k == 0;
            let mut chart = ChartBuilder::on(area)
                .caption(
                    if upper {
                        "upper hemisphere, u_z ≥ 0 (seen from +z)"
                    } else {
                        "lower hemisphere, u_z < 0 (seen from +z)"
                    },
                    ("sans-serif", 14),
                )
                .margin(10)
                .build_cartesian_2d(-lim..lim, -lim..lim)
                .map_err(|e| err(e.to_string()))?;
            let r = 2f64.sqrt();
            // Rings at u_z = ±0.5 and 0 (the cells' band edges) and the axes.
            for z in [0.0f64, 0.5] {
                let rr = (2.0 * (1.0 - z)).sqrt();
                let ring = (0..=180).map(|j| {
                    let a = j as f64 * std::f64::consts::TAU / 180.0;
                    (rr * a.cos(), rr * a.sin())
                });
                let style = if z == 0.0 {
                    BLACK.stroke_width(1)
                } else {
                    RGBColor(190, 190, 190).stroke_width(1)
                };
                chart
                    .draw_series(LineSeries::new(ring, style))
                    .map_err(|e| err(e.to_string()))?;
            }
            for (a, b) in [((-r, 0.0), (r, 0.0)), ((0.0, -r), (0.0, r))] {
                chart
                    .draw_series(LineSeries::new([a, b], RGBColor(210, 210, 210)))
                    .map_err(|e| err(e.to_string()))?;
            }
            chart
                .draw_series(
                    idx.iter()
                        .map(|&i| dirs[i])
                        .filter(|u| (u[2] >= 0.0) == upper)
                        .map(|u| Circle::new(lambert(u), 3, RGBColor(30, 90, 200).filled())),
                )
                .map_err(|e| err(e.to_string()))?;
            for (label, pos) in [("+x", (r + 0.02, 0.02)), ("+y", (0.02, r + 0.02))] {
                chart
                    .draw_series(std::iter::once(Text::new(
                        label,
                        pos,
                        ("sans-serif", 13).into_font(),
                    )))
                    .map_err(|e| err(e.to_string()))?;
            }
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_error_figure_is_svg_with_labels_and_rms() {
        let before: Vec<f64> = (0..36).map(|i| 1500.0 * (i as f64 * 0.7).sin()).collect();
        let after: Vec<f64> = (0..36).map(|i| 60.0 * (i as f64 * 1.3).cos()).collect();
        let svg = scalar_error_svg(&ScalarErrors {
            title: "Symmetric strategy, linear model",
            before: &before,
            after: &after,
            after_label: "after linear calibration",
            unit: "nT",
        })
        .unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..80]);
        for text in [
            "Symmetric strategy, linear model",
            "measurement number",
            "scalar error |B| - F (nT)",
            "After linear calibration",
            &format!("RMS {:.1} nT", rms_eq8(before.iter().copied())),
        ] {
            assert!(svg.contains(text), "missing '{text}'");
        }
        // One marker per measurement in each panel.
        assert_eq!(svg.matches("<circle").count(), 72);
    }

    #[test]
    fn empty_figure_is_an_error_and_tidy_limits() {
        let f = Figure {
            title: "x".into(),
            x_label: "x".into(),
            panels: vec![],
            size: (100, 100),
        };
        assert!(figure_svg(&f).is_err());
        assert_eq!(nice_ceil(1724.0), 2000.0);
        assert_eq!(nice_ceil(230.0), 250.0);
        assert_eq!(nice_ceil(61.0), 75.0);
    }
}

#[cfg(test)]
mod quality_tests {
    use super::*;

    #[test]
    fn lambert_is_equal_area_at_the_rim_and_centre() {
        assert_eq!(lambert([0.0, 0.0, 1.0]), (0.0, 0.0));
        let (x, y) = lambert([1.0, 0.0, 0.0]);
        assert!((x - 2f64.sqrt()).abs() < 1e-12 && y.abs() < 1e-12);
        // The area inside u_z > z0 is 2π(1 - z0) on the sphere, π r² in the
        // projection: r² = 2(1 - z0).
        let z0: f64 = 0.3;
        let (x, _) = lambert([(1.0 - z0 * z0).sqrt(), 0.0, z0]);
        assert!((x * x - 2.0 * (1.0 - z0)).abs() < 1e-12);
    }

    #[test]
    fn labels_are_compact() {
        assert_eq!(label(&-50000.0), "-50000");
        assert_eq!(label(&2.5), "2.5");
        assert_eq!(label(&0.125), "0.125");
        assert_eq!(label(&0.0), "0");
    }

    #[test]
    fn residual_range_clips_gross_outliers_only() {
        let mut v: Vec<f64> = (0..100).map(|i| (i as f64 * 0.37).sin()).collect();
        assert_eq!(residual_range(&v).1, 0);
        v[5] = -400.0;
        let ((lo, hi), out) = residual_range(&v);
        assert_eq!(out, 1);
        assert!(lo > -20.0 && hi < 20.0, "{lo} {hi}");
        // The clipped sample is drawn at the edge, and counted in the caption.
        let m: Vec<[f64; 3]> = (0..100)
            .map(|i| [i as f64, -(i as f64), 0.5 * i as f64])
            .collect();
        let svg = plot_residual_vs_axis(&m, &v, "nT").unwrap();
        assert!(svg.contains("1 beyond the axis drawn at its edge"));
        let svg = plot_histogram(&v, "nT").unwrap();
        assert!(svg.contains("1 beyond the axis not shown"));
        assert!(svg.trim_end().ends_with("</svg>"));
    }
}
