//! Session rules, driven with a virtual clock.

use core::time::Duration;

use contactd_fri::session::{
    Accepted, Command, Event, Gains, Session, SessionConfig, SessionError,
};
use contactd_fri::wire::{
    CMD_LEN, CmdRepr, DEFAULT_CART_STIFFNESS, DEFAULT_JNT_DAMPING, FriQuality, FriState, KrlData,
    MsrRepr, cmd_flags,
};

const MS: Duration = Duration::from_millis(1);

fn msr(seq: u16) -> MsrRepr {
    MsrRepr {
        send_seq: seq,
        ..MsrRepr::default()
    }
}

fn with_state(seq: u16, state: FriState) -> MsrRepr {
    MsrRepr { state, ..msr(seq) }
}

/// A measurement whose KRC setpoint and FRI offset are distinct per element.
fn with_setpoint(seq: u16, state: FriState, power: u16) -> MsrRepr {
    let mut m = with_state(seq, state);
    m.power = power;
    for i in 0..7 {
        m.cmd_jnt_pos[i] = 0.1 * i as f32;
        m.cmd_jnt_pos_fri_offset[i] = 0.001 * (i + 1) as f32;
        m.msr_jnt_pos[i] = 9.0; // must not be what is mirrored
    }
    for i in 0..12 {
        m.cmd_cart_pos[i] = i as f32;
        m.cmd_cart_pos_fri_offset[i] = 0.5;
    }
    m
}

fn reply(s: &mut Session, now: Duration) -> CmdRepr {
    let mut buf = [0u8; CMD_LEN];
    let n = s.poll_transmit(now, &mut buf).expect("a reply is due");
    CmdRepr::parse(&buf[..n]).expect("reply is a valid command datagram")
}

fn events(s: &mut Session) -> Vec<Event> {
    std::iter::from_fn(|| s.poll_event()).collect()
}

#[test]
fn counters_wrap_at_65535_both_ways() {
    let mut s = Session::new(SessionConfig {
        initial_send_seq: 65534,
        ..SessionConfig::default()
    });
    let mut refl = Vec::new();
    let mut own = Vec::new();
    for (i, seq) in [65534u16, 65535, 0, 1].into_iter().enumerate() {
        let a = s.on_measurement(MS * i as u32, &msr(seq));
        assert_eq!(
            a,
            if i == 0 {
                Accepted::First
            } else {
                Accepted::Next
            }
        );
        let c = reply(&mut s, MS * i as u32);
        refl.push(c.refl_seq);
        own.push(c.send_seq);
    }
    assert_eq!(refl, [65534, 65535, 0, 1]);
    assert_eq!(own, [65534, 65535, 0, 1]);
    assert_eq!(s.counters().gaps, 0);
}

#[test]
fn gap_across_wrap() {
    let mut s = Session::new(SessionConfig::default());
    let _ = s.on_measurement(Duration::ZERO, &msr(65534));
    let _ = events(&mut s);
    assert_eq!(s.on_measurement(MS, &msr(2)), Accepted::Gap { missing: 3 });
    assert_eq!(
        events(&mut s),
        [Event::SequenceGap {
            expected: 65535,
            got: 2,
            missing: 3
        }]
    );
    assert_eq!((s.counters().gaps, s.counters().missing), (1, 3));
    assert_eq!(reply(&mut s, MS).refl_seq, 2);
}

