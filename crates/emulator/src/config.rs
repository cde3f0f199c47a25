//! Emulator configuration: what the KRC is told by `dlrrc.ini`, the KRL program and the
//! test author. Deserialised from TOML with `deny_unknown_fields`, then checked by
//! [`EmulatorConfig::validate`]; every error names the key, the value and the valid range.

use core::time::Duration;
use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// A quality level of the FRI link, in the KRC's four steps (wire 0..=3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QualityLevel {
    /// Commanding not allowed.
    Unacceptable,
    /// Commanding allowed, poor timing.
    Bad,
    /// Commanding allowed.
    Ok,
    /// The level KRL scripts wait for before `friStart`.
    Perfect,
}

impl QualityLevel {
    /// All levels, worst first (index = wire value).
    pub const ALL: [QualityLevel; 4] = [
        QualityLevel::Unacceptable,
        QualityLevel::Bad,
        QualityLevel::Ok,
        QualityLevel::Perfect,
    ];

    /// The wire value (0..=3).
    pub fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name as in TOML and JSON.
    pub fn name(self) -> &'static str {
        match self {
            QualityLevel::Unacceptable => "unacceptable",
            QualityLevel::Bad => "bad",
            QualityLevel::Ok => "ok",
            QualityLevel::Perfect => "perfect",
        }
    }
}

/// The FRI interface state as the KRC sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KrcState {
    /// No interface open; nothing is sent.
    Off,
    /// Monitor mode: data flows, commands are not executed.
    Mon,
    /// Command mode.
    Cmd,
}

impl KrcState {
    /// Lower-case name as in TOML and JSON.
    pub fn name(self) -> &'static str {
        match self {
            KrcState::Off => "off",
            KrcState::Mon => "mon",
            KrcState::Cmd => "cmd",
        }
    }
}

/// The active controller (`$stiffness.strategy`), reported in `robot.control`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlStrategy {
    /// Strategy 10, FRI_CTRL_POSITION (1): only `jntPos` may be commanded.
    Position,
    /// Strategy 20, FRI_CTRL_CART_IMP (2).
    #[default]
    CartImp,
    /// Strategy 30, FRI_CTRL_JNT_IMP (3).
    JntImp,
}

impl ControlStrategy {
    /// Value of `robot.control` on the wire (FRI_CTRL).
    pub fn wire(self) -> u16 {
        match self {
            ControlStrategy::Position => 1,
            ControlStrategy::CartImp => 2,
            ControlStrategy::JntImp => 3,
        }
    }

    /// The command flags (`cmdFlags`) this controller executes (§3 of the protocol notes).
    /// Any other bit set at `friStart` is refused.
    pub fn supported_flags(self) -> u32 {
        use contactd_fri::wire::cmd_flags::*;
        match self {
            ControlStrategy::Position => JNT_POS,
            ControlStrategy::JntImp => JNT_IMPEDANCE,
            ControlStrategy::CartImp => CART_IMPEDANCE | JNT_POS,
        }
    }
}

/// How the sender thread waits for the next period.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// Absolute deadlines `start + k·P`: sleep until `deadline − spin_us`, then spin. No drift.
    #[default]
    Absolute,
    /// `thread::sleep(P)` after every send, as a naive loop does. Drifts; kept as the benchmark peer.
    NaiveSleep,
}

/// What the replay does after the last recorded sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AtEnd {
    /// Keep sending the last sample (truth label 0 = "none" from then on).
    #[default]
    Hold,
    /// Start the run again from its first sample.
    Loop,
}

/// Thresholds of one quality level. All must hold for the level to be reached.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LevelThresholds {
    /// Minimum share of measurements answered within their period, 0..=1.
    pub min_answer_rate: f64,
    /// Maximum mean round-trip time, in periods.
    pub max_latency_periods: f64,
    /// Maximum RTT jitter (mean absolute deviation from the window mean), in periods.
    pub max_jitter_periods: f64,
}

