//! MCAP recordings that Foxglove, the Python `mcap` packages and ROS 2 tools open as they are.
//!
//! | topic | schema (encoding) | message |
//! |---|---|---|
//! | [`TOPIC_WRENCH`] `/lwr/wrench` | `geometry_msgs/msg/WrenchStamped` (`ros2msg`) | `cdr` |
//! | [`TOPIC_POSE`] `/lwr/pose` | `geometry_msgs/msg/PoseStamped` (`ros2msg`) | `cdr` |
//! | [`TOPIC_JOINTS`] `/lwr/joints` | `sensor_msgs/msg/JointState` (`ros2msg`) | `cdr` |
//! | [`TOPIC_PHASE_LABEL`] `/phase/label` | `lwr.PhaseLabel` (`jsonschema`) | `json` |
//! | [`TOPIC_LIKELIHOODS`] `/classifier/likelihoods` | `lwr.PhaseLikelihoods` (`jsonschema`) | `json` |
//! | [`TOPIC_DECISION`] `/classifier/decision` | `lwr.PhaseDecision` (`jsonschema`) | `json` |
//! | [`TOPIC_CLASSIFIER_OUTPUT`] `/classifier/output` | `contactd_msgs/msg/ClassifierOutput` (`ros2msg`) | `cdr` |
//!
//! A decision may carry `unknown` and `novelty` (unknown contact: the sample is unlike every
//! trained phase); files written before them lack both keys. [`read_mcap`] counts decisions,
//! [`read_decisions`] decodes them.
//!
//! Times: `log_time` is the receive time (offline runs: `start_time_ns + t`), `publish_time` and
//! the header stamp are the sample time. The run's metadata is a Metadata record named `"run"`
//! ([`crate::RunMeta::to_flat`]); config, model and parameter files are attachments.
//!
//! Round trip: wrench and joint values are exact (`f64` bits); `t` is exact on the nanosecond
//! grid; the pose goes through a unit quaternion, exact to ~1e-15 for orthonormal rotations.

mod cdr;
mod reader;
mod rotate;
pub mod schemas;
mod writer;

pub use cdr::ClassifierOutputMsg;
pub use reader::{DecisionRecord, ReadReport, read_decisions, read_mcap, read_mcap_bytes};
pub use rotate::{FileTemplate, RecordingSet, Rotated, SPLIT_METADATA, SplitPolicy, utc_stamp};
pub use writer::{
    Attachment, Novelty, PriorMsg, SessionWriter, WriterOptions, partial_path, write_mcap,
    write_mcap_with,
};

