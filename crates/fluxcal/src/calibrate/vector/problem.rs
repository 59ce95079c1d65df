//! The vector problem: the calibration and the rotation to the
//! reference's frame fitted to `B_ref`, its residuals and figures, and the
//! results of a vector fit.

use crate::calibrate::fit::options::FitReport;
use crate::model::alignment::{cross, derivative_axes, rotate, rotate_back, rotation, Alignment};
use crate::model::covariate::{DriftModel, MAX_COVARIATES};
use crate::model::{norm, Prepared};
use crate::numeric::accumulate::chunked;
use serde::{Deserialize, Serialize};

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

/// The result of `fit_vector`.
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
pub(crate) struct At<'p> {
    pub(crate) prep: Prepared,
    pub(crate) p: &'p [f64],
    pub(crate) rot: [[f64; 3]; 3],
    pub(crate) axes: [[f64; 3]; 3],
}

impl VectorProblem<'_> {
    /// Number of calibration (static and drift) parameters; the alignment
    /// angles follow them.
    pub fn n_calibration(&self) -> usize {
        self.model.n_params()
    }

    pub(crate) fn at<'p>(&self, p: &'p [f64]) -> At<'p> {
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
    pub(crate) fn values(&self, k: usize) -> [f64; MAX_COVARIATES] {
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
    pub(crate) fn sample(
        &self,
        at: &At<'_>,
        k: usize,
        jac: Option<&mut [[f64; 3]]>,
    ) -> ([f64; 3], [f64; 3]) {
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
    pub(crate) fn figures(&self, p: &[f64], f: &[f64]) -> [f64; 4] {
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
