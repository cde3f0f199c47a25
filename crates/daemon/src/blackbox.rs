//! The flight recorder (issue 21): the last seconds of every FRI cycle, always in memory, written
//! to `blackbox-<time>-<trigger>.mcap` when something goes wrong. `docs/blackbox.md` is the
//! file's spec.
//!
//! ```text
//!  [fri-rt]  one CycleRecord per datagram (and per lost marker) ──rtrb──▶ [blackbox]
//!  [classify] one DecisionRecord per classified sample          ──rtrb──▶ [blackbox]
//!  SIGUSR1 / DaemonHandle::request_dump ── AtomicU64 ──────────────────▶ [blackbox]
//! ```
//!
//! Contract:
//! - The FRI thread only pushes a `Copy` [`CycleRecord`] into a preallocated SPSC ring
//!   ([`CycleTap::push`]): no allocation, no lock; a full ring drops the record, and the next
//!   record that gets through carries the number dropped (`dropped_before`), so the FRI thread
//!   shares no counter with this thread. The same holds for the classifier's [`DecisionTap`].
//! - This thread ([`BlackboxLoop`]) keeps `(history + post) × rate_hz` records of each kind
//!   plus 0.1 s of slack (preallocated `VecDeque`s: with the defaults 12 101 cycles × 80 B +
//!   12 101 decisions × 48 B = 1.55 MB; with the two rings of 16 384 slots, 3.65 MB in all), detects triggers from the records themselves (see
//!   [`crate::config::TriggerKind`]), and after a trigger keeps collecting for `post`, then
//!   writes every record from `trigger − history` to `trigger + post` with `SessionWriter`
//!   (`.partial`, then renamed). Triggers during that collection are merged into the same dump
//!   and listed in it.
//! - Rate limit: a trigger within `min_interval` of the trigger that started the previous dump
//!   starts none (counted `rate_limited`). Cap: a dump that would make the directory hold more
//!   than `max_dumps` files or `max_bytes` bytes of `blackbox-*.mcap` is refused (counted
//!   `disk_cap`), never removing older dumps (the first incident is often the one that matters).
//!   A failed write (unwritable directory, full disk) is counted `write_errors` and logged; the
//!   partial file is removed. None of it can reach the FRI thread: while this thread writes, the
//!   ring (16 384 slots by default, 16 s at 1 kHz) buffers, and if it overflows records are lost,
//!   counted, never answers. The thread runs at nice +10, so a dump being written yields the
//!   CPU to the FRI thread on a host without SCHED_FIFO.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Duration;

use contactd_fri::session::Accepted;
use contactd_fri::wire::{FriQuality, FriState, IntfStat, RejectReason};
use contactd_recording::RecordingError;
use contactd_recording::mcap::{SessionWriter, WriterOptions, utc_stamp};
use serde::{Deserialize, Serialize};

use crate::clock;
use crate::config::{BlackboxConfig, TriggerKind};
use crate::sample::{ClassifiedSample, flags};
use crate::telemetry::{Telemetry, quality_name, state_name};

/// Per-cycle records (`contactd.BlackboxCycle`).
pub const TOPIC_CYCLE: &str = "/blackbox/cycle";
/// Classifier decisions (`contactd.BlackboxDecision`).
pub const TOPIC_DECISION: &str = "/blackbox/decision";
/// What triggered the dump (`contactd.BlackboxTrigger`), one message per trigger event.
pub const TOPIC_TRIGGER: &str = "/blackbox/trigger";
/// Name of the dump's metadata record.
pub const METADATA: &str = "blackbox";
/// Most trigger events listed in one dump (the rest are counted in `triggers_not_listed`).
pub const MAX_LISTED_TRIGGERS: usize = 256;
/// Longest park of the flight recorder thread between ring checks: nobody needs its records
/// sooner, and the smallest ring (`blackbox.ring_capacity` 1024) holds ten of these at 1 kHz.
/// At 20 ms its wake-ups were a tenth of the daemon's CPU at 100 Hz (issue 20).
pub const PARK: Duration = Duration::from_millis(100);

/// What the daemon did with one datagram (or the watchdog's lost marker).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// First measurement of a session; answered.
    First,
    /// The expected next counter; answered.
    Next,
    /// The counter skipped `missing` measurements; answered.
    Gap,
    /// The counter jumped (controller restart); answered.
    Restart,
    /// Seen already; not answered.
    Duplicate,
    /// Older than the newest; not answered.
    Reordered,
    /// Failed parsing (`reject` says why); not answered.
    Rejected,
    /// From an allowed source that is not the session's controller; not answered.
    OtherSource,
    /// No datagram: the watchdog declared the controller lost at this time.
    Lost,
}

impl Outcome {
    /// The dump's spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::First => "first",
            Outcome::Next => "next",
            Outcome::Gap => "gap",
            Outcome::Restart => "restart",
            Outcome::Duplicate => "duplicate",
            Outcome::Reordered => "reordered",
            Outcome::Rejected => "rejected",
            Outcome::OtherSource => "other_source",
            Outcome::Lost => "lost",
        }
    }

    /// The session's verdict as an outcome.
    pub fn of(a: Accepted) -> Outcome {
        match a {
            Accepted::First => Outcome::First,
            Accepted::Next => Outcome::Next,
            Accepted::Gap { .. } => Outcome::Gap,
            Accepted::Restart { .. } => Outcome::Restart,
            Accepted::Duplicate => Outcome::Duplicate,
            Accepted::Reordered { .. } => Outcome::Reordered,
        }
    }

    fn is_fresh(self) -> bool {
        matches!(
            self,
            Outcome::First | Outcome::Next | Outcome::Gap | Outcome::Restart
        )
    }
}

