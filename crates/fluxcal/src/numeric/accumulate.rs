//! Deterministic parallel accumulation over samples.
//!
//! Sums are formed per fixed-size chunk (in parallel with rayon) and the chunk
//! results are combined in chunk order. The chunking does not depend on the
//! number of threads, so every sum is bit-identical from run to run and for
//! any thread count.

use rayon::prelude::*;

/// Samples per chunk. Large enough to amortise the per-chunk work, small
/// enough to balance two to many cores at 10⁴ samples and above.
pub const CHUNK: usize = 2048;

/// Inputs up to this many items are folded on the calling thread.
pub const SEQUENTIAL_MAX: usize = 16_384;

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
    chunked_spans(items, &[(0, items.len())], init, fold, merge)
        .pop()
        .expect("one span")
}

/// [`chunked`] over consecutive spans `(start, end)` of `items`: each span
/// is cut into chunks from its own start, so that no chunk straddles two
/// spans, and each span's chunk results are merged in order into its own
/// accumulator (`fold` gets the index in `items` of the chunk's first
/// item). [`chunked`] is the one span `(0, items.len())`. Small inputs
/// stay on the calling thread: waking the pool costs more than the work.
/// The chunks and their order are the same either way.
pub(crate) fn chunked_spans<T, A, I, F, M>(
    items: &[T],
    spans: &[(usize, usize)],
    init: I,
    fold: F,
    merge: M,
) -> Vec<A>
where
    T: Sync,
    A: Send,
    I: Fn() -> A + Sync,
    F: Fn(&mut A, usize, &[T]) + Sync,
    M: Fn(&mut A, A),
{
    let chunks: Vec<(usize, usize, usize)> = spans
        .iter()
        .enumerate()
        .flat_map(|(i, &(s, e))| {
            (s..e)
                .step_by(CHUNK)
                .map(move |c| (i, c, (c + CHUNK).min(e)))
        })
        .collect();
    let one = |&(_, s, e): &(usize, usize, usize)| {
        let mut acc = init();
        // An interrupted pass skips its chunks: its sums are discarded.
        if !super::interrupted() {
            fold(&mut acc, s, &items[s..e]);
        }
        acc
    };
    let total: usize = spans.iter().map(|&(s, e)| e - s).sum();
    let parts: Vec<A> = if total <= SEQUENTIAL_MAX {
        chunks.iter().map(one).collect()
    } else {
        chunks.par_iter().map(one).collect()
    };
    let mut out: Vec<A> = spans.iter().map(|_| init()).collect();
    for (&(i, _, _), part) in chunks.iter().zip(parts) {
        merge(&mut out[i], part);
    }
    out
}

/// Indices of [`subsample`]: one in each run of `step` consecutive indices
/// of `0..len`, `step` the smallest that keeps at most `at_most`.
///
/// The position within run `b` is `splitmix64(b) mod (run length)`: fixed,
/// so a subsample is the same on every run and machine, but not periodic,
/// so it cannot alias with a period of the data the way every `step`-th
/// sample does (a turntable turning once in `step` samples would give
/// every `step`-th sample the same orientation).
pub fn subsample_indices(len: usize, at_most: usize) -> impl Iterator<Item = usize> {
    let step = len.div_ceil(at_most.max(1)).max(1);
    (0..len.div_ceil(step)).map(move |b| {
        let start = b * step;
        let run = step.min(len - start) as u64;
        start + (splitmix64(b as u64) % run) as usize
    })
}

/// A subsample of at most `at_most` items spanning the whole of `items`
/// (see [`subsample_indices`]), for measures and starts that need far
/// fewer samples than a large input has.
pub fn subsample<T: Copy>(items: &[T], at_most: usize) -> Vec<T> {
    subsample_indices(items.len(), at_most)
        .map(|i| items[i])
        .collect()
}

