//! Telemetry: the daemon's counters, latency histograms, status line and status query.
//!
//! Contract:
//! - Counters are plain atomics. Each has exactly one writing thread: the FRI thread writes
//!   [`FriCounters`] (its own `Arc`, all atomics: no lock is reachable from the FRI loop), the
//!   classifier and recorder write [`PipelineCounters`]; so `Relaxed` updates are exact and
//!   readers may see counters from slightly different instants, never torn or lost counts. The
//!   sequence counters are the FRI session's own (`Session::counters()`), copied after each
//!   step, not counted a second time.
//! - [`Telemetry::snapshot`] is the one typed view of every counter ([`Snapshot`]): the status
//!   query serialises it, the demo, the summary and the tests read its fields.
//! - The FRI thread never touches a histogram another thread reads: it records reply latency
//!   into its own fixed-bounds `hdrhistogram` and hands full ones over through a ring
//!   ([`LatencyExchange`]), getting an emptied one back — no allocation, no lock on its side.
//! - [`Telemetry::snapshot`] (the publisher's status query) and the status line run on non-RT
//!   threads and may allocate.

use std::collections::BTreeMap;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex, OnceLock};

use contactd_fri::session::SessionCounters;
use contactd_fri::wire::{FriQuality, FriState, MsrRepr};
use contactd_subscriber::health::{ControllerStat, HealthRepr};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::rtsetup::RtApplied;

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

/// Number of rejection-reason slots (indices come from `rt::reject_index`).
pub const REJECT_SLOTS: usize = 16;

/// Counters written by the FRI thread only (atomics only: the FRI loop holds an `Arc` of this
/// and nothing else of the telemetry).
#[derive(Debug, Default)]
pub struct FriCounters {
    /// Datagrams received (any source, any content).
    pub datagrams: AtomicU64,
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
    /// Datagrams from an allowed source that is not the session's controller (dropped
    /// unparsed and unanswered; the session's own `other_source` count, copied).
    pub other_source: AtomicU64,
    /// The controller's source, once taken up.
    pub peer: SourceCell,
    /// The source of the last datagram refused as `other_source`.
    pub last_other_source: SourceCell,
    /// Receive errors other than timeouts.
    pub recv_errors: AtomicU64,
    /// Samples dropped because the FRI → classifier ring was full.
    pub ring_drops: AtomicU64,
    /// Last FRI state seen (wire value 0..=2; 255 = none yet).
    pub state: AtomicU8,
    /// Last FRI quality seen (wire value 0..=3; 255 = none yet).
    pub quality: AtomicU8,
    /// True while a controller is sending (between first measurement and watchdog expiry).
    pub connected: AtomicBool,
    /// The session's own counters, copied after every step ([`FriCounters::copy_session`]).
    pub session: SessionCopy,
    /// The newest measurement's `intf.stat`, period and timestamp ([`FriCounters::store_stat`]).
    pub stat: StatCopy,
    /// What the RT setup asked for and got: set once by the FRI thread before its loop.
    rt: OnceLock<RtApplied>,
}

/// A socket address in atomics, written by the FRI thread only when it changes (no lock, no
/// allocation). A reader racing a change may see a mix of old and new for one read; it is
/// shown to people and never decides anything.
#[derive(Debug, Default)]
pub struct SourceCell {
    ip_hi: AtomicU64,
    ip_lo: AtomicU64,
    /// Port in the low 16 bits, bit 16 set for IPv6, bit 17 set once written.
    meta: AtomicU64,
}

impl SourceCell {
    /// Stores `a` (IPv4-mapped IPv6 folded to IPv4).
    #[inline]
    pub fn store(&self, a: SocketAddr) {
        let (bits, v6) = match a.ip().to_canonical() {
            IpAddr::V4(v4) => (u128::from(u32::from(v4)), 0),
            IpAddr::V6(v6) => (u128::from(v6), 1u64 << 16),
        };
        self.ip_hi.store((bits >> 64) as u64, Relaxed);
        self.ip_lo.store(bits as u64, Relaxed);
        self.meta
            .store(u64::from(a.port()) | v6 | (1 << 17), Relaxed);
    }

    /// The address stored, if any.
    pub fn load(&self) -> Option<SocketAddr> {
        let meta = self.meta.load(Relaxed);
        if meta & (1 << 17) == 0 {
            return None;
        }
        let bits =
            (u128::from(self.ip_hi.load(Relaxed)) << 64) | u128::from(self.ip_lo.load(Relaxed));
        let ip = if meta & (1 << 16) != 0 {
            IpAddr::V6(Ipv6Addr::from(bits))
        } else {
            IpAddr::V4(Ipv4Addr::from(bits as u32))
        };
        Some(SocketAddr::new(ip, meta as u16))
    }
}

