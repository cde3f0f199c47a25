//! The sans-IO FRI session driven by an arbitrary script of measurements (any counter, state,
//! quality, KRL slots, period, arrival time) and watchdog timeouts. Never panics, and:
//! every measurement is classified exactly once (`received == accepted + duplicates + reordered`),
//! each fresh one is answered exactly once with a reply that is itself a valid command reflecting
//! its counter, and nothing else is answered. Datagrams come from three sources of one host
//! (the op byte picks the port; a config bit pins the first): a source `admit` refuses never
//! changes the session, and while a peer is alive and not lost no other source is admitted.
#![no_main]

use std::net::SocketAddr;
use std::time::Duration;

use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::wire::{CMD_LEN, CmdRepr, FriQuality, FriState, MsrRepr};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&cfg_byte, mut script)) = data.split_first() else {
        return;
    };
    let mut session = Session::new(SessionConfig {
        watchdog_cycles: u32::from(cfg_byte % 8),
        max_gap: u16::from(cfg_byte) * 8,
        reorder_window: u16::from(cfg_byte >> 2),
        controller: (cfg_byte & 0x80 != 0).then(|| source(0)),
        ..SessionConfig::default()
    });
    let mut refused = 0u64;
    let mut now = Duration::ZERO;
    let mut msr = MsrRepr::default();
    let mut buf = [0u8; CMD_LEN];
    let mut fresh = 0u64;
    // Each step: op, seq (2), state/quality, dt (2), period, krl int.
    while let Some((step, rest)) = script.split_first_chunk::<8>() {
        script = rest;
        now = now.saturating_add(Duration::from_micros(u64::from(u16::from_le_bytes([
            step[3], step[4],
        ]))));
        match step[0] % 4 {
            0 | 1 => {
                msr.send_seq = u16::from_le_bytes([step[1], step[2]]);
                msr.state = match step[5] & 3 {
                    0 => FriState::Off,
                    1 => FriState::Mon,
                    _ => FriState::Cmd,
                };
                msr.quality = match (step[5] >> 2) & 3 {
                    0 => FriQuality::Unacceptable,
                    1 => FriQuality::Bad,
                    2 => FriQuality::Ok,
                    _ => FriQuality::Perfect,
                };
                msr.power = u16::from(step[5] >> 4);
                msr.desired_msr_sample_time = f32::from(step[6]) * 1e-3;
                msr.krl.int[7] = i32::from(step[7] as i8);
                let from = source((step[0] >> 2) % 3);
                let before = *session.counters();
                let (peer, lost) = (session.peer(), session.is_lost());
                if !session.admit(from) {
                    refused += 1;
                    assert!(peer.is_some() && (!lost || session.config().controller.is_some()));
                    assert_ne!(peer, Some(from));
                    let mut after = before;
                    after.other_source += 1;
                    assert_eq!(*session.counters(), after, "a refused source changed counters");
                    assert_eq!(session.poll_transmit(now, &mut buf), None);
                    continue;
                }
                let Some(outcome) = session.on_measurement_from(now, from, &msr) else {
                    panic!("an admitted source was refused");
                };
                assert_eq!(session.peer(), Some(from));
                let reply = session.poll_transmit(now, &mut buf);
                if outcome.is_fresh() {
                    fresh += 1;
                    assert_eq!(
                        reply,
                        Some(CMD_LEN),
                        "fresh measurement {outcome:?} unanswered"
                    );
                    let cmd = CmdRepr::parse(&buf).expect("the session's reply is a valid command");
                    assert_eq!(cmd.refl_seq, msr.send_seq);
                } else {
                    assert_eq!(reply, None, "{outcome:?} answered");
                }
                // A second poll never answers the same measurement twice.
                assert_eq!(session.poll_transmit(now, &mut buf), None);
            }
            2 => session.on_timeout(now),
            _ => {
                if let Some(t) = session.poll_timeout() {
                    session.on_timeout(t);
                    now = now.max(t);
                }
            }
        }
        while session.poll_event().is_some() {}
        let c = session.counters();
        assert_eq!(c.received, c.accepted + c.duplicates + c.reordered);
        assert_eq!(c.accepted, fresh);
        assert_eq!(c.replies, fresh);
        assert_eq!(c.other_source, refused);
        assert!(c.missing >= c.gaps);
    }
});

fn source(i: u8) -> SocketAddr {
    SocketAddr::from(([10, 0, 0, 5], 6000 + u16::from(i)))
}
