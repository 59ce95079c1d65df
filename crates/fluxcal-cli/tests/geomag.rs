//! End-to-end tests of the geomagnetic model reference (`--geomag`,
//! `--field-model`): a log from before the World Magnetic Model's years is
//! calibrated against IGRF-14, the choice is recorded and read back, and
//! bad choices are usage errors.

use crate::common;
use common::{bin, fresh_dir};

use fluxcal::numeric::SeededRng;
use fluxcal::reference::{model_field, FieldModel};
use fluxcal::sim::simulate::{self, random_direction};
use fluxcal::Params;
use rand_distr::{Distribution, Normal};
use std::fmt::Write as _;
use std::path::Path;
use std::process::Output;

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run fluxcal")
}

fn ok(args: &[&str]) -> (String, String) {
    let out = run(args);
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "fluxcal {args:?} failed:\n{se}\n{so}");
    (so, se)
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// 600 readings of a fluxgate-like sensor (offsets of ~1000 nT, percent
/// scale errors, sub-degree angles) turned through random directions in a
/// field of magnitude `field`, with 1 nT noise per axis.
fn rotation_file(path: &Path, field: f64) {
    let truth = Params {
        k: [vec![0.9668], vec![1.0150], vec![1.0036]],
        alpha_deg: -0.3,
        beta_deg: 0.2,
        gamma_deg: -0.25,
        offset: [-1009.3, -799.2, 430.0],
    };
    let mut rng: SeededRng = simulate::rng(2003);
    let noise = Normal::new(0.0, 1.0).unwrap();
    let mut csv = String::from("x,y,z\n");
    for _ in 0..600 {
        let b = random_direction(&mut rng).map(|c| c * field);
        let m = truth.invert(b).unwrap().map(|c| c + noise.sample(&mut rng));
        writeln!(csv, "{},{},{}", m[0], m[1], m[2]).unwrap();
    }
    std::fs::write(path, csv).unwrap();
}

/// Mean of the last column (the calibrated magnitude) of an applied file.
fn mean_magnitude(path: &Path) -> f64 {
    let text = std::fs::read_to_string(path).unwrap();
    let v: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    v.iter().sum::<f64>() / v.len() as f64
}

/// A 2003 log in the Gulf of Mexico, which the WMM does not cover: the
/// default model is IGRF-14, the fit converges onto its field, the file
/// records the model, and `eval` reads it back.
#[test]
fn a_2003_log_is_calibrated_against_igrf() {
    let d = fresh_dir("geomag/2003");
    let site = "28.48,-89.052,0,2003-06-14";
    let igrf = model_field(&site.parse().unwrap(), FieldModel::Igrf).unwrap();
    // ppigrf 2.1.0 gives F = 47962.23 nT there (the library's unit tests).
    assert!((igrf.f_nt - 47962.23).abs() < 1.0, "{}", igrf.f_nt);
    let input = d.join("rot.csv");
    rotation_file(&input, igrf.f_nt);
    // The WMM alone refuses the date, as before.
    let bad = run(&["fit", p(&input), "--wmm", site]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("validity range"));

    let cal = d.join("cal.json");
    let (so, se) = ok(&["fit", p(&input), "--geomag", site, "-o", p(&cal)]);
    let want = format!(
        "fluxcal: reference IGRF-14 (between the 2000 and 2005 epochs; chosen by date: the WMM covers only 2020-01-01 to 2029-12-31) at 28.4800°, -89.0520°, 0 m on 2003-06-14: F = {:.1} nT (the model states no uncertainty of F)",
        igrf.f_nt
    );
    assert!(se.contains(&want), "{se}");
    assert!(so.contains("converged"), "{so}");
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(file["layout"]["wmm"], "28.48,-89.052,0,2003-06-14");
    assert_eq!(file["layout"]["field_model"], "igrf");
    assert!(file["fit"]["rms_after"].as_f64().unwrap() < 2.0, "{file}");
    let out = d.join("applied.csv");
    ok(&["apply", p(&cal), p(&input), "-o", p(&out)]);
    assert!((mean_magnitude(&out) - igrf.f_nt).abs() < 1.0);
    // eval adopts the recorded model: IGRF-14, asked for by name.
    let (_, se) = ok(&["eval", p(&cal), p(&input)]);
    assert!(
        se.contains("reference IGRF-14 (between the 2000 and 2005 epochs; as asked)"),
        "{se}"
    );
}

/// Inside the WMM's years `--geomag` gives the WMM, as `--wmm` does, unless
/// IGRF-14 is asked for; bad choices are usage errors naming the option.
#[test]
fn the_model_is_chosen_by_date_or_by_name() {
    let d = fresh_dir("geomag/choice");
    let site = "52.51,13.32,50,2026-06-01";
    let wmm = model_field(&site.parse().unwrap(), FieldModel::Wmm).unwrap();
    let input = d.join("rot.csv");
    rotation_file(&input, wmm.f_nt);
    let (_, by_date) = ok(&["fit", p(&input), "--geomag", site]);
    let (_, by_wmm) = ok(&["fit", p(&input), "--wmm", site]);
    let f = format!("F = {:.1} nT", wmm.f_nt);
    assert!(
        by_date.contains("reference WMM2025 (epoch 2025.0; chosen by date") && by_date.contains(&f),
        "{by_date}"
    );
    assert!(
        by_wmm.contains("reference WMM2025 (epoch 2025.0) at") && by_wmm.contains(&f),
        "{by_wmm}"
    );
    let (_, asked) = ok(&["fit", p(&input), "--geomag", site, "--field-model", "igrf"]);
    assert!(
        asked.contains("reference IGRF-14 (epoch 2025.0 and its secular variation; as asked)"),
        "{asked}"
    );

    let cases: [(&[&str], &str); 5] = [
        (&["--geomag", "28.48,-89.052,0,2003-06-14", "--field-model", "wmm"], "invalid option --geomag: 2003-06-14 is outside the WMM's validity (2020-01-01 to 2029-12-31); IGRF-14 covers 1900-01-01 to 2030-01-01"),
        (&["--geomag", "28.48,-89.052,0,1899-06-14"], "invalid option --geomag: 1899-06-14 is outside IGRF-14's validity (1900-01-01 to 2030-01-01)"),
        (&["--geomag", "28.48,-89.052"], "LAT,LON,ALT_M,YYYY-MM-DD"),
        (&["--field-model", "igrf"], "--geomag"),
        (&["--geomag", site, "--field-model", "emm"], "unknown field model 'emm': use auto, wmm or igrf"),
    ];
    for (args, want) in cases {
        let mut all = vec!["fit", p(&input)];
        all.extend_from_slice(args);
        let out = run(&all);
        let se = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {se}");
        assert!(se.contains(want), "{args:?}: {se}");
    }
    // One reference only.
    for other in [["--wmm", site], ["--field", "48000"], ["--ref-col", "f"]] {
        let out = run(&["fit", p(&input), "--geomag", site, other[0], other[1]]);
        assert_eq!(out.status.code(), Some(2), "{other:?}");
    }
}
