//! The flight recorder (issue 21) end to end: the emulator's faults fire their triggers, the dump
//! holds the records before and after them and agrees with the emulator's own report, a stalled
//! FRI thread is seen as a late cycle, and a failing or full dump directory or a slow flight
//! recorder loses dumps (counted), never FRI answers.
//!
//! The dump is also read by the PyPI `mcap` reader (`tests/python/check_mcap.py`).
//!
//! No test asserts a latency: every wait is bounded and generous.
#![allow(clippy::disallowed_methods)]

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use contactd_daemon::Daemon;
use contactd_daemon::blackbox::{BlackboxLoop, CycleMsg, CycleTap, Dump, read_dump};
use contactd_daemon::clock::SystemClock;
use contactd_daemon::config::RawBlackbox;
use contactd_daemon::rt::{RtLoop, RtParts, reject_names};
use contactd_daemon::telemetry::{LATENCY_RING, Telemetry, latency_exchange};
use contactd_emulator::{Emulator, FaultConfig};
use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::socket::{FriSocket, SocketOptions};
use contactd_tests::*;

fn bb(dir: &Path) -> RawBlackbox {
    RawBlackbox {
        dir: Some(dir.to_path_buf()),
        ..RawBlackbox::default()
    }
}

fn fresh(c: &CycleMsg) -> bool {
    matches!(c.outcome.as_str(), "first" | "next" | "gap" | "restart")
}

fn outcomes(d: &Dump) -> BTreeMap<String, u64> {
    let mut m = BTreeMap::new();
    for c in &d.cycles {
        *m.entry(c.outcome.clone()).or_insert(0) += 1;
    }
    m
}