#[test]
fn duplicates_and_late_datagrams_are_not_answered() {
    let mut s = Session::new(SessionConfig::default());
    let mut buf = [0u8; CMD_LEN];
    let _ = s.on_measurement(Duration::ZERO, &msr(10));
    let _ = reply(&mut s, Duration::ZERO);
    assert_eq!(s.on_measurement(MS, &msr(10)), Accepted::Duplicate);
    assert_eq!(s.poll_transmit(MS, &mut buf), None);
    assert_eq!(s.on_measurement(MS, &msr(13)), Accepted::Gap { missing: 2 });
    let _ = reply(&mut s, MS);
    assert_eq!(
        s.on_measurement(MS, &msr(11)),
        Accepted::Reordered { late_by: 2 }
    );
    assert_eq!(s.poll_transmit(MS, &mut buf), None);
    assert_eq!(
        s.on_measurement(MS, &msr(12)),
        Accepted::Reordered { late_by: 1 }
    );
    // 11 and 13 have been seen now.
    assert_eq!(s.on_measurement(MS, &msr(11)), Accepted::Duplicate);
    assert_eq!(s.on_measurement(MS, &msr(13)), Accepted::Duplicate);
    assert_eq!(s.last_measurement().unwrap().send_seq, 13);
    let c = s.counters();
    assert_eq!(
        (c.received, c.accepted, c.duplicates, c.reordered),
        (7, 2, 3, 2)
    );
    let ev = events(&mut s);
    assert!(ev.contains(&Event::Reordered {
        seq: 11,
        latest: 13
    }));
    assert!(ev.contains(&Event::Duplicate { seq: 10 }));
}

#[test]
fn restart_rule_backward_over_100_or_forward_over_1001() {
    let mut s = Session::new(SessionConfig::default());
    let _ = s.on_measurement(Duration::ZERO, &msr(5000));
    // Back by exactly 100: still a late datagram.
    assert_eq!(
        s.on_measurement(MS, &msr(4900)),
        Accepted::Reordered { late_by: 100 }
    );
    // Back by 101: restart.
    assert_eq!(
        s.on_measurement(MS, &msr(4899)),
        Accepted::Restart { previous: 5000 }
    );
    assert!(events(&mut s).contains(&Event::ControllerRestarted {
        previous: 5000,
        got: 4899
    }));
    assert_eq!(reply(&mut s, MS).refl_seq, 4899, "a restart is answered");
    // Forward: 1000 missing is a gap, 1001 missing is a restart.
    assert_eq!(
        s.on_measurement(MS, &msr(4899 + 1001)),
        Accepted::Gap { missing: 1000 }
    );
    assert_eq!(
        s.on_measurement(MS, &msr(5900 + 1002)),
        Accepted::Restart { previous: 5900 }
    );
    // A counter reset to 0.
    assert_eq!(
        s.on_measurement(MS, &msr(0)),
        Accepted::Restart { previous: 6902 }
    );
    assert_eq!(s.on_measurement(MS, &msr(1)), Accepted::Next);
    assert_eq!(s.counters().restarts, 3);
    assert_eq!(
        s.counters().missing,
        1000,
        "restarts do not count as missing"
    );
}

#[test]
fn watchdog_fires_after_n_cycles_and_recovers() {
    let mut s = Session::new(SessionConfig::default()); // 3 cycles
    assert_eq!(
        s.poll_timeout(),
        None,
        "no deadline before the first measurement"
    );
    let t0 = Duration::from_secs(100);
    let m = MsrRepr {
        desired_msr_sample_time: 0.002,
        ..msr(7)
    };
    let _ = s.on_measurement(t0, &m);
    let _ = events(&mut s);
    assert_eq!(s.period(), Duration::from_millis(2));
    let deadline = s.poll_timeout().unwrap();
    assert_eq!(deadline, t0 + 3 * Duration::from_millis(2));
    s.on_timeout(deadline - Duration::from_micros(1));
    assert!(
        events(&mut s).is_empty(),
        "early timeout calls are harmless"
    );
    assert!(!s.is_lost());
    s.on_timeout(deadline + MS);
    assert_eq!(
        events(&mut s),
        [Event::ControllerLost {
            silent_for: Duration::from_millis(7)
        }]
    );
    assert!(s.is_lost());
    assert_eq!(s.poll_timeout(), None);
    s.on_timeout(deadline + 10 * MS);
    assert_eq!(s.counters().lost, 1, "fires once per silence");
    // Same counter stream resumes with a gap: Gap + Recovered.
    let later = t0 + Duration::from_millis(50);
    assert_eq!(
        s.on_measurement(later, &m_seq(&m, 12)),
        Accepted::Gap { missing: 4 }
    );
    let ev = events(&mut s);
    assert!(ev.contains(&Event::Recovered {
        silent_for: Duration::from_millis(50)
    }));
    assert!(!s.is_lost());
    assert_eq!(s.poll_timeout(), Some(later + Duration::from_millis(6)));
}

