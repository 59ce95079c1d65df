//! Runs of the bench: the turntable's symmetric and random strategies,
//! with an optional ambient temperature ramp.

use super::limits::{check_finite, shown, ABSOLUTE_ZERO_C};
use super::{rng, Bench, Samples, DRIFT_REFERENCE_C, MAX_TEMPERATURE_C, SAMPLE_RATE_HZ};
use crate::error::{Error, Result};
use crate::numeric::SeededRng;
use rand::RngExt;
use rand_distr::{Distribution, Normal, StandardNormal};
#[cfg(test)]
use {super::mag3300_params, crate::model::Params};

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
    use crate::calibrate::fit::covariates::fit_covariates;
    use crate::calibrate::fit::CovariateInput;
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
