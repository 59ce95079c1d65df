//! Per-sample scores of a least-squares problem and the block sums of them
//! that the dependent-residual covariances take from one pass.

use crate::calibrate::problem::lanes::{runs, GroupSink};
use crate::model::Lanes;
use crate::numeric::accumulate::{has_avx, NormalEquations, CHUNK, LANES};
use crate::solve::lm::Problem;

/// Per-sample scores of a least-squares problem, for the dependent-residual
/// covariances.
pub(crate) trait Scores: Problem + Sync {
    /// Number of samples.
    fn samples(&self) -> usize;
    /// For the samples of the ranges `start..end`, in order: appends the
    /// score `w_k r_k ∂r_k/∂p` (`n_params` values each) to `scores` and
    /// `√w_k r_k` to `resid` (basis units; `scores` may be `None` for
    /// residuals only). The model is prepared once for all the ranges.
    fn rows(
        &self,
        p: &[f64],
        ranges: &[(usize, usize)],
        scores: Option<&mut Vec<f64>>,
        resid: &mut Vec<f64>,
    );
    /// The normal equations of the samples `start..end` alone at `p`.
    fn block_normal_equations(&self, p: &[f64], start: usize, end: usize) -> NormalEquations;
    /// Residuals per sample that [`Scores::rows`] appends to `resid`: 1 for
    /// a scalar reference, 3 for a vector one (the components of `ρ_k`).
    fn components(&self) -> usize {
        1
    }
    /// The HAC pass over the samples `start..end` at `p`: the scores
    /// summed over each block of `block` samples and the lag-1 sums of the
    /// residuals ([`ScoreBlocks`]), over only the first `take` samples of
    /// each block when `take < block` (the neighbour pairs then within
    /// those runs). By default from [`Scores::rows`]; the scalar problems
    /// run the lane kernels of their normal equations.
    fn score_blocks(&self, p: &[f64], start: usize, end: usize, bt: (usize, usize)) -> ScoreBlocks {
        score_blocks_by_rows(self, p, start, end, bt)
    }
}

/// What the HAC sandwich takes from one pass over a span of samples for
/// blocks `(block, take)`: the sums over the runs of
/// [`crate::calibrate::problem::lanes::runs`].
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct ScoreBlocks {
    /// The scores summed over each block the span reaches, from block
    /// `base` on (the first and last may be partly outside the span), P
    /// values per block, in pieces of whole blocks: those of the spans
    /// appended before the last ([`ScoreBlocks::append`] moves them here,
    /// it does not copy them into one array), then `sums`.
    pub(crate) earlier: Vec<Vec<f64>>,
    /// The last piece of the block sums.
    pub(crate) sums: Vec<f64>,
    /// The span's samples `start..end`.
    pub(crate) start: usize,
    pub(crate) end: usize,
    /// The block of the first row of the sums: `start / block`.
    pub(crate) base: usize,
    /// `Σ |u_k|²` of the residuals `u_k = √w_k r_k` (3-vectors `ρ_k` for a
    /// vector reference).
    pub(crate) sq: f64,
    /// `Σ u_k·u_{k+1}` over the span's neighbour pairs within runs.
    pub(crate) lag: f64,
    /// `u` of the span's first sample (the components in use; zeros past
    /// them, and when the sample is outside the runs).
    pub(crate) first: [f64; 3],
    /// `u` of the span's last sample, likewise.
    pub(crate) last: [f64; 3],
}

impl ScoreBlocks {
    /// The pieces of the block sums in order (P values per block).
    pub(crate) fn pieces(&self) -> Vec<&[f64]> {
        self.earlier
            .iter()
            .chain(std::iter::once(&self.sums))
            .map(|v| &v[..])
            .filter(|v| !v.is_empty())
            .collect()
    }

    /// Number of values of the block sums (P per block).
    pub(crate) fn len(&self) -> usize {
        self.earlier.iter().map(Vec::len).sum::<usize>() + self.sums.len()
    }

    /// The block sums in one array.
    #[cfg(test)]
    pub(crate) fn flat(&self) -> Vec<f64> {
        self.pieces().concat()
    }

