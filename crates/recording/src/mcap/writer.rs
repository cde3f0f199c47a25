//! The streaming MCAP writer ([`SessionWriter`]) and [`write_mcap`] for whole runs.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use ::mcap::records::MessageHeader;
use ::mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;

use super::cdr::{self, ClassifierOutputMsg, Header};
use super::schemas;
use super::{
    TOPIC_CLASSIFIER_OUTPUT, TOPIC_DECISION, TOPIC_JOINTS, TOPIC_LIKELIHOODS, TOPIC_PHASE_LABEL,
    TOPIC_POSE, TOPIC_PRIOR, TOPIC_WRENCH,
};
use crate::{RecordingError, Run};

/// Settings of a [`SessionWriter`].
#[derive(Clone, Debug)]
pub struct WriterOptions {
    /// Target uncompressed chunk size in bytes (default 128 KiB).
    pub chunk_size: u64,
    /// Close the current chunk and flush the file once this much log time has passed since the
    /// last flush (default 0.5 s): a crash then loses at most about this much data.
    pub flush_interval_ns: u64,
    /// zstd level (default 3).
    pub compression_level: u32,
    /// `header.frame_id` of the wrench messages (default `lwr_flange`).
    pub wrench_frame_id: String,
    /// `header.frame_id` of pose and joint messages (default `lwr_base`).
    pub base_frame_id: String,
    /// Joint names in `/lwr/joints` (default `lwr_a1..lwr_a7`).
    pub joint_names: Vec<String>,
    /// Phase names, used for the `name` of labels and `phase_filtered` of decisions
    /// (default: the names of the last likelihood message, else empty).
    pub phase_names: Vec<String>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            chunk_size: 128 * 1024,
            flush_interval_ns: 500_000_000,
            compression_level: 3,
            wrench_frame_id: "lwr_flange".into(),
            base_frame_id: "lwr_base".into(),
            joint_names: (1..=7).map(|i| format!("lwr_a{i}")).collect(),
            phase_names: Vec::new(),
        }
    }
}

/// A file attached to a recording (config, model, run parameters).
#[derive(Clone, Debug, PartialEq)]
pub struct Attachment {
    /// File name, e.g. `run_00.json`.
    pub name: String,
    /// Media type, e.g. `application/json`.
    pub media_type: String,
    /// The bytes.
    pub data: Vec<u8>,
}

#[derive(Serialize)]
struct Stamp {
    sec: u64,
    nsec: u32,
}

impl Stamp {
    fn from_ns(ns: u64) -> Stamp {
        Stamp {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Serialize)]
struct LabelMsg<'a> {
    timestamp: Stamp,
    phase: u8,
    name: &'a str,
}

#[derive(Serialize)]
struct LikelihoodMsg<'a> {
    timestamp: Stamp,
    phases: &'a [String],
    log_likelihood: &'a [f64],
    posterior: &'a [f64],
    posterior_filtered: &'a [f64],
}

#[derive(Serialize)]
struct DecisionMsg<'a> {
    timestamp: Stamp,
    phase: &'a str,
    phase_index: usize,
    phase_filtered: &'a str,
    phase_filtered_index: usize,
    confidence: f64,
    flags: u32,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    novelty: Option<Novelty>,
}

/// How well the model knows a sample: the `unknown` and `novelty` fields of an
/// `lwr.PhaseDecision` ([`SessionWriter::write_decision_with_novelty`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Novelty {
    /// The sample is unlike every phase the model was trained on (novelty below the model's
    /// threshold); the decision names the nearest phase.
    pub unknown: bool,
    /// The best phase's log-likelihood (nats; written as `null` when not finite).
    pub novelty: f64,
}

/// One `contactd.PriorExpected` message ([`SessionWriter::write_prior`]): the behaviour prior's
/// output for one sample in contact.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PriorMsg<'a> {
    /// Material the prior was asked about.
    pub material: &'a str,
    /// Seconds since contact onset.
    pub time_since_contact_s: f64,
    /// True on the sample where contact began.
    pub onset: bool,
    /// Past the longest training contact: the prior extrapolates.
    pub beyond_horizon: bool,
    /// GMR conditional mean of the wrench (N, N m).
    pub expected_wrench: [f64; 6],
    /// Its standard deviation per axis.
    pub expected_std: [f64; 6],
    /// The measured wrench after the model's EMA (what the deviation compares).
    pub filtered_wrench: [f64; 6],
    /// Mahalanobis distance of `filtered_wrench` under the prior.
    pub deviation: f64,
}

