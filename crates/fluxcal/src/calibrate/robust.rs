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
//! the median of the residuals (and of their deviations), found without a
//! copy of them (a pilot sample brackets it, one pass collects the values
//! in the bracket). For a static fit the Huber weights are not even
//! stored: each pass of the refinement computes them from the residuals
//! at the current parameters, and takes a Newton step of the Huber cost
//! (normal matrix weighted by `ρ''`, see `Weighing`), so one refinement
//! of two or three passes per robust scale replaces a refinement per
//! reweighting, and one pass at the optimum gives the covariance of the
//! reweighted problem there; rejection happens inside the same loop
//! (the pass that finds the scale also finds the rows whose rejection
//! changes), so a rejection round costs no refinement of its own, and one
//! last pass gives the summary's sums and lists. The fixed point is the same as that of the exact
//! path below the threshold, which refits every subset from its
//! ellipsoid; a test checks the two agree.

use crate::calibrate::fit::{
    drift_model, fit_drift, fit_weighted, refine, refine_weighed, weighed_figures, CovariateInput,
    FitOptions, FitReport, Weighing, WARM_START_ABOVE,
};
use crate::calibrate::problem::{ScalarProblem, RESIDUAL_BLOCK};
use crate::error::{Error, Result};
use crate::model::metrics;
use crate::model::BasisModel;
use crate::solve::lm::LmOptions;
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

/// Refuses a rejection that keeps fewer samples than the model has
/// parameters (a `reject_sigma` far below the residuals' spread), naming
/// the option rather than the sample count the fit would then fail on.
fn too_few_kept(k: usize, of: usize, sigma: f64, n_params: usize) -> Result<()> {
    if k >= n_params {
        return Ok(());
    }
    Err(Error::option(
        "reject_sigma",
        format!(
            "rejecting residuals beyond {sigma} robust standard deviations keeps {k} of the {of} samples, fewer than the model's {n_params} parameters; use a larger value (3 to 5 is usual)"
        ),
    ))
}

/// [`too_few_kept`] of a kept mask.
fn too_few_in(kept: &[bool], sigma: f64, n_params: usize) -> Result<()> {
    let k = kept.iter().filter(|&&k| k).count();
    too_few_kept(k, kept.len(), sigma, n_params)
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

/// Most down-weighted samples a [`RobustSummary`] lists (the most
/// down-weighted first); beyond, it gives their count and their weights'
/// distribution. A Huber fit down-weights about 18 % of Gaussian samples
/// (`|r| > 1.345 σ`): 1.8 million at 10^7, whose list (72 MB, 160 MB of
/// JSON) told no one more than its head and its count.
pub const MAX_LISTED_DOWNWEIGHTED: usize = 1000;

/// Most rejected samples a [`RobustSummary`] lists (the largest residuals
/// first). Rejection at 3–5 σ removes few (630 of 10^7 Gaussian samples at
/// 4 σ); the report marks every listed one in its plots when the list is
/// complete.
pub const MAX_LISTED_REJECTED: usize = 100_000;

/// What a robust fit did, as stored in the calibration file.
///
/// The lists are bounded: `downweighted` holds the
/// [`MAX_LISTED_DOWNWEIGHTED`] most down-weighted samples, `rejected` the
/// first [`MAX_LISTED_REJECTED`] rejected ones, each largest residual
/// first (ties in input order). When a list is cut, `downweighted_total`
/// or `rejected_total` says how many there were (and
/// `downweighted_by_weight` how their weights spread); these fields are
/// absent when the lists are complete, so such a file reads as before.
///
/// ```
/// use fluxcal::calibrate::robust::RobustSummary;
/// let json = r#"{"method": "huber", "scale": 2.0, "huber_c": 1.345, "fits": 3,
///   "downweighted": [{"index": 4, "line": 6, "residual": 9.5, "weight": 0.28}],
///   "downweighted_total": 1790000, "rejected": []}"#;
/// let s: RobustSummary = serde_json::from_str(json).unwrap();
/// assert_eq!(s.downweighted_count(), 1_790_000);
/// assert_eq!(s.rejected_count(), 0);
/// assert!(s.truncated());
/// ```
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
    /// Samples with a Huber weight below 1, largest residual (smallest
    /// weight) first: all of them, or the [`MAX_LISTED_DOWNWEIGHTED`] most
    /// down-weighted when `downweighted_total` is given.
    pub downweighted: Vec<Flagged>,
    /// How many samples were down-weighted, when `downweighted` lists only
    /// some of them; absent when it lists all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub downweighted_total: Option<usize>,
    /// Down-weighted samples counted by weight in `[0, 0.1)`, `[0.1, 0.2)`,
    /// …, `[0.9, 1)`, when `downweighted` lists only some of them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub downweighted_by_weight: Option<[usize; 10]>,
    /// Rejected samples, largest residual first: all of them, or the
    /// [`MAX_LISTED_REJECTED`] largest when `rejected_total` is given.
    pub rejected: Vec<Flagged>,
    /// How many samples were rejected, when `rejected` lists only some of
    /// them; absent when it lists all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rejected_total: Option<usize>,
}

