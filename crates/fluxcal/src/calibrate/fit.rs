//! The scalar calibration: minimise `Σ w_k r_k²` with `r_k = |B(m_k)| - F_k`
//! (paper eq. 7) by [`crate::solve::lm`] over `ScalarProblem`, starting
//! from the ellipsoid of [`crate::solve::quadric`], or when that is not an
//! ellipsoid from the best of the further starts of
//! [`crate::calibrate::starts`]. It works
//! in the basis of [`crate::model::Basis`]: centre = the linear start's
//! offsets, radius = RMS of `|m - e|`, reference scale = RMS of `F`. Higher
//! polynomial orders start from the next lower order's optimum with the new
//! coefficients at zero (continuation), so the in-sample RMS can only fall
//! from `linear` to `poly1`, `poly2`, `poly3`: LM only accepts steps that
//! lower the cost. Above [`WARM_START_ABOVE`] samples the continuation runs
//! on a subsample and usually only the requested model is refined on all
//! samples (see [`fit`]): the result then fits all samples
//! better than the subsample's order-0 model (`linear`, or `diag` for
//! `diag-polyN`) by construction, and the fits of separate orders are
//! nested when each reaches its optimum (tested at 60 011 samples, not
//! guaranteed structurally as on the exact path).

pub use super::checks::{check_inputs, MAX_MAGNITUDE, MIN_MAGNITUDE};
pub(crate) use super::checks::{scan_inputs, Sums};
crate::internal! {
pub use super::problem::{DriftProblem, ScalarProblem};
}
use super::problem::{DriftFuse, DriftSums, FusedDrift};
pub(crate) use super::problem::{WeighedProblem, Weighing};
use super::starts::{self, StartKind};
use super::uncertainty::{FusedSums, SeMethod};
use crate::error::{Error, Result};
use crate::model::covariate::{
    Covariate, CovariateBasis, CovariateKind, CovariateSpec, DriftModel, MAX_COVARIATES,
};
use crate::model::metrics;
use crate::model::{Basis, BasisModel, ModelSpec, Params};
use crate::numeric::accumulate::{chunked, subsample, subsample_indices, NormalEquations};
use crate::samples::{Observer, SampleView};
use crate::solve::lm::lm_from;
pub use crate::solve::lm::{
    levenberg_marquardt, levenberg_marquardt_with_progress, LmOptions, LmReport, Problem,
    Termination, WARM_DAMPING, WARM_SE_TOL,
};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Options of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// The model to fit.
    pub model: ModelSpec,
    /// Levenberg–Marquardt options.
    pub lm: LmOptions,
    /// Above [`WARM_START_ABOVE`] samples, start from a fit on a
    /// subsample (see [`fit`]); `false` runs the whole continuation on all
    /// samples whatever their number.
    pub warm_start: bool,
    /// Per-sample weights `w_k` of the cost `Σ w_k r_k²` (e.g. from a
    /// robust reweighting), one per sample; `None`: all 1.
    pub weights: Option<Vec<f64>>,
    /// Called at every LM iteration of every stage of a static fit
    /// ([`FitProgress`]; a fit with covariates does not report progress yet).
    pub progress: Option<Observer<FitProgress>>,
    /// Covariates whose drift terms are fitted with the static model
    /// (each reads its column of the samples, [`Samples::temperature`](crate::Samples::temperature),
    /// [`Samples::time`](crate::Samples::time)); empty for a static fit. See
    /// [`fit`] for the stages.
    pub covariates: Vec<CovariateSpec>,
    /// Fit the drift terms even when the covariates cannot determine them
    /// (see [`MIN_TEMPERATURE_SPAN`], [`MAX_DRIFT_INFLATION`]).
    pub force: bool,
    /// The standard errors of [`fit`]'s report: `None` (the default), the
    /// iid covariance with [`FitReport::se`] unset; a method, those of
    /// [`crate::calibrate::uncertainty::attach_static`] (`Auto` deciding
    /// with [`crate::calibrate::uncertainty::is_time_series`]). With
    /// [`SeMethod::Hac`] and no weights, the last stage of a warm-started
    /// fit sums the sandwich's scores in its own normal-equations passes
    /// instead of a pass of their own; with covariates, the drift stage
    /// also forms the jackknife's per-block normal equations when the
    /// method is (or `Auto` resolves to) [`SeMethod::Jackknife`].
    pub se: Option<super::uncertainty::SeMethod>,
}

impl FitOptions {
    /// Default LM options for `model`, unweighted, static, no progress.
    pub fn new(model: ModelSpec) -> Self {
        FitOptions {
            model,
            lm: LmOptions::default(),
            warm_start: true,
            weights: None,
            progress: None,
            covariates: Vec::new(),
            force: false,
            se: None,
        }
    }
}

/// One stage of a fit: the linear start or one LM refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage {
    /// Model of the stage: `ellipsoid` for the linear start of the quadric,
    /// `start:NAME` when the quadric was not an ellipsoid and the further
    /// start NAME won (`start:ellipsoid-pd`, `start:diagonal`,
    /// `start:unit-axes`, see [`crate::calibrate::starts`]; its RMS and
    /// iterations are those of its short LM).
    pub model: String,
    /// Samples the stage was fitted on: all of them, or the subsample of a
    /// warm start (see [`fit`]). 0 in files written
    /// before fluxcal recorded it.
    #[serde(default)]
    pub samples: usize,
    /// In-sample RMS after the stage (eq. 8) on its samples, reference units.
    pub rms: f64,
    /// LM iterations of the stage (0 for the linear start).
    pub iterations: usize,
    /// Why the stage stopped.
    pub termination: Option<Termination>,
}

/// The result of [`fit`], returned whether or not LM converged.
#[derive(Debug, Clone)]
pub struct FitReport {
    /// The fitted model.
    pub model: ModelSpec,
    /// Fitted parameters, paper units (Table I layout).
    pub params: Params,
    /// Number of samples.
    pub n: usize,
    /// RMS of `|m| - F` before calibration (eq. 8), reference units.
    pub rms_before: f64,
    /// RMS of `|B(m)| - F` after calibration (eq. 8), reference units: the
    /// last stage's RMS, from its LM cost in the fit's basis when
    /// unweighted; [`metrics::rms_after`] of `params` (what `eval` reports)
    /// agrees to rounding.
    pub rms_after: f64,
    /// Why the final LM stage stopped.
    pub termination: Termination,
    /// LM iterations over all stages, a warm start's subsample stages
    /// included.
    pub iterations: usize,
    /// The linear start and each LM stage, in order.
    pub stages: Vec<Stage>,
    /// Parameter names, in the order of `std_errors` and `covariance`.
    pub param_names: Vec<String>,
    /// Standard errors in paper units (k in (input unit)^-n, angles in
    /// degrees, offsets in input units): `√diag(G (JᵀJ)⁻¹ Gᵀ σ²)` with
    /// `σ² = Σr²/(N - P)`. `None` when N = P or `JᵀJ` is singular.
    pub std_errors: Option<Vec<f64>>,
    /// Covariance in paper units, row-major P × P (see `std_errors`).
    pub covariance: Option<Vec<f64>>,
    /// The basis the fit worked in.
    pub basis: Basis,
    /// The internal parameters at the optimum (in `basis`).
    pub internal: Vec<f64>,
    /// Spread of the field directions before and after calibration,
    /// measured on a [`subsample`] of at most [`COLLAPSE_SAMPLES`].
    pub directions: DirectionSpread,
    /// The covariate drifts of a fit with covariates ([`fit`]):
    /// then `params` are the static parameters at the covariates'
    /// reference values, and `param_names`, `std_errors`, `covariance` and
    /// `internal` cover the drift terms after the static ones.
    pub drift: Option<DriftFit>,
    /// How `std_errors` and `covariance` were computed, with the
    /// independent-residual figures beside them, when
    /// [`crate::calibrate::select::calibrate`] chose the method
    /// ([`crate::calibrate::uncertainty`]); `None` for a bare [`fit`], whose
    /// covariance is the iid one.
    pub se: Option<super::uncertainty::SeSummary>,
    /// `JᵀWJ` in internal units at `internal` (row-major, symmetric): the
    /// last LM stage's normal equations, the bread of the HAC sandwich
    /// ([`crate::calibrate::uncertainty`]) without another pass; `None`
    /// where a report was assembled otherwise.
    pub(crate) jtj: Option<Vec<f64>>,
    /// The standard errors' sums from the last stage's passes when
    /// [`FitOptions::se`] asked for them (taken by
    /// [`crate::calibrate::uncertainty`]): the HAC sums at `internal`, and
    /// for a drift fit the jackknife's per-block normal equations; `None`
    /// otherwise.
    pub(crate) scores: Option<FusedSums>,
}

/// The drift part of a fit with covariates.
#[derive(Debug, Clone, PartialEq)]
pub struct DriftFit {
    /// The fitted covariates in plain units, with standard errors.
    pub covariates: Vec<Covariate>,
    /// In-sample RMS (eq. 8) of the static fit the drift stage started
    /// from, reference units.
    pub static_rms: f64,
    /// Variance inflation of each drift term (`1 / (1 - R²)` of its
    /// Jacobian column regressed on all the others), in term order: how
    /// nearly the data make it collinear with other parameters.
    pub inflation: Vec<f64>,
    /// Each covariate's centre and scale in the fit, in `covariates`'
    /// order: the standard errors' pass rebuilds the drift model from
    /// them instead of describing the columns again.
    pub(crate) bases: Vec<CovariateBasis>,
}

/// One covariate column for [`fit`].
#[derive(Debug, Clone, Copy)]
pub struct CovariateInput<'a> {
    /// Kind, order and drifting groups.
    pub spec: CovariateSpec,
    /// The column it was read from (stored in the file).
    pub column: &'a str,
    /// Its unit as stated (stored in the file).
    pub unit: &'a str,
    /// One value per sample, covariate units.
    pub values: &'a [f64],
}

/// Smallest span (largest minus smallest value) of a temperature column
/// whose drift [`fit`] fits without `force`, in its unit (1 K or
/// 1 °C): below it a drift of tens of nT/K moves the readings less than
/// their noise, and the coefficients only fit noise.
pub const MIN_TEMPERATURE_SPAN: f64 = 1.0;

/// Largest variance inflation of a drift term [`fit`] accepts
/// without `force`: above, its column is within 1/√10⁴ = 1 % of a
/// combination of the others (temperature that changed only while the
/// sensor pointed one way, or in step with a rotation).
pub const MAX_DRIFT_INFLATION: f64 = 1e4;

