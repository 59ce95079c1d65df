//! The calibration: the scalar problem and its fit, robust fitting,
//! cross-validation, orientation coverage, model choice and standard errors.
//!
//! The files form a tree without import cycles, each using only those
//! below it (a test checks it): the problems (`problem`, `vector`'s
//! kernels), the input checks and geometry, the fit (options, starts,
//! stages, the drift stage), the estimators (`robust`, `uncertainty`), the
//! assessments (`crossval`, `coverage`, `extrapolation`) and, at the top,
//! model choice (`select`).

mod checks;
pub mod coverage;
pub mod crossval;
pub mod extrapolation;
pub mod fit;
mod geometry;
pub(crate) mod problem;
pub mod robust;
pub mod select;
pub mod uncertainty;
pub mod vector;

pub use fit::starts;
