//! Calibration against a vector reference (DESIGN.md §6): a coil facility
//! or a reference vector magnetometer gives the field vector `B_ref,k` of
//! every sample in the reference's frame. Then the rotation `R` from the
//! sensor's orthogonalised frame (the frame of `B` in paper eq. 2) to the
//! reference frame is observable too, and the fit minimises
//!
//! ```text
//! Σ_k |R B(m_k) - B_ref,k|²,    R = Rz(yaw) Ry(pitch) Rx(roll)
//! ```
//!
//! over the calibration (any [`ModelSpec`], with the covariate terms of
//! [`crate::model::covariate`]) and the three alignment angles
//! ([`crate::model::alignment`]).
//!
//! **Start.** In the linear case `R T diag(k)` is a general 3×3 matrix `M`,
//! so the start is the affine least-squares fit `B_ref ≈ M (m - e)`
//! (readings and reference centred on their means, then
//! `e = mean(m) - M⁻¹ mean(B_ref)`); `S = MᵀM` gives `T diag(k)` through
//! the decomposition of section 2 ([`crate::solve::quadric::decompose`]),
//! and `R` is the rotation nearest to `M (T diag(k))⁻¹` (`U Vᵀ` of its
//! SVD; a reflection, `det < 0`, means the two frames have opposite
//! handedness and is refused). The order-0 model of the structure starts
//! there, higher orders continue from the previous optimum (as the scalar
//! fit), and the covariate terms start at zero from the static optimum.
//!
//! **Residuals and Jacobian.** In the basis of [`crate::model::Basis`]
//! (`f_scale` = RMS of `|B_ref|`) the residual of sample `k` is
//! `r_k = R B'(t_k) - B_ref,k / f_scale`. Since `R` is orthogonal, the
//! normal equations are those of the residual in the sensor frame,
//! `ρ_k = Rᵀ r_k = B' - Rᵀ B_ref,k / f_scale`, with the Jacobian
//! `J̃ = [∂B'/∂p | a_j × B']` ([`crate::model::Prepared::vector`] and the
//! axes `a_j` of `∂R/∂θ_j = R [a_j]×`): three rows per sample.
//!
//! **Figures.** The vector RMS `√(Σ|ΔB_k|²/(N - 1))` (eq. 8 applied to the
//! vector residual), per component, and the scalar RMS, before (raw `m`
//! against `B_ref`) and after ([`VectorRms`]).

use super::fit::{
    check_inflation, covariance_of, drift_columns, plain_covariates, CovariateInput,
    DirectionSpread, DriftFit, FitOptions, FitReport, Stage, COLLAPSE_SAMPLES, WARM_START_ABOVE,
    WARM_START_SAMPLES,
};
use super::problem::{by_param_count, BlockSums, GroupSink};
use super::uncertainty::{self, ScoreBlocks, Scores, SeMethod};
use crate::error::{Error, Result};
use crate::model::alignment::{
    angles_of, cross, derivative_axes, rotate, rotate_back, rotation, Alignment,
};
use crate::model::covariate::{DriftModel, MAX_COVARIATES};
use crate::model::{norm, Basis, BasisModel, Lanes, ModelSpec, Params, Prepared, MAX_PARAMS};
use crate::numeric::accumulate::{
    chunked, has_avx, subsample, subsample_indices, LaneGroup, LaneNormal, NormalEquations, CHUNK,
    LANES,
};
use crate::solve::lm::{
    levenberg_marquardt, LmOptions, LmReport, Problem, Termination, WARM_DAMPING, WARM_SE_TOL,
};
use crate::solve::quadric::decompose;
use nalgebra::Matrix3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::samples::SampleView;
pub use crate::samples::VectorReference;

/// Vector and scalar RMS figures of a vector-reference fit, reference
/// units, eq. 8 style (`N - 1` in the denominator).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VectorRms {
    /// `√(Σ|m_k - B_ref,k|²/(N - 1))`: the raw readings against the
    /// reference.
    pub rms_vector_before: f64,
    /// `√(Σ|R B(m_k) - B_ref,k|²/(N - 1))` after calibration and alignment.
    pub rms_vector_after: f64,
    /// Per component (x, y, z of the reference frame), before.
    pub rms_components_before: [f64; 3],
    /// Per component, after.
    pub rms_components_after: [f64; 3],
    /// Scalar RMS `|m| - F` before (eq. 8).
    pub rms_scalar_before: f64,
    /// Scalar RMS `|B(m)| - F` after (eq. 8).
    pub rms_scalar_after: f64,
}

/// What a vector-reference fit adds to a [`FitReport`].
#[derive(Debug, Clone, PartialEq)]
pub struct VectorSummary {
    /// The fitted rotation to the reference frame, with standard errors.
    pub alignment: Alignment,
    /// The RMS figures.
    pub rms: VectorRms,
}

/// The result of [`fit_vector`].
#[derive(Debug, Clone)]
pub struct VectorFit {
    /// The calibration: as a scalar fit's report (its `rms_before` and
    /// `rms_after` are the scalar eq. 8 figures against `f`; its stages'
    /// RMS are vector RMS values; `param_names`, `std_errors` and
    /// `covariance` cover the calibration and drift terms, the alignment's
    /// are in `summary`).
    pub report: FitReport,
    /// Alignment and RMS figures.
    pub summary: VectorSummary,
}

/// The vector-reference problem for [`crate::solve::lm`]: parameters are
/// those of `model` ([`DriftModel::param_names`]) followed by roll, pitch
/// and yaw in radians; three residuals per sample (see the module
/// documentation).
#[derive(Debug, Clone, Copy)]
pub struct VectorProblem<'a> {
    /// Model, basis and covariate scaling (no drift terms for a static fit).
    pub model: DriftModel,
    /// Raw readings, input units.
    pub m: &'a [[f64; 3]],
    /// Reference vectors, reference units.
    pub b_ref: &'a [[f64; 3]],
    /// Covariate values per sample, in the model's covariate order.
    pub covariates: [Option<&'a [f64]>; MAX_COVARIATES],
}

/// The point of a [`VectorProblem`] prepared for many samples.
struct At<'p> {
    prep: Prepared,
    p: &'p [f64],
    rot: [[f64; 3]; 3],
    axes: [[f64; 3]; 3],
}

impl VectorProblem<'_> {
    /// Number of calibration (static and drift) parameters; the alignment
    /// angles follow them.
    pub fn n_calibration(&self) -> usize {
        self.model.n_params()
    }

    fn at<'p>(&self, p: &'p [f64]) -> At<'p> {
        let nd = self.n_calibration();
        let th = [p[nd], p[nd + 1], p[nd + 2]];
        At {
            prep: self.model.base.prepare(&p[..self.model.n_static()]),
            p,
            rot: rotation(th),
            axes: derivative_axes(th),
        }
    }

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

    /// The calibrated vector `B'` of sample `k` in basis units (sensor
    /// frame) and the residual `ρ_k = B' - Rᵀ B_ref,k / f_scale`; fills
    /// `jac` (one 3-vector per parameter) with `J̃` when given.
    #[inline]
    fn sample(&self, at: &At<'_>, k: usize, jac: Option<&mut [[f64; 3]]>) -> ([f64; 3], [f64; 3]) {
        let model = &self.model;
        let t = model.base.to_basis(self.m[k]);
        let ns = model.n_static();
        let nd = model.n_params();
        let w = if nd > ns {
            model.scaled(self.values(k))
        } else {
            [0.0; MAX_COVARIATES]
        };
        let shifted;
        let prep = if nd > ns {
            shifted = at
                .prep
                .shifted(&model.shifts(at.p, w), model.drifts_angles());
            &shifted
        } else {
            &at.prep
        };
        let inv_fs = 1.0 / model.base.basis.f_scale;
        let target = rotate_back(&at.rot, self.b_ref[k]);
        let b = match jac {
            None => prep.vector(t, None),
            Some(j) => {
                let b = prep.vector(t, Some(&mut j[..ns]));
                for (i, term) in model.terms().iter().enumerate() {
                    let f = w[term.cov as usize].powi(term.power as i32);
                    j[ns + i] = j[term.target as usize].map(|x| x * f);
                }
                for r in 0..3 {
                    j[nd + r] = cross(at.axes[r], b);
                }
                b
            }
        };
        (b, [0, 1, 2].map(|a| b[a] - target[a] * inv_fs))
    }

    /// Residuals `R B(m_k) - B_ref,k` in reference units and the reference
    /// frame, three per sample, at parameters `p`.
    pub fn residuals(&self, p: &[f64]) -> Vec<[f64; 3]> {
        let at = self.at(p);
        let fs = self.model.base.basis.f_scale;
        (0..self.m.len())
            .map(|k| rotate(&at.rot, self.sample(&at, k, None).1).map(|x| x * fs))
            .collect()
    }

    /// Sums of squares of sample residuals in reference units after the
    /// calibration, at parameters `p`: `R B - B_ref` per component and
    /// `|B| - F`, in that order (the "after" figures of [`VectorRms`]).
    fn figures(&self, p: &[f64], f: &[f64]) -> [f64; 4] {
        let at = self.at(p);
        let fs = self.model.base.basis.f_scale;
        chunked(
            self.m,
            || [0.0; 4],
            |acc, start, chunk| {
                for k in start..start + chunk.len() {
                    let (b, rho) = self.sample(&at, k, None);
                    let r = rotate(&at.rot, rho);
                    for a in 0..3 {
                        acc[a] += (r[a] * fs).powi(2);
                    }
                    acc[3] += (norm(b) * fs - f[k]).powi(2);
                }
            },
            |a, b| (0..4).for_each(|i| a[i] += b[i]),
        )
    }
}

/// The static model's layout for the moment form of the normal equations
/// ([`VectorProblem::moment_normal_equations`]): every column of `J̃` and
/// the residual `ρ` is `Σ_l H[c][l] φ_l` with fixed 3-vectors `H` and the
/// per-sample features `φ = (t_iⁿ d_i for n = 0..o_i, s_i per axis i;
/// Rᵀ B_ref / f_scale)`, `d_i = t_i - u_i`, `s_i = Σ_n q_in t_iⁿ`.
struct Moments {
    /// Scale coefficients per axis (the offset structure's common one on
    /// every axis), offsets `u`, orders.
    q: [[f64; 4]; 3],
    u: [f64; 3],
    orders: [usize; 3],
    /// First feature of each axis.
    base: [usize; 3],
    /// Number of features of the readings (`Σ (o_i + 2)`).
    l: usize,
    /// The angle matrix `T`.
    tm: [[f64; 3]; 3],
    /// `H[c][l]`, columns `0..n` then the residual.
    h: Vec<Vec<[f64; 3]>>,
}