/// How the field directions spread over the sphere before calibration
/// (`(m - c)/|m - c|` about the linear start's centre `c`, which a
/// degenerate fit cannot move) and after (`B/|B|`): the mean
/// resultant length `R = |mean of the unit vectors|`, 0 for directions all
/// round the sphere, 1 for a single direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DirectionSpread {
    /// `R` of the raw directions about the linear start's centre.
    pub raw: f64,
    /// `R` of the calibrated directions.
    pub calibrated: f64,
}

impl DirectionSpread {
    /// Measures `R` of the readings `m` about `center`, and after `params`.
    pub fn measure(params: &Params, center: [f64; 3], m: &[[f64; 3]]) -> DirectionSpread {
        let ap = params.applier();
        let e = center;
        let unit = |v: [f64; 3]| {
            let n = crate::model::norm(v);
            if n > 0.0 {
                v.map(|x| x / n)
            } else {
                [0.0; 3]
            }
        };
        let sums = chunked(
            m,
            || [0.0; 6],
            |acc, _, chunk| {
                for x in chunk {
                    let r = unit([x[0] - e[0], x[1] - e[1], x[2] - e[2]]);
                    let c = unit(ap.apply(*x));
                    for i in 0..3 {
                        acc[i] += r[i];
                        acc[3 + i] += c[i];
                    }
                }
            },
            |a, b| (0..6).for_each(|i| a[i] += b[i]),
        );
        let n = m.len().max(1) as f64;
        DirectionSpread {
            raw: crate::model::norm([sums[0], sums[1], sums[2]]) / n,
            calibrated: crate::model::norm([sums[3], sums[4], sums[5]]) / n,
        }
    }

    /// Whether the calibration has collapsed the directions: their
    /// dispersion `1 - R` shrank more than five-fold. A real calibration
    /// turns directions by a few degrees at most; a collapse is the
    /// degenerate optimum of data from few orientations, where polynomial
    /// scale factors nearly cancel `m - e` and map every reading close to
    /// one vector of magnitude `F` — a tiny RMS that means nothing.
    pub fn collapsed(&self) -> bool {
        1.0 - self.calibrated < 0.2 * (1.0 - self.raw)
    }
}

impl FitReport {
    /// Correlation matrix (row-major), from the covariance.
    pub fn correlation(&self) -> Option<Vec<f64>> {
        let c = self.covariance.as_ref()?;
        let n = self.param_names.len();
        Some(
            (0..n * n)
                .map(|ij| {
                    let (i, j) = (ij / n, ij % n);
                    let d = (c[i * n + i] * c[j * n + j]).sqrt();
                    if d > 0.0 {
                        c[ij] / d
                    } else {
                        0.0
                    }
                })
                .collect(),
        )
    }
}

crate::internal! {
/// The basis for a linear start: centre at its offsets, radius the RMS of
/// `|m - e|`, reference scale the RMS of `F`.
pub fn basis_from_start(m: &[[f64; 3]], f: &[f64], start: &Params) -> Basis {
    let e = start.offset;
    let n = m.len() as f64;
    let r2 = chunked(
        m,
        || 0.0,
        |acc, _, c| {
            for x in c {
                *acc += (x[0] - e[0]).powi(2) + (x[1] - e[1]).powi(2) + (x[2] - e[2]).powi(2);
            }
        },
        |a, b| *a += b,
    );
    let f2: f64 = f.iter().map(|v| v * v).sum();
    Basis {
        center: e,
        radius: (r2 / n).sqrt(),
        f_scale: (f2 / n).sqrt(),
    }
}
}

/// Fits a calibration to readings `m` (input units) and reference magnitudes
/// `f` (reference units). This is the bare fit; [`crate::calibrate()`] adds
/// the coverage checks, cross-validation and model choice a program needs.
///
/// Up to [`WARM_START_ABOVE`] samples the fit is the continuation of the
/// module documentation on all samples. Above, the ellipsoid and the whole
/// continuation run first on one sample in each run of `s = ⌈N / 10 000⌉`
/// (a [`subsample`] of about [`WARM_START_SAMPLES`]), and one LM stage runs on all N
/// samples: the requested model from the subsample's optimum, when that
/// fits all samples better than the subsample's optimum of the order-0
/// model of the structure (e.g. `linear`; one cost pass tells). LM only
/// accepts steps that lower the cost, so the result is then better than
/// that order-0 model on all samples. Otherwise (a subsample unlike the
/// rest) the order-0 model is refined on all samples first and the
/// requested model starts from its optimum, so the result is never worse
/// than the all-sample order-0 fit. The all-sample stage starts within
/// about 10–20 of its standard errors of the optimum and needs two
/// normal-equations passes over the data (plus the cost pass), instead of
/// about twelve for the four stages from the ellipsoid.
/// [`FitReport::stages`] lists the subsample stages with their sample count.
///
/// **With covariates** ([`FitOptions::covariates`]): the static fit, then
/// the drift stage.
///
/// The drift stage adds the drift terms of the covariates to the static
/// fit as a further continuation stage on all samples: LM
/// starts at the static optimum with every drift coefficient at 0 and only
/// accepts steps that lower the cost, so the in-sample RMS cannot rise
/// above the static fit's. The covariates are centred on their medians and
/// scaled by their standard deviations ([`crate::model::covariate`]).
/// Large inputs fit the static model and the drifts together, warm-started
/// on a subsample:
///
/// Refuses, unless `force`, a temperature span below
/// [`MIN_TEMPERATURE_SPAN`], a covariate with fewer distinct values than
/// its order + 1, and a drift term whose variance inflation exceeds
/// [`MAX_DRIFT_INFLATION`] ([`Error::PoorCoverage`], with the reason).
///
/// Fits the static model of `options` and the drift terms of `covariates`
/// to `(m, f, weights)`: the result of [`fit`] after
/// [`fit`], with the same checks and refusals.
///
/// Up to [`WARM_START_ABOVE`] samples (or without `options.warm_start`)
/// it is exactly that. Above, as the static fit
/// ([`fit`]), the ellipsoid and the static
/// continuation run on a [`subsample`] of about [`WARM_START_SAMPLES`],
/// and so does the drift stage, from the static optimum with the drift
/// coefficients at 0 (the covariates scaled as on all samples). One
/// normal-equations pass on all samples at the subsample's drift optimum
/// (about 10–20 standard errors from the all-sample optimum) gives `JᵀJ`;
/// then chord steps `δ = -(JᵀJ)⁻¹ Jᵀr`, each verified by a gradient pass
/// (`DriftProblem::gradient`: `Jᵀr` and `Σr²` without `JᵀJ`) and
/// accepted only when it lowers the cost, until the remaining step is
/// below [`DRIFT_SE_TOL`] standard errors, or predicted from the last two
/// decrements below twice that after a step (which then ends the stage
/// without its gradient pass). `JᵀJ` changes by a relative
/// ~1e-4 over such a distance, so each chord step gains about four digits
/// after the first, Gauss–Newton, step: one normal-equations pass and one
/// or two gradient passes in all, where LM from the static optimum on all
/// samples needs about ten passes (and the static fit's own all-sample
/// stage, two more, is not run). The standard errors come from that
/// `JᵀJ` and the final cost.
///
/// The result must lie below the static model's cost at the subsample's
/// static optimum on all samples (one cost pass), which
/// [`DriftFit::static_rms`] then reports: the all-sample static optimum,
/// which is not computed, is below it by about `P_static / 20 000` of the
/// RMS, and the drift optimum below that. When the result is not below it
/// (a subsample unlike the rest of the data), the fit falls back to
/// [`fit`] and [`fit`]; when a chord step does not lower the
/// cost, to LM from the current point.
///
/// ```
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{fit, FitOptions, ModelSpec};
///
/// let truth = mag3300_params();
/// let data = synthesize_random(&truth, 3000, 49_000.0, 1.0, &mut rng(3));
/// let report = fit(&data, &FitOptions::new(ModelSpec::poly(3)?))?;
/// assert!(report.termination.converged());
/// // The simulated sensor's offsets, recovered to a few nT.
/// for i in 0..3 {
///     assert!((report.params.offset[i] - truth.offset[i]).abs() < 5.0);
/// }
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn fit<'a>(samples: impl Into<SampleView<'a>>, options: &FitOptions) -> Result<FitReport> {
    let samples = samples.into();
    let (m, f) = (samples.m, samples.f);
    let weights = options.weights.as_deref();
    if let Some(w) = weights {
        if w.len() != m.len() {
            return Err(Error::option(
                "weights",
                format!(
                    "{} weights for {} samples: one per sample",
                    w.len(),
                    m.len()
                ),
            ));
        }
    }
    if !options.covariates.is_empty() {
        let inputs = crate::calibrate::select::covariate_inputs(&samples, &options.covariates)?;
        for c in &inputs {
            c.spec.validate(&options.model)?;
        }
        let mut report = fit_covariates((m, f, weights), &inputs, options, options.force)?;
        if let Some(method) = options.se {
            let columns: Vec<(CovariateSpec, &[f64])> =
                inputs.iter().map(|c| (c.spec, c.values)).collect();
            let has_time = inputs.iter().any(|c| c.spec.kind == CovariateKind::Time);
            let time_series = super::uncertainty::is_time_series(m, has_time);
            super::uncertainty::attach_drift(
                &mut report,
                (m, f, weights),
                &columns,
                method,
                time_series,
            );
        }
        return Ok(report);
    }
    let mut report = match &options.progress {
        None => fit_weighted_with_progress(m, f, weights, options, &mut |_| {}),
        Some(o) => fit_weighted_with_progress(m, f, weights, options, &mut |p| o.notify(p)),
    }?;
    if let Some(method) = options.se {
        let time_series = method == super::uncertainty::SeMethod::Auto
            && super::uncertainty::is_time_series(m, false);
        super::uncertainty::attach_static(&mut report, (m, f, weights), method, time_series);
    }
    Ok(report)
}

crate::internal! {
/// [`fit`] of slices with per-sample weights (e.g. from a robust
/// reweighting); the weights and progress of `options` are not read, and
/// its `se` only forms the HAC sums ([`FitOptions::se`]): the report keeps
/// the iid covariance.
pub fn fit_weighted(
    m: &[[f64; 3]],
    f: &[f64],
    weights: Option<&[f64]>,
    options: &FitOptions,
) -> Result<FitReport> {
    fit_weighted_with_progress(m, f, weights, options, &mut |_| {})
}
}

/// Where a fit is, for a progress display: sent at every LM iteration of
/// every stage by [`fit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitProgress {
    /// The model of the current continuation stage.
    pub stage: ModelSpec,
    /// Samples the stage is fitted on (fewer than the fit's in a warm start).
    pub samples: usize,
    /// Iteration within the stage (1-based).
    pub iteration: usize,
    /// Eq. 8 RMS at the current point, reference units (weighted when the
    /// fit is).
    pub rms: f64,
}

