//! The daemon's configuration: `config/contactd.toml` parsed into raw structs with
//! `deny_unknown_fields` ([`RawConfig`], every key optional), then validated once into a
//! [`Config`] that cannot be changed afterwards.
//!
//! Contract: [`Config::from_toml_str`], [`Config::load`] and [`Config::from_raw`] never panic.
//! Every error says where: a TOML syntax or type error gives file, line and column and the
//! parser's message (an unknown key is named there); a value out of range gives the dotted key,
//! the value and the valid range ([`ConfigError::Invalid`]), for `[publish]` as for every other
//! section. Every key has a default, so an empty file is a valid configuration. Command-line
//! overrides are applied to a [`RawConfig`] before validation, so each rule is checked once, in
//! one place ([`Config::from_raw`]), however the values arrived. [`Config::to_toml`] writes the
//! effective configuration with every key explicit (what a recording attaches).

pub mod blackbox;
mod error;
pub mod foxglove;
pub mod publish;
pub mod zenoh;

use std::net::SocketAddr;

use contactd_fri::socket::IpNet;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

pub use blackbox::{BlackboxConfig, RawBlackbox, TriggerKind};
pub use error::ConfigError;
use error::invalid;
pub use foxglove::{FoxgloveChannel, FoxgloveConfig, RawFoxglove};
pub use publish::{PublishConfig, RawPublish, StaticDestination};
pub use zenoh::{RawZenoh, ZenohConfig};

// ---------------------------------------------------------------------------------------------
// Raw (serde) shapes: exactly the file's keys.

/// The file's shape: every key optional (absent = its default). Build one with
/// [`RawConfig::from_toml_str`] or [`RawConfig::default`], change what the command line
/// overrides, then validate it with [`Config::from_raw`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// `[fri]`.
    #[serde(default)]
    pub fri: RawFri,
    /// `[rt]`.
    #[serde(default)]
    pub rt: RawRt,
    /// `[classifier]`.
    #[serde(default)]
    pub classifier: RawClassifier,
    /// `[prior]`.
    #[serde(default)]
    pub prior: RawPrior,
    /// `[publish]`.
    #[serde(default)]
    pub publish: RawPublish,
    /// `[record]`.
    #[serde(default)]
    pub record: RawRecord,
    /// `[telemetry]`.
    #[serde(default)]
    pub telemetry: RawTelemetry,
    /// `[blackbox]`.
    #[serde(default)]
    pub blackbox: RawBlackbox,
    /// `[foxglove]`.
    #[serde(default)]
    pub foxglove: RawFoxglove,
    /// `[zenoh]`.
    #[serde(default)]
    pub zenoh: RawZenoh,
}

/// `[fri]` as written.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFri {
    /// `fri.listen`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub listen: Option<String>,
    /// `fri.allow`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub allow: Option<Vec<String>>,
    /// `fri.controller`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    /// `fri.recv_timeout_ms`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recv_timeout_ms: Option<i64>,
    /// `fri.watchdog_cycles`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub watchdog_cycles: Option<i64>,
    /// `fri.truth_phase_slot`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth_phase_slot: Option<i64>,
    /// `fri.cmd_flags`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cmd_flags: Option<i64>,
    /// `fri.dscp`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dscp: Option<i64>,
    /// `fri.priority`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub priority: Option<i64>,
    /// `fri.recv_buffer_bytes`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recv_buffer_bytes: Option<i64>,
}

/// `[rt]` as written.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawRt {
    /// `rt.sched_fifo_priority`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sched_fifo_priority: Option<i64>,
    /// `rt.cpu`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu: Option<i64>,
    /// `rt.mlockall`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mlockall: Option<bool>,
    /// `rt.require`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub require: Option<bool>,
    /// `rt.ring_capacity`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ring_capacity: Option<i64>,
}

/// `[classifier]` as written.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawClassifier {
    /// `classifier.model`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<PathBuf>,
}

/// `[prior]` as written.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPrior {
    /// `prior.model`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<PathBuf>,
    /// `prior.material`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
}

