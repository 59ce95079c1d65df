//! The error of a single-precision export against `fluxcal apply` (f64):
//! a bound derived from the code's operations, and the error measured.
//!
//! The bound is a forward rounding-error analysis of the generated code,
//! operation for operation in its order: every constant rounded to f32
//! (its own rounding error, known exactly), the reading and the covariate
//! rounded on input, and each addition and multiplication rounded to
//! nearest, `fl(x ∘ y) = (x ∘ y)(1 + δ)`, `|δ| ≤ 2⁻²⁴`. Each value carries
//! a bound on its magnitude and on its error ([`Bounded`]), so the result
//! holds for every reading in a box, `|m_i| ≤ M_i`, and every covariate
//! value (clamped to its fitted range as the code does), not only for the
//! readings tried. The f64 side (`apply`) is bounded the same way with
//! 2⁻⁵³ and added.

use crate::calibrate::extrapolation::FIELD_MARGIN;
use crate::format::CalibrationFile;
use crate::model::angle_matrix;
use crate::model::covariate::Covariate;

/// The scalar parts of a calibration in f32, in the layout of the
/// generated code.
struct Single {
    offset: [f32; 3],
    k: [Vec<f32>; 3],
    /// T00, T01, T11, T20, T21.
    t: [f32; 5],
}

/// One reading through the generated f32 code, operation for operation
/// (offsets and `k_i[0]` moved to the covariates `values` as
/// [`super::drift_lines`] writes it, Horner scale factors, then `T`).
fn apply_single(c: &Single, covs: &[Covariate], values: &[f64], m: [f32; 3]) -> [f32; 3] {
    let mut e = c.offset;
    let mut rel: [Option<f32>; 3] = [None; 3];
    for (cov, &v) in covs.iter().zip(values) {
        let (lo, hi, r) = (
            cov.range[0] as f32,
            cov.range[1] as f32,
            cov.reference as f32,
        );
        let v = v as f32;
        let u = (if v < lo {
            lo
        } else if v > hi {
            hi
        } else {
            v
        }) - r;
        let order = cov.coefficients.order();
        let poly = |g: &[Vec<f64>], i: usize| {
            let mut p = g[i][order - 1] as f32 * u;
            for n in (0..order - 1).rev() {
                p = (p + g[i][n] as f32) * u;
            }
            p
        };
        if let Some(g) = &cov.coefficients.offset {
            for i in 0..3 {
                e[i] += poly(g, i);
            }
        }
        if let Some(g) = &cov.coefficients.scale {
            for i in 0..3 {
                let p = poly(g, i);
                rel[i] = Some(rel[i].map_or(p, |prev| prev + p));
            }
        }
    }
    let v: [f32; 3] = std::array::from_fn(|i| {
        let k = &c.k[i];
        let k0 = match (rel.iter().all(Option::is_some), rel[i]) {
            (true, Some(r)) => k[0] * (1.0 + r),
            _ => k[0],
        };
        let order = k.len() - 1;
        let coef = |n: usize| if n == 0 { k0 } else { k[n] };
        let mut h = coef(order);
        for n in (0..order).rev() {
            h = h * m[i] + coef(n);
        }
        h * (m[i] - e[i])
    });
    [
        c.t[0] * v[0] + c.t[1] * v[1],
        c.t[2] * v[1],
        c.t[3] * v[0] + c.t[4] * v[1] + v[2],
    ]
}

/// The error of the f32 export of a calibration against `fluxcal apply`
/// (f64), as [`f32_error`] finds it.
#[derive(Debug, Clone, PartialEq)]
pub struct F32Error {
    /// Bound on `|B_f32 − B|`, reference units, for every reading with
    /// `|m_i| ≤ reading_bounds[i]` and any covariate values.
    pub bound: f64,
    /// Where the bound holds: `|m_x|, |m_y|, |m_z|` at most these, raw
    /// units. They cover every reading whose field is within
    /// [`FIELD_MARGIN`] above the fit's largest, at any covariate value in
    /// the fitted range (the drifts of the offsets and scales and the
    /// scale factors' nonlinearity included).
    pub reading_bounds: [f64; 3],
    /// The fit's smallest field magnitude less [`FIELD_MARGIN`], reference
    /// units.
    pub min_field: f64,
    /// Bound on `|B_f32 − B| / |B|` for the same readings whose field is
    /// at least `min_field`: the bound of the box of that field over it,
    /// or of the largest field's box over that field, whichever is larger
    /// (the bound is affine in the field but for the scale factors' small
    /// nonlinear terms, so the worst case is at one end).
    pub relative_bound: f64,
    /// The largest `|B_f32 − B|` measured (see [`f32_error`]).
    pub measured_max: f64,
    /// The RMS of the same.
    pub measured_rms: f64,
    /// The number of readings measured.
    pub n: usize,
}

