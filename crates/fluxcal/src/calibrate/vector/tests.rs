use crate::calibrate::fit::options::FitOptions;
use crate::calibrate::problem::scores::ScoreBlocks;
use crate::calibrate::problem::scores::Scores;
use crate::calibrate::uncertainty::method::SeMethod;
use crate::calibrate::vector::fit::{fit_vector, fit_vector_se, stage, vector_start};
use crate::calibrate::vector::fused::{Fused, WithFused};
use crate::calibrate::vector::moments::Moments;
use crate::calibrate::vector::problem::{VectorFit, VectorProblem};
use crate::calibrate::vector::sinks::Want;
use crate::model::alignment::{derivative_axes, rotate, rotate_back, rotation};
use crate::model::covariate::{
    CovariateBasis, CovariateKind, CovariateSpec, DriftModel, DriftTerms, MAX_COVARIATES,
};
use crate::model::{Basis, BasisModel, ModelSpec, Params};
use crate::numeric::accumulate::{CHUNK, LANES};
use crate::samples::SampleView;
use crate::samples::VectorReference;
use crate::sim::simulate::{mag3300_params, record_coil, CoilOptions, CoilRecording};
use crate::solve::lm::{levenberg_marquardt, LmOptions, Problem, WARM_DAMPING};

/// The moment normal equations (two lane groups per update, a partial
/// group at each chunk's end) give the bits of one sample's features at
/// a time through `lane_normal`, for every static structure.
#[test]
fn moment_lanes_match_the_one_sample_features() {
    let run = record_coil(&mag3300_params(), &CoilOptions::default(), 5).unwrap();
    let basis = Basis {
        center: [-1000.0, -800.0, -820.0],
        radius: 40_000.0,
        f_scale: 40_000.0,
    };
    for spec in ["offset", "diag", "linear", "poly1", "poly2,0,3", "poly3"] {
        let base = BasisModel {
            spec: spec.parse().unwrap(),
            basis,
        };
        let mut p = base.from_params(&mag3300_params());
        p.extend([0.2, -0.1, 0.3]);
        let nd = base.spec.n_params();
        let th = [p[nd], p[nd + 1], p[nd + 2]];
        let moments = Moments::new(&base, &p, &derivative_axes(th));
        let rot = rotation(th);
        let inv_fs = 1.0 / basis.f_scale;
        macro_rules! check {
            ($($k:literal)*) => {
                match moments.l + 3 {
                    $($k => {
                        // 2 chunks, the last one ending in a partial group.
                        let n = crate::numeric::accumulate::CHUNK + 4 * LANES + 3;
                        let m: Vec<[f64; 3]> = (0..n).map(|k| run.m[k % run.m.len()]).collect();
                        let b_ref: Vec<[f64; 3]> =
                            (0..n).map(|k| run.b_ref[k % run.b_ref.len()]).collect();
                        let problem = VectorProblem {
                            model: DriftModel::new(base, &[]).unwrap(),
                            m: &m,
                            b_ref: &b_ref,
                            covariates: [None; MAX_COVARIATES],
                        };
                        let fast = problem.moment_gram::<$k, ()>(&moments, &rot, inv_fs, &()).0;
                        let slow = crate::numeric::accumulate::lane_normal::<_, $k, _>(&m, |k, x| {
                            let target = rotate_back(&rot, b_ref[k]).map(|v| v * inv_fs);
                            let (phi, r) = moments.features::<$k>(base.to_basis(*x), target);
                            (phi, r, 1.0)
                        });
                        assert_eq!(fast, slow, "{spec}");
                    })*
                    w => unreachable!("{w} features"),
                }
            };
        }
        check!(9 10 11 12 13 14 15 16 17 18)
    }
}