/// `[record]` as written.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawRecord {
    /// `record.path`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// `record.flush_interval_ms`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flush_interval_ms: Option<i64>,
    /// `record.attach_config`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub attach_config: Option<bool>,
    /// `record.attach_model`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub attach_model: Option<bool>,
    /// `record.classifier_encoding`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub classifier_encoding: Option<String>,
    /// `record.split_every_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split_every_s: Option<i64>,
    /// `record.split_bytes`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split_bytes: Option<i64>,
    /// `record.max_total_bytes`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_total_bytes: Option<i64>,
}

/// `[telemetry]` as written.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTelemetry {
    /// `telemetry.status_interval_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub status_interval_s: Option<f64>,
}

// ---------------------------------------------------------------------------------------------
// Typed, validated configuration.

/// `[fri]`: the FRI endpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct FriConfig {
    /// Where to bind (default `0.0.0.0:49938`).
    pub listen: SocketAddr,
    /// Source networks accepted (CIDR; a bare address is a /32 or /128); empty = any source.
    pub allow: Vec<IpNet>,
    /// The one controller source (IP:port) the session takes up; `None` = the first source
    /// that sends, and after a watchdog loss the next one.
    pub controller: Option<SocketAddr>,
    /// Longest blocking receive, bounding shutdown latency (1..=1000 ms, default 100).
    pub recv_timeout: Duration,
    /// Silent cycles before "controller lost" (1..=100, default 3).
    pub watchdog_cycles: u32,
    /// KRL int slot carrying the ground-truth phase (`$FRI_TO_INT[n]`, 1..=16, default 8).
    pub truth_phase_slot: u8,
    /// `cmdFlags` sent in every reply (constant for the whole session).
    pub cmd_flags: u32,
    /// DSCP of replies (0..=63, default 46 = EF).
    pub dscp: u8,
    /// SO_PRIORITY of replies (0..=6, default 6).
    pub priority: u8,
    /// SO_RCVBUF request in bytes (0 = kernel default; else 1024..=1048576, default 16384).
    pub recv_buffer_bytes: usize,
}

/// `[rt]`: real-time thread setup.
#[derive(Clone, Debug, PartialEq)]
pub struct RtConfig {
    /// SCHED_FIFO priority 1..=99 for the FRI thread (default 80); `None` = SCHED_OTHER
    /// (`rt.sched_fifo_priority = 0`, the opt-out).
    pub sched_fifo_priority: Option<u8>,
    /// CPU core to pin the FRI thread to; `None` = no pinning.
    pub cpu: Option<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` before the loop (default true).
    pub mlockall: bool,
    /// Refuse to run when any real-time request is refused (default false: warn and run).
    pub require: bool,
    /// Capacity of each ring in samples (64..=1048576, default 8192).
    pub ring_capacity: usize,
}

/// `[classifier]`.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ClassifierConfig {
    /// Model file; `None` = no contact state (the daemon still answers and records).
    pub model: Option<PathBuf>,
}

/// `[prior]`: the behaviour prior (expected wrench and deviation per sample in contact).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct PriorConfig {
    /// Prior model (JSON from `contactd prior train`); `None` = no prior.
    pub model: Option<PathBuf>,
    /// Material the prior is asked about (a name in the model's material list; matched
    /// case-insensitively when the model is loaded). `None` is fine for a single-material model.
    pub material: Option<String>,
}

/// `[record]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordConfig {
    /// MCAP output; `None` = no recording.
    pub path: Option<PathBuf>,
    /// Flush period (10..=500 ms, default 250): bounds what a crash can lose.
    pub flush_interval: Duration,
    /// Attach the config text to the MCAP.
    pub attach_config: bool,
    /// Attach the model JSON to the MCAP.
    pub attach_model: bool,
    /// How the per-sample classifier output is recorded (default [`ClassifierEncoding::Cdr`]).
    pub classifier_encoding: ClassifierEncoding,
    /// Start a new file after this much time (1..=604800 s); `None` (0 in the file) = never.
    pub split_every: Option<Duration>,
    /// Start a new file once it holds this many bytes (65536..=2^40); `None` (0) = never.
    pub split_bytes: Option<u64>,
    /// Remove the oldest files of the set while they hold more than this in total (needs a
    /// split; at least twice `split_bytes`); `None` (0) = no cap.
    pub max_total_bytes: Option<u64>,
}

/// `record.classifier_encoding`: the layout of the per-sample classifier channels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ClassifierEncoding {
    /// `"cdr"`: one `contactd_msgs/msg/ClassifierOutput` per sample on `/classifier/output`
    /// (`f32` values), the truth label on `/phase/label` only when it changes.
    #[default]
    Cdr,
    /// `"json"`: `lwr.PhaseLikelihoods` and `lwr.PhaseDecision` per sample on
    /// `/classifier/likelihoods` and `/classifier/decision` (`f64` values) and a truth label
    /// per sample: the layout of earlier versions, for consumers that expect it.
    Json,
}

