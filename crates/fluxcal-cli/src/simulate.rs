//! `fluxcal simulate`: a recording of the paper's experiment on a simulated
//! bench (MAG3300-like fluxgate, CZM-3-like proton magnetometer, 2-axis
//! turntable), or of a coil facility (`--strategy coil`).

use crate::args::Usage;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use fluxcal::csv;
use fluxcal::format::CalibrationFile;
use fluxcal::sim::simulate::{
    record, record_coil, Bench, CoilOptions, RecordOptions, Strategy, Thermal,
};
use std::io::Write as _;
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
  coil       the sensor fixed in a coil facility; the field stepped through
             --directions x --magnitudes fields (--min-field to --max-field
             nT), one row per step; a reference vector magnetometer
             (--ref-noise, --misalignment) gives f and bx,by,bz in its own
             frame; --thermal appends a segment where the sensor warms and
             its offsets drift (at one held field with --thermal-field and
             --thermal-direction). Columns t,x,y,z,f,bx,by,bz,T

Temperature drift: the simulated offsets drift by their temperature
coefficient times (T - 20 °C), T the sensor's absolute temperature, so runs
over different --temp-range ramps drift alike at the same temperature.
Without --temp-range the ambient is 20 °C.

Examples:
  fluxcal simulate -o sym.csv --truth truth.json
  fluxcal simulate --strategy random -n 2000 --seed 7 -o rnd.csv
  fluxcal simulate --strategy coil --thermal -o coil.csv
  fluxcal simulate --strategy coil --thermal --thermal-field 44000
      --thermal-direction 1,0,0 -o chamber.csv    (a thermal test at 44 µT
                                      along x: the drift terms are collinear)
  fluxcal simulate --strategy random -n 20000 --temp-range 20,40 -o warm.csv
                                      (then: fluxcal fit warm.csv --temp-col T)
  fluxcal simulate --params cal.json -o again.csv    (simulate a fitted sensor)")]
pub struct SimulateArgs {
    /// Measurement strategy.
    #[arg(long, value_enum, default_value_t = StrategyName::Symmetric)]
    pub strategy: StrategyName,
    /// Symmetric: step of both turntable angles, degrees (must divide 360)
    /// [default: 60]; refused with the other strategies, which have no
    /// turntable steps.
    #[arg(long, value_name = "DEG")]
    pub step: Option<f64>,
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
    /// Coil: field directions (evenly spread over the sphere).
    #[arg(long, default_value_t = CoilOptions::default().directions, value_name = "N")]
    pub directions: usize,
    /// Coil: field magnitudes per direction (evenly spaced).
    #[arg(long, default_value_t = CoilOptions::default().magnitudes, value_name = "M")]
    pub magnitudes: usize,
    /// Coil: smallest field magnitude, nT.
    #[arg(long, default_value_t = CoilOptions::default().min_field_nt, value_name = "NT")]
    pub min_field: f64,
    /// Coil: largest field magnitude, nT.
    #[arg(long, default_value_t = CoilOptions::default().max_field_nt, value_name = "NT")]
    pub max_field: f64,
    /// Coil: noise of the sensor under calibration, nT per axis.
    #[arg(long, default_value_t = CoilOptions::default().noise_nt, value_name = "NT")]
    pub noise: f64,
    /// Coil: noise of the reference vector magnetometer, nT per component.
    #[arg(long, default_value_t = CoilOptions::default().reference_noise_nt, value_name = "NT")]
    pub ref_noise: f64,
    /// Coil: misalignment of the reference's frame, rotations about x,y,z in
    /// degrees.
    #[arg(long, value_name = "AX,AY,AZ", value_delimiter = ',',
          default_values_t = CoilOptions::default().reference_misalignment_deg)]
    pub misalignment: Vec<f64>,
    /// Coil: append a thermal segment (--thermal-fraction of the rows; the
    /// sensor warms from 20 °C by --thermal-rise K and its offsets drift by
    /// --tempco nT/K times the temperature above 20 °C).
    #[arg(long)]
    pub thermal: bool,
    /// Coil: the thermal segment's share of all the rows, between 0 and 1
    /// [default: 0.2].
    #[arg(long, value_name = "FRACTION")]
    pub thermal_fraction: Option<f64>,
    /// Coil: warming over the thermal segment, K.
    #[arg(long, default_value_t = Thermal::default().rise_k, value_name = "K")]
    pub thermal_rise: f64,
    /// Coil: offset drift per kelvin of each axis in the thermal segment, nT/K.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',',
          default_values_t = Thermal::default().offset_tempco_nt_per_k)]
    pub tempco: Vec<f64>,
    /// Coil: hold one field of this magnitude (nT, along --thermal-direction,
    /// else the run's first direction) during the thermal segment, as a
    /// thermal test in a chamber does, so the temperature varies only at
    /// that field; without it the segment steps through the grid again.
    #[arg(long, value_name = "NT")]
    pub thermal_field: Option<f64>,
    /// Coil: direction of the --thermal-field in the coil (and sensor)
    /// frame, three comma-separated components of any length (1,0,0: along
    /// x); needs --thermal-field.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',')]
    pub thermal_direction: Option<Vec<f64>>,
    /// Symmetric and random: ramp the ambient temperature linearly from LO
    /// to HI °C over the run and write the sensor temperature (ramp plus the
    /// profile's warm-up and fluctuation) as a last column T; the offsets
    /// drift by the profile's temperature coefficients (mag3300: 15, -12,
    /// 18 nT/K) times T - 20 °C, so `fit --temp-col T` has a drift to find
    /// and a calibration fitted on one range applies to another.
    #[arg(long, value_name = "LO,HI", value_delimiter = ',')]
    pub temp_range: Option<Vec<f64>>,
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
    /// A coil facility stepping the field, with a reference vector.
    Coil,
}

