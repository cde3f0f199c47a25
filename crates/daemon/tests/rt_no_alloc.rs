//! Proves the FRI loop allocation-free: the real `RtLoop::step` over a real loopback socket,
//! with a counting global allocator that counts only on the thread running the loop, and only
//! after warm-up. The counted stretch covers steady answering, a sequence gap, a duplicate, a
//! rejected datagram, a watchdog expiry (lost marker), a controller restart, CMD→MON
//! fallback and several latency hand-overs.
//!
//! The classifier thread's step is proved the same way: `ClassifyLoop::drain` with the bundled
//! classifier model and the bundled behaviour prior over a bundled run, through contact, with a
//! gap, an invalid wrench, a lost marker and a controller restart, pushing to both rings.
//!
//! Both run with the flight recorder armed (its rings filled by the loops under test); the
//! classifier also feeds the Zenoh and Foxglove output taps, listening, and a running
//! Foxglove server through its own tap (`[foxglove]` on, no client).
//!
//! Counts are per thread (both tests may run at once in this binary).
// Tests and benchmarks drive real threads and real time; clippy.toml's rules are for the
// daemon's own code.
#![allow(clippy::disallowed_methods)]

use std::net::UdpSocket;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use contactd_daemon::blackbox::{CycleTap, DecisionTap};
use contactd_daemon::clock::SystemClock;
use contactd_daemon::rt::{RtLoop, RtParts, reject_names};
use contactd_daemon::sample::flags;
use contactd_daemon::tap::{TapKind, tap};
use contactd_daemon::telemetry::{LATENCY_RING, Telemetry, latency_exchange};
use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::socket::{FriSocket, SocketOptions};
use contactd_fri::wire::{CMD_LEN, CmdRepr, FriState, MSR_LEN, MsrRepr};

#[global_allocator]
static GLOBAL: contactd_test_support::CountingAllocator = contactd_test_support::CountingAllocator;

fn msr(seq: u16, state: FriState) -> [u8; MSR_LEN] {
    let m = MsrRepr {
        send_seq: seq,
        state,
        // A long period (watchdog 3 x 50 ms) so a descheduled test thread on a busy machine
        // never fires the watchdog by accident; the silence below is much longer.
        desired_msr_sample_time: 0.05,
        desired_cmd_sample_time: 0.05,
        ..MsrRepr::default()
    };
    let mut buf = [0u8; MSR_LEN];
    m.emit(&mut buf);
    buf
}