    /// Appends the sums of the span that starts where this one ends (a
    /// single span, without `earlier` pieces; `np` parameters,
    /// `components` residuals per sample, blocks `bt`): a block split
    /// between the spans is summed, and the neighbour pair across them
    /// counted when it lies within a run. Appending to the default
    /// (empty) sums gives `part`.
    pub(crate) fn append(
        &mut self,
        mut part: ScoreBlocks,
        np: usize,
        components: usize,
        bt: (usize, usize),
    ) {
        debug_assert!(part.earlier.is_empty(), "a single span");
        if self.start == self.end {
            *self = part;
            return;
        }
        let rows = self.len() / np;
        if rows > 0 && part.sums.len() >= np && part.base + 1 == self.base + rows {
            let last = match self.sums.is_empty() {
                true => self.earlier.last_mut().expect("rows"),
                false => &mut self.sums,
            };
            let at = last.len() - np;
            for (a, b) in last[at..].iter_mut().zip(&part.sums[..np]) {
                *a += b;
            }
            part.sums.drain(..np);
        }
        if !self.sums.is_empty() {
            self.earlier.push(std::mem::take(&mut self.sums));
        }
        self.sums = std::mem::take(&mut part.sums);
        if crate::calibrate::problem::lanes::pairs_back(part.start, bt) {
            self.lag += (0..components)
                .map(|a| self.last[a] * part.first[a])
                .sum::<f64>();
        }
        self.sq += part.sq;
        self.lag += part.lag;
        self.last = part.last;
        self.end = part.end;
    }
}

/// The standard-error sums a fit formed at its optimum in its own last
/// passes ([`FitReport`]'s `scores`), so that [`attach`] makes no pass of
/// its own for them.
#[derive(Debug, Clone, Default)]
pub(crate) struct FusedSums {
    /// The first HAC pass's sums ([`hac_runs`]).
    pub(crate) hac: Option<ScoreBlocks>,
    /// The HAC sums of every sample of the same blocks, when the first
    /// pass takes only some (what a long bandwidth needs).
    pub(crate) hac_all: Option<ScoreBlocks>,
    /// The normal equations of each of the jackknife's blocks
    /// ([`jackknife_blocks`], bounds `b·N/G`).
    pub(crate) blocks: Option<Vec<NormalEquations>>,
}

/// [`Scores::score_blocks`] from [`Scores::rows`], at most [`CHUNK`]
/// samples per call.
pub(crate) fn score_blocks_by_rows<S: Scores + ?Sized>(
    problem: &S,
    p: &[f64],
    start: usize,
    end: usize,
    bt: (usize, usize),
) -> ScoreBlocks {
    let np = p.len();
    let c = problem.components();
    let block = bt.0;
    let base = start / block;
    let rows = if end > start {
        (end - 1) / block + 1 - base
    } else {
        0
    };
    let mut out = ScoreBlocks {
        sums: vec![0.0; rows * np],
        start,
        end,
        base,
        ..ScoreBlocks::default()
    };
    let (mut sc, mut u) = (Vec::new(), Vec::new());
    let mut prev = [0.0; 3];
    // Runs of samples, cut to at most CHUNK samples per call.
    let mut calls: Vec<Vec<(usize, usize)>> = vec![Vec::new()];
    let mut count = 0;
    for (s, e) in crate::calibrate::problem::lanes::runs(start, end, bt) {
        for sub in (s..e).step_by(CHUNK) {
            let se = (sub + CHUNK).min(e);
            if count + se - sub > CHUNK {
                calls.push(Vec::new());
                count = 0;
            }
            calls.last_mut().expect("a call").push((sub, se));
            count += se - sub;
        }
    }
    let mut last = start;
    for ranges in calls {
        sc.clear();
        u.clear();
        problem.rows(p, &ranges, Some(&mut sc), &mut u);
        let samples = ranges.iter().flat_map(|&(s, e)| s..e);
        for (i, k) in samples.enumerate() {
            if k != last + 1 || !crate::calibrate::problem::lanes::pairs_back(k, bt) {
                prev = [0.0; 3];
            }
            last = k;
            let b = k / block - base;
            for (s, v) in out.sums[b * np..(b + 1) * np]
                .iter_mut()
                .zip(&sc[i * np..(i + 1) * np])
            {
                *s += v;
            }
            let uk = &u[i * c..(i + 1) * c];
            for a in 0..c {
                out.sq += uk[a] * uk[a];
                out.lag += prev[a] * uk[a];
            }
            if k == start {
                out.first[..c].copy_from_slice(uk);
            }
            prev = [0.0; 3];
            prev[..c].copy_from_slice(uk);
        }
    }
    if last + 1 == end {
        out.last = prev;
    }
    out
}

/// A [`Scores`] problem that can be reweighted: the LM-refit oracle of the
/// one-step jackknife in tests.
#[cfg(test)]
pub(crate) trait Reweight: Scores {
    /// The same problem with these per-sample weights.
    fn with_weights<'w>(&self, w: &'w [f64]) -> Box<dyn Scores + 'w>
    where
        Self: 'w;
}

/// A [`Scores`] trait object as a [`Problem`] for the solver.
#[cfg(test)]
pub(crate) struct Dyn<'a>(pub(crate) &'a dyn Scores);

