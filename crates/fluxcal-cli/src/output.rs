//! Writing to standard output and standard error: the report, the
//! library's findings as warnings, skipped rows, and the progress bar.

use crate::text::in_flag_words;
use anyhow::Result;
use fluxcal::csv;
use std::io::IsTerminal;
use std::path::Path;

/// Prints the library's findings as warnings, in this program's words.
pub fn print_findings(findings: &[fluxcal::Finding]) {
    for f in findings {
        eprintln!("fluxcal: warning: {}", in_flag_words(&f.message));
    }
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

/// [`print_out`] of what `write` writes, through a buffer.
pub fn write_out(write: impl FnOnce(&mut dyn std::io::Write) -> std::io::Result<()>) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    match write(&mut out).and_then(|_| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::new(e).context("writing to standard output"))
        }
        _ => Ok(()),
    }
}

/// Writes `text` to standard output; a closed pipe (`fluxcal fit ... | head`)
/// ends the output quietly instead of panicking like `println!`.
pub fn print_out(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::new(e).context("writing to standard output"))
        }
        _ => Ok(()),
    }
}

/// Inputs from this size on get a progress bar (about a second of work).
const PROGRESS_FROM_BYTES: u64 = 64 << 20;

/// A progress bar over the input's bytes on stderr, for a large regular file
/// and only when stderr is a terminal (silent in pipes, logs and tests).
pub fn progress_bar(input: &Path) -> Option<indicatif::ProgressBar> {
    let len = csv::input_len(input)?;
    if len < PROGRESS_FROM_BYTES || !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = indicatif::ProgressBar::with_draw_target(
        Some(len),
        indicatif::ProgressDrawTarget::stderr(),
    );
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg} [{bar:40}] {bytes}/{total_bytes} ({bytes_per_sec}, {eta})",
        )
        .expect("a valid progress template")
        .progress_chars("=> "),
    );
    bar.set_message(format!("reading {}", input.display()));
    Some(bar)
}
