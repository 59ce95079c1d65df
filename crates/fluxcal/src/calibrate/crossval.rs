//! Out-of-sample error by k-fold cross-validation.
//!
//! In-sample RMS flatters a richer model: 18 parameters fitted to 36 samples
//! also fit part of the noise. k-fold cross-validation splits the samples
//! into `k` folds of (almost) equal size by a seeded shuffle, fits to all
//! folds but one and evaluates the residual `|B(m_k)| - F_k` (paper eq. 7) on
//! the fold left out. Every sample is predicted exactly once by a calibration
//! that never saw it; the CV RMS is eq. 8 over these out-of-fold residuals.
//!
//! The split depends only on `(N, k, seed)`, so every model compared on the
//! same data sees the same folds, and a run can be repeated exactly.
//!
//! A log sampled at 20–300 Hz is a time series: neighbouring samples share
//! orientation, noise and drift, so a shuffled split puts near-copies of
//! every held-out sample into the training set and the CV RMS comes out
//! barely above the in-sample one. [`Split::Blocks`] holds out contiguous
//! blocks of the file instead, which asks the calibration to predict times
//! it did not see: the rows are cut into `BLOCKS_PER_FOLD`` · k` blocks
//! and block b goes to fold `b mod k`, so each fold's held-out rows come
//! from two separate stretches of the log. With one block a fold, a slow
//! rotation's fold is one whole region of orientations that training never
//! saw, and the CV RMS measures extrapolation rather than the error on more
//! data of the same kind: on the HMC5883L sphere log split into alternate
//! tenths, `auto` then chose linear, 21 % worse on the held-out tenths than
//! poly2, which it chooses with two blocks a fold (`scripts/tenths_check.sh`).
//! By default ([`Split::Auto`]) the split is chosen from the data: blocks
//! when neighbouring readings are strongly correlated
//! ([`neighbour_correlation`] above [`TIME_SERIES_CORRELATION`]), a shuffle
//! otherwise (e.g. one averaged reading per turntable position).

pub use crate::calibrate::uncertainty::method::{neighbour_correlation, TIME_SERIES_CORRELATION};
use crate::error::{Error, Result};
use crate::model::Params;
use rand::seq::SliceRandom;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Default number of folds.
pub const DEFAULT_FOLDS: usize = 5;

/// Contiguous blocks of rows in each fold of [`Split::Blocks`].
pub(crate) const BLOCKS_PER_FOLD: usize = 2;

/// How samples are dealt into folds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// [`Split::Blocks`] for a time series, [`Split::Shuffled`] otherwise,
    /// decided by [`neighbour_correlation`] (a [`CrossValidation`] always
    /// records the split it used, never `Auto`).
    #[default]
    Auto,
    /// A seeded shuffle, dealt round-robin (independent samples, e.g. one
    /// averaged reading per turntable position).
    Shuffled,
    /// Contiguous blocks in file order (time series; the seed is unused).
    Blocks,
}

impl Split {
    /// The split of files written before fluxcal chose it from the data.
    fn legacy() -> Split {
        Split::Shuffled
    }
}

/// The split `split` stands for on readings `m`, and the neighbour
/// correlation it was decided by (`None` when it was given).
pub fn resolve_split(split: Split, m: &[[f64; 3]]) -> (Split, Option<f64>) {
    match split {
        Split::Auto => {
            let rho = neighbour_correlation(m);
            let s = if rho > TIME_SERIES_CORRELATION {
                Split::Blocks
            } else {
                Split::Shuffled
            };
            (s, Some(rho))
        }
        s => (s, None),
    }
}

/// How to cross-validate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CvOptions {
    /// Number of folds, at least 2.
    pub folds: usize,
    /// Seed of the shuffle that assigns samples to folds.
    pub seed: u64,
    /// How samples are dealt into folds.
    pub split: Split,
}

impl Default for CvOptions {
    fn default() -> Self {
        CvOptions {
            folds: DEFAULT_FOLDS,
            seed: 0,
            split: Split::Auto,
        }
    }
}

