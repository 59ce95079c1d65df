//! Writes a CSV of samples from the benchmarks' simulated poly3 sensor
//! (`simulate::benchmark_sensor`: paper Table I with kz1 = 1.5e-8, random
//! orientations, constant 49,000 nT reference, 1 nT noise), for the
//! benchmarks and `bench/compare_scipy.sh`.
//!
//! Usage: `cargo run --release --example gen_samples -- N OUT.csv [SEED]`

use fluxcal::sim::simulate;
use std::io::Write;

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: gen_samples N OUT.csv [SEED]";
    let (Some(n), Some(out)) = (
        args.get(1).and_then(|s| s.parse::<usize>().ok()),
        args.get(2),
    ) else {
        eprintln!("{usage}");
        return std::process::ExitCode::from(2);
    };
    let seed = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mut rng = simulate::rng(seed);
    let truth = simulate::benchmark_sensor();
    let file = match std::fs::File::create(out) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("gen_samples: {out}: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let mut w = std::io::BufWriter::with_capacity(1 << 16, file);
    let mut result = writeln!(w, "x,y,z,f");
    // In blocks so that memory stays small at 10^7 samples.
    let mut left = n;
    while left > 0 && result.is_ok() {
        let block = left.min(1 << 16);
        left -= block;
        let s = simulate::synthesize_random(&truth, block, 49_000.0, 1.0, &mut rng);
        for (m, f) in s.m.iter().zip(&s.f) {
            // Readings to 0.001 nT, reference to 0.01 nT, as a logger writes.
            result = writeln!(w, "{:.3},{:.3},{:.3},{:.2}", m[0], m[1], m[2], f);
            if result.is_err() {
                break;
            }
        }
    }
    if let Err(e) = result.and_then(|_| w.flush()) {
        eprintln!("gen_samples: {out}: {e}");
        return std::process::ExitCode::FAILURE;
    }
    std::process::ExitCode::SUCCESS
}
