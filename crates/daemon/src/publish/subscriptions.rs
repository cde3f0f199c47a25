//! The lease table: who receives samples, with which encoding and decimation, until when.
//!
//! Contracts:
//! - Sans-IO: time is passed in as a [`Duration`] since an arbitrary monotonic epoch; nothing
//!   here reads a clock or touches a socket.
//! - Bounded memory: the table is one boxed slice of `capacity` slots allocated in
//!   [`SubscriptionTable::new`]; no operation allocates afterwards, so a flood of SUBSCRIBE
//!   requests from many ports can never grow it, and more than `capacity` leases are never held.
//! - A lease starts *pending*: it receives no samples until its holder proves it can read our
//!   replies by sending RENEW with the lease id from the ACK (64 unpredictable bits). A spoofed
//!   SUBSCRIBE therefore earns its victim one ACK no larger than the request, never a stream.
//!   Pending leases expire after `pending_timeout`; confirmed ones after their lease length.
//! - One lease per source address: a new SUBSCRIBE from the same address replaces it (a client
//!   restarted on the same port just works).

use std::hash::{DefaultHasher, Hash, Hasher};
use std::net::SocketAddr;
use std::time::Duration;

use contactd_subscriber::protocol::{Encoding, NakReason, SubscribeRepr, subscribe_options};

/// Offset of the decimation field in SUBSCRIBE (the detail of a `BadValue` NAK).
const DECIMATION_OFFSET: u32 = 14;

/// Limits and defaults of the table (from `PublishConfig`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableConfig {
    /// Most leases held at once (pending + confirmed).
    pub capacity: usize,
    /// Lease granted when SUBSCRIBE asks for 0.
    pub default_lease: Duration,
    /// Shortest lease granted (requests below are raised to it).
    pub min_lease: Duration,
    /// Longest lease granted (requests above are cut to it).
    pub max_lease: Duration,
    /// How long an unconfirmed lease is kept.
    pub pending_timeout: Duration,
    /// Decimation granted when SUBSCRIBE asks for 0.
    pub default_decimation: u16,
    /// Largest decimation accepted (above: NAK `BadValue`).
    pub max_decimation: u16,
    /// Encoding granted when SUBSCRIBE asks for the default.
    pub default_encoding: Encoding,
}

impl Default for TableConfig {
    fn default() -> Self {
        TableConfig {
            capacity: 16,
            default_lease: Duration::from_secs(5),
            min_lease: Duration::from_millis(500),
            max_lease: Duration::from_secs(60),
            pending_timeout: Duration::from_secs(2),
            default_decimation: 1,
            max_decimation: 10_000,
            default_encoding: Encoding::Binary,
        }
    }
}

/// One lease.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lease {
    /// Where samples go (the SUBSCRIBE's source).
    pub addr: SocketAddr,
    /// The id the holder must quote (never 0).
    pub id: u64,
    /// Encoding of the samples.
    pub encoding: Encoding,
    /// Every Nth daemon sequence number is sent (≥ 1).
    pub decimation: u16,
    /// Granted lease length.
    pub lease: Duration,
    /// When the lease ends unless renewed.
    pub expires: Duration,
    /// Whether the holder has confirmed (sent RENEW) and receives samples.
    pub confirmed: bool,
    /// The holder asked for link-health records (SUBSCRIBE option `health`).
    pub health: bool,
}

impl Lease {
    /// Whether this lease receives the sample with daemon sequence `seq`.
    pub fn wants(&self, seq: u64) -> bool {
        self.confirmed && seq.is_multiple_of(u64::from(self.decimation.max(1)))
    }
}

/// A refused table operation: the NAK reason and detail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Refusal {
    /// NAK reason.
    pub reason: NakReason,
    /// NAK detail.
    pub detail: u32,
}

/// The fixed-capacity lease table.
#[derive(Debug)]
pub struct SubscriptionTable {
    cfg: TableConfig,
    slots: Box<[Option<Lease>]>,
    len: usize,
    key: [u64; 2],
    counter: u64,
}

