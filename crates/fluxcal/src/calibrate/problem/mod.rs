//! The scalar-calibration problem of paper eq. 7 for the generic solver:
//! residuals, the analytic Jacobian and the streamed normal equations, with
//! AVX kernels over lanes of samples where the CPU has them.

pub(crate) mod drift;
pub(crate) mod lanes;
pub(crate) mod scalar;
pub(crate) mod scores;
#[cfg(test)]
pub(crate) mod tests;
