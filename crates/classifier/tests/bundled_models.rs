//! The committed models load, are valid, and reproduce their held-out scores.

mod common;

use contactd_classifier::Model;
use contactd_classifier::eval::evaluate;
use std::path::PathBuf;

fn load(material: &str) -> Model {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/models")
        .join(format!("{material}.json"));
    Model::load(&p).unwrap()
}

#[test]
fn bundled_models_score_on_their_held_out_run() {
    // Floors a little under run 04's figures in docs/benchmarks.md (classifier section: shore6
    // 98.25 / 98.13 %, shore30 97.89 / 98.60 %), so that a retrained model that got worse fails.
    for (material, floor_raw, floor_filtered) in [("shore6", 0.97, 0.97), ("shore30", 0.97, 0.975)]
    {
        let model = load(material);
        assert_eq!(model.n_phases(), 5);
        let report = model
            .provenance()
            .report
            .as_ref()
            .expect("a training report");
        // The default procedure: calibrated, with a novelty threshold.
        assert!(model.confidence().novelty_threshold.is_some());
        assert!(report.confidence.is_some());
        assert!(
            report
                .train_runs
                .iter()
                .all(|r| !r.ends_with("04") && !r.ends_with("05"))
        );
        let test = &common::bundled(material)[4];
        let ev = evaluate(&model, std::slice::from_ref(test), false).unwrap();
        assert!(ev.csr > floor_raw, "{material}: raw CSR {}", ev.csr);
        assert!(
            ev.csr_filtered > floor_filtered,
            "{material}: filtered CSR {}",
            ev.csr_filtered
        );
    }
}
