//! The remote side of an FRI session, sans-IO (quinn-proto shape).
//!
//! The session never reads a clock and never touches a socket: every call that depends on time
//! takes `now: Duration` since an arbitrary monotonic epoch. That makes it deterministic, so the
//! emulator, replays and tests can drive it faster than real time.
//!
//! # Driving it
//!
//! ```
//! use core::time::Duration;
//! use contactd_fri::session::{Session, SessionConfig};
//! use contactd_fri::wire::{MsrRepr, CmdRepr, CMD_LEN};
//!
//! let mut session = Session::new(SessionConfig::default());
//! let msr = MsrRepr { send_seq: 41, ..MsrRepr::default() };
//! let now = Duration::from_millis(5);
//! let _outcome = session.on_measurement(now, &msr);          // 1. after each valid datagram
//! let mut buf = [0u8; CMD_LEN];
//! if let Some(len) = session.poll_transmit(now, &mut buf) {   // 2. then send the reply at once
//!     assert_eq!(CmdRepr::parse(&buf[..len]).unwrap().refl_seq, 41);
//! }
//! while let Some(_event) = session.poll_event() {}            // 3. then drain events
//! // 4. when the socket read times out: if now >= poll_timeout(), call on_timeout(now).
//! ```
//!
//! # Sequence rules (controller counter `sendSeqCount`, u16, wraps 65535 → 0)
//!
//! With `last` the newest counter accepted so far and `fwd = seq - last`, `back = last - seq`
//! (both wrapping u16):
//!
//! | condition | outcome |
//! |---|---|
//! | first measurement of the session | [`Accepted::First`] |
//! | `fwd == 1` | [`Accepted::Next`] |
//! | `2 <= fwd <= 1 + max_gap` (default 1000) | [`Accepted::Gap`] with `missing = fwd - 1` |
//! | `fwd == 0`, or `back <= 64` and that counter was already seen | [`Accepted::Duplicate`] |
//! | `1 <= back <= reorder_window` (default 100), not seen | [`Accepted::Reordered`] (late) |
//! | anything else (a jump forward > 1 + max_gap or backward > reorder_window) | [`Accepted::Restart`] |
//! | after [`Event::ControllerLost`], a counter among the last 64 that a gap reported missing | [`Accepted::Reordered`] (held back across the silence) |
//! | after [`Event::ControllerLost`], `fwd == 0` (a copy of the last measurement) | [`Accepted::Duplicate`] |
//! | after [`Event::ControllerLost`], anything else but `Next`/`Gap` | [`Accepted::Restart`] |
//!
//! `First`, `Next`, `Gap` and `Restart` are *fresh*: they become the last measurement, update
//! state and quality, and arm one reply. `Duplicate` and `Reordered` are stale: they are counted
//! and reported but change nothing else and are not answered (a newer one already was).
//! A late datagram that filled a gap does not reduce `missing` (it arrived too late to use).
//!
//! # Source pinning (`docs/fri-protocol.md` §1)
//!
//! A session belongs to one source, IP address and UDP port (IPv4-mapped IPv6 compares equal
//! to its IPv4 form). Call [`Session::admit`] with each datagram's source *before* parsing it:
//!
//! | session | source | `admit` |
//! |---|---|---|
//! | `controller` pinned in the config | that address | true |
//! | `controller` pinned in the config | any other | false |
//! | no peer yet, or the peer was declared lost ([`Event::ControllerLost`]) | any | true |
//! | peer alive | the peer | true |
//! | peer alive | any other | false |
//!
//! A refused datagram is counted in [`SessionCounters::other_source`] (its source kept in
//! [`Session::last_other_source`]) and must be dropped unparsed and unanswered: a reply goes to
//! whoever sent, so answering a second sender would advance our own counter between two
//! replies to the real controller, and letting its counter into the session could restart it.
//! [`Session::on_measurement_from`] takes the source up as the peer; a source different from a
//! lost peer is a new controller and always starts with [`Accepted::Restart`], whatever its
//! counter. [`Session::on_measurement`] ignores sources (for callers that have only one).
//!
//! # Reply rules
//!
//! Each reply carries `reflSeqCount = msr.sendSeqCount` of the measurement answered, our own
//! counter (+1 per reply, wrapping), the KRL outputs from [`Session::set_krl_out`], and the
//! frozen `cmdFlags`. Positions mirror the KRC's setpoint (`jntPos = cmdJntPos +
//! cmdJntPosFriOffset`, `cartPos = cmdCartPos + cmdCartPosFriOffset` element-wise) in MON, in
//! OFF, whenever `robot.power == 0`, and in CMD unless a command was set with
//! [`Session::set_command`]: contactd only monitors, so by default the robot holds bumplessly.
//! Stiffness and damping always carry valid values. `cmdFlags` can change only outside CMD.
//!
//! # Contracts
//!
//! No allocation after [`Session::new`] (events go to a fixed ring of [`EVENT_CAPACITY`];
//! overflow is counted in [`SessionCounters::events_dropped`]). No panics on any input.

