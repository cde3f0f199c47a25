//! Pure parsers over the text of `/proc` and `/sys` files and of `ethtool -c`: no I/O here, so
//! every one of them is tested on recorded fixtures.

use serde::Serialize;

use crate::Error;

/// Parses a kernel CPU list (`0-3,5,8-9`; empty means none) into sorted, unique CPU numbers.
pub fn cpu_list(text: &str) -> Result<Vec<u32>, Error> {
    let bad = || Error::Parse {
        what: "CPU list",
        text: text.trim().to_string(),
    };
    // Some kernels print an unset mask (nohz_full without the parameter) as "(null)".
    if text.trim() == "(null)" {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        let (lo, hi) = match part.split_once('-') {
            Some((a, b)) => (a, b),
            None => (part, part),
        };
        let lo: u32 = lo.trim().parse().map_err(|_| bad())?;
        let hi: u32 = hi.trim().parse().map_err(|_| bad())?;
        // A range wider than any machine's CPU count is a typo, not a request for 4 G entries.
        if hi < lo || hi - lo > 65_536 {
            return Err(bad());
        }
        out.extend(lo..=hi);
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// The real-time relevant parameters of `/proc/cmdline`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Cmdline {
    /// `isolcpus=`: CPUs taken out of the scheduler's load balancing (flags such as `domain,`
    /// `managed_irq,` dropped).
    pub isolcpus: Option<Vec<u32>>,
    /// `nohz_full=`: CPUs whose scheduler tick stops while one task runs.
    pub nohz_full: Option<Vec<u32>>,
    /// `rcu_nocbs=`: CPUs whose RCU callbacks run elsewhere.
    pub rcu_nocbs: Option<Vec<u32>>,
    /// `irqaffinity=`: the CPUs interrupts go to by default.
    pub irqaffinity: Option<Vec<u32>>,
    /// `threadirqs`: interrupt handlers run in threads (their priority can then be set).
    pub threadirqs: bool,
    /// `nosmt`: SMT siblings are off.
    pub nosmt: bool,
    /// `idle=` (`poll`, `halt`, `nomwait`).
    pub idle: Option<String>,
    /// `intel_idle.max_cstate=`.
    pub intel_idle_max_cstate: Option<u32>,
    /// `processor.max_cstate=`.
    pub processor_max_cstate: Option<u32>,
    /// `preempt=` (`none`, `voluntary`, `full`, `lazy`) on a PREEMPT_DYNAMIC kernel.
    pub preempt: Option<String>,
}

/// Parses `/proc/cmdline`. Everything after a lone `--` belongs to init and is ignored; an
/// unparsable CPU list is an error (a typo there silently isolates nothing).
pub fn cmdline(text: &str) -> Result<Cmdline, Error> {
    let mut c = Cmdline::default();
    for word in text.split_whitespace() {
        if word == "--" {
            break;
        }
        let (key, value) = match word.split_once('=') {
            Some((k, v)) => (k, Some(v)),
            None => (word, None),
        };
        match (key, value) {
            ("isolcpus", Some(v)) => c.isolcpus = Some(isolcpus_list(v)?),
            ("nohz_full", Some(v)) => c.nohz_full = Some(cpu_list(v)?),
            ("rcu_nocbs", Some(v)) => c.rcu_nocbs = Some(cpu_list(v)?),
            ("irqaffinity", Some(v)) => c.irqaffinity = Some(cpu_list(v)?),
            ("threadirqs", None) => c.threadirqs = true,
            ("nosmt", _) => c.nosmt = true,
            ("idle", Some(v)) => c.idle = Some(v.to_string()),
            ("intel_idle.max_cstate", Some(v)) => c.intel_idle_max_cstate = v.parse().ok(),
            ("processor.max_cstate", Some(v)) => c.processor_max_cstate = v.parse().ok(),
            ("preempt", Some(v)) => c.preempt = Some(v.to_string()),
            _ => {}
        }
    }
    Ok(c)
}

/// `isolcpus=[flag,...,]list`: flags are words (`domain`, `managed_irq`, `nohz`), the list is
/// what follows them.
fn isolcpus_list(v: &str) -> Result<Vec<u32>, Error> {
    let list: Vec<&str> = v
        .split(',')
        .filter(|p| !p.chars().next().is_some_and(|ch| ch.is_ascii_alphabetic()))
        .collect();
    cpu_list(&list.join(","))
}

/// The preemption model the kernel was built with, from `/proc/version` (`uname -v`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct KernelBuild {
    /// The release (`6.8.0-45-generic`).
    pub release: String,
    /// `PREEMPT_RT` in the version string.
    pub preempt_rt: bool,
    /// `PREEMPT` (full preemption) in the version string.
    pub preempt: bool,
    /// `PREEMPT_DYNAMIC`: the model is chosen at boot (`preempt=`) or at run time.
    pub preempt_dynamic: bool,
}

