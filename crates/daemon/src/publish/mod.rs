//! The publisher: classified samples from the classifier ring → UDP subscribers and static
//! destinations, plus the subscription control plane (`docs/subscriber-protocol.md`).
//!
//! Layers (quinn-style):
//! - `contactd_subscriber::protocol`: wire formats (views, reprs, parse/emit), sans-IO.
//! - [`subscriptions`]: the fixed-capacity lease table, time passed in.
//! - [`control`]: allow-list, request handling, amplification guard, NAK rate limit; sans-IO.
//! - this module: [`Publisher::spawn`], the only code with a socket, a clock and a thread.
//! - `contactd_subscriber::client`: the blocking client library (`contactd watch`,
//!   `contactd demo`, tests), in the subscriber crate so third parties need nothing else.
//!
//! Contracts of the running publisher:
//! - One named thread (`contactd-publish`) running a tokio `current_thread` runtime; one UDP
//!   socket for control and data (plus one send socket per multicast static destination,
//!   because TTL and interface are per-socket options).
//! - The ring is drained whenever [`PublishNotifier::notify`] is called (once per classifier
//!   batch, while anyone is subscribed or a static destination is set) and, as a backstop,
//!   every `publish.drain_interval_us` (default 1 s): a producer that notifies gets its
//!   samples out at once, and a publisher nobody listens to does not wake per cycle.
//! - Each sample is encoded at most once per encoding, into reused buffers (no allocation per
//!   sample once the JSON buffer has grown to size), then sent to every confirmed lease that
//!   wants it and every static destination.
//! - A send error never stops the fan-out; it is counted. ICMP errors surfacing on the socket
//!   (e.g. a subscriber's port closed) are counted and ignored.
//! - Link-health records ([`HealthSender`], from the telemetry thread) go to every confirmed
//!   lease that asked for them (SUBSCRIBE option `health`), binary or JSON by the lease's
//!   encoding; never to static destinations. The sender never blocks: a full channel drops the
//!   record and counts it (`health_dropped`).
//! - Latency "wrench received (`sample.recv_mono_ns`) → datagram sent" is recorded per
//!   datagram in an hdrhistogram with fixed bounds (1 ns ..= 60 s, 3 significant digits).

pub mod control;
pub mod subscriptions;

use std::collections::BTreeMap;
use std::io;
use std::net::{IpAddr, SocketAddr, UdpSocket as StdUdpSocket};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use contactd_fri::wire::{FriQuality, FriState};
use contactd_subscriber::health::{HEALTH_LEN, HealthRepr};
use hdrhistogram::Histogram;

pub use crate::config::{PublishConfig, RawPublish, StaticDestination};
pub use contactd_subscriber::protocol::{Encoding, SampleRepr};
pub use control::ControlCounters;

use crate::clock;
use crate::sample::ClassifiedSample;
use crate::telemetry::{Percentiles, PublishStats, Snapshot};
use contactd_subscriber::protocol::{
    ACK_MAX_LEN, MAX_PHASES, MalformedKind, NO_DECISION, NakReason, PriorRepr, SAMPLE_LEN,
    SAMPLE_PRIOR_LEN, prior_flags,
};
use contactd_subscriber::protocol::{WireQuality, WireState};
use control::{Control, ControlConfig, Outcome};

/// Largest UDP payload; control datagrams up to this are read whole.
const MAX_DATAGRAM: usize = 65_507;
/// Highest value the latency histogram tracks (larger values saturate).
const HIST_MAX_NS: u64 = 60_000_000_000;

/// Errors of [`Publisher::spawn`].
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The control/data socket could not be bound.
    #[error("publish.listen {addr}: cannot bind: {error}")]
    Bind {
        /// The address from `publish.listen`.
        addr: SocketAddr,
        /// The OS error (in the message, not repeated as a source).
        error: io::Error,
    },
    /// A socket option or static destination socket failed.
    #[error("{what}: {error}")]
    Socket {
        /// Which key and step.
        what: String,
        /// The OS error (in the message, not repeated as a source).
        error: io::Error,
    },
    /// The runtime or thread could not be started.
    #[error("publish: cannot start the publisher thread: {0}")]
    Thread(io::Error),
}

