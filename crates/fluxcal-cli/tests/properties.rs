//! Property tests (proptest) over random sensors, orientations and values:
//! a fit recovers a calibration whose out-of-sample error is at the noise
//! level; a calibration file round-trips every finite f64 bit for bit; the
//! same seed simulates the same bytes; fits are identical for any thread count.

use fluxcal::format::{CalibrationFile, Uncertainty, FORMAT, VERSION};
use fluxcal::model::{norm, ModelSpec, Params, Structure};
use fluxcal::sim::simulate::{
    random_fields, random_fields_varying, record, rng, synthesize, synthesize_random, Bench,
    RecordOptions, Samples, Strategy as SimStrategy,
};
use fluxcal::{fit, FitOptions};
use proptest::prelude::*;
use std::path::Path;

/// A fluxgate-like sensor: scale factors near 1, small non-orthogonality,
/// offsets up to 2000 nT and, for `poly`, a cubic scale-factor nonlinearity
/// of up to about 1e-3 relative at 49 000 nT (the size of paper Table I's).
fn sensor(poly: bool) -> impl Strategy<Value = Params> {
    let axis = (
        0.9..1.1f64,
        -2e-8..2e-8f64,
        -4e-13..4e-13f64,
        -8e-18..8e-18f64,
    );
    (
        [axis.clone(), axis.clone(), axis],
        [-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64],
        [-2000.0..2000.0f64, -2000.0..2000.0f64, -2000.0..2000.0f64],
    )
        .prop_map(move |(k, angles, offset)| Params {
            k: k.map(
                |(k0, k1, k2, k3)| {
                    if poly {
                        vec![k0, k1, k2, k3]
                    } else {
                        vec![k0]
                    }
                },
            ),
            alpha_deg: angles[0],
            beta_deg: angles[1],
            gamma_deg: angles[2],
            offset,
        })
}

/// RMS of `|B| - F` of `params` applied to `data` (plain mean square root:
/// the noise-level comparison needs no eq. 8 correction).
fn rms_applied(params: &Params, data: &Samples) -> f64 {
    let ap = params.applier();
    let ss: f64 = data
        .m
        .iter()
        .zip(&data.f)
        .map(|(m, f)| (norm(ap.apply(*m)) - f).powi(2))
        .sum();
    (ss / data.m.len() as f64).sqrt()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    /// simulate → fit → apply on a fresh run of the same sensor: the
    /// calibrated magnitudes scatter about the reference at the noise level
    /// (1 nT per axis gives about 1 nT on the magnitude).
    #[test]
    fn fit_then_apply_is_at_the_noise_level(
        truth in sensor(true),
        poly in any::<bool>(),
        varying in any::<bool>(),
        seed in any::<u64>(),
    ) {
        let truth = if poly { truth } else {
            Params { k: truth.k.map(|k| vec![k[0]]), ..truth }
        };
        let noise = 1.0;
        let mut r = rng(seed);
        let fields = |r: &mut _| if varying {
            random_fields_varying(600, 20_000.0, 60_000.0, r)
        } else {
            random_fields(600, 49_000.0, r)
        };
        let train_fields = fields(&mut r);
        let train = synthesize(&truth, &train_fields, noise, &mut r);
        let check_fields = fields(&mut r);
        let check = synthesize(&truth, &check_fields, noise, &mut r);
        prop_assert_eq!(train.m.len(), 600);
        let model = if poly { ModelSpec::poly(3).unwrap() } else { ModelSpec::LINEAR };
        let report = fit(&train, &FitOptions::new(model)).unwrap();
        let raw = rms_applied(&Params::identity(), &check);
        let after = rms_applied(&report.params, &check);
        prop_assert!(raw > 50.0, "the sensor is not off calibration: raw RMS {}", raw);
        prop_assert!(
            (0.8 * noise..1.25 * noise).contains(&after),
            "out-of-sample RMS {} nT is not at the {} nT noise level (raw {}, in-sample {})",
            after, noise, raw, report.rms_after
        );
    }
}

/// Any finite f64, subnormals, zeros of both signs and extremes included.
fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>().prop_filter("finite", |v| v.is_finite()),
        Just(0.0),
        Just(-0.0),
        Just(f64::MAX),
        Just(f64::MIN),
        Just(f64::MIN_POSITIVE),
        Just(5e-324),
        Just(0.1 + 0.2),
    ]
}

/// A non-orthogonality angle, degrees: zeros of both signs, tiny and
/// arbitrary values within ±45°.
fn angle() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(-0.0),
        Just(5e-324),
        Just(0.1 + 0.2),
        -45.0..45.0f64
    ]
}

/// A scale factor k0 that keeps the calibration matrix well conditioned.
fn scale() -> impl Strategy<Value = f64> {
    prop_oneof![Just(1.0), Just(0.1 + 0.2 + 0.7), 0.5..2.0f64, -2.0..-0.5f64]
}

