//! Fitting: Levenberg–Marquardt over streamed normal equations, and the
//! scalar calibration built on it.
//!
//! The scalar calibration minimises `Σ w_k r_k²` with `r_k = |B(m_k)| - F_k`
//! (paper eq. 7), starting from the ellipsoid of [`crate::quadric`]. It works
//! in the basis of [`crate::model::Basis`]: centre = the linear start's
//! offsets, radius = RMS of `|m - e|`, reference scale = RMS of `F`. Higher
//! polynomial orders start from the next lower order's optimum with the new
//! coefficients at zero (continuation), so the in-sample RMS can only fall
//! from `linear` to `poly1`, `poly2`, `poly3`: LM only accepts steps that
//! lower the cost. Above [`WARM_START_ABOVE`] samples the continuation runs
//! on a subsample and usually only the requested model is refined on all
//! samples (see [`fit_weighted_with_progress`]): the result then fits all samples
//! better than the subsample's order-0 model (`linear`, or `diag` for
//! `diag-polyN`) by construction, and the fits of separate orders are
//! nested when each reaches its optimum (tested at 60 011 samples, not
//! guaranteed structurally as on the exact path).

use crate::accumulate::{
    chunked, has_avx, subsample, subsample_indices, LaneGroup, LaneNormal, NormalEquations, LANES,
};
use crate::error::{Error, Result};
use crate::metrics;
use crate::model::{Basis, BasisModel, Lanes, ModelSpec, Params, Prepared, MAX_PARAMS};
use crate::quadric;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// A nonlinear least-squares problem whose normal equations can be streamed.
pub trait Problem: Sync {
    /// Number of parameters.
    fn n_params(&self) -> usize;
    /// `JᵀWJ`, `JᵀWr` and `Σ w r²` at `p`.
    fn normal_equations(&self, p: &[f64]) -> NormalEquations;
    /// `Σ w r²` at `p` (cheaper than the normal equations).
    fn cost(&self, p: &[f64]) -> f64;
}

/// Options of [`levenberg_marquardt`]. Fields missing from a serialized
/// form take their [`Default`] values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LmOptions {
    /// Stop after this many iterations (accepted or rejected steps).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this
    /// fraction, or when the quadratic model promises less (the
    /// Gauss–Newton decrement before a step, the predicted reduction of a
    /// rejected one).
    pub ftol: f64,
    /// Stop when a step changes the parameters by less than this, relative.
    pub xtol: f64,
    /// Stop when the scaled gradient (cosine between residual and every
    /// Jacobian column) falls below this.
    pub gtol: f64,
    /// Stop when the Gauss–Newton step is shorter than this many standard
    /// errors: `gᵀ(JᵀJ)⁻¹g ≤ se_tol² σ²` with `σ² = cost / (count - n)`
    /// (`σ²(JᵀJ)⁻¹` is the covariance, so no combination of the parameters
    /// would move by more than `se_tol` of its own standard deviation).
    /// 0 (the default) turns it off; the all-sample stages of a warm start
    /// use [`WARM_SE_TOL`]. Unlike `ftol`, it means the same at any N: at
    /// 10^5 samples `ftol = 1e-12` asks for steps below 3e-4 standard
    /// errors, at 36 samples for steps below 4e-6.
    pub se_tol: f64,
    /// Initial damping `λ₀`, relative to each diagonal element of `JᵀJ`
    /// (Marquardt's scaling; Madsen, Nielsen & Tingleff's `τ`): `1e-3` when the start may be far
    /// from the optimum, much smaller when it is known to be close (the
    /// all-sample stages of a warm-started fit use [`WARM_DAMPING`]), so
    /// that the first steps are nearly Gauss–Newton steps.
    pub initial_damping: f64,
    /// Evaluate the normal equations, not only the cost, at every trial
    /// point: one pass over the data per accepted step instead of two, and
    /// a normal-equations pass (instead of a cost pass) wasted per rejected
    /// step. Worth it where steps are nearly always accepted: starts close
    /// to the optimum, as in the all-sample stages of a warm-started fit.
    pub trial_normal_equations: bool,
}

/// `se_tol` of the all-sample stages of a warm-started fit: they stop when
/// the remaining step is below half a percent of a standard error, far
/// inside the uncertainty the fit reports. At 3 × 10^5 samples this saves
/// a linear fit's last pass: after one step from the warm start the
/// remaining step is 1.3e-3 standard errors, but its relative decrement,
/// 5.9e-12, is above `ftol`.
pub const WARM_SE_TOL: f64 = 5e-3;

/// Initial damping of the all-sample stages of a warm-started fit: their
/// start is the optimum of a 10 000-sample subsample, where the quadratic
/// model is accurate, and the default `1e-3` would shrink every step in
/// the weakly determined directions of poly3 (convergence by a factor of
/// about 100 per iteration instead of quadratic). A step that raises the
/// cost still raises the damping.
pub const WARM_DAMPING: f64 = 1e-9;

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iterations: 200,
            ftol: 1e-12,
            xtol: 1e-10,
            gtol: 1e-10,
            se_tol: 0.0,
            initial_damping: 1e-3,
            trial_normal_equations: false,
        }
    }
}

impl LmOptions {
    /// Checks that the tolerances are finite and non-negative.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("ftol", self.ftol),
            ("xtol", self.xtol),
            ("gtol", self.gtol),
            ("se_tol", self.se_tol),
            ("initial_damping", self.initial_damping),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::InvalidOption(format!(
                    "{name} must be a finite number >= 0, got {v}"
                )));
            }
        }
        if self.max_iterations == 0 {
            return Err(Error::InvalidOption(
                "max_iterations must be at least 1".into(),
            ));
        }
        // Damping grows by multiplication after a rejected step: from 0 it
        // would stay 0 and repeat the rejected step.
        if self.initial_damping <= 0.0 {
            return Err(Error::InvalidOption(format!(
                "initial_damping must be > 0, got {}",
                self.initial_damping
            )));
        }
        Ok(())
    }
}

/// Why [`levenberg_marquardt`] stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Termination {
    /// The relative cost reduction fell below `ftol`.
    CostConverged,
    /// The relative step fell below `xtol`.
    StepConverged,
    /// The scaled gradient fell below `gtol`.
    GradientConverged,
    /// The Gauss–Newton step is shorter than `se_tol` standard errors.
    StepBelowStdError,
    /// The residuals are zero.
    ZeroResidual,
    /// `max_iterations` was reached before convergence.
    MaxIterations,
    /// No step lowered the cost even with very strong damping.
    NoProgress,
    /// The cost or the normal equations became non-finite.
    NonFinite,
}

impl Termination {
    /// Whether this is a convergence criterion (as opposed to giving up).
    pub fn converged(&self) -> bool {
        matches!(
            self,
            Termination::CostConverged
                | Termination::StepConverged
                | Termination::GradientConverged
                | Termination::StepBelowStdError
                | Termination::ZeroResidual
        )
    }
}

impl std::fmt::Display for Termination {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Termination::CostConverged => "converged: relative cost reduction below ftol",
            Termination::StepConverged => "converged: relative step below xtol",
            Termination::GradientConverged => "converged: gradient below gtol",
            Termination::StepBelowStdError => {
                "converged: Gauss-Newton step below se_tol standard errors"
            }
            Termination::ZeroResidual => "converged: zero residual",
            Termination::MaxIterations => "stopped: maximum number of iterations reached",
            Termination::NoProgress => "stopped: no step lowers the cost",
            Termination::NonFinite => "stopped: non-finite cost",
        })
    }
}

