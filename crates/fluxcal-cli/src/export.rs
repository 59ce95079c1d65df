//! `fluxcal export`: print a calibration as C or Rust source for firmware.

use anyhow::Result;
use clap::Args;
use fluxcal::format::export::{self, ExportOptions, Lang, Precision};
use fluxcal::format::CalibrationFile;
use std::path::PathBuf;

/// Print self-contained, dependency-free code that applies a calibration
/// (paper eq. 7): the parameters as constants and one function,
/// `NAME_apply`, with the scale-factor polynomials in Horner form. C is a
/// header (include guard, `static inline`), includable from several files.
#[derive(Debug, Args)]
#[command(after_help = "\
Example:
  fluxcal export cal.json --lang c > magcal.h
  fluxcal export cal.json --lang c --precision f32 > magcal.h   (MCUs without a double FPU)
  fluxcal export cal.json --lang rust --name compass > src/magcal.rs")]
pub struct ExportArgs {
    /// Calibration file written by `fluxcal fit`.
    pub calibration: PathBuf,
    /// Language of the code: c or rust.
    #[arg(long, value_parser = parse_lang)]
    pub lang: Lang,
    /// Prefix of the function and constant names.
    #[arg(long, default_value = "fluxcal")]
    pub name: String,
    /// Floating-point type of the code: f64 (double; apply's numbers to
    /// rounding) or f32 (float, for microcontrollers; the file states its
    /// measured error against apply).
    #[arg(long, value_name = "f32|f64", default_value = "f64", value_parser = parse_precision)]
    pub precision: Precision,
}

fn parse_precision(s: &str) -> Result<Precision, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

fn parse_lang(s: &str) -> Result<Lang, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

pub fn run(args: ExportArgs) -> Result<()> {
    let cal = CalibrationFile::read(&args.calibration)?;
    let code = export::export(
        &cal,
        &ExportOptions {
            lang: args.lang,
            name: args.name,
            source: args.calibration.to_str().map(String::from),
            precision: args.precision,
        },
    )?;
    crate::output::print_out(&code)
}