/// Losses, corruption, foreign datagrams and jitter over a whole emulator session (friOpen,
/// friStart, replay, friStop = CMD → MON, friClose = lost). One dump holds it all (history and
/// post longer than the run, one dump by the rate limit, written at shutdown), so every record
/// can be checked against what the emulator says it sent.
#[test]
fn emulator_faults_fire_their_triggers_and_the_dump_matches_the_emulator() {
    let dir = tempfile::tempdir().unwrap();
    let mut raw = loopback_raw(None, None);
    raw.blackbox = RawBlackbox {
        history_s: Some(60.0),
        post_s: Some(60.0),
        min_interval_s: Some(3600.0),
        ..bb(dir.path())
    };
    let mut emu = emulator_config(10, 1.0);
    emu.faults = FaultConfig {
        seed: 21,
        loss: 0.02,
        corrupt: 0.01,
        foreign: 0.01,
        jitter_ms: 0.3,
        ..FaultConfig::default()
    };
    let s = run_session(
        valid(raw),
        emu,
        first_samples(&bundled_run("shore30", 5), 500),
    );
    let r = &s.report;
    let snap = &s.summary.snapshot;
    eprintln!("{}\nblackbox: {:?}", r.summary(), snap.blackbox);
    assert_eq!(s.summary.blackbox_dumps.len(), 1, "{:?}", snap.blackbox);
    let d = read_dump(&s.summary.blackbox_dumps[0]).unwrap();
    let kinds: Vec<&str> = d.triggers.iter().map(|t| t.kind.as_str()).collect();
    eprintln!("triggers: {kinds:?}");
    for k in ["gap", "rejected", "other_source", "fallback", "lost"] {
        assert!(kinds.contains(&k), "trigger {k} missing from {kinds:?}");
    }
    assert!(d.triggers[0].first);
    assert_eq!(snap.blackbox.dumps_written, 1);
    assert_eq!(snap.blackbox.ring_drops, 0);

    // Field by field against the emulator's report.
    let f = &r.faults;
    let o = outcomes(&d);
    let n_fresh: u64 = d.cycles.iter().filter(|c| fresh(c)).count() as u64;
    let rejected = o.get("rejected").copied().unwrap_or(0);
    assert_eq!(rejected, f.expected_rejections(), "rejected datagrams");
    assert_eq!(o.get("other_source").copied().unwrap_or(0), f.foreign);
    assert_eq!(n_fresh, r.sent - f.dropped - f.expected_rejections());
    // friClose (a host stall longer than 3 periods may add more: each is a lost marker).
    assert_eq!(o.get("lost").copied().unwrap_or(0), snap.controller_lost);
    assert!(snap.controller_lost >= 1);
    // Every fresh measurement was answered, and the emulator matched every reply.
    assert!(
        d.cycles
            .iter()
            .filter(|c| fresh(c))
            .all(|c| c.reply_latency_ns.is_some())
    );
    assert_eq!(r.answered, n_fresh);
    // The counter: each fresh seq is the previous one + 1 + what the gap says was missing, and
    // the missing ones add up to what the emulator dropped or corrupted (less any at the end).
    let fr: Vec<&CycleMsg> = d.cycles.iter().filter(|c| fresh(c)).collect();
    assert_eq!(fr[0].outcome, "first");
    for w in fr.windows(2) {
        let want = w[0]
            .fri_seq
            .wrapping_add(1)
            .wrapping_add(w[1].missing as u16);
        assert_eq!(w[1].fri_seq, want, "{:?} after {:?}", w[1], w[0]);
    }
    let missing: u64 = fr.iter().map(|c| u64::from(c.missing)).sum();
    let lost_or_bad = f.dropped + f.expected_rejections();
    assert!(
        missing <= lost_or_bad && missing + 3 >= lost_or_bad,
        "{missing} vs {lost_or_bad}"
    );
    assert_eq!(
        fr.iter().filter(|c| c.outcome == "gap").count() as u64,
        snap.sequence.gaps
    );
    // States: MON → CMD → MON as the emulator's transitions say.
    let mut states: Vec<&str> = Vec::new();
    for c in &fr {
        let st = c.state.as_deref().unwrap();
        if states.last() != Some(&st) {
            states.push(st);
        }
    }
    let krc: Vec<&str> = r
        .transitions
        .iter()
        .filter(|t| t.to.name() != "off")
        .map(|t| if t.to.name() == "cmd" { "CMD" } else { "MON" })
        .collect();
    assert_eq!(
        states, krc,
        "states in the dump vs the emulator's transitions"
    );
    // The controller's own statistics ride along.
    assert!(fr.iter().all(|c| (0.0..=1.0).contains(&c.answer_rate)));
    assert!(fr.last().unwrap().answer_rate > 0.5);
    assert!(fr.iter().all(|c| (c.period_s - 0.010).abs() < 1e-6));
    // Records before and after the triggers: the first one (early in the run, on a loaded
    // host possibly a late reply of the first cycles) and the fallback at friStop.
    let t0 = d.triggers[0].mono_ns;
    assert!(d.cycles.iter().filter(|c| c.mono_ns > t0).count() > 100);
    let tf = d
        .triggers
        .iter()
        .find(|t| t.kind == "fallback")
        .unwrap()
        .mono_ns;
    assert!(d.cycles.iter().filter(|c| c.mono_ns < tf).count() > 100);
    assert!(
        d.cycles
            .iter()
            .filter(|c| c.mono_ns > tf && fresh(c))
            .count()
            >= 3
    );
    // The PyPI reader (CRCs, every message against the schema in the file) agrees.
    let spec = serde_json::json!({
        "topics": {
            "/blackbox/cycle": d.cycles.len(),
            "/blackbox/trigger": d.triggers.len(),
            "/blackbox/decision": null,
        },
        "metadata": {"blackbox": {"trigger": d.triggers[0].kind, "cycles": d.cycles.len().to_string()}},
    });
    check_mcap(&[&s.summary.blackbox_dumps[0]], &spec);
}