/// The publisher's figures now.
fn build_stats(shared: &Shared) -> PublishStats {
    let c = shared.control.lock().map(|c| c.clone()).unwrap_or_default();
    let latency_ns = shared
        .hist
        .lock()
        .map(|h| Percentiles::of(&h))
        .unwrap_or_default();
    let mut rejected = BTreeMap::new();
    for r in NakReason::ALL {
        rejected.insert(r.name().to_owned(), c.rejected_of(r));
    }
    rejected.insert("unknown".to_owned(), c.rejected[NakReason::ALL.len()]);
    let mut malformed = BTreeMap::new();
    for m in MalformedKind::ALL {
        malformed.insert(m.name().to_owned(), c.malformed_of(m));
    }
    let named = |pairs: &[(&str, u64)]| -> BTreeMap<String, u64> {
        pairs.iter().map(|&(k, v)| (k.to_owned(), v)).collect()
    };
    let control = named(&[
        ("subscribe", c.requests[0]),
        ("renew", c.requests[1]),
        ("unsubscribe", c.requests[2]),
        ("status", c.requests[3]),
    ]);
    let replies = named(&[
        ("ack", c.acks),
        ("nak", c.naks),
        ("status", c.status_replies),
    ]);
    let g = |a: &AtomicU64| a.load(Relaxed);
    PublishStats {
        subscribers: g(&shared.subscribers),
        pending: g(&shared.pending),
        max_subscribers: g(&shared.max_subscribers),
        static_destinations: g(&shared.statics),
        samples: g(&shared.samples),
        sent_datagrams: g(&shared.sent),
        sent_bytes: g(&shared.sent_bytes),
        send_errors: g(&shared.send_errors),
        recv_errors: g(&shared.recv_errors),
        control_datagrams: c.datagrams,
        control,
        replies,
        rejected,
        malformed,
        amplification_guard: c.amplification_guard,
        nak_rate_limited: c.nak_rate_limited,
        leases_confirmed: c.confirmed,
        leases_expired: c.expired,
        latency_ns,
        health_sent: g(&shared.health_sent),
        health_dropped: g(&shared.health_dropped),
    }
}

/// State shared between the publisher thread and its handle.
#[derive(Debug)]
struct Shared {
    subscribers: AtomicU64,
    pending: AtomicU64,
    max_subscribers: AtomicU64,
    statics: AtomicU64,
    samples: AtomicU64,
    sent: AtomicU64,
    sent_bytes: AtomicU64,
    send_errors: AtomicU64,
    recv_errors: AtomicU64,
    health_sent: AtomicU64,
    health_dropped: AtomicU64,
    control: Mutex<ControlCounters>,
    hist: Mutex<Histogram<u64>>,
    notify: tokio::sync::Notify,
}

/// Wakes the publisher to drain the ring now (call after pushing; cheap, never blocks).
#[derive(Clone, Debug)]
pub struct PublishNotifier(Arc<Shared>);

impl PublishNotifier {
    /// Asks the publisher to drain the ring; a wake while it is busy is kept, not lost. With
    /// no confirmed subscriber and no static destination it does nothing: nobody is waiting
    /// for the samples, and the backstop tick (`publish.drain_interval_us`) still drains and
    /// counts them, so a thread wake-up per cycle is saved (`scripts/bench_floor.sh`).
    pub fn notify(&self) {
        if self.has_listeners() {
            self.0.notify.notify_one();
        }
    }

    /// True while a confirmed subscriber or a static destination waits for samples.
    pub fn has_listeners(&self) -> bool {
        let s = &self.0;
        s.subscribers.load(Relaxed) + s.statics.load(Relaxed) > 0
    }
}

/// Hands link-health records to the publisher from another thread; never blocks.
#[derive(Clone, Debug)]
pub struct HealthSender {
    tx: tokio::sync::mpsc::Sender<HealthRepr>,
    shared: Arc<Shared>,
}

