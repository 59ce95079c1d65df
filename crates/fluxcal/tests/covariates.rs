//! Covariate drifts: recovery of known temperature coefficients on
//! simulated data, and the same optimum as an independent solver.

use crate::common;

use fluxcal::calibrate::select::{calibrate, CalibrateOptions, CvPolicy};
use fluxcal::model::covariate::{params_at, Covariate, Outside};
use fluxcal::sim::simulate::{random_fields, rng, synthesize};
use fluxcal::{ModelChoice, ModelSpec, Params};
use levenberg_marquardt::LevenbergMarquardt;
use nalgebra::DVector;

/// A linear MAG3300-like sensor with offsets drifting ±20 nT/K and scale
/// factors ±50 ppm/K about 20 °C.
fn truth() -> (Params, Covariate) {
    common::drifting_linear_sensor()
}

/// `n` readings in random directions of a 49 000 nT field while the
/// temperature ramps over 40 K (0 to 40 °C), with 1 nT noise per axis.
fn ramp(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
    let (params, cov) = truth();
    common::temperature_ramp(&params, &cov, n, seed)
}

fn options() -> CalibrateOptions {
    CalibrateOptions {
        cv: CvPolicy::Off,
        covariates: vec![common::temperature_spec()],
        ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR))
    }
}

/// The RMS of `|B| - F` of a calibration with covariates on samples.
fn rms_with(params: &Params, covs: &[Covariate], m: &[[f64; 3]], f: &[f64], t: &[f64]) -> f64 {
    let ss: f64 = (0..m.len())
        .map(|k| {
            let (u, _) = covs[0].offset_of(t[k], Outside::Clamp);
            let b = params_at(params, covs, &[u]).apply(m[k]);
            ((b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt() - f[k]).powi(2)
        })
        .sum();
    (ss / (m.len() - 1) as f64).sqrt()
}

#[test]
fn temperature_coefficients_are_recovered_within_three_standard_errors() {
    let (m, f, t) = ramp(4000, 11);
    let cal = calibrate(&common::with_temperature(&m, &f, &t), &options()).unwrap();
    let rep = &cal.report;
    let drift = rep.drift.as_ref().expect("a drift fit");
    let c = &drift.covariates[0];
    let (_, want) = truth();
    let se = c.std_errors.as_ref().unwrap();
    let mut checked = 0;
    for (got, want, se, what) in [
        (
            &c.coefficients.offset,
            &want.coefficients.offset,
            &se.offset,
            "offset",
        ),
        (
            &c.coefficients.scale,
            &want.coefficients.scale,
            &se.scale,
            "scale",
        ),
    ] {
        let (got, want, se) = (
            got.as_ref().unwrap(),
            want.as_ref().unwrap(),
            se.as_ref().unwrap(),
        );
        for i in 0..3 {
            let z = (got[i][0] - want[i][0]) / se[i][0];
            eprintln!(
                "{what} axis {i}: fitted {:.6e} truth {:.6e} se {:.3e} z {z:+.2}",
                got[i][0], want[i][0], se[i][0]
            );
            assert!(
                z.abs() < 3.0,
                "{what} axis {i}: {} vs {} (se {}, z {z})",
                got[i][0],
                want[i][0],
                se[i][0]
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 6);
    // The reference is the median of the ramp (20 °C): the static part is
    // the truth's.
    assert!((c.reference - 20.0).abs() < 0.05, "{}", c.reference);
    // In-sample: the drift stage cannot be worse than the static fit, and
    // it removes the drift (1 nT noise per axis ≈ 1 nT in |B|).
    assert!(rep.rms_after <= drift.static_rms);
    assert!(drift.static_rms > 10.0, "static {}", drift.static_rms);
    assert!(rep.rms_after < 1.1, "{}", rep.rms_after);
    // Holdout: a second ramp of the same sensor at the noise level.
    let (m2, f2, t2) = ramp(4000, 12);
    let holdout = rms_with(&rep.params, &drift.covariates, &m2, &f2, &t2);
    eprintln!(
        "static RMS {:.4} nT, with drift {:.4} nT, holdout {holdout:.4} nT",
        drift.static_rms, rep.rms_after
    );
    assert!(holdout < 1.1, "holdout {holdout}");
}

#[test]
fn covariates_that_cannot_determine_their_terms_are_refused() {
    let (m, f, t) = ramp(2000, 13);
    // A 0.1 K span.
    let narrow: Vec<f64> = t.iter().map(|x| 20.0 + x / 400.0).collect();
    let err = calibrate(&common::with_temperature(&m, &f, &narrow), &options())
        .unwrap_err()
        .to_string();
    assert!(err.contains("spans only"), "{err}");
    let forced = CalibrateOptions {
        force: true,
        ..options()
    };
    assert!(calibrate(&common::with_temperature(&m, &f, &narrow), &forced).is_ok());
    // Temperature changing only while the sensor points one way: constant
    // except for samples of a single orientation.
    let (params, cov) = truth();
    let mut r = rng(14);
    let mut m = m.clone();
    let mut f = f.clone();
    let mut temp = vec![20.0; m.len()];
    let b = [30_000.0, 20_000.0, 32_000.0];
    for k in 0..400 {
        let tk = 20.0 + 40.0 * k as f64 / 399.0;
        let at = params_at(&params, std::slice::from_ref(&cov), &[tk - cov.reference]);
        let s = synthesize(&at, &[b], 1.0, &mut r);
        m.push(s.m[0]);
        f.push(s.f[0]);
        temp.push(tk);
    }
    let err = calibrate(&common::with_temperature(&m, &f, &temp), &options())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("collinear") && err.contains("variance inflation"),
        "{err}"
    );
}

/// An independent model of the linear sensor with linear temperature drift
/// of offsets and scale factors, written from docs/architecture.md §2 and §6, for the
/// `levenberg-marquardt` crate with a finite-difference Jacobian.
struct Oracle<'a> {
    m: &'a [[f64; 3]],
    f: &'a [f64],
    t: &'a [f64],
    t0: f64,
    x: DVector<f64>,
}

impl Oracle<'_> {
    /// x: k0 (3), angles in rad (3), offsets / 1e3 (3), d in nT/K (3),
    /// s in 1e-6/K (3).
    fn residuals_at(&self, x: &DVector<f64>) -> DVector<f64> {
        let (a, b, g) = (x[3], x[4], x[5]);
        DVector::from_iterator(
            self.m.len(),
            (0..self.m.len()).map(|k| {
                let u = self.t[k] - self.t0;
                let v: Vec<f64> = (0..3)
                    .map(|i| {
                        let k0 = x[i] * (1.0 + 1e-6 * x[12 + i] * u);
                        k0 * (self.m[k][i] - 1e3 * x[6 + i] - x[9 + i] * u)
                    })
                    .collect();
                let bx = a.cos() * v[0] + g.cos() * b.sin() * v[1];
                let by = g.cos() * b.cos() * v[1];
                let bz = a.sin() * v[0] + g.sin() * v[1] + v[2];
                (bx * bx + by * by + bz * bz).sqrt() - self.f[k]
            }),
        )
    }
}

