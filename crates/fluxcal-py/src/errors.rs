//! Python exceptions of the package, one class per kind of library error,
//! all carrying the library's message.

use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

create_exception!(
    fluxcal,
    Error,
    PyValueError,
    "Base class of every fluxcal error (a ValueError); the message is the library's."
);
create_exception!(
    fluxcal,
    InputError,
    Error,
    "Bad input data or options: wrong shape or dtype, non-finite readings, non-positive reference, lengths that differ, out-of-range magnitudes, an invalid option value, a malformed CSV row."
);
create_exception!(
    fluxcal,
    TooFewSamplesError,
    InputError,
    "Fewer samples than the model has parameters."
);
create_exception!(
    fluxcal,
    CoverageError,
    Error,
    "The orientations cannot determine the model (one plane, a small cap, an ill-conditioned Jacobian, a collapsed fit); force=True fits anyway."
);
create_exception!(
    fluxcal,
    FitError,
    Error,
    "The fit failed: the readings are not an ellipsoid, a numerical failure, or a cross-validation fold that failed."
);
create_exception!(
    fluxcal,
    CalibrationFileError,
    Error,
    "A calibration file is not valid (format, version, unknown fields, parameters)."
);
create_exception!(
    fluxcal,
    FileError,
    Error,
    "A file could not be opened, read or written."
);

/// The Python exception for a library error, with the library's message.
pub fn to_py(e: &fluxcal::Error) -> PyErr {
    use fluxcal::Error as E;
    let msg = e.to_string();
    match e {
        E::TooFewSamples { .. } => TooFewSamplesError::new_err(msg),
        E::Data { .. }
        | E::OutOfRange(_)
        | E::InvalidOption { .. }
        | E::InvalidData(_)
        | E::OutputIsInput { .. }
        | E::OutputsCollide { .. }
        | E::StdioTwice { .. } => InputError::new_err(msg),
        E::PoorCoverage { .. } | E::Collapsed { .. } | E::UndeterminedDrift { .. } => {
            CoverageError::new_err(msg)
        }
        E::NotEllipsoid(_) | E::Numerical(_) | E::Fold { .. } => FitError::new_err(msg),
        E::CalibrationFile { .. } => CalibrationFileError::new_err(msg),
        E::Io { .. } => FileError::new_err(msg),
        // Plot, and variants added to the library later (`non_exhaustive`).
        _ => Error::new_err(msg),
    }
}

/// A failure inside a guarded library call: the library's error, or a
/// panic (a bug), which must reach Python as an exception, never a crash.
#[derive(Debug)]
pub enum Failure {
    /// The library returned an error.
    Lib(fluxcal::Error),
    /// The library panicked; the panic's message.
    Panic(String),
}

impl From<fluxcal::Error> for Failure {
    fn from(e: fluxcal::Error) -> Self {
        Failure::Lib(e)
    }
}

impl Failure {
    /// The Python exception.
    pub fn to_py(&self) -> PyErr {
        match self {
            Failure::Lib(e) => to_py(e),
            Failure::Panic(m) => Error::new_err(format!(
                "internal error in fluxcal (a bug; please report it with the data): {m}"
            )),
        }
    }
}

impl From<Failure> for PyErr {
    fn from(f: Failure) -> PyErr {
        f.to_py()
    }
}

/// Runs `f`, turning a panic into [`Failure::Panic`]: the library never
/// panics on bad input by design, and if a bug does, one sensor of a fleet
/// fails with an exception instead of the interpreter aborting.
pub fn guarded<T>(f: impl FnOnce() -> Result<T, Failure>) -> Result<T, Failure> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let m = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "panic".into());
            Err(Failure::Panic(m))
        }
    }
}

/// Adds the exception classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("Error", py.get_type::<Error>())?;
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("TooFewSamplesError", py.get_type::<TooFewSamplesError>())?;
    m.add("CoverageError", py.get_type::<CoverageError>())?;
    m.add("FitError", py.get_type::<FitError>())?;
    m.add(
        "CalibrationFileError",
        py.get_type::<CalibrationFileError>(),
    )?;
    m.add("FileError", py.get_type::<FileError>())?;
    Ok(())
}
