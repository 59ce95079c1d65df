//! The quality plots of `fluxcal report` ([`crate::report`]): the residual
//! histogram, the residual against each axis and against a covariate, and
//! the directions on the sphere.

use super::{significant, tick_labeler};
use crate::error::{Error, Result};
use crate::model::metrics::{self, rms_eq8};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::fmt::Write;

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
        "Residuals after calibration: {n} samples{note}, RMS {} {units}, robust σ {} {units} (curve: normal density of σ)",
        significant(rms, 4),
        significant(sigma, 4)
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
            .x_label_formatter(&tick_labeler(lo, hi, 10))
            .y_labels(10)
            .y_label_formatter(&tick_labeler(0.0, top.max(1.0), 10))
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
    Ok(crate::report::names::xml_chars(&svg))
}

/// Residual after calibration against each axis's raw reading (readings
/// and residuals in the same unit `units`).
pub fn plot_residual_vs_axis(m: &[[f64; 3]], after: &[f64], units: &str) -> Result<String> {
    plot_residual_vs_axis_units(m, after, units, units)
}

/// One panel of [`plot_against_covariate`].
#[derive(Debug, Clone, Copy)]
pub struct CovariateRow<'a> {
    /// Caption, e.g. `before calibration: |m| - F`.
    pub caption: &'a str,
    /// One scalar error per drawn sample.
    pub values: &'a [f64],
    /// The eq. 8 RMS quoted in the caption (over all samples when `values`
    /// are a thinned series); `None`: the RMS of `values`.
    pub rms: Option<f64>,
    /// Unit of the values.
    pub unit: &'a str,
}

/// Scalar errors against a covariate (temperature, time): one panel per
/// row of `rows` (e.g. before calibration, the static part, with the
/// drifts) with gross outliers drawn at the edge; the first panel (before
/// calibration) on its own y scale, the others on one shared scale so that
/// the drifts' effect reads at a glance; the fitted range `range` of the
/// covariate is shaded.
pub fn plot_against_covariate(
    x_desc: &str,
    range: [f64; 2],
    x: &[f64],
    rows: &[CovariateRow],
) -> Result<String> {
    let err = named_err("error against a covariate");
    let shared = shared_range(rows.iter().skip(1).map(|r| r.values));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1200, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let panels = root.split_evenly((1, rows.len().max(1)));
        for (k, (row, area)) in rows.iter().zip(panels.iter()).enumerate() {
            let pts: Vec<(f64, f64)> = x.iter().copied().zip(row.values.iter().copied()).collect();
            let caption = format!(
                "{}, RMS {} {}",
                row.caption,
                significant(
                    row.rms
                        .unwrap_or_else(|| rms_eq8(row.values.iter().copied())),
                    4
                ),
                row.unit
            );
            scatter_panel(
                area,
                &caption,
                x_desc,
                &format!("scalar error ({})", row.unit),
                &pts,
                RGBColor(30, 90, 200),
                Some(range),
                if k > 0 { shared } else { None },
            )
            .map_err(&err)?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(crate::report::names::xml_chars(&svg))
}

/// One y range for several residual series: [`residual_range`] of them all
/// together (`None` without values).
pub(crate) fn shared_range<'a>(series: impl Iterator<Item = &'a [f64]>) -> Option<(f64, f64)> {
    let all: Vec<f64> = series
        .flatten()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    (!all.is_empty()).then(|| residual_range(&all).0)
}

