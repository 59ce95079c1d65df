//! How well a calibration file does on samples, and what a user must know
//! about applying it there: the one implementation behind `fluxcal eval`,
//! `fluxcal apply`'s warnings, the report and the Python package's
//! `Calibration.eval` and `apply`.
//!
//! The figures are paper eq. 8's RMS of `|m| - F` before and `|B| - F`
//! after calibration, and with a vector reference the RMS of `m - B_ref`
//! and `R B - B_ref` (all and per component). The findings say where the
//! calibration is extrapolated: directions or calibrated magnitudes its
//! fit never saw, covariate values outside the fitted range, a reference
//! in another unit, a vector reference whose columns are not the
//! calibration's frame, and what the file records of a forced or
//! unconverged fit.

mod fit_findings;
pub use fit_findings::{fit_findings, units_findings};

use crate::calibrate::coverage::Level;
use crate::calibrate::extrapolation::{Extrapolation, OutsideCounter, FIELD_MARGIN};
use crate::error::{Error, Result};
use crate::finding::{rounded, Finding, FindingKind};
use crate::format::CalibrationFile;
use crate::model::corrector::Corrector;
use crate::model::covariate::{Covariate, CovariateKind, Outside, OutsideCounts};
use crate::model::{metrics, norm};
use crate::samples::{Column, SampleView};

/// Significant digits of a covariate range in a message.
const RANGE_DIGITS: usize = 5;

/// How [`evaluate`] treats the samples.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalOptions {
    /// Covariate values outside the fitted range: clamped (the default),
    /// extrapolated, or an error.
    pub outside: Outside,
    /// The unit of the samples' reference, when known (e.g. `nT`); a
    /// finding when it is not the calibration's.
    pub reference_units: Option<String>,
    /// What the samples are called in messages (a file name); `None`:
    /// "the samples".
    pub input: Option<String>,
}

/// Vector figures of an evaluation against a vector reference.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorEvaluation {
    /// RMS of `|m - B_ref|` (eq. 8's divisor), reference units.
    pub before: f64,
    /// RMS of `|R B - B_ref|`, reference units.
    pub after: f64,
    /// Per-component RMS before, x y z.
    pub components_before: [f64; 3],
    /// Per-component RMS after, x y z.
    pub components_after: [f64; 3],
    /// Whether `B` was rotated to the reference's frame (the file has an
    /// alignment); otherwise compared in the sensor's frame.
    pub aligned: bool,
}

/// The result of [`evaluate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Number of samples.
    pub n: usize,
    /// RMS of `|m| - F` (eq. 8), in the readings' unit against the reference.
    pub rms_before: f64,
    /// RMS of `|B| - F` (eq. 8), reference units.
    pub rms_after: f64,
    /// With a vector reference: the vector figures.
    pub vector: Option<VectorEvaluation>,
    /// Samples (calibrated without drifts) in directions the fit never
    /// saw, and with a calibrated magnitude beyond the fit's range ±
    /// [`FIELD_MARGIN`]; `None` when the file does not record its fit's
    /// coverage.
    pub outside: Option<(usize, usize)>,
    /// Samples outside each covariate's fitted range.
    pub outside_covariates: Vec<u64>,
    /// The unit of the figures after calibration.
    pub reference_units: String,
    /// What the user should know, in the order found.
    pub findings: Vec<Finding>,
}

impl Evaluation {
    /// The JSON object of `fluxcal eval --json` and Python's
    /// `Calibration.eval` (without the reader's `skipped_rows`).
    pub fn to_json(&self, cal: &CalibrationFile) -> serde_json::Value {
        let mut v = serde_json::json!({
            "n": self.n,
            "model": cal.model,
            "units": cal.units,
            "rms_before": self.rms_before,
            "rms_after": self.rms_after,
            "reference_units": self.reference_units,
        });
        if let Some((cells, field)) = self.outside {
            v["outside_directions"] = cells.into();
            v["outside_field"] = field.into();
        }
        if let Some(x) = &self.vector {
            v["rms_vector_before"] = serde_json::json!(x.before);
            v["rms_vector_after"] = serde_json::json!(x.after);
            v["rms_components_before"] = serde_json::json!(x.components_before);
            v["rms_components_after"] = serde_json::json!(x.components_after);
            v["frame"] = serde_json::json!(if x.aligned { "reference" } else { "sensor" });
        }
        v
    }
}

