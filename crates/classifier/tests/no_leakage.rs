//! Cross-validation never touches runs outside the fold's fitting runs.

mod common;

use contactd_classifier::filter::LeakMode;
use contactd_classifier::metrics::Confusion;
use contactd_classifier::train::train;
use contactd_classifier::{Model, ModelParts, classify_run};
use contactd_recording::Run;

fn runs() -> Vec<Run> {
    common::bundled("shore6")
        .iter()
        .take(3)
        .map(|r| common::thin(r, 4))
        .collect()
}

/// Each fold's CV score equals what a model trained on that fold's fitting runs alone scores on
/// the held-out run. If the fold's scaling, mixtures or durations (means and, for duration
/// chains, variances) saw the held-out run (or any other), the numbers would differ.
#[test]
fn cv_scores_equal_models_trained_without_the_held_out_run() {
    // Stage cap 1: the per-configuration row; cap 16: the filter search's chains, without and
    // with an emission floor (which the online classifier must then apply as CV did).
    for (cap, floor) in [(1, None), (16, None), (16, Some(3.0))] {
        cv_matches_fold_models(cap, floor);
    }
}

fn cv_matches_fold_models(cap: u32, floor: Option<f64>) {
    let runs = runs();
    let mut cfg = common::fixed(2);
    // One cap and one floor, so that the fold models below get the same kind of filter.
    cfg.stage_cap_grid = vec![cap];
    cfg.floor_grid = vec![floor];
    // The per-configuration rows carry a filtered score only when the selection uses it.
    cfg.select_by = contactd_classifier::train::SelectBy::Filtered;
    let (_, report) = train(&cfg, &runs, None).unwrap();
    assert_eq!(report.folds.len(), 3);
    let row = &report.table[0];
    // The per-configuration rows are scored with a leak to any phase.
    let (leak_mode, leak, tempering, expected) = if cap == 1 {
        (
            LeakMode::Any,
            row.leak.unwrap(),
            row.tempering.unwrap(),
            row.cv_csr_filtered.unwrap(),
        )
    } else {
        let best = report
            .filter_table
            .iter()
            .find(|r| r.cv_csr_filtered == report.selected_cv_csr_filtered.unwrap())
            .unwrap();
        assert_eq!(best.stage_cap, cap);
        assert_eq!(best.floor, floor);
        assert_eq!(report.filter.floor, floor);
        assert!(
            report.filter.stages.iter().any(|&s| s > 1),
            "{:?}",
            report.filter
        );
        (
            best.leak_mode,
            best.leak,
            best.tempering,
            best.cv_csr_filtered,
        )
    };
    let phases = report.phases.clone();
    let mut raw = Confusion::new(&phases);
    let mut filt = Confusion::new(&phases);
    for (k, fold) in report.folds.iter().enumerate() {
        assert_eq!(fold.score, vec![runs[k].meta.name.clone()]);
        assert!(!fold.fit.contains(&runs[k].meta.name));
        let fit: Vec<Run> = (0..runs.len())
            .filter(|&i| i != k)
            .map(|i| runs[i].clone())
            .collect();
        let (m, _) = train(&cfg, &fit, None).unwrap();
        // Same filter setting as the CV row, with the fold model's own durations.
        let mut parts: ModelParts = m.parts().clone();
        parts.filter.leak = leak;
        parts.filter.leak_mode = leak_mode;
        parts.filter.tempering = tempering;
        assert_eq!(parts.filter.floor, floor);
        let n = phases.len() as f64;
        parts.filter.initial = (0..phases.len())
            .map(|j| if j == 0 { 1.0 - leak } else { 0.0 } + leak / n)
            .collect();
        let m = Model::from_parts(parts).unwrap();
        let labels = runs[k].phase.as_ref().unwrap();
        for (o, &l) in classify_run(&m, &runs[k]).iter().zip(labels) {
            raw.add(l, o.valid.then_some(o.decision as usize));
            filt.add(l, o.valid.then_some(o.decision_filtered as usize));
        }
    }
    assert_eq!(raw.csr(), row.cv_csr.unwrap());
    assert_eq!(filt.csr(), expected, "cap {cap} floor {floor:?}");
}

/// With explicit validation runs, the final mixtures are fitted on the training runs only:
/// poisoning the validation labels cannot change them.
#[test]
fn validation_runs_do_not_enter_the_fit() {
    let runs = runs();
    let mut cfg = common::fixed(2);
    // A fixed cap: the chain then depends on the training durations only.
    cfg.stage_cap_grid = vec![16];
    let val = vec![runs[2].clone()];
    let mut poisoned = val.clone();
    if let Some(p) = poisoned[0].phase.as_mut() {
        p.reverse();
    }
    let (a, ra) = train(&cfg, &runs[..2], Some(&val)).unwrap();
    let (b, rb) = train(&cfg, &runs[..2], Some(&poisoned)).unwrap();
    assert_eq!(ra.folds.len(), 1);
    assert_eq!(ra.folds[0].score, vec![runs[2].meta.name.clone()]);
    for (ga, gb) in a.mixtures().iter().zip(b.mixtures()) {
        assert_eq!(ga.to_json(), gb.to_json());
    }
    assert_eq!(a.scaling(), b.scaling());
    assert_eq!(a.filter().stay, b.filter().stay);
    assert_eq!(a.filter().stages, b.filter().stages);
    // The selection score did see the poisoned labels: the test would notice a no-op.
    assert_ne!(ra.table[0].cv_csr, rb.table[0].cv_csr);
}

/// The sweep is deterministic and independent of the thread count.
#[test]
fn same_seed_same_model_any_thread_count() {
    let runs = runs();
    let mut cfg = common::quick();
    cfg.m_max = 2;
    cfg.threads = 1;
    let (a, ra) = train(&cfg, &runs, None).unwrap();
    cfg.threads = 2;
    let (b, rb) = train(&cfg, &runs, None).unwrap();
    assert_eq!(ra.selected, rb.selected);
    for (x, y) in ra.table.iter().zip(&rb.table) {
        assert_eq!(x.cv_csr, y.cv_csr);
        assert_eq!(x.cv_csr_filtered, y.cv_csr_filtered);
    }
    for (ga, gb) in a.mixtures().iter().zip(b.mixtures()) {
        assert_eq!(ga.to_json(), gb.to_json());
    }
}
