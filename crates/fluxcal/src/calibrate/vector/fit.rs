//! The vector fit: the affine start, the continuation of orders, the warm
//! start for large N, the drift stage and the standard errors.

use crate::calibrate::fit::drift::{check_inflation, drift_columns, plain_covariates};
use crate::calibrate::fit::options::{
    CovariateInput, DirectionSpread, DriftFit, FitOptions, FitReport, Stage, COLLAPSE_SAMPLES,
    WARM_START_ABOVE, WARM_START_SAMPLES,
};
use crate::calibrate::fit::stages;
use crate::calibrate::fit::stages::covariance_of;
use crate::calibrate::problem::scores::Scores;
use crate::calibrate::uncertainty::method::SeMethod;
use crate::calibrate::vector::fused::{Fused, LastStage, WithFused};
use crate::calibrate::vector::problem::{VectorFit, VectorProblem, VectorRms, VectorSummary};
use crate::calibrate::vector::sinks::Want;
use crate::error::{Error, Result};
use crate::model::alignment::{angles_of, Alignment};
use crate::model::covariate::{DriftModel, MAX_COVARIATES};
use crate::model::{norm, Basis, BasisModel, ModelSpec, Params};
use crate::numeric::accumulate::{chunked, subsample, subsample_indices};
use crate::samples::SampleView;
use crate::solve::lm::{
    levenberg_marquardt, LmOptions, LmReport, Problem, Termination, WARM_DAMPING, WARM_SE_TOL,
};
use crate::solve::quadric::decompose;
use nalgebra::Matrix3;

/// The affine least-squares fit `B_ref ≈ M (m - e)`: `M` (row-major) and
/// `e`, from the readings and the reference centred on their means.
pub fn affine_fit(m: &[[f64; 3]], b_ref: &[[f64; 3]]) -> Result<([[f64; 3]; 3], [f64; 3])> {
    let n = m.len() as f64;
    let sums = chunked(
        m,
        || [0.0; 6],
        |acc, start, chunk| {
            for (j, x) in chunk.iter().enumerate() {
                let b = b_ref[start + j];
                for a in 0..3 {
                    acc[a] += x[a];
                    acc[3 + a] += b[a];
                }
            }
        },
        |a, b| (0..6).for_each(|i| a[i] += b[i]),
    );
    let mm = [sums[0] / n, sums[1] / n, sums[2] / n];
    let mb = [sums[3] / n, sums[4] / n, sums[5] / n];
    // Σ x xᵀ and Σ x bᵀ of the centred values.
    let moments = chunked(
        m,
        || [0.0; 18],
        |acc, start, chunk| {
            for (j, x) in chunk.iter().enumerate() {
                let b = b_ref[start + j];
                let xc = [x[0] - mm[0], x[1] - mm[1], x[2] - mm[2]];
                let bc = [b[0] - mb[0], b[1] - mb[1], b[2] - mb[2]];
                for i in 0..3 {
                    for l in 0..3 {
                        acc[3 * i + l] += xc[i] * xc[l];
                        acc[9 + 3 * i + l] += xc[i] * bc[l];
                    }
                }
            }
        },
        |a, b| (0..18).for_each(|i| a[i] += b[i]),
    );
    let xx = Matrix3::from_fn(|i, l| moments[3 * i + l]);
    let xb = Matrix3::from_fn(|i, l| moments[9 + 3 * i + l]);
    let singular = || {
        Error::InvalidData(
            "the readings do not span three dimensions: an affine map to the reference vectors is not determined (the field was stepped along too few directions)".into(),
        )
    };
    // xx Mᵀ = xb.
    let mt = xx.cholesky().ok_or_else(singular)?.solve(&xb);
    let mat = mt.transpose();
    let inv = mat.try_inverse().ok_or_else(singular)?;
    let off = inv * nalgebra::Vector3::new(mb[0], mb[1], mb[2]);
    let e = [mm[0] - off[0], mm[1] - off[1], mm[2] - off[2]];
    Ok(([0, 1, 2].map(|i| [0, 1, 2].map(|l| mat[(i, l)])), e))
}

