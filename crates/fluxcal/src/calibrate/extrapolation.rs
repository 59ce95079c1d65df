//! Extrapolation: how well a fit is determined away from its data.
//!
//! A fit to readings that cover only part of the sphere can match them
//! closely and still be wrong elsewhere: the parameter combinations the
//! data do not constrain move the calibrated magnitude only in the
//! directions the data never saw. The parameter covariance `C` (paper
//! units, from the fit) says how far. For a raw reading `m`, the standard
//! error of the calibrated magnitude is, to first order,
//!
//! ```text
//! se(m) = sqrt(gᵀ C g),   g = ∂|B(m)|/∂p   (paper eq. 7 differentiated)
//! ```
//!
//! [`assess`] evaluates `se` at the fit's own readings (the RMS of `se`
//! "where the data are") and at the raw readings that would measure a field
//! of the data's magnitude in each of `SPHERE_DIRECTIONS` directions
//! spread evenly over the sphere (on the ellipsoid of the readings, the
//! algebraic fit of paper eq. 5 with a positive-definite constraint: a
//! polynomial model's own inverse can run far off where no reading
//! constrains it); for a
//! reference that varies (coil facilities) the sphere is evaluated at
//! several magnitudes across the fitted range. A large ratio of the two
//! means the calibration is extrapolated: readings in other directions
//! will see about `sqrt(rms² + se_sphere²)`, where `rms` is the in-sample
//! RMS of eq. 8. The error is propagated for the static parameters (at
//! the covariates' reference values for a fit with covariates).
//!
//! The gradient is taken by central differences of [`crate::model::Applier::magnitude`]
//! in paper units with a step of 10⁻³ standard errors: the magnitude is
//! smooth, and one code path then serves every model.

use crate::calibrate::coverage::{cell_of, Coverage, Finding, Level, CELLS};
use crate::calibrate::fit::options::FitReport;
use crate::model::{norm, Params};
use crate::numeric::fibonacci_directions;
use crate::solve::quadric::{fit_ellipsoid, fit_ellipsoid_pd};
use serde::{Deserialize, Serialize};

/// Directions on the sphere at which the predicted error is evaluated.
pub(crate) const SPHERE_DIRECTIONS: usize = 1000;

/// At most this many of the fit's readings (an even stride) are used for
/// the predicted error where the data are.
pub(crate) const MAX_DATA_SAMPLES: usize = 1024;

/// At most this many readings (an even stride) give the cells and the
/// range of magnitudes the fit saw.
pub(crate) const MAX_DIRECTION_SAMPLES: usize = 8192;

/// A ratio of the predicted error over the sphere to that at the data
/// above this is a [`Level::Marginal`] finding: measured on 500 simulated
/// samples of random rotation with the default standard errors, the whole
/// run gives 1.3, its first 199 samples (21 of 48 cells) 2.6 and its first
/// 61 (13 cells) 26.
pub const EXTRAPOLATION_WARN_RATIO: f64 = 2.0;

/// ... and when the predicted RMS over all directions is at least this
/// many times the in-sample RMS: a calibration whose parameters are less
/// certain away from the data but whose error there stays near the
/// in-sample one is not flagged (poly3 on 2000 samples of simulated random
/// rotation, 40 of 48 cells: ratio 3–6, but about 80 nT predicted against
/// 63 nT in-sample, 1.27×; the first 199 samples of a run: 5.9×).
pub const EXTRAPOLATION_WARN_DEGRADATION: f64 = 1.5;

/// Calibrated magnitudes within this fraction beyond the fit's range
/// count as inside it ([`outside`]).
pub const FIELD_MARGIN: f64 = 0.1;

/// The reference is treated as one field when its spread (largest minus
/// smallest, over the median) is below this; otherwise the sphere is
/// evaluated at several magnitudes.
const ONE_FIELD_SPREAD: f64 = 0.01;

