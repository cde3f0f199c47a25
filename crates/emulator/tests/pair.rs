//! The emulator core and a `contactd_fri::session::Session` (as the remote) together in memory on
//! a virtual clock (quinn-proto's `Pair` pattern): a fake link with latency, seeded loss and
//! reordering (the emulator's own `FaultInjector`), and remotes that answer late or wrongly.

use core::time::Duration;
use std::collections::VecDeque;

use contactd_emulator::config::{FaultConfig, HandshakeConfig};
use contactd_emulator::faults::{Fate, FaultInjector};
use contactd_emulator::report::TransitionReason;
use contactd_emulator::{EmulatorConfig, Krc, KrcState, QualityLevel, Report, ScriptStep};
use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::wire::{
    CMD_LEN, CmdRepr, FriState, KrlData, MSR_LEN, MsrRepr, RejectReason, cmd_flags,
};
use contactd_recording::Run;

/// How the remote misbehaves (applied to the session's correct reply).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Misbehave {
    None,
    /// Reply 375 bytes long.
    WrongSize,
    /// `datagramId` of a measurement.
    WrongId,
    /// `reflSeqCount` + 1000.
    WrongRefl,
    /// In MON, `jntPos[0]` + 0.01 rad.
    NoMirror,
    /// In CMD, `cmdFlags` gains JNT_POS.
    FlagsInCmd,
    /// Every reply sent twice.
    Twice,
    /// `jntPos[3]` = NaN.
    NanReply,
}

struct Remote {
    session: Session,
    misbehave: Misbehave,
    /// Extra processing delay before the reply leaves, from `late_from` on.
    delay: Duration,
    late_from: Duration,
    /// Stop answering from this time on.
    silent_from: Option<Duration>,
    rejected: [u64; 7],
    /// Wrenches and labels of accepted measurements, in arrival order.
    seen: Vec<(u16, [f32; 6], i32, f32)>,
    /// KRL outputs to set at a given time: (at, krl).
    krl_plan: VecDeque<(Duration, KrlData)>,
}

struct Pair {
    now: Duration,
    krc: Krc,
    link: FaultInjector,
    remote: Remote,
    /// Remote → KRC, (due, bytes); FIFO with a fixed latency.
    back: VecDeque<(Duration, Vec<u8>)>,
    back_latency: Duration,
    steps: u64,
}

impl Pair {
    fn new(cfg: EmulatorConfig, run: Run, link: FaultConfig, session: SessionConfig) -> Pair {
        Pair {
            now: Duration::ZERO,
            krc: Krc::new(cfg, run).unwrap(),
            link: FaultInjector::new(&link).with_log(100_000),
            remote: Remote {
                session: Session::new(session),
                misbehave: Misbehave::None,
                delay: Duration::from_micros(50),
                late_from: Duration::MAX,
                silent_from: None,
                rejected: [0; 7],
                seen: Vec::new(),
                krl_plan: VecDeque::new(),
            },
            back: VecDeque::new(),
            back_latency: Duration::from_micros(100),
            steps: 0,
        }
    }

    /// Advances to the earliest pending event and handles everything due then. `false` when
    /// nothing is left to do.
    fn step(&mut self) -> bool {
        let candidates = [
            self.krc.poll_timeout(),
            self.link.poll_timeout(),
            self.back.front().map(|b| b.0),
            self.remote.session.poll_timeout(),
        ];
        let Some(next) = candidates.into_iter().flatten().min() else {
            return false;
        };
        self.now = self.now.max(next);
        let now = self.now;
        self.steps += 1;
        // Replies first (they arrived before the tick that is due now).
        while self.back.front().is_some_and(|b| b.0 <= now) {
            let (at, bytes) = self.back.pop_front().unwrap();
            if self.link.accept_reply() {
                self.krc.on_reply(at, &bytes);
            }
        }
        if self.krc.poll_timeout().is_some_and(|t| t <= now) {
            let mut buf = [0u8; MSR_LEN];
            if self.krc.poll_transmit(now, &mut buf).is_some() {
                let fate = self.link.submit(now, &buf);
                self.krc.note_fate(fate);
            }
        }
        while let Some(d) = self.link.poll_delivery(now) {
            self.remote_receive(now, d.payload());
        }
        if self.remote.session.poll_timeout().is_some_and(|t| t <= now) {
            self.remote.session.on_timeout(now);
        }
        while self.remote.session.poll_event().is_some() {}
        while self.krc.poll_event().is_some() {}
        true
    }

