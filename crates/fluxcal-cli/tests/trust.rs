//! End-to-end tests of the guarantees against hostile use (issue 15), one
//! test per class: outputs that are devices, planted temporary names,
//! outputs equal to inputs or to each other, partial failures, modes and
//! symlinks, interrupted runs, code generated from hostile strings, nonsense
//! calibration files, checked writes to standard output, and inputs that
//! would take unbounded memory.

use crate::common;
use common::{bin, fresh_dir};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn dir(name: &str) -> PathBuf {
    fresh_dir(Path::new("trust").join(name))
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Runs `cmd` in `cwd`; expects exit code `code` and each of `words` in
/// standard error, and no panic.
fn expect(cmd: &mut Command, cwd: &Path, code: i32, words: &[&str]) -> Output {
    let out = cmd.current_dir(cwd).output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(code), "{cmd:?}: stderr:\n{err}");
    for w in words {
        assert!(err.contains(w), "{cmd:?}: missing '{w}' in:\n{err}");
    }
    assert!(!err.contains("panicked"), "{cmd:?} panicked:\n{err}");
    out
}

/// A simulated run `rnd.csv` and its linear calibration `cal.json` in `d`.
fn setup(d: &Path) {
    expect(
        bin().args([
            "simulate",
            "--strategy",
            "random",
            "-n",
            "400",
            "-o",
            "rnd.csv",
        ]),
        d,
        0,
        &[],
    );
    expect(
        bin().args(["fit", "rnd.csv", "--model", "linear", "-o", "cal.json"]),
        d,
        0,
        &[],
    );
}

/// Names in `d` that look like temporary files (any hidden file).
fn hidden(d: &Path) -> Vec<String> {
    std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

fn is_char_device(p: &str) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::metadata(p).unwrap().file_type().is_char_device()
}

#[test]
fn devices_and_stdout_are_written_in_place() {
    let d = dir("devices");
    setup(&d);
    expect(
        bin().args(["apply", "cal.json", "rnd.csv", "-o", "/dev/full"]),
        &d,
        1,
        &["/dev/full", "No space left on device"],
    );
    assert!(is_char_device("/dev/full"));
    expect(
        bin().args(["apply", "cal.json", "rnd.csv", "-o", "/dev/null"]),
        &d,
        0,
        &[],
    );
    assert!(is_char_device("/dev/null"));
    let out = expect(bin().args(["simulate", "-o", "/dev/stdout"]), &d, 0, &[]);
    assert!(out.stdout.starts_with(b"t,x,y,z,f\n"), "nothing on stdout");
    assert!(hidden(&d).is_empty(), "{:?}", hidden(&d));
}

#[test]
fn a_symlink_planted_at_a_temporary_name_is_not_followed() {
    let d = dir("planted");
    setup(&d);
    std::fs::write(d.join("victim.txt"), "victim\n").unwrap();
    // The process ids the next processes are likely to get: earlier
    // versions named the temporary file `.out.csv.PID.tmp`.
    let mut next = Command::new("true").spawn().unwrap();
    let pid = next.id();
    next.wait().unwrap();
    for p in pid..pid + 400 {
        std::os::unix::fs::symlink("victim.txt", d.join(format!(".out.csv.{p}.tmp"))).unwrap();
    }
    expect(
        bin().args(["apply", "cal.json", "rnd.csv", "-o", "out.csv"]),
        &d,
        0,
        &[],
    );
    assert_eq!(
        std::fs::read_to_string(d.join("victim.txt")).unwrap(),
        "victim\n"
    );
    let meta = std::fs::symlink_metadata(d.join("out.csv")).unwrap();
    assert!(meta.file_type().is_file(), "out.csv is not a regular file");
}

#[test]
fn an_output_equal_to_an_input_or_another_output_is_refused() {
    let d = dir("same");
    setup(&d);
    let raw = std::fs::read(d.join("rnd.csv")).unwrap();
    // Standard input redirected from the output file.
    let out = bin()
        .args(["apply", "cal.json", "-", "-o", "rnd.csv"])
        .current_dir(&d)
        .stdin(std::fs::File::open(d.join("rnd.csv")).unwrap())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("standard input"), "{}", stderr(&out));
    // A hard link to the input.
    std::fs::hard_link(d.join("rnd.csv"), d.join("link.csv")).unwrap();
    expect(
        bin().args(["apply", "cal.json", "link.csv", "-o", "rnd.csv"]),
        &d,
        1,
        &["also an input"],
    );
    // Two outputs that are one file, spelled differently.
    expect(
        bin().args(["simulate", "-o", "a.csv", "--truth", "./a.csv"]),
        &d,
        1,
        &["same file"],
    );
    assert!(!d.join("a.csv").exists());
    expect(
        bin().args(["apply", "-", "-", "-o", "x.csv"]),
        &d,
        2,
        &["standard input is named twice"],
    );
    assert_eq!(std::fs::read(d.join("rnd.csv")).unwrap(), raw);
}

