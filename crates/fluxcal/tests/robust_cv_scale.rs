//! Robust fits and cross-validation at scale (weight views over the one
//! sample table, warm-started refits) reach the optimum of the exact path
//! (every subset and fold fitted from scratch on a copy), and both work
//! with covariates.

use crate::common;
use fluxcal::calibrate::crossval::{cross_validate, static_score, CvOptions, Split};
use fluxcal::calibrate::fit::{FitOptions, FitReport};
use fluxcal::calibrate::robust::{fit_robust, RobustOptions};
use fluxcal::internals::fit_weighted;
use fluxcal::internals::WARM_START_ABOVE;

use fluxcal::calibrate::select::{calibrate, CalibrateOptions, CvPolicy};
use fluxcal::model::covariate::Covariate;
use fluxcal::sim::simulate::{random_fields, rng, synthesize};
use fluxcal::{ModelChoice, ModelSpec, Params, Samples};

/// A MAG3300-like poly3 sensor: `n` samples in random directions of a
/// 49 000 nT field at 1 nT noise, one in 100 with the reference off by
/// 40–240 nT (a mis-timed proton reading). Returns the samples and the
/// indices of the outliers.
fn contaminated(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>, Vec<usize>) {
    let truth = Params {
        k: [
            vec![0.9668, 2.2e-8, -1.1e-12, 3e-18],
            vec![0.9813, -1.4e-8, 7e-13, -2e-18],
            vec![1.0036, 9e-9, 1.2e-12, 1e-18],
        ],
        alpha_deg: 0.4,
        beta_deg: -0.3,
        gamma_deg: 0.25,
        offset: [-1009.3, 799.2, -829.7],
    };
    let mut r = rng(seed);
    let mut d = synthesize(&truth, &random_fields(n, 49_000.0, &mut r), 1.0, &mut r);
    let bad: Vec<usize> = (0..n).filter(|i| i % 100 == 37).collect();
    for (j, &i) in bad.iter().enumerate() {
        d.f[i] += if j % 2 == 0 { 1.0 } else { -1.0 } * (40.0 + (j % 11) as f64 * 20.0);
    }
    (d.m, d.f, bad)
}

/// Parameters in the order of `param_names`.
fn flat(r: &FitReport) -> Vec<f64> {
    let p = &r.params;
    let mut v: Vec<f64> = p.k.concat();
    v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
    v.extend(p.offset);
    assert_eq!(v.len(), r.param_names.len());
    v
}

/// Largest parameter difference in standard errors of `reference`, and
/// the relative RMS difference.
fn distance(got: &FitReport, reference: &FitReport) -> (f64, f64) {
    let se = reference.std_errors.as_ref().expect("standard errors");
    let (a, b) = (flat(got), flat(reference));
    let worst = (0..a.len())
        .map(|i| (a[i] - b[i]).abs() / se[i])
        .fold(0.0, f64::max);
    let rel = (got.rms_after - reference.rms_after).abs() / reference.rms_after;
    (worst, rel)
}

fn exact(spec: ModelSpec) -> FitOptions {
    FitOptions {
        warm_start: false,
        ..FitOptions::new(spec)
    }
}

/// Above `WARM_START_ABOVE` the robust fit reweights over the whole table
/// and refines the previous optimum; the reference is the exact IRLS
/// (every reweighted fit, and every fit of a rejection subset, from its
/// ellipsoid on a copy). Same optimum: parameters within 1e-3 standard
/// errors, RMS within 1e-9, the same rejected samples.
#[test]
fn robust_fit_at_scale_reaches_the_exact_irls_optimum() {
    let n = WARM_START_ABOVE + 5_011;
    let (m, f, bad) = contaminated(n, 5);
    let spec = ModelSpec::poly(3).unwrap();
    for robust in [
        RobustOptions::default(),
        RobustOptions {
            huber: false,
            reject_sigma: Some(4.0),
            ..RobustOptions::default()
        },
        RobustOptions {
            reject_sigma: Some(4.0),
            ..RobustOptions::default()
        },
    ] {
        let fast = fit_robust(&m, &f, None, &FitOptions::new(spec), &robust).unwrap();
        let reference = fit_robust(&m, &f, None, &exact(spec), &robust).unwrap();
        let (dp, drms) = distance(&fast.report, &reference.report);
        eprintln!(
            "{}: {} vs {} fits, max |dp| {dp:.2e} se, rms rel {drms:.2e}",
            reference.summary.method, fast.summary.fits, reference.summary.fits
        );
        assert!(dp < 1e-3, "{}: {dp} se", reference.summary.method);
        assert!(drms < 1e-9, "{}: rms {drms}", reference.summary.method);
        assert_eq!(fast.report.n, reference.report.n);
        assert_eq!(
            fast.summary.rejected.len(),
            reference.summary.rejected.len()
        );
        let idx = |s: &fluxcal::calibrate::robust::RobustSummary| {
            let mut v: Vec<usize> = s.rejected.iter().map(|x| x.index).collect();
            v.sort();
            v
        };
        assert_eq!(idx(&fast.summary), idx(&reference.summary));
        if robust.reject_sigma.is_some() {
            // The rejected samples are the injected ones (the smallest,
            // 40 nT, is 40 sigma).
            assert_eq!(idx(&fast.summary), bad);
        }
        let dw = (0..n)
            .map(|i| (fast.weight(i) - reference.weight(i)).abs())
            .fold(0.0, f64::max);
        assert!(dw < 1e-3, "weights differ by {dw}");
        // The MAD moves with the optimum (and is selected in f32).
        let ds = (fast.summary.scale - reference.summary.scale).abs() / reference.summary.scale;
        assert!(ds < 1e-4, "scale {ds}");
    }
}

