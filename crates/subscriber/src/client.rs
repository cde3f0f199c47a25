//! Blocking client of the subscriber protocol (used by `contactd watch`, `contactd demo` and
//! the tests).
//!
//! Contracts:
//! - [`Subscriber::connect`] returns only once the lease is confirmed: SUBSCRIBE → ACK, then
//!   RENEW (confirm) → ACK, each retried on timeout. Samples flow from then on.
//! - A background thread (`contactd-sub-renew`) renews every lease/3, so a consumer that is
//!   slow to call [`Subscriber::recv`] keeps its lease.
//! - If the daemon forgets the lease (expired, restarted), the next [`Subscriber::recv`] sees
//!   the NAK, subscribes again and reports [`Message::Resubscribed`].
//! - The socket is connected to the daemon's address, so datagrams from anyone else are
//!   dropped by the kernel. On a multi-homed daemon host, point clients at the address the
//!   daemon listens on (replies come from it).
//! - Dropping a [`Subscriber`] sends UNSUBSCRIBE without waiting; [`Subscriber::close`] waits
//!   for the ACK.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use crate::clock;
use crate::health::HealthRepr;
use crate::protocol::{
    self, AckRepr, Encoding, Kind, NakReason, NakRepr, Packet, ParseError, Request, RequestBody,
    SampleRepr, SubscribeRepr, subscribe_options,
};

/// Biggest datagram the client reads.
const MAX_DATAGRAM: usize = 65_507;
/// Size of the first STATUS request (grown on a `reply_too_large` NAK).
const STATUS_FIRST_LEN: usize = 8192;

/// Errors of the client.
#[derive(Debug)]
pub enum ClientError {
    /// A socket operation failed (e.g. "connection refused": nothing listens there).
    Io {
        /// The step.
        what: &'static str,
        /// The daemon address.
        daemon: SocketAddr,
        /// The OS error.
        source: io::Error,
    },
    /// No answer after all attempts.
    Timeout {
        /// The request.
        what: &'static str,
        /// The daemon address.
        daemon: SocketAddr,
        /// Attempts made.
        attempts: u32,
    },
    /// The daemon refused the request.
    Refused {
        /// The request.
        what: &'static str,
        /// The daemon address.
        daemon: SocketAddr,
        /// NAK reason.
        reason: NakReason,
        /// NAK detail.
        detail: u32,
    },
    /// The answer could not be understood.
    Protocol {
        /// The daemon address.
        daemon: SocketAddr,
        /// What was wrong.
        error: ParseError,
    },
    /// The status text is not JSON.
    StatusJson {
        /// The daemon address.
        daemon: SocketAddr,
        /// The JSON error.
        error: serde_json::Error,
    },
}

impl std::fmt::Display for ClientError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClientError::Io {
                what,
                daemon,
                source,
            } => write!(f, "subscriber: {what} ({daemon}): {source}"),
            ClientError::Timeout {
                what,
                daemon,
                attempts,
            } => write!(
                f,
                "subscriber: no answer from {daemon} to {what} after {attempts} attempts"
            ),
            ClientError::Refused {
                what,
                daemon,
                reason,
                detail,
            } => write!(
                f,
                "subscriber: {daemon} refused {what}: {reason} (detail {detail})"
            ),
            ClientError::Protocol { daemon, error } => {
                write!(f, "subscriber: bad answer from {daemon}: {error}")
            }
            ClientError::StatusJson { daemon, error } => {
                write!(f, "subscriber: status from {daemon} is not JSON: {error}")
            }
        }
    }
}

// The message of every variant already includes its cause, so `source` stays `None`: an error
// chain printer (`{:#}`) would otherwise say the same thing twice.
impl std::error::Error for ClientError {}

/// Options of [`Subscriber::connect`].
#[derive(Clone, Debug)]
pub struct SubscribeOptions {
    /// Requested encoding (`None` = the daemon's default).
    pub encoding: Option<Encoding>,
    /// Every Nth sample (0 = the daemon's default).
    pub decimation: u16,
    /// Requested lease (`None` = the daemon's default; the daemon clamps it).
    pub lease: Option<Duration>,
    /// Local address to bind (default: any address, ephemeral port, daemon's family).
    pub bind: Option<SocketAddr>,
    /// Wait for each ACK.
    pub reply_timeout: Duration,
    /// Attempts per request.
    pub attempts: u32,
    /// Renew in a background thread (turn off only to test lease expiry).
    pub auto_renew: bool,
    /// Also receive the daemon's link-health records ([`Message::Health`]; SUBSCRIBE option
    /// `health`). A daemon that predates them sends none.
    pub health: bool,
}

