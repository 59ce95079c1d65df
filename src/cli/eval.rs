//! `fluxcal eval`: scalar RMS of a calibration on a file.

use super::{ReferenceColumn, VectorColumns};
use anyhow::Result;
use clap::Args;
use fluxcal::io::{self, CalibrationFile, Columns, ReadOptions};
use fluxcal::metrics;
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
    pub vector: VectorColumns,
    #[command(flatten)]
    pub reference: ReferenceColumn,
    /// A constant field magnitude instead of a reference column.
    #[arg(long, value_name = "VALUE")]
    pub field: Option<f64>,
    /// Skip malformed rows instead of stopping at the first.
    #[arg(long)]
    pub skip_bad: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let cal = CalibrationFile::read(&args.calibration)?;
    let columns = Columns {
        vector: args.vector.vector.clone(),
        reference: args
            .field
            .is_none()
            .then(|| args.reference.reference.clone()),
    };
    let table = io::read_samples(
        &args.input,
        &ReadOptions {
            columns,
            field: args.field,
            skip_bad: args.skip_bad,
        },
    )?;
    super::report_skipped(&table.skipped);
    let before = metrics::rms_before(&table.m, &table.f);
    let after = metrics::rms_after(&cal.params, &table.m, &table.f);
    if args.json {
        let v = serde_json::json!({
            "n": table.m.len(),
            "model": cal.model,
            "units": cal.units,
            "rms_before": before,
            "rms_after": after,
            "skipped_rows": table.skipped.len(),
        });
        println!("{v}");
    } else {
        let u = &cal.units;
        println!(
            "fluxcal eval: model {} on {} samples from {}",
            cal.model,
            table.m.len(),
            args.input.display()
        );
        println!("  RMS before (raw |m| - F, eq. 8): {before:.4} {u}");
        println!("  RMS after  (|B| - F, eq. 8):     {after:.4} {u}");
    }
    Ok(())
}
