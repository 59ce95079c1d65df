//! SVG figures (plotters, SVG backend): stacked panels of per-measurement
//! series, and on top of them the scalar-error figure of paper Figs. 4–7
//! (scalar error of each measurement before and after calibration).
//!
//! The functions return the SVG document as a string; writing it is the
//! caller's business.

use crate::error::{Error, Result};
use crate::metrics::rms_eq8;
use plotters::prelude::*;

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
    Error::Plot(format!("{e:?}"))
}

/// Draws `figure` as SVG: panels stacked vertically, each with a zero line,
/// its series as lines with markers, and a legend.
pub fn figure_svg(figure: &Figure) -> Result<String> {
    if figure.panels.is_empty() {
        return Err(Error::Plot("a figure needs at least one panel".into()));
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