/// Parses `/proc/version` (`Linux version 6.8.0 (...) #1 SMP PREEMPT_DYNAMIC ...`).
pub fn kernel_build(version: &str) -> KernelBuild {
    let mut words = version.split_whitespace();
    let mut b = KernelBuild::default();
    while let Some(w) = words.next() {
        if w == "version" {
            b.release = words.next().unwrap_or_default().to_string();
            break;
        }
    }
    for w in version.split_whitespace() {
        match w {
            "PREEMPT_RT" => b.preempt_rt = true,
            "PREEMPT" => b.preempt = true,
            "PREEMPT_DYNAMIC" => b.preempt_dynamic = true,
            _ => {}
        }
    }
    b
}

/// What the kernel's build configuration says about real time.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct KernelConfig {
    /// `CONFIG_PREEMPT_RT=y`.
    pub preempt_rt: bool,
    /// `CONFIG_PREEMPT_DYNAMIC=y`.
    pub preempt_dynamic: bool,
    /// The default model: `none`, `voluntary`, `full`, `lazy` or `rt`.
    pub default_model: Option<String>,
    /// `CONFIG_NO_HZ_FULL=y`: `nohz_full=` can work.
    pub no_hz_full: bool,
    /// `CONFIG_HZ`.
    pub hz: Option<u32>,
}

/// Parses a kernel `.config` (`/boot/config-<release>` or decompressed `/proc/config.gz`).
pub fn kernel_config(text: &str) -> KernelConfig {
    let mut c = KernelConfig::default();
    let mut model = None;
    for line in text.lines() {
        let Some((key, value)) = line.trim().split_once('=') else {
            continue;
        };
        let yes = value == "y";
        match key {
            "CONFIG_PREEMPT_RT" => c.preempt_rt = yes,
            "CONFIG_PREEMPT_DYNAMIC" => c.preempt_dynamic = yes,
            "CONFIG_NO_HZ_FULL" => c.no_hz_full = yes,
            "CONFIG_HZ" => c.hz = value.parse().ok(),
            "CONFIG_PREEMPT_NONE" if yes => model = Some("none"),
            "CONFIG_PREEMPT_VOLUNTARY" if yes => model = Some("voluntary"),
            "CONFIG_PREEMPT" if yes => model = Some("full"),
            "CONFIG_PREEMPT_LAZY" if yes => model = Some("lazy"),
            _ => {}
        }
    }
    if c.preempt_rt {
        model = Some("rt");
    }
    c.default_model = model.map(str::to_string);
    c
}

/// `/sys/kernel/debug/sched/preempt` reads `none voluntary (full) lazy`: the model in
/// parentheses is the one in force.
pub fn debug_preempt(text: &str) -> Option<String> {
    text.split_whitespace()
        .find_map(|w| w.strip_prefix('(').and_then(|w| w.strip_suffix(')')))
        .map(str::to_string)
}

/// One resource limit: a number, or unlimited.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitValue {
    /// No limit.
    Unlimited,
    /// This many units (bytes for memlock, a priority for rtprio).
    Value(u64),
}

impl LimitValue {
    /// True if the limit allows at least `n`.
    pub fn allows(self, n: u64) -> bool {
        match self {
            LimitValue::Unlimited => true,
            LimitValue::Value(v) => v >= n,
        }
    }
}