/// The controller's own link figures from the newest fresh measurement, as `f32` bits in
/// atomics (the FRI thread stores them with a few relaxed stores; a reader may see fields of
/// two neighbouring measurements, which is harmless for figures averaged over 100 packets).
#[derive(Debug, Default)]
pub struct StatCopy {
    answer_rate: AtomicU32,
    latency: AtomicU32,
    jitter: AtomicU32,
    miss_rate: AtomicU32,
    miss_counter: AtomicU32,
    period: AtomicU32,
    timestamp: AtomicU32,
}

impl StatCopy {
    /// The controller's `intf.stat`.
    pub fn controller(&self) -> ControllerStat {
        let f = |a: &AtomicU32| f32::from_bits(a.load(Relaxed));
        ControllerStat {
            answer_rate: f(&self.answer_rate),
            latency_s: f(&self.latency),
            jitter_s: f(&self.jitter),
            miss_rate: f(&self.miss_rate),
            miss_counter: self.miss_counter.load(Relaxed),
        }
    }
    /// `desiredMsrSampleTime`, s (0 before the first measurement).
    pub fn period_s(&self) -> f32 {
        f32::from_bits(self.period.load(Relaxed))
    }
    /// The controller's timestamp, s.
    pub fn timestamp(&self) -> f32 {
        f32::from_bits(self.timestamp.load(Relaxed))
    }
}

/// An atomic copy of `contactd_fri::session::SessionCounters`.
#[derive(Debug, Default)]
pub struct SessionCopy {
    /// Fresh measurements (first / next / gap / restart).
    pub accepted: AtomicU64,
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
    pub fallbacks: AtomicU64,
    /// Watchdog expiries (controller lost).
    pub lost: AtomicU64,
}

impl FriCounters {
    /// New, all zero, state and quality "none yet".
    pub fn new() -> FriCounters {
        let c = FriCounters::default();
        c.state.store(255, Relaxed);
        c.quality.store(255, Relaxed);
        c
    }

    /// Copies the session's counters (FRI thread; a handful of relaxed stores).
    #[inline]
    pub fn copy_session(&self, s: &SessionCounters) {
        let c = &self.session;
        c.accepted.store(s.accepted, Relaxed);
        c.gaps.store(s.gaps, Relaxed);
        c.missing.store(s.missing, Relaxed);
        c.duplicates.store(s.duplicates, Relaxed);
        c.reordered.store(s.reordered, Relaxed);
        c.restarts.store(s.restarts, Relaxed);
        c.fallbacks.store(s.fallbacks, Relaxed);
        c.lost.store(s.lost, Relaxed);
    }

    /// Stores the measurement's `intf.stat`, period and timestamp (FRI thread; seven relaxed
    /// stores, no allocation, no lock).
    #[inline]
    pub fn store_stat(&self, msr: &MsrRepr) {
        let s = &self.stat;
        let st = &msr.stat;
        s.answer_rate.store(st.answer_rate.to_bits(), Relaxed);
        s.latency.store(st.latency.to_bits(), Relaxed);
        s.jitter.store(st.jitter.to_bits(), Relaxed);
        s.miss_rate.store(st.miss_rate.to_bits(), Relaxed);
        s.miss_counter.store(st.miss_counter, Relaxed);
        s.period
            .store(msr.desired_msr_sample_time.to_bits(), Relaxed);
        s.timestamp.store(msr.timestamp.to_bits(), Relaxed);
    }

    /// Stores what the RT setup achieved (FRI thread, once, before its loop).
    pub fn set_rt_applied(&self, a: RtApplied) {
        let _ = self.rt.set(a);
    }

    /// What the RT setup achieved; `None` until the FRI thread has applied it.
    pub fn rt_applied(&self) -> Option<RtApplied> {
        self.rt.get().copied()
    }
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
    /// Valid outputs flagged UNKNOWN_CONTACT (novelty below the model's threshold).
    pub unknown_contact: AtomicU64,
    /// Samples dropped because the classifier → publisher ring was full.
    pub publish_ring_drops: AtomicU64,
    /// Samples dropped because the classifier → recorder ring was full.
    pub record_ring_drops: AtomicU64,
    /// Samples dropped because the classifier → Zenoh bridge tap was full.
    pub zenoh_ring_drops: AtomicU64,
    /// Samples dropped because the classifier → Foxglove server tap was full.
    pub foxglove_ring_drops: AtomicU64,
    /// Samples written to the recording.
    pub recorded: AtomicU64,
    /// Recorder write or flush errors.
    pub record_errors: AtomicU64,
    /// Recording files finished by a split (the last file of the session is not counted here).
    pub record_files_split: AtomicU64,
    /// Recording files removed by `record.max_total_bytes`.
    pub record_files_removed: AtomicU64,
    /// Classified samples whose raw decision matched the truth label (truth present, model loaded).
    pub truth_match: AtomicU64,
    /// ... and whose filtered decision matched.
    pub truth_match_filtered: AtomicU64,
    /// Samples with a truth label and a valid output.
    pub truth_scored: AtomicU64,
    /// Samples with a valid behaviour-prior output (in contact, usable wrench).
    pub prior_valid: AtomicU64,
    /// Daemon threads that ended before shutdown (written by whoever watches them).
    pub threads_failed: AtomicU64,
}

