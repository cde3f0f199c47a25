//! Golden datagrams built by hand at the spec's literal offsets (fri-protocol.md §4/§5),
//! independently of the encoder, plus one test per validation error.

use contactd_fri::wire::{
    CMD_DATAGRAM_ID, CMD_LEN, CmdPacket, CmdRepr, DecodeError, FriQuality, FriState,
    MSR_DATAGRAM_ID, MSR_LEN, MsrPacket, MsrRepr, RejectReason,
};

fn put_u16(b: &mut [u8], off: usize, v: u16) {
    b[off] = (v & 0xff) as u8;
    b[off + 1] = (v >> 8) as u8;
}
fn put_u32(b: &mut [u8], off: usize, v: u32) {
    for i in 0..4 {
        b[off + i] = (v >> (8 * i)) as u8;
    }
}
fn put_f32s(b: &mut [u8], off: usize, v: &[f32]) {
    for (i, x) in v.iter().enumerate() {
        put_u32(b, off + 4 * i, x.to_bits());
    }
}
/// `n` distinct values for field number `id`: id*100 + i + 0.25.
fn vals(id: u32, n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (id * 100) as f32 + i as f32 + 0.25)
        .collect()
}
fn arr<const N: usize>(id: u32) -> [f32; N] {
    vals(id, N).try_into().unwrap()
}

/// Hand-built measurement: every field distinct, at the literal offsets of §4.
fn golden_msr() -> [u8; 916] {
    let mut b = [0u8; 916];
    put_u16(&mut b, 0, 0xBEEF); // sendSeqCount
    put_u16(&mut b, 2, 0x1234); // reflSeqCount
    put_u16(&mut b, 4, 916); // packetSize
    put_u16(&mut b, 6, 0x2006); // datagramId
    put_f32s(&mut b, 8, &vals(1, 16)); // krl.realData
    for i in 0..16 {
        put_u32(&mut b, 72 + 4 * i, (-1000 - i as i32) as u32); // krl.intData
    }
    put_u16(&mut b, 136, 0xA5C3); // krl.boolData
    // 138..140 krl.fill stays 0
    put_f32s(&mut b, 140, &[12345.5]); // timestamp
    put_u16(&mut b, 144, 2); // state CMD
    put_u16(&mut b, 146, 2); // quality OK
    put_f32s(&mut b, 148, &[0.002]); // desiredMsrSampleTime
    put_f32s(&mut b, 152, &[0.004]); // desiredCmdSampleTime
    put_f32s(&mut b, 156, &[0.75]); // safetyLimits
    put_f32s(&mut b, 160, &[0.99]); // answerRate
    put_f32s(&mut b, 164, &[0.0003]); // latency
    put_f32s(&mut b, 168, &[0.00004]); // jitter
    put_f32s(&mut b, 172, &[0.01]); // missRate
    put_u32(&mut b, 176, 0xDEAD_0042); // missCounter
    put_u16(&mut b, 180, 0x7F); // power
    put_u16(&mut b, 182, 3); // control
    put_u16(&mut b, 184, 0x0102); // error
    put_u16(&mut b, 186, 0x0304); // warning
    put_f32s(&mut b, 188, &vals(2, 7)); // temperature
    put_f32s(&mut b, 216, &vals(3, 7)); // msrJntPos
    put_f32s(&mut b, 244, &vals(4, 12)); // msrCartPos
    put_f32s(&mut b, 292, &vals(5, 7)); // cmdJntPos
    put_f32s(&mut b, 320, &vals(6, 7)); // cmdJntPosFriOffset
    put_f32s(&mut b, 348, &vals(7, 12)); // cmdCartPos
    put_f32s(&mut b, 396, &vals(8, 12)); // cmdCartPosFriOffset
    put_f32s(&mut b, 444, &vals(9, 7)); // msrJntTrq
    put_f32s(&mut b, 472, &vals(10, 7)); // estExtJntTrq
    put_f32s(&mut b, 500, &vals(11, 6)); // estExtTcpFT
    put_f32s(&mut b, 524, &vals(12, 42)); // jacobian
    put_f32s(&mut b, 692, &vals(13, 49)); // massMatrix
    put_f32s(&mut b, 888, &vals(14, 7)); // gravity
    b
}

