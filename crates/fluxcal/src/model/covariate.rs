//! Covariates: calibration parameters that drift with the sensor's
//! temperature or with time (docs/architecture.md §6).
//!
//! For a covariate `c` (temperature `T` or time `t`) with reference value
//! `c0` (the median of the fit data) and `u = c - c0`:
//!
//! ```text
//! e_i(u)     = e_i + Σ_p d_ip u^p                   (offset drift, p = 1..P)
//! k_i0(u)    = k_i0 (1 + Σ_p s_ip u^p)              (sensitivity drift)
//! angle_j(u) = angle_j + Σ_p a_jp u^p               (angle drift, when asked)
//! B = T(a(u), b(u), g(u)) diag(k_i0(u) + k_i1 m_i + k_i2 m_i² + k_i3 m_i³) (m - e(u))
//! ```
//!
//! The paper's nonlinear terms `k_i1..k_i3` stay static. Two covariates add
//! their drifts (the relative scale drifts too: `k_i0 (1 + s_T(u_T) + s_t(u_t))`). The offset structure's one common scale drifts as one
//! `s_p` (stored on every axis, as its `k0`).
//!
//! **The fitting basis.** Internally the covariate is `w = u / spread`
//! (spread: its standard deviation over the fit data) and every drift term
//! is *additive* to one internal parameter of the static model
//! ([`crate::model::BasisModel`]): `p_j(w) = p_j + Σ_p D_p w^p`, with `p_j`
//! the basis offset `u_i`, the constant scale coefficient `q_i0` or an angle
//! in radians. So the Jacobian column of a drift term is the static column
//! of its target times `w^p`, whatever the structure and order. Adding a
//! constant to `q_i0` adds `(f_scale / radius)` times it to the paper's
//! `k_i0` (the re-expansion of a constant is that constant), so the
//! additive family is exactly the multiplicative one above, with
//!
//! ```text
//! d_ip = radius · D / spread^p          (input unit per covariate unit^p)
//! s_ip = (f_scale / radius) · D / (k_i0 · spread^p)     (1 / covariate unit^p)
//! a_jp = (180/π) · D / spread^p         (degrees per covariate unit^p)
//! ```
//!
//! `s_ip` divides by the fitted `k_i0`, so its standard error takes the
//! derivative of that quotient ([`DriftModel::paper_jacobian`]).

use super::{axes, lane, rounded, BasisModel, Lanes, ModelSpec, Params, Structure, MAX_PARAMS};
use crate::error::{Error, Result};
use crate::numeric::accumulate::LANES;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Highest polynomial order of a drift (as PX4's thermal calibration).
pub const MAX_COVARIATE_ORDER: usize = 3;
/// Number of covariates a model can hold (temperature and time).
pub const MAX_COVARIATES: usize = 2;
/// Largest number of drift terms: two covariates × (3 offsets + 3 scales +
/// 3 angles) × order 3.
pub const MAX_DRIFT_TERMS: usize = MAX_COVARIATES * 9 * MAX_COVARIATE_ORDER;

/// What a covariate measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CovariateKind {
    /// The sensor's temperature.
    Temperature,
    /// Time (e.g. seconds since the start of the recording).
    Time,
}

impl CovariateKind {
    /// The symbol in parameter names (`dEr1/dT`, `sx/dt`).
    pub fn symbol(&self) -> &'static str {
        match self {
            CovariateKind::Temperature => "T",
            CovariateKind::Time => "t",
        }
    }
}

impl fmt::Display for CovariateKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            CovariateKind::Temperature => "temperature",
            CovariateKind::Time => "time",
        })
    }
}

/// Which parameter groups drift with a covariate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct DriftTerms {
    /// The offsets `e_i`.
    pub offset: bool,
    /// The constant scale factors `k_i0`.
    pub scale: bool,
    /// The angles alpha, beta, gamma (full structure only).
    pub angles: bool,
}

impl Default for DriftTerms {
    /// Offsets and scale factors (the Swarm and PX4 practice).
    fn default() -> Self {
        DriftTerms {
            offset: true,
            scale: true,
            angles: false,
        }
    }
}

