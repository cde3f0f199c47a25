//! `PriorPredictor::step` does not allocate: a counting global allocator (this test binary
//! only) counts allocations made on the test's own thread while it streams samples.
#![allow(unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use contactd_prior::{PriorOutput, PriorPredictor, TrainConfig, train_demos};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // `const` initialisation: reading it never allocates (so it is safe inside `alloc`).
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: every method forwards to the system allocator unchanged; the counter and the
// thread-local flag neither allocate nor touch the memory handed out.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ARMED.with(Cell::get) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's: `layout` is valid and non-zero-sized.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` with this `layout` (we forward all allocs).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ARMED.with(Cell::get) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded unchanged; `ptr`/`layout` come from `System` as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    ARMED.with(|a| a.set(true));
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
    ARMED.with(|a| a.set(false));
    assert_eq!(ALLOCS.load(Ordering::Relaxed), 0, "allocations in step");
    assert!(valid > 2000, "{valid} valid outputs");
    assert!(onsets >= 1);
    // The counter works: an allocation while armed is seen.
    ARMED.with(|a| a.set(true));
    let v = std::hint::black_box(vec![1u8; 16]);
    ARMED.with(|a| a.set(false));
    drop(v);
    assert!(ALLOCS.load(Ordering::Relaxed) >= 1);
}
