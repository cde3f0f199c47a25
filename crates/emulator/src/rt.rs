//! The real-time I/O layer around [`Krc`] and [`FaultInjector`]: one sender thread with
//! absolute-deadline scheduling, one receiver thread that time-stamps replies as they arrive.
//!
//! # Scheduling
//! The sender sleeps until `deadline − spin_us` (`thread::sleep`, an hrtimer on Linux), then
//! spins (`std::hint::spin_loop`) until the deadline, so wake-up latency and timer slack (50 µs
//! by default) do not delay the send, and the deadline grid `start + k·T/speed` never drifts.
//! A tick more than one interval late is skipped and counted (`overruns`). With
//! [`Schedule::NaiveSleep`] it does what a naive loop does instead (sleep one interval after each
//! send, no spin), which drifts; the benchmark measures both. No `unsafe`, no `libc`: the crate
//! forbids unsafe code and the sleep + spin scheme reaches the µs range without it.
//!
//! # Stopping
//! When `duration` ends or [`EmulatorHandle::stop`] is called, sending ends at once (like
//! pulling the cable, no `friClose`); `report.final_state` is the state at that moment. The
//! KRL program ending with the interface closed ends the run too. Unless stopped, the receiver
//! then waits up to 100 ms for the reply to the last measurement, so replies still in flight
//! are judged (late ones as late).
//!
//! # Measurements
//! * send jitter: `t_send − deadline` per measurement against the absolute grid (hdrhistogram,
//!   fixed bounds, no allocation while recording);
//! * RTT: the receiver thread stamps each reply at `recv` return; the sender hands it to
//!   [`Krc::on_reply`] with that stamp (through an `rtrb` ring, no lock).

use core::time::Duration;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Instant;

use contactd_fri::wire::MSR_LEN;
use contactd_recording::Run;

use crate::config::{EmulatorConfig, Schedule};
use crate::error::EmulatorError;
use crate::faults::FaultInjector;
use crate::krc::Krc;
use crate::report::{Percentiles, Report, ns_histogram};

/// Bytes of a reply kept for the judge; anything longer is a wrong size anyway.
const RX_KEEP: usize = 512;
const RX_RING: usize = 1024;
/// Receiver read timeout: how quickly it notices `stop`.
const RX_POLL: Duration = Duration::from_millis(20);
/// After the last send, how long replies to it are still waited for.
const LINGER: Duration = Duration::from_millis(100);

#[derive(Clone, Copy)]
struct RxItem {
    t: Duration,
    len: usize,
    bytes: [u8; RX_KEEP],
}

/// A configured emulator with its sockets bound, ready to run.
#[derive(Debug)]
pub struct Emulator {
    krc: Krc,
    faults: FaultInjector,
    socket: UdpSocket,
    foreign: Option<UdpSocket>,
}

/// A running emulator on its own thread.
#[derive(Debug)]
pub struct EmulatorHandle {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<Report, EmulatorError>>,
    local_addr: SocketAddr,
    foreign_addr: Option<SocketAddr>,
}

impl EmulatorHandle {
    /// The KRC's own address (the source of its measurements).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The foreign socket's address, if `faults.foreign > 0`.
    pub fn foreign_addr(&self) -> Option<SocketAddr> {
        self.foreign_addr
    }

    /// Asks the sender to stop after the current tick.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Release);
    }

    /// The emulator ended on its own (script done or duration over).
    pub fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }

    /// Waits for the end and returns the report.
    ///
    /// # Errors
    /// A socket error during the run, or the thread panicked.
    pub fn join(self) -> Result<Report, EmulatorError> {
        self.thread.join().map_err(|_| EmulatorError::Thread {
            name: "fri-emu-tx",
            reason: "panicked".to_owned(),
        })?
    }

    /// [`stop`](Self::stop) then [`join`](Self::join).
    ///
    /// # Errors
    /// As [`join`](Self::join).
    pub fn stop_and_join(self) -> Result<Report, EmulatorError> {
        self.stop();
        self.join()
    }
}

impl Emulator {
    /// Validates `cfg`, prepares `run` and binds the KRC socket (`cfg.bind`) and, if foreign
    /// datagrams are configured, the foreign socket (`cfg.faults.foreign_bind`).
    ///
    /// # Errors
    /// Invalid configuration, an unreplayable run, or a bind failure.
    pub fn new(cfg: EmulatorConfig, run: Run) -> Result<Emulator, EmulatorError> {
        let faults = FaultInjector::new(&cfg.faults);
        let bind = cfg.bind;
        let foreign_bind = (cfg.faults.foreign > 0.0).then_some(cfg.faults.foreign_bind);
        let krc = Krc::new(cfg, run)?;
        let socket = UdpSocket::bind(bind).map_err(|source| EmulatorError::Socket {
            addr: bind,
            op: "bind",
            source,
        })?;
        let foreign = match foreign_bind {
            Some(addr) => {
                let s = UdpSocket::bind(addr).map_err(|source| EmulatorError::Socket {
                    addr,
                    op: "bind (foreign; 127.0.0.2 needs Linux loopback)",
                    source,
                })?;
                s.set_nonblocking(true)
                    .map_err(|source| EmulatorError::Socket {
                        addr,
                        op: "set_nonblocking",
                        source,
                    })?;
                Some(s)
            }
            None => None,
        };
        Ok(Emulator {
            krc,
            faults,
            socket,
            foreign,
        })
    }

