//! How `rmw_zenoh_cpp` (ROS 2 Jazzy, 0.2.x on zenoh 1.x) names things on Zenoh, so that a
//! process without ROS appears in the ROS graph: the data key expression of a topic, the
//! liveliness tokens of a node and of a publisher, and the attachment of every sample.
//! Facts from `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`, `qos.cpp`,
//! `attachment_helpers.cpp`, `rmw_publisher_data.cpp` and `type_support_common.cpp`;
//! `docs/ros2.md` has the whole picture and what is not verified.
//!
//! Everything here is pure string and byte building: the caller owns the Zenoh session,
//! declares the publisher on [`topic_key_expr`], declares a liveliness token on
//! [`node_liveliness_token`] and [`publisher_liveliness_token`], and puts every sample with
//! [`attachment`] bytes.

use thiserror::Error;

use crate::type_hash;

/// A ROS 2 message type as the graph names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RosType {
    /// `pkg/msg/Name`.
    pub name: &'static str,
    /// The DDS-mangled name rmw_zenoh puts in key expressions: `pkg::msg::dds_::Name_`.
    pub dds_name: &'static str,
    /// `RIHS01_<64 hex>` (a test recomputes it from the type description).
    pub hash: &'static str,
    /// The type description the hash is computed from.
    pub description: &'static type_hash::TypeDesc,
}

/// `geometry_msgs/msg/WrenchStamped`.
pub const WRENCH_STAMPED: RosType = RosType {
    name: "geometry_msgs/msg/WrenchStamped",
    dds_name: "geometry_msgs::msg::dds_::WrenchStamped_",
    hash: "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77",
    description: &type_hash::WRENCH_STAMPED,
};

/// `contactd_msgs/msg/ContactState`.
pub const CONTACT_STATE: RosType = RosType {
    name: "contactd_msgs/msg/ContactState",
    dds_name: "contactd_msgs::msg::dds_::ContactState_",
    hash: "RIHS01_b38e16a2c00faa1be03c6cfae9fdeebda30a3e8b9551eb3f66d94c86eb39afe3",
    description: &type_hash::CONTACT_STATE,
};

/// `contactd_msgs/msg/ClassifierOutput` (the recording type; not published by the daemon).
pub const CLASSIFIER_OUTPUT: RosType = RosType {
    name: "contactd_msgs/msg/ClassifierOutput",
    dds_name: "contactd_msgs::msg::dds_::ClassifierOutput_",
    hash: "RIHS01_66c76ef8aed23f5efa5aefa23ee5b28f9d10b21db06d09ba5efcc3372867750f",
    description: &type_hash::CLASSIFIER_OUTPUT,
};

/// A name that ROS 2 would refuse (rcl's rules, simplified: see [`fully_qualified_topic`]).
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum NameError {
    /// Empty, or a character other than `A-Z a-z 0-9 _ /`.
    #[error(
        "{what} {name:?}: only A-Z, a-z, 0-9, '_' and '/' are allowed, and it may not be empty"
    )]
    BadCharacter {
        /// Which name.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// `//`, a trailing `/`, or a token starting with a digit.
    #[error(
        "{what} {name:?}: no empty token ('//' or a trailing '/') and no token may start with a digit"
    )]
    BadToken {
        /// Which name.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// A node name with a `/`.
    #[error("node name {0:?} may not contain '/'")]
    SlashInNodeName(String),
}

fn check_name(what: &'static str, name: &str, allow_slash: bool) -> Result<(), NameError> {
    let ok = |c: char| c.is_ascii_alphanumeric() || c == '_' || (allow_slash && c == '/');
    if name.is_empty() || !name.chars().all(ok) {
        return Err(NameError::BadCharacter {
            what,
            name: name.to_string(),
        });
    }
    let body = name.strip_prefix('/').unwrap_or(name);
    if body.is_empty() && what == "namespace" {
        return Ok(());
    }
    if body
        .split('/')
        .any(|t| t.is_empty() || t.starts_with(|c: char| c.is_ascii_digit()))
    {
        return Err(NameError::BadToken {
            what,
            name: name.to_string(),
        });
    }
    Ok(())
}

/// The namespace as rcl hands it to the rmw: `""` becomes `"/"`, a missing leading `/` is
/// added.
///
/// # Errors
/// [`NameError`] for characters or tokens ROS refuses.
pub fn normalize_namespace(ns: &str) -> Result<String, NameError> {
    if ns.is_empty() || ns == "/" {
        return Ok("/".to_string());
    }
    let ns = if ns.starts_with('/') {
        ns.to_string()
    } else {
        format!("/{ns}")
    };
    check_name("namespace", &ns, true)?;
    Ok(ns)
}

