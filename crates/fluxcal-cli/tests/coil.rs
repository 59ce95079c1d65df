//! End-to-end: `fluxcal simulate --strategy coil` writes
//! `t,x,y,z,f,bx,by,bz,T`, and on a run whose thermal segment makes the
//! algebraic quadric indefinite `fluxcal fit` fits every model without
//! `--force`, naming the start that won (in the text and in `--json`).

use crate::common;
use common::{bin, fresh_dir, json, ok};

#[test]
fn every_model_fits_a_drifting_coil_run_without_force() {
    let d = fresh_dir("coil_cli");
    ok(bin().current_dir(&d).args([
        "simulate",
        "--strategy",
        "coil",
        "--directions",
        "8",
        "--thermal",
        "--tempco",
        "1000,-750,600",
        "--thermal-field",
        "5000",
        "-o",
        "drift.csv",
    ]));
    let csv = std::fs::read_to_string(d.join("drift.csv")).unwrap();
    assert!(csv.starts_with("t,x,y,z,f,bx,by,bz,T\n"), "{}", &csv[..80]);
    // 8 × 13 grid rows and a thermal fifth: 130 rows and the header.
    assert_eq!(csv.lines().count(), 131);
    for model in [
        "offset", "diag", "linear", "poly1", "poly2", "poly3", "auto",
    ] {
        let out = ok(bin().current_dir(&d).args([
            "fit",
            "drift.csv",
            "--model",
            model,
            "-o",
            &format!("{model}.json"),
            "--json",
        ]));
        let v = json(&out);
        let first = v["stages"][0]["model"]
            .as_str()
            .unwrap_or_default()
            .to_string();
        assert!(first.starts_with("start:"), "{model}: {v}");
        let text = ok(bin().current_dir(&d).args([
            "fit",
            "drift.csv",
            "--model",
            model,
            "-o",
            &format!("{model}_text.json"),
        ]));
        let text = String::from_utf8_lossy(&text.stdout);
        assert!(text.contains(&format!("stage {first}")), "{model}: {text}");
    }
}

#[test]
fn coil_options_are_checked_with_a_clear_error() {
    let d = fresh_dir("coil_cli_bad");
    let out = bin()
        .current_dir(&d)
        .args([
            "simulate",
            "--strategy",
            "coil",
            "--tempco",
            "1,2",
            "--thermal",
            "-o",
            "x.csv",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--tempco takes three comma-separated numbers"),
        "{err}"
    );
    let out = bin()
        .current_dir(&d)
        .args([
            "simulate",
            "--strategy",
            "coil",
            "--magnitudes",
            "0",
            "-o",
            "x.csv",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("at least one direction and one magnitude"),
        "{err}"
    );
}
