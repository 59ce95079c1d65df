//! The reference magnitude when a log has no scalar column, and the units of
//! the readings.
//!
//! Scalar calibration needs the true field magnitude `F` of every sample. With
//! no scalar instrument, two sources remain:
//!
//! - a known constant field (`--field`), e.g. a value measured once on site,
//!   or `1` when the magnitude is unknown (a MEMS log in raw counts is then
//!   mapped onto the unit sphere: hard and soft iron only, no absolute scale);
//! - the World Magnetic Model (WMM, NOAA/BGS) at the site and date
//!   ([`wmm_field`]), through the `world_magnetic_model` crate.
//!
//! [`Unit`] names the unit of the raw readings; [`check_units`] warns when the
//! magnitudes in a file are implausible for the stated unit (readings of 0.5
//! called nT are gauss, not nanotesla).
//!
//! # Which unit each figure is in
//!
//! The calibration maps readings onto the reference: `B = T K (m - e)` with
//! `|B| ≈ F`. So the readings `m` and the offsets `e` are in the readings'
//! unit (`--units`), while `B`, every scalar error `|B| - F` (and `|m| - F`
//! before calibration), every RMS and robust scale are in the **reference's
//! unit** ([`ReferenceSource::unit`]):
//!
//! - a reference column or vector reference: the readings' unit (the two
//!   should share a unit, which [`check_units`] checks);
//! - the WMM: the readings' unit when it is physical, nanotesla for counts
//!   ([`Unit::reference_unit`]);
//! - a constant field ([`FieldValue`]): its stated unit (`--field 48.5uT`),
//!   converted to the readings' unit when both are physical; with no unit,
//!   the readings' unit, except that a bare `1` is the unit sphere
//!   ([`UNIT_SPHERE`]): the figures are then fractions of the field
//!   magnitude, whatever the readings' unit.

use crate::error::{Error, Result};
use crate::numeric::accumulate::subsample;
use std::fmt;
use std::str::FromStr;

/// Unit of the raw vector readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Unit {
    /// Nanotesla.
    Nanotesla,
    /// Microtesla (1 µT = 1000 nT).
    Microtesla,
    /// Milligauss (1 mG = 100 nT).
    Milligauss,
    /// Gauss (1 G = 100 000 nT).
    Gauss,
    /// Raw sensor counts of unknown scale.
    Counts,
}

impl Unit {
    /// Every unit, in the order the help text lists them.
    pub const ALL: [Unit; 5] = [
        Unit::Nanotesla,
        Unit::Microtesla,
        Unit::Milligauss,
        Unit::Gauss,
        Unit::Counts,
    ];

    /// The canonical name written to the calibration file (`nT`, `uT`, `mG`,
    /// `G`, `counts`).
    pub fn name(self) -> &'static str {
        match self {
            Unit::Nanotesla => "nT",
            Unit::Microtesla => "uT",
            Unit::Milligauss => "mG",
            Unit::Gauss => "G",
            Unit::Counts => "counts",
        }
    }

    /// Nanotesla in one of this unit; `None` for counts (unknown scale).
    pub fn nanotesla_per_unit(self) -> Option<f64> {
        match self {
            Unit::Nanotesla => Some(1.0),
            Unit::Microtesla => Some(1e3),
            Unit::Milligauss => Some(1e2),
            Unit::Gauss => Some(1e5),
            Unit::Counts => None,
        }
    }

    /// The unit a reference magnitude is given in when it comes from a model
    /// in nanotesla: the readings' unit when it is physical (so that the
    /// fitted scale factors stay near 1), nanotesla for counts.
    pub fn reference_unit(self) -> Unit {
        match self {
            Unit::Counts => Unit::Nanotesla,
            u => u,
        }
    }
}