    fn remote_receive(&mut self, now: Duration, bytes: &[u8]) {
        let r = &mut self.remote;
        while r.krl_plan.front().is_some_and(|(at, _)| *at <= now) {
            let (_, krl) = r.krl_plan.pop_front().unwrap();
            r.session.set_krl_out(krl);
        }
        let msr = match MsrRepr::parse(bytes) {
            Ok(m) => m,
            Err(e) => {
                r.rejected[e.kind().index()] += 1;
                return;
            }
        };
        let _ = r.session.on_measurement(now, &msr);
        let mut buf = [0u8; CMD_LEN];
        let Some(len) = r.session.poll_transmit(now, &mut buf) else {
            return;
        };
        r.seen
            .push((msr.send_seq, msr.wrench(), msr.krl.int[7], msr.krl.real[7]));
        if r.silent_from.is_some_and(|t| now >= t) {
            return;
        }
        let mut out = buf[..len].to_vec();
        let mut cmd = CmdRepr::parse(&out).unwrap();
        let mut reemit = false;
        match r.misbehave {
            Misbehave::None | Misbehave::Twice => {}
            Misbehave::WrongSize => out.truncate(CMD_LEN - 1),
            Misbehave::WrongId => out[6..8].copy_from_slice(&0x2006u16.to_le_bytes()),
            Misbehave::WrongRefl => {
                cmd.refl_seq = cmd.refl_seq.wrapping_add(1000);
                reemit = true;
            }
            Misbehave::NoMirror => {
                if msr.state == FriState::Mon {
                    cmd.jnt_pos[0] += 0.01;
                    reemit = true;
                }
            }
            Misbehave::FlagsInCmd => {
                if msr.state == FriState::Cmd {
                    cmd.cmd_flags |= cmd_flags::JNT_POS;
                    reemit = true;
                }
            }
            Misbehave::NanReply => {
                cmd.jnt_pos[3] = f32::NAN;
                reemit = true;
            }
        }
        if reemit {
            let mut b = [0u8; CMD_LEN];
            cmd.emit(&mut b);
            out = b.to_vec();
        }
        let delay = if now >= r.late_from {
            r.delay.max(Duration::ZERO)
        } else {
            Duration::from_micros(50)
        };
        let at =
            (now + delay + self.back_latency).max(self.back.back().map_or(Duration::ZERO, |b| b.0));
        if r.misbehave == Misbehave::Twice {
            self.back.push_back((at, out.clone()));
        }
        self.back.push_back((at, out));
    }

    /// Runs until nothing is left or `limit` of virtual time; fails the test if it does not settle
    /// within a step bound.
    fn drive(&mut self, limit: Duration) -> Report {
        let bound = 10_000_000u64;
        while self.now < limit && self.step() {
            assert!(self.steps < bound, "pair did not settle in {bound} steps");
        }
        self.krc.report()
    }
}

fn run(n: usize, rate: f64) -> Run {
    let mut r = Run::default();
    r.meta.name = "pair".to_owned();
    r.meta.rate_hz = Some(rate);
    for i in 0..n {
        let x = i as f64 / rate;
        // Values with many mantissa bits, so f64 → f32 rounding is visible.
        r.t.push(x);
        r.wrench.push([
            0.1 + x,
            -2.0 / 3.0 * x,
            -10.0 - x.sin(),
            0.01 * x,
            0.02,
            std::f64::consts::PI,
        ]);
    }
    r.phase = Some((0..n).map(|i| 1 + (i * 5 / n) as u8).collect());
    r
}

fn clean() -> FaultConfig {
    FaultConfig {
        delay_ms: 0.1,
        ..FaultConfig::default()
    }
}

fn script(steps: Vec<ScriptStep>) -> EmulatorConfig {
    EmulatorConfig {
        script: steps,
        ..EmulatorConfig::default()
    }
}

fn states(r: &Report) -> Vec<(KrcState, KrcState)> {
    r.transitions.iter().map(|t| (t.from, t.to)).collect()
}

