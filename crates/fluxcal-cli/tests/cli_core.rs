//! End-to-end tests of `fit`, `apply` and `eval`: the built binary on files.

use crate::common;
use common::{bin, fresh_dir, json, linear_sensor, mems_sensor, ok, poly3_sensor, rotation};

use fluxcal::sim::simulate::{rng, synthesize_random, Samples};
use std::path::Path;

fn write_csv(path: &Path, data: &Samples, header: &str) {
    let mut s = format!("{header}\n");
    for (i, (m, f)) in data.m.iter().zip(&data.f).enumerate() {
        s.push_str(&format!("{i},{},{},{},{},ok\n", m[0], m[1], m[2], f));
    }
    std::fs::write(path, s).unwrap();
}

/// The core issue's acceptance run: poly3 sensor, 2000 random orientations,
/// 1 nT noise, constant 49 000 nT reference.
#[test]
fn fit_eval_apply_poly3_sensor() {
    let d = fresh_dir("poly3");
    let truth = poly3_sensor();
    let mut r = rng(7);
    let train = synthesize_random(&truth, 2000, 49_000.0, 1.0, &mut r);
    let check = synthesize_random(&truth, 2000, 49_000.0, 1.0, &mut r);
    write_csv(&d.join("train.csv"), &train, "id,x,y,z,f,flag");
    write_csv(&d.join("check.csv"), &check, "id,x,y,z,f,flag");
    let cal = d.join("cal.json");
    let out = ok(bin()
        .args(["fit", "--model", "poly3", "--json", "-o"])
        .arg(&cal)
        .arg(d.join("train.csv")));
    let v = json(&out);
    assert_eq!(v["n"], 2000);
    assert!(v["rms_after"].as_f64().unwrap() < 1.1);
    assert!(v["rms_before"].as_f64().unwrap() > 500.0);

    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(file["format"], "fluxcal-calibration");
    assert_eq!(file["version"], 1);
    assert_eq!(file["model"], "poly3");
    let p = &file["params"];
    assert!((p["gamma_deg"].as_f64().unwrap() - truth.gamma_deg).abs() < 0.01);
    assert!((p["alpha_deg"].as_f64().unwrap() - truth.alpha_deg).abs() < 0.01);
    assert!((p["beta_deg"].as_f64().unwrap() - truth.beta_deg).abs() < 0.01);
    for i in 0..3 {
        assert!((p["offset"][i].as_f64().unwrap() - truth.offset[i]).abs() < 3.0);
        assert!((p["k"][i][0].as_f64().unwrap() - truth.k[i][0]).abs() < 2e-4);
        assert_eq!(p["k"][i].as_array().unwrap().len(), 4);
    }

    let out = ok(bin()
        .args(["eval", "--json"])
        .arg(&cal)
        .arg(d.join("check.csv")));
    let v = json(&out);
    let rms = v["rms_after"].as_f64().unwrap();
    assert!(
        rms < 1.15 && rms > 0.8,
        "out-of-sample RMS {rms} is not at the 1 nT noise level"
    );

    let applied = d.join("applied.csv");
    ok(bin()
        .arg("apply")
        .arg(&cal)
        .arg(d.join("check.csv"))
        .arg("-o")
        .arg(&applied));
    let text = std::fs::read_to_string(&applied).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "id,x,y,z,f,flag,b");
    let mut n = 0;
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[0], i.to_string(), "pass-through column");
        assert_eq!(f[5], "ok");
        let b: Vec<f64> = f[1..4].iter().map(|s| s.parse().unwrap()).collect();
        let mag: f64 = f[6].parse().unwrap();
        assert!((b.iter().map(|v| v * v).sum::<f64>().sqrt() - mag).abs() < 1e-6);
        assert!((mag - f[4].parse::<f64>().unwrap()).abs() < 6.0);
        n += 1;
    }
    assert_eq!(n, 2000);
}

#[test]
fn human_output_names_the_figures() {
    let d = fresh_dir("human");
    let train = rotation(&poly3_sensor(), 300, 1.0, 8);
    write_csv(&d.join("in.csv"), &train, "id,x,y,z,f,flag");
    let out = ok(bin()
        .args(["fit", "--model", "linear"])
        .arg(d.join("in.csv")));
    let s = String::from_utf8_lossy(&out.stdout);
    for word in [
        "RMS before",
        "RMS after",
        "kx0",
        "gamma",
        "Er3",
        "converged",
    ] {
        assert!(s.contains(word), "missing '{word}' in:\n{s}");
    }
}

