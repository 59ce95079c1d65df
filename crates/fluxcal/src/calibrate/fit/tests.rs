use crate::calibrate::fit::drift::median_of;
use crate::calibrate::fit::fit;
use crate::calibrate::fit::options::{
    DirectionSpread, FitOptions, FitReport, WARM_START_ABOVE, WARM_START_SAMPLES,
};
use crate::calibrate::fit::scalar::fit_weighted;
use crate::calibrate::problem::tests::problem_data;
use crate::model::{ModelSpec, Params};
use crate::sim::simulate::{random_fields, rng};
use crate::solve::lm::WARM_SE_TOL;

/// `options`' fit without a warm start: the continuation on all samples.
fn fit_exact(m: &[[f64; 3]], f: &[f64], w: Option<&[f64]>, options: &FitOptions) -> FitReport {
    let exact = FitOptions {
        warm_start: false,
        ..options.clone()
    };
    fit_weighted(m, f, w, &exact).unwrap()
}

/// A fit gives the same bits with one thread and with two: the chunks
/// and the order of the reduction do not depend on the threads.
/// The bracketed median is the sorted one, for odd and even counts,
/// ties, and values whose pilot misleads (every pilot value huge).
#[test]
fn median_of_matches_a_sort() {
    use rand::RngExt;
    let mut r = rng(4);
    let sorted_median = |v: &[f64]| {
        let mut w = v.to_vec();
        w.sort_by(f64::total_cmp);
        let n = w.len();
        if n % 2 == 1 {
            w[n / 2]
        } else {
            0.5 * (w[n / 2 - 1] + w[n / 2])
        }
    };
    for n in [1, 2, 7, 1 << 17, (1 << 17) + 1, 300_000, 300_001] {
        let v: Vec<f64> = (0..n).map(|_| r.random::<f64>() * 40.0 + 280.0).collect();
        assert_eq!(median_of(&v).to_bits(), sorted_median(&v).to_bits(), "{n}");
        let ties: Vec<f64> = v.iter().map(|x| (x * 2.0).round()).collect();
        assert_eq!(median_of(&ties), sorted_median(&ties), "{n} with ties");
    }
    let n = 400_000;
    let step = n >> 16;
    let odd: Vec<f64> = (0..n)
        .map(|i| {
            if i % step == 0 {
                1e9 + i as f64
            } else {
                i as f64
            }
        })
        .collect();
    assert_eq!(median_of(&odd), sorted_median(&odd));
}

#[test]
fn fit_is_bit_identical_for_one_and_two_threads() {
    let (s, _) = problem_data(3 * crate::numeric::accumulate::CHUNK + 123);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| fit(&s, &FitOptions::new(ModelSpec::poly(3).unwrap())))
            .unwrap()
    };
    let (a, b) = (run(1), run(2));
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.internal), bits(&b.internal));
    assert_eq!(a.params, b.params);
    assert_eq!(a.rms_after.to_bits(), b.rms_after.to_bits());
    assert_eq!(a.stages, b.stages);
    assert_eq!(a.covariance, b.covariance);
    assert_eq!(a.iterations, b.iterations);
}

/// Above `WARM_START_ABOVE` samples the warm-started fit reaches the
/// optimum of the continuation on all samples: the same RMS to 1e-10
/// and every parameter within 1e-2 of its standard error (its
/// all-sample stage stops within `WARM_SE_TOL` = 5e-3); its result is
/// below the linear fit's; and it is the same bits on one thread and
/// on two.
#[test]
fn warm_start_reaches_the_optimum_of_the_full_continuation() {
    let n = WARM_START_ABOVE + 20_011;
    let (s, _) = problem_data(n);
    let spec = ModelSpec::poly(3).unwrap();
    let warm = fit(&s, &FitOptions::new(spec)).unwrap();
    let exact = fit_exact(&s.m, &s.f, None, &FitOptions::new(spec));
    assert!(exact.stages.iter().all(|st| st.samples == n));
    let sub = n.div_ceil(n.div_ceil(WARM_START_SAMPLES));
    let samples: Vec<usize> = warm.stages.iter().map(|st| st.samples).collect();
    assert_eq!(samples, [sub, sub, sub, sub, sub, n], "{:?}", warm.stages);
    assert!(warm.termination.converged() && exact.termination.converged());
    let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
    assert!(rel < 1e-10, "{} vs {}", warm.rms_after, exact.rms_after);
    let se = exact.std_errors.as_ref().unwrap();
    // In the order of `param_names` for the full structure.
    let flat = |p: &Params| {
        let mut v: Vec<f64> = p.k.concat();
        v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
        v.extend(p.offset);
        v
    };
    let (a, b) = (flat(&warm.params), flat(&exact.params));
    for (i, name) in exact.param_names.iter().enumerate() {
        assert!(
            (a[i] - b[i]).abs() <= 2.0 * WARM_SE_TOL * se[i],
            "{name}: {} vs {} (se {})",
            a[i],
            b[i],
            se[i]
        );
    }
    let linear = fit(&s, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
    assert_eq!(linear.stages.last().unwrap().samples, n);
    assert!(warm.rms_after < linear.rms_after);
    // The raw directions are measured about the ellipsoid's centre in
    // both paths (the subsample's in the warm one).
    assert!((warm.directions.raw - exact.directions.raw).abs() < 0.01);
    assert!((warm.directions.calibrated - exact.directions.calibrated).abs() < 0.01);

    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| fit(&s, &FitOptions::new(spec)))
        .unwrap();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&one.internal), bits(&warm.internal));
    assert_eq!(one.stages, warm.stages);
    assert_eq!(one.covariance, warm.covariance);
}

