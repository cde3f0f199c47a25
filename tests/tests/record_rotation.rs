//! Recordings that last (issue 21): the daemon's recorder thread (`RecordLoop`, as
//! `Daemon::start` runs it) fed classified samples of a bundled run at 1 kHz of receive time,
//! split by time and by size, with the cap on total size. Every file must be finished and
//! complete on its own: read back by our reader and by the PyPI `mcap` reader
//! (`tests/python/check_mcap.py`, CRCs on, every CDR and JSON message decoded and checked).
//!
//! No wall clock is involved: splits follow the samples' receive times, which the test sets.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use contactd_classifier::OnlineClassifier;
use contactd_daemon::config::RawConfig;
use contactd_daemon::record::{self, RecordLoop, RecordOutcome};
use contactd_daemon::telemetry::Telemetry;
use contactd_daemon::{ClassifiedSample, WrenchSample, rt};
use contactd_fri::wire::{FriQuality, FriState};
use contactd_recording::mcap::{SPLIT_METADATA, TOPIC_CLASSIFIER_OUTPUT, TOPIC_WRENCH, read_mcap};
use contactd_subscriber::protocol::flags;
use contactd_tests::{bundled_run, check_mcap, test_model, valid};

const T0: u64 = 1_767_225_600_000_000_000; // 2026-01-01T00:00:00Z

/// Records `n` samples of bundled run shore30/00 (looped) at 1 kHz of receive time from `t0` (UTC
/// ns) on with the
/// `[record]` keys of `record_toml` into `dir/s.mcap`. Sample 2500 carries a gap flag (an
/// event message). Returns the outcome and the truth label of every sample.
fn record(
    dir: &Path,
    record_toml: &str,
    n: u64,
    t0: u64,
) -> (RecordOutcome, Vec<u8>, Arc<Telemetry>) {
    let (model, model_path) = test_model();
    let mut raw = RawConfig::from_toml_str(&format!("[record]\n{record_toml}\n"), "test").unwrap();
    raw.record.path = Some(dir.join("s.mcap"));
    raw.classifier.model = Some(model_path.clone());
    let cfg = valid(raw);
    let phases = model.phases().to_vec();
    let run = bundled_run("shore30", 0);
    let truth = run.phase.clone().expect("a labelled run");
    let telemetry = Arc::new(Telemetry::new(rt::reject_names(), true, false));
    let (mut tx, rx) = rtrb::RingBuffer::<ClassifiedSample>::new(n as usize + 1);
    let set = record::create_recording(
        cfg.record().path.as_deref().unwrap(),
        &cfg,
        Some("{\"model\":true}"),
        None,
        &phases,
    )
    .unwrap();
    let mut classifier = OnlineClassifier::new(model);
    let mut labels = Vec::new();
    for i in 0..n {
        let k = (i as usize) % run.len();
        let w = run.wrench[k];
        let mut output = contactd_classifier::Output::default();
        classifier.step(&w, &mut output);
        let mut wrench = [0f32; 6];
        for (d, s) in wrench.iter_mut().zip(w) {
            *d = s as f32;
        }
        let f = if i == 2500 { flags::GAP_FILLED } else { 0 };
        labels.push(truth[k]);
        let sample = WrenchSample {
            fri_seq: i as u16,
            fri_timestamp: (i as f64 * 1e-3) as f32,
            recv_realtime_ns: t0 + i * 1_000_000,
            recv_mono_ns: i * 1_000_000,
            reply_mono_ns: i * 1_000_000 + 20_000,
            wrench,
            state: FriState::Cmd,
            quality: FriQuality::Perfect,
            truth_phase: i32::from(truth[k]),
            missing_before: 0,
            flags: f,
        };
        let c = ClassifiedSample {
            seq: i,
            sample,
            output,
            flags: f,
            prior: None,
            classified_mono_ns: 0,
        };
        assert!(tx.push(c).is_ok());
    }
    drop(tx); // the recorder drains the ring, then finishes
    let l = RecordLoop::new(rx, set, phases, cfg.record(), Arc::clone(&telemetry));
    (l.run(), labels, telemetry)
}