impl SubscriptionTable {
    /// Allocates `cfg.capacity` slots (the only allocation). `key` seeds the lease ids: pass
    /// 128 random bits in production (ids must be unguessable), anything in tests.
    pub fn new(cfg: TableConfig, key: [u64; 2]) -> SubscriptionTable {
        SubscriptionTable {
            cfg,
            slots: vec![None; cfg.capacity].into_boxed_slice(),
            len: 0,
            key,
            counter: 0,
        }
    }

    /// The limits in force.
    pub fn config(&self) -> &TableConfig {
        &self.cfg
    }
    /// Slots (= `max_subscribers`).
    pub fn capacity(&self) -> usize {
        self.slots.len()
    }
    /// Leases held (pending + confirmed).
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether no lease is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Confirmed leases (the ones receiving samples).
    pub fn confirmed(&self) -> usize {
        self.iter().filter(|l| l.confirmed).count()
    }
    /// Every lease held.
    pub fn iter(&self) -> impl Iterator<Item = &Lease> {
        self.slots.iter().flatten()
    }

    fn next_id(&mut self) -> u64 {
        loop {
            self.counter = self.counter.wrapping_add(1);
            // SipHash over (secret key, counter): outputs are unpredictable without the key.
            let mut h = DefaultHasher::new();
            self.key.hash(&mut h);
            self.counter.hash(&mut h);
            let id = h.finish();
            if id != 0 && !self.iter().any(|l| l.id == id) {
                return id;
            }
        }
    }

    fn find(&self, addr: SocketAddr) -> Option<usize> {
        self.slots
            .iter()
            .position(|s| s.is_some_and(|l| l.addr == addr))
    }

    /// Handles SUBSCRIBE from `addr`: replaces that address's lease or takes a free slot.
    /// The new lease is pending and expires after `pending_timeout` unless confirmed.
    ///
    /// # Errors
    /// `Full` (detail = capacity) when every slot is held by another address;
    /// `BadValue` (detail = field offset) for a decimation above the maximum.
    pub fn subscribe(
        &mut self,
        now: Duration,
        addr: SocketAddr,
        req: &SubscribeRepr,
    ) -> Result<Lease, Refusal> {
        self.expire(now);
        let decimation = match req.decimation {
            0 => self.cfg.default_decimation,
            d if d > self.cfg.max_decimation => {
                return Err(Refusal {
                    reason: NakReason::BadValue,
                    detail: DECIMATION_OFFSET,
                });
            }
            d => d,
        };
        let lease = match req.lease_ms {
            0 => self.cfg.default_lease,
            ms => {
                Duration::from_millis(u64::from(ms)).clamp(self.cfg.min_lease, self.cfg.max_lease)
            }
        };
        let slot = match self.find(addr) {
            Some(i) => i,
            None => match self.slots.iter().position(Option::is_none) {
                Some(i) => {
                    self.len += 1;
                    i
                }
                None => {
                    return Err(Refusal {
                        reason: NakReason::Full,
                        detail: self.capacity() as u32,
                    });
                }
            },
        };
        let l = Lease {
            addr,
            id: self.next_id(),
            encoding: req.encoding.unwrap_or(self.cfg.default_encoding),
            decimation,
            lease,
            expires: now + self.cfg.pending_timeout.min(lease),
            confirmed: false,
            health: req.options & subscribe_options::HEALTH != 0,
        };
        self.slots[slot] = Some(l);
        Ok(l)
    }

    /// Handles RENEW: confirms (first time) and extends the lease by its length.
    ///
    /// # Errors
    /// `UnknownLease` when `addr` holds no live lease with this id.
    pub fn renew(&mut self, now: Duration, addr: SocketAddr, id: u64) -> Result<Lease, Refusal> {
        self.expire(now);
        let l = self
            .slots
            .iter_mut()
            .flatten()
            .find(|l| l.addr == addr && l.id == id)
            .ok_or(Refusal {
                reason: NakReason::UnknownLease,
                detail: 0,
            })?;
        l.confirmed = true;
        l.expires = now + l.lease;
        Ok(*l)
    }

