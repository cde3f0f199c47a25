//! The recorder thread: classifier ring → MCAP via `contactd_recording::mcap::SessionWriter`.
//!
//! Contract: per measurement it writes the wrench, the truth label when the truth slot carries
//! one, and — when the output is valid — the likelihoods/posteriors and the decision (with the
//! sample's flags, `unknown` and the model's `novelty`) and, when a prior is loaded and its
//! output is valid, the expected wrench on `/prior/expected` (`contactd.PriorExpected`); lost-controller markers, restarts, fallbacks, gaps and ring overflows go to
//! the `/contactd/events` JSON topic. Log times are the receive time on `CLOCK_REALTIME`; the
//! `stamp` is the controller's own timestamp. The writer is flushed at least every
//! `record.flush_interval` (≤ 0.5 s) so a crash loses at most that much; the file is finished
//! (renamed from `.partial`) when the classifier hangs up at shutdown. Write errors are counted
//! and the first one is kept for the summary; recording never stalls the pipeline (a full ring
//! drops, see the classifier).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use contactd_recording::mcap::{Novelty, PriorMsg, SessionWriter, WriterOptions};

use crate::clock;
use crate::sample::{ClassifiedSample, flags};
use crate::telemetry::Telemetry;

/// JSON topic for session events (controller lost / restarted, fallbacks, gaps, overflows).
pub const TOPIC_EVENTS: &str = "/contactd/events";
const EVENT_SCHEMA: &str = r#"{"type":"object","properties":{"kind":{"type":"string"},"seq":{"type":"integer"},"fri_seq":{"type":"integer"},"missing":{"type":"integer"},"flags":{"type":"integer"}}}"#;