/// Wrench samples (`geometry_msgs/msg/WrenchStamped`).
pub const TOPIC_WRENCH: &str = "/lwr/wrench";
/// Ground-truth phase labels (`lwr.PhaseLabel`).
pub const TOPIC_PHASE_LABEL: &str = "/phase/label";
/// Per-phase log-likelihoods and posteriors (`lwr.PhaseLikelihoods`).
pub const TOPIC_LIKELIHOODS: &str = "/classifier/likelihoods";
/// The classifier's decision (`lwr.PhaseDecision`).
pub const TOPIC_DECISION: &str = "/classifier/decision";
/// The classifier's whole output per sample in one CDR message
/// (`contactd_msgs/msg/ClassifierOutput`), the compact alternative to the two JSON topics above.
pub const TOPIC_CLASSIFIER_OUTPUT: &str = "/classifier/output";
/// The behaviour prior's expected wrench (issue 9; written with [`SessionWriter::write_json`]).
pub const TOPIC_PRIOR: &str = "/prior/expected";
/// Tool pose (`geometry_msgs/msg/PoseStamped`).
pub const TOPIC_POSE: &str = "/lwr/pose";
/// Joint positions (`sensor_msgs/msg/JointState`).
pub const TOPIC_JOINTS: &str = "/lwr/joints";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::sample_run;
    use crate::{RecordingError, Run};

    fn with_pose_and_joints(mut run: Run) -> Run {
        let n = run.len();
        run.pose = Some(
            (0..n)
                .map(|i| {
                    let a = i as f64 * 0.01;
                    [
                        a.cos(),
                        -a.sin(),
                        0.0,
                        0.5 + a,
                        a.sin(),
                        a.cos(),
                        0.0,
                        -0.2,
                        0.0,
                        0.0,
                        1.0,
                        0.3,
                    ]
                })
                .collect(),
        );
        run.joints = Some((0..n).map(|i| [i as f64 * 1e-3; 7]).collect());
        run
    }

    #[test]
    fn run_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let run = with_pose_and_joints(sample_run(3000));
        write_mcap(&run, &path).unwrap();
        assert!(!partial_path(&path).exists());
        let (back, report) = read_mcap(&path).unwrap();
        assert!(!report.truncated, "{report:?}");
        assert!(report.chunks_recovered >= 2, "{report:?}");
        assert_eq!(report.messages_by_topic[TOPIC_WRENCH], 3000);
        assert_eq!(report.messages_by_topic[TOPIC_PHASE_LABEL], 3000);
        assert_eq!(back.meta, run.meta);
        assert_eq!(back.t, run.t);
        assert_eq!(back.wrench, run.wrench);
        assert_eq!(back.phase, run.phase);
        assert_eq!(back.joints, run.joints);
        let (p, q) = (back.pose.unwrap(), run.pose.unwrap());
        for (a, b) in p.iter().zip(&q) {
            for k in 0..12 {
                assert!((a[k] - b[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn attachments_and_metadata_come_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let att = Attachment {
            name: "params.json".into(),
            media_type: "application/json".into(),
            data: b"{\"mu\":0.5}".to_vec(),
        };
        write_mcap_with(
            &sample_run(50),
            &path,
            &WriterOptions::default(),
            1_700_000_000_000_000_000,
            std::slice::from_ref(&att),
        )
        .unwrap();
        let (run, report) = read_mcap(&path).unwrap();
        assert_eq!(report.attachments, vec![att]);
        assert_eq!(report.metadata["run"]["material"], "shore30");
        // t is the sample time, not the receive time.
        assert_eq!(run.t[1], 0.01);
    }

    /// Truncating a finished file anywhere loses at most the chunk being cut, never panics, and
    /// the report says so.
    #[test]
    fn truncated_file_recovers_every_complete_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let run = sample_run(4000);
        let opts = WriterOptions {
            chunk_size: 16 * 1024,
            ..WriterOptions::default()
        };
        write_mcap_with(&run, &path, &opts, 0, &[]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let (_, full) = read_mcap_bytes(&bytes, &path).unwrap();
        let chunks = full.chunks_recovered;
        assert!(chunks >= 4, "{full:?}");
        let mut last = usize::MAX;
        let mut seen_partial = false;
        for frac in [0.97, 0.8, 0.6, 0.45, 0.3, 0.15] {
            let cut = (bytes.len() as f64 * frac) as usize;
            match read_mcap_bytes(&bytes[..cut], &path) {
                Ok((r, rep)) => {
                    assert!(rep.truncated, "cut at {cut}");
                    assert!(rep.chunks_recovered <= chunks);
                    let n = r.len();
                    assert!(n <= last, "shorter cut, fewer samples");
                    last = n;
                    // Recovered samples are a prefix of the run, bit for bit.
                    assert_eq!(&r.wrench[..], &run.wrench[..n]);
                    assert_eq!(&r.t[..], &run.t[..n]);
                    assert_eq!(r.phase.as_deref(), Some(&run.phase.as_ref().unwrap()[..n]));
                    seen_partial |= n < run.len();
                }
                Err(RecordingError::NoWrench { .. }) => last = 0,
                Err(e) => panic!("cut at {cut}: {e}"),
            }
        }
        assert!(seen_partial);
        // Cuts all over the file (including inside headers and records): never a panic, never a
        // non-truncated report.
        for cut in (0..bytes.len()).step_by(bytes.len() / 61).chain(0..64) {
            if let Ok((_, rep)) = read_mcap_bytes(&bytes[..cut], &path) {
                assert!(rep.truncated);
            }
        }
    }

    #[test]
    fn damaged_chunk_stops_reading_there() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.mcap");
        let opts = WriterOptions {
            chunk_size: 8 * 1024,
            ..WriterOptions::default()
        };
        write_mcap_with(&sample_run(3000), &path, &opts, 0, &[]).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xff;
        let (run, rep) = read_mcap_bytes(&bytes, &path).unwrap();
        assert!(rep.truncated);
        assert!(run.len() < 3000);
        assert!(rep.stop_reason.is_some());
    }

    #[test]
    fn session_writer_can_move_to_the_recorder_thread() {
        fn assert_send<T: Send>() {}
        assert_send::<SessionWriter>();
    }

    /// `unknown` and `novelty` reach the file when given and stay out when not (old readers and
    /// the schema accept both); `read_decisions` gives them back, with a non-finite novelty as
    /// `None` (JSON `null`).
    #[test]
    fn decisions_carry_novelty_when_given_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("decisions.mcap");
        let phases: Vec<String> = ["a", "b"].iter().map(|s| s.to_string()).collect();
        let opts = WriterOptions {
            phase_names: phases.clone(),
            ..WriterOptions::default()
        };
        let mut w = SessionWriter::create(&path, opts).unwrap();
        let t0 = 1_700_000_000_000_000_000u64;
        let nov = [
            None,
            Some(Novelty {
                unknown: false,
                novelty: -3.5,
            }),
            Some(Novelty {
                unknown: true,
                novelty: -80.25,
            }),
            Some(Novelty {
                unknown: true,
                novelty: f64::NEG_INFINITY,
            }),
        ];
        for (i, n) in nov.iter().enumerate() {
            let t = i as u64 * 10_000_000;
            w.write_wrench(t0 + t, t, &[0.0; 6]).unwrap();
            w.write_decision_with_novelty(t0 + t, t, 1, "b", 0, 0.75, 128 * i as u32, *n)
                .unwrap();
        }
        let path = w.finish().unwrap();
        let d = read_decisions(&path).unwrap();
        assert_eq!(d.len(), 4);
        assert_eq!((d[0].unknown, d[0].novelty), (None, None));
        assert_eq!((d[1].unknown, d[1].novelty), (Some(false), Some(-3.5)));
        assert_eq!((d[2].unknown, d[2].novelty), (Some(true), Some(-80.25)));
        assert_eq!((d[3].unknown, d[3].novelty), (Some(true), None));
        assert_eq!(d[2].stamp_ns, 20_000_000);
        assert_eq!(d[2].log_time_ns, t0 + 20_000_000);
        assert_eq!((d[2].phase_index, d[2].phase_filtered_index), (1, 0));
        assert_eq!((d[2].confidence, d[2].flags), (Some(0.75), 256));
        // read_mcap is unchanged by it: decisions are counted, not decoded.
        let (_, rep) = read_mcap(&path).unwrap();
        assert_eq!(rep.messages_by_topic[TOPIC_DECISION], 4);
    }

    #[test]
    fn not_mcap_is_an_error() {
        let p = std::path::Path::new("x.mcap");
        assert!(matches!(
            read_mcap_bytes(b"t,fx\n1,2\n", p),
            Err(RecordingError::NotMcap { .. })
        ));
        assert!(matches!(
            read_mcap_bytes(b"", p),
            Err(RecordingError::NotMcap { .. })
        ));
    }

    /// The recorder's crash story: after a flush, whatever happens next, the bytes on disk hold
    /// every message written before that flush.
    #[test]
    fn session_writer_crash_leaves_a_recoverable_partial_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("session.mcap");
        let phases: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
        let mut w = SessionWriter::create(&path, WriterOptions::default()).unwrap();
        let partial = partial_path(&path);
        assert!(partial.exists() && !path.exists());
        let t0 = 1_700_000_000_000_000_000u64;
        // 1 kHz for 1.2 s: the time-based flush fires at 0.5 s and 1.0 s of log time.
        for i in 0..1200u64 {
            let log = t0 + i * 1_000_000;
            w.write_wrench(log, i * 1_000_000, &[i as f64, 0.0, 1.0, 0.0, 0.0, 0.0])
                .unwrap();
            w.write_label(log, 1 + (i % 3) as u8).unwrap();
            if i % 10 == 0 {
                w.write_likelihoods(
                    log,
                    i * 1_000_000,
                    &phases,
                    &[-1.0, f64::NEG_INFINITY, -3.0],
                    &[0.7, 0.0, 0.3],
                    &[0.6, 0.1, 0.3],
                )
                .unwrap();
                w.write_decision(log, i * 1_000_000, 0, "a", 2, 0.7, 0)
                    .unwrap();
            }
        }
        w.flush().unwrap();
        for i in 1200..1300u64 {
            w.write_wrench(t0 + i * 1_000_000, i * 1_000_000, &[i as f64; 6])
                .unwrap();
        }
        // What a SIGKILL now would leave on disk.
        let snapshot = std::fs::read(&partial).unwrap();
        drop(w);
        assert!(
            partial.exists() && !path.exists(),
            "dropped writer is not renamed"
        );
        let (run, rep) = read_mcap_bytes(&snapshot, &partial).unwrap();
        assert!(rep.truncated);
        assert!(run.len() >= 1200 && run.len() <= 1300, "{}", run.len());
        assert_eq!(rep.messages_by_topic[TOPIC_LIKELIHOODS], 120);
        assert_eq!(rep.messages_by_topic[TOPIC_DECISION], 120);
        assert_eq!(run.wrench[1199][0], 1199.0);
        // The file left by the drop is readable too.
        let (run2, _) = read_mcap(&partial).unwrap();
        assert!(run2.len() >= run.len());
    }

    /// A second writer of the same output, live or after a crash, never touches the first one's
    /// temporary file (reliability finding 2).
    #[test]
    fn a_second_writer_of_the_same_output_is_refused_and_changes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("busy.mcap");
        let mut first = SessionWriter::create(&path, WriterOptions::default()).unwrap();
        first.write_wrench(5, 5, &[1.0; 6]).unwrap();
        first.flush().unwrap();
        let partial = partial_path(&path);
        let before = std::fs::read(&partial).unwrap();
        match SessionWriter::create(&path, WriterOptions::default()) {
            Err(RecordingError::PartialExists { partial: p, live }) => {
                assert_eq!(p, partial);
                assert!(live, "the first writer holds the lock");
            }
            other => panic!("expected PartialExists, got {other:?}"),
        }
        assert_eq!(std::fs::read(&partial).unwrap(), before);
        // One-shot writers go through the same door.
        assert!(matches!(
            write_mcap(&sample_run(3), &path),
            Err(RecordingError::PartialExists { live: true, .. })
        ));
        // The first writer is unaffected and finishes normally.
        first.write_wrench(6, 6, &[2.0; 6]).unwrap();
        assert_eq!(first.finish().unwrap(), path);
        assert_eq!(read_mcap(&path).unwrap().0.len(), 2);

        // A leftover of an interrupted writer (dropped here; a SIGKILL releases the lock the
        // same way) is kept, and the error says it is not live.
        let other = dir.path().join("crashed.mcap");
        let mut w = SessionWriter::create(&other, WriterOptions::default()).unwrap();
        w.write_wrench(5, 5, &[1.0; 6]).unwrap();
        drop(w);
        let leftover = std::fs::read(partial_path(&other)).unwrap();
        let err = SessionWriter::create(&other, WriterOptions::default()).unwrap_err();
        assert!(matches!(
            err,
            RecordingError::PartialExists { live: false, .. }
        ));
        assert!(err.to_string().contains("interrupted recording"), "{err}");
        assert_eq!(std::fs::read(partial_path(&other)).unwrap(), leftover);
    }

    #[test]
    fn session_writer_finish_renames_and_rejects_misuse() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        let mut w = SessionWriter::create(&path, WriterOptions::default()).unwrap();
        w.write_wrench(5, 5, &[0.0; 6]).unwrap();
        let phases = vec!["a".to_string()];
        assert!(
            w.write_likelihoods(5, 5, &phases, &[1.0, 2.0], &[1.0], &[1.0])
                .is_err()
        );
        assert!(w.write_json("/x", "lwr.X", "{}", 5, b"not json").is_err());
        w.write_json("/x", "lwr.X", "{\"type\":\"object\"}", 5, b"{\"a\":1}")
            .unwrap();
        assert!(
            w.write_json("/x", "lwr.Y", "{}", 6, b"{}").is_err(),
            "topic keeps its schema"
        );
        w.attach("model.json", "application/json", b"{}").unwrap();
        let done = w.finish().unwrap();
        assert_eq!(done, path);
        assert!(path.exists() && !partial_path(&path).exists());
        let (run, rep) = read_mcap(&path).unwrap();
        assert!(!rep.truncated);
        assert_eq!(run.len(), 1);
        assert_eq!(rep.messages_by_topic["/x"], 1);
        assert_eq!(rep.attachments[0].name, "model.json");
    }

    #[test]
    fn negative_or_colliding_times_are_rejected_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("n.mcap");
        let mut run = sample_run(5);
        for t in &mut run.t {
            *t -= 0.02;
        }
        assert!(write_mcap(&run, &path).is_err());
        let mut run = sample_run(5);
        run.t[1] = run.t[0] + 1e-12;
        assert!(write_mcap(&run, &path).is_err());
        assert!(!path.exists() && !partial_path(&path).exists());
    }
}
