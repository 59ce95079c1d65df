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
pub mod corrector;
pub mod covariate;
pub mod metrics;
pub mod naming;

use crate::error::{Error, Result};
use crate::numeric::accumulate::LANES;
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

/// One parameter of a [`Params`] with its value (see [`Params::entries`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamEntry {
    /// Which parameter.
    pub kind: ParamKind,
    /// Its value (paper units: degrees, input units, (input unit)^-n).
    pub value: f64,
}

/// Calibration parameters exactly as paper Table I prints them.
///
/// `k[i][n]` is the n-th coefficient of axis i's scale factor, in
/// (input unit)^-n, as a polynomial in the raw reading `m_i`; its length is the
/// axis's order plus one. Angles are in degrees, offsets in input units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Scale-factor polynomials `[[kx0, kx1, ..], [ky0, ..], [kz0, ..]]`.
    pub k: [Vec<f64>; 3],
    /// Angle between the X axis and the U axis (paper Fig. 1), degrees.
    pub alpha_deg: f64,
    /// Angle between V and the projection of Y on the UOV plane, degrees.
    pub beta_deg: f64,
    /// Angle between the Y axis and the UOV plane, degrees.
    pub gamma_deg: f64,
    /// Offsets `[Er1, Er2, Er3]`, input units.
    pub offset: [f64; 3],
}

/// The angle matrix `T` of paper eq. 1 from angles in radians.
pub(crate) fn angle_matrix(alpha: f64, beta: f64, gamma: f64) -> [[f64; 3]; 3] {
    let (sa, ca) = alpha.sin_cos();
    let (sb, cb) = beta.sin_cos();
    let (sg, cg) = gamma.sin_cos();
    [[ca, cg * sb, 0.0], [0.0, cg * cb, 0.0], [sa, sg, 1.0]]
}

/// Horner evaluation of `c[0] + c[1] x + c[2] x² + ...`.
#[inline]
pub(crate) fn horner(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &ci| acc * x + ci)
}

impl Params {
    /// Identity calibration: unit scale, no offset, orthogonal axes.
    pub fn identity() -> Params {
        Params {
            k: [vec![1.0], vec![1.0], vec![1.0]],
            alpha_deg: 0.0,
            beta_deg: 0.0,
            gamma_deg: 0.0,
            offset: [0.0; 3],
        }
    }

    /// The parameters in paper Table I's layout, the one order every table
    /// of parameters uses: each axis's scale coefficients (`kx0`, `kx1`,
    /// ..., `kz0`, ... as long as `k[i]`), then `alpha`, `beta`, `gamma`
    /// and `Er1`..`Er3`.
    ///
    /// ```
    /// use fluxcal::model::ParamKind;
    /// use fluxcal::Params;
    ///
    /// let p = Params { k: [vec![1.0, 2e-9], vec![1.01], vec![0.99]], ..Params::identity() };
    /// let e = p.entries();
    /// let names: Vec<String> = e.iter().map(|e| e.kind.name()).collect();
    /// assert_eq!(names, ["kx0", "kx1", "ky0", "kz0", "alpha", "beta", "gamma", "Er1", "Er2", "Er3"]);
    /// assert_eq!(e[1].kind, ParamKind::Scale { axis: 0, power: 1 });
    /// assert_eq!(e[1].value, 2e-9);
    /// ```
    pub fn entries(&self) -> Vec<ParamEntry> {
        let scales = (0..3).flat_map(|axis| {
            (0..self.k[axis].len()).map(move |power| ParamKind::Scale { axis, power })
        });
        let kinds = scales
            .chain((0..3).map(ParamKind::Angle))
            .chain((0..3).map(ParamKind::Offset));
        kinds
            .map(|kind| ParamEntry {
                kind,
                value: kind.value_in(self),
            })
            .collect()
    }