/// The start of [`fit_vector`] for `spec`'s order-0 model: the linear
/// parameters of the affine fit (see the module documentation) projected
/// on the structure, and the rotation nearest to `M (T diag(k))⁻¹`.
pub fn vector_start(
    m: &[[f64; 3]],
    b_ref: &[[f64; 3]],
    spec: ModelSpec,
) -> Result<(Params, [f64; 3])> {
    let (mat, e) = affine_fit(m, b_ref)?;
    let mm = Matrix3::from_fn(|i, l| mat[i][l]);
    if mm.determinant() <= 0.0 {
        return Err(Error::InvalidData(format!(
            "the affine map from the readings to the reference vectors has determinant {:.3e} <= 0: the sensor's and the reference's axes form frames of opposite handedness (an axis flipped or two swapped); check the order and signs of the columns",
            mm.determinant()
        )));
    }
    let s = mm.transpose() * mm;
    let (k, [a, b, g]) = decompose([0, 1, 2].map(|i| [0, 1, 2].map(|l| s[(i, l)])))?;
    let linear = Params {
        k: k.map(|ki| vec![ki]),
        alpha_deg: a.to_degrees(),
        beta_deg: b.to_degrees(),
        gamma_deg: g.to_degrees(),
        offset: e,
    };
    // Project on the structure (angles dropped, a common scale for `offset`).
    let unit = Basis {
        center: [0.0; 3],
        radius: 1.0,
        f_scale: 1.0,
    };
    let order0 = BasisModel {
        spec: spec.capped(0),
        basis: unit,
    };
    let start = order0.to_params(&order0.from_params(&linear));
    // T diag(k) of the projected parameters: its columns are the images of
    // unit steps of (m - e) on each axis.
    let ap = start.applier();
    let cols = [0, 1, 2].map(|i| {
        let mut x = start.offset;
        x[i] += 1.0;
        ap.apply(x)
    });
    let a_mat = Matrix3::from_fn(|r, c| cols[c][r]);
    let a_inv = a_mat
        .try_inverse()
        .ok_or_else(|| Error::Numerical("the start's scale factors are singular".into()))?;
    let svd = (mm * a_inv).svd(true, true);
    let (u, vt) = (svd.u.expect("u asked"), svd.v_t.expect("v asked"));
    let rot = u * vt;
    let r = [0, 1, 2].map(|i| [0, 1, 2].map(|l| rot[(i, l)]));
    Ok((start, angles_of(&r)))
}

/// `method` as [`crate::calibrate::uncertainty::dependent`] resolves it for `n` samples and
/// `np` parameters (`Auto`: the jackknife for a time series, HAC when it
/// is too short for `crate::calibrate::uncertainty::method::MIN_AUTO_BLOCKS` blocks, iid
/// otherwise): which sums a fit's last pass forms.
pub(crate) fn resolved(method: SeMethod, time_series: bool, n: usize, np: usize) -> SeMethod {
    let few_blocks = crate::calibrate::uncertainty::method::jackknife_blocks(n, np)
        < crate::calibrate::uncertainty::method::MIN_AUTO_BLOCKS;
    match method {
        SeMethod::Auto if time_series && few_blocks => SeMethod::Hac,
        SeMethod::Auto if time_series => SeMethod::Jackknife,
        SeMethod::Auto => SeMethod::Iid,
        method => method,
    }
}

/// Checks the inputs of a vector fit, and sums the squares of the raw
/// readings' differences from the reference (the "before" figures of
/// [`VectorRms`]: `m - B_ref` per component and `|m| - F`) in the same
/// pass.
pub(crate) fn check(
    m: &[[f64; 3]],
    f: &[f64],
    b_ref: &[[f64; 3]],
    n_params: usize,
) -> Result<[f64; 4]> {
    if b_ref.len() != m.len() || f.len() != m.len() {
        return Err(Error::InvalidData(format!(
            "{} readings, {} reference vectors and {} reference magnitudes: one of each per sample",
            m.len(),
            b_ref.len(),
            f.len()
        )));
    }
    // The last sum is NaN when a reading or reference value is not
    // finite (`x · 0`): then the sample is looked for.
    let sums = chunked(
        m,
        || [0.0; 5],
        |acc, start, chunk| {
            for (x, (b, fk)) in chunk.iter().zip(b_ref[start..].iter().zip(&f[start..])) {
                for a in 0..3 {
                    acc[a] += (x[a] - b[a]).powi(2);
                    acc[4] += x[a] * 0.0 + b[a] * 0.0;
                }
                acc[3] += (norm(*x) - fk).powi(2);
            }
        },
        |a, b| (0..5).for_each(|i| a[i] += b[i]),
    );
    let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
    if !sums[4].is_finite() {
        if let Some(k) = b_ref.iter().position(|b| !finite(b)) {
            return Err(Error::InvalidData(format!(
                "reference vector {} (sample {}) is not finite: {:?}",
                k + 1,
                k + 1,
                b_ref[k]
            )));
        }
        if let Some(k) = m.iter().position(|x| !finite(x)) {
            return Err(Error::InvalidData(format!(
                "reading {} (sample {}) is not finite: {:?}",
                k + 1,
                k + 1,
                m[k]
            )));
        }
    }
    // Three residuals per sample, but the affine start needs 4 samples and
    // at least as many residuals as parameters plus one for the figures.
    if m.len() < 4 || 3 * m.len() <= n_params {
        return Err(Error::InvalidData(format!(
            "{} samples cannot determine the {n_params} parameters of a vector-reference fit (3 residuals per sample, at least 4 samples)",
            m.len()
        )));
    }
    Ok([sums[0], sums[1], sums[2], sums[3]])
}