/// The analytic Jacobian `J̃` of every residual against central finite
/// differences, for static and drifting models (angles drifting too),
/// with the alignment angles away from zero.
#[test]
fn vector_jacobian_matches_finite_differences() {
    let run = record_coil(&mag3300_params(), &CoilOptions::default(), 5).unwrap();
    let m = &run.m[..40];
    let b_ref = &run.b_ref[..40];
    let temps: Vec<f64> = (0..40).map(|k| 20.0 + 0.3 * k as f64).collect();
    let basis = Basis {
        center: [-1000.0, -800.0, -820.0],
        radius: 40_000.0,
        f_scale: 40_000.0,
    };
    for (spec, drift) in [
        ("offset", false),
        ("diag", true),
        ("linear", false),
        ("poly3", false),
        ("poly2,0,3", true),
        ("poly1", true),
    ] {
        let base = BasisModel {
            spec: spec.parse().unwrap(),
            basis,
        };
        let covs = if drift {
            let terms = if base.spec.structure == crate::model::Structure::Full {
                "offset,scale,angles"
            } else {
                "offset,scale"
            };
            vec![(
                CovariateSpec {
                    kind: CovariateKind::Temperature,
                    order: 2,
                    terms: terms.parse::<DriftTerms>().unwrap(),
                },
                CovariateBasis {
                    reference: 25.0,
                    spread: 3.0,
                },
            )]
        } else {
            vec![]
        };
        let model = DriftModel::new(base, &covs).unwrap();
        let mut columns = [None; MAX_COVARIATES];
        if drift {
            columns[0] = Some(&temps[..]);
        }
        let problem = VectorProblem {
            model,
            m,
            b_ref,
            covariates: columns,
        };
        let mut p = base.from_params(&mag3300_params());
        p.resize(model.n_params(), 0.0);
        p.extend([0.2, -0.1, 0.3]);
        for (j, pj) in p.iter_mut().enumerate() {
            *pj += 0.01 * (j as f64 + 1.0).sin();
        }
        let n = p.len();
        let at = problem.at(&p);
        for k in [0, 7, 31] {
            let mut jac = vec![[0.0; 3]; n];
            problem.sample(&at, k, Some(&mut jac));
            for j in 0..n {
                let h = 1e-6;
                let mut pp = p.clone();
                pp[j] += h;
                let rp = problem.residuals(&pp)[k];
                pp[j] -= 2.0 * h;
                let rm = problem.residuals(&pp)[k];
                // Residuals are in reference units and frame; J̃ is in
                // basis units and the sensor frame.
                let fd = [0, 1, 2].map(|a| (rp[a] - rm[a]) / (2.0 * h) / basis.f_scale);
                let analytic = rotate(&at.rot, jac[j]);
                for a in 0..3 {
                    assert!(
                        (analytic[a] - fd[a]).abs() < 1e-7,
                        "{spec}: d r{a}/d {} analytic {} fd {}",
                        j,
                        analytic[a],
                        fd[a]
                    );
                }
            }
        }
        // The normal equations are those of the reference-frame
        // residuals, and the moment form (static models) gives the
        // explicit Jacobian's sums to rounding.
        let ne = problem.normal_equations(&p);
        let explicit = problem.explicit_normal_equations(&p);
        let scale = explicit.jtj.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (a, b) in ne.jtj.iter().zip(&explicit.jtj) {
            assert!((a - b).abs() <= 1e-11 * scale, "{spec}: jtj {a} vs {b}");
        }
        let gscale = explicit.jtr.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (a, b) in ne.jtr.iter().zip(&explicit.jtr) {
            assert!((a - b).abs() <= 1e-10 * gscale, "{spec}: jtr {a} vs {b}");
        }
        assert_eq!(ne.count, explicit.count);
        let r = problem.residuals(&p);
        let ssr: f64 = r
            .iter()
            .flatten()
            .map(|v| (v / basis.f_scale).powi(2))
            .sum();
        assert!((ne.ssr - ssr).abs() <= 1e-12 * ssr, "{spec}");
        assert!((problem.cost(&p) - ssr).abs() <= 1e-12 * ssr, "{spec}");
        assert_eq!(ne.count, 3 * m.len());
    }
}

