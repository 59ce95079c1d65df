//! The `Calibration` class: a calibration file's contents (what `fluxcal fit
//! -o` writes) plus, for a fresh fit, the report `fluxcal fit --json` prints.

use crate::convert::{self, Scalars};
use crate::errors::{self, guarded, InputError};
use fluxcal::calibrate::extrapolation::{OutsideCounter, FIELD_MARGIN};
use fluxcal::calibrate::select::Calibration as LibCalibration;
use fluxcal::format::{CalibrationFile, FitJson};
use fluxcal::model::covariate::{params_at, Covariate, CovariateKind, Outside};
use fluxcal::model::metrics;
use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::path::PathBuf;

/// Samples per parallel task of `apply` (as the library's chunked passes).
const CHUNK: usize = 4096;

/// The JSON object `fluxcal fit --json` prints for `cal` ([`FitJson`]);
/// `n` samples were given, `skipped` rows skipped by the reader.
pub fn report_json(cal: &LibCalibration, file: &CalibrationFile, n: usize, skipped: u64) -> String {
    FitJson {
        calibration: cal,
        file,
        samples: n,
        skipped_rows: skipped,
        output: None,
    }
    .to_text()
}

/// A fitted or loaded calibration.
///
/// Attributes: `model`, `units`, `params` (paper Table I layout: `k[i][n]`
/// in (input unit)^-n, `alpha_deg`, `beta_deg`, `gamma_deg`, `offset` in
/// input units), `uncertainty` (standard errors in the same layout, the
/// parameter names and their correlation matrix), `coverage`, `cv`,
/// `report`. Methods: `apply`, `magnitude`, `eval`, `save`, `to_json`.
#[pyclass(module = "fluxcal", frozen)]
pub struct Calibration {
    file: CalibrationFile,
    /// `fit --json`'s object, for a calibration fitted in this process.
    report: Option<String>,
}

impl Calibration {
    /// A calibration from its file contents and, for a fresh fit, its report.
    pub fn new(file: CalibrationFile, report: Option<String>) -> Self {
        Calibration { file, report }
    }
}

/// A Python object from JSON text (floats round-trip exactly both ways).
fn from_json_text<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// A Python object from a serialisable value.
fn to_py<'py>(py: Python<'py>, v: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| errors::Error::new_err(e.to_string()))?;
    from_json_text(py, &text)
}

/// Rebuilds a pickled Calibration (see `__reduce__`).
#[pyfunction]
pub fn _from_state(file_json: &str, report: Option<String>) -> PyResult<Calibration> {
    let file = guarded(|| {
        Ok(CalibrationFile::from_json(
            file_json,
            std::path::Path::new("<pickle>"),
        )?)
    })?;
    Ok(Calibration { file, report })
}

#[pymethods]
impl Calibration {
    /// The model name ("linear", "poly3", ...).
    #[getter]
    fn model(&self) -> &str {
        &self.file.model
    }

    /// Unit of the raw readings ("nT", "uT", "mG", "G", "counts").
    #[getter]
    fn units(&self) -> &str {
        &self.file.units
    }

