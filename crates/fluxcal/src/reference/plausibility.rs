//! Warnings about magnitudes that are implausible for the stated unit.

use super::Unit;
use crate::numeric::accumulate::subsample;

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
