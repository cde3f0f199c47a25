//! Hostile FRI peers (issue 8, item 5), against the real daemon over loopback: datagrams from
//! addresses outside `fri.allow` are dropped unanswered and counted, cannot disturb the real
//! controller's session, and junk of every size is rejected by reason and never answered.
//! While the subscriber port is flooded, the FRI loop still answers every measurement.
//!
//! The publisher's own hostile-peer tests (subscribe flood from many ports with bounded memory
//! and the subscriber limit, malformed datagrams counted and ignored, no reply to an unaccepted
//! source larger than its request) are in `crates/contactd/tests/publish_udp.rs`; the fuzz target
//! `subscriber_protocol` checks the amplification rule on arbitrary request sequences.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::time::Duration;

use contactd_daemon::{Daemon, DaemonHandle};
use contactd_emulator::{Emulator, EmulatorConfig, ScriptStep};
use contactd_fri::wire::{CMD_LEN, CmdRepr, FriState, MSR_LEN, MsrRepr, RejectReason};
use contactd_tests::{bundled_run, first_samples, loopback_raw, valid};

fn msr(seq: u16) -> [u8; MSR_LEN] {
    let m = MsrRepr {
        send_seq: seq,
        state: FriState::Mon,
        desired_msr_sample_time: 0.01,
        timestamp: f32::from(seq) * 0.01,
        ..MsrRepr::default()
    };
    let mut buf = [0u8; MSR_LEN];
    m.emit(&mut buf);
    buf
}

fn peer(ip: &str, daemon: SocketAddr) -> UdpSocket {
    let s = UdpSocket::bind((ip, 0)).expect("bind a peer (all of 127/8 is local on Linux)");
    s.connect(daemon).expect("connect");
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    s
}

/// The reply to `seq`, or `None` if nothing came within 200 ms.
fn exchange(s: &UdpSocket, datagram: &[u8]) -> Option<CmdRepr> {
    s.send(datagram).expect("send");
    let mut rx = [0u8; 2048];
    match s.recv(&mut rx) {
        Ok(n) => {
            assert_eq!(n, CMD_LEN);
            Some(CmdRepr::parse(&rx[..n]).expect("a valid command"))
        }
        Err(_) => None,
    }
}

fn daemon_allowing_localhost() -> DaemonHandle {
    let mut raw = loopback_raw(None, None);
    raw.fri.allow = Some(vec!["127.0.0.1".to_owned()]);
    Daemon::start(valid(raw)).expect("daemon")
}

fn reason(h: &DaemonHandle, r: RejectReason) -> u64 {
    h.telemetry()
        .rejected_by_reason()
        .into_iter()
        .find(|(n, _)| *n == r.as_str())
        .map_or(0, |(_, v)| v)
}

#[test]
fn fri_datagrams_from_outside_the_allow_list_are_dropped_and_counted() {
    let h = daemon_allowing_localhost();
    let krc = peer("127.0.0.1", h.fri_addr());
    let intruder = peer("127.0.0.2", h.fri_addr());
    // The real controller and an intruder interleaved; the intruder sends valid measurements
    // with counters far ahead, trying to make the session jump or restart.
    for k in 0..40u16 {
        let reply = exchange(&krc, &msr(100 + k)).expect("the controller is answered");
        assert_eq!(reply.refl_seq, 100 + k);
        assert!(
            exchange(&intruder, &msr(30_000 + k)).is_none(),
            "intruder answered"
        );
    }
    let f = &h.telemetry().fri;
    assert_eq!(f.foreign.load(Relaxed), 40);
    assert_eq!(f.session.accepted.load(Relaxed), 40);
    assert_eq!(f.replied.load(Relaxed), 40);
    assert_eq!(
        f.session.gaps.load(Relaxed),
        0,
        "the intruder disturbed the sequence"
    );
    assert_eq!(f.session.restarts.load(Relaxed), 0);
    assert_eq!(f.datagrams.load(Relaxed), 80);
    assert!(h.shutdown().failures.is_empty());
}

