//! End to end on simulated runs with pose (both materials): pipeline, leave-one-run-out CV over
//! M, final fit, evaluation on held-out seeds, and the live predictor on a held-out run.
//! Kept small (2 runs per material, every 25th sample) so it stays well under the time budget.

use contactd_prior::{PriorOutput, PriorPredictor, TrainConfig, evaluate, train};
use contactd_sim::{Material, SimConfig, simulate};

#[test]
fn cross_validated_prior_on_simulated_runs() {
    let mut runs = Vec::new();
    for m in [Material::Shore30, Material::Shore6] {
        for seed in 0..2 {
            runs.push(simulate(&SimConfig::new(m, seed)).unwrap());
        }
    }
    let cfg = TrainConfig {
        candidates: vec![1, 4],
        decimate: 25,
        max_iter: 100,
        tol: 1e-4,
        threads: 0,
        ..TrainConfig::default()
    };
    let (model, report) = train(&runs, &cfg).unwrap();
    assert!(report.pose);
    assert_eq!(report.cv.len(), 2);
    assert!(
        report.cv.iter().all(|p| p.folds == 4 && p.rmse.is_some()),
        "{:?}",
        report.cv
    );
    // More than one component must beat a single Gaussian (a linear trend in time) here: the
    // peg-in-hole program has distinct phases.
    let r1 = report.cv[0].rmse.unwrap();
    let r4 = report.cv[1].rmse.unwrap();
    assert!(r4 < r1, "CV RMSE M=1 {r1} vs M=4 {r4}");
    assert_eq!(report.n_components, 4);
    assert!(!model.log().lower_bound_history.is_empty());
    // EM climbs, but not strictly: `reg_covar` (1e-4 here) is added after the M-step's
    // maximisation, so near convergence the lower bound may dip by a tiny amount (1.7e-7 nat
    // per sample was seen here), as in scikit-learn. A real fault would move it by far more.
    let h = &model.log().lower_bound_history;
    assert!(h.last().unwrap() > h.first().unwrap(), "{h:?}");
    for w in h.windows(2) {
        assert!(w[1] >= w[0] - 1e-5, "{w:?}");
    }
    let test: Vec<_> = [Material::Shore30, Material::Shore6]
        .iter()
        .map(|&m| simulate(&SimConfig::new(m, 40)).unwrap())
        .collect();
    let ev = evaluate(&model, &test).unwrap();
    assert_eq!(ev.materials.len(), 2);
    for m in &ev.materials {
        let p = m.position.as_ref().unwrap();
        let x = m.twist.as_ref().unwrap();
        let w = m.power.as_ref().unwrap();
        // Held-out runs: position within 3 cm of the prior and within 30 % of its range.
        assert!(
            p.total_rmse < 0.03 && p.total_percent < 30.0,
            "{}: {p:?}",
            m.material
        );
        assert!(x.total_percent < 20.0, "{}: {x:?}", m.material);
        assert!(w.total_percent < 20.0, "{}: {w:?}", m.material);
        assert!(
            m.force.total_percent < 40.0,
            "{}: {:?}",
            m.material,
            m.force
        );
    }
    // Live: a held-out shore30 run streamed through the predictor, with and without a 15 N
    // offset on fz for 5 s in the middle of the contact: the deviation must rise.
    let run = &test[0];
    let code = model.material_code("shore30").unwrap();
    let stream = |offset: f64| {
        let mut p = PriorPredictor::new(&model).unwrap();
        let mut out = PriorOutput::default();
        let (mut inside, mut n) = (0.0, 0usize);
        for (t, w) in run.t.iter().zip(&run.wrench) {
            let mut w = *w;
            let in_window = (30.0..35.0).contains(t);
            if in_window {
                w[2] += offset;
            }
            p.step(*t, code, &w, &mut out);
            if in_window && out.valid {
                inside += out.deviation;
                n += 1;
            }
        }
        inside / n.max(1) as f64
    };
    let nominal = stream(0.0);
    let faulty = stream(15.0);
    assert!(
        nominal.is_finite() && nominal < 6.0,
        "nominal deviation {nominal}"
    );
    assert!(
        faulty > 2.0 * nominal,
        "faulty {faulty} vs nominal {nominal}"
    );
}
