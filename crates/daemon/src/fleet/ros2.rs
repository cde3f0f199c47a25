//! The robot as a ROS 2 node on rmw_zenoh (`docs/ros2.md`): node `<ns>/contactd` publishing
//! `<ns>/wrench` (`geometry_msgs/msg/WrenchStamped`) and `<ns>/contact_state`
//! (`contactd_msgs/msg/ContactState`), CDR payloads with rmw_zenoh's attachment on every
//! sample, and the liveliness tokens its graph cache reads. Names, tokens, hashes, attachments
//! and CDR come from `contactd-ros2` (pure); this file only declares and puts.

use std::sync::atomic::Ordering::Relaxed;

use contactd_ros2::cdr::Time;
use contactd_ros2::msgs::{self, ContactState};
use contactd_ros2::rmw::{self, NodeIdentity, Qos, RosType};
use zenoh::Wait as _;
use zenoh::qos::CongestionControl;

use crate::DaemonError;
use crate::config::zenoh::ZenohConfig;
use crate::sample::ClassifiedSample;
use crate::telemetry::FleetCounters;

/// The node's name (its namespace is `zenoh.ros2_namespace`).
pub const NODE_NAME: &str = "contactd";
/// Topic of the measured wrench, relative to the namespace.
pub const TOPIC_WRENCH: &str = "wrench";
/// Topic of the classifier's output, relative to the namespace.
pub const TOPIC_CONTACT_STATE: &str = "contact_state";

/// One ROS 2 publisher: its Zenoh publisher, GID, and rmw_zenoh sequence number.
struct RosPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    gid: [u8; rmw::GID_LEN],
    seq: i64,
}

/// The node and its two publishers.
pub struct Ros2Node {
    _node_token: zenoh::liveliness::LivelinessToken,
    wrench: RosPublisher,
    state: RosPublisher,
    buf: Vec<u8>,
}

impl std::fmt::Debug for Ros2Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Node").finish_non_exhaustive()
    }
}

fn name_err(what: &str) -> impl FnOnce(rmw::NameError) -> DaemonError + '_ {
    move |e| DaemonError::Zenoh {
        what: what.to_owned(),
        message: e.to_string(),
    }
}

fn zerr(what: String) -> impl FnOnce(zenoh::Error) -> DaemonError {
    move |e| DaemonError::Zenoh {
        what,
        message: e.to_string(),
    }
}

/// rmw_zenoh's GID of an entity: XXH3-128 of its liveliness key expression.
pub fn gid_of(token: &str) -> [u8; rmw::GID_LEN] {
    rmw::gid_from_xxh3_128(twox_hash::xxh3::hash128(token.as_bytes()))
}

impl Ros2Node {
    /// Declares the node token, and per topic the publisher and its token. Entity ids follow
    /// rmw_zenoh: one counter per session, the node 0, its publishers 1 and 2.
    ///
    /// # Errors
    /// [`DaemonError::Zenoh`] naming the name or declaration that failed.
    pub fn declare(session: &zenoh::Session, cfg: &ZenohConfig) -> Result<Ros2Node, DaemonError> {
        let zid = session.zid().to_string();
        let node = NodeIdentity {
            domain_id: cfg.ros2_domain_id,
            zid: &zid,
            node_id: 0,
            namespace: &cfg.ros2_namespace,
            name: NODE_NAME,
            enclave: "",
        };
        let node_key = rmw::node_liveliness_token(&node).map_err(name_err("ROS 2 node name"))?;
        let node_token = session
            .liveliness()
            .declare_token(node_key.clone())
            .wait()
            .map_err(zerr(node_key))?;
        // rclcpp's default publisher QoS: reliable, volatile, keep last 10; what `ros2 topic
        // echo` asks for. Volatile needs no publication cache, so a plain publisher stands in
        // for rmw_zenoh's.
        let qos = Qos::ros_default();
        let declare = |id: u64, topic: &str, ty: &RosType| -> Result<RosPublisher, DaemonError> {
            let key = rmw::topic_key_expr(cfg.ros2_domain_id, &cfg.ros2_namespace, topic, ty)
                .map_err(name_err("ROS 2 topic"))?;
            let token_key = rmw::publisher_liveliness_token(&node, id, topic, ty, &qos)
                .map_err(name_err("ROS 2 publisher"))?;
            let publisher = session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(zerr(key))?;
            let token = session
                .liveliness()
                .declare_token(token_key.clone())
                .wait()
                .map_err(zerr(token_key.clone()))?;
            Ok(RosPublisher {
                publisher,
                _token: token,
                gid: gid_of(&token_key),
                seq: 0,
            })
        };
        Ok(Ros2Node {
            _node_token: node_token,
            wrench: declare(1, TOPIC_WRENCH, &rmw::WRENCH_STAMPED)?,
            state: declare(2, TOPIC_CONTACT_STATE, &rmw::CONTACT_STATE)?,
            buf: Vec::with_capacity(1024),
        })
    }

    /// Whether a subscriber matches either topic.
    pub fn anyone_listens(&self) -> bool {
        [&self.wrench, &self.state].iter().any(|p| {
            p.publisher
                .matching_status()
                .wait()
                .is_ok_and(|s| s.matching())
        })
    }

    /// Puts both messages of one sample; returns how many Zenoh accepted.
    pub fn publish(
        &mut self,
        c: &ClassifiedSample,
        phases: &[String],
        frame_id: &str,
        counters: &FleetCounters,
    ) -> u64 {
        let s = &c.sample;
        let stamp = Time::from_ns(s.recv_realtime_ns);
        let wrench = s.wrench.map(f64::from);
        msgs::encode_wrench_stamped(&mut self.buf, stamp, frame_id, &wrench);
        let mut ok = u64::from(put(&mut self.wrench, &self.buf, counters));
        let w = crate::publish::to_wire(c);
        let n = usize::from(w.n_phases).min(phases.len());
        let m = ContactState {
            stamp,
            frame_id,
            seq: c.seq,
            fri_seq: s.fri_seq,
            fri_state: w.state.code(),
            fri_quality: w.quality.code(),
            fri_timestamp: s.fri_timestamp,
            flags: w.flags,
            valid: w.valid,
            unknown: w.flags & crate::sample::flags::UNKNOWN_CONTACT != 0,
            decision: w.decision,
            decision_filtered: w.decision_filtered,
            margin: w.margin,
            margin_filtered: w.margin_filtered,
            novelty: w.novelty.unwrap_or(f64::NAN),
            phases: &phases[..n],
            log_likelihood: &w.log_likelihood[..n],
            posterior: &w.posterior[..n],
            posterior_filtered: &w.posterior_filtered[..n],
            wrench,
        };
        msgs::encode_contact_state(&mut self.buf, &m);
        ok += u64::from(put(&mut self.state, &self.buf, counters));
        ok
    }
}

fn put(p: &mut RosPublisher, payload: &[u8], counters: &FleetCounters) -> bool {
    p.seq += 1;
    let now = i64::try_from(crate::clock::realtime_ns()).unwrap_or(i64::MAX);
    let att = rmw::attachment(p.seq, now, &p.gid);
    match p
        .publisher
        .put(payload.to_vec())
        .attachment(att.to_vec())
        .wait()
    {
        Ok(()) => true,
        Err(_) => {
            counters.put_errors.fetch_add(1, Relaxed);
            false
        }
    }
}