    /// Handles UNSUBSCRIBE: frees the slot.
    ///
    /// # Errors
    /// `UnknownLease` when `addr` holds no live lease with this id.
    pub fn unsubscribe(
        &mut self,
        now: Duration,
        addr: SocketAddr,
        id: u64,
    ) -> Result<Lease, Refusal> {
        self.expire(now);
        for slot in self.slots.iter_mut() {
            if let Some(l) = *slot
                && l.addr == addr
                && l.id == id
            {
                *slot = None;
                self.len -= 1;
                return Ok(l);
            }
        }
        Err(Refusal {
            reason: NakReason::UnknownLease,
            detail: 0,
        })
    }

    /// Drops every lease whose end is at or before `now`; returns how many.
    /// Calling it more often than needed is harmless.
    pub fn expire(&mut self, now: Duration) -> usize {
        let mut n = 0;
        for s in self.slots.iter_mut() {
            if s.is_some_and(|l| l.expires <= now) {
                *s = None;
                n += 1;
            }
        }
        self.len -= n;
        n
    }

    /// The earliest lease end, when [`SubscriptionTable::expire`] next has work.
    pub fn poll_timeout(&self) -> Option<Duration> {
        self.iter().map(|l| l.expires).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }
    fn s(ms: u64) -> Duration {
        Duration::from_millis(ms)
    }
    fn cfg(capacity: usize) -> TableConfig {
        TableConfig {
            capacity,
            ..Default::default()
        }
    }

    #[test]
    fn pending_until_renewed_then_expires_after_lease() {
        let mut t = SubscriptionTable::new(cfg(4), [1, 2]);
        let l = t
            .subscribe(s(0), addr(1), &SubscribeRepr::default())
            .unwrap();
        assert!(!l.confirmed && !l.wants(0));
        assert_eq!(l.expires, s(2000));
        let r = t.renew(s(100), addr(1), l.id).unwrap();
        assert!(r.confirmed && r.wants(0));
        assert_eq!(r.expires, s(5100));
        assert_eq!(t.poll_timeout(), Some(s(5100)));
        assert_eq!(t.expire(s(5099)), 0);
        assert_eq!(t.expire(s(5100)), 1);
        assert!(t.is_empty());
        // Renewing an expired lease is refused.
        assert_eq!(
            t.renew(s(5200), addr(1), l.id).unwrap_err().reason,
            NakReason::UnknownLease
        );
    }

    #[test]
    fn unconfirmed_lease_expires_after_pending_timeout() {
        let mut t = SubscriptionTable::new(cfg(4), [1, 2]);
        let l = t
            .subscribe(s(0), addr(1), &SubscribeRepr::default())
            .unwrap();
        assert_eq!(t.expire(s(1999)), 0);
        assert_eq!(t.expire(s(2000)), 1);
        assert!(t.renew(s(2001), addr(1), l.id).is_err());
    }

    #[test]
    fn renew_needs_same_address_and_id() {
        let mut t = SubscriptionTable::new(cfg(4), [1, 2]);
        let l = t
            .subscribe(s(0), addr(1), &SubscribeRepr::default())
            .unwrap();
        assert!(t.renew(s(1), addr(2), l.id).is_err());
        assert!(t.renew(s(1), addr(1), l.id ^ 1).is_err());
        assert!(t.unsubscribe(s(1), addr(2), l.id).is_err());
        assert!(t.unsubscribe(s(1), addr(1), l.id).is_ok());
        assert!(t.is_empty());
    }

