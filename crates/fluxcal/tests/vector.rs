//! Vector reference (issue 14 item 2, docs/architecture.md §6): on simulated coil runs
//! (`record_coil`) the fit of `Σ|R B(m_k) - B_ref,k|²` recovers the sensor
//! and the reference's misalignment, reaches the optimum of an independent
//! solver (the `levenberg-marquardt` crate) from the same start, and with a
//! thermal segment fits the offsets' temperature drift.

use crate::common;

use fluxcal::calibrate::select::CvPolicy;
use fluxcal::calibrate::vector::vector_start;
use fluxcal::model::alignment::rotation;
use fluxcal::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
use fluxcal::samples::Column;
use fluxcal::sim::simulate::{mag3300_params, record_coil, CoilOptions, CoilRecording, Thermal};
use fluxcal::VectorReference;
use fluxcal::{calibrate, CalibrateOptions, Calibration, ModelChoice, ModelSpec, Params, Samples};
use levenberg_marquardt::LevenbergMarquardt;
use nalgebra::DVector;

fn linear_sensor() -> Params {
    common::coil_linear_sensor()
}

fn frame() -> [String; 3] {
    ["bx", "by", "bz"].map(String::from)
}

/// 200 directions × 13 magnitudes (5–65 µT), 1 nT sensor noise, 0.1 nT
/// reference noise, the default misalignment of a few hundredths of a
/// degree (and `thermal` when given).
fn run(sensor: &Params, thermal: Option<Thermal>, seed: u64) -> CoilRecording {
    let options = CoilOptions {
        directions: 200,
        thermal,
        ..CoilOptions::default()
    };
    record_coil(sensor, &options, seed).unwrap()
}

/// The run's samples with its vector reference (columns `bx, by, bz`) and,
/// when `temperature`, its temperature column `T` in degC.
fn samples(run: &CoilRecording, temperature: bool) -> Samples {
    Samples {
        reference: Some(VectorReference {
            values: run.b_ref.clone(),
            columns: frame(),
        }),
        temperature: temperature.then(|| Column {
            name: "T".into(),
            unit: "degC".into(),
            values: run.temperature.clone(),
        }),
        ..run.samples()
    }
}

fn fit(run: &CoilRecording, model: &str, covariates: Vec<CovariateSpec>) -> Calibration {
    let options = CalibrateOptions {
        cv: CvPolicy::Off,
        covariates,
        ..CalibrateOptions::new(ModelChoice::Fixed(model.parse().unwrap()))
    };
    calibrate(&samples(run, !options.covariates.is_empty()), &options)
        .unwrap_or_else(|e| panic!("{model}: {e}"))
}

/// Largest relative difference of two scale-factor polynomials over the
/// coil's ±65 µT range.
fn scale_error(a: &[f64], b: &[f64]) -> f64 {
    let horner = |c: &[f64], x: f64| c.iter().rev().fold(0.0, |acc, &ci| acc * x + ci);
    (-65..=65)
        .map(|j| {
            let x = j as f64 * 1000.0;
            ((horner(a, x) - horner(b, x)) / horner(b, x)).abs()
        })
        .fold(0.0, f64::max)
}

