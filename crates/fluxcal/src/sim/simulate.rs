//! Simulated sensors: readings synthesised from known parameters, for tests,
//! benchmarks and the demo.

use crate::error::{Error, Result};
use crate::model::Params;
use crate::numeric::SeededRng;
use rand::RngExt;
use rand_distr::{Distribution, Normal, StandardNormal};
use serde::{Deserialize, Serialize};

pub use crate::numeric::rng;

/// A direction drawn uniformly on the unit sphere (normalised Gaussian).
pub fn random_direction(rng: &mut SeededRng) -> [f64; 3] {
    loop {
        let v: [f64; 3] = [0; 3].map(|_| StandardNormal.sample(rng));
        let n = crate::model::norm(v);
        if n > 1e-9 {
            return v.map(|x| x / n);
        }
    }
}

pub use crate::samples::Samples;

/// Readings of a sensor with parameters `truth` in true fields `b` (the
/// inverse of eq. 7), with Gaussian noise of `noise` (input units, per axis)
/// added to the readings. The reference is `|b|` exactly.
pub fn synthesize(truth: &Params, b: &[[f64; 3]], noise: f64, rng: &mut SeededRng) -> Samples {
    let normal = Normal::new(0.0, noise.max(0.0)).expect("finite standard deviation");
    let mut out = Samples::default();
    for bk in b {
        let Some(m) = truth.invert(*bk) else {
            continue;
        };
        out.m.push(m.map(|x| x + normal.sample(rng)));
        out.f.push(crate::model::norm(*bk));
    }
    out
}

/// `n` fields of magnitude `field` in uniformly random directions.
pub fn random_fields(n: usize, field: f64, rng: &mut SeededRng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| random_direction(rng).map(|x| x * field))
        .collect()
}

/// `n` fields in random directions with magnitudes uniform in `[lo, hi]`
/// (a coil system).
pub fn random_fields_varying(n: usize, lo: f64, hi: f64, rng: &mut SeededRng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let f = rng.random_range(lo..=hi);
            random_direction(rng).map(|x| x * f)
        })
        .collect()
}

/// Readings of `truth` turned into `n` random orientations in a constant
/// field of magnitude `field`, with noise `noise` per axis: [`random_fields`]
/// then [`synthesize`], drawing from `rng` in that order.
pub fn synthesize_random(
    truth: &Params,
    n: usize,
    field: f64,
    noise: f64,
    rng: &mut SeededRng,
) -> Samples {
    let b = random_fields(n, field, rng);
    synthesize(truth, &b, noise, rng)
}

// ---------------------------------------------------------------------------
// Sensors shared by the tests, benchmarks and examples: one definition each,
// so that a figure changed in one place is changed everywhere it is used.
// ---------------------------------------------------------------------------

/// The parameters of paper Table I exactly as printed (angles read in
/// degrees, `kz1 = 1.5e-6` nT⁻¹ as printed; see [`MAG3300_NONLINEARITY_FACTOR`]
/// for why the simulated sensors read it otherwise).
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

/// The sensor of the benchmarks, `examples/gen_samples` (whose files
/// `bench/compare_scipy.sh` fits) and `examples/profile_passes`:
/// [`table1_as_printed`] with `kz1` read as `1.5e-8` nT⁻¹ (DESIGN.md §5: as
/// printed it is a 7 % scale change across the range), the other nonlinear
/// coefficients as printed.
pub fn benchmark_sensor() -> Params {
    let mut p = table1_as_printed();
    p.k[2][1] = 1.5e-8;
    p
}

/// A small linear sensor for the library's unit tests (a few per cent of
/// scale error, sub-degree angles, offsets of ~1000 nT).
#[cfg(test)]
pub(crate) fn unit_test_sensor() -> Params {
    Params {
        k: [vec![0.97], vec![0.98], vec![1.004]],
        alpha_deg: 0.3,
        beta_deg: -0.2,
        gamma_deg: 0.1,
        offset: [-1000.0, 800.0, -500.0],
    }
}

// ---------------------------------------------------------------------------
// The paper's experiment: a virtual fluxgate on a 2-axis turntable beside a
// proton magnetometer (Pang et al. 2013, §III).
// ---------------------------------------------------------------------------

/// Sampling rate of the fluxgate logger, Hz (paper §III-B 1: "The sampling
/// rate is 20 Hz").
pub const SAMPLE_RATE_HZ: f64 = 20.0;

/// The temperature at which a simulated sensor's offsets are the model's,
/// °C: every offset drift is its temperature coefficient times
/// `T - DRIFT_REFERENCE_C`, with `T` the sensor's absolute temperature, so
/// two runs at the same temperature drift alike whatever their ramps (and a
/// calibration fitted on one ramp transfers to another). 20 °C, the usual
/// laboratory reference and the default of the coil runs and the demo, so
/// runs at or starting from it read as they did when the drift was relative
/// to a run's start.
pub const DRIFT_REFERENCE_C: f64 = 20.0;

/// Largest field magnitude and noise the simulator takes, nT (1 T: beyond
/// any magnetometer's calibration, and small enough that no sum or square
/// of the simulation overflows).
pub const MAX_FIELD_NT: f64 = 1e9;

/// Largest offset temperature coefficient the simulator takes, nT/K (with
/// temperatures within absolute zero to [`MAX_TEMPERATURE_C`], a drift of
/// at most about 1.3e9 nT).
pub const MAX_TEMPCO_NT_PER_K: f64 = 1e6;

/// Highest sensor temperature the simulator takes, °C.
pub const MAX_TEMPERATURE_C: f64 = 1000.0;

/// Absolute zero, °C: the lowest temperature the simulator takes.
const ABSOLUTE_ZERO_C: f64 = -273.15;

/// Most rows (or samples) of one simulated run.
const MAX_ROWS: usize = 50_000_000;

/// Longest time at one coil step, s (rows × dwell stays far below
/// overflow).
const MAX_DWELL_S: f64 = 1e6;

/// A number for a message: as given when of everyday size, else in
/// exponent form (`-1e308`, not 309 digits).
pub(crate) fn shown(v: f64) -> String {
    let plain = format!("{v}");
    if plain.len() <= 10 {
        return plain;
    }
    if v.abs() >= 1e6 || v.abs() < 1e-3 {
        let e = format!("{v:.3e}");
        let (mantissa, exponent) = e.split_once('e').expect("exponent form");
        let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
        format!("{mantissa}e{exponent}")
    } else {
        let t = format!("{v:.6}");
        t.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// Refuses a temperature outside absolute zero to [`MAX_TEMPERATURE_C`],
/// naming `field`.
fn check_temperature(field: &str, what: &str, t: f64) -> Result<()> {
    if (ABSOLUTE_ZERO_C..=MAX_TEMPERATURE_C).contains(&t) {
        return Ok(());
    }
    Err(Error::option(
        field,
        format!(
            "{what} must lie between {ABSOLUTE_ZERO_C} and {MAX_TEMPERATURE_C} °C, got {} °C",
            shown(t)
        ),
    ))
}

/// Refuses a temperature coefficient above [`MAX_TEMPCO_NT_PER_K`] in size
/// (or not finite), naming `field`.
fn check_tempco(field: &str, tempco: [f64; 3]) -> Result<()> {
    match tempco.iter().find(|c| !(c.abs() <= MAX_TEMPCO_NT_PER_K)) {
        None => Ok(()),
        Some(c) => Err(Error::option(
            field,
            format!(
                "an offset temperature coefficient must be at most {} nT/K in size, got {} nT/K",
                shown(MAX_TEMPCO_NT_PER_K),
                shown(*c)
            ),
        )),
    }
}

/// Refuses a run with a value that is not finite (what no option's range
/// allows, but sensor parameters of extreme size can make), naming the
/// parameters and the first such row.
fn check_finite<'a>(rows: impl Iterator<Item = (&'a str, &'a [f64])>) -> Result<()> {
    for (column, values) in rows {
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::option(
                "params",
                format!(
                    "the simulated {column} of row {} is {}: the sensor parameters overflow at the run's fields (a scale factor near 0 or an offset near the largest number)",
                    k + 1,
                    values[k]
                ),
            ));
        }
    }
    Ok(())
}

/// Names of the built-in sensor profiles accepted by [`Bench::profile`].
pub const PROFILES: &[&str] = &["mag3300", "ideal"];

/// A virtual three-axis fluxgate: the paper's model (eq. 7) plus the effects
/// that model does not hold.
///
/// A reading is produced from the field `b` in the sensor frame as follows:
/// 1. the raw reading the model maps to `b`, `Params::invert(b)` (so the
///    paper's model with [`Fluxgate::params`] is exactly the truth for a
///    noise-free, hysteresis-free, drift-free sensor);
/// 2. hysteresis: each axis's reading passes through a play (backlash)
///    operator of half-width `hysteresis_nt[i]`, so while the field along the
///    axis rises the reading lags below it, while it falls the reading lags
///    above it, and at rest it keeps the lag of its last approach;
/// 3. offset drift with temperature: `offset_tempco_nt_per_k[i] · (T(t) -`
///    [`DRIFT_REFERENCE_C`]`)`, `T(t)` the sensor's absolute temperature
///    (the ambient, at the reference without a ramp, plus its warm-up and
///    fluctuation);
/// 4. white noise of `noise_nt` (standard deviation, per axis and sample);
/// 5. clipping to `±range_nt` and quantisation to `resolution_nt`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fluxgate {
    /// The true calibration (the map from raw reading to field, paper eq. 7).
    pub params: Params,
    /// Full-scale range of each axis, nT.
    pub range_nt: f64,
    /// Resolution (quantisation step) of a reading, nT.
    pub resolution_nt: f64,
    /// Standard deviation of the white noise of one 20 Hz sample, nT.
    pub noise_nt: f64,
    /// Half-width of the play operator modelling hysteresis, per axis, nT.
    pub hysteresis_nt: [f64; 3],
    /// Change of each axis's offset per kelvin of sensor temperature above
    /// [`DRIFT_REFERENCE_C`], nT/K.
    pub offset_tempco_nt_per_k: [f64; 3],
}