/// A coil run of a linear sensor, `directions` × 13 magnitudes (5–65
/// µT) with noiseless readings and reference, then AR(1) noise of correlation `rho`
/// between neighbouring rows (marginal standard deviation 5 nT, one
/// independent series per axis) added to the readings. The same grid
/// for every seed; `seed` draws the noise.
fn ar1_coil(directions: usize, rho: f64, seed: u64) -> CoilRecording {
    use rand_distr::{Distribution, StandardNormal};
    let options = CoilOptions {
        directions,
        noise_nt: 0.0,
        reference_noise_nt: 0.0,
        reference_misalignment_deg: [0.5, -0.3, 0.4],
        ..CoilOptions::default()
    };
    // A linear sensor: the linear model then leaves only the noise.
    let sensor = Params {
        k: [vec![1.02], vec![0.97], vec![1.01]],
        alpha_deg: 0.3,
        beta_deg: -0.2,
        gamma_deg: 0.4,
        offset: [800.0, -500.0, 300.0],
    };
    let mut run = record_coil(&sensor, &options, 11).unwrap();
    let mut g = crate::sim::simulate::rng(seed);
    let sd = 5.0 * (1.0 - rho * rho).sqrt();
    let mut e = [0.0; 3].map(|_: f64| {
        let z: f64 = StandardNormal.sample(&mut g);
        5.0 * z
    });
    for m in run.m.iter_mut() {
        for a in 0..3 {
            let z: f64 = StandardNormal.sample(&mut g);
            e[a] = rho * e[a] + sd * z;
            m[a] += e[a];
        }
    }
    run
}

/// The calibration (paper units, `param_names` order) and alignment
/// (degrees) of a vector fit, and their standard errors.
fn estimates(fit: &VectorFit) -> (Vec<f64>, Vec<f64>) {
    let r = &fit.report;
    let mut v = r.model.values(&r.params);
    v.extend(fit.summary.alignment.angles_deg);
    let mut se = r.std_errors.clone().unwrap();
    se.extend(fit.summary.alignment.std_errors_deg.unwrap());
    (v, se)
}

/// Per method, the ratio of the mean reported standard error to the
/// spread of the estimates over `reps` coil runs of `ar1_coil(_, rho,
/// _)`, for the 9 linear parameters and the 3 alignment angles.
fn vector_se_over_spread(reps: usize, rho: f64, methods: &[SeMethod]) -> Vec<Vec<f64>> {
    let frame = ["bx", "by", "bz"].map(String::from);
    let options = FitOptions::new(ModelSpec::LINEAR);
    let mut est: Vec<Vec<Vec<f64>>> = vec![Vec::new(); methods.len()];
    let mut se_sum = vec![vec![0.0; 12]; methods.len()];
    for seed in 0..reps as u64 {
        let run = ar1_coil(300, rho, 900 + seed);
        for (k, &method) in methods.iter().enumerate() {
            let reference = VectorReference {
                values: run.b_ref.clone(),
                columns: frame.clone(),
            };
            let view = SampleView {
                reference: Some(&reference),
                ..SampleView::new(&run.m, &run.f)
            };
            let fit = fit_vector_se(view, &[], &options, Some((method, true))).unwrap();
            let summary = fit.report.se.as_ref().unwrap();
            assert_eq!(summary.method, method);
            assert_eq!(summary.iid_std_errors.len(), 9);
            assert_eq!(
                fit.summary.alignment.iid_std_errors_deg.is_some(),
                method != SeMethod::Iid
            );
            let (v, se) = estimates(&fit);
            for (a, b) in se_sum[k].iter_mut().zip(&se) {
                *a += b;
            }
            est[k].push(v);
        }
    }
    (0..methods.len())
        .map(|k| {
            (0..12)
                .map(|j| {
                    let e = &est[k];
                    let mean = e.iter().map(|x| x[j]).sum::<f64>() / reps as f64;
                    let var =
                        e.iter().map(|x| (x[j] - mean).powi(2)).sum::<f64>() / (reps - 1) as f64;
                    se_sum[k][j] / reps as f64 / var.sqrt()
                })
                .collect()
        })
        .collect()
}