/// What the parameter covariance predicts away from the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extrapolation {
    /// RMS over the fit's readings of the predicted standard error of the
    /// calibrated magnitude, reference units.
    pub se_data: f64,
    /// RMS of the same over `SPHERE_DIRECTIONS` directions at the
    /// magnitudes in `fields`, reference units.
    pub se_sphere: f64,
    /// `se_sphere / se_data`.
    pub ratio: f64,
    /// Predicted RMS of `|B| - F` on readings from all directions:
    /// `sqrt(rms_after² + se_sphere²)`, reference units.
    pub predicted_rms_sphere: f64,
    /// Field magnitudes at which the sphere was evaluated, reference units.
    pub fields: Vec<f64>,
    /// Equal-area cells ([`cell_of`]) hit by the calibrated directions of
    /// the fit's readings (at most `MAX_DIRECTION_SAMPLES`), ascending: `eval` warns about readings outside.
    pub cells_seen: Vec<usize>,
    /// Smallest and largest calibrated magnitude of the fit's readings,
    /// reference units.
    pub field_range: [f64; 2],
}

/// The predicted error of the calibrated magnitude, away from and at the
/// data (see the module documentation). `None` when the fit has no
/// covariance (as many samples as parameters, or a singular Jacobian) or
/// no reading.
///
/// ```
/// use fluxcal::calibrate::extrapolation::assess;
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{calibrate, CalibrateOptions, ModelChoice, ModelSpec};
///
/// let data = synthesize_random(&mag3300_params(), 2000, 49_000.0, 1.0, &mut rng(7));
/// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR)))?;
/// let x = assess(&cal.report, &data.m, &data.f).unwrap();
/// assert!(x.ratio < 2.0); // readings all round the sphere
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn assess(report: &FitReport, m: &[[f64; 3]], f: &[f64]) -> Option<Extrapolation> {
    let spec = report.model;
    let p = spec.n_params();
    let full = report.covariance.as_ref()?;
    let stride_cov = report.param_names.len();
    if m.is_empty() || stride_cov < p || full.len() != stride_cov * stride_cov {
        return None;
    }
    // The static block (the first P names) of a fit with covariates.
    let cov: Vec<f64> = (0..p)
        .flat_map(|i| (0..p).map(move |j| full[i * stride_cov + j]))
        .collect();
    let values = spec.values(&report.params);
    let se = |i: usize| cov[i * p + i].max(0.0).sqrt();
    let steps: Vec<f64> = (0..p)
        // A parameter without variance contributes nothing whatever its step.
        .map(|i| match se(i) {
            s if s > 0.0 => s * 1e-3,
            _ => 1e-9 * (values[i].abs() + 1.0),
        })
        .collect();
    let shifted: Vec<(Params, Params)> = (0..p)
        .map(|i| {
            let mut up = values.clone();
            let mut down = values.clone();
            up[i] += steps[i];
            down[i] -= steps[i];
            (spec.params_of(&up), spec.params_of(&down))
        })
        .collect();
    let appliers: Vec<_> = shifted
        .iter()
        .map(|(up, down)| (up.applier(), down.applier()))
        .collect();
    let variance = |x: [f64; 3]| {
        let g: Vec<f64> = (0..p)
            .map(|i| (appliers[i].0.magnitude(x) - appliers[i].1.magnitude(x)) / (2.0 * steps[i]))
            .collect();
        let mut v = 0.0;
        for i in 0..p {
            for j in 0..p {
                v += g[i] * cov[i * p + j] * g[j];
            }
        }
        v.max(0.0)
    };
    let mean = |v: &mut dyn Iterator<Item = f64>| {
        let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
        (n > 0).then(|| s / n as f64)
    };

    let stride = m.len().div_ceil(MAX_DATA_SAMPLES).max(1);
    let data = mean(&mut m.iter().step_by(stride).map(|&x| variance(x)))?;

    let applier = report.params.applier();
    let mut cells = [false; CELLS];
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for &x in m
        .iter()
        .step_by(m.len().div_ceil(MAX_DIRECTION_SAMPLES).max(1))
    {
        let b = applier.apply(x);
        let r = norm(b);
        if r > 0.0 && r.is_finite() {
            cells[cell_of(b.map(|c| c / r))] = true;
            lo = lo.min(r);
            hi = hi.max(r);
        }
    }
    let fields = sphere_fields(f)?;
    let dirs = fibonacci_directions(SPHERE_DIRECTIONS);
    // Where the sensor would read each field: on the ellipsoid of the
    // readings (a linear map, which extends smoothly past the data), not
    // through the inverse of a fitted polynomial, which can run far off
    // where no reading constrains it.
    let (sm, sf): (Vec<[f64; 3]>, Vec<f64>) = m
        .iter()
        .zip(f)
        .step_by(stride)
        .map(|(&x, &y)| (x, y))
        .unzip();
    let ellipsoid = fit_ellipsoid_pd(&sm, &sf)
        .or_else(|_| fit_ellipsoid(&sm, &sf))
        .map(|(_, p)| p)
        .unwrap_or_else(|_| report.params.clone());
    let ellipsoid = &ellipsoid;
    let sphere = mean(&mut fields.iter().flat_map(|&field| {
        dirs.iter()
            .filter_map(move |u| ellipsoid.invert(u.map(|c| c * field)))
            .map(variance)
    }))?;
    let (se_data, se_sphere) = (data.sqrt(), sphere.sqrt());
    Some(Extrapolation {
        se_data,
        se_sphere,
        ratio: se_sphere / se_data,
        predicted_rms_sphere: report.rms_after.hypot(se_sphere),
        fields,
        cells_seen: (0..CELLS).filter(|&c| cells[c]).collect(),
        field_range: [lo, hi],
    })
}

