//! Orientation coverage: can the samples determine the model's parameters?
//!
//! A scalar calibration only sees `|B(m)|`, so it learns about the sensor
//! only along the field directions the samples visit. Samples on one plane
//! (the sensor turned about one axis) or on a small cap cannot fix the
//! ellipsoid, and a fit to them returns numbers that mean nothing. This
//! module measures the spread and refuses such data with a message that says
//! what is missing.
//!
//! Four measures, each computed without a fit:
//!
//! - **Planarity** (raw readings, no centre needed): the readings' scatter
//!   about their centroid has eigenvalues `λ1 ≥ λ2 ≥ λ3` with normal `n3`.
//!   The samples lie within `θ_plane = asin(max_k |(m_k - m̄)·n3| / ρ)` of one
//!   plane, `ρ = √(λ1 + λ2)` the in-plane radius. A sensor turned about one
//!   axis traces one circle (one plane section of the ellipsoid): `θ_plane`
//!   is then the noise over the radius. A full sphere gives 90°.
//! - **Direction scatter**: unit directions `u_k` of the linear start's
//!   calibrated vectors (paper eq. 2 from the ellipsoid of
//!   [`crate::solve::quadric`]), scatter matrix `T = (1/N) Σ u_k u_kᵀ`, eigenvalues
//!   descending, summing to 1; `1/3` each for uniform coverage, `(1/2, 1/2,
//!   0)` for one great circle.
//! - **Cap**: the largest angle between a direction and the mean direction
//!   (180° when the mean is near zero, i.e. the directions surround the
//!   centre).
//! - **Cells**: the fraction of [`CELLS`] equal-area cells of the sphere hit
//!   by a direction (bands of equal height in `u_z`, which have equal area by
//!   Archimedes' theorem, times equal sectors in azimuth).
//!
//! - **Lines and levels** (for stepped runs, a coil facility): the lines
//!   through the centre the field takes and the distinct values of each
//!   axis's reading: too few lines cannot
//!   determine the angles, too few levels a polynomial scale factor.
//!
//! and one measure of the model itself: the **condition number** of the
//! Jacobian of the scalar residuals (eq. 7) at the linear start, columns
//! scaled to unit norm, `√(λmax/λmin)` of the equilibrated `JᵀJ`, in the
//! well-conditioned basis of [`crate::model::Basis`]. It says whether the
//! samples determine every parameter of the requested model; the parameter
//! with the largest share of the weakest eigenvector is named.

use crate::calibrate::fit::starts;
use crate::calibrate::fit::starts::basis_from_start;
pub use crate::calibrate::geometry::PLANE_REFUSE_DEG;
use crate::calibrate::geometry::{eigen3, plane_angle};
use crate::calibrate::problem::scalar::ScalarProblem;
use crate::model::{norm, BasisModel, ModelSpec, Params, Structure};
use crate::numeric::accumulate::subsample;
use crate::solve::lm::Problem;
use crate::Error;
use nalgebra::{DMatrix, Matrix3, SymmetricEigen};
use serde::{Deserialize, Serialize};

/// Most samples [`assess`] measures; above, a [`subsample`] of this many.
pub(crate) const ASSESS_MAX: usize = 10_000;

/// Equal-area bands in `u_z`.
pub const BANDS: usize = 4;
/// Azimuth sectors per band.
pub const SECTORS: usize = 12;
/// Number of equal-area sphere cells (each 1/48 of the sphere, ~860 deg²).
pub const CELLS: usize = BANDS * SECTORS;

/// Samples within this many degrees of one plane get a warning.
pub const PLANE_WARN_DEG: f64 = 15.0;
/// Directions within a cap of this half-angle (degrees) are refused.
pub const CAP_REFUSE_DEG: f64 = 30.0;
/// Directions within a cap of this half-angle (degrees) get a warning.
pub const CAP_WARN_DEG: f64 = 60.0;
/// A scaled-Jacobian condition number above this is refused: the weakest
/// parameter combination is then determined 10⁵ times worse than the best,
/// and on simulated caps and single-axis rotations the fitted offsets miss
/// by thousands of nT at 1 nT noise.
pub const CONDITION_REFUSE: f64 = 1e5;
/// A scaled-Jacobian condition number above this gets a warning (the
/// paper's 36-position set gives ~4e3 for poly2 and ~2e4 for poly3).
pub const CONDITION_WARN: f64 = 3e3;
/// Fewer cells hit than this fraction gets a warning.
pub const CELLS_WARN_FRACTION: f64 = 0.25;

