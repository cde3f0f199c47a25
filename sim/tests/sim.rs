//! Behaviour of the simulator: determinism, labels, rates and durations, physical sanity,
//! invalid configuration, and the proof that the phases are learnable.

use contactd_recording::{Run, load_run, save_run};
use contactd_sim::{Material, SimConfig, SimError, simulate};
use nalgebra::{DMatrix, DVector};

fn cfg(material: Material, seed: u64) -> SimConfig {
    SimConfig::new(material, seed)
}

fn phase_samples(run: &Run, label: u8) -> Vec<[f64; 6]> {
    let ph = run.phase.as_ref().expect("labelled");
    run.wrench
        .iter()
        .zip(ph)
        .filter(|(_, p)| **p == label)
        .map(|(w, _)| *w)
        .collect()
}

fn extra_f64(run: &Run, key: &str) -> f64 {
    run.meta
        .extra
        .get(key)
        .unwrap_or_else(|| panic!("extra {key} missing"))
        .parse()
        .expect("number")
}

#[test]
fn same_seed_same_run_different_seed_different_run() {
    let a = simulate(&cfg(Material::Shore30, 7)).unwrap();
    let b = simulate(&cfg(Material::Shore30, 7)).unwrap();
    assert_eq!(a, b);
    let c = simulate(&cfg(Material::Shore30, 8)).unwrap();
    assert_ne!(a.wrench, c.wrench);
    let d = simulate(&cfg(Material::Shore6, 7)).unwrap();
    assert_ne!(a.wrench, d.wrench);
    assert_eq!(
        a.meta.source,
        format!("contactd-sim v{} (seed 7)", contactd_sim::VERSION)
    );
    assert_eq!(a.meta.material.as_deref(), Some("shore30"));
    assert_eq!(d.meta.material.as_deref(), Some("shore6"));
}

#[test]
fn every_phase_present_in_order_with_natural_length() {
    for (m, seed) in [
        (Material::Shore30, 1),
        (Material::Shore30, 2),
        (Material::Shore6, 3),
        (Material::Shore6, 4),
    ] {
        let run = simulate(&cfg(m, seed)).unwrap();
        run.validate().unwrap();
        let ph = run.phase.as_ref().unwrap();
        assert_eq!(ph[0], 1);
        assert!(
            ph.windows(2).all(|w| w[1] == w[0] || w[1] == w[0] + 1),
            "labels must step 1→5 by one"
        );
        assert_eq!(*ph.last().unwrap(), 5);
        for l in 1..=5u8 {
            let n = ph.iter().filter(|&&p| p == l).count();
            // At least 3 s of every phase at 100 Hz.
            assert!(n >= 300, "{m} seed {seed}: phase {l} has {n} samples");
        }
        let dur = run.t.last().unwrap();
        assert!(
            (50.0..=80.0).contains(dur),
            "{m} seed {seed}: natural length {dur}"
        );
        assert_eq!(
            run.meta.phase_names,
            contactd_recording::DEFAULT_PHASE_NAMES
                .map(String::from)
                .to_vec()
        );
        assert_eq!(run.pose.as_ref().unwrap().len(), run.len());
        assert_eq!(run.joints.as_ref().unwrap().len(), run.len());
    }
}

#[test]
fn rate_and_duration_are_honoured() {
    let c = SimConfig {
        material: Material::Shore6,
        seed: 5,
        rate_hz: 250.0,
        duration_s: Some(30.0),
    };
    let run = simulate(&c).unwrap();
    assert_eq!(run.len(), 7500);
    assert!((run.t[1] - run.t[0] - 0.004).abs() < 1e-12);
    assert!((run.t[7499] - 29.996).abs() < 1e-9);
    assert_eq!(run.meta.rate_hz, Some(250.0));
    let ph = run.phase.as_ref().unwrap();
    for l in 1..=5u8 {
        assert!(ph.contains(&l), "phase {l} missing in a 30 s run");
    }
    // Stretched: a 150 s run at 1 kHz.
    let c = SimConfig {
        material: Material::Shore30,
        seed: 5,
        rate_hz: 1000.0,
        duration_s: Some(150.0),
    };
    let run = simulate(&c).unwrap();
    assert_eq!(run.len(), 150_000);
    let ph = run.phase.as_ref().unwrap();
    assert!((1..=5u8).all(|l| ph.contains(&l)));
    assert!(run.wrench.iter().flatten().all(|x| x.is_finite()));
}