/// The angle (degrees) of the rotation `Raᵀ Rb`.
fn rotation_angle_deg(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> f64 {
    let trace: f64 = (0..3)
        .map(|i| (0..3).map(|k| a[k][i] * b[k][i]).sum::<f64>())
        .sum();
    ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Checks the recovery of `truth` and of the run's misalignment:
/// angles and alignment within 0.01°, offsets within 3 nT, scale factors
/// within 2e-5 over the range (the figures at 1 nT noise).
fn assert_recovers(cal: &Calibration, truth: &Params, run: &CoilRecording, what: &str) {
    let p = &cal.report.params;
    for (name, got, want) in [
        ("alpha", p.alpha_deg, truth.alpha_deg),
        ("beta", p.beta_deg, truth.beta_deg),
        ("gamma", p.gamma_deg, truth.gamma_deg),
    ] {
        assert!((got - want).abs() < 0.01, "{what}: {name} {got} vs {want}");
    }
    for i in 0..3 {
        assert!(
            (p.offset[i] - truth.offset[i]).abs() < 3.0,
            "{what}: offset {i}: {} vs {}",
            p.offset[i],
            truth.offset[i]
        );
        let e = scale_error(&p.k[i], &truth.k[i]);
        assert!(e < 2e-5, "{what}: scale {i} off by {e:e}: {:?}", p.k[i]);
    }
    let v = cal.vector.as_ref().expect("a vector fit");
    let angle = rotation_angle_deg(&v.alignment.matrix(), &run.alignment);
    assert!(angle < 0.01, "{what}: alignment off by {angle}°");
    let se = v.alignment.std_errors_deg.expect("standard errors");
    assert!(se.iter().all(|s| *s > 0.0 && *s < 0.01), "{what}: {se:?}");
    // The vector residual is the noise: 1 nT per sensor axis (√3 in all)
    // plus 0.1 nT of the reference.
    assert!(
        (1.5..1.9).contains(&v.rms.rms_vector_after),
        "{what}: {:?}",
        v.rms
    );
    assert!(v.rms.rms_vector_before > 100.0 * v.rms.rms_vector_after);
    assert!(v
        .rms
        .rms_components_after
        .iter()
        .all(|c| (0.8..1.15).contains(c)));
}

#[test]
fn vector_fit_recovers_a_linear_sensor_and_the_alignment() {
    let truth = linear_sensor();
    let run = run(&truth, None, 11);
    let cal = fit(&run, "linear", Vec::new());
    assert_recovers(&cal, &truth, &run, "linear");
    // The scalar RMS after is that of the same parameters on |B| - F.
    let scalar = fluxcal::model::metrics::rms_after(&cal.report.params, &run.m, &run.f);
    assert!((scalar - cal.report.rms_after).abs() < 1e-9 * scalar);
}

#[test]
fn vector_fit_recovers_the_paper_cubic_sensor_and_the_alignment() {
    let truth = mag3300_params();
    let run = run(&truth, None, 12);
    let cal = fit(&run, "poly3", Vec::new());
    assert_recovers(&cal, &truth, &run, "poly3");
    // The stages are nested: the vector RMS never rises with the order.
    let rms: Vec<f64> = cal.report.stages.iter().map(|s| s.rms).collect();
    assert!(
        rms.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-12)),
        "{rms:?}"
    );
}

#[test]
fn every_structure_fits_a_vector_reference() {
    let truth = Params {
        alpha_deg: 0.0,
        beta_deg: 0.0,
        gamma_deg: 0.0,
        ..linear_sensor()
    };
    let run = run(&truth, None, 13);
    for model in ["offset", "diag", "linear", "poly1", "poly2"] {
        let cal = fit(&run, model, Vec::new());
        let v = cal.vector.unwrap();
        let angle = rotation_angle_deg(&v.alignment.matrix(), &run.alignment);
        // `offset` has one common scale for three different ones: the
        // misfit is large, but the rotation still comes out.
        let (rms_limit, angle_limit) = if model == "offset" {
            (2e3, 0.05)
        } else {
            (1.9, 0.01)
        };
        assert!(v.rms.rms_vector_after < rms_limit, "{model}: {:?}", v.rms);
        assert!(angle < angle_limit, "{model}: {angle}");
    }
}

/// The vector problem for the oracle: `x` holds the scale coefficients
/// (`k_in · 50 000ⁿ`), the angles alpha, beta, gamma in radians, the
/// offsets in µT and roll, pitch, yaw in radians; residuals `R B - B_ref`
/// in nT, three per sample.
struct Oracle<'a> {
    m: &'a [[f64; 3]],
    b: &'a [[f64; 3]],
    order: usize,
    x: DVector<f64>,
}

