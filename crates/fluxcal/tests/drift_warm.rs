//! The warm-started drift fit (`fit_covariates` above `WARM_START_ABOVE`
//! samples: subsample stages, one normal-equations pass and chord steps on
//! all samples) reaches the optimum of the drift stage on all samples from
//! the all-sample static fit (`fit` then `fit_drift`, the path without a
//! warm start), and recovers the drift the sensor was built with.

use crate::common;

use fluxcal::calibrate::fit::{CovariateInput, FitReport};
use fluxcal::internals::{fit_covariates, fit_drift, fit_weighted};
use fluxcal::internals::{WARM_START_ABOVE, WARM_START_SAMPLES};
use fluxcal::model::covariate::{Covariate, CovariateKind, CovariateSpec, DriftTerms};
use fluxcal::sim::simulate::{benchmark_sensor, rng};
use fluxcal::{FitOptions, ModelSpec, Params};

/// The benchmark's poly3 sensor with offsets drifting 15, -12, 18 nT/K and
/// scale factors 40, -30, 20 ppm/K about 20 °C.
fn drifting() -> (Params, Covariate) {
    let cov = common::temperature_drift([15.0, -12.0, 18.0], [40e-6, -30e-6, 20e-6]);
    (benchmark_sensor(), cov)
}

/// `n` random directions of 49 000 nT while the temperature ramps from 0
/// to 40 °C, 1 nT noise per axis.
fn ramp(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
    let (params, cov) = drifting();
    common::temperature_ramp(&params, &cov, n, seed)
}

/// All parameters in the order of `param_names`: the static ones (Table I
/// layout), then the drift coefficients in term order (offsets, scales).
fn flat(r: &FitReport) -> Vec<f64> {
    let p = &r.params;
    let mut v: Vec<f64> = p.k.concat();
    v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
    v.extend(p.offset);
    let c = &r.drift.as_ref().unwrap().covariates[0].coefficients;
    for g in [&c.offset, &c.scale] {
        for axis in g.as_ref().unwrap() {
            v.extend(axis);
        }
    }
    assert_eq!(v.len(), r.param_names.len());
    v
}

