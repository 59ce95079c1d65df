//! Numeric helpers at the bottom of the layers: chunked parallel sums over
//! the samples, lanes for the vectorised kernels, and seeded random numbers.

pub mod accumulate;

use rand::rngs::ChaCha8Rng;
use rand::SeedableRng;

/// A seeded random number generator (ChaCha8, reproducible across platforms):
/// every random choice fluxcal makes (CV folds, simulations) starts from one.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// `n` directions spread evenly over the unit sphere: the Fibonacci
/// lattice, `z_j = 1 - (2j + 1)/n`, azimuth `j` times the golden angle.
pub fn fibonacci_directions(n: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|j| {
            let z = 1.0 - (2 * j + 1) as f64 / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let (s, c) = (golden * j as f64).sin_cos();
            [r * c, r * s, z]
        })
        .collect()
}
