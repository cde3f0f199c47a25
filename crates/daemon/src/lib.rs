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
//!                 │ atomics + histogram hand-over                        │ ClassifiedSample
//!                 ▼                                                      ├──rtrb──▶ [publish] (tokio, src/publish)
//!             [telemetry] status line, latency merge, status query      └──rtrb──▶ [record]  (MCAP)
//! ```
//!
//! Contract:
//! - [`Daemon::start`] validates everything that can fail (model file, sockets, recording
//!   file) before any thread starts, so a bad config is an error, not a half-started daemon.
//! - Helper threads (recorder, publisher, classifier, telemetry) are spawned *before* the FRI
//!   thread, which then applies `[rt]` (pinning, `mlockall`, SCHED_FIFO) to itself only: Linux
//!   threads inherit policy and affinity from their creator.
//! - [`DaemonHandle::shutdown`] stops the FRI thread, lets every ring drain in order (the
//!   consumer of each ring is the last to drop it, so no ring is freed on the FRI thread),
//!   finishes the recording and returns a [`Summary`].
//! - Each counter has one writer; see [`crate::telemetry`].

pub mod classify;
pub mod clock;
pub mod config;
pub mod publish;
pub mod record;
pub mod rt;
pub mod rtsetup;
pub mod sample;
pub mod telemetry;

pub use sample::{ClassifiedSample, WrenchSample};

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use contactd_classifier::{Model, OnlineClassifier};
use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::socket::{FriSocket, SocketOptions};
use contactd_prior::{PriorModel, PriorPredictor};
use serde_json::Value;