/// The Zenoh bridge's counters (`crate::fleet`, written by its thread and Zenoh's callbacks;
/// `zenoh` in the status snapshot).
#[derive(Debug, Default)]
pub struct FleetCounters {
    /// Samples popped from the tap.
    pub samples: AtomicU64,
    /// Puts on `state` (after decimation).
    pub state_puts: AtomicU64,
    /// Puts on `wrench`.
    pub wrench_puts: AtomicU64,
    /// Puts on `health`.
    pub health_puts: AtomicU64,
    /// ROS 2 messages put (both topics).
    pub ros2_puts: AtomicU64,
    /// Puts Zenoh refused (each logged at most once a second).
    pub put_errors: AtomicU64,
    /// Queries answered.
    pub queries: AtomicU64,
}

/// `zenoh` in the status snapshot.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetSnapshot {
    /// The robot chunk of the fleet keys.
    pub robot: String,
    /// This session's Zenoh id (hex).
    pub zid: String,
    /// [`FleetCounters`], as numbers.
    pub samples: u64,
    /// Puts on `state`.
    pub state_puts: u64,
    /// Puts on `wrench`.
    pub wrench_puts: u64,
    /// Puts on `health`.
    pub health_puts: u64,
    /// ROS 2 messages put.
    pub ros2_puts: u64,
    /// Puts refused.
    pub put_errors: u64,
    /// Queries answered.
    pub queries: u64,
}

/// Counters of the flight recorder (`crate::blackbox`), written by its thread only.
#[derive(Debug, Default)]
pub struct BlackboxCounters {
    /// Trigger events seen (every enabled kind, merged ones and rate-limited ones included).
    pub triggers: AtomicU64,
    /// Dump files written (finished and renamed).
    pub dumps_written: AtomicU64,
    /// Bytes of the dump files written.
    pub bytes_written: AtomicU64,
    /// Triggers that would have started a dump within `blackbox.min_interval_s` of the previous one.
    pub rate_limited: AtomicU64,
    /// Dumps not written because the directory held `blackbox.max_dumps` / `max_bytes` already.
    pub disk_cap: AtomicU64,
    /// Dumps lost to a write error (unwritable directory, full disk).
    pub write_errors: AtomicU64,
    /// Per-cycle records lost because the FRI → flight recorder ring was full.
    pub ring_drops: AtomicU64,
    /// Classifier decisions lost because the classifier → flight recorder ring was full.
    pub decision_ring_drops: AtomicU64,
}

/// `blackbox` in [`Snapshot`]: the flight recorder's counters.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BlackboxSnapshot {
    /// `blackbox.enabled` in effect.
    pub enabled: bool,
    /// Trigger events seen.
    pub triggers: u64,
    /// Dump files written.
    pub dumps_written: u64,
    /// Bytes of the dump files written.
    pub bytes_written: u64,
    /// Triggers refused by the rate limit (`blackbox.min_interval_s`).
    pub rate_limited: u64,
    /// Dumps refused by the cap (`blackbox.max_dumps`, `blackbox.max_bytes`).
    pub disk_cap: u64,
    /// Dumps lost to a write error.
    pub write_errors: u64,
    /// Per-cycle records lost (FRI → flight recorder ring full).
    pub ring_drops: u64,
    /// Decisions lost (classifier → flight recorder ring full).
    pub decision_ring_drops: u64,
}

/// Latency percentiles in ns (every latency the daemon reports uses this one type).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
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