#[test]
fn the_outputs_of_one_run_are_replaced_together_or_not_at_all() {
    let d = dir("together");
    setup(&d);
    std::fs::write(d.join("a.csv"), "keep\n").unwrap();
    expect(
        bin().args(["simulate", "-o", "a.csv", "--truth", "nodir/t.json"]),
        &d,
        1,
        &["nodir"],
    );
    assert_eq!(std::fs::read_to_string(d.join("a.csv")).unwrap(), "keep\n");
    // A report that fails at its last file leaves the old figures.
    expect(
        bin().args(["report", "cal.json", "rnd.csv", "--out", "rep"]),
        &d,
        0,
        &[],
    );
    let svgs: Vec<PathBuf> = std::fs::read_dir(d.join("rep"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "svg"))
        .collect();
    assert!(!svgs.is_empty());
    for p in &svgs {
        std::fs::write(p, "old figure").unwrap();
    }
    std::fs::remove_file(d.join("rep/index.html")).unwrap();
    std::fs::create_dir(d.join("rep/index.html")).unwrap();
    expect(
        bin().args(["report", "cal.json", "rnd.csv", "--out", "rep"]),
        &d,
        1,
        &["index.html"],
    );
    for p in &svgs {
        assert_eq!(std::fs::read_to_string(p).unwrap(), "old figure", "{p:?}");
    }
    assert!(hidden(&d.join("rep")).is_empty());
    // A calibration file is replaced only once the report is printed.
    std::fs::write(d.join("c.json"), "old\n").unwrap();
    let out = bin()
        .args(["fit", "rnd.csv", "--model", "linear", "-o", "c.json"])
        .current_dir(&d)
        .stdout(std::fs::File::create("/dev/full").unwrap())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert_eq!(std::fs::read_to_string(d.join("c.json")).unwrap(), "old\n");
}

#[test]
fn a_replaced_output_keeps_its_mode_and_its_symlink() {
    use std::os::unix::fs::PermissionsExt;
    let d = dir("mode");
    setup(&d);
    std::fs::write(d.join("m.csv"), "old\n").unwrap();
    std::fs::set_permissions(d.join("m.csv"), std::fs::Permissions::from_mode(0o600)).unwrap();
    std::os::unix::fs::symlink("m.csv", d.join("l.csv")).unwrap();
    expect(
        bin().args(["apply", "cal.json", "rnd.csv", "-o", "l.csv"]),
        &d,
        0,
        &[],
    );
    let link = std::fs::symlink_metadata(d.join("l.csv")).unwrap();
    assert!(link.file_type().is_symlink(), "the symlink was replaced");
    let meta = std::fs::metadata(d.join("m.csv")).unwrap();
    assert_eq!(meta.permissions().mode() & 0o7777, 0o600);
    assert!(std::fs::read_to_string(d.join("m.csv"))
        .unwrap()
        .starts_with("t,x,y,z,f,b"));
}

