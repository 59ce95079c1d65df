use crate::calibrate::fit::options::{FitOptions, FitReport};
use crate::calibrate::fit::scalar::fit_weighted;
use crate::calibrate::problem::drift::DriftProblem;
use crate::calibrate::problem::scalar::ScalarProblem;
use crate::calibrate::problem::scores::{score_blocks_by_rows, Scores};
use crate::calibrate::uncertainty::hac::{
    batch_long_run, hac_internal, inverse, score_pass, window_stride,
};
use crate::calibrate::uncertainty::jackknife::{jackknife_internal, jackknife_refit};
use crate::calibrate::uncertainty::method::{
    hac_block, is_time_series, jackknife_bounds, SeMethod, HAC_WINDOWS, SPARSE_RUN,
};
use crate::calibrate::uncertainty::{attach_drift, attach_static};
use crate::model::covariate::{CovariateBasis, CovariateSpec, DriftModel, MAX_COVARIATES};
use crate::model::{BasisModel, ModelSpec, Params};
use crate::numeric::accumulate::CHUNK;
use crate::sim::simulate::{rng, synthesize, synthesize_random};
use crate::solve::lm::{LmOptions, Problem};
use nalgebra::DMatrix;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};

/// A linear sensor (Table I's scale factors, angles and offsets).
fn linear_truth() -> Params {
    Params {
        k: [vec![0.9668], vec![0.9813], vec![1.0036]],
        alpha_deg: -0.06628,
        beta_deg: -0.01718,
        gamma_deg: -0.25009,
        offset: [-1009.3, -799.2, -829.7],
    }
}

/// The linear parameters in the order of `param_names`.
fn linear_vector(p: &Params) -> Vec<f64> {
    let mut v: Vec<f64> = p.k.iter().map(|k| k[0]).collect();
    v.extend([p.alpha_deg, p.beta_deg, p.gamma_deg]);
    v.extend(p.offset);
    v
}

/// The problem of a linear fit to `(m, f)` at its optimum.
fn fitted(m: &[[f64; 3]], f: &[f64]) -> (FitReport, BasisModel) {
    let rep = fit_weighted(m, f, None, &FitOptions::new(ModelSpec::LINEAR)).unwrap();
    let model = BasisModel {
        spec: rep.model,
        basis: rep.basis,
    };
    (rep, model)
}

/// The Bartlett sum by its definition, `Σ_{|l|<M} (1 − |l|/M) Σ_k s_k
/// s_{k+l}ᵀ`, from all the scores at once.
fn naive_long_run(problem: &dyn Scores, p: &[f64], lags: usize) -> Vec<f64> {
    let n = problem.samples();
    let np = p.len();
    let mut s = Vec::new();
    let mut u = Vec::new();
    problem.rows(p, &[(0, n)], Some(&mut s), &mut u);
    let mut o = vec![0.0; np * np];
    for l in 0..lags.min(n) {
        let w = 1.0 - l as f64 / lags as f64;
        for k in 0..n - l {
            for i in 0..np {
                for j in 0..np {
                    let v = s[k * np + i] * s[(k + l) * np + j];
                    o[i * np + j] += w * v;
                    if l > 0 {
                        o[j * np + i] += w * v;
                    }
                }
            }
        }
    }
    o
}

/// The batch sums of every `L` consecutive blocks of `block` samples,
/// from the scores one by one (`rows`): `(1/L) Σ_e W_e W_eᵀ` over every
/// window end `e` (blocks outside the data zero).
fn naive_batches(problem: &dyn Scores, p: &[f64], block: usize, len: usize) -> Vec<f64> {
    let n = problem.samples();
    let np = p.len();
    let mut sc = Vec::new();
    let mut u = Vec::new();
    problem.rows(p, &[(0, n)], Some(&mut sc), &mut u);
    let nb = n.div_ceil(block);
    let mut o = vec![0.0; np * np];
    for e in 0..nb + len - 1 {
        let lo = (e + 1).saturating_sub(len) * block;
        let hi = ((e + 1) * block).min(n);
        let w: Vec<f64> = (0..np)
            .map(|j| (lo..hi).map(|k| sc[k * np + j]).sum())
            .collect();
        for i in 0..np {
            for j in 0..np {
                o[i * np + j] += w[i] * w[j] / len as f64;
            }
        }
    }
    o
}