/// The column of covariate `c` in `view`.
fn column_of<'a>(view: &SampleView<'a>, kind: CovariateKind) -> Option<&'a Column> {
    match kind {
        CovariateKind::Temperature => view.temperature,
        CovariateKind::Time => view.time,
    }
}

/// "line N" of sample `k` when the lines are known, else "sample k".
fn where_is(view: &SampleView, k: usize) -> String {
    match view.lines().and_then(|l| l.get(k)) {
        Some(line) => format!("line {line}"),
        None => format!("sample {k}"),
    }
}

/// The values of each covariate of `covs` in `view`, checked: present,
/// of the samples' length, finite; no covariate given that the
/// calibration does not drift with.
pub fn covariate_values<'a>(covs: &[Covariate], view: &SampleView<'a>) -> Result<Vec<&'a [f64]>> {
    for kind in [CovariateKind::Temperature, CovariateKind::Time] {
        if column_of(view, kind).is_some() && !covs.iter().any(|c| c.kind == kind) {
            return Err(Error::InvalidData(format!(
                "{kind} values were given, but the calibration has no {kind} drift (it was fitted without {kind})"
            )));
        }
    }
    let mut out = Vec::with_capacity(covs.len());
    for c in covs {
        let Some(col) = column_of(view, c.kind) else {
            return Err(Error::InvalidData(format!(
                "the calibration drifts with {} (column '{}', {}): give its value for every sample",
                c.kind, c.column, c.unit
            )));
        };
        if col.values.len() != view.len() {
            return Err(Error::InvalidData(format!(
                "the {} column '{}' has {} values for {} samples",
                c.kind,
                col.name,
                col.values.len(),
                view.len()
            )));
        }
        if let Some(k) = col.values.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidData(format!(
                "the {} column '{}' is {} at {}: covariate values must be finite",
                c.kind,
                col.name,
                col.values[k],
                where_is(view, k)
            )));
        }
        out.push(&col.values[..]);
    }
    Ok(out)
}

/// Evaluates the calibration `cal` on `view` (readings, reference, and
/// the covariate columns the calibration drifts with).
///
/// ```
/// use fluxcal::evaluate::{evaluate, EvalOptions};
/// use fluxcal::format::CalibrationFile;
/// use fluxcal::{Params, SampleView};
///
/// let file = CalibrationFile::from_params(&Params::identity(), "nT")?;
/// let m = [[49_000.0, 0.0, 0.0], [0.0, 49_010.0, 0.0], [0.0, 0.0, 48_990.0]];
/// let f = [49_000.0; 3];
/// let e = evaluate(&file, SampleView::new(&m, &f), &EvalOptions::default())?;
/// assert!((e.rms_after - 10.0).abs() < 1e-9);
/// assert!(e.findings.is_empty());
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn evaluate(
    cal: &CalibrationFile,
    view: SampleView<'_>,
    options: &EvalOptions,
) -> Result<Evaluation> {
    let covs = cal.covariates.as_deref().unwrap_or(&[]);
    let values = covariate_values(covs, &view)?;
    let rotation = cal.alignment.as_ref().map(|a| a.matrix());
    let corrector = Corrector::new(&cal.params, covs, options.outside, rotation);
    let mut findings = calibration_findings(cal);
    let counts = outside_covariate_counts(covs, &values, options.outside);
    let names: Vec<String> = covs
        .iter()
        .map(|c| column_of(&view, c.kind).map_or_else(|| c.column.clone(), |col| col.name.clone()))
        .collect();
    if let Some(k) = counts.first.filter(|_| options.outside == Outside::Error) {
        if let Some(e) = covariate_refusal(
            covs,
            &names,
            &counts,
            options.input.as_deref(),
            &where_is(&view, k),
        ) {
            return Err(e);
        }
    }
    findings.extend(covariate_findings(covs, &names, &counts, options.outside));
    let (m, f) = (view.m, view.f);
    let rms_before = metrics::rms_before(m, f);
    let rms_after = if covs.is_empty() {
        metrics::rms_after(&cal.params, m, f)
    } else {
        let ss: f64 = (0..m.len())
            .map(|k| (corrector.magnitude_at(&values, k, m[k]) - f[k]).powi(2))
            .sum();
        if m.len() < 2 {
            f64::NAN
        } else {
            (ss / (m.len() - 1) as f64).sqrt()
        }
    };
    if !(rms_before.is_finite() && rms_after.is_finite()) {
        check_finite(
            cal,
            &view,
            options.input.as_deref().unwrap_or("the samples"),
        )?;
        return Err(Error::InvalidData(format!(
            "{}: the RMS overflows (before {rms_before:e}, after {rms_after:e}): the readings are far outside the range the calibration was fitted on",
            options.input.as_deref().unwrap_or("the samples")
        )));
    }
    let vector = view.reference.map(|r| {
        let (before, components_before) = metrics::vector_rms(m, &r.values, |_, x| x);
        let (after, components_after) =
            metrics::vector_rms(m, &r.values, |k, x| corrector.apply_at(&values, k, x));
        VectorEvaluation {
            before,
            after,
            components_before,
            components_after,
            aligned: rotation.is_some(),
        }
    });
    if let (Some(r), Some(a)) = (view.reference, &cal.alignment) {
        if r.columns != a.frame {
            findings.push(frame_finding(&r.columns, &a.frame));
        }
    }
    let outside = cal
        .fit
        .as_ref()
        .and_then(|s| s.extrapolation.as_ref())
        .map(|x| {
            let counted = count_outside(cal, x, m);
            let label = options.input.as_deref().unwrap_or("the samples");
            findings.extend(outside_findings(cal, x, m.len() as u64, counted, label));
            counted
        });
    let reference_units = options
        .reference_units
        .clone()
        .unwrap_or_else(|| cal.reference_units().to_string());
    findings.extend(reference_units_finding(cal, &reference_units));
    Ok(Evaluation {
        n: m.len(),
        rms_before,
        rms_after,
        vector,
        outside,
        outside_covariates: counts.counts,
        reference_units,
        findings,
    })
}

