//! The choice of geomagnetic field model for a site and date: the World
//! Magnetic Model or IGRF-14, by date unless told.

use super::igrf::{igrf_components, IGRF_VALID};
use super::Site;
use crate::error::{Error, Result};
use std::fmt;
use std::str::FromStr;

/// The option that errors of [`model_field`] name: where the site came from.
const OPTION: &str = "geomag";

/// First and last dates the bundled World Magnetic Models cover (WMM2020
/// and WMM2025, five years each from 1 January of their epochs).
pub(crate) const WMM_VALID: (&str, &str) = ("2020-01-01", "2029-12-31");

/// Which geomagnetic field model gives the reference at a site and date.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum FieldModel {
    /// By date: the World Magnetic Model inside its validity window
    /// (2020-01-01 to 2029-12-31), IGRF-14 at every other date it covers
    /// (1900-01-01 to 2030-01-01). The WMM is preferred where both apply
    /// because it is the model navigation systems use (a log's heading
    /// reference then agrees with the calibration's). Without the `wmm`
    /// feature, IGRF-14 always.
    #[default]
    Auto,
    /// The World Magnetic Model (feature `wmm`), 2020–2029.
    Wmm,
    /// The International Geomagnetic Reference Field, 14th generation,
    /// 1900–2030.
    Igrf,
}

impl FieldModel {
    /// Every choice, in the order the help text lists them.
    pub const ALL: [FieldModel; 3] = [FieldModel::Auto, FieldModel::Wmm, FieldModel::Igrf];

    /// The name `FromStr` reads and a calibration file records: `auto`,
    /// `wmm`, `igrf`.
    pub fn name(self) -> &'static str {
        match self {
            FieldModel::Auto => "auto",
            FieldModel::Wmm => "wmm",
            FieldModel::Igrf => "igrf",
        }
    }

    /// The model this choice uses at the site's date: [`FieldModel::Auto`]
    /// resolved by its rule, the others as they are.
    pub fn resolve(self, site: &Site) -> FieldModel {
        match self {
            FieldModel::Auto if wmm_covers(site) => FieldModel::Wmm,
            FieldModel::Auto => FieldModel::Igrf,
            m => m,
        }
    }
}

impl fmt::Display for FieldModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FieldModel {
    type Err = Error;
    fn from_str(s: &str) -> Result<FieldModel> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(FieldModel::Auto),
            "wmm" => Ok(FieldModel::Wmm),
            "igrf" | "igrf14" | "igrf-14" => Ok(FieldModel::Igrf),
            other => Err(Error::option(
                "field_model",
                format!("unknown field model '{other}': use auto, wmm or igrf"),
            )),
        }
    }
}

/// The field of a geomagnetic model at a site ([`model_field`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelField {
    /// The model used: [`FieldModel::Wmm`] or [`FieldModel::Igrf`].
    pub model: FieldModel,
    /// Its name with the coefficient set, e.g. `WMM2025` or `IGRF-14`.
    pub name: String,
    /// What the coefficients are at the date, e.g. `epoch 2025.0` or
    /// `between the 2000 and 2005 epochs`.
    pub coefficients: String,
    /// First and last dates of the model's validity, `YYYY-MM-DD`.
    pub valid: (String, String),
    /// Why this model: chosen by date, or as asked.
    pub reason: String,
    /// The date evaluated, `YYYY-MM-DD`.
    pub date: String,
    /// Total intensity F, nanotesla.
    pub f_nt: f64,
    /// The model's stated 1σ uncertainty of F, nanotesla: the WMM's global
    /// RMS figure; `None` for IGRF-14, which states none.
    pub f_sigma_nt: Option<f64>,
    /// Inclination (dip), degrees, positive down.
    pub inclination_deg: f64,
    /// Declination, degrees, positive east.
    pub declination_deg: f64,
}

impl ModelField {
    /// One line for the user: the model, why it was chosen, where and
    /// when, F with its uncertainty, inclination and declination.
    pub fn summary(&self, site: &Site) -> String {
        let sigma = match self.f_sigma_nt {
            Some(s) => format!(" ± {s:.0} nT (1σ, the model's stated uncertainty of F)"),
            None => " (the model states no uncertainty of F)".to_string(),
        };
        format!(
            "{} ({}; {}) at {:.4}°, {:.4}°, {} m on {}: F = {:.1} nT{sigma}; inclination {:.2}°, declination {:.2}°",
            self.name,
            self.coefficients,
            self.reason,
            site.latitude_deg,
            site.longitude_deg,
            site.altitude_m,
            self.date,
            self.f_nt,
            self.inclination_deg,
            self.declination_deg
        )
    }
}

