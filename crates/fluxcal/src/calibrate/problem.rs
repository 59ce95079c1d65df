//! The scalar-calibration problem of paper eq. 7 for the generic solver:
//! residuals, the analytic Jacobian and the streamed normal equations, with
//! AVX kernels over lanes of samples where the CPU has them.

use crate::calibrate::uncertainty::ScoreBlocks;
use crate::model::covariate::{DriftModel, MAX_COVARIATES};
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
#[derive(Debug, Clone, Copy)]
pub(crate) struct Weighing<'a> {
    /// Rows used (the others weigh 0); all when `None`.
    pub(crate) mask: Option<&'a [bool]>,
    /// Huber threshold in basis units; `f64::INFINITY` for least squares.
    pub(crate) huber: f64,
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
    /// `Σ w r²` at `p` with the Huber weights at `p` (the cost of the
    /// weighted least-squares problem whose optimum `p` is, for the
    /// covariance `σ² = Σwr²/(N − P)`), and the number of used rows.
    pub(crate) fn weighted_ssr(&self, p: &[f64]) -> (f64, usize) {
        let prep = self.base.model.prepare(p);
        let w = &self.weighing;
        chunked(
            self.base.m,
            || (0.0, 0),
            |acc, start, chunk| {
                let mut at = 0;
                while at < chunk.len() {
                    let (readings, used) = group(chunk, at);
                    let t = self.base.model.to_basis_lanes(&readings);
                    let mag = prep.magnitude_lanes::<0>(&t, None);
                    let (r, wt, _) = self.base.residual_lanes::<true>(start + at, &mag, used, w);
                    for l in 0..used {
                        acc.0 += wt[l] * r[l] * r[l];
                        acc.1 += usize::from(wt[l] > 0.0);
                    }
                    at += LANES;
                }
            },
            |a, b| {
                a.0 += b.0;
                a.1 += b.1;
            },
        )
    }
}

