//! The link-health record (kind `0x12`, `docs/subscriber-protocol.md` §7c): how the FRI link
//! to the controller is doing, once a second and whenever the daemon's warning level rises.
//!
//! Contracts:
//! - Sent only to leases whose SUBSCRIBE set [`crate::protocol::subscribe_options::HEALTH`]
//!   (binary leases get the fixed [`HEALTH_LEN`]-byte layout, JSON leases an object with
//!   `"type":"health"`), so a client that never asks never sees it.
//! - Sans-IO like [`crate::protocol`]: parse takes any bytes and returns a typed error, emit
//!   writes every byte of a caller's buffer and never allocates.
//! - The same JSON form is the `"health"` key of the daemon's status reply.

use core::fmt;

use crate::protocol::{Kind, MAGIC, Packet, ParseError, VERSION, le_u32, le_u64};

/// Size of every binary HEALTH datagram.
pub const HEALTH_LEN: usize = 128;

/// The state / quality byte meaning "no measurement yet".
pub const NONE_CODE: u8 = 0xFF;

/// Byte offsets of the HEALTH body (the 8-byte prefix comes first).
mod off {
    pub(super) const SEQ: usize = 8;
    pub(super) const REALTIME_NS: usize = 16;
    pub(super) const WINDOW_S: usize = 24;
    pub(super) const LEVEL: usize = 28;
    pub(super) const TRIGGER: usize = 29;
    pub(super) const FRI_STATE: usize = 30;
    pub(super) const FRI_QUALITY: usize = 31;
    pub(super) const REASONS: usize = 32;
    pub(super) const PERIOD_S: usize = 36;
    pub(super) const FRI_TIMESTAMP: usize = 40;
    pub(super) const ACCEPTED: usize = 44;
    pub(super) const REPLIED: usize = 48;
    pub(super) const MISSING: usize = 52;
    pub(super) const ANSWER_RATE: usize = 56;
    pub(super) const REPLY_P50: usize = 60;
    pub(super) const REPLY_P99: usize = 64;
    pub(super) const REPLY_P999: usize = 68;
    pub(super) const REPLY_MAX: usize = 72;
    pub(super) const CTRL_ANSWER_RATE: usize = 76;
    pub(super) const CTRL_LATENCY: usize = 80;
    pub(super) const CTRL_JITTER: usize = 84;
    pub(super) const CTRL_MISS_RATE: usize = 88;
    pub(super) const CTRL_MISS_COUNTER: usize = 92;
    pub(super) const TREND_WINDOW_S: usize = 96;
    pub(super) const TREND_REPLY_P99: usize = 100;
    pub(super) const TREND_JITTER: usize = 104;
    pub(super) const TREND_LATENCY: usize = 108;
    pub(super) const TREND_ANSWER_RATE: usize = 112;
    pub(super) const JITTER_ETA_S: usize = 116;
    pub(super) const RESERVED: core::ops::Range<usize> = 120..128;
}
const _: () = assert!(off::RESERVED.end == HEALTH_LEN);

/// Why the level is what it is (the `reasons` word, offset 32).
pub mod reasons {
    /// The daemon's reply time (receive → reply sent), p99 over the window, is above
    /// `reply_p99_fraction` (default 50 %) of the period.
    pub const REPLY_TIME_HIGH: u32 = 1;
    /// The controller's reported jitter is at or above `warn_fraction` (default 50 %) of the
    /// KRC's PERFECT jitter limit.
    pub const JITTER_HIGH: u32 = 2;
    /// The controller's jitter is rising fast enough to reach the PERFECT limit within
    /// `eta_horizon_s` (default 10 s).
    pub const JITTER_RISING: u32 = 4;
    /// The controller's reported latency is at or above `warn_fraction` of its PERFECT limit.
    pub const LATENCY_HIGH: u32 = 8;
    /// Replies fell short: the daemon answered fewer measurements than it accepted in the
    /// window, or the controller reports an answer rate below `warn_answer_rate` (0.995).
    pub const ANSWER_RATE_LOW: u32 = 16;
    /// Measurements were lost in transit in the window (sequence gaps).
    pub const MEASUREMENTS_MISSING: u32 = 32;
    /// The controller rates the link below PERFECT.
    pub const QUALITY_DROPPED: u32 = 64;
    /// No fresh measurement in the window (no controller, or it went silent).
    pub const NO_CONTROLLER: u32 = 128;

