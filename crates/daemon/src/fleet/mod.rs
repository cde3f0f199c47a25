//! The Zenoh bridge: the classifier's output on a fleet key space (`docs/zenoh.md`), and the
//! same robot as a ROS 2 node through rmw_zenoh's key expressions ([`ros2`]).
//!
//! Off the real-time path by construction: its only input is an output tap ([`crate::tap`])
//! of the classifier thread, its own thread does every Zenoh call, and Zenoh's own runtime
//! threads are started by [`open`] from the thread that starts the daemon (never from the FRI
//! thread, so none inherits SCHED_FIFO). A slow or vanished peer costs at most this tap's
//! samples (counted in `rings.to_zenoh_drops`): puts use `CongestionControl::Drop`, so Zenoh
//! drops rather than blocks when a link's queue is full.
//!
//! Contract:
//! - [`open`] opens the session and declares everything (publishers, queryables, liveliness
//!   tokens) before any daemon thread starts: a bad endpoint is a start-up error naming
//!   `[zenoh]`, not a half-started daemon.
//! - Every measurement popped (lost-controller markers aside) is kept as the latest (answered on `state` queries); every
//!   `decimation`-th is put on `state` and `wrench` (and the ROS 2 topics). Health is put once
//!   a second when the telemetry thread has a newer record.
//! - The classifier wakes this thread only while some subscriber matches one of its
//!   publishers (checked once a second); otherwise a backstop tick drains the tap.

pub mod keys;
pub mod ros2;

use std::sync::atomic::Ordering::Relaxed;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use contactd_subscriber::health::HealthRepr;
use contactd_subscriber::protocol::{SAMPLE_LEN, SAMPLE_PRIOR_LEN};
use zenoh::Wait as _;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};

use crate::DaemonError;
use crate::config::zenoh::{StateEncoding, Stream, ZenohConfig};
use crate::sample::ClassifiedSample;
use crate::tap::TapReceiver;
use crate::telemetry::{FleetCounters, Telemetry};

use keys::RobotKeys;

/// Longest sleep between tap drains while nobody listens (and between matching checks).
pub const BACKSTOP: Duration = Duration::from_millis(100);
/// How often matching subscribers and the health record are looked at (1 s).
const TICK_NS: u64 = 1_000_000_000;

/// What queryables answer from: written by the bridge thread, read by Zenoh's callbacks.
#[derive(Debug, Default)]
struct Latest {
    sample: Option<ClassifiedSample>,
    health: Option<HealthRepr>,
}

/// An open session with everything declared; [`FleetBridge::run`] is the thread's body.
pub struct FleetBridge {
    cfg: ZenohConfig,
    keys: RobotKeys,
    phases: Vec<String>,
    session: zenoh::Session,
    state: Option<zenoh::pubsub::Publisher<'static>>,
    wrench: Option<zenoh::pubsub::Publisher<'static>>,
    health: Option<zenoh::pubsub::Publisher<'static>>,
    ros2: Option<ros2::Ros2Node>,
    _alive: zenoh::liveliness::LivelinessToken,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    latest: Arc<Mutex<Latest>>,
    counters: Arc<FleetCounters>,
    telemetry: Arc<Telemetry>,
    json: Vec<u8>,
    bin: Vec<u8>,
}

impl std::fmt::Debug for FleetBridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FleetBridge")
            .field("robot", &self.cfg.robot)
            .field("zid", &self.session.zid().to_string())
            .finish_non_exhaustive()
    }
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> DaemonError {
    let what = what.into();
    move |e| DaemonError::Zenoh {
        what,
        message: e.to_string(),
    }
}

/// The Zenoh session configuration `[zenoh]` asks for.
///
/// # Errors
/// [`DaemonError::Zenoh`] when Zenoh refuses a value (an endpoint it cannot parse).
pub fn session_config(cfg: &ZenohConfig) -> Result<zenoh::Config, DaemonError> {
    let mut z = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".to_owned());
    let mut set = |key: &str, value: String| {
        z.insert_json5(key, &value).map_err(|e| DaemonError::Zenoh {
            what: format!("config {key} = {value}"),
            message: e.to_string(),
        })
    };
    set(
        "mode",
        format!("\"{}\"", if cfg.client_mode { "client" } else { "peer" }),
    )?;
    if !cfg.listen.is_empty() {
        set("listen/endpoints", json(&cfg.listen))?;
    }
    if !cfg.connect.is_empty() {
        set("connect/endpoints", json(&cfg.connect))?;
    }
    set("scouting/multicast/enabled", cfg.scouting.to_string())?;
    Ok(z)
}

