use crate::calibrate::fit::options::FitOptions;
use crate::calibrate::fit::scalar::fit_weighted;
use crate::calibrate::problem::scalar::RESIDUAL_BLOCK;
use crate::calibrate::robust::fit_robust;
use crate::calibrate::robust::options::{
    f32_down, robust_scale, Flagged, RobustOptions, TopList, MAD_TO_SIGMA,
};
use crate::calibrate::robust::scale::{
    fused_scale, masked_median, masked_scale, Block, Fitter, Rejection, Residuals, Window,
};
use crate::model::metrics;
use crate::sim::simulate::unit_test_sensor as sensor;
use crate::sim::simulate::{random_fields, rng, synthesize};
use crate::{ModelSpec, Params};
use rayon::prelude::*;

/// 300 clean samples at 2 nT noise plus 6 with the reference off by
/// 300–800 nT.
fn data() -> (Vec<[f64; 3]>, Vec<f64>, Vec<usize>) {
    let mut r = rng(21);
    let mut d = synthesize(
        &sensor(),
        &random_fields(300, 49_000.0, &mut r),
        2.0,
        &mut r,
    );
    let bad = vec![7, 50, 120, 121, 200, 299];
    for (j, &i) in bad.iter().enumerate() {
        d.f[i] += if j % 2 == 0 { 300.0 } else { -800.0 } + 50.0 * j as f64;
    }
    (d.m, d.f, bad)
}

#[test]
fn rejection_finds_the_outliers_and_recovers_the_offsets() {
    let (m, f, bad) = data();
    let opts = FitOptions::new(ModelSpec::LINEAR);
    let plain = fit_weighted(&m, &f, None, &opts).unwrap();
    let lines: Vec<u64> = (0..m.len() as u64).map(|i| i + 2).collect();
    let rob = fit_robust(
        &m,
        &f,
        Some(&lines),
        &opts,
        &RobustOptions {
            reject_sigma: Some(5.0),
            ..RobustOptions::default()
        },
    )
    .unwrap();
    let mut rejected: Vec<usize> = rob.summary.rejected.iter().map(|x| x.index).collect();
    rejected.sort();
    assert_eq!(rejected, bad);
    assert_eq!(
        rob.summary.rejected[0].line,
        Some(rob.summary.rejected[0].index as u64 + 2)
    );
    assert!(rob
        .summary
        .rejected
        .iter()
        .all(|x| x.residual.abs() > 250.0));
    let err = |p: &Params| {
        (0..3)
            .map(|i| (p.offset[i] - sensor().offset[i]).abs())
            .fold(0.0, f64::max)
    };
    assert!(err(&rob.report.params) < 3.0, "{}", err(&rob.report.params));
    assert!(err(&plain.params) > 2.0 * err(&rob.report.params));
    assert!(
        (rob.summary.scale - 2.0).abs() < 0.5,
        "{}",
        rob.summary.scale
    );
    assert_eq!(rob.report.n, 300 - bad.len());
}

#[test]
fn huber_down_weights_the_outliers() {
    let (m, f, bad) = data();
    let opts = FitOptions::new(ModelSpec::LINEAR);
    let rob = fit_robust(&m, &f, None, &opts, &RobustOptions::default()).unwrap();
    assert!(rob.summary.rejected.is_empty());
    let top: Vec<usize> = rob.summary.downweighted[..bad.len()]
        .iter()
        .map(|x| x.index)
        .collect();
    for i in &bad {
        assert!(
            top.contains(i),
            "{i} not among the most down-weighted {top:?}"
        );
        assert!(rob.weight(*i) < 0.05, "weight {}", rob.weight(*i));
    }
    assert!(rob.summary.fits > 2);
}