    /// Polynomial order of each axis's scale factor (length of `k[i]` minus 1).
    pub fn orders(&self) -> [usize; 3] {
        [0, 1, 2].map(|i| self.k[i].len().saturating_sub(1))
    }

    /// Checks lengths and finiteness; `what` names the source in the message.
    pub fn validate(&self) -> Result<(), String> {
        for (i, k) in self.k.iter().enumerate() {
            if k.is_empty() || k.len() > MAX_ORDER + 1 {
                return Err(format!(
                    "params.k[{i}] has {} coefficients; a scale factor has 1 to {} (orders 0 to {MAX_ORDER})",
                    k.len(),
                    MAX_ORDER + 1
                ));
            }
        }
        let all = self
            .k
            .iter()
            .flatten()
            .chain([&self.alpha_deg, &self.beta_deg, &self.gamma_deg])
            .chain(&self.offset);
        if all.into_iter().any(|v| !v.is_finite()) {
            return Err("a parameter is not a finite number".into());
        }
        Ok(())
    }

    /// The angle matrix `T` of paper eq. 1.
    fn angle_matrix(&self) -> [[f64; 3]; 3] {
        angle_matrix(
            self.alpha_deg.to_radians(),
            self.beta_deg.to_radians(),
            self.gamma_deg.to_radians(),
        )
    }

    /// Calibrated vector of one raw reading (paper eq. 7), in the unit of the
    /// reference. For many readings use [`Params::applier`], which computes
    /// the angle matrix once.
    pub fn apply(&self, m: [f64; 3]) -> [f64; 3] {
        self.applier().apply(m)
    }

    /// The raw reading that calibrates to `b`: the inverse of [`Params::apply`],
    /// used to simulate a sensor with these parameters.
    ///
    /// `T` is invertible for angles below 90°, and then each axis is the
    /// scalar equation `k_i(m_i)(m_i - e_i) = (T⁻¹B)_i`, solved by Newton's
    /// method from the linear solution. Convergence is judged against the
    /// size of the whole reading, `|v_i| + |e_i| + 1`, not of `m_i` alone (a
    /// reading near zero beside a 1000 nT offset). `None` if it does not
    /// converge (a scale factor that changes sign within the range).
    pub fn invert(&self, b: [f64; 3]) -> Option<[f64; 3]> {
        let t = self.angle_matrix();
        // T = [[t00, t01, 0], [0, t11, 0], [t20, t21, 1]]: back-substitution.
        let v1 = b[1] / t[1][1];
        let v0 = (b[0] - t[0][1] * v1) / t[0][0];
        let v2 = b[2] - t[2][0] * v0 - t[2][1] * v1;
        let v = [v0, v1, v2];
        let mut m = [0.0; 3];
        for i in 0..3 {
            let k = &self.k[i];
            let e = self.offset[i];
            let scale = v[i].abs() + e.abs() + 1.0;
            let mut x = e + v[i] / *k.first()?;
            let mut done = false;
            for _ in 0..100 {
                let kx = horner(k, x);
                let dk = k
                    .iter()
                    .enumerate()
                    .skip(1)
                    .rev()
                    .fold(0.0, |acc, (n, &c)| acc * x + n as f64 * c);
                let dx = (kx * (x - e) - v[i]) / (dk * (x - e) + kx);
                if !dx.is_finite() {
                    return None;
                }
                x -= dx;
                if dx.abs() <= 1e-13 * scale {
                    done = true;
                    break;
                }
            }
            if !done {
                return None;
            }
            m[i] = x;
        }
        Some(m)
    }

    /// A precomputed form of the calibration for applying it to many readings.
    pub fn applier(&self) -> Applier<'_> {
        let padded = self.k.iter().all(|k| k.len() <= MAX_ORDER + 1).then(|| {
            [0, 1, 2].map(|i| {
                let mut c = [0.0; MAX_ORDER + 1];
                c[..self.k[i].len()].copy_from_slice(&self.k[i]);
                c
            })
        });
        Applier {
            params: self,
            t: self.angle_matrix(),
            k: padded,
            rotation: None,
        }
    }
}

