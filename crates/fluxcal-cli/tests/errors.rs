//! End-to-end tests of every input failure: the built binary exits with 1
//! (failure while running) or 2 (usage error) and says which file, which line
//! (and column) and what is wrong; `--skip-bad` skips and counts; a failed
//! run never touches an existing output; `-` is standard input and output;
//! numerically hostile inputs give a correct result or a clear error.

use crate::common;
use common::{bin, csv_text, fresh_dir, json, rotation, with_stdin};
use fluxcal::model::Params;
use fluxcal::sim::simulate::{random_fields, rng, table1_as_printed, Samples};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// A fresh, empty folder for one test.
fn dir(name: &str) -> PathBuf {
    fresh_dir(Path::new("errors").join(name))
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Runs `cmd` in `cwd`, expects exit code `code` and every word of `words` in
/// standard error; returns standard error.
fn fails(cmd: &mut Command, cwd: &Path, code: i32, words: &[&str]) -> String {
    let out = cmd.current_dir(cwd).output().unwrap();
    let err = stderr(&out);
    assert_eq!(
        out.status.code(),
        Some(code),
        "{cmd:?}: expected exit code {code}; stderr:\n{err}"
    );
    for w in words {
        assert!(err.contains(w), "{cmd:?}: missing '{w}' in stderr:\n{err}");
    }
    assert!(!err.contains("panicked"), "{cmd:?} panicked:\n{err}");
    err
}

fn succeeds(cmd: &mut Command, cwd: &Path) -> Output {
    let out = cmd.current_dir(cwd).output().unwrap();
    assert!(out.status.success(), "{cmd:?} failed: {}", stderr(&out));
    out
}

/// Paper Table I's scale factors, angles and offsets, without its nonlinear
/// terms: a linear sensor.
fn sensor() -> Params {
    let table1 = table1_as_printed();
    Params {
        k: table1.k.map(|k| vec![k[0]]),
        ..table1
    }
}

/// `n` samples of [`sensor`] at 1 nT noise.
fn samples(n: usize, seed: u64) -> Samples {
    rotation(&sensor(), n, 1.0, seed)
}

/// A good input file of `n` samples in `d`.
fn good(d: &Path, name: &str, n: usize) -> PathBuf {
    let p = d.join(name);
    std::fs::write(&p, csv_text(&samples(n, 1), "\n")).unwrap();
    p
}

/// A linear calibration fitted in `d` to a good file; returns its path.
fn calibration(d: &Path) -> PathBuf {
    good(d, "train.csv", 300);
    succeeds(
        bin().args(["fit", "train.csv", "--model", "linear", "-o", "cal.json"]),
        d,
    );
    d.join("cal.json")
}

/// The files in `d` whose name marks a temporary output.
fn temp_files(d: &Path) -> Vec<String> {
    std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

#[test]
fn missing_file() {
    let d = dir("missing");
    fails(
        bin().args(["fit", "nothere.csv"]),
        &d,
        1,
        &["nothere.csv", "No such file"],
    );
    calibration(&d);
    fails(
        bin().args(["eval", "cal.json", "nothere.csv"]),
        &d,
        1,
        &["nothere.csv", "No such file"],
    );
    fails(
        bin().args(["apply", "nocal.json", "train.csv", "-o", "out.csv"]),
        &d,
        1,
        &["nocal.json", "No such file"],
    );
    fails(bin().args(["fit", "."]), &d, 1, &["directory"]);
}

#[test]
fn empty_file_and_header_only() {
    let d = dir("empty");
    std::fs::write(d.join("empty.csv"), "").unwrap();
    fails(
        bin().args(["fit", "empty.csv"]),
        &d,
        1,
        &["empty.csv:1", "the file is empty", "header row"],
    );
    std::fs::write(d.join("header.csv"), "x,y,z,f\n").unwrap();
    let err = fails(
        bin().args(["fit", "header.csv"]),
        &d,
        1,
        &["header.csv", "a header but no data rows"],
    );
    assert!(!err.contains("header.csv:0"), "no line 0: {err}");
    calibration(&d);
    fails(
        bin().args(["apply", "cal.json", "empty.csv", "-o", "out.csv"]),
        &d,
        1,
        &["empty.csv", "the file is empty"],
    );
    assert!(!d.join("out.csv").exists());
}

#[test]
fn missing_column_names_it_and_the_columns_there_are() {
    let d = dir("column");
    std::fs::write(d.join("in.csv"), "t,x,y,F\n0,1,2,3\n").unwrap();
    fails(
        bin().args(["fit", "in.csv"]),
        &d,
        1,
        &[
            "in.csv:1",
            "column 'z'",
            "no such column",
            "the columns are: t, x, y, F",
        ],
    );
    std::fs::write(d.join("xyz.csv"), "x,y,z\n1,2,3\n").unwrap();
    fails(
        bin().args(["fit", "xyz.csv"]),
        &d,
        1,
        &["xyz.csv:1", "column 'f'", "the columns are: x, y, z"],
    );
    fails(
        bin().args(["fit", "xyz.csv", "--cols", "a,b,c"]),
        &d,
        1,
        &["column 'a'", "x, y, z"],
    );
    // A header in one field: another delimiter, named in the message.
    for (name, text, what) in [
        ("semi.csv", "x;y;z;f\n1;2;3;4\n", "separated by semicolons"),
        ("tab.csv", "x\ty\tz\tf\n1\t2\t3\t4\n", "separated by tabs"),
    ] {
        std::fs::write(d.join(name), text).unwrap();
        fails(
            bin().args(["fit", name]),
            &d,
            1,
            &[&format!("{name}:1"), what, "comma-separated"],
        );
    }
}

/// A file of good rows with one bad row at line `line` (1 = header).
fn with_bad_row(d: &Path, name: &str, line: usize, row: &str) -> PathBuf {
    let text = csv_text(&samples(60, 2), "\n");
    let mut lines: Vec<&str> = text.lines().collect();
    lines[line - 1] = row;
    let p = d.join(name);
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    p
}

#[test]
fn malformed_number_names_line_and_column() {
    let d = dir("malformed");
    with_bad_row(&d, "in.csv", 17, "1000,abc,3000,49000");
    fails(
        bin().args(["fit", "in.csv"]),
        &d,
        1,
        &["in.csv:17", "column 'y'", "'abc' is not a number"],
    );
    with_bad_row(&d, "empty_field.csv", 5, "1000,2000,,49000");
    fails(
        bin().args(["fit", "empty_field.csv"]),
        &d,
        1,
        &["empty_field.csv:5", "column 'z'", "empty"],
    );
    with_bad_row(&d, "ref.csv", 9, "1000,2000,3000,-5");
    fails(
        bin().args(["fit", "ref.csv"]),
        &d,
        1,
        &["ref.csv:9", "column 'f'", "not positive"],
    );
    calibration(&d);
    fails(
        bin().args(["eval", "cal.json", "in.csv"]),
        &d,
        1,
        &["in.csv:17", "column 'y'", "'abc' is not a number"],
    );
}

#[test]
fn nan_and_infinity_are_refused() {
    let d = dir("nan");
    for (i, word) in ["NaN", "inf", "-infinity", "1e999"].iter().enumerate() {
        let name = format!("in{i}.csv");
        with_bad_row(&d, &name, 12, &format!("{word},2000,3000,49000"));
        fails(
            bin().args(["fit", &name]),
            &d,
            1,
            &[&format!("{name}:12"), "column 'x'", "not a finite number"],
        );
    }
}

#[test]
fn wrong_number_of_fields() {
    let d = dir("fields");
    with_bad_row(&d, "short.csv", 8, "1000,2000,3000");
    fails(
        bin().args(["fit", "short.csv"]),
        &d,
        1,
        &["short.csv:8", "3 fields but the header has 4"],
    );
    with_bad_row(&d, "long.csv", 30, "1000,2000,3000,49000,7");
    fails(
        bin().args(["fit", "long.csv"]),
        &d,
        1,
        &["long.csv:30", "5 fields but the header has 4"],
    );
}

#[test]
fn non_utf8_bytes() {
    let d = dir("utf8");
    let mut text = csv_text(&samples(40, 3), "\n").into_bytes();
    // Replace a digit of line 4 (after the header and two rows) by 0xff.
    let starts: Vec<usize> = std::iter::once(0)
        .chain(
            text.iter()
                .enumerate()
                .filter(|(_, b)| **b == b'\n')
                .map(|(i, _)| i + 1),
        )
        .collect();
    let second_field = starts[3] + text[starts[3]..].iter().position(|b| *b == b',').unwrap() + 2;
    text[second_field] = 0xff;
    std::fs::write(d.join("row.csv"), &text).unwrap();
    fails(
        bin().args(["fit", "row.csv"]),
        &d,
        1,
        &["row.csv:4", "column 'y'", "not valid UTF-8"],
    );
    std::fs::write(d.join("header.csv"), b"x,\xffy,z,f\n1,2,3,4\n").unwrap();
    fails(
        bin().args(["fit", "header.csv"]),
        &d,
        1,
        &["header.csv:1", "UTF-8"],
    );
}

#[test]
fn fewer_samples_than_parameters_says_both_numbers() {
    let d = dir("few");
    good(&d, "few.csv", 12);
    fails(
        bin().args(["fit", "few.csv", "--model", "poly3"]),
        &d,
        1,
        &["few.csv", "12 samples", "18 parameters", "poly3"],
    );
    good(&d, "five.csv", 5);
    fails(
        bin().args(["fit", "five.csv", "--model", "linear"]),
        &d,
        1,
        &["five.csv", "5 samples", "9 parameters"],
    );
}

#[test]
fn bad_calibration_files() {
    let d = dir("calfile");
    let cal = calibration(&d);
    let text = std::fs::read_to_string(&cal).unwrap();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "truncated.json",
            text[..text.len() / 2].to_string(),
            vec!["truncated", "line"],
        ),
        (
            "format.json",
            text.replace("fluxcal-calibration", "magcal-v2"),
            vec!["format is 'magcal-v2'", "fluxcal-calibration"],
        ),
        (
            "version.json",
            text.replacen("\"version\": 1", "\"version\": 7", 1),
            vec!["version 7 is not supported", "reads versions 1 and 2"],
        ),
        (
            "unknown.json",
            text.replacen("\"units\"", "\"colour\": \"red\", \"units\"", 1),
            // The file's field names as they are, not rewritten as flags.
            vec![
                "unknown field `colour`",
                "`model`, `units`, `params`",
                "line",
            ],
        ),
        ("empty.json", String::new(), vec!["empty"]),
        (
            "csv.json",
            "x,y,z,f\n1,2,3,4\n".into(),
            vec!["line 1 column 1"],
        ),
    ];
    good(&d, "in.csv", 50);
    for (name, contents, words) in cases {
        assert!(!words.is_empty());
        std::fs::write(d.join(name), contents).unwrap();
        let mut all = vec![name, "not a valid fluxcal calibration file"];
        all.extend(words);
        fails(bin().args(["eval", name, "in.csv"]), &d, 1, &all);
        fails(
            bin().args(["apply", name, "in.csv", "-o", "out.csv"]),
            &d,
            1,
            &all,
        );
        assert!(!d.join("out.csv").exists());
    }
    std::fs::write(d.join("binary.json"), b"{\"format\": \"\xff\xfe\"}").unwrap();
    fails(
        bin().args(["eval", "binary.json", "in.csv"]),
        &d,
        1,
        &["binary.json", "not UTF-8"],
    );
}