    /// The KRC's own address.
    ///
    /// # Errors
    /// The OS cannot tell (never on a bound socket in practice).
    pub fn local_addr(&self) -> Result<SocketAddr, EmulatorError> {
        let addr = self.krc.config().bind;
        self.socket
            .local_addr()
            .map_err(|source| EmulatorError::Socket {
                addr,
                op: "local_addr",
                source,
            })
    }

    /// Runs on the calling thread until the KRL program finishes or `duration` has passed.
    ///
    /// # Errors
    /// A socket error, or the receiver thread could not start.
    pub fn run_blocking(
        self,
        target: SocketAddr,
        duration: Duration,
    ) -> Result<Report, EmulatorError> {
        self.run_until(target, duration, &AtomicBool::new(false))
    }

    /// Runs on a new thread (`fri-emu-tx`); stop it with [`EmulatorHandle::stop`].
    ///
    /// # Errors
    /// The thread could not be spawned or the address could not be read.
    pub fn spawn(
        self,
        target: SocketAddr,
        duration: Duration,
    ) -> Result<EmulatorHandle, EmulatorError> {
        let local_addr = self.local_addr()?;
        let foreign_addr = self.foreign.as_ref().and_then(|s| s.local_addr().ok());
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("fri-emu-tx".to_owned())
            .spawn(move || self.run_until(target, duration, &stop2))
            .map_err(|e| EmulatorError::Thread {
                name: "fri-emu-tx",
                reason: e.to_string(),
            })?;
        Ok(EmulatorHandle {
            stop,
            thread,
            local_addr,
            foreign_addr,
        })
    }

