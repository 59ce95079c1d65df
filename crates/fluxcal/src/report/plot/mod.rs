//! SVG figures (plotters, SVG backend): stacked panels of per-measurement
//! series, and on top of them the scalar-error figure of paper Figs. 4–7
//! (scalar error of each measurement before and after calibration).
//!
//! The functions return the SVG document as a string; writing it is the
//! caller's business.

use crate::error::{Error, Result};
use crate::model::metrics::rms_eq8;
use plotters::prelude::*;

mod quality;
pub use quality::*;

/// One series of a panel: a value per measurement, drawn as a line with
/// markers, in measurement order.
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// Legend text.
    pub label: &'a str,
    /// The values, one per measurement.
    pub values: &'a [f64],
    /// The x of each value (sample numbers); `None`: 1, 2, ...
    pub x: Option<&'a [f64]>,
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
    /// Half-height of the symmetric y axis; `None`: from the series.
    pub y_limit: Option<f64>,
    /// Points `(x, y)` marked as rejected (red crosses, drawn at the axis
    /// edge when beyond it, with their value beside): they do not set the
    /// scale.
    pub marks: Vec<(f64, f64)>,
    /// An explicit y range `(lo, hi)`, overriding `y_limit` (e.g. values of
    /// one sign far from zero, see [`panel_range`]).
    pub y_range: Option<(f64, f64)>,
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
            .titled(&figure.title, ("sans-serif", 20))
            .map_err(plot_err)?;
        let areas = root.split_evenly((figure.panels.len(), 1));
        for (area, panel) in areas.iter().zip(&figure.panels) {
            draw_panel(area, panel, &figure.x_label)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(crate::report::names::xml_chars(&svg))
}

/// Y labels per panel axis (plotters' largest number of key points).
const Y_LABELS: usize = 10;

/// The symmetric y limit of a panel: the tidy value above its largest
/// finite |value| (with room for the legend).
pub fn panel_limit(values: impl Iterator<Item = f64>) -> f64 {
    let peak = values
        .filter(|v| v.is_finite())
        .fold(0.0f64, |a, v| a.max(v.abs()));
    if peak > 0.0 {
        nice_ceil(peak * 1.15)
    } else {
        1.0
    }
}