/// Opens the session and declares the fleet keys (and the ROS 2 node when `zenoh.ros2`).
///
/// # Errors
/// [`DaemonError::Zenoh`] naming what could not be opened or declared.
pub fn open(
    cfg: &ZenohConfig,
    phases: &[String],
    model_json: Option<&str>,
    config_toml: String,
    telemetry: Arc<Telemetry>,
) -> Result<FleetBridge, DaemonError> {
    let session = zenoh::open(session_config(cfg)?)
        .wait()
        .map_err(zerr("session"))?;
    let keys = RobotKeys::new(&cfg.robot);
    let publisher = |key: &str, enc: Encoding, prio: Priority| {
        session
            .declare_publisher(key.to_owned())
            .encoding(enc)
            .congestion_control(CongestionControl::Drop)
            .priority(prio)
            .wait()
            .map_err(zerr(key.to_owned()))
    };
    let state_enc = state_encoding(cfg.state_encoding);
    let pick = |s: Stream| cfg.publishes(s);
    let state = pick(Stream::State)
        .then(|| publisher(&keys.state, state_enc, Priority::DataHigh))
        .transpose()?;
    let wrench = pick(Stream::Wrench)
        .then(|| publisher(&keys.wrench, Encoding::APPLICATION_JSON, Priority::DataHigh))
        .transpose()?;
    let health = pick(Stream::Health)
        .then(|| publisher(&keys.health, Encoding::APPLICATION_JSON, Priority::Data))
        .transpose()?;
    let alive = session
        .liveliness()
        .declare_token(keys.alive.clone())
        .wait()
        .map_err(zerr(keys.alive.clone()))?;

    let latest = Arc::new(Mutex::new(Latest::default()));
    let counters = Arc::new(FleetCounters::default());
    let mut queryables = Vec::new();
    // The latest state, on the state key itself: `get contactd/*/state` is the fleet's now.
    {
        let latest = Arc::clone(&latest);
        let counters = Arc::clone(&counters);
        let key = keys.state.clone();
        let phases = phases.to_vec();
        let encoding = cfg.state_encoding;
        let q = session
            .declare_queryable(keys.state.clone())
            .callback(move |query| {
                let sample = latest.lock().ok().and_then(|l| l.sample);
                if let Some(c) = sample {
                    let mut payload = Vec::new();
                    write_state(
                        &crate::publish::to_wire(&c),
                        encoding,
                        &phases,
                        &mut payload,
                    );
                    let _ = query
                        .reply(key.clone(), payload)
                        .encoding(state_encoding(encoding))
                        .wait();
                }
                counters.queries.fetch_add(1, Relaxed);
            })
            .wait()
            .map_err(zerr(format!("queryable {}", keys.state)))?;
        queryables.push(q);
    }
    {
        let latest = Arc::clone(&latest);
        let counters = Arc::clone(&counters);
        let key = keys.health.clone();
        let q = session
            .declare_queryable(keys.health.clone())
            .callback(move |query| {
                let h = latest.lock().ok().and_then(|l| l.health);
                if let Some(h) = h {
                    let mut out = Vec::new();
                    h.write_json(&mut out);
                    let _ = query
                        .reply(key.clone(), out)
                        .encoding(Encoding::APPLICATION_JSON)
                        .wait();
                }
                counters.queries.fetch_add(1, Relaxed);
            })
            .wait()
            .map_err(zerr(format!("queryable {}", keys.health)))?;
        queryables.push(q);
    }
    for (key, body, enc) in [
        (
            keys.model.clone(),
            keys::model_card(model_json).to_string().into_bytes(),
            Encoding::APPLICATION_JSON,
        ),
        (
            keys.config.clone(),
            config_toml.into_bytes(),
            Encoding::TEXT_PLAIN.with_schema("toml"),
        ),
    ] {
        let counters = Arc::clone(&counters);
        let k = key.clone();
        let q = session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let _ = query
                    .reply(k.clone(), body.clone())
                    .encoding(enc.clone())
                    .wait();
                counters.queries.fetch_add(1, Relaxed);
            })
            .wait()
            .map_err(zerr(format!("queryable {key}")))?;
        queryables.push(q);
    }
    let ros2 = if cfg.ros2 {
        Some(ros2::Ros2Node::declare(&session, cfg)?)
    } else {
        None
    };
    Ok(FleetBridge {
        cfg: cfg.clone(),
        keys,
        phases: phases.to_vec(),
        session,
        state,
        wrench,
        health,
        ros2,
        _alive: alive,
        _queryables: queryables,
        latest,
        counters,
        telemetry,
        json: Vec::with_capacity(2048),
        bin: Vec::with_capacity(SAMPLE_PRIOR_LEN),
    })
}

/// The Zenoh encoding `state` is put (and answered) with.
fn state_encoding(e: StateEncoding) -> Encoding {
    match e {
        StateEncoding::Json => Encoding::APPLICATION_JSON,
        StateEncoding::Binary => {
            Encoding::APPLICATION_OCTET_STREAM.with_schema("contactd-subscriber-sample-v1")
        }
    }
}

/// One `state` payload into `out` (cleared first).
fn write_state(
    s: &contactd_subscriber::protocol::SampleRepr,
    e: StateEncoding,
    phases: &[String],
    out: &mut Vec<u8>,
) {
    match e {
        StateEncoding::Json => {
            out.clear();
            s.write_json(phases, out);
        }
        StateEncoding::Binary => write_state_binary(s, out),
    }
}