impl RobustSummary {
    /// The summary of a fit by `robust` with robust scale `scale`, `fits`
    /// fits and the flagged samples' `lists`.
    fn of(robust: &RobustOptions, scale: f64, fits: usize, lists: Lists) -> RobustSummary {
        let (downweighted, downweighted_total, downweighted_by_weight, rejected, rejected_total) =
            lists;
        RobustSummary {
            method: method_name(robust).into(),
            scale,
            huber_c: robust.huber.then_some(robust.huber_c),
            reject_sigma: robust.reject_sigma,
            fits,
            downweighted,
            downweighted_total,
            downweighted_by_weight,
            rejected,
            rejected_total,
        }
    }

    /// Number of down-weighted samples (listed or not).
    pub fn downweighted_count(&self) -> usize {
        self.downweighted_total.unwrap_or(self.downweighted.len())
    }

    /// Number of rejected samples (listed or not).
    pub fn rejected_count(&self) -> usize {
        self.rejected_total.unwrap_or(self.rejected.len())
    }

    /// Whether a list holds fewer samples than were flagged.
    pub fn truncated(&self) -> bool {
        self.downweighted_count() > self.downweighted.len()
            || self.rejected_count() > self.rejected.len()
    }
}

/// The result of [`fit_robust`].
#[derive(Debug, Clone)]
pub struct RobustFit {
    /// The final fit (on the kept samples, with their final weights). Its
    /// `n` counts the kept samples.
    pub report: FitReport,
    /// Whether each input sample was kept (not rejected).
    pub kept: Vec<bool>,
    /// Final Huber weight of every input sample (0 when rejected), in
    /// single precision rounded toward zero (4 bytes a sample); `None` without Huber weights,
    /// where a sample's weight is 1 when kept and 0 when rejected
    /// ([`RobustFit::weight`] gives either).
    pub weights: Option<Vec<f32>>,
    /// What was done and which samples it concerned.
    pub summary: RobustSummary,
    /// The final weights at full precision, for the standard errors.
    pub(crate) exact: ExactWeights,
}

impl RobustFit {
    /// Final weight of input sample `i`: its Huber weight (0 when
    /// rejected), or 1 or 0 for kept or rejected without Huber weights.
    ///
    /// ```
    /// use fluxcal::calibrate::fit::FitOptions;
    /// use fluxcal::calibrate::robust::{fit_robust, RobustOptions};
    /// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
    /// use fluxcal::ModelSpec;
    /// let mut d = synthesize_random(&mag3300_params(), 300, 49_000.0, 2.0, &mut rng(1));
    /// d.f[10] += 500.0;
    /// let opts = FitOptions::new(ModelSpec::poly(3)?);
    /// let rob = fit_robust(&d.m, &d.f, None, &opts, &RobustOptions::default())?;
    /// assert!(rob.weight(10) < 0.05);
    /// assert_eq!(rob.summary.downweighted[0].index, 10);
    /// # Ok::<(), fluxcal::Error>(())
    /// ```
    pub fn weight(&self, i: usize) -> f64 {
        match &self.weights {
            Some(w) => f64::from(w[i]),
            None => f64::from(u8::from(self.kept[i])),
        }
    }

