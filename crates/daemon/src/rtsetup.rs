//! The `[rt]` section applied to the FRI thread: SCHED_FIFO, CPU pinning, `mlockall`, stack
//! prefault (the system calls are `contactd-realtime`'s).
//!
//! Contract: real-time is asked for by default (SCHED_FIFO 80 and `mlockall`, see
//! `config/contactd.toml`); nothing here fails the daemon when the process may not have it.
//! [`apply`] returns what was asked, what was granted and, for each refusal, its cause, which
//! [`RtApplied::advice`] turns into the exact fix for the start-up message and the status
//! query. Call [`plan`] on the starting thread (it reads `/proc`, so it allocates) and
//! [`apply`] on the FRI thread itself, after every helper thread has been spawned: Linux
//! threads inherit policy and affinity from their creator (`sched(7)`, `pthread_create(3)`).

use contactd_realtime::{Privileges, Refusal};

use crate::config::RtConfig;

/// What the FRI thread will ask for, with the privileges read beforehand.
#[derive(Clone, Copy, Debug)]
pub struct RtPlan {
    /// SCHED_FIFO priority to ask for.
    pub fifo: Option<u8>,
    /// Core to pin to.
    pub cpu: Option<usize>,
    /// Whether to lock memory.
    pub mlockall: bool,
    /// The process's limits and capabilities.
    pub privileges: Privileges,
}

/// Reads the privileges for `cfg` (call before the FRI thread starts).
pub fn plan(cfg: &RtConfig) -> RtPlan {
    RtPlan {
        fifo: cfg.sched_fifo_priority,
        cpu: cfg.cpu,
        mlockall: cfg.mlockall,
        privileges: Privileges::probe(),
    }
}

/// What [`apply`] asked for and got, for the start-up message, the status query and the
/// summary. `Copy`: the FRI thread hands it over without allocating.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RtApplied {
    /// SCHED_FIFO priority asked for (`rt.sched_fifo_priority`; `None` = opted out).
    pub fifo_requested: Option<u8>,
    /// SCHED_FIFO priority in force on the FRI thread, if granted.
    pub fifo_priority: Option<u8>,
    /// Why SCHED_FIFO was refused.
    pub fifo_refused: Option<Refusal>,
    /// `mlockall` asked for (`rt.mlockall`).
    pub mlock_requested: bool,
    /// `mlockall` succeeded.
    pub memory_locked: bool,
    /// Why `mlockall` was refused (or not attempted).
    pub mlock_refused: Option<Refusal>,
    /// Core asked for (`rt.cpu`).
    pub cpu_requested: Option<usize>,
    /// Core pinned to, if granted.
    pub cpu: Option<usize>,
    /// Why pinning was refused.
    pub cpu_refused: Option<Refusal>,
}

impl RtApplied {
    /// Everything asked for was granted.
    pub fn complete(&self) -> bool {
        self.fifo_refused.is_none() && self.mlock_refused.is_none() && self.cpu_refused.is_none()
    }

    /// One line: what is in force (`SCHED_FIFO 80, memory locked, not pinned`).
    pub fn summary(&self) -> String {
        let fifo = match (self.fifo_requested, self.fifo_priority) {
            (_, Some(p)) => format!("SCHED_FIFO {p}"),
            (None, None) => "SCHED_OTHER (real-time opted out)".to_owned(),
            (Some(p), None) => format!("SCHED_OTHER (SCHED_FIFO {p} refused)"),
        };
        let mem = match (self.mlock_requested, self.memory_locked) {
            (_, true) => "memory locked",
            (false, false) => "memory not locked (opted out)",
            (true, false) => "memory not locked (refused)",
        };
        let cpu = match (self.cpu_requested, self.cpu) {
            (_, Some(c)) => format!("pinned to core {c}"),
            (None, None) => "not pinned".to_owned(),
            (Some(c), None) => format!("not pinned (core {c} refused)"),
        };
        format!("{fifo}, {mem}, {cpu}")
    }

