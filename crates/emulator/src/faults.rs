//! Fault injection as a wrapper around the KRC's sender and receiver (smoltcp's fault injector
//! shape): the core hands every encoded measurement to [`FaultInjector::submit`], the I/O layer
//! takes what is due from [`FaultInjector::poll_delivery`]. Time is passed in; the RNG is a
//! seeded `ChaCha8Rng`, so the same seed and the same call sequence give the same faults.
//!
//! # Semantics (what a correct remote must see)
//! Each measurement gets **at most one fate**, drawn once from the configured probabilities:
//!
//! | fate | on the wire | a correct remote counts |
//! |---|---|---|
//! | `loss` | nothing | a gap of 1 at the next datagram |
//! | `dup` | the datagram twice, back to back | 1 duplicate |
//! | `reorder` | held back and sent right after the next datagram (which is then sent clean) | 1 gap of 1 + 1 late/reordered |
//! | `corrupt` | one of: `packetSize` = 915, `state` = 7, `quality` = 9, one `estExtTcpFT` float = NaN (recorded which) | 1 rejection of that kind |
//! | `truncate` | the first 8..=915 bytes | 1 rejection (length) |
//! | `wrong_id` | `datagramId` = 0x1005 (the command id) | 1 rejection (datagram id) |
//! | `foreign` | the datagram as usual **plus** a copy from the foreign socket | with an IP allow-list: 1 foreign drop, nothing else |
//!
//! A rejected datagram also leaves a gap of one in the accepted sequence.
//! Independently of the fate, `wrench_offset` (a sensor fault) adds a fixed vector to
//! `estExtTcpFT` of every measurement whose `intf.timestamp` lies in its window, before the
//! fate is applied; `FaultCounts::wrench_offset` counts those measurements.
//!
//! `delay_ms` and `jitter_ms` delay every datagram (fixed + uniform 0..jitter; with
//! `jitter_ramp_ms_per_s` the jitter grows linearly from the first datagram on, a scripted
//! rising jitter that walks the KRC's quality down from PERFECT); the link stays
//! FIFO (a datagram is never delivered before one submitted earlier), so only `reorder` reorders
//! and the counts stay exact. `reply_loss` drops replies before the judge sees them.
//!
//! # Allocation
//! The delivery queue is preallocated; it grows only when more than its capacity are in flight
//! (long delays at short periods).

use core::time::Duration;
use std::collections::VecDeque;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::FaultConfig;

/// Length of a measurement datagram (same as `contactd_fri::wire::MSR_LEN`).
pub const MSR_LEN: usize = 916;
const OFF_PACKET_SIZE: usize = 4;
const OFF_DATAGRAM_ID: usize = 6;
const OFF_TIMESTAMP: usize = 140;
const OFF_STATE: usize = 144;
const OFF_QUALITY: usize = 146;
const OFF_EST_EXT_TCP_FT: usize = 500;
const CMD_DATAGRAM_ID: u16 = 0x1005;

/// Which field a `corrupt` fault broke.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CorruptKind {
    /// `head.packetSize` = 915.
    PacketSize,
    /// `intf.state` = 7.
    State,
    /// `intf.quality` = 9.
    Quality,
    /// One element of `estExtTcpFT` = NaN.
    NanWrench,
}

/// The fate of one measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fate {
    /// Sent unchanged.
    Clean,
    /// Dropped.
    Dropped,
    /// Sent twice.
    Duplicated,
    /// Swapped with the next datagram.
    Reordered,
    /// One field broken.
    Corrupted(CorruptKind),
    /// Cut to this many bytes.
    Truncated(usize),
    /// `datagramId` = 0x1005.
    WrongId,
    /// An extra copy sent from the foreign socket.
    Foreign,
}

/// One entry of the optional fault log: the `sendSeqCount` and what happened to it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultRecord {
    /// `sendSeqCount` of the measurement.
    pub seq: u16,
    /// Its fate (never `Clean` in the log).
    pub fate: Fate,
}

