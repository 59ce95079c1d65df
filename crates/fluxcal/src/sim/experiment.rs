//! The paper's experiment on the simulated bench (Pang et al. 2013, §III–IV):
//! both measurement strategies, the linear (eq. 2) and nonlinear (eq. 6–7)
//! fits, an out-of-sample check on a fresh run, and the paper-like tables.
//!
//! This is the logic of `fluxcal demo`; the command only prints and writes
//! what [`run`] returns.

use crate::calibrate::fit::covariates::fit_covariates;
use crate::calibrate::fit::scalar::fit_weighted;
use crate::calibrate::fit::{CovariateInput, FitOptions, FitReport};
use crate::error::Result;
use crate::model::covariate::{rms_after_drift, CovariateKind, CovariateSpec, DriftTerms, Outside};
use crate::model::metrics;
use crate::model::{norm, ModelSpec, ParamEntry, ParamKind, Params};
use crate::sim::simulate::{record, Bench, RecordOptions, Recording, Strategy};
use serde::Serialize;
use std::fmt::Write as _;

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

/// Paper Table I as printed, for printing beside the fits (defined with the
/// other simulated sensors in [`crate::sim::simulate`]).
pub use crate::sim::simulate::table1_as_printed;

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
    /// The nonlinear fit with offsets and scale factors linear in the
    /// sensor temperature (`fit --model poly3 --temp-col T`, 24
    /// parameters), or why the drift was refused.
    pub poly3_temp: std::result::Result<FitReport, String>,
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
    /// RMS of the fit with temperature terms, in-sample and on the holdout
    /// run (at the holdout's temperatures, clamped to the fitted range),
    /// nT; `None` when the drift was refused.
    pub rms_poly3_temp: Option<[f64; 2]>,
    /// The paper's figures for this group.
    pub paper: PaperFigures,
}

/// Ambient temperature of the demo's runs, °C. The sensor temperature
/// (column `T`) is the ambient plus the profile's warm-up and fluctuation,
/// which also drive the simulated offset drift; a constant ambient gives
/// the same readings as [`crate::sim::simulate::record`].
pub const DEMO_AMBIENT_C: f64 = 20.0;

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
    // SplitMix64's (index + 1)-th output from state `seed`.
    crate::numeric::accumulate::splitmix64(
        seed.wrapping_add(index.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
    )
}

fn run_group(
    name: &str,
    bench: &Bench,
    strategy: Strategy,
    seeds: (u64, u64),
    paper: PaperFigures,
) -> Result<Group> {
    let options = RecordOptions {
        strategy,
        ambient_ramp_c: Some([DEMO_AMBIENT_C; 2]),
    };
    let recording = record(bench, &options, seeds.0)?;
    let holdout = record(bench, &options, seeds.1)?;
    let (m, f) = (&recording.m, &recording.f);
    let linear = fit_weighted(m, f, None, &FitOptions::new(ModelSpec::LINEAR))?;
    let poly3 = fit_weighted(m, f, None, &FitOptions::new(ModelSpec::poly(3)?))?;
    let temperature = CovariateInput {
        spec: CovariateSpec {
            kind: CovariateKind::Temperature,
            order: 1,
            terms: DriftTerms::default(),
        },
        column: "T",
        unit: "degC",
        values: &recording.temperature,
    };
    let poly3_temp = fit_covariates(
        (m, f, None),
        &[temperature],
        &FitOptions::new(ModelSpec::poly(3)?),
        false,
    )
    .map_err(|e| e.to_string());
    let rms_poly3_temp = poly3_temp.as_ref().ok().and_then(|r| {
        let d = r.drift.as_ref()?;
        let holdout_rms = rms_after_drift(
            &r.params,
            &d.covariates,
            (&holdout.m, &holdout.f),
            &[&holdout.temperature],
            Outside::Clamp,
        );
        Some([r.rms_after, holdout_rms.0?])
    });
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
        rms_poly3_temp,
        paper,
        poly3_temp,
    })
}

/// Runs the experiment: for each strategy a recording, a linear and a poly3
/// fit, and the RMS of both fits on a fresh recording.
///
/// ```
/// use fluxcal::sim::experiment::{run, ExperimentOptions};
///
/// let e = run(&ExperimentOptions::default())?;
/// let names: Vec<&str> = e.groups.iter().map(|g| g.name.as_str()).collect();
/// assert_eq!(names, ["symmetric", "random"]);
/// // The nonlinear fit leaves less than the linear one (paper Figs. 4-7).
/// assert!(e.groups.iter().all(|g| g.rms.rms_poly3 < g.rms.rms_linear));
/// # Ok::<(), fluxcal::Error>(())
/// ```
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

