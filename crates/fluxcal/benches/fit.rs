//! Fit cost against N (linear and poly3, whole `fluxcal::fit` from samples in
//! memory; poly3 also without the warm start), and the passes an LM
//! iteration is made of at 10^6 samples.

mod common;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use fluxcal::internals::{basis_from_start, Problem, ScalarProblem};
use fluxcal::model::metrics;
use fluxcal::model::BasisModel;
use fluxcal::solve::quadric;
use fluxcal::{fit, FitOptions, ModelSpec};
use std::hint::black_box;
use std::time::Duration;

fn fit_vs_n(c: &mut Criterion) {
    let mut group = c.benchmark_group("fit");
    for &n in &[36usize, 500, 10_000, 100_000, 1_000_000, 10_000_000] {
        let s = common::samples(n, 7);
        group.throughput(Throughput::Elements(n as u64));
        if n >= 10_000_000 {
            group.sample_size(10);
            group.measurement_time(Duration::from_secs(60));
        } else if n >= 1_000_000 {
            group.sample_size(10);
            group.measurement_time(Duration::from_secs(20));
        } else {
            group.sample_size(20);
            group.measurement_time(Duration::from_secs(5));
        }
        for model in ["linear", "poly3"] {
            let options = FitOptions::new(model.parse().unwrap());
            group.bench_with_input(BenchmarkId::new(model, n), &s, |b, s| {
                b.iter(|| fit(black_box(&s), &options).unwrap())
            });
        }
        // The continuation on all samples, as before the warm start (the
        // same below WARM_START_ABOVE samples).
        if n > fluxcal::internals::WARM_START_ABOVE && n <= 1_000_000 {
            let options = FitOptions {
                warm_start: false,
                ..FitOptions::new(ModelSpec::poly(3).unwrap())
            };
            group.bench_with_input(BenchmarkId::new("poly3_no_warm_start", n), &s, |b, s| {
                b.iter(|| fit(black_box(&s), &options).unwrap())
            });
        }
    }
    group.finish();
}

fn passes(c: &mut Criterion) {
    let n = 1_000_000;
    let s = common::samples(n, 7);
    let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
    let basis = basis_from_start(&s.m, &s.f, &start);
    let spec = ModelSpec::poly(3).unwrap();
    let model = BasisModel { spec, basis };
    let p = model.from_params(&common::sensor());
    let problem = ScalarProblem {
        model,
        m: &s.m,
        f: &s.f,
        weights: None,
    };
    let mut group = c.benchmark_group("pass_poly3");
    group.throughput(Throughput::Elements(n as u64));
    group.sample_size(20);
    group.bench_function("normal_equations", |b| {
        b.iter(|| problem.normal_equations(black_box(&p)))
    });
    group.bench_function("cost", |b| b.iter(|| problem.cost(black_box(&p))));
    group.bench_function("rms_after", |b| {
        b.iter(|| metrics::rms_after(black_box(&start), &s.m, &s.f))
    });
    group.bench_function("ellipsoid_start", |b| {
        b.iter(|| quadric::fit_ellipsoid(black_box(&s.m), &s.f).unwrap())
    });
    group.finish();
}

/// A poly3 fit with linear temperature drifts of offsets and scale
/// factors (`fit_covariates`: the static model and the drift stage) beside
/// the static poly3 fit, at 10^6 and 10^7 samples with a temperature ramp
/// of 40 K.
fn fit_temperature(c: &mut Criterion) {
    use fluxcal::calibrate::fit::CovariateInput;
    use fluxcal::internals::fit_covariates;
    use fluxcal::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
    let options = FitOptions::new(ModelSpec::poly(3).unwrap());
    let mut group = c.benchmark_group("fit_temperature");
    for &n in &[1_000_000usize, 10_000_000] {
        let s = common::samples(n, 7);
        let temp: Vec<f64> = (0..n).map(|k| 40.0 * k as f64 / (n - 1) as f64).collect();
        let input = [CovariateInput {
            spec: CovariateSpec {
                kind: CovariateKind::Temperature,
                order: 1,
                terms: DriftTerms::default(),
            },
            column: "temperature",
            unit: "K",
            values: &temp,
        }];
        group.throughput(Throughput::Elements(n as u64));
        group.sample_size(10);
        group.measurement_time(Duration::from_secs(if n > 1_000_000 { 60 } else { 20 }));
        group.bench_with_input(BenchmarkId::new("poly3_static", n), &s, |b, s| {
            b.iter(|| fit(black_box(&s), &options).unwrap())
        });
        group.bench_with_input(BenchmarkId::new("poly3_temp1", n), &s, |b, s| {
            b.iter(|| fit_covariates((&s.m, &s.f, None), &input, &options, true).unwrap())
        });
    }
    group.finish();
}