impl fmt::Display for Unit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Unit {
    type Err = Error;
    fn from_str(s: &str) -> Result<Unit> {
        Ok(match s.trim() {
            "nT" | "nt" | "nanotesla" => Unit::Nanotesla,
            "uT" | "ut" | "µT" | "μT" | "microtesla" => Unit::Microtesla,
            "mG" | "mg" | "milligauss" => Unit::Milligauss,
            "G" | "g" | "Gs" | "gauss" => Unit::Gauss,
            "counts" | "count" | "LSB" | "lsb" | "raw" => Unit::Counts,
            other => {
                return Err(Error::option(
                    "units",
                    format!("unknown unit '{other}': use one of nT, uT, mG, G, counts"),
                ))
            }
        })
    }
}

/// Name of the reference unit of a unit-sphere reference (`--field 1` with no
/// unit): `|B| = 1`, so an RMS of `0.028 F` is 2.8 % of the field magnitude.
pub const UNIT_SPHERE: &str = "F";

/// A constant field magnitude as given on the command line: a number with an
/// optional unit, e.g. `1`, `48500`, `48.5uT`, `0.485 G`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldValue {
    /// The number as given.
    pub value: f64,
    /// The unit written after it, if any.
    pub unit: Option<Unit>,
}

impl FromStr for FieldValue {
    type Err = Error;
    /// Parses a number followed by an optional unit name of [`Unit`].
    fn from_str(s: &str) -> Result<FieldValue> {
        let t = s.trim();
        // The number ends where a letter (or µ/μ) starts; `1e5nT` keeps its
        // exponent because `e` followed by a digit or sign is part of it.
        let b = t.as_bytes();
        let mut end = t.len();
        for (i, c) in t.char_indices() {
            let exp = (c == 'e' || c == 'E')
                && b.get(i + 1)
                    .is_some_and(|n| n.is_ascii_digit() || *n == b'-' || *n == b'+');
            if c.is_alphabetic() && !exp {
                end = i;
                break;
            }
        }
        let (num, unit) = t.split_at(end);
        let value: f64 = num.trim().parse().map_err(|_| {
            Error::option(
                "field",
                format!("'{s}' is not a number with an optional unit (e.g. 1, 48500, 48.5uT)"),
            )
        })?;
        let unit = match unit.trim() {
            "" => None,
            u => Some(u.parse::<Unit>().map_err(|e| match e {
                Error::InvalidOption { message, .. } => Error::option("field", message),
                e => e,
            })?),
        };
        Ok(FieldValue { value, unit })
    }
}

/// Where the reference magnitude `F` comes from, for [`ReferenceSource::unit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferenceSource {
    /// A scalar reference column, or a vector reference's magnitude.
    Column,
    /// The World Magnetic Model (nanotesla).
    Wmm,
    /// A constant field.
    Field(FieldValue),
}

impl ReferenceSource {
    /// The unit of the reference, and so of the calibrated output, of every
    /// scalar error and RMS, for readings in `readings` (the rule of the
    /// module documentation): a [`Unit`] name or [`UNIT_SPHERE`].
    pub fn unit(&self, readings: Unit) -> String {
        self.resolve(readings).1
    }

    /// The reference magnitude in [`ReferenceSource::unit`] for a constant
    /// field (a stated physical unit converted to physical readings' unit),
    /// `None` for the other sources; and the unit's name.
    pub fn resolve(&self, readings: Unit) -> (Option<f64>, String) {
        match *self {
            ReferenceSource::Column => (None, readings.name().to_string()),
            ReferenceSource::Wmm => (None, readings.reference_unit().name().to_string()),
            ReferenceSource::Field(FieldValue { value, unit: None }) => {
                if value == 1.0 {
                    (Some(value), UNIT_SPHERE.to_string())
                } else {
                    (Some(value), readings.name().to_string())
                }
            }
            ReferenceSource::Field(FieldValue {
                value,
                unit: Some(u),
            }) => match (u.nanotesla_per_unit(), readings.nanotesla_per_unit()) {
                (Some(a), Some(b)) => (Some(value * a / b), readings.name().to_string()),
                _ => (Some(value), u.name().to_string()),
            },
        }
    }
}

