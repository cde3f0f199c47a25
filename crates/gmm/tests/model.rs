//! Scorer, GMR, model selection and persistence.

mod common;

use contactd_gmm::{
    CovarianceType, Gmm, GmmParams, Gmr, ModelError, Scorer, Standardization, log_sum_exp,
};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Closed-form log-density of one Gaussian via an explicit inverse and determinant (3-D).
fn gauss3(x: &[f64], mu: &[f64], s: &[f64; 9]) -> f64 {
    let det = s[0] * (s[4] * s[8] - s[5] * s[7]) - s[1] * (s[3] * s[8] - s[5] * s[6])
        + s[2] * (s[3] * s[7] - s[4] * s[6]);
    let inv = [
        (s[4] * s[8] - s[5] * s[7]) / det,
        (s[2] * s[7] - s[1] * s[8]) / det,
        (s[1] * s[5] - s[2] * s[4]) / det,
        (s[5] * s[6] - s[3] * s[8]) / det,
        (s[0] * s[8] - s[2] * s[6]) / det,
        (s[2] * s[3] - s[0] * s[5]) / det,
        (s[3] * s[7] - s[4] * s[6]) / det,
        (s[1] * s[6] - s[0] * s[7]) / det,
        (s[0] * s[4] - s[1] * s[3]) / det,
    ];
    let dlt: Vec<f64> = (0..3).map(|i| x[i] - mu[i]).collect();
    let mut q = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            q += dlt[i] * inv[i * 3 + j] * dlt[j];
        }
    }
    -0.5 * (3.0 * LN_2PI + det.ln() + q)
}

fn two_component() -> Gmm {
    let s0 = [2.0, 0.3, 0.1, 0.3, 1.0, -0.2, 0.1, -0.2, 0.5];
    let s1 = [1.0, 0.0, 0.0, 0.0, 3.0, 0.4, 0.0, 0.4, 1.0];
    Gmm::new(
        CovarianceType::Full,
        3,
        vec![0.3, 0.7],
        vec![0.0, 1.0, 2.0, 4.0, -1.0, 0.5],
        [s0, s1].concat(),
        None,
    )
    .unwrap()
}

#[test]
fn scorer_matches_closed_form_and_is_finite_far_away() {
    let g = two_component();
    let s0 = [2.0, 0.3, 0.1, 0.3, 1.0, -0.2, 0.1, -0.2, 0.5];
    let s1 = [1.0, 0.0, 0.0, 0.0, 3.0, 0.4, 0.0, 0.4, 1.0];
    let mut sc = g.scorer();
    let mut resp = [0.0; 2];
    for x in [
        [0.0, 1.0, 2.0],
        [1.0, 0.0, 1.0],
        [3.0, -2.0, 0.0],
        [1e3, -1e3, 5e2],
    ] {
        let a = 0.3f64.ln() + gauss3(&x, &[0.0, 1.0, 2.0], &s0);
        let b = 0.7f64.ln() + gauss3(&x, &[4.0, -1.0, 0.5], &s1);
        let want = log_sum_exp(&[a, b]);
        let got = sc.log_likelihood(&x);
        assert!(got.is_finite(), "{x:?}");
        assert!(
            (got - want).abs() <= 1e-10 * want.abs().max(1.0),
            "{x:?}: {got} vs {want}"
        );
        let ll = sc.responsibilities(&x, &mut resp);
        assert_eq!(ll, got);
        assert!((resp[0] + resp[1] - 1.0).abs() < 1e-12);
        assert!((resp[0] - (a - want).exp()).abs() < 1e-12);
    }
    // Far from everything the naive ln(sum exp) underflows to -inf; log-sum-exp does not.
    let far = [1e4, 1e4, -1e4];
    let naive = ((0.3f64.ln() + gauss3(&far, &[0.0, 1.0, 2.0], &s0)).exp()
        + (0.7f64.ln() + gauss3(&far, &[4.0, -1.0, 0.5], &s1)).exp())
    .ln();
    assert_eq!(naive, f64::NEG_INFINITY);
    assert!(sc.log_likelihood(&far).is_finite());
    assert!(sc.log_likelihood(&far) < -1e7);
    // So far out that the quadratic form overflows: -inf, as documented, never NaN.
    let beyond = [1e160, -1e160, 1e160];
    assert_eq!(sc.log_likelihood(&beyond), f64::NEG_INFINITY);
}

