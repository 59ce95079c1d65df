//! The fitted drift of a calibration in plain units, as its file holds it:
//! the covariate blocks, the parameters they give at a covariate value
//! (the model of [`super::covariate`]) and the checks that they stay a
//! calibration over the fitted range.

use super::covariate::CovariateKind;
use super::covariate::{DriftTerms, MAX_COVARIATE_ORDER};
use super::{rounded, Params};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// Drift coefficients of one covariate in plain units, per group and axis,
/// `[axis][p - 1]` for powers `p = 1..order`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriftGroups {
    /// Offset drift `d_ip`, input unit per covariate unit^p.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset: Option<[Vec<f64>; 3]>,
    /// Relative scale drift `s_ip`, 1 per covariate unit^p (the offset
    /// structure's common drift repeated on every axis).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<[Vec<f64>; 3]>,
    /// Angle drift of alpha, beta, gamma, degrees per covariate unit^p.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angles_deg: Option<[Vec<f64>; 3]>,
}

impl DriftGroups {
    /// The polynomial order (length of the coefficient lists).
    pub fn order(&self) -> usize {
        [&self.offset, &self.scale, &self.angles_deg]
            .iter()
            .find_map(|g| g.as_ref().map(|g| g[0].len()))
            .unwrap_or(0)
    }

    /// Which groups are present.
    pub fn terms(&self) -> DriftTerms {
        DriftTerms {
            offset: self.offset.is_some(),
            scale: self.scale.is_some(),
            angles: self.angles_deg.is_some(),
        }
    }

    /// Checks lengths and finiteness.
    pub fn validate(&self) -> Result<(), String> {
        let order = self.order();
        if order == 0 || order > MAX_COVARIATE_ORDER {
            return Err(format!(
                "a covariate has drifts of order {order}; expected 1 to {MAX_COVARIATE_ORDER}"
            ));
        }
        for g in [&self.offset, &self.scale, &self.angles_deg]
            .into_iter()
            .flatten()
        {
            if g.iter().any(|a| a.len() != order) {
                return Err("the drift coefficient lists of a covariate differ in length".into());
            }
            if g.iter().flatten().any(|v| !v.is_finite()) {
                return Err("a drift coefficient is not a finite number".into());
            }
        }
        Ok(())
    }
}

/// What to do with a covariate value outside the fitted range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Outside {
    /// Use the nearest end of the range (as PX4's thermal calibration).
    #[default]
    Clamp,
    /// Evaluate the polynomials there anyway.
    Extrapolate,
    /// Refuse the sample.
    Error,
}

impl FromStr for Outside {
    type Err = Error;
    /// `clamp`, `extrapolate` or `error`.
    fn from_str(s: &str) -> Result<Outside> {
        match s {
            "clamp" => Ok(Outside::Clamp),
            "extrapolate" => Ok(Outside::Extrapolate),
            "error" => Ok(Outside::Error),
            _ => Err(Error::option(
                "outside",
                format!("unknown value '{s}': expected clamp, extrapolate or error"),
            )),
        }
    }
}

/// One fitted covariate of a calibration, in plain units: what the file's
/// covariate block holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Covariate {
    /// Temperature or time.
    pub kind: CovariateKind,
    /// The CSV column it was read from.
    pub column: String,
    /// Its unit as stated (e.g. `K`, `degC`, `s`, or `raw`).
    pub unit: String,
    /// Reference value `c0`, covariate units.
    pub reference: f64,
    /// Smallest and largest value in the fit data, covariate units.
    pub range: [f64; 2],
    /// The drift coefficients.
    pub coefficients: DriftGroups,
    /// Their standard errors, when the fit's covariance exists.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std_errors: Option<DriftGroups>,
}

impl Covariate {
    /// The fitted range as a message quotes it, to 4 significant digits
    /// with the unit: `-0.3096 to 713.2 m`.
    pub fn range_text(&self) -> String {
        format!(
            "{} to {} {}",
            rounded(self.range[0], 4),
            rounded(self.range[1], 4),
            self.unit
        )
    }

    /// `u = c - reference` for a value `c`, with `c` clamped to the fitted
    /// range under [`Outside::Clamp`]; whether `c` was outside the range.
    #[inline]
    pub fn offset_of(&self, c: f64, outside: Outside) -> (f64, bool) {
        let [lo, hi] = self.range;
        let out = c < lo || c > hi;
        let c = match outside {
            Outside::Clamp => c.clamp(lo, hi),
            _ => c,
        };
        (c - self.reference, out)
    }
}

