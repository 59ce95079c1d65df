//! The calibration file: parameters in paper Table I units, their
//! uncertainty and the summary of the fit, as JSON that round-trips exactly.

use crate::calibrate::fit::{FitReport, Stage};
use crate::calibrate::select::Calibration;
use crate::csv::{display, read_json_text, write_atomic};
use crate::error::{Error, Result};
use crate::model::alignment::Alignment;
use crate::model::covariate::Covariate;
use crate::model::{ModelSpec, Params, Structure};
use serde::{Deserialize, Serialize};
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

/// The input layout of a calibration file (its `layout` block): how the
/// CSV the calibration was fitted to was read. The unit of the readings is
/// the file's `units` and the covariate columns are the `covariates`
/// blocks' `column`s, so neither is repeated here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputLayout {
    /// The three raw vector columns (`--cols`).
    pub columns: [String; 3],
    /// The scalar reference column (`--ref-col`), when the reference was
    /// a column.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_column: Option<String>,
    /// The constant field magnitude (`--field`), in the reference's unit,
    /// when the reference was a constant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<f64>,
    /// The World Magnetic Model site and date (`--wmm`,
    /// `LAT,LON,ALT_M,YYYY-MM-DD`), when the reference was the model's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wmm: Option<String>,
    /// The geomagnetic model that gave the field at `wmm`'s site, `wmm` or
    /// `igrf` (IGRF-14), as chosen by `--geomag`; absent: the WMM (`--wmm`,
    /// and files written before fluxcal had IGRF-14).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field_model: Option<String>,
    /// The three vector-reference columns (`--ref-cols`), when the
    /// reference was a vector.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_columns: Option<[String; 3]>,
    /// Lines before the header that were ignored (`--skip-lines`);
    /// absent when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub skip_lines: u64,
}

/// Whether a count is 0 (serde's `skip_serializing_if`).
fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl InputLayout {
    /// Checks the block: three different non-empty vector columns, at
    /// most one reference, which names none of the vector columns, a
    /// positive finite constant field, a World Magnetic Model site and
    /// date the model covers, and no vector or reference column that is
    /// also one of `covariates` (the file's covariate columns): one column
    /// read as two things would calibrate with the wrong numbers.
    pub(crate) fn validate(&self, covariates: &[&str]) -> std::result::Result<(), String> {
        let c = &self.columns;
        if c.iter().any(|s| s.trim().is_empty()) || c[0] == c[1] || c[0] == c[2] || c[1] == c[2] {
            return Err(format!(
                "layout.columns must be three different column names, got {}",
                shown_names(c)
            ));
        }
        let references = usize::from(self.reference_column.is_some())
            + usize::from(self.field.is_some())
            + usize::from(self.wmm.is_some())
            + usize::from(self.reference_columns.is_some());
        if references > 1 {
            return Err(
                "layout names more than one reference (reference_column, field, wmm, reference_columns): keep one".into(),
            );
        }
        if let Some(f) = self.field {
            if !(f.is_finite() && f > 0.0) {
                return Err(format!(
                    "layout.field is {f:e}: a constant field magnitude is a positive finite number"
                ));
            }
        }
        if let Some(w) = &self.wmm {
            // The form only (this layer is below the model): the reader
            // that adopts the site checks the model's validity.
            if !site_form(w) {
                return Err(format!(
                    "layout.wmm is '{}', not LAT,LON,ALT_M,YYYY-MM-DD (e.g. 52.51,13.32,50,2026-06-01)",
                    shown(w)
                ));
            }
        }
        match (&self.field_model, &self.wmm) {
            (Some(m), _) if m != "wmm" && m != "igrf" => {
                return Err(format!(
                    "layout.field_model is '{}', not wmm or igrf",
                    shown(m)
                ))
            }
            (Some(_), None) => {
                return Err("layout.field_model is given without the site layout.wmm".into())
            }
            _ => {}
        }
        let mut named: Vec<(&str, &str)> =
            c.iter().map(|s| ("layout.columns", s.as_str())).collect();
        if let Some(r) = &self.reference_column {
            if r.trim().is_empty() {
                return Err("layout.reference_column is empty".into());
            }
            named.push(("layout.reference_column", r));
        }
        if let Some(r) = &self.reference_columns {
            if r.iter().any(|s| s.trim().is_empty()) || r[0] == r[1] || r[0] == r[2] || r[1] == r[2]
            {
                return Err(format!(
                    "layout.reference_columns must be three different column names, got {}",
                    shown_names(r)
                ));
            }
            named.extend(r.iter().map(|s| ("layout.reference_columns", s.as_str())));
        }
        named.extend(covariates.iter().map(|s| ("covariates[].column", *s)));
        for (i, (a, name)) in named.iter().enumerate() {
            if let Some((b, _)) = named[i + 1..].iter().find(|(_, n)| n == name) {
                let by = if a == b {
                    format!("twice in {a}")
                } else {
                    format!("both in {a} and in {b}")
                };
                return Err(format!(
                    "column '{}' is named {by}: one column cannot be read as two things",
                    shown(name)
                ));
            }
        }
        Ok(())
    }
}