/// A virtual proton (Overhauser-free, CZM-3-like) magnetometer: the scalar
/// reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtonMagnetometer {
    /// Resolution of a reading, nT (CZM-3: 0.1 nT, paper §III-A).
    pub resolution_nt: f64,
    /// Accuracy, nT (CZM-3: ±1 nT, paper §III-A): each run draws one fixed
    /// bias uniformly in `±accuracy_nt`.
    pub accuracy_nt: f64,
}

/// The field at the calibration site and the thermal history of the sensor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Environment {
    /// Magnitude of the Earth's field, nT.
    pub field_nt: f64,
    /// Inclination of the Earth's field (positive downwards), degrees.
    pub inclination_deg: f64,
    /// Amplitude of the slow (geomagnetic daily) variation of the magnitude, nT.
    pub variation_nt: f64,
    /// Period of that variation, s.
    pub variation_period_s: f64,
    /// Sensor warming after power-on: `ΔT(t) = warmup_k · (1 - exp(-t/τ))`, K.
    pub warmup_k: f64,
    /// Time constant τ of the warming, s.
    pub warmup_time_constant_s: f64,
    /// RMS of the random fluctuation of the sensor temperature about that
    /// warm-up curve (sun, cloud and wind at an outdoor site), K.
    pub temperature_fluctuation_k: f64,
    /// Correlation time of that fluctuation, s.
    pub temperature_correlation_s: f64,
}

/// The 2-axis non-magnetic turntable.
///
/// The horizontal stage turns about the vertical by the horizontal angle `h`;
/// the upright stage, carried by it, turns about a horizontal axis by the
/// upright angle `v`. The sensor sits on the upright stage with its X axis
/// along the upright axis, so the field in the sensor frame is
/// `Rx(v)ᵀ Rz(h + heading)ᵀ b_earth`. The heading of the turntable's zero
/// relative to magnetic north is drawn anew for every run (the turntable is
/// set up again).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Turntable {
    /// Standard deviation of the error of setting an angle on a dial, degrees.
    pub dial_error_deg: f64,
    /// Speed of a move between two positions of the symmetric strategy, °/s.
    pub slew_rate_deg_s: f64,
    /// Typical rotation rate of each stage in the random strategy, °/s
    /// (each reversal draws a speed uniformly in 0.5–1.5 × this).
    pub random_rate_deg_s: f64,
    /// Mean time between reversals of a stage's rotation in the random
    /// strategy, s.
    pub random_correlation_s: f64,
}

/// Everything the simulated experiment needs: sensor, reference, site and
/// turntable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bench {
    /// The three-axis fluxgate under calibration.
    pub fluxgate: Fluxgate,
    /// The scalar reference.
    pub proton: ProtonMagnetometer,
    /// The site.
    pub environment: Environment,
    /// The turntable.
    pub turntable: Turntable,
}

/// The true parameters of the `mag3300` profile (see [`Bench::mag3300`]).
///
/// Paper Table I with the angles read in degrees; the nonlinear coefficients
/// are Table I's, with `kz1` read as `1.5e-9` (not the printed `1.5e-6`) and
/// every nonlinear coefficient multiplied by [`MAG3300_NONLINEARITY_FACTOR`].
pub fn mag3300_params() -> Params {
    let mut p = table1_as_printed();
    p.k[2][1] = 1.5e-9;
    for k in &mut p.k {
        for c in &mut k[1..] {
            *c *= MAG3300_NONLINEARITY_FACTOR;
        }
    }
    p
}

/// Factor applied to Table I's nonlinear coefficients in the `mag3300`
/// profile.
///
/// As printed, Table I's `kx1, kx2, ky1, ky2` change the scale factors by
/// only ~2.5e-4 across ±50 000 nT (~12 nT), far too little to explain the
/// paper's fall from ~190 nT (linear) to ~65 nT (nonlinear); its
/// `kz1 = 1.5e-6` nT⁻¹ would be a 7 % change (~3600 nT), far too much, and
/// contradicts the text ("the nonlinearity coefficients of X-, Y- and Z-axis
/// are similar"), so we read it as `1.5e-9`. Keeping the printed pattern
/// (signs and relative sizes) and scaling all of them by this one factor
/// gives the nonlinear part of the error the size the paper's RMS figures
/// imply (linear − nonlinear, ~180 nT); the factor was tuned by running the
/// demo over many seeds.
pub const MAG3300_NONLINEARITY_FACTOR: f64 = 62.0;

impl Bench {
    /// The `mag3300` profile: a MAG3300-like fluxgate, a CZM-3-like proton
    /// magnetometer, the Earth's field at a mid-latitude site and a manual
    /// 2-axis turntable, sized so that the paper's experiment gives the
    /// paper's RMS figures (raw ~1300–1800 nT, linear ~170–200 nT,
    /// nonlinear ~60–70 nT).
    ///
    /// - Model parameters: [`mag3300_params`] (Table I; see
    ///   [`MAG3300_NONLINEARITY_FACTOR`]).
    /// - Range ±100 000 nT, resolution 1 nT (paper §III-A).
    /// - Noise 5 nT per 20 Hz sample: instrument plus site ("ambient noise",
    ///   which the paper averages away in the symmetric strategy).
    /// - Hysteresis: play operator of half-width 110 nT per axis. The paper
    ///   attributes its remaining ~60 nT to "hysteresis, temperature error,
    ///   and noise"; this width makes hysteresis the main part, as it must be
    ///   for the random strategy (25 s of data see almost no thermal drift).
    ///   Part of it is absorbed by the fits (the lag's sign follows the
    ///   direction of rotation, which correlates with orientation), so the
    ///   width is about twice the residual it leaves. A modern fluxgate's
    ///   perming is far smaller; the paper's instrument "has been used for
    ///   several years".
    /// - Offset temperature coefficients (15, −12, 18) nT/K; the sensor warms
    ///   by 4 K after power-on (time constant 15 min) and its temperature
    ///   fluctuates by 3 K RMS about that (correlation time 5 min: sun, cloud
    ///   and wind outdoors). This matters for the ~45 min symmetric run only;
    ///   the slow part is absorbed by the fitted offsets and scale factors
    ///   (time order follows the horizontal angle).
    /// - Nonlinearity: Table I's coefficients × [`MAG3300_NONLINEARITY_FACTOR`]
    ///   (62), `kz1` read as 1.5e-9: scale factors change by up to ~2 % across
    ///   ±50 000 nT.
    /// - Proton reference: 0.1 nT resolution, ±1 nT accuracy (paper §III-A).
    /// - Site: 49 000 nT, inclination 45° (roughly central China, where the
    ///   authors' partner laboratory is; approximate, not from a field
    ///   model), with a 3 nT slow variation (period 6 h).
    /// - Turntable: dial error 0.1°, moves at 10°/s; random strategy: each
    ///   stage turns at 45–135°/s and reverses on average every 6 s.
    ///
    /// Measured with the demo (seeds 1–20): symmetric raw 1387–1448 nT,
    /// linear 186–212 nT, poly3 49–78 nT (median ratio 0.31); random raw
    /// 1102–1620 nT, linear 142–185 nT, poly3 56–64 nT (median ratio 0.36).
    pub fn mag3300() -> Bench {
        Bench {
            fluxgate: Fluxgate {
                params: mag3300_params(),
                range_nt: 100_000.0,
                resolution_nt: 1.0,
                noise_nt: 5.0,
                hysteresis_nt: [110.0; 3],
                offset_tempco_nt_per_k: [15.0, -12.0, 18.0],
            },
            proton: ProtonMagnetometer {
                resolution_nt: 0.1,
                accuracy_nt: 1.0,
            },
            environment: Environment {
                field_nt: 49_000.0,
                inclination_deg: 45.0,
                variation_nt: 3.0,
                variation_period_s: 6.0 * 3600.0,
                warmup_k: 4.0,
                warmup_time_constant_s: 900.0,
                temperature_fluctuation_k: 3.0,
                temperature_correlation_s: 300.0,
            },
            turntable: Turntable {
                dial_error_deg: 0.1,
                slew_rate_deg_s: 10.0,
                random_rate_deg_s: 90.0,
                random_correlation_s: 6.0,
            },
        }
    }

    /// The `ideal` profile: `mag3300`'s model parameters with none of the
    /// unmodelled effects (no hysteresis, drift, noise or variation, exact
    /// reference; quantisation stays). poly3 fits it to the quantisation
    /// level.
    pub fn ideal() -> Bench {
        let mut b = Bench::mag3300();
        b.fluxgate.noise_nt = 0.0;
        b.fluxgate.hysteresis_nt = [0.0; 3];
        b.fluxgate.offset_tempco_nt_per_k = [0.0; 3];
        b.proton.accuracy_nt = 0.0;
        b.environment.variation_nt = 0.0;
        b.environment.temperature_fluctuation_k = 0.0;
        b.turntable.dial_error_deg = 0.0;
        b
    }

    /// A built-in profile by name (one of [`PROFILES`]).
    pub fn profile(name: &str) -> Result<Bench> {
        match name {
            "mag3300" => Ok(Bench::mag3300()),
            "ideal" => Ok(Bench::ideal()),
            _ => Err(Error::option(
                "profile",
                format!(
                    "unknown sensor profile '{name}': expected one of {}",
                    PROFILES.join(", ")
                ),
            )),
        }
    }

