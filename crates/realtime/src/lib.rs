//! Real-time thread setup: SCHED_FIFO, `mlockall`, CPU pinning, stack prefaulting.
//!
//! Shared by the daemon's FRI thread and the emulator's sender, so both can be real-time and
//! both say the same thing when they cannot. Contract:
//! - Every request returns `Ok` or a [`Refusal`] that names the cause (a limit, a missing
//!   capability, the kernel's RT bandwidth, a container) and carries the exact fix
//!   ([`Refusal::fix`]); nothing here panics, logs or aborts. The caller decides whether a
//!   refusal is a warning or an error.
//! - [`Privileges::probe`] reads the limits and capabilities once (it allocates: call it
//!   before a real-time loop starts); the setters only make system calls.
//! - [`lock_memory`] does not call `mlockall` when only a finite `RLIMIT_MEMLOCK` would allow
//!   it: with `MCL_FUTURE`, every later allocation past that limit fails, which in Rust is an
//!   abort, not an error. It refuses with the fix instead.
//! - Apply SCHED_FIFO and pinning on the thread that needs them, after spawning any helper
//!   thread: Linux threads inherit policy and affinity from their creator (`sched(7)`).

use serde::{Deserialize, Serialize};

/// Bit of `CAP_SYS_NICE` in the capability sets (`capability.h`).
const CAP_SYS_NICE: u32 = 23;
/// Bit of `CAP_IPC_LOCK`.
const CAP_IPC_LOCK: u32 = 14;

/// What the process may do, as far as real-time setup is concerned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Privileges {
    /// Soft `RLIMIT_RTPRIO` (`ulimit -r`); `None` = unlimited.
    pub rtprio_limit: Option<u64>,
    /// Soft `RLIMIT_MEMLOCK` in bytes (`ulimit -l` × 1024); `None` = unlimited.
    pub memlock_limit: Option<u64>,
    /// `CAP_SYS_NICE` in the effective set (any SCHED_FIFO priority, whatever the limit).
    pub cap_sys_nice: bool,
    /// `CAP_IPC_LOCK` in the effective set (lock any amount of memory).
    pub cap_ipc_lock: bool,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (-1 = no throttling, 0 = no RT at all).
    pub rt_runtime_us: Option<i64>,
}

impl Privileges {
    /// Reads the limits (`getrlimit`), the effective capabilities (`/proc/self/status`) and
    /// the RT bandwidth (`/proc/sys/kernel/sched_rt_runtime_us`). What cannot be read counts
    /// as "not granted".
    pub fn probe() -> Privileges {
        let caps = std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| parse_cap_eff(&s))
            .unwrap_or(0);
        let rt_runtime_us = std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
            .ok()
            .and_then(|s| s.trim().parse().ok());
        Privileges {
            rtprio_limit: ffi::soft_limit(libc::RLIMIT_RTPRIO),
            memlock_limit: ffi::soft_limit(libc::RLIMIT_MEMLOCK),
            cap_sys_nice: caps & (1 << CAP_SYS_NICE) != 0,
            cap_ipc_lock: caps & (1 << CAP_IPC_LOCK) != 0,
            rt_runtime_us,
        }
    }

    /// Why SCHED_FIFO at `priority` would be refused, judged from the limits alone.
    pub fn fifo_obstacle(&self, priority: u8) -> Option<Refusal> {
        if self.rt_runtime_us == Some(0) {
            return Some(Refusal::RtBandwidthZero);
        }
        match self.rtprio_limit {
            Some(limit) if !self.cap_sys_nice && limit < u64::from(priority) => {
                Some(Refusal::RtprioLimit {
                    limit,
                    wanted: priority,
                })
            }
            _ => None,
        }
    }

    /// Why `mlockall(MCL_CURRENT | MCL_FUTURE)` is not attempted or would fail.
    pub fn mlock_obstacle(&self) -> Option<Refusal> {
        match self.memlock_limit {
            Some(limit_bytes) if !self.cap_ipc_lock => Some(Refusal::MemlockLimit { limit_bytes }),
            _ => None,
        }
    }
}

