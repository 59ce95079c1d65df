//! Python bindings of fluxcal: the extension module `fluxcal._fluxcal`,
//! re-exported by the Python package `fluxcal`.
//!
//! Thin, like the CLI: parse the arguments, convert the arrays, call the
//! library, return its results. Every default, check and message is the
//! library's; the GIL is released while the library works.
#![warn(missing_docs)]

mod calibration;
mod convert;
mod errors;

use calibration::{report_json, Calibration};
use convert::{Scalars, Vectors};
use errors::{guarded, Failure, InputError};
use fluxcal::calibrate::select::CalibrateOptions;
use fluxcal::csv::{Columns, NamedColumn, ReadOptions};
use fluxcal::evaluate::{fit_findings, units_findings};
use fluxcal::format::CalibrationFile;
use fluxcal::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
use fluxcal::reference::{FieldValue, ReferenceSource};
use fluxcal::request::{FitRequest, ReferenceRequest};
use fluxcal::samples::{Column, SampleView, VectorReference};
use pyo3::prelude::*;
use rayon::prelude::*;
use std::path::PathBuf;

/// The fit `fit` and `fit_many` ask for, in the library's terms (the
/// library checks the options together and decides every default).
#[allow(clippy::too_many_arguments)]
fn fit_request(
    model: &str,
    robust: Option<&str>,
    reject_sigma: Option<f64>,
    folds: Option<usize>,
    (cv_blocks, cv_shuffle): (bool, bool),
    seed: Option<u64>,
    force: bool,
    warm_start: bool,
) -> PyResult<FitRequest> {
    Ok(FitRequest {
        model: model.parse().map_err(|e| errors::to_py(&e))?,
        robust: robust.map(str::to_string),
        reject_sigma,
        folds,
        cv_blocks,
        cv_shuffle,
        seed,
        force,
        warm_start,
        ..FitRequest::default()
    })
}

/// The checked options of `request`.
fn checked(request: &FitRequest) -> PyResult<CalibrateOptions> {
    request.options().map_err(|e| errors::to_py(&e))
}

/// One covariate argument of `fit` (`temperature=`, `time=`).
struct CovariateArg<'a, 'py> {
    kind: CovariateKind,
    values: Option<&'a Bound<'py, PyAny>>,
    order: usize,
    terms: &'a str,
    unit: &'a str,
}

/// The covariate columns of `fit`: each an (N,) array (stored under the
/// column name `temperature` or `time`) or, with a DataFrame `m`, a
/// column name.
fn covariate_columns(
    m: &Bound<'_, PyAny>,
    n: usize,
    args: &[CovariateArg<'_, '_>],
) -> PyResult<Vec<(CovariateSpec, Column)>> {
    let mut out = Vec::new();
    for a in args {
        let Some(obj) = a.values else { continue };
        let terms: DriftTerms = a.terms.parse().map_err(|e| errors::to_py(&e))?;
        let (column, values) = if obj.is_instance_of::<pyo3::types::PyString>() {
            if !convert::is_frame(m) {
                return Err(InputError::new_err(format!(
                    "{}='{}' names a column, but m is not a DataFrame: give an (N,) array",
                    a.kind,
                    obj.extract::<String>()?
                )));
            }
            let name: String = obj.extract()?;
            let v = convert::frame_column(m, &name, Some(n))?;
            (name, v.as_slice().to_vec())
        } else {
            let name = a.kind.to_string();
            let v = convert::scalars(obj, &name, n)?;
            (name, v.as_slice().to_vec())
        };
        out.push((
            CovariateSpec {
                kind: a.kind,
                order: a.order,
                terms,
            },
            Column {
                name: column,
                unit: a.unit.to_string(),
                values,
            },
        ));
    }
    Ok(out)
}

/// The canonical unit name (`nT`, `uT`, `mG`, `G`, `counts`).
fn unit_name(units: &str) -> PyResult<String> {
    units
        .parse::<fluxcal::reference::Unit>()
        .map(|u| u.name().to_string())
        .map_err(|e| errors::to_py(&e))
}

/// The unit of the reference and of every RMS, by the library's rule
/// (`fluxcal::reference`): a constant `field` of 1 is the unit sphere,
/// otherwise the readings' unit `units` (a name `unit_name` returned).
fn reference_unit(units: &str, field: Option<f64>) -> String {
    let source = match field {
        Some(value) => ReferenceSource::Field(FieldValue { value, unit: None }),
        None => ReferenceSource::Column,
    };
    source.unit(units.parse().unwrap_or(fluxcal::reference::Unit::Counts))
}

