//! `[zenoh]`: the fleet publisher's section of `config/contactd.toml` (`docs/zenoh.md`).
//!
//! Every key has a default; unknown keys are refused by serde; [`RawZenoh::validate`] checks
//! every value, names the key on error, and is the only way to get a [`ZenohConfig`].

use serde::{Deserialize, Serialize};

use super::error::{ConfigError, invalid};

/// What the bridge publishes (`zenoh.streams`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    /// `contactd/<robot>/state`: the classifier's output per sample.
    State,
    /// `contactd/<robot>/wrench`: the measured wrench per sample.
    Wrench,
    /// `contactd/<robot>/health`: the link-health record, once a second.
    Health,
}

impl Stream {
    const ALL: [Stream; 3] = [Stream::State, Stream::Wrench, Stream::Health];

    /// The config file's spelling (and the last chunk of the key expression).
    pub fn as_str(self) -> &'static str {
        match self {
            Stream::State => "state",
            Stream::Wrench => "wrench",
            Stream::Health => "health",
        }
    }

    fn parse(s: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

/// How `contactd/<robot>/state` is encoded (`zenoh.state_encoding`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StateEncoding {
    /// The subscriber protocol's SAMPLE JSON object (`docs/subscriber-protocol.md` §5).
    Json,
    /// The subscriber protocol's binary SAMPLE datagram, byte for byte.
    Binary,
}

impl StateEncoding {
    /// The config file's spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            StateEncoding::Json => "json",
            StateEncoding::Binary => "binary",
        }
    }
}

/// `[zenoh]` as written (absent keys take their defaults).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawZenoh {
    /// `zenoh.enabled`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    /// `zenoh.mode`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    /// `zenoh.listen`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub listen: Option<Vec<String>>,
    /// `zenoh.connect`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub connect: Option<Vec<String>>,
    /// `zenoh.scouting`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scouting: Option<bool>,
    /// `zenoh.robot`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// `zenoh.streams`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub streams: Option<Vec<String>>,
    /// `zenoh.decimation`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub decimation: Option<i64>,
    /// `zenoh.state_encoding`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub state_encoding: Option<String>,
    /// `zenoh.ring_capacity`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ring_capacity: Option<i64>,
    /// `zenoh.ros2`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ros2: Option<bool>,
    /// `zenoh.ros2_domain_id`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ros2_domain_id: Option<i64>,
    /// `zenoh.ros2_namespace`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ros2_namespace: Option<String>,
}

/// `[zenoh]`, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct ZenohConfig {
    /// Whether the bridge runs (default false: see `config/contactd.toml`).
    pub enabled: bool,
    /// `"peer"` (default) or `"client"` (needs a router in `connect`).
    pub client_mode: bool,
    /// Zenoh endpoints to listen on, e.g. `tcp/0.0.0.0:7447`; empty = Zenoh's own default.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (peers or routers).
    pub connect: Vec<String>,
    /// Multicast scouting (discovery of peers on the LAN without `connect`); default true.
    pub scouting: bool,
    /// The fleet key's robot chunk (default: the host name, made a valid chunk).
    pub robot: String,
    /// Streams published (default all).
    pub streams: Vec<Stream>,
    /// Publish every k-th sample of `state` and `wrench` (1..=1000, default 1 = all).
    pub decimation: u32,
    /// Encoding of `state` (default JSON).
    pub state_encoding: StateEncoding,
    /// Classifier → bridge ring (16..=1 048 576 samples, default 4096).
    pub ring_capacity: usize,
    /// Also publish as a ROS 2 node through rmw_zenoh's key expressions (default true).
    pub ros2: bool,
    /// ROS 2 domain id (0..=232, default 0).
    pub ros2_domain_id: u32,
    /// ROS 2 namespace of the node and its topics (default `/<robot>` with characters ROS
    /// names refuse replaced by `_`).
    pub ros2_namespace: String,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        let robot = default_robot();
        ZenohConfig {
            enabled: false,
            client_mode: false,
            listen: Vec::new(),
            connect: Vec::new(),
            scouting: true,
            ros2_namespace: format!("/{}", ros_name(&robot)),
            robot,
            streams: Stream::ALL.to_vec(),
            decimation: 1,
            state_encoding: StateEncoding::Json,
            ring_capacity: 4096,
            ros2: true,
            ros2_domain_id: 0,
        }
    }
}

impl ZenohConfig {
    /// Whether `s` is published.
    pub fn publishes(&self, s: Stream) -> bool {
        self.streams.contains(&s)
    }
}

