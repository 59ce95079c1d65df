//! The calibration parameters in paper Table I units and their
//! application to readings (paper eq. 7).

use super::{alignment, ParamKind, MAX_ORDER};
use serde::{Deserialize, Serialize};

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

/// The angle `a` (degrees) as its equivalent in (-180, 180]. Exact: `%`
/// is, and subtracting 360 from a value in (180, 360) is (Sterbenz's
/// lemma); an angle already in the interval is returned as it is.
pub(crate) fn wrap_degrees(a: f64) -> f64 {
    if a > -180.0 && a <= 180.0 {
        return a;
    }
    let r = a % 360.0;
    if r > 180.0 {
        r - 360.0
    } else if r <= -180.0 {
        r + 360.0
    } else {
        r
    }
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

    /// Reduces the angles to their exact equivalents nearest the range a
    /// file holds, (-90, 90) degrees, and says whether gamma was mirrored.
    ///
    /// The angles enter `T` (paper eq. 1) only through the columns
    /// `(cos a, 0, sin a)` and `(cos g sin b, cos g cos b, sin g)`, so two
    /// changes leave `T`, and every calibrated vector, exactly as it is: a
    /// multiple of 360 degrees on any angle, and `(b, g)` to
    /// `(b + 180, 180 - g)`, the same point of the sphere of the second
    /// column. The mirror brings gamma into [-90, 90]. Alpha and beta have
    /// no other exact equivalent with positive scale factors (alpha + 180
    /// negates the first column, which only `k_x < 0` undoes; beta's one
    /// companion is the mirror, which would take gamma out again), so
    /// after the reduction modulo 360 an alpha or beta beyond 90 degrees
    /// is a degenerate fit. A mirrored gamma drifts the other way:
    /// its drift coefficients and correlations change sign (the caller's).
    pub(crate) fn reduce_angles(&mut self) -> bool {
        self.alpha_deg = wrap_degrees(self.alpha_deg);
        self.beta_deg = wrap_degrees(self.beta_deg);
        self.gamma_deg = wrap_degrees(self.gamma_deg);
        if self.gamma_deg.abs() <= 90.0 {
            return false;
        }
        self.gamma_deg = self.gamma_deg.signum() * 180.0 - self.gamma_deg;
        self.beta_deg = if self.beta_deg <= 0.0 {
            self.beta_deg + 180.0
        } else {
            self.beta_deg - 180.0
        };
        true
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
