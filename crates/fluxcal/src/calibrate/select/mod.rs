//! Model choice and the checked calibration that `fluxcal fit` runs.
//!
//! [`calibrate`] is the one entry point a program needs: it checks the
//! orientation coverage ([`crate::calibrate::coverage`]) and refuses data that cannot
//! determine the model, fits (robustly if asked, [`crate::calibrate::robust`]),
//! cross-validates ([`crate::calibrate::crossval`]) and, for `--model auto`, chooses
//! the model.
//!
//! **The choice rule** (`auto`): every candidate of [`CANDIDATES`] (offset,
//! diag, linear, poly1, poly2, poly3: 4 to 18 parameters) is fitted and
//! cross-validated on the same folds. Let `b` be the candidate with the
//! lowest CV RMS and `SE_b` the standard error of its CV RMS (spread of the
//! fold RMS values over `√k`). The chosen model is the one with the fewest
//! parameters whose CV RMS is at most `CV_b + SE_b` — the one-standard-error
//! rule (Hastie, Tibshirani & Friedman, *The Elements of Statistical
//! Learning*, §7.10): an extra parameter must lower the out-of-sample error
//! by more than the noise in its estimate. Candidates whose parameters the
//! data cannot determine (coverage [`Level::Poor`]) are skipped with the
//! reason.

pub(crate) mod fitting;
pub(crate) mod options;
#[cfg(test)]
mod tests;

use crate::calibrate::coverage::Level;
use crate::calibrate::crossval::{cross_validate, CvOptions, Fold};
// The report's figures read the covariate columns as the fit does.
#[cfg_attr(not(feature = "report"), allow(unused_imports))]
pub(crate) use crate::calibrate::fit::options::covariate_column;
use crate::calibrate::fit::options::{CovariateInput, FitOptions, FitReport};
use crate::calibrate::robust::masked::fit_robust_masked;
use crate::calibrate::robust::scale::Fitter;
use crate::calibrate::select::fitting::{
    collapse_error, fit_one, fit_options, fold_view_fit, pick_candidate,
};
use crate::calibrate::select::options::Job;
use crate::calibrate::uncertainty::method::SeMethod;
use crate::calibrate::vector::fit::fit_vector_se;
use crate::error::{Error, Result};
use crate::model::covariate::{CovariateKind, CovariateSpec};
use crate::model::ModelSpec;
use crate::samples::SampleView;
pub use fitting::one_se_rule;
pub use options::{
    CalibrateOptions, Calibration, Candidate, CvPolicy, ModelChoice, Selection, CANDIDATES,
    DEFAULT_CV_LIMIT,
};

/// Checks coverage, fits, cross-validates and (for `auto`) chooses the
/// model; see the module documentation. Refuses data whose coverage is
/// [`Level::Poor`] for the model (for `auto`: for every candidate) with
/// [`Error::PoorCoverage`] unless `force`.
///
/// The result also carries what the parameter covariance predicts away
/// from the data ([`crate::calibrate::extrapolation`]): a calibration
/// extrapolated to directions the data did not see gets a marginal
/// coverage finding.
///
/// ```
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{calibrate, CalibrateOptions, ModelChoice};
///
/// // 2000 readings of a simulated sensor in random orientations, 1 nT noise.
/// let data = synthesize_random(&mag3300_params(), 2000, 49_000.0, 1.0, &mut rng(5));
/// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Auto))?;
/// let chosen = cal.selection.as_ref().expect("auto records its choice");
/// assert_eq!(chosen.chosen, cal.report.model.to_string());
/// assert!(cal.cv.is_some() && cal.report.rms_after < 2.0, "{}", cal.report.rms_after);
/// assert!(cal.coverage.refusal().is_none());
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn calibrate<'a>(
    samples: impl Into<SampleView<'a>>,
    options: &CalibrateOptions,
) -> Result<Calibration> {
    let samples = samples.into();
    // A non-finite covariate value would make every drift NaN (and the
    // file that holds them unreadable), forced or not.
    for (kind, column) in [
        (CovariateKind::Temperature, samples.temperature),
        (CovariateKind::Time, samples.time),
    ] {
        if let Some(c) = column {
            crate::model::covariate::check_values(kind, &c.name, &c.values)?;
        }
    }
    let (m, f) = (samples.m, samples.f);
    let options = &Job::new(&samples, options)?;
    let mut cal = if options.reference.is_some() {
        calibrate_vector(m, f, options)?
    } else if options.covariates.is_empty() {
        calibrate_static(m, f, options)?
    } else {
        calibrate_drift(m, f, options)?
    };
    cal.extrapolation = crate::calibrate::extrapolation::assess(&cal.report, m, f);
    if let Some(x) = &cal.extrapolation {
        cal.coverage.recount_cells(x.cells_seen.len());
        crate::calibrate::extrapolation::annotate(&mut cal.coverage, x);
    }
    Ok(cal)
}

