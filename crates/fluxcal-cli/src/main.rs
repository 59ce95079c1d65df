//! The `fluxcal` command-line program: a thin layer over the library that
//! parses arguments, reads and writes files, and prints. One module per
//! subcommand.

use clap::{Args, Parser, Subcommand};
use std::process::ExitCode;

mod apply;
mod demo;
mod eval;
mod export;
mod fit;
mod input;
mod merge;
mod report;
mod simulate;

/// Exit code of a failure while running (bad data, failed fit, I/O error).
pub const EXIT_FAILURE: u8 = 1;

const AFTER_HELP: &str = "\
Exit codes:
  0  success
  1  failure while running: unreadable or malformed input (the message names
     the file, line and column), a fit that fails, an output that cannot be
     written; an existing output file is then left as it was
  2  usage error: unknown subcommand or option, missing or invalid argument

Typical session:
  fluxcal fit rotation.csv --model poly3 -o cal.json    fit a calibration
  fluxcal eval cal.json check.csv                       RMS on another file
  fluxcal apply cal.json log.csv -o log_cal.csv         calibrate a log
  fluxcal report cal.json rotation.csv --out report/    plots + HTML page";

/// Scalar calibration of three-axis magnetometers (Pang et al., IEEE Trans.
/// Magn. 2013): fit offsets, scale factors, non-orthogonality angles and
/// cubic scale-factor nonlinearity so that the vector readings' magnitude
/// matches a scalar reference (proton/Overhauser magnetometer or a known field).
#[derive(Debug, Parser)]
#[command(name = "fluxcal", version, about, long_about = None, after_help = AFTER_HELP)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Demo(demo::DemoArgs),
    Fit(fit::FitArgs),
    Eval(eval::EvalArgs),
    Apply(apply::ApplyArgs),
    Report(report::ReportArgs),
    Simulate(simulate::SimulateArgs),
    Merge(merge::MergeArgs),
    Export(export::ExportArgs),
}

/// Column names of the CSV input, shared by the subcommands.
#[derive(Debug, Clone, Args)]
pub struct VectorColumns {
    /// Names of the three raw vector columns, comma separated.
    #[arg(long = "cols", value_name = "X,Y,Z", default_value = "x,y,z", value_parser = parse_three)]
    pub vector: [String; 3],
}

/// The reference-magnitude column.
#[derive(Debug, Clone, Args)]
pub struct ReferenceColumn {
    /// Name of the scalar reference column (true field magnitude, e.g. from a
    /// proton magnetometer), in the unit the calibrated output should have.
    #[arg(long = "ref-col", value_name = "NAME", default_value = "f")]
    pub reference: String,
}

fn parse_three(s: &str) -> Result<[String; 3], String> {
    let parts: Vec<String> = s.split(',').map(|p| p.trim().to_string()).collect();
    match <[String; 3]>::try_from(parts) {
        Ok(p) if p.iter().all(|c| !c.is_empty()) => Ok(p),
        _ => Err(format!(
            "expected three comma-separated column names such as x,y,z, got '{s}'"
        )),
    }
}

