//! The static fit of slices (weighted or not), and the refinement of a
//! previous optimum under new weights.

use crate::calibrate::checks::{scan_inputs, Sums};
use crate::calibrate::fit::options::{
    Data, DirectionSpread, FitOptions, FitProgress, FitReport, Stage, COLLAPSE_SAMPLES,
    WARM_START_ABOVE,
};
use crate::calibrate::fit::stages::{
    covariance, from_ellipsoid, warm_started, FusedScores, Solved,
};
use crate::calibrate::problem::scalar::{ScalarProblem, WeighedProblem, Weighing};
use crate::calibrate::problem::scores::FusedSums;
use crate::error::{Error, Result};
use crate::model::BasisModel;
use crate::numeric::accumulate::subsample;
use crate::solve::lm::{levenberg_marquardt, LmOptions, LmReport, Termination, WARM_DAMPING};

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
    let mut hac = (options.se == Some(crate::calibrate::uncertainty::method::SeMethod::Hac)
        && weights.is_none())
    .then(|| FusedScores {
        bt: crate::calibrate::uncertainty::method::hac_runs(m.len()),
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

/// Samples a fit uses: those of positive weight (a cross-validation fold
/// or a robust fit gives the rows it leaves out weight 0), all when
/// unweighted. The covariance's `σ² = Σwr²/(N - P)` counts these.
pub(crate) fn used(n: usize, weights: Option<&[f64]>) -> usize {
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
pub(crate) fn refine_lm(options: &FitOptions) -> LmOptions {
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
pub(crate) fn refined(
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
