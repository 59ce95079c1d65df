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
//! lower the cost. Above `WARM_START_ABOVE` samples the continuation runs
//! on a subsample and usually only the requested model is refined on all
//! samples (see [`fit`](crate::fit())): the result then fits all samples
//! better than the subsample's order-0 model (`linear`, or `diag` for
//! `diag-polyN`) by construction, and the fits of separate orders are
//! nested when each reaches its optimum (tested at 60 011 samples, not
//! guaranteed structurally as on the exact path).

pub(crate) mod covariates;
pub(crate) mod drift;
pub(crate) mod options;
pub(crate) mod scalar;
pub(crate) mod stages;
pub mod starts;
#[cfg(test)]
mod tests;

pub use crate::calibrate::checks::{check_inputs, MAX_MAGNITUDE, MIN_MAGNITUDE};
use crate::calibrate::fit::covariates::fit_covariates;
use crate::calibrate::fit::scalar::fit_weighted_with_progress;
use crate::error::{Error, Result};
use crate::model::covariate::{CovariateKind, CovariateSpec};
use crate::samples::SampleView;
pub use options::{
    CovariateInput, DirectionSpread, DriftFit, FitOptions, FitProgress, FitReport, Stage,
    MAX_DRIFT_INFLATION, MIN_TEMPERATURE_SPAN,
};

/// Fits a calibration to readings `m` (input units) and reference magnitudes
/// `f` (reference units). This is the bare fit; [`crate::calibrate()`] adds
/// the coverage checks, cross-validation and model choice a program needs.
///
/// Up to `WARM_START_ABOVE` samples the fit is the continuation of the
/// module documentation on all samples. Above, the ellipsoid and the whole
/// continuation run first on one sample in each run of `s = ⌈N / 10 000⌉`
/// (a [`subsample`](crate::numeric::accumulate::subsample) of about `WARM_START_SAMPLES`), and one LM stage runs on all N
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
/// to `(m, f, weights)`: the result of [`fit`](crate::fit()) after
/// [`fit`](crate::fit()), with the same checks and refusals.
///
/// Up to `WARM_START_ABOVE` samples (or without `options.warm_start`)
/// it is exactly that. Above, as the static fit
/// ([`fit`](crate::fit())), the ellipsoid and the static
/// continuation run on a [`subsample`](crate::numeric::accumulate::subsample) of about `WARM_START_SAMPLES`,
/// and so does the drift stage, from the static optimum with the drift
/// coefficients at 0 (the covariates scaled as on all samples). One
/// normal-equations pass on all samples at the subsample's drift optimum
/// (about 10–20 standard errors from the all-sample optimum) gives `JᵀJ`;
/// then chord steps `δ = -(JᵀJ)⁻¹ Jᵀr`, each verified by a gradient pass
/// (`DriftProblem::gradient`: `Jᵀr` and `Σr²` without `JᵀJ`) and
/// accepted only when it lowers the cost, until the remaining step is
/// below `DRIFT_SE_TOL` standard errors, or predicted from the last two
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
/// [`fit`](crate::fit()) and [`fit`](crate::fit()); when a chord step does not lower the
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
        let inputs =
            crate::calibrate::fit::options::covariate_inputs(&samples, &options.covariates)?;
        for c in &inputs {
            c.spec.validate(&options.model)?;
        }
        let mut report = fit_covariates((m, f, weights), &inputs, options, options.force)?;
        if let Some(method) = options.se {
            let columns: Vec<(CovariateSpec, &[f64])> =
                inputs.iter().map(|c| (c.spec, c.values)).collect();
            let has_time = inputs.iter().any(|c| c.spec.kind == CovariateKind::Time);
            let time_series = crate::calibrate::uncertainty::method::is_time_series(m, has_time);
            crate::calibrate::uncertainty::attach_drift(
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
        let time_series = method == crate::calibrate::uncertainty::method::SeMethod::Auto
            && crate::calibrate::uncertainty::method::is_time_series(m, false);
        crate::calibrate::uncertainty::attach_static(
            &mut report,
            (m, f, weights),
            method,
            time_series,
        );
    }
    Ok(report)
}