#[test]
fn an_interrupted_run_leaves_no_temporary_file() {
    let d = dir("signal");
    setup(&d);
    let rows = std::fs::read_to_string(d.join("rnd.csv")).unwrap();
    for sig in ["TERM", "INT"] {
        let mut child = bin()
            .args(["apply", "cal.json", "-", "-o", "out.csv"])
            .current_dir(&d)
            .stdin(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut stdin = child.stdin.take().unwrap();
        // Enough rows to be written to the temporary file; the input stays
        // open, so the run is still going when the signal comes.
        for _ in 0..20 {
            stdin.write_all(rows.as_bytes()).unwrap();
            stdin
                .write_all(rows.split_once('\n').unwrap().1.as_bytes())
                .unwrap();
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
        assert!(!hidden(&d).is_empty(), "no temporary file while running");
        let kill = Command::new("kill")
            .args([format!("-{sig}"), child.id().to_string()])
            .status()
            .unwrap();
        assert!(kill.success());
        // Bounded wait: a signal ignored by the test's parent stays ignored.
        let start = std::time::Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break status;
            }
            if start.elapsed() > std::time::Duration::from_secs(20) {
                let _ = child.kill();
                panic!("SIG{sig} did not end the run");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        drop(stdin);
        assert!(!status.success());
        assert!(hidden(&d).is_empty(), "SIG{sig} left {:?}", hidden(&d));
        assert!(!d.join("out.csv").exists());
    }
}

/// `cal.json` of `d` with `edit` applied, written as `name`.
fn edited(d: &Path, name: &str, edit: impl Fn(&mut serde_json::Value)) -> String {
    let mut v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("cal.json")).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(d.join(name), serde_json::to_string_pretty(&v).unwrap()).unwrap();
    name.to_string()
}

#[test]
fn hostile_strings_never_become_code() {
    let d = dir("export");
    setup(&d);
    let units = edited(&d, "units.json", |v| {
        v["units"] = "nT */ int injected = 1; /*".into()
    });
    expect(
        bin().args(["export", &units, "--lang", "c"]),
        &d,
        1,
        &["units"],
    );
    let newline = edited(&d, "nl.json", |v| {
        v["units"] = "nT\nfn injected() {}".into()
    });
    expect(
        bin().args(["export", &newline, "--lang", "rust"]),
        &d,
        1,
        &["units"],
    );
    let script = edited(&d, "script.json", |v| v["units"] = "</script>".into());
    expect(
        bin().args(["report", &script, "rnd.csv", "--out", "rep"]),
        &d,
        1,
        &["units"],
    );
    // A path that closes a C comment or ends a Rust line comment.
    for (sub, lang) in [("a*", "c"), ("b\nfn injected() {}\n//", "rust")] {
        std::fs::create_dir_all(d.join(sub)).unwrap();
        std::fs::copy(d.join("cal.json"), d.join(sub).join("x.json")).unwrap();
        let path = format!("{sub}/x.json");
        let out = expect(bin().args(["export", &path, "--lang", lang]), &d, 0, &[]);
        let code = String::from_utf8(out.stdout).unwrap();
        assert!(!code.contains("*/x.json"), "{code}");
        assert!(!code.contains("\nfn injected"), "{code}");
    }
}

#[test]
fn nonsense_calibration_files_are_refused() {
    let d = dir("nonsense");
    setup(&d);
    let cases: Vec<(String, &str)> = vec![
        (
            edited(&d, "k0.json", |v| v["params"]["k"][0][0] = 0.0.into()),
            "singular",
        ),
        (
            edited(&d, "g90.json", |v| v["params"]["gamma_deg"] = 90.0.into()),
            "gamma_deg",
        ),
        (
            edited(&d, "big.json", |v| v["params"]["alpha_deg"] = 1e6.into()),
            "alpha_deg",
        ),
        (
            edited(&d, "offset.json", |v| {
                v["model"] = "offset".into();
                v["params"]["alpha_deg"] = 10.0.into();
                v["uncertainty"] = serde_json::Value::Null;
            }),
            "orthogonal",
        ),
        (
            edited(&d, "corr.json", |v| {
                v["uncertainty"]["correlation"]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            }),
            "correlation",
        ),
    ];
    for (file, word) in &cases {
        for cmd in [
            vec!["apply", file.as_str(), "rnd.csv", "-o", "o.csv"],
            vec!["report", file.as_str(), "rnd.csv", "--out", "rep"],
        ] {
            expect(bin().args(&cmd), &d, 1, &[file.as_str(), word]);
        }
    }
    assert!(!d.join("o.csv").exists());
}

#[test]
fn every_write_to_standard_output_is_checked() {
    let d = dir("stdout");
    setup(&d);
    let full = || std::fs::File::create("/dev/full").unwrap();
    for args in [
        vec!["eval", "cal.json", "rnd.csv"],
        vec!["export", "cal.json", "--lang", "c"],
        vec!["demo", "--out", "demo"],
        vec!["--help"],
        vec!["fit", "--help"],
    ] {
        let out = bin()
            .args(&args)
            .current_dir(&d)
            .stdout(full())
            .output()
            .unwrap();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("No space left"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn inputs_are_read_within_limits() {
    let d = dir("limits");
    setup(&d);
    expect(
        bin().args(["fit", "/dev/zero"]),
        &d,
        1,
        &["/dev/zero", "line 1", "longer than 1048576 bytes"],
    );
    let mut long = b"x,y,z,f\n1,2,3,4\n".to_vec();
    long.resize(long.len() + (3 << 20), b'1');
    std::fs::write(d.join("long.csv"), &long).unwrap();
    for cmd in [
        vec!["fit", "long.csv"],
        vec!["apply", "cal.json", "long.csv", "-o", "o.csv"],
        vec!["eval", "cal.json", "long.csv", "--skip-bad"],
    ] {
        expect(
            bin().args(&cmd),
            &d,
            1,
            &["long.csv", "line 3", "longer than"],
        );
    }
    // The limit can be raised.
    expect(
        bin().args(["--max-line-bytes", "8000000", "fit", "long.csv"]),
        &d,
        1,
        &["long.csv:3"],
    );
    // A calibration file far larger than any calibration.
    let mut big = std::fs::read(d.join("cal.json")).unwrap();
    big.resize(17 << 20, b' ');
    std::fs::write(d.join("big.json"), &big).unwrap();
    expect(
        bin().args(["apply", "big.json", "rnd.csv", "-o", "o.csv"]),
        &d,
        1,
        &["big.json", "larger than 16 MiB"],
    );
    assert!(!d.join("o.csv").exists());
}

#[test]
fn overlapping_and_inert_options_are_usage_errors() {
    let d = dir("options");
    setup(&d);
    for (args, word) in [
        (
            vec![
                "apply", "cal.json", "rnd.csv", "--cols", "x,y,x", "-o", "o.csv",
            ],
            "different",
        ),
        (
            vec!["fit", "rnd.csv", "--cols", "x,y,f", "--ref-col", "f"],
            "both",
        ),
        (
            vec!["fit", "rnd.csv", "--field", "48997", "--ref-col", "nope"],
            "--ref-col",
        ),
        (
            vec!["fit", "rnd.csv", "--still-threshold", "3"],
            "--still-threshold",
        ),
        (
            vec!["fit", "rnd.csv", "--cv-blocks", "--folds", "0"],
            "--cv-blocks",
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "--mag-col",
                "",
                "-o",
                "o.csv",
            ],
            "--mag-col",
        ),
    ] {
        expect(bin().args(&args), &d, 2, &[word]);
    }
    assert!(!d.join("o.csv").exists());
}

/// Every way of naming one column for two quantities, in every command,
/// is a usage error that names the column and both flags, before anything
/// is read or written.
#[test]
fn a_column_named_twice_is_refused_everywhere() {
    let d = dir("columns");
    setup(&d);
    let cases: Vec<(Vec<&str>, &[&str])> = vec![
        (vec!["fit", "rnd.csv", "--cols", "x,y,x"], &["'x'", "twice"]),
        (
            vec!["fit", "rnd.csv", "--ref-col", "x"],
            &["'x'", "--cols", "--ref-col"],
        ),
        (
            vec!["fit", "rnd.csv", "--temp-col", "y"],
            &["'y'", "--cols", "--temp-col"],
        ),
        (
            vec!["fit", "rnd.csv", "--time-col", "f"],
            &["'f'", "--ref-col", "--time-col"],
        ),
        (
            vec!["fit", "rnd.csv", "--temp-col", "t", "--time-col", "t"],
            &["'t'", "--temp-col", "--time-col"],
        ),
        (
            vec!["fit", "rnd.csv", "--average-by", "z"],
            &["'z'", "--cols", "--average-by"],
        ),
        (
            vec!["fit", "rnd.csv", "--average-by", "f"],
            &["'f'", "--ref-col", "--average-by"],
        ),
        (
            vec!["fit", "rnd.csv", "--ref-cols", "t,y,f"],
            &["'y'", "--cols", "--ref-cols"],
        ),
        (
            vec!["fit", "rnd.csv", "--ref-cols", "a,a,b"],
            &["'a'", "twice"],
        ),
        (
            vec!["fit", "rnd.csv", "--ref-cols", "a,b,c", "--temp-col", "b"],
            &["'b'", "--ref-cols", "--temp-col"],
        ),
        (
            vec!["eval", "cal.json", "rnd.csv", "--ref-col", "z"],
            &["'z'", "--cols", "--ref-col"],
        ),
        (
            vec!["eval", "cal.json", "rnd.csv", "--temp-col", "x"],
            &["'x'", "--cols", "--temp-col"],
        ),
        (
            vec![
                "report",
                "cal.json",
                "rnd.csv",
                "--ref-col",
                "y",
                "--out",
                "r",
            ],
            &["'y'", "--cols", "--ref-col"],
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "--mag-col",
                "x",
                "-o",
                "o.csv",
            ],
            &["'x'", "--cols", "--mag-col"],
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "--temp-col",
                "z",
                "-o",
                "o.csv",
            ],
            &["'z'", "--cols", "--temp-col"],
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "--time-col",
                "b",
                "-o",
                "o.csv",
            ],
            &["'b'", "--mag-col", "--time-col"],
        ),
        (
            vec!["merge", "rnd.csv", "rnd.csv", "-o", "m.csv", "--time", "f"],
            &["'f'", "--time", "--scalar-col"],
        ),
        (
            vec![
                "merge",
                "rnd.csv",
                "rnd.csv",
                "-o",
                "m.csv",
                "--scalar-time",
                "x",
                "--scalar-col",
                "x",
            ],
            &["'x'", "--scalar-time", "--scalar-col"],
        ),
    ];
    for (args, words) in cases {
        expect(bin().args(&args), &d, 2, words);
    }
    for f in ["o.csv", "m.csv", "r"] {
        assert!(!d.join(f).exists(), "{f}");
    }
    // A column that is not read (the reference with --field) is free.
    expect(
        bin().args(["fit", "rnd.csv", "--field", "48997", "--ref-col", "x"]),
        &d,
        2,
        &["--field", "--ref-col"],
    );
}

