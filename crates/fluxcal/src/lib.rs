//! fluxcal: scalar calibration of three-axis magnetometers.
//!
//! Implements the linear (9-parameter) and nonlinear (18-parameter, cubic
//! scale factors) calibration of Pang et al., "A New Calibration Method of
//! Three Axis Magnetometer With Nonlinearity Suppression", IEEE Trans. Magn.
//! 49(9), 2013. See [`model`] for the equations, [`solve::quadric`] for the
//! linear start and [`calibrate::fit`] for the refinement.
//!
//! ```
//! use fluxcal::sim::simulate::{rng, synthesize_random};
//! use fluxcal::{calibrate, CalibrateOptions, ModelChoice, ModelSpec};
//!
//! // A simulated sensor rotated through 2000 orientations in 49 000 nT.
//! let truth = fluxcal::sim::simulate::mag3300_params();
//! let data = synthesize_random(&truth, 2000, 49_000.0, 1.0, &mut rng(7));
//! let options = CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3)?));
//! let cal = calibrate(&data, &options)?;
//! assert!(cal.report.rms_after < 2.0); // nT, paper eq. 8
//! # Ok::<(), fluxcal::Error>(())
//! ```
//!
//! The modules are layers, each using only those above it in this list
//! (a test checks it):
//!
//! - [`error`], [`finding`], [`numeric`]: the error type; the findings
//!   (warnings as data) every result carries; chunked parallel sums, lanes
//!   for the vectorised kernels, seeded random numbers.
//! - [`samples`]: the one sample container and its borrowed view.
//! - [`model`]: the models of the paper, their parameters and how they apply
//!   themselves; the RMS of eq. 8.
//! - [`solve`]: Levenberg–Marquardt over streamed normal equations; the
//!   algebraic quadric start.
//! - [`calibrate`](mod@calibrate): the scalar problem and its fit, robust fitting,
//!   cross-validation, coverage and model choice ([`calibrate()`] is the
//!   checked entry point a program needs).
//! - [`csv`]: CSV input, the fast path, streaming apply, atomic outputs,
//!   merging a scalar log into a vector log, averaging positions.
//! - [`format`](mod@format): the calibration file and the code exported from it.
//! - [`reference`](mod@reference): units and their plausibility; the
//!   geomagnetic field models, WMM (feature `wmm`) and IGRF-14.
//! - [`evaluate`](mod@evaluate): a calibration file on samples: its RMS and
//!   what its use there should warn of ([`Finding`]s).
//! - [`request`](mod@request): a fit's options as a front end gives them,
//!   checked together ([`FitRequest`]).
//! - [`report`]: plots and the HTML page (feature `report`).
//! - [`sim`]: simulated sensors and the paper's experiment (feature `sim`).
#![warn(missing_docs)]
// Loops over the three axes index several per-axis arrays at once.
#![allow(clippy::needless_range_loop)]

/// Declares an item `pub` but hidden from the documentation, for the
/// benches, fuzz targets and tests that reach it through [`internals`]
/// (always compiled, so that the tests link the one library the release
/// build made instead of a second one with a feature).
macro_rules! internal {
    ($(#[$meta:meta])* pub $($rest:tt)*) => {
        $(#[$meta])*
        #[doc(hidden)]
        pub $($rest)*
    };
}
pub(crate) use internal;

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../../../README.md")]
pub struct ReadmeDoctests;

/// The examples of the manual's library page, run as doctests too.
#[cfg(doctest)]
#[doc = include_str!("../../../docs/library.md")]
pub struct LibraryDocDoctests;

pub mod calibrate;
pub mod csv;
pub mod error;
pub mod evaluate;
pub mod finding;
pub mod format;
pub mod model;
pub mod numeric;
pub mod reference;
#[cfg(feature = "report")]
pub mod report;
pub mod request;
pub mod samples;
#[cfg(feature = "sim")]
pub mod sim;
pub mod solve;

/// Internals for the benches, fuzz targets and tests: not part of the
/// library's interface (hidden from its documentation), and may change.
#[doc(hidden)]
pub mod internals {
    pub use crate::calibrate::fit::covariates::fit_covariates;
    pub use crate::calibrate::fit::drift::fit_drift;
    pub use crate::calibrate::fit::options::{Data, WARM_START_ABOVE, WARM_START_SAMPLES};
    pub use crate::calibrate::fit::scalar::fit_weighted;
    pub use crate::calibrate::fit::starts::basis_from_start;
    pub use crate::calibrate::problem::drift::DriftProblem;
    pub use crate::calibrate::problem::scalar::ScalarProblem;
    pub use crate::solve::lm::Problem;
}

// What a program needs, at the root: the samples, the checked calibration
// and its options, the fit, the calibration file, reading, applying,
// exporting, reporting and simulating.
pub use calibrate::fit::{fit, FitOptions, FitProgress, FitReport};
pub use calibrate::robust::RobustOptions;
pub use calibrate::select::{calibrate, CalibrateOptions, Calibration, CvPolicy, ModelChoice};
pub use calibrate::uncertainty::SeMethod;
pub use csv::{apply, read_samples, ApplyOptions, ApplySummary, Columns, ReadOptions, Source};
pub use error::{Error, Result};
pub use evaluate::{evaluate, EvalOptions, Evaluation};
pub use finding::{Finding, FindingKind};
pub use format::export::{export, ExportOptions, Lang, Precision};
pub use format::CalibrationFile;
pub use model::covariate::{CovariateKind, CovariateSpec};
pub use model::{ModelSpec, Params, Structure};
#[cfg(feature = "report")]
pub use report::{build as build_report, Report, ReportInput};
pub use request::FitRequest;
pub use samples::{Column, Observer, SampleView, Samples, VectorReference};
#[cfg(feature = "sim")]
pub use sim::simulate::{record, record_coil, Bench, CoilOptions, RecordOptions, Strategy};
pub use solve::lm::{LmOptions, Termination};
