//! Source pinning (`session.rs` module doc, "Source pinning"; `docs/fri-protocol.md` §1): one
//! session, one controller source; other sources are refused unparsed and unanswered.

use core::time::Duration;
use std::net::SocketAddr;

use contactd_fri::session::{Accepted, Event, Session, SessionConfig};
use contactd_fri::wire::{CMD_LEN, CmdRepr, MsrRepr};

const MS: Duration = Duration::from_millis(1);

fn msr(seq: u16) -> MsrRepr {
    MsrRepr {
        send_seq: seq,
        desired_msr_sample_time: 0.001,
        desired_cmd_sample_time: 0.001,
        ..MsrRepr::default()
    }
}

fn addr(s: &str) -> SocketAddr {
    s.parse().unwrap()
}

/// Feeds one datagram the way the daemon does: admit, then parse, then step and reply.
fn feed(s: &mut Session, now: Duration, from: SocketAddr, m: &MsrRepr) -> Option<CmdRepr> {
    if !s.admit(from) {
        return None;
    }
    let a = s.on_measurement_from(now, from, m)?;
    let mut buf = [0u8; CMD_LEN];
    let reply = s
        .poll_transmit(now, &mut buf)
        .map(|n| CmdRepr::parse(&buf[..n]).unwrap());
    assert_eq!(reply.is_some(), a.is_fresh());
    reply
}

#[test]
fn other_ports_of_the_same_host_never_reach_the_session() {
    let krc = addr("10.0.0.5:6000");
    let mut s = Session::new(SessionConfig::default());
    let mut own_seq = None;
    for i in 0..2000u16 {
        let now = MS * u32::from(i);
        let reply = feed(&mut s, now, krc, &msr(i)).expect("every real measurement is answered");
        assert_eq!(reply.refl_seq, i);
        if let Some(prev) = own_seq {
            assert_eq!(reply.send_seq, u16::wrapping_add(prev, 1), "own counter +1");
        }
        // Hostile datagrams between two real ones: same IP, other ports, counters far ahead,
        // just ahead, equal and behind.
        for (k, off) in [1u16, 2, 500, 30_000, 65_535, 0].iter().enumerate() {
            let from = SocketAddr::new(krc.ip(), 7000 + (i % 200) * 6 + k as u16);
            assert!(feed(&mut s, now, from, &msr(i.wrapping_add(*off))).is_none());
        }
        own_seq = Some(reply.send_seq);
    }
    let c = s.counters();
    assert_eq!(c.restarts, 0);
    assert_eq!(c.accepted, 2000);
    assert_eq!(c.replies, 2000);
    assert_eq!((c.duplicates, c.reordered, c.gaps), (0, 0, 0));
    assert_eq!(c.other_source, 2000 * 6);
    assert_eq!(s.peer(), Some(krc));
    assert_eq!(s.last_other_source().map(|a| a.ip()), Some(krc.ip()));
}

#[test]
fn a_new_port_is_taken_up_only_after_the_controller_was_lost() {
    let old = addr("10.0.0.5:6000");
    let new = addr("10.0.0.5:6001");
    let mut s = Session::new(SessionConfig::default());
    for i in 0..10u16 {
        assert!(feed(&mut s, MS * u32::from(i), old, &msr(i)).is_some());
    }
    // The new source, while the old one is alive: refused.
    assert!(feed(&mut s, MS * 10, new, &msr(0)).is_none());
    assert_eq!(s.counters().other_source, 1);
    // Silence: the watchdog fires three periods after the last measurement.
    let deadline = s.poll_timeout().unwrap();
    s.on_timeout(deadline);
    assert!(s.is_lost());
    while s.poll_event().is_some() {}
    // The restarted controller on a new port is taken up, as a new session (Restart), even
    // though its counter happens to continue the old one.
    let now = deadline + MS * 50;
    assert!(s.admit(new));
    assert_eq!(
        s.on_measurement_from(now, new, &msr(10)),
        Some(Accepted::Restart { previous: 9 })
    );
    let mut buf = [0u8; CMD_LEN];
    assert!(s.poll_transmit(now, &mut buf).is_some());
    let mut events = Vec::new();
    while let Some(e) = s.poll_event() {
        events.push(e);
    }
    assert!(events.contains(&Event::ControllerRestarted {
        previous: 9,
        got: 10
    }));
    assert_eq!(s.peer(), Some(new));
    // Now the old port is the other source.
    assert!(feed(&mut s, now + MS, old, &msr(11)).is_none());
    assert!(feed(&mut s, now + MS, new, &msr(11)).is_some());
    assert_eq!(s.counters().restarts, 1);
}

#[test]
fn the_same_port_after_silence_continues_its_counters() {
    let krc = addr("10.0.0.5:6000");
    let mut s = Session::new(SessionConfig::default());
    let _ = feed(&mut s, Duration::ZERO, krc, &msr(1));
    let deadline = s.poll_timeout().unwrap();
    s.on_timeout(deadline);
    assert_eq!(
        s.on_measurement_from(deadline, krc, &msr(2)),
        Some(Accepted::Next)
    );
}

#[test]
fn a_pinned_controller_is_the_only_source_ever() {
    let pinned = addr("192.168.1.20:49001");
    let mut s = Session::new(SessionConfig {
        controller: Some(pinned),
        ..SessionConfig::default()
    });
    // Before the pinned controller ever sent: others are refused anyway.
    assert!(!s.admit(addr("192.168.1.20:49002")));
    assert!(feed(&mut s, Duration::ZERO, pinned, &msr(5)).is_some());
    let deadline = s.poll_timeout().unwrap();
    s.on_timeout(deadline);
    assert!(s.is_lost());
    // Lost, and still only the pinned one.
    assert!(!s.admit(addr("192.168.1.21:49001")));
    assert!(feed(&mut s, deadline, pinned, &msr(6)).is_some());
    assert_eq!(s.counters().other_source, 2);
    assert_eq!(s.counters().restarts, 0);
}

#[test]
fn ipv4_mapped_sources_are_the_same_source() {
    let v4 = addr("127.0.0.1:5000");
    let mapped = addr("[::ffff:127.0.0.1]:5000");
    let mut s = Session::new(SessionConfig {
        controller: Some(v4),
        ..SessionConfig::default()
    });
    assert!(s.admit(mapped));
    assert!(!s.admit(addr("[::ffff:127.0.0.1]:5001")));
    assert_eq!(
        s.on_measurement_from(Duration::ZERO, mapped, &msr(0)),
        Some(Accepted::First)
    );
}
