//! Fault soak (issue 8, item 2): the emulator at 1 kHz with combined faults — 10 % loss, 1 %
//! duplicates, 1 % reordering, 2 % corrupted, 1 % truncated, 2 ms jitter, 1 % foreign-source
//! copies from 127.0.0.2 — against the real daemon (model loaded, publishing, recording).
//!
//! The daemon never fails, answers every measurement it accepts, rejects every invalid one, and
//! its counters equal the injected counts exactly; the classifier keeps classifying across
//! gaps and marks them (`GAP_FILLED`), and the recording holds every accepted measurement.
//!
//! `soak_short` (5 000 cycles, ~6 s) runs in the normal suite; `soak_100k` (100 000 cycles,
//! ~100 s) is `#[ignore]`d and run by `scripts/soak.sh`.

use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use contactd_daemon::Daemon;
use contactd_emulator::config::{AtEnd, LevelThresholds, QualityThresholds};
use contactd_emulator::{Emulator, EmulatorConfig, QualityLevel, ScriptStep};
use contactd_fri::wire::RejectReason;
use contactd_subscriber::protocol::flags;
use contactd_tests::{bundled_run, collect_until, loopback_raw, subscribe, test_model, valid};

/// The fault mix of issue 8, as the emulator's `--faults` spec.
const FAULTS: &str =
    "loss=0.10,dup=0.01,reorder=0.01,corrupt=0.02,truncate=0.01,jitter_ms=2,foreign=0.01";

/// Quality thresholds loose enough that the injected faults do not make the KRC fall back to
/// MON (the thresholds themselves are the emulator's tests' business). Uniform 0..2 ms jitter
/// at a 1 ms period delays about half the measurements past the next send, so their replies
/// are judged late: with the 14 % of fates that lose a measurement, only ~40 % are answered in
/// time — a real KRC would rate such a link BAD. The soak is about the daemon's accounting, so
/// the KRC is told to accept that.
fn tolerant() -> QualityThresholds {
    let l = |a, lat, jit| LevelThresholds {
        min_answer_rate: a,
        max_latency_periods: lat,
        max_jitter_periods: jit,
    };
    QualityThresholds {
        perfect: l(0.25, 4.0, 4.0),
        ok: l(0.15, 5.0, 5.0),
        bad: l(0.05, 8.0, 8.0),
        ..QualityThresholds::default()
    }
}

