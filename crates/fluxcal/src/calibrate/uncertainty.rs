//! Standard errors that allow for dependent residuals.
//!
//! The covariance of [`crate::calibrate::fit`], `(JᵀWJ)⁻¹ σ²` with
//! `σ² = Σwr²/(N − P)`, assumes independent residuals. A log of a turning
//! sensor is a time series: neighbouring samples share the same unmodelled
//! error (hysteresis, drift, interference) and nearly the same Jacobian row,
//! so the scores `s_k = w_k r_k J_k` are positively correlated and that
//! formula is too small by up to `√((1 + ρ)/(1 − ρ))` (4.4× for an AR(1)
//! correlation ρ = 0.9 between neighbours).
//!
//! **HAC sandwich** ([`SeMethod::Hac`]), the heteroscedasticity and
//! autocorrelation consistent covariance of Newey & West, "A simple,
//! positive semi-definite, heteroskedasticity and autocorrelation
//! consistent covariance matrix", *Econometrica* 55(3), 1987:
//!
//! `C = (JᵀWJ)⁻¹ Ω (JᵀWJ)⁻¹ · N/(N − P)`,
//! `Ω = Σ_{|l|<M} (1 − |l|/M) Σ_k s_k s_{k+l}ᵀ` (Bartlett weights),
//!
//! with the bandwidth from Andrews' AR(1) plug-in rule (Andrews,
//! "Heteroskedasticity and autocorrelation consistent covariance matrix
//! estimation", *Econometrica* 59(3), 1991, eq. 6.2 and 6.4 for the
//! Bartlett kernel): `ρ` is the lag-1 correlation of the residuals
//! `√w_k r_k` (least-squares AR(1) coefficient `Σ u_k u_{k+1} / Σ u_k²`
//! over all neighbour pairs, or over those within the first stage's runs
//! on a long log, below), `α = 4ρ² / ((1 − ρ)²(1 + ρ)²)` and `M = ⌈1.1447 (α N)^{1/3}⌉`, at least 1
//! and at most `N/2`. `N/(N − P)` is the usual small-sample factor (so that
//! `M = 1`, White's heteroscedasticity-consistent sandwich, matches the
//! iid figure on iid data).
//!
//! `Ω` is computed from one streamed pass without any lag loop: with the
//! window sums `W_t = Σ_{j=t}^{t+M−1} s_j` (scores outside `0..N` zero),
//! each pair `(j, j + l)`, `|l| < M`, lies in exactly `M − |l|` of the
//! windows `t = −(M−1) .. N−1`, so `Ω = (1/M) Σ_t W_t W_tᵀ` exactly (the
//! overlapping-batch-means form of the Bartlett kernel; Meketon &
//! Schmeiser, "Overlapping batch means: something for nothing?", *Proc.
//! Winter Simulation Conf.*, 1984). The pass sums the scores over blocks
//! of `b = ⌈N/2^16⌉` samples ([`HAC_WINDOWS`]; `b = 1` up to 2^16 samples)
//! — `O(P)` work per sample in the lane kernels of the normal equations,
//! without their `P²` rank-1 updates — and sums the residuals' lag-1
//! products `Σ u_k u_{k+1}` and `Σ u_k²` in the same pass; the windows
//! are then runs of `L = ⌈M/b⌉` consecutive blocks, `M` rounded up to
//! `L b`, one starting at every block (every `⌊L/64⌋`-th above 128
//! blocks): `Ω = (1/L) Σ_e W_e W_eᵀ`, `O(P²)` per block. With `b = 1`
//! this is the Bartlett sum exactly; with `L = 1` (a bandwidth within one
//! block) it is non-overlapping batch means with batches of `b`, whose
//! expectation is the Bartlett sum with bandwidth `b ≥ M` (less bias,
//! the same 2^16 batches). 2^16 batch sums leave a relative sampling error
//! of about `√(2/2^16)` = 0.6 % in a variance (0.3 % in a standard
//! error), far below the differences between the methods below. The
//! pieces of the pass (multiples of 2048 samples) are joined in order,
//! a block split between two summed and the pairs across them counted, so
//! the result does not depend on the number of threads.
//! On a long log (`b ≥ 8`) the pass first evaluates only the first 4
//! samples of every block: their lag-1 pairs give `ρ`, and when Andrews'
//! bandwidth is at most 4 (short memory) those 2^16 windows of 4 samples,
//! one every `b`, give `Ω = (b/4) Σ W Wᵀ` (Bartlett with `M = 4`) from
//! `4/b` of the samples (a quarter at 10^6); otherwise the full pass
//! follows. The bread `(JᵀWJ)⁻¹` is the fit's own: the last LM stage's
//! normal equations at the optimum, kept in the report, so the sandwich
//! adds no pass of the normal equations. A warm-started fit asked for the
//! sandwich ([`crate::calibrate::fit::FitOptions::se`], as `calibrate`
//! asks for `--se hac`) forms that first pass's sums inside its last LM
//! stage's normal-equations passes, the same lanes feeding both, and keeps
//! those of the pass with the lowest cost, LM's optimum; then the sandwich
//! evaluates no sample of its own unless the bandwidth is too long for the
//! first 4 samples of each block.
//!
//! **Vector reference** ([`crate::calibrate::vector`]): three residuals
//! `ρ_k` per sample and a 3 × P Jacobian `J̃_k`; the score of sample `k` is
//! `J̃_kᵀ ρ_k`, the residual correlation is `Σ ρ_k·ρ_{k+1} / Σ |ρ_k|²`, the
//! jackknife leaves out blocks of whole samples, and the covariance covers
//! the alignment angles too; `N` in `N/(N − P)` counts samples.
//!
//! **Block jackknife** ([`SeMethod::Jackknife`]): the samples are cut into
//! `G` contiguous blocks ([`JACKKNIFE_BLOCKS`], more for models with more
//! parameters); each is left out in turn and the model refitted from the
//! full fit; with `θ_g` the internal parameters without block `g`,
//! `C = (G − 1)/G Σ_g (θ_g − θ̄)(θ_g − θ̄)ᵀ`, the delete-a-group jackknife
//! for dependent data (Künsch, "The jackknife and the bootstrap for general
//! stationary observations", *Ann. Statist.* 17(3), 1989; Carlstein, "The
//! use of subseries values for estimating the variance of a general
//! statistic from a stationary sequence", *Ann. Statist.* 14(3), 1986,
//! with non-overlapping blocks). The refit is the Gauss–Newton step from
//! the full fit `p̂`, the first step of an LM refit warm-started there:
//! with `B_g = J_gᵀW_gJ_g`, `b_g = J_gᵀW_g r_g` of block `g` at `p̂`,
//! `B = Σ B_g`, `b = Σ b_g`, `θ_g = p̂ − (B − B_g)⁻¹ (b − b_g)`. So the whole
//! jackknife is one pass of the normal equations, block by block (tested
//! against LM refits to convergence: standard errors within 1 %).
//!
//! **Sums from the drift stage.** A fit with covariates asked for the
//! jackknife or the sandwich forms their sums in its own all-sample drift
//! stage: its normal-equations passes are split at the jackknife's block
//! bounds (no chunk straddles a block; the pass's sums are the blocks'
//! sums) and feed the HAC sums of the first pass and of all samples from
//! the same lanes. LM keeps those of the pass at its optimum. The
//! warm-started stage's chord steps end without a pass at their last
//! point, so there its first step makes a normal-equations pass (instead
//! of a gradient pass) that forms them, used when the stage ends within
//! half a standard error of that step (0.03–0.3 at 10^6–10^7 samples): the
//! leave-one-block-out Gauss–Newton steps from a point `d` standard errors
//! off differ from those from the optimum by the stage's convergence rate
//! times `d` (the jackknife's standard errors moved by at most 5e-7
//! relative, the sandwich's by 5e-5, at 10^6 samples).
//!
//! **Which is reported** ([`SeMethod::Auto`]): for a time series — the
//! test of the CV split, [`crate::calibrate::crossval::neighbour_correlation`]
//! above [`crate::calibrate::crossval::TIME_SERIES_CORRELATION`], or a
//! fit with a time covariate — the block jackknife (the HAC sandwich when
//! the series is too short for [`MIN_AUTO_BLOCKS`] blocks); otherwise the
//! iid formula. Chosen by measurement (README "Standard errors",
//! `scripts/se_check.py`, linear model): on the four public recordings the
//! jackknife's half-split z-scores are all within ±2.2 and the moving-block
//! bootstrap spread is 0.62–1.21 of its standard errors, while the HAC
//! sandwich with Andrews' AR(1) bandwidth misses on 5 of those 48 figures
//! (z to −4.5, spread to 2.4×): the residuals of a real sensor are white
//! noise plus a slowly varying error (e.g. a lag-1 correlation of 0.65 that
//! stays near 0.6 out to 20 lags on the HMC5883L log), which an AR(1)
//! fitted at lag 1 mistakes for short memory, so its bandwidth is too
//! short. Blocks of N/20 samples need no bandwidth. Both covariances in
//! paper units are `G_p C G_pᵀ` with `G_p` the derivative of the paper
//! parameters with respect to the internal ones.

use crate::calibrate::crossval::{resolve_split, Split};
use crate::calibrate::fit::FitReport;
#[cfg(test)]
use crate::calibrate::fit::{LmOptions, WARM_DAMPING};
use crate::calibrate::problem::by_param_count;
use crate::calibrate::problem::{DriftProblem, ScalarProblem};
use crate::error::{Error, Result};
use crate::model::covariate::{CovariateBasis, CovariateSpec, DriftModel, MAX_COVARIATES};
use crate::model::BasisModel;
use crate::model::MAX_PARAMS;
use crate::numeric::accumulate::{
    has_avx, subsample_indices, LaneGroup, LaneNormal, NormalEquations, CHUNK, LANES,
    SEQUENTIAL_MAX,
};
#[cfg(test)]
use crate::solve::lm::levenberg_marquardt;
use crate::solve::lm::Problem;
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Number of contiguous blocks of [`SeMethod::Jackknife`] (at least; a
/// model with P parameters gets P + 2, so that the covariance has full
/// rank).
pub const JACKKNIFE_BLOCKS: usize = 20;

/// Below this many jackknife blocks (short time series: fewer than
/// `2 (P + 1)` samples per block otherwise) [`SeMethod::Auto`] reports the
/// HAC sandwich instead of the jackknife.
pub const MIN_AUTO_BLOCKS: usize = 8;

/// Andrews' (1991) constant of the Bartlett kernel's plug-in bandwidth.
const ANDREWS_BARTLETT: f64 = 1.1447;

/// Which standard errors a calibration reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SeMethod {
    /// [`SeMethod::Jackknife`] for a time series, [`SeMethod::Iid`] otherwise
    /// (see the module documentation). A report always records the method
    /// it used, never `Auto`.
    #[default]
    Auto,
    /// Independent residuals: `(JᵀWJ)⁻¹ σ²`.
    Iid,
    /// The Newey–West sandwich with Andrews' bandwidth.
    Hac,
    /// The delete-one-block jackknife over [`JACKKNIFE_BLOCKS`] blocks.
    Jackknife,
}

