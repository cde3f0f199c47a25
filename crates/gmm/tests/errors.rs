//! Every invalid hyperparameter and every degenerate input fails with its own typed error.

mod common;

use contactd_gmm::{CovarianceType, GmmError, GmmParams, Init, InitCovariance};

fn data() -> Vec<f64> {
    common::blobs(&[vec![0.0, 0.0, 0.0], vec![5.0, 5.0, 5.0]], 30, 0.5, 1)
}

fn invalid_name(r: Result<contactd_gmm::FitResult, GmmError>) -> &'static str {
    match r {
        Err(GmmError::InvalidParam { name, .. }) => name,
        other => panic!("expected InvalidParam, got {other:?}"),
    }
}

#[test]
fn each_invalid_parameter_is_named() {
    let d = data();
    let cases: Vec<(GmmParams, &str)> = vec![
        (GmmParams::new(0), "n_components"),
        (GmmParams::new(2).reg_covar(-1e-6), "reg_covar"),
        (GmmParams::new(2).reg_covar(f64::NAN), "reg_covar"),
        (GmmParams::new(2).reg_covar(f64::INFINITY), "reg_covar"),
        (GmmParams::new(2).tol(-1.0), "tol"),
        (GmmParams::new(2).tol(f64::NAN), "tol"),
        (GmmParams::new(2).n_init(0), "n_init"),
        (GmmParams::new(2).max_iter(2_000_000), "max_iter"),
        (GmmParams::new(2).threads(5000), "threads"),
    ];
    for (p, name) in cases {
        assert_eq!(invalid_name(p.fit(&d, 3)), name);
    }
    assert_eq!(invalid_name(GmmParams::new(2).fit(&d, 0)), "dim");
    let msg = GmmParams::new(2)
        .reg_covar(-1.0)
        .fit(&d, 3)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("reg_covar") && msg.contains("-1") && msg.contains(">= 0"),
        "{msg}"
    );
    assert!(matches!(
        "cube".parse::<CovarianceType>(),
        Err(GmmError::InvalidParam {
            name: "covariance_type",
            ..
        })
    ));
}

#[test]
fn degenerate_inputs() {
    let d = data();
    // Not whole rows.
    assert!(matches!(
        GmmParams::new(2).fit(&d[..10], 3),
        Err(GmmError::DataShape { len: 10, dim: 3 })
    ));
    // Fewer samples than components.
    assert!(matches!(
        GmmParams::new(5).fit(&d[..12], 3),
        Err(GmmError::TooFewSamples {
            n_samples: 4,
            n_components: 5
        })
    ));
    assert!(matches!(
        GmmParams::new(1).fit(&[], 3),
        Err(GmmError::TooFewSamples { n_samples: 0, .. })
    ));
    // Non-finite value with its row and column.
    let mut bad = d.clone();
    bad[7 * 3 + 2] = f64::NAN;
    match GmmParams::new(2).fit(&bad, 3) {
        Err(GmmError::NonFinite {
            row: 7,
            col: 2,
            value,
        }) => assert!(value.is_nan()),
        other => panic!("{other:?}"),
    }
    bad[7 * 3 + 2] = f64::NEG_INFINITY;
    assert!(matches!(
        GmmParams::new(2).fit(&bad, 3),
        Err(GmmError::NonFinite { row: 7, col: 2, .. })
    ));
    // Constant channel: fatal when standardising or with reg_covar = 0, fine otherwise.
    let mut constant = d.clone();
    for row in constant.chunks_exact_mut(3) {
        row[1] = 4.0;
    }
    assert!(matches!(
        GmmParams::new(2).standardize(true).fit(&constant, 3),
        Err(GmmError::ConstantChannel { col: 1, .. })
    ));
    assert!(matches!(
        GmmParams::new(2).reg_covar(0.0).fit(&constant, 3),
        Err(GmmError::ConstantChannel { col: 1, .. })
    ));
    assert!(GmmParams::new(2).fit(&constant, 3).is_ok());
    // Duplicates: 60 rows but only 2 distinct points.
    let dup: Vec<f64> = (0..60)
        .flat_map(|i| {
            if i % 2 == 0 {
                [1.0, 2.0, 3.0]
            } else {
                [4.0, 5.0, 6.0]
            }
        })
        .collect();
    assert!(matches!(
        GmmParams::new(3).fit(&dup, 3),
        Err(GmmError::TooFewDistinct {
            distinct: 2,
            n_components: 3
        })
    ));
    assert!(GmmParams::new(2).fit(&dup, 3).is_ok());
}

