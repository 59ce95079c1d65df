//! The moments of the vector problem: its normal equations as products of
//! per-sample features, which the lane kernels sum.

use crate::calibrate::problem::scores::ScoreBlocks;
use crate::model::alignment::cross;
use crate::model::{BasisModel, Lanes};
use crate::numeric::accumulate::{NormalEquations, LANES};
use rayon::prelude::*;

/// The static model's layout for the moment form of the normal equations
/// ([`VectorProblem::moment_normal_equations`]): every column of `J̃` and
/// the residual `ρ` is `Σ_l H[c][l] φ_l` with fixed 3-vectors `H` and the
/// per-sample features `φ = (t_iⁿ d_i for n = 0..o_i, s_i per axis i;
/// Rᵀ B_ref / f_scale)`, `d_i = t_i - u_i`, `s_i = Σ_n q_in t_iⁿ`.
pub(crate) struct Moments {
    /// Scale coefficients per axis (the offset structure's common one on
    /// every axis), offsets `u`, orders.
    pub(crate) q: [[f64; 4]; 3],
    pub(crate) u: [f64; 3],
    pub(crate) orders: [usize; 3],
    /// First feature of each axis.
    pub(crate) base: [usize; 3],
    /// Number of features of the readings (`Σ (o_i + 2)`).
    pub(crate) l: usize,
    /// The angle matrix `T`.
    pub(crate) tm: [[f64; 3]; 3],
    /// `H[c][l]`, columns `0..n` then the residual.
    pub(crate) h: Vec<Vec<[f64; 3]>>,
}

impl Moments {
    pub(crate) fn new(model: &BasisModel, p: &[f64], axes: &[[f64; 3]; 3]) -> Moments {
        let spec = model.spec;
        let ns = spec.n_params();
        let layout = spec.split(&p[..ns]);
        let offset_structure = spec.structure == crate::model::Structure::Offset;
        let orders = if offset_structure {
            [0; 3]
        } else {
            spec.orders
        };
        let mut q = [[0.0; 4]; 3];
        for i in 0..3 {
            q[i][..=orders[i]].copy_from_slice(&layout.k[i][..=orders[i]]);
        }
        let [a, b, g] = layout.angles.unwrap_or([0.0; 3]);
        let tm = crate::model::angle_matrix(a, b, g);
        let tcol = |i: usize| [tm[0][i], tm[1][i], tm[2][i]];
        let mut base = [0; 3];
        for i in 1..3 {
            base[i] = base[i - 1] + orders[i - 1] + 2;
        }
        let l = base[2] + orders[2] + 2;
        let n = ns + 3;
        let width = l + 3;
        let mut h = vec![vec![[0.0; 3]; width]; n + 1];
        let mut c = 0;
        // Scale coefficients.
        if offset_structure {
            for i in 0..3 {
                h[0][base[i]] = tcol(i);
            }
            c = 1;
        } else {
            for i in 0..3 {
                for nn in 0..=orders[i] {
                    h[c][base[i] + nn] = tcol(i);
                    c += 1;
                }
            }
        }
        // Angles alpha, beta, gamma: fixed vectors times v_1 or v_2.
        if let Some(ang) = layout.angles {
            let (sa, ca) = ang[0].sin_cos();
            let (sb, cb) = ang[1].sin_cos();
            let (sg, cg) = ang[2].sin_cos();
            let dirs = [
                (0, [-sa, 0.0, ca]),
                (1, [cg * cb, -cg * sb, 0.0]),
                (1, [-sg * sb, -sg * cb, cg]),
            ];
            for (axis, dir) in dirs {
                for nn in 0..=orders[axis] {
                    h[c][base[axis] + nn] = dir.map(|x| x * q[axis][nn]);
                }
                c += 1;
            }
        }
        // Offsets.
        for i in 0..3 {
            h[c][base[i] + orders[i] + 1] = tcol(i).map(|x| -x);
            c += 1;
        }
        // Rotation angles: a_j × B' = Σ_i (a_j × T e_i) v_i.
        for axis in axes {
            for i in 0..3 {
                let dir = cross(*axis, tcol(i));
                for nn in 0..=orders[i] {
                    h[c][base[i] + nn] = dir.map(|x| x * q[i][nn]);
                }
            }
            c += 1;
        }
        debug_assert_eq!(c, n);
        // The residual: B' - Rᵀ B_ref / f_scale.
        for i in 0..3 {
            for nn in 0..=orders[i] {
                h[n][base[i] + nn] = tcol(i).map(|x| x * q[i][nn]);
            }
        }
        for a in 0..3 {
            h[n][l + a][a] = -1.0;
        }
        Moments {
            q,
            u: layout.offset,
            orders,
            base,
            l,
            tm,
            h,
        }
    }

