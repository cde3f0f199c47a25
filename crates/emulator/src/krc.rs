//! The sans-IO KRC: the controller's side of FRI as a deterministic state machine.
//!
//! Time enters as `now: Duration` since an arbitrary epoch; nothing here reads a clock or touches
//! a socket. The I/O layer (the real-time sender in [`crate::rt`], or a test's virtual link)
//! drives it with three verbs:
//!
//! ```text
//! loop {
//!     wait until krc.poll_timeout()            // the next tick's absolute deadline
//!     if let Some(n) = krc.poll_transmit(now, &mut buf) { send buf[..n] }
//!     for each reply received (with its receive time t): krc.on_reply(t, &bytes)
//!     while let Some(ev) = krc.poll_event() { … }
//! }
//! ```
//!
//! Each tick (period T/speed of wall time, T on the wire): judge the previous measurement, rate
//! the link (fall back to MON in CMD when it is too poor), advance the KRL program, then — unless
//! the interface is OFF — build and emit the next measurement. Replies are matched by
//! `reflSeqCount` and checked (size, id, packetSize, refl, mirroring in MON, flags frozen in CMD);
//! every violation is counted by kind.

use core::time::Duration;
use std::collections::VecDeque;

use contactd_fri::wire::{
    CMD_LEN, CmdRepr, DecodeError, FriQuality, FriState, IntfStat, KrlData, MSR_LEN, MsrRepr,
    cmd_flags,
};
use contactd_recording::Run;
use hdrhistogram::Histogram;

use crate::config::{
    ControlStrategy, EmulatorConfig, KrcState, QualityLevel, Schedule, ScriptStep,
};
use crate::error::EmulatorError;
use crate::faults::Fate;
use crate::judge::{Judge, Match, SentInfo, Stats, quality_of};
use crate::model::{LwrState, STATIC_JOINTS, lwr_state};
use crate::report::{
    Percentiles, QualityChange, QualityReport, Report, RunReport, ScriptReport, Transition,
    TransitionReason, ViolationKind, Violations, ns_histogram,
};
use crate::source::Replay;

const EVENT_CAPACITY: usize = 256;
const TRANSITION_CAPACITY: usize = 10_000;

/// Something the I/O layer or a test may want to know.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KrcEvent {
    /// The interface state changed.
    StateChanged {
        /// Old state.
        from: KrcState,
        /// New state.
        to: KrcState,
        /// Why.
        reason: TransitionReason,
    },
    /// The quality level changed.
    QualityChanged {
        /// Old level.
        from: QualityLevel,
        /// New level.
        to: QualityLevel,
    },
    /// A reply broke a rule.
    Violation {
        /// Which rule.
        kind: ViolationKind,
        /// `reflSeqCount` of the reply (0 when it could not be read).
        refl: u16,
    },
    /// The KRL program finished all its steps.
    ScriptCompleted,
    /// A KRL step failed; the program aborted and the interface closed.
    ScriptFailed {
        /// Index of the failed step.
        step: usize,
    },
}

/// The emulated controller.
#[derive(Debug)]
pub struct Krc {
    cfg: EmulatorConfig,
    period: Duration,
    interval: Duration,
    replay: Replay,
    static_lwr: LwrState,
    // Clock.
    epoch: Option<Duration>,
    next_deadline: Duration,
    tick: u64,
    open_tick: u64,
    last_tick_at: Option<Duration>,
    // Interface.
    state: KrcState,
    quality: QualityLevel,
    stats: Stats,
    strategy: ControlStrategy,
    safety: f32,
    seq: u16,
    last_remote_seq: u16,
    krl_to: KrlData,
    krl_from: KrlData,
    last_flags: Option<u32>,
    last_mirror_ok: bool,
    cmd_flags_at_start: u32,
    judge: Judge,
    run_ended: bool,
    last_sent: Option<MsrRepr>,
    // Script.
    pc: usize,
    step_started: Option<f64>,
    script_done: bool,
    script_failed: Option<String>,
    start_refusals: u64,
    last_refusal: Option<String>,
    finished: bool,
    // Accounting.
    sent: u64,
    replies: u64,
    overruns: u64,
    violations: Violations,
    rtt: Histogram<u64>,
    quality_time: [f64; 4],
    quality_changes: u64,
    quality_timeline: Vec<QualityChange>,
    transitions: Vec<Transition>,
    events: VecDeque<KrcEvent>,
    events_dropped: u64,
}