/// The subscriber protocol's SAMPLE datagram (or SAMPLE_PRIOR when a prior is loaded).
fn write_state_binary(s: &contactd_subscriber::protocol::SampleRepr, out: &mut Vec<u8>) {
    out.clear();
    if s.prior.is_some() {
        let mut b = [0u8; SAMPLE_PRIOR_LEN];
        s.emit_prior(&mut b);
        out.extend_from_slice(&b);
    } else {
        let mut b = [0u8; SAMPLE_LEN];
        s.emit(&mut b);
        out.extend_from_slice(&b);
    }
}

impl FleetBridge {
    /// The bridge's counters (shared with the status query).
    pub fn counters(&self) -> Arc<FleetCounters> {
        Arc::clone(&self.counters)
    }

    /// This session's Zenoh id.
    pub fn zid(&self) -> String {
        self.session.zid().to_string()
    }

    /// Whether any subscriber matches one of the per-sample publishers.
    fn anyone_listens(&self) -> bool {
        let m = |p: &Option<zenoh::pubsub::Publisher<'static>>| {
            p.as_ref()
                .and_then(|p| p.matching_status().wait().ok())
                .is_some_and(|s| s.matching())
        };
        m(&self.state) || m(&self.wrench) || self.ros2.as_ref().is_some_and(|r| r.anyone_listens())
    }

    fn put(
        &self,
        p: &zenoh::pubsub::Publisher<'static>,
        payload: &[u8],
        last_err: &mut u64,
    ) -> bool {
        match p.put(payload.to_vec()).wait() {
            Ok(()) => true,
            Err(e) => {
                self.counters.put_errors.fetch_add(1, Relaxed);
                let now = crate::clock::mono_ns();
                if now.saturating_sub(*last_err) >= TICK_NS {
                    *last_err = now;
                    tracing::warn!(key = %p.key_expr(), error = %e, "zenoh put refused");
                }
                false
            }
        }
    }

    fn publish(&mut self, c: &ClassifiedSample, last_err: &mut u64) {
        let s = crate::publish::to_wire(c);
        if let Some(p) = &self.state {
            write_state(&s, self.cfg.state_encoding, &self.phases, &mut self.json);
            if self.put(p, &self.json, last_err) {
                self.counters.state_puts.fetch_add(1, Relaxed);
            }
        }
        if let Some(p) = &self.wrench {
            keys::write_wrench_json(c, &mut self.bin);
            if self.put(p, &self.bin, last_err) {
                self.counters.wrench_puts.fetch_add(1, Relaxed);
            }
        }
        if let Some(r) = self.ros2.as_mut() {
            let n = r.publish(c, &self.phases, &self.cfg.robot, &self.counters);
            self.counters.ros2_puts.fetch_add(n, Relaxed);
        }
    }

    fn publish_health(&mut self, last_seen: &mut Option<HealthRepr>, last_err: &mut u64) {
        let Some(h) = self.telemetry.health() else {
            return;
        };
        if last_seen.as_ref() == Some(&h) {
            return;
        }
        *last_seen = Some(h);
        if let Ok(mut l) = self.latest.lock() {
            l.health = Some(h);
        }
        if let Some(p) = &self.health {
            self.json.clear();
            h.write_json(&mut self.json);
            if self.put(p, &self.json, last_err) {
                self.counters.health_puts.fetch_add(1, Relaxed);
            }
        }
    }

    /// The bridge thread's body: drains `tap` until the classifier hangs up.
    pub fn run(mut self, mut tap: TapReceiver) -> crate::threads::Ended {
        let mut n: u64 = 0;
        let mut last_tick = 0u64;
        let mut last_err = 0u64;
        let mut last_health = None;
        loop {
            let mut newest = None;
            while let Ok(c) = tap.rx.pop() {
                self.counters.samples.fetch_add(1, Relaxed);
                // Lost-controller markers carry no measurement: not published, not "latest".
                if c.flags & crate::sample::flags::CONTROLLER_LOST != 0 {
                    continue;
                }
                newest = Some(c);
                n += 1;
                if n.is_multiple_of(u64::from(self.cfg.decimation)) {
                    self.publish(&c, &mut last_err);
                }
            }
            if let Some(c) = newest
                && let Ok(mut l) = self.latest.lock()
            {
                l.sample = Some(c);
            }
            let now = crate::clock::mono_ns();
            if now.saturating_sub(last_tick) >= TICK_NS {
                last_tick = now;
                tap.set_listening(self.anyone_listens());
                self.publish_health(&mut last_health, &mut last_err);
            }
            if tap.is_abandoned() && tap.rx.is_empty() {
                break;
            }
            std::thread::park_timeout(BACKSTOP);
        }
        // Undeclare in order (tokens and queryables with the session) so peers see the robot
        // leave at once rather than at the session lease's end.
        let _ = self.session.close().wait();
        let _ = &self.keys;
        Ok(())
    }
}
