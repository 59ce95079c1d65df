//! `fluxcal report`: plots and one self-contained HTML page that show how
//! good a calibration is on a data set.
//!
//! The plots are SVG drawn with plotters ([`crate::report::plot`]):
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

pub mod plot;

use crate::calibrate::coverage::{self, Coverage};
use crate::calibrate::fit::FitOptions;
use crate::error::Result;
use crate::format::CalibrationFile;
use crate::model::covariate::{params_at, rms_after_drift, Covariate, Outside, OutsideCounts};
use crate::model::metrics;
use crate::model::norm;
use crate::report::plot::{
    cell_counts, models_svg, plot_against_covariate, plot_directions_counted, plot_histogram_noted,
    plot_residual_vs_axis_units, scalar_error_svg, CovariateRow, ScalarErrors, MAX_POINTS,
};
use crate::samples::SampleView;
use std::fmt::Write;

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
    /// Eq. 8 RMS after calibration over the samples the fit kept, when the
    /// samples it rejected were found in the data.
    pub rms_after_kept: Option<f64>,
    /// Samples of the data the fit rejected (marked in the plots).
    pub rejected: usize,
    /// Unit of the readings (and offsets).
    pub units: String,
    /// Unit of the reference, and so of the RMS figures and the plots.
    pub reference_units: String,
    /// Covariate values outside the fitted range, per covariate, for a
    /// calibration with covariates.
    pub outside: Option<OutsideCounts>,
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

/// What a report is built on: the samples and what the CLI read beside
/// them.
#[derive(Debug, Clone, Default)]
pub struct ReportInput<'a> {
    /// Raw readings.
    pub m: &'a [[f64; 3]],
    /// Reference magnitudes.
    pub f: &'a [f64],
    /// The input's name in the page.
    pub input: &'a str,
    /// 1-based file line of each sample, when known: the samples the fit
    /// rejected are found by their lines (and index) in the fit's input.
    pub lines: Option<&'a [u64]>,
    /// One value per sample of each covariate of the calibration, in the
    /// file's order (empty for a static calibration).
    pub covariates: Vec<&'a [f64]>,
    /// Covariate values outside the fitted range.
    pub outside: Outside,
    /// Unit of this data's reference; `None`: the calibration's.
    pub reference_units: Option<&'a str>,
}

/// Builds the report of calibration `cal` on samples `m`, `f` (named `input`
/// in the page); [`build_with`] for covariates and rejected samples.
///
/// ```
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
///
/// let data = synthesize_random(&mag3300_params(), 500, 49_000.0, 1.0, &mut rng(2));
/// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR)))?;
/// let file = CalibrationFile::from_calibration(&cal, "nT", None);
/// let report = fluxcal::report::build(&file, &data.m, &data.f, "simulated")?;
/// assert!(report.html.contains("<svg") && report.rms_after < report.rms_before);
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn build(cal: &CalibrationFile, m: &[[f64; 3]], f: &[f64], input: &str) -> Result<Report> {
    build_with(
        cal,
        &ReportInput {
            m,
            f,
            input,
            ..Default::default()
        },
    )
}

/// The positions in `0..n` of the samples the fit of `cal` rejected, when
/// `inp` is the data it was fitted to: the same name, `n = kept + rejected`
/// samples and, when both are known, the same file lines.
fn rejected_positions(cal: &CalibrationFile, inp: &ReportInput) -> Vec<usize> {
    let Some(fs) = cal.fit.as_ref() else {
        return vec![];
    };
    let Some(rb) = fs.robust.as_ref() else {
        return vec![];
    };
    let n = inp.m.len();
    let same_name = fs.input.as_deref().is_none_or(|i| {
        std::path::Path::new(i).file_name() == std::path::Path::new(inp.input).file_name()
    });
    if rb.rejected.is_empty() || !same_name || fs.n + rb.rejected.len() != n {
        return vec![];
    }
    let mut out: Vec<usize> = rb.rejected.iter().map(|x| x.index).collect();
    let lines_agree = rb.rejected.iter().all(|x| {
        x.index < n
            && match (x.line, inp.lines) {
                (Some(l), Some(ls)) => ls[x.index] == l,
                _ => true,
            }
    });
    if !lines_agree {
        return vec![];
    }
    out.sort_unstable();
    out
}

