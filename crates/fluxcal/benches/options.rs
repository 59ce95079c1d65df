//! The options a careful user adds, beside the plain fit they extend
//! (issue 17): `calibrate` of poly3 on samples in memory with Huber
//! weights, with rejection at 4 σ, with both, with 5-fold cross-validation,
//! with model choice (`auto`), and the report of a plain calibration, at
//! 10^6 and 10^7 samples. Each group starts with the plain fit
//! (`calibrate`, no cross-validation), so the ratios are measured in one
//! run. `fit_temperature` and `fit_vector` (in `benches/fit.rs`) do the
//! same for the drift and vector-reference fits.

mod common;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use fluxcal::calibrate::crossval::CvOptions;
use fluxcal::calibrate::robust::RobustOptions;
use fluxcal::calibrate::select::CvPolicy;
use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
use std::hint::black_box;
use std::time::Duration;

/// The options of each row: name and `CalibrateOptions`.
fn rows() -> Vec<(&'static str, CalibrateOptions)> {
    let poly3 = ModelChoice::Fixed(ModelSpec::poly(3).unwrap());
    let plain = CalibrateOptions {
        cv: CvPolicy::Off,
        ..CalibrateOptions::new(poly3)
    };
    let huber = RobustOptions::default();
    let reject = RobustOptions {
        huber: false,
        reject_sigma: Some(4.0),
        ..RobustOptions::default()
    };
    let both = RobustOptions {
        reject_sigma: Some(4.0),
        ..RobustOptions::default()
    };
    let with = |r: RobustOptions| CalibrateOptions {
        robust: Some(r),
        ..plain.clone()
    };
    vec![
        ("plain", plain.clone()),
        ("huber", with(huber)),
        ("reject4", with(reject)),
        ("huber_reject4", with(both)),
        (
            "folds5",
            CalibrateOptions {
                cv: CvPolicy::Folds(CvOptions {
                    folds: 5,
                    ..CvOptions::default()
                }),
                ..plain.clone()
            },
        ),
        (
            "auto",
            CalibrateOptions {
                cv: CvPolicy::default(),
                ..CalibrateOptions::new(ModelChoice::Auto)
            },
        ),
    ]
}

fn options(c: &mut Criterion) {
    let mut group = c.benchmark_group("options");
    for &n in &[1_000_000usize, 10_000_000] {
        let s = common::samples(n, 7);
        group.throughput(Throughput::Elements(n as u64));
        group.sample_size(10);
        group.measurement_time(Duration::from_secs(if n > 1_000_000 { 60 } else { 20 }));
        for (name, opts) in rows() {
            group.bench_with_input(BenchmarkId::new(name, n), &s, |b, s| {
                b.iter(|| calibrate(black_box(s), &opts).unwrap())
            });
        }
        let plain = &rows()[0].1;
        let cal = calibrate(&s, plain).unwrap();
        let file = CalibrationFile::from_calibration(&cal, "nT", None);
        group.bench_with_input(BenchmarkId::new("report", n), &s, |b, s| {
            b.iter(|| {
                let input = fluxcal::report::ReportInput::new(black_box(s), "bench");
                fluxcal::report::build(&file, &input).unwrap()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, options);
criterion_main!(benches);
