//! Quality figures of a calibration: standard errors against the spread over
//! simulated repetitions, cross-validation, coverage refusals, model choice
//! and robust fitting, in the library and through the `fluxcal` binary.

use crate::common;
use common::{bin, fresh_dir, json, linear_sensor, nonlinear_sensor, ok, rotation, write_csv};

use fluxcal::calibrate::select::{calibrate, CalibrateOptions, ModelChoice};
use fluxcal::sim::simulate::{rng, synthesize};
use fluxcal::{fit, FitOptions, ModelSpec, Params};
use rayon::prelude::*;

/// The paper's symmetric strategy: a two-axis turntable, horizontal and
/// upright angles stepped by `step` degrees (60° → 36 positions), in an
/// Earth field of 49 000 nT, inclination 60°, declination 5°. The sensor's
/// field is `Rx(u)ᵀ Rz(h)ᵀ B_earth`.
fn turntable(step: f64) -> Vec<[f64; 3]> {
    let (inc, dec, f) = (60f64.to_radians(), 5f64.to_radians(), 49_000.0);
    let be = [
        f * inc.cos() * dec.cos(),
        f * inc.cos() * dec.sin(),
        f * inc.sin(),
    ];
    let n = (360.0 / step).round() as usize;
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let (sh, ch) = (i as f64 * step).to_radians().sin_cos();
            let (su, cu) = (j as f64 * step).to_radians().sin_cos();
            let a = [ch * be[0] + sh * be[1], -sh * be[0] + ch * be[1], be[2]];
            out.push([a[0], cu * a[1] + su * a[2], -su * a[1] + cu * a[2]]);
        }
    }
    out
}

/// Fields of one rotation about the vertical axis only.
fn planar_fields(n: usize) -> Vec<[f64; 3]> {
    let inc = 60f64.to_radians();
    (0..n)
        .map(|k| {
            let h = 0.3 + k as f64 * std::f64::consts::TAU / n as f64;
            let f = 49_000.0;
            [
                f * inc.cos() * h.cos(),
                f * inc.cos() * h.sin(),
                f * inc.sin(),
            ]
        })
        .collect()
}

fn std_dev(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

/// Fits `spec` to `reps` simulated repetitions of `truth` and compares, per
/// parameter, the spread of the fitted values with the mean reported
/// standard error. Returns (name, spread, mean standard error).
fn spread_vs_standard_error(
    truth: &Params,
    spec: ModelSpec,
    n: usize,
    noise: f64,
    reps: u64,
) -> Vec<(String, f64, f64)> {
    let fits: Vec<(Vec<f64>, Vec<f64>)> = (0..reps)
        .into_par_iter()
        .map(|seed| {
            let d = rotation(truth, n, noise, 1000 + seed);
            let rep = fit(&d, &FitOptions::new(spec)).unwrap();
            // Every fit converges (before LM read the predicted reduction on
            // rejected steps, ~7 % of these linear fits ended NoProgress at
            // the optimum to rounding).
            assert!(rep.termination.converged(), "{:?}", rep.termination);
            let p = &rep.params;
            let mut v: Vec<f64> = Vec::new();
            for k in &p.k {
                v.extend(k);
            }
            v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
            v.extend(p.offset);
            (v, rep.std_errors.unwrap())
        })
        .collect();
    // Values in the order of `param_names` (k's, angles, offsets).
    let names = spec.param_names();
    (0..names.len())
        .map(|j| {
            let vals: Vec<f64> = fits.iter().map(|(v, _)| v[j]).collect();
            let se: f64 = fits.iter().map(|(_, s)| s[j]).sum::<f64>() / fits.len() as f64;
            (names[j].clone(), std_dev(&vals), se)
        })
        .collect()
}

/// Every parameter's spread over the repetitions is within 20 % of its mean
/// reported standard error.
fn assert_spread_matches_standard_errors(rows: &[(String, f64, f64)]) {
    for (name, spread, se) in rows {
        let ratio = spread / se;
        println!("{name:<6} spread {spread:.4e} mean SE {se:.4e} ratio {ratio:.3}");
        assert!(
            (0.8..1.2).contains(&ratio),
            "{name}: spread {spread} vs SE {se}"
        );
    }
}

#[test]
fn linear_standard_errors_match_the_spread_over_200_repetitions() {
    let rows = spread_vs_standard_error(&linear_sensor(), ModelSpec::LINEAR, 200, 5.0, 200);
    assert_spread_matches_standard_errors(&rows);
}

#[test]
fn poly3_standard_errors_match_the_spread_over_200_repetitions() {
    let spec = ModelSpec::poly(3).unwrap();
    let rows = spread_vs_standard_error(&nonlinear_sensor(), spec, 500, 5.0, 200);
    assert_spread_matches_standard_errors(&rows);
}

#[test]
fn poly3_cv_rms_is_worse_than_in_sample_on_the_symmetric_36_set() {
    let mut r = rng(7);
    let d = synthesize(&nonlinear_sensor(), &turntable(60.0), 30.0, &mut r);
    assert_eq!(d.m.len(), 36);
    let cal = calibrate(
        &d,
        &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3).unwrap())),
    )
    .unwrap();
    let cv = cal.cv_rms().unwrap();
    println!(
        "symmetric 36, poly3: in-sample {:.3} nT, 5-fold CV {cv:.3} nT",
        cal.report.rms_after
    );
    assert!(cv > 1.2 * cal.report.rms_after);
    // The same split for the same seed, another for another seed.
    let again = calibrate(
        &d,
        &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3).unwrap())),
    )
    .unwrap();
    assert_eq!(again.cv_rms(), Some(cv));
}

