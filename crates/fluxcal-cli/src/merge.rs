//! `fluxcal merge`: join a vector log and a scalar log by time.

use anyhow::Result;
use clap::Args;
use fluxcal::csv::merge::{self, MergeOptions};
use std::path::PathBuf;

/// Join a vector log and a scalar (proton/Overhauser) log by their time
/// columns: the scalar magnitude is interpolated linearly at each vector
/// timestamp (plus --lag) and appended as a column; rows outside the scalar
/// log or inside a gap longer than --max-gap are dropped, not extrapolated.
#[derive(Debug, Args)]
#[command(after_help = "\
Example:
  fluxcal merge fluxgate.csv proton.csv -o merged.csv --time t --lag 0.35 --max-gap 5
  fluxcal fit merged.csv --model poly3 -o cal.json")]
pub struct MergeArgs {
    /// Vector log (CSV with a header row; `-` for standard input).
    pub vector: PathBuf,
    /// Scalar log (CSV with a header row), times strictly increasing.
    pub scalar: PathBuf,
    /// Merged output CSV (`-` for standard output).
    #[arg(long, short)]
    pub output: PathBuf,
    /// Time column (seconds) of both logs.
    #[arg(long, value_name = "NAME", default_value = "t")]
    pub time: String,
    /// Time column of the scalar log, when it is named differently.
    #[arg(long, value_name = "NAME")]
    pub scalar_time: Option<String>,
    /// Magnitude column of the scalar log; the output column has this name.
    #[arg(long, value_name = "NAME", default_value = "f")]
    pub scalar_col: String,
    /// Known delay of the scalar log, seconds: the magnitude measured at
    /// vector time t is stamped t + LAG in the scalar log.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    pub lag: f64,
    /// Longest scalar interval bridged by interpolation, seconds (default:
    /// three times the scalar log's median interval).
    #[arg(long, value_name = "SECONDS")]
    pub max_gap: Option<f64>,
    /// Print one JSON object with the counts on standard output (on
    /// standard error when the merged log goes to standard output, `-o -`).
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: MergeArgs) -> Result<()> {
    // The scalar log's time and magnitude columns, and the vector log's
    // time column and the appended magnitude column, must differ.
    let scalar_time = match &args.scalar_time {
        Some(t) => ("--scalar-time", t.as_str()),
        None => ("--time", args.time.as_str()),
    };
    for pair in [
        [scalar_time, ("--scalar-col", args.scalar_col.as_str())],
        [
            ("--time", args.time.as_str()),
            ("--scalar-col", args.scalar_col.as_str()),
        ],
    ] {
        if let Some((flag, _)) = pair.iter().find(|(_, c)| c.trim().is_empty()) {
            return Err(crate::args::Usage(format!(
                "{flag} needs a column name, not an empty one"
            ))
            .into());
        }
        crate::args::distinct_columns(&pair)?;
    }
    let options = MergeOptions {
        vector_time: args.time.clone(),
        scalar_time: args
            .scalar_time
            .clone()
            .unwrap_or_else(|| args.time.clone()),
        scalar_column: args.scalar_col.clone(),
        lag_s: args.lag,
        max_gap_s: args.max_gap,
    };
    let s = merge::merge_csv(&args.vector, &args.scalar, &args.output, &options)?;
    if args.json {
        let v = serde_json::json!({
            "vector_rows": s.vector_rows,
            "scalar_rows": s.scalar_rows,
            "used": s.used,
            "dropped": s.dropped(),
            "dropped_before": s.dropped_before,
            "dropped_after": s.dropped_after,
            "dropped_gap": s.dropped_gap,
            "gaps": s.gaps,
            "max_gap_s": s.max_gap_s,
            "scalar_median_interval_s": s.scalar_median_interval_s,
            "lag_s": args.lag,
        });
        if args.output.as_os_str() == fluxcal::csv::STDIO {
            eprintln!("{v}");
        } else {
            crate::output::print_out(&format!("{v}\n"))?;
        }
    } else {
        eprintln!(
            "fluxcal merge: {} of {} vector rows used, {} dropped ({} before the scalar log, {} after it, {} in {} gaps longer than {} s); scalar log {} rows, median interval {} s, lag {} s -> {}",
            s.used,
            s.vector_rows,
            s.dropped(),
            s.dropped_before,
            s.dropped_after,
            s.dropped_gap,
            s.gaps,
            s.max_gap_s,
            s.scalar_rows,
            s.scalar_median_interval_s,
            args.lag,
            args.output.display()
        );
    }
    Ok(())
}