/// One LM stage of `problem` from `p0`, and its [`Stage`] entry (vector
/// RMS); with `want` (a static model's last stage), its passes also form
/// those sums, returned when they are those at the stage's optimum
/// ([`LastStage`]).
pub(crate) fn stage(
    problem: &VectorProblem<'_>,
    p0: &[f64],
    lm: &LmOptions,
    name: String,
    want: Option<Want<'_>>,
) -> (LmReport, Stage, Option<Fused>) {
    let static_model = problem.model.n_params() == problem.model.n_static();
    let (report, fused) = match want.filter(|_| static_model) {
        Some(want) => {
            let last = LastStage {
                problem: *problem,
                want,
                passes: 0.into(),
                all: false.into(),
                kept: std::sync::Mutex::new(None),
            };
            let report = levenberg_marquardt(&last, p0, lm);
            let fused = last.into_fused_at(&report.params);
            (report, fused)
        }
        None => (levenberg_marquardt(problem, p0, lm), None),
    };
    let dof = (problem.m.len().max(2) - 1) as f64;
    let stage = Stage {
        model: name,
        samples: problem.m.len(),
        rms: problem.model.base.basis.f_scale * (report.cost / dof).sqrt(),
        iterations: report.iterations,
        termination: Some(report.termination),
    };
    (report, stage, fused)
}

/// The outcome of [`continuation`].
pub(crate) struct Continued {
    pub(crate) basis: Basis,
    /// The requested model.
    pub(crate) model: BasisModel,
    /// Its parameters at the optimum: calibration, then the angles.
    pub(crate) p: Vec<f64>,
    pub(crate) last: LmReport,
    pub(crate) stages: Vec<Stage>,
    /// The affine start's offsets (the centre of the raw directions).
    pub(crate) center: [f64; 3],
    /// The order-0 model's optimum (parameters, then the angles).
    pub(crate) order0: (BasisModel, Vec<f64>),
    /// The sums `want` asked of the last stage, at `p`.
    pub(crate) fused: Option<Fused>,
}

/// The static fit: the affine start, then the continuation of orders on
/// `(m, b_ref)`; with `want`, the last stage's passes form those sums
/// ([`stage`]).
pub(crate) fn continuation(
    m: &[[f64; 3]],
    b_ref: &[[f64; 3]],
    spec: ModelSpec,
    lm: &LmOptions,
    want: Option<Want<'_>>,
) -> Result<Continued> {
    let (start, angles) = vector_start(m, b_ref, spec)?;
    let basis = {
        let n = m.len() as f64;
        let e = start.offset;
        let r2: f64 = m
            .iter()
            .map(|x| (0..3).map(|i| (x[i] - e[i]).powi(2)).sum::<f64>())
            .sum();
        let b2: f64 = b_ref
            .iter()
            .map(|b| b.iter().map(|v| v * v).sum::<f64>())
            .sum();
        Basis {
            center: e,
            radius: (r2 / n).sqrt(),
            f_scale: (b2 / n).sqrt(),
        }
    };
    let none = [None; MAX_COVARIATES];
    let problem_of = |model: BasisModel| -> Result<VectorProblem<'_>> {
        Ok(VectorProblem {
            model: DriftModel::new(model, &[])?,
            m,
            b_ref,
            covariates: none,
        })
    };
    let order0 = BasisModel {
        spec: spec.capped(0),
        basis,
    };
    let mut p0 = order0.from_params(&start);
    p0.extend(angles);
    let dof = (m.len() - 1) as f64;
    let start_cost = problem_of(order0)?.cost(&p0);
    let mut stages = vec![Stage {
        model: "vector-affine".into(),
        samples: m.len(),
        rms: basis.f_scale * (start_cost / dof).sqrt(),
        iterations: 0,
        termination: None,
    }];
    let promote = |from, to, p: &[f64]| promote(from, to, p, 0);
    let c = stages::continuation(spec, order0, p0, promote, |model, p, last| {
        let problem = problem_of(model)?;
        // The requested model's stage (the last) forms the sums of `want`.
        let want = want.filter(|_| last);
        let name = format!("vector:{}", model.spec);
        let (report, st, sums) = stage(&problem, &p, lm, name, want);
        stages.push(st);
        Ok((report, sums))
    })?;
    Ok(Continued {
        basis,
        model: c.model,
        p: c.p,
        last: c.last,
        stages,
        center: start.offset,
        order0: c.order0,
        fused: c.extra,
    })
}