/// How the KRC rates the link. KUKA's real thresholds are internal to the KRC and not public;
/// these defaults are ours (see `docs/notes/emulator.md`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QualityThresholds {
    /// Statistics window in packets (the KRC header says "the last 100 packets").
    pub window: usize,
    /// Measurements that must be judged before any level above UNACCEPTABLE is given.
    pub min_samples: usize,
    /// Thresholds for PERFECT.
    pub perfect: LevelThresholds,
    /// Thresholds for OK.
    pub ok: LevelThresholds,
    /// Thresholds for BAD; below them the link is UNACCEPTABLE.
    pub bad: LevelThresholds,
}

impl Default for QualityThresholds {
    fn default() -> Self {
        QualityThresholds {
            window: 100,
            min_samples: 10,
            perfect: LevelThresholds {
                min_answer_rate: 0.99,
                max_latency_periods: 0.3,
                max_jitter_periods: 0.1,
            },
            ok: LevelThresholds {
                min_answer_rate: 0.95,
                max_latency_periods: 0.6,
                max_jitter_periods: 0.25,
            },
            bad: LevelThresholds {
                min_answer_rate: 0.80,
                max_latency_periods: 1.0,
                max_jitter_periods: 0.5,
            },
        }
    }
}

/// The KRL-slot handshake the emulator's "start when asked" program plays (Stanford convention).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandshakeConfig {
    /// `$FRI_FRM_INT[n]` (KRL numbering 1..=16) the remote writes its request into.
    pub request_slot: u8,
    /// `$FRI_TO_INT[n]` the KRC acknowledges in.
    pub ack_slot: u8,
    /// Request value for `friStart`.
    pub start_value: i32,
    /// Request value for `friStop`.
    pub stop_value: i32,
}

impl Default for HandshakeConfig {
    fn default() -> Self {
        HandshakeConfig {
            request_slot: 16,
            ack_slot: 16,
            start_value: 10,
            stop_value: 20,
        }
    }
}

/// A sensor fault: a constant offset added to `estExtTcpFT` of every measurement whose KRC time
/// (`intf.timestamp`, periods × T since the emulator started; with the default script the
/// replay starts at the same tick, so this is also the run's time) lies in `from_s..to_s`.
/// Spec syntax: `wrench_offset=fz:15@2.0..4.0` (axes `fx fy fz tx ty tz`, several joined by
/// `/`, e.g. `fx:-3/fz:15@20..26`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WrenchOffset {
    /// Added to Fx Fy Fz (N) Tx Ty Tz (N m).
    pub offset: [f64; 6],
    /// Window start, KRC time in s (inclusive).
    pub from_s: f64,
    /// Window end, KRC time in s (exclusive).
    pub to_s: f64,
}

/// Axis names of a `wrench_offset` spec, in `estExtTcpFT` order.
const WRENCH_AXES: [&str; 6] = ["fx", "fy", "fz", "tx", "ty", "tz"];

impl WrenchOffset {
    /// Parses the value of a `wrench_offset=` spec item (`fz:15/fx:-3@2.0..4.0`).
    ///
    /// # Errors
    /// [`ConfigError::FaultSpec`] naming the part that is wrong (`item` is the whole item).
    pub fn parse_spec(item: &str, value: &str) -> Result<WrenchOffset, ConfigError> {
        let bad = |reason: String| ConfigError::FaultSpec {
            item: item.to_owned(),
            reason,
        };
        let Some((axes, window)) = value.split_once('@') else {
            return Err(bad(
                "wrench_offset: expected AXIS:VALUE[/AXIS:VALUE...]@FROM..TO, e.g. fz:15@2.0..4.0"
                    .to_owned(),
            ));
        };
        let mut offset = [0.0; 6];
        for part in axes.split('/').map(str::trim) {
            let Some((axis, v)) = part.split_once(':') else {
                return Err(bad(format!(
                    "wrench_offset axis {part:?}: expected AXIS:VALUE, e.g. fz:15"
                )));
            };
            let axis = axis.trim();
            let Some(k) = WRENCH_AXES
                .iter()
                .position(|a| a.eq_ignore_ascii_case(axis))
            else {
                return Err(bad(format!(
                    "wrench_offset axis {axis:?}: unknown; valid: fx fy fz tx ty tz"
                )));
            };
            offset[k] = v.trim().parse().map_err(|_| {
                bad(format!(
                    "wrench_offset {axis} value {:?}: expected a number",
                    v.trim()
                ))
            })?;
        }
        let Some((from, to)) = window.split_once("..") else {
            return Err(bad(format!(
                "wrench_offset window {window:?}: expected FROM..TO in s, e.g. 2.0..4.0"
            )));
        };
        let num = |name: &str, t: &str| -> Result<f64, ConfigError> {
            t.trim().parse().map_err(|_| {
                bad(format!(
                    "wrench_offset window {name} {:?}: expected a number of seconds",
                    t.trim()
                ))
            })
        };
        let w = WrenchOffset {
            offset,
            from_s: num("start", from)?,
            to_s: num("end", to)?,
        };
        w.validate()?;
        Ok(w)
    }

