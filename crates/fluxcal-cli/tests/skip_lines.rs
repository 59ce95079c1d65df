//! `--skip-lines N` end to end, on the built binary: the real QMC5883L log
//! (two preamble lines) fits as its `tail -n +3` copy does; messages keep
//! the file's line numbers on the fast path, after its hand-over to the csv
//! crate and on the csv-crate path throughout; too few lines, standard
//! input, and `apply` (which does not copy the preamble).

use crate::common;
use common::with_stdin;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const QMC: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/data/qmc5883l_uncuyo/filtered_raw_data.csv"
);
const QMC_ARGS: [&str; 7] = [
    "--cols", "mx,my,mz", "--field", "1", "--units", "counts", "--json",
];

fn dir(name: &str) -> PathBuf {
    common::fresh_dir(Path::new("skip_lines").join(name))
}

fn fluxcal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fluxcal"))
        .args(args)
        .output()
        .unwrap()
}

/// `fluxcal fit PATH --skip-lines SKIP --model offset --skip-bad -o CAL`: a
/// calibration to apply, from a file with bad rows.
fn fit_offset(path: &str, skip: &str, cal: &Path) -> Output {
    let c = cal.to_str().unwrap();
    fluxcal(&[
        "fit",
        path,
        "--skip-lines",
        skip,
        "--model",
        "offset",
        "--skip-bad",
        "-o",
        c,
    ])
}

/// `fluxcal apply CAL PATH --skip-lines SKIP [EXTRA] -o OUT`.
fn apply_skipping(cal: &Path, path: &str, skip: &str, extra: &[&str], out: &Path) -> Output {
    let mut args = vec!["apply", cal.to_str().unwrap(), path, "--skip-lines", skip];
    args.extend(extra);
    args.extend(["-o", out.to_str().unwrap()]);
    fluxcal(&args)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The QMC file without its first two lines, as `tail -n +3` writes it.
fn tailed(d: &Path) -> PathBuf {
    let text = std::fs::read(QMC).unwrap();
    let mut rest = &text[..];
    for _ in 0..2 {
        let nl = rest.iter().position(|&c| c == b'\n').unwrap();
        rest = &rest[nl + 1..];
    }
    assert!(rest.starts_with(b"mx,my,mz"), "the data's header moved");
    let path = d.join("qmc.csv");
    std::fs::write(&path, rest).unwrap();
    path
}

/// A fit's JSON report without the paths (which name the input and output).
fn fit_json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", stderr(out));
    let mut v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let obj = v.as_object_mut().unwrap();
    obj.remove("output");
    obj.remove("input");
    v
}

#[test]
fn the_qmc_log_fits_directly_as_its_tailed_copy() {
    let d = dir("qmc");
    let copy = tailed(&d);
    let (a, b) = (d.join("a.json"), d.join("b.json"));
    let run = |input: &str, skip: &str, cal: &Path| {
        let mut args = vec![
            "fit",
            input,
            "--model",
            "linear",
            "-o",
            cal.to_str().unwrap(),
        ];
        args.extend(QMC_ARGS);
        if !skip.is_empty() {
            args.extend(["--skip-lines", skip]);
        }
        fluxcal(&args)
    };
    let direct = fit_json(&run(QMC, "2", &a));
    let via_tail = fit_json(&run(copy.to_str().unwrap(), "", &b));
    assert_eq!(direct, via_tail);
    assert_eq!(direct["n"], 22745);
    // The calibration files differ only in the input's name and the
    // preamble their layout records.
    let cal = |p: &Path| {
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
        v["fit"].as_object_mut().unwrap().remove("input");
        v["layout"].as_object_mut().unwrap().remove("skip_lines");
        v
    };
    assert_eq!(cal(&a), cal(&b));

    // Without the option the preamble's second line is taken for the header.
    let out = run(QMC, "", &a);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("filtered_raw_data.csv:1: column 'mx': no such column"),
        "{}",
        stderr(&out)
    );

    // Standard input: the same fit.
    let mut args = vec!["fit", "-", "--model", "linear", "--skip-lines", "2"];
    args.extend(QMC_ARGS);
    let piped = with_stdin(
        Command::new(env!("CARGO_BIN_EXE_fluxcal")).args(&args),
        &std::fs::read(QMC).unwrap(),
    );
    assert_eq!(fit_json(&piped), direct);
}

