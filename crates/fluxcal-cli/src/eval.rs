//! `fluxcal eval`: scalar RMS of a calibration on a file.

use anyhow::Result;
use clap::Args;
use fluxcal::format::CalibrationFile;
use fluxcal::model::metrics;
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
}

pub fn run(args: EvalArgs) -> Result<()> {
    fluxcal::csv::ensure_distinct_all(&[], &[&args.calibration, &args.input])?;
    let cal = CalibrationFile::read(&args.calibration)?;
    let table = args.input_args.load(&args.input)?;
    let before = metrics::rms_before(&table.m, &table.f);
    let after = metrics::rms_after(&cal.params, &table.m, &table.f);
    if !(before.is_finite() && after.is_finite()) {
        anyhow::bail!(
            "{}: the RMS overflows (before {before:e}, after {after:e}): the readings are far outside the range the calibration was fitted on",
            args.input.display()
        );
    }
    if args.json {
        let v = serde_json::json!({
            "n": table.m.len(),
            "model": cal.model,
            "units": cal.units,
            "rms_before": before,
            "rms_after": after,
            "skipped_rows": table.skipped.len(),
        });
        crate::fit::print_out(&format!("{v}\n"))?;
    } else {
        let u = &cal.units;
        crate::fit::print_out(&format!(
            "fluxcal eval: model {} on {} samples from {}\n  RMS before (raw |m| - F, eq. 8): {before:.4} {u}\n  RMS after  (|B| - F, eq. 8):     {after:.4} {u}\n",
            cal.model,
            table.m.len(),
            args.input.display()
        ))?;
    }
    Ok(())
}