impl SeMethod {
    /// Its name: `auto`, `iid`, `hac` or `jackknife`.
    pub fn name(self) -> &'static str {
        match self {
            SeMethod::Auto => "auto",
            SeMethod::Iid => "iid",
            SeMethod::Hac => "hac",
            SeMethod::Jackknife => "jackknife",
        }
    }
}

impl std::fmt::Display for SeMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for SeMethod {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(SeMethod::Auto),
            "iid" => Ok(SeMethod::Iid),
            "hac" => Ok(SeMethod::Hac),
            "jackknife" => Ok(SeMethod::Jackknife),
            _ => Err(Error::option(
                "se",
                format!("unknown value '{s}': expected auto, iid, hac or jackknife"),
            )),
        }
    }
}

/// How a report's standard errors were computed ([`FitReport::se`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SeSummary {
    /// The method of `std_errors` and `covariance` (never `Auto`).
    pub method: SeMethod,
    /// Lag-1 correlation of the residuals `√w r` (NaN for fewer than 2
    /// samples).
    pub residual_correlation: f64,
    /// HAC bandwidth `M` (Bartlett weights `1 − l/M`) as used: Andrews'
    /// rounded up to whole blocks of the pass, or 4 on a long log with
    /// short memory (module documentation); `None` otherwise.
    pub lags: Option<usize>,
    /// Jackknife blocks; `None` otherwise.
    pub blocks: Option<usize>,
    /// Effective number of independent samples: `N` times the median over
    /// the parameters of `var_iid / var_reported` (`N` for iid).
    pub effective_samples: f64,
    /// The independent-residual standard errors (`(JᵀWJ)⁻¹ σ²`), paper
    /// units, in the order of `param_names`.
    pub iid_std_errors: Vec<f64>,
    /// The independent-residual covariance, paper units, row-major.
    pub iid_covariance: Vec<f64>,
}

/// Per-sample scores of a least-squares problem, for the dependent-residual
/// covariances.
pub(crate) trait Scores: Problem + Sync {
    /// Number of samples.
    fn samples(&self) -> usize;
    /// For the samples of the ranges `start..end`, in order: appends the
    /// score `w_k r_k ∂r_k/∂p` (`n_params` values each) to `scores` and
    /// `√w_k r_k` to `resid` (basis units; `scores` may be `None` for
    /// residuals only). The model is prepared once for all the ranges.
    fn rows(
        &self,
        p: &[f64],
        ranges: &[(usize, usize)],
        scores: Option<&mut Vec<f64>>,
        resid: &mut Vec<f64>,
    );
    /// The normal equations of the samples `start..end` alone at `p`.
    fn block_normal_equations(&self, p: &[f64], start: usize, end: usize) -> NormalEquations;
    /// Residuals per sample that [`Scores::rows`] appends to `resid`: 1 for
    /// a scalar reference, 3 for a vector one (the components of `ρ_k`).
    fn components(&self) -> usize {
        1
    }
    /// The HAC pass over the samples `start..end` at `p`: the scores
    /// summed over each block of `block` samples and the lag-1 sums of the
    /// residuals ([`ScoreBlocks`]), over only the first `take` samples of
    /// each block when `take < block` (the neighbour pairs then within
    /// those runs). By default from [`Scores::rows`]; the scalar problems
    /// run the lane kernels of their normal equations.
    fn score_blocks(&self, p: &[f64], start: usize, end: usize, bt: (usize, usize)) -> ScoreBlocks {
        score_blocks_by_rows(self, p, start, end, bt)
    }
}

/// What the HAC sandwich takes from one pass over a span of samples for
/// blocks `(block, take)`: the sums over the runs of
/// [`crate::calibrate::problem::runs`].
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct ScoreBlocks {
    /// The scores summed over each block the span reaches, from block
    /// `base` on (the first and last may be partly outside the span), P
    /// values per block, in pieces of whole blocks: those of the spans
    /// appended before the last ([`ScoreBlocks::append`] moves them here,
    /// it does not copy them into one array), then `sums`.
    pub(crate) earlier: Vec<Vec<f64>>,
    /// The last piece of the block sums.
    pub(crate) sums: Vec<f64>,
    /// The span's samples `start..end`.
    pub(crate) start: usize,
    pub(crate) end: usize,
    /// The block of the first row of the sums: `start / block`.
    pub(crate) base: usize,
    /// `Σ |u_k|²` of the residuals `u_k = √w_k r_k` (3-vectors `ρ_k` for a
    /// vector reference).
    pub(crate) sq: f64,
    /// `Σ u_k·u_{k+1}` over the span's neighbour pairs within runs.
    pub(crate) lag: f64,
    /// `u` of the span's first sample (the components in use; zeros past
    /// them, and when the sample is outside the runs).
    pub(crate) first: [f64; 3],
    /// `u` of the span's last sample, likewise.
    pub(crate) last: [f64; 3],
}

impl ScoreBlocks {
    /// The pieces of the block sums in order (P values per block).
    pub(crate) fn pieces(&self) -> Vec<&[f64]> {
        self.earlier
            .iter()
            .chain(std::iter::once(&self.sums))
            .map(|v| &v[..])
            .filter(|v| !v.is_empty())
            .collect()
    }

    /// Number of values of the block sums (P per block).
    pub(crate) fn len(&self) -> usize {
        self.earlier.iter().map(Vec::len).sum::<usize>() + self.sums.len()
    }

    /// The block sums in one array.
    #[cfg(test)]
    pub(crate) fn flat(&self) -> Vec<f64> {
        self.pieces().concat()
    }

    /// Appends the sums of the span that starts where this one ends (a
    /// single span, without `earlier` pieces; `np` parameters,
    /// `components` residuals per sample, blocks `bt`): a block split
    /// between the spans is summed, and the neighbour pair across them
    /// counted when it lies within a run. Appending to the default
    /// (empty) sums gives `part`.
    pub(crate) fn append(
        &mut self,
        mut part: ScoreBlocks,
        np: usize,
        components: usize,
        bt: (usize, usize),
    ) {
        debug_assert!(part.earlier.is_empty(), "a single span");
        if self.start == self.end {
            *self = part;
            return;
        }
        let rows = self.len() / np;
        if rows > 0 && part.sums.len() >= np && part.base + 1 == self.base + rows {
            let last = match self.sums.is_empty() {
                true => self.earlier.last_mut().expect("rows"),
                false => &mut self.sums,
            };
            let at = last.len() - np;
            for (a, b) in last[at..].iter_mut().zip(&part.sums[..np]) {
                *a += b;
            }
            part.sums.drain(..np);
        }
        if !self.sums.is_empty() {
            self.earlier.push(std::mem::take(&mut self.sums));
        }
        self.sums = std::mem::take(&mut part.sums);
        if crate::calibrate::problem::pairs_back(part.start, bt) {
            self.lag += (0..components)
                .map(|a| self.last[a] * part.first[a])
                .sum::<f64>();
        }
        self.sq += part.sq;
        self.lag += part.lag;
        self.last = part.last;
        self.end = part.end;
    }
}

/// The standard-error sums a fit formed at its optimum in its own last
/// passes ([`FitReport`]'s `scores`), so that [`attach`] makes no pass of
/// its own for them.
#[derive(Debug, Clone, Default)]
pub(crate) struct FusedSums {
    /// The first HAC pass's sums ([`hac_runs`]).
    pub(crate) hac: Option<ScoreBlocks>,
    /// The HAC sums of every sample of the same blocks, when the first
    /// pass takes only some (what a long bandwidth needs).
    pub(crate) hac_all: Option<ScoreBlocks>,
    /// The normal equations of each of the jackknife's blocks
    /// ([`jackknife_blocks`], bounds `b·N/G`).
    pub(crate) blocks: Option<Vec<NormalEquations>>,
}

/// [`Scores::score_blocks`] from [`Scores::rows`], at most [`CHUNK`]
/// samples per call.
pub(crate) fn score_blocks_by_rows<S: Scores + ?Sized>(
    problem: &S,
    p: &[f64],
    start: usize,
    end: usize,
    bt: (usize, usize),
) -> ScoreBlocks {
    let np = p.len();
    let c = problem.components();
    let block = bt.0;
    let base = start / block;
    let rows = if end > start {
        (end - 1) / block + 1 - base
    } else {
        0
    };
    let mut out = ScoreBlocks {
        sums: vec![0.0; rows * np],
        start,
        end,
        base,
        ..ScoreBlocks::default()
    };
    let (mut sc, mut u) = (Vec::new(), Vec::new());
    let mut prev = [0.0; 3];
    // Runs of samples, cut to at most CHUNK samples per call.
    let mut calls: Vec<Vec<(usize, usize)>> = vec![Vec::new()];
    let mut count = 0;
    for (s, e) in crate::calibrate::problem::runs(start, end, bt) {
        for sub in (s..e).step_by(CHUNK) {
            let se = (sub + CHUNK).min(e);
            if count + se - sub > CHUNK {
                calls.push(Vec::new());
                count = 0;
            }
            calls.last_mut().expect("a call").push((sub, se));
            count += se - sub;
        }
    }
    let mut last = start;
    for ranges in calls {
        sc.clear();
        u.clear();
        problem.rows(p, &ranges, Some(&mut sc), &mut u);
        let samples = ranges.iter().flat_map(|&(s, e)| s..e);
        for (i, k) in samples.enumerate() {
            if k != last + 1 || !crate::calibrate::problem::pairs_back(k, bt) {
                prev = [0.0; 3];
            }
            last = k;
            let b = k / block - base;
            for (s, v) in out.sums[b * np..(b + 1) * np]
                .iter_mut()
                .zip(&sc[i * np..(i + 1) * np])
            {
                *s += v;
            }
            let uk = &u[i * c..(i + 1) * c];
            for a in 0..c {
                out.sq += uk[a] * uk[a];
                out.lag += prev[a] * uk[a];
            }
            if k == start {
                out.first[..c].copy_from_slice(uk);
            }
            prev = [0.0; 3];
            prev[..c].copy_from_slice(uk);
        }
    }
    if last + 1 == end {
        out.last = prev;
    }
    out
}

/// A [`Scores`] problem that can be reweighted: the LM-refit oracle of the
/// one-step jackknife in tests.
#[cfg(test)]
pub(crate) trait Reweight: Scores {
    /// The same problem with these per-sample weights.
    fn with_weights<'w>(&self, w: &'w [f64]) -> Box<dyn Scores + 'w>
    where
        Self: 'w;
}

