//! The robust scale of the residuals of the samples kept, in one pass
//! over them (a median of masked residuals), and which rows a rejection
//! round flips.

use crate::calibrate::fit::drift::{drift_model, fit_drift};
use crate::calibrate::fit::options::{CovariateInput, FitOptions, FitReport};
use crate::calibrate::fit::scalar::refine;
use crate::calibrate::problem::scalar::{ScalarProblem, RESIDUAL_BLOCK};
use crate::calibrate::robust::options::MAD_TO_SIGMA;
use crate::error::Result;
use crate::model::BasisModel;
use rayon::prelude::*;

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

    /// [`masked_scale`] of the residuals of `report` over the `kept` rows
    /// (a static fit's residuals by the lane kernel, in blocks).
    pub(crate) fn scale(&self, report: &FitReport, kept: &[bool]) -> Result<f64> {
        Ok(self.scale_and_flips(report, kept, None)?.0)
    }

    /// [`Fitter::scale`], and with `reject` the rows whose rejection
    /// changes at that scale (see [`masked_scale`]): one pass over the
    /// residuals in most cases.
    pub(crate) fn scale_and_flips(
        &self,
        report: &FitReport,
        kept: &[bool],
        reject: Option<&Rejection<'_>>,
    ) -> Result<(f64, Vec<usize>)> {
        let n = self.m.len();
        self.with_residuals(report, |row| {
            if report.drift.is_none() {
                let problem = ScalarProblem {
                    model: BasisModel {
                        spec: report.model,
                        basis: report.basis,
                    },
                    m: self.m,
                    f: self.f,
                    weights: None,
                };
                let pass = |block: &Block<'_>| {
                    problem.fold_residuals(
                        &report.internal,
                        Window::default,
                        |acc, start, r| block(acc, start, r),
                        Window::merge,
                    )
                };
                masked_scale(
                    &Residuals {
                        row,
                        n,
                        pass: &pass,
                    },
                    kept,
                    reject,
                )
            } else {
                let pass = |block: &Block<'_>| {
                    (0..n.div_ceil(RESIDUAL_BLOCK))
                        .into_par_iter()
                        .fold(Window::default, |mut acc, b| {
                            let start = b * RESIDUAL_BLOCK;
                            let r: Vec<f64> =
                                (start..(start + RESIDUAL_BLOCK).min(n)).map(row).collect();
                            block(&mut acc, start, &r);
                            acc
                        })
                        .reduce(Window::default, Window::merge)
                };
                masked_scale(
                    &Residuals {
                        row,
                        n,
                        pass: &pass,
                    },
                    kept,
                    reject,
                )
            }
        })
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

/// Below this many kept rows [`masked_median`] selects among all of them.
pub(crate) const MEDIAN_DIRECT_BELOW: usize = 1 << 17;

/// Rows of the pilot sample of [`masked_median`].
pub(crate) const MEDIAN_PILOT: usize = 1 << 16;

/// The residuals of a fit for [`masked_median`]: row by row, and a
/// parallel pass over blocks of rows.
pub(crate) struct Residuals<'a> {
    /// The residual of row `i`.
    pub(crate) row: &'a (dyn Fn(usize) -> f64 + Sync),
    /// Rows in the table.
    pub(crate) n: usize,
    /// Folds `(count, values)` over blocks: `block(acc, start, r)` with
    /// the residuals `r` of rows from `start` on.
    pub(crate) pass: &'a (dyn Fn(&Block<'_>) -> Window + Sync),
}

/// What one pass of [`masked_median`] or [`masked_scale`] collects: a
/// count of values below a window and the values inside it; for the
/// fused median and MAD also a count of values surely near the median
/// (`core`) and the values of the bands where the MAD's ranks may lie.
/// With a [`Rejection`], also the rows whose kept state changes at any
/// threshold within the window's bounds (`flips`) and the rows whose
/// residual lies between those bounds, with its size (`unsure`).
#[derive(Default)]
pub(crate) struct Window {
    pub(crate) below: usize,
    pub(crate) inside: Vec<f64>,
    pub(crate) core: usize,
    pub(crate) band: Vec<f64>,
    pub(crate) flips: Vec<usize>,
    pub(crate) unsure: Vec<(usize, f64)>,
}

