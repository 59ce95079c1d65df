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
//! the tables: summary, the vector RMS and the alignment (for samples with a
//! vector reference), parameters with standard errors, correlations,
//! coverage, the `auto` comparison and the down-weighted/rejected samples
//! stored in the calibration file.

pub mod plot;

use crate::calibrate::coverage::{self, Coverage};
use crate::calibrate::fit::{CovariateInput, FitOptions};
use crate::calibrate::select::covariate_column;
use crate::error::Result;
use crate::format::CalibrationFile;
use crate::model::covariate::{
    params_at, rms_after_drift, Covariate, CovariateSpec, Outside, OutsideCounts,
};
use crate::model::metrics;
use crate::model::norm;
use crate::model::ParamKind;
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
    /// The vector RMS before and after calibration, when the samples have
    /// a vector reference.
    pub vector: Option<VectorFigures>,
}

/// The vector RMS of a report on samples with a vector reference `B_ref`
/// (paper eq. 8 of the vector residual, `n − 1` degrees of freedom), in the
/// reference's unit, as `fluxcal eval --ref-cols` prints it.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorFigures {
    /// RMS of `|m − B_ref|` (raw readings against the reference vector).
    pub rms_before: f64,
    /// Per reference component of the same.
    pub components_before: [f64; 3],
    /// RMS of `|R B − B_ref|`: the calibration (with its drifts), then its
    /// alignment `R` to the reference frame when the file has one.
    pub rms_after: f64,
    /// Per reference component of the same.
    pub components_after: [f64; 3],
    /// Whether the after figures are in the reference frame (the file has
    /// an alignment); `false`: compared in the sensor frame.
    pub aligned: bool,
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

/// What a report is built on: the samples and how to read them.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReportInput<'a> {
    /// The samples: readings and reference magnitudes; their 1-based file
    /// lines when known (the samples the fit rejected are found by their
    /// lines and index in the fit's input); the temperature and time
    /// columns the calibration's drifts read (required when it has
    /// covariates); a vector reference (the page then shows the vector RMS
    /// and the alignment).
    pub samples: SampleView<'a>,
    /// The input's name in the page.
    pub input: &'a str,
    /// What to do with covariate values outside the fitted range.
    pub outside: Outside,
    /// Unit of this data's reference; `None`: the calibration's.
    pub reference_units: Option<&'a str>,
}

