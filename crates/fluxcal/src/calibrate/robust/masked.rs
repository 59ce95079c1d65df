//! Robust fitting at scale: Newton steps of the Huber cost and rejection
//! rounds that refine the previous optimum, then one last pass for the
//! summary.

use crate::calibrate::fit::options::{FitOptions, FitReport};
use crate::calibrate::fit::scalar::{refine_weighed, weighed_figures};
use crate::calibrate::problem::scalar::{ScalarProblem, Weighing};
use crate::calibrate::robust::options::{
    f32_down, huber_weight, too_few_in, too_few_kept, ExactWeights, Flagged, Flags, Lists,
    RobustFit, RobustOptions, RobustSummary, MAX_LISTED_DOWNWEIGHTED, MAX_LISTED_REJECTED,
};
use crate::calibrate::robust::scale::{Fitter, Rejection};
use crate::error::Result;
use crate::model::BasisModel;
use crate::solve::lm::LmOptions;
use rayon::prelude::*;

/// Huber IRLS and rejection over the whole table with weights (see the
/// module documentation), from `start`: a fit of the rows `allowed`
/// admits (all when `None`) with unit weights. `lines` name the flagged
/// samples. The summary's lists are only built when `summarize`.
pub(crate) fn fit_robust_masked(
    fitter: &Fitter<'_>,
    start: FitReport,
    allowed: Option<&[bool]>,
    lines: Option<&[u64]>,
    robust: &RobustOptions,
) -> Result<RobustFit> {
    robust.validate()?;
    fit_masked(fitter, start, allowed, lines, robust, true)
}

/// [`fit_robust_masked`], with the lists of flagged samples only when
/// `summarize` (a cross-validation fold needs only the fit).
pub(crate) fn fit_masked(
    fitter: &Fitter<'_>,
    start: FitReport,
    allowed: Option<&[bool]>,
    lines: Option<&[u64]>,
    robust: &RobustOptions,
    summarize: bool,
) -> Result<RobustFit> {
    let n = fitter.m.len();
    let admits = |i: usize| allowed.is_none_or(|a| a[i]);
    let mut kept: Vec<bool> = (0..n).into_par_iter().map(admits).collect();
    let first_stages = start.stages.clone();
    let first_iterations = start.iterations;
    let static_rms = start.drift.as_ref().map(|d| d.static_rms);
    let (mut report, fits, exact, scale) = if fitter.covariates.is_empty() {
        let (report, fits, huber_scale, scale) =
            reweigh_static(fitter, start, &mut kept, allowed, robust, summarize)?;
        // The weights of the last fit's passes: Huber's at its optimum
        // under the scale it was fitted with, 0 off the kept rows; not
        // stored, computed from the residuals where needed.
        let exact = ExactWeights::Threshold {
            scale: huber_scale,
            c: robust.huber_c,
        };
        (report, fits, exact, scale)
    } else {
        let (report, fits, weights) = reweigh_general(fitter, start, &mut kept, allowed, robust)?;
        let scale = fitter.scale(&report, &kept)?;
        (report, fits, ExactWeights::Vector(weights), scale)
    };
    // The figures of the kept samples, unweighted, as the exact path's fit
    // of the kept subset reports them.
    let n_kept = kept.par_iter().filter(|&&k| k).count();
    let (ss_after, ss_before, weights, lists) = final_pass(
        fitter, &report, &exact, &kept, &admits, lines, robust, summarize,
    )?;
    finish(FitParts {
        report: &mut report,
        first_stages,
        first_iterations,
        static_rms,
        n_kept,
        ss_after,
        ss_before,
    });
    Ok(RobustFit {
        summary: RobustSummary::of(robust, scale, fits, lists),
        report,
        kept,
        weights,
        exact,
    })
}

/// What [`final_pass`] collects over the rows: the sums of squares of
/// each chunk (by its index) and the flagged samples.
#[derive(Default)]
pub(crate) struct Tally {
    pub(crate) sums: Vec<(usize, f64, f64)>,
    pub(crate) flags: Flags,
}

impl Tally {
    /// The collections of two parts of the rows as one.
    pub(crate) fn merge(mut self, b: Tally) -> Tally {
        self.sums.extend(b.sums);
        Tally {
            sums: self.sums,
            flags: self.flags.merge(b.flags),
        }
    }
}