/// The fully qualified topic name, as rcl expands it: an absolute `topic` (leading `/`) stays,
/// a relative one goes under the namespace (`ns "/lwr"`, `topic "contact"` → `/lwr/contact`).
/// `~` and substitutions are not supported.
///
/// # Errors
/// [`NameError`] for characters or tokens ROS refuses.
pub fn fully_qualified_topic(ns: &str, topic: &str) -> Result<String, NameError> {
    check_name("topic", topic, true)?;
    if topic.starts_with('/') {
        return Ok(topic.to_string());
    }
    let ns = normalize_namespace(ns)?;
    Ok(if ns == "/" {
        format!("/{topic}")
    } else {
        format!("{ns}/{topic}")
    })
}

/// The data key expression a publisher declares and every subscriber of the topic matches:
/// `<domain_id>/<fully qualified topic without the leading slash>/<dds_name>/<RIHS01 hash>`,
/// e.g. `0/lwr/wrench/geometry_msgs::msg::dds_::WrenchStamped_/RIHS01_8dc3…`. Slashes inside the
/// topic stay slashes here (only liveliness tokens mangle them).
///
/// # Errors
/// [`NameError`] for characters or tokens ROS refuses.
pub fn topic_key_expr(
    domain_id: u32,
    ns: &str,
    topic: &str,
    ty: &RosType,
) -> Result<String, NameError> {
    let fq = fully_qualified_topic(ns, topic)?;
    Ok(format!(
        "{domain_id}/{}/{}/{}",
        fq.trim_start_matches('/'),
        ty.dds_name,
        ty.hash
    ))
}

/// `/` → `%`, as rmw_zenoh's `mangle_name` (a key expression may not hold `//`, and a
/// liveliness token must split into a fixed number of `/`-separated parts).
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// Who the node is, for its liveliness token and its entities' tokens.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodeIdentity<'a> {
    /// ROS domain id (`ROS_DOMAIN_ID`, default 0).
    pub domain_id: u32,
    /// The Zenoh session id as zenoh writes it: `session.zid().to_string()` (lowercase hex).
    pub zid: &'a str,
    /// The node's entity id: rmw_zenoh numbers every node, publisher, subscription, service
    /// and client of a session from one counter starting at 0 (the first node is 0).
    pub node_id: u64,
    /// Node namespace (`""` or `"/"` for the root).
    pub namespace: &'a str,
    /// Node name.
    pub name: &'a str,
    /// Security enclave (`""` or `"/"` for the default one).
    pub enclave: &'a str,
}

/// The prefix every rmw_zenoh liveliness token has.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// The key expression that matches every liveliness token of a domain (what rmw_zenoh's graph
/// cache subscribes to and queries): `@ros2_lv/<domain>/**`.
pub fn graph_key_expr(domain_id: u32) -> String {
    format!("{ADMIN_SPACE}/{domain_id}/**")
}

fn node_prefix(node: &NodeIdentity<'_>, entity_id: u64, kind: &str) -> Result<String, NameError> {
    check_name("node name", node.name, false).map_err(|e| match e {
        NameError::BadCharacter { name, .. } if name.contains('/') => {
            NameError::SlashInNodeName(name)
        }
        e => e,
    })?;
    if node.zid.is_empty() || !node.zid.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(NameError::BadCharacter {
            what: "zenoh id",
            name: node.zid.to_string(),
        });
    }
    let ns = normalize_namespace(node.namespace)?;
    let enclave = normalize_namespace(node.enclave).map_err(|_| NameError::BadCharacter {
        what: "enclave",
        name: node.enclave.to_string(),
    })?;
    Ok(format!(
        "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{kind}/{}/{}/{}",
        node.domain_id,
        node.zid,
        node.node_id,
        mangle(&enclave),
        mangle(&ns),
        mangle(node.name)
    ))
}

/// The node's liveliness token:
/// `@ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<name>`, each of the
/// last three mangled (the root namespace and default enclave `/` become `%`).
///
/// # Errors
/// [`NameError`] for names ROS refuses or a zid that is not hex.
pub fn node_liveliness_token(node: &NodeIdentity<'_>) -> Result<String, NameError> {
    node_prefix(node, node.node_id, "NN")
}