/// Options that would do nothing, or contradict another, are usage errors
/// even at their default values.
#[test]
fn inert_options_are_refused_even_at_their_defaults() {
    let d = dir("inert");
    setup(&d);
    let cases: Vec<(Vec<&str>, &[&str])> = vec![
        (
            vec!["fit", "rnd.csv", "--still-window", "20"],
            &["--still-window", "--detect-stationary"],
        ),
        (
            vec!["fit", "rnd.csv", "--min-still", "40"],
            &["--min-still", "--detect-stationary"],
        ),
        (
            vec!["fit", "rnd.csv", "--min-still", "40", "--average-by", "t"],
            &["--min-still", "--average-by"],
        ),
        (
            vec!["eval", "cal.json", "rnd.csv", "--still-threshold", "3"],
            &["--still-threshold"],
        ),
        (
            vec!["fit", "rnd.csv", "--cv-shuffle", "--folds", "0"],
            &["--cv-shuffle", "--folds 0"],
        ),
        (
            vec!["fit", "rnd.csv", "--seed", "0", "--folds", "0"],
            &["--seed", "--folds 0"],
        ),
        (
            vec!["fit", "rnd.csv", "--seed", "3", "--cv-blocks"],
            &["--seed", "--cv-blocks"],
        ),
        (
            vec!["fit", "rnd.csv", "--model", "poly3", "--orders", "3,3,1"],
            &["--orders", "poly3"],
        ),
        (
            vec!["fit", "rnd.csv", "--model", "auto", "--orders", "3,3,1"],
            &["--orders", "auto"],
        ),
        (
            vec!["fit", "rnd.csv", "--model", "offset", "--orders", "1,1,1"],
            &["offset", "--orders"],
        ),
        (vec!["fit", "rnd.csv", "--temp-order", "2"], &["--temp-col"]),
        (vec!["fit", "rnd.csv", "--time-unit", "h"], &["--time-col"]),
        (
            vec!["fit", "rnd.csv", "--temp-col", "t", "--detect-stationary"],
            &["--temp-col", "--detect-stationary"],
        ),
        (
            vec!["eval", "cal.json", "rnd.csv", "--outside", "clamp"],
            &["--outside", "no covariates"],
        ),
        (
            vec!["eval", "cal.json", "rnd.csv", "--time-col", "t"],
            &["--time-col", "no time drift"],
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "--outside",
                "error",
                "-o",
                "o.csv",
            ],
            &["--outside"],
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "--temp-col",
                "t",
                "-o",
                "o.csv",
            ],
            &["--temp-col", "no temperature drift"],
        ),
        (
            vec![
                "apply", "cal.json", "rnd.csv", "--frame", "sensor", "-o", "o.csv",
            ],
            &["--frame", "no alignment"],
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "--frame",
                "reference",
                "-o",
                "o.csv",
            ],
            &["--frame", "no alignment"],
        ),
        (
            vec![
                "report",
                "cal.json",
                "rnd.csv",
                "--ref-cols",
                "a,b,c",
                "--out",
                "r",
            ],
            &["--ref-cols", "report"],
        ),
        (
            vec!["simulate", "-n", "100", "-o", "o.csv"],
            &["-n", "--strategy symmetric"],
        ),
        (
            vec![
                "simulate",
                "--strategy",
                "random",
                "--step",
                "30",
                "-o",
                "o.csv",
            ],
            &["--step", "symmetric"],
        ),
        (
            vec![
                "simulate",
                "--strategy",
                "coil",
                "--tempco",
                "1,2,3",
                "-o",
                "o.csv",
            ],
            &["--tempco", "--thermal"],
        ),
        (
            vec![
                "simulate",
                "--strategy",
                "coil",
                "--temp-range",
                "10,30",
                "-o",
                "o.csv",
            ],
            &["--temp-range", "coil"],
        ),
    ];
    for (args, words) in cases {
        expect(bin().args(&args), &d, 2, words);
    }
    assert!(!d.join("o.csv").exists());
    assert!(!d.join("r").exists());
    // The same options where they do something are accepted.
    expect(
        bin().args([
            "fit",
            "rnd.csv",
            "--seed",
            "3",
            "--cv-shuffle",
            "--folds",
            "4",
        ]),
        &d,
        0,
        &[],
    );
    expect(
        bin().args([
            "fit", "rnd.csv", "--model", "linear", "--orders", "1,0,0", "--folds", "0",
        ]),
        &d,
        0,
        &[],
    );
}