    /// The features of one sample (reading `t` in basis units, target
    /// `Rᵀ B_ref / f_scale`) and `|ρ|`: lane 0 of
    /// [`Moments::features_lanes`], for the one-sample reference kernel in
    /// tests.
    #[cfg(test)]
    pub(crate) fn features<const P: usize>(
        &self,
        t: [f64; 3],
        target: [f64; 3],
    ) -> ([f64; P], f64) {
        let mut phi = [[0.0; LANES]; P];
        let rho = self
            .features_lanes(
                &t.map(|v| [v; LANES]),
                &target.map(|v| [v; LANES]),
                &mut phi,
            )
            .0;
        (
            phi.map(|f| f[0]),
            (rho[0][0] * rho[0][0] + rho[1][0] * rho[1][0] + rho[2][0] * rho[2][0]).sqrt(),
        )
    }

    /// The features `φ` (see [`Moments`]) of [`LANES`] samples, lane `l`
    /// in `phi[·][l]` (readings `t` in basis units and targets
    /// `Rᵀ B_ref / f_scale` in lanes), written where the lane kernel reads
    /// them; returns the residuals `ρ = B' - target` and the calibrated
    /// vectors `B' = T v` (sensor frame, basis units) per lane.
    #[inline(always)]
    pub(crate) fn features_lanes<const P: usize>(
        &self,
        t: &[Lanes; 3],
        target: &[Lanes; 3],
        phi: &mut [Lanes; P],
    ) -> ([Lanes; 3], [Lanes; 3]) {
        let mut v = [[0.0; LANES]; 3];
        for i in 0..3 {
            let ti = t[i];
            let d = lane(|l| ti[l] - self.u[i]);
            let mut tn = d;
            let b = self.base[i];
            let mut s = [0.0; LANES];
            let mut pow = [1.0; LANES];
            for nn in 0..=self.orders[i] {
                phi[b + nn] = tn;
                let q = self.q[i][nn];
                s = lane(|l| s[l] + q * pow[l]);
                pow = lane(|l| pow[l] * ti[l]);
                tn = lane(|l| tn[l] * ti[l]);
            }
            phi[b + self.orders[i] + 1] = s;
            v[i] = lane(|l| s[l] * d[l]);
        }
        for a in 0..3 {
            phi[self.l + a] = target[a];
        }
        // B' = T v, ρ = B' - target.
        let tm = &self.tm;
        let bv = |a: usize| lane(|l| tm[a][0] * v[0][l] + tm[a][1] * v[1][l] + tm[a][2] * v[2][l]);
        let b = [bv(0), bv(1), bv(2)];
        let rho = |a: usize| lane(|l| b[a][l] - target[a][l]);
        ([rho(0), rho(1), rho(2)], b)
    }

    /// `JᵀJ`, `Jᵀρ` from the features' Gram matrix `m` (width × width,
    /// symmetric) and `Σ|ρ|²`.
    pub(crate) fn assemble(&self, m: &NormalEquations, ssr: f64, count: usize) -> NormalEquations {
        let w = m.n;
        let n = self.h.len() - 1;
        // G[c][l'] = Σ_l M[l'][l] H[c][l].
        let g: Vec<Vec<[f64; 3]>> = self
            .h
            .iter()
            .map(|hc| {
                (0..w)
                    .map(|l2| {
                        let mut acc = [0.0; 3];
                        for (l1, hv) in hc.iter().enumerate() {
                            let mv = m.jtj[l2 * w + l1];
                            if hv != &[0.0; 3] {
                                for a in 0..3 {
                                    acc[a] += mv * hv[a];
                                }
                            }
                        }
                        acc
                    })
                    .collect()
            })
            .collect();
        let dot = |x: &[[f64; 3]], y: &[[f64; 3]]| -> f64 {
            x.iter()
                .zip(y)
                .map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
                .sum()
        };
        let mut ne = NormalEquations::new(n);
        for c in 0..n {
            for c2 in c..n {
                ne.jtj[c * n + c2] = dot(&self.h[c2], &g[c]);
            }
            ne.jtr[c] = dot(&self.h[n], &g[c]);
        }
        ne.ssr = ssr;
        ne.count = count;
        ne
    }

    /// The nonzero `H[c][l]` of the columns `c < n` of `J̃` and the reading
    /// features `l < L`: what maps the block sums `Σ ρ_a φ_l` to the block
    /// sums of the scores `J̃ᵀρ` ([`Moments::scores_into`]).
    pub(crate) fn score_map(&self) -> Vec<(usize, usize, [f64; 3])> {
        let n = self.h.len() - 1;
        (0..n)
            .flat_map(|c| (0..self.l).map(move |l| (c, l)))
            .filter(|&(c, l)| self.h[c][l] != [0.0; 3])
            .map(|(c, l)| (c, l, self.h[c][l]))
            .collect()
    }