use core::fmt;
use core::net::SocketAddr;
use core::time::Duration;

use crate::wire::{
    CMD_LEN, CmdRepr, DEFAULT_CART_DAMPING, DEFAULT_CART_STIFFNESS, DEFAULT_JNT_DAMPING,
    DEFAULT_JNT_STIFFNESS, FriQuality, FriState, KrlData, MsrRepr, cmd_flags,
};

/// Capacity of the event queue.
pub const EVENT_CAPACITY: usize = 64;

/// Configuration, fixed at [`Session::new`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SessionConfig {
    /// Watchdog: [`Event::ControllerLost`] after this many `desiredMsrSampleTime` periods without
    /// a fresh measurement (peers use 3).
    pub watchdog_cycles: u32,
    /// Initial `cmdFlags` (default 0: nothing commanded, the KRL program keeps control).
    pub cmd_flags: u32,
    /// Initial KRL outputs (`$FRI_FRM_*`).
    pub krl_out: KrlData,
    /// First value of our own send counter.
    pub initial_send_seq: u16,
    /// Largest forward jump still counted as a gap (`missing <= max_gap`); beyond it: restart.
    pub max_gap: u16,
    /// Largest backward step still counted as a late datagram; beyond it: restart.
    pub reorder_window: u16,
    /// Period used for the watchdog before the first measurement and when
    /// `desiredMsrSampleTime` is outside 0.5 ms..=1 s.
    pub fallback_period: Duration,
    /// Stiffness/damping sent when not commanding (valid values, so the KRC accepts them).
    pub default_gains: Gains,
    /// The one controller source (IP and port) this session ever takes up; `None` = the first
    /// source that sends a valid measurement, and after [`Event::ControllerLost`] the next one
    /// (see "Source pinning" in the module doc).
    pub controller: Option<SocketAddr>,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            watchdog_cycles: 3,
            cmd_flags: 0,
            krl_out: KrlData::default(),
            initial_send_seq: 0,
            max_gap: 1000,
            reorder_window: 100,
            fallback_period: Duration::from_millis(10),
            default_gains: Gains::default(),
            controller: None,
        }
    }
}

/// Impedance parameters sent in every reply.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    /// `cmd.jntStiffness`, Nm/rad.
    pub jnt_stiffness: [f32; 7],
    /// `cmd.jntDamping`, normalised.
    pub jnt_damping: [f32; 7],
    /// `cmd.cartStiffness`, wire order `[Cx, Cy, Cz, Ca(Rz), Cb(Ry), Cc(Rx)]`.
    pub cart_stiffness: [f32; 6],
    /// `cmd.cartDamping`, wire order.
    pub cart_damping: [f32; 6],
}

impl Default for Gains {
    fn default() -> Self {
        Gains {
            jnt_stiffness: DEFAULT_JNT_STIFFNESS,
            jnt_damping: DEFAULT_JNT_DAMPING,
            cart_stiffness: DEFAULT_CART_STIFFNESS,
            cart_damping: DEFAULT_CART_DAMPING,
        }
    }
}

/// A command for users who command in CMD. Used only while the KRC reports CMD with power on;
/// otherwise the reply mirrors. Cleared automatically on a CMD→MON fallback.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    /// `cmd.jntPos`; `None` = mirror the KRC's joint setpoint.
    pub jnt_pos: Option<[f32; 7]>,
    /// `cmd.cartPos`; `None` = mirror the KRC's Cartesian setpoint.
    pub cart_pos: Option<[f32; 12]>,
    /// `cmd.addJntTrq`, Nm.
    pub add_jnt_trq: [f32; 7],
    /// `cmd.addTcpFT`, **wire order** `[Fx, Fy, Fz, Tz, Ty, Tx]`.
    pub add_tcp_ft: [f32; 6],
    /// Impedance parameters.
    pub gains: Gains,
}