impl Window {
    /// The collections of two parts of the rows as one.
    pub(crate) fn merge(mut self, b: Window) -> Window {
        self.below += b.below;
        self.inside.extend(b.inside);
        self.core += b.core;
        self.band.extend(b.band);
        self.flips.extend(b.flips);
        self.unsure.extend(b.unsure);
        self
    }
}

/// Rejection at `sigma` robust standard deviations among the rows
/// `admits` admits: such a row is kept when `|r| <= sigma * s`.
pub(crate) struct Rejection<'a> {
    /// The threshold in units of the robust scale.
    pub(crate) sigma: f64,
    /// The rows that may be kept (a fold's training rows; all).
    pub(crate) admits: &'a (dyn Fn(usize) -> bool + Sync),
}

impl Rejection<'_> {
    /// Records in `acc` whether row `i` (residual `x`, kept or not by
    /// `kept`) changes state at every threshold in `[lo, hi]` (a flip) or
    /// may (its residual lies between them: unsure).
    #[inline]
    pub(crate) fn sort(
        &self,
        acc: &mut Window,
        kept: &[bool],
        i: usize,
        x: f64,
        (lo, hi): (f64, f64),
    ) {
        if !(self.admits)(i) {
            return;
        }
        let a = x.abs();
        if a <= lo {
            if !kept[i] {
                acc.flips.push(i);
            }
        } else if a > hi {
            if kept[i] {
                acc.flips.push(i);
            }
        } else {
            acc.unsure.push((i, a));
        }
    }

    /// `flips` and those of the `unsure` rows that change state at
    /// threshold `sigma * s`.
    pub(crate) fn decide(
        &self,
        mut flips: Vec<usize>,
        unsure: &[(usize, f64)],
        kept: &[bool],
        s: f64,
    ) -> Vec<usize> {
        let t = self.sigma * s;
        flips.extend(
            unsure
                .iter()
                .filter(|&&(i, a)| (a <= t) != kept[i])
                .map(|&(i, _)| i),
        );
        flips
    }
}

/// What [`Residuals::pass`] calls for each block.
pub(crate) type Block<'a> = dyn Fn(&mut Window, usize, &[f64]) + Sync + 'a;

/// Median of `map(r_i)` over the `count` rows where `kept` is true: the
/// value a sort of them would give (the mean of the two middle values for
/// an even count). Above [`MEDIAN_DIRECT_BELOW`] rows without a copy of
/// them: a pilot sample of about [`MEDIAN_PILOT`] evenly spaced rows gives
/// a window of values whose ranks lie within ±5 binomial standard
/// deviations of the middle; one parallel pass counts the kept values
/// below it and collects those inside (about 2 % of the rows), and the
/// median is selected there. When the middle ranks fall outside the
/// window (data unlike their pilot), all kept values are collected.
pub(crate) fn masked_median(
    res: &Residuals<'_>,
    kept: &[bool],
    count: usize,
    map: &(dyn Fn(f64) -> f64 + Sync),
) -> f64 {
    let n = res.n;
    if count == 0 {
        return f64::NAN;
    }
    let (lo_rank, hi_rank) = ((count - 1) / 2, count / 2);
    let middle = |vals: &mut [f64], offset: usize| {
        if vals.len() + offset <= hi_rank {
            // Values that are not numbers fell outside every window.
            return f64::NAN;
        }
        let (_, a, _) = vals.select_nth_unstable_by(lo_rank - offset, f64::total_cmp);
        let a = *a;
        if hi_rank == lo_rank {
            a
        } else {
            let (_, b, _) = vals.select_nth_unstable_by(hi_rank - offset, f64::total_cmp);
            0.5 * (a + *b)
        }
    };
    let window = |lo: f64, hi: f64| {
        (res.pass)(&|acc: &mut Window, start: usize, r: &[f64]| {
            for (j, x) in r.iter().enumerate() {
                if kept[start + j] {
                    let y = map(*x);
                    if y < lo {
                        acc.below += 1;
                    } else if y <= hi {
                        acc.inside.push(y);
                    }
                }
            }
        })
    };
    if count < MEDIAN_DIRECT_BELOW {
        let mut all = window(f64::NEG_INFINITY, f64::INFINITY).inside;
        return middle(&mut all, 0);
    }
    let step = (n / MEDIAN_PILOT).max(1);
    let mut pilot: Vec<f64> = (0..n)
        .into_par_iter()
        .step_by(step)
        .filter(|&i| kept[i])
        .map(|i| map((res.row)(i)))
        .collect();
    pilot.sort_unstable_by(f64::total_cmp);
    let m = pilot.len();
    let found = (m >= 1024).then(|| {
        let d = 2.5 / (m as f64).sqrt();
        let at = |q: f64| pilot[((q * m as f64) as usize).min(m - 1)];
        let Window {
            below, mut inside, ..
        } = window(at(0.5 - d), at(0.5 + d));
        (below <= lo_rank && hi_rank < below + inside.len()).then(|| middle(&mut inside, below))
    });
    match found.flatten() {
        Some(med) => med,
        None => {
            let mut all = window(f64::NEG_INFINITY, f64::INFINITY).inside;
            middle(&mut all, 0)
        }
    }
}