/// A log of a preamble (4 lines: commas, an unclosed quote, CRLF, a lone
/// CR) and `n` rows of unit vectors along a spiral over the sphere, with a
/// bad field at row 100 and a short row at row 46 000; `variant` makes the
/// csv crate read it from the start (a quoted header) or from the second
/// 1 MiB block on (a quoted field at row 45 000), or leaves it to the fast
/// path.
fn log(n: usize, variant: &str) -> Vec<u8> {
    let mut t = b"logger,v2\n\"serial, 7\r\nrate,20 Hz\rstart 12:00\n".to_vec();
    t.extend_from_slice(if variant == "quoted_header" {
        b"t,x,y,z,\"f\"\n"
    } else {
        b"t,x,y,z,f\n"
    });
    for i in 0..n {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let (r, a) = ((1.0 - z * z).sqrt(), i as f64 * 2.4);
        let (x, y) = (r * a.cos() + 0.3, r * a.sin() - 0.2);
        let row = match i {
            45_000 if variant == "quoted_field" => format!("\"{i}\",{x:.4},{y:.4},{z:.4},1"),
            100 => format!("{i},{x:.4},oops,{z:.4},1"),
            46_000 => format!("{i},{x:.4},{y:.4}"),
            _ => format!("{i},{x:.4},{y:.4},{z:.4},1"),
        };
        t.extend_from_slice(row.as_bytes());
        t.extend_from_slice(b"\r\n");
    }
    t
}

#[test]
fn messages_keep_the_file_line_numbers_on_every_path() {
    let d = dir("lines");
    for variant in ["fast", "quoted_field", "quoted_header"] {
        let path = d.join(format!("{variant}.csv"));
        let text = log(50_000, variant);
        if variant == "quoted_field" {
            let at = text.windows(7).position(|w| w == b"\"45000\"").unwrap();
            assert!(at > 1 << 20, "the quote must be after the first block");
        }
        std::fs::write(&path, text).unwrap();
        let p = path.to_str().unwrap();
        // Header on line 5 (the preamble's lone CR ends line 3), row i on
        // line i + 6.
        let out = fluxcal(&["fit", p, "--skip-lines", "4", "--model", "offset"]);
        assert!(!out.status.success());
        let err = stderr(&out);
        assert!(
            err.contains(&format!("{p}:106: column 'y': 'oops' is not a number")),
            "{variant}: {err}"
        );
        let out = fluxcal(&[
            "fit",
            p,
            "--skip-lines",
            "4",
            "--model",
            "offset",
            "--skip-bad",
        ]);
        let err = stderr(&out);
        assert!(out.status.success(), "{variant}: {err}");
        assert!(
            err.contains("skipped 2 malformed rows (lines 106, 46006); first: line 106"),
            "{variant}: {err}"
        );
        // A missing column names the header's line.
        let out = fluxcal(&["fit", p, "--skip-lines", "4", "--cols", "a,b,c"]);
        assert!(
            stderr(&out).contains(&format!("{p}:5: column 'a': no such column")),
            "{variant}: {}",
            stderr(&out)
        );
        // --average-by reads through its own loop: the same numbers.
        let out = fluxcal(&["fit", p, "--skip-lines", "4", "--average-by", "t"]);
        let err = stderr(&out);
        assert!(
            err.contains(&format!("{p}:106: column 'y': 'oops' is not a number")),
            "{variant}: {err}"
        );
        let out = fluxcal(&["fit", p, "--skip-lines", "4", "--average-by", "label"]);
        let err = stderr(&out);
        assert!(
            err.contains(&format!("{p}:5: column 'label': no such column")),
            "{variant}: {err}"
        );
        // One line fewer: the last preamble line is the header.
        let out = fluxcal(&["fit", p, "--skip-lines", "3"]);
        assert!(
            stderr(&out).contains(&format!("{p}:4: column 'x': no such column")),
            "{variant}: {}",
            stderr(&out)
        );

        // apply: the same numbers.
        let cal = d.join("cal.json");
        let out = fit_offset(p, "4", &cal);
        assert!(out.status.success(), "{}", stderr(&out));
        let o = d.join(format!("{variant}.out.csv"));
        let out = apply_skipping(&cal, p, "4", &[], &o);
        assert!(
            stderr(&out).contains(&format!("{p}:106: column 'y': 'oops' is not a number")),
            "{variant}: {}",
            stderr(&out)
        );
        assert!(!o.exists());
        let out = apply_skipping(&cal, p, "4", &["--skip-bad"], &o);
        assert!(
            stderr(&out).contains("skipped 2 malformed rows (lines 106, 46006)"),
            "{variant}: {}",
            stderr(&out)
        );
    }
}