    /// Checks the offsets (finite, at most 10 kN / kN m) and the window (finite, `0 <= from < to`).
    ///
    /// # Errors
    /// [`ConfigError::Range`] with the key `faults.wrench_offset.<field>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        const KEYS: [&str; 6] = [
            "faults.wrench_offset.offset[0] (fx)",
            "faults.wrench_offset.offset[1] (fy)",
            "faults.wrench_offset.offset[2] (fz)",
            "faults.wrench_offset.offset[3] (tx)",
            "faults.wrench_offset.offset[4] (ty)",
            "faults.wrench_offset.offset[5] (tz)",
        ];
        for (key, v) in KEYS.into_iter().zip(self.offset) {
            if !(v.is_finite() && v.abs() <= 1e4) {
                return Err(ConfigError::range(key, v, "-10000.0..=10000.0"));
            }
        }
        if !(self.from_s.is_finite() && self.from_s >= 0.0) {
            return Err(ConfigError::range(
                "faults.wrench_offset.from_s",
                self.from_s,
                "a finite number of seconds >= 0",
            ));
        }
        if !(self.to_s.is_finite() && self.to_s > self.from_s) {
            return Err(ConfigError::range(
                "faults.wrench_offset.to_s",
                self.to_s,
                "a finite number of seconds > from_s",
            ));
        }
        Ok(())
    }

    /// Whether KRC time `t` (s) is inside the window.
    pub fn active_at(&self, t: f64) -> bool {
        t >= self.from_s && t < self.to_s
    }
}

/// Rates and parameters of the injected faults. See [`crate::faults`] for the exact semantics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    /// Seed of the fault RNG (`ChaCha8Rng`); same seed, same faults.
    pub seed: u64,
    /// Probability that a measurement is dropped.
    pub loss: f64,
    /// Probability that a measurement is sent twice.
    pub dup: f64,
    /// Probability that a measurement is held back and sent after the next one.
    pub reorder: f64,
    /// Probability that a measurement is corrupted so that a correct receiver must reject it.
    pub corrupt: f64,
    /// Probability that a measurement is truncated.
    pub truncate: f64,
    /// Probability that a measurement carries the command datagram id 0x1005.
    pub wrong_id: f64,
    /// Probability that an extra copy of a measurement is sent from the foreign socket.
    pub foreign: f64,
    /// Fixed extra delay of every measurement, ms.
    pub delay_ms: f64,
    /// Uniform random extra delay 0..jitter_ms of every measurement (order kept), ms.
    pub jitter_ms: f64,
    /// A scripted rising jitter: `jitter_ms` grows by this much per second of link time
    /// (since the first measurement), up to 1000 ms. 0 = constant jitter.
    #[serde(default)]
    pub jitter_ramp_ms_per_s: f64,
    /// Probability that a reply is dropped before the KRC sees it (return path loss).
    pub reply_loss: f64,
    /// Local address of the foreign socket. An allow-list by IP needs another IP:
    /// 127.0.0.2 works on Linux loopback (all of 127/8 is local there).
    pub foreign_bind: SocketAddr,
    /// An offset added to the measured wrench over a time window (a sensor fault, independent
    /// of the link fates above).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrench_offset: Option<WrenchOffset>,
}

impl Default for FaultConfig {
    fn default() -> Self {
        FaultConfig {
            seed: 0,
            loss: 0.0,
            dup: 0.0,
            reorder: 0.0,
            corrupt: 0.0,
            truncate: 0.0,
            wrong_id: 0.0,
            foreign: 0.0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
            jitter_ramp_ms_per_s: 0.0,
            reply_loss: 0.0,
            foreign_bind: SocketAddr::from(([127, 0, 0, 2], 0)),
            wrench_offset: None,
        }
    }
}