/// The robust scale of a large table (bracketed medians over the
/// lane kernel's residuals) is the sorted one of the Applier's
/// residuals, with and without a mask.
#[test]
fn masked_scale_at_scale_matches_a_sort() {
    let mut r = rng(8);
    let d = synthesize(
        &sensor(),
        &random_fields(300_001, 49_000.0, &mut r),
        2.0,
        &mut r,
    );
    let opts = FitOptions::new(ModelSpec::LINEAR);
    let report = crate::calibrate::fit::fit(&d, &opts).unwrap();
    let fitter = Fitter {
        m: &d.m,
        f: &d.f,
        options: &opts,
        covariates: &[],
        force: false,
    };
    let res = metrics::residuals(&report.params, &d.m, &d.f);
    let n = d.m.len();
    for kept in [
        vec![true; n],
        (0..n).map(|i| i % 3 != 1).collect::<Vec<bool>>(),
        // Skewed: the kept rows are mostly those with positive residuals.
        (0..n).map(|i| res[i] > 0.0 || i % 7 == 1).collect(),
        // An even count.
        (0..n).map(|i| i != 17).collect(),
    ] {
        let got = fitter.scale(&report, &kept).unwrap();
        let r: Vec<f64> = (0..res.len())
            .filter(|&i| kept[i])
            .map(|i| res[i])
            .collect();
        let want = robust_scale(&r);
        assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
        // The one-pass median and MAD: the same selections, the same
        // value as the two passes and as the sort of the same residuals.
        let count = kept.iter().filter(|&&k| k).count();
        let row = |i: usize| res[i];
        let pass = |block: &Block<'_>| {
            res.par_chunks(RESIDUAL_BLOCK)
                .enumerate()
                .fold(Window::default, |mut acc, (b, r)| {
                    block(&mut acc, b * RESIDUAL_BLOCK, r);
                    acc
                })
                .reduce(Window::default, Window::merge)
        };
        let residuals = Residuals {
            row: &row,
            n,
            pass: &pass,
        };
        let (fused, none) =
            fused_scale(&residuals, &kept, count, None).expect("the pilot's windows hold");
        assert!(none.is_empty());
        let med = masked_median(&residuals, &kept, count, &|x| x);
        let two = MAD_TO_SIGMA * masked_median(&residuals, &kept, count, &|x| (x - med).abs());
        assert_eq!(fused, two);
        assert_eq!(fused, want);
        // The rejection sorted in the same pass: the rows whose state
        // at `σ s` differs from `kept`, as a direct test of every row
        // finds them (thresholds where many rows lie near the bounds,
        // and an `allowed` mask that admits two rows in three).
        // (a robust fit keeps only admitted rows).
        let admits = |i: usize| i % 3 != 2;
        let within: Vec<bool> = (0..n).map(|i| kept[i] && admits(i)).collect();
        let count = within.iter().filter(|&&k| k).count();
        for sigma in [0.5, 1.0, 3.0] {
            let rj = Rejection {
                sigma,
                admits: &admits,
            };
            let (s, mut flips) =
                fused_scale(&residuals, &within, count, Some(&rj)).expect("windows hold");
            flips.sort_unstable();
            let direct: Vec<usize> = (0..n)
                .filter(|&i| (admits(i) && res[i].abs() <= sigma * s) != within[i])
                .collect();
            assert!(
                flips == direct,
                "sigma {sigma}: {} vs {} flips",
                flips.len(),
                direct.len()
            );
            let (s2, mut flips2) = masked_scale(&residuals, &within, Some(&rj));
            flips2.sort_unstable();
            assert!(s2 == s && flips2 == direct, "sigma {sigma}");
        }
    }
    // A pilot unlike the kept rows (every pilot row kept, three in four
    // of the others only with a positive residual): no value from the
    // pilot's windows, and the two-pass fallback's value.
    let kept: Vec<bool> = (0..n).map(|i| res[i] > 0.0 || i % 4 == 0).collect();
    let got = fitter.scale(&report, &kept).unwrap();
    let r: Vec<f64> = (0..n).filter(|&i| kept[i]).map(|i| res[i]).collect();
    let want = robust_scale(&r);
    assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
    // The fallback's own pass for the rejection: the same rows as a
    // direct test (the residuals here are the Applier's, as `res`).
    let all = |_: usize| true;
    let rj = Rejection {
        sigma: 2.0,
        admits: &all,
    };
    let (s, mut flips) = fitter.scale_and_flips(&report, &kept, Some(&rj)).unwrap();
    assert_eq!(s, got);
    flips.sort_unstable();
    let direct: Vec<usize> = (0..n)
        .filter(|&i| (res[i].abs() <= 2.0 * s) != kept[i])
        .collect();
    assert!(
        flips.len().abs_diff(direct.len()) <= 2,
        "{} vs {}",
        flips.len(),
        direct.len()
    );
}