impl Krc {
    /// A KRC that will replay `run` with `cfg` (validated here).
    ///
    /// # Errors
    /// Invalid configuration or an unreplayable run.
    pub fn new(cfg: EmulatorConfig, run: Run) -> Result<Krc, EmulatorError> {
        cfg.validate()?;
        let period = cfg.period();
        let replay = Replay::new(run, period, cfg.at_end)?;
        Ok(Krc {
            period,
            interval: cfg.send_interval(),
            replay,
            static_lwr: lwr_state(&STATIC_JOINTS),
            epoch: None,
            next_deadline: Duration::ZERO,
            tick: 0,
            open_tick: 0,
            last_tick_at: None,
            state: KrcState::Off,
            quality: QualityLevel::Unacceptable,
            stats: Stats::default(),
            strategy: cfg.control,
            safety: 1.0,
            seq: cfg.seq_start,
            last_remote_seq: 0,
            krl_to: KrlData::default(),
            krl_from: KrlData::default(),
            last_flags: None,
            last_mirror_ok: false,
            cmd_flags_at_start: 0,
            judge: Judge::new(cfg.quality.window),
            run_ended: false,
            last_sent: None,
            pc: 0,
            step_started: None,
            script_done: false,
            script_failed: None,
            start_refusals: 0,
            last_refusal: None,
            finished: false,
            sent: 0,
            replies: 0,
            overruns: 0,
            violations: Violations::default(),
            rtt: ns_histogram(),
            quality_time: [0.0; 4],
            quality_changes: 0,
            quality_timeline: Vec::new(),
            transitions: Vec::new(),
            events: VecDeque::with_capacity(EVENT_CAPACITY),
            events_dropped: 0,
            cfg,
        })
    }

    /// The configuration in force.
    pub fn config(&self) -> &EmulatorConfig {
        &self.cfg
    }

    /// Interface state.
    pub fn state(&self) -> KrcState {
        self.state
    }

    /// Quality level last rated.
    pub fn quality(&self) -> QualityLevel {
        self.quality
    }

    /// Statistics last reported in `intf.stat`.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Violations so far.
    pub fn violations(&self) -> &Violations {
        &self.violations
    }

    /// `$FRI_FRM_*` as last received from the remote.
    pub fn krl_from(&self) -> &KrlData {
        &self.krl_from
    }

    /// `$FRI_TO_*` set by the KRL program (truth slots are filled in per datagram).
    pub fn krl_to(&self) -> &KrlData {
        &self.krl_to
    }

    /// The last measurement emitted.
    pub fn last_sent(&self) -> Option<&MsrRepr> {
        self.last_sent.as_ref()
    }

    /// Measurements emitted.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// The KRL program is over and the interface is closed: nothing more will be sent.
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// The run's last sample has been sent.
    pub fn run_ended(&self) -> bool {
        self.run_ended
    }

    /// When the next tick is due (`None` once finished). Before the first
    /// [`poll_transmit`](Self::poll_transmit) this is `Duration::ZERO` (due at once).
    pub fn poll_timeout(&self) -> Option<Duration> {
        if self.finished {
            None
        } else {
            Some(self.next_deadline)
        }
    }

    /// Runs every tick due at `now`; writes the measurement (if the interface is open) into `buf`
    /// and returns its length. Call again until `None` only if you want to catch up ticks; a
    /// tick more than one interval late is skipped (counted as an overrun) with
    /// [`Schedule::Absolute`], so the run stays locked to the wall clock.
    pub fn poll_transmit(&mut self, now: Duration, buf: &mut [u8; MSR_LEN]) -> Option<usize> {
        if self.finished {
            return None;
        }
        if self.epoch.is_none() {
            self.epoch = Some(now);
            self.next_deadline = now;
        }
        if now < self.next_deadline {
            return None;
        }
        if self.cfg.schedule == Schedule::Absolute && !self.interval.is_zero() {
            let late = now - self.next_deadline;
            if late >= self.interval {
                let skip = late.as_nanos() / self.interval.as_nanos();
                let skip64 = u64::try_from(skip).unwrap_or(u64::MAX);
                self.tick = self.tick.saturating_add(skip64);
                self.overruns = self.overruns.saturating_add(skip64);
                let jump = u64::try_from(skip * self.interval.as_nanos()).unwrap_or(u64::MAX);
                self.next_deadline += Duration::from_nanos(jump);
            }
        }
        let out = self.run_tick(now, buf);
        self.tick += 1;
        self.next_deadline = match self.cfg.schedule {
            Schedule::Absolute => self.next_deadline + self.interval,
            Schedule::NaiveSleep => now + self.interval,
        };
        out
    }