/// Where and when the field is wanted: WGS 84 latitude and longitude
/// (degrees, north and east positive), height above the WGS 84 ellipsoid
/// (metres) and the calendar date.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Site {
    /// Geodetic latitude, degrees, north positive.
    pub latitude_deg: f64,
    /// Longitude, degrees, east positive.
    pub longitude_deg: f64,
    /// Height above the WGS 84 ellipsoid, metres.
    pub altitude_m: f64,
    /// Year of the date.
    pub year: i32,
    /// Month, 1–12.
    pub month: u8,
    /// Day of the month, 1–31.
    pub day: u8,
}

impl FromStr for Site {
    type Err = Error;
    /// Parses `LAT,LON,ALT_M,YYYY-MM-DD`, e.g. `52.51,13.32,50,2026-06-01`.
    fn from_str(s: &str) -> Result<Site> {
        let bad = |what: String| {
            Error::option(
"wmm", format!(
                "expects LAT,LON,ALT_M,YYYY-MM-DD (e.g. 52.51,13.32,50,2026-06-01), got '{s}': {what}"
            ))
        };
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(bad(format!(
                "{} comma-separated parts, expected 4",
                parts.len()
            )));
        }
        let num = |i: usize, name: &str| -> Result<f64> {
            parts[i]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("{name} '{}' is not a number", parts[i])))
        };
        let latitude_deg = num(0, "latitude")?;
        let longitude_deg = num(1, "longitude")?;
        let altitude_m = num(2, "altitude")?;
        if !(-90.0..=90.0).contains(&latitude_deg) {
            return Err(bad(format!("latitude {latitude_deg} is outside -90..90")));
        }
        if !(-180.0..=180.0).contains(&longitude_deg) {
            return Err(bad(format!(
                "longitude {longitude_deg} is outside -180..180"
            )));
        }
        let date: Vec<&str> = parts[3].split('-').collect();
        let parsed = match date.as_slice() {
            [y, m, d] if y.len() == 4 => y
                .parse::<i32>()
                .ok()
                .zip(m.parse::<u8>().ok())
                .zip(d.parse::<u8>().ok())
                .map(|((y, m), d)| (y, m, d)),
            _ => None,
        };
        let (year, month, day) =
            parsed.ok_or_else(|| bad(format!("date '{}' is not YYYY-MM-DD", parts[3])))?;
        Ok(Site {
            latitude_deg,
            longitude_deg,
            altitude_m,
            year,
            month,
            day,
        })
    }
}

/// The field magnitude from the World Magnetic Model at a site.
#[derive(Debug, Clone, PartialEq)]
pub struct WmmField {
    /// Model name, e.g. `WMM2025`.
    pub model: String,
    /// Epoch (base year) of the model's coefficients.
    pub epoch: i32,
    /// The date evaluated, `YYYY-MM-DD`.
    pub date: String,
    /// Total intensity F, nanotesla.
    pub f_nt: f64,
    /// The model's stated 1σ uncertainty of F (a global RMS figure of the
    /// WMM error model, the same everywhere), nanotesla.
    pub f_sigma_nt: f64,
    /// Inclination (dip), degrees, positive down.
    pub inclination_deg: f64,
    /// Declination, degrees, positive east.
    pub declination_deg: f64,
}

#[cfg(feature = "wmm")]
/// Years covered by one WMM coefficient set (each model is valid for five
/// years from 1 January of its epoch).
const WMM_EPOCH_YEARS: i32 = 5;