/// Column names of a data frame or CSV file.
fn columns(cols: Option<(String, String, String)>) -> [String; 3] {
    match cols {
        Some((x, y, z)) => [x, y, z],
        None => Columns::default().vector,
    }
}

/// Readings and reference of one sensor, from arrays or a data frame.
struct Samples<'py> {
    m: Vectors<'py>,
    f: Scalars<'py>,
}

/// The samples of `fit(m, f, field=..., cols=..., ref_col=...)`.
fn samples<'py>(
    m: &Bound<'py, PyAny>,
    f: Option<&Bound<'py, PyAny>>,
    field: Option<f64>,
    cols: &[String; 3],
    ref_col: &str,
) -> PyResult<Samples<'py>> {
    if f.is_some() && field.is_some() {
        return Err(InputError::new_err(
            "give either f (one reference magnitude per sample) or field (a constant magnitude), not both",
        ));
    }
    let frame = convert::is_frame(m);
    let v = if frame {
        Vectors::Owned(convert::frame_vectors(m, cols)?)
    } else {
        convert::vectors(m, "m")?
    };
    let n = v.len();
    let s = match (f, field) {
        (Some(f), _) if frame && f.is_instance_of::<pyo3::types::PyString>() => {
            convert::frame_column(m, &f.extract::<String>()?, Some(n))?
        }
        (Some(f), _) => convert::scalars(f, "f", n)?,
        (None, Some(v)) => Scalars::Owned(vec![v; n]),
        (None, None) if frame => convert::frame_column(m, ref_col, Some(n))?,
        (None, None) => {
            return Err(InputError::new_err(
                "no reference: give f, an (N,) array of the true field magnitude per sample, or field=VALUE for a constant magnitude (e.g. field=1 for a unit sphere)",
            ))
        }
    };
    Ok(Samples { m: v, f: s })
}