    /// Bit → snake_case name, in bit order.
    pub const NAMES: [(u32, &str); 8] = [
        (REPLY_TIME_HIGH, "reply_time_high"),
        (JITTER_HIGH, "jitter_high"),
        (JITTER_RISING, "jitter_rising"),
        (LATENCY_HIGH, "latency_high"),
        (ANSWER_RATE_LOW, "answer_rate_low"),
        (MEASUREMENTS_MISSING, "measurements_missing"),
        (QUALITY_DROPPED, "quality_dropped"),
        (NO_CONTROLLER, "no_controller"),
    ];

    /// Names of the set bits (unknown bits are skipped).
    pub fn names(bits: u32) -> impl Iterator<Item = &'static str> {
        NAMES
            .iter()
            .filter(move |(b, _)| bits & b != 0)
            .map(|&(_, n)| n)
    }
}

/// The warning level (offset 28).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum HealthLevel {
    /// Nothing to report.
    #[default]
    Ok,
    /// An early warning: the link is heading for a downgrade (see the reasons).
    Warning,
    /// The controller has downgraded the link or went silent.
    Degraded,
}

impl HealthLevel {
    /// Wire code 0..=2.
    pub fn code(self) -> u8 {
        self as u8
    }
    /// The level of a wire code, if defined.
    pub fn from_code(c: u8) -> Option<HealthLevel> {
        match c {
            0 => Some(HealthLevel::Ok),
            1 => Some(HealthLevel::Warning),
            2 => Some(HealthLevel::Degraded),
            _ => None,
        }
    }
    /// `ok`, `warning`, `degraded`.
    pub fn name(self) -> &'static str {
        match self {
            HealthLevel::Ok => "ok",
            HealthLevel::Warning => "warning",
            HealthLevel::Degraded => "degraded",
        }
    }
}

/// Why a record was sent (offset 29).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum HealthTrigger {
    /// The once-a-second record.
    #[default]
    Periodic,
    /// The warning level rose; sent at once (its window is shorter than a second).
    LevelRose,
    /// Any other code (from a newer daemon), kept.
    Other(u8),
}

impl HealthTrigger {
    /// Wire code.
    pub fn code(self) -> u8 {
        match self {
            HealthTrigger::Periodic => 0,
            HealthTrigger::LevelRose => 1,
            HealthTrigger::Other(c) => c,
        }
    }
    /// From a wire code (unknown codes survive).
    pub fn from_code(c: u8) -> HealthTrigger {
        match c {
            0 => HealthTrigger::Periodic,
            1 => HealthTrigger::LevelRose,
            c => HealthTrigger::Other(c),
        }
    }
    /// `periodic`, `level_rose`, `other`.
    pub fn name(self) -> &'static str {
        match self {
            HealthTrigger::Periodic => "periodic",
            HealthTrigger::LevelRose => "level_rose",
            HealthTrigger::Other(_) => "other",
        }
    }
}

/// Reply-time percentiles over the window, ns (saturating at `u32::MAX` ≈ 4.3 s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ReplyTimes {
    /// Median.
    pub p50: u32,
    /// 99th percentile.
    pub p99: u32,
    /// 99.9th percentile.
    pub p999: u32,
    /// Largest.
    pub max: u32,
}

/// The controller's own link statistics (`msr.intf.stat` of the newest measurement).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ControllerStat {
    /// `answerRate`, 0..1.
    pub answer_rate: f32,
    /// `latency`, s.
    pub latency_s: f32,
    /// `jitter`, s.
    pub jitter_s: f32,
    /// `missRate`, 0..1.
    pub miss_rate: f32,
    /// `missCounter`.
    pub miss_counter: u32,
}