/// The effective capability set from `/proc/self/status` text (`CapEff:` in hex).
pub fn parse_cap_eff(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
}

/// Why a real-time request was not granted. `Copy`, so a real-time thread can report it
/// through plain values; [`Refusal::fix`] says what to change.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[serde(tag = "cause", rename_all = "snake_case")]
pub enum Refusal {
    /// `RLIMIT_RTPRIO` is below the priority asked for and `CAP_SYS_NICE` is missing.
    #[error(
        "RLIMIT_RTPRIO (ulimit -r) is {limit}, below priority {wanted}, and CAP_SYS_NICE is missing"
    )]
    RtprioLimit {
        /// The soft limit.
        limit: u64,
        /// The priority asked for.
        wanted: u8,
    },
    /// `kernel.sched_rt_runtime_us` is 0: the kernel runs no real-time task at all.
    #[error("kernel.sched_rt_runtime_us is 0: the kernel gives real-time tasks no CPU time")]
    RtBandwidthZero,
    /// The limits allow it but the kernel said no: typically a cgroup without an RT budget
    /// (containers, cgroup v1 `cpu.rt_runtime_us = 0`) or a seccomp/LSM policy.
    #[error("the kernel refused SCHED_FIFO although the limits allow it (errno {errno})")]
    KernelRefused {
        /// The error number.
        errno: i32,
    },
    /// `RLIMIT_MEMLOCK` is finite and `CAP_IPC_LOCK` is missing.
    #[error(
        "RLIMIT_MEMLOCK (ulimit -l) is {limit_bytes} bytes and CAP_IPC_LOCK is missing, so \
         mlockall(MCL_FUTURE) would make later allocations fail"
    )]
    MemlockLimit {
        /// The soft limit in bytes.
        limit_bytes: u64,
    },
    /// The core asked for does not exist or is not in this process's affinity mask.
    #[error("core {cpu} is not available to this process ({available} cores are)")]
    NoSuchCore {
        /// The core asked for.
        cpu: usize,
        /// How many cores the process may use.
        available: usize,
    },
    /// Any other failure of the system call.
    #[error("the system call failed (errno {errno})")]
    Failed {
        /// The error number.
        errno: i32,
    },
}

impl Refusal {
    /// The exact change that grants the request, for a start-up message or a status query.
    pub fn fix(&self) -> &'static str {
        match self {
            Refusal::RtprioLimit { .. } => {
                "grant SCHED_FIFO in one of these ways: `sudo setcap cap_sys_nice,cap_ipc_lock+ep \
                 <binary>`; or a line `<user> - rtprio 99` in /etc/security/limits.d/99-realtime.conf \
                 (log in again; then `ulimit -r` shows 99); or, under systemd, `LimitRTPRIO=99` in \
                 the unit's [Service] section"
            }
            Refusal::RtBandwidthZero => {
                "allow real-time tasks CPU time: `sudo sysctl kernel.sched_rt_runtime_us=950000` \
                 (persist it in /etc/sysctl.d/)"
            }
            Refusal::KernelRefused { .. } => {
                "give the process's cgroup a real-time budget: for a container `docker run \
                 --cap-add SYS_NICE --ulimit rtprio=99 --cpu-rt-runtime=950000` (cgroup v1 needs \
                 cpu.rt_runtime_us set on every parent); check seccomp/AppArmor profiles that \
                 block sched_setscheduler"
            }
            Refusal::MemlockLimit { .. } => {
                "allow locking all memory: `sudo setcap cap_sys_nice,cap_ipc_lock+ep <binary>`; or \
                 a line `<user> - memlock unlimited` in /etc/security/limits.d/99-realtime.conf; \
                 or, under systemd, `LimitMEMLOCK=infinity` in the unit's [Service] section"
            }
            Refusal::NoSuchCore { .. } => {
                "pick a core this process may use (`taskset -pc $$` lists them; isolate it with \
                 isolcpus= on the kernel command line)"
            }
            Refusal::Failed { .. } => "see the error number in errno(3)",
        }
    }
}

