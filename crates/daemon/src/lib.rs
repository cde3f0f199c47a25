//! The contactd daemon: FRI thread → ring → classifier thread → (publisher ring, recorder ring).
//!
//! It owns every thread of a running daemon and the files and sockets they use: the FRI
//! real-time loop ([`rt`]), the classifier thread ([`classify`]), the recorder ([`record`]), the
//! publisher ([`publish`], the only tokio code), telemetry ([`telemetry`]), the validated
//! configuration ([`config`]) and the one clock module ([`clock`]). The values its rings carry,
//! [`WrenchSample`] and [`ClassifiedSample`], live at its root ([`sample`]) so no module imports
//! upward.
//!
//! What it never does: parse command lines, print for a person or install a log subscriber
//! (the `contactd` binary does), define a wire format (`contactd-fri` and
//! `contactd-subscriber` do), or train a model.
//!
//! ```text
//!  KRC ──UDP──▶ [fri-rt]  answer first, then push WrenchSample ──rtrb──▶ [classify]
//!                 │ atomics + reply-time ring                            │ ClassifiedSample
//!                 ▼                                                      ├──rtrb──▶ [publish] (tokio, src/publish)
//!             [telemetry] status line, latency merge, status query      └──rtrb──▶ [record]  (MCAP)
//! ```
//!
//! Contract:
//! - [`Daemon::start`] loads everything that can fail (model file, prior, FRI socket, recording
//!   file, publisher socket) before any thread starts, so a bad config is an error, not a
//!   half-started daemon; then it builds the rings; then it starts the threads, one named
//!   `spawn_*` function each (the only places a thread is started, see [`threads`]).
//! - Helper threads (recorder, publisher, classifier, telemetry) are spawned *before* the FRI
//!   thread, which then applies `[rt]` (pinning, `mlockall`, SCHED_FIFO) to itself only: Linux
//!   threads inherit policy and affinity from their creator.
//! - [`DaemonHandle::shutdown`] stops the FRI thread, lets every ring drain in order (the
//!   consumer of each ring is the last to drop it, so no ring is freed on the FRI thread),
//!   finishes the recording and returns a [`Summary`].
//! - Each counter has one writer; see [`crate::telemetry`].
//! - A thread that ends before shutdown is noticed ([`DaemonHandle::poll_failures`]): logged,
//!   counted (`threads_failed`) and listed in [`Summary::failures`]. The FRI and classifier
//!   threads are essential ([`DaemonHandle::is_failed`]); a failed recorder, publisher or
//!   telemetry thread never stops FRI answers.

pub mod blackbox;
pub mod classify;
pub mod clock;
pub mod config;
mod error;
#[cfg(feature = "zenoh")]
pub mod fleet;
#[cfg(feature = "foxglove")]
pub mod foxglove;
pub mod health;
pub mod load;
pub mod publish;
pub mod record;
pub mod rt;
pub mod rtsetup;
pub mod sample;
pub mod tap;
pub mod telemetry;
pub mod threads;
pub mod wake;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use contactd_classifier::OnlineClassifier;
use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::socket::FriSocket;
use contactd_recording::mcap::RecordingSet;

pub use error::DaemonError;
pub use sample::{ClassifiedSample, WrenchSample};

use crate::clock::SystemClock;
use crate::config::Config;
use crate::load::{LoadedModel, LoadedPrior};
use crate::publish::{Publisher, PublisherHandle};
use crate::record::RecordOutcome;
use crate::telemetry::{LatencyDrain, LatencyExchange, PublishStats, Snapshot, Telemetry};
use crate::threads::{Ended, Threads, spawn_named};

/// The daemon's entry point.
#[derive(Debug)]
pub struct Daemon;

/// What [`DaemonHandle::shutdown`] reports.
#[derive(Debug)]
pub struct Summary {
    /// The final counters.
    pub snapshot: Snapshot,
    /// The publisher's final figures.
    pub publish: Option<PublishStats>,
    /// The finished recording (with a split: the last file), if any.
    pub recording: Option<PathBuf>,
    /// Every file the session finished, in order (one without a split; the cap of
    /// `record.max_total_bytes` may have removed the oldest since).
    pub recordings: Vec<PathBuf>,
    /// Samples recorded.
    pub recorded: u64,
    /// First recorder error, if any.
    pub record_error: Option<String>,
    /// Every thread that failed (panicked or ended before shutdown); empty in a clean run.
    pub failures: Vec<String>,
    /// Flight-recorder dumps written this session, in order.
    pub blackbox_dumps: Vec<PathBuf>,
}