#[test]
fn reaches_cmd_after_perfect_and_replays_every_sample_exactly() {
    let n = 300;
    let mut p = Pair::new(
        EmulatorConfig::default(),
        run(n, 100.0),
        clean(),
        SessionConfig::default(),
    );
    let report = p.drive(Duration::from_secs(60));
    assert_eq!(report.violations.total(), 0, "{}", report.summary());
    assert_eq!(
        states(&report),
        vec![
            (KrcState::Off, KrcState::Mon),
            (KrcState::Mon, KrcState::Cmd),
            (KrcState::Cmd, KrcState::Mon),
            (KrcState::Mon, KrcState::Off)
        ]
    );
    // friStart only after PERFECT (min_samples = 10 judged measurements).
    let start = &report.transitions[1];
    assert_eq!(start.quality, QualityLevel::Perfect);
    assert!(start.krc_time_s >= 0.1, "{start:?}");
    assert!(report.script.completed);
    // Datagram k carried sample k, f64 → f32 only.
    let rn = run(n, 100.0);
    // The run, then 0.1 s of MON after friStop holding the last sample.
    assert_eq!(p.remote.seen.len(), n + 10);
    assert_eq!(report.sent, n as u64 + 10);
    for (k, (seq, w, label, t)) in p.remote.seen.iter().take(n).enumerate() {
        assert_eq!(usize::from(*seq), k);
        let expect = rn.wrench[k].map(|v| v as f32);
        assert_eq!(*w, expect, "sample {k}");
        assert_eq!(i64::from(*label), i64::from(rn.phase.as_ref().unwrap()[k]));
        assert_eq!(*t, rn.t[k] as f32);
    }
    // The statistics in intf.stat match the link: RTT = 100 µs up + 50 µs + 100 µs back.
    let last = p.krc.last_sent().unwrap();
    assert!((last.stat.latency - 250e-6).abs() < 1e-6, "{:?}", last.stat);
    assert_eq!(last.stat.answer_rate, 1.0);
    assert_eq!(last.stat.miss_counter, 0);
    assert!((report.rtt_us.p50 - 250.0).abs() < 1.0);
    let c = p.remote.session.counters();
    assert_eq!(c.accepted, report.sent);
    assert_eq!(c.gaps + c.duplicates + c.reordered + c.restarts, 0);
}

#[test]
fn seeded_loss_reorder_and_corruption_are_counted_the_same_on_both_sides() {
    let faults = FaultConfig {
        seed: 42,
        loss: 0.05,
        dup: 0.02,
        reorder: 0.03,
        corrupt: 0.04,
        truncate: 0.02,
        wrong_id: 0.02,
        delay_ms: 0.1,
        jitter_ms: 0.3,
        ..FaultConfig::default()
    };
    let cfg = script(vec![
        ScriptStep::FriOpen { seq: Some(65000) },
        ScriptStep::Wait { seconds: 20.0 },
        ScriptStep::FriClose,
    ]);
    let mut p = Pair::new(cfg, run(3000, 100.0), faults, SessionConfig::default());
    let report = p.drive(Duration::from_secs(60));
    let f = p.link.counts();
    let r = &p.remote;
    let c = r.session.counters();
    assert!(
        f.dropped > 50 && f.reordered > 30 && f.corrupted() > 40,
        "{f:?}"
    );
    // Rejections, exactly, by kind.
    assert_eq!(r.rejected[RejectReason::TooShort.index()], f.truncated);
    assert_eq!(r.rejected[RejectReason::DatagramId.index()], f.wrong_id);
    assert_eq!(
        r.rejected[RejectReason::PacketSize.index()],
        f.corrupted_packet_size
    );
    assert_eq!(r.rejected[RejectReason::State.index()], f.corrupted_state);
    assert_eq!(
        r.rejected[RejectReason::Quality.index()],
        f.corrupted_quality
    );
    assert_eq!(r.rejected[RejectReason::NonFinite.index()], f.corrupted_nan);
    assert_eq!(r.rejected.iter().sum::<u64>(), f.expected_rejections());
    assert_eq!(c.duplicates, f.duplicated);
    assert_eq!(c.reordered, f.reordered);
    // Every dropped, rejected or held-back datagram before the last one accepted is missing
    // exactly once (the seq counter wrapped at 65535 on the way: no restart).
    let last = p.remote.session.last_measurement().unwrap().send_seq;
    let first = p.remote.seen[0].0;
    let span = last.wrapping_sub(first);
    let between = |s: u16| s.wrapping_sub(first) < span && s != first;
    let expected_missing = p
        .link
        .log()
        .iter()
        .filter(|rec| {
            matches!(
                rec.fate,
                Fate::Dropped
                    | Fate::Reordered
                    | Fate::Corrupted(_)
                    | Fate::Truncated(_)
                    | Fate::WrongId
            ) && between(rec.seq)
        })
        .count() as u64;
    assert_eq!(c.missing, expected_missing);
    assert_eq!(c.restarts, 0);
    assert_eq!(c.accepted + c.missing, u64::from(span) + 1);
    assert!(first.wrapping_sub(65000) < 10);
    // The KRC's view: no violation; every unanswered measurement is a miss.
    assert_eq!(report.violations.total(), 0, "{}", report.summary());
    assert_eq!(report.answered, c.replies);
    assert!(report.answer_rate < 0.9);
}