fn soak(cycles: u64, seed: u64) {
    let started = Instant::now();
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = dir.path().join("soak.mcap");
    let mut raw = loopback_raw(Some(&test_model().1), Some(&rec));
    raw.fri.allow = Some(vec!["127.0.0.1".to_owned()]);
    // Room for scheduling hiccups on a loaded machine: a kernel drop would break the exact
    // accounting below (the kernel caps this at net.core.rmem_max).
    raw.fri.recv_buffer_bytes = Some(1 << 20);
    let handle = Daemon::start(valid(raw)).expect("starting the daemon");
    let mut sub = subscribe(&handle);

    let mut emu = EmulatorConfig {
        period_ms: 1,
        quality: tolerant(),
        start_min_quality: QualityLevel::Ok,
        at_end: AtEnd::Loop,
        script: vec![
            ScriptStep::FriOpen { seq: None },
            ScriptStep::WaitQuality {
                level: QualityLevel::Ok,
                // Generous: on a loaded machine the window of 100 packets takes a while to
                // settle under 2 ms of injected jitter.
                timeout_s: Some(10.0),
            },
            ScriptStep::FriStart { safety: 1.0 },
            ScriptStep::Wait {
                seconds: cycles as f64 / 1000.0,
            },
            ScriptStep::FriStop,
            ScriptStep::Wait { seconds: 0.05 },
            ScriptStep::FriClose,
        ],
        ..EmulatorConfig::default()
    };
    emu.faults
        .apply_spec(&format!("seed={seed},{FAULTS}"))
        .expect("fault spec");
    let emulator = Emulator::new(emu, bundled_run("shore30", 0)).expect("emulator");
    let budget = Duration::from_secs(cycles / 1000 + 60);
    let em = emulator
        .spawn(handle.fri_addr(), budget)
        .expect("spawning the emulator");
    let samples = collect_until(&mut sub, Duration::from_millis(300), || em.is_finished());
    let report = em.join().expect("emulator run");
    let _ = sub.close();
    assert!(!handle.is_failed(), "a daemon thread died");
    let t = handle.telemetry().clone();
    let summary = handle.shutdown();
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);

    let f = report.faults;
    let fri = &t.fri;
    let pipe = &t.pipe;
    let g = |a: &std::sync::atomic::AtomicU64| a.load(Relaxed);
    let reason = |r: RejectReason| -> u64 {
        t.rejected_by_reason()
            .into_iter()
            .find(|(n, _)| *n == r.as_str())
            .map_or(0, |(_, v)| v)
    };
    eprintln!(
        "soak {cycles} cycles, seed {seed}: {:.1} s; sent {}, overruns {}; faults {f:?}; daemon {}",
        started.elapsed().as_secs_f64(),
        report.sent,
        report.overruns,
        serde_json::to_string(&summary.snapshot).unwrap_or_default()
    );
    assert!(report.script.completed, "{:?}", report.script);
    assert!(report.entered_cmd(), "the KRC never reached CMD");
    // Ticks of the 1 kHz grid the emulator could not keep on a loaded machine are skipped and
    // counted; together with what it sent they cover the whole soak.
    assert!(
        report.sent + report.overruns >= cycles,
        "sent {} + overruns {} of {cycles}",
        report.sent,
        report.overruns
    );
    // Every kind of fault really happened.
    assert!(
        f.dropped > 0
            && f.duplicated > 0
            && f.reordered > 0
            && f.corrupted() > 0
            && f.truncated > 0
            && f.foreign > 0
            && f.delayed > 0,
        "{f:?}"
    );

    // Nothing lost between the wire and the daemon: every delivered datagram was seen.
    assert_eq!(
        g(&fri.datagrams),
        f.delivered,
        "datagrams seen vs delivered"
    );
    assert_eq!(g(&fri.recv_errors), 0);
    // Foreign copies dropped unanswered and counted; never answered (the KRC saw no reply).
    assert_eq!(g(&fri.foreign), f.foreign);
    assert_eq!(report.foreign_answered, 0);
    // Every invalid datagram rejected, by its exact reason.
    assert_eq!(reason(RejectReason::TooShort), f.truncated);
    assert_eq!(reason(RejectReason::PacketSize), f.corrupted_packet_size);
    assert_eq!(reason(RejectReason::State), f.corrupted_state);
    assert_eq!(reason(RejectReason::Quality), f.corrupted_quality);
    assert_eq!(reason(RejectReason::NonFinite), f.corrupted_nan);
    assert_eq!(reason(RejectReason::DatagramId), f.wrong_id);
    assert_eq!(g(&fri.rejected), f.expected_rejections());
    // Sequence accounting.
    assert_eq!(g(&fri.session.duplicates), f.duplicated);
    assert_eq!(g(&fri.session.reordered), f.reordered);
    assert_eq!(
        g(&fri.session.restarts),
        0,
        "a fault was mistaken for a controller restart"
    );
    // Each lost, rejected or held-back datagram leaves exactly one missing counter, except a
    // fault on the very first or last datagrams (no neighbour on that side to reveal the gap).
    let expected_missing = f.dropped + f.expected_rejections() + f.reordered;
    let missing = g(&fri.session.missing);
    assert!(
        missing <= expected_missing && expected_missing - missing <= 2,
        "missing {missing}, injected {expected_missing}"
    );
    // Every datagram is exactly one of: foreign, rejected, duplicate, late, or fresh.
    let fresh = g(&fri.session.accepted);
    assert_eq!(
        g(&fri.datagrams),
        g(&fri.foreign)
            + g(&fri.rejected)
            + g(&fri.session.duplicates)
            + g(&fri.session.reordered)
            + fresh
    );
    // Every fresh measurement answered, once; the KRC received every answer.
    assert_eq!(g(&fri.replied), fresh);
    assert_eq!(g(&fri.reply_errors), 0);
    assert_eq!(report.answered, fresh, "answers the KRC matched");
    // Late replies are timing on a shared machine; any other violation is a wrong answer.
    let v = &report.violations;
    assert_eq!(v.total() - v.late_reply, 0, "{v:?}");

    // The pipeline: one classified sample per fresh measurement and per lost-controller marker,
    // a gap fill for every gap, nothing dropped on the rings, every measurement recorded.
    assert_eq!(g(&fri.ring_drops), 0);
    assert_eq!(g(&pipe.publish_ring_drops), 0);
    assert_eq!(g(&pipe.record_ring_drops), 0);
    assert_eq!(g(&pipe.classified), fresh + g(&fri.session.lost));
    assert_eq!(g(&pipe.gap_filled), g(&fri.session.gaps));
    assert_eq!(
        g(&pipe.invalid_wrench),
        0,
        "NaN wrenches must be rejected by the parser"
    );
    let recording = summary.recording.expect("a finished recording");
    let (_, rr) = contactd_recording::mcap::read_mcap(&recording).expect("reading the recording");
    assert!(!rr.truncated);
    assert_eq!(
        rr.messages_by_topic.get("/lwr/wrench").copied(),
        Some(fresh)
    );

    // What subscribers saw: the stream goes on across gaps, classified, and marked.
    let published = samples.len() as u64;
    assert!(
        published * 100 >= g(&pipe.classified) * 95,
        "subscriber got {published} of {}",
        g(&pipe.classified)
    );
    assert!(
        samples.windows(2).all(|w| w[1].seq > w[0].seq),
        "daemon seq not increasing"
    );
    let filled: Vec<_> = samples
        .iter()
        .filter(|s| s.flags & flags::GAP_FILLED != 0)
        .collect();
    assert!(
        filled.len() as u64 * 100 >= g(&fri.session.gaps) * 90,
        "gap marks missing"
    );
    assert!(
        filled.iter().all(|s| s.missing_before > 0 && s.valid),
        "gap fill not classified"
    );
    let measured: Vec<_> = samples
        .iter()
        .filter(|s| s.flags & flags::CONTROLLER_LOST == 0)
        .collect();
    assert!(
        measured.iter().all(|s| s.valid),
        "a measurement was not classified"
    );
    assert!(measured.iter().all(|s| s.flags & flags::NO_MODEL == 0));
}

#[test]
fn soak_short_5k_cycles_1khz_combined_faults() {
    soak(5_000, 8);
}

/// ~100 s of wall time: `scripts/soak.sh` (or `cargo test -p contactd-tests --test
/// reliability_soak -- --ignored`).
#[test]
#[ignore = "100 s soak; run by scripts/soak.sh"]
fn soak_100k_cycles_1khz_combined_faults() {
    let seed = std::env::var("SOAK_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2026);
    let cycles = std::env::var("SOAK_CYCLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    soak(cycles, seed);
}