/// The magnitudes at which the sphere is evaluated: the median of a
/// constant reference, else its minimum, quartiles, median and maximum
/// (of an even stride of at most `MAX_DIRECTION_SAMPLES` values).
fn sphere_fields(f: &[f64]) -> Option<Vec<f64>> {
    // Quantiles of at most MAX_DIRECTION_SAMPLES values: sorting 10^7 would
    // cost more than the rest of the assessment.
    let stride = f.len().div_ceil(MAX_DIRECTION_SAMPLES).max(1);
    let mut sorted: Vec<f64> = f
        .iter()
        .step_by(stride)
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_by(f64::total_cmp);
    let q = |t: f64| sorted[((sorted.len() - 1) as f64 * t).round() as usize];
    let median = q(0.5);
    if (q(1.0) - q(0.0)) <= ONE_FIELD_SPREAD * median.abs() {
        return Some(vec![median]);
    }
    Some([0.0, 0.25, 0.5, 0.75, 1.0].map(q).to_vec())
}

/// Adds the finding of an extrapolated calibration to `coverage` (and
/// raises its level to [`Level::Marginal`]) when the ratio exceeds
/// [`EXTRAPOLATION_WARN_RATIO`] and the predicted RMS over all directions
/// is at least [`EXTRAPOLATION_WARN_DEGRADATION`] times the in-sample RMS.
/// The figures are in the reference's unit.
pub fn annotate(coverage: &mut Coverage, x: &Extrapolation) {
    // A NaN ratio (no spread at the data) is no finding.
    if x.ratio.is_nan() || x.ratio <= EXTRAPOLATION_WARN_RATIO {
        return;
    }
    let in_sample = (x.predicted_rms_sphere.powi(2) - x.se_sphere.powi(2))
        .max(0.0)
        .sqrt();
    if x.predicted_rms_sphere < EXTRAPOLATION_WARN_DEGRADATION * in_sample {
        return;
    }
    coverage.findings.push(Finding {
        level: Level::Marginal,
        message: format!(
            "the calibration is extrapolated: its parameters' uncertainty predicts an error of |B| of {:.4} over all directions but {:.4} where the data are ({:.1}x, reference units); readings in directions the fit did not see may be off by about {:.4} RMS, {:.1} times the in-sample {:.4}; record more orientations",
            x.se_sphere, x.se_data, x.ratio, x.predicted_rms_sphere, x.predicted_rms_sphere / in_sample, in_sample
        ),
    });
    coverage
        .findings
        .sort_by_key(|f| std::cmp::Reverse(f.level));
    coverage.level = coverage.level.max(Level::Marginal);
}