/// A publisher's liveliness token: the node's fields with the publisher's own `entity_id` and
/// `MP`, then `/<mangled fully qualified topic>/<dds_name>/<hash>/<qos>`, e.g.
/// `@ros2_lv/0/<zid>/0/1/MP/%/%/contactd/%lwr%wrench/geometry_msgs::msg::dds_::WrenchStamped_/RIHS01_…/:2:,10:,:,:,,`.
///
/// # Errors
/// [`NameError`] for names ROS refuses or a zid that is not hex.
pub fn publisher_liveliness_token(
    node: &NodeIdentity<'_>,
    entity_id: u64,
    topic: &str,
    ty: &RosType,
    qos: &Qos,
) -> Result<String, NameError> {
    let prefix = node_prefix(node, entity_id, "MP")?;
    let fq = fully_qualified_topic(node.namespace, topic)?;
    Ok(format!(
        "{prefix}/{}/{}/{}/{}",
        mangle(&fq),
        mangle(ty.dds_name),
        mangle(ty.hash),
        qos_to_keyexpr(qos)
    ))
}

/// `rmw_qos_reliability_policy_e`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Reliability {
    /// RMW_QOS_POLICY_RELIABILITY_RELIABLE.
    Reliable = 1,
    /// RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT.
    BestEffort = 2,
}

/// `rmw_qos_durability_policy_e`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Durability {
    /// RMW_QOS_POLICY_DURABILITY_TRANSIENT_LOCAL (rmw_zenoh then also serves late joiners
    /// from a zenoh-ext AdvancedPublisher cache, which the caller would have to provide).
    TransientLocal = 1,
    /// RMW_QOS_POLICY_DURABILITY_VOLATILE.
    Volatile = 2,
}

/// `rmw_qos_history_policy_e`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum History {
    /// RMW_QOS_POLICY_HISTORY_KEEP_LAST.
    KeepLast = 1,
    /// RMW_QOS_POLICY_HISTORY_KEEP_ALL.
    KeepAll = 2,
}

/// `rmw_qos_liveliness_policy_e`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Liveliness {
    /// RMW_QOS_POLICY_LIVELINESS_AUTOMATIC.
    Automatic = 1,
    /// RMW_QOS_POLICY_LIVELINESS_MANUAL_BY_TOPIC.
    ManualByTopic = 3,
}

/// `rmw_time_t`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RmwDuration {
    /// Seconds.
    pub sec: u64,
    /// Nanoseconds.
    pub nsec: u64,
}

impl RmwDuration {
    /// `RMW_DURATION_INFINITE` = {9223372036, 854775807}.
    pub const INFINITE: RmwDuration = RmwDuration {
        sec: 9_223_372_036,
        nsec: 854_775_807,
    };
}

/// A QoS profile as rmw_zenoh holds it after `best_available_qos` (system defaults resolved,
/// depth 0 → 42, a zero deadline/lifespan/lease → infinite).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Reliability.
    pub reliability: Reliability,
    /// Durability.
    pub durability: Durability,
    /// History kind.
    pub history: History,
    /// History depth.
    pub depth: u32,
    /// Deadline.
    pub deadline: RmwDuration,
    /// Lifespan.
    pub lifespan: RmwDuration,
    /// Liveliness kind.
    pub liveliness: Liveliness,
    /// Liveliness lease duration.
    pub liveliness_lease: RmwDuration,
}

impl Qos {
    /// rmw_zenoh's own default (`qos.cpp`): the reference [`qos_to_keyexpr`] compares with.
    pub const RMW_ZENOH_DEFAULT: Qos = Qos {
        reliability: Reliability::Reliable,
        durability: Durability::TransientLocal,
        history: History::KeepLast,
        depth: 42,
        deadline: RmwDuration::INFINITE,
        lifespan: RmwDuration::INFINITE,
        liveliness: Liveliness::Automatic,
        liveliness_lease: RmwDuration::INFINITE,
    };

    /// rclcpp's default publisher QoS (`rmw_qos_profile_default`: reliable, volatile, keep
    /// last 10) as rmw_zenoh adapts it. `ros2 topic echo` subscribes compatibly.
    pub const fn ros_default() -> Qos {
        Qos {
            durability: Durability::Volatile,
            depth: 10,
            ..Qos::RMW_ZENOH_DEFAULT
        }
    }

    /// `rmw_qos_profile_sensor_data` (best effort, volatile, keep last 5) as adapted.
    pub const fn sensor_data() -> Qos {
        Qos {
            reliability: Reliability::BestEffort,
            depth: 5,
            ..Qos::ros_default()
        }
    }
}

