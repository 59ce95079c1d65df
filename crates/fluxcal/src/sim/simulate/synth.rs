//! Readings synthesised from known parameters in given fields.

use crate::model::Params;
use crate::numeric::SeededRng;
use rand::RngExt;
use rand_distr::{Distribution, Normal, StandardNormal};

pub use crate::numeric::rng;

/// A direction drawn uniformly on the unit sphere (normalised Gaussian).
pub fn random_direction(rng: &mut SeededRng) -> [f64; 3] {
    loop {
        let v: [f64; 3] = [0; 3].map(|_| StandardNormal.sample(rng));
        let n = crate::model::norm(v);
        if n > 1e-9 {
            return v.map(|x| x / n);
        }
    }
}

pub use crate::samples::Samples;

/// Readings of a sensor with parameters `truth` in true fields `b` (the
/// inverse of eq. 7), with Gaussian noise of `noise` (input units, per axis)
/// added to the readings. The reference is `|b|` exactly.
pub fn synthesize(truth: &Params, b: &[[f64; 3]], noise: f64, rng: &mut SeededRng) -> Samples {
    let normal = Normal::new(0.0, noise.max(0.0)).expect("finite standard deviation");
    let mut out = Samples::default();
    for bk in b {
        let Some(m) = truth.invert(*bk) else {
            continue;
        };
        out.m.push(m.map(|x| x + normal.sample(rng)));
        out.f.push(crate::model::norm(*bk));
    }
    out
}

/// `n` fields of magnitude `field` in uniformly random directions.
pub fn random_fields(n: usize, field: f64, rng: &mut SeededRng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| random_direction(rng).map(|x| x * field))
        .collect()
}

/// `n` fields in random directions with magnitudes uniform in `[lo, hi]`
/// (a coil system).
pub fn random_fields_varying(n: usize, lo: f64, hi: f64, rng: &mut SeededRng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let f = rng.random_range(lo..=hi);
            random_direction(rng).map(|x| x * f)
        })
        .collect()
}

/// Readings of `truth` turned into `n` random orientations in a constant
/// field of magnitude `field`, with noise `noise` per axis: [`random_fields`]
/// then [`synthesize`], drawing from `rng` in that order.
pub fn synthesize_random(
    truth: &Params,
    n: usize,
    field: f64,
    noise: f64,
    rng: &mut SeededRng,
) -> Samples {
    let b = random_fields(n, field, rng);
    synthesize(truth, &b, noise, rng)
}