/// A stall of the FRI thread (the test simply stops stepping the real loop for 150 ms) is a
/// `late_cycle` trigger; the dump holds the seconds before and after it.
#[test]
fn a_stalled_fri_thread_is_a_late_cycle_with_records_before_and_after() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = RawBlackbox {
        post_s: Some(0.5),
        late_cycle_us: Some(50_000),
        triggers: Some(vec!["late_cycle".into()]),
        ..bb(dir.path())
    }
    .validate()
    .unwrap();
    let socket = FriSocket::bind(
        "127.0.0.1:0".parse().unwrap(),
        &SocketOptions {
            read_timeout: Some(Duration::from_millis(5)),
            recv_buffer_size: Some(1 << 20),
            ..SocketOptions::default()
        },
    )
    .unwrap();
    let addr = socket.local_addr().unwrap();
    let telemetry = Arc::new(Telemetry::new(reject_names(), false, false));
    let (tx, _rx) = rtrb::RingBuffer::new(1 << 16);
    let (btx, brx) = rtrb::RingBuffer::new(cfg.ring_capacity);
    let (latency, _drain) = latency_exchange(LATENCY_RING);
    let mut rt = RtLoop::new(RtParts {
        socket,
        session: Session::new(SessionConfig {
            // The stall must not look like a lost controller.
            watchdog_cycles: 1000,
            ..SessionConfig::default()
        }),
        tx,
        blackbox: Some(CycleTap::new(btx)),
        counters: Arc::clone(&telemetry.fri),
        latency,
        wake: None,
        shutdown: Arc::new(AtomicBool::new(false)),
        truth_slot: 8,
        max_wait: Duration::from_millis(5),
        clock: SystemClock,
    });
    let l = BlackboxLoop::new(
        brx,
        None,
        cfg,
        Vec::new(),
        Arc::clone(&telemetry),
        Arc::new(AtomicU64::new(0)),
    );
    let mut emu_cfg = emulator_config(2, 1.0);
    emu_cfg.script = vec![
        contactd_emulator::ScriptStep::FriOpen { seq: None },
        contactd_emulator::ScriptStep::Wait { seconds: 2.0 },
        contactd_emulator::ScriptStep::FriClose,
    ];
    let em = Emulator::new(emu_cfg, first_samples(&bundled_run("shore30", 5), 1500))
        .unwrap()
        .spawn(addr, Duration::from_secs(60))
        .unwrap();
    let accepted = |t: &Telemetry| t.fri.session.accepted.load(Ordering::Relaxed);
    let start = Instant::now();
    while accepted(&telemetry) < 300 && start.elapsed() < Duration::from_secs(30) {
        rt.step();
    }
    let before = accepted(&telemetry);
    std::thread::sleep(Duration::from_millis(150)); // the stall
    while !em.is_finished() && start.elapsed() < Duration::from_secs(60) {
        rt.step();
    }
    for _ in 0..20 {
        rt.step();
    }
    let report = em.join().unwrap();
    drop(rt); // hangs up the ring: the flight recorder drains and writes what it holds
    let out = l.run();
    assert_eq!(out.dumps.len(), 1, "{:?}", telemetry.snapshot().blackbox);
    let d = read_dump(&out.dumps[0]).unwrap();
    // The stalled record is the first after the ones answered before the stall. The host may
    // stall this test too (a CI run saw it at record 37): that is another `late_cycle`, merged
    // into the same dump, so look for ours by its place rather than taking the first trigger.
    let fr: Vec<&CycleMsg> = d.cycles.iter().filter(|c| fresh(c)).collect();
    let k = before as usize;
    let at = fr
        .get(k)
        .expect("the dump holds every record since the first");
    assert!(at.lateness_ns.unwrap() > 50_000_000, "{at:?}");
    assert!(
        d.triggers
            .iter()
            .any(|t| t.kind == "late_cycle" && t.mono_ns == at.mono_ns),
        "the stall is a late_cycle trigger: {:?}",
        d.triggers
    );
    assert!(fr.len() - k > 100, "records after the stall");
    // Answered all the same (late, as a stalled remote would).
    assert_eq!(
        telemetry.fri.replied.load(Ordering::Relaxed),
        accepted(&telemetry)
    );
    eprintln!("emulator: {}", report.summary());
}

