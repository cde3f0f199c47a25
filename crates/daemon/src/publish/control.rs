//! The control plane, sans-IO: one datagram in (with `now` and its source), at most one reply out.
//!
//! Contracts:
//! - No socket, no clock: the caller passes `now` (monotonic) and hands over the bytes.
//! - **Amplification rule:** a reply is never larger than the datagram that caused it. Every
//!   reply goes through one guard that drops it (and counts `amplification_guard`) otherwise.
//!   By protocol design all legitimate replies fit (requests are padded), so the guard only
//!   ever fires for short junk that would deserve a NAK.
//! - Sources outside the allow-list never change the table; they get a NAK `not_allowed` that
//!   fits, or nothing. NAKs of every kind share one token bucket (`nak_rate_per_s`), so the
//!   daemon cannot be used as a reflector at more than that rate.
//! - Datagrams that are not well-formed requests are counted by [`MalformedKind`] and ignored;
//!   replies, samples and unknown kinds from the reply range are never answered.
//! - Bounded memory: everything is allocated in [`Control::new`].

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

use ipnet::IpNet;

use super::subscriptions::{Lease, Refusal, SubscriptionTable, TableConfig};
use contactd_subscriber::protocol::{
    self, AckRepr, Kind, MalformedKind, NAK_LEN, NakReason, NakRepr, PhaseNames, Request,
    RequestBody, STATUS_REPLY_HEADER_LEN,
};

/// Counters of the control plane (all monotonic).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ControlCounters {
    /// Datagrams seen on the control socket.
    pub datagrams: u64,
    /// Well-formed requests by kind: SUBSCRIBE, RENEW, UNSUBSCRIBE, STATUS.
    pub requests: [u64; 4],
    /// ACKs sent.
    pub acks: u64,
    /// NAKs sent.
    pub naks: u64,
    /// STATUS_REPLYs sent.
    pub status_replies: u64,
    /// Refused requests by [`NakReason::index`] (last slot: unknown), whether or not a NAK went out.
    pub rejected: [u64; NakReason::ALL.len() + 1],
    /// Ignored datagrams by [`MalformedKind::index`].
    pub malformed: [u64; MalformedKind::ALL.len()],
    /// Replies dropped because they would have been larger than the request.
    pub amplification_guard: u64,
    /// NAKs not sent because the NAK token bucket was empty.
    pub nak_rate_limited: u64,
    /// Leases that ended by expiry.
    pub expired: u64,
    /// Leases confirmed (first RENEW).
    pub confirmed: u64,
}

impl ControlCounters {
    /// Requests of `kind` (SUBSCRIBE, RENEW, UNSUBSCRIBE, STATUS; 0 for others).
    pub fn requests_of(&self, kind: Kind) -> u64 {
        match kind {
            Kind::Subscribe => self.requests[0],
            Kind::Renew => self.requests[1],
            Kind::Unsubscribe => self.requests[2],
            Kind::Status => self.requests[3],
            _ => 0,
        }
    }
    /// Refusals with `reason`.
    pub fn rejected_of(&self, reason: NakReason) -> u64 {
        self.rejected[reason.index()]
    }
    /// Ignored datagrams of `kind`.
    pub fn malformed_of(&self, kind: MalformedKind) -> u64 {
        self.malformed[kind.index()]
    }
    /// All ignored datagrams.
    pub fn malformed_total(&self) -> u64 {
        self.malformed.iter().sum()
    }
}

/// What the caller does after [`Control::on_datagram`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[must_use]
pub enum Outcome {
    /// Nothing to send.
    Ignored,
    /// Send `reply[..len]` to the source.
    Reply(usize),
    /// An accepted STATUS request: render the status JSON and call [`Control::status_reply`].
    Status {
        /// Echo for the reply.
        request_id: u32,
        /// Size of the request (the most the answer may take).
        request_len: usize,
    },
}

