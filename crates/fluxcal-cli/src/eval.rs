//! `fluxcal eval`: scalar RMS of a calibration on a file.

use anyhow::Result;
use clap::Args;
use fluxcal::csv::NamedColumn;
use fluxcal::format::CalibrationFile;
use fluxcal::model::covariate::{
    rms_after_drift, Covariate, CovariateKind, Outside, OutsideCounts,
};
use fluxcal::model::metrics;
use fluxcal::Samples;
use std::path::PathBuf;

/// Evaluate a calibration on a CSV with a reference: RMS of |m| - F before
/// and |B| - F after (paper eq. 8). Use a file the calibration was not fitted
/// to for an honest, out-of-sample figure.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Calibration file written by `fluxcal fit`.
    pub calibration: PathBuf,
    /// CSV file with a header row (`-` for standard input).
    pub input: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub input_args: crate::input::InputArgs,
    #[command(flatten)]
    pub covariates: CovariateColumns,
}

/// Where a calibration with covariates reads them.
#[derive(Debug, Args)]
pub struct CovariateColumns {
    /// The temperature column (default: the column named in the calibration file).
    #[arg(long, value_name = "NAME")]
    pub temp_col: Option<String>,
    /// The time column (default: the column named in the calibration file).
    #[arg(long, value_name = "NAME")]
    pub time_col: Option<String>,
    /// Covariate values outside the fitted range: clamp to its ends (as
    /// PX4), extrapolate the drift polynomials, or error
    ///
    /// [default: clamp]
    // An Option, so that it is refused for a calibration without
    // covariates (where it would do nothing) even when it is the default.
    #[arg(long, value_name = "HOW", value_parser = parse_outside)]
    pub outside: Option<Outside>,
}

fn parse_outside(s: &str) -> Result<Outside, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

impl CovariateColumns {
    /// What to do with covariate values outside the fitted range.
    pub fn outside(&self) -> Outside {
        self.outside.unwrap_or(Outside::Clamp)
    }

    /// The columns named by these options, with their flags.
    pub fn named(&self) -> Vec<(&'static str, &str)> {
        let mut named = Vec::new();
        if let Some(t) = &self.temp_col {
            named.push(("--temp-col", t.as_str()));
        }
        if let Some(t) = &self.time_col {
            named.push(("--time-col", t.as_str()));
        }
        named
    }