/// Cross-validation folds at scale are the table with weight 0 on the
/// held-out rows, refined from the full fit; the reference fits each
/// fold's copied training rows from scratch. Same CV RMS to 1e-8 and fold
/// RMS to 1e-7, plain and robust: an out-of-sample RMS is not stationary
/// at the training optimum, so it moves to first order with the 1e-4
/// standard errors both fits stop within (measured: 1e-10 and 4e-9).
#[test]
fn cv_folds_at_scale_match_fresh_fits_of_each_fold() {
    let n = WARM_START_ABOVE + 5_011;
    let (m, f, _) = contaminated(n, 9);
    let spec = ModelSpec::poly(3).unwrap();
    let cvo = CvOptions {
        folds: 4,
        seed: 3,
        split: Split::Shuffled,
    };
    for robust in [None, Some(RobustOptions::default())] {
        let options = CalibrateOptions {
            cv: CvPolicy::Folds(cvo),
            robust,
            ..CalibrateOptions::new(ModelChoice::Fixed(spec))
        };
        let cal = calibrate(&Samples::new(m.clone(), f.clone()), &options).unwrap();
        let cv = cal.cv.as_ref().expect("cross-validated");
        let reference = cross_validate(
            &m,
            &cvo,
            cal.kept.as_deref(),
            |fold| {
                let (tm, tf) = fold.training_copy(&m, &f);
                Ok(match &robust {
                    Some(r) => fit_robust(&tm, &tf, None, &exact(spec), r)?.report.params,
                    None => fit_weighted(&tm, &tf, None, &exact(spec))?.params,
                })
            },
            static_score(&m, &f),
        )
        .unwrap();
        let rel = (cv.rms() - reference.rms()).abs() / reference.rms();
        eprintln!(
            "robust {}: cv {} vs {} (rel {rel:.2e})",
            robust.is_some(),
            cv.rms(),
            reference.rms()
        );
        assert!(rel < 1e-8, "cv rms {} vs {}", cv.rms(), reference.rms());
        assert_eq!(cv.scored, reference.scored);
        for (a, b) in cv.fold_rms().iter().zip(reference.fold_rms()) {
            assert!((a - b).abs() / b < 1e-7, "fold rms {a} vs {b}");
        }
        // Out of sample is worse than in sample, by little at this N.
        assert!(cv.rms() > cal.report.rms_after);
    }
}

/// A linear sensor with offsets drifting ±20 nT/K and scale factors ±50
/// ppm/K, `n` readings while the temperature ramps over 40 K, 1 nT noise.
fn ramp(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>, Params, Covariate) {
    let (params, cov) = common::drifting_linear_sensor();
    let (m, f, t) = common::temperature_ramp(&params, &cov, n, seed);
    (m, f, t, params, cov)
}

fn with_temperature(cv: CvPolicy, robust: Option<RobustOptions>) -> CalibrateOptions {
    CalibrateOptions {
        cv,
        robust,
        covariates: vec![common::temperature_spec()],
        ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR))
    }
}

/// Every fitted offset and scale drift within 3 standard errors of the
/// truth.
fn assert_drift_recovered(rep: &FitReport, truth: &Covariate) {
    let c = &rep.drift.as_ref().expect("a drift fit").covariates[0];
    common::assert_drift_recovered(c, truth, 3.0);
}

