//! `fluxcal report`: plots and one self-contained HTML page that show how
//! good a calibration is on a data set.
//!
//! The plots are SVG drawn with plotters:
//!
//! - **Scalar error per sample**, before (`|m_k| - F_k`) and after
//!   (`|B(m_k)| - F_k`, paper eq. 7) calibration, as the paper's Figs. 4–7.
//! - **Residual histogram** after calibration with the normal density of the
//!   same RMS (eq. 8) over it: heavy tails mean outliers.
//! - **Residual against each axis's raw reading**: a curve left over here is
//!   scale-factor nonlinearity the model does not hold (paper eq. 6).
//! - **Directions on the sphere**: the calibrated field directions in the
//!   sensor frame, upper and lower hemisphere in Lambert's azimuthal
//!   equal-area projection (`r = √(2(1 - |u_z|))`), so that equal areas of
//!   the sphere look equal: gaps are orientations the data never visited.
//!
//! The HTML page holds the SVG inline (no external file, script or font) and
//! the tables: summary, parameters with standard errors, correlations,
//! coverage, the `auto` comparison and the down-weighted/rejected samples
//! stored in the calibration file.

use crate::coverage::{self, Coverage};
use crate::error::{Error, Result};
use crate::io::CalibrationFile;
use crate::metrics;
use crate::model::norm;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::fmt::Write;

/// Most points drawn per scatter series: above this every k-th sample is drawn
/// (all samples still enter the histogram and the figures).
pub const MAX_POINTS: usize = 5000;

/// One plot: a file name and its SVG text.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// File name, e.g. `error_per_sample.svg`.
    pub file: String,
    /// Title shown above it in the page.
    pub title: String,
    /// The SVG document.
    pub svg: String,
}

/// A report: the plots and the HTML page that embeds them.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// The SVG plots.
    pub plots: Vec<Plot>,
    /// The self-contained HTML page.
    pub html: String,
    /// Eq. 8 RMS before calibration on the data, reference units.
    pub rms_before: f64,
    /// Eq. 8 RMS after calibration on the data, reference units.
    pub rms_after: f64,
    /// Coverage of the data for the calibration's model.
    pub coverage: Coverage,
}

fn plot_err(plot: &str) -> impl Fn(String) -> Error + '_ {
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
    let s = crate::robust::robust_scale(vals);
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

/// Scalar error per sample, before and after, in two panels.
pub fn plot_error_per_sample(before: &[f64], after: &[f64], units: &str) -> Result<String> {
    let err = plot_err("scalar error per sample");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 640)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let panels = root.split_evenly((2, 1));
        let (idx, step) = drawn(before.len());
        let note = if step > 1 {
            format!(" (every {step}th sample)")
        } else {
            String::new()
        };
        for (area, vals, what, color, clip) in [
            (
                &panels[0],
                before,
                "before calibration: |m| - F",
                RGBColor(200, 60, 40),
                false,
            ),
            (
                &panels[1],
                after,
                "after calibration: |B(m)| - F",
                RGBColor(30, 90, 200),
                true,
            ),
        ] {
            let pts: Vec<(f64, f64)> = idx.iter().map(|&i| ((i + 1) as f64, vals[i])).collect();
            let rms = metrics::rms_eq8(vals.iter().copied());
            scatter_panel(
                area,
                &format!("Scalar error {what}, RMS {rms:.3} {units}{note}"),
                "sample",
                &format!("error ({units})"),
                &pts,
                color,
                true,
                clip,
            )
            .map_err(&err)?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}