impl Default for Command {
    /// Mirror both setpoints, no additive terms, default gains: equivalent to not commanding.
    fn default() -> Self {
        Command {
            jnt_pos: None,
            cart_pos: None,
            add_jnt_trq: [0.0; 7],
            add_tcp_ft: [0.0; 6],
            gains: Gains::default(),
        }
    }
}

/// Errors of the session's control calls.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SessionError {
    /// `cmdFlags` may change only in MON/OFF; the KRC faults with "cmdFlags changed during cmd
    /// mode" otherwise. The old flags are kept.
    #[error(
        "cmdFlags change {current:#06x} -> {requested:#06x} refused: the KRC is in CMD (flags may change only in MON)"
    )]
    FlagsFrozen {
        /// Flags in force.
        current: u32,
        /// Flags asked for.
        requested: u32,
    },
    /// Reserved or unknown bits.
    #[error(
        "cmdFlags {flags:#06x} has unsupported bits {unsupported:#06x} (supported mask {supported:#06x})"
    )]
    UnsupportedFlags {
        /// Flags asked for.
        flags: u32,
        /// The offending bits.
        unsupported: u32,
        /// [`cmd_flags::SUPPORTED`].
        supported: u32,
    },
    /// A command value is NaN or infinite.
    #[error("command field {field}[{index}] is not finite")]
    NonFiniteCommand {
        /// Field name.
        field: &'static str,
        /// Element index.
        index: usize,
    },
}

/// How [`Session::on_measurement`] classified the controller's counter.
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Accepted {
    /// First measurement of the session.
    First,
    /// The expected counter.
    Next,
    /// `missing` measurements were skipped (lost in transit or by the KRC).
    Gap {
        /// Number of counters skipped.
        missing: u32,
    },
    /// Already seen; ignored.
    Duplicate,
    /// Older than the newest one; ignored.
    Reordered {
        /// How many counters behind the newest.
        late_by: u16,
    },
    /// The counter jumped (controller restart or counter reset); tracking restarts here.
    Restart {
        /// The counter before the jump.
        previous: u16,
    },
}

impl Accepted {
    /// Whether this measurement became the current one (and will be answered).
    #[must_use]
    pub const fn is_fresh(self) -> bool {
        matches!(
            self,
            Accepted::First | Accepted::Next | Accepted::Gap { .. } | Accepted::Restart { .. }
        )
    }
    /// Measurements missing before this one (0 unless [`Accepted::Gap`]).
    #[must_use]
    pub const fn missing(self) -> u32 {
        match self {
            Accepted::Gap { missing } => missing,
            _ => 0,
        }
    }
}

/// Something the application should know about; pull with [`Session::poll_event`].
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    /// The first measurement arrived.
    Connected {
        /// Its counter.
        seq: u16,
    },
    /// `intf.state` changed.
    StateChanged {
        /// Previous state (OFF before the first measurement).
        from: FriState,
        /// New state.
        to: FriState,
    },
    /// `intf.quality` changed.
    QualityChanged {
        /// Previous quality (UNACCEPTABLE before the first measurement).
        from: FriQuality,
        /// New quality.
        to: FriQuality,
    },
    /// The KRC went from CMD to MON (its own fallback or `friStop`); any command was dropped.
    FallbackToMon {
        /// Quality reported with the change.
        quality: FriQuality,
    },
    /// Counters were skipped.
    SequenceGap {
        /// The counter we expected.
        expected: u16,
        /// The counter received.
        got: u16,
        /// How many were skipped.
        missing: u32,
    },
    /// A counter arrived twice.
    Duplicate {
        /// The counter.
        seq: u16,
    },
    /// A counter arrived after a newer one.
    Reordered {
        /// The late counter.
        seq: u16,
        /// The newest counter at that time.
        latest: u16,
    },
    /// No fresh measurement for `watchdog_cycles` periods.
    ControllerLost {
        /// Time since the last fresh measurement.
        silent_for: Duration,
    },
    /// The counter jumped; tracking restarted.
    ControllerRestarted {
        /// The counter before.
        previous: u16,
        /// The counter now.
        got: u16,
    },
    /// Measurements arrive again after [`Event::ControllerLost`].
    Recovered {
        /// Length of the silence.
        silent_for: Duration,
    },
}