/// The QoS part of a liveliness token, as rmw_zenoh's `qos_to_keyexpr`: every value equal to
/// [`Qos::RMW_ZENOH_DEFAULT`]'s is left empty;
/// `<reliability>:<durability>:<history>,<depth>:<deadline s>,<deadline ns>:<lifespan s>,<lifespan ns>:<liveliness>,<lease s>,<lease ns>`.
/// [`Qos::ros_default`] gives `:2:,10:,:,:,,`.
pub fn qos_to_keyexpr(q: &Qos) -> String {
    let d = Qos::RMW_ZENOH_DEFAULT;
    fn part<T: PartialEq + std::fmt::Display>(v: T, default: T) -> String {
        if v == default {
            String::new()
        } else {
            v.to_string()
        }
    }
    format!(
        "{}:{}:{},{}:{},{}:{},{}:{},{},{}",
        part(q.reliability as u8, d.reliability as u8),
        part(q.durability as u8, d.durability as u8),
        part(q.history as u8, d.history as u8),
        part(q.depth, d.depth),
        part(q.deadline.sec, d.deadline.sec),
        part(q.deadline.nsec, d.deadline.nsec),
        part(q.lifespan.sec, d.lifespan.sec),
        part(q.lifespan.nsec, d.lifespan.nsec),
        part(q.liveliness as u8, d.liveliness as u8),
        part(q.liveliness_lease.sec, d.liveliness_lease.sec),
        part(q.liveliness_lease.nsec, d.liveliness_lease.nsec),
    )
}

/// `RMW_GID_STORAGE_SIZE`.
pub const GID_LEN: usize = 16;

/// The GID rmw_zenoh gives an entity: the 128-bit XXH3 hash of its liveliness key expression
/// (`simplified_XXH3_128bits`), low 64 bits then high 64 bits, each little endian on the
/// platforms ROS runs on. Pass the hash computed by any XXH3-128 implementation (seed 0).
pub fn gid_from_xxh3_128(hash: u128) -> [u8; GID_LEN] {
    let low = (hash as u64).to_le_bytes();
    let high = ((hash >> 64) as u64).to_le_bytes();
    let mut g = [0u8; GID_LEN];
    g[..8].copy_from_slice(&low);
    g[8..].copy_from_slice(&high);
    g
}

/// Length of [`attachment`]'s bytes.
pub const ATTACHMENT_LEN: usize = 8 + 8 + 1 + GID_LEN;

/// The attachment rmw_zenoh ≥ 0.2.4 (Jazzy) puts on every sample, as zenoh-ext's serializer
/// writes `(i64 sequence_number, i64 source_timestamp, [u8; 16] source_gid)`: the two integers
/// little endian, then the array as a sequence (LEB128 length `0x10`, then the 16 bytes).
/// `seq` counts from 1 per publisher; `source_timestamp_ns` is CLOCK_REALTIME in ns.
pub fn attachment(seq: i64, source_timestamp_ns: i64, gid: &[u8; GID_LEN]) -> [u8; ATTACHMENT_LEN] {
    let mut a = [0u8; ATTACHMENT_LEN];
    a[..8].copy_from_slice(&seq.to_le_bytes());
    a[8..16].copy_from_slice(&source_timestamp_ns.to_le_bytes());
    a[16] = GID_LEN as u8;
    a[17..].copy_from_slice(gid);
    a
}

const KEY_SEQ: &str = "sequence_number";
const KEY_TS: &str = "source_timestamp";
const KEY_GID: &str = "source_gid";

/// Length of [`attachment_keyed`]'s bytes.
pub const ATTACHMENT_KEYED_LEN: usize =
    1 + KEY_SEQ.len() + 8 + 1 + KEY_TS.len() + 8 + 1 + KEY_GID.len() + 1 + GID_LEN;