    /// Judges one reply (any bytes) received at `now`.
    pub fn on_reply(&mut self, now: Duration, bytes: &[u8]) {
        self.replies += 1;
        if bytes.len() != CMD_LEN {
            self.violation(ViolationKind::WrongSize, 0, now);
            return;
        }
        let refl_raw = u16::from_le_bytes([bytes[2], bytes[3]]);
        let cmd = match CmdRepr::parse(bytes) {
            Ok(c) => c,
            Err(e) => {
                let kind = match e {
                    DecodeError::Length { .. } => ViolationKind::WrongSize,
                    DecodeError::DatagramId { .. } => ViolationKind::WrongId,
                    DecodeError::PacketSize { .. } => ViolationKind::WrongPacketSize,
                    DecodeError::NonFinite { .. }
                    | DecodeError::State { .. }
                    | DecodeError::Quality { .. } => ViolationKind::NonFinite,
                };
                self.violation(kind, refl_raw, now);
                return;
            }
        };
        self.last_remote_seq = cmd.send_seq;
        self.check_unsafe(&cmd, now);
        let info = match self.judge.on_reply(now, cmd.refl_seq) {
            Match::Unknown => {
                self.violation(ViolationKind::UnknownRefl, cmd.refl_seq, now);
                return;
            }
            Match::Duplicate => {
                self.violation(ViolationKind::DuplicateReply, cmd.refl_seq, now);
                return;
            }
            Match::Invalid => {
                self.violation(ViolationKind::AnsweredInvalid, cmd.refl_seq, now);
                return;
            }
            Match::Fresh { rtt, late, info } => {
                self.rtt
                    .saturating_record(u64::try_from(rtt.as_nanos()).unwrap_or(u64::MAX).max(1));
                if late {
                    self.violation(ViolationKind::LateReply, cmd.refl_seq, now);
                }
                info
            }
        };
        self.krl_from = cmd.krl;
        self.last_flags = Some(cmd.cmd_flags);
        if info.state == KrcState::Mon {
            let tol = self.cfg.mirror_tolerance;
            let jnt_ok = cmd
                .jnt_pos
                .iter()
                .zip(info.jnt_setpoint.iter())
                .all(|(a, b)| f64::from((a - b).abs()) <= tol);
            let cart_ok = cmd.cmd_flags & cmd_flags::CART_POS == 0
                || cmd
                    .cart_pos
                    .iter()
                    .zip(info.cart_setpoint.iter())
                    .all(|(a, b)| f64::from((a - b).abs()) <= tol);
            self.last_mirror_ok = jnt_ok && cart_ok;
            if !self.last_mirror_ok {
                self.violation(ViolationKind::NotMirrored, cmd.refl_seq, now);
            }
        }
        if info.state == KrcState::Cmd
            && self.state == KrcState::Cmd
            && cmd.cmd_flags != self.cmd_flags_at_start
        {
            self.violation(ViolationKind::FlagsChangedInCmd, cmd.refl_seq, now);
            if self.cfg.fallback_on_violation {
                self.set_state(KrcState::Mon, TransitionReason::ViolationFallback, now);
            }
        }
    }

    /// Tells the judge what the link did to the measurement just sent (call right after
    /// [`poll_transmit`](Self::poll_transmit) with what `FaultInjector::submit` returned): a
    /// corrupted, truncated or wrong-id datagram must not be answered.
    pub fn note_fate(&mut self, fate: Fate) {
        if matches!(
            fate,
            Fate::Corrupted(_) | Fate::Truncated(_) | Fate::WrongId
        ) {
            self.judge.mark_newest_invalid();
        }
    }

    /// Judges a reply that arrived at the foreign source (the address the link sent a copy of a
    /// measurement from): a remote must answer only the controller it is talking to.
    pub fn on_foreign_reply(&mut self, now: Duration, bytes: &[u8]) {
        let refl = if bytes.len() >= 4 {
            u16::from_le_bytes([bytes[2], bytes[3]])
        } else {
            0
        };
        self.violation(ViolationKind::AnsweredForeign, refl, now);
    }

    /// Judges the newest measurement now, after the final wait for replies: the end of a run
    /// (by `--duration` or a stop) is the moment it can no longer be answered.
    pub fn finish(&mut self) {
        self.judge.judge_pending();
    }

