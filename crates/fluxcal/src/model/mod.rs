//! The calibration models of Pang et al. (2013) and their parameters.
//!
//! A model maps a raw reading `m = (m1, m2, m3)` to a calibrated vector
//! (paper eq. 2 and 7):
//!
//! ```text
//! B = T(alpha, beta, gamma) · diag(k1(m1), k2(m2), k3(m3)) · (m - e)
//!
//!          | cos a   cos g sin b   0 |
//! T     =  |   0     cos g cos b   0 |          (paper eq. 1)
//!          | sin a      sin g      1 |
//!
//! k_i(m_i) = k_i0 + k_i1 m_i + k_i2 m_i² + k_i3 m_i³   (paper eq. 6)
//! ```
//!
//! `e = (Er1, Er2, Er3)` are the offsets. With every polynomial of order 0 this
//! is the 9-parameter linear model (eq. 2); with order 3 on every axis it is
//! the paper's 18-parameter model. Two restricted structures are nested below
//! the linear model: [`Structure::Diag`] (angles fixed at 0: offsets and three
//! scale factors) and [`Structure::Offset`] (offsets and one common scale).
//!
//! [`Params`] holds the parameters exactly as paper Table I prints them:
//! `k[i][n]` in (input unit)^-n, a polynomial in the *raw* reading. The fit
//! works in a better-conditioned basis ([`Basis`]) and converts exactly.

pub mod alignment;
mod basis;
pub mod corrector;
pub mod covariate;
mod drift;
pub mod metrics;
pub mod naming;
mod params;

pub(crate) use basis::{axes, lane};
pub use basis::{Basis, BasisModel, Lanes, Prepared};
pub(crate) use params::{angle_matrix, horner};
pub use params::{norm, Applier, ParamEntry, Params};

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Highest polynomial order of a scale factor (the paper uses 3).
pub const MAX_ORDER: usize = 3;
/// Largest number of parameters any model has (poly3: 12 + 3 + 3).
pub const MAX_PARAMS: usize = 3 * (MAX_ORDER + 1) + 6;

/// Which of the linear-model parameters are free.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Structure {
    /// Offsets plus one common scale factor (4 parameters): hard iron only.
    Offset,
    /// Offsets plus one scale factor per axis, axes orthogonal (6 parameters
    /// at order 0).
    Diag,
    /// Offsets, three scale factors and the three angles of paper eq. 2
    /// (9 parameters at order 0): full soft iron up to a rotation.
    Full,
}

/// A calibration model: its structure and the polynomial order of each
/// axis's scale factor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ModelSpec {
    /// Which linear parameters are free.
    pub structure: Structure,
    /// Polynomial order of `k_x`, `k_y`, `k_z` (0 = constant scale factor).
    pub orders: [usize; 3],
}

impl ModelSpec {
    /// `offset`: offsets plus one common scale (4 parameters).
    pub const OFFSET: ModelSpec = ModelSpec {
        structure: Structure::Offset,
        orders: [0; 3],
    };
    /// `diag`: offsets plus three scale factors (6 parameters).
    pub const DIAG: ModelSpec = ModelSpec {
        structure: Structure::Diag,
        orders: [0; 3],
    };
    /// `linear`: paper eq. 2 (9 parameters).
    pub const LINEAR: ModelSpec = ModelSpec {
        structure: Structure::Full,
        orders: [0; 3],
    };

    /// `polyN`: paper eq. 6–7 with every scale factor of order `n`
    /// (`poly3` is the paper's 18-parameter model).
    pub fn poly(n: usize) -> Result<ModelSpec> {
        ModelSpec::full_with_orders([n, n, n])
    }