/// What the FRI thread knows about one datagram, pushed for every one (`Copy`, fixed size).
#[derive(Clone, Copy, Debug)]
pub struct CycleRecord {
    /// What the daemon did with it.
    pub outcome: Outcome,
    /// Why it was rejected (only with [`Outcome::Rejected`]).
    pub reject: Option<RejectReason>,
    /// `sendSeqCount` (0 when not parsed).
    pub fri_seq: u16,
    /// `intf.timestamp` of the controller, s (0 when not parsed).
    pub fri_timestamp: f32,
    /// `CLOCK_MONOTONIC` at receive, ns (for a lost marker: when the watchdog fired).
    pub recv_mono_ns: u64,
    /// `CLOCK_REALTIME` at receive, ns.
    pub recv_realtime_ns: u64,
    /// `CLOCK_MONOTONIC` right after the reply left, ns; 0 = no reply.
    pub reply_mono_ns: u64,
    /// `intf.state` wire code; `u8::MAX` when not parsed.
    pub state: u8,
    /// `intf.quality` wire code; `u8::MAX` when not parsed.
    pub quality: u8,
    /// `intf.desiredMsrSampleTime`, s (0 when not parsed).
    pub period_s: f32,
    /// `intf.stat`: the controller's own link statistics.
    pub stat: IntfStat,
    /// Measurements missing before this one (with [`Outcome::Gap`]).
    pub missing: u32,
    /// The sample's flag bits (`FALLBACK_TO_MON`, `CONTROLLER_RESTARTED`, `CONTROLLER_LOST`).
    pub flags: u32,
    /// The FRI thread's voluntary context switches so far (`getrusage(RUSAGE_THREAD)`).
    pub nvcsw: u32,
    /// ... and involuntary ones.
    pub nivcsw: u32,
    /// Records the FRI thread could not push (ring full) since the previous one that got through.
    pub dropped_before: u32,
}

impl CycleRecord {
    /// A record with nothing parsed (rejected, other source, lost).
    pub fn unparsed(outcome: Outcome, recv_mono_ns: u64, recv_realtime_ns: u64) -> CycleRecord {
        CycleRecord {
            outcome,
            reject: None,
            fri_seq: 0,
            fri_timestamp: 0.0,
            recv_mono_ns,
            recv_realtime_ns,
            reply_mono_ns: 0,
            state: u8::MAX,
            quality: u8::MAX,
            period_s: 0.0,
            stat: IntfStat::default(),
            missing: 0,
            flags: 0,
            nvcsw: 0,
            nivcsw: 0,
            dropped_before: 0,
        }
    }
}

/// The FRI thread's end of the cycle ring.
#[derive(Debug)]
pub struct CycleTap {
    tx: rtrb::Producer<CycleRecord>,
    dropped: u32,
}

impl CycleTap {
    /// Wraps the producer.
    pub fn new(tx: rtrb::Producer<CycleRecord>) -> CycleTap {
        CycleTap { tx, dropped: 0 }
    }

    /// Pushes one record, reading the thread's context switches first (one system call); never
    /// blocks, never allocates.
    pub fn push(&mut self, mut r: CycleRecord) {
        let (v, i) = clock::thread_ctx_switches();
        r.nvcsw = v as u32;
        r.nivcsw = i as u32;
        r.dropped_before = self.dropped;
        if self.tx.push(r).is_ok() {
            self.dropped = 0;
        } else {
            self.dropped = self.dropped.saturating_add(1);
        }
    }
}

/// The classifier's output for one sample, as the flight recorder keeps it.
#[derive(Clone, Copy, Debug, Default)]
pub struct DecisionRecord {
    /// The daemon's sample sequence.
    pub seq: u64,
    /// `sendSeqCount` of the measurement.
    pub fri_seq: u16,
    /// Receive time of the measurement (joins the cycle record), ns.
    pub recv_mono_ns: u64,
    /// The output is meaningful.
    pub valid: bool,
    /// Unknown contact.
    pub unknown: bool,
    /// Raw decision (0-based phase).
    pub decision: u8,
    /// Filtered decision.
    pub decision_filtered: u8,
    /// ln posterior odds best vs second (raw).
    pub margin: f32,
    /// Same, filtered.
    pub margin_filtered: f32,
    /// Posterior of the raw decision.
    pub confidence: f32,
    /// Best phase's log-likelihood.
    pub novelty: f32,
    /// The sample's flag bits.
    pub flags: u32,
    /// Records the classifier could not push since the previous one that got through.
    pub dropped_before: u32,
}

impl DecisionRecord {
    /// The record of one classified sample.
    pub fn of(c: &ClassifiedSample) -> DecisionRecord {
        let o = &c.output;
        let d = usize::from(o.decision);
        DecisionRecord {
            seq: c.seq,
            fri_seq: c.sample.fri_seq,
            recv_mono_ns: c.sample.recv_mono_ns,
            valid: o.valid,
            unknown: c.flags & flags::UNKNOWN_CONTACT != 0,
            decision: o.decision,
            decision_filtered: o.decision_filtered,
            margin: o.margin as f32,
            margin_filtered: o.margin_filtered as f32,
            confidence: o.posterior.get(d).copied().unwrap_or(0.0) as f32,
            novelty: o.novelty as f32,
            flags: c.flags,
            dropped_before: 0,
        }
    }
}

/// The classifier thread's end of the decision ring.
#[derive(Debug)]
pub struct DecisionTap {
    tx: rtrb::Producer<DecisionRecord>,
    dropped: u32,
}

impl DecisionTap {
    /// Wraps the producer.
    pub fn new(tx: rtrb::Producer<DecisionRecord>) -> DecisionTap {
        DecisionTap { tx, dropped: 0 }
    }

