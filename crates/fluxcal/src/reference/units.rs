//! The unit of the readings and of the reference (the rule of the parent
//! module's documentation).

use crate::error::{Error, Result};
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
    /// A geomagnetic field model, the WMM or IGRF-14 (nanotesla).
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
#[cfg(test)]
mod tests {
    use super::*;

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
}