#[test]
fn collapse_is_reseeded_once_then_reported_with_a_hint() {
    // Two tight clusters of 10 distinct points and 4 components with no regularisation: the
    // spare components lose their support or become singular.
    let mut pts = Vec::new();
    for i in 0..10 {
        let e = i as f64 * 1e-9;
        pts.extend([e, 0.0, -e]);
        pts.extend([100.0 + e, 100.0, 100.0 - 2.0 * e]);
    }
    match GmmParams::new(4).reg_covar(0.0).max_iter(50).fit(&pts, 3) {
        Err(e @ GmmError::CollapsedComponent { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("fewer components") && msg.contains("reg_covar"),
                "{msg}"
            );
        }
        other => panic!("expected a collapse, got {other:?}"),
    }
    // With regularisation the same data fits (components may be reseeded, not fatal).
    assert!(GmmParams::new(2).reg_covar(1e-3).fit(&pts, 3).is_ok());
}

#[test]
fn explicit_init_is_validated() {
    let d = data();
    let init = |w: Option<Vec<f64>>, m: Option<Vec<f64>>, c: Option<InitCovariance>| {
        GmmParams::new(2)
            .init(Init::Explicit {
                weights: w,
                means: m,
                covariance: c,
            })
            .fit(&d, 3)
    };
    let field = |r: Result<contactd_gmm::FitResult, GmmError>| match r {
        Err(GmmError::InvalidInit { field, problem }) => (field, problem),
        other => panic!("{other:?}"),
    };
    assert_eq!(field(init(Some(vec![1.0]), None, None)).0, "weights");
    assert_eq!(field(init(Some(vec![0.7, 0.7]), None, None)).0, "weights");
    assert_eq!(field(init(Some(vec![-0.5, 1.5]), None, None)).0, "weights");
    assert_eq!(field(init(None, Some(vec![0.0; 5]), None)).0, "means");
    assert_eq!(field(init(None, Some(vec![f64::NAN; 6]), None)).0, "means");
    let not_pd = vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0];
    let eye = vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let (f, p) = field(init(
        None,
        None,
        Some(InitCovariance::Precisions([eye.clone(), not_pd].concat())),
    ));
    assert_eq!(f, "precisions");
    assert!(p.contains("component 1"), "{p}");
    assert_eq!(
        field(init(
            None,
            None,
            Some(InitCovariance::Covariances(eye.clone()))
        ))
        .0,
        "covariances"
    );
    // Partial init (means only) takes the rest from k-means and converges to the blobs.
    let fit = init(None, Some(vec![0.0, 0.0, 0.0, 5.0, 5.0, 5.0]), None).unwrap();
    assert!((fit.model.means()[0]).abs() < 0.3 && (fit.model.means()[3] - 5.0).abs() < 0.3);
    // Covariances instead of precisions, and diag layout.
    let fit = GmmParams::new(2)
        .covariance_type(CovarianceType::Diag)
        .init(Init::Explicit {
            weights: Some(vec![0.5, 0.5]),
            means: Some(vec![0.0, 0.0, 0.0, 5.0, 5.0, 5.0]),
            covariance: Some(InitCovariance::Covariances(vec![1.0; 6])),
        })
        .fit(&d, 3)
        .unwrap();
    assert!(fit.converged);
}
