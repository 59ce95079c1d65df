//! `fluxcal report`: SVG plots and a self-contained HTML page of a
//! calibration on a data set.

use anyhow::{Context, Result};
use clap::Args;
use fluxcal::csv;
use fluxcal::format::CalibrationFile;
use std::path::PathBuf;

/// Write plots (scalar error per sample before/after, residual histogram,
/// residual against each axis's reading, directions on the sphere) and one
/// self-contained HTML page with them and the tables (parameters, standard
/// errors, correlations, coverage, model choice, flagged samples).
#[derive(Debug, Args)]
#[command(after_help = "\
Example:
  fluxcal fit rotation.csv --model auto -o cal.json
  fluxcal report cal.json rotation.csv --out report/    then open report/index.html")]
pub struct ReportArgs {
    /// Calibration file written by `fluxcal fit`.
    pub calibration: PathBuf,
    /// CSV file with a header row (`-` for standard input).
    pub input: PathBuf,
    /// Folder for index.html and the SVG files (created if missing).
    #[arg(long, default_value = "fluxcal-report")]
    pub out: PathBuf,
    /// Print one JSON object on stdout (figures and written paths).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub input_args: crate::input::InputArgs,
}

pub fn run(mut args: ReportArgs) -> Result<()> {
    csv::ensure_distinct_all(&[], &[&args.calibration, &args.input])?;
    let cal = CalibrationFile::read(&args.calibration)?;
    args.input_args.adopt(&cal)?;
    let table = args.input_args.load(&args.input)?;
    let report =
        fluxcal::report::build(&cal, &table.m, &table.f, &args.input.display().to_string())?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the folder {}", args.out.display()))?;
    let outputs: Vec<_> = report
        .plots
        .iter()
        .map(|p| (args.out.join(&p.file), p.svg.as_str()))
        .chain(std::iter::once((
            args.out.join("index.html"),
            report.html.as_str(),
        )))
        .collect();
    let written: Vec<PathBuf> = outputs.iter().map(|(p, _)| p.clone()).collect();
    // The figures and the page are replaced together: a failure part-way
    // leaves the old report whole.
    let mut set = csv::OutputSet::new(
        &written.iter().map(|p| p.as_path()).collect::<Vec<_>>(),
        &[&args.input, &args.calibration],
    )?;
    for (path, text) in &outputs {
        set.write(path, text.as_bytes())?;
    }
    set.commit()?;
    if args.json {
        let v = serde_json::json!({
            "n": table.m.len(),
            "model": cal.model,
            "rms_before": report.rms_before,
            "rms_after": report.rms_after,
            "coverage": report.coverage,
            "written": written,
        });
        crate::fit::print_out(&format!("{v}\n"))?;
    } else {
        let u = &cal.units;
        let mut o = format!(
            "fluxcal report: model {} on {} samples from {}: RMS {:.4} -> {:.4} {u}\n",
            cal.model,
            table.m.len(),
            args.input.display(),
            report.rms_before,
            report.rms_after
        );
        for p in &written {
            o.push_str(&format!("wrote {}\n", p.display()));
        }
        crate::fit::print_out(&o)?;
    }
    Ok(())
}