#[test]
fn negative_numbers_are_values() {
    let d = dir("negative");
    setup(&d);
    // A southern site: the value starts with '-'.
    let out = expect(
        bin().args([
            "fit",
            "rnd.csv",
            "--wmm",
            "-32.89,-68.84,750,2025-08-17",
            "--json",
        ]),
        &d,
        0,
        &[],
    );
    assert!(!out.stdout.is_empty());
    // Lists that start with a minus.
    for args in [
        vec![
            "simulate",
            "--strategy",
            "coil",
            "--misalignment",
            "-0.5,0.1,0",
            "-o",
            "c.csv",
        ],
        vec![
            "simulate",
            "--strategy",
            "random",
            "-n",
            "100",
            "--temp-range",
            "-10,30",
            "-o",
            "w.csv",
        ],
    ] {
        expect(bin().args(&args), &d, 0, &[]);
    }
    for (args, word) in [
        (vec!["fit", "rnd.csv", "--field", "-5"], "positive"),
        (
            vec![
                "merge",
                "rnd.csv",
                "rnd.csv",
                "-o",
                "m.csv",
                "--max-gap",
                "-1",
            ],
            "positive",
        ),
    ] {
        let out = bin().args(&args).current_dir(&d).output().unwrap();
        let err = stderr(&out);
        assert!(err.contains(word), "{args:?}: {err}");
        assert!(!err.contains("tip: to pass '-"), "{args:?}: {err}");
    }
    // Counts refuse a negative value by saying what they take, exit 2.
    for (args, words) in [
        (
            vec!["fit", "rnd.csv", "--folds", "-1"],
            ["--folds", "0 or more"],
        ),
        (
            vec!["fit", "rnd.csv", "--skip-lines", "-1"],
            ["--skip-lines", "0 or more"],
        ),
        (
            vec![
                "apply",
                "cal.json",
                "rnd.csv",
                "-o",
                "o.csv",
                "--skip-lines",
                "-2",
            ],
            ["--skip-lines", "0 or more"],
        ),
        (
            vec!["fit", "rnd.csv", "--seed", "-7"],
            ["--seed", "0 or more"],
        ),
        (
            vec![
                "fit",
                "rnd.csv",
                "--detect-stationary",
                "--min-still",
                "-40",
            ],
            ["--min-still", "positive"],
        ),
        (
            vec![
                "fit",
                "rnd.csv",
                "--detect-stationary",
                "--still-window",
                "0",
            ],
            ["--still-window", "at least 1"],
        ),
        (
            vec!["fit", "rnd.csv", "--temp-col", "t", "--temp-order", "-1"],
            ["--temp-order", "0 or more"],
        ),
        (
            vec!["fit", "rnd.csv", "--reject-sigma", "-3"],
            ["--reject-sigma", "positive"],
        ),
        (
            vec![
                "fit",
                "rnd.csv",
                "--detect-stationary",
                "--still-threshold",
                "-1",
            ],
            ["--still-threshold", "positive"],
        ),
        (
            vec!["fit", "rnd.csv", "--orders", "-1,0,0"],
            ["--orders", "0 or more"],
        ),
        (
            vec!["simulate", "--strategy", "random", "-n", "-5"],
            ["--samples", "0 or more"],
        ),
        (vec!["simulate", "--seed", "-1"], ["--seed", "0 or more"]),
        (
            vec!["--max-line-bytes", "-1", "fit", "rnd.csv"],
            ["--max-line-bytes", "positive"],
        ),
    ] {
        let out = expect(bin().args(&args), &d, 2, &words);
        assert!(!stderr(&out).contains("tip:"), "{args:?}: {}", stderr(&out));
    }
    assert!(!d.join("o.csv").exists());
}

