//! The thin socket layer on real UDP sockets on 127.0.0.1.

use core::time::Duration;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};

use contactd_fri::session::{Accepted, Session, SessionConfig};
use contactd_fri::socket::{FriSocket, RECV_BUF_LEN, SocketOptions};
use contactd_fri::wire::{CMD_LEN, CmdRepr, MSR_LEN, MsrRepr, RejectReason};

const LOCAL: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

fn opts() -> SocketOptions {
    SocketOptions {
        read_timeout: Some(Duration::from_millis(500)),
        ..SocketOptions::default()
    }
}

fn bind(o: &SocketOptions) -> FriSocket {
    FriSocket::bind(SocketAddr::new(LOCAL, 0), o).expect("bind loopback")
}

/// A little "controller": sends measurements, reads the replies.
fn controller() -> UdpSocket {
    let c = UdpSocket::bind((LOCAL, 0)).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    c
}

#[test]
fn loopback_session_reflects_counter_across_wrap() {
    let fri = bind(&opts());
    let to = fri.local_addr().unwrap();
    assert_eq!(to.ip(), LOCAL);
    let krc = controller();
    let mut session = Session::new(SessionConfig::default());
    let mut rx = [0u8; RECV_BUF_LEN];
    let mut tx = [0u8; CMD_LEN];
    let mut msr_buf = [0u8; MSR_LEN];
    for (i, seq) in [65533u16, 65534, 65535, 0, 1].into_iter().enumerate() {
        let m = MsrRepr {
            send_seq: seq,
            timestamp: i as f32 * 0.01,
            ..MsrRepr::default()
        };
        m.emit(&mut msr_buf);
        krc.send_to(&msr_buf, to).unwrap();

        let (n, from) = fri.recv(&mut rx).unwrap().expect("measurement arrives");
        assert_eq!(n, MSR_LEN);
        assert_eq!(from, krc.local_addr().unwrap());
        let parsed = MsrRepr::parse(&rx[..n]).unwrap();
        let now = Duration::from_millis(10 * i as u64);
        let a = session.on_measurement(now, &parsed);
        assert!(a == Accepted::First || a == Accepted::Next, "{a:?}");
        let len = session.poll_transmit(now, &mut tx).unwrap();
        assert_eq!(fri.send_to(&tx[..len], from).unwrap(), CMD_LEN);

        let mut back = [0u8; 1024];
        let (n, src) = krc.recv_from(&mut back).unwrap();
        assert_eq!(src, to, "reply comes from the FRI port");
        assert_eq!(n, CMD_LEN);
        let cmd = CmdRepr::parse(&back[..n]).unwrap();
        assert_eq!(cmd.refl_seq, seq);
        assert_eq!(cmd.send_seq, i as u16);
    }
    assert_eq!(fri.foreign_dropped(), 0);
}

#[test]
fn recv_times_out_with_none() {
    let fri = bind(&SocketOptions {
        read_timeout: Some(Duration::from_millis(20)),
        ..SocketOptions::default()
    });
    let mut rx = [0u8; RECV_BUF_LEN];
    assert!(fri.recv(&mut rx).unwrap().is_none());
}

#[test]
fn allow_list_drops_and_counts_foreign_datagrams() {
    let fri = bind(&SocketOptions {
        allow: vec![IpAddr::V4(Ipv4Addr::new(192, 168, 0, 150)).into()],
        ..opts()
    });
    assert_eq!(fri.allow_list().len(), 1);
    let krc = controller();
    let mut buf = [0u8; MSR_LEN];
    MsrRepr::default().emit(&mut buf);
    krc.send_to(&buf, fri.local_addr().unwrap()).unwrap();
    krc.send_to(&buf, fri.local_addr().unwrap()).unwrap();
    let mut rx = [0u8; RECV_BUF_LEN];
    assert!(fri.recv(&mut rx).unwrap().is_none());
    assert!(fri.recv(&mut rx).unwrap().is_none());
    assert_eq!(fri.foreign_dropped(), 2);

    let fri = bind(&SocketOptions {
        allow: vec![LOCAL.into()],
        ..opts()
    });
    krc.send_to(&buf, fri.local_addr().unwrap()).unwrap();
    assert!(fri.recv(&mut rx).unwrap().is_some());
    assert_eq!(fri.foreign_dropped(), 0);
}

/// r-dual-stack-allow: on a `[::]` socket an IPv4 controller arrives as ::ffff:127.0.0.1 and was
/// dropped as foreign although 127.0.0.1 was on the allow-list (found by issue 8's hostile-peer
/// tests, `tests/tests/reliability_hostile.rs`).
#[test]
fn allow_list_matches_ipv4_mapped_sources_on_a_dual_stack_socket() {
    let fri = FriSocket::bind(
        "[::]:0".parse().unwrap(),
        &SocketOptions {
            allow: vec![LOCAL.into()],
            ..opts()
        },
    )
    .expect("bind [::]");
    let port = fri.local_addr().unwrap().port();
    let mut buf = [0u8; MSR_LEN];
    MsrRepr::default().emit(&mut buf);
    let mut rx = [0u8; RECV_BUF_LEN];
    controller().send_to(&buf, (LOCAL, port)).unwrap();
    let (n, from) = fri
        .recv(&mut rx)
        .unwrap()
        .expect("the allowed controller is received");
    assert_eq!((n, from.ip().to_canonical()), (MSR_LEN, LOCAL));
    let other = UdpSocket::bind((Ipv4Addr::new(127, 0, 0, 2), 0)).unwrap();
    other.send_to(&buf, (LOCAL, port)).unwrap();
    assert!(fri.recv(&mut rx).unwrap().is_none());
    assert_eq!(fri.foreign_dropped(), 1);
}

#[test]
fn oversized_datagram_is_seen_as_oversized() {
    let fri = bind(&opts());
    let krc = controller();
    let mut big = [0u8; 1000];
    let mut buf = [0u8; MSR_LEN];
    MsrRepr::default().emit(&mut buf);
    big[..MSR_LEN].copy_from_slice(&buf);
    krc.send_to(&big, fri.local_addr().unwrap()).unwrap();
    let mut rx = [0u8; RECV_BUF_LEN];
    let (n, _) = fri.recv(&mut rx).unwrap().unwrap();
    assert_eq!(n, 1000);
    assert_eq!(
        MsrRepr::parse(&rx[..n]).unwrap_err().kind(),
        RejectReason::Oversized
    );
}

#[test]
fn options_are_applied() {
    let fri = bind(&SocketOptions {
        tos: Some(0xb8),
        priority: Some(5),
        ..opts()
    });
    let s = socket2::SockRef::from(fri.as_std());
    assert_eq!(s.tos_v4().unwrap(), 0xb8);
    assert!(s.reuse_address().unwrap());
    assert_eq!(s.read_timeout().unwrap(), Some(Duration::from_millis(500)));
    #[cfg(target_os = "linux")]
    assert_eq!(s.priority().unwrap(), 5);
}

#[test]
fn bind_error_names_the_address() {
    let first = bind(&SocketOptions {
        reuse_address: false,
        ..opts()
    });
    let addr = first.local_addr().unwrap();
    let e = FriSocket::bind(
        addr,
        &SocketOptions {
            reuse_address: false,
            ..opts()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains(&addr.to_string()), "{e}");
    assert!(e.to_string().contains("bind"), "{e}");
}