/// The bounded list of flagged samples (as [`Flags`] collects each): the `cap` largest residuals
/// among the rows where `flagged` holds (largest first, ties in input
/// order: the head of a stable sort of all of them), their count, and
/// their count by weight tenths. One parallel pass; no list longer than
/// twice `cap` per task exists.
fn flagged_list(
    n: usize,
    flagged: &(dyn Fn(usize) -> bool + Sync),
    flag: &(dyn Fn(usize) -> Flagged + Sync),
    cap: usize,
) -> (Vec<Flagged>, usize, [usize; 10]) {
    (0..n)
        .into_par_iter()
        .fold(TopList::default, |mut acc, i| {
            if flagged(i) {
                acc.push(flag(i), cap);
            }
            acc
        })
        .reduce(TopList::default, |a, b| a.merge(b, cap))
        .finish(cap)
}

/// The bounded list is the head of the full list sorted largest
/// residual first (ties in input order), with the full count and a
/// histogram of all flagged rows' weights.
#[test]
fn flagged_list_is_the_head_of_the_sorted_list() {
    let n = 200_003;
    // Residuals with many ties (a few distinct magnitudes, both signs).
    let res = |i: usize| ((i * 7919) % 613) as f64 * if i % 2 == 0 { 1.0 } else { -0.5 };
    let flag = |i: usize| Flagged {
        index: i,
        line: Some(i as u64 + 2),
        residual: res(i),
        weight: 1.0 / (1.0 + res(i).abs()),
    };
    let flagged = |i: usize| i % 5 != 3 && res(i) != 0.0;
    let mut all: Vec<Flagged> = (0..n).filter(|&i| flagged(i)).map(flag).collect();
    all.sort_by(|a, b| b.residual.abs().total_cmp(&a.residual.abs()));
    for cap in [0, 1, 1000, 50_000, n] {
        let (list, count, hist) = flagged_list(n, &flagged, &flag, cap);
        assert_eq!(count, all.len());
        assert_eq!(list.len(), cap.min(all.len()));
        assert_eq!(list[..], all[..list.len()], "cap {cap}");
        assert_eq!(hist.iter().sum::<usize>(), count);
        let below = all.iter().filter(|x| x.weight < 0.1).count();
        assert_eq!(hist[0], below);
    }
}

#[test]
fn single_precision_weights_stay_below_one() {
    for w in [
        0.0,
        1.0,
        0.5,
        1.0 - 1e-9,
        1.0 - 1e-12,
        0.3,
        1e-30,
        0.999_999_97,
    ] {
        let x = f32_down(w);
        assert!(f64::from(x) <= w, "{w}");
        assert_eq!(f64::from(x) < 1.0, w < 1.0, "{w}");
        assert!((f64::from(x) - w).abs() <= 1.2e-7 * w, "{w}");
    }
    assert_eq!(f32_down(0.0), 0.0);
    assert_eq!(f32_down(1.0), 1.0);
}

#[test]
fn scale_is_sigma_for_gaussian_noise() {
    let mut r = rng(3);
    use rand_distr::{Distribution, Normal};
    let n = Normal::new(0.0, 3.0).unwrap();
    let v: Vec<f64> = (0..20_000).map(|_| n.sample(&mut r)).collect();
    assert!((robust_scale(&v) - 3.0).abs() < 0.1);
}