#[derive(Serialize)]
struct PriorOut<'a> {
    timestamp: Stamp,
    #[serde(flatten)]
    msg: &'a PriorMsg<'a>,
}

/// Streaming MCAP writer for the daemon's recorder thread (and [`write_mcap`]).
///
/// - Writes to `<path>.partial`; [`SessionWriter::finish`] writes the summary, syncs and renames
///   it to `path`. Dropped without `finish`, the `.partial` file stays (the `mcap` writer closes
///   it on drop when it can); a killed process leaves it without summary, and
///   [`super::read_mcap`] recovers every complete chunk.
/// - zstd chunks of about [`WriterOptions::chunk_size`], no compression worker threads
///   (`compression_threads(0)`: nothing lands on the real-time core), and a flush whenever
///   [`WriterOptions::flush_interval_ns`] of log time has passed.
/// - Channels are created on first use with `add_schema`/`add_channel`; messages go through
///   `write_to_known_channel` with a per-channel sequence number.
pub struct SessionWriter {
    writer: Writer<BufWriter<File>>,
    path: PathBuf,
    partial: PathBuf,
    /// A second handle on the `.partial` file, for its size (`fstat`) without reaching into the
    /// MCAP writer.
    size_probe: File,
    opts: WriterOptions,
    channels: HashMap<String, Channel>,
    buf: Vec<u8>,
    last_flush_ns: Option<u64>,
    last_phases: Vec<String>,
}

impl std::fmt::Debug for SessionWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SessionWriter")
            .field("path", &self.path)
            .field("channels", &self.channels.len())
            .finish_non_exhaustive()
    }
}

#[derive(Debug)]
struct Channel {
    id: u16,
    schema_name: String,
    sequence: u32,
}

/// `<path>.partial`.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".partial");
    PathBuf::from(s)
}

/// Creates `partial` exclusively and holds an advisory lock on it for the writer's lifetime.
///
/// A fixed temporary name shared by two writers would let the second truncate and rename the
/// first one's open file (both recordings corrupted), and truncating a crash leftover would
/// destroy the only copy of a session. So an existing file is never touched: its lock tells a
/// live writer from a leftover, and the error says which.
fn create_locked_partial(partial: &Path) -> Result<File, RecordingError> {
    match File::options().write(true).create_new(true).open(partial) {
        Ok(file) => {
            // Nobody else can hold the lock of a file we just created; a filesystem without
            // locks only loses the live/stale distinction, not the protection.
            let _ = file.try_lock();
            Ok(file)
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let live = File::open(partial)
                .map(|f| matches!(f.try_lock_shared(), Err(std::fs::TryLockError::WouldBlock)))
                .unwrap_or(false);
            Err(RecordingError::PartialExists {
                partial: partial.to_path_buf(),
                live,
            })
        }
        Err(e) => Err(RecordingError::io(partial, "create", e)),
    }
}