/// A snapshot of the publisher's figures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PublishStats {
    /// Confirmed leases (receiving samples).
    pub subscribers: u64,
    /// Leases held but not yet confirmed.
    pub pending: u64,
    /// `publish.max_subscribers`.
    pub max_subscribers: u64,
    /// Static destinations configured.
    pub static_destinations: u64,
    /// Samples taken from the ring.
    pub samples: u64,
    /// Data datagrams sent (subscribers + static destinations).
    pub sent_datagrams: u64,
    /// Bytes of those datagrams.
    pub sent_bytes: u64,
    /// Sends that failed (counted, fan-out continues).
    pub send_errors: u64,
    /// Receive errors on the control socket (mostly ICMP port unreachable from gone clients).
    pub recv_errors: u64,
    /// Control datagrams received.
    pub control_datagrams: u64,
    /// Well-formed control requests by kind.
    pub control: BTreeMap<String, u64>,
    /// ACKs, NAKs and status replies sent.
    pub replies: BTreeMap<String, u64>,
    /// Refused requests by NAK reason (whether or not the NAK was sent).
    pub rejected: BTreeMap<String, u64>,
    /// Malformed datagrams by reason (ignored).
    pub malformed: BTreeMap<String, u64>,
    /// Replies suppressed because they would have been larger than the request.
    pub amplification_guard: u64,
    /// NAKs suppressed by the NAK rate limit.
    pub nak_rate_limited: u64,
    /// Leases confirmed / expired so far.
    pub leases_confirmed: u64,
    /// Leases that ended by expiry.
    pub leases_expired: u64,
    /// "wrench received → datagram sent" latency (ns).
    pub latency_ns: Percentiles,
    /// Link-health datagrams sent to leases that asked for them.
    #[serde(default)]
    pub health_sent: u64,
    /// Link-health records dropped because the publisher was behind (never blocks telemetry).
    #[serde(default)]
    pub health_dropped: u64,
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

/// Everything the daemon counts, shared by `Arc` (the FRI thread gets only [`Telemetry::fri`]).
#[derive(Debug)]
pub struct Telemetry {
    /// FRI thread counters.
    pub fri: Arc<FriCounters>,
    /// Classifier/recorder counters.
    pub pipe: PipelineCounters,
    /// The flight recorder's counters (written by its thread only).
    pub blackbox: BlackboxCounters,
    reply_latency: Mutex<Histogram<u64>>,
    reply_latency_dropped: AtomicU64,
    publish: Mutex<Option<PublishStats>>,
    health: Mutex<Option<HealthRepr>>,
    reject_names: [&'static str; REJECT_SLOTS],
    started_mono_ns: u64,
    /// Set when the flight recorder thread runs.
    pub blackbox_enabled: AtomicBool,
    /// The Zenoh bridge's identity and counters, set once when it runs.
    pub fleet: std::sync::OnceLock<(String, String, Arc<FleetCounters>)>,
    model_loaded: bool,
    prior_loaded: bool,
}

/// The status query's view of every counter: what `STATUS` answers (as JSON, plus the
/// publisher's own figures under `publisher`), what [`Telemetry::snapshot`] returns and what
/// the daemon's summary carries. Field names are the JSON keys.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Seconds since the daemon started.
    pub uptime_s: f64,
    /// The FRI link.
    pub fri: FriSnapshot,
    /// The controller's sequence counter, as the FRI session classified it.
    pub sequence: SequenceSnapshot,
    /// CMD → MON fallbacks (an orderly `friStop` included).
    pub fallbacks_to_mon: u64,
    /// Watchdog expiries.
    pub controller_lost: u64,
    /// Samples dropped because a ring between threads was full.
    pub rings: RingSnapshot,
    /// The classifier thread.
    pub classifier: ClassifierSnapshot,
    /// The behaviour prior.
    pub prior: PriorSnapshot,
    /// The recorder thread.
    pub recorder: RecorderSnapshot,
    /// Latencies measured inside the daemon.
    pub latency_ns: LatencySnapshot,
    /// The publisher's figures as the telemetry thread last copied them.
    pub publish: PublishSnapshot,
    /// What the real-time setup of the FRI thread asked for and achieved (default until the
    /// FRI thread has applied it).
    pub rt: RtApplied,
    /// One line per refused real-time request: what, why, and the exact fix.
    #[serde(default)]
    pub rt_advice: Vec<String>,
    /// The flight recorder.
    #[serde(default)]
    pub blackbox: BlackboxSnapshot,
    /// The Zenoh bridge; absent when `[zenoh]` is off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<FleetSnapshot>,
    /// Daemon threads that ended before shutdown (0 in a healthy daemon).
    #[serde(default)]
    pub threads_failed: u64,
    /// The newest link-health record (the subscriber protocol's HEALTH in its JSON form, §7c);
    /// absent before the first one and from daemons that predate it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub health: Option<HealthRepr>,
    /// The publisher's figures at the moment of a STATUS reply (only in STATUS replies).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub publisher: Option<PublishStats>,
}

