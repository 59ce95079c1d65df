//! Robust fitting: Huber reweighting and rejection of outlying samples.
//!
//! A bumped sensor, a passing car or a mis-timed reference gives a few
//! samples whose residual is far beyond the noise. Least squares lets them
//! pull every parameter. Two remedies, usable together:
//!
//! - **Huber IRLS** (`--robust huber`): iteratively reweighted least squares
//!   on top of [`crate::fit()`]. With residuals `r_k = |B(m_k)| -
//!   F_k` (paper eq. 7) and the robust scale `s = 1.4826 · median|r_k -
//!   median r|` (the MAD, equal to σ for Gaussian noise), each sample gets the
//!   Huber weight `w_k = min(1, c s / |r_k|)` with `c = 1.345` (95 %
//!   efficiency under Gaussian noise), and the weighted fit `min Σ w_k r_k²`
//!   is repeated until the weights settle.
//! - **Rejection** (`--reject-sigma S`): samples with `|r_k| > S s` are
//!   removed and the fit is repeated on the rest (its linear start too),
//!   until the rejected set no longer changes.
//!
//! Either way the samples that were down-weighted or rejected are listed
//! (index, residual, weight) so that the user can look at them.
//!
//! **At scale** (above [`WARM_START_ABOVE`] samples, or with covariates)
//! no subset is copied and no reweighted fit starts from scratch: the
//! weights live in one vector over the sample table (0 for a rejected
//! sample, or for a row a cross-validation fold leaves out) and each
//! reweighting refines the previous optimum ([`crate::calibrate::fit`]'s
//! `refine`, two or three normal-equations passes). The robust scale is
//! the median of the residuals (and of their deviations) found by
//! selection in one `f32` buffer, filled in parallel: its rounding
//! (6e-8 relative) moves the weights far less than the `1e-4` the
//! reweighting stops at. The fixed point is the same as that of the exact
//! path below the threshold, which refits every subset from its
//! ellipsoid; a test checks the two agree.

use crate::calibrate::fit::{
    drift_model, fit_drift, fit_weighted, refine, CovariateInput, FitOptions, FitReport,
    WARM_START_ABOVE,
};
use crate::error::{Error, Result};
use crate::model::metrics;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Huber's tuning constant (95 % efficiency for Gaussian noise).
pub const HUBER_C: f64 = 1.345;
/// Converts the median absolute deviation into σ for Gaussian noise.
pub const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Options of [`fit_robust`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustOptions {
    /// Huber reweighting.
    pub huber: bool,
    /// Huber's constant `c` (in units of the robust scale).
    pub huber_c: f64,
    /// Reject samples with `|r| > S s`.
    pub reject_sigma: Option<f64>,
    /// Most reweighting iterations per fit, and most rejection rounds.
    pub max_iterations: usize,
}

impl Default for RobustOptions {
    fn default() -> Self {
        RobustOptions {
            huber: true,
            huber_c: HUBER_C,
            reject_sigma: None,
            max_iterations: 30,
        }
    }
}

impl RobustOptions {
    /// Checks the constants are positive and finite.
    pub fn validate(&self) -> Result<()> {
        if !(self.huber_c > 0.0 && self.huber_c.is_finite()) {
            return Err(Error::option(
                "huber_c",
                format!(
                    "the Huber constant must be a positive number, got {}",
                    self.huber_c
                ),
            ));
        }
        if let Some(s) = self.reject_sigma {
            if !(s > 0.0 && s.is_finite()) {
                return Err(Error::option(
                    "reject_sigma",
                    format!("must be a positive number, got {s}"),
                ));
            }
        }
        Ok(())
    }
}

/// A sample that was down-weighted or rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Flagged {
    /// 0-based index of the sample in the input.
    pub index: usize,
    /// 1-based line of the sample in its file, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub line: Option<u64>,
    /// Residual `|B(m)| - F` under the final calibration, reference units.
    pub residual: f64,
    /// Final weight (0 for a rejected sample).
    pub weight: f64,
}