impl FromStr for DriftTerms {
    type Err = Error;
    /// A comma-separated list of `offset`, `scale`, `angles`.
    fn from_str(s: &str) -> Result<DriftTerms> {
        let mut t = DriftTerms {
            offset: false,
            scale: false,
            angles: false,
        };
        for part in s.split(',').map(str::trim) {
            match part {
                "offset" => t.offset = true,
                "scale" => t.scale = true,
                "angles" => t.angles = true,
                _ => {
                    return Err(Error::option("terms", format!(
                        "unknown drift term '{part}' in '{s}': expected a comma-separated list of offset, scale, angles"
                    )))
                }
            }
        }
        Ok(t)
    }
}

impl fmt::Display for DriftTerms {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = [
            (self.offset, "offset"),
            (self.scale, "scale"),
            (self.angles, "angles"),
        ]
        .iter()
        .filter(|(on, _)| *on)
        .map(|(_, n)| *n)
        .collect();
        f.write_str(&names.join(","))
    }
}

/// One covariate of a model: what it is, the polynomial order of its
/// drifts and which groups drift.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CovariateSpec {
    /// Temperature or time.
    pub kind: CovariateKind,
    /// Polynomial order of the drifts, 1 to [`MAX_COVARIATE_ORDER`].
    pub order: usize,
    /// Which groups drift.
    pub terms: DriftTerms,
}

impl CovariateSpec {
    /// Checks the order and that the groups exist in `model`.
    pub fn validate(&self, model: &ModelSpec) -> Result<()> {
        if self.order == 0 || self.order > MAX_COVARIATE_ORDER {
            return Err(Error::option(
                "order",
                format!(
                    "{} order {} is out of range: 1 to {MAX_COVARIATE_ORDER}",
                    self.kind, self.order
                ),
            ));
        }
        if !(self.terms.offset || self.terms.scale || self.terms.angles) {
            return Err(Error::option(
                "terms",
                format!(
                    "no {} drift terms chosen: expected offset, scale or angles",
                    self.kind
                ),
            ));
        }
        if self.terms.angles && model.structure != Structure::Full {
            return Err(Error::option("terms", format!(
                "the '{model}' model has no angles to drift with {}: use linear or polyN, or leave 'angles' out of the terms",
                self.kind
            )));
        }
        Ok(())
    }
}

/// Where a covariate is centred and how it is scaled in the fit:
/// `u = c - reference`, `w = u / spread`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CovariateBasis {
    /// Reference value `c0` (the median of the fit data), covariate units.
    pub reference: f64,
    /// Scale of `u` in the fit (the standard deviation), covariate units.
    pub spread: f64,
}

/// Why a covariate's centre and scale cannot serve as its fitting basis,
/// in words naming the column's values: a value that is not a number, a
/// spread that overflows f64 (values near 1e300 differ by more than f64
/// can square), or no spread at all.
fn check_basis(cb: &CovariateBasis) -> std::result::Result<(), String> {
    if cb.reference.is_nan() || cb.spread.is_nan() {
        Err("has a value that is not a number".into())
    } else if cb.reference.is_infinite() || cb.spread.is_infinite() {
        Err(format!(
            "has values too large to compute with (reference {}, spread beyond the largest f64): check its values and unit",
            rounded(cb.reference, 4)
        ))
    } else if cb.spread <= 0.0 {
        Err(format!(
            "does not vary (all values {}, spread {})",
            rounded(cb.reference, 4),
            rounded(cb.spread, 4)
        ))
    } else {
        Ok(())
    }
}

/// Checks the values of a covariate column before a fit: every value a
/// finite number, naming the column and the first bad row (1-based among
/// the samples). A NaN otherwise reaches the fit as a basis of NaN or a
/// drift "collinear" with the other parameters, which names the wrong
/// culprit.
pub fn check_values(kind: CovariateKind, column: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => Err(Error::InvalidData(format!(
            "the {kind} column '{}' has {} at sample {} of {}: every {kind} value must be a finite number",
            column.chars().take(40).flat_map(char::escape_default).collect::<String>(),
            values[k],
            k + 1,
            values.len()
        ))),
    }
}

/// The group a drift term belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// An offset.
    Offset,
    /// A constant scale factor.
    Scale,
    /// An angle.
    Angle,
}

