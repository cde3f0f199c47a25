//! A constant sensor offset of the size the sensor model gives (tare residual plus bias drift)
//! barely moves the bundled models' decisions: the default training picks a tare window by
//! cross-validation, and the context features' trend and spreads do not see an offset.

mod common;

use contactd_classifier::{Model, classify_run};
use std::path::PathBuf;

#[test]
fn a_constant_offset_barely_moves_the_decisions() {
    for material in ["shore30", "shore6"] {
        let model = Model::load(
            &PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join(format!("../../config/models/{material}.json")),
        )
        .unwrap();
        let run = &common::bundled(material)[4];
        let base = classify_run(&model, run);
        for off in [
            [0.3, -0.3, 0.3, 0.01, -0.01, 0.005],
            [-0.3, 0.2, -0.3, -0.01, 0.01, -0.005],
        ] {
            let mut shifted = run.clone();
            for w in &mut shifted.wrench {
                for d in 0..6 {
                    w[d] += off[d];
                }
            }
            let out = classify_run(&model, &shifted);
            let n = base.len() as f64;
            let same = base
                .iter()
                .zip(&out)
                .filter(|(a, b)| a.decision == b.decision)
                .count() as f64;
            let same_f = base
                .iter()
                .zip(&out)
                .filter(|(a, b)| a.decision_filtered == b.decision_filtered)
                .count() as f64;
            eprintln!(
                "{material} offset {off:?}: {:.2} % raw and {:.2} % filtered decisions unchanged (tare {} s)",
                100.0 * same / n,
                100.0 * same_f / n,
                model.scaling().tare_s
            );
            assert!(same / n > 0.97, "{material}: raw {}", same / n);
            assert!(same_f / n > 0.97, "{material}: filtered {}", same_f / n);
        }
    }
}