/// Outcome of [`levenberg_marquardt`].
#[derive(Debug, Clone)]
pub struct LmReport {
    /// Parameters at the end (the best point found).
    pub params: Vec<f64>,
    /// Why it stopped.
    pub termination: Termination,
    /// Iterations (solves of the damped system).
    pub iterations: usize,
    /// Cost `Σ w r²` at the end.
    pub cost: f64,
    /// Normal equations at the end (symmetrised), for the covariance.
    pub normal: NormalEquations,
}

/// Solves `(JᵀJ + λ D) δ = -Jᵀr` with Cholesky; `None` if not positive definite.
fn damped_step(ne: &NormalEquations, d: &[f64], lambda: f64) -> Option<Vec<f64>> {
    let n = ne.n;
    let a = DMatrix::from_fn(n, n, |i, j| {
        ne.jtj[i * n + j] + if i == j { lambda * d[i] } else { 0.0 }
    });
    let chol = nalgebra::linalg::Cholesky::new(a)?;
    let x = chol.solve(&DVector::from_iterator(n, ne.jtr.iter().map(|v| -v)));
    x.iter()
        .all(|v| v.is_finite())
        .then(|| x.iter().copied().collect())
}

/// Levenberg–Marquardt with Marquardt's diagonal scaling (`D` = the largest
/// diagonal of `JᵀJ` seen so far, as MINPACK) and Nielsen's damping update.
///
/// Only steps that lower the cost are accepted, so the cost at the end is
/// never above the cost at `p0`.
pub fn levenberg_marquardt<P: Problem>(problem: &P, p0: &[f64], options: &LmOptions) -> LmReport {
    levenberg_marquardt_with_progress(problem, p0, options, &mut |_, _| {})
}

/// [`levenberg_marquardt`], calling `on_iteration(iteration, cost)` at the
/// start of every iteration (1-based) with the cost of the current point,
/// e.g. to drive a progress display on long fits.
pub fn levenberg_marquardt_with_progress<P: Problem>(
    problem: &P,
    p0: &[f64],
    options: &LmOptions,
    on_iteration: &mut dyn FnMut(usize, f64),
) -> LmReport {
    let ne = problem.normal_equations(p0);
    lm_from(problem, p0.to_vec(), ne, options, on_iteration)
}

/// [`levenberg_marquardt_with_progress`] from `p` whose normal equations
/// `ne` (upper triangle) are already known.
fn lm_from<P: Problem>(
    problem: &P,
    mut p: Vec<f64>,
    mut ne: NormalEquations,
    options: &LmOptions,
    on_iteration: &mut dyn FnMut(usize, f64),
) -> LmReport {
    let n = problem.n_params();
    ne.symmetrize();
    let mut cost = ne.ssr;
    let mut d: Vec<f64> = (0..n).map(|i| ne.jtj[i * n + i].max(1e-300)).collect();
    let mut lambda = options.initial_damping;
    let mut nu = 2.0;
    let mut iterations = 0;
    let finish = |p, termination, iterations, cost, normal| LmReport {
        params: p,
        termination,
        iterations,
        cost,
        normal,
    };
    if !cost.is_finite() {
        return finish(p, Termination::NonFinite, 0, cost, ne);
    }
    loop {
        if cost == 0.0 {
            return finish(p, Termination::ZeroResidual, iterations, cost, ne);
        }
        // Scaled gradient: max over columns of |J_jᵀ r| / (|J_j| |r|).
        let gnorm = (0..n)
            .map(|j| {
                let cj = ne.jtj[j * n + j].sqrt();
                if cj > 0.0 {
                    ne.jtr[j].abs() / (cj * cost.sqrt())
                } else {
                    0.0
                }
            })
            .fold(0.0, f64::max);
        if gnorm <= options.gtol {
            return finish(p, Termination::GradientConverged, iterations, cost, ne);
        }
        // The Gauss–Newton decrement gᵀ(JᵀJ)⁻¹g (g = Jᵀr) is the most any
        // step can lower the quadratic model of the cost. When it is below
        // ftol·cost, the model promises less than ftol for the trial point
        // MINPACK's ftol test would evaluate: stopping here saves that pass
        // over the data, one pass in three of a warm-started stage.
        if let Some(gn) = damped_step(&ne, &d, 0.0) {
            let decrement = -gn.iter().zip(&ne.jtr).map(|(a, b)| a * b).sum::<f64>();
            if decrement.is_finite() && decrement <= options.ftol * cost {
                return finish(p, Termination::CostConverged, iterations, cost, ne);
            }
            // The same decrement in units of σ² is the squared length of
            // the step in standard errors.
            if ne.count > n {
                let sigma2 = cost / (ne.count - n) as f64;
                if decrement.is_finite() && decrement <= options.se_tol.powi(2) * sigma2 {
                    return finish(p, Termination::StepBelowStdError, iterations, cost, ne);
                }
            }
        }
        if iterations >= options.max_iterations {
            return finish(p, Termination::MaxIterations, iterations, cost, ne);
        }
        iterations += 1;
        on_iteration(iterations, cost);
        for (i, di) in d.iter_mut().enumerate() {
            *di = di.max(ne.jtj[i * n + i]);
        }
        let Some(step) = damped_step(&ne, &d, lambda) else {
            lambda *= nu;
            nu *= 2.0;
            if lambda > 1e30 {
                return finish(p, Termination::NoProgress, iterations, cost, ne);
            }
            continue;
        };
        let trial: Vec<f64> = p.iter().zip(&step).map(|(a, b)| a + b).collect();
        let trial_ne = options
            .trial_normal_equations
            .then(|| problem.normal_equations(&trial));
        let trial_cost = match &trial_ne {
            Some(t) => t.ssr,
            None => problem.cost(&trial),
        };
        // Predicted reduction of the quadratic model: -(2 δᵀJᵀr + δᵀJᵀJδ).
        let jtj_step: f64 = (0..n)
            .map(|i| step[i] * (0..n).map(|j| ne.jtj[i * n + j] * step[j]).sum::<f64>())
            .sum();
        let predicted =
            -(2.0 * step.iter().zip(&ne.jtr).map(|(a, b)| a * b).sum::<f64>() + jtj_step);
        if trial_cost.is_finite() && trial_cost < cost {
            let rho = if predicted > 0.0 {
                (cost - trial_cost) / predicted
            } else {
                1.0
            };
            lambda *= f64::max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0).powi(3));
            nu = 2.0;
            let reduction = (cost - trial_cost) / cost;
            let pnorm = p.iter().map(|v| v * v).sum::<f64>().sqrt();
            let snorm = step.iter().map(|v| v * v).sum::<f64>().sqrt();
            p = trial;
            ne = trial_ne.unwrap_or_else(|| problem.normal_equations(&p));
            ne.symmetrize();
            cost = ne.ssr;
            if !cost.is_finite() {
                return finish(p, Termination::NonFinite, iterations, cost, ne);
            }
            if reduction <= options.ftol {
                return finish(p, Termination::CostConverged, iterations, cost, ne);
            }
            if snorm <= options.xtol * (pnorm + options.xtol) {
                return finish(p, Termination::StepConverged, iterations, cost, ne);
            }
        } else {
            // At the optimum to rounding no step can lower the cost; when even
            // the quadratic model promises less than ftol, that is convergence
            // (MINPACK's ftol test also reads the predicted reduction).
            if predicted.is_finite() && predicted <= options.ftol * cost {
                return finish(p, Termination::CostConverged, iterations, cost, ne);
            }
            // And MINPACK's xtol test holds for a rejected step too: without
            // it the last iterations of a stage are spent rejecting steps
            // that differ from the current point only by rounding.
            let pnorm = p.iter().map(|v| v * v).sum::<f64>().sqrt();
            let snorm = step.iter().map(|v| v * v).sum::<f64>().sqrt();
            if snorm <= options.xtol * (pnorm + options.xtol) {
                return finish(p, Termination::StepConverged, iterations, cost, ne);
            }
            lambda *= nu;
            nu *= 2.0;
            if lambda > 1e30 {
                return finish(p, Termination::NoProgress, iterations, cost, ne);
            }
        }
    }
}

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