/// One drift term: it adds `D · w^power` of covariate `cov` to the static
/// internal parameter `target`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Term {
    /// Index of the static internal parameter it shifts.
    pub target: u8,
    /// Index of the covariate.
    pub cov: u8,
    /// Power of `w`, 1 to [`MAX_COVARIATE_ORDER`].
    pub power: u8,
    /// Axis (or angle) index 0..3 within its group.
    pub axis: u8,
    /// 0 offset, 1 scale, 2 angle.
    group: u8,
}

impl Term {
    /// The term's group.
    pub fn group(&self) -> Group {
        match self.group {
            0 => Group::Offset,
            1 => Group::Scale,
            _ => Group::Angle,
        }
    }
}

/// A static model with drift terms: the parameter vector is the static
/// model's ([`ModelSpec::param_names`]) followed by the drift terms of
/// [`DriftModel::terms`], and this layout is the single source of the
/// names, the report, the file and the Jacobian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftModel {
    /// The static model in its basis.
    pub base: BasisModel,
    /// The covariates, in order (`None` past the last).
    pub covariates: [Option<(CovariateSpec, CovariateBasis)>; MAX_COVARIATES],
    terms: [Term; MAX_DRIFT_TERMS],
    n_terms: usize,
}

impl DriftModel {
    /// The model of `base` with these covariates (validated against it).
    pub fn new(base: BasisModel, covariates: &[(CovariateSpec, CovariateBasis)]) -> Result<Self> {
        if covariates.len() > MAX_COVARIATES {
            return Err(Error::option(
                "covariates",
                format!("at most {MAX_COVARIATES} covariates"),
            ));
        }
        let spec = base.spec;
        let mut terms = [Term::default(); MAX_DRIFT_TERMS];
        let mut n = 0;
        let mut covs = [None; MAX_COVARIATES];
        for (c, (cs, cb)) in covariates.iter().enumerate() {
            cs.validate(&spec)?;
            if let Err(why) = check_basis(cb) {
                return Err(Error::InvalidData(format!(
                    "the {} column {why}: its drift cannot be fitted",
                    cs.kind
                )));
            }
            covs[c] = Some((*cs, *cb));
            let mut push = |target: usize, axis: usize, group: u8| {
                for power in 1..=cs.order {
                    terms[n] = Term {
                        target: target as u8,
                        cov: c as u8,
                        power: power as u8,
                        axis: axis as u8,
                        group,
                    };
                    n += 1;
                }
            };
            if cs.terms.offset {
                for i in 0..3 {
                    push(spec.offsets_start() + i, i, 0);
                }
            }
            if cs.terms.scale {
                match spec.structure {
                    Structure::Offset => push(0, 0, 1),
                    _ => (0..3).for_each(|i| push(spec.scale_start(i), i, 1)),
                }
            }
            if cs.terms.angles {
                for j in 0..3 {
                    push(spec.angles_start() + j, j, 2);
                }
            }
        }
        Ok(DriftModel {
            base,
            covariates: covs,
            terms,
            n_terms: n,
        })
    }

    /// Number of static parameters.
    pub fn n_static(&self) -> usize {
        self.base.spec.n_params()
    }

    /// Number of parameters: static plus drift terms.
    pub fn n_params(&self) -> usize {
        self.n_static() + self.n_terms
    }

    /// The drift terms, in parameter order after the static ones: per
    /// covariate, offsets (axes 1-3), scales, angles, each with powers 1..P.
    pub fn terms(&self) -> &[Term] {
        &self.terms[..self.n_terms]
    }

    /// Whether any term drifts an angle (the evaluation then recomputes the
    /// angle matrix per sample).
    pub fn drifts_angles(&self) -> bool {
        self.terms().iter().any(|t| t.group() == Group::Angle)
    }

    /// Names of all parameters: the static names, then e.g. `dEr1/dT`,
    /// `dEr1/dT^2`, `sx/dT` (relative scale drift), `dalpha/dt`.
    pub fn param_names(&self) -> Vec<String> {
        let mut names = self.base.spec.param_names();
        let offset_structure = self.base.spec.structure == Structure::Offset;
        for t in self.terms() {
            let (cs, _) = self.covariates[t.cov as usize].expect("a term's covariate exists");
            let sym = cs.kind.symbol();
            let pow = if t.power == 1 {
                String::new()
            } else {
                format!("^{}", t.power)
            };
            let what = match t.group() {
                Group::Offset => format!("dEr{}", t.axis + 1),
                Group::Scale if offset_structure => "s".to_string(),
                Group::Scale => format!("s{}", ["x", "y", "z"][t.axis as usize]),
                Group::Angle => format!("d{}", ["alpha", "beta", "gamma"][t.axis as usize]),
            };
            names.push(format!("{what}/d{sym}{pow}"));
        }
        names
    }

