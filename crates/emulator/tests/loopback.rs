//! Real UDP on 127.0.0.1: the emulator against the minimal `contactd-fri` remote.

use core::time::Duration;
use std::net::SocketAddr;

use contactd_emulator::config::{LevelThresholds, QualityThresholds};
use contactd_emulator::remote::{RemoteConfig, spawn_min_remote};
use contactd_emulator::{Emulator, EmulatorConfig, KrcState};
use contactd_fri::wire::RejectReason;
use contactd_recording::Run;

fn run(n: usize, rate: f64) -> Run {
    let mut r = Run::default();
    r.meta.name = "loopback".to_owned();
    r.meta.rate_hz = Some(rate);
    for i in 0..n {
        let x = i as f64 / rate;
        r.t.push(x);
        r.wrench.push([x.sin(), x.cos(), -5.0 - x, 0.1, 0.2, 0.3]);
    }
    r.phase = Some((0..n).map(|i| 1 + (i * 5 / n) as u8).collect());
    r
}

fn local() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

/// Timing-tolerant thresholds: the tests run on shared 2-vCPU machines. The thresholds
/// themselves are tested on the virtual clock (`tests/pair.rs`).
fn tolerant() -> QualityThresholds {
    let l = |a, lat, jit| LevelThresholds {
        min_answer_rate: a,
        max_latency_periods: lat,
        max_jitter_periods: jit,
    };
    QualityThresholds {
        perfect: l(0.9, 0.9, 0.9),
        ok: l(0.8, 1.0, 1.0),
        bad: l(0.5, 2.0, 2.0),
        ..QualityThresholds::default()
    }
}

#[test]
fn loopback_1khz_reaches_cmd_and_both_sides_agree() {
    let remote = spawn_min_remote(local(), RemoteConfig::default()).unwrap();
    let cfg = EmulatorConfig {
        period_ms: 1,
        quality: tolerant(),
        ..EmulatorConfig::default()
    };
    let emu = Emulator::new(cfg, run(400, 1000.0)).unwrap();
    let report = emu
        .run_blocking(remote.local_addr(), Duration::from_secs(10))
        .unwrap();
    // Let the last replies land before counting on the remote side.
    std::thread::sleep(Duration::from_millis(50));
    let stats = remote.stop().unwrap();
    assert!(report.script.completed, "{}", report.summary());
    assert!(report.entered_cmd(), "{}", report.summary());
    assert_eq!(report.final_state, Some(KrcState::Off));
    assert_eq!(
        report.violations.total(),
        report.violations.late_reply,
        "{}",
        report.summary()
    );
    assert_eq!(stats.received, report.sent);
    assert_eq!(stats.rejected_total(), 0);
    assert_eq!(stats.replies, report.replies_received);
    assert!(report.answer_rate > 0.9, "{}", report.summary());
    assert!(report.rtt_us.count > 0 && report.rtt_us.p50 > 0.0);
    assert!(report.send_jitter_us.count + 1 >= report.sent);
    assert!(stats.in_cmd > 0);
}

/// `sched_fifo_priority` is applied where the process may (and the report says so), refused
/// with the predicted cause where it may not, and the caller's thread is SCHED_OTHER again
/// after `run_blocking`.
#[test]
fn sender_runs_sched_fifo_where_permitted_and_reports_it() {
    let remote = spawn_min_remote(local(), RemoteConfig::default()).unwrap();
    // No spinning and a slow rate: a real-time thread here must not take CPU from the 1 kHz
    // test running beside it in this process.
    let cfg = EmulatorConfig {
        period_ms: 10,
        spin_us: 0,
        quality: tolerant(),
        sched_fifo_priority: Some(10),
        ..EmulatorConfig::default()
    };
    let emu = Emulator::new(cfg, run(30, 100.0)).unwrap();
    let report = emu
        .run_blocking(remote.local_addr(), Duration::from_secs(10))
        .unwrap();
    remote.stop().unwrap();
    assert_eq!(report.sched_fifo_requested, Some(10));
    match contactd_realtime::Privileges::probe().fifo_obstacle(10) {
        Some(r) => assert_eq!(report.sched_fifo_refused, Some(r)),
        None => assert!(
            matches!(
                report.sched_fifo_refused,
                None | Some(contactd_realtime::Refusal::KernelRefused { .. })
            ),
            "{:?}",
            report.sched_fifo_refused
        ),
    }
    assert_eq!(contactd_realtime::current_policy().0, libc::SCHED_OTHER);
    assert!(report.sent > 0);
}