impl ScalarProblem<'_> {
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
    /// rank-1 updates are unrolled and vectorised.
    fn normal_equations_fixed<const P: usize>(&self, prep: &Prepared) -> NormalEquations {
        let n = prep.n_params();
        let avx = has_avx();
        chunked(
            self.m,
            || NormalEquations::new(n),
            |ne, start, chunk| {
                let acc = if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        self.normal_chunk_avx::<P>(prep, start, chunk)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.normal_chunk::<P, false>(prep, start, chunk)
                };
                *ne = acc.reduce(n);
            },
            NormalEquations::merge,
        )
    }

    /// The sums of one chunk (samples from index `start` on).
    #[inline(always)]
    fn normal_chunk<const P: usize, const AVX: bool>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
    ) -> LaneNormal<P> {
        let mut acc = LaneNormal::<P>::default();
        // With AVX, two groups per update (`add2_avx`): the same bits.
        let step = if AVX { 2 * LANES } else { LANES };
        let mut ga = [[0.0; LANES]; P];
        let mut gb = [[0.0; LANES]; P];
        // A plain loop, not a closure: the body must inline into the AVX
        // version.
        let mut at = 0;
        while at < chunk.len() {
            let (ra, wa, used_a) = self.gradient_lanes(prep, start, chunk, at, &mut ga);
            if AVX && at + LANES < chunk.len() {
                let (rb, wb, used_b) = self.gradient_lanes(prep, start, chunk, at + LANES, &mut gb);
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

    /// The gradients (into `g`), residuals and weights of the group of
    /// samples from `chunk[at]` on, with zeros in the lanes past the
    /// chunk's end, and how many lanes are samples.
    #[inline(always)]
    fn gradient_lanes<const P: usize>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
        at: usize,
        g: &mut [[f64; LANES]; P],
    ) -> (Lanes, Lanes, usize) {
        let (readings, used) = group(chunk, at);
        let t = self.model.to_basis_lanes(&readings);
        let mag = prep.magnitude_lanes(&t, Some(g));
        let (r, w) = self.residual_lanes(start + at, &mag, used);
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
    unsafe fn normal_chunk_avx<const P: usize>(
        &self,
        prep: &Prepared,
        start: usize,
        chunk: &[[f64; 3]],
    ) -> LaneNormal<P> {
        self.normal_chunk::<P, true>(prep, start, chunk)
    }

    /// `Σ w r²` of one chunk (samples from index `start` on).
    #[inline(always)]
    fn cost_chunk(&self, prep: &Prepared, start: usize, chunk: &[[f64; 3]]) -> f64 {
        let mut sums = [0.0; LANES];
        let mut at = 0;
        while at < chunk.len() {
            let (readings, used) = group(chunk, at);
            let t = self.model.to_basis_lanes(&readings);
            let mag = prep.magnitude_lanes::<0>(&t, None);
            let (r, w) = self.residual_lanes(start + at, &mag, used);
            for l in 0..LANES {
                sums[l] += w[l] * r[l] * r[l];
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
    unsafe fn cost_chunk_avx(&self, prep: &Prepared, start: usize, chunk: &[[f64; 3]]) -> f64 {
        self.cost_chunk(prep, start, chunk)
    }

    /// Residuals `|B'| - F_k / f_scale` and weights of the samples from `k`
    /// on, with zeros in the lanes past `used`.
    #[inline(always)]
    fn residual_lanes(&self, k: usize, mag: &Lanes, used: usize) -> (Lanes, Lanes) {
        let inv_fs = 1.0 / self.model.basis.f_scale;
        let mut r = [0.0; LANES];
        let mut w = [0.0; LANES];
        for l in 0..used {
            r[l] = mag[l] - self.f[k + l] * inv_fs;
            w[l] = self.weights.map_or(1.0, |w| w[k + l]);
        }
        (r, w)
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
        let prep = self.model.prepare(p);
        // One instance per parameter count a model can have (4 to
        // MAX_PARAMS), so that every count runs the unrolled kernel.
        macro_rules! by_count {
            ($($k:literal)*) => {
                match prep.n_params() {
                    $($k => self.normal_equations_fixed::<$k>(&prep),)*
                    _ => self.normal_equations_fixed::<MAX_PARAMS>(&prep),
                }
            };
        }
        by_count!(4 6 7 8 9 10 11 12 13 14 15 16 17)
    }

    fn cost(&self, p: &[f64]) -> f64 {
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
                        self.cost_chunk_avx(&prep, start, chunk)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("AVX is only detected on x86_64")
                } else {
                    self.cost_chunk(&prep, start, chunk)
                };
            },
            |a, b| *a += b,
        )
    }
}

/// Options of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// The model to fit.
    pub model: ModelSpec,
    /// Levenberg–Marquardt options.
    pub lm: LmOptions,
    /// Above [`WARM_START_ABOVE`] samples, start from a fit on a
    /// subsample (see [`fit_weighted_with_progress`]); `false` runs the
    /// whole continuation on all samples whatever their number.
    pub warm_start: bool,
}

impl FitOptions {
    /// Default LM options for `model`.
    pub fn new(model: ModelSpec) -> Self {
        FitOptions {
            model,
            lm: LmOptions::default(),
            warm_start: true,
        }
    }
}

/// One stage of a fit: the linear start or one LM refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage {
    /// Model of the stage (`ellipsoid` for the linear start).
    pub model: String,
    /// Samples the stage was fitted on: all of them, or the subsample of a
    /// warm start (see [`fit_weighted_with_progress`]). 0 in files written
    /// before fluxcal recorded it.
    #[serde(default)]
    pub samples: usize,
    /// In-sample RMS after the stage (eq. 8) on its samples, reference units.
    pub rms: f64,
    /// LM iterations of the stage (0 for the linear start).
    pub iterations: usize,
    /// Why the stage stopped.
    pub termination: Option<Termination>,
}

