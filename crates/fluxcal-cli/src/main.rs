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
    /// Names of the three raw vector columns, comma separated [default:
    /// the calibration file's columns for apply/eval/report, else x,y,z].
    #[arg(long = "cols", value_name = "X,Y,Z", value_parser = parse_three)]
    pub vector: Option<[String; 3]>,
}

impl VectorColumns {
    /// The columns given, or `x,y,z`.
    pub fn get(&self) -> [String; 3] {
        self.vector
            .clone()
            .unwrap_or_else(|| ["x", "y", "z"].map(String::from))
    }

    /// The columns given, or `x,y,z`, borrowed.
    pub fn names(&self) -> [&str; 3] {
        match &self.vector {
            Some([x, y, z]) => [x, y, z],
            None => ["x", "y", "z"],
        }
    }
}

/// The reference-magnitude column.
#[derive(Debug, Clone, Args)]
pub struct ReferenceColumn {
    /// Name of the scalar reference column (true field magnitude, e.g. from a
    /// proton magnetometer), in the unit the calibrated output should have
    /// [default: the calibration file's reference for eval/report, else f].
    // Refused with --field or --wmm, where it would be silently ignored.
    #[arg(long = "ref-col", value_name = "NAME", conflicts_with_all = ["field", "wmm"])]
    pub reference: Option<String>,
}

impl ReferenceColumn {
    /// The column given, or `f`.
    pub fn get(&self) -> String {
        self.name().to_string()
    }

    /// The column given, or `f`, borrowed.
    pub fn name(&self) -> &str {
        self.reference.as_deref().unwrap_or("f")
    }
}

/// A whole number of at least `min` (a count or a seed), for clap: `-1`
/// is a value here, and the message says what the option takes instead of
/// clap's "invalid digit found in string".
fn whole_at_least(s: &str, min: u64) -> Result<u64, String> {
    let t = s.trim();
    let what = match min {
        0 => "a whole number, 0 or more".to_string(),
        1 => "a positive whole number".to_string(),
        m => format!("a whole number of at least {m}"),
    };
    match t.parse::<u64>() {
        Ok(v) if v >= min => Ok(v),
        Ok(v) => Err(format!("must be at least {min}, got {v}")),
        Err(_)
            if t.strip_prefix('-')
                .is_some_and(|r| r.parse::<f64>().is_ok()) =>
        {
            Err(format!("must be {what}; got the negative value '{t}'"))
        }
        Err(_) => Err(format!("expected {what}, got '{}'", short(t))),
    }
}

/// `s` cut to 40 characters for a message (a value of a million digits is
/// not a message).
pub fn short(s: &str) -> String {
    let head: String = s.chars().take(40).collect();
    let more = if head.len() < s.len() { "..." } else { "" };
    format!("{}{more}", inert(&head))
}

