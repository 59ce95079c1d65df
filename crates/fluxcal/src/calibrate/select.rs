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

use crate::calibrate::coverage::{self, Coverage, Level};
use crate::calibrate::crossval::{
    cross_validate, static_score, CrossValidation, CvOptions, Fold, Split, DEFAULT_FOLDS,
    FOLD_VIEW_ABOVE,
};
use crate::calibrate::extrapolation::{self, Extrapolation};
use crate::calibrate::fit::{
    fit_weighted, refine, CovariateInput, FitOptions, FitReport, LmOptions,
};
use crate::calibrate::robust::{
    fit_masked, fit_robust, fit_robust_masked, Fitter, RobustOptions, RobustSummary,
};
use crate::calibrate::uncertainty::{self, SeMethod};
use crate::calibrate::vector::{fit_vector_se, VectorReference, VectorSummary};
use crate::error::{Error, Result};
use crate::model::covariate::{CovariateKind, CovariateSpec};
use crate::model::ModelSpec;
use crate::samples::{Column, SampleView};
use serde::{Deserialize, Serialize};

/// The candidates of `--model auto`, in order of increasing parameter count.
pub const CANDIDATES: [&str; 6] = ["offset", "diag", "linear", "poly1", "poly2", "poly3"];

/// Which model to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelChoice {
    /// This model.
    Fixed(ModelSpec),
    /// Choose among [`CANDIDATES`] by cross-validated RMS.
    Auto,
}

impl std::str::FromStr for ModelChoice {
    type Err = Error;
    /// `auto` or any model name [`ModelSpec`] parses.
    fn from_str(s: &str) -> Result<Self> {
        if s == "auto" {
            Ok(ModelChoice::Auto)
        } else {
            s.parse().map(ModelChoice::Fixed)
        }
    }
}

/// Up to this many samples [`calibrate`] cross-validates by default: each
/// fold is a full fit, so above it CV costs more than the fit it checks.
pub const DEFAULT_CV_LIMIT: usize = 100_000;

/// Whether and how [`calibrate`] cross-validates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CvPolicy {
    /// [`DEFAULT_FOLDS`] folds where every training fold can determine the
    /// model (more samples than parameters) and there are at most
    /// [`DEFAULT_CV_LIMIT`] samples; always for `auto`, which needs CV.
    Default {
        /// Seed of the shuffled split.
        seed: u64,
        /// How the samples are split into folds.
        split: Split,
    },
    /// Exactly these folds.
    Folds(CvOptions),
    /// No cross-validation.
    Off,
}

impl Default for CvPolicy {
    fn default() -> Self {
        let d = CvOptions::default();
        CvPolicy::Default {
            seed: d.seed,
            split: d.split,
        }
    }
}

impl CvPolicy {
    /// The folds this policy gives `model` on `n` samples (`None`: no CV).
    pub fn resolve(&self, model: ModelChoice, n: usize) -> Option<CvOptions> {
        match *self {
            CvPolicy::Off => None,
            CvPolicy::Folds(cv) => (cv.folds > 0).then_some(cv),
            CvPolicy::Default { seed, split } => {
                let folds = DEFAULT_FOLDS;
                let wanted = match model {
                    ModelChoice::Auto => true,
                    ModelChoice::Fixed(spec) => {
                        n * (folds - 1) / folds > spec.n_params() && n <= DEFAULT_CV_LIMIT
                    }
                };
                wanted.then_some(CvOptions { folds, seed, split })
            }
        }
    }
}

/// Options of [`calibrate`]: what to fit and how; the data (readings,
/// reference, file lines, covariate columns, a vector reference) are in the
/// [`Samples`](crate::Samples).
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// The model, or `auto`.
    pub model: ModelChoice,
    /// Levenberg–Marquardt options.
    pub lm: LmOptions,
    /// Warm start of large fits on a subsample ([`FitOptions::warm_start`]).
    pub warm_start: bool,
    /// Cross-validation (`auto` requires it).
    pub cv: CvPolicy,
    /// Robust fitting (`None`: plain least squares).
    pub robust: Option<RobustOptions>,
    /// Fit even when the coverage check refuses the data.
    pub force: bool,
    /// Covariates whose drifts are fitted after the static model
    /// ([`crate::fit()`]), each with its column in the
    /// samples ([`Samples::temperature`](crate::Samples::temperature), [`Samples::time`](crate::Samples::time)); empty for a
    /// static fit.
    pub covariates: Vec<CovariateSpec>,
    /// Which standard errors the report carries
    /// ([`crate::calibrate::uncertainty`]): by default the block jackknife
    /// for a time series and the iid formula otherwise.
    pub se: SeMethod,
}

