//! The `fluxcal` command-line program: a thin layer over the library that
//! parses arguments, reads and writes files, and prints. One module per
//! subcommand.

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::process::ExitCode;

mod apply;
mod args;
mod demo;
mod eval;
mod export;
mod fit;
mod input;
mod merge;
mod output;
mod report;
mod simulate;
mod text;

use args::{parse_count, parse_positive_count, parse_u64, Usage, EXIT_FAILURE, EXIT_USAGE};
use text::{in_cli_words, printable};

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

/// The command line's definition, with what the derive cannot say: negative
/// numbers are values, not options (`--lag -1`, `--field -5`, refused as a
/// value with a message saying why), lists may start with a minus
/// (`--misalignment -0.5,0,0`), and counts say what they take.
fn command() -> clap::Command {
    let counts = [
        ("simulate", "samples"),
        ("simulate", "directions"),
        ("simulate", "magnitudes"),
    ];
    let seeds = [("simulate", "seed"), ("demo", "seed")];
    let lists = [
        ("simulate", "misalignment"),
        ("simulate", "tempco"),
        ("simulate", "temp_range"),
    ];
    let mut cmd = Cli::command()
        .allow_negative_numbers(true)
        .mut_arg("max_line_bytes", |a| a.value_parser(parse_positive_count))
        .mut_subcommands(|s| s.allow_negative_numbers(true));
    for (sub, arg) in counts {
        cmd = cmd.mut_subcommand(sub, |s| s.mut_arg(arg, |a| a.value_parser(parse_count)));
    }
    for (sub, arg) in seeds {
        cmd = cmd.mut_subcommand(sub, |s| s.mut_arg(arg, |a| a.value_parser(parse_u64)));
    }
    for (sub, arg) in lists {
        cmd = cmd.mut_subcommand(sub, |s| s.mut_arg(arg, |a| a.allow_hyphen_values(true)));
    }
    cmd
}

/// Runs the program and maps errors to exit codes (clap exits with 2 itself
/// on usage errors).
fn main() -> ExitCode {
    restore_sigpipe();
    remove_temporaries_on_signals();
    // Negative numbers are values, not options: `--lag -1`, `--field -5`
    // (refused as a value, with a message saying why, not as an option).
    let parsed = command()
        .try_get_matches()
        .and_then(|m| Cli::from_arg_matches(&m).map(|cli| (cli, m)));
    let (cli, matches) = match parsed {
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
    if let (Command::Simulate(a), Some(("simulate", m))) = (&cli.command, matches.subcommand()) {
        if let Err(e) = simulate::flags_used(a, m) {
            eprintln!("fluxcal: error: {e}");
            return ExitCode::from(EXIT_USAGE);
        }
    }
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
            eprintln!("fluxcal: error: {}", printable(&format!("{e:#}")));
            ExitCode::from(EXIT_USAGE)
        }
        Err(e) => {
            eprintln!("fluxcal: error: {}", printable(&in_cli_words(&e)));
            let usage = e.chain().any(|c| {
                matches!(
                    c.downcast_ref::<fluxcal::Error>(),
                    Some(
                        fluxcal::Error::InvalidOption { .. }
                            | fluxcal::Error::Options(_)
                            | fluxcal::Error::StdioTwice { .. }
                    )
                )
            });
            ExitCode::from(if usage { EXIT_USAGE } else { EXIT_FAILURE })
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