impl Default for SubscribeOptions {
    fn default() -> Self {
        SubscribeOptions {
            encoding: Some(Encoding::Binary),
            decimation: 1,
            lease: None,
            bind: None,
            reply_timeout: Duration::from_millis(300),
            attempts: 5,
            auto_renew: true,
            health: false,
        }
    }
}

/// What [`Subscriber::recv`] yields.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
// Samples are the common case; boxing them would allocate per sample.
#[allow(clippy::large_enum_variant)]
pub enum Message {
    /// One sample (from either encoding).
    Sample(SampleRepr),
    /// A link-health record (only with [`SubscribeOptions::health`]).
    Health(HealthRepr),
    /// The daemon had forgotten the lease; a new one was taken (samples may have been missed).
    Resubscribed {
        /// The new lease id.
        lease_id: u64,
    },
}

/// The grant of the current lease.
#[derive(Debug, Default)]
struct LeaseState {
    id: AtomicU64,
    lease_ms: AtomicU64,
    request_id: AtomicU32,
}

impl LeaseState {
    fn next_request_id(&self) -> u32 {
        self.request_id.fetch_add(1, Relaxed).wrapping_add(1)
    }
}

/// A live subscription.
#[derive(Debug)]
pub struct Subscriber {
    sock: Arc<UdpSocket>,
    daemon: SocketAddr,
    opts: SubscribeOptions,
    state: Arc<LeaseState>,
    phases: Vec<String>,
    encoding: Encoding,
    decimation: u16,
    renewer: Option<(mpsc::Sender<()>, JoinHandle<()>)>,
    buf: Vec<u8>,
    last_len: usize,
    malformed: u64,
    closed: bool,
}

fn io_err(what: &'static str, daemon: SocketAddr) -> impl FnOnce(io::Error) -> ClientError {
    move |source| ClientError::Io {
        what,
        daemon,
        source,
    }
}

/// What a failed `recv` means for a wait with a deadline.
#[derive(Debug, PartialEq)]
enum RecvFailure {
    /// The timeout passed.
    Timeout,
    /// A signal cut the wait short (e.g. `Ctrl-Z` then `fg`, or a debugger): wait again for the
    /// time that is left. `SO_RCVTIMEO` waits are not restarted by the kernel.
    Interrupted,
    /// A real error.
    Fatal,
}

fn recv_failure(e: &io::Error) -> RecvFailure {
    match e.kind() {
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => RecvFailure::Timeout,
        io::ErrorKind::Interrupted => RecvFailure::Interrupted,
        _ => RecvFailure::Fatal,
    }
}

fn bind_for(daemon: SocketAddr, bind: Option<SocketAddr>) -> Result<UdpSocket, ClientError> {
    let local = bind.unwrap_or(if daemon.is_ipv4() {
        SocketAddr::from(([0, 0, 0, 0], 0))
    } else {
        SocketAddr::from(([0u16; 8], 0))
    });
    let s = UdpSocket::bind(local).map_err(io_err("bind", daemon))?;
    s.connect(daemon).map_err(io_err("connect", daemon))?;
    Ok(s)
}

fn send_request(
    sock: &UdpSocket,
    daemon: SocketAddr,
    req: &Request,
    pad_to: usize,
    scratch: &mut Vec<u8>,
) -> Result<(), ClientError> {
    scratch.resize(req.padded_len().max(pad_to), 0);
    let n = req
        .emit(scratch, pad_to)
        .map_err(|_| ClientError::Timeout {
            what: "emit",
            daemon,
            attempts: 0,
        })?;
    sock.send(&scratch[..n]).map_err(io_err("send", daemon))?;
    Ok(())
}