/// Writes a file of 60 good rows with bad rows at the given lines.
fn many_bad_rows(d: &Path, name: &str, bad_lines: &[usize]) -> PathBuf {
    let text = csv_text(&samples(60, 4), "\n");
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    for (j, &l) in bad_lines.iter().enumerate() {
        lines[l - 1] = match j % 3 {
            0 => "1,oops,3,49000".into(),
            1 => "1,2,3".into(),
            _ => "NaN,2,3,49000".into(),
        };
    }
    let p = d.join(name);
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    p
}

#[test]
fn skip_bad_counts_and_lists_the_first_ten_lines() {
    let d = dir("skip");
    let bad = [3, 5, 8, 13, 21, 22, 23, 30, 34, 40, 45, 55];
    many_bad_rows(&d, "in.csv", &bad);
    let first_ten = "lines 3, 5, 8, 13, 21, 22, 23, 30, 34, 40, ...";
    // Without --skip-bad the first bad row stops the run.
    fails(
        bin().args(["fit", "in.csv"]),
        &d,
        1,
        &["in.csv:3", "'oops' is not a number"],
    );
    let out = succeeds(
        bin().args(["fit", "in.csv", "--skip-bad", "--json", "-o", "cal.json"]),
        &d,
    );
    let err = stderr(&out);
    assert!(err.contains("skipped 12 malformed rows"), "{err}");
    assert!(err.contains(first_ten), "{err}");
    assert!(!err.contains("45"), "only the first ten lines: {err}");
    let v = json(&out);
    assert_eq!(v["n"], 60 - bad.len());
    assert_eq!(v["skipped_rows"], bad.len());

    let out = succeeds(
        bin().args(["apply", "cal.json", "in.csv", "--skip-bad", "-o", "out.csv"]),
        &d,
    );
    let err = stderr(&out);
    assert!(err.contains("skipped 12 malformed rows"), "{err}");
    assert!(err.contains(first_ten), "{err}");
    let written = std::fs::read_to_string(d.join("out.csv")).unwrap();
    assert_eq!(written.lines().count(), 1 + 60 - bad.len());
    assert!(written.lines().skip(1).all(|l| l.split(',').count() == 5));

    // Fewer than ten: all listed, no ellipsis.
    many_bad_rows(&d, "few_bad.csv", &[7, 9]);
    let out = succeeds(
        bin().args([
            "apply",
            "cal.json",
            "few_bad.csv",
            "--skip-bad",
            "-o",
            "out2.csv",
        ]),
        &d,
    );
    let err = stderr(&out);
    assert!(
        err.contains("skipped 2 malformed rows (lines 7, 9)"),
        "{err}"
    );
}

