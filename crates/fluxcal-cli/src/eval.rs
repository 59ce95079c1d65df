//! `fluxcal eval`: scalar RMS of a calibration on a file.

use anyhow::Result;
use clap::Args;
use fluxcal::EvalOptions;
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
    pub covariates: crate::args::CovariateColumns,
}

pub fn run(mut args: EvalArgs) -> Result<()> {
    let (cal, ru) = crate::input::open_calibration(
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
    let options = EvalOptions {
        outside: args.covariates.outside(),
        reference_units: Some(ru.clone()),
        input: Some(args.input.display().to_string()),
    };
    let e = fluxcal::evaluate(&cal, (&table).into(), &options)?;
    crate::output::print_findings(&e.findings);
    if args.json {
        let mut v = e.to_json(&cal);
        v["skipped_rows"] = serde_json::json!(table.skipped_rows);
        crate::output::print_out(&format!("{v}\n"))?;
    } else {
        let (before, after) = (e.rms_before, e.rms_after);
        let u = &ru;
        let bu = crate::text::before_unit(&cal.units, u);
        let mut text = format!(
            "fluxcal eval: model {} on {} samples from {}\n  RMS before (raw |m| - F, eq. 8): {before:.4} {bu}\n  RMS after  (|B| - F, eq. 8):     {after:.4} {u}\n",
            cal.model,
            e.n,
            args.input.display()
        );
        if let Some(x) = &e.vector {
            let c = |v: [f64; 3]| format!("{:.4} {:.4} {:.4}", v[0], v[1], v[2]);
            text.push_str(&format!(
                "  vector RMS before (m - B_ref):   {:.4} {bu} (per component {}{})\n  vector RMS after  (R B - B_ref): {:.4} {u} (per component {} {u}){}\n",
                x.before,
                c(x.components_before),
                if cal.units == *u { format!(" {u}") } else { String::new() },
                x.after,
                c(x.components_after),
                if x.aligned {
                    ""
                } else {
                    "; the file has no alignment: compared in the sensor frame"
                }
            ));
        }
        crate::output::print_out(&text)?;
    }
    Ok(())
}
