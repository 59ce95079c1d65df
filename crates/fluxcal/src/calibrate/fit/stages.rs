//! The stages of a static fit: one LM stage, the continuation of orders
//! from the ellipsoid, the warm start on a subsample for large N, and the
//! covariance of the last stage.

use crate::calibrate::checks::Sums;
use crate::calibrate::fit::options::{Data, FitOptions, FitProgress, Stage, WARM_START_SAMPLES};
use crate::calibrate::fit::starts::{basis_from_start, StartKind};
use crate::calibrate::problem::scalar::ScalarProblem;
use crate::error::Result;
use crate::model::{metrics, Basis, BasisModel, ModelSpec, Params};
use crate::numeric::accumulate::{subsample_indices, NormalEquations};
use crate::solve::lm::{
    levenberg_marquardt_with_progress, lm_from, LmOptions, LmReport, Problem, WARM_DAMPING,
    WARM_SE_TOL,
};
use nalgebra::{DMatrix, DVector};

/// The optimum of a fit before its report: the basis, the final model, its
/// internal parameters, the last LM report (for the covariance), the
/// stages that led there and the optimum of the continuation's order-0
/// stage (in a warm start, the subsample's: the centre of the all-sample
/// basis).
pub(crate) struct Solved {
    pub(crate) basis: Basis,
    /// The ellipsoid's centre (of the subsample in a warm start): the
    /// centre of the raw directions in [`DirectionSpread`], which LM
    /// stages cannot drag along a poorly determined direction.
    pub(crate) ellipsoid_center: [f64; 3],
    pub(crate) order0: Params,
    pub(crate) model: BasisModel,
    pub(crate) p: Vec<f64>,
    pub(crate) last: LmReport,
    pub(crate) stages: Vec<Stage>,
}

/// Where an LM stage starts: a point, or a point whose normal equations
/// are already known.
pub(crate) enum Start {
    At(Vec<f64>),
    Known(Vec<f64>, NormalEquations),
}

/// The HAC sums of blocks `bt` asked of a fit's last stage
/// ([`FitOptions::se`]) and, once it ran, the point and sums it kept.
pub(crate) struct FusedScores {
    pub(crate) bt: (usize, usize),
    pub(crate) kept: Option<(Vec<f64>, crate::calibrate::problem::scores::ScoreBlocks)>,
}

/// One LM stage of `model` on `(m, f, weights)` from `start`, and its
/// [`Stage`] entry; with `hac`, its passes after the start's also form the
/// HAC sums, kept in `hac` when they are those at the stage's optimum
/// ([`crate::calibrate::problem::scalar::ScoredProblem`]).
pub(crate) fn lm_stage(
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
            let scored = crate::calibrate::problem::scalar::ScoredProblem::new(problem, hac.bt);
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
pub(crate) fn from_ellipsoid(
    data: Data<'_>,
    options: &FitOptions,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<Solved> {
    let (m, f, weights) = data;
    let spec = options.model;
    // The quadric when it is an ellipsoid, otherwise the best of the
    // further starts after a short LM of the order-0 model (see
    // `starts`): its stage is named after the start that won.
    let chosen = crate::calibrate::fit::starts::choose(m, f, weights, spec.capped(0))?;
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
    let order0 = BasisModel {
        spec: spec.capped(0),
        basis,
    };
    let p0 = order0.from_params(&start);
    let promote = |from: BasisModel, to: BasisModel, p: &[f64]| to.from_params(&from.to_params(p));
    let c = continuation(spec, order0, p0, promote, |model, p, _| {
        let (report, stage) = lm_stage(model, data, Start::At(p), &options.lm, progress, None);
        stages.push(stage);
        Ok((report, ()))
    })?;
    Ok(Solved {
        basis,
        ellipsoid_center: start.offset,
        order0: c.order0.0.to_params(&c.order0.1),
        model: c.model,
        p: c.p,
        last: c.last,
        stages,
    })
}

/// The outcome of [`continuation`]: the requested model, its parameters
/// at the optimum and the last stage's LM report and extra result, and the
/// order-0 model with its optimum.
pub(crate) struct Continued<T> {
    pub(crate) model: BasisModel,
    pub(crate) p: Vec<f64>,
    pub(crate) last: LmReport,
    pub(crate) extra: T,
    pub(crate) order0: (BasisModel, Vec<f64>),
}

/// The continuation of orders, for the scalar and the vector fit: from
/// `p0` of the order-0 model `order0` (the structure of `spec` at order
/// 0), orders 1, 2, 3 with each axis capped at its own order, each stage
/// from the previous optimum (`promote`d: the new coefficients at zero),
/// so that the cost can only fall from one order to the next. `stage`
/// runs one stage of a model from a point (`true` for the requested
/// model's, the last) and returns its LM report and an extra result.
pub(crate) fn continuation<T>(
    spec: ModelSpec,
    order0: BasisModel,
    p0: Vec<f64>,
    promote: impl Fn(BasisModel, BasisModel, &[f64]) -> Vec<f64>,
    mut stage: impl FnMut(BasisModel, Vec<f64>, bool) -> Result<(LmReport, T)>,
) -> Result<Continued<T>> {
    let max_order = spec.orders.iter().copied().max().unwrap_or(0);
    let mut current = order0;
    let mut p = p0;
    let mut last = None;
    let mut first = None;
    for order in 0..=max_order {
        let stage_spec = spec.capped(order);
        if order > 0 && stage_spec == current.spec {
            continue;
        }
        let next = BasisModel {
            spec: stage_spec,
            basis: current.basis,
        };
        p = promote(current, next, &p);
        current = next;
        let (report, extra) = stage(current, p.clone(), order == max_order)?;
        p = report.params.clone();
        last = Some((report, extra));
        first.get_or_insert_with(|| (current, p.clone()));
    }
    let (last, extra) = last.expect("at least one stage runs");
    Ok(Continued {
        model: current,
        p,
        last,
        extra,
        order0: first.expect("at least one stage runs"),
    })
}

/// The warm-started fit of [`fit`] for large N (with `hac`, its last
/// stage forms the HAC sums, see [`lm_stage`]).
pub(crate) fn warm_started(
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
pub(crate) fn covariance(
    model: &BasisModel,
    lm: &LmReport,
    n_samples: usize,
) -> Option<(Vec<f64>, Vec<f64>)> {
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