/// A quantity of the generated code: a bound on its exact magnitude and a
/// bound on the distance of the computed value from the exact one.
#[derive(Debug, Clone, Copy)]
struct Bounded {
    mag: f64,
    err: f64,
}

/// The rounding of one arithmetic operation (unit roundoff) and of the
/// constants, for the f32 code or for `apply`'s f64.
#[derive(Clone, Copy)]
struct Rounding {
    unit: f64,
    /// Whether the constants are rounded to f32 (the f32 code), or exact
    /// (`apply`'s own f64 parameters).
    single: bool,
}

impl Rounding {
    /// A constant of the code: its f32 rounding error, known exactly.
    fn constant(self, c: f64) -> Bounded {
        let err = if self.single {
            (c as f32 as f64 - c).abs()
        } else {
            0.0
        };
        Bounded { mag: c.abs(), err }
    }

    /// An input of magnitude at most `mag`, rounded on reading it.
    fn input(self, mag: f64) -> Bounded {
        Bounded {
            mag,
            err: mag * self.unit,
        }
    }

    /// `x + y` (or `x − y`); `mag`: a tighter bound of the exact result's
    /// magnitude when known (`None`: `|x| + |y|`).
    fn add(self, x: Bounded, y: Bounded, mag: Option<f64>) -> Bounded {
        let mag = mag.unwrap_or(x.mag + y.mag).min(x.mag + y.mag);
        // |computed operands' sum| ≤ mag + both errors, rounded once.
        let err = x.err + y.err + self.unit * (mag + x.err + y.err);
        Bounded { mag, err }
    }

    fn mul(self, x: Bounded, y: Bounded) -> Bounded {
        let err = x.mag * y.err + y.mag * x.err + x.err * y.err;
        Bounded {
            mag: x.mag * y.mag,
            err: err + self.unit * (x.mag + x.err) * (y.mag + y.err),
        }
    }

    /// `Σ_p c[p-1] u^p` as the code evaluates it,
    /// `((c[P-1] u + c[P-2]) u + ...) u`.
    fn drift_poly(self, c: &[f64], u: Bounded) -> Bounded {
        let order = c.len();
        let mut p = self.mul(self.constant(c[order - 1]), u);
        for n in (0..order - 1).rev() {
            p = self.mul(self.add(p, self.constant(c[n]), None), u);
        }
        p
    }

    /// The bound on `|B_code − B_exact|` of the calibrated vector, for
    /// readings `|m_i| ≤ bounds[i]` and any covariate values: the
    /// operations of [`apply_single`] in its order.
    fn bound(self, cal: &CalibrationFile, t: &[[f64; 3]; 3], bounds: [f64; 3]) -> f64 {
        let p = &cal.params;
        let covs = cal.covariates.as_deref().unwrap_or(&[]);
        let mut e = p.offset.map(|o| self.constant(o));
        let mut rel: [Option<Bounded>; 3] = [None; 3];
        for c in covs {
            let (lo, hi) = (self.constant(c.range[0]), self.constant(c.range[1]));
            let reference = self.constant(c.reference);
            // clamp(v) is 1-Lipschitz in v and in both ends: its error is
            // at most the largest of theirs, where |v| ≤ max(|lo|, |hi|).
            let end = lo.mag.max(hi.mag);
            let clamped = Bounded {
                mag: end,
                err: (end * self.unit).max(lo.err).max(hi.err),
            };
            let span = (c.range[0] - c.reference)
                .abs()
                .max((c.range[1] - c.reference).abs());
            let u = self.add(clamped, reference, Some(span));
            if let Some(g) = &c.coefficients.offset {
                for i in 0..3 {
                    e[i] = self.add(e[i], self.drift_poly(&g[i], u), None);
                }
            }
            if let Some(g) = &c.coefficients.scale {
                for i in 0..3 {
                    let d = self.drift_poly(&g[i], u);
                    rel[i] = Some(match rel[i] {
                        None => d,
                        Some(prev) => self.add(prev, d, None),
                    });
                }
            }
        }
        let all_scaled = rel.iter().all(Option::is_some);
        let v: [Bounded; 3] = std::array::from_fn(|i| {
            let k = &p.k[i];
            let k0 = match (all_scaled, rel[i]) {
                (true, Some(r)) => {
                    self.mul(self.constant(k[0]), self.add(self.constant(1.0), r, None))
                }
                _ => self.constant(k[0]),
            };
            let coef = |n: usize| if n == 0 { k0 } else { self.constant(k[n]) };
            let m = self.input(bounds[i]);
            let mut h = coef(k.len() - 1);
            for n in (0..k.len() - 1).rev() {
                h = self.add(self.mul(h, m), coef(n), None);
            }
            self.mul(h, self.add(m, e[i], None))
        });
        let c = |x: f64| self.constant(x);
        let b = [
            self.add(self.mul(c(t[0][0]), v[0]), self.mul(c(t[0][1]), v[1]), None),
            self.mul(c(t[1][1]), v[1]),
            self.add(
                self.add(self.mul(c(t[2][0]), v[0]), self.mul(c(t[2][1]), v[1]), None),
                v[2],
                None,
            ),
        ];
        b.iter().map(|x| x.err * x.err).sum::<f64>().sqrt()
    }
}