/// What a robust fit did, as stored in the calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustSummary {
    /// `huber`, `reject` or `huber+reject`.
    pub method: String,
    /// Robust scale `s` of the final residuals (MAD · 1.4826), reference units.
    #[serde(with = "crate::calibrate::crossval::nan_as_null")]
    pub scale: f64,
    /// Huber constant, when Huber weights were used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub huber_c: Option<f64>,
    /// Rejection threshold in units of `s`, when rejection was used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reject_sigma: Option<f64>,
    /// Weighted fits run in all.
    pub fits: usize,
    /// Samples with a Huber weight below 1, largest residual first.
    pub downweighted: Vec<Flagged>,
    /// Rejected samples, largest residual first.
    pub rejected: Vec<Flagged>,
}

/// The result of [`fit_robust`].
#[derive(Debug, Clone)]
pub struct RobustFit {
    /// The final fit (on the kept samples, with their final weights). Its
    /// `n` counts the kept samples.
    pub report: FitReport,
    /// Final weight of every input sample (0 when rejected).
    pub weights: Vec<f64>,
    /// What was done and which samples it concerned.
    pub summary: RobustSummary,
}

impl RobustFit {
    /// Whether each input sample was kept (not rejected).
    pub fn kept(&self) -> Vec<bool> {
        self.weights.iter().map(|w| *w > 0.0).collect()
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Robust scale of residuals: `1.4826 · median|r - median r|`.
pub fn robust_scale(r: &[f64]) -> f64 {
    let mut v = r.to_vec();
    let med = median(&mut v);
    let mut dev: Vec<f64> = r.iter().map(|x| (x - med).abs()).collect();
    MAD_TO_SIGMA * median(&mut dev)
}

/// Huber weight of residual `r` at scale `s`.
fn huber_weight(r: f64, s: f64, c: f64) -> f64 {
    let a = r.abs();
    if a <= c * s || s <= 0.0 {
        1.0
    } else {
        c * s / a
    }
}

/// Huber IRLS (or a plain fit when `huber` is off) on one sample set;
/// returns the fit, the final weights and the number of fits.
fn irls(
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
        if change < 1e-4 {
            break;
        }
    }
    Ok((report, weights, fits))
}

/// Fits with Huber reweighting and/or rejection (see the module
/// documentation). `lines` (1-based file lines of the samples, e.g.
/// `io::Table::lines`) name the flagged samples when given.
pub fn fit_robust(
    m: &[[f64; 3]],
    f: &[f64],
    lines: Option<&[u64]>,
    options: &FitOptions,
    robust: &RobustOptions,
) -> Result<RobustFit> {
    robust.validate()?;
    if options.warm_start && m.len() > WARM_START_ABOVE {
        let fitter = Fitter {
            m,
            f,
            options,
            covariates: &[],
            force: false,
        };
        let start = fit_weighted(m, f, None, options)?;
        return fit_robust_masked(&fitter, start, None, lines, robust);
    }
    fit_robust_exact(m, f, lines, options, robust)
}

/// The exact path of [`fit_robust`]: every fit of a subset from scratch.
fn fit_robust_exact(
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
    let by_size = |a: &Flagged, b: &Flagged| b.residual.abs().total_cmp(&a.residual.abs());
    let mut downweighted: Vec<Flagged> = (0..n)
        .filter(|&i| kept[i] && weights[i] < 1.0)
        .map(flag)
        .collect();
    downweighted.sort_by(by_size);
    let mut rejected: Vec<Flagged> = (0..n).filter(|&i| !kept[i]).map(flag).collect();
    rejected.sort_by(by_size);
    let method = match (robust.huber, robust.reject_sigma.is_some()) {
        (true, true) => "huber+reject",
        (true, false) => "huber",
        (false, true) => "reject",
        (false, false) => "none",
    };
    Ok(RobustFit {
        summary: RobustSummary {
            method: method.into(),
            scale: robust_scale(&kept_r),
            huber_c: robust.huber.then_some(robust.huber_c),
            reject_sigma: robust.reject_sigma,
            fits,
            downweighted,
            rejected,
        },
        report,
        weights,
    })
}

/// What a fit over the whole sample table needs to refit under new weights
/// and to evaluate residuals: the static model, or the model with
/// covariates ([`crate::fit()`]).
pub(crate) struct Fitter<'a> {
    /// Raw readings, input units.
    pub(crate) m: &'a [[f64; 3]],
    /// Reference magnitudes.
    pub(crate) f: &'a [f64],
    /// Options of the static fit.
    pub(crate) options: &'a FitOptions,
    /// Covariate columns (empty for a static fit).
    pub(crate) covariates: &'a [CovariateInput<'a>],
    /// Passed on to [`crate::fit()`]'s refusals.
    pub(crate) force: bool,
}