/// Monotonic counters (never reset).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SessionCounters {
    /// Measurements passed to [`Session::on_measurement`].
    pub received: u64,
    /// Fresh ones (First/Next/Gap/Restart).
    pub accepted: u64,
    /// Gap events.
    pub gaps: u64,
    /// Sum of missing counters over all gaps.
    pub missing: u64,
    /// Duplicates.
    pub duplicates: u64,
    /// Late (reordered) datagrams.
    pub reordered: u64,
    /// Restarts.
    pub restarts: u64,
    /// CMD→MON transitions.
    pub fallbacks: u64,
    /// Watchdog firings.
    pub lost: u64,
    /// Replies produced by [`Session::poll_transmit`].
    pub replies: u64,
    /// Refused `cmdFlags` changes.
    pub flag_refusals: u64,
    /// Events dropped because the queue was full.
    pub events_dropped: u64,
    /// Datagrams refused by [`Session::admit`]: from another source than the session's
    /// controller (never parsed into the session, never answered).
    pub other_source: u64,
}

/// Fixed-capacity FIFO; drops the newest on overflow (keeps order of what it has).
#[derive(Debug)]
struct EventQueue {
    buf: [Event; EVENT_CAPACITY],
    head: usize,
    len: usize,
}

impl EventQueue {
    fn new() -> Self {
        EventQueue {
            buf: [Event::Connected { seq: 0 }; EVENT_CAPACITY],
            head: 0,
            len: 0,
        }
    }
    fn push(&mut self, e: Event) -> bool {
        if self.len == EVENT_CAPACITY {
            return false;
        }
        let i = (self.head + self.len) % EVENT_CAPACITY;
        self.buf[i] = e;
        self.len += 1;
        true
    }
    fn pop(&mut self) -> Option<Event> {
        if self.len == 0 {
            return None;
        }
        let e = self.buf[self.head];
        self.head = (self.head + 1) % EVENT_CAPACITY;
        self.len -= 1;
        Some(e)
    }
}

/// The remote side's session state. See the module doc for the rules.
#[derive(Debug)]
pub struct Session {
    cfg: SessionConfig,
    counters: SessionCounters,
    events: EventQueue,
    last: Option<MsrRepr>,
    /// Bit i set = counter `last_seq - i` seen (bit 0 is `last_seq` itself).
    seen: u64,
    /// Bit i set = counter `last_seq - i` was counted missing by a gap and has not arrived.
    holes: u64,
    last_fresh_at: Option<Duration>,
    lost: bool,
    reply_pending: bool,
    own_seq: u16,
    flags: u32,
    krl_out: KrlData,
    command: Option<Command>,
    state: FriState,
    quality: FriQuality,
    /// The controller's source, once one was taken up (always the pinned one if pinned).
    peer: Option<SocketAddr>,
    last_other_source: Option<SocketAddr>,
}

/// Compares two sources with IPv4-mapped IPv6 folded to IPv4 (a dual-stack socket reports an
/// IPv4 sender as `::ffff:a.b.c.d`).
fn same_source(a: SocketAddr, b: SocketAddr) -> bool {
    a.port() == b.port() && a.ip().to_canonical() == b.ip().to_canonical()
}

impl Session {
    /// A session waiting for its first measurement. All memory is allocated here (inline).
    #[must_use]
    pub fn new(cfg: SessionConfig) -> Session {
        Session {
            cfg,
            counters: SessionCounters::default(),
            events: EventQueue::new(),
            last: None,
            seen: 0,
            holes: 0,
            last_fresh_at: None,
            lost: false,
            reply_pending: false,
            own_seq: cfg.initial_send_seq,
            flags: cfg.cmd_flags,
            krl_out: cfg.krl_out,
            command: None,
            state: FriState::Off,
            quality: FriQuality::Unacceptable,
            peer: cfg.controller,
            last_other_source: None,
        }
    }

