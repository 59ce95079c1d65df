//! `fluxcal fit`: fit a calibration to a CSV of raw readings and a reference.

use super::{format_params, ReferenceColumn, VectorColumns};
use anyhow::{Context, Result};
use clap::Args;
use fluxcal::io::{self, CalibrationFile, Columns, ReadOptions};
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
    pub vector: VectorColumns,
    #[command(flatten)]
    pub reference: ReferenceColumn,
    /// A constant field magnitude instead of a reference column (e.g. 1 for
    /// a unit sphere when the magnitude is unknown).
    #[arg(long, value_name = "VALUE")]
    pub field: Option<f64>,
    /// Unit of the raw readings, stored in the calibration file.
    #[arg(long, default_value = "nT")]
    pub units: String,
    /// Skip malformed rows instead of stopping at the first.
    #[arg(long)]
    pub skip_bad: bool,
}

fn parse_model(s: &str) -> Result<ModelSpec, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

pub fn run(args: FitArgs) -> Result<()> {
    if let Some(out) = &args.output {
        io::ensure_distinct(out, &[&args.input])?;
    }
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
    let report = fluxcal::fit(&table.m, &table.f, &FitOptions::new(args.model))
        .with_context(|| format!("fitting model '{}' to {}", args.model, args.input.display()))?;
    let file = CalibrationFile::from_report(&report, &args.units, args.input.to_str());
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
        let u = &args.units;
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