/// One pass over the residuals of the final fit: the kept samples' sums
/// of squares after and before calibration, and when `summarize` the
/// summary's lists (the down-weighted kept rows, the rejected admitted
/// ones) and, for a Huber fit, the single-precision weights of all rows.
/// The sums are those of the fixed chunks of `accumulate::chunked`,
/// added in order: the same bits on any number of threads.
#[allow(clippy::too_many_arguments)]
pub(crate) fn final_pass(
    fitter: &Fitter<'_>,
    report: &FitReport,
    exact: &ExactWeights,
    kept: &[bool],
    admits: &(dyn Fn(usize) -> bool + Sync),
    lines: Option<&[u64]>,
    robust: &RobustOptions,
    summarize: bool,
) -> Result<(f64, f64, Option<Vec<f32>>, Lists)> {
    use crate::numeric::accumulate::CHUNK;
    let (m, f) = (fitter.m, fitter.f);
    let huber_weights = summarize && robust.huber;
    // A static fit's residuals by the lane kernel, a chunk at a time.
    let lanes = report.drift.is_none().then(|| {
        let problem = ScalarProblem {
            model: BasisModel {
                spec: report.model,
                basis: report.basis,
            },
            m,
            f,
            weights: None,
        };
        let prep = problem.model.prepare(&report.internal);
        (problem, prep)
    });
    fitter.with_residuals(report, |res| {
        // The residuals of rows `start..start + out.len()`.
        let fill = |start: usize, chunk: &[[f64; 3]], out: &mut [f64]| match &lanes {
            Some((problem, prep)) => problem.residuals_into(prep, start, chunk, out),
            None => {
                for (j, o) in out.iter_mut().enumerate() {
                    *o = res(start + j);
                }
            }
        };
        let flag = |i: usize, residual: f64, weight: f64| Flagged {
            index: i,
            line: lines.and_then(|l| l.get(i).copied()),
            residual,
            weight,
        };
        // The sums of `chunk` (rows from `start`), writing the weights of
        // its rows into `w` when given and the flagged rows into `flags`
        // when summarizing.
        let rows =
            |start: usize, chunk: &[[f64; 3]], mut w: Option<&mut [f32]>, flags: &mut Flags| {
                let mut acc = (0.0, 0.0);
                let mut buf = [0.0; CHUNK];
                let res = &mut buf[..chunk.len()];
                fill(start, chunk, res);
                for (j, x) in chunk.iter().enumerate() {
                    let i = start + j;
                    if kept[i] {
                        let r = res[j];
                        let raw = crate::model::norm(*x) - f[i];
                        acc.0 += r * r;
                        acc.1 += raw * raw;
                        if summarize {
                            let wt = final_weight(exact, kept, i, &|| r);
                            if let Some(w) = w.as_deref_mut() {
                                w[j] = f32_down(wt);
                            }
                            if wt < 1.0 {
                                flags.down.push(flag(i, r, wt), MAX_LISTED_DOWNWEIGHTED);
                            }
                        }
                    } else if summarize && admits(i) {
                        let r = res[j];
                        let wt = final_weight(exact, kept, i, &|| r);
                        flags.rejected.push(flag(i, r, wt), MAX_LISTED_REJECTED);
                    }
                }
                acc
            };
        let mut w32: Vec<f32> = if huber_weights {
            vec![0.0; m.len()]
        } else {
            Vec::new()
        };
        let tally = |mut acc: Tally, c: usize, chunk: &[[f64; 3]], w: Option<&mut [f32]>| {
            let (a, b) = rows(c * CHUNK, chunk, w, &mut acc.flags);
            acc.sums.push((c, a, b));
            acc
        };
        let Tally { mut sums, flags } = if huber_weights {
            w32.par_chunks_mut(CHUNK)
                .zip(m.par_chunks(CHUNK))
                .enumerate()
                .fold(Tally::default, |acc, (c, (w, chunk))| {
                    tally(acc, c, chunk, Some(w))
                })
                .reduce(Tally::default, Tally::merge)
        } else {
            m.par_chunks(CHUNK)
                .enumerate()
                .fold(Tally::default, |acc, (c, chunk)| tally(acc, c, chunk, None))
                .reduce(Tally::default, Tally::merge)
        };
        sums.sort_unstable_by_key(|x| x.0);
        let (mut a, mut b) = (0.0, 0.0);
        for (_, x, y) in sums {
            a += x;
            b += y;
        }
        (a, b, huber_weights.then_some(w32), flags.lists())
    })
}

/// The final weight of row `i` (kept or not by `kept`) by `exact`; `r`
/// gives its residual, called only for a Huber weight.
pub(crate) fn final_weight(
    exact: &ExactWeights,
    kept: &[bool],
    i: usize,
    r: &dyn Fn() -> f64,
) -> f64 {
    match exact {
        ExactWeights::Vector(w) => w[i],
        ExactWeights::Threshold { scale, c } => match (kept[i], scale) {
            (false, _) => 0.0,
            (true, None) => 1.0,
            (true, Some(s)) => huber_weight(r(), *s, *c),
        },
    }
}

