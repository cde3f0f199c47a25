//! `[blackbox]`: the flight recorder's section of `config/contactd.toml` (`docs/blackbox.md`).
//!
//! Every key has a default; unknown keys are refused by serde; [`RawBlackbox::validate`] checks
//! ranges, names the key, the value and the valid range on error, and is the only way to get a
//! [`BlackboxConfig`].

use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::error::ConfigError;

/// What can start a dump (`blackbox.triggers`); the spelling is the file's and the dump's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TriggerKind {
    /// The controller's quality went down (PERFECT → OK, OK → BAD, ...).
    QualityDrop,
    /// CMD → MON (the KRC left command mode, an orderly `friStop` included).
    Fallback,
    /// The watchdog declared the controller lost.
    Lost,
    /// The controller's sequence counter skipped measurements.
    Gap,
    /// A reply left later than `blackbox.late_reply_us` after its measurement arrived.
    LateReply,
    /// A measurement arrived more than `blackbox.late_cycle_us` after the previous one plus the
    /// controller's period (the daemon stalled, or the network held datagrams back).
    LateCycle,
    /// A datagram failed parsing (wrong size, id, version, ...).
    Rejected,
    /// A datagram from an allowed source other than the session's controller.
    OtherSource,
    /// The classifier called a sample unknown contact (rising edge).
    Unknown,
    /// An operator asked: SIGUSR1 to `contactd run`, or `DaemonHandle::request_dump`.
    Request,
}

impl TriggerKind {
    /// Every kind, in the documented order.
    pub const ALL: [TriggerKind; 10] = [
        TriggerKind::QualityDrop,
        TriggerKind::Fallback,
        TriggerKind::Lost,
        TriggerKind::Gap,
        TriggerKind::LateReply,
        TriggerKind::LateCycle,
        TriggerKind::Rejected,
        TriggerKind::OtherSource,
        TriggerKind::Unknown,
        TriggerKind::Request,
    ];

    /// The config file's (and the dump file name's) spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            TriggerKind::QualityDrop => "quality_drop",
            TriggerKind::Fallback => "fallback",
            TriggerKind::Lost => "lost",
            TriggerKind::Gap => "gap",
            TriggerKind::LateReply => "late_reply",
            TriggerKind::LateCycle => "late_cycle",
            TriggerKind::Rejected => "rejected",
            TriggerKind::OtherSource => "other_source",
            TriggerKind::Unknown => "unknown",
            TriggerKind::Request => "request",
        }
    }

    /// Parses [`TriggerKind::as_str`].
    pub fn parse(s: &str) -> Option<TriggerKind> {
        TriggerKind::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// Bit of this kind in [`BlackboxConfig::triggers`].
    pub const fn bit(self) -> u16 {
        1 << (self as u16)
    }
}

/// `[blackbox]` as written (absent keys take their defaults).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBlackbox {
    /// `blackbox.enabled`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    /// `blackbox.dir`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dir: Option<PathBuf>,
    /// `blackbox.history_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub history_s: Option<f64>,
    /// `blackbox.post_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub post_s: Option<f64>,
    /// `blackbox.rate_hz`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<i64>,
    /// `blackbox.late_reply_us`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub late_reply_us: Option<i64>,
    /// `blackbox.late_cycle_us`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub late_cycle_us: Option<i64>,
    /// `blackbox.min_interval_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_interval_s: Option<f64>,
    /// `blackbox.max_dumps`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_dumps: Option<i64>,
    /// `blackbox.max_bytes`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_bytes: Option<i64>,
    /// `blackbox.ring_capacity`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ring_capacity: Option<i64>,
    /// `blackbox.triggers`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub triggers: Option<Vec<String>>,
}

/// `[blackbox]`, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct BlackboxConfig {
    /// Whether the flight recorder runs (default true).
    pub enabled: bool,
    /// Where dumps go (default `blackbox`, relative to the working directory); created when
    /// the first dump is written.
    pub dir: PathBuf,
    /// History kept before a trigger (0.5..=120 s, default 10).
    pub history: Duration,
    /// Collected after the trigger before the dump is written (0..=60 s, default 2).
    pub post: Duration,
    /// Highest measurement rate the history is sized for (10..=10000 Hz, default 1000).
    pub rate_hz: u32,
    /// Reply later than this after receive is a `late_reply` trigger (10..=1e6 µs, default 500).
    pub late_reply_us: u32,
    /// Arrival later than the previous one + the period + this is a `late_cycle` trigger
    /// (100..=1e7 µs, default 5000).
    pub late_cycle_us: u32,
    /// Shortest time between two dumps (0..=3600 s, default 30).
    pub min_interval: Duration,
    /// Most `blackbox-*.mcap` files in `dir`; a dump beyond is refused and counted (1..=10000,
    /// default 20).
    pub max_dumps: u32,
    /// Most bytes of `blackbox-*.mcap` files in `dir` (1 MiB..=1 TiB, default 256 MiB).
    pub max_bytes: u64,
    /// Slots of the FRI → flight recorder ring (1024..=1048576, default 16384).
    pub ring_capacity: usize,
    /// [`TriggerKind::bit`]s of the enabled triggers (default all).
    pub triggers: u16,
}

impl Default for BlackboxConfig {
    fn default() -> Self {
        BlackboxConfig {
            enabled: true,
            dir: PathBuf::from("blackbox"),
            history: Duration::from_secs(10),
            post: Duration::from_secs(2),
            rate_hz: 1000,
            late_reply_us: 500,
            late_cycle_us: 5000,
            min_interval: Duration::from_secs(30),
            max_dumps: 20,
            max_bytes: 256 << 20,
            ring_capacity: 16384,
            triggers: TriggerKind::ALL.iter().fold(0, |a, k| a | k.bit()),
        }
    }
}