#[test]
fn failed_apply_leaves_the_existing_output_untouched() {
    let d = dir("atomic");
    calibration(&d);
    // The bad row is near the end of a file larger than the output buffer,
    // so rows were already written to the temporary file when it fails.
    let data = samples(5000, 5);
    let mut text = csv_text(&data, "\n");
    text.push_str("1,2,x3,49000\n");
    std::fs::write(d.join("in.csv"), &text).unwrap();
    let before = "precious,old,content\n1,2,3\n";
    std::fs::write(d.join("out.csv"), before).unwrap();
    fails(
        bin().args(["apply", "cal.json", "in.csv", "-o", "out.csv"]),
        &d,
        1,
        &["in.csv:5002", "column 'z'", "'x3' is not a number"],
    );
    assert_eq!(std::fs::read_to_string(d.join("out.csv")).unwrap(), before);
    assert!(temp_files(&d).is_empty(), "{:?}", temp_files(&d));

    // Same for fit: a failed fit keeps the old calibration file.
    let cal_before = std::fs::read_to_string(d.join("cal.json")).unwrap();
    good(&d, "few.csv", 10);
    fails(
        bin().args(["fit", "few.csv", "--model", "poly3", "-o", "cal.json"]),
        &d,
        1,
        &["10 samples", "18 parameters"],
    );
    assert_eq!(
        std::fs::read_to_string(d.join("cal.json")).unwrap(),
        cal_before
    );
    assert!(temp_files(&d).is_empty());

    // A successful run replaces it.
    succeeds(
        bin().args(["apply", "cal.json", "train.csv", "-o", "out.csv"]),
        &d,
    );
    assert!(std::fs::read_to_string(d.join("out.csv"))
        .unwrap()
        .starts_with("x,y,z,f,b\n"));
    assert!(temp_files(&d).is_empty());
}