/// Fit a calibration to raw vector readings and the true field magnitude.
///
/// Parameters
/// ----------
/// m : array_like, shape (N, 3), float64 or float32 (integers are converted)
///     Raw readings x, y, z, one row per sample, in the sensor's unit
///     (`units`). A C-contiguous float64 array is read in place (no copy);
///     other layouts and dtypes are converted. A pandas or polars
///     DataFrame is read by column name (`cols`, `ref_col`).
/// f : array_like, shape (N,), optional
///     The true field magnitude at each sample (a proton or Overhauser
///     magnetometer), in the unit the calibrated output should have.
///     With a DataFrame, a column name.
/// field : float, optional
///     A constant magnitude instead of `f` (e.g. 1 for a unit sphere: hard
///     and soft iron only; or the local field from a model).
/// model : str, default "linear"
///     "offset" (4 parameters), "diag" (6), "linear" (9, paper eq. 2),
///     "poly1", "poly2", "poly3" (12, 15, 18: each scale factor a
///     polynomial of its axis's reading, paper eq. 6-7; "poly3" is the
///     paper's), "polyA,B,C" (one order per axis), or "auto" (the fewest
///     parameters whose cross-validated RMS is within one standard error
///     of the best).
/// robust : {"huber", None}, default None
///     Huber weights by iteratively reweighted least squares.
/// reject_sigma : float, optional
///     Remove samples beyond this many robust standard deviations and refit.
/// folds : int, optional
///     Cross-validation folds; 0 for none. Default: 5 up to 100000 samples,
///     none above (always for "auto").
/// cv_blocks : bool, default False
///     Folds of contiguous rows whatever the data (`fluxcal fit
///     --cv-blocks`). By default the split is chosen from the data, as by
///     `fluxcal fit`: contiguous blocks when neighbouring readings
///     correlate above 0.9 (a time series), a seeded shuffle otherwise.
/// cv_shuffle : bool, default False
///     Folds of a seeded shuffle of the rows whatever their order (`fluxcal
///     fit --cv-shuffle`; for independent samples such as one averaged
///     reading per position). Not with cv_blocks, nor with folds=0.
/// seed : int, optional
///     Seed of the shuffled cross-validation split (0 when not given);
///     refused with folds=0 or cv_blocks=True, where it would do nothing.
/// temperature : array_like, shape (N,), or str, optional
///     The sensor temperature at each sample (with a DataFrame, a column
///     name): offsets and scale factors are fitted as polynomials in
///     T - T0 (T0 the median), as `fluxcal fit --temp-col`. Needs a named
///     model (not "auto"); not with robust or reject_sigma. An array is
///     stored under the column name "temperature", which `fluxcal apply`
///     then reads (or give `--temp-col`).
/// temp_order : int, default 1
///     Polynomial order of the temperature drifts (1 to 3).
/// temp_terms : str, default "offset,scale"
///     Which groups drift with temperature: offset, scale, angles.
/// temp_unit : str, default "K"
///     Unit of the temperature, stored in the file.
/// time : array_like, shape (N,), or str, optional
///     Time of each sample (e.g. seconds; with a DataFrame, a column name)
///     for drifts in time, as `fluxcal fit --time-col`; stored as "time".
/// time_order, time_terms, time_unit
///     As for temperature (defaults 1, "offset,scale", "s").
/// force : bool, default False
///     Fit even when the orientation coverage cannot determine the model,
///     or a covariate cannot determine its drifts.
/// warm_start : bool, default True
///     Above 40000 samples, run the model continuation on a subsample of
///     about 10000 and refine only the requested model on all samples.
/// units : str, default "nT"
///     Unit of the raw readings ("nT", "uT", "mG", "G", "counts"), stored
///     in the calibration file.
/// cols : tuple of 3 str, optional
///     DataFrame columns of x, y, z (default "x", "y", "z").
/// ref_col : str, default "f"
///     DataFrame column of the reference magnitude.
/// ref_vector : array_like, shape (N, 3), optional
///     The true field vector of every sample in the reference's frame (a
///     coil facility, a reference vector magnetometer), in the unit of the
///     calibrated output: the fit then also determines the rotation to that
///     frame (`fluxcal fit --ref-cols`; the file's frame is named
///     bx, by, bz), `.report` gains `rms_vector_before`, `rms_vector_after`
///     and `alignment`, and `.apply` returns components in that frame. f
///     is then optional (default: |ref_vector|). Fixed models only.
///
/// Returns
/// -------
/// Calibration
///     With covariates, `.params` are the values at the references and
///     `.covariates` the drifts (per covariate: kind, column, unit,
///     reference, range, coefficients, std_errors); `.apply(m,
///     temperature=..., time=...)` applies them. `.params` (paper Table I layout: k[i][n] in (input unit)^-n, angles
///     in degrees, offsets in input units), `.uncertainty`, `.coverage`,
///     `.cv`, `.report` (the fields of `fluxcal fit --json`), `.apply(m)`,
///     `.eval(m, f)`, `.save(path)`.
///
/// Raises
/// ------
/// InputError
///     Wrong shape or dtype (bool, complex, str, object), non-finite readings, a reference that is not a
///     positive number, magnitudes outside 1e-50..1e50, an invalid option.
/// TooFewSamplesError
///     Fewer samples than the model's parameters.
/// CoverageError
///     Orientations that cannot determine the model (force=True fits anyway).
/// FitError
///     The readings are not an ellipsoid, or a numerical failure.
///
/// The GIL is released during the fit, which runs on rayon's threads
/// (RAYON_NUM_THREADS sets their number; results are identical for any).
/// Do not modify `m` or `f` from another thread while it runs.
///
/// Examples
/// --------
/// >>> cal = fluxcal.fit(m, f, model="poly3")
/// >>> cal.report["rms_after"], cal.params["offset"]
/// >>> b = cal.apply(m)            # calibrated x, y, z in the unit of f
/// >>> cal = fluxcal.fit(m, f, model="poly3", temperature=t)
/// >>> b = cal.apply(m, temperature=t)
#[pyfunction]
#[pyo3(signature = (m, f=None, *, field=None, model="linear", temperature=None, time=None, robust=None, reject_sigma=None, folds=None, cv_blocks=false, cv_shuffle=false, seed=None, force=false, warm_start=true, units="nT", cols=None, ref_col="f", temp_order=1, temp_terms="offset,scale", temp_unit="K", time_order=1, time_terms="offset,scale", time_unit="s", ref_vector=None))]
#[allow(clippy::too_many_arguments)]
fn fit<'py>(
    py: Python<'py>,
    m: &Bound<'py, PyAny>,
    f: Option<&Bound<'py, PyAny>>,
    field: Option<f64>,
    model: &str,
    temperature: Option<&Bound<'py, PyAny>>,
    time: Option<&Bound<'py, PyAny>>,
    robust: Option<&str>,
    reject_sigma: Option<f64>,
    folds: Option<usize>,
    cv_blocks: bool,
    cv_shuffle: bool,
    seed: Option<u64>,
    force: bool,
    warm_start: bool,
    units: &str,
    cols: Option<(String, String, String)>,
    ref_col: &str,
    temp_order: usize,
    temp_terms: &str,
    temp_unit: &str,
    time_order: usize,
    time_terms: &str,
    time_unit: &str,
    ref_vector: Option<&Bound<'py, PyAny>>,
) -> PyResult<Calibration> {
    let mut request = fit_request(
        model,
        robust,
        reject_sigma,
        folds,
        (cv_blocks, cv_shuffle),
        seed,
        force,
        warm_start,
    )?;
    request.reference = ReferenceRequest {
        field: field.is_some(),
        vector: ref_vector.is_some(),
    };
    request.check().map_err(|e| errors::to_py(&e))?;
    let units = unit_name(units)?;
    // A vector reference: (N, 3) in the reference's frame; |B_ref| is the
    // scalar reference unless f or field is given (as `fit --ref-cols`).
    let b_ref = ref_vector
        .map(|r| convert::vectors(r, "ref_vector").map(|v| v.as_slice().to_vec()))
        .transpose()?;
    let from_vector = b_ref.is_some() && f.is_none() && field.is_none();
    let placeholder = from_vector.then_some(1.0).or(field);
    let s = samples(m, f, placeholder, &columns(cols), ref_col)?;
    let covariates = covariate_columns(
        m,
        s.m.len(),
        &[
            CovariateArg {
                kind: CovariateKind::Temperature,
                values: temperature,
                order: temp_order,
                terms: temp_terms,
                unit: temp_unit,
            },
            CovariateArg {
                kind: CovariateKind::Time,
                values: time,
                order: time_order,
                terms: time_terms,
                unit: time_unit,
            },
        ],
    )?;
    let m = s.m.as_slice();
    let magnitudes: Vec<f64>;
    let f = match &b_ref {
        Some(b) if b.len() != m.len() => {
            return Err(InputError::new_err(format!(
                "ref_vector has {} rows for {} readings: one reference vector per sample",
                b.len(),
                m.len()
            )))
        }
        Some(b) if from_vector => {
            magnitudes = b.iter().map(|v| fluxcal::model::norm(*v)).collect();
            &magnitudes[..]
        }
        _ => s.f.as_slice(),
    };
    let reference = b_ref.map(|values| VectorReference {
        values,
        columns: ["bx", "by", "bz"].map(String::from),
    });
    let column = |kind: CovariateKind| {
        covariates
            .iter()
            .find(|(spec, _)| spec.kind == kind)
            .map(|(_, c)| c)
    };
    request.covariates = covariates.iter().map(|(spec, _)| *spec).collect();
    let options = checked(&request)?;
    let unit: fluxcal::reference::Unit = units.parse().map_err(|e| errors::to_py(&e))?;
    let view = SampleView {
        temperature: column(CovariateKind::Temperature),
        time: column(CovariateKind::Time),
        reference: reference.as_ref(),
        ..SampleView::new(m, f)
    };
    let result = errors::interruptible(py, || {
        guarded(|| {
            let mut findings = units_findings(unit, m, f, field.is_none());
            let cal = fluxcal::calibrate(view, &options)?;
            findings.extend(fit_findings(&cal, &options));
            // What the loader refuses is never handed back (a degenerate
            // angle, a NaN): as `fluxcal fit` writes only what it reads.
            let file = CalibrationFile::from_fit(
                &cal,
                &units,
                None,
                &reference_unit(&units, field),
                None,
            )?;
            let report = report_json(&cal, &file, m.len(), 0);
            Ok((file, report, findings))
        })
    })?;
    let (file, report, findings) = result?;
    errors::warn_findings(py, &findings)?;
    Ok(Calibration::new(file, Some(report)))
}