impl HealthSender {
    /// Queues `h` for every lease that asked for health; a full queue (the publisher is
    /// behind by several records) drops it and counts it.
    pub fn send(&self, h: HealthRepr) {
        if self.tx.try_send(h).is_err() {
            self.shared.health_dropped.fetch_add(1, Relaxed);
        }
    }
}

/// Link-health records queued between the telemetry thread and the publisher.
const HEALTH_QUEUE: usize = 8;

/// Reads the publisher's figures from any thread.
#[derive(Clone, Debug)]
pub struct StatsReader(Arc<Shared>);

impl StatsReader {
    /// The figures now.
    pub fn stats(&self) -> PublishStats {
        build_stats(&self.0)
    }
}

/// The running publisher.
#[derive(Debug)]
pub struct PublisherHandle {
    local_addr: SocketAddr,
    shared: Arc<Shared>,
    health: HealthSender,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<crate::threads::Ended>>,
}

impl PublisherHandle {
    /// The bound control/data address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }
    /// A snapshot of the figures.
    pub fn stats(&self) -> PublishStats {
        build_stats(&self.shared)
    }
    /// A reader of the figures for another thread (the daemon's telemetry thread).
    pub fn stats_reader(&self) -> StatsReader {
        StatsReader(self.shared.clone())
    }
    /// Where the telemetry thread hands link-health records.
    pub fn health_sender(&self) -> HealthSender {
        self.health.clone()
    }
    /// A handle the producer can use to wake the publisher after each push.
    pub fn notifier(&self) -> PublishNotifier {
        PublishNotifier(self.shared.clone())
    }
    /// Stops the thread after a last drain of the ring and returns the final figures.
    pub fn shutdown(self) -> PublishStats {
        self.finish().0
    }
    /// True when the publisher thread has ended (before shutdown: it failed).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_some_and(JoinHandle::is_finished)
    }
    /// As [`PublisherHandle::shutdown`], plus why the thread failed if it did.
    pub fn finish(mut self) -> (PublishStats, Option<String>) {
        let failure = self.stop_and_join();
        (self.stats(), failure)
    }
    fn stop_and_join(&mut self) -> Option<String> {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        match self.thread.take()?.join() {
            Ok(Ok(())) => None,
            Ok(Err(why)) => Some(format!("thread contactd-publish failed: {why}")),
            Err(_) => Some("thread contactd-publish panicked".to_owned()),
        }
    }
}

impl Drop for PublisherHandle {
    fn drop(&mut self) {
        let _ = self.stop_and_join();
    }
}

/// What the publisher calls to answer a STATUS query.
pub type StatusFn = Arc<dyn Fn() -> Snapshot + Send + Sync>;

/// Namespace of [`Publisher::spawn`].
#[derive(Debug)]
pub struct Publisher;

/// Maps the daemon's FRI state onto the wire.
fn wire_state(s: FriState) -> WireState {
    match s {
        FriState::Off => WireState::Off,
        FriState::Mon => WireState::Mon,
        FriState::Cmd => WireState::Cmd,
    }
}

/// Maps the daemon's FRI quality onto the wire.
fn wire_quality(q: FriQuality) -> WireQuality {
    match q {
        FriQuality::Unacceptable => WireQuality::Unacceptable,
        FriQuality::Bad => WireQuality::Bad,
        FriQuality::Ok => WireQuality::Ok,
        FriQuality::Perfect => WireQuality::Perfect,
    }
}

/// The wire form of the prior's output: values only when valid (NaN otherwise), time since
/// contact only in contact.
pub fn prior_to_wire(p: &contactd_prior::PriorOutput) -> PriorRepr {
    let mut f = 0;
    for (on, bit) in [
        (p.valid, prior_flags::VALID),
        (p.in_contact, prior_flags::IN_CONTACT),
        (p.onset, prior_flags::ONSET),
        (p.beyond_horizon, prior_flags::BEYOND_HORIZON),
    ] {
        if on {
            f |= bit;
        }
    }
    let v = |x: f64| if p.valid { x as f32 } else { f32::NAN };
    PriorRepr {
        flags: f,
        expected_wrench: p.expected_wrench.map(v),
        expected_std: p.expected_std.map(v),
        deviation: v(p.deviation),
        time_since_contact_s: if p.in_contact {
            p.time_since_contact_s as f32
        } else {
            0.0
        },
    }
}

