//! What the lane kernels of every problem share: one unrolled kernel per
//! parameter count, the runs of samples a HAC pass sums, and the sink that
//! the lane groups of a normal-equations pass feed.

use crate::model::Lanes;

/// One `match` arm per parameter count a scalar model can have (4 to
/// [`MAX_PARAMS`]), so that every count runs its unrolled kernel: `$e`
/// with the constant `$k` set to the count.
macro_rules! by_param_count {
    ($n:expr, $k:ident => $e:expr) => {
        by_param_count!(@ $n, $k => $e; 4 6 7 8 9 10 11 12 13 14 15 16 17)
    };
    (@ $n:expr, $k:ident => $e:expr; $($c:literal)*) => {
        match $n {
            $($c => {
                const $k: usize = $c;
                $e
            })*
            _ => {
                const $k: usize = MAX_PARAMS;
                $e
            }
        }
    };
}
pub(crate) use by_param_count;

/// The runs of samples of `start..end` that a HAC pass of blocks `bt =
/// (block, take)` sums (sample indices): all of them when `take ≥ block`,
/// otherwise the first `take` of each block of `block` samples (blocks
/// counted from sample 0).
pub(crate) fn runs(start: usize, end: usize, (block, take): (usize, usize)) -> Vec<(usize, usize)> {
    if take >= block {
        return if start < end {
            vec![(start, end)]
        } else {
            Vec::new()
        };
    }
    (start / block..end.div_ceil(block))
        .map(|j| ((j * block).max(start), (j * block + take).min(end)))
        .filter(|(s, e)| s < e)
        .collect()
}

/// Whether the neighbour pair `(k − 1, k)`, `k > 0`, lies within one run
/// of a HAC pass of blocks `(block, take)` ([`runs`]).
pub(crate) fn pairs_back(k: usize, (block, take): (usize, usize)) -> bool {
    take >= block || (k % block != 0 && k % block < take)
}

/// What a normal-equations pass hands each group of [`LANES`] samples to
/// besides its own sums: nothing (`()`, the plain pass), or the HAC sums
/// ([`BlockSums`]).
pub(crate) trait GroupSink<const P: usize>: Sized {
    /// The sums of a span of samples.
    type Out: Send + Default;
    /// The sink of the samples `start..end` (`n` parameters, blocks `bt`).
    fn span(n: usize, start: usize, end: usize, bt: (usize, usize)) -> Self;
    /// The group of samples from index `k` on: gradients `g`, residuals
    /// `r`, weights `w` (zeros past `used`).
    fn add(&mut self, k: usize, g: &[Lanes; P], r: &Lanes, w: &Lanes, used: usize);
    /// The sums of the span.
    fn finish(self) -> Self::Out;
    /// Appends the sums of the span that follows `total`'s.
    fn join(total: &mut Self::Out, part: Self::Out, n: usize, bt: (usize, usize));
}

impl<const P: usize> GroupSink<P> for () {
    type Out = ();
    #[inline(always)]
    fn span(_: usize, _: usize, _: usize, _: (usize, usize)) -> Self {}
    #[inline(always)]
    fn add(&mut self, _: usize, _: &[Lanes; P], _: &Lanes, _: &Lanes, _: usize) {}
    #[inline(always)]
    fn finish(self) -> Self::Out {}
    #[inline(always)]
    fn join(_: &mut (), _: (), _: usize, _: (usize, usize)) {}
}