/// [`calibrate`] without covariates.
fn calibrate_static(m: &[[f64; 3]], f: &[f64], options: &Job<'_>) -> Result<Calibration> {
    // Bad numbers first: coverage figures of non-finite or out-of-range data
    // would only mislead. `auto` needs at least its smallest candidate's count.
    let smallest = match options.model {
        ModelChoice::Fixed(spec) => spec,
        ModelChoice::Auto => ModelSpec::OFFSET,
    };
    let sums = crate::calibrate::checks::scan_inputs(m, f, &smallest, None)?;
    let cv = options.cv.resolve(options.model, m.len());
    let spec = match options.model {
        ModelChoice::Fixed(spec) => spec,
        ModelChoice::Auto => return calibrate_auto(m, f, options, cv.as_ref()),
    };
    // A plain fit runs beside the coverage measures, which are serial (and
    // so is the fit's warm start on 10 000 samples): the refusal, if any,
    // still comes first, and the fit reuses the input check above.
    let (coverage, plain) = match options.robust {
        None => {
            // `se` lets the fit form the HAC sums in its last passes.
            let fo = FitOptions {
                se: Some(options.se),
                ..fit_options(spec, options)
            };
            let (c, r) = rayon::join(
                || crate::calibrate::coverage::assess(m, f, spec),
                || {
                    crate::calibrate::fit::scalar::fit_scanned(
                        (m, f, None),
                        &fo,
                        &sums,
                        &mut |_| {},
                    )
                },
            );
            (c, Some(r))
        }
        Some(_) => (crate::calibrate::coverage::assess(m, f, spec), None),
    };
    if !options.force {
        if let Some(e) = coverage.refusal() {
            return Err(e);
        }
    }
    fit_one(m, f, spec, coverage, options, cv.as_ref(), plain)
}

/// [`calibrate`] with a vector reference ([`crate::calibrate::vector`]):
/// the coverage of the scalar problem (field directions and magnitudes in
/// the sensor frame, against `f`) is checked as without it, then the
/// calibration, its alignment and the covariate terms are fitted to the
/// vector residual. Model choice, robust fitting and cross-validation are
/// not implemented for it yet: `auto` and robust options are refused, and
/// asked-for cross-validation leaves a note.
fn calibrate_vector(m: &[[f64; 3]], f: &[f64], options: &Job<'_>) -> Result<Calibration> {
    let reference = options.reference.as_ref().expect("called with a reference");
    let spec = match options.model {
        ModelChoice::Fixed(spec) => spec,
        ModelChoice::Auto => {
            return Err(Error::option(
                "model",
                "model choice (auto) is not implemented for a vector reference yet: name a model (offset, diag, linear, poly1, poly2, poly3)",
            ))
        }
    };
    if options.robust.is_some() {
        return Err(Error::option(
            "robust",
            "robust fitting (Huber weights, rejection) is not implemented for a vector reference yet",
        ));
    }
    if reference.values.len() != m.len() {
        return Err(Error::option(
            "reference",
            format!(
                "{} reference vectors for {} readings: one per sample",
                reference.values.len(),
                m.len()
            ),
        ));
    }
    for c in &options.covariates {
        c.spec.validate(&spec)?;
    }
    crate::calibrate::checks::scan_inputs(m, f, &spec, None)?;
    let coverage = crate::calibrate::coverage::assess(m, f, spec);
    if !options.force {
        if let Some(e) = coverage.refusal() {
            return Err(e);
        }
    }
    let has_time = options
        .covariates
        .iter()
        .any(|c| c.spec.kind == crate::model::covariate::CovariateKind::Time);
    let fitted = fit_vector_se(
        SampleView {
            reference: Some(reference),
            ..SampleView::new(m, f)
        },
        &options.covariates,
        &FitOptions {
            force: options.force,
            ..fit_options(spec, options)
        },
        Some((
            options.se,
            crate::calibrate::uncertainty::method::is_time_series(m, has_time),
        )),
    )?;
    let cv_note = options.cv.resolve(options.model, m.len()).map(|_| {
        "cross-validation of vector-reference fits is not implemented yet: evaluate the calibration on a held-out file with its `reference` vector".to_string()
    });
    Ok(Calibration {
        report: fitted.report,
        coverage,
        cv: None,
        cv_note,
        kept: None,
        robust: None,
        weights: None,
        selection: None,
        vector: Some(fitted.summary),
        extrapolation: None,
    })
}

