//! The real-time FRI thread: receive → parse → session → reply → push one [`WrenchSample`].
//!
//! Contract (checked by `tests/rt_no_alloc.rs` with a counting allocator):
//! - After [`RtLoop::new`] nothing here allocates, locks, logs or does I/O other than the one
//!   socket: state is owned and preallocated (receive and reply buffers, the session with its
//!   fixed event queue, the ring producers for samples and reply latencies), counters are `Relaxed`
//!   atomics with this thread as their only writer.
//! - Each fresh measurement is answered *first*, to the source address and port it came from,
//!   before any other work; the time from receive to reply-sent is recorded.
//! - Every datagram is counted once by outcome: rejected (by [`RejectReason`]), duplicate,
//!   reordered, or fresh (first / next / gap / restart), so the counters add up exactly.
//!   Datagrams from sources off the allow-list are dropped by the socket and counted there;
//!   datagrams from an allowed source that is not the session's controller
//!   (`Session::admit`, source pinning) are dropped before parsing, unanswered, and counted as
//!   `other_source` (logged, rate-limited, by the telemetry thread, never here).
//! - Then a [`WrenchSample`] goes into the ring; a full ring drops it and counts the drop
//!   (never blocks). The watchdog (`Session::poll_timeout`) pushes a `CONTROLLER_LOST` marker
//!   after `watchdog_cycles` silent periods; a restarted controller is simply a new session
//!   state (`CONTROLLER_RESTARTED`), the daemon keeps running. A CMD→MON fallback flags the
//!   sample (`FALLBACK_TO_MON`) and counts.
//! - With the flight recorder on, every datagram (rejected, other source, duplicate and
//!   reordered ones included) and every lost marker also becomes one `Copy`
//!   [`CycleRecord`] pushed after the reply into its own ring ([`CycleTap`]: a full ring drops
//!   and counts in the next record, never blocks), with the thread's context switches read by
//!   one `getrusage(RUSAGE_THREAD)` call.
//! - The thread sleeps in the kernel (blocking receive with a timeout), never spins.
//! - What it counts that the session does not (datagrams, rejections, replies, ring drops) it
//!   counts in [`FriCounters`]; the sequence counters are the session's own
//!   (`Session::counters()`), copied into the same atomics after each step. The loop holds
//!   that one `Arc` of atomics and no other shared state: no lock is reachable from it.
//! - Time comes from the [`Clock`] it is given ([`crate::clock::SystemClock`] in the daemon), so
//!   tests drive the watchdog with a `ManualClock`.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::time::Duration;

use contactd_fri::session::{Accepted, Event, Session};
use contactd_fri::socket::FriSocket;
use contactd_fri::wire::{CMD_LEN, FriQuality, FriState, MsrRepr, RejectReason};

use crate::blackbox::{CycleRecord, CycleTap, Outcome};
use crate::clock::Clock;
use crate::sample::{WrenchSample, flags};
use crate::telemetry::{FriCounters, LatencyExchange, REJECT_SLOTS};
use crate::wake::ClassifierWake;

/// Receive buffer size: larger than a measurement so oversized datagrams are seen as such.
pub const RECV_BUF: usize = contactd_fri::socket::RECV_BUF_LEN;

/// Counter slot of a rejection reason.
pub const fn reject_index(r: RejectReason) -> usize {
    let i = r.index();
    if i < REJECT_SLOTS {
        i
    } else {
        REJECT_SLOTS - 1
    }
}

/// Names of the counter slots, for `Telemetry::new`.
pub fn reject_names() -> [&'static str; REJECT_SLOTS] {
    let mut names = [""; REJECT_SLOTS];
    for r in RejectReason::ALL {
        names[reject_index(r)] = r.as_str();
    }
    names
}

/// Everything [`RtLoop::new`] needs; build it on any thread, run the loop on the FRI thread.
#[derive(Debug)]
pub struct RtParts<C: Clock> {
    /// The bound FRI socket.
    pub socket: FriSocket,
    /// The sans-IO session.
    pub session: Session,
    /// Samples to the classifier thread.
    pub tx: rtrb::Producer<WrenchSample>,
    /// One record per datagram to the flight recorder (`None` = `blackbox.enabled = false`).
    pub blackbox: Option<CycleTap>,
    /// The counters this thread writes (and nothing else of the telemetry).
    pub counters: Arc<FriCounters>,
    /// Reply latencies to the telemetry thread (one value per answer).
    pub latency: LatencyExchange,
    /// Wakes the classifier thread after a push when someone waits ([`ClassifierWake`]).
    pub wake: Option<ClassifierWake>,
    /// Set to stop the loop.
    pub shutdown: Arc<AtomicBool>,
    /// KRL numbering (1..=16: `$FRI_TO_INT[n]`) of the ground-truth phase slot.
    pub truth_slot: u8,
    /// Longest blocking receive (bounds shutdown latency).
    pub max_wait: Duration,
    /// Where time comes from.
    pub clock: C,
}

