//! The ranges the simulator takes, and the checks that keep every
//! simulated value finite.

use crate::error::{Error, Result};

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
pub(super) const ABSOLUTE_ZERO_C: f64 = -273.15;

/// Most rows (or samples) of one simulated run.
pub(super) const MAX_ROWS: usize = 50_000_000;

/// Longest time at one coil step, s (rows × dwell stays far below
/// overflow).
pub(super) const MAX_DWELL_S: f64 = 1e6;

/// A number for a message: as given when of everyday size, else in
/// exponent form (`-1e308`, not 309 digits).
pub(super) fn shown(v: f64) -> String {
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
pub(super) fn check_temperature(field: &str, what: &str, t: f64) -> Result<()> {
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
pub(super) fn check_tempco(field: &str, tempco: [f64; 3]) -> Result<()> {
    let range = -MAX_TEMPCO_NT_PER_K..=MAX_TEMPCO_NT_PER_K;
    match tempco.iter().find(|c| !range.contains(*c)) {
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
pub(super) fn check_finite<'a>(rows: impl Iterator<Item = (&'a str, &'a [f64])>) -> Result<()> {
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
