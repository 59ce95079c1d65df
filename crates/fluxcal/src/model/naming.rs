//! The name and the parameter count of a fitted model with its drift
//! terms, the one spelling the text output, `--json`, the calibration
//! file, the report and the Python package all show.
//!
//! A static model is named as [`ModelSpec`] prints it (`linear`, `poly3`);
//! each covariate adds `+` its letter (`T` temperature, `t` time), its
//! order when above 1, and its drifting groups: `linear+T(offset,scale)`,
//! `poly3+T2(offset)+t(scale)`.

use super::covariate::{CovariateKind, DriftTerms};
use super::{ModelSpec, Structure};

/// One covariate of a fitted model: its kind, polynomial order and the
/// groups that drift with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriftName {
    /// Temperature or time.
    pub kind: CovariateKind,
    /// Polynomial order (1 to 3).
    pub order: usize,
    /// The drifting groups.
    pub terms: DriftTerms,
}

/// The letter of a covariate in a model name.
fn letter(kind: CovariateKind) -> &'static str {
    match kind {
        CovariateKind::Temperature => "T",
        CovariateKind::Time => "t",
    }
}

/// The name of `spec` with the drifts `drifts`.
///
/// ```
/// use fluxcal::model::covariate::{CovariateKind, DriftTerms};
/// use fluxcal::model::naming::{fitted_name, DriftName};
///
/// let t = DriftName { kind: CovariateKind::Temperature, order: 1, terms: DriftTerms::default() };
/// assert_eq!(fitted_name(&"linear".parse()?, &[t]), "linear+T(offset,scale)");
/// assert_eq!(fitted_name(&"poly3".parse()?, &[]), "poly3");
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn fitted_name(spec: &ModelSpec, drifts: &[DriftName]) -> String {
    let mut name = spec.to_string();
    for d in drifts {
        name.push('+');
        name.push_str(letter(d.kind));
        if d.order > 1 {
            name.push_str(&d.order.to_string());
        }
        name.push_str(&format!("({})", d.terms));
    }
    name
}

/// The number of drift terms of one covariate on `spec`: per power, three
/// offsets, three scale factors (one for the `offset` structure's common
/// scale) and the three angles (full structure only).
pub fn drift_params(spec: &ModelSpec, d: &DriftName) -> usize {
    let per_power = 3 * usize::from(d.terms.offset)
        + usize::from(d.terms.scale)
            * if spec.structure == Structure::Offset {
                1
            } else {
                3
            }
        + 3 * usize::from(d.terms.angles && spec.structure == Structure::Full);
    per_power * d.order
}

/// The parameter count of `spec` with the drifts `drifts`.
pub fn fitted_n_params(spec: &ModelSpec, drifts: &[DriftName]) -> usize {
    spec.n_params() + drifts.iter().map(|d| drift_params(spec, d)).sum::<usize>()
}

/// The static model's part of a fitted name (`linear` of
/// `linear+T(offset,scale)`).
pub fn static_part(name: &str) -> &str {
    name.split('+').next().unwrap_or(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drift(kind: CovariateKind, order: usize, terms: &str) -> DriftName {
        DriftName {
            kind,
            order,
            terms: terms.parse().unwrap(),
        }
    }

    #[test]
    fn names_and_counts_include_the_drift_terms() {
        let linear: ModelSpec = "linear".parse().unwrap();
        let t = drift(CovariateKind::Temperature, 1, "offset,scale");
        assert_eq!(fitted_name(&linear, &[t]), "linear+T(offset,scale)");
        assert_eq!(fitted_n_params(&linear, &[t]), 9 + 6);
        let time = drift(CovariateKind::Time, 2, "offset");
        assert_eq!(
            fitted_name(&linear, &[t, time]),
            "linear+T(offset,scale)+t2(offset)"
        );
        assert_eq!(fitted_n_params(&linear, &[t, time]), 9 + 6 + 6);
        let offset: ModelSpec = "offset".parse().unwrap();
        let s = drift(CovariateKind::Temperature, 1, "offset,scale");
        assert_eq!(fitted_n_params(&offset, &[s]), 4 + 3 + 1);
        let a = drift(CovariateKind::Temperature, 1, "angles");
        assert_eq!(fitted_n_params(&linear, &[a]), 12);
        assert_eq!(static_part("poly3+T(offset)"), "poly3");
        assert_eq!(static_part("poly3"), "poly3");
    }
}
