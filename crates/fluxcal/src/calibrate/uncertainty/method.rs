//! The standard-error methods and what decides between them before a fit:
//! whether the data are a time series, and the blocks of the HAC pass and
//! of the jackknife.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Lag-1 correlation of the readings ([`neighbour_correlation`]) above
/// which [`Split::Auto`](crate::calibrate::crossval::Split::Auto) treats the samples as a time series. A log sampled
/// while the sensor turns is near 1 (0.9967 for 2000 samples of simulated
/// continuous rotation, 0.9999 for the GyroLib IMU log); the paper's 36
/// turntable positions in 60° steps give 0.60, independent samples 0.
pub const TIME_SERIES_CORRELATION: f64 = 0.9;

/// Number of contiguous blocks of [`SeMethod::Jackknife`](crate::SeMethod::Jackknife) (at least; a
/// model with P parameters gets P + 2, so that the covariance has full
/// rank).
pub(crate) const JACKKNIFE_BLOCKS: usize = 20;

/// Below this many jackknife blocks (short time series: fewer than
/// `2 (P + 1)` samples per block otherwise) [`SeMethod::Auto`] reports the
/// HAC sandwich instead of the jackknife.
pub(crate) const MIN_AUTO_BLOCKS: usize = 8;

/// Andrews' (1991) constant of the Bartlett kernel's plug-in bandwidth.
pub(crate) const ANDREWS_BARTLETT: f64 = 1.1447;

/// Which standard errors a calibration reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SeMethod {
    /// [`SeMethod::Jackknife`](crate::SeMethod::Jackknife) for a time series, [`SeMethod::Iid`] otherwise
    /// (see the module documentation). A report always records the method
    /// it used, never `Auto`.
    #[default]
    Auto,
    /// Independent residuals: `(JᵀWJ)⁻¹ σ²`.
    Iid,
    /// The Newey–West sandwich with Andrews' bandwidth.
    Hac,
    /// The delete-one-block jackknife over `JACKKNIFE_BLOCKS` blocks.
    Jackknife,
}

impl SeMethod {
    /// Its name: `auto`, `iid`, `hac` or `jackknife`.
    pub fn name(self) -> &'static str {
        match self {
            SeMethod::Auto => "auto",
            SeMethod::Iid => "iid",
            SeMethod::Hac => "hac",
            SeMethod::Jackknife => "jackknife",
        }
    }
}

impl std::fmt::Display for SeMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for SeMethod {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(SeMethod::Auto),
            "iid" => Ok(SeMethod::Iid),
            "hac" => Ok(SeMethod::Hac),
            "jackknife" => Ok(SeMethod::Jackknife),
            _ => Err(Error::option(
                "se",
                format!("unknown value '{s}': expected auto, iid, hac or jackknife"),
            )),
        }
    }
}

/// How a report's standard errors were computed ([`FitReport::se`](crate::FitReport::se)).
#[derive(Debug, Clone, PartialEq)]
pub struct SeSummary {
    /// The method of `std_errors` and `covariance` (never `Auto`).
    pub method: SeMethod,
    /// Lag-1 correlation of the residuals `√w r` (NaN for fewer than 2
    /// samples).
    pub residual_correlation: f64,
    /// HAC bandwidth `M` (Bartlett weights `1 − l/M`) as used: Andrews'
    /// rounded up to whole blocks of the pass, or 4 on a long log with
    /// short memory (module documentation); `None` otherwise.
    pub lags: Option<usize>,
    /// Jackknife blocks; `None` otherwise.
    pub blocks: Option<usize>,
    /// Effective number of independent samples: `N` times the median over
    /// the parameters of `var_iid / var_reported` (`N` for iid).
    pub effective_samples: f64,
    /// The independent-residual standard errors (`(JᵀWJ)⁻¹ σ²`), paper
    /// units, in the order of `param_names`.
    pub iid_std_errors: Vec<f64>,
    /// The independent-residual covariance, paper units, row-major.
    pub iid_covariance: Vec<f64>,
}

/// Samples per block of the HAC pass for `n` samples: `⌈n/HAC_WINDOWS⌉`,
/// so that at most `HAC_WINDOWS` blocks are summed (1 up to 2^16
/// samples: every window of the definition).
pub(crate) fn hac_block(n: usize) -> usize {
    n.div_ceil(HAC_WINDOWS).max(1)
}

/// Most blocks the HAC pass sums its scores into (blocks of
/// `⌈N/HAC_WINDOWS⌉` samples): `2^16` batch sums leave a relative sampling error of about `√(2/2^16)`
/// = 0.6 % in a variance (0.3 % in a standard error); see the module
/// documentation.
pub(crate) const HAC_WINDOWS: usize = 1 << 16;

/// Samples per block the HAC pass evaluates first on a long log (blocks of
/// at least twice as many): all of them only when Andrews' bandwidth is
/// longer.
pub(crate) const SPARSE_RUN: usize = 4;

/// The blocks `(block, take)` of the first HAC pass over `n` samples:
/// blocks of [`hac_block`] samples, of which the first [`SPARSE_RUN`] on a
/// long log (blocks of at least twice as many), all of them otherwise.
pub(crate) fn hac_runs(n: usize) -> (usize, usize) {
    let block = hac_block(n);
    if block >= 2 * SPARSE_RUN {
        (block, SPARSE_RUN)
    } else {
        (block, block)
    }
}

