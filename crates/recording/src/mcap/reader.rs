//! [`read_mcap`]: rebuilds a [`Run`] from a contactd recording, complete or truncated.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use ::mcap::records::Record;

use super::cdr;
use super::writer::Attachment;
use super::{TOPIC_DECISION, TOPIC_JOINTS, TOPIC_PHASE_LABEL, TOPIC_POSE, TOPIC_WRENCH};
use crate::{DEFAULT_PHASE_NAMES, RecordingError, Run, RunMeta};

/// What [`read_mcap`] found besides the run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadReport {
    /// The file ended before its footer (or in the middle of a record, or with a damaged
    /// chunk): only the complete chunks before that point were used.
    pub truncated: bool,
    /// Why reading stopped early, if it did.
    pub stop_reason: Option<String>,
    /// Chunks read completely (with valid CRC).
    pub chunks_recovered: usize,
    /// Messages read, all topics.
    pub messages: u64,
    /// Messages read per topic.
    pub messages_by_topic: BTreeMap<String, u64>,
    /// Metadata records by name (a later record with the same name wins).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Attachments in file order.
    pub attachments: Vec<Attachment>,
    /// `t` came from the log time because the header stamps were not strictly increasing.
    pub time_from_log_time: bool,
    /// Things the reader repaired or dropped, one sentence each.
    pub notes: Vec<String>,
}

/// Reads a run from an MCAP file. A file that stops early (a crashed recorder, a cut copy) is
/// read up to its last complete chunk and reported with `truncated: true`; a file that is not
/// MCAP, or whose complete chunks hold undecodable messages, is an error.
///
/// `t` is the wrench header stamp in s (exactly `stamp_ns / 1e9`); labels, poses and joints are
/// matched to wrench samples by log time (the latest one at or before the sample, or the first
/// one for samples before it).
pub fn read_mcap(path: &Path) -> Result<(Run, ReadReport), RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, "read", e))?;
    read_mcap_bytes(&bytes, path)
}

/// One `lwr.PhaseDecision` of `/classifier/decision`, as [`read_decisions`] returns it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecisionRecord {
    /// Log time (receive time, ns since the Unix epoch).
    pub log_time_ns: u64,
    /// The message's `timestamp` (the controller's own time), ns.
    pub stamp_ns: u64,
    /// Raw decision, 0-based phase index.
    pub phase_index: usize,
    /// Filtered decision, 0-based phase index.
    pub phase_filtered_index: usize,
    /// Posterior of the raw decision (`None` when written as `null`).
    pub confidence: Option<f64>,
    /// The sample's subscriber-protocol flag bits.
    pub flags: u32,
    /// Unlike every trained phase; `None` in files that predate the key.
    pub unknown: Option<bool>,
    /// The best phase's log-likelihood; `None` when absent or written as `null`.
    pub novelty: Option<f64>,
}

/// The decisions on `/classifier/decision` of a contactd recording, in log-time order (read like
/// [`read_mcap`]: a truncated file gives the decisions of its complete chunks). A decision that
/// does not decode as `lwr.PhaseDecision` is an error naming its index.
pub fn read_decisions(path: &Path) -> Result<Vec<DecisionRecord>, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, "read", e))?;
    let (_, _, mut decisions) = read_inner(&bytes, path, true)?;
    decisions.sort_by_key(|d| d.log_time_ns);
    Ok(decisions)
}

#[derive(Default)]
struct Collected {
    wrench: Vec<(u64, u64, [f64; 6])>,
    labels: Vec<(u64, u8)>,
    pose: Vec<(u64, [f64; 12])>,
    joints: Vec<(u64, [f64; 7])>,
}

struct Decoder<'p> {
    path: &'p Path,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, (String, u16)>,
    counts: HashMap<String, usize>,
    out: Collected,
    /// `Some` when the caller wants `/classifier/decision` decoded.
    decisions: Option<Vec<DecisionRecord>>,
}

#[derive(serde::Deserialize)]
struct LabelIn {
    phase: u8,
}