    /// [`CovariateColumns::named`] and the columns of the covariates of
    /// `covs` that no option overrides (named as the calibration file's),
    /// for the check that no column is read as two things.
    pub fn named_with(&self, covs: Option<&[Covariate]>) -> Vec<(&'static str, String)> {
        let mut named: Vec<(&'static str, String)> = self
            .named()
            .into_iter()
            .map(|(flag, c)| (flag, c.to_string()))
            .collect();
        for c in covs.unwrap_or(&[]) {
            let overridden = match c.kind {
                CovariateKind::Temperature => self.temp_col.is_some(),
                CovariateKind::Time => self.time_col.is_some(),
            };
            if !overridden {
                named.push(("the calibration file's covariate column", c.column.clone()));
            }
        }
        named
    }

    /// Refuses the options that have no effect on `covs`, the covariates
    /// of the calibration file `calibration`: a column for a covariate it
    /// does not have, or --outside for one without any.
    pub fn check_used(
        &self,
        covs: Option<&[Covariate]>,
        calibration: &std::path::Path,
    ) -> Result<()> {
        let has = |kind: CovariateKind| covs.is_some_and(|c| c.iter().any(|c| c.kind == kind));
        for (flag, given, kind) in [
            (
                "--temp-col",
                self.temp_col.is_some(),
                CovariateKind::Temperature,
            ),
            ("--time-col", self.time_col.is_some(), CovariateKind::Time),
        ] {
            if given && !has(kind) {
                return Err(crate::Usage(format!(
                    "{flag} has no effect: the calibration {} has no {kind} drift",
                    calibration.display()
                ))
                .into());
            }
        }
        if self.outside.is_some() && covs.is_none_or(|c| c.is_empty()) {
            return Err(crate::Usage(format!(
                "--outside has no effect: the calibration {} has no covariates (temperature or time drifts)",
                calibration.display()
            ))
            .into());
        }
        Ok(())
    }

    /// The columns to read beside the samples for the covariates of `covs`
    /// (none without covariates), in the units the file records.
    pub fn columns(&self, covs: Option<&[Covariate]>) -> Vec<(CovariateKind, NamedColumn)> {
        let covs = covs.unwrap_or(&[]);
        covs.iter()
            .zip(self.names(covs))
            .map(|(c, name)| {
                let unit = c.unit.clone();
                (c.kind, NamedColumn { name, unit })
            })
            .collect()
    }

    /// The column of each covariate of `covs`: the override or the file's.
    pub fn names(&self, covs: &[Covariate]) -> Vec<String> {
        covs.iter()
            .map(|c| {
                match c.kind {
                    CovariateKind::Temperature => self.temp_col.clone(),
                    CovariateKind::Time => self.time_col.clone(),
                }
                .unwrap_or_else(|| c.column.clone())
            })
            .collect()
    }

    /// Warns about (or, with `--outside error`, refuses) covariate values
    /// outside the fitted range.
    pub fn check_outside(
        &self,
        covs: &[Covariate],
        names: &[String],
        counts: &OutsideCounts,
        line_of: impl Fn(usize) -> u64,
        input: &std::path::Path,
    ) -> Result<()> {
        for (i, c) in covs.iter().enumerate() {
            if counts.counts[i] == 0 {
                continue;
            }
            let what = format!(
                "{} of the samples have {} column '{}' outside the fitted range {} to {} {}",
                counts.counts[i], c.kind, names[i], c.range[0], c.range[1], c.unit
            );
            match self.outside() {
                Outside::Error => anyhow::bail!(
                    "{}: line {}: {what} (--outside error; clamp or extrapolate to calibrate them anyway)",
                    input.display(),
                    counts.first.map_or(0, &line_of)
                ),
                Outside::Clamp => eprintln!("fluxcal: warning: {what}: clamped to the range (--outside clamp)"),
                Outside::Extrapolate => eprintln!("fluxcal: warning: {what}: drift polynomials extrapolated (--outside extrapolate)"),
            }
        }
        Ok(())
    }
}

/// The values of each covariate of `covs`, read beside the samples of
/// `table` ([`CovariateColumns::columns`]).
pub fn covariate_values<'a>(covs: &[Covariate], table: &'a Samples) -> Vec<&'a [f64]> {
    covs.iter()
        .map(|c| {
            let column = match c.kind {
                CovariateKind::Temperature => &table.temperature,
                CovariateKind::Time => &table.time,
            };
            column.as_ref().map_or(&[][..], |c| c.values.as_slice())
        })
        .collect()
}

/// Reads the calibration file of `eval`/`report` (refused when it is the
/// input file), takes from it what the options leave unsaid (columns,
/// reference, preamble, the readings' unit), checks the options against
/// it, and returns it with the unit of its RMS figures.
pub fn open_calibration(
    calibration: &std::path::Path,
    input: &std::path::Path,
    input_args: &mut crate::input::InputArgs,
    covariates: &CovariateColumns,
) -> Result<(CalibrationFile, String)> {
    fluxcal::csv::ensure_distinct_all(&[], &[calibration, input])?;
    let cal = CalibrationFile::read(calibration)?;
    input_args.adopt(&cal)?;
    let covariate_columns = covariates.named_with(cal.covariates.as_deref());
    input_args.validate(
        &covariate_columns
            .iter()
            .map(|(f, c)| (*f, c.as_str()))
            .collect::<Vec<_>>(),
    )?;
    covariates.check_used(cal.covariates.as_deref(), calibration)?;
    let ru = reference_unit_checked(&cal, input_args);
    Ok((cal, ru))
}