/// The done-when run on the simulated paper experiment (`mag3300` bench,
/// symmetric strategy: 36 averaged positions; random strategy: 500 samples).
#[test]
fn paper_sets_report_cv_rms_worse_than_in_sample_for_poly3() {
    use fluxcal::sim::simulate::{record, Bench, RecordOptions, Strategy};
    for (name, strategy) in [
        ("symmetric", Strategy::PAPER_SYMMETRIC),
        ("random", Strategy::PAPER_RANDOM),
    ] {
        let d = record(&Bench::mag3300(), &RecordOptions::new(strategy), 1)
            .unwrap()
            .samples();
        let mut rows = Vec::new();
        for model in ["linear", "poly3"] {
            let cal = calibrate(
                &d,
                &CalibrateOptions::new(ModelChoice::Fixed(model.parse().unwrap())),
            )
            .unwrap();
            let cv = cal.cv_rms().unwrap();
            println!(
                "{name} ({} samples) {model}: raw {:.3} in-sample {:.3} CV {cv:.3} nT, coverage {:?}",
                d.m.len(),
                cal.report.rms_before,
                cal.report.rms_after,
                cal.coverage.level
            );
            assert!(cv > cal.report.rms_after, "{name} {model}");
            rows.push((cal.report.rms_after, cv));
        }
        if name == "symmetric" {
            assert_eq!(d.m.len(), 36);
            // 18 parameters from 36 samples: the flattery is large.
            assert!(rows[1].1 > 1.2 * rows[1].0, "{rows:?}");
        }
    }
}

#[test]
fn planar_data_is_refused_and_force_overrides() {
    let mut r = rng(8);
    let d = synthesize(&linear_sensor(), &planar_fields(400), 1.0, &mut r);
    let opts = CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR));
    let err = calibrate(&d, &opts).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, fluxcal::Error::PoorCoverage { .. }), "{msg}");
    assert!(
        msg.contains("all 400 samples lie within 0.0° of one plane"),
        "{msg}"
    );
    assert!(
        msg.contains("rotate the sensor about a second axis"),
        "{msg}"
    );
    // auto refuses too: every candidate has the same plane.
    let err = calibrate(&d, &CalibrateOptions::new(ModelChoice::Auto)).unwrap_err();
    assert!(err.to_string().contains("of one plane"), "{err}");
    // Forced, the fit runs and fails on its own terms: one circle is no ellipsoid.
    let forced = CalibrateOptions {
        force: true,
        ..opts.clone()
    };
    let err = calibrate(&d, &forced).unwrap_err();
    assert!(!matches!(err, fluxcal::Error::PoorCoverage { .. }), "{err}");
}

/// Fields whose directions stay within `cap` degrees of the vertical.
fn cap_fields(n: usize, cap: f64, r: &mut fluxcal::numeric::SeededRng) -> Vec<[f64; 3]> {
    let mut b = Vec::new();
    while b.len() < n {
        let u = fluxcal::sim::simulate::random_direction(r);
        if u[2] > cap.to_radians().cos() {
            b.push(u.map(|x| x * 49_000.0));
        }
    }
    b
}