/// [`Params`] with the angle matrix computed once.
#[derive(Debug, Clone)]
pub struct Applier<'a> {
    params: &'a Params,
    t: [[f64; 3]; 3],
    /// The scale polynomials zero-padded to `MAX_ORDER + 1` coefficients
    /// (a fixed-length Horner loop; leading zeros leave the value unchanged),
    /// when no axis has more.
    k: Option<[[f64; MAX_ORDER + 1]; 3]>,
    /// A rotation applied after eq. 7 (to a reference's frame).
    rotation: Option<[[f64; 3]; 3]>,
}

impl Applier<'_> {
    /// The same calibration followed by the rotation `r` (row-major; e.g.
    /// [`alignment::Alignment::matrix`]): [`Applier::apply`] then gives the
    /// components in the rotated frame. `None` leaves it as it is.
    pub fn rotated(mut self, r: Option<[[f64; 3]; 3]>) -> Self {
        self.rotation = r;
        self
    }

    /// Calibrated vector of one raw reading (paper eq. 7).
    #[inline]
    pub fn apply(&self, m: [f64; 3]) -> [f64; 3] {
        let p = self.params;
        let s = match &self.k {
            Some(k) => [
                horner(&k[0], m[0]),
                horner(&k[1], m[1]),
                horner(&k[2], m[2]),
            ],
            None => [0, 1, 2].map(|i| horner(&p.k[i], m[i])),
        };
        let v: [f64; 3] = [0, 1, 2].map(|i| s[i] * (m[i] - p.offset[i]));
        let t = &self.t;
        let b = [0, 1, 2].map(|r| t[r][0] * v[0] + t[r][1] * v[1] + t[r][2] * v[2]);
        match &self.rotation {
            None => b,
            Some(r) => alignment::rotate(r, b),
        }
    }

    /// Magnitude of the calibrated vector.
    #[inline]
    pub fn magnitude(&self, m: [f64; 3]) -> f64 {
        norm(self.apply(m))
    }
}

/// Euclidean norm of a 3-vector.
#[inline]
pub fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The well-conditioned basis the fit works in (DESIGN.md §3).
///
/// Readings are mapped to `t = (m - center) / radius` and the reference to
/// `F / f_scale`, so that every internal parameter is of order one whatever
/// the input unit, however far off centre the readings are. Internally axis
/// i's scale factor is a polynomial `s_i(t_i) = Σ q_n t_iⁿ`; it spans exactly
/// the same polynomials as the paper's `k_i(m_i)`, and
/// `k_i(m_i) = (f_scale / radius) · s_i((m_i - c_i) / radius)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Basis {
    /// Centre subtracted from the readings (input units).
    pub center: [f64; 3],
    /// Radius dividing the readings (input units).
    pub radius: f64,
    /// Typical reference magnitude dividing `F` (reference units).
    pub f_scale: f64,
}

/// Binomial coefficient for the small orders used here.
fn binomial(n: usize, k: usize) -> f64 {
    (0..k).fold(1.0, |acc, j| acc * (n - j) as f64 / (j + 1) as f64)
}

/// A model in a basis: evaluation, analytic Jacobian and the exact conversion
/// between internal parameters and [`Params`].
///
/// Internal parameter vector, in [`ModelSpec::param_names`] order:
/// `q` (scale coefficients in `t`), then `alpha, beta, gamma` in radians (full
/// structure only), then `u`, the offsets in basis units (`e = c + r u`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BasisModel {
    /// The model.
    pub spec: ModelSpec,
    /// The basis.
    pub basis: Basis,
}

