//! Cross-validation chooses the feature set: where the lateral force's direction changes from
//! run to run, the axis invariants (either set of them) generalise and the wrench does not.

mod common;

use contactd_classifier::eval::{EvalOptions, evaluate_with};
use contactd_classifier::train::train;
use contactd_classifier::{FeatureSet, classify_run};

#[test]
fn cv_picks_the_axis_invariants_when_runs_differ_by_a_turn_about_z() {
    // Four shore6 runs, each turned by its own angle; a fifth, turned by yet another, is the
    // test run.
    let angles = [0.0, 1.6, 3.1, 4.7, 2.3];
    let runs: Vec<_> = common::bundled("shore6")
        .iter()
        .take(5)
        .zip(angles)
        .map(|(r, a)| common::turned(&common::thin(r, 3), a))
        .collect();
    let mut cfg = common::quick();
    cfg.m_max = 2;
    cfg.feature_sets = FeatureSet::ALL.to_vec();
    let (model, report) = train(&cfg, &runs[..4], None).unwrap();
    // Both sets were scored, and the table says which row is which.
    for f in FeatureSet::ALL {
        assert!(
            report.table.iter().any(|r| r.config.features == f),
            "{f} missing from the CV table"
        );
    }
    let best = |f: FeatureSet| {
        report
            .table
            .iter()
            .filter(|r| r.config.features == f)
            .filter_map(|r| r.cv_csr)
            .fold(0.0, f64::max)
    };
    // Both invariant sets (with tz, and with |f| in its place) are unchanged by the turns.
    let wrench = best(FeatureSet::Wrench);
    let invariant = best(FeatureSet::AxisInvariant).max(best(FeatureSet::NoTwist));
    assert!(
        invariant > wrench + 0.03,
        "CV CSR: wrench {wrench}, invariants {invariant}"
    );
    let chosen = model.config().features;
    assert!(
        matches!(chosen, FeatureSet::AxisInvariant | FeatureSet::NoTwist),
        "{chosen}"
    );
    assert_eq!(model.scaling().features, chosen);
    let ev = evaluate_with(&model, &runs[4..], &EvalOptions::default()).unwrap();
    assert!(ev.csr > 0.8, "raw CSR {}", ev.csr);

    // The online path sees the same features: turning the test run again changes nothing
    // (up to rounding in the turn itself).
    let again = common::turned(&runs[4], 0.9);
    let (a, b) = (classify_run(&model, &runs[4]), classify_run(&model, &again));
    let same = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| x.decision_filtered == y.decision_filtered)
        .count();
    assert!(
        same as f64 >= 0.999 * a.len() as f64,
        "{same} of {}",
        a.len()
    );
    for (x, y) in a.iter().zip(&b) {
        for k in 0..5 {
            let (l, m) = (x.log_likelihood[k], y.log_likelihood[k]);
            assert!((l - m).abs() <= 1e-6 * (1.0 + l.abs()), "{l} vs {m}");
        }
    }
}

#[test]
fn a_fixed_configuration_uses_its_own_feature_set_only() {
    let runs: Vec<_> = common::bundled("shore30")
        .iter()
        .take(3)
        .map(|r| common::thin(r, 6))
        .collect();
    let mut cfg = common::fixed(1);
    if let Some(f) = cfg.fixed.as_mut() {
        f.features = FeatureSet::AxisInvariant;
    }
    cfg.feature_sets = vec![FeatureSet::Wrench];
    let (model, report) = train(&cfg, &runs, None).unwrap();
    assert_eq!(report.table.len(), 1);
    assert_eq!(report.table[0].config.features, FeatureSet::AxisInvariant);
    assert_eq!(model.scaling().features, FeatureSet::AxisInvariant);
    assert!(model.config().to_string().ends_with("axis-invariant"));
}
