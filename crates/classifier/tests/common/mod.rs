//! Shared helpers: the bundled runs and a small, fast training configuration.
#![allow(dead_code, unreachable_pub)]

use contactd_classifier::train::{Search, TrainConfig};
use contactd_classifier::{Covariance, FeatureSet, MixtureConfig};
use contactd_recording::Run;
use std::path::PathBuf;

/// The bundled runs of a material: `sim/runs/<material>/` in the repository, or the shared
/// recordings they were converted from.
pub fn bundled(material: &str) -> Vec<Run> {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../sim/runs")
        .join(material);
    let shared = PathBuf::from("/work/shared/recordings").join(material);
    for dir in [repo, shared] {
        if dir.is_dir()
            && let Ok(runs) = contactd_recording::load_runs(std::slice::from_ref(&dir))
            && !runs.is_empty()
        {
            return runs;
        }
    }
    panic!("no bundled runs for {material} under sim/runs or /work/shared/recordings");
}

/// Thins a run to every `k`-th sample (keeps tests fast; the phase structure stays).
pub fn thin(run: &Run, k: usize) -> Run {
    let mut r = run.clone();
    r.t = run.t.iter().step_by(k).copied().collect();
    r.wrench = run.wrench.iter().step_by(k).copied().collect();
    r.phase = run
        .phase
        .as_ref()
        .map(|p| p.iter().step_by(k).copied().collect());
    r.pose = None;
    r.joints = None;
    r.meta.rate_hz = run.meta.rate_hz.map(|h| h / k as f64);
    r
}

/// A quick configuration: small sweep on the wrench, few EM iterations, thinned fitting data.
pub fn quick() -> TrainConfig {
    TrainConfig {
        m_max: 3,
        feature_sets: vec![FeatureSet::Wrench],
        covariances: vec![Covariance::Full],
        reg_grid: vec![1e-3],
        search: Search::Grid,
        leak_grid: vec![1e-4, 1e-2],
        tempering_grid: vec![0.1, 0.5],
        max_iter: 30,
        max_fit_samples: 400,
        tare_grid: vec![0.0],
        ..TrainConfig::default()
    }
}

/// A fixed configuration (no mixture search, the filter still chosen by CV).
pub fn fixed(m: usize) -> TrainConfig {
    TrainConfig {
        fixed: Some(MixtureConfig::wrench(m, Covariance::Full, 1e-3)),
        ..quick()
    }
}

/// `run` with the lateral force and torque turned by `angle` rad about the tool z axis, as if
/// the hole had been on another side of the peg.
pub fn turned(run: &Run, angle: f64) -> Run {
    let (s, c) = angle.sin_cos();
    let mut r = run.clone();
    for w in &mut r.wrench {
        let [fx, fy, fz, tx, ty, tz] = *w;
        *w = [
            c * fx - s * fy,
            s * fx + c * fy,
            fz,
            c * tx - s * ty,
            s * tx + c * ty,
            tz,
        ];
    }
    r
}
