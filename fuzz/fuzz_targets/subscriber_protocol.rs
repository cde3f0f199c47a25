//! The subscriber protocol (docs/subscriber-protocol.md) on hostile input.
//!
//! Mode 0 — every parser on the raw bytes: never panics; whatever parses re-emits to bytes that
//! parse to the same value; a binary SAMPLE survives binary → JSON → binary.
//!
//! Mode 1 — the sans-IO control plane (`Control::on_datagram`) fed a script of datagrams from
//! allowed and foreign sources, raw or built from templates (so the fuzzer reaches leases,
//! renewals, expiry and a full table): **no reply is ever larger than its request**, STATUS
//! answers fit too, the lease table never exceeds its capacity, and foreign sources never change
//! it.
#![no_main]

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;

use contactd_subscriber::Encoding;
use contactd_daemon::publish::control::{Control, ControlConfig, Outcome};
use contactd_subscriber::protocol::{
    ACK_MAX_LEN, AckRepr, NakRepr, Request, RequestBody, SAMPLE_LEN, SAMPLE_PRIOR_LEN, SampleRepr,
    SubscribeRepr, parse_status_reply,
};
use contactd_daemon::publish::subscriptions::TableConfig;
use contactd_subscriber::health::{HEALTH_LEN, HealthRepr};
use libfuzzer_sys::fuzz_target;

fn parsers(data: &[u8]) {
    if let Ok(h) = HealthRepr::parse(data) {
        let mut buf = [0u8; HEALTH_LEN];
        h.emit(&mut buf);
        let again = HealthRepr::parse(&buf).expect("emitted HEALTH parses");
        assert!(again.same_bits(&h));
    }
    let _ = HealthRepr::from_json(data);
    if let Ok(req) = Request::parse(data) {
        let mut buf = vec![0u8; req.padded_len().max(data.len())];
        let n = req
            .emit(&mut buf, data.len())
            .expect("buffer sized by padded_len");
        assert_eq!(
            Request::parse(&buf[..n]).expect("emitted request parses"),
            req
        );
    }
    if let Ok(ack) = AckRepr::parse(data) {
        let mut buf = [0u8; ACK_MAX_LEN];
        let n = ack.emit(&mut buf).expect("an ACK fits ACK_MAX_LEN");
        let again = AckRepr::parse(&buf[..n]).expect("emitted ACK parses");
        let mut buf2 = [0u8; ACK_MAX_LEN];
        let n2 = again.emit(&mut buf2).expect("an ACK fits ACK_MAX_LEN");
        assert_eq!(
            &buf[..n],
            &buf2[..n2],
            "ACK emit -> parse -> emit is not stable"
        );
        assert_eq!(again.lease_id, ack.lease_id);
    }
    if let Ok(nak) = NakRepr::parse(data) {
        let mut buf = [0u8; 20];
        let n = nak.emit(&mut buf).expect("a NAK fits 20 bytes");
        assert_eq!(NakRepr::parse(&buf[..n]).expect("emitted NAK parses"), nak);
    }
    let _ = parse_status_reply(data);
    if let Ok(s) = SampleRepr::parse(data) {
        let mut buf = [0u8; SAMPLE_LEN];
        s.emit(&mut buf);
        let again = SampleRepr::parse(&buf).expect("emitted SAMPLE parses");
        let mut buf2 = [0u8; SAMPLE_LEN];
        again.emit(&mut buf2);
        assert_eq!(buf, buf2, "SAMPLE emit -> parse -> emit is not stable");
        // SAMPLE_PRIOR (encoding 2) is as stable, and its prior block survives a round trip.
        let mut p1 = [0u8; SAMPLE_PRIOR_LEN];
        s.emit_prior(&mut p1);
        let again = SampleRepr::parse(&p1).expect("emitted SAMPLE_PRIOR parses");
        let mut p2 = [0u8; SAMPLE_PRIOR_LEN];
        again.emit_prior(&mut p2);
        assert_eq!(p1, p2, "SAMPLE_PRIOR emit -> parse -> emit is not stable");
        assert_eq!(
            &p1[8..SAMPLE_LEN],
            &buf[8..],
            "SAMPLE_PRIOR starts with the SAMPLE body"
        );
        // The JSON encoding carries every integer field of the binary one.
        let phases: Vec<String> = (0..8).map(|i| format!("phase{i}")).collect();
        let mut json = Vec::new();
        s.write_json(&phases, &mut json);
        let j = SampleRepr::from_json(&json).expect("written JSON sample parses");
        assert_eq!(
            (
                j.seq,
                j.recv_realtime_ns,
                j.fri_seq,
                j.flags,
                j.truth_phase,
                j.missing_before
            ),
            (
                s.seq,
                s.recv_realtime_ns,
                s.fri_seq,
                s.flags,
                s.truth_phase,
                s.missing_before
            )
        );
        assert_eq!(
            (j.n_phases, j.decision, j.decision_filtered, j.valid),
            (s.n_phases, s.decision, s.decision_filtered, s.valid)
        );
        assert_eq!(
            j.prior.map(|p| p.flags),
            s.prior.map(|p| p.flags),
            "the JSON prior object carries the prior flags"
        );
    }
    if let Ok(s) = SampleRepr::from_json(data) {
        let mut buf = [0u8; SAMPLE_LEN];
        s.emit(&mut buf);
        let _ = SampleRepr::parse(&buf).expect("a JSON sample re-encodes as a valid SAMPLE");
        let mut p = [0u8; SAMPLE_PRIOR_LEN];
        s.emit_prior(&mut p);
        let back = SampleRepr::parse(&p).expect("a JSON sample re-encodes as a valid SAMPLE_PRIOR");
        if let (Some(a), Some(b)) = (s.prior, back.prior) {
            assert!(a.same_bits(&b), "prior block round trip");
        }
    }
}