/// The FRI loop's state: only what the loop uses.
#[derive(Debug)]
pub struct RtLoop<C: Clock> {
    socket: FriSocket,
    session: Session,
    tx: rtrb::Producer<WrenchSample>,
    blackbox: Option<CycleTap>,
    counters: Arc<FriCounters>,
    latency: LatencyExchange,
    wake: Option<ClassifierWake>,
    shutdown: Arc<AtomicBool>,
    truth_slot: usize,
    max_wait: Duration,
    clock: C,
    current_wait: Duration,
    rx_buf: [u8; RECV_BUF],
    tx_buf: [u8; CMD_LEN],
    last_sample: Option<WrenchSample>,
    overflowed: bool,
    foreign_seen: u64,
    /// The peer last stored in `counters.peer`.
    shown_peer: Option<SocketAddr>,
}

impl<C: Clock> RtLoop<C> {
    /// Takes the parts; allocates nothing after this.
    pub fn new(p: RtParts<C>) -> RtLoop<C> {
        RtLoop {
            socket: p.socket,
            session: p.session,
            tx: p.tx,
            blackbox: p.blackbox,
            counters: p.counters,
            latency: p.latency,
            wake: p.wake,
            shutdown: p.shutdown,
            truth_slot: usize::from(p.truth_slot.clamp(1, 16)) - 1,
            max_wait: p.max_wait,
            clock: p.clock,
            current_wait: Duration::ZERO,
            rx_buf: [0; RECV_BUF],
            tx_buf: [0; CMD_LEN],
            last_sample: None,
            overflowed: false,
            foreign_seen: 0,
            shown_peer: None,
        }
    }

    /// Runs until the shutdown flag is set.
    pub fn run(mut self) {
        while !self.shutdown.load(Relaxed) {
            self.step();
        }
        // Drop the producer, then wake the classifier: it sleeps until data or this hang-up
        // (no polling timeout needed to notice the end).
        let wake = self.wake.take();
        drop(self);
        if let Some(w) = wake {
            w.now();
        }
    }

    /// One receive (or timeout) and everything that follows from it.
    pub fn step(&mut self) {
        self.arm_timeout();
        match self.socket.recv(&mut self.rx_buf) {
            Ok(Some((len, from))) => self.on_datagram(len, from),
            Ok(None) => {}
            Err(_) => {
                self.counters.recv_errors.fetch_add(1, Relaxed);
            }
        }
        self.sync_foreign();
        let now = self.clock.mono();
        if let Some(deadline) = self.session.poll_timeout()
            && now >= deadline
        {
            self.session.on_timeout(now);
            let fl = self.drain_events();
            if fl & flags::CONTROLLER_LOST != 0 {
                self.push_lost_marker();
            }
        }
        self.counters.copy_session(self.session.counters());
    }

    /// Sets the receive timeout to the watchdog deadline when a controller is active (so
    /// silence is noticed on time) and to `max_wait` otherwise. Changes it only when it moves
    /// by more than a quarter, which in steady state is never.
    fn arm_timeout(&mut self) {
        let now = self.clock.mono();
        let want = match self.session.poll_timeout() {
            Some(deadline) => deadline
                .saturating_sub(now)
                .max(Duration::from_micros(100))
                .min(self.max_wait),
            None => self.max_wait,
        };
        let cur = self.current_wait;
        if (cur.is_zero() || want < cur.mul_f32(0.75) || want > cur.mul_f32(1.25))
            && self.socket.set_read_timeout(Some(want)).is_ok()
        {
            self.current_wait = want;
        }
    }

    fn sync_foreign(&mut self) {
        let n = self.socket.foreign_dropped();
        if n != self.foreign_seen {
            let d = n.saturating_sub(self.foreign_seen);
            self.counters.foreign.fetch_add(d, Relaxed);
            self.counters.datagrams.fetch_add(d, Relaxed);
            self.foreign_seen = n;
        }
    }