/// The flag of each simulator option the library names in a refusal.
const FLAGS: [(&str, &str); 18] = [
    ("step_deg", "--step"),
    ("dwell_s", "--dwell"),
    ("n", "-n"),
    ("ambient_ramp_c", "--temp-range"),
    ("directions", "--directions"),
    ("magnitudes", "--magnitudes"),
    ("min_field_nt", "--min-field"),
    ("max_field_nt", "--max-field"),
    ("noise_nt", "--noise"),
    ("reference_noise_nt", "--ref-noise"),
    ("reference_misalignment_deg", "--misalignment"),
    ("thermal.fraction", "--thermal-fraction"),
    ("thermal.rise_k", "--thermal-rise"),
    ("thermal.offset_tempco_nt_per_k", "--tempco"),
    ("thermal.field_nt", "--thermal-field"),
    ("thermal.direction", "--thermal-direction"),
    ("params", "--params"),
    ("profile", "--sensor"),
];

/// A library refusal of a simulator option as a usage error naming its flag.
fn in_flags(e: fluxcal::Error) -> anyhow::Error {
    if let fluxcal::Error::InvalidOption { field, message } = &e {
        if let Some((_, flag)) = FLAGS.iter().find(|(f, _)| f == field) {
            return crate::Usage(format!("invalid option {flag}: {message}")).into();
        }
    }
    e.into()
}