impl Moments {
    fn new(model: &BasisModel, p: &[f64], axes: &[[f64; 3]; 3]) -> Moments {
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
    fn features<const P: usize>(&self, t: [f64; 3], target: [f64; 3]) -> ([f64; P], f64) {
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
    fn features_lanes<const P: usize>(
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
    fn assemble(&self, m: &NormalEquations, ssr: f64, count: usize) -> NormalEquations {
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
    fn score_map(&self) -> Vec<(usize, usize, [f64; 3])> {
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
    fn scores_of(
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
fn lane(f: impl Fn(usize) -> f64) -> Lanes {
    [f(0), f(1), f(2), f(3)]
}

/// One lane group of the moment kernel: `|ρ|` and the weights (1, and 0
/// in the lanes past the samples) of the Gram matrix's update, the
/// residuals `ρ` and calibrated vectors `B'` of [`Moments::features_lanes`]
/// (zeros past the samples), and how many lanes are samples.
struct MomentGroup {
    r: Lanes,
    w: Lanes,
    rho: [Lanes; 3],
    b: [Lanes; 3],
    used: usize,
}

/// What a pass of the moment kernel forms besides the Gram matrix of the
/// features, chunk by chunk: nothing (`()`: the passes of every LM stage
/// but a fit's last), or the sums of the last stage ([`LastChunk`]).
trait MomentSink<const P: usize>: Sized {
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

/// What a fit's last LM stage asks of its passes besides the normal
/// equations ([`LastStage`]).
#[derive(Debug, Clone, Copy)]
struct Want<'a> {
    /// The scalar reference, for the RMS figures ([`VectorRms`]).
    f: &'a [f64],
    /// The HAC sandwich's first pass, blocks `(block, take)` of
    /// [`uncertainty::hac_runs`].
    hac: Option<(usize, usize)>,
    /// With `take < block`: the sums of all samples of every block too,
    /// for a bandwidth too long for the first pass.
    all: bool,
    /// Instead of the HAC sums, only `Σ|ρ_k|²` and `Σ ρ_k·ρ_{k+1}` (over
    /// the neighbours within each chunk), which predict the bandwidth.
    probe: bool,
    /// The jackknife's number of blocks.
    blocks: Option<usize>,
}

/// The context of a last-stage pass at one point (see [`LastChunk`]).
struct LastCtx<'a> {
    f: &'a [f64],
    rot: [[f64; 3]; 3],
    f_scale: f64,
    /// Reading features (the rows of the HAC feature sums).
    l: usize,
    /// Blocks of the HAC first pass, and of the all-sample pass when the
    /// first takes only some samples of each block.
    first: Option<(usize, usize)>,
    all: Option<(usize, usize)>,
    /// See [`Want::probe`].
    probe: bool,
    /// The jackknife's block bounds `b·N/G`, `b = 0..=G` (empty without).
    bounds: Vec<usize>,
}

/// The sums of a last-stage pass (or of one chunk of it).
#[derive(Debug, Default)]
struct LastSums {
    /// Sums of squares of [`VectorProblem::figures`].
    figures: [f64; 4],
    /// The HAC first pass's sums of the features times each component of
    /// `ρ` ([`Moments::scores_of`]).
    first: Option<[ScoreBlocks; 3]>,
    /// Those of every sample of each block, per chunk, when the first pass
    /// takes some.
    all: Vec<[ScoreBlocks; 3]>,
    /// `Σ|ρ_k|²` and `Σ ρ_k·ρ_{k+1}` of [`Want::probe`].
    probe: [f64; 2],
    /// The Gram sums of the jackknife's blocks, by block.
    blocks: Vec<(usize, NormalEquations)>,
}

/// The sink of one chunk of a last-stage pass: the RMS figures' sums per
/// lane, the HAC sums (three [`BlockSums`] each, fed `ρ_a` as the residual
/// and the features as the gradient, so that their rows hold `Σ ρ_a φ_l`)
/// and the jackknife's cuts.
struct LastChunk<'a, const P: usize> {
    figures: [Lanes; 4],
    first: Option<[BlockSums<P>; 3]>,
    all: Option<[BlockSums<P>; 3]>,
    /// [`Want::probe`]'s sums per lane, and `ρ` of the last sample fed.
    probe: Option<([Lanes; 2], [f64; 3])>,
    /// Whether the jackknife's block sums are formed, where the chunk is
    /// cut for them, and the block of its first sample.
    jackknife: bool,
    cuts: Vec<usize>,
    block: usize,
    ctx: std::marker::PhantomData<LastCtx<'a>>,
}

impl<'a, const P: usize> MomentSink<P> for LastChunk<'a, P> {
    type Ctx = LastCtx<'a>;
    type Out = LastSums;

    fn chunk(ctx: &Self::Ctx, start: usize, end: usize) -> Self {
        let sums = |bt: (usize, usize)| [0; 3].map(|_| BlockSums::span(ctx.l, start, end, bt));
        let inside = |b: &usize| *b > start && *b < end;
        LastChunk {
            figures: [[0.0; LANES]; 4],
            first: ctx.first.map(sums),
            all: ctx.all.map(sums),
            probe: ctx.probe.then_some(([[0.0; LANES]; 2], [0.0; 3])),
            jackknife: !ctx.bounds.is_empty(),
            cuts: ctx.bounds.iter().copied().filter(inside).collect(),
            block: ctx
                .bounds
                .partition_point(|&b| b <= start)
                .saturating_sub(1),
            ctx: std::marker::PhantomData,
        }
    }

    #[inline(always)]
    fn cuts(&self) -> &[usize] {
        &self.cuts
    }

    #[inline(always)]
    fn group(&mut self, ctx: &Self::Ctx, k: usize, phi: &[Lanes; P], g: &MomentGroup) {
        // The figures: `R ρ` and `|B'|` per lane (zeros past the samples).
        let (fs, rot, rho, b) = (ctx.f_scale, &ctx.rot, &g.rho, &g.b);
        for (a, sum) in self.figures[..3].iter_mut().enumerate() {
            let r = lane(|l| rot[a][0] * rho[0][l] + rot[a][1] * rho[1][l] + rot[a][2] * rho[2][l]);
            *sum = lane(|l| sum[l] + (r[l] * fs) * (r[l] * fs));
        }
        let mut f = [0.0; LANES];
        f[..g.used].copy_from_slice(&ctx.f[k..k + g.used]);
        let e = lane(|l| {
            (b[0][l] * b[0][l] + b[1][l] * b[1][l] + b[2][l] * b[2][l]).sqrt() * fs - f[l]
        });
        self.figures[3] = lane(|l| self.figures[3][l] + e[l] * e[l]);
        if let Some(([sq, lag], prev)) = &mut self.probe {
            let before = |a: usize| [prev[a], rho[a][0], rho[a][1], rho[a][2]];
            let (b0, b1, b2) = (before(0), before(1), before(2));
            *sq = lane(|l| {
                sq[l] + rho[0][l] * rho[0][l] + rho[1][l] * rho[1][l] + rho[2][l] * rho[2][l]
            });
            *lag = lane(|l| lag[l] + b0[l] * rho[0][l] + b1[l] * rho[1][l] + b2[l] * rho[2][l]);
            *prev = [0, 1, 2].map(|a| rho[a][g.used - 1]);
        }
        for sums in [&mut self.first, &mut self.all].into_iter().flatten() {
            for (a, s) in sums.iter_mut().enumerate() {
                s.add(k, phi, &g.rho[a], &g.w, g.used);
            }
        }
    }

    fn finish(self, gram: &NormalEquations, before: Vec<NormalEquations>) -> LastSums {
        let lanes = |a: &Lanes| a.iter().fold(0.0, |s, v| s + v);
        let finish = |s: [BlockSums<P>; 3]| s.map(GroupSink::finish);
        // Block g's piece of the chunk: the sums up to its end less those
        // up to its start (exact for the first, rounding of the chunk's
        // sums otherwise).
        let mut blocks = Vec::new();
        if self.jackknife {
            let mut prev: Option<&NormalEquations> = None;
            for (i, upto) in before.iter().chain(std::iter::once(gram)).enumerate() {
                let piece = match prev {
                    None => upto.clone(),
                    Some(q) => difference(upto, q),
                };
                blocks.push((self.block + i, piece));
                prev = Some(upto);
            }
        }
        LastSums {
            figures: self.figures.each_ref().map(lanes),
            first: self.first.map(finish),
            all: self.all.map(finish).into_iter().collect(),
            probe: self
                .probe
                .map_or([0.0; 2], |(sums, _)| sums.each_ref().map(lanes)),
            blocks,
        }
    }

    fn join(ctx: &Self::Ctx, total: &mut LastSums, part: LastSums) {
        for (a, b) in total.figures.iter_mut().zip(part.figures) {
            *a += b;
        }
        for (a, b) in total.probe.iter_mut().zip(part.probe) {
            *a += b;
        }
        if let (Some(parts), Some(bt)) = (part.first, ctx.first) {
            let t = total.first.get_or_insert_with(Default::default);
            for (t, p) in t.iter_mut().zip(parts) {
                t.append(p, ctx.l, 1, bt);
            }
        }
        total.all.extend(part.all);
        if ctx.bounds.is_empty() {
            return;
        }
        for (b, piece) in part.blocks {
            match total.blocks.last_mut() {
                Some((last, sums)) if *last == b => sums.merge(piece),
                _ => total.blocks.push((b, piece)),
            }
        }
    }
}

/// What the lane kernel of the HAC pass ([`VectorProblem::score_span`])
/// reads: the features' layout, the score map of the calibration
/// parameters ([`Moments::score_map`]), the rotation, `1/f_scale` and the
/// axes `a_j` of the angles' derivatives.
type ScoreKernel<'a> = (
    &'a Moments,
    &'a [(usize, usize, [f64; 3])],
    &'a [[f64; 3]; 3],
    f64,
    &'a [[f64; 3]; 3],
);

/// Most parameters (calibration and the three angles) of the lane kernel
/// of the HAC pass ([`VectorProblem::score_blocks_moments`]).
const SCORE_SLOTS: usize = MAX_PARAMS + 3;

/// The block sums of the HAC pass over a span of samples, fed the scores
/// and residuals `ρ` of lane groups ([`VectorProblem::score_span`]): the
/// samples of the runs of `bt` within the span are summed into their
/// block's row in sample order (each row written once, when its block
/// ends), with `Σ|ρ_k|²` and `Σ ρ_k·ρ_{k+1}` over the neighbour pairs
/// within runs, as [`ScoreBlocks`] records them.
struct VectorBlocks {
    np: usize,
    bt: (usize, usize),
    out: ScoreBlocks,
    /// The scores summed so far of block `cur`.
    acc: [f64; SCORE_SLOTS],
    cur: usize,
    /// `ρ` of the last sample summed, and the sample after it.
    prev: [f64; 3],
    after: usize,
}

impl VectorBlocks {
    fn new(np: usize, start: usize, end: usize, bt: (usize, usize)) -> VectorBlocks {
        let block = bt.0;
        let base = start / block;
        let rows = if end > start {
            (end - 1) / block + 1 - base
        } else {
            0
        };
        VectorBlocks {
            np,
            bt,
            out: ScoreBlocks {
                sums: vec![0.0; rows * np],
                start,
                end,
                base,
                ..ScoreBlocks::default()
            },
            acc: [0.0; SCORE_SLOTS],
            cur: base,
            prev: [0.0; 3],
            after: usize::MAX,
        }
    }

    /// Writes block `cur`'s sums to its row.
    #[inline(always)]
    fn flush(&mut self) {
        let np = self.np;
        let i = self.cur - self.out.base;
        let row = &mut self.out.sums[i * np..(i + 1) * np];
        row.copy_from_slice(&self.acc[..np]);
        self.acc = [0.0; SCORE_SLOTS];
    }

    /// The lane group of samples from `k` on (`used` of them): scores
    /// `sc[c][l]` and residuals `rho[a][l]`; the lanes before the span's
    /// start or outside the runs are skipped.
    #[inline(always)]
    fn add(&mut self, k: usize, sc: &[Lanes; SCORE_SLOTS], rho: &[Lanes; 3], used: usize) {
        let (block, take) = self.bt;
        for l in 0..used {
            let kk = k + l;
            if kk < self.out.start || kk >= self.out.end || (take < block && kk % block >= take) {
                continue;
            }
            let b = kk / block;
            if b != self.cur {
                self.flush();
                self.cur = b;
            }
            for (a, s) in self.acc[..self.np].iter_mut().zip(sc) {
                *a += s[l];
            }
            let u = [rho[0][l], rho[1][l], rho[2][l]];
            self.out.sq += u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
            if kk == self.after && crate::calibrate::problem::pairs_back(kk, self.bt) {
                let p = self.prev;
                self.out.lag += p[0] * u[0] + p[1] * u[1] + p[2] * u[2];
            }
            if kk == self.out.start {
                self.out.first = u;
            }
            self.prev = u;
            self.after = kk + 1;
        }
    }

    fn finish(mut self) -> ScoreBlocks {
        if self.after != usize::MAX {
            self.flush();
        }
        if self.after == self.out.end {
            self.out.last = self.prev;
        }
        self.out
    }
}

/// `a - b`, entry by entry.
fn difference(a: &NormalEquations, b: &NormalEquations) -> NormalEquations {
    let minus = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(x, y)| x - y).collect();
    NormalEquations {
        n: a.n,
        jtj: minus(&a.jtj, &b.jtj),
        jtr: minus(&a.jtr, &b.jtr),
        ssr: a.ssr - b.ssr,
        count: a.count - b.count,
    }
}

/// The sums `acc` of a chunk's lane groups before the cut `lanes` samples
/// into the groups `a` and `b` (the step that the cut falls in), as
/// [`NormalEquations`]: `acc`'s, and those of the step's samples before the
/// cut.
fn before_cut<const P: usize>(
    acc: &LaneNormal<P>,
    groups: [Option<(&[Lanes; P], &MomentGroup)>; 2],
    lanes: usize,
) -> NormalEquations {
    let mut ne = acc.reduce(P);
    let mut part = LaneNormal::<P>::default();
    for (i, (phi, g)) in groups.into_iter().flatten().enumerate() {
        let used = lanes.saturating_sub(i * LANES).min(g.used);
        if used == 0 {
            continue;
        }
        let (mut phi, mut r, mut w) = (*phi, g.r, g.w);
        for f in phi.iter_mut() {
            f[used..].fill(0.0);
        }
        r[used..].fill(0.0);
        w[used..].fill(0.0);
        part.add(&phi, &r, &w, used);
    }
    ne.merge(part.reduce(P));
    ne
}

impl VectorProblem<'_> {
    /// The normal equations of a static model from the Gram matrix of the
    /// per-sample features ([`Moments`]): one pass of `(L + 3)²/2`
    /// multiply-adds per sample (`L ≤ 15`) in the vectorised kernel of
    /// [`VectorProblem::moment_gram`], instead of three rank-1 updates of `P + 3` each;
    /// `Σ|ρ|²` is summed directly, not from the moments (which would cancel
    /// near the optimum).
    fn moment_normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.moment_pass(p, None).0
    }

    /// [`VectorProblem::moment_normal_equations`] and, with `want`, the
    /// sums of a last stage's pass in the same pass ([`LastSums`]).
    fn moment_pass(&self, p: &[f64], want: Option<&Want<'_>>) -> (NormalEquations, LastSums) {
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
    fn moment_gram<const P: usize, S: MomentSink<P>>(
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
    fn moment_lanes<const P: usize>(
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
    fn moment_chunk<const P: usize, const AVX: bool, S: MomentSink<P>>(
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
    unsafe fn moment_chunk_avx<const P: usize, S: MomentSink<P>>(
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
    fn score_blocks_moments(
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
        Some(by_param_count!(@ moments.l + 3, K => {
            if has_avx() {
                // SAFETY: the CPU has AVX (`has_avx`).
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    return Some(self.score_span_avx::<K>(kernel, start, end, bt));
                }
            }
            self.score_span::<K>(kernel, start, end, bt)
        }; 9 10 11 12 13 14 15 16 17))
    }

    /// [`VectorProblem::score_blocks_moments`] with `P` feature slots.
    #[inline(always)]
    fn score_span<const P: usize>(
        &self,
        (moments, map, rot, inv_fs, axes): ScoreKernel<'_>,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        let np = self.n_params();
        let nd = np - 3;
        let mut acc = VectorBlocks::new(np, start, end, bt);
        let mut phi = [[0.0; LANES]; P];
        let chunk = &self.m[..end];
        let mut at = 0;
        for (s, e) in crate::calibrate::problem::runs(start, end, bt) {
            at = at.max(s - s % LANES);
            while at < e {
                let g = self.moment_lanes(moments, rot, inv_fs, (0, chunk, at), &mut phi);
                let mut sc = [[0.0; LANES]; SCORE_SLOTS];
                for &(c, j, h) in map {
                    let (rho, f) = (&g.rho, &phi[j]);
                    let s = &mut sc[c];
                    *s = lane(|l| {
                        s[l] + (h[0] * rho[0][l] + h[1] * rho[1][l] + h[2] * rho[2][l]) * f[l]
                    });
                }
                let (b, rho) = (&g.b, &g.rho);
                let x = |a: usize, c: usize| lane(|l| b[a][l] * rho[c][l] - b[c][l] * rho[a][l]);
                let bxr = [x(1, 2), x(2, 0), x(0, 1)];
                for (r, ax) in axes.iter().enumerate() {
                    sc[nd + r] =
                        lane(|l| ax[0] * bxr[0][l] + ax[1] * bxr[1][l] + ax[2] * bxr[2][l]);
                }
                acc.add(at, &sc, &g.rho, g.used);
                at += LANES;
            }
        }
        acc.finish()
    }

    /// [`VectorProblem::score_span`] compiled for AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn score_span_avx<const P: usize>(
        &self,
        kernel: ScoreKernel<'_>,
        start: usize,
        end: usize,
        bt: (usize, usize),
    ) -> ScoreBlocks {
        self.score_span::<P>(kernel, start, end, bt)
    }

    /// The normal equations from the explicit per-sample Jacobian (three
    /// rank-1 updates per sample): the path of models with drift terms,
    /// and the reference the moment form is tested against.
    fn explicit_normal_equations(&self, p: &[f64]) -> NormalEquations {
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
            .unwrap_or_else(|| uncertainty::score_blocks_by_rows(self, p, start, end, bt))
    }
}

/// A static [`VectorProblem`] for LM whose normal-equations passes also
/// form the sums `want` asks for ([`VectorProblem::moment_pass`]), the
/// same normal equations bit for bit. It keeps those of the pass with the
/// lowest cost, which is LM's current point (LM accepts only steps that
/// lower the cost), so that after the fit they are the sums at the
/// optimum without a pass of their own.
///
/// The HAC sums are formed from the stage's second pass on: LM's first
/// pass is at the stage's start, which is its optimum only when it takes
/// no step (then the sandwich makes its own pass). The first pass sums
/// only the residuals' lag-1 products instead ([`Want::probe`]). Those of
/// all samples of each block (needed when the first pass finds a
/// bandwidth longer than its runs, [`uncertainty::hac_runs`]) are formed
/// in a pass when the pass before found that bandwidth (close to the
/// optimum the prediction holds; otherwise the sandwich makes that pass
/// itself).
struct LastStage<'a, 'w> {
    problem: VectorProblem<'a>,
    want: Want<'w>,
    /// Passes so far, and whether the next one forms the all-sample HAC
    /// sums.
    passes: std::sync::atomic::AtomicUsize,
    all: std::sync::atomic::AtomicBool,
    /// Cost, point and sums of the cheapest pass so far.
    kept: std::sync::Mutex<Option<(f64, Vec<f64>, LastSums)>>,
}

impl LastStage<'_, '_> {
    /// The sums kept, if they are those at `p`, with what they need to be
    /// read at `p` ([`Fused`]).
    fn into_fused_at(self, p: &[f64]) -> Option<Fused> {
        let kept = self.kept.into_inner().unwrap_or_else(|e| e.into_inner());
        let (_, at, sums) = kept.filter(|(_, at, _)| at == p)?;
        Some(Fused::new(&self.problem, &self.want, at, sums))
    }
}

impl Fused {
    /// The sums `sums` of a pass of `problem` at `at` that `want` asked
    /// for, ready to be read ([`WithFused`]).
    fn new(problem: &VectorProblem<'_>, want: &Want<'_>, at: Vec<f64>, sums: LastSums) -> Fused {
        let nd = problem.n_calibration();
        let moments = Moments::new(
            &problem.model.base,
            &at,
            &derivative_axes([at[nd], at[nd + 1], at[nd + 2]]),
        );
        let count = |ne: &NormalEquations| 3 * ne.count;
        let blocks = sums
            .blocks
            .into_iter()
            .map(|(_, mut m)| {
                let (ssr, count) = (m.ssr, count(&m));
                m.symmetrize();
                moments.assemble(&m, ssr, count)
            })
            .collect();
        let map = moments.score_map();
        let n = at.len();
        Fused {
            figures: sums.figures,
            first: sums.first.map(|s| moments.scores_of(&map, s, n)),
            all: std::sync::Mutex::new(sums.all.into_iter().map(Some).collect()),
            all_bt: want.hac.map(|(b, _)| (b, b)),
            blocks,
            jackknife: want.blocks,
            moments,
            map,
            p: at,
        }
    }
}

impl Problem for LastStage<'_, '_> {
    fn n_params(&self) -> usize {
        self.problem.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        use std::sync::atomic::Ordering::Relaxed;
        let want = match self.passes.fetch_add(1, Relaxed) {
            0 => Want {
                hac: None,
                probe: self.want.hac.is_some(),
                ..self.want
            },
            _ => Want {
                all: self.all.load(Relaxed),
                ..self.want
            },
        };
        let (ne, sums) = self.problem.moment_pass(p, Some(&want));
        if let Some((_, take)) = self.want.hac {
            let [sq, lag] = match &sums.first {
                Some(first) => first
                    .iter()
                    .fold([0.0; 2], |[s, l], c| [s + c.sq, l + c.lag]),
                None => sums.probe,
            };
            let rho = if sq > 0.0 { lag / sq } else { 0.0 };
            let all = uncertainty::andrews_bandwidth(rho, self.problem.m.len()) > take;
            self.all.store(all, Relaxed);
        }
        let mut kept = self.kept.lock().unwrap_or_else(|e| e.into_inner());
        if kept.as_ref().is_none_or(|k| ne.ssr < k.0) {
            *kept = Some((ne.ssr, p.to_vec(), sums));
        }
        ne
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.problem.cost(p)
    }
}

/// The sums a fit's last pass formed at its optimum `p` ([`LastStage`]).
struct Fused {
    p: Vec<f64>,
    /// Sums of squares of [`VectorProblem::figures`].
    figures: [f64; 4],
    /// The HAC sandwich's first pass ([`uncertainty::hac_runs`]).
    first: Option<ScoreBlocks>,
    /// The sums of every sample of each block, per chunk, in feature form
    /// (read once each by [`Scores::score_blocks`]), and their blocks.
    all: std::sync::Mutex<Vec<Option<[ScoreBlocks; 3]>>>,
    all_bt: Option<(usize, usize)>,
    /// The normal equations of the jackknife's blocks, and their number.
    blocks: Vec<NormalEquations>,
    jackknife: Option<usize>,
    /// The features' layout at `p` and its score map.
    moments: Moments,
    map: Vec<(usize, usize, [f64; 3])>,
}

/// A [`VectorProblem`] whose block normal equations and HAC block sums at
/// `fused.p` come from the sums of the fit's last pass ([`Fused`]), for
/// [`uncertainty::dependent`]: the jackknife and the sandwich's
/// all-sample pass then evaluate no sample of their own.
struct WithFused<'p, 'a> {
    problem: &'p VectorProblem<'a>,
    fused: Fused,
}

impl Problem for WithFused<'_, '_> {
    fn n_params(&self) -> usize {
        self.problem.n_params()
    }
    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.problem.normal_equations(p)
    }
    fn cost(&self, p: &[f64]) -> f64 {
        self.problem.cost(p)
    }
}

impl Scores for WithFused<'_, '_> {
    fn samples(&self) -> usize {
        self.problem.samples()
    }

    fn rows(
        &self,
        p: &[f64],
        ranges: &[(usize, usize)],
        scores: Option<&mut Vec<f64>>,
        resid: &mut Vec<f64>,
    ) {
        self.problem.rows(p, ranges, scores, resid)
    }

    fn block_normal_equations(&self, p: &[f64], start: usize, end: usize) -> NormalEquations {
        let n = self.samples();
        let fused = &self.fused;
        let kept = fused
            .jackknife
            .filter(|&g| p == fused.p && fused.blocks.len() == g);
        if let Some(g) = kept {
            if let Some(b) = (0..g).find(|&b| (b * n / g, (b + 1) * n / g) == (start, end)) {
                return fused.blocks[b].clone();
            }
        }
        self.problem.block_normal_equations(p, start, end)
    }

    fn components(&self) -> usize {
        3
    }

    fn score_blocks(&self, p: &[f64], start: usize, end: usize, bt: (usize, usize)) -> ScoreBlocks {
        let fused = &self.fused;
        let chunk = start / CHUNK;
        if p == fused.p && Some(bt) == fused.all_bt && start % CHUNK == 0 {
            let parts = fused
                .all
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get_mut(chunk)
                .and_then(Option::take);
            if let Some(parts) = parts.filter(|s| (s[0].start, s[0].end) == (start, end)) {
                return fused.moments.scores_of(&fused.map, parts, p.len());
            }
        }
        self.problem.score_blocks(p, start, end, bt)
    }
}

/// The affine least-squares fit `B_ref ≈ M (m - e)`: `M` (row-major) and
/// `e`, from the readings and the reference centred on their means.
pub fn affine_fit(m: &[[f64; 3]], b_ref: &[[f64; 3]]) -> Result<([[f64; 3]; 3], [f64; 3])> {
    let n = m.len() as f64;
    let sums = chunked(
        m,
        || [0.0; 6],
        |acc, start, chunk| {
            for (j, x) in chunk.iter().enumerate() {
                let b = b_ref[start + j];
                for a in 0..3 {
                    acc[a] += x[a];
                    acc[3 + a] += b[a];
                }
            }
        },
        |a, b| (0..6).for_each(|i| a[i] += b[i]),
    );
    let mm = [sums[0] / n, sums[1] / n, sums[2] / n];
    let mb = [sums[3] / n, sums[4] / n, sums[5] / n];
    // Σ x xᵀ and Σ x bᵀ of the centred values.
    let moments = chunked(
        m,
        || [0.0; 18],
        |acc, start, chunk| {
            for (j, x) in chunk.iter().enumerate() {
                let b = b_ref[start + j];
                let xc = [x[0] - mm[0], x[1] - mm[1], x[2] - mm[2]];
                let bc = [b[0] - mb[0], b[1] - mb[1], b[2] - mb[2]];
                for i in 0..3 {
                    for l in 0..3 {
                        acc[3 * i + l] += xc[i] * xc[l];
                        acc[9 + 3 * i + l] += xc[i] * bc[l];
                    }
                }
            }
        },
        |a, b| (0..18).for_each(|i| a[i] += b[i]),
    );
    let xx = Matrix3::from_fn(|i, l| moments[3 * i + l]);
    let xb = Matrix3::from_fn(|i, l| moments[9 + 3 * i + l]);
    let singular = || {
        Error::InvalidData(
            "the readings do not span three dimensions: an affine map to the reference vectors is not determined (the field was stepped along too few directions)".into(),
        )
    };
    // xx Mᵀ = xb.
    let mt = xx.cholesky().ok_or_else(singular)?.solve(&xb);
    let mat = mt.transpose();
    let inv = mat.try_inverse().ok_or_else(singular)?;
    let off = inv * nalgebra::Vector3::new(mb[0], mb[1], mb[2]);
    let e = [mm[0] - off[0], mm[1] - off[1], mm[2] - off[2]];
    Ok(([0, 1, 2].map(|i| [0, 1, 2].map(|l| mat[(i, l)])), e))
}

/// The start of [`fit_vector`] for `spec`'s order-0 model: the linear
/// parameters of the affine fit (see the module documentation) projected
/// on the structure, and the rotation nearest to `M (T diag(k))⁻¹`.
pub fn vector_start(
    m: &[[f64; 3]],
    b_ref: &[[f64; 3]],
    spec: ModelSpec,
) -> Result<(Params, [f64; 3])> {
    let (mat, e) = affine_fit(m, b_ref)?;
    let mm = Matrix3::from_fn(|i, l| mat[i][l]);
    if mm.determinant() <= 0.0 {
        return Err(Error::InvalidData(format!(
            "the affine map from the readings to the reference vectors has determinant {:.3e} <= 0: the sensor's and the reference's axes form frames of opposite handedness (an axis flipped or two swapped); check the order and signs of the columns",
            mm.determinant()
        )));
    }
    let s = mm.transpose() * mm;
    let (k, [a, b, g]) = decompose([0, 1, 2].map(|i| [0, 1, 2].map(|l| s[(i, l)])))?;
    let linear = Params {
        k: k.map(|ki| vec![ki]),
        alpha_deg: a.to_degrees(),
        beta_deg: b.to_degrees(),
        gamma_deg: g.to_degrees(),
        offset: e,
    };
    // Project on the structure (angles dropped, a common scale for `offset`).
    let unit = Basis {
        center: [0.0; 3],
        radius: 1.0,
        f_scale: 1.0,
    };
    let order0 = BasisModel {
        spec: spec.capped(0),
        basis: unit,
    };
    let start = order0.to_params(&order0.from_params(&linear));
    // T diag(k) of the projected parameters: its columns are the images of
    // unit steps of (m - e) on each axis.
    let ap = start.applier();
    let cols = [0, 1, 2].map(|i| {
        let mut x = start.offset;
        x[i] += 1.0;
        ap.apply(x)
    });
    let a_mat = Matrix3::from_fn(|r, c| cols[c][r]);
    let a_inv = a_mat
        .try_inverse()
        .ok_or_else(|| Error::Numerical("the start's scale factors are singular".into()))?;
    let svd = (mm * a_inv).svd(true, true);
    let (u, vt) = (svd.u.expect("u asked"), svd.v_t.expect("v asked"));
    let rot = u * vt;
    let r = [0, 1, 2].map(|i| [0, 1, 2].map(|l| rot[(i, l)]));
    Ok((start, angles_of(&r)))
}

/// `method` as [`uncertainty::dependent`] resolves it for `n` samples and
/// `np` parameters (`Auto`: the jackknife for a time series, HAC when it
/// is too short for [`uncertainty::MIN_AUTO_BLOCKS`] blocks, iid
/// otherwise): which sums a fit's last pass forms.
fn resolved(method: SeMethod, time_series: bool, n: usize, np: usize) -> SeMethod {
    let few_blocks = uncertainty::jackknife_blocks(n, np) < uncertainty::MIN_AUTO_BLOCKS;
    match method {
        SeMethod::Auto if time_series && few_blocks => SeMethod::Hac,
        SeMethod::Auto if time_series => SeMethod::Jackknife,
        SeMethod::Auto => SeMethod::Iid,
        method => method,
    }
}

/// Checks the inputs of a vector fit, and sums the squares of the raw
/// readings' differences from the reference (the "before" figures of
/// [`VectorRms`]: `m - B_ref` per component and `|m| - F`) in the same
/// pass.
fn check(m: &[[f64; 3]], f: &[f64], b_ref: &[[f64; 3]], n_params: usize) -> Result<[f64; 4]> {
    if b_ref.len() != m.len() || f.len() != m.len() {
        return Err(Error::InvalidData(format!(
            "{} readings, {} reference vectors and {} reference magnitudes: one of each per sample",
            m.len(),
            b_ref.len(),
            f.len()
        )));
    }
    // The last sum is NaN when a reading or reference value is not
    // finite (`x · 0`): then the sample is looked for.
    let sums = chunked(
        m,
        || [0.0; 5],
        |acc, start, chunk| {
            for (x, (b, fk)) in chunk.iter().zip(b_ref[start..].iter().zip(&f[start..])) {
                for a in 0..3 {
                    acc[a] += (x[a] - b[a]).powi(2);
                    acc[4] += x[a] * 0.0 + b[a] * 0.0;
                }
                acc[3] += (norm(*x) - fk).powi(2);
            }
        },
        |a, b| (0..5).for_each(|i| a[i] += b[i]),
    );
    let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
    if !sums[4].is_finite() {
        if let Some(k) = b_ref.iter().position(|b| !finite(b)) {
            return Err(Error::InvalidData(format!(
                "reference vector {} (sample {}) is not finite: {:?}",
                k + 1,
                k + 1,
                b_ref[k]
            )));
        }
        if let Some(k) = m.iter().position(|x| !finite(x)) {
            return Err(Error::InvalidData(format!(
                "reading {} (sample {}) is not finite: {:?}",
                k + 1,
                k + 1,
                m[k]
            )));
        }
    }
    // Three residuals per sample, but the affine start needs 4 samples and
    // at least as many residuals as parameters plus one for the figures.
    if m.len() < 4 || 3 * m.len() <= n_params {
        return Err(Error::InvalidData(format!(
            "{} samples cannot determine the {n_params} parameters of a vector-reference fit (3 residuals per sample, at least 4 samples)",
            m.len()
        )));
    }
    Ok([sums[0], sums[1], sums[2], sums[3]])
}

/// One LM stage of `problem` from `p0`, and its [`Stage`] entry (vector
/// RMS); with `want` (a static model's last stage), its passes also form
/// those sums, returned when they are those at the stage's optimum
/// ([`LastStage`]).
fn stage(
    problem: &VectorProblem<'_>,
    p0: &[f64],
    lm: &LmOptions,
    name: String,
    want: Option<Want<'_>>,
) -> (LmReport, Stage, Option<Fused>) {
    let static_model = problem.model.n_params() == problem.model.n_static();
    let (report, fused) = match want.filter(|_| static_model) {
        Some(want) => {
            let last = LastStage {
                problem: *problem,
                want,
                passes: 0.into(),
                all: false.into(),
                kept: std::sync::Mutex::new(None),
            };
            let report = levenberg_marquardt(&last, p0, lm);
            let fused = last.into_fused_at(&report.params);
            (report, fused)
        }
        None => (levenberg_marquardt(problem, p0, lm), None),
    };
    let dof = (problem.m.len().max(2) - 1) as f64;
    let stage = Stage {
        model: name,
        samples: problem.m.len(),
        rms: problem.model.base.basis.f_scale * (report.cost / dof).sqrt(),
        iterations: report.iterations,
        termination: Some(report.termination),
    };
    (report, stage, fused)
}

/// The outcome of [`continuation`].
struct Continued {
    basis: Basis,
    /// The requested model.
    model: BasisModel,
    /// Its parameters at the optimum: calibration, then the angles.
    p: Vec<f64>,
    last: LmReport,
    stages: Vec<Stage>,
    /// The affine start's offsets (the centre of the raw directions).
    center: [f64; 3],
    /// The order-0 model's optimum (parameters, then the angles).
    order0: (BasisModel, Vec<f64>),
    /// The sums `want` asked of the last stage, at `p`.
    fused: Option<Fused>,
}

/// The static fit: the affine start, then the continuation of orders on
/// `(m, b_ref)`; with `want`, the last stage's passes form those sums
/// ([`stage`]).
fn continuation(
    m: &[[f64; 3]],
    b_ref: &[[f64; 3]],
    spec: ModelSpec,
    lm: &LmOptions,
    want: Option<Want<'_>>,
) -> Result<Continued> {
    let (start, angles) = vector_start(m, b_ref, spec)?;
    let basis = {
        let n = m.len() as f64;
        let e = start.offset;
        let r2: f64 = m
            .iter()
            .map(|x| (0..3).map(|i| (x[i] - e[i]).powi(2)).sum::<f64>())
            .sum();
        let b2: f64 = b_ref
            .iter()
            .map(|b| b.iter().map(|v| v * v).sum::<f64>())
            .sum();
        Basis {
            center: e,
            radius: (r2 / n).sqrt(),
            f_scale: (b2 / n).sqrt(),
        }
    };
    let none = [None; MAX_COVARIATES];
    let problem_of = |model: BasisModel| -> Result<VectorProblem<'_>> {
        Ok(VectorProblem {
            model: DriftModel::new(model, &[])?,
            m,
            b_ref,
            covariates: none,
        })
    };
    let mut current = BasisModel {
        spec: spec.capped(0),
        basis,
    };
    let mut p = current.from_params(&start);
    p.extend(angles);
    let dof = (m.len() - 1) as f64;
    let start_cost = problem_of(current)?.cost(&p);
    let mut stages = vec![Stage {
        model: "vector-affine".into(),
        samples: m.len(),
        rms: basis.f_scale * (start_cost / dof).sqrt(),
        iterations: 0,
        termination: None,
    }];
    let max_order = spec.orders.iter().copied().max().unwrap_or(0);
    let mut last = None;
    let mut order0 = None;
    let mut fused = None;
    for order in 0..=max_order {
        let stage_spec = spec.capped(order);
        if order > 0 && stage_spec == current.spec {
            continue;
        }
        let next = BasisModel {
            spec: stage_spec,
            basis,
        };
        p = promote(current, next, &p, 0);
        current = next;
        let problem = problem_of(current)?;
        // The requested model's stage (order max_order) is the last.
        let want = want.filter(|_| order == max_order);
        let (report, st, sums) = stage(&problem, &p, lm, format!("vector:{stage_spec}"), want);
        p = report.params.clone();
        stages.push(st);
        last = Some(report);
        fused = sums;
        order0.get_or_insert_with(|| (current, p.clone()));
    }
    Ok(Continued {
        basis,
        model: current,
        p,
        last: last.expect("at least one stage"),
        stages,
        center: start.offset,
        order0: order0.expect("at least one stage"),
        fused,
    })
}

/// Parameters `p` of `from` (static, then `n_drift` drift terms, then the
/// angles) as parameters of `to`, a model of the same structure and basis
/// with orders at least as high: the new coefficients at zero, the drift
/// terms and angles kept.
fn promote(from: BasisModel, to: BasisModel, p: &[f64], n_drift: usize) -> Vec<f64> {
    let ns = from.spec.n_params();
    let mut out = to.from_params(&from.to_params(&p[..ns]));
    out.extend_from_slice(&p[ns..ns + n_drift + 3]);
    out
}

/// Fits a calibration and its alignment to the vector reference `b_ref`
/// (see the module documentation); `f` is the scalar reference the scalar
/// RMS figures are measured against (e.g. `|B_ref|`), `frame` names the
/// reference columns. With `covariates`, their drift terms are added as a
/// last stage on all samples, with the checks of
/// [`crate::fit()`] (refused unless `force`).
///
/// Above [`WARM_START_ABOVE`] samples (and `options.warm_start`) the start
/// and the continuation run on a [`subsample`] of about
/// [`WARM_START_SAMPLES`], and one LM stage of the requested model refines
/// the result on all samples, as in the scalar fit.
///
/// Its standard errors are the independent-residual (iid) ones, as
/// [`crate::calibrate::fit::fit`]'s; [`crate::calibrate::select::calibrate`]
/// reports those of its [`SeMethod`] ([`crate::calibrate::uncertainty`]).
pub fn fit_vector(
    samples: SampleView<'_>,
    covariates: &[CovariateInput<'_>],
    options: &FitOptions,
) -> Result<VectorFit> {
    fit_vector_se(samples, covariates, options, None)
}

/// [`fit_vector`] with the standard errors of `se = (method, time_series)`
/// (`Auto` resolved with `time_series`, as
/// [`crate::calibrate::uncertainty`] does for a scalar fit): the
/// covariance of all parameters, alignment angles included, is that
/// method's, from the per-sample scores `J̃_kᵀ ρ_k` (the 3 × P Jacobian of
/// sample `k` times its 3 residuals) for the HAC sandwich, with the last
/// LM stage's `J̃ᵀJ̃` as its bread, or from the delete-one-block jackknife
/// of the vector problem (each block's one-step refit from the full fit,
/// the three residuals of a sample staying together); the report's
/// [`FitReport::se`] records it with the iid figures of the calibration
/// parameters, [`Alignment::iid_std_errors_deg`] those of the angles.
pub(crate) fn fit_vector_se(
    samples: SampleView<'_>,
    covariates: &[CovariateInput<'_>],
    options: &FitOptions,
    se: Option<(SeMethod, bool)>,
) -> Result<VectorFit> {
    let (m, f, force) = (samples.m, samples.f, options.force);
    let reference = samples.reference.ok_or_else(|| {
        Error::option(
            "reference",
            "a vector fit needs the samples' vector reference",
        )
    })?;
    let (b_ref, frame) = (&reference.values[..], &reference.columns);
    let spec = options.model;
    spec.validate()?;
    options.lm.validate()?;
    let before = check(m, f, b_ref, spec.n_params() + 3)?;
    let none = [None; MAX_COVARIATES];
    // A static fit's last stage forms the sums of the RMS figures and of
    // the standard errors asked for in its own passes.
    let np = spec.n_params() + 3;
    let method = se.map(|(method, time_series)| resolved(method, time_series, m.len(), np));
    let want = covariates.is_empty().then(|| Want {
        f,
        all: false,
        probe: false,
        // The HAC sums only on a long log (blocks of more samples than
        // the first pass takes): with blocks of 1–2 samples their feature
        // form (3 L values a block, mapped to the scores at the end) costs
        // more than the sandwich's own pass.
        hac: (method == Some(SeMethod::Hac))
            .then(|| uncertainty::hac_runs(m.len()))
            .filter(|(block, take)| take < block),
        blocks: (method == Some(SeMethod::Jackknife))
            .then(|| uncertainty::jackknife_blocks(m.len(), np)),
    });
    let (basis, model, mut p, mut last, mut stages, center, order0, fused) =
        if options.warm_start && m.len() > WARM_START_ABOVE {
            let idx: Vec<usize> = subsample_indices(m.len(), WARM_START_SAMPLES).collect();
            let sm: Vec<[f64; 3]> = idx.iter().map(|&i| m[i]).collect();
            let sb: Vec<[f64; 3]> = idx.iter().map(|&i| b_ref[i]).collect();
            let Continued {
                basis,
                model,
                p,
                stages,
                center,
                order0,
                ..
            } = continuation(&sm, &sb, spec, &options.lm, None)?;
            let lm = LmOptions {
                initial_damping: options.lm.initial_damping.min(WARM_DAMPING),
                trial_normal_equations: true,
                se_tol: options.lm.se_tol.max(WARM_SE_TOL),
                ..options.lm
            };
            let problem = VectorProblem {
                model: DriftModel::new(model, &[])?,
                m,
                b_ref,
                covariates: none,
            };
            let (last, st, fused) = stage(&problem, &p, &lm, format!("vector:{spec}"), want);
            let mut stages = stages;
            stages.push(st);
            let p = last.params.clone();
            (basis, model, p, last, stages, center, order0, fused)
        } else {
            let c = continuation(m, b_ref, spec, &options.lm, want)?;
            let fused = c.fused;
            (
                c.basis, c.model, c.p, c.last, c.stages, c.center, c.order0, fused,
            )
        };
    let static_rms = stages.last().expect("stages").rms;
    let mut drift = DriftModel::new(model, &[])?;
    let mut columns = none;
    if !covariates.is_empty() {
        let (bases, cols) = drift_columns(m.len(), covariates, force)?;
        columns = cols;
        drift = DriftModel::new(model, &bases)?;
        // A continuation of its own: the drift terms start at zero on the
        // order-0 optimum, and the orders rise with them (a static optimum
        // of a high order, distorted by the drift, is a poor start).
        let (base0, p_order0) = order0;
        let terms = drift.n_params() - drift.n_static();
        let mut current = base0;
        let mut q = p_order0[..base0.spec.n_params()].to_vec();
        q.resize(base0.spec.n_params() + terms, 0.0);
        q.extend_from_slice(&p_order0[base0.spec.n_params()..]);
        let suffix = covariates
            .iter()
            .map(|c| format!("{}{}", c.spec.kind.symbol(), c.spec.order))
            .collect::<Vec<_>>()
            .join("+");
        let max_order = spec.orders.iter().copied().max().unwrap_or(0);
        for order in 0..=max_order {
            let stage_spec = spec.capped(order);
            if order > 0 && stage_spec == current.spec {
                continue;
            }
            let next = BasisModel {
                spec: stage_spec,
                basis,
            };
            q = promote(current, next, &q, terms);
            current = next;
            let problem = VectorProblem {
                model: DriftModel::new(current, &bases)?,
                m,
                b_ref,
                covariates: columns,
            };
            let (report, st, _) = stage(
                &problem,
                &q,
                &options.lm,
                format!("vector:{stage_spec}+{suffix}"),
                None,
            );
            stages.push(st);
            q = report.params.clone();
            last = report;
        }
        p = q;
    }
    let problem = VectorProblem {
        model: drift,
        m,
        b_ref,
        covariates: columns,
    };
    let nd = drift.n_params();
    let n = nd + 3;
    // Covariance of all parameters: the calibration block in plain units,
    // the angles in degrees; 3N residuals.
    let gd = drift.paper_jacobian(&p[..nd]);
    let mut g = vec![0.0; n * n];
    for i in 0..nd {
        g[i * n..i * n + nd].copy_from_slice(&gd[i * nd..(i + 1) * nd]);
    }
    for a in nd..n {
        g[a * n + a] = 180.0 / std::f64::consts::PI;
    }
    let cov = covariance_of(&g, &last, 3 * m.len());
    // The sums of the last pass, when it was at `p` (a static fit's).
    let mut fused = fused.filter(|fused| fused.p == p);
    let figures = fused.as_ref().map(|fused| fused.figures);
    let first = fused.as_mut().and_then(|fused| fused.first.take());
    let with_fused = fused.map(|fused| WithFused {
        problem: &problem,
        fused,
    });
    let scores: &dyn Scores = match &with_fused {
        Some(view) => view,
        None => &problem,
    };
    // The reported covariance: `se`'s method, the iid one beside it.
    let mut se_summary = None;
    let mut iid_angle_se = None;
    let cov = match (cov, se) {
        (Some((iid_se, iid_flat, vif)), Some((method, time_series))) => {
            let (reported, mut summary) = uncertainty::dependent(
                scores,
                &p,
                &g,
                (Some(&last.normal.jtj), first),
                (&iid_se, &iid_flat),
                method,
                time_series,
            );
            summary.iid_std_errors.truncate(nd);
            summary.iid_covariance = (0..nd)
                .flat_map(|i| (0..nd).map(move |j| (i, j)))
                .map(|(i, j)| iid_flat[i * n + j])
                .collect();
            se_summary = Some(summary);
            match reported {
                Some((se, flat)) => {
                    iid_angle_se = Some([iid_se[nd], iid_se[nd + 1], iid_se[nd + 2]]);
                    Some((se, flat, vif))
                }
                None => Some((iid_se, iid_flat, vif)),
            }
        }
        (cov, _) => cov,
    };
    let ns = model.spec.n_params();
    let drift_fit = if covariates.is_empty() {
        None
    } else {
        let inflation: Vec<f64> = match &cov {
            Some((_, _, vif)) => vif[ns..nd].to_vec(),
            None => vec![f64::INFINITY; nd - ns],
        };
        check_inflation(&drift, &inflation, covariates, force)?;
        let (_, groups) = drift.to_plain(&p[..nd]);
        let se_groups = cov
            .as_ref()
            .map(|(se, _, _)| drift.group_values(&se[ns..nd]));
        Some(DriftFit {
            covariates: plain_covariates(covariates, groups, se_groups),
            static_rms,
            inflation,
            bases: drift.covariates.iter().flatten().map(|(_, b)| *b).collect(),
        })
    };
    let params = model.to_params(&p[..ns]);
    params.validate().map_err(|e| {
        Error::Numerical(format!(
            "the vector fit did not give usable parameters: {e}"
        ))
    })?;
    let after = figures.unwrap_or_else(|| problem.figures(&p, f));
    let dof = (m.len() - 1) as f64;
    let rms = |s: f64| (s / dof).sqrt();
    let figures = VectorRms {
        rms_vector_before: rms(before[0] + before[1] + before[2]),
        rms_vector_after: rms(after[0] + after[1] + after[2]),
        rms_components_before: [0, 1, 2].map(|a| rms(before[a])),
        rms_components_after: [0, 1, 2].map(|a| rms(after[a])),
        rms_scalar_before: rms(before[3]),
        rms_scalar_after: rms(after[3]),
    };
    let angles = [p[nd], p[nd + 1], p[nd + 2]].map(f64::to_degrees);
    let (std_errors, covariance, angle_se) = match &cov {
        Some((se, flat, _)) => (
            Some(se[..nd].to_vec()),
            Some(
                (0..nd)
                    .flat_map(|i| (0..nd).map(move |j| flat[i * n + j]))
                    .collect::<Vec<f64>>(),
            ),
            Some([se[nd], se[nd + 1], se[nd + 2]]),
        ),
        None => (None, None, None),
    };
    let directions = DirectionSpread::measure(&params, center, &subsample(m, COLLAPSE_SAMPLES));
    let termination: Termination = last.termination;
    let report = FitReport {
        model: spec,
        params,
        n: m.len(),
        rms_before: figures.rms_scalar_before,
        rms_after: figures.rms_scalar_after,
        termination,
        iterations: stages.iter().map(|s| s.iterations).sum(),
        stages,
        param_names: drift.param_names(),
        std_errors,
        covariance,
        basis,
        internal: p[..nd].to_vec(),
        directions,
        drift: drift_fit,
        se: se_summary,
        // The bread of all parameters, alignment included, was used above.
        jtj: None,
        scores: None,
    };
    Ok(VectorFit {
        report,
        summary: VectorSummary {
            alignment: Alignment {
                angles_deg: angles,
                std_errors_deg: angle_se,
                iid_std_errors_deg: iid_angle_se,
                frame: frame.clone(),
            },
            rms: figures,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::covariate::{CovariateBasis, CovariateKind, CovariateSpec, DriftTerms};
    use crate::sim::simulate::{mag3300_params, record_coil, CoilOptions, CoilRecording};

    /// The moment normal equations (two lane groups per update, a partial
    /// group at each chunk's end) give the bits of one sample's features at
    /// a time through `lane_normal`, for every static structure.
    #[test]
    fn moment_lanes_match_the_one_sample_features() {
        let run = record_coil(&mag3300_params(), &CoilOptions::default(), 5).unwrap();
        let basis = Basis {
            center: [-1000.0, -800.0, -820.0],
            radius: 40_000.0,
            f_scale: 40_000.0,
        };
        for spec in ["offset", "diag", "linear", "poly1", "poly2,0,3", "poly3"] {
            let base = BasisModel {
                spec: spec.parse().unwrap(),
                basis,
            };
            let mut p = base.from_params(&mag3300_params());
            p.extend([0.2, -0.1, 0.3]);
            let nd = base.spec.n_params();
            let th = [p[nd], p[nd + 1], p[nd + 2]];
            let moments = Moments::new(&base, &p, &derivative_axes(th));
            let rot = rotation(th);
            let inv_fs = 1.0 / basis.f_scale;
            macro_rules! check {
                ($($k:literal)*) => {
                    match moments.l + 3 {
                        $($k => {
                            // 2 chunks, the last one ending in a partial group.
                            let n = crate::numeric::accumulate::CHUNK + 4 * LANES + 3;
                            let m: Vec<[f64; 3]> = (0..n).map(|k| run.m[k % run.m.len()]).collect();
                            let b_ref: Vec<[f64; 3]> =
                                (0..n).map(|k| run.b_ref[k % run.b_ref.len()]).collect();
                            let problem = VectorProblem {
                                model: DriftModel::new(base, &[]).unwrap(),
                                m: &m,
                                b_ref: &b_ref,
                                covariates: [None; MAX_COVARIATES],
                            };
                            let fast = problem.moment_gram::<$k, ()>(&moments, &rot, inv_fs, &()).0;
                            let slow = crate::numeric::accumulate::lane_normal::<_, $k, _>(&m, |k, x| {
                                let target = rotate_back(&rot, b_ref[k]).map(|v| v * inv_fs);
                                let (phi, r) = moments.features::<$k>(base.to_basis(*x), target);
                                (phi, r, 1.0)
                            });
                            assert_eq!(fast, slow, "{spec}");
                        })*
                        w => unreachable!("{w} features"),
                    }
                };
            }
            check!(9 10 11 12 13 14 15 16 17 18)
        }
    }

    /// The analytic Jacobian `J̃` of every residual against central finite
    /// differences, for static and drifting models (angles drifting too),
    /// with the alignment angles away from zero.
    #[test]
    fn vector_jacobian_matches_finite_differences() {
        let run = record_coil(&mag3300_params(), &CoilOptions::default(), 5).unwrap();
        let m = &run.m[..40];
        let b_ref = &run.b_ref[..40];
        let temps: Vec<f64> = (0..40).map(|k| 20.0 + 0.3 * k as f64).collect();
        let basis = Basis {
            center: [-1000.0, -800.0, -820.0],
            radius: 40_000.0,
            f_scale: 40_000.0,
        };
        for (spec, drift) in [
            ("offset", false),
            ("diag", true),
            ("linear", false),
            ("poly3", false),
            ("poly2,0,3", true),
            ("poly1", true),
        ] {
            let base = BasisModel {
                spec: spec.parse().unwrap(),
                basis,
            };
            let covs = if drift {
                let terms = if base.spec.structure == crate::model::Structure::Full {
                    "offset,scale,angles"
                } else {
                    "offset,scale"
                };
                vec![(
                    CovariateSpec {
                        kind: CovariateKind::Temperature,
                        order: 2,
                        terms: terms.parse::<DriftTerms>().unwrap(),
                    },
                    CovariateBasis {
                        reference: 25.0,
                        spread: 3.0,
                    },
                )]
            } else {
                vec![]
            };
            let model = DriftModel::new(base, &covs).unwrap();
            let mut columns = [None; MAX_COVARIATES];
            if drift {
                columns[0] = Some(&temps[..]);
            }
            let problem = VectorProblem {
                model,
                m,
                b_ref,
                covariates: columns,
            };
            let mut p = base.from_params(&mag3300_params());
            p.resize(model.n_params(), 0.0);
            p.extend([0.2, -0.1, 0.3]);
            for (j, pj) in p.iter_mut().enumerate() {
                *pj += 0.01 * (j as f64 + 1.0).sin();
            }
            let n = p.len();
            let at = problem.at(&p);
            for k in [0, 7, 31] {
                let mut jac = vec![[0.0; 3]; n];
                problem.sample(&at, k, Some(&mut jac));
                for j in 0..n {
                    let h = 1e-6;
                    let mut pp = p.clone();
                    pp[j] += h;
                    let rp = problem.residuals(&pp)[k];
                    pp[j] -= 2.0 * h;
                    let rm = problem.residuals(&pp)[k];
                    // Residuals are in reference units and frame; J̃ is in
                    // basis units and the sensor frame.
                    let fd = [0, 1, 2].map(|a| (rp[a] - rm[a]) / (2.0 * h) / basis.f_scale);
                    let analytic = rotate(&at.rot, jac[j]);
                    for a in 0..3 {
                        assert!(
                            (analytic[a] - fd[a]).abs() < 1e-7,
                            "{spec}: d r{a}/d {} analytic {} fd {}",
                            j,
                            analytic[a],
                            fd[a]
                        );
                    }
                }
            }
            // The normal equations are those of the reference-frame
            // residuals, and the moment form (static models) gives the
            // explicit Jacobian's sums to rounding.
            let ne = problem.normal_equations(&p);
            let explicit = problem.explicit_normal_equations(&p);
            let scale = explicit.jtj.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in ne.jtj.iter().zip(&explicit.jtj) {
                assert!((a - b).abs() <= 1e-11 * scale, "{spec}: jtj {a} vs {b}");
            }
            let gscale = explicit.jtr.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in ne.jtr.iter().zip(&explicit.jtr) {
                assert!((a - b).abs() <= 1e-10 * gscale, "{spec}: jtr {a} vs {b}");
            }
            assert_eq!(ne.count, explicit.count);
            let r = problem.residuals(&p);
            let ssr: f64 = r
                .iter()
                .flatten()
                .map(|v| (v / basis.f_scale).powi(2))
                .sum();
            assert!((ne.ssr - ssr).abs() <= 1e-12 * ssr, "{spec}");
            assert!((problem.cost(&p) - ssr).abs() <= 1e-12 * ssr, "{spec}");
            assert_eq!(ne.count, 3 * m.len());
        }
    }

    /// A coil run of a linear sensor, `directions` × 13 magnitudes (5–65
    /// µT) with noiseless readings and reference, then AR(1) noise of correlation `rho`
    /// between neighbouring rows (marginal standard deviation 5 nT, one
    /// independent series per axis) added to the readings. The same grid
    /// for every seed; `seed` draws the noise.
    fn ar1_coil(directions: usize, rho: f64, seed: u64) -> CoilRecording {
        use rand_distr::{Distribution, StandardNormal};
        let options = CoilOptions {
            directions,
            noise_nt: 0.0,
            reference_noise_nt: 0.0,
            reference_misalignment_deg: [0.5, -0.3, 0.4],
            ..CoilOptions::default()
        };
        // A linear sensor: the linear model then leaves only the noise.
        let sensor = Params {
            k: [vec![1.02], vec![0.97], vec![1.01]],
            alpha_deg: 0.3,
            beta_deg: -0.2,
            gamma_deg: 0.4,
            offset: [800.0, -500.0, 300.0],
        };
        let mut run = record_coil(&sensor, &options, 11).unwrap();
        let mut g = crate::sim::simulate::rng(seed);
        let sd = 5.0 * (1.0 - rho * rho).sqrt();
        let mut e = [0.0; 3].map(|_: f64| {
            let z: f64 = StandardNormal.sample(&mut g);
            5.0 * z
        });
        for m in run.m.iter_mut() {
            for a in 0..3 {
                let z: f64 = StandardNormal.sample(&mut g);
                e[a] = rho * e[a] + sd * z;
                m[a] += e[a];
            }
        }
        run
    }

    /// The calibration (paper units, `param_names` order) and alignment
    /// (degrees) of a vector fit, and their standard errors.
    fn estimates(fit: &VectorFit) -> (Vec<f64>, Vec<f64>) {
        let r = &fit.report;
        let mut v = r.model.values(&r.params);
        v.extend(fit.summary.alignment.angles_deg);
        let mut se = r.std_errors.clone().unwrap();
        se.extend(fit.summary.alignment.std_errors_deg.unwrap());
        (v, se)
    }

    /// Per method, the ratio of the mean reported standard error to the
    /// spread of the estimates over `reps` coil runs of `ar1_coil(_, rho,
    /// _)`, for the 9 linear parameters and the 3 alignment angles.
    fn vector_se_over_spread(reps: usize, rho: f64, methods: &[SeMethod]) -> Vec<Vec<f64>> {
        let frame = ["bx", "by", "bz"].map(String::from);
        let options = FitOptions::new(ModelSpec::LINEAR);
        let mut est: Vec<Vec<Vec<f64>>> = vec![Vec::new(); methods.len()];
        let mut se_sum = vec![vec![0.0; 12]; methods.len()];
        for seed in 0..reps as u64 {
            let run = ar1_coil(300, rho, 900 + seed);
            for (k, &method) in methods.iter().enumerate() {
                let reference = VectorReference {
                    values: run.b_ref.clone(),
                    columns: frame.clone(),
                };
                let view = SampleView {
                    reference: Some(&reference),
                    ..SampleView::new(&run.m, &run.f)
                };
                let fit = fit_vector_se(view, &[], &options, Some((method, true))).unwrap();
                let summary = fit.report.se.as_ref().unwrap();
                assert_eq!(summary.method, method);
                assert_eq!(summary.iid_std_errors.len(), 9);
                assert_eq!(
                    fit.summary.alignment.iid_std_errors_deg.is_some(),
                    method != SeMethod::Iid
                );
                let (v, se) = estimates(&fit);
                for (a, b) in se_sum[k].iter_mut().zip(&se) {
                    *a += b;
                }
                est[k].push(v);
            }
        }
        (0..methods.len())
            .map(|k| {
                (0..12)
                    .map(|j| {
                        let e = &est[k];
                        let mean = e.iter().map(|x| x[j]).sum::<f64>() / reps as f64;
                        let var = e.iter().map(|x| (x[j] - mean).powi(2)).sum::<f64>()
                            / (reps - 1) as f64;
                        se_sum[k][j] / reps as f64 / var.sqrt()
                    })
                    .collect()
            })
            .collect()
    }

    /// AR(1) noise (ρ = 0.9) on the readings of a coil run (3900 rows, 13
    /// magnitudes per direction), 200 repetitions: the iid formula is far
    /// too small (measured in the README's "Standard errors"), the block
    /// jackknife and the HAC sandwich with the 3 × P per-sample Jacobian
    /// match the spread of the 9 calibration parameters and 3 alignment
    /// angles within 0.85–1.15.
    #[test]
    fn vector_standard_errors_match_the_spread_on_ar1_noise() {
        let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
        let ratios = vector_se_over_spread(200, 0.9, &methods);
        for (method, r) in methods.iter().zip(&ratios) {
            eprintln!("vector, AR(1) 0.9, {method}: {r:.3?}");
        }
        assert!(ratios[0].iter().all(|x| *x < 0.5), "iid: {:?}", ratios[0]);
        for k in 1..3 {
            assert!(
                ratios[k].iter().all(|x| (0.85..=1.15).contains(x)),
                "{}: {:?}",
                methods[k],
                ratios[k]
            );
        }
    }

    /// Independent noise on the same coil runs: all three methods match the
    /// spread (0.85–1.15, 200 repetitions).
    #[test]
    fn vector_standard_errors_match_the_spread_on_independent_noise() {
        let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
        let ratios = vector_se_over_spread(200, 0.0, &methods);
        for (method, r) in methods.iter().zip(&ratios) {
            eprintln!("vector, independent noise, {method}: {r:.3?}");
            assert!(
                r.iter().all(|x| (0.85..=1.15).contains(x)),
                "{method}: {r:?}"
            );
        }
    }

    /// The one-step jackknife of a vector fit (three residuals per sample
    /// left out together) reaches LM refits without each block: standard
    /// errors within 1 %; and `calibrate` reports the dependent-residual
    /// figures for a vector reference (jackknife for this time series),
    /// in the file's uncertainty block and the extrapolation too.
    #[test]
    fn vector_jackknife_matches_lm_refits_and_calibrate_reports_it() {
        let run = ar1_coil(150, 0.9, 3);
        let frame = ["bx", "by", "bz"].map(String::from);
        let options = FitOptions::new(ModelSpec::LINEAR);
        let reference = VectorReference {
            values: run.b_ref.clone(),
            columns: frame.clone(),
        };
        let view = SampleView {
            reference: Some(&reference),
            ..SampleView::new(&run.m, &run.f)
        };
        let fit = fit_vector(view, &[], &options).unwrap();
        assert!(fit.report.se.is_none());
        let model = DriftModel::new(
            BasisModel {
                spec: fit.report.model,
                basis: fit.report.basis,
            },
            &[],
        )
        .unwrap();
        let mut p = fit.report.internal.clone();
        p.extend(fit.summary.alignment.angles_deg.map(f64::to_radians));
        let none = [None; MAX_COVARIATES];
        let problem = VectorProblem {
            model,
            m: &run.m,
            b_ref: &run.b_ref,
            covariates: none,
        };
        let blocks = 20;
        let one = uncertainty::jackknife_internal(&problem, &p, blocks).unwrap();
        let n = run.len();
        let lm = LmOptions {
            initial_damping: WARM_DAMPING,
            ..LmOptions::default()
        };
        let refits: Vec<nalgebra::DVector<f64>> = (0..blocks)
            .map(|b| {
                let (s, e) = (b * n / blocks, (b + 1) * n / blocks);
                let keep = |v: &[[f64; 3]]| -> Vec<[f64; 3]> {
                    v[..s].iter().chain(&v[e..]).copied().collect()
                };
                let (m, b_ref) = (keep(&run.m), keep(&run.b_ref));
                let sub = VectorProblem {
                    model,
                    m: &m,
                    b_ref: &b_ref,
                    covariates: none,
                };
                nalgebra::DVector::from_vec(levenberg_marquardt(&sub, &p, &lm).params)
            })
            .collect();
        let refit = uncertainty::jackknife_spread(&refits);
        for i in 0..p.len() {
            let (a, b) = (one[(i, i)].sqrt(), refit[(i, i)].sqrt());
            assert!((a - b).abs() <= 0.01 * b, "parameter {i}: {a} vs {b}");
        }

        // Through `calibrate`: `auto` follows the time-series test of the
        // readings, as for a scalar reference; then the jackknife by name.
        let mut co = crate::calibrate::select::CalibrateOptions::new(
            crate::calibrate::select::ModelChoice::Fixed(ModelSpec::LINEAR),
        );
        let samples = crate::samples::Samples {
            reference: Some(reference.clone()),
            ..crate::samples::Samples::new(run.m.clone(), run.f.clone())
        };
        let cal = crate::calibrate::select::calibrate(&samples, &co).unwrap();
        let expected = if uncertainty::is_time_series(&run.m, false) {
            SeMethod::Jackknife
        } else {
            SeMethod::Iid
        };
        assert_eq!(cal.report.se.as_ref().unwrap().method, expected);
        co.se = SeMethod::Jackknife;
        let cal = crate::calibrate::select::calibrate(&samples, &co).unwrap();
        let summary = cal.report.se.as_ref().unwrap();
        assert_eq!(summary.method, SeMethod::Jackknife);
        assert_eq!(summary.blocks, Some(20));
        let alignment = &cal.vector.as_ref().unwrap().alignment;
        let (se, iid) = (
            alignment.std_errors_deg.unwrap(),
            alignment.iid_std_errors_deg.unwrap(),
        );
        let se_cal = cal.report.std_errors.as_ref().unwrap();
        // The offsets' scores follow the AR(1) noise: the iid figures are
        // several times too small; the alignment's are too.
        for i in 6..9 {
            assert!(
                se_cal[i] > 2.5 * summary.iid_std_errors[i],
                "{i}: {se_cal:?}"
            );
        }
        assert!((0..3).any(|i| se[i] > 1.5 * iid[i]), "{se:?} vs {iid:?}");
        // The file records the method and the reported figures.
        let u = crate::format::Uncertainty::from_report(&cal.report).unwrap();
        let d = u.dependence.as_ref().unwrap();
        assert_eq!(d.method, SeMethod::Jackknife);
        assert_eq!(u.offset[0], se_cal[6]);
        // The extrapolation propagates the reported covariance: against
        // the iid one, its predicted error scales like the errors.
        let x = cal.extrapolation.as_ref().unwrap();
        let mut iid_report = cal.report.clone();
        iid_report.covariance = Some(summary.iid_covariance.clone());
        let xi = crate::calibrate::extrapolation::assess(&iid_report, &run.m, &run.f).unwrap();
        assert!(
            x.se_data > 2.0 * xi.se_data,
            "{} vs {}",
            x.se_data,
            xi.se_data
        );
    }

    /// The sums a last-stage pass forms beside its normal equations
    /// ([`VectorProblem::moment_pass`], read through [`WithFused`]) are
    /// those of the separate passes: the same normal equations bit for
    /// bit; the HAC block sums of the first pass (blocks of 8, the first 4
    /// samples of each) and of all samples, the jackknife's block normal
    /// equations (20 blocks, several inside each chunk) and the RMS
    /// figures' sums to rounding; and so the HAC and jackknife covariances
    /// too. A fit's last stage keeps the sums of its optimum.
    #[test]
    fn last_pass_sums_match_the_separate_passes() {
        let run = ar1_coil(300, 0.9, 5);
        let n = run.len();
        let frame = ["bx", "by", "bz"].map(String::from);
        let reference = VectorReference {
            values: run.b_ref.clone(),
            columns: frame,
        };
        let view = SampleView {
            reference: Some(&reference),
            ..SampleView::new(&run.m, &run.f)
        };
        for spec in [ModelSpec::LINEAR, "poly3".parse().unwrap()] {
            let fit = fit_vector(view, &[], &FitOptions::new(spec)).unwrap();
            let model = DriftModel::new(
                BasisModel {
                    spec,
                    basis: fit.report.basis,
                },
                &[],
            )
            .unwrap();
            let mut p = fit.report.internal.clone();
            p.extend(fit.summary.alignment.angles_deg.map(f64::to_radians));
            let problem = VectorProblem {
                model,
                m: &run.m,
                b_ref: &run.b_ref,
                covariates: [None; MAX_COVARIATES],
            };
            let (bt, g) = ((8, 4), 20);
            let want = Want {
                f: &run.f,
                hac: Some(bt),
                all: true,
                probe: false,
                blocks: Some(g),
            };
            let (ne, sums) = problem.moment_pass(&p, Some(&want));
            assert_eq!(ne, problem.normal_equations(&p), "{spec}");
            // Within `tol` of the largest value of the same column (rows of
            // `width` values). The residuals are differences of values of
            // order 1 (here of order 1e-4), so the scores from the features
            // and from the explicit Jacobian differ by about 1e-12 of
            // theirs per sample, more for poly3's high powers.
            let columns = |a: &[f64], b: &[f64], width: usize, tol: f64, what: &str| {
                assert_eq!(a.len(), b.len(), "{spec} {what}");
                let mut scale = vec![0.0f64; width];
                for (i, v) in b.iter().enumerate() {
                    scale[i % width] = scale[i % width].max(v.abs());
                }
                let mut worst = 0.0f64;
                for (i, (x, y)) in a.iter().zip(b).enumerate() {
                    let s = scale[i % width];
                    assert!((x - y).abs() <= tol * s, "{spec} {what} {i}: {x} vs {y}");
                    if s > 0.0 {
                        worst = worst.max((x - y).abs() / s);
                    }
                }
                eprintln!("{spec} {what}: within {worst:.1e} of the column's largest value");
            };
            let close = |a: &[f64], b: &[f64], tol: f64, what: &str| columns(a, b, 1, tol, what);
            let np = p.len();
            let after = problem.figures(&p, &run.f);
            close(&sums.figures, &after, 1e-13, "figures");
            let mut fused = Fused::new(&problem, &want, p.clone(), sums);
            let first = fused.first.take().expect("first pass");
            let separate = uncertainty::score_pass(&problem, &p, bt.0, bt.1);
            columns(&first.flat(), &separate.flat(), np, 1e-10, "first pass");
            assert_eq!((first.start, first.end, first.base), (0, n, 0));
            close(
                &[first.sq, first.lag],
                &[separate.sq, separate.lag],
                1e-12,
                "lag",
            );
            for a in 0..3 {
                close(
                    &[first.first[a], first.last[a]],
                    &[separate.first[a], separate.last[a]],
                    1e-10,
                    "ends",
                );
            }
            let with = WithFused {
                problem: &problem,
                fused,
            };
            for start in (0..n).step_by(CHUNK) {
                let end = (start + CHUNK).min(n);
                let all = with.score_blocks(&p, start, end, (8, 8));
                let separate = problem.score_blocks(&p, start, end, (8, 8));
                columns(&all.flat(), &separate.flat(), np, 1e-10, "all samples");
                assert!(
                    with.fused.all.lock().unwrap()[start / CHUNK].is_none(),
                    "read once"
                );
            }
            assert_eq!(with.fused.blocks.len(), g);
            for b in 0..g {
                let (s, e) = (b * n / g, (b + 1) * n / g);
                let (fused, separate) = (
                    with.block_normal_equations(&p, s, e),
                    problem.block_normal_equations(&p, s, e),
                );
                // Entry (i, j) within `tol √(B_ii B_jj)`; `b_i` within
                // `tol √(B_ii N_b)`, the scale of the moments it is formed
                // from (features and targets of order 1).
                let d = |i: usize| separate.jtj[i * np + i].sqrt();
                for i in 0..np {
                    for j in 0..np {
                        let (x, y) = (fused.jtj[i * np + j], separate.jtj[i * np + j]);
                        assert!(
                            (x - y).abs() <= 1e-12 * d(i) * d(j),
                            "{spec} block {b} jtj {i} {j}: {x} vs {y}"
                        );
                    }
                    let (x, y) = (fused.jtr[i], separate.jtr[i]);
                    let scale = d(i) * (separate.count as f64).sqrt();
                    assert!(
                        (x - y).abs() <= 1e-12 * scale,
                        "{spec} block {b} jtr {i}: {x} vs {y}"
                    );
                }
                assert_eq!(fused.count, separate.count);
            }
            let cov = |c: nalgebra::DMatrix<f64>| c.iter().copied().collect::<Vec<f64>>();
            let jk = uncertainty::jackknife_internal(&with, &p, g).unwrap();
            close(
                &cov(jk),
                &cov(uncertainty::jackknife_internal(&problem, &p, g).unwrap()),
                1e-8,
                "jackknife",
            );

            // A fit's last stage (here the continuation's, N < WARM_START_ABOVE)
            // keeps the sums at its optimum (its first pass only probes), and
            // the sandwich from them is that of its own pass.
            let lm = LmOptions::default();
            let want = Want {
                hac: Some(uncertainty::hac_runs(n)),
                ..want
            };
            let p0: Vec<f64> = p.iter().map(|v| v * (1.0 + 1e-4)).collect();
            let (report, _, fused) = stage(&problem, &p0, &lm, "last".into(), Some(want));
            let mut fused = fused.expect("the sums of the optimum");
            let q = report.params.clone();
            assert_eq!(fused.p, q);
            assert_eq!(fused.blocks.len(), g);
            let first = fused.first.take().expect("the HAC sums");
            let with = WithFused {
                problem: &problem,
                fused,
            };
            let jtj = Some(&report.normal.jtj[..]);
            let (hac, lags, rho) = uncertainty::hac_internal(&with, &q, jtj, Some(first)).unwrap();
            let (hac0, lags0, rho0) = uncertainty::hac_internal(&problem, &q, jtj, None).unwrap();
            assert_eq!(lags, lags0);
            assert!((rho - rho0).abs() <= 1e-12, "{rho} vs {rho0}");
            close(&cov(hac), &cov(hac0), 1e-9, "hac");
        }
    }

    /// The HAC pass in the moment kernel's lanes
    /// ([`VectorProblem::score_blocks_moments`]) gives the sums of the
    /// per-sample scores from the explicit Jacobian
    /// ([`uncertainty::score_blocks_by_rows`]): every block row, the lag-1
    /// sums and the end residuals, for blocks of every sample and of runs
    /// (also blocks that are not a multiple of the lanes), spans that start
    /// and end inside blocks, and the whole pass joined from its pieces.
    #[test]
    fn lane_score_blocks_match_the_explicit_scores() {
        let run = ar1_coil(300, 0.9, 5);
        let n = run.len();
        let frame = ["bx", "by", "bz"].map(String::from);
        let reference = VectorReference {
            values: run.b_ref.clone(),
            columns: frame,
        };
        let view = SampleView {
            reference: Some(&reference),
            ..SampleView::new(&run.m, &run.f)
        };
        for spec in ["offset", "linear", "poly3", "poly3,1,2"] {
            let spec: ModelSpec = spec.parse().unwrap();
            let fit = fit_vector(view, &[], &FitOptions::new(spec)).unwrap();
            let model = DriftModel::new(
                BasisModel {
                    spec,
                    basis: fit.report.basis,
                },
                &[],
            )
            .unwrap();
            let mut p = fit.report.internal.clone();
            p.extend(fit.summary.alignment.angles_deg.map(f64::to_radians));
            let np = p.len();
            let problem = VectorProblem {
                model,
                m: &run.m,
                b_ref: &run.b_ref,
                covariates: [None; MAX_COVARIATES],
            };
            // Within `tol` of the largest value of the same column (the
            // scores from the features and from the explicit Jacobian
            // differ by about 1e-12 of theirs per sample).
            let check = |a: &ScoreBlocks, b: &ScoreBlocks, what: &str| {
                assert_eq!((a.start, a.end, a.base), (b.start, b.end, b.base), "{what}");
                let (fa, fb) = (a.flat(), b.flat());
                assert_eq!(fa.len(), fb.len(), "{spec} {what}");
                let mut scale = vec![0.0f64; np];
                for (i, v) in fb.iter().enumerate() {
                    scale[i % np] = scale[i % np].max(v.abs());
                }
                for (i, (x, y)) in fa.iter().zip(&fb).enumerate() {
                    let s = scale[i % np];
                    assert!((x - y).abs() <= 1e-10 * s, "{spec} {what} {i}: {x} vs {y}");
                }
                let rel = |x: f64, y: f64| (x - y).abs() <= 1e-12 * y.abs().max(b.sq);
                assert!(rel(a.sq, b.sq), "{spec} {what} sq {} vs {}", a.sq, b.sq);
                assert!(
                    rel(a.lag, b.lag),
                    "{spec} {what} lag {} vs {}",
                    a.lag,
                    b.lag
                );
                for c in 0..3 {
                    for (x, y) in [(a.first[c], b.first[c]), (a.last[c], b.last[c])] {
                        assert!(
                            (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                            "{spec} {what} ends"
                        );
                    }
                }
            };
            for bt in [(1, 1), (2, 2), (3, 3), (8, 4), (9, 4), (16, 4)] {
                for (s, e) in [(0, n), (0, 2048), (3, 1001), (1001, 2047), (5, 6), (7, 7)] {
                    let e = e.min(n);
                    let lanes = problem.score_blocks_moments(&p, s, e, bt).expect("static");
                    let rows = uncertainty::score_blocks_by_rows(&problem, &p, s, e, bt);
                    check(&lanes, &rows, &format!("{bt:?} {s}..{e}"));
                }
                // The pass joined from pieces against one span by rows.
                let pass = uncertainty::score_pass(&problem, &p, bt.0, bt.1);
                let rows = uncertainty::score_blocks_by_rows(&problem, &p, 0, n, bt);
                check(&pass, &rows, &format!("{bt:?} pass"));
            }
        }
    }

    /// The start recovers a linear sensor and the misalignment closely
    /// from noiseless data.
    #[test]
    fn affine_start_recovers_a_linear_sensor() {
        let sensor = Params {
            k: [vec![1.02], vec![0.97], vec![1.01]],
            alpha_deg: 0.3,
            beta_deg: -0.2,
            gamma_deg: 0.4,
            offset: [800.0, -500.0, 300.0],
        };
        let options = CoilOptions {
            noise_nt: 0.0,
            reference_noise_nt: 0.0,
            reference_misalignment_deg: [0.5, -0.3, 0.4],
            ..CoilOptions::default()
        };
        let run = record_coil(&sensor, &options, 2).unwrap();
        let (start, angles) = vector_start(&run.m, &run.b_ref, ModelSpec::LINEAR).unwrap();
        for i in 0..3 {
            assert!((start.k[i][0] - sensor.k[i][0]).abs() < 1e-9, "{start:?}");
            assert!(
                (start.offset[i] - sensor.offset[i]).abs() < 1e-6,
                "{start:?}"
            );
            assert!((angles[i].to_degrees() - options.reference_misalignment_deg[i]).abs() < 1e-9);
        }
        assert!((start.gamma_deg - sensor.gamma_deg).abs() < 1e-9);
    }
}
