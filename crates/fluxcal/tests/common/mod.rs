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
