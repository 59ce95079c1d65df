//! The well-conditioned basis the fit works in, and the model evaluated
//! in it with its analytic Jacobian (docs/architecture.md §3).

use super::{horner, norm, ModelSpec, Params, Structure, MAX_ORDER, MAX_PARAMS};
use crate::numeric::accumulate::LANES;

/// The well-conditioned basis the fit works in (docs/architecture.md §3).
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
    pub(super) structure: Structure,
    pub(super) n: usize,
    /// Polynomial order per axis (0 for the offset structure's common scale).
    pub(super) orders: [usize; 3],
    pub(super) scale_start: [usize; 3],
    /// Scale coefficients `q_in`, zero above the axis's order.
    pub(super) q: [[f64; MAX_ORDER + 1]; 3],
    pub(super) angles_start: usize,
    pub(super) offsets_start: usize,
    /// Offsets in basis units.
    pub(super) u: [f64; 3],
    /// The angle matrix `T` (identity without angles).
    pub(super) tm: [[f64; 3]; 3],
    /// `sin, cos` of alpha, beta, gamma (full structure only).
    pub(super) trig: Option<[f64; 6]>,
    /// alpha, beta, gamma in radians (zero without angles).
    pub(super) angles: [f64; 3],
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
    /// ([`super::covariate::DriftModel`]): the constant scale coefficients, the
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
pub(crate) fn axes(f: impl Fn(usize) -> Lanes) -> [Lanes; 3] {
    [f(0), f(1), f(2)]
}

/// Builds lanes from a per-lane function (unrolled and vectorised).
#[inline(always)]
pub(crate) fn lane(f: impl Fn(usize) -> f64) -> Lanes {
    [f(0), f(1), f(2), f(3)]
}
