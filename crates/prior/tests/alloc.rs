//! `PriorPredictor::step` does not allocate: a counting global allocator (this test binary
//! only) counts allocations made on the test's own thread while it streams samples.

mod common;

use contactd_prior::{PriorOutput, PriorPredictor, TrainConfig, train_demos};

#[global_allocator]
static GLOBAL: contactd_test_support::CountingAllocator = contactd_test_support::CountingAllocator;

#[test]
fn step_does_not_allocate() {
    let demos = vec![
        common::linear_demo("a0", "soft", 2.0, 200, 1),
        common::linear_demo("a1", "soft", 2.0, 200, 2),
        common::linear_demo("b0", "hard", 6.0, 200, 3),
    ];
    let cfg = TrainConfig {
        candidates: vec![3],
        decimate: 1,
        threads: 1,
        ..TrainConfig::default()
    };
    let model = train_demos(&demos, &cfg).unwrap().0;
    let mut p = PriorPredictor::new(&model).unwrap();
    let mut out = PriorOutput::default();
    let mut valid = 0;
    let mut onsets = 0;
    contactd_test_support::assert_installed();
    let ((), counts) = contactd_test_support::count(|| {
        for i in 0..5000 {
            let t = i as f64 * 0.002;
            // Off contact for 1 s, in contact for 6 s, then off again; a NaN now and then.
            let fz = if (1.0..7.0).contains(&t) {
                -2.0 - 3.0 * (t - 1.0)
            } else {
                0.0
            };
            let w = if i % 777 == 0 {
                [f64::NAN; 6]
            } else {
                [0.0, 0.0, fz, 0.0, 0.0, 0.0]
            };
            p.step(t, (i % 2) as u8, &w, &mut out);
            onsets += usize::from(out.onset);
            p.step_since_contact(t, 7, &w, &mut out); // unknown material: invalid, no allocation
            p.step(t, 0, &w, &mut out);
            valid += usize::from(out.valid);
        }
    });
    assert_eq!(counts.allocations, 0, "allocations in step");
    assert!(valid > 2000, "{valid} valid outputs");
    assert!(onsets >= 1);
}
