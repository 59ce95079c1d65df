//! Simulated sensors and data shared by the integration tests (the CLI
//! crate's tests include this file too).
#![allow(dead_code)] // each test crate uses a subset

use fluxcal::sim::simulate::{self, Samples};
use fluxcal::Params;
use std::path::Path;

/// The `mag3300` profile's sensor: paper Table I with cubic scale factors
/// strong enough to matter (~2 % across ±50 µT).
pub fn poly3_sensor() -> Params {
    simulate::mag3300_params()
}

/// A linear sensor (paper eq. 2), MAG3300-like sizes: Table I's scale
/// factors, angles of a few tenths of a degree, offsets of ~1000 nT.
pub fn linear_sensor() -> Params {
    Params {
        k: [vec![0.9668], vec![0.9813], vec![1.0036]],
        alpha_deg: 0.4,
        beta_deg: -0.3,
        gamma_deg: 0.25,
        offset: [-1009.3, 799.2, -829.7],
    }
}

/// The linear sensor of the coil-facility tests: scale factors 1.02, 0.97,
/// 1.01, angles of a few tenths of a degree, offsets of hundreds of nT.
pub fn coil_linear_sensor() -> Params {
    Params {
        k: [vec![1.02], vec![0.97], vec![1.01]],
        alpha_deg: 0.3,
        beta_deg: -0.2,
        gamma_deg: 0.4,
        offset: [800.0, -500.0, 300.0],
    }
}

/// A strongly nonlinear sensor: cubic scale factors changing k by ~1 % over
/// ±49 µT (kz1 = 1.5e-7 /nT), Table I's angles (rounded) and offsets.
pub fn nonlinear_sensor() -> Params {
    Params {
        k: [
            vec![0.9668, -4.9e-9, -9.8e-13, 4.1e-17],
            vec![0.9813, 6.9e-9, 4.1e-13, -1.1e-17],
            vec![1.0036, 1.5e-7, 4.5e-13, 2.5e-17],
        ],
        alpha_deg: -0.066,
        beta_deg: -0.017,
        gamma_deg: -0.25,
        offset: [-1009.3, -799.2, -829.7],
    }
}

/// A MEMS magnetometer in raw counts: ~1000 counts per field radius, offsets
/// five times that, angles of a few degrees.
pub fn mems_sensor() -> Params {
    Params {
        k: [vec![1.0 / 1090.0], vec![1.0 / 1020.0], vec![1.0 / 980.0]],
        alpha_deg: 2.0,
        beta_deg: -1.5,
        gamma_deg: 3.0,
        offset: [5400.0, -4800.0, 6100.0],
    }
}

/// `n` readings of `truth` in random orientations in a constant 49 000 nT
/// field with `noise` nT per axis, from a fresh generator seeded `seed`.
pub fn rotation(truth: &Params, n: usize, noise: f64, seed: u64) -> Samples {
    simulate::synthesize_random(truth, n, 49_000.0, noise, &mut simulate::rng(seed))
}

/// The CSV `x,y,z,f` of `data` (full precision), each row ending in `eol`.
pub fn csv_text(data: &Samples, eol: &str) -> String {
    let mut s = format!("x,y,z,f{eol}");
    for (m, f) in data.m.iter().zip(&data.f) {
        s.push_str(&format!("{},{},{},{}{eol}", m[0], m[1], m[2], f));
    }
    s
}

/// Writes `data` to `path` as [`csv_text`] with `\n` line ends.
pub fn write_csv(path: &Path, data: &Samples) {
    std::fs::write(path, csv_text(data, "\n")).unwrap();
}

/// A first-order temperature drift of every group (the default terms).
pub fn temperature_spec() -> fluxcal::model::covariate::CovariateSpec {
    fluxcal::model::covariate::CovariateSpec {
        kind: fluxcal::model::covariate::CovariateKind::Temperature,
        order: 1,
        terms: fluxcal::model::covariate::DriftTerms::default(),
    }
}

/// Samples with a temperature column `temperature` in K.
pub fn with_temperature(m: &[[f64; 3]], f: &[f64], t: &[f64]) -> Samples {
    Samples {
        temperature: Some(fluxcal::samples::Column {
            name: "temperature".into(),
            unit: "K".into(),
            values: t.to_vec(),
        }),
        ..Samples::new(m.to_vec(), f.to_vec())
    }
}

/// A first-order temperature drift about 20 °C of the offsets (nT/K) and
/// scale factors (1/K), column `temperature` in K.
pub fn temperature_drift(
    offset: [f64; 3],
    scale: [f64; 3],
) -> fluxcal::model::covariate::Covariate {
    use fluxcal::model::covariate::{Covariate, CovariateKind, DriftGroups};
    Covariate {
        kind: CovariateKind::Temperature,
        column: "temperature".into(),
        unit: "K".into(),
        reference: 20.0,
        range: [f64::MIN, f64::MAX],
        coefficients: DriftGroups {
            offset: Some(offset.map(|v| vec![v])),
            scale: Some(scale.map(|v| vec![v])),
            angles_deg: None,
        },
        std_errors: None,
    }
}

/// A linear sensor ([`linear_sensor`]) whose offsets drift 20, -20, 15 nT/K
/// and scale factors 50, -50, 30 ppm/K about 20 °C.
pub fn drifting_linear_sensor() -> (Params, fluxcal::model::covariate::Covariate) {
    let cov = temperature_drift([20.0, -20.0, 15.0], [50e-6, -50e-6, 30e-6]);
    (linear_sensor(), cov)
}

/// `n` readings of the sensor `params` with drift `cov` in random
/// directions of a 49 000 nT field while the temperature ramps over 40 K
/// (0 to 40 °C), with 1 nT noise per axis: readings, reference and
/// temperatures.
pub fn temperature_ramp(
    params: &Params,
    cov: &fluxcal::model::covariate::Covariate,
    n: usize,
    seed: u64,
) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
    use fluxcal::model::covariate::params_at;
    let mut r = simulate::rng(seed);
    let b = simulate::random_fields(n, 49_000.0, &mut r);
    let (mut m, mut f, mut t) = (Vec::new(), Vec::new(), Vec::new());
    for (k, bk) in b.iter().enumerate() {
        let temp = 40.0 * k as f64 / (n - 1) as f64;
        let at = params_at(params, std::slice::from_ref(cov), &[temp - cov.reference]);
        let s = simulate::synthesize(&at, &[*bk], 1.0, &mut r);
        m.push(s.m[0]);
        f.push(s.f[0]);
        t.push(temp);
    }
    (m, f, t)
}

/// Checks that the first-order offset and scale drifts of `got` lie within
/// `z_max` of their standard errors of those of `truth`.
pub fn assert_drift_recovered(
    got: &fluxcal::model::covariate::Covariate,
    truth: &fluxcal::model::covariate::Covariate,
    z_max: f64,
) {
    let s = got.std_errors.as_ref().expect("standard errors");
    for (got, want, se) in [
        (
            &got.coefficients.offset,
            &truth.coefficients.offset,
            &s.offset,
        ),
        (&got.coefficients.scale, &truth.coefficients.scale, &s.scale),
    ] {
        let (got, want, se) = (
            got.as_ref().unwrap(),
            want.as_ref().unwrap(),
            se.as_ref().unwrap(),
        );
        for i in 0..3 {
            let z = (got[i][0] - want[i][0]) / se[i][0];
            assert!(
                z.abs() < z_max,
                "axis {i}: {} vs {} (z {z})",
                got[i][0],
                want[i][0]
            );
        }
    }
}
