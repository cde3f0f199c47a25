//! `contactd demo` end to end, in process: a short held-out run replayed 10× faster with a
//! model and the bundled behaviour prior, recorded; the demo must finish cleanly and leave a
//! complete recording (with `/prior/expected` for every sample the prior predicted).

use contactd::cli::demo::{Args, run, run_demo};
use contactd_recording::mcap::{TOPIC_CLASSIFIER_OUTPUT, TOPIC_PRIOR, TOPIC_WRENCH, read_mcap};
use contactd_tests::*;

#[test]
fn demo_replays_classifies_records_and_summarises() {
    let (_, model) = test_model();
    let dir = tempfile::tempdir().unwrap();
    let run_path = dir.path().join("short.mcap");
    // 16 s: contact (and so the prior's output) starts at about 13 s of this run.
    let short = first_samples(&bundled_run("shore30", 5), 1600);
    contactd_recording::save_run(&short, &run_path).unwrap();
    let rec = dir.path().join("demo.mcap");
    let out = run_demo(Args {
        material: "shore30".into(),
        run: Some(run_path),
        model: Some(model.clone()),
        prior: None,
        no_prior: false,
        prior_material: None,
        rate: 10.0,
        record: rec.clone(),
        quiet: true,
        foxglove: false,
        foxglove_listen: "127.0.0.1:8765".parse().unwrap(),
        // `--zenoh` on an ephemeral loopback port: the demo runs the same with the bridge on.
        zenoh: Some("tcp/127.0.0.1:0".into()),
    })
    .expect("demo");
    assert!(out.foxglove.is_none());
    // Timing is judged in krc_judgement.rs; on a busy machine the emulator may skip ticks or
    // the kernel drop a datagram, so the counts are checked against what the daemon accepted.
    assert!(out.sent > 0 && out.accepted > 0 && out.accepted <= out.sent);
    // Every measurement plus the final lost marker, and one more marker per host stall that
    // outlasted the watchdog (this VM's host takes a vCPU away for up to ~100 ms at times).
    assert!(out.lost_markers >= 1, "the final lost marker");
    assert_eq!(
        out.received,
        out.accepted + out.lost_markers,
        "every measurement plus the lost markers"
    );
    assert!(out.csr.0.is_finite() && out.csr.1.is_finite());
    let (path, recorded) = out.recording.expect("recording");
    assert_eq!(path, rec);
    assert_eq!(recorded, out.accepted);
    let (back, report) = read_mcap(&rec).unwrap();
    assert!(!report.truncated);
    assert_eq!(back.len() as u64, out.accepted);
    assert_eq!(report.messages_by_topic[TOPIC_WRENCH], out.accepted);
    assert_eq!(
        report.messages_by_topic[TOPIC_CLASSIFIER_OUTPUT],
        out.accepted
    );
    // The bundled prior is on by default.
    assert!(
        out.prior
            .as_ref()
            .is_some_and(|p| p.ends_with("config/models/prior.json")),
        "{:?}",
        out.prior
    );
    assert!(out.prior_valid > 100, "{} prior outputs", out.prior_valid);
    assert!(out.prior_deviation_median.is_finite());
    assert_eq!(report.messages_by_topic[TOPIC_PRIOR], out.prior_valid);
}

#[test]
fn demo_refuses_a_bad_rate_and_a_missing_run() {
    let dir = tempfile::tempdir().unwrap();
    let args = |rate: f64, run: Option<std::path::PathBuf>| Args {
        material: "shore30".into(),
        run,
        model: Some(dir.path().join("m.json")),
        prior: None,
        no_prior: true,
        prior_material: None,
        rate,
        record: dir.path().join("x.mcap"),
        quiet: true,
        foxglove: false,
        foxglove_listen: "127.0.0.1:8765".parse().unwrap(),
        zenoh: None,
    };
    let e = run(args(0.0, None)).unwrap_err().to_string();
    assert!(e.contains("--rate"), "{e}");
    let e = format!(
        "{:#}",
        run(args(1.0, Some(dir.path().join("none.mcap")))).unwrap_err()
    );
    assert!(e.contains("none.mcap"), "{e}");
    assert!(!dir.path().join("x.mcap").exists());
}