    /// Pushes one record; a full ring drops it (counted in the next one).
    pub fn push(&mut self, mut r: DecisionRecord) {
        r.dropped_before = self.dropped;
        if self.tx.push(r).is_ok() {
            self.dropped = 0;
        } else {
            self.dropped = self.dropped.saturating_add(1);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The dump's messages (JSON), written and read by the same types.

/// JSON Schema of `contactd.BlackboxCycle`.
pub const CYCLE_SCHEMA: &str = r##"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"contactd.BlackboxCycle","type":"object","properties":{"mono_ns":{"type":"integer","description":"CLOCK_MONOTONIC at receive (lost: when the watchdog fired), ns"},"realtime_ns":{"type":"integer","description":"CLOCK_REALTIME at receive, ns"},"outcome":{"enum":["first","next","gap","restart","duplicate","reordered","rejected","other_source","lost"]},"reject":{"type":["string","null"],"description":"why rejected: too_short, oversized, datagram_id, packet_size, state, quality, non_finite"},"fri_seq":{"type":"integer","description":"sendSeqCount (0 when not parsed)"},"fri_timestamp_s":{"type":"number","description":"controller timestamp, s"},"reply_latency_ns":{"type":["integer","null"],"description":"reply sent minus receive; null = not answered"},"lateness_ns":{"type":["integer","null"],"description":"receive minus (previous fresh receive + (missing+1) x period); null for the first and for records that are not fresh measurements"},"state":{"type":["string","null"],"description":"OFF, MON, CMD; null when not parsed"},"quality":{"type":["string","null"],"description":"UNACCEPTABLE, BAD, OK, PERFECT; null when not parsed"},"period_s":{"type":"number"},"answer_rate":{"type":"number"},"latency_s":{"type":"number"},"jitter_s":{"type":"number"},"miss_rate":{"type":"number"},"miss_counter":{"type":"integer"},"missing":{"type":"integer"},"flags":{"type":"integer"},"nvcsw":{"type":"integer","description":"FRI thread voluntary context switches so far"},"nivcsw":{"type":"integer","description":"FRI thread involuntary context switches so far"},"dropped_before":{"type":"integer","description":"records lost (ring full) just before this one"}},"required":["mono_ns","realtime_ns","outcome","reject","fri_seq","fri_timestamp_s","reply_latency_ns","lateness_ns","state","quality","period_s","answer_rate","latency_s","jitter_s","miss_rate","miss_counter","missing","flags","nvcsw","nivcsw","dropped_before"]}"##;

/// JSON Schema of `contactd.BlackboxDecision`.
pub const DECISION_SCHEMA: &str = r##"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"contactd.BlackboxDecision","type":"object","properties":{"mono_ns":{"type":"integer","description":"receive time of the measurement (joins /blackbox/cycle mono_ns)"},"seq":{"type":"integer"},"fri_seq":{"type":"integer"},"valid":{"type":"boolean"},"unknown":{"type":"boolean"},"phase_index":{"type":"integer"},"phase":{"type":"string"},"phase_filtered_index":{"type":"integer"},"margin":{"type":["number","null"]},"margin_filtered":{"type":["number","null"]},"confidence":{"type":["number","null"]},"novelty":{"type":["number","null"]},"flags":{"type":"integer"},"dropped_before":{"type":"integer"}},"required":["mono_ns","seq","fri_seq","valid","unknown","phase_index","phase","phase_filtered_index","margin","margin_filtered","confidence","novelty","flags","dropped_before"]}"##;

/// JSON Schema of `contactd.BlackboxTrigger`.
pub const TRIGGER_SCHEMA: &str = r##"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"contactd.BlackboxTrigger","type":"object","properties":{"kind":{"enum":["quality_drop","fallback","lost","gap","late_reply","late_cycle","rejected","other_source","unknown","request"]},"mono_ns":{"type":"integer"},"fri_seq":{"type":"integer"},"first":{"type":"boolean","description":"the trigger that started this dump"},"detail":{"type":"string"}},"required":["kind","mono_ns","fri_seq","first","detail"]}"##;

/// One `/blackbox/cycle` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct CycleMsg {
    pub mono_ns: u64,
    pub realtime_ns: u64,
    pub outcome: String,
    pub reject: Option<String>,
    pub fri_seq: u16,
    pub fri_timestamp_s: f64,
    pub reply_latency_ns: Option<u64>,
    pub lateness_ns: Option<i64>,
    pub state: Option<String>,
    pub quality: Option<String>,
    pub period_s: f64,
    pub answer_rate: f64,
    pub latency_s: f64,
    pub jitter_s: f64,
    pub miss_rate: f64,
    pub miss_counter: u32,
    pub missing: u32,
    pub flags: u32,
    pub nvcsw: u32,
    pub nivcsw: u32,
    pub dropped_before: u32,
}

/// One `/blackbox/decision` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct DecisionMsg {
    pub mono_ns: u64,
    pub seq: u64,
    pub fri_seq: u16,
    pub valid: bool,
    pub unknown: bool,
    pub phase_index: u8,
    pub phase: String,
    pub phase_filtered_index: u8,
    pub margin: Option<f64>,
    pub margin_filtered: Option<f64>,
    pub confidence: Option<f64>,
    pub novelty: Option<f64>,
    pub flags: u32,
    pub dropped_before: u32,
}

/// One `/blackbox/trigger` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct TriggerMsg {
    pub kind: String,
    pub mono_ns: u64,
    pub fri_seq: u16,
    pub first: bool,
    pub detail: String,
}

fn io_err(path: &Path, op: &'static str, source: std::io::Error) -> RecordingError {
    RecordingError::Io {
        path: path.to_path_buf(),
        op,
        source,
    }
}

fn finite(v: f32) -> Option<f64> {
    v.is_finite().then_some(f64::from(v))
}

fn code_name(code: u8, f: fn(u8) -> &'static str) -> Option<String> {
    (code != u8::MAX).then(|| f(code).to_owned())
}

impl CycleMsg {
    fn of(r: &CycleRecord, lateness_ns: Option<i64>) -> CycleMsg {
        CycleMsg {
            mono_ns: r.recv_mono_ns,
            realtime_ns: r.recv_realtime_ns,
            outcome: r.outcome.as_str().to_owned(),
            reject: r.reject.map(|x| x.as_str().to_owned()),
            fri_seq: r.fri_seq,
            fri_timestamp_s: f64::from(r.fri_timestamp),
            reply_latency_ns: (r.reply_mono_ns != 0)
                .then(|| r.reply_mono_ns.saturating_sub(r.recv_mono_ns)),
            lateness_ns,
            state: code_name(r.state, state_name),
            quality: code_name(r.quality, quality_name),
            period_s: f64::from(r.period_s),
            answer_rate: f64::from(r.stat.answer_rate),
            latency_s: f64::from(r.stat.latency),
            jitter_s: f64::from(r.stat.jitter),
            miss_rate: f64::from(r.stat.miss_rate),
            miss_counter: r.stat.miss_counter,
            missing: r.missing,
            flags: r.flags,
            nvcsw: r.nvcsw,
            nivcsw: r.nivcsw,
            dropped_before: r.dropped_before,
        }
    }
}