impl SessionWriter {
    /// Creates `<path>.partial` (never replacing an existing one, see [`RecordingError::PartialExists`])
    /// and writes the MCAP header.
    pub fn create(path: &Path, opts: WriterOptions) -> Result<SessionWriter, RecordingError> {
        if opts.chunk_size == 0 {
            return Err(RecordingError::Writer {
                path: path.to_path_buf(),
                problem: "chunk_size = 0; use at least a few KiB".into(),
            });
        }
        let partial = partial_path(path);
        let file = create_locked_partial(&partial)?;
        let size_probe = file
            .try_clone()
            .map_err(|e| RecordingError::io(&partial, "dup", e))?;
        let writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(opts.compression_level)
            // No zstd worker threads: the recorder must not spawn threads onto the RT core.
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_size))
            .library(format!("contactd-recording/{}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(64 * 1024, file))
            .map_err(|source| RecordingError::McapWrite {
                path: partial.clone(),
                source,
            })?;
        Ok(SessionWriter {
            writer,
            path: path.to_path_buf(),
            partial,
            size_probe,
            opts,
            channels: HashMap::new(),
            buf: Vec::with_capacity(256),
            last_flush_ns: None,
            last_phases: Vec::new(),
        })
    }

    /// The final path (after [`SessionWriter::finish`]).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file being written now.
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    /// Bytes in the file now: exact right after [`SessionWriter::flush`]; otherwise the open
    /// chunk and up to 64 KiB of buffered output are not counted yet.
    pub fn bytes_on_disk(&self) -> Result<u64, RecordingError> {
        self.size_probe
            .metadata()
            .map(|m| m.len())
            .map_err(|e| RecordingError::io(&self.partial, "stat", e))
    }

    fn mcap_err(&self, source: ::mcap::McapError) -> RecordingError {
        RecordingError::McapWrite {
            path: self.partial.clone(),
            source,
        }
    }

    fn channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &str,
        message_encoding: &str,
    ) -> Result<u16, RecordingError> {
        self.channel_with_metadata(
            topic,
            schema_name,
            schema_encoding,
            schema,
            message_encoding,
            &BTreeMap::new(),
        )
    }

    fn channel_with_metadata(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<u16, RecordingError> {
        if let Some(c) = self.channels.get(topic) {
            if c.schema_name != schema_name {
                return Err(RecordingError::Writer {
                    path: self.partial.clone(),
                    problem: format!(
                        "topic {topic} already carries {}, not {schema_name}",
                        c.schema_name
                    ),
                });
            }
            return Ok(c.id);
        }
        let sid = self
            .writer
            .add_schema(schema_name, schema_encoding, schema.as_bytes())
            .map_err(|e| self.mcap_err(e))?;
        let id = self
            .writer
            .add_channel(sid, topic, message_encoding, metadata)
            .map_err(|e| self.mcap_err(e))?;
        self.channels.insert(
            topic.to_string(),
            Channel {
                id,
                schema_name: schema_name.to_string(),
                sequence: 0,
            },
        );
        Ok(id)
    }

    /// Writes `self.buf` on `topic` (whose channel exists) and flushes when due.
    fn emit(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_ns: u64,
    ) -> Result<(), RecordingError> {
        let Some(c) = self.channels.get_mut(topic) else {
            return Err(RecordingError::Writer {
                path: self.partial.clone(),
                problem: format!("internal: topic {topic} has no channel"),
            });
        };
        let header = MessageHeader {
            channel_id: c.id,
            sequence: c.sequence,
            log_time: log_time_ns,
            publish_time: publish_ns,
        };
        c.sequence = c.sequence.wrapping_add(1);
        if let Err(e) = self.writer.write_to_known_channel(&header, &self.buf) {
            return Err(self.mcap_err(e));
        }
        match self.last_flush_ns {
            None => self.last_flush_ns = Some(log_time_ns),
            Some(last) if log_time_ns.saturating_sub(last) >= self.opts.flush_interval_ns => {
                self.flush()?;
                self.last_flush_ns = Some(log_time_ns);
            }
            Some(_) => {}
        }
        Ok(())
    }

    /// A `geometry_msgs/msg/WrenchStamped` on [`TOPIC_WRENCH`]; the header stamp and
    /// `publish_time` are `stamp_ns` (the controller's sample time), `log_time` the receive time.
    pub fn write_wrench(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        wrench: &[f64; 6],
    ) -> Result<(), RecordingError> {
        self.channel(
            TOPIC_WRENCH,
            "geometry_msgs/msg/WrenchStamped",
            "ros2msg",
            schemas::WRENCH_STAMPED,
            "cdr",
        )?;
        let h = Header::from_ns(stamp_ns, &self.opts.wrench_frame_id);
        cdr::encode_wrench(&mut self.buf, &h, wrench);
        self.emit(TOPIC_WRENCH, log_time_ns, stamp_ns)
    }

    /// A `geometry_msgs/msg/PoseStamped` on [`TOPIC_POSE`] from a 3x4 row-major frame.
    pub fn write_pose(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        frame: &[f64; 12],
    ) -> Result<(), RecordingError> {
        self.channel(
            TOPIC_POSE,
            "geometry_msgs/msg/PoseStamped",
            "ros2msg",
            schemas::POSE_STAMPED,
            "cdr",
        )?;
        let h = Header::from_ns(stamp_ns, &self.opts.base_frame_id);
        cdr::encode_pose(&mut self.buf, &h, frame);
        self.emit(TOPIC_POSE, log_time_ns, stamp_ns)
    }

    /// A `sensor_msgs/msg/JointState` (positions only) on [`TOPIC_JOINTS`].
    pub fn write_joints(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        q: &[f64; 7],
    ) -> Result<(), RecordingError> {
        self.channel(
            TOPIC_JOINTS,
            "sensor_msgs/msg/JointState",
            "ros2msg",
            schemas::JOINT_STATE,
            "cdr",
        )?;
        let h = Header::from_ns(stamp_ns, &self.opts.base_frame_id);
        cdr::encode_joints(&mut self.buf, &h, &self.opts.joint_names, q);
        self.emit(TOPIC_JOINTS, log_time_ns, stamp_ns)
    }

    fn phase_name(&self, index0: usize) -> &str {
        let names = if self.opts.phase_names.is_empty() {
            &self.last_phases
        } else {
            &self.opts.phase_names
        };
        names.get(index0).map_or("", String::as_str)
    }

    /// An `lwr.PhaseLabel` on [`TOPIC_PHASE_LABEL`]: ground truth `phase` (1..=N, 0 = none), its
    /// timestamp is the log time.
    pub fn write_label(&mut self, log_time_ns: u64, phase: u8) -> Result<(), RecordingError> {
        self.channel(
            TOPIC_PHASE_LABEL,
            "lwr.PhaseLabel",
            "jsonschema",
            schemas::PHASE_LABEL,
            "json",
        )?;
        let name = match phase {
            0 => "",
            p => self.phase_name(usize::from(p) - 1),
        }
        .to_string();
        let msg = LabelMsg {
            timestamp: Stamp::from_ns(log_time_ns),
            phase,
            name: &name,
        };
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, &msg);
        self.buf = buf;
        self.json_result(r, TOPIC_PHASE_LABEL)?;
        self.emit(TOPIC_PHASE_LABEL, log_time_ns, log_time_ns)
    }

    fn json_result(&self, r: serde_json::Result<()>, topic: &str) -> Result<(), RecordingError> {
        r.map_err(|e| RecordingError::Writer {
            path: self.partial.clone(),
            problem: format!("topic {topic}: JSON encoding failed: {e}"),
        })
    }

    /// An `lwr.PhaseLikelihoods` on [`TOPIC_LIKELIHOODS`]; the slices must have equal length
    /// (non-finite values are written as `null`).
    pub fn write_likelihoods(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        phases: &[String],
        log_likelihood: &[f64],
        posterior: &[f64],
        posterior_filtered: &[f64],
    ) -> Result<(), RecordingError> {
        let n = phases.len();
        if log_likelihood.len() != n || posterior.len() != n || posterior_filtered.len() != n {
            return Err(RecordingError::Writer {
                path: self.partial.clone(),
                problem: format!(
                    "write_likelihoods: {n} phases but log_likelihood/posterior/posterior_filtered have {}/{}/{} values",
                    log_likelihood.len(),
                    posterior.len(),
                    posterior_filtered.len()
                ),
            });
        }
        self.channel(
            TOPIC_LIKELIHOODS,
            "lwr.PhaseLikelihoods",
            "jsonschema",
            schemas::PHASE_LIKELIHOODS,
            "json",
        )?;
        if self.last_phases.as_slice() != phases {
            self.last_phases = phases.to_vec();
        }
        let msg = LikelihoodMsg {
            timestamp: Stamp::from_ns(stamp_ns),
            phases,
            log_likelihood,
            posterior,
            posterior_filtered,
        };
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, &msg);
        self.buf = buf;
        self.json_result(r, TOPIC_LIKELIHOODS)?;
        self.emit(TOPIC_LIKELIHOODS, log_time_ns, stamp_ns)
    }

    /// An `lwr.PhaseDecision` on [`TOPIC_DECISION`]. Indices are 0-based into the phase list;
    /// `phase_filtered` is looked up in [`WriterOptions::phase_names`] (or the phases of the
    /// last likelihood message).
    #[allow(clippy::too_many_arguments)] // pinned API: one call per decision, no struct to build
    pub fn write_decision(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        phase_index: usize,
        phase: &str,
        phase_filtered_index: usize,
        confidence: f64,
        flags: u32,
    ) -> Result<(), RecordingError> {
        self.write_decision_with_novelty(
            log_time_ns,
            stamp_ns,
            phase_index,
            phase,
            phase_filtered_index,
            confidence,
            flags,
            None,
        )
    }

    /// [`SessionWriter::write_decision`] with the model's novelty (`unknown`, `novelty`);
    /// `None` leaves both keys out, as in files of writers that predate them.
    #[allow(clippy::too_many_arguments)] // as write_decision, one call per decision
    pub fn write_decision_with_novelty(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        phase_index: usize,
        phase: &str,
        phase_filtered_index: usize,
        confidence: f64,
        flags: u32,
        novelty: Option<Novelty>,
    ) -> Result<(), RecordingError> {
        self.channel(
            TOPIC_DECISION,
            "lwr.PhaseDecision",
            "jsonschema",
            schemas::PHASE_DECISION,
            "json",
        )?;
        let filtered = self.phase_name(phase_filtered_index).to_string();
        let msg = DecisionMsg {
            timestamp: Stamp::from_ns(stamp_ns),
            phase,
            phase_index,
            phase_filtered: &filtered,
            phase_filtered_index,
            confidence,
            flags,
            novelty,
        };
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, &msg);
        self.buf = buf;
        self.json_result(r, TOPIC_DECISION)?;
        self.emit(TOPIC_DECISION, log_time_ns, stamp_ns)
    }

    /// A `contactd_msgs/msg/ClassifierOutput` (CDR) on [`TOPIC_CLASSIFIER_OUTPUT`]: decision,
    /// likelihoods and posteriors of one sample in one message, values as `f32`. The channel's
    /// metadata `phase_names` (a JSON array) names the array slots: [`WriterOptions::phase_names`].
    pub fn write_classifier_output(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        msg: &ClassifierOutputMsg<'_>,
    ) -> Result<(), RecordingError> {
        let n = msg.log_likelihood.len();
        if msg.posterior.len() != n || msg.posterior_filtered.len() != n {
            return Err(RecordingError::Writer {
                path: self.partial.clone(),
                problem: format!(
                    "write_classifier_output: {n} log-likelihoods but {}/{} posteriors",
                    msg.posterior.len(),
                    msg.posterior_filtered.len()
                ),
            });
        }
        if !self.channels.contains_key(TOPIC_CLASSIFIER_OUTPUT) {
            let names = serde_json::to_string(&self.opts.phase_names).map_err(|e| {
                RecordingError::Writer {
                    path: self.partial.clone(),
                    problem: format!("phase names: {e}"),
                }
            })?;
            let meta = BTreeMap::from([("phase_names".to_owned(), names)]);
            self.channel_with_metadata(
                TOPIC_CLASSIFIER_OUTPUT,
                "contactd_msgs/msg/ClassifierOutput",
                "ros2msg",
                schemas::CLASSIFIER_OUTPUT,
                "cdr",
                &meta,
            )?;
        }
        let h = Header::from_ns(stamp_ns, "");
        cdr::encode_classifier_output(&mut self.buf, h.sec, h.nanosec, msg);
        self.emit(TOPIC_CLASSIFIER_OUTPUT, log_time_ns, stamp_ns)
    }

    /// A `contactd.PriorExpected` on [`TOPIC_PRIOR`] (non-finite numbers are written as `null`).
    pub fn write_prior(
        &mut self,
        log_time_ns: u64,
        stamp_ns: u64,
        msg: &PriorMsg<'_>,
    ) -> Result<(), RecordingError> {
        self.channel(
            TOPIC_PRIOR,
            "contactd.PriorExpected",
            "jsonschema",
            schemas::PRIOR_EXPECTED,
            "json",
        )?;
        let out = PriorOut {
            timestamp: Stamp::from_ns(stamp_ns),
            msg,
        };
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, &out);
        self.buf = buf;
        self.json_result(r, TOPIC_PRIOR)?;
        self.emit(TOPIC_PRIOR, log_time_ns, stamp_ns)
    }

    /// Any JSON message on a `jsonschema`/`json` channel (created on first use; a topic keeps its
    /// schema name). `json` must be one JSON document; it is checked to parse.
    pub fn write_json(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &str,
        log_time_ns: u64,
        json: &[u8],
    ) -> Result<(), RecordingError> {
        if let Err(e) = serde_json::from_slice::<serde::de::IgnoredAny>(json) {
            return Err(RecordingError::Writer {
                path: self.partial.clone(),
                problem: format!("write_json on {topic}: payload is not JSON: {e}"),
            });
        }
        self.channel(topic, schema_name, "jsonschema", schema, "json")?;
        self.buf.clear();
        self.buf.extend_from_slice(json);
        self.emit(topic, log_time_ns, log_time_ns)
    }

    /// Attaches a file (closes the current chunk first).
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let a = ::mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        };
        self.writer.attach(&a).map_err(|e| self.mcap_err(e))
    }

    /// Writes a metadata record (closes the current chunk first).
    pub fn metadata(
        &mut self,
        name: &str,
        kv: &BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        let m = ::mcap::records::Metadata {
            name: name.to_string(),
            metadata: kv.clone(),
        };
        self.writer.write_metadata(&m).map_err(|e| self.mcap_err(e))
    }

    /// Closes the current chunk and flushes the file: everything written so far survives a crash.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.writer.flush().map_err(|e| self.mcap_err(e))
    }

    /// Writes summary and footer, syncs, and renames `<path>.partial` to `path`.
    pub fn finish(mut self) -> Result<PathBuf, RecordingError> {
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        let SessionWriter {
            writer,
            path,
            partial,
            size_probe,
            ..
        } = self;
        drop(size_probe);
        let file = writer
            .into_inner()
            .into_inner()
            .map_err(|e| RecordingError::io(&partial, "flush", e.into_error()))?;
        file.sync_all()
            .map_err(|e| RecordingError::io(&partial, "sync", e))?;
        // Rename while still holding the lock, so no second writer can slip in between.
        std::fs::rename(&partial, &path).map_err(|e| RecordingError::io(&path, "rename", e))?;
        drop(file);
        Ok(path)
    }
}