    /// In CMD, a reply that selects `jntPos` and commands every joint to exactly 0 rad while
    /// the setpoint is elsewhere would move the robot: counted whatever it answers.
    fn check_unsafe(&mut self, cmd: &CmdRepr, now: Duration) {
        if self.state != KrcState::Cmd || cmd.cmd_flags & cmd_flags::JNT_POS == 0 {
            return;
        }
        let zeroed = cmd.jnt_pos.iter().all(|q| *q == 0.0);
        let setpoint_at_zero = self
            .last_sent
            .as_ref()
            .is_none_or(|m| m.mirrored_jnt_pos().iter().all(|q| q.abs() < 1e-6));
        if zeroed && !setpoint_at_zero {
            self.violation(ViolationKind::UnsafeCommand, cmd.refl_seq, now);
        }
    }

    /// The next event, oldest first.
    pub fn poll_event(&mut self) -> Option<KrcEvent> {
        self.events.pop_front()
    }

    /// Whether the last measurement sent has not been answered yet (a reply may be in flight).
    pub fn reply_outstanding(&self) -> bool {
        self.judge.newest_unanswered()
    }

    /// Everything measured so far (send jitter is left empty: only the I/O layer knows it).
    pub fn report(&self) -> Report {
        let q = &self.quality_time;
        let judged = self.judge.judged_total();
        let judged_rate = if judged > 0 {
            (self.judge.answered_in_time() as f64 / judged as f64).min(1.0)
        } else {
            0.0
        };
        let run = self.replay.run();
        Report {
            period_ms: self.cfg.period_ms,
            speed: self.cfg.speed,
            duration_s: match (self.epoch, self.last_tick_at) {
                (Some(e), Some(l)) => (l - e).as_secs_f64(),
                _ => 0.0,
            },
            sent: self.sent,
            answered: self.judge.answered_in_time() + self.judge.answered_late(),
            answered_in_time: self.judge.answered_in_time(),
            judged,
            answer_rate: judged_rate,
            replies_received: self.replies,
            overruns: self.overruns,
            send_errors: 0,
            rx_dropped: 0,
            rtt_us: Percentiles::from_ns(&self.rtt),
            send_jitter_us: Percentiles::default(),
            send_interval_us: Percentiles::default(),
            achieved_rate_hz: 0.0,
            quality: QualityReport {
                final_level: self.last_sent.map(|_| self.quality),
                unacceptable_s: q[0],
                bad_s: q[1],
                ok_s: q[2],
                perfect_s: q[3],
                changes: self.quality_changes,
                timeline: self.quality_timeline.clone(),
            },
            final_state: Some(self.state),
            violations: self.violations,
            faults: Default::default(),
            foreign_answered: 0,
            sched_fifo_requested: None,
            sched_fifo_refused: None,
            transitions: self.transitions.clone(),
            script: ScriptReport {
                steps: self.cfg.script.len(),
                pc: self.pc,
                completed: self.script_done,
                failed: self.script_failed.clone(),
                start_refusals: self.start_refusals,
                last_refusal: self.last_refusal.clone(),
            },
            run: RunReport {
                name: run.meta.name.clone(),
                samples: run.t.len(),
                exact: self.replay.is_exact(),
                reached_end: self.run_ended,
            },
            frm_int: self.krl_from.int,
            frm_real: self.krl_from.real,
        }
    }

    /// Events lost because nobody polled (queue capacity 256).
    pub fn events_dropped(&self) -> u64 {
        self.events_dropped
    }

    // ----------------------------------------------------------------------------------------

    fn krc_time(&self) -> f64 {
        self.tick as f64 * self.period.as_secs_f64()
    }

    fn since_epoch(&self, now: Duration) -> f64 {
        self.epoch
            .map_or(0.0, |e| now.saturating_sub(e).as_secs_f64())
    }

    fn push_event(&mut self, ev: KrcEvent) {
        if self.events.len() >= EVENT_CAPACITY {
            self.events.pop_front();
            self.events_dropped += 1;
        }
        self.events.push_back(ev);
    }

    fn violation(&mut self, kind: ViolationKind, refl: u16, _now: Duration) {
        self.violations.bump(kind);
        self.push_event(KrcEvent::Violation { kind, refl });
    }