/// The static parameters `params` (at the references) moved to covariate
/// offsets `u[k] = c_k - reference_k` of `covariates` (the model of the
/// module documentation): offsets add `Σ d u^p`, `k_i0` multiplies by
/// `1 + Σ s u^p` (summed over the covariates: the drifts are additive in
/// the fit), angles add `Σ a u^p`.
pub fn params_at(params: &Params, covariates: &[Covariate], u: &[f64]) -> Params {
    let mut out = params.clone();
    let poly = |c: &[f64], u: f64| c.iter().rev().fold(0.0, |acc, &x| (acc + x) * u);
    // The relative scale drifts of all covariates add before multiplying.
    let mut rel = [0.0; 3];
    for (cov, &u) in covariates.iter().zip(u) {
        let g = &cov.coefficients;
        if let Some(d) = &g.offset {
            for i in 0..3 {
                out.offset[i] += poly(&d[i], u);
            }
        }
        if let Some(s) = &g.scale {
            for i in 0..3 {
                rel[i] += poly(&s[i], u);
            }
        }
        if let Some(a) = &g.angles_deg {
            out.alpha_deg += poly(&a[0], u);
            out.beta_deg += poly(&a[1], u);
            out.gamma_deg += poly(&a[2], u);
        }
    }
    for i in 0..3 {
        out.k[i][0] *= 1.0 + rel[i];
    }
    out
}

/// The smallest and the largest value of a drift polynomial
/// `Σ_p c[p-1] u^p` over `u` in `[lo, hi]`, each with the `u` where it is
/// taken. Its extremes lie at the ends of the interval or where its
/// derivative `Σ_p p c[p-1] u^(p-1)` vanishes, a polynomial of degree at
/// most 2 for the orders up to [`MAX_COVARIATE_ORDER`], whose roots are
/// found in closed form. A value that is not a number (an overflow) comes
/// back as NaN in both.
pub(crate) fn drift_extremes(c: &[f64], [lo, hi]: [f64; 2]) -> [(f64, f64); 2] {
    let poly = |u: f64| c.iter().rev().fold(0.0, |acc, &x| (acc + x) * u);
    let d: Vec<f64> = c
        .iter()
        .enumerate()
        .map(|(p, &x)| (p + 1) as f64 * x)
        .collect();
    let mut at = vec![lo, hi];
    match d.as_slice() {
        [_] | [] => {}
        [d0, d1] => at.push(-d0 / d1),
        [d0, d1, d2, ..] if *d2 == 0.0 => at.push(-d0 / d1),
        [d0, d1, d2, ..] => {
            let disc = d1 * d1 - 4.0 * d2 * d0;
            if disc >= 0.0 {
                // The root of larger magnitude first, the other from the
                // product of the roots: no cancellation.
                let q = -0.5 * (d1 + d1.signum() * disc.sqrt());
                at.push(q / d2);
                at.push(d0 / q);
            }
        }
    }
    let (mut min, mut max) = ((f64::INFINITY, lo), (f64::NEG_INFINITY, lo));
    for u in at.into_iter().filter(|u| *u >= lo && *u <= hi) {
        let v = poly(u);
        if v.is_nan() {
            return [(f64::NAN, u), (f64::NAN, u)];
        }
        if v < min.0 {
            min = (v, u);
        }
        if v > max.0 {
            max = (v, u);
        }
    }
    [min, max]
}