impl ClassifierEncoding {
    /// The config file's spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            ClassifierEncoding::Cdr => "cdr",
            ClassifierEncoding::Json => "json",
        }
    }
}

/// `[telemetry]`.
#[derive(Clone, Debug, PartialEq)]
pub struct TelemetryConfig {
    /// Period of the status line; `None` (0 in the file) = no status line.
    pub status_interval: Option<Duration>,
}

/// The whole validated configuration (`Default` = every key at its default). Only
/// [`Config::from_raw`] (and the loaders built on it) make one, and it cannot be changed
/// afterwards: read it through its section getters.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Config {
    pub(crate) fri: FriConfig,
    pub(crate) rt: RtConfig,
    pub(crate) classifier: ClassifierConfig,
    pub(crate) prior: PriorConfig,
    pub(crate) publish: PublishConfig,
    pub(crate) record: RecordConfig,
    pub(crate) telemetry: TelemetryConfig,
    pub(crate) blackbox: BlackboxConfig,
    pub(crate) foxglove: FoxgloveConfig,
    pub(crate) zenoh: ZenohConfig,
}

impl Config {
    /// `[fri]`.
    pub fn fri(&self) -> &FriConfig {
        &self.fri
    }
    /// `[rt]`.
    pub fn rt(&self) -> &RtConfig {
        &self.rt
    }
    /// `[classifier]`.
    pub fn classifier(&self) -> &ClassifierConfig {
        &self.classifier
    }
    /// `[prior]`.
    pub fn prior(&self) -> &PriorConfig {
        &self.prior
    }
    /// `[publish]` (the publisher's own section).
    pub fn publish(&self) -> &PublishConfig {
        &self.publish
    }
    /// `[record]`.
    pub fn record(&self) -> &RecordConfig {
        &self.record
    }
    /// `[blackbox]`.
    pub fn blackbox(&self) -> &BlackboxConfig {
        &self.blackbox
    }
    /// `[foxglove]`.
    pub fn foxglove(&self) -> &FoxgloveConfig {
        &self.foxglove
    }
    /// `[zenoh]`.
    pub fn zenoh(&self) -> &ZenohConfig {
        &self.zenoh
    }
    /// `[telemetry]`.
    pub fn telemetry(&self) -> &TelemetryConfig {
        &self.telemetry
    }
}

impl Default for FriConfig {
    fn default() -> Self {
        FriConfig {
            listen: SocketAddr::from(([0, 0, 0, 0], contactd_fri::DEFAULT_PORT)),
            allow: Vec::new(),
            controller: None,
            recv_timeout: Duration::from_millis(DEFAULT_RECV_TIMEOUT_MS as u64),
            watchdog_cycles: DEFAULT_WATCHDOG_CYCLES as u32,
            truth_phase_slot: DEFAULT_TRUTH_SLOT as u8,
            cmd_flags: 0,
            dscp: DEFAULT_DSCP as u8,
            priority: DEFAULT_PRIORITY as u8,
            recv_buffer_bytes: DEFAULT_RECV_BUFFER as usize,
        }
    }
}

impl Default for RtConfig {
    fn default() -> Self {
        RtConfig {
            sched_fifo_priority: Some(DEFAULT_FIFO_PRIORITY as u8),
            cpu: None,
            mlockall: true,
            require: false,
            ring_capacity: DEFAULT_RING_CAPACITY as usize,
        }
    }
}

impl Default for RecordConfig {
    fn default() -> Self {
        RecordConfig {
            path: None,
            flush_interval: Duration::from_millis(DEFAULT_FLUSH_MS as u64),
            attach_config: true,
            attach_model: true,
            classifier_encoding: ClassifierEncoding::Cdr,
            split_every: None,
            split_bytes: None,
            max_total_bytes: None,
        }
    }
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        TelemetryConfig {
            status_interval: Some(Duration::from_secs_f64(DEFAULT_STATUS_S)),
        }
    }
}

