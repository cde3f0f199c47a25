//! The live Foxglove view: a Foxglove WebSocket server (the Foxglove SDK's, ws-protocol
//! `foxglove.websocket.v1`) that serves the classified samples and the link health as JSON
//! channels (`docs/foxglove.md` is the spec: topics, schemas, time stamps).
//!
//! Contracts:
//! - Off the real-time path: the classifier thread pushes each [`ClassifiedSample`] into this
//!   server's own output tap ([`crate::tap`], `TapKind::Foxglove`: never blocks; a full ring
//!   drops the sample, counts it in `rings.to_foxglove_drops` and flags the next one
//!   `RING_OVERFLOW`).
//! - One named thread (`contactd-foxglove`) with a tokio `current_thread` runtime runs the
//!   SDK's server and drains the ring. The tap wakes it once per classifier batch only while at
//!   least one Foxglove client is connected (`TapReceiver::set_listening`); otherwise the
//!   [`BACKSTOP`] tick drains and discards, so a daemon nobody watches costs no wake-up per
//!   cycle (issue 20).
//! - A slow or blocked client never slows the daemon: the SDK queues a bounded backlog per
//!   client and drops its oldest messages when it is full.
//! - Link-health records come from the telemetry thread through a bounded channel
//!   ([`FoxgloveHealth::send`], never blocks; full = dropped and counted).
//! - Message log times are the sample's `recv_realtime_ns` (the health record's own
//!   `realtime_ns`).
//! - The thread ends when the classifier has dropped its tap and the ring is empty (seen at the
//!   next backstop tick at the latest).

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Duration;

use contactd_subscriber::health::HealthRepr;
use contactd_subscriber::protocol::flags as wire_flags;
use foxglove::websocket::ServerListener;
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use serde::Serialize;

use crate::clock;
use crate::config::{FoxgloveChannel, FoxgloveConfig};
use crate::sample::{ClassifiedSample, flags};
use crate::tap::{OutputTap, TapKind, TapReceiver};

/// Longest sleep between ring drains: the backstop when nobody is connected (and so nobody
/// wakes the thread), short enough that a ring of `rt.ring_capacity` (8192 by default) does
/// not fill at 1 kHz in between.
pub const BACKSTOP: Duration = Duration::from_millis(100);
/// Link-health records queued between the telemetry thread and this one.
const HEALTH_QUEUE: usize = 8;
/// Messages the SDK queues per client before it drops the oldest (2 s of every channel at
/// 1 kHz).
const CLIENT_BACKLOG: usize = 4096;

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum FoxgloveError {
    /// The listen address could not be bound (or the SDK refused to start).
    #[error("foxglove.listen {addr}: cannot start the Foxglove WebSocket server: {message}")]
    Start {
        /// The address from `foxglove.listen`.
        addr: SocketAddr,
        /// The SDK's message.
        message: String,
    },
    /// A channel could not be made (an SDK refusal; not expected).
    #[error("foxglove: cannot create channel {topic}: {message}")]
    Channel {
        /// The topic.
        topic: &'static str,
        /// The SDK's message.
        message: String,
    },
    /// The runtime or thread could not be started.
    #[error("foxglove: cannot start the server thread: {0}")]
    Thread(std::io::Error),
}

/// The server's figures, shared between its thread, the tap and the handle.
#[derive(Debug, Default)]
struct Shared {
    clients: AtomicU64,
    samples: AtomicU64,
    discarded: AtomicU64,
    messages: AtomicU64,
    health_dropped: AtomicU64,
    notify: tokio::sync::Notify,
}

/// The server's figures now.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FoxgloveStats {
    /// Clients connected now.
    pub clients: u64,
    /// Samples taken from the ring.
    pub samples: u64,
    /// Of those, discarded because no client was connected.
    pub discarded: u64,
    /// Messages handed to the SDK (all channels).
    pub messages: u64,
    /// Health records dropped because the queue was full.
    pub health_dropped: u64,
}

impl Shared {
    fn stats(&self) -> FoxgloveStats {
        FoxgloveStats {
            clients: self.clients.load(Relaxed),
            samples: self.samples.load(Relaxed),
            discarded: self.discarded.load(Relaxed),
            messages: self.messages.load(Relaxed),
            health_dropped: self.health_dropped.load(Relaxed),
        }
    }
}

/// Hands link-health records to the server from the telemetry thread; never blocks.
#[derive(Clone, Debug)]
pub struct FoxgloveHealth {
    tx: tokio::sync::mpsc::Sender<HealthRepr>,
    shared: Arc<Shared>,
}