/// The y range of a panel of `values`: symmetric about zero
/// ([`panel_limit`]) unless the values all have one sign and lie far from
/// zero (the smallest |value| above a third of the largest, e.g. raw counts
/// against a unit-sphere reference), then their own range padded by a tenth
/// so that their variation is not squeezed into a line.
pub fn panel_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(*x), b.max(*x))
        });
    let one_sign = !v.is_empty() && (lo > 0.0 || hi < 0.0);
    if one_sign && lo.abs().min(hi.abs()) > lo.abs().max(hi.abs()) / 3.0 {
        let pad = ((hi - lo) * 0.1).max(hi.abs().max(lo.abs()) * 1e-6);
        (lo - pad, hi + pad)
    } else {
        let y = panel_limit(v.into_iter());
        (-y, y)
    }
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
    x_label: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let xs = |s: &Series, i: usize| s.x.map_or((i + 1) as f64, |x| x[i]);
    let x_max = panel
        .series
        .iter()
        .filter(|s| !s.values.is_empty())
        .map(|s| xs(s, s.values.len() - 1))
        .fold(1.0f64, f64::max)
        + 0.5;
    let x_min = panel
        .series
        .iter()
        .filter(|s| !s.values.is_empty())
        .map(|s| xs(s, 0))
        .fold(f64::INFINITY, f64::min)
        .min(x_max - 1.0)
        - 0.5;
    let n = panel
        .series
        .iter()
        .map(|s| s.values.len())
        .max()
        .unwrap_or(0);
    let (y_lo, y_hi) = panel.y_range.unwrap_or_else(|| {
        let y = panel.y_limit.unwrap_or_else(|| {
            panel_limit(panel.series.iter().flat_map(|s| s.values.iter().copied()))
        });
        (-y, y)
    });
    let y_fmt = tick_labeler(y_lo, y_hi, Y_LABELS);
    // One series: its label (with the RMS) goes in the caption, so that no
    // legend box hides the data; the key of the marks too.
    let in_caption = panel.series.len() == 1;
    let caption = if in_caption {
        let mut c = format!("{} — {}", panel.caption, panel.series[0].label);
        if !panel.marks.is_empty() {
            c.push_str("; red × rejected, at the edge with its value when beyond");
        }
        c
    } else {
        panel.caption.clone()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&caption, ("sans-serif", 15))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(78)
        .build_cartesian_2d(x_min..x_max, y_lo..y_hi)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(&panel.y_label)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_labels(Y_LABELS)
        .y_label_formatter(&y_fmt)
        .light_line_style(RGBColor(235, 235, 235))
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 15))
        .draw()
        .map_err(plot_err)?;
    if y_lo < 0.0 && y_hi > 0.0 {
        chart
            .draw_series(LineSeries::new(
                [(x_min, 0.0), (x_max, 0.0)],
                BLACK.mix(0.5).stroke_width(1),
            ))
            .map_err(plot_err)?;
    }
    // Markers only when they stay readable.
    let marker = if n <= 120 { 3 } else { 0 };
    for s in &panel.series {
        let color = RGBColor(s.rgb.0, s.rgb.1, s.rgb.2);
        // Values beyond the axis (a shared scale) are drawn at its edge.
        let pts: Vec<(f64, f64)> = s
            .values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(i, v)| (xs(s, i), v.clamp(y_lo, y_hi)))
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
    if !panel.marks.is_empty() {
        let red = RGBColor(220, 0, 0);
        let series = chart
            .draw_series(
                panel
                    .marks
                    .iter()
                    .map(|&(x, v)| Cross::new((x, v.clamp(y_lo, y_hi)), 5, red.stroke_width(2))),
            )
            .map_err(plot_err)?;
        if !in_caption {
            series
                .label("rejected by the fit, at the edge when beyond")
                .legend(move |(x, y)| Cross::new((x + 10, y), 4, red.stroke_width(2)));
        }
        // A mark drawn at the edge says how far beyond it is.
        let dx = (x_max - x_min) * 0.008;
        let dy = (y_hi - y_lo) * 0.06;
        let beyond: Vec<(f64, f64)> = panel
            .marks
            .iter()
            .filter(|(_, v)| *v > y_hi || *v < y_lo)
            .copied()
            .collect();
        if beyond.len() <= 20 {
            let font = ("sans-serif", 12).into_font().color(&red);
            chart
                .draw_series(beyond.iter().map(|&(x, v)| {
                    let y = if v > y_hi {
                        y_hi - dy * 0.3
                    } else {
                        y_lo + dy * 1.2
                    };
                    Text::new(mark_value(v), (x + dx, y), font.clone())
                }))
                .map_err(plot_err)?;
        }
    }
    if !in_caption {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(plot_err)?;
    }
    Ok(())
}

/// The smallest of 1, 1.5, 2, 2.5, 3, 4, 5, 6, 7.5 × 10ⁿ at or above `x` (a
/// tidy axis limit that wastes at most a third of the axis).
pub(crate) fn nice_ceil(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    [1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 7.5, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|v| *v >= x)
        .unwrap_or(10.0 * p)
}

