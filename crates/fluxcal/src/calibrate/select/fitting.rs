//! One candidate's fit as model choice runs it (robust if asked, on a
//! fold's view for cross-validation), and the one-standard-error rule.

use crate::calibrate::coverage::Coverage;
use crate::calibrate::crossval::FOLD_VIEW_ABOVE;
use crate::calibrate::crossval::{cross_validate, static_score, CvOptions, Fold};
use crate::calibrate::fit::options::{FitOptions, FitReport};
use crate::calibrate::fit::scalar::{fit_weighted, refine};
use crate::calibrate::robust::fit_robust;
use crate::calibrate::robust::masked::fit_masked;
use crate::calibrate::robust::options::RobustOptions;
use crate::calibrate::robust::scale::Fitter;
use crate::calibrate::select::options::{Calibration, Candidate, Job};
use crate::calibrate::uncertainty::method::SeMethod;
use crate::error::{Error, Result};
use crate::model::ModelSpec;

/// Whether [`crate::calibrate::uncertainty::attach_static`] or
/// [`crate::calibrate::uncertainty::attach_drift`] with `method` reads the fit's per-sample
/// weights: only for dependent-residual errors (the jackknife, HAC, or
/// `Auto` on a time series) and for the residual correlation printed
/// beside iid errors asked for by name. `Auto` on independent samples
/// takes the fit's own iid errors, which the fit computed with its
/// weights: the full-precision weights (8 bytes a sample) are then not
/// built at all (a test checks the errors are the same either way).
pub(crate) fn se_reads_weights(method: SeMethod, time_series: bool) -> bool {
    method != SeMethod::Auto || time_series
}

/// The fit options of `spec` within `options`.
pub(crate) fn fit_options(spec: ModelSpec, options: &Job<'_>) -> FitOptions {
    FitOptions {
        lm: options.lm,
        warm_start: options.warm_start,
        ..FitOptions::new(spec)
    }
}

/// One fit of `spec` with its coverage and CV (`plain`: the plain fit,
/// when the caller has already made it).
pub(crate) fn fit_one(
    m: &[[f64; 3]],
    f: &[f64],
    spec: ModelSpec,
    coverage: Coverage,
    options: &Job<'_>,
    cv: Option<&CvOptions>,
    plain: Option<Result<FitReport>>,
) -> Result<Calibration> {
    let fo = fit_options(spec, options);
    let lines = options.lines;
    let time_series = crate::calibrate::uncertainty::method::is_time_series(m, false);
    let (report, robust, kept, weights, se_weights) = match (&options.robust, plain) {
        (_, Some(report)) => (report?, None, None, None, None),
        (Some(r), None) => {
            let mut rf = fit_robust(m, f, lines, &fo, r)?;
            let se_weights =
                se_reads_weights(options.se, time_series).then(|| rf.take_exact_weights(m, f));
            (
                rf.report,
                Some(rf.summary),
                Some(rf.kept),
                rf.weights,
                se_weights,
            )
        }
        // No per-sample vectors for a plain fit: at 10^6 samples they
        // are 9 MB of fresh pages, faulted in one by one.
        // `se` lets the fit form the HAC sums in its last passes.
        (None, None) => {
            let fo = FitOptions {
                se: Some(options.se),
                ..fo.clone()
            };
            (fit_weighted(m, f, None, &fo)?, None, None, None, None)
        }
    };
    if report.directions.collapsed() && !options.force {
        return Err(collapse_error(spec, m.len(), report.directions));
    }
    let mut report = report;
    // A drift fit (calibrate_drift's) gets its errors from attach_drift.
    if report.drift.is_none() {
        crate::calibrate::uncertainty::attach_static(
            &mut report,
            (m, f, se_weights.as_deref()),
            options.se,
            time_series,
        );
    }
    drop(se_weights);
    // Each fold's training set must hold the model's parameters and the 9
    // samples of the linear start; a fold that fails leaves the fit itself
    // standing, with the reason in `cv_note`.
    let (cv, cv_note) = match cv {
        Some(cvo) => {
            let smallest = m.len() - m.len().div_ceil(cvo.folds.max(1));
            let need = spec.n_params().max(9);
            if cvo.folds >= 2 && m.len() >= cvo.folds && smallest < need {
                (
                    None,
                    Some(format!(
                        "cross-validation skipped: {}-fold training sets of {smallest} samples cannot fit the {} parameters (and 9-sample linear start) of model '{spec}'",
                        cvo.folds,
                        spec.n_params()
                    )),
                )
            } else {
                let fitter = Fitter {
                    m,
                    f,
                    options: &fo,
                    covariates: &[],
                    force: options.force,
                };
                // Small data: each fold fitted from scratch on a copy of its
                // training rows (at most a megabyte), as a fit of them alone
                // would be. Large data: the table itself with weight 0 on
                // the held-out rows, refined from the full fit (the
                // all-sample stage of a warm start, from a closer point).
                let views = options.warm_start && m.len() > FOLD_VIEW_ABOVE;
                let fold_fit = |fold: &Fold<'_>| {
                    let (report, n) = if views {
                        let r = fold_view_fit(&fitter, &report, fold, options.robust.as_ref())?;
                        let n = r.n;
                        (r, n)
                    } else {
                        let (tm, tf) = fold.training_copy(m, f);
                        let r = match &options.robust {
                            Some(r) => fit_robust(&tm, &tf, None, &fo, r)?.report,
                            None => fit_weighted(&tm, &tf, None, &fo)?,
                        };
                        (r, tm.len())
                    };
                    // A fold whose fit collapses would score a meaningless, tiny RMS.
                    if report.directions.collapsed() && !options.force {
                        return Err(collapse_error(spec, n, report.directions));
                    }
                    Ok(report.params)
                };
                match cross_validate(m, cvo, kept.as_deref(), fold_fit, static_score(m, f)) {
                    Ok(cv) => (Some(cv), None),
                    Err(e @ Error::Fold { .. }) => {
                        (None, Some(format!("cross-validation failed: {e}")))
                    }
                    Err(e) => return Err(e),
                }
            }
        }
        None => (None, None),
    };
    Ok(Calibration {
        report,
        coverage,
        cv,
        cv_note,
        kept,
        robust,
        weights,
        selection: None,
        extrapolation: None,
        vector: None,
    })
}