impl FaultConfig {
    /// True when no fault is configured (the wrapper then passes every datagram unchanged).
    pub fn is_clean(&self) -> bool {
        self.fate_sum() == 0.0
            && self.delay_ms == 0.0
            && self.jitter_ms == 0.0
            && self.jitter_ramp_ms_per_s == 0.0
            && self.reply_loss == 0.0
            && self.wrench_offset.is_none()
    }

    /// Sum of the per-datagram "fate" probabilities (at most one fate per datagram).
    pub fn fate_sum(&self) -> f64 {
        self.loss
            + self.dup
            + self.reorder
            + self.corrupt
            + self.truncate
            + self.wrong_id
            + self.foreign
    }

    /// Applies a `key=value,key=value` spec (as on the command line) on top of `self`.
    /// Keys: `loss dup reorder corrupt truncate wrong_id foreign delay_ms jitter_ms
    /// jitter_ramp_ms_per_s reply_loss seed`
    /// and `wrench_offset=AXIS:VALUE[/AXIS:VALUE...]@FROM..TO` (see [`WrenchOffset`]).
    ///
    /// # Errors
    /// [`ConfigError::FaultSpec`] naming the bad item.
    pub fn apply_spec(&mut self, spec: &str) -> Result<(), ConfigError> {
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let Some((key, value)) = item.split_once('=') else {
                return Err(ConfigError::FaultSpec {
                    item: item.to_owned(),
                    reason: "expected key=value".to_owned(),
                });
            };
            let (key, value) = (key.trim(), value.trim());
            if key == "wrench_offset" {
                self.wrench_offset = Some(WrenchOffset::parse_spec(item, value)?);
                continue;
            }
            if key == "seed" {
                self.seed = value.parse().map_err(|_| ConfigError::FaultSpec {
                    item: item.to_owned(),
                    reason: "seed must be an unsigned integer".to_owned(),
                })?;
                continue;
            }
            let v: f64 = value.parse().map_err(|_| ConfigError::FaultSpec {
                item: item.to_owned(),
                reason: "value must be a number".to_owned(),
            })?;
            let slot = match key {
                "loss" => &mut self.loss,
                "dup" => &mut self.dup,
                "reorder" => &mut self.reorder,
                "corrupt" => &mut self.corrupt,
                "truncate" => &mut self.truncate,
                "wrong_id" => &mut self.wrong_id,
                "foreign" => &mut self.foreign,
                "delay_ms" => &mut self.delay_ms,
                "jitter_ms" => &mut self.jitter_ms,
                "jitter_ramp_ms_per_s" => &mut self.jitter_ramp_ms_per_s,
                "reply_loss" => &mut self.reply_loss,
                _ => {
                    return Err(ConfigError::FaultSpec {
                        item: item.to_owned(),
                        reason: "unknown key; valid: loss dup reorder corrupt truncate wrong_id \
                                 foreign delay_ms jitter_ms jitter_ramp_ms_per_s reply_loss seed \
                                 wrench_offset"
                            .to_owned(),
                    });
                }
            };
            *slot = v;
        }
        self.validate()
    }

    /// Checks every rate and delay.
    ///
    /// # Errors
    /// [`ConfigError::Range`] with the key `faults.<name>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let probs = [
            ("faults.loss", self.loss),
            ("faults.dup", self.dup),
            ("faults.reorder", self.reorder),
            ("faults.corrupt", self.corrupt),
            ("faults.truncate", self.truncate),
            ("faults.wrong_id", self.wrong_id),
            ("faults.foreign", self.foreign),
            ("faults.reply_loss", self.reply_loss),
        ];
        for (key, v) in probs {
            if !(0.0..=1.0).contains(&v) {
                return Err(ConfigError::range(key, v, "0.0..=1.0"));
            }
        }
        let sum = self.fate_sum();
        if sum > 1.0 + 1e-12 {
            return Err(ConfigError::range(
                "faults.(loss+dup+reorder+corrupt+truncate+wrong_id+foreign)",
                sum,
                "sum <= 1.0 (one fate per datagram)",
            ));
        }
        for (key, v) in [
            ("faults.delay_ms", self.delay_ms),
            ("faults.jitter_ms", self.jitter_ms),
            ("faults.jitter_ramp_ms_per_s", self.jitter_ramp_ms_per_s),
        ] {
            if !(0.0..=1000.0).contains(&v) {
                return Err(ConfigError::range(key, v, "0.0..=1000.0"));
            }
        }
        if let Some(w) = &self.wrench_offset {
            w.validate()?;
        }
        Ok(())
    }
}

