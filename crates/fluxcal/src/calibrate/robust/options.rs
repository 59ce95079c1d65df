//! What robust fitting is asked and what it reports: the options, the
//! summary with its lists of flagged samples, and the fit's weights.

use crate::calibrate::fit::options::FitReport;
use crate::error::{Error, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Huber's tuning constant (95 % efficiency for Gaussian noise).
pub const HUBER_C: f64 = 1.345;
/// Converts the median absolute deviation into σ for Gaussian noise.
pub const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Options of [`fit_robust`](crate::calibrate::robust::fit_robust).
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
pub(crate) fn too_few_kept(k: usize, of: usize, sigma: f64, n_params: usize) -> Result<()> {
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
pub(crate) fn too_few_in(kept: &[bool], sigma: f64, n_params: usize) -> Result<()> {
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
    pub(crate) fn of(
        robust: &RobustOptions,
        scale: f64,
        fits: usize,
        lists: Lists,
    ) -> RobustSummary {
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

/// The result of [`fit_robust`](crate::calibrate::robust::fit_robust).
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
pub(crate) fn by_size(a: &Flagged, b: &Flagged) -> std::cmp::Ordering {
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
pub(crate) struct TopList {
    pub(crate) list: Vec<Flagged>,
    pub(crate) count: usize,
    pub(crate) hist: [usize; 10],
}

impl TopList {
    /// Cuts the list to the `cap` largest residuals.
    pub(crate) fn trim(&mut self, cap: usize) {
        if self.list.len() > cap {
            if cap > 0 {
                self.list.select_nth_unstable_by(cap - 1, by_size);
            }
            self.list.truncate(cap);
        }
    }

    /// Counts `x` and keeps it if it may be among the `cap` largest.
    pub(crate) fn push(&mut self, x: Flagged, cap: usize) {
        self.count += 1;
        self.hist[((x.weight * 10.0) as usize).min(9)] += 1;
        self.list.push(x);
        if self.list.len() >= 2 * cap.max(1) {
            self.trim(cap);
        }
    }

    /// The two collections as one.
    pub(crate) fn merge(mut self, other: TopList, cap: usize) -> TopList {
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
    pub(crate) fn finish(mut self, cap: usize) -> (Vec<Flagged>, usize, [usize; 10]) {
        self.trim(cap);
        self.list.sort_unstable_by(by_size);
        (self.list, self.count, self.hist)
    }
}

/// The summary's two lists being collected: the down-weighted kept rows
/// and the rejected ones.
#[derive(Debug, Default)]
pub(crate) struct Flags {
    pub(crate) down: TopList,
    pub(crate) rejected: TopList,
}

/// The summary's lists: the down-weighted samples, their total and
/// weight histogram when the list is cut, the rejected ones and their
/// total when cut.
pub(crate) type Lists = (
    Vec<Flagged>,
    Option<usize>,
    Option<[usize; 10]>,
    Vec<Flagged>,
    Option<usize>,
);

impl Flags {
    /// The two collections as one.
    pub(crate) fn merge(self, other: Flags) -> Flags {
        Flags {
            down: self.down.merge(other.down, MAX_LISTED_DOWNWEIGHTED),
            rejected: self.rejected.merge(other.rejected, MAX_LISTED_REJECTED),
        }
    }

    /// The bounded lists, as [`RobustSummary`] holds them.
    pub(crate) fn lists(self) -> Lists {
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
pub(crate) fn flagged_lists(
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

pub(crate) fn median(v: &mut [f64]) -> f64 {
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
pub(crate) fn huber_weight(r: f64, s: f64, c: f64) -> f64 {
    let a = r.abs();
    if a <= c * s || s <= 0.0 {
        1.0
    } else {
        c * s / a
    }
}

/// The summary's name of the methods of `robust`.
pub(crate) fn method_name(robust: &RobustOptions) -> &'static str {
    match (robust.huber, robust.reject_sigma.is_some()) {
        (true, true) => "huber+reject",
        (true, false) => "huber",
        (false, true) => "reject",
        (false, false) => "none",
    }
}

/// `w` in single precision, rounded toward zero: a weight below 1 stays
/// below 1 (the summary's test for a down-weighted sample), 0 and 1 stay
/// exact.
pub(crate) fn f32_down(w: f64) -> f32 {
    let x = w as f32;
    if f64::from(x) > w {
        // x > w >= 0: the next f32 toward zero.
        f32::from_bits(x.to_bits() - 1)
    } else {
        x
    }
}