/// Builds the report of calibration `cal` on `inp`: the scalar RMS before
/// and after over all samples (with covariate drifts when the file has
/// them), the plots from the thinned series (above [`MAX_POINTS`] every
/// k-th sample, plus every rejected one), and the page.
pub fn build_with(cal: &CalibrationFile, inp: &ReportInput) -> Result<Report> {
    let (m, f) = (inp.m, inp.f);
    let spec = cal.spec()?;
    let units = inp.reference_units.unwrap_or(cal.reference_units());
    let readings = cal.units.as_str();
    let ap = cal.params.applier();
    let covs: &[Covariate] = cal.covariates.as_deref().unwrap_or(&[]);
    if covs.len() != inp.covariates.len() {
        return Err(crate::error::Error::option(
            "covariates",
            format!(
                "the calibration has {} covariates, {} columns of values were given",
                covs.len(),
                inp.covariates.len()
            ),
        ));
    }
    // |B| - F of sample k: with the drifts at its covariate values.
    let after_at = |k: usize| -> f64 {
        if covs.is_empty() {
            ap.magnitude(m[k]) - f[k]
        } else {
            let u: Vec<f64> = covs
                .iter()
                .zip(&inp.covariates)
                .map(|(c, v)| c.offset_of(v[k], inp.outside).0)
                .collect();
            params_at(&cal.params, covs, &u).applier().magnitude(m[k]) - f[k]
        }
    };
    // The RMS figures stream over all samples; the plots use the thinned
    // series: no per-sample vector of the whole table is made.
    // Summed in sample order (the same bits as over a vector of them).
    let rms_before = metrics::rms_eq8(m.iter().zip(f).map(|(x, fk)| norm(*x) - fk));
    let (rms_after, outside) = if covs.is_empty() {
        (
            metrics::rms_eq8(m.iter().zip(f).map(|(x, fk)| ap.magnitude(*x) - fk)),
            None,
        )
    } else {
        let (r, counts) = rms_after_drift(&cal.params, covs, (m, f), &inp.covariates, inp.outside);
        (r.unwrap_or(f64::NAN), Some(counts))
    };
    let rejected = rejected_positions(cal, inp);
    // The samples the fit kept, in order.
    let kept = || {
        let mut r = rejected.iter().peekable();
        (0..m.len()).filter(move |k| {
            if r.peek() == Some(&k) {
                r.next();
                false
            } else {
                true
            }
        })
    };
    let rms_after_kept = (!rejected.is_empty()).then(|| metrics::rms_eq8(kept().map(&after_at)));
    // The legends of the thinned figure quote the figures of all (kept)
    // samples, the report's own.
    let legend_rms = match rms_after_kept {
        Some(a) => [metrics::rms_eq8(kept().map(|k| norm(m[k]) - f[k])), a],
        None => [rms_before, rms_after],
    };
    let cov = coverage::assess(m, f, spec);
    let step = m.len().div_ceil(MAX_POINTS).max(1);
    // Every step-th sample and every rejected one, in sample order.
    let mut shown: Vec<usize> = (0..m.len())
        .step_by(step)
        .chain(rejected.iter().copied())
        .collect();
    shown.sort_unstable();
    shown.dedup();
    let rejected_shown: Vec<usize> = {
        let mut r = rejected.iter().peekable();
        shown
            .iter()
            .enumerate()
            .filter_map(|(pos, k)| {
                while r.peek().is_some_and(|x| **x < *k) {
                    r.next();
                }
                (r.peek() == Some(&k)).then_some(pos)
            })
            .collect()
    };
    let sample: Vec<f64> = shown.iter().map(|&i| (i + 1) as f64).collect();
    let before: Vec<f64> = shown.iter().map(|&i| norm(m[i]) - f[i]).collect();
    let after: Vec<f64> = shown.iter().map(|&i| after_at(i)).collect();
    let m_shown: Vec<[f64; 3]> = shown.iter().map(|&i| m[i]).collect();
    let dirs: Vec<[f64; 3]> = m_shown
        .iter()
        .filter_map(|x| {
            let b = ap.apply(*x);
            let r = norm(b);
            (r > 0.0 && r.is_finite()).then(|| b.map(|c| c / r))
        })
        .collect();
    // Which samples the figures cover.
    let covers = if step > 1 {
        format!(
            "every {} of {} samples ({} drawn{})",
            coverage::ordinal(step),
            m.len(),
            shown.len(),
            if rejected.is_empty() {
                String::new()
            } else {
                ", with every rejected one".into()
            }
        )
    } else {
        format!("all {} samples", m.len())
    };
    let rejected_note = if rejected.is_empty() {
        String::new()
    } else {
        format!("; the {} the fit rejected marked ×", rejected.len())
    };
    let title = if step > 1 {
        format!("Scalar error per sample: {covers}{rejected_note}; RMS over all")
    } else {
        format!("Scalar error per sample: {covers}{rejected_note}")
    };
    let x_label = if step > 1 {
        format!("sample number (every {} drawn)", coverage::ordinal(step))
    } else {
        "sample number".to_string()
    };
    let histogram_note = if step > 1 {
        format!(" (every {} of {})", coverage::ordinal(step), m.len())
    } else {
        String::new()
    };
    let kept_after: Vec<f64> = {
        let mut r = rejected_shown.iter().peekable();
        after
            .iter()
            .enumerate()
            .filter_map(|(pos, v)| {
                if r.peek() == Some(&&pos) {
                    r.next();
                    None
                } else {
                    Some(*v)
                }
            })
            .collect()
    };
    let histogram_note = if rejected.is_empty() {
        histogram_note
    } else {
        format!(
            "{histogram_note}, the {} rejected left out",
            rejected_shown.len()
        )
    };
    let after_label = format!("after {} calibration", cal.model);
    let mut plots = vec![
        Plot {
            file: "error_per_sample.svg".into(),
            title: "Scalar error per sample, before (|m| − F) and after (|B| − F) calibration"
                .into(),
            svg: scalar_error_svg(&ScalarErrors {
                title: &title,
                before: &before,
                after: &after,
                after_label: &after_label,
                unit: units,
                sample: &sample,
                rejected: &rejected_shown,
                after_limit: None,
                x_label: &x_label,
                rms: Some(legend_rms),
                readings_unit: readings,
            })?,
        },
        Plot {
            file: "residual_histogram.svg".into(),
            title: "Residual histogram".into(),
            svg: plot_histogram_noted(&kept_after, units, &histogram_note)?,
        },
        Plot {
            file: "residual_vs_axis.svg".into(),
            title: format!(
                "Residual against each axis's reading (a curve = unmodelled nonlinearity): {covers}"
            ),
            svg: plot_residual_vs_axis_units(&m_shown, &after, readings, units)?,
        },
    ];
    if let Some(p) = models_plot(
        cal,
        &shown,
        &rejected_shown,
        m,
        f,
        &after,
        units,
        &covers,
        &x_label,
    )? {
        plots.push(p);
    }
    // RMS of the static part alone over all samples (the covariate plots).
    let rms_static = (!covs.is_empty())
        .then(|| metrics::rms_eq8(m.iter().zip(f).map(|(x, fk)| ap.magnitude(*x) - fk)));
    let before_unit = if readings != units {
        format!("{readings} − {units}")
    } else {
        units.to_string()
    };
    for (c, cov_values) in covs.iter().zip(&inp.covariates) {
        let x: Vec<f64> = shown.iter().map(|&i| cov_values[i]).collect();
        let static_after: Vec<f64> = shown.iter().map(|&i| ap.magnitude(m[i]) - f[i]).collect();
        let what = c.kind.to_string();
        let x_desc = if c.column == what {
            format!("{what} ({})", c.unit)
        } else {
            format!("{what}, column {} ({})", c.column, c.unit)
        };
        plots.push(Plot {
            file: format!(
                "error_vs_{}.svg",
                c.column
                    .replace(|ch: char| !ch.is_ascii_alphanumeric(), "_")
            ),
            title: format!(
                "Scalar error against {what} (column '{}'), before and after: {covers}",
                c.column
            ),
            svg: plot_against_covariate(
                &x_desc,
                c.range,
                &x,
                &[
                    CovariateRow {
                        caption: "before calibration: |m| - F",
                        values: &before,
                        rms: Some(rms_before),
                        unit: &before_unit,
                    },
                    CovariateRow {
                        caption: "static part only (drifts at the reference): |B| - F",
                        values: &static_after,
                        rms: rms_static,
                        unit: units,
                    },
                    CovariateRow {
                        caption: "after, with the drifts: |B| - F",
                        values: &after,
                        rms: Some(rms_after),
                        unit: units,
                    },
                ],
            )?,
        });
    }
    // Cells counted over all samples, calibrated by the file (the dots are
    // the drawn ones).
    let counts = cell_counts(m.iter().filter_map(|x| {
        let b = ap.apply(*x);
        let r = norm(b);
        (r > 0.0 && r.is_finite()).then(|| b.map(|c| c / r))
    }));
    let hit = counts.iter().filter(|c| **c > 0).count();
    let table_note = if hit == cov.cells_hit {
        String::new()
    } else {
        format!(
            "The coverage table's {} of {} cells are counted on the directions of the fit's starting ellipsoid, not of this calibration.",
            cov.cells_hit, cov.cells
        )
    };
    plots.push(Plot {
        file: "directions.svg".into(),
        title: format!("Sampled field directions on the sphere: {covers}"),
        svg: plot_directions_counted(
            &dirs,
            &counts,
            &format!(
                "Calibrated field directions (equal-area): {hit} of {} cells hit; numbers: samples per cell, of all {}",
                counts.len(),
                m.len()
            ),
            &table_note,
        )?,
    });
    let figures = Figures {
        rms_before,
        rms_after,
        rms_after_kept,
        rejected: rejected.len(),
        outside: outside.clone(),
        units,
    };
    let html = html_page(cal, inp.input, m.len(), &figures, &cov, &plots);
    Ok(Report {
        plots,
        html,
        rms_before,
        rms_after,
        coverage: cov,
        rms_after_kept,
        rejected: rejected.len(),
        units: readings.to_string(),
        reference_units: units.to_string(),
        outside,
    })
}