/// AR(1) noise (ρ = 0.9) on the readings of a coil run (3900 rows, 13
/// magnitudes per direction), 200 repetitions: the iid formula is far
/// too small (measured in the README's "Standard errors"), the block
/// jackknife and the HAC sandwich with the 3 × P per-sample Jacobian
/// match the spread of the 9 calibration parameters and 3 alignment
/// angles within 0.85–1.15.
#[test]
fn vector_standard_errors_match_the_spread_on_ar1_noise() {
    let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
    let ratios = vector_se_over_spread(200, 0.9, &methods);
    for (method, r) in methods.iter().zip(&ratios) {
        eprintln!("vector, AR(1) 0.9, {method}: {r:.3?}");
    }
    assert!(ratios[0].iter().all(|x| *x < 0.5), "iid: {:?}", ratios[0]);
    for k in 1..3 {
        assert!(
            ratios[k].iter().all(|x| (0.85..=1.15).contains(x)),
            "{}: {:?}",
            methods[k],
            ratios[k]
        );
    }
}

/// Independent noise on the same coil runs: all three methods match the
/// spread (0.85–1.15, 200 repetitions).
#[test]
fn vector_standard_errors_match_the_spread_on_independent_noise() {
    let methods = [SeMethod::Iid, SeMethod::Hac, SeMethod::Jackknife];
    let ratios = vector_se_over_spread(200, 0.0, &methods);
    for (method, r) in methods.iter().zip(&ratios) {
        eprintln!("vector, independent noise, {method}: {r:.3?}");
        assert!(
            r.iter().all(|x| (0.85..=1.15).contains(x)),
            "{method}: {r:?}"
        );
    }
}

