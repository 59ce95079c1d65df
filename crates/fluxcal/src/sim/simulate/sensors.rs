//! The sensors shared by the tests, benchmarks and examples: one
//! definition each, so that a figure changed in one place is changed
//! everywhere it is used.

use crate::model::Params;

/// The parameters of paper Table I exactly as printed (angles read in
/// degrees, `kz1 = 1.5e-6` nT⁻¹ as printed; see [`MAG3300_NONLINEARITY_FACTOR`]
/// for why the simulated sensors read it otherwise).
pub fn table1_as_printed() -> Params {
    Params {
        k: [
            vec![0.9668, -4.9e-9, -9.8e-14, 4.1e-23],
            vec![0.9813, 6.9e-9, 4.1e-14, -1.1e-23],
            vec![1.0036, 1.5e-6, 4.5e-14, 2.5e-22],
        ],
        alpha_deg: -0.06628,
        beta_deg: -0.01718,
        gamma_deg: -0.25009,
        offset: [-1009.3, -799.2, -829.7],
    }
}

/// The sensor of the benchmarks, `examples/gen_samples` (whose files
/// `bench/compare_scipy.sh` fits) and `examples/profile_passes`:
/// [`table1_as_printed`] with `kz1` read as `1.5e-8` nT⁻¹
/// (docs/architecture.md §5: as printed it is a 7 % scale change across the
/// range), the other nonlinear coefficients as printed.
pub fn benchmark_sensor() -> Params {
    let mut p = table1_as_printed();
    p.k[2][1] = 1.5e-8;
    p
}

/// A small linear sensor for the library's unit tests (a few per cent of
/// scale error, sub-degree angles, offsets of ~1000 nT).
#[cfg(test)]
pub(crate) fn unit_test_sensor() -> Params {
    Params {
        k: [vec![0.97], vec![0.98], vec![1.004]],
        alpha_deg: 0.3,
        beta_deg: -0.2,
        gamma_deg: 0.1,
        offset: [-1000.0, 800.0, -500.0],
    }
}
/// The true parameters of the `mag3300` profile (see
/// [`Bench::mag3300`](super::Bench::mag3300)).
///
/// Paper Table I with the angles read in degrees; the nonlinear coefficients
/// are Table I's, with `kz1` read as `1.5e-9` (not the printed `1.5e-6`) and
/// every nonlinear coefficient multiplied by [`MAG3300_NONLINEARITY_FACTOR`].
pub fn mag3300_params() -> Params {
    let mut p = table1_as_printed();
    p.k[2][1] = 1.5e-9;
    for k in &mut p.k {
        for c in &mut k[1..] {
            *c *= MAG3300_NONLINEARITY_FACTOR;
        }
    }
    p
}

/// Factor applied to Table I's nonlinear coefficients in the `mag3300`
/// profile.
///
/// As printed, Table I's `kx1, kx2, ky1, ky2` change the scale factors by
/// only ~2.5e-4 across ±50 000 nT (~12 nT), far too little to explain the
/// paper's fall from ~190 nT (linear) to ~65 nT (nonlinear); its
/// `kz1 = 1.5e-6` nT⁻¹ would be a 7 % change (~3600 nT), far too much, and
/// contradicts the text ("the nonlinearity coefficients of X-, Y- and Z-axis
/// are similar"), so we read it as `1.5e-9`. Keeping the printed pattern
/// (signs and relative sizes) and scaling all of them by this one factor
/// gives the nonlinear part of the error the size the paper's RMS figures
/// imply (linear − nonlinear, ~180 nT); the factor was tuned by running the
/// demo over many seeds.
pub const MAG3300_NONLINEARITY_FACTOR: f64 = 62.0;