    /// The HAC sums of the scores `J̃_kᵀρ_k` (`n` parameters) from those of
    /// the features, one [`ScoreBlocks`] per residual component `a` whose
    /// block rows hold `Σ ρ_a φ_l` over the block's samples (`l < L`) and
    /// whose residual sums are those of `ρ_a`: the score of a sample is
    /// `Σ_l (H[c][l]·ρ) φ_l`, so its block sum is `Σ_l Σ_a H[c][l][a]
    /// Σ ρ_a φ_l`; `Σ|ρ|²` and the lag-1 sums of `ρ` add over the
    /// components.
    pub(crate) fn scores_of(
        &self,
        map: &[(usize, usize, [f64; 3])],
        parts: [ScoreBlocks; 3],
        n: usize,
    ) -> ScoreBlocks {
        let l = self.l;
        let convert = |f: [&[f64]; 3]| -> Vec<f64> {
            let rows = f[0].len() / l;
            let mut out = vec![0.0; rows * n];
            for (b, row) in out.chunks_exact_mut(n).enumerate() {
                let at = b * l;
                for &(c, j, hv) in map {
                    row[c] += hv[0] * f[0][at + j] + hv[1] * f[1][at + j] + hv[2] * f[2][at + j];
                }
            }
            out
        };
        let pieces: Vec<[&[f64]; 3]> = {
            let [a, b, c] = [0, 1, 2].map(|i| parts[i].pieces());
            a.into_iter()
                .zip(b)
                .zip(c)
                .map(|((a, b), c)| [a, b, c])
                .collect()
        };
        let mut sums: Vec<Vec<f64>> = if pieces.len() > 1 {
            pieces.into_par_iter().map(convert).collect()
        } else {
            pieces.into_iter().map(convert).collect()
        };
        let [a, b, c] = &parts;
        ScoreBlocks {
            sums: sums.pop().unwrap_or_default(),
            earlier: sums,
            start: a.start,
            end: a.end,
            base: a.base,
            sq: a.sq + b.sq + c.sq,
            lag: a.lag + b.lag + c.lag,
            first: [a.first[0], b.first[0], c.first[0]],
            last: [a.last[0], b.last[0], c.last[0]],
        }
    }
}

/// `f(l)` for each lane `l` (unrolled, so that it inlines into the AVX
/// kernels).
#[inline(always)]
pub(crate) fn lane(f: impl Fn(usize) -> f64) -> Lanes {
    [f(0), f(1), f(2), f(3)]
}

/// One lane group of the moment kernel: `|ρ|` and the weights (1, and 0
/// in the lanes past the samples) of the Gram matrix's update, the
/// residuals `ρ` and calibrated vectors `B'` of [`Moments::features_lanes`]
/// (zeros past the samples), and how many lanes are samples.
pub(crate) struct MomentGroup {
    pub(crate) r: Lanes,
    pub(crate) w: Lanes,
    pub(crate) rho: [Lanes; 3],
    pub(crate) b: [Lanes; 3],
    pub(crate) used: usize,
}

/// What a pass of the moment kernel forms besides the Gram matrix of the
/// features, chunk by chunk: nothing (`()`: the passes of every LM stage
/// but a fit's last), or the sums of the last stage ([`LastChunk`]).
pub(crate) trait MomentSink<const P: usize>: Sized {
    /// What the chunks share.
    type Ctx: Sync;
    /// The sums of a chunk, and of the pass.
    type Out: Send + Default;
    /// The sink of the chunk of samples `start..end`.
    fn chunk(ctx: &Self::Ctx, start: usize, end: usize) -> Self;
    /// Where the chunk is cut for the jackknife's blocks: the block bounds
    /// strictly inside it, ascending.
    fn cuts(&self) -> &[usize];
    /// The lane group of samples from `k` on, with features `phi`.
    fn group(&mut self, ctx: &Self::Ctx, k: usize, phi: &[Lanes; P], g: &MomentGroup);
    /// The chunk's sums, from its Gram sums `gram` and their values before
    /// each of its cuts (`before`).
    fn finish(self, gram: &NormalEquations, before: Vec<NormalEquations>) -> Self::Out;
    /// Appends the sums of the chunk that follows those in `total`.
    fn join(ctx: &Self::Ctx, total: &mut Self::Out, part: Self::Out);
}

impl<const P: usize> MomentSink<P> for () {
    type Ctx = ();
    type Out = ();
    #[inline(always)]
    fn chunk(_: &(), _: usize, _: usize) {}
    #[inline(always)]
    fn cuts(&self) -> &[usize] {
        &[]
    }
    #[inline(always)]
    fn group(&mut self, _: &(), _: usize, _: &[Lanes; P], _: &MomentGroup) {}
    #[inline(always)]
    fn finish(self, _: &NormalEquations, _: Vec<NormalEquations>) {}
    #[inline(always)]
    fn join(_: &(), _: &mut (), _: ()) {}
}