#[derive(serde::Deserialize)]
struct StampIn {
    sec: u64,
    nsec: u64,
}

#[derive(serde::Deserialize)]
struct DecisionIn {
    timestamp: StampIn,
    phase_index: usize,
    phase_filtered_index: usize,
    confidence: Option<f64>,
    flags: u32,
    #[serde(default)]
    unknown: Option<bool>,
    #[serde(default)]
    novelty: Option<f64>,
}

impl Decoder<'_> {
    fn message(
        &mut self,
        channel_id: u16,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let Some((topic, schema_id)) = self.channels.get(&channel_id) else {
            return Err(RecordingError::Message {
                path: self.path.to_path_buf(),
                topic: format!("<channel {channel_id}>"),
                index: 0,
                log_time_ns: log_time,
                problem: "message on a channel that was never declared".into(),
            });
        };
        let count = self.counts.entry(topic.clone()).or_insert(0);
        let index = *count;
        *count += 1;
        let schema = self.schemas.get(schema_id).map_or("", String::as_str);
        let err = |problem: String| RecordingError::Message {
            path: self.path.to_path_buf(),
            topic: topic.clone(),
            index,
            log_time_ns: log_time,
            problem,
        };
        let expect = |want: &str| -> Result<(), RecordingError> {
            if schema == want {
                Ok(())
            } else {
                Err(err(format!("schema is {schema:?}, expected {want}")))
            }
        };
        match topic.as_str() {
            TOPIC_WRENCH => {
                expect("geometry_msgs/msg/WrenchStamped")?;
                let (h, w) = cdr::decode_wrench(data).map_err(&err)?;
                let stamp = h.ns().ok_or_else(|| {
                    err(format!(
                        "header stamp {}.{} is negative or malformed",
                        h.sec, h.nanosec
                    ))
                })?;
                self.out.wrench.push((log_time, stamp, w));
            }
            TOPIC_PHASE_LABEL => {
                expect("lwr.PhaseLabel")?;
                let l: LabelIn = serde_json::from_slice(data)
                    .map_err(|e| err(format!("not an lwr.PhaseLabel: {e}")))?;
                self.out.labels.push((log_time, l.phase));
            }
            TOPIC_POSE => {
                expect("geometry_msgs/msg/PoseStamped")?;
                let (_, p) = cdr::decode_pose(data).map_err(&err)?;
                self.out.pose.push((log_time, p));
            }
            TOPIC_JOINTS => {
                expect("sensor_msgs/msg/JointState")?;
                let (_, q) = cdr::decode_joints(data).map_err(&err)?;
                self.out.joints.push((log_time, q));
            }
            TOPIC_DECISION if self.decisions.is_some() => {
                expect("lwr.PhaseDecision")?;
                let d: DecisionIn = serde_json::from_slice(data)
                    .map_err(|e| err(format!("not an lwr.PhaseDecision: {e}")))?;
                let stamp_ns = d
                    .timestamp
                    .sec
                    .saturating_mul(1_000_000_000)
                    .saturating_add(d.timestamp.nsec);
                if let Some(v) = self.decisions.as_mut() {
                    v.push(DecisionRecord {
                        log_time_ns: log_time,
                        stamp_ns,
                        phase_index: d.phase_index,
                        phase_filtered_index: d.phase_filtered_index,
                        confidence: d.confidence,
                        flags: d.flags,
                        unknown: d.unknown,
                        novelty: d.novelty,
                    });
                }
            }
            // Classifier outputs and foreign topics are counted, not decoded.
            _ => {}
        }
        Ok(())
    }
}

/// [`read_mcap`] over bytes in memory; `path` names the source in errors.
pub fn read_mcap_bytes(bytes: &[u8], path: &Path) -> Result<(Run, ReadReport), RecordingError> {
    let (run, report, _) = read_inner(bytes, path, false)?;
    Ok((run, report))
}