/// `fri` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FriSnapshot {
    /// A controller is sending (between its first measurement and a watchdog expiry).
    pub connected: bool,
    /// Last FRI state (`OFF`, `MON`, `CMD`; `none` before the first measurement).
    pub state: String,
    /// Last FRI quality (`UNACCEPTABLE`, `BAD`, `OK`, `PERFECT`; `none` before).
    pub quality: String,
    /// Datagrams received (any source, any content).
    pub datagrams: u64,
    /// Fresh measurements (answered unless a send failed).
    pub accepted: u64,
    /// Replies sent.
    pub replied: u64,
    /// Replies the kernel refused.
    pub reply_errors: u64,
    /// Datagrams the parser refused, all reasons.
    pub rejected: u64,
    /// The same, by reason (only reasons seen).
    pub rejected_by_reason: BTreeMap<String, u64>,
    /// Datagrams from sources off `fri.allow`.
    pub foreign: u64,
    /// Datagrams from an allowed source that is not the session's controller (another port or
    /// host while the controller is alive, or anything but `fri.controller` when pinned).
    #[serde(default)]
    pub other_source: u64,
    /// The controller's source (`ip:port`), once one was taken up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    /// The source of the last datagram counted in `other_source`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_other_source: Option<String>,
    /// Receive errors other than timeouts.
    pub recv_errors: u64,
    /// `replied / accepted` (1 before the first measurement).
    pub answer_rate: f64,
}

/// `sequence` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SequenceSnapshot {
    /// Measurements that continued the sequence by exactly one.
    pub next: u64,
    /// Gaps.
    pub gaps: u64,
    /// Measurements missing inside gaps.
    pub missing: u64,
    /// Duplicates.
    pub duplicates: u64,
    /// Late (reordered) measurements.
    pub reordered: u64,
    /// New controller sessions after the first.
    pub restarts: u64,
}

/// `rings` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RingSnapshot {
    /// FRI thread → classifier.
    pub fri_to_classifier_drops: u64,
    /// Classifier → publisher.
    pub to_publisher_drops: u64,
    /// Classifier → recorder.
    pub to_recorder_drops: u64,
    /// Classifier → Zenoh bridge.
    #[serde(default)]
    pub to_zenoh_drops: u64,
    /// Classifier → Foxglove server.
    #[serde(default)]
    pub to_foxglove_drops: u64,
}

/// `classifier` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassifierSnapshot {
    /// A model is loaded.
    pub model_loaded: bool,
    /// Samples classified (markers included).
    pub classified: u64,
    /// Samples flagged `GAP_FILLED`.
    pub gap_filled: u64,
    /// Measurements whose wrench was not finite.
    pub invalid_wrench: u64,
    /// Samples flagged `UNKNOWN_CONTACT`: unlike every phase the model knows (0 for models
    /// without a novelty threshold; absent from the status of daemons that predate it).
    #[serde(default)]
    pub unknown_contact: u64,
    /// Running CSR of the raw decisions against the truth slot (`null` without labels).
    pub csr_raw: Option<f64>,
    /// The same for the filtered decisions.
    pub csr_filtered: Option<f64>,
}

/// `prior` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PriorSnapshot {
    /// A behaviour prior is loaded.
    pub loaded: bool,
    /// Samples with a valid prior output.
    pub valid: u64,
}

/// `recorder` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecorderSnapshot {
    /// Samples written.
    pub recorded: u64,
    /// Write or flush errors.
    pub errors: u64,
    /// Files finished by a split so far (`record.split_every_s`, `record.split_bytes`).
    #[serde(default)]
    pub files_split: u64,
    /// Files removed by the cap (`record.max_total_bytes`).
    #[serde(default)]
    pub files_removed: u64,
}

/// `latency_ns` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LatencySnapshot {
    /// Datagram received → reply sent.
    pub reply: Percentiles,
    /// Reply latencies the FRI thread could not hand over because the telemetry thread was
    /// behind by more than the hand-over ring ([`LATENCY_RING`] cycles); the answers
    /// themselves are unaffected, only their timing is missing from `reply`.
    #[serde(default)]
    pub reply_dropped: u64,
}

/// `publish` in [`Snapshot`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PublishSnapshot {
    /// Confirmed subscribers.
    pub subscribers: u64,
    /// The publisher's figures (`null` before the first copy).
    pub stats: Option<PublishStats>,
}

/// The KRL name of an FRI state wire code, `none` for "none yet" (the one naming:
/// `FriState::as_str`).
pub fn state_name(code: u8) -> &'static str {
    FriState::from_wire(u16::from(code)).map_or("none", FriState::as_str)
}

/// The KRL name of an FRI quality wire code, `none` for "none yet" (`FriQuality::as_str`).
pub fn quality_name(code: u8) -> &'static str {
    FriQuality::from_wire(u16::from(code)).map_or("none", FriQuality::as_str)
}

