//! Data shared by the benchmarks: a simulated poly3 sensor (paper Table I
//! with the angles in degrees and kz1 = 1.5e-8, DESIGN.md §5) in random
//! orientations, constant 49,000 nT reference, 1 nT noise.

#![allow(dead_code)]

use fluxcal::{simulate, Params};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The simulated sensor.
pub fn sensor() -> Params {
    Params {
        k: [
            vec![0.9668, -4.9e-9, -9.8e-14, 4.1e-23],
            vec![0.9813, 6.9e-9, 4.1e-14, -1.1e-23],
            vec![1.0036, 1.5e-8, 4.5e-14, 2.5e-22],
        ],
        alpha_deg: -0.06628,
        beta_deg: -0.01718,
        gamma_deg: -0.25009,
        offset: [-1009.3, -799.2, -829.7],
    }
}

/// `n` samples of the sensor, seeded.
pub fn samples(n: usize, seed: u64) -> simulate::Samples {
    let mut rng = simulate::rng(seed);
    let fields = simulate::random_fields(n, 49_000.0, &mut rng);
    simulate::synthesize(&sensor(), &fields, 1.0, &mut rng)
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