impl<'a> ReportInput<'a> {
    /// `samples` named `input`, covariates clamped to the fitted range,
    /// the calibration's reference unit.
    pub fn new(samples: impl Into<SampleView<'a>>, input: &'a str) -> Self {
        ReportInput {
            samples: samples.into(),
            input,
            ..ReportInput::default()
        }
    }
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
    let n = inp.samples.len();
    let same_name = fs.input.as_deref().is_none_or(|i| {
        std::path::Path::new(i).file_name() == std::path::Path::new(inp.input).file_name()
    });
    if rb.rejected.is_empty() || !same_name || fs.n + rb.rejected.len() != n {
        return vec![];
    }
    let mut out: Vec<usize> = rb.rejected.iter().map(|x| x.index).collect();
    let lines_agree = rb.rejected.iter().all(|x| {
        x.index < n
            && match (x.line, inp.samples.lines().filter(|l| l.len() == n)) {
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
/// them, read from the samples' temperature and time columns), the vector
/// RMS when the samples have a vector reference, the plots from the
/// thinned series (above [`MAX_POINTS`] every k-th sample, plus every
/// rejected one), and the page.
///
/// ```
/// use fluxcal::report::{build, ReportInput};
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
///
/// let data = synthesize_random(&mag3300_params(), 500, 49_000.0, 1.0, &mut rng(2));
/// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR)))?;
/// let file = CalibrationFile::from_calibration(&cal, "nT", None);
/// let report = build(&file, &ReportInput::new(&data, "simulated"))?;
/// assert!(report.html.contains("<svg") && report.rms_after < report.rms_before);
/// assert!(report.vector.is_none()); // no vector reference in the samples
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn build(cal: &CalibrationFile, inp: &ReportInput) -> Result<Report> {
    let (m, f) = (inp.samples.m, inp.samples.f);
    if f.len() != m.len() {
        return Err(crate::error::Error::option(
            "samples",
            format!(
                "{} reference magnitudes for {} readings: one per sample",
                f.len(),
                m.len()
            ),
        ));
    }
    let spec = cal.spec()?;
    let units = inp.reference_units.unwrap_or(cal.reference_units());
    let readings = cal.units.as_str();
    let ap = cal.params.applier();
    let covs: &[Covariate] = cal.covariates.as_deref().unwrap_or(&[]);
    // The samples' column of each covariate of the file, in its order.
    let cov_values: Vec<&[f64]> = covs
        .iter()
        .map(|c| covariate_column(&inp.samples, c.kind).map(|col| col.values.as_slice()))
        .collect::<Result<_>>()?;
    // The calibration at sample k's covariate values.
    let params_of = |k: usize| {
        let u: Vec<f64> = covs
            .iter()
            .zip(&cov_values)
            .map(|(c, v)| c.offset_of(v[k], inp.outside).0)
            .collect();
        params_at(&cal.params, covs, &u)
    };
    // |B| - F of sample k: with the drifts at its covariate values.
    let after_at = |k: usize| -> f64 {
        if covs.is_empty() {
            ap.magnitude(m[k]) - f[k]
        } else {
            params_of(k).applier().magnitude(m[k]) - f[k]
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
        let (r, counts) = rms_after_drift(&cal.params, covs, (m, f), &cov_values, inp.outside);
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
        &Drawn {
            shown: &shown,
            rejected_shown: &rejected_shown,
            after: &after,
            covers: &covers,
            x_label: &x_label,
        },
        inp,
        &cov_values,
        units,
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
    for (c, cov_values) in covs.iter().zip(&cov_values) {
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
            "The coverage table's {} of {} cells are counted on the fit's data (at most 8192 of its samples; in files written before this version, on the directions of the fit's starting ellipsoid), not on these samples.",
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
    // The vector RMS (eval's figures), the drifts at each sample's values.
    let rotation = cal.alignment.as_ref().map(|a| a.matrix());
    let vector = inp.samples.reference.map(|r| {
        let b = &r.values;
        let (rms_before, components_before) = metrics::vector_rms(m, b, |_, x| x);
        let (rms_after, components_after) = if covs.is_empty() {
            let ap = cal.params.applier().rotated(rotation);
            metrics::vector_rms(m, b, |_, x| ap.apply(x))
        } else {
            metrics::vector_rms(m, b, |k, x| {
                params_of(k).applier().rotated(rotation).apply(x)
            })
        };
        VectorFigures {
            rms_before,
            components_before,
            rms_after,
            components_after,
            aligned: rotation.is_some(),
        }
    });
    let figures = Figures {
        rms_before,
        rms_after,
        rms_after_kept,
        rejected: rejected.len(),
        outside: outside.clone(),
        units,
        vector: vector.as_ref(),
        frame: inp.samples.reference.map(|r| &r.columns),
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
        vector,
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
    vector: Option<&'a VectorFigures>,
    /// The vector reference's columns.
    frame: Option<&'a [String; 3]>,
}

/// The thinned series of a report's figures.
struct Drawn<'a> {
    /// Positions of the drawn samples.
    shown: &'a [usize],
    /// Positions in `shown` of the samples the fit rejected.
    rejected_shown: &'a [usize],
    /// `|B| − F` of the calibration (with its drifts) at each drawn sample.
    after: &'a [f64],
    /// Which samples the figures cover, for the titles.
    covers: &'a str,
    x_label: &'a str,
}

/// Linear and poly3 refitted on the drawn (not rejected) samples beside the
/// calibration's own model, on one y scale: with the calibration's drift
/// terms (the same covariates, orders and groups) when it has covariates,
/// scalar fits to `|B_ref|` when the samples have a vector reference.
/// `None` when they could not be fitted (too few samples, poor coverage,
/// a drift the drawn samples cannot determine).
fn models_plot(
    cal: &CalibrationFile,
    drawn: &Drawn,
    inp: &ReportInput,
    cov_values: &[&[f64]],
    units: &str,
) -> Result<Option<Plot>> {
    let Some((sample, rows)) = model_rows(cal, drawn, inp, cov_values)? else {
        return Ok(None);
    };
    let covs: &[Covariate] = cal.covariates.as_deref().unwrap_or(&[]);
    let title = if covs.is_empty() {
        format!(
            "Linear, poly3 and the calibration's model on one scale: {}",
            drawn.covers
        )
    } else {
        format!(
            "Linear and poly3 with the calibration's {} drift terms, and the calibration's model, on one scale: {}",
            drift_names(covs),
            drawn.covers
        )
    };
    Ok(Some(Plot {
        file: "models_compared.svg".into(),
        title,
        svg: models_svg(
            "Scalar error |B| - F of each model, one y scale (in-sample: the CV RMS says which generalises)",
            &sample,
            &rows,
            units,
            drawn.x_label,
        )?,
    }))
}

/// `temperature (column 'T') and time (column 't')`.
fn drift_names(covs: &[Covariate]) -> String {
    covs.iter()
        .map(|c| format!("{} (column '{}')", c.kind, c.column))
        .collect::<Vec<_>>()
        .join(" and ")
}

/// The rows of [`models_plot`]: the sample numbers and, per model, its
/// label and `|B| − F` at each kept drawn sample (linear, poly3, the
/// calibration's).
#[allow(clippy::type_complexity)]
fn model_rows(
    cal: &CalibrationFile,
    drawn: &Drawn,
    inp: &ReportInput,
    cov_values: &[&[f64]],
) -> Result<Option<(Vec<f64>, Vec<(String, Vec<f64>)>)>> {
    let (m, f) = (inp.samples.m, inp.samples.f);
    let (shown, after) = (drawn.shown, drawn.after);
    let keep: Vec<usize> = (0..shown.len())
        .filter(|p| drawn.rejected_shown.binary_search(p).is_err())
        .collect();
    if keep.len() < 60 {
        return Ok(None);
    }
    let mk: Vec<[f64; 3]> = keep.iter().map(|&p| m[shown[p]]).collect();
    let fk: Vec<f64> = keep.iter().map(|&p| f[shown[p]]).collect();
    let sample: Vec<f64> = keep.iter().map(|&p| (shown[p] + 1) as f64).collect();
    let covs: &[Covariate] = cal.covariates.as_deref().unwrap_or(&[]);
    // The covariates' values at the kept drawn samples, and the drift
    // terms of the file (order and groups per covariate).
    let vk: Vec<Vec<f64>> = cov_values
        .iter()
        .map(|v| keep.iter().map(|&p| v[shown[p]]).collect())
        .collect();
    let inputs: Vec<CovariateInput> = covs
        .iter()
        .zip(&vk)
        .map(|(c, values)| CovariateInput {
            spec: CovariateSpec {
                kind: c.kind,
                order: c.coefficients.order(),
                terms: c.coefficients.terms(),
            },
            column: &c.column,
            unit: &c.unit,
            values,
        })
        .collect();
    let drifts = drift_names(covs);
    let mut rows: Vec<(String, Vec<f64>)> = Vec::new();
    for name in ["linear", "poly3"] {
        let spec: crate::model::ModelSpec = name.parse()?;
        let options = FitOptions::new(spec);
        let fitted = if inputs.is_empty() {
            crate::calibrate::fit::fit(SampleView::new(&mk, &fk), &options)
        } else {
            inputs
                .iter()
                .try_for_each(|c| c.spec.validate(&spec))
                .and_then(|_| {
                    crate::calibrate::fit::covariates::fit_covariates(
                        (&mk, &fk, None),
                        &inputs,
                        &options,
                        false,
                    )
                })
        };
        let Ok(r) = fitted else {
            return Ok(None);
        };
        let residuals: Vec<f64> = match r.drift.as_ref() {
            None => {
                let a = r.params.applier();
                mk.iter()
                    .zip(&fk)
                    .map(|(x, fv)| a.magnitude(*x) - fv)
                    .collect()
            }
            Some(d) => (0..mk.len())
                .map(|j| {
                    let u: Vec<f64> = d
                        .covariates
                        .iter()
                        .zip(&vk)
                        .map(|(c, v)| c.offset_of(v[j], Outside::Extrapolate).0)
                        .collect();
                    params_at(&r.params, &d.covariates, &u)
                        .applier()
                        .magnitude(mk[j])
                        - fk[j]
                })
                .collect(),
        };
        let label = if inputs.is_empty() {
            format!(
                "{name} refitted on these {} samples (in-sample, {} parameters{})",
                mk.len(),
                spec.n_params(),
                if inp.samples.reference.is_some() {
                    ", a scalar fit to |B_ref|"
                } else {
                    ""
                }
            )
        } else {
            format!(
                "{name} + the file's {drifts} drift, refitted on these {} samples (in-sample, {} parameters)",
                mk.len(),
                r.param_names.len()
            )
        };
        rows.push((label, residuals));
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
    Ok(Some((sample, rows)))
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
        // The threshold the file records, in the library's words (the
        // report is read by users of every front end).
        let beyond = fit
            .and_then(|f| f.robust.as_ref())
            .and_then(|r| r.reject_sigma)
            .map(|k| format!(" beyond {k} robust σ"))
            .unwrap_or_default();
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">RMS after on the {} samples the fit kept ({} rejected{beyond})</th><td>{k:.4} {u}</td></tr>",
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
    if let Some(v) = fig.vector {
        vector_section(&mut h, cal, v, fig.frame, &u);
    }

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
    // The rows in the one layout of the parameters (Params::entries).
    for entry in p.entries() {
        let v = entry.value;
        match entry.kind {
            ParamKind::Scale { axis, power: k } => {
                let (unit, text) = if k == 0 {
                    let unit = if fig.units == cal.units {
                        "1".to_string()
                    } else {
                        format!("{u}/{ru}")
                    };
                    // 7 decimals near 1; 7 significant digits otherwise (a
                    // unit-sphere scale factor is 4.6e-4 F per count).
                    let text = if (0.1..1e4).contains(&v.abs()) {
                        grouped(v, 7)
                    } else {
                        scientific_html(v, 7)
                    };
                    (unit, text)
                } else {
                    (format!("{ru}<sup>−{k}</sup>"), scientific_html(v, 5))
                };
                row(
                    entry.kind.name(),
                    text,
                    unc.and_then(|x| x.k[axis].get(k).copied()),
                    unit,
                );
            }
            ParamKind::Angle(i) => row(
                ["α", "β", "γ"][i].into(),
                grouped(v, 6),
                unc.and_then(|x| [x.alpha_deg, x.beta_deg, x.gamma_deg][i]),
                "degrees".into(),
            ),
            ParamKind::Offset(i) => row(
                entry.kind.name(),
                grouped(v, 3),
                unc.map(|x| x.offset[i]),
                ru.clone(),
            ),
            // Params hold the offset structure's common scale on every
            // axis: entries() lists it as each axis's Scale.
            ParamKind::CommonScale => {}
        }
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

/// The vector RMS per reference component and in all, before and after,
/// and the alignment to the reference frame with its standard errors (as
/// `fit` and `eval` print them).
fn vector_section(
    h: &mut String,
    cal: &CalibrationFile,
    v: &VectorFigures,
    frame: Option<&[String; 3]>,
    u: &str,
) {
    let names = frame.map_or(["x".into(), "y".into(), "z".into()], |f| {
        f.clone().map(|c| escape(&c))
    });
    let _ = write!(
        h,
        "<h2>Vector reference (columns {})</h2>\n<p>Vector RMS (eq. 8 of the vector residual) in {u}, in all and per component of the reference.</p>\n<table>\n<tr><th class=\"l\"></th><th>in all</th><th>{}</th><th>{}</th><th>{}</th></tr>\n",
        names.join(", "),
        names[0],
        names[1],
        names[2]
    );
    let after = if v.aligned {
        "after calibration and alignment (R B − B_ref)"
    } else {
        "after calibration (B − B_ref; the file has no alignment: compared in the sensor frame)"
    };
    for (what, total, c) in [
        (
            "before calibration (m − B_ref)",
            v.rms_before,
            v.components_before,
        ),
        (after, v.rms_after, v.components_after),
    ] {
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">{what}</th><td>{total:.4} {u}</td><td>{:.4} {u}</td><td>{:.4} {u}</td><td>{:.4} {u}</td></tr>",
            c[0], c[1], c[2]
        );
    }
    h.push_str("</table>\n");
    if let Some(a) = &cal.alignment {
        let _ = write!(
            h,
            "<p>Alignment of the calibrated sensor to the reference frame (R = Rz Ry Rx, <code>B_ref = R B</code>).</p>\n<table>\n<tr><th class=\"l\">angle</th><th>value</th><th>standard error</th><th class=\"l\">unit</th></tr>\n"
        );
        for (i, name) in ["roll (about x)", "pitch (about y)", "yaw (about z)"]
            .iter()
            .enumerate()
        {
            let _ = writeln!(
                h,
                "<tr><td class=\"l\">{name}</td><td>{:.5}</td><td>{}</td><td class=\"l\">degrees</td></tr>",
                a.angles_deg[i],
                a.std_errors_deg.map_or("–".into(), |s| format!("{:.5}", s[i]))
            );
        }
        h.push_str("</table>\n");
    }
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

    use crate::model::covariate::{CovariateKind, DriftTerms};
    use crate::samples::VectorReference;
    use crate::sim::simulate::{
        mag3300_params, record, record_coil, Bench, CoilOptions, RecordOptions, Strategy,
    };
    use crate::{calibrate, CalibrateOptions, CvPolicy, ModelChoice, ModelSpec};

    fn rms(v: &[f64]) -> f64 {
        metrics::rms_eq8(v.iter().copied())
    }

    /// A drift calibration's comparison refits linear and poly3 with the
    /// same temperature terms: the poly3 refit on all the samples reaches
    /// the calibration's own optimum, far below a static poly3 (what the
    /// figure compared before: a static refit beside a drift model).
    #[test]
    fn models_are_refitted_with_the_calibrations_covariates() {
        let ramp = RecordOptions {
            strategy: Strategy::Random { n: 4000 },
            ambient_ramp_c: Some([20.0, 40.0]),
        };
        let run = record(&Bench::mag3300(), &ramp, 3).unwrap();
        let samples = run.samples();
        let options = CalibrateOptions {
            cv: CvPolicy::Off,
            covariates: vec![CovariateSpec {
                kind: CovariateKind::Temperature,
                order: 1,
                terms: DriftTerms::default(),
            }],
            ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3).unwrap()))
        };
        let file =
            CalibrationFile::from_calibration(&calibrate(&samples, &options).unwrap(), "nT", None);
        let covs = file.covariates.as_deref().unwrap();
        let t = &run.temperature;
        let after: Vec<f64> = (0..run.len())
            .map(|k| {
                let u = [covs[0].offset_of(t[k], Outside::Clamp).0];
                params_at(&file.params, covs, &u)
                    .applier()
                    .magnitude(run.m[k])
                    - run.f[k]
            })
            .collect();
        let shown: Vec<usize> = (0..run.len()).collect();
        let drawn = Drawn {
            shown: &shown,
            rejected_shown: &[],
            after: &after,
            covers: "all",
            x_label: "sample number",
        };
        let (sample, rows) = model_rows(&file, &drawn, &ReportInput::new(&samples, "warm"), &[t])
            .unwrap()
            .unwrap();
        assert_eq!(sample.len(), run.len());
        for (label, _) in &rows[..2] {
            assert!(
                label.contains(
                    "+ the file's temperature (column 'T') drift, refitted on these 4000"
                ),
                "{label}"
            );
        }
        // poly3: 18 static + 6 drift parameters (offsets and scales, order 1).
        assert!(rows[1].0.contains("24 parameters"), "{}", rows[1].0);
        let (linear, poly3, own) = (rms(&rows[0].1), rms(&rows[1].1), rms(&rows[2].1));
        assert!(
            (poly3 - own).abs() < 1e-6 * own,
            "poly3 + T refit {poly3} vs the calibration {own}"
        );
        assert!(linear > poly3, "linear {linear} poly3 {poly3}");
        let plain =
            crate::calibrate::fit::fit(&samples, &FitOptions::new(ModelSpec::poly(3).unwrap()))
                .unwrap();
        assert!(
            poly3 < 0.7 * plain.rms_after,
            "poly3 + T {poly3} vs static poly3 {}",
            plain.rms_after
        );
        // The page's figure says what it compares.
        let report = build(&file, &ReportInput::new(&samples, "warm")).unwrap();
        let fig = report
            .plots
            .iter()
            .find(|p| p.file == "models_compared.svg")
            .unwrap();
        assert!(
            fig.title.starts_with(
                "Linear and poly3 with the calibration's temperature (column 'T') drift terms"
            ),
            "{}",
            fig.title
        );
        // Without the temperature column the report is refused, naming it.
        let bare = crate::Samples::new(run.m.clone(), run.f.clone());
        let e = build(&file, &ReportInput::new(&bare, "warm")).unwrap_err();
        assert!(e.to_string().contains("temperature column"), "{e}");
    }

    /// A vector-reference calibration's report has the fit's vector RMS
    /// (in all and per component) and its alignment, in its page; a scalar
    /// report of the same readings has neither.
    #[test]
    fn vector_reference_report_shows_the_vector_rms_and_the_alignment() {
        let run = record_coil(&mag3300_params(), &CoilOptions::default(), 5).unwrap();
        let samples = crate::Samples {
            reference: Some(VectorReference {
                values: run.b_ref.clone(),
                columns: ["bx", "by", "bz"].map(String::from),
            }),
            ..run.samples()
        };
        let options = CalibrateOptions {
            cv: CvPolicy::Off,
            ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3).unwrap()))
        };
        let cal = calibrate(&samples, &options).unwrap();
        let fitted = cal.vector.clone().unwrap();
        let file = CalibrationFile::from_calibration(&cal, "nT", None);
        let report = build(&file, &ReportInput::new(&samples, "coil")).unwrap();
        let v = report.vector.as_ref().unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs();
        assert!(v.aligned);
        assert!(close(v.rms_before, fitted.rms.rms_vector_before));
        assert!(
            close(v.rms_after, fitted.rms.rms_vector_after),
            "{} vs {}",
            v.rms_after,
            fitted.rms.rms_vector_after
        );
        for i in 0..3 {
            assert!(close(
                v.components_before[i],
                fitted.rms.rms_components_before[i]
            ));
            assert!(close(
                v.components_after[i],
                fitted.rms.rms_components_after[i]
            ));
        }
        // The simulated coil's 1 nT noise per axis, and the misalignment.
        assert!(
            v.components_after.iter().all(|c| (0.9..1.1).contains(c)),
            "{v:?}"
        );
        let h = &report.html;
        assert!(h.contains("<h2>Vector reference (columns bx, by, bz)</h2>"));
        assert!(
            h.contains(&format!("<td>{:.4} nT</td>", v.rms_after)),
            "{h}"
        );
        for (i, a) in fitted.alignment.angles_deg.iter().enumerate() {
            assert!(h.contains(&format!("<td>{a:.5}</td>")), "angle {i} {a}");
            let truth = CoilOptions::default().reference_misalignment_deg[i];
            assert!((a - truth).abs() < 0.005, "angle {i}: {a} vs {truth}");
        }
        let scalar = build(&file, &ReportInput::new(&run.samples(), "coil")).unwrap();
        assert!(scalar.vector.is_none() && !scalar.html.contains("Vector reference"));
    }

    /// The parameter table lists Params::entries in its order, the angles
    /// by their Greek letters.
    #[test]
    fn parameter_table_follows_the_one_layout() {
        let run = record(
            &Bench::mag3300(),
            &RecordOptions::new(Strategy::PAPER_RANDOM),
            2,
        )
        .unwrap();
        let options = CalibrateOptions::new(ModelChoice::Fixed("poly2,1,3".parse().unwrap()));
        let file = CalibrationFile::from_calibration(
            &calibrate(&run.samples(), &options).unwrap(),
            "nT",
            None,
        );
        let html = build(&file, &ReportInput::new(&run.samples(), "r"))
            .unwrap()
            .html;
        let table = html
            .split("<h2>Parameters")
            .nth(1)
            .unwrap()
            .split("</table>")
            .next()
            .unwrap();
        let names: Vec<&str> = table
            .lines()
            .filter_map(|l| l.strip_prefix("<tr><td class=\"l\">"))
            .map(|l| l.split('<').next().unwrap())
            .collect();
        let want: Vec<String> = file
            .params
            .entries()
            .iter()
            .map(|e| match e.kind {
                ParamKind::Angle(i) => ["α", "β", "γ"][i].to_string(),
                k => k.name(),
            })
            .collect();
        assert_eq!(names, want);
        assert_eq!(names.len(), 3 + 2 + 4 + 3 + 3);
    }

    #[test]
    fn escape_covers_markup() {
        assert_eq!(
            escape("<a href='x'>&\""),
            "&lt;a href=&#39;x&#39;&gt;&amp;&quot;"
        );
    }
}
