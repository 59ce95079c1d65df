//! The reference magnitude when a log has no scalar column, and the units of
//! the readings.
//!
//! Scalar calibration needs the true field magnitude `F` of every sample. With
//! no scalar instrument, two sources remain:
//!
//! - a known constant field (`--field`), e.g. a value measured once on site,
//!   or `1` when the magnitude is unknown (a MEMS log in raw counts is then
//!   mapped onto the unit sphere: hard and soft iron only, no absolute scale);
//! - a geomagnetic field model at the site and date ([`model_field`]): the
//!   World Magnetic Model (WMM, NOAA/BGS; [`wmm_field`], through the
//!   `world_magnetic_model` crate) for 2020–2029, or the International
//!   Geomagnetic Reference Field, 14th generation (IGRF-14, IAGA) for
//!   1900–2030, from its published coefficients. [`FieldModel::Auto`]
//!   chooses by date: the WMM inside its validity window (2020-01-01 to
//!   2029-12-31), IGRF-14 at every other date it covers (1900-01-01 to
//!   2030-01-01).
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
//! - a field model: the readings' unit when it is physical, nanotesla for counts
//!   ([`Unit::reference_unit`]);
//! - a constant field ([`FieldValue`]): its stated unit (`--field 48.5uT`),
//!   converted to the readings' unit when both are physical; with no unit,
//!   the readings' unit, except that a bare `1` is the unit sphere
//!   ([`UNIT_SPHERE`]): the figures are then fractions of the field
//!   magnitude, whatever the readings' unit.

mod igrf;
mod model;
mod plausibility;
mod site;
mod units;
mod wmm;

pub use model::{model_field, FieldModel, ModelField};
pub use plausibility::{check_units, EARTH_FIELD_NT, MEDIAN_SAMPLES, PLAUSIBLE_NT};
pub use site::Site;
pub use units::{FieldValue, ReferenceSource, Unit, UNIT_SPHERE};
#[cfg(feature = "wmm")]
pub use wmm::wmm_field;
pub use wmm::WmmField;