#[test]
fn small_cap_is_refused_and_force_fits_it() {
    let mut r = rng(15);
    let b = cap_fields(300, 20.0, &mut r);
    let d = synthesize(&linear_sensor(), &b, 1.0, &mut r);
    let opts = CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR));
    let msg = calibrate(&d, &opts).unwrap_err().to_string();
    assert!(msg.contains("small cap"), "{msg}");
    let cal = calibrate(
        &d,
        &CalibrateOptions {
            force: true,
            ..opts
        },
    )
    .unwrap();
    assert!(cal.coverage.refusal().is_some());
    // What the refusal protects against: the offset along the cap's axis
    // is poorly determined, and its standard error says so.
    let se = cal.report.std_errors.as_ref().unwrap();
    assert!(se[se.len() - 1] > 10.0 * se[se.len() - 3], "{se:?}");
}

fn auto_choice(truth: &Params, seed: u64) -> (String, Vec<fluxcal::calibrate::select::Candidate>) {
    let d = rotation(truth, 500, 5.0, seed);
    let cal = calibrate(&d, &CalibrateOptions::new(ModelChoice::Auto)).unwrap();
    let sel = cal.selection.unwrap();
    assert_eq!(sel.chosen, cal.report.model.to_string());
    (sel.chosen, sel.candidates)
}

#[test]
fn auto_picks_linear_for_a_linear_sensor() {
    for seed in [1, 2, 3] {
        let (chosen, rows) = auto_choice(&linear_sensor(), seed);
        for c in &rows {
            println!(
                "seed {seed} {:<7} {:>2} rms {:?} cv {:?} se {:?}",
                c.model, c.n_params, c.rms, c.cv_rms, c.cv_std_error
            );
        }
        assert_eq!(chosen, "linear", "seed {seed}");
        assert_eq!(rows.len(), 6);
    }
}

#[test]
fn auto_picks_poly3_for_a_strongly_nonlinear_sensor() {
    for seed in [1, 2, 3] {
        let (chosen, _) = auto_choice(&nonlinear_sensor(), seed);
        assert_eq!(chosen, "poly3", "seed {seed}");
    }
}

// ---- End to end: the binary on files ----

#[test]
fn cli_refuses_planar_data_with_the_reason_and_force_fits_a_cap() {
    let d0 = fresh_dir("quality_planar");
    let mut r = rng(9);
    let csv = d0.join("planar.csv");
    write_csv(
        &csv,
        &synthesize(&linear_sensor(), &planar_fields(400), 1.0, &mut r),
    );
    let out = bin().arg("fit").arg(&csv).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("all 400 samples lie within 0.0° of one plane"),
        "{err}"
    );
    assert!(
        err.contains("rotate the sensor about a second axis"),
        "{err}"
    );
    assert!(err.contains("--force"), "{err}");
    let cap = d0.join("cap.csv");
    write_csv(
        &cap,
        &synthesize(
            &linear_sensor(),
            &cap_fields(300, 20.0, &mut r),
            1.0,
            &mut r,
        ),
    );
    let out = bin().arg("fit").arg(&cap).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("small cap"));
    let out = ok(bin().arg("fit").arg(&cap).args(["--force", "--json"]));
    let v = json(&out);
    assert_eq!(v["coverage"]["level"], "poor");
    assert!(String::from_utf8_lossy(&out.stderr).contains("fitted anyway"));
}

#[test]
fn cli_refuses_fewer_samples_than_parameters() {
    let d0 = fresh_dir("quality_few");
    let csv = d0.join("few.csv");
    write_csv(&csv, &rotation(&linear_sensor(), 15, 1.0, 10));
    let out = bin()
        .arg("fit")
        .arg(&csv)
        .args(["-m", "poly3"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("15 samples are fewer than the 18 parameters"),
        "{err}"
    );
}

#[test]
fn cli_skips_cross_validation_when_the_folds_are_too_small() {
    let d0 = fresh_dir("quality_small");
    let csv = d0.join("ten.csv");
    write_csv(&csv, &rotation(&linear_sensor(), 10, 1.0, 17));
    // By default there is then no cross-validation; asked for, it is
    // skipped with the reason and the fit stands.
    let v = json(&ok(bin().arg("fit").arg(&csv).arg("--json")));
    assert!(v["cv_rms"].is_null());
    let out = ok(bin().arg("fit").arg(&csv).args(["--folds", "5", "--json"]));
    let v = json(&out);
    assert!(v["cv_rms"].is_null());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cross-validation skipped: 5-fold training sets of 8 samples"),
        "{err}"
    );
}

