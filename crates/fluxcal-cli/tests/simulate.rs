//! End-to-end: `fluxcal simulate` writes a CSV that `fluxcal fit` reads,
//! reproducibly, and `--truth` writes a calibration file of the true sensor.

use crate::common;
use common::{bin, fresh_dir};

use std::path::{Path, PathBuf};

fn fluxcal(dir: &Path, args: &[&str]) -> std::process::Output {
    bin()
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run fluxcal")
}

/// A fresh, empty folder for one test.
fn tempdir(name: &str) -> PathBuf {
    fresh_dir(Path::new("simulate").join(name))
}

#[test]
fn simulate_is_reproducible_and_fit_reads_it() {
    let d = tempdir("simulate");
    for (out, seed) in [("a.csv", "5"), ("b.csv", "5"), ("c.csv", "6")] {
        let o = fluxcal(
            &d,
            &[
                "simulate",
                "--strategy",
                "random",
                "-n",
                "300",
                "--seed",
                seed,
                "-o",
                out,
            ],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let a = std::fs::read(d.join("a.csv")).unwrap();
    assert_eq!(a, std::fs::read(d.join("b.csv")).unwrap());
    assert_ne!(a, std::fs::read(d.join("c.csv")).unwrap());
    let text = String::from_utf8(a).unwrap();
    assert!(text.starts_with("t,x,y,z,f\n"));
    assert_eq!(text.lines().count(), 301);

    let o = fluxcal(&d, &["fit", "a.csv", "--model", "poly3", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["n"], 300);
    let (before, after) = (
        v["rms_before"].as_f64().unwrap(),
        v["rms_after"].as_f64().unwrap(),
    );
    assert!(before > 800.0 && after < 100.0, "{v}");
}

#[test]
fn truth_file_calibrates_an_ideal_run_and_params_round_trip() {
    let d = tempdir("truth");
    let o = fluxcal(
        &d,
        &[
            "simulate",
            "--sensor",
            "ideal",
            "-o",
            "sym.csv",
            "--truth",
            "truth.json",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth["format"], "fluxcal-calibration");
    assert_eq!(truth["model"], "poly3");
    assert_eq!(truth["params"]["offset"][0], -1009.3);
    // 36 averaged positions of an ideal sensor: the truth calibrates them to
    // the quantisation level.
    let o = fluxcal(&d, &["eval", "truth.json", "sym.csv", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["n"], 36);
    assert!(v["rms_after"].as_f64().unwrap() < 0.5, "{v}");
    assert!(v["rms_before"].as_f64().unwrap() > 800.0, "{v}");

    // A bare params object is accepted too: simulate it back.
    std::fs::write(d.join("p.json"), truth["params"].to_string()).unwrap();
    let o = fluxcal(
        &d,
        &[
            "simulate", "--sensor", "ideal", "--params", "p.json", "-o", "p.csv",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(d.join("p.csv")).unwrap(),
        std::fs::read(d.join("sym.csv")).unwrap()
    );
}

#[test]
fn raw_symmetric_stream_has_position_labels() {
    let d = tempdir("raw");
    let o = fluxcal(&d, &["simulate", "--raw", "--dwell", "1", "-o", "raw.csv"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(d.join("raw.csv")).unwrap();
    assert!(text.starts_with("t,position,x,y,z,f\n"));
    let labelled = text
        .lines()
        .skip(1)
        .filter(|l| !l.split(',').nth(1).unwrap().is_empty());
    assert_eq!(labelled.count(), 36 * 20);
    // fit reads it too (extra columns are ignored).
    let o = fluxcal(&d, &["fit", "raw.csv", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bad_options_fail_with_a_message() {
    let d = tempdir("bad");
    // Option values the simulator rejects are usage errors.
    let o = fluxcal(&d, &["simulate", "--step", "50"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr)
        .contains("invalid option --step: step 50° must divide 360"));
    let o = fluxcal(&d, &["simulate", "--sensor", "nope"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("mag3300"));
    std::fs::write(d.join("bad.json"), "{\"k\": 3}").unwrap();
    let o = fluxcal(&d, &["simulate", "--params", "bad.json"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.json"));
}

/// A coil run with a thermal test at one orientation (the collinear case of
/// a real AMR recording: the temperature varies only while the coils hold
/// about 44 µT along x): the grid rows sit at one temperature, and every row
/// whose temperature differs holds the one field along x.
#[test]
fn coil_thermal_test_at_one_orientation() {
    let d = tempdir("coil_thermal_one_orientation");
    let o = fluxcal(
        &d,
        &[
            "simulate",
            "--strategy",
            "coil",
            "--directions",
            "100",
            "--magnitudes",
            "14",
            "--thermal",
            "--thermal-fraction",
            "0.1982",
            "--thermal-rise",
            "42",
            "--thermal-field",
            "44000",
            "--thermal-direction",
            "1,0,0",
            "-o",
            "chamber.csv",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(d.join("chamber.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,x,y,z,f,bx,by,bz,T"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 1746);
    let base = rows[0][8];
    let varying: Vec<&Vec<f64>> = rows.iter().filter(|r| r[8] != base).collect();
    assert_eq!(varying.len(), 1746 - 1400);
    let (lo, hi) = rows
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), r| (a.min(r[8]), b.max(r[8])));
    assert_eq!((lo, hi), (20.0, 62.0));
    for r in &varying {
        // The reference's frame is turned by a few hundredths of a degree.
        let (bx, by, bz) = (r[5], r[6], r[7]);
        assert!((bx - 44_000.0).abs() < 5.0, "{r:?}");
        assert!(by.abs() < 50.0 && bz.abs() < 50.0, "{r:?}");
    }
    // The grid's rows point every way.
    let off_axis = rows[..1400]
        .iter()
        .filter(|r| r[6].abs() > 10_000.0 || r[7].abs() > 10_000.0)
        .count();
    assert!(off_axis > 700, "{off_axis}");
}

/// Every numeric option of `simulate` gives finite rows or a usage error
/// (exit 2) naming the option, with the number rounded, and writes nothing.
/// On the code before these checks each row exited 0 with rows of inf or
/// out-of-range values, blamed `--params`, or printed the number in full.
#[test]
fn every_numeric_option_is_bounded_and_named() {
    let d = tempdir("numeric_options");
    let coil = ["--strategy", "coil"];
    let thermal = ["--strategy", "coil", "--thermal"];
    let rows: Vec<(Vec<&str>, &str)> = vec![
        (
            [&thermal[..], &["--thermal-rise", "-1e308"]].concat(),
            "--thermal-rise",
        ),
        (
            [&thermal[..], &["--thermal-rise", "1e6"]].concat(),
            "--thermal-rise",
        ),
        (
            [&thermal[..], &["--tempco", "1e308,0,0"]].concat(),
            "--tempco",
        ),
        (
            [&thermal[..], &["--thermal-field", "1e308"]].concat(),
            "--thermal-field",
        ),
        (
            [&thermal[..], &["--thermal-field", "-5"]].concat(),
            "--thermal-field",
        ),
        (
            [&thermal[..], &["--thermal-fraction", "1"]].concat(),
            "--thermal-fraction",
        ),
        (
            [&thermal[..], &["--thermal-fraction", "0.99999999"]].concat(),
            "--thermal-fraction",
        ),
        (
            [
                &thermal[..],
                &["--thermal-field", "1", "--thermal-direction", "0,0,0"],
            ]
            .concat(),
            "--thermal-direction",
        ),
        (
            [&thermal[..], &["--thermal-direction", "1,0,0"]].concat(),
            "--thermal-direction",
        ),
        (
            [&coil[..], &["--max-field", "1e308"]].concat(),
            "--max-field",
        ),
        (
            [&coil[..], &["--min-field", "1e308", "--max-field", "1e308"]].concat(),
            "--min-field",
        ),
        ([&coil[..], &["--noise", "1e308"]].concat(), "--noise"),
        (
            [&coil[..], &["--ref-noise", "1e308"]].concat(),
            "--ref-noise",
        ),
        (
            [&coil[..], &["--misalignment", "1e308,0,0"]].concat(),
            "--misalignment",
        ),
        (
            vec!["--strategy", "random", "--temp-range", "-300,40"],
            "--temp-range",
        ),
        (
            vec!["--strategy", "random", "--temp-range", "20,1e300"],
            "--temp-range",
        ),
        (vec!["--step", "1e308"], "--step"),
        (vec!["--dwell", "1e308"], "--dwell"),
    ];
    for (args, flag) in rows {
        let o = fluxcal(&d, &[&["simulate"][..], &args, &["-o", "o.csv"]].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains(&format!("invalid option {flag}:")),
            "{args:?}: {err}"
        );
        let longest_digits = err
            .split(|c: char| !c.is_ascii_digit())
            .map(str::len)
            .max()
            .unwrap_or(0);
        assert!(longest_digits < 12, "{args:?}: {err}");
        assert!(!d.join("o.csv").exists(), "{args:?}");
    }
    // At the ends of their ranges the options give finite rows (a linear
    // sensor: the profile's nonlinear one cannot read 1e9 nT).
    std::fs::write(
        d.join("linear.json"),
        r#"{"k":[[1.0],[1.0],[1.0]],"alpha_deg":0,"beta_deg":0,"gamma_deg":0,"offset":[0,0,0]}"#,
    )
    .unwrap();
    let o = fluxcal(
        &d,
        &[
            "simulate",
            "--params",
            "linear.json",
            "--strategy",
            "coil",
            "--directions",
            "5",
            "--magnitudes",
            "2",
            "--max-field",
            "1e9",
            "--noise",
            "1e9",
            "--ref-noise",
            "1e9",
            "--thermal",
            "--tempco",
            "1e6,-1e6,1e6",
            "--thermal-rise",
            "980",
            "-o",
            "edge.csv",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(d.join("edge.csv")).unwrap();
    for v in text.lines().skip(1).flat_map(|l| l.split(',')) {
        assert!(v.parse::<f64>().unwrap().is_finite(), "{v}");
    }
}
