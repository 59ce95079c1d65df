//! The scalar-calibration problem of paper eq. 7 for the generic solver:
//! residuals, the analytic Jacobian and the streamed normal equations, with
//! AVX kernels over lanes of samples where the CPU has them.

use crate::calibrate::uncertainty::ScoreBlocks;
use crate::model::covariate::{DriftModel, MAX_COVARIATES};
use crate::model::{BasisModel, Lanes, Prepared, MAX_PARAMS};
use crate::numeric::accumulate::{
    chunked, chunked_spans, has_avx, LaneGroup, LaneNormal, NormalEquations, LANES,
};
use crate::solve::lm::Problem;

/// One `match` arm per parameter count a scalar model can have (4 to
/// [`MAX_PARAMS`]), so that every count runs its unrolled kernel: `$e`
/// with the constant `$k` set to the count.
macro_rules! by_param_count {
    ($n:expr, $k:ident => $e:expr) => {
        by_param_count!(@ $n, $k => $e; 4 6 7 8 9 10 11 12 13 14 15 16 17)
    };
    (@ $n:expr, $k:ident => $e:expr; $($c:literal)*) => {
        match $n {
            $($c => {
                const $k: usize = $c;
                $e
            })*
            _ => {
                const $k: usize = MAX_PARAMS;
                $e
            }
        }
    };
}
pub(crate) use by_param_count;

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
    ssr: Lanes,
    used: usize,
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
    rho: Lanes,
    grad: [Lanes; P],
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
const PLAIN: Weighing<'static> = Weighing {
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
    #[cfg_attr(not(feature = "internals"), allow(dead_code))]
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
    fn normal_equations_fixed<const P: usize, const H: bool, S: GroupSink<P>>(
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
    fn normal_equations_with<const H: bool>(&self, p: &[f64], wt: &Weighing) -> NormalEquations {
        let prep = self.model.prepare(p);
        by_param_count!(prep.n_params(), K => {
            self.normal_equations_fixed::<K, H, ()>(&prep, wt, (1, 1)).0
        })
    }

    /// The cost at `p` under `wt`.
    fn cost_with<const H: bool>(&self, p: &[f64], wt: &Weighing) -> f64 {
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
    fn normal_chunk<const P: usize, const AVX: bool, const H: bool, S: GroupSink<P>>(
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
    fn gradient_lanes<const P: usize, const H: bool>(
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
    unsafe fn normal_chunk_avx<const P: usize, const H: bool, S: GroupSink<P>>(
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
    fn cost_chunk<const H: bool>(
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
    unsafe fn cost_chunk_avx<const H: bool>(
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
    fn residual_lanes<const H: bool>(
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
fn group(chunk: &[[f64; 3]], at: usize) -> ([[f64; 3]; LANES], usize) {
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

/// The scalar problem with drift terms ([`DriftModel`]): residuals
/// `|B'(t_k, w_k)| - F_k / f_scale` with the covariates `w_k` of each
/// sample. The normal equations are streamed over chunks like
/// [`ScalarProblem`]'s, [`LANES`] samples at a time in the same AVX
/// [`LaneNormal`] kernels, each lane with its own shifted offsets and
/// scale factors ([`DriftModel::magnitude_lanes`]); angle drifts (whose
/// sines and cosines differ per sample) take a portable per-sample
/// kernel.
#[derive(Debug, Clone, Copy)]
pub struct DriftProblem<'a> {
    /// Model, basis and covariate scaling.
    pub model: DriftModel,
    /// Raw readings, input units.
    pub m: &'a [[f64; 3]],
    /// Reference magnitudes, reference units.
    pub f: &'a [f64],
    /// Covariate values per sample, covariate units, in the model's
    /// covariate order (`None` past the last).
    pub covariates: [Option<&'a [f64]>; MAX_COVARIATES],
    /// Per-sample weights (all 1 when `None`).
    pub weights: Option<&'a [f64]>,
}

impl DriftProblem<'_> {
    /// The covariate values of sample `k`.
    #[inline]
    fn values(&self, k: usize) -> [f64; MAX_COVARIATES] {
        let mut c = [0.0; MAX_COVARIATES];
        for (j, col) in self.covariates.iter().enumerate() {
            if let Some(col) = col {
                c[j] = col[k];
            }
        }
        c
    }

    /// Residuals in reference units at internal parameters `p` (`|B| - F`).
    pub fn residuals(&self, p: &[f64]) -> Vec<f64> {
        let fs = self.model.base.basis.f_scale;
        let prep = self.model.base.prepare(&p[..self.model.n_static()]);
        (0..self.m.len())
            .map(|k| {
                let w = self.model.scaled(self.values(k));
                let t = self.model.base.to_basis(self.m[k]);
                self.model.magnitude(&prep, p, t, w, None) * fs - self.f[k]
            })
            .collect()
    }

    /// `(JᵀWJ, JᵀWr, Σwr²)` of the samples `start..start + len` (`grad`
    /// when given) or only `Σwr²`.
    fn sums(
        &self,
        p: &[f64],
        prep: &Prepared,
        start: usize,
        len: usize,
        ne: Option<&mut NormalEquations>,
    ) -> f64 {
        let inv_fs = 1.0 / self.model.base.basis.f_scale;
        let mut ssr = 0.0;
        match ne {
            None => {
                for k in start..start + len {
                    let w = self.model.scaled(self.values(k));
                    let t = self.model.base.to_basis(self.m[k]);
                    let r = self.model.magnitude(prep, p, t, w, None) - self.f[k] * inv_fs;
                    ssr += self.weights.map_or(1.0, |wt| wt[k]) * r * r;
                }
            }
            Some(ne) => {
                let mut g = vec![0.0; self.model.n_params()];
                for k in start..start + len {
                    let w = self.model.scaled(self.values(k));
                    let t = self.model.base.to_basis(self.m[k]);
                    let r = self.model.magnitude(prep, p, t, w, Some(&mut g)) - self.f[k] * inv_fs;
                    ne.add(&g, r, self.weights.map_or(1.0, |wt| wt[k]));
                }
            }
        }
        ssr
    }
}

/// Largest parameter count of the lane kernels of [`DriftProblem`]:
/// larger models (two covariates of order 3 with every group) take the
/// per-sample path.
pub(crate) const DRIFT_LANE_MAX: usize = 48;

impl DriftProblem<'_> {
    /// Whether the lane kernels apply: no angle drift (its sines and
    /// cosines differ per sample) and at most [`DRIFT_LANE_MAX`]
    /// parameters.
    pub(crate) fn lanes_apply(&self) -> bool {
        !self.model.drifts_angles() && self.model.n_params() <= DRIFT_LANE_MAX
    }

    /// The scaled covariates of the group of samples from index `k` on,
    /// `used` of them real (the others copy the first, finite).
    #[inline(always)]
    fn scaled_lanes(&self, k: usize, used: usize) -> [Lanes; MAX_COVARIATES] {
        let mut w = [[0.0; LANES]; MAX_COVARIATES];
        for (c, cov) in self.model.covariates.iter().enumerate() {
            if let (Some((_, b)), Some(col)) = (cov, self.covariates[c]) {
                let inv = 1.0 / b.spread;
                for l in 0..LANES {
                    let v = col[k + if l < used { l } else { 0 }];
                    w[c][l] = (v - b.reference) * inv;
                }
            }
        }
        w
    }

    /// Gradients (into `g` when given), residuals and weights of the group
    /// of samples from `chunk[at]` on (chunk starting at sample `start`),
    /// zeros in the lanes past the chunk's end, and how many lanes are
    /// samples.
    #[inline(always)]
    fn lanes_at<const P: usize>(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
        at: usize,
        g: Option<&mut [Lanes; P]>,
    ) -> (Lanes, Lanes, usize) {
        let (readings, used) = group(chunk, at);
        let k = start + at;
        let t = self.model.base.to_basis_lanes(&readings);
        let w = self.scaled_lanes(k, used);
        let inv_fs = 1.0 / self.model.base.basis.f_scale;
        let (mag, g) = match g {
            Some(g) => (
                self.model.magnitude_lanes(prep, p, &t, &w, Some(&mut *g)),
                Some(g),
            ),
            None => (self.model.magnitude_lanes::<0>(prep, p, &t, &w, None), None),
        };
        let mut r = [0.0; LANES];
        let mut wt = [0.0; LANES];
        for l in 0..used {
            r[l] = mag[l] - self.f[k + l] * inv_fs;
            wt[l] = self.weights.map_or(1.0, |w| w[k + l]);
        }
        if let Some(g) = g {
            if used < LANES {
                for gj in g.iter_mut() {
                    gj[used..].fill(0.0);
                }
            }
        }
        (r, wt, used)
    }

    /// The normal equations of one chunk in a [`LaneNormal`] (two groups
    /// per update with AVX, as [`ScalarProblem`]'s kernel); each group of
    /// samples also goes to `sink`.
    #[inline(always)]
    fn normal_chunk<const P: usize, const AVX: bool, S: GroupSink<P>>(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
        sink: &mut S,
    ) -> LaneNormal<P> {
        let mut acc = LaneNormal::<P>::default();
        let step = if AVX { 2 * LANES } else { LANES };
        let mut ga = [[0.0; LANES]; P];
        let mut gb = [[0.0; LANES]; P];
        let mut at = 0;
        while at < chunk.len() {
            let (ra, wa, used_a) = self.lanes_at(prep, p, start, chunk, at, Some(&mut ga));
            sink.add(start + at, &ga, &ra, &wa, used_a);
            let a = LaneGroup {
                g: &ga,
                r: &ra,
                w: &wa,
                used: used_a,
            };
            if AVX && at + LANES < chunk.len() {
                let (rb, wb, used_b) =
                    self.lanes_at(prep, p, start, chunk, at + LANES, Some(&mut gb));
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
        acc
    }

    /// [`DriftProblem::normal_chunk`] compiled for AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn normal_chunk_avx<const P: usize, S: GroupSink<P>>(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
        sink: &mut S,
    ) -> LaneNormal<P> {
        self.normal_chunk::<P, true, S>(prep, p, start, chunk, sink)
    }

    /// `(Jᵀ W r, Σ w r²)` of one chunk, per lane (`ssr` in the last row).
    #[inline(always)]
    fn gradient_chunk<const P: usize>(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
    ) -> ([Lanes; P], Lanes) {
        let mut jtr = [[0.0; LANES]; P];
        let mut ssr = [0.0; LANES];
        let mut g = [[0.0; LANES]; P];
        let mut at = 0;
        while at < chunk.len() {
            let (r, w, _) = self.lanes_at(prep, p, start, chunk, at, Some(&mut g));
            let wr = [w[0] * r[0], w[1] * r[1], w[2] * r[2], w[3] * r[3]];
            for j in 0..P {
                for l in 0..LANES {
                    jtr[j][l] += g[j][l] * wr[l];
                }
            }
            for l in 0..LANES {
                ssr[l] += wr[l] * r[l];
            }
            at += LANES;
        }
        (jtr, ssr)
    }

    /// [`DriftProblem::gradient_chunk`] compiled for AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn gradient_chunk_avx<const P: usize>(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
    ) -> ([Lanes; P], Lanes) {
        self.gradient_chunk::<P>(prep, p, start, chunk)
    }

    /// `Σ w r²` of one chunk by lanes.
    #[inline(always)]
    fn cost_chunk(&self, prep: &Prepared, p: &[f64], start: usize, chunk: &[[f64; 3]]) -> f64 {
        let mut sums = [0.0; LANES];
        let mut at = 0;
        while at < chunk.len() {
            let (r, w, _) = self.lanes_at::<0>(prep, p, start, chunk, at, None);
            for l in 0..LANES {
                sums[l] += w[l] * r[l] * r[l];
            }
            at += LANES;
        }
        sums.iter().fold(0.0, |s, v| s + v)
    }

    /// [`DriftProblem::cost_chunk`] compiled for AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn cost_chunk_avx(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
    ) -> f64 {
        self.cost_chunk(prep, p, start, chunk)
    }

    /// The normal equations of each of the consecutive `spans` of samples
    /// (no chunk straddles two), and the sums of the sink `S` (blocks `bt`)
    /// over all of them, joined in order.
    fn normal_equations_fixed<const P: usize, S: GroupSink<P>>(
        &self,
        p: &[f64],
        prep: &Prepared,
        spans: &[(usize, usize)],
        bt: (usize, usize),
    ) -> (Vec<NormalEquations>, S::Out) {
        let n = self.model.n_params();
        let avx = has_avx();
        let parts = chunked_spans(
            self.m,
            spans,
            || (NormalEquations::new(n), S::Out::default()),
            |(ne, out), start, chunk| {
                let mut sink = S::span(n, start, start + chunk.len(), bt);
                let acc = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.normal_chunk_avx::<P, S>(prep, p, start, chunk, &mut sink)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.normal_chunk::<P, false, S>(prep, p, start, chunk, &mut sink)
                };
                *ne = acc.reduce(n);
                *out = sink.finish();
            },
            |(ne, out), (part, part_out)| {
                ne.merge(part);
                S::join(out, part_out, n, bt);
            },
        );
        let mut out = S::Out::default();
        let nes = parts
            .into_iter()
            .map(|(ne, part)| {
                S::join(&mut out, part, n, bt);
                ne
            })
            .collect();
        (nes, out)
    }

    fn gradient_fixed<const P: usize>(&self, p: &[f64], prep: &Prepared) -> (Vec<f64>, f64) {
        let n = self.model.n_params();
        let avx = has_avx();
        let lanes = |a: &Lanes| a.iter().fold(0.0, |s, v| s + v);
        chunked(
            self.m,
            || (vec![0.0; n], 0.0),
            |acc, start, chunk| {
                let (jtr, ssr) = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.gradient_chunk_avx::<P>(prep, p, start, chunk)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.gradient_chunk::<P>(prep, p, start, chunk)
                };
                for j in 0..n {
                    acc.0[j] = lanes(&jtr[j]);
                }
                acc.1 = lanes(&ssr);
            },
            |a, b| {
                for (x, y) in a.0.iter_mut().zip(b.0) {
                    *x += y;
                }
                a.1 += b.1;
            },
        )
    }

    /// `Jᵀ W r` and `Σ w r²` at `p` in one pass, without `JᵀWJ`: what a
    /// step with known `JᵀWJ` needs (the chord steps of the warm-started
    /// drift fit, [`crate::calibrate::fit::fit_covariates`]), at about a
    /// tenth of the cost of the normal equations' rank-1 updates.
    pub fn gradient(&self, p: &[f64]) -> (Vec<f64>, f64) {
        let prep = self.model.base.prepare(&p[..self.model.n_static()]);
        if !self.lanes_apply() {
            let ne = self.normal_equations(p);
            return (ne.jtr, ne.ssr);
        }
        macro_rules! by_count {
            ($($k:literal)*) => {
                match self.model.n_params() {
                    $(n if n <= $k => self.gradient_fixed::<$k>(p, &prep),)*
                    _ => unreachable!("lanes_apply bounds the count"),
                }
            };
        }
        by_count!(12 16 18 20 24 32 48)
    }
}

impl Problem for DriftProblem<'_> {
    fn n_params(&self) -> usize {
        self.model.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        let n = self.model.n_params();
        let (parts, _) = self.normal_equations_fused(p, &[(0, self.m.len())], None);
        parts.into_iter().fold(NormalEquations::new(n), |mut a, b| {
            a.merge(b);
            a
        })
    }

    fn cost(&self, p: &[f64]) -> f64 {
        let prep = self.model.base.prepare(&p[..self.model.n_static()]);
        if self.lanes_apply() {
            let avx = has_avx();
            return chunked(
                self.m,
                || 0.0,
                |acc, start, chunk| {
                    *acc = if avx {
                        // SAFETY: the CPU has AVX (`has_avx`).
                        #[cfg(target_arch = "x86_64")]
                        unsafe {
                            self.cost_chunk_avx(&prep, p, start, chunk)
                        }
                        #[cfg(not(target_arch = "x86_64"))]
                        unreachable!("AVX is only detected on x86_64")
                    } else {
                        self.cost_chunk(&prep, p, start, chunk)
                    };
                },
                |a, b| *a += b,
            );
        }
        chunked(
            self.m,
            || 0.0,
            |acc, start, chunk| *acc += self.sums(p, &prep, start, chunk.len(), None),
            |a, b| *a += b,
        )
    }
}

// ---------------------------------------------------------------------
// The HAC sandwich's sums (crate::calibrate::uncertainty): block sums of
// the scores `w r ∂r/∂p` and lag-1 sums of `u = √w r` in the lane
// kernels, inside a normal-equations pass ([`ScoredProblem`]) or in a
// pass of their own without its rank-1 updates (`score_blocks`).

/// The runs of samples of `start..end` that a HAC pass of blocks `bt =
/// (block, take)` sums (sample indices): all of them when `take ≥ block`,
/// otherwise the first `take` of each block of `block` samples (blocks
/// counted from sample 0).
pub(crate) fn runs(start: usize, end: usize, (block, take): (usize, usize)) -> Vec<(usize, usize)> {
    if take >= block {
        return if start < end {
            vec![(start, end)]
        } else {
            Vec::new()
        };
    }
    (start / block..end.div_ceil(block))
        .map(|j| ((j * block).max(start), (j * block + take).min(end)))
        .filter(|(s, e)| s < e)
        .collect()
}

/// Whether the neighbour pair `(k − 1, k)`, `k > 0`, lies within one run
/// of a HAC pass of blocks `(block, take)` ([`runs`]).
pub(crate) fn pairs_back(k: usize, (block, take): (usize, usize)) -> bool {
    take >= block || (k % block != 0 && k % block < take)
}

/// What a normal-equations pass hands each group of [`LANES`] samples to
/// besides its own sums: nothing (`()`, the plain pass), or the HAC sums
/// ([`BlockSums`]).
pub(crate) trait GroupSink<const P: usize>: Sized {
    /// The sums of a span of samples.
    type Out: Send + Default;
    /// The sink of the samples `start..end` (`n` parameters, blocks `bt`).
    fn span(n: usize, start: usize, end: usize, bt: (usize, usize)) -> Self;
    /// The group of samples from index `k` on: gradients `g`, residuals
    /// `r`, weights `w` (zeros past `used`).
    fn add(&mut self, k: usize, g: &[Lanes; P], r: &Lanes, w: &Lanes, used: usize);
    /// The sums of the span.
    fn finish(self) -> Self::Out;
    /// Appends the sums of the span that follows `total`'s.
    fn join(total: &mut Self::Out, part: Self::Out, n: usize, bt: (usize, usize));
}

impl<const P: usize> GroupSink<P> for () {
    type Out = ();
    #[inline(always)]
    fn span(_: usize, _: usize, _: usize, _: (usize, usize)) -> Self {}
    #[inline(always)]
    fn add(&mut self, _: usize, _: &[Lanes; P], _: &Lanes, _: &Lanes, _: usize) {}
    #[inline(always)]
    fn finish(self) -> Self::Out {}
    #[inline(always)]
    fn join(_: &mut (), _: (), _: usize, _: (usize, usize)) {}
}

/// [`ScoreBlocks`] of the samples `start..end` for blocks `(block, take)`,
/// fed groups of [`LANES`] samples in order (any groups that cover the
/// runs; lanes outside the runs or the span are skipped). Each lane keeps
/// its own sums, added in lane order when a block is complete, so the
/// sums depend only on the samples' positions, not on which pass feeds
/// them.
pub(crate) struct BlockSums<const P: usize> {
    /// Parameters (the rows of the lanes that are summed).
    n: usize,
    bt: (usize, usize),
    out: ScoreBlocks,
    /// Per-lane score sums of block `cur`, which ends before sample `next`.
    acc: [Lanes; P],
    cur: usize,
    next: usize,
    sq: Lanes,
    lag: Lanes,
    /// `u` of the previous sample when the next one pairs with it (else
    /// 0), and the sample after the last one summed.
    prev: f64,
    after: usize,
}

impl<const P: usize> BlockSums<P> {
    /// Moves the current block's sums to its row and starts the next block.
    /// Each row is written once, never read first: the pages of a fresh
    /// array are then mapped by their first write, not as the shared zero
    /// page and copied again on the write (whose TLB flush interrupts
    /// every other thread of the pass).
    #[inline(always)]
    fn flush(&mut self) {
        let i = self.cur - self.out.base;
        let row = &mut self.out.sums[i * self.n..(i + 1) * self.n];
        for (s, a) in row.iter_mut().zip(self.acc.iter_mut()) {
            *s = (a[0] + a[1]) + (a[2] + a[3]);
            *a = [0.0; LANES];
        }
        self.cur += 1;
        self.next += self.bt.0;
    }

    /// The rows of the `LANES / B` blocks of `B` samples that a whole group
    /// starting block `cur` fills, from the scores `g · wr` per lane; the
    /// bits of adding the lanes one by one and [`BlockSums::flush`]ing
    /// (a lane's own sum plus zeros).
    #[inline(always)]
    fn small_blocks<const B: usize>(&mut self, g: &[Lanes; P], wr: &Lanes) {
        let n = self.n;
        let at = (self.cur - self.out.base) * n;
        let rows = &mut self.out.sums[at..at + (LANES / B) * n];
        for (i, row) in rows.chunks_exact_mut(n).enumerate() {
            for (s, gj) in row.iter_mut().zip(g) {
                let mut v = 0.0;
                for l in i * B..(i + 1) * B {
                    v += gj[l] * wr[l];
                }
                *s = v;
            }
        }
        self.cur += LANES / B;
        self.next += LANES;
    }
}

impl<const P: usize> GroupSink<P> for BlockSums<P> {
    type Out = ScoreBlocks;

    fn span(n: usize, start: usize, end: usize, bt: (usize, usize)) -> Self {
        let block = bt.0;
        let base = start / block;
        let rows = if end > start {
            (end - 1) / block + 1 - base
        } else {
            0
        };
        BlockSums {
            n,
            bt,
            out: ScoreBlocks {
                sums: vec![0.0; rows * n],
                start,
                end,
                base,
                ..ScoreBlocks::default()
            },
            acc: [[0.0; LANES]; P],
            cur: base,
            next: (base + 1) * block,
            sq: [0.0; LANES],
            lag: [0.0; LANES],
            prev: 0.0,
            after: start,
        }
    }

    #[inline(always)]
    fn add(&mut self, k: usize, g: &[Lanes; P], r: &Lanes, w: &Lanes, used: usize) {
        let (block, take) = self.bt;
        let all = take >= block;
        let start = self.out.start;
        if k >= start {
            while k >= self.next {
                self.flush();
            }
        }
        // Position of lane 0 in block `cur` (when k ≥ start).
        let pos = (k + block).wrapping_sub(self.next);
        if !all && k >= start && pos >= take && k + used <= self.next {
            // The whole group lies past the block's run.
            self.prev = 0.0;
            return;
        }
        let mut wr = [0.0; LANES];
        let mut u = [0.0; LANES];
        for l in 0..LANES {
            wr[l] = w[l] * r[l];
            u[l] = w[l].sqrt() * r[l];
        }
        // A whole group of whole blocks of 1 or 2 samples (N ≤ 2^17).
        let small = all && block < LANES && LANES % block == 0 && used == LANES && pos == 0;
        if k >= start && (small || (k + used <= self.next && (all || pos + used <= take))) {
            // The whole group in one run: of one block, or filling blocks.
            if !all && pos == 0 {
                self.prev = 0.0;
            }
            if k == start {
                self.out.first[0] = u[0];
            }
            let before = [self.prev, u[0], u[1], u[2]];
            for l in 0..LANES {
                self.sq[l] += u[l] * u[l];
                self.lag[l] += before[l] * u[l];
            }
            if small && block == 1 {
                self.small_blocks::<1>(g, &wr);
            } else if small {
                self.small_blocks::<2>(g, &wr);
            } else {
                for j in 0..P {
                    for l in 0..LANES {
                        self.acc[j][l] += g[j][l] * wr[l];
                    }
                }
            }
            self.prev = u[used - 1];
            self.after = k + used;
            return;
        }
        // Lane by lane: the group crosses a block or run boundary.
        for l in 0..used {
            let kk = k + l;
            if kk < start {
                continue;
            }
            while kk >= self.next {
                self.flush();
            }
            let pos = kk + block - self.next;
            if !all && pos >= take {
                self.prev = 0.0;
                continue;
            }
            if !all && pos == 0 {
                self.prev = 0.0;
            }
            if kk == start {
                self.out.first[0] = u[l];
            }
            self.sq[l] += u[l] * u[l];
            self.lag[l] += self.prev * u[l];
            for j in 0..P {
                self.acc[j][l] += g[j][l] * wr[l];
            }
            self.prev = u[l];
            self.after = kk + 1;
        }
    }

    fn finish(mut self) -> ScoreBlocks {
        if self.cur - self.out.base < self.out.sums.len() / self.n {
            self.flush();
        }
        let sum = |a: &Lanes| (a[0] + a[1]) + (a[2] + a[3]);
        self.out.sq = sum(&self.sq);
        self.out.lag = sum(&self.lag);
        if self.after == self.out.end {
            self.out.last[0] = self.prev;
        }
        self.out
    }

    fn join(total: &mut ScoreBlocks, part: ScoreBlocks, n: usize, bt: (usize, usize)) {
        total.append(part, n, 1, bt);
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
        by_param_count!(prep.n_params(), K => self.score_blocks_fixed::<K>(&prep, start, end, bt))
    }

    fn score_blocks_fixed<const P: usize>(
        &self,
        prep: &Prepared,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        if has_avx() {
            // SAFETY: the CPU has AVX (`has_avx`).
            #[cfg(target_arch = "x86_64")]
            unsafe {
                return self.score_span_avx::<P>(prep, start, end, bt);
            }
        }
        self.score_span::<P>(prep, start, end, bt)
    }

    #[inline(always)]
    fn score_span<const P: usize>(
        &self,
        prep: &Prepared,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        let mut acc = BlockSums::<P>::span(prep.n_params(), start, end, bt);
        let mut g = [[0.0; LANES]; P];
        let mut extra = HuberLanes::<P>::default();
        let chunk = &self.m[..end];
        let mut at = 0;
        for (s, e) in runs(start, end, bt) {
            // Lane-aligned groups, each fed once.
            at = at.max(s - s % LANES);
            while at < e {
                let (r, w, used) =
                    self.gradient_lanes::<P, false>(prep, 0, chunk, at, &mut g, &PLAIN, &mut extra);
                acc.add(at, &g, &r, &w, used);
                at += LANES;
            }
        }
        acc.finish()
    }

    /// [`ScalarProblem::score_span`] compiled for AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn score_span_avx<const P: usize>(
        &self,
        prep: &Prepared,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        self.score_span::<P>(prep, start, end, bt)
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
    bt: (usize, usize),
    kept: Cheapest<ScoreBlocks>,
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

impl DriftProblem<'_> {
    /// [`ScoreBlocks`] of the samples `start..end` at `p` for blocks `bt`
    /// in the lane kernels; `None` when they do not apply
    /// ([`DriftProblem::lanes_apply`]).
    pub(crate) fn score_blocks(
        &self,
        p: &[f64],
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> Option<ScoreBlocks> {
        if !self.lanes_apply() {
            return None;
        }
        let prep = self.model.base.prepare(&p[..self.model.n_static()]);
        macro_rules! by_count {
            ($($k:literal)*) => {
                match self.model.n_params() {
                    $(n if n <= $k => self.score_blocks_fixed::<$k>(p, &prep, start, end, bt),)*
                    _ => unreachable!("lanes_apply bounds the count"),
                }
            };
        }
        Some(by_count!(12 16 20 24 32 48))
    }

    fn score_blocks_fixed<const P: usize>(
        &self,
        p: &[f64],
        prep: &Prepared,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        if has_avx() {
            // SAFETY: the CPU has AVX (`has_avx`).
            #[cfg(target_arch = "x86_64")]
            unsafe {
                return self.score_span_avx::<P>(p, prep, start, end, bt);
            }
        }
        self.score_span::<P>(p, prep, start, end, bt)
    }

    #[inline(always)]
    fn score_span<const P: usize>(
        &self,
        p: &[f64],
        prep: &Prepared,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        let mut acc = BlockSums::<P>::span(self.model.n_params(), start, end, bt);
        let mut g = [[0.0; LANES]; P];
        let chunk = &self.m[..end];
        let mut at = 0;
        for (s, e) in runs(start, end, bt) {
            at = at.max(s - s % LANES);
            while at < e {
                let (r, w, used) = self.lanes_at(prep, p, 0, chunk, at, Some(&mut g));
                acc.add(at, &g, &r, &w, used);
                at += LANES;
            }
        }
        acc.finish()
    }

    /// [`DriftProblem::score_span`] compiled for AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn score_span_avx<const P: usize>(
        &self,
        p: &[f64],
        prep: &Prepared,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        self.score_span::<P>(p, prep, start, end, bt)
    }
}

// ---------------------------------------------------------------------
// The drift fit's standard-error sums inside its normal-equations passes:
// the jackknife's per-block normal equations and the HAC sums.

/// The first HAC pass's sums (blocks `bt`) and, when `bt` takes only the
/// first samples of each block, those of every sample of the same blocks
/// (the pass [`crate::calibrate::uncertainty`] makes when the bandwidth is
/// long), fed the same groups.
pub(crate) struct BothSums<const P: usize> {
    first: BlockSums<P>,
    all: BlockSums<P>,
}

impl<const P: usize> GroupSink<P> for BothSums<P> {
    type Out = (ScoreBlocks, ScoreBlocks);

    fn span(n: usize, start: usize, end: usize, bt: (usize, usize)) -> Self {
        BothSums {
            first: BlockSums::span(n, start, end, bt),
            all: BlockSums::span(n, start, end, (bt.0, bt.0)),
        }
    }

    #[inline(always)]
    fn add(&mut self, k: usize, g: &[Lanes; P], r: &Lanes, w: &Lanes, used: usize) {
        self.first.add(k, g, r, w, used);
        self.all.add(k, g, r, w, used);
    }

    fn finish(self) -> Self::Out {
        (self.first.finish(), self.all.finish())
    }

    fn join(total: &mut Self::Out, part: Self::Out, n: usize, bt: (usize, usize)) {
        total.0.append(part.0, n, 1, bt);
        total.1.append(part.1, n, 1, (bt.0, bt.0));
    }
}

/// What a drift fit's all-sample passes form besides the normal
/// equations, for the standard errors: the normal equations of each of
/// the consecutive `spans` (the jackknife's blocks; one span for none) and,
/// with `hac`, the HAC sums of its first pass's blocks `(block, take)`
/// (and of all samples of those blocks when `take < block`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DriftFuse {
    pub(crate) spans: Vec<(usize, usize)>,
    pub(crate) hac: Option<(usize, usize)>,
}

/// The sums of [`DriftFuse`] at one point: the spans' normal equations
/// (their sum is the pass's) and the HAC sums (first pass, and all
/// samples when the first pass took only some).
#[derive(Debug, Clone, Default)]
pub(crate) struct DriftSums {
    pub(crate) spans: Vec<NormalEquations>,
    pub(crate) hac: Option<(ScoreBlocks, Option<ScoreBlocks>)>,
}

impl DriftSums {
    /// The normal equations of the whole pass: the spans' in order.
    pub(crate) fn total(&self, n: usize) -> NormalEquations {
        self.spans
            .iter()
            .cloned()
            .fold(NormalEquations::new(n), |mut a, b| {
                a.merge(b);
                a
            })
    }
}

impl DriftProblem<'_> {
    /// The normal equations of each of the consecutive `spans` at `p` (no
    /// chunk straddles two spans, so each span's sums are those of the
    /// span alone up to rounding) and, with `hac = Some(bt)` and the lane
    /// kernels ([`DriftProblem::lanes_apply`]), the HAC sums of blocks `bt`
    /// formed by the same lanes (and those of all samples of the blocks
    /// when `bt` takes only some).
    pub(crate) fn normal_equations_fused(
        &self,
        p: &[f64],
        spans: &[(usize, usize)],
        hac: Option<(usize, usize)>,
    ) -> (
        Vec<NormalEquations>,
        Option<(ScoreBlocks, Option<ScoreBlocks>)>,
    ) {
        let prep = self.model.base.prepare(&p[..self.model.n_static()]);
        let n = self.model.n_params();
        if self.lanes_apply() {
            // One instance per size class (unused rows hold zeros).
            macro_rules! by_count {
                ($($k:literal)*) => {
                    match (n, hac) {
                        $((n, None) if n <= $k => {
                            let (parts, ()) =
                                self.normal_equations_fixed::<$k, ()>(p, &prep, spans, (1, 1));
                            return (parts, None);
                        })*
                        $((n, Some(bt)) if n <= $k && bt.1 >= bt.0 => {
                            let (parts, first) = self
                                .normal_equations_fixed::<$k, BlockSums<$k>>(p, &prep, spans, bt);
                            return (parts, Some((first, None)));
                        })*
                        $((n, Some(bt)) if n <= $k => {
                            let (parts, (first, all)) = self
                                .normal_equations_fixed::<$k, BothSums<$k>>(p, &prep, spans, bt);
                            return (parts, Some((first, Some(all))));
                        })*
                        _ => unreachable!("lanes_apply bounds the count"),
                    }
                };
            }
            by_count!(12 16 18 20 24 32 48)
        }
        let parts = chunked_spans(
            self.m,
            spans,
            || NormalEquations::new(n),
            |ne, start, chunk| {
                self.sums(p, &prep, start, chunk.len(), Some(ne));
            },
            NormalEquations::merge,
        );
        (parts, None)
    }

    /// [`DriftProblem::normal_equations_fused`] at `p` for `fuse`.
    pub(crate) fn fused_pass(&self, p: &[f64], fuse: &DriftFuse) -> DriftSums {
        let (spans, hac) = self.normal_equations_fused(p, &fuse.spans, fuse.hac);
        DriftSums { spans, hac }
    }
}

/// A [`DriftProblem`] for LM whose normal-equations passes also form the
/// sums of a [`DriftFuse`], keeping those of the pass with the lowest cost
/// (LM's current point) with that point, as [`ScoredProblem`] does.
pub(crate) struct FusedDrift<'a> {
    /// The problem.
    pub(crate) base: DriftProblem<'a>,
    fuse: DriftFuse,
    kept: Cheapest<DriftSums>,
}

