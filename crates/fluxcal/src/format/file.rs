//! The calibration file: parameters in paper Table I units, their
//! uncertainty and the summary of the fit, as JSON that round-trips exactly.

use crate::calibrate::fit::{FitReport, Stage};
use crate::calibrate::select::Calibration;
use crate::csv::{display, read_json_text, write_atomic};
use crate::error::{Error, Result};
use crate::model::alignment::Alignment;
use crate::model::covariate::Covariate;
use crate::model::{ModelSpec, Params};
use serde::{Deserialize, Serialize};
use std::path::Path;

use super::layout::InputLayout;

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
    /// How the standard errors and correlations above allow for dependent
    /// residuals ([`crate::calibrate::uncertainty`]); absent when they are
    /// the independent-residual (iid) figures, as in files written before
    /// fluxcal recorded the method.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dependence: Option<Dependence>,
}

/// The dependent-residual method of an [`Uncertainty`], with the iid
/// standard errors beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dependence {
    /// `hac` or `jackknife`.
    pub method: crate::calibrate::uncertainty::SeMethod,
    /// Lag-1 correlation of the residuals.
    pub residual_correlation: f64,
    /// HAC bandwidth (Bartlett weights `1 − l/lags`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lags: Option<usize>,
    /// Jackknife blocks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blocks: Option<usize>,
    /// Effective number of independent samples (see
    /// [`crate::calibrate::uncertainty::SeSummary::effective_samples`]).
    pub effective_samples: f64,
    /// The independent-residual standard errors, in the order of `names`.
    pub iid_std_errors: Vec<f64>,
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
            dependence: report
                .se
                .as_ref()
                .filter(|s| s.method != crate::calibrate::uncertainty::SeMethod::Iid)
                .map(|s| Dependence {
                    method: s.method,
                    residual_correlation: s.residual_correlation,
                    lags: s.lags,
                    blocks: s.blocks,
                    effective_samples: s.effective_samples,
                    iid_std_errors: s.iid_std_errors.clone(),
                }),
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
    pub termination: crate::solve::lm::Termination,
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
    /// What the parameter covariance predicts away from the data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extrapolation: Option<crate::calibrate::extrapolation::Extrapolation>,
    /// Vector and scalar RMS figures of a vector-reference fit (the
    /// stages' RMS are then vector RMS values).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vector: Option<crate::calibrate::vector::VectorRms>,
    /// Unit of the reference the fit used, and so of the calibrated output
    /// and every RMS ([`crate::reference::ReferenceSource::unit`]); absent
    /// when it is the readings' unit `units` (files written before fluxcal
    /// recorded it assumed so).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_units: Option<String>,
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
    /// The rotation from the sensor's orthogonalised frame to the frame of
    /// the vector reference the calibration was fitted to
    /// ([`crate::model::alignment`]); absent for a scalar fit. `apply`
    /// outputs components in that frame when it is present.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alignment: Option<Alignment>,
    /// How the samples were read from the file the calibration was fitted
    /// to (columns, reference, preamble lines): `apply`, `eval` and
    /// `report` read their input the same way unless told otherwise.
    /// Absent in files written before fluxcal recorded it (the readers'
    /// defaults then apply).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<InputLayout>,
}

/// The most values (counted as the `,` outside strings) a calibration or
/// parameter file may hold. A calibration has a few hundred; a file of 16
/// MiB written by fluxcal, the largest read, a few hundred thousand (the
/// robust fit's flagged samples, four fields of about 40 bytes each). The
/// typed parse takes up to 32 bytes per value, so the cap bounds it at
/// about 64 MB whatever the file's shape (2 million `[]` or `0` would
/// otherwise take 8 to 24 bytes of memory per 2 or 3 bytes of text).
const MAX_JSON_VALUES: usize = 2_000_000;

