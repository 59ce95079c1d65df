//! The central tests of a fit: it recovers the parameters a simulated sensor
//! was built with, and reaches the same optimum as an independent solver
//! (the `levenberg-marquardt` crate, a MINPACK port).

use crate::common;

use common::{linear_sensor, mems_sensor, poly3_sensor, rotation};

use approx::assert_abs_diff_eq;
use fluxcal::sim::simulate::{random_fields_varying, rng, synthesize, synthesize_random};
use fluxcal::{fit, FitOptions, ModelSpec, Params};
use levenberg_marquardt::LevenbergMarquardt;
use nalgebra::DVector;

#[test]
fn poly3_recovers_simulated_truth_constant_reference() {
    let truth = poly3_sensor();
    let mut r = rng(1);
    let data = synthesize_random(&truth, 2000, 49_000.0, 1.0, &mut r);
    let report = fit(&data, &FitOptions::new(ModelSpec::poly(3).unwrap())).unwrap();
    let p = &report.params;
    assert!(report.termination.converged(), "{:?}", report.termination);
    assert_abs_diff_eq!(p.alpha_deg, truth.alpha_deg, epsilon = 0.01);
    assert_abs_diff_eq!(p.beta_deg, truth.beta_deg, epsilon = 0.01);
    assert_abs_diff_eq!(p.gamma_deg, truth.gamma_deg, epsilon = 0.01);
    for i in 0..3 {
        assert_abs_diff_eq!(p.offset[i], truth.offset[i], epsilon = 3.0);
        assert_abs_diff_eq!(p.k[i][0], truth.k[i][0], epsilon = 2e-4);
    }
    // Residual at the noise level: 1 nT per axis projects to ~1 nT in |B|.
    assert!(report.rms_after < 1.1, "rms_after {}", report.rms_after);
    assert!(report.rms_before > 500.0);
    // A second run of the same sensor: out-of-sample RMS at the noise level.
    let fresh = synthesize_random(&truth, 2000, 49_000.0, 1.0, &mut r);
    let rms_new = fluxcal::model::metrics::rms_after(p, &fresh.m, &fresh.f);
    assert!(rms_new < 1.15, "out-of-sample rms {rms_new}");
}

#[test]
fn nested_models_never_raise_in_sample_rms() {
    let truth = poly3_sensor();
    let data = rotation(&truth, 500, 5.0, 2);
    let mut last = f64::INFINITY;
    for name in ["linear", "poly1", "poly2", "poly3"] {
        let rep = fit(&data, &FitOptions::new(name.parse().unwrap())).unwrap();
        assert!(
            rep.rms_after <= last * (1.0 + 1e-12),
            "{name}: {} after {}",
            rep.rms_after,
            last
        );
        last = rep.rms_after;
    }
    // The continuation's stages are themselves non-increasing.
    let rep = fit(&data, &FitOptions::new(ModelSpec::poly(3).unwrap())).unwrap();
    let rms: Vec<f64> = rep.stages.iter().skip(1).map(|s| s.rms).collect();
    assert!(
        rms.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-12)),
        "{rms:?}"
    );
}

#[test]
fn linear_recovers_truth_with_varying_reference() {
    // A coil system: the field magnitude varies from 20 to 80 µT.
    let truth = linear_sensor();
    let mut r = rng(3);
    let data = synthesize(
        &truth,
        &random_fields_varying(1000, 20_000.0, 80_000.0, &mut r),
        1.0,
        &mut r,
    );
    let rep = fit(&data, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
    let p = &rep.params;
    for i in 0..3 {
        assert_abs_diff_eq!(p.k[i][0], truth.k[i][0], epsilon = 1e-5);
        assert_abs_diff_eq!(p.offset[i], truth.offset[i], epsilon = 0.5);
    }
    assert_abs_diff_eq!(p.alpha_deg, truth.alpha_deg, epsilon = 0.005);
    assert_abs_diff_eq!(p.gamma_deg, truth.gamma_deg, epsilon = 0.005);
    assert!(rep.rms_after < 1.1);
}

#[test]
fn mems_counts_with_large_offsets_and_unit_field() {
    // Raw counts: field radius ~1090 counts, offsets five times that, F = 1.
    let truth = mems_sensor();
    let data = synthesize_random(&truth, 800, 1.0, 2.0, &mut rng(4));
    for name in ["linear", "poly3"] {
        let rep = fit(&data, &FitOptions::new(name.parse().unwrap())).unwrap();
        for i in 0..3 {
            assert_abs_diff_eq!(rep.params.offset[i], truth.offset[i], epsilon = 1.0);
        }
        assert_abs_diff_eq!(rep.params.gamma_deg, truth.gamma_deg, epsilon = 0.2);
        assert!(rep.rms_after < 3.0e-3, "{name}: {}", rep.rms_after);
    }
}

/// The 9-parameter problem written independently: paper units, scaled only
/// by fixed constants, Jacobian by central differences.
struct Oracle<'a> {
    m: &'a [[f64; 3]],
    f: &'a [f64],
    orders: usize,
    x: DVector<f64>,
}