/// One sensor of `fit_many`.
enum Job<'py> {
    /// A CSV file, read by the library's reader.
    File(PathBuf),
    /// Arrays converted under the GIL, and the constant field that is
    /// their reference (`None`: a reference per sample).
    Arrays(Samples<'py>, Option<f64>),
    /// The input could not be converted: its exception.
    Bad(PyErr),
}

/// Fit many sensors in parallel on this machine; one result per input.
///
/// Parameters
/// ----------
/// inputs : iterable
///     Each item is one sensor: a CSV path (str or os.PathLike, read by
///     fluxcal's own reader, as `fluxcal fit FILE` reads it), a pair
///     (m, f) of arrays, an (N, 3) array with `field=`, or a DataFrame.
/// skip_lines : int, default 0
///     CSV files: lines before the header to ignore.
/// skip_bad : bool, default False
///     CSV files: skip malformed rows instead of failing the sensor.
/// temperature, time : str, optional
///     CSV files: the column of a temperature or time covariate, read in
///     the same pass as the readings, fitted with `temp_order`,
///     `temp_terms`, `temp_unit` (`time_*`) as `fit` and `fluxcal fit
///     --temp-col` do. Array inputs with a covariate are an InputError
///     (fit them one at a time with `fit`).
/// ref_vector : (str, str, str), optional
///     CSV files: the three columns of a vector reference, as `fluxcal fit
///     --ref-cols`; its magnitude is the scalar reference unless `field` is
///     given.
/// Other arguments are those of `fit`, the same for every sensor.
///
/// Returns
/// -------
/// list
///     In the order of `inputs`: a Calibration for each sensor that was
///     fitted, or the exception (a fluxcal.Error subclass, not raised) for
///     each that failed. One failure never stops the others.
///
/// The GIL is released while the fits run, on rayon's threads: sensors in
/// parallel, and each fit's own passes in parallel too.
///
/// Examples
/// --------
/// >>> results = fluxcal.fit_many(sorted(glob.glob("fleet/*.csv")), model="poly3")
/// >>> failed = [r for r in results if isinstance(r, fluxcal.Error)]
/// >>> warm = fluxcal.fit_many(paths, model="poly3", temperature="T", temp_unit="degC")
#[pyfunction]
#[pyo3(signature = (inputs, *, field=None, model="linear", robust=None, reject_sigma=None, folds=None, cv_blocks=false, cv_shuffle=false, seed=None, force=false, warm_start=true, units="nT", cols=None, ref_col="f", skip_lines=0, skip_bad=false, temperature=None, time=None, ref_vector=None, temp_order=1, temp_terms="offset,scale", temp_unit="K", time_order=1, time_terms="offset,scale", time_unit="s"))]
#[allow(clippy::too_many_arguments)]
fn fit_many<'py>(
    py: Python<'py>,
    inputs: &Bound<'py, PyAny>,
    field: Option<f64>,
    model: &str,
    robust: Option<&str>,
    reject_sigma: Option<f64>,
    folds: Option<usize>,
    cv_blocks: bool,
    cv_shuffle: bool,
    seed: Option<u64>,
    force: bool,
    warm_start: bool,
    units: &str,
    cols: Option<(String, String, String)>,
    ref_col: &str,
    skip_lines: u64,
    skip_bad: bool,
    temperature: Option<String>,
    time: Option<String>,
    ref_vector: Option<(String, String, String)>,
    temp_order: usize,
    temp_terms: &str,
    temp_unit: &str,
    time_order: usize,
    time_terms: &str,
    time_unit: &str,
) -> PyResult<Vec<Py<PyAny>>> {
    let request = fit_request(
        model,
        robust,
        reject_sigma,
        folds,
        (cv_blocks, cv_shuffle),
        seed,
        force,
        warm_start,
    )?;
    let mut options = checked(&request)?;
    let units = unit_name(units)?;
    let cols = columns(cols);
    // The covariates and the reference vector come from CSV columns, read
    // beside the readings.
    let mut beside = Columns::default();
    for (kind, name, order, terms, unit) in [
        (
            CovariateKind::Temperature,
            &temperature,
            temp_order,
            temp_terms,
            temp_unit,
        ),
        (
            CovariateKind::Time,
            &time,
            time_order,
            time_terms,
            time_unit,
        ),
    ] {
        let Some(name) = name else { continue };
        let terms: DriftTerms = terms.parse().map_err(|e| errors::to_py(&e))?;
        options
            .covariates
            .push(CovariateSpec { kind, order, terms });
        let column = Some(NamedColumn {
            name: name.clone(),
            unit: unit.to_string(),
        });
        match kind {
            CovariateKind::Temperature => beside.temperature = column,
            CovariateKind::Time => beside.time = column,
        }
    }
    beside.reference_vector = ref_vector.map(|(x, y, z)| [x, y, z]);
    let columns_only = (!options.covariates.is_empty() || beside.reference_vector.is_some())
        .then(|| {
            InputError::new_err(
                "temperature=, time= and ref_vector= name columns of CSV files: fit arrays with drifts or a vector reference one at a time with fluxcal.fit",
            )
        });
    let os_pathlike = py.import("os")?.getattr("PathLike")?;
    let mut jobs = Vec::new();
    for item in inputs.try_iter()? {
        let item = item?;
        let job =
            if item.is_instance_of::<pyo3::types::PyString>() || item.is_instance(&os_pathlike)? {
                Job::File(item.extract::<PathBuf>()?)
            } else if let Some(e) = &columns_only {
                Job::Bad(e.clone_ref(py))
            } else if item.is_instance_of::<pyo3::types::PyTuple>() {
                match item.extract::<(Bound<'py, PyAny>, Bound<'py, PyAny>)>() {
                    Ok((m, f)) => match samples(&m, Some(&f), None, &cols, ref_col) {
                        Ok(s) => Job::Arrays(s, None),
                        Err(e) => Job::Bad(e),
                    },
                    Err(_) => Job::Bad(InputError::new_err(
                        "a tuple input must be a pair (m, f): readings (N, 3) and reference (N,)",
                    )),
                }
            } else {
                match samples(&item, None, field, &cols, ref_col) {
                    Ok(s) => Job::Arrays(s, field),
                    Err(e) => Job::Bad(e),
                }
            };
        jobs.push(job);
    }
    /// What a worker thread sees of a job: only `Sync` borrows.
    enum Work<'a> {
        File(&'a PathBuf),
        Arrays(&'a [[f64; 3]], &'a [f64], Option<f64>),
        Bad,
    }
    let work: Vec<Work<'_>> = jobs
        .iter()
        .map(|j| match j {
            Job::File(p) => Work::File(p),
            Job::Arrays(s, field) => Work::Arrays(s.m.as_slice(), s.f.as_slice(), *field),
            Job::Bad(_) => Work::Bad,
        })
        .collect();
    // With a vector reference and no field its magnitude is the scalar
    // reference (the reader's rule when no column is named).
    let reference = field.is_none() && beside.reference_vector.is_none();
    let read = ReadOptions {
        columns: Columns {
            vector: cols.clone(),
            reference: reference.then(|| ref_col.to_string()),
            ..beside
        },
        field,
        skip_bad,
        skip_lines,
        ..ReadOptions::default()
    };
    let results: Vec<Option<Result<(CalibrationFile, String), Failure>>> =
        errors::interruptible(py, || {
            work.par_iter()
                .map(|w| match w {
                    Work::Bad => None,
                    Work::Arrays(m, f, field) => Some(guarded(|| {
                        let cal = fluxcal::calibrate(SampleView::new(m, f), &options)?;
                        let file = CalibrationFile::from_fit(
                            &cal,
                            &units,
                            None,
                            &reference_unit(&units, *field),
                            None,
                        )?;
                        let report = report_json(&cal, &file, m.len(), 0);
                        Ok((file, report))
                    })),
                    Work::File(path) => Some(guarded(|| {
                        let table = fluxcal::csv::read_samples(*path, &read)?;
                        let cal = fluxcal::calibrate(&table, &options)?;
                        let file = CalibrationFile::from_fit(
                            &cal,
                            &units,
                            path.to_str(),
                            &reference_unit(&units, field),
                            None,
                        )?;
                        let report = report_json(&cal, &file, table.m.len(), table.skipped_rows);
                        Ok((file, report))
                    })),
                })
                .collect()
        })?;
    drop(work);
    let mut out = Vec::with_capacity(results.len());
    for (job, r) in jobs.into_iter().zip(results) {
        let obj = match (job, r) {
            (Job::Bad(e), _) => e.into_value(py).into_any(),
            (_, Some(Ok((file, report)))) => {
                Py::new(py, Calibration::new(file, Some(report)))?.into_any()
            }
            (_, Some(Err(f))) => f.to_py().into_value(py).into_any(),
            (_, None) => unreachable!("only Bad jobs have no result"),
        };
        out.push(obj);
    }
    Ok(out)
}

