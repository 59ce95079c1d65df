//! The scalar problem of paper eq. 7: `r_k = |B(m_k)| - F_k`, its lane
//! kernels (AVX where the CPU has it), its weighed and scored variants
//! and its per-sample scores.

use crate::calibrate::problem::lanes::{by_param_count, GroupSink};
#[cfg(test)]
use crate::calibrate::problem::scores::Reweight;
use crate::calibrate::problem::scores::{
    lane_score_blocks, BlockSums, LaneScores, ScoreBlocks, Scores,
};
use crate::model::{BasisModel, Lanes, Prepared, MAX_PARAMS};
use crate::numeric::accumulate::{chunked, has_avx, LaneGroup, LaneNormal, NormalEquations, LANES};
use crate::solve::lm::Problem;

/// The scalar-calibration problem: residuals `|B'(t_k)| - F_k / f_scale` in
/// the basis of `model`, optionally weighted.
#[derive(Debug, Clone, Copy)]
pub struct ScalarProblem<'a> {
    /// Model and basis.
    pub model: BasisModel,
    /// Raw readings, input units.
    pub m: &'a [[f64; 3]],
    /// Reference magnitudes, reference units.
    pub f: &'a [f64],
    /// Per-sample weights (all 1 when `None`).
    pub weights: Option<&'a [f64]>,
}

/// How [`ScalarProblem`]'s kernels weigh each sample beyond its
/// `weights`: a 0/1 mask (a robust fit's kept rows, a fold's training
/// rows) instead of a weight vector, and Huber's weights computed from
/// the residual inside the pass. With a threshold `t` (basis units), the
/// sample's weight is `w_k = min(1, t/|r_k|)` at the current parameters and
/// its cost Huber's `ρ(r) = r²` for `|r| ≤ t`, `2t|r| − t²` beyond (so that
/// `∂ρ/∂r = 2 w r`, the gradient of the weighted sums): the normal
/// equations `(JᵀWJ, JᵀWr)` of one pass are one step of iteratively
/// reweighted least squares, which never raises `Σρ` (the quadratic
/// `Σ w (r + Jδ)²` lies above it), and LM's accepted steps lower `Σρ`
/// itself. The fixed point, `Σ ψ(r_k) ∂r_k/∂p = 0` with `ψ(r) = w r`, is the
/// fixed point of reweighting between whole fits.
///
/// With `newton`, the normal matrix weighs each sample by `ρ''/2` instead:
/// 1 within the threshold, 0 beyond (times the mask), while the gradient
/// stays `Σ ψ(r_k) ∂r_k/∂p` (the samples beyond add `t sign(r_k) ∂r_k/∂p`).
/// That is the Gauss–Newton model of `Σρ` itself (the Newton step of an
/// M-estimator, Huber 1981 §7.8), so the steps converge quadratically
/// once the set of samples beyond the threshold stops changing, where the
/// reweighting steps converge linearly (about 7× per pass at `c = 1.345`
/// under Gaussian noise); the fixed point is the same. The normal matrix
/// of such a pass is not `JᵀWJ`: the covariance comes from a pass without
/// `newton` at the optimum.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Weighing<'a> {
    /// Rows used (the others weigh 0); all when `None`.
    pub(crate) mask: Option<&'a [bool]>,
    /// Huber threshold in basis units; `f64::INFINITY` for least squares.
    pub(crate) huber: f64,
    /// Newton's normal matrix (`ρ''` weights) instead of the reweighting's.
    pub(crate) newton: bool,
}

/// A [`ScalarProblem`] with a [`Weighing`]: the robust fits' problem.
#[derive(Debug, Clone, Copy)]
pub(crate) struct WeighedProblem<'a> {
    /// The problem (its `weights` multiply the mask's).
    pub(crate) base: ScalarProblem<'a>,
    /// Mask and Huber threshold.
    pub(crate) weighing: Weighing<'a>,
}