    /// The full structure with a polynomial order per axis, e.g. `[3, 3, 1]`.
    pub fn full_with_orders(orders: [usize; 3]) -> Result<ModelSpec> {
        let spec = ModelSpec {
            structure: Structure::Full,
            orders,
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Checks the orders are in range and fit the structure.
    pub fn validate(&self) -> Result<()> {
        if let Some(o) = self.orders.iter().find(|&&o| o > MAX_ORDER) {
            return Err(Error::option(
                "orders",
                format!("polynomial order {o} is above the highest supported order {MAX_ORDER}"),
            ));
        }
        if self.structure == Structure::Offset && self.orders != [0; 3] {
            return Err(Error::option("orders", "the 'offset' model has one common constant scale factor; use 'diag' or 'linear' with per-axis orders for polynomial scale factors"));
        }
        Ok(())
    }

    /// Number of free parameters.
    pub fn n_params(&self) -> usize {
        let scales = match self.structure {
            Structure::Offset => 1,
            _ => self.orders.iter().map(|o| o + 1).sum(),
        };
        let angles = if self.structure == Structure::Full {
            3
        } else {
            0
        };
        scales + angles + 3
    }

    /// Whether any scale factor is a polynomial of order above 0.
    pub fn is_polynomial(&self) -> bool {
        self.orders.iter().any(|&o| o > 0)
    }

    /// The same structure with orders capped at `max` per axis (used for the
    /// continuation from lower to higher orders).
    pub fn capped(&self, max: usize) -> ModelSpec {
        ModelSpec {
            structure: self.structure,
            orders: self.orders.map(|o| o.min(max)),
        }
    }

    /// The parameters in the order of the parameter vector: the scale
    /// coefficients axis by axis (the offset structure's one common scale),
    /// the angles for the full structure, then the offsets.
    ///
    /// ```
    /// use fluxcal::model::ParamKind;
    /// use fluxcal::ModelSpec;
    ///
    /// let kinds = ModelSpec::DIAG.param_kinds();
    /// assert_eq!(kinds[0], ParamKind::Scale { axis: 0, power: 0 });
    /// assert_eq!(kinds[3], ParamKind::Offset(0));
    /// assert_eq!(ModelSpec::OFFSET.param_kinds()[0], ParamKind::CommonScale);
    /// ```
    pub fn param_kinds(&self) -> Vec<ParamKind> {
        let mut kinds = Vec::with_capacity(self.n_params());
        match self.structure {
            Structure::Offset => kinds.push(ParamKind::CommonScale),
            _ => {
                for (axis, o) in self.orders.into_iter().enumerate() {
                    kinds.extend((0..=o).map(|power| ParamKind::Scale { axis, power }));
                }
            }
        }
        if self.structure == Structure::Full {
            kinds.extend((0..3).map(ParamKind::Angle));
        }
        kinds.extend((0..3).map(ParamKind::Offset));
        kinds
    }

    /// Names of the parameters in the order of the parameter vector
    /// ([`ModelSpec::param_kinds`]), e.g.
    /// `kx0, kx1, ky0, ..., alpha, beta, gamma, Er1, Er2, Er3`.
    pub fn param_names(&self) -> Vec<String> {
        self.param_kinds().iter().map(ParamKind::name).collect()
    }

    /// Splits a vector in parameter order (values, standard errors, ...) into
    /// the layout of [`Params`]: per-axis scale coefficients (the offset
    /// structure's common scale repeated on each axis), the angles when the
    /// structure has them, and the offsets.
    pub fn split(&self, values: &[f64]) -> ParamLayout {
        let k = match self.structure {
            Structure::Offset => [0; 3].map(|_| vec![values[0]]),
            _ => [0, 1, 2].map(|i| {
                let s0 = self.scale_start(i);
                values[s0..=s0 + self.orders[i]].to_vec()
            }),
        };
        let angles = (self.structure == Structure::Full).then(|| {
            let a0 = self.angles_start();
            [values[a0], values[a0 + 1], values[a0 + 2]]
        });
        let o = self.offsets_start();
        ParamLayout {
            k,
            angles,
            offset: [values[o], values[o + 1], values[o + 2]],
        }
    }

    /// The inverse of [`ModelSpec::split`]: `params` as a vector in
    /// [`ModelSpec::param_names`] order (paper units; coefficients above
    /// the model's orders and angles it does not hold are dropped, missing
    /// ones are zero; the offset structure's common scale is `k[0][0]`).
    pub fn values(&self, params: &Params) -> Vec<f64> {
        self.param_kinds()
            .iter()
            .map(|kind| kind.value_in(params))
            .collect()
    }

    /// The [`Params`] of a vector in [`ModelSpec::param_names`] order.
    pub fn params_of(&self, values: &[f64]) -> Params {
        let l = self.split(values);
        let [alpha_deg, beta_deg, gamma_deg] = l.angles.unwrap_or([0.0; 3]);
        Params {
            k: l.k,
            alpha_deg,
            beta_deg,
            gamma_deg,
            offset: l.offset,
        }
    }

    /// Index of the first scale coefficient of `axis` in the parameter vector.
    fn scale_start(&self, axis: usize) -> usize {
        match self.structure {
            Structure::Offset => 0,
            _ => self.orders[..axis].iter().map(|o| o + 1).sum(),
        }
    }

    /// Index of the first angle (alpha), for the full structure.
    fn angles_start(&self) -> usize {
        match self.structure {
            Structure::Offset => 1,
            _ => self.orders.iter().map(|o| o + 1).sum(),
        }
    }

    /// Index of the first offset.
    fn offsets_start(&self) -> usize {
        self.n_params() - 3
    }
}

impl fmt::Display for ModelSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [a, b, c] = self.orders;
        match (self.structure, a == b && b == c) {
            (Structure::Offset, _) => write!(f, "offset"),
            (Structure::Diag, true) if a == 0 => write!(f, "diag"),
            (Structure::Diag, true) => write!(f, "diag-poly{a}"),
            (Structure::Diag, false) => write!(f, "diag-poly{a},{b},{c}"),
            (Structure::Full, true) if a == 0 => write!(f, "linear"),
            (Structure::Full, true) => write!(f, "poly{a}"),
            (Structure::Full, false) => write!(f, "poly{a},{b},{c}"),
        }
    }
}