impl Scores for ScalarProblem<'_> {
    fn samples(&self) -> usize {
        self.m.len()
    }

    fn rows(
        &self,
        p: &[f64],
        ranges: &[(usize, usize)],
        mut scores: Option<&mut Vec<f64>>,
        resid: &mut Vec<f64>,
    ) {
        let prep = self.model.prepare(p);
        let n = p.len();
        let inv_fs = 1.0 / self.model.basis.f_scale;
        let mut g = vec![0.0; n];
        for k in ranges.iter().flat_map(|&(s, e)| s..e) {
            let t = self.model.to_basis(self.m[k]);
            let w = self.weights.map_or(1.0, |w| w[k]);
            let r = match scores.as_deref_mut() {
                Some(s) => {
                    let r = prep.magnitude(t, Some(&mut g)) - self.f[k] * inv_fs;
                    s.extend(g.iter().map(|gj| w * r * gj));
                    r
                }
                None => prep.magnitude(t, None) - self.f[k] * inv_fs,
            };
            resid.push(w.sqrt() * r);
        }
    }

    fn score_blocks(&self, p: &[f64], start: usize, end: usize, bt: (usize, usize)) -> ScoreBlocks {
        ScalarProblem::score_blocks(self, p, start, end, bt)
    }

    fn block_normal_equations(&self, p: &[f64], start: usize, end: usize) -> NormalEquations {
        ScalarProblem {
            model: self.model,
            m: &self.m[start..end],
            f: &self.f[start..end],
            weights: self.weights.map(|w| &w[start..end]),
        }
        .normal_equations(p)
    }
}

#[cfg(test)]
impl Reweight for ScalarProblem<'_> {
    fn with_weights<'w>(&self, w: &'w [f64]) -> Box<dyn Scores + 'w>
    where
        Self: 'w,
    {
        Box::new(ScalarProblem {
            weights: Some(w),
            ..*self
        })
    }
}

impl Scores for DriftProblem<'_> {
    fn samples(&self) -> usize {
        self.m.len()
    }

    fn rows(
        &self,
        p: &[f64],
        ranges: &[(usize, usize)],
        mut scores: Option<&mut Vec<f64>>,
        resid: &mut Vec<f64>,
    ) {
        let ns = self.model.n_static();
        let prep = self.model.base.prepare(&p[..ns]);
        let inv_fs = 1.0 / self.model.base.basis.f_scale;
        let mut g = vec![0.0; self.model.n_params()];
        for k in ranges.iter().flat_map(|&(s, e)| s..e) {
            let mut c = [0.0; MAX_COVARIATES];
            for (j, col) in self.covariates.iter().enumerate() {
                if let Some(col) = col {
                    c[j] = col[k];
                }
            }
            let cw = self.model.scaled(c);
            let t = self.model.base.to_basis(self.m[k]);
            let w = self.weights.map_or(1.0, |w| w[k]);
            let r = match scores.as_deref_mut() {
                Some(s) => {
                    let r =
                        self.model.magnitude(&prep, p, t, cw, Some(&mut g)) - self.f[k] * inv_fs;
                    s.extend(g.iter().map(|gj| w * r * gj));
                    r
                }
                None => self.model.magnitude(&prep, p, t, cw, None) - self.f[k] * inv_fs,
            };
            resid.push(w.sqrt() * r);
        }
    }

    fn score_blocks(&self, p: &[f64], start: usize, end: usize, bt: (usize, usize)) -> ScoreBlocks {
        DriftProblem::score_blocks(self, p, start, end, bt)
            .unwrap_or_else(|| score_blocks_by_rows(self, p, start, end, bt))
    }

    fn block_normal_equations(&self, p: &[f64], start: usize, end: usize) -> NormalEquations {
        DriftProblem {
            model: self.model,
            m: &self.m[start..end],
            f: &self.f[start..end],
            covariates: self.covariates.map(|c| c.map(|c| &c[start..end])),
            weights: self.weights.map(|w| &w[start..end]),
        }
        .normal_equations(p)
    }
}

#[cfg(test)]
impl Reweight for DriftProblem<'_> {
    fn with_weights<'w>(&self, w: &'w [f64]) -> Box<dyn Scores + 'w>
    where
        Self: 'w,
    {
        Box::new(DriftProblem {
            weights: Some(w),
            ..*self
        })
    }
}

/// A [`Scores`] trait object as a [`Problem`] for the solver.
#[cfg(test)]
struct Dyn<'a>(&'a dyn Scores);

#[cfg(test)]
impl Problem for Dyn<'_> {
    fn n_params(&self) -> usize {
        self.0.n_params()
    }
    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.0.normal_equations(p)
    }
    fn cost(&self, p: &[f64]) -> f64 {
        self.0.cost(p)
    }
}

/// Most neighbour pairs the lag-1 residual correlation
/// ([`SeSummary::residual_correlation`]) sums: above, a
/// [`subsample_indices`] of this many pairs spread over the data (the ratio
/// is then known to about `1/√RHO_PAIRS` = 0.006, far below what changes
/// the bandwidth noticeably), so that the figure costs no full pass.
pub const RHO_PAIRS: usize = 1 << 15;

/// Lag-1 correlation `Σ u_k·u_{k+1} / Σ |u_k|²` of the residuals `u = √w r`
/// at `p` (for a vector reference `u_k` is the 3-vector `ρ_k`, so the
/// correlation is pooled over its components): over all pairs, streamed
/// over chunks (each chunk also evaluates the sample after its end, so the
/// pairs across chunk boundaries are counted), up to [`RHO_PAIRS`] pairs;
/// over that many spread over the data above.
pub(crate) fn residual_correlation(problem: &dyn Scores, p: &[f64]) -> f64 {
    let n = problem.samples();
    let c = problem.components();
    if n < 2 {
        return f64::NAN;
    }
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let (sq, lag) = if n - 1 > RHO_PAIRS {
        let pairs: Vec<(usize, usize)> = subsample_indices(n - 1, RHO_PAIRS)
            .map(|k| (k, k + 2))
            .collect();
        let mut u = Vec::with_capacity(2 * c * pairs.len());
        problem.rows(p, &pairs, None, &mut u);
        u.chunks_exact(2 * c).fold((0.0, 0.0), |(sq, lag), pair| {
            let (a, b) = pair.split_at(c);
            (sq + dot(a, a), lag + dot(a, b))
        })
    } else {
        let chunks = n.div_ceil(CHUNK);
        let parts: Vec<(f64, f64)> = (0..chunks)
            .into_par_iter()
            .map(|ch| {
                let (s, e) = (ch * CHUNK, ((ch + 1) * CHUNK).min(n));
                let mut u = Vec::with_capacity((e - s + 1) * c);
                problem.rows(p, &[(s, (e + 1).min(n))], None, &mut u);
                let len = (e - s) * c;
                let sq = dot(&u[..len], &u[..len]);
                let lag = dot(&u[..u.len() - c], &u[c..]);
                (sq, lag)
            })
            .collect();
        parts.iter().fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
    };
    if sq > 0.0 {
        lag / sq
    } else {
        0.0
    }
}

/// Andrews' (1991) AR(1) plug-in bandwidth of the Bartlett kernel for `n`
/// samples whose residuals have lag-1 correlation `rho`:
/// `⌈1.1447 (α n)^{1/3}⌉`, `α = 4ρ²/((1 − ρ)²(1 + ρ)²)`, within `1..=n/2`.
pub fn andrews_bandwidth(rho: f64, n: usize) -> usize {
    let cap = (n / 2).max(1);
    if !rho.is_finite() {
        return 1;
    }
    let rho = rho.clamp(-0.999_999, 0.999_999);
    let alpha = 4.0 * rho * rho / ((1.0 - rho).powi(2) * (1.0 + rho).powi(2));
    let s = ANDREWS_BARTLETT * (alpha * n as f64).cbrt();
    (s.ceil() as usize).clamp(1, cap)
}

/// Samples per block of the HAC pass for `n` samples: `⌈n/HAC_WINDOWS⌉`,
/// so that at most [`HAC_WINDOWS`] blocks are summed (1 up to 2^16
/// samples: every window of the definition).
pub(crate) fn hac_block(n: usize) -> usize {
    n.div_ceil(HAC_WINDOWS).max(1)
}

/// The HAC pass over all samples at `p` (`take < block`: the first `take`
/// of each block): [`Scores::score_blocks`] over pieces of a multiple of
/// [`CHUNK`] samples (about [`CHUNK`] of them evaluated in each) in
/// parallel, joined in order ([`ScoreBlocks::append`]), so that the result
/// does not depend on the number of threads.
pub(crate) fn score_pass(
    problem: &dyn Scores,
    p: &[f64],
    block: usize,
    take: usize,
) -> ScoreBlocks {
    let n = problem.samples();
    let c = problem.components();
    let bt = (block, take);
    let piece = CHUNK * block.div_ceil(take.min(block).max(1));
    let one = |i: usize| problem.score_blocks(p, i * piece, ((i + 1) * piece).min(n), bt);
    let pieces = n.div_ceil(piece);
    let parts: Vec<ScoreBlocks> = if n <= SEQUENTIAL_MAX {
        (0..pieces).map(one).collect()
    } else {
        (0..pieces).into_par_iter().map(one).collect()
    };
    let mut total = ScoreBlocks::default();
    for part in parts {
        total.append(part, p.len(), c, bt);
    }
    total
}

/// The window stride (in blocks) of [`batch_long_run`] for windows of
/// `len` blocks: 1 below 128, `⌊len/64⌋` above (at least 64 windows start
/// within each window).
fn window_stride(len: usize) -> usize {
    if len >= 128 {
        len / 64
    } else {
        1
    }
}

/// The long-run sum `Ω = (q/L) Σ_e W_e W_eᵀ` (row-major P × P, P = `np`)
/// from the score sums of consecutive blocks (`pieces` of whole blocks in
/// order, P values per block, [`ScoreBlocks::pieces`]): `W_e` is the sum of
/// the `L` = `len` blocks up to block `e` (blocks outside the data zero),
/// for every `q` = `stride`-th `e`. With blocks of one sample and `q = 1`
/// it is the Bartlett sum with bandwidth `L` exactly (module
/// documentation). A window of one block is that block's row, summed
/// piece by piece; longer ones are running sums within each group of
/// consecutive windows (each block added when the window reaches it and
/// subtracted when it leaves; no prefix array over all blocks). The
/// products are summed eight windows at a time in the lane kernel of the
/// normal equations ([`window_products`]).
pub(crate) fn batch_long_run(pieces: &[&[f64]], np: usize, len: usize, stride: usize) -> Vec<f64> {
    let nb = pieces.iter().map(|p| p.len()).sum::<usize>() / np;
    let (len, q) = (len.max(1), stride.max(1));
    if len == 1 && q == 1 {
        let piece = |piece: &&[f64]| {
            let rows = || |i: usize, w: &mut [f64]| w.copy_from_slice(&piece[i * np..(i + 1) * np]);
            window_products(piece.len() / np, np, &rows)
        };
        let parts: Vec<Vec<f64>> = if nb <= SEQUENTIAL_MAX {
            pieces.iter().flat_map(piece).collect()
        } else {
            pieces.par_iter().flat_map_iter(piece).collect()
        };
        return window_sum(parts, np, 1.0);
    }
    let rows: Vec<&[f64]> = pieces.iter().flat_map(|p| p.chunks_exact(np)).collect();
    // Windows ending at blocks e = 0, q, 2q, … < nb + len − 1, each group's
    // from a running sum: blocks `lo..hi` summed in `w`.
    let count = (nb + len - 1).div_ceil(q);
    let rows = &rows[..];
    let running = || {
        let (mut lo, mut hi, mut w) = (0, 0, vec![0.0; np]);
        move |i: usize, out: &mut [f64]| {
            let e = i * q;
            let (l, h) = ((e + 1).saturating_sub(len), (e + 1).min(nb));
            if l < lo || l >= hi {
                // The first window of a group, or one that shares no block
                // with the last.
                (lo, hi) = (l, l);
                w.fill(0.0);
            }
            for row in &rows[hi.max(l)..h.max(hi)] {
                for (a, b) in w.iter_mut().zip(*row) {
                    *a += b;
                }
            }
            hi = hi.max(h);
            for row in &rows[lo..l] {
                for (a, b) in w.iter_mut().zip(*row) {
                    *a -= b;
                }
            }
            lo = l;
            out.copy_from_slice(&w);
        }
    };
    window_sum(
        window_products(count, np, &running),
        np,
        q as f64 / len as f64,
    )
}