#[test]
fn cli_fit_reports_cv_coverage_and_uncertainty_and_stores_them() {
    let d0 = fresh_dir("quality_fit");
    let mut r = rng(11);
    let csv = d0.join("sym.csv");
    write_csv(
        &csv,
        &synthesize(&nonlinear_sensor(), &turntable(60.0), 30.0, &mut r),
    );
    let cal = d0.join("cal.json");
    let out = ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["-m", "poly3", "--folds", "6", "--seed", "3", "--json", "-o"])
        .arg(&cal));
    let v = json(&out);
    let (rms, cv) = (
        v["rms_after"].as_f64().unwrap(),
        v["cv_rms"].as_f64().unwrap(),
    );
    assert!(cv > rms, "cv {cv} in-sample {rms}");
    assert_eq!(v["cv"]["folds"], 6);
    assert_eq!(v["cv"]["seed"], 3);
    assert_eq!(v["coverage"]["cells"], 48);
    assert!(v["coverage"]["condition"].as_f64().unwrap() > 1.0);
    let corr = v["uncertainty"]["correlation"].as_array().unwrap();
    assert_eq!(corr.len(), 18);
    assert_eq!(corr[4][4], 1.0);
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(file["fit"]["cv"]["rms"].as_f64(), Some(cv));
    assert_eq!(file["fit"]["coverage"]["n"], 36);
    // The file reads back (eval) and the human output shows both RMS.
    ok(bin().arg("eval").arg(&cal).arg(&csv));
    let out = ok(bin().arg("fit").arg(&csv).args(["-m", "poly3"]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("5-fold cross-validated"), "{text}");
    assert!(text.contains("equal-area cells hit"), "{text}");
    assert!(text.contains("Correlations"), "{text}");
}