#[test]
fn forces_are_physically_sane() {
    for (m, seed) in [(Material::Shore30, 11), (Material::Shore6, 12)] {
        let run = simulate(&cfg(m, seed)).unwrap();
        assert!(run.wrench.iter().flatten().all(|x| x.is_finite()));
        let press = extra_f64(&run, "press_n");
        // Approach: only gravity changes from tilting (< 1 N) and noise.
        let p1 = phase_samples(&run, 1);
        let fz1 = p1.iter().map(|w| w[2]).sum::<f64>() / p1.len() as f64;
        assert!(fz1.abs() < 0.3, "{m}: approach fz {fz1}");
        let fmax1 = p1
            .iter()
            .map(|w| w[0].hypot(w[1]).hypot(w[2]))
            .fold(0.0, f64::max);
        assert!(fmax1 < 1.5, "{m}: approach |f| up to {fmax1}");
        // Press hold: the last 3 s of phase 2 sit at the press force.
        let p2 = phase_samples(&run, 2);
        let hold = &p2[p2.len() - 300..];
        let fz2 = hold.iter().map(|w| w[2]).sum::<f64>() / hold.len() as f64;
        assert!(
            (fz2 - press).abs() < 0.12 * press,
            "{m}: press hold fz {fz2} vs {press}"
        );
        // Sliding: friction pulls fx negative (slide is +x), fz stays regulated.
        let p3 = phase_samples(&run, 3);
        let tail = &p3[p3.len() / 2..];
        let fx3 = tail.iter().map(|w| w[0]).sum::<f64>() / tail.len() as f64;
        let fz3 = tail.iter().map(|w| w[2]).sum::<f64>() / tail.len() as f64;
        assert!(
            fx3 < -0.3 * press && fx3 > -1.2 * press,
            "{m}: sliding fx {fx3}"
        );
        assert!((fz3 - press).abs() < 0.15 * press, "{m}: sliding fz {fz3}");
        // Torque about y follows the friction lever arm (~0.1 m from the sensor).
        let ty3 = tail.iter().map(|w| w[4]).sum::<f64>() / tail.len() as f64;
        assert!((ty3 / -fx3 - 0.1).abs() < 0.03, "{m}: lever {}", ty3 / -fx3);
        // Insertion ends pressed against the bottom, harder than the press.
        let p5 = phase_samples(&run, 5);
        let fz5_max = p5.iter().map(|w| w[2]).fold(f64::MIN, f64::max);
        assert!(fz5_max > press, "{m}: insertion peak {fz5_max}");
        // Quantised like the sensor.
        assert!(
            run.wrench
                .iter()
                .all(|w| ((w[2] * 160.0) - (w[2] * 160.0).round()).abs() < 1e-6)
        );
        // Pose: orthonormal rotation, flange near the plate above the hole.
        for p in run.pose.as_ref().unwrap().iter().step_by(500) {
            let r = nalgebra::Matrix3::new(p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]);
            assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-9);
            assert!(p[11] > 0.05 && p[11] < 0.5);
        }
        for q in run.joints.as_ref().unwrap() {
            assert!(q.iter().all(|a| a.is_finite() && a.abs() < 3.0));
        }
    }
}

