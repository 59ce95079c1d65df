//! The vector problem's passes: the moment kernels (AVX where the CPU has
//! it), the explicit normal equations, and the problem for LM and for the
//! standard errors.

use crate::calibrate::problem::lanes::by_param_count;
use crate::calibrate::problem::scores::{lane_score_blocks, LaneScores, ScoreBlocks, Scores};
use crate::calibrate::vector::moments::{lane, MomentGroup, MomentSink, Moments};
use crate::calibrate::vector::problem::VectorProblem;
use crate::calibrate::vector::sinks::{
    before_cut, LastChunk, LastCtx, LastSums, ScoreKernel, VectorBlocks, Want, SCORE_SLOTS,
};
use crate::model::alignment::{derivative_axes, rotate_back, rotation};
use crate::model::{Lanes, MAX_PARAMS};
use crate::numeric::accumulate::{chunked, has_avx, LaneGroup, LaneNormal, NormalEquations, LANES};
use crate::solve::lm::Problem;

impl VectorProblem<'_> {
    /// The normal equations of a static model from the Gram matrix of the
    /// per-sample features ([`Moments`]): one pass of `(L + 3)²/2`
    /// multiply-adds per sample (`L ≤ 15`) in the vectorised kernel of
    /// [`VectorProblem::moment_gram`], instead of three rank-1 updates of `P + 3` each;
    /// `Σ|ρ|²` is summed directly, not from the moments (which would cancel
    /// near the optimum).
    pub(crate) fn moment_normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.moment_pass(p, None).0
    }

    /// [`VectorProblem::moment_normal_equations`] and, with `want`, the
    /// sums of a last stage's pass in the same pass ([`LastSums`]).
    pub(crate) fn moment_pass(
        &self,
        p: &[f64],
        want: Option<&Want<'_>>,
    ) -> (NormalEquations, LastSums) {
        let nd = self.n_calibration();
        let th = [p[nd], p[nd + 1], p[nd + 2]];
        let moments = Moments::new(&self.model.base, p, &derivative_axes(th));
        let rot = rotation(th);
        let inv_fs = 1.0 / self.model.base.basis.f_scale;
        let count = 3 * self.m.len();
        let assemble = |mut m: NormalEquations| {
            let ssr = m.ssr;
            m.symmetrize();
            moments.assemble(&m, ssr, count)
        };
        // Widths 9 (offset) to 3 (MAX_ORDER + 2) + 3 = MAX_PARAMS, the
        // macro's last arm.
        let Some(want) = want else {
            return by_param_count!(@ moments.l + 3, K => {
                let (m, ()) = self.moment_gram::<K, ()>(&moments, &rot, inv_fs, &());
                (assemble(m), LastSums::default())
            }; 9 10 11 12 13 14 15 16 17);
        };
        let n = self.m.len();
        let ctx = LastCtx {
            f: want.f,
            rot,
            f_scale: self.model.base.basis.f_scale,
            l: moments.l,
            first: want.hac,
            all: want
                .hac
                .filter(|(block, take)| want.all && take < block)
                .map(|(b, _)| (b, b)),
            probe: want.probe,
            bounds: want
                .blocks
                .map(|g| (0..=g).map(|b| b * n / g).collect())
                .unwrap_or_default(),
        };
        by_param_count!(@ moments.l + 3, K => {
            let (m, sums) = self.moment_gram::<K, LastChunk<K>>(&moments, &rot, inv_fs, &ctx);
            (assemble(m), sums)
        }; 9 10 11 12 13 14 15 16 17)
    }

    /// The Gram matrix of the features ([`Moments::features`]) of all
    /// samples, with `Σ|ρ|²`, and the sums of `S` over them: [`LANES`]
    /// samples a lane group and two groups per [`LaneNormal::add2_avx`]
    /// update where the CPU has AVX (the loads and stores of the sums
    /// halved; the same bits as one group at a time, each sum adding its
    /// groups in sample order). The Gram matrix does not depend on `S`.
    pub(crate) fn moment_gram<const P: usize, S: MomentSink<P>>(
        &self,
        moments: &Moments,
        rot: &[[f64; 3]; 3],
        inv_fs: f64,
        ctx: &S::Ctx,
    ) -> (NormalEquations, S::Out) {
        let avx = has_avx();
        chunked(
            self.m,
            || (NormalEquations::new(P), S::Out::default()),
            |(ne, out), start, chunk| {
                let mut sink = S::chunk(ctx, start, start + chunk.len());
                let kernel = (moments, rot, inv_fs, ctx);
                let (acc, before) = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.moment_chunk_avx::<P, S>(kernel, start, chunk, &mut sink)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.moment_chunk::<P, false, S>(kernel, start, chunk, &mut sink)
                };
                *ne = acc.reduce(P);
                *out = sink.finish(ne, before);
            },
            |(total, sums), (ne, part)| {
                total.merge(ne);
                S::join(ctx, sums, part);
            },
        )
    }

    /// The features of the lane group of samples `start + at ..` of
    /// `chunk` (zeros in the lanes past its end) and the rest of its
    /// [`MomentGroup`].
    #[inline(always)]
    pub(crate) fn moment_lanes<const P: usize>(
        &self,
        moments: &Moments,
        rot: &[[f64; 3]; 3],
        inv_fs: f64,
        (start, chunk, at): (usize, &[[f64; 3]], usize),
        g: &mut [Lanes; P],
    ) -> MomentGroup {
        let base = self.model.base;
        let used = (chunk.len() - at).min(LANES);
        let mut t = [[0.0; LANES]; 3];
        let mut target = [[0.0; LANES]; 3];
        let mut w = [0.0; LANES];
        for l in 0..used {
            let k = start + at + l;
            let tl = base.to_basis(chunk[at + l]);
            let bl = rotate_back(rot, self.b_ref[k]).map(|v| v * inv_fs);
            for a in 0..3 {
                t[a][l] = tl[a];
                target[a][l] = bl[a];
            }
            w[l] = 1.0;
        }
        let (mut rho, mut b) = moments.features_lanes::<P>(&t, &target, g);
        if used < LANES {
            // Lanes past the chunk's end add exact zeros.
            for gj in g.iter_mut().chain(&mut rho).chain(&mut b) {
                gj[used..].fill(0.0);
            }
        }
        let r = lane(|l| {
            (rho[0][l] * rho[0][l] + rho[1][l] * rho[1][l] + rho[2][l] * rho[2][l]).sqrt()
        });
        MomentGroup { r, w, rho, b, used }
    }

    /// The Gram sums of one chunk (see [`VectorProblem::moment_gram`]),
    /// with the sums before each of the sink's cuts, and the sink fed.
    #[inline(always)]
    pub(crate) fn moment_chunk<const P: usize, const AVX: bool, S: MomentSink<P>>(
        &self,
        (moments, rot, inv_fs, ctx): (&Moments, &[[f64; 3]; 3], f64, &S::Ctx),
        start: usize,
        chunk: &[[f64; 3]],
        sink: &mut S,
    ) -> (LaneNormal<P>, Vec<NormalEquations>) {
        let mut acc = LaneNormal::<P>::default();
        let mut before = Vec::new();
        let step = if AVX { 2 * LANES } else { LANES };
        let mut ga = [[0.0; LANES]; P];
        let mut gb = [[0.0; LANES]; P];
        let mut at = 0;
        while at < chunk.len() {
            let a = self.moment_lanes(moments, rot, inv_fs, (start, chunk, at), &mut ga);
            let b = if AVX && at + LANES < chunk.len() {
                let group = (start, chunk, at + LANES);
                Some(self.moment_lanes(moments, rot, inv_fs, group, &mut gb))
            } else {
                None
            };
            while let Some(&cut) = sink.cuts().get(before.len()) {
                if cut >= start + at + step {
                    break;
                }
                let groups = [Some((&ga, &a)), b.as_ref().map(|b| (&gb, b))];
                before.push(before_cut(&acc, groups, cut - start - at));
            }
            sink.group(ctx, start + at, &ga, &a);
            let group_a = LaneGroup {
                g: &ga,
                r: &a.r,
                w: &a.w,
                used: a.used,
            };
            match &b {
                Some(b) => {
                    sink.group(ctx, start + at + LANES, &gb, b);
                    let group_b = LaneGroup {
                        g: &gb,
                        r: &b.r,
                        w: &b.w,
                        used: b.used,
                    };
                    // SAFETY: only `moment_chunk_avx`, which requires AVX, sets AVX.
                    unsafe { acc.add_groups::<AVX>(group_a, Some(group_b)) }
                }
                // SAFETY: as above.
                None => unsafe { acc.add_groups::<AVX>(group_a, None) },
            }
            at += step;
        }
        (acc, before)
    }

    /// [`VectorProblem::moment_chunk`] compiled for AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    pub(crate) unsafe fn moment_chunk_avx<const P: usize, S: MomentSink<P>>(
        &self,
        kernel: (&Moments, &[[f64; 3]; 3], f64, &S::Ctx),
        start: usize,
        chunk: &[[f64; 3]],
        sink: &mut S,
    ) -> (LaneNormal<P>, Vec<NormalEquations>) {
        self.moment_chunk::<P, true, S>(kernel, start, chunk, sink)
    }

    /// The HAC pass of a static model over the samples `start..end` at `p`
    /// for blocks `bt` ([`Scores::score_blocks`]) in the moment kernel's
    /// lanes: per lane group the features and `ρ` of
    /// [`VectorProblem::moment_lanes`], the scores `J̃ᵀρ = Σ_l (H[c][l]·ρ)
    /// φ_l` ([`Moments::score_map`]) summed into each block's row as the
    /// samples arrive (each row written once), and the lag-1 sums of `ρ`;
    /// only the runs of `bt` are evaluated. No per-sample score rows, no
    /// explicit Jacobian. `None` for a model with drift terms or more
    /// parameters than [`SCORE_SLOTS`].
    pub(crate) fn score_blocks_moments(
        &self,
        p: &[f64],
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> Option<ScoreBlocks> {
        let np = self.n_params();
        if self.model.n_params() != self.model.n_static() || np > SCORE_SLOTS {
            return None;
        }
        let nd = self.n_calibration();
        let th = [p[nd], p[nd + 1], p[nd + 2]];
        let moments = Moments::new(&self.model.base, p, &derivative_axes(th));
        // The angles' scores `(a_j × B')·ρ = a_j·(B' × ρ)` directly; the
        // map for the calibration parameters.
        let map: Vec<_> = moments
            .score_map()
            .into_iter()
            .filter(|&(c, _, _)| c < nd)
            .collect();
        let rot = rotation(th);
        let inv_fs = 1.0 / self.model.base.basis.f_scale;
        let kernel = (&moments, &map[..], &rot, inv_fs, &derivative_axes(th));
        let kernel = VectorScores {
            problem: self,
            kernel,
            nd: np - 3,
        };
        Some(by_param_count!(@ moments.l + 3, K => {
            lane_score_blocks::<K, _>(&kernel, start, end, bt)
        }; 9 10 11 12 13 14 15 16 17))
    }

    /// The normal equations from the explicit per-sample Jacobian (three
    /// rank-1 updates per sample): the path of models with drift terms,
    /// and the reference the moment form is tested against.
    pub(crate) fn explicit_normal_equations(&self, p: &[f64]) -> NormalEquations {
        let n = self.n_params();
        let at = self.at(p);
        chunked(
            self.m,
            || NormalEquations::new(n),
            |ne, start, chunk| {
                let mut jac = vec![[0.0; 3]; n];
                let mut g = vec![0.0; n];
                for k in start..start + chunk.len() {
                    let (_, rho) = self.sample(&at, k, Some(&mut jac));
                    for a in 0..3 {
                        for (gc, jc) in g.iter_mut().zip(&jac) {
                            *gc = jc[a];
                        }
                        ne.add(&g, rho[a], 1.0);
                    }
                }
            },
            NormalEquations::merge,
        )
    }
}