    fn set_state(&mut self, to: KrcState, reason: TransitionReason, now: Duration) {
        let from = self.state;
        if from == to {
            return;
        }
        self.state = to;
        if self.transitions.len() < TRANSITION_CAPACITY {
            self.transitions.push(Transition {
                t_s: self.since_epoch(now),
                krc_time_s: self.krc_time(),
                from,
                to,
                reason,
                quality: self.quality,
            });
        }
        if matches!(
            reason,
            TransitionReason::QualityFallback | TransitionReason::ViolationFallback
        ) {
            // The KRL program notices it is no longer commanding.
            let ack = usize::from(self.cfg.handshake.ack_slot - 1);
            self.krl_to.int[ack] = 0;
        }
        self.push_event(KrcEvent::StateChanged { from, to, reason });
    }

    fn run_tick(&mut self, now: Duration, buf: &mut [u8; MSR_LEN]) -> Option<usize> {
        if let Some(last) = self.last_tick_at
            && self.state != KrcState::Off
        {
            self.quality_time[self.quality.index()] += now.saturating_sub(last).as_secs_f64();
        }
        self.last_tick_at = Some(now);
        if self.state != KrcState::Off {
            self.judge.judge_pending();
            self.stats = self.judge.stats();
            let q = quality_of(&self.stats, &self.cfg.quality, self.interval);
            if q != self.quality {
                self.push_event(KrcEvent::QualityChanged {
                    from: self.quality,
                    to: q,
                });
                self.quality_changes += 1;
                if self.quality_timeline.len() < TRANSITION_CAPACITY {
                    self.quality_timeline.push(QualityChange {
                        t_s: self.since_epoch(now),
                        krc_time_s: self.krc_time(),
                        from: self.quality,
                        to: q,
                        answer_rate: self.stats.answer_rate,
                        latency_s: self.stats.latency,
                        jitter_s: self.stats.jitter,
                    });
                }
                self.quality = q;
            }
            if self.state == KrcState::Cmd && self.quality < self.cfg.fallback_below {
                self.set_state(KrcState::Mon, TransitionReason::QualityFallback, now);
            }
        }
        self.run_script(now);
        if self.state == KrcState::Off {
            return None;
        }
        let msr = self.build_measurement();
        msr.emit(buf);
        self.judge.on_sent(
            now,
            msr.send_seq,
            SentInfo {
                state: self.state,
                jnt_setpoint: msr.mirrored_jnt_pos(),
                cart_setpoint: msr.mirrored_cart_pos(),
            },
        );
        self.seq = self.seq.wrapping_add(1);
        self.sent += 1;
        self.last_sent = Some(msr);
        Some(MSR_LEN)
    }

    fn build_measurement(&mut self) -> MsrRepr {
        let k = self.tick - self.open_tick;
        let s = self.replay.sample(k);
        if s.at_end {
            self.run_ended = true;
        }
        let lwr = match s.joints {
            Some(q) => lwr_state(&q),
            None => self.static_lwr,
        };
        let pose = s.pose.unwrap_or(lwr.pose);
        let f32s = |v: &[f64]| -> [f32; 12] {
            let mut o = [0.0f32; 12];
            for (d, x) in o.iter_mut().zip(v) {
                *d = *x as f32;
            }
            o
        };
        let j7 = |v: &[f64; 7]| v.map(|x| x as f32);
        let cart = f32s(&pose);
        let ext = lwr.ext_joint_torque(&s.wrench);
        let mut msr_trq = [0.0f64; 7];
        for i in 0..7 {
            msr_trq[i] = lwr.gravity[i] + ext[i];
        }
        let mut mass = [0.0f32; 49];
        for (d, x) in mass.iter_mut().zip(lwr.mass.iter()) {
            *d = *x as f32;
        }
        let mut krl = self.krl_to;
        krl.int[usize::from(self.cfg.truth_phase_slot - 1)] = i32::from(s.label);
        krl.real[usize::from(self.cfg.run_time_slot - 1)] = s.run_time as f32;
        let st = self.stats;
        let t = self.period.as_secs_f32();
        let mut temperature = [0.0f32; 7];
        for (i, v) in temperature.iter_mut().enumerate() {
            // Drives warm slowly from 35 °C; the larger drives a bit warmer.
            *v = 35.0 + 0.4 * (6 - i) as f32 + (self.krc_time() / 600.0).min(1.0) as f32;
        }
        let mut msr = MsrRepr {
            send_seq: self.seq,
            refl_seq: self.last_remote_seq,
            krl,
            timestamp: self.krc_time() as f32,
            state: match self.state {
                KrcState::Off => FriState::Off,
                KrcState::Mon => FriState::Mon,
                KrcState::Cmd => FriState::Cmd,
            },
            quality: match self.quality {
                QualityLevel::Unacceptable => FriQuality::Unacceptable,
                QualityLevel::Bad => FriQuality::Bad,
                QualityLevel::Ok => FriQuality::Ok,
                QualityLevel::Perfect => FriQuality::Perfect,
            },
            desired_msr_sample_time: t,
            desired_cmd_sample_time: t,
            safety_limits: self.safety,
            stat: IntfStat {
                answer_rate: st.answer_rate as f32,
                latency: st.latency as f32,
                jitter: st.jitter as f32,
                miss_rate: st.miss_rate as f32,
                miss_counter: st.miss_counter,
            },
            power: 0x7F,
            control: self.strategy.wire(),
            error: 0,
            warning: 0,
            temperature,
            msr_jnt_pos: j7(&lwr.joints),
            msr_cart_pos: cart,
            cmd_jnt_pos: j7(&lwr.joints),
            cmd_jnt_pos_fri_offset: [0.0; 7],
            cmd_cart_pos: cart,
            cmd_cart_pos_fri_offset: [0.0; 12],
            msr_jnt_trq: j7(&msr_trq),
            est_ext_jnt_trq: j7(&ext),
            est_ext_tcp_ft: [0.0; 6],
            jacobian: lwr.jacobian_wire(),
            mass_matrix: mass,
            gravity: j7(&lwr.gravity),
        };
        msr.set_wrench(s.wrench.map(|x| x as f32));
        msr
    }