/// The host name as a key-expression chunk (`robot` when it cannot be read).
fn default_robot() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "robot".to_owned());
    name.chars()
        .map(|c| if key_chunk_char(c) { c } else { '_' })
        .collect()
}

/// Characters allowed in a fleet key chunk: a conservative subset of Zenoh's (no `/ * $ ? #`,
/// no spaces), so every robot name is also a valid ROS 2 name after [`ros_name`].
fn key_chunk_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.'
}

/// `robot` as a ROS 2 name token: `[A-Za-z_][A-Za-z0-9_]*`.
fn ros_name(robot: &str) -> String {
    let mut s: String = robot
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if s.chars().next().is_none_or(|c| c.is_ascii_digit()) {
        s.insert(0, '_');
    }
    s
}

fn valid_endpoint(e: &str) -> bool {
    // `<proto>/<address>[?config][#...]`: Zenoh checks the rest when it opens the session.
    e.split_once('/').is_some_and(|(p, a)| {
        !p.is_empty() && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') && !a.is_empty()
    })
}

fn endpoints(key: &str, list: &Option<Vec<String>>) -> Result<Vec<String>, ConfigError> {
    let mut out = Vec::new();
    for (i, e) in list.iter().flatten().enumerate() {
        if !valid_endpoint(e) {
            return Err(invalid(
                &format!("{key}[{i}]"),
                format!("{e:?}"),
                "expected a Zenoh endpoint <protocol>/<address>, e.g. \"tcp/0.0.0.0:7447\"",
            ));
        }
        out.push(e.clone());
    }
    Ok(out)
}

fn ros_namespace_ok(ns: &str) -> bool {
    // `/` or `/tok(/tok)*`, each token a ROS name token.
    ns == "/"
        || (ns.starts_with('/')
            && ns[1..].split('/').all(|t| {
                !t.is_empty()
                    && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                    && !t.starts_with(|c: char| c.is_ascii_digit())
            }))
}

impl RawZenoh {
    /// Validates every key.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the key, the value and what would be valid.
    pub fn validate(&self) -> Result<ZenohConfig, ConfigError> {
        let d = ZenohConfig::default();
        let client_mode = match self.mode.as_deref() {
            None | Some("peer") => false,
            Some("client") => true,
            Some(m) => {
                return Err(invalid(
                    "zenoh.mode",
                    format!("{m:?}"),
                    "expected \"peer\" or \"client\"",
                ));
            }
        };
        let listen = endpoints("zenoh.listen", &self.listen)?;
        let connect = endpoints("zenoh.connect", &self.connect)?;
        if client_mode && connect.is_empty() {
            return Err(invalid(
                "zenoh.connect",
                "[]",
                "a client needs at least one router or peer to connect to, e.g. [\"tcp/192.168.0.2:7447\"]",
            ));
        }
        let robot = match &self.robot {
            None => d.robot.clone(),
            Some(r) => {
                if r.is_empty() || !r.chars().all(key_chunk_char) {
                    return Err(invalid(
                        "zenoh.robot",
                        format!("{r:?}"),
                        "expected a non-empty name of letters, digits, '_', '-' or '.' (it is one chunk of the key contactd/<robot>/...)",
                    ));
                }
                r.clone()
            }
        };
        let streams = match &self.streams {
            None => d.streams.clone(),
            Some(list) => {
                let mut out = Vec::new();
                for s in list {
                    let Some(k) = Stream::parse(s) else {
                        return Err(invalid(
                            "zenoh.streams",
                            format!("{s:?}"),
                            "expected a list of: state, wrench, health",
                        ));
                    };
                    if !out.contains(&k) {
                        out.push(k);
                    }
                }
                out
            }
        };
        let decimation = match self.decimation {
            None => d.decimation,
            Some(v) if (1..=1000).contains(&v) => v as u32,
            Some(v) => {
                return Err(invalid(
                    "zenoh.decimation",
                    v,
                    "expected an integer in 1..=1000 (1 = every sample)",
                ));
            }
        };
        let state_encoding = match self.state_encoding.as_deref() {
            None | Some("json") => StateEncoding::Json,
            Some("binary") => StateEncoding::Binary,
            Some(e) => {
                return Err(invalid(
                    "zenoh.state_encoding",
                    format!("{e:?}"),
                    "expected \"json\" or \"binary\"",
                ));
            }
        };
        let ring_capacity = match self.ring_capacity {
            None => d.ring_capacity,
            Some(v) if (16..=1_048_576).contains(&v) => v as usize,
            Some(v) => {
                return Err(invalid(
                    "zenoh.ring_capacity",
                    v,
                    "expected an integer in 16..=1048576",
                ));
            }
        };
        let ros2_domain_id = match self.ros2_domain_id {
            None => d.ros2_domain_id,
            Some(v) if (0..=232).contains(&v) => v as u32,
            Some(v) => {
                return Err(invalid(
                    "zenoh.ros2_domain_id",
                    v,
                    "expected an integer in 0..=232 (ROS_DOMAIN_ID)",
                ));
            }
        };
        let ros2_namespace = match &self.ros2_namespace {
            None => format!("/{}", ros_name(&robot)),
            Some(ns) if ros_namespace_ok(ns) => ns.clone(),
            Some(ns) => {
                return Err(invalid(
                    "zenoh.ros2_namespace",
                    format!("{ns:?}"),
                    "expected a ROS 2 namespace: \"/\" or \"/name(/name)*\", names of letters, digits and '_', not starting with a digit",
                ));
            }
        };
        Ok(ZenohConfig {
            enabled: self.enabled.unwrap_or(d.enabled),
            client_mode,
            listen,
            connect,
            scouting: self.scouting.unwrap_or(d.scouting),
            robot,
            streams,
            decimation,
            state_encoding,
            ring_capacity,
            ros2: self.ros2.unwrap_or(d.ros2),
            ros2_domain_id,
            ros2_namespace,
        })
    }
}