#[test]
fn rt_loop_does_not_allocate_after_warm_up() {
    contactd_test_support::assert_installed();
    let socket = FriSocket::bind(
        "127.0.0.1:0".parse().unwrap(),
        &SocketOptions {
            read_timeout: Some(Duration::from_millis(20)),
            ..SocketOptions::default()
        },
    )
    .unwrap();
    let addr = socket.local_addr().unwrap();
    let telemetry = Arc::new(Telemetry::new(reject_names(), false, false));
    let (tx, mut rx) = rtrb::RingBuffer::new(8192);
    // The flight recorder armed: one record per datagram into its own ring.
    let (btx, mut brx) = rtrb::RingBuffer::new(8192);
    let (latency, mut drain) = latency_exchange(LATENCY_RING);
    let shutdown = Arc::new(AtomicBool::new(false));
    let mut rt = RtLoop::new(RtParts {
        socket,
        session: Session::new(SessionConfig::default()),
        tx,
        blackbox: Some(CycleTap::new(btx)),
        counters: Arc::clone(&telemetry.fri),
        latency,
        wake: None,
        shutdown: Arc::clone(&shutdown),
        truth_slot: 8,
        max_wait: Duration::from_millis(20),
        clock: SystemClock,
    });

    // The controller: a script of (datagram, pause-after) sent from another thread, replies
    // read back and checked.
    let done = Arc::new(AtomicBool::new(false));
    let controller = {
        let done = Arc::clone(&done);
        std::thread::spawn(move || {
            let s = UdpSocket::bind("127.0.0.1:0").unwrap();
            s.set_read_timeout(Some(Duration::from_millis(500)))
                .unwrap();
            let mut replies = 0u64;
            let mut rbuf = [0u8; 1024];
            let mut send = |buf: &[u8], expect_reply: bool, replies: &mut u64| {
                s.send_to(buf, addr).unwrap();
                if expect_reply {
                    let (n, _) = s.recv_from(&mut rbuf).unwrap();
                    assert_eq!(n, CMD_LEN);
                    let _ = CmdRepr::parse(&rbuf[..n]).unwrap();
                    *replies += 1;
                }
            };
            let pace = || std::thread::sleep(Duration::from_micros(300));
            // Warm-up: 200 measurements (the loop is not counted yet).
            for seq in 0..200u16 {
                send(&msr(seq, FriState::Mon), true, &mut replies);
                pace();
            }
            std::thread::sleep(Duration::from_millis(50)); // the test turns counting on here
            let mut seq = 200u16;
            for i in 0..600u32 {
                let state = if (100..300).contains(&i) {
                    FriState::Cmd
                } else {
                    FriState::Mon
                };
                send(&msr(seq, state), true, &mut replies);
                pace();
                match i {
                    150 => seq = seq.wrapping_add(2), // with the +1 below: 2 missing
                    200 => send(&msr(seq, state), false, &mut replies), // duplicate: not answered
                    250 => send(&[0u8; 100], false, &mut replies), // rejected (too short)
                    _ => {}
                }
                seq = seq.wrapping_add(1);
            }
            // Silence > 3 periods: the watchdog fires. Then a restarted controller.
            std::thread::sleep(Duration::from_millis(400));
            for seq in 40_000..40_200u16 {
                send(&msr(seq, FriState::Mon), true, &mut replies);
                pace();
            }
            done.store(true, Ordering::Relaxed);
            replies
        })
    };
    let drainer = {
        let t = Arc::clone(&telemetry);
        let done = Arc::clone(&done);
        std::thread::spawn(move || {
            while !done.load(Ordering::Relaxed) {
                drain.drain_into(&t);
                std::thread::sleep(Duration::from_millis(10));
            }
            drain.drain_into(&t);
        })
    };

    // Warm-up on this thread.
    while telemetry.fri.session.accepted.load(Ordering::Relaxed) < 200 {
        rt.step();
    }
    let (_, counts) = contactd_test_support::count(|| {
        while !done.load(Ordering::Relaxed) {
            rt.step();
        }
    });
    let replies = controller.join().unwrap();
    drainer.join().unwrap();

    let f = &telemetry.fri;
    assert_eq!(
        counts.total(),
        0,
        "the FRI loop used the heap after warm-up: {counts:?}"
    );
    // The counted stretch really exercised every path.
    assert_eq!(replies, f.replied.load(Ordering::Relaxed));
    assert_eq!(f.session.gaps.load(Ordering::Relaxed), 1);
    assert_eq!(f.session.missing.load(Ordering::Relaxed), 2);
    assert_eq!(f.session.duplicates.load(Ordering::Relaxed), 1);
    assert_eq!(f.rejected.load(Ordering::Relaxed), 1);
    assert_eq!(f.session.lost.load(Ordering::Relaxed), 1);
    assert_eq!(f.session.restarts.load(Ordering::Relaxed), 1);
    assert_eq!(f.session.fallbacks.load(Ordering::Relaxed), 1);
    assert!(
        telemetry.reply_latency().count > 0,
        "latency was handed over"
    );
    let mut lost = 0;
    let mut restarted = 0;
    while let Ok(s) = rx.pop() {
        lost += usize::from(s.flags & flags::CONTROLLER_LOST != 0);
        restarted += usize::from(s.flags & flags::CONTROLLER_RESTARTED != 0);
    }
    assert_eq!((lost, restarted), (1, 1));
    // The flight recorder saw every datagram, the lost marker and the rejected one included.
    let mut outcomes = std::collections::BTreeMap::new();
    while let Ok(r) = brx.pop() {
        *outcomes.entry(r.outcome.as_str()).or_insert(0u64) += 1;
    }
    assert_eq!(outcomes["lost"], 1);
    assert_eq!(outcomes["rejected"], 1);
    assert_eq!(outcomes["duplicate"], 1);
    assert_eq!(outcomes["gap"], 1);
    assert_eq!(outcomes["restart"], 1);
}