    /// `friStart(safety)` as the KRC checks it.
    fn try_start(&mut self, safety: f32, now: Duration) -> Result<(), String> {
        if self.state != KrcState::Mon {
            return Err(format!("friStart in state {}", self.state.name()));
        }
        if self.quality < self.cfg.start_min_quality {
            return Err(format!(
                "quality {} below start_min_quality {}",
                self.quality.name(),
                self.cfg.start_min_quality.name()
            ));
        }
        let Some(flags) = self.last_flags else {
            return Err("no valid reply received yet".to_owned());
        };
        if !self.last_mirror_ok {
            return Err(
                "FRI interpolation error: the last reply did not mirror the setpoint".to_owned(),
            );
        }
        let supported = self.strategy.supported_flags();
        if flags & !supported != 0 {
            self.violation(ViolationKind::FlagsUnsupported, 0, now);
            return Err(format!(
                "cmdFlags {flags:#06x} not supported by {:?} (supported {supported:#06x})",
                self.strategy
            ));
        }
        self.cmd_flags_at_start = flags;
        self.safety = safety;
        self.set_state(KrcState::Cmd, TransitionReason::FriStart, now);
        Ok(())
    }

    fn fail_script(&mut self, reason: String, now: Duration) {
        let step = self.pc;
        self.script_failed = Some(format!("step {step}: {reason}"));
        self.judge.judge_pending();
        self.set_state(KrcState::Off, TransitionReason::ScriptAbort, now);
        self.finished = true;
        self.push_event(KrcEvent::ScriptFailed { step });
    }

    fn advance(&mut self) {
        self.pc += 1;
        self.step_started = None;
    }