/// Relative change of the robust scale between two Huber refinements below
/// which the reweighting of [`reweigh_static`] stops: the optimum moves by
/// about `0.3 Δs/s` standard errors for symmetric residuals (and by at
/// most `√N Δs/s` for one-sided ones), far below the `1e-3` standard
/// errors the fit is checked against.
pub(crate) const SCALE_TOL: f64 = 1e-7;

/// `se_tol` of the Huber refinements of [`reweigh_static`], which stop
/// on it (not on the relative cost reduction): the remaining Newton step,
/// and so the distance to the Huber optimum, is below 1e-4 standard
/// errors at any N (and when LM took a step, that remaining step is taken
/// too, see [`refine_weighed`]). Newton steps converge quadratically, so
/// this costs a pass only rarely.
pub(crate) const HUBER_SE_TOL: f64 = 1e-4;

/// Huber reweighting and rejection of a static fit ([`fit_masked`]), one
/// loop: at the current fit, one pass gives the robust scale `s` (the MAD
/// of the kept rows' residuals) and, with rejection, the rows whose kept
/// state changes at `σ s` ([`Fitter::scale_and_flips`]); the new kept set
/// is then refined, warm from the current fit, under the Huber cost with
/// threshold `c s` ([`refine_weighed`], whose passes weigh each sample
/// from its current residual and take Newton steps) or by least squares
/// without Huber. It stops
/// when the kept set did not change and `s` moved by less than
/// [`SCALE_TOL`] since the fit was made (without Huber: when the kept set
/// did not change), or when a refinement left the parameters where they
/// were and the kept set unchanged (the next pass would give the same `s`
/// and no change). That is the fixed point of the exact path (a Huber
/// IRLS to convergence on every rejection subset, restarted until the
/// subset is stable): the kept rows are those within `σ s` at the fit,
/// `s` their MAD and the fit the Huber optimum at `c s` on them; a
/// rejection round costs no refinement of its own. No weight vector
/// exists during the fit: the kept rows are a mask. With `figures`, a
/// Huber fit's covariance and RMS are then made at its optimum
/// ([`weighed_figures`], one pass; a fold needs only the parameters).
/// Returns the fit, the fits run, the scale its Huber weights were
/// computed with (`None` without them) and the robust scale at the final
/// fit.
pub(crate) fn reweigh_static(
    fitter: &Fitter<'_>,
    start: FitReport,
    kept: &mut [bool],
    allowed: Option<&[bool]>,
    robust: &RobustOptions,
    figures: bool,
) -> Result<(FitReport, usize, Option<f64>, f64)> {
    let admits = |i: usize| allowed.is_none_or(|a| a[i]);
    let reject = robust.reject_sigma.map(|sigma| Rejection {
        sigma,
        admits: &admits,
    });
    let data = (fitter.m, fitter.f);
    let mut n_kept = kept.par_iter().filter(|&&k| k).count();
    // Refinements at most: Huber's reweightings, times the rejection rounds.
    let most = robust.max_iterations
        * if reject.is_some() {
            robust.max_iterations
        } else {
            1
        };
    // Huber refinements stop on the step in standard errors alone: LM's
    // relative-cost test (ftol 1e-12, a step of sqrt(1e-12 N) standard
    // errors: 3e-3 at 10^7) would stop them that far from the optimum.
    let huber_options = FitOptions {
        lm: LmOptions {
            ftol: 0.0,
            se_tol: fitter.options.lm.se_tol.max(HUBER_SE_TOL),
            ..fitter.options.lm
        },
        ..fitter.options.clone()
    };
    let mut report = start;
    let mut fits = 1;
    // The scale the current fit's Huber weights use (`None`: a least
    // squares fit).
    let mut fitted_at: Option<f64> = None;
    let (mut report, s) = loop {
        let (s, flips) = fitter.scale_and_flips(&report, kept, reject.as_ref())?;
        for &i in &flips {
            kept[i] = !kept[i];
            if kept[i] {
                n_kept += 1;
            } else {
                n_kept -= 1;
            }
        }
        if let Some(rj) = &reject {
            too_few_kept(n_kept, kept.len(), rj.sigma, report.model.n_params())?;
        }
        let usable = s > 0.0 && s.is_finite();
        let settled = !robust.huber
            || !usable
            || fitted_at.is_some_and(|prev| (s - prev).abs() <= SCALE_TOL * prev);
        if (flips.is_empty() && settled) || fits > most {
            break (report, s);
        }
        let huber = robust.huber && usable;
        let weighing = Weighing {
            mask: Some(kept),
            huber: if huber {
                robust.huber_c * s / report.basis.f_scale
            } else {
                f64::INFINITY
            },
            newton: huber,
        };
        let options = if huber {
            &huber_options
        } else {
            fitter.options
        };
        let next = refine_weighed(data, &report, options, weighing)?;
        fits += 1;
        let unmoved = next.internal == report.internal;
        report = next;
        if huber {
            fitted_at = Some(s);
        }
        if unmoved && flips.is_empty() {
            // The same residuals over the same rows: the same `s`, no flip.
            break (report, s);
        }
    };
    if let (true, Some(at)) = (figures, fitted_at) {
        // The Huber refinements took Newton steps: the covariance is made
        // at the optimum under its reweighting weights.
        let weighing = Weighing {
            mask: Some(kept),
            huber: robust.huber_c * at / report.basis.f_scale,
            newton: false,
        };
        weighed_figures(data, &mut report, weighing);
    }
    Ok((report, fits, fitted_at, s))
}

