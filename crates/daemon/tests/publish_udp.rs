//! The publisher over real UDP sockets on 127.0.0.1 (and 127.0.0.2 as a foreign source):
//! subscribe, both encodings, renew, expiry, unsubscribe, limits, allow-list, malformed input,
//! floods, the amplification rule, decimation, static destinations, the status query and the
//! behaviour prior's encodings (SAMPLE_PRIOR, the JSON `prior` object).
// Tests and benchmarks drive real threads and real time; clippy.toml's rules are for the
// daemon's own code.
#![allow(clippy::disallowed_methods)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use contactd_classifier::Output;
use contactd_daemon::clock;
use contactd_daemon::publish::{
    Publisher, PublisherHandle, RawPublish, StaticDestination, StatusFn,
};
use contactd_daemon::sample::{ClassifiedSample, WrenchSample, flags};
use contactd_daemon::telemetry::Snapshot;
use contactd_fri::wire::{FriQuality, FriState};
use contactd_subscriber::client::{ClientError, Message, SubscribeOptions, Subscriber, status};
use contactd_subscriber::protocol::{
    self, AckRepr, Encoding, NakReason, NakRepr, Request, RequestBody, SampleRepr, SubscribeRepr,
};

const PHASES: [&str; 3] = ["approach", "contact", "insertion"];

/// A deterministic sample for daemon sequence `seq`: decisions and truth are functions of it.
fn sample(seq: u64) -> ClassifiedSample {
    let mut out = Output {
        n_phases: 3,
        decision: (seq % 3) as u8,
        decision_filtered: ((seq / 2) % 3) as u8,
        margin: seq as f64 * 0.5,
        margin_filtered: 1.25,
        // The best log-likelihood below, as the classifier defines it.
        novelty: -1.0,
        unknown: seq.is_multiple_of(5),
        valid: true,
        ..Default::default()
    };
    for i in 0..3 {
        out.log_likelihood[i] = -(i as f64) - 1.0;
        out.posterior[i] = if i == out.decision as usize { 0.8 } else { 0.1 };
        out.posterior_filtered[i] = 1.0 / 3.0;
    }
    let mut flag = if seq.is_multiple_of(7) {
        flags::GAP_FILLED
    } else {
        0
    };
    if out.unknown {
        flag |= flags::UNKNOWN_CONTACT;
    }
    ClassifiedSample {
        seq,
        sample: WrenchSample {
            fri_seq: seq as u16,
            fri_timestamp: seq as f32 * 0.001,
            recv_realtime_ns: 1_700_000_000_000_000_000 + seq,
            recv_mono_ns: clock::mono_ns(),
            reply_mono_ns: 0,
            wrench: [0.0; 6],
            state: FriState::Cmd,
            quality: FriQuality::Perfect,
            truth_phase: (seq % 3) as i32 + 1,
            missing_before: 0,
            flags: flag,
        },
        output: out,
        flags: flag,
        prior: None,
        classified_mono_ns: clock::mono_ns(),
    }
}

/// As [`sample`], with a deterministic behaviour-prior output: every third sample out of
/// contact (invalid), the others valid with values that are functions of `seq`.
fn sample_with_prior(seq: u64) -> ClassifiedSample {
    let mut c = sample(seq);
    let valid = !seq.is_multiple_of(3);
    let k = (seq % 1000) as f64;
    c.prior = Some(contactd_prior::PriorOutput {
        valid,
        in_contact: valid,
        onset: seq % 3 == 1,
        beyond_horizon: seq.is_multiple_of(5),
        time_since_contact_s: if valid { k * 0.01 } else { 0.0 },
        expected_wrench: [0.5, -0.25, k * 0.125, 0.0, 0.01, -0.02],
        expected_std: [1.0, 1.0, 2.0, 0.1, 0.1, 0.1],
        filtered_wrench: [0.0; 6],
        deviation: k * 0.5,
    });
    c
}

