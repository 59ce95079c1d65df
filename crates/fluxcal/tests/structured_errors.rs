//! The library's errors carry fields a program can act on, and name API
//! fields, never command-line flags (those belong to the CLI).

use crate::common;
use common::linear_sensor;
use fluxcal::calibrate::robust::RobustOptions;
use fluxcal::sim::simulate::{rng, synthesize};
use fluxcal::{calibrate, CalibrateOptions, Error, ModelChoice, ModelSpec};

#[test]
fn an_invalid_option_names_its_field() {
    let bad = RobustOptions {
        reject_sigma: Some(-1.0),
        ..RobustOptions::default()
    };
    match bad.validate() {
        Err(Error::InvalidOption { field, message }) => {
            assert_eq!(field, "reject_sigma");
            assert!(message.contains("positive"), "{message}");
            assert!(
                !message.contains("--"),
                "a flag in a library message: {message}"
            );
        }
        other => panic!("expected InvalidOption, got {other:?}"),
    }
    match "poly9".parse::<ModelSpec>() {
        Err(Error::InvalidOption { field, .. }) => assert_eq!(field, "orders"),
        other => panic!("expected InvalidOption, got {other:?}"),
    }
}

#[test]
fn poor_coverage_lists_its_findings_for_the_model() {
    // Every field direction in one plane: the angles are undetermined.
    let b: Vec<[f64; 3]> = (0..400)
        .map(|i| {
            let t = i as f64 * 0.05;
            [49_000.0 * t.cos(), 49_000.0 * t.sin(), 0.0]
        })
        .collect();
    let s = synthesize(&linear_sensor(), &b, 1.0, &mut rng(1));
    let options = CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR));
    match calibrate(&s, &options) {
        Err(e @ Error::PoorCoverage { .. }) => {
            let Error::PoorCoverage { model, findings } = &e else {
                unreachable!()
            };
            assert_eq!(model.as_deref(), Some("linear"));
            assert!(findings.iter().any(|f| f.contains("plane")), "{findings:?}");
            assert!(!e.to_string().contains("--force"), "{e}");
        }
        other => panic!("expected PoorCoverage, got {other:?}"),
    }
}