impl Fitter<'_> {
    /// The fit `prev` refined under `weights` (one per row of the table).
    pub(crate) fn refit(&self, prev: &FitReport, weights: &[f64]) -> Result<FitReport> {
        let data = (self.m, self.f, Some(weights));
        if self.covariates.is_empty() {
            refine(data, prev, self.options)
        } else {
            // `prev` holds the drift terms: LM starts from the joint optimum.
            fit_drift(
                data,
                self.covariates,
                prev.clone(),
                self.options,
                self.force,
            )
        }
    }

    /// Calls `k` with the residual `|B(m_i)| - F_i` of sample `i` under
    /// `report` (the drift applied at the sample's covariate values).
    pub(crate) fn with_residuals<R>(
        &self,
        report: &FitReport,
        k: impl FnOnce(&(dyn Fn(usize) -> f64 + Sync)) -> R,
    ) -> Result<R> {
        let (m, f) = (self.m, self.f);
        if report.drift.is_none() {
            let ap = report.params.applier();
            return Ok(k(&|i| ap.magnitude(m[i]) - f[i]));
        }
        let model = drift_model(self.covariates, report)?;
        let p = &report.internal;
        let prep = model.base.prepare(&p[..model.n_static()]);
        let fs = model.base.basis.f_scale;
        let cols = self.covariates;
        Ok(k(&|i| {
            let mut c = [0.0; crate::model::covariate::MAX_COVARIATES];
            for (j, col) in cols.iter().enumerate() {
                c[j] = col.values[i];
            }
            let w = model.scaled(c);
            let t = model.base.to_basis(m[i]);
            model.magnitude(&prep, p, t, w, None) * fs - f[i]
        }))
    }
}

/// Median of the first `count` values of `buf` when every value after
/// them sorts last (`+∞`); reorders `buf`.
fn median_of_first(buf: &mut [f32], count: usize) -> f64 {
    if count == 0 {
        return f64::NAN;
    }
    let h = count / 2;
    let (left, mid, _) = buf.select_nth_unstable_by(h, f32::total_cmp);
    let upper = *mid as f64;
    if count % 2 == 1 {
        upper
    } else {
        let lower = left.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
        0.5 * (lower + upper)
    }
}