#[test]
fn skipped_rows_are_counted_not_kept_and_none_calibrated_is_an_error() {
    let d = dir("skipbad");
    setup(&d);
    let mut text = String::from("x,y,z,f\n");
    for _ in 0..5000 {
        text.push_str("a,1,1,1\n");
    }
    std::fs::write(d.join("bad.csv"), &text).unwrap();
    expect(
        bin().args(["apply", "cal.json", "bad.csv", "--skip-bad", "-o", "o.csv"]),
        &d,
        1,
        &["bad.csv", "no row could be calibrated", "5000"],
    );
    assert!(!d.join("o.csv").exists());
    // With good rows too: the count is of all, the list of the first ten.
    let good = std::fs::read_to_string(d.join("rnd.csv")).unwrap();
    std::fs::write(
        d.join("mixed.csv"),
        format!("{good}{}", text.split_once('\n').unwrap().1),
    )
    .unwrap();
    let out = expect(
        bin().args([
            "apply",
            "cal.json",
            "mixed.csv",
            "--skip-bad",
            "-o",
            "o.csv",
        ]),
        &d,
        0,
        &["skipped 5000 malformed rows", ", ..."],
    );
    drop(out);
    // fit and eval count the same way, and none usable is an error.
    for cmd in [
        vec!["fit", "mixed.csv", "--skip-bad", "--json"],
        vec!["eval", "cal.json", "mixed.csv", "--skip-bad", "--json"],
    ] {
        let out = expect(
            bin().args(&cmd),
            &d,
            0,
            &["skipped 5000 malformed rows", ", ..."],
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["skipped_rows"], 5000, "{cmd:?}");
        assert_eq!(v["n"], 400, "{cmd:?}");
    }
    for cmd in [
        vec!["fit", "bad.csv", "--skip-bad"],
        vec!["eval", "cal.json", "bad.csv", "--skip-bad"],
    ] {
        expect(
            bin().args(&cmd),
            &d,
            1,
            &["bad.csv", "all 5000 data rows are malformed"],
        );
    }
}