impl Telemetry {
    /// New, all zero. `reject_names[i]` names slot `i` in the snapshot ("" = unused).
    pub fn new(
        reject_names: [&'static str; REJECT_SLOTS],
        model_loaded: bool,
        prior_loaded: bool,
    ) -> Telemetry {
        Telemetry {
            fri: Arc::new(FriCounters::new()),
            pipe: PipelineCounters::default(),
            blackbox: BlackboxCounters::default(),
            reply_latency: Mutex::new(new_histogram()),
            reply_latency_dropped: AtomicU64::new(0),
            publish: Mutex::new(None),
            health: Mutex::new(None),
            reject_names,
            started_mono_ns: crate::clock::mono_ns(),
            blackbox_enabled: AtomicBool::new(false),
            fleet: std::sync::OnceLock::new(),
            model_loaded,
            prior_loaded,
        }
    }

    /// Records a batch of reply latencies (ns) handed over by the FRI thread, under one lock.
    pub fn record_reply_latencies<'a>(&self, ns: impl Iterator<Item = &'a u64>) {
        if let Ok(mut acc) = self.reply_latency.lock() {
            for &v in ns {
                acc.saturating_record(v.max(HIST_LOW_NS));
            }
        }
    }

    /// Reply latency so far (datagram received → reply sent).
    pub fn reply_latency(&self) -> Percentiles {
        self.reply_latency
            .lock()
            .map(|h| Percentiles::of(&h))
            .unwrap_or_default()
    }

    /// Stores the publisher's latest figures.
    pub fn set_publish(&self, stats: PublishStats) {
        if let Ok(mut p) = self.publish.lock() {
            *p = Some(stats);
        }
    }

    /// Stores the newest link-health record (the status query's `health`).
    pub fn set_health(&self, h: HealthRepr) {
        if let Ok(mut p) = self.health.lock() {
            *p = Some(h);
        }
    }

    /// The newest link-health record.
    pub fn health(&self) -> Option<HealthRepr> {
        self.health.lock().ok().and_then(|h| *h)
    }

    /// Rejections by reason name (only non-zero ones).
    pub fn rejected_by_reason(&self) -> BTreeMap<String, u64> {
        self.reject_names
            .iter()
            .zip(self.fri.rejected_by_reason.iter())
            .filter_map(|(name, c)| {
                let n = c.load(Relaxed);
                let name = if name.is_empty() { "other" } else { *name };
                (n > 0).then(|| (name.to_owned(), n))
            })
            .collect()
    }