/// One group in the demo's JSON output.
#[derive(Debug, Clone, Serialize)]
pub struct GroupSummary {
    /// `symmetric` or `random`.
    pub name: String,
    /// Number of measurements fitted.
    pub n: usize,
    /// RMS before calibration, nT.
    pub rms_raw: f64,
    /// RMS after the linear calibration (in-sample), nT.
    pub rms_linear: f64,
    /// RMS after the poly3 calibration (in-sample), nT.
    pub rms_poly3: f64,
    /// `rms_poly3 / rms_linear`.
    pub ratio: f64,
    /// RMS of the linear calibration on a fresh run, nT.
    pub rms_linear_holdout: f64,
    /// RMS of the poly3 calibration on a fresh run, nT.
    pub rms_poly3_holdout: f64,
    /// RMS of poly3 with temperature terms (in-sample), nT; absent when
    /// the drift was refused.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_poly3_temp: Option<f64>,
    /// RMS of poly3 with temperature terms on a fresh run, nT.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_poly3_temp_holdout: Option<f64>,
    /// The paper's figures for this group.
    pub paper: PaperFigures,
}

/// The demo's JSON output: `{"seed": .., "groups": [..]}`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The master seed.
    pub seed: u64,
    /// `symmetric`, then `random`.
    pub groups: Vec<GroupSummary>,
}

impl Experiment {
    /// The figures of every group, for JSON output.
    pub fn summary(&self) -> Summary {
        Summary {
            seed: self.seed,
            groups: self
                .groups
                .iter()
                .map(|g| GroupSummary {
                    name: g.name.clone(),
                    n: g.n(),
                    rms_raw: g.rms.rms_raw,
                    rms_linear: g.rms.rms_linear,
                    rms_poly3: g.rms.rms_poly3,
                    ratio: g.rms.rms_poly3 / g.rms.rms_linear,
                    rms_linear_holdout: g.rms_linear_holdout,
                    rms_poly3_holdout: g.rms_poly3_holdout,
                    rms_poly3_temp: g.rms_poly3_temp.map(|r| r[0]),
                    rms_poly3_temp_holdout: g.rms_poly3_temp.map(|r| r[1]),
                    paper: g.paper,
                })
                .collect(),
        }
    }