#[test]
fn junk_of_every_size_is_rejected_by_reason_and_never_answered() {
    let h = daemon_allowing_localhost();
    let s = peer("127.0.0.1", h.fri_addr());
    let good = msr(5);
    let mut junk: Vec<(Vec<u8>, RejectReason)> = vec![
        (Vec::new(), RejectReason::TooShort),
        (vec![0x06], RejectReason::TooShort),
        (good[..8].to_vec(), RejectReason::TooShort),
        (good[..MSR_LEN - 1].to_vec(), RejectReason::TooShort),
        ([&good[..], &[0]].concat(), RejectReason::Oversized),
        (vec![0xAA; 1500], RejectReason::Oversized),
        (vec![0x55; 60_000], RejectReason::Oversized),
    ];
    // A command datagram (the daemon's own kind) reflected back at it.
    let mut cmd = [0u8; CMD_LEN];
    CmdRepr::default().emit(&mut cmd);
    junk.push((cmd.to_vec(), RejectReason::TooShort));
    // Right length, wrong id / size / state / quality / a NaN wrench.
    let mut id = good;
    id[6..8].copy_from_slice(&0x1005u16.to_le_bytes());
    junk.push((id.to_vec(), RejectReason::DatagramId));
    let mut size = good;
    size[4..6].copy_from_slice(&915u16.to_le_bytes());
    junk.push((size.to_vec(), RejectReason::PacketSize));
    let mut state = good;
    state[144..146].copy_from_slice(&7u16.to_le_bytes());
    junk.push((state.to_vec(), RejectReason::State));
    let mut quality = good;
    quality[146..148].copy_from_slice(&9u16.to_le_bytes());
    junk.push((quality.to_vec(), RejectReason::Quality));
    let mut nan = good;
    nan[500..504].copy_from_slice(&f32::NAN.to_le_bytes());
    junk.push((nan.to_vec(), RejectReason::NonFinite));

    for (d, _) in &junk {
        assert!(
            exchange(&s, d).is_none(),
            "a {} B junk datagram was answered",
            d.len()
        );
    }
    for r in RejectReason::ALL {
        let want = junk.iter().filter(|(_, k)| *k == r).count() as u64;
        assert_eq!(reason(&h, r), want, "{r}");
    }
    let f = &h.telemetry().fri;
    assert_eq!(f.rejected.load(Relaxed), junk.len() as u64);
    assert_eq!(f.session.accepted.load(Relaxed), 0);
    // Still alive and well: the next real measurement is answered.
    assert_eq!(exchange(&s, &good).expect("answered").refl_seq, 5);
    assert!(h.shutdown().failures.is_empty());
}

#[test]
fn allow_list_holds_for_ipv4_controllers_on_a_dual_stack_socket() {
    // `fri.listen = "[::]:49938"` receives IPv4 datagrams as IPv4-mapped IPv6 sources
    // (::ffff:127.0.0.1); the allow-list must still recognise 127.0.0.1 and still refuse others.
    let mut raw = loopback_raw(None, None);
    raw.fri.listen = Some("[::]:0".to_owned());
    raw.fri.allow = Some(vec!["127.0.0.1".to_owned()]);
    let h = Daemon::start(valid(raw)).expect("daemon");
    let to = SocketAddr::from(([127, 0, 0, 1], h.fri_addr().port()));
    let krc = peer("127.0.0.1", to);
    let intruder = peer("127.0.0.2", to);
    assert!(exchange(&intruder, &msr(1)).is_none(), "intruder answered");
    let reply = exchange(&krc, &msr(2));
    let f = &h.telemetry().fri;
    assert_eq!(
        reply.map(|r| r.refl_seq),
        Some(2),
        "the allowed controller was dropped (foreign = {})",
        f.foreign.load(Relaxed)
    );
    assert_eq!(f.foreign.load(Relaxed), 1);
    assert!(h.shutdown().failures.is_empty());
}