/// Parameters `p` of `from` (static, then `n_drift` drift terms, then the
/// angles) as parameters of `to`, a model of the same structure and basis
/// with orders at least as high: the new coefficients at zero, the drift
/// terms and angles kept.
pub(crate) fn promote(from: BasisModel, to: BasisModel, p: &[f64], n_drift: usize) -> Vec<f64> {
    let ns = from.spec.n_params();
    let mut out = to.from_params(&from.to_params(&p[..ns]));
    out.extend_from_slice(&p[ns..ns + n_drift + 3]);
    out
}

/// Fits a calibration and its alignment to the vector reference `b_ref`
/// (see the module documentation); `f` is the scalar reference the scalar
/// RMS figures are measured against (e.g. `|B_ref|`), `frame` names the
/// reference columns. With `covariates`, their drift terms are added as a
/// last stage on all samples, with the checks of
/// [`crate::fit()`] (refused unless `force`).
///
/// Above `WARM_START_ABOVE` samples (and `options.warm_start`) the start
/// and the continuation run on a [`subsample`] of about
/// `WARM_START_SAMPLES`, and one LM stage of the requested model refines
/// the result on all samples, as in the scalar fit.
///
/// Its standard errors are the independent-residual (iid) ones, as
/// [`crate::calibrate::fit::fit`]'s; [`crate::calibrate::select::calibrate`]
/// reports those of its [`SeMethod`] ([`crate::calibrate::uncertainty`]).
pub fn fit_vector(
    samples: SampleView<'_>,
    covariates: &[CovariateInput<'_>],
    options: &FitOptions,
) -> Result<VectorFit> {
    fit_vector_se(samples, covariates, options, None)
}

/// [`fit_vector`] with the standard errors of `se = (method, time_series)`
/// (`Auto` resolved with `time_series`, as
/// [`crate::calibrate::uncertainty`] does for a scalar fit): the
/// covariance of all parameters, alignment angles included, is that
/// method's, from the per-sample scores `J̃_kᵀ ρ_k` (the 3 × P Jacobian of
/// sample `k` times its 3 residuals) for the HAC sandwich, with the last
/// LM stage's `J̃ᵀJ̃` as its bread, or from the delete-one-block jackknife
/// of the vector problem (each block's one-step refit from the full fit,
/// the three residuals of a sample staying together); the report's
/// [`FitReport::se`] records it with the iid figures of the calibration
/// parameters, [`Alignment::iid_std_errors_deg`] those of the angles.
pub(crate) fn fit_vector_se(
    samples: SampleView<'_>,
    covariates: &[CovariateInput<'_>],
    options: &FitOptions,
    se: Option<(SeMethod, bool)>,
) -> Result<VectorFit> {
    let (m, f, force) = (samples.m, samples.f, options.force);
    let reference = samples.reference.ok_or_else(|| {
        Error::option(
            "reference",
            "a vector fit needs the samples' vector reference",
        )
    })?;
    let (b_ref, frame) = (&reference.values[..], &reference.columns);
    let spec = options.model;
    spec.validate()?;
    options.lm.validate()?;
    let before = check(m, f, b_ref, spec.n_params() + 3)?;
    let none = [None; MAX_COVARIATES];
    // A static fit's last stage forms the sums of the RMS figures and of
    // the standard errors asked for in its own passes.
    let np = spec.n_params() + 3;
    let method = se.map(|(method, time_series)| resolved(method, time_series, m.len(), np));
    let want = covariates.is_empty().then(|| Want {
        f,
        all: false,
        probe: false,
        // The HAC sums only on a long log (blocks of more samples than
        // the first pass takes): with blocks of 1–2 samples their feature
        // form (3 L values a block, mapped to the scores at the end) costs
        // more than the sandwich's own pass.
        hac: (method == Some(SeMethod::Hac))
            .then(|| crate::calibrate::uncertainty::method::hac_runs(m.len()))
            .filter(|(block, take)| take < block),
        blocks: (method == Some(SeMethod::Jackknife))
            .then(|| crate::calibrate::uncertainty::method::jackknife_blocks(m.len(), np)),
    });
    let (basis, model, mut p, mut last, mut stages, center, order0, fused) =
        if options.warm_start && m.len() > WARM_START_ABOVE {
            let idx: Vec<usize> = subsample_indices(m.len(), WARM_START_SAMPLES).collect();
            let sm: Vec<[f64; 3]> = idx.iter().map(|&i| m[i]).collect();
            let sb: Vec<[f64; 3]> = idx.iter().map(|&i| b_ref[i]).collect();
            let Continued {
                basis,
                model,
                p,
                stages,
                center,
                order0,
                ..
            } = continuation(&sm, &sb, spec, &options.lm, None)?;
            let lm = LmOptions {
                initial_damping: options.lm.initial_damping.min(WARM_DAMPING),
                trial_normal_equations: true,
                se_tol: options.lm.se_tol.max(WARM_SE_TOL),
                ..options.lm
            };
            let problem = VectorProblem {
                model: DriftModel::new(model, &[])?,
                m,
                b_ref,
                covariates: none,
            };
            let (last, st, fused) = stage(&problem, &p, &lm, format!("vector:{spec}"), want);
            let mut stages = stages;
            stages.push(st);
            let p = last.params.clone();
            (basis, model, p, last, stages, center, order0, fused)
        } else {
            let c = continuation(m, b_ref, spec, &options.lm, want)?;
            let fused = c.fused;
            (
                c.basis, c.model, c.p, c.last, c.stages, c.center, c.order0, fused,
            )
        };
    let static_rms = stages.last().expect("stages").rms;
    let mut drift = DriftModel::new(model, &[])?;
    let mut columns = none;
    if !covariates.is_empty() {
        let (bases, cols) = drift_columns(m.len(), covariates, force)?;
        columns = cols;
        drift = DriftModel::new(model, &bases)?;
        // A continuation of its own: the drift terms start at zero on the
        // order-0 optimum, and the orders rise with them (a static optimum
        // of a high order, distorted by the drift, is a poor start).
        let (base0, p_order0) = order0;
        let terms = drift.n_params() - drift.n_static();
        let mut current = base0;
        let mut q = p_order0[..base0.spec.n_params()].to_vec();
        q.resize(base0.spec.n_params() + terms, 0.0);
        q.extend_from_slice(&p_order0[base0.spec.n_params()..]);
        let suffix = covariates
            .iter()
            .map(|c| format!("{}{}", c.spec.kind.symbol(), c.spec.order))
            .collect::<Vec<_>>()
            .join("+");
        let max_order = spec.orders.iter().copied().max().unwrap_or(0);
        for order in 0..=max_order {
            let stage_spec = spec.capped(order);
            if order > 0 && stage_spec == current.spec {
                continue;
            }
            let next = BasisModel {
                spec: stage_spec,
                basis,
            };
            q = promote(current, next, &q, terms);
            current = next;
            let problem = VectorProblem {
                model: DriftModel::new(current, &bases)?,
                m,
                b_ref,
                covariates: columns,
            };
            let (report, st, _) = stage(
                &problem,
                &q,
                &options.lm,
                format!("vector:{stage_spec}+{suffix}"),
                None,
            );
            stages.push(st);
            q = report.params.clone();
            last = report;
        }
        p = q;
    }
    let problem = VectorProblem {
        model: drift,
        m,
        b_ref,
        covariates: columns,
    };
    let nd = drift.n_params();
    let n = nd + 3;
    // Covariance of all parameters: the calibration block in plain units,
    // the angles in degrees; 3N residuals.
    let gd = drift.paper_jacobian(&p[..nd]);
    let mut g = vec![0.0; n * n];
    for i in 0..nd {
        g[i * n..i * n + nd].copy_from_slice(&gd[i * nd..(i + 1) * nd]);
    }
    for a in nd..n {
        g[a * n + a] = 180.0 / std::f64::consts::PI;
    }
    let cov = covariance_of(&g, &last, 3 * m.len());
    // The sums of the last pass, when it was at `p` (a static fit's).
    let mut fused = fused.filter(|fused| fused.p == p);
    let figures = fused.as_ref().map(|fused| fused.figures);
    let first = fused.as_mut().and_then(|fused| fused.first.take());
    let with_fused = fused.map(|fused| WithFused {
        problem: &problem,
        fused,
    });
    let scores: &dyn Scores = match &with_fused {
        Some(view) => view,
        None => &problem,
    };
    // The reported covariance: `se`'s method, the iid one beside it.
    let mut se_summary = None;
    let mut iid_angle_se = None;
    let cov = match (cov, se) {
        (Some((iid_se, iid_flat, vif)), Some((method, time_series))) => {
            let (reported, mut summary) = crate::calibrate::uncertainty::dependent(
                scores,
                &p,
                &g,
                (Some(&last.normal.jtj), first),
                (&iid_se, &iid_flat),
                method,
                time_series,
            );
            summary.iid_std_errors.truncate(nd);
            summary.iid_covariance = (0..nd)
                .flat_map(|i| (0..nd).map(move |j| (i, j)))
                .map(|(i, j)| iid_flat[i * n + j])
                .collect();
            se_summary = Some(summary);
            match reported {
                Some((se, flat)) => {
                    iid_angle_se = Some([iid_se[nd], iid_se[nd + 1], iid_se[nd + 2]]);
                    Some((se, flat, vif))
                }
                None => Some((iid_se, iid_flat, vif)),
            }
        }
        (cov, _) => cov,
    };
    let ns = model.spec.n_params();
    let drift_fit = if covariates.is_empty() {
        None
    } else {
        let inflation: Vec<f64> = match &cov {
            Some((_, _, vif)) => vif[ns..nd].to_vec(),
            None => vec![f64::INFINITY; nd - ns],
        };
        check_inflation(&drift, &inflation, covariates, force)?;
        let (_, groups) = drift.to_plain(&p[..nd]);
        let se_groups = cov
            .as_ref()
            .map(|(se, _, _)| drift.group_values(&se[ns..nd]));
        Some(DriftFit {
            covariates: plain_covariates(covariates, groups, se_groups),
            static_rms,
            inflation,
            bases: drift.covariates.iter().flatten().map(|(_, b)| *b).collect(),
        })
    };
    let params = model.to_params(&p[..ns]);
    params.validate().map_err(|e| {
        Error::Numerical(format!(
            "the vector fit did not give usable parameters: {e}"
        ))
    })?;
    let after = figures.unwrap_or_else(|| problem.figures(&p, f));
    let dof = (m.len() - 1) as f64;
    let rms = |s: f64| (s / dof).sqrt();
    let figures = VectorRms {
        rms_vector_before: rms(before[0] + before[1] + before[2]),
        rms_vector_after: rms(after[0] + after[1] + after[2]),
        rms_components_before: [0, 1, 2].map(|a| rms(before[a])),
        rms_components_after: [0, 1, 2].map(|a| rms(after[a])),
        rms_scalar_before: rms(before[3]),
        rms_scalar_after: rms(after[3]),
    };
    let angles = [p[nd], p[nd + 1], p[nd + 2]].map(f64::to_degrees);
    let (std_errors, covariance, angle_se) = match &cov {
        Some((se, flat, _)) => (
            Some(se[..nd].to_vec()),
            Some(
                (0..nd)
                    .flat_map(|i| (0..nd).map(move |j| flat[i * n + j]))
                    .collect::<Vec<f64>>(),
            ),
            Some([se[nd], se[nd + 1], se[nd + 2]]),
        ),
        None => (None, None, None),
    };
    let directions = DirectionSpread::measure(&params, center, &subsample(m, COLLAPSE_SAMPLES));
    let termination: Termination = last.termination;
    let report = FitReport {
        model: spec,
        params,
        n: m.len(),
        rms_before: figures.rms_scalar_before,
        rms_after: figures.rms_scalar_after,
        termination,
        iterations: stages.iter().map(|s| s.iterations).sum(),
        stages,
        param_names: drift.param_names(),
        std_errors,
        covariance,
        basis,
        internal: p[..nd].to_vec(),
        directions,
        drift: drift_fit,
        se: se_summary,
        // The bread of all parameters, alignment included, was used above.
        jtj: None,
        scores: None,
    };
    Ok(VectorFit {
        report,
        summary: VectorSummary {
            alignment: Alignment {
                angles_deg: angles,
                std_errors_deg: angle_se,
                iid_std_errors_deg: iid_angle_se,
                frame: frame.clone(),
            },
            rms: figures,
        },
    })
}
