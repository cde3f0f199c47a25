//! Emulator → daemon → subscriber over 127.0.0.1, the whole pipeline for real.
//!
//! Runs are the first 20 s of a bundled held-out run (100 Hz, 2000 samples) replayed 5× faster
//! than real time. These tests check correctness, not timing: the emulator uses the
//! `naive_sleep` schedule (it never skips a tick when the machine is busy, so datagram k always
//! carries sample k) and stays in MON. The controller's timing judgement (PERFECT, friStart,
//! in-time answers) is `krc_judgement.rs`, alone in its binary so nothing competes with it.

use std::collections::BTreeSet;

use contactd_classifier::classify_run;
use contactd_daemon::sample::flags;
use contactd_recording::mcap::{
    TOPIC_CLASSIFIER_OUTPUT, TOPIC_DECISION, TOPIC_LIKELIHOODS, TOPIC_WRENCH, read_mcap,
};
use contactd_tests::*;

const N: usize = 2000;

fn measurements(
    samples: &[contactd_subscriber::SampleRepr],
) -> Vec<&contactd_subscriber::SampleRepr> {
    samples
        .iter()
        .filter(|s| s.flags & flags::CONTROLLER_LOST == 0)
        .collect()
}

#[test]
fn live_decisions_equal_offline_classification_and_the_recording_reads_back() {
    let (model, model_path) = test_model();
    let run = first_samples(&bundled_run("shore30", 5), N);
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("session.mcap");
    let mut raw = loopback_raw(Some(model_path), Some(&rec));
    ride_out_host_stalls(&mut raw);
    let s = run_session(valid(raw), mon_replay(5.0), run.clone());

    // The controller's view: every measurement answered, every reply well-formed and mirrored
    // (timing is judged in krc_judgement.rs).
    let r = &s.report;
    // If this fails, the daemon's own counters and the host stalls say whether a measurement
    // never reached it (see `ride_out_host_stalls`).
    let why = format!(
        "{}\ndaemon: {:?}\n{:?}\nreply latency ns {:?}\nhost stalls: {:?}",
        r.summary(),
        s.summary.snapshot.fri,
        s.summary.snapshot.sequence,
        s.summary.snapshot.latency_ns.reply,
        s.stalls
    );
    assert!(r.sent as usize >= N, "{why}");
    assert_eq!(r.answered, r.sent, "{why}");
    let v = &r.violations;
    assert_eq!(v.total() - v.late_reply, 0, "{v:?}");
    assert!(r.run.reached_end);

    // The daemon's view: the counters add up exactly.
    let snap = &s.summary.snapshot;
    let fri = &snap.fri;
    assert_eq!(fri.datagrams, r.sent);
    assert_eq!(fri.accepted, r.sent);
    assert_eq!(fri.replied, r.sent);
    assert_eq!(fri.rejected, 0);
    assert_eq!(snap.sequence.gaps, 0);
    assert_eq!(snap.sequence.duplicates, 0);
    assert_eq!(snap.sequence.restarts, 0);
    assert_eq!(snap.fallbacks_to_mon, 0);
    // friClose at the end: the controller goes silent and the watchdog reports it.
    assert_eq!(snap.controller_lost, 1);
    assert_eq!(snap.rings.fri_to_classifier_drops, 0);
    assert_eq!(snap.rings.to_publisher_drops, 0);
    assert!(s.summary.failures.is_empty());
    assert_eq!(s.summary.snapshot.latency_ns.reply.count, r.sent);

    // The subscriber's view: every measurement published once, in order, then the lost marker.
    let meas = measurements(&s.samples);
    assert_eq!(meas.len() as u64, r.sent);
    let seqs: Vec<u64> = s.samples.iter().map(|x| x.seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "daemon seq is contiguous"
    );
    let last = s.samples.last().unwrap();
    assert!(
        last.flags & flags::CONTROLLER_LOST != 0,
        "the stream ends with the lost marker"
    );

    // Live decisions == offline classification of the same run (as the wire rounds it),
    // aligned by FRI seq (datagram k carries sample k), checked against the truth slot too.
    let offline = classify_run(model, &as_on_wire(&run));
    let truth = run.phase.as_ref().unwrap();
    let first = meas[0].fri_seq;
    let mut compared = BTreeSet::new();
    for m in &meas {
        let k = replay_index(m, first);
        if k >= N {
            assert_eq!(m.truth_phase, 0, "after the run the truth slot is empty");
            continue;
        }
        assert_eq!(m.truth_phase, i32::from(truth[k]), "truth of sample {k}");
        let o = &offline[k];
        assert!(m.valid && o.valid, "sample {k}");
        assert_eq!(m.decision, o.decision, "raw decision of sample {k}");
        assert_eq!(
            m.decision_filtered, o.decision_filtered,
            "filtered decision of sample {k}"
        );
        for p in 0..usize::from(o.n_phases) {
            assert_eq!(
                m.log_likelihood[p], o.log_likelihood[p],
                "log-lik {p} of sample {k}"
            );
            assert_eq!(m.posterior_filtered[p], o.posterior_filtered[p]);
        }
        assert_eq!(
            m.flags & (flags::GAP_FILLED | flags::NO_MODEL | flags::INVALID_WRENCH),
            0
        );
        compared.insert(k);
    }
    assert_eq!(compared.len(), N, "every sample of the run was compared");

    // The recording reads back with the right counts.
    let path = s.summary.recording.as_ref().expect("recording finished");
    assert_eq!(path, &rec);
    assert!(!contactd_recording::mcap::partial_path(&rec).exists());
    let (back, report) = read_mcap(path).unwrap();
    assert!(!report.truncated);
    let n = r.sent;
    assert_eq!(report.messages_by_topic[TOPIC_WRENCH], n);
    // The default record.classifier_encoding: one CDR output per sample, no JSON channels.
    assert_eq!(report.messages_by_topic[TOPIC_CLASSIFIER_OUTPUT], n);
    assert!(!report.messages_by_topic.contains_key(TOPIC_DECISION));
    assert!(!report.messages_by_topic.contains_key(TOPIC_LIKELIHOODS));
    // The lost marker at the end (friClose).
    assert_eq!(report.messages_by_topic["/contactd/events"], 1);
    assert_eq!(back.len() as u64, n);
    let wire = as_on_wire(&run);
    for k in 0..N {
        assert_eq!(back.wrench[k], wire.wrench[k], "recorded wrench {k}");
    }
    let labels = back.phase.as_ref().expect("labels recorded");
    assert_eq!(&labels[..N], &truth[..]);
    assert!(report.attachments.iter().any(|a| a.name == "model.json"));
    assert!(report.metadata.contains_key("contactd_session"));
}