/// A running daemon.
#[derive(Debug)]
pub struct DaemonHandle {
    fri_addr: SocketAddr,
    publish_addr: SocketAddr,
    telemetry: Arc<Telemetry>,
    shutdown: Arc<AtomicBool>,
    stop_telemetry: Arc<AtomicBool>,
    threads: Threads,
    record_outcome: Option<mpsc::Receiver<RecordOutcome>>,
    blackbox_outcome: Option<mpsc::Receiver<blackbox::BlackboxOutcome>>,
    dump_requests: Arc<AtomicU64>,
    publisher: Option<PublisherHandle>,
    publisher_reported: bool,
    #[cfg(feature = "foxglove")]
    foxglove: Option<foxglove::FoxgloveHandle>,
    phases: Vec<String>,
}

/// The rings between the threads, all allocated up front.
struct Rings {
    fri: (rtrb::Producer<WrenchSample>, rtrb::Consumer<WrenchSample>),
    publish: (
        rtrb::Producer<ClassifiedSample>,
        rtrb::Consumer<ClassifiedSample>,
    ),
    record: Option<(
        rtrb::Producer<ClassifiedSample>,
        rtrb::Consumer<ClassifiedSample>,
    )>,
    latency: (LatencyExchange, LatencyDrain),
}

impl Rings {
    fn new(capacity: usize, recording: bool) -> Rings {
        Rings {
            fri: rtrb::RingBuffer::new(capacity),
            publish: rtrb::RingBuffer::new(capacity),
            record: recording.then(|| rtrb::RingBuffer::new(capacity)),
            latency: telemetry::latency_exchange(telemetry::LATENCY_RING),
        }
    }
}

fn spawn_err(name: &'static str) -> impl FnOnce(std::io::Error) -> DaemonError {
    move |source| DaemonError::Spawn { name, source }
}