fn m_seq(m: &MsrRepr, seq: u16) -> MsrRepr {
    MsrRepr {
        send_seq: seq,
        ..*m
    }
}

#[test]
fn after_silence_a_counter_reset_is_a_restart() {
    let mut s = Session::new(SessionConfig::default());
    let _ = s.on_measurement(Duration::ZERO, &msr(50));
    s.on_timeout(Duration::from_secs(1));
    assert!(s.is_lost());
    // Only 10 back: without the silence this would be a late datagram.
    assert_eq!(
        s.on_measurement(Duration::from_secs(2), &msr(40)),
        Accepted::Restart { previous: 50 }
    );
    let ev = events(&mut s);
    assert!(ev.contains(&Event::ControllerRestarted {
        previous: 50,
        got: 40
    }));
    assert!(ev.iter().any(|e| matches!(e, Event::Recovered { .. })));
}

#[test]
fn watchdog_uses_fallback_period_for_implausible_sample_time() {
    let mut s = Session::new(SessionConfig {
        watchdog_cycles: 5,
        fallback_period: Duration::from_millis(4),
        ..SessionConfig::default()
    });
    let m = MsrRepr {
        desired_msr_sample_time: -1.0,
        ..msr(1)
    };
    let _ = s.on_measurement(Duration::ZERO, &m);
    assert_eq!(s.poll_timeout(), Some(Duration::from_millis(20)));
    let m = MsrRepr {
        desired_msr_sample_time: 3.0e38,
        ..msr(2)
    };
    let _ = s.on_measurement(Duration::ZERO, &m);
    assert_eq!(s.period(), Duration::from_millis(4));
}

#[test]
fn mirrors_setpoint_in_mon() {
    let mut s = Session::new(SessionConfig::default());
    // Even with a command set, MON mirrors.
    s.set_command(Command {
        jnt_pos: Some([5.0; 7]),
        add_jnt_trq: [1.0; 7],
        ..Command::default()
    })
    .unwrap();
    let m = with_setpoint(1, FriState::Mon, 0x7F);
    let _ = s.on_measurement(Duration::ZERO, &m);
    let c = reply(&mut s, Duration::ZERO);
    for i in 0..7 {
        assert_eq!(c.jnt_pos[i], m.cmd_jnt_pos[i] + m.cmd_jnt_pos_fri_offset[i]);
    }
    for i in 0..12 {
        assert_eq!(c.cart_pos[i], i as f32 + 0.5);
    }
    assert_eq!(c.add_jnt_trq, [0.0; 7]);
    assert_eq!(c.add_tcp_ft, [0.0; 6]);
    assert_eq!(c.cart_stiffness, DEFAULT_CART_STIFFNESS);
    assert_eq!(c.jnt_damping, DEFAULT_JNT_DAMPING);
}