    /// The scaled covariates `w = (c - reference) / spread` of one sample
    /// whose covariate values are `c` (0 for covariates the model lacks).
    #[inline]
    pub fn scaled(&self, c: [f64; MAX_COVARIATES]) -> [f64; MAX_COVARIATES] {
        let mut w = [0.0; MAX_COVARIATES];
        for (k, cov) in self.covariates.iter().enumerate() {
            if let Some((_, b)) = cov {
                w[k] = (c[k] - b.reference) / b.spread;
            }
        }
        w
    }

    /// The shift `Σ D w^p` of each static internal parameter at scaled
    /// covariates `w`, for the drift coefficients `p[n_static..]`.
    #[inline]
    pub fn shifts(&self, p: &[f64], w: [f64; MAX_COVARIATES]) -> [f64; MAX_PARAMS] {
        let ns = self.n_static();
        let mut shift = [0.0; MAX_PARAMS];
        for (k, t) in self.terms().iter().enumerate() {
            shift[t.target as usize] += p[ns + k] * w[t.cov as usize].powi(t.power as i32);
        }
        shift
    }

    /// Magnitude `|B'|` in basis units of a reading `t` (basis units) at
    /// scaled covariates `w`, and its gradient (length
    /// [`DriftModel::n_params`]) when asked: the static gradient at the
    /// shifted parameters, and for each drift term its target's column
    /// times `w^p`. `prep` is [`BasisModel::prepare`] at the static
    /// parameters `p[..n_static]`.
    #[inline]
    pub fn magnitude(
        &self,
        prep: &super::Prepared,
        p: &[f64],
        t: [f64; 3],
        w: [f64; MAX_COVARIATES],
        grad: Option<&mut [f64]>,
    ) -> f64 {
        let shift = self.shifts(p, w);
        let at = prep.shifted(&shift, self.drifts_angles());
        let ns = self.n_static();
        match grad {
            None => at.magnitude(t, None),
            Some(g) => {
                let mag = at.magnitude(t, Some(&mut g[..ns]));
                for (k, term) in self.terms().iter().enumerate() {
                    g[ns + k] =
                        g[term.target as usize] * w[term.cov as usize].powi(term.power as i32);
                }
                mag
            }
        }
    }

    /// [`DriftModel::magnitude`] for [`LANES`] readings at once
    /// (`t[axis][lane]`, scaled covariates `w[covariate][lane]`), with the
    /// gradient written to `grad[param][lane]` (rows from
    /// [`DriftModel::n_params`] on are left as they are), for models whose
    /// drifts move only offsets and scale factors (not
    /// [`DriftModel::drifts_angles`]). Per lane, the offsets `u_i` and the
    /// constant scale coefficients `q_i0` carry their shifts `Σ D w^p`, and
    /// the formulas are those of [`super::Prepared::magnitude`]; a drift
    /// column is its target's column times `w^p`. Laid out by lane, every
    /// operation becomes a vector instruction (the AVX kernels of
    /// `DriftProblem`). Agrees with
    /// [`DriftModel::magnitude`] to rounding (`w^p` is formed by products,
    /// not `powi`).
    #[inline(always)]
    pub fn magnitude_lanes<const P: usize>(
        &self,
        prep: &super::Prepared,
        p: &[f64],
        t: &[Lanes; 3],
        w: &[Lanes; MAX_COVARIATES],
        grad: Option<&mut [Lanes; P]>,
    ) -> Lanes {
        debug_assert!(
            !self.drifts_angles(),
            "angle drifts take the per-sample path"
        );
        let ns = self.n_static();
        // w^p per covariate, p = 1..MAX_COVARIATE_ORDER.
        let mut pw = [[[0.0; LANES]; MAX_COVARIATE_ORDER]; MAX_COVARIATES];
        for c in 0..MAX_COVARIATES {
            pw[c][0] = w[c];
            for k in 1..MAX_COVARIATE_ORDER {
                pw[c][k] = lane(|l| pw[c][k - 1][l] * w[c][l]);
            }
        }
        let mut du = [[0.0; LANES]; 3];
        let mut dq = [[0.0; LANES]; 3];
        for (k, term) in self.terms().iter().enumerate() {
            let d = p[ns + k];
            let x = &pw[term.cov as usize][term.power as usize - 1];
            match term.group() {
                Group::Offset => {
                    let a = term.axis as usize;
                    du[a] = lane(|l| du[a][l] + d * x[l]);
                }
                _ => {
                    // The offset structure's common scale shifts every axis.
                    for i in 0..3 {
                        if prep.scale_start[i] == term.target as usize {
                            dq[i] = lane(|l| dq[i][l] + d * x[l]);
                        }
                    }
                }
            }
        }
        let u = axes(|i| lane(|l| prep.u[i] + du[i][l]));
        let d = axes(|i| lane(|l| t[i][l] - u[i][l]));
        let s = axes(|i| {
            let q = &prep.q[i];
            let mut acc = [0.0; LANES];
            for &c in q[1..].iter().rev() {
                acc = lane(|l| acc[l] * t[i][l] + c);
            }
            lane(|l| acc[l] * t[i][l] + (q[0] + dq[i][l]))
        });
        let Some(grad) = grad else {
            return prep.lanes_from::<P>(t, &d, &s, None);
        };
        let mag = prep.lanes_from(t, &d, &s, Some(&mut *grad));
        for (k, term) in self.terms().iter().enumerate() {
            let x = &pw[term.cov as usize][term.power as usize - 1];
            let gt = grad[term.target as usize];
            grad[ns + k] = lane(|l| gt[l] * x[l]);
        }
        mag
    }

