//! The floor: the least a correct FRI remote can do per cycle, to measure contactd against
//! (`scripts/bench_floor.sh`, `docs/benchmarks.md`). One blocking `recv_from`, the reply built
//! once up front and only patched (our counter, the reflected counter, the mirrored setpoint),
//! one `send_to`. No session, no threads, no timers, no allocation in the loop. It answers only
//! 916-byte datagrams with the measurement id and size from the first source that sent; it
//! does not check state, quality or floats, so it is a floor for a clean link (the benchmark
//! injects no faults), not a remote to put next to a robot.
//!
//! Two additions, both for like-for-like comparisons and both outside the answer path:
//! - the time from `recv_from` returning to `send_to` returning is recorded per answer (two
//!   vDSO clock reads and a fixed-bounds histogram, no allocation) and printed as one JSON line
//!   on stdout when the controller has been silent for `--idle-exit-ms` after the first
//!   measurement: the same interval contactd reports as its reply latency;
//! - `--fanout ADDR,...` also sends one prebuilt 256-byte datagram (a binary SAMPLE's size) to
//!   each address after every answer: the least a daemon can do to hand every sample to N
//!   subscribers, to compare contactd's "8 subscribers" set-up with.
//!
//! ```sh
//! cargo run --release -p contactd-emulator --example floor_responder -- 127.0.0.1:49938
//! ```

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use clap::Parser;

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

/// Command line of the floor responder.
#[derive(Parser, Debug)]
struct Args {
    /// Address and port to answer on.
    #[arg(default_value = "127.0.0.1:49938")]
    listen: SocketAddr,
    /// Also send a 256-byte datagram to each of these addresses after every answer.
    #[arg(long, value_delimiter = ',')]
    fanout: Vec<SocketAddr>,
    /// Exit, printing the reply-time figures, after this much silence once a measurement came
    /// (0 = run until killed).
    #[arg(long, default_value_t = 0)]
    idle_exit_ms: u64,
}

fn main() -> std::io::Result<()> {
    let args = Args::parse();
    let socket = UdpSocket::bind(args.listen)?;
    eprintln!("floor_responder on {}", socket.local_addr()?);
    let idle = (args.idle_exit_ms > 0).then(|| Duration::from_millis(args.idle_exit_ms));
    socket.set_read_timeout(idle)?;
    // The reply, built once: valid header, default gains, flags 0; per cycle only the counters
    // and the mirrored setpoint change.
    let mut reply = [0u8; CMD_LEN];
    CmdRepr::default().emit(&mut reply);
    let sample = [0u8; 256];
    // Its own socket: an ICMP error from a subscriber that went away must not surface on the
    // FRI socket's next receive.
    let fan = UdpSocket::bind(SocketAddr::new(args.listen.ip(), 0))?;
    let mut rx = [0u8; 2048];
    let mut own: u16 = 0;
    let mut peer: Option<SocketAddr> = None;
    let mut reply_ns = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let mut answered = 0u64;
    loop {
        let (n, from) = match socket.recv_from(&mut rx) {
            Ok(r) => r,
            // Silence after the first measurement ends a benchmark run; before it, keep waiting.
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if peer.is_some() {
                    break;
                }
                continue;
            }
            Err(e) => return Err(e),
        };
        let received = Instant::now();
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
        reply_ns.saturating_record(received.elapsed().as_nanos() as u64);
        answered += 1;
        own = own.wrapping_add(1);
        for to in &args.fanout {
            // A subscriber that went away costs an ICMP error here, never the answer.
            let _ = fan.send_to(&sample, to);
        }
    }
    let q = |x: f64| reply_ns.value_at_quantile(x);
    println!(
        "{{\"answered\":{answered},\"fanout\":{},\"reply_ns\":{{\"p50\":{},\"p99\":{},\"p999\":{},\"max\":{}}}}}",
        args.fanout.len(),
        q(0.5),
        q(0.99),
        q(0.999),
        reply_ns.max()
    );
    Ok(())
}