/// Cross-validation of a fit with covariates: each fold fits the static
/// model and the drift on its training rows and scores the held-out rows
/// with the drift applied. On a 40 K ramp the CV RMS is at the noise
/// (1 nT per axis), where the static model's is tens of nT; held-out
/// blocks of the ramp (temperatures the fold never saw) too.
#[test]
fn cv_with_covariates_recovers_the_drift_at_the_noise() {
    let (m, f, t, _, truth) = ramp(4000, 21);
    for split in [Split::Shuffled, Split::Blocks] {
        let cvo = CvOptions {
            folds: 5,
            seed: 1,
            split,
        };
        let cal = calibrate(
            &common::with_temperature(&m, &f, &t),
            &with_temperature(CvPolicy::Folds(cvo), None),
        )
        .unwrap();
        assert!(cal.cv_note.is_none(), "{:?}", cal.cv_note);
        let cv = cal.cv_rms().expect("cross-validated");
        assert_drift_recovered(&cal.report, &truth);
        let static_cv = calibrate(
            &Samples::new(m.clone(), f.clone()),
            &CalibrateOptions {
                cv: CvPolicy::Folds(cvo),
                ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR))
            },
        )
        .unwrap()
        .cv_rms()
        .unwrap();
        eprintln!(
            "{split:?}: in-sample {:.4} nT, CV {cv:.4} nT, static CV {static_cv:.3} nT",
            cal.report.rms_after
        );
        assert!(cv >= cal.report.rms_after, "{cv} below in-sample");
        assert!(cv < 1.1, "{split:?}: CV RMS {cv}");
        assert!(static_cv > 10.0 * cv, "static {static_cv}");
    }
}

/// Robust fitting with covariates: injected reference errors are rejected
/// (Huber + rejection) or down-weighted (Huber alone) with the drift
/// applied, and the drift is still recovered, where the plain drift fit
/// is pulled off.
#[test]
fn robust_fit_with_covariates_down_weights_injected_outliers() {
    let (m, mut f, t, _, truth) = ramp(4000, 23);
    let bad: Vec<usize> = (0..4000).filter(|i| i % 200 == 11).collect();
    for (j, &i) in bad.iter().enumerate() {
        f[i] += if j % 2 == 0 { 300.0 } else { -500.0 };
    }
    let both = RobustOptions {
        reject_sigma: Some(5.0),
        ..RobustOptions::default()
    };
    let cal = calibrate(
        &common::with_temperature(&m, &f, &t),
        &with_temperature(CvPolicy::Off, Some(both)),
    )
    .unwrap();
    let summary = cal.robust.as_ref().expect("robust summary");
    let mut rejected: Vec<usize> = summary.rejected.iter().map(|x| x.index).collect();
    rejected.sort();
    assert_eq!(rejected, bad);
    assert_eq!(cal.report.n, 4000 - bad.len());
    assert_drift_recovered(&cal.report, &truth);
    assert!(cal.report.rms_after < 1.1, "{}", cal.report.rms_after);
    assert!(
        (summary.scale - 1.0).abs() < 0.15,
        "scale {}",
        summary.scale
    );

    let huber = calibrate(
        &common::with_temperature(&m, &f, &t),
        &with_temperature(CvPolicy::Off, Some(RobustOptions::default())),
    )
    .unwrap();
    assert!(huber.weights.is_some());
    for &i in &bad {
        assert!(
            huber.weight(i) < 0.01,
            "sample {i}: weight {}",
            huber.weight(i)
        );
    }
    assert_drift_recovered(&huber.report, &truth);

    // The plain drift fit is pulled by the outliers: its in-sample RMS is
    // far above the noise.
    let plain = calibrate(
        &common::with_temperature(&m, &f, &t),
        &with_temperature(CvPolicy::Off, None),
    )
    .unwrap();
    assert!(plain.report.rms_after > 10.0, "{}", plain.report.rms_after);

    // Robust and cross-validated together: the folds reweight their
    // training rows, the rejected samples are not scored.
    let (m2, mut f2, t2, _, _) = ramp(4000, 24);
    for &i in &bad {
        f2[i] += 400.0;
    }
    let cvo = CvOptions {
        folds: 4,
        seed: 2,
        split: Split::Shuffled,
    };
    let cal = calibrate(
        &common::with_temperature(&m2, &f2, &t2),
        &with_temperature(CvPolicy::Folds(cvo), Some(both)),
    )
    .unwrap();
    let cv = cal.cv.as_ref().expect("cross-validated");
    assert_eq!(cv.scored, 4000 - bad.len());
    assert!(cal.cv_rms().unwrap() < 1.1, "{:?}", cal.cv_rms());
}
