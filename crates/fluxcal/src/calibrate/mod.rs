//! The calibration: the scalar problem and its fit, robust fitting,
//! cross-validation, orientation coverage and model choice.

mod checks;
pub mod coverage;
pub mod crossval;
pub mod fit;
mod problem;
pub mod robust;
pub mod select;
pub mod starts;
pub mod vector;