impl std::fmt::Display for LimitValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LimitValue::Unlimited => f.write_str("unlimited"),
            LimitValue::Value(v) => write!(f, "{v}"),
        }
    }
}

/// A soft and a hard limit (the soft one is in force; an unprivileged process may raise it up
/// to the hard one).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Limit {
    /// In force.
    pub soft: LimitValue,
    /// Ceiling for the soft limit.
    pub hard: LimitValue,
}

/// The two limits real time needs, from `/proc/<pid>/limits`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Limits {
    /// `Max realtime priority` (RLIMIT_RTPRIO): the highest SCHED_FIFO priority allowed
    /// without CAP_SYS_NICE.
    pub rtprio: Limit,
    /// `Max locked memory` in bytes (RLIMIT_MEMLOCK): what `mlockall` may lock without
    /// CAP_IPC_LOCK.
    pub memlock: Limit,
}

/// Parses `/proc/<pid>/limits`; both rows must be there.
pub fn limits(text: &str) -> Result<Limits, Error> {
    let row = |name: &'static str| -> Result<Limit, Error> {
        let line = text
            .lines()
            .find(|l| l.starts_with(name))
            .ok_or(Error::Missing {
                what: name,
                file: "/proc/self/limits",
            })?;
        let mut cols = line[name.len()..].split_whitespace();
        let mut value = || -> Result<LimitValue, Error> {
            match cols.next() {
                Some("unlimited") => Ok(LimitValue::Unlimited),
                Some(v) => v.parse().map(LimitValue::Value).map_err(|_| Error::Parse {
                    what: name,
                    text: line.to_string(),
                }),
                None => Err(Error::Parse {
                    what: name,
                    text: line.to_string(),
                }),
            }
        };
        Ok(Limit {
            soft: value()?,
            hard: value()?,
        })
    };
    Ok(Limits {
        rtprio: row("Max realtime priority")?,
        memlock: row("Max locked memory")?,
    })
}

/// Bit of CAP_IPC_LOCK in a capability mask (`capabilities(7)`).
pub const CAP_IPC_LOCK: u32 = 14;
/// Bit of CAP_SYS_NICE.
pub const CAP_SYS_NICE: u32 = 23;

/// The effective capability mask (`CapEff:` in `/proc/<pid>/status`, hexadecimal).
pub use contactd_realtime::parse_cap_eff as cap_eff;

/// `/proc/sys/kernel/sched_rt_runtime_us`: microseconds per `sched_rt_period_us` that real-time
/// tasks may use; -1 is no throttling.
pub fn rt_runtime_us(text: &str) -> Result<i64, Error> {
    text.trim().parse().map_err(|_| Error::Parse {
        what: "sched_rt_runtime_us",
        text: text.trim().to_string(),
    })
}

/// One cpuidle state of one CPU (`/sys/devices/system/cpu/cpuN/cpuidle/stateK/`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct IdleState {
    /// `name` (`POLL`, `C1`, `C6`, ...).
    pub name: String,
    /// `latency`: exit latency in microseconds, as the driver states it.
    pub latency_us: u32,
    /// `disable` is 1.
    pub disabled: bool,
}

/// Builds an idle state from its three files' text.
pub fn idle_state(name: &str, latency: &str, disable: &str) -> Result<IdleState, Error> {
    Ok(IdleState {
        name: name.trim().to_string(),
        latency_us: latency.trim().parse().map_err(|_| Error::Parse {
            what: "cpuidle latency",
            text: latency.trim().to_string(),
        })?,
        disabled: disable.trim() == "1",
    })
}

/// `/sys/devices/system/cpu/smt/active`: 1 or 0.
pub fn smt_active(text: &str) -> Option<bool> {
    match text.trim() {
        "1" => Some(true),
        "0" => Some(false),
        _ => None,
    }
}

/// Interrupt coalescing of one NIC (the receive side is what delays a datagram).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Coalesce {
    /// Adaptive receive coalescing (the driver picks the delay by load).
    pub adaptive_rx: Option<bool>,
    /// `rx-usecs`: how long the NIC may hold a received frame before it interrupts.
    pub rx_usecs: Option<u32>,
    /// `rx-frames`: how many frames it may collect first.
    pub rx_frames: Option<u32>,
}