/// Least-squares slopes over the last few periodic records (NaN with fewer than two).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trend {
    /// Seconds the slopes span (0 with fewer than two records).
    pub window_s: f32,
    /// Reply p99, ns per s.
    pub reply_p99_ns_per_s: f32,
    /// Controller jitter, s per s.
    pub jitter_s_per_s: f32,
    /// Controller latency, s per s.
    pub latency_s_per_s: f32,
    /// Controller answer rate, per s.
    pub answer_rate_per_s: f32,
    /// Seconds until the controller's jitter reaches the PERFECT limit at that slope; NaN when
    /// it is not rising (or the limit is unknown).
    pub jitter_eta_s: f32,
}

impl Default for Trend {
    fn default() -> Self {
        Trend {
            window_s: 0.0,
            reply_p99_ns_per_s: f32::NAN,
            jitter_s_per_s: f32::NAN,
            latency_s_per_s: f32::NAN,
            answer_rate_per_s: f32::NAN,
            jitter_eta_s: f32::NAN,
        }
    }
}

/// One link-health record (binary layout: `docs/subscriber-protocol.md` §7c).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "HealthJson", try_from = "HealthJson")]
pub struct HealthRepr {
    /// +1 per record since the daemon started (a gap = records lost in transit).
    pub seq: u64,
    /// `CLOCK_REALTIME` when the record was made, ns since the Unix epoch.
    pub realtime_ns: u64,
    /// Seconds the window figures cover (≈ 1 for periodic records).
    pub window_s: f32,
    /// Warning level.
    pub level: HealthLevel,
    /// Why this record was sent.
    pub trigger: HealthTrigger,
    /// FRI state of the newest measurement (0 OFF, 1 MON, 2 CMD; [`NONE_CODE`] = none yet).
    pub fri_state: u8,
    /// FRI quality of the newest measurement (0..=3; [`NONE_CODE`] = none yet).
    pub fri_quality: u8,
    /// [`reasons`] bits.
    pub reasons: u32,
    /// The controller's `desiredMsrSampleTime`, s (0 before the first measurement).
    pub period_s: f32,
    /// The controller's timestamp of the newest measurement, s.
    pub fri_timestamp: f32,
    /// Fresh measurements accepted in the window.
    pub accepted: u32,
    /// Replies sent in the window.
    pub replied: u32,
    /// Measurements missing (sequence gaps) in the window.
    pub missing: u32,
    /// `replied / accepted` in the window (NaN when nothing was accepted).
    pub answer_rate: f32,
    /// Reply-time percentiles in the window.
    pub reply_ns: ReplyTimes,
    /// The controller's own statistics.
    pub controller: ControllerStat,
    /// Trends.
    pub trend: Trend,
}