impl BasisModel {
    /// Magnitude `|B'|` of the calibrated vector in basis units for a reading
    /// `t` already in basis units; fills `grad` (length
    /// [`ModelSpec::n_params`]) with `∂|B'|/∂p` when given. The formulas are
    /// those of [`Prepared::magnitude`]; to evaluate many readings at the
    /// same `p`, call [`BasisModel::prepare`] once instead.
    #[inline]
    pub fn magnitude(&self, p: &[f64], t: [f64; 3], grad: Option<&mut [f64]>) -> f64 {
        self.prepare(p).magnitude(t, grad)
    }

    /// The model at parameters `p` with everything that does not depend on
    /// the reading computed once: the parameter layout, the scale
    /// polynomials and the angle matrix with its sines and cosines.
    pub fn prepare(&self, p: &[f64]) -> Prepared {
        let spec = &self.spec;
        let n = spec.n_params();
        assert_eq!(p.len(), n, "parameter vector of the wrong length");
        let o = spec.offsets_start();
        let mut q = [[0.0; MAX_ORDER + 1]; 3];
        let mut scale_start = [0; 3];
        let mut orders = [0; 3];
        for i in 0..3 {
            scale_start[i] = spec.scale_start(i);
            if spec.structure != Structure::Offset {
                orders[i] = spec.orders[i];
            }
            let s0 = scale_start[i];
            q[i][..=orders[i]].copy_from_slice(&p[s0..=s0 + orders[i]]);
        }
        let a0 = spec.angles_start();
        let trig = (spec.structure == Structure::Full).then(|| {
            let (sa, ca) = p[a0].sin_cos();
            let (sb, cb) = p[a0 + 1].sin_cos();
            let (sg, cg) = p[a0 + 2].sin_cos();
            [sa, ca, sb, cb, sg, cg]
        });
        let tm = trig_matrix(trig);
        let angles = match spec.structure {
            Structure::Full => [p[a0], p[a0 + 1], p[a0 + 2]],
            _ => [0.0; 3],
        };
        Prepared {
            structure: spec.structure,
            n,
            orders,
            scale_start,
            q,
            angles_start: a0,
            offsets_start: o,
            u: [p[o], p[o + 1], p[o + 2]],
            tm,
            trig,
            angles,
        }
    }

    /// Reading in basis units.
    #[inline]
    pub fn to_basis(&self, m: [f64; 3]) -> [f64; 3] {
        let b = &self.basis;
        let inv = 1.0 / b.radius;
        [
            (m[0] - b.center[0]) * inv,
            (m[1] - b.center[1]) * inv,
            (m[2] - b.center[2]) * inv,
        ]
    }

    /// [`BasisModel::to_basis`] for [`LANES`] readings, as `t[axis][lane]`.
    #[inline(always)]
    pub fn to_basis_lanes(&self, m: &[[f64; 3]; LANES]) -> [Lanes; 3] {
        let b = &self.basis;
        let inv = 1.0 / b.radius;
        axes(|i| lane(|l| (m[l][i] - b.center[i]) * inv))
    }

    /// The linear map `G` (row-major, P × P) with `paper = G · internal + const`:
    /// its rows give the derivative of each paper-unit parameter (k in
    /// (input unit)^-n, angles in degrees, offsets in input units) with
    /// respect to the internal parameters. The conversion is exactly linear,
    /// so `G C Gᵀ` is the covariance in paper units.
    pub fn paper_jacobian(&self) -> Vec<f64> {
        let spec = &self.spec;
        let n = spec.n_params();
        let Basis {
            center,
            radius: r,
            f_scale,
        } = self.basis;
        let mut g = vec![0.0; n * n];
        match spec.structure {
            Structure::Offset => g[0] = f_scale / r,
            _ => {
                for i in 0..3 {
                    let s0 = spec.scale_start(i);
                    for kn in 0..=spec.orders[i] {
                        for j in kn..=spec.orders[i] {
                            let v =
                                f_scale / r * binomial(j, kn) * (-center[i]).powi((j - kn) as i32)
                                    / r.powi(j as i32);
                            g[(s0 + kn) * n + s0 + j] = v;
                        }
                    }
                }
            }
        }
        if spec.structure == Structure::Full {
            let a0 = spec.angles_start();
            for a in a0..a0 + 3 {
                g[a * n + a] = 180.0 / std::f64::consts::PI;
            }
        }
        let o = spec.offsets_start();
        for i in o..o + 3 {
            g[i * n + i] = r;
        }
        g
    }