/// Readings (N, 3) and reference (N,) as numpy arrays.
type ArrayPair<'py> = (
    Bound<'py, numpy::PyArray2<f64>>,
    Bound<'py, numpy::PyArray1<f64>>,
);

/// Read the samples of a CSV file with fluxcal's reader (the one
/// `fluxcal fit` uses): returns (m, f), an (N, 3) and an (N,) float64 array.
/// With `field`, f is that constant and no reference column is read.
/// Errors name the file, line and column (InputError, FileError).
#[pyfunction]
#[pyo3(signature = (path, *, cols=None, ref_col="f", field=None, skip_lines=0, skip_bad=false))]
fn read_csv<'py>(
    py: Python<'py>,
    path: PathBuf,
    cols: Option<(String, String, String)>,
    ref_col: &str,
    field: Option<f64>,
    skip_lines: u64,
    skip_bad: bool,
) -> PyResult<ArrayPair<'py>> {
    let read = ReadOptions {
        columns: Columns {
            vector: columns(cols),
            reference: field.is_none().then(|| ref_col.to_string()),
            ..Columns::default()
        },
        field,
        skip_bad,
        skip_lines,
        ..ReadOptions::default()
    };
    let table = py.detach(|| guarded(|| Ok(fluxcal::csv::read_samples(&path, &read)?)))?;
    let n = table.m.len();
    let flat: Vec<f64> = table.m.iter().flatten().copied().collect();
    let m = numpy::ndarray::Array2::from_shape_vec((n, 3), flat)
        .map_err(|e| errors::Error::new_err(e.to_string()))?;
    Ok((
        numpy::PyArray2::from_owned_array(py, m),
        numpy::PyArray1::from_vec(py, table.f),
    ))
}

