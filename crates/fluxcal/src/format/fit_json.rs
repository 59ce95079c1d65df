//! The JSON object that reports one fit: what `fluxcal fit --json` prints
//! and what the Python package's `Calibration.report` holds, assembled in
//! one place so that the two cannot drift apart.

use crate::calibrate::robust::{Flagged, RobustSummary};
use crate::calibrate::select::Calibration;
use crate::format::file::CalibrationFile;
use serde_json::{json, Value};
use std::io::{self, Write};

/// The report of one fit as a JSON object, keys in sorted order.
///
/// The keys: `n` (samples read), `n_fitted`, `model`, `n_params`,
/// `rms_before`, `rms_after` and `cv_rms` (reference units, named by
/// `reference_units`; `units` is the readings' unit), `cv`, `iterations`,
/// `termination`, `converged`, `params`, `uncertainty`, `coverage`,
/// `extrapolation`, `robust`, `selection`, `stages`, `skipped_rows`,
/// `output`; `covariates` only for fits with covariates, and
/// `rms_vector_before`/`_after`, `rms_components_before`/`_after` and
/// `alignment` only for fits to a vector reference.
///
/// ```
/// use fluxcal::format::{CalibrationFile, FitJson};
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{calibrate, CalibrateOptions};
///
/// let samples = synthesize_random(&mag3300_params(), 300, 49_000.0, 2.0, &mut rng(1));
/// let cal = calibrate(&samples, &CalibrateOptions::new("linear".parse()?))?;
/// let file = CalibrationFile::from_calibration(&cal, "nT", None);
/// let json = FitJson {
///     calibration: &cal,
///     file: &file,
///     samples: 300,
///     skipped_rows: 0,
///     output: None,
/// };
/// let v: serde_json::Value = serde_json::from_str(&json.to_text())?;
/// assert_eq!(v["model"], "linear");
/// assert_eq!(v["n_params"], 9);
/// assert_eq!(v["units"], "nT");
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, Copy)]
pub struct FitJson<'a> {
    /// The calibration the fit returned.
    pub calibration: &'a Calibration,
    /// Its calibration file (parameters, uncertainty, units).
    pub file: &'a CalibrationFile,
    /// Samples read from the input (`n`; `n_fitted` is the fit's own count).
    pub samples: usize,
    /// Rows the reader skipped as malformed.
    pub skipped_rows: u64,
    /// Where the calibration file was written (`output`: null when nowhere).
    pub output: Option<&'a str>,
}

impl FitJson<'_> {
    /// Writes the object and a newline to `out`. The robust summary's lists
    /// of flagged samples can hold 10^6 entries, and a JSON value tree of
    /// them takes gigabytes, so they are serialised straight to `out`.
    pub fn write(&self, out: &mut dyn Write) -> io::Result<()> {
        let Value::Object(map) = self.value() else {
            unreachable!("json! of braces is an object")
        };
        out.write_all(b"{")?;
        for (i, (key, value)) in map.iter().enumerate() {
            if i > 0 {
                out.write_all(b",")?;
            }
            serde_json::to_writer(&mut *out, key)?;
            out.write_all(b":")?;
            match (key.as_str(), &self.calibration.robust) {
                ("robust", Some(r)) => serde_json::to_writer(&mut *out, &SortedRobust::of(r))?,
                _ => serde_json::to_writer(&mut *out, value)?,
            }
        }
        out.write_all(b"}\n")
    }

    /// The object as text, as [`FitJson::write`] writes it.
    pub fn to_text(&self) -> String {
        let mut text = Vec::new();
        self.write(&mut text)
            .expect("writing to memory cannot fail");
        String::from_utf8(text).expect("serde_json writes UTF-8")
    }

    /// Every key but the robust summary's contents (null in its place).
    fn value(&self) -> Value {
        let (cal, file) = (self.calibration, self.file);
        let report = &cal.report;
        let mut v = json!({
            "n": self.samples,
            "n_fitted": report.n,
            "model": report.model.to_string(),
            "n_params": report.model.n_params(),
            "rms_before": report.rms_before,
            "rms_after": report.rms_after,
            "cv_rms": cal.cv_rms(),
            "cv": file.fit.as_ref().and_then(|f| f.cv.as_ref()),
            "iterations": report.iterations,
            "termination": report.termination,
            "converged": report.termination.converged(),
            "params": file.params,
            "uncertainty": file.uncertainty,
            "coverage": cal.coverage,
            "extrapolation": cal.extrapolation,
            "robust": Value::Null,
            "selection": cal.selection,
            "stages": report.stages,
            "skipped_rows": self.skipped_rows,
            "output": self.output,
            // Of the readings (and offsets), and of the reference (and
            // every RMS, the calibrated output).
            "units": file.units,
            "reference_units": file.reference_units(),
        });
        // Only fits with covariates gain the key: static output is unchanged.
        if let Some(c) = &file.covariates {
            v["covariates"] = json!(c);
        }
        // Only vector-reference fits gain these keys.
        if let Some(vec) = &cal.vector {
            let r = &vec.rms;
            v["rms_vector_before"] = json!(r.rms_vector_before);
            v["rms_vector_after"] = json!(r.rms_vector_after);
            v["rms_components_before"] = json!(r.rms_components_before);
            v["rms_components_after"] = json!(r.rms_components_after);
            v["alignment"] = json!(vec.alignment);
        }
        v
    }
}

