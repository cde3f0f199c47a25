//! `[foxglove]`: the live Foxglove view's section of `config/contactd.toml` (`docs/foxglove.md`).
//!
//! Every key has a default; unknown keys are refused by serde; [`RawFoxglove::validate`] checks
//! each key, names it, its value and what is valid on error, and is the only way to get a
//! [`FoxgloveConfig`].

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use super::error::{ConfigError, invalid};

/// Default listen address: loopback only (the server has no authentication).
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";
/// Largest `foxglove.decimation`.
pub const MAX_DECIMATION: i64 = 10_000;

/// One channel of the Foxglove server (`foxglove.channels`); the spelling is the topic's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FoxgloveChannel {
    /// `/lwr/wrench`: the measured wrench of each sample.
    Wrench,
    /// `/classifier/output`: likelihoods, posteriors and decisions of each sample.
    ClassifierOutput,
    /// `/prior/expected`: the behaviour prior's expected wrench (only with `[prior]` loaded).
    PriorExpected,
    /// `/link/health`: the once-a-second link-health record.
    LinkHealth,
}

impl FoxgloveChannel {
    /// Every channel, in the documented order.
    pub const ALL: [FoxgloveChannel; 4] = [
        FoxgloveChannel::Wrench,
        FoxgloveChannel::ClassifierOutput,
        FoxgloveChannel::PriorExpected,
        FoxgloveChannel::LinkHealth,
    ];

    /// The topic (and the config file's spelling).
    pub fn topic(self) -> &'static str {
        match self {
            FoxgloveChannel::Wrench => "/lwr/wrench",
            FoxgloveChannel::ClassifierOutput => "/classifier/output",
            FoxgloveChannel::PriorExpected => "/prior/expected",
            FoxgloveChannel::LinkHealth => "/link/health",
        }
    }

    /// Parses [`FoxgloveChannel::topic`].
    pub fn parse(s: &str) -> Option<FoxgloveChannel> {
        FoxgloveChannel::ALL.into_iter().find(|c| c.topic() == s)
    }
}

/// `[foxglove]` as written (absent keys take their defaults).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFoxglove {
    /// `foxglove.enabled`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    /// `foxglove.listen`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub listen: Option<String>,
    /// `foxglove.channels`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<String>>,
    /// `foxglove.decimation`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub decimation: Option<i64>,
}

/// A validated `[foxglove]` section.
#[derive(Clone, Debug, PartialEq)]
pub struct FoxgloveConfig {
    /// Start the server (default false).
    pub enabled: bool,
    /// Where the WebSocket server listens (default `127.0.0.1:8765`).
    pub listen: SocketAddr,
    /// Channels served, each once, in [`FoxgloveChannel::ALL`] order (default all).
    pub channels: Vec<FoxgloveChannel>,
    /// Every k-th sample (daemon seq a multiple of k) goes out on the per-sample channels
    /// (1..=10000, default 1 = every sample); `/link/health` is never decimated.
    pub decimation: u32,
}

impl Default for FoxgloveConfig {
    fn default() -> Self {
        FoxgloveConfig {
            enabled: false,
            listen: SocketAddr::from(([127, 0, 0, 1], 8765)),
            channels: FoxgloveChannel::ALL.to_vec(),
            decimation: 1,
        }
    }
}

impl FoxgloveConfig {
    /// Whether `c` is served.
    pub fn has(&self, c: FoxgloveChannel) -> bool {
        self.channels.contains(&c)
    }

    /// Every key explicit: validating it again gives this section back.
    pub fn to_raw(&self) -> RawFoxglove {
        RawFoxglove {
            enabled: Some(self.enabled),
            listen: Some(self.listen.to_string()),
            channels: Some(self.channels.iter().map(|c| c.topic().to_owned()).collect()),
            decimation: Some(i64::from(self.decimation)),
        }
    }
}

impl RawFoxglove {
    /// Validates every key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first bad key.
    pub fn validate(&self) -> Result<FoxgloveConfig, ConfigError> {
        let text = self.listen.as_deref().unwrap_or(DEFAULT_LISTEN);
        let listen: SocketAddr = text.trim().parse().map_err(|_| {
            invalid(
                "foxglove.listen",
                format!("{text:?}"),
                "expected IP:PORT, e.g. \"127.0.0.1:8765\"",
            )
        })?;
        let channels = match &self.channels {
            None => FoxgloveChannel::ALL.to_vec(),
            Some(list) => {
                let mut out = Vec::new();
                for (i, name) in list.iter().enumerate() {
                    let c = FoxgloveChannel::parse(name).ok_or_else(|| {
                        invalid(
                            &format!("foxglove.channels[{i}]"),
                            format!("{name:?}"),
                            "expected one of \"/lwr/wrench\", \"/classifier/output\", \
                             \"/prior/expected\", \"/link/health\"",
                        )
                    })?;
                    if out.contains(&c) {
                        return Err(invalid(
                            &format!("foxglove.channels[{i}]"),
                            format!("{name:?}"),
                            "is listed twice",
                        ));
                    }
                    out.push(c);
                }
                out.sort();
                out
            }
        };
        let decimation = self.decimation.unwrap_or(1);
        if !(1..=MAX_DECIMATION).contains(&decimation) {
            return Err(invalid(
                "foxglove.decimation",
                decimation,
                &format!("expected an integer in 1..={MAX_DECIMATION} (1 = every sample)"),
            ));
        }
        Ok(FoxgloveConfig {
            enabled: self.enabled.unwrap_or(false),
            listen,
            channels,
            decimation: decimation as u32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<FoxgloveConfig, ConfigError> {
        crate::config::Config::from_toml_str(text, "t.toml").map(|c| c.foxglove().clone())
    }

    #[test]
    fn defaults_are_off_on_loopback_with_every_channel() {
        let c = parse("").unwrap();
        assert_eq!(c, FoxgloveConfig::default());
        assert!(!c.enabled);
        assert_eq!(c.listen.to_string(), "127.0.0.1:8765");
        assert_eq!(c.channels.len(), 4);
    }

    #[test]
    fn each_bad_key_is_named() {
        for (text, key) in [
            ("[foxglove]\nlisten = \"nowhere\"", "foxglove.listen"),
            (
                "[foxglove]\nchannels = [\"/lwr/wrench\", \"/x\"]",
                "foxglove.channels[1]",
            ),
            (
                "[foxglove]\nchannels = [\"/link/health\", \"/link/health\"]",
                "foxglove.channels[1]",
            ),
            ("[foxglove]\ndecimation = 0", "foxglove.decimation"),
            ("[foxglove]\ndecimation = 10001", "foxglove.decimation"),
        ] {
            let e = parse(text).unwrap_err();
            assert_eq!(e.key(), Some(key), "{text}: {e}");
            assert!(e.to_string().contains(key), "{e}");
        }
        let e = parse("[foxglove]\nport = 1").unwrap_err();
        assert!(e.to_string().contains("t.toml:2"), "{e}");
    }

    #[test]
    fn round_trips_through_to_raw() {
        let c = parse(
            "[foxglove]\nenabled = true\nlisten = \"0.0.0.0:9000\"\n\
             channels = [\"/link/health\", \"/lwr/wrench\"]\ndecimation = 5",
        )
        .unwrap();
        assert_eq!(
            c.channels,
            vec![FoxgloveChannel::Wrench, FoxgloveChannel::LinkHealth]
        );
        assert_eq!(c.to_raw().validate().unwrap(), c);
    }
}