/// A MEMS log in raw counts: offsets five times the field radius, F = 1.
#[test]
fn mems_counts_with_unit_field() {
    let d = fresh_dir("mems");
    let truth = mems_sensor();
    let data = synthesize_random(&truth, 600, 1.0, 2.0, &mut rng(9));
    let mut s = String::from("mx,my,mz\n");
    for m in &data.m {
        s.push_str(&format!(
            "{},{},{}\n",
            m[0].round(),
            m[1].round(),
            m[2].round()
        ));
    }
    std::fs::write(d.join("mems.csv"), s).unwrap();
    let cal = d.join("cal.json");
    let out = ok(bin()
        .args([
            "fit", "--cols", "mx,my,mz", "--field", "1", "--units", "counts", "--model", "poly3",
            "--json", "-o",
        ])
        .arg(&cal)
        .arg(d.join("mems.csv")));
    let v = json(&out);
    assert!(v["rms_after"].as_f64().unwrap() < 3e-3, "{v}");
    assert!(v["rms_before"].as_f64().unwrap() > 1000.0);
    for i in 0..3 {
        assert!(
            (v["params"]["offset"][i].as_f64().unwrap() - truth.offset[i]).abs() < 2.0,
            "{v}"
        );
    }
    let out = ok(bin()
        .args(["eval", "--json", "--cols", "mx,my,mz", "--field", "1"])
        .arg(&cal)
        .arg(d.join("mems.csv")));
    assert!(json(&out)["rms_after"].as_f64().unwrap() < 3e-3);
}

/// An option value the library rejects is a usage error (exit 2) that names
/// the flag; a refusal for poor coverage says which flag overrides it.
#[test]
fn library_errors_come_out_in_the_words_of_the_command_line() {
    let d = fresh_dir("cli_core/words");
    let input = d.join("rnd.csv");
    common::write_csv(&input, &rotation(&linear_sensor(), 200, 1.0, 3));
    let out = bin()
        .args(["fit", input.to_str().unwrap(), "--reject-sigma=-1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("invalid option --reject-sigma: must be a positive number"),
        "{err}"
    );
    // Readings in one plane: refused, with the override named.
    let plane = d.join("plane.csv");
    let mut text = String::from("x,y,z,f\n");
    for i in 0..300 {
        let t = i as f64 * 0.05;
        text.push_str(&format!(
            "{},{},0,49000\n",
            49_000.0 * t.cos(),
            49_000.0 * t.sin()
        ));
    }
    std::fs::write(&plane, text).unwrap();
    let out = bin()
        .args(["fit", plane.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the data cannot determine model 'linear'"),
        "{err}"
    );
    assert!(err.contains("(use --force to fit anyway)"), "{err}");
}

/// `fit -o -` puts the calibration file alone on standard output (the
/// report goes to standard error); `--json` beside it is a usage error.
#[test]
fn fit_to_standard_output_keeps_the_file_clean() {
    let d = fresh_dir("fit_stdout");
    let data = synthesize_random(&linear_sensor(), 500, 49_000.0, 1.0, &mut rng(3));
    write_csv(&d.join("in.csv"), &data, "id,x,y,z,f,flag");
    let out = ok(bin().current_dir(&d).args(["fit", "in.csv", "-o", "-"]));
    let file: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(file["format"], "fluxcal-calibration");
    assert!(String::from_utf8_lossy(&out.stderr).contains("RMS after"));
    let out = bin()
        .current_dir(&d)
        .args(["fit", "in.csv", "-o", "-", "--json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty());
}

/// A constant `--field` beside the file's own reference column says which
/// one the fit uses.
#[test]
fn a_constant_field_beside_a_reference_column_says_which_wins() {
    let d = fresh_dir("field_wins");
    let data = synthesize_random(&linear_sensor(), 300, 49_000.0, 1.0, &mut rng(4));
    write_csv(&d.join("in.csv"), &data, "id,x,y,z,f,flag");
    let out = ok(bin()
        .current_dir(&d)
        .args(["fit", "in.csv", "--field", "49000", "-o", "cal.json"]));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("column 'f' is ignored"), "{err}");
    let out = ok(bin()
        .current_dir(&d)
        .args(["fit", "in.csv", "-o", "cal.json"]));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("ignored"));
}