    /// Whether a datagram from `from` may be parsed into this session (module doc, "Source
    /// pinning"). A refused one is counted in [`SessionCounters::other_source`]; drop it
    /// without parsing or answering it.
    pub fn admit(&mut self, from: SocketAddr) -> bool {
        let ok = match (self.cfg.controller, self.peer) {
            (Some(pinned), _) => same_source(pinned, from),
            (None, None) => true,
            (None, Some(peer)) => self.lost || same_source(peer, from),
        };
        if !ok {
            self.counters.other_source += 1;
            self.last_other_source = Some(from);
        }
        ok
    }

    /// [`Session::on_measurement`] for a measurement from `from`: `None` (counted in
    /// [`SessionCounters::other_source`], nothing else changed) if [`Session::admit`] refuses
    /// the source. A source other than the previous peer is taken up as a new controller:
    /// [`Accepted::Restart`] whatever its counter.
    pub fn on_measurement_from(
        &mut self,
        now: Duration,
        from: SocketAddr,
        msr: &MsrRepr,
    ) -> Option<Accepted> {
        if !self.admit(from) {
            return None;
        }
        let new_source = self.peer.is_some_and(|p| !same_source(p, from));
        self.peer = Some(from);
        Some(self.measurement(now, msr, new_source))
    }

    /// The controller's source: the pinned one, else the source taken up last (`None` before
    /// the first measurement from [`Session::on_measurement_from`]).
    #[must_use]
    pub const fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// The source of the last datagram [`Session::admit`] refused.
    #[must_use]
    pub const fn last_other_source(&self) -> Option<SocketAddr> {
        self.last_other_source
    }

    fn push(&mut self, e: Event) {
        if !self.events.push(e) {
            self.counters.events_dropped += 1;
        }
    }

    /// Feeds one validated measurement received at `now`. Classifies its counter (module doc),
    /// and for a fresh one updates state/quality, emits events and arms one reply.
    /// Sources are not looked at: use [`Session::on_measurement_from`] when datagrams can come
    /// from more than one.
    pub fn on_measurement(&mut self, now: Duration, msr: &MsrRepr) -> Accepted {
        self.measurement(now, msr, false)
    }

    fn measurement(&mut self, now: Duration, msr: &MsrRepr, new_source: bool) -> Accepted {
        self.counters.received += 1;
        let seq = msr.send_seq;
        let outcome = match &self.last {
            None => Accepted::First,
            // Another source than the lost peer is another controller session.
            Some(last) if new_source => Accepted::Restart {
                previous: last.send_seq,
            },
            Some(last) => self.classify(last.send_seq, seq),
        };
        match outcome {
            Accepted::Duplicate => {
                self.counters.duplicates += 1;
                self.push(Event::Duplicate { seq });
                return outcome;
            }
            Accepted::Reordered { late_by } => {
                self.counters.reordered += 1;
                self.seen |= 1u64.checked_shl(u32::from(late_by)).unwrap_or(0);
                self.holes &= !1u64.checked_shl(u32::from(late_by)).unwrap_or(0);
                let latest = seq.wrapping_add(late_by);
                self.push(Event::Reordered { seq, latest });
                return outcome;
            }
            Accepted::First => self.push(Event::Connected { seq }),
            Accepted::Next => {}
            Accepted::Gap { missing } => {
                self.counters.gaps += 1;
                self.counters.missing += u64::from(missing);
                let expected = seq.wrapping_sub(missing as u16);
                self.push(Event::SequenceGap {
                    expected,
                    got: seq,
                    missing,
                });
            }
            Accepted::Restart { previous } => {
                self.counters.restarts += 1;
                self.push(Event::ControllerRestarted { previous, got: seq });
            }
        }
        // Fresh measurement.
        (self.seen, self.holes) = match outcome {
            Accepted::Next | Accepted::Gap { .. } => {
                let fwd = u32::from(seq.wrapping_sub(self.last_seq_or(seq)));
                // The `fwd - 1` counters skipped over are the gap's holes (bits 1..fwd).
                let skipped = 1u64
                    .checked_shl(fwd)
                    .map_or(u64::MAX, |b| b.wrapping_sub(1))
                    & !1;
                (
                    self.seen.checked_shl(fwd).unwrap_or(0) | 1,
                    self.holes.checked_shl(fwd).unwrap_or(0) | skipped,
                )
            }
            _ => (1, 0),
        };
        if self.lost {
            self.lost = false;
            let silent_for = self
                .last_fresh_at
                .map_or(Duration::ZERO, |t| now.saturating_sub(t));
            self.push(Event::Recovered { silent_for });
        }
        self.counters.accepted += 1;
        self.last_fresh_at = Some(now);
        if msr.state != self.state {
            let from = self.state;
            self.state = msr.state;
            self.push(Event::StateChanged {
                from,
                to: msr.state,
            });
            if from == FriState::Cmd && msr.state == FriState::Mon {
                self.counters.fallbacks += 1;
                // The remote must stop commanding at once; a new friStart needs a new command.
                self.command = None;
                self.push(Event::FallbackToMon {
                    quality: msr.quality,
                });
            }
        }
        if msr.quality != self.quality {
            let from = self.quality;
            self.quality = msr.quality;
            self.push(Event::QualityChanged {
                from,
                to: msr.quality,
            });
        }
        self.last = Some(*msr);
        self.reply_pending = true;
        outcome
    }