pub fn run(mut args: EvalArgs) -> Result<()> {
    let (cal, ru) = open_calibration(
        &args.calibration,
        &args.input,
        &mut args.input_args,
        &args.covariates,
    )?;
    let covs = cal.covariates.as_deref();
    if covs.is_some_and(|c| !c.is_empty())
        && (args.input_args.average_by.is_some() || args.input_args.detect_stationary)
    {
        anyhow::bail!("a calibration with covariates cannot be evaluated with --average-by or --detect-stationary yet");
    }
    let table = args
        .input_args
        .load(&args.input, &args.covariates.columns(covs))?;
    let b_ref = table.reference.as_ref().map(|r| &r.values);
    let before = metrics::rms_before(&table.m, &table.f);
    let rotation = cal.alignment.as_ref().map(|a| a.matrix());
    // Vector RMS before and after (the calibration, then its alignment
    // when the file has one), with drifts handled below.
    let mut vector = b_ref.as_ref().map(|b| {
        let ap = cal.params.applier().rotated(rotation);
        (
            metrics::vector_rms(&table.m, b, |_, x| x),
            metrics::vector_rms(&table.m, b, |_, x| ap.apply(x)),
        )
    });
    let after = match &cal.covariates {
        None => metrics::rms_after(&cal.params, &table.m, &table.f),
        Some(covs) => {
            let names = args.covariates.names(covs);
            let refs = covariate_values(covs, &table);
            let (rms, counts) = rms_after_drift(
                &cal.params,
                covs,
                (&table.m, &table.f),
                &refs,
                args.covariates.outside(),
            );
            args.covariates.check_outside(
                covs,
                &names,
                &counts,
                |k| table.lines[k],
                &args.input,
            )?;
            if let (Some(b), Some(v)) = (&b_ref, vector.as_mut()) {
                let outside = args.covariates.outside();
                v.1 = metrics::vector_rms(&table.m, b, |k, x| {
                    let u: Vec<f64> = covs
                        .iter()
                        .zip(&refs)
                        .map(|(c, vals)| c.offset_of(vals[k], outside).0)
                        .collect();
                    fluxcal::model::covariate::params_at(&cal.params, covs, &u)
                        .applier()
                        .rotated(rotation)
                        .apply(x)
                });
            }
            rms.unwrap_or(f64::NAN)
        }
    };
    if !(before.is_finite() && after.is_finite()) {
        check_finite(&cal, &table, &args.input)?;
        anyhow::bail!(
            "{}: the RMS overflows (before {before:e}, after {after:e}): the readings are far outside the range the calibration was fitted on",
            args.input.display()
        );
    }
    let outside = warn_outside(&cal, &table.m, &args.input);
    if args.json {
        let mut v = serde_json::json!({
            "n": table.m.len(),
            "model": cal.model,
            "units": cal.units,
            "rms_before": before,
            "rms_after": after,
            "skipped_rows": table.skipped_rows,
        });
        v["reference_units"] = serde_json::json!(ru);
        // Only files that record what their fit saw gain the keys.
        if let Some((cells, field)) = outside {
            v["outside_directions"] = cells.into();
            v["outside_field"] = field.into();
        }
        // Only with --ref-cols: scalar evaluations are unchanged.
        if let Some(((vb, cb), (va, ca))) = vector {
            v["rms_vector_before"] = serde_json::json!(vb);
            v["rms_vector_after"] = serde_json::json!(va);
            v["rms_components_before"] = serde_json::json!(cb);
            v["rms_components_after"] = serde_json::json!(ca);
            v["frame"] = serde_json::json!(if rotation.is_some() {
                "reference"
            } else {
                "sensor"
            });
        }
        crate::fit::print_out(&format!("{v}\n"))?;
    } else {
        let u = &ru;
        let bu = crate::before_unit(&cal.units, u);
        let mut text = format!(
            "fluxcal eval: model {} on {} samples from {}\n  RMS before (raw |m| - F, eq. 8): {before:.4} {bu}\n  RMS after  (|B| - F, eq. 8):     {after:.4} {u}\n",
            cal.model,
            table.m.len(),
            args.input.display()
        );
        if let Some(((vb, cb), (va, ca))) = vector {
            let c = |v: [f64; 3]| format!("{:.4} {:.4} {:.4}", v[0], v[1], v[2]);
            text.push_str(&format!(
                "  vector RMS before (m - B_ref):   {vb:.4} {bu} (per component {}{})\n  vector RMS after  (R B - B_ref): {va:.4} {u} (per component {} {u}){}\n",
                c(cb),
                if cal.units == *u { format!(" {u}") } else { String::new() },
                c(ca),
                if rotation.is_some() {
                    ""
                } else {
                    "; the file has no alignment: compared in the sensor frame"
                }
            ));
        }
        crate::fit::print_out(&text)?;
    }
    Ok(())
}

