//! The `Calibration` class: a calibration file's contents (what `fluxcal fit
//! -o` writes) plus, for a fresh fit, the report `fluxcal fit --json` prints.

use crate::convert::{self, Scalars};
use crate::errors::{self, guarded, InputError};
use fluxcal::calibrate::select::Calibration as LibCalibration;
use fluxcal::evaluate::{check_application, EvalOptions};
use fluxcal::format::{CalibrationFile, FitJson};
use fluxcal::model::corrector::Corrector;
use fluxcal::model::covariate::{CovariateKind, Outside};
use fluxcal::samples::{Column, SampleView};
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
        // Components in the reference's frame when the file has an
        // alignment (as `fluxcal apply`).
        let rotation = self.file.alignment.as_ref().map(|a| a.matrix());
        let findings = py.detach(|| {
            guarded(|| {
                let findings = check_application(&self.file, drift.view(m), drift.outside, None)?;
                let c = drift.corrector(&self.file, rotation);
                let values = drift.values(&self.file);
                out.par_chunks_mut(3 * CHUNK)
                    .zip(m.par_chunks(CHUNK))
                    .enumerate()
                    .for_each(|(i, (o, m))| {
                        for (j, (o, x)) in o.chunks_exact_mut(3).zip(m).enumerate() {
                            o.copy_from_slice(&c.apply_at(&values, i * CHUNK + j, *x));
                        }
                    });
                Ok(findings)
            })
        })?;
        errors::warn_findings(py, &findings)?;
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
        let findings = py.detach(|| {
            guarded(|| {
                let findings = check_application(&self.file, drift.view(m), drift.outside, None)?;
                let c = drift.corrector(&self.file, None);
                let values = drift.values(&self.file);
                out.par_chunks_mut(CHUNK)
                    .zip(m.par_chunks(CHUNK))
                    .enumerate()
                    .for_each(|(i, (o, m))| {
                        for (j, (o, x)) in o.iter_mut().zip(m).enumerate() {
                            *o = c.magnitude_at(&values, i * CHUNK + j, *x);
                        }
                    });
                Ok(findings)
            })
        })?;
        errors::warn_findings(py, &findings)?;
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
        let options = EvalOptions {
            outside: drift.outside,
            ..EvalOptions::default()
        };
        let e = py.detach(|| {
            guarded(|| {
                let view = SampleView { f, ..drift.view(m) };
                Ok(fluxcal::evaluate(&self.file, view, &options)?)
            })
        })?;
        errors::warn_findings(py, &e.findings)?;
        let d = from_json_text(py, &e.to_json(&self.file).to_string())?;
        Ok(d.cast_into::<PyDict>()?)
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

/// The covariate columns of one call of `apply`, `magnitude` or `eval`,
/// named and in the units of the calibration's covariates, and how values
/// outside the fitted range are handled.
struct DriftInputs {
    temperature: Option<Column>,
    time: Option<Column>,
    outside: Outside,
}

impl DriftInputs {
    /// The samples `m` with these columns (no reference).
    fn view<'a>(&'a self, m: &'a [[f64; 3]]) -> SampleView<'a> {
        SampleView {
            temperature: self.temperature.as_ref(),
            time: self.time.as_ref(),
            ..SampleView::new(m, &[])
        }
    }

    /// The calibration's corrector for these inputs.
    fn corrector<'a>(
        &self,
        file: &'a CalibrationFile,
        rotation: Option<[[f64; 3]; 3]>,
    ) -> Corrector<'a> {
        let covs = file.covariates.as_deref().unwrap_or(&[]);
        Corrector::new(&file.params, covs, self.outside, rotation)
    }

    /// The values of each column, in the order of the calibration's
    /// covariates (checked by the library before use).
    fn values<'a>(&'a self, file: &CalibrationFile) -> Vec<&'a [f64]> {
        let covs = file.covariates.as_deref().unwrap_or(&[]);
        covs.iter()
            .filter_map(|c| match c.kind {
                CovariateKind::Temperature => self.temperature.as_ref(),
                CovariateKind::Time => self.time.as_ref(),
            })
            .map(|c| &c.values[..])
            .collect()
    }
}

impl Calibration {
    /// The covariate arrays given to `apply`, `magnitude` or `eval` as
    /// columns named as the calibration's covariates (the library checks
    /// them: present, finite, inside the range under outside="error").
    fn drift_inputs(
        &self,
        n: usize,
        temperature: Option<&Bound<'_, PyAny>>,
        time: Option<&Bound<'_, PyAny>>,
        outside: &str,
    ) -> PyResult<DriftInputs> {
        let outside: Outside = outside.parse().map_err(|e| errors::to_py(&e))?;
        let covs = self.file.covariates.as_deref().unwrap_or(&[]);
        let column = |kind: CovariateKind,
                      given: Option<&Bound<'_, PyAny>>|
         -> PyResult<Option<Column>> {
            let Some(obj) = given else {
                if let Some(c) = covs.iter().find(|c| c.kind == kind) {
                    return Err(InputError::new_err(format!(
                        "the calibration drifts with {} (column '{}', {}): give {}=, an (N,) array of its value per sample",
                        c.kind, c.column, c.unit, c.kind
                    )));
                }
                return Ok(None);
            };
            let values = convert::scalars(obj, &kind.to_string(), n)?
                .as_slice()
                .to_vec();
            let (name, unit) = covs
                .iter()
                .find(|c| c.kind == kind)
                .map_or((kind.to_string(), String::new()), |c| {
                    (c.column.clone(), c.unit.clone())
                });
            Ok(Some(Column { name, unit, values }))
        };
        Ok(DriftInputs {
            temperature: column(CovariateKind::Temperature, temperature)?,
            time: column(CovariateKind::Time, time)?,
            outside,
        })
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