#[test]
fn late_remote_drops_quality_and_the_krc_falls_back_to_mon() {
    let cfg = script(vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::WaitQuality {
            level: QualityLevel::Perfect,
            timeout_s: Some(2.0),
        },
        ScriptStep::FriStart { safety: 1.0 },
        ScriptStep::Wait { seconds: 3.0 },
        ScriptStep::FriClose,
    ]);
    let mut p = Pair::new(cfg, run(500, 100.0), clean(), SessionConfig::default());
    // From 1 s on the remote answers 15 ms after each 10 ms measurement: always after the next.
    p.remote.delay = Duration::from_millis(15);
    p.remote.late_from = Duration::from_secs(1);
    let report = p.drive(Duration::from_secs(60));
    let fb: Vec<_> = report
        .transitions
        .iter()
        .filter(|t| t.reason == TransitionReason::QualityFallback)
        .collect();
    assert_eq!(fb.len(), 1, "{}", report.summary());
    assert_eq!((fb[0].from, fb[0].to), (KrcState::Cmd, KrcState::Mon));
    assert!(fb[0].t_s > 1.0 && fb[0].t_s < 1.5, "{:?}", fb[0]);
    assert_eq!(fb[0].quality, QualityLevel::Unacceptable);
    assert!(report.violations.late_reply > 100);
    assert_eq!(report.violations.total(), report.violations.late_reply);
    // The remote saw the fallback too.
    assert_eq!(p.remote.session.counters().fallbacks, 1);
    assert!(report.rtt_us.max > 15_000.0);
    let last = p.krc.last_sent().unwrap();
    assert!(last.stat.miss_counter > 100 && last.stat.answer_rate == 0.0);
}

#[test]
fn slow_remote_never_gets_perfect_and_the_script_times_out() {
    let cfg = script(vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::WaitQuality {
            level: QualityLevel::Perfect,
            timeout_s: Some(1.0),
        },
        ScriptStep::FriStart { safety: 1.0 },
    ]);
    let mut p = Pair::new(cfg, run(500, 100.0), clean(), SessionConfig::default());
    // 7 ms of a 10 ms period: in time, but latency 0.7 T > 0.6 T (OK) → BAD.
    p.remote.delay = Duration::from_millis(7);
    p.remote.late_from = Duration::ZERO;
    let report = p.drive(Duration::from_secs(60));
    assert!(
        report
            .script
            .failed
            .as_deref()
            .unwrap_or("")
            .contains("perfect"),
        "{:?}",
        report.script
    );
    assert!(!report.entered_cmd());
    assert!(
        report.quality.bad_s > 0.8 && report.quality.perfect_s == 0.0,
        "{:?}",
        report.quality
    );
    assert_eq!(report.violations.total(), 0);
}

/// Runs a misbehaving remote through open → PERFECT? → start → 1 s → stop → close.
fn misbehaving(m: Misbehave, flags: u32) -> (Report, Pair) {
    let cfg = script(vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::WaitQuality {
            level: QualityLevel::Perfect,
            timeout_s: Some(1.0),
        },
        ScriptStep::FriStart { safety: 1.0 },
        ScriptStep::Wait { seconds: 1.0 },
        ScriptStep::FriStop,
        ScriptStep::Wait { seconds: 0.1 },
        ScriptStep::FriClose,
    ]);
    let session = SessionConfig {
        cmd_flags: flags,
        ..SessionConfig::default()
    };
    let mut p = Pair::new(cfg, run(300, 100.0), clean(), session);
    p.remote.misbehave = m;
    let r = p.drive(Duration::from_secs(60));
    (r, p)
}