/// SplitMix64's output function (Steele, Lea & Flood, OOPSLA 2014): a
/// bijective 64-bit mix whose outputs look independent for consecutive
/// inputs.
pub(crate) fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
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
        let g = &g[..n];
        for i in 0..n {
            let gi = g[i] * w;
            self.jtr[i] += gi * r;
            for (a, gj) in self.jtj[i * n + i..(i + 1) * n].iter_mut().zip(&g[i..]) {
                *a += gi * gj;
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

/// Samples processed side by side by [`LaneNormal`]: each lane keeps its own
/// sums, so the update of one group of samples is one vector operation per
/// matrix entry and no sum is reassociated.
pub const LANES: usize = 4;

/// [`NormalEquations`] for a fixed number of parameters `P`, accumulated
/// [`LANES`] samples at a time in separate per-lane sums (upper triangle
/// only). The lanes are combined in lane order by [`LaneNormal::reduce`], so
/// the result depends only on the order of the samples, not on threads.
#[derive(Debug, Clone)]
pub struct LaneNormal<const P: usize> {
    jtj: [[[f64; LANES]; P]; P],
    jtr: [[f64; LANES]; P],
    ssr: [f64; LANES],
    count: usize,
}

impl<const P: usize> Default for LaneNormal<P> {
    fn default() -> Self {
        LaneNormal {
            jtj: [[[0.0; LANES]; P]; P],
            jtr: [[0.0; LANES]; P],
            ssr: [0.0; LANES],
            count: 0,
        }
    }
}

impl<const P: usize> LaneNormal<P> {
    /// Adds `used` (at most [`LANES`]) samples: lane `l` holds gradient
    /// `g[·][l]`, residual `r[l]` and weight `w[l]`. Unused lanes must hold
    /// zeros (they then add exact zeros).
    #[inline(always)]
    pub fn add(&mut self, g: &[[f64; LANES]; P], r: &[f64; LANES], w: &[f64; LANES], used: usize) {
        for i in 0..P {
            let gi = mul(&g[i], w);
            mul_add(&mut self.jtr[i], &gi, r);
            let row = &mut self.jtj[i];
            for j in i..P {
                mul_add(&mut row[j], &gi, &g[j]);
            }
        }
        mul_add(&mut self.ssr, &mul(w, r), r);
        self.count += used;
    }

    /// [`LaneNormal::add`] with explicit AVX instructions, one per entry and
    /// operation. Left alone, the compiler vectorises `add` across matrix
    /// entries with gathers and shuffles instead of across lanes. Separate
    /// multiplies and adds round exactly as `add` does, so both give the
    /// same bits.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    pub unsafe fn add_avx(
        &mut self,
        g: &[[f64; LANES]; P],
        r: &[f64; LANES],
        w: &[f64; LANES],
        used: usize,
    ) {
        use std::arch::x86_64::{
            __m256d, _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_storeu_pd,
        };
        // SAFETY (all blocks below): every pointer is to a [f64; LANES]
        // (4 f64, what a 256-bit load or store reads or writes), and the
        // caller guarantees AVX.
        #[inline(always)]
        unsafe fn acc_mul(acc: &mut [f64; LANES], a: __m256d, b: __m256d) {
            let p = acc.as_mut_ptr();
            _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), _mm256_mul_pd(a, b)));
        }
        let wv = _mm256_loadu_pd(w.as_ptr());
        let rv = _mm256_loadu_pd(r.as_ptr());
        for i in 0..P {
            let gi = _mm256_mul_pd(_mm256_loadu_pd(g[i].as_ptr()), wv);
            acc_mul(&mut self.jtr[i], gi, rv);
            let row = &mut self.jtj[i];
            for j in i..P {
                acc_mul(&mut row[j], gi, _mm256_loadu_pd(g[j].as_ptr()));
            }
        }
        acc_mul(&mut self.ssr, _mm256_mul_pd(wv, rv), rv);
        self.count += used;
    }

    /// Adds group `a` and then, when given, group `b`: with `AVX` by
    /// [`LaneNormal::add2_avx`] (or [`LaneNormal::add_avx`] for `a`
    /// alone), otherwise by [`LaneNormal::add`]; the same bits either way.
    /// The one dispatch of the lane kernels of the scalar, drift and
    /// vector problems.
    ///
    /// # Safety
    /// With `AVX` the CPU must support AVX.
    #[inline(always)]
    pub unsafe fn add_groups<const AVX: bool>(
        &mut self,
        a: LaneGroup<'_, P>,
        b: Option<LaneGroup<'_, P>>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if AVX {
            // SAFETY: the caller guarantees AVX.
            unsafe {
                match b {
                    Some(b) => self.add2_avx(a, b),
                    None => self.add_avx(a.g, a.r, a.w, a.used),
                }
            }
            return;
        }
        self.add(a.g, a.r, a.w, a.used);
        if let Some(b) = b {
            self.add(b.g, b.r, b.w, b.used);
        }
    }

    /// [`LaneNormal::add_avx`] of two groups of samples, `a` then `b`, with
    /// one load and one store of each sum for both: every sum still adds
    /// `a`'s product and then `b`'s, so the bits are those of two calls,
    /// but the loads and stores that bound the one-group update are halved.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    pub unsafe fn add2_avx(&mut self, a: LaneGroup<'_, P>, b: LaneGroup<'_, P>) {
        use std::arch::x86_64::{
            __m256d, _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_storeu_pd,
        };
        // SAFETY (all blocks below): every pointer is to a [f64; LANES]
        // (4 f64, what a 256-bit load or store reads or writes), and the
        // caller guarantees AVX.
        #[inline(always)]
        unsafe fn acc_mul2(acc: &mut [f64; LANES], a: __m256d, b: __m256d, c: __m256d, d: __m256d) {
            let p = acc.as_mut_ptr();
            let s = _mm256_add_pd(_mm256_loadu_pd(p), _mm256_mul_pd(a, b));
            _mm256_storeu_pd(p, _mm256_add_pd(s, _mm256_mul_pd(c, d)));
        }
        let (wa, ra) = (_mm256_loadu_pd(a.w.as_ptr()), _mm256_loadu_pd(a.r.as_ptr()));
        let (wb, rb) = (_mm256_loadu_pd(b.w.as_ptr()), _mm256_loadu_pd(b.r.as_ptr()));
        for i in 0..P {
            let gia = _mm256_mul_pd(_mm256_loadu_pd(a.g[i].as_ptr()), wa);
            let gib = _mm256_mul_pd(_mm256_loadu_pd(b.g[i].as_ptr()), wb);
            acc_mul2(&mut self.jtr[i], gia, ra, gib, rb);
            let row = &mut self.jtj[i];
            for j in i..P {
                acc_mul2(
                    &mut row[j],
                    gia,
                    _mm256_loadu_pd(a.g[j].as_ptr()),
                    gib,
                    _mm256_loadu_pd(b.g[j].as_ptr()),
                );
            }
        }
        acc_mul2(
            &mut self.ssr,
            _mm256_mul_pd(wa, ra),
            ra,
            _mm256_mul_pd(wb, rb),
            rb,
        );
        self.count += a.used + b.used;
    }

    /// The sums of the first `n` (≤ `P`) parameters as [`NormalEquations`]
    /// (upper triangle), lanes added in order.
    pub fn reduce(&self, n: usize) -> NormalEquations {
        assert!(n <= P, "{n} parameters in sums for {P}");
        let lanes = |a: &[f64; LANES]| a.iter().fold(0.0, |s, v| s + v);
        let mut ne = NormalEquations::new(n);
        for i in 0..n {
            ne.jtr[i] = lanes(&self.jtr[i]);
            for j in i..n {
                ne.jtj[i * n + j] = lanes(&self.jtj[i][j]);
            }
        }
        ne.ssr = lanes(&self.ssr);
        ne.count = self.count;
        ne
    }
}