#[cfg(test)]
impl Problem for Dyn<'_> {
    fn n_params(&self) -> usize {
        self.0.n_params()
    }
    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.0.normal_equations(p)
    }
    fn cost(&self, p: &[f64]) -> f64 {
        self.0.cost(p)
    }
}

/// [`ScoreBlocks`] of the samples `start..end` for blocks `(block, take)`,
/// fed groups of [`LANES`] samples in order (any groups that cover the
/// runs; lanes outside the runs or the span are skipped). Each lane keeps
/// its own sums, added in lane order when a block is complete, so the
/// sums depend only on the samples' positions, not on which pass feeds
/// them.
pub(crate) struct BlockSums<const P: usize> {
    /// Parameters (the rows of the lanes that are summed).
    pub(crate) n: usize,
    pub(crate) bt: (usize, usize),
    pub(crate) out: ScoreBlocks,
    /// Per-lane score sums of block `cur`, which ends before sample `next`.
    pub(crate) acc: [Lanes; P],
    pub(crate) cur: usize,
    pub(crate) next: usize,
    pub(crate) sq: Lanes,
    pub(crate) lag: Lanes,
    /// `u` of the previous sample when the next one pairs with it (else
    /// 0), and the sample after the last one summed.
    pub(crate) prev: f64,
    pub(crate) after: usize,
}

impl<const P: usize> BlockSums<P> {
    /// Moves the current block's sums to its row and starts the next block.
    /// Each row is written once, never read first: the pages of a fresh
    /// array are then mapped by their first write, not as the shared zero
    /// page and copied again on the write (whose TLB flush interrupts
    /// every other thread of the pass).
    #[inline(always)]
    pub(crate) fn flush(&mut self) {
        let i = self.cur - self.out.base;
        let row = &mut self.out.sums[i * self.n..(i + 1) * self.n];
        for (s, a) in row.iter_mut().zip(self.acc.iter_mut()) {
            *s = (a[0] + a[1]) + (a[2] + a[3]);
            *a = [0.0; LANES];
        }
        self.cur += 1;
        self.next += self.bt.0;
    }

    /// The rows of the `LANES / B` blocks of `B` samples that a whole group
    /// starting block `cur` fills, from the scores `g · wr` per lane; the
    /// bits of adding the lanes one by one and [`BlockSums::flush`]ing
    /// (a lane's own sum plus zeros).
    #[inline(always)]
    pub(crate) fn small_blocks<const B: usize>(&mut self, g: &[Lanes; P], wr: &Lanes) {
        let n = self.n;
        let at = (self.cur - self.out.base) * n;
        let rows = &mut self.out.sums[at..at + (LANES / B) * n];
        for (i, row) in rows.chunks_exact_mut(n).enumerate() {
            for (s, gj) in row.iter_mut().zip(g) {
                let mut v = 0.0;
                for l in i * B..(i + 1) * B {
                    v += gj[l] * wr[l];
                }
                *s = v;
            }
        }
        self.cur += LANES / B;
        self.next += LANES;
    }
}

impl<const P: usize> GroupSink<P> for BlockSums<P> {
    type Out = ScoreBlocks;

    fn span(n: usize, start: usize, end: usize, bt: (usize, usize)) -> Self {
        let block = bt.0;
        let base = start / block;
        let rows = if end > start {
            (end - 1) / block + 1 - base
        } else {
            0
        };
        BlockSums {
            n,
            bt,
            out: ScoreBlocks {
                sums: vec![0.0; rows * n],
                start,
                end,
                base,
                ..ScoreBlocks::default()
            },
            acc: [[0.0; LANES]; P],
            cur: base,
            next: (base + 1) * block,
            sq: [0.0; LANES],
            lag: [0.0; LANES],
            prev: 0.0,
            after: start,
        }
    }

