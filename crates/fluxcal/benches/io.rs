//! CSV parse (`csv::read_samples`) and streaming apply (`csv::apply`) at
//! 10^6 rows, in bytes per second of input: the block-parallel fast path
//! (what `fluxcal fit` and `fluxcal apply` use) beside the csv-crate path
//! it falls back to (`*_exact`, the code of the previous release), and the
//! fast path on a file with a quoted field in its first data row (so all of
//! it goes through the fallback: the cost of a file the fast path refuses).

mod common;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fluxcal::csv::{self, ReadOptions};
use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

fn open(path: &Path) -> Box<dyn std::io::Read> {
    Box::new(std::io::BufReader::with_capacity(
        1 << 16,
        std::fs::File::open(path).expect("open bench csv"),
    ))
}

fn csv(c: &mut Criterion) {
    let n = 1_000_000;
    let dir = common::dir();
    let input = dir.join("samples.csv");
    let bytes = common::write_csv(&input, &common::samples(n, 11));
    // The same rows with the first reading quoted: refused by the fast path.
    let quoted = dir.join("quoted.csv");
    let text = std::fs::read(&input).unwrap();
    let header_end = text.iter().position(|&c| c == b'\n').unwrap() + 1;
    let comma = header_end + text[header_end..].iter().position(|&c| c == b',').unwrap();
    let mut q = text[..header_end].to_vec();
    q.push(b'"');
    q.extend_from_slice(&text[header_end..comma]);
    q.push(b'"');
    q.extend_from_slice(&text[comma..]);
    std::fs::write(&quoted, &q).unwrap();
    drop((text, q));
    let output = dir.join("calibrated.csv");
    let params = common::sensor();
    let apply = csv::ApplyOptions::default();
    let options = ReadOptions::default();
    let exact = ReadOptions {
        exact: true,
        ..ReadOptions::default()
    };
    let apply_exact = csv::ApplyOptions {
        exact: true,
        ..csv::ApplyOptions::default()
    };

    let mut group = c.benchmark_group("csv_1e6");
    group.throughput(Throughput::Bytes(bytes));
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(8));
    group.bench_function("read_samples", |b| {
        b.iter(|| csv::read_samples(black_box(&input), &options).unwrap())
    });
    group.bench_function("read_samples_exact", |b| {
        b.iter(|| csv::read_samples(csv::Source::reader(open(&input), &input), &exact).unwrap())
    });
    group.bench_function("read_samples_quoted_fallback", |b| {
        b.iter(|| csv::read_samples(black_box(&quoted), &options).unwrap())
    });
    group.bench_function("apply_csv", |b| {
        b.iter(|| csv::apply(&params, black_box(&input), &output, &apply).unwrap())
    });
    group.bench_function("apply_csv_exact", |b| {
        b.iter(|| csv::apply(&params, black_box(&input), &output, &apply_exact).unwrap())
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, csv);
criterion_main!(benches);