/// A scatter panel with a zero line: on `y_range` when given (a scale
/// shared between panels), otherwise on [`residual_range`], the samples
/// beyond it drawn as red triangles at the edge; the x interval `shade` (a
/// fitted range) shaded when it is narrower than the data.
#[allow(clippy::too_many_arguments)]
fn scatter_panel(
    area: &Area,
    caption: &str,
    x_desc: &str,
    y_desc: &str,
    pts: &[(f64, f64)],
    color: RGBColor,
    shade: Option<[f64; 2]>,
    y_range: Option<(f64, f64)>,
) -> std::result::Result<(), String> {
    let (x0, x1) = range(pts.iter().map(|p| p.0));
    let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
    let ((y0, y1), outside) = match y_range {
        Some((a, b)) => ((a, b), ys.iter().filter(|v| **v < a || **v > b).count()),
        None => residual_range(&ys),
    };
    let caption = if outside > 0 {
        format!("{caption}; {outside} beyond: red ▲ at the edge")
    } else {
        caption.to_string()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 13))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_labels(6)
        .y_labels(8)
        .x_label_formatter(&tick_labeler(x0, x1, 6))
        .y_label_formatter(&tick_labeler(y0, y1, 8))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| e.to_string())?;
    if let Some([a, b]) = shade {
        if a > x0 || b < x1 {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(a.max(x0), y0), (b.min(x1), y1)],
                    RGBColor(120, 200, 120).mix(0.15).filled(),
                )))
                .map_err(|e| e.to_string())?;
        }
    }
    if y0 < 0.0 && y1 > 0.0 {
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

/// Residual after calibration (in `units`, the reference's) against each
/// axis's raw reading (in `readings`).
pub fn plot_residual_vs_axis_units(
    m: &[[f64; 3]],
    after: &[f64],
    readings: &str,
    units: &str,
) -> Result<String> {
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
                &format!("|B| - F against raw m_{name}"),
                &format!("m_{name} ({readings})"),
                &format!("|B| - F ({units})"),
                &pts,
                RGBColor(30, 90, 200),
                None,
                None,
            )
            .map_err(&err)?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(crate::report::names::xml_chars(&svg))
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

/// Calibrated field directions on the two hemispheres (equal-area), over
/// the equal-area cells of [`crate::calibrate::coverage::cell_of`]: bands of
/// `u_z` at ±0.5 and 0 (the rings) times 30° sectors in azimuth (the
/// spokes). Each cell is labelled with the number of directions in it;
/// cells no direction hit are shaded red.
pub fn plot_directions(dirs: &[[f64; 3]], title: &str) -> Result<String> {
    plot_directions_counted(dirs, &cell_counts(dirs.iter().copied()), title, "")
}

/// Directions per equal-area cell of [`crate::calibrate::coverage::cell_of`]
/// (non-finite directions are left out).
pub fn cell_counts(dirs: impl Iterator<Item = [f64; 3]>) -> Vec<usize> {
    use crate::calibrate::coverage::{cell_of, CELLS};
    let mut counts = vec![0usize; CELLS];
    for u in dirs {
        if u.iter().all(|c| c.is_finite()) {
            counts[cell_of(u)] += 1;
        }
    }
    counts
}

/// [`plot_directions`] with the cells labelled by `counts` (one per cell,
/// e.g. over all samples when `dirs` are the drawn ones); the labels are
/// drawn over the points, on a white ground. A non-empty `note` is a line
/// under the two maps.
pub fn plot_directions_counted(
    dirs: &[[f64; 3]],
    counts: &[usize],
    title: &str,
    note: &str,
) -> Result<String> {
    use crate::calibrate::coverage::{BANDS, CELLS, SECTORS};
    if counts.len() != CELLS {
        return Err(Error::Plot {
            plot: "directions on the sphere".into(),
            message: format!("{} cell counts for {CELLS} cells", counts.len()),
        });
    }
    let err = named_err("directions on the sphere");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 540)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let root = root
            .titled(title, ("sans-serif", 16))
            .map_err(|e| err(e.to_string()))?;
        let h = root.dim_in_pixel().1;
        let (root, foot) = root.split_vertically(h.saturating_sub(22));
        if !note.is_empty() {
            foot.draw_text(
                note,
                &("sans-serif", 13).into_font().color(&RGBColor(60, 60, 60)),
                (20, 2),
            )
            .map_err(|e| err(e.to_string()))?;
        }
        let panels = root.split_evenly((1, 2));
        let (idx, _) = drawn(dirs.len());
        let lim = 1.62;
        for (k, area) in panels.iter().enumerate() {
            let upper = k == 0;
            let bands: Vec<usize> = if upper {
                (BANDS / 2..BANDS).collect()
            } else {
                (0..BANDS / 2).collect()
            };
            let mut chart = ChartBuilder::on(area)
                .caption(
                    if upper {
                        format!(
                            "upper hemisphere, u_z ≥ 0, seen from +z: {} of {} cells hit",
                            bands
                                .iter()
                                .flat_map(|b| &counts[b * SECTORS..(b + 1) * SECTORS])
                                .filter(|c| **c > 0)
                                .count(),
                            CELLS / 2
                        )
                    } else {
                        format!(
                            "lower hemisphere, u_z < 0, seen from +z: {} of {} cells hit",
                            bands
                                .iter()
                                .flat_map(|b| &counts[b * SECTORS..(b + 1) * SECTORS])
                                .filter(|c| **c > 0)
                                .count(),
                            CELLS / 2
                        )
                    },
                    ("sans-serif", 14),
                )
                .margin(10)
                .build_cartesian_2d(-lim..lim, -lim..lim)
                .map_err(|e| err(e.to_string()))?;
            let r = 2f64.sqrt();
            // The cells of this hemisphere: bands 2, 3 (u_z ≥ 0) or 0, 1;
            // band b spans u_z in [-1 + 2b/B, -1 + 2(b+1)/B], sector j the
            // azimuth [-180° + 30° j, -180° + 30° (j + 1)].
            let ring_r = |z: f64| (2.0 * (1.0 - z.abs())).max(0.0).sqrt();
            let sector_az =
                |j: f64| -std::f64::consts::PI + j * std::f64::consts::TAU / SECTORS as f64;
            let mut labels: Vec<(String, (f64, f64))> = Vec::new();
            for &b in &bands {
                let z0 = -1.0 + 2.0 * b as f64 / BANDS as f64;
                let z1 = z0 + 2.0 / BANDS as f64;
                let (ra, rb) = (ring_r(z0), ring_r(z1));
                for j in 0..SECTORS {
                    let c = counts[b * SECTORS + j];
                    let (a0, a1) = (sector_az(j as f64), sector_az(j as f64 + 1.0));
                    if c == 0 {
                        let mut poly: Vec<(f64, f64)> = (0..=12)
                            .map(|t| {
                                let a = a0 + (a1 - a0) * t as f64 / 12.0;
                                (ra * a.cos(), ra * a.sin())
                            })
                            .collect();
                        poly.extend((0..=12).rev().map(|t| {
                            let a = a0 + (a1 - a0) * t as f64 / 12.0;
                            (rb * a.cos(), rb * a.sin())
                        }));
                        chart
                            .draw_series(std::iter::once(Polygon::new(
                                poly,
                                RGBColor(230, 60, 60).mix(0.18).filled(),
                            )))
                            .map_err(|e| err(e.to_string()))?;
                    }
                    let (rm, am) = (0.5 * (ra + rb), 0.5 * (a0 + a1));
                    labels.push((c.to_string(), (rm * am.cos(), rm * am.sin())));
                }
            }
            for j in 0..SECTORS {
                let a = sector_az(j as f64);
                chart
                    .draw_series(LineSeries::new(
                        [(0.0, 0.0), (r * a.cos(), r * a.sin())],
                        RGBColor(200, 200, 200),
                    ))
                    .map_err(|e| err(e.to_string()))?;
            }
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
            chart
                .draw_series(
                    idx.iter()
                        .map(|&i| dirs[i])
                        .filter(|u| (u[2] >= 0.0) == upper)
                        .map(|u| {
                            Circle::new(lambert(u), 2, RGBColor(30, 90, 200).mix(0.7).filled())
                        }),
                )
                .map_err(|e| err(e.to_string()))?;
            // The counts over the points, each on a white ground (about
            // 0.05 of the axis per digit, 0.08 high at this size).
            for (text, (cx, cy)) in &labels {
                let w = 0.05 * text.len() as f64;
                let (tx, ty) = (cx - w / 2.0, cy + 0.045);
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(tx - 0.015, ty + 0.01), (tx + w + 0.015, ty - 0.095)],
                        WHITE.mix(0.85).filled(),
                    )))
                    .map_err(|e| err(e.to_string()))?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        text.clone(),
                        (tx, ty),
                        ("sans-serif", 13).into_font().color(&RGBColor(40, 40, 40)),
                    )))
                    .map_err(|e| err(e.to_string()))?;
            }
            for (label, pos) in [("+x", (r + 0.03, 0.1)), ("+y", (0.05, r + 0.12))] {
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
    Ok(crate::report::names::xml_chars(&svg))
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
    fn tick_labels_follow_the_span() {
        // A 1e-3 span (unit-sphere residuals): every plotters tick distinct,
        // none reads -0, the rounding residue at zero reads 0.
        let (lo, hi) = (-0.0005, 0.0005);
        let f = tick_labeler(lo, hi, 10);
        let ticks: Vec<f64> = (-5..=5).map(|k| k as f64 * 1e-4).collect();
        let texts: Vec<String> = ticks.iter().map(&f).collect();
        let mut uniq = texts.clone();
        uniq.sort();
        uniq.dedup();
        assert_eq!(uniq.len(), texts.len(), "{texts:?}");
        assert!(
            texts.iter().all(|t| t != "-0" && !t.starts_with("-0e")),
            "{texts:?}"
        );
        assert_eq!(f(&-1.39e-17), "0");
        assert_eq!(f(&0.0002), "0.0002");
        assert_eq!(f(&-0.0005), "-0.0005");
        // The same labels the old fixed format gave "0" and "-0" for.
        let old: Vec<String> = ticks.iter().map(|v| format!("{v:.0}")).collect();
        assert!(old.contains(&"-0".to_string()));
        // nT spans keep integers; tiny and huge values share an exponent.
        let g = tick_labeler(-5000.0, 5000.0, 10);
        assert_eq!(g(&-4000.0), "-4000");
        assert_eq!(g(&2000.0), "2000");
        let h = tick_labeler(-2e-6, 2e-6, 10);
        assert_eq!(h(&1e-6), "1e-6");
        assert_eq!(h(&-1.5e-6), "-1.5e-6");
        let big = tick_labeler(0.0, 5e7, 6);
        assert_eq!(big(&2e7), "2e7");
        assert_eq!(significant(0.013572, 4), "0.01357");
        assert_eq!(significant(56.3449, 4), "56.34");
        assert_eq!(significant(2195.555, 4), "2196");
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
        assert!(svg.contains("1 beyond: red ▲ at the edge"));
        let svg = plot_histogram(&v, "nT").unwrap();
        assert!(svg.contains("1 beyond the axis not shown"));
        assert!(svg.trim_end().ends_with("</svg>"));
    }
}
