//! The Newey–West (HAC) sandwich with the Andrews bandwidth: the
//! residual correlation, the score pass and its windowed long-run sums.

use crate::calibrate::problem::lanes::by_param_count;
use crate::calibrate::problem::scores::{ScoreBlocks, Scores};
use crate::calibrate::uncertainty::method::RHO_PAIRS;
use crate::calibrate::uncertainty::method::{hac_runs, ANDREWS_BARTLETT, SPARSE_RUN};
use crate::model::MAX_PARAMS;
use crate::numeric::accumulate::{
    has_avx, subsample_indices, LaneGroup, LaneNormal, NormalEquations, CHUNK, LANES,
    SEQUENTIAL_MAX,
};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

/// Lag-1 correlation `Σ u_k·u_{k+1} / Σ |u_k|²` of the residuals `u = √w r`
/// at `p` (for a vector reference `u_k` is the 3-vector `ρ_k`, so the
/// correlation is pooled over its components): over all pairs, streamed
/// over chunks (each chunk also evaluates the sample after its end, so the
/// pairs across chunk boundaries are counted), up to `RHO_PAIRS` pairs;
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
pub(crate) fn window_stride(len: usize) -> usize {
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
pub(crate) fn window_products<F, W>(count: usize, np: usize, make: &F) -> Vec<Vec<f64>>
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
pub(crate) fn lane_products<const P: usize, W: FnMut(usize, &mut [f64])>(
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
pub(crate) fn window_sum(parts: Vec<Vec<f64>>, np: usize, scale: f64) -> Vec<f64> {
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
pub(crate) fn bread(problem: &dyn Scores, p: &[f64]) -> Option<DMatrix<f64>> {
    let mut ne = problem.normal_equations(p);
    ne.symmetrize();
    let n = ne.n;
    inverse(&DMatrix::from_row_slice(n, n, &ne.jtj))
}

/// The inverse of a symmetric positive definite `jtj`, equilibrated before
/// the Cholesky inversion as in the iid covariance; `None` when singular.
pub(crate) fn inverse(jtj: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = jtj.nrows();
    let d = DVector::from_fn(n, |i, _| 1.0 / jtj[(i, i)].max(f64::MIN_POSITIVE).sqrt());
    let scaled = DMatrix::from_fn(n, n, |i, j| jtj[(i, j)] * d[i] * d[j]);
    let inv = nalgebra::linalg::Cholesky::new(scaled)?.inverse();
    Some(DMatrix::from_fn(n, n, |i, j| inv[(i, j)] * d[i] * d[j]))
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