/// Samples on which [`FitReport::directions`] is measured, at most (every
/// k-th sample above).
pub const COLLAPSE_SAMPLES: usize = 20_000;

/// Fits above this many samples start from a warm start on a subsample
/// of about [`WARM_START_SAMPLES`] (see [`fit`]).
pub const WARM_START_ABOVE: usize = 4 * WARM_START_SAMPLES;

/// Size of the subsample of a warm start. Its optimum lies within about
/// one of its own standard errors of the all-sample optimum (relative
/// excess cost on all samples ≈ P / 10 000 ≤ 2e-3), where the quadratic
/// model of the cost holds and one Gauss–Newton step reaches the optimum;
/// and the whole continuation on it costs about one pass over 10^5 samples.
pub const WARM_START_SAMPLES: usize = 10_000;

/// [`fit`] of slices with per-sample weights, calling `progress` at every
/// LM iteration.
pub(crate) fn fit_weighted_with_progress(
    m: &[[f64; 3]],
    f: &[f64],
    weights: Option<&[f64]>,
    options: &FitOptions,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<FitReport> {
    let sums = scan_inputs(m, f, &options.model, weights)?;
    fit_scanned((m, f, weights), options, &sums, progress)
}

/// [`fit`] after [`scan_inputs`] (for callers that
/// must check the inputs before they fit, such as
/// [`crate::calibrate::select::calibrate`], without a second pass).
pub(crate) fn fit_scanned(
    (m, f, weights): Data<'_>,
    options: &FitOptions,
    sums: &Sums,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<FitReport> {
    let spec = options.model;
    options.lm.validate()?;
    // A subsample that cannot be fitted (e.g. all of its samples from few
    // orientations), or a warm result that is not a usable calibration,
    // leaves the exact path to decide.
    // The HAC sums in the last stage's passes (see `FitOptions::se`).
    let mut hac = (options.se == Some(super::uncertainty::SeMethod::Hac) && weights.is_none())
        .then(|| FusedScores {
            bt: super::uncertainty::hac_runs(m.len()),
            kept: None,
        });
    let warm = (options.warm_start && m.len() > WARM_START_ABOVE)
        .then(|| warm_started((m, f, weights), sums, options, progress, hac.as_mut()).ok())
        .flatten()
        .filter(|s| s.model.to_params(&s.p).validate().is_ok());
    let solved = match warm {
        Some(s) => s,
        None => from_ellipsoid((m, f, weights), options, progress)?,
    };
    let Solved {
        basis,
        ellipsoid_center,
        order0: _,
        model: current,
        p,
        last,
        stages,
    } = solved;
    let params = current.to_params(&p);
    // A result that cannot be written or applied is a failure, not a fit.
    params
        .validate()
        .map_err(|e| Error::Numerical(format!("the fit did not give usable parameters: {e}")))?;
    let (std_errors, covariance) = covariance(&current, &last, used(m.len(), weights)).unzip();
    // The collapse test compares dispersions of a few tenths to a factor
    // of five: a subsample of at most COLLAPSE_SAMPLES spanning the data
    // measures them to about 1/√20 000 = 0.007.
    let spread_of = subsample(m, COLLAPSE_SAMPLES);
    let directions = DirectionSpread::measure(&params, ellipsoid_center, &spread_of);
    let scores = hac
        .and_then(|h| h.kept)
        .and_then(|(at, s)| (at == p).then_some(s))
        .map(|s| FusedSums {
            hac: Some(s),
            ..FusedSums::default()
        });
    Ok(FitReport {
        model: spec,
        n: m.len(),
        // Eq. 8 of the raw magnitudes, from the checks' pass.
        rms_before: if m.len() < 2 {
            f64::NAN
        } else {
            (sums.before / (m.len() - 1) as f64).sqrt()
        },
        // The last stage's eq. 8 RMS on all samples: from the LM cost when
        // unweighted, otherwise computed (see `lm_stage`).
        rms_after: stages.last().expect("a fit has stages").rms,
        termination: last.termination,
        iterations: stages.iter().map(|s| s.iterations).sum(),
        stages,
        param_names: spec.param_names(),
        std_errors,
        covariance,
        basis,
        internal: p,
        directions,
        params,
        drift: None,
        se: None,
        jtj: Some(last.normal.jtj.clone()),
        scores,
    })
}

crate::internal! {
/// Adds the drift stage to the static fit `fit` (see [`fit`], with
/// covariates).
pub fn fit_drift(
    (m, f, weights): Data<'_>,
    covariates: &[CovariateInput<'_>],
    fit: FitReport,
    options: &FitOptions,
    force: bool,
) -> Result<FitReport> {
    let described = describe_covariates(m.len(), covariates, force)?;
    drift_from_static((m, f, weights), covariates, &described, fit, options, force)
}
}

/// The covariates' description and fitting basis, after the span and
/// distinct-value checks of [`fit`].
struct Described {
    bases: Vec<(CovariateSpec, CovariateBasis)>,
    ranges: Vec<[f64; 2]>,
}

/// Checks the covariate columns (length; unless `force`, span and
/// distinct values) and describes them.
fn describe_covariates(
    n: usize,
    covariates: &[CovariateInput<'_>],
    force: bool,
) -> Result<Described> {
    let mut bases = Vec::new();
    let mut ranges = Vec::new();
    for c in covariates {
        if c.values.len() != n {
            return Err(Error::InvalidData(format!(
                "the {} column '{}' has {} values for {} samples",
                c.spec.kind,
                c.column,
                c.values.len(),
                n
            )));
        }
        let (reference, spread, [lo, hi], distinct) = describe(c.values);
        if !force {
            let refuse = |why: String| {
                Err(Error::UndeterminedDrift {
                    covariate: c.spec.kind.to_string(),
                    column: c.column.to_string(),
                    reason: why,
                })
            };
            if c.spec.kind == CovariateKind::Temperature && hi - lo < MIN_TEMPERATURE_SPAN {
                return refuse(format!(
                    "it spans only {} {} ({lo} to {hi}); a temperature fit needs at least {MIN_TEMPERATURE_SPAN} (a thermal ramp or a warm-up)",
                    hi - lo,
                    c.unit
                ));
            }
            if distinct <= c.spec.order {
                return refuse(format!(
                    "it takes {distinct} distinct value(s); order {} needs at least {}",
                    c.spec.order,
                    c.spec.order + 1
                ));
            }
        }
        bases.push((
            c.spec,
            CovariateBasis {
                reference,
                spread: if spread > 0.0 { spread } else { 1.0 },
            },
        ));
        ranges.push([lo, hi]);
    }
    Ok(Described { bases, ranges })
}

/// The covariate columns in the model's order.
fn columns<'a>(covariates: &[CovariateInput<'a>]) -> [Option<&'a [f64]>; MAX_COVARIATES] {
    let mut columns = [None; MAX_COVARIATES];
    for (k, c) in covariates.iter().enumerate() {
        columns[k] = Some(c.values);
    }
    columns
}

/// The covariates' bases (reference = median, spread = standard
/// deviation) and value columns for a drift model, after the checks of
/// [`fit`] (a column of the wrong length; unless `force`, a
/// temperature span below [`MIN_TEMPERATURE_SPAN`] or too few distinct
/// values for the order).
#[allow(clippy::type_complexity)]
pub(crate) fn drift_columns<'a>(
    n: usize,
    covariates: &[CovariateInput<'a>],
    force: bool,
) -> Result<(
    Vec<(CovariateSpec, CovariateBasis)>,
    [Option<&'a [f64]>; MAX_COVARIATES],
)> {
    let described = describe_covariates(n, covariates, force)?;
    Ok((described.bases, columns(covariates)))
}

/// Refuses, unless `force`, the drift term of `model` with the largest
/// variance inflation when it is above [`MAX_DRIFT_INFLATION`] (or NaN).
pub(crate) fn check_inflation(
    model: &DriftModel,
    inflation: &[f64],
    covariates: &[CovariateInput<'_>],
    force: bool,
) -> Result<()> {
    let names = model.param_names();
    let ns = model.n_static();
    if !force {
        if let Some((k, v)) = inflation
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .filter(|(_, v)| v.is_nan() || **v > MAX_DRIFT_INFLATION)
        {
            let t = model.terms()[k];
            let c = &covariates[t.cov as usize];
            return Err(Error::UndeterminedDrift {
                covariate: c.spec.kind.to_string(),
                column: c.column.to_string(),
                reason: format!(
                    "{} is {} with the other parameters (variance inflation {v:.3e}, limit {MAX_DRIFT_INFLATION:.0e}): the {} changed while the field direction in the sensor frame hardly did (e.g. a thermal test at one orientation), or in step with it; record the covariate changing over many orientations or drop that term",
                    names[ns + k],
                    if v.is_finite() { "nearly collinear" } else { "collinear" },
                    c.spec.kind,
                ),
            });
        }
    }
    Ok(())
}

/// The fitted covariates in plain units: each input column with its
/// median, range, drift coefficients and (when known) their standard errors.
pub(crate) fn plain_covariates(
    covariates: &[CovariateInput<'_>],
    groups: Vec<crate::model::covariate::DriftGroups>,
    se_groups: Option<Vec<crate::model::covariate::DriftGroups>>,
) -> Vec<Covariate> {
    covariates
        .iter()
        .zip(groups)
        .enumerate()
        .map(|(k, (c, coefficients))| {
            let (reference, _, range, _) = describe(c.values);
            Covariate {
                kind: c.spec.kind,
                column: c.column.to_string(),
                unit: c.unit.to_string(),
                reference,
                range,
                coefficients,
                std_errors: se_groups.as_ref().map(|s| s[k].clone()),
            }
        })
        .collect()
}

/// [`fit`] after [`describe_covariates`]: LM on all samples from the
/// static optimum.
fn drift_from_static(
    (m, f, weights): Data<'_>,
    covariates: &[CovariateInput<'_>],
    described: &Described,
    fit: FitReport,
    options: &FitOptions,
    force: bool,
) -> Result<FitReport> {
    let model = DriftModel::new(
        BasisModel {
            spec: fit.model,
            basis: fit.basis,
        },
        &described.bases,
    )?;
    let problem = DriftProblem {
        model,
        m,
        f,
        covariates: columns(covariates),
        weights,
    };
    let mut p0 = fit.internal.clone();
    p0.resize(model.n_params(), 0.0);
    let (report, sums) = match drift_fuse(options.se, (m, f, weights), covariates, &model) {
        None => (levenberg_marquardt(&problem, &p0, &options.lm), None),
        Some(fuse) => {
            let fused = FusedDrift::new(problem, fuse);
            let report = levenberg_marquardt(&fused, &p0, &options.lm);
            let sums = fused.into_sums_at(&report.params);
            (report, sums)
        }
    };
    drift_report(
        &problem,
        covariates,
        described,
        (report, sums),
        fit,
        Vec::new(),
        force,
    )
}

/// The standard-error sums the all-sample drift stage forms in its own
/// passes for `se` (`Auto` resolved as [`super::uncertainty::attach`]
/// resolves it): the jackknife's per-block normal equations, or the HAC
/// sums; `None` for iid, without `se` or with weights (whose standard
/// errors the caller computes with the final weights).
fn drift_fuse(
    se: Option<SeMethod>,
    (m, _, weights): Data<'_>,
    covariates: &[CovariateInput<'_>],
    model: &DriftModel,
) -> Option<DriftFuse> {
    use super::uncertainty as u;
    let method = se.filter(|_| weights.is_none())?;
    let (n, np) = (m.len(), model.n_params());
    let has_time = covariates
        .iter()
        .any(|c| c.spec.kind == CovariateKind::Time);
    let time_series = method == SeMethod::Auto && u::is_time_series(m, has_time);
    match u::resolve(method, time_series, n, np) {
        SeMethod::Hac => Some(DriftFuse {
            spans: vec![(0, n)],
            hac: Some(u::hac_runs(n)),
        }),
        SeMethod::Jackknife => Some(DriftFuse {
            spans: u::jackknife_bounds(n, np),
            hac: None,
        }),
        _ => None,
    }
}

/// The standard errors' sums of a drift stage's pass for the report.
fn fused_sums(sums: DriftSums) -> FusedSums {
    let (hac, hac_all) = sums.hac.map_or((None, None), |(a, b)| (Some(a), b));
    FusedSums {
        hac,
        hac_all,
        blocks: Some(sums.spans),
    }
}

/// The report of a drift fit whose last (all-sample) LM stage is
/// `report` (with the standard errors' sums it formed), after the static
/// fit `fit` (whose `stages` and `rms_after` it extends) and the subsample
/// stages `extra`: the covariance, the collinearity refusal (unless
/// `force`) and the plain-unit covariates.
fn drift_report(
    problem: &DriftProblem<'_>,
    covariates: &[CovariateInput<'_>],
    described: &Described,
    (report, sums): (LmReport, Option<DriftSums>),
    fit: FitReport,
    extra: Vec<Stage>,
    force: bool,
) -> Result<FitReport> {
    let (m, model) = (problem.m, problem.model);
    let dof = (m.len().max(2) - 1) as f64;
    let fs = model.base.basis.f_scale;
    let rms = match problem.weights {
        None => fs * (report.cost / dof).sqrt(),
        Some(_) => {
            let r = problem.residuals(&report.params);
            (r.iter().map(|v| v * v).sum::<f64>() / dof).sqrt()
        }
    };
    let g = model.paper_jacobian(&report.params);
    let cov = covariance_of(&g, &report, used(m.len(), problem.weights));
    let ns = model.n_static();
    let inflation: Vec<f64> = match &cov {
        Some((_, _, vif)) => vif[ns..].to_vec(),
        None => vec![f64::INFINITY; model.n_params() - ns],
    };
    let names = model.param_names();
    check_inflation(&model, &inflation, covariates, force)?;
    let (params, groups) = model.to_plain(&report.params);
    params.validate().map_err(|e| {
        Error::Numerical(format!("the drift fit did not give usable parameters: {e}"))
    })?;
    let se_groups = cov.as_ref().map(|(se, _, _)| model.group_values(&se[ns..]));
    let plain_covariates = covariates
        .iter()
        .zip(groups)
        .enumerate()
        .map(|(k, (c, coefficients))| Covariate {
            kind: c.spec.kind,
            column: c.column.to_string(),
            unit: c.unit.to_string(),
            reference: described.bases[k].1.reference,
            range: described.ranges[k],
            coefficients,
            std_errors: se_groups.as_ref().map(|s| s[k].clone()),
        })
        .collect();
    let mut stages = fit.stages;
    let name = format!(
        "{}+{}",
        fit.model,
        covariates
            .iter()
            .map(|c| format!("{}{}", c.spec.kind.symbol(), c.spec.order))
            .collect::<Vec<_>>()
            .join("+")
    );
    for mut st in extra {
        st.model = name.clone();
        stages.push(st);
    }
    stages.push(Stage {
        model: name,
        samples: m.len(),
        rms,
        iterations: report.iterations,
        termination: Some(report.termination),
    });
    let (std_errors, covariance) = match cov {
        Some((se, flat, _)) => (Some(se), Some(flat)),
        None => (None, None),
    };
    Ok(FitReport {
        params,
        rms_after: rms,
        termination: report.termination,
        iterations: stages.iter().map(|s| s.iterations).sum(),
        stages,
        param_names: names,
        std_errors,
        covariance,
        internal: report.params,
        drift: Some(DriftFit {
            covariates: plain_covariates,
            static_rms: fit.rms_after,
            inflation,
            bases: described.bases.iter().map(|(_, b)| *b).collect(),
        }),
        se: None,
        jtj: Some(report.normal.jtj.clone()),
        scores: sums.map(fused_sums),
        ..fit
    })
}

/// Samples a fit uses: those of positive weight (a cross-validation fold
/// or a robust fit gives the rows it leaves out weight 0), all when
/// unweighted. The covariance's `σ² = Σwr²/(N - P)` counts these.
fn used(n: usize, weights: Option<&[f64]>) -> usize {
    weights.map_or(n, |w| w.iter().filter(|&&x| x > 0.0).count())
}

/// `se_tol` of [`refine`]: it stops when the remaining step is below
/// 1e-4 of a standard error, so that a chain of refinements (robust
/// reweighting, cross-validation folds) ends at the weighted optimum to
/// far better than the 1e-3 standard errors they are checked against.
pub(crate) const REFINE_SE_TOL: f64 = 1e-4;

/// Refits the static fit `prev` of the same samples under new `weights`
/// (e.g. a robust reweighting, or a cross-validation fold: the table with
/// weight 0 on the rows left out): one LM stage of `prev`'s model in
/// `prev`'s basis from `prev`'s optimum, on all rows of the table (no
/// copy), with the small initial damping of a warm start. LM only accepts
/// steps that lower the weighted cost, and from a nearby optimum it needs
/// two or three normal-equations passes instead of a whole fit. The
/// report's `stages` are `prev`'s with this stage appended, its `n` the
/// samples of positive weight and its `rms_after` eq. 8 of the weighted
/// cost over them (the RMS of the used rows for 0/1 weights; callers with
/// other weights compute their own).
pub(crate) fn refine(data: Data<'_>, prev: &FitReport, options: &FitOptions) -> Result<FitReport> {
    let (m, _, weights) = data;
    let model = BasisModel {
        spec: prev.model,
        basis: prev.basis,
    };
    let problem = ScalarProblem {
        model,
        m,
        f: data.1,
        weights,
    };
    let last = levenberg_marquardt(&problem, &prev.internal, &refine_lm(options));
    let n = used(m.len(), weights);
    refined(m, prev, model, last, n)
}

/// The LM options of [`refine`]: small initial damping, the normal
/// equations at every trial point, `se_tol` at least [`REFINE_SE_TOL`].
fn refine_lm(options: &FitOptions) -> LmOptions {
    LmOptions {
        initial_damping: options.lm.initial_damping.min(WARM_DAMPING),
        trial_normal_equations: true,
        se_tol: options.lm.se_tol.max(REFINE_SE_TOL),
        ..options.lm
    }
}

/// [`refine`] under a [`Weighing`] (a mask of used rows instead of a weight
/// vector, Huber's weights computed inside each pass from the residuals at
/// the current parameters with threshold `weighing.huber`): one LM stage
/// of the Huber cost `Σρ` (least squares without a threshold) from `prev`.
/// With a threshold the passes take Newton steps (`weighing.newton`, see
/// [`Weighing`]), so a Huber fit at a fixed robust scale takes the two or
/// three passes of one refinement instead of a refinement per
/// reweighting; the report then has no covariance (Newton's normal matrix
/// is not the covariance's): [`weighed_figures`] makes it at the final
/// optimum. Without a threshold (0/1 weights, a fold) the report is that
/// of [`refine`] under those weights, to the same bits.
pub(crate) fn refine_weighed(
    (m, f): (&[[f64; 3]], &[f64]),
    prev: &FitReport,
    options: &FitOptions,
    weighing: Weighing<'_>,
) -> Result<FitReport> {
    use rayon::prelude::*;
    let huber = weighing.huber.is_finite();
    debug_assert_eq!(
        huber, weighing.newton,
        "Huber refinements take Newton steps"
    );
    let model = BasisModel {
        spec: prev.model,
        basis: prev.basis,
    };
    let problem = WeighedProblem {
        base: ScalarProblem {
            model,
            m,
            f,
            weights: None,
        },
        weighing,
    };
    let mut last = levenberg_marquardt(&problem, &prev.internal, &refine_lm(options));
    if huber && last.termination == Termination::StepBelowStdError && last.iterations > 0 {
        // The Newton step LM stopped on is the remaining distance to the
        // optimum (not a fraction of it, as a reweighting step): taken, it
        // leaves about its square. Not when LM stopped at the start: that
        // point is already within `se_tol`, and a refinement that leaves
        // its start unmoved ends the reweighting without a further pass.
        if let Some(step) = crate::solve::lm::gauss_newton_step(&last.normal) {
            for (p, d) in last.params.iter_mut().zip(step) {
                *p += d;
            }
        }
    }
    let n = weighing
        .mask
        .map_or(m.len(), |k| k.par_iter().filter(|&&x| x).count());
    let mut report = refined(m, prev, model, last, n)?;
    if huber {
        report.std_errors = None;
        report.covariance = None;
        report.jtj = None;
    }
    Ok(report)
}

/// The figures of `report` (a Huber fit's optimum, found by
/// [`refine_weighed`] with Newton steps) as the weighted least-squares
/// problem under `weighing`'s reweighting weights at that optimum gives
/// them: the covariance `σ² (JᵀWJ)⁻¹` with `σ² = Σwr²/(N − P)` over the
/// rows of weight above 0, and its RMS (and its last stage's) from the
/// same `Σwr²`. One normal-equations pass.
pub(crate) fn weighed_figures(
    (m, f): (&[[f64; 3]], &[f64]),
    report: &mut FitReport,
    weighing: Weighing<'_>,
) {
    debug_assert!(!weighing.newton);
    let model = BasisModel {
        spec: report.model,
        basis: report.basis,
    };
    let problem = WeighedProblem {
        base: ScalarProblem {
            model,
            m,
            f,
            weights: None,
        },
        weighing,
    };
    let (mut normal, ssr, n) = problem.weighted_normal(&report.internal);
    normal.symmetrize();
    let last = LmReport {
        params: report.internal.clone(),
        termination: report.termination,
        iterations: 0,
        cost: ssr,
        normal,
    };
    let (std_errors, covariance) = covariance(&model, &last, n).unzip();
    let rms = model.basis.f_scale * (ssr / (n.max(2) - 1) as f64).sqrt();
    if let Some(stage) = report.stages.last_mut() {
        stage.rms = rms;
        stage.samples = n;
    }
    report.rms_after = rms;
    report.n = n;
    report.std_errors = std_errors;
    report.covariance = covariance;
    report.jtj = Some(last.normal.jtj);
}

/// The report of a refinement of `prev` ending at `last`, `n` rows used.
fn refined(
    m: &[[f64; 3]],
    prev: &FitReport,
    model: BasisModel,
    last: LmReport,
    n: usize,
) -> Result<FitReport> {
    // From the weighted cost, without a further pass: eq. 8 over the used
    // samples when the weights are 0 or 1 (a fold); callers with other
    // weights compute their own figure.
    let stage = Stage {
        model: model.spec.to_string(),
        samples: n,
        rms: model.basis.f_scale * (last.cost / (n.max(2) - 1) as f64).sqrt(),
        iterations: last.iterations,
        termination: Some(last.termination),
    };
    let params = model.to_params(&last.params);
    params
        .validate()
        .map_err(|e| Error::Numerical(format!("the fit did not give usable parameters: {e}")))?;
    let (std_errors, covariance) = covariance(&model, &last, n).unzip();
    let spread_of = subsample(m, COLLAPSE_SAMPLES);
    let directions = DirectionSpread {
        raw: prev.directions.raw,
        calibrated: DirectionSpread::measure(&params, [0.0; 3], &spread_of).calibrated,
    };
    let mut stages = prev.stages.clone();
    stages.push(stage);
    Ok(FitReport {
        model: prev.model,
        params,
        n,
        rms_before: prev.rms_before,
        rms_after: stages.last().expect("a stage was pushed").rms,
        termination: last.termination,
        iterations: stages.iter().map(|s| s.iterations).sum(),
        stages,
        param_names: prev.param_names.clone(),
        std_errors,
        covariance,
        basis: prev.basis,
        jtj: Some(last.normal.jtj.clone()),
        scores: None,
        internal: last.params,
        directions,
        drift: None,
        se: None,
    })
}

/// The drift model of a fit with covariates `covariates` made by
/// [`fit`] (the same centring and scaling of each covariate), to
/// evaluate its residuals sample by sample.
pub(crate) fn drift_model(
    covariates: &[CovariateInput<'_>],
    fit: &FitReport,
) -> Result<DriftModel> {
    let bases: Vec<(CovariateSpec, CovariateBasis)> = covariates
        .iter()
        .map(|c| {
            let (reference, spread, _, _) = describe(c.values);
            (
                c.spec,
                CovariateBasis {
                    reference,
                    spread: if spread > 0.0 { spread } else { 1.0 },
                },
            )
        })
        .collect();
    DriftModel::new(
        BasisModel {
            spec: fit.model,
            basis: fit.basis,
        },
        &bases,
    )
}

/// `se_tol` of the all-sample drift stage of [`fit`]: it stops
/// when the remaining Gauss–Newton step is below 1e-4 of a standard error
/// (or predicted below twice that after a step, without the gradient pass
/// that would confirm it); tighter than [`WARM_SE_TOL`]: its steps after
/// the first cost a gradient pass, about half a normal-equations pass.
pub const DRIFT_SE_TOL: f64 = 1e-4;

/// Most chord steps of the all-sample drift stage of [`fit`]
/// before it hands over to LM.
const MAX_CHORD_STEPS: usize = 6;

crate::internal! {
/// [`fit`] with covariates, on slices (see [`fit`]).
pub fn fit_covariates(
    (m, f, weights): Data<'_>,
    covariates: &[CovariateInput<'_>],
    options: &FitOptions,
    force: bool,
) -> Result<FitReport> {
    let sums = scan_inputs(m, f, &options.model, weights)?;
    fit_covariates_scanned((m, f, weights), covariates, options, &sums, force)
}
}

/// [`fit`] after [`scan_inputs`].
pub(crate) fn fit_covariates_scanned(
    data: Data<'_>,
    covariates: &[CovariateInput<'_>],
    options: &FitOptions,
    sums: &Sums,
    force: bool,
) -> Result<FitReport> {
    options.lm.validate()?;
    let described = describe_covariates(data.0.len(), covariates, force)?;
    if options.warm_start && data.0.len() > WARM_START_ABOVE {
        if let Some(r) = warm_drift(data, covariates, &described, options, sums, force)? {
            return Ok(r);
        }
    }
    // The static stage forms no standard errors' sums: the drift stage does.
    let static_options = FitOptions {
        lm: options.lm,
        warm_start: options.warm_start,
        ..FitOptions::new(options.model)
    };
    let fit = fit_scanned(data, &static_options, sums, &mut |_| {})?;
    drift_from_static(data, covariates, &described, fit, options, force)
}

/// The warm-started path of [`fit`]; `None` when it falls back.
fn warm_drift(
    data: Data<'_>,
    covariates: &[CovariateInput<'_>],
    described: &Described,
    options: &FitOptions,
    sums: &Sums,
    force: bool,
) -> Result<Option<FitReport>> {
    let (m, f, weights) = data;
    let n = m.len();
    let spec = options.model;
    let idx: Vec<usize> = subsample_indices(n, WARM_START_SAMPLES).collect();
    let sub_m: Vec<[f64; 3]> = idx.iter().map(|&i| m[i]).collect();
    let sub_f: Vec<f64> = idx.iter().map(|&i| f[i]).collect();
    let sub_w = weights.map(|w| idx.iter().map(|&i| w[i]).collect::<Vec<f64>>());
    let sub_c: Vec<Vec<f64>> = covariates
        .iter()
        .map(|c| idx.iter().map(|&i| c.values[i]).collect())
        .collect();
    let Ok(warm) = from_ellipsoid((&sub_m, &sub_f, sub_w.as_deref()), options, &mut |_| {}) else {
        return Ok(None);
    };
    let warm_params = warm.model.to_params(&warm.p);
    if warm_params.validate().is_err() {
        return Ok(None);
    }
    let basis = sums
        .basis(n, &warm.order0)
        .unwrap_or_else(|| basis_from_start(m, f, &warm.order0));
    let target = BasisModel { spec, basis };
    let p_static = target.from_params(&warm_params);
    let guard = ScalarProblem {
        model: target,
        m,
        f,
        weights,
    }
    .cost(&p_static);
    let model = DriftModel::new(target, &described.bases)?;
    let mut sub_cols = [None; MAX_COVARIATES];
    for (k, c) in sub_c.iter().enumerate() {
        sub_cols[k] = Some(&c[..]);
    }
    let sub_problem = DriftProblem {
        model,
        m: &sub_m,
        f: &sub_f,
        covariates: sub_cols,
        weights: sub_w.as_deref(),
    };
    let mut p0 = p_static.clone();
    p0.resize(model.n_params(), 0.0);
    let sub = levenberg_marquardt(&sub_problem, &p0, &options.lm);
    let sub_dof = (sub_m.len().max(2) - 1) as f64;
    let sub_stage = Stage {
        model: String::new(),
        samples: sub_m.len(),
        rms: match sub_w {
            None => basis.f_scale * (sub.cost / sub_dof).sqrt(),
            Some(_) => {
                let r = sub_problem.residuals(&sub.params);
                (r.iter().map(|v| v * v).sum::<f64>() / sub_dof).sqrt()
            }
        },
        iterations: sub.iterations,
        termination: Some(sub.termination),
    };
    let problem = DriftProblem {
        model,
        m,
        f,
        covariates: columns(covariates),
        weights,
    };
    let ne0 = problem.normal_equations(&sub.params);
    let fuse = drift_fuse(options.se, data, covariates, &model);
    let (report, se_sums) = chord_stage(&problem, sub.params, ne0, options, fuse.as_ref());
    // The drift model's all-sample optimum is below the static one, itself
    // below the guard: a result above it means the subsample misled.
    // (The start may be above it: without a real drift, the subsample's
    // drift terms fit its noise and cost more on all samples than they
    // gain.)
    if report.cost.partial_cmp(&guard) != Some(std::cmp::Ordering::Less) {
        return Ok(None);
    }
    // The static part of the report: the subsample's static optimum in
    // the all-sample basis, and its RMS on all samples (the guard).
    let params = target.to_params(&p_static);
    let dof = (n - 1) as f64;
    let static_rms = match weights {
        None => basis.f_scale * (guard / dof).sqrt(),
        Some(_) => metrics::rms_after(&params, m, f),
    };
    let directions = DirectionSpread::measure(
        &params,
        warm.ellipsoid_center,
        &subsample(m, COLLAPSE_SAMPLES),
    );
    let fit = FitReport {
        model: spec,
        params,
        n,
        rms_before: (sums.before / dof).sqrt(),
        rms_after: static_rms,
        termination: warm.last.termination,
        iterations: warm.stages.iter().map(|s| s.iterations).sum(),
        stages: warm.stages,
        param_names: spec.param_names(),
        std_errors: None,
        covariance: None,
        basis,
        internal: p_static,
        directions,
        drift: None,
        se: None,
        jtj: None,
        scores: None,
    };
    drift_report(
        &problem,
        covariates,
        described,
        (report, se_sums),
        fit,
        vec![sub_stage],
        force,
    )
    .map(Some)
}

/// The all-sample stage of [`fit`]: chord steps with the `JᵀJ`
/// of `ne0` (at `p0`), each verified by a gradient pass, until the
/// remaining step is below [`DRIFT_SE_TOL`] standard errors (and
/// `options.lm.se_tol`), or predicted below [`CHORD_PREDICTED`] times
/// that after a step (the last step, unverified); LM from the current point when a step does not
/// lower the cost or the steps do not converge. With `fuse`, the first
/// step's pass is a normal-equations pass that also forms the standard
/// errors' sums ([`DriftProblem::fused_pass`]), returned when the stage
/// ends within [`CHORD_FUSED_SE`] standard errors of that step (on the LM
/// path, LM's own passes form them, kept at its optimum).
fn chord_stage(
    problem: &DriftProblem<'_>,
    p0: Vec<f64>,
    mut ne0: NormalEquations,
    options: &FitOptions,
    fuse: Option<&DriftFuse>,
) -> (LmReport, Option<DriftSums>) {
    ne0.symmetrize();
    let n = ne0.n;
    let count = ne0.count;
    let lm = LmOptions {
        initial_damping: options.lm.initial_damping.min(WARM_DAMPING),
        trial_normal_equations: true,
        se_tol: options.lm.se_tol.max(WARM_SE_TOL),
        ..options.lm
    };
    let tol = if options.lm.se_tol > 0.0 {
        options.lm.se_tol.min(DRIFT_SE_TOL)
    } else {
        DRIFT_SE_TOL
    };
    // LM from `p` (whose normal equations are `ne`) after `iterations`
    // chord steps; with `fuse`, its passes form the sums.
    let lm_at = |p: Vec<f64>, ne: NormalEquations, iterations: usize| {
        let (mut r, sums) = match fuse {
            None => (lm_from(problem, p, ne, &lm, &mut |_, _| {}), None),
            Some(fuse) => {
                let fused = FusedDrift::new(*problem, fuse.clone());
                let r = lm_from(&fused, p, ne, &lm, &mut |_, _| {});
                let sums = fused.into_sums_at(&r.params);
                (r, sums)
            }
        };
        r.iterations += iterations;
        (r, sums)
    };
    // Equilibrated Cholesky factor of JᵀJ, reused by every step.
    let d: Vec<f64> = (0..n)
        .map(|i| 1.0 / ne0.jtj[i * n + i].max(f64::MIN_POSITIVE).sqrt())
        .collect();
    let scaled = DMatrix::from_fn(n, n, |i, j| ne0.jtj[i * n + j] * d[i] * d[j]);
    let Some(chol) = nalgebra::linalg::Cholesky::new(scaled) else {
        return lm_at(p0, ne0, 0);
    };
    let (mut p, mut jtr, mut cost) = (p0.clone(), ne0.jtr.clone(), ne0.ssr);
    let mut iterations = 0;
    let mut last_decrement: Option<f64> = None;
    // The fused pass's point and sums.
    let mut kept: Option<(Vec<f64>, DriftSums)> = None;
    let fallback = |p: Vec<f64>, iterations: usize| {
        let ne = if p == p0 {
            ne0.clone()
        } else {
            problem.normal_equations(&p)
        };
        lm_at(p, ne, iterations)
    };
    // The kept sums when `end` lies within CHORD_FUSED_SE standard errors
    // (σ² = `sigma2`) of their point, measured with the stage's JᵀJ.
    let near = |kept: Option<(Vec<f64>, DriftSums)>, end: &[f64], sigma2: f64| {
        kept.filter(|(at, _)| {
            let s: Vec<f64> = at.iter().zip(end).map(|(a, b)| a - b).collect();
            let q: f64 = (0..n)
                .map(|i| s[i] * (0..n).map(|j| ne0.jtj[i * n + j] * s[j]).sum::<f64>())
                .sum();
            q <= CHORD_FUSED_SE * CHORD_FUSED_SE * sigma2
        })
        .map(|(_, sums)| sums)
    };
    loop {
        let rhs = DVector::from_fn(n, |i, _| -jtr[i] * d[i]);
        let x = chol.solve(&rhs);
        let step: Vec<f64> = (0..n).map(|i| x[i] * d[i]).collect();
        let decrement = -step.iter().zip(&jtr).map(|(a, b)| a * b).sum::<f64>();
        if !(decrement.is_finite() && step.iter().all(|v| v.is_finite())) {
            return fallback(p, iterations);
        }
        let sigma2 = cost / (count.max(n + 1) - n) as f64;
        if decrement <= tol * tol * sigma2 {
            let sums = near(kept, &p, sigma2);
            return (chord_end(p, iterations, cost, (ne0.jtj, jtr, count)), sums);
        }
        if iterations >= MAX_CHORD_STEPS {
            return fallback(p, iterations);
        }
        let trial: Vec<f64> = p.iter().zip(&step).map(|(a, b)| a + b).collect();
        // After the first (Gauss–Newton) step the error shrinks about as
        // fast as the decrements did: when the decrement after this step,
        // predicted from the last two as δ_k²/δ_{k-1}, is below
        // (CHORD_PREDICTED · tol)² σ², the step ends the stage without
        // the gradient pass that would only confirm it. Its cost and
        // gradient are the quadratic model's, `Σr² − δ_k` and
        // `Jᵀr + JᵀJ s` (off by the cube of the remaining step). At 10^6
        // and 10^7 samples the prediction was within a factor 2 of the
        // decrement measured there (a step of 1.5e-4 predicted, 2.0e-4
        // measured).
        if let Some(before) = last_decrement {
            let predicted = decrement * decrement / before;
            let limit = CHORD_PREDICTED * tol;
            if decrement < before && predicted <= limit * limit * sigma2 {
                let cost = cost - decrement;
                let jtr: Vec<f64> = (0..n)
                    .map(|i| jtr[i] + (0..n).map(|j| ne0.jtj[i * n + j] * step[j]).sum::<f64>())
                    .collect();
                let sums = near(kept, &trial, sigma2);
                let end = (ne0.jtj, jtr, count);
                return (chord_end(trial, iterations + 1, cost, end), sums);
            }
        }
        last_decrement = Some(decrement);
        // The first step's pass forms the standard errors' sums too (a
        // normal-equations pass instead of a gradient pass): the stage
        // then ends within a fraction of a standard error of its point.
        let (trial_jtr, trial_cost) = match fuse {
            Some(fuse) if kept.is_none() => {
                let sums = problem.fused_pass(&trial, fuse);
                let ne = sums.total(n);
                kept = Some((trial.clone(), sums));
                (ne.jtr, ne.ssr)
            }
            _ => problem.gradient(&trial),
        };
        iterations += 1;
        if !(trial_cost.is_finite() && trial_cost < cost) {
            return fallback(p, iterations);
        }
        (p, jtr, cost) = (trial, trial_jtr, trial_cost);
    }
}

/// The report of a [`chord_stage`] that ends at `params` after
/// `iterations` steps with cost `cost` and normal equations `(JᵀJ, Jᵀr,
/// samples)`.
fn chord_end(
    params: Vec<f64>,
    iterations: usize,
    cost: f64,
    (jtj, jtr, count): (Vec<f64>, Vec<f64>, usize),
) -> LmReport {
    LmReport {
        params,
        termination: Termination::StepBelowStdError,
        iterations,
        cost,
        normal: NormalEquations {
            n: jtr.len(),
            jtj,
            jtr,
            ssr: cost,
            count,
        },
    }
}

/// How far (in standard errors, with the drift stage's `JᵀJ`) the end of
/// [`chord_stage`] may lie from the point of its fused pass for the
/// standard errors to come from that pass's sums: the jackknife's
/// leave-one-block-out Gauss–Newton steps from a point `d` standard errors
/// from the optimum differ from those from the optimum by second order in
/// `d` (the stage's own convergence rate times `d`), and the HAC sums by
/// `d/2^16` relatively. The first chord step ends 0.03–0.3 standard
/// errors from the end at 10^6–10^7 samples.
const CHORD_FUSED_SE: f64 = 0.5;

/// A chord step of [`chord_stage`] after which the remaining step is
/// predicted below this multiple of the tolerance ([`DRIFT_SE_TOL`]: 2e-4
/// standard errors) ends the stage without a further gradient pass. The
/// stage then stops within about 2e-4 standard errors of the optimum
/// where a confirmed stop would be within 1e-4: far below the 1e-3
/// standard errors that results are compared at, for one gradient pass
/// less (of two or three) at 10^6 samples.
const CHORD_PREDICTED: f64 = 2.0;

/// Median, standard deviation, `[min, max]` and the number of distinct
/// values (counted up to 10) of a covariate column, in O(N) (the median by
/// selection, not a sort).
/// The median of `values` (the mean of the two middle values for an even
/// count), exactly as a sort gives it. Above 2^17 values without a copy of
/// them: a pilot of about 2^16 evenly spaced values brackets the middle
/// ranks (±5 binomial standard deviations), one parallel pass counts the
/// values below the bracket and collects those inside (about 2 %), and
/// the middle is selected there; when the bracket misses (values unlike
/// their pilot) all values are copied and selected, as below 2^17.
fn median_of(values: &[f64]) -> f64 {
    use rayon::prelude::*;
    let n = values.len();
    let (lo_rank, hi_rank) = ((n - 1) / 2, n / 2);
    let middle = |work: &mut [f64], offset: usize| {
        let (below, mid, _) = work.select_nth_unstable_by(hi_rank - offset, f64::total_cmp);
        let upper = *mid;
        if lo_rank == hi_rank {
            upper
        } else {
            let lower = below
                .iter()
                .copied()
                .max_by(f64::total_cmp)
                .unwrap_or(upper);
            0.5 * (lower + upper)
        }
    };
    if n >= 1 << 17 {
        let step = n >> 16;
        let mut pilot: Vec<f64> = values.iter().step_by(step).copied().collect();
        let m = pilot.len();
        let d = 2.5 / (m as f64).sqrt();
        let rank = |q: f64| ((q * m as f64) as usize).min(m - 1);
        // The two ranks of the sorted pilot by selection (the same values
        // as a sort gives; a sort of 2^16 values was most of the median).
        let (lo_at, hi_at) = (rank(0.5 - d), rank(0.5 + d));
        let (_, lo, above) = pilot.select_nth_unstable_by(lo_at, f64::total_cmp);
        let lo = *lo;
        let hi = if hi_at > lo_at {
            *above
                .select_nth_unstable_by(hi_at - lo_at - 1, f64::total_cmp)
                .1
        } else {
            lo
        };
        let (below, mut inside) = values
            .par_chunks(1 << 14)
            .fold(
                || (0usize, Vec::new()),
                |(mut below, mut inside), chunk| {
                    for &v in chunk {
                        if v.total_cmp(&lo).is_lt() {
                            below += 1;
                        } else if v.total_cmp(&hi).is_le() {
                            inside.push(v);
                        }
                    }
                    (below, inside)
                },
            )
            .reduce(
                || (0, Vec::new()),
                |(b1, mut w1), (b2, w2)| {
                    w1.extend(w2);
                    (b1 + b2, w1)
                },
            );
        // Both middle ranks (one for an odd count) must be in the bracket.
        if below <= lo_rank && hi_rank < below + inside.len() {
            return middle(&mut inside, below);
        }
    }
    middle(&mut values.to_vec(), 0)
}

pub(crate) fn describe(values: &[f64]) -> (f64, f64, [f64; 2], usize) {
    let n = values.len();
    if n == 0 {
        return (0.0, 0.0, [0.0, 0.0], 0);
    }
    let median = median_of(values);
    // The sum (in sample order, as `Iterator::sum`) and the range in one pass.
    let (mut sum, mut lo, mut hi) = (0.0, values[0], values[0]);
    for &v in values {
        sum += v;
        if v.total_cmp(&lo).is_lt() {
            lo = v;
        }
        if v.total_cmp(&hi).is_gt() {
            hi = v;
        }
    }
    let mean = sum / n as f64;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
    let mut seen: Vec<f64> = Vec::with_capacity(10);
    for &v in values {
        if !seen.contains(&v) {
            seen.push(v);
            if seen.len() >= 10 {
                break;
            }
        }
    }
    (median, var.sqrt(), [lo, hi], seen.len())
}

/// The optimum of a fit before its report: the basis, the final model, its
/// internal parameters, the last LM report (for the covariance), the
/// stages that led there and the optimum of the continuation's order-0
/// stage (in a warm start, the subsample's: the centre of the all-sample
/// basis).
struct Solved {
    basis: Basis,
    /// The ellipsoid's centre (of the subsample in a warm start): the
    /// centre of the raw directions in [`DirectionSpread`], which LM
    /// stages cannot drag along a poorly determined direction.
    ellipsoid_center: [f64; 3],
    order0: Params,
    model: BasisModel,
    p: Vec<f64>,
    last: LmReport,
    stages: Vec<Stage>,
}

crate::internal! {
/// Readings, references and optional weights of a fit.
pub type Data<'a> = (&'a [[f64; 3]], &'a [f64], Option<&'a [f64]>);
}

/// Where an LM stage starts: a point, or a point whose normal equations
/// are already known.
enum Start {
    At(Vec<f64>),
    Known(Vec<f64>, NormalEquations),
}

/// The HAC sums of blocks `bt` asked of a fit's last stage
/// ([`FitOptions::se`]) and, once it ran, the point and sums it kept.
struct FusedScores {
    bt: (usize, usize),
    kept: Option<(Vec<f64>, super::uncertainty::ScoreBlocks)>,
}

/// One LM stage of `model` on `(m, f, weights)` from `start`, and its
/// [`Stage`] entry; with `hac`, its passes after the start's also form the
/// HAC sums, kept in `hac` when they are those at the stage's optimum
/// ([`super::problem::ScoredProblem`]).
fn lm_stage(
    model: BasisModel,
    (m, f, weights): Data<'_>,
    start: Start,
    lm: &LmOptions,
    progress: &mut dyn FnMut(&FitProgress),
    hac: Option<&mut FusedScores>,
) -> (LmReport, Stage) {
    let problem = ScalarProblem {
        model,
        m,
        f,
        weights,
    };
    let dof = (m.len() - 1) as f64;
    let basis = model.basis;
    let mut on_iteration = |iteration, cost: f64| {
        progress(&FitProgress {
            stage: model.spec,
            samples: m.len(),
            iteration,
            rms: basis.f_scale * (cost / dof).sqrt(),
        })
    };
    let report = match (start, hac) {
        (Start::At(p0), None) => {
            levenberg_marquardt_with_progress(&problem, &p0, lm, &mut on_iteration)
        }
        (Start::Known(p0, ne), None) => lm_from(&problem, p0, ne, lm, &mut on_iteration),
        (start, Some(hac)) => {
            let (p0, ne) = match start {
                Start::At(p0) => {
                    let ne = problem.normal_equations(&p0);
                    (p0, ne)
                }
                Start::Known(p0, ne) => (p0, ne),
            };
            let scored = super::problem::ScoredProblem::new(problem, hac.bt);
            let report = lm_from(&scored, p0, ne, lm, &mut on_iteration);
            hac.kept = scored
                .into_sums_at(&report.params)
                .map(|s| (report.params.clone(), s));
            report
        }
    };
    // Unweighted, the LM cost is the stage's Σr² in basis units, so eq. 8
    // needs no extra pass: Σ(|B| - F)² = f_scale² Σ(|B'| - F/f_scale)².
    let rms = match weights {
        None if m.len() > 1 => basis.f_scale * (report.cost / dof).sqrt(),
        _ => metrics::rms_after(&model.to_params(&report.params), m, f),
    };
    let stage = Stage {
        model: model.spec.to_string(),
        samples: m.len(),
        rms,
        iterations: report.iterations,
        termination: Some(report.termination),
    };
    (report, stage)
}

/// The fit on all samples: the ellipsoid, then the continuation (order 0
/// of the structure, then orders 1, 2, 3 with each axis capped at its own
/// order, each from the previous optimum).
fn from_ellipsoid(
    data: Data<'_>,
    options: &FitOptions,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<Solved> {
    let (m, f, weights) = data;
    let spec = options.model;
    // The quadric when it is an ellipsoid, otherwise the best of the
    // further starts after a short LM of the order-0 model (see
    // `starts`): its stage is named after the start that won.
    let chosen = starts::choose(m, f, weights, spec.capped(0))?;
    let start = chosen.params;
    let basis = basis_from_start(m, f, &start);
    let mut stages = vec![Stage {
        model: match chosen.kind {
            StartKind::Quadric => "ellipsoid".into(),
            kind => format!("start:{}", kind.name()),
        },
        samples: m.len(),
        rms: chosen.rms,
        iterations: chosen.iterations,
        termination: None,
    }];
    let max_order = spec.orders.iter().copied().max().unwrap_or(0);
    let mut current = BasisModel {
        spec: spec.capped(0),
        basis,
    };
    let mut p = current.from_params(&start);
    let mut last = None;
    let mut order0 = None;
    for order in 0..=max_order {
        let stage_spec = spec.capped(order);
        if order > 0 && stage_spec == current.spec {
            continue;
        }
        let next = BasisModel {
            spec: stage_spec,
            basis,
        };
        p = next.from_params(&current.to_params(&p));
        current = next;
        let (report, stage) = lm_stage(
            current,
            data,
            Start::At(p.clone()),
            &options.lm,
            progress,
            None,
        );
        p = report.params.clone();
        stages.push(stage);
        last = Some(report);
        order0.get_or_insert_with(|| current.to_params(&p));
    }
    Ok(Solved {
        basis,
        ellipsoid_center: start.offset,
        order0: order0.expect("at least one LM stage runs"),
        model: current,
        p,
        last: last.expect("at least one LM stage runs"),
        stages,
    })
}

/// The warm-started fit of [`fit`] for large N (with `hac`, its last
/// stage forms the HAC sums, see [`lm_stage`]).
fn warm_started(
    data: Data<'_>,
    sums: &Sums,
    options: &FitOptions,
    progress: &mut dyn FnMut(&FitProgress),
    hac: Option<&mut FusedScores>,
) -> Result<Solved> {
    let (m, f, weights) = data;
    let spec = options.model;
    let idx: Vec<usize> = subsample_indices(m.len(), WARM_START_SAMPLES).collect();
    let sub_m: Vec<[f64; 3]> = idx.iter().map(|&i| m[i]).collect();
    let sub_f: Vec<f64> = idx.iter().map(|&i| f[i]).collect();
    let sub_w = weights.map(|w| idx.iter().map(|&i| w[i]).collect::<Vec<f64>>());
    let warm = from_ellipsoid((&sub_m, &sub_f, sub_w.as_deref()), options, progress)?;
    let warm_params = warm.model.to_params(&warm.p);
    let mut stages = warm.stages;

    // Centred on the subsample's order-0 offsets; radius and reference
    // scale from all samples.
    let basis = sums
        .basis(m.len(), &warm.order0)
        .unwrap_or_else(|| basis_from_start(m, f, &warm.order0));
    let lm = LmOptions {
        initial_damping: options.lm.initial_damping.min(WARM_DAMPING),
        trial_normal_equations: true,
        se_tol: options.lm.se_tol.max(WARM_SE_TOL),
        ..options.lm
    };
    let order0 = BasisModel {
        spec: spec.capped(0),
        basis,
    };
    let p_order0 = order0.from_params(&warm.order0);
    let order0_problem = ScalarProblem {
        model: order0,
        m,
        f,
        weights,
    };
    let solved = |model: BasisModel, last: LmReport, stages| Solved {
        basis,
        ellipsoid_center: warm.ellipsoid_center,
        order0: warm.order0.clone(),
        model,
        p: last.params.clone(),
        last,
        stages,
    };
    if spec != order0.spec {
        let target = BasisModel { spec, basis };
        let problem = ScalarProblem {
            model: target,
            m,
            f,
            weights,
        };
        // Usually the subsample's optimum of the requested model fits all
        // samples better than its order-0 optimum: LM starts there with the
        // normal equations of that pass, and the order-0 model costs one
        // cheaper pass, not a stage of its own.
        let from_warm = target.from_params(&warm_params);
        let warm_ne = problem.normal_equations(&from_warm);
        if warm_ne.ssr < order0_problem.cost(&p_order0) {
            let (last, stage) = lm_stage(
                target,
                data,
                Start::Known(from_warm, warm_ne),
                &lm,
                progress,
                hac,
            );
            stages.push(stage);
            return Ok(solved(target, last, stages));
        }
        // Otherwise (a subsample unlike the rest of the data) the order-0
        // model is refined on all samples first, and the requested model
        // starts from its optimum: LM never raises the cost, so that
        // optimum is below the subsample's order-0 cost, itself at most the
        // warm start's.
        let (base, stage) = lm_stage(order0, data, Start::At(p_order0), &lm, progress, None);
        stages.push(stage);
        let start = Start::At(target.from_params(&order0.to_params(&base.params)));
        let (last, stage) = lm_stage(target, data, start, &lm, progress, hac);
        stages.push(stage);
        return Ok(solved(target, last, stages));
    }
    let (last, stage) = lm_stage(order0, data, Start::At(p_order0), &lm, progress, hac);
    stages.push(stage);
    Ok(solved(order0, last, stages))
}

/// Covariance `G (JᵀJ)⁻¹ Gᵀ σ²` in paper units and its standard errors.
fn covariance(model: &BasisModel, lm: &LmReport, n_samples: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    covariance_of(&model.paper_jacobian(), lm, n_samples).map(|(se, flat, _)| (se, flat))
}

/// Covariance `G (JᵀJ)⁻¹ Gᵀ σ²` with `σ² = Σr²/(N - P)` for the
/// derivative `G` (row-major P × P) of the reported parameters with
/// respect to the internal ones, its standard errors, and the variance
/// inflation of each internal parameter: the diagonal of the inverse of
/// `JᵀJ` scaled to unit diagonal (`1 / (1 - R²)` of its column regressed on
/// the others).
pub(crate) fn covariance_of(
    g: &[f64],
    lm: &LmReport,
    n_samples: usize,
) -> Option<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    let n = lm.normal.n;
    if n_samples <= n {
        return None;
    }
    let sigma2 = lm.cost / (n_samples - n) as f64;
    let jtj = DMatrix::from_row_slice(n, n, &lm.normal.jtj);
    // Equilibrate before inverting: the columns differ in size.
    let d = DVector::from_fn(n, |i, _| 1.0 / jtj[(i, i)].max(f64::MIN_POSITIVE).sqrt());
    let scaled = DMatrix::from_fn(n, n, |i, j| jtj[(i, j)] * d[i] * d[j]);
    let inv = nalgebra::linalg::Cholesky::new(scaled)?.inverse();
    let vif: Vec<f64> = (0..n).map(|i| inv[(i, i)]).collect();
    let cov_int = DMatrix::from_fn(n, n, |i, j| inv[(i, j)] * d[i] * d[j] * sigma2);
    let g = DMatrix::from_row_slice(n, n, g);
    let cov = &g * cov_int * g.transpose();
    let se: Vec<f64> = (0..n).map(|i| cov[(i, i)].max(0.0).sqrt()).collect();
    let flat: Vec<f64> = (0..n)
        .flat_map(|i| (0..n).map(move |j| (i, j)))
        .map(|(i, j)| cov[(i, j)])
        .collect();
    Some((se, flat, vif))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::problem::tests::problem_data;
    use crate::sim::simulate::{random_fields, rng};

    /// `options`' fit without a warm start: the continuation on all samples.
    fn fit_exact(m: &[[f64; 3]], f: &[f64], w: Option<&[f64]>, options: &FitOptions) -> FitReport {
        let exact = FitOptions {
            warm_start: false,
            ..options.clone()
        };
        fit_weighted(m, f, w, &exact).unwrap()
    }

    /// A fit gives the same bits with one thread and with two: the chunks
    /// and the order of the reduction do not depend on the threads.
    /// The bracketed median is the sorted one, for odd and even counts,
    /// ties, and values whose pilot misleads (every pilot value huge).
    #[test]
    fn median_of_matches_a_sort() {
        use rand::RngExt;
        let mut r = rng(4);
        let sorted_median = |v: &[f64]| {
            let mut w = v.to_vec();
            w.sort_by(f64::total_cmp);
            let n = w.len();
            if n % 2 == 1 {
                w[n / 2]
            } else {
                0.5 * (w[n / 2 - 1] + w[n / 2])
            }
        };
        for n in [1, 2, 7, 1 << 17, (1 << 17) + 1, 300_000, 300_001] {
            let v: Vec<f64> = (0..n).map(|_| r.random::<f64>() * 40.0 + 280.0).collect();
            assert_eq!(median_of(&v).to_bits(), sorted_median(&v).to_bits(), "{n}");
            let ties: Vec<f64> = v.iter().map(|x| (x * 2.0).round()).collect();
            assert_eq!(median_of(&ties), sorted_median(&ties), "{n} with ties");
        }
        let n = 400_000;
        let step = n >> 16;
        let odd: Vec<f64> = (0..n)
            .map(|i| {
                if i % step == 0 {
                    1e9 + i as f64
                } else {
                    i as f64
                }
            })
            .collect();
        assert_eq!(median_of(&odd), sorted_median(&odd));
    }

    #[test]
    fn fit_is_bit_identical_for_one_and_two_threads() {
        let (s, _) = problem_data(3 * crate::numeric::accumulate::CHUNK + 123);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| fit(&s, &FitOptions::new(ModelSpec::poly(3).unwrap())))
                .unwrap()
        };
        let (a, b) = (run(1), run(2));
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.internal), bits(&b.internal));
        assert_eq!(a.params, b.params);
        assert_eq!(a.rms_after.to_bits(), b.rms_after.to_bits());
        assert_eq!(a.stages, b.stages);
        assert_eq!(a.covariance, b.covariance);
        assert_eq!(a.iterations, b.iterations);
    }

    /// Above `WARM_START_ABOVE` samples the warm-started fit reaches the
    /// optimum of the continuation on all samples: the same RMS to 1e-10
    /// and every parameter within 1e-2 of its standard error (its
    /// all-sample stage stops within `WARM_SE_TOL` = 5e-3); its result is
    /// below the linear fit's; and it is the same bits on one thread and
    /// on two.
    #[test]
    fn warm_start_reaches_the_optimum_of_the_full_continuation() {
        let n = WARM_START_ABOVE + 20_011;
        let (s, _) = problem_data(n);
        let spec = ModelSpec::poly(3).unwrap();
        let warm = fit(&s, &FitOptions::new(spec)).unwrap();
        let exact = fit_exact(&s.m, &s.f, None, &FitOptions::new(spec));
        assert!(exact.stages.iter().all(|st| st.samples == n));
        let sub = n.div_ceil(n.div_ceil(WARM_START_SAMPLES));
        let samples: Vec<usize> = warm.stages.iter().map(|st| st.samples).collect();
        assert_eq!(samples, [sub, sub, sub, sub, sub, n], "{:?}", warm.stages);
        assert!(warm.termination.converged() && exact.termination.converged());
        let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
        assert!(rel < 1e-10, "{} vs {}", warm.rms_after, exact.rms_after);
        let se = exact.std_errors.as_ref().unwrap();
        // In the order of `param_names` for the full structure.
        let flat = |p: &Params| {
            let mut v: Vec<f64> = p.k.concat();
            v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
            v.extend(p.offset);
            v
        };
        let (a, b) = (flat(&warm.params), flat(&exact.params));
        for (i, name) in exact.param_names.iter().enumerate() {
            assert!(
                (a[i] - b[i]).abs() <= 2.0 * WARM_SE_TOL * se[i],
                "{name}: {} vs {} (se {})",
                a[i],
                b[i],
                se[i]
            );
        }
        let linear = fit(&s, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
        assert_eq!(linear.stages.last().unwrap().samples, n);
        assert!(warm.rms_after < linear.rms_after);
        // The raw directions are measured about the ellipsoid's centre in
        // both paths (the subsample's in the warm one).
        assert!((warm.directions.raw - exact.directions.raw).abs() < 0.01);
        assert!((warm.directions.calibrated - exact.directions.calibrated).abs() < 0.01);

        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| fit(&s, &FitOptions::new(spec)))
            .unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&one.internal), bits(&warm.internal));
        assert_eq!(one.stages, warm.stages);
        assert_eq!(one.covariance, warm.covariance);
    }

    /// A subsample that is not like the rest of the data (its rows from
    /// another sensor state): its poly3 optimum fits all samples worse than
    /// its linear one, so linear is refined on all samples first, and the
    /// fit still reaches the optimum of the exact path.
    #[test]
    fn an_unrepresentative_subsample_falls_back_to_the_all_sample_linear_stage() {
        let n = WARM_START_ABOVE + 20_011;
        let (mut s, _) = problem_data(n);
        for k in crate::numeric::accumulate::subsample_indices(n, WARM_START_SAMPLES) {
            // A strongly nonlinear x axis (up to 250 nT at 50 000 nT) on
            // the subsample only.
            let x = s.m[k][0];
            s.m[k][0] = x * (1.0 + 1e-7 * x);
        }
        let spec = ModelSpec::poly(3).unwrap();
        let warm = fit(&s, &FitOptions::new(spec)).unwrap();
        let full: Vec<&str> = warm
            .stages
            .iter()
            .filter(|st| st.samples == n)
            .map(|st| st.model.as_str())
            .collect();
        assert_eq!(full, ["linear", "poly3"], "{:?}", warm.stages);
        let exact = fit_exact(&s.m, &s.f, None, &FitOptions::new(spec));
        assert!(warm.termination.converged());
        let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
        assert!(rel < 1e-9, "{} vs {}", warm.rms_after, exact.rms_after);
        let linear = fit(&s, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
        assert!(warm.rms_after <= linear.rms_after);
    }

    /// The parameters of a (non-offset) fit in the order of its
    /// `param_names`: scale coefficients per axis, the angles when the
    /// structure has them, the offsets.
    fn paper_vector(r: &FitReport) -> Vec<f64> {
        let p = &r.params;
        let mut v: Vec<f64> = p.k.concat();
        if r.model.structure == crate::model::Structure::Full {
            v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
        }
        v.extend(p.offset);
        assert_eq!(v.len(), r.param_names.len());
        v
    }

    /// Above `WARM_START_ABOVE`, separate fits stay nested (each reaches its
    /// optimum), per-axis orders and the diag structure reach the optimum
    /// of the full continuation, and so does a weighted fit.
    #[test]
    fn warm_started_fits_are_nested_and_match_the_exact_path() {
        let n = WARM_START_ABOVE + 20_011;
        let (s, _) = problem_data(n);
        let mut last = f64::INFINITY;
        for name in ["linear", "poly1", "poly2", "poly3"] {
            let rep = fit(&s, &FitOptions::new(name.parse().unwrap())).unwrap();
            assert_eq!(rep.stages.last().unwrap().samples, n);
            assert!(
                rep.rms_after <= last * (1.0 + 1e-12),
                "{name}: {} after {last}",
                rep.rms_after
            );
            last = rep.rms_after;
        }
        let weights: Vec<f64> = (0..n).map(|k| 0.5 + (k % 3) as f64).collect();
        for (spec, w) in [
            ("poly3,1,2", None),
            ("diag-poly2", None),
            ("poly3", Some(&weights[..])),
        ] {
            let options = FitOptions::new(spec.parse().unwrap());
            let warm = fit_weighted(&s.m, &s.f, w, &options).unwrap();
            let exact = fit_exact(&s.m, &s.f, w, &options);
            assert_ne!(
                warm.stages.len(),
                exact.stages.len(),
                "{spec}: warm start used"
            );
            // Weighted, the unweighted RMS reported is not the objective, so
            // stopping points within WARM_SE_TOL standard errors of each
            // other change it to first order, not second.
            // (3.0e-9 measured for the weighted case.)
            let tol = if w.is_some() { 1e-8 } else { 1e-9 };
            let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
            assert!(
                rel < tol,
                "{spec}: {} vs {}",
                warm.rms_after,
                exact.rms_after
            );
            let se = exact.std_errors.as_ref().unwrap();
            let (a, b) = (paper_vector(&warm), paper_vector(&exact));
            for i in 0..se.len() {
                assert!(
                    (a[i] - b[i]).abs() <= 2.0 * WARM_SE_TOL * se[i],
                    "{spec} {}: {} vs {} (se {})",
                    exact.param_names[i],
                    a[i],
                    b[i],
                    se[i]
                );
            }
        }
    }

    #[test]
    fn collapse_of_directions_is_detected() {
        let mut r = rng(3);
        let m = random_fields(500, 49_000.0, &mut r);
        let good = DirectionSpread::measure(&Params::identity(), [0.0; 3], &m);
        assert!(good.raw < 0.1 && (good.calibrated - good.raw).abs() < 1e-12);
        assert!(!good.collapsed());
        // Offsets far outside the readings: every calibrated vector points one way.
        let mut far = Params::identity();
        far.offset = [1e9, 0.0, 0.0];
        let bad = DirectionSpread::measure(&far, [0.0; 3], &m);
        assert!(bad.calibrated > 0.999, "{bad:?}");
        assert!(bad.collapsed());
    }
}