/// The result of [`fit`], returned whether or not LM converged.
#[derive(Debug, Clone)]
pub struct FitReport {
    /// The fitted model.
    pub model: ModelSpec,
    /// Fitted parameters, paper units (Table I layout).
    pub params: Params,
    /// Number of samples.
    pub n: usize,
    /// RMS of `|m| - F` before calibration (eq. 8), reference units.
    pub rms_before: f64,
    /// RMS of `|B(m)| - F` after calibration (eq. 8), reference units: the
    /// last stage's RMS, from its LM cost in the fit's basis when
    /// unweighted; [`metrics::rms_after`] of `params` (what `eval` reports)
    /// agrees to rounding.
    pub rms_after: f64,
    /// Why the final LM stage stopped.
    pub termination: Termination,
    /// LM iterations over all stages, a warm start's subsample stages
    /// included.
    pub iterations: usize,
    /// The linear start and each LM stage, in order.
    pub stages: Vec<Stage>,
    /// Parameter names, in the order of `std_errors` and `covariance`.
    pub param_names: Vec<String>,
    /// Standard errors in paper units (k in (input unit)^-n, angles in
    /// degrees, offsets in input units): `√diag(G (JᵀJ)⁻¹ Gᵀ σ²)` with
    /// `σ² = Σr²/(N - P)`. `None` when N = P or `JᵀJ` is singular.
    pub std_errors: Option<Vec<f64>>,
    /// Covariance in paper units, row-major P × P (see `std_errors`).
    pub covariance: Option<Vec<f64>>,
    /// The basis the fit worked in.
    pub basis: Basis,
    /// The internal parameters at the optimum (in `basis`).
    pub internal: Vec<f64>,
    /// Spread of the field directions before and after calibration,
    /// measured on a [`subsample`] of at most [`COLLAPSE_SAMPLES`].
    pub directions: DirectionSpread,
}

/// How the field directions spread over the sphere before calibration
/// (`(m - c)/|m - c|` about the linear start's centre `c`, which a
/// degenerate fit cannot move) and after (`B/|B|`): the mean
/// resultant length `R = |mean of the unit vectors|`, 0 for directions all
/// round the sphere, 1 for a single direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DirectionSpread {
    /// `R` of the raw directions about the linear start's centre.
    pub raw: f64,
    /// `R` of the calibrated directions.
    pub calibrated: f64,
}

impl DirectionSpread {
    /// Measures `R` of the readings `m` about `center`, and after `params`.
    pub fn measure(params: &Params, center: [f64; 3], m: &[[f64; 3]]) -> DirectionSpread {
        let ap = params.applier();
        let e = center;
        let unit = |v: [f64; 3]| {
            let n = crate::model::norm(v);
            if n > 0.0 {
                v.map(|x| x / n)
            } else {
                [0.0; 3]
            }
        };
        let sums = chunked(
            m,
            || [0.0; 6],
            |acc, _, chunk| {
                for x in chunk {
                    let r = unit([x[0] - e[0], x[1] - e[1], x[2] - e[2]]);
                    let c = unit(ap.apply(*x));
                    for i in 0..3 {
                        acc[i] += r[i];
                        acc[3 + i] += c[i];
                    }
                }
            },
            |a, b| (0..6).for_each(|i| a[i] += b[i]),
        );
        let n = m.len().max(1) as f64;
        DirectionSpread {
            raw: crate::model::norm([sums[0], sums[1], sums[2]]) / n,
            calibrated: crate::model::norm([sums[3], sums[4], sums[5]]) / n,
        }
    }

    /// Whether the calibration has collapsed the directions: their
    /// dispersion `1 - R` shrank more than five-fold. A real calibration
    /// turns directions by a few degrees at most; a collapse is the
    /// degenerate optimum of data from few orientations, where polynomial
    /// scale factors nearly cancel `m - e` and map every reading close to
    /// one vector of magnitude `F` — a tiny RMS that means nothing.
    pub fn collapsed(&self) -> bool {
        1.0 - self.calibrated < 0.2 * (1.0 - self.raw)
    }
}

impl FitReport {
    /// Correlation matrix (row-major), from the covariance.
    pub fn correlation(&self) -> Option<Vec<f64>> {
        let c = self.covariance.as_ref()?;
        let n = self.param_names.len();
        Some(
            (0..n * n)
                .map(|ij| {
                    let (i, j) = (ij / n, ij % n);
                    let d = (c[i * n + i] * c[j * n + j]).sqrt();
                    if d > 0.0 {
                        c[ij] / d
                    } else {
                        0.0
                    }
                })
                .collect(),
        )
    }
}

/// Checks the inputs of a fit: matching lengths, at least as many samples
/// as parameters, finite readings, positive references, magnitudes in the
/// supported range.
pub fn check_inputs(
    m: &[[f64; 3]],
    f: &[f64],
    spec: &ModelSpec,
    weights: Option<&[f64]>,
) -> Result<()> {
    scan_inputs(m, f, spec, weights).map(|_| ())
}

/// Sums over the samples that the checks of [`check_inputs`] pass over
/// anyway, so that a fit needs no extra pass for them.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sums {
    /// `Σ m`.
    m: [f64; 3],
    /// `Σ |m|²`.
    m2: f64,
    /// `Σ F²`.
    f2: f64,
    /// `Σ (|m| - F)²`, summed as [`metrics::rms_before`] sums it.
    before: f64,
}

impl Sums {
    /// [`basis_from_start`] from the sums: `Σ|m - e|² = Σ|m|² - 2 e·Σm + N|e|²`.
    /// `None` where cancellation leaves no positive radius (offsets far
    /// beyond the spread of the readings), for the caller to take the pass.
    fn basis(&self, n: usize, start: &Params) -> Option<Basis> {
        let e = start.offset;
        let nf = n as f64;
        let dot = e[0] * self.m[0] + e[1] * self.m[1] + e[2] * self.m[2];
        let r2 = (self.m2 - 2.0 * dot + nf * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2])) / nf;
        // Below a millionth of Σ|m|²/N the subtraction has lost the digits.
        (r2.is_finite() && r2 > 1e-6 * self.m2 / nf).then(|| Basis {
            center: e,
            radius: r2.sqrt(),
            f_scale: (self.f2 / nf).sqrt(),
        })
    }
}