/// The attachment of rmw_zenoh 0.2.0–0.2.3 (Jazzy before mid 2025): each value preceded by its
/// name as a zenoh-ext string (LEB128 length, UTF-8 bytes): `"sequence_number"`, i64,
/// `"source_timestamp"`, i64, `"source_gid"`, 16-byte sequence. Those versions cannot read the
/// keyless form and newer ones cannot read this one (the sample is lost either way).
pub fn attachment_keyed(
    seq: i64,
    source_timestamp_ns: i64,
    gid: &[u8; GID_LEN],
) -> [u8; ATTACHMENT_KEYED_LEN] {
    let mut a = [0u8; ATTACHMENT_KEYED_LEN];
    let mut at = 0;
    let mut put = |b: &[u8]| {
        a[at..at + b.len()].copy_from_slice(b);
        at += b.len();
    };
    put(&[KEY_SEQ.len() as u8]);
    put(KEY_SEQ.as_bytes());
    put(&seq.to_le_bytes());
    put(&[KEY_TS.len() as u8]);
    put(KEY_TS.as_bytes());
    put(&source_timestamp_ns.to_le_bytes());
    put(&[KEY_GID.len() as u8]);
    put(KEY_GID.as_bytes());
    put(&[GID_LEN as u8]);
    put(gid);
    a
}

/// A decoded attachment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    /// Publisher sequence number.
    pub sequence_number: i64,
    /// CLOCK_REALTIME of the publish, ns.
    pub source_timestamp: i64,
    /// Publisher GID.
    pub source_gid: [u8; GID_LEN],
}

/// Why attachment bytes are neither form.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
#[error(
    "attachment of {0} bytes is neither the rmw_zenoh >= 0.2.4 form (33 bytes) nor the keyed 0.2.0-0.2.3 form (77 bytes)"
)]
pub struct AttachmentError(pub usize);

