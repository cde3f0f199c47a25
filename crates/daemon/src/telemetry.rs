//! Telemetry: the daemon's counters, latency histograms, status line and status query.
//!
//! Contract:
//! - Counters are plain `AtomicU64`s in one preallocated [`Telemetry`] shared by `Arc`. Each
//!   counter has exactly one writing thread (the FRI thread writes [`FriCounters`], the
//!   classifier and recorder write [`PipelineCounters`]), so `Relaxed` increments are exact;
//!   readers may see counters from slightly different instants, never torn or lost counts.
//! - The FRI thread never touches a histogram another thread reads: it records reply latency
//!   into its own fixed-bounds `hdrhistogram` and hands full ones over through a ring
//!   ([`LatencyExchange`]), getting an emptied one back — no allocation, no lock on its side.
//! - [`Telemetry::snapshot`] (the publisher's status query) and the status line run on non-RT
//!   threads and may allocate.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering::Relaxed};

use hdrhistogram::Histogram;
use serde_json::{Value, json};

/// Lowest and highest trackable latency (ns) and significant figures: fixed bounds so
/// recording never resizes (allocates).
pub const HIST_LOW_NS: u64 = 1;
/// Upper bound: 10 s.
pub const HIST_HIGH_NS: u64 = 10_000_000_000;
/// Significant figures.
pub const HIST_SIGFIG: u8 = 3;

/// A histogram with the daemon's fixed bounds.
pub fn new_histogram() -> Histogram<u64> {
    // The bounds are constants hdrhistogram accepts (low >= 1, high >= 2 low, sigfig <= 5);
    // a unit test pins this, so the expect cannot fire.
    Histogram::new_with_bounds(HIST_LOW_NS, HIST_HIGH_NS, HIST_SIGFIG)
        .expect("constant histogram bounds are valid")
}

/// Number of rejection-reason slots (indices come from [`crate::rt::reject_index`]).
pub const REJECT_SLOTS: usize = 16;

/// Counters written by the FRI thread only.
#[derive(Debug, Default)]
pub struct FriCounters {
    /// Datagrams received (any source, any content).
    pub datagrams: AtomicU64,
    /// Measurements that parsed and were handed to the session.
    pub accepted: AtomicU64,
    /// Replies sent.
    pub replied: AtomicU64,
    /// Replies the kernel refused (send error).
    pub reply_errors: AtomicU64,
    /// Datagrams rejected by the parser, all reasons.
    pub rejected: AtomicU64,
    /// Datagrams rejected by reason (see `reject_index`).
    pub rejected_by_reason: [AtomicU64; REJECT_SLOTS],
    /// Datagrams from a source outside `fri.allow` (dropped unanswered).
    pub foreign: AtomicU64,
    /// Receive errors other than timeouts.
    pub recv_errors: AtomicU64,
    /// Measurements that continued the sequence by exactly one.
    pub seq_next: AtomicU64,
    /// Sequence gaps (events).
    pub gaps: AtomicU64,
    /// Measurements missing inside gaps (sum of gap sizes).
    pub missing: AtomicU64,
    /// Duplicate measurements (same seq again).
    pub duplicates: AtomicU64,
    /// Late (reordered) measurements.
    pub reordered: AtomicU64,
    /// New controller sessions taken up after the first one.
    pub restarts: AtomicU64,
    /// CMD → MON fallbacks.
    pub fallbacks_to_mon: AtomicU64,
    /// Watchdog expiries (controller lost).
    pub controller_lost: AtomicU64,
    /// Samples dropped because the FRI → classifier ring was full.
    pub ring_drops: AtomicU64,
    /// Last FRI state seen (wire value 0..=2; 255 = none yet).
    pub state: AtomicU8,
    /// Last FRI quality seen (wire value 0..=3; 255 = none yet).
    pub quality: AtomicU8,
    /// True while a controller is sending (between first measurement and watchdog expiry).
    pub connected: AtomicBool,
}