#[test]
fn messages_stay_short_and_say_what_is_wrong() {
    let d = dir("messages");
    setup(&d);
    let digits = "9".repeat(100_000);
    std::fs::write(d.join("inf.csv"), format!("x,y,z,f\n1,2,{digits}e999,4\n")).unwrap();
    let out = expect(
        bin().args(["fit", "inf.csv"]),
        &d,
        1,
        &["inf.csv:2", "not a finite number"],
    );
    assert!(stderr(&out).len() < 500, "{}", stderr(&out).len());
    let out = bin()
        .args(["eval", "-", "-"])
        .current_dir(&d)
        .stdin(std::fs::File::open(d.join("rnd.csv")).unwrap())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("standard input is named twice"),
        "{}",
        stderr(&out)
    );
    std::fs::write(d.join("blank.csv"), ",,,\n1,2,3,4\n").unwrap();
    expect(
        bin().args(["fit", "blank.csv"]),
        &d,
        1,
        &["blank.csv:1", "blank"],
    );
    // A rejection that keeps nothing names the option, not a sample count.
    expect(
        bin().args(["fit", "rnd.csv", "--reject-sigma", "0.0001"]),
        &d,
        2,
        &[
            "--reject-sigma",
            "keeps 0 of the 400 samples",
            "larger value",
        ],
    );
    // A minimum segment longer than every still segment names --min-still.
    expect(
        bin().args([
            "simulate",
            "--strategy",
            "symmetric",
            "--raw",
            "--step",
            "90",
            "-o",
            "raw.csv",
        ]),
        &d,
        0,
        &[],
    );
    let out = expect(
        bin().args([
            "fit",
            "raw.csv",
            "--detect-stationary",
            "--min-still",
            "100000000",
        ]),
        &d,
        1,
        &["shorter than", "smaller --min-still"],
    );
    assert!(!stderr(&out).contains("larger stillness threshold"));
    let long = "n".repeat(255);
    expect(
        bin().args(["apply", "cal.json", "rnd.csv", "-o", &long]),
        &d,
        0,
        &[],
    );
    assert!(d.join(&long).is_file());
}

