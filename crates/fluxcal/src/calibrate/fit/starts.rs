//! Where the scalar fit starts: the algebraic quadric of eq. 5 when it is an
//! ellipsoid, otherwise the best of several starts (docs/architecture.md §6 "Starts").
//!
//! The quadric minimises an algebraic error in `F²`. With a varying `F` and
//! a segment of the recording that disagrees with the rest (a thermal test
//! whose offsets drift), it can be indefinite although the scalar problem
//! `min Σ (|B(m_k)| - F_k)²` is well posed. A start is not a gate: when the
//! quadric is not positive definite (or cannot be solved), [`choose`] tries
//!
//! - [`StartKind::Constrained`]: the ellipsoid-specific fit of
//!   [`quadric::fit_ellipsoid_pd`] (Li & Griffiths 2004),
//! - [`StartKind::Diagonal`]: the axis-aligned least-squares ellipsoid of
//!   [`quadric::fit_diagonal`],
//! - [`StartKind::UnitAxes`]: unit axes about the mean reading with the mean
//!   scale ([`quadric::unit_axes`]),
//!
//! runs a short LM (`SHORT_LM_ITERATIONS`) of the order-0 model from each,
//! and keeps the one with the lowest scalar cost. Refusing the data is left
//! to their own measures (coverage, conditioning, collapse); a start fails
//! only when none of them exists (readings without spread), or when the
//! quadric's system is singular (readings on a plane, a line, too few
//! directions) for a model with angles.
//!
//! When the quadric is positive definite it is the start, as before, with
//! no extra pass over the data.

use crate::calibrate::problem::scalar::ScalarProblem;
use crate::error::{Error, Result};
use crate::model::{metrics, Basis, BasisModel, ModelSpec, Params, Structure};
use crate::numeric::accumulate::chunked;
use crate::solve::lm::{levenberg_marquardt, LmOptions};
use crate::solve::quadric;

crate::internal! {
/// The basis for a linear start: centre at its offsets, radius the RMS of
/// `|m - e|`, reference scale the RMS of `F`.
pub fn basis_from_start(m: &[[f64; 3]], f: &[f64], start: &Params) -> Basis {
    let e = start.offset;
    let n = m.len() as f64;
    let r2 = chunked(
        m,
        || 0.0,
        |acc, _, c| {
            for x in c {
                *acc += (x[0] - e[0]).powi(2) + (x[1] - e[1]).powi(2) + (x[2] - e[2]).powi(2);
            }
        },
        |a, b| *a += b,
    );
    let f2: f64 = f.iter().map(|v| v * v).sum();
    Basis {
        center: e,
        radius: (r2 / n).sqrt(),
        f_scale: (f2 / n).sqrt(),
    }
}
}

/// LM iterations from each further start before they are compared: enough
/// for any of them to reach the basin of its optimum (the continuation
/// then finishes the job from the winner), few enough that three of them
/// cost little beside the fit.
pub(crate) const SHORT_LM_ITERATIONS: usize = 30;

/// Which start a fit began from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartKind {
    /// The algebraic quadric of eq. 5 ([`quadric::fit_ellipsoid`]).
    Quadric,
    /// The ellipsoid-specific fit ([`quadric::fit_ellipsoid_pd`]).
    Constrained,
    /// The axis-aligned least-squares ellipsoid ([`quadric::fit_diagonal`]).
    Diagonal,
    /// Unit axes with the mean scale ([`quadric::unit_axes`]).
    UnitAxes,
}

impl StartKind {
    /// The further starts, in the order [`choose`] tries them (ties go to
    /// the first).
    pub const FALLBACKS: [StartKind; 3] = [
        StartKind::Constrained,
        StartKind::Diagonal,
        StartKind::UnitAxes,
    ];

    /// The name in the fit's stages (`ellipsoid` for the quadric, as fluxcal
    /// has always written it).
    pub fn name(self) -> &'static str {
        match self {
            StartKind::Quadric => "ellipsoid",
            StartKind::Constrained => "ellipsoid-pd",
            StartKind::Diagonal => "diagonal",
            StartKind::UnitAxes => "unit-axes",
        }
    }

    /// The start of this kind for readings `m` and reference `f`, before any
    /// refinement (linear-model parameters).
    pub fn start(self, m: &[[f64; 3]], f: &[f64]) -> Result<Params> {
        match self {
            StartKind::Quadric => quadric::fit_ellipsoid(m, f).map(|(_, p)| p),
            StartKind::Constrained => quadric::fit_ellipsoid_pd(m, f).map(|(_, p)| p),
            StartKind::Diagonal => quadric::fit_diagonal(m, f).map(|(_, p)| p),
            StartKind::UnitAxes => quadric::unit_axes(m, f),
        }
    }
}