/// One step of the KRL program the emulator plays. Steps run one after the other, evaluated once
/// per period before the measurement is built. Times are KRC time (periods × T; see `speed`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum ScriptStep {
    /// `friOpen(T)`: OFF → MON, measurements start; the replay restarts at its first sample.
    FriOpen {
        /// Restart the send counter at this value (a controller restart); `None` continues it.
        #[serde(default)]
        seq: Option<u16>,
    },
    /// `friStart(safety)`: MON → CMD. Refused (the step fails) unless the state is MON, the quality
    /// is at least `start_min_quality`, the last reply mirrored the setpoint and its flags fit the
    /// control strategy.
    FriStart {
        /// Argument of `friStart`, echoed in `intf.safetyLimits`.
        #[serde(default = "one")]
        safety: f32,
    },
    /// `friStop()`: CMD → MON (no-op in MON).
    FriStop,
    /// `friClose()`: → OFF, measurements stop.
    FriClose,
    /// `WAIT SEC seconds`.
    Wait {
        /// Seconds of KRC time.
        seconds: f64,
    },
    /// `WAIT FOR $FriQuality >= level`.
    WaitQuality {
        /// Level to reach.
        level: QualityLevel,
        /// Fail the step (and abort the script) after this many seconds; `None` waits forever.
        #[serde(default)]
        timeout_s: Option<f64>,
    },
    /// `WAIT FOR $FriState == state`.
    WaitState {
        /// State to reach.
        state: KrcState,
        /// As in `wait_quality`.
        #[serde(default)]
        timeout_s: Option<f64>,
    },
    /// `WAIT FOR $FRI_FRM_INT[slot] == value` (the remote's KRL output).
    WaitFrmInt {
        /// KRL slot 1..=16.
        slot: u8,
        /// Value to wait for.
        value: i32,
        /// As in `wait_quality`.
        #[serde(default)]
        timeout_s: Option<f64>,
    },
    /// Wait until the replay has sent its last recorded sample.
    WaitRunEnd {
        /// As in `wait_quality`.
        #[serde(default)]
        timeout_s: Option<f64>,
    },
    /// `$FRI_TO_INT[slot] = value`.
    SetToInt {
        /// KRL slot 1..=16.
        slot: u8,
        /// Value.
        value: i32,
    },
    /// `$FRI_TO_REA[slot] = value`.
    SetToReal {
        /// KRL slot 1..=16.
        slot: u8,
        /// Value.
        value: f32,
    },
    /// `$FRI_TO_BOOL[slot] = value`.
    SetToBool {
        /// KRL slot 1..=16.
        slot: u8,
        /// Value.
        value: bool,
    },
    /// `$stiffness.strategy = …; $stiffness.commit = TRUE` (only in MON, else the step fails).
    SetStrategy {
        /// New controller.
        strategy: ControlStrategy,
    },
    /// The "start when asked" KRL loop (Stanford convention, see `[handshake]`): on request
    /// `start_value` in MON it waits for PERFECT, calls `friStart(1.0)` and acks; on `stop_value`
    /// in CMD it calls `friStop()` and acks. Ends after `seconds`, or at run end when
    /// `until_run_end`, whichever comes first (neither set: loops forever).
    ServeRequests {
        /// Seconds of KRC time.
        #[serde(default)]
        seconds: Option<f64>,
        /// End when the replay has sent its last sample.
        #[serde(default)]
        until_run_end: bool,
    },
}

fn one() -> f32 {
    1.0
}

