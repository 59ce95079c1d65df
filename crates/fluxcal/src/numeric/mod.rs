//! Numeric helpers at the bottom of the layers: chunked parallel sums over
//! the samples, lanes for the vectorised kernels, and seeded random numbers.

pub mod accumulate;
mod interrupt;

pub use interrupt::{clear_interrupt, interrupted, request_interrupt};

use rand::rngs::ChaCha8Rng;
use rand::{SeedableRng, TryRng};
use std::convert::Infallible;

/// A seeded random number generator (ChaCha8, reproducible across
/// platforms): every random choice fluxcal makes (CV folds, simulations)
/// starts from one. It is a [`rand::Rng`], so `rand`'s and `rand_distr`'s
/// methods draw from it; the generator inside is not part of the API.
#[derive(Debug)]
pub struct SeededRng(ChaCha8Rng);

impl TryRng for SeededRng {
    type Error = Infallible;
    #[inline]
    fn try_next_u32(&mut self) -> Result<u32, Infallible> {
        self.0.try_next_u32()
    }
    #[inline]
    fn try_next_u64(&mut self) -> Result<u64, Infallible> {
        self.0.try_next_u64()
    }
    #[inline]
    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Infallible> {
        self.0.try_fill_bytes(dst)
    }
}

/// The generator of `seed`: the same seed gives the same numbers.
///
/// ```
/// use rand::RngExt;
///
/// let (mut a, mut b) = (fluxcal::numeric::rng(3), fluxcal::numeric::rng(3));
/// let x: f64 = a.random();
/// assert_eq!(x, b.random::<f64>());
/// ```
pub fn rng(seed: u64) -> SeededRng {
    SeededRng(ChaCha8Rng::seed_from_u64(seed))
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