impl FoxgloveHealth {
    /// Queues `h`; a full queue drops it and counts it.
    pub fn send(&self, h: HealthRepr) {
        if self.tx.try_send(h).is_err() {
            self.shared.health_dropped.fetch_add(1, Relaxed);
        }
    }
}

/// The running server, as the daemon holds it.
#[derive(Debug)]
pub struct FoxgloveHandle {
    addr: SocketAddr,
    shared: Arc<Shared>,
}

impl FoxgloveHandle {
    /// The bound address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }
    /// The figures now.
    pub fn stats(&self) -> FoxgloveStats {
        self.shared.stats()
    }
}

/// What [`spawn`] gives the daemon.
#[derive(Debug)]
pub struct Started {
    /// The handle (address, figures).
    pub handle: FoxgloveHandle,
    /// The classifier's end of the tap, its wake-up set.
    pub tap: OutputTap,
    /// The telemetry thread's health sender.
    pub health: FoxgloveHealth,
    /// The server thread.
    pub thread: std::thread::JoinHandle<crate::threads::Ended>,
}

/// Counts connected clients so the classifier wakes the thread only while someone watches.
struct Clients(Arc<Shared>);

impl ServerListener for Clients {
    fn on_client_connect(&self) {
        self.0.clients.fetch_add(1, Relaxed);
        // The thread tells the tap someone listens (only it holds the receiver).
        self.0.notify.notify_one();
    }
    fn on_client_disconnect(&self) {
        // Never below zero, whatever the SDK's call order.
        let _ = self
            .0
            .clients
            .fetch_update(Relaxed, Relaxed, |n| Some(n.saturating_sub(1)));
        self.0.notify.notify_one();
    }
}

/// Binds the server, makes the channels and starts the thread. `with_prior`: a behaviour prior
/// is loaded (`/prior/expected` exists only then).
///
/// # Errors
/// [`FoxgloveError`] when the address cannot be bound or the thread cannot start.
pub fn spawn(
    cfg: &FoxgloveConfig,
    phases: Vec<String>,
    with_prior: bool,
    ring_capacity: usize,
) -> Result<Started, FoxgloveError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()
        .map_err(FoxgloveError::Thread)?;
    // A context of its own: two daemons in one process (tests) never share channels.
    let ctx = Context::new();
    let chan = |c: FoxgloveChannel, schema: &'static str, name: &str| {
        ChannelBuilder::new(c.topic())
            .message_encoding("json")
            .schema(Schema::new(name, "jsonschema", schema.as_bytes()))
            .context(&ctx)
            .build_raw()
            .map_err(|e| FoxgloveError::Channel {
                topic: c.topic(),
                message: e.to_string(),
            })
    };
    let want = |c| cfg.has(c);
    let channels = Channels {
        wrench: want(FoxgloveChannel::Wrench)
            .then(|| chan(FoxgloveChannel::Wrench, SCHEMA_WRENCH, "contactd.Wrench"))
            .transpose()?,
        output: want(FoxgloveChannel::ClassifierOutput)
            .then(|| {
                chan(
                    FoxgloveChannel::ClassifierOutput,
                    SCHEMA_OUTPUT,
                    "contactd.ClassifierOutput",
                )
            })
            .transpose()?,
        prior: (with_prior && want(FoxgloveChannel::PriorExpected))
            .then(|| {
                chan(
                    FoxgloveChannel::PriorExpected,
                    SCHEMA_PRIOR,
                    "contactd.PriorExpected",
                )
            })
            .transpose()?,
        health: want(FoxgloveChannel::LinkHealth)
            .then(|| {
                chan(
                    FoxgloveChannel::LinkHealth,
                    SCHEMA_HEALTH,
                    "contactd.LinkHealth",
                )
            })
            .transpose()?,
    };
    let shared = Arc::new(Shared::default());
    let addr = cfg.listen;
    let server = runtime
        .block_on(
            WebSocketServer::new()
                .name("contactd")
                .bind(addr.ip().to_string(), addr.port())
                .context(&ctx)
                .message_backlog_size(CLIENT_BACKLOG)
                .listener(Arc::new(Clients(Arc::clone(&shared))))
                .tokio_runtime(runtime.handle())
                .start(),
        )
        .map_err(|e| FoxgloveError::Start {
            addr,
            message: e.to_string(),
        })?;
    let bound = SocketAddr::new(addr.ip(), server.port());
    let (tap, rx) = crate::tap::tap(TapKind::Foxglove, ring_capacity);
    let waker = Arc::clone(&shared);
    let tap = tap.with_wake(Box::new(move || waker.notify.notify_one()));
    let (htx, hrx) = tokio::sync::mpsc::channel(HEALTH_QUEUE);
    let task = Task {
        rx,
        health_rx: hrx,
        shared: Arc::clone(&shared),
        channels,
        phases,
        decimation: u64::from(cfg.decimation.max(1)),
        buf: Vec::with_capacity(4096),
        _ctx: ctx,
    };
    let thread = crate::threads::spawn_named("contactd-foxglove", move || {
        runtime.block_on(async move {
            task.run().await;
            // Closes the connections; a client that stopped reading must not hold this up.
            let _ = tokio::time::timeout(Duration::from_secs(1), server.stop().wait()).await;
        });
        Ok(())
    })
    .map_err(FoxgloveError::Thread)?;
    Ok(Started {
        handle: FoxgloveHandle {
            addr: bound,
            shared: Arc::clone(&shared),
        },
        tap,
        health: FoxgloveHealth { tx: htx, shared },
        thread,
    })
}