fn read_inner(
    bytes: &[u8],
    path: &Path,
    want_decisions: bool,
) -> Result<(Run, ReadReport, Vec<DecisionRecord>), RecordingError> {
    if bytes.len() < ::mcap::MAGIC.len() || &bytes[..::mcap::MAGIC.len()] != ::mcap::MAGIC {
        return Err(RecordingError::NotMcap {
            path: path.to_path_buf(),
            detail: "the file does not start with the MCAP magic bytes".into(),
        });
    }
    let reader = ::mcap::read::LinearReader::new_with_options(
        bytes,
        [::mcap::read::Options::IgnoreEndMagic].into(),
    )
    .map_err(|e| RecordingError::NotMcap {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    let mut report = ReadReport::default();
    let mut dec = Decoder {
        path,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        counts: HashMap::new(),
        out: Collected::default(),
        decisions: want_decisions.then(Vec::new),
    };
    let mut footer = false;
    let mut first = true;
    for rec in reader {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                if first {
                    return Err(RecordingError::NotMcap {
                        path: path.to_path_buf(),
                        detail: e.to_string(),
                    });
                }
                report.truncated = true;
                report.stop_reason = Some(format!("record after the last complete one: {e}"));
                break;
            }
        };
        if first && !matches!(rec, Record::Header(_)) {
            return Err(RecordingError::NotMcap {
                path: path.to_path_buf(),
                detail: "first record is not a Header".into(),
            });
        }
        first = false;
        match rec {
            Record::Chunk { header, data } => {
                // A damaged chunk header can claim any uncompressed size, and the mcap crate
                // allocates that much before it decompresses (an abort, not an error).
                if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED {
                    report.truncated = true;
                    report.stop_reason = Some(format!(
                        "damaged chunk {}: claims {} uncompressed bytes (more than {MAX_CHUNK_UNCOMPRESSED})",
                        report.chunks_recovered + 1,
                        header.uncompressed_size
                    ));
                    break;
                }
                // Decode the whole chunk first: a damaged chunk contributes nothing.
                let records = chunk_records(&header, &data);
                match records {
                    Ok(records) => {
                        for r in records {
                            apply(&mut dec, &mut report, r)?;
                        }
                        report.chunks_recovered += 1;
                    }
                    Err(e) => {
                        report.truncated = true;
                        report.stop_reason = Some(format!(
                            "chunk {} is damaged: {e}",
                            report.chunks_recovered + 1
                        ));
                        break;
                    }
                }
            }
            Record::Footer(_) => footer = true,
            other => apply(&mut dec, &mut report, other)?,
        }
    }
    if !footer && !report.truncated {
        report.truncated = true;
        report.stop_reason = Some("the file ends before the footer".into());
    }
    let mut counts: Vec<_> = dec.counts.iter().collect();
    counts.sort();
    for (topic, n) in counts {
        report.messages += *n as u64;
        report.messages_by_topic.insert(topic.clone(), *n as u64);
    }
    let run = build_run(dec.out, path, &mut report)?;
    Ok((run, report, dec.decisions.unwrap_or_default()))
}

fn apply(
    dec: &mut Decoder<'_>,
    report: &mut ReadReport,
    rec: Record<'_>,
) -> Result<(), RecordingError> {
    match rec {
        Record::Schema { header, .. } => {
            dec.schemas.insert(header.id, header.name);
        }
        Record::Channel(c) => {
            dec.channels.insert(c.id, (c.topic, c.schema_id));
        }
        Record::Message { header, data } => {
            dec.message(header.channel_id, header.log_time, &data)?
        }
        Record::Metadata(m) => {
            report.metadata.insert(m.name, m.metadata);
        }
        Record::Attachment { header, data, .. } => report.attachments.push(Attachment {
            name: header.name,
            media_type: header.media_type,
            data: match data {
                Cow::Borrowed(b) => b.to_vec(),
                Cow::Owned(v) => v,
            },
        }),
        _ => {}
    }
    Ok(())
}

/// For each target log time, the index of the latest source at or before it (or 0).
fn align<T: Copy>(targets: &[u64], mut src: Vec<(u64, T)>) -> Vec<T> {
    src.sort_by_key(|s| s.0);
    let mut j = 0;
    targets
        .iter()
        .map(|&t| {
            while j + 1 < src.len() && src[j + 1].0 <= t {
                j += 1;
            }
            src[j].1
        })
        .collect()
}

