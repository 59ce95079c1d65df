//! Findings: what a fit, an evaluation or an application noticed that the
//! user should know (a warning), returned as data in every result.
//!
//! The library words them once; the front ends only show them: the CLI
//! prints each as `fluxcal: warning: …`, the Python package raises it with
//! `warnings.warn` under the category `fluxcal.FluxcalWarning`, and the
//! report lists them. Library options are named in backticks
//! (`` `outside` ``), which each front end writes in its own words (the
//! CLI's `--outside`, Python's `outside=`).

use serde::Serialize;

/// What a [`Finding`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum FindingKind {
    /// The orientation coverage is marginal for the model.
    Coverage,
    /// The fit went ahead past a refusal because it was forced.
    Forced,
    /// The fit stopped before it converged.
    NotConverged,
    /// The standard errors asked for could not be computed.
    StandardErrors,
    /// Cross-validation was not run as asked, or says something to heed.
    CrossValidation,
    /// The readings or the reference look implausible for their unit.
    Units,
    /// Samples point in directions the fit never saw.
    OutsideDirections,
    /// Samples have a calibrated magnitude outside the fit's range.
    OutsideField,
    /// Covariate values lie outside the fitted range.
    OutsideCovariate,
    /// The data's reference is in another unit than the calibration's.
    ReferenceUnits,
    /// The vector reference's columns are not the calibration's frame.
    Frame,
    /// The calibration file records that its fit was forced or degenerate.
    Calibration,
}

/// One thing noticed, in words and figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// What it is about.
    pub kind: FindingKind,
    /// What was noticed and what it means, for the user; library options
    /// in backticks.
    pub message: String,
    /// The figures behind the message, by name (e.g. `("samples", 12.0)`).
    pub figures: Vec<(String, f64)>,
}

impl Finding {
    /// A finding without figures.
    pub fn new(kind: FindingKind, message: impl Into<String>) -> Self {
        Finding {
            kind,
            message: message.into(),
            figures: Vec::new(),
        }
    }

    /// The same finding with the figure `name` = `value` added.
    pub fn with(mut self, name: &str, value: f64) -> Self {
        self.figures.push((name.to_string(), value));
        self
    }
}

impl std::fmt::Display for Finding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

/// A number for a message: `digits` significant digits, without the
/// trailing zeros of a fixed notation, and in exponent notation beyond
/// 1e-4..1e6 (`713.2112138488783` → `713.2`, `1e300` → `1e300`).
///
/// ```
/// use fluxcal::finding::rounded;
/// assert_eq!(rounded(713.2112138488783, 4), "713.2");
/// assert_eq!(rounded(-0.30955908455905334, 4), "-0.3096");
/// assert_eq!(rounded(20.0, 4), "20");
/// assert_eq!(rounded(1e300, 4), "1e300");
/// ```
pub fn rounded(v: f64, digits: usize) -> String {
    if !v.is_finite() || v == 0.0 {
        return format!("{v}");
    }
    let digits = digits.max(1);
    let mag = v.abs().log10().floor() as i32;
    if !(-4..6).contains(&mag) {
        let s = format!("{v:.*e}", digits - 1);
        // 1.000e300 → 1e300, 1.500e-7 → 1.5e-7.
        return match s.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => s,
        };
    }
    let decimals = (digits as i32 - 1 - mag).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounded_keeps_significant_digits() {
        assert_eq!(rounded(48.0, 4), "48");
        assert_eq!(rounded(17.112, 4), "17.11");
        assert_eq!(rounded(0.000123456, 3), "0.000123");
        assert_eq!(rounded(1.5e-7, 4), "1.5e-7");
        assert_eq!(rounded(-1e308, 4), "-1e308");
        assert_eq!(rounded(123456.7, 4), "123457");
        assert_eq!(rounded(9999999.0, 4), "1e7");
        assert_eq!(rounded(f64::NAN, 4), "NaN");
    }

    #[test]
    fn findings_carry_their_figures() {
        let f = Finding::new(FindingKind::OutsideField, "12 samples").with("samples", 12.0);
        assert_eq!(f.to_string(), "12 samples");
        assert_eq!(f.figures, vec![("samples".to_string(), 12.0)]);
        let json = serde_json::to_string(&f).unwrap();
        assert!(json.contains("\"kind\":\"outside_field\""), "{json}");
    }
}
