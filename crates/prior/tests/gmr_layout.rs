//! GMR of the prior against the closed form of a single joint Gaussian, for both the
//! offline regressor (all outputs) and the live predictor (wrench marginal), plus model file
//! round trip and validation on load.

mod common;

use contactd_prior::{PriorModel, PriorOutput, PriorPredictor, TrainConfig, train_demos};

fn single_gaussian_model() -> PriorModel {
    let demos = vec![
        common::linear_demo("a0", "soft", 2.0, 300, 1),
        common::linear_demo("a1", "soft", 2.0, 300, 2),
        common::linear_demo("b0", "hard", 6.0, 300, 3),
        common::linear_demo("b1", "hard", 6.0, 300, 4),
    ];
    let cfg = TrainConfig {
        candidates: vec![1],
        decimate: 1,
        threads: 1,
        ..TrainConfig::default()
    };
    train_demos(&demos, &cfg).unwrap().0
}

/// Closed form `mu_o + S_oi S_ii^-1 (x - mu_i)` and `S_oo - S_oi S_ii^-1 S_io` for a 2-D input.
fn closed_form(
    mu: &[f64],
    s: &[f64],
    d: usize,
    x: [f64; 2],
    outs: &[usize],
) -> (Vec<f64>, Vec<f64>) {
    let (a, b, c) = (s[0], s[1], s[d + 1]);
    let det = a * c - b * b;
    let inv = [c / det, -b / det, -b / det, a / det];
    let dx = [x[0] - mu[0], x[1] - mu[1]];
    let gain = |o: usize| -> [f64; 2] {
        let so = [s[o * d], s[o * d + 1]];
        [
            so[0] * inv[0] + so[1] * inv[2],
            so[0] * inv[1] + so[1] * inv[3],
        ]
    };
    let mean = outs
        .iter()
        .map(|&o| {
            let g = gain(o);
            mu[o] + g[0] * dx[0] + g[1] * dx[1]
        })
        .collect();
    let mut cov = Vec::new();
    for &o in outs {
        let g = gain(o);
        for &q in outs {
            cov.push(s[o * d + q] - g[0] * s[q * d] - g[1] * s[q * d + 1]);
        }
    }
    (mean, cov)
}

#[test]
fn regressor_and_predictor_match_the_closed_form() {
    let model = single_gaussian_model();
    let layout = model.layout();
    assert!(layout.material_input && layout.pose);
    assert_eq!(model.materials(), ["hard", "soft"]);
    assert_eq!(model.n_components(), 1);
    let g = model.gmm();
    let d = g.dim();
    assert_eq!(d, 20);
    let mu = g.component_mean(0);
    let s = g.component_covariance(0);
    let mut reg = model.regressor().unwrap();
    let mut pred = PriorPredictor::new(&model).unwrap();
    let all: Vec<usize> = (2..d).collect();
    let wrench: Vec<usize> = (14..20).collect();
    for (t, code) in [(0.0, 0u8), (1.5, 1), (3.0, 0), (5.9, 1)] {
        let x = [t, f64::from(code)];
        let (m_all, c_all) = closed_form(&mu, &s, d, x, &all);
        let mut mean = vec![0.0; 18];
        let mut cov = vec![0.0; 18 * 18];
        reg.predict(t, code, &mut mean, Some(&mut cov)).unwrap();
        for k in 0..18 {
            let tol = 1e-7 * (1.0 + m_all[k].abs());
            assert!(
                (mean[k] - m_all[k]).abs() < tol,
                "mean {k}: {} vs {}",
                mean[k],
                m_all[k]
            );
        }
        for k in 0..18 * 18 {
            let tol = 1e-7 * (1.0 + c_all[k].abs());
            assert!(
                (cov[k] - c_all[k]).abs() < tol,
                "cov {k}: {} vs {}",
                cov[k],
                c_all[k]
            );
        }
        // The live path: wrench block only, same numbers; the Mahalanobis distance of a
        // measured wrench one conditional std above the mean on fz alone is exactly 1 only if
        // fz is uncorrelated, so compare with the closed-form quadratic form instead.
        let (m_w, c_w) = closed_form(&mu, &s, d, x, &wrench);
        let mut w = [0.0; 6];
        w.copy_from_slice(&m_w);
        w[2] += c_w[2 * 6 + 2].sqrt();
        let mut out = PriorOutput::default();
        pred.reset();
        pred.step_since_contact(t, code, &w, &mut out);
        assert!(out.valid);
        for k in 0..6 {
            assert!((out.expected_wrench[k] - m_w[k]).abs() < 1e-7 * (1.0 + m_w[k].abs()));
            assert!((out.expected_std[k] - c_w[k * 7].sqrt()).abs() < 1e-7);
        }
        let mut c6 = [0.0; 36];
        c6.copy_from_slice(&c_w);
        let mut diff = [0.0; 6];
        diff[2] = c_w[14].sqrt();
        let want = contactd_prior::mahalanobis6(&c6, &diff).unwrap();
        assert!(
            (out.deviation - want).abs() < 1e-6 * want,
            "{} vs {want}",
            out.deviation
        );
        assert!(
            out.deviation >= 1.0 - 1e-9,
            "conditioning on the others only widens"
        );
    }
    // The hard material ramps faster: the prior knows it.
    let mut a = vec![0.0; 18];
    let mut b = vec![0.0; 18];
    reg.predict(5.0, 0, &mut a, None).unwrap();
    reg.predict(5.0, 1, &mut b, None).unwrap();
    assert!(
        a[12 + 2] < b[12 + 2] - 5.0,
        "fz hard {} vs soft {}",
        a[14],
        b[14]
    );
}