impl FromStr for ModelSpec {
    type Err = Error;

    /// Parses `offset`, `diag`, `linear`, `poly1`..`poly3`, `poly3,3,1`
    /// (orders per axis) and `diag-poly3` / `diag-poly3,3,1`.
    fn from_str(s: &str) -> Result<ModelSpec> {
        let bad = || {
            Error::option(
"model", format!(
                "unknown model '{s}': expected offset, diag, linear, poly1, poly2, poly3, or polyA,B,C with one order per axis (e.g. poly3,3,1)"
            ))
        };
        let (structure, rest) = match s {
            "offset" => return Ok(ModelSpec::OFFSET),
            "diag" => return Ok(ModelSpec::DIAG),
            "linear" => return Ok(ModelSpec::LINEAR),
            _ => match s.strip_prefix("diag-poly") {
                Some(rest) => (Structure::Diag, rest),
                None => (Structure::Full, s.strip_prefix("poly").ok_or_else(bad)?),
            },
        };
        let orders: Vec<usize> = rest
            .split(',')
            .map(|t| t.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        let orders = match orders.as_slice() {
            [n] => [*n; 3],
            [a, b, c] => [*a, *b, *c],
            _ => return Err(bad()),
        };
        let spec = ModelSpec { structure, orders };
        spec.validate()?;
        Ok(spec)
    }
}

/// `v` rounded to `digits` significant digits for a message, without
/// trailing zeros: `713.2`, `-0.3096`, `48`, `1e300` (a message quotes a
/// value to what it means, not to the last bit of its f64).
pub(crate) fn rounded(v: f64, digits: usize) -> String {
    if !v.is_finite() || v == 0.0 {
        return format!("{v}");
    }
    let digits = digits.max(1);
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    // The exponent after rounding (9.9996 to 4 digits is 10.00).
    let e = format!("{v:.prec$e}", prec = digits - 1);
    let (mantissa, exp) = e.split_once('e').expect("an exponent format has an e");
    let exp: i32 = exp.parse().expect("an exponent is an integer");
    if !(-4..7).contains(&exp) {
        return format!("{}e{exp}", trim(mantissa.to_string()));
    }
    let decimals = (digits as i32 - 1 - exp).max(0) as usize;
    trim(format!("{v:.decimals$}"))
}

/// A parameter-ordered vector split into the layout of [`Params`]
/// (see [`ModelSpec::split`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ParamLayout {
    /// Per-axis scale-factor entries.
    pub k: [Vec<f64>; 3],
    /// `alpha, beta, gamma` entries, for the full structure.
    pub angles: Option<[f64; 3]>,
    /// Offset entries.
    pub offset: [f64; 3],
}

