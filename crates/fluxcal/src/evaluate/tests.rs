use super::*;
use crate::model::alignment::Alignment;
use crate::model::covariate::{rms_after_drift, DriftGroups};
use crate::model::Params;
use crate::samples::VectorReference;

fn warm_file() -> CalibrationFile {
    let mut p = Params::identity();
    p.offset = [100.0, -50.0, 20.0];
    let mut file = CalibrationFile::from_params(&p, "nT").unwrap();
    file.covariates = Some(vec![Covariate {
        kind: CovariateKind::Temperature,
        column: "T".into(),
        unit: "degC".into(),
        reference: 30.0,
        range: [20.123456789, 40.0],
        coefficients: DriftGroups {
            offset: Some([vec![5.0], vec![-2.0], vec![0.0]]),
            scale: Some([vec![1e-4], vec![0.0], vec![-2e-4]]),
            angles_deg: None,
        },
        std_errors: None,
    }]);
    file
}

fn samples(n: usize) -> (Vec<[f64; 3]>, Vec<f64>, Column) {
    let m: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            let a = k as f64 * 0.7;
            let b = k as f64 * 0.3;
            [
                48_000.0 * a.cos() * b.cos() + 90.0,
                48_000.0 * a.sin() * b.cos() - 40.0,
                48_000.0 * b.sin() + 25.0,
            ]
        })
        .collect();
    let f = vec![48_000.0; n];
    let t = Column {
        name: "T".into(),
        unit: "degC".into(),
        values: (0..n).map(|k| 15.0 + 30.0 * k as f64 / n as f64).collect(),
    };
    (m, f, t)
}

#[test]
fn a_drift_evaluation_matches_the_drift_rms_and_counts_the_clamped_samples() {
    let file = warm_file();
    let (m, f, t) = samples(200);
    let view = SampleView {
        temperature: Some(&t),
        ..SampleView::new(&m, &f)
    };
    let e = evaluate(&file, view, &EvalOptions::default()).unwrap();
    let covs = file.covariates.as_deref().unwrap();
    let (rms, counts) = rms_after_drift(&file.params, covs, (&m, &f), &[&t.values], Outside::Clamp);
    assert!(
        (e.rms_after - rms.unwrap()).abs() <= 1e-9 * rms.unwrap(),
        "{} {rms:?}",
        e.rms_after
    );
    assert_eq!(e.outside_covariates, counts.counts);
    assert!(counts.counts[0] > 0);
    let clamped: Vec<&Finding> = e
        .findings
        .iter()
        .filter(|f| f.kind == FindingKind::OutsideCovariate)
        .collect();
    assert_eq!(clamped.len(), 1, "{:?}", e.findings);
    // The range is rounded, not printed to 17 digits.
    assert!(
        clamped[0].message.contains("20.123 to 40 degC"),
        "{}",
        clamped[0].message
    );
}

#[test]
fn outside_error_names_the_line_and_missing_or_bad_covariates_are_refused() {
    let file = warm_file();
    let (m, f, t) = samples(50);
    let lines: Vec<u64> = (2..52).collect();
    let view = SampleView {
        temperature: Some(&t),
        lines: &lines,
        ..SampleView::new(&m, &f)
    };
    let options = EvalOptions {
        outside: Outside::Error,
        input: Some("run.csv".into()),
        ..EvalOptions::default()
    };
    let err = evaluate(&file, view, &options).unwrap_err().to_string();
    assert!(err.starts_with("run.csv: line 2: "), "{err}");
    assert!(err.contains("`outside=error`"), "{err}");
    // No temperature at all.
    let err = evaluate(&file, SampleView::new(&m, &f), &EvalOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("drifts with temperature"), "{err}");
    // A NaN temperature is named, with its sample.
    let mut bad = t.clone();
    bad.values[7] = f64::NAN;
    let view = SampleView {
        temperature: Some(&bad),
        ..SampleView::new(&m, &f)
    };
    let err = evaluate(&file, view, &EvalOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("'T' is NaN at sample 7"), "{err}");
    // A temperature for a static calibration.
    let plain = CalibrationFile::from_params(&Params::identity(), "nT").unwrap();
    let view = SampleView {
        temperature: Some(&t),
        ..SampleView::new(&m, &f)
    };
    let err = evaluate(&plain, view, &EvalOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no temperature drift"), "{err}");
}

#[test]
fn a_permuted_vector_reference_is_a_finding() {
    let mut file = CalibrationFile::from_params(&Params::identity(), "nT").unwrap();
    file.alignment = Some(Alignment {
        angles_deg: [0.0; 3],
        std_errors_deg: None,
        iid_std_errors_deg: None,
        frame: ["bx", "by", "bz"].map(String::from),
    });
    let (m, f, _) = samples(20);
    let permuted = VectorReference {
        values: m.iter().map(|v| [v[1], v[0], v[2]]).collect(),
        columns: ["by", "bx", "bz"].map(String::from),
    };
    let view = SampleView {
        reference: Some(&permuted),
        ..SampleView::new(&m, &f)
    };
    let e = evaluate(&file, view, &EvalOptions::default()).unwrap();
    assert!(e.vector.as_ref().unwrap().aligned);
    let frame: Vec<&Finding> = e
        .findings
        .iter()
        .filter(|f| f.kind == FindingKind::Frame)
        .collect();
    assert_eq!(frame.len(), 1, "{:?}", e.findings);
    assert!(
        frame[0].message.contains("another order"),
        "{}",
        frame[0].message
    );
    // The fit's own frame: no finding.
    let same = VectorReference {
        columns: ["bx", "by", "bz"].map(String::from),
        ..permuted.clone()
    };
    let view = SampleView {
        reference: Some(&same),
        ..SampleView::new(&m, &f)
    };
    let e = evaluate(&file, view, &EvalOptions::default()).unwrap();
    assert!(e.findings.is_empty(), "{:?}", e.findings);
}

#[test]
fn a_reference_in_another_unit_is_a_finding() {
    let file = CalibrationFile::from_params(&Params::identity(), "nT").unwrap();
    let (m, f, _) = samples(20);
    let options = EvalOptions {
        reference_units: Some("uT".into()),
        ..EvalOptions::default()
    };
    let e = evaluate(&file, SampleView::new(&m, &f), &options).unwrap();
    assert_eq!(e.findings.len(), 1);
    assert_eq!(e.findings[0].kind, FindingKind::ReferenceUnits);
    assert_eq!(e.to_json(&file)["reference_units"], "uT");
}
