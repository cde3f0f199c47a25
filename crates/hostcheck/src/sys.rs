//! The libc calls that need `unsafe`, each with its justification. Nothing else in the crate
//! is unsafe.
#![allow(unsafe_code)]

/// CLOCK_MONOTONIC now, in nanoseconds.
pub(crate) fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reads `deadline_ns` (absolute, so the period never drifts by
/// the time spent between wake-ups); an interrupted sleep is resumed.
pub(crate) fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec that outlives the call; a null remainder is allowed
        // with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Locks and unlocks `buf` in RAM; returns 0 or the error number of `mlock`.
pub(crate) fn mlock_roundtrip(buf: &[u8]) -> libc::c_int {
    // SAFETY: `buf` is a live slice; mlock only changes the paging of the pages under it.
    let rc = unsafe { libc::mlock(buf.as_ptr().cast(), buf.len()) };
    if rc != 0 {
        return std::io::Error::last_os_error()
            .raw_os_error()
            .unwrap_or(libc::EINVAL);
    }
    // SAFETY: the same live range we just locked.
    unsafe { libc::munlock(buf.as_ptr().cast(), buf.len()) };
    0
}

/// `struct ethtool_coalesce` of `<linux/ethtool.h>`: 23 `u32`, the command first.
pub(crate) const ETHTOOL_COALESCE_WORDS: usize = 23;
const ETHTOOL_GCOALESCE: u32 = 0x0e;

/// Asks the kernel for a NIC's coalescing (SIOCETHTOOL, ETHTOOL_GCOALESCE, no privilege
/// needed); the raw words or the error number.
pub(crate) fn ethtool_gcoalesce(iface: &str) -> Result<[u32; ETHTOOL_COALESCE_WORDS], i32> {
    let name = iface.as_bytes();
    if name.is_empty() || name.len() >= libc::IFNAMSIZ {
        return Err(libc::EINVAL);
    }
    let sock = std::net::UdpSocket::bind("127.0.0.1:0")
        .map_err(|e| e.raw_os_error().unwrap_or(libc::EIO))?;
    let mut words = [0u32; ETHTOOL_COALESCE_WORDS];
    words[0] = ETHTOOL_GCOALESCE;
    // SAFETY: an all-zero ifreq is valid (empty name, null data pointer).
    let mut ifr: libc::ifreq = unsafe { std::mem::zeroed() };
    for (dst, &src) in ifr.ifr_name.iter_mut().zip(name) {
        *dst = src as libc::c_char;
    }
    ifr.ifr_ifru.ifru_data = words.as_mut_ptr().cast();
    use std::os::fd::AsRawFd;
    // SAFETY: `ifr` names a NUL-terminated interface (IFNAMSIZ checked) and points at `words`,
    // a buffer of the size ETHTOOL_GCOALESCE writes, alive until the call returns.
    let rc = unsafe { libc::ioctl(sock.as_raw_fd(), libc::SIOCETHTOOL as _, &mut ifr) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error()
            .raw_os_error()
            .unwrap_or(libc::EIO));
    }
    Ok(words)
}
