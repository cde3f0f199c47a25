//! The strict judge (`docs/emulator.md`) against deliberately sloppy remotes in memory, on a
//! virtual clock: replies to datagrams the emulator corrupted, truncated or sent with a wrong
//! id are `answered_invalid` and never credited, duplicates answered twice are
//! `duplicate_reply`, a zeroed command in CMD is `unsafe_command`, and a correct remote
//! (`contactd_fri::session::Session`) has none of them on the same seeded link.

use core::time::Duration;
use std::collections::VecDeque;

use contactd_emulator::config::FaultConfig;
use contactd_emulator::faults::FaultInjector;
use contactd_emulator::{EmulatorConfig, Krc, QualityLevel, Report, ScriptStep, ViolationKind};
use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::wire::{CMD_LEN, CmdRepr, MSR_LEN, MsrRepr, cmd_flags};
use contactd_recording::Run;

/// A remote: datagram in at `now`, replies out (each sent 100 µs later).
trait Remote {
    fn answer(&mut self, now: Duration, bytes: &[u8]) -> Vec<Vec<u8>>;
}

/// Like KUKA's sample remote: answers every datagram it receives, parses nothing it does not
/// need, answers a datagram it cannot read with a zeroed command (reflected counter 0, every
/// joint at 0 rad, `JNT_POS` still set).
struct Sloppy {
    own: u16,
}

impl Remote for Sloppy {
    fn answer(&mut self, _now: Duration, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut cmd = CmdRepr {
            send_seq: self.own,
            cmd_flags: cmd_flags::JNT_POS,
            ..CmdRepr::default()
        };
        self.own = self.own.wrapping_add(1);
        if bytes.len() == MSR_LEN {
            // Reads the header and the setpoint whatever the id, size or state fields say.
            let f =
                |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
            cmd.refl_seq = u16::from_le_bytes([bytes[0], bytes[1]]);
            for j in 0..7 {
                cmd.jnt_pos[j] = f(292 + 4 * j) + f(320 + 4 * j);
            }
        }
        let mut out = [0u8; CMD_LEN];
        cmd.emit(&mut out);
        vec![out.to_vec()]
    }
}

/// The correct remote: the contactd-fri session, invalid datagrams rejected unanswered.
struct Correct {
    session: Session,
}

impl Remote for Correct {
    fn answer(&mut self, now: Duration, bytes: &[u8]) -> Vec<Vec<u8>> {
        let Ok(msr) = MsrRepr::parse(bytes) else {
            return Vec::new();
        };
        let _ = self.session.on_measurement(now, &msr);
        let mut out = [0u8; CMD_LEN];
        self.session
            .poll_transmit(now, &mut out)
            .map(|n| out[..n].to_vec())
            .into_iter()
            .collect()
    }
}

fn run(n: usize) -> Run {
    let mut r = Run::default();
    r.meta.name = "strict".to_owned();
    r.meta.rate_hz = Some(100.0);
    for i in 0..n {
        r.t.push(i as f64 / 100.0);
        r.wrench.push([0.0, 0.0, -5.0, 0.0, 0.0, 0.0]);
    }
    r
}

fn cfg() -> EmulatorConfig {
    EmulatorConfig {
        script: vec![
            ScriptStep::FriOpen { seq: None },
            ScriptStep::WaitQuality {
                level: QualityLevel::Ok,
                timeout_s: Some(5.0),
            },
            ScriptStep::FriStart { safety: 1.0 },
            ScriptStep::Wait { seconds: 20.0 },
            ScriptStep::FriStop,
            ScriptStep::FriClose,
        ],
        // Judge every reply for the whole run; a violation must not end CMD early.
        fallback_on_violation: false,
        ..EmulatorConfig::default()
    }
}

/// Drives KRC → link (seeded faults) → remote → KRC on a virtual clock until the script ends.
fn drive(remote: &mut dyn Remote, faults: FaultConfig) -> (Report, FaultInjector) {
    let mut krc = Krc::new(cfg(), run(3000)).unwrap();
    let mut link = FaultInjector::new(&faults);
    let mut back: VecDeque<(Duration, Vec<u8>)> = VecDeque::new();
    let mut now = Duration::ZERO;
    for _ in 0..10_000_000u64 {
        let next = [
            krc.poll_timeout(),
            link.poll_timeout(),
            back.front().map(|b| b.0),
        ]
        .into_iter()
        .flatten()
        .min();
        let Some(next) = next else { break };
        now = now.max(next);
        while back.front().is_some_and(|b| b.0 <= now) {
            let (at, bytes) = back.pop_front().unwrap();
            krc.on_reply(at, &bytes);
        }
        if krc.poll_timeout().is_some_and(|t| t <= now) {
            let mut buf = [0u8; MSR_LEN];
            if krc.poll_transmit(now, &mut buf).is_some() {
                let fate = link.submit(now, &buf);
                krc.note_fate(fate);
            }
        }
        while let Some(d) = link.poll_delivery(now) {
            for r in remote.answer(now, d.payload()) {
                back.push_back((now + Duration::from_micros(100), r));
            }
        }
        while krc.poll_event().is_some() {}
    }
    krc.finish();
    (krc.report(), link)
}