/// A formatter of tick labels for an axis over `lo..hi` with at most
/// `labels` ticks, its precision chosen from the span.
///
/// plotters puts ticks at steps of 1, 2 or 5 × 10ⁿ no finer than
/// `(hi - lo) / (labels - 1)`, so `d = max(0, 1 - ⌊log₁₀ step⌋)` decimals
/// (one more than that step needs) show every tick distinctly; trailing zeros
/// are dropped. A value within 10⁻⁶ steps of zero (rounding residue such as
/// −1.39e-17) reads `0`, never `-0`. Axes whose values are all below 10⁻⁴
/// or reach 10⁷ share one power of ten in scientific notation.
pub fn tick_labeler(lo: f64, hi: f64, labels: usize) -> impl Fn(&f64) -> String {
    let span = (hi - lo).abs();
    let step = span / (labels.max(2) - 1) as f64;
    let e_step = if step > 0.0 && step.is_finite() {
        step.log10().floor() as i32
    } else {
        0
    };
    let big = lo.abs().max(hi.abs());
    let sci = big.is_finite() && big > 0.0 && !(1e-4..1e7).contains(&big);
    let e_big = if sci { big.log10().floor() as i32 } else { 0 };
    move |v: &f64| {
        let v = if v.abs() <= step * 1e-6 { 0.0 } else { *v };
        if v == 0.0 {
            return "0".into();
        }
        let text = if sci {
            let d = (e_big - e_step + 1).max(0) as usize;
            let m = trim_zeros(format!("{:.d$}", v / 10f64.powi(e_big)));
            format!("{m}e{e_big}")
        } else {
            let d = (1 - e_step).max(0) as usize;
            trim_zeros(format!("{v:.d$}"))
        };
        if text
            .trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            "0".into()
        } else {
            text
        }
    }
}

/// The value of a mark drawn at the axis edge: 4 significant digits, a
/// real minus sign.
fn mark_value(v: f64) -> String {
    significant(v, 4).replace('-', "−")
}

fn trim_zeros(t: String) -> String {
    if t.contains('.') {
        t.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        t
    }
}

/// `v` with `digits` significant digits (at least 1 decimal dropped only
/// when the value is large), for legends: 0.01357, 56.34, 2196.
pub fn significant(v: f64, digits: usize) -> String {
    if !v.is_finite() || v == 0.0 {
        return format!("{v}");
    }
    let e = v.abs().log10().floor() as i32;
    if !(-4..7).contains(&e) {
        return format!("{v:.prec$e}", prec = digits.saturating_sub(1));
    }
    let d = (digits as i32 - 1 - e).max(0) as usize;
    format!("{v:.d$}")
}

/// What [`scalar_error_svg`] draws.
#[derive(Debug, Clone, Copy, Default)]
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
    /// 1-based sample number of each value (a thinned series is numbered
    /// by the samples it shows); empty: 1, 2, ...
    pub sample: &'a [f64],
    /// Positions (into `before`/`after`) of samples the fit rejected: marked,
    /// and left out of the axis scale and of the legend's RMS.
    pub rejected: &'a [usize],
    /// Half-height of the "after" axis, to share one scale between figures
    /// (linear and poly3); `None`: from `after`.
    pub after_limit: Option<f64>,
    /// Label of the x axis; empty: `measurement number`.
    pub x_label: &'a str,
    /// The eq. 8 RMS before and after over all the (kept) samples of the
    /// data, when `before`/`after` are a thinned series of them: the
    /// legends quote these (the report's figures), not the RMS of the
    /// values drawn. `None`: the RMS of the values.
    pub rms: Option<[f64; 2]>,
    /// Unit of the raw readings when it differs from `unit` (counts against
    /// a unit-sphere reference): the *Before* panel then says that `|m|`
    /// and `F` are in different units. Empty: the same unit.
    pub readings_unit: &'a str,
}

