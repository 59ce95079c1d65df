//! The last stage of a static vector fit, whose passes also form the
//! figures and standard-error sums, and the problem that reuses them.

use crate::calibrate::problem::scores::{ScoreBlocks, Scores};
use crate::calibrate::vector::moments::Moments;
use crate::calibrate::vector::problem::VectorProblem;
use crate::calibrate::vector::sinks::{LastSums, Want};
use crate::model::alignment::derivative_axes;
use crate::numeric::accumulate::{NormalEquations, CHUNK};
use crate::solve::lm::Problem;

/// A static [`VectorProblem`] for LM whose normal-equations passes also
/// form the sums `want` asks for ([`VectorProblem::moment_pass`]), the
/// same normal equations bit for bit. It keeps those of the pass with the
/// lowest cost, which is LM's current point (LM accepts only steps that
/// lower the cost), so that after the fit they are the sums at the
/// optimum without a pass of their own.
///
/// The HAC sums are formed from the stage's second pass on: LM's first
/// pass is at the stage's start, which is its optimum only when it takes
/// no step (then the sandwich makes its own pass). The first pass sums
/// only the residuals' lag-1 products instead ([`Want::probe`]). Those of
/// all samples of each block (needed when the first pass finds a
/// bandwidth longer than its runs, [`crate::calibrate::uncertainty::method::hac_runs`]) are formed
/// in a pass when the pass before found that bandwidth (close to the
/// optimum the prediction holds; otherwise the sandwich makes that pass
/// itself).
pub(crate) struct LastStage<'a, 'w> {
    pub(crate) problem: VectorProblem<'a>,
    pub(crate) want: Want<'w>,
    /// Passes so far, and whether the next one forms the all-sample HAC
    /// sums.
    pub(crate) passes: std::sync::atomic::AtomicUsize,
    pub(crate) all: std::sync::atomic::AtomicBool,
    /// Cost, point and sums of the cheapest pass so far.
    pub(crate) kept: std::sync::Mutex<Option<(f64, Vec<f64>, LastSums)>>,
}

impl LastStage<'_, '_> {
    /// The sums kept, if they are those at `p`, with what they need to be
    /// read at `p` ([`Fused`]).
    pub(crate) fn into_fused_at(self, p: &[f64]) -> Option<Fused> {
        let kept = self.kept.into_inner().unwrap_or_else(|e| e.into_inner());
        let (_, at, sums) = kept.filter(|(_, at, _)| at == p)?;
        Some(Fused::new(&self.problem, &self.want, at, sums))
    }
}

impl Fused {
    /// The sums `sums` of a pass of `problem` at `at` that `want` asked
    /// for, ready to be read ([`WithFused`]).
    pub(crate) fn new(
        problem: &VectorProblem<'_>,
        want: &Want<'_>,
        at: Vec<f64>,
        sums: LastSums,
    ) -> Fused {
        let nd = problem.n_calibration();
        let moments = Moments::new(
            &problem.model.base,
            &at,
            &derivative_axes([at[nd], at[nd + 1], at[nd + 2]]),
        );
        let count = |ne: &NormalEquations| 3 * ne.count;
        let blocks = sums
            .blocks
            .into_iter()
            .map(|(_, mut m)| {
                let (ssr, count) = (m.ssr, count(&m));
                m.symmetrize();
                moments.assemble(&m, ssr, count)
            })
            .collect();
        let map = moments.score_map();
        let n = at.len();
        Fused {
            figures: sums.figures,
            first: sums.first.map(|s| moments.scores_of(&map, s, n)),
            all: std::sync::Mutex::new(sums.all.into_iter().map(Some).collect()),
            all_bt: want.hac.map(|(b, _)| (b, b)),
            blocks,
            jackknife: want.blocks,
            moments,
            map,
            p: at,
        }
    }
}