/// The scalar figures of a report, for its page.
struct Figures<'a> {
    rms_before: f64,
    rms_after: f64,
    rms_after_kept: Option<f64>,
    rejected: usize,
    outside: Option<OutsideCounts>,
    units: &'a str,
}

/// Linear and poly3 refitted on the drawn (not rejected) samples beside the
/// calibration's own model, on one y scale; `None` when they could not be
/// fitted (too few samples, poor coverage).
#[allow(clippy::too_many_arguments)]
fn models_plot(
    cal: &CalibrationFile,
    shown: &[usize],
    rejected_shown: &[usize],
    m: &[[f64; 3]],
    f: &[f64],
    after: &[f64],
    units: &str,
    covers: &str,
    x_label: &str,
) -> Result<Option<Plot>> {
    let keep: Vec<usize> = (0..shown.len())
        .filter(|p| rejected_shown.binary_search(p).is_err())
        .collect();
    if keep.len() < 60 {
        return Ok(None);
    }
    let mk: Vec<[f64; 3]> = keep.iter().map(|&p| m[shown[p]]).collect();
    let fk: Vec<f64> = keep.iter().map(|&p| f[shown[p]]).collect();
    let sample: Vec<f64> = keep.iter().map(|&p| (shown[p] + 1) as f64).collect();
    let mut rows: Vec<(String, Vec<f64>)> = Vec::new();
    for name in ["linear", "poly3"] {
        let spec: crate::model::ModelSpec = name.parse()?;
        let Ok(r) = crate::calibrate::fit::fit(SampleView::new(&mk, &fk), &FitOptions::new(spec))
        else {
            return Ok(None);
        };
        let a = r.params.applier();
        rows.push((
            format!(
                "{name} refitted on these {} samples (in-sample, {} parameters)",
                mk.len(),
                spec.n_params()
            ),
            mk.iter()
                .zip(&fk)
                .map(|(x, fv)| a.magnitude(*x) - fv)
                .collect(),
        ));
    }
    rows.push((
        format!(
            "the calibration's {}{} (from the file), on the same samples",
            cal.model,
            if cal.covariates.is_some() {
                " with its drifts"
            } else {
                ""
            }
        ),
        keep.iter().map(|&p| after[p]).collect(),
    ));
    Ok(Some(Plot {
        file: "models_compared.svg".into(),
        title: format!("Linear, poly3 and the calibration's model on one scale: {covers}"),
        svg: models_svg(
            "Scalar error |B| - F of each model, one y scale (in-sample: the CV RMS says which generalises)",
            &sample,
            &rows,
            units,
            x_label,
        )?,
    }))
}