/// How many of the calibrated vectors `b` point into cells the fit never
/// saw, and how many have a magnitude outside its range widened by
/// `margin` (a fraction, e.g. 0.1): `(outside_cells, outside_field)`.
pub fn outside(x: &Extrapolation, b: &[[f64; 3]], margin: f64) -> (usize, usize) {
    let counter = OutsideCounter::new(x, margin, None);
    let mut cells = 0;
    let mut field = 0;
    for v in b {
        let (c, f) = counter.check(*v, norm(*v));
        cells += usize::from(c);
        field += usize::from(f);
    }
    (cells, field)
}

/// [`outside`] one reading at a time, for a streamed pass: the cells the
/// fit saw as a table, the widened field range, and (for readings written
/// in a vector reference's frame) the rotation back to the sensor frame in
/// which the cells are defined. When the fit saw every cell only the
/// magnitude is checked.
#[derive(Debug, Clone, PartialEq)]
pub struct OutsideCounter {
    seen: [bool; CELLS],
    all_seen: bool,
    lo: f64,
    hi: f64,
    /// A rotation applied after the calibration (undone before the cell
    /// lookup).
    rotation: Option<[[f64; 3]; 3]>,
}

impl OutsideCounter {
    /// The counter of the fit summarised in `x`, with the field range
    /// widened by `margin`; `rotation` is the rotation (orthonormal,
    /// row-major) the checked vectors were rotated by after the calibration.
    pub fn new(x: &Extrapolation, margin: f64, rotation: Option<[[f64; 3]; 3]>) -> OutsideCounter {
        let mut seen = [false; CELLS];
        for &c in &x.cells_seen {
            if c < CELLS {
                seen[c] = true;
            }
        }
        let [lo, hi] = x.field_range;
        OutsideCounter {
            all_seen: seen.iter().all(|&s| s),
            seen,
            lo: lo * (1.0 - margin),
            hi: hi * (1.0 + margin),
            rotation,
        }
    }

