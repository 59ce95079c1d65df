//! The paper's experiment on the simulated bench (Pang et al. 2013, §III–IV):
//! both measurement strategies, the linear (eq. 2) and nonlinear (eq. 6–7)
//! fits, an out-of-sample check on a fresh run, and the paper-like tables.
//!
//! This is the logic of `fluxcal demo`; the command only prints and writes
//! what [`run`] returns.

use crate::error::Result;
use crate::fit::{fit, FitOptions, FitReport};
use crate::metrics;
use crate::model::{norm, ModelSpec, Params};
use crate::simulate::{record, Bench, Recording, Strategy};
use serde::Serialize;

/// RMS figures (paper eq. 8), nT.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PaperFigures {
    /// Before calibration, `|m| - F`.
    pub rms_raw: f64,
    /// After the linear calibration (eq. 2).
    pub rms_linear: f64,
    /// After the nonlinear calibration (eq. 6–7).
    pub rms_poly3: f64,
}

/// The paper's symmetric group (§IV-A, Figs. 4–5): 36 measurements,
/// 1725.059 → 198.855 → 68.152 nT.
pub const PAPER_SYMMETRIC: PaperFigures = PaperFigures {
    rms_raw: 1725.059,
    rms_linear: 198.855,
    rms_poly3: 68.152,
};

/// The paper's random group (§IV-B, Figs. 6–7): 500 measurements,
/// 1312.549 → 171.814 → 59.846 nT.
pub const PAPER_RANDOM: PaperFigures = PaperFigures {
    rms_raw: 1312.549,
    rms_linear: 171.814,
    rms_poly3: 59.846,
};

/// The parameters of paper Table I exactly as printed (angles as printed,
/// read in degrees), for printing beside the fits.
pub fn table1_as_printed() -> Params {
    Params {
        k: [
            vec![0.9668, -4.9e-9, -9.8e-14, 4.1e-23],
            vec![0.9813, 6.9e-9, 4.1e-14, -1.1e-23],
            vec![1.0036, 1.5e-6, 4.5e-14, 2.5e-22],
        ],
        alpha_deg: -0.06628,
        beta_deg: -0.01718,
        gamma_deg: -0.25009,
        offset: [-1009.3, -799.2, -829.7],
    }
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentOptions {
    /// The simulated bench (sensor, reference, site, turntable).
    pub bench: Bench,
    /// Master seed; every run derives its own seed from it.
    pub seed: u64,
    /// The first group's strategy (the paper: symmetric, 60° steps).
    pub symmetric: Strategy,
    /// The second group's strategy (the paper: random, 500 samples).
    pub random: Strategy,
}

impl Default for ExperimentOptions {
    /// The paper's experiment on the `mag3300` bench, seed [`DEFAULT_SEED`].
    fn default() -> Self {
        ExperimentOptions {
            bench: Bench::mag3300(),
            seed: DEFAULT_SEED,
            symmetric: Strategy::PAPER_SYMMETRIC,
            random: Strategy::PAPER_RANDOM,
        }
    }
}

/// The demo's default seed (the paper's year).
pub const DEFAULT_SEED: u64 = 2013;

/// One group of the experiment: a strategy, its fits and its holdout check.
#[derive(Debug, Clone)]
pub struct Group {
    /// `symmetric` or `random`.
    pub name: String,
    /// The strategy run.
    pub strategy: Strategy,
    /// The recording the fits were made on.
    pub recording: Recording,
    /// A fresh run of the same strategy on the same sensor (new seed: new
    /// turntable heading, noise, hysteresis history and proton bias).
    pub holdout: Recording,
    /// The linear fit (eq. 2, 9 parameters).
    pub linear: FitReport,
    /// The nonlinear fit (eq. 6–7, 18 parameters).
    pub poly3: FitReport,
    /// Scalar errors `|m| - F` before calibration, nT, per measurement.
    pub residuals_raw: Vec<f64>,
    /// Scalar errors after the linear calibration, nT.
    pub residuals_linear: Vec<f64>,
    /// Scalar errors after the nonlinear calibration, nT.
    pub residuals_poly3: Vec<f64>,
    /// RMS figures of this group (in-sample), nT.
    pub rms: PaperFigures,
    /// RMS of the linear fit on the holdout run, nT.
    pub rms_linear_holdout: f64,
    /// RMS of the nonlinear fit on the holdout run, nT.
    pub rms_poly3_holdout: f64,
    /// The paper's figures for this group.
    pub paper: PaperFigures,
}

impl Group {
    /// Number of measurements fitted.
    pub fn n(&self) -> usize {
        self.recording.len()
    }
}

/// The outcome of [`run`].
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The sensor's true parameters.
    pub truth: Params,
    /// The master seed.
    pub seed: u64,
    /// `symmetric`, then `random`.
    pub groups: Vec<Group>,
}

/// A seed for run `index` derived from `seed` (SplitMix64), so runs are
/// independent yet reproducible.
pub fn derive_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed.wrapping_add(index.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn run_group(
    name: &str,
    bench: &Bench,
    strategy: Strategy,
    seeds: (u64, u64),
    paper: PaperFigures,
) -> Result<Group> {
    let recording = record(bench, &strategy, seeds.0)?;
    let holdout = record(bench, &strategy, seeds.1)?;
    let (m, f) = (&recording.m, &recording.f);
    let linear = fit(m, f, &FitOptions::new(ModelSpec::LINEAR))?;
    let poly3 = fit(m, f, &FitOptions::new(ModelSpec::poly(3)?))?;
    let residuals_raw: Vec<f64> = m.iter().zip(f).map(|(x, fk)| norm(*x) - fk).collect();
    let residuals_linear = metrics::residuals(&linear.params, m, f);
    let residuals_poly3 = metrics::residuals(&poly3.params, m, f);
    let rms = PaperFigures {
        rms_raw: linear.rms_before,
        rms_linear: linear.rms_after,
        rms_poly3: poly3.rms_after,
    };
    let rms_linear_holdout = metrics::rms_after(&linear.params, &holdout.m, &holdout.f);
    let rms_poly3_holdout = metrics::rms_after(&poly3.params, &holdout.m, &holdout.f);
    Ok(Group {
        name: name.to_string(),
        strategy,
        recording,
        holdout,
        linear,
        poly3,
        residuals_raw,
        residuals_linear,
        residuals_poly3,
        rms,
        rms_linear_holdout,
        rms_poly3_holdout,
        paper,
    })
}

/// Runs the experiment: for each strategy a recording, a linear and a poly3
/// fit, and the RMS of both fits on a fresh recording.
pub fn run(options: &ExperimentOptions) -> Result<Experiment> {
    let s = options.seed;
    let (sym, rnd) = rayon::join(
        || {
            run_group(
                "symmetric",
                &options.bench,
                options.symmetric,
                (derive_seed(s, 0), derive_seed(s, 1)),
                PAPER_SYMMETRIC,
            )
        },
        || {
            run_group(
                "random",
                &options.bench,
                options.random,
                (derive_seed(s, 2), derive_seed(s, 3)),
                PAPER_RANDOM,
            )
        },
    );
    Ok(Experiment {
        truth: options.bench.fluxgate.params.clone(),
        seed: s,
        groups: vec![sym?, rnd?],
    })
}