#[test]
fn warm_drift_fit_reaches_the_all_sample_optimum() {
    let n = WARM_START_ABOVE + 20_011;
    let (m, f, t) = ramp(n, 21);
    let spec = ModelSpec::poly(3).unwrap();
    let options = FitOptions::new(spec);
    let input = [CovariateInput {
        spec: CovariateSpec {
            kind: CovariateKind::Temperature,
            order: 1,
            terms: DriftTerms::default(),
        },
        column: "temperature",
        unit: "K",
        values: &t,
    }];
    let warm = fit_covariates((&m, &f, None), &input, &options, false).unwrap();
    // The path without a warm start: the continuation on all samples, then
    // LM on all samples from the static optimum (the drift stage as it was
    // before the warm start).
    let exact_options = FitOptions {
        warm_start: false,
        ..options.clone()
    };
    let stat = fit_weighted(&m, &f, None, &exact_options).unwrap();
    let exact = fit_drift((&m, &f, None), &input, stat, &exact_options, false).unwrap();
    let same = fit_covariates((&m, &f, None), &input, &exact_options, false).unwrap();
    assert_eq!(flat(&same), flat(&exact));

    // The warm path ran: subsample stages, then one all-sample stage.
    let sub = n.div_ceil(n.div_ceil(WARM_START_SAMPLES));
    let samples: Vec<usize> = warm.stages.iter().map(|s| s.samples).collect();
    assert_eq!(samples.last(), Some(&n));
    assert!(
        samples[..samples.len() - 1].iter().all(|&s| s == sub),
        "{:?}",
        warm.stages
    );
    assert!(warm.termination.converged(), "{:?}", warm.termination);
    eprintln!(
        "warm: {:?}\nexact: rms {} iterations {}",
        warm.stages, exact.rms_after, exact.iterations
    );

    let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
    assert!(
        rel < 1e-9,
        "rms {} vs {} ({rel:e})",
        warm.rms_after,
        exact.rms_after
    );
    let se = exact.std_errors.as_ref().unwrap();
    let wse = warm.std_errors.as_ref().unwrap();
    let (a, b) = (flat(&warm), flat(&exact));
    let mut worst: f64 = 0.0;
    for (i, name) in exact.param_names.iter().enumerate() {
        let z = (a[i] - b[i]).abs() / se[i];
        worst = worst.max(z);
        assert!(
            z <= 1e-3,
            "{name}: {} vs {} (se {}, {z:e} se)",
            a[i],
            b[i],
            se[i]
        );
        // The standard errors from JᵀJ at the subsample's optimum.
        let rs = (wse[i] - se[i]).abs() / se[i];
        assert!(rs < 1e-3, "{name}: se {} vs {}", wse[i], se[i]);
    }
    eprintln!("largest parameter difference: {worst:e} standard errors; rms rel {rel:e}");
    // The static RMS reported is the static model on all samples at the
    // subsample's static optimum: not below the all-sample static optimum,
    // and within 0.1 % of it.
    let (ws, es) = (
        warm.drift.as_ref().unwrap().static_rms,
        exact.drift.as_ref().unwrap().static_rms,
    );
    assert!(ws >= es * (1.0 - 1e-12) && ws < es * 1.001, "{ws} vs {es}");
    assert!(warm.rms_after < ws);

    // Recovery: every drift coefficient within 3 standard errors of the
    // truth, and the fit at the noise level (1 nT per axis).
    let (_, truth) = drifting();
    let c = &warm.drift.as_ref().unwrap().covariates[0];
    common::assert_drift_recovered(c, &truth, 3.0);
    assert!(warm.rms_after < 1.1, "{}", warm.rms_after);
}

/// Without a real drift the subsample's drift terms fit its noise, so the
/// start of the all-sample stage costs more than the subsample's static
/// optimum; the warm path still runs (no all-sample static stage) and
/// reaches the optimum of the path without a warm start.
#[test]
fn warm_drift_fit_without_a_real_drift_stays_warm() {
    use fluxcal::sim::simulate::synthesize_random;
    let n = WARM_START_ABOVE + 20_011;
    let s = synthesize_random(&benchmark_sensor(), n, 49_000.0, 1.0, &mut rng(31));
    let t: Vec<f64> = (0..n).map(|k| 40.0 * k as f64 / (n - 1) as f64).collect();
    let options = FitOptions::new(ModelSpec::poly(3).unwrap());
    let input = [CovariateInput {
        spec: CovariateSpec {
            kind: CovariateKind::Temperature,
            order: 1,
            terms: DriftTerms::default(),
        },
        column: "temperature",
        unit: "K",
        values: &t,
    }];
    let warm = fit_covariates((&s.m, &s.f, None), &input, &options, true).unwrap();
    let full: Vec<&str> = warm
        .stages
        .iter()
        .filter(|st| st.samples == n)
        .map(|st| st.model.as_str())
        .collect();
    assert_eq!(full, ["poly3+T1"], "{:?}", warm.stages);
    let exact_options = FitOptions {
        warm_start: false,
        ..options.clone()
    };
    let exact = fit_covariates((&s.m, &s.f, None), &input, &exact_options, true).unwrap();
    let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
    assert!(rel < 1e-9, "{} vs {}", warm.rms_after, exact.rms_after);
    let se = exact.std_errors.as_ref().unwrap();
    let (a, b) = (flat(&warm), flat(&exact));
    for (i, name) in exact.param_names.iter().enumerate() {
        assert!(
            (a[i] - b[i]).abs() <= 1e-3 * se[i],
            "{name}: {} vs {} (se {})",
            a[i],
            b[i],
            se[i]
        );
    }
    assert!(warm.rms_after < warm.drift.as_ref().unwrap().static_rms);
}