/// What applying `cal` to the readings of `view` (and the covariate
/// columns it drifts with; the reference is not used) should warn of:
/// covariate values outside the fitted range, handled as `outside` says,
/// and readings in directions or at calibrated magnitudes its fit never
/// saw. Refuses what [`evaluate`] refuses: missing or non-finite covariate
/// values, and values outside the range under [`Outside::Error`].
pub fn check_application(
    cal: &CalibrationFile,
    view: SampleView<'_>,
    outside: Outside,
    input: Option<&str>,
) -> Result<Vec<Finding>> {
    let covs = cal.covariates.as_deref().unwrap_or(&[]);
    let values = covariate_values(covs, &view)?;
    let counts = outside_covariate_counts(covs, &values, outside);
    let names: Vec<String> = covs
        .iter()
        .map(|c| column_of(&view, c.kind).map_or_else(|| c.column.clone(), |col| col.name.clone()))
        .collect();
    if let Some(k) = counts.first.filter(|_| outside == Outside::Error) {
        if let Some(e) = covariate_refusal(covs, &names, &counts, input, &where_is(&view, k)) {
            return Err(e);
        }
    }
    let mut findings = calibration_findings(cal);
    findings.extend(covariate_findings(covs, &names, &counts, outside));
    if let Some(x) = cal.fit.as_ref().and_then(|s| s.extrapolation.as_ref()) {
        let counted = count_outside(cal, x, view.m);
        let label = input.unwrap_or("the samples");
        findings.extend(outside_findings(cal, x, view.len() as u64, counted, label));
    }
    Ok(findings)
}

/// The readings of `m` (calibrated without drifts) in directions the fit
/// never saw, and with a calibrated magnitude outside its range.
fn count_outside(cal: &CalibrationFile, x: &Extrapolation, m: &[[f64; 3]]) -> (usize, usize) {
    let counter = OutsideCounter::new(x, FIELD_MARGIN, None);
    let ap = cal.params.applier();
    m.iter().fold((0usize, 0usize), |(c, f), &v| {
        let b = ap.apply(v);
        let (oc, of) = counter.check(b, norm(b));
        (c + usize::from(oc), f + usize::from(of))
    })
}