/// Pushes one sample per millisecond until dropped.
struct Feeder {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for Feeder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Rig {
    // Field order: the feeder stops before the publisher shuts down.
    _feeder: Feeder,
    publisher: PublisherHandle,
}

impl Rig {
    fn addr(&self) -> SocketAddr {
        self.publisher.local_addr()
    }
}

fn config() -> RawPublish {
    RawPublish {
        listen: "127.0.0.1:0".parse().unwrap(),
        allow: vec!["127.0.0.1/32".parse().unwrap()],
        nak_rate_per_s: 10_000,
        ..Default::default()
    }
}

fn start(cfg: RawPublish) -> Rig {
    start_with(cfg, sample)
}

fn start_with(cfg: RawPublish, make: fn(u64) -> ClassifiedSample) -> Rig {
    let (mut tx, rx) = rtrb::RingBuffer::<ClassifiedSample>::new(4096);
    let status: StatusFn = Arc::new(|| {
        let mut s = Snapshot::default();
        s.fri.replied = 42;
        s
    });
    let publisher = Publisher::spawn(
        &cfg.validate().unwrap(),
        PHASES.iter().map(|s| s.to_string()).collect(),
        rx,
        status,
    )
    .unwrap();
    let notifier = publisher.notifier();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let thread = std::thread::spawn(move || {
        let mut seq = 0u64;
        while !stop2.load(Ordering::Relaxed) {
            seq += 1;
            let _ = tx.push(make(seq));
            notifier.notify();
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    Rig {
        _feeder: Feeder {
            stop,
            thread: Some(thread),
        },
        publisher,
    }
}

fn opts(encoding: Encoding) -> SubscribeOptions {
    SubscribeOptions {
        encoding: Some(encoding),
        ..Default::default()
    }
}

fn next_sample(s: &mut Subscriber) -> SampleRepr {
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline {
        if let Some(Message::Sample(x)) = s.recv(Duration::from_millis(500)).unwrap() {
            return x;
        }
    }
    panic!("no sample within 3 s");
}

fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        if f() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("timed out waiting for {what}");
}

/// Sends raw bytes from `sock` and collects every reply for `wait`.
fn replies(sock: &UdpSocket, to: SocketAddr, data: &[u8], wait: Duration) -> Vec<Vec<u8>> {
    sock.send_to(data, to).unwrap();
    let mut out = Vec::new();
    let deadline = Instant::now() + wait;
    let mut buf = [0u8; 65536];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return out;
        }
        sock.set_read_timeout(Some(left)).unwrap();
        match sock.recv_from(&mut buf) {
            Ok((n, from)) if from == to => out.push(buf[..n].to_vec()),
            Ok(_) => {}
            Err(_) => return out,
        }
    }
}

fn request(body: RequestBody, pad: usize) -> Vec<u8> {
    let r = Request {
        request_id: 4242,
        body,
    };
    let mut b = vec![0u8; r.padded_len().max(pad)];
    let n = r.emit(&mut b, pad).unwrap();
    b.truncate(n);
    b
}

fn subscribe_bytes() -> Vec<u8> {
    request(RequestBody::Subscribe(SubscribeRepr::default()), 0)
}

#[test]
fn subscribe_and_receive_both_encodings() {
    let rig = start(config());
    let mut bin = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    let mut json = Subscriber::connect(rig.addr(), opts(Encoding::Json)).unwrap();
    assert_eq!(bin.phases(), PHASES);
    assert_eq!(json.encoding(), Encoding::Json);
    for s in [&mut bin, &mut json] {
        for _ in 0..20 {
            let x = next_sample(s);
            let want = protocol_of(&sample(x.seq));
            assert_eq!(x.decision, want.decision);
            assert_eq!(x.decision_filtered, want.decision_filtered);
            assert_eq!(x.truth_phase, want.truth_phase);
            assert_eq!(x.fri_seq, x.seq as u16);
            assert_eq!(x.recv_realtime_ns, 1_700_000_000_000_000_000 + x.seq);
            assert_eq!(x.n_phases, 3);
            assert_eq!(x.flags, want.flags);
            assert_eq!(x.margin, x.seq as f64 * 0.5);
            assert_eq!(x.log_likelihood[..3], [-1.0, -2.0, -3.0]);
            assert_eq!(x.posterior[x.decision as usize], 0.8);
            assert_eq!(x.state.name(), "CMD");
            assert_eq!(x.quality.name(), "PERFECT");
        }
    }
    // The JSON text is what the client exposes for `watch --json`.
    let v: serde_json::Value = serde_json::from_slice(json.last_datagram()).unwrap();
    assert_eq!(v["type"], "sample");
    assert!(PHASES.contains(&v["decision_name"].as_str().unwrap()));
    // The publisher adds a drain's sends to its counters after the datagrams are out, so a
    // fast subscriber can be ahead of the figures for a moment.
    wait_until("the sends to be counted", || {
        rig.publisher.stats().sent_datagrams >= 40
    });
    let st = rig.publisher.stats();
    assert_eq!(st.subscribers, 2);
    assert!(st.sent_datagrams >= 40);
    assert!(st.latency_ns.count >= 40);
    assert!(st.latency_ns.p50 > 0);
    assert_eq!(st.send_errors, 0);
}

fn protocol_of(c: &ClassifiedSample) -> SampleRepr {
    contactd_daemon::publish::to_wire(c)
}

#[test]
fn prior_reaches_encoding_2_and_json_but_not_v1_binary() {
    let rig = start_with(config(), sample_with_prior);
    let mut v1 = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    let mut v2 = Subscriber::connect(rig.addr(), opts(Encoding::BinaryPrior)).unwrap();
    let mut json = Subscriber::connect(rig.addr(), opts(Encoding::Json)).unwrap();
    assert_eq!(v2.encoding(), Encoding::BinaryPrior);
    let (mut valid, mut invalid) = (0, 0);
    for _ in 0..60 {
        let a = next_sample(&mut v1);
        assert_eq!(v1.last_datagram().len(), protocol::SAMPLE_LEN);
        assert_eq!(v1.last_datagram()[5], 0x10, "v1 subscribers keep kind 0x10");
        assert!(a.prior.is_none());
        let want = protocol_of(&sample_with_prior(a.seq));
        assert_eq!(
            SampleRepr {
                prior: None,
                ..want
            },
            a
        );

        let b = next_sample(&mut v2);
        assert_eq!(v2.last_datagram().len(), protocol::SAMPLE_PRIOR_LEN);
        let want = protocol_of(&sample_with_prior(b.seq));
        let (pb, pw) = (b.prior.unwrap(), want.prior.unwrap());
        assert!(pb.same_bits(&pw), "{pb:?} vs {pw:?}");
        assert_eq!(
            SampleRepr { prior: None, ..b },
            SampleRepr {
                prior: None,
                ..want
            }
        );
        if pb.valid() {
            valid += 1;
            let k = (b.seq % 1000) as f32;
            assert_eq!(pb.deviation, k * 0.5);
            assert_eq!(pb.expected_wrench[2], k * 0.125);
            assert!(pb.in_contact());
        } else {
            invalid += 1;
            assert!(pb.deviation.is_nan() && pb.expected_wrench.iter().all(|v| v.is_nan()));
            assert_eq!(pb.time_since_contact_s, 0.0);
        }

        let c = next_sample(&mut json);
        let text: serde_json::Value = serde_json::from_slice(json.last_datagram()).unwrap();
        let pj = &text["prior"];
        let want = protocol_of(&sample_with_prior(c.seq)).prior.unwrap();
        assert_eq!(pj["flags"], want.flags);
        assert_eq!(pj["valid"], want.valid());
        if want.valid() {
            assert_eq!(pj["deviation"].as_f64().unwrap() as f32, want.deviation);
            assert_eq!(
                pj["expected_wrench"][2].as_f64().unwrap() as f32,
                want.expected_wrench[2]
            );
        } else {
            assert!(pj["deviation"].is_null());
        }
        assert!(c.prior.unwrap().same_bits(&want));
    }
    assert!(
        valid > 10 && invalid > 5,
        "{valid} valid, {invalid} invalid"
    );
}

#[test]
fn without_a_prior_encoding_2_says_no_prior_and_json_has_no_prior_key() {
    let rig = start(config());
    let mut v2 = Subscriber::connect(rig.addr(), opts(Encoding::BinaryPrior)).unwrap();
    let mut json = Subscriber::connect(rig.addr(), opts(Encoding::Json)).unwrap();
    for _ in 0..10 {
        let p = next_sample(&mut v2).prior.unwrap();
        assert_eq!(p.flags, protocol::prior_flags::NO_PRIOR);
        next_sample(&mut json);
        let text: serde_json::Value = serde_json::from_slice(json.last_datagram()).unwrap();
        assert!(text.get("prior").is_none(), "{text}");
    }
}

#[test]
fn renew_keeps_a_short_lease_alive() {
    let rig = start(RawPublish {
        lease_s: 0.3,
        ..config()
    });
    let mut s = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    assert_eq!(s.lease(), Duration::from_millis(300));
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(1200) {
        next_sample(&mut s);
    }
    let st = rig.publisher.stats();
    assert_eq!(st.leases_expired, 0);
    assert!(st.control["renew"] >= 4, "{:?}", st.control);
    assert_eq!(st.subscribers, 1);
}

#[test]
fn lease_expires_without_renewal() {
    let rig = start(RawPublish {
        lease_s: 0.3,
        ..config()
    });
    let mut s = Subscriber::connect(
        rig.addr(),
        SubscribeOptions {
            auto_renew: false,
            ..opts(Encoding::Binary)
        },
    )
    .unwrap();
    next_sample(&mut s);
    wait_until("lease expiry", || rig.publisher.stats().leases_expired == 1);
    assert_eq!(rig.publisher.stats().subscribers, 0);
    // Drain what was in flight, then silence.
    while let Ok(Some(_)) = s.recv(Duration::from_millis(100)) {}
    assert_eq!(s.recv(Duration::from_millis(200)).unwrap(), None);
    // A RENEW now is refused; the client takes a new lease and says so.
    s.renew_now().unwrap();
    let m = s.recv(Duration::from_secs(2)).unwrap();
    assert!(matches!(m, Some(Message::Resubscribed { .. })), "{m:?}");
    next_sample(&mut s);
}

#[test]
fn unsubscribe_stops_the_stream() {
    let rig = start(config());
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let acks = replies(
        &sock,
        rig.addr(),
        &subscribe_bytes(),
        Duration::from_millis(200),
    );
    let ack = AckRepr::parse(&acks[0]).unwrap();
    // Pending: no samples before the confirmation.
    assert_eq!(acks.len(), 1);
    let lease_id = ack.lease_id;
    let got = replies(
        &sock,
        rig.addr(),
        &request(RequestBody::Renew { lease_id }, 0),
        Duration::from_millis(200),
    );
    assert!(got.len() > 20, "confirmed lease gets samples");
    assert!(got.iter().skip(1).all(|d| SampleRepr::parse(d).is_ok()));
    let got = replies(
        &sock,
        rig.addr(),
        &request(RequestBody::Unsubscribe { lease_id }, 0),
        Duration::from_millis(100),
    );
    assert!(
        got.iter().any(|d| AckRepr::parse(d).is_ok()),
        "UNSUBSCRIBE acknowledged"
    );
    assert_eq!(rig.publisher.stats().subscribers, 0);
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; 1024];
    assert!(
        sock.recv(&mut buf).is_err(),
        "no datagram after UNSUBSCRIBE"
    );