/// A dump read back ([`read_dump`]).
#[derive(Clone, Debug, Default)]
pub struct Dump {
    /// The `blackbox` metadata record.
    pub meta: BTreeMap<String, String>,
    /// `/blackbox/cycle`, in file order (receive order).
    pub cycles: Vec<CycleMsg>,
    /// `/blackbox/decision`, in file order.
    pub decisions: Vec<DecisionMsg>,
    /// `/blackbox/trigger`, in file order (the first one started the dump).
    pub triggers: Vec<TriggerMsg>,
}

/// Reads a flight-recorder dump.
///
/// # Errors
/// The file cannot be read, is not MCAP, or a message does not decode (named by topic and index).
pub fn read_dump(path: &Path) -> Result<Dump, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, "read", e))?;
    let bad = |detail: String| RecordingError::NotMcap {
        path: path.to_path_buf(),
        detail,
    };
    let mut dump = Dump::default();
    let reader = mcap::read::LinearReader::new(&bytes).map_err(|e| bad(e.to_string()))?;
    for rec in reader {
        if let mcap::records::Record::Metadata(m) = rec.map_err(|e| bad(e.to_string()))?
            && m.name == METADATA
        {
            dump.meta = m.metadata;
        }
    }
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| bad(e.to_string()))?;
    for msg in stream {
        let msg = msg.map_err(|e| bad(e.to_string()))?;
        let topic = msg.channel.topic.as_str();
        let problem = |index: usize, e: serde_json::Error| RecordingError::Message {
            path: path.to_path_buf(),
            topic: topic.to_owned(),
            index,
            log_time_ns: msg.log_time,
            problem: e.to_string(),
        };
        match topic {
            TOPIC_CYCLE => dump.cycles.push(
                serde_json::from_slice(&msg.data).map_err(|e| problem(dump.cycles.len(), e))?,
            ),
            TOPIC_DECISION => dump.decisions.push(
                serde_json::from_slice(&msg.data).map_err(|e| problem(dump.decisions.len(), e))?,
            ),
            TOPIC_TRIGGER => dump.triggers.push(
                serde_json::from_slice(&msg.data).map_err(|e| problem(dump.triggers.len(), e))?,
            ),
            _ => {}
        }
    }
    Ok(dump)
}

// ---------------------------------------------------------------------------------------------
// The thread.

/// One trigger event.
#[derive(Clone, Debug)]
struct TriggerEvent {
    kind: TriggerKind,
    mono_ns: u64,
    fri_seq: u16,
    detail: String,
}

/// A dump being collected (the `post` seconds after its first trigger).
#[derive(Debug)]
struct Pending {
    at_mono_ns: u64,
    events: Vec<TriggerEvent>,
    not_listed: u64,
}

/// How the flight recorder ended.
#[derive(Debug, Default)]
pub struct BlackboxOutcome {
    /// Every dump written, in order.
    pub dumps: Vec<PathBuf>,
}

/// The flight recorder thread's state.
#[derive(Debug)]
pub struct BlackboxLoop {
    rx: rtrb::Consumer<CycleRecord>,
    decisions_rx: Option<rtrb::Consumer<DecisionRecord>>,
    cfg: BlackboxConfig,
    phases: Vec<String>,
    telemetry: Arc<Telemetry>,
    requests: Arc<AtomicU64>,
    requests_seen: u64,
    cycles: VecDeque<CycleRecord>,
    decisions: VecDeque<DecisionRecord>,
    slots: usize,
    last_fresh: Option<CycleRecord>,
    last_unknown: bool,
    /// realtime − mono of the newest record (maps decision and trigger times to log times).
    rt_offset_ns: i64,
    pending: Option<Pending>,
    last_dump_at: Option<u64>,
    written: Vec<PathBuf>,
}

impl BlackboxLoop {
    /// Builds the loop with its history preallocated. `requests` is incremented by whoever asks
    /// for a dump (SIGUSR1, [`crate::DaemonHandle::request_dump`]).
    pub fn new(
        rx: rtrb::Consumer<CycleRecord>,
        decisions_rx: Option<rtrb::Consumer<DecisionRecord>>,
        cfg: BlackboxConfig,
        phases: Vec<String>,
        telemetry: Arc<Telemetry>,
        requests: Arc<AtomicU64>,
    ) -> BlackboxLoop {
        let slots = cfg.history_slots();
        let requests_seen = requests.load(Relaxed);
        BlackboxLoop {
            rx,
            decisions_rx,
            cfg,
            phases,
            telemetry,
            requests,
            requests_seen,
            cycles: VecDeque::with_capacity(slots),
            decisions: VecDeque::with_capacity(slots),
            slots,
            last_fresh: None,
            last_unknown: false,
            rt_offset_ns: 0,
            pending: None,
            last_dump_at: None,
            written: Vec::new(),
        }
    }

    fn trigger(&mut self, kind: TriggerKind, mono_ns: u64, fri_seq: u16, detail: String) {
        if !self.cfg.fires(kind) {
            return;
        }
        let b = &self.telemetry.blackbox;
        b.triggers.fetch_add(1, Relaxed);
        let ev = TriggerEvent {
            kind,
            mono_ns,
            fri_seq,
            detail,
        };
        if let Some(p) = self.pending.as_mut() {
            if p.events.len() < MAX_LISTED_TRIGGERS {
                p.events.push(ev);
            } else {
                p.not_listed += 1;
            }
            return;
        }
        if let Some(last) = self.last_dump_at
            && mono_ns.saturating_sub(last) < self.cfg.min_interval.as_nanos() as u64
        {
            b.rate_limited.fetch_add(1, Relaxed);
            return;
        }
        self.last_dump_at = Some(mono_ns);
        self.pending = Some(Pending {
            at_mono_ns: mono_ns,
            events: vec![ev],
            not_listed: 0,
        });
    }