/// Runs the program and maps errors to exit codes (clap exits with 2 itself
/// on usage errors).
fn main() -> ExitCode {
    restore_sigpipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fit(a) => fit::run(a),
        Command::Apply(a) => apply::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Report(a) => report::run(a),
        Command::Merge(a) => merge::run(a),
        Command::Export(a) => export::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fluxcal: error: {e:#}");
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

/// Lets a closed standard output (`fluxcal ... | head`) end the process the
/// way it ends other Unix filters, by SIGPIPE. Rust ignores SIGPIPE, so every
/// `println!` after the reader has gone would otherwise panic.
fn restore_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any thread exists; SIG_DFL
    // is a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Parameters (and standard errors when known) in paper Table I's layout.
pub fn format_params(
    p: &fluxcal::Params,
    se: Option<&fluxcal::format::Uncertainty>,
    units: &str,
) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let pm = |v: Option<f64>| v.map(|e| format!(" ± {e:.2e}")).unwrap_or_default();
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        for (n, k) in p.k[i].iter().enumerate() {
            let unit = match n {
                0 => String::new(),
                1 => format!(" {units}^-1"),
                _ => format!(" {units}^-{n}"),
            };
            let e = se.map(|u| u.k[i][n]);
            let value = if n == 0 {
                format!("{k:>14.7}")
            } else {
                format!("{k:>14.4e}")
            };
            let _ = writeln!(s, "  k{axis}{n:<2} = {value}{}{unit}", pm(e));
        }
    }
    for (name, v, e) in [
        ("alpha", p.alpha_deg, se.and_then(|u| u.alpha_deg)),
        ("beta", p.beta_deg, se.and_then(|u| u.beta_deg)),
        ("gamma", p.gamma_deg, se.and_then(|u| u.gamma_deg)),
    ] {
        let _ = writeln!(
            s,
            "  {name:<5} = {v:>14.6} deg{}",
            e.map(|e| format!(" ± {e:.6} deg ({:.2}\")", e * 3600.0))
                .unwrap_or_default()
        );
    }
    for i in 0..3 {
        let e = se.map(|u| u.offset[i]);
        let _ = writeln!(
            s,
            "  Er{}   = {:>14.3} {units}{}",
            i + 1,
            p.offset[i],
            e.map(|e| format!(" ± {e:.3} {units}")).unwrap_or_default()
        );
    }
    s
}

/// The covariate blocks of a calibration: reference, range and each drift
/// coefficient with its standard error, in plain units.
pub fn format_covariates(covs: &[fluxcal::model::covariate::Covariate], units: &str) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    for c in covs {
        let cu = &c.unit;
        let _ = writeln!(
            s,
            "  {} column '{}': reference {} {cu}, fitted range {} to {} {cu}",
            c.kind, c.column, c.reference, c.range[0], c.range[1]
        );
        let sym = c.kind.symbol();
        let groups = [
            (
                "dEr",
                c.coefficients.offset.as_ref(),
                c.std_errors.as_ref().and_then(|e| e.offset.as_ref()),
                units.to_string(),
            ),
            (
                "s",
                c.coefficients.scale.as_ref(),
                c.std_errors.as_ref().and_then(|e| e.scale.as_ref()),
                "1".to_string(),
            ),
            (
                "d",
                c.coefficients.angles_deg.as_ref(),
                c.std_errors.as_ref().and_then(|e| e.angles_deg.as_ref()),
                "deg".to_string(),
            ),
        ];
        for (prefix, values, errors, unit) in groups {
            let Some(values) = values else { continue };
            for (i, axis) in values.iter().enumerate() {
                let name = match prefix {
                    "dEr" => format!("dEr{}", i + 1),
                    "s" => format!("s{}", ["x", "y", "z"][i]),
                    _ => format!("d{}", ["alpha", "beta", "gamma"][i]),
                };
                for (p, v) in axis.iter().enumerate() {
                    let pow = if p == 0 {
                        String::new()
                    } else {
                        format!("^{}", p + 1)
                    };
                    let e = errors
                        .map(|e| format!(" ± {:.3e}", e[i][p]))
                        .unwrap_or_default();
                    let _ = writeln!(
                        s,
                        "  {:<12} = {v:>12.4e}{e} {unit}/{cu}{pow}",
                        format!("{name}/d{sym}{pow}")
                    );
                }
            }
        }
    }
    s
}

/// Prints the number of skipped rows and the first ten line numbers.
pub fn report_skipped(skipped: &[fluxcal::csv::SkippedRow]) {
    if skipped.is_empty() {
        return;
    }
    let first: Vec<String> = skipped
        .iter()
        .take(10)
        .map(|s| s.line.to_string())
        .collect();
    let (rows, lines) = if skipped.len() == 1 {
        ("row", "line")
    } else {
        ("rows", "lines")
    };
    eprintln!(
        "fluxcal: warning: skipped {} malformed {rows} ({lines} {}{}); first: line {}: {}",
        skipped.len(),
        first.join(", "),
        if skipped.len() > 10 { ", ..." } else { "" },
        skipped[0].line,
        skipped[0].reason
    );
}