/// The figure of paper Figs. 4–7: scalar error per measurement before
/// calibration (top, `|m| - F`) and after it (bottom, `|B| - F`), each with
/// its eq. 8 RMS in the legend. Two panels, because the errors after are an
/// order of magnitude smaller than before. Rejected samples are marked and
/// do not set the scale; the legend's RMS is over the other samples.
pub fn scalar_error_svg(e: &ScalarErrors) -> Result<String> {
    let mut is_rejected = vec![false; e.after.len()];
    for &k in e.rejected {
        if let Some(r) = is_rejected.get_mut(k) {
            *r = true;
        }
    }
    let kept = |v: &'_ [f64]| -> Vec<f64> {
        v.iter()
            .zip(&is_rejected)
            .filter(|(_, r)| !**r)
            .map(|(x, _)| *x)
            .collect()
    };
    let (kb, ka) = (kept(e.before), kept(e.after));
    let over = if e.rejected.is_empty() {
        String::new()
    } else {
        format!(" over {} kept", ka.len())
    };
    let [rb, ra] = e
        .rms
        .unwrap_or([rms_eq8(kb.iter().copied()), rms_eq8(ka.iter().copied())]);
    let over = if e.rms.is_some() && !e.rejected.is_empty() {
        " over the kept samples".to_string()
    } else {
        over
    };
    let mixed = !e.readings_unit.is_empty() && e.readings_unit != e.unit;
    let before_unit = if mixed {
        format!("{} − {}", e.readings_unit, e.unit)
    } else {
        e.unit.to_string()
    };
    let before_label = format!("RMS {} {before_unit}{over}", significant(rb, 4));
    let after_label = format!("RMS {} {}{over}", significant(ra, 4), e.unit);
    let x = |k: usize| e.sample.get(k).copied().unwrap_or((k + 1) as f64);
    let marks = |v: &[f64]| -> Vec<(f64, f64)> {
        e.rejected
            .iter()
            .filter_map(|&k| v.get(k).map(|y| (x(k), *y)))
            .collect()
    };
    // Rejected values are drawn as marks only, not in the line.
    let masked = |v: &[f64]| -> Vec<f64> {
        v.iter()
            .zip(&is_rejected)
            .map(|(x, r)| if *r { f64::NAN } else { *x })
            .collect()
    };
    let (mb, ma) = (masked(e.before), masked(e.after));
    let xs = (!e.sample.is_empty()).then_some(e.sample);
    let figure = Figure {
        title: e.title.to_string(),
        x_label: if e.x_label.is_empty() {
            "measurement number".into()
        } else {
            e.x_label.into()
        },
        panels: vec![
            Panel {
                caption: if mixed {
                    format!(
                        "Before calibration: |m| in {} - F in {}, not comparable with After",
                        e.readings_unit, e.unit
                    )
                } else {
                    "Before calibration: |m| - F".into()
                },
                y_label: format!("scalar error |m| - F ({before_unit})"),
                series: vec![Series {
                    label: &before_label,
                    values: &mb,
                    x: xs,
                    rgb: BEFORE_RGB,
                }],
                y_limit: None,
                marks: marks(e.before),
                y_range: Some(panel_range(kb.iter().copied())),
            },
            Panel {
                caption: format!("{}: |B| - F", capitalise(e.after_label)),
                y_label: format!("scalar error |B| - F ({})", e.unit),
                series: vec![Series {
                    label: &after_label,
                    values: &ma,
                    x: xs,
                    rgb: AFTER_RGB,
                }],
                y_limit: Some(
                    e.after_limit
                        .unwrap_or_else(|| panel_limit(ka.iter().copied())),
                ),
                marks: marks(e.after),
                y_range: None,
            },
        ],
        size: (900, 700),
    };
    figure_svg(&figure)
}