    /// Every counter and latency now.
    pub fn snapshot(&self) -> Snapshot {
        let f = &*self.fri;
        let s = &f.session;
        let p = &self.pipe;
        let g = |a: &AtomicU64| a.load(Relaxed);
        let publish = self.publish.lock().map(|p| p.clone()).unwrap_or_default();
        let (accepted, gaps, restarts) = (g(&s.accepted), g(&s.gaps), g(&s.restarts));
        let (csr_raw, csr_filtered) = self.csr();
        Snapshot {
            uptime_s: crate::clock::mono_ns().saturating_sub(self.started_mono_ns) as f64 * 1e-9,
            fri: FriSnapshot {
                connected: f.connected.load(Relaxed),
                state: state_name(f.state.load(Relaxed)).to_owned(),
                quality: quality_name(f.quality.load(Relaxed)).to_owned(),
                datagrams: g(&f.datagrams),
                accepted,
                replied: g(&f.replied),
                reply_errors: g(&f.reply_errors),
                rejected: g(&f.rejected),
                rejected_by_reason: self.rejected_by_reason(),
                foreign: g(&f.foreign),
                other_source: g(&f.other_source),
                controller: f.peer.load().map(|a| a.to_string()),
                last_other_source: f.last_other_source.load().map(|a| a.to_string()),
                recv_errors: g(&f.recv_errors),
                answer_rate: self.answer_rate(),
            },
            sequence: SequenceSnapshot {
                // Every fresh measurement is the first, a next, a gap or a restart.
                next: accepted.saturating_sub(gaps + restarts + u64::from(accepted > 0)),
                gaps,
                missing: g(&s.missing),
                duplicates: g(&s.duplicates),
                reordered: g(&s.reordered),
                restarts,
            },
            fallbacks_to_mon: g(&s.fallbacks),
            controller_lost: g(&s.lost),
            rings: RingSnapshot {
                fri_to_classifier_drops: g(&f.ring_drops),
                to_publisher_drops: g(&p.publish_ring_drops),
                to_recorder_drops: g(&p.record_ring_drops),
                to_zenoh_drops: g(&p.zenoh_ring_drops),
                to_foxglove_drops: g(&p.foxglove_ring_drops),
            },
            classifier: ClassifierSnapshot {
                model_loaded: self.model_loaded,
                classified: g(&p.classified),
                gap_filled: g(&p.gap_filled),
                invalid_wrench: g(&p.invalid_wrench),
                unknown_contact: g(&p.unknown_contact),
                csr_raw,
                csr_filtered,
            },
            prior: PriorSnapshot {
                loaded: self.prior_loaded,
                valid: g(&p.prior_valid),
            },
            recorder: RecorderSnapshot {
                recorded: g(&p.recorded),
                errors: g(&p.record_errors),
                files_split: g(&p.record_files_split),
                files_removed: g(&p.record_files_removed),
            },
            latency_ns: LatencySnapshot {
                reply: self.reply_latency(),
                reply_dropped: self.reply_latency_dropped.load(Relaxed),
            },
            publish: PublishSnapshot {
                subscribers: publish.as_ref().map_or(0, |p| p.subscribers),
                stats: publish,
            },
            rt: f.rt_applied().unwrap_or_default(),
            rt_advice: f.rt_applied().map(|a| a.advice()).unwrap_or_default(),
            blackbox: {
                let b = &self.blackbox;
                BlackboxSnapshot {
                    enabled: self.blackbox_enabled.load(Relaxed),
                    triggers: g(&b.triggers),
                    dumps_written: g(&b.dumps_written),
                    bytes_written: g(&b.bytes_written),
                    rate_limited: g(&b.rate_limited),
                    disk_cap: g(&b.disk_cap),
                    write_errors: g(&b.write_errors),
                    ring_drops: g(&b.ring_drops),
                    decision_ring_drops: g(&b.decision_ring_drops),
                }
            },
            threads_failed: g(&p.threads_failed),
            health: self.health(),
            zenoh: self.fleet.get().map(|(robot, zid, c)| FleetSnapshot {
                robot: robot.clone(),
                zid: zid.clone(),
                samples: g(&c.samples),
                state_puts: g(&c.state_puts),
                wrench_puts: g(&c.wrench_puts),
                health_puts: g(&c.health_puts),
                ros2_puts: g(&c.ros2_puts),
                put_errors: g(&c.put_errors),
                queries: g(&c.queries),
            }),
            publisher: None,
        }
    }

    /// Replies per accepted measurement (1.0 when nothing arrived yet).
    pub fn answer_rate(&self) -> f64 {
        let acc = self.fri.session.accepted.load(Relaxed);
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
        let s = self.snapshot();
        let (f, q, r, lat) = (&s.fri, &s.sequence, &s.rings, &s.latency_ns.reply);
        tracing::info!(
            target: "contactd::status",
            "fri: {} received, {} answered ({:.4}), {} rejected, {} foreign, {} other source | seq: {} gaps ({} missing), \
             {} dup, {} reordered, {} restarts, {} lost, {} fallbacks | reply p50 {:.1} µs p99.9 {:.1} µs | \
             drops fri/pub/rec {}/{}/{} | {} unknown contact | {} subscribers | {} recorded | rt {} | link {}",
            f.datagrams,
            f.replied,
            f.answer_rate,
            f.rejected,
            f.foreign,
            f.other_source,
            q.gaps,
            q.missing,
            q.duplicates,
            q.reordered,
            q.restarts,
            s.controller_lost,
            s.fallbacks_to_mon,
            lat.p50 as f64 / 1e3,
            lat.p999 as f64 / 1e3,
            r.fri_to_classifier_drops,
            r.to_publisher_drops,
            r.to_recorder_drops,
            s.classifier.unknown_contact,
            s.publish.subscribers,
            s.recorder.recorded,
            match (s.rt.fifo_priority, s.rt.memory_locked) {
                (Some(p), true) => format!("fifo {p}, locked"),
                (Some(p), false) => format!("fifo {p}, not locked"),
                (None, _) if s.rt.fifo_refused.is_some() => "REFUSED (see start-up)".to_owned(),
                (None, _) => "off".to_owned(),
            },
            s.health.map_or_else(|| "-".to_owned(), |h| h.to_string()),
        );
    }
}

/// Reply latencies the hand-over ring holds: 16 s at 1 kHz, while the telemetry thread
/// takes them every 100 ms.
pub const LATENCY_RING: usize = 16_384;

/// The FRI thread's side of the latency hand-over: one value per answer into an SPSC ring,
/// which the telemetry thread records into its histograms every tick. A histogram per side
/// swapped every 100 ms (the earlier design) cost the telemetry thread two `Histogram::add`
/// scans of ~25 000 buckets per tick, about 1 ms of CPU per second (`scripts/bench_floor.sh`,
/// issue 20); popping the few hundred values of a tick costs microseconds.
#[derive(Debug)]
pub struct LatencyExchange {
    tx: rtrb::Producer<u64>,
    dropped: Arc<AtomicU64>,
}