/// Limits of the control plane besides the table's.
#[derive(Clone, Debug, PartialEq)]
pub struct ControlConfig {
    /// Source networks served; empty = every source.
    pub allow: Vec<IpNet>,
    /// NAKs per second at most (burst of the same size); 0 = never send NAKs.
    pub nak_rate_per_s: u32,
}

/// The NAK token bucket (time passed in).
#[derive(Debug)]
struct Bucket {
    rate: f64,
    tokens: f64,
    last: Duration,
}

impl Bucket {
    fn new(rate: u32) -> Bucket {
        Bucket {
            rate: f64::from(rate),
            tokens: f64::from(rate),
            last: Duration::ZERO,
        }
    }
    fn take(&mut self, now: Duration) -> bool {
        if self.rate <= 0.0 {
            return false;
        }
        let dt = now.saturating_sub(self.last).as_secs_f64();
        self.last = self.last.max(now);
        self.tokens = (self.tokens + dt * self.rate).min(self.rate.max(1.0));
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// The control plane: allow-list, request parsing, lease table, NAK policy, counters.
#[derive(Debug)]
pub struct Control {
    table: SubscriptionTable,
    allow: Vec<IpNet>,
    naks: Bucket,
    counters: ControlCounters,
    phases: Vec<String>,
}

/// The address with IPv4-mapped IPv6 folded to IPv4, so allow-list and lease lookups agree
/// whichever way a dual-stack socket reports the source.
pub fn canonical(addr: SocketAddr) -> SocketAddr {
    SocketAddr::new(addr.ip().to_canonical(), addr.port())
}

impl Control {
    /// Builds the control plane; the only allocations happen here.
    pub fn new(
        cfg: ControlConfig,
        table: TableConfig,
        phases: Vec<String>,
        key: [u64; 2],
    ) -> Control {
        Control {
            table: SubscriptionTable::new(table, key),
            allow: cfg.allow,
            naks: Bucket::new(cfg.nak_rate_per_s),
            counters: ControlCounters::default(),
            phases,
        }
    }

    /// The lease table (for fan-out).
    pub fn table(&self) -> &SubscriptionTable {
        &self.table
    }
    /// The counters.
    pub fn counters(&self) -> &ControlCounters {
        &self.counters
    }
    /// Phase names sent in ACKs.
    pub fn phases(&self) -> &[String] {
        &self.phases
    }

    /// Whether `ip` is served.
    pub fn allowed(&self, ip: IpAddr) -> bool {
        let ip = ip.to_canonical();
        self.allow.is_empty() || self.allow.iter().any(|n| n.contains(&ip))
    }

    /// When [`Control::on_timeout`] next has work (the earliest lease end).
    pub fn poll_timeout(&self) -> Option<Duration> {
        self.table.poll_timeout()
    }

    /// Expires leases; harmless to call early or often.
    pub fn on_timeout(&mut self, now: Duration) {
        self.counters.expired += self.table.expire(now) as u64;
    }

    /// The one exit for every reply: enforces the amplification rule.
    fn guarded(&mut self, len: usize, request_len: usize) -> Outcome {
        if len > request_len {
            self.counters.amplification_guard += 1;
            Outcome::Ignored
        } else {
            Outcome::Reply(len)
        }
    }

    fn nak(
        &mut self,
        now: Duration,
        nak: NakRepr,
        request_len: usize,
        reply: &mut [u8],
    ) -> Outcome {
        self.counters.rejected[nak.reason.index()] += 1;
        if NAK_LEN > request_len {
            self.counters.amplification_guard += 1;
            return Outcome::Ignored;
        }
        if !self.naks.take(now) {
            self.counters.nak_rate_limited += 1;
            return Outcome::Ignored;
        }
        match nak.emit(reply) {
            Ok(n) => {
                let out = self.guarded(n, request_len);
                if out != Outcome::Ignored {
                    self.counters.naks += 1;
                }
                out
            }
            Err(_) => Outcome::Ignored,
        }
    }

    fn refused(
        &mut self,
        now: Duration,
        request_id: u32,
        r: Refusal,
        request_len: usize,
        reply: &mut [u8],
    ) -> Outcome {
        let nak = NakRepr {
            request_id,
            reason: r.reason,
            detail: r.detail,
        };
        self.nak(now, nak, request_len, reply)
    }

    fn ack(
        &mut self,
        request_id: u32,
        lease: &Lease,
        lease_ms: u32,
        with_phases: bool,
        request_len: usize,
        reply: &mut [u8],
    ) -> Outcome {
        let phases: &[String] = if with_phases { &self.phases } else { &[] };
        let ack = AckRepr {
            request_id,
            lease_id: lease.id,
            lease_ms,
            decimation: lease.decimation,
            encoding: lease.encoding,
            phases: PhaseNames::Borrowed(phases),
        };
        match ack.emit(reply) {
            Ok(n) => {
                let out = self.guarded(n, request_len);
                if out != Outcome::Ignored {
                    self.counters.acks += 1;
                }
                out
            }
            Err(_) => Outcome::Ignored,
        }
    }

    /// Handles one datagram from `src` received at `now`; writes any reply into `reply`
    /// (at least [`protocol::ACK_MAX_LEN`] bytes) and says what to send.
    pub fn on_datagram(
        &mut self,
        now: Duration,
        src: SocketAddr,
        data: &[u8],
        reply: &mut [u8],
    ) -> Outcome {
        self.counters.datagrams += 1;
        let src = canonical(src);
        let len = data.len();
        let parsed = Request::parse(data);
        if !self.allowed(src.ip()) {
            // Foreign sources only learn that they are not served, and only if the NAK fits.
            let request_id = match &parsed {
                Ok(r) => Some(r.request_id),
                Err(e) => e.nak.map(|(id, _, _)| id),
            };
            return match request_id {
                Some(request_id) => {
                    let nak = NakRepr {
                        request_id,
                        reason: NakReason::NotAllowed,
                        detail: 0,
                    };
                    self.nak(now, nak, len, reply)
                }
                None => {
                    self.counters.rejected[NakReason::NotAllowed.index()] += 1;
                    Outcome::Ignored
                }
            };
        }
        let req = match parsed {
            Ok(r) => r,
            Err(e) => {
                self.counters.malformed[e.error.kind().index()] += 1;
                return match e.nak() {
                    Some(nak) => self.nak(now, nak, len, reply),
                    None => Outcome::Ignored,
                };
            }
        };
        let id = req.request_id;
        match req.body {
            RequestBody::Subscribe(s) => {
                self.counters.requests[0] += 1;
                match self.table.subscribe(now, src, &s) {
                    Ok(l) => {
                        let ms = duration_ms(l.lease);
                        self.ack(id, &l, ms, true, len, reply)
                    }
                    Err(r) => self.refused(now, id, r, len, reply),
                }
            }
            RequestBody::Renew { lease_id } => {
                self.counters.requests[1] += 1;
                let was_confirmed = self
                    .table
                    .iter()
                    .any(|l| l.addr == src && l.id == lease_id && l.confirmed);
                match self.table.renew(now, src, lease_id) {
                    Ok(l) => {
                        if !was_confirmed {
                            self.counters.confirmed += 1;
                        }
                        let ms = duration_ms(l.lease);
                        self.ack(id, &l, ms, false, len, reply)
                    }
                    Err(r) => self.refused(now, id, r, len, reply),
                }
            }
            RequestBody::Unsubscribe { lease_id } => {
                self.counters.requests[2] += 1;
                match self.table.unsubscribe(now, src, lease_id) {
                    Ok(l) => self.ack(id, &l, 0, false, len, reply),
                    Err(r) => self.refused(now, id, r, len, reply),
                }
            }
            RequestBody::Status => {
                self.counters.requests[3] += 1;
                Outcome::Status {
                    request_id: id,
                    request_len: len,
                }
            }
        }
    }

    /// Builds the answer to an accepted STATUS request into `out` (cleared first): the
    /// STATUS_REPLY if it fits in `request_len`, else a NAK `reply_too_large` whose detail is
    /// the request size that would fit. Returns the length to send, if any.
    pub fn status_reply(
        &mut self,
        now: Duration,
        request_id: u32,
        request_len: usize,
        json: &[u8],
        out: &mut Vec<u8>,
    ) -> Option<usize> {
        out.clear();
        let needed = STATUS_REPLY_HEADER_LEN + json.len();
        if needed > request_len {
            out.resize(NAK_LEN, 0);
            let nak = NakRepr {
                request_id,
                reason: NakReason::ReplyTooLarge,
                detail: u32::try_from(needed).unwrap_or(u32::MAX),
            };
            return match self.nak(now, nak, request_len, out) {
                Outcome::Reply(n) => Some(n),
                _ => None,
            };
        }
        out.resize(STATUS_REPLY_HEADER_LEN, 0);
        protocol::emit_status_header(request_id, out).ok()?;
        out.extend_from_slice(json);
        match self.guarded(out.len(), request_len) {
            Outcome::Reply(n) => {
                self.counters.status_replies += 1;
                Some(n)
            }
            _ => None,
        }
    }
}

fn duration_ms(d: Duration) -> u32 {
    u32::try_from(d.as_millis()).unwrap_or(u32::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use contactd_subscriber::protocol::{
        ACK_MAX_LEN, AckRepr, CONTROL_MIN_LEN, Encoding, SUBSCRIBE_MIN_LEN, SubscribeRepr,
    };
    use proptest::prelude::*;

    fn ctl(capacity: usize, nak_rate: u32) -> Control {
        Control::new(
            ControlConfig {
                allow: vec!["127.0.0.1/32".parse().unwrap(), "::1/128".parse().unwrap()],
                nak_rate_per_s: nak_rate,
            },
            TableConfig {
                capacity,
                ..Default::default()
            },
            vec!["approach".into(), "contact".into()],
            [5, 6],
        )
    }
    fn local(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }
    fn foreign(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 2], port))
    }
    fn req(body: RequestBody) -> Vec<u8> {
        let r = Request {
            request_id: 77,
            body,
        };
        let mut b = vec![0u8; r.padded_len()];
        r.emit(&mut b, 0).unwrap();
        b
    }
    fn sub() -> Vec<u8> {
        req(RequestBody::Subscribe(SubscribeRepr::default()))
    }
    const T0: Duration = Duration::ZERO;