/// `a` and `b` agree to `tol` relative to the geometric mean of their
/// diagonals (P × P).
fn assert_close(a: &[f64], b: &[f64], np: usize, tol: f64, what: &str) {
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let scale = (b[(i / np) * (np + 1)] * b[(i % np) * (np + 1)]).sqrt();
        assert!(
            (x - y).abs() <= tol * scale,
            "{what}, entry {i}: {x} vs {y}"
        );
    }
}

/// A linear fit to a log with correlated residuals (AR(1), 0.95) of
/// `n` samples, weighted or not, and the drift problem of the same
/// samples with a temperature ramp.
#[allow(clippy::type_complexity)]
fn correlated(n: usize) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>, Vec<f64>, FitReport) {
    let truth = linear_truth();
    let s = synthesize_random(&truth, n, 49_000.0, 5.0, &mut rng(4));
    let (rep, _) = fitted(&s.m, &s.f);
    let mut f = s.f.clone();
    let mut e = 0.0;
    let mut r = rng(5);
    for v in f.iter_mut() {
        e = 0.95 * e + r.random_range(-3.0..3.0);
        *v += e;
    }
    let w: Vec<f64> = (0..n)
        .map(|k| {
            if k % 13 == 5 {
                0.0
            } else {
                r.random_range(0.5..2.0)
            }
        })
        .collect();
    let temp: Vec<f64> = (0..n).map(|k| 20.0 + 10.0 * k as f64 / n as f64).collect();
    (s.m, f, w, temp, rep)
}

/// The linear model of `rep` with a linear temperature drift (centred on
/// 25, scaled by 3) and parameters: `rep`'s, drift terms 1e-3, 2e-3, ….
fn temperature_drift(rep: &FitReport) -> (DriftModel, Vec<f64>) {
    use crate::model::covariate::{CovariateKind, DriftTerms};
    let base = BasisModel {
        spec: rep.model,
        basis: rep.basis,
    };
    let spec = CovariateSpec {
        kind: CovariateKind::Temperature,
        order: 1,
        terms: DriftTerms::default(),
    };
    let tb = CovariateBasis {
        reference: 25.0,
        spread: 3.0,
    };
    let drift = DriftModel::new(base, &[(spec, tb)]).unwrap();
    let mut pd = rep.internal.clone();
    pd.extend((0..drift.n_params() - pd.len()).map(|j| 1e-3 * (j as f64 + 1.0)));
    (drift, pd)
}

/// The HAC pass (lane kernels, pieces joined across their boundaries)
/// gives the Bartlett sum of the definition with blocks of one sample,
/// for bandwidths below the piece size, above it and M = 1; every
/// `window_stride(M)`-th window is within 3 % on the diagonal at
/// M = 700 (N = 7378); with larger blocks, the batch sums of the scores
/// one by one; and the lag-1 residual correlation of all pairs.
#[test]
fn hac_pass_matches_the_definition() {
    let n = 3 * CHUNK + 1234;
    let (m, f, _, _, rep) = correlated(n);
    let model = BasisModel {
        spec: rep.model,
        basis: rep.basis,
    };
    let problem = ScalarProblem {
        model,
        m: &m,
        f: &f,
        weights: None,
    };
    let p = &rep.internal;
    let pass = score_pass(&problem, p, 1, 1);
    for lags in [1, 7, 700, 2 * CHUNK + 5] {
        let fast = batch_long_run(&pass.pieces(), 9, lags, 1);
        let slow = naive_long_run(&problem, p, lags);
        assert_close(&fast, &slow, 9, 1e-9, &format!("M = {lags}"));
        if lags == 700 {
            let strided = batch_long_run(&pass.pieces(), 9, lags, window_stride(lags));
            for i in 0..9 {
                let (a, b) = (strided[i * 10], slow[i * 10]);
                assert!(
                    (a - b).abs() <= 0.03 * b,
                    "M = {lags}, diagonal {i}: {a} vs {b}"
                );
            }
        }
    }
    for block in [2, 3, 4, 10, 97] {
        let pass = score_pass(&problem, p, block, block);
        assert_eq!(pass.len(), n.div_ceil(block) * 9);
        for len in [1, 4] {
            let fast = batch_long_run(&pass.pieces(), 9, len, 1);
            let slow = naive_batches(&problem, p, block, len);
            assert_close(&fast, &slow, 9, 1e-9, &format!("block {block}, L = {len}"));
        }
    }
    let mut u = Vec::new();
    problem.rows(p, &[(0, n)], None, &mut u);
    let naive =
        u.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / u.iter().map(|v| v * v).sum::<f64>();
    for block in [1, 97] {
        let pass = score_pass(&problem, p, block, block);
        let streamed = pass.lag / pass.sq;
        assert!((naive - streamed).abs() < 1e-12, "{naive} vs {streamed}");
    }
    assert!(naive > 0.3, "{naive}");
}