/// [`calibrate`] with covariates: the static model is checked as without
/// them, then the static model and its drift terms are fitted by
/// [`crate::calibrate::fit::covariates::fit_covariates`] (the static fit, then the
/// drift stage; warm-started together above
/// `crate::calibrate::fit::options::WARM_START_ABOVE` samples), which refuses
/// covariates that cannot determine them unless `force`.
///
/// Robust fitting reweights (and rejects) with the drift applied: each
/// reweighting refines the joint optimum of static and drift terms over
/// the whole table ([`crate::calibrate::robust`]). Cross-validation fits
/// each fold as a view of the table (weight 0 on its held-out rows): the
/// static model refined from the full fit, then the drift stage from it,
/// robustly when asked; it scores the held-out rows with the drift
/// applied at their covariate values.
fn calibrate_drift(m: &[[f64; 3]], f: &[f64], options: &Job<'_>) -> Result<Calibration> {
    let spec = match options.model {
        ModelChoice::Fixed(spec) => spec,
        ModelChoice::Auto => return calibrate_auto_drift(m, f, options),
    };
    for c in &options.covariates {
        c.spec.validate(&spec)?;
    }
    let static_options = Job {
        covariates: Vec::new(),
        cv: CvPolicy::Off,
        se: SeMethod::Iid,
        robust: None,
        ..options.clone()
    };
    // The static model's checks and coverage refusal as without
    // covariates; the fit itself is `fit_covariates` (static and drift
    // stages, warm-started together on large inputs).
    let sums = crate::calibrate::checks::scan_inputs(m, f, &spec, None)?;
    let coverage = crate::calibrate::coverage::assess(m, f, spec);
    if !options.force {
        if let Some(e) = coverage.refusal() {
            return Err(e);
        }
    }
    let inputs = options.covariates.clone();
    let fo = fit_options(spec, options);
    // Unweighted, the drift stage forms the standard errors' sums itself.
    let first = FitOptions {
        se: options.robust.is_none().then_some(options.se),
        ..fit_options(spec, options)
    };
    let report = crate::calibrate::fit::covariates::fit_covariates_scanned(
        (m, f, None),
        &inputs,
        &first,
        &sums,
        options.force,
    );
    let mut cal = fit_one(m, f, spec, coverage, &static_options, None, Some(report))?;
    let fitter = Fitter {
        m,
        f,
        options: &fo,
        covariates: &inputs,
        force: options.force,
    };
    // The robust fit's weights at full precision, for the standard errors.
    let mut se_weights: Option<Vec<f64>> = None;
    if let Some(r) = &options.robust {
        let mut rf = fit_robust_masked(&fitter, cal.report, None, options.lines, r)?;
        se_weights = Some(rf.take_exact_weights(m, f));
        cal.report = rf.report;
        cal.kept = Some(rf.kept);
        cal.robust = Some(rf.summary);
        cal.weights = rf.weights;
    }
    let columns: Vec<(CovariateSpec, &[f64])> = options
        .covariates
        .iter()
        .map(|c| (c.spec, c.values))
        .collect();
    let has_time = options
        .covariates
        .iter()
        .any(|c| c.spec.kind == crate::model::covariate::CovariateKind::Time);
    crate::calibrate::uncertainty::attach_drift(
        &mut cal.report,
        (m, f, se_weights.as_deref()),
        &columns,
        options.se,
        crate::calibrate::uncertainty::method::is_time_series(m, has_time),
    );
    let Some(cvo) = options.cv.resolve(options.model, m.len()) else {
        return Ok(cal);
    };
    let smallest = m.len() - m.len().div_ceil(cvo.folds.max(1));
    let need = cal.report.param_names.len().max(9);
    if cvo.folds >= 2 && m.len() >= cvo.folds && smallest < need {
        cal.cv_note = Some(format!(
            "cross-validation skipped: {}-fold training sets of {smallest} samples cannot fit the {} parameters (and 9-sample linear start) of model '{spec}' with its drift terms",
            cvo.folds,
            cal.report.param_names.len()
        ));
        return Ok(cal);
    }
    let full = &cal.report;
    let fold_fit = |fold: &Fold<'_>| {
        let report = fold_view_fit(&fitter, full, fold, options.robust.as_ref())?;
        if report.directions.collapsed() && !options.force {
            return Err(collapse_error(spec, report.n, report.directions));
        }
        Ok(report)
    };
    let score = |report: &FitReport,
                 k: &mut dyn FnMut(crate::calibrate::crossval::ResidualFn<'_>)| {
        fitter.with_residuals(report, |res| k(res))
    };
    match cross_validate(m, &cvo, cal.kept.as_deref(), fold_fit, score) {
        Ok(cv) => cal.cv = Some(cv),
        Err(e @ Error::Fold { .. }) => cal.cv_note = Some(format!("cross-validation failed: {e}")),
        Err(e) => return Err(e),
    }
    Ok(cal)
}

