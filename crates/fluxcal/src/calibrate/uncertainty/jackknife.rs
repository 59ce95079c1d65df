//! The delete-one-block jackknife: one-step refits of each block from the
//! fit's normal equations.

use crate::calibrate::problem::scores::Scores;
#[cfg(test)]
use crate::calibrate::problem::scores::{Dyn, Reweight};
use crate::calibrate::uncertainty::hac::inverse;
use crate::calibrate::uncertainty::method::block_bounds;
use crate::numeric::accumulate::NormalEquations;
#[cfg(test)]
use crate::solve::lm::levenberg_marquardt;
#[cfg(test)]
use crate::solve::lm::LmOptions;
#[cfg(test)]
use crate::solve::lm::WARM_DAMPING;
use nalgebra::{DMatrix, DVector};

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
