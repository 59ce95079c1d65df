//! `fluxcal export`: print a calibration as C or Rust source for firmware.

use anyhow::Result;
use clap::Args;
use fluxcal::format::export::{self, Lang};
use fluxcal::format::CalibrationFile;
use std::path::PathBuf;

/// Print self-contained, dependency-free code that applies a calibration
/// (paper eq. 7): the parameters as constants and one function,
/// `NAME_apply`, with the scale-factor polynomials in Horner form (f64).
#[derive(Debug, Args)]
#[command(after_help = "\
Example:
  fluxcal export cal.json --lang c > magcal.h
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
}

fn parse_lang(s: &str) -> Result<Lang, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

pub fn run(args: ExportArgs) -> Result<()> {
    let cal = CalibrationFile::read(&args.calibration)?;
    let code = export::export(&cal, args.lang, &args.name, args.calibration.to_str())?;
    crate::fit::print_out(&code)
}
