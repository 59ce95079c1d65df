use crate::calibrate::fit::starts::basis_from_start;
use crate::calibrate::problem::drift::DriftProblem;
use crate::calibrate::problem::scalar::{ScalarProblem, PLAIN};
use crate::model::covariate::DriftModel;
use crate::model::{BasisModel, Params, MAX_PARAMS};
use crate::numeric::accumulate::{has_avx, NormalEquations};
use crate::sim::simulate;
use crate::solve::lm::Problem;
use crate::solve::quadric;

pub(crate) fn problem_data(n: usize) -> (simulate::Samples, Params) {
    let mut truth = simulate::benchmark_sensor();
    truth.k[0][3] = 4.1e-18;
    truth.k[1][3] = -1.1e-18;
    truth.k[2][3] = 2.5e-18;
    let s = simulate::synthesize_random(&truth, n, 49_000.0, 1.0, &mut simulate::rng(3));
    (s, truth)
}

/// The AVX and the portable kernels give the same bits, for every
/// structure and chunks whose length is not a multiple of LANES.
#[test]
fn avx_and_portable_kernels_agree_exactly() {
    if !has_avx() {
        return;
    }
    let (s, truth) = problem_data(1008);
    let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
    let basis = basis_from_start(&s.m, &s.f, &start);
    for spec in [
        "offset",
        "diag",
        "linear",
        "poly3",
        "poly3,1,2",
        "diag-poly2",
    ] {
        let model = BasisModel {
            spec: spec.parse().unwrap(),
            basis,
        };
        let weights: Vec<f64> = (0..s.m.len()).map(|k| 0.5 + (k % 3) as f64).collect();
        let weighted = ScalarProblem {
            model,
            m: &s.m,
            f: &s.f,
            weights: Some(&weights),
        };
        let problem = ScalarProblem {
            weights: None,
            ..weighted
        };
        let prep = model.prepare(&model.from_params(&truth));
        let n = prep.n_params();
        // Chunk ends that leave a full pair of groups, a pair whose
        // second group is short, and a single short group.
        for len in [1003, 1005, 1007, 4, 3] {
            let m = &s.m[..len];
            let portable = problem
                .normal_chunk::<MAX_PARAMS, false, false, ()>(&prep, 0, m, &PLAIN, &mut ())
                .0
                .reduce(n);
            // SAFETY: has_avx() was checked above.
            let avx = unsafe {
                problem.normal_chunk_avx::<MAX_PARAMS, false, ()>(&prep, 0, m, &PLAIN, &mut ())
            }
            .0
            .reduce(n);
            assert_eq!(portable, avx, "{spec}, {len} samples");
        }
        let portable = problem
            .normal_chunk::<MAX_PARAMS, false, false, ()>(&prep, 0, &s.m, &PLAIN, &mut ())
            .0
            .reduce(n);
        let c0 = problem.cost_chunk::<false>(&prep, 0, &s.m, &PLAIN);
        // SAFETY: as above.
        let c1 = unsafe { problem.cost_chunk_avx::<false>(&prep, 0, &s.m, &PLAIN) };
        assert_eq!(c0.to_bits(), c1.to_bits(), "{spec}");
        assert_eq!(c0.to_bits(), portable.ssr.to_bits(), "{spec}");
    }
}

/// The lane kernels compute the normal equations of the per-sample
/// gradient of `BasisModel::magnitude` (to rounding: the sums are
/// grouped differently).
#[test]
fn lane_normal_equations_match_per_sample_sums() {
    let (s, truth) = problem_data(1001);
    let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
    let basis = basis_from_start(&s.m, &s.f, &start);
    let weights: Vec<f64> = (0..s.m.len()).map(|k| 0.5 + (k % 3) as f64).collect();
    for spec in ["offset", "linear", "poly3", "poly2,0,3"] {
        let model = BasisModel {
            spec: spec.parse().unwrap(),
            basis,
        };
        let p = model.from_params(&truth);
        let n = p.len();
        let problem = ScalarProblem {
            model,
            m: &s.m,
            f: &s.f,
            weights: Some(&weights),
        };
        let fast = problem.normal_equations(&p);
        let mut slow = NormalEquations::new(n);
        let mut g = vec![0.0; n];
        for (k, m) in s.m.iter().enumerate() {
            let mag = model.magnitude(&p, model.to_basis(*m), Some(&mut g));
            slow.add(&g, mag - s.f[k] / basis.f_scale, weights[k]);
        }
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-11 * (1.0 + a.abs().max(b.abs()));
        for i in 0..n {
            assert!(close(fast.jtr[i], slow.jtr[i]), "{spec} jtr[{i}]");
            for j in i..n {
                assert!(
                    close(fast.jtj[i * n + j], slow.jtj[i * n + j]),
                    "{spec} jtj"
                );
            }
        }
        assert!(close(fast.ssr, slow.ssr));
        assert!(close(problem.cost(&p), slow.ssr));
        assert_eq!(fast.count, s.m.len());
    }
}

