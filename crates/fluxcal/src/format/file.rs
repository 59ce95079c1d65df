//! The calibration file: parameters in paper Table I units, their
//! uncertainty and the summary of the fit, as JSON that round-trips exactly.

use crate::calibrate::fit::{FitReport, Stage};
use crate::calibrate::select::Calibration;
use crate::csv::{display, open_input, write_atomic};
use crate::error::{Error, Result};
use crate::model::covariate::Covariate;
use crate::model::{ModelSpec, Params, Structure};
use serde::{Deserialize, Serialize};
use std::io::{self, Read};
use std::path::Path;

/// The `format` value of a calibration file.
pub const FORMAT: &str = "fluxcal-calibration";
/// The calibration-file version of a calibration without covariates.
pub const VERSION: u32 = 1;
/// The version of a file with a `covariates` block: fluxcal builds that
/// read only [`VERSION`] refuse it ("version 2 is not supported").
pub const VERSION_COVARIATES: u32 = 2;

/// Standard errors in paper units, in the layout of [`Params`], with the
/// correlation matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Uncertainty {
    /// Standard errors of `k[i][n]`, (input unit)^-n.
    pub k: [Vec<f64>; 3],
    /// Standard error of alpha, degrees (absent when the model fixes it).
    pub alpha_deg: Option<f64>,
    /// Standard error of beta, degrees.
    pub beta_deg: Option<f64>,
    /// Standard error of gamma, degrees.
    pub gamma_deg: Option<f64>,
    /// Standard errors of the offsets, input units.
    pub offset: [f64; 3],
    /// Parameter names, in the order of `correlation`.
    pub names: Vec<String>,
    /// Correlation matrix, rows in the order of `names`.
    pub correlation: Vec<Vec<f64>>,
}

impl Uncertainty {
    /// The uncertainty of a fit, when its covariance exists.
    pub fn from_report(report: &FitReport) -> Option<Uncertainty> {
        let se = report.std_errors.as_ref()?;
        let corr = report.correlation()?;
        let n = se.len();
        let split = report.model.split(se);
        let angle = |i: usize| split.angles.map(|a| a[i]);
        Some(Uncertainty {
            k: split.k,
            alpha_deg: angle(0),
            beta_deg: angle(1),
            gamma_deg: angle(2),
            offset: split.offset,
            names: report.param_names.clone(),
            correlation: (0..n).map(|i| corr[i * n..(i + 1) * n].to_vec()).collect(),
        })
    }
}

/// How a calibration was fitted (the `fit` section of the file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitSummary {
    /// Number of samples.
    pub n: usize,
    /// Eq. 8 RMS before calibration, reference units.
    pub rms_before: f64,
    /// Eq. 8 RMS after calibration (in-sample), reference units.
    pub rms_after: f64,
    /// LM iterations over all stages.
    pub iterations: usize,
    /// Why the last LM stage stopped.
    pub termination: crate::calibrate::fit::Termination,
    /// Whether it converged.
    pub converged: bool,
    /// The linear start and each LM stage.
    pub stages: Vec<Stage>,
    /// The input the calibration was fitted to, as given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input: Option<String>,
    /// Cross-validated (out-of-sample) RMS, when computed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cv: Option<crate::calibrate::crossval::CvSummary>,
    /// Orientation coverage of the samples for the model, when assessed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coverage: Option<crate::calibrate::coverage::Coverage>,
    /// Robust fitting: method, scale, down-weighted and rejected samples.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust: Option<crate::calibrate::robust::RobustSummary>,
    /// The `--model auto` comparison, when the model was chosen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<crate::calibrate::select::Selection>,
}

/// A calibration file: `{"format": "fluxcal-calibration", "version": 1,
/// "model": .., "units": .., "params": {..}, "uncertainty": {..}, "fit": {..}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`VERSION`], or [`VERSION_COVARIATES`] with covariates.
    pub version: u32,
    /// Model name (`linear`, `poly3`, ...).
    pub model: String,
    /// Unit of the raw readings (`nT`, `uT`, `counts`, ...).
    pub units: String,
    /// The parameters, paper Table I units.
    pub params: Params,
    /// Standard errors and correlations, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Uncertainty>,
    /// How it was fitted, when it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSummary>,
    /// One block per covariate whose drifts were fitted (version 2 only):
    /// `params` then hold the parameters at the covariates' reference
    /// values ([`crate::model::covariate`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariates: Option<Vec<Covariate>>,
}

impl CalibrationFile {
    /// The calibration file of a checked calibration, with cross-validation,
    /// coverage, robust and selection figures in its `fit` section.
    pub fn from_calibration(
        cal: &Calibration,
        units: &str,
        input: Option<&str>,
    ) -> CalibrationFile {
        let mut file = CalibrationFile::from_report(&cal.report, units, input);
        if let Some(fit) = file.fit.as_mut() {
            fit.cv = cal.cv.as_ref().map(|c| c.summary(cal.kept.as_deref()));
            fit.coverage = Some(cal.coverage.clone());
            fit.robust = cal.robust.clone();
            fit.selection = cal.selection.clone();
        }
        file
    }