/// A subsample that is not like the rest of the data (its rows from
/// another sensor state): its poly3 optimum fits all samples worse than
/// its linear one, so linear is refined on all samples first, and the
/// fit still reaches the optimum of the exact path.
#[test]
fn an_unrepresentative_subsample_falls_back_to_the_all_sample_linear_stage() {
    let n = WARM_START_ABOVE + 20_011;
    let (mut s, _) = problem_data(n);
    for k in crate::numeric::accumulate::subsample_indices(n, WARM_START_SAMPLES) {
        // A strongly nonlinear x axis (up to 250 nT at 50 000 nT) on
        // the subsample only.
        let x = s.m[k][0];
        s.m[k][0] = x * (1.0 + 1e-7 * x);
    }
    let spec = ModelSpec::poly(3).unwrap();
    let warm = fit(&s, &FitOptions::new(spec)).unwrap();
    let full: Vec<&str> = warm
        .stages
        .iter()
        .filter(|st| st.samples == n)
        .map(|st| st.model.as_str())
        .collect();
    assert_eq!(full, ["linear", "poly3"], "{:?}", warm.stages);
    let exact = fit_exact(&s.m, &s.f, None, &FitOptions::new(spec));
    assert!(warm.termination.converged());
    let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
    assert!(rel < 1e-9, "{} vs {}", warm.rms_after, exact.rms_after);
    let linear = fit(&s, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
    assert!(warm.rms_after <= linear.rms_after);
}

/// The parameters of a (non-offset) fit in the order of its
/// `param_names`: scale coefficients per axis, the angles when the
/// structure has them, the offsets.
fn paper_vector(r: &FitReport) -> Vec<f64> {
    let p = &r.params;
    let mut v: Vec<f64> = p.k.concat();
    if r.model.structure == crate::model::Structure::Full {
        v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
    }
    v.extend(p.offset);
    assert_eq!(v.len(), r.param_names.len());
    v
}

/// Above `WARM_START_ABOVE`, separate fits stay nested (each reaches its
/// optimum), per-axis orders and the diag structure reach the optimum
/// of the full continuation, and so does a weighted fit.
#[test]
fn warm_started_fits_are_nested_and_match_the_exact_path() {
    let n = WARM_START_ABOVE + 20_011;
    let (s, _) = problem_data(n);
    let mut last = f64::INFINITY;
    for name in ["linear", "poly1", "poly2", "poly3"] {
        let rep = fit(&s, &FitOptions::new(name.parse().unwrap())).unwrap();
        assert_eq!(rep.stages.last().unwrap().samples, n);
        assert!(
            rep.rms_after <= last * (1.0 + 1e-12),
            "{name}: {} after {last}",
            rep.rms_after
        );
        last = rep.rms_after;
    }
    let weights: Vec<f64> = (0..n).map(|k| 0.5 + (k % 3) as f64).collect();
    for (spec, w) in [
        ("poly3,1,2", None),
        ("diag-poly2", None),
        ("poly3", Some(&weights[..])),
    ] {
        let options = FitOptions::new(spec.parse().unwrap());
        let warm = fit_weighted(&s.m, &s.f, w, &options).unwrap();
        let exact = fit_exact(&s.m, &s.f, w, &options);
        assert_ne!(
            warm.stages.len(),
            exact.stages.len(),
            "{spec}: warm start used"
        );
        // Weighted, the unweighted RMS reported is not the objective, so
        // stopping points within WARM_SE_TOL standard errors of each
        // other change it to first order, not second.
        // (3.0e-9 measured for the weighted case.)
        let tol = if w.is_some() { 1e-8 } else { 1e-9 };
        let rel = (warm.rms_after - exact.rms_after).abs() / exact.rms_after;
        assert!(
            rel < tol,
            "{spec}: {} vs {}",
            warm.rms_after,
            exact.rms_after
        );
        let se = exact.std_errors.as_ref().unwrap();
        let (a, b) = (paper_vector(&warm), paper_vector(&exact));
        for i in 0..se.len() {
            assert!(
                (a[i] - b[i]).abs() <= 2.0 * WARM_SE_TOL * se[i],
                "{spec} {}: {} vs {} (se {})",
                exact.param_names[i],
                a[i],
                b[i],
                se[i]
            );
        }
    }
}

#[test]
fn collapse_of_directions_is_detected() {
    let mut r = rng(3);
    let m = random_fields(500, 49_000.0, &mut r);
    let good = DirectionSpread::measure(&Params::identity(), [0.0; 3], &m);
    assert!(good.raw < 0.1 && (good.calibrated - good.raw).abs() < 1e-12);
    assert!(!good.collapsed());
    // Offsets far outside the readings: every calibrated vector points one way.
    let mut far = Params::identity();
    far.offset = [1e9, 0.0, 0.0];
    let bad = DirectionSpread::measure(&far, [0.0; 3], &m);
    assert!(bad.calibrated > 0.999, "{bad:?}");
    assert!(bad.collapsed());
}