    #[inline(always)]
    fn add(&mut self, k: usize, g: &[Lanes; P], r: &Lanes, w: &Lanes, used: usize) {
        let (block, take) = self.bt;
        let all = take >= block;
        let start = self.out.start;
        if k >= start {
            while k >= self.next {
                self.flush();
            }
        }
        // Position of lane 0 in block `cur` (when k ≥ start).
        let pos = (k + block).wrapping_sub(self.next);
        if !all && k >= start && pos >= take && k + used <= self.next {
            // The whole group lies past the block's run.
            self.prev = 0.0;
            return;
        }
        let mut wr = [0.0; LANES];
        let mut u = [0.0; LANES];
        for l in 0..LANES {
            wr[l] = w[l] * r[l];
            u[l] = w[l].sqrt() * r[l];
        }
        // A whole group of whole blocks of 1 or 2 samples (N ≤ 2^17).
        let small = all && block < LANES && LANES % block == 0 && used == LANES && pos == 0;
        if k >= start && (small || (k + used <= self.next && (all || pos + used <= take))) {
            // The whole group in one run: of one block, or filling blocks.
            if !all && pos == 0 {
                self.prev = 0.0;
            }
            if k == start {
                self.out.first[0] = u[0];
            }
            let before = [self.prev, u[0], u[1], u[2]];
            for l in 0..LANES {
                self.sq[l] += u[l] * u[l];
                self.lag[l] += before[l] * u[l];
            }
            if small && block == 1 {
                self.small_blocks::<1>(g, &wr);
            } else if small {
                self.small_blocks::<2>(g, &wr);
            } else {
                for j in 0..P {
                    for l in 0..LANES {
                        self.acc[j][l] += g[j][l] * wr[l];
                    }
                }
            }
            self.prev = u[used - 1];
            self.after = k + used;
            return;
        }
        // Lane by lane: the group crosses a block or run boundary.
        for l in 0..used {
            let kk = k + l;
            if kk < start {
                continue;
            }
            while kk >= self.next {
                self.flush();
            }
            let pos = kk + block - self.next;
            if !all && pos >= take {
                self.prev = 0.0;
                continue;
            }
            if !all && pos == 0 {
                self.prev = 0.0;
            }
            if kk == start {
                self.out.first[0] = u[l];
            }
            self.sq[l] += u[l] * u[l];
            self.lag[l] += self.prev * u[l];
            for j in 0..P {
                self.acc[j][l] += g[j][l] * wr[l];
            }
            self.prev = u[l];
            self.after = kk + 1;
        }
    }

    fn finish(mut self) -> ScoreBlocks {
        if self.cur - self.out.base < self.out.sums.len() / self.n {
            self.flush();
        }
        let sum = |a: &Lanes| (a[0] + a[1]) + (a[2] + a[3]);
        self.out.sq = sum(&self.sq);
        self.out.lag = sum(&self.lag);
        if self.after == self.out.end {
            self.out.last[0] = self.prev;
        }
        self.out
    }

    fn join(total: &mut ScoreBlocks, part: ScoreBlocks, n: usize, bt: (usize, usize)) {
        total.append(part, n, 1, bt);
    }
}

/// A problem's lane kernel as the HAC pass runs it: the block sums of a
/// span of samples, fed one lane-aligned group of samples at a time. Each
/// problem implements it once; [`lane_score_blocks`] is the one pass over
/// the groups and its AVX dispatch.
pub(crate) trait LaneScores<const P: usize> {
    /// The sums being formed and the kernel's scratch space.
    type Acc;
    /// The empty sums of the samples `start..end` for blocks `bt`.
    fn begin(&self, start: usize, end: usize, bt: (usize, usize)) -> Self::Acc;
    /// Feeds the lane group of the samples from `at` (lane-aligned; the
    /// samples from `end` on are not in it).
    fn group(&self, acc: &mut Self::Acc, at: usize, end: usize);
    /// The sums of the span.
    fn finish(acc: Self::Acc) -> ScoreBlocks;
}

/// [`ScoreBlocks`] of the samples `start..end` for blocks `bt` from the
/// lane kernel `kernel` with `P` slots, compiled for AVX where the CPU has
/// it.
pub(crate) fn lane_score_blocks<const P: usize, S: LaneScores<P>>(
    kernel: &S,
    start: usize,
    end: usize,
    bt: (usize, usize),
) -> ScoreBlocks {
    if has_avx() {
        // SAFETY: the CPU has AVX (`has_avx`).
        #[cfg(target_arch = "x86_64")]
        unsafe {
            return lane_span_avx::<P, S>(kernel, start, end, bt);
        }
    }
    lane_span::<P, S>(kernel, start, end, bt)
}

/// The pass of [`lane_score_blocks`]: every lane group that reaches the
/// runs of `bt` ([`runs`]), each fed once.
#[inline(always)]
fn lane_span<const P: usize, S: LaneScores<P>>(
    kernel: &S,
    start: usize,
    end: usize,
    bt: (usize, usize),
) -> ScoreBlocks {
    let mut acc = kernel.begin(start, end, bt);
    let mut at = 0;
    for (s, e) in runs(start, end, bt) {
        at = at.max(s - s % LANES);
        while at < e {
            kernel.group(&mut acc, at, end);
            at += LANES;
        }
    }
    S::finish(acc)
}

/// [`lane_span`] compiled for AVX.
///
/// # Safety
/// The CPU must support AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn lane_span_avx<const P: usize, S: LaneScores<P>>(
    kernel: &S,
    start: usize,
    end: usize,
    bt: (usize, usize),
) -> ScoreBlocks {
    lane_span::<P, S>(kernel, start, end, bt)
}