impl Daemon {
    /// Starts every thread; returns once the FRI socket and the publisher are bound.
    ///
    /// # Errors
    /// [`DaemonError`] naming the config key and file: nothing is left running.
    pub fn start(cfg: Config) -> Result<DaemonHandle, DaemonError> {
        // 1. Everything that can fail, before any thread exists.
        let model = cfg
            .classifier
            .model
            .as_deref()
            .map(load::model)
            .transpose()?;
        let prior = match &cfg.prior.model {
            Some(path) => Some(load::prior(path, cfg.prior.material.as_deref())?),
            None => None,
        };
        let phases: Vec<String> = model
            .as_ref()
            .map(|m| m.model.phases().to_vec())
            .unwrap_or_default();
        let (socket, fri_addr) = load::fri_socket(&cfg.fri)?;
        let recording = load::recording(&cfg, model.as_ref(), prior.as_ref(), &phases)?;

        // 2. Shared state and rings, all allocated here.
        let telemetry = Arc::new(Telemetry::new(
            rt::reject_names(),
            model.is_some(),
            prior.is_some(),
        ));
        let mut rings = Rings::new(cfg.rt.ring_capacity, recording.is_some());
        let shutdown = Arc::new(AtomicBool::new(false));
        let stop_telemetry = Arc::new(AtomicBool::new(false));

        // 3. Helper threads first: they must not inherit the FRI thread's real-time setup.
        let mut threads = Threads::default();
        let record_outcome = match (recording, rings.record.take()) {
            (Some((writer, _)), Some((rec_tx, rec_rx))) => {
                let rx = spawn_recorder(
                    &mut threads,
                    &cfg,
                    writer,
                    rec_rx,
                    &phases,
                    prior.as_ref(),
                    &telemetry,
                )?;
                Some((rx, rec_tx))
            }
            _ => None,
        };
        let (record_outcome, rec_tx, record_wake) = match record_outcome {
            Some(((rx, thread), tx)) => (Some(rx), Some(tx), Some(thread)),
            None => (None, None, None),
        };
        let dump_requests = Arc::new(AtomicU64::new(0));
        let bb = &cfg.blackbox;
        let (cycle_tap, decision_tap, blackbox_outcome) = if bb.enabled {
            let (ctx, crx) = rtrb::RingBuffer::new(bb.ring_capacity);
            let (dtx, drx) = match model {
                Some(_) => {
                    let (t, r) = rtrb::RingBuffer::new(bb.ring_capacity);
                    (Some(blackbox::DecisionTap::new(t)), Some(r))
                }
                None => (None, None),
            };
            let l = blackbox::BlackboxLoop::new(
                crx,
                drx,
                bb.clone(),
                phases.clone(),
                Arc::clone(&telemetry),
                Arc::clone(&dump_requests),
            );
            let rx = spawn_blackbox(&mut threads, l)?;
            (Some(blackbox::CycleTap::new(ctx)), dtx, Some(rx))
        } else {
            (None, None, None)
        };
        let zenoh_tap = zenoh_tap(&cfg, &phases, model.as_ref(), &telemetry, &mut threads)?;
        let publisher = spawn_publisher(&cfg, &phases, rings.publish.1, &telemetry)?;
        let publish_addr = publisher.local_addr();
        let mut classify_loop = classify::ClassifyLoop::new(
            rings.fri.1,
            Some(rings.publish.0),
            rec_tx,
            model
                .as_ref()
                .map(|m: &LoadedModel| OnlineClassifier::new(&m.model)),
            Arc::clone(&telemetry),
        );
        classify_loop.to_blackbox = decision_tap;
        #[cfg(feature = "foxglove")]
        let (foxglove, foxglove_health) = if cfg.foxglove.enabled {
            let f = foxglove::spawn(
                &cfg.foxglove,
                phases.clone(),
                prior.is_some(),
                cfg.rt.ring_capacity,
            )?;
            threads.watch("contactd-foxglove", false, f.thread);
            classify_loop.taps.push(f.tap);
            let health = f.health;
            let sink: HealthSink = Box::new(move |h| health.send(h));
            (Some(f.handle), Some(sink))
        } else {
            (None, None)
        };
        #[cfg(not(feature = "foxglove"))]
        let foxglove_health: Option<HealthSink> = if cfg.foxglove.enabled {
            return Err(DaemonError::NotBuilt {
                key: "foxglove.enabled",
                feature: "foxglove",
            });
        } else {
            None
        };
        classify_loop.taps.extend(zenoh_tap);
        let demand = classify_loop.taps.iter().fold(
            wake::Demand::default().with_publisher(publisher.notifier()),
            |d, t| d.with_tap(t.listening_flag()),
        );
        let classify = spawn_classifier(
            &mut threads,
            classify_loop,
            prior,
            publisher.notifier(),
            record_wake,
        )?;
        spawn_telemetry(
            &mut threads,
            Arc::clone(&telemetry),
            publisher.stats_reader(),
            publisher.health_sender(),
            foxglove_health,
            rings.latency.1,
            Arc::clone(&stop_telemetry),
            cfg.telemetry.status_interval,
        )?;

        // 4. The FRI thread last; it makes itself real-time.
        spawn_fri(
            &mut threads,
            &cfg,
            socket,
            rings.fri.0,
            cycle_tap,
            rings.latency.0,
            &telemetry,
            wake::ClassifierWake::new(classify, demand, cfg.rt.ring_capacity),
            &shutdown,
        )?;

        Ok(DaemonHandle {
            fri_addr,
            publish_addr,
            telemetry,
            shutdown,
            stop_telemetry,
            threads,
            record_outcome,
            blackbox_outcome,
            dump_requests,
            publisher: Some(publisher),
            publisher_reported: false,
            #[cfg(feature = "foxglove")]
            foxglove,
            phases,
        })
    }
}

