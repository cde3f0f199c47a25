//! When the FRI thread wakes the classifier thread.
//!
//! Waking a parked thread is a futex syscall and, when it sleeps on the other core, an
//! inter-processor interrupt; on this project's VM the wake-up plus the woken thread's own
//! switch cost about as much CPU as the whole floor responder's cycle (`scripts/bench_floor.sh`,
//! issue 20). So the classifier is woken per sample only while somebody waits for samples as
//! they happen ([`Demand::live`]): a confirmed UDP subscriber or a static destination, or a Zenoh
//! or Foxglove consumer that says it listens. Otherwise nothing downstream needs the sample
//! before the classifier's backstop ([`crate::classify::PARK`]) comes round: the recorder and
//! the flight recorder take batches anyway, and the status figures may lag by one backstop.
//! Two cases still wake at once: the ring is half full (a small `rt.ring_capacity` at a high
//! rate must not overflow while the classifier sleeps), and a lost-controller marker (rare, and
//! the moment a user wants to see).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};

use crate::publish::PublishNotifier;

/// Who is waiting for samples as they happen; each check is a few relaxed atomic loads.
#[derive(Clone, Debug, Default)]
pub struct Demand {
    publisher: Option<PublishNotifier>,
    taps: Vec<Arc<AtomicBool>>,
}

impl Demand {
    /// Demand from the UDP publisher (confirmed subscribers or static destinations).
    pub fn with_publisher(mut self, p: PublishNotifier) -> Demand {
        self.publisher = Some(p);
        self
    }

    /// Demand from an output tap's consumer (its `set_listening` flag).
    pub fn with_tap(mut self, listening: Arc<AtomicBool>) -> Demand {
        self.taps.push(listening);
        self
    }

    /// True while any consumer waits for samples as they happen.
    pub fn live(&self) -> bool {
        self.publisher
            .as_ref()
            .is_some_and(PublishNotifier::has_listeners)
            || self.taps.iter().any(|t| t.load(Relaxed))
    }
}

/// The FRI thread's way to wake the classifier.
#[derive(Debug)]
pub struct ClassifierWake {
    thread: std::thread::Thread,
    demand: Demand,
    /// Wake regardless of demand once fewer slots than this are free.
    wake_below_free: usize,
}

impl ClassifierWake {
    /// Wakes `thread` per sample while `demand` is live, and whenever fewer than half of the
    /// ring's `capacity` slots are free.
    pub fn new(thread: std::thread::Thread, demand: Demand, capacity: usize) -> ClassifierWake {
        ClassifierWake {
            thread,
            demand,
            wake_below_free: capacity / 2,
        }
    }

    /// Called after a sample was pushed, with the ring's free slots now.
    pub fn after_push(&self, free_slots: usize) {
        if self.wants_wake(free_slots) {
            self.thread.unpark();
        }
    }

    /// Whether a push that left `free_slots` free must wake the classifier.
    pub fn wants_wake(&self, free_slots: usize) -> bool {
        free_slots < self.wake_below_free || self.demand.live()
    }

    /// Wakes the classifier unconditionally (a lost-controller marker, the hang-up).
    pub fn now(&self) {
        self.thread.unpark();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wakes_only_for_live_demand_or_a_half_full_ring() {
        let flag = Arc::new(AtomicBool::new(false));
        let w = ClassifierWake::new(
            std::thread::current(),
            Demand::default().with_tap(Arc::clone(&flag)),
            100,
        );
        assert!(!w.wants_wake(80), "no demand, ring mostly free");
        assert!(!w.wants_wake(50), "exactly half free is not yet past half");
        assert!(w.wants_wake(49), "ring past half");
        flag.store(true, Relaxed);
        assert!(w.wants_wake(100), "a consumer listens");
        assert!(!Demand::default().live(), "nobody registered: no demand");
    }
}