#[test]
fn scorer_bad_input_contract() {
    let mut sc = two_component().scorer();
    let mut resp = [7.0; 2];
    assert!(sc.log_likelihood(&[1.0, 2.0]).is_nan());
    assert!(sc.log_likelihood(&[1.0, f64::NAN, 2.0]).is_nan());
    assert!(sc.log_likelihood(&[1.0, f64::INFINITY, 2.0]).is_nan());
    assert!(
        sc.responsibilities(&[1.0, 2.0, 3.0], &mut [0.0; 3])
            .is_nan()
    );
    assert!(sc.responsibilities(&[1.0, 2.0], &mut resp).is_nan());
    assert_eq!(resp, [7.0; 2], "untouched on a length mismatch");
    assert!(
        sc.responsibilities(&[f64::NAN, 2.0, 3.0], &mut resp)
            .is_nan()
    );
    assert!(resp.iter().all(|r| r.is_nan()));
}

#[test]
fn log_sum_exp_edges() {
    assert_eq!(log_sum_exp(&[]), f64::NEG_INFINITY);
    assert_eq!(log_sum_exp(&[f64::NEG_INFINITY; 3]), f64::NEG_INFINITY);
    assert!(log_sum_exp(&[1.0, f64::NAN]).is_nan());
    assert_eq!(log_sum_exp(&[1.0, f64::INFINITY]), f64::INFINITY);
    let v = [-1e7, -1e7 + 1.0, -1e7 - 3.0];
    let want = -1e7 + (1.0 + 1.0f64.exp() + (-3.0f64).exp()).ln();
    assert!((log_sum_exp(&v) - want).abs() < 1e-8);
    let small = [0.1, -0.3, 0.7];
    let naive = small.iter().map(|x: &f64| x.exp()).sum::<f64>().ln();
    assert!((log_sum_exp(&small) - naive).abs() < 1e-15);
}

#[test]
fn scorer_diag_and_standardised_agree_with_full_equivalent() {
    // A diagonal model and the same model written as full covariances score identically;
    // a standardised model scores raw input like its raw-space equivalent.
    let diag = Gmm::new(
        CovarianceType::Diag,
        3,
        vec![0.5, 0.5],
        vec![0.0, 0.0, 0.0, 1.0, 2.0, 3.0],
        vec![1.0, 2.0, 0.5, 0.3, 0.2, 4.0],
        Some(Standardization {
            mean: vec![10.0, -1.0, 0.0],
            scale: vec![2.0, 0.5, 3.0],
        }),
    )
    .unwrap();
    let mut full_cov = vec![0.0; 18];
    let mut means = vec![0.0; 6];
    for c in 0..2 {
        let mu = diag.component_mean(c);
        means[c * 3..c * 3 + 3].copy_from_slice(&mu);
        full_cov[c * 9..c * 9 + 9].copy_from_slice(&diag.component_covariance(c));
    }
    let full = Gmm::new(
        CovarianceType::Full,
        3,
        vec![0.5, 0.5],
        means,
        full_cov,
        None,
    )
    .unwrap();
    let (mut a, mut b) = (diag.scorer(), full.scorer());
    for x in [[10.0, -1.0, 0.0], [12.0, 0.0, 9.0], [0.0, 0.0, 0.0]] {
        let (la, lb) = (a.log_likelihood(&x), b.log_likelihood(&x));
        assert!((la - lb).abs() < 1e-10 * lb.abs().max(1.0), "{la} {lb}");
    }
}