/// Refuses a text with more than [`MAX_JSON_VALUES`] values, in one pass
/// over its bytes that stores nothing.
fn check_size_of_values(text: &str) -> std::result::Result<(), String> {
    let (mut values, mut in_string, mut escaped) = (0usize, false, false);
    for &b in text.as_bytes() {
        if in_string {
            if escaped {
                escaped = false;
            } else if b == b'\\' {
                escaped = true;
            } else if b == b'"' {
                in_string = false;
            }
        } else if b == b'"' {
            in_string = true;
        } else if b == b',' {
            values += 1;
            if values > MAX_JSON_VALUES {
                return Err(format!(
                    "it holds more than {MAX_JSON_VALUES} values (a calibration holds a few hundred)"
                ));
            }
        }
    }
    Ok(())
}

/// The fields of a calibration file read before the rest: serde skips
/// every other field without storing it, and these two stay unparsed
/// slices of the text.
#[derive(Default, Deserialize)]
struct Header<'a> {
    #[serde(borrow, default)]
    format: Option<&'a serde_json::value::RawValue>,
    #[serde(borrow, default)]
    version: Option<&'a serde_json::value::RawValue>,
}

impl CalibrationFile {
    /// The calibration file of a checked calibration, with cross-validation,
    /// coverage, robust and selection figures in its `fit` section.
    ///
    /// ```
    /// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
    /// use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
    ///
    /// let data = synthesize_random(&mag3300_params(), 500, 49_000.0, 1.0, &mut rng(2));
    /// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR)))?;
    /// let file = CalibrationFile::from_calibration(&cal, "nT", Some("run.csv"));
    /// let fit = file.fit.as_ref().expect("a fitted file has its summary");
    /// assert_eq!((fit.n, fit.input.as_deref()), (500, Some("run.csv")));
    /// assert!(fit.cv.is_some() && fit.coverage.is_some());
    /// # Ok::<(), fluxcal::Error>(())
    /// ```
    pub fn from_calibration(
        cal: &Calibration,
        units: &str,
        input: Option<&str>,
    ) -> CalibrationFile {
        let mut file = CalibrationFile::from_report(&cal.report, units, input);
        if let Some(fit) = file.fit.as_mut() {
            fit.cv = cal.cv.as_ref().map(|c| c.summary());
            fit.coverage = Some(cal.coverage.clone());
            fit.robust = cal.robust.clone();
            fit.selection = cal.selection.clone();
            fit.extrapolation = cal.extrapolation.clone();
            fit.vector = cal.vector.as_ref().map(|v| v.rms);
        }
        file.alignment = cal.vector.as_ref().map(|v| v.alignment.reduced());
        file
    }