#[test]
fn output_equal_to_an_input_is_refused() {
    let d = dir("same");
    calibration(&d);
    let original = std::fs::read(d.join("train.csv")).unwrap();
    let abs = d.join("train.csv");
    let abs = abs.to_str().unwrap();
    std::fs::create_dir_all(d.join("sub")).unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(d.join("train.csv"), d.join("link.csv")).unwrap();
    let mut spellings = vec!["train.csv", "./train.csv", "sub/../train.csv", abs];
    if cfg!(unix) {
        spellings.push("link.csv");
    }
    for out in &spellings {
        fails(
            bin().args(["apply", "cal.json", "train.csv", "-o", out]),
            &d,
            1,
            &["is also an input", "refusing to overwrite"],
        );
        fails(
            bin().args(["fit", "train.csv", "-o", out]),
            &d,
            1,
            &["is also an input"],
        );
    }
    // The input given through the symlink, the output by its real name.
    #[cfg(unix)]
    fails(
        bin().args(["apply", "cal.json", "link.csv", "-o", "train.csv"]),
        &d,
        1,
        &["is also an input"],
    );
    // Overwriting the calibration file with the calibrated data.
    fails(
        bin().args(["apply", "cal.json", "train.csv", "-o", "./cal.json"]),
        &d,
        1,
        &["is also an input"],
    );
    assert_eq!(std::fs::read(d.join("train.csv")).unwrap(), original);
    assert!(serde_json::from_str::<serde_json::Value>(
        &std::fs::read_to_string(d.join("cal.json")).unwrap()
    )
    .is_ok());
    assert!(temp_files(&d).is_empty());
}