/// The default KRL program: open, wait for PERFECT, start, replay the run, stop, wait 0.1 s (so
/// the remote sees MON again), close.
pub fn default_script() -> Vec<ScriptStep> {
    vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::WaitQuality {
            level: QualityLevel::Perfect,
            timeout_s: None,
        },
        ScriptStep::FriStart { safety: 1.0 },
        ScriptStep::WaitRunEnd { timeout_s: None },
        ScriptStep::FriStop,
        ScriptStep::Wait { seconds: 0.1 },
        ScriptStep::FriClose,
    ]
}

/// Everything the emulator needs besides the run and the target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulatorConfig {
    /// FRI period T in ms (`friOpen(T)`), 1..=100.
    pub period_ms: u32,
    /// Replay speed factor: datagrams leave every T/speed of wall time but still claim T.
    pub speed: f64,
    /// Local address of the KRC socket.
    pub bind: SocketAddr,
    /// Sender scheduling.
    pub schedule: Schedule,
    /// Spin this long before each deadline instead of sleeping (µs, 0..=5000).
    pub spin_us: u32,
    /// SCHED_FIFO priority (1..=99) of the sender and receiver threads; `None` = SCHED_OTHER.
    /// Real-time, the emulator measures a remote without being the noise itself under load.
    pub sched_fifo_priority: Option<u8>,
    /// Active controller at start.
    pub control: ControlStrategy,
    /// `$FRI_TO_INT[n]` carrying the ground-truth phase label (KRL numbering, 1..=16).
    pub truth_phase_slot: u8,
    /// `$FRI_TO_REA[n]` carrying the run time in s (KRL numbering, 1..=16).
    pub run_time_slot: u8,
    /// What to send after the run's last sample.
    pub at_end: AtEnd,
    /// First `sendSeqCount` (set near 65535 to test the wrap).
    pub seq_start: u16,
    /// Link quality rating.
    pub quality: QualityThresholds,
    /// `friStart` is refused below this quality.
    pub start_min_quality: QualityLevel,
    /// In CMD, fall back to MON when the quality drops below this level.
    pub fallback_below: QualityLevel,
    /// In CMD, fall back to MON on a protocol violation by the remote (as the KRC does on
    /// "cmdFlags changed during cmd mode").
    pub fallback_on_violation: bool,
    /// Tolerance of the MON mirroring check, rad (and m for the frame).
    pub mirror_tolerance: f64,
    /// KRL-slot handshake of the `serve_requests` step.
    pub handshake: HandshakeConfig,
    /// Fault injection.
    pub faults: FaultConfig,
    /// The KRL program, one step after the other.
    pub script: Vec<ScriptStep>,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            period_ms: 10,
            speed: 1.0,
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            schedule: Schedule::Absolute,
            spin_us: 200,
            sched_fifo_priority: None,
            control: ControlStrategy::CartImp,
            truth_phase_slot: 8,
            run_time_slot: 8,
            at_end: AtEnd::Hold,
            seq_start: 0,
            quality: QualityThresholds::default(),
            start_min_quality: QualityLevel::Ok,
            fallback_below: QualityLevel::Bad,
            fallback_on_violation: true,
            mirror_tolerance: 1e-6,
            handshake: HandshakeConfig::default(),
            faults: FaultConfig::default(),
            script: default_script(),
        }
    }
}