/// The window products of [`batch_long_run`] (lane kernels with the
/// parameter count rounded up to a compiled size, or one window at a
/// time above 48) are `(q/L) Σ_e W_e W_eᵀ` of the definition, for block
/// sums in uneven pieces, windows of one block and of several, strided.
#[test]
fn window_products_match_the_definition() {
    let mut r = rng(31);
    for np in [5, 9, 15, 20, 40, 60] {
        let nb = 9001;
        let flat: Vec<f64> = (0..nb * np).map(|_| r.random_range(-1.0..1.0)).collect();
        let cut = [0, 17, 4096, 4100, nb].map(|b| b * np);
        let pieces: Vec<&[f64]> = cut.windows(2).map(|w| &flat[w[0]..w[1]]).collect();
        for (len, q) in [(1, 1), (3, 1), (130, 2), (200, 3)] {
            let fast = batch_long_run(&pieces, np, len, q);
            let mut slow = vec![0.0; np * np];
            for e in (0..nb + len - 1).step_by(q) {
                let (lo, hi) = ((e + 1).saturating_sub(len), (e + 1).min(nb));
                let w: Vec<f64> = (0..np)
                    .map(|j| (lo..hi).map(|b| flat[b * np + j]).sum())
                    .collect();
                for i in 0..np {
                    for j in 0..np {
                        slow[i * np + j] += w[i] * w[j] * q as f64 / len as f64;
                    }
                }
            }
            assert_close(&fast, &slow, np, 1e-10, &format!("P = {np}, L = {len}"));
        }
    }
}

/// The lane kernels of the HAC pass give the sums of the per-sample
/// path (`rows`), weighted (with zero weights) or not, for the scalar
/// and the drift problem, blocks of 1 to 97 samples (all of them, or
/// the first 4 or 5 of each), spans that start inside the data and end
/// mid-group.
#[test]
fn hac_lane_kernels_match_the_per_sample_path() {
    let n = 2 * CHUNK + 777;
    let (m, f, w, temp, rep) = correlated(n);
    let base = BasisModel {
        spec: rep.model,
        basis: rep.basis,
    };
    let (drift, pd) = temperature_drift(&rep);
    let mut covariates = [None; MAX_COVARIATES];
    covariates[0] = Some(&temp[..]);
    for weights in [None, Some(&w[..])] {
        let scalar = ScalarProblem {
            model: base,
            m: &m,
            f: &f,
            weights,
        };
        let drifting = DriftProblem {
            model: drift,
            m: &m,
            f: &f,
            covariates,
            weights,
        };
        let cases: [(&dyn Scores, &[f64]); 2] = [(&scalar, &rep.internal), (&drifting, &pd)];
        for (problem, p) in cases {
            let np = p.len();
            for (block, take) in [
                (1, 1),
                (2, 2),
                (3, 3),
                (4, 4),
                (16, 16),
                (97, 97),
                (16, 4),
                (97, 5),
            ] {
                for (s, e) in [(0, n), (block * 7, n - 2), (block * 11, block * 11 + 5)] {
                    let fast = problem.score_blocks(p, s, e, (block, take));
                    let slow = score_blocks_by_rows(problem, p, s, e, (block, take));
                    let (fast_sums, slow_sums) = (fast.flat(), slow.flat());
                    assert_eq!(fast_sums.len(), slow_sums.len());
                    let scale = slow_sums.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                    for (a, b) in fast_sums.iter().zip(&slow_sums) {
                        assert!(
                            (a - b).abs() <= 1e-12 * scale,
                            "P = {np}, block {block}, {s}..{e}: {a} vs {b}"
                        );
                    }
                    for (a, b) in [
                        (fast.sq, slow.sq),
                        (fast.lag, slow.lag),
                        (fast.first[0], slow.first[0]),
                        (fast.last[0], slow.last[0]),
                    ] {
                        assert!((a - b).abs() <= 1e-12 * slow.sq.max(1e-300), "{a} vs {b}");
                    }
                }
            }
        }
    }
}