fn put_f32(b: &mut [u8], at: usize, v: f32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
fn get_f32(b: &[u8], at: usize) -> f32 {
    f32::from_bits(le_u32(&b[at..at + 4]))
}
fn get_u32(b: &[u8], at: usize) -> u32 {
    le_u32(&b[at..at + 4])
}

impl HealthRepr {
    /// Whether a reason bit is set.
    pub fn has(&self, reason: u32) -> bool {
        self.reasons & reason != 0
    }

    /// KRL name of the state byte (`none` for [`NONE_CODE`], `?` for others).
    pub fn state_name(&self) -> &'static str {
        match self.fri_state {
            0 => "OFF",
            1 => "MON",
            2 => "CMD",
            NONE_CODE => "none",
            _ => "?",
        }
    }

    /// KRL name of the quality byte.
    pub fn quality_name(&self) -> &'static str {
        match self.fri_quality {
            0 => "UNACCEPTABLE",
            1 => "BAD",
            2 => "OK",
            3 => "PERFECT",
            NONE_CODE => "none",
            _ => "?",
        }
    }

    /// Writes the binary HEALTH datagram; every byte of `buf` is written. Never allocates.
    pub fn emit(&self, buf: &mut [u8; HEALTH_LEN]) {
        let b = &mut buf[..];
        b[0..4].copy_from_slice(&MAGIC);
        b[4] = VERSION;
        b[5] = Kind::Health.into();
        b[6..8].fill(0);
        b[off::SEQ..off::SEQ + 8].copy_from_slice(&self.seq.to_le_bytes());
        b[off::REALTIME_NS..off::REALTIME_NS + 8].copy_from_slice(&self.realtime_ns.to_le_bytes());
        put_f32(b, off::WINDOW_S, self.window_s);
        b[off::LEVEL] = self.level.code();
        b[off::TRIGGER] = self.trigger.code();
        b[off::FRI_STATE] = self.fri_state;
        b[off::FRI_QUALITY] = self.fri_quality;
        put_u32(b, off::REASONS, self.reasons);
        put_f32(b, off::PERIOD_S, self.period_s);
        put_f32(b, off::FRI_TIMESTAMP, self.fri_timestamp);
        put_u32(b, off::ACCEPTED, self.accepted);
        put_u32(b, off::REPLIED, self.replied);
        put_u32(b, off::MISSING, self.missing);
        put_f32(b, off::ANSWER_RATE, self.answer_rate);
        let r = &self.reply_ns;
        put_u32(b, off::REPLY_P50, r.p50);
        put_u32(b, off::REPLY_P99, r.p99);
        put_u32(b, off::REPLY_P999, r.p999);
        put_u32(b, off::REPLY_MAX, r.max);
        let c = &self.controller;
        put_f32(b, off::CTRL_ANSWER_RATE, c.answer_rate);
        put_f32(b, off::CTRL_LATENCY, c.latency_s);
        put_f32(b, off::CTRL_JITTER, c.jitter_s);
        put_f32(b, off::CTRL_MISS_RATE, c.miss_rate);
        put_u32(b, off::CTRL_MISS_COUNTER, c.miss_counter);
        let t = &self.trend;
        put_f32(b, off::TREND_WINDOW_S, t.window_s);
        put_f32(b, off::TREND_REPLY_P99, t.reply_p99_ns_per_s);
        put_f32(b, off::TREND_JITTER, t.jitter_s_per_s);
        put_f32(b, off::TREND_LATENCY, t.latency_s_per_s);
        put_f32(b, off::TREND_ANSWER_RATE, t.answer_rate_per_s);
        put_f32(b, off::JITTER_ETA_S, t.jitter_eta_s);
        b[off::RESERVED].fill(0);
    }

    /// Parses a binary HEALTH datagram.
    ///
    /// # Errors
    /// [`ParseError`] for a bad prefix, another kind, a length other than [`HEALTH_LEN`] or an
    /// undefined level code.
    pub fn parse(buf: &[u8]) -> Result<HealthRepr, ParseError> {
        let pkt = Packet::new_checked(buf)?;
        if pkt.version() != VERSION {
            return Err(ParseError::Version { got: pkt.version() });
        }
        if pkt.kind() != Kind::Health {
            return Err(ParseError::Kind {
                got: pkt.kind().into(),
                expected: "HEALTH",
            });
        }
        if buf.len() != HEALTH_LEN {
            return Err(ParseError::Truncated {
                what: "HEALTH",
                expected: HEALTH_LEN,
                got: buf.len(),
            });
        }
        let b = buf;
        let level = HealthLevel::from_code(b[off::LEVEL]).ok_or(ParseError::Field {
            field: "level",
            offset: off::LEVEL,
            value: u64::from(b[off::LEVEL]),
        })?;
        Ok(HealthRepr {
            seq: le_u64(&b[off::SEQ..off::SEQ + 8]),
            realtime_ns: le_u64(&b[off::REALTIME_NS..off::REALTIME_NS + 8]),
            window_s: get_f32(b, off::WINDOW_S),
            level,
            trigger: HealthTrigger::from_code(b[off::TRIGGER]),
            fri_state: b[off::FRI_STATE],
            fri_quality: b[off::FRI_QUALITY],
            reasons: get_u32(b, off::REASONS),
            period_s: get_f32(b, off::PERIOD_S),
            fri_timestamp: get_f32(b, off::FRI_TIMESTAMP),
            accepted: get_u32(b, off::ACCEPTED),
            replied: get_u32(b, off::REPLIED),
            missing: get_u32(b, off::MISSING),
            answer_rate: get_f32(b, off::ANSWER_RATE),
            reply_ns: ReplyTimes {
                p50: get_u32(b, off::REPLY_P50),
                p99: get_u32(b, off::REPLY_P99),
                p999: get_u32(b, off::REPLY_P999),
                max: get_u32(b, off::REPLY_MAX),
            },
            controller: ControllerStat {
                answer_rate: get_f32(b, off::CTRL_ANSWER_RATE),
                latency_s: get_f32(b, off::CTRL_LATENCY),
                jitter_s: get_f32(b, off::CTRL_JITTER),
                miss_rate: get_f32(b, off::CTRL_MISS_RATE),
                miss_counter: get_u32(b, off::CTRL_MISS_COUNTER),
            },
            trend: Trend {
                window_s: get_f32(b, off::TREND_WINDOW_S),
                reply_p99_ns_per_s: get_f32(b, off::TREND_REPLY_P99),
                jitter_s_per_s: get_f32(b, off::TREND_JITTER),
                latency_s_per_s: get_f32(b, off::TREND_LATENCY),
                answer_rate_per_s: get_f32(b, off::TREND_ANSWER_RATE),
                jitter_eta_s: get_f32(b, off::JITTER_ETA_S),
            },
        })
    }

    /// Appends the JSON form (one object, `"type":"health"`) to `out`. Non-finite numbers
    /// become `null`.
    pub fn write_json(&self, out: &mut Vec<u8>) {
        // Writing into a Vec cannot fail and every field serialises.
        let _ = serde_json::to_writer(&mut *out, &HealthJson::from(*self));
    }

    /// Parses the JSON form.
    ///
    /// # Errors
    /// [`ParseError::Text`] for invalid JSON, a missing field or another `"type"`;
    /// [`ParseError::Field`] for an undefined level.
    pub fn from_json(buf: &[u8]) -> Result<HealthRepr, ParseError> {
        let j: HealthJson = serde_json::from_slice(buf).map_err(|e| ParseError::Text {
            field: "JSON health",
            offset: e.column(),
            problem: "invalid JSON or missing/ill-typed field",
        })?;
        HealthRepr::try_from(j)
    }

    /// Bit-exact equality (NaN payloads included), for round-trip checks.
    pub fn same_bits(&self, o: &HealthRepr) -> bool {
        let (mut a, mut b) = ([0u8; HEALTH_LEN], [0u8; HEALTH_LEN]);
        self.emit(&mut a);
        o.emit(&mut b);
        a == b
    }
}

