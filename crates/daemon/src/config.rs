//! The daemon's configuration: `config/contactd.toml` parsed into raw structs with
//! `deny_unknown_fields`, then validated into typed values.
//!
//! Contract: [`Config::from_toml_str`] and [`Config::load`] never panic. Every error says where:
//! a TOML syntax or type error gives file, line and column and the parser's message (an unknown
//! key is named there); a value out of range gives the dotted key, the value and the valid
//! range ([`ConfigError::Invalid`]). Every key has a default, so an empty file is a valid
//! configuration. The `[publish]` section is the publisher's own
//! [`PublishConfig`](crate::publish::PublishConfig), validated by it.

use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::publish::PublishConfig;

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, wrong type or unknown key.
    #[error("config {path}:{line}:{column}: {message}")]
    Parse {
        /// The file (or `<string>`).
        path: String,
        /// 1-based line of the offending text.
        line: usize,
        /// 1-based column of the offending text.
        column: usize,
        /// The parser's message (names an unknown key and lists the expected ones).
        message: String,
    },
    /// A value outside its valid range.
    #[error("config key `{key}` = {value}: {expected}")]
    Invalid {
        /// Dotted key, e.g. `fri.watchdog_cycles`.
        key: String,
        /// The value as written.
        value: String,
        /// The valid range or form.
        expected: String,
    },
    /// The `[publish]` section was refused by the publisher.
    #[error("config [publish]: {0}")]
    Publish(String),
}

fn invalid(key: &str, value: impl std::fmt::Display, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.to_owned(),
        value: value.to_string(),
        expected: expected.to_owned(),
    }
}

// ---------------------------------------------------------------------------------------------
// Raw (serde) shapes: exactly the file's keys.

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    #[serde(default)]
    fri: RawFri,
    #[serde(default)]
    rt: RawRt,
    #[serde(default)]
    classifier: RawClassifier,
    #[serde(default)]
    prior: RawPrior,
    #[serde(default)]
    publish: PublishConfig,
    #[serde(default)]
    record: RawRecord,
    #[serde(default)]
    telemetry: RawTelemetry,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFri {
    listen: Option<String>,
    allow: Option<Vec<String>>,
    recv_timeout_ms: Option<i64>,
    watchdog_cycles: Option<i64>,
    truth_phase_slot: Option<i64>,
    cmd_flags: Option<i64>,
    dscp: Option<i64>,
    priority: Option<i64>,
    recv_buffer_bytes: Option<i64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRt {
    sched_fifo_priority: Option<i64>,
    cpu: Option<i64>,
    mlockall: Option<bool>,
    ring_capacity: Option<i64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClassifier {
    model: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPrior {
    model: Option<PathBuf>,
    material: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRecord {
    path: Option<PathBuf>,
    flush_interval_ms: Option<i64>,
    attach_config: Option<bool>,
    attach_model: Option<bool>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTelemetry {
    status_interval_s: Option<f64>,
}

// ---------------------------------------------------------------------------------------------
// Typed, validated configuration.

/// `[fri]`: the FRI endpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct FriConfig {
    /// Where to bind (default `0.0.0.0:49938`).
    pub listen: SocketAddr,
    /// Controller IPs accepted; empty = any source.
    pub allow: Vec<IpAddr>,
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
    /// SCHED_FIFO priority 1..=99 for the FRI thread; `None` = leave SCHED_OTHER.
    pub sched_fifo_priority: Option<u8>,
    /// CPU core to pin the FRI thread to; `None` = no pinning.
    pub cpu: Option<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` before the loop.
    pub mlockall: bool,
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
}

/// `[telemetry]`.
#[derive(Clone, Debug, PartialEq)]
pub struct TelemetryConfig {
    /// Period of the status line; `None` (0 in the file) = no status line.
    pub status_interval: Option<Duration>,
}

/// The whole validated configuration (`Default` = every key at its default).
#[derive(Clone, Debug, Default)]
pub struct Config {
    /// `[fri]`.
    pub fri: FriConfig,
    /// `[rt]`.
    pub rt: RtConfig,
    /// `[classifier]`.
    pub classifier: ClassifierConfig,
    /// `[prior]`.
    pub prior: PriorConfig,
    /// `[publish]` (the publisher's own section).
    pub publish: PublishConfig,
    /// `[record]`.
    pub record: RecordConfig,
    /// `[telemetry]`.
    pub telemetry: TelemetryConfig,
    /// The TOML text this came from (attached to recordings); `None` when built in code.
    pub source_text: Option<String>,
}

impl Default for FriConfig {
    fn default() -> Self {
        FriConfig {
            listen: SocketAddr::from(([0, 0, 0, 0], contactd_fri::DEFAULT_PORT)),
            allow: Vec::new(),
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
            sched_fifo_priority: None,
            cpu: None,
            mlockall: false,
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
const DEFAULT_FLUSH_MS: i64 = 250;
const DEFAULT_STATUS_S: f64 = 10.0;

impl Config {
    /// Overrides `publish.listen` (the `--publish-listen` flag).
    pub fn set_publish_listen(&mut self, addr: SocketAddr) {
        self.publish.listen = addr;
    }

    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        Config::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
            ConfigError::Parse {
                path: origin.to_owned(),
                line,
                column,
                message: e.message().trim().to_owned(),
            }
        })?;
        let mut cfg = validate(raw)?;
        cfg.source_text = Some(text.to_owned());
        Ok(cfg)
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
        let ip: IpAddr = a.parse().map_err(|_| {
            invalid(
                &format!("fri.allow[{i}]"),
                format!("{a:?}"),
                "expected an IP address, e.g. \"192.168.0.10\"",
            )
        })?;
        allow.push(ip);
    }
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
    let sched_fifo_priority = match r.sched_fifo_priority {
        None => None,
        Some(p) => Some(int_in("rt.sched_fifo_priority", Some(p), 0, 1, 99)? as u8),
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
    if raw.prior.material.is_some() && raw.prior.model.is_none() {
        return Err(invalid(
            "prior.material",
            format!("{:?}", raw.prior.material.as_deref().unwrap_or("")),
            "needs prior.model (the material is looked up in that model)",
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

    raw.publish
        .validate()
        .map_err(|e| ConfigError::Publish(e.to_string()))?;

    Ok(Config {
        fri: FriConfig {
            listen,
            allow,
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
            mlockall: r.mlockall.unwrap_or(false),
            ring_capacity: ring_capacity as usize,
        },
        classifier: ClassifierConfig {
            model: raw.classifier.model,
        },
        prior: PriorConfig {
            model: raw.prior.model,
            material: raw.prior.material,
        },
        publish: raw.publish,
        record: RecordConfig {
            path: rec.path,
            flush_interval: Duration::from_millis(flush_ms as u64),
            attach_config: rec.attach_config.unwrap_or(true),
            attach_model: rec.attach_model.unwrap_or(true),
        },
        telemetry: TelemetryConfig {
            status_interval: (status > 0.0).then(|| Duration::from_secs_f64(status)),
        },
        source_text: None,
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
    fn line_col_counts_from_one() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }
}