#[test]
fn gmr_single_gaussian_matches_closed_form() {
    // One joint Gaussian in 4-D conditioned on dims [0, 2]:
    // mean = mu_O + S_OI S_II^-1 (x - mu_I), cov = S_OO - S_OI S_II^-1 S_IO.
    let s = [
        4.0, 1.0, 0.5, 0.2, //
        1.0, 3.0, 0.3, 0.4, //
        0.5, 0.3, 2.0, 0.1, //
        0.2, 0.4, 0.1, 1.0,
    ];
    let mu = [1.0, -2.0, 0.5, 3.0];
    let g = Gmm::new(
        CovarianceType::Full,
        4,
        vec![1.0],
        mu.to_vec(),
        s.to_vec(),
        None,
    )
    .unwrap();
    let mut gmr = Gmr::new(&g, &[0, 2]).unwrap();
    assert_eq!(gmr.output_dims(), &[1, 3]);
    let x = [2.0, -1.0];
    let mut mean = [0.0; 2];
    let mut cov = [0.0; 4];
    gmr.predict(&x, &mut mean, Some(&mut cov)).unwrap();
    // S_II = [[4, .5], [.5, 2]], inverse = 1/7.75 [[2, -.5], [-.5, 4]].
    let det = 4.0 * 2.0 - 0.25;
    let inv = [2.0 / det, -0.5 / det, -0.5 / det, 4.0 / det];
    let s_oi = [[1.0, 0.3], [0.2, 0.1]]; // rows: outputs 1, 3; cols: inputs 0, 2
    let dx = [x[0] - mu[0], x[1] - mu[2]];
    let a: Vec<[f64; 2]> = s_oi
        .iter()
        .map(|r| [r[0] * inv[0] + r[1] * inv[2], r[0] * inv[1] + r[1] * inv[3]])
        .collect();
    let want_mean = [
        mu[1] + a[0][0] * dx[0] + a[0][1] * dx[1],
        mu[3] + a[1][0] * dx[0] + a[1][1] * dx[1],
    ];
    let s_oo = [[3.0, 0.4], [0.4, 1.0]];
    for r in 0..2 {
        assert!(
            (mean[r] - want_mean[r]).abs() < 1e-12,
            "{mean:?} {want_mean:?}"
        );
        for q in 0..2 {
            let want = s_oo[r][q] - (a[r][0] * s_oi[q][0] + a[r][1] * s_oi[q][1]);
            assert!((cov[r * 2 + q] - want).abs() < 1e-12, "cov {cov:?}");
        }
    }
    // Errors, without touching the outputs' validity.
    assert!(gmr.predict(&[1.0], &mut mean, None).is_err());
    assert!(gmr.predict(&x, &mut [0.0; 3], None).is_err());
    assert!(gmr.predict(&x, &mut mean, Some(&mut [0.0; 3])).is_err());
    assert!(gmr.predict(&[f64::NAN, 0.0], &mut mean, None).is_err());
    assert!(Gmr::new(&g, &[]).is_err());
    assert!(Gmr::new(&g, &[0, 1, 2, 3]).is_err());
    assert!(Gmr::new(&g, &[0, 0]).is_err());
    assert!(Gmr::new(&g, &[9]).is_err());
}

#[test]
fn gmr_mixture_mean_is_responsibility_weighted() {
    // y = 2x on one branch and -x + 10 on the other, far apart in x: GMR follows each branch.
    let mut data = Vec::new();
    let mut n = common::Normal::new(3);
    for i in 0..200 {
        let x = i as f64 * 0.01;
        data.extend([x, 2.0 * x + 0.01 * n.sample()]);
        data.extend([x + 20.0, -(x + 20.0) + 10.0 + 0.01 * n.sample()]);
    }
    let fit = GmmParams::new(2).seed(1).fit(&data, 2).unwrap();
    let mut gmr = Gmr::new(&fit.model, &[0]).unwrap();
    let mut y = [0.0];
    gmr.predict(&[1.0], &mut y, None).unwrap();
    assert!((y[0] - 2.0).abs() < 0.05, "{y:?}");
    gmr.predict(&[21.0], &mut y, None).unwrap();
    assert!((y[0] + 11.0).abs() < 0.05, "{y:?}");
}

