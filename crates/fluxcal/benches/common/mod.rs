//! Data shared by the benchmarks: a simulated poly3 sensor
//! (`simulate::benchmark_sensor`: paper Table I with the angles in degrees
//! and kz1 = 1.5e-8, docs/architecture.md §5) in random orientations, constant
//! 49,000 nT reference, 1 nT noise.

#![allow(dead_code)]

use fluxcal::sim::simulate;
use fluxcal::Params;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The simulated sensor.
pub fn sensor() -> Params {
    simulate::benchmark_sensor()
}

/// `n` samples of the sensor, seeded.
pub fn samples(n: usize, seed: u64) -> simulate::Samples {
    simulate::synthesize_random(&sensor(), n, 49_000.0, 1.0, &mut simulate::rng(seed))
}

/// A folder for the benchmarks' files.
pub fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("fluxcal-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Writes samples as the CSV `fluxcal fit` reads (readings to 0.001 nT,
/// reference to 0.01 nT, as a logger writes) and returns its size in bytes.
pub fn write_csv(path: &Path, s: &simulate::Samples) -> u64 {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).expect("create csv"));
    writeln!(w, "x,y,z,f").unwrap();
    for (m, f) in s.m.iter().zip(&s.f) {
        writeln!(w, "{:.3},{:.3},{:.3},{:.2}", m[0], m[1], m[2], f).unwrap();
    }
    w.flush().unwrap();
    std::fs::metadata(path).unwrap().len()
}
