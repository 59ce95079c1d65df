//! Coil-facility data (docs/architecture.md §6): a field stepped through directions and
//! magnitudes. A thermal segment whose offsets drift makes the algebraic
//! quadric of eq. 5 indefinite; every model must still fit, to the optimum
//! an independent solver (the `levenberg-marquardt` crate) reaches from the
//! same start. Clean coil runs must recover the sensor, and coverage must
//! say what stepped runs cannot determine.

use crate::common;

use fluxcal::calibrate::coverage::{assess, Level};
use fluxcal::calibrate::starts::StartKind;
use fluxcal::sim::simulate::{mag3300_params, record_coil, rng, synthesize, CoilOptions, Thermal};
use fluxcal::{calibrate, CalibrateOptions, ModelSpec, Params, Samples, Structure};
use levenberg_marquardt::LevenbergMarquardt;
use nalgebra::DVector;

fn linear_sensor() -> Params {
    common::coil_linear_sensor()
}

/// A coil run of 8 directions × 13 magnitudes (5–65 µT) whose last fifth
/// is a thermal test at a fixed 5 µT field, the offsets drifting by up to
/// 30 µT over 30 K (exaggerated so that the algebraic quadric is indefinite,
/// as on the real AMR recording of issue 14).
fn drifting_run() -> (Vec<[f64; 3]>, Vec<f64>) {
    let options = CoilOptions {
        directions: 8,
        thermal: Some(Thermal {
            offset_tempco_nt_per_k: [1000.0, -750.0, 600.0],
            field_nt: Some(5_000.0),
            ..Thermal::default()
        }),
        ..CoilOptions::default()
    };
    let run = record_coil(&linear_sensor(), &options, 1).unwrap();
    assert_eq!(run.thermal_rows * 5, run.len());
    (run.m, run.f)
}

/// The scalar problem of one structure and orders, for the oracle: `x` holds
/// the scale coefficients (`k_in · 50 000ⁿ`; one common `k` for `offset`),
/// the angles in radians (`full` only) and the offsets in µT.
struct Oracle<'a> {
    m: &'a [[f64; 3]],
    f: &'a [f64],
    structure: Structure,
    order: usize,
    x: DVector<f64>,
}

impl Oracle<'_> {
    fn n_scale(&self) -> usize {
        match self.structure {
            Structure::Offset => 1,
            _ => 3 * (self.order + 1),
        }
    }

    fn params(&self, x: &DVector<f64>) -> Params {
        let o = self.order + 1;
        let ns = self.n_scale();
        let k = [0, 1, 2].map(|i| match self.structure {
            Structure::Offset => vec![x[0]],
            _ => (0..o)
                .map(|n| x[i * o + n] / 50_000f64.powi(n as i32))
                .collect(),
        });
        let (angles, e0) = if self.structure == Structure::Full {
            ([x[ns], x[ns + 1], x[ns + 2]].map(f64::to_degrees), ns + 3)
        } else {
            ([0.0; 3], ns)
        };
        Params {
            k,
            alpha_deg: angles[0],
            beta_deg: angles[1],
            gamma_deg: angles[2],
            offset: [0, 1, 2].map(|i| x[e0 + i] * 1e3),
        }
    }

    fn start(structure: Structure, order: usize, p: &Params) -> DVector<f64> {
        let mut v = Vec::new();
        match structure {
            Structure::Offset => v.push(p.k.iter().map(|k| k[0]).sum::<f64>() / 3.0),
            _ => {
                for k in &p.k {
                    for n in 0..=order {
                        v.push(k.get(n).copied().unwrap_or(0.0) * 50_000f64.powi(n as i32));
                    }
                }
            }
        }
        if structure == Structure::Full {
            v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg].map(f64::to_radians));
        }
        v.extend(p.offset.map(|e| e / 1e3));
        DVector::from_vec(v)
    }

    fn residuals_at(&self, x: &DVector<f64>) -> DVector<f64> {
        let p = self.params(x);
        let ap = p.applier();
        DVector::from_iterator(
            self.m.len(),
            self.m
                .iter()
                .zip(self.f)
                .map(|(m, f)| fluxcal::model::norm(ap.apply(*m)) - f),
        )
    }
}