/// Whether `w` has the form of a World Magnetic Model site and date,
/// `LAT,LON,ALT_M,YYYY-MM-DD`: three finite numbers, a latitude within
/// ±90°, and a date of digits.
fn site_form(w: &str) -> bool {
    let parts: Vec<&str> = w.split(',').map(str::trim).collect();
    let [lat, lon, alt, date] = parts.as_slice() else {
        return false;
    };
    let number = |t: &str| t.parse::<f64>().ok().filter(|v| v.is_finite());
    let date_ok = {
        let d: Vec<&str> = date.split('-').collect();
        d.len() == 3
            && [4, 2, 2]
                .iter()
                .zip(&d)
                .all(|(n, p)| p.len() == *n && p.bytes().all(|b| b.is_ascii_digit()))
    };
    number(lat).is_some_and(|v| v.abs() <= 90.0)
        && number(lon).is_some()
        && number(alt).is_some()
        && date_ok
}

/// `s` as echoed in a message: its first 40 characters (with `...` when
/// there are more), control characters escaped, so that a hostile name
/// of a megabyte or with terminal escapes stays a short, inert message.
fn shown(s: &str) -> String {
    let head: String = s
        .chars()
        .take(40)
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect();
    if s.chars().nth(40).is_some() {
        format!("{head}...")
    } else {
        head
    }
}

/// Three column names as echoed in a message (each [`shown`]).
fn shown_names(names: &[String; 3]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("'{}'", shown(n))).collect();
    format!("[{}]", quoted.join(", "))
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
        file.alignment = cal.vector.as_ref().map(|v| v.alignment.clone());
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
                extrapolation: None,
                vector: None,
                reference_units: None,
            }),
            alignment: None,
            layout: None,
        }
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
            // The drift groups the model's structure can hold (as the fit
            // refuses them): no angle drift without angles, one common
            // scale drift for the offset structure.
            if spec.structure != Structure::Full && c.coefficients.angles_deg.is_some() {
                return Err(bad(format!(
                    "covariate '{}': model '{}' has no angles, but the file drifts them",
                    c.column, file.model
                )));
            }
            if let (Structure::Offset, Some(s)) = (spec.structure, &c.coefficients.scale) {
                if s[0] != s[1] || s[1] != s[2] {
                    return Err(bad(format!(
                        "covariate '{}': the offset model has one common scale factor, but its scale drifts differ between axes",
                        c.column
                    )));
                }
            }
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
        if let Some(a) = &file.alignment {
            a.validate().map_err(bad)?;
        }
        if let Some(l) = &file.layout {
            let covariates: Vec<&str> = file
                .covariates
                .iter()
                .flatten()
                .map(|c| c.column.as_str())
                .collect();
            l.validate(&covariates).map_err(bad)?;
        }
        check_units(&file.units).map_err(bad)?;
        check_structure(&file.params, spec, &file.model).map_err(bad)?;
        if let Some(u) = &file.uncertainty {
            let drift: usize = file
                .covariates
                .iter()
                .flatten()
                .map(|c| drift_terms(&c.coefficients, spec.structure))
                .sum();
            check_uncertainty(u, &file.params, spec.n_params() + drift).map_err(bad)?;
        }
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

/// The unit names a calibration file may carry: the spellings `--units`
/// (`reference::Unit`) accepts; fluxcal writes nT, uT, mG, G or counts.
/// Only these, since the value is printed into generated code and the
/// HTML report, and a calibration in an unknown unit cannot be checked.
pub const KNOWN_UNITS: &[&str] = &[
    "nT",
    "nt",
    "nanotesla",
    "uT",
    "ut",
    "µT",
    "μT",
    "microtesla",
    "mG",
    "mg",
    "milligauss",
    "G",
    "g",
    "Gs",
    "gauss",
    "counts",
    "count",
    "LSB",
    "lsb",
    "raw",
];