    #[test]
    fn subscribe_confirm_renew_unsubscribe() {
        let mut c = ctl(4, 100);
        let mut reply = [0u8; ACK_MAX_LEN];
        let Outcome::Reply(n) = c.on_datagram(T0, local(1), &sub(), &mut reply) else {
            panic!("no ACK")
        };
        assert!(n <= SUBSCRIBE_MIN_LEN);
        let ack = AckRepr::parse(&reply[..n]).unwrap();
        assert_eq!(ack.request_id, 77);
        assert_eq!(ack.phases.to_vec(), vec!["approach", "contact"]);
        assert_eq!(ack.lease_ms, 5000);
        assert_eq!(c.table().confirmed(), 0);
        let renew = req(RequestBody::Renew {
            lease_id: ack.lease_id,
        });
        let Outcome::Reply(n) = c.on_datagram(T0, local(1), &renew, &mut reply) else {
            panic!("no ACK to RENEW")
        };
        assert!(n <= CONTROL_MIN_LEN);
        assert_eq!(c.table().confirmed(), 1);
        assert_eq!(c.counters().confirmed, 1);
        let unsub = req(RequestBody::Unsubscribe {
            lease_id: ack.lease_id,
        });
        assert!(matches!(
            c.on_datagram(T0, local(1), &unsub, &mut reply),
            Outcome::Reply(_)
        ));
        assert!(c.table().is_empty());
        assert_eq!(c.counters().requests, [1, 1, 1, 0]);
        assert_eq!(c.counters().acks, 3);
    }

