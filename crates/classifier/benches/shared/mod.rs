//! The model of the per-sample benchmark, shared by `benches/online.rs` and
//! `examples/step_profile.rs` (included by path) so that criterion, callgrind and the
//! best-of-batches driver all measure the same classifier: M components, full covariance,
//! 5 phases, one filter stage per phase, trained on bundled shore30 runs 00–02 with one thread
//! (the same model at any thread count; one thread keeps callgrind's totals free of pool noise).

use contactd_classifier::train::{Search, TrainConfig, train};
use contactd_classifier::{ClassifierError, Covariance, FeatureSet, MixtureConfig, Model};
use contactd_recording::Run;

pub(crate) fn bench_model(runs: &[Run], m: usize) -> Result<Model, ClassifierError> {
    bench_model_on(runs, m, FeatureSet::Wrench)
}

/// The same on another feature set (the default training's `context` carries a causal state).
pub(crate) fn bench_model_on(
    runs: &[Run],
    m: usize,
    features: FeatureSet,
) -> Result<Model, ClassifierError> {
    let cfg = TrainConfig {
        fixed: Some(MixtureConfig {
            features,
            ..MixtureConfig::wrench(m, Covariance::Full, 1e-3)
        }),
        tare_grid: vec![0.0],
        search: Search::Grid,
        stage_cap_grid: vec![1],
        max_iter: 50,
        max_fit_samples: 3000,
        threads: 1,
        ..TrainConfig::default()
    };
    Ok(train(&cfg, &runs[..3], None)?.0)
}