    // `close` through the client library does the same.
    let s = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    assert_eq!(rig.publisher.stats().subscribers, 1);
    s.close().unwrap();
    assert_eq!(rig.publisher.stats().subscribers, 0);
    // And dropping it.
    let s = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    drop(s);
    wait_until("drop unsubscribes", || {
        rig.publisher.stats().subscribers == 0
    });
}

#[test]
fn max_subscribers_refuses_one_more() {
    let rig = start(RawPublish {
        max_subscribers: 3,
        ..config()
    });
    let subs: Vec<_> = (0..3)
        .map(|_| Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap())
        .collect();
    match Subscriber::connect(rig.addr(), opts(Encoding::Binary)) {
        Err(ClientError::Refused {
            reason: NakReason::Full,
            detail: 3,
            ..
        }) => {}
        other => panic!("expected Full, got {other:?}"),
    }
    let st = rig.publisher.stats();
    assert_eq!(st.subscribers, 3);
    assert_eq!(st.rejected["full"], 1);
    drop(subs);
    wait_until("slots free", || rig.publisher.stats().subscribers == 0);
    Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
}

#[test]
fn source_outside_allow_list_is_refused_with_a_fitting_nak() {
    let rig = start(config());
    let foreign = UdpSocket::bind("127.0.0.2:0").expect("Linux routes 127.0.0.2 on lo");
    let req = subscribe_bytes();
    let got = replies(&foreign, rig.addr(), &req, Duration::from_millis(300));
    assert_eq!(got.len(), 1, "one NAK, no ACK, no samples");
    assert!(got[0].len() <= req.len());
    assert_eq!(
        NakRepr::parse(&got[0]).unwrap().reason,
        NakReason::NotAllowed
    );
    // The client library reports it.
    let e = Subscriber::connect(
        rig.addr(),
        SubscribeOptions {
            bind: Some("127.0.0.2:0".parse().unwrap()),
            ..opts(Encoding::Binary)
        },
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            ClientError::Refused {
                reason: NakReason::NotAllowed,
                ..
            }
        ),
        "{e}"
    );
    let st = rig.publisher.stats();
    assert_eq!(st.subscribers + st.pending, 0);
    assert!(st.rejected["not_allowed"] >= 2);
}

