//! Input checks before a fit: matching lengths, enough samples, finite
//! readings, positive references and magnitudes in the range f64 handles.

use crate::error::{Error, Result};
use crate::model::{Basis, ModelSpec, Params};
use crate::numeric::accumulate::chunked;

/// Checks the inputs of a fit: matching lengths, at least as many samples
/// as parameters, finite readings, positive references, magnitudes in the
/// supported range.
pub fn check_inputs(
    m: &[[f64; 3]],
    f: &[f64],
    spec: &ModelSpec,
    weights: Option<&[f64]>,
) -> Result<()> {
    scan_inputs(m, f, spec, weights).map(|_| ())
}

/// Sums over the samples that the checks of [`check_inputs`] pass over
/// anyway, so that a fit needs no extra pass for them.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sums {
    /// `Σ m`.
    pub(crate) m: [f64; 3],
    /// `Σ |m|²`.
    pub(crate) m2: f64,
    /// `Σ F²`.
    pub(crate) f2: f64,
    /// `Σ (|m| - F)²`, summed as [`crate::model::metrics::rms_before`] sums it.
    pub(crate) before: f64,
}

impl Sums {
    /// [`crate::calibrate::fit::starts::basis_from_start`] from the sums: `Σ|m - e|² = Σ|m|² - 2 e·Σm + N|e|²`.
    /// `None` where cancellation leaves no positive radius (offsets far
    /// beyond the spread of the readings), for the caller to take the pass.
    pub(crate) fn basis(&self, n: usize, start: &Params) -> Option<Basis> {
        let e = start.offset;
        let nf = n as f64;
        let dot = e[0] * self.m[0] + e[1] * self.m[1] + e[2] * self.m[2];
        let r2 = (self.m2 - 2.0 * dot + nf * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2])) / nf;
        // Below a millionth of Σ|m|²/N the subtraction has lost the digits.
        (r2.is_finite() && r2 > 1e-6 * self.m2 / nf).then(|| Basis {
            center: e,
            radius: r2.sqrt(),
            f_scale: (self.f2 / nf).sqrt(),
        })
    }
}

/// [`check_inputs`], returning the [`Sums`] of its pass.
pub(crate) fn scan_inputs(
    m: &[[f64; 3]],
    f: &[f64],
    spec: &ModelSpec,
    weights: Option<&[f64]>,
) -> Result<Sums> {
    spec.validate()?;
    if m.len() != f.len() || weights.is_some_and(|w| w.len() != m.len()) {
        return Err(Error::InvalidData(format!(
            "{} readings but {} reference values{}",
            m.len(),
            f.len(),
            weights
                .map(|w| format!(" and {} weights", w.len()))
                .unwrap_or_default()
        )));
    }
    if m.len() < spec.n_params() {
        return Err(Error::TooFewSamples {
            samples: m.len(),
            params: spec.n_params(),
            model: spec.to_string(),
        });
    }
    // One parallel pass for every check (at 10^7 samples separate scans are
    // a noticeable part of a fit): per chunk the first non-finite reading,
    // the first reference that is not a positive number, the largest
    // |component| and the range of the reference (used only when every
    // sample is good).
    let good_m = |x: &[f64; 3]| x[0].is_finite() & x[1].is_finite() & x[2].is_finite();
    let good_f = |v: f64| v.is_finite() & (v > 0.0);
    #[derive(Clone, Copy)]
    struct Scan {
        bad_m: Option<usize>,
        bad_f: Option<usize>,
        largest: f64,
        f_lo: f64,
        f_hi: f64,
        sums: Sums,
    }
    let scan = chunked(
        m,
        || Scan {
            bad_m: None,
            bad_f: None,
            largest: 0.0,
            f_lo: f64::INFINITY,
            f_hi: 0.0,
            sums: Sums {
                m: [0.0; 3],
                m2: 0.0,
                f2: 0.0,
                before: 0.0,
            },
        },
        |s, start, chunk| {
            let fc = &f[start..start + chunk.len()];
            // Without branches (so the loop is straight-line code); the
            // figures of a chunk with a bad value are not used, only where
            // its first bad value is, found below.
            let mut good = true;
            for (x, &v) in chunk.iter().zip(fc) {
                good &= good_m(x) & good_f(v);
                s.largest = s.largest.max(x[0].abs().max(x[1].abs()).max(x[2].abs()));
                s.f_lo = s.f_lo.min(v);
                s.f_hi = s.f_hi.max(v);
                let t = &mut s.sums;
                for i in 0..3 {
                    t.m[i] += x[i];
                }
                t.m2 += x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
                t.f2 += v * v;
                t.before += (crate::model::norm(*x) - v).powi(2);
            }
            if !good {
                let bad_m = chunk.iter().position(|x| !good_m(x));
                let bad_f = fc.iter().position(|&v| !good_f(v));
                s.bad_m = s.bad_m.or(bad_m.map(|j| start + j));
                s.bad_f = s.bad_f.or(bad_f.map(|j| start + j));
            }
        },
        |a, b| {
            a.bad_m = a.bad_m.or(b.bad_m);
            a.bad_f = a.bad_f.or(b.bad_f);
            a.largest = a.largest.max(b.largest);
            a.f_lo = a.f_lo.min(b.f_lo);
            a.f_hi = a.f_hi.max(b.f_hi);
            for i in 0..3 {
                a.sums.m[i] += b.sums.m[i];
            }
            a.sums.m2 += b.sums.m2;
            a.sums.f2 += b.sums.f2;
            a.sums.before += b.sums.before;
        },
    );
    if let Some(k) = scan.bad_m {
        return Err(Error::InvalidData(format!("reading {k} is not finite")));
    }
    if let Some(k) = scan.bad_f {
        return Err(Error::InvalidData(format!(
            "reference value {k} is {}: the field magnitude must be a positive number",
            f[k]
        )));
    }
    // Eq. 7's cubic terms, the linear start's sums of squares and the
    // conversion of k[i][n] to (input unit)^-n raise magnitudes to powers up
    // to 4: within these bounds they stay far inside f64's 1e±308, outside
    // them the arithmetic overflows or underflows and the fit is meaningless.
    let Scan {
        largest,
        f_lo,
        f_hi,
        sums,
        ..
    } = scan;
    let out_of_range = |v: f64| !(MIN_MAGNITUDE..=MAX_MAGNITUDE).contains(&v);
    if out_of_range(largest) || out_of_range(f_lo) || out_of_range(f_hi) {
        return Err(Error::OutOfRange(format!(
            "the readings reach {largest:e} and the reference lies in [{f_lo:e}, {f_hi:e}]: \
             fluxcal fits magnitudes between {MIN_MAGNITUDE:e} and {MAX_MAGNITUDE:e}; \
             express the data in another unit"
        )));
    }
    Ok(sums)
}

/// Smallest reading or reference magnitude [`crate::calibrate::fit::fit`] accepts (see `check_inputs`).
pub const MIN_MAGNITUDE: f64 = 1e-50;
/// Largest reading or reference magnitude [`crate::calibrate::fit::fit`] accepts.
pub const MAX_MAGNITUDE: f64 = 1e50;