/// [`CalibrateOptions`] with the data of the samples beside them (lines,
/// covariate columns, vector reference), borrowed: what the steps of
/// [`calibrate`] read.
#[derive(Debug, Clone)]
struct Job<'a> {
    model: ModelChoice,
    lm: LmOptions,
    warm_start: bool,
    cv: CvPolicy,
    robust: Option<RobustOptions>,
    force: bool,
    lines: Option<&'a [u64]>,
    covariates: Vec<CovariateInput<'a>>,
    se: SeMethod,
    reference: Option<&'a VectorReference>,
}

/// The column of `samples` a covariate of `kind` reads.
pub(crate) fn covariate_column<'a>(
    samples: &SampleView<'a>,
    kind: CovariateKind,
) -> Result<&'a Column> {
    let (column, name) = match kind {
        CovariateKind::Temperature => (samples.temperature, "temperature"),
        CovariateKind::Time => (samples.time, "time"),
    };
    let column = column.ok_or_else(|| {
        Error::option(
            "covariates",
            format!("a {kind} drift needs the samples' {name} column, which they do not have"),
        )
    })?;
    if column.values.len() != samples.len() {
        return Err(Error::option(
            "covariates",
            format!(
                "{} {name} values for {} readings: one per sample",
                column.values.len(),
                samples.len()
            ),
        ));
    }
    Ok(column)
}

/// The covariate inputs of `specs`, each with its column of `samples`.
pub(crate) fn covariate_inputs<'a>(
    samples: &SampleView<'a>,
    specs: &[CovariateSpec],
) -> Result<Vec<CovariateInput<'a>>> {
    specs
        .iter()
        .map(|spec| {
            let c = covariate_column(samples, spec.kind)?;
            Ok(CovariateInput {
                spec: *spec,
                column: &c.name,
                unit: &c.unit,
                values: &c.values,
            })
        })
        .collect()
}

impl<'a> Job<'a> {
    fn new(samples: &SampleView<'a>, options: &CalibrateOptions) -> Result<Self> {
        Ok(Job {
            model: options.model,
            lm: options.lm,
            warm_start: options.warm_start,
            cv: options.cv,
            robust: options.robust,
            force: options.force,
            lines: samples.lines(),
            covariates: covariate_inputs(samples, &options.covariates)?,
            se: options.se,
            reference: samples.reference,
        })
    }
}

impl CalibrateOptions {
    /// Plain fit of `model` with the default cross-validation
    /// ([`CvPolicy::Default`], seed 0, split chosen from the data), no
    /// robust weighting.
    pub fn new(model: ModelChoice) -> Self {
        CalibrateOptions {
            model,
            lm: LmOptions::default(),
            warm_start: true,
            cv: CvPolicy::default(),
            robust: None,
            force: false,
            covariates: Vec::new(),
            se: SeMethod::Auto,
        }
    }
}

/// One row of the `auto` comparison table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Candidate {
    /// Model name.
    pub model: String,
    /// Number of parameters.
    pub n_params: usize,
    /// In-sample RMS (eq. 8), reference units; `None` when skipped.
    pub rms: Option<f64>,
    /// CV RMS, reference units.
    pub cv_rms: Option<f64>,
    /// Standard error of the CV RMS.
    pub cv_std_error: Option<f64>,
    /// Why the candidate was skipped, if it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
}

/// The `auto` comparison and its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// All candidates, in order of increasing parameter count.
    pub candidates: Vec<Candidate>,
    /// The chosen model.
    pub chosen: String,
    /// The model with the lowest CV RMS.
    pub best_cv: String,
    /// The rule, in words.
    pub rule: String,
}

/// Everything [`calibrate`] found.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The final fit.
    pub report: FitReport,
    /// Coverage for the fitted model.
    pub coverage: Coverage,
    /// Cross-validation of the fitted model.
    pub cv: Option<CrossValidation>,
    /// Why there is no cross-validation although it was asked for (too few
    /// samples per fold, or a fold whose fit failed).
    pub cv_note: Option<String>,
    /// Which samples the fit kept (not rejected by a robust fit), which
    /// cross-validation scores; `None` for all (a plain fit).
    pub kept: Option<Vec<bool>>,
    /// Robust fitting summary, when robust fitting was used.
    pub robust: Option<RobustSummary>,
    /// Huber weight of every sample in the final robust fit (0 when
    /// rejected), in single precision; `None` without Huber weights: a
    /// plain fit, where every weight is 1, or rejection alone, where a
    /// sample weighs 1 when `kept` and 0 otherwise ([`Calibration::weight`]
    /// gives any sample's).
    pub weights: Option<Vec<f32>>,
    /// The `auto` comparison.
    pub selection: Option<Selection>,
    /// What the parameter covariance predicts away from the data (`None`
    /// without a covariance).
    pub extrapolation: Option<Extrapolation>,
    /// The alignment and vector RMS figures of a vector-reference fit.
    pub vector: Option<VectorSummary>,
}