/// The lane kernels of the drift problem compute the normal equations,
/// gradient and cost of the per-sample `DriftModel::magnitude` (to
/// rounding), for every structure, one and two covariates, orders 1
/// to 3, weighted, at a point with non-zero drifts, on a length that
/// leaves a short last group; the angle drift takes the per-sample
/// path.
#[test]
fn drift_lane_kernels_match_per_sample_sums() {
    use crate::model::covariate::{CovariateBasis, CovariateKind, CovariateSpec, DriftTerms};
    let (s, truth) = problem_data(2 * crate::numeric::accumulate::CHUNK + 1001);
    let n = s.m.len();
    let (_, start) = quadric::fit_ellipsoid(&s.m, &s.f).unwrap();
    let basis = basis_from_start(&s.m, &s.f, &start);
    let temp: Vec<f64> = (0..n).map(|k| 15.0 + 30.0 * k as f64 / n as f64).collect();
    let time: Vec<f64> = (0..n).map(|k| (k as f64 * 0.37).sin() * 100.0).collect();
    let weights: Vec<f64> = (0..n).map(|k| 0.5 + (k % 3) as f64).collect();
    let spec = |kind, order, terms: &str| CovariateSpec {
        kind,
        order,
        terms: terms.parse().unwrap(),
    };
    let tb = CovariateBasis {
        reference: 30.0,
        spread: 8.0,
    };
    let sb = CovariateBasis {
        reference: 0.0,
        spread: 70.0,
    };
    let cases: Vec<(&str, Vec<(CovariateSpec, CovariateBasis)>)> = vec![
        (
            "offset",
            vec![(spec(CovariateKind::Temperature, 2, "offset,scale"), tb)],
        ),
        (
            "diag",
            vec![(spec(CovariateKind::Temperature, 1, "scale"), tb)],
        ),
        (
            "linear",
            vec![(spec(CovariateKind::Temperature, 1, "offset,scale"), tb)],
        ),
        (
            "poly3",
            vec![
                (spec(CovariateKind::Temperature, 3, "offset,scale"), tb),
                (spec(CovariateKind::Time, 1, "offset"), sb),
            ],
        ),
        (
            "poly2,0,3",
            vec![(spec(CovariateKind::Temperature, 1, "offset,scale"), tb)],
        ),
        (
            "linear",
            vec![(
                spec(CovariateKind::Temperature, 1, "offset,scale,angles"),
                tb,
            )],
        ),
    ];
    let _ = DriftTerms::default();
    for (name, covs) in cases {
        let base = BasisModel {
            spec: name.parse().unwrap(),
            basis,
        };
        let model = DriftModel::new(base, &covs).unwrap();
        let np = model.n_params();
        let mut p = base.from_params(&truth);
        // Non-zero drifts of about 1e-3 of the static parameters.
        p.extend((0..np - p.len()).map(|k| 1e-3 * (k as f64 * 0.7 + 0.3).cos()));
        let problem = DriftProblem {
            model,
            m: &s.m,
            f: &s.f,
            covariates: [Some(&temp[..]), (covs.len() > 1).then_some(&time[..])],
            weights: Some(&weights),
        };
        assert_eq!(problem.lanes_apply(), !model.drifts_angles(), "{name}");
        let fast = problem.normal_equations(&p);
        let (jtr, ssr) = problem.gradient(&p);
        let cost = problem.cost(&p);
        let prep = base.prepare(&p[..model.n_static()]);
        let mut slow = NormalEquations::new(np);
        let mut g = vec![0.0; np];
        for k in 0..n {
            let w = model.scaled([temp[k], time[k]]);
            let mag = model.magnitude(&prep, &p, base.to_basis(s.m[k]), w, Some(&mut g));
            slow.add(&g, mag - s.f[k] / basis.f_scale, weights[k]);
        }
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-10 * (1.0 + a.abs().max(b.abs()));
        for i in 0..np {
            assert!(close(fast.jtr[i], slow.jtr[i]), "{name} jtr[{i}]");
            assert!(close(jtr[i], slow.jtr[i]), "{name} gradient[{i}]");
            for j in i..np {
                assert!(
                    close(fast.jtj[i * np + j], slow.jtj[i * np + j]),
                    "{name} jtj[{i},{j}]: {} vs {}",
                    fast.jtj[i * np + j],
                    slow.jtj[i * np + j]
                );
            }
        }
        assert!(close(fast.ssr, slow.ssr), "{name} ssr");
        assert!(close(ssr, slow.ssr) && close(cost, slow.ssr), "{name} cost");
        assert_eq!(fast.count, n);
    }
}