/// Reads either attachment form (for tests and for a subscriber).
///
/// # Errors
/// [`AttachmentError`] for anything else.
pub fn parse_attachment(b: &[u8]) -> Result<Attachment, AttachmentError> {
    let i64_at = |at: usize| {
        let mut x = [0u8; 8];
        x.copy_from_slice(&b[at..at + 8]);
        i64::from_le_bytes(x)
    };
    let gid_at = |at: usize| {
        let mut g = [0u8; GID_LEN];
        g.copy_from_slice(&b[at..at + GID_LEN]);
        g
    };
    if b.len() == ATTACHMENT_LEN && b[16] == GID_LEN as u8 {
        return Ok(Attachment {
            sequence_number: i64_at(0),
            source_timestamp: i64_at(8),
            source_gid: gid_at(17),
        });
    }
    if b.len() == ATTACHMENT_KEYED_LEN {
        let s1 = 1 + KEY_SEQ.len();
        let s2 = s1 + 8 + 1 + KEY_TS.len();
        let s3 = s2 + 8 + 1 + KEY_GID.len();
        if b[0] as usize == KEY_SEQ.len()
            && &b[1..s1] == KEY_SEQ.as_bytes()
            && &b[s1 + 9..s2] == KEY_TS.as_bytes()
            && &b[s2 + 9..s3] == KEY_GID.as_bytes()
            && b[s3] == GID_LEN as u8
        {
            return Ok(Attachment {
                sequence_number: i64_at(s1),
                source_timestamp: i64_at(s2),
                source_gid: gid_at(s3 + 1),
            });
        }
    }
    Err(AttachmentError(b.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ZID: &str = "a1b2c3d4e5f60718293a4b5c6d7e8f90";

    fn node() -> NodeIdentity<'static> {
        NodeIdentity {
            domain_id: 0,
            zid: ZID,
            node_id: 0,
            namespace: "",
            name: "contactd",
            enclave: "",
        }
    }

    #[test]
    fn type_constants_carry_the_computed_hashes() {
        for t in [WRENCH_STAMPED, CONTACT_STATE, CLASSIFIER_OUTPUT] {
            assert_eq!(t.hash, type_hash::rihs01(t.description), "{}", t.name);
            assert_eq!(t.name, t.description.type_name);
            let (pkg, name) = t.name.split_once("/msg/").unwrap();
            assert_eq!(t.dds_name, format!("{pkg}::msg::dds_::{name}_"));
        }
    }

    #[test]
    fn topic_key_expressions() {
        assert_eq!(
            topic_key_expr(0, "/", "/lwr/wrench", &WRENCH_STAMPED).unwrap(),
            "0/lwr/wrench/geometry_msgs::msg::dds_::WrenchStamped_/\
             RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"
        );
        assert_eq!(
            topic_key_expr(7, "lwr", "contact", &CONTACT_STATE).unwrap(),
            format!(
                "7/lwr/contact/contactd_msgs::msg::dds_::ContactState_/{}",
                CONTACT_STATE.hash
            )
        );
        assert_eq!(fully_qualified_topic("", "chatter").unwrap(), "/chatter");
        assert_eq!(fully_qualified_topic("/a/b", "c/d").unwrap(), "/a/b/c/d");
        for bad in ["", "a//b", "a/", "1a", "a b", "~/x", "a/2b"] {
            assert!(fully_qualified_topic("/", bad).is_err(), "{bad:?}");
        }
        assert!(fully_qualified_topic("/ns/", "x").is_err());
    }

    #[test]
    fn liveliness_tokens() {
        assert_eq!(
            node_liveliness_token(&node()).unwrap(),
            format!("@ros2_lv/0/{ZID}/0/0/NN/%/%/contactd")
        );
        let n = NodeIdentity {
            namespace: "/robots/lwr",
            node_id: 3,
            ..node()
        };
        assert_eq!(
            node_liveliness_token(&n).unwrap(),
            format!("@ros2_lv/0/{ZID}/3/3/NN/%/%robots%lwr/contactd")
        );
        assert_eq!(
            publisher_liveliness_token(&n, 4, "wrench", &WRENCH_STAMPED, &Qos::ros_default())
                .unwrap(),
            format!(
                "@ros2_lv/0/{ZID}/3/4/MP/%/%robots%lwr/contactd/%robots%lwr%wrench/\
                 geometry_msgs::msg::dds_::WrenchStamped_/{}/:2:,10:,:,:,,",
                WRENCH_STAMPED.hash
            )
        );
        assert!(matches!(
            node_liveliness_token(&NodeIdentity {
                name: "a/b",
                ..node()
            }),
            Err(NameError::SlashInNodeName(_))
        ));
        assert!(
            node_liveliness_token(&NodeIdentity {
                zid: "xyz",
                ..node()
            })
            .is_err()
        );
        assert_eq!(graph_key_expr(0), "@ros2_lv/0/**");
    }

    #[test]
    fn qos_strings_leave_rmw_zenoh_defaults_empty() {
        assert_eq!(qos_to_keyexpr(&Qos::RMW_ZENOH_DEFAULT), "::,:,:,:,,");
        assert_eq!(qos_to_keyexpr(&Qos::ros_default()), ":2:,10:,:,:,,");
        assert_eq!(qos_to_keyexpr(&Qos::sensor_data()), "2:2:,5:,:,:,,");
        let q = Qos {
            history: History::KeepAll,
            deadline: RmwDuration { sec: 1, nsec: 500 },
            liveliness: Liveliness::ManualByTopic,
            liveliness_lease: RmwDuration { sec: 2, nsec: 0 },
            ..Qos::ros_default()
        };
        assert_eq!(qos_to_keyexpr(&q), ":2:2,10:1,500:,:3,2,0");
    }

    #[test]
    fn attachments_are_byte_exact() {
        let gid: [u8; 16] = std::array::from_fn(|i| i as u8 + 1);
        let a = attachment(1, 0x0102_0304_0506_0708, &gid);
        let mut want = vec![1, 0, 0, 0, 0, 0, 0, 0, 8, 7, 6, 5, 4, 3, 2, 1, 16];
        want.extend_from_slice(&gid);
        assert_eq!(a.to_vec(), want);
        let k = attachment_keyed(1, 0x0102_0304_0506_0708, &gid);
        let mut want = vec![15];
        want.extend_from_slice(b"sequence_number");
        want.extend_from_slice(&1i64.to_le_bytes());
        want.push(16);
        want.extend_from_slice(b"source_timestamp");
        want.extend_from_slice(&0x0102_0304_0506_0708i64.to_le_bytes());
        want.push(10);
        want.extend_from_slice(b"source_gid");
        want.push(16);
        want.extend_from_slice(&gid);
        assert_eq!(k.to_vec(), want);
        let back = Attachment {
            sequence_number: 1,
            source_timestamp: 0x0102_0304_0506_0708,
            source_gid: gid,
        };
        assert_eq!(parse_attachment(&a).unwrap(), back);
        assert_eq!(parse_attachment(&k).unwrap(), back);
        for n in 0..k.len() {
            assert!(parse_attachment(&k[..n]).is_err() || n == ATTACHMENT_LEN);
        }
        assert_eq!(
            gid_from_xxh3_128(0x1122_3344_5566_7788_99aa_bbcc_ddee_ff00),
            [
                0x00, 0xff, 0xee, 0xdd, 0xcc, 0xbb, 0xaa, 0x99, 0x88, 0x77, 0x66, 0x55, 0x44, 0x33,
                0x22, 0x11
            ]
        );
    }
}