impl WeighedProblem<'_> {
    /// The normal equations `(JᵀWJ, JᵀWr)` at `p` with the Huber weights
    /// at `p`, `Σ w r²` (the cost of the weighted least-squares problem
    /// whose optimum `p` is, for the covariance `σ² = Σwr²/(N − P)`) and
    /// the number of rows of weight above 0: one pass.
    pub(crate) fn weighted_normal(&self, p: &[f64]) -> (NormalEquations, f64, usize) {
        let prep = self.base.model.prepare(p);
        let (ne, (ssr, n)) = by_param_count!(prep.n_params(), K => {
            self.base
                .normal_equations_fixed::<K, true, WeightedSsr>(&prep, &self.weighing, (1, 1))
        });
        (ne, ssr, n)
    }
}

/// `Σ w r²` and the number of samples of weight above 0 of the groups of
/// a pass ([`WeighedProblem::weighted_normal`]).
#[derive(Default)]
pub(crate) struct WeightedSsr {
    pub(crate) ssr: Lanes,
    pub(crate) used: usize,
}

impl<const P: usize> GroupSink<P> for WeightedSsr {
    type Out = (f64, usize);
    #[inline(always)]
    fn span(_: usize, _: usize, _: usize, _: (usize, usize)) -> Self {
        WeightedSsr::default()
    }
    #[inline(always)]
    fn add(&mut self, _: usize, _: &[Lanes; P], r: &Lanes, w: &Lanes, used: usize) {
        for l in 0..LANES {
            self.ssr[l] += w[l] * r[l] * r[l];
        }
        self.used += w[..used].iter().filter(|&&x| x > 0.0).count();
    }
    #[inline(always)]
    fn finish(self) -> Self::Out {
        (self.ssr.iter().fold(0.0, |s, v| s + v), self.used)
    }
    #[inline(always)]
    fn join(total: &mut Self::Out, part: Self::Out, _: usize, _: (usize, usize)) {
        total.0 += part.0;
        total.1 += part.1;
    }
}

/// Per-lane sums of a Huber pass beside its normal equations: `ρ − w r²`
/// and, for a Newton pass ([`Weighing::newton`]), the gradient `Σ ψ(r)
/// ∂r/∂p` of the samples beyond the threshold (normal-matrix weight 0).
#[derive(Debug, Clone, Copy)]
pub(crate) struct HuberLanes<const P: usize> {
    pub(crate) rho: Lanes,
    pub(crate) grad: [Lanes; P],
}

impl<const P: usize> Default for HuberLanes<P> {
    fn default() -> Self {
        HuberLanes {
            rho: [0.0; LANES],
            grad: [[0.0; LANES]; P],
        }
    }
}

/// The plain weighing of [`ScalarProblem`]'s own [`Problem`] impl.
pub(crate) const PLAIN: Weighing<'static> = Weighing {
    mask: None,
    huber: f64::INFINITY,
    newton: false,
};

/// Rows per block of [`ScalarProblem::fold_residuals`].
pub(crate) const RESIDUAL_BLOCK: usize = 4096;