impl Calibration {
    /// CV RMS over the kept samples (cross-validation scores only those).
    pub fn cv_rms(&self) -> Option<f64> {
        self.cv.as_ref().map(|c| c.rms())
    }

    /// Weight of sample `i` in the final fit: its Huber weight, else 1
    /// when kept and 0 when rejected (1 for every sample of a plain fit).
    ///
    /// ```
    /// use fluxcal::calibrate::robust::RobustOptions;
    /// use fluxcal::calibrate::select::{calibrate, CalibrateOptions, CvPolicy, ModelChoice};
    /// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
    /// use fluxcal::ModelSpec;
    /// let mut d = synthesize_random(&mag3300_params(), 400, 49_000.0, 2.0, &mut rng(2));
    /// d.f[7] += 800.0;
    /// let options = CalibrateOptions {
    ///     cv: CvPolicy::Off,
    ///     robust: Some(RobustOptions { huber: false, reject_sigma: Some(5.0), ..Default::default() }),
    ///     ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3)?))
    /// };
    /// let cal = calibrate(&d, &options)?;
    /// assert_eq!(cal.weight(7), 0.0);
    /// assert_eq!(cal.weight(8), 1.0);
    /// assert!(cal.weights.is_none());
    /// # Ok::<(), fluxcal::Error>(())
    /// ```
    pub fn weight(&self, i: usize) -> f64 {
        match (&self.weights, &self.kept) {
            (Some(w), _) => f64::from(w[i]),
            (None, Some(k)) => f64::from(u8::from(k[i])),
            (None, None) => 1.0,
        }
    }
}

/// Whether [`uncertainty::attach_static`] or
/// [`uncertainty::attach_drift`] with `method` reads the fit's per-sample
/// weights: only for dependent-residual errors (the jackknife, HAC, or
/// `Auto` on a time series) and for the residual correlation printed
/// beside iid errors asked for by name. `Auto` on independent samples
/// takes the fit's own iid errors, which the fit computed with its
/// weights: the full-precision weights (8 bytes a sample) are then not
/// built at all (a test checks the errors are the same either way).
fn se_reads_weights(method: SeMethod, time_series: bool) -> bool {
    method != SeMethod::Auto || time_series
}

/// The fit options of `spec` within `options`.
fn fit_options(spec: ModelSpec, options: &Job<'_>) -> FitOptions {
    FitOptions {
        lm: options.lm,
        warm_start: options.warm_start,
        ..FitOptions::new(spec)
    }
}