const DEFAULT_RECV_TIMEOUT_MS: i64 = 100;
const DEFAULT_WATCHDOG_CYCLES: i64 = 3;
const DEFAULT_TRUTH_SLOT: i64 = 8;
const DEFAULT_DSCP: i64 = 46;
const DEFAULT_PRIORITY: i64 = 6;
const DEFAULT_RECV_BUFFER: i64 = 16_384;
const DEFAULT_RING_CAPACITY: i64 = 8192;
/// SCHED_FIFO priority of the FRI thread: above the kernel's threaded IRQ handlers (50), so a
/// softirq storm cannot delay a reply, and below the watchdog/migration threads (99).
const DEFAULT_FIFO_PRIORITY: i64 = 80;
const DEFAULT_FLUSH_MS: i64 = 250;
const DEFAULT_STATUS_S: f64 = 10.0;

impl RawConfig {
    /// Reads a config file (not validated yet).
    ///
    /// # Errors
    /// [`ConfigError::Io`] or [`ConfigError::Parse`].
    pub fn load(path: &Path) -> Result<RawConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.to_owned(),
            error,
        })?;
        RawConfig::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses TOML text (not validated yet); `origin` names it in errors.
    ///
    /// # Errors
    /// [`ConfigError::Parse`] with line and column.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<RawConfig, ConfigError> {
        toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
            ConfigError::Parse {
                path: origin.to_owned(),
                line,
                column,
                message: e.message().trim().to_owned(),
            }
        })
    }
}

impl Config {
    /// Reads and validates a config file.
    ///
    /// # Errors
    /// As [`RawConfig::load`] and [`Config::from_raw`].
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Config::from_raw(RawConfig::load(path)?)
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    ///
    /// # Errors
    /// As [`RawConfig::from_toml_str`] and [`Config::from_raw`].
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        Config::from_raw(RawConfig::from_toml_str(text, origin)?)
    }

    /// Validates every key: the one place each rule lives.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first bad key, its value and the valid range.
    pub fn from_raw(raw: RawConfig) -> Result<Config, ConfigError> {
        validate(raw)
    }

    /// The effective configuration with every key explicit: validating it again gives this
    /// `Config` back.
    pub fn to_raw(&self) -> RawConfig {
        let f = &self.fri;
        RawConfig {
            fri: RawFri {
                listen: Some(f.listen.to_string()),
                allow: Some(f.allow.iter().map(IpNet::to_string).collect()),
                controller: f.controller.map(|a| a.to_string()),
                recv_timeout_ms: Some(f.recv_timeout.as_millis() as i64),
                watchdog_cycles: Some(i64::from(f.watchdog_cycles)),
                truth_phase_slot: Some(i64::from(f.truth_phase_slot)),
                cmd_flags: Some(i64::from(f.cmd_flags)),
                dscp: Some(i64::from(f.dscp)),
                priority: Some(i64::from(f.priority)),
                recv_buffer_bytes: Some(f.recv_buffer_bytes as i64),
            },
            rt: RawRt {
                sched_fifo_priority: Some(self.rt.sched_fifo_priority.map_or(0, i64::from)),
                cpu: self.rt.cpu.map(|c| c as i64),
                mlockall: Some(self.rt.mlockall),
                require: Some(self.rt.require),
                ring_capacity: Some(self.rt.ring_capacity as i64),
            },
            classifier: RawClassifier {
                model: self.classifier.model.clone(),
            },
            prior: RawPrior {
                model: self.prior.model.clone(),
                material: self.prior.material.clone(),
            },
            publish: self.publish.section().clone(),
            record: RawRecord {
                path: self.record.path.clone(),
                flush_interval_ms: Some(self.record.flush_interval.as_millis() as i64),
                attach_config: Some(self.record.attach_config),
                attach_model: Some(self.record.attach_model),
                classifier_encoding: Some(self.record.classifier_encoding.as_str().to_owned()),
                split_every_s: Some(self.record.split_every.map_or(0, |d| d.as_secs() as i64)),
                split_bytes: Some(self.record.split_bytes.map_or(0, |b| b as i64)),
                max_total_bytes: Some(self.record.max_total_bytes.map_or(0, |b| b as i64)),
            },
            telemetry: RawTelemetry {
                status_interval_s: Some(
                    self.telemetry
                        .status_interval
                        .map_or(0.0, |d| d.as_secs_f64()),
                ),
            },
            blackbox: self.blackbox.to_raw(),
            foxglove: self.foxglove.to_raw(),
            zenoh: self.zenoh.to_raw(),
        }
    }

    /// [`Config::to_raw`] as TOML text (what a recording attaches as `contactd.toml`).
    pub fn to_toml(&self) -> String {
        // Plain strings, numbers, booleans and arrays always serialise; an empty string would
        // only stand for an impossible error.
        toml::to_string(&self.to_raw()).unwrap_or_default()
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text.as_bytes()[..offset];
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let col = offset
        - before
            .iter()
            .rposition(|&b| b == b'\n')
            .map_or(0, |p| p + 1)
        + 1;
    (line, col)
}

