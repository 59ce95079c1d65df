//! The World Magnetic Model (NOAA/BGS), through the `world_magnetic_model`
//! crate.

#[cfg(feature = "wmm")]
use super::Site;
#[cfg(feature = "wmm")]
use crate::error::{Error, Result};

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
#[cfg(test)]
mod tests {
    use super::*;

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
}