/// Total field magnitude from the World Magnetic Model (feature `wmm`).
///
/// The `world_magnetic_model` crate bundles the WMM2020 and WMM2025
/// coefficient sets and picks the one whose five-year validity window holds
/// the date; the epoch reported here follows the same rule (`year` rounded
/// down to a multiple of five). F and its uncertainty come from the crate in
/// single precision, which is far below the model's own uncertainty
/// (≈140 nT).
#[cfg(feature = "wmm")]
pub fn wmm_field(site: &Site) -> Result<WmmField> {
    use world_magnetic_model::time::{Date, Month};
    use world_magnetic_model::uom::si::angle::degree;
    use world_magnetic_model::uom::si::f32::{Angle, Length};
    use world_magnetic_model::uom::si::length::meter;
    use world_magnetic_model::uom::si::magnetic_flux_density::nanotesla;
    use world_magnetic_model::GeomagneticField;

    let bad = |m: String| Error::option("wmm", m);
    let month = Month::try_from(site.month)
        .map_err(|_| bad(format!("month {} is not 1..12", site.month)))?;
    let date = Date::from_calendar_date(site.year, month, site.day).map_err(|_| {
        bad(format!(
            "{:04}-{:02}-{:02} is not a calendar date",
            site.year, site.month, site.day
        ))
    })?;
    let field = GeomagneticField::new(
        Length::new::<meter>(site.altitude_m as f32),
        Angle::new::<degree>(site.latitude_deg as f32),
        Angle::new::<degree>(site.longitude_deg as f32),
        date,
    )
    .map_err(|e| bad(e.to_string()))?;
    let epoch = site.year.div_euclid(WMM_EPOCH_YEARS) * WMM_EPOCH_YEARS;
    Ok(WmmField {
        model: format!("WMM{epoch}"),
        epoch,
        date: format!("{:04}-{:02}-{:02}", site.year, site.month, site.day),
        f_nt: field.f().get::<nanotesla>() as f64,
        f_sigma_nt: field.f_uncertainty().get::<nanotesla>() as f64,
        inclination_deg: field.inclination().get::<degree>() as f64,
        declination_deg: field.declination().get::<degree>() as f64,
    })
}

/// Range of the geomagnetic main field's magnitude at the Earth's surface,
/// nanotesla (about 22 000 nT in the South Atlantic anomaly to 67 000 nT near
/// the magnetic poles).
pub const EARTH_FIELD_NT: (f64, f64) = (22_000.0, 67_000.0);

/// Raw magnitudes outside this range (nanotesla) are implausible for a
/// magnetometer in the Earth's field: it is the Earth's range widened by a
/// factor of ten below and about seven above, so that hard-iron offsets,
/// indoor distortion and coil systems do not trigger it, while a unit error
/// (a factor of 100 to 100 000) does.
pub const PLAUSIBLE_NT: (f64, f64) = (2_000.0, 500_000.0);

/// Median of the values (NaN-free input); 0 for an empty slice.
fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

/// A magnitude for a message: fixed point where that reads well, scientific
/// notation far from it (a 1e300 reading would otherwise print 300 digits).
fn magnitude(v: f64) -> String {
    if v == 0.0 || (1e-3..1e7).contains(&v.abs()) {
        format!("{v:.4}")
    } else {
        format!("{v:.4e}")
    }
}

fn plausibility(what: &str, median: f64, unit: Unit) -> Option<String> {
    let per = unit.nanotesla_per_unit()?;
    let nt = median * per;
    if (PLAUSIBLE_NT.0..=PLAUSIBLE_NT.1).contains(&nt) {
        return None;
    }
    let fits: Vec<String> = Unit::ALL
        .iter()
        .filter_map(|u| {
            let v = median * u.nanotesla_per_unit()?;
            (EARTH_FIELD_NT.0 / 2.0..=EARTH_FIELD_NT.1 * 2.0)
                .contains(&v)
                .then(|| format!("in {u} it would be {v:.0} nT"))
        })
        .collect();
    Some(format!(
        "{what} (median {}) is implausible in {unit}: that is {} nT, while the Earth's field is {:.0} to {:.0} nT{}; state the unit with `units` (nT, uT, mG, G, counts)",
        magnitude(median),
        magnitude(nt),
        EARTH_FIELD_NT.0,
        EARTH_FIELD_NT.1,
        if fits.is_empty() {
            String::new()
        } else {
            format!(" ({})", fits.join(", "))
        }
    ))
}