    /// Converts internal parameters to [`Params`] (re-expanding each
    /// polynomial in `t = (m - c)/r` into one in `m`).
    pub fn to_params(&self, p: &[f64]) -> Params {
        // The conversion is exactly linear: paper = G p + (centre on the offsets).
        let n = p.len();
        let g = self.paper_jacobian();
        let flat: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| g[i * n + j] * p[j]).sum())
            .collect();
        let split = self.spec.split(&flat);
        let [alpha_deg, beta_deg, gamma_deg] = split.angles.unwrap_or([0.0; 3]);
        let c = self.basis.center;
        Params {
            k: split.k,
            alpha_deg,
            beta_deg,
            gamma_deg,
            offset: [0, 1, 2].map(|i| c[i] + split.offset[i]),
        }
    }

    /// Converts [`Params`] to internal parameters of this model. Coefficients
    /// above the model's orders, and angles the structure does not hold, are
    /// dropped; missing coefficients are zero. For the offset structure the
    /// common scale is the mean of the three `k_i0`.
    pub fn from_params(&self, params: &Params) -> Vec<f64> {
        let spec = &self.spec;
        let Basis {
            center,
            radius: r,
            f_scale,
        } = self.basis;
        let mut p = vec![0.0; spec.n_params()];
        match spec.structure {
            Structure::Offset => {
                p[0] = params
                    .k
                    .iter()
                    .map(|k| k.first().copied().unwrap_or(0.0))
                    .sum::<f64>()
                    / 3.0
                    * r
                    / f_scale
            }
            _ => {
                for i in 0..3 {
                    let s0 = spec.scale_start(i);
                    let kk = &params.k[i];
                    for j in 0..=spec.orders[i] {
                        let sum: f64 = (j..kk.len())
                            .map(|n| kk[n] * binomial(n, j) * center[i].powi((n - j) as i32))
                            .sum();
                        p[s0 + j] = sum * r.powi(j as i32) * r / f_scale;
                    }
                }
            }
        }
        if spec.structure == Structure::Full {
            let a0 = spec.angles_start();
            p[a0] = params.alpha_deg.to_radians();
            p[a0 + 1] = params.beta_deg.to_radians();
            p[a0 + 2] = params.gamma_deg.to_radians();
        }
        let o = spec.offsets_start();
        for i in 0..3 {
            p[o + i] = (params.offset[i] - center[i]) / r;
        }
        p
    }
}

/// A [`BasisModel`] at fixed internal parameters (from
/// [`BasisModel::prepare`]): evaluates many readings without recomputing the
/// layout or the sines and cosines of the angles per reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prepared {
    structure: Structure,
    n: usize,
    /// Polynomial order per axis (0 for the offset structure's common scale).
    orders: [usize; 3],
    scale_start: [usize; 3],
    /// Scale coefficients `q_in`, zero above the axis's order.
    q: [[f64; MAX_ORDER + 1]; 3],
    angles_start: usize,
    offsets_start: usize,
    /// Offsets in basis units.
    u: [f64; 3],
    /// The angle matrix `T` (identity without angles).
    tm: [[f64; 3]; 3],
    /// `sin, cos` of alpha, beta, gamma (full structure only).
    trig: Option<[f64; 6]>,
    /// alpha, beta, gamma in radians (zero without angles).
    angles: [f64; 3],
}