#[test]
fn subscriber_port_flood_does_not_disturb_the_fri_loop() {
    let h = daemon_allowing_localhost();
    let publish = h.publish_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let sent_bytes = Arc::new(AtomicU64::new(0));
    let recv_bytes = Arc::new(AtomicU64::new(0));
    // Two flooders: junk of every size and SUBSCRIBE-sized requests from many ports; every
    // answer they get is checked against the amplification rule.
    let flooders: Vec<_> = (0..2u8)
        .map(|id| {
            let (stop, sent_bytes, recv_bytes) =
                (stop.clone(), sent_bytes.clone(), recv_bytes.clone());
            std::thread::spawn(move || {
                let mut k = 0usize;
                while !stop.load(Relaxed) {
                    let s = UdpSocket::bind("127.0.0.1:0").expect("bind");
                    s.set_read_timeout(Some(Duration::from_millis(1)))
                        .expect("t");
                    let len = [1, 11, 12, 19, 20, 31, 32, 511, 512, 1400][k % 10];
                    let mut d = vec![0u8; len];
                    d[..len.min(8)].copy_from_slice(&b"CDSP\x01\x01\0\0"[..len.min(8)]);
                    if id == 1 && len > 8 {
                        d[5] = (k % 6) as u8; // kinds 0..=5: unknown, subscribe, renew, ...
                    }
                    s.send_to(&d, publish).expect("send");
                    sent_bytes.fetch_add(len as u64, Relaxed);
                    let mut rx = [0u8; 2048];
                    if let Ok(n) = s.recv(&mut rx) {
                        assert!(n <= len, "a {n} B answer to a {len} B request");
                        recv_bytes.fetch_add(n as u64, Relaxed);
                    }
                    k += 1;
                }
                k
            })
        })
        .collect();
    let cfg = EmulatorConfig {
        period_ms: 1,
        script: vec![
            ScriptStep::FriOpen { seq: None },
            ScriptStep::Wait { seconds: 1.0 },
            ScriptStep::FriClose,
        ],
        ..EmulatorConfig::default()
    };
    let report = Emulator::new(cfg, first_samples(&bundled_run("shore30", 0), 200))
        .expect("emulator")
        .run_blocking(h.fri_addr(), Duration::from_secs(20))
        .expect("emulator run");
    stop.store(true, Relaxed);
    let requests: usize = flooders
        .into_iter()
        .map(|t| t.join().expect("flooder"))
        .sum();
    eprintln!(
        "flood: {requests} requests, {} B sent, {} B answered; FRI: {}",
        sent_bytes.load(Relaxed),
        recv_bytes.load(Relaxed),
        report.summary()
    );
    assert!(requests > 100, "the flood did not run");
    assert!(recv_bytes.load(Relaxed) <= sent_bytes.load(Relaxed));
    assert_eq!(
        report.answered, report.sent,
        "FRI measurements unanswered during the flood"
    );
    // Late replies are timing (this test shares 2 cores with the flood); every other kind of
    // violation would be a wrong answer.
    let v = &report.violations;
    assert_eq!(v.total() - v.late_reply, 0, "{v:?}");
    let summary = h.shutdown();
    assert!(summary.failures.is_empty());
    let p = summary.publish.expect("publisher stats");
    eprintln!("publisher after the flood: {p:?}");
}

/// Issue 20, finding 1: other processes on the controller's own host (same IP, 200 other
/// ports) send datagrams between the controller's measurements (after its first), 40 % of them valid
/// measurements with a few bytes changed and counters far ahead of, just ahead of, equal to or
/// behind the controller's. Source pinning keeps the session the controller's: every one of
/// its measurements is answered, our own counter advances by exactly one per reply, no restart,
/// and no other port ever receives a byte.
#[test]
fn other_ports_of_the_controller_host_cannot_disturb_the_session() {
    let mut raw = loopback_raw(None, None);
    // This test is about the session, not the kernel: with the default 16 KiB receive buffer a
    // host stall between two cycles can let five queued 1.5 KB datagrams overflow it and drop
    // the controller's (seen once on a loaded host), which no session rule can prevent.
    raw.fri.recv_buffer_bytes = Some(1 << 20);
    let h = Daemon::start(valid(raw)).expect("daemon");
    let krc = peer("127.0.0.1", h.fri_addr());
    // Generous: a reply is expected for every measurement; only a host stall could delay it.
    krc.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    let others: Vec<UdpSocket> = (0..200).map(|_| peer("127.0.0.1", h.fri_addr())).collect();
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    // Five hostile datagrams per real one (the finding had 2.5: 20 000 against 8 000); the
    // controller has started before the first of them.
    let (cycles, per_cycle) = (4000u16, 5usize);
    let mut last_own: Option<u16> = None;
    let mut hostile = 0u64;
    for k in 0..cycles {
        let seq = 1000 + k;
        let reply = exchange(&krc, &msr(seq)).expect("every controller measurement is answered");
        assert_eq!(reply.refl_seq, seq);
        if let Some(prev) = last_own {
            assert_eq!(
                reply.send_seq,
                prev.wrapping_add(1),
                "our own counter jumped at seq {seq}"
            );
        }
        last_own = Some(reply.send_seq);
        for _ in 0..per_cycle {
            let r = next();
            let s = &others[(r % 200) as usize];
            let datagram = if (r >> 8) % 10 < 4 {
                // A valid measurement with a counter around the controller's and a few bytes
                // of payload changed.
                let off = [1u16, 2, 3, 0, 65_535, 65_534, 500, 30_000][((r >> 16) % 8) as usize];
                let mut d = msr(seq.wrapping_add(off));
                for j in 0..3 {
                    let at = 8 + ((r >> (24 + 8 * j)) as usize % 120);
                    d[at] ^= 0x01; // KRL reals/ints: still a valid measurement
                }
                d.to_vec()
            } else {
                let len = [1usize, 8, 100, 376, 915, 917, 1500][((r >> 16) % 7) as usize];
                vec![(r >> 32) as u8; len]
            };
            s.send(&datagram).expect("send");
            hostile += 1;
        }
    }
    // One more real measurement: the daemon has handled every hostile datagram before it.
    let last = exchange(&krc, &msr(1000 + cycles)).expect("answered");
    assert_eq!(last.send_seq, last_own.unwrap().wrapping_add(1));
    // No other port ever received anything.
    let mut buf = [0u8; 2048];
    for s in &others {
        s.set_nonblocking(true).expect("nonblocking");
        assert!(s.recv(&mut buf).is_err(), "another port was answered");
    }
    let snap = h.telemetry().snapshot();
    assert_eq!(snap.fri.other_source, hostile);
    assert_eq!(snap.fri.accepted, u64::from(cycles) + 1);
    assert_eq!(snap.fri.replied, u64::from(cycles) + 1);
    assert_eq!(snap.fri.rejected, 0, "another source's junk was parsed");
    assert_eq!(snap.sequence.restarts, 0);
    assert_eq!(snap.sequence.gaps, 0);
    assert_eq!(
        snap.fri.controller,
        Some(krc.local_addr().unwrap().to_string())
    );
    assert_eq!(snap.fri.datagrams, u64::from(cycles) + 1 + hostile);
    assert!(h.shutdown().failures.is_empty());
}