#[test]
fn loopback_faults_are_counted_the_same_by_the_remote() {
    // The remote accepts only 127.0.0.1; foreign copies come from 127.0.0.2 (Linux loopback).
    let remote = spawn_min_remote(
        local(),
        RemoteConfig {
            allow: vec![[127, 0, 0, 1].into()],
            ..RemoteConfig::default()
        },
    )
    .unwrap();
    let mut cfg = EmulatorConfig {
        period_ms: 1,
        quality: tolerant(),
        script: vec![
            contactd_emulator::ScriptStep::FriOpen { seq: None },
            contactd_emulator::ScriptStep::Wait { seconds: 0.4 },
            contactd_emulator::ScriptStep::FriClose,
        ],
        ..EmulatorConfig::default()
    };
    cfg.faults
        .apply_spec(
            "seed=7,loss=0.05,dup=0.03,corrupt=0.04,truncate=0.02,wrong_id=0.02,foreign=0.03",
        )
        .unwrap();
    let emu = Emulator::new(cfg, run(1000, 1000.0)).unwrap();
    let report = emu
        .run_blocking(remote.local_addr(), Duration::from_secs(10))
        .unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let s = remote.stop().unwrap();
    let f = report.faults;
    assert!(
        f.foreign > 0 && f.corrupted() > 0 && f.duplicated > 0,
        "{f:?}"
    );
    assert_eq!(s.foreign_dropped, f.foreign);
    assert_eq!(s.rejected(RejectReason::TooShort), f.truncated);
    assert_eq!(s.rejected(RejectReason::DatagramId), f.wrong_id);
    assert_eq!(
        s.rejected(RejectReason::PacketSize),
        f.corrupted_packet_size
    );
    assert_eq!(s.rejected(RejectReason::State), f.corrupted_state);
    assert_eq!(s.rejected(RejectReason::Quality), f.corrupted_quality);
    assert_eq!(s.rejected(RejectReason::NonFinite), f.corrupted_nan);
    assert_eq!(s.duplicates, f.duplicated);
    assert_eq!(s.received, f.delivered - f.foreign);
    assert_eq!(report.foreign_answered, 0);
    assert_eq!(report.send_errors, 0);
}

#[test]
fn spawned_emulator_stops_on_request() {
    let remote = spawn_min_remote(local(), RemoteConfig::default()).unwrap();
    let cfg = EmulatorConfig {
        period_ms: 2,
        at_end: contactd_emulator::config::AtEnd::Loop,
        ..EmulatorConfig::default()
    };
    let handle = Emulator::new(cfg, run(100, 500.0))
        .unwrap()
        .spawn(remote.local_addr(), Duration::from_secs(30))
        .unwrap();
    assert_eq!(
        handle.local_addr().ip(),
        std::net::IpAddr::from([127, 0, 0, 1])
    );
    std::thread::sleep(Duration::from_millis(200));
    assert!(!handle.is_finished());
    let report = handle.stop_and_join().unwrap();
    let _ = remote.stop().unwrap();
    assert!(report.duration_s < 5.0);
    assert!(report.sent > 30, "{}", report.summary());
    assert!(report.answered > 0);
}

/// A remote that answers every measurement correctly but `delay` after it arrived.
fn spawn_slow_remote(delay: Duration) -> (SocketAddr, std::thread::JoinHandle<()>) {
    use contactd_fri::session::{Session, SessionConfig};
    use contactd_fri::wire::{CMD_LEN, MsrRepr};
    use std::collections::VecDeque;
    use std::time::Instant;

    let socket = std::net::UdpSocket::bind(local()).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(1)))
        .unwrap();
    let addr = socket.local_addr().unwrap();
    let thread = std::thread::spawn(move || {
        let mut session = Session::new(SessionConfig::default());
        let epoch = Instant::now();
        let mut queue: VecDeque<(Instant, [u8; CMD_LEN], SocketAddr)> = VecDeque::new();
        let mut buf = [0u8; 2048];
        let mut idle_since = Instant::now();
        // Ends after a second without measurements and nothing left to send.
        while !(queue.is_empty() && idle_since.elapsed() > Duration::from_secs(1)) {
            if let Ok((n, from)) = socket.recv_from(&mut buf) {
                idle_since = Instant::now();
                if let Ok(msr) = MsrRepr::parse(&buf[..n]) {
                    let now = epoch.elapsed();
                    let _ = session.on_measurement(now, &msr);
                    let mut reply = [0u8; CMD_LEN];
                    if session.poll_transmit(now, &mut reply).is_some() {
                        queue.push_back((Instant::now() + delay, reply, from));
                    }
                    while session.poll_event().is_some() {}
                }
            }
            while queue
                .front()
                .is_some_and(|(due, _, _)| *due <= Instant::now())
            {
                let (_, reply, to) = queue.pop_front().unwrap();
                socket.send_to(&reply, to).unwrap();
            }
        }
    });
    (addr, thread)
}

#[test]
fn replies_still_in_flight_when_the_run_ends_are_judged() {
    // Every reply is 25 ms late at a 10 ms period: the last two or three are still on their way
    // when the KRL program closes the interface, and must be counted all the same.
    let (addr, remote) = spawn_slow_remote(Duration::from_millis(25));
    let cfg = EmulatorConfig {
        period_ms: 10,
        script: vec![
            contactd_emulator::ScriptStep::FriOpen { seq: None },
            contactd_emulator::ScriptStep::Wait { seconds: 0.2 },
            contactd_emulator::ScriptStep::FriClose,
        ],
        ..EmulatorConfig::default()
    };
    let report = Emulator::new(cfg, run(100, 100.0))
        .unwrap()
        .run_blocking(addr, Duration::from_secs(10))
        .unwrap();
    remote.join().unwrap();
    assert!(report.script.completed, "{}", report.summary());
    // About 20 sent; a loaded machine may skip a tick of the grid (a clean-clone CI run sent
    // 19 with one overrun).
    assert!(report.sent >= 10, "{}", report.summary());
    assert_eq!(report.answered, report.sent, "{}", report.summary());
    assert_eq!(report.answered_in_time, 0, "{}", report.summary());
    assert_eq!(
        report.violations.total(),
        report.violations.late_reply,
        "{}",
        report.summary()
    );
}