/// How trustworthy the coverage is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Level {
    /// No concern.
    Good,
    /// The fit can run, but its parameters may be poorly determined.
    Marginal,
    /// The data cannot determine the parameters: `fit` refuses.
    Poor,
}

/// One thing found about the coverage, with its level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Finding {
    /// How serious it is.
    pub level: Level,
    /// What is wrong and what to do, in words for the user.
    pub message: String,
}

/// Coverage of a data set for one model (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Coverage {
    /// Number of samples.
    pub n: usize,
    /// Model assessed.
    pub model: String,
    /// Its number of parameters.
    pub n_params: usize,
    /// Angle within which all samples lie of one plane, degrees (90 for a
    /// full sphere).
    #[serde(with = "crate::calibrate::crossval::nan_as_null")]
    pub plane_deg: f64,
    /// Eigenvalues of the direction scatter matrix, descending, sum 1
    /// (NaN, stored as `null`, if they could not be computed).
    #[serde(with = "crate::calibrate::crossval::nan_as_null::vec")]
    pub eigenvalues: Vec<f64>,
    /// Largest angle between a direction and the mean direction, degrees.
    #[serde(with = "crate::calibrate::crossval::nan_as_null")]
    pub cap_deg: f64,
    /// Equal-area cells hit by a direction.
    pub cells_hit: usize,
    /// Number of equal-area cells ([`CELLS`]).
    pub cells: usize,
    /// Condition number of the column-scaled Jacobian at the linear start
    /// (`None` when the linear start failed; an infinite one, for a
    /// singular Jacobian, is stored as `null` and reads back as `None`).
    pub condition: Option<f64>,
    /// Parameter with the largest share of the worst-determined direction.
    pub weakest: Option<String>,
    /// The worst level among the findings (`good` when there are none).
    pub level: Level,
    /// What was found, worst first.
    pub findings: Vec<Finding>,
}

impl Coverage {
    /// Fraction of the sphere's equal-area cells hit.
    pub fn cells_fraction(&self) -> f64 {
        self.cells_hit as f64 / self.cells as f64
    }

    /// The refusal, when the level is [`Level::Poor`]: an
    /// [`Error::PoorCoverage`] whose message lists every poor finding.
    pub fn refusal(&self) -> Option<Error> {
        let poor: Vec<String> = self
            .findings
            .iter()
            .filter(|f| f.level == Level::Poor)
            .map(|f| f.message.clone())
            .collect();
        (!poor.is_empty()).then(|| Error::PoorCoverage {
            model: Some(self.model.clone()),
            findings: poor,
        })
    }

    /// Counts the cells again as `hit`, the cells the fitted calibration's
    /// directions hit: [`assess`] runs before the fit and counts its
    /// start's, which on a coil run whose quadric is no ellipsoid scatter
    /// over more of the sphere (46 of 48 cells, 43 calibrated). The cells'
    /// finding and the level follow the new count; the other findings (the
    /// refusals among them) stay as assessed.
    pub(crate) fn recount_cells(&mut self, hit: usize) {
        if hit == self.cells_hit || self.cells != CELLS {
            return;
        }
        let old = cells_finding(self.cells_hit);
        self.findings.retain(|f| Some(f) != old.as_ref());
        if let Some(f) = cells_finding(hit) {
            self.findings.push(f);
            self.findings.sort_by_key(|f| std::cmp::Reverse(f.level));
        }
        self.cells_hit = hit;
        self.level = self
            .findings
            .iter()
            .map(|f| f.level)
            .max()
            .unwrap_or(Level::Good);
    }

    /// The messages of the marginal findings.
    pub fn warnings(&self) -> Vec<&str> {
        self.findings
            .iter()
            .filter(|f| f.level == Level::Marginal)
            .map(|f| f.message.as_str())
            .collect()
    }
}

