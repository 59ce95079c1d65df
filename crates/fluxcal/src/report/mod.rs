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

mod html;
mod models;
mod names;
pub mod plot;

pub use html::{escape, grouped, scientific_html};
pub use names::MAX_FILE_NAME_BYTES;

use crate::calibrate::coverage::{self, Coverage};
use crate::calibrate::select::covariate_column;
use crate::error::Result;
use crate::format::CalibrationFile;
use crate::model::corrector::Corrector;
use crate::model::covariate::{rms_after_drift, Covariate, Outside, OutsideCounts};
use crate::model::metrics;
use crate::model::norm;
use crate::report::plot::{
    cell_counts, plot_against_covariate, plot_directions_counted, plot_histogram_noted,
    plot_residual_vs_axis_units, scalar_error_svg, CovariateRow, ScalarErrors, MAX_POINTS,
};
use crate::samples::SampleView;
use html::{html_page, Figures};
use models::{models_plot, Drawn};

/// One plot: a file name and its SVG text.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// File name, e.g. `error_per_sample.svg`: at most
    /// [`MAX_FILE_NAME_BYTES`], of ASCII letters, digits, `-`, `_` and the
    /// extension, and unique within the report ignoring case (a name made
    /// from a column name that another plot's already has is numbered,
    /// `error_vs_a_b-2.svg`).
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
    let corrector = Corrector::new(&cal.params, covs, inp.outside, None);
    // |B| - F of sample k: with the drifts at its covariate values.
    let after_at = |k: usize| -> f64 {
        if covs.is_empty() {
            ap.magnitude(m[k]) - f[k]
        } else {
            corrector.magnitude_at(&cov_values, k, m[k]) - f[k]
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
            // Bounded and sanitised here, unique below.
            file: format!(
                "error_vs_{}.svg",
                names::stem(&c.column, MAX_FILE_NAME_BYTES - "error_vs_.svg".len())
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
        let turned = Corrector::new(&cal.params, covs, inp.outside, rotation);
        let (rms_after, components_after) =
            metrics::vector_rms(m, b, |k, x| turned.apply_at(&cov_values, k, x));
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
    // No two plots share a file (columns `a/b` and `a_b`, or names that
    // differ in case only), decided before the caller writes any.
    let files = names::unique(plots.iter().map(|p| p.file.clone()).collect());
    for (p, file) in plots.iter_mut().zip(files) {
        p.file = file;
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    use crate::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
    use crate::model::ParamKind;
    use crate::samples::VectorReference;
    use crate::sim::simulate::{
        mag3300_params, record, record_coil, Bench, CoilOptions, RecordOptions, Strategy,
    };
    use crate::{calibrate, CalibrateOptions, CvPolicy, ModelChoice, ModelSpec};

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

    /// Issue 30, class 4: two covariate columns whose names sanitise alike
    /// (`a/b` and `a_b`), differ in case only, or are 300 characters long
    /// get distinct, bounded plot files; the page's figure ids follow.
    #[test]
    fn covariate_plots_never_share_a_file() {
        let ramp = RecordOptions {
            strategy: Strategy::Random { n: 1500 },
            ambient_ramp_c: Some([20.0, 40.0]),
        };
        let run = record(&Bench::mag3300(), &ramp, 4).unwrap();
        let options = CalibrateOptions {
            cv: CvPolicy::Off,
            covariates: vec![CovariateSpec {
                kind: CovariateKind::Temperature,
                order: 1,
                terms: DriftTerms::default(),
            }],
            ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR))
        };
        let fitted = CalibrationFile::from_calibration(
            &calibrate(&run.samples(), &options).unwrap(),
            "nT",
            None,
        );
        let long = "é".repeat(150);
        for (a, b) in [
            ("a/b", "a_b"),
            ("T", "t"),
            (long.as_str(), &format!("{long}y")[..]),
        ] {
            let mut file = fitted.clone();
            let covs = file.covariates.as_mut().unwrap();
            covs[0].column = a.into();
            let mut time = covs[0].clone();
            time.kind = CovariateKind::Time;
            time.column = b.into();
            covs.push(time);
            let mut samples = run.samples();
            samples.time = samples.temperature.clone();
            let report = build(&file, &ReportInput::new(&samples, "r")).unwrap();
            let files: Vec<&str> = report.plots.iter().map(|p| p.file.as_str()).collect();
            let against: Vec<&&str> = files
                .iter()
                .filter(|f| f.starts_with("error_vs_"))
                .collect();
            assert_eq!(against.len(), 2, "{files:?}");
            let folded: std::collections::HashSet<String> =
                files.iter().map(|f| f.to_ascii_lowercase()).collect();
            assert_eq!(folded.len(), files.len(), "{files:?}");
            for f in &files {
                assert!(f.len() <= MAX_FILE_NAME_BYTES, "{f}");
                assert!(
                    f.chars()
                        .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
                    "{f}"
                );
                let id = format!("<figure id=\"{}\">", f.trim_end_matches(".svg"));
                assert_eq!(report.html.matches(&id).count(), 1, "{id}");
            }
        }
    }
}