fn expected_msr() -> MsrRepr {
    let mut int = [0i32; 16];
    for (i, v) in int.iter_mut().enumerate() {
        *v = -1000 - i as i32;
    }
    MsrRepr {
        send_seq: 0xBEEF,
        refl_seq: 0x1234,
        krl: contactd_fri::wire::KrlData {
            real: arr(1),
            int,
            bools: 0xA5C3,
        },
        timestamp: 12345.5,
        state: FriState::Cmd,
        quality: FriQuality::Ok,
        desired_msr_sample_time: 0.002,
        desired_cmd_sample_time: 0.004,
        safety_limits: 0.75,
        stat: contactd_fri::wire::IntfStat {
            answer_rate: 0.99,
            latency: 0.0003,
            jitter: 0.00004,
            miss_rate: 0.01,
            miss_counter: 0xDEAD_0042,
        },
        power: 0x7F,
        control: 3,
        error: 0x0102,
        warning: 0x0304,
        temperature: arr(2),
        msr_jnt_pos: arr(3),
        msr_cart_pos: arr(4),
        cmd_jnt_pos: arr(5),
        cmd_jnt_pos_fri_offset: arr(6),
        cmd_cart_pos: arr(7),
        cmd_cart_pos_fri_offset: arr(8),
        msr_jnt_trq: arr(9),
        est_ext_jnt_trq: arr(10),
        est_ext_tcp_ft: arr(11),
        jacobian: arr(12),
        mass_matrix: arr(13),
        gravity: arr(14),
    }
}

/// Hand-built command at the literal offsets of §5.
fn golden_cmd() -> [u8; 376] {
    let mut b = [0u8; 376];
    put_u16(&mut b, 0, 0xFFFF);
    put_u16(&mut b, 2, 0x0001);
    put_u16(&mut b, 4, 376);
    put_u16(&mut b, 6, 0x1005);
    put_f32s(&mut b, 8, &vals(1, 16));
    for i in 0..16 {
        put_u32(&mut b, 72 + 4 * i, (7 * i as i32 - 50) as u32);
    }
    put_u16(&mut b, 136, 0x8001);
    put_u32(&mut b, 140, 0x3511); // cmdFlags
    put_f32s(&mut b, 144, &vals(2, 7)); // jntPos
    put_f32s(&mut b, 172, &vals(3, 12)); // cartPos
    put_f32s(&mut b, 220, &vals(4, 7)); // addJntTrq
    put_f32s(&mut b, 248, &vals(5, 6)); // addTcpFT
    put_f32s(&mut b, 272, &vals(6, 7)); // jntStiffness
    put_f32s(&mut b, 300, &vals(7, 7)); // jntDamping
    put_f32s(&mut b, 328, &vals(8, 6)); // cartStiffness
    put_f32s(&mut b, 352, &vals(9, 6)); // cartDamping
    b
}

fn expected_cmd() -> CmdRepr {
    let mut int = [0i32; 16];
    for (i, v) in int.iter_mut().enumerate() {
        *v = 7 * i as i32 - 50;
    }
    CmdRepr {
        send_seq: 0xFFFF,
        refl_seq: 1,
        krl: contactd_fri::wire::KrlData {
            real: arr(1),
            int,
            bools: 0x8001,
        },
        cmd_flags: 0x3511,
        jnt_pos: arr(2),
        cart_pos: arr(3),
        add_jnt_trq: arr(4),
        add_tcp_ft: arr(5),
        jnt_stiffness: arr(6),
        jnt_damping: arr(7),
        cart_stiffness: arr(8),
        cart_damping: arr(9),
    }
}

#[test]
fn golden_msr_parses_every_field() {
    let got = MsrRepr::parse(&golden_msr()).expect("valid golden datagram");
    // Field by field first, so a failure names the field.
    let want = expected_msr();
    assert_eq!(got.send_seq, want.send_seq);
    assert_eq!(got.refl_seq, want.refl_seq);
    assert_eq!(got.krl, want.krl);
    assert_eq!(got.timestamp, want.timestamp);
    assert_eq!(got.state, want.state);
    assert_eq!(got.quality, want.quality);
    assert_eq!(got.stat, want.stat);
    assert_eq!(got.temperature, want.temperature);
    assert_eq!(got.msr_jnt_pos, want.msr_jnt_pos);
    assert_eq!(got.msr_cart_pos, want.msr_cart_pos);
    assert_eq!(got.cmd_jnt_pos_fri_offset, want.cmd_jnt_pos_fri_offset);
    assert_eq!(got.cmd_cart_pos_fri_offset, want.cmd_cart_pos_fri_offset);
    assert_eq!(got.est_ext_tcp_ft, want.est_ext_tcp_ft);
    assert_eq!(got.jacobian, want.jacobian);
    assert_eq!(got.mass_matrix, want.mass_matrix);
    assert_eq!(got.gravity, want.gravity);
    assert_eq!(got, want);
}