impl ScalarProblem<'_> {
    /// Folds the residuals `|B| - F` (reference units) at internal
    /// parameters `p` block by block, in parallel: `k(acc, start, r)` gets
    /// the residuals `r` of rows `start..start + r.len()` (blocks of
    /// [`RESIDUAL_BLOCK`] rows, computed by the lane kernel of the cost
    /// pass), and `merge` joins the accumulators.
    pub(crate) fn fold_residuals<T: Send>(
        &self,
        p: &[f64],
        init: impl Fn() -> T + Sync + Send,
        k: impl Fn(&mut T, usize, &[f64]) + Sync + Send,
        merge: impl Fn(T, T) -> T + Sync + Send,
    ) -> T {
        use rayon::prelude::*;
        let prep = self.model.prepare(p);
        self.m
            .par_chunks(RESIDUAL_BLOCK)
            .enumerate()
            .fold(&init, |mut acc, (b, chunk)| {
                let start = b * RESIDUAL_BLOCK;
                let mut r = [0.0; RESIDUAL_BLOCK];
                self.residuals_into(&prep, start, chunk, &mut r[..chunk.len()]);
                k(&mut acc, start, &r[..chunk.len()]);
                acc
            })
            .reduce(&init, &merge)
    }

    /// The residuals `|B| - F` (reference units) under `prep` of the rows
    /// `chunk` (from index `start` on) into `out`, by the lane kernel of
    /// the cost pass.
    #[inline]
    pub(crate) fn residuals_into(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        out: &mut [f64],
    ) {
        let fs = self.model.basis.f_scale;
        let mut at = 0;
        while at < chunk.len() {
            let (readings, used) = group(chunk, at);
            let t = self.model.to_basis_lanes(&readings);
            let mag = prep.magnitude_lanes::<0>(&t, None);
            for l in 0..used {
                out[at + l] = mag[l] * fs - self.f[start + at + l];
            }
            at += LANES;
        }
    }

    /// Residuals in input units at internal parameters `p` (`|B| - F`).
    pub fn residuals(&self, p: &[f64]) -> Vec<f64> {
        let fs = self.model.basis.f_scale;
        let prep = self.model.prepare(p);
        self.m
            .iter()
            .zip(self.f)
            .map(|(m, f)| prep.magnitude(self.model.to_basis(*m), None) * fs - f)
            .collect()
    }

    /// The normal equations with the gradient held in `P` (≥ the number of
    /// parameters) slots, [`LANES`] samples at a time: each chunk in a
    /// [`LaneNormal`] of fixed size, so that the model evaluation and the
    /// rank-1 updates are unrolled and vectorised; every group of samples
    /// also goes to a sink `S` (of blocks `bt`), whose sums come back
    /// beside them.
    pub(crate) fn normal_equations_fixed<const P: usize, const H: bool, S: GroupSink<P>>(
        &self,
        prep: &Prepared,
        wt: &Weighing,
        bt: (usize, usize),
    ) -> (NormalEquations, S::Out) {
        let n = prep.n_params();
        let avx = has_avx();
        chunked(
            self.m,
            || (NormalEquations::new(n), S::Out::default()),
            |(ne, out), start, chunk| {
                let mut sink = S::span(n, start, start + chunk.len(), bt);
                let (acc, extra) = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.normal_chunk_avx::<P, H, S>(prep, start, chunk, wt, &mut sink)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.normal_chunk::<P, false, H, S>(prep, start, chunk, wt, &mut sink)
                };
                *ne = acc.reduce(n);
                if H {
                    // Huber's cost beyond the threshold: ρ − w r².
                    ne.ssr += extra.rho.iter().fold(0.0, |s, v| s + v);
                    if wt.newton {
                        // The gradient of the samples beyond it.
                        for (j, g) in extra.grad.iter().take(n).enumerate() {
                            ne.jtr[j] += g.iter().fold(0.0, |s, v| s + v);
                        }
                    }
                }
                *out = sink.finish();
            },
            |(ne, out), (part, part_out)| {
                ne.merge(part);
                S::join(out, part_out, n, bt);
            },
        )
    }

    /// The normal equations at `p` under `wt`.
    pub(crate) fn normal_equations_with<const H: bool>(
        &self,
        p: &[f64],
        wt: &Weighing,
    ) -> NormalEquations {
        let prep = self.model.prepare(p);
        by_param_count!(prep.n_params(), K => {
            self.normal_equations_fixed::<K, H, ()>(&prep, wt, (1, 1)).0
        })
    }

    /// The cost at `p` under `wt`.
    pub(crate) fn cost_with<const H: bool>(&self, p: &[f64], wt: &Weighing) -> f64 {
        let prep = self.model.prepare(p);
        let avx = has_avx();
        chunked(
            self.m,
            || 0.0,
            |acc, start, chunk| {
                *acc = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.cost_chunk_avx::<H>(&prep, start, chunk, wt)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.cost_chunk::<H>(&prep, start, chunk, wt)
                };
            },
            |a, b| *a += b,
        )
    }

    /// The sums of one chunk (samples from index `start` on); each group
    /// of samples also goes to `sink` (with the normal-matrix weights).
    #[inline(always)]
    pub(crate) fn normal_chunk<const P: usize, const AVX: bool, const H: bool, S: GroupSink<P>>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        wt: &Weighing,
        sink: &mut S,
    ) -> (LaneNormal<P>, HuberLanes<P>) {
        let mut acc = LaneNormal::<P>::default();
        let mut extra = HuberLanes::<P>::default();
        // With AVX, two groups per update (`add2_avx`): the same bits.
        let step = if AVX { 2 * LANES } else { LANES };
        let mut ga = [[0.0; LANES]; P];
        let mut gb = [[0.0; LANES]; P];
        // A plain loop, not a closure: the body must inline into the AVX
        // version.
        let mut at = 0;
        while at < chunk.len() {
            let (ra, wa, used_a) =
                self.gradient_lanes::<P, H>(prep, start, chunk, at, &mut ga, wt, &mut extra);
            sink.add(start + at, &ga, &ra, &wa, used_a);
            let a = LaneGroup {
                g: &ga,
                r: &ra,
                w: &wa,
                used: used_a,
            };
            if AVX && at + LANES < chunk.len() {
                let (rb, wb, used_b) = self.gradient_lanes::<P, H>(
                    prep,
                    start,
                    chunk,
                    at + LANES,
                    &mut gb,
                    wt,
                    &mut extra,
                );
                sink.add(start + at + LANES, &gb, &rb, &wb, used_b);
                let b = LaneGroup {
                    g: &gb,
                    r: &rb,
                    w: &wb,
                    used: used_b,
                };
                // SAFETY: only `normal_chunk_avx`, which requires AVX, sets AVX.
                unsafe { acc.add_groups::<AVX>(a, Some(b)) }
            } else {
                // SAFETY: as above.
                unsafe { acc.add_groups::<AVX>(a, None) }
            }
            at += step;
        }
        (acc, extra)
    }

    /// The gradients (into `g`), residuals and weights of the group of
    /// samples from `chunk[at]` on, with zeros in the lanes past the
    /// chunk's end, and how many lanes are samples; with `H`, Huber's
    /// `ρ − w r²` and (with `wt.newton`) the gradient of the samples beyond
    /// the threshold added to `extra`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn gradient_lanes<const P: usize, const H: bool>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        at: usize,
        g: &mut [[f64; LANES]; P],
        wt: &Weighing,
        extra: &mut HuberLanes<P>,
    ) -> (Lanes, Lanes, usize) {
        let (readings, used) = group(chunk, at);
        let t = self.model.to_basis_lanes(&readings);
        let mag = prep.magnitude_lanes(&t, Some(g));
        let (r, w, x, q) = self.residual_lanes::<H>(start + at, &mag, used, wt);
        if H {
            for l in 0..LANES {
                extra.rho[l] += x[l];
            }
        }
        if used < LANES {
            // Unused lanes add exact zeros.
            for gj in g.iter_mut() {
                gj[used..].fill(0.0);
            }
        }
        if H && wt.newton {
            for (acc, gj) in extra.grad.iter_mut().zip(g.iter()) {
                for l in 0..LANES {
                    acc[l] += gj[l] * q[l];
                }
            }
        }
        (r, w, used)
    }

    /// [`ScalarProblem::normal_chunk`] compiled for AVX: four lanes per
    /// instruction instead of two. AVX adds no fused multiply-add, so every
    /// operation rounds as in the portable code and the sums are the same
    /// bits on every x86_64 CPU.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    pub(crate) unsafe fn normal_chunk_avx<const P: usize, const H: bool, S: GroupSink<P>>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        wt: &Weighing,
        sink: &mut S,
    ) -> (LaneNormal<P>, HuberLanes<P>) {
        self.normal_chunk::<P, true, H, S>(prep, start, chunk, wt, sink)
    }

    /// `Σ w r²` (with `H`, `Σ ρ`) of one chunk (samples from index `start`
    /// on).
    #[inline(always)]
    pub(crate) fn cost_chunk<const H: bool>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        wt: &Weighing,
    ) -> f64 {
        let mut sums = [0.0; LANES];
        let mut at = 0;
        while at < chunk.len() {
            let (readings, used) = group(chunk, at);
            let t = self.model.to_basis_lanes(&readings);
            let mag = prep.magnitude_lanes::<0>(&t, None);
            let (r, w, x, _) = self.residual_lanes::<H>(start + at, &mag, used, wt);
            for l in 0..LANES {
                sums[l] += w[l] * r[l] * r[l];
                if H {
                    sums[l] += x[l];
                }
            }
            at += LANES;
        }
        sums.iter().fold(0.0, |s, v| s + v)
    }

    /// [`ScalarProblem::cost_chunk`] compiled for AVX (same bits, see
    /// [`ScalarProblem::normal_chunk_avx`]).
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    pub(crate) unsafe fn cost_chunk_avx<const H: bool>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        wt: &Weighing,
    ) -> f64 {
        self.cost_chunk::<H>(prep, start, chunk, wt)
    }

    /// Residuals `|B'| - F_k / f_scale` and weights of the samples from `k`
    /// on, with zeros in the lanes past `used`; with `H`, the weights of
    /// `wt` (mask, Huber), Huber's `ρ − w r²` per lane and, with
    /// `wt.newton`, the gradient weight `ψ(r) − w r` of the lanes beyond
    /// the threshold (whose normal-matrix weight `w` is then 0).
    #[inline(always)]
    pub(crate) fn residual_lanes<const H: bool>(
        &self,
        k: usize,
        mag: &Lanes,
        used: usize,
        wt: &Weighing,
    ) -> (Lanes, Lanes, Lanes, Lanes) {
        let inv_fs = 1.0 / self.model.basis.f_scale;
        let mut r = [0.0; LANES];
        let mut w = [0.0; LANES];
        let mut extra = [0.0; LANES];
        let mut q = [0.0; LANES];
        for l in 0..used {
            r[l] = mag[l] - self.f[k + l] * inv_fs;
            w[l] = self.weights.map_or(1.0, |w| w[k + l]);
            if H {
                if let Some(mask) = wt.mask {
                    if !mask[k + l] {
                        w[l] = 0.0;
                    }
                }
                let a = r[l].abs();
                let t = wt.huber;
                if a > t {
                    if wt.newton {
                        extra[l] = w[l] * (2.0 * t * a - t * t);
                        q[l] = w[l] * t.copysign(r[l]);
                        w[l] = 0.0;
                    } else {
                        extra[l] = w[l] * (t * a - t * t);
                        w[l] *= t / a;
                    }
                }
            }
        }
        (r, w, extra, q)
    }
}