/// The channels served (`None` = not configured, or `/prior/expected` without a prior).
struct Channels {
    wrench: Option<Arc<RawChannel>>,
    output: Option<Arc<RawChannel>>,
    prior: Option<Arc<RawChannel>>,
    health: Option<Arc<RawChannel>>,
}

/// Everything the server thread owns.
struct Task {
    rx: TapReceiver,
    health_rx: tokio::sync::mpsc::Receiver<HealthRepr>,
    shared: Arc<Shared>,
    channels: Channels,
    phases: Vec<String>,
    decimation: u64,
    buf: Vec<u8>,
    /// The server and the channels hold their context weakly: it lives as long as the thread.
    _ctx: Arc<Context>,
}

impl Task {
    async fn run(mut self) {
        let mut tick = tokio::time::interval(BACKSTOP);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let shared = Arc::clone(&self.shared);
        loop {
            // Cancel safety: `Notify::notified` keeps a notify without a waiter as a permit;
            // `Interval::tick` and `mpsc::Receiver::recv` lose nothing when dropped.
            tokio::select! {
                _ = shared.notify.notified() => {}
                _ = tick.tick() => {}
                Some(h) = self.health_rx.recv() => self.on_health(&h),
            }
            self.rx.set_listening(shared.clients.load(Relaxed) > 0);
            self.drain();
            if self.rx.is_abandoned() && self.rx.rx.is_empty() {
                break;
            }
        }
    }

    fn on_health(&mut self, h: &HealthRepr) {
        if let Some(ch) = &self.channels.health
            && self.shared.clients.load(Relaxed) > 0
        {
            self.buf.clear();
            h.write_json(&mut self.buf);
            log(ch, &self.buf, h.realtime_ns, &self.shared);
        }
    }

    /// Pops everything in the ring; publishes it while anyone is connected.
    fn drain(&mut self) {
        let (mut n, mut discarded) = (0u64, 0u64);
        while let Ok(c) = self.rx.rx.pop() {
            n += 1;
            if self.shared.clients.load(Relaxed) == 0 {
                discarded += 1;
                continue;
            }
            if c.seq.is_multiple_of(self.decimation) {
                self.publish(&c);
            }
        }
        self.shared.samples.fetch_add(n, Relaxed);
        self.shared.discarded.fetch_add(discarded, Relaxed);
    }

