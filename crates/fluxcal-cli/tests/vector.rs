//! End-to-end: `fluxcal simulate --strategy coil` → `fit --ref-cols
//! bx,by,bz --json` → `apply` (components in the reference frame) → `eval
//! --ref-cols`, and the errors of the vector reference's flags.

use crate::common;
use common::{bin, fresh_dir, json, ok};

fn simulate(d: &std::path::Path, extra: &[&str]) {
    let mut args = vec![
        "simulate",
        "--strategy",
        "coil",
        "--seed",
        "5",
        "-o",
        "coil.csv",
    ];
    args.extend_from_slice(extra);
    ok(bin().current_dir(d).args(&args));
}

/// Reads `x,y,z` (or other named) columns of a CSV written by the tests.
fn columns(path: &std::path::Path, names: [&str; 3]) -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let idx = names.map(|n| header.iter().position(|h| *h == n).unwrap());
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            idx.map(|i| f[i].parse::<f64>().unwrap())
        })
        .collect()
}

fn rms(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let ss: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (0..3).map(|i| (x[i] - y[i]).powi(2)).sum::<f64>())
        .sum();
    (ss / (a.len() - 1) as f64).sqrt()
}

#[test]
fn coil_run_fits_with_a_vector_reference_and_applies_in_its_frame() {
    let d = fresh_dir("vector_cli");
    simulate(&d, &[]);
    let out = ok(bin().current_dir(&d).args([
        "fit",
        "coil.csv",
        "--ref-cols",
        "bx,by,bz",
        "--model",
        "poly3",
        "--json",
        "-o",
        "cal.json",
    ]));
    let v = json(&out);
    // Not cross-validated: the note names this program's flag for the
    // reference vector (the library's message names its option field).
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not implemented yet: evaluate the calibration on a held-out file with its --ref-cols vector"),
        "{err}"
    );
    let before = v["rms_vector_before"].as_f64().unwrap();
    let after = v["rms_vector_after"].as_f64().unwrap();
    assert!(before > 1000.0 && after < 1.9, "{v}");
    assert_eq!(v["rms_components_after"].as_array().unwrap().len(), 3);
    let angles = v["alignment"]["angles_deg"].as_array().unwrap();
    for (a, want) in angles.iter().zip([0.05, -0.03, 0.04]) {
        assert!((a.as_f64().unwrap() - want).abs() < 0.01, "{v}");
    }
    assert_eq!(v["alignment"]["frame"][0], "bx");
    // The scalar figures are those of |B| against |B_ref|.
    assert!(v["rms_after"].as_f64().unwrap() < 1.5, "{v}");
    let file = std::fs::read_to_string(d.join("cal.json")).unwrap();
    assert!(file.contains("\"alignment\"") && file.contains("\"rms_vector_after\""));
    // The coverage counts the cells the calibrated directions hit, as the
    // extrapolation check (and the report) do, not those of the fit's start.
    let fv: serde_json::Value = serde_json::from_str(&file).unwrap();
    let seen = fv["fit"]["extrapolation"]["cells_seen"]
        .as_array()
        .unwrap()
        .len();
    assert_eq!(
        fv["fit"]["coverage"]["cells_hit"], seen,
        "{}",
        fv["fit"]["coverage"]
    );

    // apply: reference frame by default, the sensor frame on request.
    ok(bin()
        .current_dir(&d)
        .args(["apply", "cal.json", "coil.csv", "-o", "ref.csv"]));
    ok(bin().current_dir(&d).args([
        "apply",
        "cal.json",
        "coil.csv",
        "-o",
        "sensor.csv",
        "--frame",
        "sensor",
    ]));
    let b_ref = columns(&d.join("coil.csv"), ["bx", "by", "bz"]);
    let in_ref = columns(&d.join("ref.csv"), ["x", "y", "z"]);
    let in_sensor = columns(&d.join("sensor.csv"), ["x", "y", "z"]);
    let r = rms(&in_ref, &b_ref);
    assert!((r - after).abs() < 1e-3 * after, "{r} vs {after}");
    assert!(rms(&in_sensor, &b_ref) > r + 1.0, "the frames differ");

    // eval with --ref-cols reports the same vector RMS.
    let out = ok(bin().current_dir(&d).args([
        "eval",
        "cal.json",
        "coil.csv",
        "--ref-cols",
        "bx,by,bz",
        "--json",
    ]));
    let e = json(&out);
    let va = e["rms_vector_after"].as_f64().unwrap();
    assert!((va - after).abs() < 1e-9 * after, "{e}");
    assert_eq!(e["frame"], "reference");

    // export carries the rotation.
    let out = ok(bin()
        .current_dir(&d)
        .args(["export", "cal.json", "--lang", "rust"]));
    let code = String::from_utf8(out.stdout).unwrap();
    assert!(code.contains("_R: [[f64; 3]; 3]") && code.contains("_apply_reference"));

    // A scalar fit's --json and file carry no vector keys.
    let out = ok(bin().current_dir(&d).args([
        "fit",
        "coil.csv",
        "--model",
        "poly3",
        "--json",
        "-o",
        "scalar.json",
    ]));
    let s = String::from_utf8(out.stdout).unwrap();
    assert!(!s.contains("rms_vector") && !s.contains("alignment"), "{s}");
    let file = std::fs::read_to_string(d.join("scalar.json")).unwrap();
    assert!(!file.contains("alignment") && !file.contains("rms_vector"));
}