/// The fit of a cross-validation fold as a view of the table: the full
/// fit `full` refined under weight 1 on the training rows and 0 on the
/// held-out ones (for a fit with covariates the static part first, then
/// the drift stage from it), then, when robust, reweighted and rejected
/// over the training rows only.
pub(crate) fn fold_view_fit(
    fitter: &Fitter<'_>,
    full: &FitReport,
    fold: &Fold<'_>,
    robust: Option<&RobustOptions>,
) -> Result<FitReport> {
    let start = if fitter.covariates.is_empty() {
        // The training rows as a mask (a byte a row, not an f64 weight).
        let mask = fold.training_mask();
        let weighing = crate::calibrate::problem::scalar::Weighing {
            mask: Some(&mask),
            huber: f64::INFINITY,
            newton: false,
        };
        crate::calibrate::fit::scalar::refine_weighed(
            (fitter.m, fitter.f),
            full,
            fitter.options,
            weighing,
        )?
    } else {
        let w = fold.training_weights();
        let data = (fitter.m, fitter.f, Some(&w[..]));
        {
            // Back to the static model at the full fit's static optimum.
            let base = if full.drift.is_some() {
                static_of(full)
            } else {
                full.clone()
            };
            let stat = refine(data, &base, fitter.options)?;
            crate::calibrate::fit::drift::fit_drift(
                data,
                fitter.covariates,
                stat,
                fitter.options,
                fitter.force,
            )?
        }
    };
    match robust {
        None => Ok(start),
        Some(r) => {
            let mask = fold.training_mask();
            Ok(fit_masked(fitter, start, Some(&mask), None, r, false)?.report)
        }
    }
}

/// The static fit inside a fit with covariates: its static parameters
/// (the first of `internal`) without the drift terms.
pub(crate) fn static_of(fit: &FitReport) -> FitReport {
    let ns = fit.model.n_params();
    let model = crate::model::BasisModel {
        spec: fit.model,
        basis: fit.basis,
    };
    let internal = fit.internal[..ns].to_vec();
    FitReport {
        params: model.to_params(&internal),
        internal,
        param_names: fit.model.param_names(),
        std_errors: None,
        covariance: None,
        drift: None,
        jtj: None,
        scores: None,
        ..fit.clone()
    }
}

/// The refusal of a fit that maps every reading onto nearly one direction.
pub(crate) fn collapse_error(
    spec: ModelSpec,
    n: usize,
    d: crate::calibrate::fit::options::DirectionSpread,
) -> Error {
    Error::Collapsed {
        model: spec.to_string(),
        samples: n,
        raw: d.raw,
        calibrated: d.calibrated,
        polynomial: spec.is_polynomial(),
    }
}

/// `auto`'s choice among the candidates whose rows `ran` lists (those
/// cross-validated): the row of the one chosen by [`one_se_rule`] and the
/// row of the lowest CV RMS. When none ran, the first refusal (poor
/// coverage, undetermined drift), else every candidate's reason.
pub(crate) fn pick_candidate(
    rows: &[Candidate],
    ran: &[usize],
    first_refusal: Option<Error>,
) -> Result<(usize, usize)> {
    let table: Vec<(usize, f64, f64)> = ran
        .iter()
        .map(|&i| {
            (
                rows[i].n_params,
                rows[i].cv_rms.unwrap_or(f64::INFINITY),
                rows[i].cv_std_error.unwrap_or(0.0),
            )
        })
        .collect();
    let Some(pick) = one_se_rule(&table) else {
        return Err(first_refusal.unwrap_or_else(|| {
            Error::Numerical(format!(
                "no candidate model could be fitted: {}",
                rows.iter()
                    .filter_map(|r| r.skipped.as_ref().map(|s| format!("{}: {s}", r.model)))
                    .collect::<Vec<_>>()
                    .join("; ")
            ))
        }));
    };
    let best = (0..table.len())
        .min_by(|&a, &b| table[a].1.total_cmp(&table[b].1))
        .expect("pick exists, so some candidate ran");
    Ok((ran[pick], ran[best]))
}

/// Index of the chosen candidate by the one-standard-error rule, from
/// `(n_params, cv_rms, cv_se)` of the candidates that ran; `None` if none did.
pub fn one_se_rule(rows: &[(usize, f64, f64)]) -> Option<usize> {
    let best = (0..rows.len())
        .filter(|&i| rows[i].1.is_finite())
        .min_by(|&a, &b| rows[a].1.total_cmp(&rows[b].1))?;
    let limit = rows[best].1 + rows[best].2;
    (0..rows.len())
        .filter(|&i| rows[i].1 <= limit)
        .min_by_key(|&i| rows[i].0)
}