impl BlackboxConfig {
    /// Whether `k` is enabled.
    pub fn fires(&self, k: TriggerKind) -> bool {
        self.triggers & k.bit() != 0
    }

    /// Slots of the in-memory history: `(history + post) × rate_hz`, plus both ends of the
    /// window and 0.1 s of slack for bursts (a held-back queue arriving at once).
    pub fn history_slots(&self) -> usize {
        let s = (self.history + self.post).as_secs_f64() * f64::from(self.rate_hz);
        s.ceil() as usize + 1 + self.rate_hz as usize / 10
    }

    /// Back to the file's shape, every key explicit.
    pub fn to_raw(&self) -> RawBlackbox {
        RawBlackbox {
            enabled: Some(self.enabled),
            dir: Some(self.dir.clone()),
            history_s: Some(self.history.as_secs_f64()),
            post_s: Some(self.post.as_secs_f64()),
            rate_hz: Some(i64::from(self.rate_hz)),
            late_reply_us: Some(i64::from(self.late_reply_us)),
            late_cycle_us: Some(i64::from(self.late_cycle_us)),
            min_interval_s: Some(self.min_interval.as_secs_f64()),
            max_dumps: Some(i64::from(self.max_dumps)),
            max_bytes: Some(self.max_bytes as i64),
            ring_capacity: Some(self.ring_capacity as i64),
            triggers: Some(
                TriggerKind::ALL
                    .iter()
                    .filter(|k| self.fires(**k))
                    .map(|k| k.as_str().to_owned())
                    .collect(),
            ),
        }
    }
}

fn err(key: &str, value: impl std::fmt::Display, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        value: value.to_string(),
        expected: expected.to_owned(),
    }
}

fn secs(
    key: &str,
    v: Option<f64>,
    default: f64,
    lo: f64,
    hi: f64,
) -> Result<Duration, ConfigError> {
    let v = v.unwrap_or(default);
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(err(
            key,
            v,
            &format!("expected a number of seconds in {lo}..={hi}"),
        ))
    }
}

fn int(key: &str, v: Option<i64>, default: i64, lo: i64, hi: i64) -> Result<i64, ConfigError> {
    let v = v.unwrap_or(default);
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(err(key, v, &format!("expected an integer in {lo}..={hi}")))
    }
}

impl RawBlackbox {
    /// Checks every key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first bad key, its value and the valid range.
    pub fn validate(&self) -> Result<BlackboxConfig, ConfigError> {
        let d = BlackboxConfig::default();
        if let Some(p) = &self.dir
            && p.as_os_str().is_empty()
        {
            return Err(err(
                "blackbox.dir",
                "\"\"",
                "expected a directory path (or omit the key)",
            ));
        }
        let triggers = match &self.triggers {
            None => d.triggers,
            Some(list) => {
                let mut bits = 0;
                for t in list {
                    let Some(k) = TriggerKind::parse(t) else {
                        let names: Vec<&str> =
                            TriggerKind::ALL.iter().map(|k| k.as_str()).collect();
                        return Err(err(
                            "blackbox.triggers",
                            format!("{t:?}"),
                            &format!("expected a list of: {}", names.join(", ")),
                        ));
                    };
                    bits |= k.bit();
                }
                bits
            }
        };
        Ok(BlackboxConfig {
            enabled: self.enabled.unwrap_or(d.enabled),
            dir: self.dir.clone().unwrap_or(d.dir),
            history: secs("blackbox.history_s", self.history_s, 10.0, 0.5, 120.0)?,
            post: secs("blackbox.post_s", self.post_s, 2.0, 0.0, 60.0)?,
            rate_hz: int("blackbox.rate_hz", self.rate_hz, 1000, 10, 10_000)? as u32,
            late_reply_us: int(
                "blackbox.late_reply_us",
                self.late_reply_us,
                500,
                10,
                1_000_000,
            )? as u32,
            late_cycle_us: int(
                "blackbox.late_cycle_us",
                self.late_cycle_us,
                5000,
                100,
                10_000_000,
            )? as u32,
            min_interval: secs(
                "blackbox.min_interval_s",
                self.min_interval_s,
                30.0,
                0.0,
                3600.0,
            )?,
            max_dumps: int("blackbox.max_dumps", self.max_dumps, 20, 1, 10_000)? as u32,
            max_bytes: int(
                "blackbox.max_bytes",
                self.max_bytes,
                256 << 20,
                1 << 20,
                1 << 40,
            )? as u64,
            ring_capacity: int(
                "blackbox.ring_capacity",
                self.ring_capacity,
                16384,
                1024,
                1 << 20,
            )? as usize,
            triggers,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_and_bad_keys_are_named() {
        let d = RawBlackbox::default().validate().unwrap();
        assert_eq!(d, BlackboxConfig::default());
        assert_eq!(d.to_raw().validate().unwrap(), d);
        assert_eq!(d.history_slots(), 12_101);
        let r = RawBlackbox {
            triggers: Some(vec!["gap".into(), "request".into()]),
            ..RawBlackbox::default()
        };
        let c = r.validate().unwrap();
        assert!(c.fires(TriggerKind::Gap) && !c.fires(TriggerKind::Lost));
        let bad = RawBlackbox {
            triggers: Some(vec!["gaps".into()]),
            ..RawBlackbox::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("blackbox.triggers")
        );
        let bad = RawBlackbox {
            history_s: Some(0.0),
            ..RawBlackbox::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("blackbox.history_s")
        );
    }
}