#[test]
fn malformed_datagrams_are_counted_and_ignored() {
    let rig = start(config());
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut junk: Vec<Vec<u8>> = vec![
        vec![],
        b"CD".to_vec(),
        b"hello daemon, this is not our protocol at all".to_vec(),
        b"CDSP\x01\x10\x00\x00 a sample sent to the daemon".to_vec(),
        b"CDSP\x01\x81\x00\x00\x01\x02\x03\x04 an ACK reflected at it".to_vec(),
        b"CDSP\x01\x99\x00\x00\x01\x02\x03\x04 reply-range kind".to_vec(),
    ];
    let mut reflected = protocol_sample_bytes();
    reflected[40] = 200;
    junk.push(reflected);
    for j in &junk {
        let got = replies(&sock, rig.addr(), j, Duration::from_millis(30));
        assert!(got.is_empty(), "no answer to {j:?}");
    }
    wait_until("counters", || {
        rig.publisher.stats().control_datagrams == junk.len() as u64
    });
    let st = rig.publisher.stats();
    assert_eq!(st.malformed["truncated"], 2);
    assert_eq!(st.malformed["magic"], 1);
    assert_eq!(st.malformed["kind"], 4);
    assert_eq!(st.subscribers + st.pending, 0);
    // Still serving.
    let mut s = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    next_sample(&mut s);
}

