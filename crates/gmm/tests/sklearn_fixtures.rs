//! Agreement with scikit-learn 1.9 `GaussianMixture`: from the same explicit initial parameters,
//! our EM must follow the same trajectory (lower bound after every iteration) and end at the same
//! parameters, to a relative 1e-6 or better. Fixtures come from `scripts/sklearn_fixtures.py`.

use contactd_gmm::{CovarianceType, GmmParams, Init, InitCovariance};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    name: String,
    sklearn_version: String,
    covariance_type: CovarianceType,
    dim: usize,
    n_components: usize,
    reg_covar: f64,
    iterations: usize,
    data: Vec<f64>,
    init_weights: Vec<f64>,
    init_means: Vec<f64>,
    init_precisions: Vec<f64>,
    lower_bounds: Vec<f64>,
    weights: Vec<f64>,
    means: Vec<f64>,
    covariances: Vec<f64>,
    score: f64,
}

/// Largest error relative to `max(|want_i|, 1e-3 max_j |want_j|)` (the floor keeps near-zero
/// off-diagonal covariances from dominating).
fn max_rel(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    got.iter()
        .zip(want)
        .map(|(g, w)| (g - w).abs() / w.abs().max(1e-3 * scale))
        .fold(0.0, f64::max)
}

fn check(file: &str) {
    let text = std::fs::read_to_string(format!(
        "{}/tests/fixtures/{file}.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let f: Fixture = serde_json::from_str(&text).unwrap();
    assert!(
        f.sklearn_version.starts_with("1.9"),
        "{}",
        f.sklearn_version
    );
    let fit = GmmParams::new(f.n_components)
        .covariance_type(f.covariance_type)
        .reg_covar(f.reg_covar)
        .tol(0.0)
        .max_iter(f.iterations)
        .init(Init::Explicit {
            weights: Some(f.init_weights.clone()),
            means: Some(f.init_means.clone()),
            covariance: Some(InitCovariance::Precisions(f.init_precisions.clone())),
        })
        .fit(&f.data, f.dim)
        .unwrap();
    assert_eq!(fit.n_iter, f.iterations, "{}", f.name);
    assert!(!fit.converged);
    let lb = max_rel(&fit.lower_bound_history, &f.lower_bounds);
    let w = max_rel(fit.model.weights(), &f.weights);
    let m = max_rel(fit.model.means(), &f.means);
    let c = max_rel(fit.model.covariances(), &f.covariances);
    let s = ((fit.model.mean_log_likelihood(&f.data) - f.score) / f.score).abs();
    println!(
        "{}: max relative error lower bounds {lb:.1e}, weights {w:.1e}, means {m:.1e}, covariances {c:.1e}, score {s:.1e}",
        f.name
    );
    for (what, e) in [
        ("lower bounds", lb),
        ("weights", w),
        ("means", m),
        ("covariances", c),
        ("score", s),
    ] {
        assert!(e < 1e-6, "{}: {what} differ by {e:e}", f.name);
    }
}

#[test]
fn full_6d_matches_sklearn() {
    check("full_6d");
}

#[test]
fn diag_6d_matches_sklearn() {
    check("diag_6d");
}

#[test]
fn full_10d_general_path_matches_sklearn() {
    check("full_10d");
}

#[test]
fn spherical_4d_matches_sklearn() {
    check("spherical_4d");
}

#[test]
fn tied_4d_matches_sklearn() {
    check("tied_4d");
}