    /// A calibration file for a fit, its angles reduced to their exact
    /// equivalents in the range the file holds (a multiple of 360 degrees;
    /// gamma mirrored to `180 - gamma` with beta + 180, the same angle
    /// matrix). [`CalibrationFile::from_fit`] also checks it.
    pub fn from_report(report: &FitReport, units: &str, input: Option<&str>) -> CalibrationFile {
        let covariates = report.drift.as_ref().map(|d| d.covariates.clone());
        let mut file = CalibrationFile {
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
                extrapolation: None,
                vector: None,
                reference_units: None,
            }),
            alignment: None,
            layout: None,
        };
        super::fitted::reduce_angles(&mut file);
        file
    }

    /// A calibration file of `params` alone (readings in `units`), without
    /// a fit summary or uncertainty: e.g. a simulated sensor's truth, which
    /// `eval`, `apply` and `export` read as they read a fitted file. The
    /// model is named from the parameters' scale-factor orders.
    ///
    /// ```
    /// use fluxcal::{CalibrationFile, Params};
    ///
    /// let file = CalibrationFile::from_params(&Params::identity(), "nT")?;
    /// let back = CalibrationFile::from_json(&file.to_json(), "truth.json".as_ref())?;
    /// assert_eq!((back.params, back.fit), (Params::identity(), None));
    /// # Ok::<(), fluxcal::Error>(())
    /// ```
    pub fn from_params(params: &Params, units: &str) -> Result<CalibrationFile> {
        Ok(CalibrationFile {
            format: FORMAT.into(),
            version: VERSION,
            covariates: None,
            alignment: None,
            layout: None,
            model: ModelSpec::full_with_orders(params.orders())?.to_string(),
            units: units.into(),
            params: params.clone(),
            uncertainty: None,
            fit: None,
        })
    }

    /// Unit of the reference, the calibrated output and every RMS: the
    /// fit's `reference_units` when recorded, else the readings' `units`.
    pub fn reference_units(&self) -> &str {
        self.fit
            .as_ref()
            .and_then(|f| f.reference_units.as_deref())
            .unwrap_or(&self.units)
    }

    /// Records `reference` as the reference unit (kept out of the file when
    /// it equals the readings' unit, so that such files do not change).
    pub fn set_reference_units(&mut self, reference: &str) {
        if let Some(fit) = self.fit.as_mut() {
            fit.reference_units = (reference != self.units).then(|| reference.to_string());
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
        check_size_of_values(text).map_err(bad)?;
        // Format and version first, from a pass that stores nothing else:
        // a JSON value tree of a hostile 16 MiB file (an array of 8 million
        // zeros) takes 20 times its size, the typed parse below a few.
        let header = match serde_json::from_str::<Header>(text) {
            Ok(h) => h,
            Err(e) if e.classify() == serde_json::error::Category::Data => Header::default(),
            Err(e) => return Err(bad(json_message(&e))),
        };
        let format = header
            .format
            .and_then(|r| serde_json::from_str::<String>(r.get()).ok());
        if format.as_deref() != Some(FORMAT) {
            return Err(bad(match format {
                Some(other) => format!(
                    "its format is '{}', expected '{FORMAT}'",
                    other.chars().take(40).collect::<String>()
                ),
                None => format!("it has no \"format\": \"{FORMAT}\" field"),
            }));
        }
        match header.version.and_then(|r| r.get().parse::<u64>().ok()) {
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
        file.validate().map_err(bad)?;
        Ok(file)
    }

    /// Reads and validates a calibration file.
    ///
    /// ```
    /// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
    /// use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
    ///
    /// let data = synthesize_random(&mag3300_params(), 2000, 49_000.0, 1.0, &mut rng(5));
    /// let options = CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR));
    /// let cal = calibrate(&data, &options)?;
    /// let file = CalibrationFile::from_calibration(&cal, "nT", None);
    /// let path = std::env::temp_dir().join(format!("fluxcal-doc-{}.json", std::process::id()));
    /// std::fs::write(&path, file.to_json())?;
    /// // Every number reads back exactly.
    /// assert_eq!(CalibrationFile::read(&path)?, file);
    /// std::fs::remove_file(&path)?;
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn read(path: &Path) -> Result<CalibrationFile> {
        let text = read_json_text(path)?;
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
    let text = read_json_text(path)?;
    let bad = |message: String| Error::CalibrationFile {
        path: display(path),
        message,
    };
    // As in `from_json`, no JSON value tree: a pass that stores nothing
    // says whether it is a calibration file, then one typed parse.
    check_size_of_values(&text).map_err(bad)?;
    match serde_json::from_str::<Header>(&text) {
        Ok(h) if h.format.is_some() => return Ok(CalibrationFile::from_json(&text, path)?.params),
        Err(e) if e.classify() != serde_json::error::Category::Data => {
            return Err(bad(format!("{e}")))
        }
        _ => {}
    }
    let params: Params = serde_json::from_str(&text).map_err(|e| {
        bad(format!(
            "neither a calibration file nor a params object ({{\"k\": [[..], [..], [..]], \"alpha_deg\": .., \"beta_deg\": .., \"gamma_deg\": .., \"offset\": [..]}}): {e}"
        ))
    })?;
    params.validate().map_err(bad)?;
    Ok(params)
}
