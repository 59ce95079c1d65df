//! fluxcal: scalar calibration of three-axis magnetometers.
//!
//! Implements the linear (9-parameter) and nonlinear (18-parameter, cubic
//! scale factors) calibration of Pang et al., "A New Calibration Method of
//! Three Axis Magnetometer With Nonlinearity Suppression", IEEE Trans. Magn.
//! 49(9), 2013. See [`model`] for the equations, [`quadric`] for the linear
//! start and [`fit`](mod@fit) for the refinement.
#![warn(missing_docs)]
// Loops over the three axes index several per-axis arrays at once.
#![allow(clippy::needless_range_loop)]

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;

pub mod accumulate;
pub mod coverage;
pub mod crossval;
pub mod error;
pub mod experiment;
pub mod export;
pub mod fit;
pub mod io;
pub mod merge;
pub mod metrics;
pub mod model;
pub mod plot;
pub mod prep;
pub mod quadric;
pub mod reference;
pub mod report;
pub mod robust;
pub mod select;
pub mod simulate;

pub use error::{Error, Result};
pub use fit::{fit, FitOptions, FitReport, LmOptions, Termination};
pub use model::{ModelSpec, Params, Structure};