#[test]
fn bic_aic_and_likelihoods() {
    let data = common::blobs(&[vec![0.0, 0.0], vec![6.0, 6.0]], 100, 0.5, 2);
    let fits: Vec<_> = (1..=4)
        .map(|m| GmmParams::new(m).seed(0).fit(&data, 2).unwrap().model)
        .collect();
    let bic: Vec<f64> = fits.iter().map(|g| g.bic(&data)).collect();
    let best = bic
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .unwrap()
        .0;
    assert_eq!(best + 1, 2, "BIC picks two components: {bic:?}");
    let g = &fits[1];
    let n = 200.0;
    let total = g.total_log_likelihood(&data);
    assert!((g.mean_log_likelihood(&data) * n - total).abs() < 1e-9);
    assert_eq!(g.n_parameters(), 2 * 3 + 2 * 2 + 1);
    assert!((g.bic(&data) - (-2.0 * total + 11.0 * n.ln())).abs() < 1e-9);
    assert!((g.aic(&data) - (-2.0 * total + 22.0)).abs() < 1e-9);
    let mut sc = g.scorer();
    let per: f64 = data.chunks_exact(2).map(|x| sc.log_likelihood(x)).sum();
    assert!((per - total).abs() < 1e-9 * total.abs());
    assert!(g.mean_log_likelihood(&data[..3]).is_nan());
}

#[test]
fn save_load_round_trip() {
    let data = common::blobs(&[vec![0.0; 6], vec![3.0; 6]], 60, 1.0, 4);
    for t in [
        CovarianceType::Full,
        CovarianceType::Diag,
        CovarianceType::Spherical,
        CovarianceType::Tied,
    ] {
        for std in [false, true] {
            let g = GmmParams::new(2)
                .covariance_type(t)
                .standardize(std)
                .fit(&data, 6)
                .unwrap()
                .model;
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("m.json");
            std::fs::write(&path, g.to_json()).unwrap();
            let text = std::fs::read_to_string(&path).unwrap();
            assert!(
                text.contains("\"format\": \"contactd-gmm\"") && text.contains("\"version\": 1")
            );
            let h = Gmm::from_json(&text).unwrap();
            assert_eq!(h.to_json(), g.to_json());
            // serde path (as embedded in another model) validates too.
            let h2: Gmm = serde_json::from_str(&text).unwrap();
            let (mut a, mut b) = (g.scorer(), h2.scorer());
            for x in data.chunks_exact(6).take(10) {
                assert_eq!(a.log_likelihood(x), b.log_likelihood(x));
            }
        }
    }
}

fn good_json() -> serde_json::Value {
    serde_json::from_str(&two_component().to_json()).unwrap()
}

#[test]
fn bad_model_files_name_the_problem() {
    let load = |v: &serde_json::Value| Gmm::from_json(&v.to_string());
    let mut v = good_json();
    v["format"] = "other".into();
    assert!(matches!(load(&v), Err(ModelError::Format { .. })));
    let mut v = good_json();
    v["version"] = 2.into();
    assert!(matches!(load(&v), Err(ModelError::Version { found: 2 })));
    let mut v = good_json();
    v["weights"] = serde_json::json!([0.5, 0.6]);
    assert!(matches!(load(&v), Err(ModelError::WeightSum { .. })));
    let mut v = good_json();
    v["weights"] = serde_json::json!([-0.3, 1.3]);
    assert!(matches!(
        load(&v),
        Err(ModelError::Weight { component: 0, .. })
    ));
    let mut v = good_json();
    v["n_components"] = 3.into();
    assert!(matches!(
        load(&v),
        Err(ModelError::Shape {
            field: "weights",
            ..
        })
    ));
    let mut v = good_json();
    v["means"] = serde_json::json!([0.0, 1.0]);
    assert!(matches!(
        load(&v),
        Err(ModelError::Shape { field: "means", .. })
    ));
    let mut v = good_json();
    v["dim"] = 0.into();
    assert!(matches!(load(&v), Err(ModelError::Empty { field: "dim" })));
    // Component 1 not positive definite.
    let mut v = good_json();
    v["covariances"][9 + 8] = (-1.0).into();
    let e = load(&v).unwrap_err();
    assert!(matches!(e, ModelError::NotSpd { component: 1 }), "{e}");
    assert!(e.to_string().contains("component 1"));
    // Not symmetric.
    let mut v = good_json();
    v["covariances"][1] = 0.9.into();
    assert!(matches!(
        load(&v),
        Err(ModelError::NotSymmetric {
            component: 0,
            row: 1,
            col: 0
        })
    ));
    let mut v = good_json();
    v["standardization"] = serde_json::json!({"mean": [0.0, 0.0, 0.0], "scale": [1.0, 0.0, 1.0]});
    assert!(matches!(
        load(&v),
        Err(ModelError::Scale { channel: 1, .. })
    ));
    assert!(matches!(
        Gmm::from_json("{not json"),
        Err(ModelError::Json(_))
    ));
    // The serde path rejects the same file.
    let mut v = good_json();
    v["covariances"][9 + 8] = (-1.0).into();
    assert!(serde_json::from_value::<Gmm>(v).is_err());
}