/// The box of raw readings `|m_i| ≤ M_i` that holds every reading whose
/// calibrated field is at most `field` at any covariate value in the
/// fitted range: `M_i = |offset_i| + D_i + field |row_i(T⁻¹)| / (k0_i (1 −
/// r_i))`, with `D_i` the largest offset drift, and `r_i` the largest
/// relative scale drift plus the nonlinear terms' share of `k_i` at
/// `M_i` (found by iteration from 0). `None` when `k_i` may come near zero
/// there (`r_i ≥ 1/2`) or `T` is singular.
fn reading_box(cal: &CalibrationFile, t: &[[f64; 3]; 3], field: f64) -> Option<[f64; 3]> {
    let p = &cal.params;
    let covs = cal.covariates.as_deref().unwrap_or(&[]);
    let inv = nalgebra::Matrix3::from_fn(|i, j| t[i][j]).try_inverse()?;
    // The largest |Σ_p c[p-1] u^p| over the fitted range.
    let reach = |c: &Covariate, g: &Option<[Vec<f64>; 3]>, i: usize| {
        let span = (c.range[0] - c.reference)
            .abs()
            .max((c.range[1] - c.reference).abs());
        g.as_ref().map_or(0.0, |g| {
            g[i].iter()
                .enumerate()
                .map(|(n, d)| d.abs() * span.powi(n as i32 + 1))
                .sum::<f64>()
        })
    };
    let mut out = [0.0; 3];
    for (i, o) in out.iter_mut().enumerate() {
        let k = &p.k[i];
        let drift: f64 = covs
            .iter()
            .map(|c| reach(c, &c.coefficients.offset, i))
            .sum();
        let scale: f64 = covs
            .iter()
            .map(|c| reach(c, &c.coefficients.scale, i))
            .sum();
        let row = (0..3).map(|j| inv[(i, j)].powi(2)).sum::<f64>().sqrt();
        let mut m = 0.0f64;
        for _ in 0..4 {
            let nonlinear: f64 = k
                .iter()
                .enumerate()
                .skip(1)
                .map(|(n, kn)| kn.abs() * m.powi(n as i32))
                .sum::<f64>()
                / k[0].abs();
            let r = scale + nonlinear;
            if !(r < 0.5 && k[0] != 0.0) {
                return None;
            }
            m = p.offset[i].abs() + drift + field * row / (k[0].abs() * (1.0 - r));
        }
        *o = m;
    }
    out.iter().all(|m| m.is_finite()).then_some(out)
}

