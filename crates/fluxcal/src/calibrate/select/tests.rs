use crate::calibrate::fit::options::FitOptions;
use crate::calibrate::robust::fit_robust;
use crate::calibrate::robust::options::RobustOptions;
use crate::calibrate::select::fitting::{one_se_rule, se_reads_weights};
use crate::calibrate::select::options::ModelChoice;
use crate::calibrate::uncertainty::method::SeMethod;
use crate::model::ModelSpec;

/// `fit_one` builds no full-precision weights when the standard
/// errors do not read them: for `Auto` on independent samples the
/// errors are the same with the weights as without, while the
/// jackknife (which `se_reads_weights` admits) does read them.
#[test]
fn standard_errors_read_the_weights_only_where_se_reads_weights_says() {
    use crate::sim::simulate::{random_fields, rng, synthesize, unit_test_sensor};
    let mut r = rng(5);
    let mut d = synthesize(
        &unit_test_sensor(),
        &random_fields(3000, 49_000.0, &mut r),
        2.0,
        &mut r,
    );
    for i in (0..3000).step_by(97) {
        d.f[i] += 400.0;
    }
    let fo = FitOptions::new(ModelSpec::LINEAR);
    let robust = RobustOptions {
        reject_sigma: Some(5.0),
        ..RobustOptions::default()
    };
    let mut rf = fit_robust(&d.m, &d.f, None, &fo, &robust).unwrap();
    let w = rf.take_exact_weights(&d.m, &d.f);
    assert!(w.contains(&0.0) && w.iter().any(|&x| x > 0.0 && x < 1.0));
    assert!(!crate::calibrate::uncertainty::method::is_time_series(
        &d.m, false
    ));
    let with = |method: SeMethod, weights: Option<&[f64]>| {
        let mut report = rf.report.clone();
        crate::calibrate::uncertainty::attach_static(
            &mut report,
            (&d.m, &d.f, weights),
            method,
            false,
        );
        report
    };
    assert!(!se_reads_weights(SeMethod::Auto, false));
    let (a, b) = (with(SeMethod::Auto, Some(&w)), with(SeMethod::Auto, None));
    assert_eq!(a.std_errors, b.std_errors);
    assert_eq!(a.covariance, b.covariance);
    let (sa, sb) = (a.se.unwrap(), b.se.unwrap());
    assert_eq!(sa.method, sb.method);
    assert_eq!(sa.effective_samples, sb.effective_samples);
    assert!(sa.residual_correlation.is_nan() && sb.residual_correlation.is_nan());
    for m in [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife] {
        assert!(se_reads_weights(m, false));
    }
    assert!(se_reads_weights(SeMethod::Auto, true));
    let (a, b) = (
        with(SeMethod::Jackknife, Some(&w)),
        with(SeMethod::Jackknife, None),
    );
    assert_ne!(a.std_errors, b.std_errors);
}

#[test]
fn one_se_rule_prefers_fewer_parameters_within_the_noise() {
    // poly3 is best, but linear is within its standard error.
    let rows = [
        (6, 50.0, 2.0),
        (9, 10.3, 0.5),
        (12, 10.2, 0.5),
        (18, 10.0, 0.4),
    ];
    assert_eq!(one_se_rule(&rows), Some(1));
    // poly3 clearly better.
    let rows = [(9, 12.0, 0.5), (18, 10.0, 0.4)];
    assert_eq!(one_se_rule(&rows), Some(1));
    assert_eq!(one_se_rule(&[]), None);
}

#[test]
fn model_choice_parses() {
    assert_eq!("auto".parse::<ModelChoice>().unwrap(), ModelChoice::Auto);
    assert_eq!(
        "linear".parse::<ModelChoice>().unwrap(),
        ModelChoice::Fixed(ModelSpec::LINEAR)
    );
    assert!("cubic".parse::<ModelChoice>().is_err());
}