/// [`check_inputs`], returning the [`Sums`] of its pass.
pub(crate) fn scan_inputs(
    m: &[[f64; 3]],
    f: &[f64],
    spec: &ModelSpec,
    weights: Option<&[f64]>,
) -> Result<Sums> {
    spec.validate()?;
    if m.len() != f.len() || weights.is_some_and(|w| w.len() != m.len()) {
        return Err(Error::InvalidOption(format!(
            "{} readings but {} reference values{}",
            m.len(),
            f.len(),
            weights
                .map(|w| format!(" and {} weights", w.len()))
                .unwrap_or_default()
        )));
    }
    if m.len() < spec.n_params() {
        return Err(Error::TooFewSamples {
            samples: m.len(),
            params: spec.n_params(),
            model: spec.to_string(),
        });
    }
    // One parallel pass for every check (at 10^7 samples separate scans are
    // a noticeable part of a fit): per chunk the first non-finite reading,
    // the first reference that is not a positive number, the largest
    // |component| and the range of the reference (used only when every
    // sample is good).
    let good_m = |x: &[f64; 3]| x[0].is_finite() & x[1].is_finite() & x[2].is_finite();
    let good_f = |v: f64| v.is_finite() & (v > 0.0);
    #[derive(Clone, Copy)]
    struct Scan {
        bad_m: Option<usize>,
        bad_f: Option<usize>,
        largest: f64,
        f_lo: f64,
        f_hi: f64,
        sums: Sums,
    }
    let scan = chunked(
        m,
        || Scan {
            bad_m: None,
            bad_f: None,
            largest: 0.0,
            f_lo: f64::INFINITY,
            f_hi: 0.0,
            sums: Sums {
                m: [0.0; 3],
                m2: 0.0,
                f2: 0.0,
                before: 0.0,
            },
        },
        |s, start, chunk| {
            let fc = &f[start..start + chunk.len()];
            // Without branches (so the loop is straight-line code); the
            // figures of a chunk with a bad value are not used, only where
            // its first bad value is, found below.
            let mut good = true;
            for (x, &v) in chunk.iter().zip(fc) {
                good &= good_m(x) & good_f(v);
                s.largest = s.largest.max(x[0].abs().max(x[1].abs()).max(x[2].abs()));
                s.f_lo = s.f_lo.min(v);
                s.f_hi = s.f_hi.max(v);
                let t = &mut s.sums;
                for i in 0..3 {
                    t.m[i] += x[i];
                }
                t.m2 += x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
                t.f2 += v * v;
                t.before += (crate::model::norm(*x) - v).powi(2);
            }
            if !good {
                let bad_m = chunk.iter().position(|x| !good_m(x));
                let bad_f = fc.iter().position(|&v| !good_f(v));
                s.bad_m = s.bad_m.or(bad_m.map(|j| start + j));
                s.bad_f = s.bad_f.or(bad_f.map(|j| start + j));
            }
        },
        |a, b| {
            a.bad_m = a.bad_m.or(b.bad_m);
            a.bad_f = a.bad_f.or(b.bad_f);
            a.largest = a.largest.max(b.largest);
            a.f_lo = a.f_lo.min(b.f_lo);
            a.f_hi = a.f_hi.max(b.f_hi);
            for i in 0..3 {
                a.sums.m[i] += b.sums.m[i];
            }
            a.sums.m2 += b.sums.m2;
            a.sums.f2 += b.sums.f2;
            a.sums.before += b.sums.before;
        },
    );
    if let Some(k) = scan.bad_m {
        return Err(Error::InvalidOption(format!("reading {k} is not finite")));
    }
    if let Some(k) = scan.bad_f {
        return Err(Error::InvalidOption(format!(
            "reference value {k} is {}: the field magnitude must be a positive number",
            f[k]
        )));
    }
    // Eq. 7's cubic terms, the linear start's sums of squares and the
    // conversion of k[i][n] to (input unit)^-n raise magnitudes to powers up
    // to 4: within these bounds they stay far inside f64's 1e±308, outside
    // them the arithmetic overflows or underflows and the fit is meaningless.
    let Scan {
        largest,
        f_lo,
        f_hi,
        sums,
        ..
    } = scan;
    let out_of_range = |v: f64| !(MIN_MAGNITUDE..=MAX_MAGNITUDE).contains(&v);
    if out_of_range(largest) || out_of_range(f_lo) || out_of_range(f_hi) {
        return Err(Error::OutOfRange(format!(
            "the readings reach {largest:e} and the reference lies in [{f_lo:e}, {f_hi:e}]: \
             fluxcal fits magnitudes between {MIN_MAGNITUDE:e} and {MAX_MAGNITUDE:e}; \
             express the data in another unit"
        )));
    }
    Ok(sums)
}

/// Smallest reading or reference magnitude [`fit`] accepts (see `check_inputs`).
pub const MIN_MAGNITUDE: f64 = 1e-50;
/// Largest reading or reference magnitude [`fit`] accepts.
pub const MAX_MAGNITUDE: f64 = 1e50;

/// The basis for a linear start: centre at its offsets, radius the RMS of
/// `|m - e|`, reference scale the RMS of `F`.
pub fn basis_from_start(m: &[[f64; 3]], f: &[f64], start: &Params) -> Basis {
    let e = start.offset;
    let n = m.len() as f64;
    let r2 = chunked(
        m,
        || 0.0,
        |acc, _, c| {
            for x in c {
                *acc += (x[0] - e[0]).powi(2) + (x[1] - e[1]).powi(2) + (x[2] - e[2]).powi(2);
            }
        },
        |a, b| *a += b,
    );
    let f2: f64 = f.iter().map(|v| v * v).sum();
    Basis {
        center: e,
        radius: (r2 / n).sqrt(),
        f_scale: (f2 / n).sqrt(),
    }
}

/// Fits a calibration to readings `m` (input units) and reference magnitudes
/// `f` (reference units).
pub fn fit(m: &[[f64; 3]], f: &[f64], options: &FitOptions) -> Result<FitReport> {
    fit_weighted(m, f, None, options)
}

/// [`fit`] with per-sample weights (e.g. from a robust reweighting).
pub fn fit_weighted(
    m: &[[f64; 3]],
    f: &[f64],
    weights: Option<&[f64]>,
    options: &FitOptions,
) -> Result<FitReport> {
    fit_weighted_with_progress(m, f, weights, options, &mut |_| {})
}

/// Where a fit is, for a progress display: sent at every LM iteration of
/// every stage by [`fit_weighted_with_progress`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitProgress {
    /// The model of the current continuation stage.
    pub stage: ModelSpec,
    /// Samples the stage is fitted on (fewer than the fit's in a warm start).
    pub samples: usize,
    /// Iteration within the stage (1-based).
    pub iteration: usize,
    /// Eq. 8 RMS at the current point, reference units (weighted when the
    /// fit is).
    pub rms: f64,
}

/// Samples on which [`FitReport::directions`] is measured, at most (every
/// k-th sample above).
pub const COLLAPSE_SAMPLES: usize = 20_000;

/// Fits above this many samples start from a warm start on a subsample
/// of about [`WARM_START_SAMPLES`] (see [`fit_weighted_with_progress`]).
pub const WARM_START_ABOVE: usize = 4 * WARM_START_SAMPLES;

/// Size of the subsample of a warm start. Its optimum lies within about
/// one of its own standard errors of the all-sample optimum (relative
/// excess cost on all samples ≈ P / 10 000 ≤ 2e-3), where the quadratic
/// model of the cost holds and one Gauss–Newton step reaches the optimum;
/// and the whole continuation on it costs about one pass over 10^5 samples.
pub const WARM_START_SAMPLES: usize = 10_000;