/// `Σ_i W_i W_iᵀ` (upper triangle, row-major P × P, P = `np`) of the
/// windows `i = 0..count`, one sum per group of 4096 consecutive windows,
/// the groups in parallel: each group makes its window source with
/// `make()` and asks it for its windows in ascending order (`window(i, w)`
/// writes `W_i` into `w`). Each group runs [`LaneNormal`] with the windows
/// as the gradients of unit weight and zero residual, eight windows per
/// update (two lane groups: [`LaneNormal::add_groups`], its AVX version
/// where the CPU has it; the bits of one group at a time), P rounded up
/// to a size the kernels are compiled for (the slots past `np` hold zeros
/// and add exact zeros); above 48 parameters, [`NormalEquations::add`]
/// one window at a time.
fn window_products<F, W>(count: usize, np: usize, make: &F) -> Vec<Vec<f64>>
where
    F: Fn() -> W + Sync,
    W: FnMut(usize, &mut [f64]),
{
    const GROUP: usize = 4096;
    let group = |g: usize| {
        let range = g * GROUP..((g + 1) * GROUP).min(count);
        let mut window = make();
        let ne = if np <= MAX_PARAMS {
            by_param_count!(np, K => lane_products::<K, W>(range, np, &mut window))
        } else if np <= 24 {
            lane_products::<24, W>(range, np, &mut window)
        } else if np <= 32 {
            lane_products::<32, W>(range, np, &mut window)
        } else if np <= 48 {
            lane_products::<48, W>(range, np, &mut window)
        } else {
            let mut ne = NormalEquations::new(np);
            let mut w = vec![0.0; np];
            for i in range {
                window(i, &mut w);
                ne.add(&w, 0.0, 1.0);
            }
            ne
        };
        ne.jtj
    };
    let groups = count.div_ceil(GROUP);
    if groups <= 2 {
        (0..groups).map(group).collect()
    } else {
        (0..groups).into_par_iter().map(group).collect()
    }
}

/// [`window_products`] of the windows `range` with `P ≥ np` slots.
fn lane_products<const P: usize, W: FnMut(usize, &mut [f64])>(
    range: std::ops::Range<usize>,
    np: usize,
    window: &mut W,
) -> NormalEquations {
    let avx = has_avx();
    let (zero, one) = ([0.0; LANES], [1.0; LANES]);
    let mut acc = LaneNormal::<P>::default();
    let mut g = [[[0.0; LANES]; P]; 2];
    let mut w = vec![0.0; np];
    let end = range.end;
    for at in range.step_by(2 * LANES) {
        let used = (2 * LANES).min(end - at);
        for (h, gh) in g.iter_mut().enumerate() {
            for l in 0..LANES {
                let i = h * LANES + l;
                if i < used {
                    window(at + i, &mut w);
                } else {
                    w.fill(0.0);
                }
                for (gj, wj) in gh.iter_mut().zip(&w) {
                    gj[l] = *wj;
                }
            }
        }
        let a = LaneGroup {
            g: &g[0],
            r: &zero,
            w: &one,
            used: used.min(LANES),
        };
        let b = (used > LANES).then(|| LaneGroup {
            g: &g[1],
            r: &zero,
            w: &one,
            used: used - LANES,
        });
        if avx {
            // SAFETY: the CPU has AVX (`has_avx`).
            unsafe { acc.add_groups::<true>(a, b) }
        } else {
            // SAFETY: without AVX.
            unsafe { acc.add_groups::<false>(a, b) }
        }
    }
    acc.reduce(np)
}

/// The sum of the parts' upper triangles of `Σ W Wᵀ` (P × P row-major,
/// P = `np`), times `scale` (the stride over the bandwidth, `q/M`),
/// mirrored to the full symmetric matrix.
fn window_sum(parts: Vec<Vec<f64>>, np: usize, scale: f64) -> Vec<f64> {
    let mut omega = vec![0.0; np * np];
    for part in parts {
        for (a, b) in omega.iter_mut().zip(part) {
            *a += b;
        }
    }
    for i in 0..np {
        for j in i..np {
            let v = omega[i * np + j] * scale;
            omega[i * np + j] = v;
            omega[j * np + i] = v;
        }
    }
    omega
}

/// `(JᵀWJ)⁻¹` of the problem at `p`; `None` when singular.
fn bread(problem: &dyn Scores, p: &[f64]) -> Option<DMatrix<f64>> {
    let mut ne = problem.normal_equations(p);
    ne.symmetrize();
    let n = ne.n;
    inverse(&DMatrix::from_row_slice(n, n, &ne.jtj))
}

/// The inverse of a symmetric positive definite `jtj`, equilibrated before
/// the Cholesky inversion as in the iid covariance; `None` when singular.
fn inverse(jtj: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = jtj.nrows();
    let d = DVector::from_fn(n, |i, _| 1.0 / jtj[(i, i)].max(f64::MIN_POSITIVE).sqrt());
    let scaled = DMatrix::from_fn(n, n, |i, j| jtj[(i, j)] * d[i] * d[j]);
    let inv = nalgebra::linalg::Cholesky::new(scaled)?.inverse();
    Some(DMatrix::from_fn(n, n, |i, j| inv[(i, j)] * d[i] * d[j]))
}

/// Most blocks the HAC pass sums its scores into (blocks of
/// `⌈N/HAC_WINDOWS⌉` samples): `2^16` batch sums leave a relative sampling error of about `√(2/2^16)`
/// = 0.6 % in a variance (0.3 % in a standard error); see the module
/// documentation.
pub const HAC_WINDOWS: usize = 1 << 16;

/// Samples per block the HAC pass evaluates first on a long log (blocks of
/// at least twice as many): all of them only when Andrews' bandwidth is
/// longer.
const SPARSE_RUN: usize = 4;

/// The blocks `(block, take)` of the first HAC pass over `n` samples:
/// blocks of [`hac_block`] samples, of which the first [`SPARSE_RUN`] on a
/// long log (blocks of at least twice as many), all of them otherwise.
pub(crate) fn hac_runs(n: usize) -> (usize, usize) {
    let block = hac_block(n);
    if block >= 2 * SPARSE_RUN {
        (block, SPARSE_RUN)
    } else {
        (block, block)
    }
}

/// [`hac_with`] without the fit's sums over all samples.
#[cfg(test)]
pub(crate) fn hac_internal(
    problem: &dyn Scores,
    p: &[f64],
    jtj: Option<&[f64]>,
    fused: Option<ScoreBlocks>,
) -> Option<(DMatrix<f64>, usize, f64)> {
    hac_with(problem, p, jtj, fused, None)
}

/// The HAC covariance of the module documentation in internal units, the
/// bandwidth it used (Andrews' rounded up to whole blocks) and the
/// residual correlation it was chosen from. `fused` are the sums of the
/// first pass ([`hac_runs`]) when the fit formed them at `p` in its own
/// last pass, `fused_all` those of every sample of its blocks when the fit
/// formed them too (what a long bandwidth needs); otherwise those passes
/// run here.
pub(crate) fn hac_with(
    problem: &dyn Scores,
    p: &[f64],
    jtj: Option<&[f64]>,
    fused: Option<ScoreBlocks>,
    fused_all: Option<ScoreBlocks>,
) -> Option<(DMatrix<f64>, usize, f64)> {
    let n = problem.samples();
    let np = p.len();
    if n <= np {
        return None;
    }
    let (block, take) = hac_runs(n);
    let ratio = |pass: &ScoreBlocks| {
        if pass.sq > 0.0 {
            pass.lag / pass.sq
        } else {
            0.0
        }
    };
    // Long logs: first the first SPARSE_RUN samples of each block, enough
    // for short memory; all samples when the bandwidth is longer.
    let sparse = take < block;
    let whole = |f: &ScoreBlocks| f.len() == n.div_ceil(block) * np && f.start == 0 && f.end == n;
    let first = fused
        .filter(whole)
        .unwrap_or_else(|| score_pass(problem, p, block, take));
    let rho = ratio(&first);
    let (omega, lags, rho) = if sparse && andrews_bandwidth(rho, n) <= SPARSE_RUN {
        // Windows of SPARSE_RUN samples, one in every `block`.
        let mut omega = batch_long_run(&first.pieces(), np, 1, 1);
        let scale = block as f64 / SPARSE_RUN as f64;
        omega.iter_mut().for_each(|v| *v *= scale);
        (omega, SPARSE_RUN, rho)
    } else {
        let all = if sparse {
            fused_all
                .filter(whole)
                .unwrap_or_else(|| score_pass(problem, p, block, block))
        } else {
            first
        };
        let rho = ratio(&all);
        let len = andrews_bandwidth(rho, n).div_ceil(block);
        let omega = batch_long_run(&all.pieces(), np, len, window_stride(len));
        (omega, len * block, rho)
    };
    let b = match jtj {
        Some(jtj) if jtj.len() == np * np => inverse(&DMatrix::from_row_slice(np, np, jtj))?,
        _ => bread(problem, p)?,
    };
    let o = DMatrix::from_row_slice(np, np, &omega);
    let c = &b * o * &b * (n as f64 / (n - np) as f64);
    Some((c, lags, rho))
}

/// The `g` contiguous blocks `[b·N/g, (b+1)·N/g)` of `n` samples.
fn block_bounds(n: usize, g: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..g).map(move |b| (b * n / g, (b + 1) * n / g))
}

/// The bounds of the jackknife's blocks for `n` samples and `np`
/// parameters ([`jackknife_blocks`]), for a fit that forms their normal
/// equations in its own pass.
pub(crate) fn jackknife_bounds(n: usize, np: usize) -> Vec<(usize, usize)> {
    block_bounds(n, jackknife_blocks(n, np)).collect()
}

/// Blocks of the jackknife for `n` samples and `np` parameters:
/// [`JACKKNIFE_BLOCKS`] or `np + 2` if more, fewer when needed for every
/// block to hold at least `2(np + 1)` samples, at least 2.
pub(crate) fn jackknife_blocks(n: usize, np: usize) -> usize {
    JACKKNIFE_BLOCKS.max(np + 2).min(n / (2 * (np + 1))).max(2)
}

