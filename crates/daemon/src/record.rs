//! The recorder thread: classifier ring → MCAP via `contactd_recording::mcap::RecordingSet`.
//!
//! Contract: per measurement it writes the wrench, the truth label when the truth slot carries
//! one, and — when the output is valid — the classifier's output (`record.classifier_encoding`:
//! one CDR `contactd_msgs/msg/ClassifierOutput` on `/classifier/output`, or the JSON
//! likelihoods and decision of earlier versions) and, when a prior is loaded and its output is
//! valid, the expected wrench on `/prior/expected` (`contactd.PriorExpected`); lost-controller
//! markers, restarts, fallbacks, gaps and ring overflows go to the `/contactd/events` JSON
//! topic. With the CDR encoding the truth label is written when it changes and at the start of
//! every file (it is piecewise constant; readers carry it forward, as `read_mcap` does); with
//! JSON once per sample, as before. The decision carries `unknown` (unknown contact) and the model's
//! `novelty` in JSON; the CDR message carries unknown contact as its flag bit (the novelty is
//! the largest of its log-likelihoods). Log times are the receive time on `CLOCK_REALTIME`; the
//! `stamp` is the controller's own timestamp. The writer is flushed at least every
//! `record.flush_interval` (≤ 0.5 s) so a crash loses at most that much. With a split
//! (`record.split_every_s`, `record.split_bytes`) a new file starts at a sample boundary, every
//! file finished and complete on its own, and `record.max_total_bytes` removes the oldest
//! files. The last file is finished (renamed from `.partial`) when the classifier hangs up at
//! shutdown. Write errors are counted and the first one is kept for the summary; recording
//! never stalls the pipeline (a full ring drops, see the classifier).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use contactd_recording::RecordingError;
use contactd_recording::mcap::{
    Attachment, ClassifierOutputMsg, FileTemplate, Novelty, PriorMsg, RecordingSet, SplitPolicy,
    WriterOptions,
};

use crate::clock;
use crate::config::{ClassifierEncoding, RecordConfig};
use crate::sample::{ClassifiedSample, flags};
use crate::telemetry::Telemetry;

/// JSON topic for session events (controller lost / restarted, fallbacks, gaps, overflows).
pub const TOPIC_EVENTS: &str = "/contactd/events";
const EVENT_SCHEMA: &str = r#"{"type":"object","properties":{"kind":{"type":"string"},"seq":{"type":"integer"},"fri_seq":{"type":"integer"},"missing":{"type":"integer"},"flags":{"type":"integer"}}}"#;

/// What every file of the session starts with: metadata and attachments.
pub fn file_template(
    cfg: &crate::config::Config,
    model_json: Option<&str>,
    prior: Option<(&str, &str)>,
    phases: &[String],
) -> FileTemplate {
    let opts = WriterOptions {
        flush_interval_ns: cfg.record.flush_interval.as_nanos() as u64,
        phase_names: phases.to_vec(),
        ..WriterOptions::default()
    };
    let mut meta = BTreeMap::new();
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
    meta.insert(
        "classifier_encoding".to_owned(),
        cfg.record.classifier_encoding.as_str().to_owned(),
    );
    if let Some((material, _)) = prior {
        meta.insert("prior_material".to_owned(), material.to_owned());
    }
    let mut attachments = Vec::new();
    if cfg.record.attach_config {
        // The effective configuration (file, defaults and command-line overrides, validated),
        // every key explicit: what this session really ran with.
        attachments.push(Attachment {
            name: "contactd.toml".into(),
            media_type: "application/toml".into(),
            data: cfg.to_toml().into_bytes(),
        });
    }
    if cfg.record.attach_model
        && let Some(json) = model_json
    {
        attachments.push(Attachment {
            name: "model.json".into(),
            media_type: "application/json".into(),
            data: json.as_bytes().to_vec(),
        });
    }
    if cfg.record.attach_model
        && let Some((_, json)) = prior
    {
        attachments.push(Attachment {
            name: "prior.json".into(),
            media_type: "application/json".into(),
            data: json.as_bytes().to_vec(),
        });
    }
    FileTemplate {
        opts,
        metadata: vec![("contactd_session".to_owned(), meta)],
        attachments,
    }
}