/// Histogram of the residuals after calibration over [`residual_range`],
/// with the normal density of the robust standard deviation (MAD · 1.4826)
/// over it: tails above the curve are outliers.
pub fn plot_histogram(after: &[f64], units: &str) -> Result<String> {
    let err = plot_err("residual histogram");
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
    let sigma = crate::robust::robust_scale(&finite);
    let peak = counts.iter().copied().max().unwrap_or(1) as f64;
    let gauss_peak = n as f64 * width / (sigma * (std::f64::consts::TAU).sqrt());
    let top = if gauss_peak.is_finite() {
        peak.max(gauss_peak)
    } else {
        peak
    } * 1.1;
    let mut caption = format!(
        "Residuals after calibration: {n} samples, RMS {rms:.3} {units}, robust σ {sigma:.3} {units} (curve: normal density of σ)"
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
    let err = plot_err("residual against axis reading");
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
pub fn plot_directions(dirs: &[[f64; 3]], cov: &Coverage) -> Result<String> {
    let err = plot_err("directions on the sphere");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 540)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let root = root
            .titled(
                &format!(
                    "Field directions in the sensor frame (equal-area): {} of {} cells hit, within {:.1}° of one plane, cap {:.0}°",
                    cov.cells_hit, cov.cells, cov.plane_deg, cov.cap_deg
                ),
                ("sans-serif", 16),
            )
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

/// Escapes text for HTML.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.digits$}"))
}

/// Builds the report of calibration `cal` on samples `m`, `f` (named `input`
/// in the page).
pub fn build(cal: &CalibrationFile, m: &[[f64; 3]], f: &[f64], input: &str) -> Result<Report> {
    let spec = cal.spec()?;
    let units = cal.units.as_str();
    let ap = cal.params.applier();
    let before: Vec<f64> = m.iter().zip(f).map(|(x, fk)| norm(*x) - fk).collect();
    let after = metrics::residuals(&cal.params, m, f);
    let rms_before = metrics::rms_eq8(before.iter().copied());
    let rms_after = metrics::rms_eq8(after.iter().copied());
    let cov = coverage::assess(m, f, spec);
    let dirs: Vec<[f64; 3]> = m
        .iter()
        .filter_map(|x| {
            let b = ap.apply(*x);
            let r = norm(b);
            (r > 0.0 && r.is_finite()).then(|| b.map(|c| c / r))
        })
        .collect();
    let plots = vec![
        Plot {
            file: "error_per_sample.svg".into(),
            title: "Scalar error per sample, before and after calibration".into(),
            svg: plot_error_per_sample(&before, &after, units)?,
        },
        Plot {
            file: "residual_histogram.svg".into(),
            title: "Residual histogram".into(),
            svg: plot_histogram(&after, units)?,
        },
        Plot {
            file: "residual_vs_axis.svg".into(),
            title: "Residual against each axis's reading (a curve = unmodelled nonlinearity)"
                .into(),
            svg: plot_residual_vs_axis(m, &after, units)?,
        },
        Plot {
            file: "directions.svg".into(),
            title: "Sampled field directions on the sphere".into(),
            svg: plot_directions(&dirs, &cov)?,
        },
    ];
    let html = html_page(cal, input, m.len(), rms_before, rms_after, &cov, &plots);
    Ok(Report {
        plots,
        html,
        rms_before,
        rms_after,
        coverage: cov,
    })
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;max-width:1240px;color:#222}\
h1{font-size:22px}h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ccc}\
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}\
th{background:#f0f0f0}td.l,th.l{text-align:left}.poor{color:#b00;font-weight:bold}.marginal{color:#a60}\
.good{color:#070}figure{margin:12px 0}figcaption{font-weight:bold;margin-bottom:4px}svg{max-width:100%;height:auto}\
table.corr td{padding:2px 4px;font-size:12px}";

fn html_page(
    cal: &CalibrationFile,
    input: &str,
    n: usize,
    rms_before: f64,
    rms_after: f64,
    cov: &Coverage,
    plots: &[Plot],
) -> String {
    let u = escape(&cal.units);
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>fluxcal report: {}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>fluxcal calibration report</h1>\n",
        escape(input)
    );
    let fit = cal.fit.as_ref();
    let _ = write!(
        h,
        "<h2>Summary</h2>\n<table>\n<tr><th class=\"l\">model</th><td class=\"l\">{} ({} parameters)</td></tr>\n<tr><th class=\"l\">data</th><td class=\"l\">{} ({n} samples)</td></tr>\n<tr><th class=\"l\">RMS before calibration (eq. 8, |m| − F)</th><td>{rms_before:.4} {u}</td></tr>\n<tr><th class=\"l\">RMS after calibration (eq. 8, |B| − F)</th><td>{rms_after:.4} {u}</td></tr>\n",
        escape(&cal.model),
        cal.spec().map(|s| s.n_params()).unwrap_or(0),
        escape(input),
    );
    if let Some(fs) = fit {
        let _ = write!(
            h,
            "<tr><th class=\"l\">fitted to</th><td class=\"l\">{} ({} samples)</td></tr>\n<tr><th class=\"l\">in-sample RMS at fit time</th><td>{:.4} {u}</td></tr>\n",
            escape(fs.input.as_deref().unwrap_or("?")),
            fs.n,
            fs.rms_after
        );
        if let Some(cv) = &fs.cv {
            let _ = writeln!(
                h,
                "<tr><th class=\"l\">{}-fold cross-validated RMS (seed {})</th><td>{:.4} ± {:.4} {u}</td></tr>",
                cv.folds, cv.seed, cv.rms, cv.std_error
            );
        }
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">termination</th><td class=\"l\">{} after {} iterations</td></tr>",
            escape(&fs.termination.to_string()),
            fs.iterations
        );
    }
    h.push_str("</table>\n");

    h.push_str("<h2>Plots</h2>\n");
    for pl in plots {
        let svg = pl.svg.trim_start_matches(|c: char| c != '<').trim_start();
        let _ = write!(
            h,
            "<figure id=\"{}\">\n<figcaption>{}</figcaption>\n{}\n</figure>\n",
            escape(pl.file.trim_end_matches(".svg")),
            escape(&pl.title),
            svg
        );
    }
    // Coverage.
    let level = |l: coverage::Level| match l {
        coverage::Level::Good => ("good", "good"),
        coverage::Level::Marginal => ("marginal", "marginal"),
        coverage::Level::Poor => ("poor", "poor"),
    };
    let (cls, word) = level(cov.level);
    let _ = write!(
        h,
        "<h2>Orientation coverage of this data</h2>\n<p>Level: <span class=\"{cls}\">{word}</span></p>\n<table>\n<tr><th class=\"l\">samples within this angle of one plane (90° = full sphere)</th><td>{:.1}°</td></tr>\n<tr><th class=\"l\">direction scatter eigenvalues (1/3 each = uniform)</th><td>{:.3}, {:.3}, {:.3}</td></tr>\n<tr><th class=\"l\">cap: largest angle from the mean direction</th><td>{:.0}°</td></tr>\n<tr><th class=\"l\">equal-area cells hit</th><td>{} of {}</td></tr>\n<tr><th class=\"l\">scaled Jacobian condition number</th><td>{}</td></tr>\n</table>\n",
        cov.plane_deg,
        cov.eigenvalues[0],
        cov.eigenvalues[1],
        cov.eigenvalues[2],
        cov.cap_deg,
        cov.cells_hit,
        cov.cells,
        cov.condition
            .map(|c| format!("{c:.3e} (weakest: {})", escape(cov.weakest.as_deref().unwrap_or("?"))))
            .unwrap_or_else(|| "–".into())
    );
    if !cov.findings.is_empty() {
        h.push_str("<ul>\n");
        for fd in &cov.findings {
            let (cls, word) = level(fd.level);
            let _ = writeln!(
                h,
                "<li><span class=\"{cls}\">{word}</span>: {}</li>",
                escape(&fd.message)
            );
        }
        h.push_str("</ul>\n");
    }

    // Parameters.
    let p = &cal.params;
    let unc = cal.uncertainty.as_ref();
    let _ = write!(
        h,
        "<h2>Parameters (paper Table I layout)</h2>\n<table>\n<tr><th class=\"l\">parameter</th><th>value</th><th>standard error</th><th class=\"l\">unit</th></tr>\n"
    );
    let mut row = |name: String, v: f64, se: Option<f64>, unit: String| {
        let _ = writeln!(
            h,
            "<tr><td class=\"l\">{name}</td><td>{v:.6e}</td><td>{}</td><td class=\"l\">{unit}</td></tr>",
            se.map_or("–".into(), |e| format!("{e:.3e}"))
        );
    };
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        for (k, v) in p.k[i].iter().enumerate() {
            let unit = if k == 0 {
                "1".to_string()
            } else {
                format!("{u}<sup>−{k}</sup>")
            };
            row(
                format!("k{axis}{k}"),
                *v,
                unc.and_then(|x| x.k[i].get(k).copied()),
                unit,
            );
        }
    }
    for (name, v, se) in [
        ("α", p.alpha_deg, unc.and_then(|x| x.alpha_deg)),
        ("β", p.beta_deg, unc.and_then(|x| x.beta_deg)),
        ("γ", p.gamma_deg, unc.and_then(|x| x.gamma_deg)),
    ] {
        row(name.into(), v, se, "degrees".into());
    }
    for i in 0..3 {
        row(
            format!("Er{}", i + 1),
            p.offset[i],
            unc.map(|x| x.offset[i]),
            u.clone(),
        );
    }
    h.push_str("</table>\n");

    if let Some(unc) = unc {
        h.push_str(
            "<h2>Correlations of the parameters</h2>\n<table class=\"corr\">\n<tr><th></th>",
        );
        for nme in &unc.names {
            let _ = write!(h, "<th>{}</th>", escape(nme));
        }
        h.push_str("</tr>\n");
        for (i, nme) in unc.names.iter().enumerate() {
            let _ = write!(h, "<tr><th>{}</th>", escape(nme));
            for r in &unc.correlation[i] {
                // Shade by |r|: white at 0, saturated at 1.
                let a = r.abs().min(1.0);
                let (cr, cg, cb) = if *r >= 0.0 {
                    (255.0 - 120.0 * a, 255.0 - 120.0 * a, 255.0)
                } else {
                    (255.0, 255.0 - 120.0 * a, 255.0 - 120.0 * a)
                };
                let _ = write!(
                    h,
                    "<td style=\"background:rgb({},{},{})\">{r:+.2}</td>",
                    cr as u8, cg as u8, cb as u8
                );
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</table>\n");
    }

    if let Some(sel) = fit.and_then(|f| f.selection.as_ref()) {
        let _ = write!(
            h,
            "<h2>Model choice (auto)</h2>\n<p>{}: chosen <b>{}</b> (lowest CV RMS: {}).</p>\n<table>\n<tr><th class=\"l\">model</th><th>parameters</th><th>in-sample RMS</th><th>CV RMS</th><th>CV SE</th><th class=\"l\">note</th></tr>\n",
            escape(&sel.rule),
            escape(&sel.chosen),
            escape(&sel.best_cv)
        );
        for c in &sel.candidates {
            let _ = writeln!(
                h,
                "<tr><td class=\"l\">{}{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"l\">{}</td></tr>",
                escape(&c.model),
                if c.model == sel.chosen { " ←" } else { "" },
                c.n_params,
                fmt_opt(c.rms, 4),
                fmt_opt(c.cv_rms, 4),
                fmt_opt(c.cv_std_error, 4),
                escape(c.skipped.as_deref().unwrap_or(""))
            );
        }
        h.push_str("</table>\n");
    }

    if let Some(rb) = fit.and_then(|f| f.robust.as_ref()) {
        let _ = write!(
            h,
            "<h2>Robust fit ({})</h2>\n<p>Robust scale {:.4} {u}; {} samples down-weighted, {} rejected (at fit time, on {}).</p>\n",
            escape(&rb.method),
            rb.scale,
            rb.downweighted.len(),
            rb.rejected.len(),
            escape(fit.and_then(|f| f.input.as_deref()).unwrap_or("the fitted data"))
        );
        for (what, list) in [
            ("rejected", &rb.rejected),
            ("down-weighted", &rb.downweighted),
        ] {
            if list.is_empty() {
                continue;
            }
            let _ = write!(
                h,
                "<table>\n<tr><th class=\"l\">{what}</th><th>line</th><th>residual ({u})</th><th>weight</th></tr>\n"
            );
            for x in list.iter().take(20) {
                let _ = writeln!(
                    h,
                    "<tr><td></td><td>{}</td><td>{:.4}</td><td>{:.3}</td></tr>",
                    x.line.map_or("?".into(), |l| l.to_string()),
                    x.residual,
                    x.weight
                );
            }
            if list.len() > 20 {
                let _ = writeln!(
                    h,
                    "<tr><td class=\"l\" colspan=\"4\">… {} more in the calibration file</td></tr>",
                    list.len() - 20
                );
            }
            h.push_str("</table>\n");
        }
    }

    h.push_str("</body>\n</html>\n");
    h
}

#[cfg(test)]
mod tests {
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
    }

    #[test]
    fn escape_covers_markup() {
        assert_eq!(
            escape("<a href='x'>&\""),
            "&lt;a href=&#39;x&#39;&gt;&amp;&quot;"
        );
    }

    #[test]
    fn plots_are_svg_documents() {
        let before: Vec<f64> = (0..50).map(|i| (i as f64 * 0.3).sin() * 1000.0).collect();
        let after: Vec<f64> = (0..50).map(|i| (i as f64 * 0.7).cos() * 10.0).collect();
        for svg in [
            plot_error_per_sample(&before, &after, "nT").unwrap(),
            plot_histogram(&after, "nT").unwrap(),
        ] {
            assert!(svg.contains("<svg"), "{}", &svg[..100.min(svg.len())]);
            assert!(svg.trim_end().ends_with("</svg>"));
        }
    }
}
