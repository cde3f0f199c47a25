//! What a run of the emulator found out, serialisable to JSON (`--json report.json`).

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::config::{KrcState, QualityLevel};
use crate::faults::FaultCounts;

/// A protocol violation by the remote, as the KRC sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViolationKind {
    /// Reply not exactly 376 bytes.
    WrongSize,
    /// `datagramId` ≠ 0x1005.
    WrongId,
    /// `packetSize` ≠ 376.
    WrongPacketSize,
    /// A NaN or infinite float in the reply.
    NonFinite,
    /// `reflSeqCount` matches no measurement of the window.
    UnknownRefl,
    /// A second reply to the same measurement.
    DuplicateReply,
    /// The reply came after the next measurement had left.
    LateReply,
    /// In MON the reply did not mirror `cmdJntPos + cmdJntPosFriOffset` (or, with the CARTPOS
    /// flag, `cmdCartPos`) within the tolerance.
    NotMirrored,
    /// `cmdFlags` changed while in CMD.
    FlagsChangedInCmd,
    /// At `friStart`, flags the active controller does not support.
    FlagsUnsupported,
    /// A reply to a measurement the emulator corrupted, truncated or sent with a wrong id
    /// (a correct remote rejects those unanswered).
    AnsweredInvalid,
    /// A reply sent to the foreign source (a copy of a measurement from another address).
    AnsweredForeign,
    /// In CMD, a reply that commands every joint to 0 rad (`JNT_POS` set, `jntPos` all zero)
    /// while the KRC's setpoint is elsewhere: what a remote that zeroes its buffer sends.
    UnsafeCommand,
}

impl ViolationKind {
    /// Every kind, in report order.
    pub const ALL: [ViolationKind; 13] = [
        ViolationKind::WrongSize,
        ViolationKind::WrongId,
        ViolationKind::WrongPacketSize,
        ViolationKind::NonFinite,
        ViolationKind::UnknownRefl,
        ViolationKind::DuplicateReply,
        ViolationKind::LateReply,
        ViolationKind::NotMirrored,
        ViolationKind::FlagsChangedInCmd,
        ViolationKind::FlagsUnsupported,
        ViolationKind::AnsweredInvalid,
        ViolationKind::AnsweredForeign,
        ViolationKind::UnsafeCommand,
    ];

    /// The kind's name in reports (`snake_case`, as in the JSON).
    pub const fn as_str(self) -> &'static str {
        match self {
            ViolationKind::WrongSize => "wrong_size",
            ViolationKind::WrongId => "wrong_id",
            ViolationKind::WrongPacketSize => "wrong_packet_size",
            ViolationKind::NonFinite => "non_finite",
            ViolationKind::UnknownRefl => "unknown_refl",
            ViolationKind::DuplicateReply => "duplicate_reply",
            ViolationKind::LateReply => "late_reply",
            ViolationKind::NotMirrored => "not_mirrored",
            ViolationKind::FlagsChangedInCmd => "flags_changed_in_cmd",
            ViolationKind::FlagsUnsupported => "flags_unsupported",
            ViolationKind::AnsweredInvalid => "answered_invalid",
            ViolationKind::AnsweredForeign => "answered_foreign",
            ViolationKind::UnsafeCommand => "unsafe_command",
        }
    }
}

/// Violations counted by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Violations {
    /// See [`ViolationKind::WrongSize`].
    pub wrong_size: u64,
    /// See [`ViolationKind::WrongId`].
    pub wrong_id: u64,
    /// See [`ViolationKind::WrongPacketSize`].
    pub wrong_packet_size: u64,
    /// See [`ViolationKind::NonFinite`].
    pub non_finite: u64,
    /// See [`ViolationKind::UnknownRefl`].
    pub unknown_refl: u64,
    /// See [`ViolationKind::DuplicateReply`].
    pub duplicate_reply: u64,
    /// See [`ViolationKind::LateReply`].
    pub late_reply: u64,
    /// See [`ViolationKind::NotMirrored`].
    pub not_mirrored: u64,
    /// See [`ViolationKind::FlagsChangedInCmd`].
    pub flags_changed_in_cmd: u64,
    /// See [`ViolationKind::FlagsUnsupported`].
    pub flags_unsupported: u64,
    /// See [`ViolationKind::AnsweredInvalid`].
    #[serde(default)]
    pub answered_invalid: u64,
    /// See [`ViolationKind::AnsweredForeign`].
    #[serde(default)]
    pub answered_foreign: u64,
    /// See [`ViolationKind::UnsafeCommand`].
    #[serde(default)]
    pub unsafe_command: u64,
}