/// The [`LANES`] readings of `chunk` from index `at` on and how many of them
/// are samples: a short last group is padded with copies of its first
/// reading (finite, so the unused lanes compute harmless values).
#[inline(always)]
pub(crate) fn group(chunk: &[[f64; 3]], at: usize) -> ([[f64; 3]; LANES], usize) {
    match chunk.get(at..at + LANES) {
        Some(g) => (g.try_into().expect("a group of LANES samples"), LANES),
        None => {
            let rest = &chunk[at..];
            let mut readings = [rest[0]; LANES];
            readings[..rest.len()].copy_from_slice(rest);
            (readings, rest.len())
        }
    }
}

impl Problem for ScalarProblem<'_> {
    fn n_params(&self) -> usize {
        self.model.spec.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.normal_equations_with::<false>(p, &PLAIN)
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.cost_with::<false>(p, &PLAIN)
    }
}

impl Problem for WeighedProblem<'_> {
    fn n_params(&self) -> usize {
        self.base.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.base.normal_equations_with::<true>(p, &self.weighing)
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.base.cost_with::<true>(p, &self.weighing)
    }
}

impl ScalarProblem<'_> {
    /// The normal equations at `p` and, in the same pass, the HAC sums of
    /// blocks `bt` ([`ScoreBlocks`]): the same normal equations, bit for
    /// bit, as [`Problem::normal_equations`].
    pub(crate) fn normal_equations_scored(
        &self,
        p: &[f64],
        bt: (usize, usize),
    ) -> (NormalEquations, ScoreBlocks) {
        let prep = self.model.prepare(p);
        by_param_count!(prep.n_params(), K => {
            self.normal_equations_fixed::<K, false, BlockSums<K>>(&prep, &PLAIN, bt)
        })
    }

    /// [`ScoreBlocks`] of the samples `start..end` at `p` for blocks `bt`,
    /// in the lane kernel of the normal equations without its rank-1
    /// updates.
    pub(crate) fn score_blocks(
        &self,
        p: &[f64],
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        let prep = self.model.prepare(p);
        let kernel = ScalarScores {
            problem: self,
            prep: &prep,
        };
        by_param_count!(prep.n_params(), K => lane_score_blocks::<K, _>(&kernel, start, end, bt))
    }
}

