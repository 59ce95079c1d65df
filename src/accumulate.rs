//! Deterministic parallel accumulation over samples.
//!
//! Sums are formed per fixed-size chunk (in parallel with rayon) and the chunk
//! results are combined in chunk order. The chunking does not depend on the
//! number of threads, so every sum is bit-identical from run to run and for
//! any thread count.

use rayon::prelude::*;

/// Samples per chunk. Large enough to amortise the per-chunk work, small
/// enough to balance two to many cores at 10⁴ samples and above.
pub const CHUNK: usize = 4096;

/// Folds `items` chunk by chunk with `fold` (starting from `init()` for each
/// chunk, passing the index of the chunk's first item) and merges the chunk
/// results in order with `merge`.
pub fn chunked<T, A, I, F, M>(items: &[T], init: I, fold: F, merge: M) -> A
where
    T: Sync,
    A: Send,
    I: Fn() -> A + Sync,
    F: Fn(&mut A, usize, &[T]) + Sync,
    M: Fn(&mut A, A),
{
    let parts: Vec<A> = items
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, chunk)| {
            let mut acc = init();
            fold(&mut acc, c * CHUNK, chunk);
            acc
        })
        .collect();
    let mut total = init();
    for part in parts {
        merge(&mut total, part);
    }
    total
}

/// Normal equations of a weighted least-squares problem, `JᵀWJ`, `JᵀWr` and
/// `Σ w r²`, accumulated one sample at a time; only the upper triangle of
/// `JᵀWJ` is formed until [`NormalEquations::symmetrize`].
#[derive(Debug, Clone, PartialEq)]
pub struct NormalEquations {
    /// Number of parameters.
    pub n: usize,
    /// `JᵀWJ`, row-major n × n.
    pub jtj: Vec<f64>,
    /// `JᵀWr`.
    pub jtr: Vec<f64>,
    /// `Σ w r²`.
    pub ssr: f64,
    /// Number of samples added.
    pub count: usize,
}

impl NormalEquations {
    /// Empty sums for `n` parameters.
    pub fn new(n: usize) -> Self {
        NormalEquations {
            n,
            jtj: vec![0.0; n * n],
            jtr: vec![0.0; n],
            ssr: 0.0,
            count: 0,
        }
    }

    /// Adds one sample with gradient `g`, residual `r` and weight `w`.
    #[inline]
    pub fn add(&mut self, g: &[f64], r: f64, w: f64) {
        let n = self.n;
        for i in 0..n {
            let gi = g[i] * w;
            self.jtr[i] += gi * r;
            let row = &mut self.jtj[i * n..(i + 1) * n];
            for j in i..n {
                row[j] += gi * g[j];
            }
        }
        self.ssr += w * r * r;
        self.count += 1;
    }

    /// Adds another set of sums.
    pub fn merge(&mut self, other: NormalEquations) {
        for (a, b) in self.jtj.iter_mut().zip(other.jtj) {
            *a += b;
        }
        for (a, b) in self.jtr.iter_mut().zip(other.jtr) {
            *a += b;
        }
        self.ssr += other.ssr;
        self.count += other.count;
    }

    /// Copies the upper triangle of `JᵀWJ` to the lower one.
    pub fn symmetrize(&mut self) {
        let n = self.n;
        for i in 0..n {
            for j in 0..i {
                self.jtj[i * n + j] = self.jtj[j * n + i];
            }
        }
    }
}