/// The angle matrix `T` from the sines and cosines of alpha, beta, gamma
/// (the identity without angles).
#[inline]
fn trig_matrix(trig: Option<[f64; 6]>) -> [[f64; 3]; 3] {
    match trig {
        Some([sa, ca, sb, cb, sg, cg]) => [[ca, cg * sb, 0.0], [0.0, cg * cb, 0.0], [sa, sg, 1.0]],
        None => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    }
}

impl Prepared {
    /// The model at the internal parameters plus `shift` (indexed like
    /// them), for the parameters a drift can move
    /// ([`covariate::DriftModel`]): the constant scale coefficients, the
    /// offsets and, when `angles`, the angles (their sines and cosines are
    /// then recomputed).
    #[inline]
    pub fn shifted(&self, shift: &[f64; MAX_PARAMS], angles: bool) -> Prepared {
        let mut out = *self;
        for i in 0..3 {
            out.q[i][0] += shift[self.scale_start[i]];
            out.u[i] += shift[self.offsets_start + i];
        }
        if angles && self.trig.is_some() {
            let a0 = self.angles_start;
            let a = [0, 1, 2].map(|j| self.angles[j] + shift[a0 + j]);
            let (sa, ca) = a[0].sin_cos();
            let (sb, cb) = a[1].sin_cos();
            let (sg, cg) = a[2].sin_cos();
            out.trig = Some([sa, ca, sb, cb, sg, cg]);
            out.tm = trig_matrix(out.trig);
            out.angles = a;
        }
        out
    }

    /// Number of parameters (the length `grad` must have).
    pub fn n_params(&self) -> usize {
        self.n
    }

    /// The calibrated vector `B' = T v` in basis units for a reading `t`
    /// already in basis units (`v_i = s_i(t_i)(t_i - u_i)`); fills `jac`
    /// (at least [`ModelSpec::n_params`] rows) with `∂B'/∂p`, one 3-vector
    /// per parameter, when given: `∂B'/∂q_in = T e_i t_iⁿ (t_i - u_i)`,
    /// `∂B'/∂u_i = -T e_i s_i`, `∂B'/∂alpha = (-sin a, 0, cos a) v_1`,
    /// `∂B'/∂beta = (cos g cos b, -cos g sin b, 0) v_2`,
    /// `∂B'/∂gamma = (-sin g sin b, -sin g cos b, cos g) v_2` (axes
    /// numbered from 1). [`Prepared::magnitude`]'s gradient is `gᵀ` times
    /// this one, `g = B'/|B'|`.
    #[inline(always)]
    pub fn vector(&self, t: [f64; 3], jac: Option<&mut [[f64; 3]]>) -> [f64; 3] {
        let u = &self.u;
        let d = [t[0] - u[0], t[1] - u[1], t[2] - u[2]];
        let s = [0, 1, 2].map(|i| horner(&self.q[i], t[i]));
        let v = [s[0] * d[0], s[1] * d[1], s[2] * d[2]];
        let tm = &self.tm;
        let b = [
            tm[0][0] * v[0] + tm[0][1] * v[1],
            tm[1][1] * v[1],
            tm[2][0] * v[0] + tm[2][1] * v[1] + v[2],
        ];
        let Some(jac) = jac else { return b };
        let col = |i: usize| [tm[0][i], tm[1][i], tm[2][i]];
        match self.structure {
            Structure::Offset => jac[0] = d,
            _ => {
                for i in 0..3 {
                    let c = col(i);
                    let start = self.scale_start[i];
                    let mut tn = d[i];
                    for j in &mut jac[start..=start + self.orders[i]] {
                        *j = c.map(|x| x * tn);
                        tn *= t[i];
                    }
                }
            }
        }
        if let Some([sa, ca, sb, cb, sg, cg]) = self.trig {
            let a0 = self.angles_start;
            jac[a0] = [-sa * v[0], 0.0, ca * v[0]];
            jac[a0 + 1] = [cg * cb * v[1], -cg * sb * v[1], 0.0];
            jac[a0 + 2] = [-sg * sb * v[1], -sg * cb * v[1], cg * v[1]];
        }
        let o = self.offsets_start;
        for i in 0..3 {
            jac[o + i] = col(i).map(|x| -x * s[i]);
        }
        b
    }