/// One group of [`LANES`] samples for [`LaneNormal::add2_avx`]: gradients
/// `g[·][l]`, residuals, weights (zeros in unused lanes) and how many lanes
/// are samples.
#[derive(Debug, Clone, Copy)]
pub struct LaneGroup<'a, const P: usize> {
    /// Gradient of each parameter, per lane.
    pub g: &'a [[f64; LANES]; P],
    /// Residual per lane.
    pub r: &'a [f64; LANES],
    /// Weight per lane.
    pub w: &'a [f64; LANES],
    /// Lanes that hold samples.
    pub used: usize,
}

/// `a · b` per lane.
#[inline(always)]
fn mul(a: &[f64; LANES], b: &[f64; LANES]) -> [f64; LANES] {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2], a[3] * b[3]]
}

/// `acc += a · b` per lane (a multiply then an add: no fused rounding, so
/// every instruction set gives the same bits).
#[inline(always)]
fn mul_add(acc: &mut [f64; LANES], a: &[f64; LANES], b: &[f64; LANES]) {
    acc[0] += a[0] * b[0];
    acc[1] += a[1] * b[1];
    acc[2] += a[2] * b[2];
    acc[3] += a[3] * b[3];
}

/// Normal equations `Σ w g gᵀ`, `Σ w g r`, `Σ w r²` over `items`, with
/// `row(k, item) = (g, r, w)` for item `k`: chunked as [`chunked`] and
/// [`LANES`] items at a time in a [`LaneNormal`] (AVX where the CPU has it,
/// with the same bits), so the sums are the same for any number of threads.
pub fn lane_normal<T, const P: usize, R>(items: &[T], row: R) -> NormalEquations
where
    T: Sync,
    R: Fn(usize, &T) -> ([f64; P], f64, f64) + Sync,
{
    let avx = has_avx();
    chunked(
        items,
        || NormalEquations::new(P),
        |ne, start, chunk| {
            let mut acc = LaneNormal::<P>::default();
            for (c, group) in chunk.chunks(LANES).enumerate() {
                let mut g = [[0.0; LANES]; P];
                let mut r = [0.0; LANES];
                let mut w = [0.0; LANES];
                for (l, item) in group.iter().enumerate() {
                    let (gk, rk, wk) = row(start + c * LANES + l, item);
                    for j in 0..P {
                        g[j][l] = gk[j];
                    }
                    r[l] = rk;
                    w[l] = wk;
                }
                if avx {
                    // SAFETY: the CPU has AVX (`has_avx`).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        acc.add_avx(&g, &r, &w, group.len())
                    }
                } else {
                    acc.add(&g, &r, &w, group.len());
                }
            }
            *ne = acc.reduce(P);
        },
        NormalEquations::merge,
    )
}