impl fmt::Display for HealthRepr {
    /// One line for a person: level and reasons, answer rate, reply p99, controller figures.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ms = |s: f32| s * 1e3;
        write!(
            f,
            "health {:<8} {}/{:<7} answered {}/{} ({:.4}) reply p99 {:.1} µs max {:.1} µs | \
             controller answer {:.3} latency {:.3} ms jitter {:.3} ms miss {}",
            self.level.name(),
            self.state_name(),
            self.quality_name(),
            self.replied,
            self.accepted,
            self.answer_rate,
            f64::from(self.reply_ns.p99) / 1e3,
            f64::from(self.reply_ns.max) / 1e3,
            self.controller.answer_rate,
            ms(self.controller.latency_s),
            ms(self.controller.jitter_s),
            self.controller.miss_counter,
        )?;
        if self.trend.jitter_s_per_s.is_finite() {
            write!(
                f,
                " | jitter trend {:+.3} ms/s",
                ms(self.trend.jitter_s_per_s)
            )?;
        }
        if self.trend.jitter_eta_s.is_finite() {
            write!(f, " (limit in {:.1} s)", self.trend.jitter_eta_s)?;
        }
        if self.reasons != 0 {
            let names: Vec<&str> = reasons::names(self.reasons).collect();
            write!(f, " | {}", names.join(","))?;
        }
        Ok(())
    }
}