#[test]
fn concurrent_saves_of_one_file_never_mix_and_leave_no_temporary() {
    let model = single_gaussian_model();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("prior.json");
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                for _ in 0..10 {
                    model.save(&path).unwrap();
                }
            });
        }
    });
    // Whoever renamed last, the file is one whole model ...
    let back = PriorModel::load(&path).unwrap();
    assert_eq!(back.materials(), model.materials());
    // ... and the folder holds nothing else.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("prior.json")]);
}

#[test]
fn model_file_round_trips_and_is_validated_on_load() {
    let model = single_gaussian_model();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("prior.json");
    model.save(&path).unwrap();
    let back = PriorModel::load(&path).unwrap();
    // serde_json's default float parsing may differ in the last bit: compare predictions.
    let (mut ra, mut rb) = (model.regressor().unwrap(), back.regressor().unwrap());
    let (mut a, mut b) = (vec![0.0; 18], vec![0.0; 18]);
    for t in [0.0, 2.5, 5.0] {
        ra.predict(t, 1, &mut a, None).unwrap();
        rb.predict(t, 1, &mut b, None).unwrap();
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + x.abs()))
        );
    }
    assert_eq!(back.materials(), model.materials());
    assert_eq!(
        back.log().lower_bound_history,
        model.log().lower_bound_history
    );
    assert!(!model.log().lower_bound_history.is_empty());
    let json: serde_json::Value = serde_json::from_str(&model.to_json()).unwrap();
    let tamper = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v = json.clone();
        f(&mut v);
        PriorModel::from_json(&v.to_string())
            .unwrap_err()
            .to_string()
    };
    assert!(tamper(&|v| v["version"] = 99.into()).contains("version"));
    assert!(tamper(&|v| v["format"] = "x".into()).contains("format"));
    assert!(tamper(&|v| v["materials"] = serde_json::json!(["hard"])).contains("material"));
    assert!(tamper(&|v| v["max_duration_s"] = serde_json::json!([1.0])).contains("max_duration_s"));
    assert!(tamper(&|v| v["reference_rotation"][0] = 2.0.into()).contains("reference_rotation"));
    assert!(tamper(&|v| v["layout"]["pose"] = false.into()).contains("dimension"));
    assert!(tamper(&|v| v["onset"]["threshold_off_n"] = 99.0.into()).contains("threshold_off_n"));
    assert!(tamper(&|v| v["gmm"]["weights"][0] = 0.5.into()).contains("weight"));
    let e = PriorModel::load(&dir.path().join("missing.json")).unwrap_err();
    assert!(e.to_string().contains("missing.json"));
    std::fs::write(&path, "{ not json").unwrap();
    let e = PriorModel::load(&path).unwrap_err().to_string();
    assert!(e.contains("prior.json") && e.contains("line 1"), "{e}");
}

#[test]
fn wrench_only_runs_give_a_wrench_only_prior() {
    // Like the bundled runs: wrench and labels, no pose.
    let strip = |mut d: contactd_prior::Demo| {
        d.position = None;
        d.rot = None;
        d.twist = None;
        d
    };
    let demos: Vec<_> = [
        (1, "soft", 2.0),
        (2, "soft", 2.0),
        (3, "hard", 6.0),
        (4, "hard", 6.0),
    ]
    .iter()
    .map(|&(s, m, k)| strip(common::linear_demo(&format!("r{s}"), m, k, 200, s)))
    .collect();
    let cfg = TrainConfig {
        candidates: vec![1, 2],
        decimate: 2,
        threads: 1,
        ..TrainConfig::default()
    };
    let (model, report) = train_demos(&demos, &cfg).unwrap();
    assert!(!report.pose && !model.layout().pose);
    assert_eq!(model.gmm().dim(), 8);
    assert_eq!(report.cv.len(), 2);
    let ev = contactd_prior::evaluate_demos(&model, &demos).unwrap();
    for m in &ev.materials {
        assert!(m.position.is_none() && m.twist.is_none() && m.power.is_none());
        // fz ramps by slope * t with noise 0.1: the prior follows the ramp closely.
        assert!(m.force.rmse[2] < 0.3, "{}: {:?}", m.material, m.force);
    }
    let mut p = PriorPredictor::new(&model).unwrap();
    let mut out = PriorOutput::default();
    p.step_since_contact(
        2.0,
        model.material_code("hard").unwrap(),
        &[6.0, 0.0, -14.0, 0.0, 0.0, 0.0],
        &mut out,
    );
    assert!(
        out.valid && (out.expected_wrench[2] + 14.0).abs() < 0.5,
        "{out:?}"
    );
}