    /// Checks that every number is usable; the message names the field.
    pub fn validate(&self) -> Result<()> {
        self.fluxgate
            .params
            .validate()
            .map_err(|m| Error::option("params", format!("sensor parameters: {m}")))?;
        let fg = &self.fluxgate;
        let env = &self.environment;
        let tt = &self.turntable;
        let checks: [(&str, f64, bool); 18] = [
            ("fluxgate.range_nt", fg.range_nt, fg.range_nt > 0.0),
            (
                "fluxgate.resolution_nt",
                fg.resolution_nt,
                fg.resolution_nt > 0.0,
            ),
            ("fluxgate.noise_nt", fg.noise_nt, fg.noise_nt >= 0.0),
            (
                "fluxgate.hysteresis_nt",
                fg.hysteresis_nt.iter().cloned().fold(0.0, f64::min),
                fg.hysteresis_nt.iter().all(|h| *h >= 0.0 && h.is_finite()),
            ),
            (
                "fluxgate.offset_tempco_nt_per_k",
                fg.offset_tempco_nt_per_k.iter().sum(),
                fg.offset_tempco_nt_per_k
                    .iter()
                    .all(|c| c.abs() <= MAX_TEMPCO_NT_PER_K),
            ),
            (
                "proton.resolution_nt",
                self.proton.resolution_nt,
                self.proton.resolution_nt > 0.0,
            ),
            (
                "proton.accuracy_nt",
                self.proton.accuracy_nt,
                self.proton.accuracy_nt >= 0.0,
            ),
            (
                "environment.field_nt",
                env.field_nt,
                env.field_nt > 0.0 && env.field_nt <= MAX_FIELD_NT,
            ),
            (
                "environment.inclination_deg",
                env.inclination_deg,
                env.inclination_deg.abs() <= 90.0,
            ),
            (
                "environment.variation_nt",
                env.variation_nt,
                env.variation_nt >= 0.0 && env.variation_nt < env.field_nt,
            ),
            (
                "environment.variation_period_s",
                env.variation_period_s,
                env.variation_period_s > 0.0,
            ),
            (
                "environment.warmup_time_constant_s",
                env.warmup_time_constant_s,
                env.warmup_time_constant_s > 0.0 && env.warmup_k.abs() <= MAX_TEMPERATURE_C,
            ),
            (
                "environment.temperature_fluctuation_k",
                env.temperature_fluctuation_k,
                (0.0..=100.0).contains(&env.temperature_fluctuation_k),
            ),
            (
                "environment.temperature_correlation_s",
                env.temperature_correlation_s,
                env.temperature_correlation_s > 0.0,
            ),
            (
                "turntable.dial_error_deg",
                tt.dial_error_deg,
                tt.dial_error_deg >= 0.0,
            ),
            (
                "turntable.slew_rate_deg_s",
                tt.slew_rate_deg_s,
                tt.slew_rate_deg_s > 0.0,
            ),
            (
                "turntable.random_rate_deg_s",
                tt.random_rate_deg_s,
                tt.random_rate_deg_s > 0.0,
            ),
            (
                "turntable.random_correlation_s",
                tt.random_correlation_s,
                tt.random_correlation_s > 0.0,
            ),
        ];
        for (name, value, ok) in checks {
            if !(ok && value.is_finite()) {
                return Err(Error::option(
                    name,
                    format!("{name} = {} is out of range", shown(value)),
                ));
            }
        }
        Ok(())
    }

    /// Sensor temperature rise above ambient at `t` seconds after power-on, K.
    fn warming(&self, t: f64) -> f64 {
        let e = &self.environment;
        e.warmup_k * (1.0 - (-t / e.warmup_time_constant_s).exp())
    }
}

/// How the turntable moves the sensor (paper §III-B 2 and 3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Strategy {
    /// Horizontal and upright angles stepped by `step_deg` (the paper: 60°,
    /// 6 × 6 = 36 positions); at each position the sensor rests `dwell_s`
    /// seconds (the paper: about one minute). The upright angle is stepped
    /// through a full turn for each horizontal angle, as in the paper.
    Symmetric {
        /// Step of both angles, degrees; must divide 360.
        step_deg: f64,
        /// Time at rest at each position, s.
        dwell_s: f64,
        /// `true`: every 20 Hz sample (moves included, with an empty position
        /// label); `false`: one averaged reading per position, as the paper.
        raw: bool,
    },
    /// Continuous rotation of both stages in random directions, recording
    /// `n` consecutive 20 Hz samples (the paper: 500).
    Random {
        /// Number of samples.
        n: usize,
    },
}

impl Strategy {
    /// The paper's symmetric strategy: 60° steps, one minute per position,
    /// averaged.
    pub const PAPER_SYMMETRIC: Strategy = Strategy::Symmetric {
        step_deg: 60.0,
        dwell_s: 60.0,
        raw: false,
    };
    /// The paper's random strategy: 500 samples.
    pub const PAPER_RANDOM: Strategy = Strategy::Random { n: 500 };

    /// Checks the options.
    pub fn validate(&self) -> Result<()> {
        match *self {
            Strategy::Symmetric {
                step_deg, dwell_s, ..
            } => {
                let steps = 360.0 / step_deg;
                if !(step_deg > 0.0 && step_deg <= 180.0) || (steps - steps.round()).abs() > 1e-9 {
                    return Err(Error::option(
                        "step_deg",
                        format!(
                            "step {}° must divide 360° into at least 2 steps (e.g. 60, 45, 30)",
                            shown(step_deg)
                        ),
                    ));
                }
                if !(dwell_s * SAMPLE_RATE_HZ >= 1.0 && dwell_s.is_finite()) {
                    return Err(Error::option(
                        "dwell_s",
                        format!(
                            "dwell time {} s must hold at least one 20 Hz sample",
                            shown(dwell_s)
                        ),
                    ));
                }
                if steps.round() * steps.round() * dwell_s * SAMPLE_RATE_HZ > 5e7 {
                    return Err(Error::option(
                        "dwell_s",
                        format!(
                            "{}° steps with {} s per position would simulate more than 5e7 samples",
                            shown(step_deg),
                            shown(dwell_s)
                        ),
                    ));
                }
                Ok(())
            }
            Strategy::Random { n } => {
                if n < 2 {
                    return Err(Error::option(
                        "n",
                        format!("the random strategy needs at least 2 samples, got {n}"),
                    ));
                }
                if n > 50_000_000 {
                    return Err(Error::option(
                        "n",
                        format!("{n} samples is more than the simulator's limit of 5e7"),
                    ));
                }
                Ok(())
            }
        }
    }
}

/// A simulated recording: what the logger wrote.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// Time since power-on of each row, s (for averaged rows: the middle of
    /// the averaging window).
    pub t: Vec<f64>,
    /// Position label of each row (symmetric strategy), `None` while moving.
    /// Empty for the random strategy.
    pub position: Vec<Option<usize>>,
    /// Fluxgate readings, nT.
    pub m: Vec<[f64; 3]>,
    /// Proton readings, nT.
    pub f: Vec<f64>,
    /// Decimals the readings are written with.
    pub decimals_m: usize,
    /// Decimals the reference is written with.
    pub decimals_f: usize,
    /// The proton magnetometer's bias drawn for this run, nT.
    pub proton_bias_nt: f64,
    /// Heading of the turntable's zero drawn for this run, degrees.
    pub heading_deg: f64,
    /// Sensor temperature of each row, °C (averaged like the readings),
    /// when recorded with an ambient ramp ([`RecordOptions::ambient_ramp_c`]);
    /// empty otherwise, and then not written.
    pub temperature: Vec<f64>,
}

impl Recording {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// The readings and reference as [`Samples`], with the sensor
    /// temperature as their temperature column (named `T`, unit `degC`, as
    /// in the CSV) when the recording has one.
    pub fn samples(&self) -> Samples {
        let mut s = Samples::new(self.m.clone(), self.f.clone());
        if !self.temperature.is_empty() {
            s.temperature = Some(crate::samples::Column {
                name: "T".into(),
                unit: "degC".into(),
                values: self.temperature.clone(),
            });
        }
        s
    }

    /// Writes the recording as CSV with a header: `t,x,y,z,f`, and for a
    /// position-labelled (raw symmetric) recording `t,position,x,y,z,f`
    /// (position empty while the turntable moves), with a last column `T`
    /// (sensor temperature, °C, 3 decimals) when the recording has
    /// temperatures. Fixed decimals, so the same recording always gives the
    /// same bytes.
    pub fn write_csv<W: std::io::Write>(&self, mut w: W) -> std::io::Result<()> {
        let labelled = !self.position.is_empty();
        let temps = !self.temperature.is_empty();
        let t_col = if temps { ",T" } else { "" };
        if labelled {
            writeln!(w, "t,position,x,y,z,f{t_col}")?;
        } else {
            writeln!(w, "t,x,y,z,f{t_col}")?;
        }
        let (dm, df) = (self.decimals_m, self.decimals_f);
        for k in 0..self.m.len() {
            write!(w, "{:.2},", self.t[k])?;
            if labelled {
                if let Some(p) = self.position[k] {
                    write!(w, "{p}")?;
                }
                write!(w, ",")?;
            }
            let [x, y, z] = self.m[k];
            write!(w, "{x:.dm$},{y:.dm$},{z:.dm$},{:.df$}", self.f[k])?;
            if temps {
                write!(w, ",{:.3}", self.temperature[k])?;
            }
            writeln!(w)?;
        }
        Ok(())
    }

    /// [`Recording::write_csv`] into a string.
    pub fn to_csv_string(&self) -> String {
        let mut buf = Vec::new();
        self.write_csv(&mut buf).expect("writing to memory");
        String::from_utf8(buf).expect("CSV is ASCII")
    }
}

/// Decimals needed to print multiples of `step` exactly (for steps like 1,
/// 0.1, 0.01).
fn decimals_for(step: f64) -> usize {
    let mut d = 0;
    while d < 9
        && ((step * 10f64.powi(d as i32)).round() - step * 10f64.powi(d as i32)).abs() > 1e-9
    {
        d += 1;
    }
    d
}

/// Rounds `x` to a multiple of `step`.
fn quantise(x: f64, step: f64) -> f64 {
    (x / step).round() * step
}

/// The state of a run: the sensor's hysteresis memory, time, noise source.
struct Run<'a> {
    bench: &'a Bench,
    rng: SeededRng,
    noise: Normal<f64>,
    /// Play-operator outputs (hysteresis memory), one per axis.
    play: [f64; 3],
    /// Earth's field in the lab frame (x north of the turntable's zero, z up).
    b_lab: [f64; 3],
    /// Phase of the slow field variation, radians.
    variation_phase: f64,
    proton_bias: f64,
    heading: f64,
    /// Current time since power-on, s.
    t: f64,
    /// Current temperature fluctuation (an Ornstein–Uhlenbeck process), K.
    temperature: f64,
    /// The ambient ramp `(start °C, end °C, t0 s, t1 s)` of
    /// [`RecordOptions::ambient_ramp_c`].
    ambient: Option<(f64, f64, f64, f64)>,
    /// Sensor temperature of the last sample, °C (with `ambient`).
    last_temperature: f64,
}

/// `Rz(a)ᵀ v`.
fn rotate_z_t(a: f64, v: [f64; 3]) -> [f64; 3] {
    let (s, c) = a.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]
}

