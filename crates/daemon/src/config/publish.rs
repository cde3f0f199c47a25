//! `[publish]`: the publisher's section of `config/contactd.toml`, raw then validated like
//! every other section.
//!
//! Every key has a default ([`RawPublish::default`]); unknown keys are refused by serde
//! (`deny_unknown_fields`); [`RawPublish::validate`] checks ranges and names the key, the value
//! and the valid range on error ([`ConfigError::Invalid`]), and is the only way to get a
//! [`PublishConfig`].

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;

use contactd_subscriber::protocol::Encoding;
use ipnet::IpNet;
use serde::{Deserialize, Serialize};

use super::error::ConfigError;
use crate::publish::subscriptions::TableConfig;

/// Default control/data port of the publisher.
pub const DEFAULT_PORT: u16 = 49950;
/// Most static destinations.
pub const MAX_DESTINATIONS: usize = 64;
/// Shortest lease the daemon grants (a SUBSCRIBE asking for less gets this).
pub const MIN_LEASE: Duration = Duration::from_millis(200);

fn err(key: impl Into<String>, value: impl std::fmt::Display, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        value: value.to_string(),
        expected: expected.to_owned(),
    }
}

/// One destination that receives every (decimated) sample without subscribing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaticDestination {
    /// Unicast or multicast `IP:port`.
    pub addr: SocketAddr,
    /// Encoding; default `publish.encoding`.
    #[serde(default)]
    pub encoding: Option<Encoding>,
    /// Every Nth sample (daemon seq multiple of N); default `publish.decimation`.
    #[serde(default)]
    pub decimation: Option<u16>,
    /// Multicast TTL / hop limit (0..=255, multicast only); default 1 (stay on the LAN).
    #[serde(default)]
    pub multicast_ttl: Option<u32>,
    /// IPv4 address of the interface to send multicast from (IPv4 multicast only); default: the
    /// kernel's choice by route.
    #[serde(default)]
    pub multicast_interface: Option<Ipv4Addr>,
    /// Whether multicast is looped back to this host (multicast only); default true.
    #[serde(default)]
    pub multicast_loop: Option<bool>,
}

/// The `[publish]` section as written (every key at its default when absent). See
/// `docs/subscriber-protocol.md` for the protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawPublish {
    /// Address of the one UDP socket for control and data. Default `0.0.0.0:49950`.
    pub listen: SocketAddr,
    /// Lease granted when a SUBSCRIBE asks for the default, s (0.2..=300). Default 5.
    pub lease_s: f64,
    /// Longest lease granted on request, s (lease_s..=3600). Default 60.
    pub max_lease_s: f64,
    /// How long an unconfirmed lease (SUBSCRIBE without RENEW) holds a slot, s (0.05..=60).
    /// Default 2.
    pub pending_timeout_s: f64,
    /// Most leases (pending + confirmed) at once (1..=1024). Default 16.
    pub max_subscribers: usize,
    /// Source networks served; others get a NAK that fits or nothing. Empty = every source.
    /// Default: loopback and the RFC 1918 private networks.
    pub allow: Vec<IpNet>,
    /// Decimation for SUBSCRIBE asking 0 and for static destinations (1..=max_decimation).
    /// Default 1.
    pub decimation: u16,
    /// Largest decimation accepted (1..=65535). Default 10000.
    pub max_decimation: u16,
    /// Encoding for SUBSCRIBE asking the default and for static destinations. Default binary.
    pub encoding: Encoding,
    /// NAKs per second at most, across all sources (0..=100000; 0 = never NAK). Default 100.
    pub nak_rate_per_s: u32,
    /// How often the ring from the classifier is drained, µs (50..=1000). Default 1000.
    pub drain_interval_us: u64,
    /// DSCP of outgoing datagrams (0..=63; IPv4 only). Default 0.
    pub dscp: u8,
    /// Static destinations (`[[publish.destinations]]`), at most 64.
    pub destinations: Vec<StaticDestination>,
}

/// A validated `[publish]` section: only [`RawPublish::validate`] makes one (the default is
/// the valid default section), and it cannot be changed afterwards (read its values through
/// [`PublishConfig::section`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PublishConfig {
    section: RawPublish,
}

impl PublishConfig {
    /// The validated values.
    pub fn section(&self) -> &RawPublish {
        &self.section
    }

    /// The control/data address (`publish.listen`).
    pub fn listen(&self) -> SocketAddr {
        self.section.listen
    }

    /// The lease-table limits these keys describe.
    pub fn table_config(&self) -> TableConfig {
        let c = &self.section;
        let lease = Duration::from_secs_f64(c.lease_s);
        TableConfig {
            capacity: c.max_subscribers,
            default_lease: lease,
            min_lease: MIN_LEASE.min(lease),
            max_lease: Duration::from_secs_f64(c.max_lease_s).max(lease),
            pending_timeout: Duration::from_secs_f64(c.pending_timeout_s),
            default_decimation: c.decimation,
            max_decimation: c.max_decimation,
            default_encoding: c.encoding,
        }
    }
}