    /// The paper-like table of RMS figures (paper eq. 8, nT): for each
    /// group the simulated run, the paper, and the fits' RMS on a fresh run.
    /// Columns: `raw` (`|m| - F`), `linear` (eq. 2), `poly3` (eq. 6-7),
    /// their ratio and `poly3+T` (poly3 with offsets and scale factors
    /// linear in the sensor temperature). The table starts with its column
    /// header; the caption is the caller's (a program names its own way of
    /// fitting the temperature terms).
    pub fn results_table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<10} {:<17} {:>4} {:>10} {:>10} {:>10} {:>13} {:>10}",
            "group", "", "n", "raw", "linear", "poly3", "poly3/linear", "poly3+T"
        );
        let row = |s: &mut String,
                   group: &str,
                   what: &str,
                   n: usize,
                   raw: Option<f64>,
                   lin: f64,
                   p3: f64,
                   p3t: Option<f64>| {
            let raw = raw.map_or("-".to_string(), |r| format!("{r:.3}"));
            let p3t = p3t.map_or("-".to_string(), |r| format!("{r:.3}"));
            let _ = writeln!(
                s,
                "{group:<10} {what:<17} {n:>4} {raw:>10} {lin:>10.3} {p3:>10.3} {:>11.1} % {p3t:>10}",
                100.0 * p3 / lin
            );
        };
        for g in &self.groups {
            let t = g.rms_poly3_temp;
            row(
                &mut s,
                &g.name,
                "simulated",
                g.n(),
                Some(g.rms.rms_raw),
                g.rms.rms_linear,
                g.rms.rms_poly3,
                t.map(|r| r[0]),
            );
            row(
                &mut s,
                "",
                "paper",
                g.paper_n(),
                Some(g.paper.rms_raw),
                g.paper.rms_linear,
                g.paper.rms_poly3,
                None,
            );
            row(
                &mut s,
                "",
                "simulated holdout",
                g.holdout.len(),
                None,
                g.rms_linear_holdout,
                g.rms_poly3_holdout,
                t.map(|r| r[1]),
            );
        }
        let _ = writeln!(
            s,
            "holdout: the fits applied to a fresh run of the same sensor (new heading,\nnoise, hysteresis history and proton bias); in-sample RMS flatters poly3's\n18 parameters, most of all on 36 measurements."
        );
        for g in &self.groups {
            let span = g
                .recording
                .temperature
                .iter()
                .fold([f64::INFINITY, f64::NEG_INFINITY], |a, &t| {
                    [a[0].min(t), a[1].max(t)]
                });
            let _ = match (&g.poly3_temp, g.rms_poly3_temp) {
                (Ok(_), Some([fit_rms, holdout_rms])) => writeln!(
                    s,
                    "temperature terms, {} (T {:.1} to {:.1} degC): {:+.1} % of poly3's RMS in-sample, {:+.1} % on the holdout",
                    g.name,
                    span[0],
                    span[1],
                    100.0 * (fit_rms / g.rms.rms_poly3 - 1.0),
                    100.0 * (holdout_rms / g.rms_poly3_holdout - 1.0)
                ),
                (Err(why), _) => writeln!(s, "temperature terms, {}: refused ({why})", g.name),
                _ => Ok(()),
            };
        }
        let _ = writeln!(
            s,
            "Temperature terms cannot raise the in-sample RMS; the holdout says whether they\nhold. Over the few kelvin of these short runs the simulated offset drift (15, -12,\n18 nT/K) moves the readings by tens of nT: the paper's remaining ~60 nT is mostly\nthe simulated hysteresis, which no model here holds."
        );
        s
    }

    /// The true parameters beside each group's poly3 fit and paper Table I,
    /// in Table I's layout ([`Params::entries`] of order-3 polynomials, in
    /// three blocks of six).
    pub fn params_table(&self) -> String {
        let mut rows: Vec<(String, Vec<ParamEntry>)> =
            vec![("truth".into(), cubic(&self.truth).entries())];
        for g in &self.groups {
            rows.push((
                format!("{} poly3", g.name),
                cubic(&g.poly3.params).entries(),
            ));
        }
        rows.push((
            "Table I (printed)".into(),
            cubic(&table1_as_printed()).entries(),
        ));
        let names: Vec<String> = rows[0]
            .1
            .iter()
            .map(|e| match e.kind {
                ParamKind::Angle(_) => format!("{} (deg)", e.kind.name()),
                ParamKind::Offset(_) => format!("{} (nT)", e.kind.name()),
                _ => e.kind.name(),
            })
            .collect();
        let mut s = String::from(
            "Parameters (Table I layout; k_in in nT^-n, polynomial in the raw reading)\n",
        );
        for block in 0..names.len().div_ceil(6) {
            let cols = block * 6..(block * 6 + 6).min(names.len());
            let _ = write!(s, "{:<18}", "");
            for name in &names[cols.clone()] {
                let _ = write!(s, "{name:>12}");
            }
            s.push('\n');
            for (label, v) in &rows {
                let _ = write!(s, "{label:<18}");
                for e in &v[cols.clone()] {
                    let _ = write!(s, "{:>12}", format_param(e));
                }
                s.push('\n');
            }
        }
        s
    }

    /// The four figures of paper Figs. 4–7 as `(file name, SVG)`: scalar
    /// error per measurement before and after the linear and the nonlinear
    /// calibration, for each group.
    pub fn figures(&self) -> Result<Vec<(String, String)>> {
        let mut out = Vec::new();
        let mut fig = 4;
        for g in &self.groups {
            // Linear and poly3 after panels on one scale, so that the
            // reduction reads off the figures.
            let after_limit = crate::report::plot::nice_ceil(
                1.15 * g
                    .residuals_linear
                    .iter()
                    .chain(&g.residuals_poly3)
                    .filter(|v| v.is_finite())
                    .fold(0.0f64, |a, v| a.max(v.abs())),
            );
            for (model, after, label) in [
                (
                    "linear",
                    &g.residuals_linear,
                    "after linear calibration (eq. 2)",
                ),
                (
                    "poly3",
                    &g.residuals_poly3,
                    "after nonlinear calibration (eq. 6-7, poly3)",
                ),
            ] {
                let title = format!(
                    "Fig. {fig}: {} strategy, {} measurements, {}",
                    g.name,
                    g.n(),
                    if model == "linear" {
                        "without nonlinearity suppression"
                    } else {
                        "with nonlinearity suppression"
                    }
                );
                let svg =
                    crate::report::plot::scalar_error_svg(&crate::report::plot::ScalarErrors {
                        title: &title,
                        before: &g.residuals_raw,
                        after,
                        after_label: label,
                        unit: "nT",
                        after_limit: (after_limit > 0.0).then_some(after_limit),
                        ..Default::default()
                    })?;
                out.push((format!("fig{fig}_{}_{model}.svg", g.name), svg));
                fig += 1;
            }
        }
        Ok(out)
    }
}