/// Exact counts of injected faults, by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultCounts {
    /// Measurements submitted by the KRC.
    pub submitted: u64,
    /// Datagrams handed to the socket (main + foreign).
    pub delivered: u64,
    /// Measurements dropped.
    pub dropped: u64,
    /// Measurements sent twice.
    pub duplicated: u64,
    /// Completed swaps (held datagram sent after its successor).
    pub reordered: u64,
    /// `packetSize` corrupted.
    pub corrupted_packet_size: u64,
    /// `state` corrupted.
    pub corrupted_state: u64,
    /// `quality` corrupted.
    pub corrupted_quality: u64,
    /// A wrench float set to NaN.
    pub corrupted_nan: u64,
    /// Truncated datagrams.
    pub truncated: u64,
    /// Datagrams with the command datagram id.
    pub wrong_id: u64,
    /// Extra copies sent from the foreign address.
    pub foreign: u64,
    /// Datagrams given a nonzero extra delay.
    pub delayed: u64,
    /// Replies dropped on the return path.
    pub reply_dropped: u64,
    /// Measurements whose wrench got the `wrench_offset` added.
    #[serde(default)]
    pub wrench_offset: u64,
}

impl FaultCounts {
    /// All corruptions.
    pub fn corrupted(&self) -> u64 {
        self.corrupted_packet_size
            + self.corrupted_state
            + self.corrupted_quality
            + self.corrupted_nan
    }

    /// Datagrams a correct receiver must reject (corrupt + truncate + wrong id), foreign excluded.
    pub fn expected_rejections(&self) -> u64 {
        self.corrupted() + self.truncated + self.wrong_id
    }
}

/// A datagram due on the wire.
#[derive(Clone, Copy, Debug)]
pub struct Delivery {
    /// When it is due (not before).
    pub at: Duration,
    /// The bytes; only `..len` are sent.
    pub bytes: [u8; MSR_LEN],
    /// Bytes to send.
    pub len: usize,
    /// Send from the foreign socket.
    pub foreign: bool,
}