    /// Magnitude `|B'|` of the calibrated vector in basis units for a reading
    /// `t` already in basis units; fills `grad` (length
    /// [`ModelSpec::n_params`]) with `∂|B'|/∂p` when given.
    ///
    /// With `v_i = s_i(t_i)(t_i - u_i)`, `B' = T v` and `g = B'/|B'|`:
    /// `∂|B'|/∂q_in = (Tᵀg)_i t_iⁿ (t_i - u_i)`, `∂|B'|/∂u_i = -(Tᵀg)_i s_i`,
    /// and the angle derivatives are `g · (∂T/∂angle) v`.
    #[inline(always)]
    pub fn magnitude(&self, t: [f64; 3], grad: Option<&mut [f64]>) -> f64 {
        let u = &self.u;
        let d = [t[0] - u[0], t[1] - u[1], t[2] - u[2]];
        // Horner over all MAX_ORDER + 1 coefficients: the ones above the
        // axis's order are zero and leave the value unchanged.
        let s = [0, 1, 2].map(|i| horner(&self.q[i], t[i]));
        let v = [s[0] * d[0], s[1] * d[1], s[2] * d[2]];
        let tm = &self.tm;
        let b = match self.trig {
            Some(_) => [
                tm[0][0] * v[0] + tm[0][1] * v[1],
                tm[1][1] * v[1],
                tm[2][0] * v[0] + tm[2][1] * v[1] + v[2],
            ],
            None => v,
        };
        let mag = norm(b);
        let Some(grad) = grad else { return mag };
        let inv = if mag > 0.0 { 1.0 / mag } else { 0.0 };
        let g = [b[0] * inv, b[1] * inv, b[2] * inv];
        // w = Tᵀ g = ∂|B'|/∂v
        let w = [0, 1, 2].map(|c| tm[0][c] * g[0] + tm[1][c] * g[1] + tm[2][c] * g[2]);
        match self.structure {
            Structure::Offset => grad[0] = w[0] * d[0] + w[1] * d[1] + w[2] * d[2],
            _ => {
                for i in 0..3 {
                    let start = self.scale_start[i];
                    let mut tn = d[i];
                    for gq in &mut grad[start..=start + self.orders[i]] {
                        *gq = w[i] * tn;
                        tn *= t[i];
                    }
                }
            }
        }
        if let Some([sa, ca, sb, cb, sg, cg]) = self.trig {
            let a0 = self.angles_start;
            grad[a0] = (-g[0] * sa + g[2] * ca) * v[0];
            grad[a0 + 1] = (g[0] * cg * cb - g[1] * cg * sb) * v[1];
            grad[a0 + 2] = (-g[0] * sg * sb - g[1] * sg * cb + g[2] * cg) * v[1];
        }
        let o = self.offsets_start;
        for i in 0..3 {
            grad[o + i] = -w[i] * s[i];
        }
        mag
    }

    /// [`Prepared::magnitude`] for [`LANES`] readings at once (`t[axis][lane]`),
    /// with the gradient written to `grad[param][lane]` (rows from
    /// [`Prepared::n_params`] on are left as they are). Each lane goes
    /// through exactly the operations of [`Prepared::magnitude`], in the same
    /// order, so it gives the same bits; laid out by lane, the compiler turns
    /// every operation into vector instructions.
    #[inline(always)]
    pub fn magnitude_lanes<const P: usize>(
        &self,
        t: &[Lanes; 3],
        grad: Option<&mut [Lanes; P]>,
    ) -> Lanes {
        let u = &self.u;
        let d = axes(|i| lane(|l| t[i][l] - u[i]));
        let s = axes(|i| {
            let q = &self.q[i];
            let mut acc = [0.0; LANES];
            for &c in q.iter().rev() {
                acc = lane(|l| acc[l] * t[i][l] + c);
            }
            acc
        });
        self.lanes_from(t, &d, &s, grad)
    }