/// The wire form of a classified sample. Decisions outside the phases (or of an invalid
/// output) become [`NO_DECISION`]; slots past `n_phases` are zero; `prior` is set when the
/// daemon has a prior loaded.
pub fn to_wire(c: &ClassifiedSample) -> SampleRepr {
    let o = &c.output;
    let n = (o.n_phases as usize).min(MAX_PHASES);
    let dec = |d: u8| {
        if o.valid && (d as usize) < n {
            d
        } else {
            NO_DECISION
        }
    };
    let copy = |src: &[f64; MAX_PHASES]| {
        let mut a = [0.0; MAX_PHASES];
        a[..n].copy_from_slice(&src[..n]);
        a
    };
    SampleRepr {
        seq: c.seq,
        recv_realtime_ns: c.sample.recv_realtime_ns,
        fri_timestamp: c.sample.fri_timestamp,
        fri_seq: c.sample.fri_seq,
        state: wire_state(c.sample.state),
        quality: wire_quality(c.sample.quality),
        flags: c.flags | c.sample.flags,
        truth_phase: c.sample.truth_phase,
        missing_before: c.sample.missing_before,
        n_phases: n as u8,
        decision: dec(o.decision),
        decision_filtered: dec(o.decision_filtered),
        valid: o.valid,
        margin: o.margin,
        margin_filtered: o.margin_filtered,
        log_likelihood: copy(&o.log_likelihood),
        posterior: copy(&o.posterior),
        posterior_filtered: copy(&o.posterior_filtered),
        novelty: o.valid.then_some(o.novelty),
        prior: c.prior.as_ref().map(prior_to_wire),
    }
}

/// 128 bits for the lease-id key: the kernel's random source, else std's per-process keys.
fn random_key() -> [u64; 2] {
    use std::hash::{BuildHasher, RandomState};
    let mut b = [0u8; 16];
    let urandom =
        std::fs::File::open("/dev/urandom").and_then(|mut f| io::Read::read_exact(&mut f, &mut b));
    if urandom.is_ok() {
        let mut a = [0u8; 8];
        a.copy_from_slice(&b[..8]);
        let mut c = [0u8; 8];
        c.copy_from_slice(&b[8..]);
        return [u64::from_le_bytes(a), u64::from_le_bytes(c)];
    }
    let t = clock::realtime_ns();
    [
        RandomState::new().hash_one(t),
        RandomState::new().hash_one(clock::mono_ns()),
    ]
}

fn sock_err(what: impl Into<String>) -> impl FnOnce(io::Error) -> PublishError {
    let what = what.into();
    move |error| PublishError::Socket { what, error }
}

/// One static destination, resolved.
#[derive(Debug)]
struct Static {
    addr: SocketAddr,
    encoding: Encoding,
    decimation: u16,
    /// Its own socket (multicast options are per socket); `None` = the main socket.
    socket: Option<StdUdpSocket>,
}

fn static_socket(i: usize, d: &StaticDestination, dscp: u8) -> Result<StdUdpSocket, PublishError> {
    use socket2::{Domain, Protocol, Socket, Type};
    let what = |s: &str| format!("publish.destinations[{i}] ({}): {s}", d.addr);
    let domain = if d.addr.is_ipv4() {
        Domain::IPV4
    } else {
        Domain::IPV6
    };
    let s =
        Socket::new(domain, Type::DGRAM, Some(Protocol::UDP)).map_err(sock_err(what("socket")))?;
    let ttl = d.multicast_ttl.unwrap_or(1);
    let lp = d.multicast_loop.unwrap_or(true);
    match d.addr.ip() {
        IpAddr::V4(_) => {
            s.set_multicast_ttl_v4(ttl)
                .map_err(sock_err(what("multicast_ttl")))?;
            s.set_multicast_loop_v4(lp)
                .map_err(sock_err(what("multicast_loop")))?;
            if let Some(ifc) = d.multicast_interface {
                s.set_multicast_if_v4(&ifc)
                    .map_err(sock_err(what("multicast_interface")))?;
            }
            if dscp != 0 {
                s.set_tos_v4(u32::from(dscp) << 2)
                    .map_err(sock_err(what("dscp")))?;
            }
            let bind = SocketAddr::from((d.multicast_interface.unwrap_or([0, 0, 0, 0].into()), 0));
            s.bind(&bind.into()).map_err(sock_err(what("bind")))?;
        }
        IpAddr::V6(_) => {
            s.set_multicast_hops_v6(ttl)
                .map_err(sock_err(what("multicast_ttl")))?;
            s.set_multicast_loop_v6(lp)
                .map_err(sock_err(what("multicast_loop")))?;
            let bind: SocketAddr = "[::]:0".parse().unwrap_or(d.addr);
            s.bind(&bind.into()).map_err(sock_err(what("bind")))?;
        }
    }
    s.set_nonblocking(true)
        .map_err(sock_err(what("nonblocking")))?;
    Ok(s.into())
}

