//! The calibration file and the code exported from it.

pub mod export;
mod file;
mod fit_json;

pub use file::{
    read_params, CalibrationFile, Dependence, FitSummary, InputLayout, Uncertainty, FORMAT,
    KNOWN_UNITS, VERSION, VERSION_COVARIATES,
};
pub use fit_json::FitJson;