#[test]
fn without_a_model_it_still_answers_publishes_and_records() {
    let run = first_samples(&bundled_run("shore6", 5), 500);
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("nomodel.mcap");
    let mut raw = loopback_raw(None, Some(&rec));
    ride_out_host_stalls(&mut raw);
    let s = run_session(valid(raw), mon_replay(10.0), run);
    let r = &s.report;
    assert_eq!(r.answered, r.sent, "{}", r.summary());
    assert_eq!(r.violations.total() - r.violations.late_reply, 0);
    let meas = measurements(&s.samples);
    assert_eq!(meas.len() as u64, r.sent);
    assert!(
        meas.iter()
            .all(|m| !m.valid && m.flags & flags::NO_MODEL != 0)
    );
    let (_, report) = read_mcap(s.summary.recording.as_ref().unwrap()).unwrap();
    assert_eq!(report.messages_by_topic[TOPIC_WRENCH], r.sent);
    assert!(
        !report
            .messages_by_topic
            .contains_key(TOPIC_CLASSIFIER_OUTPUT)
    );
    assert!(!report.messages_by_topic.contains_key(TOPIC_DECISION));
    assert!(!s.summary.snapshot.classifier.model_loaded);
}

/// The recording attaches the configuration the session really ran with: the file's keys, the
/// defaults and the command-line overrides (`--model`, `--record`), validated, every key
/// explicit; read back, it validates to the same `Config`. (It used to attach the file's text
/// from before the overrides, so a recording made with `--model` did not name its model.)
#[test]
fn the_recording_attaches_the_effective_config_after_command_line_overrides() {
    let (_, model_path) = test_model();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("contactd.toml");
    std::fs::write(
        &file,
        "[fri]\nlisten = \"127.0.0.1:0\"\nwatchdog_cycles = 5\n[publish]\nlisten = \"127.0.0.1:0\"\n[telemetry]\nstatus_interval_s = 0\n",
    )
    .unwrap();
    let rec = dir.path().join("effective.mcap");
    let args = contactd::cli::run::Args {
        config: Some(file),
        fri_listen: None,
        publish_listen: None,
        model: Some(model_path.clone()),
        prior: None,
        prior_material: None,
        record: Some(rec.clone()),
    };
    let cfg = contactd::cli::run::load_config(&args).unwrap();
    let s = run_session(
        cfg.clone(),
        mon_replay(10.0),
        first_samples(&bundled_run("shore30", 5), 50),
    );
    assert!(s.summary.failures.is_empty(), "{:?}", s.summary.failures);
    let (_, report) = read_mcap(&rec).unwrap();
    let att = report
        .attachments
        .iter()
        .find(|a| a.name == "contactd.toml")
        .expect("the config is attached");
    let text = std::str::from_utf8(&att.data).unwrap();
    let back = contactd_daemon::config::Config::from_toml_str(text, "attached").unwrap();
    assert_eq!(back, cfg, "the attachment is the effective config:\n{text}");
    assert_eq!(
        back.classifier().model.as_deref(),
        Some(model_path.as_path())
    );
    assert_eq!(back.record().path.as_deref(), Some(rec.as_path()));
    assert_eq!(
        back.fri().watchdog_cycles,
        5,
        "the file's own keys are kept"
    );
}
