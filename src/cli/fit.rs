//! `fluxcal fit`: fit a calibration to a CSV of raw readings and a reference.

use super::format_params;
use anyhow::{Context, Result};
use clap::Args;
use fluxcal::io::{self, CalibrationFile};
use fluxcal::{FitOptions, ModelSpec};
use std::path::PathBuf;

/// Fit a calibration: raw vector readings plus the true field magnitude in,
/// calibration parameters (paper Table I units) and quality figures out.
#[derive(Debug, Args)]
#[command(after_help = "\
Models (paper eq. 2, 6, 7):
  offset   offsets + one common scale (4 parameters)
  diag     offsets + three scale factors (6)
  linear   offsets, scale factors, 3 non-orthogonality angles (9; paper eq. 2)
  poly1..3 each scale factor a polynomial of its axis reading (poly3 = the paper's 18)
  polyA,B,C  one order per axis, e.g. poly3,3,1

Example:
  fluxcal fit rotation.csv --model poly3 -o cal.json")]
pub struct FitArgs {
    /// CSV file with a header row (`-` for standard input).
    pub input: PathBuf,
    /// Calibration model.
    #[arg(long, short, default_value = "linear", value_parser = parse_model)]
    pub model: ModelSpec,
    /// Write the calibration file here (JSON).
    #[arg(long, short)]
    pub output: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the human-readable report.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub input_args: super::input::InputArgs,
}

fn parse_model(s: &str) -> Result<ModelSpec, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

pub fn run(args: FitArgs) -> Result<()> {
    if let Some(out) = &args.output {
        io::ensure_distinct(out, &[&args.input])?;
    }
    let table = args.input_args.load(&args.input)?;
    let report = fluxcal::fit(&table.m, &table.f, &FitOptions::new(args.model))
        .with_context(|| format!("fitting model '{}' to {}", args.model, args.input.display()))?;
    let file = CalibrationFile::from_report(&report, &args.input_args.units, args.input.to_str());
    if let Some(out) = &args.output {
        file.write(out)?;
    }
    if args.json {
        let v = serde_json::json!({
            "n": report.n,
            "model": report.model.to_string(),
            "rms_before": report.rms_before,
            "rms_after": report.rms_after,
            "iterations": report.iterations,
            "termination": report.termination,
            "converged": report.termination.converged(),
            "params": file.params,
            "uncertainty": file.uncertainty,
            "stages": report.stages,
            "skipped_rows": table.skipped.len(),
            "output": args.output,
        });
        println!("{v}");
    } else {
        let u = &args.input_args.units;
        println!(
            "fluxcal fit: model {} ({} parameters), {} samples from {}",
            report.model,
            report.model.n_params(),
            report.n,
            args.input.display()
        );
        println!(
            "  RMS before (raw |m| - F, eq. 8): {:.4} {u}",
            report.rms_before
        );
        println!(
            "  RMS after  (|B| - F, eq. 8):     {:.4} {u}",
            report.rms_after
        );
        println!(
            "  {} after {} iterations",
            report.termination, report.iterations
        );
        for s in &report.stages {
            println!(
                "    stage {:<10} RMS {:.4} {u}, {} iterations",
                s.model, s.rms, s.iterations
            );
        }
        println!("Parameters (paper Table I layout; ± one standard error):");
        print!(
            "{}",
            format_params(&file.params, file.uncertainty.as_ref(), u)
        );
        if let Some(out) = &args.output {
            println!("wrote {}", out.display());
        }
    }
    if !report.termination.converged() {
        eprintln!(
            "fluxcal: warning: the fit did not converge ({}); the parameters are the best found",
            report.termination
        );
    }
    Ok(())
}
