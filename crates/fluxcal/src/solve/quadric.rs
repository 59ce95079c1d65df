//! The linear start: an ellipsoid fitted to the readings (paper eq. 3–5) and
//! its decomposition into the parameters of eq. 2.
//!
//! Squaring eq. 2 gives the quadric `F² = (m - e)ᵀ S (m - e)` with `S = AᵀA`
//! (eq. 3), linear in the ten coefficients `P1..P10` of eq. 5. That 10-term
//! solve is rank deficient when `F` is (nearly) constant — the paper's own
//! setup: the quadric `Q(m) - F²` then vanishes on every sample, so any
//! multiple of it can be added (docs/architecture.md §2). So, in readings normalised by
//! their mean and spread:
//!
//! 1. fit `xᵀMx + nᵀx = 1` (the constant fixed; nine unknowns, well posed),
//!    take the centre `x_c = -M⁻¹n/2` and scale `M` so that the mean of
//!    `(x - x_c)ᵀM(x - x_c)` equals the mean of `F²`;
//! 2. when `F` varies (a coil system), also solve the 10-term eq. 5 against
//!    `F²`, which is then well posed;
//!
//! and keep whichever candidate has the smaller scalar RMS. [`decompose`]
//! turns `S` into the eq. 2 parameters. The result is only a starting point:
//! it minimises an algebraic error in `F²`, not the scalar error.

use crate::error::{Error, Result};
use crate::model::{norm, Params};
use crate::numeric::accumulate::{chunked, lane_normal, NormalEquations};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// Scale factors and angles (radians) of eq. 2 from `S = AᵀA`.
///
/// `A` has the shape of eq. 2 with positive diagonal; it is the Cholesky
/// factor of `S` taken in permuted order (docs/architecture.md §2):
/// `a33 = √S33, a31 = S13/a33, a32 = S23/a33, a11 = √(S11 - a31²),
/// a12 = (S12 - a31 a32)/a11, a22 = √(S22 - a12² - a32²)`, then
/// `k1 = |(a11, a31)|, alpha = atan2(a31, a11), k2 = |(a12, a22, a32)|,
/// gamma = asin(a32/k2), beta = atan2(a12, a22), k3 = a33` (eq. 4).
///
/// Returns [`Error::NotEllipsoid`] when `S` is not positive definite.
pub fn decompose(s: [[f64; 3]; 3]) -> Result<([f64; 3], [f64; 3])> {
    let root = |v: f64, what: &str| {
        if v > 0.0 && v.is_finite() {
            Ok(v.sqrt())
        } else {
            Err(Error::NotEllipsoid(format!(
                "the fitted quadric is not positive definite: {what} = {v:.3e}"
            )))
        }
    };
    let a33 = root(s[2][2], "S33")?;
    let a31 = s[0][2] / a33;
    let a32 = s[1][2] / a33;
    let a11 = root(s[0][0] - a31 * a31, "S11 - a31²")?;
    let a12 = (s[0][1] - a31 * a32) / a11;
    let a22 = root(s[1][1] - a12 * a12 - a32 * a32, "S22 - a12² - a32²")?;
    let k1 = a11.hypot(a31);
    let k2 = (a12 * a12 + a22 * a22 + a32 * a32).sqrt();
    let angles = [a31.atan2(a11), a12.atan2(a22), (a32 / k2).asin()];
    Ok(([k1, k2, a33], angles))
}

/// A fitted ellipsoid `F² = (m - e)ᵀ S (m - e)` in input units.
#[derive(Debug, Clone, PartialEq)]
pub struct Ellipsoid {
    /// Centre `e` (the offsets), input units.
    pub center: [f64; 3],
    /// Shape matrix `S`, row-major, (reference unit / input unit)².
    pub shape: [[f64; 3]; 3],
}

impl Ellipsoid {
    /// The eq. 2 parameters of this ellipsoid (linear model).
    pub fn to_params(&self) -> Result<Params> {
        let (k, [a, b, g]) = decompose(self.shape)?;
        Ok(Params {
            k: k.map(|ki| vec![ki]),
            alpha_deg: a.to_degrees(),
            beta_deg: b.to_degrees(),
            gamma_deg: g.to_degrees(),
            offset: self.center,
        })
    }
}