/// The recorder thread: classifier ring → MCAP. Its outcome comes back over the channel.
fn spawn_recorder(
    threads: &mut Threads,
    cfg: &Config,
    writer: RecordingSet,
    rx: rtrb::Consumer<ClassifiedSample>,
    phases: &[String],
    prior: Option<&LoadedPrior>,
    telemetry: &Arc<Telemetry>,
) -> Result<(mpsc::Receiver<RecordOutcome>, std::thread::Thread), DaemonError> {
    let mut l = record::RecordLoop::new(
        rx,
        writer,
        phases.to_vec(),
        &cfg.record,
        Arc::clone(telemetry),
    );
    if let Some(p) = prior {
        l.set_prior_material(p.material.clone());
    }
    let (tx, outcome) = mpsc::sync_channel(1);
    let name = "contactd-record";
    let h = spawn_named(name, move || -> Ended {
        // The receiver is gone only if the handle was dropped: nobody is left to tell.
        let _ = tx.send(l.run());
        Ok(())
    })
    .map_err(spawn_err(name))?;
    let thread = h.thread().clone();
    threads.watch(name, false, h);
    Ok((outcome, thread))
}

/// The flight recorder thread (`crate::blackbox`); its outcome comes back over the channel.
fn spawn_blackbox(
    threads: &mut Threads,
    l: blackbox::BlackboxLoop,
) -> Result<mpsc::Receiver<blackbox::BlackboxOutcome>, DaemonError> {
    let (tx, outcome) = mpsc::sync_channel(1);
    let name = "contactd-blackbox";
    let h = spawn_named(name, move || -> Ended {
        let _ = tx.send(l.run());
        Ok(())
    })
    .map_err(spawn_err(name))?;
    threads.watch(name, false, h);
    Ok(outcome)
}

/// Where the telemetry thread also hands each link-health record (the Foxglove server).
type HealthSink = Box<dyn Fn(contactd_subscriber::health::HealthRepr) + Send>;

/// The Zenoh bridge when `[zenoh] enabled`: session opened and declared, thread started.
#[cfg(feature = "zenoh")]
fn zenoh_tap(
    cfg: &Config,
    phases: &[String],
    model: Option<&LoadedModel>,
    telemetry: &Arc<Telemetry>,
    threads: &mut Threads,
) -> Result<Option<tap::OutputTap>, DaemonError> {
    if !cfg.zenoh.enabled {
        return Ok(None);
    }
    let bridge = fleet::open(
        &cfg.zenoh,
        phases,
        model.map(|m| m.json.as_str()),
        cfg.to_toml(),
        Arc::clone(telemetry),
    )?;
    let _ = telemetry
        .fleet
        .set((cfg.zenoh.robot.clone(), bridge.zid(), bridge.counters()));
    Ok(Some(spawn_fleet(threads, bridge, cfg.zenoh.ring_capacity)?))
}

/// Without the `zenoh` feature, `[zenoh] enabled = true` is refused at start-up.
#[cfg(not(feature = "zenoh"))]
fn zenoh_tap(
    cfg: &Config,
    _phases: &[String],
    _model: Option<&LoadedModel>,
    _telemetry: &Arc<Telemetry>,
    _threads: &mut Threads,
) -> Result<Option<tap::OutputTap>, DaemonError> {
    if cfg.zenoh.enabled {
        return Err(DaemonError::NotBuilt {
            key: "zenoh.enabled",
            feature: "zenoh",
        });
    }
    Ok(None)
}

/// The Zenoh bridge thread, fed by its own tap; the classifier wakes it by unparking.
#[cfg(feature = "zenoh")]
fn spawn_fleet(
    threads: &mut Threads,
    bridge: fleet::FleetBridge,
    capacity: usize,
) -> Result<tap::OutputTap, DaemonError> {
    let name = "contactd-zenoh";
    let (tx, rx) = tap::tap(tap::TapKind::Zenoh, capacity);
    let h = spawn_named(name, move || bridge.run(rx)).map_err(spawn_err(name))?;
    let t = h.thread().clone();
    threads.watch(name, false, h);
    Ok(tx.with_wake(Box::new(move || t.unpark())))
}

/// The publisher (its own tokio thread, started by [`Publisher::spawn`]).
fn spawn_publisher(
    cfg: &Config,
    phases: &[String],
    rx: rtrb::Consumer<ClassifiedSample>,
    telemetry: &Arc<Telemetry>,
) -> Result<PublisherHandle, DaemonError> {
    let t = Arc::clone(telemetry);
    let status: publish::StatusFn = Arc::new(move || t.snapshot());
    Ok(Publisher::spawn(&cfg.publish, phases.to_vec(), rx, status)?)
}

