//! The daemon's one clock module: every timestamp in the daemon (and in the `contactd` CLI)
//! comes from here; clippy's `disallowed_methods` refuses `Instant::now` and
//! `SystemTime::now` everywhere else.
//!
//! The FRI loop takes its clock as a [`Clock`] value ([`SystemClock`] in the daemon,
//! [`ManualClock`] in tests, which then drive the watchdog and the reply-time stamps without
//! waiting for real time).
//!
//! Contract: both functions read the kernel clock with `clock_gettime` (vDSO, no system call in
//! the common case), never allocate, never lock and never panic, so they are safe on the
//! real-time thread. `mono_ns` is `CLOCK_MONOTONIC` (an arbitrary epoch, never steps backwards:
//! use it for latencies and the FRI watchdog); `realtime_ns` is `CLOCK_REALTIME` since the Unix
//! epoch (use it for MCAP log times and wire receive times that other machines compare).

use core::time::Duration;

fn read(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // `clock_gettime` writes a timespec we own; with a valid clock id and pointer it cannot fail
    // on Linux. If it ever did, the zeroed timespec gives 0 rather than garbage.
    let rc = libc_clock_gettime(clock, &mut ts);
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

// libc's `clock_gettime` is a plain FFI call; the `libc` crate marks it `unsafe`. The workspace
// denies `unsafe_code`, so the one call is isolated here with its justification.
#[allow(unsafe_code, clippy::disallowed_methods)]
fn libc_clock_gettime(clock: libc::clockid_t, ts: &mut libc::timespec) -> libc::c_int {
    // SAFETY: `ts` is a valid, exclusive, properly aligned `timespec` for the duration of the
    // call, and `clock` is one of the two constants below, both supported by Linux.
    unsafe { libc::clock_gettime(clock, ts) }
}

/// Nanoseconds on `CLOCK_MONOTONIC` (arbitrary epoch, steady).
pub fn mono_ns() -> u64 {
    read(libc::CLOCK_MONOTONIC)
}

/// Nanoseconds since the Unix epoch on `CLOCK_REALTIME` (may step when NTP corrects).
pub fn realtime_ns() -> u64 {
    read(libc::CLOCK_REALTIME)
}

/// The calling thread's context switches so far, (voluntary, involuntary), from
/// `getrusage(RUSAGE_THREAD)`: one system call, no allocation, no lock, so the FRI thread may
/// read it. (0, 0) if the call fails.
pub fn thread_ctx_switches() -> (u64, u64) {
    let mut ru = rusage_zero();
    if libc_getrusage_thread(&mut ru) != 0 {
        return (0, 0);
    }
    (ru.ru_nvcsw.max(0) as u64, ru.ru_nivcsw.max(0) as u64)
}

fn rusage_zero() -> libc::rusage {
    let tv = libc::timeval {
        tv_sec: 0,
        tv_usec: 0,
    };
    libc::rusage {
        ru_utime: tv,
        ru_stime: tv,
        ru_maxrss: 0,
        ru_ixrss: 0,
        ru_idrss: 0,
        ru_isrss: 0,
        ru_minflt: 0,
        ru_majflt: 0,
        ru_nswap: 0,
        ru_inblock: 0,
        ru_oublock: 0,
        ru_msgsnd: 0,
        ru_msgrcv: 0,
        ru_nsignals: 0,
        ru_nvcsw: 0,
        ru_nivcsw: 0,
    }
}

// Same reason as `libc_clock_gettime`: a plain FFI call the workspace lint calls unsafe.
#[allow(unsafe_code)]
fn libc_getrusage_thread(ru: &mut libc::rusage) -> libc::c_int {
    // SAFETY: `ru` is a valid, exclusive, properly aligned `rusage` for the duration of the
    // call; RUSAGE_THREAD is supported by Linux since 2.6.26.
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, ru) }
}

/// `mono_ns()` as a `Duration`, the time base `contactd_fri::session` expects.
pub fn mono() -> Duration {
    Duration::from_nanos(mono_ns())
}

/// A source of the two clocks, passed to the FRI loop.
pub trait Clock: Send + 'static {
    /// Nanoseconds on a steady clock (arbitrary epoch).
    fn mono_ns(&self) -> u64;
    /// Nanoseconds since the Unix epoch.
    fn realtime_ns(&self) -> u64;
    /// [`Clock::mono_ns`] as a `Duration`, the time base `contactd_fri::session` expects.
    fn mono(&self) -> Duration {
        Duration::from_nanos(self.mono_ns())
    }
}

/// The kernel's clocks ([`mono_ns`], [`realtime_ns`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn mono_ns(&self) -> u64 {
        mono_ns()
    }
    fn realtime_ns(&self) -> u64 {
        realtime_ns()
    }
}

/// A clock that moves only when told to (tests). Clones share one time; the realtime clock
/// is the monotonic one plus a fixed epoch offset. Reading it never allocates or locks.
#[derive(Clone, Debug, Default)]
pub struct ManualClock {
    now_ns: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

/// The realtime offset of a [`ManualClock`]: 2026-01-01T00:00:00Z.
const MANUAL_EPOCH_NS: u64 = 1_767_225_600_000_000_000;

impl ManualClock {
    /// A clock at `start_ns`.
    pub fn at(start_ns: u64) -> ManualClock {
        ManualClock {
            now_ns: std::sync::Arc::new(std::sync::atomic::AtomicU64::new(start_ns)),
        }
    }
    /// Moves time forward by `d`.
    pub fn advance(&self, d: Duration) {
        self.now_ns
            .fetch_add(d.as_nanos() as u64, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Clock for ManualClock {
    fn mono_ns(&self) -> u64 {
        self.now_ns.load(std::sync::atomic::Ordering::Relaxed)
    }
    fn realtime_ns(&self) -> u64 {
        MANUAL_EPOCH_NS + self.mono_ns()
    }
}

/// `Instant::now()`, for the CLI's progress lines and waits (the one allowed call).
#[allow(clippy::disallowed_methods)]
pub fn instant() -> std::time::Instant {
    std::time::Instant::now()
}

/// Time since `t` (an [`instant`]), for the CLI's progress lines and waits.
#[allow(clippy::disallowed_methods)]
pub fn since(t: std::time::Instant) -> Duration {
    t.elapsed()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back_and_realtime_is_after_2020() {
        let a = mono_ns();
        let b = mono_ns();
        assert!(b >= a);
        assert!(a > 0);
        // 2020-01-01T00:00:00Z in ns: a clock reading before that means the wrong clock id.
        assert!(realtime_ns() > 1_577_836_800_000_000_000);
    }
}
