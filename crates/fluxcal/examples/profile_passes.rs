//! CPU time per sample of the passes a poly3 fit is made of, from the
//! process's CPU clock (robust to other processes sharing the cores, unlike
//! wall time). A development aid beside the criterion benchmarks.
//!
//! Usage: `cargo run --release --example profile_passes -- [N] [REPEATS]`

use fluxcal::internals::{basis_from_start, Problem, ScalarProblem};
use fluxcal::model::metrics;
use fluxcal::model::BasisModel;
use fluxcal::sim::simulate;
use fluxcal::solve::quadric;
use fluxcal::ModelSpec;
use std::hint::black_box;

fn cpu_seconds() -> f64 {
    let mut ts = std::mem::MaybeUninit::<[i64; 2]>::uninit();
    // CLOCK_PROCESS_CPUTIME_ID = 2 on Linux.
    extern "C" {
        fn clock_gettime(clk: i32, ts: *mut [i64; 2]) -> i32;
    }
    // SAFETY: clock_gettime writes a timespec (two i64 on 64-bit Linux).
    let ts = unsafe {
        clock_gettime(2, ts.as_mut_ptr());
        ts.assume_init()
    };
    ts[0] as f64 + ts[1] as f64 * 1e-9
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args
        .get(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let truth = simulate::benchmark_sensor();
    let s = simulate::synthesize_random(&truth, n, 49_000.0, 1.0, &mut simulate::rng(7));
    let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
    let basis = basis_from_start(&s.m, &s.f, &start);
    for model in ["linear", "poly3"] {
        let spec: ModelSpec = model.parse().unwrap();
        let bm = BasisModel { spec, basis };
        let p = bm.from_params(&truth);
        let problem = ScalarProblem {
            model: bm,
            m: &s.m,
            f: &s.f,
            weights: None,
        };
        let time = |name: &str, f: &dyn Fn()| {
            let t0 = cpu_seconds();
            for _ in 0..reps {
                f();
            }
            let dt = (cpu_seconds() - t0) / reps as f64;
            println!(
                "{model:<7} {name:<18} {:8.1} ns CPU/sample",
                dt / n as f64 * 1e9
            );
        };
        time("normal_equations", &|| {
            black_box(problem.normal_equations(black_box(&p)));
        });
        time("cost", &|| {
            black_box(problem.cost(black_box(&p)));
        });
        time("rms_after", &|| {
            black_box(metrics::rms_after(&start, &s.m, &s.f));
        });
    }
    let t0 = cpu_seconds();
    for _ in 0..reps {
        black_box(quadric::fit_ellipsoid(&s.m, &s.f).unwrap());
    }
    println!(
        "ellipsoid start          {:8.1} ns CPU/sample",
        (cpu_seconds() - t0) / reps as f64 / n as f64 * 1e9
    );
}