#[test]
fn mirrors_with_power_off_even_in_cmd() {
    let mut s = Session::new(SessionConfig::default());
    let cmd = Command {
        jnt_pos: Some([5.0; 7]),
        cart_pos: Some([7.0; 12]),
        add_tcp_ft: [1.0; 6],
        ..Command::default()
    };
    s.set_command(cmd).unwrap();
    let m = with_setpoint(1, FriState::Cmd, 0);
    let _ = s.on_measurement(Duration::ZERO, &m);
    let c = reply(&mut s, Duration::ZERO);
    assert_eq!(c.jnt_pos, m.mirrored_jnt_pos());
    assert_eq!(c.cart_pos, m.mirrored_cart_pos());
    assert_eq!(c.add_tcp_ft, [0.0; 6]);
    // Drives on: now the command is used.
    let m = with_setpoint(2, FriState::Cmd, 0x7F);
    let _ = s.on_measurement(MS, &m);
    let c = reply(&mut s, MS);
    assert_eq!(c.jnt_pos, [5.0; 7]);
    assert_eq!(c.cart_pos, [7.0; 12]);
    assert_eq!(c.add_tcp_ft, [1.0; 6]);
}

#[test]
fn cmd_without_command_mirrors_bumplessly() {
    let mut s = Session::new(SessionConfig::default());
    let m = with_setpoint(1, FriState::Cmd, 0x7F);
    let _ = s.on_measurement(Duration::ZERO, &m);
    let c = reply(&mut s, Duration::ZERO);
    assert_eq!(c.jnt_pos, m.mirrored_jnt_pos());
    assert_eq!(c.cart_pos, m.mirrored_cart_pos());
    // Partial command: joint setpoint mirrored, Cartesian commanded.
    s.set_command(Command {
        cart_pos: Some([3.0; 12]),
        gains: Gains {
            cart_stiffness: [500.0; 6],
            ..Gains::default()
        },
        ..Command::default()
    })
    .unwrap();
    let _ = s.on_measurement(MS, &with_setpoint(2, FriState::Cmd, 0x7F));
    let c = reply(&mut s, MS);
    assert_eq!(c.jnt_pos, m.mirrored_jnt_pos());
    assert_eq!(c.cart_pos, [3.0; 12]);
    assert_eq!(c.cart_stiffness, [500.0; 6]);
    s.clear_command();
    let _ = s.on_measurement(2 * MS, &with_setpoint(3, FriState::Cmd, 0x7F));
    assert_eq!(reply(&mut s, 2 * MS).cart_pos, m.mirrored_cart_pos());
}

#[test]
fn mirroring_never_emits_infinity() {
    let mut s = Session::new(SessionConfig::default());
    let mut m = msr(1);
    m.cmd_jnt_pos[0] = f32::MAX;
    m.cmd_jnt_pos_fri_offset[0] = f32::MAX;
    let _ = s.on_measurement(Duration::ZERO, &m);
    assert_eq!(reply(&mut s, Duration::ZERO).jnt_pos[0], f32::MAX);
}

#[test]
fn flags_frozen_in_cmd() {
    let mut s = Session::new(SessionConfig::default());
    let _ = s.on_measurement(Duration::ZERO, &with_state(1, FriState::Mon));
    s.set_cmd_flags(cmd_flags::JNT_IMPEDANCE).unwrap();
    assert_eq!(
        reply(&mut s, Duration::ZERO).cmd_flags,
        cmd_flags::JNT_IMPEDANCE
    );
    let _ = s.on_measurement(MS, &with_state(2, FriState::Cmd));
    let e = s.set_cmd_flags(cmd_flags::CART_IMPEDANCE).unwrap_err();
    assert_eq!(
        e,
        SessionError::FlagsFrozen {
            current: cmd_flags::JNT_IMPEDANCE,
            requested: cmd_flags::CART_IMPEDANCE
        }
    );
    assert!(e.to_string().contains("CMD"), "{e}");
    assert_eq!(s.counters().flag_refusals, 1);
    assert_eq!(s.cmd_flags(), cmd_flags::JNT_IMPEDANCE);
    assert_eq!(
        reply(&mut s, MS).cmd_flags,
        cmd_flags::JNT_IMPEDANCE,
        "old flags kept"
    );
    // Re-asserting the same flags is not a change.
    s.set_cmd_flags(cmd_flags::JNT_IMPEDANCE).unwrap();
    // Back in MON the change is allowed.
    let _ = s.on_measurement(2 * MS, &with_state(3, FriState::Mon));
    s.set_cmd_flags(cmd_flags::CART_IMPEDANCE).unwrap();
    assert_eq!(reply(&mut s, 2 * MS).cmd_flags, cmd_flags::CART_IMPEDANCE);
}

