//! The simulated sensor drifts with its absolute temperature, so a drift
//! calibration fitted on one `simulate --temp-range` ramp transfers to
//! another ramp: fitted on 20 → 40 °C, it calibrates fresh runs over
//! 25 → 35 °C and 35 → 45 °C about as well as its own data. (When the drift
//! was relative to each run's start, the 35 → 45 run came out at 3.3 times
//! the in-sample RMS.)

use crate::common;
use common::{bin, fresh_dir, json, ok};

#[test]
fn a_drift_calibration_transfers_between_temperature_ramps() {
    let d = fresh_dir("sim_temperature_transfer");
    let simulate = |range: &str, seed: &str, out: &str| {
        ok(bin().current_dir(&d).args([
            "simulate",
            "--strategy",
            "random",
            "-n",
            "20000",
            "--seed",
            seed,
            "--temp-range",
            range,
            "-o",
            out,
        ]));
    };
    simulate("20,40", "3", "fit.csv");
    // poly3 with the library's default temperature terms (offset, scale).
    let fit = json(&ok(bin().current_dir(&d).args([
        "fit",
        "fit.csv",
        "--model",
        "poly3",
        "--temp-col",
        "T",
        "-o",
        "cal.json",
        "--json",
    ])));
    let in_sample = fit["rms_after"].as_f64().unwrap();
    let mut ratios = Vec::new();
    for (range, out) in [("25,35", "mid.csv"), ("35,45", "warm.csv")] {
        simulate(range, "11", out);
        // The warm run reaches past the fitted range (the sensor warms
        // above ambient); the drift polynomial is extrapolated there, as
        // the fitted physics says it continues.
        let e = json(&ok(bin().current_dir(&d).args([
            "eval",
            "cal.json",
            out,
            "--outside",
            "extrapolate",
            "--json",
        ])));
        let rms = e["rms_after"].as_f64().unwrap();
        eprintln!("{range} °C: {rms:.2} nT against {in_sample:.2} nT in-sample");
        ratios.push((range, rms / in_sample));
    }
    for (range, ratio) in ratios {
        assert!(ratio < 1.2, "{range} °C: {ratio:.3} × the in-sample RMS");
    }
}
