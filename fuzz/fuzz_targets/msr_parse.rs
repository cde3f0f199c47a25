//! `MsrRepr::parse` on any bytes: never panics; what parses re-emits to the same bytes
//! (except `krl.fill`, which the parser ignores and `emit` zeroes) and parses again to the same
//! value. The zero-copy view's accessors never panic once `new_checked` succeeded.
#![no_main]

use contactd_fri::wire::{MSR_LEN, MsrPacket, MsrRepr};
use libfuzzer_sys::fuzz_target;

/// `krl.fill` (spec §4): ignored on reception, zero on emission.
const KRL_FILL: std::ops::Range<usize> = 138..140;

fuzz_target!(|data: &[u8]| {
    if let Ok(p) = MsrPacket::new_checked(data) {
        // Every accessor of a checked view is total.
        let _ = (
            p.send_seq(),
            p.refl_seq(),
            p.timestamp(),
            p.est_ext_tcp_ft(),
        );
        let _ = (
            p.jacobian(),
            p.mass_matrix(),
            p.state_raw(),
            p.quality_raw(),
        );
    }
    let Ok(repr) = MsrRepr::parse(data) else {
        return;
    };
    let mut out = [0u8; MSR_LEN];
    repr.emit(&mut out);
    assert_eq!(out.len(), data.len());
    for (i, (&a, &b)) in data.iter().zip(out.iter()).enumerate() {
        if !KRL_FILL.contains(&i) {
            assert_eq!(a, b, "byte {i} changed by parse -> emit");
        }
    }
    let again = MsrRepr::parse(&out).expect("an emitted measurement parses");
    let mut out2 = [0u8; MSR_LEN];
    again.emit(&mut out2);
    assert_eq!(out, out2, "emit -> parse -> emit is not stable");
    // Derived views are total on parsed values.
    let _ = repr.wrench();
    let _ = repr.msr_cart_isometry();
    let _ = repr.mass_matrix();
    let _ = repr.jacobian();
});
