//! `fluxcal simulate`: a recording of the paper's experiment on a simulated
//! bench (MAG3300-like fluxgate, CZM-3-like proton magnetometer, 2-axis
//! turntable).

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use fluxcal::csv;
use fluxcal::format::CalibrationFile;
use fluxcal::sim::simulate::{record, Bench, Strategy};
use fluxcal::ModelSpec;
use std::io::Write;
use std::path::PathBuf;

/// Simulate a calibration run and write it as a CSV that `fluxcal fit`
/// reads (columns t, [position,] x, y, z, f; nT).
#[derive(Debug, Args)]
#[command(after_help = "\
Strategies (paper §III-B):
  symmetric  horizontal and upright turntable angles stepped by --step (60°:
             6 x 6 = 36 positions), --dwell seconds at 20 Hz per position,
             averaged per position (or every sample with --raw: moves included,
             with an empty position label)
  random     continuous rotation of both stages, reversing at random;
             -n consecutive 20 Hz samples

Examples:
  fluxcal simulate -o sym.csv --truth truth.json
  fluxcal simulate --strategy random -n 2000 --seed 7 -o rnd.csv
  fluxcal simulate --params cal.json -o again.csv    (simulate a fitted sensor)")]
pub struct SimulateArgs {
    /// Measurement strategy.
    #[arg(long, value_enum, default_value_t = StrategyName::Symmetric)]
    pub strategy: StrategyName,
    /// Symmetric: step of both turntable angles, degrees (must divide 360).
    #[arg(long, default_value_t = 60.0, value_name = "DEG")]
    pub step: f64,
    /// Symmetric: time at rest at each position, seconds.
    #[arg(long, default_value_t = 60.0, value_name = "S")]
    pub dwell: f64,
    /// Symmetric: write every 20 Hz sample with a position column instead of
    /// one average per position.
    #[arg(long)]
    pub raw: bool,
    /// Random: number of 20 Hz samples.
    #[arg(short = 'n', long = "samples", default_value_t = 500)]
    pub samples: usize,
    /// Built-in bench profile: mag3300 (the paper's instrument, with
    /// hysteresis, drift and noise) or ideal (the same parameters, no
    /// unmodelled effects).
    #[arg(long, default_value = "mag3300", value_name = "NAME")]
    pub sensor: String,
    /// Replace the profile's sensor parameters by those of this JSON file: a
    /// calibration file or a bare `params` object (Table I units, nT).
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Seed: the same seed and options give the same file, byte for byte.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output CSV (`-` for standard output).
    #[arg(short, long, default_value = "-")]
    pub output: PathBuf,
    /// Also write the true sensor parameters here, as a calibration file.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
}

/// Name of a measurement strategy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum StrategyName {
    /// Stepped turntable angles, averaged per position.
    Symmetric,
    /// Continuous rotation in random directions.
    Random,
}

pub fn run(args: SimulateArgs) -> Result<()> {
    let mut bench = Bench::profile(&args.sensor)?;
    // Neither output may overwrite the sensor file it is simulated from.
    let inputs: Vec<&std::path::Path> = args.params.iter().map(PathBuf::as_path).collect();
    csv::ensure_distinct(&args.output, &inputs)?;
    if let Some(t) = &args.truth {
        csv::ensure_distinct(t, &inputs)?;
    }
    if let Some(path) = &args.params {
        bench.fluxgate.params = fluxcal::format::read_params(path)?;
    }
    if let (Some(t), false) = (&args.truth, args.output.as_os_str() == "-") {
        csv::ensure_distinct(t, &[&args.output])?;
    }
    let strategy = match args.strategy {
        StrategyName::Symmetric => Strategy::Symmetric {
            step_deg: args.step,
            dwell_s: args.dwell,
            raw: args.raw,
        },
        StrategyName::Random => Strategy::Random { n: args.samples },
    };
    let rec = record(&bench, &strategy, args.seed).context("simulating the recording")?;
    let mut out = csv::AtomicFile::create(&args.output)?;
    rec.write_csv(&mut out)
        .and_then(|_| out.flush())
        .with_context(|| format!("writing {}", args.output.display()))?;
    out.commit()?;
    if let Some(path) = &args.truth {
        let p = &bench.fluxgate.params;
        let model = ModelSpec::full_with_orders(p.orders())?;
        let file = CalibrationFile {
            format: fluxcal::format::FORMAT.into(),
            version: fluxcal::format::VERSION,
            covariates: None,
            model: model.to_string(),
            units: "nT".into(),
            params: p.clone(),
            uncertainty: None,
            fit: None,
        };
        file.write(path)?;
    }
    if args.output.as_os_str() != "-" {
        eprintln!(
            "fluxcal simulate: {} rows ({} strategy, sensor {}, seed {}) -> {}{}",
            rec.len(),
            match args.strategy {
                StrategyName::Symmetric => "symmetric",
                StrategyName::Random => "random",
            },
            args.params
                .as_ref()
                .map_or(args.sensor.clone(), |p| p.display().to_string()),
            args.seed,
            args.output.display(),
            args.truth
                .as_ref()
                .map(|t| format!("; true parameters -> {}", t.display()))
                .unwrap_or_default()
        );
    }
    Ok(())
}