    /// The rest of [`Prepared::magnitude_lanes`] from the offset-free
    /// readings `d_i = t_i − u_i` and the scale factors `s_i` per lane: the
    /// angle matrix, the magnitude and, with `grad`, its static gradient.
    /// [`crate::model::covariate::DriftModel::magnitude_lanes`] shares it,
    /// with `d` and `s` carrying each lane's drift.
    #[inline(always)]
    pub(crate) fn lanes_from<const P: usize>(
        &self,
        t: &[Lanes; 3],
        d: &[Lanes; 3],
        s: &[Lanes; 3],
        grad: Option<&mut [Lanes; P]>,
    ) -> Lanes {
        let v = axes(|i| lane(|l| s[i][l] * d[i][l]));
        let tm = &self.tm;
        let b = match self.trig {
            Some(_) => [
                lane(|l| tm[0][0] * v[0][l] + tm[0][1] * v[1][l]),
                lane(|l| tm[1][1] * v[1][l]),
                lane(|l| tm[2][0] * v[0][l] + tm[2][1] * v[1][l] + v[2][l]),
            ],
            None => v,
        };
        let mag = lane(|l| (b[0][l] * b[0][l] + b[1][l] * b[1][l] + b[2][l] * b[2][l]).sqrt());
        let Some(grad) = grad else { return mag };
        let inv = lane(|l| if mag[l] > 0.0 { 1.0 / mag[l] } else { 0.0 });
        let g = axes(|i| lane(|l| b[i][l] * inv[l]));
        let w = axes(|c| lane(|l| tm[0][c] * g[0][l] + tm[1][c] * g[1][l] + tm[2][c] * g[2][l]));
        match self.structure {
            Structure::Offset => {
                grad[0] = lane(|l| w[0][l] * d[0][l] + w[1][l] * d[1][l] + w[2][l] * d[2][l])
            }
            _ => {
                for i in 0..3 {
                    let start = self.scale_start[i];
                    let mut tn = d[i];
                    for gq in &mut grad[start..=start + self.orders[i]] {
                        *gq = lane(|l| w[i][l] * tn[l]);
                        tn = lane(|l| tn[l] * t[i][l]);
                    }
                }
            }
        }
        if let Some([sa, ca, sb, cb, sg, cg]) = self.trig {
            let a0 = self.angles_start;
            grad[a0] = lane(|l| (-g[0][l] * sa + g[2][l] * ca) * v[0][l]);
            grad[a0 + 1] = lane(|l| (g[0][l] * cg * cb - g[1][l] * cg * sb) * v[1][l]);
            grad[a0 + 2] =
                lane(|l| (-g[0][l] * sg * sb - g[1][l] * sg * cb + g[2][l] * cg) * v[1][l]);
        }
        let o = self.offsets_start;
        for i in 0..3 {
            grad[o + i] = lane(|l| -w[i][l] * s[i][l]);
        }
        mag
    }
}

/// One value per lane of [`Prepared::magnitude_lanes`].
pub type Lanes = [f64; LANES];

/// The three axes from a per-axis function (unrolled; `array::map` may not
/// inline into the AVX kernels).
#[inline(always)]
fn axes(f: impl Fn(usize) -> Lanes) -> [Lanes; 3] {
    [f(0), f(1), f(2)]
}

/// Builds lanes from a per-lane function (unrolled and vectorised).
#[inline(always)]
fn lane(f: impl Fn(usize) -> f64) -> Lanes {
    [f(0), f(1), f(2), f(3)]
}

#[cfg(test)]
mod tests {
    use super::*;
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
