//! `fit --se`: which standard errors a calibration reports, through the
//! binary, on the public QMC5883L log in `tests/data` (a time series).

use crate::common;
use common::{bin, fresh_dir, json, ok};

const QMC: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/data/qmc5883l_uncuyo/filtered_raw_data.csv"
);

fn fit_json(se: Option<&str>, out: &std::path::Path) -> serde_json::Value {
    let mut cmd = bin();
    cmd.args([
        "fit",
        QMC,
        "--skip-lines",
        "2",
        "--cols",
        "mx,my,mz",
        "--field",
        "1",
    ])
    .args(["--units", "counts", "--folds", "0", "--json", "-o"])
    .arg(out);
    if let Some(se) = se {
        cmd.args(["--se", se]);
    }
    json(&ok(&mut cmd))
}

/// On a time series the default is the block jackknife, with the iid
/// figures beside it; `--se iid` gives the old layout (no dependence
/// block) and those same iid figures; the file records the method and is
/// read back by `eval`; a bad value is a usage error naming the flag.
#[test]
fn time_series_report_the_jackknife_and_keep_the_iid_figures() {
    let dir = fresh_dir("standard_errors");
    let auto = fit_json(None, &dir.join("auto.json"));
    let iid = fit_json(Some("iid"), &dir.join("iid.json"));
    let hac = fit_json(Some("hac"), &dir.join("hac.json"));
    let d = &auto["uncertainty"]["dependence"];
    assert_eq!(d["method"], "jackknife", "{d}");
    assert_eq!(d["blocks"], 20);
    assert!(iid["uncertainty"].get("dependence").is_none());
    assert_eq!(hac["uncertainty"]["dependence"]["method"], "hac");
    assert!(hac["uncertainty"]["dependence"]["lags"].as_u64().unwrap() >= 1);
    // The iid figures under their own key are those of --se iid.
    let offsets = |v: &serde_json::Value| -> Vec<f64> {
        v["uncertainty"]["offset"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let kept: Vec<f64> = d["iid_std_errors"].as_array().unwrap()[6..9]
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(kept, offsets(&iid));
    // The log is worth far fewer independent samples than its rows, and
    // its offsets' standard errors are several times the iid ones.
    let n_eff = d["effective_samples"].as_f64().unwrap();
    assert!(n_eff > 10.0 && n_eff < 0.2 * 22745.0, "{n_eff}");
    for (a, b) in offsets(&auto).iter().zip(offsets(&iid)) {
        assert!(*a > 2.0 * b, "{a} vs {b}");
    }
    // The file holds the same block and reads back.
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("auto.json")).unwrap()).unwrap();
    assert_eq!(file["uncertainty"]["dependence"], *d);
    ok(bin().args(["eval"]).arg(dir.join("auto.json")).args([
        QMC,
        "--skip-lines",
        "2",
        "--cols",
        "mx,my,mz",
        "--field",
        "1",
    ]));
    let out = bin()
        .args([
            "fit",
            QMC,
            "--skip-lines",
            "2",
            "--cols",
            "mx,my,mz",
            "--field",
            "1",
        ])
        .args(["--se", "bootstrap"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--se"));
}
