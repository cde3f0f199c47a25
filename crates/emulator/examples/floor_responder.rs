//! The floor: the least a correct FRI remote can do per cycle, to measure contactd against
//! (`scripts/bench_floor.sh`, `docs/benchmarks.md`). One blocking `recv_from`, the reply built
//! once up front and only patched (our counter, the reflected counter, the mirrored setpoint),
//! one `send_to`. No session, no threads, no timers, no allocation in the loop. It answers only
//! 916-byte datagrams with the measurement id and size from the first source that sent; it
//! does not check state, quality or floats, so it is a floor for a clean link (the benchmark
//! injects no faults), not a remote to put next to a robot.
//!
//! ```sh
//! cargo run --release -p contactd-emulator --example floor_responder -- 127.0.0.1:49938
//! ```

use std::net::{SocketAddr, UdpSocket};

use contactd_fri::wire::{CMD_LEN, CmdRepr, MSR_LEN};

// Offsets of docs/fri-protocol.md §4/§5.
const MSR_ID: usize = 6;
const MSR_SIZE: usize = 4;
const CMD_JNT_POS: usize = 292;
const CMD_JNT_OFFSET: usize = 320;
const CMD_CART_POS: usize = 348;
const CMD_CART_OFFSET: usize = 396;
const REPLY_JNT_POS: usize = 144;
const REPLY_CART_POS: usize = 172;

fn f32_at(b: &[u8], o: usize) -> f32 {
    f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

fn main() -> std::io::Result<()> {
    let listen: SocketAddr = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "127.0.0.1:49938".to_owned())
        .parse()
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{e}")))?;
    let socket = UdpSocket::bind(listen)?;
    eprintln!("floor_responder on {}", socket.local_addr()?);
    // The reply, built once: valid header, default gains, flags 0; per cycle only the counters
    // and the mirrored setpoint change.
    let mut reply = [0u8; CMD_LEN];
    CmdRepr::default().emit(&mut reply);
    let mut rx = [0u8; 2048];
    let mut own: u16 = 0;
    let mut peer: Option<SocketAddr> = None;
    loop {
        let (n, from) = socket.recv_from(&mut rx)?;
        // Only exact measurements from the one controller (the strict judge's rules).
        if n != MSR_LEN
            || u16::from_le_bytes([rx[MSR_ID], rx[MSR_ID + 1]]) != 0x2006
            || u16::from_le_bytes([rx[MSR_SIZE], rx[MSR_SIZE + 1]]) != MSR_LEN as u16
            || *peer.get_or_insert(from) != from
        {
            continue;
        }
        reply[0..2].copy_from_slice(&own.to_le_bytes());
        reply[2..4].copy_from_slice(&rx[0..2]);
        for j in 0..7 {
            let q = f32_at(&rx, CMD_JNT_POS + 4 * j) + f32_at(&rx, CMD_JNT_OFFSET + 4 * j);
            reply[REPLY_JNT_POS + 4 * j..REPLY_JNT_POS + 4 * j + 4]
                .copy_from_slice(&q.to_le_bytes());
        }
        for k in 0..12 {
            let x = f32_at(&rx, CMD_CART_POS + 4 * k) + f32_at(&rx, CMD_CART_OFFSET + 4 * k);
            reply[REPLY_CART_POS + 4 * k..REPLY_CART_POS + 4 * k + 4]
                .copy_from_slice(&x.to_le_bytes());
        }
        socket.send_to(&reply, from)?;
        own = own.wrapping_add(1);
    }
}
