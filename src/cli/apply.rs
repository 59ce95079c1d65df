//! `fluxcal apply`: calibrate every row of a CSV file.

use super::VectorColumns;
use anyhow::Result;
use clap::Args;
use fluxcal::io::{self, CalibrationFile};
use std::path::PathBuf;

/// Apply a calibration to a CSV file (paper eq. 7): the vector columns are
/// replaced by the calibrated components, a column with the calibrated
/// magnitude is appended, and every other column passes through unchanged.
/// Streams in constant memory; the output appears only when complete.
#[derive(Debug, Args)]
pub struct ApplyArgs {
    /// Calibration file written by `fluxcal fit`.
    pub calibration: PathBuf,
    /// CSV file with a header row (`-` for standard input).
    pub input: PathBuf,
    /// Output CSV (`-` for standard output); must not be the input.
    #[arg(long, short)]
    pub output: PathBuf,
    #[command(flatten)]
    pub vector: VectorColumns,
    /// Name of the appended calibrated-magnitude column.
    #[arg(long = "mag-col", value_name = "NAME", default_value = "b")]
    pub mag_column: String,
    /// Skip malformed rows (they are not written) instead of stopping.
    #[arg(long)]
    pub skip_bad: bool,
}

pub fn run(args: ApplyArgs) -> Result<()> {
    io::ensure_distinct(&args.output, &[&args.input, &args.calibration])?;
    let cal = CalibrationFile::read(&args.calibration)?;
    let summary = io::apply_csv(
        &cal.params,
        &args.input,
        &args.output,
        &args.vector.vector,
        &args.mag_column,
        args.skip_bad,
    )?;
    super::report_skipped(&summary.skipped);
    if args.output.as_os_str() != io::STDIO {
        eprintln!(
            "fluxcal apply: {} rows calibrated with model {} -> {}",
            summary.rows,
            cal.model,
            args.output.display()
        );
    }
    Ok(())
}