/// Which parameter of a calibration an entry is: the one layout of the
/// parameters that the parameter vector ([`ModelSpec::param_kinds`]), the
/// tables of parameters ([`Params::entries`]) and their names share.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParamKind {
    /// Coefficient `power` of the scale-factor polynomial of `axis` (0 = x,
    /// 1 = y, 2 = z), in (input unit)^-power: `kx0`, `ky2`, ...
    Scale {
        /// The axis, 0 to 2.
        axis: usize,
        /// The power of the raw reading it multiplies.
        power: usize,
    },
    /// The one scale factor of the offset structure, common to the axes
    /// (`k0`; [`Params`] holds it as `k[i][0]` on every axis).
    CommonScale,
    /// Angle alpha (0), beta (1) or gamma (2) of paper Fig. 1, degrees.
    Angle(usize),
    /// Offset Er1 (0), Er2 (1) or Er3 (2), input units.
    Offset(usize),
}

impl ParamKind {
    /// The parameter's name: `kx0`, `k0`, `alpha`, `Er1`, ...
    pub fn name(&self) -> String {
        match *self {
            ParamKind::Scale { axis, power } => format!("k{}{power}", ["x", "y", "z"][axis]),
            ParamKind::CommonScale => "k0".into(),
            ParamKind::Angle(i) => ["alpha", "beta", "gamma"][i].into(),
            ParamKind::Offset(i) => format!("Er{}", i + 1),
        }
    }