    /// The final weights at full precision (the standard errors' own):
    /// Huber's at the final parameters, or the weights of the last
    /// reweighting for a fit with covariates (moved out: a second call
    /// gives an empty vector). `m`, `f` are the samples the fit was made
    /// on (read only for a static fit's Huber weights).
    pub(crate) fn take_exact_weights(&mut self, m: &[[f64; 3]], f: &[f64]) -> Vec<f64> {
        match &mut self.exact {
            ExactWeights::Vector(w) => std::mem::take(w),
            ExactWeights::Threshold { scale, c } => {
                let ap = self.report.params.applier();
                let (scale, c) = (*scale, *c);
                (0..m.len())
                    .into_par_iter()
                    .map(|i| match (self.kept[i], scale) {
                        (false, _) => 0.0,
                        (true, None) => 1.0,
                        (true, Some(s)) => huber_weight(ap.magnitude(m[i]) - f[i], s, c),
                    })
                    .collect()
            }
        }
    }
}

/// Where [`RobustFit::exact_weights`] finds the weights.
#[derive(Debug, Clone)]
pub(crate) enum ExactWeights {
    /// A static fit's: on the kept rows Huber's `min(1, c s/|r|)` at the
    /// final parameters with the robust scale `s` of the last reweighting
    /// (1 without Huber, `scale` `None`), 0 elsewhere.
    Threshold {
        /// The scale the last fit's Huber weights used.
        scale: Option<f64>,
        /// Huber's constant.
        c: f64,
    },
    /// Stored: the weights of the last reweighting.
    Vector(Vec<f64>),
}

/// Largest residual first, ties in input order: the order of the
/// summary's lists (a total order, so any split of the rows selects and
/// sorts the same list).
fn by_size(a: &Flagged, b: &Flagged) -> std::cmp::Ordering {
    b.residual
        .abs()
        .total_cmp(&a.residual.abs())
        .then(a.index.cmp(&b.index))
}

/// One bounded list of flagged samples being collected: at most twice
/// `cap` candidates (cut back to the `cap` largest residuals whenever
/// that many are held), the count of all pushed and their count by
/// weight tenths.
#[derive(Debug, Default)]
struct TopList {
    list: Vec<Flagged>,
    count: usize,
    hist: [usize; 10],
}

impl TopList {
    /// Cuts the list to the `cap` largest residuals.
    fn trim(&mut self, cap: usize) {
        if self.list.len() > cap {
            if cap > 0 {
                self.list.select_nth_unstable_by(cap - 1, by_size);
            }
            self.list.truncate(cap);
        }
    }

    /// Counts `x` and keeps it if it may be among the `cap` largest.
    fn push(&mut self, x: Flagged, cap: usize) {
        self.count += 1;
        self.hist[((x.weight * 10.0) as usize).min(9)] += 1;
        self.list.push(x);
        if self.list.len() >= 2 * cap.max(1) {
            self.trim(cap);
        }
    }

    /// The two collections as one.
    fn merge(mut self, other: TopList, cap: usize) -> TopList {
        self.list.extend(other.list);
        self.trim(cap);
        self.count += other.count;
        for (x, y) in self.hist.iter_mut().zip(other.hist) {
            *x += y;
        }
        self
    }

    /// The `cap` largest residuals, largest first (ties in input order:
    /// the head of a stable sort of all pushed), their count and
    /// histogram.
    fn finish(mut self, cap: usize) -> (Vec<Flagged>, usize, [usize; 10]) {
        self.trim(cap);
        self.list.sort_unstable_by(by_size);
        (self.list, self.count, self.hist)
    }
}

/// The summary's two lists being collected: the down-weighted kept rows
/// and the rejected ones.
#[derive(Debug, Default)]
struct Flags {
    down: TopList,
    rejected: TopList,
}

/// The summary's lists: the down-weighted samples, their total and
/// weight histogram when the list is cut, the rejected ones and their
/// total when cut.
type Lists = (
    Vec<Flagged>,
    Option<usize>,
    Option<[usize; 10]>,
    Vec<Flagged>,
    Option<usize>,
);