/// A genuine controller restart from a new port after silence is still taken up: once the
/// watchdog has declared the old source lost, the new one is a new session (one restart).
#[test]
fn a_restarted_controller_on_a_new_port_is_taken_up_after_silence() {
    let h = Daemon::start(valid(loopback_raw(None, None))).expect("daemon");
    let old = peer("127.0.0.1", h.fri_addr());
    let new = peer("127.0.0.1", h.fri_addr());
    for k in 0..20 {
        assert_eq!(exchange(&old, &msr(k)).map(|r| r.refl_seq), Some(k));
    }
    // While the old one is alive the new port is another source.
    assert!(exchange(&new, &msr(0)).is_none());
    // Silence; wait for the watchdog (3 periods of 10 ms) on the daemon's own time, however
    // long this host stalls.
    let lost = &h.telemetry().fri.session.lost;
    let mut waited = 0;
    while lost.load(Relaxed) == 0 {
        std::thread::sleep(Duration::from_millis(10));
        waited += 1;
        assert!(waited < 3000, "the watchdog never fired");
    }
    let reply = exchange(&new, &msr(7)).expect("the restarted controller is answered");
    assert_eq!(reply.refl_seq, 7);
    assert!(
        exchange(&old, &msr(20)).is_none(),
        "the old port is answered"
    );
    let snap = h.telemetry().snapshot();
    assert_eq!(snap.sequence.restarts, 1);
    assert_eq!(snap.fri.other_source, 2);
    assert_eq!(
        snap.fri.controller,
        Some(new.local_addr().unwrap().to_string())
    );
    assert!(h.shutdown().failures.is_empty());
}

/// `fri.controller` pins the session to one IP:port for good: nothing else is taken up, not
/// even after silence.
#[test]
fn a_pinned_controller_is_never_replaced() {
    let krc = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let mut raw = loopback_raw(None, None);
    raw.fri.allow = Some(vec!["127.0.0.0/8".to_owned()]);
    raw.fri.controller = Some(krc.local_addr().unwrap().to_string());
    let h = Daemon::start(valid(raw)).expect("daemon");
    krc.connect(h.fri_addr()).expect("connect");
    krc.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let other = peer("127.0.0.1", h.fri_addr());
    // Before the pinned one ever sent: refused.
    assert!(exchange(&other, &msr(1)).is_none());
    assert_eq!(exchange(&krc, &msr(2)).map(|r| r.refl_seq), Some(2));
    let lost = &h.telemetry().fri.session.lost;
    let mut waited = 0;
    while lost.load(Relaxed) == 0 {
        std::thread::sleep(Duration::from_millis(10));
        waited += 1;
        assert!(waited < 3000, "the watchdog never fired");
    }
    assert!(
        exchange(&other, &msr(3)).is_none(),
        "lost, and still not taken up"
    );
    assert_eq!(exchange(&krc, &msr(4)).map(|r| r.refl_seq), Some(4));
    assert_eq!(h.telemetry().fri.other_source.load(Relaxed), 2);
    assert!(h.shutdown().failures.is_empty());
}