/// Switches the calling thread to SCHED_FIFO at `priority` (1..=99).
pub fn set_fifo_current(priority: u8, p: &Privileges) -> Result<(), Refusal> {
    if let Some(r) = p.fifo_obstacle(priority) {
        return Err(r);
    }
    match try_fifo_current(priority) {
        0 => Ok(()),
        libc::EPERM => Err(Refusal::KernelRefused { errno: libc::EPERM }),
        errno => Err(Refusal::Failed { errno }),
    }
}

/// Asks the kernel for SCHED_FIFO at `priority` on the calling thread without judging the
/// limits first (for probes that want the kernel's own answer); 0 or the error number.
pub fn try_fifo_current(priority: u8) -> i32 {
    ffi::set_sched_self(libc::SCHED_FIFO, i32::from(priority))
}

/// Puts the calling thread back to SCHED_OTHER (for probes that must not leave it real-time).
pub fn set_other_current() -> Result<(), Refusal> {
    match ffi::set_sched_self(libc::SCHED_OTHER, 0) {
        0 => Ok(()),
        errno => Err(Refusal::Failed { errno }),
    }
}

/// The calling thread's policy and priority, e.g. `(libc::SCHED_FIFO, 80)`.
pub fn current_policy() -> (i32, i32) {
    ffi::get_sched_self()
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page of the process is paged out or faulted in
/// from disk later. Refuses without trying where only a finite limit would allow it.
pub fn lock_memory(p: &Privileges) -> Result<(), Refusal> {
    if let Some(r) = p.mlock_obstacle() {
        return Err(r);
    }
    match ffi::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) {
        0 => Ok(()),
        errno => Err(Refusal::Failed { errno }),
    }
}

/// Pins the calling thread to `cpu`.
pub fn pin_current(cpu: usize) -> Result<(), Refusal> {
    let ids = core_affinity::get_core_ids().unwrap_or_default();
    match ids.iter().find(|c| c.id == cpu) {
        None => Err(Refusal::NoSuchCore {
            cpu,
            available: ids.len(),
        }),
        Some(&core) if core_affinity::set_for_current(core) => Ok(()),
        Some(_) => Err(Refusal::Failed {
            errno: libc::EINVAL,
        }),
    }
}

/// Touches 64 KiB of stack so the loop never takes a first-touch page fault there.
pub fn prefault_stack() {
    let buf = [0u8; 64 * 1024];
    std::hint::black_box(&buf);
}

/// The few libc calls that need `unsafe`, each with its justification.
#[allow(unsafe_code)]
mod ffi {
    /// The soft limit of `resource`; `None` = unlimited (or unreadable, which then fails later
    /// with the kernel's own error).
    pub(super) fn soft_limit(resource: libc::__rlimit_resource_t) -> Option<u64> {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: `lim` is a valid, writable `rlimit` that outlives the call.
        let rc = unsafe { libc::getrlimit(resource, &mut lim) };
        (rc == 0 && lim.rlim_cur != libc::RLIM_INFINITY).then_some(lim.rlim_cur)
    }

    pub(super) fn mlockall(flags: libc::c_int) -> libc::c_int {
        // SAFETY: mlockall takes plain flags and touches no memory we pass; it only changes the
        // process's paging policy.
        let rc = unsafe { libc::mlockall(flags) };
        if rc == 0 {
            0
        } else {
            std::io::Error::last_os_error()
                .raw_os_error()
                .unwrap_or(libc::EINVAL)
        }
    }

    /// Returns 0 or the error number (pthread functions return it rather than set errno).
    pub(super) fn set_sched_self(policy: libc::c_int, priority: libc::c_int) -> libc::c_int {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `pthread_self()` is always the valid handle of the calling thread, and
        // `param` is a valid, initialised `sched_param` that outlives the call.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) }
    }