    fn on_datagram(&mut self, len: usize, from: SocketAddr) {
        let recv_mono_ns = self.clock.mono_ns();
        let recv_realtime_ns = self.clock.realtime_ns();
        let c = &self.counters;
        c.datagrams.fetch_add(1, Relaxed);
        // Source pinning before parsing: another sender's bytes never reach the session.
        if !self.session.admit(from) {
            c.other_source
                .store(self.session.counters().other_source, Relaxed);
            c.last_other_source.store(from);
            self.tap(CycleRecord::unparsed(
                Outcome::OtherSource,
                recv_mono_ns,
                recv_realtime_ns,
            ));
            return;
        }
        let msr = match MsrRepr::parse(&self.rx_buf[..len.min(RECV_BUF)]) {
            Ok(m) => m,
            Err(e) => {
                c.rejected.fetch_add(1, Relaxed);
                c.rejected_by_reason[reject_index(e.kind())].fetch_add(1, Relaxed);
                let mut r =
                    CycleRecord::unparsed(Outcome::Rejected, recv_mono_ns, recv_realtime_ns);
                r.reject = Some(e.kind());
                self.tap(r);
                return;
            }
        };
        let now = std::time::Duration::from_nanos(recv_mono_ns);
        let Some(outcome) = self.session.on_measurement_from(now, from, &msr) else {
            return; // admitted above, so unreachable; nothing to answer either way
        };
        // Answer first: nothing else happens between the session step and the send.
        let mut reply_mono_ns = 0;
        if let Some(n) = self.session.poll_transmit(now, &mut self.tx_buf) {
            match self.socket.send_to(&self.tx_buf[..n], from) {
                Ok(_) => {
                    reply_mono_ns = self.clock.mono_ns();
                    c.replied.fetch_add(1, Relaxed);
                    self.latency
                        .record(reply_mono_ns.saturating_sub(recv_mono_ns));
                }
                Err(_) => {
                    c.reply_errors.fetch_add(1, Relaxed);
                }
            }
        }
        if self.shown_peer != Some(from) {
            self.counters.peer.store(from);
            self.shown_peer = Some(from);
        }
        let mut fl = self.drain_events();
        if self.blackbox.is_some() {
            self.tap(CycleRecord {
                outcome: Outcome::of(outcome),
                reject: None,
                fri_seq: msr.send_seq,
                fri_timestamp: msr.timestamp,
                recv_mono_ns,
                recv_realtime_ns,
                reply_mono_ns,
                state: msr.state.to_wire() as u8,
                quality: msr.quality.to_wire() as u8,
                period_s: msr.desired_msr_sample_time,
                stat: msr.stat,
                missing: outcome.missing(),
                flags: fl
                    | if matches!(outcome, Accepted::Restart { .. }) {
                        flags::CONTROLLER_RESTARTED
                    } else {
                        0
                    },
                nvcsw: 0,
                nivcsw: 0,
                dropped_before: 0,
            });
        }
        if !outcome.is_fresh() {
            return;
        }
        let c = &self.counters;
        // Wire codes fit a byte (FRI states 0..=2, qualities 0..=3).
        c.state.store(msr.state.to_wire() as u8, Relaxed);
        c.quality.store(msr.quality.to_wire() as u8, Relaxed);
        // The controller's own link figures, for the link-health record (relaxed stores only).
        c.store_stat(&msr);
        if matches!(outcome, Accepted::Restart { .. }) {
            fl |= flags::CONTROLLER_RESTARTED;
        }
        if self.overflowed {
            fl |= flags::RING_OVERFLOW;
        }
        let sample = WrenchSample {
            fri_seq: msr.send_seq,
            fri_timestamp: msr.timestamp,
            recv_realtime_ns,
            recv_mono_ns,
            reply_mono_ns,
            wrench: msr.wrench(),
            state: msr.state,
            quality: msr.quality,
            truth_phase: msr.krl.int[self.truth_slot],
            missing_before: outcome.missing(),
            flags: fl,
        };
        self.last_sample = Some(sample);
        self.push(sample);
        if let Some(w) = &self.wake {
            // A futex wake only when someone waits for the sample now or the ring is filling
            // (`crate::wake`); no allocation, no lock.
            w.after_push(self.tx.slots());
        }
    }

    /// One record to the flight recorder, after the reply (a full ring drops it, never blocks).
    fn tap(&mut self, r: CycleRecord) {
        if let Some(t) = self.blackbox.as_mut() {
            t.push(r);
        }
    }

    fn push(&mut self, sample: WrenchSample) {
        self.overflowed = self.tx.push(sample).is_err();
        if self.overflowed {
            self.counters.ring_drops.fetch_add(1, Relaxed);
        }
    }