/// The value of ranks `lo_rank`, `hi_rank` (their mean when they differ)
/// among values of which `offset` lie below `vals` (selected in place),
/// when both ranks fall inside `vals`.
pub(crate) fn middle_of(
    vals: &mut [f64],
    offset: usize,
    lo_rank: usize,
    hi_rank: usize,
) -> Option<f64> {
    if offset > lo_rank || hi_rank >= offset + vals.len() {
        return None;
    }
    let (_, a, _) = vals.select_nth_unstable_by(lo_rank - offset, f64::total_cmp);
    let a = *a;
    Some(if hi_rank == lo_rank {
        a
    } else {
        let (_, b, _) = vals.select_nth_unstable_by(hi_rank - offset, f64::total_cmp);
        0.5 * (a + *b)
    })
}

/// [`masked_scale`]'s median and MAD in one pass over the residuals
/// instead of two: the same values (the same selections among the same
/// numbers), or `None` when the pilot's windows miss the middle ranks
/// (then the two passes of [`masked_median`] decide).
///
/// A pilot of about [`MEDIAN_PILOT`] kept rows gives, as in
/// [`masked_median`], a window `[a, b]` that holds the median `med`, and
/// a window `[d_lo, d_hi]` of the deviations `|r − med_p|` from the
/// pilot's median, widened by `b − a` so that it bounds `|r − med|`
/// whatever `med` in `[a, b]` is. One pass then counts the values below
/// `a` and collects those in `[a, b]` (the median), and counts the values
/// in `(b − d_lo, a + d_lo)`, whose deviation from any `med` in `[a, b]`
/// is below `d_lo`, and collects the others within `[a − d_hi, b + d_hi]`:
/// every value whose deviation can be below `d_hi` and is not surely
/// below `d_lo`. With `med` known, the deviations of the collected band
/// give the MAD's ranks.
///
/// With `reject`, the same pass sorts the admitted rows by the bounds
/// `σ·1.4826·d_lo ≤ σ s ≤ σ·1.4826·d_hi` the windows put on the rejection
/// threshold: the rows surely kept or surely rejected at it whose state
/// changes, and the few between the bounds, decided once `s` is known.
/// Returns the scale and the rows whose rejection changes (empty without
/// `reject`).
pub(crate) fn fused_scale(
    res: &Residuals<'_>,
    kept: &[bool],
    count: usize,
    reject: Option<&Rejection<'_>>,
) -> Option<(f64, Vec<usize>)> {
    let n = res.n;
    let (lo_rank, hi_rank) = ((count.max(1) - 1) / 2, count / 2);
    let step = (n / MEDIAN_PILOT).max(1);
    let mut pilot: Vec<f64> = (0..n)
        .into_par_iter()
        .step_by(step)
        .filter(|&i| kept[i])
        .map(|i| (res.row)(i))
        .collect();
    pilot.sort_unstable_by(f64::total_cmp);
    let m = pilot.len();
    if m < 1024 || !pilot.iter().all(|x| x.is_finite()) {
        return None;
    }
    let d = 2.5 / (m as f64).sqrt();
    let q = |v: &[f64], p: f64| v[((p * m as f64) as usize).min(m - 1)];
    let (a, b) = (q(&pilot, 0.5 - d), q(&pilot, 0.5 + d));
    let med_p = q(&pilot, 0.5);
    let mut dev: Vec<f64> = pilot.iter().map(|x| (x - med_p).abs()).collect();
    dev.sort_unstable_by(f64::total_cmp);
    let w = b - a;
    let (d_lo, d_hi) = (q(&dev, 0.5 - d) - w, q(&dev, 0.5 + d) + w);
    // The core must lie between the bands: its bounds in order.
    if !(d_lo > 0.0 && b - d_lo < a + d_lo) {
        return None;
    }
    let (core_lo, core_hi) = (b - d_lo, a + d_lo);
    let (band_lo, band_hi) = (a - d_hi, b + d_hi);
    // The threshold's bounds, rounded as `σ s` is (rounding is monotone).
    let bounds = reject.map_or((0.0, 0.0), |rj| {
        (
            rj.sigma * (MAD_TO_SIGMA * d_lo),
            rj.sigma * (MAD_TO_SIGMA * d_hi),
        )
    });
    let mut win = (res.pass)(&|acc: &mut Window, start: usize, r: &[f64]| {
        for (j, &x) in r.iter().enumerate() {
            if let Some(rj) = reject {
                rj.sort(acc, kept, start + j, x, bounds);
            }
            if kept[start + j] {
                if x < a {
                    acc.below += 1;
                } else if x <= b {
                    acc.inside.push(x);
                }
                if x > core_lo && x < core_hi {
                    acc.core += 1;
                } else if x >= band_lo && x <= band_hi {
                    acc.band.push(x);
                }
            }
        }
    });
    let med = middle_of(&mut win.inside, win.below, lo_rank, hi_rank)?;
    let mut below = win.core;
    let mut near: Vec<f64> = Vec::with_capacity(win.band.len());
    for x in win.band {
        let y = (x - med).abs();
        if y < d_lo {
            below += 1;
        } else if y <= d_hi {
            near.push(y);
        }
    }
    let mad = middle_of(&mut near, below, lo_rank, hi_rank)?;
    let s = MAD_TO_SIGMA * mad;
    let flips = match reject {
        Some(rj) => rj.decide(win.flips, &win.unsure, kept, s),
        None => Vec::new(),
    };
    Some((s, flips))
}