    /// The parameter's value in `params` (a scale coefficient above the
    /// axis's order is zero; the common scale is `k[0][0]`).
    pub fn value_in(&self, params: &Params) -> f64 {
        match *self {
            ParamKind::Scale { axis, power } => params.k[axis].get(power).copied().unwrap_or(0.0),
            ParamKind::CommonScale => params.k[0].first().copied().unwrap_or(0.0),
            ParamKind::Angle(0) => params.alpha_deg,
            ParamKind::Angle(1) => params.beta_deg,
            ParamKind::Angle(_) => params.gamma_deg,
            ParamKind::Offset(i) => params.offset[i],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::accumulate::LANES;
    use approx::assert_relative_eq;

    fn table1() -> Params {
        crate::sim::simulate::mag3300_params()
    }

    fn basis() -> Basis {
        Basis {
            center: [-1000.0, -800.0, -820.0],
            radius: 50_000.0,
            f_scale: 49_000.0,
        }
    }

    #[test]
    fn message_numbers_are_rounded() {
        let r = |v| rounded(v, 4);
        assert_eq!(r(713.2112138488783), "713.2");
        assert_eq!(r(-0.30955908455905334), "-0.3096");
        assert_eq!(r(48.0), "48");
        assert_eq!(r(9.99996), "10");
        assert_eq!(r(1e300), "1e300");
        assert_eq!(r(-1.23456e-7), "-1.235e-7");
        assert_eq!(r(1e18), "1e18");
        assert_eq!(r(0.0), "0");
        assert_eq!(r(f64::NAN), "NaN");
    }

    #[test]
    fn model_names_round_trip() {
        for s in [
            "offset",
            "diag",
            "linear",
            "poly1",
            "poly2",
            "poly3",
            "poly3,3,1",
            "diag-poly2",
            "diag-poly1,0,3",
        ] {
            let spec: ModelSpec = s.parse().unwrap();
            assert_eq!(spec.to_string(), s);
            assert_eq!(spec.param_names().len(), spec.n_params());
        }
        assert_eq!(ModelSpec::poly(3).unwrap().n_params(), 18);
        assert_eq!(ModelSpec::LINEAR.n_params(), 9);
        assert_eq!(ModelSpec::DIAG.n_params(), 6);
        assert_eq!(ModelSpec::OFFSET.n_params(), 4);
        assert!("poly4".parse::<ModelSpec>().is_err());
        assert!("cubic".parse::<ModelSpec>().is_err());
        assert!("poly3,3".parse::<ModelSpec>().is_err());
    }

    #[test]
    fn invert_is_inverse_of_apply() {
        let p = table1();
        for b in [
            [30_000.0, -20_000.0, 30_000.0],
            [-1000.0, 45_000.0, -9000.0],
        ] {
            let m = p.invert(b).unwrap();
            let back = p.apply(m);
            for i in 0..3 {
                assert_relative_eq!(back[i], b[i], max_relative = 1e-12, epsilon = 1e-9);
            }
        }
    }

    #[test]
    fn linear_apply_matches_eq2() {
        let p = Params {
            k: [vec![1.1], vec![0.9], vec![1.05]],
            alpha_deg: 1.0,
            beta_deg: -2.0,
            gamma_deg: 0.5,
            offset: [10.0, -20.0, 30.0],
        };
        let m = [1000.0, 2000.0, -3000.0];
        let (a, b, g) = (1f64.to_radians(), (-2f64).to_radians(), 0.5f64.to_radians());
        let d = [990.0, 2020.0, -3030.0];
        let expect = [
            1.1 * a.cos() * d[0] + 0.9 * g.cos() * b.sin() * d[1],
            0.9 * g.cos() * b.cos() * d[1],
            1.1 * a.sin() * d[0] + 0.9 * g.sin() * d[1] + 1.05 * d[2],
        ];
        let got = p.apply(m);
        for i in 0..3 {
            assert_relative_eq!(got[i], expect[i], max_relative = 1e-14);
        }
    }

    #[test]
    fn params_basis_conversion_round_trips() {
        let params = table1();
        let model = BasisModel {
            spec: ModelSpec::poly(3).unwrap(),
            basis: basis(),
        };
        let p = model.from_params(&params);
        let back = model.to_params(&p);
        for i in 0..3 {
            for n in 0..4 {
                assert_relative_eq!(back.k[i][n], params.k[i][n], max_relative = 1e-9);
            }
            assert_relative_eq!(back.offset[i], params.offset[i], max_relative = 1e-12);
        }
        assert_relative_eq!(back.gamma_deg, params.gamma_deg, max_relative = 1e-14);
    }

    #[test]
    fn basis_magnitude_equals_paper_magnitude() {
        let params = table1();
        for spec in ["poly3", "poly3,1,2", "linear"] {
            let model = BasisModel {
                spec: spec.parse().unwrap(),
                basis: basis(),
            };
            let p = model.from_params(&params);
            let truncated = model.to_params(&p);
            for m in [
                [30_000.0, -20_000.0, 35_000.0],
                [-45_000.0, 1000.0, -5000.0],
            ] {
                let paper = norm(truncated.apply(m)) / model.basis.f_scale;
                let internal = model.magnitude(&p, model.to_basis(m), None);
                assert_relative_eq!(paper, internal, max_relative = 1e-12);
            }
        }
    }

    /// One model of each structure, at Table I's parameters moved away from
    /// zeros so that every term is exercised: spec, model, internal point.
    fn structures() -> Vec<(&'static str, BasisModel, Vec<f64>)> {
        let params = table1();
        [
            "offset",
            "diag",
            "linear",
            "poly3",
            "poly2,0,3",
            "diag-poly2",
        ]
        .into_iter()
        .map(|spec| {
            let model = BasisModel {
                spec: spec.parse().unwrap(),
                basis: basis(),
            };
            let mut p = model.from_params(&params);
            for (j, pj) in p.iter_mut().enumerate() {
                *pj += 0.01 * (j as f64 + 1.0).sin();
            }
            (spec, model, p)
        })
        .collect()
    }

    /// The analytic Jacobian of `|B'|` against central finite differences,
    /// for every structure.
    #[test]
    fn jacobian_matches_finite_differences() {
        for (spec, model, p) in structures() {
            let n = p.len();
            for t in [[0.7, -0.4, 0.6], [-0.2, 0.9, -0.3]] {
                let mut grad = vec![0.0; n];
                model.magnitude(&p, t, Some(&mut grad));
                for j in 0..n {
                    let h = 1e-6;
                    let mut pp = p.clone();
                    pp[j] += h;
                    let fp = model.magnitude(&pp, t, None);
                    pp[j] -= 2.0 * h;
                    let fm = model.magnitude(&pp, t, None);
                    let fd = (fp - fm) / (2.0 * h);
                    assert!(
                        (grad[j] - fd).abs() < 1e-8,
                        "{spec}: d/d{} analytic {} fd {}",
                        model.spec.param_names()[j],
                        grad[j],
                        fd
                    );
                }
            }
        }
    }

    /// The vector Jacobian of `B'` against central finite differences, and
    /// `gᵀ` times it is the magnitude's gradient.
    #[test]
    fn vector_jacobian_matches_finite_differences() {
        for (spec, model, p) in structures() {
            let n = p.len();
            for t in [[0.7, -0.4, 0.6], [-0.2, 0.9, -0.3]] {
                let mut jac = vec![[0.0; 3]; n];
                let b = model.prepare(&p).vector(t, Some(&mut jac));
                let mut grad = vec![0.0; n];
                let mag = model.magnitude(&p, t, Some(&mut grad));
                assert_relative_eq!(norm(b), mag, max_relative = 1e-14);
                for j in 0..n {
                    let h = 1e-6;
                    let mut pp = p.clone();
                    pp[j] += h;
                    let bp = model.prepare(&pp).vector(t, None);
                    pp[j] -= 2.0 * h;
                    let bm = model.prepare(&pp).vector(t, None);
                    for a in 0..3 {
                        let fd = (bp[a] - bm[a]) / (2.0 * h);
                        assert!(
                            (jac[j][a] - fd).abs() < 1e-8,
                            "{spec} p{j}[{a}]: {} vs {fd}",
                            jac[j][a]
                        );
                    }
                    let g: f64 = (0..3).map(|a| b[a] / mag * jac[j][a]).sum();
                    assert!((g - grad[j]).abs() < 1e-12, "{spec} p{j}");
                }
            }
        }
    }

    /// The lane evaluation gives, lane by lane, the bits of the scalar one.
    #[test]
    fn lanes_equal_scalar_magnitude_exactly() {
        let ts = [
            [0.7, -0.4, 0.6],
            [-0.2, 0.9, -0.3],
            [0.01, 0.02, -0.99],
            [-0.5, -0.5, 0.5],
        ];
        let mut t = [[0.0; LANES]; 3];
        for (l, tl) in ts.iter().enumerate() {
            for i in 0..3 {
                t[i][l] = tl[i];
            }
        }
        for (spec, model, p) in structures() {
            let prep = model.prepare(&p);
            let mut grad = [[0.0; LANES]; MAX_PARAMS];
            let mag = prep.magnitude_lanes(&t, Some(&mut grad));
            let plain = prep.magnitude_lanes::<0>(&t, None);
            for (l, tl) in ts.iter().enumerate() {
                let mut g = vec![0.0; p.len()];
                let m = model.magnitude(&p, *tl, Some(&mut g));
                assert_eq!(m.to_bits(), mag[l].to_bits(), "{spec}");
                assert_eq!(m.to_bits(), plain[l].to_bits(), "{spec}");
                for j in 0..p.len() {
                    assert_eq!(g[j].to_bits(), grad[j][l].to_bits(), "{spec} grad {j}");
                }
            }
        }
    }

    #[test]
    fn paper_jacobian_is_derivative_of_to_params() {
        let model = BasisModel {
            spec: "poly3,2,1".parse().unwrap(),
            basis: basis(),
        };
        let p0 = model.from_params(&table1());
        let flat = |p: &Params| -> Vec<f64> {
            let mut v: Vec<f64> = p.k.iter().flatten().copied().collect();
            v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
            v.extend(p.offset);
            v
        };
        let g = model.paper_jacobian();
        let n = p0.len();
        let base = flat(&model.to_params(&p0));
        for j in 0..n {
            let mut p = p0.clone();
            p[j] += 1e-3;
            let moved = flat(&model.to_params(&p));
            for i in 0..n {
                let fd = (moved[i] - base[i]) / 1e-3;
                assert_relative_eq!(fd, g[i * n + j], max_relative = 1e-6, epsilon = 1e-30);
            }
        }
    }
}