/// The drift fit's fused pass ([`DriftProblem::normal_equations_fused`]):
/// each jackknife block's normal equations and the HAC sums (the first
/// pass's, and all samples' when it takes only some) are those of the
/// separate passes at the same point to 1e-12 relative, weighted or not,
/// for blocks of 1, 3 (split between chunks) and the first 4 of 16.
/// Then a drift fit asked for the jackknife or the sandwich keeps the
/// sums of its last stage and reports the standard errors of the
/// separate passes: to rounding where the sums are at the optimum (LM,
/// below the warm start), within 1e-4 where they are at the chord
/// stage's first step, a fraction of a standard error from it.
#[test]
fn fused_drift_sums_match_the_separate_passes() {
    use crate::calibrate::fit::covariates::fit_covariates;
    use crate::calibrate::fit::options::CovariateInput;
    let n = 9 * CHUNK + 333;
    let (m, f, w, temp, rep) = correlated(n);
    let (drift, pd) = temperature_drift(&rep);
    let spec = drift.covariates[0].expect("a temperature term").0;
    let mut covariates = [None; MAX_COVARIATES];
    covariates[0] = Some(&temp[..]);
    let np = pd.len();
    let close = |a: &[f64], b: &[f64], what: &str| {
        assert_eq!(a.len(), b.len(), "{what}");
        let scale = b.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-12 * scale, "{what}: {x} vs {y}");
        }
    };
    for weights in [None, Some(&w[..])] {
        let problem = DriftProblem {
            model: drift,
            m: &m,
            f: &f,
            covariates,
            weights,
        };
        let spans = jackknife_bounds(n, np);
        for bt in [(1, 1), (3, 3), (16, 4)] {
            let (parts, hac) = problem.normal_equations_fused(&pd, &spans, Some(bt));
            assert_eq!(parts.len(), spans.len());
            for (part, &(s, e)) in parts.iter().zip(&spans) {
                let alone = problem.block_normal_equations(&pd, s, e);
                close(&part.jtj, &alone.jtj, "block JᵀJ");
                close(&part.jtr, &alone.jtr, "block Jᵀr");
                close(&[part.ssr], &[alone.ssr], "block Σr²");
                assert_eq!(part.count, alone.count);
            }
            let (first, all) = hac.expect("the lane kernels apply");
            let checks = [(Some(first), bt.1), (all, bt.0)];
            assert_eq!(checks[1].0.is_some(), bt.1 < bt.0);
            for (sums, take) in checks {
                let Some(sums) = sums else { continue };
                let alone = score_pass(&problem, &pd, bt.0, take);
                close(&sums.flat(), &alone.flat(), "HAC block sums");
                close(&[sums.sq, sums.lag], &[alone.sq, alone.lag], "HAC lag sums");
            }
        }
    }
    let input = [CovariateInput {
        spec,
        column: "T",
        unit: "C",
        values: &temp,
    }];
    let columns = [(spec, &temp[..])];
    for size in [n, 60_000] {
        let (m, f, _, temp, _) = correlated(size);
        let input = [CovariateInput {
            values: &temp,
            ..input[0]
        }];
        let columns = [(columns[0].0, &temp[..])];
        for method in [SeMethod::Jackknife, SeMethod::Hac] {
            let options = FitOptions {
                se: Some(method),
                ..FitOptions::new(ModelSpec::LINEAR)
            };
            let fused = fit_covariates((&m, &f, None), &input, &options, true).unwrap();
            let kept = fused.scores.as_ref().expect("the drift stage's sums");
            match method {
                SeMethod::Hac => assert!(kept.hac.is_some()),
                _ => assert!(kept.blocks.is_some()),
            }
            let mut plain = fused.clone();
            plain.scores = None;
            let mut with = fused;
            for r in [&mut with, &mut plain] {
                attach_drift(r, (&m, &f, None), &columns, method, true);
                assert_eq!(r.se.as_ref().unwrap().method, method);
            }
            let tol = if size > crate::calibrate::fit::options::WARM_START_ABOVE {
                1e-4
            } else {
                1e-10
            };
            let (a, b) = (with.std_errors.unwrap(), plain.std_errors.unwrap());
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= tol * y, "{size} {method}: {x} vs {y}");
            }
        }
    }
}