fn name(p: &Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

#[test]
fn split_by_time_gives_complete_files_named_by_start_time() {
    let dir = tempfile::tempdir().unwrap();
    let (out, labels, tel) = record(dir.path(), "split_every_s = 1", 5500, T0);
    assert_eq!(out.first_error, None);
    assert_eq!(out.samples, 5500);
    let names: Vec<String> = out.files.iter().map(|p| name(p)).collect();
    assert_eq!(names.len(), 6, "{names:?}");
    // The first file is named when the daemon opened it (the host's clock, now); the others
    // at the receive time of their first sample, one second apart.
    for (i, n) in names.iter().enumerate().skip(1) {
        assert_eq!(n, &format!("s_20260101T00000{i}.000Z_{i}.mcap"));
    }
    assert!(names[0].starts_with("s_") && names[0].ends_with("_0.mcap"));
    assert_eq!(out.path.as_deref(), out.files.last().map(PathBuf::as_path));
    assert_eq!(tel.snapshot().recorder.files_split, 5);
    assert!(!dir.path().join("s.mcap").exists());

    // Our reader: every file complete, every sample once, and the truth labels (written on
    // change) come back per sample exactly as they went in.
    let mut wrench = 0;
    let mut back_labels = Vec::new();
    for (i, f) in out.files.iter().enumerate() {
        let (run, rep) = read_mcap(f).unwrap();
        assert!(!rep.truncated, "{}: {rep:?}", f.display());
        let n = rep.messages_by_topic[TOPIC_WRENCH];
        assert_eq!(n, if i < 5 { 1000 } else { 500 }, "{}", f.display());
        assert_eq!(rep.messages_by_topic[TOPIC_CLASSIFIER_OUTPUT], n);
        // Each file carries the template: config and model attached.
        let att: Vec<&str> = rep.attachments.iter().map(|a| a.name.as_str()).collect();
        assert_eq!(att, ["contactd.toml", "model.json"], "{}", f.display());
        wrench += n;
        back_labels.extend(run.phase.expect("labels in every file"));
    }
    assert_eq!(wrench, 5500);
    assert_eq!(back_labels, labels);

    // The PyPI reader, file by file; the split metadata chains each file to the one before.
    let mut spec = serde_json::json!({"files": {}});
    for (i, f) in out.files.iter().enumerate() {
        let n = if i < 5 { 1000 } else { 500 };
        let prev = if i == 0 {
            String::new()
        } else {
            names[i - 1].clone()
        };
        spec["files"][name(f)] = serde_json::json!({
            "topics": {"/lwr/wrench": n, "/classifier/output": n,
                       "/classifier/likelihoods": null, "/classifier/decision": null},
            "min_topics": {"/phase/label": 1},
            "metadata": {SPLIT_METADATA: {"index": i.to_string(), "previous": prev},
                         "contactd_session": {"classifier_encoding": "cdr"}},
            "attachments": ["contactd.toml", "model.json"]
        });
    }
    spec["files"][&names[2]]["topics"]["/contactd/events"] = serde_json::json!(1);
    let paths: Vec<&Path> = out.files.iter().map(PathBuf::as_path).collect();
    let stdout = check_mcap(&paths, &spec);
    assert_eq!(stdout.matches("OK ").count(), 6, "{stdout}");
}

#[test]
fn split_by_size_with_a_cap_removes_the_oldest_files_first() {
    let dir = tempfile::tempdir().unwrap();
    // A file of another name in the same folder is never touched by the cap.
    let other = dir.path().join("s_keep.mcap");
    std::fs::write(&other, vec![0u8; 200_000]).unwrap();
    // Receive times from now on: the first file is named by the host's clock when it opens and
    // the cap removes in name order, so the samples' times must not precede it (in the daemon
    // both are the same CLOCK_REALTIME).
    let now = contactd_daemon::clock::realtime_ns() + 1_000_000_000;
    let (out, _, tel) = record(
        dir.path(),
        "split_bytes = 65536\nmax_total_bytes = 262144",
        20_000,
        now,
    );
    assert_eq!(out.first_error, None);
    let snap = tel.snapshot();
    assert!(out.files.len() >= 6, "{:?}", out.files);
    assert!(out.removed >= 2, "{out:?}");
    assert_eq!(snap.recorder.files_removed, out.removed);
    // Oldest first: exactly the first `removed` files are gone.
    let gone = out.removed as usize;
    for (i, f) in out.files.iter().enumerate() {
        assert_eq!(f.exists(), i >= gone, "{} (removed {gone})", f.display());
    }
    assert!(other.exists());
    let kept: Vec<&Path> = out.files[gone..].iter().map(PathBuf::as_path).collect();
    let mut total = 0;
    for f in &kept {
        let len = std::fs::metadata(f).unwrap().len();
        // A file ends at the first size check past the limit (every 64 samples) plus the
        // finishing summary: a little over 64 KiB, never double.
        assert!(len < 2 * 65_536, "{}: {len} bytes", f.display());
        total += len;
        let (_, rep) = read_mcap(f).unwrap();
        assert!(!rep.truncated, "{}: {rep:?}", f.display());
    }
    // The cap held when the last file was opened; that file has grown by at most one split.
    assert!(total <= 262_144 + 2 * 65_536, "{total}");
    let stdout = check_mcap(
        &kept,
        &serde_json::json!({"min_topics": {"/lwr/wrench": 1, "/phase/label": 1}}),
    );
    assert_eq!(stdout.matches("OK ").count(), kept.len(), "{stdout}");
}

#[test]
fn json_encoding_keeps_the_earlier_layout() {
    let dir = tempfile::tempdir().unwrap();
    let (out, _, _) = record(dir.path(), "classifier_encoding = \"json\"", 1500, T0);
    assert_eq!(out.files, vec![dir.path().join("s.mcap")]);
    let spec = serde_json::json!({
        "topics": {"/lwr/wrench": 1500, "/phase/label": 1500, "/classifier/likelihoods": 1500,
                   "/classifier/decision": 1500, "/classifier/output": null},
        "metadata": {"contactd_session": {"classifier_encoding": "json"}}
    });
    check_mcap(&[out.files[0].as_path()], &spec);
}
