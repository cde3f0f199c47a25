//! `CmdRepr::parse` on any bytes: never panics; what parses re-emits to the same bytes
//! (except `krl.fill`) and parses again to the same value.
#![no_main]

use contactd_fri::wire::{CMD_LEN, CmdPacket, CmdRepr};
use libfuzzer_sys::fuzz_target;

/// `krl.fill` (spec §5): ignored on reception, zero on emission.
const KRL_FILL: std::ops::Range<usize> = 138..140;

fuzz_target!(|data: &[u8]| {
    if let Ok(p) = CmdPacket::new_checked(data) {
        let _ = (p.send_seq(), p.refl_seq(), p.cmd_flags(), p.add_tcp_ft());
    }
    let Ok(repr) = CmdRepr::parse(data) else {
        return;
    };
    let mut out = [0u8; CMD_LEN];
    repr.emit(&mut out);
    for (i, (&a, &b)) in data.iter().zip(out.iter()).enumerate() {
        if !KRL_FILL.contains(&i) {
            assert_eq!(a, b, "byte {i} changed by parse -> emit");
        }
    }
    let again = CmdRepr::parse(&out).expect("an emitted command parses");
    let mut out2 = [0u8; CMD_LEN];
    again.emit(&mut out2);
    assert_eq!(out, out2, "emit -> parse -> emit is not stable");
    let _ = repr.add_wrench();
    let _ = repr.cart_frame();
});