/// The JSON form (also the status reply's `"health"`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct HealthJson {
    v: u8,
    #[serde(rename = "type")]
    kind: String,
    seq: u64,
    realtime_ns: u64,
    window_s: Option<f32>,
    level: String,
    level_code: u8,
    trigger: String,
    trigger_code: u8,
    reasons: u32,
    reason_names: Vec<String>,
    state: String,
    state_code: u8,
    quality: String,
    quality_code: u8,
    period_s: Option<f32>,
    fri_timestamp: Option<f32>,
    accepted: u32,
    replied: u32,
    missing: u32,
    answer_rate: Option<f32>,
    reply_ns: ReplyTimes,
    controller: ControllerJson,
    trend: TrendJson,
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct ControllerJson {
    answer_rate: Option<f32>,
    latency_s: Option<f32>,
    jitter_s: Option<f32>,
    miss_rate: Option<f32>,
    miss_counter: u32,
}

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct TrendJson {
    window_s: Option<f32>,
    reply_p99_ns_per_s: Option<f32>,
    jitter_s_per_s: Option<f32>,
    latency_s_per_s: Option<f32>,
    answer_rate_per_s: Option<f32>,
    jitter_eta_s: Option<f32>,
}

fn fin(x: f32) -> Option<f32> {
    x.is_finite().then_some(x)
}
fn nan(x: Option<f32>) -> f32 {
    x.unwrap_or(f32::NAN)
}

impl From<HealthRepr> for HealthJson {
    fn from(h: HealthRepr) -> HealthJson {
        let c = h.controller;
        let t = h.trend;
        HealthJson {
            v: VERSION,
            kind: "health".to_owned(),
            seq: h.seq,
            realtime_ns: h.realtime_ns,
            window_s: fin(h.window_s),
            level: h.level.name().to_owned(),
            level_code: h.level.code(),
            trigger: h.trigger.name().to_owned(),
            trigger_code: h.trigger.code(),
            reasons: h.reasons,
            reason_names: reasons::names(h.reasons).map(str::to_owned).collect(),
            state: h.state_name().to_owned(),
            state_code: h.fri_state,
            quality: h.quality_name().to_owned(),
            quality_code: h.fri_quality,
            period_s: fin(h.period_s),
            fri_timestamp: fin(h.fri_timestamp),
            accepted: h.accepted,
            replied: h.replied,
            missing: h.missing,
            answer_rate: fin(h.answer_rate),
            reply_ns: h.reply_ns,
            controller: ControllerJson {
                answer_rate: fin(c.answer_rate),
                latency_s: fin(c.latency_s),
                jitter_s: fin(c.jitter_s),
                miss_rate: fin(c.miss_rate),
                miss_counter: c.miss_counter,
            },
            trend: TrendJson {
                window_s: fin(t.window_s),
                reply_p99_ns_per_s: fin(t.reply_p99_ns_per_s),
                jitter_s_per_s: fin(t.jitter_s_per_s),
                latency_s_per_s: fin(t.latency_s_per_s),
                answer_rate_per_s: fin(t.answer_rate_per_s),
                jitter_eta_s: fin(t.jitter_eta_s),
            },
        }
    }
}