/// `v` with `decimals` decimals, digits grouped in threes by a narrow space
/// on both sides of the point and a real minus sign: `0.969 369 2`,
/// `−1 082.438`.
pub fn grouped(v: f64, decimals: usize) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let t = format!("{:.decimals$}", v.abs());
    let (int, frac) = t.split_once('.').unwrap_or((&t, ""));
    let sep = '\u{202F}';
    let mut out = String::new();
    if v < 0.0 && t.chars().any(|c| c.is_ascii_digit() && c != '0') {
        out.push('−');
    }
    for (i, c) in int.chars().enumerate() {
        if i > 0 && (int.len() - i) % 3 == 0 && int.len() > 3 {
            out.push(sep);
        }
        out.push(c);
    }
    if !frac.is_empty() {
        out.push('.');
        for (i, c) in frac.chars().enumerate() {
            if i > 0 && i % 3 == 0 && frac.len() > 4 {
                out.push(sep);
            }
            out.push(c);
        }
    }
    out
}

/// `v` in scientific notation for the page: `−4.913 × 10<sup>−9</sup>`,
/// `digits` significant digits (fixed point between 10⁻³ and 10⁶).
pub fn scientific_html(v: f64, digits: usize) -> String {
    if v == 0.0 || !v.is_finite() {
        return grouped(v, 0);
    }
    let e = v.abs().log10().floor() as i32;
    if (-3..6).contains(&e) {
        return grouped(v, (digits as i32 - 1 - e).max(0) as usize);
    }
    let mant = v / 10f64.powi(e);
    let exp = if e < 0 {
        format!("−{}", -e)
    } else {
        e.to_string()
    };
    format!(
        "{} × 10<sup>{exp}</sup>",
        grouped(mant, digits.saturating_sub(1))
    )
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
    fig: &Figures,
    cov: &Coverage,
    plots: &[Plot],
) -> String {
    // RMS figures in the reference's unit, offsets in the readings'.
    let u = escape(fig.units);
    let ru = escape(&cal.units);
    let (rms_before, rms_after) = (fig.rms_before, fig.rms_after);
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
    if let Some(k) = fig.rms_after_kept {
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">RMS after on the {} samples the fit kept ({} rejected, --reject-sigma)</th><td>{k:.4} {u}</td></tr>",
            n - fig.rejected,
            fig.rejected
        );
    }
    if fig.units != cal.units {
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">units</th><td class=\"l\">readings and offsets in {ru}; reference, calibrated output and RMS in {u}{}</td></tr>",
            if fig.units == crate::reference::UNIT_SPHERE {
                " (the unit sphere: fractions of the field magnitude)"
            } else {
                ""
            }
        );
    }
    if let (Some(o), Some(covs)) = (&fig.outside, cal.covariates.as_ref()) {
        for (c, k) in covs.iter().zip(&o.counts) {
            if *k > 0 {
                let _ = writeln!(
                    h,
                    "<tr><th class=\"l\">{} column '{}' outside the fitted range {} to {} {}</th><td>{k} samples</td></tr>",
                    c.kind,
                    escape(&c.column),
                    c.range[0],
                    c.range[1],
                    escape(&c.unit)
                );
            }
        }
    }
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
    let _ = writeln!(h, "<h2>Parameters (paper Table I layout)</h2>");
    // Which standard errors (absent: the iid ones).
    if let Some(d) = unc.and_then(|u| u.dependence.as_ref()) {
        let how = match (d.lags, d.blocks) {
            (Some(l), _) => format!("HAC sandwich (Newey–West, {l} lags)"),
            (_, Some(b)) => format!("delete-one-block jackknife over {b} contiguous blocks"),
            _ => d.method.to_string(),
        };
        let _ = writeln!(
            h,
            "<p>Standard errors and correlations: {how}; the residuals correlate at {:.4} between neighbours, worth {:.0} independent samples (the independent-noise figures are in the file's <code>uncertainty.dependence.iid_std_errors</code>).</p>",
            d.residual_correlation, d.effective_samples
        );
    }
    let _ = write!(
        h,
        "<table>\n<tr><th class=\"l\">parameter</th><th>value</th><th>standard error</th><th class=\"l\">unit</th></tr>\n"
    );
    // Readable numbers: k0 to 7 decimals, angles to 6, offsets to 3,
    // digits grouped in threes; higher k in scientific notation; standard
    // errors to 2 significant digits.
    let mut row = |name: String, v: String, se: Option<f64>, unit: String| {
        let _ = writeln!(
            h,
            "<tr><td class=\"l\">{name}</td><td>{v}</td><td>{}</td><td class=\"l\">{unit}</td></tr>",
            se.map_or("–".into(), |e| scientific_html(e, 2))
        );
    };
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        for (k, v) in p.k[i].iter().enumerate() {
            let (unit, text) = if k == 0 {
                let unit = if fig.units == cal.units {
                    "1".to_string()
                } else {
                    format!("{u}/{ru}")
                };
                // 7 decimals near 1; 7 significant digits otherwise (a
                // unit-sphere scale factor is 4.6e-4 F per count).
                let text = if (0.1..1e4).contains(&v.abs()) {
                    grouped(*v, 7)
                } else {
                    scientific_html(*v, 7)
                };
                (unit, text)
            } else {
                (format!("{ru}<sup>−{k}</sup>"), scientific_html(*v, 5))
            };
            row(
                format!("k{axis}{k}"),
                text,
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
        row(name.into(), grouped(v, 6), se, "degrees".into());
    }
    for i in 0..3 {
        row(
            format!("Er{}", i + 1),
            grouped(p.offset[i], 3),
            unc.map(|x| x.offset[i]),
            ru.clone(),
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
            rb.downweighted_count(),
            rb.rejected_count(),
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
    fn parameters_read_in_groups_of_three() {
        let n = '\u{202F}';
        assert_eq!(grouped(0.9693692, 7), format!("0.969{n}369{n}2"));
        assert_eq!(grouped(-1082.4381, 3), format!("−1{n}082.438"));
        assert_eq!(grouped(56.5, 3), "56.500");
        assert_eq!(grouped(-0.0000001, 3), "0.000");
        assert_eq!(scientific_html(-4.9137e-9, 4), "−4.914 × 10<sup>−9</sup>");
        assert_eq!(scientific_html(6.461, 2), "6.5");
    }

    #[test]
    fn escape_covers_markup() {
        assert_eq!(
            escape("<a href='x'>&\""),
            "&lt;a href=&#39;x&#39;&gt;&amp;&quot;"
        );
    }
}