/// Read a calibration file written by `fluxcal fit -o` or `Calibration.save`
/// (the same format). Raises CalibrationFileError for an invalid file,
/// FileError for one that cannot be read.
#[pyfunction]
fn load(path: PathBuf) -> PyResult<Calibration> {
    let file = guarded(|| Ok(CalibrationFile::read(&path)?))?;
    Ok(Calibration::new(file, None))
}

/// A calibration from the text of a calibration file (`Calibration.to_json()`).
#[pyfunction]
fn from_json(text: &str) -> PyResult<Calibration> {
    let file = guarded(|| {
        Ok(CalibrationFile::from_json(
            text,
            std::path::Path::new("<text>"),
        )?)
    })?;
    Ok(Calibration::new(file, None))
}

/// Seconds of each of `repeats` calls of the library's `calibrate` on these
/// samples, timed in Rust with the GIL released: the in-memory reference
/// that bench/python_fit.py compares `fit` (conversion and result objects
/// included) against, in the same process. Not part of the API.
#[pyfunction]
#[pyo3(signature = (m, f, *, model="poly3", repeats=5))]
fn _time_calibrate<'py>(
    py: Python<'py>,
    m: &Bound<'py, PyAny>,
    f: &Bound<'py, PyAny>,
    model: &str,
    repeats: usize,
) -> PyResult<Vec<f64>> {
    let options = checked(&fit_request(
        model,
        None,
        None,
        None,
        (false, false),
        None,
        false,
        true,
    )?)?;
    let s = samples(m, Some(f), None, &columns(None), "f")?;
    let (m, f) = (s.m.as_slice(), s.f.as_slice());
    let times = py.detach(|| {
        guarded(|| {
            let mut out = Vec::with_capacity(repeats);
            for _ in 0..repeats {
                let t = std::time::Instant::now();
                let cal = fluxcal::calibrate(SampleView::new(m, f), &options)?;
                out.push(t.elapsed().as_secs_f64());
                drop(std::hint::black_box(cal));
            }
            Ok(out)
        })
    })?;
    Ok(times)
}

/// Scalar calibration of three-axis magnetometers (Pang et al., IEEE Trans.
/// Magn. 49(9), 2013): `fit`, `fit_many`, `load`, `read_csv`, `Calibration`.
#[pymodule]
fn _fluxcal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(fit_many, m)?)?;
    m.add_function(wrap_pyfunction!(read_csv, m)?)?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(from_json, m)?)?;
    m.add_function(wrap_pyfunction!(calibration::_from_state, m)?)?;
    m.add_function(wrap_pyfunction!(_time_calibrate, m)?)?;
    m.add_class::<Calibration>()?;
    errors::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