impl TryFrom<HealthJson> for HealthRepr {
    type Error = ParseError;
    fn try_from(j: HealthJson) -> Result<HealthRepr, ParseError> {
        if j.v != VERSION {
            return Err(ParseError::Version { got: j.v });
        }
        if j.kind != "health" {
            return Err(ParseError::Text {
                field: "type",
                offset: 0,
                problem: "not \"health\"",
            });
        }
        let level = HealthLevel::from_code(j.level_code).ok_or(ParseError::Field {
            field: "level_code",
            offset: 0,
            value: u64::from(j.level_code),
        })?;
        let (c, t) = (j.controller, j.trend);
        Ok(HealthRepr {
            seq: j.seq,
            realtime_ns: j.realtime_ns,
            window_s: nan(j.window_s),
            level,
            trigger: HealthTrigger::from_code(j.trigger_code),
            fri_state: j.state_code,
            fri_quality: j.quality_code,
            reasons: j.reasons,
            period_s: nan(j.period_s),
            fri_timestamp: nan(j.fri_timestamp),
            accepted: j.accepted,
            replied: j.replied,
            missing: j.missing,
            answer_rate: nan(j.answer_rate),
            reply_ns: j.reply_ns,
            controller: ControllerStat {
                answer_rate: nan(c.answer_rate),
                latency_s: nan(c.latency_s),
                jitter_s: nan(c.jitter_s),
                miss_rate: nan(c.miss_rate),
                miss_counter: c.miss_counter,
            },
            trend: Trend {
                window_s: nan(t.window_s),
                reply_p99_ns_per_s: nan(t.reply_p99_ns_per_s),
                jitter_s_per_s: nan(t.jitter_s_per_s),
                latency_s_per_s: nan(t.latency_s_per_s),
                answer_rate_per_s: nan(t.answer_rate_per_s),
                jitter_eta_s: nan(t.jitter_eta_s),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) fn example() -> HealthRepr {
        HealthRepr {
            seq: 42,
            realtime_ns: 1_765_000_000_000_000_000,
            window_s: 1.0,
            level: HealthLevel::Warning,
            trigger: HealthTrigger::LevelRose,
            fri_state: 2,
            fri_quality: 3,
            reasons: reasons::JITTER_HIGH | reasons::JITTER_RISING,
            period_s: 0.01,
            fri_timestamp: 12.5,
            accepted: 100,
            replied: 100,
            missing: 0,
            answer_rate: 1.0,
            reply_ns: ReplyTimes {
                p50: 25_000,
                p99: 60_000,
                p999: 90_000,
                max: 120_000,
            },
            controller: ControllerStat {
                answer_rate: 1.0,
                latency_s: 0.001,
                jitter_s: 0.000_625,
                miss_rate: 0.0,
                miss_counter: 3,
            },
            trend: Trend {
                window_s: 4.0,
                reply_p99_ns_per_s: 250.0,
                jitter_s_per_s: 0.000_125,
                latency_s_per_s: 0.000_25,
                answer_rate_per_s: 0.0,
                jitter_eta_s: 3.0,
            },
        }
    }

    /// The golden bytes of §7c's example (the doc quotes them).
    #[test]
    fn health_bytes_at_documented_offsets() {
        let mut b = [0u8; HEALTH_LEN];
        example().emit(&mut b);
        assert_eq!(&b[..8], &[0x43, 0x44, 0x53, 0x50, 1, 0x12, 0, 0]);
        assert_eq!(&b[8..16], &42u64.to_le_bytes());
        assert_eq!(&b[24..28], &1.0f32.to_le_bytes());
        assert_eq!(&b[28..32], &[1, 1, 2, 3]);
        assert_eq!(&b[32..36], &6u32.to_le_bytes());
        assert_eq!(&b[36..40], &0.01f32.to_le_bytes());
        assert_eq!(&b[64..68], &60_000u32.to_le_bytes());
        assert_eq!(&b[84..88], &0.000_625f32.to_le_bytes());
        assert_eq!(&b[92..96], &3u32.to_le_bytes());
        assert_eq!(&b[116..120], &3.0f32.to_le_bytes());
        assert!(b[120..].iter().all(|&x| x == 0));
        // The whole datagram as §7c prints it (also what examples/subscriber.py's
        // `struct.pack(HEALTH_FMT, ...)` of the same values gives).
        let golden = "43445350011200002a00000000000000\
                      0080900c268a7e180000803f01010203\
                      060000000ad7233c0000484164000000\
                      64000000000000000000803fa8610000\
                      60ea0000905f0100c0d401000000803f\
                      6f12833a0ad7233a0000000003000000\
                      0000804000007a436f1203396f128339\
                      00000000000040400000000000000000";
        let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
        assert_eq!(hex, golden);
    }

    #[test]
    fn round_trip_binary_and_json() {
        let h = example();
        let mut b = [0u8; HEALTH_LEN];
        h.emit(&mut b);
        assert_eq!(HealthRepr::parse(&b).unwrap(), h);
        let mut j = Vec::new();
        h.write_json(&mut j);
        let text = std::str::from_utf8(&j).unwrap();
        assert!(text.starts_with(r#"{"v":1,"type":"health","#), "{text}");
        assert!(
            text.contains(r#""reason_names":["jitter_high","jitter_rising"]"#),
            "{text}"
        );
        assert!(text.contains(r#""level":"warning""#), "{text}");
        assert_eq!(HealthRepr::from_json(&j).unwrap(), h);
        // NaN travels as null and comes back as NaN.
        let d = HealthRepr::default();
        let mut j = Vec::new();
        d.write_json(&mut j);
        let back = HealthRepr::from_json(&j).unwrap();
        assert!(back.same_bits(&HealthRepr {
            trend: Trend::default(),
            ..d
        }));
        // serde (the status reply's "health") uses the same form.
        let v = serde_json::to_value(h).unwrap();
        assert_eq!(v["type"], "health");
        let back: HealthRepr = serde_json::from_value(v).unwrap();
        assert_eq!(back, h);
    }

    #[test]
    fn malformed_input_is_refused_with_the_field() {
        let mut b = [0u8; HEALTH_LEN];
        example().emit(&mut b);
        assert!(matches!(
            HealthRepr::parse(&b[..100]),
            Err(ParseError::Truncated { expected: 128, .. })
        ));
        let mut long = [0u8; HEALTH_LEN + 1];
        long[..HEALTH_LEN].copy_from_slice(&b);
        assert!(matches!(
            HealthRepr::parse(&long),
            Err(ParseError::Truncated { .. })
        ));
        let mut x = b;
        x[28] = 3;
        assert!(matches!(
            HealthRepr::parse(&x),
            Err(ParseError::Field {
                field: "level",
                offset: 28,
                value: 3
            })
        ));
        let mut x = b;
        x[5] = 0x10;
        assert!(matches!(
            HealthRepr::parse(&x),
            Err(ParseError::Kind { got: 0x10, .. })
        ));
        let mut x = b;
        x[4] = 2;
        assert!(matches!(
            HealthRepr::parse(&x),
            Err(ParseError::Version { got: 2 })
        ));
        let mut x = b;
        x[0] = b'X';
        assert!(matches!(
            HealthRepr::parse(&x),
            Err(ParseError::Magic { .. })
        ));
        assert!(matches!(
            HealthRepr::from_json(br#"{"v":1,"type":"sample"}"#),
            Err(ParseError::Text { .. })
        ));
        let mut j = Vec::new();
        example().write_json(&mut j);
        let t = String::from_utf8(j)
            .unwrap()
            .replace(r#""type":"health""#, r#""type":"x""#);
        assert!(matches!(
            HealthRepr::from_json(t.as_bytes()),
            Err(ParseError::Text { field: "type", .. })
        ));
        // Unknown reason bits and trigger codes survive; names skip them.
        let mut x = b;
        x[29] = 9;
        x[35] = 0x80;
        let h = HealthRepr::parse(&x).unwrap();
        assert_eq!(h.trigger, HealthTrigger::Other(9));
        assert_eq!(reasons::names(h.reasons).count(), 2);
    }

    proptest! {
        #[test]
        fn parse_never_panics(data in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = HealthRepr::parse(&data);
            let _ = HealthRepr::from_json(&data);
        }

        #[test]
        fn binary_round_trips(seq in any::<u64>(), level in 0u8..3, trig in any::<u8>(),
                              reasons in any::<u32>(), f in proptest::array::uniform8(any::<f32>()),
                              u in proptest::array::uniform8(any::<u32>())) {
            let h = HealthRepr {
                seq, realtime_ns: seq ^ 0x55, window_s: f[0],
                level: HealthLevel::from_code(level).unwrap(),
                trigger: HealthTrigger::from_code(trig), fri_state: trig, fri_quality: level,
                reasons, period_s: f[1], fri_timestamp: f[2], accepted: u[0], replied: u[1],
                missing: u[2], answer_rate: f[3],
                reply_ns: ReplyTimes { p50: u[3], p99: u[4], p999: u[5], max: u[6] },
                controller: ControllerStat { answer_rate: f[4], latency_s: f[5], jitter_s: f[6],
                    miss_rate: f[7], miss_counter: u[7] },
                trend: Trend { window_s: f[7], reply_p99_ns_per_s: f[6], jitter_s_per_s: f[5],
                    latency_s_per_s: f[4], answer_rate_per_s: f[3], jitter_eta_s: f[2] },
            };
            let mut b = [0u8; HEALTH_LEN];
            h.emit(&mut b);
            let back = HealthRepr::parse(&b).unwrap();
            prop_assert!(back.same_bits(&h));
        }
    }
}