/// A [`ScalarProblem`] for LM whose normal-equations passes also form the
/// HAC sums of blocks `bt` at their point
/// ([`ScalarProblem::normal_equations_scored`]). It keeps those of the
/// pass with the lowest cost, which is LM's current point (LM accepts only
/// steps that lower the cost), so that after the fit they are the sums at
/// the optimum without a pass of their own.
pub(crate) struct ScoredProblem<'a> {
    /// The problem.
    pub(crate) base: ScalarProblem<'a>,
    pub(crate) bt: (usize, usize),
    pub(crate) kept: Cheapest<ScoreBlocks>,
}

/// Cost, point and sums of the cheapest normal-equations pass of an LM
/// run so far: those at LM's current point (LM accepts only steps that
/// lower the cost).
pub(crate) struct Cheapest<T>(std::sync::Mutex<Option<(f64, Vec<f64>, T)>>);

impl<T> Cheapest<T> {
    /// Nothing kept yet.
    pub(crate) fn new() -> Self {
        Cheapest(std::sync::Mutex::new(None))
    }

    /// Keeps `sums` of the pass at `p` if its cost is the lowest so far.
    pub(crate) fn offer(&self, cost: f64, p: &[f64], sums: T) {
        let mut kept = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if kept.as_ref().is_none_or(|k| cost < k.0) {
            *kept = Some((cost, p.to_vec(), sums));
        }
    }