#[test]
fn golden_msr_view_reads_raw_fields() {
    let b = golden_msr();
    let p = MsrPacket::new_checked(&b[..]).unwrap();
    assert_eq!(p.packet_size(), 916);
    assert_eq!(p.datagram_id(), MSR_DATAGRAM_ID);
    assert_eq!(p.krl_fill(), 0);
    assert_eq!(p.state_raw(), 2);
    assert_eq!(p.est_ext_tcp_ft(), arr::<6>(11));
    assert_eq!(p.gravity()[6], 1406.25);
}

#[test]
fn emit_msr_matches_hand_built_bytes() {
    let mut buf = [0xAAu8; MSR_LEN];
    expected_msr().emit(&mut buf);
    let want = golden_msr();
    for (i, (g, w)) in buf.iter().zip(want.iter()).enumerate() {
        assert_eq!(g, w, "byte {i} differs");
    }
}

#[test]
fn golden_cmd_parses_every_field() {
    assert_eq!(CmdRepr::parse(&golden_cmd()), Ok(expected_cmd()));
    let b = golden_cmd();
    let p = CmdPacket::new_checked(&b[..]).unwrap();
    assert_eq!(p.datagram_id(), CMD_DATAGRAM_ID);
    assert_eq!(p.cmd_flags(), 0x3511);
}

#[test]
fn emit_cmd_matches_hand_built_bytes() {
    let mut buf = [0xAAu8; CMD_LEN];
    expected_cmd().emit(&mut buf);
    let want = golden_cmd();
    for (i, (g, w)) in buf.iter().zip(want.iter()).enumerate() {
        assert_eq!(g, w, "byte {i} differs");
    }
}

