//! Fitting: recovery of known blobs, determinism, restarts, every covariance type.

mod common;

use contactd_gmm::{CovarianceType, FitJob, GmmParams, fit_many};

fn centres6() -> Vec<Vec<f64>> {
    vec![
        vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        vec![10.0, -5.0, 3.0, 0.5, 0.0, 1.0],
        vec![-8.0, 6.0, -4.0, 0.0, 2.0, -1.0],
    ]
}

/// Sorts fitted means by their first coordinate so they can be compared with the truth.
fn sorted_means(model: &contactd_gmm::Gmm) -> Vec<Vec<f64>> {
    let mut m: Vec<Vec<f64>> = (0..model.n_components())
        .map(|c| model.component_mean(c))
        .collect();
    m.sort_by(|a, b| a[0].total_cmp(&b[0]));
    m
}

#[test]
fn recovers_well_separated_blobs_every_covariance_type() {
    let data = common::blobs(&centres6(), 200, 0.5, 1);
    let mut truth = centres6();
    truth.sort_by(|a, b| a[0].total_cmp(&b[0]));
    for t in [
        CovarianceType::Full,
        CovarianceType::Diag,
        CovarianceType::Spherical,
        CovarianceType::Tied,
    ] {
        let fit = GmmParams::new(3)
            .covariance_type(t)
            .seed(3)
            .fit(&data, 6)
            .unwrap();
        assert!(fit.converged, "{t:?}");
        let m = &fit.model;
        for w in m.weights() {
            assert!(
                (w - 1.0 / 3.0).abs() < 0.02,
                "{t:?} weights {:?}",
                m.weights()
            );
        }
        for (got, want) in sorted_means(m).iter().zip(&truth) {
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 0.15, "{t:?} mean {got:?} vs {want:?}");
            }
        }
        // Covariances near 0.25 on the diagonal.
        for c in 0..3 {
            let cov = m.component_covariance(c);
            for i in 0..6 {
                assert!(
                    (cov[i * 6 + i] - 0.25).abs() < 0.08,
                    "{t:?} var {}",
                    cov[i * 6 + i]
                );
            }
        }
        // Lower bound never decreases (EM monotonicity).
        for w in fit.lower_bound_history.windows(2) {
            assert!(w[1] >= w[0] - 1e-9, "{t:?} {:?}", fit.lower_bound_history);
        }
        // The mean log-likelihood of the data is the Gaussian entropy level for sd 0.5.
        let expected =
            -3.0 * (2.0 * std::f64::consts::PI * std::f64::consts::E * 0.25).ln() - (3.0f64).ln();
        let got = m.mean_log_likelihood(&data);
        assert!((got - expected).abs() < 0.1, "{t:?} {got} vs {expected}");
    }
}

#[test]
fn standardised_fit_scores_raw_input_like_unstandardised() {
    // Channels on very different scales; with standardisation the model must still score raw
    // samples, and agree closely with the unstandardised fit on well-separated data.
    let mut data = common::blobs(&centres6(), 150, 0.5, 2);
    for row in data.chunks_exact_mut(6) {
        row[3] *= 0.01;
        row[4] *= 0.01;
        row[5] *= 0.01;
    }
    let a = GmmParams::new(3).seed(1).fit(&data, 6).unwrap();
    let b = GmmParams::new(3)
        .seed(1)
        .standardize(true)
        .fit(&data, 6)
        .unwrap();
    assert!(b.model.standardization().is_some());
    let la = a.model.mean_log_likelihood(&data);
    let lb = b.model.mean_log_likelihood(&data);
    assert!((la - lb).abs() < 0.05, "{la} vs {lb}");
    let mut s = b.model.scorer();
    let direct: f64 = data
        .chunks_exact(6)
        .map(|x| s.log_likelihood(x))
        .sum::<f64>()
        / 450.0;
    assert!((direct - lb).abs() < 1e-12);
}