    /// Parameters in paper Table I layout: {"k": [[k_x0, k_x1, ...], [...],
    /// [...]], "alpha_deg", "beta_deg", "gamma_deg", "offset": [ex, ey, ez]};
    /// k[i][n] in (input unit)^-n, angles in degrees, offsets in input units.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.file.params)
    }

    /// Standard errors in the layout of `params`, plus "names" and the
    /// "correlation" matrix; None when they could not be computed (N = P).
    #[getter]
    fn uncertainty<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.file.uncertainty)
    }

    /// Orientation coverage of the fitted samples (planarity, cap, cells,
    /// condition, "level" and findings); None for a file without it.
    #[getter]
    fn coverage<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(
            py,
            &self.file.fit.as_ref().and_then(|f| f.coverage.as_ref()),
        )
    }

    /// Cross-validation summary (folds, seed, split, rms, std_error,
    /// fold_rms), or None when the fit was not cross-validated.
    #[getter]
    fn cv<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.file.fit.as_ref().and_then(|f| f.cv.as_ref()))
    }

    /// For a fit: the object `fluxcal fit --json` prints (n, n_fitted,
    /// model, n_params, rms_before, rms_after, cv_rms, cv, iterations,
    /// termination, converged, params, uncertainty, coverage, robust,
    /// selection, stages, skipped_rows, output). For a loaded file: the
    /// file's "fit" section (None if it has none).
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        match &self.report {
            Some(text) => from_json_text(py, text),
            None => to_py(py, &self.file.fit),
        }
    }

    /// The drifts of a calibration fitted with covariates (a list of
    /// dicts: kind, column, unit, reference, range, coefficients,
    /// std_errors, as the file's "covariates" block), or None.
    #[getter]
    fn covariates<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.file.covariates)
    }

    /// Calibrated vectors B (paper eq. 7) of raw readings m, an (N, 3)
    /// array in the calibration's `units`: an (N, 3) float64 array in the
    /// unit of the reference it was fitted to. Non-finite readings give
    /// non-finite rows. The GIL is released while it runs.
    ///
    /// A calibration with covariates needs their values per sample:
    /// `temperature` and/or `time`, (N,) arrays in the units it was fitted
    /// with. Values outside the fitted range are clamped to it
    /// (`outside="clamp"`, as `fluxcal apply`), used as they are
    /// (`"extrapolate"`), or refused (`"error"`, InputError).
    #[pyo3(signature = (m, *, temperature=None, time=None, outside="clamp"))]
    fn apply<'py>(
        &self,
        py: Python<'py>,
        m: &Bound<'py, PyAny>,
        temperature: Option<&Bound<'py, PyAny>>,
        time: Option<&Bound<'py, PyAny>>,
        outside: &str,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let v = convert::vectors(m, "m")?;
        let m = v.as_slice();
        let drift = self.drift_inputs(m.len(), temperature, time, outside)?;
        let mut out = vec![0.0f64; 3 * m.len()];
        let params = &self.file.params;
        // Components in the reference's frame when the file has an
        // alignment (as `fluxcal apply`).
        let rotation = self.file.alignment.as_ref().map(|a| a.matrix());
        py.detach(|| {
            guarded(|| {
                let a = params.applier().rotated(rotation);
                out.par_chunks_mut(3 * CHUNK)
                    .zip(m.par_chunks(CHUNK))
                    .enumerate()
                    .for_each(|(c, (o, m))| {
                        for (j, (o, x)) in o.chunks_exact_mut(3).zip(m).enumerate() {
                            let b = match &drift {
                                None => a.apply(*x),
                                Some(d) => d.params_at(params, c * CHUNK + j).apply(*x),
                            };
                            o.copy_from_slice(&b);
                        }
                    });
                Ok(())
            })
        })?;
        let n = m.len();
        let arr = numpy::ndarray::Array2::from_shape_vec((n, 3), out)
            .map_err(|e| errors::Error::new_err(e.to_string()))?;
        Ok(PyArray2::from_owned_array(py, arr))
    }

    /// |B| of raw readings m, (N, 3): an (N,) float64 array
    /// (`temperature`, `time`, `outside` as for `apply`).
    #[pyo3(signature = (m, *, temperature=None, time=None, outside="clamp"))]
    fn magnitude<'py>(
        &self,
        py: Python<'py>,
        m: &Bound<'py, PyAny>,
        temperature: Option<&Bound<'py, PyAny>>,
        time: Option<&Bound<'py, PyAny>>,
        outside: &str,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let v = convert::vectors(m, "m")?;
        let m = v.as_slice();
        let drift = self.drift_inputs(m.len(), temperature, time, outside)?;
        let mut out = vec![0.0f64; m.len()];
        let params = &self.file.params;
        py.detach(|| {
            guarded(|| {
                let a = params.applier();
                out.par_chunks_mut(CHUNK)
                    .zip(m.par_chunks(CHUNK))
                    .enumerate()
                    .for_each(|(c, (o, m))| {
                        for (j, (o, x)) in o.iter_mut().zip(m).enumerate() {
                            *o = match &drift {
                                None => a.magnitude(*x),
                                Some(d) => fluxcal::model::norm(
                                    d.params_at(params, c * CHUNK + j).apply(*x),
                                ),
                            };
                        }
                    });
                Ok(())
            })
        })?;
        Ok(PyArray1::from_vec(py, out))
    }

    /// RMS of |m| - F before and |B| - F after calibration (paper eq. 8)
    /// on samples m (N, 3) with reference f (N,) or a constant `field`:
    /// {"n", "model", "units", "reference_units", "rms_before",
    /// "rms_after"}, as `fluxcal eval --json`, and, when the calibration
    /// records what its fit saw, "outside_directions" and "outside_field":
    /// the samples in directions or at calibrated magnitudes (beyond the
    /// fit's range ± 10 %) the fit never saw, whose calibration is
    /// extrapolated. Use samples the calibration was not fitted to for an
    /// out-of-sample figure.
    ///
    /// A calibration with covariates takes `temperature` and/or `time` and
    /// `outside` as `apply` does.
    #[pyo3(signature = (m, f=None, *, field=None, temperature=None, time=None, outside="clamp"))]
    #[allow(clippy::too_many_arguments)]
    fn eval<'py>(
        &self,
        py: Python<'py>,
        m: &Bound<'py, PyAny>,
        f: Option<&Bound<'py, PyAny>>,
        field: Option<f64>,
        temperature: Option<&Bound<'py, PyAny>>,
        time: Option<&Bound<'py, PyAny>>,
        outside: &str,
    ) -> PyResult<Bound<'py, PyDict>> {
        let v = convert::vectors(m, "m")?;
        let n = v.len();
        let s = match (f, field) {
            (Some(_), Some(_)) => {
                return Err(InputError::new_err(
                    "give either f (one reference magnitude per sample) or field (a constant magnitude), not both",
                ))
            }
            (Some(f), None) => convert::scalars(f, "f", n)?,
            (None, Some(x)) => Scalars::Owned(vec![x; n]),
            (None, None) => {
                return Err(InputError::new_err(
                    "no reference: give f, an (N,) array of the true field magnitude per sample, or field=VALUE",
                ))
            }
        };
        let (m, f) = (v.as_slice(), s.as_slice());
        let drift = self.drift_inputs(n, temperature, time, outside)?;
        let params = &self.file.params;
        let extrapolation = self
            .file
            .fit
            .as_ref()
            .and_then(|s| s.extrapolation.as_ref());
        let (before, after, outside) = py.detach(|| {
            guarded(|| {
                // As `fluxcal eval`: the readings (calibrated without
                // drifts) in directions or at magnitudes the fit never saw.
                let outside = extrapolation.map(|x| {
                    let counter = OutsideCounter::new(x, FIELD_MARGIN, None);
                    let ap = params.applier();
                    m.iter().fold((0usize, 0usize), |(c, f), &v| {
                        let b = ap.apply(v);
                        let (oc, of) = counter.check(b, fluxcal::model::norm(b));
                        (c + usize::from(oc), f + usize::from(of))
                    })
                });
                let after = match &drift {
                    None => metrics::rms_after(params, m, f),
                    Some(d) => {
                        let cols: Vec<&[f64]> = d.values.iter().map(|v| &v[..]).collect();
                        let (rms, _) = fluxcal::model::covariate::rms_after_drift(
                            params,
                            d.covs,
                            (m, f),
                            &cols,
                            d.outside,
                        );
                        rms.unwrap_or(f64::NAN)
                    }
                };
                Ok((metrics::rms_before(m, f), after, outside))
            })
        })?;
        if !(before.is_finite() && after.is_finite()) {
            return Err(InputError::new_err(format!(
                "the RMS is not finite (before {before:e}, after {after:e}): the samples hold non-finite values, or lie far outside the range the calibration was fitted on"
            )));
        }
        let d = PyDict::new(py);
        d.set_item("n", n)?;
        d.set_item("model", &self.file.model)?;
        d.set_item("units", &self.file.units)?;
        d.set_item("reference_units", self.file.reference_units())?;
        d.set_item("rms_before", before)?;
        d.set_item("rms_after", after)?;
        if let Some((cells, field)) = outside {
            d.set_item("outside_directions", cells)?;
            d.set_item("outside_field", field)?;
        }
        Ok(d)
    }

    /// Write the calibration file (the format `fluxcal fit -o` writes and
    /// `fluxcal apply`, `eval`, `export` and `fluxcal.load` read),
    /// atomically: an existing file is replaced only when the new one is
    /// complete.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        guarded(|| Ok(self.file.write(&path)?))?;
        Ok(())
    }

    /// The calibration file's text (every number round-trips exactly).
    fn to_json(&self) -> String {
        self.file.to_json()
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        // Pickled as the file's text (and the report), so a Calibration
        // crosses process boundaries (Dask, multiprocessing) exactly.
        let rebuild = py.import("fluxcal._fluxcal")?.getattr("_from_state")?;
        (rebuild, (self.file.to_json(), self.report.clone()))
            .into_pyobject(py)
            .map(|t| t.into_any())
    }

    fn __repr__(&self) -> String {
        let u = &self.file.units;
        let mut s = format!("<fluxcal.Calibration model={}", self.file.model);
        if let Some(fit) = &self.file.fit {
            s += &format!(
                ", n={}, rms {:.4} -> {:.4} {u}",
                fit.n, fit.rms_before, fit.rms_after
            );
            if let Some(cv) = &fit.cv {
                s += &format!(
                    ", {}-fold cv {:.4} ± {:.4} {u}",
                    cv.folds, cv.rms, cv.std_error
                );
            }
            if let Some(c) = &fit.coverage {
                s += &format!(", coverage {}", to_text(&c.level));
            }
            if !fit.converged {
                s += &format!(", NOT converged ({})", to_text(&fit.termination));
            }
        }
        let p = &self.file.params;
        s += &format!(
            ", offset [{:.4}, {:.4}, {:.4}] {u}, scale [{:.6}, {:.6}, {:.6}], angles [{:.5}, {:.5}, {:.5}] deg>",
            p.offset[0], p.offset[1], p.offset[2], p.k[0][0], p.k[1][0], p.k[2][0],
            p.alpha_deg, p.beta_deg, p.gamma_deg
        );
        s
    }
}

