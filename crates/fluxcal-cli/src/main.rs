//! The `fluxcal` command-line program: a thin layer over the library that
//! parses arguments, reads and writes files, and prints. One module per
//! subcommand.

use clap::{Args, CommandFactory, FromArgMatches, Parser, Subcommand};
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
/// Exit code of a usage error: clap's own, one found after parsing
/// ([`Usage`]), and an option value the library rejects
/// ([`fluxcal::Error::InvalidOption`]).
pub const EXIT_USAGE: u8 = 2;

/// A usage error found after parsing: options that contradict each other or
/// one that would have no effect. Exits with [`EXIT_USAGE`].
#[derive(Debug)]
pub struct Usage(pub String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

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
    /// Longest line of a CSV input, in bytes (default 1 MiB): a longer line
    /// (a binary file, a line that never ends) stops the read with an error
    /// instead of filling memory.
    #[arg(long, global = true, hide = true, value_name = "BYTES")]
    max_line_bytes: Option<usize>,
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
    // Refused with --field or --wmm, where it would be silently ignored.
    #[arg(long = "ref-col", value_name = "NAME", default_value = "f", conflicts_with_all = ["field", "wmm"])]
    pub reference: String,
}

fn parse_three(s: &str) -> Result<[String; 3], String> {
    let parts: Vec<String> = s.split(',').map(|p| p.trim().to_string()).collect();
    match <[String; 3]>::try_from(parts) {
        // The same column twice would calibrate one axis from another's
        // reading and pass the third through raw.
        Ok(p) if p[0] == p[1] || p[0] == p[2] || p[1] == p[2] => {
            Err(format!("the three columns must be different, got '{s}'"))
        }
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
    remove_temporaries_on_signals();
    // Negative numbers are values, not options: `--lag -1`, `--field -5`
    // (refused as a value, with a message saying why, not as an option).
    let parsed = Cli::command()
        .mut_subcommands(|s| s.allow_negative_numbers(true))
        .try_get_matches()
        .and_then(|m| Cli::from_arg_matches(&m));
    let cli = match parsed {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version go to stdout, usage errors to stderr; a
            // failed write (`--help > /dev/full`) is a failure, not success.
            let code = e.exit_code();
            return match e.print() {
                Ok(()) => ExitCode::from(code as u8),
                Err(err) if err.kind() == std::io::ErrorKind::BrokenPipe => {
                    ExitCode::from(code as u8)
                }
                Err(err) => {
                    eprintln!("fluxcal: error: writing to standard output: {err}");
                    ExitCode::from(EXIT_FAILURE)
                }
            };
        }
    };
    if let Some(bytes) = cli.max_line_bytes {
        fluxcal::csv::set_max_line_bytes(bytes);
    }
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
        Err(e) if e.downcast_ref::<Usage>().is_some() => {
            eprintln!("fluxcal: error: {e:#}");
            ExitCode::from(EXIT_USAGE)
        }
        Err(e) => {
            eprintln!("fluxcal: error: {}", in_cli_words(&e));
            let usage = e.chain().any(|c| {
                matches!(
                    c.downcast_ref::<fluxcal::Error>(),
                    Some(fluxcal::Error::InvalidOption { .. } | fluxcal::Error::StdioTwice { .. })
                )
            });
            ExitCode::from(if usage { EXIT_USAGE } else { EXIT_FAILURE })
        }
    }
}

/// An error chain as `outer: inner` (as anyhow's `{:#}` prints it), with the
/// library's errors in the words of this program: option fields become
/// their flags, and refusals say which flag overrides them.
fn in_cli_words(e: &anyhow::Error) -> String {
    e.chain()
        .map(|c| match c.downcast_ref::<fluxcal::Error>() {
            Some(fe) => library_error(fe),
            None => c.to_string(),
        })
        .collect::<Vec<_>>()
        .join(": ")
}

/// One library error in the program's words.
fn library_error(e: &fluxcal::Error) -> String {
    use fluxcal::Error;
    match e {
        Error::InvalidOption { field, message } => {
            format!("invalid option {}: {message}", flag_of(field))
        }
        Error::PoorCoverage { model: Some(_), .. } => {
            format!("{e} (use --force to fit anyway)")
        }
        Error::Collapsed { .. } => format!("{e} (use --force to keep it)"),
        Error::UndeterminedDrift { .. } => format!(
            "{e} (--temp-terms/--time-terms choose the terms; --force fits them anyway)"
        ),
        Error::Fold {
            fold,
            folds,
            held_out,
            error,
        } => format!(
            "cross-validation fold {fold} of {folds} (fitted without {held_out} of the samples): {}",
            library_error(error)
        ),
        Error::Data {
            option: Some(field),
            ..
        } => {
            let text = e.to_string();
            let token = format!("`{field}`");
            match text.rfind(&token) {
                Some(i) => format!("{}{}{}", &text[..i], flag_of(field), &text[i + token.len()..]),
                None => text,
            }
        }
        _ => in_flag_words(&e.to_string()),
    }
}