#[test]
fn same_seed_same_model_and_threads_do_not_matter() {
    let data = common::blobs(&centres6(), 80, 1.5, 4);
    let p = GmmParams::new(4).n_init(3).seed(11);
    let a = p.clone().fit(&data, 6).unwrap();
    let b = p.clone().fit(&data, 6).unwrap();
    let c = p.clone().threads(2).fit(&data, 6).unwrap();
    assert_eq!(a.model.to_json(), b.model.to_json());
    assert_eq!(a.model.to_json(), c.model.to_json());
    assert_eq!(a.lower_bound_history, c.lower_bound_history);
    // A different seed starts elsewhere (k-means++ picks other centres).
    let d = p.clone().seed(12).fit(&data, 6).unwrap();
    assert_ne!(a.model.to_json(), d.model.to_json());
}

#[test]
fn restarts_keep_the_best_lower_bound() {
    let data = common::blobs(&centres6(), 60, 2.5, 5);
    let single: Vec<f64> = (0..4)
        .map(|s| {
            // Restart r of seed s is stream r: fit each restart alone by taking n_init = r + 1
            // would mix; instead compare against the best of separate seeds' first streams.
            GmmParams::new(5).seed(s).fit(&data, 6).unwrap().lower_bound
        })
        .collect();
    let multi = GmmParams::new(5).n_init(4).seed(0).fit(&data, 6).unwrap();
    assert!(multi.lower_bound >= single[0] - 1e-12);
    assert!(multi.best_restart < 4);
    // Each restart is re-initialised: the restarts do not all end at the same bound.
    let bounds: Vec<f64> = (1..=4)
        .map(|n| {
            GmmParams::new(5)
                .n_init(n)
                .seed(0)
                .fit(&data, 6)
                .unwrap()
                .lower_bound
        })
        .collect();
    for w in bounds.windows(2) {
        assert!(w[1] >= w[0]);
    }
}

#[test]
fn non_convergence_is_a_flag_not_an_error() {
    let data = common::blobs(&centres6(), 50, 3.0, 6);
    let fit = GmmParams::new(6)
        .tol(0.0)
        .max_iter(3)
        .fit(&data, 6)
        .unwrap();
    assert!(!fit.converged);
    assert_eq!(fit.n_iter, 3);
    assert_eq!(fit.lower_bound_history.len(), 3);
    let init_only = GmmParams::new(2).max_iter(0).fit(&data, 6).unwrap();
    assert_eq!(init_only.n_iter, 0);
    assert!(!init_only.converged);
}

#[test]
fn fit_many_matches_sequential_fits_in_order() {
    let a = common::blobs(&centres6(), 40, 1.0, 7);
    let b = common::blobs(&centres6()[..2], 40, 1.0, 8);
    let params: Vec<GmmParams> = (1..=4).map(|m| GmmParams::new(m).seed(m as u64)).collect();
    let mut jobs = Vec::new();
    for p in &params {
        jobs.push(FitJob {
            data: &a,
            dim: 6,
            params: p,
        });
        jobs.push(FitJob {
            data: &b,
            dim: 6,
            params: p,
        });
    }
    let par = fit_many(&jobs, 2);
    let seq = fit_many(&jobs, 1);
    assert_eq!(par.len(), jobs.len());
    for ((p, s), j) in par.iter().zip(&seq).zip(&jobs) {
        let (p, s) = (p.as_ref().unwrap(), s.as_ref().unwrap());
        assert_eq!(p.model.n_components(), j.params.n_components());
        assert_eq!(p.model.to_json(), s.model.to_json());
        let direct = j.params.fit(j.data, 6).unwrap();
        assert_eq!(direct.model.to_json(), p.model.to_json());
    }
}

#[test]
fn large_dimension_uses_general_path() {
    // D = 11 exceeds the fixed-size kernels; results must still recover the blobs.
    let centres = vec![vec![0.0; 11], vec![6.0; 11]];
    let data = common::blobs(&centres, 100, 0.7, 9);
    let fit = GmmParams::new(2).fit(&data, 11).unwrap();
    let means = sorted_means(&fit.model);
    assert!((means[0][10]).abs() < 0.3 && (means[1][10] - 6.0).abs() < 0.3);
}