/// The HAC sums formed inside the normal-equations pass are those of
/// the pass of their own (to rounding: chunks of CHUNK samples join
/// where the pieces did), for blocks of 1, 2, 3 (split between
/// chunks) and the first 4 of 16, correlated and weighted samples; and
/// a warm-started fit asked for the sandwich (`FitOptions::se`) keeps
/// the sums at its optimum and reports the standard errors of the
/// sandwich attached to the plain fit.
#[test]
fn fused_hac_sums_match_the_separate_pass() {
    let n = 9 * CHUNK + 333;
    let (m, f, w, _, rep) = correlated(n);
    let model = BasisModel {
        spec: rep.model,
        basis: rep.basis,
    };
    let p = &rep.internal;
    for weights in [None, Some(&w[..])] {
        let problem = ScalarProblem {
            model,
            m: &m,
            f: &f,
            weights,
        };
        for bt in [(1, 1), (2, 2), (3, 3), (16, 4)] {
            let (ne, fused) = problem.normal_equations_scored(p, bt);
            assert_eq!(ne, problem.normal_equations(p), "{bt:?}");
            let alone = score_pass(&problem, p, bt.0, bt.1);
            let (fused_sums, alone_sums) = (fused.flat(), alone.flat());
            assert_eq!(fused_sums.len(), alone_sums.len(), "{bt:?}");
            assert_eq!((fused.start, fused.end, fused.base), (0, n, 0));
            let scale = alone_sums.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (a, b) in fused_sums.iter().zip(&alone_sums) {
                assert!((a - b).abs() <= 1e-13 * scale, "{bt:?}: {a} vs {b}");
            }
            for (a, b) in [(fused.sq, alone.sq), (fused.lag, alone.lag)] {
                assert!((a - b).abs() <= 1e-12 * alone.sq, "{bt:?}: {a} vs {b}");
            }
        }
    }
    let truth = linear_truth();
    let s = synthesize_random(&truth, 50_000, 49_000.0, 5.0, &mut rng(23));
    let options = FitOptions {
        se: Some(SeMethod::Hac),
        ..FitOptions::new(ModelSpec::LINEAR)
    };
    let fused = fit_weighted(&s.m, &s.f, None, &options).unwrap();
    let kept = fused.scores.as_ref().and_then(|s| s.hac.as_ref());
    let kept = kept.expect("the sums of the last stage");
    assert_eq!(kept.len(), s.m.len().div_ceil(hac_block(s.m.len())) * 9);
    let with = crate::calibrate::fit::fit(&s, &options).unwrap();
    assert_eq!(with.se.as_ref().unwrap().method, SeMethod::Hac);
    let (mut plain, _) = fitted(&s.m, &s.f);
    assert!(plain.scores.is_none());
    attach_static(&mut plain, (&s.m, &s.f, None), SeMethod::Hac, false);
    assert_eq!(with.internal, plain.internal);
    let (a, b) = (with.std_errors.unwrap(), plain.std_errors.unwrap());
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-12 * y, "{x} vs {y}");
    }
}

/// The ratio, per parameter, of the mean reported standard error to the
/// spread of the estimates over repetitions, for each method.
fn se_over_spread(
    reps: usize,
    data: &dyn Fn(u64) -> (Vec<[f64; 3]>, Vec<f64>),
    methods: &[SeMethod],
) -> Vec<Vec<f64>> {
    let truth = linear_vector(&linear_truth());
    let mut est: Vec<Vec<f64>> = Vec::new();
    let mut se_sum = vec![vec![0.0; truth.len()]; methods.len()];
    for seed in 0..reps as u64 {
        let (m, f) = data(seed);
        let (rep, _) = fitted(&m, &f);
        est.push(linear_vector(&rep.params));
        for (k, &method) in methods.iter().enumerate() {
            let mut r = rep.clone();
            attach_static(&mut r, (&m, &f, None), method, false);
            assert_eq!(r.se.as_ref().unwrap().method, method);
            for (a, b) in se_sum[k].iter_mut().zip(r.std_errors.as_ref().unwrap()) {
                *a += b;
            }
        }
    }
    let spread: Vec<f64> = (0..truth.len())
        .map(|j| {
            let mean = est.iter().map(|e| e[j]).sum::<f64>() / reps as f64;
            (est.iter().map(|e| (e[j] - mean).powi(2)).sum::<f64>() / (reps - 1) as f64).sqrt()
        })
        .collect();
    se_sum
        .iter()
        .map(|s| {
            (0..truth.len())
                .map(|j| s[j] / reps as f64 / spread[j])
                .collect()
        })
        .collect()
}