use crate::config::Config;
use crate::publish::{PublishStats, Publisher, PublisherHandle};
use crate::telemetry::{Percentiles, PublishFigures, Telemetry, latency_exchange};

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The model file could not be loaded.
    #[error("classifier.model {path}: {message}")]
    Model {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The prior model file could not be read, is not a valid prior, or cannot be conditioned.
    #[error("prior.model {path}: {message}")]
    Prior {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// `prior.material` is not one of the prior model's materials (or is missing for a model
    /// with several).
    #[error("prior.material {}", material_problem(.material.as_deref(), .path, .known))]
    PriorMaterial {
        /// The value given, if any.
        material: Option<String>,
        /// The model file.
        path: PathBuf,
        /// The model's materials.
        known: Vec<String>,
    },
    /// `prior.material` was set without `prior.model` (a `Config` built in code; the TOML and
    /// CLI layers refuse it earlier).
    #[error(
        "prior.material {material:?}: needs prior.model (the material is looked up in that model)"
    )]
    PriorMaterialWithoutModel {
        /// The value given.
        material: String,
    },
    /// The FRI socket could not be bound.
    #[error("fri.listen {addr}: {source}")]
    FriBind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The recording could not be created.
    #[error("record.path {path}: {message}")]
    Record {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The publisher could not start.
    #[error("publish: {0}")]
    Publish(String),
    /// A thread could not be spawned.
    #[error("spawning thread {name}: {source}")]
    Spawn {
        /// Thread name.
        name: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// The daemon's entry point.
#[derive(Debug)]
pub struct Daemon;

/// What [`DaemonHandle::shutdown`] reports.
#[derive(Debug)]
pub struct Summary {
    /// The final status query (every counter).
    pub snapshot: Value,
    /// Datagram received → reply sent.
    pub reply_latency: Percentiles,
    /// The publisher's final stats.
    pub publish: Option<PublishStats>,
    /// The finished recording, if any.
    pub recording: Option<PathBuf>,
    /// Samples recorded.
    pub recorded: u64,
    /// First recorder error, if any.
    pub record_error: Option<String>,
    /// A thread that died (panicked), if any.
    pub failure: Option<String>,
}

/// A running daemon.
#[derive(Debug)]
pub struct DaemonHandle {
    fri_addr: SocketAddr,
    publish_addr: Option<SocketAddr>,
    telemetry: Arc<Telemetry>,
    shutdown: Arc<AtomicBool>,
    stop_telemetry: Arc<AtomicBool>,
    rt: Option<JoinHandle<()>>,
    classify: Option<JoinHandle<()>>,
    record: Option<JoinHandle<record::RecordOutcome>>,
    telemetry_thread: Option<JoinHandle<()>>,
    publisher: Arc<Mutex<Option<PublisherHandle>>>,
    phases: Vec<String>,
}

fn spawn<T: Send + 'static>(
    name: &'static str,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<JoinHandle<T>, DaemonError> {
    std::thread::Builder::new()
        .name(name.to_owned())
        .spawn(f)
        .map_err(|source| DaemonError::Spawn { name, source })
}

fn material_problem(material: Option<&str>, path: &std::path::Path, known: &[String]) -> String {
    let what = match material {
        Some(m) => format!("{m:?}: not a material of the prior model"),
        None => "(not set): required, the prior model has several materials".to_owned(),
    };
    format!("{what} {} (it knows: {})", path.display(), known.join(", "))
}

/// A loaded, checked prior: the predictor, its material and the model text (for the recording).
#[derive(Debug)]
pub struct LoadedPrior {
    /// What the classifier thread runs.
    pub live: classify::LivePrior,
    /// The material name as the model spells it.
    pub material: String,
    /// The model file's text.
    pub json: String,
}

/// Loads `[prior]`: reads and validates the model, resolves the material, builds the predictor.
/// Every error names the file (and the material).
pub fn load_prior(
    path: &std::path::Path,
    material: Option<&str>,
) -> Result<LoadedPrior, DaemonError> {
    let err = |message: String| DaemonError::Prior {
        path: path.to_path_buf(),
        message,
    };
    let json = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
    let model = PriorModel::from_json(&json).map_err(|e| err(e.to_string()))?;
    let known = model.materials().to_vec();
    let code = match material {
        Some(m) => model.material_code(m),
        None if known.len() == 1 => Some(0),
        None => None,
    }
    .ok_or_else(|| DaemonError::PriorMaterial {
        material: material.map(str::to_owned),
        path: path.to_path_buf(),
        known: known.clone(),
    })?;
    let predictor = PriorPredictor::new(&model).map_err(|e| err(e.to_string()))?;
    Ok(LoadedPrior {
        live: classify::LivePrior {
            predictor,
            material_code: code,
        },
        material: known[usize::from(code)].clone(),
        json,
    })
}

impl Daemon {
    /// Starts every thread; returns once the FRI socket and the publisher are bound.
    pub fn start(cfg: Config) -> Result<DaemonHandle, DaemonError> {
        // 1. Everything that can fail, before any thread exists.
        let (model, model_json) = match &cfg.classifier.model {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| DaemonError::Model {
                    path: path.clone(),
                    message: format!("cannot read: {e}"),
                })?;
                let model = Model::from_json(&text).map_err(|e| DaemonError::Model {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
                (Some(model), Some(text))
            }
            None => (None, None),
        };
        let prior = match (&cfg.prior.model, &cfg.prior.material) {
            (Some(path), material) => Some(load_prior(path, material.as_deref())?),
            (None, Some(material)) => {
                return Err(DaemonError::PriorMaterialWithoutModel {
                    material: material.clone(),
                });
            }
            (None, None) => None,
        };
        let phases: Vec<String> = model
            .as_ref()
            .map(|m| m.phases().to_vec())
            .unwrap_or_default();
        let opts = SocketOptions {
            reuse_address: true,
            recv_buffer_size: (cfg.fri.recv_buffer_bytes > 0).then_some(cfg.fri.recv_buffer_bytes),
            read_timeout: Some(cfg.fri.recv_timeout),
            priority: Some(u32::from(cfg.fri.priority)),
            tos: Some(u32::from(cfg.fri.dscp) << 2),
            allow: cfg.fri.allow.clone(),
        };
        let socket =
            FriSocket::bind(cfg.fri.listen, &opts).map_err(|source| DaemonError::FriBind {
                addr: cfg.fri.listen,
                source,
            })?;
        let fri_addr = socket.local_addr().map_err(|source| DaemonError::FriBind {
            addr: cfg.fri.listen,
            source,
        })?;
        let writer = match &cfg.record.path {
            Some(path) => Some(record::create_writer(
                path,
                &cfg,
                model_json.as_deref(),
                prior
                    .as_ref()
                    .map(|p| (p.material.as_str(), p.json.as_str())),
                &phases,
            )?),
            None => None,
        };

        // 2. Shared state and rings, all allocated here.
        let telemetry = Arc::new(Telemetry::new(rt::reject_names(), model.is_some()));
        telemetry.set_prior_loaded(prior.is_some());
        let shutdown = Arc::new(AtomicBool::new(false));
        let cap = cfg.rt.ring_capacity;
        let (fri_tx, fri_rx) = rtrb::RingBuffer::new(cap);
        let (pub_tx, pub_rx) = rtrb::RingBuffer::new(cap);
        let (rec_tx, rec_rx) = match writer {
            Some(_) => {
                let (a, b) = rtrb::RingBuffer::new(cap);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        let (latency, mut drain) = latency_exchange(4);

        // 3. Helper threads first.
        let record = match (writer, rec_rx) {
            (Some(w), Some(rx)) => {
                let mut l = record::RecordLoop::new(
                    rx,
                    w,
                    phases.clone(),
                    cfg.record.flush_interval,
                    Arc::clone(&telemetry),
                );
                if let Some(p) = &prior {
                    l.set_prior_material(p.material.clone());
                }
                Some(spawn("contactd-record", move || l.run())?)
            }
            _ => None,
        };
        let status = {
            let t = Arc::clone(&telemetry);
            Arc::new(move || t.snapshot()) as Arc<dyn Fn() -> Value + Send + Sync>
        };
        let publisher = Publisher::spawn(&cfg.publish, phases.clone(), pub_rx, status)
            .map_err(|e| DaemonError::Publish(e.to_string()))?;
        let publish_addr = Some(publisher.local_addr());
        let publish_notify = publisher.notifier();
        let publisher = Arc::new(Mutex::new(Some(publisher)));

        let classifier = model.as_ref().map(OnlineClassifier::new);
        let mut cl = classify::ClassifyLoop::new(
            fri_rx,
            Some(pub_tx),
            rec_tx,
            classifier,
            Arc::clone(&telemetry),
        );
        cl.prior = prior.map(|p| p.live);
        // The recorder is not woken per sample: it polls every flush_interval / 10 and the
        // ring holds seconds of samples, which saves a futex wake per cycle.
        cl.publish_notify = Some(publish_notify);
        let classify = spawn("contactd-classify", move || cl.run())?;

        let stop_telemetry = Arc::new(AtomicBool::new(false));
        let telemetry_thread = {
            let t = Arc::clone(&telemetry);
            let stop = Arc::clone(&stop_telemetry);
            let publisher = Arc::clone(&publisher);
            let interval = cfg.telemetry.status_interval;
            spawn("contactd-telemetry", move || {
                let mut last_status = crate::clock::mono_ns();
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(50));
                    drain.drain_into(&t);
                    if let Ok(p) = publisher.lock()
                        && let Some(p) = p.as_ref()
                    {
                        t.set_publish(publish_figures(&p.stats()));
                    }
                    if let Some(iv) = interval {
                        let now = crate::clock::mono_ns();
                        if now.saturating_sub(last_status) >= iv.as_nanos() as u64 {
                            t.log_status();
                            last_status = now;
                        }
                    }
                }
                drain.drain_into(&t);
            })?
        };

        // 4. The FRI thread last; it makes itself real-time.
        let session = Session::new(SessionConfig {
            watchdog_cycles: cfg.fri.watchdog_cycles,
            cmd_flags: cfg.fri.cmd_flags,
            ..SessionConfig::default()
        });
        let rt_loop = rt::RtLoop::new(
            socket,
            session,
            fri_tx,
            Arc::clone(&telemetry),
            latency,
            Some(classify.thread().clone()),
            Arc::clone(&shutdown),
            cfg.fri.truth_phase_slot,
            cfg.fri.recv_timeout,
        );
        let rt_cfg = cfg.rt.clone();
        let t = Arc::clone(&telemetry);
        let rt = spawn("contactd-fri-rt", move || {
            t.set_rt_applied(rtsetup::apply(&rt_cfg));
            rt_loop.run();
        })?;

        Ok(DaemonHandle {
            fri_addr,
            publish_addr,
            telemetry,
            shutdown,
            stop_telemetry,
            rt: Some(rt),
            classify: Some(classify),
            record,
            telemetry_thread: Some(telemetry_thread),
            publisher,
            phases,
        })
    }
}

fn publish_figures(stats: &PublishStats) -> PublishFigures {
    PublishFigures {
        subscribers: stats.subscribers,
        stats: serde_json::to_value(stats).unwrap_or(Value::Null),
    }
}

impl DaemonHandle {
    /// The bound FRI address (useful with port 0).
    pub fn fri_addr(&self) -> SocketAddr {
        self.fri_addr
    }

    /// The publisher's control address.
    pub fn publish_addr(&self) -> Option<SocketAddr> {
        self.publish_addr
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

    /// True if a daemon thread has ended on its own (it panicked).
    pub fn is_failed(&self) -> bool {
        let dead = |h: &Option<JoinHandle<_>>| h.as_ref().is_some_and(|h| h.is_finished());
        !self.shutdown.load(Ordering::Relaxed) && (dead(&self.rt) || dead(&self.classify))
    }

    /// Stops every thread in pipeline order and returns the summary.
    pub fn shutdown(mut self) -> Summary {
        let mut failure = None;
        let mut note = |name: &str, r: std::thread::Result<()>| {
            if r.is_err() && failure.is_none() {
                failure = Some(format!("thread {name} panicked"));
            }
        };
        self.shutdown.store(true, Ordering::Relaxed);
        if let Some(h) = self.rt.take() {
            note("contactd-fri-rt", h.join());
        }
        // The FRI producer is gone: the classifier drains and ends, which ends the recorder.
        if let Some(h) = self.classify.take() {
            note("contactd-classify", h.join());
        }
        let outcome = self.record.take().map(|h| h.join());
        let publish = self
            .publisher
            .lock()
            .ok()
            .and_then(|mut p| p.take())
            .map(PublisherHandle::shutdown);
        self.stop_telemetry.store(true, Ordering::Relaxed);
        if let Some(h) = self.telemetry_thread.take() {
            note("contactd-telemetry", h.join());
        }
        if let Some(p) = &publish {
            self.telemetry.set_publish(publish_figures(p));
        }
        let (recording, recorded, record_error) = match outcome {
            Some(Ok(o)) => (o.path, o.samples, o.first_error),
            Some(Err(_)) => {
                failure.get_or_insert_with(|| "thread contactd-record panicked".to_owned());
                (None, 0, Some("recorder thread panicked".to_owned()))
            }
            None => (None, 0, None),
        };
        Summary {
            snapshot: self.telemetry.snapshot(),
            reply_latency: self.telemetry.reply_latency(),
            publish,
            recording,
            recorded,
            record_error,
            failure,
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
