//! Proves the per-cycle path allocates nothing: real loopback receive → parse → session step →
//! poll_transmit → send → poll_event, under a counting global allocator.
//!
//! The only test in this binary; allocations are counted per thread (a thread-local switch), so
//! the test harness's own threads cannot disturb the count.

use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::time::Duration;

use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::socket::{FriSocket, RECV_BUF_LEN, SocketOptions};
use contactd_fri::wire::{CMD_LEN, CmdRepr, FriState, MSR_LEN, MsrRepr};

#[global_allocator]
static GLOBAL: contactd_test_support::CountingAllocator = contactd_test_support::CountingAllocator;

#[test]
fn cycle_path_allocates_nothing() {
    contactd_test_support::assert_installed();

    let localhost = SocketAddr::from((Ipv4Addr::LOCALHOST, 0));
    let fri = FriSocket::bind(
        localhost,
        &SocketOptions {
            read_timeout: Some(Duration::from_secs(2)),
            allow: vec![IpAddr::V4(Ipv4Addr::LOCALHOST).into()],
            ..SocketOptions::default()
        },
    )
    .unwrap();
    let to = fri.local_addr().unwrap();
    let krc = UdpSocket::bind(localhost).unwrap();
    krc.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut session = Session::new(SessionConfig::default());
    // A second sender on the controller's host (another port): refused by `admit`.
    let intruder = UdpSocket::bind(localhost).unwrap();
    let mut intruders = 0u64;

    let mut msr = MsrRepr::default();
    let mut msr_buf = [0u8; MSR_LEN];
    let mut rx = [0u8; RECV_BUF_LEN];
    let mut tx = [0u8; CMD_LEN];
    let mut back = [0u8; 1024];
    let mut events = 0u64;
    let mut replies = 0u64;

    let mut cycle = |i: u32| {
        // Controller side: vary the counter (gaps, duplicates) and the state (events).
        msr.send_seq = match i % 50 {
            10 => msr.send_seq.wrapping_add(3),
            20 => msr.send_seq,
            _ => msr.send_seq.wrapping_add(1),
        };
        msr.state = if (i / 100).is_multiple_of(2) {
            FriState::Mon
        } else {
            FriState::Cmd
        };
        msr.set_wrench([i as f32, 0.0, 0.0, 0.0, 0.0, 1.0]);
        msr.emit(&mut msr_buf);
        if i % 7 == 3 {
            intruder.send_to(&msr_buf, to).unwrap();
        }
        krc.send_to(&msr_buf, to).unwrap();

        // Remote side: the real cycle (the intruder's datagram, sent first, is refused unparsed).
        let now = Duration::from_millis(u64::from(i));
        let (n, from) = loop {
            let (n, from) = fri.recv(&mut rx).unwrap().unwrap();
            if session.admit(from) {
                break (n, from);
            }
            intruders += 1;
        };
        let parsed = MsrRepr::parse(&rx[..n]).unwrap();
        let accepted = session.on_measurement_from(now, from, &parsed).unwrap();
        if let Some(len) = session.poll_transmit(now, &mut tx) {
            fri.send_to(&tx[..len], from).unwrap();
            replies += 1;
            let (m, _) = krc.recv_from(&mut back).unwrap();
            let cmd = CmdRepr::parse(&back[..m]).unwrap();
            assert_eq!(cmd.refl_seq, parsed.send_seq);
        } else {
            assert!(!accepted.is_fresh());
        }
        while let Some(e) = session.poll_event() {
            let _ = std::hint::black_box(e);
            events += 1;
        }
        let _ = session.poll_timeout();
        session.on_timeout(now);
    };

    for i in 0..200 {
        cycle(i); // warm-up: lazy statics, socket paths
    }
    let ((), counts) = contactd_test_support::count(|| {
        for i in 200..2200 {
            cycle(i);
        }
    });
    assert_eq!(counts.allocations, 0, "allocations in 2000 cycles");
    assert!(events > 40, "events were exercised ({events})");
    assert!(replies > 1900);
    assert!(session.counters().duplicates >= 40);
    assert!(session.counters().gaps >= 40);
    assert!(
        intruders > 250,
        "the other source was exercised ({intruders})"
    );
    assert_eq!(session.counters().other_source, intruders);
    assert_eq!(session.counters().restarts, 0);
}