/// A flight recorder that cannot keep up (here: never drained while the loop runs, with the
/// smallest ring) loses records, counted; the FRI loop answers every measurement.
#[test]
fn a_slow_flight_recorder_loses_records_counted_never_answers() {
    let socket =
        FriSocket::bind("127.0.0.1:0".parse().unwrap(), &SocketOptions::default()).unwrap();
    let addr = socket.local_addr().unwrap();
    let telemetry = Arc::new(Telemetry::new(reject_names(), false, false));
    let (tx, _rx) = rtrb::RingBuffer::new(1 << 16);
    let (btx, brx) = rtrb::RingBuffer::new(1024);
    let (latency, _drain) = latency_exchange(LATENCY_RING);
    let mut rt = RtLoop::new(RtParts {
        socket,
        session: Session::new(SessionConfig::default()),
        tx,
        blackbox: Some(CycleTap::new(btx)),
        counters: Arc::clone(&telemetry.fri),
        latency,
        wake: None,
        shutdown: Arc::new(AtomicBool::new(false)),
        truth_slot: 8,
        max_wait: Duration::from_millis(5),
        clock: SystemClock,
    });
    let mut emu_cfg = emulator_config(1, 1.0);
    emu_cfg.script = vec![
        contactd_emulator::ScriptStep::FriOpen { seq: None },
        contactd_emulator::ScriptStep::Wait { seconds: 3.0 },
        contactd_emulator::ScriptStep::FriClose,
    ];
    let em = Emulator::new(emu_cfg, first_samples(&bundled_run("shore30", 5), 3000))
        .unwrap()
        .spawn(addr, Duration::from_secs(60))
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut l = BlackboxLoop::new(
        brx,
        None,
        bb(dir.path()).validate().unwrap(),
        Vec::new(),
        Arc::clone(&telemetry),
        Arc::new(AtomicU64::new(0)),
    );
    let accepted = |t: &Telemetry| t.fri.session.accepted.load(Ordering::Relaxed);
    let start = Instant::now();
    let mut drained = false;
    while !em.is_finished() && start.elapsed() < Duration::from_secs(60) {
        rt.step();
        // The flight recorder wakes up late, once: 2000 records for a ring of 1024.
        if !drained && accepted(&telemetry) >= 2000 {
            l.drain();
            drained = true;
        }
    }
    for _ in 0..20 {
        rt.step();
    }
    let report = em.join().unwrap();
    l.drain();
    let f = &telemetry.fri;
    assert_eq!(f.replied.load(Ordering::Relaxed), accepted(&telemetry));
    let drops = telemetry.blackbox.ring_drops.load(Ordering::Relaxed);
    eprintln!("{} ; flight recorder ring drops {drops}", report.summary());
    assert!(
        drained && drops >= 2000 - 1024 - 10,
        "the records that did not fit were counted: {drops}"
    );
}

/// A request (as SIGUSR1 gives) with an unwritable dump directory, then with a full one: the
/// dumps are lost and counted, every measurement is answered.
#[test]
fn an_unwritable_or_full_directory_loses_dumps_counted_never_answers() {
    let tmp = tempfile::tempdir().unwrap();
    let not_a_dir = tmp.path().join("file");
    contactd_recording::write_atomic(&not_a_dir, b"x").unwrap();
    let full = tmp.path().join("full");
    std::fs::create_dir_all(&full).unwrap();
    contactd_recording::write_atomic(&full.join("blackbox-old.mcap"), b"x").unwrap();
    for (dir, max_dumps, what) in [(&not_a_dir, 20, "write_errors"), (&full, 1, "disk_cap")] {
        let mut raw = loopback_raw(None, None);
        raw.blackbox = RawBlackbox {
            post_s: Some(0.0),
            max_dumps: Some(max_dumps),
            triggers: Some(vec!["request".into()]),
            ..bb(dir)
        };
        let handle = Daemon::start(valid(raw)).unwrap();
        let em = Emulator::new(
            emulator_config(2, 1.0),
            first_samples(&bundled_run("shore30", 5), 600),
        )
        .unwrap()
        .spawn(handle.fri_addr(), Duration::from_secs(60))
        .unwrap();
        let t = Arc::clone(handle.telemetry());
        let start = Instant::now();
        while t.fri.session.accepted.load(Ordering::Relaxed) < 100
            && start.elapsed() < Duration::from_secs(30)
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        handle.request_dump();
        let lost = |t: &Telemetry| {
            let b = t.snapshot().blackbox;
            b.write_errors + b.disk_cap
        };
        while lost(&t) == 0 && start.elapsed() < Duration::from_secs(30) {
            std::thread::sleep(Duration::from_millis(10));
        }
        let report = em.join().unwrap();
        let s = handle.shutdown();
        let b = &s.snapshot.blackbox;
        eprintln!("{what}: {b:?}");
        assert!(b.enabled);
        assert_eq!(b.triggers, 1);
        assert_eq!(b.dumps_written, 0);
        match what {
            "write_errors" => assert_eq!((b.write_errors, b.disk_cap), (1, 0)),
            _ => assert_eq!((b.write_errors, b.disk_cap), (0, 1)),
        }
        assert!(s.blackbox_dumps.is_empty());
        // The daemon answered every measurement it took; the emulator (2 ms, a loaded host)
        // matched nearly all of them in its window.
        assert_eq!(s.snapshot.fri.replied, s.snapshot.fri.accepted);
        assert!(
            report.answered * 100 >= report.sent * 95,
            "{}",
            report.summary()
        );
    }
    // The full directory kept its one file; nothing was written beside the plain file.
    assert_eq!(std::fs::read_dir(&full).unwrap().count(), 1);
}