impl Problem for LastStage<'_, '_> {
    fn n_params(&self) -> usize {
        self.problem.n_params()
    }

    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        use std::sync::atomic::Ordering::Relaxed;
        let want = match self.passes.fetch_add(1, Relaxed) {
            0 => Want {
                hac: None,
                probe: self.want.hac.is_some(),
                ..self.want
            },
            _ => Want {
                all: self.all.load(Relaxed),
                ..self.want
            },
        };
        let (ne, sums) = self.problem.moment_pass(p, Some(&want));
        if let Some((_, take)) = self.want.hac {
            let [sq, lag] = match &sums.first {
                Some(first) => first
                    .iter()
                    .fold([0.0; 2], |[s, l], c| [s + c.sq, l + c.lag]),
                None => sums.probe,
            };
            let rho = if sq > 0.0 { lag / sq } else { 0.0 };
            let all =
                crate::calibrate::uncertainty::hac::andrews_bandwidth(rho, self.problem.m.len())
                    > take;
            self.all.store(all, Relaxed);
        }
        let mut kept = self.kept.lock().unwrap_or_else(|e| e.into_inner());
        if kept.as_ref().is_none_or(|k| ne.ssr < k.0) {
            *kept = Some((ne.ssr, p.to_vec(), sums));
        }
        ne
    }

    fn cost(&self, p: &[f64]) -> f64 {
        self.problem.cost(p)
    }
}

/// The sums a fit's last pass formed at its optimum `p` ([`LastStage`]).
pub(crate) struct Fused {
    pub(crate) p: Vec<f64>,
    /// Sums of squares of [`VectorProblem::figures`].
    pub(crate) figures: [f64; 4],
    /// The HAC sandwich's first pass ([`crate::calibrate::uncertainty::method::hac_runs`]).
    pub(crate) first: Option<ScoreBlocks>,
    /// The sums of every sample of each block, per chunk, in feature form
    /// (read once each by [`Scores::score_blocks`]), and their blocks.
    pub(crate) all: std::sync::Mutex<Vec<Option<[ScoreBlocks; 3]>>>,
    pub(crate) all_bt: Option<(usize, usize)>,
    /// The normal equations of the jackknife's blocks, and their number.
    pub(crate) blocks: Vec<NormalEquations>,
    pub(crate) jackknife: Option<usize>,
    /// The features' layout at `p` and its score map.
    pub(crate) moments: Moments,
    pub(crate) map: Vec<(usize, usize, [f64; 3])>,
}

/// A [`VectorProblem`] whose block normal equations and HAC block sums at
/// `fused.p` come from the sums of the fit's last pass ([`Fused`]), for
/// [`crate::calibrate::uncertainty::dependent`]: the jackknife and the sandwich's
/// all-sample pass then evaluate no sample of their own.
pub(crate) struct WithFused<'p, 'a> {
    pub(crate) problem: &'p VectorProblem<'a>,
    pub(crate) fused: Fused,
}

impl Problem for WithFused<'_, '_> {
    fn n_params(&self) -> usize {
        self.problem.n_params()
    }
    fn normal_equations(&self, p: &[f64]) -> NormalEquations {
        self.problem.normal_equations(p)
    }
    fn cost(&self, p: &[f64]) -> f64 {
        self.problem.cost(p)
    }
}

impl Scores for WithFused<'_, '_> {
    fn samples(&self) -> usize {
        self.problem.samples()
    }

    fn rows(
        &self,
        p: &[f64],
        ranges: &[(usize, usize)],
        scores: Option<&mut Vec<f64>>,
        resid: &mut Vec<f64>,
    ) {
        self.problem.rows(p, ranges, scores, resid)
    }

    fn block_normal_equations(&self, p: &[f64], start: usize, end: usize) -> NormalEquations {
        let n = self.samples();
        let fused = &self.fused;
        let kept = fused
            .jackknife
            .filter(|&g| p == fused.p && fused.blocks.len() == g);
        if let Some(g) = kept {
            if let Some(b) = (0..g).find(|&b| (b * n / g, (b + 1) * n / g) == (start, end)) {
                return fused.blocks[b].clone();
            }
        }
        self.problem.block_normal_equations(p, start, end)
    }

    fn components(&self) -> usize {
        3
    }

    fn score_blocks(&self, p: &[f64], start: usize, end: usize, bt: (usize, usize)) -> ScoreBlocks {
        let fused = &self.fused;
        let chunk = start / CHUNK;
        if p == fused.p && Some(bt) == fused.all_bt && start % CHUNK == 0 {
            let parts = fused
                .all
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get_mut(chunk)
                .and_then(Option::take);
            if let Some(parts) = parts.filter(|s| (s[0].start, s[0].end) == (start, end)) {
                return fused.moments.scores_of(&fused.map, parts, p.len());
            }
        }
        self.problem.score_blocks(p, start, end, bt)
    }
}