/// Checks a calibration file's `units`: one of [`KNOWN_UNITS`]. Quotes,
/// comment markers, markup, line breaks and unknown names are refused.
pub(crate) fn check_units(units: &str) -> std::result::Result<(), String> {
    if KNOWN_UNITS.contains(&units) {
        return Ok(());
    }
    Err(format!(
        "units '{}' is not a known unit: use one of nT, uT, mG, G, counts",
        units
            .chars()
            .take(32)
            .flat_map(char::escape_default)
            .collect::<String>()
    ))
}

/// The largest condition number of the calibration matrix `T diag(k0)`
/// accepted: beyond it the calibration maps distinct fields to nearly the
/// same output (a scale factor of 0, an angle near 90°), which no fit
/// produces.
const MAX_CONDITION: f64 = 1e8;

/// Checks parameters against the model's structure (no angles for `diag`
/// and `offset`, one common scale factor for `offset`), the angles against
/// their range (non-orthogonality angles are small; beyond ±90° they
/// alias), and the calibration matrix against invertibility.
fn check_structure(p: &Params, spec: ModelSpec, model: &str) -> std::result::Result<(), String> {
    let angles = [
        ("alpha_deg", p.alpha_deg),
        ("beta_deg", p.beta_deg),
        ("gamma_deg", p.gamma_deg),
    ];
    if spec.structure != Structure::Full {
        if let Some((n, v)) = angles.iter().find(|(_, v)| *v != 0.0) {
            return Err(format!(
                "model '{model}' has orthogonal axes, but params.{n} is {v}, not 0"
            ));
        }
    }
    if spec.structure == Structure::Offset && (p.k[0] != p.k[1] || p.k[0] != p.k[2]) {
        return Err(format!(
            "model '{model}' has one common scale factor, but params.k differs between the axes"
        ));
    }
    if let Some((n, v)) = angles.iter().find(|(_, v)| v.abs() >= 90.0) {
        return Err(format!(
            "params.{n} is {v} degrees: a non-orthogonality angle lies between -90 and 90 degrees"
        ));
    }
    let t = crate::model::angle_matrix(
        p.alpha_deg.to_radians(),
        p.beta_deg.to_radians(),
        p.gamma_deg.to_radians(),
    );
    let m = nalgebra::Matrix3::from_fn(|i, j| t[i][j] * p.k[j][0]);
    let sv = m.singular_values();
    let (max, min) = (sv.max(), sv.min());
    let cond = max / min;
    if !(cond.is_finite() && cond <= MAX_CONDITION) {
        return Err(format!(
            "the calibration matrix T diag(k0) is singular or nearly so (condition number {cond:.3e}, limit {MAX_CONDITION:.0e}): a scale factor params.k[i][0] is 0 or an angle is near 90 degrees"
        ));
    }
    Ok(())
}

/// Number of fitted drift terms of one covariate: its order times three
/// offsets, the scale factors (one common factor for the offset structure)
/// and three angles, for the groups it drifts.
fn drift_terms(g: &crate::model::covariate::DriftGroups, structure: Structure) -> usize {
    let scales = if structure == Structure::Offset { 1 } else { 3 };
    g.order()
        * (3 * usize::from(g.offset.is_some())
            + scales * usize::from(g.scale.is_some())
            + 3 * usize::from(g.angles_deg.is_some()))
}