/// Counters written by the classifier and recorder threads.
#[derive(Debug, Default)]
pub struct PipelineCounters {
    /// Samples classified (including markers).
    pub classified: AtomicU64,
    /// Samples flagged GAP_FILLED.
    pub gap_filled: AtomicU64,
    /// Measurements whose wrench was not finite.
    pub invalid_wrench: AtomicU64,
    /// Samples dropped because the classifier → publisher ring was full.
    pub publish_ring_drops: AtomicU64,
    /// Samples dropped because the classifier → recorder ring was full.
    pub record_ring_drops: AtomicU64,
    /// Samples written to the recording.
    pub recorded: AtomicU64,
    /// Recorder write or flush errors.
    pub record_errors: AtomicU64,
    /// Classified samples whose raw decision matched the truth label (truth present, model loaded).
    pub truth_match: AtomicU64,
    /// ... and whose filtered decision matched.
    pub truth_match_filtered: AtomicU64,
    /// Samples with a truth label and a valid output.
    pub truth_scored: AtomicU64,
    /// Samples with a valid behaviour-prior output (in contact, usable wrench).
    pub prior_valid: AtomicU64,
}

/// Publisher figures the telemetry thread copies in periodically (the publisher owns them).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct PublishFigures {
    /// Current subscribers.
    pub subscribers: u64,
    /// The publisher's full stats as JSON, for the status query.
    pub stats: Value,
}

/// Latency percentiles in ns.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    /// Samples recorded.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Largest.
    pub max: u64,
}

impl Percentiles {
    /// Reads the percentiles of a histogram.
    pub fn of(h: &Histogram<u64>) -> Percentiles {
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
        }
    }
}