fn protocol_sample_bytes() -> Vec<u8> {
    let mut b = [0u8; protocol::SAMPLE_LEN];
    protocol_of(&sample(1)).emit(&mut b);
    b.to_vec()
}

#[test]
fn subscribe_flood_from_many_ports_stays_bounded() {
    let rig = start(RawPublish {
        max_subscribers: 8,
        pending_timeout_s: 0.3,
        ..config()
    });
    let req = subscribe_bytes();
    let socks: Vec<UdpSocket> = (0..300)
        .map(|_| UdpSocket::bind("127.0.0.1:0").unwrap())
        .collect();
    for (i, s) in socks.iter().enumerate() {
        s.send_to(&req, rig.addr()).unwrap();
        // Paced in bursts so the kernel's receive buffer, not the daemon, is never the limit.
        if i % 20 == 19 {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    wait_until("flood handled", || {
        rig.publisher.stats().control["subscribe"] == 300
    });
    let st = rig.publisher.stats();
    assert!(st.subscribers + st.pending <= 8, "{st:?}");
    assert_eq!(st.pending, 8);
    assert_eq!(st.rejected["full"], 292);
    // Every reply fits in the request.
    let mut buf = [0u8; 2048];
    let mut answered = 0;
    for s in &socks {
        s.set_read_timeout(Some(Duration::from_millis(5))).unwrap();
        while let Ok(n) = s.recv(&mut buf) {
            assert!(n <= req.len());
            answered += 1;
        }
    }
    assert_eq!(
        answered, 300,
        "ACK or NAK for each (NAK rate limit is high here)"
    );
    // The unconfirmed flood expires and a real subscriber gets in.
    wait_until("pending expiry", || rig.publisher.stats().pending == 0);
    let mut s = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    next_sample(&mut s);
}

#[test]
fn no_reply_to_an_unaccepted_request_is_larger_than_it() {
    let rig = start(RawPublish {
        max_subscribers: 1,
        ..config()
    });
    let _holder = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    let sub = subscribe_bytes();
    let status_small = request(RequestBody::Status, 0);
    let renew_bad = request(RequestBody::Renew { lease_id: 99 }, 0);
    let mut bad_version = sub.clone();
    bad_version[4] = 9;
    let mut bad_enc = sub.clone();
    bad_enc[12] = 5;
    let cases: Vec<Vec<u8>> = vec![
        sub.clone(),          // full (local) / not allowed (foreign)
        sub[..15].to_vec(),   // too short for even a NAK
        sub[..19].to_vec(),   // one byte short of a NAK
        sub[..20].to_vec(),   // a NAK fits exactly
        sub[..200].to_vec(),  // padding too short
        status_small.clone(), // status JSON does not fit in 32 bytes
        renew_bad,            // unknown lease
        bad_version,
        bad_enc,
        vec![0u8; 1],
        b"CDSP\x01\x04\x00\x00\x01\x00\x00\x00".to_vec(), // STATUS of 12 bytes
    ];
    let local = UdpSocket::bind("127.0.0.1:0").unwrap();
    let foreign = UdpSocket::bind("127.0.0.2:0").unwrap();
    let mut replies_seen = 0;
    for sock in [&local, &foreign] {
        for c in &cases {
            for r in replies(sock, rig.addr(), c, Duration::from_millis(40)) {
                replies_seen += 1;
                assert!(
                    r.len() <= c.len(),
                    "reply of {} bytes to a {}-byte request",
                    r.len(),
                    c.len()
                );
                // Unaccepted requests only ever get NAKs.
                NakRepr::parse(&r).unwrap();
            }
        }
    }
    assert!(replies_seen >= 10, "NAKs were sent where they fit");
    let st = rig.publisher.stats();
    assert!(st.amplification_guard >= 4, "{st:?}");
    assert_eq!(st.subscribers, 1);
}

#[test]
fn decimation_sends_every_nth_sample() {
    let rig = start(config());
    let mut s = Subscriber::connect(
        rig.addr(),
        SubscribeOptions {
            decimation: 5,
            ..opts(Encoding::Binary)
        },
    )
    .unwrap();
    assert_eq!(s.decimation(), 5);
    let seqs: Vec<u64> = (0..20).map(|_| next_sample(&mut s).seq).collect();
    assert!(seqs.iter().all(|q| q % 5 == 0), "{seqs:?}");
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 5), "{seqs:?}");
    // Above the maximum is refused with the field's offset.
    match Subscriber::connect(
        rig.addr(),
        SubscribeOptions {
            decimation: 60_000,
            ..opts(Encoding::Binary)
        },
    ) {
        Err(ClientError::Refused {
            reason: NakReason::BadValue,
            detail: 14,
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn static_destination_receives_without_subscribing() {
    let rx_bin = UdpSocket::bind("127.0.0.1:0").unwrap();
    let rx_json = UdpSocket::bind("127.0.0.1:0").unwrap();
    let dest = |addr, encoding, decimation| StaticDestination {
        addr,
        encoding: Some(encoding),
        decimation: Some(decimation),
        multicast_ttl: None,
        multicast_interface: None,
        multicast_loop: None,
    };
    let rig = start(RawPublish {
        destinations: vec![
            dest(rx_bin.local_addr().unwrap(), Encoding::Binary, 1),
            dest(rx_json.local_addr().unwrap(), Encoding::Json, 2),
        ],
        ..config()
    });
    let mut buf = [0u8; 4096];
    rx_bin
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    rx_json
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut last = 0;
    for _ in 0..10 {
        let (n, from) = rx_bin.recv_from(&mut buf).unwrap();
        assert_eq!(from, rig.addr());
        let s = SampleRepr::parse(&buf[..n]).unwrap();
        assert!(s.seq > last);
        last = s.seq;
        let n = rx_json.recv(&mut buf).unwrap();
        let s = SampleRepr::from_json(&buf[..n]).unwrap();
        assert_eq!(s.seq % 2, 0);
    }
    assert_eq!(rig.publisher.stats().static_destinations, 2);
}

#[test]
fn status_query_answers_allowed_sources_only() {
    let rig = start(config());
    let v = status(rig.addr()).unwrap();
    assert_eq!(v["fri"]["replied"], 42);
    assert!(v["publisher"]["control"]["status"].as_u64().unwrap() >= 1);
    // A STATUS that cannot hold the answer gets a NAK naming the size that would.
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let small = request(RequestBody::Status, 64);
    let got = replies(&sock, rig.addr(), &small, Duration::from_millis(200));
    let nak = NakRepr::parse(&got[0]).unwrap();
    assert_eq!(nak.reason, NakReason::ReplyTooLarge);
    assert!(nak.detail as usize > 64);
    let big = request(RequestBody::Status, nak.detail as usize + 512);
    let got = replies(&sock, rig.addr(), &big, Duration::from_millis(200));
    let (id, text) = protocol::parse_status_reply(&got[0]).unwrap();
    assert_eq!(id, 4242);
    assert!(got[0].len() <= big.len());
    let v: serde_json::Value = serde_json::from_str(text).unwrap();
    assert_eq!(v["fri"]["replied"], 42);
    // Foreign: refused.
    let foreign = UdpSocket::bind("127.0.0.2:0").unwrap();
    let got = replies(&foreign, rig.addr(), &big, Duration::from_millis(200));
    assert_eq!(got.len(), 1);
    assert_eq!(
        NakRepr::parse(&got[0]).unwrap().reason,
        NakReason::NotAllowed
    );
}

#[test]
fn shutdown_returns_final_stats_and_invalid_config_is_refused() {
    let rig = start(config());
    let mut s = Subscriber::connect(rig.addr(), opts(Encoding::Binary)).unwrap();
    next_sample(&mut s);
    let Rig { _feeder, publisher } = rig;
    drop(_feeder);
    let st = publisher.shutdown();
    assert!(st.samples > 0 && st.sent_datagrams > 0);

    // A bad section never reaches the publisher: only a validated one can be handed to it.
    let e = RawPublish {
        max_subscribers: 0,
        ..config()
    }
    .validate()
    .unwrap_err();
    assert!(
        e.to_string().contains("`publish.max_subscribers` = 0"),
        "{e}"
    );
    let _ = Encoding::Json;
}

#[test]
fn python_subscriber_decodes_a_live_stream() {
    let rig = start(RawPublish {
        // Short lease so the script's renewals are exercised within the run.
        lease_s: 0.3,
        ..config()
    });
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/subscriber.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg("--daemon")
        .arg(rig.addr().to_string())
        .arg("--duration")
        .arg("1.5")
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("seq=")).collect();
    assert!(lines.len() > 300, "only {} samples", lines.len());
    for l in &lines {
        let field = |k: &str| {
            l.split_whitespace()
                .find_map(|w| w.strip_prefix(k))
                .unwrap()
                .to_owned()
        };
        let seq: u64 = field("seq=").parse().unwrap();
        let want = protocol_of(&sample(seq));
        assert_eq!(field("decision="), PHASES[want.decision as usize], "{l}");
        assert_eq!(
            field("filtered="),
            PHASES[want.decision_filtered as usize],
            "{l}"
        );
        assert_eq!(field("truth="), want.truth_phase.to_string());
        assert_eq!(field("state="), "CMD");
        assert_eq!(field("margin="), format!("{:.3}", seq as f64 * 0.5));
        assert_eq!(field("flags="), format!("{:#x}", want.flags));
        assert_eq!(
            field("unknown="),
            u8::from(want.unknown()).to_string(),
            "{l}"
        );
        assert_eq!(
            field("novelty="),
            format!("{:.3}", want.novelty.unwrap()),
            "{l}"
        );
    }
    assert!(
        lines.iter().any(|l| l.contains("unknown=1")),
        "every 5th sample is unknown contact"
    );
    let summary = stdout.lines().last().unwrap();
    assert!(
        summary.starts_with(&format!("summary received={}", lines.len())),
        "{summary}"
    );
    assert!(
        summary.ends_with("phases=approach,contact,insertion"),
        "{summary}"
    );
    let st = rig.publisher.stats();
    assert!(st.control["renew"] >= 5, "script renews: {:?}", st.control);
    assert_eq!(st.leases_expired, 0);
    wait_until("script unsubscribed", || {
        rig.publisher.stats().subscribers == 0
    });
}

#[test]
fn python_subscriber_decodes_the_prior_block() {
    let rig = start_with(config(), sample_with_prior);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/subscriber.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg("--daemon")
        .arg(rig.addr().to_string())
        .arg("--prior")
        .arg("--count")
        .arg("200")
        .arg("--duration")
        .arg("5")
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("seq=")).collect();
    assert!(lines.len() >= 100, "only {} samples", lines.len());
    for l in &lines {
        let field = |k: &str| {
            l.split_whitespace()
                .find_map(|w| w.strip_prefix(k))
                .unwrap_or_else(|| panic!("no {k} in {l}"))
                .to_owned()
        };
        let seq: u64 = field("seq=").parse().unwrap();
        let want = protocol_of(&sample_with_prior(seq)).prior.unwrap();
        assert_eq!(field("prior_flags="), format!("{:#x}", want.flags), "{l}");
        if want.valid() {
            assert_eq!(field("deviation="), format!("{:.3}", want.deviation), "{l}");
            assert_eq!(
                field("expected_fz="),
                format!("{:.3}", want.expected_wrench[2]),
                "{l}"
            );
            assert_eq!(field("std_fz="), "2.000", "{l}");
        } else {
            assert_eq!(field("deviation="), "nan", "{l}");
        }
    }
}