impl Violations {
    /// The counter of one kind.
    pub fn get(&self, kind: ViolationKind) -> u64 {
        match kind {
            ViolationKind::WrongSize => self.wrong_size,
            ViolationKind::WrongId => self.wrong_id,
            ViolationKind::WrongPacketSize => self.wrong_packet_size,
            ViolationKind::NonFinite => self.non_finite,
            ViolationKind::UnknownRefl => self.unknown_refl,
            ViolationKind::DuplicateReply => self.duplicate_reply,
            ViolationKind::LateReply => self.late_reply,
            ViolationKind::NotMirrored => self.not_mirrored,
            ViolationKind::FlagsChangedInCmd => self.flags_changed_in_cmd,
            ViolationKind::FlagsUnsupported => self.flags_unsupported,
            ViolationKind::AnsweredInvalid => self.answered_invalid,
            ViolationKind::AnsweredForeign => self.answered_foreign,
            ViolationKind::UnsafeCommand => self.unsafe_command,
        }
    }

    pub(crate) fn bump(&mut self, kind: ViolationKind) {
        let c = match kind {
            ViolationKind::WrongSize => &mut self.wrong_size,
            ViolationKind::WrongId => &mut self.wrong_id,
            ViolationKind::WrongPacketSize => &mut self.wrong_packet_size,
            ViolationKind::NonFinite => &mut self.non_finite,
            ViolationKind::UnknownRefl => &mut self.unknown_refl,
            ViolationKind::DuplicateReply => &mut self.duplicate_reply,
            ViolationKind::LateReply => &mut self.late_reply,
            ViolationKind::NotMirrored => &mut self.not_mirrored,
            ViolationKind::FlagsChangedInCmd => &mut self.flags_changed_in_cmd,
            ViolationKind::FlagsUnsupported => &mut self.flags_unsupported,
            ViolationKind::AnsweredInvalid => &mut self.answered_invalid,
            ViolationKind::AnsweredForeign => &mut self.answered_foreign,
            ViolationKind::UnsafeCommand => &mut self.unsafe_command,
        };
        *c += 1;
    }

    /// Sum over all kinds.
    pub fn total(&self) -> u64 {
        ViolationKind::ALL.iter().map(|k| self.get(*k)).sum()
    }
}

/// Percentiles of a latency histogram, in µs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Number of values.
    pub count: u64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Maximum.
    pub max: f64,
}

impl Percentiles {
    /// From a histogram of nanoseconds.
    pub fn from_ns(h: &Histogram<u64>) -> Percentiles {
        if h.is_empty() {
            return Percentiles::default();
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Percentiles {
            count: h.len(),
            mean: h.mean() / 1e3,
            p50: us(h.value_at_quantile(0.5)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        }
    }
}

/// A histogram of nanoseconds with fixed bounds (1 ns .. 100 s, 3 digits): recording never
/// allocates.
pub fn ns_histogram() -> Histogram<u64> {
    // Constant, valid bounds (low >= 1, high >= 2 low, sigfig <= 5): this cannot fail.
    #[allow(clippy::expect_used)]
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("constant histogram bounds are valid")
}

/// Why the state changed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TransitionReason {
    /// `friOpen`.
    FriOpen,
    /// `friStart`.
    FriStart,
    /// `friStop`.
    FriStop,
    /// `friClose`.
    FriClose,
    /// The KRC fell back to MON because the quality dropped.
    QualityFallback,
    /// The KRC fell back to MON because of a protocol violation.
    ViolationFallback,
    /// The script failed and closed the interface.
    ScriptAbort,
}

/// One state change.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Wall (or virtual) time since the emulator started, s.
    pub t_s: f64,
    /// KRC time (periods × T), s.
    pub krc_time_s: f64,
    /// Old state.
    pub from: KrcState,
    /// New state.
    pub to: KrcState,
    /// Why.
    pub reason: TransitionReason,
    /// Quality at that moment.
    pub quality: QualityLevel,
}