/// Parses `ethtool -c IFACE` output (`Adaptive RX: off  TX: off`, `rx-usecs: 3`, ...). `n/a`
/// fields stay `None`; output with none of the three fields is `None` (not supported).
pub fn ethtool_coalesce(text: &str) -> Option<Coalesce> {
    let mut c = Coalesce::default();
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("Adaptive RX:") {
            c.adaptive_rx = match rest.split_whitespace().next() {
                Some("on") => Some(true),
                Some("off") => Some(false),
                _ => None,
            };
        } else if let Some(v) = line.strip_prefix("rx-usecs:") {
            c.rx_usecs = v.trim().parse().ok();
        } else if let Some(v) = line.strip_prefix("rx-frames:") {
            c.rx_frames = v.trim().parse().ok();
        }
    }
    (c != Coalesce::default()).then_some(c)
}

/// The all-CPU line of `/proc/stat`, in clock ticks since boot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct CpuTimes {
    /// user + nice + system + irq + softirq (+ guest, already inside user).
    pub busy: u64,
    /// idle + iowait.
    pub idle: u64,
    /// Time the hypervisor ran something else while this guest wanted the CPU.
    pub steal: u64,
}

/// Parses the `cpu ` line of `/proc/stat` (`cpu user nice system idle iowait irq softirq
/// steal ...`).
pub fn proc_stat_cpu(text: &str) -> Option<CpuTimes> {
    let line = text.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .map(|w| w.parse().ok())
        .collect::<Option<_>>()?;
    let at = |i: usize| v.get(i).copied().unwrap_or(0);
    Some(CpuTimes {
        busy: at(0) + at(1) + at(2) + at(5) + at(6),
        idle: at(3) + at(4),
        steal: at(7),
    })
}

/// The 1-minute load average, the first field of `/proc/loadavg`.
pub fn loadavg_1m(text: &str) -> Option<f64> {
    text.split_whitespace().next()?.parse().ok()
}

/// True if `/proc/cpuinfo` lists the `hypervisor` CPU flag (this is a virtual machine).
pub fn cpuinfo_hypervisor(text: &str) -> bool {
    text.lines()
        .filter(|l| l.starts_with("flags"))
        .any(|l| l.split_whitespace().any(|w| w == "hypervisor"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists() {
        assert_eq!(cpu_list("0-2,5,7-8\n").unwrap(), vec![0, 1, 2, 5, 7, 8]);
        assert_eq!(cpu_list("\n").unwrap(), Vec::<u32>::new());
        assert!(cpu_list("3-1").is_err());
        assert!(cpu_list("a").is_err());
        assert!(cpu_list("0-4294967295").is_err());
    }

    #[test]
    fn isolcpus_flags_are_dropped() {
        let c = cmdline("isolcpus=managed_irq,domain,2-3 quiet").unwrap();
        assert_eq!(c.isolcpus, Some(vec![2, 3]));
    }

    #[test]
    fn init_arguments_are_ignored() {
        let c = cmdline("quiet -- isolcpus=1").unwrap();
        assert_eq!(c.isolcpus, None);
    }

    #[test]
    fn proc_stat_times() {
        let t = proc_stat_cpu("cpu  10 20 30 40 50 6 7 8 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n").unwrap();
        assert_eq!(
            t,
            CpuTimes {
                busy: 73,
                idle: 90,
                steal: 8
            }
        );
        assert_eq!(proc_stat_cpu("cpu0 1 2\n"), None);
        assert_eq!(loadavg_1m("6.76 7.03 5.07 8/188 3236\n"), Some(6.76));
    }

    #[test]
    fn debug_preempt_mode() {
        assert_eq!(
            debug_preempt("none voluntary (full) lazy\n").as_deref(),
            Some("full")
        );
        assert_eq!(debug_preempt("none voluntary full"), None);
    }

    #[test]
    fn ethtool_output_without_fields_is_none() {
        assert_eq!(ethtool_coalesce("Coalesce parameters for lo:\n"), None);
    }
}