impl Publisher {
    /// Validates `cfg`, binds the socket (errors come back here, not from the thread), and
    /// starts the `contactd-publish` thread draining `rx`. `phases` are the model's phase
    /// names (sent in ACKs and in JSON samples); `status` takes the daemon's telemetry
    /// snapshot for STATUS queries (the publisher adds its own figures as `publisher`).
    ///
    /// # Errors
    /// [`PublishError`] for an invalid config, a bind or socket-option failure, or a thread
    /// that cannot be started.
    pub fn spawn(
        cfg: &PublishConfig,
        phases: Vec<String>,
        rx: rtrb::Consumer<ClassifiedSample>,
        status: StatusFn,
    ) -> Result<PublisherHandle, PublishError> {
        use socket2::{Domain, Protocol, Socket, Type};
        let table = cfg.table_config();
        let cfg = cfg.section();
        let domain = if cfg.listen.is_ipv4() {
            Domain::IPV4
        } else {
            Domain::IPV6
        };
        let bind_err = |error| PublishError::Bind {
            addr: cfg.listen,
            error,
        };
        let s = Socket::new(domain, Type::DGRAM, Some(Protocol::UDP)).map_err(bind_err)?;
        if cfg.dscp != 0 && cfg.listen.is_ipv4() {
            s.set_tos_v4(u32::from(cfg.dscp) << 2)
                .map_err(sock_err("publish.dscp"))?;
        }
        // Room for a burst of fan-out without EAGAIN; the kernel caps it at wmem_max.
        let _ = s.set_send_buffer_size(1 << 20);
        // Room for a burst of control requests (a flood is then counted, not lost unseen).
        let _ = s.set_recv_buffer_size(1 << 20);
        s.bind(&cfg.listen.into()).map_err(bind_err)?;
        s.set_nonblocking(true)
            .map_err(sock_err("publish: nonblocking"))?;
        let std_sock: StdUdpSocket = s.into();
        let local_addr = std_sock
            .local_addr()
            .map_err(sock_err("publish: local_addr"))?;

        let encoding_default = cfg.encoding;
        let mut statics = Vec::with_capacity(cfg.destinations.len());
        for (i, d) in cfg.destinations.iter().enumerate() {
            let socket = if d.addr.ip().is_multicast() {
                Some(static_socket(i, d, cfg.dscp)?)
            } else {
                None
            };
            statics.push(Static {
                addr: d.addr,
                encoding: d.encoding.unwrap_or(encoding_default),
                decimation: d.decimation.unwrap_or(cfg.decimation).max(1),
                socket,
            });
        }

        let hist = Histogram::<u64>::new_with_bounds(1, HIST_MAX_NS, 3)
            .map_err(|e| PublishError::Thread(io::Error::other(e.to_string())))?;
        let shared = Arc::new(Shared {
            subscribers: AtomicU64::new(0),
            pending: AtomicU64::new(0),
            max_subscribers: AtomicU64::new(cfg.max_subscribers as u64),
            statics: AtomicU64::new(statics.len() as u64),
            samples: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            sent_bytes: AtomicU64::new(0),
            send_errors: AtomicU64::new(0),
            recv_errors: AtomicU64::new(0),
            health_sent: AtomicU64::new(0),
            health_dropped: AtomicU64::new(0),
            control: Mutex::new(ControlCounters::default()),
            hist: Mutex::new(hist),
            notify: tokio::sync::Notify::new(),
        });
        let control = Control::new(
            ControlConfig {
                allow: cfg.allow.clone(),
                nak_rate_per_s: cfg.nak_rate_per_s,
            },
            table,
            phases.clone(),
            random_key(),
        );
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(PublishError::Thread)?;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
        let (health_tx, health_rx) = tokio::sync::mpsc::channel(HEALTH_QUEUE);
        let drain = Duration::from_micros(cfg.drain_interval_us);
        let task = Task {
            control,
            phases,
            rx,
            status,
            statics,
            shared: shared.clone(),
            bin: Bins {
                v1: [0u8; SAMPLE_LEN],
                prior: [0u8; SAMPLE_PRIOR_LEN],
            },
            json: Vec::with_capacity(2048),
            lat: Vec::with_capacity(4096),
            health_rx,
        };
        let thread = crate::threads::spawn_named("contactd-publish", move || {
            runtime.block_on(task.run(std_sock, stop_rx, drain));
            Ok(())
        })
        .map_err(PublishError::Thread)?;
        Ok(PublisherHandle {
            local_addr,
            health: HealthSender {
                tx: health_tx,
                shared: shared.clone(),
            },
            shared,
            stop: Some(stop_tx),
            thread: Some(thread),
        })
    }
}