/// `Rx(a)ᵀ v`.
fn rotate_x_t(a: f64, v: [f64; 3]) -> [f64; 3] {
    let (s, c) = a.sin_cos();
    [v[0], c * v[1] + s * v[2], -s * v[1] + c * v[2]]
}

impl<'a> Run<'a> {
    fn new(bench: &'a Bench, seed: u64) -> Result<Run<'a>> {
        bench.validate()?;
        let mut rng = rng(seed);
        let env = &bench.environment;
        let inc = env.inclination_deg.to_radians();
        let heading = rng.random_range(0.0..360.0);
        let proton_bias = if bench.proton.accuracy_nt > 0.0 {
            rng.random_range(-bench.proton.accuracy_nt..=bench.proton.accuracy_nt)
        } else {
            0.0
        };
        let variation_phase = rng.random_range(0.0..std::f64::consts::TAU);
        let temperature0: f64 = StandardNormal.sample(&mut rng);
        let noise = Normal::new(0.0, bench.fluxgate.noise_nt)
            .map_err(|e| Error::option("noise_nt", format!("{e}")))?;
        Ok(Run {
            bench,
            rng,
            noise,
            play: [f64::NAN; 3],
            b_lab: [inc.cos(), 0.0, -inc.sin()],
            variation_phase,
            proton_bias,
            heading,
            t: 0.0,
            temperature: env.temperature_fluctuation_k * temperature0,
            ambient: None,
            last_temperature: f64::NAN,
        })
    }

    /// Magnitude of the Earth's field at the current time, nT.
    fn field(&self) -> f64 {
        let env = &self.bench.environment;
        env.field_nt
            + env.variation_nt
                * (std::f64::consts::TAU * self.t / env.variation_period_s + self.variation_phase)
                    .sin()
    }

    /// The field in the sensor frame for turntable angles `h`, `v` (degrees).
    fn sensor_field(&self, h: f64, v: f64) -> [f64; 3] {
        let f = self.field();
        let b = self.b_lab.map(|x| x * f);
        rotate_x_t(
            v.to_radians(),
            rotate_z_t((h + self.heading).to_radians(), b),
        )
    }

    /// One 20 Hz sample at turntable angles `h`, `v`: the fluxgate reading
    /// (unquantised when `quantised` is false is never used: always
    /// quantised) and the proton reading. Advances time by one sample.
    fn sample(&mut self, h: f64, v: f64) -> Result<([f64; 3], f64)> {
        let fg = &self.bench.fluxgate;
        let b = self.sensor_field(h, v);
        let ideal = fg.params.invert(b).ok_or_else(|| {
            Error::option(
"params", format!(
                "the sensor parameters cannot produce the field ({:.0}, {:.0}, {:.0}) nT: a scale factor changes sign within the range",
                b[0], b[1], b[2]
            ))
        })?;
        // The sensor's rise above ambient (warm-up and fluctuation), and its
        // temperature relative to the drift's reference: without a ramp the
        // ambient is the reference. Summed in this order so that a run whose
        // ramp starts at the reference drifts exactly as before.
        let warm = self.bench.warming(self.t) + self.temperature;
        let mut above_reference = warm;
        if let Some((start, end, t0, t1)) = self.ambient {
            let x = if t1 > t0 {
                ((self.t - t0) / (t1 - t0)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let ramp = (end - start) * x;
            above_reference = warm + ((start - DRIFT_REFERENCE_C) + ramp);
            self.last_temperature = start + (warm + ramp);
        }
        let mut m = [0.0; 3];
        for i in 0..3 {
            let w = fg.hysteresis_nt[i];
            let p = if self.play[i].is_nan() {
                ideal[i]
                    + if w > 0.0 {
                        self.rng.random_range(-w..=w)
                    } else {
                        0.0
                    }
            } else {
                self.play[i].clamp(ideal[i] - w, ideal[i] + w)
            };
            self.play[i] = p;
            let drift = fg.offset_tempco_nt_per_k[i] * above_reference;
            let x = p + drift + self.noise.sample(&mut self.rng);
            m[i] = quantise(x.clamp(-fg.range_nt, fg.range_nt), fg.resolution_nt);
        }
        let f = quantise(
            self.field() + self.proton_bias,
            self.bench.proton.resolution_nt,
        );
        self.t += 1.0 / SAMPLE_RATE_HZ;
        let env = &self.bench.environment;
        let a = (-1.0 / SAMPLE_RATE_HZ / env.temperature_correlation_s).exp();
        let z: f64 = StandardNormal.sample(&mut self.rng);
        self.temperature =
            a * self.temperature + env.temperature_fluctuation_k * (1.0 - a * a).sqrt() * z;
        Ok((m, f))
    }
}

/// How [`record`] runs the bench: the turntable strategy and, optionally,
/// an ambient temperature ramp.
///
/// ```
/// use fluxcal::sim::simulate::{RecordOptions, Strategy};
///
/// let plain = RecordOptions::new(Strategy::PAPER_RANDOM);
/// assert_eq!(plain.ambient_ramp_c, None);
/// let warm = RecordOptions { ambient_ramp_c: Some([20.0, 40.0]), ..plain };
/// assert_eq!(warm.strategy, Strategy::PAPER_RANDOM);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordOptions {
    /// How the turntable moves the sensor.
    pub strategy: Strategy,
    /// The ambient temperature ramping linearly from `[0]` to `[1]` °C
    /// between the first and the last recorded row (a thermal ramp during
    /// the rotation), and the sensor temperature recorded
    /// ([`Recording::temperature`], CSV column `T`): the ambient plus the
    /// profile's warm-up and fluctuation, `T(t) = start + ramp(t) + ΔT(t)`.
    /// The offsets drift by the profile's `offset_tempco_nt_per_k` times
    /// `T(t) -` [`DRIFT_REFERENCE_C`] (20 °C; without a ramp the ambient is
    /// that reference, so the drift follows the warm-up and fluctuation
    /// alone), so a drift fit has a drift to find (15, −12, 18 nT/K for
    /// `mag3300`), and runs over different ranges drift alike at the same
    /// temperature. The random draws are those of the same
    /// seed without a ramp (the temperature does not draw), so only the
    /// drift and the column differ. `None`: no ramp, no column.
    pub ambient_ramp_c: Option<[f64; 2]>,
}

impl RecordOptions {
    /// `strategy` without an ambient ramp.
    pub fn new(strategy: Strategy) -> Self {
        RecordOptions {
            strategy,
            ambient_ramp_c: None,
        }
    }
}

/// Simulates one run on `bench` as `options` say. The same bench, options
/// and seed always give the same recording.
///
/// ```
/// use fluxcal::sim::simulate::{record, Bench, RecordOptions, Strategy};
/// use fluxcal::{calibrate, CalibrateOptions, ModelChoice, ModelSpec};
///
/// // The paper's random strategy: 500 samples of continuous rotation.
/// let run = record(&Bench::mag3300(), &RecordOptions::new(Strategy::PAPER_RANDOM), 7)?;
/// assert_eq!(run.len(), 500);
/// let options = CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR));
/// let cal = calibrate(&run.samples(), &options)?;
/// assert!(cal.report.rms_after < cal.report.rms_before);
///
/// // The same run with the ambient ramping from 20 to 40 °C: the same
/// // draws and times, a temperature per row.
/// let ramp = RecordOptions { ambient_ramp_c: Some([20.0, 40.0]), ..RecordOptions::new(Strategy::PAPER_RANDOM) };
/// let warm = record(&Bench::mag3300(), &ramp, 7)?;
/// assert_eq!((warm.t.clone(), warm.temperature.len()), (run.t, 500));
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn record(bench: &Bench, options: &RecordOptions, seed: u64) -> Result<Recording> {
    let strategy = &options.strategy;
    let Some(ambient_c) = options.ambient_ramp_c else {
        return record_in(bench, strategy, seed, None);
    };
    if !ambient_c
        .iter()
        .all(|v| (ABSOLUTE_ZERO_C..=MAX_TEMPERATURE_C).contains(v))
    {
        return Err(Error::option(
            "ambient_ramp_c",
            format!(
                "the ambient temperature range {} to {} °C must be finite numbers between {ABSOLUTE_ZERO_C} and {MAX_TEMPERATURE_C} °C",
                shown(ambient_c[0]),
                shown(ambient_c[1])
            ),
        ));
    }
    // The times of the first and last rows: the same draws without the
    // ramp give the same rows at the same times.
    let dry = record_in(bench, strategy, seed, None)?;
    let (t0, t1) = match (dry.t.first(), dry.t.last()) {
        (Some(a), Some(b)) => (*a, *b),
        _ => (0.0, 0.0),
    };
    record_in(
        bench,
        strategy,
        seed,
        Some((ambient_c[0], ambient_c[1], t0, t1)),
    )
}

fn record_in(
    bench: &Bench,
    strategy: &Strategy,
    seed: u64,
    ambient: Option<(f64, f64, f64, f64)>,
) -> Result<Recording> {
    strategy.validate()?;
    let mut run = Run::new(bench, seed)?;
    run.ambient = ambient;
    let fg = &bench.fluxgate;
    let mut out = Recording {
        decimals_m: decimals_for(fg.resolution_nt),
        decimals_f: decimals_for(bench.proton.resolution_nt),
        proton_bias_nt: run.proton_bias,
        heading_deg: run.heading,
        ..Recording::default()
    };
    match *strategy {
        Strategy::Symmetric {
            step_deg,
            dwell_s,
            raw,
        } => symmetric(&mut run, &mut out, step_deg, dwell_s, raw)?,
        Strategy::Random { n } => random(&mut run, &mut out, n)?,
    }
    check_finite(
        [
            ("readings", out.m.as_flattened()),
            ("reference", &out.f[..]),
            ("temperature", &out.temperature[..]),
        ]
        .into_iter(),
    )?;
    Ok(out)
}

fn symmetric(run: &mut Run, out: &mut Recording, step: f64, dwell_s: f64, raw: bool) -> Result<()> {
    let steps = (360.0 / step).round() as usize;
    let dwell = ((dwell_s * SAMPLE_RATE_HZ).round() as usize).max(1);
    let tt = run.bench.turntable;
    let dial = Normal::new(0.0, tt.dial_error_deg)
        .map_err(|e| Error::option("dial_error_deg", format!("{e}")))?;
    if !raw {
        // Averaged readings carry three more decimals than one sample.
        out.decimals_m += 3;
        out.decimals_f += 3;
    }
    // The upright angle only ever increases (0, 60, ..., 300, 360 ≡ 0), as
    // in the paper; `v` is kept unwrapped.
    let (mut h, mut v) = (0.0, 0.0);
    let per_sample = tt.slew_rate_deg_s / SAMPLE_RATE_HZ;
    for ih in 0..steps {
        for iv in 0..steps {
            let position = ih * steps + iv;
            // Move to the nominal angles plus the dial error of this setting.
            let target_v = (ih * steps + iv) as f64 * step + dial.sample(&mut run.rng);
            let target_h = ih as f64 * step + dial.sample(&mut run.rng);
            for (from, to, is_h) in [(v, target_v, false), (h, target_h, true)] {
                let n = ((to - from).abs() / per_sample).ceil() as usize;
                for s in 1..=n {
                    let a = from + (to - from) * s as f64 / n as f64;
                    let (hh, vv) = if is_h { (a, target_v) } else { (h, a) };
                    let t = run.t;
                    let (m, f) = run.sample(hh, vv)?;
                    if raw {
                        push(out, t, Some(None), m, f);
                        push_temperature(run, out, run.last_temperature);
                    }
                }
            }
            h = target_h;
            v = target_v;
            // Rest and record.
            let t0 = run.t;
            let mut sum = [0.0; 4];
            let mut temp_sum = 0.0;
            for _ in 0..dwell {
                let t = run.t;
                let (m, f) = run.sample(h, v)?;
                if raw {
                    push(out, t, Some(Some(position)), m, f);
                    push_temperature(run, out, run.last_temperature);
                }
                for i in 0..3 {
                    sum[i] += m[i];
                }
                sum[3] += f;
                temp_sum += run.last_temperature;
            }
            if !raw {
                let n = dwell as f64;
                let t_mid = t0 + (dwell - 1) as f64 / SAMPLE_RATE_HZ / 2.0;
                push(
                    out,
                    t_mid,
                    None,
                    [sum[0] / n, sum[1] / n, sum[2] / n],
                    sum[3] / n,
                );
                push_temperature(run, out, temp_sum / n);
            }
        }
    }
    Ok(())
}

/// Appends a row's sensor temperature when the run records it.
fn push_temperature(run: &Run, out: &mut Recording, temperature: f64) {
    if run.ambient.is_some() {
        out.temperature.push(temperature);
    }
}

fn push(out: &mut Recording, t: f64, position: Option<Option<usize>>, m: [f64; 3], f: f64) {
    out.t.push(t);
    if let Some(p) = position {
        out.position.push(p);
    }
    out.m.push(m);
    out.f.push(f);
}

fn random(run: &mut Run, out: &mut Recording, n: usize) -> Result<()> {
    let tt = run.bench.turntable;
    let dt = 1.0 / SAMPLE_RATE_HZ;
    // Each stage turns at a speed drawn uniformly in 0.5–1.5 × the nominal
    // rate; its direction reverses at random (Poisson, mean interval
    // `random_correlation_s`), when a new speed is drawn. The actual rate
    // follows that target with a 0.5 s lag, so the motion is smooth.
    let flip_p = dt / tt.random_correlation_s;
    let lag = 1.0 - (-dt / 0.5f64).exp();
    let mut angle = [
        run.rng.random_range(0.0..360.0),
        run.rng.random_range(0.0..360.0),
    ];
    let mut target = [0.0f64; 2];
    for tg in &mut target {
        let sign = if run.rng.random::<bool>() { 1.0 } else { -1.0 };
        *tg = sign * tt.random_rate_deg_s * run.rng.random_range(0.5..1.5);
    }
    let mut rate = target;
    // A lead-in of 5 s, not recorded, so the hysteresis memory reflects the
    // motion when recording starts.
    let lead_in = (5.0 * SAMPLE_RATE_HZ) as usize;
    for k in 0..lead_in + n {
        let t = run.t;
        let (m, f) = run.sample(angle[0], angle[1])?;
        if k >= lead_in {
            push(out, t, None, m, f);
            push_temperature(run, out, run.last_temperature);
        }
        for s in 0..2 {
            if run.rng.random::<f64>() < flip_p {
                target[s] =
                    -target[s].signum() * tt.random_rate_deg_s * run.rng.random_range(0.5..1.5);
            }
            rate[s] += (target[s] - rate[s]) * lag;
            angle[s] = (angle[s] + rate[s] * dt).rem_euclid(360.0);
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// A coil facility: the sensor fixed, the field stepped by the coils.
// ---------------------------------------------------------------------------

/// The thermal segment of a coil run: a test at the end of the run during
/// which the sensor warms and its offsets drift.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thermal {
    /// Rows of the segment as a fraction of the whole run (the grid's rows
    /// are `1 - fraction` of it).
    pub fraction: f64,
    /// Warming over the segment, K (linear ramp from
    /// [`CoilOptions::temperature_c`]).
    pub rise_k: f64,
    /// Change of each axis's offset per kelvin of sensor temperature above
    /// [`DRIFT_REFERENCE_C`], nT/K (in the grid's rows too when
    /// [`CoilOptions::temperature_c`] is not the reference).
    pub offset_tempco_nt_per_k: [f64; 3],
    /// `Some(F)`: the segment holds one field of magnitude `F` nT along
    /// [`Thermal::direction`] (a thermal test in a chamber), so the
    /// temperature varies only at that one field; `None`: it steps through
    /// the grid again.
    pub field_nt: Option<f64>,
    /// Direction of the held field in the coil (and sensor) frame, any
    /// length, e.g. `[1, 0, 0]` for along x; `None`: the run's first grid
    /// direction. Only with [`Thermal::field_nt`].
    #[serde(default)]
    pub direction: Option<[f64; 3]>,
}

impl Default for Thermal {
    /// A fifth of the rows, 30 K of warming, offsets drifting by tens of
    /// nT/K (an AMR sensor's order of size).
    fn default() -> Self {
        Thermal {
            fraction: 0.2,
            rise_k: 30.0,
            offset_tempco_nt_per_k: [40.0, -30.0, 25.0],
            field_nt: None,
            direction: None,
        }
    }
}

/// Options of [`record_coil`]: a coil facility (Helmholtz or Braunbek
/// coils) stepping the field through `directions × magnitudes` fields while
/// the sensor stays fixed, with a reference vector magnetometer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoilOptions {
    /// Field directions `N`, spread evenly over the sphere (a Fibonacci
    /// lattice turned by a rotation drawn from the seed).
    pub directions: usize,
    /// Field magnitudes `M`, evenly spaced from `min_field_nt` to
    /// `max_field_nt` (only `max_field_nt` when 1).
    pub magnitudes: usize,
    /// Smallest magnitude, nT.
    pub min_field_nt: f64,
    /// Largest magnitude, nT (±65 µT: the range of a typical facility).
    pub max_field_nt: f64,
    /// Time at each step, s (one row per step).
    pub dwell_s: f64,
    /// White noise of the sensor under calibration, nT per axis.
    pub noise_nt: f64,
    /// White noise of the reference vector magnetometer, nT per component.
    pub reference_noise_nt: f64,
    /// Misalignment of the reference's frame to the coil (and sensor)
    /// frame: rotations about x, y, z, degrees.
    pub reference_misalignment_deg: [f64; 3],
    /// Sensor temperature outside the thermal segment, °C.
    pub temperature_c: f64,
    /// The optional thermal segment.
    pub thermal: Option<Thermal>,
}

impl Default for CoilOptions {
    /// 50 directions × 13 magnitudes (5 to 65 µT in 5 µT steps), 1 nT
    /// sensor noise, 0.1 nT reference noise, a few hundredths of a degree
    /// of reference misalignment, no thermal segment.
    fn default() -> Self {
        CoilOptions {
            directions: 50,
            magnitudes: 13,
            min_field_nt: 5_000.0,
            max_field_nt: 65_000.0,
            dwell_s: 1.0,
            noise_nt: 1.0,
            reference_noise_nt: 0.1,
            reference_misalignment_deg: [0.05, -0.03, 0.04],
            temperature_c: 20.0,
            thermal: None,
        }
    }
}

impl CoilOptions {
    /// Checks the options: counts and sizes the simulator can hold, and
    /// ranges that keep every simulated value finite (fields and noise up
    /// to [`MAX_FIELD_NT`], temperatures from absolute zero to
    /// [`MAX_TEMPERATURE_C`], tempcos up to [`MAX_TEMPCO_NT_PER_K`]). The
    /// error names the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, m: String| Err(Error::option(field, m));
        if self.directions < 1 || self.magnitudes < 1 {
            return bad(
                if self.directions < 1 {
                    "directions"
                } else {
                    "magnitudes"
                },
                format!(
                    "a coil run needs at least one direction and one magnitude, got {} and {}",
                    self.directions, self.magnitudes
                ),
            );
        }
        let grid = self.directions.saturating_mul(self.magnitudes);
        if grid > MAX_ROWS {
            return bad(
                "directions",
                format!(
                    "{} directions × {} magnitudes is more than the simulator's limit of 5e7 rows",
                    self.directions, self.magnitudes
                ),
            );
        }
        if !(self.min_field_nt > 0.0 && self.min_field_nt <= MAX_FIELD_NT) {
            return bad(
                "min_field_nt",
                format!(
                    "the smallest field magnitude must be above 0 and at most {} nT, got {} nT",
                    shown(MAX_FIELD_NT),
                    shown(self.min_field_nt)
                ),
            );
        }
        if !(self.max_field_nt >= self.min_field_nt && self.max_field_nt <= MAX_FIELD_NT) {
            return bad(
                "max_field_nt",
                format!(
                    "the largest field magnitude must lie between the smallest ({} nT) and {} nT, got {} nT",
                    shown(self.min_field_nt),
                    shown(MAX_FIELD_NT),
                    shown(self.max_field_nt)
                ),
            );
        }
        for (field, what, v, max, unit) in [
            ("coil_dwell_s", "dwell time", self.dwell_s, MAX_DWELL_S, "s"),
            (
                "noise_nt",
                "sensor noise",
                self.noise_nt,
                MAX_FIELD_NT,
                "nT",
            ),
            (
                "reference_noise_nt",
                "reference noise",
                self.reference_noise_nt,
                MAX_FIELD_NT,
                "nT",
            ),
        ] {
            if !(v >= 0.0 && v <= max) {
                return bad(
                    field,
                    format!(
                        "the {what} must be between 0 and {} {unit}, got {} {unit}",
                        shown(max),
                        shown(v)
                    ),
                );
            }
        }
        if let Some(a) = self
            .reference_misalignment_deg
            .iter()
            .find(|a| !(a.abs() <= 180.0))
        {
            return bad(
                "reference_misalignment_deg",
                format!(
                    "the reference's misalignment angles must lie within ±180°, got {}°",
                    shown(*a)
                ),
            );
        }
        check_temperature(
            "temperature_c",
            "the sensor temperature",
            self.temperature_c,
        )?;
        let Some(th) = &self.thermal else {
            return Ok(());
        };
        if !(th.fraction > 0.0 && th.fraction < 1.0) {
            return bad(
                "thermal.fraction",
                format!(
                    "the thermal segment's fraction of the rows must be between 0 and 1 (both excluded), got {}",
                    shown(th.fraction)
                ),
            );
        }
        let rows = grid as f64 / (1.0 - th.fraction);
        if rows > MAX_ROWS as f64 {
            return bad(
                "thermal.fraction",
                format!(
                    "{grid} grid rows with a thermal fraction of {} make {} rows, more than the simulator's limit of 5e7",
                    shown(th.fraction),
                    shown(rows.round())
                ),
            );
        }
        let end = self.temperature_c + th.rise_k;
        if !(th.rise_k.is_finite() && (ABSOLUTE_ZERO_C..=MAX_TEMPERATURE_C).contains(&end)) {
            return bad(
                "thermal.rise_k",
                format!(
                    "a thermal rise of {} K takes the sensor from {} °C to {} °C, outside {ABSOLUTE_ZERO_C} to {MAX_TEMPERATURE_C} °C",
                    shown(th.rise_k),
                    shown(self.temperature_c),
                    shown(end)
                ),
            );
        }
        check_tempco("thermal.offset_tempco_nt_per_k", th.offset_tempco_nt_per_k)?;
        if let Some(f) = th.field_nt {
            if !(f >= 0.0 && f <= MAX_FIELD_NT) {
                return bad(
                    "thermal.field_nt",
                    format!(
                        "the thermal segment's field must be between 0 and {} nT, got {} nT",
                        shown(MAX_FIELD_NT),
                        shown(f)
                    ),
                );
            }
        }
        if let Some(u) = th.direction {
            if th.field_nt.is_none() {
                return bad(
                    "thermal.direction",
                    "a direction of the thermal segment's field needs its magnitude (field_nt): without it the segment steps through the grid".into(),
                );
            }
            let n = crate::model::norm(u);
            if !(n.is_finite() && n > 0.0) {
                return bad(
                    "thermal.direction",
                    format!(
                        "the direction of the thermal segment's field must be a finite, non-zero vector, got ({}, {}, {})",
                        shown(u[0]),
                        shown(u[1]),
                        shown(u[2])
                    ),
                );
            }
        }
        Ok(())
    }
}

/// A simulated coil-facility run: what the logger wrote, and the truth of
/// the reference's alignment.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CoilRecording {
    /// Time of each row, s.
    pub t: Vec<f64>,
    /// Readings of the sensor under calibration, nT.
    pub m: Vec<[f64; 3]>,
    /// Field magnitude from the reference, `|b_ref|`, nT.
    pub f: Vec<f64>,
    /// Field vector from the reference, in the reference's frame, nT.
    pub b_ref: Vec<[f64; 3]>,
    /// Sensor temperature, °C.
    pub temperature: Vec<f64>,
    /// Rows of the thermal segment (the last ones); 0 without one.
    pub thermal_rows: usize,
    /// The rotation `R` from the sensor's orthogonalised frame (the frame of
    /// `B` in eq. 2) to the reference's frame, row-major: `b_ref = R B`.
    pub alignment: [[f64; 3]; 3],
}

impl CoilRecording {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// The readings and reference magnitudes as [`Samples`].
    pub fn samples(&self) -> Samples {
        Samples::new(self.m.clone(), self.f.clone())
    }

