//! End-to-end: `fit --temp-col`, the version-2 file, `eval` and `apply`
//! with a temperature column, and their errors.

use crate::common;
use common::{bin, fresh_dir, json, ok};

use fluxcal::model::covariate::{params_at, Covariate, CovariateKind, DriftGroups};
use fluxcal::sim::simulate::{random_fields, rng, synthesize};
use fluxcal::Params;
use std::path::Path;

/// A linear sensor whose offsets drift 20, -20, 15 nT/K about 20 °C, read
/// while the temperature ramps from `t0` over 40 K; 1 nT noise.
fn write_ramp(path: &Path, n: usize, t0: f64, seed: u64) {
    let params = Params {
        k: [vec![0.9668], vec![0.9813], vec![1.0036]],
        alpha_deg: 0.4,
        beta_deg: -0.3,
        gamma_deg: 0.25,
        offset: [-1009.3, 799.2, -829.7],
    };
    let cov = Covariate {
        kind: CovariateKind::Temperature,
        column: "temp".into(),
        unit: "K".into(),
        reference: 20.0,
        range: [f64::MIN, f64::MAX],
        coefficients: DriftGroups {
            offset: Some([vec![20.0], vec![-20.0], vec![15.0]]),
            scale: None,
            angles_deg: None,
        },
        std_errors: None,
    };
    let mut r = rng(seed);
    let mut s = String::from("x,y,z,f,temp\n");
    for (k, b) in random_fields(n, 49_000.0, &mut r).iter().enumerate() {
        let t = t0 + 40.0 * k as f64 / (n - 1) as f64;
        let at = params_at(&params, std::slice::from_ref(&cov), &[t - 20.0]);
        let d = synthesize(&at, &[*b], 1.0, &mut r);
        let m = d.m[0];
        s.push_str(&format!("{},{},{},{},{t}\n", m[0], m[1], m[2], d.f[0]));
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn fit_eval_apply_with_a_temperature_column() {
    let dir = fresh_dir("covariates_cli");
    let (fit_csv, check_csv) = (dir.join("fit.csv"), dir.join("check.csv"));
    write_ramp(&fit_csv, 1500, 0.0, 1);
    write_ramp(&check_csv, 800, 0.0, 2);
    let cal = dir.join("cal.json");
    let out = ok(bin()
        .arg("fit")
        .arg(&fit_csv)
        .args(["--temp-col", "temp", "--json", "-o"])
        .arg(&cal));
    let v = json(&out);
    let rms = v["rms_after"].as_f64().unwrap();
    assert!(rms < 1.1, "{rms}");
    let d = &v["covariates"][0]["coefficients"]["offset"];
    assert!((d[0][0].as_f64().unwrap() - 20.0).abs() < 0.1, "{d}");
    let text = std::fs::read_to_string(&cal).unwrap();
    assert!(text.contains("\"version\": 2"), "{text}");
    // eval on a held-out ramp: at the noise level; the static model is not.
    let out = ok(bin().arg("eval").arg(&cal).arg(&check_csv).arg("--json"));
    let after = json(&out)["rms_after"].as_f64().unwrap();
    assert!(after < 1.1, "{after}");
    // apply: the appended magnitude matches the reference to the noise.
    let applied = dir.join("applied.csv");
    ok(bin()
        .arg("apply")
        .arg(&cal)
        .arg(&check_csv)
        .arg("-o")
        .arg(&applied));
    let text = std::fs::read_to_string(&applied).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("x,y,z,f,temp,b"));
    let (mut ss, mut n) = (0.0, 0);
    for l in lines {
        let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
        ss += (v[5] - v[3]).powi(2);
        n += 1;
    }
    let apply_rms = (ss / (n - 1) as f64).sqrt();
    assert!(
        (apply_rms - after).abs() < 1e-9 * after,
        "{apply_rms} vs {after}"
    );
    // Outside the fitted range (0..40): counted and clamped, or refused.
    let hot = dir.join("hot.csv");
    write_ramp(&hot, 200, 30.0, 3);
    let out = ok(bin().arg("eval").arg(&cal).arg(&hot));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("outside the fitted range") && err.contains("clamped"),
        "{err}"
    );
    let out = bin()
        .arg("eval")
        .arg(&cal)
        .arg(&hot)
        .args(["--outside", "error"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("hot.csv: line "), "{err}");
    // A missing covariate column names the file and the column.
    let plain = dir.join("plain.csv");
    std::fs::write(&plain, "x,y,z,f\n1,2,3,4\n").unwrap();
    let out = bin().arg("eval").arg(&cal).arg(&plain).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("column 'temp': no such column"), "{err}");
    // A covariate field that is not a number: file, line and column.
    let bad = dir.join("bad.csv");
    let mut t = std::fs::read_to_string(&fit_csv).unwrap();
    let third = t.lines().take(3).map(|l| l.len() + 1).sum::<usize>();
    let end = t[..third - 1].rfind(',').unwrap();
    t.replace_range(end + 1..third - 1, "warm");
    std::fs::write(&bad, t).unwrap();
    let out = bin()
        .arg("fit")
        .arg(&bad)
        .args(["--temp-col", "temp"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.csv:3: column 'temp': 'warm' is not a number"),
        "{err}"
    );
    // The covariate is read in the readings' pass: with --skip-bad that row
    // is skipped and counted like any malformed row, and standard input
    // gives the file's fit.
    let out = ok(bin()
        .arg("fit")
        .arg(&bad)
        .args(["--temp-col", "temp", "--skip-bad", "--json"]));
    let v = json(&out);
    assert_eq!(
        (v["n"].as_u64(), v["skipped_rows"].as_u64()),
        (Some(1499), Some(1)),
        "{v}"
    );
    let piped = common::with_stdin(
        bin().args(["fit", "-", "--temp-col", "temp", "--json"]),
        &std::fs::read(&fit_csv).unwrap(),
    );
    assert!(
        piped.status.success(),
        "{}",
        String::from_utf8_lossy(&piped.stderr)
    );
    assert_eq!(json(&piped)["rms_after"].as_f64(), Some(rms));
    // Usage errors exit with 2.
    let out = bin()
        .arg("fit")
        .arg(&fit_csv)
        .args(["--temp-order", "2"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// A version-2 file is refused, with the reason, by a reader of version 1
/// only: the message is the one this build gives for an unknown version.
#[test]
fn unknown_versions_are_refused_with_the_versions_read() {
    let dir = fresh_dir("covariates_version");
    let cal = dir.join("v9.json");
    std::fs::write(
        &cal,
        "{\"format\": \"fluxcal-calibration\", \"version\": 9}",
    )
    .unwrap();
    let out = bin().arg("eval").arg(&cal).arg(&cal).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("version 9 is not supported; this fluxcal reads versions 1 and 2"),
        "{err}"
    );
}

/// A calibration file whose drift groups the model cannot hold (angle drift
/// on `diag`) is refused on reading, as the fit refuses to make one.
#[test]
fn drift_groups_the_model_cannot_hold_are_refused() {
    let d = common::fresh_dir("covariates_groups");
    let run = |args: &[&str]| common::bin().args(args).current_dir(&d).output().unwrap();
    assert!(run(&[
        "simulate",
        "--strategy",
        "coil",
        "--thermal",
        "-o",
        "th.csv"
    ])
    .status
    .success());
    let fit = run(&[
        "fit",
        "th.csv",
        "--model",
        "diag",
        "--temp-col",
        "T",
        "-o",
        "d.json",
    ]);
    assert!(
        fit.status.success(),
        "{}",
        String::from_utf8_lossy(&fit.stderr)
    );
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("d.json")).unwrap()).unwrap();
    v["covariates"][0]["coefficients"]["angles_deg"] = serde_json::json!([[5.0], [0.0], [0.0]]);
    v.as_object_mut().unwrap().remove("uncertainty");
    std::fs::write(d.join("bad.json"), v.to_string()).unwrap();
    let out = run(&["eval", "bad.json", "th.csv"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("has no angles, but the file drifts them"),
        "{err}"
    );
}
