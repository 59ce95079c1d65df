//! Python exceptions of the package, one class per kind of library error,
//! all carrying the library's message.

use pyo3::create_exception;
use pyo3::exceptions::{PyUserWarning, PyValueError};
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

create_exception!(
    fluxcal,
    FluxcalWarning,
    PyUserWarning,
    "What a fit, an evaluation or an application noticed that the user should know (the warnings `fluxcal` prints on the command line): extrapolated directions or magnitudes, covariate values outside the fitted range, marginal coverage, a fit that did not converge. The message is the library's."
);

/// A library message in this package's words: the library names its
/// options in backticks, `` `outside` `` or with a value `` `outside=clamp` ``,
/// which are the keyword arguments of the same names here
/// (`outside`, `outside="clamp"`).
pub fn in_python_words(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut parts = text.split('`');
    if let Some(first) = parts.next() {
        out.push_str(first);
    }
    // Odd pieces were inside backticks.
    for (i, piece) in parts.enumerate() {
        if i % 2 == 1 {
            out.push_str(piece);
            continue;
        }
        match piece.split_once('=') {
            Some((name, value))
                if value.parse::<f64>().is_ok() || matches!(value, "True" | "False" | "None") =>
            {
                out.push_str(&format!("{name}={value}"));
            }
            Some((name, value)) => out.push_str(&format!("{name}=\"{value}\"")),
            None => out.push_str(piece),
        }
    }
    out
}

/// Raises each of the library's `findings` as a `FluxcalWarning` (with
/// `warnings.warn`, so the usual filters apply; an `error` filter turns
/// the first into an exception).
pub fn warn_findings(py: Python<'_>, findings: &[fluxcal::Finding]) -> PyResult<()> {
    if findings.is_empty() {
        return Ok(());
    }
    let warn = py.import("warnings")?.getattr("warn")?;
    let category = py.get_type::<FluxcalWarning>();
    for f in findings {
        warn.call1((in_python_words(&f.message), &category, 2))?;
    }
    Ok(())
}

/// The Python exception for a library error, with the library's message.
pub fn to_py(e: &fluxcal::Error) -> PyErr {
    use fluxcal::Error as E;
    let msg = in_python_words(&e.to_string());
    match e {
        E::TooFewSamples { .. } => TooFewSamplesError::new_err(msg),
        E::Data { .. }
        | E::Options(_)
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

/// How often a long call looks for a signal (Ctrl-C) while the library
/// works: well inside the half second after which an interrupt feels
/// ignored.
const SIGNAL_POLL: std::time::Duration = std::time::Duration::from_millis(100);

/// Runs `work` without the GIL on a thread of its own, while this thread
/// looks for signals every [`SIGNAL_POLL`]: on Ctrl-C (any signal handler
/// that raises) the library is asked to stop
/// ([`fluxcal::numeric::request_interrupt`]), its result is discarded
/// once it has, and the handler's exception (`KeyboardInterrupt`) is
/// raised. Borrowed arrays outlive the work: the thread is joined before
/// this returns.
pub fn interruptible<T: Send>(py: Python<'_>, work: impl FnOnce() -> T + Send) -> PyResult<T> {
    std::thread::scope(|scope| {
        let handle = scope.spawn(work);
        loop {
            let finished = py.detach(|| {
                let until = std::time::Instant::now() + SIGNAL_POLL;
                while !handle.is_finished() && std::time::Instant::now() < until {
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
                handle.is_finished()
            });
            if finished {
                break;
            }
            if let Err(e) = py.check_signals() {
                fluxcal::numeric::request_interrupt();
                let _ = py.detach(|| handle.join());
                fluxcal::numeric::clear_interrupt();
                return Err(e);
            }
        }
        handle
            .join()
            .map_err(|_| Error::new_err("internal error in fluxcal (a bug; please report it with the data): the worker thread panicked"))
    })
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
    m.add("FluxcalWarning", py.get_type::<FluxcalWarning>())?;
    Ok(())
}