/// The answer to one request.
enum Answer {
    Ack(AckRepr<'static>),
    Status(String),
}

/// How long to wait for each reply, and how often to try.
#[derive(Clone, Copy)]
struct Retry {
    timeout: Duration,
    attempts: u32,
}

/// Sends `req` and waits for the reply with its request id, retrying on timeout.
/// Other datagrams (samples, stale replies) are skipped.
fn exchange(
    sock: &UdpSocket,
    daemon: SocketAddr,
    (req, pad_to, what): (&Request, usize, &'static str),
    Retry { timeout, attempts }: Retry,
    buf: &mut [u8],
) -> Result<Answer, ClientError> {
    let mut scratch = Vec::new();
    for _ in 0..attempts.max(1) {
        send_request(sock, daemon, req, pad_to, &mut scratch)?;
        let deadline = clock::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(clock::now());
            if left.is_zero() {
                break;
            }
            sock.set_read_timeout(Some(left))
                .map_err(io_err("set_read_timeout", daemon))?;
            let n = match sock.recv(buf) {
                Ok(n) => n,
                Err(e) => match recv_failure(&e) {
                    RecvFailure::Timeout => break,
                    RecvFailure::Interrupted => continue,
                    RecvFailure::Fatal => return Err(io_err("recv", daemon)(e)),
                },
            };
            let d = &buf[..n];
            let Ok(pkt) = Packet::new_checked(d) else {
                continue;
            };
            if pkt.request_id() != Some(req.request_id) {
                continue;
            }
            match pkt.kind() {
                Kind::Ack => {
                    return AckRepr::parse(d)
                        .map(Answer::Ack)
                        .map_err(|error| ClientError::Protocol { daemon, error });
                }
                Kind::Nak => {
                    let nak = NakRepr::parse(d)
                        .map_err(|error| ClientError::Protocol { daemon, error })?;
                    return Err(ClientError::Refused {
                        what,
                        daemon,
                        reason: nak.reason,
                        detail: nak.detail,
                    });
                }
                Kind::StatusReply => {
                    let (_, text) = protocol::parse_status_reply(d)
                        .map_err(|error| ClientError::Protocol { daemon, error })?;
                    return Ok(Answer::Status(text.to_owned()));
                }
                _ => continue,
            }
        }
    }
    Err(ClientError::Timeout {
        what,
        daemon,
        attempts: attempts.max(1),
    })
}

impl Subscriber {
    /// Subscribes to the daemon at `daemon` and confirms the lease.
    ///
    /// # Errors
    /// [`ClientError::Refused`] (not allowed, full, bad value), [`ClientError::Timeout`] when
    /// nothing answers, [`ClientError::Io`] for socket errors (e.g. connection refused).
    pub fn connect(daemon: SocketAddr, opts: SubscribeOptions) -> Result<Subscriber, ClientError> {
        let sock = Arc::new(bind_for(daemon, opts.bind)?);
        let mut s = Subscriber {
            sock,
            daemon,
            opts,
            state: Arc::new(LeaseState::default()),
            phases: Vec::new(),
            encoding: Encoding::Binary,
            decimation: 1,
            renewer: None,
            buf: vec![0u8; MAX_DATAGRAM],
            last_len: 0,
            malformed: 0,
            closed: false,
        };
        s.handshake()?;
        if s.opts.auto_renew {
            s.start_renewer()?;
        }
        Ok(s)
    }

    fn handshake(&mut self) -> Result<(), ClientError> {
        let lease_ms = self.opts.lease.map_or(0, |d| {
            u32::try_from(d.as_millis()).unwrap_or(u32::MAX).max(1)
        });
        let req = Request {
            request_id: self.state.next_request_id(),
            body: RequestBody::Subscribe(SubscribeRepr {
                encoding: self.opts.encoding,
                filter: 0,
                decimation: self.opts.decimation,
                lease_ms,
                options: if self.opts.health {
                    subscribe_options::HEALTH
                } else {
                    0
                },
            }),
        };
        let Answer::Ack(ack) = self.exchange(&req, 0, "SUBSCRIBE")? else {
            return Err(self.unexpected());
        };
        self.phases = ack.phases.to_vec();
        self.encoding = ack.encoding;
        self.decimation = ack.decimation;
        self.state.id.store(ack.lease_id, Relaxed);
        self.state.lease_ms.store(u64::from(ack.lease_ms), Relaxed);
        // Confirm: proves we receive the daemon's replies; samples start after this.
        let confirm = Request {
            request_id: self.state.next_request_id(),
            body: RequestBody::Renew {
                lease_id: ack.lease_id,
            },
        };
        self.exchange(&confirm, 0, "RENEW (confirm)")?;
        Ok(())
    }

    fn unexpected(&self) -> ClientError {
        ClientError::Protocol {
            daemon: self.daemon,
            error: ParseError::Kind {
                got: Kind::StatusReply.into(),
                expected: "ACK",
            },
        }
    }

    fn exchange(
        &mut self,
        req: &Request,
        pad_to: usize,
        what: &'static str,
    ) -> Result<Answer, ClientError> {
        let retry = Retry {
            timeout: self.opts.reply_timeout,
            attempts: self.opts.attempts,
        };
        exchange(
            &self.sock,
            self.daemon,
            (req, pad_to, what),
            retry,
            &mut self.buf,
        )
    }