/// Time spent at each quality level while the interface was open, and the final level.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct QualityReport {
    /// Quality in the last measurement sent.
    pub final_level: Option<QualityLevel>,
    /// Seconds at PERFECT.
    pub perfect_s: f64,
    /// Seconds at OK.
    pub ok_s: f64,
    /// Seconds at BAD.
    pub bad_s: f64,
    /// Seconds at UNACCEPTABLE.
    pub unacceptable_s: f64,
    /// Level changes.
    pub changes: u64,
    /// Every level change in order (at most 10 000), with its time on both clocks: the
    /// timeline a remote's own view (its health records carry the controller's timestamp,
    /// `krc_time_s`) is compared against.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub timeline: Vec<QualityChange>,
}

/// One quality level change of the KRC's rating.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct QualityChange {
    /// Wall (or virtual) time since the emulator started, s.
    pub t_s: f64,
    /// KRC time (periods × T), s: the `intf.timestamp` of the first measurement that carries
    /// the new level.
    pub krc_time_s: f64,
    /// Old level.
    pub from: QualityLevel,
    /// New level.
    pub to: QualityLevel,
    /// The window's answer rate that decided it.
    pub answer_rate: f64,
    /// The window's mean round-trip time, s.
    pub latency_s: f64,
    /// The window's jitter (mean absolute deviation of the round-trip times), s.
    pub jitter_s: f64,
}

/// How the KRL program ended.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScriptReport {
    /// Steps in the program.
    pub steps: usize,
    /// Index of the step running (or `steps` when done).
    pub pc: usize,
    /// All steps ran.
    pub completed: bool,
    /// Why a step failed (and the script aborted), if one did.
    pub failed: Option<String>,
    /// `friStart` requests (handshake) refused, with the last reason.
    pub start_refusals: u64,
    /// Last refusal reason.
    pub last_refusal: Option<String>,
}

/// About the replayed run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// `meta.name`.
    pub name: String,
    /// Samples in the run.
    pub samples: usize,
    /// Datagram k carries sample k (rate matches), else resampled.
    pub exact: bool,
    /// The run's last sample was sent.
    pub reached_end: bool,
}

/// The full report.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// FRI period T, ms.
    pub period_ms: u32,
    /// Speed factor.
    pub speed: f64,
    /// Wall (or virtual) seconds from start to stop.
    pub duration_s: f64,
    /// Measurements the KRC produced (before fault injection).
    pub sent: u64,
    /// Replies matched to a measurement (in time or late).
    pub answered: u64,
    /// Replies matched before the next measurement left.
    pub answered_in_time: u64,
    /// Measurements judged (every one sent, once the run is over: the last one after the final
    /// wait for replies).
    #[serde(default)]
    pub judged: u64,
    /// `answered_in_time / judged`.
    pub answer_rate: f64,
    /// Replies received (any content), before return-path faults.
    pub replies_received: u64,
    /// Ticks skipped because the sender was more than a period late.
    pub overruns: u64,
    /// `send_to` failures (datagram not sent).
    pub send_errors: u64,
    /// Replies lost because the receiver ring was full.
    pub rx_dropped: u64,
    /// Round trip per matched reply, µs.
    pub rtt_us: Percentiles,
    /// Lateness of each send against its absolute deadline `start + k·T/speed`, µs.
    pub send_jitter_us: Percentiles,
    /// Interval between consecutive sends, µs.
    pub send_interval_us: Percentiles,
    /// Achieved send rate, Hz.
    pub achieved_rate_hz: f64,
    /// Quality levels.
    pub quality: QualityReport,
    /// State in the last tick.
    pub final_state: Option<KrcState>,
    /// Protocol violations by kind.
    pub violations: Violations,
    /// Injected faults by kind.
    pub faults: FaultCounts,
    /// Replies received on the foreign socket (a remote that answered a foreign datagram).
    pub foreign_answered: u64,
    /// SCHED_FIFO priority asked for the sender and receiver threads (`sched_fifo_priority`).
    #[serde(default)]
    pub sched_fifo_requested: Option<u8>,
    /// Why it was refused (the threads then ran SCHED_OTHER); the fix is `Refusal::fix`.
    #[serde(default)]
    pub sched_fifo_refused: Option<contactd_realtime::Refusal>,
    /// State changes in order (at most 10 000 kept).
    pub transitions: Vec<Transition>,
    /// The KRL program.
    pub script: ScriptReport,
    /// The run.
    pub run: RunReport,
    /// Last `$FRI_FRM_INT` seen from the remote.
    pub frm_int: [i32; 16],
    /// Last `$FRI_FRM_REA` seen from the remote.
    pub frm_real: [f32; 16],
}

