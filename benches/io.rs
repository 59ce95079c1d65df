//! CSV parse (`io::read_samples`) and streaming apply (`io::apply_csv`) at
//! 10^6 rows, in bytes per second of input.

mod common;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fluxcal::io::{self, ReadOptions};
use std::hint::black_box;
use std::time::Duration;

fn csv(c: &mut Criterion) {
    let n = 1_000_000;
    let dir = common::dir();
    let input = dir.join("samples.csv");
    let bytes = common::write_csv(&input, &common::samples(n, 11));
    let output = dir.join("calibrated.csv");
    let params = common::sensor();
    let vector = ["x", "y", "z"].map(String::from);

    let mut group = c.benchmark_group("csv_1e6");
    group.throughput(Throughput::Bytes(bytes));
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(15));
    group.bench_function("read_samples", |b| {
        b.iter(|| io::read_samples(black_box(&input), &ReadOptions::default()).unwrap())
    });
    group.bench_function("apply_csv", |b| {
        b.iter(|| io::apply_csv(&params, black_box(&input), &output, &vector, "b", false).unwrap())
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, csv);
criterion_main!(benches);