/// [`robust_scale`] of the residuals of the samples where `kept` is true
/// (their median, then the median of their absolute deviations from it:
/// one pass by [`fused_scale`], or two by [`masked_median`]; no copy of
/// the rows), and with `reject` the rows whose kept state changes at the
/// threshold `σ s` (a kept row beyond it, an admitted row not kept within
/// it), found in the same pass, or in one more after the two.
pub(crate) fn masked_scale(
    res: &Residuals<'_>,
    kept: &[bool],
    reject: Option<&Rejection<'_>>,
) -> (f64, Vec<usize>) {
    let count = kept.par_iter().filter(|&&k| k).count();
    if count >= MEDIAN_DIRECT_BELOW {
        if let Some(found) = fused_scale(res, kept, count, reject) {
            return found;
        }
    }
    let med = masked_median(res, kept, count, &|x| x);
    let s = MAD_TO_SIGMA * masked_median(res, kept, count, &|x| (x - med).abs());
    let Some(rj) = reject else {
        return (s, Vec::new());
    };
    // A threshold that is not a number keeps no row, as `|r| <= σ s` does.
    let t = match rj.sigma * s {
        t if t.is_nan() => f64::NEG_INFINITY,
        t => t,
    };
    let win = (res.pass)(&|acc: &mut Window, start: usize, r: &[f64]| {
        for (j, &x) in r.iter().enumerate() {
            rj.sort(acc, kept, start + j, x, (t, t));
        }
    });
    (s, rj.decide(win.flips, &win.unsure, kept, s))
}
