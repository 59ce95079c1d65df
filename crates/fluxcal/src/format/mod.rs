//! The calibration file and the code exported from it.

pub mod export;
mod file;
mod fit_json;
mod fitted;
mod layout;
mod validate;

pub use file::{
    read_params, CalibrationFile, Dependence, FitSummary, Uncertainty, FORMAT, VERSION,
    VERSION_COVARIATES,
};
pub use fit_json::FitJson;
pub use layout::InputLayout;
pub use validate::KNOWN_UNITS;