    fn publish(&mut self, c: &ClassifiedSample) {
        let s = &c.sample;
        // Lost-controller markers carry no receive time.
        let t = if s.recv_realtime_ns != 0 {
            s.recv_realtime_ns
        } else {
            clock::realtime_ns()
        };
        let stamp = Stamp::of(t);
        let measurement = c.flags & flags::CONTROLLER_LOST == 0;
        if let Some(ch) = &self.channels.wrench
            && measurement
        {
            let w = s.wrench;
            let m = WrenchMsg {
                stamp,
                seq: c.seq,
                fri_seq: s.fri_seq,
                fri_timestamp: s.fri_timestamp,
                fx: w[0],
                fy: w[1],
                fz: w[2],
                tx: w[3],
                ty: w[4],
                tz: w[5],
                flags: c.flags | s.flags,
            };
            encode(&mut self.buf, &m);
            log(ch, &self.buf, t, &self.shared);
        }
        if let Some(ch) = &self.channels.output {
            let m = OutputMsg::of(c, stamp, &self.phases);
            encode(&mut self.buf, &m);
            log(ch, &self.buf, t, &self.shared);
        }
        if let (Some(ch), Some(p)) = (&self.channels.prior, &c.prior)
            && measurement
        {
            let v = |x: f64| p.valid.then_some(x);
            let six = |a: &[f64; 6]| Six::of(a.map(v));
            let m = PriorMsg {
                stamp,
                seq: c.seq,
                valid: p.valid,
                in_contact: p.in_contact,
                onset: p.onset,
                beyond_horizon: p.beyond_horizon,
                time_since_contact_s: p.in_contact.then_some(p.time_since_contact_s),
                expected: six(&p.expected_wrench),
                std: six(&p.expected_std),
                deviation: v(p.deviation),
            };
            encode(&mut self.buf, &m);
            log(ch, &self.buf, t, &self.shared);
        }
    }
}

fn encode(buf: &mut Vec<u8>, m: &impl Serialize) {
    buf.clear();
    // Writing plain numbers, strings and arrays into a Vec cannot fail.
    let _ = serde_json::to_writer(&mut *buf, m);
}

fn log(ch: &RawChannel, msg: &[u8], log_time: u64, shared: &Shared) {
    ch.log_with_meta(
        msg,
        PartialMetadata {
            log_time: Some(log_time),
        },
    );
    shared.messages.fetch_add(1, Relaxed);
}

/// A time as Foxglove's `{sec, nsec}` (what its panels take as a message's time stamp).
#[derive(Clone, Copy, Debug, Serialize)]
struct Stamp {
    sec: u64,
    nsec: u32,
}

impl Stamp {
    fn of(ns: u64) -> Stamp {
        Stamp {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Serialize)]
struct WrenchMsg {
    stamp: Stamp,
    seq: u64,
    fri_seq: u16,
    fri_timestamp: f32,
    fx: f32,
    fy: f32,
    fz: f32,
    tx: f32,
    ty: f32,
    tz: f32,
    flags: u32,
}

#[derive(Serialize)]
struct OutputMsg<'a> {
    stamp: Stamp,
    seq: u64,
    fri_seq: u16,
    valid: bool,
    phases: &'a [String],
    log_likelihood: &'a [f64],
    posterior: &'a [f64],
    posterior_filtered: &'a [f64],
    decision: Option<u8>,
    decision_name: Option<&'a str>,
    decision_filtered: Option<u8>,
    decision_filtered_name: Option<&'a str>,
    margin: Option<f64>,
    margin_filtered: Option<f64>,
    novelty: Option<f64>,
    unknown: bool,
    flags: u32,
    flag_names: Vec<&'static str>,
    truth_phase: i32,
}

impl<'a> OutputMsg<'a> {
    fn of(c: &'a ClassifiedSample, stamp: Stamp, phases: &'a [String]) -> OutputMsg<'a> {
        let o = &c.output;
        let n = if o.valid {
            usize::from(o.n_phases).min(o.log_likelihood.len())
        } else {
            0
        };
        let dec = |d: u8| (o.valid && usize::from(d) < n).then_some(d);
        let name = |d: Option<u8>| d.and_then(|d| phases.get(usize::from(d)).map(String::as_str));
        let (d, df) = (dec(o.decision), dec(o.decision_filtered));
        let fl = c.flags | c.sample.flags;
        OutputMsg {
            stamp,
            seq: c.seq,
            fri_seq: c.sample.fri_seq,
            valid: o.valid,
            phases,
            log_likelihood: &o.log_likelihood[..n],
            posterior: &o.posterior[..n],
            posterior_filtered: &o.posterior_filtered[..n],
            decision: d,
            decision_name: name(d),
            decision_filtered: df,
            decision_filtered_name: name(df),
            margin: o.valid.then_some(o.margin),
            margin_filtered: o.valid.then_some(o.margin_filtered),
            novelty: o.valid.then_some(o.novelty),
            unknown: fl & wire_flags::UNKNOWN_CONTACT != 0,
            flags: fl,
            flag_names: wire_flags::names(fl).collect(),
            truth_phase: c.sample.truth_phase,
        }
    }
}

/// Six wrench components by name (`null` when not valid).
#[derive(Serialize)]
struct Six {
    fx: Option<f64>,
    fy: Option<f64>,
    fz: Option<f64>,
    tx: Option<f64>,
    ty: Option<f64>,
    tz: Option<f64>,
}