/// Writes a whole run: metadata record `"run"` ([`crate::RunMeta::to_flat`]), then per sample a
/// wrench, a label (when labelled), a pose and joints (when present). `log_time` =
/// `start_time_ns + t`, header stamp and `publish_time` = `t` in ns; `t` must be `>= 0`.
pub fn write_mcap(run: &Run, path: &Path) -> Result<(), RecordingError> {
    write_mcap_with(run, path, &WriterOptions::default(), 0, &[])
}

/// [`write_mcap`] with options, a receive-time epoch and attachments.
pub fn write_mcap_with(
    run: &Run,
    path: &Path,
    opts: &WriterOptions,
    start_time_ns: u64,
    attachments: &[Attachment],
) -> Result<(), RecordingError> {
    run.validate()?;
    let mut stamps = Vec::with_capacity(run.len());
    for (i, &t) in run.t.iter().enumerate() {
        let ns = t * 1e9;
        if !(0.0..1.8e19).contains(&ns) {
            return Err(RecordingError::Invalid {
                name: run.meta.name.clone(),
                problem: format!("t[{i}] = {t} s cannot be an MCAP time (needs 0 <= t < 1.8e10 s)"),
            });
        }
        stamps.push(ns.round() as u64);
    }
    if let Some(i) = (1..stamps.len()).find(|&i| stamps[i] <= stamps[i - 1]) {
        return Err(RecordingError::Invalid {
            name: run.meta.name.clone(),
            problem: format!(
                "t[{}] = {} and t[{i}] = {} fall on the same nanosecond",
                i - 1,
                run.t[i - 1],
                run.t[i]
            ),
        });
    }
    let mut opts = opts.clone();
    if opts.phase_names.is_empty() {
        opts.phase_names = run.meta.phase_names.clone();
    }
    let mut w = SessionWriter::create(path, opts)?;
    let result = (|| {
        w.metadata("run", &run.meta.to_flat())?;
        for a in attachments {
            w.attach(&a.name, &a.media_type, &a.data)?;
        }
        for (i, &stamp) in stamps.iter().enumerate() {
            let log = start_time_ns.saturating_add(stamp);
            w.write_wrench(log, stamp, &run.wrench[i])?;
            if let Some(p) = &run.phase {
                w.write_label(log, p[i])?;
            }
            if let Some(p) = &run.pose {
                w.write_pose(log, stamp, &p[i])?;
            }
            if let Some(q) = &run.joints {
                w.write_joints(log, stamp, &q[i])?;
            }
        }
        Ok(())
    })();
    match result {
        Ok(()) => w.finish().map(|_| ()),
        Err(e) => {
            let partial = w.partial_path().to_path_buf();
            drop(w);
            // Best effort: the write error is what the caller needs.
            let _ = std::fs::remove_file(partial);
            Err(e)
        }
    }
}
