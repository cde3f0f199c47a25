//! The scorer and GMR prediction never allocate: a counting global allocator around them.

use contactd_gmm::{CovarianceType, Gmm, GmmParams, Gmr, Standardization};

#[global_allocator]
static GLOBAL: contactd_test_support::CountingAllocator = contactd_test_support::CountingAllocator;

/// Allocations made on this thread while running `f`.
fn allocations(f: impl FnOnce()) -> u64 {
    contactd_test_support::count(f).1.allocations
}

static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn models() -> Vec<Gmm> {
    let mut data = Vec::new();
    for i in 0..300 {
        let t = i as f64;
        data.extend([
            (t * 0.37).sin(),
            (t * 0.11).cos() * 2.0,
            (t * 0.05).sin() + (i % 3) as f64 * 4.0,
            (t * 0.7).cos(),
            t * 0.01,
            ((t * 0.13).sin() * 3.0).floor(),
        ]);
    }
    let mut out = Vec::new();
    for t in [CovarianceType::Full, CovarianceType::Diag] {
        out.push(
            GmmParams::new(3)
                .covariance_type(t)
                .fit(&data, 6)
                .unwrap()
                .model,
        );
        out.push(
            GmmParams::new(20)
                .covariance_type(t)
                .standardize(true)
                .fit(&data, 6)
                .unwrap()
                .model,
        );
    }
    // D = 10: the general (not fixed-size) path.
    out.push(
        Gmm::new(
            CovarianceType::Diag,
            10,
            vec![1.0],
            vec![0.0; 10],
            vec![1.0; 10],
            Some(Standardization {
                mean: vec![1.0; 10],
                scale: vec![2.0; 10],
            }),
        )
        .unwrap(),
    );
    out
}

#[test]
fn scorer_does_not_allocate() {
    let _g = LOCK.lock().unwrap();
    for m in models() {
        let mut s = m.scorer();
        let d = m.dim();
        let mut resp = vec![0.0; m.n_components()];
        let xs: Vec<Vec<f64>> = vec![
            vec![0.5; d],
            vec![1e6; d],
            vec![f64::NAN; d],
            vec![0.0; d + 1],
        ];
        let mut acc = 0.0;
        let n = allocations(|| {
            for _ in 0..100 {
                for x in &xs {
                    acc += s.log_likelihood(x);
                    acc += s.responsibilities(x, &mut resp);
                }
            }
        });
        assert_eq!(
            n,
            0,
            "scorer allocated {n} times (d = {d}, k = {})",
            m.n_components()
        );
        assert!(acc.is_nan()); // NaN inputs propagate; keeps the loop from being optimised away.
    }
}

#[test]
fn gmr_predict_does_not_allocate() {
    let _g = LOCK.lock().unwrap();
    for m in models().into_iter().take(4) {
        let mut gmr = Gmr::new(&m, &[0, 1, 2]).unwrap();
        let mut mean = [0.0; 3];
        let mut cov = [0.0; 9];
        let mut ok = 0;
        let n = allocations(|| {
            for i in 0..200 {
                let x = [i as f64 * 0.01, 0.5, 3.0];
                ok += usize::from(gmr.predict(&x, &mut mean, Some(&mut cov)).is_ok());
                ok += usize::from(gmr.predict(&x, &mut mean, None).is_ok());
                // Error paths must not allocate either.
                ok += usize::from(gmr.predict(&[f64::NAN, 0.0, 0.0], &mut mean, None).is_ok());
                ok += usize::from(gmr.predict(&x[..2], &mut mean, None).is_ok());
            }
        });
        assert_eq!(n, 0, "GMR predict allocated {n} times");
        assert_eq!(ok, 400);
    }
}
