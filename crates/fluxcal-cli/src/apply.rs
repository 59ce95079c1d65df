//! `fluxcal apply`: calibrate every row of a CSV file.

use crate::args::VectorColumns;
use crate::output::progress_bar;
use anyhow::Result;
use clap::Args;
use fluxcal::csv;
use fluxcal::format::CalibrationFile;
use std::path::{Path, PathBuf};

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
    /// Ignore the first N lines of the input (a logger's preamble): line
    /// N+1 is the header. They are not copied: the output starts with the
    /// header. Messages keep the input's line numbers [default: the
    /// calibration file's, else 0].
    #[arg(long, value_name = "N", value_parser = crate::args::parse_u64)]
    pub skip_lines: Option<u64>,
    #[command(flatten)]
    pub covariates: crate::args::CovariateColumns,
    /// Frame of the written components: `reference` (the frame of the
    /// vector reference the calibration was fitted to; the default when the
    /// file has an alignment) or `sensor` (the sensor's orthogonalised
    /// frame of paper eq. 2; the only frame of a scalar calibration).
    #[arg(long, value_enum)]
    pub frame: Option<Frame>,
    /// Decimal places of the calibrated components and magnitude (0 to
    /// 17), for smaller files; default: the shortest text that reads back
    /// to the same f64 (up to 17 significant digits).
    #[arg(long, value_name = "N", value_parser = crate::args::parse_count)]
    pub digits: Option<usize>,
}

/// The frame `apply` writes components in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Frame {
    /// The sensor's orthogonalised frame (eq. 2).
    Sensor,
    /// The vector reference's frame (needs a file with an alignment).
    Reference,
}

pub fn run(args: ApplyArgs) -> Result<()> {
    if args.mag_column.trim().is_empty() {
        return Err(
            crate::args::Usage("--mag-col needs a column name, not an empty one".into()).into(),
        );
    }
    csv::ensure_distinct_all(&[&args.output], &[&args.input, &args.calibration])?;
    let cal = CalibrationFile::read(&args.calibration)?;
    // What the options leave unsaid, from the layout the fit recorded.
    let layout = cal.layout.as_ref();
    let vector = match (&args.vector.vector, layout) {
        (Some(v), _) => v.clone(),
        (None, Some(l)) => l.columns.clone(),
        (None, None) => args.vector.get(),
    };
    let skip_lines = args
        .skip_lines
        .or(layout.map(|l| l.skip_lines))
        .unwrap_or(0);
    // Columns the file's layout supplies are checked like given ones, and
    // so are the file's covariate columns.
    let cols_flag = if args.vector.vector.is_none() && layout.is_some() {
        "the calibration file's layout.columns (--cols)"
    } else {
        "--cols"
    };
    let covariate_columns = args.covariates.named_with(cal.covariates.as_deref());
    let mut named: Vec<(&'static str, &str)> =
        vector.iter().map(|c| (cols_flag, c.as_str())).collect();
    named.push(("--mag-col", &args.mag_column));
    named.extend(covariate_columns.iter().map(|(f, c)| (*f, c.as_str())));
    crate::args::distinct_columns(&named)?;
    args.covariates
        .check_used(cal.covariates.as_deref(), &args.calibration)?;
    let rotation = match (args.frame, &cal.alignment) {
        (Some(Frame::Reference), None) => {
            return Err(crate::args::Usage(format!(
                "--frame reference: {} has no alignment (it was fitted to a scalar reference); fit with --ref-cols for one, or leave --frame out",
                args.calibration.display()
            ))
            .into())
        }
        (Some(Frame::Sensor), None) => {
            return Err(crate::args::Usage(format!(
                "--frame sensor has no effect: {} has no alignment, so its components are in the sensor frame already",
                args.calibration.display()
            ))
            .into())
        }
        (Some(Frame::Sensor), _) | (None, None) => None,
        (_, Some(a)) => Some(a.matrix()),
    };
    let options = csv::ApplyOptions {
        vector,
        mag_column: args.mag_column.clone(),
        skip_bad: args.skip_bad,
        skip_lines,
        rotation,
        // Rows outside what the fit saw are counted during the pass.
        extrapolation: cal.fit.as_ref().and_then(|f| f.extrapolation.clone()),
        digits: args.digits,
        ..csv::ApplyOptions::default()
    };
    if let Some(covs) = &cal.covariates {
        let names = args.covariates.names(covs);
        let options = csv::ApplyOptions {
            drift: Some(csv::ApplyDrift {
                covariates: covs.clone(),
                columns: names.clone(),
                outside: args.covariates.outside(),
            }),
            ..options
        };
        let summary = csv::apply(&cal.params, &args.input, &args.output, &options)?;
        crate::output::report_skipped_of(&summary.skipped, summary.skipped_rows);
        warn_outside(&cal, &options, &summary, &args.input);
        let counts = fluxcal::model::covariate::OutsideCounts {
            counts: summary.outside.clone(),
            first: None,
        };
        args.covariates
            .check_outside(covs, &names, &counts, |_| 0, &args.input)?;
        if args.output.as_os_str() != csv::STDIO {
            eprintln!(
                "fluxcal apply: {} rows calibrated with model {} and its {} drift(s) -> {}",
                summary.rows,
                cal.model,
                covs.len(),
                args.output.display()
            );
        }
        return Ok(());
    }
    let bar = progress_bar(&args.input);
    let options = csv::ApplyOptions {
        progress: bar
            .clone()
            .map(|bar| fluxcal::Observer::new(move |bytes: &u64| bar.set_position(*bytes))),
        ..options
    };
    let summary = csv::apply(&cal.params, &args.input, &args.output, &options);
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let summary = summary?;
    crate::output::report_skipped_of(&summary.skipped, summary.skipped_rows);
    warn_outside(&cal, &options, &summary, &args.input);
    if args.output.as_os_str() != csv::STDIO {
        eprintln!(
            "fluxcal apply: {} rows calibrated with model {} -> {}",
            summary.rows,
            cal.model,
            args.output.display()
        );
    }
    Ok(())
}

/// Warns about the rows the pass counted outside what the fit saw (as
/// `eval` does).
fn warn_outside(
    cal: &CalibrationFile,
    options: &csv::ApplyOptions,
    summary: &csv::ApplySummary,
    input: &Path,
) {
    if let Some(x) = &options.extrapolation {
        crate::output::print_findings(&fluxcal::evaluate::outside_findings(
            cal,
            x,
            summary.rows,
            (
                summary.outside_directions as usize,
                summary.outside_field as usize,
            ),
            &input.display().to_string(),
        ));
    }
}