/// Counts the covariate values outside their fitted ranges.
fn outside_covariate_counts(
    covs: &[Covariate],
    values: &[&[f64]],
    outside: Outside,
) -> OutsideCounts {
    let mut out = OutsideCounts {
        counts: vec![0; covs.len()],
        first: None,
    };
    for (c, (cov, vals)) in covs.iter().zip(values).enumerate() {
        for (k, &v) in vals.iter().enumerate() {
            if cov.offset_of(v, outside).1 {
                out.counts[c] += 1;
                out.first = Some(out.first.map_or(k, |f| f.min(k)));
            }
        }
    }
    out
}

/// The refusal under [`Outside::Error`] of covariate values outside the
/// fitted range (counted in `counts`, read from the columns `names`; the
/// first at `location` of `input`), or `None` when none is.
pub fn covariate_refusal(
    covs: &[Covariate],
    names: &[String],
    counts: &OutsideCounts,
    input: Option<&str>,
    location: &str,
) -> Option<Error> {
    let i = (0..covs.len()).find(|&i| counts.counts.get(i).is_some_and(|&n| n > 0))?;
    let c = &covs[i];
    Some(Error::InvalidData(format!(
        "{}{location}: {} of the samples have {} column '{}' outside the fitted range {} to {} {} (`outside=error`; clamp or extrapolate to calibrate them anyway)",
        input.map_or(String::new(), |i| format!("{i}: ")),
        counts.counts[i],
        c.kind,
        names[i],
        rounded(c.range[0], RANGE_DIGITS),
        rounded(c.range[1], RANGE_DIGITS),
        c.unit
    )))
}

/// The findings for covariate values outside the fitted range (counted
/// in `counts`, read from the columns `names`), handled as `outside` says.
pub fn covariate_findings(
    covs: &[Covariate],
    names: &[String],
    counts: &OutsideCounts,
    outside: Outside,
) -> Vec<Finding> {
    covs.iter()
        .enumerate()
        .filter(|(i, _)| counts.counts.get(*i).is_some_and(|&n| n > 0))
        .map(|(i, c)| {
            let what = format!(
                "{} of the samples have {} column '{}' outside the fitted range {} to {} {}",
                counts.counts[i],
                c.kind,
                names[i],
                rounded(c.range[0], RANGE_DIGITS),
                rounded(c.range[1], RANGE_DIGITS),
                c.unit
            );
            let how = match outside {
                Outside::Extrapolate => "drift polynomials extrapolated (`outside=extrapolate`)",
                _ => "clamped to the range (`outside=clamp`)",
            };
            Finding::new(FindingKind::OutsideCovariate, format!("{what}: {how}"))
                .with("samples", counts.counts[i] as f64)
                .with("range_low", c.range[0])
                .with("range_high", c.range[1])
        })
        .collect()
}

/// The findings for `cells` of the `n` samples of `input` pointing in
/// directions the fit never saw and `field` with a calibrated magnitude
/// outside its range (`counted = (cells, field)`).
pub fn outside_findings(
    cal: &CalibrationFile,
    x: &Extrapolation,
    n: u64,
    counted: (usize, usize),
    input: &str,
) -> Vec<Finding> {
    let (cells, field) = (counted.0 as u64, counted.1 as u64);
    let u = cal.reference_units();
    let pct = |k: u64| 100.0 * k as f64 / n.max(1) as f64;
    let mut out = Vec::new();
    if cells > 0 {
        out.push(
            Finding::new(
                FindingKind::OutsideDirections,
                format!(
                    "{cells} of the {n} samples of {input} ({:.1} %) point in directions the fit never saw: their calibration is extrapolated (predicted error over all directions {:.4} {u} RMS)",
                    pct(cells),
                    x.predicted_rms_sphere
                ),
            )
            .with("samples", cells as f64)
            .with("predicted_rms_sphere", x.predicted_rms_sphere),
        );
    }
    if field > 0 {
        out.push(
            Finding::new(
                FindingKind::OutsideField,
                format!(
                    "{field} of the {n} samples of {input} ({:.1} %) have a calibrated magnitude outside the fit's {:.4} to {:.4} {u} (± {:.0} %): their calibration is extrapolated",
                    pct(field),
                    x.field_range[0],
                    x.field_range[1],
                    100.0 * FIELD_MARGIN
                ),
            )
            .with("samples", field as f64),
        );
    }
    out
}

