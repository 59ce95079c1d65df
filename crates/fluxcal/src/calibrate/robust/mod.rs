//! Robust fitting: Huber reweighting and rejection of outlying samples.
//!
//! A bumped sensor, a passing car or a mis-timed reference gives a few
//! samples whose residual is far beyond the noise. Least squares lets them
//! pull every parameter. Two remedies, usable together:
//!
//! - **Huber IRLS** (`--robust huber`): iteratively reweighted least squares
//!   on top of [`crate::fit()`]. With residuals `r_k = |B(m_k)| -
//!   F_k` (paper eq. 7) and the robust scale `s = 1.4826 · median|r_k -
//!   median r|` (the MAD, equal to σ for Gaussian noise), each sample gets the
//!   Huber weight `w_k = min(1, c s / |r_k|)` with `c = 1.345` (95 %
//!   efficiency under Gaussian noise), and the weighted fit `min Σ w_k r_k²`
//!   is repeated until the weights settle.
//! - **Rejection** (`--reject-sigma S`): samples with `|r_k| > S s` are
//!   removed and the fit is repeated on the rest (its linear start too),
//!   until the rejected set no longer changes.
//!
//! Either way the samples that were down-weighted or rejected are listed
//! (index, residual, weight) so that the user can look at them.
//!
//! **At scale** (above `WARM_START_ABOVE` samples, or with covariates)
//! no subset is copied and no reweighted fit starts from scratch: the
//! weights live in one vector over the sample table (0 for a rejected
//! sample, or for a row a cross-validation fold leaves out) and each
//! reweighting refines the previous optimum ([`crate::calibrate::fit::fit`]'s
//! `refine`, two or three normal-equations passes). The robust scale is
//! the median of the residuals (and of their deviations), found without a
//! copy of them (a pilot sample brackets it, one pass collects the values
//! in the bracket). For a static fit the Huber weights are not even
//! stored: each pass of the refinement computes them from the residuals
//! at the current parameters, and takes a Newton step of the Huber cost
//! (normal matrix weighted by `ρ''`, see `Weighing`), so one refinement
//! of two or three passes per robust scale replaces a refinement per
//! reweighting, and one pass at the optimum gives the covariance of the
//! reweighted problem there; rejection happens inside the same loop
//! (the pass that finds the scale also finds the rows whose rejection
//! changes), so a rejection round costs no refinement of its own, and one
//! last pass gives the summary's sums and lists. The fixed point is the same as that of the exact
//! path below the threshold, which refits every subset from its
//! ellipsoid; a test checks the two agree.

pub(crate) mod exact;
pub(crate) mod masked;
pub(crate) mod options;
pub(crate) mod scale;
#[cfg(test)]
mod tests;

use crate::calibrate::fit::options::{FitOptions, WARM_START_ABOVE};
use crate::calibrate::fit::scalar::fit_weighted;
use crate::calibrate::robust::exact::fit_robust_exact;
use crate::calibrate::robust::masked::fit_robust_masked;
use crate::calibrate::robust::scale::Fitter;
use crate::error::Result;
pub use options::{
    robust_scale, Flagged, RobustFit, RobustOptions, RobustSummary, HUBER_C, MAD_TO_SIGMA,
    MAX_LISTED_DOWNWEIGHTED, MAX_LISTED_REJECTED,
};

/// Fits with Huber reweighting and/or rejection (see the module
/// documentation). `lines` (1-based file lines of the samples, e.g.
/// `io::Table::lines`) name the flagged samples when given.
pub fn fit_robust(
    m: &[[f64; 3]],
    f: &[f64],
    lines: Option<&[u64]>,
    options: &FitOptions,
    robust: &RobustOptions,
) -> Result<RobustFit> {
    robust.validate()?;
    if options.warm_start && m.len() > WARM_START_ABOVE {
        let fitter = Fitter {
            m,
            f,
            options,
            covariates: &[],
            force: false,
        };
        let start = fit_weighted(m, f, None, options)?;
        return fit_robust_masked(&fitter, start, None, lines, robust);
    }
    fit_robust_exact(m, f, lines, options, robust)
}