/// The split and cap of `[record]`.
pub fn split_policy(rec: &RecordConfig) -> SplitPolicy {
    SplitPolicy {
        every_ns: rec.split_every.map(|d| d.as_nanos() as u64),
        bytes: rec.split_bytes,
        max_total_bytes: rec.max_total_bytes,
    }
}

/// Creates the session's first MCAP file (as `<file>.partial`) with its metadata and
/// attachments: `path` itself, or with a split the first file of the set named after it.
pub fn create_recording(
    path: &std::path::Path,
    cfg: &crate::config::Config,
    model_json: Option<&str>,
    prior: Option<(&str, &str)>,
    phases: &[String],
) -> Result<RecordingSet, crate::DaemonError> {
    let template = file_template(cfg, model_json, prior, phases);
    RecordingSet::create(
        path,
        template,
        split_policy(&cfg.record),
        clock::realtime_ns(),
    )
    .map_err(|e| crate::DaemonError::Record {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// How the recorder ended.
#[derive(Debug)]
pub struct RecordOutcome {
    /// The last file finished (`None` if finishing it failed).
    pub path: Option<PathBuf>,
    /// Every file the session finished, in order (the cap may have removed some since).
    pub files: Vec<PathBuf>,
    /// Files removed by `record.max_total_bytes`.
    pub removed: u64,
    /// Samples written.
    pub samples: u64,
    /// First error met, if any.
    pub first_error: Option<String>,
}

/// The recorder thread's state.
#[derive(Debug)]
pub struct RecordLoop {
    rx: rtrb::Consumer<ClassifiedSample>,
    set: RecordingSet,
    phases: Vec<String>,
    flush_interval: Duration,
    encoding: ClassifierEncoding,
    telemetry: Arc<Telemetry>,
    first_error: Option<String>,
    samples: u64,
    had_model: bool,
    prior_material: String,
    /// The truth label last written to the open file (CDR encoding: labels on change).
    last_label: Option<u8>,
}

impl RecordLoop {
    /// `set` is already created (its first file has its attachments and metadata).
    pub fn new(
        rx: rtrb::Consumer<ClassifiedSample>,
        set: RecordingSet,
        phases: Vec<String>,
        rec: &RecordConfig,
        telemetry: Arc<Telemetry>,
    ) -> RecordLoop {
        let had_model = !phases.is_empty();
        RecordLoop {
            rx,
            set,
            phases,
            flush_interval: rec.flush_interval,
            encoding: rec.classifier_encoding,
            telemetry,
            first_error: None,
            samples: 0,
            had_model,
            prior_material: String::new(),
            last_label: None,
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

    /// Finishes the open file and opens the next (a split), applying the cap.
    fn rotate(&mut self, log_ns: u64) {
        let r = self.set.rotate(log_ns);
        if let Some(p) = &r.finished {
            self.telemetry.pipe.record_files_split.fetch_add(1, Relaxed);
            tracing::info!(file = %p.display(), "recorder: file finished, next one opened");
        }
        for p in &r.removed {
            self.telemetry
                .pipe
                .record_files_removed
                .fetch_add(1, Relaxed);
            tracing::info!(file = %p.display(), "recorder: removed (record.max_total_bytes)");
        }
        self.last_label = None;
        if let Some(e) = r.error {
            self.note(Err(e));
        }
    }

    fn write(&mut self, c: &ClassifiedSample) {
        let s = &c.sample;
        let log_ns = if s.recv_realtime_ns != 0 {
            s.recv_realtime_ns
        } else {
            clock::realtime_ns()
        };
        if self.set.due(log_ns) {
            self.rotate(log_ns);
        }
        let r = self.write_sample(c, log_ns);
        self.note(r);
        if c.flags & flags::CONTROLLER_LOST == 0 {
            self.samples += 1;
            self.telemetry.pipe.recorded.fetch_add(1, Relaxed);
        }
    }

    /// Every message of one sample into the open file; stops at the first error.
    fn write_sample(&mut self, c: &ClassifiedSample, log_ns: u64) -> Result<(), RecordingError> {
        let s = &c.sample;
        let Some(w) = self.set.writer() else {
            return Err(RecordingError::Writer {
                path: self.set.base().to_path_buf(),
                problem: "no file is open (opening the next file failed); sample not recorded"
                    .into(),
            });
        };
        let stamp_ns = if s.fri_timestamp.is_finite() && s.fri_timestamp >= 0.0 {
            (f64::from(s.fri_timestamp) * 1e9) as u64
        } else {
            0
        };
        let mut event = |kind: &str| -> Result<(), RecordingError> {
            let json = serde_json::json!({
                "kind": kind,
                "seq": c.seq,
                "fri_seq": s.fri_seq,
                "missing": s.missing_before,
                "flags": c.flags,
            });
            let bytes = json.to_string().into_bytes();
            w.write_json(TOPIC_EVENTS, "contactd.Event", EVENT_SCHEMA, log_ns, &bytes)
        };
        if c.flags & flags::CONTROLLER_LOST != 0 {
            return event("controller_lost");
        }
        if c.flags & flags::CONTROLLER_RESTARTED != 0 {
            event("controller_restarted")?;
        }
        if c.flags & flags::FALLBACK_TO_MON != 0 {
            event("fallback_to_mon")?;
        }
        if c.flags & flags::GAP_FILLED != 0 {
            event("gap")?;
        }
        if c.flags & flags::RING_OVERFLOW != 0 {
            event("ring_overflow")?;
        }
        let wrench = s.wrench.map(f64::from);
        w.write_wrench(log_ns, stamp_ns, &wrench)?;
        if s.truth_phase > 0 && s.truth_phase <= i32::from(u8::MAX) {
            let p = s.truth_phase as u8;
            if self.encoding == ClassifierEncoding::Json || self.last_label != Some(p) {
                w.write_label(log_ns, p)?;
                self.last_label = Some(p);
            }
        }
        let o = &c.output;
        if self.had_model && o.valid {
            let n = usize::from(o.n_phases)
                .min(self.phases.len())
                .min(o.log_likelihood.len());
            let d = usize::from(o.decision);
            let confidence = o.posterior.get(d).copied().unwrap_or(0.0);
            match self.encoding {
                ClassifierEncoding::Cdr => {
                    let msg = ClassifierOutputMsg {
                        phase_index: o.decision,
                        phase_filtered_index: o.decision_filtered,
                        confidence,
                        flags: c.flags,
                        log_likelihood: &o.log_likelihood[..n],
                        posterior: &o.posterior[..n],
                        posterior_filtered: &o.posterior_filtered[..n],
                    };
                    w.write_classifier_output(log_ns, stamp_ns, &msg)?;
                }
                ClassifierEncoding::Json => {
                    w.write_likelihoods(
                        log_ns,
                        stamp_ns,
                        &self.phases[..n],
                        &o.log_likelihood[..n],
                        &o.posterior[..n],
                        &o.posterior_filtered[..n],
                    )?;
                    let name = self.phases.get(d).map(String::as_str).unwrap_or("");
                    let novelty = Novelty {
                        unknown: c.flags & flags::UNKNOWN_CONTACT != 0,
                        novelty: o.novelty,
                    };
                    w.write_decision_with_novelty(
                        log_ns,
                        stamp_ns,
                        d,
                        name,
                        usize::from(o.decision_filtered),
                        confidence,
                        c.flags,
                        Some(novelty),
                    )?;
                }
            }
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
            w.write_prior(log_ns, stamp_ns, &msg)?;
        }
        Ok(())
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
                if let Some(w) = self.set.writer() {
                    let r = w.flush();
                    self.note(r);
                }
                last_flush = now;
            }
            if n == 0 {
                if self.rx.is_abandoned() && self.rx.is_empty() {
                    break;
                }
                // Nothing to do before the next flush: the classifier wakes this thread when
                // the ring is half full and when the stream ends. One wake-up per flush
                // interval, each taking every sample waiting.
                std::thread::park_timeout(self.flush_interval);
            }
        }
        let samples = self.samples;
        let removed = self.set.removed();
        let mut first_error = self.first_error.take();
        let (files, err) = self.set.finish();
        let path = match err {
            None => files.last().cloned(),
            Some(e) => {
                tracing::error!(error = %e, "recorder: could not finish the recording");
                first_error.get_or_insert_with(|| e.to_string());
                None
            }
        };
        RecordOutcome {
            path,
            files,
            removed,
            samples,
            first_error,
        }
    }
}