    /// Lateness of a fresh record against the previous fresh one, ns.
    fn lateness(prev: Option<&CycleRecord>, r: &CycleRecord) -> Option<i64> {
        let p = prev?;
        if !r.outcome.is_fresh() || matches!(r.outcome, Outcome::First | Outcome::Restart) {
            return None;
        }
        let period_ns = (f64::from(p.period_s) * 1e9) as i64;
        let expected = p.recv_mono_ns as i64 + (i64::from(r.missing) + 1) * period_ns;
        Some(r.recv_mono_ns as i64 - expected)
    }

    fn on_cycle(&mut self, r: CycleRecord) {
        if r.dropped_before > 0 {
            self.telemetry
                .blackbox
                .ring_drops
                .fetch_add(u64::from(r.dropped_before), Relaxed);
        }
        if r.recv_realtime_ns != 0 {
            self.rt_offset_ns = r.recv_realtime_ns as i64 - r.recv_mono_ns as i64;
        }
        let t = r.recv_mono_ns;
        match r.outcome {
            Outcome::Rejected => {
                let why = r.reject.map_or("unknown", RejectReason::as_str);
                self.trigger(TriggerKind::Rejected, t, 0, format!("rejected: {why}"));
            }
            Outcome::OtherSource => {
                self.trigger(
                    TriggerKind::OtherSource,
                    t,
                    0,
                    "datagram from another source".into(),
                );
            }
            Outcome::Lost => {
                self.trigger(
                    TriggerKind::Lost,
                    t,
                    r.fri_seq,
                    "watchdog: controller lost".into(),
                );
            }
            _ => {}
        }
        if r.outcome.is_fresh() {
            if r.outcome == Outcome::Gap {
                self.trigger(
                    TriggerKind::Gap,
                    t,
                    r.fri_seq,
                    format!("{} missing before seq {}", r.missing, r.fri_seq),
                );
            }
            if r.flags & flags::FALLBACK_TO_MON != 0 {
                self.trigger(TriggerKind::Fallback, t, r.fri_seq, "CMD -> MON".into());
            }
            if let Some(p) = self.last_fresh
                && r.outcome != Outcome::Restart
                && p.quality != u8::MAX
                && r.quality < p.quality
            {
                self.trigger(
                    TriggerKind::QualityDrop,
                    t,
                    r.fri_seq,
                    format!("{} -> {}", quality_name(p.quality), quality_name(r.quality)),
                );
            }
            if r.reply_mono_ns != 0 {
                let lat = r.reply_mono_ns.saturating_sub(r.recv_mono_ns);
                if lat > u64::from(self.cfg.late_reply_us) * 1000 {
                    self.trigger(
                        TriggerKind::LateReply,
                        t,
                        r.fri_seq,
                        format!("reply {} us after receive", lat / 1000),
                    );
                }
            }
            if let Some(late) = Self::lateness(self.last_fresh.as_ref(), &r)
                && late > i64::from(self.cfg.late_cycle_us) * 1000
            {
                self.trigger(
                    TriggerKind::LateCycle,
                    t,
                    r.fri_seq,
                    format!("arrived {} us late", late / 1000),
                );
            }
            self.last_fresh = Some(r);
        }
        if self.cycles.len() == self.slots {
            self.cycles.pop_front();
        }
        self.cycles.push_back(r);
    }

    fn on_decision(&mut self, d: DecisionRecord) {
        if d.dropped_before > 0 {
            self.telemetry
                .blackbox
                .decision_ring_drops
                .fetch_add(u64::from(d.dropped_before), Relaxed);
        }
        let unknown = d.valid && d.unknown;
        if unknown && !self.last_unknown {
            self.trigger(
                TriggerKind::Unknown,
                d.recv_mono_ns,
                d.fri_seq,
                format!("unknown contact (novelty {:.1})", d.novelty),
            );
        }
        self.last_unknown = unknown;
        if self.decisions.len() == self.slots {
            self.decisions.pop_front();
        }
        self.decisions.push_back(d);
    }

    /// Drains both rings and the request counter; returns how many records it took.
    pub fn drain(&mut self) -> usize {
        let mut n = 0;
        // Decisions first: they trail the cycles, so a dump written below has them all.
        while let Some(Ok(d)) = self.decisions_rx.as_mut().map(rtrb::Consumer::pop) {
            self.on_decision(d);
            n += 1;
        }
        while let Ok(r) = self.rx.pop() {
            // A record past the pending dump's window writes the dump first, so the history
            // (sized for exactly the window) still holds its oldest records.
            self.poll_dump(r.recv_mono_ns, false);
            self.on_cycle(r);
            n += 1;
        }
        let req = self.requests.load(Relaxed);
        if req != self.requests_seen {
            let k = req.wrapping_sub(self.requests_seen);
            self.requests_seen = req;
            let seq = self.last_fresh.map_or(0, |r| r.fri_seq);
            self.trigger(
                TriggerKind::Request,
                clock::mono_ns(),
                seq,
                format!("{k} request(s): SIGUSR1 or request_dump"),
            );
        }
        n
    }

    /// Writes the pending dump if its `post` seconds are over (or `force`).
    pub fn poll_dump(&mut self, now_mono_ns: u64, force: bool) {
        let due = self
            .pending
            .as_ref()
            .is_some_and(|p| force || now_mono_ns > p.at_mono_ns + self.cfg.post.as_nanos() as u64);
        if !due {
            return;
        }
        let Some(p) = self.pending.take() else {
            return;
        };
        let b = &self.telemetry.blackbox;
        match self.check_cap() {
            Ok(true) => {}
            Ok(false) => {
                b.disk_cap.fetch_add(1, Relaxed);
                tracing::warn!(
                    dir = %self.cfg.dir.display(),
                    "flight recorder: dump not written, the directory is at blackbox.max_dumps / max_bytes"
                );
                return;
            }
            Err(e) => {
                b.write_errors.fetch_add(1, Relaxed);
                tracing::warn!(error = %e, "flight recorder: dump not written");
                return;
            }
        }
        match self.write_dump(&p) {
            Ok((path, bytes)) => {
                b.dumps_written.fetch_add(1, Relaxed);
                b.bytes_written.fetch_add(bytes, Relaxed);
                tracing::info!(file = %path.display(), trigger = p.events[0].kind.as_str(), "flight recorder: dump written");
                self.written.push(path);
            }
            Err(e) => {
                b.write_errors.fetch_add(1, Relaxed);
                tracing::warn!(error = %e, "flight recorder: dump not written");
            }
        }
    }

