//! One FRI cycle without the socket: parse the 916-byte measurement, step the session, emit the
//! 376-byte reply, drain events. Side by side: a naive peer decoder/encoder of the kind many
//! drivers use (each array into its own heap `Vec<f32>`, reply built into a fresh `Vec<u8>`).

use std::hint::black_box;
use std::time::Duration;

use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::wire::{CMD_LEN, CmdRepr, MSR_LEN, MsrRepr};
use criterion::{Criterion, criterion_group, criterion_main};

fn sample_msr(seq: u16) -> [u8; MSR_LEN] {
    let mut m = MsrRepr {
        send_seq: seq,
        ..MsrRepr::default()
    };
    for (i, v) in m.jacobian.iter_mut().enumerate() {
        *v = i as f32 * 0.01;
    }
    m.set_wrench([1.0, -2.0, 3.5, 0.1, 0.2, 0.3]);
    m.cmd_jnt_pos = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
    let mut b = [0u8; MSR_LEN];
    m.emit(&mut b);
    b
}

/// The naive peer: field by field with `from_le_bytes`, every array a `Vec<f32>`.
mod naive {
    pub(crate) struct Msr {
        pub(crate) send_seq: u16,
        pub(crate) state: u16,
        pub(crate) power: u16,
        pub(crate) krl_real: Vec<f32>,
        pub(crate) krl_int: Vec<i32>,
        pub(crate) scalars: Vec<f32>,
        pub(crate) temperature: Vec<f32>,
        pub(crate) msr_jnt_pos: Vec<f32>,
        pub(crate) msr_cart_pos: Vec<f32>,
        pub(crate) cmd_jnt_pos: Vec<f32>,
        pub(crate) cmd_jnt_pos_fri_offset: Vec<f32>,
        pub(crate) cmd_cart_pos: Vec<f32>,
        pub(crate) cmd_cart_pos_fri_offset: Vec<f32>,
        pub(crate) msr_jnt_trq: Vec<f32>,
        pub(crate) est_ext_jnt_trq: Vec<f32>,
        pub(crate) est_ext_tcp_ft: Vec<f32>,
        pub(crate) jacobian: Vec<f32>,
        pub(crate) mass_matrix: Vec<f32>,
        pub(crate) gravity: Vec<f32>,
    }

    fn f32s(b: &[u8], off: usize, n: usize) -> Vec<f32> {
        let mut v = Vec::new();
        for i in 0..n {
            let o = off + 4 * i;
            v.push(f32::from_le_bytes(b[o..o + 4].try_into().unwrap()));
        }
        v
    }

    fn u16_at(b: &[u8], off: usize) -> u16 {
        u16::from_le_bytes(b[off..off + 2].try_into().unwrap())
    }

    pub(crate) fn decode(b: &[u8]) -> Option<Msr> {
        if b.len() != 916 || u16_at(b, 6) != 0x2006 {
            return None;
        }
        Some(Msr {
            send_seq: u16_at(b, 0),
            state: u16_at(b, 144),
            power: u16_at(b, 180),
            krl_real: f32s(b, 8, 16),
            krl_int: (0..16)
                .map(|i| i32::from_le_bytes(b[72 + 4 * i..76 + 4 * i].try_into().unwrap()))
                .collect(),
            scalars: f32s(b, 148, 7),
            temperature: f32s(b, 188, 7),
            msr_jnt_pos: f32s(b, 216, 7),
            msr_cart_pos: f32s(b, 244, 12),
            cmd_jnt_pos: f32s(b, 292, 7),
            cmd_jnt_pos_fri_offset: f32s(b, 320, 7),
            cmd_cart_pos: f32s(b, 348, 12),
            cmd_cart_pos_fri_offset: f32s(b, 396, 12),
            msr_jnt_trq: f32s(b, 444, 7),
            est_ext_jnt_trq: f32s(b, 472, 7),
            est_ext_tcp_ft: f32s(b, 500, 6),
            jacobian: f32s(b, 524, 42),
            mass_matrix: f32s(b, 692, 49),
            gravity: f32s(b, 888, 7),
        })
    }

    /// Reply: mirror joint and Cartesian setpoints, reflect the counter, into a fresh Vec.
    pub(crate) fn reply(m: &Msr, own_seq: u16) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&own_seq.to_le_bytes());
        out.extend_from_slice(&m.send_seq.to_le_bytes());
        out.extend_from_slice(&376u16.to_le_bytes());
        out.extend_from_slice(&0x1005u16.to_le_bytes());
        out.resize(140, 0); // KRL block
        out.extend_from_slice(&0u32.to_le_bytes());
        let q: Vec<f32> = m
            .cmd_jnt_pos
            .iter()
            .zip(&m.cmd_jnt_pos_fri_offset)
            .map(|(a, b)| a + b)
            .collect();
        for v in &q {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let x: Vec<f32> = m
            .cmd_cart_pos
            .iter()
            .zip(&m.cmd_cart_pos_fri_offset)
            .map(|(a, b)| a + b)
            .collect();
        for v in &x {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in [0.0f32; 13].iter().chain(&[1000.0; 7]).chain(&[0.7; 7]) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in [2000.0f32, 2000.0, 2000.0, 200.0, 200.0, 200.0]
            .iter()
            .chain(&[0.7; 6])
        {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }
}

fn bench(c: &mut Criterion) {
    // A ring of 64 consecutive datagrams so the session sees advancing counters.
    let datagrams: Vec<[u8; MSR_LEN]> = (0..64u16).map(sample_msr).collect();
    assert_eq!(
        naive::reply(&naive::decode(&datagrams[0]).unwrap(), 0).len(),
        CMD_LEN
    );

    let mut g = c.benchmark_group("fri");
    g.bench_function("parse", |b| {
        let d = &datagrams[0];
        b.iter(|| MsrRepr::parse(black_box(&d[..])).unwrap());
    });
    g.bench_function("emit_cmd", |b| {
        let cmd = CmdRepr::default();
        let mut out = [0u8; CMD_LEN];
        b.iter(|| {
            black_box(&cmd).emit(&mut out);
            black_box(&out);
        });
    });
    g.bench_function("cycle_contactd", |b| {
        let mut session = Session::new(SessionConfig::default());
        let mut out = [0u8; CMD_LEN];
        let mut i = 0usize;
        let mut now = Duration::ZERO;
        b.iter(|| {
            let d = &datagrams[i % 64];
            i += 1;
            now += Duration::from_millis(1);
            let msr = MsrRepr::parse(black_box(&d[..])).unwrap();
            let accepted = session.on_measurement(now, &msr);
            let n = session.poll_transmit(now, &mut out);
            while let Some(e) = session.poll_event() {
                let _ = black_box(e);
            }
            let _ = black_box((accepted, n, &out));
        });
    });
    g.bench_function("cycle_naive_peer", |b| {
        let mut own = 0u16;
        b.iter(|| {
            let m = naive::decode(black_box(&datagrams[0][..])).unwrap();
            let mirrored = m.state == 1 || m.power == 0;
            let out = naive::reply(&m, own);
            own = own.wrapping_add(1);
            black_box((mirrored, out, m.est_ext_tcp_ft, m.krl_real, m.krl_int));
            black_box((m.scalars, m.temperature, m.msr_jnt_pos, m.msr_cart_pos));
            black_box((m.msr_jnt_trq, m.est_ext_jnt_trq, m.jacobian));
            black_box((m.mass_matrix, m.gravity));
        });
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
