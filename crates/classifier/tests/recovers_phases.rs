//! On bundled runs the classifier recovers the phases well.

mod common;

use contactd_classifier::eval::{EvalOptions, evaluate_with};
use contactd_classifier::train::train;

#[test]
fn shore6_trained_on_three_runs_recovers_the_fourth() {
    let runs: Vec<_> = common::bundled("shore6")
        .iter()
        .take(4)
        .map(|r| common::thin(r, 2))
        .collect();
    let mut cfg = common::quick();
    cfg.covariances = vec![
        contactd_classifier::Covariance::Diag,
        contactd_classifier::Covariance::Full,
    ];
    let (model, report) = train(&cfg, &runs[..3], None).unwrap();
    assert_eq!(report.table.len(), 6);
    assert!(report.selected_cv_csr.unwrap() > 0.6, "{report:?}");
    let ev = evaluate_with(&model, &runs[3..], &EvalOptions::default()).unwrap();
    assert!(ev.samples > 2000);
    assert!(ev.csr > 0.8, "raw CSR {}", ev.csr);
    assert!(ev.csr_filtered > 0.8, "filtered CSR {}", ev.csr_filtered);
    // The filter must not cost accuracy beyond noise (on the bundled runs it gains 1-2 points
    // on the full data; on this thinned, 3-run fit it can lose about one).
    assert!(
        ev.csr_filtered >= ev.csr - 0.02,
        "{} < {}",
        ev.csr_filtered,
        ev.csr
    );
    // Recall of every phase is substantial after filtering: all five phases are found.
    for p in &ev.per_phase_filtered {
        assert!(p.recall > 0.4, "{p:?}");
    }
}