    fn last_seq_or(&self, seq: u16) -> u16 {
        self.last.as_ref().map_or(seq, |m| m.send_seq)
    }

    fn classify(&self, last: u16, seq: u16) -> Accepted {
        let fwd = seq.wrapping_sub(last);
        let back = last.wrapping_sub(seq);
        if fwd == 1 {
            return Accepted::Next;
        }
        if fwd >= 2 && u32::from(fwd) <= 1 + u32::from(self.cfg.max_gap) {
            return Accepted::Gap {
                missing: u32::from(fwd) - 1,
            };
        }
        if self.lost {
            // After silence a backward or duplicate counter means the KRC started over — unless
            // it is a copy of the last measurement, or fills one of the last 64 counters a gap
            // reported missing: that is a datagram held back in the network (or a sender
            // stalled between two copies) across the silence; the soak saw both on a loaded
            // machine. A restart that lands on the last counter continues with `Next`; one
            // that lands on a hole is taken up with its next datagram.
            let hole = (1..64).contains(&back)
                && back <= self.cfg.reorder_window
                && self.holes & (1u64 << back) != 0;
            if fwd != 0 && !hole {
                return Accepted::Restart { previous: last };
            }
        }
        if fwd == 0 {
            return Accepted::Duplicate;
        }
        if back <= self.cfg.reorder_window {
            let seen = back < 64 && self.seen & (1u64 << back) != 0;
            return if seen {
                Accepted::Duplicate
            } else {
                Accepted::Reordered { late_by: back }
            };
        }
        Accepted::Restart { previous: last }
    }

    /// Writes the reply to the last fresh measurement into `buf` and returns its length
    /// ([`CMD_LEN`]), or `None` if nothing is to be answered (no measurement yet, or this one
    /// was already answered). Call right after [`Session::on_measurement`].
    pub fn poll_transmit(&mut self, _now: Duration, buf: &mut [u8; CMD_LEN]) -> Option<usize> {
        if !self.reply_pending {
            return None;
        }
        let msr = self.last.as_ref()?;
        self.reply_pending = false;
        let mut jnt_pos = msr.mirrored_jnt_pos();
        let mut cart_pos = msr.mirrored_cart_pos();
        let mut add_jnt_trq = [0.0; 7];
        let mut add_tcp_ft = [0.0; 6];
        let mut gains = self.cfg.default_gains;
        // Command only in CMD with drives on; mirror otherwise (spec §7 point 2).
        if let (FriState::Cmd, true, Some(cmd)) = (msr.state, msr.power != 0, &self.command) {
            if let Some(q) = cmd.jnt_pos {
                jnt_pos = q;
            }
            if let Some(x) = cmd.cart_pos {
                cart_pos = x;
            }
            add_jnt_trq = cmd.add_jnt_trq;
            add_tcp_ft = cmd.add_tcp_ft;
            gains = cmd.gains;
        }
        let reply = CmdRepr {
            send_seq: self.own_seq,
            refl_seq: msr.send_seq,
            krl: self.krl_out,
            cmd_flags: self.flags,
            jnt_pos,
            cart_pos,
            add_jnt_trq,
            add_tcp_ft,
            jnt_stiffness: gains.jnt_stiffness,
            jnt_damping: gains.jnt_damping,
            cart_stiffness: gains.cart_stiffness,
            cart_damping: gains.cart_damping,
        };
        reply.emit(buf);
        self.own_seq = self.own_seq.wrapping_add(1);
        self.counters.replies += 1;
        Some(CMD_LEN)
    }

