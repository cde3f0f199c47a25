//! Output taps: extra consumers of the classifier's output (the Zenoh and Foxglove bridges)
//! beside the UDP publisher and the recorder.
//!
//! Each tap is its own SPSC ring, so a slow or absent consumer only ever loses its own samples:
//! a full ring drops the sample for that tap, counts it (`rings.to_<tap>_drops` in the status
//! snapshot) and flags the next sample it does get `RING_OVERFLOW`, exactly like the publisher
//! and recorder rings. After each batch the classifier wakes the consumer, but only while the
//! consumer says someone listens ([`TapReceiver::set_listening`]); otherwise the consumer's own
//! backstop tick drains the ring, so an output nobody watches costs no wake-up per cycle
//! (issue 20).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::atomic::Ordering::Relaxed;

use crate::sample::{ClassifiedSample, flags};
use crate::telemetry::Telemetry;

/// Which consumer a tap feeds: names its drop counter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TapKind {
    /// The Zenoh bridge (`src/zenoh`).
    Zenoh,
    /// The Foxglove WebSocket server.
    Foxglove,
}

impl crate::telemetry::PipelineCounters {
    /// The drop counter of one output tap (here, so telemetry need not know the taps).
    pub fn tap_drops(&self, kind: TapKind) -> &std::sync::atomic::AtomicU64 {
        match kind {
            TapKind::Zenoh => &self.zenoh_ring_drops,
            TapKind::Foxglove => &self.foxglove_ring_drops,
        }
    }
}

/// How the classifier wakes a tap's consumer (called after a batch, only while listening).
pub type Wake = Box<dyn Fn() + Send>;

/// The classifier's end of a tap.
pub struct OutputTap {
    kind: TapKind,
    tx: rtrb::Producer<ClassifiedSample>,
    overflow: bool,
    pushed: bool,
    listening: Arc<AtomicBool>,
    wake: Option<Wake>,
}

impl std::fmt::Debug for OutputTap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OutputTap")
            .field("kind", &self.kind)
            .field("overflow", &self.overflow)
            .finish_non_exhaustive()
    }
}

/// The consumer's end of a tap.
#[derive(Debug)]
pub struct TapReceiver {
    /// Samples in classifier order.
    pub rx: rtrb::Consumer<ClassifiedSample>,
    listening: Arc<AtomicBool>,
}

/// A tap with room for `capacity` samples (allocated here, never again).
pub fn tap(kind: TapKind, capacity: usize) -> (OutputTap, TapReceiver) {
    let (tx, rx) = rtrb::RingBuffer::new(capacity.max(1));
    let listening = Arc::new(AtomicBool::new(false));
    (
        OutputTap {
            kind,
            tx,
            overflow: false,
            pushed: false,
            listening: Arc::clone(&listening),
            wake: None,
        },
        TapReceiver { rx, listening },
    )
}

impl OutputTap {
    /// Sets how the classifier wakes the consumer (before the classifier thread starts).
    pub fn with_wake(mut self, wake: Wake) -> OutputTap {
        self.wake = Some(wake);
        self
    }

    /// The consumer's "someone listens" flag, for the FRI thread's wake rule
    /// ([`crate::wake::Demand`]).
    pub fn listening_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.listening)
    }

    /// Which consumer this tap feeds.
    pub fn kind(&self) -> TapKind {
        self.kind
    }

    /// Pushes one sample; never blocks. A full ring drops it and counts it.
    pub fn push(&mut self, c: &ClassifiedSample, telemetry: &Telemetry) {
        let mut c2 = *c;
        if self.overflow {
            c2.flags |= flags::RING_OVERFLOW;
        }
        self.overflow = self.tx.push(c2).is_err();
        if self.overflow {
            telemetry.pipe.tap_drops(self.kind).fetch_add(1, Relaxed);
        } else {
            self.pushed = true;
        }
    }

    /// Ends a batch: wakes the consumer if something was pushed and it has listeners.
    pub fn end_batch(&mut self) {
        if std::mem::take(&mut self.pushed)
            && self.listening.load(Relaxed)
            && let Some(w) = &self.wake
        {
            w();
        }
    }
}

impl TapReceiver {
    /// The consumer says whether anyone listens; only then does the classifier wake it.
    pub fn set_listening(&self, on: bool) {
        self.listening.store(on, Relaxed);
    }

    /// Whether the classifier side has hung up (the daemon is stopping).
    pub fn is_abandoned(&self) -> bool {
        self.rx.is_abandoned()
    }
}

#[cfg(test)]
pub(crate) mod tests_support {
    use super::*;

    /// A plain classified sample numbered `seq`.
    pub(crate) fn sample(seq: u64) -> ClassifiedSample {
        let s = crate::sample::WrenchSample {
            fri_seq: 0,
            fri_timestamp: 0.0,
            recv_realtime_ns: 0,
            recv_mono_ns: 0,
            reply_mono_ns: 0,
            wrench: [0.0; 6],
            state: contactd_fri::wire::FriState::Mon,
            quality: contactd_fri::wire::FriQuality::Perfect,
            truth_phase: 0,
            missing_before: 0,
            flags: 0,
        };
        ClassifiedSample {
            seq,
            sample: s,
            output: Default::default(),
            flags: 0,
            prior: None,
            classified_mono_ns: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;
    use tests_support::sample;

    fn telemetry() -> Telemetry {
        Telemetry::new([""; crate::telemetry::REJECT_SLOTS], false, false)
    }

    #[test]
    fn a_full_tap_drops_counts_and_flags_the_next_sample() {
        let t = telemetry();
        let (mut tx, mut rx) = tap(TapKind::Zenoh, 2);
        for s in 1..=4 {
            tx.push(&sample(s), &t);
        }
        assert_eq!(t.pipe.tap_drops(TapKind::Zenoh).load(Relaxed), 2);
        assert_eq!(t.pipe.tap_drops(TapKind::Foxglove).load(Relaxed), 0);
        assert_eq!(rx.rx.pop().unwrap().seq, 1);
        assert_eq!(rx.rx.pop().unwrap().seq, 2);
        tx.push(&sample(5), &t);
        let c = rx.rx.pop().unwrap();
        assert_eq!(c.seq, 5);
        assert!(c.flags & flags::RING_OVERFLOW != 0);
    }

    #[test]
    fn the_consumer_is_woken_only_while_listening_and_only_after_a_push() {
        let t = telemetry();
        let wakes = Arc::new(AtomicU64::new(0));
        let w = Arc::clone(&wakes);
        let (tx, rx) = tap(TapKind::Foxglove, 8);
        let mut tx = tx.with_wake(Box::new(move || {
            w.fetch_add(1, Relaxed);
        }));
        tx.push(&sample(1), &t);
        tx.end_batch();
        assert_eq!(wakes.load(Relaxed), 0, "nobody listens");
        rx.set_listening(true);
        tx.end_batch();
        assert_eq!(
            wakes.load(Relaxed),
            0,
            "nothing pushed since the last batch"
        );
        tx.push(&sample(2), &t);
        tx.end_batch();
        assert_eq!(wakes.load(Relaxed), 1);
    }
}