/// The classifier thread; returns its handle so the FRI thread can unpark it.
fn spawn_classifier(
    threads: &mut Threads,
    mut cl: classify::ClassifyLoop,
    prior: Option<LoadedPrior>,
    notify: publish::PublishNotifier,
    record_wake: Option<std::thread::Thread>,
) -> Result<std::thread::Thread, DaemonError> {
    cl.prior = prior.map(|p| p.live);
    // The recorder is not woken per sample: it wakes once per flush_interval and takes every
    // sample waiting; the classifier wakes it when the ring is half full and when it ends.
    cl.publish_notify = Some(notify);
    cl.record_wake = record_wake;
    let name = "contactd-classify";
    let h = spawn_named(name, move || cl.run()).map_err(spawn_err(name))?;
    let thread = h.thread().clone();
    threads.watch(name, true, h);
    Ok(thread)
}

/// Logs datagrams refused as `other_source` (source pinning) at most once per
/// [`OtherSourceLog::EVERY`], with how many since the last line: a flood from another port can
/// never flood the log, and the FRI thread never logs.
#[derive(Debug, Default)]
struct OtherSourceLog {
    logged: u64,
    last_ns: Option<u64>,
}

impl OtherSourceLog {
    const EVERY: Duration = Duration::from_secs(10);

    fn tick(&mut self, t: &Telemetry, now_ns: u64) {
        let n = t.fri.other_source.load(Ordering::Relaxed);
        let due = self
            .last_ns
            .is_none_or(|at| now_ns.saturating_sub(at) >= Self::EVERY.as_nanos() as u64);
        if n > self.logged && due {
            let show =
                |a: Option<SocketAddr>| a.map_or_else(|| "none".to_owned(), |a| a.to_string());
            tracing::warn!(
                dropped = n - self.logged,
                total = n,
                controller = %show(t.fri.peer.load()),
                last_from = %show(t.fri.last_other_source.load()),
                "FRI datagrams from a source other than the session's controller dropped unanswered"
            );
            self.logged = n;
            self.last_ns = Some(now_ns);
        }
    }
}

/// What the link-health monitor reads from the telemetry for one tick.
fn health_input(t: &Telemetry, reply: telemetry::Percentiles) -> health::HealthInput {
    let f = &t.fri;
    health::HealthInput {
        realtime_ns: clock::realtime_ns(),
        accepted: f.session.accepted.load(Ordering::Relaxed),
        replied: f.replied.load(Ordering::Relaxed),
        missing: f.session.missing.load(Ordering::Relaxed),
        connected: f.connected.load(Ordering::Relaxed),
        fri_state: f.state.load(Ordering::Relaxed),
        fri_quality: f.quality.load(Ordering::Relaxed),
        period_s: f.stat.period_s(),
        fri_timestamp: f.stat.timestamp(),
        controller: f.stat.controller(),
        reply,
    }
}

/// The telemetry thread: merges latency histograms, copies the publisher's figures, makes the
/// link-health record (each tick, see [`health`]), logs the status line.
#[allow(clippy::too_many_arguments)]
fn spawn_telemetry(
    threads: &mut Threads,
    t: Arc<Telemetry>,
    publisher: publish::StatsReader,
    health_out: publish::HealthSender,
    foxglove_health: Option<HealthSink>,
    mut drain: LatencyDrain,
    stop: Arc<AtomicBool>,
    status_interval: Option<Duration>,
) -> Result<(), DaemonError> {
    let name = "contactd-telemetry";
    let h = spawn_named(name, move || -> Ended {
        let mut last_status = clock::mono_ns();
        let mut other = OtherSourceLog::default();
        let mut monitor = health::HealthMonitor::new(health::HealthConfig::default());
        let mut window = telemetry::new_histogram();
        let mut last_publish_copy = 0u64;
        while !stop.load(Ordering::Relaxed) {
            // 100 ms: the link-health monitor's step and the status line's shortest period;
            // waking more often is work for nothing.
            std::thread::park_timeout(Duration::from_millis(100));
            drain.drain_into_window(&t, Some(&mut window));
            // The publisher's figures (maps of named counters, built under its locks) once a
            // second: they were a fifth of this thread's CPU when copied every tick. A STATUS
            // query gets them fresh from the publisher itself (`publisher`).
            let now = clock::mono_ns();
            if now.saturating_sub(last_publish_copy) >= 1_000_000_000 {
                t.set_publish(publisher.stats());
                last_publish_copy = now;
            }
            let inp = health_input(&t, telemetry::Percentiles::of(&window));
            if let Some(h) = monitor.tick(clock::mono_ns(), &inp) {
                window.reset();
                t.set_health(h);
                health_out.send(h);
                if let Some(f) = &foxglove_health {
                    f(h);
                }
            }
            other.tick(&t, clock::mono_ns());
            if let Some(iv) = status_interval {
                let now = clock::mono_ns();
                if now.saturating_sub(last_status) >= iv.as_nanos() as u64 {
                    t.set_publish(publisher.stats());
                    t.log_status();
                    last_status = now;
                }
            }
        }
        drain.drain_into(&t);
        t.set_publish(publisher.stats());
        Ok(())
    })
    .map_err(spawn_err(name))?;
    threads.watch(name, false, h);
    Ok(())
}