/// The finding when the data's reference unit `ru` is not the one the
/// calibration was fitted to.
pub fn reference_units_finding(cal: &CalibrationFile, ru: &str) -> Option<Finding> {
    (ru != cal.reference_units()).then(|| {
        Finding::new(
            FindingKind::ReferenceUnits,
            format!(
                "the calibration was fitted to a reference in {}, this data's reference is in {ru}: |B| - F compares the two (state the same reference, e.g. `field` or `units`)",
                cal.reference_units()
            ),
        )
    })
}

/// The finding when a vector reference's columns are not the frame the
/// calibration was aligned to (the same columns in another order, or
/// others): its components are compared with those of another frame.
fn frame_finding(given: &[String; 3], frame: &[String; 3]) -> Finding {
    let mut a = given.clone();
    let mut b = frame.clone();
    a.sort();
    b.sort();
    let how = if a == b {
        "the same columns in another order: each component is compared with another axis"
    } else {
        "other columns than the fit's: the vector figures compare frames that need not agree"
    };
    Finding::new(
        FindingKind::Frame,
        format!(
            "the vector reference is read from {} but the calibration is aligned to {}: {how}",
            given.join(","),
            frame.join(",")
        ),
    )
}

/// What the calibration file records of its own fit that every use of it
/// should repeat: a fit that did not converge, or one forced past poor
/// coverage.
pub fn calibration_findings(cal: &CalibrationFile) -> Vec<Finding> {
    let mut out = Vec::new();
    let Some(fit) = &cal.fit else {
        return out;
    };
    if !fit.converged {
        out.push(Finding::new(
            FindingKind::Calibration,
            format!(
                "the calibration's fit did not converge ({}): its parameters are the best it found, not an optimum",
                fit.termination
            ),
        ));
    }
    if let Some(c) = fit.coverage.as_ref().filter(|c| c.level == Level::Poor) {
        let poor: Vec<&str> = c
            .findings
            .iter()
            .filter(|f| f.level == Level::Poor)
            .map(|f| f.message.as_str())
            .collect();
        out.push(Finding::new(
            FindingKind::Calibration,
            format!(
                "the calibration was fitted past a refusal (forced): its data could not determine model '{}': {}",
                c.model,
                poor.join("; ")
            ),
        ));
    }
    out
}

/// Refuses samples whose scalar error before or after the calibration
/// (its parameters at the covariates' reference values) squares to
/// infinity, naming the first one's line: their RMS would be infinite,
/// and a plot of them has no finite axis.
pub fn check_finite(cal: &CalibrationFile, view: &SampleView, input: &str) -> Result<()> {
    let ap = cal.params.applier();
    let (m, f) = (view.m, view.f);
    let finite = |k: usize| {
        let before = norm(m[k]) - f[k];
        let after = ap.magnitude(m[k]) - f[k];
        (before * before).is_finite() && (after * after).is_finite()
    };
    let Some(k) = (0..m.len()).find(|&k| !finite(k)) else {
        return Ok(());
    };
    if !(m[k].iter().all(|v| v.is_finite()) && f[k].is_finite()) {
        return Err(Error::InvalidData(format!(
            "{input}: the reading at {} is not finite ({}, {}, {}; reference {}): remove or repair it",
            where_is(view, k),
            m[k][0],
            m[k][1],
            m[k][2],
            f[k]
        )));
    }
    let line = view
        .lines()
        .filter(|l| l.len() == m.len())
        .map_or(String::new(), |l| format!(":{}", l[k]));
    let [x, y, z] = m[k];
    let short = |v: f64| {
        let plain = v.to_string();
        if plain.len() <= 20 {
            plain
        } else {
            format!("{v:e}")
        }
    };
    Err(Error::InvalidData(format!(
        "{input}{line}: the reading ({}, {}, {}) with reference {} is far outside the range the calibration was fitted on: its scalar error overflows (|m| - F {:e}, |B| - F {:e})",
        short(x),
        short(y),
        short(z),
        short(f[k]),
        norm(m[k]) - f[k],
        ap.magnitude(m[k]) - f[k]
    )))
}

#[cfg(test)]
mod tests;
