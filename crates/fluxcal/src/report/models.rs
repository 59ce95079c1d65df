//! The report's comparison of models: linear and poly3 refitted on the
//! drawn samples (with the calibration's drift terms) beside its own model.

use super::{Plot, ReportInput};
use crate::calibrate::fit::{CovariateInput, FitOptions};
use crate::error::Result;
use crate::format::CalibrationFile;
use crate::model::covariate::{params_at, Covariate, CovariateSpec, Outside};
use crate::report::plot::models_svg;
use crate::samples::SampleView;

/// The thinned series of a report's figures.
pub(crate) struct Drawn<'a> {
    /// Positions of the drawn samples.
    pub(crate) shown: &'a [usize],
    /// Positions in `shown` of the samples the fit rejected.
    pub(crate) rejected_shown: &'a [usize],
    /// `|B| − F` of the calibration (with its drifts) at each drawn sample.
    pub(crate) after: &'a [f64],
    /// Which samples the figures cover, for the titles.
    pub(crate) covers: &'a str,
    pub(crate) x_label: &'a str,
}

/// Linear and poly3 refitted on the drawn (not rejected) samples beside the
/// calibration's own model, on one y scale: with the calibration's drift
/// terms (the same covariates, orders and groups) when it has covariates,
/// scalar fits to `|B_ref|` when the samples have a vector reference.
/// `None` when they could not be fitted (too few samples, poor coverage,
/// a drift the drawn samples cannot determine).
pub(crate) fn models_plot(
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::covariate::{CovariateKind, DriftTerms};
    use crate::model::metrics;
    use crate::report::build;
    use crate::sim::simulate::{record, Bench, RecordOptions, Strategy};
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
}
