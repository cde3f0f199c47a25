//! `OnlineClassifier::step` and `skip` never allocate: counted with a wrapping global allocator.
#![allow(unsafe_code)]

mod common;

use contactd_classifier::train::train;
use contactd_classifier::{OnlineClassifier, Output};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counter is a
// thread-local `Cell` with a const initialiser, so touching it never allocates or recurses.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

#[test]
fn step_and_skip_do_not_allocate() {
    let runs: Vec<_> = common::bundled("shore30")
        .iter()
        .take(2)
        .map(|r| common::thin(r, 5))
        .collect();
    let mut cfg = common::fixed(3);
    cfg.tare_grid = vec![0.5];
    // The causal context features carry state through the step too.
    if let Some(f) = cfg.fixed.as_mut() {
        f.features = contactd_classifier::FeatureSet::Context;
    }
    let (trained, _) = train(&cfg, &runs, None).unwrap();
    // The bundled model: duration chains of hundreds of stages.
    let bundled = contactd_classifier::Model::load(
        &std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/models/shore30.json"),
    )
    .unwrap();
    assert!(bundled.filter().total_stages() > 100);
    for model in [trained, bundled] {
        no_alloc_per_sample(&model, &runs[1]);
    }
}

fn no_alloc_per_sample(model: &contactd_classifier::Model, test: &contactd_recording::Run) {
    let mut clf = OnlineClassifier::new(model);
    let mut out = Output::default();
    let before = allocs();
    for (i, w) in test.wrench.iter().enumerate() {
        clf.step(w, &mut out);
        if i % 100 == 0 {
            clf.skip(3);
            clf.step(&[f64::NAN; 6], &mut out);
        }
    }
    clf.reset();
    clf.step(&test.wrench[0], &mut out);
    let after = allocs();
    assert!(out.valid);
    assert_eq!(
        after - before,
        0,
        "{} allocations in the per-sample path",
        after - before
    );
}