/// Checks that an `uncertainty` section has the parameters' layout: one
/// name per parameter of the model, a square correlation matrix of that
/// size with finite entries, and standard errors shaped like `params`.
fn check_uncertainty(u: &Uncertainty, p: &Params, n: usize) -> std::result::Result<(), String> {
    if u.names.len() != n {
        return Err(format!(
            "uncertainty.names has {} names, but the model has {n} parameters",
            u.names.len()
        ));
    }
    if u.correlation.len() != n {
        return Err(format!(
            "uncertainty.correlation has {} rows, but uncertainty.names has {n} names",
            u.correlation.len()
        ));
    }
    if let Some((i, r)) = u.correlation.iter().enumerate().find(|(_, r)| r.len() != n) {
        return Err(format!(
            "uncertainty.correlation row {} has {} entries, expected {n}",
            i + 1,
            r.len()
        ));
    }
    for i in 0..3 {
        if u.k[i].len() != p.k[i].len() {
            return Err(format!(
                "uncertainty.k[{i}] has {} entries, but params.k[{i}] has {}",
                u.k[i].len(),
                p.k[i].len()
            ));
        }
    }
    if let Some(d) = &u.dependence {
        use crate::calibrate::uncertainty::SeMethod;
        if matches!(d.method, SeMethod::Auto | SeMethod::Iid) {
            return Err(format!(
                "uncertainty.dependence.method is '{}', expected hac or jackknife (iid figures have no dependence block)",
                d.method
            ));
        }
        if d.iid_std_errors.len() != n {
            return Err(format!(
                "uncertainty.dependence.iid_std_errors has {} entries, but uncertainty.names has {n} names",
                d.iid_std_errors.len()
            ));
        }
        let figures = [d.residual_correlation, d.effective_samples];
        if d.iid_std_errors
            .iter()
            .chain(&figures)
            .any(|v| !v.is_finite())
        {
            return Err("an uncertainty.dependence entry is not a finite number".into());
        }
    }
    let angles = [u.alpha_deg, u.beta_deg, u.gamma_deg];
    let all = u
        .correlation
        .iter()
        .flatten()
        .chain(u.k.iter().flatten())
        .chain(&u.offset)
        .chain(angles.iter().flatten());
    if all.into_iter().any(|v| !v.is_finite()) {
        return Err("an uncertainty entry is not a finite number".into());
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> InputLayout {
        InputLayout {
            columns: ["x", "y", "z"].map(String::from),
            reference_column: Some("f".into()),
            field: None,
            wmm: None,
            field_model: None,
            reference_columns: None,
            skip_lines: 0,
        }
    }

    #[test]
    fn a_layout_reads_no_column_as_two_things() {
        assert_eq!(layout().validate(&["T"]), Ok(()));
        let mut l = layout();
        l.reference_column = Some("y".into());
        let e = l.validate(&[]).unwrap_err();
        assert!(
            e.contains("'y'") && e.contains("layout.reference_column"),
            "{e}"
        );
        let e = layout().validate(&["z"]).unwrap_err();
        assert!(
            e.contains("'z'") && e.contains("covariates[].column"),
            "{e}"
        );
        let e = layout().validate(&["T", "T"]).unwrap_err();
        assert!(e.contains("twice in covariates[].column"), "{e}");
        let mut l = layout();
        l.reference_column = None;
        l.reference_columns = Some(["bx", "by", "x"].map(String::from));
        let e = l.validate(&[]).unwrap_err();
        assert!(
            e.contains("'x'") && e.contains("layout.reference_columns"),
            "{e}"
        );
    }

    #[test]
    fn a_layout_site_must_have_the_form_of_a_site_and_date() {
        let with = |w: &str| {
            let mut l = layout();
            l.reference_column = None;
            l.wmm = Some(w.into());
            l.validate(&[])
        };
        assert_eq!(with("-32.89,-68.84,750,2025-08-17"), Ok(()));
        assert!(with("garbage")
            .unwrap_err()
            .contains("LAT,LON,ALT_M,YYYY-MM-DD"));
        // The form only: the model's dates are checked where it is used.
        assert_eq!(with("0,0,0,2099-01-01"), Ok(()));
        assert!(with("91,0,0,2025-01-01").is_err());
        assert!(with("0,0,nan,2025-01-01").is_err());
        assert!(with("0,0,0,2025-1-01").is_err());
        // Echoed shortened and inert.
        let e = with(&"1,\u{1b}".repeat(10_000)).unwrap_err();
        assert!(e.len() < 200 && !e.contains('\u{1b}'), "{e}");
    }

    #[test]
    fn a_layout_field_model_names_a_model_of_its_site() {
        let with = |w: Option<&str>, m: &str| {
            let mut l = layout();
            l.reference_column = None;
            l.wmm = w.map(String::from);
            l.field_model = Some(m.into());
            l.validate(&[])
        };
        let site = Some("28.48,-89.052,0,2003-06-14");
        assert_eq!(with(site, "igrf"), Ok(()));
        assert_eq!(with(site, "wmm"), Ok(()));
        let e = with(site, "auto").unwrap_err();
        assert!(
            e.contains("layout.field_model is 'auto', not wmm or igrf"),
            "{e}"
        );
        let e = with(None, "igrf").unwrap_err();
        assert!(e.contains("without the site layout.wmm"), "{e}");
    }

    #[test]
    fn echoed_names_are_short_and_inert() {
        assert_eq!(shown("x"), "x");
        assert_eq!(shown("a\u{0}\n"), "a\\u{0}\\n");
        assert_eq!(shown(&"a".repeat(41)), format!("{}...", "a".repeat(40)));
        let e = InputLayout {
            columns: ["a".repeat(1 << 20), String::new(), "z".into()],
            ..layout()
        }
        .validate(&[])
        .unwrap_err();
        assert!(e.len() < 200, "{}", e.len());
    }
}