fn int_in(key: &str, v: Option<i64>, default: i64, lo: i64, hi: i64) -> Result<i64, ConfigError> {
    let v = v.unwrap_or(default);
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(invalid(
            key,
            v,
            &format!("expected an integer in {lo}..={hi}"),
        ))
    }
}

fn validate(raw: RawConfig) -> Result<Config, ConfigError> {
    let f = raw.fri;
    let listen_text = f.listen.unwrap_or_else(|| "0.0.0.0:49938".to_owned());
    let listen: SocketAddr = listen_text.parse().map_err(|_| {
        invalid(
            "fri.listen",
            format!("{listen_text:?}"),
            "expected IP:PORT, e.g. \"0.0.0.0:49938\"",
        )
    })?;
    let mut allow = Vec::new();
    for (i, a) in f.allow.unwrap_or_default().iter().enumerate() {
        let net = contactd_fri::socket::parse_network(a).ok_or_else(|| {
            invalid(
                &format!("fri.allow[{i}]"),
                format!("{a:?}"),
                "expected an IP address or a network in CIDR notation, e.g. \"192.168.0.10\" or \"10.0.0.0/24\"",
            )
        })?;
        allow.push(net);
    }
    let controller = match &f.controller {
        None => None,
        Some(text) => {
            let a: SocketAddr = text.trim().parse().map_err(|_| {
                invalid(
                    "fri.controller",
                    format!("{text:?}"),
                    "expected the controller's IP:PORT, e.g. \"192.168.0.10:49001\" (or omit the key)",
                )
            })?;
            if !contactd_fri::socket::allowed(&allow, a.ip()) {
                return Err(invalid(
                    "fri.controller",
                    format!("{text:?}"),
                    "is outside fri.allow: no datagram of it would ever arrive",
                ));
            }
            Some(a)
        }
    };
    let recv_timeout_ms = int_in(
        "fri.recv_timeout_ms",
        f.recv_timeout_ms,
        DEFAULT_RECV_TIMEOUT_MS,
        1,
        1000,
    )?;
    let watchdog_cycles = int_in(
        "fri.watchdog_cycles",
        f.watchdog_cycles,
        DEFAULT_WATCHDOG_CYCLES,
        1,
        100,
    )?;
    let truth_phase_slot = int_in(
        "fri.truth_phase_slot",
        f.truth_phase_slot,
        DEFAULT_TRUTH_SLOT,
        1,
        16,
    )?;
    let cmd_flags = int_in("fri.cmd_flags", f.cmd_flags, 0, 0, i64::from(u32::MAX))?;
    let unsupported = (cmd_flags as u32) & !contactd_fri::wire::cmd_flags::SUPPORTED;
    if unsupported != 0 {
        return Err(invalid(
            "fri.cmd_flags",
            format!("{cmd_flags:#06x}"),
            &format!(
                "bits {unsupported:#06x} are not FRI cmdFlags (supported mask {:#06x})",
                contactd_fri::wire::cmd_flags::SUPPORTED
            ),
        ));
    }
    let dscp = int_in("fri.dscp", f.dscp, DEFAULT_DSCP, 0, 63)?;
    let priority = int_in("fri.priority", f.priority, DEFAULT_PRIORITY, 0, 6)?;
    let recv_buffer_bytes = f.recv_buffer_bytes.unwrap_or(DEFAULT_RECV_BUFFER);
    if recv_buffer_bytes != 0 && !(1024..=1_048_576).contains(&recv_buffer_bytes) {
        return Err(invalid(
            "fri.recv_buffer_bytes",
            recv_buffer_bytes,
            "expected 0 (kernel default) or an integer in 1024..=1048576",
        ));
    }

    let r = raw.rt;
    // 0 is the opt-out (SCHED_OTHER); absent means the default priority.
    let sched_fifo_priority = match int_in(
        "rt.sched_fifo_priority",
        r.sched_fifo_priority,
        DEFAULT_FIFO_PRIORITY,
        0,
        99,
    )? {
        0 => None,
        p => Some(p as u8),
    };
    let cpu = match r.cpu {
        None => None,
        Some(c) => Some(int_in("rt.cpu", Some(c), 0, 0, 4095)? as usize),
    };
    let ring_capacity = int_in(
        "rt.ring_capacity",
        r.ring_capacity,
        DEFAULT_RING_CAPACITY,
        64,
        1_048_576,
    )?;

    let rec = raw.record;
    let flush_ms = int_in(
        "record.flush_interval_ms",
        rec.flush_interval_ms,
        DEFAULT_FLUSH_MS,
        10,
        500,
    )?;
    if let Some(p) = &rec.path
        && p.as_os_str().is_empty()
    {
        return Err(invalid(
            "record.path",
            "\"\"",
            "expected a file path (or omit the key)",
        ));
    }
    let classifier_encoding = match rec.classifier_encoding.as_deref() {
        None | Some("cdr") => ClassifierEncoding::Cdr,
        Some("json") => ClassifierEncoding::Json,
        Some(other) => {
            return Err(invalid(
                "record.classifier_encoding",
                format!("{other:?}"),
                "expected \"cdr\" (compact, one message per sample) or \"json\" (the earlier layout)",
            ));
        }
    };
    let zero_or =
        |key: &str, v: Option<i64>, lo: i64, hi: i64| -> Result<Option<u64>, ConfigError> {
            match v.unwrap_or(0) {
                0 => Ok(None),
                v if (lo..=hi).contains(&v) => Ok(Some(v as u64)),
                v => Err(invalid(
                    key,
                    v,
                    &format!("expected 0 (off) or an integer in {lo}..={hi}"),
                )),
            }
        };
    let split_every_s = zero_or("record.split_every_s", rec.split_every_s, 1, 604_800)?;
    let split_bytes = zero_or("record.split_bytes", rec.split_bytes, 65_536, 1 << 40)?;
    let max_total_bytes = zero_or(
        "record.max_total_bytes",
        rec.max_total_bytes,
        131_072,
        1 << 50,
    )?;
    if let Some(cap) = max_total_bytes {
        if split_every_s.is_none() && split_bytes.is_none() {
            return Err(invalid(
                "record.max_total_bytes",
                cap,
                "needs record.split_every_s or record.split_bytes: one endless file cannot be trimmed",
            ));
        }
        if let Some(b) = split_bytes
            && cap < 2 * b
        {
            return Err(invalid(
                "record.max_total_bytes",
                cap,
                &format!("expected at least twice record.split_bytes ({})", 2 * b),
            ));
        }
    }
    if let Some(p) = &raw.classifier.model
        && p.as_os_str().is_empty()
    {
        return Err(invalid(
            "classifier.model",
            "\"\"",
            "expected a file path (or omit the key)",
        ));
    }

    if let Some(p) = &raw.prior.model
        && p.as_os_str().is_empty()
    {
        return Err(invalid(
            "prior.model",
            "\"\"",
            "expected a file path (or omit the key)",
        ));
    }
    if let Some(m) = &raw.prior.material
        && (m.trim().is_empty() || m.len() > 64)
    {
        return Err(invalid(
            "prior.material",
            format!("{m:?}"),
            "expected a material name of the prior model, e.g. \"shore30\" (or omit the key)",
        ));
    }
    // The one place this rule lives: the CLI's --prior-material arrives here too.
    if raw.prior.material.is_some() && raw.prior.model.is_none() {
        return Err(invalid(
            "prior.material",
            format!("{:?}", raw.prior.material.as_deref().unwrap_or("")),
            "needs prior.model too (on the command line, --prior-material needs --prior): the material is looked up in that model",
        ));
    }

    let status = raw.telemetry.status_interval_s.unwrap_or(DEFAULT_STATUS_S);
    if !status.is_finite() || !(status == 0.0 || (0.1..=3600.0).contains(&status)) {
        return Err(invalid(
            "telemetry.status_interval_s",
            status,
            "expected 0 (off) or a number of seconds in 0.1..=3600",
        ));
    }

    let publish = raw.publish.validate()?;
    let blackbox = raw.blackbox.validate()?;
    let foxglove = raw.foxglove.validate()?;
    let zenoh = raw.zenoh.validate()?;

    Ok(Config {
        fri: FriConfig {
            listen,
            allow,
            controller,
            recv_timeout: Duration::from_millis(recv_timeout_ms as u64),
            watchdog_cycles: watchdog_cycles as u32,
            truth_phase_slot: truth_phase_slot as u8,
            cmd_flags: cmd_flags as u32,
            dscp: dscp as u8,
            priority: priority as u8,
            recv_buffer_bytes: recv_buffer_bytes as usize,
        },
        rt: RtConfig {
            sched_fifo_priority,
            cpu,
            mlockall: r.mlockall.unwrap_or(true),
            require: r.require.unwrap_or(false),
            ring_capacity: ring_capacity as usize,
        },
        classifier: ClassifierConfig {
            model: raw.classifier.model,
        },
        prior: PriorConfig {
            model: raw.prior.model,
            material: raw.prior.material,
        },
        publish,
        record: RecordConfig {
            path: rec.path,
            flush_interval: Duration::from_millis(flush_ms as u64),
            attach_config: rec.attach_config.unwrap_or(true),
            attach_model: rec.attach_model.unwrap_or(true),
            classifier_encoding,
            split_every: split_every_s.map(Duration::from_secs),
            split_bytes,
            max_total_bytes,
        },
        telemetry: TelemetryConfig {
            status_interval: (status > 0.0).then(|| Duration::from_secs_f64(status)),
        },
        blackbox,
        foxglove,
        zenoh,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_documented_defaults() {
        let c = Config::from_toml_str("", "t").unwrap();
        let d = Config::default();
        assert_eq!(c.fri, d.fri);
        assert_eq!(c.rt, d.rt);
        assert_eq!(c.record, d.record);
        assert_eq!(c.telemetry, d.telemetry);
        assert_eq!(c.fri.listen, "0.0.0.0:49938".parse().unwrap());
        assert_eq!(c.fri.watchdog_cycles, 3);
        assert_eq!(c.fri.truth_phase_slot, 8);
        assert_eq!(c.rt.ring_capacity, 8192);
        assert!(c.record.flush_interval <= Duration::from_millis(500));
        assert_eq!(c.telemetry.status_interval, Some(Duration::from_secs(10)));
    }

    #[test]
    fn shipped_config_file_validates() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/contactd.toml");
        let c = Config::load(&path).unwrap();
        assert_eq!(c.fri.watchdog_cycles, 3);
    }

    #[test]
    fn unknown_key_is_named_with_its_line() {
        let e = Config::from_toml_str("[fri]\nlisten = \"0.0.0.0:1\"\nwatchdog = 3\n", "f.toml")
            .unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("f.toml:3:"), "{msg}");
        assert!(msg.contains("watchdog"), "{msg}");
    }

    #[test]
    fn out_of_range_names_key_value_and_range() {
        let e = Config::from_toml_str("[fri]\nwatchdog_cycles = 0\n", "t").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("fri.watchdog_cycles"), "{msg}");
        assert!(msg.contains("= 0"), "{msg}");
        assert!(msg.contains("1..=100"), "{msg}");
        let e = Config::from_toml_str("[rt]\nsched_fifo_priority = 120\n", "t").unwrap_err();
        assert!(e.to_string().contains("rt.sched_fifo_priority"));
    }

    /// Real-time is asked for unless the config opts out, and the opt-out survives the round
    /// trip through the effective config attached to recordings.
    #[test]
    fn realtime_is_the_default_and_zero_opts_out() {
        let d = Config::from_toml_str("", "t").unwrap();
        assert_eq!(d.rt().sched_fifo_priority, Some(80));
        assert!(d.rt().mlockall && !d.rt().require);
        let off = Config::from_toml_str("[rt]\nsched_fifo_priority = 0\nmlockall = false\n", "t")
            .unwrap();
        assert_eq!(off.rt().sched_fifo_priority, None);
        assert!(!off.rt().mlockall);
        let again = Config::from_toml_str(&off.to_toml(), "t").unwrap();
        assert_eq!(again.rt(), off.rt());
    }

    #[test]
    fn bad_address_is_named() {
        let e =
            Config::from_toml_str("[fri]\nallow = [\"10.0.0.1\", \"nope\"]\n", "t").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("fri.allow[1]") && msg.contains("nope"),
            "{msg}"
        );
    }

    #[test]
    fn allow_takes_networks_and_addresses_and_controller_is_checked() {
        let c = Config::from_toml_str(
            "[fri]\nallow = [\"10.0.0.0/24\", \"192.168.0.10\", \"fd00::/8\", \"::1\"]\ncontroller = \"10.0.0.7:49001\"\n",
            "t",
        )
        .unwrap();
        let shown: Vec<String> = c.fri.allow.iter().map(ToString::to_string).collect();
        assert_eq!(
            shown,
            ["10.0.0.0/24", "192.168.0.10/32", "fd00::/8", "::1/128"]
        );
        assert_eq!(c.fri.controller, Some("10.0.0.7:49001".parse().unwrap()));
        // The effective config round-trips.
        assert_eq!(Config::from_raw(c.to_raw()).unwrap(), c);
        let e = Config::from_toml_str("[fri]\nallow = [\"10.0.0.0/33\"]\n", "t").unwrap_err();
        assert!(e.to_string().contains("fri.allow[0]"), "{e}");
        let e = Config::from_toml_str("[fri]\ncontroller = \"10.0.0.7\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("fri.controller"), "{e}");
        let e = Config::from_toml_str(
            "[fri]\nallow = [\"10.0.0.0/24\"]\ncontroller = \"10.0.1.7:1\"\n",
            "t",
        )
        .unwrap_err();
        assert!(e.to_string().contains("outside fri.allow"), "{e}");
    }

    #[test]
    fn prior_section_is_parsed_and_checked() {
        let c = Config::from_toml_str(
            "[prior]\nmodel = \"config/models/prior.json\"\nmaterial = \"shore6\"\n",
            "t",
        )
        .unwrap();
        assert_eq!(
            c.prior.model.as_deref(),
            Some(Path::new("config/models/prior.json"))
        );
        assert_eq!(c.prior.material.as_deref(), Some("shore6"));
        assert_eq!(Config::default().prior, PriorConfig::default());
        let e = Config::from_toml_str("[prior]\nmodel = \"\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("prior.model"), "{e}");
        let e = Config::from_toml_str("[prior]\nmodel = \"p.json\"\nmaterial = \" \"\n", "t")
            .unwrap_err();
        assert!(e.to_string().contains("prior.material"), "{e}");
        let e = Config::from_toml_str("[prior]\nmaterial = \"shore30\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("needs prior.model"), "{e}");
        let e = Config::from_toml_str("[prior]\nmodell = \"p.json\"\n", "f.toml").unwrap_err();
        assert!(e.to_string().contains("modell"), "{e}");
    }

    #[test]
    fn record_split_keys_are_checked() {
        let c = Config::from_toml_str(
            "[record]\nsplit_every_s = 600\nsplit_bytes = 1048576\nmax_total_bytes = 10485760\nclassifier_encoding = \"json\"\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.record.split_every, Some(Duration::from_secs(600)));
        assert_eq!(c.record.split_bytes, Some(1 << 20));
        assert_eq!(c.record.max_total_bytes, Some(10 << 20));
        assert_eq!(c.record.classifier_encoding, ClassifierEncoding::Json);
        assert_eq!(Config::from_raw(c.to_raw()).unwrap(), c);
        let d = Config::default();
        assert_eq!(Config::from_raw(d.to_raw()).unwrap(), d);
        for (text, key) in [
            ("split_every_s = -1", "record.split_every_s"),
            ("split_bytes = 100", "record.split_bytes"),
            ("max_total_bytes = 1048576", "needs record.split_every_s"),
            (
                "split_bytes = 1048576\nmax_total_bytes = 1048576",
                "twice record.split_bytes",
            ),
            (
                "classifier_encoding = \"protobuf\"",
                "record.classifier_encoding",
            ),
        ] {
            let e = Config::from_toml_str(&format!("[record]\n{text}\n"), "t").unwrap_err();
            assert!(e.to_string().contains(key), "{text}: {e}");
        }
    }

    #[test]
    fn line_col_counts_from_one() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }
}