/// Scalar errors of several calibrations of the same samples stacked on
/// one y scale (e.g. linear, poly3 and the chosen model), so that their
/// sizes compare at a glance; each caption holds its eq. 8 RMS and its
/// largest |error| (a flat line at the shared scale still says how flat).
pub fn models_svg(
    title: &str,
    sample: &[f64],
    rows: &[(String, Vec<f64>)],
    unit: &str,
    x_label: &str,
) -> Result<String> {
    let limit = panel_limit(rows.iter().flat_map(|(_, v)| v.iter().copied()));
    let labels: Vec<String> = rows
        .iter()
        .map(|(_, v)| {
            let finite = || v.iter().copied().filter(|x| x.is_finite());
            format!(
                "RMS {} {unit}, largest |error| {} {unit}",
                significant(rms_eq8(finite()), 4),
                significant(finite().fold(0.0f64, |a, x| a.max(x.abs())), 4)
            )
        })
        .collect();
    let colours = [(30, 80, 200), (20, 140, 60), (140, 60, 170), (200, 120, 0)];
    let panels = rows
        .iter()
        .zip(&labels)
        .enumerate()
        .map(|(i, ((name, v), label))| Panel {
            caption: name.clone(),
            y_label: format!("|B| - F ({unit})"),
            series: vec![Series {
                label,
                values: v,
                x: (!sample.is_empty()).then_some(sample),
                rgb: colours[i % colours.len()],
            }],
            y_limit: Some(limit),
            marks: vec![],
            y_range: None,
        })
        .collect();
    figure_svg(&Figure {
        title: title.into(),
        x_label: x_label.into(),
        panels,
        size: (900, 260 * rows.len().max(1) as u32 + 40),
    })
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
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
            ..Default::default()
        })
        .unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..80]);
        for text in [
            "Symmetric strategy, linear model",
            "measurement number",
            "scalar error |B| - F (nT)",
            "After linear calibration",
            "Before calibration: |m| - F",
            "scalar error |m| - F (nT)",
            &format!("RMS {} nT", significant(rms_eq8(before.iter().copied()), 4)),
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
        // A 2866 nT peak (the 61-sample rotation's Before panel, 1.15 ×
        // 2866 = 3296) gets ±4000, not ±5000; 4600 gets ±6000, not ±7500.
        assert_eq!(panel_limit([2866.0].into_iter()), 4000.0);
        assert_eq!(panel_limit([-4600.0].into_iter()), 6000.0);
    }

    #[test]
    fn one_signed_values_far_from_zero_get_their_own_range() {
        // Raw counts against a unit-sphere reference: 1900..2494, no zero;
        // padded by a tenth of the span (59.4).
        let v: Vec<f64> = (0..100).map(|i| 1900.0 + 6.0 * i as f64).collect();
        let (lo, hi) = panel_range(v.iter().copied());
        assert!(
            (lo - 1840.6).abs() < 1e-9 && (hi - 2553.4).abs() < 1e-9,
            "{lo} {hi}"
        );
        // Residuals about zero keep the symmetric tidy axis.
        let r: Vec<f64> = (0..100).map(|i| 300.0 * (i as f64).sin()).collect();
        assert_eq!(panel_range(r.iter().copied()), (-400.0, 400.0));
        // One sign but reaching near zero: symmetric too.
        assert_eq!(panel_range([10.0, 200.0].into_iter()), (-250.0, 250.0));
    }

    /// The trimmed contents of an SVG's text elements.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| t.split_once('>'))
            .map(|(_, t)| t.split("</text>").next().unwrap_or("").trim().to_string())
            .collect()
    }

    fn has(svg: &str, text: &str) -> bool {
        texts(svg).iter().any(|t| t == text)
    }

    /// The figure of the spikes example: three rejected samples far beyond
    /// the kept ones are marked at the edge with their values, do not set
    /// the scale, and the legend (in the caption, no box over the data)
    /// quotes the RMS it is given.
    #[test]
    fn rejected_marks_state_their_values_and_legends_sit_in_the_captions() {
        let mut after: Vec<f64> = (0..40).map(|i| 100.0 * (i as f64 * 0.9).sin()).collect();
        let before: Vec<f64> = (0..40).map(|i| 1500.0 * (i as f64 * 0.3).cos()).collect();
        after[5] = 3003.9;
        after[25] = -2888.8;
        let svg = scalar_error_svg(&ScalarErrors {
            title: "spikes",
            before: &before,
            after: &after,
            after_label: "after linear calibration",
            unit: "nT",
            rejected: &[5, 25],
            rms: Some([1428.0, 175.1]),
            ..Default::default()
        })
        .unwrap();
        assert!(has(&svg, "3004"), "no value beside the top mark");
        assert!(has(&svg, "−2889"), "no value beside the bottom mark");
        assert!(
            svg.contains("After linear calibration: |B| - F — RMS 175.1 nT over the kept samples")
        );
        assert!(svg.contains("Before calibration: |m| - F — RMS 1428 nT over the kept samples"));
        // The after axis is set by the kept ±100 nT (tidy ±150), not by 3004.
        assert!(
            has(&svg, "150") && !has(&svg, "3000"),
            "scale set by a rejected sample: {:?}",
            texts(&svg)
        );
        // No legend box: the only labels are the captions.
        assert!(!svg.contains("rejected by the fit"));
        // Without a given RMS the legend says the RMS of the kept values.
        let own = scalar_error_svg(&ScalarErrors {
            before: &before,
            after: &after,
            unit: "nT",
            rejected: &[5, 25],
            ..Default::default()
        })
        .unwrap();
        let kept: Vec<f64> = after
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 5 && *i != 25)
            .map(|(_, v)| *v)
            .collect();
        assert!(own.contains(&format!(
            "RMS {} nT over 38 kept",
            significant(rms_eq8(kept.into_iter()), 4)
        )));
    }

    #[test]
    fn before_panel_in_other_units_says_so() {
        let before: Vec<f64> = (0..50)
            .map(|i| 2100.0 + 300.0 * (i as f64 * 0.2).sin())
            .collect();
        let after: Vec<f64> = (0..50).map(|i| 0.02 * (i as f64 * 0.5).cos()).collect();
        let svg = scalar_error_svg(&ScalarErrors {
            before: &before,
            after: &after,
            after_label: "after linear calibration",
            unit: "F",
            readings_unit: "counts",
            ..Default::default()
        })
        .unwrap();
        assert!(svg.contains("scalar error |m| - F (counts − F)"));
        assert!(svg.contains("|m| in counts - F in F, not comparable with After"));
        // The Before axis spans the counts, not ±2500 about zero.
        assert!(
            has(&svg, "2400") && !has(&svg, "-2000"),
            "{:?}",
            texts(&svg)
        );
        assert!(svg.contains("scalar error |B| - F (F)"));
    }

    #[test]
    fn the_after_panels_against_a_covariate_share_one_scale() {
        let wide: Vec<f64> = (0..200).map(|i| 500.0 * (i as f64 * 0.1).sin()).collect();
        let narrow: Vec<f64> = (0..200).map(|i| 150.0 * (i as f64 * 0.7).sin()).collect();
        let (lo, hi) = shared_range([&wide[..], &narrow[..]].into_iter()).unwrap();
        assert!(lo <= -499.0 && hi >= 499.0, "{lo} {hi}");
        assert_eq!(shared_range(std::iter::empty()), None);
        let x: Vec<f64> = (0..200).map(|i| 20.0 + 0.1 * i as f64).collect();
        let row = |caption, values, rms| CovariateRow {
            caption,
            values,
            rms,
            unit: "nT",
        };
        let svg = plot_against_covariate(
            "temperature (degC)",
            [20.0, 40.0],
            &x,
            &[
                row("before", &wide, None),
                row("static part", &wide, Some(157.0)),
                row("after", &narrow, Some(62.02)),
            ],
        )
        .unwrap();
        assert!(svg.contains("static part, RMS 157.0 nT") && svg.contains("after, RMS 62.02 nT"));
        // The narrow panel is drawn on the wide one's ±500 scale: its
        // ±400 tick exists although its own values stay within ±150.
        let n400 = texts(&svg).iter().filter(|t| *t == "400").count();
        assert!(
            n400 >= 3,
            "after panel not on the shared scale: {:?}",
            texts(&svg)
        );
    }

    #[test]
    fn direction_cells_are_labelled_with_the_counts_given() {
        use crate::calibrate::coverage::CELLS;
        let dirs = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(plot_directions_counted(&dirs, &[1, 2], "t", "").is_err());
        let mut counts = cell_counts(dirs.iter().copied());
        assert_eq!(counts.iter().sum::<usize>(), 2);
        counts[0] = 987;
        let svg = plot_directions_counted(&dirs, &counts, "t", "a note").unwrap();
        assert!(has(&svg, "987") && has(&svg, "a note"), "{:?}", texts(&svg));
        assert_eq!(counts.len(), CELLS);
    }
}
