//! `fluxcal report`: SVG plots and a self-contained HTML page of a
//! calibration on a data set.

use anyhow::{Context, Result};
use clap::Args;
use fluxcal::csv;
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
    #[command(flatten)]
    pub covariates: crate::args::CovariateColumns,
}

pub fn run(mut args: ReportArgs) -> Result<()> {
    if args.input_args.ref_cols.is_some() {
        return Err(crate::args::Usage(
            "--ref-cols has no effect in report, whose vector RMS reads the reference columns the calibration file records (layout.reference_columns; fluxcal eval --ref-cols gives the vector RMS on other columns)".into(),
        )
        .into());
    }
    let (cal, ru) = crate::input::open_calibration(
        &args.calibration,
        &args.input,
        &mut args.input_args,
        &args.covariates,
    )?;
    // A vector reference comes only from the file's layout (--ref-cols is
    // refused above): the scalar reference is then |B_ref|, as in the fit,
    // and the page shows the vector RMS. The covariate columns the file
    // names (or --temp-col/--time-col) are read beside the samples.
    let covs = cal.covariates.as_deref().unwrap_or(&[]);
    if !covs.is_empty()
        && (args.input_args.average_by.is_some() || args.input_args.detect_stationary)
    {
        anyhow::bail!("a calibration with covariates cannot be reported with --average-by or --detect-stationary yet");
    }
    let table = args
        .input_args
        .load(&args.input, &args.covariates.columns(Some(covs)))?;
    // Errors that square to infinity have no RMS and no plot axis.
    fluxcal::evaluate::check_finite(&cal, &(&table).into(), &args.input.display().to_string())?;
    crate::output::print_findings(fluxcal::evaluate::reference_units_finding(&cal, &ru).as_slice());
    let names = args.covariates.names(covs);
    let input_name = args.input.display().to_string();
    let report = fluxcal::report::build(
        &cal,
        &fluxcal::report::ReportInput {
            outside: args.covariates.outside(),
            reference_units: Some(&ru),
            ..fluxcal::report::ReportInput::new(&table, &input_name)
        },
    )?;
    if let Some(counts) = &report.outside {
        args.covariates
            .check_outside(covs, &names, counts, |k| table.lines[k], &args.input)?;
    }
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
        let mut v = serde_json::json!({
            "n": table.m.len(),
            "model": cal.model,
            "rms_before": report.rms_before,
            "rms_after": report.rms_after,
            "coverage": report.coverage,
            "written": written,
        });
        // The units: of the readings, and of the reference and every RMS.
        v["units"] = serde_json::json!(report.units);
        v["reference_units"] = serde_json::json!(report.reference_units);
        // Only when the samples the fit rejected were found in the data.
        if let Some(k) = report.rms_after_kept {
            v["rms_after_kept"] = serde_json::json!(k);
            v["rejected"] = serde_json::json!(report.rejected);
        }
        // Only with a vector reference, as eval --ref-cols prints them.
        if let Some(vf) = &report.vector {
            v["rms_vector_before"] = serde_json::json!(vf.rms_before);
            v["rms_vector_after"] = serde_json::json!(vf.rms_after);
            v["rms_components_before"] = serde_json::json!(vf.components_before);
            v["rms_components_after"] = serde_json::json!(vf.components_after);
            v["frame"] = serde_json::json!(if vf.aligned { "reference" } else { "sensor" });
        }
        crate::output::print_out(&format!("{v}\n"))?;
    } else {
        let u = &report.reference_units;
        let mut o = format!(
            "fluxcal report: model {} on {} samples from {}: RMS {:.4} -> {:.4} {u}\n",
            cal.model,
            table.m.len(),
            args.input.display(),
            report.rms_before,
            report.rms_after
        );
        if let Some(k) = report.rms_after_kept {
            o.push_str(&format!(
                "  RMS after on the {} samples the fit kept: {k:.4} {u} ({} rejected, marked in the plots)\n",
                table.m.len() - report.rejected,
                report.rejected
            ));
        }
        if let Some(vf) = &report.vector {
            let c = |v: [f64; 3]| format!("{:.4} {:.4} {:.4}", v[0], v[1], v[2]);
            o.push_str(&format!(
                "  vector RMS before (m - B_ref):   {:.4} {u} (per component {} {u})\n  vector RMS after  (R B - B_ref): {:.4} {u} (per component {} {u}){}\n",
                vf.rms_before,
                c(vf.components_before),
                vf.rms_after,
                c(vf.components_after),
                if vf.aligned {
                    ""
                } else {
                    "; the file has no alignment: compared in the sensor frame"
                }
            ));
        }
        if *u != report.units {
            o.push_str(&format!(
                "  {}\n",
                crate::text::units_line(&report.units, u)
            ));
        }
        for p in &written {
            o.push_str(&format!("wrote {}\n", p.display()));
        }
        crate::output::print_out(&o)?;
    }
    Ok(())
}
