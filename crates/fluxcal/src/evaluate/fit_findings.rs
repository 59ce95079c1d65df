//! What a fit should warn of, as [`Finding`]s: the front ends print these
//! after a fit (the CLI) or raise them as warnings (Python).

use crate::calibrate::select::{CalibrateOptions, Calibration};
use crate::calibrate::uncertainty::SeMethod;
use crate::finding::{Finding, FindingKind};
use crate::reference::{check_units, Unit};

/// The findings of the calibration `cal` fitted with `options`: what its
/// cross-validation noted, marginal coverage, a refusal it was forced
/// past, a fit that did not converge, and standard errors asked for by
/// name that could not be computed.
pub fn fit_findings(cal: &Calibration, options: &CalibrateOptions) -> Vec<Finding> {
    let mut out = Vec::new();
    if let Some(note) = &cal.cv_note {
        out.push(Finding::new(FindingKind::CrossValidation, note.clone()));
    }
    for w in cal.coverage.warnings() {
        out.push(Finding::new(FindingKind::Coverage, w));
    }
    if options.force {
        if let Some(e) = cal.coverage.refusal() {
            out.push(Finding::new(
                FindingKind::Forced,
                format!("fitted anyway (`force`): {e}"),
            ));
        }
    }
    let report = &cal.report;
    if !report.termination.converged() {
        out.push(Finding::new(
            FindingKind::NotConverged,
            format!(
                "the fit did not converge ({}); the parameters are the best found",
                report.termination
            ),
        ));
    }
    let asked = options.se;
    if let Some(se) = &report.se {
        if matches!(asked, SeMethod::Hac | SeMethod::Jackknife) && se.method == SeMethod::Iid {
            out.push(Finding::new(
                FindingKind::StandardErrors,
                format!(
                    "`se={asked}` could not be computed on these {} samples (too few for it): the standard errors are the iid ones (independent residuals)",
                    report.n
                ),
            ));
        }
    }
    out
}

/// Findings about magnitudes implausible for the readings' unit `unit`
/// (and for the reference `f`, when it was read per sample rather than
/// given as a constant): see [`check_units`].
pub fn units_findings(
    unit: Unit,
    m: &[[f64; 3]],
    f: &[f64],
    reference_per_sample: bool,
) -> Vec<Finding> {
    check_units(unit, m, f, reference_per_sample)
        .into_iter()
        .map(|w| Finding::new(FindingKind::Units, w))
        .collect()
}
