//! Quality figures of a calibration.

use crate::model::{norm, Params};
use crate::numeric::accumulate::chunked;

/// RMS of residuals as paper eq. 8: `√(Σ r² / (N - 1))`.
///
/// Returns NaN for fewer than two residuals.
pub fn rms_eq8(residuals: impl IntoIterator<Item = f64>) -> f64 {
    let (ss, n) = residuals
        .into_iter()
        .fold((0.0, 0usize), |(s, n), r| (s + r * r, n + 1));
    if n < 2 {
        return f64::NAN;
    }
    (ss / (n - 1) as f64).sqrt()
}

/// Eq. 8 RMS of `g(m_k) - F_k` over all samples, accumulated in parallel.
fn rms_of(m: &[[f64; 3]], f: &[f64], g: impl Fn([f64; 3]) -> f64 + Sync) -> f64 {
    let n = m.len();
    if n < 2 {
        return f64::NAN;
    }
    let ss = chunked(
        m,
        || 0.0,
        |acc, start, c| {
            for (j, x) in c.iter().enumerate() {
                *acc += (g(*x) - f[start + j]).powi(2);
            }
        },
        |a, b| *a += b,
    );
    (ss / (n - 1) as f64).sqrt()
}

/// Eq. 8 RMS of the raw magnitudes, `|m_k| - F_k` (before calibration).
pub fn rms_before(m: &[[f64; 3]], f: &[f64]) -> f64 {
    rms_of(m, f, norm)
}

/// Eq. 8 RMS of the calibrated magnitudes, `|B(m_k)| - F_k`.
pub fn rms_after(params: &Params, m: &[[f64; 3]], f: &[f64]) -> f64 {
    let ap = params.applier();
    rms_of(m, f, |x| ap.magnitude(x))
}

/// Scalar residuals `|B(m_k)| - F_k`, reference units.
pub fn residuals(params: &Params, m: &[[f64; 3]], f: &[f64]) -> Vec<f64> {
    let ap = params.applier();
    m.iter()
        .zip(f)
        .map(|(x, fk)| ap.magnitude(*x) - fk)
        .collect()
}

/// Vector RMS `√(Σ_k |g(k, m_k) - B_ref,k|² / (N - 1))` (eq. 8 applied to
/// the vector residual) and the same per component, for a map `g` from a
/// sample's index and reading to a vector in the reference's frame (the
/// raw reading for the figure before calibration; a calibration followed
/// by its alignment, [`crate::model::Applier::rotated`], after). NaN for
/// fewer than two samples.
pub fn vector_rms(
    m: &[[f64; 3]],
    b_ref: &[[f64; 3]],
    g: impl Fn(usize, [f64; 3]) -> [f64; 3] + Sync,
) -> (f64, [f64; 3]) {
    let n = m.len();
    if n < 2 || b_ref.len() != n {
        return (f64::NAN, [f64::NAN; 3]);
    }
    let ss = chunked(
        m,
        || [0.0; 3],
        |acc, start, c| {
            for (j, x) in c.iter().enumerate() {
                let k = start + j;
                let b = g(k, *x);
                for a in 0..3 {
                    acc[a] += (b[a] - b_ref[k][a]).powi(2);
                }
            }
        },
        |a, b| (0..3).for_each(|i| a[i] += b[i]),
    );
    let dof = (n - 1) as f64;
    (
        ((ss[0] + ss[1] + ss[2]) / dof).sqrt(),
        ss.map(|s| (s / dof).sqrt()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq8_divides_by_n_minus_1() {
        assert_eq!(rms_eq8([3.0, -3.0]), (18.0f64).sqrt());
        assert!(rms_eq8([1.0]).is_nan());
        let m = [[3.0, 4.0, 0.0], [0.0, 0.0, 6.0]];
        assert_eq!(rms_before(&m, &[4.0, 5.0]), (2.0f64).sqrt());
        let b = [[3.0, 4.0, 1.0], [0.0, 2.0, 6.0]];
        let (all, per) = vector_rms(&m, &b, |_, x| x);
        assert_eq!(all, 5.0f64.sqrt());
        assert_eq!(per, [0.0, 2.0, 1.0]);
    }
}
