//! The independent solver the fit tests compare against: the
//! `levenberg-marquardt` crate on a test's own residuals, with a
//! central-difference Jacobian. Included by the library's tests that use
//! it (tests/main.rs declares it once, with `#[macro_use]`), not by
//! `common/mod.rs`, which the CLI's tests share without these
//! dev-dependencies.

use nalgebra::{DMatrix, DVector};

/// The Jacobian of `residuals` at `x` by central differences, each
/// parameter stepped by `rel_step` times its magnitude (at least 1e-3).
pub fn central_jacobian(
    x: &DVector<f64>,
    rel_step: f64,
    residuals: impl Fn(&DVector<f64>) -> DVector<f64>,
) -> DMatrix<f64> {
    let n = x.len();
    let mut j: Option<DMatrix<f64>> = None;
    for c in 0..n {
        let h = rel_step * x[c].abs().max(1e-3);
        let mut xp = x.clone();
        xp[c] += h;
        let rp = residuals(&xp);
        xp[c] -= 2.0 * h;
        let rm = residuals(&xp);
        let j = j.get_or_insert_with(|| DMatrix::zeros(rp.len(), n));
        j.set_column(c, &((rp - rm) / (2.0 * h)));
    }
    j.unwrap_or_else(|| DMatrix::zeros(0, 0))
}

/// Implements `LeastSquaresProblem` for `$ty`, a struct holding the
/// parameters in a field `x: DVector<f64>` with a method
/// `residuals_at(&self, &DVector<f64>) -> DVector<f64>`, with the
/// [`central_jacobian`] of relative step `$step`.
macro_rules! least_squares_oracle {
    ($ty:ty, $step:expr) => {
        impl levenberg_marquardt::LeastSquaresProblem<f64, nalgebra::Dyn, nalgebra::Dyn> for $ty {
            type ResidualStorage = nalgebra::storage::Owned<f64, nalgebra::Dyn>;
            type JacobianStorage = nalgebra::storage::Owned<f64, nalgebra::Dyn, nalgebra::Dyn>;
            type ParameterStorage = nalgebra::storage::Owned<f64, nalgebra::Dyn>;
            fn set_params(&mut self, x: &nalgebra::DVector<f64>) {
                self.x.copy_from(x);
            }
            fn params(&self) -> nalgebra::DVector<f64> {
                self.x.clone()
            }
            fn residuals(&self) -> Option<nalgebra::DVector<f64>> {
                Some(self.residuals_at(&self.x))
            }
            fn jacobian(&self) -> Option<nalgebra::DMatrix<f64>> {
                Some(crate::oracle::central_jacobian(&self.x, $step, |x| {
                    self.residuals_at(x)
                }))
            }
        }
    };
}