#[test]
fn too_few_lines_is_an_error_naming_the_count() {
    let d = dir("few");
    let path = d.join("short.csv");
    std::fs::write(&path, "a,b\r\nc\rd").unwrap();
    let p = path.to_str().unwrap();
    let out = fluxcal(&["fit", p, "--skip-lines", "5"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(&format!(
            "{p}: the file has only 3 lines; --skip-lines 5 leaves no header"
        )),
        "{}",
        stderr(&out)
    );
    // eval and apply read the calibration first: a real one.
    let (cal, o) = (d.join("cal.json"), d.join("out.csv"));
    let good = d.join("good.csv");
    std::fs::write(&good, log(50_000, "fast")).unwrap();
    let out = fit_offset(good.to_str().unwrap(), "4", &cal);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = apply_skipping(&cal, p, "3", &[], &o);
    assert!(
        stderr(&out).contains(&format!(
            "{p}: the file has only 3 lines; --skip-lines 3 leaves no header"
        )),
        "{}",
        stderr(&out)
    );
    assert!(!o.exists());
    let piped = with_stdin(
        Command::new(env!("CARGO_BIN_EXE_fluxcal")).args([
            "eval",
            cal.to_str().unwrap(),
            "-",
            "--skip-lines",
            "3",
        ]),
        b"a,b\r\nc\rd",
    );
    assert!(
        stderr(&piped)
            .contains("<stdin>: the file has only 3 lines; --skip-lines 3 leaves no header"),
        "{}",
        stderr(&piped)
    );
}

#[test]
fn apply_writes_a_clean_csv_without_the_preamble() {
    let d = dir("apply");
    let copy = tailed(&d);
    let cal = d.join("cal.json");
    let mut args = vec![
        "fit",
        QMC,
        "--skip-lines",
        "2",
        "--model",
        "linear",
        "-o",
        cal.to_str().unwrap(),
    ];
    args.extend(&QMC_ARGS[..6]);
    let out = fluxcal(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let (a, b) = (d.join("direct.csv"), d.join("tailed.csv"));
    let apply = |input: &str, out: &Path, skip: bool| {
        let mut args = vec![
            "apply",
            cal.to_str().unwrap(),
            input,
            "--cols",
            "mx,my,mz",
            "-o",
            out.to_str().unwrap(),
        ];
        // The file records --skip-lines 2: the tailed copy says 0.
        args.extend(["--skip-lines", if skip { "2" } else { "0" }]);
        let o = fluxcal(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::read(out).unwrap()
    };
    let direct = apply(QMC, &a, true);
    assert!(
        direct.starts_with(b"mx,my,mz,b\n"),
        "{:?}",
        String::from_utf8_lossy(&direct[..40])
    );
    assert!(direct == apply(copy.to_str().unwrap(), &b, false));
    // From standard input to standard output: the same bytes.
    let piped = with_stdin(
        Command::new(env!("CARGO_BIN_EXE_fluxcal")).args([
            "apply",
            cal.to_str().unwrap(),
            "-",
            "--cols",
            "mx,my,mz",
            "--skip-lines",
            "2",
            "-o",
            "-",
        ]),
        &std::fs::read(QMC).unwrap(),
    );
    assert!(piped.status.success(), "{}", stderr(&piped));
    assert!(piped.stdout == direct);
    // --help says the preamble is not copied.
    let help = String::from_utf8(fluxcal(&["apply", "--help"]).stdout).unwrap();
    assert!(
        help.contains("--skip-lines <N>") && help.contains("not copied"),
        "{help}"
    );
}