    /// A calibration file for a fit.
    pub fn from_report(report: &FitReport, units: &str, input: Option<&str>) -> CalibrationFile {
        let covariates = report.drift.as_ref().map(|d| d.covariates.clone());
        CalibrationFile {
            format: FORMAT.into(),
            version: if covariates.is_some() {
                VERSION_COVARIATES
            } else {
                VERSION
            },
            covariates,
            model: report.model.to_string(),
            units: units.into(),
            params: report.params.clone(),
            uncertainty: Uncertainty::from_report(report),
            fit: Some(FitSummary {
                n: report.n,
                rms_before: report.rms_before,
                rms_after: report.rms_after,
                iterations: report.iterations,
                termination: report.termination,
                converged: report.termination.converged(),
                stages: report.stages.clone(),
                input: input.map(String::from),
                cv: None,
                coverage: None,
                robust: None,
                selection: None,
            }),
        }
    }

    /// The model named in the file.
    pub fn spec(&self) -> Result<ModelSpec> {
        self.model.parse()
    }

    /// Parses and validates a calibration file's text; `path` names it in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<CalibrationFile> {
        let bad = |message: String| Error::CalibrationFile {
            path: display(path),
            message,
        };
        if text.trim().is_empty() {
            return Err(bad("the file is empty".into()));
        }
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| bad(json_message(&e)))?;
        let format = value.get("format").and_then(|v| v.as_str());
        if format != Some(FORMAT) {
            return Err(bad(match format {
                Some(other) => format!("its format is '{other}', expected '{FORMAT}'"),
                None => format!("it has no \"format\": \"{FORMAT}\" field"),
            }));
        }
        match value.get("version").and_then(|v| v.as_u64()) {
            Some(v) if v == VERSION as u64 || v == VERSION_COVARIATES as u64 => {}
            Some(v) => {
                return Err(bad(format!(
                    "version {v} is not supported; this fluxcal reads versions {VERSION} and {VERSION_COVARIATES} (with covariates)"
                )))
            }
            None => return Err(bad("it has no integer \"version\" field".into())),
        }
        let file: CalibrationFile =
            serde_json::from_str(text).map_err(|e| bad(json_message(&e)))?;
        let spec = file.spec().map_err(|e| bad(e.to_string()))?;
        file.params.validate().map_err(bad)?;
        match (&file.covariates, file.version) {
            (Some(_), VERSION) => {
                return Err(bad(format!(
                    "it has a \"covariates\" block, which needs version {VERSION_COVARIATES}"
                )))
            }
            (None, VERSION_COVARIATES) => {
                return Err(bad(format!(
                    "version {VERSION_COVARIATES} needs a \"covariates\" block"
                )))
            }
            _ => {}
        }
        for c in file.covariates.iter().flatten() {
            c.coefficients
                .validate()
                .map_err(|e| bad(format!("covariate '{}': {e}", c.column)))?;
            if !(c.reference.is_finite() && c.range[0] <= c.range[1]) {
                return Err(bad(format!(
                    "covariate '{}': the reference and range must be finite with range[0] <= range[1]",
                    c.column
                )));
            }
        }
        let orders = file.params.orders();
        if spec.structure != Structure::Offset && orders != spec.orders {
            return Err(bad(format!(
                "model '{}' has scale-factor orders {:?} but params.k has orders {:?}",
                file.model, spec.orders, orders
            )));
        }
        Ok(file)
    }

    /// Reads and validates a calibration file.
    pub fn read(path: &Path) -> Result<CalibrationFile> {
        let mut text = String::new();
        open_input(path)?
            .read_to_string(&mut text)
            .map_err(|source| {
                if source.kind() == io::ErrorKind::InvalidData {
                    Error::CalibrationFile {
                        path: display(path),
                        message: "it is not UTF-8 text".into(),
                    }
                } else {
                    Error::Io {
                        path: path.into(),
                        error: source,
                    }
                }
            })?;
        CalibrationFile::from_json(&text, path)
    }

    /// The file's JSON text (every f64 round-trips exactly).
    pub fn to_json(&self) -> String {
        let mut s =
            serde_json::to_string_pretty(self).expect("a calibration file always serialises");
        s.push('\n');
        s
    }

    /// Writes the file atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        write_atomic(path, self.to_json().as_bytes())
    }
}

/// A JSON error in words: an early end of the text says the file is truncated.
pub(super) fn json_message(e: &serde_json::Error) -> String {
    if e.is_eof() {
        format!(
            "the text ends unexpectedly at line {} column {}: the file is truncated or incomplete",
            e.line(),
            e.column()
        )
    } else {
        e.to_string()
    }
}

/// Reads sensor parameters for the simulator: either a calibration file
/// (its `params`) or a bare object in the calibration file's `params`
/// schema (`{"k": [[..],[..],[..]], "alpha_deg": .., ..}`).
pub fn read_params(path: &Path) -> Result<Params> {
    let mut text = String::new();
    open_input(path)?
        .read_to_string(&mut text)
        .map_err(|error| Error::Io {
            path: path.into(),
            error,
        })?;
    let bad = |message: String| Error::CalibrationFile {
        path: display(path),
        message,
    };
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("{e}")))?;
    if value.get("format").is_some() {
        return Ok(CalibrationFile::from_json(&text, path)?.params);
    }
    let params: Params = serde_json::from_value(value).map_err(|e| {
        bad(format!(
            "neither a calibration file nor a params object ({{\"k\": [[..], [..], [..]], \"alpha_deg\": .., \"beta_deg\": .., \"gamma_deg\": .., \"offset\": [..]}}): {e}"
        ))
    })?;
    params.validate().map_err(bad)?;
    Ok(params)
}