/// `s` with its control characters (NUL, escape sequences, carriage
/// returns; not newlines and tabs) written as escapes, so that a name from
/// a hostile file cannot drive the terminal a message is printed on.
pub fn inert(s: &str) -> String {
    if !s.chars().any(|c| c.is_control() && c != '\n' && c != '\t') {
        return s.to_string();
    }
    s.chars()
        .map(|c| {
            if c.is_control() && c != '\n' && c != '\t' {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// A number as echoed in a message: as written when it is short, else in
/// scientific notation (`1e308`, not 309 digits).
pub fn short_number(v: f64) -> String {
    let plain = v.to_string();
    if plain.len() <= 20 {
        plain
    } else {
        format!("{v:e}")
    }
}

/// The most bytes of one error message: a message is a few lines, and one
/// longer than this echoes a hostile input (a megabyte of header, of
/// digits) that every field's own shortening missed.
const MAX_MESSAGE_BYTES: usize = 4096;

/// An error message as printed: control characters made inert, and a
/// message longer than [`MAX_MESSAGE_BYTES`] cut in its middle (its start
/// names the file and line, its end says what to do).
pub fn printable(message: &str) -> String {
    let m = inert(message);
    if m.len() <= MAX_MESSAGE_BYTES {
        return m;
    }
    let mut head = MAX_MESSAGE_BYTES / 2;
    while !m.is_char_boundary(head) {
        head -= 1;
    }
    let mut tail = m.len() - MAX_MESSAGE_BYTES / 4;
    while !m.is_char_boundary(tail) {
        tail += 1;
    }
    format!(
        "{} [... {} bytes left out ...] {}",
        &m[..head],
        tail - head,
        &m[tail..]
    )
}

/// [`whole_at_least`] 0, as `u64`.
pub fn parse_u64(s: &str) -> Result<u64, String> {
    whole_at_least(s, 0)
}

/// [`whole_at_least`] 0, as `usize`.
pub fn parse_count(s: &str) -> Result<usize, String> {
    whole_at_least(s, 0).and_then(|v| usize::try_from(v).map_err(|_| format!("{v} is too large")))
}

/// [`whole_at_least`] 1, as `usize`.
pub fn parse_positive_count(s: &str) -> Result<usize, String> {
    whole_at_least(s, 1).and_then(|v| usize::try_from(v).map_err(|_| format!("{v} is too large")))
}

/// Refuses a column named twice, by one option or by two (`--cols x,y,x`,
/// `--ref-col` equal to a `--cols` entry, `--temp-col` equal to
/// `--time-col`...): each pair is (flag, column name). One column cannot
/// be two quantities, and reading it as both gives a result that looks
/// right and is not.
pub fn distinct_columns(named: &[(&str, &str)]) -> Result<(), Usage> {
    for (i, (flag_a, a)) in named.iter().enumerate() {
        if let Some((flag_b, _)) = named[i + 1..].iter().find(|(_, b)| b == a) {
            let by = if flag_a == flag_b {
                format!("twice by {flag_a}")
            } else {
                format!("by both {flag_a} and {flag_b}")
            };
            return Err(Usage(format!(
                "column '{}' is named {by}: each option needs a column of its own",
                short(a)
            )));
        }
    }
    Ok(())
}

fn parse_three(s: &str) -> Result<[String; 3], String> {
    let parts: Vec<String> = s.split(',').map(|p| p.trim().to_string()).collect();
    match <[String; 3]>::try_from(parts) {
        // The same column twice would calibrate one axis from another's
        // reading and pass the third through raw.
        Ok(p) if p[0] == p[1] || p[0] == p[2] || p[1] == p[2] => {
            let twice = if p[0] == p[1] || p[0] == p[2] {
                &p[0]
            } else {
                &p[1]
            };
            Err(format!(
                "column '{}' is named twice: the three columns must be different, got '{}'",
                short(twice),
                short(s)
            ))
        }
        Ok(p) if p.iter().all(|c| !c.is_empty()) => Ok(p),
        _ => Err(format!(
            "expected three comma-separated column names such as x,y,z, got '{}'",
            short(s)
        )),
    }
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

/// Refuses `simulate` options given on the command line that the chosen
/// strategy does not use (`-n` with the symmetric strategy, `--step` with
/// the coil...), and the thermal segment's options without `--thermal`:
/// each would be silently ignored.
fn simulate_flags_used(a: &simulate::SimulateArgs, m: &clap::ArgMatches) -> Result<(), Usage> {
    use simulate::StrategyName::*;
    let given = |id: &str| m.value_source(id) == Some(clap::parser::ValueSource::CommandLine);
    let strategy = match a.strategy {
        Symmetric => "symmetric",
        Random => "random",
        Coil => "coil",
    };
    let only: [(&str, &str, &[simulate::StrategyName]); 15] = [
        ("step", "--step", &[Symmetric]),
        ("dwell", "--dwell", &[Symmetric]),
        ("raw", "--raw", &[Symmetric]),
        ("samples", "-n", &[Random]),
        ("directions", "--directions", &[Coil]),
        ("magnitudes", "--magnitudes", &[Coil]),
        ("min_field", "--min-field", &[Coil]),
        ("max_field", "--max-field", &[Coil]),
        ("noise", "--noise", &[Coil]),
        ("ref_noise", "--ref-noise", &[Coil]),
        ("misalignment", "--misalignment", &[Coil]),
        ("thermal", "--thermal", &[Coil]),
        ("thermal_rise", "--thermal-rise", &[Coil]),
        ("tempco", "--tempco", &[Coil]),
        ("temp_range", "--temp-range", &[Symmetric, Random]),
    ];
    for (id, flag, strategies) in only {
        if given(id) && !strategies.contains(&a.strategy) {
            let names: Vec<String> = strategies
                .iter()
                .map(|s| format!("{s:?}").to_lowercase())
                .collect();
            let hint = if id == "temp_range" {
                "; a coil run's temperature column comes with --thermal (--thermal-rise, --tempco)"
            } else {
                ""
            };
            return Err(Usage(format!(
                "{flag} has no effect with --strategy {strategy} (it applies to --strategy {}){hint}",
                names.join(" and ")
            )));
        }
    }
    for (id, flag) in [
        ("thermal_rise", "--thermal-rise"),
        ("tempco", "--tempco"),
        ("thermal_field", "--thermal-field"),
    ] {
        if given(id) && !a.thermal {
            return Err(Usage(format!(
                "{flag} has no effect without --thermal (it shapes the thermal segment)"
            )));
        }
    }
    Ok(())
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
        if let Err(e) = simulate_flags_used(a, m) {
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
        // Its field names are the file's (serde's "expected one of
        // `format`, ..., `units`"), not options.
        Error::CalibrationFile { .. } => e.to_string(),
        _ => in_flag_words(&e.to_string()),
    }
}

/// The library options that its data messages and warnings name in
/// backticks (e.g. `` `skip_lines` ``), which this program shows as flags.
const NAMED_OPTIONS: [&str; 9] = [
    "skip_lines",
    "lag_s",
    "outside",
    "min_samples",
    "units",
    "precision",
    "temp_terms",
    "time_terms",
    "reference",
];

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
        "geomag" => "--geomag".into(),
        "field_model" => "--field-model".into(),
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
        "temp_terms" => "--temp-terms".into(),
        "time_terms" => "--time-terms".into(),
        "directions" => "--directions".into(),
        "magnitudes" => "--magnitudes".into(),
        "min_field_nt" => "--min-field/--max-field".into(),
        "noise_nt" => "--noise".into(),
        "reference_noise_nt" => "--ref-noise".into(),
        "reference_misalignment_deg" => "--misalignment".into(),
        "thermal" => "--thermal-rise/--tempco/--thermal-field".into(),
        "order" => "--temp-order/--time-order".into(),
        "outside" => "--outside".into(),
        "digits" => "--digits".into(),
        "precision" => "--precision".into(),
        "skip_lines" => "--skip-lines".into(),
        "min_samples" => "--min-still".into(),
        "ambient_ramp_c" => "--temp-range".into(),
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

/// The line that says which figures are in which unit, when the reference's
/// unit differs from the readings' (`fluxcal::reference` has the rule).
pub fn units_line(readings: &str, reference: &str) -> String {
    let what = if reference == fluxcal::reference::UNIT_SPHERE {
        " (the unit sphere of a bare --field 1: fractions of the field magnitude, 0.01 F = 1 %)"
    } else {
        ""
    };
    format!("units: readings and offsets in {readings}; reference, calibrated output and RMS in {reference}{what}")
}

/// The unit beside an RMS "before" (`|m| - F`, `m - B_ref`): the reference
/// unit when the readings share it, else both units, so that the raw
/// readings' figure (e.g. counts against a unit-sphere `F`) is not read as
/// an error in the reference unit.
pub fn before_unit(readings: &str, reference: &str) -> String {
    if readings == reference {
        reference.to_string()
    } else {
        format!("({readings} against {reference}: the raw readings are in another unit)")
    }
}

/// Parameters (and standard errors when known) in paper Table I's layout
/// ([`fluxcal::Params::entries`]).
pub fn format_params(
    p: &fluxcal::Params,
    se: Option<&fluxcal::format::Uncertainty>,
    units: &str,
) -> String {
    use fluxcal::model::ParamKind;
    use std::fmt::Write;
    let mut s = String::new();
    let pm = |v: Option<f64>| v.map(|e| format!(" ± {e:.2e}")).unwrap_or_default();
    for entry in p.entries() {
        let (name, v) = (entry.kind.name(), entry.value);
        match entry.kind {
            ParamKind::Scale { axis, power: n } => {
                let unit = match n {
                    0 => String::new(),
                    1 => format!(" {units}^-1"),
                    _ => format!(" {units}^-{n}"),
                };
                let e = se.map(|u| u.k[axis][n]);
                let value = if n == 0 {
                    format!("{v:>14.7}")
                } else {
                    format!("{v:>14.4e}")
                };
                let _ = writeln!(s, "  {name:<4} = {value}{}{unit}", pm(e));
            }
            ParamKind::Angle(i) => {
                let e = se.and_then(|u| [u.alpha_deg, u.beta_deg, u.gamma_deg][i]);
                let _ = writeln!(
                    s,
                    "  {name:<5} = {v:>14.6} deg{}",
                    e.map(|e| format!(" ± {e:.6} deg ({:.2}\")", e * 3600.0))
                        .unwrap_or_default()
                );
            }
            ParamKind::Offset(i) => {
                let e = se.map(|u| u.offset[i]);
                let _ = writeln!(
                    s,
                    "  {name:<5} = {v:>14.3} {units}{}",
                    e.map(|e| format!(" ± {e:.3} {units}")).unwrap_or_default()
                );
            }
            // Params hold the offset structure's common scale on every
            // axis: entries() lists it as each axis's Scale.
            ParamKind::CommonScale => {}
        }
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

/// Prints the number of skipped rows (`count`, of which `skipped` are the
/// first) and the first ten line numbers.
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

#[cfg(test)]
mod message_tests {
    use super::*;

    #[test]
    fn messages_are_bounded_and_inert() {
        assert_eq!(short_number(48997.4), "48997.4");
        assert_eq!(short_number(1e308), "1e308");
        assert_eq!(inert("a\u{0}b\u{1b}[31m\nc"), "a\\u{0}b\\u{1b}[31m\nc");
        let m = printable(&format!("f.csv:2: {} end", "x".repeat(1 << 20)));
        assert!(m.len() < MAX_MESSAGE_BYTES + 100, "{}", m.len());
        assert!(m.starts_with("f.csv:2: xxx") && m.ends_with("x end"), "{m}");
        assert!(m.contains("bytes left out"));
        assert_eq!(printable("short"), "short");
        // A cut never splits a character.
        let m = printable(&"é".repeat(10_000));
        assert!(m.contains("bytes left out"));
        assert_eq!(
            short(&format!("{}\u{7}", "q".repeat(39))),
            format!("{}\\u{{7}}", "q".repeat(39))
        );
    }
}
