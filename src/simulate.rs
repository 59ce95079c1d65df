//! Simulated sensors: readings synthesised from known parameters, for tests,
//! benchmarks and the demo.

use crate::model::Params;
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal, StandardNormal};

/// A seeded random number generator (ChaCha8, reproducible across platforms).
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A direction drawn uniformly on the unit sphere (normalised Gaussian).
pub fn random_direction(rng: &mut ChaCha8Rng) -> [f64; 3] {
    loop {
        let v: [f64; 3] = [0; 3].map(|_| StandardNormal.sample(rng));
        let n = crate::model::norm(v);
        if n > 1e-9 {
            return v.map(|x| x / n);
        }
    }
}

/// Samples of a simulated sensor: raw readings and reference magnitudes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Samples {
    /// Raw readings, input units.
    pub m: Vec<[f64; 3]>,
    /// Reference magnitudes, reference units.
    pub f: Vec<f64>,
}

/// Readings of a sensor with parameters `truth` in true fields `b` (the
/// inverse of eq. 7), with Gaussian noise of `noise` (input units, per axis)
/// added to the readings. The reference is `|b|` exactly.
pub fn synthesize(truth: &Params, b: &[[f64; 3]], noise: f64, rng: &mut ChaCha8Rng) -> Samples {
    let normal = Normal::new(0.0, noise.max(0.0)).expect("finite standard deviation");
    let mut out = Samples::default();
    for bk in b {
        let Some(m) = truth.invert(*bk) else { continue };
        out.m.push(m.map(|x| x + normal.sample(rng)));
        out.f.push(crate::model::norm(*bk));
    }
    out
}

/// `n` fields of magnitude `field` in uniformly random directions.
pub fn random_fields(n: usize, field: f64, rng: &mut ChaCha8Rng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| random_direction(rng).map(|x| x * field))
        .collect()
}

/// `n` fields in random directions with magnitudes uniform in `[lo, hi]`
/// (a coil system).
pub fn random_fields_varying(n: usize, lo: f64, hi: f64, rng: &mut ChaCha8Rng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let f = rng.random_range(lo..=hi);
            random_direction(rng).map(|x| x * f)
        })
        .collect()
}