/// [`RobustSummary`] with its keys in the sorted order a
/// `serde_json::Value` prints them in, serialised without a value tree.
#[derive(serde::Serialize)]
struct SortedRobust<'a> {
    downweighted: &'a [Flagged],
    #[serde(skip_serializing_if = "Option::is_none")]
    downweighted_by_weight: Option<[usize; 10]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    downweighted_total: Option<usize>,
    fits: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    huber_c: Option<f64>,
    method: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    reject_sigma: Option<f64>,
    rejected: &'a [Flagged],
    #[serde(skip_serializing_if = "Option::is_none")]
    rejected_total: Option<usize>,
    scale: Option<f64>,
}

impl<'a> SortedRobust<'a> {
    fn of(r: &'a RobustSummary) -> Self {
        SortedRobust {
            downweighted: &r.downweighted,
            downweighted_by_weight: r.downweighted_by_weight,
            downweighted_total: r.downweighted_total,
            fits: r.fits,
            huber_c: r.huber_c,
            method: &r.method,
            reject_sigma: r.reject_sigma,
            rejected: &r.rejected,
            rejected_total: r.rejected_total,
            scale: r.scale.is_finite().then_some(r.scale),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::robust::RobustOptions;
    use crate::sim::simulate::{mag3300_params, rng, synthesize_random};
    use crate::{calibrate, CalibrateOptions};

    /// The streamed robust summary is the value tree's text, key for key.
    #[test]
    fn streamed_robust_summary_equals_the_value_tree() {
        let mut samples = synthesize_random(&mag3300_params(), 2000, 49_000.0, 2.0, &mut rng(3));
        samples.f[10] += 5000.0;
        samples.f[20] -= 4000.0;
        let options = CalibrateOptions {
            robust: Some(RobustOptions {
                reject_sigma: Some(5.0),
                ..RobustOptions::default()
            }),
            ..CalibrateOptions::new("poly3".parse().unwrap())
        };
        let cal = calibrate(&samples, &options).unwrap();
        let file = CalibrationFile::from_calibration(&cal, "nT", None);
        let json = FitJson {
            calibration: &cal,
            file: &file,
            samples: 2000,
            skipped_rows: 1,
            output: Some("cal.json"),
        };
        let mut whole = json.value();
        whole["robust"] = json!(cal.robust);
        assert_eq!(json.to_text(), format!("{whole}\n"));
        let robust = cal.robust.as_ref().unwrap();
        assert_eq!(robust.rejected.len(), 2, "{robust:?}");
        assert!(!robust.downweighted.is_empty(), "{robust:?}");
    }
}