impl<'a> FusedDrift<'a> {
    /// `base` with the sums of `fuse` in its passes.
    pub(crate) fn new(base: DriftProblem<'a>, fuse: DriftFuse) -> Self {
        FusedDrift {
            base,
            fuse,
            kept: Cheapest::new(),
        }
    }

    /// The sums kept, if they are those at `p`.
    pub(crate) fn into_sums_at(self, p: &[f64]) -> Option<DriftSums> {
        self.kept.into_at(p)
    }
}

impl Problem for FusedDrift<'_> {
    fn n_params(&self) -> usize {
        self.base.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        let sums = self.base.fused_pass(p, &self.fuse);
        let ne = sums.total(self.base.n_params());
        self.kept.offer(ne.ssr, p, sums);
        ne
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.base.cost(p)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::calibrate::fit::basis_from_start;
    use crate::model::Params;
    use crate::sim::simulate;
    use crate::solve::quadric;

    pub(crate) fn problem_data(n: usize) -> (simulate::Samples, Params) {
        let mut truth = simulate::benchmark_sensor();
        truth.k[0][3] = 4.1e-18;
        truth.k[1][3] = -1.1e-18;
        truth.k[2][3] = 2.5e-18;
        let s = simulate::synthesize_random(&truth, n, 49_000.0, 1.0, &mut simulate::rng(3));
        (s, truth)
    }

    /// The AVX and the portable kernels give the same bits, for every
    /// structure and chunks whose length is not a multiple of LANES.
    #[test]
    fn avx_and_portable_kernels_agree_exactly() {
        if !has_avx() {
            return;
        }
        let (s, truth) = problem_data(1008);
        let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
        let basis = basis_from_start(&s.m, &s.f, &start);
        for spec in [
            "offset",
            "diag",
            "linear",
            "poly3",
            "poly3,1,2",
            "diag-poly2",
        ] {
            let model = BasisModel {
                spec: spec.parse().unwrap(),
                basis,
            };
            let weights: Vec<f64> = (0..s.m.len()).map(|k| 0.5 + (k % 3) as f64).collect();
            let weighted = ScalarProblem {
                model,
                m: &s.m,
                f: &s.f,
                weights: Some(&weights),
            };
            let problem = ScalarProblem {
                weights: None,
                ..weighted
            };
            let prep = model.prepare(&model.from_params(&truth));
            let n = prep.n_params();
            // Chunk ends that leave a full pair of groups, a pair whose
            // second group is short, and a single short group.
            for len in [1003, 1005, 1007, 4, 3] {
                let m = &s.m[..len];
                let portable = problem
                    .normal_chunk::<MAX_PARAMS, false, false, ()>(&prep, 0, m, &PLAIN, &mut ())
                    .0
                    .reduce(n);
                // SAFETY: has_avx() was checked above.
                let avx = unsafe {
                    problem.normal_chunk_avx::<MAX_PARAMS, false, ()>(&prep, 0, m, &PLAIN, &mut ())
                }
                .0
                .reduce(n);
                assert_eq!(portable, avx, "{spec}, {len} samples");
            }
            let portable = problem
                .normal_chunk::<MAX_PARAMS, false, false, ()>(&prep, 0, &s.m, &PLAIN, &mut ())
                .0
                .reduce(n);
            let c0 = problem.cost_chunk::<false>(&prep, 0, &s.m, &PLAIN);
            // SAFETY: as above.
            let c1 = unsafe { problem.cost_chunk_avx::<false>(&prep, 0, &s.m, &PLAIN) };
            assert_eq!(c0.to_bits(), c1.to_bits(), "{spec}");
            assert_eq!(c0.to_bits(), portable.ssr.to_bits(), "{spec}");
        }
    }

    /// The lane kernels compute the normal equations of the per-sample
    /// gradient of `BasisModel::magnitude` (to rounding: the sums are
    /// grouped differently).
    #[test]
    fn lane_normal_equations_match_per_sample_sums() {
        let (s, truth) = problem_data(1001);
        let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
        let basis = basis_from_start(&s.m, &s.f, &start);
        let weights: Vec<f64> = (0..s.m.len()).map(|k| 0.5 + (k % 3) as f64).collect();
        for spec in ["offset", "linear", "poly3", "poly2,0,3"] {
            let model = BasisModel {
                spec: spec.parse().unwrap(),
                basis,
            };
            let p = model.from_params(&truth);
            let n = p.len();
            let problem = ScalarProblem {
                model,
                m: &s.m,
                f: &s.f,
                weights: Some(&weights),
            };
            let fast = problem.normal_equations(&p);
            let mut slow = NormalEquations::new(n);
            let mut g = vec![0.0; n];
            for (k, m) in s.m.iter().enumerate() {
                let mag = model.magnitude(&p, model.to_basis(*m), Some(&mut g));
                slow.add(&g, mag - s.f[k] / basis.f_scale, weights[k]);
            }
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-11 * (1.0 + a.abs().max(b.abs()));
            for i in 0..n {
                assert!(close(fast.jtr[i], slow.jtr[i]), "{spec} jtr[{i}]");
                for j in i..n {
                    assert!(
                        close(fast.jtj[i * n + j], slow.jtj[i * n + j]),
                        "{spec} jtj"
                    );
                }
            }
            assert!(close(fast.ssr, slow.ssr));
            assert!(close(problem.cost(&p), slow.ssr));
            assert_eq!(fast.count, s.m.len());
        }
    }

    /// The lane kernels of the drift problem compute the normal equations,
    /// gradient and cost of the per-sample `DriftModel::magnitude` (to
    /// rounding), for every structure, one and two covariates, orders 1
    /// to 3, weighted, at a point with non-zero drifts, on a length that
    /// leaves a short last group; the angle drift takes the per-sample
    /// path.
    #[test]
    fn drift_lane_kernels_match_per_sample_sums() {
        use crate::model::covariate::{CovariateBasis, CovariateKind, CovariateSpec, DriftTerms};
        let (s, truth) = problem_data(2 * crate::numeric::accumulate::CHUNK + 1001);
        let n = s.m.len();
        let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
        let basis = basis_from_start(&s.m, &s.f, &start);
        let temp: Vec<f64> = (0..n).map(|k| 15.0 + 30.0 * k as f64 / n as f64).collect();
        let time: Vec<f64> = (0..n).map(|k| (k as f64 * 0.37).sin() * 100.0).collect();
        let weights: Vec<f64> = (0..n).map(|k| 0.5 + (k % 3) as f64).collect();
        let spec = |kind, order, terms: &str| CovariateSpec {
            kind,
            order,
            terms: terms.parse().unwrap(),
        };
        let tb = CovariateBasis {
            reference: 30.0,
            spread: 8.0,
        };
        let sb = CovariateBasis {
            reference: 0.0,
            spread: 70.0,
        };
        let cases: Vec<(&str, Vec<(CovariateSpec, CovariateBasis)>)> = vec![
            (
                "offset",
                vec![(spec(CovariateKind::Temperature, 2, "offset,scale"), tb)],
            ),
            (
                "diag",
                vec![(spec(CovariateKind::Temperature, 1, "scale"), tb)],
            ),
            (
                "linear",
                vec![(spec(CovariateKind::Temperature, 1, "offset,scale"), tb)],
            ),
            (
                "poly3",
                vec![
                    (spec(CovariateKind::Temperature, 3, "offset,scale"), tb),
                    (spec(CovariateKind::Time, 1, "offset"), sb),
                ],
            ),
            (
                "poly2,0,3",
                vec![(spec(CovariateKind::Temperature, 1, "offset,scale"), tb)],
            ),
            (
                "linear",
                vec![(
                    spec(CovariateKind::Temperature, 1, "offset,scale,angles"),
                    tb,
                )],
            ),
        ];
        let _ = DriftTerms::default();
        for (name, covs) in cases {
            let base = BasisModel {
                spec: name.parse().unwrap(),
                basis,
            };
            let model = DriftModel::new(base, &covs).unwrap();
            let np = model.n_params();
            let mut p = base.from_params(&truth);
            // Non-zero drifts of about 1e-3 of the static parameters.
            p.extend((0..np - p.len()).map(|k| 1e-3 * (k as f64 * 0.7 + 0.3).cos()));
            let problem = DriftProblem {
                model,
                m: &s.m,
                f: &s.f,
                covariates: [Some(&temp[..]), (covs.len() > 1).then_some(&time[..])],
                weights: Some(&weights),
            };
            assert_eq!(problem.lanes_apply(), !model.drifts_angles(), "{name}");
            let fast = problem.normal_equations(&p);
            let (jtr, ssr) = problem.gradient(&p);
            let cost = problem.cost(&p);
            let prep = base.prepare(&p[..model.n_static()]);
            let mut slow = NormalEquations::new(np);
            let mut g = vec![0.0; np];
            for k in 0..n {
                let w = model.scaled([temp[k], time[k]]);
                let mag = model.magnitude(&prep, &p, base.to_basis(s.m[k]), w, Some(&mut g));
                slow.add(&g, mag - s.f[k] / basis.f_scale, weights[k]);
            }
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-10 * (1.0 + a.abs().max(b.abs()));
            for i in 0..np {
                assert!(close(fast.jtr[i], slow.jtr[i]), "{name} jtr[{i}]");
                assert!(close(jtr[i], slow.jtr[i]), "{name} gradient[{i}]");
                for j in i..np {
                    assert!(
                        close(fast.jtj[i * np + j], slow.jtj[i * np + j]),
                        "{name} jtj[{i},{j}]: {} vs {}",
                        fast.jtj[i * np + j],
                        slow.jtj[i * np + j]
                    );
                }
            }
            assert!(close(fast.ssr, slow.ssr), "{name} ssr");
            assert!(close(ssr, slow.ssr) && close(cost, slow.ssr), "{name} cost");
            assert_eq!(fast.count, n);
        }
    }
}