/// Whether the bundled World Magnetic Models cover the site's date.
fn wmm_covers(site: &Site) -> bool {
    cfg!(feature = "wmm") && (2020..=2029).contains(&site.year)
}

/// The geomagnetic field at a site from the model `choice`
/// ([`FieldModel::Auto`] picks by the rule of its documentation), with the
/// model used, its validity and why it was chosen.
///
/// Errors (an invalid option `geomag`, the option that gives the site) name
/// the date or height the chosen model does not cover, and the model that
/// would.
pub fn model_field(site: &Site, choice: FieldModel) -> Result<ModelField> {
    if site.decimal_year().is_none() {
        return Err(Error::option(
            OPTION,
            format!("{} is not a calendar date", site.date()),
        ));
    }
    let model = choice.resolve(site);
    let reason = match (choice, model) {
        (FieldModel::Auto, FieldModel::Wmm) => format!(
            "chosen by date: the WMM covers {} to {}",
            WMM_VALID.0, WMM_VALID.1
        ),
        (FieldModel::Auto, _) if cfg!(feature = "wmm") => format!(
            "chosen by date: the WMM covers only {} to {}",
            WMM_VALID.0, WMM_VALID.1
        ),
        (FieldModel::Auto, _) => "chosen by default: built without the WMM".to_string(),
        _ => "as asked".to_string(),
    };
    match model {
        FieldModel::Igrf => igrf(site, reason),
        _ => wmm(site, reason),
    }
}

fn igrf(site: &Site, reason: String) -> Result<ModelField> {
    let [x, y, z] = igrf_components(site, OPTION)?;
    let t = site.decimal_year().unwrap_or(f64::NAN);
    let coefficients = if t >= 2025.0 {
        "epoch 2025.0 and its secular variation".to_string()
    } else {
        let e = 1900 + 5 * (((t - 1900.0) / 5.0).floor() as i32);
        if f64::from(e) == t {
            format!("epoch {e}.0")
        } else {
            format!("between the {e} and {} epochs", e + 5)
        }
    };
    let h = x.hypot(y);
    Ok(ModelField {
        model: FieldModel::Igrf,
        name: "IGRF-14".into(),
        coefficients,
        valid: (IGRF_VALID.0.into(), IGRF_VALID.1.into()),
        reason,
        date: site.date(),
        f_nt: h.hypot(z),
        f_sigma_nt: None,
        inclination_deg: z.atan2(h).to_degrees(),
        declination_deg: y.atan2(x).to_degrees(),
    })
}

#[cfg(feature = "wmm")]
fn wmm(site: &Site, reason: String) -> Result<ModelField> {
    if !(2020..=2029).contains(&site.year) {
        return Err(Error::option(
            OPTION,
            format!(
                "{} is outside the WMM's validity ({} to {}); IGRF-14 covers {} to {} (field model igrf or auto)",
                site.date(),
                WMM_VALID.0,
                WMM_VALID.1,
                IGRF_VALID.0,
                IGRF_VALID.1
            ),
        ));
    }
    let w = super::wmm_field(site).map_err(|e| match e {
        Error::InvalidOption { message, .. } => Error::option(OPTION, message),
        e => e,
    })?;
    Ok(ModelField {
        model: FieldModel::Wmm,
        name: w.model,
        coefficients: format!("epoch {}.0", w.epoch),
        valid: (WMM_VALID.0.into(), WMM_VALID.1.into()),
        reason,
        date: w.date,
        f_nt: w.f_nt,
        f_sigma_nt: Some(w.f_sigma_nt),
        inclination_deg: w.inclination_deg,
        declination_deg: w.declination_deg,
    })
}