/// The finding for directions that hit only `hit` of the [`CELLS`] cells,
/// when that is fewer than [`CELLS_WARN_FRACTION`] of them.
fn cells_finding(hit: usize) -> Option<Finding> {
    ((hit as f64) < CELLS_WARN_FRACTION * CELLS as f64).then(|| Finding {
        level: Level::Marginal,
        message: format!("the field directions hit only {hit} of {CELLS} equal-area cells of the sphere: rotate through more orientations"),
    })
}

/// RMS distance of the readings from their mean, and the mean's magnitude
/// plus that spread (the scale it is judged against).
fn spread_and_size(m: &[[f64; 3]]) -> (f64, f64) {
    let n = m.len().max(1) as f64;
    let c = m.iter().fold([0.0; 3], |a, x| {
        [a[0] + x[0] / n, a[1] + x[1] / n, a[2] + x[2] / n]
    });
    let ss: f64 = m
        .iter()
        .map(|x| (0..3).map(|i| (x[i] - c[i]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / n;
    let spread = ss.sqrt();
    (spread, crate::model::norm(c) + spread)
}

/// The equal-area cell of a unit direction.
pub fn cell_of(u: [f64; 3]) -> usize {
    let band = (((u[2].clamp(-1.0, 1.0) + 1.0) / 2.0 * BANDS as f64) as usize).min(BANDS - 1);
    let phi = u[1].atan2(u[0]) + std::f64::consts::PI;
    let sector = ((phi / std::f64::consts::TAU * SECTORS as f64) as usize).min(SECTORS - 1);
    band * SECTORS + sector
}

/// `2nd`, `3rd`, `11th`, `21st`, ...
pub fn ordinal(k: usize) -> String {
    let suffix = match (k % 10, k % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{k}{suffix}")
}

/// Unit field directions in the sensor frame: the linear start's calibrated
/// vectors when it exists, else the readings about their centroid.
pub fn directions(m: &[[f64; 3]], start: Option<&Params>) -> Vec<[f64; 3]> {
    let centroid = {
        let n = m.len().max(1) as f64;
        let mut c = [0.0; 3];
        for x in m {
            for i in 0..3 {
                c[i] += x[i] / n;
            }
        }
        c
    };
    let ap = start.map(|p| p.applier());
    m.iter()
        .filter_map(|x| {
            let v = match &ap {
                Some(a) => a.apply(*x),
                None => [x[0] - centroid[0], x[1] - centroid[1], x[2] - centroid[2]],
            };
            let r = norm(v);
            (r > 0.0 && r.is_finite()).then(|| v.map(|c| c / r))
        })
        .collect()
}

/// Condition number of the column-scaled Jacobian of model `spec` at the
/// linear start, and the parameter dominating its weakest direction.
fn conditioning(
    m: &[[f64; 3]],
    f: &[f64],
    spec: ModelSpec,
    start: &Params,
) -> Option<(f64, String)> {
    let model = BasisModel {
        spec,
        basis: basis_from_start(m, f, start),
    };
    let p = model.from_params(start);
    let problem = ScalarProblem {
        model,
        m,
        f,
        weights: None,
    };
    let mut ne = problem.normal_equations(&p);
    ne.symmetrize();
    let n = ne.n;
    let d: Vec<f64> = (0..n).map(|i| ne.jtj[i * n + i].sqrt()).collect();
    let names = spec.param_names();
    if let Some(i) = d.iter().position(|v| !(*v > 0.0 && v.is_finite())) {
        return Some((f64::INFINITY, names[i].clone()));
    }
    let a = DMatrix::from_fn(n, n, |i, j| ne.jtj[i * n + j] / (d[i] * d[j]));
    let e = SymmetricEigen::try_new(a, 1e-15, 1000)?;
    let (imax, imin) = (e.eigenvalues.imax(), e.eigenvalues.imin());
    let (lmax, lmin) = (e.eigenvalues[imax], e.eigenvalues[imin]);
    let v = e.eigenvectors.column(imin);
    let weakest = (0..n)
        .max_by(|&i, &j| v[i].abs().total_cmp(&v[j].abs()))
        .map(|i| names[i].clone())?;
    let cond = if lmin > 0.0 {
        (lmax / lmin).sqrt()
    } else {
        f64::INFINITY
    };
    Some((cond, weakest))
}

/// Directions closer than this to one line through the centre (degrees)
/// count as one line in [`lines`].
pub const LINE_TOLERANCE_DEG: f64 = 2.0;

/// Distinct lines through the centre (a direction and its opposite are one
/// line) among unit directions, counted up to `cap`: greedy clustering
/// within [`LINE_TOLERANCE_DEG`].
pub fn lines(dirs: &[[f64; 3]], cap: usize) -> usize {
    let cos = LINE_TOLERANCE_DEG.to_radians().cos();
    let mut reps: Vec<[f64; 3]> = Vec::new();
    for u in dirs {
        if reps.len() >= cap {
            break;
        }
        if !reps
            .iter()
            .any(|r| (u[0] * r[0] + u[1] * r[1] + u[2] * r[2]).abs() > cos)
        {
            reps.push(*u);
        }
    }
    reps.len()
}

/// Values of one axis's readings closer than this fraction of the axis's
/// range count as one level in [`levels`].
pub const LEVEL_TOLERANCE: f64 = 0.01;

/// Distinct values of each axis's readings: the sorted values split where
/// two neighbours are more than [`LEVEL_TOLERANCE`] of the range apart, and
/// a cluster wider than that counts as `⌈width / tolerance⌉` levels (a
/// continuum of readings, as a rotation gives, is many levels, not one).
pub fn levels(m: &[[f64; 3]]) -> [usize; 3] {
    [0, 1, 2].map(|i| {
        let mut v: Vec<f64> = m.iter().map(|x| x[i]).filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let (Some(&lo), Some(&hi)) = (v.first(), v.last()) else {
            return 0;
        };
        let tol = LEVEL_TOLERANCE * (hi - lo);
        if tol.is_nan() || tol <= 0.0 {
            return 1;
        }
        let (mut count, mut start) = (0, lo);
        for w in v.windows(2) {
            if w[1] - w[0] > tol {
                count += ((w[0] - start) / tol).ceil().max(1.0) as usize;
                start = w[1];
            }
        }
        count + ((hi - start) / tol).ceil().max(1.0) as usize
    })
}

/// What a stepped run (a coil facility: few directions, few magnitudes)
/// cannot determine, as findings.
///
/// - **Lines**: the scalar data see the shape matrix `S = AᵀA` of eq. 3
///   only through `uᵀSu` for the lines `u` the field takes through the
///   centre, one number per line. `S` has 6 terms (3 on the diagonal for
///   `diag`, 1 for `offset`), so fewer lines than that leave the angles
///   (or scales) undetermined: a run along the three coil axes only gives
///   3 lines, which determine `diag` but not the angles of `linear`.
/// - **Levels**: axis `i`'s scale factor of order `n` makes its term
///   `k_i(m_i)(m_i - e_i)` a polynomial of degree `n + 1` in the reading
///   `m_i` (eq. 6), which needs at least `n + 2` distinct values of `m_i`.
///   The values come from directions and magnitudes together: a rotation
///   or a coil run through many directions gives each axis a continuum, but
///   a coil run at one magnitude along the three axes gives each axis three
///   (`-F, 0, F`), enough for `linear` and `poly1` but not a cubic.
///
/// A rotation through many orientations never meets either limit.
fn stepped_findings(
    m: &[[f64; 3]],
    dirs: &[[f64; 3]],
    spec: ModelSpec,
    all: &str,
) -> Vec<(Level, String)> {
    let mut out = Vec::new();
    let need_lines = match spec.structure {
        Structure::Full => 6,
        Structure::Diag => 3,
        Structure::Offset => 1,
    };
    let found = lines(dirs, need_lines);
    if found < need_lines {
        let what = match spec.structure {
            Structure::Full => "the angles α, β, γ",
            _ => "the scale factors",
        };
        out.push((
            Level::Poor,
            format!("the field directions of {all} lie along only {found} lines through the centre (within {LINE_TOLERANCE_DEG}°), and model '{spec}' needs {need_lines}: {what} are not determined; step the field along more directions, including diagonals between the axes"),
        ));
    }
    let lv = levels(m);
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        let need = spec.orders[i] + 2;
        if lv[i] < need {
            out.push((
                Level::Poor,
                format!("the {axis} readings take only {} distinct values (the run's directions × magnitudes): a scale factor of order {} on that axis needs at least {need}; step the field through more magnitudes or directions, or use a lower order", lv[i], spec.orders[i]),
            ));
        }
    }
    out
}

/// Measures the coverage of readings `m` (input units) with reference `f`
/// for model `spec`. Never fails: what cannot be computed is a finding.
///
/// Above `ASSESS_MAX` samples the measures are taken on one sample in
/// each run of k = ⌈N / ASSESS_MAX⌉ ([`subsample`], so the whole recording
/// is spanned): the spread of
/// directions and the scaled condition number do not need a million samples,
/// and the check then costs milliseconds beside the fit.
pub fn assess(m_all: &[[f64; 3]], f_all: &[f64], spec: ModelSpec) -> Coverage {
    let n = m_all.len();
    let step = n.div_ceil(ASSESS_MAX).max(1);
    let (m_sub, f_sub) = (subsample(m_all, ASSESS_MAX), subsample(f_all, ASSESS_MAX));
    let (m, f) = (&m_sub[..], &f_sub[..]);
    let all = if step > 1 {
        format!("the {n} samples (one in every {step} measured)")
    } else {
        format!("all {n} samples")
    };
    let n_params = spec.n_params();
    let mut findings = Vec::new();
    let mut add = |level, message: String| findings.push(Finding { level, message });

    if n < n_params {
        add(
            Level::Poor,
            format!("{n} samples are fewer than the {n_params} parameters of the model: record more orientations"),
        );
    } else if n < 2 * n_params {
        add(
            Level::Marginal,
            format!("{n} samples for {n_params} parameters leave little to check the fit against: record at least {} orientations", 3 * n_params),
        );
    }

    let plane_deg = if n >= 3 { plane_angle(m) } else { 0.0 };
    let (spread, size) = spread_and_size(m);
    if n >= 2 && spread <= 1e-6 * size {
        add(
            Level::Poor,
            format!("all readings are identical ({n} samples, spread {spread:.3e} against magnitude {size:.3e}): the sensor was not rotated; turn it through many orientations"),
        );
    } else if n >= 3 && plane_deg < PLANE_REFUSE_DEG {
        add(Level::Poor, format!("{all} lie within {plane_deg:.1}° of one plane: the sensor was turned about one axis only; rotate the sensor about a second axis"));
    } else if n >= 3 && plane_deg < PLANE_WARN_DEG {
        add(Level::Marginal, format!("{all} lie within {plane_deg:.1}° of one plane: the direction across it is poorly determined; rotate the sensor about a second axis"));
    }

    let start = if n >= 9 && plane_deg >= PLANE_REFUSE_DEG {
        // The fit's own start (the quadric, or the best further start when
        // the quadric is not an ellipsoid), so that coverage judges the
        // data, not the algebraic fit.
        match starts::choose(m, f, None, spec.capped(0)) {
            Ok(c) => Some(c.params),
            Err(e) => {
                add(Level::Poor, format!("no ellipsoid fits the readings ({e})"));
                None
            }
        }
    } else {
        None
    };
    let dirs = directions(m, start.as_ref());
    let nd = dirs.len().max(1) as f64;
    let mut t = Matrix3::zeros();
    let mut mean = [0.0; 3];
    let mut hit = [false; CELLS];
    for u in &dirs {
        for i in 0..3 {
            mean[i] += u[i] / nd;
            for j in 0..3 {
                t[(i, j)] += u[i] * u[j] / nd;
            }
        }
        hit[cell_of(*u)] = true;
    }
    let eigenvalues = eigen3(t).map(|(v, _)| v).unwrap_or([f64::NAN; 3]).to_vec();
    let cells_hit = hit.iter().filter(|h| **h).count();
    let mlen = norm(mean);
    let cap_deg = if mlen < 1e-3 {
        180.0
    } else {
        let c = mean.map(|x| x / mlen);
        dirs.iter()
            .map(|u| {
                (u[0] * c[0] + u[1] * c[1] + u[2] * c[2])
                    .clamp(-1.0, 1.0)
                    .acos()
            })
            .fold(0.0, f64::max)
            .to_degrees()
    };
    if start.is_some() {
        if cap_deg < CAP_REFUSE_DEG {
            add(Level::Poor, format!("the field directions of {all} lie within {cap_deg:.0}° of one direction (a small cap of the sphere): turn the sensor through many more orientations, including upside down"));
        } else if cap_deg < CAP_WARN_DEG {
            add(Level::Marginal, format!("the field directions of {all} lie within {cap_deg:.0}° of one direction: offsets and scales are poorly separated; turn the sensor through more orientations, including upside down"));
        }
        if let Some(f) = cells_finding(cells_hit) {
            add(f.level, f.message);
        }
    }

    if start.is_some() {
        for (level, message) in stepped_findings(m, &dirs, spec, &all) {
            add(level, message);
        }
    }

    let (condition, weakest) = match (&start, n >= n_params) {
        (Some(p), true) => match conditioning(m, f, spec, p) {
            Some((c, w)) => (Some(c), Some(w)),
            None => (None, None),
        },
        _ => (None, None),
    };
    if let (Some(c), Some(w)) = (condition, &weakest) {
        let cs = if c.is_finite() {
            format!("{c:.1e}")
        } else {
            "infinite".into()
        };
        if c.is_nan() || c > CONDITION_REFUSE {
            add(Level::Poor, format!("the samples do not determine all {n_params} parameters (scaled Jacobian condition number {cs}, weakest: {w}): use a simpler model or record more orientations"));
        } else if c > CONDITION_WARN {
            add(Level::Marginal, format!("some parameters are poorly determined (scaled Jacobian condition number {cs}, weakest: {w}): check their standard errors"));
        }
    }

    findings.sort_by_key(|f| std::cmp::Reverse(f.level));
    Coverage {
        n,
        model: spec.to_string(),
        n_params,
        plane_deg,
        eigenvalues,
        cap_deg,
        cells_hit,
        cells: CELLS,
        condition,
        weakest,
        level: findings.first().map_or(Level::Good, |f| f.level),
        findings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::simulate::{random_direction, rng, synthesize, unit_test_sensor as sensor};

    #[test]
    fn cells_have_equal_area() {
        // Uniform directions fill every cell about equally.
        let mut r = rng(3);
        let mut count = [0usize; CELLS];
        let n = 48_000;
        for _ in 0..n {
            count[cell_of(random_direction(&mut r))] += 1;
        }
        let expect = (n / CELLS) as f64;
        for c in count {
            assert!(
                (c as f64 - expect).abs() < 5.0 * expect.sqrt(),
                "{c} vs {expect}"
            );
        }
    }

    #[test]
    fn full_sphere_is_good() {
        let mut r = rng(1);
        let b: Vec<[f64; 3]> = (0..400)
            .map(|_| random_direction(&mut r).map(|x| x * 49_000.0))
            .collect();
        let d = synthesize(&sensor(), &b, 1.0, &mut r);
        let c = assess(&d.m, &d.f, ModelSpec::poly(3).unwrap());
        assert_eq!(c.level, Level::Good, "{:?}", c.findings);
        assert!(c.plane_deg > 60.0);
        assert!(c.eigenvalues.iter().all(|v| (v - 1.0 / 3.0).abs() < 0.05));
        assert!(c.cells_hit >= 46, "{}", c.cells_hit);
        assert!(c.condition.unwrap() < CONDITION_WARN);
        assert!(c.refusal().is_none());
    }

    /// The count after the fit replaces the start's: too few cells (10 of
    /// 48, under a quarter) add the cells' finding (and the level), enough
    /// remove it again.
    #[test]
    fn recounted_cells_move_their_finding_and_the_level() {
        let mut r = rng(1);
        let b: Vec<[f64; 3]> = (0..400)
            .map(|_| random_direction(&mut r).map(|x| x * 49_000.0))
            .collect();
        let d = synthesize(&sensor(), &b, 1.0, &mut r);
        let mut c = assess(&d.m, &d.f, ModelSpec::LINEAR);
        assert_eq!((c.level, c.findings.len()), (Level::Good, 0));
        c.recount_cells(10);
        assert_eq!((c.cells_hit, c.level), (10, Level::Marginal));
        assert_eq!(
            c.warnings(),
            vec![cells_finding(10).unwrap().message.as_str()]
        );
        c.recount_cells(40);
        assert_eq!((c.cells_hit, c.level), (40, Level::Good));
        assert!(c.findings.is_empty(), "{:?}", c.findings);
    }

    #[test]
    fn one_plane_is_refused_with_the_reason() {
        // Turned about the vertical only: the field (inclination 60°) traces
        // a cone, the readings one circle.
        let mut r = rng(2);
        let b: Vec<[f64; 3]> = (0..400)
            .map(|k| {
                let h = 0.3 + k as f64 * std::f64::consts::TAU / 400.0;
                let (inc, f) = (60f64.to_radians(), 49_000.0);
                [
                    f * inc.cos() * h.cos(),
                    f * inc.cos() * h.sin(),
                    f * inc.sin(),
                ]
            })
            .collect();
        let d = synthesize(&sensor(), &b, 1.0, &mut r);
        let c = assess(&d.m, &d.f, ModelSpec::LINEAR);
        assert_eq!(c.level, Level::Poor);
        let msg = c.refusal().unwrap().to_string();
        assert!(
            msg.contains("all 400 samples lie within 0.0° of one plane"),
            "{msg}"
        );
        assert!(
            msg.contains("rotate the sensor about a second axis"),
            "{msg}"
        );
    }

    #[test]
    fn small_cap_is_refused() {
        let mut r = rng(4);
        let mut b = Vec::new();
        while b.len() < 300 {
            let u = random_direction(&mut r);
            if u[2] > 20f64.to_radians().cos() {
                b.push(u.map(|x| x * 49_000.0));
            }
        }
        let d = synthesize(&sensor(), &b, 1.0, &mut r);
        let c = assess(&d.m, &d.f, ModelSpec::LINEAR);
        assert_eq!(c.level, Level::Poor, "{c:?}");
        assert!(c.cap_deg < 25.0, "{}", c.cap_deg);
        assert!(c.refusal().unwrap().to_string().contains("small cap"));
    }

    #[test]
    fn ordinals() {
        let v: Vec<String> = [1, 2, 3, 4, 11, 12, 13, 21, 22, 50, 101, 111]
            .map(ordinal)
            .to_vec();
        assert_eq!(
            v,
            [
                "1st", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "50th",
                "101st", "111th"
            ]
        );
    }

    #[test]
    fn large_sets_are_measured_on_a_stride() {
        let mut r = rng(6);
        let b: Vec<[f64; 3]> = (0..3 * ASSESS_MAX)
            .map(|k| {
                let h = 0.3 + k as f64 * 0.001;
                let f = 49_000.0;
                [f * 0.5 * h.cos(), f * 0.5 * h.sin(), f * 0.75f64.sqrt()]
            })
            .collect();
        let d = synthesize(&sensor(), &b, 1.0, &mut r);
        let c = assess(&d.m, &d.f, ModelSpec::LINEAR);
        assert_eq!(c.n, 3 * ASSESS_MAX);
        let msg = c.refusal().unwrap().to_string();
        assert!(
            msg.contains(&format!(
                "the {} samples (one in every 3 measured) lie within 0.0° of one plane",
                3 * ASSESS_MAX
            )),
            "{msg}"
        );
    }

    #[test]
    fn too_few_samples_are_refused() {
        let mut r = rng(5);
        let b: Vec<[f64; 3]> = (0..12)
            .map(|_| random_direction(&mut r).map(|x| x * 49_000.0))
            .collect();
        let d = synthesize(&sensor(), &b, 1.0, &mut r);
        let c = assess(&d.m, &d.f, ModelSpec::poly(3).unwrap());
        let msg = c.refusal().unwrap().to_string();
        assert!(
            msg.contains("12 samples are fewer than the 18 parameters"),
            "{msg}"
        );
    }
}