    /// The static model's parameters at the reference (the drift terms
    /// dropped) and the drift coefficients in plain units (see the module
    /// documentation), per covariate.
    pub fn to_plain(&self, p: &[f64]) -> (Params, Vec<DriftGroups>) {
        let ns = self.n_static();
        let params = self.base.to_params(&p[..ns]);
        let flat = self.plain_values(p);
        let groups = self.group_values(&flat[ns..]);
        (params, groups)
    }

    /// Drift-term values (in term order) split into [`DriftGroups`], one
    /// per covariate.
    pub fn group_values(&self, values: &[f64]) -> Vec<DriftGroups> {
        let offset_structure = self.base.spec.structure == Structure::Offset;
        let mut out = Vec::new();
        for (c, cov) in self.covariates.iter().enumerate() {
            let Some((cs, _)) = cov else { break };
            let empty = || Some([0; 3].map(|_| vec![0.0; cs.order]));
            let mut g = DriftGroups {
                offset: cs.terms.offset.then(empty).flatten(),
                scale: cs.terms.scale.then(empty).flatten(),
                angles_deg: cs.terms.angles.then(empty).flatten(),
            };
            for (k, t) in self.terms().iter().enumerate() {
                if t.cov as usize != c {
                    continue;
                }
                let slot = match t.group() {
                    Group::Offset => g.offset.as_mut(),
                    Group::Scale => g.scale.as_mut(),
                    Group::Angle => g.angles_deg.as_mut(),
                }
                .expect("the group of a term is enabled");
                let axes = if t.group() == Group::Scale && offset_structure {
                    0..3
                } else {
                    t.axis as usize..t.axis as usize + 1
                };
                for a in axes {
                    slot[a][t.power as usize - 1] = values[k];
                }
            }
            out.push(g);
        }
        out
    }

    /// All parameters in plain units, in parameter order: the static ones
    /// as [`BasisModel::paper_jacobian`] converts them (without the centre
    /// on the offsets), then the drift coefficients `d`, `s`, `a`.
    fn plain_values(&self, p: &[f64]) -> Vec<f64> {
        let ns = self.n_static();
        let g = self.base.paper_jacobian();
        let mut v: Vec<f64> = (0..ns)
            .map(|i| (0..ns).map(|j| g[i * ns + j] * p[j]).sum())
            .collect();
        for (k, t) in self.terms().iter().enumerate() {
            v.push(self.term_factor(t, &v) * p[ns + k]);
        }
        v
    }

