//! The linear start: an ellipsoid fitted to the readings (paper eq. 3–5) and
//! its decomposition into the parameters of eq. 2.
//!
//! Squaring eq. 2 gives the quadric `F² = (m - e)ᵀ S (m - e)` with `S = AᵀA`
//! (eq. 3), linear in the ten coefficients `P1..P10` of eq. 5. That 10-term
//! solve is rank deficient when `F` is (nearly) constant — the paper's own
//! setup: the quadric `Q(m) - F²` then vanishes on every sample, so any
//! multiple of it can be added (DESIGN.md §2). So, in readings normalised by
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
/// factor of `S` taken in permuted order (DESIGN.md §2):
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
                // Scale M so that mean (x-xc)ᵀM(x-xc) equals mean F² (DESIGN.md §2).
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