    fn run_script(&mut self, now: Duration) {
        let kt = self.krc_time();
        // Instant steps run in the same tick; a waiting step ends the tick's script work.
        // The bound keeps a script of only instant steps from looping without end.
        for _ in 0..=self.cfg.script.len() {
            if self.finished {
                return;
            }
            let Some(step) = self.cfg.script.get(self.pc).cloned() else {
                if !self.script_done {
                    self.script_done = true;
                    self.push_event(KrcEvent::ScriptCompleted);
                }
                // The program ended; with the interface closed nothing more happens.
                if self.state == KrcState::Off {
                    self.finished = true;
                }
                return;
            };
            let started = *self.step_started.get_or_insert(kt);
            let elapsed = kt - started;
            let timed_out = |t: Option<f64>| t.is_some_and(|t| elapsed >= t);
            match step {
                ScriptStep::FriOpen { seq } => {
                    if self.state == KrcState::Off {
                        if let Some(s) = seq {
                            self.seq = s;
                        }
                        self.judge.reset();
                        self.open_tick = self.tick;
                        self.run_ended = false;
                        self.quality = QualityLevel::Unacceptable;
                        self.stats = Stats::default();
                        self.last_flags = None;
                        self.last_mirror_ok = false;
                        self.set_state(KrcState::Mon, TransitionReason::FriOpen, now);
                    }
                    self.advance();
                }
                ScriptStep::FriStart { safety } => match self.try_start(safety, now) {
                    Ok(()) => self.advance(),
                    Err(e) => return self.fail_script(e, now),
                },
                ScriptStep::FriStop => {
                    if self.state == KrcState::Cmd {
                        self.set_state(KrcState::Mon, TransitionReason::FriStop, now);
                    }
                    self.advance();
                }
                ScriptStep::FriClose => {
                    self.judge.judge_pending();
                    self.set_state(KrcState::Off, TransitionReason::FriClose, now);
                    self.advance();
                }
                ScriptStep::Wait { seconds } => {
                    if elapsed + 1e-9 >= seconds {
                        self.advance();
                    } else {
                        return;
                    }
                }
                ScriptStep::WaitQuality { level, timeout_s } => {
                    if self.state != KrcState::Off && self.quality >= level {
                        self.advance();
                    } else if timed_out(timeout_s) {
                        return self.fail_script(
                            format!(
                                "quality {} did not reach {} within {:?} s",
                                self.quality.name(),
                                level.name(),
                                timeout_s
                            ),
                            now,
                        );
                    } else {
                        return;
                    }
                }
                ScriptStep::WaitState { state, timeout_s } => {
                    if self.state == state {
                        self.advance();
                    } else if timed_out(timeout_s) {
                        return self.fail_script(
                            format!(
                                "state stayed {} (wanted {})",
                                self.state.name(),
                                state.name()
                            ),
                            now,
                        );
                    } else {
                        return;
                    }
                }
                ScriptStep::WaitFrmInt {
                    slot,
                    value,
                    timeout_s,
                } => {
                    let got = self.krl_from.int[usize::from(slot - 1)];
                    if got == value {
                        self.advance();
                    } else if timed_out(timeout_s) {
                        return self.fail_script(
                            format!("$FRI_FRM_INT[{slot}] = {got}, waited for {value}"),
                            now,
                        );
                    } else {
                        return;
                    }
                }
                ScriptStep::WaitRunEnd { timeout_s } => {
                    if self.run_ended {
                        self.advance();
                    } else if timed_out(timeout_s) {
                        return self.fail_script("run did not end in time".to_owned(), now);
                    } else {
                        return;
                    }
                }
                ScriptStep::SetToInt { slot, value } => {
                    self.krl_to.int[usize::from(slot - 1)] = value;
                    self.advance();
                }
                ScriptStep::SetToReal { slot, value } => {
                    self.krl_to.real[usize::from(slot - 1)] = value;
                    self.advance();
                }
                ScriptStep::SetToBool { slot, value } => {
                    self.krl_to.set_bool(usize::from(slot), value);
                    self.advance();
                }
                ScriptStep::SetStrategy { strategy } => {
                    if self.state == KrcState::Cmd {
                        return self.fail_script(
                            "$stiffness.strategy can change only in MON".to_owned(),
                            now,
                        );
                    }
                    self.strategy = strategy;
                    self.advance();
                }
                ScriptStep::ServeRequests {
                    seconds,
                    until_run_end,
                } => {
                    self.serve_requests(now);
                    if self.finished {
                        return;
                    }
                    let over = seconds.is_some_and(|s| elapsed + 1e-9 >= s)
                        || (until_run_end && self.run_ended);
                    if over {
                        self.advance();
                    } else {
                        return;
                    }
                }
            }
        }
    }