impl EmulatorConfig {
    /// Parses TOML and validates it.
    ///
    /// # Errors
    /// [`ConfigError::Toml`] (with line and column) or a validation error.
    pub fn from_toml(text: &str) -> Result<EmulatorConfig, ConfigError> {
        let cfg: EmulatorConfig = toml::from_str(text).map_err(|e| ConfigError::Toml {
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The period T on the wire.
    pub fn period(&self) -> Duration {
        Duration::from_millis(u64::from(self.period_ms))
    }

    /// The wall-clock interval between datagrams: T / speed.
    pub fn send_interval(&self) -> Duration {
        Duration::from_secs_f64(self.period().as_secs_f64() / self.speed)
    }

    /// Checks every key against its valid range.
    ///
    /// # Errors
    /// [`ConfigError::Range`] naming key, value and range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(1..=100).contains(&self.period_ms) {
            return Err(ConfigError::range(
                "period_ms",
                f64::from(self.period_ms),
                "1..=100",
            ));
        }
        if !(self.speed.is_finite() && self.speed > 0.0 && self.speed <= 100.0) {
            return Err(ConfigError::range("speed", self.speed, "0 < speed <= 100"));
        }
        if let Some(p) = self.sched_fifo_priority
            && !(1..=99).contains(&p)
        {
            return Err(ConfigError::range(
                "sched_fifo_priority",
                f64::from(p),
                "1..=99",
            ));
        }
        if self.spin_us > 5000 {
            return Err(ConfigError::range(
                "spin_us",
                f64::from(self.spin_us),
                "0..=5000",
            ));
        }
        for (key, slot) in [
            ("truth_phase_slot", self.truth_phase_slot),
            ("run_time_slot", self.run_time_slot),
            ("handshake.request_slot", self.handshake.request_slot),
            ("handshake.ack_slot", self.handshake.ack_slot),
        ] {
            check_slot(key, slot)?;
        }
        let q = &self.quality;
        if !(1..=1000).contains(&q.window) {
            return Err(ConfigError::range(
                "quality.window",
                q.window as f64,
                "1..=1000",
            ));
        }
        if q.min_samples < 1 || q.min_samples > q.window {
            return Err(ConfigError::range(
                "quality.min_samples",
                q.min_samples as f64,
                "1..=quality.window",
            ));
        }
        for (name, l) in [("perfect", &q.perfect), ("ok", &q.ok), ("bad", &q.bad)] {
            if !(0.0..=1.0).contains(&l.min_answer_rate) {
                return Err(ConfigError::range(
                    level_key(name, "min_answer_rate"),
                    l.min_answer_rate,
                    "0.0..=1.0",
                ));
            }
            for (field, v) in [
                ("max_latency_periods", l.max_latency_periods),
                ("max_jitter_periods", l.max_jitter_periods),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(ConfigError::range(
                        level_key(name, field),
                        v,
                        ">= 0, finite",
                    ));
                }
            }
        }
        if !(self.mirror_tolerance.is_finite() && self.mirror_tolerance >= 0.0) {
            return Err(ConfigError::range(
                "mirror_tolerance",
                self.mirror_tolerance,
                ">= 0, finite",
            ));
        }
        self.faults.validate()?;
        if self.script.is_empty() {
            return Err(ConfigError::Script {
                step: 0,
                reason: "the script is empty; it needs at least `fri_open`".to_owned(),
            });
        }
        for (i, step) in self.script.iter().enumerate() {
            validate_step(i, step)?;
        }
        Ok(())
    }
}

fn level_key(level: &str, field: &str) -> &'static str {
    // Keys are 'static in the error; the set is small and fixed.
    match (level, field) {
        ("perfect", "min_answer_rate") => "quality.perfect.min_answer_rate",
        ("perfect", "max_latency_periods") => "quality.perfect.max_latency_periods",
        ("perfect", _) => "quality.perfect.max_jitter_periods",
        ("ok", "min_answer_rate") => "quality.ok.min_answer_rate",
        ("ok", "max_latency_periods") => "quality.ok.max_latency_periods",
        ("ok", _) => "quality.ok.max_jitter_periods",
        (_, "min_answer_rate") => "quality.bad.min_answer_rate",
        (_, "max_latency_periods") => "quality.bad.max_latency_periods",
        _ => "quality.bad.max_jitter_periods",
    }
}

fn check_slot(key: &'static str, slot: u8) -> Result<(), ConfigError> {
    if (1..=16).contains(&slot) {
        Ok(())
    } else {
        Err(ConfigError::range(
            key,
            f64::from(slot),
            "1..=16 (KRL numbering)",
        ))
    }
}