    pub(super) fn get_sched_self() -> (libc::c_int, libc::c_int) {
        let mut policy = 0;
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: both out-pointers are valid and writable for the duration of the call.
        unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
        (policy, param.sched_priority)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STATUS: &str = "Name:\tcontactd\nCapInh:\t0000000000000000\nCapPrm:\t000001ffffffffff\n\
                          CapEff:\t000001ffffffffff\nCapBnd:\t000001ffffffffff\n";

    fn unprivileged() -> Privileges {
        Privileges {
            rtprio_limit: Some(0),
            memlock_limit: Some(8 << 20),
            cap_sys_nice: false,
            cap_ipc_lock: false,
            rt_runtime_us: Some(950_000),
        }
    }

    #[test]
    fn capabilities_are_read_from_cap_eff() {
        let caps = parse_cap_eff(STATUS).unwrap();
        assert!(caps & (1 << CAP_SYS_NICE) != 0 && caps & (1 << CAP_IPC_LOCK) != 0);
        let user = "CapEff:\t0000000000000000\n";
        assert_eq!(parse_cap_eff(user), Some(0));
        assert_eq!(parse_cap_eff("Name: x\n"), None);
    }

    #[test]
    fn obstacles_follow_limits_and_capabilities() {
        let p = unprivileged();
        assert_eq!(
            p.fifo_obstacle(80),
            Some(Refusal::RtprioLimit {
                limit: 0,
                wanted: 80
            })
        );
        assert_eq!(
            p.mlock_obstacle(),
            Some(Refusal::MemlockLimit {
                limit_bytes: 8 << 20
            })
        );
        let limits_ok = Privileges {
            rtprio_limit: Some(99),
            memlock_limit: None,
            ..p
        };
        assert_eq!(limits_ok.fifo_obstacle(80), None);
        assert_eq!(limits_ok.mlock_obstacle(), None);
        let caps = Privileges {
            cap_sys_nice: true,
            cap_ipc_lock: true,
            ..p
        };
        assert_eq!(caps.fifo_obstacle(99), None);
        assert_eq!(caps.mlock_obstacle(), None);
        let no_bandwidth = Privileges {
            rt_runtime_us: Some(0),
            ..caps
        };
        assert_eq!(
            no_bandwidth.fifo_obstacle(1),
            Some(Refusal::RtBandwidthZero)
        );
    }

    #[test]
    fn every_refusal_names_a_fix() {
        for r in [
            Refusal::RtprioLimit {
                limit: 0,
                wanted: 80,
            },
            Refusal::RtBandwidthZero,
            Refusal::KernelRefused { errno: 1 },
            Refusal::MemlockLimit { limit_bytes: 1 },
            Refusal::NoSuchCore {
                cpu: 9,
                available: 2,
            },
            Refusal::Failed { errno: 22 },
        ] {
            assert!(!r.fix().is_empty() && !r.to_string().is_empty());
            let json = serde_json::to_string(&r).unwrap();
            assert!(json.contains("\"cause\""), "{json}");
            assert_eq!(serde_json::from_str::<Refusal>(&json).unwrap(), r);
        }
    }

    /// The prediction and the kernel agree on this machine: when the limits say SCHED_FIFO is
    /// allowed the call succeeds (and the thread really is FIFO), otherwise it is refused with
    /// the predicted cause.
    #[test]
    fn fifo_request_matches_the_prediction() {
        let p = Privileges::probe();
        std::thread::spawn(move || {
            let got = set_fifo_current(1, &p);
            match p.fifo_obstacle(1) {
                Some(r) => assert_eq!(got, Err(r)),
                None => match got {
                    Ok(()) => {
                        assert_eq!(current_policy(), (libc::SCHED_FIFO, 1));
                        set_other_current().unwrap();
                        assert_eq!(current_policy().0, libc::SCHED_OTHER);
                    }
                    // A container may still refuse; then it must say so as KernelRefused.
                    Err(r) => assert!(matches!(r, Refusal::KernelRefused { .. }), "{r:?}"),
                },
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn impossible_core_is_refused() {
        assert!(matches!(
            pin_current(100_000),
            Err(Refusal::NoSuchCore { cpu: 100_000, .. })
        ));
    }
}