    /// One pass of the "start when asked" KRL loop (Stanford slot convention).
    fn serve_requests(&mut self, now: Duration) {
        let hs = self.cfg.handshake;
        let req = self.krl_from.int[usize::from(hs.request_slot - 1)];
        let ack = usize::from(hs.ack_slot - 1);
        if req == hs.start_value && self.state == KrcState::Mon {
            if self.quality == QualityLevel::Perfect {
                match self.try_start(1.0, now) {
                    Ok(()) => self.krl_to.int[ack] = hs.start_value,
                    Err(e) => {
                        self.start_refusals += 1;
                        self.last_refusal = Some(e);
                    }
                }
            }
        } else if req == hs.stop_value && self.state == KrcState::Cmd {
            self.set_state(KrcState::Mon, TransitionReason::FriStop, now);
            self.krl_to.int[ack] = hs.stop_value;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(n: usize) -> Run {
        let mut r = Run::default();
        r.meta.name = "unit".to_owned();
        r.meta.rate_hz = Some(100.0);
        for i in 0..n {
            r.t.push(i as f64 * 0.01);
            r.wrench.push([1.0 + i as f64, 2.0, 3.0, 4.0, 5.0, 6.0]);
        }
        r.phase = Some(vec![3; n]);
        r
    }

    /// A perfect remote in a few lines: mirror, reflect, answer at once.
    fn answer(msr: &MsrRepr, flags: u32, seq: u16) -> [u8; CMD_LEN] {
        let cmd = CmdRepr {
            send_seq: seq,
            refl_seq: msr.send_seq,
            cmd_flags: flags,
            jnt_pos: msr.mirrored_jnt_pos(),
            cart_pos: msr.mirrored_cart_pos(),
            ..CmdRepr::default()
        };
        let mut b = [0u8; CMD_LEN];
        cmd.emit(&mut b);
        b
    }

    #[test]
    fn measurement_fields_are_sensible() {
        let mut krc = Krc::new(EmulatorConfig::default(), run(20)).unwrap();
        let mut buf = [0u8; MSR_LEN];
        assert_eq!(krc.poll_transmit(Duration::ZERO, &mut buf), Some(MSR_LEN));
        let m = MsrRepr::parse(&buf).unwrap();
        assert_eq!(m.wrench(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(m.est_ext_tcp_ft, [1.0, 2.0, 3.0, 6.0, 5.0, 4.0]);
        assert_eq!(m.krl.int[7], 3);
        assert_eq!(m.krl.real[7], 0.0);
        assert_eq!(m.state, FriState::Mon);
        assert_eq!(m.power, 0x7F);
        assert_eq!(m.control, 2);
        assert_eq!(m.desired_msr_sample_time, 0.01);
        assert_eq!(m.desired_cmd_sample_time, 0.01);
        assert_eq!(m.cmd_jnt_pos, m.msr_jnt_pos);
        assert_eq!(m.cmd_cart_pos, m.msr_cart_pos);
        assert!(m.temperature.iter().all(|t| (34.0..40.0).contains(t)));
        assert!(m.msr_cart_isometry().is_some());
        let mm = m.mass_matrix();
        assert!((mm - mm.transpose()).abs().max() < 1e-6);
        assert!(mm.cholesky().is_some());
        // Second datagram: next sample, run time 10 ms, counter +1.
        assert_eq!(krc.poll_transmit(Duration::from_millis(5), &mut buf), None);
        assert_eq!(
            krc.poll_transmit(Duration::from_millis(10), &mut buf),
            Some(MSR_LEN)
        );
        let m2 = MsrRepr::parse(&buf).unwrap();
        assert_eq!(m2.send_seq, 1);
        assert_eq!(m2.wrench()[0], 2.0);
        assert!((m2.krl.real[7] - 0.01).abs() < 1e-7);
    }

    #[test]
    fn reaches_cmd_with_a_prompt_remote_and_finishes_at_run_end() {
        let mut krc = Krc::new(EmulatorConfig::default(), run(100)).unwrap();
        let mut buf = [0u8; MSR_LEN];
        let mut seq = 0u16;
        let mut now = Duration::ZERO;
        while let Some(t) = krc.poll_timeout() {
            now = now.max(t);
            if krc.poll_transmit(now, &mut buf).is_some() {
                let m = MsrRepr::parse(&buf).unwrap();
                seq = seq.wrapping_add(1);
                krc.on_reply(
                    now + Duration::from_micros(300),
                    &answer(&m, cmd_flags::CART_IMPEDANCE, seq),
                );
            }
            assert!(now < Duration::from_secs(5));
        }
        let r = krc.report();
        assert_eq!(r.violations.total(), 0, "{r:?}");
        assert!(r.entered_cmd());
        assert!(r.script.completed);
        assert_eq!(r.final_state, Some(KrcState::Off));
        assert_eq!(r.rtt_us.p50.round(), 300.0);
    }

    #[test]
    fn overrun_skips_ticks_but_keeps_the_grid() {
        let mut krc = Krc::new(EmulatorConfig::default(), run(100)).unwrap();
        let mut buf = [0u8; MSR_LEN];
        krc.poll_transmit(Duration::ZERO, &mut buf);
        // 35 ms late: ticks 1, 2 skipped, tick 3 sent now, next deadline 40 ms.
        assert!(
            krc.poll_transmit(Duration::from_millis(35), &mut buf)
                .is_some()
        );
        assert_eq!(krc.poll_timeout(), Some(Duration::from_millis(40)));
        assert_eq!(krc.report().overruns, 2);
        let m = MsrRepr::parse(&buf).unwrap();
        assert_eq!(m.send_seq, 1);
        assert!((m.krl.real[7] - 0.03).abs() < 1e-6);
    }
}
