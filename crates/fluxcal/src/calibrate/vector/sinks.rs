//! What a moment pass collects beside the normal equations: the last
//! stage's figures and standard-error sums, and the HAC block sums.

use crate::calibrate::problem::lanes::GroupSink;
use crate::calibrate::problem::scores::{BlockSums, ScoreBlocks};
use crate::calibrate::vector::moments::{lane, MomentGroup, MomentSink, Moments};
use crate::model::{Lanes, MAX_PARAMS};
use crate::numeric::accumulate::{LaneNormal, NormalEquations, LANES};

/// What a fit's last LM stage asks of its passes besides the normal
/// equations ([`LastStage`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Want<'a> {
    /// The scalar reference, for the RMS figures ([`VectorRms`]).
    pub(crate) f: &'a [f64],
    /// The HAC sandwich's first pass, blocks `(block, take)` of
    /// [`crate::calibrate::uncertainty::method::hac_runs`].
    pub(crate) hac: Option<(usize, usize)>,
    /// With `take < block`: the sums of all samples of every block too,
    /// for a bandwidth too long for the first pass.
    pub(crate) all: bool,
    /// Instead of the HAC sums, only `Σ|ρ_k|²` and `Σ ρ_k·ρ_{k+1}` (over
    /// the neighbours within each chunk), which predict the bandwidth.
    pub(crate) probe: bool,
    /// The jackknife's number of blocks.
    pub(crate) blocks: Option<usize>,
}

/// The context of a last-stage pass at one point (see [`LastChunk`]).
pub(crate) struct LastCtx<'a> {
    pub(crate) f: &'a [f64],
    pub(crate) rot: [[f64; 3]; 3],
    pub(crate) f_scale: f64,
    /// Reading features (the rows of the HAC feature sums).
    pub(crate) l: usize,
    /// Blocks of the HAC first pass, and of the all-sample pass when the
    /// first takes only some samples of each block.
    pub(crate) first: Option<(usize, usize)>,
    pub(crate) all: Option<(usize, usize)>,
    /// See [`Want::probe`].
    pub(crate) probe: bool,
    /// The jackknife's block bounds `b·N/G`, `b = 0..=G` (empty without).
    pub(crate) bounds: Vec<usize>,
}

/// The sums of a last-stage pass (or of one chunk of it).
#[derive(Debug, Default)]
pub(crate) struct LastSums {
    /// Sums of squares of [`VectorProblem::figures`].
    pub(crate) figures: [f64; 4],
    /// The HAC first pass's sums of the features times each component of
    /// `ρ` ([`Moments::scores_of`]).
    pub(crate) first: Option<[ScoreBlocks; 3]>,
    /// Those of every sample of each block, per chunk, when the first pass
    /// takes some.
    pub(crate) all: Vec<[ScoreBlocks; 3]>,
    /// `Σ|ρ_k|²` and `Σ ρ_k·ρ_{k+1}` of [`Want::probe`].
    pub(crate) probe: [f64; 2],
    /// The Gram sums of the jackknife's blocks, by block.
    pub(crate) blocks: Vec<(usize, NormalEquations)>,
}

/// The sink of one chunk of a last-stage pass: the RMS figures' sums per
/// lane, the HAC sums (three [`BlockSums`] each, fed `ρ_a` as the residual
/// and the features as the gradient, so that their rows hold `Σ ρ_a φ_l`)
/// and the jackknife's cuts.
pub(crate) struct LastChunk<'a, const P: usize> {
    pub(crate) figures: [Lanes; 4],
    pub(crate) first: Option<[BlockSums<P>; 3]>,
    pub(crate) all: Option<[BlockSums<P>; 3]>,
    /// [`Want::probe`]'s sums per lane, and `ρ` of the last sample fed.
    pub(crate) probe: Option<([Lanes; 2], [f64; 3])>,
    /// Whether the jackknife's block sums are formed, where the chunk is
    /// cut for them, and the block of its first sample.
    pub(crate) jackknife: bool,
    pub(crate) cuts: Vec<usize>,
    pub(crate) block: usize,
    pub(crate) ctx: std::marker::PhantomData<LastCtx<'a>>,
}

impl<'a, const P: usize> MomentSink<P> for LastChunk<'a, P> {
    type Ctx = LastCtx<'a>;
    type Out = LastSums;

    fn chunk(ctx: &Self::Ctx, start: usize, end: usize) -> Self {
        let sums = |bt: (usize, usize)| [0; 3].map(|_| BlockSums::span(ctx.l, start, end, bt));
        let inside = |b: &usize| *b > start && *b < end;
        LastChunk {
            figures: [[0.0; LANES]; 4],
            first: ctx.first.map(sums),
            all: ctx.all.map(sums),
            probe: ctx.probe.then_some(([[0.0; LANES]; 2], [0.0; 3])),
            jackknife: !ctx.bounds.is_empty(),
            cuts: ctx.bounds.iter().copied().filter(inside).collect(),
            block: ctx
                .bounds
                .partition_point(|&b| b <= start)
                .saturating_sub(1),
            ctx: std::marker::PhantomData,
        }
    }

