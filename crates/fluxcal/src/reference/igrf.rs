//! The International Geomagnetic Reference Field, 14th generation (IGRF-14,
//! IAGA 2024): spherical-harmonic synthesis of the main field from the
//! published coefficient table (`data/igrf14coeffs.txt`, provenance in
//! `data/README.md`).
//!
//! - Coefficients: Schmidt semi-normalised Gauss coefficients `g`, `h` to
//!   degree 13 at 5-yearly epochs 1900–2025, interpolated linearly in time
//!   between epochs, and after 2025 extrapolated with the table's secular
//!   variation (nT/yr) up to 2030.0, the end of the model's validity.
//! - Position: WGS 84 geodetic latitude and height converted to geocentric
//!   spherical coordinates; the field is computed there on the IGRF's
//!   reference sphere (radius 6371.2 km) and rotated back to the geodetic
//!   north, east and down components.

use super::Site;
use crate::error::{Error, Result};
use std::sync::OnceLock;

/// The published coefficient table, as shipped.
const TABLE: &str = include_str!("data/igrf14coeffs.txt");

/// Highest degree of the model.
const DEGREE: usize = 13;

/// Coefficients `g` (then `h`) of degrees 1..=13, orders 0..=n: 104 each.
const TERMS: usize = (DEGREE + 1) * (DEGREE + 2) / 2 - 1;

/// The IGRF's reference radius, kilometres.
const EARTH_RADIUS_KM: f64 = 6371.2;

/// WGS 84 semi-major axis, kilometres.
const WGS84_A_KM: f64 = 6378.137;

/// WGS 84 flattening.
const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// First and last dates of the model's validity (decimal years 1900.0 and
/// 2030.0, both included).
pub(crate) const IGRF_VALID: (&str, &str) = ("1900-01-01", "2030-01-01");

/// Heights above the WGS 84 ellipsoid the model is evaluated at, metres:
/// the range the IAGA's reference program accepts (-1 km to 600 km).
pub(crate) const IGRF_HEIGHT_M: (f64, f64) = (-1_000.0, 600_000.0);

/// Index of coefficient (n, m) in a list of [`TERMS`].
fn index(n: usize, m: usize) -> usize {
    n * (n + 1) / 2 + m - 1
}

/// The parsed table.
#[derive(Debug)]
pub(crate) struct Coefficients {
    /// The epochs of the main-field columns (decimal years).
    pub(crate) epochs: Vec<f64>,
    /// Per epoch: `g` at [`index`], then `h` at `TERMS + index`, nT.
    pub(crate) main: Vec<Vec<f64>>,
    /// Secular variation after the last epoch, same layout, nT/yr.
    pub(crate) secular: Vec<f64>,
}

