//! What a fit is asked and what it reports: the options, the report and
//! its stages, the covariates' inputs and the warm start's sizes.

use crate::calibrate::problem::scores::FusedSums;
use crate::error::{Error, Result};
use crate::model::covariate::{Covariate, CovariateBasis, CovariateKind, CovariateSpec};
use crate::model::{Basis, ModelSpec, Params};
use crate::numeric::accumulate::chunked;
use crate::samples::{Column, Observer, SampleView};
use crate::solve::lm::{LmOptions, Termination};
use serde::{Deserialize, Serialize};

/// Options of [`fit`](crate::fit()).
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// The model to fit.
    pub model: ModelSpec,
    /// Levenberg–Marquardt options.
    pub lm: LmOptions,
    /// Above `WARM_START_ABOVE` samples, start from a fit on a
    /// subsample (see [`fit`](crate::fit())); `false` runs the whole continuation on all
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
    /// [`fit`](crate::fit()) for the stages.
    pub covariates: Vec<CovariateSpec>,
    /// Fit the drift terms even when the covariates cannot determine them
    /// (see [`MIN_TEMPERATURE_SPAN`], [`MAX_DRIFT_INFLATION`]).
    pub force: bool,
    /// The standard errors of [`fit`](crate::fit())'s report: `None` (the default), the
    /// iid covariance with [`FitReport::se`](crate::FitReport::se) unset; a method, those of
    /// [`crate::calibrate::uncertainty::attach_static`] (`Auto` deciding
    /// with [`crate::calibrate::uncertainty::method::is_time_series`]). With
    /// [`SeMethod::Hac`](crate::SeMethod::Hac) and no weights, the last stage of a warm-started
    /// fit sums the sandwich's scores in its own normal-equations passes
    /// instead of a pass of their own; with covariates, the drift stage
    /// also forms the jackknife's per-block normal equations when the
    /// method is (or `Auto` resolves to) [`SeMethod::Jackknife`](crate::SeMethod::Jackknife).
    pub se: Option<crate::calibrate::uncertainty::method::SeMethod>,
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
    /// warm start (see [`fit`](crate::fit())). 0 in files written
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

/// The result of [`fit`](crate::fit()), returned whether or not LM converged.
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
    /// unweighted; [`metrics::rms_after`](crate::model::metrics::rms_after) of `params` (what `eval` reports)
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
    /// measured on a [`subsample`](crate::numeric::accumulate::subsample) of at most `COLLAPSE_SAMPLES`.
    pub directions: DirectionSpread,
    /// The covariate drifts of a fit with covariates ([`fit`](crate::fit())):
    /// then `params` are the static parameters at the covariates'
    /// reference values, and `param_names`, `std_errors`, `covariance` and
    /// `internal` cover the drift terms after the static ones.
    pub drift: Option<DriftFit>,
    /// How `std_errors` and `covariance` were computed, with the
    /// independent-residual figures beside them, when
    /// [`crate::calibrate::select::calibrate`] chose the method
    /// ([`crate::calibrate::uncertainty`]); `None` for a bare [`fit`](crate::fit()), whose
    /// covariance is the iid one.
    pub se: Option<crate::calibrate::uncertainty::method::SeSummary>,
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

/// One covariate column for [`fit`](crate::fit()).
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
/// whose drift [`fit`](crate::fit()) fits without `force`, in its unit (1 K or
/// 1 °C): below it a drift of tens of nT/K moves the readings less than
/// their noise, and the coefficients only fit noise.
pub const MIN_TEMPERATURE_SPAN: f64 = 1.0;

/// Largest variance inflation of a drift term [`fit`](crate::fit()) accepts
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

/// Where a fit is, for a progress display: sent at every LM iteration of
/// every stage by [`fit`](crate::fit()).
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
pub(crate) const COLLAPSE_SAMPLES: usize = 20_000;

crate::internal! {
/// Fits above this many samples start from a warm start on a subsample
/// of about `WARM_START_SAMPLES` (see [`fit`](crate::fit())).
pub const WARM_START_ABOVE: usize = 4 * WARM_START_SAMPLES;
}

crate::internal! {
/// Size of the subsample of a warm start. Its optimum lies within about
/// one of its own standard errors of the all-sample optimum (relative
/// excess cost on all samples ≈ P / 10 000 ≤ 2e-3), where the quadratic
/// model of the cost holds and one Gauss–Newton step reaches the optimum;
/// and the whole continuation on it costs about one pass over 10^5 samples.
pub const WARM_START_SAMPLES: usize = 10_000;
}

crate::internal! {
/// Readings, references and optional weights of a fit.
pub type Data<'a> = (&'a [[f64; 3]], &'a [f64], Option<&'a [f64]>);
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