    #[inline(always)]
    fn cuts(&self) -> &[usize] {
        &self.cuts
    }

    #[inline(always)]
    fn group(&mut self, ctx: &Self::Ctx, k: usize, phi: &[Lanes; P], g: &MomentGroup) {
        // The figures: `R ρ` and `|B'|` per lane (zeros past the samples).
        let (fs, rot, rho, b) = (ctx.f_scale, &ctx.rot, &g.rho, &g.b);
        for (a, sum) in self.figures[..3].iter_mut().enumerate() {
            let r = lane(|l| rot[a][0] * rho[0][l] + rot[a][1] * rho[1][l] + rot[a][2] * rho[2][l]);
            *sum = lane(|l| sum[l] + (r[l] * fs) * (r[l] * fs));
        }
        let mut f = [0.0; LANES];
        f[..g.used].copy_from_slice(&ctx.f[k..k + g.used]);
        let e = lane(|l| {
            (b[0][l] * b[0][l] + b[1][l] * b[1][l] + b[2][l] * b[2][l]).sqrt() * fs - f[l]
        });
        self.figures[3] = lane(|l| self.figures[3][l] + e[l] * e[l]);
        if let Some(([sq, lag], prev)) = &mut self.probe {
            let before = |a: usize| [prev[a], rho[a][0], rho[a][1], rho[a][2]];
            let (b0, b1, b2) = (before(0), before(1), before(2));
            *sq = lane(|l| {
                sq[l] + rho[0][l] * rho[0][l] + rho[1][l] * rho[1][l] + rho[2][l] * rho[2][l]
            });
            *lag = lane(|l| lag[l] + b0[l] * rho[0][l] + b1[l] * rho[1][l] + b2[l] * rho[2][l]);
            *prev = [0, 1, 2].map(|a| rho[a][g.used - 1]);
        }
        for sums in [&mut self.first, &mut self.all].into_iter().flatten() {
            for (a, s) in sums.iter_mut().enumerate() {
                s.add(k, phi, &g.rho[a], &g.w, g.used);
            }
        }
    }

    fn finish(self, gram: &NormalEquations, before: Vec<NormalEquations>) -> LastSums {
        let lanes = |a: &Lanes| a.iter().fold(0.0, |s, v| s + v);
        let finish = |s: [BlockSums<P>; 3]| s.map(GroupSink::finish);
        // Block g's piece of the chunk: the sums up to its end less those
        // up to its start (exact for the first, rounding of the chunk's
        // sums otherwise).
        let mut blocks = Vec::new();
        if self.jackknife {
            let mut prev: Option<&NormalEquations> = None;
            for (i, upto) in before.iter().chain(std::iter::once(gram)).enumerate() {
                let piece = match prev {
                    None => upto.clone(),
                    Some(q) => difference(upto, q),
                };
                blocks.push((self.block + i, piece));
                prev = Some(upto);
            }
        }
        LastSums {
            figures: self.figures.each_ref().map(lanes),
            first: self.first.map(finish),
            all: self.all.map(finish).into_iter().collect(),
            probe: self
                .probe
                .map_or([0.0; 2], |(sums, _)| sums.each_ref().map(lanes)),
            blocks,
        }
    }

    fn join(ctx: &Self::Ctx, total: &mut LastSums, part: LastSums) {
        for (a, b) in total.figures.iter_mut().zip(part.figures) {
            *a += b;
        }
        for (a, b) in total.probe.iter_mut().zip(part.probe) {
            *a += b;
        }
        if let (Some(parts), Some(bt)) = (part.first, ctx.first) {
            let t = total.first.get_or_insert_with(Default::default);
            for (t, p) in t.iter_mut().zip(parts) {
                t.append(p, ctx.l, 1, bt);
            }
        }
        total.all.extend(part.all);
        if ctx.bounds.is_empty() {
            return;
        }
        for (b, piece) in part.blocks {
            match total.blocks.last_mut() {
                Some((last, sums)) if *last == b => sums.merge(piece),
                _ => total.blocks.push((b, piece)),
            }
        }
    }
}

/// What the lane kernel of the HAC pass ([`VectorProblem::score_span`])
/// reads: the features' layout, the score map of the calibration
/// parameters ([`Moments::score_map`]), the rotation, `1/f_scale` and the
/// axes `a_j` of the angles' derivatives.
pub(crate) type ScoreKernel<'a> = (
    &'a Moments,
    &'a [(usize, usize, [f64; 3])],
    &'a [[f64; 3]; 3],
    f64,
    &'a [[f64; 3]; 3],
);

/// Most parameters (calibration and the three angles) of the lane kernel
/// of the HAC pass ([`VectorProblem::score_blocks_moments`]).
pub(crate) const SCORE_SLOTS: usize = MAX_PARAMS + 3;