    #[test]
    fn foreign_source_gets_fitting_nak_or_nothing_and_no_lease() {
        let mut c = ctl(4, 100);
        let mut reply = [0u8; ACK_MAX_LEN];
        let Outcome::Reply(n) = c.on_datagram(T0, foreign(1), &sub(), &mut reply) else {
            panic!("expected NAK")
        };
        let nak = NakRepr::parse(&reply[..n]).unwrap();
        assert_eq!(nak.reason, NakReason::NotAllowed);
        assert!(c.table().is_empty());
        // A 15-byte SUBSCRIBE from outside: the NAK would not fit, so nothing.
        let s = sub();
        assert_eq!(
            c.on_datagram(T0, foreign(1), &s[..15], &mut reply),
            Outcome::Ignored
        );
        assert_eq!(c.counters().rejected_of(NakReason::NotAllowed), 2);
        assert_eq!(c.counters().amplification_guard, 1);
        // IPv4-mapped IPv6 of an allowed address is allowed.
        let mapped: SocketAddr = "[::ffff:127.0.0.1]:9".parse().unwrap();
        assert!(matches!(
            c.on_datagram(T0, mapped, &sub(), &mut reply),
            Outcome::Reply(_)
        ));
        assert_eq!(c.table().iter().next().unwrap().addr, local(9));
    }

