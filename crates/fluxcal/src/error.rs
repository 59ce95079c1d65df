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
        /// The option (API field) the message names, in backticks (e.g.
        /// `` `skip_lines` ``): a program shows its own name for it.
        option: Option<String>,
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
    /// The data cannot determine the model's parameters: each finding is
    /// one measure that says so (orientation coverage, conditioning).
    #[error("{}{}", model.as_ref().map(|m| format!("the data cannot determine model '{m}': ")).unwrap_or_default(), findings.join("; "))]
    PoorCoverage {
        /// The model concerned (`None` when no model can be fitted at all,
        /// e.g. identical readings).
        model: Option<String>,
        /// What the measures found, in words.
        findings: Vec<String>,
    },
    /// The fit maps every reading onto nearly one direction: a degenerate
    /// optimum of data that cover too few orientations, whatever its RMS.
    #[error("the {model} fit maps all {samples} readings onto nearly one direction (mean resultant length {raw:.3} before calibration, {calibrated:.4} after): a degenerate optimum of data that cover too few orientations, whatever its RMS; {}", if *polynomial { "use a model with fewer parameters (e.g. linear) or record more orientations" } else { "record more orientations" })]
    Collapsed {
        /// The model fitted.
        model: String,
        /// Number of samples fitted.
        samples: usize,
        /// Mean resultant length of the raw readings' directions.
        raw: f64,
        /// Mean resultant length of the calibrated directions.
        calibrated: f64,
        /// Whether the model has polynomial scale factors (a simpler model
        /// may then be determined).
        polynomial: bool,
    },
    /// Readings or reference magnitudes too large or too small to compute
    /// with in f64.
    #[error("{0}")]
    OutOfRange(String),
    /// A covariate's values cannot determine its drift terms (too small a
    /// span, too few distinct values, or changing only in step with the
    /// field direction, so the terms are collinear with others).
    #[error("the {covariate} column '{column}' cannot determine its drift terms: {reason}")]
    UndeterminedDrift {
        /// Which covariate (`temperature`, `time`).
        covariate: String,
        /// Its column in the input.
        column: String,
        /// Why, in words.
        reason: String,
    },
    /// An option of the library's API has an invalid value. `field` names
    /// the option's field (e.g. `reject_sigma` of
    /// [`RobustOptions`](crate::calibrate::robust::RobustOptions)).
    #[error("invalid option {field}: {message}")]
    InvalidOption {
        /// The field of the options (API name, not a command-line flag).
        field: String,
        /// What is wrong with its value.
        message: String,
    },
    /// An output is one of the inputs (the same file under any name, a
    /// hard link, standard input redirected from it): writing it would
    /// destroy the data.
    #[error("the output {output} is also an input{}: refusing to overwrite the data; choose another output path", if input == output { String::new() } else { format!(" ({input})") })]
    OutputIsInput {
        /// The output as given.
        output: String,
        /// The input it is, as given.
        input: String,
    },
    /// Two outputs of one command are the same file.
    #[error("the outputs {first} and {second} are the same file: one would overwrite the other; choose two different paths")]
    OutputsCollide {
        /// The first output as given.
        first: String,
        /// The second output as given.
        second: String,
    },
    /// Standard input (or output) is named twice (`-`): it can give only
    /// one input (receive only one output).
    #[error("{} is named twice (`-`); it can {} only one {}", if *output { "standard output" } else { "standard input" }, if *output { "receive" } else { "give" }, if *output { "output" } else { "input" })]
    StdioTwice {
        /// Whether it is standard output.
        output: bool,
    },
    /// Data given in memory cannot be used as given (mismatched lengths,
    /// non-finite readings, references that are not positive).
    #[error("{0}")]
    InvalidData(String),
    /// Options that contradict each other, or one that has no effect with
    /// the others (the message names them in backticks).
    #[error("{0}")]
    Options(String),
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

impl Error {
    /// An [`Error::InvalidOption`] for `field`.
    pub fn option(field: &str, message: impl Into<String>) -> Error {
        Error::InvalidOption {
            field: field.into(),
            message: message.into(),
        }
    }
}