/// The block sums of the HAC pass over a span of samples, fed the scores
/// and residuals `ρ` of lane groups ([`VectorProblem::score_span`]): the
/// samples of the runs of `bt` within the span are summed into their
/// block's row in sample order (each row written once, when its block
/// ends), with `Σ|ρ_k|²` and `Σ ρ_k·ρ_{k+1}` over the neighbour pairs
/// within runs, as [`ScoreBlocks`] records them.
pub(crate) struct VectorBlocks {
    pub(crate) np: usize,
    pub(crate) bt: (usize, usize),
    pub(crate) out: ScoreBlocks,
    /// The scores summed so far of block `cur`.
    pub(crate) acc: [f64; SCORE_SLOTS],
    pub(crate) cur: usize,
    /// `ρ` of the last sample summed, and the sample after it.
    pub(crate) prev: [f64; 3],
    pub(crate) after: usize,
}

impl VectorBlocks {
    pub(crate) fn new(np: usize, start: usize, end: usize, bt: (usize, usize)) -> VectorBlocks {
        let block = bt.0;
        let base = start / block;
        let rows = if end > start {
            (end - 1) / block + 1 - base
        } else {
            0
        };
        VectorBlocks {
            np,
            bt,
            out: ScoreBlocks {
                sums: vec![0.0; rows * np],
                start,
                end,
                base,
                ..ScoreBlocks::default()
            },
            acc: [0.0; SCORE_SLOTS],
            cur: base,
            prev: [0.0; 3],
            after: usize::MAX,
        }
    }

    /// Writes block `cur`'s sums to its row.
    #[inline(always)]
    pub(crate) fn flush(&mut self) {
        let np = self.np;
        let i = self.cur - self.out.base;
        let row = &mut self.out.sums[i * np..(i + 1) * np];
        row.copy_from_slice(&self.acc[..np]);
        self.acc = [0.0; SCORE_SLOTS];
    }

    /// The lane group of samples from `k` on (`used` of them): scores
    /// `sc[c][l]` and residuals `rho[a][l]`; the lanes before the span's
    /// start or outside the runs are skipped.
    #[inline(always)]
    pub(crate) fn add(
        &mut self,
        k: usize,
        sc: &[Lanes; SCORE_SLOTS],
        rho: &[Lanes; 3],
        used: usize,
    ) {
        let (block, take) = self.bt;
        for l in 0..used {
            let kk = k + l;
            if kk < self.out.start || kk >= self.out.end || (take < block && kk % block >= take) {
                continue;
            }
            let b = kk / block;
            if b != self.cur {
                self.flush();
                self.cur = b;
            }
            for (a, s) in self.acc[..self.np].iter_mut().zip(sc) {
                *a += s[l];
            }
            let u = [rho[0][l], rho[1][l], rho[2][l]];
            self.out.sq += u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
            if kk == self.after && crate::calibrate::problem::lanes::pairs_back(kk, self.bt) {
                let p = self.prev;
                self.out.lag += p[0] * u[0] + p[1] * u[1] + p[2] * u[2];
            }
            if kk == self.out.start {
                self.out.first = u;
            }
            self.prev = u;
            self.after = kk + 1;
        }
    }

    pub(crate) fn finish(mut self) -> ScoreBlocks {
        if self.after != usize::MAX {
            self.flush();
        }
        if self.after == self.out.end {
            self.out.last = self.prev;
        }
        self.out
    }
}

/// `a - b`, entry by entry.
pub(crate) fn difference(a: &NormalEquations, b: &NormalEquations) -> NormalEquations {
    let minus = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(x, y)| x - y).collect();
    NormalEquations {
        n: a.n,
        jtj: minus(&a.jtj, &b.jtj),
        jtr: minus(&a.jtr, &b.jtr),
        ssr: a.ssr - b.ssr,
        count: a.count - b.count,
    }
}

/// The sums `acc` of a chunk's lane groups before the cut `lanes` samples
/// into the groups `a` and `b` (the step that the cut falls in), as
/// [`NormalEquations`]: `acc`'s, and those of the step's samples before the
/// cut.
pub(crate) fn before_cut<const P: usize>(
    acc: &LaneNormal<P>,
    groups: [Option<(&[Lanes; P], &MomentGroup)>; 2],
    lanes: usize,
) -> NormalEquations {
    let mut ne = acc.reduce(P);
    let mut part = LaneNormal::<P>::default();
    for (i, (phi, g)) in groups.into_iter().flatten().enumerate() {
        let used = lanes.saturating_sub(i * LANES).min(g.used);
        if used == 0 {
            continue;
        }
        let (mut phi, mut r, mut w) = (*phi, g.r, g.w);
        for f in phi.iter_mut() {
            f[used..].fill(0.0);
        }
        r[used..].fill(0.0);
        w[used..].fill(0.0);
        part.add(&phi, &r, &w, used);
    }
    ne.merge(part.reduce(P));
    ne
}