    /// Whether the calibrated vector `b` of magnitude `r` points into a
    /// cell the fit never saw, and whether `r` lies outside the field
    /// range: `(direction, field)`. A zero or non-finite `r` is neither.
    #[inline]
    pub fn check(&self, b: [f64; 3], r: f64) -> (bool, bool) {
        if !(r > 0.0 && r.is_finite()) {
            return (false, false);
        }
        let field = r < self.lo || r > self.hi;
        if self.all_seen {
            return (false, field);
        }
        let v = match &self.rotation {
            Some(t) => crate::model::alignment::rotate_back(t, b),
            None => b,
        };
        (!self.seen[cell_of(v.map(|c| c / r))], field)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::fit::fit;
    use crate::calibrate::fit::options::FitOptions;
    use crate::model::ModelSpec;
    use crate::numeric::rng;
    use crate::sim::simulate::{mag3300_params, synthesize, synthesize_random};

    /// Fields of magnitude `field` within `cap_deg` of +z.
    fn cap_fields(n: usize, field: f64, cap_deg: f64, seed: u64) -> Vec<[f64; 3]> {
        use rand::RngExt;
        let mut r = rng(seed);
        let zmin = cap_deg.to_radians().cos();
        (0..n)
            .map(|_| {
                let z: f64 = zmin + (1.0 - zmin) * r.random::<f64>();
                let phi: f64 = std::f64::consts::TAU * r.random::<f64>();
                let s = (1.0 - z * z).sqrt();
                [field * s * phi.cos(), field * s * phi.sin(), field * z]
            })
            .collect()
    }

    #[test]
    fn full_sphere_is_not_extrapolated() {
        let data = synthesize_random(&mag3300_params(), 3000, 49_000.0, 2.0, &mut rng(3));
        let r = fit(&data, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
        let x = assess(&r, &data.m, &data.f).unwrap();
        assert!(x.ratio < 1.5, "{x:?}");
        assert_eq!(x.cells_seen.len(), CELLS);
        assert_eq!(x.fields.len(), 1);
        let mut cov = crate::calibrate::coverage::assess(&data.m, &data.f, ModelSpec::LINEAR);
        let before = cov.clone();
        annotate(&mut cov, &x);
        assert_eq!(cov, before);
    }

    /// The predicted standard error of the calibrated magnitude in a
    /// direction the data never saw matches its spread over repeated fits
    /// of the same partial rotation with fresh noise.
    #[test]
    fn predicted_error_matches_repetitions() {
        // A linear sensor: the residuals are then the noise alone.
        let mut truth = mag3300_params();
        truth.k = truth.k.map(|k| vec![k[0]]);
        let b = cap_fields(400, 49_000.0, 70.0, 11);
        let opts = FitOptions::new(ModelSpec::LINEAR);
        let probe = truth.invert([0.0, 0.0, -49_000.0]).unwrap(); // opposite the cap
        let mut values = Vec::new();
        let mut predicted = Vec::new();
        for seed in 0..200 {
            let data = synthesize(&truth, &b, 20.0, &mut rng(100 + seed));
            let r = fit(&data, &opts).unwrap();
            values.push(r.params.applier().magnitude(probe));
            let x = assess(&r, &data.m, &data.f).unwrap();
            assert!(x.ratio > EXTRAPOLATION_WARN_RATIO, "{x:?}");
            predicted.push(single(&r, probe));
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let spread = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let se = predicted.iter().sum::<f64>() / n;
        let ratio = se / spread;
        assert!(
            (0.8..1.25).contains(&ratio),
            "predicted {se} spread {spread}"
        );
    }

    /// `se` at one reading, through the public entry point.
    fn single(r: &FitReport, probe: [f64; 3]) -> f64 {
        assess(r, &[probe], &[49_000.0]).unwrap().se_data
    }

    #[test]
    fn a_cap_is_flagged_and_readings_outside_are_counted() {
        let truth = mag3300_params();
        let data = synthesize(
            &truth,
            &cap_fields(300, 49_000.0, 60.0, 5),
            2.0,
            &mut rng(6),
        );
        let r = fit(&data, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
        let x = assess(&r, &data.m, &data.f).unwrap();
        assert!(x.ratio > EXTRAPOLATION_WARN_RATIO, "{x:?}");
        let mut cov = crate::calibrate::coverage::assess(&data.m, &data.f, ModelSpec::LINEAR);
        cov.findings.clear();
        cov.level = Level::Good;
        annotate(&mut cov, &x);
        assert_eq!(cov.level, Level::Marginal);
        assert!(cov.findings[0].message.contains("extrapolated"));
        // Readings from the other hemisphere lie in cells the fit never saw.
        let other: Vec<[f64; 3]> = cap_fields(50, 49_000.0, 30.0, 8)
            .into_iter()
            .map(|[x, y, z]| [x, y, -z])
            .collect();
        let (cells, field) = outside(&x, &other, FIELD_MARGIN);
        assert_eq!(cells, 50);
        assert_eq!(field, 0);
        let (_, field) = outside(&x, &[[0.0, 0.0, 70_000.0]], FIELD_MARGIN);
        assert_eq!(field, 1);
    }

    #[test]
    fn varying_fields_use_several_magnitudes() {
        assert_eq!(
            sphere_fields(&[5.0, 1.0, 3.0, 2.0, 4.0]).unwrap(),
            vec![1.0, 2.0, 3.0, 4.0, 5.0]
        );
        assert_eq!(sphere_fields(&[100.0, 100.5, 99.8]).unwrap(), vec![100.0]);
        assert!(sphere_fields(&[f64::NAN]).is_none());
    }
}