/// [`robust_scale`] of the residuals `res(i)` of the samples where `kept`
/// is true, by selection in `buf` (one `f32` per sample).
fn masked_scale(res: &(dyn Fn(usize) -> f64 + Sync), kept: &[bool], buf: &mut [f32]) -> f64 {
    buf.par_iter_mut().enumerate().for_each(|(i, b)| {
        *b = if kept[i] {
            res(i) as f32
        } else {
            f32::INFINITY
        }
    });
    let count = kept.par_iter().filter(|&&k| k).count();
    let med = median_of_first(buf, count);
    buf.par_iter_mut().for_each(|b| {
        if b.is_finite() {
            *b = (*b as f64 - med).abs() as f32;
        }
    });
    MAD_TO_SIGMA * median_of_first(buf, count)
}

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
    let mut weights: Vec<f64> = kept.par_iter().map(|&k| f64::from(u8::from(k))).collect();
    let mut buf = vec![0.0f32; n];
    let first_stages = start.stages.clone();
    let first_iterations = start.iterations;
    let static_rms = start.drift.as_ref().map(|d| d.static_rms);
    let mut report = start;
    let mut fits = 1;
    loop {
        if robust.huber {
            for _ in 0..robust.max_iterations {
                let (s, change) = fitter.with_residuals(&report, |res| {
                    let s = masked_scale(res, &kept, &mut buf);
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
        let next: Vec<bool> = fitter.with_residuals(&report, |res| {
            let s = masked_scale(res, &kept, &mut buf);
            (0..n)
                .into_par_iter()
                .map(|i| admits(i) && res(i).abs() <= sigma * s)
                .collect()
        })?;
        if next == kept || fits >= robust.max_iterations * robust.max_iterations {
            break;
        }
        kept = next;
        if !robust.huber {
            weights
                .par_iter_mut()
                .zip(&kept)
                .for_each(|(w, &k)| *w = f64::from(u8::from(k)));
            report = fitter.refit(&report, &weights)?;
            fits += 1;
        }
        // With Huber weights the next reweighting weighs the new kept set
        // from the current optimum: the fixed point for that set is the
        // same as from unit weights (the exact path's restart), reached
        // in fewer fits.
    }
    // The figures of the kept samples, unweighted, as the exact path's fit
    // of the kept subset reports them.
    let n_kept = kept.iter().filter(|&&k| k).count();
    let (ss_after, ss_before, scale) = fitter.with_residuals(&report, |res| {
        // In fixed chunks merged in order: the same bits on any number of
        // threads.
        let (a, b) = crate::numeric::accumulate::chunked(
            fitter.m,
            || (0.0, 0.0),
            |acc, start, chunk| {
                for (j, x) in chunk.iter().enumerate() {
                    let i = start + j;
                    if kept[i] {
                        let raw = crate::model::norm(*x) - fitter.f[i];
                        acc.0 += res(i).powi(2);
                        acc.1 += raw * raw;
                    }
                }
            },
            |x, y| {
                x.0 += y.0;
                x.1 += y.1;
            },
        );
        (a, b, masked_scale(res, &kept, &mut buf))
    })?;
    drop(buf);
    let dof = n_kept.max(2) - 1;
    report.n = n_kept;
    report.rms_after = (ss_after / dof as f64).sqrt();
    report.rms_before = (ss_before / dof as f64).sqrt();
    // The stages of the start, then the last refinement carrying the
    // iterations of all refinements.
    if let Some(mut last) = report.stages.last().cloned() {
        last.iterations = report.iterations - first_iterations;
        last.samples = n_kept;
        last.rms = report.rms_after;
        report.stages = first_stages;
        report.stages.push(last);
    }
    if let (Some(d), Some(rms)) = (report.drift.as_mut(), static_rms) {
        d.static_rms = rms;
    }
    let (downweighted, rejected) = if summarize {
        fitter.with_residuals(&report, |res| {
            let flag = |i: usize| Flagged {
                index: i,
                line: lines.and_then(|l| l.get(i).copied()),
                residual: res(i),
                weight: weights[i],
            };
            let by_size = |a: &Flagged, b: &Flagged| b.residual.abs().total_cmp(&a.residual.abs());
            let mut down: Vec<Flagged> = (0..n)
                .filter(|&i| kept[i] && weights[i] < 1.0)
                .map(flag)
                .collect();
            down.sort_by(by_size);
            let mut rej: Vec<Flagged> = (0..n)
                .filter(|&i| admits(i) && !kept[i])
                .map(flag)
                .collect();
            rej.sort_by(by_size);
            (down, rej)
        })?
    } else {
        (Vec::new(), Vec::new())
    };
    let method = match (robust.huber, robust.reject_sigma.is_some()) {
        (true, true) => "huber+reject",
        (true, false) => "huber",
        (false, true) => "reject",
        (false, false) => "none",
    };
    Ok(RobustFit {
        summary: RobustSummary {
            method: method.into(),
            scale,
            huber_c: robust.huber.then_some(robust.huber_c),
            reject_sigma: robust.reject_sigma,
            fits,
            downweighted,
            rejected,
        },
        report,
        weights,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::simulate::{random_fields, rng, synthesize, unit_test_sensor as sensor};
    use crate::{ModelSpec, Params};

    /// 300 clean samples at 2 nT noise plus 6 with the reference off by
    /// 300–800 nT.
    fn data() -> (Vec<[f64; 3]>, Vec<f64>, Vec<usize>) {
        let mut r = rng(21);
        let mut d = synthesize(
            &sensor(),
            &random_fields(300, 49_000.0, &mut r),
            2.0,
            &mut r,
        );
        let bad = vec![7, 50, 120, 121, 200, 299];
        for (j, &i) in bad.iter().enumerate() {
            d.f[i] += if j % 2 == 0 { 300.0 } else { -800.0 } + 50.0 * j as f64;
        }
        (d.m, d.f, bad)
    }

    #[test]
    fn rejection_finds_the_outliers_and_recovers_the_offsets() {
        let (m, f, bad) = data();
        let opts = FitOptions::new(ModelSpec::LINEAR);
        let plain = fit_weighted(&m, &f, None, &opts).unwrap();
        let lines: Vec<u64> = (0..m.len() as u64).map(|i| i + 2).collect();
        let rob = fit_robust(
            &m,
            &f,
            Some(&lines),
            &opts,
            &RobustOptions {
                reject_sigma: Some(5.0),
                ..RobustOptions::default()
            },
        )
        .unwrap();
        let mut rejected: Vec<usize> = rob.summary.rejected.iter().map(|x| x.index).collect();
        rejected.sort();
        assert_eq!(rejected, bad);
        assert_eq!(
            rob.summary.rejected[0].line,
            Some(rob.summary.rejected[0].index as u64 + 2)
        );
        assert!(rob
            .summary
            .rejected
            .iter()
            .all(|x| x.residual.abs() > 250.0));
        let err = |p: &Params| {
            (0..3)
                .map(|i| (p.offset[i] - sensor().offset[i]).abs())
                .fold(0.0, f64::max)
        };
        assert!(err(&rob.report.params) < 3.0, "{}", err(&rob.report.params));
        assert!(err(&plain.params) > 2.0 * err(&rob.report.params));
        assert!(
            (rob.summary.scale - 2.0).abs() < 0.5,
            "{}",
            rob.summary.scale
        );
        assert_eq!(rob.report.n, 300 - bad.len());
    }

    #[test]
    fn huber_down_weights_the_outliers() {
        let (m, f, bad) = data();
        let opts = FitOptions::new(ModelSpec::LINEAR);
        let rob = fit_robust(&m, &f, None, &opts, &RobustOptions::default()).unwrap();
        assert!(rob.summary.rejected.is_empty());
        let top: Vec<usize> = rob.summary.downweighted[..bad.len()]
            .iter()
            .map(|x| x.index)
            .collect();
        for i in &bad {
            assert!(
                top.contains(i),
                "{i} not among the most down-weighted {top:?}"
            );
            assert!(rob.weights[*i] < 0.05, "weight {}", rob.weights[*i]);
        }
        assert!(rob.summary.fits > 2);
    }

    #[test]
    fn scale_is_sigma_for_gaussian_noise() {
        let mut r = rng(3);
        use rand_distr::{Distribution, Normal};
        let n = Normal::new(0.0, 3.0).unwrap();
        let v: Vec<f64> = (0..20_000).map(|_| n.sample(&mut r)).collect();
        assert!((robust_scale(&v) - 3.0).abs() < 0.1);
    }
}
