//! A minimal answering remote built from `contactd-fri` (`FriSocket` + `Session`), for the
//! loopback tests, `examples/min_remote.rs`, `fri-emulator --self-test-remote` and the benchmark.
//! It answers every fresh measurement at once (reply first, bookkeeping after), mirrors the
//! setpoint, counts rejections by reason, and can play the Stanford handshake (set
//! `$FRI_FRM_INT[16]` to ask for `friStart`).

use core::time::Duration;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Instant;

use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::socket::{FriSocket, RECV_BUF_LEN, SocketOptions};
use contactd_fri::wire::{CMD_LEN, FriState, KrlData, MsrRepr, RejectReason};
use serde::{Deserialize, Serialize};

use crate::error::EmulatorError;

/// How the minimal remote behaves.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RemoteConfig {
    /// `cmdFlags` sent in every reply (set before CMD, never changed).
    pub cmd_flags: u32,
    /// Only accept measurements from these IPs (empty = all).
    pub allow: Vec<IpAddr>,
    /// Stanford handshake: write this into `$FRI_FRM_INT[16]` from the first reply on
    /// (10 = please `friStart`, 20 = please `friStop`).
    pub request: Option<i32>,
}

/// What the remote counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RemoteStats {
    /// Datagrams received from allowed sources.
    pub received: u64,
    /// Rejected by `MsrRepr::parse`, per reason (index = `RejectReason::index`).
    pub rejected: [u64; 7],
    /// Datagrams dropped by the IP allow-list.
    pub foreign_dropped: u64,
    /// Session: fresh measurements.
    pub accepted: u64,
    /// Session: gap events.
    pub gaps: u64,
    /// Session: counters missing in gaps.
    pub missing: u64,
    /// Session: duplicates.
    pub duplicates: u64,
    /// Session: late (reordered) measurements.
    pub reordered: u64,
    /// Session: restarts.
    pub restarts: u64,
    /// Session: CMD→MON transitions.
    pub fallbacks: u64,
    /// Replies sent.
    pub replies: u64,
    /// Measurements seen in CMD.
    pub in_cmd: u64,
    /// Last `$FRI_TO_INT` seen.
    pub last_to_int: [i32; 16],
}

impl RemoteStats {
    /// Rejections of one reason.
    pub fn rejected(&self, r: RejectReason) -> u64 {
        self.rejected[r.index()]
    }

    /// All rejections.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// A running minimal remote.
#[derive(Debug)]
pub struct RemoteHandle {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<RemoteStats>,
    local_addr: SocketAddr,
}

impl RemoteHandle {
    /// Where the remote listens (the emulator's target).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Stops the remote and returns its counters.
    ///
    /// # Errors
    /// The remote thread panicked.
    pub fn stop(self) -> Result<RemoteStats, EmulatorError> {
        self.stop.store(true, Ordering::Release);
        self.thread.join().map_err(|_| EmulatorError::Thread {
            name: "fri-min-remote",
            reason: "panicked".to_owned(),
        })
    }
}

/// Binds `bind` and answers on a thread named `fri-min-remote`.
///
/// # Errors
/// Bind or thread spawn failure.
pub fn spawn_min_remote(
    bind: SocketAddr,
    cfg: RemoteConfig,
) -> Result<RemoteHandle, EmulatorError> {
    let opts = SocketOptions {
        read_timeout: Some(Duration::from_millis(20)),
        // Deep on purpose (the kernel caps it at rmem_max): the tests compare counts exactly,
        // and a stalled thread on a loaded test machine must not lose datagrams in the kernel.
        recv_buffer_size: Some(1 << 20),
        allow: cfg.allow.iter().map(|ip| (*ip).into()).collect(),
        ..SocketOptions::default()
    };
    let socket = FriSocket::bind(bind, &opts).map_err(|source| EmulatorError::Socket {
        addr: bind,
        op: "bind (min remote)",
        source,
    })?;
    let local_addr = socket
        .local_addr()
        .map_err(|source| EmulatorError::Socket {
            addr: bind,
            op: "local_addr",
            source,
        })?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    let thread = std::thread::Builder::new()
        .name("fri-min-remote".to_owned())
        .spawn(move || serve(&socket, &cfg, &stop2))
        .map_err(|e| EmulatorError::Thread {
            name: "fri-min-remote",
            reason: e.to_string(),
        })?;
    Ok(RemoteHandle {
        stop,
        thread,
        local_addr,
    })
}

fn serve(socket: &FriSocket, cfg: &RemoteConfig, stop: &AtomicBool) -> RemoteStats {
    let mut krl = KrlData::default();
    if let Some(r) = cfg.request {
        krl.int[15] = r;
    }
    let mut session = Session::new(SessionConfig {
        cmd_flags: cfg.cmd_flags,
        krl_out: krl,
        ..SessionConfig::default()
    });
    let epoch = Instant::now();
    let mut stats = RemoteStats::default();
    let mut buf = [0u8; RECV_BUF_LEN];
    let mut reply = [0u8; CMD_LEN];
    while !stop.load(Ordering::Acquire) {
        match socket.recv(&mut buf) {
            Ok(Some((n, from))) => {
                stats.received += 1;
                let now = epoch.elapsed();
                match MsrRepr::parse(&buf[..n]) {
                    Ok(msr) => {
                        let _ = session.on_measurement(now, &msr);
                        // Reply first; everything else after.
                        if let Some(len) = session.poll_transmit(now, &mut reply)
                            && socket.send_to(&reply[..len], from).is_ok()
                        {
                            stats.replies += 1;
                        }
                        if msr.state == FriState::Cmd {
                            stats.in_cmd += 1;
                        }
                        stats.last_to_int = msr.krl.int;
                    }
                    Err(e) => stats.rejected[e.kind().index()] += 1,
                }
            }
            Ok(None) => session.on_timeout(epoch.elapsed()),
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
        while session.poll_event().is_some() {}
    }
    let c = session.counters();
    stats.accepted = c.accepted;
    stats.gaps = c.gaps;
    stats.missing = c.missing;
    stats.duplicates = c.duplicates;
    stats.reordered = c.reordered;
    stats.restarts = c.restarts;
    stats.fallbacks = c.fallbacks;
    stats.foreign_dropped = socket.foreign_dropped();
    stats
}