/// Mean and RMS spread of the readings, for normalisation.
fn normalisation(m: &[[f64; 3]]) -> ([f64; 3], f64) {
    let n = m.len() as f64;
    let sum = chunked(
        m,
        || [0.0; 3],
        |acc, _, c| {
            for x in c {
                for i in 0..3 {
                    acc[i] += x[i];
                }
            }
        },
        |a, b| (0..3).for_each(|i| a[i] += b[i]),
    );
    let mean = sum.map(|s| s / n);
    let ss = chunked(
        m,
        || 0.0,
        |acc, _, c| {
            for x in c {
                *acc += (0..3).map(|i| (x[i] - mean[i]).powi(2)).sum::<f64>();
            }
        },
        |a, b| *a += b,
    );
    (mean, (ss / n).sqrt())
}

/// The 9 quadric terms `x1², x2², x3², 2x1x2, 2x2x3, 2x1x3, x1, x2, x3`.
#[inline]
fn terms(x: [f64; 3]) -> [f64; 10] {
    [
        x[0] * x[0],
        x[1] * x[1],
        x[2] * x[2],
        2.0 * x[0] * x[1],
        2.0 * x[1] * x[2],
        2.0 * x[0] * x[2],
        x[0],
        x[1],
        x[2],
        1.0,
    ]
}

/// Solves a symmetric positive definite system from accumulated normal equations.
fn solve(ne: &mut NormalEquations) -> Option<DVector<f64>> {
    ne.symmetrize();
    let a = DMatrix::from_row_slice(ne.n, ne.n, &ne.jtj);
    // Equilibrate so that the solve sees a matrix with unit diagonal.
    let d: Vec<f64> = (0..ne.n)
        .map(|i| 1.0 / a[(i, i)].max(f64::MIN_POSITIVE).sqrt())
        .collect();
    let scaled = DMatrix::from_fn(ne.n, ne.n, |i, j| a[(i, j)] * d[i] * d[j]);
    let b = DVector::from_fn(ne.n, |i, _| ne.jtr[i] * d[i]);
    let chol = nalgebra::linalg::Cholesky::new(scaled)?;
    // Refuse a numerically singular system (planar data, too few samples).
    let diag = chol.l_dirty().diagonal();
    let (lo, hi) = diag.iter().fold((f64::INFINITY, 0f64), |(lo, hi), &v| {
        (lo.min(v.abs()), hi.max(v.abs()))
    });
    if lo <= 1e-7 * hi {
        return None;
    }
    let y = chol.solve(&b);
    Some(DVector::from_fn(ne.n, |i, _| y[i] * d[i]))
}

/// Turns quadric coefficients `xᵀMx + nᵀx` (in normalised readings) into a
/// centre and a shape matrix (normalised units).
fn centre_and_matrix(c: &DVector<f64>) -> Result<(Vector3<f64>, Matrix3<f64>)> {
    let mm = Matrix3::new(c[0], c[3], c[5], c[3], c[1], c[4], c[5], c[4], c[2]);
    let nn = Vector3::new(c[6], c[7], c[8]);
    let inv = mm
        .try_inverse()
        .ok_or_else(|| Error::NotEllipsoid("the fitted quadric has a singular matrix".into()))?;
    Ok((-0.5 * inv * nn, mm))
}