/// The plain weighing of [`ScalarProblem`]'s own [`Problem`] impl.
const PLAIN: Weighing<'static> = Weighing {
    mask: None,
    huber: f64::INFINITY,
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
        let fs = self.model.basis.f_scale;
        self.m
            .par_chunks(RESIDUAL_BLOCK)
            .enumerate()
            .fold(&init, |mut acc, (b, chunk)| {
                let start = b * RESIDUAL_BLOCK;
                let mut r = [0.0; RESIDUAL_BLOCK];
                let mut at = 0;
                while at < chunk.len() {
                    let (readings, used) = group(chunk, at);
                    let t = self.model.to_basis_lanes(&readings);
                    let mag = prep.magnitude_lanes::<0>(&t, None);
                    for l in 0..used {
                        r[at + l] = mag[l] * fs - self.f[start + at + l];
                    }
                    at += LANES;
                }
                k(&mut acc, start, &r[..chunk.len()]);
                acc
            })
            .reduce(&init, &merge)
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
    /// rank-1 updates are unrolled and vectorised.
    fn normal_equations_fixed<const P: usize, const H: bool>(
        &self,
        prep: &Prepared,
        wt: &Weighing,
    ) -> NormalEquations {
        let n = prep.n_params();
        let avx = has_avx();
        chunked(
            self.m,
            || NormalEquations::new(n),
            |ne, start, chunk| {
                let (acc, extra) = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.normal_chunk_avx::<P, H>(prep, start, chunk, wt)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.normal_chunk::<P, false, H>(prep, start, chunk, wt)
                };
                *ne = acc.reduce(n);
                if H {
                    // Huber's cost beyond the threshold: ρ − w r².
                    ne.ssr += extra.iter().fold(0.0, |s, v| s + v);
                }
            },
            NormalEquations::merge,
        )
    }

    /// The normal equations at `p` under `wt`.
    fn normal_equations_with<const H: bool>(&self, p: &[f64], wt: &Weighing) -> NormalEquations {
        let prep = self.model.prepare(p);
        // One instance per parameter count a model can have (4 to
        // MAX_PARAMS), so that every count runs the unrolled kernel.
        macro_rules! by_count {
            ($($k:literal)*) => {
                match prep.n_params() {
                    $($k => self.normal_equations_fixed::<$k, H>(&prep, wt),)*
                    _ => self.normal_equations_fixed::<MAX_PARAMS, H>(&prep, wt),
                }
            };
        }
        by_count!(4 6 7 8 9 10 11 12 13 14 15 16 17)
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

    /// The sums of one chunk (samples from index `start` on).
    #[inline(always)]
    fn normal_chunk<const P: usize, const AVX: bool, const H: bool>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        wt: &Weighing,
    ) -> (LaneNormal<P>, Lanes) {
        let mut acc = LaneNormal::<P>::default();
        let mut extra = [0.0; LANES];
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
                let a = LaneGroup {
                    g: &ga,
                    r: &ra,
                    w: &wa,
                    used: used_a,
                };
                let b = LaneGroup {
                    g: &gb,
                    r: &rb,
                    w: &wb,
                    used: used_b,
                };
                // SAFETY: only `normal_chunk_avx`, which requires AVX, sets AVX.
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    acc.add2_avx(a, b)
                }
            } else if AVX {
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    acc.add_avx(&ga, &ra, &wa, used_a)
                }
            } else {
                acc.add(&ga, &ra, &wa, used_a);
            }
            at += step;
        }
        (acc, extra)
    }

    /// The gradients (into `g`), residuals and weights of the group of
    /// samples from `chunk[at]` on, with zeros in the lanes past the
    /// chunk's end, and how many lanes are samples; with `H`, Huber's
    /// `ρ − w r²` added to `extra`.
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
        extra: &mut Lanes,
    ) -> (Lanes, Lanes, usize) {
        let (readings, used) = group(chunk, at);
        let t = self.model.to_basis_lanes(&readings);
        let mag = prep.magnitude_lanes(&t, Some(g));
        let (r, w, x) = self.residual_lanes::<H>(start + at, &mag, used, wt);
        if H {
            for l in 0..LANES {
                extra[l] += x[l];
            }
        }
        if used < LANES {
            // Unused lanes add exact zeros.
            for gj in g.iter_mut() {
                gj[used..].fill(0.0);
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
    unsafe fn normal_chunk_avx<const P: usize, const H: bool>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        wt: &Weighing,
    ) -> (LaneNormal<P>, Lanes) {
        self.normal_chunk::<P, true, H>(prep, start, chunk, wt)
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
            let (r, w, x) = self.residual_lanes::<H>(start + at, &mag, used, wt);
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
    /// `wt` (mask, Huber) and Huber's `ρ − w r²` per lane.
    #[inline(always)]
    fn residual_lanes<const H: bool>(
        &self,
        k: usize,
        mag: &Lanes,
        used: usize,
        wt: &Weighing,
    ) -> (Lanes, Lanes, Lanes) {
        let inv_fs = 1.0 / self.model.basis.f_scale;
        let mut r = [0.0; LANES];
        let mut w = [0.0; LANES];
        let mut extra = [0.0; LANES];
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
                    extra[l] = w[l] * (t * a - t * t);
                    w[l] *= t / a;
                }
            }
        }
        (r, w, extra)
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
    /// per update with AVX, as [`ScalarProblem`]'s kernel).
    #[inline(always)]
    fn normal_chunk<const P: usize, const AVX: bool>(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
    ) -> LaneNormal<P> {
        let mut acc = LaneNormal::<P>::default();
        let step = if AVX { 2 * LANES } else { LANES };
        let mut ga = [[0.0; LANES]; P];
        let mut gb = [[0.0; LANES]; P];
        let mut at = 0;
        while at < chunk.len() {
            let (ra, wa, used_a) = self.lanes_at(prep, p, start, chunk, at, Some(&mut ga));
            if AVX && at + LANES < chunk.len() {
                let (rb, wb, used_b) =
                    self.lanes_at(prep, p, start, chunk, at + LANES, Some(&mut gb));
                let a = LaneGroup {
                    g: &ga,
                    r: &ra,
                    w: &wa,
                    used: used_a,
                };
                let b = LaneGroup {
                    g: &gb,
                    r: &rb,
                    w: &wb,
                    used: used_b,
                };
                // SAFETY: only `normal_chunk_avx`, which requires AVX, sets AVX.
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    acc.add2_avx(a, b)
                }
            } else if AVX {
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    acc.add_avx(&ga, &ra, &wa, used_a)
                }
            } else {
                acc.add(&ga, &ra, &wa, used_a);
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
    unsafe fn normal_chunk_avx<const P: usize>(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
    ) -> LaneNormal<P> {
        self.normal_chunk::<P, true>(prep, p, start, chunk)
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

    fn normal_equations_fixed<const P: usize>(
        &self,
        p: &[f64],
        prep: &Prepared,
    ) -> NormalEquations {
        let n = self.model.n_params();
        let avx = has_avx();
        chunked(
            self.m,
            || NormalEquations::new(n),
            |ne, start, chunk| {
                let acc = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.normal_chunk_avx::<P>(prep, p, start, chunk)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.normal_chunk::<P, false>(prep, p, start, chunk)
                };
                *ne = acc.reduce(n);
            },
            NormalEquations::merge,
        )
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
        by_count!(12 16 20 24 32 48)
    }
}

impl Problem for DriftProblem<'_> {
    fn n_params(&self) -> usize {
        self.model.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        let prep = self.model.base.prepare(&p[..self.model.n_static()]);
        let n = self.model.n_params();
        if self.lanes_apply() {
            // One instance per size class (unused rows hold zeros).
            macro_rules! by_count {
                ($($k:literal)*) => {
                    match n {
                        $(n if n <= $k => return self.normal_equations_fixed::<$k>(p, &prep),)*
                        _ => unreachable!("lanes_apply bounds the count"),
                    }
                };
            }
            by_count!(12 16 20 24 32 48)
        }
        chunked(
            self.m,
            || NormalEquations::new(n),
            |ne, start, chunk| {
                self.sums(p, &prep, start, chunk.len(), Some(ne));
            },
            NormalEquations::merge,
        )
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
// The HAC sandwich's pass (crate::calibrate::uncertainty): block sums of
// the scores `w r ∂r/∂p` and lag-1 sums of `u = √w r` in the lane kernels
// of the normal equations, without their rank-1 updates.

/// The runs of samples a HAC pass over `len` samples evaluates (offsets
/// in the span): all of them in one run when `take ≥ block`, otherwise the
/// first `take` of each block of `block`.
pub(crate) fn runs(len: usize, block: usize, take: usize) -> Vec<(usize, usize)> {
    if take >= block {
        vec![(0, len)]
    } else {
        (0..len)
            .step_by(block)
            .map(|s| (s, (s + take).min(len)))
            .collect()
    }
}

/// [`ScoreBlocks`] of a span of samples, fed one group of [`LANES`]
/// samples at a time (in order, from the span's first sample).
struct BlockSums<const P: usize> {
    /// Parameters (the rows of the lanes that are summed).
    n: usize,
    block: usize,
    out: ScoreBlocks,
    /// Per-lane score sums of the current block, `cur`, which ends at
    /// span offset `end`.
    acc: [Lanes; P],
    cur: usize,
    end: usize,
    sq: Lanes,
    lag: Lanes,
    /// `u` of the sample before the current group (0 before the first).
    prev: f64,
}

impl<const P: usize> BlockSums<P> {
    fn new(n: usize, len: usize, block: usize) -> Self {
        BlockSums {
            n,
            block,
            out: ScoreBlocks {
                sums: vec![0.0; len.div_ceil(block) * n],
                ..ScoreBlocks::default()
            },
            acc: [[0.0; LANES]; P],
            cur: 0,
            end: block,
            sq: [0.0; LANES],
            lag: [0.0; LANES],
            prev: 0.0,
        }
    }

    /// Starts a run of samples that does not follow the previous one (no
    /// neighbour pair across).
    #[inline(always)]
    fn restart(&mut self) {
        self.prev = 0.0;
    }

    /// Moves the current block's sums to its slot and starts the next.
    #[inline(always)]
    fn flush(&mut self) {
        let row = &mut self.out.sums[self.cur * self.n..(self.cur + 1) * self.n];
        for (s, a) in row.iter_mut().zip(self.acc.iter_mut()) {
            *s += (a[0] + a[1]) + (a[2] + a[3]);
            *a = [0.0; LANES];
        }
        self.cur += 1;
        self.end += self.block;
    }

    /// The group of samples from span offset `at` on: gradients `g`,
    /// residuals `r` and weights `w` (zeros past `used`).
    #[inline(always)]
    fn add(&mut self, at: usize, g: &[Lanes; P], r: &Lanes, w: &Lanes, used: usize) {
        let mut wr = [0.0; LANES];
        let mut u = [0.0; LANES];
        for l in 0..LANES {
            wr[l] = w[l] * r[l];
            u[l] = w[l].sqrt() * r[l];
        }
        let before = [self.prev, u[0], u[1], u[2]];
        for l in 0..LANES {
            self.sq[l] += u[l] * u[l];
            self.lag[l] += before[l] * u[l];
        }
        if at == 0 {
            self.out.first[0] = u[0];
        }
        // (`first` and `last` join contiguous spans; sparse runs are not.)
        self.prev = u[used - 1];
        while at >= self.end {
            self.flush();
        }
        if at + used <= self.end {
            for j in 0..P {
                for l in 0..LANES {
                    self.acc[j][l] += g[j][l] * wr[l];
                }
            }
        } else {
            // The group crosses block boundaries: lane by lane.
            for l in 0..used {
                while at + l >= self.end {
                    self.flush();
                }
                for j in 0..P {
                    self.acc[j][l] += g[j][l] * wr[l];
                }
            }
        }
    }

    fn finish(mut self) -> ScoreBlocks {
        if !self.out.sums.is_empty() {
            self.flush();
        }
        let sum = |a: &Lanes| (a[0] + a[1]) + (a[2] + a[3]);
        self.out.sq = sum(&self.sq);
        self.out.lag = sum(&self.lag);
        self.out.last[0] = self.prev;
        self.out
    }
}

impl ScalarProblem<'_> {
    /// [`ScoreBlocks`] of the samples `start..end` at `p` (`start` a
    /// multiple of `block`; the first `take` samples of each block), in the
    /// lane kernel of the normal equations.
    pub(crate) fn score_blocks(
        &self,
        p: &[f64],
        start: usize,
        end: usize,
        (block, take): (usize, usize),
    ) -> ScoreBlocks {
        let prep = self.model.prepare(p);
        macro_rules! by_count {
            ($($k:literal)*) => {
                match prep.n_params() {
                    $($k => self.score_blocks_fixed::<$k>(&prep, start, end, (block, take)),)*
                    _ => self.score_blocks_fixed::<MAX_PARAMS>(&prep, start, end, (block, take)),
                }
            };
        }
        by_count!(4 6 7 8 9 10 11 12 13 14 15 16 17)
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
        let (block, take) = bt;
        let all = &self.m[start..end];
        let mut acc = BlockSums::<P>::new(prep.n_params(), all.len(), block);
        let mut g = [[0.0; LANES]; P];
        let mut extra = [0.0; LANES];
        for (s, e) in runs(all.len(), block, take) {
            acc.restart();
            let chunk = &all[..e];
            let mut at = s;
            while at < e {
                let (r, w, used) = self
                    .gradient_lanes::<P, false>(prep, start, chunk, at, &mut g, &PLAIN, &mut extra);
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

impl DriftProblem<'_> {
    /// [`ScoreBlocks`] of the samples `start..end` at `p` (`start` a
    /// multiple of `block`; the first `take` samples of each block) in the
    /// lane kernels; `None` when they do not apply
    /// ([`DriftProblem::lanes_apply`]).
    pub(crate) fn score_blocks(
        &self,
        p: &[f64],
        start: usize,
        end: usize,
        (block, take): (usize, usize),
    ) -> Option<ScoreBlocks> {
        if !self.lanes_apply() {
            return None;
        }
        let prep = self.model.base.prepare(&p[..self.model.n_static()]);
        macro_rules! by_count {
            ($($k:literal)*) => {
                match self.model.n_params() {
                    $(n if n <= $k => self.score_blocks_fixed::<$k>(p, &prep, start, end, (block, take)),)*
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
        let (block, take) = bt;
        let all = &self.m[start..end];
        let mut acc = BlockSums::<P>::new(self.model.n_params(), all.len(), block);
        let mut g = [[0.0; LANES]; P];
        for (s, e) in runs(all.len(), block, take) {
            acc.restart();
            let chunk = &all[..e];
            let mut at = s;
            while at < e {
                let (r, w, used) = self.lanes_at(prep, p, start, chunk, at, Some(&mut g));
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
                    .normal_chunk::<MAX_PARAMS, false, false>(&prep, 0, m, &PLAIN)
                    .0
                    .reduce(n);
                // SAFETY: has_avx() was checked above.
                let avx =
                    unsafe { problem.normal_chunk_avx::<MAX_PARAMS, false>(&prep, 0, m, &PLAIN) }
                        .0
                        .reduce(n);
                assert_eq!(portable, avx, "{spec}, {len} samples");
            }
            let portable = problem
                .normal_chunk::<MAX_PARAMS, false, false>(&prep, 0, &s.m, &PLAIN)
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