/// The library options that its data messages and warnings name in
/// backticks (e.g. `` `skip_lines` ``), which this program shows as flags.
const NAMED_OPTIONS: [&str; 5] = ["skip_lines", "lag_s", "outside", "min_samples", "units"];

/// `text` (a library message, warning or reason) with the options it
/// names in backticks written as this program's flags.
pub fn in_flag_words(text: &str) -> String {
    let mut out = text.to_string();
    for field in NAMED_OPTIONS {
        let token = format!("`{field}`");
        if out.contains(&token) {
            out = out.replace(&token, &flag_of(field));
        }
    }
    out
}

/// The flag that sets a library option field.
fn flag_of(field: &str) -> String {
    match field {
        "orders" => "--orders".into(),
        "model" => "--model".into(),
        "units" => "--units".into(),
        "wmm" => "--wmm".into(),
        "lang" => "--lang".into(),
        "name" => "--name".into(),
        "folds" => "--folds".into(),
        "reject_sigma" => "--reject-sigma".into(),
        "lag_s" => "--lag".into(),
        "max_gap_s" => "--max-gap".into(),
        "threshold" => "--still-threshold".into(),
        "window" => "--still-window".into(),
        "profile" => "--sensor".into(),
        "params" => "--params".into(),
        "step_deg" => "--step".into(),
        "dwell_s" => "--dwell".into(),
        "n" => "-n".into(),
        "field" => "--field".into(),
        "columns" => "--ref-col/--field".into(),
        "terms" => "--temp-terms/--time-terms".into(),
        "directions" => "--directions".into(),
        "magnitudes" => "--magnitudes".into(),
        "min_field_nt" => "--min-field/--max-field".into(),
        "noise_nt" => "--noise".into(),
        "reference_noise_nt" => "--ref-noise".into(),
        "reference_misalignment_deg" => "--misalignment".into(),
        "thermal" => "--thermal-rise/--tempco/--thermal-field".into(),
        "order" => "--temp-order/--time-order".into(),
        "outside" => "--outside".into(),
        "skip_lines" => "--skip-lines".into(),
        "min_samples" => "--min-still".into(),
        "temperature_range" => "--temp-range".into(),
        "robust" => "--robust/--reject-sigma".into(),
        "covariates" => "--temp-col/--time-col".into(),
        "scalar" => "input".into(),
        "reference" => "--ref-cols".into(),
        // Options without a flag of their own (LM settings, simulator
        // parameters from a file) keep the library's name.
        other => other.into(),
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

/// On SIGINT, SIGTERM or SIGHUP, removes the temporary files of outputs not
/// yet in place (a signal runs no destructors, so an interrupted `apply`
/// would leave a hidden file as large as its output), then exits with 128 +
/// the signal's number, as a shell reports a killed process. The signals are
/// blocked in every thread and taken by one thread with `sigwait`, so the
/// clean-up runs as ordinary code, not in a signal handler.
fn remove_temporaries_on_signals() {
    #[cfg(unix)]
    // SAFETY: called in main before any other thread exists, so the mask is
    // inherited by every thread started later (rayon's included); the
    // sigset is initialised by sigemptyset before use.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            libc::sigaddset(&mut set, sig);
        }
        if libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
            return;
        }
        let _ = std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                let mut sig: libc::c_int = 0;
                // SAFETY: `set` is a valid, initialised signal set.
                if libc::sigwait(&set, &mut sig) == 0 {
                    fluxcal::csv::remove_temporary_files();
                    std::process::exit(128 + sig);
                }
            });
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
    report_skipped_of(skipped, skipped.len() as u64);
}

/// [`report_skipped`] for `count` skipped rows of which `skipped` are the first.
pub fn report_skipped_of(skipped: &[fluxcal::csv::SkippedRow], count: u64) {
    if skipped.is_empty() {
        return;
    }
    let first: Vec<String> = skipped
        .iter()
        .take(10)
        .map(|s| s.line.to_string())
        .collect();
    let (rows, lines) = if count == 1 {
        ("row", "line")
    } else {
        ("rows", "lines")
    };
    eprintln!(
        "fluxcal: warning: skipped {} malformed {rows} ({lines} {}{}); first: line {}: {}",
        count,
        first.join(", "),
        if count > 10 { ", ..." } else { "" },
        skipped[0].line,
        in_flag_words(&skipped[0].reason)
    );
}
