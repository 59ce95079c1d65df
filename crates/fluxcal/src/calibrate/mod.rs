//! The calibration: the scalar problem and its fit, robust fitting,
//! cross-validation, orientation coverage, model choice and standard errors.

mod checks;
pub mod coverage;
pub mod crossval;
pub mod extrapolation;
pub mod fit;
mod problem;
pub mod robust;
pub mod select;
pub mod starts;
pub mod uncertainty;
pub mod vector;