impl Flags {
    /// The two collections as one.
    fn merge(self, other: Flags) -> Flags {
        Flags {
            down: self.down.merge(other.down, MAX_LISTED_DOWNWEIGHTED),
            rejected: self.rejected.merge(other.rejected, MAX_LISTED_REJECTED),
        }
    }

    /// The bounded lists, as [`RobustSummary`] holds them.
    fn lists(self) -> Lists {
        let (down, down_n, hist) = self.down.finish(MAX_LISTED_DOWNWEIGHTED);
        let (rej, rej_n, _) = self.rejected.finish(MAX_LISTED_REJECTED);
        let cut = down_n > down.len();
        let rej_cut = rej_n > rej.len();
        (
            down,
            cut.then_some(down_n),
            cut.then_some(hist),
            rej,
            rej_cut.then_some(rej_n),
        )
    }
}

/// The summary's lists of a fit: the down-weighted kept rows (weight
/// below 1) and the rejected ones (the rows `admits` admits that were not
/// kept), bounded as [`RobustSummary`] says; one parallel pass.
fn flagged_lists(
    n: usize,
    kept: &[bool],
    admits: &(dyn Fn(usize) -> bool + Sync),
    flag: &(dyn Fn(usize) -> Flagged + Sync),
    weight: &(dyn Fn(usize) -> f64 + Sync),
) -> Lists {
    (0..n)
        .into_par_iter()
        .fold(Flags::default, |mut acc, i| {
            if kept[i] {
                if weight(i) < 1.0 {
                    acc.down.push(flag(i), MAX_LISTED_DOWNWEIGHTED);
                }
            } else if admits(i) {
                acc.rejected.push(flag(i), MAX_LISTED_REJECTED);
            }
            acc
        })
        .reduce(Flags::default, Flags::merge)
        .lists()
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

/// Largest change of any weight between two reweightings at which [`irls`]
/// stops. IRLS converges linearly, so the fit is left about this far
/// from its fixed point in relative terms; at 1e-4 the exact path of a
/// Huber fit with rejection stopped 3e-5 standard errors from the optimum
/// the at-scale path (Newton steps) reaches, at 1e-6 1e-6 (45 011
/// samples, poly3), for a few more fits of a small table.
const EXACT_WEIGHT_TOL: f64 = 1e-6;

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
        if change < EXACT_WEIGHT_TOL {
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

/// The summary's name of the methods of `robust`.
fn method_name(robust: &RobustOptions) -> &'static str {
    match (robust.huber, robust.reject_sigma.is_some()) {
        (true, true) => "huber+reject",
        (true, false) => "huber",
        (false, true) => "reject",
        (false, false) => "none",
    }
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

    /// [`masked_scale`] of the residuals of `report` over the `kept` rows
    /// (a static fit's residuals by the lane kernel, in blocks).
    pub(crate) fn scale(&self, report: &FitReport, kept: &[bool]) -> Result<f64> {
        Ok(self.scale_and_flips(report, kept, None)?.0)
    }

    /// [`Fitter::scale`], and with `reject` the rows whose rejection
    /// changes at that scale (see [`masked_scale`]): one pass over the
    /// residuals in most cases.
    fn scale_and_flips(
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
const MEDIAN_DIRECT_BELOW: usize = 1 << 17;

/// Rows of the pilot sample of [`masked_median`].
const MEDIAN_PILOT: usize = 1 << 16;

/// The residuals of a fit for [`masked_median`]: row by row, and a
/// parallel pass over blocks of rows.
pub(crate) struct Residuals<'a> {
    /// The residual of row `i`.
    row: &'a (dyn Fn(usize) -> f64 + Sync),
    /// Rows in the table.
    n: usize,
    /// Folds `(count, values)` over blocks: `block(acc, start, r)` with
    /// the residuals `r` of rows from `start` on.
    pass: &'a (dyn Fn(&Block<'_>) -> Window + Sync),
}

