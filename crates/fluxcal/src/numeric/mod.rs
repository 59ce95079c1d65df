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