impl Delivery {
    /// The bytes to put on the wire.
    pub fn payload(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

/// The seeded fault wrapper. See the module docs for the exact semantics.
#[derive(Debug)]
pub struct FaultInjector {
    cfg: FaultConfig,
    rng: ChaCha8Rng,
    queue: VecDeque<Delivery>,
    held: Option<Delivery>,
    last_at: Duration,
    /// When the first measurement was submitted (the origin of `jitter_ramp_ms_per_s`).
    first_at: Option<Duration>,
    counts: FaultCounts,
    log: Vec<FaultRecord>,
    log_cap: usize,
}

impl FaultInjector {
    /// A wrapper with the given rates (validate the config first; rates are clamped to 0..=1).
    pub fn new(cfg: &FaultConfig) -> FaultInjector {
        FaultInjector {
            cfg: *cfg,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            queue: VecDeque::with_capacity(256),
            held: None,
            last_at: Duration::ZERO,
            first_at: None,
            counts: FaultCounts::default(),
            log: Vec::new(),
            log_cap: 0,
        }
    }

    /// Also keep a log of the first `cap` faults (seq + fate), for tests.
    pub fn with_log(mut self, cap: usize) -> FaultInjector {
        self.log = Vec::with_capacity(cap);
        self.log_cap = cap;
        self
    }

    /// The fault log (empty unless [`with_log`](Self::with_log)).
    pub fn log(&self) -> &[FaultRecord] {
        &self.log
    }

    /// Counts so far.
    pub fn counts(&self) -> &FaultCounts {
        &self.counts
    }

    /// Hands one encoded measurement to the link at `now`; returns its fate (pass it to
    /// `Krc::note_fate`, so the judge knows which datagrams must not be answered). The successor
    /// of a held (reordered) datagram is `Clean`.
    pub fn submit(&mut self, now: Duration, datagram: &[u8; MSR_LEN]) -> Fate {
        self.counts.submitted += 1;
        let seq = u16::from_le_bytes([datagram[0], datagram[1]]);
        let at = self.delivery_time(now);
        let mut d = Delivery {
            at,
            bytes: *datagram,
            len: MSR_LEN,
            foreign: false,
        };
        if let Some(w) = self.cfg.wrench_offset
            && offset_wrench(&mut d.bytes, &w)
        {
            self.counts.wrench_offset += 1;
        }
        if let Some(mut held) = self.held.take() {
            // The successor of a held datagram goes out clean, then the held one: one swap.
            d.at = at;
            self.queue.push_back(d);
            held.at = at;
            self.queue.push_back(held);
            self.counts.reordered += 1;
            return Fate::Clean;
        }
        let fate = self.draw_fate();
        match fate {
            Fate::Clean => self.queue.push_back(d),
            Fate::Dropped => self.counts.dropped += 1,
            Fate::Duplicated => {
                self.queue.push_back(d);
                self.queue.push_back(d);
                self.counts.duplicated += 1;
            }
            Fate::Reordered => self.held = Some(d),
            Fate::Corrupted(kind) => {
                corrupt(&mut d.bytes, kind, &mut self.rng);
                match kind {
                    CorruptKind::PacketSize => self.counts.corrupted_packet_size += 1,
                    CorruptKind::State => self.counts.corrupted_state += 1,
                    CorruptKind::Quality => self.counts.corrupted_quality += 1,
                    CorruptKind::NanWrench => self.counts.corrupted_nan += 1,
                }
                self.queue.push_back(d);
            }
            Fate::Truncated(len) => {
                d.len = len;
                self.counts.truncated += 1;
                self.queue.push_back(d);
            }
            Fate::WrongId => {
                d.bytes[OFF_DATAGRAM_ID..OFF_DATAGRAM_ID + 2]
                    .copy_from_slice(&CMD_DATAGRAM_ID.to_le_bytes());
                self.counts.wrong_id += 1;
                self.queue.push_back(d);
            }
            Fate::Foreign => {
                self.queue.push_back(d);
                d.foreign = true;
                self.queue.push_back(d);
                self.counts.foreign += 1;
            }
        }
        if fate != Fate::Clean && self.log.len() < self.log_cap {
            self.log.push(FaultRecord { seq, fate });
        }
        fate
    }

    /// When the next datagram is due, if any is queued.
    pub fn poll_timeout(&self) -> Option<Duration> {
        self.queue.front().map(|d| d.at)
    }

    /// The next datagram due at `now`, in order.
    pub fn poll_delivery(&mut self, now: Duration) -> Option<Delivery> {
        if self.queue.front().is_some_and(|d| d.at <= now) {
            self.counts.delivered += 1;
            self.queue.pop_front()
        } else {
            None
        }
    }

    /// Releases a datagram held for reordering (the KRC stopped sending). It goes out in order
    /// and is not counted as reordered.
    pub fn flush(&mut self, now: Duration) {
        if let Some(mut held) = self.held.take() {
            held.at = now.max(self.last_at);
            self.queue.push_back(held);
        }
    }

    /// Return-path fault: `false` means the reply is dropped before the KRC judges it.
    pub fn accept_reply(&mut self) -> bool {
        if self.cfg.reply_loss > 0.0 && self.rng.random_bool(self.cfg.reply_loss.clamp(0.0, 1.0)) {
            self.counts.reply_dropped += 1;
            false
        } else {
            true
        }
    }

    fn delivery_time(&mut self, now: Duration) -> Duration {
        let mut extra_ms = self.cfg.delay_ms;
        let first = *self.first_at.get_or_insert(now);
        let jitter_ms = (self.cfg.jitter_ms
            + self.cfg.jitter_ramp_ms_per_s * now.saturating_sub(first).as_secs_f64())
        .min(1000.0);
        if jitter_ms > 0.0 {
            extra_ms += self.rng.random::<f64>() * jitter_ms;
        }
        let at = if extra_ms > 0.0 {
            self.counts.delayed += 1;
            now + Duration::from_secs_f64(extra_ms / 1e3)
        } else {
            now
        };
        // FIFO link: never overtake a datagram submitted earlier.
        let at = at.max(self.last_at);
        self.last_at = at;
        at
    }

    fn draw_fate(&mut self) -> Fate {
        let c = &self.cfg;
        if c.fate_sum() <= 0.0 {
            return Fate::Clean;
        }
        let u: f64 = self.rng.random();
        let mut acc = 0.0;
        let table = [
            (c.loss, 0u8),
            (c.dup, 1),
            (c.reorder, 2),
            (c.corrupt, 3),
            (c.truncate, 4),
            (c.wrong_id, 5),
            (c.foreign, 6),
        ];
        for (p, tag) in table {
            acc += p;
            if u < acc {
                return match tag {
                    0 => Fate::Dropped,
                    1 => Fate::Duplicated,
                    2 => Fate::Reordered,
                    3 => Fate::Corrupted(match self.rng.random_range(0..4u8) {
                        0 => CorruptKind::PacketSize,
                        1 => CorruptKind::State,
                        2 => CorruptKind::Quality,
                        _ => CorruptKind::NanWrench,
                    }),
                    4 => Fate::Truncated(self.rng.random_range(8..MSR_LEN)),
                    5 => Fate::WrongId,
                    _ => Fate::Foreign,
                };
            }
        }
        Fate::Clean
    }
}

/// Adds `w.offset` to `estExtTcpFT` if the measurement's timestamp is in the window.
fn offset_wrench(bytes: &mut [u8; MSR_LEN], w: &crate::config::WrenchOffset) -> bool {
    let mut ts = [0u8; 4];
    ts.copy_from_slice(&bytes[OFF_TIMESTAMP..OFF_TIMESTAMP + 4]);
    if !w.active_at(f64::from(f32::from_le_bytes(ts))) {
        return false;
    }
    for (i, add) in w.offset.iter().enumerate() {
        let off = OFF_EST_EXT_TCP_FT + 4 * i;
        let mut b = [0u8; 4];
        b.copy_from_slice(&bytes[off..off + 4]);
        let v = f64::from(f32::from_le_bytes(b)) + add;
        bytes[off..off + 4].copy_from_slice(&(v as f32).to_le_bytes());
    }
    true
}

fn corrupt(bytes: &mut [u8; MSR_LEN], kind: CorruptKind, rng: &mut ChaCha8Rng) {
    match kind {
        CorruptKind::PacketSize => {
            bytes[OFF_PACKET_SIZE..OFF_PACKET_SIZE + 2].copy_from_slice(&915u16.to_le_bytes());
        }
        CorruptKind::State => bytes[OFF_STATE..OFF_STATE + 2].copy_from_slice(&7u16.to_le_bytes()),
        CorruptKind::Quality => {
            bytes[OFF_QUALITY..OFF_QUALITY + 2].copy_from_slice(&9u16.to_le_bytes());
        }
        CorruptKind::NanWrench => {
            let i = rng.random_range(0..6usize);
            let off = OFF_EST_EXT_TCP_FT + 4 * i;
            bytes[off..off + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn datagram(seq: u16) -> [u8; MSR_LEN] {
        let mut b = [0u8; MSR_LEN];
        b[0..2].copy_from_slice(&seq.to_le_bytes());
        b[4..6].copy_from_slice(&(MSR_LEN as u16).to_le_bytes());
        b[6..8].copy_from_slice(&0x2006u16.to_le_bytes());
        b
    }

    fn drain(f: &mut FaultInjector, now: Duration) -> Vec<Delivery> {
        let mut v = Vec::new();
        while let Some(d) = f.poll_delivery(now) {
            v.push(d);
        }
        v
    }

    #[test]
    fn clean_link_passes_everything_unchanged() {
        let mut f = FaultInjector::new(&FaultConfig::default());
        for s in 0..100u16 {
            let d = datagram(s);
            f.submit(Duration::from_millis(u64::from(s)), &d);
            let out = drain(&mut f, Duration::from_millis(u64::from(s)));
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].payload(), &d[..]);
            assert!(!out[0].foreign);
        }
        assert_eq!(f.counts().expected_rejections(), 0);
        assert_eq!(f.counts().delivered, 100);
    }

    #[test]
    fn counts_match_what_comes_out() {
        let cfg = FaultConfig {
            seed: 3,
            loss: 0.1,
            dup: 0.05,
            reorder: 0.05,
            corrupt: 0.05,
            truncate: 0.05,
            wrong_id: 0.05,
            foreign: 0.05,
            ..FaultConfig::default()
        };
        let mut f = FaultInjector::new(&cfg).with_log(10_000);
        let mut out = Vec::new();
        let n = 5000u16;
        for s in 0..n {
            f.submit(Duration::from_millis(u64::from(s)), &datagram(s));
            out.extend(drain(&mut f, Duration::from_millis(u64::from(s))));
        }
        f.flush(Duration::from_millis(u64::from(n)));
        out.extend(drain(&mut f, Duration::from_secs(3600)));
        let c = *f.counts();
        // Every kind happened, and the outputs agree with the counts.
        for v in [
            c.dropped,
            c.duplicated,
            c.reordered,
            c.truncated,
            c.wrong_id,
            c.foreign,
        ] {
            assert!(v > 100, "{c:?}");
        }
        for v in [
            c.corrupted_packet_size,
            c.corrupted_state,
            c.corrupted_quality,
            c.corrupted_nan,
        ] {
            assert!(v > 20, "{c:?}");
        }
        let foreign = out.iter().filter(|d| d.foreign).count() as u64;
        assert_eq!(foreign, c.foreign);
        let short = out.iter().filter(|d| d.len != MSR_LEN).count() as u64;
        assert_eq!(short, c.truncated);
        let wrong_id = out
            .iter()
            .filter(|d| d.len >= 8 && d.bytes[6..8] == 0x1005u16.to_le_bytes())
            .count() as u64;
        assert_eq!(wrong_id, c.wrong_id);
        let nan = out
            .iter()
            .filter(|d| {
                (0..6).any(|i| {
                    f32::from_le_bytes(d.bytes[500 + 4 * i..504 + 4 * i].try_into().unwrap())
                        .is_nan()
                })
            })
            .count() as u64;
        assert_eq!(nan, c.corrupted_nan);
        let main = out.len() as u64 - foreign;
        assert_eq!(main, u64::from(n) - c.dropped + c.duplicated);
        assert_eq!(c.delivered, out.len() as u64);
        let logged = f.log().iter().filter(|r| r.fate == Fate::Dropped).count() as u64;
        assert_eq!(logged, c.dropped);
    }

    #[test]
    fn reorder_swaps_with_the_successor() {
        let cfg = FaultConfig {
            reorder: 1.0,
            ..FaultConfig::default()
        };
        let mut f = FaultInjector::new(&cfg);
        let mut seqs = Vec::new();
        for s in 0..6u16 {
            f.submit(Duration::from_millis(u64::from(s)), &datagram(s));
            seqs.extend(
                drain(&mut f, Duration::from_millis(u64::from(s)))
                    .iter()
                    .map(|d| u16::from_le_bytes([d.bytes[0], d.bytes[1]])),
            );
        }
        assert_eq!(seqs, vec![1, 0, 3, 2, 5, 4]);
        assert_eq!(f.counts().reordered, 3);
    }

    /// The scripted rising jitter: the extra delay stays within 0..jitter_ms + ramp × t and its
    /// spread grows with t (mean absolute deviation of uniform 0..J is J/4).
    #[test]
    fn jitter_ramp_rises_linearly_from_the_first_datagram() {
        let cfg = FaultConfig {
            seed: 3,
            jitter_ramp_ms_per_s: 1.0,
            ..FaultConfig::default()
        };
        let mut f = FaultInjector::new(&cfg);
        let t0 = Duration::from_secs(100);
        let mut extra = Vec::new();
        // 10 ms period for 8 s: the ramp reaches 8 ms, below the period, so FIFO never binds.
        for k in 0..800u64 {
            let now = t0 + Duration::from_millis(10 * k);
            f.submit(now, &datagram(k as u16));
            for d in drain(&mut f, now + Duration::from_secs(1)) {
                extra.push(((now - t0).as_secs_f64(), (d.at - now).as_secs_f64() * 1e3));
            }
        }
        assert_eq!(extra.len(), 800);
        for &(t, ms) in &extra {
            assert!((0.0..=t * 1.0 + 1e-9).contains(&ms), "{ms} ms at {t} s");
        }
        let mad = |from: f64| {
            let v: Vec<f64> = extra
                .iter()
                .filter(|(t, _)| (from..from + 1.0).contains(t))
                .map(|&(_, ms)| ms)
                .collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (x - m).abs()).sum::<f64>() / v.len() as f64
        };
        // Around t = 1.5 s the jitter is ≈ 1.5 ms (MAD ≈ 0.375), around 6.5 s ≈ 6.5 ms (≈ 1.6).
        assert!(
            mad(1.0) < 0.6 && mad(6.0) > 1.2,
            "{} {}",
            mad(1.0),
            mad(6.0)
        );
        assert!(cfg.validate().is_ok() && !cfg.is_clean());
        let mut bad = cfg;
        bad.jitter_ramp_ms_per_s = -1.0;
        assert!(bad.validate().is_err());
    }

    #[test]
    fn jitter_keeps_fifo_order_and_same_seed_same_faults() {
        let cfg = FaultConfig {
            seed: 9,
            jitter_ms: 5.0,
            loss: 0.2,
            ..FaultConfig::default()
        };
        let run = |cfg: &FaultConfig| {
            let mut f = FaultInjector::new(cfg);
            let mut out = Vec::new();
            for s in 0..500u16 {
                let now = Duration::from_millis(u64::from(s));
                f.submit(now, &datagram(s));
                out.extend(
                    drain(&mut f, now)
                        .iter()
                        .map(|d| (d.at, u16::from_le_bytes([d.bytes[0], d.bytes[1]]))),
                );
            }
            out.extend(
                drain(&mut f, Duration::from_secs(10))
                    .iter()
                    .map(|d| (d.at, u16::from_le_bytes([d.bytes[0], d.bytes[1]]))),
            );
            out
        };
        let a = run(&cfg);
        assert!(a.windows(2).all(|w| w[0].1 < w[1].1 && w[0].0 <= w[1].0));
        assert_eq!(a, run(&cfg));
        let other = run(&FaultConfig { seed: 10, ..cfg });
        assert_ne!(a, other);
    }

    #[test]
    fn wrench_offset_is_added_in_its_window_only_and_counted() {
        let mut cfg = FaultConfig::default();
        cfg.apply_spec("wrench_offset=fz:15/tx:-0.5@0.015..0.045")
            .unwrap();
        assert!(!cfg.is_clean());
        let mut f = FaultInjector::new(&cfg);
        let mut seen = Vec::new();
        for s in 0..10u16 {
            let mut d = datagram(s);
            // KRC time 10 ms per tick; wrench (1, 2, 3, 4, 5, 6).
            d[OFF_TIMESTAMP..OFF_TIMESTAMP + 4]
                .copy_from_slice(&(f32::from(s) * 0.01).to_le_bytes());
            for i in 0..6 {
                let off = OFF_EST_EXT_TCP_FT + 4 * i;
                d[off..off + 4].copy_from_slice(&(i as f32 + 1.0).to_le_bytes());
            }
            let now = Duration::from_millis(u64::from(s));
            f.submit(now, &d);
            for out in drain(&mut f, now) {
                let w: Vec<f32> = (0..6)
                    .map(|i| {
                        let off = OFF_EST_EXT_TCP_FT + 4 * i;
                        f32::from_le_bytes(out.bytes[off..off + 4].try_into().unwrap())
                    })
                    .collect();
                seen.push(w);
            }
        }
        assert_eq!(seen.len(), 10);
        for (s, w) in seen.iter().enumerate() {
            // Ticks 2, 3, 4 (0.02, 0.03, 0.04 s) are inside; the bounds sit between ticks.
            if (2..5).contains(&s) {
                assert_eq!(w, &[1.0, 2.0, 18.0, 3.5, 5.0, 6.0], "tick {s}");
            } else {
                assert_eq!(w, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], "tick {s}");
            }
        }
        assert_eq!(f.counts().wrench_offset, 3);
        // Other fault counts are untouched by it.
        assert_eq!(f.counts().expected_rejections(), 0);
        assert_eq!(f.counts().delivered, 10);
    }

    #[test]
    fn wrench_offset_spec_errors_name_the_part() {
        let err = |spec: &str| {
            FaultConfig::default()
                .apply_spec(spec)
                .unwrap_err()
                .to_string()
        };
        let e = err("wrench_offset=fz:15");
        assert!(e.contains("wrench_offset") && e.contains("FROM..TO"), "{e}");
        let e = err("wrench_offset=fw:15@1..2");
        assert!(e.contains("axis \"fw\"") && e.contains("fx fy fz"), "{e}");
        let e = err("wrench_offset=fz:lots@1..2");
        assert!(e.contains("fz value \"lots\""), "{e}");
        let e = err("wrench_offset=fz:15@1-2");
        assert!(e.contains("window \"1-2\""), "{e}");
        let e = err("wrench_offset=fz:15@a..2");
        assert!(e.contains("start \"a\""), "{e}");
        let e = err("wrench_offset=fz:15@3..2");
        assert!(e.contains("faults.wrench_offset.to_s"), "{e}");
        let e = err("wrench_offset=fz:1e9@1..2");
        assert!(e.contains("offset[2] (fz)"), "{e}");
        let e = err("wrench_offset=fz:1@-1..2");
        assert!(e.contains("faults.wrench_offset.from_s"), "{e}");
        // A valid one survives a TOML round trip of the config.
        let mut c = FaultConfig::default();
        c.apply_spec("wrench_offset=FX:-3/fz:15@20..26,seed=4")
            .unwrap();
        let w = c.wrench_offset.unwrap();
        assert_eq!(w.offset, [-3.0, 0.0, 15.0, 0.0, 0.0, 0.0]);
        assert_eq!((w.from_s, w.to_s), (20.0, 26.0));
        let text = toml::to_string(&c).unwrap();
        let back: FaultConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn reply_loss_is_counted() {
        let cfg = FaultConfig {
            reply_loss: 0.5,
            ..FaultConfig::default()
        };
        let mut f = FaultInjector::new(&cfg);
        let kept = (0..1000).filter(|_| f.accept_reply()).count() as u64;
        assert_eq!(kept + f.counts().reply_dropped, 1000);
        assert!((400..600).contains(&kept));
    }
}