fn calibration_file() -> impl Strategy<Value = CalibrationFile> {
    let k = || prop::collection::vec(finite(), 1..=4);
    (
        [k(), k(), k()],
        // Angles and scale factors k0 within what a calibration file may
        // hold (the reader refuses a singular calibration matrix), extremes
        // everywhere else.
        [angle(), angle(), angle()],
        [finite(), finite(), finite()],
        prop::option::of([finite(), finite(), finite()]),
        // A calibration file's units are one of the known names.
        prop::sample::select(fluxcal::format::KNOWN_UNITS).prop_map(String::from),
        [scale(), scale(), scale()],
    )
        .prop_map(|(mut k, angles, offset, se, units, k0)| {
            for i in 0..3 {
                k[i][0] = k0[i];
            }
            let orders = k.clone().map(|k| k.len() - 1);
            let model = ModelSpec {
                structure: Structure::Full,
                orders,
            };
            // Standard errors are not negative (the reader refuses them).
            let uncertainty = se.map(|se| Uncertainty {
                k: k.clone()
                    .map(|k| k.iter().map(|v| (v * 0.5).abs()).collect()),
                alpha_deg: Some(se[0].abs()),
                beta_deg: Some(se[1].abs()),
                gamma_deg: None,
                offset: se.map(f64::abs),
                names: (0..model.n_params()).map(|i| format!("p{i}")).collect(),
                correlation: (0..model.n_params())
                    .map(|i| {
                        (0..model.n_params())
                            .map(|j| if i == j { 1.0 } else { se[2] })
                            .collect()
                    })
                    .collect(),
                dependence: None,
            });
            CalibrationFile {
                format: FORMAT.into(),
                version: VERSION,
                covariates: None,
                alignment: None,
                layout: None,
                model: model.to_string(),
                units,
                params: Params {
                    k,
                    alpha_deg: angles[0],
                    beta_deg: angles[1],
                    gamma_deg: angles[2],
                    offset,
                },
                uncertainty,
                fit: None,
            }
        })
}

/// Every f64 of the parameters, in a fixed order, as bits (so that -0.0 and
/// 0.0 differ).
fn bits(p: &Params) -> Vec<u64> {
    p.k.iter()
        .flatten()
        .chain([&p.alpha_deg, &p.beta_deg, &p.gamma_deg])
        .chain(&p.offset)
        .map(|v| v.to_bits())
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// save → load of a calibration file gives back every value bit for bit.
    #[test]
    fn calibration_file_round_trips_bit_for_bit(file in calibration_file(), id in any::<u32>()) {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("properties");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("cal-{id}.json"));
        file.write(&path).unwrap();
        let back = CalibrationFile::read(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        prop_assert_eq!(bits(&back.params), bits(&file.params));
        let se_bits = |u: &Option<Uncertainty>| u.as_ref().map(|u| {
            u.offset.iter().chain(u.k.iter().flatten()).chain(u.correlation.iter().flatten())
                .map(|v| v.to_bits()).collect::<Vec<_>>()
        });
        prop_assert_eq!(se_bits(&back.uncertainty), se_bits(&file.uncertainty));
        prop_assert_eq!(back, file);
    }
}

/// `fluxcal simulate`'s output for a mag3300 bench carrying `truth`.
fn simulate(truth: &Params, strategy: &SimStrategy, seed: u64) -> String {
    let mut bench = Bench::mag3300();
    bench.fluxgate.params = truth.clone();
    record(&bench, &RecordOptions::new(*strategy), seed)
        .unwrap()
        .to_csv_string()
}

fn strategy() -> impl Strategy<Value = SimStrategy> {
    prop_oneof![
        (50..300usize).prop_map(|n| SimStrategy::Random { n }),
        (any::<bool>(), 2.0..10.0f64).prop_map(|(raw, dwell_s)| SimStrategy::Symmetric {
            step_deg: 90.0,
            dwell_s,
            raw,
        }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    /// The same seed simulates byte-identical output; another seed does not.
    #[test]
    fn same_seed_same_bytes(truth in sensor(true), how in strategy(), seed in any::<u64>()) {
        let a = simulate(&truth, &how, seed);
        let b = simulate(&truth, &how, seed);
        prop_assert!(a == b, "two runs with seed {} differ", seed);
        let c = simulate(&truth, &how, seed.wrapping_add(1));
        prop_assert!(a != c, "seeds {} and {} give the same output", seed, seed.wrapping_add(1));
    }

    /// A fit gives the same bits whatever the number of threads (the sums are
    /// reduced in a fixed order), so results reproduce on any machine.
    #[test]
    fn fit_is_identical_for_any_thread_count(truth in sensor(true), seed in any::<u64>()) {
        // Enough samples for the accumulation to split into several chunks.
        let data = synthesize_random(&truth, 20_000, 49_000.0, 1.0, &mut rng(seed));
        let options = FitOptions::new(ModelSpec::poly(3).unwrap());
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| fit(&data, &options).unwrap())
        };
        let one = run(1);
        let three = run(3);
        prop_assert_eq!(bits(&one.params), bits(&three.params));
        prop_assert_eq!(one.rms_after.to_bits(), three.rms_after.to_bits());
    }
}