    fn push_lost_marker(&mut self) {
        let now_rt = self.clock.realtime_ns();
        let now_mono = self.clock.mono_ns();
        let base = self.last_sample.unwrap_or(WrenchSample {
            fri_seq: 0,
            fri_timestamp: 0.0,
            recv_realtime_ns: 0,
            recv_mono_ns: 0,
            reply_mono_ns: 0,
            wrench: [0.0; 6],
            state: FriState::Off,
            quality: FriQuality::Unacceptable,
            truth_phase: 0,
            missing_before: 0,
            flags: 0,
        });
        let mut rec = CycleRecord::unparsed(Outcome::Lost, now_mono, now_rt);
        rec.fri_seq = base.fri_seq;
        rec.flags = flags::CONTROLLER_LOST;
        self.tap(rec);
        let marker = WrenchSample {
            recv_realtime_ns: now_rt,
            recv_mono_ns: now_mono,
            reply_mono_ns: 0,
            missing_before: 0,
            flags: flags::CONTROLLER_LOST
                | if self.overflowed {
                    flags::RING_OVERFLOW
                } else {
                    0
                },
            ..base
        };
        self.push(marker);
        if let Some(w) = &self.wake {
            w.now();
        }
    }

    /// Drains the session's events into the connected flag and returns the flags they imply
    /// (the session counts them itself).
    fn drain_events(&mut self) -> u32 {
        let c = &self.counters;
        let mut fl = 0;
        while let Some(ev) = self.session.poll_event() {
            match ev {
                Event::FallbackToMon { .. } => {
                    fl |= flags::FALLBACK_TO_MON;
                }
                Event::ControllerLost { .. } => {
                    c.connected.store(false, Relaxed);
                    fl |= flags::CONTROLLER_LOST;
                }
                Event::Connected { .. } | Event::Recovered { .. } => {
                    c.connected.store(true, Relaxed);
                }
                Event::ControllerRestarted { .. } => {
                    c.connected.store(true, Relaxed);
                    fl |= flags::CONTROLLER_RESTARTED;
                }
                Event::StateChanged { .. }
                | Event::QualityChanged { .. }
                | Event::SequenceGap { .. }
                | Event::Duplicate { .. }
                | Event::Reordered { .. } => {}
            }
        }
        fl
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;
    use crate::telemetry::latency_exchange;
    use contactd_fri::session::SessionConfig;
    use contactd_fri::socket::SocketOptions;
    use contactd_fri::wire::MSR_LEN;

    /// The watchdog follows the injected clock, not the wall: however long the host stalls
    /// this test, the controller is lost exactly when the test moves time past the deadline.
    #[test]
    fn watchdog_follows_the_injected_clock() {
        let socket = FriSocket::bind(
            "127.0.0.1:0".parse().unwrap(),
            &SocketOptions {
                read_timeout: Some(Duration::from_millis(2)),
                ..SocketOptions::default()
            },
        )
        .unwrap();
        let addr = socket.local_addr().unwrap();
        let clock = ManualClock::at(1_000_000_000);
        let counters = Arc::new(FriCounters::new());
        let (tx, mut rx) = rtrb::RingBuffer::new(16);
        let (latency, _drain) = latency_exchange(64);
        let mut rt = RtLoop::new(RtParts {
            socket,
            session: Session::new(SessionConfig::default()),
            tx,
            blackbox: None,
            counters: Arc::clone(&counters),
            latency,
            wake: None,
            shutdown: Arc::new(AtomicBool::new(false)),
            truth_slot: 8,
            max_wait: Duration::from_millis(2),
            clock: clock.clone(),
        });
        let krc = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let m = MsrRepr {
            send_seq: 1,
            desired_msr_sample_time: 0.01,
            desired_cmd_sample_time: 0.01,
            ..MsrRepr::default()
        };
        let mut buf = [0u8; MSR_LEN];
        m.emit(&mut buf);
        krc.send_to(&buf, addr).unwrap();
        while counters.session.accepted.load(Relaxed) == 0 {
            rt.step();
        }
        let first = rx.pop().unwrap();
        assert_eq!(
            first.recv_mono_ns, 1_000_000_000,
            "the sample is stamped by the clock"
        );
        // Real time passes (each step waits up to 2 ms in the kernel), the clock does not.
        for _ in 0..20 {
            rt.step();
        }
        assert_eq!(counters.session.lost.load(Relaxed), 0);
        assert!(rx.pop().is_err());
        // Three 10 ms periods of silence on the clock: the watchdog fires on the next step.
        clock.advance(Duration::from_millis(31));
        rt.step();
        assert_eq!(counters.session.lost.load(Relaxed), 1);
        let marker = rx.pop().unwrap();
        assert!(marker.flags & flags::CONTROLLER_LOST != 0);
        assert_eq!(marker.fri_seq, 1);
        assert!(!counters.connected.load(Relaxed));
    }
}