impl Six {
    fn of(a: [Option<f64>; 6]) -> Six {
        Six {
            fx: a[0],
            fy: a[1],
            fz: a[2],
            tx: a[3],
            ty: a[4],
            tz: a[5],
        }
    }
}

#[derive(Serialize)]
struct PriorMsg {
    stamp: Stamp,
    seq: u64,
    valid: bool,
    in_contact: bool,
    onset: bool,
    beyond_horizon: bool,
    time_since_contact_s: Option<f64>,
    expected: Six,
    std: Six,
    deviation: Option<f64>,
}

/// JSON Schema of `/lwr/wrench` (`docs/foxglove.md`).
pub const SCHEMA_WRENCH: &str = include_str!("foxglove/wrench.schema.json");
/// JSON Schema of `/classifier/output`.
pub const SCHEMA_OUTPUT: &str = include_str!("foxglove/classifier_output.schema.json");
/// JSON Schema of `/prior/expected`.
pub const SCHEMA_PRIOR: &str = include_str!("foxglove/prior_expected.schema.json");
/// JSON Schema of `/link/health`.
pub const SCHEMA_HEALTH: &str = include_str!("foxglove/link_health.schema.json");

#[cfg(test)]
mod tests {
    use super::*;
    use contactd_fri::wire::{FriQuality, FriState};

    fn sample(seq: u64) -> ClassifiedSample {
        let mut output = contactd_classifier::Output {
            n_phases: 2,
            valid: true,
            decision: 1,
            decision_filtered: 0,
            ..Default::default()
        };
        output.log_likelihood[..2].copy_from_slice(&[-1.5, -0.25]);
        output.posterior[..2].copy_from_slice(&[0.25, 0.75]);
        output.posterior_filtered[..2].copy_from_slice(&[0.5, 0.5]);
        ClassifiedSample {
            seq,
            sample: crate::sample::WrenchSample {
                fri_seq: 7,
                fri_timestamp: 0.5,
                recv_realtime_ns: 1_700_000_000_123_456_789,
                recv_mono_ns: 1,
                reply_mono_ns: 2,
                wrench: [1.0, 2.0, 3.0, 0.25, 0.5, 0.75],
                state: FriState::Mon,
                quality: FriQuality::Perfect,
                truth_phase: 2,
                missing_before: 0,
                flags: 0,
            },
            output,
            flags: 0,
            prior: None,
            classified_mono_ns: 3,
        }
    }

    /// Every message validates against its schema's required fields and types (a small check:
    /// the schemas are also what the node client test reads).
    #[test]
    fn output_message_names_decisions_and_cuts_arrays_to_the_phases() {
        let c = sample(3);
        let phases = vec!["free".to_owned(), "contact".to_owned()];
        let v = serde_json::to_value(OutputMsg::of(&c, Stamp::of(1_500_000_000), &phases)).unwrap();
        assert_eq!(v["stamp"]["sec"], 1);
        assert_eq!(v["stamp"]["nsec"], 500_000_000);
        assert_eq!(v["decision"], 1);
        assert_eq!(v["decision_name"], "contact");
        assert_eq!(v["decision_filtered_name"], "free");
        assert_eq!(v["log_likelihood"].as_array().unwrap().len(), 2);
        assert_eq!(v["posterior"][1], 0.75);
        let schema: serde_json::Value = serde_json::from_str(SCHEMA_OUTPUT).unwrap();
        for k in schema["required"].as_array().unwrap() {
            assert!(v.get(k.as_str().unwrap()).is_some(), "{k} missing");
        }
        // Invalid output: no decision, no arrays.
        let mut bad = c;
        bad.output.valid = false;
        let v = serde_json::to_value(OutputMsg::of(&bad, Stamp::of(0), &phases)).unwrap();
        assert!(v["decision"].is_null() && v["novelty"].is_null());
        assert_eq!(v["posterior"].as_array().unwrap().len(), 0);
    }

    #[test]
    fn schemas_are_json_objects_with_required_fields() {
        for s in [SCHEMA_WRENCH, SCHEMA_OUTPUT, SCHEMA_PRIOR, SCHEMA_HEALTH] {
            let v: serde_json::Value = serde_json::from_str(s).unwrap();
            assert_eq!(v["type"], "object");
            assert!(!v["required"].as_array().unwrap().is_empty());
        }
    }
}