/// The one-step jackknife of a vector fit (three residuals per sample
/// left out together) reaches LM refits without each block: standard
/// errors within 1 %; and `calibrate` reports the dependent-residual
/// figures for a vector reference (jackknife for this time series),
/// in the file's uncertainty block and the extrapolation too.
#[test]
fn vector_jackknife_matches_lm_refits_and_calibrate_reports_it() {
    let run = ar1_coil(150, 0.9, 3);
    let frame = ["bx", "by", "bz"].map(String::from);
    let options = FitOptions::new(ModelSpec::LINEAR);
    let reference = VectorReference {
        values: run.b_ref.clone(),
        columns: frame.clone(),
    };
    let view = SampleView {
        reference: Some(&reference),
        ..SampleView::new(&run.m, &run.f)
    };
    let fit = fit_vector(view, &[], &options).unwrap();
    assert!(fit.report.se.is_none());
    let model = DriftModel::new(
        BasisModel {
            spec: fit.report.model,
            basis: fit.report.basis,
        },
        &[],
    )
    .unwrap();
    let mut p = fit.report.internal.clone();
    p.extend(fit.summary.alignment.angles_deg.map(f64::to_radians));
    let none = [None; MAX_COVARIATES];
    let problem = VectorProblem {
        model,
        m: &run.m,
        b_ref: &run.b_ref,
        covariates: none,
    };
    let blocks = 20;
    let one =
        crate::calibrate::uncertainty::jackknife::jackknife_internal(&problem, &p, blocks).unwrap();
    let n = run.len();
    let lm = LmOptions {
        initial_damping: WARM_DAMPING,
        ..LmOptions::default()
    };
    let refits: Vec<nalgebra::DVector<f64>> = (0..blocks)
        .map(|b| {
            let (s, e) = (b * n / blocks, (b + 1) * n / blocks);
            let keep = |v: &[[f64; 3]]| -> Vec<[f64; 3]> {
                v[..s].iter().chain(&v[e..]).copied().collect()
            };
            let (m, b_ref) = (keep(&run.m), keep(&run.b_ref));
            let sub = VectorProblem {
                model,
                m: &m,
                b_ref: &b_ref,
                covariates: none,
            };
            nalgebra::DVector::from_vec(levenberg_marquardt(&sub, &p, &lm).params)
        })
        .collect();
    let refit = crate::calibrate::uncertainty::jackknife::jackknife_spread(&refits);
    for i in 0..p.len() {
        let (a, b) = (one[(i, i)].sqrt(), refit[(i, i)].sqrt());
        assert!((a - b).abs() <= 0.01 * b, "parameter {i}: {a} vs {b}");
    }

    // Through `calibrate`: `auto` follows the time-series test of the
    // readings, as for a scalar reference; then the jackknife by name.
    let mut co = crate::calibrate::select::CalibrateOptions::new(
        crate::calibrate::select::ModelChoice::Fixed(ModelSpec::LINEAR),
    );
    let samples = crate::samples::Samples {
        reference: Some(reference.clone()),
        ..crate::samples::Samples::new(run.m.clone(), run.f.clone())
    };
    let cal = crate::calibrate::select::calibrate(&samples, &co).unwrap();
    let expected = if crate::calibrate::uncertainty::method::is_time_series(&run.m, false) {
        SeMethod::Jackknife
    } else {
        SeMethod::Iid
    };
    assert_eq!(cal.report.se.as_ref().unwrap().method, expected);
    co.se = SeMethod::Jackknife;
    let cal = crate::calibrate::select::calibrate(&samples, &co).unwrap();
    let summary = cal.report.se.as_ref().unwrap();
    assert_eq!(summary.method, SeMethod::Jackknife);
    assert_eq!(summary.blocks, Some(20));
    let alignment = &cal.vector.as_ref().unwrap().alignment;
    let (se, iid) = (
        alignment.std_errors_deg.unwrap(),
        alignment.iid_std_errors_deg.unwrap(),
    );
    let se_cal = cal.report.std_errors.as_ref().unwrap();
    // The offsets' scores follow the AR(1) noise: the iid figures are
    // several times too small; the alignment's are too.
    for i in 6..9 {
        assert!(
            se_cal[i] > 2.5 * summary.iid_std_errors[i],
            "{i}: {se_cal:?}"
        );
    }
    assert!((0..3).any(|i| se[i] > 1.5 * iid[i]), "{se:?} vs {iid:?}");
    // The file records the method and the reported figures.
    let u = crate::format::Uncertainty::from_report(&cal.report).unwrap();
    let d = u.dependence.as_ref().unwrap();
    assert_eq!(d.method, SeMethod::Jackknife);
    assert_eq!(u.offset[0], se_cal[6]);
    // The extrapolation propagates the reported covariance: against
    // the iid one, its predicted error scales like the errors.
    let x = cal.extrapolation.as_ref().unwrap();
    let mut iid_report = cal.report.clone();
    iid_report.covariance = Some(summary.iid_covariance.clone());
    let xi = crate::calibrate::extrapolation::assess(&iid_report, &run.m, &run.f).unwrap();
    assert!(
        x.se_data > 2.0 * xi.se_data,
        "{} vs {}",
        x.se_data,
        xi.se_data
    );
}

