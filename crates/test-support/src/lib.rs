//! Test support shared by the workspace's tests: one counting global allocator, instead of a
//! copy in every "does not allocate" test.
//!
//! A test binary installs it once and counts what a closure does on the calling thread:
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: contactd_test_support::CountingAllocator = contactd_test_support::CountingAllocator;
//!
//! let (_, n) = contactd_test_support::count(|| step());
//! assert_eq!(n.allocations, 0);
//! ```
//!
//! Counts are per thread (a `const` thread-local switch), so the test harness's other threads
//! and other tests running at the same time cannot disturb them. What it never does: change
//! what the system allocator does (every call is forwarded unchanged).
// The allocator is the one place here that needs `unsafe`; each block says why it is sound.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // `const` initialisation and no destructor: reading these never allocates or registers
    // anything, so they are safe to touch inside the allocator.
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    static DEALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// What a closure did on the heap (on the calling thread).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// `alloc`, `alloc_zeroed` and `realloc` calls.
    pub allocations: u64,
    /// `dealloc` calls.
    pub deallocations: u64,
}

impl Counts {
    /// Every heap operation (a free on a real-time thread is as bad as an allocation).
    pub fn total(self) -> u64 {
        self.allocations + self.deallocations
    }
}

/// The counting allocator: forwards to [`System`], counting calls made while [`count`] runs.
#[derive(Debug)]
pub struct CountingAllocator;

fn note(counter: &'static std::thread::LocalKey<Cell<u64>>) {
    // `try_with`: the allocator can run during thread teardown, after thread-locals are gone.
    if ARMED.try_with(Cell::get).unwrap_or(false) {
        let _ = counter.try_with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every method forwards to `System` with the caller's arguments unchanged, so the
// `GlobalAlloc` contract holds exactly as it does for `System`; the bookkeeping touches only
// const-initialised thread-local `Cell`s, which neither allocate nor re-enter the allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(&ALLOCATIONS);
        // SAFETY: forwarded unchanged (see the impl comment).
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(&ALLOCATIONS);
        // SAFETY: forwarded unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(&ALLOCATIONS);
        // SAFETY: `ptr` was allocated by `System` through this allocator with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(&DEALLOCATIONS);
        // SAFETY: `ptr` was allocated by `System` through this allocator with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Runs `f` with counting on for this thread and returns its result and what it did on the
/// heap. Meaningful only in a binary that installed [`CountingAllocator`] as its global
/// allocator ([`assert_installed`] checks).
pub fn count<R>(f: impl FnOnce() -> R) -> (R, Counts) {
    ALLOCATIONS.with(|n| n.set(0));
    DEALLOCATIONS.with(|n| n.set(0));
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    let counts = Counts {
        allocations: ALLOCATIONS.with(Cell::get),
        deallocations: DEALLOCATIONS.with(Cell::get),
    };
    (r, counts)
}

/// Panics unless the counting allocator is installed and sees an allocation (so a "does not
/// allocate" test cannot pass because nothing was counted).
pub fn assert_installed() {
    let (v, n) = count(|| std::hint::black_box(vec![1u8; 16]));
    drop(v);
    assert!(
        n.allocations >= 1,
        "the counting allocator is not this binary's global allocator"
    );
}
