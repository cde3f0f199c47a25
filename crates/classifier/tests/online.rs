//! The online classifier: posteriors are distributions, invalid input changes nothing,
//! outputs are deterministic and match the offline path.

mod common;

use contactd_classifier::train::train;
use contactd_classifier::{MAX_PHASES, Model, OnlineClassifier, Output, classify_run};
use proptest::prelude::*;
use std::sync::OnceLock;

fn model() -> &'static Model {
    static M: OnceLock<Model> = OnceLock::new();
    M.get_or_init(|| {
        let runs: Vec<_> = common::bundled("shore6")
            .iter()
            .take(2)
            .map(|r| common::thin(r, 5))
            .collect();
        let mut cfg = common::fixed(3);
        cfg.tare_grid = vec![0.2]; // exercise the causal tare too
        // ... and the causal feature state.
        if let Some(f) = cfg.fixed.as_mut() {
            f.features = contactd_classifier::FeatureSet::Context;
        }
        train(&cfg, &runs, None).unwrap().0
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn posteriors_sum_to_one(ws in proptest::collection::vec(proptest::array::uniform6(-50.0f64..50.0), 1..20)) {
        let m = model();
        let mut c = OnlineClassifier::new(m);
        let mut o = Output::default();
        for w in &ws {
            c.step(w, &mut o);
            prop_assert!(o.valid);
            let n = o.n_phases as usize;
            prop_assert_eq!(n, m.n_phases());
            let s: f64 = o.posterior[..n].iter().sum();
            let sf: f64 = o.posterior_filtered[..n].iter().sum();
            prop_assert!((s - 1.0).abs() < 1e-9, "raw sums to {}", s);
            prop_assert!((sf - 1.0).abs() < 1e-9, "filtered sums to {}", sf);
            prop_assert!(o.posterior[n..].iter().all(|&p| p == 0.0));
            prop_assert!(o.margin >= 0.0 && o.margin.is_finite());
            prop_assert!(o.margin_filtered >= 0.0 && o.margin_filtered.is_finite());
            let best = o.posterior[..n].iter().cloned().fold(0.0, f64::max);
            prop_assert_eq!(o.posterior[o.decision as usize], best);
        }
    }
}

#[test]
fn non_finite_wrench_is_invalid_and_changes_nothing() {
    let m = model();
    let run = common::thin(&common::bundled("shore6")[3], 10);
    let mut a = OnlineClassifier::new(m);
    let mut b = OnlineClassifier::new(m);
    let (mut oa, mut ob) = (Output::default(), Output::default());
    for (i, w) in run.wrench.iter().enumerate() {
        if i % 7 == 3 {
            let mut bad = *w;
            bad[i % 6] = if i % 2 == 0 { f64::NAN } else { f64::INFINITY };
            a.step(&bad, &mut oa);
            assert!(!oa.valid);
        }
        a.step(w, &mut oa);
        b.step(w, &mut ob);
        assert_eq!(oa, ob, "sample {i}");
    }
}

#[test]
fn classify_run_is_the_online_path_and_deterministic() {
    let m = model();
    let run = common::thin(&common::bundled("shore6")[3], 10);
    let offline = classify_run(m, &run);
    assert_eq!(offline, classify_run(m, &run));
    let mut c = OnlineClassifier::new(m);
    let mut o = Output::default();
    for (w, want) in run.wrench.iter().zip(&offline) {
        c.step(w, &mut o);
        assert_eq!(&o, want);
    }
    // reset() starts over exactly like a fresh classifier.
    c.reset();
    for (w, want) in run.wrench.iter().zip(&offline).take(50) {
        c.step(w, &mut o);
        assert_eq!(&o, want);
    }
}

#[test]
fn skip_moves_the_filter_forward() {
    let m = model();
    let w = [0.0, 0.0, 5.0, 0.0, 0.0, 0.0];
    let mut a = OnlineClassifier::new(m);
    let mut b = OnlineClassifier::new(m);
    let (mut oa, mut ob) = (Output::default(), Output::default());
    a.step(&w, &mut oa);
    b.step(&w, &mut ob);
    a.skip(5000);
    a.step(&w, &mut oa);
    b.step(&w, &mut ob);
    // The per-sample part is unaffected, the filtered belief is not.
    assert_eq!(oa.posterior, ob.posterior);
    assert_ne!(oa.posterior_filtered, ob.posterior_filtered);
    assert!(oa.n_phases as usize <= MAX_PHASES);
}
