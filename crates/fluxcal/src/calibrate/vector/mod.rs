//! Calibration against a vector reference (docs/architecture.md §6): a coil facility
//! or a reference vector magnetometer gives the field vector `B_ref,k` of
//! every sample in the reference's frame. Then the rotation `R` from the
//! sensor's orthogonalised frame (the frame of `B` in paper eq. 2) to the
//! reference frame is observable too, and the fit minimises
//!
//! ```text
//! Σ_k |R B(m_k) - B_ref,k|²,    R = Rz(yaw) Ry(pitch) Rx(roll)
//! ```
//!
//! over the calibration (any [`ModelSpec`](crate::ModelSpec), with the covariate terms of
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

pub(crate) mod fit;
pub(crate) mod fused;
pub(crate) mod moments;
pub(crate) mod pass;
pub(crate) mod problem;
pub(crate) mod sinks;
#[cfg(test)]
mod tests;

pub use fit::{affine_fit, fit_vector, vector_start};
pub use problem::{VectorFit, VectorProblem, VectorRms, VectorSummary};