/// Huber reweighting and rejection with covariates: each reweighting a
/// refit ([`Fitter::refit`]) under a weight vector.
pub(crate) fn reweigh_general(
    fitter: &Fitter<'_>,
    start: FitReport,
    kept: &mut Vec<bool>,
    allowed: Option<&[bool]>,
    robust: &RobustOptions,
) -> Result<(FitReport, usize, Vec<f64>)> {
    let n = fitter.m.len();
    let admits = |i: usize| allowed.is_none_or(|a| a[i]);
    let mut weights: Vec<f64> = kept.par_iter().map(|&k| f64::from(u8::from(k))).collect();
    let mut report = start;
    let mut fits = 1;
    loop {
        if robust.huber {
            for _ in 0..robust.max_iterations {
                let s = fitter.scale(&report, kept)?;
                let (s, change) = fitter.with_residuals(&report, |res| {
                    if !(s > 0.0 && s.is_finite()) {
                        return (s, None);
                    }
                    let change = weights
                        .par_iter_mut()
                        .enumerate()
                        .map(|(i, w)| {
                            let new = if kept[i] {
                                huber_weight(res(i), s, robust.huber_c)
                            } else {
                                0.0
                            };
                            let d = (new - *w).abs();
                            *w = new;
                            d
                        })
                        .reduce(|| 0.0, f64::max);
                    (s, Some(change))
                })?;
                let Some(change) = change else {
                    let _ = s;
                    break;
                };
                report = fitter.refit(&report, &weights)?;
                fits += 1;
                if change < 1e-4 {
                    break;
                }
            }
        }
        let Some(sigma) = robust.reject_sigma else {
            break;
        };
        let s = fitter.scale(&report, kept)?;
        let next: Vec<bool> = fitter.with_residuals(&report, |res| {
            (0..n)
                .into_par_iter()
                .map(|i| admits(i) && res(i).abs() <= sigma * s)
                .collect()
        })?;
        too_few_in(&next, sigma, report.model.n_params())?;
        if next == *kept || fits >= robust.max_iterations * robust.max_iterations {
            break;
        }
        *kept = next;
        if !robust.huber {
            weights
                .par_iter_mut()
                .zip(&kept[..])
                .for_each(|(w, &k)| *w = f64::from(u8::from(k)));
            report = fitter.refit(&report, &weights)?;
            fits += 1;
        }
        // With Huber weights the next reweighting weighs the new kept set
        // from the current optimum: the fixed point for that set is the
        // same as from unit weights (the exact path's restart), reached
        // in fewer fits.
    }
    Ok((report, fits, weights))
}

/// The parts of a reweighted fit that [`finish`] puts into its report.
pub(crate) struct FitParts<'r> {
    pub(crate) report: &'r mut FitReport,
    pub(crate) first_stages: Vec<crate::calibrate::fit::options::Stage>,
    pub(crate) first_iterations: usize,
    pub(crate) static_rms: Option<f64>,
    pub(crate) n_kept: usize,
    pub(crate) ss_after: f64,
    pub(crate) ss_before: f64,
}

/// The kept samples' figures and the stages of a reweighted fit.
pub(crate) fn finish(parts: FitParts<'_>) {
    let report = parts.report;
    let dof = parts.n_kept.max(2) - 1;
    report.n = parts.n_kept;
    report.rms_after = (parts.ss_after / dof as f64).sqrt();
    report.rms_before = (parts.ss_before / dof as f64).sqrt();
    // The stages of the start, then the last refinement carrying the
    // iterations of all refinements.
    if let Some(mut last) = report.stages.last().cloned() {
        last.iterations = report.iterations - parts.first_iterations;
        last.samples = parts.n_kept;
        last.rms = report.rms_after;
        report.stages = parts.first_stages;
        report.stages.push(last);
    }
    if let (Some(d), Some(rms)) = (report.drift.as_mut(), parts.static_rms) {
        d.static_rms = rms;
    }
}
