//! A coil facility: the sensor fixed, the field stepped by the coils.

use super::limits::{
    check_finite, check_tempco, check_temperature, shown, ABSOLUTE_ZERO_C, MAX_DWELL_S, MAX_ROWS,
};
#[allow(unused_imports)] // the documentation's links
use super::MAX_TEMPCO_NT_PER_K;
use super::{rng, Samples, DRIFT_REFERENCE_C, MAX_FIELD_NT, MAX_TEMPERATURE_C};
use crate::error::{Error, Result};
use crate::model::Params;
use rand::RngExt;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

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
        if !(self.min_field_nt..=MAX_FIELD_NT).contains(&self.max_field_nt) {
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
            if !(0.0..=max).contains(&v) {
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
            .find(|a| !(-180.0..=180.0).contains(*a))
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
            if !(0.0..=MAX_FIELD_NT).contains(&f) {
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