/// Fold (0-based) of each of `n` samples: a seeded shuffle of the indices,
/// dealt round-robin, so fold sizes differ by at most one.
pub fn assign_folds(n: usize, folds: usize, seed: u64) -> Vec<usize> {
    let ids = fold_of_shuffled(n, folds, seed);
    (0..n).map(|i| ids.get(i)).collect()
}

/// The fold of each sample: one byte a sample for up to 256 folds (10 MB
/// at 10^7 samples instead of 40), four beyond.
#[derive(Debug)]
enum FoldIds {
    /// Up to 256 folds.
    Narrow(Vec<u8>),
    /// More folds.
    Wide(Vec<u32>),
}

impl FoldIds {
    /// The fold of sample `i`.
    #[inline]
    fn get(&self, i: usize) -> usize {
        match self {
            FoldIds::Narrow(v) => usize::from(v[i]),
            FoldIds::Wide(v) => v[i] as usize,
        }
    }

    /// Samples.
    fn len(&self) -> usize {
        match self {
            FoldIds::Narrow(v) => v.len(),
            FoldIds::Wide(v) => v.len(),
        }
    }

    /// `g(fold of i)` for every sample, in parallel.
    fn par_map<T: Send>(&self, g: impl Fn(usize) -> T + Sync + Send) -> Vec<T> {
        match self {
            FoldIds::Narrow(v) => v.par_iter().map(|&j| g(usize::from(j))).collect(),
            FoldIds::Wide(v) => v.par_iter().map(|&j| g(j as usize)).collect(),
        }
    }

    /// The folds `fold(i)` of `n` samples, in the narrowest width that
    /// holds `folds`.
    fn build(n: usize, folds: usize, fold: impl Fn(usize) -> usize + Sync + Send) -> FoldIds {
        if folds <= 256 {
            FoldIds::Narrow((0..n).into_par_iter().map(|i| fold(i) as u8).collect())
        } else {
            FoldIds::Wide((0..n).into_par_iter().map(|i| fold(i) as u32).collect())
        }
    }
}

/// [`assign_folds`] as [`FoldIds`]: the permutation is shuffled in `u32`
/// (the same draws as in `usize`: a shuffle's draws depend only on the
/// length) and scattered into the folds, so at 10^7 samples they take 10
/// MB (50 MB while the permutation exists), not 160.
fn fold_of_shuffled(n: usize, folds: usize, seed: u64) -> FoldIds {
    assert!(n <= u32::MAX as usize, "at most 2^32 - 1 samples");
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.shuffle(&mut crate::numeric::rng(seed));
    let k = folds.max(1);
    fn scatter<T: Copy + Default>(order: &[u32], k: usize, of: impl Fn(usize) -> T) -> Vec<T> {
        let mut fold = vec![T::default(); order.len()];
        for (pos, &i) in order.iter().enumerate() {
            fold[i as usize] = of(pos % k);
        }
        fold
    }
    if k <= 256 {
        FoldIds::Narrow(scatter(&order, k, |j| j as u8))
    } else {
        FoldIds::Wide(scatter(&order, k, |j| j as u32))
    }
}

/// Fold (0-based) of each of `n` samples in contiguous blocks: sample `i` is
/// in block `b = ⌊i B k / n⌋` (`BLOCKS_PER_FOLD` `B`) and in fold `b mod k`,
/// so block sizes differ by at most one.
pub fn assign_blocks(n: usize, folds: usize) -> Vec<usize> {
    (0..n).map(|i| block_fold(i, n, folds)).collect()
}

/// The fold of sample `i` of `n` under [`assign_blocks`].
fn block_fold(i: usize, n: usize, folds: usize) -> usize {
    let k = folds.max(1);
    (i * BLOCKS_PER_FOLD * k / n.max(1)) % k
}

/// One fold of [`cross_validate`]: a view of the sample table, not a copy.
/// Its training rows are those of the other folds.
#[derive(Debug, Clone, Copy)]
pub struct Fold<'a> {
    /// 0-based fold number.
    pub index: usize,
    /// Number of folds.
    pub folds: usize,
    fold_of: &'a FoldIds,
}