/// Everything the publisher thread owns.
struct Task {
    control: Control,
    phases: Vec<String>,
    rx: rtrb::Consumer<ClassifiedSample>,
    status: StatusFn,
    statics: Vec<Static>,
    shared: Arc<Shared>,
    bin: Bins,
    json: Vec<u8>,
    /// Latencies of the current drain, recorded under one histogram lock.
    lat: Vec<u64>,
    /// Link-health records from the telemetry thread.
    health_rx: tokio::sync::mpsc::Receiver<HealthRepr>,
}

fn now() -> Duration {
    clock::mono()
}

impl Task {
    async fn run(
        mut self,
        std_sock: StdUdpSocket,
        mut stop: tokio::sync::oneshot::Receiver<()>,
        drain: Duration,
    ) {
        let socket = match tokio::net::UdpSocket::from_std(std_sock) {
            Ok(s) => s,
            Err(e) => {
                tracing::error!("publish: cannot register the socket with tokio: {e}");
                return;
            }
        };
        let mut tick = tokio::time::interval(drain);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut buf = vec![0u8; MAX_DATAGRAM];
        let mut reply = [0u8; ACK_MAX_LEN];
        let mut status_out = Vec::with_capacity(4096);
        let shared = self.shared.clone();
        loop {
            let expiry = self
                .control
                .poll_timeout()
                .map(|at| tokio::time::Instant::now() + at.saturating_sub(now()));
            // Cancel safety: `recv_from`, `Interval::tick`, `Notify::notified` (a notify
            // without a waiter is kept as a permit), `&mut oneshot` and `sleep_until` can all
            // be dropped unfinished without losing data.
            tokio::select! {
                biased;
                _ = &mut stop => break,
                r = socket.recv_from(&mut buf) => match r {
                    Ok((n, src)) => {
                        self.on_control(&socket, src, n, &buf, &mut reply, &mut status_out);
                        // Drain what else is queued without another trip through select.
                        while let Ok((n, src)) = socket.try_recv_from(&mut buf) {
                            self.on_control(&socket, src, n, &buf, &mut reply, &mut status_out);
                        }
                    }
                    Err(_) => {
                        shared.recv_errors.fetch_add(1, Relaxed);
                    }
                },
                _ = shared.notify.notified() => self.drain(&socket),
                Some(h) = self.health_rx.recv() => self.send_health(&socket, &h),
                _ = tick.tick() => {
                    self.drain(&socket);
                    // Leases also expire on the drain tick: with a busy ring the expiry timer
                    // below can keep losing the biased race, and a lease must still end on time.
                    self.expire_leases();
                }
                _ = tokio::time::sleep_until(expiry.unwrap_or_else(tokio::time::Instant::now)), if expiry.is_some() => {
                    self.expire_leases();
                }
            }
        }
        // Last drain so samples pushed before shutdown still go out.
        self.drain(&socket);
    }