/// Refuses samples whose scalar error before or after the calibration
/// (its parameters at the covariates' reference values) squares to
/// infinity, naming the first one's line: their RMS would be infinite, and
/// a plot of them has no finite axis.
pub fn check_finite(
    cal: &CalibrationFile,
    table: &fluxcal::Samples,
    input: &std::path::Path,
) -> Result<()> {
    let ap = cal.params.applier();
    let finite = |k: usize| {
        let f = table.f[k];
        let before = fluxcal::model::norm(table.m[k]) - f;
        let after = ap.magnitude(table.m[k]) - f;
        (before * before).is_finite() && (after * after).is_finite()
    };
    let Some(k) = (0..table.m.len()).find(|&k| !finite(k)) else {
        return Ok(());
    };
    let line = table
        .lines
        .get(k)
        .filter(|_| table.lines.len() == table.m.len())
        .map_or(String::new(), |l| format!(":{l}"));
    let [x, y, z] = table.m[k];
    anyhow::bail!(
        "{}{line}: the reading ({}, {}, {}) with reference {} is far outside the range the calibration was fitted on: its scalar error overflows (|m| - F {:e}, |B| - F {:e})",
        input.display(),
        crate::short_number(x),
        crate::short_number(y),
        crate::short_number(z),
        crate::short_number(table.f[k]),
        fluxcal::model::norm(table.m[k]) - table.f[k],
        ap.magnitude(table.m[k]) - table.f[k]
    )
}

/// The unit of the RMS figures of a calibration on data read with `input`:
/// the data's reference unit, with a warning when it is not the one the
/// calibration was fitted to (its output is in that unit).
pub fn reference_unit_checked(cal: &CalibrationFile, input: &crate::input::InputArgs) -> String {
    let ru = input.reference_unit();
    if ru != cal.reference_units() {
        eprintln!(
            "fluxcal: warning: the calibration was fitted to a reference in {}, this data's reference is in {ru}: |B| - F compares the two (state the same reference, e.g. --field or --units)",
            cal.reference_units()
        );
    }
    ru
}

/// Warns when readings point in directions, or have magnitudes, the fit
/// did not see (as the calibration file records them): their calibrated
/// values are extrapolated. Returns the counts `(directions, magnitudes)`
/// when the file records the fit's coverage.
fn warn_outside(
    cal: &CalibrationFile,
    m: &[[f64; 3]],
    input: &std::path::Path,
) -> Option<(usize, usize)> {
    use fluxcal::calibrate::extrapolation::{outside, FIELD_MARGIN};
    let x = cal.fit.as_ref()?.extrapolation.as_ref()?;
    let applier = cal.params.applier();
    let b: Vec<[f64; 3]> = m.iter().map(|&v| applier.apply(v)).collect();
    let (cells, field) = outside(x, &b, FIELD_MARGIN);
    print_outside(cal, x, m.len() as u64, cells as u64, field as u64, input);
    Some((cells, field))
}

/// The warnings of [`warn_outside`] for counts made elsewhere (`apply`
/// counts during its streamed pass): `cells` of the `n` samples of `input`
/// point in directions the fit never saw, `field` have a calibrated
/// magnitude outside its range.
pub fn print_outside(
    cal: &CalibrationFile,
    x: &fluxcal::calibrate::extrapolation::Extrapolation,
    n: u64,
    cells: u64,
    field: u64,
    input: &std::path::Path,
) {
    use fluxcal::calibrate::extrapolation::FIELD_MARGIN;
    let u = cal.reference_units();
    let pct = |k: u64| 100.0 * k as f64 / n.max(1) as f64;
    if cells > 0 {
        eprintln!(
            "fluxcal: warning: {cells} of the {n} samples of {} ({:.1} %) point in directions the fit never saw: their calibration is extrapolated (predicted error over all directions {:.4} {u} RMS)",
            input.display(),
            pct(cells),
            x.predicted_rms_sphere
        );
    }
    if field > 0 {
        eprintln!(
            "fluxcal: warning: {field} of the {n} samples of {} ({:.1} %) have a calibrated magnitude outside the fit's {:.4} to {:.4} {u} (± {:.0} %): their calibration is extrapolated",
            input.display(),
            pct(field),
            x.field_range[0],
            x.field_range[1],
            100.0 * FIELD_MARGIN
        );
    }
}