impl Fold<'_> {
    /// Whether sample `i` is in the training set of this fold.
    #[inline]
    pub fn is_training(&self, i: usize) -> bool {
        self.fold_of.get(i) != self.index
    }

    /// Samples held out (scored) in this fold.
    pub fn held_out(&self) -> usize {
        (0..self.fold_of.len())
            .filter(|&i| self.fold_of.get(i) == self.index)
            .count()
    }

    /// The training rows' readings and references, copied (for fits of
    /// small data from scratch).
    pub fn training_copy(&self, m: &[[f64; 3]], f: &[f64]) -> (Vec<[f64; 3]>, Vec<f64>) {
        (0..m.len())
            .filter(|&i| self.is_training(i))
            .map(|i| (m[i], f[i]))
            .unzip()
    }

    /// Whether each sample is a training row.
    pub fn training_mask(&self) -> Vec<bool> {
        self.fold_of.par_map(|j| j != self.index)
    }

    /// Weight 1 on the training rows, 0 on the held-out ones: the table
    /// as the training set of this fold.
    pub fn training_weights(&self) -> Vec<f64> {
        self.fold_of
            .par_map(|j| if j != self.index { 1.0 } else { 0.0 })
    }
}

/// The result of [`cross_validate`].
#[derive(Debug, Clone, PartialEq)]
pub struct CrossValidation {
    /// Number of folds.
    pub folds: usize,
    /// Seed of the split.
    pub seed: u64,
    /// How samples were dealt into folds (never [`Split::Auto`]).
    pub split: Split,
    /// The neighbour correlation [`Split::Auto`] chose the split by (`None`
    /// when the split was given).
    pub neighbour_correlation: Option<f64>,
    /// `Σ r²` of the out-of-fold residuals `|B(m_k)| - F_k` of the scored
    /// samples, summed in sample order, reference units squared.
    pub sum_squares: f64,
    /// Number of scored samples.
    pub scored: usize,
    /// `Σ r²` of the scored samples within each fold.
    pub fold_sum_squares: Vec<f64>,
    /// Scored samples within each fold.
    pub fold_scored: Vec<usize>,
}

impl CrossValidation {
    /// CV RMS: eq. 8 over the out-of-fold residuals of the scored samples.
    pub fn rms(&self) -> f64 {
        if self.scored < 2 {
            return f64::NAN;
        }
        (self.sum_squares / (self.scored - 1) as f64).sqrt()
    }

    /// RMS of the out-of-fold residuals within each fold, `√(Σ r²/n_j)`,
    /// over the scored samples (NaN for a fold with none).
    pub fn fold_rms(&self) -> Vec<f64> {
        self.fold_sum_squares
            .iter()
            .zip(&self.fold_scored)
            .map(|(s, &c)| {
                if c > 0 {
                    (s / c as f64).sqrt()
                } else {
                    f64::NAN
                }
            })
            .collect()
    }

    /// Standard error of the CV RMS: the spread of the fold RMS values over
    /// `√k` (used by the one-standard-error rule of [`crate::calibrate::select`]).
    pub fn std_error(&self) -> f64 {
        let v: Vec<f64> = self
            .fold_rms()
            .into_iter()
            .filter(|x| x.is_finite())
            .collect();
        let k = v.len() as f64;
        let mean = v.iter().sum::<f64>() / k;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1.0);
        (var / k).sqrt()
    }

    /// The figures stored in a calibration file.
    pub fn summary(&self) -> CvSummary {
        CvSummary {
            folds: self.folds,
            seed: self.seed,
            split: self.split,
            neighbour_correlation: self.neighbour_correlation,
            rms: self.rms(),
            std_error: self.std_error(),
            fold_rms: self.fold_rms(),
        }
    }
}

/// Serde for figures that can be NaN (too few samples, an empty fold): JSON
/// has no NaN, so it is written as `null` and read back as NaN, and a
/// calibration file holding one still reads.
pub(crate) mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    /// Writes a non-finite value as `null`.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    /// Reads `null` as NaN.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    /// The same for a vector of values.
    pub mod vec {
        use serde::{Deserialize, Deserializer, Serializer};

        /// Writes each non-finite value as `null`.
        pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq(v.iter().map(|x| x.is_finite().then_some(*x)))
        }

        /// Reads each `null` as NaN.
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
            Ok(Vec::<Option<f64>>::deserialize(d)?
                .into_iter()
                .map(|x| x.unwrap_or(f64::NAN))
                .collect())
        }
    }
}