least_squares_oracle!(Oracle<'_>, 1e-6);

#[test]
fn drift_fit_reaches_the_optimum_of_an_independent_solver() {
    let (m, f, t) = ramp(600, 15);
    let cal = calibrate(&common::with_temperature(&m, &f, &t), &options()).unwrap();
    let rep = &cal.report;
    let c = &rep.drift.as_ref().unwrap().covariates[0];
    // The oracle starts from a perturbation of the truth, not from our answer.
    let (p, _) = truth();
    let mut x = DVector::zeros(15);
    for i in 0..3 {
        x[i] = p.k[i][0] * 1.01;
        x[6 + i] = (p.offset[i] + 150.0) / 1e3;
    }
    x[3] = p.alpha_deg.to_radians();
    x[4] = p.beta_deg.to_radians();
    x[5] = p.gamma_deg.to_radians();
    let oracle = Oracle {
        m: &m,
        f: &f,
        t: &t,
        t0: c.reference,
        x,
    };
    let (oracle, report) = LevenbergMarquardt::new().with_tol(1e-14).minimize(oracle);
    assert!(
        report.termination.was_successful(),
        "{:?}",
        report.termination
    );
    let r = oracle.residuals_at(&oracle.x);
    let theirs = (r.iter().map(|v| v * v).sum::<f64>() / (m.len() - 1) as f64).sqrt();
    let rel = (rep.rms_after - theirs) / theirs;
    assert!(rel.abs() < 1e-9, "ours {} theirs {theirs}", rep.rms_after);
    let d = c.coefficients.offset.as_ref().unwrap();
    let s = c.coefficients.scale.as_ref().unwrap();
    for i in 0..3 {
        assert!(
            (d[i][0] - oracle.x[9 + i]).abs() < 1e-4,
            "d{i}: {} vs {}",
            d[i][0],
            oracle.x[9 + i]
        );
        assert!(
            (s[i][0] * 1e6 - oracle.x[12 + i]).abs() < 1e-4,
            "s{i}: {} vs {}",
            s[i][0],
            oracle.x[12 + i]
        );
        assert!((rep.params.offset[i] - 1e3 * oracle.x[6 + i]).abs() < 1e-4);
    }
}

/// `auto` with a temperature column chooses the covariate order with the
/// model: first-order drifts on the linear model for a drifting sensor,
/// the static linear model for one that does not drift.
#[test]
fn auto_chooses_the_covariate_order() {
    let (m, f, t) = ramp(3000, 41);
    let o = CalibrateOptions {
        model: ModelChoice::Auto,
        cv: CvPolicy::default(),
        ..options()
    };
    let cal = calibrate(&common::with_temperature(&m, &f, &t), &o).unwrap();
    let sel = cal.selection.as_ref().unwrap();
    assert_eq!(sel.chosen, "linear+T1", "{sel:#?}");
    assert_eq!(cal.report.model, ModelSpec::LINEAR);
    assert!(cal.report.drift.is_some());
    assert!(cal.report.rms_after < 1.2, "{}", cal.report.rms_after);
    // Static and drift candidates, in order of parameter count.
    let names: Vec<&str> = sel.candidates.iter().map(|c| c.model.as_str()).collect();
    assert!(
        names.contains(&"poly3") && names.contains(&"poly3+T1"),
        "{names:?}"
    );
    assert!(sel
        .candidates
        .windows(2)
        .all(|w| w[0].n_params <= w[1].n_params));
    let lin_t1 = sel
        .candidates
        .iter()
        .find(|c| c.model == "linear+T1")
        .unwrap();
    assert_eq!(lin_t1.n_params, 9 + 6);

    // The same sensor without drift: the static model is enough.
    let (params, _) = truth();
    let mut r = rng(42);
    let b = random_fields(3000, 49_000.0, &mut r);
    let s = synthesize(&params, &b, 1.0, &mut r);
    let t: Vec<f64> = (0..3000).map(|k| 40.0 * k as f64 / 2999.0).collect();
    let o = CalibrateOptions {
        model: ModelChoice::Auto,
        cv: CvPolicy::default(),
        ..options()
    };
    let cal = calibrate(&common::with_temperature(&s.m, &s.f, &t), &o).unwrap();
    let sel = cal.selection.as_ref().unwrap();
    assert_eq!(sel.chosen, "linear", "{sel:#?}");
    assert!(cal.report.drift.is_none());
}