/// The sums a last-stage pass forms beside its normal equations
/// ([`VectorProblem::moment_pass`], read through [`WithFused`]) are
/// those of the separate passes: the same normal equations bit for
/// bit; the HAC block sums of the first pass (blocks of 8, the first 4
/// samples of each) and of all samples, the jackknife's block normal
/// equations (20 blocks, several inside each chunk) and the RMS
/// figures' sums to rounding; and so the HAC and jackknife covariances
/// too. A fit's last stage keeps the sums of its optimum.
#[test]
fn last_pass_sums_match_the_separate_passes() {
    let run = ar1_coil(300, 0.9, 5);
    let n = run.len();
    let frame = ["bx", "by", "bz"].map(String::from);
    let reference = VectorReference {
        values: run.b_ref.clone(),
        columns: frame,
    };
    let view = SampleView {
        reference: Some(&reference),
        ..SampleView::new(&run.m, &run.f)
    };
    for spec in [ModelSpec::LINEAR, "poly3".parse().unwrap()] {
        let fit = fit_vector(view, &[], &FitOptions::new(spec)).unwrap();
        let model = DriftModel::new(
            BasisModel {
                spec,
                basis: fit.report.basis,
            },
            &[],
        )
        .unwrap();
        let mut p = fit.report.internal.clone();
        p.extend(fit.summary.alignment.angles_deg.map(f64::to_radians));
        let problem = VectorProblem {
            model,
            m: &run.m,
            b_ref: &run.b_ref,
            covariates: [None; MAX_COVARIATES],
        };
        let (bt, g) = ((8, 4), 20);
        let want = Want {
            f: &run.f,
            hac: Some(bt),
            all: true,
            probe: false,
            blocks: Some(g),
        };
        let (ne, sums) = problem.moment_pass(&p, Some(&want));
        assert_eq!(ne, problem.normal_equations(&p), "{spec}");
        // Within `tol` of the largest value of the same column (rows of
        // `width` values). The residuals are differences of values of
        // order 1 (here of order 1e-4), so the scores from the features
        // and from the explicit Jacobian differ by about 1e-12 of
        // theirs per sample, more for poly3's high powers.
        let columns = |a: &[f64], b: &[f64], width: usize, tol: f64, what: &str| {
            assert_eq!(a.len(), b.len(), "{spec} {what}");
            let mut scale = vec![0.0f64; width];
            for (i, v) in b.iter().enumerate() {
                scale[i % width] = scale[i % width].max(v.abs());
            }
            let mut worst = 0.0f64;
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                let s = scale[i % width];
                assert!((x - y).abs() <= tol * s, "{spec} {what} {i}: {x} vs {y}");
                if s > 0.0 {
                    worst = worst.max((x - y).abs() / s);
                }
            }
            eprintln!("{spec} {what}: within {worst:.1e} of the column's largest value");
        };
        let close = |a: &[f64], b: &[f64], tol: f64, what: &str| columns(a, b, 1, tol, what);
        let np = p.len();
        let after = problem.figures(&p, &run.f);
        close(&sums.figures, &after, 1e-13, "figures");
        let mut fused = Fused::new(&problem, &want, p.clone(), sums);
        let first = fused.first.take().expect("first pass");
        let separate = crate::calibrate::uncertainty::hac::score_pass(&problem, &p, bt.0, bt.1);
        columns(&first.flat(), &separate.flat(), np, 1e-10, "first pass");
        assert_eq!((first.start, first.end, first.base), (0, n, 0));
        close(
            &[first.sq, first.lag],
            &[separate.sq, separate.lag],
            1e-12,
            "lag",
        );
        for a in 0..3 {
            close(
                &[first.first[a], first.last[a]],
                &[separate.first[a], separate.last[a]],
                1e-10,
                "ends",
            );
        }
        let with = WithFused {
            problem: &problem,
            fused,
        };
        for start in (0..n).step_by(CHUNK) {
            let end = (start + CHUNK).min(n);
            let all = with.score_blocks(&p, start, end, (8, 8));
            let separate = problem.score_blocks(&p, start, end, (8, 8));
            columns(&all.flat(), &separate.flat(), np, 1e-10, "all samples");
            assert!(
                with.fused.all.lock().unwrap()[start / CHUNK].is_none(),
                "read once"
            );
        }
        assert_eq!(with.fused.blocks.len(), g);
        for b in 0..g {
            let (s, e) = (b * n / g, (b + 1) * n / g);
            let (fused, separate) = (
                with.block_normal_equations(&p, s, e),
                problem.block_normal_equations(&p, s, e),
            );
            // Entry (i, j) within `tol √(B_ii B_jj)`; `b_i` within
            // `tol √(B_ii N_b)`, the scale of the moments it is formed
            // from (features and targets of order 1).
            let d = |i: usize| separate.jtj[i * np + i].sqrt();
            for i in 0..np {
                for j in 0..np {
                    let (x, y) = (fused.jtj[i * np + j], separate.jtj[i * np + j]);
                    assert!(
                        (x - y).abs() <= 1e-12 * d(i) * d(j),
                        "{spec} block {b} jtj {i} {j}: {x} vs {y}"
                    );
                }
                let (x, y) = (fused.jtr[i], separate.jtr[i]);
                let scale = d(i) * (separate.count as f64).sqrt();
                assert!(
                    (x - y).abs() <= 1e-12 * scale,
                    "{spec} block {b} jtr {i}: {x} vs {y}"
                );
            }
            assert_eq!(fused.count, separate.count);
        }
        let cov = |c: nalgebra::DMatrix<f64>| c.iter().copied().collect::<Vec<f64>>();
        let jk =
            crate::calibrate::uncertainty::jackknife::jackknife_internal(&with, &p, g).unwrap();
        close(
            &cov(jk),
            &cov(
                crate::calibrate::uncertainty::jackknife::jackknife_internal(&problem, &p, g)
                    .unwrap(),
            ),
            1e-8,
            "jackknife",
        );

        // A fit's last stage (here the continuation's, N < WARM_START_ABOVE)
        // keeps the sums at its optimum (its first pass only probes), and
        // the sandwich from them is that of its own pass.
        let lm = LmOptions::default();
        let want = Want {
            hac: Some(crate::calibrate::uncertainty::method::hac_runs(n)),
            ..want
        };
        let p0: Vec<f64> = p.iter().map(|v| v * (1.0 + 1e-4)).collect();
        let (report, _, fused) = stage(&problem, &p0, &lm, "last".into(), Some(want));
        let mut fused = fused.expect("the sums of the optimum");
        let q = report.params.clone();
        assert_eq!(fused.p, q);
        assert_eq!(fused.blocks.len(), g);
        let first = fused.first.take().expect("the HAC sums");
        let with = WithFused {
            problem: &problem,
            fused,
        };
        let jtj = Some(&report.normal.jtj[..]);
        let (hac, lags, rho) =
            crate::calibrate::uncertainty::hac::hac_internal(&with, &q, jtj, Some(first)).unwrap();
        let (hac0, lags0, rho0) =
            crate::calibrate::uncertainty::hac::hac_internal(&problem, &q, jtj, None).unwrap();
        assert_eq!(lags, lags0);
        assert!((rho - rho0).abs() <= 1e-12, "{rho} vs {rho0}");
        close(&cov(hac), &cov(hac0), 1e-9, "hac");
    }
}