#[cfg(not(feature = "wmm"))]
fn wmm(_site: &Site, _reason: String) -> Result<ModelField> {
    Err(Error::option(
        OPTION,
        "this fluxcal was built without the World Magnetic Model (feature `wmm`); use IGRF-14",
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// IGRF-14 from the independent Python implementation `ppigrf` 2.1.0
    /// (PyPI; `ppigrf.igrf(lon, lat, h_km, datetime)`, its own bundled
    /// IGRF14.shc), run once and copied here: site, date, then north, east,
    /// down and F in nT (rounded to 0.01 nT). The poles are ppigrf's at
    /// ±89.99999°, where its east component divides by sin θ = 0.
    const PPIGRF: [(f64, f64, f64, &str, [f64; 4]); 14] = [
        (
            0.0,
            0.0,
            0.0,
            "1900-01-01",
            [28027.93, -8560.31, -5589.80, 29834.37],
        ),
        (
            52.51,
            13.32,
            50.0,
            "1965-07-02",
            [18431.61, -446.15, 44444.44, 48116.85],
        ),
        (
            28.48,
            -89.052,
            0.0,
            "2003-06-14",
            [24862.06, 129.84, 41015.08, 47962.23],
        ),
        (
            28.48,
            -89.052,
            100e3,
            "2003-06-14",
            [23644.86, 116.80, 38971.58, 45583.73],
        ),
        (
            -33.9,
            18.4,
            0.0,
            "2015-01-01",
            [9493.98, -4396.90, -23372.12, 25607.12],
        ),
        (
            89.9,
            45.0,
            0.0,
            "2025-01-01",
            [947.65, 1554.47, 56847.41, 56876.56],
        ),
        (
            -89.9,
            -120.0,
            100e3,
            "2029-12-31",
            [838.07, 15753.47, -49051.56, 51526.01],
        ),
        (
            -25.0,
            -45.0,
            0.0,
            "2026-06-01",
            [15358.89, -6254.10, -15712.87, 22845.21],
        ),
        (
            35.68,
            139.77,
            40.0,
            "1982-03-15",
            [30258.25, -3468.36, 34333.12, 45895.04],
        ),
        (
            0.0,
            -150.0,
            100e3,
            "2020-01-01",
            [29756.48, 4946.71, 1525.39, 30203.39],
        ),
        (
            90.0,
            0.0,
            0.0,
            "2025-01-01",
            [1730.82, 441.13, 56851.30, 56879.35],
        ),
        (
            -90.0,
            0.0,
            0.0,
            "1950-01-01",
            [14084.63, -6935.73, -58452.71, 60524.38],
        ),
        (
            45.0,
            -75.0,
            0.0,
            "2030-01-01",
            [18622.25, -4148.55, 49074.44, 52652.63],
        ),
        (
            52.51,
            13.32,
            50.0,
            "2025-06-01",
            [18631.34, 1626.08, 46407.15, 50033.94],
        ),
    ];

    fn site(lat: f64, lon: f64, alt: f64, date: &str) -> Site {
        format!("{lat},{lon},{alt},{date}").parse().unwrap()
    }

    /// Every component within 1 nT of the independent implementation (the
    /// date conventions differ by under 0.001 year: decimal year here,
    /// time since the epoch's 1 January there).
    #[test]
    fn igrf_matches_an_independent_implementation_to_1_nt() {
        let mut worst: f64 = 0.0;
        for (lat, lon, alt, date, want) in PPIGRF {
            let s = site(lat, lon, alt, date);
            let got = igrf_components(&s, "geomag").unwrap();
            let m = model_field(&s, FieldModel::Igrf).unwrap();
            // The public figures reproduce the components.
            let (i, d) = (
                m.inclination_deg.to_radians(),
                m.declination_deg.to_radians(),
            );
            let from_angles = [
                m.f_nt * i.cos() * d.cos(),
                m.f_nt * i.cos() * d.sin(),
                m.f_nt * i.sin(),
            ];
            for k in 0..3 {
                assert!(
                    (got[k] - want[k]).abs() < 1.0,
                    "{date} at {lat},{lon},{alt}: component {k} {} against ppigrf {}",
                    got[k],
                    want[k]
                );
                assert!((from_angles[k] - got[k]).abs() < 1e-6, "{date}: {k}");
            }
            worst = (0..3).fold(worst, |w, k| w.max((got[k] - want[k]).abs()));
            assert!(
                (m.f_nt - want[3]).abs() < 1.0,
                "{date}: F {} against {}",
                m.f_nt,
                want[3]
            );
        }
        // The measured agreement, for the record (cargo test -- --nocapture).
        eprintln!("IGRF-14 against ppigrf 2.1.0: worst component {worst:.3} nT");
    }

    #[cfg(feature = "wmm")]
    #[test]
    fn auto_chooses_by_date_and_says_why() {
        let old = model_field(&site(28.48, -89.052, 0.0, "2003-06-14"), FieldModel::Auto).unwrap();
        assert_eq!(
            (old.model, old.name.as_str()),
            (FieldModel::Igrf, "IGRF-14")
        );
        assert_eq!(old.coefficients, "between the 2000 and 2005 epochs");
        assert!(
            old.reason
                .contains("WMM covers only 2020-01-01 to 2029-12-31"),
            "{}",
            old.reason
        );
        assert_eq!(old.f_sigma_nt, None);
        let s = site(52.51, 13.32, 50.0, "2026-06-01");
        let new = model_field(&s, FieldModel::Auto).unwrap();
        assert_eq!((new.model, new.name.as_str()), (FieldModel::Wmm, "WMM2025"));
        assert!(new.f_sigma_nt.is_some());
        let text = new.summary(&s);
        assert!(
            text.starts_with("WMM2025 (epoch 2025.0; chosen by date"),
            "{text}"
        );
        // Asked for, IGRF-14 is used inside the WMM's window too.
        let asked = model_field(&s, FieldModel::Igrf).unwrap();
        assert_eq!(
            (asked.model, asked.reason.as_str()),
            (FieldModel::Igrf, "as asked")
        );
        assert_eq!(asked.coefficients, "epoch 2025.0 and its secular variation");
        let text = asked.summary(&s);
        assert!(
            text.contains("the model states no uncertainty of F"),
            "{text}"
        );
        assert_eq!(
            model_field(&site(0.0, 0.0, 0.0, "1965-01-01"), FieldModel::Auto)
                .unwrap()
                .coefficients,
            "epoch 1965.0"
        );
    }

    /// The two models differ by their known amount: within the WMM's
    /// stated uncertainty of F (about 140 nT) where both apply.
    #[cfg(feature = "wmm")]
    #[test]
    fn wmm_and_igrf_agree_in_2025() {
        let mut worst: f64 = 0.0;
        for (lat, lon) in [
            (52.51, 13.32),
            (28.48, -89.052),
            (-25.0, -45.0),
            (0.0, 0.0),
            (-70.0, 140.0),
            (75.0, -40.0),
        ] {
            let s = site(lat, lon, 0.0, "2025-06-01");
            let w = model_field(&s, FieldModel::Wmm).unwrap();
            let i = model_field(&s, FieldModel::Igrf).unwrap();
            worst = worst.max((w.f_nt - i.f_nt).abs());
            assert!(
                (w.inclination_deg - i.inclination_deg).abs() < 0.2,
                "{lat},{lon}"
            );
        }
        eprintln!("WMM2025 against IGRF-14 in 2025: F differs by at most {worst:.1} nT");
        assert!(worst < 140.0, "WMM and IGRF-14 differ by {worst} nT");
    }

    #[test]
    fn out_of_range_is_refused_with_the_reason() {
        let cases = [
            ("1899-12-31", FieldModel::Auto, 0.0, "1899-12-31 is outside IGRF-14's validity (1900-01-01 to 2030-01-01)"),
            ("2030-01-02", FieldModel::Igrf, 0.0, "2030-01-02 is outside IGRF-14's validity"),
            ("2003-06-14", FieldModel::Wmm, 0.0, "2003-06-14 is outside the WMM's validity (2020-01-01 to 2029-12-31); IGRF-14 covers"),
            ("2003-02-29", FieldModel::Auto, 0.0, "2003-02-29 is not a calendar date"),
            ("2003-06-14", FieldModel::Igrf, 700e3, "height 700000 m above the WGS 84 ellipsoid is outside IGRF-14's range here (-1 km to 600 km)"),
            ("2026-06-14", FieldModel::Wmm, 900e3, "height above WGS 84 ellipsoid outside of model validity range"),
        ];
        for (date, choice, alt, want) in cases {
            let e = model_field(&site(10.0, 20.0, alt, date), choice).unwrap_err();
            assert!(
                matches!(e, Error::InvalidOption { ref field, .. } if field == "geomag"),
                "{e}"
            );
            assert!(e.to_string().contains(want), "{date} {choice}: {e}");
        }
    }

    /// The WMM window stated here is the one the crate enforces.
    #[cfg(feature = "wmm")]
    #[test]
    fn the_wmm_window_is_the_crates() {
        let ok = |date: &str| super::super::wmm_field(&site(10.0, 20.0, 0.0, date)).is_ok();
        assert!(ok(WMM_VALID.0) && ok(WMM_VALID.1));
        assert!(!ok("2019-12-31") && !ok("2030-01-01"));
    }

    #[test]
    fn field_models_parse() {
        for m in FieldModel::ALL {
            assert_eq!(m.name().parse::<FieldModel>().unwrap(), m);
        }
        assert_eq!("IGRF-14".parse::<FieldModel>().unwrap(), FieldModel::Igrf);
        let e = "emm".parse::<FieldModel>().unwrap_err().to_string();
        assert!(
            e.contains("unknown field model 'emm': use auto, wmm or igrf"),
            "{e}"
        );
    }
}