pub fn run(args: SimulateArgs) -> Result<()> {
    for (given, flag) in [
        (args.thermal_fraction.is_some(), "--thermal-fraction"),
        (args.thermal_direction.is_some(), "--thermal-direction"),
    ] {
        if given && !args.thermal {
            return Err(crate::Usage(format!(
                "{flag} has no effect without --strategy coil --thermal (it shapes the thermal segment)"
            ))
            .into());
        }
    }
    if args.step.is_some() && args.strategy != StrategyName::Symmetric {
        return Err(crate::args::Usage(format!(
            "--step sets the turntable step of --strategy symmetric and has no effect with --strategy {}",
            match args.strategy {
                StrategyName::Random => "random (use -n for its length)",
                _ => "coil (use --directions and --magnitudes)",
            }
        ))
        .into());
    }
    let mut bench = Bench::profile(&args.sensor).map_err(in_flags)?;
    // Neither output may overwrite the sensor file it is simulated from.
    let inputs: Vec<&std::path::Path> = args.params.iter().map(PathBuf::as_path).collect();
    // Nor may the two outputs be one file; they are replaced together or not at all.
    let outputs: Vec<&std::path::Path> = std::iter::once(args.output.as_path())
        .chain(args.truth.as_deref())
        .collect();
    let mut set = csv::OutputSet::new(&outputs, &inputs)?;
    if let Some(path) = &args.params {
        bench.fluxgate.params = fluxcal::format::read_params(path)?;
    }
    let mut out = csv::AtomicFile::create(&args.output)?;
    let rows = match args.strategy {
        StrategyName::Coil => {
            if args.temp_range.is_some() {
                anyhow::bail!(
                    "--temp-range is for the symmetric and random strategies: a coil run's temperature column comes with --thermal (--thermal-rise, --tempco)"
                );
            }
            let three = |v: &[f64], flag: &str| match v {
                [a, b, c] => Ok([*a, *b, *c]),
                _ => Err(crate::Usage(format!(
                    "--{flag} takes three comma-separated numbers, got {}",
                    v.len()
                ))),
            };
            let options = CoilOptions {
                directions: args.directions,
                magnitudes: args.magnitudes,
                min_field_nt: args.min_field,
                max_field_nt: args.max_field,
                noise_nt: args.noise,
                reference_noise_nt: args.ref_noise,
                reference_misalignment_deg: three(&args.misalignment, "misalignment")?,
                thermal: match args.thermal {
                    true => Some(Thermal {
                        rise_k: args.thermal_rise,
                        offset_tempco_nt_per_k: three(&args.tempco, "tempco")?,
                        field_nt: args.thermal_field,
                        direction: match &args.thermal_direction {
                            Some(v) => Some(three(v, "thermal-direction")?),
                            None => None,
                        },
                        fraction: args.thermal_fraction.unwrap_or(Thermal::default().fraction),
                    }),
                    false => None,
                },
                ..CoilOptions::default()
            };
            let rec = record_coil(&bench.fluxgate.params, &options, args.seed)
                .map_err(in_flags)
                .context("simulating the coil run")?;
            rec.write_csv(&mut out)
                .and_then(|_| out.flush())
                .with_context(|| format!("writing {}", args.output.display()))?;
            rec.len()
        }
        StrategyName::Symmetric | StrategyName::Random => {
            let strategy = match args.strategy {
                StrategyName::Symmetric => Strategy::Symmetric {
                    step_deg: args.step.unwrap_or(60.0),
                    dwell_s: args.dwell,
                    raw: args.raw,
                },
                _ => Strategy::Random { n: args.samples },
            };
            let ambient_ramp_c = match args.temp_range.as_deref() {
                None => None,
                Some(&[lo, hi]) => Some([lo, hi]),
                Some(r) => {
                    return Err(crate::Usage(format!(
                    "--temp-range takes two comma-separated temperatures in °C (e.g. 20,40), got {}",
                    r.len()
                ))
                    .into())
                }
            };
            let options = RecordOptions {
                strategy,
                ambient_ramp_c,
            };
            let rec = record(&bench, &options, args.seed)
                .map_err(in_flags)
                .context("simulating the recording")?;
            rec.write_csv(&mut out)
                .and_then(|_| out.flush())
                .with_context(|| format!("writing {}", args.output.display()))?;
            rec.len()
        }
    };
    set.add(out)?;
    if let Some(path) = &args.truth {
        let file = CalibrationFile::from_params(&bench.fluxgate.params, "nT")?;
        set.write(path, file.to_json().as_bytes())?;
    }
    set.commit()?;
    if args.output.as_os_str() != "-" {
        eprintln!(
            "fluxcal simulate: {} rows ({} strategy, sensor {}, seed {}) -> {}{}",
            rows,
            match args.strategy {
                StrategyName::Symmetric => "symmetric",
                StrategyName::Random => "random",
                StrategyName::Coil => "coil",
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

/// Refuses `simulate` options given on the command line that the chosen
/// strategy does not use (`-n` with the symmetric strategy, `--step` with
/// the coil...), and the thermal segment's options without `--thermal`:
/// each would be silently ignored.
pub fn flags_used(a: &SimulateArgs, m: &clap::ArgMatches) -> std::result::Result<(), Usage> {
    use StrategyName::*;
    let given = |id: &str| m.value_source(id) == Some(clap::parser::ValueSource::CommandLine);
    let strategy = match a.strategy {
        Symmetric => "symmetric",
        Random => "random",
        Coil => "coil",
    };
    let only: [(&str, &str, &[StrategyName]); 15] = [
        ("step", "--step", &[Symmetric]),
        ("dwell", "--dwell", &[Symmetric]),
        ("raw", "--raw", &[Symmetric]),
        ("samples", "-n", &[Random]),
        ("directions", "--directions", &[Coil]),
        ("magnitudes", "--magnitudes", &[Coil]),
        ("min_field", "--min-field", &[Coil]),
        ("max_field", "--max-field", &[Coil]),
        ("noise", "--noise", &[Coil]),
        ("ref_noise", "--ref-noise", &[Coil]),
        ("misalignment", "--misalignment", &[Coil]),
        ("thermal", "--thermal", &[Coil]),
        ("thermal_rise", "--thermal-rise", &[Coil]),
        ("tempco", "--tempco", &[Coil]),
        ("temp_range", "--temp-range", &[Symmetric, Random]),
    ];
    for (id, flag, strategies) in only {
        if given(id) && !strategies.contains(&a.strategy) {
            let names: Vec<String> = strategies
                .iter()
                .map(|s| format!("{s:?}").to_lowercase())
                .collect();
            let hint = if id == "temp_range" {
                "; a coil run's temperature column comes with --thermal (--thermal-rise, --tempco)"
            } else {
                ""
            };
            return Err(Usage(format!(
                "{flag} has no effect with --strategy {strategy} (it applies to --strategy {}){hint}",
                names.join(" and ")
            )));
        }
    }
    for (id, flag) in [
        ("thermal_rise", "--thermal-rise"),
        ("tempco", "--tempco"),
        ("thermal_field", "--thermal-field"),
    ] {
        if given(id) && !a.thermal {
            return Err(Usage(format!(
                "{flag} has no effect without --thermal (it shapes the thermal segment)"
            )));
        }
    }
    Ok(())
}