impl Oracle<'_> {
    fn params(&self, x: &DVector<f64>) -> (Params, [f64; 3]) {
        let o = self.order + 1;
        let ns = 3 * o;
        let k = [0, 1, 2].map(|i| {
            (0..o)
                .map(|n| x[i * o + n] / 50_000f64.powi(n as i32))
                .collect()
        });
        let p = Params {
            k,
            alpha_deg: x[ns].to_degrees(),
            beta_deg: x[ns + 1].to_degrees(),
            gamma_deg: x[ns + 2].to_degrees(),
            offset: [0, 1, 2].map(|i| x[ns + 3 + i] * 1e3),
        };
        (p, [x[ns + 6], x[ns + 7], x[ns + 8]])
    }

    fn start(order: usize, p: &Params, angles: [f64; 3]) -> DVector<f64> {
        let mut v = Vec::new();
        for k in &p.k {
            for n in 0..=order {
                v.push(k.get(n).copied().unwrap_or(0.0) * 50_000f64.powi(n as i32));
            }
        }
        v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg].map(f64::to_radians));
        v.extend(p.offset.map(|e| e / 1e3));
        v.extend(angles);
        DVector::from_vec(v)
    }

    fn residuals_at(&self, x: &DVector<f64>) -> DVector<f64> {
        let (p, th) = self.params(x);
        let ap = p.applier().rotated(Some(rotation(th)));
        DVector::from_iterator(
            3 * self.m.len(),
            self.m.iter().zip(self.b).flat_map(|(m, b)| {
                let c = ap.apply(*m);
                [c[0] - b[0], c[1] - b[1], c[2] - b[2]]
            }),
        )
    }
}

least_squares_oracle!(Oracle<'_>, 1e-7);

/// From fluxcal's own start (the affine fit and its nearest rotation), the
/// oracle's continuation linear → poly1 → poly2 → poly3 reaches the vector
/// RMS fluxcal reports to 1e-9 (relative).
#[test]
fn vector_optimum_equals_the_independent_solver_from_the_same_start() {
    let truth = mag3300_params();
    let options = CoilOptions {
        directions: 60,
        ..CoilOptions::default()
    };
    let run = record_coil(&truth, &options, 21).unwrap();
    for (model, order) in [("linear", 0), ("poly3", 3)] {
        let cal = fit(&run, model, Vec::new());
        let ours = cal.vector.unwrap().rms.rms_vector_after;
        let (mut p, mut th) = vector_start(&run.m, &run.b_ref, ModelSpec::LINEAR).unwrap();
        for o in 0..=order {
            let problem = Oracle {
                m: &run.m,
                b: &run.b_ref,
                order: o,
                x: Oracle::start(o, &p, th),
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
            (p, th) = problem.params(&problem.x);
        }
        let r = Oracle {
            m: &run.m,
            b: &run.b_ref,
            order,
            x: Oracle::start(order, &p, th),
        }
        .residuals_at(&Oracle::start(order, &p, th));
        let oracle = (r.norm_squared() / (run.len() - 1) as f64).sqrt();
        let rel = (ours - oracle).abs() / oracle;
        assert!(
            rel < 1e-9,
            "{model}: fluxcal {ours} vs oracle {oracle} ({rel:e})"
        );
    }
}

/// A coil run with a thermal segment (the sensor warms by 30 K and its
/// offsets drift by 40, -30, 25 nT/K): without temperature terms the vector
/// residual holds the drift; with offset terms linear in T it is the noise
/// again, and the fitted drifts are the simulated ones. (A linear sensor:
/// the simulator adds the drift to the reading, so with the paper's
/// strongly nonlinear sensor the scale polynomials see the drifted reading
/// and the model of the drift is only approximate, to about 5 nT.)
#[test]
fn vector_fit_with_a_thermal_segment_fits_the_offset_drift() {
    let truth = linear_sensor();
    let run = run(&truth, Some(Thermal::default()), 14);
    let stat = fit(&run, "poly3", Vec::new());
    let temperature = CovariateSpec {
        kind: CovariateKind::Temperature,
        order: 1,
        terms: "offset".parse::<DriftTerms>().unwrap(),
    };
    let drift = fit(&run, "poly3", vec![temperature]);
    let (vs, vd) = (stat.vector.unwrap(), drift.vector.unwrap());
    assert!(vs.rms.rms_vector_after > 20.0, "{:?}", vs.rms);
    assert!(vd.rms.rms_vector_after < 1.9, "{:?}", vd.rms);
    let d = drift.report.drift.as_ref().unwrap();
    let slope = d.covariates[0].coefficients.offset.as_ref().unwrap();
    for (i, want) in [40.0, -30.0, 25.0].iter().enumerate() {
        assert!(
            (slope[i][0] - want).abs() < 0.5,
            "dEr{}/dT {}",
            i + 1,
            slope[i][0]
        );
    }
    let angle = rotation_angle_deg(&vd.alignment.matrix(), &run.alignment);
    assert!(angle < 0.01, "{angle}");
    // The offsets at the reference temperature (the median, 20 °C: the grid
    // rows) are the sensor's.
    for i in 0..3 {
        assert!((drift.report.params.offset[i] - truth.offset[i]).abs() < 3.0);
    }
    // In the stages: the static fit, then the drift stage below it.
    let last = drift.report.stages.last().unwrap();
    assert_eq!(last.model, "vector:poly3+T1");
    assert!(last.rms < vs.rms.rms_vector_after);
}

/// Applying the fitted file's calibration and rotation maps the readings
/// onto the reference vectors (to the noise), and a scalar fit's figures
/// carry no vector fields.
#[test]
fn aligned_calibration_maps_readings_to_the_reference() {
    let truth = linear_sensor();
    let run = run(&truth, None, 15);
    let cal = fit(&run, "linear", Vec::new());
    let file = fluxcal::CalibrationFile::from_calibration(&cal, "nT", None);
    let text = file.to_json();
    assert!(text.contains("\"alignment\""));
    assert!(text.contains("\"rms_vector_after\""));
    let back = fluxcal::CalibrationFile::from_json(&text, std::path::Path::new("x.json")).unwrap();
    assert_eq!(back, file);
    let r = back.alignment.as_ref().unwrap().matrix();
    let ap = back.params.applier().rotated(Some(r));
    let ss: f64 = run
        .m
        .iter()
        .zip(&run.b_ref)
        .map(|(m, b)| {
            let c = ap.apply(*m);
            (0..3).map(|a| (c[a] - b[a]).powi(2)).sum::<f64>()
        })
        .sum();
    let rms = (ss / (run.len() - 1) as f64).sqrt();
    let reported = cal.vector.unwrap().rms.rms_vector_after;
    assert!(
        (rms - reported).abs() < 1e-9 * reported,
        "{rms} vs {reported}"
    );
    let unrotated =
        fluxcal::model::metrics::vector_rms(&run.m, &run.b_ref, |_, m| back.params.apply(m));
    assert!(
        unrotated.0 > rms,
        "the rotation matters: {unrotated:?} vs {rms}"
    );

    let scalar = calibrate(
        &run.samples(),
        &CalibrateOptions {
            cv: CvPolicy::Off,
            ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR))
        },
    )
    .unwrap();
    let text = fluxcal::CalibrationFile::from_calibration(&scalar, "nT", None).to_json();
    assert!(!text.contains("alignment") && !text.contains("rms_vector"));
}