#[test]
fn classify_loop_with_classifier_and_prior_does_not_allocate() {
    use contactd_daemon::classify::ClassifyLoop;
    use contactd_daemon::sample::{ClassifiedSample, WrenchSample};
    use contactd_fri::wire::FriQuality;

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let text = std::fs::read_to_string(root.join("config/models/shore30.json")).unwrap();
    let model = contactd_classifier::Model::from_json(&text).unwrap();
    let prior =
        contactd_daemon::load::prior(&root.join("config/models/prior.json"), Some("shore30"))
            .unwrap();
    let run = contactd_recording::load_run(&root.join("sim/runs/shore30/run_05.mcap")).unwrap();
    let n = 3000.min(run.len());
    let samples: Vec<WrenchSample> = (0..n)
        .map(|k| {
            let mut w = run.wrench[k].map(|v| v as f32);
            let mut fl = 0;
            let mut missing = 0;
            match k {
                1800 => missing = 3,
                2000 => w[2] = f32::NAN,
                2200 => fl = flags::CONTROLLER_LOST,
                2201 => fl = flags::CONTROLLER_RESTARTED,
                _ => {}
            }
            WrenchSample {
                fri_seq: k as u16,
                fri_timestamp: k as f32 * 0.01,
                recv_realtime_ns: 1,
                recv_mono_ns: 1,
                reply_mono_ns: 1,
                wrench: w,
                state: FriState::Mon,
                quality: FriQuality::Perfect,
                truth_phase: i32::from(run.phase.as_ref().map_or(0, |p| p[k])),
                missing_before: missing,
                flags: fl,
            }
        })
        .collect();

    let telemetry = Arc::new(Telemetry::new(reject_names(), true, true));
    let (mut tx, rx) = rtrb::RingBuffer::new(8192);
    let (ptx, mut prx) = rtrb::RingBuffer::<ClassifiedSample>::new(8192);
    let (rtx, rrx) = rtrb::RingBuffer::<ClassifiedSample>::new(8192);
    let mut l = ClassifyLoop::new(
        rx,
        Some(ptx),
        Some(rtx),
        Some(contactd_classifier::OnlineClassifier::new(&model)),
        Arc::clone(&telemetry),
    );
    l.prior = Some(prior.live);
    let (btx, brx) = rtrb::RingBuffer::new(8192);
    l.to_blackbox = Some(DecisionTap::new(btx));
    // The Zenoh and Foxglove taps, listening (so every batch also wakes their consumers).
    let wakes = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut tap_rx = Vec::new();
    for kind in [TapKind::Zenoh, TapKind::Foxglove] {
        let (t, r) = tap(kind, 8192);
        let w = Arc::clone(&wakes);
        r.set_listening(true);
        l.taps.push(t.with_wake(Box::new(move || {
            w.fetch_add(1, Ordering::Relaxed);
        })));
        tap_rx.push(r);
    }
    let fox = contactd_daemon::foxglove::spawn(
        &contactd_daemon::config::FoxgloveConfig {
            enabled: true,
            listen: "127.0.0.1:0".parse().unwrap(),
            ..Default::default()
        },
        model.phases().to_vec(),
        true,
        8192,
    )
    .unwrap();
    l.taps.push(fox.tap);
    // Warm-up (not counted): the first 200 samples, before contact.
    for s in &samples[..200] {
        tx.push(*s).unwrap();
    }
    assert_eq!(l.drain(), 200);
    let (_, counts) = contactd_test_support::count(|| {
        for chunk in samples[200..].chunks(100) {
            for s in chunk {
                let _ = tx.push(*s);
            }
            l.drain();
        }
    });
    assert_eq!(
        counts.total(),
        0,
        "the classifier thread used the heap after warm-up: {counts:?}"
    );
    // The counted stretch really ran the prior through contact and past every special case.
    let mut out: Vec<ClassifiedSample> = Vec::new();
    while let Ok(c) = prx.pop() {
        out.push(c);
    }
    assert_eq!(out.len(), n);
    assert_eq!(rrx.slots(), n, "the recorder ring got every sample too");
    for r in &tap_rx {
        assert_eq!(r.rx.slots(), n, "each output tap got every sample too");
    }
    assert!(
        wakes.load(Ordering::Relaxed) > 0,
        "listening taps were woken"
    );
    assert_eq!(
        brx.slots(),
        n - 1,
        "the flight recorder got every decision but the lost marker's"
    );
    let valid = out
        .iter()
        .filter(|c| c.prior.is_some_and(|p| p.valid))
        .count();
    assert!(valid > 1000, "only {valid} samples with a valid prior");
    for k in [1800, 2000, 2200] {
        assert!(
            !out[k].prior.unwrap().valid,
            "sample {k} must skip the prior"
        );
    }
    assert!(
        out[2201].prior.unwrap().onset,
        "a restart starts a new contact"
    );
    assert!(out.iter().filter(|c| c.output.valid).count() > 2000);
    // Dropping the loop hangs up the tap: the Foxglove thread drains and ends.
    drop(l);
    fox.thread.join().unwrap().unwrap();
    let st = fox.handle.stats();
    assert_eq!(
        st.samples as usize, n,
        "the Foxglove server got every sample"
    );
    assert_eq!(telemetry.snapshot().rings.to_foxglove_drops, 0);
}