    /// The factor from an internal drift coefficient to its plain unit;
    /// `plain` holds the static parameters in paper units (for `k_i0`).
    fn term_factor(&self, t: &Term, plain: &[f64]) -> f64 {
        let b = self.base.basis;
        let (_, cb) = self.covariates[t.cov as usize].expect("a term's covariate exists");
        let per = cb.spread.powi(t.power as i32);
        match t.group() {
            Group::Offset => b.radius / per,
            Group::Scale => b.f_scale / b.radius / (plain[t.target as usize] * per),
            Group::Angle => 180.0 / std::f64::consts::PI / per,
        }
    }

    /// The derivative `G` (row-major, P × P) of the plain-unit parameters
    /// with respect to the internal ones at `p`: the static block of
    /// [`BasisModel::paper_jacobian`]; a drift row is its factor on the
    /// diagonal, and a scale drift `s = c·D/k_i0` also has `-s/k_i0` times
    /// the row of `k_i0`. `G C Gᵀ` is the covariance in plain units (to first
    /// order; exact for all but the scale drifts).
    pub fn paper_jacobian(&self, p: &[f64]) -> Vec<f64> {
        let ns = self.n_static();
        let n = self.n_params();
        let gs = self.base.paper_jacobian();
        let plain = self.plain_values(p);
        let mut g = vec![0.0; n * n];
        for i in 0..ns {
            g[i * n..i * n + ns].copy_from_slice(&gs[i * ns..(i + 1) * ns]);
        }
        for (k, t) in self.terms().iter().enumerate() {
            let row = ns + k;
            g[row * n + row] = self.term_factor(t, &plain);
            if t.group() == Group::Scale {
                let target = t.target as usize;
                let factor = -plain[row] / plain[target];
                for j in 0..ns {
                    g[row * n + j] += factor * gs[target * ns + j];
                }
            }
        }
        g
    }
}