/// The telemetry thread's side of [`LatencyExchange`].
#[derive(Debug)]
pub struct LatencyDrain {
    rx: rtrb::Consumer<u64>,
    dropped: Arc<AtomicU64>,
}

/// Builds both sides with room for `capacity` values, all allocated here.
pub fn latency_exchange(capacity: usize) -> (LatencyExchange, LatencyDrain) {
    let (tx, rx) = rtrb::RingBuffer::new(capacity.max(1));
    let dropped = Arc::new(AtomicU64::new(0));
    (
        LatencyExchange {
            tx,
            dropped: Arc::clone(&dropped),
        },
        LatencyDrain { rx, dropped },
    )
}

impl LatencyExchange {
    /// Hands one latency (ns) over; never blocks or allocates. A full ring (the telemetry
    /// thread stalled for [`LATENCY_RING`] cycles) drops the value and counts it.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        if self.tx.push(ns).is_err() {
            self.dropped.fetch_add(1, Relaxed);
        }
    }
}

impl LatencyDrain {
    /// Records every handed-over latency into `telemetry`.
    pub fn drain_into(&mut self, telemetry: &Telemetry) {
        self.drain_into_window(telemetry, None);
    }

    /// As [`LatencyDrain::drain_into`], also recording each value into `window` (the
    /// link-health window's reply times).
    pub fn drain_into_window(
        &mut self,
        telemetry: &Telemetry,
        window: Option<&mut Histogram<u64>>,
    ) {
        telemetry
            .reply_latency_dropped
            .store(self.dropped.load(Relaxed), Relaxed);
        let n = self.rx.slots();
        let Ok(chunk) = self.rx.read_chunk(n) else {
            return;
        };
        let (a, b) = chunk.as_slices();
        telemetry.record_reply_latencies(a.iter().chain(b));
        if let Some(w) = window {
            for &v in a.iter().chain(b) {
                w.saturating_record(v.max(HIST_LOW_NS));
            }
        }
        chunk.commit_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exchange_moves_every_value_and_counts_what_a_full_ring_drops() {
        let t = Telemetry::new([""; REJECT_SLOTS], false, false);
        let (mut ex, mut drain) = latency_exchange(128);
        let mut window = new_histogram();
        for round in 0..5u64 {
            for i in 0..100 {
                ex.record(1000 + i + round);
            }
            drain.drain_into_window(&t, Some(&mut window));
        }
        let p = t.reply_latency();
        assert_eq!(p.count, 500);
        assert_eq!(window.len(), 500);
        assert!(p.p50 >= 1000 && p.p50 <= 1110, "{p:?}");
        // A stalled drain: the ring keeps 128, the rest is counted, nothing already handed
        // over is lost.
        for _ in 0..200 {
            ex.record(5000);
        }
        drain.drain_into(&t);
        assert_eq!(t.reply_latency().count, 628);
        assert_eq!(t.snapshot().latency_ns.reply_dropped, 72);
    }

    #[test]
    fn snapshot_names_reasons_and_rates() {
        let mut names = [""; REJECT_SLOTS];
        names[1] = "length";
        let t = Telemetry::new(names, true, false);
        t.fri.rejected_by_reason[1].fetch_add(3, Relaxed);
        t.fri.session.accepted.fetch_add(10, Relaxed);
        t.fri.replied.fetch_add(10, Relaxed);
        let s = t.snapshot();
        assert_eq!(s.fri.rejected_by_reason["length"], 3);
        assert_eq!(s.fri.answer_rate, 1.0);
        assert!(s.classifier.model_loaded);
        assert_eq!(
            (s.fri.state.as_str(), s.fri.quality.as_str()),
            ("none", "none")
        );
        // The JSON a STATUS query answers reads back into the same typed snapshot.
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["fri"]["rejected_by_reason"]["length"], 3);
        let back: Snapshot = serde_json::from_value(json).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn state_and_quality_names_are_the_fri_crate_s() {
        for s in [FriState::Off, FriState::Mon, FriState::Cmd] {
            assert_eq!(state_name(s.to_wire() as u8), s.as_str());
        }
        for q in [
            FriQuality::Unacceptable,
            FriQuality::Bad,
            FriQuality::Ok,
            FriQuality::Perfect,
        ] {
            assert_eq!(quality_name(q.to_wire() as u8), q.as_str());
        }
        assert_eq!(state_name(255), "none");
    }
}
