//! Property tests: no input panics, valid datagrams survive parse → emit → parse (byte for byte),
//! and the session keeps its counting invariants under arbitrary counters.

use core::time::Duration;

use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::wire::{CMD_LEN, CmdPacket, CmdRepr, MSR_LEN, MsrPacket, MsrRepr};
use proptest::prelude::*;

/// Byte ranges holding binary32 values (from the spec tables; integers excluded).
const MSR_FLOAT_BYTES: [core::ops::Range<usize>; 4] = [8..72, 140..144, 148..176, 188..916];
const CMD_FLOAT_BYTES: [core::ops::Range<usize>; 2] = [8..72, 144..376];

/// Makes arbitrary bytes a valid datagram: header, fill, enums, and every float finite (a
/// non-finite float gets its top exponent bit cleared, which keeps the rest of the bits random).
fn sanitize(b: &mut [u8], len: u16, id: u16, floats: &[core::ops::Range<usize>], msr: bool) {
    b[4..6].copy_from_slice(&len.to_le_bytes());
    b[6..8].copy_from_slice(&id.to_le_bytes());
    b[138..140].fill(0);
    if msr {
        b[144] %= 3;
        b[145] = 0;
        b[146] %= 4;
        b[147] = 0;
    }
    for r in floats {
        for off in r.clone().step_by(4) {
            let bits = u32::from_le_bytes(b[off..off + 4].try_into().unwrap());
            if bits & 0x7f80_0000 == 0x7f80_0000 {
                b[off + 3] &= !0x40;
            }
        }
    }
}

fn valid_msr_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), MSR_LEN).prop_map(|mut b| {
        sanitize(&mut b, 916, 0x2006, &MSR_FLOAT_BYTES, true);
        b
    })
}

fn valid_cmd_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), CMD_LEN).prop_map(|mut b| {
        sanitize(&mut b, 376, 0x1005, &CMD_FLOAT_BYTES, false);
        b
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1200)) {
        let _ = MsrRepr::parse(&bytes);
        let _ = CmdRepr::parse(&bytes);
        if let Ok(p) = MsrPacket::new_checked(&bytes[..]) {
            let _ = (p.jacobian(), p.gravity(), p.send_seq());
        }
        if let Ok(p) = CmdPacket::new_checked(&bytes[..]) {
            let _ = (p.cart_damping(), p.cmd_flags());
        }
    }

    #[test]
    fn arbitrary_length_datagrams_with_valid_header_never_panic(
        len in 0usize..1100, fill in any::<u8>()
    ) {
        let mut b = vec![fill; len];
        if len >= 8 {
            b[4..6].copy_from_slice(&916u16.to_le_bytes());
            b[6..8].copy_from_slice(&0x2006u16.to_le_bytes());
        }
        let r = MsrRepr::parse(&b);
        if len != MSR_LEN {
            prop_assert!(r.is_err());
        }
    }

    #[test]
    fn msr_parse_emit_parse_identity(bytes in valid_msr_bytes()) {
        let repr = MsrRepr::parse(&bytes).expect("sanitized datagram is valid");
        let mut out = [0x55u8; MSR_LEN];
        repr.emit(&mut out);
        prop_assert_eq!(&out[..], &bytes[..], "emit reproduces every byte");
        // (The byte comparison above already pins bit patterns, e.g. -0.0 vs 0.0.)
        prop_assert_eq!(MsrRepr::parse(&out).unwrap(), repr);
        let _ = (repr.jacobian(), repr.mass_matrix(), repr.msr_cart_isometry(), repr.to_string());
    }

    #[test]
    fn cmd_parse_emit_parse_identity(bytes in valid_cmd_bytes()) {
        let repr = CmdRepr::parse(&bytes).expect("sanitized datagram is valid");
        let mut out = [0x55u8; CMD_LEN];
        repr.emit(&mut out);
        prop_assert_eq!(&out[..], &bytes[..]);
        prop_assert_eq!(CmdRepr::parse(&out).unwrap(), repr);
    }

    #[test]
    fn mutated_valid_datagrams_never_panic(
        bytes in valid_msr_bytes(),
        edits in prop::collection::vec((0usize..MSR_LEN, any::<u8>()), 1..12),
        cut in prop::option::of(0usize..MSR_LEN + 50),
    ) {
        let mut b = bytes;
        for (i, v) in edits {
            b[i] = v;
        }
        if let Some(n) = cut {
            b.resize(n, 0xFF);
        }
        if let Ok(repr) = MsrRepr::parse(&b) {
            let mut out = [0u8; MSR_LEN];
            repr.emit(&mut out);
            prop_assert_eq!(MsrRepr::parse(&out).unwrap(), repr);
            // A session fed the result answers with a valid command.
            let mut s = Session::new(SessionConfig::default());
            let _ = s.on_measurement(Duration::ZERO, &repr);
            let mut cmd = [0u8; CMD_LEN];
            prop_assert_eq!(s.poll_transmit(Duration::ZERO, &mut cmd), Some(CMD_LEN));
            let reply = CmdRepr::parse(&cmd).expect("reply always valid");
            prop_assert_eq!(reply.refl_seq, repr.send_seq);
        }
    }

    #[test]
    fn session_counts_every_measurement_once(
        steps in prop::collection::vec((any::<u16>(), 0u16..3, 0u64..50), 1..300)
    ) {
        let mut s = Session::new(SessionConfig::default());
        let mut now = Duration::ZERO;
        let mut buf = [0u8; CMD_LEN];
        let mut fresh = 0u64;
        for (seq_step, state, dt) in steps {
            now += Duration::from_millis(dt);
            s.on_timeout(now);
            let seq = s.last_measurement().map_or(0, |m| m.send_seq).wrapping_add(seq_step % 8);
            let msr = MsrRepr {
                send_seq: if seq_step > 60000 { seq_step } else { seq },
                state: contactd_fri::wire::FriState::from_wire(state).unwrap(),
                ..MsrRepr::default()
            };
            let a = s.on_measurement(now, &msr);
            if a.is_fresh() {
                fresh += 1;
                prop_assert!(s.poll_transmit(now, &mut buf).is_some());
                prop_assert!(CmdRepr::parse(&buf).is_ok());
            } else {
                prop_assert!(s.poll_transmit(now, &mut buf).is_none());
            }
            while s.poll_event().is_some() {}
        }
        let c = s.counters();
        prop_assert_eq!(c.accepted, fresh);
        prop_assert_eq!(c.accepted + c.duplicates + c.reordered, c.received);
        prop_assert_eq!(c.replies, fresh);
    }
}
