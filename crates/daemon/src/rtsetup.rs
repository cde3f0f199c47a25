//! Real-time thread setup: memory locking, SCHED_FIFO, CPU pinning, prefaulting.
//!
//! Contract: every function here reports what it did; none panics or aborts when the process
//! lacks the privilege (`CAP_IPC_LOCK`, `CAP_SYS_NICE`, an `rtprio`/`memlock` limit) — it logs a
//! `tracing::warn!` that says what failed, why, and how to grant it, and the daemon runs on
//! without that guarantee. Call them on the FRI thread itself, after every helper thread has
//! been spawned: Linux threads inherit policy and affinity from their creator (`sched(7)`, `pthread_create(3)`), so a
//! helper spawned afterwards would inherit SCHED_FIFO and the pinning too.

use crate::config::RtConfig;

/// What [`apply`] managed to set, for the status query and the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RtApplied {
    /// `mlockall` succeeded.
    pub memory_locked: bool,
    /// SCHED_FIFO priority in force, if set.
    pub fifo_priority: Option<u8>,
    /// Core pinned to, if set.
    pub cpu: Option<usize>,
}

/// Applies the `[rt]` section to the calling thread (and `mlockall` to the process).
pub fn apply(cfg: &RtConfig) -> RtApplied {
    let mut applied = RtApplied::default();
    if let Some(cpu) = cfg.cpu {
        applied.cpu = pin_current(cpu).then_some(cpu);
    }
    if cfg.mlockall {
        applied.memory_locked = lock_memory();
    }
    if let Some(prio) = cfg.sched_fifo_priority {
        applied.fifo_priority = set_fifo_current(prio).then_some(prio);
    }
    prefault_stack();
    applied
}

/// Pins the calling thread to `cpu`; false (with a warning) if that core does not exist or
/// the kernel refuses.
pub fn pin_current(cpu: usize) -> bool {
    let ids = core_affinity::get_core_ids().unwrap_or_default();
    match ids.iter().find(|c| c.id == cpu) {
        None => {
            tracing::warn!(
                cpu,
                available = ids.len(),
                "rt.cpu: core {cpu} is not available to this process; the FRI thread is not pinned"
            );
            false
        }
        Some(&core) => {
            let ok = core_affinity::set_for_current(core);
            if !ok {
                tracing::warn!(
                    cpu,
                    "rt.cpu: sched_setaffinity refused; the FRI thread is not pinned"
                );
            }
            ok
        }
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page fault can stall the loop later.
pub fn lock_memory() -> bool {
    let rc = ffi::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE);
    if rc != 0 {
        let err = std::io::Error::last_os_error();
        tracing::warn!(
            error = %err,
            "rt.mlockall: mlockall failed; memory is not locked (grant CAP_IPC_LOCK or raise \
             the memlock limit in /etc/security/limits.d)"
        );
        return false;
    }
    true
}

/// Switches the calling thread to SCHED_FIFO at `priority` (1..=99).
pub fn set_fifo_current(priority: u8) -> bool {
    let rc = ffi::set_fifo_self(i32::from(priority));
    if rc != 0 {
        let err = std::io::Error::from_raw_os_error(rc);
        tracing::warn!(
            priority,
            error = %err,
            "rt.sched_fifo_priority: pthread_setschedparam(SCHED_FIFO) failed; the FRI thread \
             stays SCHED_OTHER (grant CAP_SYS_NICE or an rtprio limit)"
        );
        return false;
    }
    true
}

/// Touches 64 KiB of stack so the loop never takes a first-touch page fault there.
pub fn prefault_stack() {
    let buf = [0u8; 64 * 1024];
    std::hint::black_box(&buf);
}

/// The few libc calls that need `unsafe`, each with its justification.
#[allow(unsafe_code)]
mod ffi {
    pub(super) fn mlockall(flags: libc::c_int) -> libc::c_int {
        // SAFETY: mlockall takes plain flags and touches no memory we pass; it only changes the
        // process's paging policy.
        unsafe { libc::mlockall(flags) }
    }

    /// Returns 0 or the error number (pthread functions return it rather than set errno).
    pub(super) fn set_fifo_self(priority: libc::c_int) -> libc::c_int {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `pthread_self()` is always the valid handle of the calling thread, and
        // `param` is a valid, initialised `sched_param` that outlives the call.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn impossible_core_is_refused_not_fatal() {
        assert!(!pin_current(100_000));
    }

    #[test]
    fn apply_with_nothing_asked_sets_nothing() {
        let cfg = RtConfig::default();
        assert_eq!(apply(&cfg), RtApplied::default());
    }
}
