//! Standard errors that allow for dependent residuals.
//!
//! The covariance of [`crate::calibrate::fit::fit`], `(JᵀWJ)⁻¹ σ²` with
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
//! of `b = ⌈N/2^16⌉` samples (`HAC_WINDOWS`; `b = 1` up to 2^16 samples)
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
//! `G` contiguous blocks (`JACKKNIFE_BLOCKS`, more for models with more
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
//! above [`crate::calibrate::uncertainty::method::TIME_SERIES_CORRELATION`], or a
//! fit with a time covariate — the block jackknife (the HAC sandwich when
//! the series is too short for `MIN_AUTO_BLOCKS` blocks); otherwise the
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

pub(crate) mod hac;
pub(crate) mod jackknife;
pub(crate) mod method;
#[cfg(test)]
mod tests;

use crate::calibrate::fit::options::FitReport;
use crate::calibrate::problem::drift::DriftProblem;
use crate::calibrate::problem::scalar::ScalarProblem;
use crate::calibrate::problem::scores::{FusedSums, ScoreBlocks, Scores};
use crate::calibrate::uncertainty::hac::{hac_with, residual_correlation};
use crate::calibrate::uncertainty::jackknife::jackknife_with;
use crate::calibrate::uncertainty::method::{jackknife_blocks, resolve};
use crate::model::covariate::{CovariateBasis, CovariateSpec, DriftModel, MAX_COVARIATES};
use crate::model::BasisModel;
pub use hac::andrews_bandwidth;
pub use method::{is_time_series, SeMethod, SeSummary};
use nalgebra::DMatrix;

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
/// drift model is rebuilt as [`crate::calibrate::fit::drift::fit_drift`] builds
/// it: each covariate centred on its median and scaled by its standard
/// deviation (1 when that is 0).
pub(crate) fn attach_drift(
    report: &mut FitReport,
    (m, f, weights): crate::calibrate::fit::options::Data<'_>,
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
                let (reference, spread, _, _) = crate::calibrate::fit::drift::describe(values);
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