/// What one pass of [`masked_median`] or [`masked_scale`] collects: a
/// count of values below a window and the values inside it; for the
/// fused median and MAD also a count of values surely near the median
/// (`core`) and the values of the bands where the MAD's ranks may lie.
/// With a [`Rejection`], also the rows whose kept state changes at any
/// threshold within the window's bounds (`flips`) and the rows whose
/// residual lies between those bounds, with its size (`unsure`).
#[derive(Default)]
struct Window {
    below: usize,
    inside: Vec<f64>,
    core: usize,
    band: Vec<f64>,
    flips: Vec<usize>,
    unsure: Vec<(usize, f64)>,
}

impl Window {
    /// The collections of two parts of the rows as one.
    fn merge(mut self, b: Window) -> Window {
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
    sigma: f64,
    /// The rows that may be kept (a fold's training rows; all).
    admits: &'a (dyn Fn(usize) -> bool + Sync),
}

impl Rejection<'_> {
    /// Records in `acc` whether row `i` (residual `x`, kept or not by
    /// `kept`) changes state at every threshold in `[lo, hi]` (a flip) or
    /// may (its residual lies between them: unsure).
    #[inline]
    fn sort(&self, acc: &mut Window, kept: &[bool], i: usize, x: f64, (lo, hi): (f64, f64)) {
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
    fn decide(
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
type Block<'a> = dyn Fn(&mut Window, usize, &[f64]) + Sync + 'a;

/// Median of `map(r_i)` over the `count` rows where `kept` is true: the
/// value a sort of them would give (the mean of the two middle values for
/// an even count). Above [`MEDIAN_DIRECT_BELOW`] rows without a copy of
/// them: a pilot sample of about [`MEDIAN_PILOT`] evenly spaced rows gives
/// a window of values whose ranks lie within ±5 binomial standard
/// deviations of the middle; one parallel pass counts the kept values
/// below it and collects those inside (about 2 % of the rows), and the
/// median is selected there. When the middle ranks fall outside the
/// window (data unlike their pilot), all kept values are collected.
fn masked_median(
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
fn middle_of(vals: &mut [f64], offset: usize, lo_rank: usize, hi_rank: usize) -> Option<f64> {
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
fn fused_scale(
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
fn masked_scale(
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
struct Tally {
    sums: Vec<(usize, f64, f64)>,
    flags: Flags,
}

impl Tally {
    /// The collections of two parts of the rows as one.
    fn merge(mut self, b: Tally) -> Tally {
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
fn final_pass(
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
fn final_weight(exact: &ExactWeights, kept: &[bool], i: usize, r: &dyn Fn() -> f64) -> f64 {
    match exact {
        ExactWeights::Vector(w) => w[i],
        ExactWeights::Threshold { scale, c } => match (kept[i], scale) {
            (false, _) => 0.0,
            (true, None) => 1.0,
            (true, Some(s)) => huber_weight(r(), *s, *c),
        },
    }
}

/// `w` in single precision, rounded toward zero: a weight below 1 stays
/// below 1 (the summary's test for a down-weighted sample), 0 and 1 stay
/// exact.
fn f32_down(w: f64) -> f32 {
    let x = w as f32;
    if f64::from(x) > w {
        // x > w >= 0: the next f32 toward zero.
        f32::from_bits(x.to_bits() - 1)
    } else {
        x
    }
}

/// Relative change of the robust scale between two Huber refinements below
/// which the reweighting of [`reweigh_static`] stops: the optimum moves by
/// about `0.3 Δs/s` standard errors for symmetric residuals (and by at
/// most `√N Δs/s` for one-sided ones), far below the `1e-3` standard
/// errors the fit is checked against.
const SCALE_TOL: f64 = 1e-7;

/// `se_tol` of the Huber refinements of [`reweigh_static`], which stop
/// on it (not on the relative cost reduction): the remaining Newton step,
/// and so the distance to the Huber optimum, is below 1e-4 standard
/// errors at any N (and when LM took a step, that remaining step is taken
/// too, see [`refine_weighed`]). Newton steps converge quadratically, so
/// this costs a pass only rarely.
const HUBER_SE_TOL: f64 = 1e-4;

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
fn reweigh_static(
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
fn reweigh_general(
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
struct FitParts<'r> {
    report: &'r mut FitReport,
    first_stages: Vec<crate::calibrate::fit::Stage>,
    first_iterations: usize,
    static_rms: Option<f64>,
    n_kept: usize,
    ss_after: f64,
    ss_before: f64,
}

/// The kept samples' figures and the stages of a reweighted fit.
fn finish(parts: FitParts<'_>) {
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
            assert!(rob.weight(*i) < 0.05, "weight {}", rob.weight(*i));
        }
        assert!(rob.summary.fits > 2);
    }

    /// The robust scale of a large table (bracketed medians over the
    /// lane kernel's residuals) is the sorted one of the Applier's
    /// residuals, with and without a mask.
    #[test]
    fn masked_scale_at_scale_matches_a_sort() {
        let mut r = rng(8);
        let d = synthesize(
            &sensor(),
            &random_fields(300_001, 49_000.0, &mut r),
            2.0,
            &mut r,
        );
        let opts = FitOptions::new(ModelSpec::LINEAR);
        let report = crate::calibrate::fit::fit(&d, &opts).unwrap();
        let fitter = Fitter {
            m: &d.m,
            f: &d.f,
            options: &opts,
            covariates: &[],
            force: false,
        };
        let res = metrics::residuals(&report.params, &d.m, &d.f);
        let n = d.m.len();
        for kept in [
            vec![true; n],
            (0..n).map(|i| i % 3 != 1).collect::<Vec<bool>>(),
            // Skewed: the kept rows are mostly those with positive residuals.
            (0..n).map(|i| res[i] > 0.0 || i % 7 == 1).collect(),
            // An even count.
            (0..n).map(|i| i != 17).collect(),
        ] {
            let got = fitter.scale(&report, &kept).unwrap();
            let r: Vec<f64> = (0..res.len())
                .filter(|&i| kept[i])
                .map(|i| res[i])
                .collect();
            let want = robust_scale(&r);
            assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
            // The one-pass median and MAD: the same selections, the same
            // value as the two passes and as the sort of the same residuals.
            let count = kept.iter().filter(|&&k| k).count();
            let row = |i: usize| res[i];
            let pass = |block: &Block<'_>| {
                res.par_chunks(RESIDUAL_BLOCK)
                    .enumerate()
                    .fold(Window::default, |mut acc, (b, r)| {
                        block(&mut acc, b * RESIDUAL_BLOCK, r);
                        acc
                    })
                    .reduce(Window::default, Window::merge)
            };
            let residuals = Residuals {
                row: &row,
                n,
                pass: &pass,
            };
            let (fused, none) =
                fused_scale(&residuals, &kept, count, None).expect("the pilot's windows hold");
            assert!(none.is_empty());
            let med = masked_median(&residuals, &kept, count, &|x| x);
            let two = MAD_TO_SIGMA * masked_median(&residuals, &kept, count, &|x| (x - med).abs());
            assert_eq!(fused, two);
            assert_eq!(fused, want);
            // The rejection sorted in the same pass: the rows whose state
            // at `σ s` differs from `kept`, as a direct test of every row
            // finds them (thresholds where many rows lie near the bounds,
            // and an `allowed` mask that admits two rows in three).
            // (a robust fit keeps only admitted rows).
            let admits = |i: usize| i % 3 != 2;
            let within: Vec<bool> = (0..n).map(|i| kept[i] && admits(i)).collect();
            let count = within.iter().filter(|&&k| k).count();
            for sigma in [0.5, 1.0, 3.0] {
                let rj = Rejection {
                    sigma,
                    admits: &admits,
                };
                let (s, mut flips) =
                    fused_scale(&residuals, &within, count, Some(&rj)).expect("windows hold");
                flips.sort_unstable();
                let direct: Vec<usize> = (0..n)
                    .filter(|&i| (admits(i) && res[i].abs() <= sigma * s) != within[i])
                    .collect();
                assert!(
                    flips == direct,
                    "sigma {sigma}: {} vs {} flips",
                    flips.len(),
                    direct.len()
                );
                let (s2, mut flips2) = masked_scale(&residuals, &within, Some(&rj));
                flips2.sort_unstable();
                assert!(s2 == s && flips2 == direct, "sigma {sigma}");
            }
        }
        // A pilot unlike the kept rows (every pilot row kept, three in four
        // of the others only with a positive residual): no value from the
        // pilot's windows, and the two-pass fallback's value.
        let kept: Vec<bool> = (0..n).map(|i| res[i] > 0.0 || i % 4 == 0).collect();
        let got = fitter.scale(&report, &kept).unwrap();
        let r: Vec<f64> = (0..n).filter(|&i| kept[i]).map(|i| res[i]).collect();
        let want = robust_scale(&r);
        assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
        // The fallback's own pass for the rejection: the same rows as a
        // direct test (the residuals here are the Applier's, as `res`).
        let all = |_: usize| true;
        let rj = Rejection {
            sigma: 2.0,
            admits: &all,
        };
        let (s, mut flips) = fitter.scale_and_flips(&report, &kept, Some(&rj)).unwrap();
        assert_eq!(s, got);
        flips.sort_unstable();
        let direct: Vec<usize> = (0..n)
            .filter(|&i| (res[i].abs() <= 2.0 * s) != kept[i])
            .collect();
        assert!(
            flips.len().abs_diff(direct.len()) <= 2,
            "{} vs {}",
            flips.len(),
            direct.len()
        );
    }

    /// The bounded list of flagged samples (as [`Flags`] collects each): the `cap` largest residuals
    /// among the rows where `flagged` holds (largest first, ties in input
    /// order: the head of a stable sort of all of them), their count, and
    /// their count by weight tenths. One parallel pass; no list longer than
    /// twice `cap` per task exists.
    fn flagged_list(
        n: usize,
        flagged: &(dyn Fn(usize) -> bool + Sync),
        flag: &(dyn Fn(usize) -> Flagged + Sync),
        cap: usize,
    ) -> (Vec<Flagged>, usize, [usize; 10]) {
        (0..n)
            .into_par_iter()
            .fold(TopList::default, |mut acc, i| {
                if flagged(i) {
                    acc.push(flag(i), cap);
                }
                acc
            })
            .reduce(TopList::default, |a, b| a.merge(b, cap))
            .finish(cap)
    }

    /// The bounded list is the head of the full list sorted largest
    /// residual first (ties in input order), with the full count and a
    /// histogram of all flagged rows' weights.
    #[test]
    fn flagged_list_is_the_head_of_the_sorted_list() {
        let n = 200_003;
        // Residuals with many ties (a few distinct magnitudes, both signs).
        let res = |i: usize| ((i * 7919) % 613) as f64 * if i % 2 == 0 { 1.0 } else { -0.5 };
        let flag = |i: usize| Flagged {
            index: i,
            line: Some(i as u64 + 2),
            residual: res(i),
            weight: 1.0 / (1.0 + res(i).abs()),
        };
        let flagged = |i: usize| i % 5 != 3 && res(i) != 0.0;
        let mut all: Vec<Flagged> = (0..n).filter(|&i| flagged(i)).map(flag).collect();
        all.sort_by(|a, b| b.residual.abs().total_cmp(&a.residual.abs()));
        for cap in [0, 1, 1000, 50_000, n] {
            let (list, count, hist) = flagged_list(n, &flagged, &flag, cap);
            assert_eq!(count, all.len());
            assert_eq!(list.len(), cap.min(all.len()));
            assert_eq!(list[..], all[..list.len()], "cap {cap}");
            assert_eq!(hist.iter().sum::<usize>(), count);
            let below = all.iter().filter(|x| x.weight < 0.1).count();
            assert_eq!(hist[0], below);
        }
    }

    #[test]
    fn single_precision_weights_stay_below_one() {
        for w in [
            0.0,
            1.0,
            0.5,
            1.0 - 1e-9,
            1.0 - 1e-12,
            0.3,
            1e-30,
            0.999_999_97,
        ] {
            let x = f32_down(w);
            assert!(f64::from(x) <= w, "{w}");
            assert_eq!(f64::from(x) < 1.0, w < 1.0, "{w}");
            assert!((f64::from(x) - w).abs() <= 1.2e-7 * w, "{w}");
        }
        assert_eq!(f32_down(0.0), 0.0);
        assert_eq!(f32_down(1.0), 1.0);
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