/// The covariate values of one call of `apply`, `magnitude` or `eval`, in
/// the order of the calibration's covariates.
struct DriftInputs<'a> {
    covs: &'a [Covariate],
    values: Vec<Vec<f64>>,
    outside: Outside,
}

impl DriftInputs<'_> {
    /// The parameters at sample `k` (`params_at` of its covariates,
    /// handled as `outside` says; "error" was checked before).
    fn params_at(&self, params: &fluxcal::Params, k: usize) -> fluxcal::Params {
        let u: Vec<f64> = self
            .covs
            .iter()
            .zip(&self.values)
            .map(|(c, v)| c.offset_of(v[k], self.outside).0)
            .collect();
        params_at(params, self.covs, &u)
    }
}

impl Calibration {
    /// The covariate values `apply` and `eval` need: None for a static
    /// calibration (given values are then refused); for one with
    /// covariates, each one's (N,) array, checked.
    fn drift_inputs<'a>(
        &'a self,
        n: usize,
        temperature: Option<&Bound<'_, PyAny>>,
        time: Option<&Bound<'_, PyAny>>,
        outside: &str,
    ) -> PyResult<Option<DriftInputs<'a>>> {
        let outside: Outside = outside.parse().map_err(|e| errors::to_py(&e))?;
        let covs = self.file.covariates.as_deref().unwrap_or(&[]);
        let given = [
            (CovariateKind::Temperature, temperature),
            (CovariateKind::Time, time),
        ];
        for (kind, v) in &given {
            if v.is_some() && !covs.iter().any(|c| c.kind == *kind) {
                return Err(InputError::new_err(format!(
                    "{kind}= was given, but the calibration has no {kind} drift (fitted without {kind})"
                )));
            }
        }
        if covs.is_empty() {
            return Ok(None);
        }
        let mut values = Vec::new();
        for c in covs {
            let Some(obj) = given
                .iter()
                .find(|(k, _)| *k == c.kind)
                .and_then(|(_, v)| *v)
            else {
                return Err(InputError::new_err(format!(
                    "the calibration drifts with {} (column '{}', {}): give {}=, an (N,) array of its value per sample",
                    c.kind, c.column, c.unit, c.kind
                )));
            };
            let v = convert::scalars(obj, &c.kind.to_string(), n)?;
            let v = v.as_slice().to_vec();
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return Err(InputError::new_err(format!(
                    "{}[{k}] is {}: covariate values must be finite",
                    c.kind, v[k]
                )));
            }
            if outside == Outside::Error {
                let [lo, hi] = c.range;
                if let Some(k) = v.iter().position(|x| *x < lo || *x > hi) {
                    return Err(InputError::new_err(format!(
                        "{}[{k}] = {} is outside the fitted range {lo} to {hi} {} (outside=\"error\"; \"clamp\" or \"extrapolate\" apply it anyway)",
                        c.kind, v[k], c.unit
                    )));
                }
            }
            values.push(v);
        }
        Ok(Some(DriftInputs {
            covs,
            values,
            outside,
        }))
    }
}

/// A serialisable enum's name as its JSON string ("ok", "cost_converged").
fn to_text(v: &impl serde::Serialize) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => "?".into(),
    }
}