/// Everything the daemon counts, shared by `Arc`.
#[derive(Debug)]
pub struct Telemetry {
    /// FRI thread counters.
    pub fri: FriCounters,
    /// Classifier/recorder counters.
    pub pipe: PipelineCounters,
    reply_latency: Mutex<Histogram<u64>>,
    publish: Mutex<PublishFigures>,
    reject_names: [&'static str; REJECT_SLOTS],
    started_mono_ns: u64,
    model_loaded: bool,
    prior_loaded: AtomicBool,
    rt_applied: Mutex<crate::rtsetup::RtApplied>,
}

impl Telemetry {
    /// New, all zero. `reject_names[i]` names slot `i` in the snapshot ("" = unused).
    pub fn new(reject_names: [&'static str; REJECT_SLOTS], model_loaded: bool) -> Telemetry {
        let fri = FriCounters::default();
        fri.state.store(255, Relaxed);
        fri.quality.store(255, Relaxed);
        Telemetry {
            fri,
            pipe: PipelineCounters::default(),
            reply_latency: Mutex::new(new_histogram()),
            publish: Mutex::new(PublishFigures::default()),
            reject_names,
            started_mono_ns: crate::clock::mono_ns(),
            model_loaded,
            prior_loaded: AtomicBool::new(false),
            rt_applied: Mutex::new(Default::default()),
        }
    }

    /// Notes that a behaviour prior is loaded (shown in the status under `prior`).
    pub fn set_prior_loaded(&self, loaded: bool) {
        self.prior_loaded.store(loaded, Relaxed);
    }

    /// Adds a batch of reply latencies handed over by the FRI thread.
    pub fn merge_reply_latency(&self, h: &Histogram<u64>) {
        if let Ok(mut acc) = self.reply_latency.lock() {
            // Same bounds on both sides, so `add` cannot fail; ignore the impossible error.
            let _ = acc.add(h);
        }
    }

    /// Reply latency so far (datagram received → reply sent).
    pub fn reply_latency(&self) -> Percentiles {
        self.reply_latency
            .lock()
            .map(|h| Percentiles::of(&h))
            .unwrap_or_default()
    }

    /// A copy of the cumulative reply-latency histogram.
    pub fn reply_histogram(&self) -> Histogram<u64> {
        self.reply_latency
            .lock()
            .map(|h| h.clone())
            .unwrap_or_else(|_| new_histogram())
    }

    /// Stores the publisher's latest figures.
    pub fn set_publish(&self, figures: PublishFigures) {
        if let Ok(mut p) = self.publish.lock() {
            *p = figures;
        }
    }

    /// Stores what the RT setup achieved.
    pub fn set_rt_applied(&self, applied: crate::rtsetup::RtApplied) {
        if let Ok(mut p) = self.rt_applied.lock() {
            *p = applied;
        }
    }

    /// Rejections by reason name (only non-zero ones).
    pub fn rejected_by_reason(&self) -> Vec<(&'static str, u64)> {
        self.reject_names
            .iter()
            .zip(self.fri.rejected_by_reason.iter())
            .filter_map(|(name, c)| {
                let n = c.load(Relaxed);
                (n > 0).then_some((if name.is_empty() { "other" } else { *name }, n))
            })
            .collect()
    }

    /// The status query: every counter and latency as JSON.
    pub fn snapshot(&self) -> Value {
        let f = &self.fri;
        let p = &self.pipe;
        let g = |a: &AtomicU64| a.load(Relaxed);
        let rejected: serde_json::Map<String, Value> = self
            .rejected_by_reason()
            .into_iter()
            .map(|(k, v)| (k.to_owned(), json!(v)))
            .collect();
        let publish = self.publish.lock().map(|p| p.clone()).unwrap_or_default();
        let rt = self.rt_applied.lock().map(|r| *r).unwrap_or_default();
        let state = match f.state.load(Relaxed) {
            0 => "OFF",
            1 => "MON",
            2 => "CMD",
            _ => "none",
        };
        let quality = match f.quality.load(Relaxed) {
            0 => "UNACCEPTABLE",
            1 => "BAD",
            2 => "OK",
            3 => "PERFECT",
            _ => "none",
        };
        json!({
            "uptime_s": (crate::clock::mono_ns().saturating_sub(self.started_mono_ns)) as f64 * 1e-9,
            "fri": {
                "connected": f.connected.load(Relaxed),
                "state": state,
                "quality": quality,
                "datagrams": g(&f.datagrams),
                "accepted": g(&f.accepted),
                "replied": g(&f.replied),
                "reply_errors": g(&f.reply_errors),
                "rejected": g(&f.rejected),
                "rejected_by_reason": rejected,
                "foreign": g(&f.foreign),
                "recv_errors": g(&f.recv_errors),
                "answer_rate": self.answer_rate(),
            },
            "sequence": {
                "next": g(&f.seq_next),
                "gaps": g(&f.gaps),
                "missing": g(&f.missing),
                "duplicates": g(&f.duplicates),
                "reordered": g(&f.reordered),
                "restarts": g(&f.restarts),
            },
            "fallbacks_to_mon": g(&f.fallbacks_to_mon),
            "controller_lost": g(&f.controller_lost),
            "rings": {
                "fri_to_classifier_drops": g(&f.ring_drops),
                "to_publisher_drops": g(&p.publish_ring_drops),
                "to_recorder_drops": g(&p.record_ring_drops),
            },
            "classifier": {
                "model_loaded": self.model_loaded,
                "classified": g(&p.classified),
                "gap_filled": g(&p.gap_filled),
                "invalid_wrench": g(&p.invalid_wrench),
                "csr_raw": self.csr().0,
                "csr_filtered": self.csr().1,
            },
            "prior": {
                "loaded": self.prior_loaded.load(Relaxed),
                "valid": g(&p.prior_valid),
            },
            "recorder": { "recorded": g(&p.recorded), "errors": g(&p.record_errors) },
            "latency_ns": { "reply": self.reply_latency() },
            "publish": publish,
            "rt": rt,
        })
    }

    /// Replies per accepted measurement (1.0 when nothing arrived yet).
    pub fn answer_rate(&self) -> f64 {
        let acc = self.fri.accepted.load(Relaxed);
        if acc == 0 {
            1.0
        } else {
            self.fri.replied.load(Relaxed) as f64 / acc as f64
        }
    }

    /// Running classification success rate against the truth slot (raw, filtered); `None`
    /// without truth labels or model.
    pub fn csr(&self) -> (Option<f64>, Option<f64>) {
        let n = self.pipe.truth_scored.load(Relaxed);
        if n == 0 {
            return (None, None);
        }
        (
            Some(self.pipe.truth_match.load(Relaxed) as f64 / n as f64),
            Some(self.pipe.truth_match_filtered.load(Relaxed) as f64 / n as f64),
        )
    }

    /// Logs one status line.
    pub fn log_status(&self) {
        let f = &self.fri;
        let g = |a: &AtomicU64| a.load(Relaxed);
        let lat = self.reply_latency();
        let subs = self.publish.lock().map(|p| p.subscribers).unwrap_or(0);
        tracing::info!(
            target: "contactd::status",
            "fri: {} received, {} answered ({:.4}), {} rejected, {} foreign | seq: {} gaps ({} missing), \
             {} dup, {} reordered, {} restarts, {} lost, {} fallbacks | reply p50 {:.1} µs p99.9 {:.1} µs | \
             drops fri/pub/rec {}/{}/{} | {} subscribers | {} recorded",
            g(&f.datagrams),
            g(&f.replied),
            self.answer_rate(),
            g(&f.rejected),
            g(&f.foreign),
            g(&f.gaps),
            g(&f.missing),
            g(&f.duplicates),
            g(&f.reordered),
            g(&f.restarts),
            g(&f.controller_lost),
            g(&f.fallbacks_to_mon),
            lat.p50 as f64 / 1e3,
            lat.p999 as f64 / 1e3,
            g(&f.ring_drops),
            g(&self.pipe.publish_ring_drops),
            g(&self.pipe.record_ring_drops),
            subs,
            g(&self.pipe.recorded),
        );
    }
}

/// The FRI thread's side of the latency hand-over: it owns `current`; every `period` it swaps
/// it for an emptied histogram from `empty` and pushes the full one into `full`.
#[derive(Debug)]
pub struct LatencyExchange {
    /// Histogram being filled by the FRI thread.
    pub current: Box<Histogram<u64>>,
    /// Full histograms towards the telemetry thread.
    pub full: rtrb::Producer<Box<Histogram<u64>>>,
    /// Emptied histograms back from the telemetry thread.
    pub empty: rtrb::Consumer<Box<Histogram<u64>>>,
}

/// The telemetry thread's side of [`LatencyExchange`].
#[derive(Debug)]
pub struct LatencyDrain {
    /// Full histograms from the FRI thread.
    pub full: rtrb::Consumer<Box<Histogram<u64>>>,
    /// Emptied histograms back to it.
    pub empty: rtrb::Producer<Box<Histogram<u64>>>,
}

/// Builds both sides with `spares` preallocated spare histograms (plus the current one).
pub fn latency_exchange(spares: usize) -> (LatencyExchange, LatencyDrain) {
    // Each ring can hold every histogram in existence, so a push can never fail for capacity.
    let total = spares + 1;
    let (full_tx, full_rx) = rtrb::RingBuffer::new(total);
    let (mut empty_tx, empty_rx) = rtrb::RingBuffer::new(total);
    for _ in 0..spares {
        let _ = empty_tx.push(Box::new(new_histogram()));
    }
    (
        LatencyExchange {
            current: Box::new(new_histogram()),
            full: full_tx,
            empty: empty_rx,
        },
        LatencyDrain {
            full: full_rx,
            empty: empty_tx,
        },
    )
}

impl LatencyExchange {
    /// Records one latency (ns). No allocation: the bounds are fixed and values saturate.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.current.saturating_record(ns.max(HIST_LOW_NS));
    }