impl Problem for VectorProblem<'_> {
    fn n_params(&self) -> usize {
        self.model.n_params() + 3
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        if self.model.n_params() == self.model.n_static() {
            self.moment_normal_equations(p)
        } else {
            self.explicit_normal_equations(p)
        }
    }

    fn cost(&self, p: &[f64]) -> f64 {
        let at = self.at(p);
        chunked(
            self.m,
            || 0.0,
            |acc, start, chunk| {
                for k in start..start + chunk.len() {
                    let (_, r) = self.sample(&at, k, None);
                    *acc += r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
                }
            },
            |a, b| *a += b,
        )
    }
}

/// The per-sample scores of the dependent-residual standard errors
/// ([`crate::calibrate::uncertainty`]): the score of sample `k` is
/// `J̃_kᵀ ρ_k` (its three residuals times its 3 × P Jacobian rows; equal to
/// `J_kᵀ r_k` in the reference frame since `R` is orthogonal), and its
/// residuals are the three components of `ρ_k`.
impl Scores for VectorProblem<'_> {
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
        let at = self.at(p);
        let mut jac = vec![[0.0; 3]; self.n_params()];
        for k in ranges.iter().flat_map(|&(s, e)| s..e) {
            let rho = match scores.as_deref_mut() {
                Some(s) => {
                    let (_, rho) = self.sample(&at, k, Some(&mut jac));
                    s.extend(
                        jac.iter()
                            .map(|j| j[0] * rho[0] + j[1] * rho[1] + j[2] * rho[2]),
                    );
                    rho
                }
                None => self.sample(&at, k, None).1,
            };
            resid.extend(rho);
        }
    }

    fn block_normal_equations(&self, p: &[f64], start: usize, end: usize) -> NormalEquations {
        VectorProblem {
            model: self.model,
            m: &self.m[start..end],
            b_ref: &self.b_ref[start..end],
            covariates: self.covariates.map(|c| c.map(|c| &c[start..end])),
        }
        .normal_equations(p)
    }

    fn components(&self) -> usize {
        3
    }

    fn score_blocks(&self, p: &[f64], start: usize, end: usize, bt: (usize, usize)) -> ScoreBlocks {
        self.score_blocks_moments(p, start, end, bt)
            .unwrap_or_else(|| {
                crate::calibrate::problem::scores::score_blocks_by_rows(self, p, start, end, bt)
            })
    }
}