    fn run_until(
        mut self,
        target: SocketAddr,
        duration: Duration,
        stop: &AtomicBool,
    ) -> Result<Report, EmulatorError> {
        let epoch = Instant::now();
        let rx_socket = self
            .socket
            .try_clone()
            .map_err(|source| EmulatorError::Socket {
                addr: target,
                op: "try_clone",
                source,
            })?;
        rx_socket
            .set_read_timeout(Some(RX_POLL))
            .map_err(|source| EmulatorError::Socket {
                addr: target,
                op: "set_read_timeout",
                source,
            })?;
        let fifo = self.krc.config().sched_fifo_priority;
        let privileges = contactd_realtime::Privileges::probe();
        let (mut producer, mut consumer) = rtrb::RingBuffer::<RxItem>::new(RX_RING);
        let rx_stop = Arc::new(AtomicBool::new(false));
        let rx_dropped = Arc::new(AtomicU64::new(0));
        let rx_thread = {
            let rx_stop = Arc::clone(&rx_stop);
            let rx_dropped = Arc::clone(&rx_dropped);
            std::thread::Builder::new()
                .name("fri-emu-rx".to_owned())
                .spawn(move || {
                    // Same priority as the sender, so reply stamps are not the noise either;
                    // a refusal is reported once, by the sender.
                    if let Some(p) = fifo {
                        let _ = contactd_realtime::set_fifo_current(p, &privileges);
                    }
                    let mut buf = [0u8; 2048];
                    while !rx_stop.load(Ordering::Acquire) {
                        // Timeouts (WouldBlock/TimedOut) just let us check `stop`; other
                        // errors (e.g. ICMP port unreachable) are transient on UDP.
                        if let Ok((len, _from)) = rx_socket.recv_from(&mut buf) {
                            let t = epoch.elapsed();
                            let mut item = RxItem {
                                t,
                                len,
                                bytes: [0u8; RX_KEEP],
                            };
                            let keep = len.min(RX_KEEP);
                            item.bytes[..keep].copy_from_slice(&buf[..keep]);
                            if producer.push(item).is_err() {
                                rx_dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                })
                .map_err(|e| EmulatorError::Thread {
                    name: "fri-emu-rx",
                    reason: e.to_string(),
                })?
        };

        let fifo_refused =
            fifo.and_then(|p| contactd_realtime::set_fifo_current(p, &privileges).err());
        let naive = self.krc.config().schedule == Schedule::NaiveSleep;
        let spin = if naive {
            Duration::ZERO
        } else {
            Duration::from_micros(u64::from(self.krc.config().spin_us))
        };
        let interval = self.krc.config().send_interval();
        let end = duration;
        let mut buf = [0u8; MSR_LEN];
        let mut jitter = ns_histogram();
        let mut intervals = ns_histogram();
        let mut first_send: Option<Duration> = None;
        let mut last_send: Option<Duration> = None;
        let mut ticks_since_first: u64 = 0;
        let mut send_errors = 0u64;
        let mut foreign_answered = 0u64;
        let mut foreign_buf = [0u8; 2048];

        let drain =
            |krc: &mut Krc, faults: &mut FaultInjector, consumer: &mut rtrb::Consumer<RxItem>| {
                while let Ok(item) = consumer.pop() {
                    if faults.accept_reply() {
                        let keep = item.len.min(RX_KEEP);
                        krc.on_reply(item.t, &item.bytes[..keep]);
                    }
                    while krc.poll_event().is_some() {}
                }
            };

        loop {
            let now = epoch.elapsed();
            if stop.load(Ordering::Acquire) || now >= end {
                break;
            }
            let krc_due = self.krc.poll_timeout();
            let fault_due = self.faults.poll_timeout();
            let due = match (krc_due, fault_due) {
                (None, None) => break,
                (Some(a), Some(b)) => a.min(b),
                (Some(a), None) | (None, Some(a)) => a,
            };
            let due = due.min(end);
            // Sleep most of the way, then spin; replies keep their receive stamps meanwhile.
            let now = epoch.elapsed();
            if due > now + spin {
                std::thread::sleep((due - spin - now).min(Duration::from_millis(50)));
                drain(&mut self.krc, &mut self.faults, &mut consumer);
                continue;
            }
            while epoch.elapsed() < due {
                std::hint::spin_loop();
            }
            drain(&mut self.krc, &mut self.faults, &mut consumer);
            let now = epoch.elapsed();
            if let Some(deadline) = krc_due
                && deadline <= now
            {
                let sent = self.krc.poll_transmit(now, &mut buf);
                if sent.is_some() {
                    let fate = self.faults.submit(now, &buf);
                    self.krc.note_fate(fate);
                    let t0 = *first_send.get_or_insert(now);
                    if let Some(prev) = last_send {
                        intervals.saturating_record(nanos(now - prev));
                        ticks_since_first += 1;
                    }
                    last_send = Some(now);
                    // Against the ideal grid from the first send: flat for absolute deadlines,
                    // growing for the naive loop (its drift).
                    let ideal = if naive {
                        t0 + interval.mul_f64(ticks_since_first as f64)
                    } else {
                        deadline
                    };
                    jitter.saturating_record(nanos(now.saturating_sub(ideal)).max(1));
                }
            }
            let now = epoch.elapsed();
            while let Some(d) = self.faults.poll_delivery(now) {
                let sock = match (&self.foreign, d.foreign) {
                    (Some(f), true) => f,
                    _ => &self.socket,
                };
                if sock.send_to(d.payload(), target).is_err() {
                    send_errors += 1;
                }
            }
            if let Some(f) = &self.foreign {
                while let Ok((n, _from)) = f.recv_from(&mut foreign_buf) {
                    foreign_answered += 1;
                    self.krc
                        .on_foreign_reply(epoch.elapsed(), &foreign_buf[..n]);
                }
            }
        }
        // A run that ended by itself (script done, or `duration`) still takes the replies in
        // flight, so that a remote which answered everything is credited with everything even
        // when the last answer is a few ms late on a loaded machine. `stop` means stop now.
        let linger_until = epoch.elapsed() + LINGER;
        while !stop.load(Ordering::Acquire)
            && self.krc.reply_outstanding()
            && epoch.elapsed() < linger_until
        {
            std::thread::sleep(Duration::from_micros(200));
            drain(&mut self.krc, &mut self.faults, &mut consumer);
        }
        rx_stop.store(true, Ordering::Release);
        let _ = rx_thread.join();
        drain(&mut self.krc, &mut self.faults, &mut consumer);
        if let Some(f) = &self.foreign {
            while let Ok((n, _from)) = f.recv_from(&mut foreign_buf) {
                foreign_answered += 1;
                self.krc
                    .on_foreign_reply(epoch.elapsed(), &foreign_buf[..n]);
            }
        }
        // The last measurement is judged now, after the final wait: without this it was never
        // judged while its reply counted (74 answered of 99 judged instead of 74 of 100).
        self.krc.finish();
        // `run_blocking` runs on the caller's thread: give it back as it was.
        if fifo.is_some() && fifo_refused.is_none() {
            let _ = contactd_realtime::set_other_current();
        }

        let mut report = self.krc.report();
        report.send_jitter_us = Percentiles::from_ns(&jitter);
        report.send_interval_us = Percentiles::from_ns(&intervals);
        report.faults = *self.faults.counts();
        report.foreign_answered = foreign_answered;
        report.sched_fifo_requested = fifo;
        report.sched_fifo_refused = fifo_refused;
        report.send_errors = send_errors;
        report.rx_dropped = rx_dropped.load(Ordering::Relaxed);
        if let (Some(a), Some(b)) = (first_send, last_send)
            && b > a
        {
            report.achieved_rate_hz = ticks_since_first as f64 / (b - a).as_secs_f64();
        }
        Ok(report)
    }
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}