#[test]
fn view_setters_write_at_spec_offsets() {
    let mut b = [0u8; MSR_LEN];
    let mut p = MsrPacket::new_checked(&mut b[..]).unwrap();
    p.set_est_ext_tcp_ft([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    p.set_quality_raw(0x0302);
    // Tx (wire element 5) sits at 520..524; 1.0f32 = 00 00 80 3F.
    assert_eq!(&b[520..524], &[0x00, 0x00, 0x80, 0x3F]);
    assert_eq!(&b[146..148], &[0x02, 0x03]);
    let mut c = [0u8; CMD_LEN];
    let mut p = CmdPacket::new_checked(&mut c[..]).unwrap();
    p.set_cart_damping([0.0, 0.0, 0.0, 0.0, 0.0, -2.0]);
    assert_eq!(&c[372..376], &(-2.0f32).to_le_bytes());
}

#[test]
fn natural_order_accessors() {
    let m = expected_msr();
    let w = m.wrench();
    // Wire [Fx Fy Fz Tz Ty Tx] = 1100.25.. : natural Tx is wire element 5.
    assert_eq!(w, [1100.25, 1101.25, 1102.25, 1105.25, 1104.25, 1103.25]);
    let j = m.jacobian();
    let jw = m.jacobian_wire();
    for c in 0..7 {
        assert_eq!(jw[(3, c)], m.jacobian[21 + c], "wire row 3 = RZ");
        assert_eq!(
            j[(3, c)],
            m.jacobian[35 + c],
            "natural row 3 = RX = wire row 5"
        );
        assert_eq!(
            j[(5, c)],
            m.jacobian[21 + c],
            "natural row 5 = RZ = wire row 3"
        );
        assert_eq!(j[(4, c)], jw[(4, c)]);
        assert_eq!(j[(0, c)], m.jacobian[c]);
    }
    let mm = m.mass_matrix();
    assert_eq!(mm[(1, 0)], m.mass_matrix[7], "row-major");
    let f = m.msr_cart_frame();
    assert_eq!(f[(0, 3)], m.msr_cart_pos[3]);
    assert_eq!(f[(2, 3)], m.msr_cart_pos[11]);
    assert_eq!(f[(1, 0)], m.msr_cart_pos[4]);
}

fn valid() -> [u8; MSR_LEN] {
    golden_msr()
}

#[test]
fn error_length_short_and_oversized() {
    let b = valid();
    let e = MsrRepr::parse(&b[..915]).unwrap_err();
    assert_eq!(
        e,
        DecodeError::Length {
            expected: 916,
            got: 915
        }
    );
    assert_eq!(e.kind(), RejectReason::TooShort);
    let mut big = [0u8; 1000];
    big[..916].copy_from_slice(&b);
    let e = MsrRepr::parse(&big).unwrap_err();
    assert_eq!(e.kind(), RejectReason::Oversized);
    assert_eq!(
        e.to_string(),
        "datagram is 1000 B long, expected exactly 916 B"
    );
    assert_eq!(
        CmdRepr::parse(&[]).unwrap_err().kind(),
        RejectReason::TooShort
    );
}

#[test]
fn error_datagram_id() {
    let mut b = valid();
    put_u16(&mut b, 6, 0x1005);
    let e = MsrRepr::parse(&b).unwrap_err();
    assert_eq!(
        e,
        DecodeError::DatagramId {
            offset: 6,
            expected: 0x2006,
            got: 0x1005
        }
    );
    assert!(e.to_string().contains("byte 6"), "{e}");
    let mut c = golden_cmd();
    put_u16(&mut c, 6, 0x2006);
    assert_eq!(
        CmdRepr::parse(&c).unwrap_err().kind(),
        RejectReason::DatagramId
    );
}

#[test]
fn error_packet_size() {
    let mut b = valid();
    put_u16(&mut b, 4, 915);
    let e = MsrRepr::parse(&b).unwrap_err();
    assert_eq!(
        e,
        DecodeError::PacketSize {
            offset: 4,
            expected: 916,
            got: 915
        }
    );
    assert_eq!(e.kind(), RejectReason::PacketSize);
}

#[test]
fn error_state() {
    let mut b = valid();
    put_u16(&mut b, 144, 3);
    let e = MsrRepr::parse(&b).unwrap_err();
    assert_eq!(
        e,
        DecodeError::State {
            offset: 144,
            value: 3
        }
    );
    assert_eq!(e.kind(), RejectReason::State);
    // -1 (INVALID, local only) arrives as 0xFFFF.
    put_u16(&mut b, 144, 0xFFFF);
    assert_eq!(MsrRepr::parse(&b).unwrap_err().kind(), RejectReason::State);
}

#[test]
fn error_quality() {
    let mut b = valid();
    put_u16(&mut b, 146, 4);
    let e = MsrRepr::parse(&b).unwrap_err();
    assert_eq!(
        e,
        DecodeError::Quality {
            offset: 146,
            value: 4
        }
    );
    assert_eq!(e.kind(), RejectReason::Quality);
}

#[test]
fn error_non_finite_names_field_offset_value() {
    let mut b = valid();
    // estExtTcpFT[4] (Ty) at 500 + 16.
    put_u32(&mut b, 516, f32::INFINITY.to_bits());
    let e = MsrRepr::parse(&b).unwrap_err();
    assert_eq!(
        e,
        DecodeError::NonFinite {
            field: "data.estExtTcpFT",
            index: 4,
            offset: 516,
            value: f32::INFINITY
        }
    );
    assert_eq!(
        e.to_string(),
        "data.estExtTcpFT[4] at byte 516 is inf (not finite)"
    );
    assert_eq!(e.kind(), RejectReason::NonFinite);
    // A NaN in the last float of the datagram (gravity[6] at 912).
    let mut b = valid();
    put_u32(&mut b, 912, 0x7fc0_0001);
    match MsrRepr::parse(&b).unwrap_err() {
        DecodeError::NonFinite {
            field,
            index,
            offset,
            value,
        } => {
            assert_eq!((field, index, offset), ("data.gravity", 6, 912));
            assert!(value.is_nan());
        }
        other => panic!("unexpected {other:?}"),
    }
    // Commands too: cmd.cartDamping[5] at 372.
    let mut c = golden_cmd();
    put_u32(&mut c, 372, f32::NEG_INFINITY.to_bits());
    assert_eq!(
        CmdRepr::parse(&c).unwrap_err(),
        DecodeError::NonFinite {
            field: "cmd.cartDamping",
            index: 5,
            offset: 372,
            value: f32::NEG_INFINITY
        }
    );
}

#[test]
fn integer_fields_are_not_float_checked() {
    // An int slot and missCounter with the bit pattern of NaN are valid integers.
    let mut b = valid();
    put_u32(&mut b, 72, 0x7fc0_0000);
    put_u32(&mut b, 176, 0x7f80_0000);
    assert!(MsrRepr::parse(&b).is_ok());
}

#[test]
fn reject_reason_names_are_unique() {
    let names: std::collections::BTreeSet<_> =
        RejectReason::ALL.iter().map(|r| r.as_str()).collect();
    assert_eq!(names.len(), RejectReason::ALL.len());
    for (i, r) in RejectReason::ALL.iter().enumerate() {
        assert_eq!(r.index(), i);
    }
}

#[test]
fn display_is_one_line() {
    let s = expected_msr().to_string();
    assert!(s.starts_with("msr seq=48879 refl=4660"), "{s}");
    assert!(s.contains("CMD/OK"), "{s}");
    assert!(!s.contains('\n'));
    let s = expected_cmd().to_string();
    assert!(s.starts_with("cmd seq=65535 refl=1 flags=0x3511"), "{s}");
}