/// Parses the coefficient table of the IAGA's published layout: `#`
/// comments, a line of column titles, a line `g/h n m EPOCH... SV-RANGE`
/// naming the epochs, then one line `g|h n m VALUE...` per coefficient.
/// Every `g` of degrees 1..=13 and every `h` of orders 1..=n appear once.
pub(crate) fn parse(text: &str) -> std::result::Result<Coefficients, String> {
    let mut epochs: Option<Vec<f64>> = None;
    let mut main: Vec<Vec<f64>> = Vec::new();
    let mut secular = vec![0.0; 2 * TERMS];
    let mut seen = vec![false; 2 * TERMS];
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let fields: Vec<&str> = line.split_whitespace().collect();
        match fields.first().copied() {
            None => continue,
            Some(s) if s.starts_with('#') || s == "c/s" => continue,
            Some("g/h") => {
                // Main-field epochs, then the secular variation's range.
                let e: Vec<f64> = fields[3..fields.len().saturating_sub(1)]
                    .iter()
                    .map(|s| s.parse::<f64>())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|_| format!("line {line_no}: an epoch is not a number"))?;
                if e.len() < 2 || e.windows(2).any(|w| w[1] != w[0] + 5.0) {
                    return Err(format!("line {line_no}: epochs are not 5 years apart"));
                }
                main = vec![vec![0.0; 2 * TERMS]; e.len()];
                epochs = Some(e);
            }
            Some(kind @ ("g" | "h")) => {
                let e = epochs
                    .as_ref()
                    .ok_or_else(|| format!("line {line_no}: a coefficient before the epochs"))?;
                if fields.len() != 3 + e.len() + 1 {
                    return Err(format!(
                        "line {line_no}: {} fields, expected {}",
                        fields.len(),
                        3 + e.len() + 1
                    ));
                }
                let n: usize = fields[1]
                    .parse()
                    .map_err(|_| format!("line {line_no}: degree '{}'", fields[1]))?;
                let m: usize = fields[2]
                    .parse()
                    .map_err(|_| format!("line {line_no}: order '{}'", fields[2]))?;
                if !(1..=DEGREE).contains(&n) || m > n || (kind == "h" && m == 0) {
                    return Err(format!("line {line_no}: no coefficient {kind}({n},{m})"));
                }
                let k = index(n, m) + if kind == "h" { TERMS } else { 0 };
                if std::mem::replace(&mut seen[k], true) {
                    return Err(format!("line {line_no}: {kind}({n},{m}) appears twice"));
                }
                for (j, s) in fields[3..].iter().enumerate() {
                    let v: f64 = s
                        .parse()
                        .ok()
                        .filter(|v: &f64| v.is_finite())
                        .ok_or_else(|| format!("line {line_no}: '{s}' is not a number"))?;
                    match main.get_mut(j) {
                        Some(column) => column[k] = v,
                        None => secular[k] = v,
                    }
                }
            }
            Some(other) => return Err(format!("line {line_no}: unexpected '{other}'")),
        }
    }
    let epochs = epochs.ok_or("no line of epochs (g/h n m ...)")?;
    // h(n, 0) does not exist; all others must be present.
    let missing = (1..=DEGREE)
        .flat_map(|n| (0..=n).map(move |m| (n, m)))
        .flat_map(|(n, m)| {
            let h = (m > 0).then_some(("h", n, m, TERMS + index(n, m)));
            std::iter::once(("g", n, m, index(n, m))).chain(h)
        })
        .find(|&(.., k)| !seen[k]);
    if let Some((kind, n, m, _)) = missing {
        return Err(format!("coefficient {kind}({n},{m}) is missing"));
    }
    Ok(Coefficients {
        epochs,
        main,
        secular,
    })
}

/// The bundled table, parsed at first use.
fn coefficients() -> Result<&'static Coefficients> {
    static PARSED: OnceLock<std::result::Result<Coefficients, String>> = OnceLock::new();
    PARSED
        .get_or_init(|| parse(TABLE))
        .as_ref()
        .map_err(|e| Error::InvalidData(format!("the bundled IGRF-14 coefficient table: {e}")))
}

impl Coefficients {
    /// The coefficients at decimal year `t` (inside the validity checked by
    /// the caller): linear between epochs, the secular variation after the
    /// last one.
    fn at(&self, t: f64) -> Vec<f64> {
        let last = self.epochs.len() - 1;
        let first = self.epochs[0];
        let i = (((t - first) / 5.0).floor().max(0.0) as usize).min(last);
        if i == last {
            let dt = t - self.epochs[last];
            return self.main[last]
                .iter()
                .zip(&self.secular)
                .map(|(c, sv)| c + dt * sv)
                .collect();
        }
        let w = (t - self.epochs[i]) / (self.epochs[i + 1] - self.epochs[i]);
        self.main[i]
            .iter()
            .zip(&self.main[i + 1])
            .map(|(a, b)| a + w * (b - a))
            .collect()
    }
}