    /// Hands the current histogram over if a spare is available; returns false when none
    /// was (then it keeps filling the current one: nothing is lost).
    pub fn hand_over(&mut self) -> bool {
        if self.current.is_empty() {
            return true;
        }
        match self.empty.pop() {
            Ok(mut spare) => {
                core::mem::swap(&mut self.current, &mut spare);
                // Capacity covers every histogram, so this cannot be full; if it ever were,
                // the box would come back and be dropped here: count it.
                if self.full.push(spare).is_err() {
                    return false;
                }
                true
            }
            Err(_) => false,
        }
    }
}

impl LatencyDrain {
    /// Merges every handed-over histogram into `telemetry` and returns them, reset.
    pub fn drain_into(&mut self, telemetry: &Telemetry) {
        while let Ok(mut h) = self.full.pop() {
            telemetry.merge_reply_latency(&h);
            h.reset();
            let _ = self.empty.push(h);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exchange_moves_counts_without_losing_any() {
        let t = Telemetry::new([""; REJECT_SLOTS], false);
        let (mut ex, mut drain) = latency_exchange(2);
        for round in 0..5u64 {
            for i in 0..100 {
                ex.record(1000 + i + round);
            }
            assert!(ex.hand_over());
            drain.drain_into(&t);
        }
        let p = t.reply_latency();
        assert_eq!(p.count, 500);
        assert!(p.p50 >= 1000 && p.p50 <= 1110, "{p:?}");
    }

    #[test]
    fn snapshot_names_reasons_and_rates() {
        let mut names = [""; REJECT_SLOTS];
        names[1] = "length";
        let t = Telemetry::new(names, true);
        t.fri.rejected_by_reason[1].fetch_add(3, Relaxed);
        t.fri.accepted.fetch_add(10, Relaxed);
        t.fri.replied.fetch_add(10, Relaxed);
        let s = t.snapshot();
        assert_eq!(s["fri"]["rejected_by_reason"]["length"], 3);
        assert_eq!(s["fri"]["answer_rate"], 1.0);
        assert_eq!(s["classifier"]["model_loaded"], true);
    }
}