/// The `g` contiguous blocks `[b·N/g, (b+1)·N/g)` of `n` samples.
pub(crate) fn block_bounds(n: usize, g: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..g).map(move |b| (b * n / g, (b + 1) * n / g))
}

/// The bounds of the jackknife's blocks for `n` samples and `np`
/// parameters ([`jackknife_blocks`]), for a fit that forms their normal
/// equations in its own pass.
pub(crate) fn jackknife_bounds(n: usize, np: usize) -> Vec<(usize, usize)> {
    block_bounds(n, jackknife_blocks(n, np)).collect()
}

/// Blocks of the jackknife for `n` samples and `np` parameters:
/// `JACKKNIFE_BLOCKS` or `np + 2` if more, fewer when needed for every
/// block to hold at least `2(np + 1)` samples, at least 2.
pub(crate) fn jackknife_blocks(n: usize, np: usize) -> usize {
    JACKKNIFE_BLOCKS.max(np + 2).min(n / (2 * (np + 1))).max(2)
}

/// Whether [`SeMethod::Auto`] treats the samples as a time series: the CV
/// split's test on the readings, or a time covariate.
///
/// Above `2 RHO_PAIRS` samples the readings' lag-1 correlation is measured on
/// `RHO_PAIRS` neighbour pairs spread evenly over the log (the whole-log
/// passes were 4 % of a plain 10^6-sample fit, serial): the decision is
/// against [`crate::calibrate::uncertainty::method::TIME_SERIES_CORRELATION`] = 0.9,
/// far from both the 0.6 of independent orientations and the 0.99+ of logs.
pub fn is_time_series(m: &[[f64; 3]], has_time_column: bool) -> bool {
    if has_time_column {
        return true;
    }
    if m.len() <= 2 * RHO_PAIRS {
        return neighbour_correlation(m) > TIME_SERIES_CORRELATION;
    }
    let stride = (m.len() - 1) / RHO_PAIRS;
    let pairs = || (0..RHO_PAIRS).map(|j| (m[j * stride], m[j * stride + 1]));
    let mut mean = [0.0; 3];
    for (a, _) in pairs() {
        for i in 0..3 {
            mean[i] += a[i] / RHO_PAIRS as f64;
        }
    }
    let (mut spread, mut steps) = (0.0, 0.0);
    for (a, b) in pairs() {
        for i in 0..3 {
            spread += (a[i] - mean[i]).powi(2);
            steps += (b[i] - a[i]).powi(2);
        }
    }
    spread > 0.0
        && 1.0 - steps / (2.0 * spread)
            > crate::calibrate::uncertainty::method::TIME_SERIES_CORRELATION
}

/// The method [`SeMethod::Auto`] stands for on `n` samples of a model of
/// `np` parameters (`time_series`: [`is_time_series`]); other methods as
/// they are.
pub(crate) fn resolve(method: SeMethod, time_series: bool, n: usize, np: usize) -> SeMethod {
    match method {
        // A jackknife over a handful of blocks has as few degrees of
        // freedom, and its one-step refits leave the linear regime: the
        // first 61 samples of a simulated rotation (3 blocks) give 13 133 nT
        // predicted over the sphere for 1 025 nT measured there, HAC 1 297.
        SeMethod::Auto if time_series && jackknife_blocks(n, np) < MIN_AUTO_BLOCKS => SeMethod::Hac,
        SeMethod::Auto if time_series => SeMethod::Jackknife,
        SeMethod::Auto => SeMethod::Iid,
        m => m,
    }
}

/// Most neighbour pairs the lag-1 residual correlation
/// ([`SeSummary::residual_correlation`]) sums: above, a
/// [`subsample_indices`] of this many pairs spread over the data (the ratio
/// is then known to about `1/√RHO_PAIRS` = 0.006, far below what changes
/// the bandwidth noticeably), so that the figure costs no full pass.
pub(crate) const RHO_PAIRS: usize = 1 << 15;

/// Lag-1 correlation of the readings, from the von Neumann ratio:
/// `ρ₁ = 1 - mean|m_{k+1} - m_k|² / (2 mean|m_k - m̄|²)`. Near 1 when each
/// sample is close to the one before (a log of a turning sensor), near 0
/// for samples in independent orientations; NaN for fewer than 3 samples
/// or readings that do not vary.
pub fn neighbour_correlation(m: &[[f64; 3]]) -> f64 {
    let n = m.len();
    if n < 3 {
        return f64::NAN;
    }
    let mut mean = [0.0; 3];
    for v in m {
        for i in 0..3 {
            mean[i] += v[i];
        }
    }
    mean = mean.map(|x| x / n as f64);
    let spread: f64 = m
        .iter()
        .map(|v| (0..3).map(|i| (v[i] - mean[i]).powi(2)).sum::<f64>())
        .sum();
    let steps: f64 = m
        .windows(2)
        .map(|w| (0..3).map(|i| (w[1][i] - w[0][i]).powi(2)).sum::<f64>())
        .sum();
    if spread <= 0.0 {
        return f64::NAN;
    }
    1.0 - (steps / (n - 1) as f64) / (2.0 * spread / n as f64)
}