impl Default for RawPublish {
    fn default() -> Self {
        RawPublish {
            listen: SocketAddr::from(([0, 0, 0, 0], DEFAULT_PORT)),
            lease_s: 5.0,
            max_lease_s: 60.0,
            pending_timeout_s: 2.0,
            max_subscribers: 16,
            allow: [
                "127.0.0.0/8",
                "::1/128",
                "10.0.0.0/8",
                "172.16.0.0/12",
                "192.168.0.0/16",
            ]
            .iter()
            .filter_map(|s| s.parse().ok())
            .collect(),
            decimation: 1,
            max_decimation: 10_000,
            encoding: Encoding::Binary,
            nak_rate_per_s: 100,
            drain_interval_us: 1_000_000,
            dscp: 0,
            destinations: Vec::new(),
        }
    }
}

fn secs(key: &str, v: f64, lo: f64, hi: f64, range: &str) -> Result<Duration, ConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(err(key, v, range))
    }
}

impl RawPublish {
    /// Checks every key and returns the validated section.
    ///
    /// # Errors
    /// The first bad key, with its value and the valid range.
    pub fn validate(self) -> Result<PublishConfig, ConfigError> {
        self.check()?;
        Ok(PublishConfig { section: self })
    }

    fn check(&self) -> Result<(), ConfigError> {
        secs(
            "publish.lease_s",
            self.lease_s,
            0.2,
            300.0,
            "expected seconds in 0.2..=300",
        )?;
        if !(self.max_lease_s.is_finite()
            && self.max_lease_s >= self.lease_s
            && self.max_lease_s <= 3600.0)
        {
            return Err(err(
                "publish.max_lease_s",
                self.max_lease_s,
                &format!(
                    "expected seconds in {}..=3600 (publish.lease_s..=3600)",
                    self.lease_s
                ),
            ));
        }
        secs(
            "publish.pending_timeout_s",
            self.pending_timeout_s,
            0.05,
            60.0,
            "expected seconds in 0.05..=60",
        )?;
        if !(1..=1024).contains(&self.max_subscribers) {
            return Err(err(
                "publish.max_subscribers",
                self.max_subscribers,
                "expected an integer in 1..=1024",
            ));
        }
        if self.max_decimation == 0 {
            return Err(err(
                "publish.max_decimation",
                0,
                "expected an integer in 1..=65535",
            ));
        }
        if !(1..=self.max_decimation).contains(&self.decimation) {
            return Err(err(
                "publish.decimation",
                self.decimation,
                &format!(
                    "expected an integer in 1..={} (publish.max_decimation)",
                    self.max_decimation
                ),
            ));
        }
        if self.nak_rate_per_s > 100_000 {
            return Err(err(
                "publish.nak_rate_per_s",
                self.nak_rate_per_s,
                "expected an integer in 0..=100000 (0 = never send NAKs)",
            ));
        }
        if !(50..=1_000_000).contains(&self.drain_interval_us) {
            return Err(err(
                "publish.drain_interval_us",
                self.drain_interval_us,
                "expected microseconds in 50..=1000000",
            ));
        }
        if self.dscp > 63 {
            return Err(err(
                "publish.dscp",
                self.dscp,
                "expected an integer in 0..=63",
            ));
        }
        if self.destinations.len() > MAX_DESTINATIONS {
            return Err(err(
                "publish.destinations",
                format!("{} entries", self.destinations.len()),
                "expected at most 64 entries",
            ));
        }
        for (i, d) in self.destinations.iter().enumerate() {
            let key = |k: &str| format!("publish.destinations[{i}].{k}");
            let ip = d.addr.ip();
            if d.addr.port() == 0 || ip.is_unspecified() {
                return Err(err(
                    key("addr"),
                    d.addr,
                    "expected a concrete IP:port (not 0.0.0.0, ::, or port 0)",
                ));
            }
            if ip.is_ipv4() != self.listen.is_ipv4() {
                let fam = if self.listen.is_ipv4() {
                    "IPv4"
                } else {
                    "IPv6"
                };
                return Err(err(
                    key("addr"),
                    d.addr,
                    &format!("expected an {fam} address, the family of publish.listen"),
                ));
            }
            if let Some(n) = d.decimation
                && !(1..=self.max_decimation).contains(&n)
            {
                return Err(err(
                    key("decimation"),
                    n,
                    &format!("expected an integer in 1..={}", self.max_decimation),
                ));
            }
            let multicast = ip.is_multicast();
            if let Some(ttl) = d.multicast_ttl {
                if !multicast {
                    return Err(err(
                        key("multicast_ttl"),
                        ttl,
                        "only valid for a multicast addr (224.0.0.0/4 or ff00::/8)",
                    ));
                }
                if ttl > 255 {
                    return Err(err(
                        key("multicast_ttl"),
                        ttl,
                        "expected an integer in 0..=255",
                    ));
                }
            }
            if let Some(ifc) = d.multicast_interface
                && !(multicast && matches!(ip, IpAddr::V4(_)))
            {
                return Err(err(
                    key("multicast_interface"),
                    ifc,
                    "only valid for an IPv4 multicast addr (224.0.0.0/4)",
                ));
            }
            if let Some(l) = d.multicast_loop
                && !multicast
            {
                return Err(err(
                    key("multicast_loop"),
                    l,
                    "only valid for a multicast addr",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<RawPublish, String> {
        toml::from_str::<RawPublish>(s).map_err(|e| e.to_string())
    }

    #[test]
    fn defaults_are_valid_and_documented_values() {
        let c = RawPublish::default();
        assert_eq!(c.listen.port(), 49950);
        assert_eq!(parse("").unwrap(), c);
        let v = c.validate().unwrap();
        assert_eq!(v, PublishConfig::default());
        assert_eq!(v.table_config().default_lease, Duration::from_secs(5));
    }

    #[test]
    fn unknown_key_refused() {
        let e = parse("max_subscriber = 3").unwrap_err();
        assert!(e.contains("max_subscriber"), "{e}");
    }

    #[test]
    fn full_section_parses() {
        let c = parse(
            r#"
            listen = "127.0.0.1:0"
            lease_s = 1.5
            max_subscribers = 4
            allow = ["127.0.0.0/8"]
            decimation = 2
            encoding = "json"
            [[destinations]]
            addr = "239.255.0.1:49951"
            encoding = "binary"
            multicast_ttl = 1
            multicast_interface = "127.0.0.1"
            [[destinations]]
            addr = "127.0.0.1:49952"
            decimation = 10
            [[destinations]]
            addr = "127.0.0.1:49953"
            encoding = "binary_prior"
            "#,
        )
        .unwrap();
        assert_eq!(c.destinations.len(), 3);
        assert_eq!(c.encoding, Encoding::Json);
        assert_eq!(c.destinations[2].encoding, Some(Encoding::BinaryPrior));
        c.validate().unwrap();
    }

    #[test]
    fn errors_name_key_value_and_range() {
        let cases: Vec<(RawPublish, &str)> = vec![
            (
                RawPublish {
                    max_subscribers: 0,
                    ..Default::default()
                },
                "publish.max_subscribers = 0: expected an integer in 1..=1024",
            ),
            (
                RawPublish {
                    lease_s: 0.0,
                    ..Default::default()
                },
                "publish.lease_s = 0: expected seconds in 0.2..=300",
            ),
            (
                RawPublish {
                    lease_s: f64::NAN,
                    ..Default::default()
                },
                "publish.lease_s = NaN",
            ),
            (
                RawPublish {
                    max_lease_s: 1.0,
                    ..Default::default()
                },
                "publish.max_lease_s = 1",
            ),
            (
                RawPublish {
                    decimation: 0,
                    ..Default::default()
                },
                "publish.decimation = 0: expected an integer in 1..=10000",
            ),
            (
                RawPublish {
                    drain_interval_us: 5_000_000,
                    ..Default::default()
                },
                "publish.drain_interval_us = 5000000",
            ),
            (
                RawPublish {
                    dscp: 64,
                    ..Default::default()
                },
                "publish.dscp = 64",
            ),
            (
                RawPublish {
                    nak_rate_per_s: 1_000_000,
                    ..Default::default()
                },
                "publish.nak_rate_per_s = 1000000",
            ),
        ];
        for (c, want) in cases {
            let e = c.validate().unwrap_err().to_string();
            let want = want.replacen(" = ", "` = ", 1);
            assert!(
                e.starts_with(&format!("config key `{want}")),
                "{e} does not start with {want}"
            );
        }
        let dest = |addr: &str| StaticDestination {
            addr: addr.parse().unwrap(),
            encoding: None,
            decimation: None,
            multicast_ttl: None,
            multicast_interface: None,
            multicast_loop: None,
        };
        let with = |d: StaticDestination| RawPublish {
            destinations: vec![d],
            ..Default::default()
        };
        let e = with(StaticDestination {
            multicast_ttl: Some(3),
            ..dest("127.0.0.1:5000")
        })
        .validate()
        .unwrap_err();
        assert_eq!(e.key(), Some("publish.destinations[0].multicast_ttl"));
        let e = with(dest("[::1]:5000")).validate().unwrap_err();
        assert_eq!(e.key(), Some("publish.destinations[0].addr"));
        let e = with(dest("127.0.0.1:0")).validate().unwrap_err();
        assert_eq!(e.key(), Some("publish.destinations[0].addr"));
        let e = with(StaticDestination {
            multicast_ttl: Some(256),
            ..dest("239.1.1.1:5000")
        })
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("0..=255"));
        let e = with(StaticDestination {
            decimation: Some(0),
            ..dest("127.0.0.1:5000")
        })
        .validate()
        .unwrap_err();
        assert_eq!(e.key(), Some("publish.destinations[0].decimation"));
    }
}
