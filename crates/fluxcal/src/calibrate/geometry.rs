//! Geometry of the readings that both the starts and the coverage
//! assessment need: the eigen-decomposition of their scatter and how far
//! they are from one plane.

use nalgebra::{Matrix3, SymmetricEigen};

/// Samples within this many degrees of one plane are refused.
pub const PLANE_REFUSE_DEG: f64 = 5.0;

/// Eigenvalues (descending) and eigenvectors (columns, same order) of a
/// symmetric 3 × 3 matrix; `None` if the iteration fails.
pub(crate) fn eigen3(a: Matrix3<f64>) -> Option<([f64; 3], [[f64; 3]; 3])> {
    let e = SymmetricEigen::try_new(a, 1e-15, 200)?;
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| e.eigenvalues[j].total_cmp(&e.eigenvalues[i]));
    let vals = idx.map(|i| e.eigenvalues[i]);
    let vecs = idx.map(|i| [0, 1, 2].map(|r| e.eigenvectors[(r, i)]));
    Some((vals, vecs))
}

/// `θ_plane` of the module documentation, degrees.
pub(crate) fn plane_angle(m: &[[f64; 3]]) -> f64 {
    let n = m.len() as f64;
    let mut c = [0.0; 3];
    for x in m {
        for i in 0..3 {
            c[i] += x[i] / n;
        }
    }
    let mut s = Matrix3::<f64>::zeros();
    for x in m {
        let d = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
        for i in 0..3 {
            for j in 0..3 {
                s[(i, j)] += d[i] * d[j] / n;
            }
        }
    }
    let Some((vals, vecs)) = eigen3(s) else {
        return 90.0;
    };
    let rho = (vals[0].max(0.0) + vals[1].max(0.0)).sqrt();
    if rho <= 0.0 {
        return 0.0;
    }
    let n3 = vecs[2];
    let dmax = m
        .iter()
        .map(|x| ((x[0] - c[0]) * n3[0] + (x[1] - c[1]) * n3[1] + (x[2] - c[2]) * n3[2]).abs())
        .fold(0.0, f64::max);
    (dmax / rho).min(1.0).asin().to_degrees()
}