/// Names a hostile file puts into messages (a layout's column names, a
/// header of 100 000 fields) are echoed short and inert: no megabyte, no
/// NUL or terminal escape; and a huge number is echoed in scientific
/// notation, not in 309 digits.
#[test]
fn echoed_names_and_numbers_stay_short_and_inert() {
    let d = dir("echoed");
    setup(&d);
    let long = edited(&d, "long.json", |v| {
        v["layout"]["columns"][0] = "a".repeat(2 << 20).into()
    });
    let out = expect(
        bin().args(["eval", &long, "rnd.csv"]),
        &d,
        1,
        &["rnd.csv:1", "no such column", "aaaa..."],
    );
    assert!(stderr(&out).len() < 400, "{}", stderr(&out).len());
    let escape = edited(&d, "escape.json", |v| {
        v["layout"]["columns"][0] = "x\u{0}\u{1b}[31m".into()
    });
    let out = expect(
        bin().args(["apply", &escape, "rnd.csv", "-o", "o.csv"]),
        &d,
        1,
        &["no such column", "\\u{0}\\u{1b}[31m"],
    );
    assert!(
        !out.stderr.iter().any(|&b| b == 0 || b == 0x1b),
        "{}",
        stderr(&out)
    );
    let wide: Vec<String> = (1..=100_000).map(|i| i.to_string()).collect();
    std::fs::write(d.join("wide.csv"), wide.join(",") + "\n1,2,3\n").unwrap();
    let out = expect(
        bin().args(["fit", "wide.csv"]),
        &d,
        1,
        &["wide.csv:1", "the columns are: 1, 2, 3", "(99980 more)"],
    );
    assert!(stderr(&out).len() < 400, "{}", stderr(&out).len());
    let site = edited(&d, "site.json", |v| {
        v["layout"]
            .as_object_mut()
            .unwrap()
            .remove("reference_column");
        v["layout"]["wmm"] = "1,".repeat(100_000).into();
    });
    let out = expect(
        bin().args(["eval", &site, "rnd.csv"]),
        &d,
        1,
        &["site.json", "layout.wmm"],
    );
    assert!(stderr(&out).len() < 400, "{}", stderr(&out).len());
    let out = expect(
        bin().args(["eval", "cal.json", "rnd.csv", "--field", "1e308"]),
        &d,
        1,
        &["constant 1e308 from --field", "rnd.csv:2", "far outside"],
    );
    assert!(stderr(&out).len() < 700, "{}", stderr(&out));
}

/// Errors whose square overflows (a reference of 1e308, one reading of
/// 1e300) have no RMS and no plot axis: eval and report refuse them naming
/// the line, where report used to write "inf nT" or hang in the plot.
#[test]
fn scalar_errors_that_overflow_are_refused_with_their_line() {
    let d = dir("overflow");
    setup(&d);
    let text = std::fs::read_to_string(d.join("rnd.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let row: Vec<&str> = lines[50].split(',').collect();
    lines[50] = format!("{},1e300,{},{},{}", row[0], row[2], row[3], row[4]);
    std::fs::write(d.join("huge.csv"), lines.join("\n") + "\n").unwrap();
    for cmd in [
        vec!["eval", "cal.json", "huge.csv"],
        vec!["report", "cal.json", "huge.csv", "--out", "rep"],
    ] {
        expect(bin().args(&cmd), &d, 1, &["huge.csv:51", "far outside"]);
    }
    let huge = edited(&d, "huge.json", |v| {
        v["layout"]
            .as_object_mut()
            .unwrap()
            .remove("reference_column");
        v["layout"]["field"] = 1e308.into();
    });
    // The child is killed if it hangs, so that the test fails, not waits.
    let mut child = bin()
        .args(["report", &huge, "rnd.csv", "--out", "rep"])
        .current_dir(&d)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > std::time::Duration::from_secs(120) {
            child.kill().unwrap();
            panic!("report of a 1e308 reference did not finish");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("far outside"), "{err}");
    assert!(!d.join("rep").exists());
}

/// `--se hac|jackknife` that cannot be computed on a few samples says so
/// (on stdout beside the figures and as a warning), instead of printing
/// the iid standard errors as if they were the method asked for.
#[test]
fn standard_errors_asked_for_but_not_computable_are_not_passed_off() {
    let d = dir("se_small");
    expect(
        bin().args([
            "simulate",
            "--strategy",
            "random",
            "-n",
            "15",
            "-o",
            "s.csv",
        ]),
        &d,
        0,
        &[],
    );
    let fit = |se: &str| {
        let out = expect(
            bin().args(["fit", "s.csv", "--se", se, "--folds", "0", "--force"]),
            &d,
            0,
            &[],
        );
        let text = String::from_utf8(out.stdout.clone()).unwrap();
        let kx0 = text
            .lines()
            .find(|l| l.trim_start().starts_with("kx0"))
            .unwrap()
            .to_string();
        (text, kx0, stderr(&out))
    };
    let (_, iid, _) = fit("iid");
    let (text, jack, err) = fit("jackknife");
    // The figures are the iid ones, and both outputs say so.
    assert_eq!(iid, jack);
    assert!(
        text.contains("--se jackknife could not be computed on these 15 samples"),
        "{text}"
    );
    assert!(
        err.contains("warning: --se jackknife could not be computed"),
        "{err}"
    );
}
