//! The drift problem: the scalar problem with offsets, scale factors and
//! angles that drift with covariates (temperature, time), its lane
//! kernels, the standard-error sums it forms in its own passes and its
//! per-sample scores.

use crate::calibrate::problem::lanes::GroupSink;
use crate::calibrate::problem::scalar::{group, Cheapest};
#[cfg(test)]
use crate::calibrate::problem::scores::Reweight;
use crate::calibrate::problem::scores::{
    lane_score_blocks, score_blocks_by_rows, BlockSums, LaneScores, ScoreBlocks, Scores,
};
use crate::model::covariate::{DriftModel, MAX_COVARIATES};
use crate::model::{Lanes, Prepared};
use crate::numeric::accumulate::{
    chunked, chunked_spans, has_avx, LaneGroup, LaneNormal, NormalEquations, LANES,
};
use crate::solve::lm::Problem;

/// The scalar problem with drift terms ([`DriftModel`]): residuals
/// `|B'(t_k, w_k)| - F_k / f_scale` with the covariates `w_k` of each
/// sample. The normal equations are streamed over chunks like
/// `ScalarProblem`'s, [`LANES`] samples at a time in the same AVX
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
    pub(crate) fn values(&self, k: usize) -> [f64; MAX_COVARIATES] {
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
    pub(crate) fn sums(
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
    pub(crate) fn scaled_lanes(&self, k: usize, used: usize) -> [Lanes; MAX_COVARIATES] {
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
    pub(crate) fn lanes_at<const P: usize>(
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
    /// per update with AVX, as `ScalarProblem`'s kernel); each group of
    /// samples also goes to `sink`.
    #[inline(always)]
    pub(crate) fn normal_chunk<const P: usize, const AVX: bool, S: GroupSink<P>>(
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
    pub(crate) unsafe fn normal_chunk_avx<const P: usize, S: GroupSink<P>>(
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
    pub(crate) fn gradient_chunk<const P: usize>(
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
    pub(crate) unsafe fn gradient_chunk_avx<const P: usize>(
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
    pub(crate) fn cost_chunk(
        &self,
        prep: &Prepared,
        p: &[f64],
        start: usize,
        chunk: &[[f64; 3]],
    ) -> f64 {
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
    pub(crate) unsafe fn cost_chunk_avx(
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
    pub(crate) fn normal_equations_fixed<const P: usize, S: GroupSink<P>>(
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

    pub(crate) fn gradient_fixed<const P: usize>(
        &self,
        p: &[f64],
        prep: &Prepared,
    ) -> (Vec<f64>, f64) {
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
    /// drift fit, [`crate::calibrate::fit::covariates::fit_covariates`]), at about a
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
        let kernel = DriftScores {
            problem: self,
            p,
            prep: &prep,
        };
        macro_rules! by_count {
            ($($k:literal)*) => {
                match self.model.n_params() {
                    $(n if n <= $k => lane_score_blocks::<$k, _>(&kernel, start, end, bt),)*
                    _ => unreachable!("lanes_apply bounds the count"),
                }
            };
        }
        Some(by_count!(12 16 20 24 32 48))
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
    pub(crate) first: BlockSums<P>,
    pub(crate) all: BlockSums<P>,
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
    pub(crate) fuse: DriftFuse,
    pub(crate) kept: Cheapest<DriftSums>,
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

/// The drift problem's lane kernel of the HAC pass at a prepared point.
pub(crate) struct DriftScores<'a> {
    pub(crate) problem: &'a DriftProblem<'a>,
    pub(crate) p: &'a [f64],
    pub(crate) prep: &'a Prepared,
}

impl<const P: usize> LaneScores<P> for DriftScores<'_> {
    type Acc = (BlockSums<P>, [Lanes; P]);

    #[inline(always)]
    fn begin(&self, start: usize, end: usize, bt: (usize, usize)) -> Self::Acc {
        let sums = BlockSums::<P>::span(self.problem.model.n_params(), start, end, bt);
        (sums, [[0.0; LANES]; P])
    }

    #[inline(always)]
    fn group(&self, (sums, g): &mut Self::Acc, at: usize, end: usize) {
        let chunk = &self.problem.m[..end];
        let (r, w, used) = self
            .problem
            .lanes_at(self.prep, self.p, 0, chunk, at, Some(&mut *g));
        sums.add(at, g, &r, &w, used);
    }

    #[inline(always)]
    fn finish((sums, _): Self::Acc) -> ScoreBlocks {
        sums.finish()
    }
}