    /// The sums kept, if they are those at `p`.
    pub(crate) fn into_at(self, p: &[f64]) -> Option<T> {
        let kept = self.0.into_inner().unwrap_or_else(|e| e.into_inner());
        kept.and_then(|(_, at, sums)| (at == p).then_some(sums))
    }
}

impl<'a> ScoredProblem<'a> {
    /// `base` with the HAC sums of blocks `bt` in its passes.
    pub(crate) fn new(base: ScalarProblem<'a>, bt: (usize, usize)) -> Self {
        ScoredProblem {
            base,
            bt,
            kept: Cheapest::new(),
        }
    }

    /// The sums kept, if they are those at `p`.
    pub(crate) fn into_sums_at(self, p: &[f64]) -> Option<ScoreBlocks> {
        self.kept.into_at(p)
    }
}

impl Problem for ScoredProblem<'_> {
    fn n_params(&self) -> usize {
        self.base.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        let (ne, sums) = self.base.normal_equations_scored(p, self.bt);
        self.kept.offer(ne.ssr, p, sums);
        ne
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.base.cost(p)
    }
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

/// The scalar problem's lane kernel of the HAC pass at a prepared point:
/// the gradient kernel of its normal equations without their rank-1
/// updates.
pub(crate) struct ScalarScores<'a> {
    pub(crate) problem: &'a ScalarProblem<'a>,
    pub(crate) prep: &'a Prepared,
}

impl<const P: usize> LaneScores<P> for ScalarScores<'_> {
    type Acc = (BlockSums<P>, [Lanes; P], HuberLanes<P>);

    #[inline(always)]
    fn begin(&self, start: usize, end: usize, bt: (usize, usize)) -> Self::Acc {
        let sums = BlockSums::<P>::span(self.prep.n_params(), start, end, bt);
        (sums, [[0.0; LANES]; P], HuberLanes::<P>::default())
    }

    #[inline(always)]
    fn group(&self, (sums, g, extra): &mut Self::Acc, at: usize, end: usize) {
        let chunk = &self.problem.m[..end];
        let (r, w, used) = self
            .problem
            .gradient_lanes::<P, false>(self.prep, 0, chunk, at, g, &PLAIN, extra);
        sums.add(at, g, &r, &w, used);
    }

    #[inline(always)]
    fn finish((sums, _, _): Self::Acc) -> ScoreBlocks {
        sums.finish()
    }
}