    /// `Ok(false)` when the directory is full by the caps.
    fn check_cap(&self) -> Result<bool, RecordingError> {
        let dir = &self.cfg.dir;
        let entries = match std::fs::read_dir(dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(true),
            Err(e) => return Err(io_err(dir, "list", e)),
        };
        let (mut n, mut bytes) = (0u64, 0u64);
        for e in entries.flatten() {
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.starts_with("blackbox-") && name.ends_with(".mcap") {
                n += 1;
                bytes += e.metadata().map_or(0, |m| m.len());
            }
        }
        Ok(n < u64::from(self.cfg.max_dumps) && bytes < self.cfg.max_bytes)
    }

    fn to_log_ns(&self, mono_ns: u64) -> u64 {
        (mono_ns as i64).saturating_add(self.rt_offset_ns).max(0) as u64
    }

    fn write_dump(&self, p: &Pending) -> Result<(PathBuf, u64), RecordingError> {
        let dir = &self.cfg.dir;
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, "create", e))?;
        let first = &p.events[0];
        let stamp = utc_stamp(self.to_log_ns(first.mono_ns));
        let mut path = dir.join(format!("blackbox-{stamp}-{}.mcap", first.kind.as_str()));
        let mut k = 1;
        while path.exists() {
            path = dir.join(format!("blackbox-{stamp}-{}-{k}.mcap", first.kind.as_str()));
            k += 1;
        }
        let from = p
            .at_mono_ns
            .saturating_sub(self.cfg.history.as_nanos() as u64);
        let to = p.at_mono_ns + self.cfg.post.as_nanos() as u64;
        let in_window = |t: u64| t >= from && t <= to;
        let r = self.write_file(&path, p, from, to, &in_window);
        match r {
            Ok(()) => {
                let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
                Ok((path, bytes))
            }
            Err(e) => {
                // Best effort: leave no half dump behind (a full disk must not fill further).
                let _ = std::fs::remove_file(contactd_recording::mcap::partial_path(&path));
                Err(e)
            }
        }
    }

    fn write_file(
        &self,
        path: &Path,
        p: &Pending,
        from: u64,
        to: u64,
        in_window: &dyn Fn(u64) -> bool,
    ) -> Result<(), RecordingError> {
        let mut w = SessionWriter::create(
            path,
            WriterOptions {
                phase_names: self.phases.clone(),
                ..WriterOptions::default()
            },
        )?;
        let cycles: Vec<&CycleRecord> = self
            .cycles
            .iter()
            .filter(|r| in_window(r.recv_mono_ns))
            .collect();
        let decisions: Vec<&DecisionRecord> = self
            .decisions
            .iter()
            .filter(|d| in_window(d.recv_mono_ns))
            .collect();
        let mut meta = BTreeMap::new();
        let first = &p.events[0];
        let kinds: Vec<&str> = p.events.iter().map(|e| e.kind.as_str()).collect();
        let mut put = |k: &str, v: String| {
            meta.insert(k.to_owned(), v);
        };
        put("contactd_version", env!("CARGO_PKG_VERSION").to_owned());
        put("trigger", first.kind.as_str().to_owned());
        put("trigger_mono_ns", first.mono_ns.to_string());
        put(
            "trigger_realtime_ns",
            self.to_log_ns(first.mono_ns).to_string(),
        );
        put("triggers", kinds.join(","));
        put("triggers_not_listed", p.not_listed.to_string());
        put("window_from_mono_ns", from.to_string());
        put("window_to_mono_ns", to.to_string());
        put("history_s", self.cfg.history.as_secs_f64().to_string());
        put("post_s", self.cfg.post.as_secs_f64().to_string());
        put("late_reply_us", self.cfg.late_reply_us.to_string());
        put("late_cycle_us", self.cfg.late_cycle_us.to_string());
        put("cycles", cycles.len().to_string());
        put("decisions", decisions.len().to_string());
        put(
            "cycles_dropped",
            cycles
                .iter()
                .map(|r| u64::from(r.dropped_before))
                .sum::<u64>()
                .to_string(),
        );
        put("phase_names", self.phases.join(","));
        w.metadata(METADATA, &meta)?;

        for (i, e) in p.events.iter().enumerate() {
            let m = TriggerMsg {
                kind: e.kind.as_str().to_owned(),
                mono_ns: e.mono_ns,
                fri_seq: e.fri_seq,
                first: i == 0,
                detail: e.detail.clone(),
            };
            let json = serde_json::to_vec(&m).unwrap_or_default();
            w.write_json(
                TOPIC_TRIGGER,
                "contactd.BlackboxTrigger",
                TRIGGER_SCHEMA,
                self.to_log_ns(e.mono_ns),
                &json,
            )?;
        }
        // Lateness needs the previous fresh record, possibly just before the window.
        let mut prev: Option<CycleRecord> = None;
        for r in self.cycles.iter().filter(|r| r.recv_mono_ns < from).rev() {
            if r.outcome.is_fresh() {
                prev = Some(*r);
                break;
            }
        }
        let mut buf = Vec::with_capacity(512);
        let mut di = 0;
        for r in &cycles {
            // Decisions go in receive order between the cycles (a reader sees one timeline).
            while di < decisions.len() && decisions[di].recv_mono_ns < r.recv_mono_ns {
                self.write_decision(&mut w, decisions[di], &mut buf)?;
                di += 1;
            }
            let m = CycleMsg::of(r, Self::lateness(prev.as_ref(), r));
            if r.outcome.is_fresh() {
                prev = Some(**r);
            }
            buf.clear();
            let _ = serde_json::to_writer(&mut buf, &m);
            let log = if r.recv_realtime_ns != 0 {
                r.recv_realtime_ns
            } else {
                self.to_log_ns(r.recv_mono_ns)
            };
            w.write_json(
                TOPIC_CYCLE,
                "contactd.BlackboxCycle",
                CYCLE_SCHEMA,
                log,
                &buf,
            )?;
        }
        for d in &decisions[di..] {
            self.write_decision(&mut w, d, &mut buf)?;
        }
        w.finish()?;
        Ok(())
    }

    fn write_decision(
        &self,
        w: &mut SessionWriter,
        d: &DecisionRecord,
        buf: &mut Vec<u8>,
    ) -> Result<(), RecordingError> {
        let m = DecisionMsg {
            mono_ns: d.recv_mono_ns,
            seq: d.seq,
            fri_seq: d.fri_seq,
            valid: d.valid,
            unknown: d.unknown,
            phase_index: d.decision,
            phase: self
                .phases
                .get(usize::from(d.decision))
                .cloned()
                .unwrap_or_default(),
            phase_filtered_index: d.decision_filtered,
            margin: finite(d.margin),
            margin_filtered: finite(d.margin_filtered),
            confidence: finite(d.confidence),
            novelty: finite(d.novelty),
            flags: d.flags,
            dropped_before: d.dropped_before,
        };
        buf.clear();
        let _ = serde_json::to_writer(&mut *buf, &m);
        w.write_json(
            TOPIC_DECISION,
            "contactd.BlackboxDecision",
            DECISION_SCHEMA,
            self.to_log_ns(d.recv_mono_ns),
            buf,
        )
    }

    /// Runs until the FRI side has hung up and the ring is empty; a dump still being collected
    /// then is written with what it has.
    pub fn run(mut self) -> BlackboxOutcome {
        self.telemetry.blackbox_enabled.store(true, Relaxed);
        lower_own_priority();
        loop {
            let n = self.drain();
            self.poll_dump(clock::mono_ns(), false);
            if n == 0 {
                if self.rx.is_abandoned() && self.rx.is_empty() {
                    break;
                }
                std::thread::park_timeout(PARK);
            }
        }
        self.drain();
        self.poll_dump(clock::mono_ns(), true);
        BlackboxOutcome {
            dumps: std::mem::take(&mut self.written),
        }
    }
}