    /// Writes the run as CSV: `t,x,y,z,f,bx,by,bz,T` with fixed decimals (nT
    /// to 1e-3, °C to 1e-3), so the same run always gives the same bytes.
    pub fn write_csv<W: std::io::Write>(&self, mut w: W) -> std::io::Result<()> {
        writeln!(w, "t,x,y,z,f,bx,by,bz,T")?;
        for k in 0..self.m.len() {
            let [x, y, z] = self.m[k];
            let [bx, by, bz] = self.b_ref[k];
            writeln!(
                w,
                "{:.2},{x:.3},{y:.3},{z:.3},{:.3},{bx:.3},{by:.3},{bz:.3},{:.3}",
                self.t[k], self.f[k], self.temperature[k]
            )?;
        }
        Ok(())
    }

    /// [`CoilRecording::write_csv`] into a string.
    pub fn to_csv_string(&self) -> String {
        let mut buf = Vec::new();
        self.write_csv(&mut buf).expect("writing to memory");
        String::from_utf8(buf).expect("CSV is ASCII")
    }
}

pub use crate::numeric::fibonacci_directions;

/// The rotation `Rz(c) Ry(b) Rx(a)` (radians), row-major.
fn rotation_xyz([a, b, c]: [f64; 3]) -> [[f64; 3]; 3] {
    let (sa, ca) = a.sin_cos();
    let (sb, cb) = b.sin_cos();
    let (sc, cc) = c.sin_cos();
    [
        [cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa],
        [sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa],
        [-sb, cb * sa, cb * ca],
    ]
}

fn mat_vec(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    r.map(|row| row[0] * v[0] + row[1] * v[1] + row[2] * v[2])
}

/// Simulates a coil-facility run of a sensor with parameters `sensor`
/// (paper eq. 7, nT).
///
/// The sensor is fixed in the coils with its orthogonalised frame along the
/// coil axes. The coils step the field `b` through the
/// [`CoilOptions::directions`] directions (the [`fibonacci_directions`]
/// turned by a rotation drawn from `seed`) and, for each direction, through
/// the [`CoilOptions::magnitudes`] magnitudes; one row per step. The sensor
/// reads `m = B⁻¹(b) + e(T) + noise` (the inverse of eq. 7, offsets
/// drifting by the thermal tempco in the thermal segment); the reference
/// vector magnetometer, misaligned by the rotation `R` of
/// [`CoilOptions::reference_misalignment_deg`], reads
/// `b_ref = R b + noise` and gives `f = |b_ref|`. The thermal segment, when
/// asked for, is appended: it steps through the grid again (every
/// `p`-th step, `p` coprime with the grid's size, so it visits directions
/// and magnitudes alike), or holds one field ([`Thermal::field_nt`] along
/// [`Thermal::direction`]), while the temperature ramps linearly by
/// [`Thermal::rise_k`]. The offsets drift by the tempco times the sensor's
/// temperature above [`DRIFT_REFERENCE_C`]. The same options and seed give
/// the same run.
///
/// ```
/// use fluxcal::sim::simulate::{mag3300_params, record_coil, CoilOptions};
///
/// let run = record_coil(&mag3300_params(), &CoilOptions::default(), 7)?;
/// assert_eq!(run.m.len(), run.f.len());
/// assert_eq!(run.b_ref.len(), run.m.len());
/// let again = record_coil(&mag3300_params(), &CoilOptions::default(), 7)?;
/// assert_eq!(run.m, again.m);
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn record_coil(sensor: &Params, options: &CoilOptions, seed: u64) -> Result<CoilRecording> {
    options.validate()?;
    sensor
        .validate()
        .map_err(|e| Error::option("params", format!("sensor parameters: {e}")))?;
    let mut rng = rng(seed);
    let turn = [0; 3].map(|_| rng.random_range(0.0..std::f64::consts::TAU));
    let turn = rotation_xyz(turn);
    let dirs: Vec<[f64; 3]> = fibonacci_directions(options.directions)
        .into_iter()
        .map(|u| mat_vec(&turn, u))
        .collect();
    let mags: Vec<f64> = (0..options.magnitudes)
        .map(|j| {
            if options.magnitudes == 1 {
                options.max_field_nt
            } else {
                options.min_field_nt
                    + (options.max_field_nt - options.min_field_nt) * j as f64
                        / (options.magnitudes - 1) as f64
            }
        })
        .collect();
    let grid: Vec<[f64; 3]> = dirs
        .iter()
        .flat_map(|u| mags.iter().map(move |&f| u.map(|x| x * f)))
        .collect();
    let thermal_rows = options.thermal.map_or(0, |th| {
        (grid.len() as f64 * th.fraction / (1.0 - th.fraction)).round() as usize
    });
    let stride = (1..)
        .map(|p: usize| p + grid.len() / 7)
        .find(|p| gcd(*p, grid.len()) == 1)
        .expect("some stride is coprime");
    let alignment = rotation_xyz(options.reference_misalignment_deg.map(f64::to_radians));
    let noise =
        Normal::new(0.0, options.noise_nt).map_err(|e| Error::option("noise_nt", e.to_string()))?;
    let ref_noise = Normal::new(0.0, options.reference_noise_nt)
        .map_err(|e| Error::option("reference_noise_nt", e.to_string()))?;
    let mut out = CoilRecording {
        thermal_rows,
        alignment,
        ..CoilRecording::default()
    };
    // The offsets drift with the sensor's absolute temperature (relative to
    // DRIFT_REFERENCE_C), so the grid rows of a run at another temperature
    // drift too; `0 + dt` keeps runs at the reference exactly as before.
    let tempco = options
        .thermal
        .map_or([0.0; 3], |th| th.offset_tempco_nt_per_k);
    let base = options.temperature_c - DRIFT_REFERENCE_C;
    let held = match options.thermal.and_then(|th| th.direction) {
        Some(u) => {
            let n = crate::model::norm(u);
            u.map(|x| x / n)
        }
        None => dirs[0],
    };
    for k in 0..grid.len() + thermal_rows {
        let (b, temperature, drift) = if k < grid.len() {
            (grid[k], options.temperature_c, tempco.map(|c| c * base))
        } else {
            let th = options.thermal.expect("thermal rows only with a segment");
            let j = k - grid.len();
            let dt = th.rise_k * (j + 1) as f64 / thermal_rows as f64;
            // A fixed field along the asked-for direction or the first one
            // (a thermal test in a chamber), or the grid stepped again.
            let b = match th.field_nt {
                Some(f) => held.map(|x| x * f),
                None => grid[(j * stride) % grid.len()],
            };
            (
                b,
                options.temperature_c + dt,
                tempco.map(|c| c * (base + dt)),
            )
        };
        let ideal = sensor.invert(b).ok_or_else(|| {
            Error::option("params", format!(
                "the sensor parameters cannot produce the field ({:.0}, {:.0}, {:.0}) nT: a scale factor changes sign within the range",
                b[0], b[1], b[2]
            ))
        })?;
        let m = [0, 1, 2].map(|i| ideal[i] + drift[i] + noise.sample(&mut rng));
        let b_ref = mat_vec(&alignment, b).map(|x| x + ref_noise.sample(&mut rng));
        out.t.push(k as f64 * options.dwell_s);
        out.m.push(m);
        out.f.push(crate::model::norm(b_ref));
        out.b_ref.push(b_ref);
        out.temperature.push(temperature);
    }
    check_finite(
        [
            ("readings", out.m.as_flattened()),
            ("reference", &out.f[..]),
            ("reference vector", out.b_ref.as_flattened()),
            ("temperature", &out.temperature[..]),
        ]
        .into_iter(),
    )?;
    Ok(out)
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

#[cfg(test)]
mod coil_tests {
    use super::*;
    use crate::model::norm;

    /// The grid's rows are the `N × M` fields; the thermal segment is the
    /// asked-for fraction, warms, drifts the offsets; the reference is the
    /// field turned by the misalignment; the same seed gives the same bytes.
    #[test]
    fn coil_run_has_the_grid_the_reference_and_the_thermal_segment() {
        let sensor = Params::identity();
        let options = CoilOptions {
            directions: 20,
            magnitudes: 4,
            noise_nt: 0.0,
            reference_noise_nt: 0.0,
            thermal: Some(Thermal::default()),
            ..CoilOptions::default()
        };
        let run = record_coil(&sensor, &options, 3).unwrap();
        assert_eq!(run.len(), 100);
        assert_eq!(run.thermal_rows, 20);
        let mut mags: Vec<f64> = run.f[..80]
            .iter()
            .map(|f| (f / 5.0).round() * 5.0)
            .collect();
        mags.sort_by(f64::total_cmp);
        mags.dedup();
        assert_eq!(mags, [5_000.0, 25_000.0, 45_000.0, 65_000.0]);
        for k in 0..80 {
            assert_eq!(run.temperature[k], 20.0);
            // Identity sensor, no noise: the reading is the field, and the
            // reference is it turned by R.
            let rb = mat_vec(&run.alignment, run.m[k]);
            assert!(norm([0, 1, 2].map(|i| rb[i] - run.b_ref[k][i])) < 1e-9);
            assert!((norm(run.m[k]) - run.f[k]).abs() < 1e-9);
        }
        // The misalignment is the small rotation asked for: R's angle.
        let tr = run.alignment[0][0] + run.alignment[1][1] + run.alignment[2][2];
        let angle = ((tr - 1.0) / 2.0).acos().to_degrees();
        assert!(angle > 0.05 && angle < 0.08, "{angle}");
        // In the thermal segment the readings drift with T.
        let last = run.len() - 1;
        assert!((run.temperature[last] - 50.0).abs() < 1e-12);
        let rb = mat_vec(&run.alignment, run.m[last]);
        let d: Vec<f64> = (0..3).map(|i| rb[i] - run.b_ref[last][i]).collect();
        assert!(norm([d[0], d[1], d[2]]) > 1_000.0, "{d:?}");
        let csv = run.to_csv_string();
        assert!(csv.starts_with("t,x,y,z,f,bx,by,bz,T\n"));
        assert_eq!(csv.lines().count(), 101);
        assert_eq!(
            csv,
            record_coil(&sensor, &options, 3).unwrap().to_csv_string()
        );
        assert_ne!(
            csv,
            record_coil(&sensor, &options, 4).unwrap().to_csv_string()
        );
    }

    /// A thermal test at one orientation: the segment holds 44 µT along x
    /// while the temperature ramps, and the grid stays at 20 °C.
    #[test]
    fn thermal_segment_holds_one_field_along_the_asked_for_direction() {
        let options = CoilOptions {
            directions: 20,
            magnitudes: 4,
            reference_misalignment_deg: [0.0; 3],
            thermal: Some(Thermal {
                field_nt: Some(44_000.0),
                direction: Some([2.0, 0.0, 0.0]),
                ..Thermal::default()
            }),
            ..CoilOptions::default()
        };
        let run = record_coil(&Params::identity(), &options, 3).unwrap();
        assert_eq!(run.thermal_rows, 20);
        for k in 0..run.len() {
            let b = run.b_ref[k];
            if k < 80 {
                assert_eq!(run.temperature[k], 20.0);
            } else {
                assert!(run.temperature[k] > 20.0);
                assert!((b[0] - 44_000.0).abs() < 1.0 && b[1].abs() < 1.0 && b[2].abs() < 1.0);
            }
        }
    }

    /// Every option is refused, naming its field, where it would make the
    /// run overflow or leave the physical range.
    #[test]
    fn coil_options_out_of_range_name_their_field() {
        let th = Thermal::default();
        let with = |t: Thermal| CoilOptions {
            thermal: Some(t),
            ..CoilOptions::default()
        };
        let cases: Vec<(CoilOptions, &str)> = vec![
            (
                CoilOptions {
                    max_field_nt: 1e308,
                    ..CoilOptions::default()
                },
                "max_field_nt",
            ),
            (
                CoilOptions {
                    noise_nt: 1e308,
                    ..CoilOptions::default()
                },
                "noise_nt",
            ),
            (
                CoilOptions {
                    reference_noise_nt: 1e308,
                    ..CoilOptions::default()
                },
                "reference_noise_nt",
            ),
            (
                CoilOptions {
                    dwell_s: 1e308,
                    ..CoilOptions::default()
                },
                "coil_dwell_s",
            ),
            (
                CoilOptions {
                    reference_misalignment_deg: [1e308, 0.0, 0.0],
                    ..CoilOptions::default()
                },
                "reference_misalignment_deg",
            ),
            (
                CoilOptions {
                    temperature_c: -300.0,
                    ..CoilOptions::default()
                },
                "temperature_c",
            ),
            (
                with(Thermal {
                    rise_k: -1e308,
                    ..th
                }),
                "thermal.rise_k",
            ),
            (
                with(Thermal {
                    offset_tempco_nt_per_k: [1e308, 0.0, 0.0],
                    ..th
                }),
                "thermal.offset_tempco_nt_per_k",
            ),
            (
                with(Thermal {
                    field_nt: Some(-5.0),
                    ..th
                }),
                "thermal.field_nt",
            ),
            (
                with(Thermal {
                    fraction: 1.0 - 1e-9,
                    ..th
                }),
                "thermal.fraction",
            ),
            (
                with(Thermal {
                    direction: Some([1.0, 0.0, 0.0]),
                    ..th
                }),
                "thermal.direction",
            ),
            (
                with(Thermal {
                    field_nt: Some(1.0),
                    direction: Some([0.0; 3]),
                    ..th
                }),
                "thermal.direction",
            ),
        ];
        for (options, name) in cases {
            match record_coil(&Params::identity(), &options, 1) {
                Err(Error::InvalidOption { field, message }) => {
                    assert_eq!(field, name, "{message}");
                    assert!(!message.contains("0000000000"), "{message}");
                }
                other => panic!("{name}: {other:?}"),
            }
        }
    }

    /// The last guard: a value that is not finite is refused, naming the
    /// sensor parameters and the row.
    #[test]
    fn non_finite_values_are_refused() {
        let ok = [1.0, 2.0];
        assert!(check_finite([("readings", &ok[..])].into_iter()).is_ok());
        let bad = [1.0, f64::INFINITY];
        let e =
            check_finite([("readings", &ok[..]), ("reference", &bad[..])].into_iter()).unwrap_err();
        assert!(
            matches!(&e, Error::InvalidOption { field, .. } if field == "params"),
            "{e}"
        );
        assert!(e.to_string().contains("reference of row 2 is inf"), "{e}");
        assert_eq!(shown(-1e308), "-1e308");
        assert_eq!(shown(44_000.0), "44000");
        assert_eq!(shown(0.1 + 0.2), "0.3");
    }

    #[test]
    fn coil_options_are_checked() {
        let p = Params::identity();
        for bad in [
            CoilOptions {
                directions: 0,
                ..CoilOptions::default()
            },
            CoilOptions {
                min_field_nt: 70_000.0,
                ..CoilOptions::default()
            },
            CoilOptions {
                noise_nt: f64::NAN,
                ..CoilOptions::default()
            },
            CoilOptions {
                thermal: Some(Thermal {
                    fraction: 1.0,
                    ..Thermal::default()
                }),
                ..CoilOptions::default()
            },
        ] {
            assert!(matches!(
                record_coil(&p, &bad, 1),
                Err(Error::InvalidOption { .. })
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::norm;

    #[test]
    fn same_seed_same_bytes_other_seed_other_bytes() {
        let b = Bench::mag3300();
        let s = Strategy::Random { n: 200 };
        let a = record(&b, &RecordOptions::new(s), 7)
            .unwrap()
            .to_csv_string();
        assert_eq!(
            a,
            record(&b, &RecordOptions::new(s), 7)
                .unwrap()
                .to_csv_string()
        );
        assert_ne!(
            a,
            record(&b, &RecordOptions::new(s), 8)
                .unwrap()
                .to_csv_string()
        );
        assert!(a.starts_with("t,x,y,z,f\n"));
        assert_eq!(a.lines().count(), 201);
    }

    #[test]
    fn readings_are_quantised_to_the_resolutions() {
        let b = Bench::mag3300();
        let r = record(&b, &RecordOptions::new(Strategy::Random { n: 300 }), 1).unwrap();
        for (m, f) in r.m.iter().zip(&r.f) {
            for x in m {
                assert_eq!(*x, x.round(), "fluxgate reading {x} not a whole nT");
                assert!(x.abs() <= 100_000.0);
            }
            let tenths = f * 10.0;
            assert!((tenths - tenths.round()).abs() < 1e-6, "proton {f}");
            assert!((f - 49_000.0).abs() <= 1.0 + 3.0 + 0.05, "proton {f}");
        }
        // The CSV carries whole nT for the fluxgate and 0.1 nT for the proton.
        let line = r.to_csv_string().lines().nth(1).unwrap().to_string();
        let fields: Vec<&str> = line.split(',').collect();
        assert!(!fields[1].contains('.'), "{line}");
        assert_eq!(fields[4].split('.').nth(1).map(str::len), Some(1), "{line}");
        // A coarser resolution quantises coarser.
        let mut coarse = Bench::mag3300();
        coarse.fluxgate.resolution_nt = 10.0;
        let r = record(&coarse, &RecordOptions::new(Strategy::Random { n: 50 }), 1).unwrap();
        assert!(r.m.iter().flatten().all(|x| (x / 10.0).fract() == 0.0));
    }

    #[test]
    fn symmetric_strategy_has_36_positions_and_raw_labels() {
        let b = Bench::mag3300();
        let avg = record(&b, &RecordOptions::new(Strategy::PAPER_SYMMETRIC), 3).unwrap();
        assert_eq!(avg.len(), 36);
        assert!(avg.position.is_empty());
        let raw = record(
            &b,
            &RecordOptions::new(Strategy::Symmetric {
                step_deg: 60.0,
                dwell_s: 2.0,
                raw: true,
            }),
            3,
        )
        .unwrap();
        let still: Vec<usize> = raw.position.iter().flatten().copied().collect();
        assert_eq!(still.len(), 36 * 40);
        assert_eq!(still.iter().max(), Some(&35));
        // Moves between positions are in the stream, unlabelled.
        assert!(raw.position.iter().any(|p| p.is_none()));
        let csv = raw.to_csv_string();
        assert!(csv.starts_with("t,position,x,y,z,f\n"));
        // 45° steps: 8 x 8 positions.
        let s45 = Strategy::Symmetric {
            step_deg: 45.0,
            dwell_s: 1.0,
            raw: false,
        };
        assert_eq!(record(&b, &RecordOptions::new(s45), 3).unwrap().len(), 64);
        let bad = Strategy::Symmetric {
            step_deg: 50.0,
            dwell_s: 1.0,
            raw: false,
        };
        assert!(record(&b, &RecordOptions::new(bad), 3).is_err());
    }

    #[test]
    fn ideal_profile_follows_the_model_to_quantisation() {
        let b = Bench::ideal();
        let r = record(&b, &RecordOptions::new(Strategy::Random { n: 400 }), 5).unwrap();
        let ap = b.fluxgate.params.applier();
        for (m, f) in r.m.iter().zip(&r.f) {
            // 1 nT quantisation per axis moves |B| by at most ~0.9 nT.
            assert!((ap.magnitude(*m) - f).abs() < 1.0, "{m:?} {f}");
        }
        // ...and the raw magnitudes are far off: the sensor needs calibrating.
        let raw = crate::model::metrics::rms_before(&r.m, &r.f);
        assert!(raw > 500.0, "raw rms {raw}");
    }

    #[test]
    fn hysteresis_makes_the_reading_lag() {
        // One axis, field rising then falling through the same value: the
        // reading lags by the play half-width in each direction.
        let mut b = Bench::ideal();
        b.fluxgate.params = Params::identity();
        b.fluxgate.hysteresis_nt = [100.0; 3];
        b.fluxgate.resolution_nt = 0.001;
        let mut run = Run::new(&b, 1).unwrap();
        run.play = [0.0; 3];
        let mut at = |h: f64| run.sample(h, 0.0).unwrap().0;
        // Sweep the horizontal angle up and back; x = F cos I cos(h + heading).
        let up: Vec<[f64; 3]> = (0..=90).map(|d| at(d as f64)).collect();
        let down: Vec<[f64; 3]> = (0..=90).rev().map(|d| at(d as f64)).collect();
        let (u, d) = (up[45], down[45]);
        let gap = (u[0] - d[0]).abs();
        assert!((gap - 200.0).abs() < 1.0, "up {u:?} down {d:?}");
    }

    #[test]
    fn invert_handles_small_readings_beside_large_offsets() {
        let p = mag3300_params();
        for b in [
            [-25805.0, 871.0, -41647.0],
            [1.0, 2.0, 3.0],
            [0.0, -49_000.0, 0.0],
        ] {
            let m = p.invert(b).unwrap();
            let back = p.apply(m);
            for i in 0..3 {
                assert!((back[i] - b[i]).abs() < 1e-6, "{b:?} -> {m:?} -> {back:?}");
            }
        }
        assert!(norm(p.apply(p.invert([3e4, 3e4, 2e4]).unwrap())) > 4e4);
    }

    #[test]
    fn profiles_by_name() {
        assert_eq!(Bench::profile("mag3300").unwrap(), Bench::mag3300());
        let e = Bench::profile("hmc5883").unwrap_err().to_string();
        assert!(e.contains("mag3300"), "{e}");
        let mut b = Bench::mag3300();
        b.fluxgate.noise_nt = -1.0;
        let e = b.validate().unwrap_err().to_string();
        assert!(e.contains("noise_nt"), "{e}");
    }
}

#[cfg(test)]
mod temperature_tests {
    use super::*;
    use crate::calibrate::fit::{fit_covariates, CovariateInput};
    use crate::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
    use crate::{FitOptions, ModelSpec};

    /// The drift follows the absolute temperature: the same seed at a
    /// constant ambient of 20 and of 30 °C reads 10 K × the tempco apart
    /// (the draws are the same; only quantisation differs), and the 20 °C
    /// run reads as a run without a ramp (the ambient is the reference).
    #[test]
    fn drift_is_relative_to_the_reference_temperature() {
        let bench = Bench::mag3300();
        let strategy = Strategy::Random { n: 2000 };
        let at = |c: f64| {
            let options = RecordOptions {
                ambient_ramp_c: Some([c, c]),
                ..RecordOptions::new(strategy)
            };
            record(&bench, &options, 4).unwrap()
        };
        let (cool, warm) = (at(DRIFT_REFERENCE_C), at(DRIFT_REFERENCE_C + 10.0));
        assert_eq!(
            cool.m,
            record(&bench, &RecordOptions::new(strategy), 4).unwrap().m
        );
        for i in 0..3 {
            let mean = cool
                .m
                .iter()
                .zip(&warm.m)
                .map(|(a, b)| b[i] - a[i])
                .sum::<f64>()
                / cool.len() as f64;
            let want = 10.0 * bench.fluxgate.offset_tempco_nt_per_k[i];
            assert!((mean - want).abs() < 0.5, "axis {i}: {mean} vs {want}");
        }
    }

    /// A random run with the ambient ramping 20 → 40 °C: the default
    /// recording is unchanged (no `T` column, the same draws), the column
    /// follows the ramp, and a poly3 fit with linear temperature terms
    /// recovers the MAG3300's offset drift of 15, −12, 18 nT/K.
    #[test]
    fn temperature_ramp_is_written_and_its_drift_recovered() {
        let bench = Bench::mag3300();
        let strategy = Strategy::Random { n: 24_000 };
        let plain = record(&bench, &RecordOptions::new(strategy), 5).unwrap();
        let ramp = RecordOptions {
            ambient_ramp_c: Some([20.0, 40.0]),
            ..RecordOptions::new(strategy)
        };
        let warm = record(&bench, &ramp, 5).unwrap();
        assert!(plain.samples().temperature.is_none());
        assert_eq!(
            warm.samples()
                .temperature
                .map(|c| (c.name, c.unit, c.values)),
            Some(("T".into(), "degC".into(), warm.temperature.clone()))
        );
        let bad = RecordOptions {
            ambient_ramp_c: Some([20.0, f64::NAN]),
            ..ramp
        };
        let e = record(&bench, &bad, 5).unwrap_err();
        assert!(e.to_string().contains("must be finite"), "{e}");
        assert!(plain.temperature.is_empty());
        assert!(plain.to_csv_string().starts_with("t,x,y,z,f\n"));
        assert!(warm.to_csv_string().starts_with("t,x,y,z,f,T\n"));
        assert_eq!(plain.t, warm.t);
        assert_eq!(plain.f, warm.f);
        assert_eq!(warm.temperature.len(), warm.len());
        let (first, last) = (warm.temperature[0], *warm.temperature.last().unwrap());
        // The ramp plus the warm-up (4 K, τ = 15 min) and a 3 K fluctuation.
        assert!(first > 10.0 && first < 30.0, "{first}");
        assert!(last - first > 12.0, "{first} -> {last}");
        let input = [CovariateInput {
            spec: CovariateSpec {
                kind: CovariateKind::Temperature,
                order: 1,
                terms: DriftTerms::default(),
            },
            column: "T",
            unit: "degC",
            values: &warm.temperature,
        }];
        let options = FitOptions::new(ModelSpec::poly(3).unwrap());
        let rep = fit_covariates((&warm.m, &warm.f, None), &input, &options, false).unwrap();
        let drift = rep.drift.as_ref().unwrap();
        let c = &drift.covariates[0];
        let d = c.coefficients.offset.as_ref().unwrap();
        let se = c.std_errors.as_ref().unwrap().offset.as_ref().unwrap();
        eprintln!(
            "static {} -> {} nT; offset drift {:?} ± {:?}",
            drift.static_rms, rep.rms_after, d, se
        );
        let truth = bench.fluxgate.offset_tempco_nt_per_k;
        for i in 0..3 {
            assert!(
                (d[i][0] - truth[i]).abs() < 1.0,
                "axis {i}: {} vs {}",
                d[i][0],
                truth[i]
            );
        }
        assert!(rep.rms_after < 0.8 * drift.static_rms);
    }
}