    // The one thread this crate starts: the lease renewer, in the subscriber's own process
    // (scripts/tidy.py lists it as the exception below the daemon).
    #[allow(clippy::disallowed_methods)]
    fn start_renewer(&mut self) -> Result<(), ClientError> {
        let (tx, rx) = mpsc::channel::<()>();
        let sock = self.sock.clone();
        let state = self.state.clone();
        let daemon = self.daemon;
        let t = std::thread::Builder::new()
            .name("contactd-sub-renew".into())
            .spawn(move || {
                let mut scratch = Vec::new();
                loop {
                    let lease = Duration::from_millis(state.lease_ms.load(Relaxed).max(30));
                    match rx.recv_timeout(lease / 3) {
                        Err(mpsc::RecvTimeoutError::Timeout) => {}
                        // Stop requested or the subscriber is gone.
                        _ => break,
                    }
                    let req = Request {
                        request_id: state.next_request_id(),
                        body: RequestBody::Renew {
                            lease_id: state.id.load(Relaxed),
                        },
                    };
                    // A failed send (daemon down) is retried at the next period; the reader
                    // sees the error or the NAK and acts on it.
                    let _ = send_request(&sock, daemon, &req, 0, &mut scratch);
                }
            })
            .map_err(io_err("spawn renew thread", self.daemon))?;
        self.renewer = Some((tx, t));
        Ok(())
    }

    fn stop_renewer(&mut self) {
        if let Some((tx, t)) = self.renewer.take() {
            drop(tx);
            let _ = t.join();
        }
    }

    /// Sends one RENEW now (the background thread does this on its own; useful with
    /// `auto_renew: false`).
    ///
    /// # Errors
    /// [`ClientError::Io`] if the send fails.
    pub fn renew_now(&self) -> Result<(), ClientError> {
        let req = Request {
            request_id: self.state.next_request_id(),
            body: RequestBody::Renew {
                lease_id: self.lease_id(),
            },
        };
        send_request(&self.sock, self.daemon, &req, 0, &mut Vec::new())
    }

    /// Waits up to `timeout` for the next sample (or health record, when asked for). `Ok(None)` = nothing arrived in time.
    /// Renewal ACKs are consumed silently; undecodable datagrams are counted
    /// ([`Subscriber::malformed`]) and skipped.
    ///
    /// # Errors
    /// [`ClientError::Io`] for socket errors (e.g. the daemon's port is closed), or the
    /// error of a failed re-subscription.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, ClientError> {
        let deadline = clock::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(clock::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.sock
                .set_read_timeout(Some(left))
                .map_err(io_err("set_read_timeout", self.daemon))?;
            let n = match self.sock.recv(&mut self.buf) {
                Ok(n) => n,
                Err(e) => match recv_failure(&e) {
                    RecvFailure::Timeout => return Ok(None),
                    RecvFailure::Interrupted => continue,
                    RecvFailure::Fatal => return Err(io_err("recv", self.daemon)(e)),
                },
            };
            self.last_len = n;
            let d = &self.buf[..n];
            if d.first() == Some(&b'{') {
                if let Ok(s) = SampleRepr::from_json(d) {
                    return Ok(Some(Message::Sample(s)));
                }
                // Health records are rare (1/s): tried only when the text is not a sample.
                if let Ok(h) = HealthRepr::from_json(d) {
                    return Ok(Some(Message::Health(h)));
                }
                self.malformed += 1;
                continue;
            }
            let Ok(pkt) = Packet::new_checked(d) else {
                self.malformed += 1;
                continue;
            };
            match pkt.kind() {
                Kind::Sample | Kind::SamplePrior => match SampleRepr::parse(d) {
                    Ok(s) => return Ok(Some(Message::Sample(s))),
                    Err(_) => self.malformed += 1,
                },
                Kind::Health => match HealthRepr::parse(d) {
                    Ok(h) => return Ok(Some(Message::Health(h))),
                    Err(_) => self.malformed += 1,
                },
                Kind::Nak => {
                    if let Ok(nak) = NakRepr::parse(d)
                        && nak.reason == NakReason::UnknownLease
                    {
                        self.handshake()?;
                        return Ok(Some(Message::Resubscribed {
                            lease_id: self.lease_id(),
                        }));
                    }
                }
                // Renewal ACKs and stray replies.
                _ => {}
            }
        }
    }

