//! The simulated bench of the paper's experiment: a virtual fluxgate on a
//! 2-axis turntable beside a proton magnetometer (Pang et al. 2013, §III).

use super::limits::shown;
use super::{mag3300_params, MAX_FIELD_NT, MAX_TEMPCO_NT_PER_K, MAX_TEMPERATURE_C};
#[allow(unused_imports)] // the documentation's links
use super::{DRIFT_REFERENCE_C, MAG3300_NONLINEARITY_FACTOR};
use crate::error::{Error, Result};
use crate::model::Params;
use serde::{Deserialize, Serialize};

/// Sampling rate of the fluxgate logger, Hz (paper §III-B 1: "The sampling
/// rate is 20 Hz").
pub const SAMPLE_RATE_HZ: f64 = 20.0;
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
    pub(super) fn warming(&self, t: f64) -> f64 {
        let e = &self.environment;
        e.warmup_k * (1.0 - (-t / e.warmup_time_constant_s).exp())
    }
}