/// [`fit_weighted`], calling `progress` at every LM iteration (see
/// [`FitProgress`]). The callback only observes: the result is the same.
///
/// Up to [`WARM_START_ABOVE`] samples the fit is the continuation of the
/// module documentation on all samples. Above, the ellipsoid and the whole
/// continuation run first on one sample in each run of `s = ⌈N / 10 000⌉`
/// (a [`subsample`] of about [`WARM_START_SAMPLES`]), and one LM stage runs on all N
/// samples: the requested model from the subsample's optimum, when that
/// fits all samples better than the subsample's optimum of the order-0
/// model of the structure (e.g. `linear`; one cost pass tells). LM only
/// accepts steps that lower the cost, so the result is then better than
/// that order-0 model on all samples. Otherwise (a subsample unlike the
/// rest) the order-0 model is refined on all samples first and the
/// requested model starts from its optimum, so the result is never worse
/// than the all-sample order-0 fit. The all-sample stage starts within
/// about 10–20 of its standard errors of the optimum and needs two
/// normal-equations passes over the data (plus the cost pass), instead of
/// about twelve for the four stages from the ellipsoid.
/// [`FitReport::stages`] lists the subsample stages with their sample count.
pub fn fit_weighted_with_progress(
    m: &[[f64; 3]],
    f: &[f64],
    weights: Option<&[f64]>,
    options: &FitOptions,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<FitReport> {
    let sums = scan_inputs(m, f, &options.model, weights)?;
    fit_scanned((m, f, weights), options, &sums, progress)
}

/// [`fit_weighted_with_progress`] after [`scan_inputs`] (for callers that
/// must check the inputs before they fit, such as
/// [`crate::select::calibrate`], without a second pass).
pub(crate) fn fit_scanned(
    (m, f, weights): Data<'_>,
    options: &FitOptions,
    sums: &Sums,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<FitReport> {
    let spec = options.model;
    options.lm.validate()?;
    // A subsample that cannot be fitted (e.g. all of its samples from few
    // orientations), or a warm result that is not a usable calibration,
    // leaves the exact path to decide.
    let warm = (options.warm_start && m.len() > WARM_START_ABOVE)
        .then(|| warm_started((m, f, weights), sums, options, progress).ok())
        .flatten()
        .filter(|s| s.model.to_params(&s.p).validate().is_ok());
    let solved = match warm {
        Some(s) => s,
        None => from_ellipsoid((m, f, weights), options, progress)?,
    };
    let Solved {
        basis,
        ellipsoid_center,
        order0: _,
        model: current,
        p,
        last,
        stages,
    } = solved;
    let params = current.to_params(&p);
    // A result that cannot be written or applied is a failure, not a fit.
    params
        .validate()
        .map_err(|e| Error::Numerical(format!("the fit did not give usable parameters: {e}")))?;
    let (std_errors, covariance) = covariance(&current, &last, m.len()).unzip();
    // The collapse test compares dispersions of a few tenths to a factor
    // of five: a subsample of at most COLLAPSE_SAMPLES spanning the data
    // measures them to about 1/√20 000 = 0.007.
    let spread_of = subsample(m, COLLAPSE_SAMPLES);
    let directions = DirectionSpread::measure(&params, ellipsoid_center, &spread_of);
    Ok(FitReport {
        model: spec,
        n: m.len(),
        // Eq. 8 of the raw magnitudes, from the checks' pass.
        rms_before: if m.len() < 2 {
            f64::NAN
        } else {
            (sums.before / (m.len() - 1) as f64).sqrt()
        },
        // The last stage's eq. 8 RMS on all samples: from the LM cost when
        // unweighted, otherwise computed (see `lm_stage`).
        rms_after: stages.last().expect("a fit has stages").rms,
        termination: last.termination,
        iterations: stages.iter().map(|s| s.iterations).sum(),
        stages,
        param_names: spec.param_names(),
        std_errors,
        covariance,
        basis,
        internal: p,
        directions,
        params,
    })
}

/// The optimum of a fit before its report: the basis, the final model, its
/// internal parameters, the last LM report (for the covariance), the
/// stages that led there and the optimum of the continuation's order-0
/// stage (in a warm start, the subsample's: the centre of the all-sample
/// basis).
struct Solved {
    basis: Basis,
    /// The ellipsoid's centre (of the subsample in a warm start): the
    /// centre of the raw directions in [`DirectionSpread`], which LM
    /// stages cannot drag along a poorly determined direction.
    ellipsoid_center: [f64; 3],
    order0: Params,
    model: BasisModel,
    p: Vec<f64>,
    last: LmReport,
    stages: Vec<Stage>,
}

/// Readings, references and optional weights of a fit.
pub(crate) type Data<'a> = (&'a [[f64; 3]], &'a [f64], Option<&'a [f64]>);

/// Where an LM stage starts: a point, or a point whose normal equations
/// are already known.
enum Start {
    At(Vec<f64>),
    Known(Vec<f64>, NormalEquations),
}

/// One LM stage of `model` on `(m, f, weights)` from `start`, and its
/// [`Stage`] entry.
fn lm_stage(
    model: BasisModel,
    (m, f, weights): Data<'_>,
    start: Start,
    lm: &LmOptions,
    progress: &mut dyn FnMut(&FitProgress),
) -> (LmReport, Stage) {
    let problem = ScalarProblem {
        model,
        m,
        f,
        weights,
    };
    let dof = (m.len() - 1) as f64;
    let basis = model.basis;
    let mut on_iteration = |iteration, cost: f64| {
        progress(&FitProgress {
            stage: model.spec,
            samples: m.len(),
            iteration,
            rms: basis.f_scale * (cost / dof).sqrt(),
        })
    };
    let report = match start {
        Start::At(p0) => levenberg_marquardt_with_progress(&problem, &p0, lm, &mut on_iteration),
        Start::Known(p0, ne) => lm_from(&problem, p0, ne, lm, &mut on_iteration),
    };
    // Unweighted, the LM cost is the stage's Σr² in basis units, so eq. 8
    // needs no extra pass: Σ(|B| - F)² = f_scale² Σ(|B'| - F/f_scale)².
    let rms = match weights {
        None if m.len() > 1 => basis.f_scale * (report.cost / dof).sqrt(),
        _ => metrics::rms_after(&model.to_params(&report.params), m, f),
    };
    let stage = Stage {
        model: model.spec.to_string(),
        samples: m.len(),
        rms,
        iterations: report.iterations,
        termination: Some(report.termination),
    };
    (report, stage)
}

/// The fit on all samples: the ellipsoid, then the continuation (order 0
/// of the structure, then orders 1, 2, 3 with each axis capped at its own
/// order, each from the previous optimum).
fn from_ellipsoid(
    data: Data<'_>,
    options: &FitOptions,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<Solved> {
    let (m, f, _) = data;
    let spec = options.model;
    let (_, start) = quadric::fit_ellipsoid(m, f)?;
    let basis = basis_from_start(m, f, &start);
    let mut stages = vec![Stage {
        model: "ellipsoid".into(),
        samples: m.len(),
        rms: metrics::rms_after(&start, m, f),
        iterations: 0,
        termination: None,
    }];
    let max_order = spec.orders.iter().copied().max().unwrap_or(0);
    let mut current = BasisModel {
        spec: spec.capped(0),
        basis,
    };
    let mut p = current.from_params(&start);
    let mut last = None;
    let mut order0 = None;
    for order in 0..=max_order {
        let stage_spec = spec.capped(order);
        if order > 0 && stage_spec == current.spec {
            continue;
        }
        let next = BasisModel {
            spec: stage_spec,
            basis,
        };
        p = next.from_params(&current.to_params(&p));
        current = next;
        let (report, stage) = lm_stage(current, data, Start::At(p.clone()), &options.lm, progress);
        p = report.params.clone();
        stages.push(stage);
        last = Some(report);
        order0.get_or_insert_with(|| current.to_params(&p));
    }
    Ok(Solved {
        basis,
        ellipsoid_center: start.offset,
        order0: order0.expect("at least one LM stage runs"),
        model: current,
        p,
        last: last.expect("at least one LM stage runs"),
        stages,
    })
}

/// The warm-started fit of [`fit_weighted_with_progress`] for large N.
fn warm_started(
    data: Data<'_>,
    sums: &Sums,
    options: &FitOptions,
    progress: &mut dyn FnMut(&FitProgress),
) -> Result<Solved> {
    let (m, f, weights) = data;
    let spec = options.model;
    let idx: Vec<usize> = subsample_indices(m.len(), WARM_START_SAMPLES).collect();
    let sub_m: Vec<[f64; 3]> = idx.iter().map(|&i| m[i]).collect();
    let sub_f: Vec<f64> = idx.iter().map(|&i| f[i]).collect();
    let sub_w = weights.map(|w| idx.iter().map(|&i| w[i]).collect::<Vec<f64>>());
    let warm = from_ellipsoid((&sub_m, &sub_f, sub_w.as_deref()), options, progress)?;
    let warm_params = warm.model.to_params(&warm.p);
    let mut stages = warm.stages;

    // Centred on the subsample's order-0 offsets; radius and reference
    // scale from all samples.
    let basis = sums
        .basis(m.len(), &warm.order0)
        .unwrap_or_else(|| basis_from_start(m, f, &warm.order0));
    let lm = LmOptions {
        initial_damping: options.lm.initial_damping.min(WARM_DAMPING),
        trial_normal_equations: true,
        se_tol: options.lm.se_tol.max(WARM_SE_TOL),
        ..options.lm
    };
    let order0 = BasisModel {
        spec: spec.capped(0),
        basis,
    };
    let p_order0 = order0.from_params(&warm.order0);
    let order0_problem = ScalarProblem {
        model: order0,
        m,
        f,
        weights,
    };
    let solved = |model: BasisModel, last: LmReport, stages| Solved {
        basis,
        ellipsoid_center: warm.ellipsoid_center,
        order0: warm.order0.clone(),
        model,
        p: last.params.clone(),
        last,
        stages,
    };
    if spec != order0.spec {
        let target = BasisModel { spec, basis };
        let problem = ScalarProblem {
            model: target,
            m,
            f,
            weights,
        };
        // Usually the subsample's optimum of the requested model fits all
        // samples better than its order-0 optimum: LM starts there with the
        // normal equations of that pass, and the order-0 model costs one
        // cheaper pass, not a stage of its own.
        let from_warm = target.from_params(&warm_params);
        let warm_ne = problem.normal_equations(&from_warm);
        if warm_ne.ssr < order0_problem.cost(&p_order0) {
            let (last, stage) = lm_stage(
                target,
                data,
                Start::Known(from_warm, warm_ne),
                &lm,
                progress,
            );
            stages.push(stage);
            return Ok(solved(target, last, stages));
        }
        // Otherwise (a subsample unlike the rest of the data) the order-0
        // model is refined on all samples first, and the requested model
        // starts from its optimum: LM never raises the cost, so that
        // optimum is below the subsample's order-0 cost, itself at most the
        // warm start's.
        let (base, stage) = lm_stage(order0, data, Start::At(p_order0), &lm, progress);
        stages.push(stage);
        let start = Start::At(target.from_params(&order0.to_params(&base.params)));
        let (last, stage) = lm_stage(target, data, start, &lm, progress);
        stages.push(stage);
        return Ok(solved(target, last, stages));
    }
    let (last, stage) = lm_stage(order0, data, Start::At(p_order0), &lm, progress);
    stages.push(stage);
    Ok(solved(order0, last, stages))
}

/// Covariance `G (JᵀJ)⁻¹ Gᵀ σ²` in paper units and its standard errors.
fn covariance(model: &BasisModel, lm: &LmReport, n_samples: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = lm.normal.n;
    if n_samples <= n {
        return None;
    }
    let sigma2 = lm.cost / (n_samples - n) as f64;
    let jtj = DMatrix::from_row_slice(n, n, &lm.normal.jtj);
    // Equilibrate before inverting: the columns differ in size.
    let d = DVector::from_fn(n, |i, _| 1.0 / jtj[(i, i)].max(f64::MIN_POSITIVE).sqrt());
    let scaled = DMatrix::from_fn(n, n, |i, j| jtj[(i, j)] * d[i] * d[j]);
    let inv = nalgebra::linalg::Cholesky::new(scaled)?.inverse();
    let cov_int = DMatrix::from_fn(n, n, |i, j| inv[(i, j)] * d[i] * d[j] * sigma2);
    let g = DMatrix::from_row_slice(n, n, &model.paper_jacobian());
    let cov = &g * cov_int * g.transpose();
    let se: Vec<f64> = (0..n).map(|i| cov[(i, i)].max(0.0).sqrt()).collect();
    let flat: Vec<f64> = (0..n)
        .flat_map(|i| (0..n).map(move |j| (i, j)))
        .map(|(i, j)| cov[(i, j)])
        .collect();
    Some((se, flat))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate::{self, random_fields, rng};

    /// `options`' fit without a warm start: the continuation on all samples.
    fn fit_exact(m: &[[f64; 3]], f: &[f64], w: Option<&[f64]>, options: &FitOptions) -> FitReport {
        let exact = FitOptions {
            warm_start: false,
            ..options.clone()
        };
        fit_weighted(m, f, w, &exact).unwrap()
    }

    /// The benchmark sensor with cubic terms 10^5 times larger (so that
    /// poly3 differs clearly from poly2), 1 nT noise.
    fn problem_data(n: usize) -> (simulate::Samples, Params) {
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
                    .normal_chunk::<MAX_PARAMS, false>(&prep, 0, m)
                    .reduce(n);
                // SAFETY: has_avx() was checked above.
                let avx = unsafe { problem.normal_chunk_avx::<MAX_PARAMS>(&prep, 0, m) }.reduce(n);
                assert_eq!(portable, avx, "{spec}, {len} samples");
            }
            let portable = problem
                .normal_chunk::<MAX_PARAMS, false>(&prep, 0, &s.m)
                .reduce(n);
            let c0 = problem.cost_chunk(&prep, 0, &s.m);
            // SAFETY: as above.
            let c1 = unsafe { problem.cost_chunk_avx(&prep, 0, &s.m) };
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

    /// A fit gives the same bits with one thread and with two: the chunks
    /// and the order of the reduction do not depend on the threads.
    #[test]
    fn fit_is_bit_identical_for_one_and_two_threads() {
        let (s, _) = problem_data(3 * crate::accumulate::CHUNK + 123);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| fit(&s.m, &s.f, &FitOptions::new(ModelSpec::poly(3).unwrap())))
                .unwrap()
        };
        let (a, b) = (run(1), run(2));
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.internal), bits(&b.internal));
        assert_eq!(a.params, b.params);
        assert_eq!(a.rms_after.to_bits(), b.rms_after.to_bits());
        assert_eq!(a.stages, b.stages);
        assert_eq!(a.covariance, b.covariance);
        assert_eq!(a.iterations, b.iterations);
    }

    /// Above `WARM_START_ABOVE` samples the warm-started fit reaches the
    /// optimum of the continuation on all samples: the same RMS to 1e-10
    /// and every parameter within 1e-2 of its standard error (its
    /// all-sample stage stops within `WARM_SE_TOL` = 5e-3); its result is
    /// below the linear fit's; and it is the same bits on one thread and
    /// on two.
    #[test]
    fn warm_start_reaches_the_optimum_of_the_full_continuation() {
        let n = WARM_START_ABOVE + 20_011;
        let (s, _) = problem_data(n);
        let spec = ModelSpec::poly(3).unwrap();
        let warm = fit(&s.m, &s.f, &FitOptions::new(spec)).unwrap();
        let exact = fit_exact(&s.m, &s.f, None, &FitOptions::new(spec));
        assert!(exact.stages.iter().all(|st| st.samples == n));
        let sub = n.div_ceil(n.div_ceil(WARM_START_SAMPLES));
        let samples: Vec<usize> = warm.stages.iter().map(|st| st.samples).collect();
        assert_eq!(samples, [sub, sub, sub, sub, sub, n], "{:?}", warm.stages);
        assert!(warm.termination.converged() && exact.termination.converged());
        let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
        assert!(rel < 1e-10, "{} vs {}", warm.rms_after, exact.rms_after);
        let se = exact.std_errors.as_ref().unwrap();
        // In the order of `param_names` for the full structure.
        let flat = |p: &Params| {
            let mut v: Vec<f64> = p.k.concat();
            v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
            v.extend(p.offset);
            v
        };
        let (a, b) = (flat(&warm.params), flat(&exact.params));
        for (i, name) in exact.param_names.iter().enumerate() {
            assert!(
                (a[i] - b[i]).abs() <= 2.0 * WARM_SE_TOL * se[i],
                "{name}: {} vs {} (se {})",
                a[i],
                b[i],
                se[i]
            );
        }
        let linear = fit(&s.m, &s.f, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
        assert_eq!(linear.stages.last().unwrap().samples, n);
        assert!(warm.rms_after < linear.rms_after);
        // The raw directions are measured about the ellipsoid's centre in
        // both paths (the subsample's in the warm one).
        assert!((warm.directions.raw - exact.directions.raw).abs() < 0.01);
        assert!((warm.directions.calibrated - exact.directions.calibrated).abs() < 0.01);

        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| fit(&s.m, &s.f, &FitOptions::new(spec)))
            .unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&one.internal), bits(&warm.internal));
        assert_eq!(one.stages, warm.stages);
        assert_eq!(one.covariance, warm.covariance);
    }

    /// A subsample that is not like the rest of the data (its rows from
    /// another sensor state): its poly3 optimum fits all samples worse than
    /// its linear one, so linear is refined on all samples first, and the
    /// fit still reaches the optimum of the exact path.
    #[test]
    fn an_unrepresentative_subsample_falls_back_to_the_all_sample_linear_stage() {
        let n = WARM_START_ABOVE + 20_011;
        let (mut s, _) = problem_data(n);
        for k in crate::accumulate::subsample_indices(n, WARM_START_SAMPLES) {
            // A strongly nonlinear x axis (up to 250 nT at 50 000 nT) on
            // the subsample only.
            let x = s.m[k][0];
            s.m[k][0] = x * (1.0 + 1e-7 * x);
        }
        let spec = ModelSpec::poly(3).unwrap();
        let warm = fit(&s.m, &s.f, &FitOptions::new(spec)).unwrap();
        let full: Vec<&str> = warm
            .stages
            .iter()
            .filter(|st| st.samples == n)
            .map(|st| st.model.as_str())
            .collect();
        assert_eq!(full, ["linear", "poly3"], "{:?}", warm.stages);
        let exact = fit_exact(&s.m, &s.f, None, &FitOptions::new(spec));
        assert!(warm.termination.converged());
        let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
        assert!(rel < 1e-9, "{} vs {}", warm.rms_after, exact.rms_after);
        let linear = fit(&s.m, &s.f, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
        assert!(warm.rms_after <= linear.rms_after);
    }

    /// The parameters of a (non-offset) fit in the order of its
    /// `param_names`: scale coefficients per axis, the angles when the
    /// structure has them, the offsets.
    fn paper_vector(r: &FitReport) -> Vec<f64> {
        let p = &r.params;
        let mut v: Vec<f64> = p.k.concat();
        if r.model.structure == crate::model::Structure::Full {
            v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
        }
        v.extend(p.offset);
        assert_eq!(v.len(), r.param_names.len());
        v
    }

    /// Above `WARM_START_ABOVE`, separate fits stay nested (each reaches its
    /// optimum), per-axis orders and the diag structure reach the optimum
    /// of the full continuation, and so does a weighted fit.
    #[test]
    fn warm_started_fits_are_nested_and_match_the_exact_path() {
        let n = WARM_START_ABOVE + 20_011;
        let (s, _) = problem_data(n);
        let mut last = f64::INFINITY;
        for name in ["linear", "poly1", "poly2", "poly3"] {
            let rep = fit(&s.m, &s.f, &FitOptions::new(name.parse().unwrap())).unwrap();
            assert_eq!(rep.stages.last().unwrap().samples, n);
            assert!(
                rep.rms_after <= last * (1.0 + 1e-12),
                "{name}: {} after {last}",
                rep.rms_after
            );
            last = rep.rms_after;
        }
        let weights: Vec<f64> = (0..n).map(|k| 0.5 + (k % 3) as f64).collect();
        for (spec, w) in [
            ("poly3,1,2", None),
            ("diag-poly2", None),
            ("poly3", Some(&weights[..])),
        ] {
            let options = FitOptions::new(spec.parse().unwrap());
            let warm = fit_weighted(&s.m, &s.f, w, &options).unwrap();
            let exact = fit_exact(&s.m, &s.f, w, &options);
            assert_ne!(
                warm.stages.len(),
                exact.stages.len(),
                "{spec}: warm start used"
            );
            // Weighted, the unweighted RMS reported is not the objective, so
            // stopping points within WARM_SE_TOL standard errors of each
            // other change it to first order, not second.
            // (3.0e-9 measured for the weighted case.)
            let tol = if w.is_some() { 1e-8 } else { 1e-9 };
            let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
            assert!(
                rel < tol,
                "{spec}: {} vs {}",
                warm.rms_after,
                exact.rms_after
            );
            let se = exact.std_errors.as_ref().unwrap();
            let (a, b) = (paper_vector(&warm), paper_vector(&exact));
            for i in 0..se.len() {
                assert!(
                    (a[i] - b[i]).abs() <= 2.0 * WARM_SE_TOL * se[i],
                    "{spec} {}: {} vs {} (se {})",
                    exact.param_names[i],
                    a[i],
                    b[i],
                    se[i]
                );
            }
        }
    }

    #[test]
    fn collapse_of_directions_is_detected() {
        let mut r = rng(3);
        let m = random_fields(500, 49_000.0, &mut r);
        let good = DirectionSpread::measure(&Params::identity(), [0.0; 3], &m);
        assert!(good.raw < 0.1 && (good.calibrated - good.raw).abs() < 1e-12);
        assert!(!good.collapsed());
        // Offsets far outside the readings: every calibrated vector points one way.
        let mut far = Params::identity();
        far.offset = [1e9, 0.0, 0.0];
        let bad = DirectionSpread::measure(&far, [0.0; 3], &m);
        assert!(bad.calibrated > 0.999, "{bad:?}");
        assert!(bad.collapsed());
    }
}