#[test]
fn reserved_flag_bits_refused() {
    let mut s = Session::new(SessionConfig::default());
    let e = s.set_cmd_flags(cmd_flags::JNT_POS | 0x0002).unwrap_err();
    assert_eq!(
        e,
        SessionError::UnsupportedFlags {
            flags: 0x0003,
            unsupported: 0x0002,
            supported: cmd_flags::SUPPORTED
        }
    );
    assert_eq!(s.cmd_flags(), 0);
}

#[test]
fn cmd_to_mon_fallback_event_drops_command() {
    let mut s = Session::new(SessionConfig::default());
    let _ = s.on_measurement(Duration::ZERO, &with_state(1, FriState::Mon));
    let _ = events(&mut s);
    let _ = s.on_measurement(MS, &with_state(2, FriState::Cmd));
    assert_eq!(
        events(&mut s),
        [Event::StateChanged {
            from: FriState::Mon,
            to: FriState::Cmd
        }]
    );
    s.set_command(Command {
        jnt_pos: Some([1.0; 7]),
        ..Command::default()
    })
    .unwrap();
    let fallback = MsrRepr {
        quality: FriQuality::Bad,
        ..with_state(3, FriState::Mon)
    };
    let _ = s.on_measurement(2 * MS, &fallback);
    assert_eq!(
        events(&mut s),
        [
            Event::StateChanged {
                from: FriState::Cmd,
                to: FriState::Mon
            },
            Event::FallbackToMon {
                quality: FriQuality::Bad
            },
            Event::QualityChanged {
                from: FriQuality::Perfect,
                to: FriQuality::Bad
            },
        ]
    );
    assert_eq!(s.counters().fallbacks, 1);
    assert!(s.command().is_none(), "must stop commanding at once");
    assert_eq!(s.state(), FriState::Mon);
    assert_eq!(s.quality(), FriQuality::Bad);
    // Re-entering CMD mirrors until a new command is set.
    let m = with_setpoint(4, FriState::Cmd, 0x7F);
    let _ = s.on_measurement(3 * MS, &m);
    let _ = reply(&mut s, 3 * MS);
    assert_eq!(
        reply_after(&mut s, &m, 4 * MS).jnt_pos,
        m.mirrored_jnt_pos()
    );
}

fn reply_after(s: &mut Session, m: &MsrRepr, now: Duration) -> CmdRepr {
    let next = MsrRepr {
        send_seq: m.send_seq.wrapping_add(1),
        ..*m
    };
    let _ = s.on_measurement(now, &next);
    reply(s, now)
}

#[test]
fn first_measurement_reports_connection_state_and_quality() {
    let mut s = Session::new(SessionConfig::default());
    assert_eq!(s.state(), FriState::Off);
    let _ = s.on_measurement(Duration::ZERO, &msr(3));
    assert_eq!(
        events(&mut s),
        [
            Event::Connected { seq: 3 },
            Event::StateChanged {
                from: FriState::Off,
                to: FriState::Mon
            },
            Event::QualityChanged {
                from: FriQuality::Unacceptable,
                to: FriQuality::Perfect
            },
        ]
    );
}