fn calibrate_auto(
    m: &[[f64; 3]],
    f: &[f64],
    options: &Job<'_>,
    cv: Option<&CvOptions>,
) -> Result<Calibration> {
    if cv.is_none() {
        return Err(Error::option(
            "folds",
            "model choice (auto) compares cross-validated RMS and needs at least 2 folds",
        ));
    }
    let mut rows = Vec::new();
    let mut fits: Vec<Option<Calibration>> = Vec::new();
    let mut first_refusal = None;
    for name in CANDIDATES {
        let spec: ModelSpec = name.parse()?;
        let cov = crate::calibrate::coverage::assess(m, f, spec);
        let refused = (cov.level == Level::Poor && !options.force).then(|| cov.refusal());
        let refused = refused.flatten();
        let mut row = Candidate {
            model: name.into(),
            n_params: spec.n_params(),
            rms: None,
            cv_rms: None,
            cv_std_error: None,
            skipped: None,
        };
        if let Some(e) = refused {
            row.skipped = Some(e.to_string());
            first_refusal.get_or_insert(e);
            rows.push(row);
            fits.push(None);
            continue;
        }
        match fit_one(m, f, spec, cov, options, cv, None) {
            Ok(c) if c.cv.is_none() => {
                row.rms = Some(c.report.rms_after);
                row.skipped = c.cv_note.clone();
                rows.push(row);
                fits.push(None);
            }
            Ok(c) => {
                row.rms = Some(c.report.rms_after);
                row.cv_rms = c.cv_rms();
                row.cv_std_error = c.cv.as_ref().map(|x| x.std_error());
                rows.push(row);
                fits.push(Some(c));
            }
            Err(e) => {
                row.skipped = Some(e.to_string());
                rows.push(row);
                fits.push(None);
            }
        }
    }
    let ran: Vec<usize> = (0..rows.len()).filter(|&i| fits[i].is_some()).collect();
    let (chosen, best) = pick_candidate(&rows, &ran, first_refusal)?;
    let selection = Selection {
        chosen: rows[chosen].model.clone(),
        best_cv: rows[best].model.clone(),
        rule: "fewest parameters with CV RMS within one standard error of the lowest".into(),
        candidates: rows,
    };
    let mut cal = fits[chosen].take().expect("chosen candidate ran");
    cal.selection = Some(selection);
    Ok(cal)
}