/// The HAC pass in the moment kernel's lanes
/// ([`VectorProblem::score_blocks_moments`]) gives the sums of the
/// per-sample scores from the explicit Jacobian
/// ([`crate::calibrate::problem::scores::score_blocks_by_rows`]): every block row, the lag-1
/// sums and the end residuals, for blocks of every sample and of runs
/// (also blocks that are not a multiple of the lanes), spans that start
/// and end inside blocks, and the whole pass joined from its pieces.
#[test]
fn lane_score_blocks_match_the_explicit_scores() {
    let run = ar1_coil(300, 0.9, 5);
    let n = run.len();
    let frame = ["bx", "by", "bz"].map(String::from);
    let reference = VectorReference {
        values: run.b_ref.clone(),
        columns: frame,
    };
    let view = SampleView {
        reference: Some(&reference),
        ..SampleView::new(&run.m, &run.f)
    };
    for spec in ["offset", "linear", "poly3", "poly3,1,2"] {
        let spec: ModelSpec = spec.parse().unwrap();
        let fit = fit_vector(view, &[], &FitOptions::new(spec)).unwrap();
        let model = DriftModel::new(
            BasisModel {
                spec,
                basis: fit.report.basis,
            },
            &[],
        )
        .unwrap();
        let mut p = fit.report.internal.clone();
        p.extend(fit.summary.alignment.angles_deg.map(f64::to_radians));
        let np = p.len();
        let problem = VectorProblem {
            model,
            m: &run.m,
            b_ref: &run.b_ref,
            covariates: [None; MAX_COVARIATES],
        };
        // Within `tol` of the largest value of the same column (the
        // scores from the features and from the explicit Jacobian
        // differ by about 1e-12 of theirs per sample).
        let check = |a: &ScoreBlocks, b: &ScoreBlocks, what: &str| {
            assert_eq!((a.start, a.end, a.base), (b.start, b.end, b.base), "{what}");
            let (fa, fb) = (a.flat(), b.flat());
            assert_eq!(fa.len(), fb.len(), "{spec} {what}");
            let mut scale = vec![0.0f64; np];
            for (i, v) in fb.iter().enumerate() {
                scale[i % np] = scale[i % np].max(v.abs());
            }
            for (i, (x, y)) in fa.iter().zip(&fb).enumerate() {
                let s = scale[i % np];
                assert!((x - y).abs() <= 1e-10 * s, "{spec} {what} {i}: {x} vs {y}");
            }
            let rel = |x: f64, y: f64| (x - y).abs() <= 1e-12 * y.abs().max(b.sq);
            assert!(rel(a.sq, b.sq), "{spec} {what} sq {} vs {}", a.sq, b.sq);
            assert!(
                rel(a.lag, b.lag),
                "{spec} {what} lag {} vs {}",
                a.lag,
                b.lag
            );
            for c in 0..3 {
                for (x, y) in [(a.first[c], b.first[c]), (a.last[c], b.last[c])] {
                    assert!(
                        (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                        "{spec} {what} ends"
                    );
                }
            }
        };
        for bt in [(1, 1), (2, 2), (3, 3), (8, 4), (9, 4), (16, 4)] {
            for (s, e) in [(0, n), (0, 2048), (3, 1001), (1001, 2047), (5, 6), (7, 7)] {
                let e = e.min(n);
                let lanes = problem.score_blocks_moments(&p, s, e, bt).expect("static");
                let rows =
                    crate::calibrate::problem::scores::score_blocks_by_rows(&problem, &p, s, e, bt);
                check(&lanes, &rows, &format!("{bt:?} {s}..{e}"));
            }
            // The pass joined from pieces against one span by rows.
            let pass = crate::calibrate::uncertainty::hac::score_pass(&problem, &p, bt.0, bt.1);
            let rows =
                crate::calibrate::problem::scores::score_blocks_by_rows(&problem, &p, 0, n, bt);
            check(&pass, &rows, &format!("{bt:?} pass"));
        }
    }
}

/// The start recovers a linear sensor and the misalignment closely
/// from noiseless data.
#[test]
fn affine_start_recovers_a_linear_sensor() {
    let sensor = Params {
        k: [vec![1.02], vec![0.97], vec![1.01]],
        alpha_deg: 0.3,
        beta_deg: -0.2,
        gamma_deg: 0.4,
        offset: [800.0, -500.0, 300.0],
    };
    let options = CoilOptions {
        noise_nt: 0.0,
        reference_noise_nt: 0.0,
        reference_misalignment_deg: [0.5, -0.3, 0.4],
        ..CoilOptions::default()
    };
    let run = record_coil(&sensor, &options, 2).unwrap();
    let (start, angles) = vector_start(&run.m, &run.b_ref, ModelSpec::LINEAR).unwrap();
    for i in 0..3 {
        assert!((start.k[i][0] - sensor.k[i][0]).abs() < 1e-9, "{start:?}");
        assert!(
            (start.offset[i] - sensor.offset[i]).abs() < 1e-6,
            "{start:?}"
        );
        assert!((angles[i].to_degrees() - options.reference_misalignment_deg[i]).abs() < 1e-9);
    }
    assert!((start.gamma_deg - sensor.gamma_deg).abs() < 1e-9);
}