/// [`jackknife_with`] with the blocks' pass made here.
#[cfg(test)]
pub(crate) fn jackknife_internal(
    problem: &dyn Scores,
    p: &[f64],
    blocks: usize,
) -> Option<DMatrix<f64>> {
    jackknife_with(problem, p, blocks, None)
}

/// The delete-one-block jackknife covariance in internal units over
/// `blocks` contiguous blocks. Each leave-one-block-out fit is the
/// Gauss–Newton step from the full fit `p` (the first LM step of a refit
/// warm-started there, at zero damping): with `B_g = J_gᵀW_gJ_g` and
/// `b_g = J_gᵀW_g r_g` of block `g` at `p`, `B = Σ B_g`, `b = Σ b_g`,
/// `θ_g = p − (B − B_g)⁻¹ (b − b_g)`. One pass of the normal equations
/// (block by block) gives every `B_g` and `b_g`; the step reaches the
/// refit's optimum to second order in `θ_g − p` (tested against LM
/// refits). `fused` are the blocks' normal equations at `p` when the fit
/// formed them in its own pass (one per block of [`jackknife_bounds`]);
/// otherwise their pass runs here.
pub(crate) fn jackknife_with(
    problem: &dyn Scores,
    p: &[f64],
    blocks: usize,
    fused: Option<Vec<NormalEquations>>,
) -> Option<DMatrix<f64>> {
    let n = problem.samples();
    let np = p.len();
    if blocks < 2 || n < blocks * (np + 1) {
        return None;
    }
    let parts: Vec<NormalEquations> = match fused.filter(|f| f.len() == blocks) {
        Some(parts) => parts
            .into_iter()
            .map(|mut ne| {
                ne.symmetrize();
                ne
            })
            .collect(),
        None => block_bounds(n, blocks)
            .map(|(s, e)| {
                let mut ne = problem.block_normal_equations(p, s, e);
                ne.symmetrize();
                ne
            })
            .collect(),
    };
    let mut total = NormalEquations::new(np);
    for part in &parts {
        total.merge(part.clone());
    }
    let full = DMatrix::from_row_slice(np, np, &total.jtj);
    let steps: Vec<DVector<f64>> = parts
        .iter()
        .map(|part| {
            let b = &full - DMatrix::from_row_slice(np, np, &part.jtj);
            let rhs = DVector::from_fn(np, |i, _| total.jtr[i] - part.jtr[i]);
            inverse(&b).map(|inv| -(inv * rhs))
        })
        .collect::<Option<_>>()?;
    Some(jackknife_spread(&steps))
}

/// `(G − 1)/G Σ_g (θ_g − θ̄)(θ_g − θ̄)ᵀ` of the leave-one-block-out
/// estimates (or their steps from a common point).
pub(crate) fn jackknife_spread(fits: &[DVector<f64>]) -> DMatrix<f64> {
    let g = fits.len();
    let np = fits[0].len();
    let mean = fits.iter().fold(DVector::zeros(np), |a, f| a + f) / g as f64;
    let scale = (g - 1) as f64 / g as f64;
    fits.iter().fold(DMatrix::zeros(np, np), |acc, f| {
        let d = f - &mean;
        acc + &d * d.transpose() * scale
    })
}

/// [`jackknife_internal`] with each block refitted by LM from `p` to
/// convergence: the oracle of the one-step jackknife in tests.
#[cfg(test)]
pub(crate) fn jackknife_refit(
    problem: &dyn Reweight,
    base_weights: Option<&[f64]>,
    p: &[f64],
    blocks: usize,
    lm: &LmOptions,
) -> DMatrix<f64> {
    let n = problem.samples();
    let lm = LmOptions {
        initial_damping: lm.initial_damping.min(WARM_DAMPING),
        ..*lm
    };
    let fits: Vec<DVector<f64>> = block_bounds(n, blocks)
        .map(|(s, e)| {
            let w: Vec<f64> = (0..n)
                .map(|k| {
                    if (s..e).contains(&k) {
                        0.0
                    } else {
                        base_weights.map_or(1.0, |w| w[k])
                    }
                })
                .collect();
            let sub = problem.with_weights(&w);
            DVector::from_vec(levenberg_marquardt(&Dyn(&*sub), p, &lm).params)
        })
        .collect();
    jackknife_spread(&fits)
}

/// Whether [`SeMethod::Auto`] treats the samples as a time series: the CV
/// split's test on the readings, or a time covariate.
///
/// Above `2 RHO_PAIRS` samples the readings' lag-1 correlation is measured on
/// [`RHO_PAIRS`] neighbour pairs spread evenly over the log (the whole-log
/// passes were 4 % of a plain 10^6-sample fit, serial): the decision is
/// against [`crate::calibrate::crossval::TIME_SERIES_CORRELATION`] = 0.9,
/// far from both the 0.6 of independent orientations and the 0.99+ of logs.
pub fn is_time_series(m: &[[f64; 3]], has_time_column: bool) -> bool {
    if has_time_column {
        return true;
    }
    if m.len() <= 2 * RHO_PAIRS {
        return resolve_split(Split::Auto, m).0 == Split::Blocks;
    }
    let stride = (m.len() - 1) / RHO_PAIRS;
    let pairs = || (0..RHO_PAIRS).map(|j| (m[j * stride], m[j * stride + 1]));
    let mut mean = [0.0; 3];
    for (a, _) in pairs() {
        for i in 0..3 {
            mean[i] += a[i] / RHO_PAIRS as f64;
        }
    }
    let (mut spread, mut steps) = (0.0, 0.0);
    for (a, b) in pairs() {
        for i in 0..3 {
            spread += (a[i] - mean[i]).powi(2);
            steps += (b[i] - a[i]).powi(2);
        }
    }
    spread > 0.0
        && 1.0 - steps / (2.0 * spread) > crate::calibrate::crossval::TIME_SERIES_CORRELATION
}

/// Replaces the standard errors and covariance of `report` by those of
/// `method` (`Auto` resolved with `time_series`), keeping the iid ones in
/// [`FitReport::se`]. `problem` is the fit's problem (with its weights),
/// `g` the derivative of the paper parameters with respect to the internal
/// ones (row-major). A dependent-residual covariance that cannot be formed
/// (a singular `JᵀWJ`) leaves the iid one in place, recorded as such.
pub(crate) fn attach(
    report: &mut FitReport,
    problem: &dyn Scores,
    g: &[f64],
    method: SeMethod,
    time_series: bool,
    weighted: bool,
) {
    let (Some(iid_se), Some(iid_cov)) = (report.std_errors.as_ref(), report.covariance.as_ref())
    else {
        report.se = None;
        return;
    };
    let p = report.internal.clone();
    // The fit's own JᵀJ is the bread when the fit ran with these weights:
    // unweighted (a robust fit's last reweighting may follow its last LM).
    let jtj = report.jtj.clone().filter(|_| !weighted);
    // Likewise the HAC sums of its last pass ([`FitReport::scores`]).
    let fused = report
        .scores
        .take()
        .filter(|_| !weighted)
        .unwrap_or_default();
    let (reported, summary) = dependent_with(
        problem,
        &p,
        g,
        (jtj.as_deref(), fused),
        (iid_se, iid_cov),
        method,
        time_series,
    );
    if let Some((se, cov)) = reported {
        report.covariance = Some(cov);
        report.std_errors = Some(se);
    }
    report.se = Some(summary);
}

/// The standard errors and covariance (paper units, row-major) of `method`
/// (`Auto` resolved with `time_series`) for the parameters `p` of
/// `problem`, and the summary that records them with the iid figures
/// `iid` (standard errors, covariance) beside them. `g` is the derivative
/// of the paper parameters with respect to the internal ones (row-major),
/// `jtj` the fit's own `JᵀWJ` at `p` when it has it (the HAC sandwich's
/// bread; otherwise one pass computes it) and `fused` the HAC sums the fit
/// formed at `p` in its last pass (otherwise [`hac_with`] makes that
/// pass). `None` (the summary then
/// records iid) when `method` is iid or the dependent-residual covariance
/// cannot be formed.
#[allow(clippy::type_complexity)]
pub(crate) fn dependent(
    problem: &dyn Scores,
    p: &[f64],
    g: &[f64],
    (jtj, fused): (Option<&[f64]>, Option<ScoreBlocks>),
    iid: (&[f64], &[f64]),
    method: SeMethod,
    time_series: bool,
) -> (Option<(Vec<f64>, Vec<f64>)>, SeSummary) {
    let fused = FusedSums {
        hac: fused,
        ..FusedSums::default()
    };
    dependent_with(problem, p, g, (jtj, fused), iid, method, time_series)
}

/// The method [`SeMethod::Auto`] stands for on `n` samples of a model of
/// `np` parameters (`time_series`: [`is_time_series`]); other methods as
/// they are.
pub(crate) fn resolve(method: SeMethod, time_series: bool, n: usize, np: usize) -> SeMethod {
    match method {
        // A jackknife over a handful of blocks has as few degrees of
        // freedom, and its one-step refits leave the linear regime: the
        // first 61 samples of a simulated rotation (3 blocks) give 13 133 nT
        // predicted over the sphere for 1 025 nT measured there, HAC 1 297.
        SeMethod::Auto if time_series && jackknife_blocks(n, np) < MIN_AUTO_BLOCKS => SeMethod::Hac,
        SeMethod::Auto if time_series => SeMethod::Jackknife,
        SeMethod::Auto => SeMethod::Iid,
        m => m,
    }
}

/// [`dependent`] with every sum the fit formed at `p` ([`FusedSums`]).
#[allow(clippy::type_complexity)]
pub(crate) fn dependent_with(
    problem: &dyn Scores,
    p: &[f64],
    g: &[f64],
    (jtj, fused): (Option<&[f64]>, FusedSums),
    (iid_se, iid_cov): (&[f64], &[f64]),
    method: SeMethod,
    time_series: bool,
) -> (Option<(Vec<f64>, Vec<f64>)>, SeSummary) {
    let n = problem.samples();
    let np = p.len();
    let asked_iid = method == SeMethod::Iid;
    let method = resolve(method, time_series, n, np);
    let mut summary = SeSummary {
        method: SeMethod::Iid,
        residual_correlation: f64::NAN,
        lags: None,
        blocks: None,
        effective_samples: n as f64,
        iid_std_errors: iid_se.to_vec(),
        iid_covariance: iid_cov.to_vec(),
    };
    let internal = match method {
        SeMethod::Iid | SeMethod::Auto => None,
        SeMethod::Hac => {
            hac_with(problem, p, jtj, fused.hac, fused.hac_all).map(|(c, lags, rho)| {
                summary.lags = Some(lags);
                summary.residual_correlation = rho;
                c
            })
        }
        SeMethod::Jackknife => {
            summary.residual_correlation = residual_correlation(problem, p);
            let g = jackknife_blocks(n, np);
            let c = jackknife_with(problem, p, g, fused.blocks);
            if c.is_some() {
                summary.blocks = Some(g);
            }
            c
        }
    };
    // Shown only beside iid errors asked for by name (a serial pass: 3 % of
    // a plain 10^6-sample fit); NaN when `Auto` chose iid.
    if asked_iid {
        summary.residual_correlation = residual_correlation(problem, p);
    }
    let mut reported = None;
    if let Some(c) = internal {
        let gm = DMatrix::from_row_slice(np, np, g);
        let cov = &gm * c * gm.transpose();
        let se: Vec<f64> = (0..np).map(|i| cov[(i, i)].max(0.0).sqrt()).collect();
        if se.iter().all(|v| v.is_finite()) {
            let mut ratios: Vec<f64> = (0..np)
                .filter(|&i| se[i] > 0.0)
                .map(|i| (iid_se[i] / se[i]).powi(2))
                .collect();
            ratios.sort_by(f64::total_cmp);
            if !ratios.is_empty() {
                let mid = ratios.len() / 2;
                let median = if ratios.len() % 2 == 1 {
                    ratios[mid]
                } else {
                    0.5 * (ratios[mid - 1] + ratios[mid])
                };
                summary.effective_samples = n as f64 * median;
            }
            summary.method = method;
            // nalgebra is column-major; the covariance is symmetric.
            reported = Some((se, cov.iter().copied().collect::<Vec<f64>>()));
        }
    }
    (reported, summary)
}