    #[test]
    fn full_table_naks_with_limit() {
        let mut c = ctl(2, 100);
        let mut reply = [0u8; ACK_MAX_LEN];
        for p in 1..=2 {
            assert!(matches!(
                c.on_datagram(T0, local(p), &sub(), &mut reply),
                Outcome::Reply(_)
            ));
        }
        let Outcome::Reply(n) = c.on_datagram(T0, local(3), &sub(), &mut reply) else {
            panic!()
        };
        let nak = NakRepr::parse(&reply[..n]).unwrap();
        assert_eq!((nak.reason, nak.detail), (NakReason::Full, 2));
    }

    #[test]
    fn malformed_counted_by_kind_and_short_requests_naked_only_if_it_fits() {
        let mut c = ctl(2, 100);
        let mut reply = [0u8; ACK_MAX_LEN];
        assert_eq!(
            c.on_datagram(T0, local(1), b"", &mut reply),
            Outcome::Ignored
        );
        assert_eq!(
            c.on_datagram(T0, local(1), b"GET / HTTP/1.1\r\n\r\n", &mut reply),
            Outcome::Ignored
        );
        let s = sub();
        // 100-byte SUBSCRIBE: NAK too_short (20 bytes) fits.
        let Outcome::Reply(n) = c.on_datagram(T0, local(1), &s[..100], &mut reply) else {
            panic!()
        };
        let nak = NakRepr::parse(&reply[..n]).unwrap();
        assert_eq!((nak.reason, nak.detail), (NakReason::TooShort, 512));
        // 16-byte SUBSCRIBE: the NAK would be larger, so nothing.
        assert_eq!(
            c.on_datagram(T0, local(1), &s[..16], &mut reply),
            Outcome::Ignored
        );
        let k = c.counters();
        assert_eq!(k.malformed_of(MalformedKind::Truncated), 1);
        assert_eq!(k.malformed_of(MalformedKind::Magic), 1);
        assert_eq!(k.malformed_of(MalformedKind::Padding), 2);
        assert_eq!(k.amplification_guard, 1);
        assert!(c.table().is_empty());
    }

    #[test]
    fn nak_bucket_limits_rate() {
        let mut c = ctl(1, 10);
        let mut reply = [0u8; ACK_MAX_LEN];
        let s = sub();
        let mut sent = 0;
        for _ in 0..100 {
            if let Outcome::Reply(_) = c.on_datagram(T0, foreign(1), &s, &mut reply) {
                sent += 1;
            }
        }
        assert_eq!(sent, 10);
        assert_eq!(c.counters().nak_rate_limited, 90);
        // A second later the bucket has refilled.
        assert!(matches!(
            c.on_datagram(Duration::from_secs(1), foreign(1), &s, &mut reply),
            Outcome::Reply(_)
        ));
        // Rate 0: never a NAK.
        let mut c = ctl(1, 0);
        assert_eq!(
            c.on_datagram(T0, foreign(1), &s, &mut reply),
            Outcome::Ignored
        );
    }