    /// One line per refusal: what was refused, why, and the exact fix.
    pub fn advice(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut add = |what: String, r: &Refusal, opt_out: &str| {
            out.push(format!(
                "{what} refused: {r}. Fix: {}. (Or opt out: {opt_out}.)",
                r.fix()
            ));
        };
        if let (Some(p), Some(r)) = (self.fifo_requested, &self.fifo_refused) {
            add(
                format!("rt.sched_fifo_priority: SCHED_FIFO {p} on the FRI thread"),
                r,
                "rt.sched_fifo_priority = 0",
            );
        }
        if let Some(r) = &self.mlock_refused {
            add("rt.mlockall: mlockall".to_owned(), r, "rt.mlockall = false");
        }
        if let (Some(c), Some(r)) = (self.cpu_requested, &self.cpu_refused) {
            add(format!("rt.cpu: pinning to core {c}"), r, "omit rt.cpu");
        }
        out
    }
}

/// Applies the plan to the calling thread (and `mlockall` to the process). Only system calls.
pub fn apply(plan: &RtPlan) -> RtApplied {
    let p = &plan.privileges;
    let mut a = RtApplied {
        fifo_requested: plan.fifo,
        mlock_requested: plan.mlockall,
        cpu_requested: plan.cpu,
        ..RtApplied::default()
    };
    if let Some(cpu) = plan.cpu {
        match contactd_realtime::pin_current(cpu) {
            Ok(()) => a.cpu = Some(cpu),
            Err(r) => a.cpu_refused = Some(r),
        }
    }
    if plan.mlockall {
        match contactd_realtime::lock_memory(p) {
            Ok(()) => a.memory_locked = true,
            Err(r) => a.mlock_refused = Some(r),
        }
    }
    if let Some(prio) = plan.fifo {
        match contactd_realtime::set_fifo_current(prio, p) {
            Ok(()) => a.fifo_priority = Some(prio),
            Err(r) => a.fifo_refused = Some(r),
        }
    }
    contactd_realtime::prefault_stack();
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan_with(p: Privileges) -> RtPlan {
        RtPlan {
            fifo: Some(80),
            cpu: Some(100_000),
            mlockall: true,
            privileges: p,
        }
    }

    /// A process without privileges gets a warning with the fix for each request, and runs
    /// on as SCHED_OTHER; nothing is attempted that could make later allocations fail.
    #[test]
    fn refusals_carry_their_fix() {
        let plan = plan_with(Privileges {
            rtprio_limit: Some(0),
            memlock_limit: Some(8 << 20),
            cap_sys_nice: false,
            cap_ipc_lock: false,
            rt_runtime_us: Some(950_000),
        });
        // Every request is refused by construction, so this thread is left as it was.
        let a = apply(&plan);
        assert_eq!(a.fifo_priority, None);
        assert!(matches!(
            a.fifo_refused,
            Some(Refusal::RtprioLimit {
                limit: 0,
                wanted: 80
            })
        ));
        assert!(!a.memory_locked);
        assert!(matches!(
            a.mlock_refused,
            Some(Refusal::MemlockLimit { .. })
        ));
        assert!(matches!(a.cpu_refused, Some(Refusal::NoSuchCore { .. })));
        assert!(!a.complete());
        let advice = a.advice();
        assert_eq!(advice.len(), 3, "{advice:#?}");
        assert!(advice[0].contains("rtprio 99") && advice[0].contains("LimitRTPRIO"));
        assert!(advice[1].contains("memlock unlimited") && advice[1].contains("LimitMEMLOCK"));
        assert!(
            a.summary().contains("SCHED_FIFO 80 refused"),
            "{}",
            a.summary()
        );
    }

    #[test]
    fn opting_out_asks_for_nothing() {
        let plan = RtPlan {
            fifo: None,
            cpu: None,
            mlockall: false,
            privileges: Privileges::probe(),
        };
        let a = apply(&plan);
        assert_eq!(a, RtApplied::default());
        assert!(a.complete() && a.advice().is_empty());
        assert!(a.summary().contains("opted out"));
    }
}
