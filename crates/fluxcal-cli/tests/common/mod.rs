//! Helpers shared by the integration tests: the library's simulated test
//! sensors and data, and running the built binary.
#![allow(dead_code)] // each test crate uses a subset

#[path = "../../../fluxcal/tests/common/mod.rs"]
mod fixtures;
#[allow(unused_imports)] // each test crate uses a subset
pub use fixtures::*;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The built `fluxcal` binary.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fluxcal"))
}

/// A fresh, empty folder `name` (which may have several components) under
/// the target's folder for test files.
pub fn fresh_dir(name: impl AsRef<Path>) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `cmd`, asserts that it succeeded (else fails the test with its
/// standard error) and returns its output.
pub fn ok(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Standard output of `out` as JSON (a test failure that shows the text if
/// it is not).
pub fn json(out: &Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

/// Runs `cmd` with `input` on standard input; returns its output. The input
/// is written from a thread, so a child that fills its stdout pipe first
/// cannot deadlock against the test.
pub fn with_stdin(cmd: &mut std::process::Command, input: &[u8]) -> std::process::Output {
    use std::io::Write;
    use std::process::Stdio;
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_vec();
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&input);
    });
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    out
}

/// Fails the test unless `program` runs (`program --version`): the tests
/// that compile exported code need gcc and rustc on PATH.
pub fn need(program: &str) {
    let found = Command::new(program)
        .arg("--version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        found,
        "this test compiles the exported code with `{program}`, which was not found on PATH; install it (Debian: apt-get install gcc; rustc comes with the Rust toolchain)"
    );
}

/// Runs the compiler command `cmd`; fails the test with its standard
/// error if it fails.
pub fn compile(cmd: &mut Command) {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "compiling the exported code failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The `x y z` lines printed by exported code beside the rows of `apply`'s
/// CSV output `applied` (header skipped), as numbers, one pair per row.
pub fn exported_and_applied(exported: &str, applied: &str) -> Vec<(Vec<f64>, Vec<f64>)> {
    let want: Vec<Vec<f64>> = applied
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let got: Vec<Vec<f64>> = exported
        .lines()
        .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(got.len(), want.len(), "exported rows against applied rows");
    got.into_iter().zip(want).collect()
}