/// Whether the CPU runs the AVX versions of the accumulation kernels
/// ([`LaneNormal::add_avx`]).
pub fn has_avx() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsample_takes_one_index_per_run_and_does_not_alias() {
        for (len, at_most) in [
            (0, 10),
            (5, 10),
            (10, 10),
            (11, 10),
            (60_011, 10_000),
            (99, 7),
        ] {
            let idx: Vec<usize> = subsample_indices(len, at_most).collect();
            let step = len.div_ceil(at_most).max(1);
            assert_eq!(idx.len(), len.div_ceil(step), "{len} / {at_most}");
            assert!(idx.len() <= at_most);
            for (b, &i) in idx.iter().enumerate() {
                assert!(
                    i >= b * step && i < ((b + 1) * step).min(len),
                    "{len}: {b} -> {i}"
                );
            }
        }
        // A period equal to the step: every step-th item would be one value.
        let step = 16;
        let items: Vec<usize> = (0..16 * 1000).map(|i| i % step).collect();
        let sub = subsample(&items, 1000);
        let mut seen = [false; 16];
        sub.iter().for_each(|&v| seen[v] = true);
        assert!(seen.iter().all(|&s| s), "{sub:?}");
        assert_eq!(sub, subsample(&items, 1000));
    }

    fn rows(n: usize) -> Vec<([f64; 7], f64, f64)> {
        (0..n)
            .map(|k| {
                let x = k as f64 * 0.37;
                let g = [0, 1, 2, 3, 4, 5, 6].map(|j| (x + j as f64).sin() * (1.0 + j as f64));
                (g, x.cos() * 3.0, 0.5 + (k % 4) as f64)
            })
            .collect()
    }

    /// The lane sums equal the one-at-a-time sums to rounding, and the AVX
    /// and portable lane updates give the same bits.
    #[test]
    fn lane_sums_match_plain_sums() {
        let data = rows(CHUNK + 7);
        let fast = lane_normal::<_, 7, _>(&data, |_, (g, r, w)| (*g, *r, *w));
        let mut slow = NormalEquations::new(7);
        for (g, r, w) in &data {
            slow.add(g, *r, *w);
        }
        assert_eq!(fast.count, slow.count);
        for (a, b) in fast
            .jtj
            .iter()
            .zip(&slow.jtj)
            .chain(fast.jtr.iter().zip(&slow.jtr))
        {
            assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
        assert!((fast.ssr - slow.ssr).abs() <= 1e-12 * slow.ssr);

        if has_avx() {
            let (mut plain, mut avx) = (LaneNormal::<7>::default(), LaneNormal::<7>::default());
            for group in data.chunks(LANES) {
                let mut g = [[0.0; LANES]; 7];
                let (mut r, mut w) = ([0.0; LANES], [0.0; LANES]);
                for (l, (gk, rk, wk)) in group.iter().enumerate() {
                    for j in 0..7 {
                        g[j][l] = gk[j];
                    }
                    r[l] = *rk;
                    w[l] = *wk;
                }
                plain.add(&g, &r, &w, group.len());
                // SAFETY: has_avx() was checked.
                unsafe { avx.add_avx(&g, &r, &w, group.len()) };
            }
            assert_eq!(plain.reduce(7), avx.reduce(7));
        }
    }
}