/// Schmidt semi-normalised associated Legendre functions `P_n^m(cos θ)` and
/// their derivatives `dP_n^m/dθ`, at [`index`] (degrees 1..=13), from the
/// Gauss-normalised recursion and the Schmidt factors.
fn legendre(cos_t: f64, sin_t: f64) -> (Vec<f64>, Vec<f64>) {
    let size = (DEGREE + 1) * (DEGREE + 1);
    let at = |n: usize, m: usize| n * (DEGREE + 1) + m;
    let mut p = vec![0.0; size];
    let mut dp = vec![0.0; size];
    p[at(0, 0)] = 1.0;
    for n in 1..=DEGREE {
        for m in 0..=n {
            if m == n {
                p[at(n, n)] = sin_t * p[at(n - 1, n - 1)];
                dp[at(n, n)] = sin_t * dp[at(n - 1, n - 1)] + cos_t * p[at(n - 1, n - 1)];
            } else {
                let k = if n == 1 {
                    0.0
                } else {
                    (((n - 1) * (n - 1) - m * m) as f64) / (((2 * n - 1) * (2 * n - 3)) as f64)
                };
                let (p2, dp2) = if n >= 2 {
                    (p[at(n - 2, m)], dp[at(n - 2, m)])
                } else {
                    (0.0, 0.0)
                };
                p[at(n, m)] = cos_t * p[at(n - 1, m)] - k * p2;
                dp[at(n, m)] = cos_t * dp[at(n - 1, m)] - sin_t * p[at(n - 1, m)] - k * dp2;
            }
        }
    }
    // Schmidt factors S(n, m): S(n,0) = S(n-1,0)(2n-1)/n and
    // S(n,m) = S(n,m-1) sqrt((n-m+1)(1+δ(m,1))/(n+m)).
    let mut ps = vec![0.0; TERMS];
    let mut dps = vec![0.0; TERMS];
    let mut s0 = 1.0;
    for n in 1..=DEGREE {
        s0 *= (2 * n - 1) as f64 / n as f64;
        let mut s = s0;
        for m in 0..=n {
            if m > 0 {
                let d = if m == 1 { 2.0 } else { 1.0 };
                s *= (((n - m + 1) as f64) * d / ((n + m) as f64)).sqrt();
            }
            ps[index(n, m)] = s * p[at(n, m)];
            dps[index(n, m)] = s * dp[at(n, m)];
        }
    }
    (ps, dps)
}

