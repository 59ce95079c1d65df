//! `fluxcal demo`: the paper's experiment on the simulated bench, with the
//! paper's figures beside ours.

use anyhow::{Context, Result};
use clap::Args;
use fluxcal::csv;
use fluxcal::sim::experiment::{self, ExperimentOptions};
use std::path::PathBuf;

/// Run the paper's experiment (Pang et al. 2013) on a simulated MAG3300 on a
/// 2-axis turntable beside a proton magnetometer: both measurement
/// strategies, linear and nonlinear (poly3) fits, an out-of-sample check on
/// a fresh run, and the paper's figures beside ours. Writes Figs. 4–7 as SVG.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Folder for the figures (created if missing).
    #[arg(long, default_value = "fluxcal-demo", value_name = "DIR")]
    pub out: PathBuf,
    /// Print one JSON object on stdout instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Master seed of the simulated runs.
    #[arg(long, default_value_t = experiment::DEFAULT_SEED)]
    pub seed: u64,
}

pub fn run(args: DemoArgs) -> Result<()> {
    let options = ExperimentOptions {
        seed: args.seed,
        ..ExperimentOptions::default()
    };
    let e = experiment::run(&options).context("running the simulated experiment")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the folder {}", args.out.display()))?;
    let figures = e.figures()?;
    let paths: Vec<_> = figures
        .iter()
        .map(|(name, _)| args.out.join(name))
        .collect();
    // All figures are replaced together, or none.
    let mut set = csv::OutputSet::new(&paths.iter().map(|p| p.as_path()).collect::<Vec<_>>(), &[])?;
    for (path, (_, svg)) in paths.iter().zip(&figures) {
        set.write(path, svg.as_bytes())?;
    }
    set.commit()?;
    if args.json {
        let mut v = serde_json::to_value(e.summary())?;
        v["figures"] = paths.iter().map(|p| p.display().to_string()).collect();
        return crate::output::print_out(&format!("{v}\n"));
    }
    let mut o = format!(
        "fluxcal demo: the experiment of Pang et al., IEEE Trans. Magn. 49(9) 2013, on a\nsimulated MAG3300 fluxgate (profile mag3300), CZM-3 proton magnetometer and\n2-axis turntable; Earth's field 49000 nT, inclination 45°; seed {}.\n\n",
        e.seed
    );
    o.push_str(
        "Scalar error RMS, paper eq. 8 (nT): raw |m| - F, then after the linear (eq. 2)\nand nonlinear (eq. 6-7, poly3) calibrations, and poly3 with offsets and scale\nfactors linear in the sensor temperature (poly3+T, fit --temp-col T)\n",
    );
    o.push_str(&format!("{}\n", e.results_table()));
    o.push_str(&format!("{}\n", e.params_table()));
    o.push_str(
        "Figures (scalar error per measurement before/after calibration, as paper Figs. 4-7):\n",
    );
    for p in &paths {
        o.push_str(&format!("  {}\n", p.display()));
    }
    crate::output::print_out(&o)
}