/// The name of an `auto` candidate with covariate order `order` (0: the
/// static model): `linear+T1` for linear with first-order temperature
/// drifts, `linear+T2+t1` when the time drift's own order caps it at 1.
fn drift_candidate_name(model: &str, covariates: &[CovariateInput<'_>], order: usize) -> String {
    let mut name = model.to_string();
    if order > 0 {
        for c in covariates {
            name.push_str(&format!(
                "+{}{}",
                c.spec.kind.symbol(),
                order.min(c.spec.order)
            ));
        }
    }
    name
}

/// `auto` with covariates: every static candidate of [`CANDIDATES`] at
/// every covariate order from 0 (static) to the order asked for (each
/// covariate capped at its own order), cross-validated on the same folds,
/// and the fewest parameters within one standard error of the lowest CV
/// RMS chosen ([`one_se_rule`]), as without covariates. Candidates whose
/// coverage is poor or whose drifts the covariates cannot determine are
/// skipped with the reason. The candidates carry independent-noise
/// standard errors; the chosen one is fitted again with the method asked
/// for.
fn calibrate_auto_drift(m: &[[f64; 3]], f: &[f64], options: &Job<'_>) -> Result<Calibration> {
    let Some(cvo) = options.cv.resolve(ModelChoice::Auto, m.len()) else {
        return Err(Error::option(
            "folds",
            "model choice (auto) compares cross-validated RMS and needs at least 2 folds",
        ));
    };
    crate::calibrate::checks::scan_inputs(m, f, &ModelSpec::OFFSET, None)?;
    let max_order = options
        .covariates
        .iter()
        .map(|c| c.spec.order)
        .max()
        .unwrap_or(0);
    let mut rows = Vec::new();
    let mut tried: Vec<Option<Job<'_>>> = Vec::new();
    let mut first_refusal = None;
    for order in 0..=max_order {
        for name in CANDIDATES {
            let spec: ModelSpec = name.parse()?;
            let covariates: Vec<CovariateInput<'_>> = if order == 0 {
                Vec::new()
            } else {
                options
                    .covariates
                    .iter()
                    .map(|c| CovariateInput {
                        spec: CovariateSpec {
                            order: order.min(c.spec.order),
                            ..c.spec
                        },
                        ..*c
                    })
                    .collect()
            };
            let candidate = Job {
                model: ModelChoice::Fixed(spec),
                cv: CvPolicy::Folds(cvo),
                se: SeMethod::Iid,
                covariates,
                ..options.clone()
            };
            let mut row = Candidate {
                model: drift_candidate_name(name, &options.covariates, order),
                n_params: spec.n_params(),
                rms: None,
                cv_rms: None,
                cv_std_error: None,
                skipped: None,
            };
            let result = if order > 0
                && candidate
                    .covariates
                    .iter()
                    .any(|c| c.spec.validate(&spec).is_err())
            {
                Err(Error::option(
                    "terms",
                    "the drifting groups do not exist in this model",
                ))
            } else if order == 0 {
                calibrate_static(m, f, &candidate)
            } else {
                calibrate_drift(m, f, &candidate)
            };
            match result {
                Ok(c) => {
                    row.n_params = c.report.param_names.len();
                    row.rms = Some(c.report.rms_after);
                    row.cv_rms = c.cv_rms();
                    row.cv_std_error = c.cv.as_ref().map(|x| x.std_error());
                    if c.cv.is_none() {
                        row.skipped = c.cv_note.clone();
                    }
                    let ran = c.cv.is_some();
                    rows.push(row);
                    tried.push(ran.then_some(candidate));
                }
                Err(e) => {
                    row.skipped = Some(e.to_string());
                    if matches!(
                        e,
                        Error::PoorCoverage { .. } | Error::UndeterminedDrift { .. }
                    ) {
                        first_refusal.get_or_insert(e);
                    }
                    rows.push(row);
                    tried.push(None);
                }
            }
        }
    }
    let ran: Vec<usize> = (0..rows.len()).filter(|&i| tried[i].is_some()).collect();
    let (chosen, best) = pick_candidate(&rows, &ran, first_refusal)?;
    let refit = Job {
        se: options.se,
        ..tried[chosen].take().expect("chosen candidate ran")
    };
    let mut cal = if refit.covariates.is_empty() {
        calibrate_static(m, f, &refit)?
    } else {
        calibrate_drift(m, f, &refit)?
    };
    // Candidates are ordered by covariate order, then parameters; the
    // table reads best in order of increasing parameter count.
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by_key(|&i| rows[i].n_params);
    let chosen_name = rows[chosen].model.clone();
    let best_name = rows[best].model.clone();
    let candidates = order.into_iter().map(|i| rows[i].clone()).collect();
    cal.selection = Some(Selection {
        chosen: chosen_name,
        best_cv: best_name,
        rule: "fewest parameters with CV RMS within one standard error of the lowest".into(),
        candidates,
    });
    Ok(cal)
}