    #[test]
    fn full_table_refuses_then_frees_on_expiry() {
        let mut t = SubscriptionTable::new(cfg(2), [1, 2]);
        t.subscribe(s(0), addr(1), &SubscribeRepr::default())
            .unwrap();
        t.subscribe(s(0), addr(2), &SubscribeRepr::default())
            .unwrap();
        let e = t
            .subscribe(s(0), addr(3), &SubscribeRepr::default())
            .unwrap_err();
        assert_eq!((e.reason, e.detail), (NakReason::Full, 2));
        // Same address replaces rather than taking a slot.
        let again = t
            .subscribe(s(1), addr(2), &SubscribeRepr::default())
            .unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.iter().filter(|l| l.addr == addr(2)).count(), 1);
        assert_eq!(t.iter().find(|l| l.addr == addr(2)).unwrap().id, again.id);
        // After the pending timeout both slots free up.
        assert!(
            t.subscribe(s(2001), addr(3), &SubscribeRepr::default())
                .is_ok()
        );
    }

    #[test]
    fn defaults_clamps_and_bad_decimation() {
        let mut t = SubscriptionTable::new(cfg(4), [1, 2]);
        let req = SubscribeRepr {
            encoding: None,
            filter: 0,
            decimation: 0,
            lease_ms: 0,
            options: 0,
        };
        let l = t.subscribe(s(0), addr(1), &req).unwrap();
        assert_eq!(
            (l.encoding, l.decimation, l.lease),
            (Encoding::Binary, 1, s(5000))
        );
        let l = t
            .subscribe(
                s(0),
                addr(2),
                &SubscribeRepr {
                    lease_ms: 10,
                    ..req
                },
            )
            .unwrap();
        assert_eq!(l.lease, s(500));
        // A lease shorter than the pending timeout ends at its own length.
        assert_eq!(l.expires, s(500));
        let l = t
            .subscribe(
                s(0),
                addr(3),
                &SubscribeRepr {
                    lease_ms: u32::MAX,
                    ..req
                },
            )
            .unwrap();
        assert_eq!(l.lease, s(60_000));
        let e = t
            .subscribe(
                s(0),
                addr(4),
                &SubscribeRepr {
                    decimation: 10_001,
                    ..req
                },
            )
            .unwrap_err();
        assert_eq!((e.reason, e.detail), (NakReason::BadValue, 14));
    }

    #[test]
    fn decimation_selects_multiples_of_n() {
        let l = Lease {
            addr: addr(1),
            id: 1,
            encoding: Encoding::Binary,
            decimation: 5,
            lease: s(1),
            expires: s(1),
            confirmed: true,
            health: false,
        };
        let got: Vec<u64> = (0..21).filter(|&q| l.wants(q)).collect();
        assert_eq!(got, vec![0, 5, 10, 15, 20]);
    }

    #[test]
    fn ids_differ_per_key_and_are_never_zero() {
        let mut a = SubscriptionTable::new(cfg(64), [1, 2]);
        let mut b = SubscriptionTable::new(cfg(64), [3, 4]);
        let ia = a
            .subscribe(s(0), addr(1), &SubscribeRepr::default())
            .unwrap()
            .id;
        let ib = b
            .subscribe(s(0), addr(1), &SubscribeRepr::default())
            .unwrap()
            .id;
        assert_ne!(ia, ib);
        assert_ne!(ia, 0);
    }

    proptest! {
        // Any sequence of operations from many ports keeps len == occupied slots <= capacity.
        #[test]
        fn table_stays_bounded(ops in proptest::collection::vec((0u8..4, 0u16..64, 0u64..50), 1..400)) {
            let mut t = SubscriptionTable::new(cfg(8), [9, 9]);
            let mut now = Duration::ZERO;
            let mut ids = Vec::new();
            for (op, port, dt) in ops {
                now += s(dt * 20);
                match op {
                    0 => { if let Ok(l) = t.subscribe(now, addr(port), &SubscribeRepr::default()) { ids.push((port, l.id)); } }
                    1 => { if let Some(&(p, id)) = ids.get(port as usize % ids.len().max(1)) { let _ = t.renew(now, addr(p), id); } }
                    2 => { if let Some(&(p, id)) = ids.get(port as usize % ids.len().max(1)) { let _ = t.unsubscribe(now, addr(p), id); } }
                    _ => { t.expire(now); }
                }
                prop_assert!(t.len() <= t.capacity());
                prop_assert_eq!(t.len(), t.iter().count());
                let mut addrs: Vec<_> = t.iter().map(|l| l.addr).collect();
                addrs.sort();
                addrs.dedup();
                prop_assert_eq!(addrs.len(), t.len());
            }
        }
    }
}