/// The FRI thread, last: it applies `[rt]` to itself, then runs the loop.
#[allow(clippy::too_many_arguments)]
fn spawn_fri(
    threads: &mut Threads,
    cfg: &Config,
    socket: FriSocket,
    tx: rtrb::Producer<WrenchSample>,
    blackbox: Option<blackbox::CycleTap>,
    latency: LatencyExchange,
    telemetry: &Telemetry,
    classify: wake::ClassifierWake,
    shutdown: &Arc<AtomicBool>,
) -> Result<(), DaemonError> {
    let counters = Arc::clone(&telemetry.fri);
    let rt_loop = rt::RtLoop::new(rt::RtParts {
        socket,
        session: Session::new(SessionConfig {
            watchdog_cycles: cfg.fri.watchdog_cycles,
            cmd_flags: cfg.fri.cmd_flags,
            controller: cfg.fri.controller,
            ..SessionConfig::default()
        }),
        tx,
        blackbox,
        counters: Arc::clone(&counters),
        latency,
        wake: Some(classify),
        shutdown: Arc::clone(shutdown),
        truth_slot: cfg.fri.truth_phase_slot,
        max_wait: cfg.fri.recv_timeout,
        clock: SystemClock,
    });
    // Limits and capabilities are read here (it allocates); the FRI thread only makes the calls.
    let rt_plan = rtsetup::plan(&cfg.rt);
    let name = "contactd-fri-rt";
    let h = spawn_named(name, move || -> Ended {
        counters.set_rt_applied(rtsetup::apply(&rt_plan));
        rt_loop.run();
        Ok(())
    })
    .map_err(spawn_err(name))?;
    threads.watch(name, true, h);
    Ok(())
}

impl DaemonHandle {
    /// The bound FRI address (useful with port 0).
    pub fn fri_addr(&self) -> SocketAddr {
        self.fri_addr
    }

    /// The publisher's control address.
    pub fn publish_addr(&self) -> SocketAddr {
        self.publish_addr
    }

    /// The Foxglove WebSocket server's address (`None` with `foxglove.enabled = false`).
    pub fn foxglove_addr(&self) -> Option<SocketAddr> {
        #[cfg(feature = "foxglove")]
        return self
            .foxglove
            .as_ref()
            .map(foxglove::FoxgloveHandle::local_addr);
        #[cfg(not(feature = "foxglove"))]
        None
    }

    /// The Foxglove server's figures (`None` when it is off).
    #[cfg(feature = "foxglove")]
    pub fn foxglove_stats(&self) -> Option<foxglove::FoxgloveStats> {
        self.foxglove.as_ref().map(foxglove::FoxgloveHandle::stats)
    }

    /// What the FRI thread's real-time setup asked for and got, waiting up to `timeout` for
    /// the thread to have applied it (`None` if it has not by then).
    pub fn rt_applied(&self, timeout: Duration) -> Option<rtsetup::RtApplied> {
        let until = clock::mono_ns().saturating_add(timeout.as_nanos() as u64);
        loop {
            if let Some(a) = self.telemetry.fri.rt_applied() {
                return Some(a);
            }
            if clock::mono_ns() >= until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Live counters.
    pub fn telemetry(&self) -> &Arc<Telemetry> {
        &self.telemetry
    }

    /// Phase names of the loaded model (empty without a model).
    pub fn phases(&self) -> &[String] {
        &self.phases
    }

    /// The flag every thread watches; setting it is the same as calling
    /// [`DaemonHandle::shutdown`] later (e.g. from a signal handler).
    pub fn shutdown_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.shutdown)
    }