#[test]
fn cli_auto_prints_the_comparison_table() {
    let d0 = fresh_dir("quality_auto");
    let csv = d0.join("lin.csv");
    write_csv(&csv, &rotation(&linear_sensor(), 400, 5.0, 12));
    let out = ok(bin().arg("fit").arg(&csv).args(["-m", "auto"]));
    let text = String::from_utf8_lossy(&out.stdout);
    for m in [
        "offset",
        "diag",
        "linear",
        "poly1",
        "poly2",
        "poly3",
        "<- chosen",
        "CV RMS",
    ] {
        assert!(text.contains(m), "{m} missing: {text}");
    }
    let v = json(&ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["-m", "auto", "--json"])));
    assert_eq!(v["model"], "linear");
    assert_eq!(v["selection"]["candidates"].as_array().unwrap().len(), 6);
    let out = bin()
        .arg("fit")
        .arg(&csv)
        .args(["-m", "auto", "--folds", "0"])
        .output()
        .unwrap();
    // A usage error: auto needs cross-validation.
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn cli_orders_per_axis() {
    let d0 = fresh_dir("quality_orders");
    let csv = d0.join("d.csv");
    write_csv(&csv, &rotation(&nonlinear_sensor(), 300, 5.0, 13));
    let v = json(&ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["-m", "linear", "--orders", "3,3,1", "--json"])));
    assert_eq!(v["model"], "poly3,3,1");
    assert_eq!(v["n_params"], 4 + 4 + 2 + 6);
    let v = json(&ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["-m", "diag", "--orders", "1,1,1", "--json"])));
    assert_eq!(v["model"], "diag-poly1");
    let out = bin()
        .arg("fit")
        .arg(&csv)
        .args(["-m", "auto", "--orders", "1,1,1"])
        .output()
        .unwrap();
    // Contradictory options: a usage error.
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn cli_robust_lists_rejected_rows_by_line() {
    let d0 = fresh_dir("quality_robust");
    let mut d = rotation(&linear_sensor(), 400, 5.0, 14);
    let bad = [3usize, 100, 101, 399];
    for &i in &bad {
        d.f[i] += 500.0;
    }
    let csv = d0.join("outliers.csv");
    write_csv(&csv, &d);
    let v = json(&ok(bin().arg("fit").arg(&csv).args([
        "--robust",
        "huber",
        "--reject-sigma",
        "5",
        "--json",
    ])));
    let mut lines: Vec<u64> = v["robust"]["rejected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["line"].as_u64().unwrap())
        .collect();
    lines.sort();
    // Line = index + 2 (the header is line 1).
    assert_eq!(lines, bad.map(|i| i as u64 + 2));
    assert_eq!(v["n_fitted"], 400 - bad.len());
    assert!(v["rms_after"].as_f64().unwrap() < 6.0);
    let text = String::from_utf8_lossy(
        &ok(bin().arg("fit").arg(&csv).args(["--reject-sigma", "5"])).stdout,
    )
    .to_string();
    assert!(text.contains("rejected      line     103"), "{text}");
    let out = bin()
        .arg("fit")
        .arg(&csv)
        .args(["--reject-sigma=-1"])
        .output()
        .unwrap();
    // An option value the library rejects is a usage error.
    assert_eq!(out.status.code(), Some(2));
}

/// Above 1000 down-weighted samples the list holds the 1000 largest
/// residuals, with the total and the count by weight tenths beside it;
/// the file with these fields reads back (`eval`), and so does one
/// without them (as files were before the cap).
#[test]
fn cli_robust_summary_is_bounded_and_its_files_read() {
    let d0 = fresh_dir("quality_robust_cap");
    let d = rotation(&linear_sensor(), 12_000, 5.0, 15);
    let csv = d0.join("many.csv");
    write_csv(&csv, &d);
    let cal = d0.join("cal.json");
    let v = json(&ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["--robust", "huber", "--json", "-o"])
        .arg(&cal)));
    let r = &v["robust"];
    let listed = r["downweighted"].as_array().unwrap();
    let total = r["downweighted_total"]
        .as_u64()
        .expect("a total beside a cut list");
    // Huber down-weights about 18 % of Gaussian residuals.
    assert!(total > 1500 && total < 3000, "{total}");
    assert_eq!(listed.len(), 1000);
    let hist: Vec<u64> = r["downweighted_by_weight"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect();
    assert_eq!(hist.len(), 10);
    assert_eq!(hist.iter().sum::<u64>(), total);
    let res: Vec<f64> = listed
        .iter()
        .map(|x| x["residual"].as_f64().unwrap().abs())
        .collect();
    assert!(
        res.windows(2).all(|w| w[0] >= w[1]),
        "largest residual first"
    );
    // The rejected list is complete: no total.
    assert!(r.get("rejected_total").is_none());
    let text =
        String::from_utf8_lossy(&ok(bin().arg("fit").arg(&csv).args(["--robust", "huber"])).stdout)
            .to_string();
    assert!(
        text.contains(&format!("{total} samples down-weighted")),
        "{text}"
    );
    assert!(text.contains("1000 listed in --json"), "{text}");
    // The file reads back, and so does one without the new fields (the
    // format before the cap).
    ok(bin().arg("eval").arg(&cal).arg(&csv));
    let mut file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    let rb = file["fit"]["robust"].as_object_mut().unwrap();
    rb.remove("downweighted_total");
    rb.remove("downweighted_by_weight");
    let old = d0.join("old.json");
    std::fs::write(&old, serde_json::to_string(&file).unwrap()).unwrap();
    ok(bin().arg("eval").arg(&old).arg(&csv));
}

#[test]
fn calibration_files_without_the_quality_figures_still_read() {
    let d0 = fresh_dir("quality_oldfile");
    let csv = d0.join("d.csv");
    write_csv(&csv, &rotation(&linear_sensor(), 200, 5.0, 16));
    let cal = d0.join("cal.json");
    ok(bin().arg("fit").arg(&csv).arg("-o").arg(&cal));
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert!(v["fit"]["cv"].is_object() && v["fit"]["coverage"].is_object());
    // A file as the core issue wrote it: no cv, coverage, robust, selection.
    for k in ["cv", "coverage", "robust", "selection"] {
        v["fit"].as_object_mut().unwrap().remove(k);
    }
    let old = d0.join("old.json");
    std::fs::write(&old, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    ok(bin().arg("eval").arg(&old).arg(&csv));
    ok(bin()
        .arg("report")
        .arg(&old)
        .arg(&csv)
        .arg("--out")
        .arg(d0.join("rep")));
}