/// The cost of the dependent-residual standard errors beside the plain fit
/// they follow: the whole fit, then the fit with the HAC sandwich, with
/// the one-step block jackknife (one call, `FitOptions::se`: the HAC sums
/// formed in the fit's last passes); at 10^6 also the HAC sandwich and the
/// jackknife alone on a fitted report (`*_only`). Then the same through
/// [`fluxcal::calibrate`] (no CV) for a poly3 fit with a linear
/// temperature drift (`drift_*`, a 40 K ramp) and for a vector-reference
/// fit (`vector_*`, a coil run of 1000 directions × 1000 magnitudes),
/// `--se iid` against `--se hac` and `--se jackknife`.
fn standard_errors(c: &mut Criterion) {
    use fluxcal::calibrate::uncertainty::{attach_static, SeMethod};
    use fluxcal::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
    use fluxcal::sim::simulate::{mag3300_params, record_coil, CoilOptions};
    use fluxcal::{calibrate, CalibrateOptions, Column, CvPolicy, ModelChoice};
    let mut group = c.benchmark_group("standard_errors");
    for &n in &[100_000usize, 1_000_000] {
        let s = common::samples(n, 7);
        group.throughput(Throughput::Elements(n as u64));
        group.sample_size(10);
        for model in ["linear", "poly3"] {
            let options = FitOptions::new(model.parse().unwrap());
            group.bench_with_input(BenchmarkId::new(format!("{model}_fit"), n), &s, |b, s| {
                b.iter(|| fit(black_box(&s), &options).unwrap())
            });
            for method in [SeMethod::Hac, SeMethod::Jackknife] {
                let id = BenchmarkId::new(format!("{model}_fit_{method}"), n);
                let with = FitOptions {
                    se: Some(method),
                    ..options.clone()
                };
                group
                    .bench_with_input(id, &s, |b, s| b.iter(|| fit(black_box(&s), &with).unwrap()));
            }
            if n == 1_000_000 {
                let fitted = fit(&s, &options).unwrap();
                for method in [SeMethod::Hac, SeMethod::Jackknife] {
                    let id = BenchmarkId::new(format!("{model}_{method}_only"), n);
                    group.bench_with_input(id, &s, |b, s| {
                        b.iter(|| {
                            let mut r = fitted.clone();
                            attach_static(&mut r, (black_box(&s.m), &s.f, None), method, true);
                            r
                        })
                    });
                }
            }
        }
    }
    let n = 1_000_000;
    let temperature: Vec<f64> = (0..n).map(|k| 40.0 * k as f64 / (n - 1) as f64).collect();
    let drift = fluxcal::Samples {
        temperature: Some(Column {
            name: "temperature".into(),
            unit: "K".into(),
            values: temperature,
        }),
        ..common::samples(n, 7)
    };
    let run = record_coil(
        &mag3300_params(),
        &CoilOptions {
            directions: 1000,
            magnitudes: 1000,
            ..CoilOptions::default()
        },
        7,
    )
    .unwrap();
    let vector = fluxcal::Samples {
        reference: Some(fluxcal::samples::VectorReference {
            values: run.b_ref.clone(),
            columns: ["bx", "by", "bz"].map(String::from),
        }),
        ..run.samples()
    };
    let covariates = vec![CovariateSpec {
        kind: CovariateKind::Temperature,
        order: 1,
        terms: DriftTerms::default(),
    }];
    let cases = [
        ("drift_poly3", &drift, covariates),
        ("vector_linear", &vector, Vec::new()),
    ];
    for (name, samples, covariates) in cases {
        let model = if name.ends_with("poly3") {
            "poly3"
        } else {
            "linear"
        };
        for se in [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife] {
            let options = CalibrateOptions {
                cv: CvPolicy::Off,
                covariates: covariates.clone(),
                se,
                ..CalibrateOptions::new(ModelChoice::Fixed(model.parse().unwrap()))
            };
            let id = BenchmarkId::new(format!("{name}_{se}"), samples.len());
            group.bench_with_input(id, samples, |b, s| {
                b.iter(|| calibrate(black_box(s), &options).unwrap())
            });
        }
    }
    group.finish();
}

/// The vector-reference fit (`fit_vector`: calibration and alignment to
/// `B_ref`) beside the static scalar fit of the same order, on a coil run
/// of 10^6 rows (1000 directions × 1000 magnitudes, 5–65 µT); and the
/// vector fit through `calibrate` (no cross-validation) with each method
/// of standard errors (`vector_iid`, `vector_hac`, `vector_jackknife`).
fn fit_vector(c: &mut Criterion) {
    use fluxcal::calibrate::vector::fit_vector;
    use fluxcal::sim::simulate::{mag3300_params, record_coil, CoilOptions};
    use fluxcal::{calibrate, CalibrateOptions, CvPolicy, ModelChoice, SeMethod};
    let options = CoilOptions {
        directions: 1000,
        magnitudes: 1000,
        ..CoilOptions::default()
    };
    let run = record_coil(&mag3300_params(), &options, 7).unwrap();
    let frame = ["bx", "by", "bz"].map(String::from);
    let samples = run.samples();
    let vector = fluxcal::Samples {
        reference: Some(fluxcal::samples::VectorReference {
            values: run.b_ref.clone(),
            columns: frame.clone(),
        }),
        ..run.samples()
    };
    let mut group = c.benchmark_group("fit_vector");
    group.throughput(Throughput::Elements(run.len() as u64));
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    for model in ["linear", "poly3"] {
        let options = FitOptions::new(model.parse().unwrap());
        group.bench_function(format!("{model}_scalar"), |b| {
            b.iter(|| fit(black_box(&samples), &options).unwrap())
        });
        group.bench_function(format!("{model}_vector"), |b| {
            b.iter(|| fit_vector(black_box((&vector).into()), &[], &options).unwrap())
        });
        for se in [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife] {
            let options = CalibrateOptions {
                cv: CvPolicy::Off,
                se,
                ..CalibrateOptions::new(ModelChoice::Fixed(model.parse().unwrap()))
            };
            group.bench_function(format!("{model}_vector_{se}"), |b| {
                b.iter(|| calibrate(black_box(&vector), &options).unwrap())
            });
        }
    }
    group.finish();
}

criterion_group!(
    benches,
    fit_vs_n,
    passes,
    fit_temperature,
    standard_errors,
    fit_vector
);
criterion_main!(benches);
