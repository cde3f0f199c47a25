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
