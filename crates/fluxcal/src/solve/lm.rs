//! Levenberg–Marquardt over streamed normal equations, for any
//! [`Problem`] that can sum `JᵀJ`, `Jᵀr` and the cost over its samples.
//!
//! The solver never holds the Jacobian: each iteration asks the problem for
//! its normal equations (one pass over the samples) and solves the damped
//! system `(JᵀJ + λ diag(JᵀJ)) δ = -Jᵀr` by Cholesky; a step is accepted
//! only if it lowers the cost, so the cost never rises. The report says why
//! it stopped ([`Termination`]).

use crate::error::{Error, Result};
use crate::numeric::accumulate::NormalEquations;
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
                return Err(Error::option(
                    name,
                    format!("{name} must be a finite number >= 0, got {v}"),
                ));
            }
        }
        if self.max_iterations == 0 {
            return Err(Error::option(
                "max_iterations",
                "max_iterations must be at least 1",
            ));
        }
        // Damping grows by multiplication after a rejected step: from 0 it
        // would stay 0 and repeat the rejected step.
        if self.initial_damping <= 0.0 {
            return Err(Error::option(
                "initial_damping",
                format!("initial_damping must be > 0, got {}", self.initial_damping),
            ));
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
    /// [`crate::numeric::request_interrupt`] asked the solver to stop.
    Interrupted,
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
            Termination::Interrupted => "stopped: interrupted",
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
        ne.jtj[i * n + j]
            + if i == j && lambda != 0.0 {
                lambda * d[i]
            } else {
                0.0
            }
    });
    let chol = nalgebra::linalg::Cholesky::new(a)?;
    let x = chol.solve(&DVector::from_iterator(n, ne.jtr.iter().map(|v| -v)));
    x.iter()
        .all(|v| v.is_finite())
        .then(|| x.iter().copied().collect())
}

/// The undamped Gauss–Newton step `-(JᵀJ)⁻¹Jᵀr` of symmetrised normal
/// equations; `None` if `JᵀJ` is not positive definite.
pub(crate) fn gauss_newton_step(ne: &NormalEquations) -> Option<Vec<f64>> {
    damped_step(ne, &[], 0.0)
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
pub(crate) fn lm_from<P: Problem>(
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
        if crate::numeric::interrupted() {
            return finish(p, Termination::Interrupted, iterations, cost, ne);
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