/// Creates the session's MCAP (as `<path>.partial`) with its metadata and attachments.
pub fn create_writer(
    path: &std::path::Path,
    cfg: &crate::config::Config,
    model_json: Option<&str>,
    prior: Option<(&str, &str)>,
    phases: &[String],
) -> Result<SessionWriter, crate::DaemonError> {
    let err = |e: &dyn std::fmt::Display| crate::DaemonError::Record {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let opts = WriterOptions {
        flush_interval_ns: cfg.record.flush_interval.as_nanos() as u64,
        phase_names: phases.to_vec(),
        ..WriterOptions::default()
    };
    let mut w = SessionWriter::create(path, opts).map_err(|e| err(&e))?;
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("source".to_owned(), "contactd".to_owned());
    meta.insert(
        "contactd_version".to_owned(),
        env!("CARGO_PKG_VERSION").to_owned(),
    );
    meta.insert(
        "started_realtime_ns".to_owned(),
        clock::realtime_ns().to_string(),
    );
    meta.insert("fri_listen".to_owned(), cfg.fri.listen.to_string());
    meta.insert(
        "watchdog_cycles".to_owned(),
        cfg.fri.watchdog_cycles.to_string(),
    );
    meta.insert(
        "truth_phase_slot".to_owned(),
        cfg.fri.truth_phase_slot.to_string(),
    );
    meta.insert(
        "model".to_owned(),
        cfg.classifier
            .model
            .as_ref()
            .map_or_else(|| "none".to_owned(), |p| p.display().to_string()),
    );
    meta.insert("phase_names".to_owned(), phases.join(","));
    meta.insert(
        "prior".to_owned(),
        cfg.prior
            .model
            .as_ref()
            .map_or_else(|| "none".to_owned(), |p| p.display().to_string()),
    );
    if let Some((material, _)) = prior {
        meta.insert("prior_material".to_owned(), material.to_owned());
    }
    w.metadata("contactd_session", &meta).map_err(|e| err(&e))?;
    if cfg.record.attach_config {
        // The effective configuration (file, defaults and command-line overrides, validated),
        // every key explicit: what this session really ran with.
        w.attach(
            "contactd.toml",
            "application/toml",
            cfg.to_toml().as_bytes(),
        )
        .map_err(|e| err(&e))?;
    }
    if cfg.record.attach_model
        && let Some(json) = model_json
    {
        w.attach("model.json", "application/json", json.as_bytes())
            .map_err(|e| err(&e))?;
    }
    if cfg.record.attach_model
        && let Some((_, json)) = prior
    {
        w.attach("prior.json", "application/json", json.as_bytes())
            .map_err(|e| err(&e))?;
    }
    Ok(w)
}

/// How the recorder ended.
#[derive(Debug)]
pub struct RecordOutcome {
    /// The finished file (`None` if finishing failed).
    pub path: Option<PathBuf>,
    /// Samples written.
    pub samples: u64,
    /// First error met, if any.
    pub first_error: Option<String>,
}

/// The recorder thread's state.
#[derive(Debug)]
pub struct RecordLoop {
    rx: rtrb::Consumer<ClassifiedSample>,
    writer: SessionWriter,
    phases: Vec<String>,
    flush_interval: Duration,
    telemetry: Arc<Telemetry>,
    first_error: Option<String>,
    samples: u64,
    had_model: bool,
    prior_material: String,
}

impl RecordLoop {
    /// `writer` is already created (and has its attachments and metadata).
    pub fn new(
        rx: rtrb::Consumer<ClassifiedSample>,
        writer: SessionWriter,
        phases: Vec<String>,
        flush_interval: Duration,
        telemetry: Arc<Telemetry>,
    ) -> RecordLoop {
        let had_model = !phases.is_empty();
        RecordLoop {
            rx,
            writer,
            phases,
            flush_interval,
            telemetry,
            first_error: None,
            samples: 0,
            had_model,
            prior_material: String::new(),
        }
    }

    /// The material name written into each `/prior/expected` message.
    pub fn set_prior_material(&mut self, material: String) {
        self.prior_material = material;
    }

    fn note<E: std::fmt::Display>(&mut self, r: Result<(), E>) {
        if let Err(e) = r {
            self.telemetry.pipe.record_errors.fetch_add(1, Relaxed);
            if self.first_error.is_none() {
                tracing::error!(error = %e, "recorder: write failed; recording continues");
                self.first_error = Some(e.to_string());
            }
        }
    }

    fn event(&mut self, kind: &str, c: &ClassifiedSample, log_ns: u64) {
        let json = serde_json::json!({
            "kind": kind,
            "seq": c.seq,
            "fri_seq": c.sample.fri_seq,
            "missing": c.sample.missing_before,
            "flags": c.flags,
        });
        let bytes = json.to_string().into_bytes();
        let r =
            self.writer
                .write_json(TOPIC_EVENTS, "contactd.Event", EVENT_SCHEMA, log_ns, &bytes);
        self.note(r);
    }

    fn write(&mut self, c: &ClassifiedSample) {
        let s = &c.sample;
        let log_ns = if s.recv_realtime_ns != 0 {
            s.recv_realtime_ns
        } else {
            clock::realtime_ns()
        };
        let stamp_ns = if s.fri_timestamp.is_finite() && s.fri_timestamp >= 0.0 {
            (f64::from(s.fri_timestamp) * 1e9) as u64
        } else {
            0
        };
        if c.flags & flags::CONTROLLER_LOST != 0 {
            self.event("controller_lost", c, log_ns);
            return;
        }
        if c.flags & flags::CONTROLLER_RESTARTED != 0 {
            self.event("controller_restarted", c, log_ns);
        }
        if c.flags & flags::FALLBACK_TO_MON != 0 {
            self.event("fallback_to_mon", c, log_ns);
        }
        if c.flags & flags::GAP_FILLED != 0 {
            self.event("gap", c, log_ns);
        }
        if c.flags & flags::RING_OVERFLOW != 0 {
            self.event("ring_overflow", c, log_ns);
        }
        let w = s.wrench.map(f64::from);
        let r = self.writer.write_wrench(log_ns, stamp_ns, &w);
        self.note(r);
        if s.truth_phase > 0 && s.truth_phase <= i32::from(u8::MAX) {
            let r = self.writer.write_label(log_ns, s.truth_phase as u8);
            self.note(r);
        }
        let o = &c.output;
        if self.had_model && o.valid {
            let n = usize::from(o.n_phases)
                .min(self.phases.len())
                .min(o.log_likelihood.len());
            let r = self.writer.write_likelihoods(
                log_ns,
                stamp_ns,
                &self.phases[..n],
                &o.log_likelihood[..n],
                &o.posterior[..n],
                &o.posterior_filtered[..n],
            );
            self.note(r);
            let d = usize::from(o.decision);
            let name = self.phases.get(d).map(String::as_str).unwrap_or("");
            let confidence = o.posterior.get(d).copied().unwrap_or(0.0);
            let novelty = Novelty {
                unknown: c.flags & flags::UNKNOWN_CONTACT != 0,
                novelty: o.novelty,
            };
            let r = self.writer.write_decision_with_novelty(
                log_ns,
                stamp_ns,
                d,
                name,
                usize::from(o.decision_filtered),
                confidence,
                c.flags,
                Some(novelty),
            );
            self.note(r);
        }
        if let Some(p) = c.prior.as_ref().filter(|p| p.valid) {
            let msg = PriorMsg {
                material: &self.prior_material,
                time_since_contact_s: p.time_since_contact_s,
                onset: p.onset,
                beyond_horizon: p.beyond_horizon,
                expected_wrench: p.expected_wrench,
                expected_std: p.expected_std,
                filtered_wrench: p.filtered_wrench,
                deviation: p.deviation,
            };
            let r = self.writer.write_prior(log_ns, stamp_ns, &msg);
            self.note(r);
        }
        self.samples += 1;
        self.telemetry.pipe.recorded.fetch_add(1, Relaxed);
    }

    /// Runs until the classifier hangs up, then finishes the file.
    pub fn run(mut self) -> RecordOutcome {
        let mut last_flush = clock::mono_ns();
        let flush_ns = self.flush_interval.as_nanos() as u64;
        loop {
            let mut n = 0;
            while let Ok(c) = self.rx.pop() {
                self.write(&c);
                n += 1;
            }
            let now = clock::mono_ns();
            if now.saturating_sub(last_flush) >= flush_ns {
                let r = self.writer.flush();
                self.note(r);
                last_flush = now;
            }
            if n == 0 {
                if self.rx.is_abandoned() && self.rx.is_empty() {
                    break;
                }
                // Sleep a fraction of the flush interval; there is no deadline here beyond it.
                std::thread::park_timeout(self.flush_interval / 10);
            }
        }
        let samples = self.samples;
        let mut first_error = self.first_error.take();
        let path = match self.writer.finish() {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::error!(error = %e, "recorder: could not finish the recording");
                first_error.get_or_insert_with(|| e.to_string());
                None
            }
        };
        RecordOutcome {
            path,
            samples,
            first_error,
        }
    }
}