/// One fit of `spec` with its coverage and CV (`plain`: the plain fit,
/// when the caller has already made it).
fn fit_one(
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
    let time_series = uncertainty::is_time_series(m, false);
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
        uncertainty::attach_static(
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
fn fold_view_fit(
    fitter: &Fitter<'_>,
    full: &FitReport,
    fold: &Fold<'_>,
    robust: Option<&RobustOptions>,
) -> Result<FitReport> {
    let start = if fitter.covariates.is_empty() {
        // The training rows as a mask (a byte a row, not an f64 weight).
        let mask = fold.training_mask();
        let weighing = crate::calibrate::fit::Weighing {
            mask: Some(&mask),
            huber: f64::INFINITY,
            newton: false,
        };
        crate::calibrate::fit::refine_weighed((fitter.m, fitter.f), full, fitter.options, weighing)?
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
            crate::calibrate::fit::fit_drift(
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
fn static_of(fit: &FitReport) -> FitReport {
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
fn collapse_error(spec: ModelSpec, n: usize, d: crate::calibrate::fit::DirectionSpread) -> Error {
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
fn pick_candidate(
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
    let (m, f) = (samples.m, samples.f);
    let options = &Job::new(&samples, options)?;
    let mut cal = if options.reference.is_some() {
        calibrate_vector(m, f, options)?
    } else if options.covariates.is_empty() {
        calibrate_static(m, f, options)?
    } else {
        calibrate_drift(m, f, options)?
    };
    cal.extrapolation = extrapolation::assess(&cal.report, m, f);
    if let Some(x) = &cal.extrapolation {
        cal.coverage.recount_cells(x.cells_seen.len());
        extrapolation::annotate(&mut cal.coverage, x);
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
    let sums = crate::calibrate::fit::scan_inputs(m, f, &smallest, None)?;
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
                || coverage::assess(m, f, spec),
                || crate::calibrate::fit::fit_scanned((m, f, None), &fo, &sums, &mut |_| {}),
            );
            (c, Some(r))
        }
        Some(_) => (coverage::assess(m, f, spec), None),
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
    crate::calibrate::fit::scan_inputs(m, f, &spec, None)?;
    let coverage = coverage::assess(m, f, spec);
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
        Some((options.se, uncertainty::is_time_series(m, has_time))),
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
/// [`crate::calibrate::fit::fit_covariates`] (the static fit, then the
/// drift stage; warm-started together above
/// [`crate::calibrate::fit::WARM_START_ABOVE`] samples), which refuses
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
    let sums = crate::calibrate::fit::scan_inputs(m, f, &spec, None)?;
    let coverage = coverage::assess(m, f, spec);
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
    let report = crate::calibrate::fit::fit_covariates_scanned(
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
    uncertainty::attach_drift(
        &mut cal.report,
        (m, f, se_weights.as_deref()),
        &columns,
        options.se,
        uncertainty::is_time_series(m, has_time),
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
        let cov = coverage::assess(m, f, spec);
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
    crate::calibrate::fit::scan_inputs(m, f, &ModelSpec::OFFSET, None)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `fit_one` builds no full-precision weights when the standard
    /// errors do not read them: for `Auto` on independent samples the
    /// errors are the same with the weights as without, while the
    /// jackknife (which `se_reads_weights` admits) does read them.
    #[test]
    fn standard_errors_read_the_weights_only_where_se_reads_weights_says() {
        use crate::sim::simulate::{random_fields, rng, synthesize, unit_test_sensor};
        let mut r = rng(5);
        let mut d = synthesize(
            &unit_test_sensor(),
            &random_fields(3000, 49_000.0, &mut r),
            2.0,
            &mut r,
        );
        for i in (0..3000).step_by(97) {
            d.f[i] += 400.0;
        }
        let fo = FitOptions::new(ModelSpec::LINEAR);
        let robust = RobustOptions {
            reject_sigma: Some(5.0),
            ..RobustOptions::default()
        };
        let mut rf = fit_robust(&d.m, &d.f, None, &fo, &robust).unwrap();
        let w = rf.take_exact_weights(&d.m, &d.f);
        assert!(w.contains(&0.0) && w.iter().any(|&x| x > 0.0 && x < 1.0));
        assert!(!uncertainty::is_time_series(&d.m, false));
        let with = |method: SeMethod, weights: Option<&[f64]>| {
            let mut report = rf.report.clone();
            uncertainty::attach_static(&mut report, (&d.m, &d.f, weights), method, false);
            report
        };
        assert!(!se_reads_weights(SeMethod::Auto, false));
        let (a, b) = (with(SeMethod::Auto, Some(&w)), with(SeMethod::Auto, None));
        assert_eq!(a.std_errors, b.std_errors);
        assert_eq!(a.covariance, b.covariance);
        let (sa, sb) = (a.se.unwrap(), b.se.unwrap());
        assert_eq!(sa.method, sb.method);
        assert_eq!(sa.effective_samples, sb.effective_samples);
        assert!(sa.residual_correlation.is_nan() && sb.residual_correlation.is_nan());
        for m in [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife] {
            assert!(se_reads_weights(m, false));
        }
        assert!(se_reads_weights(SeMethod::Auto, true));
        let (a, b) = (
            with(SeMethod::Jackknife, Some(&w)),
            with(SeMethod::Jackknife, None),
        );
        assert_ne!(a.std_errors, b.std_errors);
    }

    #[test]
    fn one_se_rule_prefers_fewer_parameters_within_the_noise() {
        // poly3 is best, but linear is within its standard error.
        let rows = [
            (6, 50.0, 2.0),
            (9, 10.3, 0.5),
            (12, 10.2, 0.5),
            (18, 10.0, 0.4),
        ];
        assert_eq!(one_se_rule(&rows), Some(1));
        // poly3 clearly better.
        let rows = [(9, 12.0, 0.5), (18, 10.0, 0.4)];
        assert_eq!(one_se_rule(&rows), Some(1));
        assert_eq!(one_se_rule(&[]), None);
    }

    #[test]
    fn model_choice_parses() {
        assert_eq!("auto".parse::<ModelChoice>().unwrap(), ModelChoice::Auto);
        assert_eq!(
            "linear".parse::<ModelChoice>().unwrap(),
            ModelChoice::Fixed(ModelSpec::LINEAR)
        );
        assert!("cubic".parse::<ModelChoice>().is_err());
    }
}