/// Fits the linear start: an ellipsoid through the readings `m` scaled to the
/// reference magnitudes `f` (see the module documentation), and returns it
/// with the eq. 2 parameters it decomposes into.
pub fn fit_ellipsoid(m: &[[f64; 3]], f: &[f64]) -> Result<(Ellipsoid, Params)> {
    if m.len() < 9 {
        return Err(Error::TooFewSamples {
            samples: m.len(),
            params: 9,
            model: "linear start".into(),
        });
    }
    let (mu, sigma) = normalisation(m);
    // Spread at rounding level of the mean is no spread: the readings are
    // identical but for the last digits.
    let centre = mu.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    if sigma.is_nan() || sigma <= 1e-10 * centre || sigma <= 0.0 || sigma.is_infinite() {
        return Err(Error::PoorCoverage {
            model: None,
            findings: vec![
                "all readings are identical: rotate the sensor through many orientations".into(),
            ],
        });
    }
    let norm_x = |x: &[f64; 3]| {
        [
            (x[0] - mu[0]) / sigma,
            (x[1] - mu[1]) / sigma,
            (x[2] - mu[2]) / sigma,
        ]
    };
    let f_scale = (f.iter().map(|v| v * v).sum::<f64>() / f.len() as f64).sqrt();

    // Both systems in one pass: the 10 terms against F² (the free system),
    // whose sums also hold the 9 terms against 1 (the fixed system): its
    // JᵀJ is the leading 9 × 9 block and its Jᵀr the last column (the
    // constant term is 1).
    let mut free = lane_normal::<_, 10, _>(m, |k, x| {
        let fk = f[k] / f_scale;
        (terms(norm_x(x)), fk * fk, 1.0)
    });
    let mut fixed = NormalEquations::new(9);
    for i in 0..9 {
        for j in i..9 {
            fixed.jtj[i * 9 + j] = free.jtj[i * 10 + j];
        }
        fixed.jtr[i] = free.jtj[i * 10 + 9];
    }
    fixed.ssr = free.count as f64;
    fixed.count = free.count;

    let mean_f2 = f.iter().map(|v| (v / f_scale).powi(2)).sum::<f64>() / f.len() as f64;
    let f_spread = {
        let var = f
            .iter()
            .map(|v| ((v / f_scale).powi(2) - mean_f2).powi(2))
            .sum::<f64>()
            / f.len() as f64;
        var.sqrt() / mean_f2
    };

    let mut candidates = Vec::new();
    let mut first_error = None;
    let mut consider = |coef: Option<DVector<f64>>, mean_scaled: bool| {
        let Some(coef) = coef else {
            return;
        };
        let built = centre_and_matrix(&coef).and_then(|(xc, mm)| {
            let mut s = mm;
            if mean_scaled {
                // Scale M so that mean (x-xc)ᵀM(x-xc) equals mean F² (docs/architecture.md §2).
                let q: f64 = m
                    .iter()
                    .map(|x| {
                        let d = Vector3::from(norm_x(x)) - xc;
                        d.dot(&(mm * d))
                    })
                    .sum::<f64>()
                    / m.len() as f64;
                if q.is_nan() || q <= 0.0 {
                    return Err(Error::NotEllipsoid(
                        "the fitted quadric is not an ellipsoid".into(),
                    ));
                }
                s = mm * (mean_f2 / q);
            }
            // Back to input units: m - e = σ (x - x_c), F = f_scale · F'.
            let shape_m = s * (f_scale * f_scale / (sigma * sigma));
            let center = [
                mu[0] + sigma * xc[0],
                mu[1] + sigma * xc[1],
                mu[2] + sigma * xc[2],
            ];
            let shape = [0, 1, 2].map(|r| [0, 1, 2].map(|c| shape_m[(r, c)]));
            let ell = Ellipsoid { center, shape };
            let params = ell.to_params()?;
            Ok((ell, params))
        });
        match built {
            Ok(c) => candidates.push(c),
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    };
    let fixed_solution = solve(&mut fixed);
    let singular = fixed_solution.is_none();
    consider(fixed_solution, true);
    if f_spread > 1e-4 {
        consider(solve(&mut free), false);
    }
    if candidates.is_empty() {
        if singular {
            return Err(Error::PoorCoverage {
                model: None,
                findings: vec![format!(
                "the {} readings do not determine an ellipsoid (they lie on a plane, a line or too few directions): rotate the sensor about at least two axes",
                m.len()
            ),],
            });
        }
        return Err(first_error.unwrap_or_else(|| Error::NotEllipsoid("no candidate".into())));
    }
    let rms = |p: &Params| {
        let ap = p.applier();
        m.iter()
            .zip(f)
            .map(|(x, fk)| (norm(ap.apply(*x)) - fk).powi(2))
            .sum::<f64>()
    };
    let best = candidates
        .into_iter()
        .map(|c| {
            let r = rms(&c.1);
            (r, c)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
        .expect("candidates is not empty");
    Ok(best)
}

/// Readings normalised by their mean and RMS spread, the reference by its
/// RMS, and the scalings to undo it; `None` for readings without spread.
struct Normalised {
    mu: [f64; 3],
    sigma: f64,
    f_scale: f64,
    x: Vec<[f64; 3]>,
    /// `(F / f_scale)²` per sample.
    f2: Vec<f64>,
}

impl Normalised {
    fn new(m: &[[f64; 3]], f: &[f64]) -> Result<Normalised> {
        if m.len() < 9 || m.len() != f.len() {
            return Err(Error::TooFewSamples {
                samples: m.len(),
                params: 9,
                model: "linear start".into(),
            });
        }
        let (mu, sigma) = normalisation(m);
        let size = mu.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if !(sigma.is_finite() && sigma > 1e-10 * size && sigma > 0.0) {
            return Err(Error::PoorCoverage {
                model: None,
                findings: vec![
                    "all readings are identical: rotate the sensor through many orientations"
                        .into(),
                ],
            });
        }
        let f_scale = (f.iter().map(|v| v * v).sum::<f64>() / f.len() as f64).sqrt();
        if !(f_scale.is_finite() && f_scale > 0.0) {
            return Err(Error::OutOfRange(
                "the reference magnitudes are all zero or not finite".into(),
            ));
        }
        let x = m
            .iter()
            .map(|v| [0, 1, 2].map(|i| (v[i] - mu[i]) / sigma))
            .collect();
        let f2 = f.iter().map(|v| (v / f_scale).powi(2)).collect();
        Ok(Normalised {
            mu,
            sigma,
            f_scale,
            x,
            f2,
        })
    }

    /// Mean of `F'²` and its relative spread (standard deviation over mean).
    fn f2_mean_spread(&self) -> (f64, f64) {
        let n = self.f2.len() as f64;
        let mean = self.f2.iter().sum::<f64>() / n;
        let var = self.f2.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        (mean, var.sqrt() / mean)
    }

    /// The ellipsoid in input units from a centre `xc` and shape `s` in
    /// normalised units (`m - e = σ (x - x_c)`, `F = f_scale · F'`).
    fn ellipsoid(&self, xc: Vector3<f64>, s: Matrix3<f64>) -> Result<(Ellipsoid, Params)> {
        let shape_m = s * (self.f_scale * self.f_scale / (self.sigma * self.sigma));
        let center = [0, 1, 2].map(|i| self.mu[i] + self.sigma * xc[i]);
        let shape = [0, 1, 2].map(|r| [0, 1, 2].map(|c| shape_m[(r, c)]));
        if center
            .iter()
            .chain(shape.iter().flatten())
            .any(|v| !v.is_finite())
        {
            return Err(Error::NotEllipsoid("the fit is not finite".into()));
        }
        let ell = Ellipsoid { center, shape };
        let params = ell.to_params()?;
        Ok((ell, params))
    }

    /// `M` scaled so that the mean of `(x - x_c)ᵀM(x - x_c)` is the mean
    /// `F'²` (docs/architecture.md §2), or an error when that mean is not positive.
    fn mean_scaled(&self, xc: Vector3<f64>, mm: Matrix3<f64>) -> Result<Matrix3<f64>> {
        let q = self
            .x
            .iter()
            .map(|x| {
                let d = Vector3::from(*x) - xc;
                d.dot(&(mm * d))
            })
            .sum::<f64>()
            / self.x.len() as f64;
        if !(q > 0.0 && q.is_finite()) {
            return Err(Error::NotEllipsoid(
                "the fitted quadric is not an ellipsoid".into(),
            ));
        }
        Ok(mm * (self.f2_mean_spread().0 / q))
    }
}

/// Dense `DᵀD` of the design rows `row(x_k, F'²_k)`, `n` columns.
fn gram(norm: &Normalised, n: usize, row: impl Fn([f64; 3], f64, &mut [f64])) -> DMatrix<f64> {
    let mut g = DMatrix::zeros(n, n);
    let mut r = vec![0.0; n];
    for (x, f2) in norm.x.iter().zip(&norm.f2) {
        row(*x, *f2, &mut r);
        for i in 0..n {
            for j in i..n {
                g[(i, j)] += r[i] * r[j];
            }
        }
    }
    g.fill_lower_triangle_with_upper_triangle();
    g
}

/// An ellipsoid-specific fit: the quadric constrained to be an ellipsoid
/// (Li & Griffiths 2004), for the data where the free fit of
/// [`fit_ellipsoid`] is indefinite (a coil run with a segment that
/// disagrees with the rest).
///
/// In normalised readings `x`, the quadric `xᵀMx + nᵀx + c + w F'² = 0`
/// (the `F'²` column only when `F` varies; otherwise it is the constant
/// column again) has coefficients `v = (v₁, v₂)` with `v₁` the six terms of
/// `M` (`M11, M22, M33, M12, M23, M13`) and `v₂` the rest. Li & Griffiths
/// minimise the algebraic error `vᵀDᵀDv` subject to `4J - I² = 1`
/// (`I = tr M`, `J` the sum of the principal 2 × 2 minors), a quadratic
/// form `v₁ᵀC v₁` with `C = [[-1, 1, 1], [1, -1, 1], [1, 1, -1]] ⊕ -4·I₃`
/// that is positive only for ellipsoids whose shortest semi-axis is at
/// least half the longest (every magnetometer's). With
/// `DᵀD = [[S11, S12], [S21, S22]]`, `v₂ = -S22⁻¹S21 v₁` and `v₁` solves
/// the generalised eigenproblem `A v₁ = λ C v₁`, `A = S11 - S12 S22⁻¹ S21`,
/// for its one positive eigenvalue. Written with the Cholesky factor
/// `A = LLᵀ` it is the symmetric problem `L⁻¹CL⁻ᵀ u = (1/λ) u`,
/// `v₁ = L⁻ᵀu`, whose largest eigenvalue is the one wanted (Sylvester's law
/// of inertia: `L⁻¹CL⁻ᵀ` has `C`'s one positive eigenvalue).
///
/// The shape is `S = M / (-w)` when the `F'²` column is fitted with `w < 0`,
/// otherwise `M` scaled to the mean `F²` as in [`fit_ellipsoid`].
pub fn fit_ellipsoid_pd(m: &[[f64; 3]], f: &[f64]) -> Result<(Ellipsoid, Params)> {
    let norm = Normalised::new(m, f)?;
    let varying = norm.f2_mean_spread().1 > 1e-4;
    let n = if varying { 11 } else { 10 };
    let g = gram(&norm, n, |x, f2, r| {
        r[..10].copy_from_slice(&terms(x));
        if varying {
            r[10] = f2;
        }
    });
    let s11 = g.view((0, 0), (6, 6)).into_owned();
    let s12 = g.view((0, 6), (6, n - 6)).into_owned();
    let s22 = g.view((6, 6), (n - 6, n - 6)).into_owned();
    let singular = || {
        Error::PoorCoverage {
            model: None,
            findings: vec![format!(
                "the {} readings do not determine an ellipsoid (they lie on a plane, a line or too few directions)",
                m.len()
            )],
        }
    };
    let s22_inv = nalgebra::linalg::Cholesky::new(s22)
        .ok_or_else(singular)?
        .inverse();
    let a = &s11 - &s12 * &s22_inv * s12.transpose();
    let l = nalgebra::linalg::Cholesky::new(a).ok_or_else(singular)?.l();
    let mut c = DMatrix::zeros(6, 6);
    for i in 0..3 {
        for j in 0..3 {
            c[(i, j)] = if i == j { -1.0 } else { 1.0 };
        }
        c[(3 + i, 3 + i)] = -4.0;
    }
    let l_inv = l.try_inverse().ok_or_else(singular)?;
    let k = &l_inv * c * l_inv.transpose();
    let eig = nalgebra::linalg::SymmetricEigen::new(k);
    let top = eig.eigenvalues.imax();
    if eig.eigenvalues[top] <= 0.0 {
        return Err(Error::NotEllipsoid(
            "the ellipsoid-specific fit found no ellipsoid".into(),
        ));
    }
    let mut v1 = l_inv.transpose() * eig.eigenvectors.column(top);
    // The eigenvector's sign is arbitrary: take M positive definite.
    if v1[0] + v1[1] + v1[2] < 0.0 {
        v1 = -v1;
    }
    let v2 = -(&s22_inv * s12.transpose() * &v1);
    let mut coef = DVector::zeros(10);
    coef.rows_mut(0, 6).copy_from(&v1);
    coef.rows_mut(6, 3).copy_from(&v2.rows(0, 3));
    let (xc, mm) = centre_and_matrix(&coef)?;
    let s = match varying.then(|| v2[4]) {
        Some(w) if w < 0.0 => mm / -w,
        _ => norm.mean_scaled(xc, mm)?,
    };
    norm.ellipsoid(xc, s)
}

/// An axis-aligned ellipsoid by least squares: `F'² = Σ_i (a_i x_i² + b_i
/// x_i) + c` in normalised readings (seven unknowns), each axis's scale
/// `√a_i` and centre `-b_i / (2 a_i)`; no angles. Fails when an `a_i` is not
/// positive.
pub fn fit_diagonal(m: &[[f64; 3]], f: &[f64]) -> Result<(Ellipsoid, Params)> {
    let norm = Normalised::new(m, f)?;
    let row = |x: [f64; 3]| [x[0] * x[0], x[1] * x[1], x[2] * x[2], x[0], x[1], x[2], 1.0];
    let g = gram(&norm, 7, |x, _, r| r.copy_from_slice(&row(x)));
    let b = norm
        .x
        .iter()
        .zip(&norm.f2)
        .fold(DVector::zeros(7), |acc, (x, f2)| {
            acc + DVector::from_row_slice(&row(*x)) * *f2
        });
    let sol = nalgebra::linalg::Cholesky::new(g)
        .ok_or_else(|| Error::PoorCoverage {
            model: None,
            findings: vec![format!(
                "the {} readings do not determine an axis-aligned ellipsoid",
                m.len()
            )],
        })?
        .solve(&b);
    if let Some(i) = (0..3).find(|&i| sol[i].is_nan() || sol[i] <= 0.0) {
        return Err(Error::NotEllipsoid(format!(
            "the axis-aligned fit has a non-positive scale on axis {}: {:.3e}",
            i + 1,
            sol[i]
        )));
    }
    let xc = Vector3::from_fn(|i, _| -sol[3 + i] / (2.0 * sol[i]));
    let s = Matrix3::from_diagonal(&Vector3::new(sol[0], sol[1], sol[2]));
    norm.ellipsoid(xc, s)
}

/// The start that assumes nothing of the sensor: orthogonal unit axes
/// centred on the mean reading, one scale `mean F / mean |m - m̄|`. It
/// exists whenever the readings have any spread; on data from a sphere of
/// directions the mean reading is near the offsets.
pub fn unit_axes(m: &[[f64; 3]], f: &[f64]) -> Result<Params> {
    let norm = Normalised::new(m, f)?;
    let mean_r = norm.x.iter().map(|x| crate::model::norm(*x)).sum::<f64>() / m.len() as f64;
    let mean_f = f.iter().sum::<f64>() / f.len() as f64;
    let k = mean_f / (mean_r * norm.sigma);
    if !(k > 0.0 && k.is_finite()) {
        return Err(Error::NotEllipsoid(format!(
            "the mean scale {k:.3e} is not positive"
        )));
    }
    Ok(Params {
        k: [vec![k], vec![k], vec![k]],
        alpha_deg: 0.0,
        beta_deg: 0.0,
        gamma_deg: 0.0,
        offset: norm.mu,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn ata(p: &Params) -> [[f64; 3]; 3] {
        let t = crate::model::angle_matrix(
            p.alpha_deg.to_radians(),
            p.beta_deg.to_radians(),
            p.gamma_deg.to_radians(),
        );
        let a = [0, 1, 2].map(|r| [0, 1, 2].map(|c| t[r][c] * p.k[c][0]));
        [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|r| a[r][i] * a[r][j]).sum()))
    }

    #[test]
    fn decompose_inverts_eq4() {
        let p = Params {
            k: [vec![0.9668], vec![0.9813], vec![1.0036]],
            alpha_deg: -0.06628,
            beta_deg: -0.01718,
            gamma_deg: -0.25009,
            offset: [0.0; 3],
        };
        let (k, ang) = decompose(ata(&p)).unwrap();
        assert_relative_eq!(k[0], 0.9668, max_relative = 1e-13);
        assert_relative_eq!(k[1], 0.9813, max_relative = 1e-13);
        assert_relative_eq!(k[2], 1.0036, max_relative = 1e-13);
        assert_relative_eq!(ang[2].to_degrees(), -0.25009, max_relative = 1e-10);
        assert_relative_eq!(ang[0].to_degrees(), -0.06628, max_relative = 1e-9);
    }

    #[test]
    fn decompose_rejects_indefinite() {
        let s = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(matches!(decompose(s), Err(Error::NotEllipsoid(_))));
    }
}