/// Checks that the drift of `covariates` keeps `params` a calibration over
/// the whole fitted range of every covariate: each range two finite
/// numbers, the reference inside it, every constant scale factor
/// `k_i0 (1 + Σ s_i(u))` positive and every angle between -90 and 90
/// degrees. The drifts of two covariates add, so the extremes over their
/// ranges are the sums of each covariate's extremes
/// ([`drift_extremes`]). Messages name the file's fields
/// (`covariates[0].reference`).
pub(crate) fn check_drift(params: &Params, covariates: &[Covariate]) -> Result<(), String> {
    for (c, cov) in covariates.iter().enumerate() {
        let [lo, hi] = cov.range;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(format!(
                "covariates[{c}].range is [{}, {}]: the {} range of the fit data is two finite numbers, the smaller first",
                rounded(lo, 4),
                rounded(hi, 4),
                cov.kind
            ));
        }
        if !(cov.reference >= lo && cov.reference <= hi) {
            return Err(format!(
                "covariates[{c}].reference is {} {}, outside the fitted range {}: the reference is the median of the fit data, inside its range",
                rounded(cov.reference, 4),
                cov.unit,
                cov.range_text()
            ));
        }
    }
    // Per covariate, the interval of u = c - reference.
    let spans: Vec<[f64; 2]> = covariates
        .iter()
        .map(|c| [c.range[0] - c.reference, c.range[1] - c.reference])
        .collect();
    let axis = ["x", "y", "z"];
    for i in 0..3 {
        let mut low = 1.0;
        let mut at = Vec::new();
        for (c, cov) in covariates.iter().enumerate() {
            if let Some(s) = &cov.coefficients.scale {
                let [(v, u), _] = drift_extremes(&s[i], spans[c]);
                low += v;
                at.push((c, u));
            }
        }
        if at.is_empty() || low > 0.0 {
            continue;
        }
        let fields: Vec<String> = at
            .iter()
            .map(|(c, _)| format!("covariates[{c}].coefficients.scale[{i}]"))
            .collect();
        return Err(format!(
            "{} make{} the {} scale factor params.k[{i}][0] × (1 + s) zero or negative inside the fitted range: 1 + s is {} at {}; a scale factor stays positive",
            fields.join(" and "),
            if fields.len() == 1 { "s" } else { "" },
            axis[i],
            rounded(low, 4),
            where_text(covariates, &at)
        ));
    }
    let names = ["alpha", "beta", "gamma"];
    let base = [params.alpha_deg, params.beta_deg, params.gamma_deg];
    for j in 0..3 {
        let (mut low, mut high) = (base[j], base[j]);
        let (mut at_low, mut at_high) = (Vec::new(), Vec::new());
        for (c, cov) in covariates.iter().enumerate() {
            if let Some(a) = &cov.coefficients.angles_deg {
                let [(lv, lu), (hv, hu)] = drift_extremes(&a[j], spans[c]);
                low += lv;
                high += hv;
                at_low.push((c, lu));
                at_high.push((c, hu));
            }
        }
        if at_low.is_empty() {
            continue;
        }
        let (value, at) = if low.is_nan() || low <= -90.0 {
            (low, at_low)
        } else if high.is_nan() || high >= 90.0 {
            (high, at_high)
        } else {
            continue;
        };
        let fields: Vec<String> = at
            .iter()
            .map(|(c, _)| format!("covariates[{c}].coefficients.angles_deg[{j}]"))
            .collect();
        return Err(format!(
            "{} take{} {} to {} degrees at {}, inside the fitted range: a non-orthogonality angle stays between -90 and 90 degrees",
            fields.join(" and "),
            if fields.len() == 1 { "s" } else { "" },
            names[j],
            rounded(value, 4),
            where_text(covariates, &at)
        ));
    }
    Ok(())
}

/// "temperature 18 K (fitted range 17.11 to 48.2 K)" for each covariate
/// `c` at offset `u` from its reference, joined by "and".
fn where_text(covariates: &[Covariate], at: &[(usize, f64)]) -> String {
    let parts: Vec<String> = at
        .iter()
        .map(|&(c, u)| {
            let cov = &covariates[c];
            format!(
                "{} {} {} (fitted range {})",
                cov.kind,
                rounded(cov.reference + u, 4),
                cov.unit,
                cov.range_text()
            )
        })
        .collect();
    parts.join(" and ")
}

/// How many covariate values of a run lay outside their fitted range, per
/// covariate, and the index of the first such sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OutsideCounts {
    /// Samples outside the range, per covariate.
    pub counts: Vec<u64>,
    /// Index of the first sample outside any range.
    pub first: Option<usize>,
}

/// Eq. 8 RMS of `|B| - F` of a calibration with covariates on samples
/// `(m, f)` whose covariate values are `values[c][k]` (in the order of
/// `covariates`), handling values outside the fitted range as `outside`
/// says (under [`Outside::Error`] the RMS is `None` when any is outside),
/// with the counts of those values.
pub fn rms_after_drift(
    params: &Params,
    covariates: &[Covariate],
    (m, f): (&[[f64; 3]], &[f64]),
    values: &[&[f64]],
    outside: Outside,
) -> (Option<f64>, OutsideCounts) {
    let mut out = OutsideCounts {
        counts: vec![0; covariates.len()],
        first: None,
    };
    let mut ss = 0.0;
    let mut u = vec![0.0; covariates.len()];
    for k in 0..m.len() {
        for (c, cov) in covariates.iter().enumerate() {
            let (uc, off) = cov.offset_of(values[c][k], outside);
            u[c] = uc;
            if off {
                out.counts[c] += 1;
                out.first.get_or_insert(k);
            }
        }
        let b = params_at(params, covariates, &u).apply(m[k]);
        ss += (super::norm(b) - f[k]).powi(2);
    }
    if outside == Outside::Error && out.first.is_some() {
        return (None, out);
    }
    let dof = m.len().max(2) - 1;
    (Some((ss / dof as f64).sqrt()), out)
}