/// The error of the f32 export of `cal` against its f64 calibration (the
/// numbers of `fluxcal apply`).
///
/// The bound ([`F32Error::bound`], see the module documentation) holds for
/// every reading in [`F32Error::reading_bounds`]: those of fields up to
/// [`FIELD_MARGIN`] above the fit's largest (`fit.extrapolation`'s field
/// range and sphere fields, else the layout's constant field).
///
/// The measured error is over raw readings whose calibrated field covers
/// the sphere of directions (500 Fibonacci directions) at each end of the
/// fit's field range, mapped back through the linear part
/// `offset + (T diag(k0))^-1 B`, and, with covariates, at each covariate's
/// reference and at both ends of its fitted range. `None` when the file
/// records no field magnitude or the readings cannot be bounded.
pub fn f32_error(cal: &CalibrationFile) -> Option<F32Error> {
    let covs = cal.covariates.as_deref().unwrap_or(&[]);
    let extrapolation = cal.fit.as_ref().and_then(|f| f.extrapolation.as_ref());
    let fields: Vec<f64> = match (extrapolation, cal.layout.as_ref().and_then(|l| l.field)) {
        (Some(x), _) if x.field_range[0] < x.field_range[1] => x.field_range.to_vec(),
        (Some(x), _) => vec![x.field_range[0]],
        (None, Some(f)) => vec![f],
        (None, None) => return None,
    };
    if !fields.iter().all(|f| f.is_finite() && *f > 0.0) {
        return None;
    }
    // The largest field the bound covers: the fit's, and the sphere's
    // fields of the extrapolation assessment, plus the margin within
    // which eval counts a reading as inside the fit's range.
    let largest = fields
        .iter()
        .chain(extrapolation.map_or(&[][..], |x| &x.fields[..]))
        .fold(0.0f64, |a, f| a.max(*f));
    let smallest = fields.iter().fold(f64::INFINITY, |a, f| a.min(*f));
    let p = &cal.params;
    let t = angle_matrix(
        p.alpha_deg.to_radians(),
        p.beta_deg.to_radians(),
        p.gamma_deg.to_radians(),
    );
    let reading_bounds = reading_box(cal, &t, largest * (1.0 + FIELD_MARGIN))?;
    let single_rounding = Rounding {
        unit: f64::from(f32::EPSILON) / 2.0,
        single: true,
    };
    let double_rounding = Rounding {
        unit: f64::EPSILON / 2.0,
        single: false,
    };
    let bound_of =
        |b: [f64; 3]| single_rounding.bound(cal, &t, b) + double_rounding.bound(cal, &t, b);
    let bound = bound_of(reading_bounds);
    let min_field = smallest / (1.0 + FIELD_MARGIN);
    // The worse of the two ends (the scale factors' nonlinear terms could
    // make the bound grow faster than the field).
    let relative_bound = (bound_of(reading_box(cal, &t, min_field)?) / min_field)
        .max(bound / (largest * (1.0 + FIELD_MARGIN)));
    let single = Single {
        offset: p.offset.map(|v| v as f32),
        k: p.k.clone().map(|k| k.iter().map(|&v| v as f32).collect()),
        t: [t[0][0], t[0][1], t[1][1], t[2][0], t[2][1]].map(|v| v as f32),
    };
    let linear = nalgebra::Matrix3::from_fn(|i, j| t[i][j] * p.k[j][0]);
    let inv = linear.try_inverse()?;
    // The covariate settings: each covariate at its reference and at the
    // ends of its range, the others at their references.
    let mut settings: Vec<Vec<f64>> = vec![covs.iter().map(|c| c.reference).collect()];
    for (j, c) in covs.iter().enumerate() {
        for end in c.range {
            let mut v: Vec<f64> = covs.iter().map(|c| c.reference).collect();
            v[j] = end;
            settings.push(v);
        }
    }
    const DIRECTIONS: usize = 500;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let (mut worst, mut sum2, mut n) = (0.0f64, 0.0, 0usize);
    for values in &settings {
        let u: Vec<f64> = covs
            .iter()
            .zip(values)
            .map(|(c, &v)| c.offset_of(v, crate::model::covariate::Outside::Clamp).0)
            .collect();
        let at = crate::model::covariate::params_at(p, covs, &u);
        let ap = at.applier();
        for &f in &fields {
            for d in 0..DIRECTIONS {
                let z = 1.0 - 2.0 * (d as f64 + 0.5) / DIRECTIONS as f64;
                let r = (1.0 - z * z).sqrt();
                let phi = golden * d as f64;
                let b = nalgebra::Vector3::new(f * r * phi.cos(), f * r * phi.sin(), f * z);
                let m0 = inv * b;
                let m = [0, 1, 2].map(|i| m0[i] + p.offset[i]);
                let want = ap.apply(m);
                let got = apply_single(&single, covs, values, m.map(|v| v as f32));
                let err = crate::model::norm([0, 1, 2].map(|i| got[i] as f64 - want[i]));
                let mag = crate::model::norm(want);
                if !(err.is_finite() && mag > 0.0) {
                    // Overflow in f32: nothing is bounded.
                    return Some(F32Error {
                        bound: f64::INFINITY,
                        reading_bounds,
                        min_field,
                        relative_bound: f64::INFINITY,
                        measured_max: f64::INFINITY,
                        measured_rms: f64::INFINITY,
                        n: n + 1,
                    });
                }
                worst = worst.max(err);
                sum2 += err * err;
                n += 1;
            }
        }
    }
    (bound.is_finite() && smallest > 0.0).then(|| F32Error {
        bound,
        reading_bounds,
        min_field,
        relative_bound,
        measured_max: worst,
        measured_rms: (sum2 / n as f64).sqrt(),
        n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::covariate::{CovariateKind, CovariateSpec, DriftTerms, Outside};
    use crate::sim::simulate::{record, Bench, RecordOptions, Strategy};
    use crate::{calibrate, CalibrateOptions, CvPolicy, ModelChoice, ModelSpec};
    use rand::RngExt;

    /// A poly3 calibration with offset and scale drifts on a 20→40 °C ramp.
    fn drift_file() -> CalibrationFile {
        let ramp = RecordOptions {
            strategy: Strategy::Random { n: 3000 },
            ambient_ramp_c: Some([20.0, 40.0]),
        };
        let run = record(&Bench::mag3300(), &ramp, 9).unwrap();
        let options = CalibrateOptions {
            cv: CvPolicy::Off,
            covariates: vec![CovariateSpec {
                kind: CovariateKind::Temperature,
                order: 2,
                terms: DriftTerms::default(),
            }],
            ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3).unwrap()))
        };
        CalibrationFile::from_calibration(&calibrate(&run.samples(), &options).unwrap(), "nT", None)
    }

    /// The bound holds at random readings anywhere in its box and random
    /// covariate values, in and beyond the fitted range: f32 code against
    /// the f64 calibration, and it is within a small factor of the error
    /// measured (a bound, not a blanket).
    #[test]
    fn the_f32_bound_holds_over_its_box() {
        let cal = drift_file();
        let x = f32_error(&cal).unwrap();
        assert!(x.measured_max > 0.0 && x.measured_max <= x.bound, "{x:?}");
        assert!(x.bound < 20.0 * x.measured_max, "{x:?}");
        let p = &cal.params;
        let covs = cal.covariates.as_deref().unwrap();
        let t = angle_matrix(
            p.alpha_deg.to_radians(),
            p.beta_deg.to_radians(),
            p.gamma_deg.to_radians(),
        );
        let single = Single {
            offset: p.offset.map(|v| v as f32),
            k: p.k.clone().map(|k| k.iter().map(|&v| v as f32).collect()),
            t: [t[0][0], t[0][1], t[1][1], t[2][0], t[2][1]].map(|v| v as f32),
        };
        let mut rng = crate::numeric::rng(5);
        let [lo, hi] = covs[0].range;
        let mut worst = 0.0f64;
        for _ in 0..50_000 {
            let m: [f64; 3] = std::array::from_fn(|i| {
                let b = x.reading_bounds[i];
                rng.random_range(-b..b) as f32 as f64
            });
            let v = rng.random_range(lo - 10.0..hi + 10.0) as f32 as f64;
            let u = [covs[0].offset_of(v, Outside::Clamp).0];
            let want = crate::model::covariate::params_at(p, covs, &u).apply(m);
            let got = apply_single(&single, covs, &[v], m.map(|c| c as f32));
            let err = crate::model::norm([0, 1, 2].map(|i| got[i] as f64 - want[i]));
            worst = worst.max(err);
        }
        assert!(worst <= x.bound, "{worst} > {}", x.bound);
        // The box holds the fitted field with room to spare.
        let field = cal
            .fit
            .as_ref()
            .unwrap()
            .extrapolation
            .as_ref()
            .unwrap()
            .field_range[1];
        assert!(x.reading_bounds.iter().all(|b| *b > 0.9 * field), "{x:?}");
    }

    #[test]
    fn a_scale_factor_near_zero_in_the_box_is_not_bounded() {
        let mut cal = drift_file();
        // A nonlinearity that cancels k0 within the fitted field.
        cal.params.k[0][1] = -2.0 * cal.params.k[0][0] / 50_000.0;
        assert!(f32_error(&cal).is_none());
    }
}
