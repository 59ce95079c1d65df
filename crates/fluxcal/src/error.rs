//! Errors of the library. Every variant says what is wrong in words a user can
//! act on; the I/O variants name the file and, where it applies, the line.

use std::path::PathBuf;

/// Everything that can go wrong in fluxcal's library.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be opened, read or written.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The operating system's error (not marked as the source, so that
        /// error chains print it once).
        error: std::io::Error,
    },
    /// A data file has a problem at a given line (1-based line of the file,
    /// skipped preamble lines and the header included).
    #[error("{}{}{}: {message}", path.display(), if *line > 0 { format!(":{line}") } else { String::new() }, column.as_ref().map(|c| format!(": column '{c}'")).unwrap_or_default())]
    Data {
        /// The file concerned.
        path: PathBuf,
        /// 1-based line number (0 when the problem is with the whole file).
        line: u64,
        /// The column, where one is concerned.
        column: Option<String>,
        /// What is wrong.
        message: String,
    },
    /// A calibration file is not valid.
    #[error("{}: not a valid fluxcal calibration file: {message}", path.display())]
    CalibrationFile {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Fewer samples than the model has parameters.
    #[error("{samples} samples are fewer than the {params} parameters of model '{model}': record more orientations (several times as many samples as parameters for a trustworthy fit)")]
    TooFewSamples {
        /// Number of samples given.
        samples: usize,
        /// Number of parameters of the model.
        params: usize,
        /// Model name.
        model: String,
    },
    /// The data do not describe an ellipsoid (the linear start failed).
    #[error("the readings do not describe an ellipsoid ({0}); check that the columns are the three vector components and that the sensor was rotated through many orientations")]
    NotEllipsoid(String),
    /// The data cannot determine the model's parameters.
    #[error("{0}")]
    PoorCoverage(String),
    /// Readings or reference magnitudes too large or too small to compute
    /// with in f64.
    #[error("{0}")]
    OutOfRange(String),
    /// An option has an invalid value.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// A fit inside cross-validation failed.
    #[error("cross-validation fold {fold} of {folds} (fitted without {held_out} of the samples): {error}")]
    Fold {
        /// 1-based fold number.
        fold: usize,
        /// Number of folds.
        folds: usize,
        /// Samples held out in that fold.
        held_out: usize,
        /// What went wrong (not marked as the source, so that chains print it once).
        error: Box<Error>,
    },
    /// Drawing a plot failed.
    #[error("drawing the plot '{plot}' failed: {message}")]
    Plot {
        /// Which plot.
        plot: String,
        /// What went wrong.
        message: String,
    },
    /// A numerical failure (singular system, non-finite values).
    #[error("numerical failure: {0}")]
    Numerical(String),
}

/// Result type of the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;