fn validate_step(i: usize, step: &ScriptStep) -> Result<(), ConfigError> {
    let bad = |reason: String| Err(ConfigError::Script { step: i, reason });
    let check_time = |name: &str, v: Option<f64>| -> Result<(), ConfigError> {
        match v {
            Some(s) if !(s.is_finite() && s >= 0.0) => Err(ConfigError::Script {
                step: i,
                reason: format!("{name} = {s} must be finite and >= 0"),
            }),
            _ => Ok(()),
        }
    };
    match step {
        ScriptStep::Wait { seconds } => check_time("seconds", Some(*seconds)),
        ScriptStep::WaitQuality { timeout_s, .. }
        | ScriptStep::WaitState { timeout_s, .. }
        | ScriptStep::WaitRunEnd { timeout_s } => check_time("timeout_s", *timeout_s),
        ScriptStep::WaitFrmInt {
            slot, timeout_s, ..
        } => {
            if !(1..=16).contains(slot) {
                return bad(format!("slot = {slot} must be 1..=16 (KRL numbering)"));
            }
            check_time("timeout_s", *timeout_s)
        }
        ScriptStep::SetToInt { slot, .. }
        | ScriptStep::SetToReal { slot, .. }
        | ScriptStep::SetToBool { slot, .. } => {
            if (1..=16).contains(slot) {
                Ok(())
            } else {
                bad(format!("slot = {slot} must be 1..=16 (KRL numbering)"))
            }
        }
        ScriptStep::FriStart { safety } => {
            if (0.0..=1.0).contains(safety) {
                Ok(())
            } else {
                bad(format!("safety = {safety} must be 0.0..=1.0"))
            }
        }
        ScriptStep::ServeRequests { seconds, .. } => check_time("seconds", *seconds),
        ScriptStep::FriOpen { .. }
        | ScriptStep::FriStop
        | ScriptStep::FriClose
        | ScriptStep::SetStrategy { .. } => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_toml() {
        let cfg = EmulatorConfig::default();
        cfg.validate().unwrap();
        let text = toml::to_string(&cfg).unwrap();
        let back = EmulatorConfig::from_toml(&text).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn shipped_config_file_is_the_default() {
        let text = include_str!("../../../config/emulator.toml");
        assert_eq!(
            EmulatorConfig::from_toml(text).unwrap(),
            EmulatorConfig::default()
        );
    }

    #[test]
    fn unknown_key_is_rejected() {
        let err = EmulatorConfig::from_toml("period_ms = 10\nperiod_sm = 3\n").unwrap_err();
        assert!(err.to_string().contains("period_sm"), "{err}");
        let err = EmulatorConfig::from_toml("[[script]]\nop = \"wait\"\nseconds = 1\nsecs = 2\n")
            .unwrap_err();
        assert!(err.to_string().contains("secs"), "{err}");
    }

    #[test]
    fn ranges_name_the_key() {
        let err = EmulatorConfig::from_toml("period_ms = 0\n").unwrap_err();
        assert!(err.to_string().contains("period_ms"), "{err}");
        let err = EmulatorConfig::from_toml("speed = -1.0\n").unwrap_err();
        assert!(err.to_string().contains("speed"), "{err}");
        let err = EmulatorConfig::from_toml("truth_phase_slot = 17\n").unwrap_err();
        assert!(err.to_string().contains("truth_phase_slot"), "{err}");
    }

    #[test]
    fn script_parses_from_toml() {
        let cfg = EmulatorConfig::from_toml(
            r#"
            [[script]]
            op = "fri_open"
            [[script]]
            op = "wait_quality"
            level = "perfect"
            timeout_s = 2.0
            [[script]]
            op = "serve_requests"
            until_run_end = true
            [[script]]
            op = "fri_close"
            "#,
        )
        .unwrap();
        assert_eq!(cfg.script.len(), 4);
        assert_eq!(
            cfg.script[1],
            ScriptStep::WaitQuality {
                level: QualityLevel::Perfect,
                timeout_s: Some(2.0)
            }
        );
    }

    #[test]
    fn fault_spec_parses_and_checks() {
        let mut f = FaultConfig::default();
        f.apply_spec(
            "loss=0.1,dup=0.01,reorder=0.01,corrupt=0.02,truncate=0.01,jitter_ms=2,foreign=0.01",
        )
        .unwrap();
        assert_eq!(f.loss, 0.1);
        assert_eq!(f.jitter_ms, 2.0);
        assert!(
            f.apply_spec("loss=2")
                .unwrap_err()
                .to_string()
                .contains("faults.loss")
        );
        let mut g = FaultConfig::default();
        assert!(
            g.apply_spec("los=0.1")
                .unwrap_err()
                .to_string()
                .contains("los=0.1")
        );
        let mut h = FaultConfig::default();
        let err = h.apply_spec("loss=0.6,dup=0.6").unwrap_err();
        assert!(err.to_string().contains("sum"), "{err}");
    }
}