/// Independent noise: all three methods match the spread of the
/// estimates over 300 repetitions (ratio 0.85-1.15 for every parameter).
#[test]
fn all_methods_match_the_spread_on_independent_noise() {
    let truth = linear_truth();
    let data = |seed: u64| {
        let s = synthesize_random(&truth, 400, 49_000.0, 5.0, &mut rng(1000 + seed));
        (s.m, s.f)
    };
    let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
    let ratios = se_over_spread(300, &data, &methods);
    for (method, r) in methods.iter().zip(&ratios) {
        eprintln!("iid noise, {method}: {r:.3?}");
        assert!(
            r.iter().all(|x| (0.85..=1.15).contains(x)),
            "{method}: {r:?}"
        );
    }
}

/// A slow turn over the sphere (a spiral of 12 turns from pole to pole)
/// in a 49 000 nT field, `n` samples, readings without noise and the
/// reference with AR(1) noise of correlation `rho` between neighbours
/// (marginal standard deviation 5 nT).
fn ar1_log(n: usize, rho: f64, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>) {
    let b: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            let t = (k as f64 + 0.5) / n as f64;
            let z = 1.0 - 2.0 * t;
            let a = 12.0 * std::f64::consts::TAU * t;
            let r = (1.0 - z * z).sqrt();
            [r * a.cos(), r * a.sin(), z].map(|x| x * 49_000.0)
        })
        .collect();
    let mut g = rng(seed);
    let s = synthesize(&linear_truth(), &b, 0.0, &mut g);
    let sd = 5.0 * (1.0 - rho * rho).sqrt();
    let e0: f64 = StandardNormal.sample(&mut g);
    let mut e = 5.0 * e0;
    let f =
        s.f.iter()
            .map(|f| {
                let z: f64 = StandardNormal.sample(&mut g);
                e = rho * e + sd * z;
                f + e
            })
            .collect();
    (s.m, f)
}

/// AR(1) residuals with correlation 0.9 along a slowly turning log of
/// 8000 samples: the iid formula is about √((1 + ρ)/(1 − ρ)) = 4.4
/// times too small (measured 0.22-0.23 of the spread over 400
/// repetitions), the block jackknife matches the spread (0.85-1.15;
/// measured 0.96-1.13), the HAC sandwich is within 0.80-1.15.
#[test]
fn hac_and_jackknife_match_the_spread_on_ar1_residuals() {
    let data = |seed: u64| ar1_log(8000, 0.9, 5000 + seed);
    let (m, f) = data(0);
    assert!(is_time_series(&m, false));
    let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
    let ratios = se_over_spread(400, &data, &methods);
    for (method, r) in methods.iter().zip(&ratios) {
        eprintln!("AR(1) 0.9, {method}: {r:.3?}");
    }
    assert!(
        ratios[0].iter().all(|x| (0.15..=0.35).contains(x)),
        "iid: {:?}",
        ratios[0]
    );
    // The Bartlett kernel's weights 1 - l/M shrink the lagged sums:
    // with M = 103 the variance is short by about Σ|l|ρ^l / Σρ^|l| / M
    // ≈ 9 % for ρ = 0.9 (measured 0.84-0.91 of the spread here).
    assert!(
        ratios[1].iter().all(|x| (0.80..=1.15).contains(x)),
        "hac: {:?}",
        ratios[1]
    );
    assert!(
        ratios[2].iter().all(|x| (0.85..=1.15).contains(x)),
        "jackknife: {:?}",
        ratios[2]
    );
    let _ = f;
}