least_squares_oracle!(Oracle<'_>, 1e-7);

/// The oracle's optimum of `structure` at orders `from..=order` from
/// `start`, each order from the previous one's optimum (the same
/// continuation as fluxcal's, so that both look in the same basin).
fn oracle_optimum(
    m: &[[f64; 3]],
    f: &[f64],
    structure: Structure,
    (from, order): (usize, usize),
    start: &Params,
) -> Params {
    let mut p = start.clone();
    for o in from..=order {
        let problem = Oracle {
            m,
            f,
            structure,
            order: o,
            x: Oracle::start(structure, o, &p),
        };
        let (problem, report) = LevenbergMarquardt::new()
            .with_tol(1e-14)
            .with_patience(400)
            .minimize(problem);
        assert!(
            report.termination.was_successful(),
            "{:?}",
            report.termination
        );
        p = problem.params(&problem.x);
    }
    p
}

fn name_of(kind: StartKind) -> String {
    format!("start:{}", kind.name())
}

#[test]
fn every_model_fits_a_drifting_coil_run_to_the_independent_optimum() {
    let (m, f) = drifting_run();
    let quadric = fluxcal::solve::quadric::fit_ellipsoid(&m, &f);
    assert!(
        matches!(quadric, Err(fluxcal::Error::NotEllipsoid(_))),
        "the test needs an indefinite quadric: {quadric:?}"
    );
    let rms_raw = fluxcal::model::metrics::rms_after(&Params::identity(), &m, &f);
    for name in ["offset", "diag", "linear", "poly1", "poly2", "poly3"] {
        let spec: ModelSpec = name.parse().unwrap();
        // The drifting segment makes a long curved valley: poly1 needs more
        // than the default 200 iterations to reach the optimum on it.
        let mut options = CalibrateOptions::new(name.parse().unwrap());
        options.lm.max_iterations = 5_000;
        let cal = calibrate(&Samples::new(m.clone(), f.clone()), &options)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let rep = &cal.report;
        let first = &rep.stages[0].model;
        let kind = StartKind::FALLBACKS
            .into_iter()
            .find(|k| &name_of(*k) == first)
            .unwrap_or_else(|| panic!("{name}: first stage {first}"));
        let start = kind.start(&m, &f).unwrap();
        let order = spec.orders.iter().copied().max().unwrap();
        let theirs = oracle_optimum(&m, &f, spec.structure, (0, order), &start);
        let rms_theirs = fluxcal::model::metrics::rms_after(&theirs, &m, &f);
        // The oracle from our optimum: it must not find anything lower
        // (ours is an optimum of the scalar problem), and from the winning
        // start it must not find anything lower either. The drifting
        // segment makes the problem multimodal, so the oracle's own path
        // from the start may stop in a worse local optimum (it does for
        // `linear`: 3581.49 against our 3567.00 nT).
        let polished = oracle_optimum(&m, &f, spec.structure, (order, order), &rep.params);
        let rms_polished = fluxcal::model::metrics::rms_after(&polished, &m, &f);
        println!(
            "{name}: start {first}, RMS {:.4} nT (oracle from the start {rms_theirs:.4}, from ours {rms_polished:.4}; raw {rms_raw:.1})",
            rep.rms_after
        );
        assert!(rep.termination.converged(), "{name}: {:?}", rep.stages);
        println!(
            "  {}",
            rep.stages
                .iter()
                .map(|s| format!("{} {:.4} ({} it)", s.model, s.rms, s.iterations))
                .collect::<Vec<_>>()
                .join(", ")
        );
        let rel = (rep.rms_after - rms_polished) / rms_polished;
        assert!(
            rel.abs() < 1e-6,
            "{name}: ours {} vs oracle from ours {rms_polished}",
            rep.rms_after
        );
        assert!(
            rep.rms_after <= rms_theirs * (1.0 + 1e-6),
            "{name}: ours {} vs oracle {rms_theirs}",
            rep.rms_after
        );
        assert!(rep.rms_after < rms_raw);
    }
    let auto = calibrate(
        &Samples::new(m.clone(), f.clone()),
        &CalibrateOptions::new("auto".parse().unwrap()),
    )
    .unwrap();
    assert!(auto.report.stages[0].model.starts_with("start:"));
}

/// The warm start (above 40 000 samples) and the folds of cross-validation
/// go through the same starts: a drifting run repeated to 45 760 rows fits.
#[test]
fn a_large_drifting_run_fits_through_the_warm_start() {
    let (m0, f0) = drifting_run();
    let reps = 45_000 / m0.len() + 1;
    // Each repeat shifted by a different sub-nT amount, so that no two rows
    // are the same.
    let m: Vec<[f64; 3]> = (0..reps)
        .flat_map(|j| m0.iter().map(move |v| v.map(|x| x + 0.01 * j as f64)))
        .collect();
    let f: Vec<f64> = (0..reps).flat_map(|_| f0.iter().copied()).collect();
    assert!(m.len() > fluxcal::internals::WARM_START_ABOVE);
    let cal = calibrate(
        &Samples::new(m.clone(), f.clone()),
        &CalibrateOptions::new("poly3".parse().unwrap()),
    )
    .unwrap();
    let rep = &cal.report;
    assert!(
        rep.stages[0].model.starts_with("start:"),
        "{:?}",
        rep.stages
    );
    assert!(
        rep.stages.iter().any(|s| s.samples < m.len()),
        "warm start used"
    );
    assert_eq!(rep.stages.last().unwrap().samples, m.len());
    assert!(cal.cv.is_some());
}

/// Recovery on a clean simulated coil run at 1 nT noise (scalar reference):
/// angles within 0.01°, offsets within 3 nT, scale within 2e-5.
#[test]
fn clean_coil_runs_recover_the_sensor() {
    for (truth, model) in [(linear_sensor(), "linear"), (mag3300_params(), "poly3")] {
        let run = record_coil(&truth, &CoilOptions::default(), 2).unwrap();
        let cal = calibrate(
            &run.samples(),
            &CalibrateOptions::new(model.parse().unwrap()),
        )
        .unwrap();
        let p = &cal.report.params;
        assert_eq!(cal.report.stages[0].model, "ellipsoid");
        for (a, b) in [
            (p.alpha_deg, truth.alpha_deg),
            (p.beta_deg, truth.beta_deg),
            (p.gamma_deg, truth.gamma_deg),
        ] {
            assert!((a - b).abs() < 0.01, "{model}: angle {a} vs {b}");
        }
        for i in 0..3 {
            assert!(
                (p.offset[i] - truth.offset[i]).abs() < 3.0,
                "{model}: offset {i} {} vs {}",
                p.offset[i],
                truth.offset[i]
            );
            assert!(
                (p.k[i][0] - truth.k[i][0]).abs() < 2e-5,
                "{model}: k{i}0 {} vs {}",
                p.k[i][0],
                truth.k[i][0]
            );
        }
        assert!(
            cal.report.rms_after < 1.2,
            "{model}: {}",
            cal.report.rms_after
        );
    }
}

/// Fields along the sensor axes `±x, ±y, ±z` at magnitudes `mags`.
fn axis_run(mags: &[f64]) -> (Vec<[f64; 3]>, Vec<f64>) {
    let mut b = Vec::new();
    for &f in mags {
        for i in 0..3 {
            for s in [-1.0, 1.0] {
                let mut v = [0.0; 3];
                v[i] = s * f;
                // Several readings per step, as a logger writes them.
                b.extend(std::iter::repeat_n(v, 4));
            }
        }
    }
    let mut r = rng(9);
    let d = synthesize(&linear_sensor(), &b, 1.0, &mut r);
    (d.m, d.f)
}

/// A run along three axes only cannot determine the angles, whatever the
/// magnitudes: `linear` is refused with that reason, `diag` is not.
#[test]
fn three_axes_cannot_determine_the_angles() {
    let mags: Vec<f64> = (1..=13).map(|j| 5_000.0 * j as f64).collect();
    let (m, f) = axis_run(&mags);
    let c = assess(&m, &f, ModelSpec::LINEAR);
    assert_eq!(c.level, Level::Poor, "{:?}", c.findings);
    let msg = c.refusal().unwrap().to_string();
    assert!(
        msg.contains("lie along only 3 lines") && msg.contains("angles α, β, γ are not determined"),
        "{msg}"
    );
    let d = assess(&m, &f, ModelSpec::DIAG);
    assert!(
        d.findings.iter().all(|x| !x.message.contains("lines")),
        "{:?}",
        d.findings
    );
    assert!(calibrate(
        &Samples::new(m.clone(), f.clone()),
        &CalibrateOptions::new("linear".parse().unwrap())
    )
    .is_err());
    let diag = calibrate(
        &Samples::new(m.clone(), f.clone()),
        &CalibrateOptions::new("diag".parse().unwrap()),
    )
    .unwrap();
    let truth = linear_sensor();
    for i in 0..3 {
        // The angles it cannot see are small: the diag fit is close.
        assert!((diag.report.params.k[i][0] - truth.k[i][0]).abs() < 1e-2);
    }
}

/// At one magnitude along the axes each axis reads three values: enough
/// for `poly1`, not for a cubic scale factor; thirteen magnitudes are.
#[test]
fn one_magnitude_cannot_determine_a_cubic_scale_factor() {
    let (m, f) = axis_run(&[50_000.0]);
    let spec: ModelSpec = "diag-poly3".parse().unwrap();
    let c = assess(&m, &f, spec);
    let msg = c.refusal().unwrap().to_string();
    assert!(
        msg.contains("the x readings take only 3 distinct values")
            && msg.contains("needs at least 5"),
        "{msg}"
    );
    let c1 = assess(&m, &f, "diag-poly1".parse().unwrap());
    assert!(
        c1.findings
            .iter()
            .all(|x| !x.message.contains("distinct values")),
        "{:?}",
        c1.findings
    );
    let mags: Vec<f64> = (1..=13).map(|j| 5_000.0 * j as f64).collect();
    let (m, f) = axis_run(&mags);
    let c = assess(&m, &f, spec);
    assert!(
        c.findings
            .iter()
            .all(|x| !x.message.contains("distinct values")),
        "{:?}",
        c.findings
    );
}
