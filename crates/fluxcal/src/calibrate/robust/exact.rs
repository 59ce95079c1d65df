//! Robust fitting below the size threshold: every subset refitted from its
//! ellipsoid, reweighting by IRLS.

use crate::calibrate::fit::options::{FitOptions, FitReport};
use crate::calibrate::fit::scalar::fit_weighted;
use crate::calibrate::robust::options::{
    f32_down, flagged_lists, huber_weight, robust_scale, too_few_in, ExactWeights, Flagged,
    RobustFit, RobustOptions, RobustSummary,
};
use crate::error::Result;
use crate::model::metrics;

/// Largest change of any weight between two reweightings at which [`irls`]
/// stops. IRLS converges linearly, so the fit is left about this far
/// from its fixed point in relative terms; at 1e-4 the exact path of a
/// Huber fit with rejection stopped 3e-5 standard errors from the optimum
/// the at-scale path (Newton steps) reaches, at 1e-6 1e-6 (45 011
/// samples, poly3), for a few more fits of a small table.
pub(crate) const EXACT_WEIGHT_TOL: f64 = 1e-6;

/// Huber IRLS (or a plain fit when `huber` is off) on one sample set;
/// returns the fit, the final weights and the number of fits.
pub(crate) fn irls(
    m: &[[f64; 3]],
    f: &[f64],
    options: &FitOptions,
    robust: &RobustOptions,
) -> Result<(FitReport, Vec<f64>, usize)> {
    let mut weights = vec![1.0; m.len()];
    let mut report = fit_weighted(m, f, None, options)?;
    let mut fits = 1;
    if !robust.huber {
        return Ok((report, weights, fits));
    }
    for _ in 0..robust.max_iterations {
        let r = metrics::residuals(&report.params, m, f);
        let s = robust_scale(&r);
        if !(s > 0.0 && s.is_finite()) {
            break;
        }
        let new: Vec<f64> = r
            .iter()
            .map(|x| huber_weight(*x, s, robust.huber_c))
            .collect();
        let change = new
            .iter()
            .zip(&weights)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        weights = new;
        report = fit_weighted(m, f, Some(&weights), options)?;
        fits += 1;
        if change < EXACT_WEIGHT_TOL {
            break;
        }
    }
    Ok((report, weights, fits))
}

/// The exact path of [`fit_robust`]: every fit of a subset from scratch.
pub(crate) fn fit_robust_exact(
    m: &[[f64; 3]],
    f: &[f64],
    lines: Option<&[u64]>,
    options: &FitOptions,
    robust: &RobustOptions,
) -> Result<RobustFit> {
    let n = m.len();
    let mut kept: Vec<bool> = vec![true; n];
    let mut fits = 0;
    let (report, sub_weights) = loop {
        let idx: Vec<usize> = (0..n).filter(|&i| kept[i]).collect();
        let sm: Vec<[f64; 3]> = idx.iter().map(|&i| m[i]).collect();
        let sf: Vec<f64> = idx.iter().map(|&i| f[i]).collect();
        let (report, w, k) = irls(&sm, &sf, options, robust)?;
        fits += k;
        let Some(sigma) = robust.reject_sigma else {
            break (report, w);
        };
        let r = metrics::residuals(&report.params, m, f);
        let kept_r: Vec<f64> = idx.iter().map(|&i| r[i]).collect();
        let s = robust_scale(&kept_r);
        let next: Vec<bool> = r.iter().map(|x| x.abs() <= sigma * s).collect();
        too_few_in(&next, sigma, report.model.n_params())?;
        if next == kept || fits >= robust.max_iterations * robust.max_iterations {
            break (report, w);
        }
        kept = next;
    };
    let mut weights = vec![0.0; n];
    for (w, i) in sub_weights.iter().zip((0..n).filter(|&i| kept[i])) {
        weights[i] = *w;
    }
    let residuals = metrics::residuals(&report.params, m, f);
    let kept_r: Vec<f64> = (0..n).filter(|&i| kept[i]).map(|i| residuals[i]).collect();
    let flag = |i: usize| Flagged {
        index: i,
        line: lines.and_then(|l| l.get(i).copied()),
        residual: residuals[i],
        weight: weights[i],
    };
    let lists = flagged_lists(n, &kept, &|_| true, &flag, &|i| weights[i]);
    Ok(RobustFit {
        summary: RobustSummary::of(robust, robust_scale(&kept_r), fits, lists),
        report,
        weights: robust
            .huber
            .then(|| weights.iter().map(|&w| f32_down(w)).collect()),
        kept,
        exact: ExactWeights::Vector(weights),
    })
}
