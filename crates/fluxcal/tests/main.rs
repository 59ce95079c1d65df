//! The library integration tests, one module per file, in one test binary
//! (one link instead of one per file).

mod common;
#[macro_use]
#[path = "common/oracle.rs"]
mod oracle;

mod coil;
mod covariates;
mod drift_warm;
mod fit_recovery;
mod fuzz_regressions;
mod layers;
mod robust_cv_scale;
mod structured_errors;
mod vector;