#[test]
fn vector_fit_refuses_what_it_cannot_do() {
    let run = run(&linear_sensor(), None, 16);
    let mut options = CalibrateOptions {
        cv: CvPolicy::Off,
        ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR))
    };
    let mut data = samples(&run, false);
    data.reference.as_mut().unwrap().values = run.b_ref[..10].to_vec();
    let e = calibrate(&data, &options).unwrap_err();
    assert!(
        matches!(&e, fluxcal::Error::InvalidOption { field, .. } if field == "reference"),
        "{e}"
    );
    data.reference.as_mut().unwrap().values = run.b_ref.clone();
    options.model = ModelChoice::Auto;
    let e = calibrate(&data, &options).unwrap_err();
    assert!(
        matches!(&e, fluxcal::Error::InvalidOption { field, .. } if field == "model"),
        "{e}"
    );
    // A flipped reference axis: opposite handedness.
    options.model = ModelChoice::Fixed(ModelSpec::LINEAR);
    let flipped: Vec<[f64; 3]> = run.b_ref.iter().map(|b| [b[0], b[1], -b[2]]).collect();
    data.reference.as_mut().unwrap().values = flipped;
    let e = calibrate(&data, &options).unwrap_err();
    assert!(e.to_string().contains("handedness"), "{e}");
}
