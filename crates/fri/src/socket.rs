//! A thin UDP layer for the FRI port (socket2 for the options, `std::net::UdpSocket` for I/O).
//!
//! No protocol decisions here: bind, receive into the caller's fixed buffer with a timeout,
//! send, and drop datagrams from addresses outside an optional allow-list of networks. The
//! only place in the crate that performs I/O. `recv` and `send_to` do not allocate.
//!
//! The allow-list filters by IP network only; which port of an allowed host is the controller
//! is the session's decision (`Session::admit`, "Source pinning").

use std::io;
use std::net::{IpAddr, SocketAddr, UdpSocket};

pub use ipnet::IpNet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use socket2::{Domain, Protocol, Socket, Type};

/// A receive buffer size that makes oversized datagrams visible (a 916-byte buffer would
/// silently truncate them to a valid-looking length).
pub const RECV_BUF_LEN: usize = 2048;

/// Options for [`FriSocket::bind`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SocketOptions {
    /// `SO_REUSEADDR`, for a fast restart onto the FRI port.
    pub reuse_address: bool,
    /// `SO_RCVBUF` in bytes (the kernel doubles it). Keep it small: a deep queue hands out
    /// stale measurements; gaps are detected with the sequence counter instead.
    pub recv_buffer_size: Option<usize>,
    /// `SO_RCVTIMEO`: how long [`FriSocket::recv`] blocks before returning `Ok(None)`.
    /// `None` blocks forever.
    pub read_timeout: Option<Duration>,
    /// `SO_PRIORITY` 0..=6 for replies (Linux; 7+ needs `CAP_NET_ADMIN`).
    pub priority: Option<u32>,
    /// IP TOS byte for replies (IPv4 `IP_TOS`, IPv6 traffic class); `0xb8` = DSCP EF.
    pub tos: Option<u32>,
    /// Accept datagrams only from these networks (a single address is a /32 or /128); empty =
    /// accept all. IPv4-mapped IPv6 sources are matched in their IPv4 form.
    pub allow: Vec<IpNet>,
}

impl Default for SocketOptions {
    fn default() -> Self {
        SocketOptions {
            reuse_address: true,
            recv_buffer_size: Some(16 * 1024),
            read_timeout: Some(Duration::from_millis(100)),
            priority: Some(6),
            tos: Some(0xb8),
            allow: Vec::new(),
        }
    }
}

/// Whether `ip` lies in one of `allow` (empty = every address). Both sides in canonical form:
/// a dual-stack socket (`[::]`) reports an IPv4 controller as `::ffff:a.b.c.d`, which must match
/// an IPv4 entry. No allocation.
#[must_use]
pub fn allowed(allow: &[IpNet], ip: IpAddr) -> bool {
    let ip = ip.to_canonical();
    allow.is_empty()
        || allow.iter().any(|n| match (n, ip) {
            // An IPv4-mapped IPv6 entry (::ffff:10.0.0.0/104) covers IPv4 sources too.
            (IpNet::V6(v6), IpAddr::V4(v4)) => v6.contains(&v4.to_ipv6_mapped()),
            _ => n.contains(&ip),
        })
}

/// Parses one allow-list entry: a network in CIDR notation (`10.0.0.0/24`, `fd00::/8`) or a
/// single address (`192.168.0.10`, `::1`). `None` if it is neither.
#[must_use]
pub fn parse_network(text: &str) -> Option<IpNet> {
    let t = text.trim();
    t.parse::<IpNet>()
        .ok()
        .or_else(|| t.parse::<IpAddr>().ok().map(IpNet::from))
}

/// The bound FRI socket.
#[derive(Debug)]
pub struct FriSocket {
    socket: UdpSocket,
    allow: Vec<IpNet>,
    foreign_dropped: AtomicU64,
}

impl FriSocket {
    /// Creates, configures and binds the socket. Errors name the option that failed.
    pub fn bind(addr: SocketAddr, opts: &SocketOptions) -> io::Result<FriSocket> {
        let ctx = |what: &'static str| {
            move |e: io::Error| io::Error::new(e.kind(), format!("FRI socket {addr}: {what}: {e}"))
        };
        let socket = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))
            .map_err(ctx("socket()"))?;
        socket
            .set_reuse_address(opts.reuse_address)
            .map_err(ctx("SO_REUSEADDR"))?;
        if let Some(n) = opts.recv_buffer_size {
            socket.set_recv_buffer_size(n).map_err(ctx("SO_RCVBUF"))?;
        }
        socket
            .set_read_timeout(opts.read_timeout)
            .map_err(ctx("SO_RCVTIMEO"))?;
        if let Some(tos) = opts.tos {
            match addr {
                SocketAddr::V4(_) => socket.set_tos_v4(tos).map_err(ctx("IP_TOS"))?,
                SocketAddr::V6(_) => socket.set_tclass_v6(tos).map_err(ctx("IPV6_TCLASS"))?,
            }
        }
        // After IP_TOS: on Linux setting IP_TOS overwrites SO_PRIORITY with a TOS-derived value.
        #[cfg(any(target_os = "linux", target_os = "android"))]
        if let Some(p) = opts.priority {
            socket.set_priority(p).map_err(ctx("SO_PRIORITY"))?;
        }
        socket.bind(&addr.into()).map_err(ctx("bind"))?;
        Ok(FriSocket {
            socket: socket.into(),
            allow: opts.allow.clone(),
            foreign_dropped: AtomicU64::new(0),
        })
    }

    /// Receives one datagram into `buf` (use [`RECV_BUF_LEN`] so oversized datagrams show as
    /// oversized). Returns `Ok(None)` when the read timed out (`WouldBlock`/`TimedOut`) or when
    /// a datagram from an address outside the allow-list was dropped (counted in
    /// [`FriSocket::foreign_dropped`]); the caller then checks its watchdog and calls again.
    pub fn recv(&self, buf: &mut [u8]) -> io::Result<Option<(usize, SocketAddr)>> {
        match self.socket.recv_from(buf) {
            Ok((n, from)) => {
                // Canonical forms on both sides: a dual-stack socket (`[::]`) reports an IPv4
                // controller as ::ffff:a.b.c.d, which must match an IPv4 allow-list entry.
                if allowed(&self.allow, from.ip()) {
                    Ok(Some((n, from)))
                } else {
                    self.foreign_dropped.fetch_add(1, Ordering::Relaxed);
                    Ok(None)
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                Ok(None)
            }
            // A signal is not a failure; report it like a timeout so the loop re-checks.
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Sends `buf` to `to` (the reply goes to the sender of the measurement).
    pub fn send_to(&self, buf: &[u8], to: SocketAddr) -> io::Result<usize> {
        self.socket.send_to(buf, to)
    }

    /// The bound address (useful after binding port 0).
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Datagrams dropped because their source was not allowed.
    #[must_use]
    pub fn foreign_dropped(&self) -> u64 {
        self.foreign_dropped.load(Ordering::Relaxed)
    }

    /// The allow-list (empty = all).
    #[must_use]
    pub fn allow_list(&self) -> &[IpNet] {
        &self.allow
    }

    /// Changes the read timeout.
    pub fn set_read_timeout(&self, timeout: Option<Duration>) -> io::Result<()> {
        self.socket.set_read_timeout(timeout)
    }

    /// The underlying std socket (e.g. for `try_clone`).
    #[must_use]
    pub const fn as_std(&self) -> &UdpSocket {
        &self.socket
    }
}
