//! The drift stage after a static fit: the covariates described and
//! checked, the drift model, its LM stage on all samples and its report
//! (covariance, collinearity refusal).

use crate::calibrate::fit::options::{
    CovariateInput, Data, DriftFit, FitOptions, FitReport, Stage, MAX_DRIFT_INFLATION,
    MIN_TEMPERATURE_SPAN,
};
use crate::calibrate::fit::scalar::used;
use crate::calibrate::fit::stages::covariance_of;
use crate::calibrate::problem::drift::{DriftFuse, DriftProblem, DriftSums, FusedDrift};
use crate::calibrate::problem::scores::FusedSums;
use crate::calibrate::uncertainty::method::SeMethod;
use crate::error::{Error, Result};
use crate::model::covariate::{
    Covariate, CovariateBasis, CovariateKind, CovariateSpec, DriftModel, MAX_COVARIATES,
};
use crate::model::BasisModel;
use crate::solve::lm::{levenberg_marquardt, LmReport};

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
pub(crate) struct Described {
    pub(crate) bases: Vec<(CovariateSpec, CovariateBasis)>,
    pub(crate) ranges: Vec<[f64; 2]>,
}

/// Checks the covariate columns (length; unless `force`, span and
/// distinct values) and describes them.
pub(crate) fn describe_covariates(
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
pub(crate) fn columns<'a>(
    covariates: &[CovariateInput<'a>],
) -> [Option<&'a [f64]>; MAX_COVARIATES] {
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
pub(crate) fn drift_from_static(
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
/// passes for `se` (`Auto` resolved as [`crate::calibrate::uncertainty::attach`]
/// resolves it): the jackknife's per-block normal equations, or the HAC
/// sums; `None` for iid, without `se` or with weights (whose standard
/// errors the caller computes with the final weights).
pub(crate) fn drift_fuse(
    se: Option<SeMethod>,
    (m, _, weights): Data<'_>,
    covariates: &[CovariateInput<'_>],
    model: &DriftModel,
) -> Option<DriftFuse> {
    let method = se.filter(|_| weights.is_none())?;
    let (n, np) = (m.len(), model.n_params());
    let has_time = covariates
        .iter()
        .any(|c| c.spec.kind == CovariateKind::Time);
    let time_series = method == SeMethod::Auto
        && crate::calibrate::uncertainty::method::is_time_series(m, has_time);
    match crate::calibrate::uncertainty::method::resolve(method, time_series, n, np) {
        SeMethod::Hac => Some(DriftFuse {
            spans: vec![(0, n)],
            hac: Some(crate::calibrate::uncertainty::method::hac_runs(n)),
        }),
        SeMethod::Jackknife => Some(DriftFuse {
            spans: crate::calibrate::uncertainty::method::jackknife_bounds(n, np),
            hac: None,
        }),
        _ => None,
    }
}

/// The standard errors' sums of a drift stage's pass for the report.
pub(crate) fn fused_sums(sums: DriftSums) -> FusedSums {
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
pub(crate) fn drift_report(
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
pub(crate) const DRIFT_SE_TOL: f64 = 1e-4;

/// Most chord steps of the all-sample drift stage of [`fit`]
/// before it hands over to LM.
pub(crate) const MAX_CHORD_STEPS: usize = 6;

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
pub(crate) fn median_of(values: &[f64]) -> f64 {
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