fn only(r: &Report, count: u64) {
    assert_eq!(
        r.violations.total(),
        count,
        "other kinds counted: {:?}",
        r.violations
    );
}

#[test]
fn wrong_size_is_caught() {
    let (r, _) = misbehaving(Misbehave::WrongSize, 0);
    assert!(r.violations.wrong_size > 90);
    only(&r, r.violations.wrong_size);
    assert!(!r.entered_cmd() && r.script.failed.is_some());
}

#[test]
fn wrong_datagram_id_is_caught() {
    let (r, _) = misbehaving(Misbehave::WrongId, 0);
    assert!(r.violations.wrong_id > 90);
    only(&r, r.violations.wrong_id);
    assert!(!r.entered_cmd());
}

#[test]
fn wrong_reflected_counter_is_caught() {
    let (r, _) = misbehaving(Misbehave::WrongRefl, 0);
    assert!(r.violations.unknown_refl > 90);
    only(&r, r.violations.unknown_refl);
    assert_eq!(r.answered, 0);
    assert!(!r.entered_cmd());
}

#[test]
fn not_mirroring_in_mon_is_caught_and_refused_at_fri_start() {
    let (r, _) = misbehaving(Misbehave::NoMirror, 0);
    assert!(r.violations.not_mirrored > 9);
    only(&r, r.violations.not_mirrored);
    // Timing is perfect, but friStart fails with an interpolation error.
    assert!(!r.entered_cmd());
    assert!(
        r.script
            .failed
            .as_deref()
            .unwrap_or("")
            .contains("interpolation"),
        "{:?}",
        r.script
    );
}

#[test]
fn flags_changed_in_cmd_are_caught_and_force_mon() {
    let (r, p) = misbehaving(Misbehave::FlagsInCmd, 0);
    assert!(r.entered_cmd());
    assert!(r.violations.flags_changed_in_cmd >= 1);
    only(&r, r.violations.flags_changed_in_cmd);
    assert!(
        r.transitions
            .iter()
            .any(|t| t.reason == TransitionReason::ViolationFallback
                && (t.from, t.to) == (KrcState::Cmd, KrcState::Mon))
    );
    assert_eq!(p.remote.session.counters().fallbacks, 1);
}

#[test]
fn duplicate_replies_are_caught() {
    let (r, _) = misbehaving(Misbehave::Twice, 0);
    assert!(r.violations.duplicate_reply > 100);
    only(&r, r.violations.duplicate_reply);
    assert!(r.entered_cmd());
}

#[test]
fn non_finite_reply_is_caught() {
    let (r, _) = misbehaving(Misbehave::NanReply, 0);
    assert!(r.violations.non_finite > 90);
    only(&r, r.violations.non_finite);
}

#[test]
fn flags_the_controller_does_not_support_are_refused_at_fri_start() {
    // Joint torque is not a Cartesian-impedance flag.
    let (r, _) = misbehaving(Misbehave::None, cmd_flags::JNT_TRQ);
    assert_eq!(r.violations.flags_unsupported, 1);
    only(&r, 1);
    assert!(!r.entered_cmd());
    assert!(
        r.script
            .failed
            .as_deref()
            .unwrap_or("")
            .contains("not supported")
    );
}

#[test]
fn a_correct_cartesian_impedance_remote_passes_every_check() {
    let (r, p) = misbehaving(Misbehave::None, cmd_flags::CART_IMPEDANCE);
    only(&r, 0);
    assert!(r.entered_cmd() && r.script.completed);
    assert!(p.remote.session.counters().fallbacks == 1); // friStop
}

#[test]
fn silent_remote_in_cmd_causes_fallback() {
    let cfg = script(vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::WaitQuality {
            level: QualityLevel::Perfect,
            timeout_s: None,
        },
        ScriptStep::FriStart { safety: 1.0 },
        ScriptStep::Wait { seconds: 2.0 },
        ScriptStep::FriClose,
    ]);
    let mut p = Pair::new(cfg, run(300, 100.0), clean(), SessionConfig::default());
    p.remote.silent_from = Some(Duration::from_millis(800));
    let r = p.drive(Duration::from_secs(60));
    assert!(
        r.transitions
            .iter()
            .any(|t| t.reason == TransitionReason::QualityFallback)
    );
    only(&r, 0);
}