/// The HAC sandwich with the fit's own `JᵀJ` as its bread gives the
/// figures of the bread recomputed at the optimum; on 2^17 samples
/// with independent noise it sums the scores in blocks of 2 (batch
/// means with at least that bandwidth), within 2 % of the Bartlett sum
/// over every window with blocks of one sample.
#[test]
fn hac_reuses_the_fits_bread_and_caps_the_windows() {
    let truth = linear_truth();
    let n = 1 << 17;
    let s = synthesize_random(&truth, n, 49_000.0, 5.0, &mut rng(21));
    let (rep, model) = fitted(&s.m, &s.f);
    assert!(rep.jtj.is_some());
    let mut reused = rep.clone();
    attach_static(&mut reused, (&s.m, &s.f, None), SeMethod::Hac, false);
    let mut fresh = rep.clone();
    fresh.jtj = None;
    attach_static(&mut fresh, (&s.m, &s.f, None), SeMethod::Hac, false);
    let (a, b) = (reused.std_errors.unwrap(), fresh.std_errors.unwrap());
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-9 * y, "{x} vs {y}");
    }
    let problem = ScalarProblem {
        model,
        m: &s.m,
        f: &s.f,
        weights: None,
    };
    let p = &rep.internal;
    let lags = reused.se.as_ref().unwrap().lags.unwrap();
    let block = hac_block(n);
    assert_eq!(block, 2);
    assert!(lags >= block && lags % block == 0, "lags {lags}");
    let every = score_pass(&problem, p, 1, 1);
    let all = batch_long_run(&every.pieces(), 9, lags, 1);
    let blocks = score_pass(&problem, p, block, block);
    let capped = batch_long_run(&blocks.pieces(), 9, lags / block, 1);
    assert_eq!(blocks.len(), HAC_WINDOWS * 9);
    for i in 0..9 {
        let (x, y) = (capped[i * 10], all[i * 10]);
        assert!((x - y).abs() <= 0.02 * y, "diagonal {i}: {x} vs {y}");
    }
}

/// On a long log with independent noise (2^19 samples, blocks of 8)
/// the HAC pass stops after the first 4 samples of every block
/// (bandwidth 4): its covariance is within 3 % on the diagonal of the
/// batch means over every sample, and its residual correlation within
/// 0.01 of the one over all pairs.
#[test]
fn hac_on_a_long_log_with_short_memory_evaluates_a_fraction() {
    let truth = linear_truth();
    let n = 1 << 19;
    let s = synthesize_random(&truth, n, 49_000.0, 5.0, &mut rng(22));
    let (rep, model) = fitted(&s.m, &s.f);
    let problem = ScalarProblem {
        model,
        m: &s.m,
        f: &s.f,
        weights: None,
    };
    let p = &rep.internal;
    let block = hac_block(n);
    assert_eq!(block, 8);
    let (c, lags, rho) = hac_internal(&problem, p, rep.jtj.as_deref(), None).unwrap();
    assert_eq!(lags, SPARSE_RUN);
    let all = score_pass(&problem, p, block, block);
    let dense = batch_long_run(&all.pieces(), 9, 1, 1);
    let b = inverse(&DMatrix::from_row_slice(9, 9, rep.jtj.as_ref().unwrap())).unwrap();
    let o = DMatrix::from_row_slice(9, 9, &dense);
    let d = &b * o * &b * (n as f64 / (n - 9) as f64);
    for i in 0..9 {
        let (x, y) = (c[(i, i)], d[(i, i)]);
        assert!((x - y).abs() <= 0.03 * y, "diagonal {i}: {x} vs {y}");
    }
    assert!((rho - all.lag / all.sq).abs() < 0.01, "{rho}");
}

/// The one-step jackknife reaches the LM refits' estimates: its
/// standard errors are within 1 % of the refits'.
#[test]
fn one_step_jackknife_matches_lm_refits() {
    let (m, f) = ar1_log(3000, 0.9, 77);
    let (rep, model) = fitted(&m, &f);
    let problem = ScalarProblem {
        model,
        m: &m,
        f: &f,
        weights: None,
    };
    let p = &rep.internal;
    let one = jackknife_internal(&problem, p, 20).unwrap();
    let refit = jackknife_refit(&problem, None, p, 20, &LmOptions::default());
    for i in 0..p.len() {
        let (a, b) = (one[(i, i)].sqrt(), refit[(i, i)].sqrt());
        assert!((a - b).abs() <= 0.01 * b, "parameter {i}: {a} vs {b}");
    }
}