/// Cross-validation figures of a fit, as stored in the calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CvSummary {
    /// Number of folds.
    pub folds: usize,
    /// Seed of the split.
    pub seed: u64,
    /// How samples were dealt into folds (`shuffled` when absent).
    #[serde(default = "Split::legacy")]
    pub split: Split,
    /// The neighbour correlation the split was chosen by, when it was
    /// chosen from the data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub neighbour_correlation: Option<f64>,
    /// CV RMS (eq. 8 over out-of-fold residuals), reference units.
    #[serde(with = "nan_as_null")]
    pub rms: f64,
    /// Standard error of the CV RMS, reference units.
    #[serde(with = "nan_as_null")]
    pub std_error: f64,
    /// RMS within each fold, reference units (`null` for a fold with no
    /// kept sample).
    #[serde(with = "nan_as_null::vec")]
    pub fold_rms: Vec<f64>,
}

/// Fits of more than this many samples refine a full fit per fold
/// (see [`cross_validate`]); up to it each fold is fitted from scratch.
pub(crate) use crate::calibrate::fit::options::WARM_START_ABOVE as FOLD_VIEW_ABOVE;

/// The residual function a fold's fit hands to [`cross_validate`]:
/// sample index to `|B(m_i)| - F_i`.
pub type ResidualFn<'r> = &'r (dyn Fn(usize) -> f64 + Sync);