    #[test]
    fn status_reply_fits_or_naks_with_needed_size() {
        let mut c = ctl(1, 100);
        let mut reply = [0u8; ACK_MAX_LEN];
        let r = Request {
            request_id: 3,
            body: RequestBody::Status,
        };
        let mut b = vec![0u8; 64];
        let n = r.emit(&mut b, 64).unwrap();
        let Outcome::Status {
            request_id,
            request_len,
        } = c.on_datagram(T0, local(1), &b[..n], &mut reply)
        else {
            panic!()
        };
        let json = br#"{"this status":"is longer than the fifty-two bytes that fit"}"#;
        let mut out = Vec::new();
        let len = c
            .status_reply(T0, request_id, request_len, json, &mut out)
            .unwrap();
        let nak = NakRepr::parse(&out[..len]).unwrap();
        assert_eq!(nak.reason, NakReason::ReplyTooLarge);
        assert_eq!(nak.detail as usize, 12 + json.len());
        let len = c
            .status_reply(T0, request_id, nak.detail as usize, json, &mut out)
            .unwrap();
        assert_eq!(len, nak.detail as usize);
        let (id, text) = protocol::parse_status_reply(&out[..len]).unwrap();
        assert_eq!((id, text.as_bytes()), (3, &json[..]));
        // Status from outside: NAK, never the status.
        assert!(matches!(
            c.on_datagram(T0, foreign(1), &b[..n], &mut reply),
            Outcome::Reply(20)
        ));
    }

    #[test]
    fn encodings_and_renew_of_unknown_lease() {
        let mut c = ctl(2, 100);
        let mut reply = [0u8; ACK_MAX_LEN];
        let s = req(RequestBody::Subscribe(SubscribeRepr {
            encoding: Some(Encoding::Json),
            ..Default::default()
        }));
        let Outcome::Reply(n) = c.on_datagram(T0, local(1), &s, &mut reply) else {
            panic!()
        };
        assert_eq!(
            AckRepr::parse(&reply[..n]).unwrap().encoding,
            Encoding::Json
        );
        let renew = req(RequestBody::Renew { lease_id: 12345 });
        let Outcome::Reply(n) = c.on_datagram(T0, local(1), &renew, &mut reply) else {
            panic!()
        };
        assert_eq!(
            NakRepr::parse(&reply[..n]).unwrap().reason,
            NakReason::UnknownLease
        );
    }

    proptest! {
        // The amplification rule for arbitrary bytes from arbitrary sources.
        #[test]
        fn no_reply_larger_than_request(
            data in proptest::collection::vec(any::<u8>(), 0..700),
            prefix in any::<bool>(), kind in 0u8..6, foreign_src in any::<bool>(), port in 1u16..50,
        ) {
            let mut c = ctl(4, 1000);
            let mut data = data;
            if prefix && data.len() >= 6 {
                data[..4].copy_from_slice(b"CDSP");
                data[4] = 1;
                data[5] = kind;
            }
            let src = if foreign_src { foreign(port) } else { local(port) };
            let mut reply = [0u8; ACK_MAX_LEN];
            match c.on_datagram(T0, src, &data, &mut reply) {
                Outcome::Reply(n) => prop_assert!(n <= data.len()),
                Outcome::Status { request_id, request_len } => {
                    prop_assert!(!foreign_src);
                    let mut out = Vec::new();
                    if let Some(n) = c.status_reply(T0, request_id, request_len, &[b'x'; 300], &mut out) {
                        prop_assert!(n <= data.len());
                    }
                }
                Outcome::Ignored => {}
            }
            if foreign_src { prop_assert!(c.table().is_empty()); }
        }
    }
}