#[test]
fn dash_reads_stdin_and_writes_stdout() {
    let d = dir("stdio");
    let cal = calibration(&d);
    let text = std::fs::read(d.join("train.csv")).unwrap();

    let out = with_stdin(bin().args(["fit", "-", "--json"]).current_dir(&d), &text);
    assert!(out.status.success(), "{}", stderr(&out));
    let from_stdin = json(&out);
    let from_file = json(&succeeds(bin().args(["fit", "train.csv", "--json"]), &d));
    assert_eq!(from_stdin["rms_after"], from_file["rms_after"]);
    assert_eq!(from_stdin["n"], 300);

    let out = with_stdin(
        bin()
            .args(["eval", "cal.json", "-", "--json"])
            .current_dir(&d),
        &text,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(json(&out)["n"], 300);

    let out = with_stdin(
        bin()
            .args(["apply", "cal.json", "-", "-o", "-"])
            .current_dir(&d),
        &text,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    succeeds(
        bin().args(["apply", "cal.json", "train.csv", "-o", "file_out.csv"]),
        &d,
    );
    assert_eq!(out.stdout, std::fs::read(d.join("file_out.csv")).unwrap());

    // Errors on standard input are named as such.
    let out = with_stdin(
        bin().args(["fit", "-"]).current_dir(&d),
        b"x,y,z,f\n1,2,zz,4\n",
    );
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("<stdin>:2: column 'z'"), "{err}");

    // The written calibration is read back from standard input too.
    let out = with_stdin(
        bin()
            .args(["eval", "-", "train.csv", "--json"])
            .current_dir(&d),
        &std::fs::read(&cal).unwrap(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn usage_errors_exit_with_2_and_help_documents_exit_codes() {
    let d = dir("usage");
    for args in [
        vec![],
        vec!["frobnicate"],
        vec!["fit"],
        vec!["fit", "in.csv", "--no-such-option"],
        vec!["fit", "in.csv", "--model", "poly9"],
        vec!["fit", "in.csv", "--cols", "x,y"],
        vec!["fit", "in.csv", "--field", "abc"],
        vec!["apply", "cal.json", "in.csv"],
        vec!["eval", "cal.json"],
    ] {
        let out = bin().args(&args).current_dir(&d).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        let err = stderr(&out);
        assert!(
            err.contains("Usage:") || err.contains("try '--help'"),
            "{args:?}: {err}"
        );
    }
    let out = succeeds(bin().arg("--help"), &d);
    let help = String::from_utf8_lossy(&out.stdout);
    for w in [
        "Exit codes",
        "0  success",
        "1  failure while running",
        "2  usage error",
    ] {
        assert!(help.contains(w), "--help lacks '{w}':\n{help}");
    }
}

/// Fits `text` (written to `name`) with `model`; returns the JSON report or
/// the error output.
fn fit_text(d: &Path, name: &str, text: &[u8], model: &str) -> Result<serde_json::Value, String> {
    std::fs::write(d.join(name), text).unwrap();
    let out = bin()
        .args(["fit", name, "--json", "--model", model])
        .current_dir(d)
        .output()
        .unwrap();
    let err = stderr(&out);
    assert!(!err.contains("panicked"), "{name}: {err}");
    match out.status.code() {
        Some(0) => Ok(json(&out)),
        Some(1) => Err(err),
        other => panic!("{name}: exit {other:?}: {err}"),
    }
}

/// Points on a sphere of radius `r` about `centre`, with reference `r`.
fn sphere(n: usize, r: f64, centre: [f64; 3], seed: u64) -> Vec<[f64; 4]> {
    let mut g = rng(seed);
    random_fields(n, 1.0, &mut g)
        .into_iter()
        .map(|u| {
            [
                centre[0] + r * u[0],
                centre[1] + r * u[1],
                centre[2] + r * u[2],
                r,
            ]
        })
        .collect()
}

fn rows_csv(rows: &[[f64; 4]]) -> Vec<u8> {
    let mut s = String::from("x,y,z,f\n");
    for r in rows {
        s.push_str(&format!("{:e},{:e},{:e},{:e}\n", r[0], r[1], r[2], r[3]));
    }
    s.into_bytes()
}

#[test]
fn numerically_hostile_readings() {
    let d = dir("hostile");
    // All readings identical.
    let same = vec![[1000.0, 2000.0, 3000.0, 49_000.0]; 100];
    for model in ["linear", "poly3"] {
        let err = fit_text(&d, "same.csv", &rows_csv(&same), model).unwrap_err();
        assert!(err.contains("all readings are identical"), "{err}");
    }
    // Identical but for rounding: still no spread to fit.
    let mut nearly = same.clone();
    for (i, r) in nearly.iter_mut().enumerate() {
        r[0] += (i % 3) as f64 * 1e-9;
    }
    let err = fit_text(&d, "nearly.csv", &rows_csv(&nearly), "linear").unwrap_err();
    assert!(err.contains("identical"), "{err}");

    // Exactly as many samples as parameters: the 9 parameters are determined.
    let nine = sphere(9, 49_000.0, [100.0, -200.0, 300.0], 1);
    let v = fit_text(&d, "nine.csv", &rows_csv(&nine), "linear").unwrap();
    assert_eq!(v["n"], 9);
    assert!(v["rms_after"].as_f64().unwrap() < 1e-6, "{v}");
    assert!((v["params"]["offset"][2].as_f64().unwrap() - 300.0).abs() < 1e-6);

    // Huge and tiny magnitudes: beyond the supported range, a clear error.
    for (name, r) in [
        ("huge.csv", 1e300),
        ("tiny.csv", 1e-300),
        ("big.csv", 1e150),
    ] {
        let rows = sphere(200, r, [0.0; 3], 2);
        for model in ["linear", "poly3"] {
            let err = fit_text(&d, name, &rows_csv(&rows), model).unwrap_err();
            assert!(
                err.contains("fluxcal fits magnitudes between 1e-50 and 1e50"),
                "{name}: {err}"
            );
        }
    }
    // A huge reference with ordinary readings.
    let mut rows = sphere(200, 49_000.0, [0.0; 3], 3);
    rows.iter_mut().for_each(|r| r[3] = 1e300);
    let err = fit_text(&d, "hugef.csv", &rows_csv(&rows), "linear").unwrap_err();
    assert!(err.contains("1e300"), "{err}");

    // Large and small but in range: the right answer, in those units.
    for r in [1e40, 1e-40] {
        let centre = [0.3 * r, -0.2 * r, 0.1 * r];
        let rows = sphere(300, r, centre, 4);
        for model in ["linear", "poly3"] {
            let v = fit_text(&d, "scaled.csv", &rows_csv(&rows), model)
                .unwrap_or_else(|e| panic!("radius {r}, {model}: {e}"));
            for i in 0..3 {
                let e = v["params"]["offset"][i].as_f64().unwrap();
                assert!((e - centre[i]).abs() < 1e-6 * r, "radius {r} {model}: {v}");
            }
            assert!(v["rms_after"].as_f64().unwrap() < 1e-6 * r, "{v}");
        }
    }

    // One column only: says which column is missing.
    let err = fit_text(&d, "one.csv", b"x\n1\n2\n3\n", "linear").unwrap_err();
    assert!(
        err.contains("column 'y'") && err.contains("the columns are: x"),
        "{err}"
    );

    // A needed column named twice would silently pick one of them.
    let err = fit_text(&d, "dup.csv", b"x,y,z,f,y\n1,2,3,4,5\n", "linear").unwrap_err();
    assert!(
        err.contains("dup.csv:1: column 'y'") && err.contains("twice (fields 2 and 5)"),
        "{err}"
    );
    // Duplicates among other columns do no harm.
    let data = samples(100, 6);
    let mut text = String::from("t,x,y,z,f,t\n");
    for (m, f) in data.m.iter().zip(&data.f) {
        text.push_str(&format!("0,{},{},{},{},0\n", m[0], m[1], m[2], f));
    }
    let reference = fit_text(&d, "plain.csv", csv_text(&data, "\n").as_bytes(), "linear").unwrap();
    let v = fit_text(&d, "dup_other.csv", text.as_bytes(), "linear").unwrap();
    assert_eq!(v["params"], reference["params"]);

    // Byte-order mark, CRLF line endings and quoted fields read the same data.
    let bom = [b"\xef\xbb\xbf".as_slice(), csv_text(&data, "\n").as_bytes()].concat();
    let v = fit_text(&d, "bom.csv", &bom, "linear").unwrap();
    assert_eq!(v["params"], reference["params"]);
    let v = fit_text(&d, "crlf.csv", csv_text(&data, "\r\n").as_bytes(), "linear").unwrap();
    assert_eq!(v["params"], reference["params"]);
    let mut quoted = String::from("\"x\",\"y\",\"z\",\"f\"\n");
    for (m, f) in data.m.iter().zip(&data.f) {
        quoted.push_str(&format!(
            "\"{}\",\"{}\",\" {} \",\"{}\"\n",
            m[0], m[1], m[2], f
        ));
    }
    let v = fit_text(&d, "quoted.csv", quoted.as_bytes(), "linear").unwrap();
    assert_eq!(v["params"], reference["params"]);
}

#[test]
fn apply_refuses_to_write_overflowing_values() {
    let d = dir("overflow");
    calibration(&d);
    let mut text = csv_text(&samples(20, 7), "\n");
    text.push_str("1e308,1e308,1e308,49000\n");
    std::fs::write(d.join("in.csv"), &text).unwrap();
    fails(
        bin().args(["apply", "cal.json", "in.csv", "-o", "out.csv"]),
        &d,
        1,
        &["in.csv:22", "overflows"],
    );
    assert!(!d.join("out.csv").exists());
    fails(
        bin().args(["eval", "cal.json", "in.csv"]),
        &d,
        1,
        &["in.csv", "overflows"],
    );
    let out = succeeds(
        bin().args(["apply", "cal.json", "in.csv", "--skip-bad", "-o", "out.csv"]),
        &d,
    );
    assert!(stderr(&out).contains("skipped 1 malformed row (line 22)"));
}

#[test]
fn closed_stdout_ends_quietly() {
    let d = dir("pipe");
    calibration(&d);
    for args in [
        vec!["fit", "train.csv"],
        vec!["eval", "cal.json", "train.csv"],
        vec!["apply", "cal.json", "train.csv", "-o", "-"],
    ] {
        let mut child = bin()
            .args(&args)
            .current_dir(&d)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Close the reading end before the program writes.
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = stderr(&out);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(!out.status.success() || err.is_empty(), "{args:?}: {err}");
    }
}

/// The csv crate reports the line where its parse began, one too low after a
/// CRLF and on blank lines (rust-csv #395); fluxcal's messages must not.
#[test]
fn line_numbers_are_right_with_crlf_and_blank_lines() {
    let d = dir("lines");
    let cases: [(&str, &[u8], &str); 5] = [
        (
            "crlf.csv",
            b"x,y,z,f\r\n1,2,3,4\r\n1,2,3,4\r\n1,zz,3,4\r\n",
            "crlf.csv:4",
        ),
        (
            "blank.csv",
            b"x,y,z,f\n1,2,3,4\n\n\n1,zz,3,4\n",
            "blank.csv:5",
        ),
        (
            "crlf_blank.csv",
            b"x,y,z,f\r\n\r\n1,2,3,4\r\n\r\n1,zz,3,4\r\n",
            "crlf_blank.csv:5",
        ),
        (
            "bom_crlf.csv",
            b"\xef\xbb\xbfx,y,z,f\r\n1,2,3,4\r\n1,zz,3,4\r\n",
            "bom_crlf.csv:3",
        ),
        (
            "quoted_newline.csv",
            b"x,y,z,f\r\n\"1\r\n\",2,3,4\r\n1,zz,3,4\r\n",
            "quoted_newline.csv:4",
        ),
    ];
    for (name, text, at) in cases {
        std::fs::write(d.join(name), text).unwrap();
        fails(
            bin().args(["fit", name]),
            &d,
            1,
            &[&format!("{at}: column 'y'")],
        );
    }
    std::fs::write(d.join("fields.csv"), b"x,y,z,f\r\n1,2,3,4\r\n1,2,3\r\n").unwrap();
    fails(
        bin().args(["fit", "fields.csv"]),
        &d,
        1,
        &["fields.csv:3: this row has 3 fields"],
    );
    // --skip-bad lists the right lines too.
    let mut text = csv_text(&samples(50, 8), "\r\n");
    text.push_str("1,2,bad,4\r\n\r\n1,2\r\n");
    std::fs::write(d.join("skip.csv"), text).unwrap();
    let out = succeeds(bin().args(["fit", "skip.csv", "--skip-bad"]), &d);
    let err = stderr(&out);
    assert!(
        err.contains("skipped 2 malformed rows (lines 52, 54)"),
        "{err}"
    );
}

#[test]
fn simulate_refuses_to_overwrite_its_sensor_file() {
    let d = dir("simulate");
    let cal = calibration(&d);
    let before = std::fs::read(&cal).unwrap();
    for args in [
        vec!["simulate", "--params", "cal.json", "-o", "./cal.json"],
        vec![
            "simulate", "--params", "cal.json", "-o", "sim.csv", "--truth", "cal.json",
        ],
    ] {
        fails(
            bin().args(&args),
            &d,
            1,
            &["is also an input", "refusing to overwrite"],
        );
    }
    assert_eq!(std::fs::read(&cal).unwrap(), before);
    fails(
        bin().args(["simulate", "--params", "nothere.json", "-o", "sim.csv"]),
        &d,
        1,
        &["nothere.json", "No such file"],
    );
    assert!(!d.join("sim.csv").exists());
    // A usage error in the new subcommands is still exit code 2.
    fails(
        bin().args(["simulate", "--seed", "abc"]),
        &d,
        2,
        &["--seed"],
    );
    fails(
        bin().args(["demo", "--no-such-flag"]),
        &d,
        2,
        &["--no-such-flag"],
    );
}

/// An option the library refuses is a usage error (exit 2) that names the
/// flag, worded alike whether the CLI or the library checks it: no "fitting
/// model ... to FILE" in front of it.
#[test]
fn options_refused_by_the_library_read_as_usage_errors() {
    let d = dir("library_options");
    let text = csv_text(&rotation(&Params::identity(), 40, 1.0, 3), "\n");
    std::fs::write(d.join("r.csv"), text).unwrap();
    for (args, flag) in [
        (
            vec!["--folds", "1"],
            "invalid option --folds: cross-validation needs at least 2 folds, got 1",
        ),
        (
            vec!["--reject-sigma=-1"],
            "invalid option --reject-sigma: must be a positive number",
        ),
    ] {
        let err = fails(bin().arg("fit").arg("r.csv").args(&args), &d, 2, &[flag]);
        assert!(err.starts_with(&format!("fluxcal: error: {flag}")), "{err}");
    }
}

/// Classic Mac files end lines with a lone CR; the csv crate ends records
/// there but counts lines by LF only. fluxcal counts every line break.
#[test]
fn line_numbers_count_lone_cr_as_a_line_break() {
    let d = dir("lone_cr");
    std::fs::write(d.join("mac.csv"), b"x,y,z,f\r1,2,3,4\r1,2,3,4\r1,zz,3,4\r").unwrap();
    fails(
        bin().args(["fit", "mac.csv"]),
        &d,
        1,
        &["mac.csv:4: column 'y'"],
    );
    std::fs::write(
        d.join("mixed.csv"),
        b"x,y,z,f\r1,2,3,4\n1,2,3,4\r\n\r\n1,zz,3,4\n",
    )
    .unwrap();
    fails(
        bin().args(["fit", "mixed.csv"]),
        &d,
        1,
        &["mixed.csv:5: column 'y'"],
    );
}