    /// Ends every lease that has run out; publishes the table only when one did.
    fn expire_leases(&mut self) {
        let before = self.control.counters().expired;
        self.control.on_timeout(now());
        if self.control.counters().expired != before {
            self.publish_control();
        }
    }

    fn publish_control(&self) {
        let t = self.control.table();
        let confirmed = t.confirmed() as u64;
        self.shared.subscribers.store(confirmed, Relaxed);
        self.shared
            .pending
            .store(t.len() as u64 - confirmed, Relaxed);
        if let Ok(mut c) = self.shared.control.lock() {
            c.clone_from(self.control.counters());
        }
    }

    fn on_control(
        &mut self,
        socket: &tokio::net::UdpSocket,
        src: SocketAddr,
        n: usize,
        buf: &[u8],
        reply: &mut [u8; ACK_MAX_LEN],
        status_out: &mut Vec<u8>,
    ) {
        let t = now();
        self.control.on_timeout(t);
        let data = &buf[..n];
        let outcome = self.control.on_datagram(t, src, data, reply);
        // Counters first, so whoever sees the reply also sees it counted.
        self.publish_control();
        match outcome {
            Outcome::Ignored => {}
            Outcome::Reply(len) => {
                if socket.try_send_to(&reply[..len], src).is_err() {
                    self.shared.send_errors.fetch_add(1, Relaxed);
                }
            }
            Outcome::Status {
                request_id,
                request_len,
            } => {
                let mut snapshot = (self.status)();
                snapshot.publisher = Some(build_stats(&self.shared));
                // Plain numbers, strings and maps always serialise; an empty reply would only
                // stand for an impossible error.
                let json = serde_json::to_vec(&snapshot).unwrap_or_default();
                let answer =
                    self.control
                        .status_reply(t, request_id, request_len, &json, status_out);
                self.publish_control();
                if let Some(len) = answer
                    && socket.try_send_to(&status_out[..len], src).is_err()
                {
                    self.shared.send_errors.fetch_add(1, Relaxed);
                }
            }
        }
    }

    /// Sends a link-health record to every confirmed lease that asked for it.
    fn send_health(&mut self, socket: &tokio::net::UdpSocket, h: &HealthRepr) {
        let mut bin = [0u8; HEALTH_LEN];
        h.emit(&mut bin);
        let mut json: Option<Vec<u8>> = None;
        let (mut sent, mut errors) = (0, 0);
        for l in self.control.table().iter() {
            if !(l.confirmed && l.health) {
                continue;
            }
            let p: &[u8] = match l.encoding {
                Encoding::Json => json.get_or_insert_with(|| {
                    let mut v = Vec::with_capacity(1024);
                    h.write_json(&mut v);
                    v
                }),
                Encoding::Binary | Encoding::BinaryPrior => &bin,
            };
            match socket.try_send_to(p, l.addr) {
                Ok(_) => sent += 1,
                Err(_) => errors += 1,
            }
        }
        self.shared.health_sent.fetch_add(sent, Relaxed);
        self.shared.send_errors.fetch_add(errors, Relaxed);
    }