#[test]
fn invalid_configs_are_rejected_with_the_key() {
    let bad = [
        SimConfig {
            rate_hz: 50.0,
            ..cfg(Material::Shore30, 1)
        },
        SimConfig {
            rate_hz: 2000.0,
            ..cfg(Material::Shore30, 1)
        },
        SimConfig {
            rate_hz: f64::NAN,
            ..cfg(Material::Shore30, 1)
        },
        SimConfig {
            duration_s: Some(5.0),
            ..cfg(Material::Shore30, 1)
        },
        SimConfig {
            duration_s: Some(f64::INFINITY),
            ..cfg(Material::Shore30, 1)
        },
        SimConfig {
            duration_s: Some(-1.0),
            ..cfg(Material::Shore30, 1)
        },
    ];
    for c in bad {
        let e = simulate(&c).unwrap_err();
        assert!(matches!(e, SimError::InvalidConfig { .. }), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains("rate_hz") || msg.contains("duration_s"),
            "{msg}"
        );
    }
    assert!(matches!(
        "rubber".parse::<Material>(),
        Err(SimError::UnknownMaterial(_))
    ));
    assert_eq!("Shore6".parse::<Material>().unwrap(), Material::Shore6);
    assert_eq!("shore30".parse::<Material>().unwrap(), Material::Shore30);
}

#[test]
fn csv_export_round_trips_labels() {
    let c = SimConfig {
        material: Material::Shore6,
        seed: 2,
        rate_hz: 100.0,
        duration_s: Some(25.0),
    };
    let run = simulate(&c).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sim.csv");
    save_run(&run, &path).unwrap();
    let back = load_run(&path).unwrap();
    assert_eq!(back.len(), run.len());
    assert_eq!(back.phase, run.phase);
}

/// Per-phase full-covariance Gaussian with a regularised Cholesky.
struct Gaussian {
    mean: DVector<f64>,
    l_inv: DMatrix<f64>,
    log_norm: f64,
}

impl Gaussian {
    fn fit(rows: &[[f64; 6]]) -> Gaussian {
        let n = rows.len() as f64;
        let mut mean = DVector::zeros(6);
        for r in rows {
            mean += DVector::from_row_slice(r);
        }
        mean /= n;
        let mut cov = DMatrix::zeros(6, 6);
        for r in rows {
            let d = DVector::from_row_slice(r) - &mean;
            cov += &d * d.transpose();
        }
        cov /= n;
        for i in 0..6 {
            cov[(i, i)] += 1e-6;
        }
        let chol = cov.cholesky().expect("SPD after regularisation");
        let l = chol.l();
        let log_det: f64 = 2.0 * (0..6).map(|i| l[(i, i)].ln()).sum::<f64>();
        let l_inv = l.try_inverse().expect("triangular inverse");
        let log_norm = -0.5 * (6.0 * (2.0 * std::f64::consts::PI).ln() + log_det);
        Gaussian {
            mean,
            l_inv,
            log_norm,
        }
    }

    fn log_density(&self, x: &[f64; 6]) -> f64 {
        let z = &self.l_inv * (DVector::from_row_slice(x) - &self.mean);
        self.log_norm - 0.5 * z.norm_squared()
    }
}

#[test]
fn per_phase_gaussians_classify_unseen_runs_well_above_chance() {
    for m in [Material::Shore30, Material::Shore6] {
        let train: Vec<Run> = (100..103).map(|s| simulate(&cfg(m, s)).unwrap()).collect();
        let test: Vec<Run> = (200..202).map(|s| simulate(&cfg(m, s)).unwrap()).collect();
        let models: Vec<Gaussian> = (1..=5u8)
            .map(|l| {
                let rows: Vec<[f64; 6]> = train.iter().flat_map(|r| phase_samples(r, l)).collect();
                Gaussian::fit(&rows)
            })
            .collect();
        let (mut hit, mut total) = (0usize, 0usize);
        for run in &test {
            for (w, &label) in run.wrench.iter().zip(run.phase.as_ref().unwrap()) {
                let best = (0..5)
                    .max_by(|&a, &b| {
                        models[a]
                            .log_density(w)
                            .total_cmp(&models[b].log_density(w))
                    })
                    .unwrap();
                hit += usize::from(best + 1 == usize::from(label));
                total += 1;
            }
        }
        let csr = hit as f64 / total as f64;
        eprintln!("{m}: per-phase Gaussian CSR on unseen runs = {csr:.3}");
        assert!(csr > 0.6, "{m}: CSR {csr:.3} (chance 0.2)");
    }
}