#[test]
fn krl_slots_both_ways() {
    let mut out = KrlData::default();
    out.int[15] = 10; // Stanford: $FRI_FRM_INT[16] = 10 asks for friStart
    out.real[0] = 2.5;
    assert!(out.set_bool(16, true));
    assert!(!out.set_bool(17, true));
    let mut s = Session::new(SessionConfig {
        krl_out: KrlData {
            bools: 1,
            ..KrlData::default()
        },
        ..SessionConfig::default()
    });
    let mut m = msr(1);
    m.krl.int[7] = 4; // emulator's truth phase slot $FRI_TO_INT[8]
    m.krl.bools = 0x0100;
    let _ = s.on_measurement(Duration::ZERO, &m);
    assert_eq!(
        reply(&mut s, Duration::ZERO).krl.bools,
        1,
        "config KRL sent"
    );
    s.set_krl_out(out);
    let _ = s.on_measurement(MS, &m_seq(&m, 2));
    let c = reply(&mut s, MS);
    assert_eq!(c.krl, out);
    assert_eq!(c.krl.bool(16), Some(true));
    let krl_in = s.krl_in().unwrap();
    assert_eq!(krl_in.int[7], 4);
    assert_eq!(krl_in.bool(9), Some(true));
}

#[test]
fn non_finite_command_rejected() {
    let mut s = Session::new(SessionConfig::default());
    let mut g = Gains::default();
    g.jnt_damping[3] = f32::NAN;
    let e = s
        .set_command(Command {
            gains: g,
            ..Command::default()
        })
        .unwrap_err();
    assert_eq!(
        e,
        SessionError::NonFiniteCommand {
            field: "cmd.jntDamping",
            index: 3
        }
    );
    assert!(s.command().is_none());
}

#[test]
fn event_display_is_one_line() {
    let e = Event::SequenceGap {
        expected: 1,
        got: 4,
        missing: 3,
    };
    assert_eq!(e.to_string(), "sequence gap: expected 1, got 4 (3 missing)");
}

#[test]
fn after_silence_a_datagram_filling_a_gap_is_late_not_a_restart() {
    let mut s = Session::new(SessionConfig::default());
    let _ = s.on_measurement(Duration::ZERO, &msr(50));
    // 51 is held back in the network; 52 reveals the gap.
    assert_eq!(
        s.on_measurement(Duration::from_millis(1), &msr(52)),
        Accepted::Gap { missing: 1 }
    );
    s.on_timeout(Duration::from_secs(1));
    assert!(s.is_lost());
    // 51 arrives after the silence: it fills the hole, it is not a new controller.
    assert_eq!(
        s.on_measurement(Duration::from_secs(2), &msr(51)),
        Accepted::Reordered { late_by: 1 }
    );
    assert_eq!(s.counters().restarts, 0);
    // The hole is filled now: a second copy after silence means a restart again.
    s.on_timeout(Duration::from_secs(3));
    assert_eq!(
        s.on_measurement(Duration::from_secs(4), &msr(51)),
        Accepted::Restart { previous: 52 }
    );
}

#[test]
fn after_silence_a_copy_of_the_last_measurement_is_a_duplicate_not_a_restart() {
    // The KRC's sender stalled between the two copies of a duplicated datagram for longer than
    // the watchdog (a clean-clone CI run saw this in the fault soak).
    let mut s = Session::new(SessionConfig::default());
    let _ = s.on_measurement(Duration::ZERO, &msr(50));
    let mut buf = [0u8; CMD_LEN];
    assert!(s.poll_transmit(Duration::ZERO, &mut buf).is_some());
    s.on_timeout(Duration::from_secs(1));
    assert!(s.is_lost());
    assert_eq!(
        s.on_measurement(Duration::from_secs(2), &msr(50)),
        Accepted::Duplicate
    );
    assert_eq!(s.counters().restarts, 0);
    assert_eq!(s.counters().duplicates, 1);
    // Stale: not answered again, and the controller is still lost until a fresh one arrives.
    assert!(s.poll_transmit(Duration::from_secs(2), &mut buf).is_none());
    assert!(s.is_lost());
    assert_eq!(
        s.on_measurement(Duration::from_secs(2), &msr(51)),
        Accepted::Next
    );
    assert!(!s.is_lost());
    assert!(
        events(&mut s)
            .iter()
            .any(|e| matches!(e, Event::Recovered { .. }))
    );
}