/// The IGRF-14 main field at a site: north, east and down components in
/// the geodetic frame, nanotesla.
///
/// Errors name the option `option` (where the site came from) when the date
/// is not a calendar date or lies outside 1900-01-01..2030-01-01, or the
/// height outside -1 km..600 km.
pub(crate) fn igrf_components(site: &Site, option: &str) -> Result<[f64; 3]> {
    let bad = |m: String| Error::option(option, m);
    let t = site
        .decimal_year()
        .ok_or_else(|| bad(format!("{} is not a calendar date", site.date())))?;
    if !(1900.0..=2030.0).contains(&t) {
        return Err(bad(format!(
            "{} is outside IGRF-14's validity ({} to {})",
            site.date(),
            IGRF_VALID.0,
            IGRF_VALID.1
        )));
    }
    if !(IGRF_HEIGHT_M.0..=IGRF_HEIGHT_M.1).contains(&site.altitude_m) {
        return Err(bad(format!(
            "height {:.0} m above the WGS 84 ellipsoid is outside IGRF-14's range here ({:.0} km to {:.0} km)",
            site.altitude_m,
            IGRF_HEIGHT_M.0 / 1e3,
            IGRF_HEIGHT_M.1 / 1e3
        )));
    }
    let gh = coefficients()?.at(t);

    // Geodetic to geocentric (WGS 84).
    let a2 = WGS84_A_KM * WGS84_A_KM;
    let b = WGS84_A_KM * (1.0 - WGS84_F);
    let b2 = b * b;
    let h = site.altitude_m / 1e3;
    let (slat, clat) = site.latitude_deg.to_radians().sin_cos();
    let one = a2 * clat * clat;
    let two = b2 * slat * slat;
    let three = one + two;
    let rho = three.sqrt();
    let r = (h * (h + 2.0 * rho) + (a2 * one + b2 * two) / three).sqrt();
    // Rotation between the geocentric and geodetic frames.
    let cd = (h + rho) / r;
    let sd = (a2 - b2) / rho * slat * clat / r;
    // Geocentric colatitude θ: cos θ = sin(geocentric latitude). At a pole
    // sin θ is held just off zero, where B_φ's P_n^m / sin θ has its limit.
    let cos_t = slat * cd - clat * sd;
    let sin_t = (clat * cd + slat * sd).max(1e-10);

    let (p, dp) = legendre(cos_t, sin_t);
    let lon = site.longitude_deg.to_radians();
    let (mut br, mut bt, mut bp) = (0.0, 0.0, 0.0);
    let ratio = EARTH_RADIUS_KM / r;
    let mut rn = ratio * ratio; // (a/r)^(n+2) for n = 0
    for n in 1..=DEGREE {
        rn *= ratio;
        for m in 0..=n {
            let k = index(n, m);
            let (g, hh) = (gh[k], gh[TERMS + k]);
            let (sm, cm) = (m as f64 * lon).sin_cos();
            let gc = g * cm + hh * sm;
            br += (n + 1) as f64 * rn * gc * p[k];
            bt -= rn * gc * dp[k];
            bp += rn * m as f64 * (g * sm - hh * cm) * p[k] / sin_t;
        }
    }
    // Geocentric north (-B_θ), east (B_φ), down (-B_r), rotated to geodetic.
    let (xc, zc) = (-bt, -br);
    Ok([xc * cd + zc * sd, bp, zc * cd - xc * sd])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bundled table parses into 26 epochs 1900..2025 and the secular
    /// variation, with values read from the file's own lines.
    #[test]
    fn the_bundled_table_parses() {
        let c = coefficients().unwrap();
        assert_eq!(c.epochs.len(), 26);
        assert_eq!((c.epochs[0], c.epochs[25]), (1900.0, 2025.0));
        // "g  1  0 -31543 ... -29350.0 12.6" and "h  1  1  5922 ... 4545.5 -21.5"
        assert_eq!(c.main[0][index(1, 0)], -31543.0);
        assert_eq!(c.main[25][index(1, 0)], -29350.0);
        assert_eq!(c.main[0][TERMS + index(1, 1)], 5922.0);
        assert_eq!(c.main[25][TERMS + index(1, 1)], 4545.5);
        assert_eq!(c.secular[index(1, 0)], 12.6);
        assert_eq!(c.secular[TERMS + index(1, 1)], -21.5);
        // Degrees above 10 are zero before 2000 and set from 2000 on.
        assert_eq!(c.main[19][index(13, 13)], 0.0);
        assert_eq!(c.main[20][TERMS + index(13, 13)], -0.9);
    }

    #[test]
    fn broken_tables_are_refused() {
        let header = "g/h n m 1900.0 1905.0 1905-10\n";
        let cases = [
            ("", "no line of epochs"),
            ("g/h n m 1900.0 1903.0 SV\n", "5 years apart"),
            ("g 1 0 1 2 3\n", "before the epochs"),
            (&*format!("{header}g 1 0 1 2\n"), "5 fields, expected 6"),
            (&*format!("{header}g 1 0 1 2 x\n"), "'x' is not a number"),
            (&*format!("{header}h 1 0 1 2 3\n"), "no coefficient h(1,0)"),
            (
                &*format!("{header}g 14 0 1 2 3\n"),
                "no coefficient g(14,0)",
            ),
            (
                &*format!("{header}g 1 0 1 2 3\ng 1 0 1 2 3\n"),
                "appears twice",
            ),
            (&*format!("{header}g 1 0 1 2 3\n"), "g(1,1) is missing"),
            (&*format!("{header}q 1 0 1 2 3\n"), "unexpected 'q'"),
        ];
        for (text, want) in cases {
            let e = parse(text).unwrap_err();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    /// Between epochs the coefficients are linear in time; after 2025 they
    /// follow the secular variation.
    #[test]
    fn coefficients_interpolate_and_extrapolate() {
        let c = coefficients().unwrap();
        let k = index(1, 0);
        let mid = c.at(2002.5)[k];
        assert!((mid - (-29619.4 + -29554.63) / 2.0).abs() < 1e-9, "{mid}");
        assert_eq!(c.at(1900.0)[k], -31543.0);
        let late = c.at(2030.0)[k];
        assert!((late - (-29350.0 + 5.0 * 12.6)).abs() < 1e-9, "{late}");
    }
}