    /// Pops everything in the ring and fans each sample out.
    fn drain(&mut self, socket: &tokio::net::UdpSocket) {
        let mut t = Tally::default();
        self.lat.clear();
        while let Ok(c) = self.rx.pop() {
            t.popped += 1;
            let s = to_wire(&c);
            let recv = c.sample.recv_mono_ns;
            // Encode lazily, at most once per encoding.
            let mut encoded = [false; Encoding::COUNT];
            for l in self.control.table().iter() {
                if l.wants(s.seq) {
                    encode(
                        &s,
                        l.encoding,
                        &mut encoded,
                        &mut self.bin,
                        &mut self.json,
                        &self.phases,
                    );
                    let r = socket.try_send_to(payload(l.encoding, &self.bin, &self.json), l.addr);
                    t.record(r, recv, &mut self.lat);
                }
            }
            for d in &self.statics {
                if s.seq.is_multiple_of(u64::from(d.decimation)) {
                    encode(
                        &s,
                        d.encoding,
                        &mut encoded,
                        &mut self.bin,
                        &mut self.json,
                        &self.phases,
                    );
                    let p = payload(d.encoding, &self.bin, &self.json);
                    let r = match &d.socket {
                        Some(own) => own.send_to(p, d.addr),
                        None => socket.try_send_to(p, d.addr),
                    };
                    t.record(r, recv, &mut self.lat);
                }
            }
        }
        if t.popped == 0 {
            return;
        }
        let sh = &self.shared;
        sh.samples.fetch_add(t.popped, Relaxed);
        sh.sent.fetch_add(t.sent, Relaxed);
        sh.sent_bytes.fetch_add(t.bytes, Relaxed);
        sh.send_errors.fetch_add(t.errors, Relaxed);
        if !self.lat.is_empty()
            && let Ok(mut h) = sh.hist.lock()
        {
            for &v in &self.lat {
                h.saturating_record(v);
            }
        }
    }
}

/// Counts of one drain.
#[derive(Default)]
struct Tally {
    popped: u64,
    sent: u64,
    bytes: u64,
    errors: u64,
}

impl Tally {
    fn record(&mut self, r: io::Result<usize>, recv_mono_ns: u64, lat: &mut Vec<u64>) {
        match r {
            Ok(n) => {
                self.sent += 1;
                self.bytes += n as u64;
                let t = clock::mono_ns();
                // Lost-controller markers carry no receive time.
                if recv_mono_ns != 0 && t >= recv_mono_ns {
                    lat.push(t - recv_mono_ns);
                }
            }
            Err(_) => self.errors += 1,
        }
    }
}

/// The reused buffers of the two binary encodings.
struct Bins {
    v1: [u8; SAMPLE_LEN],
    prior: [u8; SAMPLE_PRIOR_LEN],
}

fn encode(
    s: &SampleRepr,
    e: Encoding,
    encoded: &mut [bool; Encoding::COUNT],
    bin: &mut Bins,
    json: &mut Vec<u8>,
    phases: &[String],
) {
    if !encoded[e.index()] {
        encoded[e.index()] = true;
        match e {
            Encoding::Binary => s.emit(&mut bin.v1),
            Encoding::BinaryPrior => s.emit_prior(&mut bin.prior),
            Encoding::Json => {
                json.clear();
                s.write_json(phases, json);
            }
        }
    }
}

fn payload<'a>(e: Encoding, bin: &'a Bins, json: &'a [u8]) -> &'a [u8] {
    match e {
        Encoding::Binary => &bin.v1,
        Encoding::BinaryPrior => &bin.prior,
        Encoding::Json => json,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_flags_equal_daemon_flags() {
        use crate::sample::flags as d;
        use contactd_subscriber::protocol::flags as w;
        assert_eq!(
            [
                d::GAP_FILLED,
                d::CONTROLLER_LOST,
                d::NO_MODEL,
                d::INVALID_WRENCH,
                d::CONTROLLER_RESTARTED,
                d::FALLBACK_TO_MON,
                d::RING_OVERFLOW
            ],
            [
                w::GAP_FILLED,
                w::CONTROLLER_LOST,
                w::NO_MODEL,
                w::INVALID_WRENCH,
                w::CONTROLLER_RESTARTED,
                w::FALLBACK_TO_MON,
                w::RING_OVERFLOW
            ]
        );
    }

    #[test]
    fn state_and_quality_codes_match_fri_wire() {
        assert_eq!(wire_state(FriState::Off).code(), 0);
        assert_eq!(wire_state(FriState::Mon).code(), 1);
        assert_eq!(wire_state(FriState::Cmd).code(), 2);
        assert_eq!(wire_quality(FriQuality::Unacceptable).code(), 0);
        assert_eq!(wire_quality(FriQuality::Perfect).code(), 3);
    }
}
