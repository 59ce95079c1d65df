//! The fit with covariates: the static fit, then the drift stage, warm
//! started by chord steps on subsamples for large N.

use crate::calibrate::checks::{scan_inputs, Sums};
use crate::calibrate::fit::drift::{
    columns, describe_covariates, drift_from_static, drift_fuse, drift_report, Described,
    DRIFT_SE_TOL, MAX_CHORD_STEPS,
};
use crate::calibrate::fit::options::{
    CovariateInput, Data, DirectionSpread, FitOptions, FitReport, Stage, COLLAPSE_SAMPLES,
    WARM_START_ABOVE, WARM_START_SAMPLES,
};
use crate::calibrate::fit::scalar::fit_scanned;
use crate::calibrate::fit::stages::from_ellipsoid;
use crate::calibrate::fit::starts::basis_from_start;
use crate::calibrate::problem::drift::{DriftFuse, DriftProblem, DriftSums, FusedDrift};
use crate::calibrate::problem::scalar::ScalarProblem;
use crate::error::Result;
use crate::model::covariate::{DriftModel, MAX_COVARIATES};
use crate::model::{metrics, BasisModel};
use crate::numeric::accumulate::{subsample, subsample_indices, NormalEquations};
use crate::solve::lm::{
    levenberg_marquardt, lm_from, LmOptions, LmReport, Problem, Termination, WARM_DAMPING,
    WARM_SE_TOL,
};
use nalgebra::{DMatrix, DVector};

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
pub(crate) fn warm_drift(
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
/// remaining step is below `DRIFT_SE_TOL` standard errors (and
/// `options.lm.se_tol`), or predicted below [`CHORD_PREDICTED`] times
/// that after a step (the last step, unverified); LM from the current point when a step does not
/// lower the cost or the steps do not converge. With `fuse`, the first
/// step's pass is a normal-equations pass that also forms the standard
/// errors' sums ([`DriftProblem::fused_pass`]), returned when the stage
/// ends within [`CHORD_FUSED_SE`] standard errors of that step (on the LM
/// path, LM's own passes form them, kept at its optimum).
pub(crate) fn chord_stage(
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
pub(crate) fn chord_end(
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
pub(crate) const CHORD_FUSED_SE: f64 = 0.5;

/// A chord step of [`chord_stage`] after which the remaining step is
/// predicted below this multiple of the tolerance (`DRIFT_SE_TOL`: 2e-4
/// standard errors) ends the stage without a further gradient pass. The
/// stage then stops within about 2e-4 standard errors of the optimum
/// where a confirmed stop would be within 1e-4: far below the 1e-3
/// standard errors that results are compared at, for one gradient pass
/// less (of two or three) at 10^6 samples.
pub(crate) const CHORD_PREDICTED: f64 = 2.0;