pub(crate) use super::drift::check_drift;
pub use super::drift::{
    params_at, rms_after_drift, Covariate, DriftGroups, Outside, OutsideCounts,
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Basis;

    fn model(spec: &str, terms: &str, order: usize, two: bool) -> DriftModel {
        let base = BasisModel {
            spec: spec.parse().unwrap(),
            basis: Basis {
                center: [-1000.0, -800.0, -820.0],
                radius: 50_000.0,
                f_scale: 49_000.0,
            },
        };
        let t = CovariateSpec {
            kind: CovariateKind::Temperature,
            order,
            terms: terms.parse().unwrap(),
        };
        let mut covs = vec![(
            t,
            CovariateBasis {
                reference: 25.0,
                spread: 10.0,
            },
        )];
        if two {
            covs.push((
                CovariateSpec {
                    kind: CovariateKind::Time,
                    order: 1,
                    terms: DriftTerms::default(),
                },
                CovariateBasis {
                    reference: 100.0,
                    spread: 50.0,
                },
            ));
        }
        DriftModel::new(base, &covs).unwrap()
    }

    fn point(m: &DriftModel) -> Vec<f64> {
        let mut p = m.base.from_params(&crate::sim::simulate::mag3300_params());
        for (j, pj) in p.iter_mut().enumerate() {
            *pj += 0.01 * (j as f64 + 1.0).sin();
        }
        for k in 0..m.terms().len() {
            p.push(0.003 * (k as f64 + 2.0).cos());
        }
        p
    }

    /// The analytic gradient of the drift model against central finite
    /// differences, for every structure, with angles, order 3 and two
    /// covariates.
    #[test]
    fn drift_jacobian_matches_finite_differences() {
        for (spec, terms, order, two) in [
            ("offset", "offset,scale", 1, false),
            ("diag", "offset,scale", 2, true),
            ("linear", "offset,scale,angles", 3, false),
            ("poly3", "offset,scale", 1, true),
            ("poly2,0,3", "scale,angles", 2, true),
            ("diag-poly2", "offset", 1, false),
        ] {
            let m = model(spec, terms, order, two);
            let p = point(&m);
            let n = m.n_params();
            assert_eq!(m.param_names().len(), n);
            for (t, c) in [
                ([0.7, -0.4, 0.6], [31.0, 80.0]),
                ([-0.2, 0.9, -0.3], [12.0, 170.0]),
            ] {
                let w = m.scaled(c);
                let prep = m.base.prepare(&p[..m.n_static()]);
                let mut grad = vec![0.0; n];
                m.magnitude(&prep, &p, t, w, Some(&mut grad));
                for j in 0..n {
                    let h = 1e-6;
                    let mut pp = p.clone();
                    pp[j] += h;
                    let fp = m.magnitude(&m.base.prepare(&pp[..m.n_static()]), &pp, t, w, None);
                    pp[j] -= 2.0 * h;
                    let fm = m.magnitude(&m.base.prepare(&pp[..m.n_static()]), &pp, t, w, None);
                    let fd = (fp - fm) / (2.0 * h);
                    assert!(
                        (grad[j] - fd).abs() < 1e-8,
                        "{spec} {terms}: d/d{} analytic {} fd {fd}",
                        m.param_names()[j],
                        grad[j]
                    );
                }
            }
        }
    }

    /// The plain-unit coefficients reproduce the internal model: applying
    /// `params_at` to a raw reading gives the basis magnitude times f_scale.
    #[test]
    fn plain_coefficients_reproduce_the_internal_model() {
        for (spec, terms, order, two) in [
            ("offset", "offset,scale", 2, false),
            ("linear", "offset,scale,angles", 3, true),
            ("poly3", "offset,scale", 1, true),
        ] {
            let m = model(spec, terms, order, two);
            let p = point(&m);
            let (params, groups) = m.to_plain(&p);
            let covs: Vec<Covariate> = groups
                .into_iter()
                .enumerate()
                .map(|(c, g)| {
                    let (cs, cb) = m.covariates[c].unwrap();
                    Covariate {
                        kind: cs.kind,
                        column: "c".into(),
                        unit: "K".into(),
                        reference: cb.reference,
                        range: [f64::MIN, f64::MAX],
                        coefficients: g,
                        std_errors: None,
                    }
                })
                .collect();
            let prep = m.base.prepare(&p[..m.n_static()]);
            for (raw, c) in [
                ([30_000.0, -20_000.0, 35_000.0], [41.0, 20.0]),
                ([-45_000.0, 1000.0, -5000.0], [5.0, 250.0]),
            ] {
                let u: Vec<f64> = covs
                    .iter()
                    .enumerate()
                    .map(|(k, cv)| cv.offset_of(c[k], Outside::Extrapolate).0)
                    .collect();
                let plain = super::super::norm(params_at(&params, &covs, &u).apply(raw));
                let internal = m.magnitude(&prep, &p, m.base.to_basis(raw), m.scaled(c), None)
                    * m.base.basis.f_scale;
                assert!(
                    (plain - internal).abs() < 1e-9 * internal,
                    "{spec}: {plain} vs {internal}"
                );
            }
        }
    }

    /// A covariate basis that cannot be fitted names what is wrong with
    /// the column's values, not "does not vary (spread inf)".
    #[test]
    fn a_bad_basis_names_the_values() {
        let base = model("linear", "offset", 1, false).base;
        let spec = CovariateSpec {
            kind: CovariateKind::Temperature,
            order: 1,
            terms: DriftTerms::default(),
        };
        let err = |reference: f64, spread: f64| {
            DriftModel::new(base, &[(spec, CovariateBasis { reference, spread })])
                .unwrap_err()
                .to_string()
        };
        let e = err(1e300, f64::INFINITY);
        assert!(
            e.contains("too large") && !e.contains("does not vary"),
            "{e}"
        );
        let e = err(f64::NAN, f64::NAN);
        assert!(e.contains("not a number"), "{e}");
        let e = err(25.0, 0.0);
        assert!(e.contains("does not vary (all values 25"), "{e}");
        assert!(check_values(CovariateKind::Temperature, "T", &[1.0, 2.0]).is_ok());
        let e = check_values(CovariateKind::Temperature, "T", &[1.0, f64::NAN, 3.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("'T'") && e.contains("sample 2 of 3"), "{e}");
    }

    #[test]
    fn terms_parse_and_validate() {
        assert_eq!(
            "offset,scale".parse::<DriftTerms>().unwrap(),
            DriftTerms::default()
        );
        assert!("offset,drift".parse::<DriftTerms>().is_err());
        let cs = CovariateSpec {
            kind: CovariateKind::Temperature,
            order: 1,
            terms: "angles".parse().unwrap(),
        };
        assert!(cs.validate(&ModelSpec::DIAG).is_err());
        assert!(cs.validate(&ModelSpec::LINEAR).is_ok());
        let bad = CovariateSpec { order: 4, ..cs };
        assert!(bad.validate(&ModelSpec::LINEAR).is_err());
    }
}