/// Sources: four allowed ports on 127.0.0.1, one allowed IPv4-mapped IPv6, three foreign.
fn source(b: u8) -> SocketAddr {
    let port = 40000 + u16::from(b & 3);
    match (b >> 2) & 7 {
        0..=3 => SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port),
        4 => SocketAddr::new(IpAddr::V6(Ipv4Addr::LOCALHOST.to_ipv6_mapped()), port),
        5 => SocketAddr::new(IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2)), port),
        6 => SocketAddr::new(IpAddr::V4(Ipv4Addr::new(10, 1, 2, 3)), port),
        _ => SocketAddr::new("::1".parse().expect("literal"), port),
    }
}

fn control_plane(mut script: &[u8]) {
    let table = TableConfig {
        capacity: 3,
        default_lease: Duration::from_millis(900),
        min_lease: Duration::from_millis(200),
        max_lease: Duration::from_secs(3),
        pending_timeout: Duration::from_millis(500),
        default_decimation: 1,
        max_decimation: 100,
        default_encoding: Encoding::Binary,
    };
    let allow = vec!["127.0.0.1/32".parse().expect("literal")];
    let phases: Vec<String> = ["approach", "contact", "x".repeat(60).as_str()]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut control = Control::new(
        ControlConfig {
            allow,
            nak_rate_per_s: 50,
        },
        table,
        phases,
        [1, 2],
    );
    let mut now = Duration::ZERO;
    let mut reply = [0u8; ACK_MAX_LEN];
    let mut last_lease = 0u64;
    let mut status = Vec::new();
    let mut steps = 0u64;
    let mut datagram = vec![0u8; 2048];
    // Each step: [op, source, dt (10 ms units), a, b, c] + for raw datagrams `len` bytes.
    while let Some((h, rest)) = script.split_first_chunk::<6>() {
        script = rest;
        let src = source(h[1]);
        now += Duration::from_millis(u64::from(h[2]) * 10);
        let id = u32::from(h[3]);
        let lease_id = if h[5] & 1 == 0 {
            last_lease
        } else {
            u64::from(h[4])
        };
        let len = match h[0] % 8 {
            // Raw bytes from the input.
            0 | 1 => {
                let n = (usize::from(h[3]) | (usize::from(h[4] & 3) << 8)).min(script.len());
                datagram[..n].copy_from_slice(&script[..n]);
                script = &script[n..];
                n
            }
            op => {
                let body = match op {
                    2 => RequestBody::Subscribe(SubscribeRepr {
                        encoding: Encoding::from_code(h[4] % 3),
                        filter: h[4] >> 7,
                        decimation: u16::from(h[4] >> 1),
                        lease_ms: u32::from(h[5]) * 20,
                        options: h[5] & 1,
                    }),
                    3 | 4 => RequestBody::Renew { lease_id },
                    5 => RequestBody::Unsubscribe { lease_id },
                    _ => RequestBody::Status,
                };
                let req = Request {
                    request_id: id,
                    body,
                };
                // Sometimes cut short: the padding rule and the guard must still hold.
                let pad = if op == 7 { usize::from(h[5]) * 8 } else { 0 };
                let n = req.emit(&mut datagram, pad).expect("2048 B buffer");
                if h[5] & 0x80 != 0 { n / 2 } else { n }
            }
        };
        let data = &datagram[..len];
        let allowed = control.allowed(src.ip());
        let before: Vec<(u64, bool)> = control
            .table()
            .iter()
            .map(|l| (l.id, l.confirmed))
            .collect();
        let out = control.on_datagram(now, src, data, &mut reply);
        steps += 1;
        match out {
            Outcome::Ignored => {}
            Outcome::Reply(n) => {
                assert!(n <= len, "reply of {n} B to a {len} B request");
                if let Ok(ack) = AckRepr::parse(&reply[..n]) {
                    assert!(allowed, "ACK to a foreign source");
                    last_lease = ack.lease_id;
                } else {
                    let nak = NakRepr::parse(&reply[..n]).expect("a reply is an ACK or a NAK");
                    let _ = nak;
                }
            }
            Outcome::Status {
                request_id,
                request_len,
            } => {
                assert!(allowed, "STATUS answered to a foreign source");
                assert_eq!(request_len, len);
                let json = vec![b'x'; usize::from(h[4]) * 4];
                if let Some(n) =
                    control.status_reply(now, request_id, request_len, &json, &mut status)
                {
                    assert!(n <= len, "status answer of {n} B to a {len} B request");
                    assert!(n <= status.len());
                }
            }
        }
        if !allowed {
            let after: Vec<(u64, bool)> = control
                .table()
                .iter()
                .map(|l| (l.id, l.confirmed))
                .collect();
            assert_eq!(before, after, "a foreign source changed the lease table");
        }
        if h[0] & 0x40 != 0 {
            control.on_timeout(now);
        }
        assert!(control.table().len() <= control.table().capacity());
        assert!(
            control
                .table()
                .iter()
                .all(|l| l.id != 0 && l.decimation >= 1)
        );
        assert_eq!(control.counters().datagrams, steps);
    }
}

fuzz_target!(|data: &[u8]| {
    match data.split_first() {
        Some((&m, rest)) if m & 1 == 1 => control_plane(rest),
        Some((_, rest)) => parsers(rest),
        None => {}
    }
});