    /// The next event, oldest first.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop()
    }

    /// When [`Session::on_timeout`] should be called if no measurement arrives: the last fresh
    /// measurement plus `watchdog_cycles` periods. `None` before the first measurement and
    /// while the controller is already reported lost.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Duration> {
        if self.lost {
            return None;
        }
        let at = self.last_fresh_at?;
        let n = self.cfg.watchdog_cycles.max(1);
        Some(at.saturating_add(self.period().saturating_mul(n)))
    }

    /// Fires the watchdog if its deadline has passed (extra calls are harmless).
    pub fn on_timeout(&mut self, now: Duration) {
        let Some(deadline) = self.poll_timeout() else {
            return;
        };
        if now >= deadline {
            self.lost = true;
            self.counters.lost += 1;
            let silent_for = self
                .last_fresh_at
                .map_or(Duration::ZERO, |t| now.saturating_sub(t));
            self.push(Event::ControllerLost { silent_for });
        }
    }

    /// The measurement period: `desiredMsrSampleTime` of the last measurement when it lies in
    /// 0.5 ms..=1 s, else [`SessionConfig::fallback_period`].
    #[must_use]
    pub fn period(&self) -> Duration {
        match &self.last {
            Some(m) if (0.0005..=1.0).contains(&m.desired_msr_sample_time) => {
                Duration::try_from_secs_f32(m.desired_msr_sample_time)
                    .unwrap_or(self.cfg.fallback_period)
            }
            _ => self.cfg.fallback_period,
        }
    }

    /// Changes `cmdFlags`. Refused (old flags kept, [`SessionCounters::flag_refusals`] +1) while
    /// the KRC reports CMD, unless the flags are unchanged; reserved bits are refused always.
    pub fn set_cmd_flags(&mut self, flags: u32) -> Result<(), SessionError> {
        let unsupported = flags & !cmd_flags::SUPPORTED;
        if unsupported != 0 {
            self.counters.flag_refusals += 1;
            return Err(SessionError::UnsupportedFlags {
                flags,
                unsupported,
                supported: cmd_flags::SUPPORTED,
            });
        }
        if flags != self.flags && self.state == FriState::Cmd {
            self.counters.flag_refusals += 1;
            return Err(SessionError::FlagsFrozen {
                current: self.flags,
                requested: flags,
            });
        }
        self.flags = flags;
        Ok(())
    }

    /// The `cmdFlags` in force.
    #[must_use]
    pub const fn cmd_flags(&self) -> u32 {
        self.flags
    }

    /// Sets a command used while the KRC reports CMD with power on (module doc). Rejects
    /// non-finite values. Cleared by a CMD→MON fallback.
    pub fn set_command(&mut self, cmd: Command) -> Result<(), SessionError> {
        let arrays: [(&'static str, &[f32]); 8] = [
            ("cmd.jntPos", cmd.jnt_pos.as_ref().map_or(&[], |a| &a[..])),
            ("cmd.cartPos", cmd.cart_pos.as_ref().map_or(&[], |a| &a[..])),
            ("cmd.addJntTrq", &cmd.add_jnt_trq),
            ("cmd.addTcpFT", &cmd.add_tcp_ft),
            ("cmd.jntStiffness", &cmd.gains.jnt_stiffness),
            ("cmd.jntDamping", &cmd.gains.jnt_damping),
            ("cmd.cartStiffness", &cmd.gains.cart_stiffness),
            ("cmd.cartDamping", &cmd.gains.cart_damping),
        ];
        for (field, values) in arrays {
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(SessionError::NonFiniteCommand { field, index });
            }
        }
        self.command = Some(cmd);
        Ok(())
    }

    /// Drops the command: replies mirror again.
    pub fn clear_command(&mut self) {
        self.command = None;
    }

    /// The command in force, if any.
    #[must_use]
    pub const fn command(&self) -> Option<&Command> {
        self.command.as_ref()
    }

    /// Sets the KRL outputs (`$FRI_FRM_REA/INT/BOOL`) sent in every reply from now on.
    pub fn set_krl_out(&mut self, krl: KrlData) {
        self.krl_out = krl;
    }

    /// The KRL outputs sent.
    #[must_use]
    pub const fn krl_out(&self) -> &KrlData {
        &self.krl_out
    }

    /// The KRL inputs (`$FRI_TO_*`) of the last fresh measurement.
    #[must_use]
    pub fn krl_in(&self) -> Option<&KrlData> {
        self.last.as_ref().map(|m| &m.krl)
    }

    /// Counters.
    #[must_use]
    pub const fn counters(&self) -> &SessionCounters {
        &self.counters
    }

    /// The KRC's FRI state as last reported (OFF before the first measurement).
    #[must_use]
    pub const fn state(&self) -> FriState {
        self.state
    }

    /// The link quality as last reported (UNACCEPTABLE before the first measurement).
    #[must_use]
    pub const fn quality(&self) -> FriQuality {
        self.quality
    }

    /// The last fresh measurement.
    #[must_use]
    pub const fn last_measurement(&self) -> Option<&MsrRepr> {
        self.last.as_ref()
    }

    /// Whether the watchdog has fired and no fresh measurement came since.
    #[must_use]
    pub const fn is_lost(&self) -> bool {
        self.lost
    }

    /// Our counter for the next reply.
    #[must_use]
    pub const fn next_send_seq(&self) -> u16 {
        self.own_seq
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &SessionConfig {
        &self.cfg
    }
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Event::Connected { seq } => write!(f, "controller connected (seq {seq})"),
            Event::StateChanged { from, to } => write!(f, "FRI state {from} -> {to}"),
            Event::QualityChanged { from, to } => write!(f, "FRI quality {from} -> {to}"),
            Event::FallbackToMon { quality } => {
                write!(f, "KRC fell back from CMD to MON (quality {quality})")
            }
            Event::SequenceGap {
                expected,
                got,
                missing,
            } => write!(
                f,
                "sequence gap: expected {expected}, got {got} ({missing} missing)"
            ),
            Event::Duplicate { seq } => write!(f, "duplicate measurement seq {seq}"),
            Event::Reordered { seq, latest } => {
                write!(f, "late measurement seq {seq} (newest {latest})")
            }
            Event::ControllerLost { silent_for } => {
                write!(f, "controller lost: silent for {silent_for:?}")
            }
            Event::ControllerRestarted { previous, got } => {
                write!(f, "controller restarted: seq {previous} -> {got}")
            }
            Event::Recovered { silent_for } => {
                write!(f, "controller back after {silent_for:?}")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msr(seq: u16) -> MsrRepr {
        MsrRepr {
            send_seq: seq,
            ..MsrRepr::default()
        }
    }

    #[test]
    fn reply_reflects_and_counts() {
        let mut s = Session::new(SessionConfig::default());
        let mut buf = [0u8; CMD_LEN];
        assert_eq!(s.poll_transmit(Duration::ZERO, &mut buf), None);
        assert_eq!(s.on_measurement(Duration::ZERO, &msr(10)), Accepted::First);
        assert_eq!(s.poll_transmit(Duration::ZERO, &mut buf), Some(CMD_LEN));
        let c = CmdRepr::parse(&buf).unwrap();
        assert_eq!((c.send_seq, c.refl_seq), (0, 10));
        // Answered once only.
        assert_eq!(s.poll_transmit(Duration::ZERO, &mut buf), None);
        assert_eq!(s.on_measurement(Duration::ZERO, &msr(11)), Accepted::Next);
        assert_eq!(s.poll_transmit(Duration::ZERO, &mut buf), Some(CMD_LEN));
        let c = CmdRepr::parse(&buf).unwrap();
        assert_eq!((c.send_seq, c.refl_seq), (1, 11));
        assert_eq!(s.poll_event(), Some(Event::Connected { seq: 10 }));
    }

    #[test]
    fn event_queue_overflow_is_counted() {
        let mut s = Session::new(SessionConfig::default());
        let _ = s.on_measurement(Duration::ZERO, &msr(0));
        for _ in 0..EVENT_CAPACITY + 5 {
            let _ = s.on_measurement(Duration::ZERO, &msr(0));
        }
        let mut n = 0;
        while s.poll_event().is_some() {
            n += 1;
        }
        assert_eq!(n, EVENT_CAPACITY);
        // Connected + StateChanged + QualityChanged + 69 duplicates = 72 pushed.
        assert_eq!(s.counters().events_dropped, 72 - EVENT_CAPACITY as u64);
    }
}