    /// The bytes of the last datagram [`Subscriber::recv`] read (e.g. the raw JSON text).
    pub fn last_datagram(&self) -> &[u8] {
        &self.buf[..self.last_len]
    }
    /// Phase names from the ACK (index = decision byte).
    pub fn phases(&self) -> &[String] {
        &self.phases
    }
    /// The current lease id.
    pub fn lease_id(&self) -> u64 {
        self.state.id.load(Relaxed)
    }
    /// The granted lease.
    pub fn lease(&self) -> Duration {
        Duration::from_millis(self.state.lease_ms.load(Relaxed))
    }
    /// The granted encoding.
    pub fn encoding(&self) -> Encoding {
        self.encoding
    }
    /// The granted decimation.
    pub fn decimation(&self) -> u16 {
        self.decimation
    }
    /// Datagrams skipped because they could not be decoded.
    pub fn malformed(&self) -> u64 {
        self.malformed
    }
    /// The local address (the one the daemon sends to).
    ///
    /// # Errors
    /// [`ClientError::Io`] if the OS cannot say.
    pub fn local_addr(&self) -> Result<SocketAddr, ClientError> {
        self.sock
            .local_addr()
            .map_err(io_err("local_addr", self.daemon))
    }

    /// Stops renewing, sends UNSUBSCRIBE and waits for its ACK.
    ///
    /// # Errors
    /// As for a request: refused (e.g. the lease had already expired), timeout, socket error.
    pub fn close(mut self) -> Result<(), ClientError> {
        self.stop_renewer();
        self.closed = true;
        let req = Request {
            request_id: self.state.next_request_id(),
            body: RequestBody::Unsubscribe {
                lease_id: self.lease_id(),
            },
        };
        self.exchange(&req, 0, "UNSUBSCRIBE").map(|_| ())
    }
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        self.stop_renewer();
        if !self.closed {
            let req = Request {
                request_id: self.state.next_request_id(),
                body: RequestBody::Unsubscribe {
                    lease_id: self.lease_id(),
                },
            };
            let _ = send_request(&self.sock, self.daemon, &req, 0, &mut Vec::new());
        }
    }
}

/// Asks the daemon at `daemon` for its status JSON (1 s per attempt, 3 attempts).
///
/// # Errors
/// As [`status_with`].
pub fn status(daemon: SocketAddr) -> Result<serde_json::Value, ClientError> {
    status_with(daemon, Duration::from_secs(1), 3)
}

/// Asks for the status JSON: a STATUS request padded to 8 KiB, grown to the size the daemon
/// names if it answers `reply_too_large` (the daemon never answers with more than was sent).
///
/// # Errors
/// [`ClientError::Refused`] (e.g. not allowed), [`ClientError::Timeout`], [`ClientError::Io`],
/// [`ClientError::StatusJson`].
pub fn status_with(
    daemon: SocketAddr,
    timeout: Duration,
    attempts: u32,
) -> Result<serde_json::Value, ClientError> {
    let sock = bind_for(daemon, None)?;
    let mut buf = vec![0u8; MAX_DATAGRAM];
    let mut pad = STATUS_FIRST_LEN;
    for id in 1..=3u32 {
        let req = Request {
            request_id: id,
            body: RequestBody::Status,
        };
        let retry = Retry { timeout, attempts };
        match exchange(&sock, daemon, (&req, pad, "STATUS"), retry, &mut buf) {
            Ok(Answer::Status(text)) => {
                return serde_json::from_str(&text)
                    .map_err(|error| ClientError::StatusJson { daemon, error });
            }
            Ok(Answer::Ack(_)) => {
                return Err(ClientError::Protocol {
                    daemon,
                    error: ParseError::Kind {
                        got: Kind::Ack.into(),
                        expected: "STATUS_REPLY",
                    },
                });
            }
            Err(ClientError::Refused {
                reason: NakReason::ReplyTooLarge,
                detail,
                ..
            }) if (detail as usize) <= MAX_DATAGRAM && detail as usize > pad => {
                // Leave room for counters that grow between the two requests.
                pad = (detail as usize + 512).min(MAX_DATAGRAM);
            }
            Err(e) => return Err(e),
        }
    }
    Err(ClientError::Timeout {
        what: "STATUS (reply kept growing)",
        daemon,
        attempts: 3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interrupted_wait_is_retried_not_an_error() {
        let kind = |k| recv_failure(&io::Error::from(k));
        assert_eq!(kind(io::ErrorKind::Interrupted), RecvFailure::Interrupted);
        assert_eq!(kind(io::ErrorKind::WouldBlock), RecvFailure::Timeout);
        assert_eq!(kind(io::ErrorKind::TimedOut), RecvFailure::Timeout);
        assert_eq!(kind(io::ErrorKind::ConnectionRefused), RecvFailure::Fatal);
    }
}