fn build_run(
    mut c: Collected,
    path: &Path,
    report: &mut ReadReport,
) -> Result<Run, RecordingError> {
    if c.wrench.is_empty() {
        return Err(RecordingError::NoWrench {
            path: path.to_path_buf(),
            topic: TOPIC_WRENCH,
        });
    }
    c.wrench.sort_by_key(|w| w.0);
    let logs: Vec<u64> = c.wrench.iter().map(|w| w.0).collect();
    let stamps_increase = c.wrench.windows(2).all(|p| p[1].1 > p[0].1);
    let t: Vec<f64> = if stamps_increase {
        c.wrench.iter().map(|w| w.1 as f64 / 1e9).collect()
    } else {
        report.time_from_log_time = true;
        report
            .notes
            .push("wrench header stamps are not strictly increasing; t is the log time since the first sample".into());
        let l0 = logs[0];
        logs.iter().map(|&l| (l - l0) as f64 / 1e9).collect()
    };
    let mut meta = match report.metadata.get("run") {
        Some(kv) => RunMeta::from_flat(kv).map_err(|problem| RecordingError::Meta {
            path: path.to_path_buf(),
            problem: format!("metadata record \"run\": {problem}"),
        })?,
        None => RunMeta {
            name: path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            source: format!("mcap:{}", path.display()),
            ..RunMeta::default()
        },
    };
    let mut phase = None;
    if !c.labels.is_empty() {
        let labels = align(&logs, c.labels);
        if labels.contains(&0) {
            report
                .notes
                .push("some samples carry phase 0 (none); labels dropped".into());
        } else {
            let max = labels.iter().copied().max().unwrap_or(0);
            if meta.phase_names.len() < usize::from(max) {
                meta.phase_names = if usize::from(max) <= DEFAULT_PHASE_NAMES.len() {
                    DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect()
                } else {
                    (1..=max).map(|k| format!("phase_{k}")).collect()
                };
                report.notes.push(format!(
                    "labels go up to {max} but the metadata names fewer phases; names filled in"
                ));
            }
            phase = Some(labels);
        }
    }
    let pose = (!c.pose.is_empty()).then(|| align(&logs, c.pose));
    let joints = (!c.joints.is_empty()).then(|| align(&logs, c.joints));
    let run = Run {
        meta,
        t,
        wrench: c.wrench.into_iter().map(|w| w.2).collect(),
        phase,
        pose,
        joints,
    };
    run.validate()?;
    Ok(run)
}

/// A chunk's records, decompressed here rather than by mcap's `ChunkReader`, which sizes its
/// buffer by the length field of each record *inside* the chunk: a damaged byte there (or a
/// compression field damaged to "none") made it allocate ~7e18 bytes and abort. Decompressing
/// into at most `uncompressed_size` bytes (already bounded by the caller) and reading the
/// records with a length limit of what is really there turns every such case into an error.
fn chunk_records(
    header: &::mcap::records::ChunkHeader,
    data: &[u8],
) -> Result<Vec<Record<'static>>, String> {
    let expected = usize::try_from(header.uncompressed_size).map_err(|e| e.to_string())?;
    let plain: Vec<u8> = match header.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, expected).map_err(|e| format!("zstd: {e}"))?,
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    if plain.len() != expected {
        return Err(format!(
            "decompressed to {} bytes, the header says {expected}",
            plain.len()
        ));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&plain) != header.uncompressed_crc {
        return Err("CRC mismatch".into());
    }
    ::mcap::read::LinearReader::sans_magic(&plain)
        .map(|r| r.map(|r| r.into_owned()).map_err(|e| e.to_string()))
        .collect()
}

/// Largest uncompressed chunk we accept; our writer closes chunks at 128 KiB.
const MAX_CHUNK_UNCOMPRESSED: u64 = 256 << 20;