/// Gives the static fit `report` of `(m, f, weights)` the standard errors
/// of `method` (`Auto`: the jackknife, or HAC on a short series, when
/// `time_series`, else iid), as
/// [`crate::calibrate::select::calibrate`] does: `std_errors` and
/// `covariance` become that method's, [`FitReport::se`] records it with
/// the iid figures.
pub fn attach_static(
    report: &mut FitReport,
    (m, f, weights): (&[[f64; 3]], &[f64], Option<&[f64]>),
    method: SeMethod,
    time_series: bool,
) {
    let model = BasisModel {
        spec: report.model,
        basis: report.basis,
    };
    let problem = ScalarProblem {
        model,
        m,
        f,
        weights,
    };
    let g = model.paper_jacobian();
    attach(report, &problem, &g, method, time_series, weights.is_some());
}

/// [`attach`] for a fit with covariates (their columns in model order,
/// with their specs), updating the covariates' standard errors too. The
/// drift model is rebuilt as [`crate::calibrate::fit::fit_drift`] builds
/// it: each covariate centred on its median and scaled by its standard
/// deviation (1 when that is 0).
pub(crate) fn attach_drift(
    report: &mut FitReport,
    (m, f, weights): crate::calibrate::fit::Data<'_>,
    columns: &[(CovariateSpec, &[f64])],
    method: SeMethod,
    time_series: bool,
) {
    // The fit's own bases when it kept them (one per column), else the
    // columns described as the fit describes them.
    let kept = report
        .drift
        .as_ref()
        .map(|d| &d.bases)
        .filter(|b| b.len() == columns.len());
    let bases: Vec<(CovariateSpec, CovariateBasis)> = match kept {
        Some(kept) => columns
            .iter()
            .zip(kept)
            .map(|((spec, _), b)| (*spec, *b))
            .collect(),
        None => columns
            .iter()
            .map(|(spec, values)| {
                let (reference, spread, _, _) = crate::calibrate::fit::describe(values);
                (
                    *spec,
                    CovariateBasis {
                        reference,
                        spread: if spread > 0.0 { spread } else { 1.0 },
                    },
                )
            })
            .collect(),
    };
    let base = BasisModel {
        spec: report.model,
        basis: report.basis,
    };
    let Ok(model) = DriftModel::new(base, &bases) else {
        return;
    };
    if model.n_params() != report.internal.len() {
        return;
    }
    let mut covariates = [None; MAX_COVARIATES];
    for (k, (_, v)) in columns.iter().enumerate() {
        covariates[k] = Some(*v);
    }
    let problem = DriftProblem {
        model,
        m,
        f,
        covariates,
        weights,
    };
    let g = model.paper_jacobian(&report.internal);
    attach(report, &problem, &g, method, time_series, weights.is_some());
    let ns = model.n_static();
    if let (Some(se), Some(d)) = (report.std_errors.as_ref(), report.drift.as_mut()) {
        let groups = model.group_values(&se[ns..]);
        for (c, s) in d.covariates.iter_mut().zip(groups) {
            c.std_errors = Some(s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::fit::{fit_weighted, FitOptions};
    use crate::model::{ModelSpec, Params};
    use crate::sim::simulate::{rng, synthesize, synthesize_random};
    use rand::RngExt;
    use rand_distr::{Distribution, StandardNormal};

    /// A linear sensor (Table I's scale factors, angles and offsets).
    fn linear_truth() -> Params {
        Params {
            k: [vec![0.9668], vec![0.9813], vec![1.0036]],
            alpha_deg: -0.06628,
            beta_deg: -0.01718,
            gamma_deg: -0.25009,
            offset: [-1009.3, -799.2, -829.7],
        }
    }

    /// The linear parameters in the order of `param_names`.
    fn linear_vector(p: &Params) -> Vec<f64> {
        let mut v: Vec<f64> = p.k.iter().map(|k| k[0]).collect();
        v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
        v.extend(p.offset);
        v
    }

    /// The problem of a linear fit to `(m, f)` at its optimum.
    fn fitted(m: &[[f64; 3]], f: &[f64]) -> (FitReport, BasisModel) {
        let rep = fit_weighted(m, f, None, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
        let model = BasisModel {
            spec: rep.model,
            basis: rep.basis,
        };
        (rep, model)
    }

    /// The Bartlett sum by its definition, `Σ_{|l|<M} (1 − |l|/M) Σ_k s_k
    /// s_{k+l}ᵀ`, from all the scores at once.
    fn naive_long_run(problem: &dyn Scores, p: &[f64], lags: usize) -> Vec<f64> {
        let n = problem.samples();
        let np = p.len();
        let mut s = Vec::new();
        let mut u = Vec::new();
        problem.rows(p, &[(0, n)], Some(&mut s), &mut u);
        let mut o = vec![0.0; np * np];
        for l in 0..lags.min(n) {
            let w = 1.0 - l as f64 / lags as f64;
            for k in 0..n - l {
                for i in 0..np {
                    for j in 0..np {
                        let v = s[k * np + i] * s[(k + l) * np + j];
                        o[i * np + j] += w * v;
                        if l > 0 {
                            o[j * np + i] += w * v;
                        }
                    }
                }
            }
        }
        o
    }

    /// The batch sums of every `L` consecutive blocks of `block` samples,
    /// from the scores one by one (`rows`): `(1/L) Σ_e W_e W_eᵀ` over every
    /// window end `e` (blocks outside the data zero).
    fn naive_batches(problem: &dyn Scores, p: &[f64], block: usize, len: usize) -> Vec<f64> {
        let n = problem.samples();
        let np = p.len();
        let mut sc = Vec::new();
        let mut u = Vec::new();
        problem.rows(p, &[(0, n)], Some(&mut sc), &mut u);
        let nb = n.div_ceil(block);
        let mut o = vec![0.0; np * np];
        for e in 0..nb + len - 1 {
            let lo = (e + 1).saturating_sub(len) * block;
            let hi = ((e + 1) * block).min(n);
            let w: Vec<f64> = (0..np)
                .map(|j| (lo..hi).map(|k| sc[k * np + j]).sum())
                .collect();
            for i in 0..np {
                for j in 0..np {
                    o[i * np + j] += w[i] * w[j] / len as f64;
                }
            }
        }
        o
    }

    /// `a` and `b` agree to `tol` relative to the geometric mean of their
    /// diagonals (P × P).
    fn assert_close(a: &[f64], b: &[f64], np: usize, tol: f64, what: &str) {
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            let scale = (b[(i / np) * (np + 1)] * b[(i % np) * (np + 1)]).sqrt();
            assert!(
                (x - y).abs() <= tol * scale,
                "{what}, entry {i}: {x} vs {y}"
            );
        }
    }

    /// A linear fit to a log with correlated residuals (AR(1), 0.95) of
    /// `n` samples, weighted or not, and the drift problem of the same
    /// samples with a temperature ramp.
    #[allow(clippy::type_complexity)]
    fn correlated(n: usize) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>, Vec<f64>, FitReport) {
        let truth = linear_truth();
        let s = synthesize_random(&truth, n, 49_000.0, 5.0, &mut rng(4));
        let (rep, _) = fitted(&s.m, &s.f);
        let mut f = s.f.clone();
        let mut e = 0.0;
        let mut r = rng(5);
        for v in f.iter_mut() {
            e = 0.95 * e + r.random_range(-3.0..3.0);
            *v += e;
        }
        let w: Vec<f64> = (0..n)
            .map(|k| {
                if k % 13 == 5 {
                    0.0
                } else {
                    r.random_range(0.5..2.0)
                }
            })
            .collect();
        let temp: Vec<f64> = (0..n).map(|k| 20.0 + 10.0 * k as f64 / n as f64).collect();
        (s.m, f, w, temp, rep)
    }

    /// The linear model of `rep` with a linear temperature drift (centred on
    /// 25, scaled by 3) and parameters: `rep`'s, drift terms 1e-3, 2e-3, ….
    fn temperature_drift(rep: &FitReport) -> (DriftModel, Vec<f64>) {
        use crate::model::covariate::{CovariateKind, DriftTerms};
        let base = BasisModel {
            spec: rep.model,
            basis: rep.basis,
        };
        let spec = CovariateSpec {
            kind: CovariateKind::Temperature,
            order: 1,
            terms: DriftTerms::default(),
        };
        let tb = CovariateBasis {
            reference: 25.0,
            spread: 3.0,
        };
        let drift = DriftModel::new(base, &[(spec, tb)]).unwrap();
        let mut pd = rep.internal.clone();
        pd.extend((0..drift.n_params() - pd.len()).map(|j| 1e-3 * (j as f64 + 1.0)));
        (drift, pd)
    }

    /// The HAC pass (lane kernels, pieces joined across their boundaries)
    /// gives the Bartlett sum of the definition with blocks of one sample,
    /// for bandwidths below the piece size, above it and M = 1; every
    /// `window_stride(M)`-th window is within 3 % on the diagonal at
    /// M = 700 (N = 7378); with larger blocks, the batch sums of the scores
    /// one by one; and the lag-1 residual correlation of all pairs.
    #[test]
    fn hac_pass_matches_the_definition() {
        let n = 3 * CHUNK + 1234;
        let (m, f, _, _, rep) = correlated(n);
        let model = BasisModel {
            spec: rep.model,
            basis: rep.basis,
        };
        let problem = ScalarProblem {
            model,
            m: &m,
            f: &f,
            weights: None,
        };
        let p = &rep.internal;
        let pass = score_pass(&problem, p, 1, 1);
        for lags in [1, 7, 700, 2 * CHUNK + 5] {
            let fast = batch_long_run(&pass.pieces(), 9, lags, 1);
            let slow = naive_long_run(&problem, p, lags);
            assert_close(&fast, &slow, 9, 1e-9, &format!("M = {lags}"));
            if lags == 700 {
                let strided = batch_long_run(&pass.pieces(), 9, lags, window_stride(lags));
                for i in 0..9 {
                    let (a, b) = (strided[i * 10], slow[i * 10]);
                    assert!(
                        (a - b).abs() <= 0.03 * b,
                        "M = {lags}, diagonal {i}: {a} vs {b}"
                    );
                }
            }
        }
        for block in [2, 3, 4, 10, 97] {
            let pass = score_pass(&problem, p, block, block);
            assert_eq!(pass.len(), n.div_ceil(block) * 9);
            for len in [1, 4] {
                let fast = batch_long_run(&pass.pieces(), 9, len, 1);
                let slow = naive_batches(&problem, p, block, len);
                assert_close(&fast, &slow, 9, 1e-9, &format!("block {block}, L = {len}"));
            }
        }
        let mut u = Vec::new();
        problem.rows(p, &[(0, n)], None, &mut u);
        let naive =
            u.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / u.iter().map(|v| v * v).sum::<f64>();
        for block in [1, 97] {
            let pass = score_pass(&problem, p, block, block);
            let streamed = pass.lag / pass.sq;
            assert!((naive - streamed).abs() < 1e-12, "{naive} vs {streamed}");
        }
        assert!(naive > 0.3, "{naive}");
    }

    /// The window products of [`batch_long_run`] (lane kernels with the
    /// parameter count rounded up to a compiled size, or one window at a
    /// time above 48) are `(q/L) Σ_e W_e W_eᵀ` of the definition, for block
    /// sums in uneven pieces, windows of one block and of several, strided.
    #[test]
    fn window_products_match_the_definition() {
        let mut r = rng(31);
        for np in [5, 9, 15, 20, 40, 60] {
            let nb = 9001;
            let flat: Vec<f64> = (0..nb * np).map(|_| r.random_range(-1.0..1.0)).collect();
            let cut = [0, 17, 4096, 4100, nb].map(|b| b * np);
            let pieces: Vec<&[f64]> = cut.windows(2).map(|w| &flat[w[0]..w[1]]).collect();
            for (len, q) in [(1, 1), (3, 1), (130, 2), (200, 3)] {
                let fast = batch_long_run(&pieces, np, len, q);
                let mut slow = vec![0.0; np * np];
                for e in (0..nb + len - 1).step_by(q) {
                    let (lo, hi) = ((e + 1).saturating_sub(len), (e + 1).min(nb));
                    let w: Vec<f64> = (0..np)
                        .map(|j| (lo..hi).map(|b| flat[b * np + j]).sum())
                        .collect();
                    for i in 0..np {
                        for j in 0..np {
                            slow[i * np + j] += w[i] * w[j] * q as f64 / len as f64;
                        }
                    }
                }
                assert_close(&fast, &slow, np, 1e-10, &format!("P = {np}, L = {len}"));
            }
        }
    }

    /// The lane kernels of the HAC pass give the sums of the per-sample
    /// path (`rows`), weighted (with zero weights) or not, for the scalar
    /// and the drift problem, blocks of 1 to 97 samples (all of them, or
    /// the first 4 or 5 of each), spans that start inside the data and end
    /// mid-group.
    #[test]
    fn hac_lane_kernels_match_the_per_sample_path() {
        let n = 2 * CHUNK + 777;
        let (m, f, w, temp, rep) = correlated(n);
        let base = BasisModel {
            spec: rep.model,
            basis: rep.basis,
        };
        let (drift, pd) = temperature_drift(&rep);
        let mut covariates = [None; MAX_COVARIATES];
        covariates[0] = Some(&temp[..]);
        for weights in [None, Some(&w[..])] {
            let scalar = ScalarProblem {
                model: base,
                m: &m,
                f: &f,
                weights,
            };
            let drifting = DriftProblem {
                model: drift,
                m: &m,
                f: &f,
                covariates,
                weights,
            };
            let cases: [(&dyn Scores, &[f64]); 2] = [(&scalar, &rep.internal), (&drifting, &pd)];
            for (problem, p) in cases {
                let np = p.len();
                for (block, take) in [
                    (1, 1),
                    (2, 2),
                    (3, 3),
                    (4, 4),
                    (16, 16),
                    (97, 97),
                    (16, 4),
                    (97, 5),
                ] {
                    for (s, e) in [(0, n), (block * 7, n - 2), (block * 11, block * 11 + 5)] {
                        let fast = problem.score_blocks(p, s, e, (block, take));
                        let slow = score_blocks_by_rows(problem, p, s, e, (block, take));
                        let (fast_sums, slow_sums) = (fast.flat(), slow.flat());
                        assert_eq!(fast_sums.len(), slow_sums.len());
                        let scale = slow_sums.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                        for (a, b) in fast_sums.iter().zip(&slow_sums) {
                            assert!(
                                (a - b).abs() <= 1e-12 * scale,
                                "P = {np}, block {block}, {s}..{e}: {a} vs {b}"
                            );
                        }
                        for (a, b) in [
                            (fast.sq, slow.sq),
                            (fast.lag, slow.lag),
                            (fast.first[0], slow.first[0]),
                            (fast.last[0], slow.last[0]),
                        ] {
                            assert!((a - b).abs() <= 1e-12 * slow.sq.max(1e-300), "{a} vs {b}");
                        }
                    }
                }
            }
        }
    }

    /// The drift fit's fused pass ([`DriftProblem::normal_equations_fused`]):
    /// each jackknife block's normal equations and the HAC sums (the first
    /// pass's, and all samples' when it takes only some) are those of the
    /// separate passes at the same point to 1e-12 relative, weighted or not,
    /// for blocks of 1, 3 (split between chunks) and the first 4 of 16.
    /// Then a drift fit asked for the jackknife or the sandwich keeps the
    /// sums of its last stage and reports the standard errors of the
    /// separate passes: to rounding where the sums are at the optimum (LM,
    /// below the warm start), within 1e-4 where they are at the chord
    /// stage's first step, a fraction of a standard error from it.
    #[test]
    fn fused_drift_sums_match_the_separate_passes() {
        use crate::calibrate::fit::{fit_covariates, CovariateInput};
        let n = 9 * CHUNK + 333;
        let (m, f, w, temp, rep) = correlated(n);
        let (drift, pd) = temperature_drift(&rep);
        let spec = drift.covariates[0].expect("a temperature term").0;
        let mut covariates = [None; MAX_COVARIATES];
        covariates[0] = Some(&temp[..]);
        let np = pd.len();
        let close = |a: &[f64], b: &[f64], what: &str| {
            assert_eq!(a.len(), b.len(), "{what}");
            let scale = b.iter().fold(0.0f64, |s, v| s.max(v.abs()));
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() <= 1e-12 * scale, "{what}: {x} vs {y}");
            }
        };
        for weights in [None, Some(&w[..])] {
            let problem = DriftProblem {
                model: drift,
                m: &m,
                f: &f,
                covariates,
                weights,
            };
            let spans = jackknife_bounds(n, np);
            for bt in [(1, 1), (3, 3), (16, 4)] {
                let (parts, hac) = problem.normal_equations_fused(&pd, &spans, Some(bt));
                assert_eq!(parts.len(), spans.len());
                for (part, &(s, e)) in parts.iter().zip(&spans) {
                    let alone = problem.block_normal_equations(&pd, s, e);
                    close(&part.jtj, &alone.jtj, "block JᵀJ");
                    close(&part.jtr, &alone.jtr, "block Jᵀr");
                    close(&[part.ssr], &[alone.ssr], "block Σr²");
                    assert_eq!(part.count, alone.count);
                }
                let (first, all) = hac.expect("the lane kernels apply");
                let checks = [(Some(first), bt.1), (all, bt.0)];
                assert_eq!(checks[1].0.is_some(), bt.1 < bt.0);
                for (sums, take) in checks {
                    let Some(sums) = sums else { continue };
                    let alone = score_pass(&problem, &pd, bt.0, take);
                    close(&sums.flat(), &alone.flat(), "HAC block sums");
                    close(&[sums.sq, sums.lag], &[alone.sq, alone.lag], "HAC lag sums");
                }
            }
        }
        let input = [CovariateInput {
            spec,
            column: "T",
            unit: "C",
            values: &temp,
        }];
        let columns = [(spec, &temp[..])];
        for size in [n, 60_000] {
            let (m, f, _, temp, _) = correlated(size);
            let input = [CovariateInput {
                values: &temp,
                ..input[0]
            }];
            let columns = [(columns[0].0, &temp[..])];
            for method in [SeMethod::Jackknife, SeMethod::Hac] {
                let options = FitOptions {
                    se: Some(method),
                    ..FitOptions::new(ModelSpec::LINEAR)
                };
                let fused = fit_covariates((&m, &f, None), &input, &options, true).unwrap();
                let kept = fused.scores.as_ref().expect("the drift stage's sums");
                match method {
                    SeMethod::Hac => assert!(kept.hac.is_some()),
                    _ => assert!(kept.blocks.is_some()),
                }
                let mut plain = fused.clone();
                plain.scores = None;
                let mut with = fused;
                for r in [&mut with, &mut plain] {
                    attach_drift(r, (&m, &f, None), &columns, method, true);
                    assert_eq!(r.se.as_ref().unwrap().method, method);
                }
                let tol = if size > crate::calibrate::fit::WARM_START_ABOVE {
                    1e-4
                } else {
                    1e-10
                };
                let (a, b) = (with.std_errors.unwrap(), plain.std_errors.unwrap());
                for (x, y) in a.iter().zip(&b) {
                    assert!((x - y).abs() <= tol * y, "{size} {method}: {x} vs {y}");
                }
            }
        }
    }

    /// The HAC sums formed inside the normal-equations pass are those of
    /// the pass of their own (to rounding: chunks of CHUNK samples join
    /// where the pieces did), for blocks of 1, 2, 3 (split between
    /// chunks) and the first 4 of 16, correlated and weighted samples; and
    /// a warm-started fit asked for the sandwich (`FitOptions::se`) keeps
    /// the sums at its optimum and reports the standard errors of the
    /// sandwich attached to the plain fit.
    #[test]
    fn fused_hac_sums_match_the_separate_pass() {
        let n = 9 * CHUNK + 333;
        let (m, f, w, _, rep) = correlated(n);
        let model = BasisModel {
            spec: rep.model,
            basis: rep.basis,
        };
        let p = &rep.internal;
        for weights in [None, Some(&w[..])] {
            let problem = ScalarProblem {
                model,
                m: &m,
                f: &f,
                weights,
            };
            for bt in [(1, 1), (2, 2), (3, 3), (16, 4)] {
                let (ne, fused) = problem.normal_equations_scored(p, bt);
                assert_eq!(ne, problem.normal_equations(p), "{bt:?}");
                let alone = score_pass(&problem, p, bt.0, bt.1);
                let (fused_sums, alone_sums) = (fused.flat(), alone.flat());
                assert_eq!(fused_sums.len(), alone_sums.len(), "{bt:?}");
                assert_eq!((fused.start, fused.end, fused.base), (0, n, 0));
                let scale = alone_sums.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                for (a, b) in fused_sums.iter().zip(&alone_sums) {
                    assert!((a - b).abs() <= 1e-13 * scale, "{bt:?}: {a} vs {b}");
                }
                for (a, b) in [(fused.sq, alone.sq), (fused.lag, alone.lag)] {
                    assert!((a - b).abs() <= 1e-12 * alone.sq, "{bt:?}: {a} vs {b}");
                }
            }
        }
        let truth = linear_truth();
        let s = synthesize_random(&truth, 50_000, 49_000.0, 5.0, &mut rng(23));
        let options = FitOptions {
            se: Some(SeMethod::Hac),
            ..FitOptions::new(ModelSpec::LINEAR)
        };
        let fused = fit_weighted(&s.m, &s.f, None, &options).unwrap();
        let kept = fused.scores.as_ref().and_then(|s| s.hac.as_ref());
        let kept = kept.expect("the sums of the last stage");
        assert_eq!(kept.len(), s.m.len().div_ceil(hac_block(s.m.len())) * 9);
        let with = crate::calibrate::fit::fit(&s, &options).unwrap();
        assert_eq!(with.se.as_ref().unwrap().method, SeMethod::Hac);
        let (mut plain, _) = fitted(&s.m, &s.f);
        assert!(plain.scores.is_none());
        attach_static(&mut plain, (&s.m, &s.f, None), SeMethod::Hac, false);
        assert_eq!(with.internal, plain.internal);
        let (a, b) = (with.std_errors.unwrap(), plain.std_errors.unwrap());
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 1e-12 * y, "{x} vs {y}");
        }
    }

    /// The ratio, per parameter, of the mean reported standard error to the
    /// spread of the estimates over repetitions, for each method.
    fn se_over_spread(
        reps: usize,
        data: &dyn Fn(u64) -> (Vec<[f64; 3]>, Vec<f64>),
        methods: &[SeMethod],
    ) -> Vec<Vec<f64>> {
        let truth = linear_vector(&linear_truth());
        let mut est: Vec<Vec<f64>> = Vec::new();
        let mut se_sum = vec![vec![0.0; truth.len()]; methods.len()];
        for seed in 0..reps as u64 {
            let (m, f) = data(seed);
            let (rep, _) = fitted(&m, &f);
            est.push(linear_vector(&rep.params));
            for (k, &method) in methods.iter().enumerate() {
                let mut r = rep.clone();
                attach_static(&mut r, (&m, &f, None), method, false);
                assert_eq!(r.se.as_ref().unwrap().method, method);
                for (a, b) in se_sum[k].iter_mut().zip(r.std_errors.as_ref().unwrap()) {
                    *a += b;
                }
            }
        }
        let spread: Vec<f64> = (0..truth.len())
            .map(|j| {
                let mean = est.iter().map(|e| e[j]).sum::<f64>() / reps as f64;
                (est.iter().map(|e| (e[j] - mean).powi(2)).sum::<f64>() / (reps - 1) as f64).sqrt()
            })
            .collect();
        se_sum
            .iter()
            .map(|s| {
                (0..truth.len())
                    .map(|j| s[j] / reps as f64 / spread[j])
                    .collect()
            })
            .collect()
    }

    /// Independent noise: all three methods match the spread of the
    /// estimates over 300 repetitions (ratio 0.85-1.15 for every parameter).
    #[test]
    fn all_methods_match_the_spread_on_independent_noise() {
        let truth = linear_truth();
        let data = |seed: u64| {
            let s = synthesize_random(&truth, 400, 49_000.0, 5.0, &mut rng(1000 + seed));
            (s.m, s.f)
        };
        let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
        let ratios = se_over_spread(300, &data, &methods);
        for (method, r) in methods.iter().zip(&ratios) {
            eprintln!("iid noise, {method}: {r:.3?}");
            assert!(
                r.iter().all(|x| (0.85..=1.15).contains(x)),
                "{method}: {r:?}"
            );
        }
    }

    /// A slow turn over the sphere (a spiral of 12 turns from pole to pole)
    /// in a 49 000 nT field, `n` samples, readings without noise and the
    /// reference with AR(1) noise of correlation `rho` between neighbours
    /// (marginal standard deviation 5 nT).
    fn ar1_log(n: usize, rho: f64, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>) {
        let b: Vec<[f64; 3]> = (0..n)
            .map(|k| {
                let t = (k as f64 + 0.5) / n as f64;
                let z = 1.0 - 2.0 * t;
                let a = 12.0 * std::f64::consts::TAU * t;
                let r = (1.0 - z * z).sqrt();
                [r * a.cos(), r * a.sin(), z].map(|x| x * 49_000.0)
            })
            .collect();
        let mut g = rng(seed);
        let s = synthesize(&linear_truth(), &b, 0.0, &mut g);
        let sd = 5.0 * (1.0 - rho * rho).sqrt();
        let e0: f64 = StandardNormal.sample(&mut g);
        let mut e = 5.0 * e0;
        let f =
            s.f.iter()
                .map(|f| {
                    let z: f64 = StandardNormal.sample(&mut g);
                    e = rho * e + sd * z;
                    f + e
                })
                .collect();
        (s.m, f)
    }

    /// AR(1) residuals with correlation 0.9 along a slowly turning log of
    /// 8000 samples: the iid formula is about √((1 + ρ)/(1 − ρ)) = 4.4
    /// times too small (measured 0.22-0.23 of the spread over 400
    /// repetitions), the block jackknife matches the spread (0.85-1.15;
    /// measured 0.96-1.13), the HAC sandwich is within 0.80-1.15.
    #[test]
    fn hac_and_jackknife_match_the_spread_on_ar1_residuals() {
        let data = |seed: u64| ar1_log(8000, 0.9, 5000 + seed);
        let (m, f) = data(0);
        assert!(is_time_series(&m, false));
        let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
        let ratios = se_over_spread(400, &data, &methods);
        for (method, r) in methods.iter().zip(&ratios) {
            eprintln!("AR(1) 0.9, {method}: {r:.3?}");
        }
        assert!(
            ratios[0].iter().all(|x| (0.15..=0.35).contains(x)),
            "iid: {:?}",
            ratios[0]
        );
        // The Bartlett kernel's weights 1 - l/M shrink the lagged sums:
        // with M = 103 the variance is short by about Σ|l|ρ^l / Σρ^|l| / M
        // ≈ 9 % for ρ = 0.9 (measured 0.84-0.91 of the spread here).
        assert!(
            ratios[1].iter().all(|x| (0.80..=1.15).contains(x)),
            "hac: {:?}",
            ratios[1]
        );
        assert!(
            ratios[2].iter().all(|x| (0.85..=1.15).contains(x)),
            "jackknife: {:?}",
            ratios[2]
        );
        let _ = f;
    }

    /// The HAC sandwich with the fit's own `JᵀJ` as its bread gives the
    /// figures of the bread recomputed at the optimum; on 2^17 samples
    /// with independent noise it sums the scores in blocks of 2 (batch
    /// means with at least that bandwidth), within 2 % of the Bartlett sum
    /// over every window with blocks of one sample.
    #[test]
    fn hac_reuses_the_fits_bread_and_caps_the_windows() {
        let truth = linear_truth();
        let n = 1 << 17;
        let s = synthesize_random(&truth, n, 49_000.0, 5.0, &mut rng(21));
        let (rep, model) = fitted(&s.m, &s.f);
        assert!(rep.jtj.is_some());
        let mut reused = rep.clone();
        attach_static(&mut reused, (&s.m, &s.f, None), SeMethod::Hac, false);
        let mut fresh = rep.clone();
        fresh.jtj = None;
        attach_static(&mut fresh, (&s.m, &s.f, None), SeMethod::Hac, false);
        let (a, b) = (reused.std_errors.unwrap(), fresh.std_errors.unwrap());
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 1e-9 * y, "{x} vs {y}");
        }
        let problem = ScalarProblem {
            model,
            m: &s.m,
            f: &s.f,
            weights: None,
        };
        let p = &rep.internal;
        let lags = reused.se.as_ref().unwrap().lags.unwrap();
        let block = hac_block(n);
        assert_eq!(block, 2);
        assert!(lags >= block && lags % block == 0, "lags {lags}");
        let every = score_pass(&problem, p, 1, 1);
        let all = batch_long_run(&every.pieces(), 9, lags, 1);
        let blocks = score_pass(&problem, p, block, block);
        let capped = batch_long_run(&blocks.pieces(), 9, lags / block, 1);
        assert_eq!(blocks.len(), HAC_WINDOWS * 9);
        for i in 0..9 {
            let (x, y) = (capped[i * 10], all[i * 10]);
            assert!((x - y).abs() <= 0.02 * y, "diagonal {i}: {x} vs {y}");
        }
    }

    /// On a long log with independent noise (2^19 samples, blocks of 8)
    /// the HAC pass stops after the first 4 samples of every block
    /// (bandwidth 4): its covariance is within 3 % on the diagonal of the
    /// batch means over every sample, and its residual correlation within
    /// 0.01 of the one over all pairs.
    #[test]
    fn hac_on_a_long_log_with_short_memory_evaluates_a_fraction() {
        let truth = linear_truth();
        let n = 1 << 19;
        let s = synthesize_random(&truth, n, 49_000.0, 5.0, &mut rng(22));
        let (rep, model) = fitted(&s.m, &s.f);
        let problem = ScalarProblem {
            model,
            m: &s.m,
            f: &s.f,
            weights: None,
        };
        let p = &rep.internal;
        let block = hac_block(n);
        assert_eq!(block, 8);
        let (c, lags, rho) = hac_internal(&problem, p, rep.jtj.as_deref(), None).unwrap();
        assert_eq!(lags, SPARSE_RUN);
        let all = score_pass(&problem, p, block, block);
        let dense = batch_long_run(&all.pieces(), 9, 1, 1);
        let b = inverse(&DMatrix::from_row_slice(9, 9, rep.jtj.as_ref().unwrap())).unwrap();
        let o = DMatrix::from_row_slice(9, 9, &dense);
        let d = &b * o * &b * (n as f64 / (n - 9) as f64);
        for i in 0..9 {
            let (x, y) = (c[(i, i)], d[(i, i)]);
            assert!((x - y).abs() <= 0.03 * y, "diagonal {i}: {x} vs {y}");
        }
        assert!((rho - all.lag / all.sq).abs() < 0.01, "{rho}");
    }

    /// The one-step jackknife reaches the LM refits' estimates: its
    /// standard errors are within 1 % of the refits'.
    #[test]
    fn one_step_jackknife_matches_lm_refits() {
        let (m, f) = ar1_log(3000, 0.9, 77);
        let (rep, model) = fitted(&m, &f);
        let problem = ScalarProblem {
            model,
            m: &m,
            f: &f,
            weights: None,
        };
        let p = &rep.internal;
        let one = jackknife_internal(&problem, p, 20).unwrap();
        let refit = jackknife_refit(&problem, None, p, 20, &LmOptions::default());
        for i in 0..p.len() {
            let (a, b) = (one[(i, i)].sqrt(), refit[(i, i)].sqrt());
            assert!((a - b).abs() <= 0.01 * b, "parameter {i}: {a} vs {b}");
        }
    }
}