impl Report {
    /// The KRC entered CMD at least once.
    pub fn entered_cmd(&self) -> bool {
        self.transitions.iter().any(|t| t.to == KrcState::Cmd)
    }

    /// A short human summary (several lines).
    pub fn summary(&self) -> String {
        let v = &self.violations;
        let f = &self.faults;
        let q = &self.quality;
        format!(
            "fri-emulator: T = {} ms, speed {}, {:.2} s, run {:?} ({} samples, {})\n\
             sent {} judged {} answered {} (in time {}), answer rate {:.4}, overruns {}, rate {:.1} Hz\n\
             rtt µs: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}\n\
             send jitter µs: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}\n\
             quality: final {} | perfect {:.2} s ok {:.2} s bad {:.2} s unacceptable {:.2} s ({} changes)\n\
             state: final {} | transitions: {}\n\
             violations: {} total (size {} id {} packetSize {} nonfinite {} refl {} dup {} late {} mirror {} flags-in-cmd {} flags-unsupported {} answered-invalid {} answered-foreign {} unsafe-command {})\n\
             faults: dropped {} dup {} reordered {} corrupt {} truncated {} wrong-id {} foreign {} delayed {} reply-dropped {} wrench-offset {} (expected rejections {})\n\
             script: {}",
            self.period_ms,
            self.speed,
            self.duration_s,
            self.run.name,
            self.run.samples,
            if self.run.exact { "exact" } else { "resampled" },
            self.sent,
            self.judged,
            self.answered,
            self.answered_in_time,
            self.answer_rate,
            self.overruns,
            self.achieved_rate_hz,
            self.rtt_us.p50,
            self.rtt_us.p99,
            self.rtt_us.p999,
            self.rtt_us.max,
            self.send_jitter_us.p50,
            self.send_jitter_us.p99,
            self.send_jitter_us.p999,
            self.send_jitter_us.max,
            q.final_level.map_or("-", QualityLevel::name),
            q.perfect_s,
            q.ok_s,
            q.bad_s,
            q.unacceptable_s,
            q.changes,
            self.final_state.map_or("-", KrcState::name),
            self.transitions
                .iter()
                .map(|t| format!(
                    "{}→{} ({:?}) @{:.2}s",
                    t.from.name(),
                    t.to.name(),
                    t.reason,
                    t.t_s
                ))
                .collect::<Vec<_>>()
                .join(", "),
            v.total(),
            v.wrong_size,
            v.wrong_id,
            v.wrong_packet_size,
            v.non_finite,
            v.unknown_refl,
            v.duplicate_reply,
            v.late_reply,
            v.not_mirrored,
            v.flags_changed_in_cmd,
            v.flags_unsupported,
            v.answered_invalid,
            v.answered_foreign,
            v.unsafe_command,
            f.dropped,
            f.duplicated,
            f.reordered,
            f.corrupted(),
            f.truncated,
            f.wrong_id,
            f.foreign,
            f.delayed,
            f.reply_dropped,
            f.wrench_offset,
            f.expected_rejections(),
            match (&self.script.failed, self.script.completed) {
                (Some(e), _) => format!("FAILED: {e}"),
                (None, true) => "completed".to_owned(),
                (None, false) => format!(
                    "stopped at step {} of {}",
                    self.script.pc, self.script.steps
                ),
            }
        )
    }
}
