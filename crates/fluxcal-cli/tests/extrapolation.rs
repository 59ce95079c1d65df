//! Extrapolation through the binary: a fit to part of a rotation is
//! flagged, and `eval` warns about readings in directions the fit never saw.

use crate::common;
use common::{bin, fresh_dir, json, ok};

/// The first `k` rows of a 500-sample simulated random rotation, the rest,
/// and the whole run.
fn split_run(dir: &std::path::Path, k: usize) -> (String, String, String) {
    let all = dir.join("run.csv");
    ok(bin()
        .args(["simulate", "--strategy", "random", "-n", "500", "-o"])
        .arg(&all));
    let text = std::fs::read_to_string(&all).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let rows: Vec<&str> = lines.collect();
    let write = |name: &str, rows: &[&str]| {
        let p = dir.join(name);
        std::fs::write(&p, format!("{header}\n{}\n", rows.join("\n"))).unwrap();
        p.display().to_string()
    };
    (
        write("head.csv", &rows[..k]),
        write("rest.csv", &rows[k..]),
        all.display().to_string(),
    )
}

/// The first 199 rows too: flagged, and the prediction (with the
/// dependent-residual errors of a time series) near the held-out RMS.
#[test]
fn a_longer_partial_rotation_is_flagged_too() {
    let dir = fresh_dir("extrapolation_199");
    let (head, rest, _) = split_run(&dir, 199);
    let cal = dir.join("head.json");
    let v = json(&ok(bin().args(["fit", &head, "--json", "-o"]).arg(&cal)));
    assert_eq!(v["coverage"]["level"], "marginal", "{v}");
    let predicted = v["extrapolation"]["predicted_rms_sphere"].as_f64().unwrap();
    let e = json(&ok(bin().args(["eval", "--json"]).arg(&cal).arg(&rest)));
    let held_out = e["rms_after"].as_f64().unwrap();
    assert!(
        predicted > held_out / 2.0 && predicted < held_out * 2.0,
        "predicted {predicted}, held out {held_out}"
    );
}

#[test]
fn a_partial_rotation_is_flagged_and_eval_warns_outside_it() {
    let dir = fresh_dir("extrapolation_partial");
    let (head, rest, all) = split_run(&dir, 61);
    let cal = dir.join("head.json");
    let out = ok(bin().args(["fit", &head, "--json", "-o"]).arg(&cal));
    let v = json(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("extrapolated"), "{stderr}");
    assert_eq!(v["coverage"]["level"], "marginal", "{v}");
    let x = &v["extrapolation"];
    assert!(x["ratio"].as_f64().unwrap() > 3.0, "{x}");
    // The predicted error away from the data is near what the rest shows.
    let predicted = x["predicted_rms_sphere"].as_f64().unwrap();
    let out = ok(bin().args(["eval", "--json"]).arg(&cal).arg(&rest));
    let e = json(&out);
    let held_out = e["rms_after"].as_f64().unwrap();
    assert!(
        predicted > held_out / 2.0 && predicted < held_out * 2.0,
        "predicted {predicted}, held out {held_out}"
    );
    assert!(e["outside_directions"].as_u64().unwrap() > 100, "{e}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("directions the fit never saw"), "{stderr}");

    // The whole run: no extrapolation finding, nothing outside.
    let full = dir.join("all.json");
    let out = ok(bin().args(["fit", &all, "--json", "-o"]).arg(&full));
    let v = json(&out);
    assert!(v["extrapolation"]["ratio"].as_f64().unwrap() < 2.0, "{v}");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("extrapolated"));
    let e = json(&ok(bin().args(["eval", "--json"]).arg(&full).arg(&all)));
    assert_eq!(e["outside_directions"], 0);
    assert_eq!(e["outside_field"], 0);
}
