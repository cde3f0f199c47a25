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
    // 94.2 / 98.0 %, shore30 86.0 / 90.9 %), so that a retrained model that got worse fails.
    for (material, floor_raw, floor_filtered) in [("shore6", 0.93, 0.97), ("shore30", 0.85, 0.90)] {
        let model = load(material);
        assert_eq!(model.n_phases(), 5);
        let report = model.provenance().report.as_ref().unwrap();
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