#[test]
fn start_and_stop_when_asked_through_krl_slots() {
    let cfg = script(vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::SetToInt { slot: 1, value: 42 },
        ScriptStep::ServeRequests {
            seconds: Some(3.0),
            until_run_end: false,
        },
        ScriptStep::FriClose,
    ]);
    let hs = HandshakeConfig::default();
    let mut p = Pair::new(cfg, run(500, 100.0), clean(), SessionConfig::default());
    let mut ask = KrlData::default();
    ask.int[usize::from(hs.request_slot - 1)] = hs.start_value;
    let mut stop = KrlData::default();
    stop.int[usize::from(hs.request_slot - 1)] = hs.stop_value;
    p.remote
        .krl_plan
        .push_back((Duration::from_millis(500), ask));
    p.remote
        .krl_plan
        .push_back((Duration::from_millis(2000), stop));
    // Watch the ack slot from the remote's side while driving.
    let mut acks = Vec::new();
    while p.now < Duration::from_secs(10) && p.step() {
        if let Some(m) = p.remote.session.last_measurement() {
            let a = m.krl.int[usize::from(hs.ack_slot - 1)];
            if acks.last() != Some(&a) {
                acks.push(a);
            }
            assert_eq!(m.krl.int[0], 42);
        }
    }
    let r = p.krc.report();
    assert_eq!(acks, vec![0, 10, 20], "{}", r.summary());
    let cmd = r
        .transitions
        .iter()
        .find(|t| t.to == KrcState::Cmd)
        .unwrap();
    assert!(cmd.t_s >= 0.5 && cmd.t_s < 0.6, "{cmd:?}");
    let stop_t = r
        .transitions
        .iter()
        .find(|t| t.reason == TransitionReason::FriStop)
        .unwrap();
    assert!(stop_t.t_s >= 2.0 && stop_t.t_s < 2.1);
    assert_eq!(r.frm_int[15], 20);
    only(&r, 0);
}

#[test]
fn speed_two_sends_twice_as_often_but_claims_the_same_period() {
    let cfg = EmulatorConfig {
        speed: 2.0,
        ..EmulatorConfig::default()
    };
    let mut p = Pair::new(cfg, run(200, 100.0), clean(), SessionConfig::default());
    let r = p.drive(Duration::from_secs(60));
    assert!(r.script.completed && r.entered_cmd());
    // 200 samples + 10 in MON after friStop at 5 ms: over after 1.05 s of wall time.
    assert!((r.duration_s - 1.05).abs() < 1e-6, "{}", r.duration_s);
    let last = p.krc.last_sent().unwrap();
    assert_eq!(last.desired_msr_sample_time, 0.01);
    assert!((last.timestamp - 2.09).abs() < 1e-4, "{}", last.timestamp);
    assert_eq!(p.remote.seen.len(), 210);
    only(&r, 0);
}

#[test]
fn resampled_run_is_interpolated_in_time() {
    // 100 Hz run at T = 1 ms: ten datagrams per recorded sample.
    let cfg = EmulatorConfig {
        period_ms: 1,
        ..EmulatorConfig::default()
    };
    let rn = run(50, 100.0);
    let mut p = Pair::new(cfg, rn.clone(), clean(), SessionConfig::default());
    let r = p.drive(Duration::from_secs(60));
    assert!(!r.run.exact && r.run.reached_end && r.script.completed);
    let (_, w, _, t) = p.remote.seen[25];
    assert!((t - 0.025).abs() < 1e-6);
    let mid = (rn.wrench[2][0] + rn.wrench[3][0]) / 2.0;
    assert!((f64::from(w[0]) - mid).abs() < 1e-5, "{w:?} vs {mid}");
}

#[test]
fn same_seed_same_run() {
    let faults = FaultConfig {
        seed: 5,
        loss: 0.1,
        reorder: 0.05,
        jitter_ms: 1.0,
        ..FaultConfig::default()
    };
    let go = || {
        let mut p = Pair::new(
            EmulatorConfig::default(),
            run(200, 100.0),
            faults,
            SessionConfig::default(),
        );
        let r = p.drive(Duration::from_secs(60));
        (r, p.remote.seen.clone())
    };
    let (a, sa) = go();
    let (b, sb) = go();
    assert_eq!(a, b);
    assert_eq!(sa, sb);
}