impl ZenohConfig {
    /// Back to the file's shape (every key written).
    pub fn to_raw(&self) -> RawZenoh {
        RawZenoh {
            enabled: Some(self.enabled),
            mode: Some(if self.client_mode { "client" } else { "peer" }.to_owned()),
            listen: Some(self.listen.clone()),
            connect: Some(self.connect.clone()),
            scouting: Some(self.scouting),
            robot: Some(self.robot.clone()),
            streams: Some(self.streams.iter().map(|s| s.as_str().to_owned()).collect()),
            decimation: Some(i64::from(self.decimation)),
            state_encoding: Some(self.state_encoding.as_str().to_owned()),
            ring_capacity: Some(self.ring_capacity as i64),
            ros2: Some(self.ros2),
            ros2_domain_id: Some(i64::from(self.ros2_domain_id)),
            ros2_namespace: Some(self.ros2_namespace.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_off_peer_all_streams_and_a_valid_ros_namespace() {
        let c = RawZenoh::default().validate().unwrap();
        assert!(!c.enabled && !c.client_mode && c.scouting && c.ros2);
        assert_eq!(c.streams, Stream::ALL.to_vec());
        assert!(ros_namespace_ok(&c.ros2_namespace), "{}", c.ros2_namespace);
        assert_eq!(c.to_raw().validate().unwrap(), c, "round trip");
    }

    #[test]
    fn bad_values_name_their_key() {
        let cases: [(RawZenoh, &str); 7] = [
            (
                RawZenoh {
                    mode: Some("router".into()),
                    ..Default::default()
                },
                "zenoh.mode",
            ),
            (
                RawZenoh {
                    listen: Some(vec!["7447".into()]),
                    ..Default::default()
                },
                "zenoh.listen[0]",
            ),
            (
                RawZenoh {
                    mode: Some("client".into()),
                    ..Default::default()
                },
                "zenoh.connect",
            ),
            (
                RawZenoh {
                    robot: Some("a/b".into()),
                    ..Default::default()
                },
                "zenoh.robot",
            ),
            (
                RawZenoh {
                    streams: Some(vec!["pose".into()]),
                    ..Default::default()
                },
                "zenoh.streams",
            ),
            (
                RawZenoh {
                    decimation: Some(0),
                    ..Default::default()
                },
                "zenoh.decimation",
            ),
            (
                RawZenoh {
                    ros2_namespace: Some("robot1".into()),
                    ..Default::default()
                },
                "zenoh.ros2_namespace",
            ),
        ];
        for (raw, key) in cases {
            assert_eq!(raw.validate().unwrap_err().key(), Some(key));
        }
    }

    #[test]
    fn robot_names_become_ros_names() {
        assert_eq!(ros_name("kuka-lwr.1"), "kuka_lwr_1");
        assert_eq!(ros_name("7arm"), "_7arm");
        let c = RawZenoh {
            robot: Some("lab-arm-2".into()),
            ..Default::default()
        }
        .validate()
        .unwrap();
        assert_eq!(c.ros2_namespace, "/lab_arm_2");
    }
}
