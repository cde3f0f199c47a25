//! Pipeline steps against hand-computed values on a tiny run.

use contactd_prior::pipeline::{fill_pose, line_outliers_dominant};
use contactd_prior::{PipelineConfig, PriorError, preprocess_run};
use contactd_recording::{Run, RunMeta};

fn yaw(a: f64, x: f64, y: f64, z: f64) -> [f64; 12] {
    [
        a.cos(),
        -a.sin(),
        0.0,
        x,
        a.sin(),
        a.cos(),
        0.0,
        y,
        0.0,
        0.0,
        1.0,
        z,
    ]
}

/// 9 samples at 10 Hz; fz = 0 0 2 4 4 8 2 0 0, so a 1 N threshold keeps raw samples 2..=6.
/// In the slice: x = 0, 1, 2, 3, 4 cm, y = 0 except 1 cm at the middle (an outlier),
/// z = 0.2 m with the first value missing, yaw +0.01 rad per sample, fx missing at raw 3.
fn tiny_run() -> Run {
    let n = 9;
    let fz = [0.0, 0.0, 2.0, 4.0, 4.0, 8.0, 2.0, 0.0, 0.0];
    let mut wrench: Vec<[f64; 6]> = fz.iter().map(|&f| [0.0, 0.0, f, 0.0, 0.0, 0.0]).collect();
    wrench[3][0] = f64::NAN;
    let mut pose: Vec<[f64; 12]> = (0..n)
        .map(|i| {
            let k = i as f64 - 2.0;
            yaw(0.01 * k, 0.01 * k, 0.0, 0.2)
        })
        .collect();
    pose[4][7] = 0.01;
    pose[2][11] = f64::NAN;
    Run {
        meta: RunMeta {
            name: "tiny".into(),
            material: Some("shore30".into()),
            rate_hz: Some(10.0),
            ..RunMeta::default()
        },
        t: (0..n).map(|i| i as f64 * 0.1).collect(),
        wrench,
        phase: None,
        pose: Some(pose),
        joints: None,
    }
}

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() < 1e-9, "{what}: {a} vs {b}");
}

#[test]
fn pipeline_matches_hand_values() {
    let cfg = PipelineConfig {
        contact_threshold_n: 1.0,
        contact_axes: vec![0, 1, 2],
        outlier_k: Some(1.5),
        ema_span: 3.0,
    };
    let d = preprocess_run(&tiny_run(), &cfg).unwrap();
    // Slicing: raw 2..=6, time from contact onset.
    assert_eq!(d.report.contact, (2, 6));
    assert_eq!(d.len(), 5);
    for (i, t) in d.t.iter().enumerate() {
        close(*t, 0.1 * i as f64, "tau");
    }
    // Fill: fx (raw 3) forward-filled from raw 2 (0); z backward-filled from the next (0.2).
    assert_eq!(d.report.wrench_filled, 1);
    assert_eq!(d.report.pose_filled, 1);
    let p = d.position.as_ref().unwrap();
    close(p[0][2], 0.2, "z filled");
    // Outliers: x dominant; y = 0 0 h 0 0 against x = 0..4 gives β = 0, α = h/5, residuals
    // -h/5 (x4) and 4h/5, σ = 2h/5; 4h/5 > 1.5 σ = 0.6 h, so the middle becomes h/5 = 2 mm.
    assert_eq!(d.report.outliers, 1);
    close(p[2][1], 0.002, "y replaced");
    close(p[1][1], 0.0, "y kept");
    // Twist at 10 Hz: vx = 0.01 m * 10 = 0.1 m/s; vy = 0, 0, +0.02, -0.02, 0; ωz = 0.1 rad/s.
    let xi = d.twist.as_ref().unwrap();
    assert_eq!(xi[0], [0.0; 6]);
    let vy = [0.0, 0.0, 0.02, -0.02, 0.0];
    for i in 1..5 {
        close(xi[i][0], 0.1, "vx");
        close(xi[i][1], vy[i], "vy");
        close(xi[i][5], 0.1, "wz");
        close(xi[i][3], 0.0, "wx");
    }
    // EMA, span 3 (α = 0.5) on fz = 2 4 4 8 2: 2, 3, 3.5, 5.75, 3.875.
    let fz: Vec<f64> = d.wrench.iter().map(|w| w[2]).collect();
    for (a, b) in fz.iter().zip([2.0, 3.0, 3.5, 5.75, 3.875]) {
        close(*a, b, "ema fz");
    }
    assert_eq!(d.material, "shore30");
}

#[test]
fn pipeline_rejects_bad_runs_with_names() {
    let cfg = PipelineConfig::default();
    let mut r = tiny_run();
    r.meta.material = None;
    let e = preprocess_run(&r, &cfg).unwrap_err();
    assert!(matches!(e, PriorError::Run { .. }), "{e}");
    assert!(e.to_string().contains("tiny") && e.to_string().contains("material"));
    let mut r = tiny_run();
    r.wrench.iter_mut().for_each(|w| w[2] = 0.0);
    let e = preprocess_run(&r, &cfg).unwrap_err();
    assert!(e.to_string().contains("threshold"), "{e}");
    let bad = PipelineConfig {
        ema_span: 0.5,
        ..PipelineConfig::default()
    };
    let e = preprocess_run(&tiny_run(), &bad).unwrap_err();
    assert!(e.to_string().contains("ema_span"), "{e}");
}

#[test]
fn line_filter_works_per_segment_on_an_l_shaped_path() {
    // Slide 10 samples along x, then insert 10 samples along z (at fixed x).
    let mut pose: Vec<[f64; 12]> = (0..10)
        .map(|i| yaw(0.0, 0.001 * i as f64, 0.0, 0.1))
        .chain((0..10).map(|i| yaw(0.0, 0.009, 0.0, 0.1 - 0.001 * i as f64)))
        .collect();
    let clean = pose.clone();
    // Per segment nothing is an outlier...
    assert_eq!(line_outliers_dominant(&mut pose[..10], 2.0).unwrap(), 0);
    assert_eq!(line_outliers_dominant(&mut pose[10..], 2.0).unwrap(), 0);
    assert_eq!(pose, clean);
    // ...while one fit over the whole L (x dominant) "repairs" genuine insertion samples.
    assert!(line_outliers_dominant(&mut pose, 1.0).unwrap() > 0);
    assert_ne!(pose, clean);
    // A stationary segment is left alone.
    let mut still = vec![yaw(0.0, 0.5, 0.5, 0.5); 5];
    assert_eq!(line_outliers_dominant(&mut still, 1.0).unwrap(), 0);
}

#[test]
fn pose_fill_forward_then_backward() {
    let nan = f64::NAN;
    let mut p = vec![[0.0; 12]; 4];
    p[0][3] = nan;
    p[1][3] = 1.0;
    p[2][3] = nan;
    p[3][3] = 3.0;
    assert_eq!(fill_pose(&mut p).unwrap(), 2);
    let x: Vec<f64> = p.iter().map(|f| f[3]).collect();
    assert_eq!(x, vec![1.0, 1.0, 1.0, 3.0]);
    let mut dead = vec![[nan; 12]; 2];
    assert_eq!(fill_pose(&mut dead).unwrap_err().entry, 0);
}