#[test]
fn vector_reference_with_temperature_terms() {
    let d = fresh_dir("vector_cli_thermal");
    simulate(
        &d,
        &["--directions", "100", "--thermal", "--sensor", "ideal"],
    );
    let fit = |extra: &[&str]| {
        let mut args = vec![
            "fit",
            "coil.csv",
            "--ref-cols",
            "bx,by,bz",
            "--model",
            "poly3",
            "--json",
        ];
        args.extend_from_slice(extra);
        json(&ok(bin().current_dir(&d).args(&args)))
    };
    let stat = fit(&[]);
    let drift = fit(&[
        "--temp-col",
        "T",
        "--temp-terms",
        "offset",
        "--temp-unit",
        "degC",
    ]);
    let (s, t) = (
        stat["rms_vector_after"].as_f64().unwrap(),
        drift["rms_vector_after"].as_f64().unwrap(),
    );
    assert!(t < 0.2 * s, "{s} -> {t}");
    assert!(drift["covariates"].is_array(), "{drift}");
    // The reference vectors and the temperature are read in the readings'
    // pass, so standard input gives the file's fit.
    let text = std::fs::read(d.join("coil.csv")).unwrap();
    let args = [
        "fit",
        "-",
        "--ref-cols",
        "bx,by,bz",
        "--model",
        "poly3",
        "--json",
        "--temp-col",
        "T",
        "--temp-terms",
        "offset",
        "--temp-unit",
        "degC",
    ];
    let piped = common::with_stdin(bin().args(args), &text);
    assert!(
        piped.status.success(),
        "{}",
        String::from_utf8_lossy(&piped.stderr)
    );
    assert_eq!(json(&piped)["rms_vector_after"].as_f64(), Some(t));
}

#[test]
fn vector_reference_errors_name_the_problem() {
    let d = fresh_dir("vector_cli_errors");
    simulate(&d, &[]);
    let run = |args: &[&str]| bin().current_dir(&d).args(args).output().unwrap();
    // A missing column.
    let out = run(&["fit", "coil.csv", "--ref-cols", "bx,by,bq"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("bq"), "{err}");
    // A sensor column named as a reference component.
    let out = run(&["fit", "coil.csv", "--ref-cols", "bx,by,z"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("'z'") && err.contains("--ref-cols"), "{err}");
    // The same column twice.
    let out = run(&["fit", "coil.csv", "--ref-cols", "bx,bx,bz"]);
    assert_eq!(out.status.code(), Some(2));
    // A value that is not a number: the file and the line are named.
    let text = std::fs::read_to_string(d.join("coil.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[7].split(',').map(String::from).collect();
    f[6] = "abc".into();
    lines[7] = f.join(",");
    std::fs::write(d.join("bad.csv"), lines.join("\n") + "\n").unwrap();
    let out = run(&["fit", "bad.csv", "--ref-cols", "bx,by,bz"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("bad.csv:8") && err.contains("'by'") && err.contains("abc"),
        "{err}"
    );
    // --frame reference on a scalar calibration.
    ok(bin()
        .current_dir(&d)
        .args(["fit", "coil.csv", "-o", "scalar.json"]));
    let out = run(&[
        "apply",
        "scalar.json",
        "coil.csv",
        "-o",
        "o.csv",
        "--frame",
        "reference",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("no alignment"), "{err}");
    assert!(!d.join("o.csv").exists());
    // --ref-cols with a constant field makes no sense.
    let out = run(&["fit", "coil.csv", "--ref-cols", "bx,by,bz", "--field", "1"]);
    assert_eq!(out.status.code(), Some(2));
}