/// Samples whose medians [`check_units`] compares, at most.
pub const MEDIAN_SAMPLES: usize = 10_000;

/// Warnings about magnitudes that are implausible for the stated unit.
///
/// Medians are taken on a [`subsample`] of at most [`MEDIAN_SAMPLES`].
///
/// - the median raw magnitude `|m|` outside [`PLAUSIBLE_NT`] once converted
///   to nanotesla (skipped for counts, whose scale is unknown);
/// - the same for the reference `f` when it comes from the file
///   (`reference_from_file`);
/// - raw readings and a file reference more than a factor of five apart
///   (they should share a unit, so that scale factors are near 1).
///
/// Returns one message per finding; an empty list when all is plausible.
pub fn check_units(
    unit: Unit,
    m: &[[f64; 3]],
    f: &[f64],
    reference_from_file: bool,
) -> Vec<String> {
    let mut warnings = Vec::new();
    if m.is_empty() || unit == Unit::Counts {
        return warnings;
    }
    // Medians of a subsample of at most MEDIAN_SAMPLES: the ranges checked
    // span factors of five and more, and the full sort cost 3 ms at 3e5
    // samples (more than reading them).
    let raw = median(
        subsample(m, MEDIAN_SAMPLES)
            .into_iter()
            .map(crate::model::norm)
            .collect(),
    );
    warnings.extend(plausibility("the raw magnitude |m|", raw, unit));
    if reference_from_file && !f.is_empty() {
        let fm = median(subsample(f, MEDIAN_SAMPLES));
        warnings.extend(plausibility("the reference magnitude", fm, unit));
        let ratio = raw / fm;
        if !(0.2..=5.0).contains(&ratio) {
            warnings.push(format!(
                "the raw magnitudes (median {}) are {} times the reference (median {}): give both in the same unit (scale factors far from 1 suggest a unit mismatch), unless the offsets really are that large",
                magnitude(raw),
                magnitude(ratio),
                magnitude(fm)
            ));
        }
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A calibration file accepts exactly the unit spellings `--units` does.
    #[test]
    fn calibration_files_know_every_unit_spelling() {
        for s in crate::format::KNOWN_UNITS {
            assert!(s.parse::<Unit>().is_ok(), "{s}");
        }
        for u in Unit::ALL {
            assert!(crate::format::KNOWN_UNITS.contains(&u.name()), "{u:?}");
        }
        assert!("furlong".parse::<Unit>().is_err());
        assert!(!crate::format::KNOWN_UNITS.contains(&"furlong"));
    }

    #[test]
    fn units_parse_and_print() {
        for u in Unit::ALL {
            assert_eq!(u.name().parse::<Unit>().unwrap(), u);
        }
        assert_eq!("µT".parse::<Unit>().unwrap(), Unit::Microtesla);
        let e = "tesla".parse::<Unit>().unwrap_err().to_string();
        assert!(e.contains("unknown unit 'tesla'"), "{e}");
    }

    #[test]
    fn reference_units_follow_the_rule() {
        let fv = |s: &str| ReferenceSource::Field(s.parse().unwrap());
        // The unit sphere, whatever the readings' unit.
        assert_eq!(fv("1").resolve(Unit::Counts), (Some(1.0), "F".into()));
        assert_eq!(fv("1").unit(Unit::Nanotesla), "F");
        // A bare value is in the readings' unit.
        assert_eq!(
            fv("1000").resolve(Unit::Counts),
            (Some(1000.0), "counts".into())
        );
        assert_eq!(fv("48500").unit(Unit::Nanotesla), "nT");
        // A stated unit: converted to physical readings, kept for counts.
        assert_eq!(
            fv("48.5uT").resolve(Unit::Nanotesla),
            (Some(48_500.0), "nT".into())
        );
        assert_eq!(
            fv("48.5 uT").resolve(Unit::Counts),
            (Some(48.5), "uT".into())
        );
        assert_eq!(
            fv("1G").resolve(Unit::Microtesla),
            (Some(100.0), "uT".into())
        );
        assert_eq!(fv("1e5nT").resolve(Unit::Gauss), (Some(1.0), "G".into()));
        // The WMM gives nT for counts, the readings' unit otherwise.
        assert_eq!(ReferenceSource::Wmm.unit(Unit::Counts), "nT");
        assert_eq!(ReferenceSource::Wmm.unit(Unit::Microtesla), "uT");
        assert_eq!(ReferenceSource::Column.unit(Unit::Counts), "counts");
        for bad in ["", "x", "1 tesla", "nT"] {
            let e = bad.parse::<FieldValue>().unwrap_err();
            assert!(
                matches!(e, Error::InvalidOption { ref field, .. } if field == "field"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn site_parses_and_rejects() {
        let s: Site = "52.51, 13.32, 50, 2026-06-01".parse().unwrap();
        assert_eq!(
            (s.latitude_deg, s.longitude_deg, s.altitude_m),
            (52.51, 13.32, 50.0)
        );
        assert_eq!((s.year, s.month, s.day), (2026, 6, 1));
        for bad in [
            "52,13,50",
            "95,13,50,2026-01-01",
            "52,13,x,2026-01-01",
            "52,13,50,2026/01/01",
        ] {
            assert!(bad.parse::<Site>().is_err(), "{bad}");
        }
    }

    #[test]
    fn wmm_magnitude_is_earthlike_and_dated() {
        // Berlin: the field there is close to 50 000 nT (IGRF/WMM maps).
        let s: Site = "52.51,13.32,50,2026-06-01".parse().unwrap();
        let w = wmm_field(&s).unwrap();
        assert_eq!(w.model, "WMM2025");
        assert!((48_000.0..52_000.0).contains(&w.f_nt), "{}", w.f_nt);
        assert!(w.f_sigma_nt > 50.0 && w.f_sigma_nt < 500.0);
        assert!(w.inclination_deg > 60.0 && w.inclination_deg < 75.0);
        // The equatorial South Atlantic is much weaker than the poles.
        let sa = wmm_field(&"-25,-45,0,2026-06-01".parse().unwrap()).unwrap();
        let pole = wmm_field(&"-70,140,0,2026-06-01".parse().unwrap()).unwrap();
        assert!(sa.f_nt < 30_000.0 && pole.f_nt > 55_000.0);
        // Outside the bundled models' validity.
        let old = wmm_field(&"52,13,0,2010-01-01".parse().unwrap()).unwrap_err();
        assert!(old.to_string().contains("validity"), "{old}");
        let feb = wmm_field(&"52,13,0,2026-02-30".parse().unwrap()).unwrap_err();
        assert!(feb.to_string().contains("not a calendar date"), "{feb}");
    }

    #[test]
    fn implausible_units_warn() {
        let m = vec![[0.3, 0.3, 0.3]; 10];
        let w = check_units(Unit::Nanotesla, &m, &[1.0; 10], false);
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("implausible in nT"), "{}", w[0]);
        assert!(w[0].contains("in G it would be"), "{}", w[0]);
        assert!(check_units(Unit::Gauss, &m, &[1.0; 10], false).is_empty());
        assert!(check_units(Unit::Counts, &m, &[1.0; 10], true).is_empty());
        let nt = vec![[30_000.0, 30_000.0, 20_000.0]; 10];
        assert!(check_units(Unit::Nanotesla, &nt, &[47_000.0; 10], true).is_empty());
        // A reference in µT beside readings in nT.
        let w = check_units(Unit::Nanotesla, &nt, &[47.0; 10], true);
        assert!(w.iter().any(|s| s.contains("same unit")), "{w:?}");
    }
}