/// One further start that [`choose`] tried.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// Which start.
    pub kind: StartKind,
    /// Its eq. 8 RMS after the short LM (reference units), or why it does
    /// not exist.
    pub rms: std::result::Result<f64, String>,
}

/// The start [`choose`] picked.
#[derive(Debug, Clone, PartialEq)]
pub struct Chosen {
    /// Which start won.
    pub kind: StartKind,
    /// The winner before refinement.
    pub initial: Params,
    /// Where the fit goes on from: the quadric itself, or the winner after
    /// its short LM of the order-0 model.
    pub params: Params,
    /// Eq. 8 RMS of `params` (reference units).
    pub rms: f64,
    /// LM iterations spent on the winner (0 for the quadric).
    pub iterations: usize,
    /// Every further start tried, in [`StartKind::FALLBACKS`] order (empty
    /// when the quadric was an ellipsoid).
    pub trials: Vec<Trial>,
}

/// Picks the start of a fit of `order0` (the order-0 model of the fit's
/// structure) to readings `m`, reference `f` and optional weights (see the
/// module documentation).
///
/// Fails with the quadric's error only when no further start exists either,
/// or when there are too few samples for any start.
pub fn choose(
    m: &[[f64; 3]],
    f: &[f64],
    weights: Option<&[f64]>,
    order0: ModelSpec,
) -> Result<Chosen> {
    let quadric_error = match quadric::fit_ellipsoid(m, f) {
        Ok((_, p)) => {
            return Ok(Chosen {
                kind: StartKind::Quadric,
                rms: metrics::rms_after(&p, m, f),
                initial: p.clone(),
                params: p,
                iterations: 0,
                trials: Vec::new(),
            })
        }
        Err(e @ Error::TooFewSamples { .. }) => return Err(e),
        // A singular quadric system (readings on a plane, a line or along
        // too few directions) cannot determine the angles of the full
        // structure: that is the data's own measure, not a bad start. The
        // diag and offset structures need less and go on to the further
        // starts (a run along the three coil axes determines them).
        Err(e @ Error::PoorCoverage { .. }) if order0.structure == Structure::Full => {
            return Err(e)
        }
        Err(e) => e,
    };
    // Readings within a few degrees of one plane (one circle: a sensor
    // turned about one axis) determine no ellipsoid whatever the start:
    // the quadric's reason stands, even with `--force`.
    if crate::calibrate::geometry::plane_angle(m) < crate::calibrate::geometry::PLANE_REFUSE_DEG {
        return Err(quadric_error);
    }
    let lm = LmOptions {
        max_iterations: SHORT_LM_ITERATIONS,
        ..LmOptions::default()
    };
    let mut trials = Vec::new();
    // (cost, kind, initial, refined, iterations) of the best so far.
    let mut best: Option<(f64, StartKind, Params, Params, usize)> = None;
    for kind in StartKind::FALLBACKS {
        let initial = match kind.start(m, f) {
            Ok(p) => p,
            Err(e) => {
                trials.push(Trial {
                    kind,
                    rms: Err(e.to_string()),
                });
                continue;
            }
        };
        let model = BasisModel {
            spec: order0,
            basis: basis_from_start(m, f, &initial),
        };
        let problem = ScalarProblem {
            model,
            m,
            f,
            weights,
        };
        let report = levenberg_marquardt(&problem, &model.from_params(&initial), &lm);
        let refined = model.to_params(&report.params);
        // The costs are comparable: every basis divides F by the same RMS.
        let cost = report.cost;
        if !cost.is_finite() || refined.validate().is_err() {
            trials.push(Trial {
                kind,
                rms: Err("its refinement did not give usable parameters".into()),
            });
            continue;
        }
        trials.push(Trial {
            kind,
            rms: Ok(metrics::rms_after(&refined, m, f)),
        });
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, kind, initial, refined, report.iterations));
        }
    }
    let Some((_, kind, initial, params, iterations)) = best else {
        return Err(quadric_error);
    };
    Ok(Chosen {
        kind,
        rms: metrics::rms_after(&params, m, f),
        initial,
        params,
        iterations,
        trials,
    })
}
