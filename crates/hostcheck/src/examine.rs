//! The whole examination of this host, in the order `contactd doctor` runs it.

use std::time::Duration;

use crate::measure::{self, Plan, Policy};
use crate::verdict::{self, Report};
use crate::{Error, facts, nic, probe};

/// What `contactd doctor` was asked.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// FRI rate, Hz.
    pub rate_hz: f64,
    /// Length of each of the (up to four) measurements.
    pub duration: Duration,
    /// Measure at all (`--no-measure` runs the checks only).
    pub measure: bool,
    /// SCHED_FIFO priority to probe and measure with.
    pub fifo_priority: u8,
    /// The CPU the FRI thread will be pinned to; the waking threads are pinned there.
    pub cpu: Option<u32>,
}

/// Examines this host: facts from `/`, NIC coalescing, probes, then (unless told not to) the
/// timer and UDP measurements under SCHED_OTHER and, when permitted, SCHED_FIFO.
pub fn examine(opts: &Options) -> Result<Report, Error> {
    let mut facts = facts::read(std::path::Path::new("/"))?;
    nic::read_coalesce(&mut facts.nics);
    let probes = probe::run(opts.fifo_priority);
    let mut measurements = Vec::new();
    let mut activity = None;
    if opts.measure {
        let stat = || {
            std::fs::read_to_string("/proc/stat")
                .ok()
                .and_then(|t| crate::parse::proc_stat_cpu(&t))
        };
        let (before, t0) = (stat(), crate::sys::monotonic_ns());
        let mut policies = vec![Policy::Other];
        if probes.sched_fifo.permitted {
            policies.push(Policy::Fifo(opts.fifo_priority));
        }
        for policy in policies {
            let plan = Plan {
                rate_hz: opts.rate_hz,
                duration: opts.duration,
                policy,
                cpu: opts.cpu,
            };
            measurements.push(measure::timer(&plan)?);
            measurements.push(measure::udp(&plan)?);
        }
        let seconds = crate::sys::monotonic_ns().saturating_sub(t0) as f64 / 1e9;
        let load = std::fs::read_to_string("/proc/loadavg")
            .ok()
            .and_then(|t| crate::parse::loadavg_1m(&t));
        if let (Some(b), Some(a)) = (before, stat()) {
            activity = Some(measure::Activity::between(b, a, seconds, load));
        }
    }
    Ok(verdict::assess(verdict::Inputs {
        facts: &facts,
        probes: &probes,
        measurements: &measurements,
        activity: activity.as_ref(),
        rate_hz: opts.rate_hz,
        fifo_priority: opts.fifo_priority,
        cpu: opts.cpu,
    }))
}
