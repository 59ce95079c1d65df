//! Where and when a model field is wanted: `LAT,LON,ALT_M,YYYY-MM-DD`.

use crate::error::{Error, Result};
use std::str::FromStr;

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
    /// Parses `LAT,LON,ALT_M,YYYY-MM-DD`, e.g. `52.51,13.32,50,2026-06-01`;
    /// errors name the option `wmm` ([`Site::parse_option`] names another).
    fn from_str(s: &str) -> Result<Site> {
        Site::parse_option(s, "wmm")
    }
}

impl Site {
    /// Parses `LAT,LON,ALT_M,YYYY-MM-DD` as [`FromStr`] does, with errors
    /// naming the option `option` (the site of `wmm` or of `geomag`).
    pub fn parse_option(s: &str, option: &str) -> Result<Site> {
        let bad = |what: String| {
            Error::option(
                option,
                format!(
                    "expects LAT,LON,ALT_M,YYYY-MM-DD (e.g. 52.51,13.32,50,2026-06-01), got '{s}': {what}"
                ),
            )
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

    /// The date as `YYYY-MM-DD`.
    pub fn date(&self) -> String {
        format!("{:04}-{:02}-{:02}", self.year, self.month, self.day)
    }

    /// The date as a decimal year, `year + (day of year - 1) / days in the
    /// year` (the convention of the IGRF's reference programs: 1 January is
    /// `year.0`); `None` when the date is not a calendar date.
    pub fn decimal_year(&self) -> Option<f64> {
        let leap = (self.year % 4 == 0 && self.year % 100 != 0) || self.year % 400 == 0;
        let lengths = [
            31,
            if leap { 29 } else { 28 },
            31,
            30,
            31,
            30,
            31,
            31,
            30,
            31,
            30,
            31,
        ];
        let month = usize::from(self.month).checked_sub(1)?;
        let length = *lengths.get(month)?;
        if self.day == 0 || self.day > length {
            return None;
        }
        let before: u32 = lengths[..month].iter().map(|&d| u32::from(d)).sum();
        let day_of_year = before + u32::from(self.day) - 1;
        let days = if leap { 366.0 } else { 365.0 };
        Some(f64::from(self.year) + f64::from(day_of_year) / days)
    }
}
#[cfg(test)]
mod tests {
    use super::*;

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
        // The option named is the one asked for.
        let e = Site::parse_option("52,13,50", "geomag").unwrap_err();
        assert!(
            matches!(e, Error::InvalidOption { ref field, .. } if field == "geomag"),
            "{e}"
        );
    }

    #[test]
    fn decimal_years_follow_the_calendar() {
        let y = |s: &str| s.parse::<Site>().unwrap().decimal_year();
        assert_eq!(y("0,0,0,2003-01-01"), Some(2003.0));
        // 14 June 2003 is day 165 of 365.
        assert_eq!(y("0,0,0,2003-06-14"), Some(2003.0 + 164.0 / 365.0));
        assert_eq!(y("0,0,0,2004-12-31"), Some(2004.0 + 365.0 / 366.0));
        assert_eq!(y("0,0,0,2000-02-29"), Some(2000.0 + 59.0 / 366.0));
        for bad in [
            "0,0,0,1900-02-29",
            "0,0,0,2003-04-31",
            "0,0,0,2003-13-01",
            "0,0,0,2003-00-10",
            "0,0,0,2003-01-00",
        ] {
            assert_eq!(y(bad), None, "{bad}");
        }
    }
}