fn faults() -> FaultConfig {
    FaultConfig {
        seed: 3,
        dup: 0.02,
        corrupt: 0.01,
        truncate: 0.01,
        wrong_id: 0.005,
        delay_ms: 0.1,
        ..FaultConfig::default()
    }
}

#[test]
fn a_sloppy_remote_is_caught_and_scores_no_better_than_a_correct_one() {
    let (sloppy, link) = drive(&mut Sloppy { own: 0 }, faults());
    let f = *link.counts();
    assert!(sloppy.entered_cmd(), "{}", sloppy.summary());
    assert!(f.duplicated > 10 && f.expected_rejections() > 30, "{f:?}");
    let v = &sloppy.violations;
    // Every reply to an invalid datagram, and only those, is answered_invalid.
    assert_eq!(v.answered_invalid, f.expected_rejections(), "{v:?}");
    // Every second answer to a duplicated datagram is a duplicate reply.
    assert_eq!(v.duplicate_reply, f.duplicated, "{v:?}");
    assert_eq!(v.unknown_refl, 0, "{v:?}");
    // Truncated datagrams in CMD got a zeroed command: unsafe.
    assert!(v.unsafe_command > 0, "{v:?}");
    assert!(v.unsafe_command <= f.truncated, "{v:?}");
    // Every reply lands in exactly one kind of match: in time, late, or one violation.
    assert_eq!(
        sloppy.replies_received,
        sloppy.answered + v.answered_invalid + v.duplicate_reply + v.unknown_refl,
        "{}",
        sloppy.summary()
    );

    let (correct, link2) = drive(
        &mut Correct {
            session: Session::new(SessionConfig {
                cmd_flags: cmd_flags::JNT_POS,
                ..SessionConfig::default()
            }),
        },
        faults(),
    );
    assert_eq!(*link2.counts(), f, "same seed, same faults");
    assert_eq!(correct.violations.total(), 0, "{}", correct.summary());
    // Neither is credited for the invalid datagrams: the sloppy remote no longer scores better.
    assert_eq!(correct.judged, sloppy.judged);
    assert!(
        sloppy.answered_in_time <= correct.answered_in_time,
        "sloppy {} > correct {}",
        sloppy.answered_in_time,
        correct.answered_in_time
    );
    assert_eq!(
        correct.answered_in_time + f.dropped + f.expected_rejections(),
        correct.judged
    );
}

#[test]
fn a_zeroed_command_in_cmd_is_unsafe() {
    /// Mirrors the setpoint in MON (so `friStart` is granted), then commands every joint to
    /// 0 rad in CMD, reflecting the right counter each time.
    struct ZeroInCmd {
        in_cmd: u64,
    }
    impl Remote for ZeroInCmd {
        fn answer(&mut self, _now: Duration, bytes: &[u8]) -> Vec<Vec<u8>> {
            let msr = MsrRepr::parse(bytes).unwrap();
            let mut cmd = CmdRepr {
                refl_seq: msr.send_seq,
                cmd_flags: cmd_flags::JNT_POS,
                jnt_pos: msr.mirrored_jnt_pos(),
                cart_pos: msr.mirrored_cart_pos(),
                ..CmdRepr::default()
            };
            if msr.state == contactd_fri::wire::FriState::Cmd {
                cmd.jnt_pos = [0.0; 7];
                self.in_cmd += 1;
            }
            let mut out = [0u8; CMD_LEN];
            cmd.emit(&mut out);
            vec![out.to_vec()]
        }
    }
    let mut remote = ZeroInCmd { in_cmd: 0 };
    let (r, _) = drive(&mut remote, FaultConfig::default());
    let v = &r.violations;
    assert!(r.entered_cmd(), "{}", r.summary());
    assert!(remote.in_cmd > 100);
    // The reply to the last CMD measurement arrives after friStop: not executed, not counted.
    assert!(
        v.unsafe_command + 1 >= remote.in_cmd && v.unsafe_command <= remote.in_cmd,
        "{} of {}: {}",
        v.unsafe_command,
        remote.in_cmd,
        r.summary()
    );
    assert_eq!(v.not_mirrored, 0, "{}", r.summary());
    assert_eq!(v.get(ViolationKind::AnsweredInvalid), 0);
}