#[test]
fn types_are_send_and_sync() {
    fn check<T: Send + Sync + Clone>() {}
    check::<Gmm>();
    check::<Scorer>();
    check::<Gmr>();
    check::<GmmParams>();
}

/// The scorer's blocked fast path (four components per pass, padding lanes for K not a multiple
/// of four) against the batch scorer, which shares none of its code, for fixed-size and
/// run-time dimensions and every remainder of K mod 4.
#[test]
fn scorer_fast_paths_agree_with_score_samples_for_every_k_remainder() {
    for d in [1usize, 2, 6, 9] {
        // Five blobs with hash noise: continuous, no duplicates, enough for K = 20 in 1-D.
        let data: Vec<f64> = (0..1500 * d)
            .map(|i| {
                let (s, j) = ((i / d) as f64, (i % d) as f64);
                let h = ((s * 12.9898 + j * 78.233).sin() * 43_758.545_3).fract();
                h * (1.0 + j) + ((i / d) % 5) as f64 * 3.0
            })
            .collect();
        for k in [1usize, 2, 3, 4, 5, 8, 20] {
            for cov in [CovarianceType::Full, CovarianceType::Diag] {
                let g = GmmParams::new(k)
                    .covariance_type(cov)
                    .seed(3)
                    .max_iter(20)
                    .reg_covar(1e-3)
                    .fit(&data, d)
                    .unwrap()
                    .model;
                let want = g.score_samples(&data);
                let mut sc = g.scorer();
                let mut resp = vec![0.0; k];
                for (x, w) in data.chunks_exact(d).zip(&want).step_by(7) {
                    let got = sc.log_likelihood(x);
                    assert!(
                        (got - w).abs() <= 1e-9 * w.abs().max(1.0),
                        "d={d} k={k} {cov:?}: {got} vs {w}"
                    );
                    assert_eq!(sc.responsibilities(x, &mut resp), got);
                    let sum: f64 = resp.iter().sum();
                    assert!((sum - 1.0).abs() < 1e-12, "d={d} k={k}: sum {sum}");
                }
            }
        }
    }
}

/// The bad-input contract on every scorer path (one block, several blocks, diagonal, and the
/// run-time dimension path): the non-finite check now runs only when the result is not
/// finite, so each path must still turn NaN and infinite input into NaN.
#[test]
fn scorer_bad_input_contract_on_every_path() {
    for (d, k, cov) in [
        (6usize, 3usize, CovarianceType::Full),
        (6, 7, CovarianceType::Full),
        (6, 3, CovarianceType::Diag),
        (9, 2, CovarianceType::Full),
    ] {
        let data: Vec<f64> = (0..400 * d)
            .map(|i| {
                let (s, j) = ((i / d) as f64, (i % d) as f64);
                ((s * 12.9898 + j * 78.233).sin() * 43_758.545_3).fract() + ((i / d) % 3) as f64
            })
            .collect();
        let g = GmmParams::new(k)
            .covariance_type(cov)
            .max_iter(5)
            .fit(&data, d)
            .unwrap()
            .model;
        let mut sc = g.scorer();
        let mut resp = vec![0.0; k];
        let good = &data[..d];
        assert!(sc.log_likelihood(good).is_finite());
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for pos in [0, d - 1] {
                let mut x = good.to_vec();
                x[pos] = bad;
                let ctx = format!("d={d} k={k} {cov:?} x[{pos}]={bad}");
                assert!(sc.log_likelihood(&x).is_nan(), "{ctx}");
                resp.fill(7.0);
                assert!(sc.responsibilities(&x, &mut resp).is_nan(), "{ctx}");
                assert!(resp.iter().all(|r| r.is_nan()), "{ctx}");
            }
        }
        assert!(sc.log_likelihood(&good[..d - 1]).is_nan());
        // A good sample after bad ones scores as before (no state leaks through the scratch).
        let ll = sc.log_likelihood(good);
        assert_eq!(sc.responsibilities(good, &mut resp), ll);
        assert!((resp.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