impl Oracle<'_> {
    /// Parameter vector: per axis k_0..k_orders (scaled by 50 000^n), then
    /// angles in radians, then offsets in µT.
    fn params(&self, x: &DVector<f64>) -> Params {
        let o = self.orders + 1;
        let k = [0, 1, 2].map(|i| {
            (0..o)
                .map(|n| x[i * o + n] / 50_000f64.powi(n as i32))
                .collect()
        });
        Params {
            k,
            alpha_deg: x[3 * o].to_degrees(),
            beta_deg: x[3 * o + 1].to_degrees(),
            gamma_deg: x[3 * o + 2].to_degrees(),
            offset: [x[3 * o + 3] * 1e3, x[3 * o + 4] * 1e3, x[3 * o + 5] * 1e3],
        }
    }
    fn residuals_at(&self, x: &DVector<f64>) -> DVector<f64> {
        let p = self.params(x);
        DVector::from_iterator(
            self.m.len(),
            self.m
                .iter()
                .zip(self.f)
                .map(|(m, f)| fluxcal::model::norm(p.apply(*m)) - f),
        )
    }
}

least_squares_oracle!(Oracle<'_>, 1e-6);

fn oracle_start(p: &Params, orders: usize) -> DVector<f64> {
    let o = orders + 1;
    let mut x = DVector::zeros(3 * o + 6);
    for i in 0..3 {
        for n in 0..o.min(p.k[i].len()) {
            x[i * o + n] = p.k[i][n] * 50_000f64.powi(n as i32);
        }
    }
    x[3 * o] = p.alpha_deg.to_radians();
    x[3 * o + 1] = p.beta_deg.to_radians();
    x[3 * o + 2] = p.gamma_deg.to_radians();
    for i in 0..3 {
        x[3 * o + 3 + i] = p.offset[i] / 1e3;
    }
    x
}

fn same_optimum_as_minpack(model: &str, orders: usize, seed: u64) {
    let truth = poly3_sensor();
    let data = rotation(&truth, 300, 3.0, seed);
    let ours = fit(&data, &FitOptions::new(model.parse().unwrap())).unwrap();
    // The oracle starts from a perturbation of the truth, not from our answer.
    let mut start = truth.clone();
    start.offset = start.offset.map(|e| e + 150.0);
    start.k.iter_mut().for_each(|k| k[0] *= 1.01);
    let oracle = Oracle {
        m: &data.m,
        f: &data.f,
        orders,
        x: oracle_start(&start, orders),
    };
    let (oracle, report) = LevenbergMarquardt::new().with_tol(1e-14).minimize(oracle);
    assert!(
        report.termination.was_successful(),
        "{:?}",
        report.termination
    );
    let theirs = oracle.params(&oracle.x);
    let rms_theirs = fluxcal::model::metrics::rms_after(&theirs, &data.m, &data.f);
    let rel = (ours.rms_after - rms_theirs) / rms_theirs;
    assert!(
        rel.abs() < 1e-7,
        "{model}: ours {} minpack {}",
        ours.rms_after,
        rms_theirs
    );
    for i in 0..3 {
        assert_abs_diff_eq!(ours.params.offset[i], theirs.offset[i], epsilon = 1e-3);
        assert_abs_diff_eq!(ours.params.k[i][0], theirs.k[i][0], epsilon = 1e-8);
    }
    assert_abs_diff_eq!(ours.params.gamma_deg, theirs.gamma_deg, epsilon = 1e-6);
}

#[test]
fn linear_reaches_the_minpack_optimum() {
    same_optimum_as_minpack("linear", 0, 11);
}

#[test]
fn poly3_reaches_the_minpack_optimum() {
    same_optimum_as_minpack("poly3", 3, 12);
}

#[test]
fn standard_errors_are_reported() {
    let truth = linear_sensor();
    let data = rotation(&truth, 400, 1.0, 5);
    let rep = fit(&data, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
    let se = rep.std_errors.as_ref().unwrap();
    assert_eq!(se.len(), 9);
    assert!(se.iter().all(|s| s.is_finite() && *s > 0.0));
    // Offsets to ~0.1 nT with 400 samples of 1 nT noise.
    assert!(se[6] < 0.5 && se[6] > 0.01, "{se:?}");
    let corr = rep.correlation().unwrap();
    assert_abs_diff_eq!(corr[0], 1.0, epsilon = 1e-12);
}