/// The vector problem's lane kernel of the HAC pass: the moment kernel's
/// residuals and features, mapped to the scores of the calibration
/// parameters, and the angles' scores `a_j·(B' × ρ)`.
pub(crate) struct VectorScores<'a> {
    pub(crate) problem: &'a VectorProblem<'a>,
    pub(crate) kernel: ScoreKernel<'a>,
    /// Calibration parameters (the angles follow).
    pub(crate) nd: usize,
}

impl<const P: usize> LaneScores<P> for VectorScores<'_> {
    type Acc = (VectorBlocks, [Lanes; P]);

    #[inline(always)]
    fn begin(&self, start: usize, end: usize, bt: (usize, usize)) -> Self::Acc {
        let blocks = VectorBlocks::new(self.problem.n_params(), start, end, bt);
        (blocks, [[0.0; LANES]; P])
    }

    #[inline(always)]
    fn group(&self, (acc, phi): &mut Self::Acc, at: usize, end: usize) {
        let (moments, map, rot, inv_fs, axes) = self.kernel;
        let nd = self.nd;
        let chunk = &self.problem.m[..end];
        let g = self
            .problem
            .moment_lanes(moments, rot, inv_fs, (0, chunk, at), phi);
        let mut sc = [[0.0; LANES]; SCORE_SLOTS];
        for &(c, j, h) in map {
            let (rho, f) = (&g.rho, &phi[j]);
            let s = &mut sc[c];
            *s = lane(|l| s[l] + (h[0] * rho[0][l] + h[1] * rho[1][l] + h[2] * rho[2][l]) * f[l]);
        }
        let (b, rho) = (&g.b, &g.rho);
        let x = |a: usize, c: usize| lane(|l| b[a][l] * rho[c][l] - b[c][l] * rho[a][l]);
        let bxr = [x(1, 2), x(2, 0), x(0, 1)];
        for (r, ax) in axes.iter().enumerate() {
            sc[nd + r] = lane(|l| ax[0] * bxr[0][l] + ax[1] * bxr[1][l] + ax[2] * bxr[2][l]);
        }
        acc.add(at, &sc, &g.rho, g.used);
    }

    #[inline(always)]
    fn finish((acc, _): Self::Acc) -> ScoreBlocks {
        acc.finish()
    }
}