/// Nice +10 for the calling thread only (Linux nice values are per thread): writing a dump
/// (tens of ms of JSON and zstd) must never take a core from the FRI thread when it runs
/// without SCHED_FIFO. Best effort: a failure leaves the default priority.
#[allow(unsafe_code)]
fn lower_own_priority() {
    // SAFETY: `nice` takes a plain integer and touches only the calling thread's priority.
    let _ = unsafe { libc::nice(10) };
}

/// The FRI wire codes of a quality, for records built in tests.
pub fn quality_code(q: FriQuality) -> u8 {
    q.to_wire() as u8
}

/// The FRI wire code of a state.
pub fn state_code(s: FriState) -> u8 {
    s.to_wire() as u8
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::REJECT_SLOTS;

    const T: u64 = 1_000_000; // 1 ms period

    fn fresh(seq: u16, at: u64, q: FriQuality, s: FriState) -> CycleRecord {
        CycleRecord {
            outcome: Outcome::Next,
            fri_seq: seq,
            fri_timestamp: seq as f32 * 0.001,
            reply_mono_ns: at + 20_000,
            state: state_code(s),
            quality: quality_code(q),
            period_s: 0.001,
            ..CycleRecord::unparsed(Outcome::Next, at, 1_700_000_000_000_000_000 + at)
        }
    }

    struct Rig {
        tx: rtrb::Producer<CycleRecord>,
        dtx: rtrb::Producer<DecisionRecord>,
        l: BlackboxLoop,
        t: Arc<Telemetry>,
        req: Arc<AtomicU64>,
        _dir: tempfile::TempDir,
    }

    fn rig(edit: impl FnOnce(&mut BlackboxConfig)) -> Rig {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = BlackboxConfig {
            dir: dir.path().join("bb"),
            history: Duration::from_millis(500),
            post: Duration::from_millis(100),
            min_interval: Duration::ZERO,
            ..BlackboxConfig::default()
        };
        edit(&mut cfg);
        let (tx, rx) = rtrb::RingBuffer::new(4096);
        let (dtx, drx) = rtrb::RingBuffer::new(4096);
        let t = Arc::new(Telemetry::new([""; REJECT_SLOTS], true, false));
        let req = Arc::new(AtomicU64::new(0));
        let l = BlackboxLoop::new(
            rx,
            Some(drx),
            cfg,
            vec!["a".into(), "b".into()],
            Arc::clone(&t),
            Arc::clone(&req),
        );
        Rig {
            tx,
            dtx,
            l,
            t,
            req,
            _dir: dir,
        }
    }

    /// Feeds 1000 clean cycles (seq 0..1000, t = seq ms), then `bad` at seq 1000, then 300
    /// clean ones; returns the dumps written.
    fn one_incident(r: &mut Rig, bad: impl FnOnce(&mut CycleRecord)) -> Vec<PathBuf> {
        let q = FriQuality::Perfect;
        for s in 0..1000u16 {
            r.tx.push(fresh(s, u64::from(s) * T, q, FriState::Cmd))
                .unwrap();
            r.dtx
                .push(DecisionRecord {
                    seq: u64::from(s) + 1,
                    fri_seq: s,
                    recv_mono_ns: u64::from(s) * T,
                    valid: true,
                    decision: 1,
                    margin: 2.5,
                    ..DecisionRecord::default()
                })
                .unwrap();
        }
        r.l.drain();
        let mut rec = fresh(1000, 1000 * T, q, FriState::Cmd);
        bad(&mut rec);
        r.tx.push(rec).unwrap();
        r.l.drain();
        for s in 1001..1300u16 {
            r.tx.push(fresh(s, u64::from(s) * T, q, FriState::Cmd))
                .unwrap();
        }
        r.l.drain();
        r.l.poll_dump(1300 * T, false);
        std::mem::take(&mut r.l.written)
    }

    fn kinds(d: &Dump) -> Vec<String> {
        d.triggers.iter().map(|t| t.kind.clone()).collect()
    }

    #[test]
    fn every_record_trigger_fires_and_the_dump_holds_the_window() {
        type Edit = fn(&mut CycleRecord);
        let cases: [(&str, Edit); 8] = [
            ("gap", |r| {
                r.outcome = Outcome::Gap;
                r.missing = 3;
            }),
            ("rejected", |r| {
                *r = CycleRecord::unparsed(Outcome::Rejected, r.recv_mono_ns, r.recv_realtime_ns);
                r.reject = Some(RejectReason::TooShort);
            }),
            ("other_source", |r| {
                *r =
                    CycleRecord::unparsed(Outcome::OtherSource, r.recv_mono_ns, r.recv_realtime_ns);
            }),
            ("lost", |r| {
                *r = CycleRecord::unparsed(Outcome::Lost, r.recv_mono_ns, r.recv_realtime_ns);
            }),
            ("quality_drop", |r| r.quality = quality_code(FriQuality::Ok)),
            ("fallback", |r| {
                r.flags = flags::FALLBACK_TO_MON;
                r.state = state_code(FriState::Mon);
            }),
            ("late_reply", |r| {
                r.reply_mono_ns = r.recv_mono_ns + 2_000_000
            }),
            ("late_cycle", |r| {
                r.recv_mono_ns += 50 * T;
                r.reply_mono_ns += 50 * T;
            }),
        ];
        for (name, edit) in cases {
            let mut r = rig(|_| {});
            let dumps = one_incident(&mut r, edit);
            assert_eq!(dumps.len(), 1, "{name}");
            let p = &dumps[0];
            assert!(
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .ends_with(&format!("-{name}.mcap")),
                "{}",
                p.display()
            );
            let d = read_dump(p).unwrap();
            assert_eq!(kinds(&d)[0], name);
            assert!(d.triggers[0].first);
            assert_eq!(d.meta["trigger"], name);
            // 500 ms before and 100 ms after the trigger at t = 1000 ms, both ends included.
            let seqs: Vec<u16> = d.cycles.iter().map(|c| c.fri_seq).collect();
            // (late_cycle: the record arrived 50 ms late, so the window is 50 ms later.)
            let shift = if name == "late_cycle" { 50 } else { 0 };
            assert_eq!(seqs[0], 500 + shift, "{name}");
            assert_eq!(*seqs.last().unwrap(), 1100 + shift, "{name}");
            assert_eq!(d.meta["cycles"], d.cycles.len().to_string());
            // Decisions of the same window, joined by receive time.
            assert_eq!(d.decisions.len(), 500 - usize::from(shift), "{name}");
            assert_eq!(d.decisions[0].fri_seq, 500 + shift);
            assert_eq!(d.decisions[0].phase, "b");
            assert_eq!(d.decisions[0].margin, Some(2.5));
            let at = d.cycles.iter().find(|c| c.mono_ns == d.triggers[0].mono_ns);
            assert!(
                at.is_some(),
                "{name}: the trigger's own record is in the dump"
            );
            assert_eq!(r.t.blackbox.dumps_written.load(Relaxed), 1);
        }
    }

    #[test]
    fn unknown_and_request_fire_and_triggers_merge() {
        let mut r = rig(|_| {});
        for s in 0..100u16 {
            r.tx.push(fresh(
                s,
                u64::from(s) * T,
                FriQuality::Perfect,
                FriState::Mon,
            ))
            .unwrap();
        }
        r.dtx
            .push(DecisionRecord {
                recv_mono_ns: 50 * T,
                fri_seq: 50,
                valid: true,
                unknown: true,
                ..DecisionRecord::default()
            })
            .unwrap();
        r.l.drain();
        r.req.fetch_add(1, Relaxed);
        r.l.drain();
        r.l.poll_dump(u64::MAX / 2, false);
        let d = read_dump(&r.l.written[0]).unwrap();
        assert_eq!(kinds(&d)[..2], ["unknown".to_owned(), "request".to_owned()]);
        assert!(d.meta["triggers"].starts_with("unknown,request"));
    }

    #[test]
    fn rate_limit_cap_and_write_errors_are_counted() {
        // Rate limit: the second incident 1.3 s later is inside min_interval.
        let mut r = rig(|c| c.min_interval = Duration::from_secs(10));
        one_incident(&mut r, |x| x.quality = 0);
        let mut rec = fresh(1300, 1300 * T, FriQuality::Perfect, FriState::Cmd);
        rec.outcome = Outcome::Gap;
        rec.missing = 1;
        r.tx.push(rec).unwrap();
        r.l.drain();
        r.l.poll_dump(u64::MAX / 2, true);
        let b = &r.t.blackbox;
        assert_eq!(b.dumps_written.load(Relaxed), 1);
        assert_eq!(b.rate_limited.load(Relaxed), 1);

        // Cap: the directory already holds max_dumps files.
        let mut r = rig(|c| c.max_dumps = 1);
        std::fs::create_dir_all(&r.l.cfg.dir).unwrap();
        contactd_recording::write_atomic(&r.l.cfg.dir.join("blackbox-old.mcap"), b"x").unwrap();
        assert!(one_incident(&mut r, |x| x.quality = 0).is_empty());
        assert_eq!(r.t.blackbox.disk_cap.load(Relaxed), 1);

        // Write error: the directory is a file.
        let mut r = rig(|_| {});
        contactd_recording::write_atomic(&r.l.cfg.dir, b"not a directory").unwrap();
        assert!(one_incident(&mut r, |x| x.quality = 0).is_empty());
        assert_eq!(r.t.blackbox.write_errors.load(Relaxed), 1);
        assert_eq!(r.t.blackbox.dumps_written.load(Relaxed), 0);
    }

    #[test]
    fn record_sizes_bound_the_memory() {
        // docs/blackbox.md states the memory bound from these.
        assert_eq!(std::mem::size_of::<CycleRecord>(), 80);
        assert_eq!(std::mem::size_of::<DecisionRecord>(), 48);
    }

    #[test]
    fn disabled_triggers_do_not_fire_and_drops_are_counted() {
        let mut r = rig(|c| c.triggers = TriggerKind::Gap.bit());
        let mut x = fresh(1, T, FriQuality::Perfect, FriState::Mon);
        x.outcome = Outcome::Rejected;
        x.dropped_before = 7;
        r.tx.push(x).unwrap();
        r.l.drain();
        assert_eq!(r.t.blackbox.triggers.load(Relaxed), 0);
        assert_eq!(r.t.blackbox.ring_drops.load(Relaxed), 7);
        assert!(r.l.pending.is_none());
    }
}