/// What the `score` argument of [`cross_validate`] calls with a fold's
/// [`ResidualFn`].
pub type ScoreSink<'s> = &'s mut dyn FnMut(ResidualFn<'_>);

/// k-fold cross-validation of the calibration that `fit` produces for a
/// [`Fold`] (its training rows: a view of the table through
/// [`Fold::training_weights`] or [`Fold::training_mask`], or for small
/// data [`Fold::training_copy`]). `score(fit, k)` calls `k` with the
/// residual function of a fold's fit. Only the samples where `keep` is
/// true (all when `None`) are scored.
///
/// Up to [`FOLD_VIEW_ABOVE`] samples the folds are fitted in parallel and
/// the out-of-fold residuals summed in sample order. Above, the folds are
/// fitted one after another (each fit is parallel inside), so that at
/// most one fold's weights exist at a time, and each fold's residuals are
/// summed as soon as it is fitted, in parallel chunks merged in order: no
/// per-sample residual is stored. Results do not depend on the number of
/// threads.
pub fn cross_validate<T, F, S>(
    m: &[[f64; 3]],
    options: &CvOptions,
    keep: Option<&[bool]>,
    fit: F,
    score: S,
) -> Result<CrossValidation>
where
    T: Send,
    F: Fn(&Fold<'_>) -> Result<T> + Sync,
    S: Fn(&T, ScoreSink<'_>) -> Result<()>,
{
    let (n, k) = (m.len(), options.folds);
    if k < 2 {
        return Err(Error::option(
            "folds",
            format!("cross-validation needs at least 2 folds, got {k}"),
        ));
    }
    if n < k {
        return Err(Error::option(
            "folds",
            format!("{n} samples cannot be split into {k} cross-validation folds"),
        ));
    }
    let (split, neighbour_correlation) = resolve_split(options.split, m);
    let fold_of: FoldIds = match split {
        Split::Blocks => FoldIds::build(n, k, |i| block_fold(i, n, k)),
        _ => fold_of_shuffled(n, k, options.seed),
    };
    let fold = |j: usize| Fold {
        index: j,
        folds: k,
        fold_of: &fold_of,
    };
    let one = |j: usize| {
        let fold = fold(j);
        fit(&fold).map_err(|e| Error::Fold {
            fold: j + 1,
            folds: k,
            held_out: fold.held_out(),
            error: Box::new(e),
        })
    };
    let scored = |i: usize| keep.is_none_or(|kk| kk[i]);
    let mut fold_ss = vec![0.0; k];
    let mut fold_n = vec![0usize; k];
    let (mut ss, mut count) = (0.0, 0usize);
    if n > FOLD_VIEW_ABOVE {
        for j in 0..k {
            let t = one(j)?;
            score(&t, &mut |res| {
                let (s, c) = crate::numeric::accumulate::chunked(
                    m,
                    || (0.0, 0usize),
                    |a, start, chunk| {
                        for i in start..start + chunk.len() {
                            if fold_of.get(i) == j && scored(i) {
                                let r = res(i);
                                a.0 += r * r;
                                a.1 += 1;
                            }
                        }
                    },
                    |a, b| {
                        a.0 += b.0;
                        a.1 += b.1;
                    },
                );
                fold_ss[j] = s;
                fold_n[j] = c;
            })?;
        }
        ss = fold_ss.iter().sum();
        count = fold_n.iter().sum();
    } else {
        let fitted: Vec<Result<T>> = (0..k).into_par_iter().map(one).collect();
        let mut residuals = vec![f64::NAN; n];
        for (j, t) in fitted.into_iter().enumerate() {
            score(&t?, &mut |res| {
                for i in (0..n).filter(|&i| fold_of.get(i) == j) {
                    residuals[i] = res(i);
                }
            })?;
        }
        for (i, r) in residuals.iter().enumerate() {
            if scored(i) {
                let j = fold_of.get(i);
                ss += r * r;
                count += 1;
                fold_ss[j] += r * r;
                fold_n[j] += 1;
            }
        }
    }
    Ok(CrossValidation {
        folds: k,
        seed: options.seed,
        split,
        neighbour_correlation,
        sum_squares: ss,
        scored: count,
        fold_sum_squares: fold_ss,
        fold_scored: fold_n,
    })
}

/// The `score` argument of [`cross_validate`] for folds fitted to static
/// [`Params`]: `|B(m_i)| - F_i` under the fold's parameters.
pub fn static_score<'a>(
    m: &'a [[f64; 3]],
    f: &'a [f64],
) -> impl Fn(&Params, ScoreSink<'_>) -> Result<()> + 'a {
    move |params, k| {
        let ap = params.applier();
        k(&|i| ap.magnitude(m[i]) - f[i]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::fit::scalar::fit_weighted;
    use crate::sim::simulate::{random_fields, rng, synthesize};
    use crate::{fit, FitOptions, ModelSpec};

    /// The in-place inversion gives the fold of each sample that the
    /// position of the sample in the seeded shuffle gives.
    #[test]
    fn shuffled_folds_invert_the_shuffle() {
        for (n, k, seed) in [(1, 2, 0), (103, 5, 7), (10_007, 3, 11)] {
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(&mut crate::numeric::rng(seed));
            let mut want = vec![0; n];
            for (pos, &i) in order.iter().enumerate() {
                want[i] = pos % k;
            }
            assert_eq!(assign_folds(n, k, seed), want, "n {n}");
        }
    }

    #[test]
    fn folds_are_balanced_seeded_and_deterministic() {
        let b = assign_blocks(103, 5);
        // Ten contiguous runs, dealt to the folds in turn.
        let starts: Vec<usize> = (0..103).filter(|&i| i == 0 || b[i] != b[i - 1]).collect();
        assert_eq!(starts.len(), 5 * BLOCKS_PER_FOLD, "{b:?}");
        assert!(
            starts.iter().enumerate().all(|(r, &i)| b[i] == r % 5),
            "{b:?}"
        );
        let sizes: Vec<usize> = (0..5)
            .map(|j| b.iter().filter(|&&f| f == j).count())
            .collect();
        assert!(sizes.iter().all(|&s| s == 20 || s == 21), "{sizes:?}");
        let a = assign_folds(103, 5, 7);
        assert_eq!(a, assign_folds(103, 5, 7));
        assert_ne!(a, assign_folds(103, 5, 8));
        for j in 0..5 {
            let c = a.iter().filter(|&&x| x == j).count();
            assert!(c == 20 || c == 21, "fold {j}: {c}");
        }
    }

    #[test]
    fn cv_rms_exceeds_in_sample_rms_when_overfitting() {
        let truth = Params {
            k: [vec![0.97], vec![0.98], vec![1.004]],
            alpha_deg: 0.3,
            beta_deg: -0.2,
            gamma_deg: 0.1,
            offset: [-1000.0, 800.0, -500.0],
        };
        let mut r = rng(11);
        let d = synthesize(&truth, &random_fields(40, 49_000.0, &mut r), 5.0, &mut r);
        let spec = ModelSpec::poly(3).unwrap();
        let full = fit(&d, &FitOptions::new(spec)).unwrap();
        let cv = cross_validate(
            &d.m,
            &CvOptions::default(),
            None,
            |fold| {
                let (m, f) = fold.training_copy(&d.m, &d.f);
                Ok(fit_weighted(&m, &f, None, &FitOptions::new(spec))?.params)
            },
            static_score(&d.m, &d.f),
        )
        .unwrap();
        assert_eq!(cv.scored, 40);
        assert!(cv.fold_rms().iter().all(|r| r.is_finite()));
        assert!(
            cv.rms() > full.rms_after,
            "cv {} in-sample {}",
            cv.rms(),
            full.rms_after
        );
        assert!(cv.std_error() > 0.0);
    }

    /// A turning sensor's log is a time series and gets blocks; the same
    /// samples in shuffled order are independent and get a shuffle; a file
    /// written before the split was chosen reads as shuffled.
    #[test]
    fn auto_split_is_blocks_for_a_time_series_only() {
        // A slow rotation: 2000 samples along a great circle and back.
        let walk: Vec<[f64; 3]> = (0..2000)
            .map(|i| {
                let t = i as f64 * 0.01;
                [
                    49_000.0 * t.cos(),
                    49_000.0 * t.sin() * 0.6,
                    49_000.0 * t.sin() * 0.8,
                ]
            })
            .collect();
        let rho = neighbour_correlation(&walk);
        assert!(rho > 0.999, "{rho}");
        assert_eq!(
            resolve_split(Split::Auto, &walk),
            (Split::Blocks, Some(rho))
        );
        let mut shuffled = walk.clone();
        shuffled.shuffle(&mut rng(4));
        let (split, r) = resolve_split(Split::Auto, &shuffled);
        assert_eq!(split, Split::Shuffled);
        assert!(r.unwrap().abs() < 0.1, "{r:?}");
        assert_eq!(
            resolve_split(Split::Shuffled, &walk),
            (Split::Shuffled, None)
        );
        assert!(neighbour_correlation(&walk[..2]).is_nan());
        let old = r#"{"folds":5,"seed":0,"rms":1.0,"std_error":0.1,"fold_rms":[1,1,1,1,1]}"#;
        let back: CvSummary = serde_json::from_str(old).unwrap();
        assert_eq!(
            (back.split, back.neighbour_correlation),
            (Split::Shuffled, None)
        );
    }

    #[test]
    fn nan_figures_round_trip_through_json_as_null() {
        let s = CvSummary {
            folds: 2,
            seed: 1,
            split: Split::Blocks,
            neighbour_correlation: Some(0.99),
            rms: f64::NAN,
            std_error: 0.5,
            fold_rms: vec![1.0, f64::NAN],
        };
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains("\"rms\":null"), "{text}");
        let back: CvSummary = serde_json::from_str(&text).unwrap();
        assert!(back.rms.is_nan() && back.fold_rms[1].is_nan());
        assert_eq!((back.std_error, back.fold_rms[0]), (0.5, 1.0));
    }

    #[test]
    fn a_failing_fold_is_named() {
        let m = vec![[1.0, 0.0, 0.0]; 10];
        let f = vec![1.0; 10];
        let err = cross_validate(
            &m,
            &CvOptions::default(),
            None,
            |fold| {
                let (tm, tf) = fold.training_copy(&m, &f);
                Ok(fit_weighted(&tm, &tf, None, &FitOptions::new(ModelSpec::LINEAR))?.params)
            },
            static_score(&m, &f),
        )
        .unwrap_err()
        .to_string();
        assert!(err.starts_with("cross-validation fold"), "{err}");
        assert!(err.contains("samples"), "{err}");
    }
}