    /// Asks the flight recorder for a dump (trigger `request`), as SIGUSR1 does for
    /// `contactd run`. Never blocks; does nothing with `blackbox.enabled = false`.
    pub fn request_dump(&self) {
        self.dump_requests.fetch_add(1, Ordering::Relaxed);
    }

    /// The counter [`DaemonHandle::request_dump`] increments, for a signal handler
    /// (`contactd run`'s SIGUSR1 handler adds to it directly).
    pub fn dump_requests(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.dump_requests)
    }

    /// Notices threads that ended on their own since the last call: each is logged, counted
    /// (`threads_failed`) and returned once. Call it periodically (`contactd run` does).
    pub fn poll_failures(&mut self) -> Vec<&'static str> {
        if self.shutdown.load(Ordering::Relaxed) {
            return Vec::new();
        }
        let failures = &self.telemetry.pipe.threads_failed;
        let mut out = self.threads.poll(failures);
        if !self.publisher_reported
            && self
                .publisher
                .as_ref()
                .is_some_and(PublisherHandle::is_finished)
        {
            self.publisher_reported = true;
            failures.fetch_add(1, Ordering::Relaxed);
            tracing::error!(
                thread = "contactd-publish",
                "daemon thread stopped; FRI answers go on, the exit status will say so"
            );
            out.push("contactd-publish");
        }
        out
    }

    /// True if an essential thread (FRI or classifier) has ended on its own: the daemon
    /// cannot go on. A failed recorder, publisher or telemetry thread does not count here.
    pub fn is_failed(&self) -> bool {
        !self.shutdown.load(Ordering::Relaxed) && self.threads.essential_failed()
    }

    /// Stops every thread in pipeline order and returns the summary.
    pub fn shutdown(mut self) -> Summary {
        // Note what died before we ask everything to stop (it would look like a clean end).
        let _ = self.poll_failures();
        self.shutdown.store(true, Ordering::Relaxed);
        let mut failures = Vec::new();
        failures.extend(self.threads.join("contactd-fri-rt"));
        // The FRI producer is gone: the classifier drains and ends, which ends the recorder.
        failures.extend(self.threads.join("contactd-classify"));
        let record_failure = self.threads.join("contactd-record");
        // The FRI and classifier producers are gone: the flight recorder writes what it holds.
        failures.extend(self.threads.join("contactd-blackbox"));
        let blackbox_dumps = self
            .blackbox_outcome
            .take()
            .and_then(|rx| rx.try_recv().ok())
            .map(|o| o.dumps)
            .unwrap_or_default();
        let outcome = self.record_outcome.take().and_then(|rx| rx.try_recv().ok());
        failures.extend(record_failure.clone());
        let publish = self.publisher.take().map(|p| {
            let (stats, failure) = p.finish();
            failures.extend(failure);
            stats
        });
        self.stop_telemetry.store(true, Ordering::Relaxed);
        failures.extend(self.threads.join_all());
        if let Some(p) = &publish {
            self.telemetry.set_publish(p.clone());
        }
        let (recording, recordings, recorded, record_error) = match (outcome, record_failure) {
            (Some(o), _) => (o.path, o.files, o.samples, o.first_error),
            (None, Some(f)) => (None, Vec::new(), 0, Some(f)),
            (None, None) => (None, Vec::new(), 0, None),
        };
        Summary {
            snapshot: self.telemetry.snapshot(),
            publish,
            recording,
            recordings,
            recorded,
            record_error,
            failures,
            blackbox_dumps,
        }
    }
}

impl Drop for DaemonHandle {
    fn drop(&mut self) {
        // A handle dropped without `shutdown` still stops its threads (tests that fail early).
        self.shutdown.store(true, Ordering::Relaxed);
        self.stop_telemetry.store(true, Ordering::Relaxed);
    }
}