impl Group {
    /// Number of measurements in the paper's group of this name.
    fn paper_n(&self) -> usize {
        if self.name == "symmetric" {
            36
        } else {
            500
        }
    }
}

/// `p` with every scale factor an order-3 polynomial (padded with zeros),
/// as Table I prints them.
fn cubic(p: &Params) -> Params {
    let mut p = p.clone();
    for k in &mut p.k {
        k.resize(k.len().max(4), 0.0);
    }
    p
}

/// A value of the parameters table: scale factors and angles to five
/// decimals, offsets to one, the nonlinear coefficients in scientific form.
fn format_param(e: &ParamEntry) -> String {
    let x = e.value;
    match e.kind {
        ParamKind::Scale { power: 0, .. } | ParamKind::CommonScale | ParamKind::Angle(_) => {
            format!("{x:.5}")
        }
        ParamKind::Offset(_) => format!("{x:.1}"),
        ParamKind::Scale { .. } => format!("{x:.2e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `mag3300` profile reproduces the size of the paper's figures:
    /// raw ~1300–1800 nT, linear ~170–200 nT, poly3 ~60–70 nT,
    /// poly3/linear about 1/3, for the demo's seed and others. The bounds
    /// are wider than those sizes by the spread over seeds (measured on
    /// seeds 1–20: symmetric raw 1387–1448, linear 186–212, poly3 49–78;
    /// random raw 1102–1620, linear 142–185, poly3 56–64): the random
    /// strategy's coverage of directions in 25 s, and 18 parameters fitted
    /// to 36 measurements, vary with the seed.
    #[test]
    fn mag3300_reproduces_the_papers_sizes() {
        for seed in [DEFAULT_SEED, 1, 2] {
            let e = run(&ExperimentOptions {
                seed,
                ..Default::default()
            })
            .unwrap();
            for g in &e.groups {
                let r = g.rms;
                let ctx = format!("seed {seed} {}: {r:?}", g.name);
                assert!((1050.0..1900.0).contains(&r.rms_raw), "{ctx}");
                assert!((135.0..225.0).contains(&r.rms_linear), "{ctx}");
                assert!((45.0..80.0).contains(&r.rms_poly3), "{ctx}");
                let ratio = r.rms_poly3 / r.rms_linear;
                assert!((0.22..0.47).contains(&ratio), "{ctx} ratio {ratio}");
                // Out of sample, poly3 still beats linear, and is worse than
                // it looks in-sample.
                assert!(g.rms_poly3_holdout < g.rms_linear_holdout, "{ctx}");
                assert!(g.rms_poly3_holdout > r.rms_poly3, "{ctx}");
            }
            assert_eq!(e.groups[0].n(), 36);
            assert_eq!(e.groups[1].n(), 500);
        }
    }

    #[test]
    fn summary_tables_and_figures() {
        let e = run(&ExperimentOptions::default()).unwrap();
        let json = serde_json::to_value(e.summary()).unwrap();
        let g = &json["groups"][0];
        assert_eq!(g["name"], "symmetric");
        assert_eq!(g["n"], 36);
        assert_eq!(g["paper"]["rms_linear"], 198.855);
        assert_eq!(json["groups"][1]["paper"]["rms_poly3"], 59.846);
        let t = e.results_table();
        assert!(t.starts_with("group "), "{t}");
        assert!(!t.contains("--temp-col"), "{t}");
        assert!(t.contains("1725.059") && t.contains("59.846"), "{t}");
        assert!(
            t.contains(&format!("{:.3}", e.groups[1].rms.rms_poly3)),
            "{t}"
        );
        let p = e.params_table();
        assert!(p.contains("-1009.3") && p.contains("gamma (deg)"), "{p}");
        let figs = e.figures().unwrap();
        let names: Vec<&str> = figs.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "fig4_symmetric_linear.svg",
                "fig5_symmetric_poly3.svg",
                "fig6_random_linear.svg",
                "fig7_random_poly3.svg"
            ]
        );
        assert_eq!(figs[0].1.matches("<circle").count(), 72);
    }

    #[test]
    fn derived_seeds_differ() {
        let s: Vec<u64> = (0..4).map(|i| derive_seed(DEFAULT_SEED, i)).collect();
        for i in 0..4 {
            for j in i + 1..4 {
                assert_ne!(s[i], s[j]);
            }
        }
        assert_ne!(derive_seed(1, 0), derive_seed(2, 0));
    }
}
