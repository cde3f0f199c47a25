//! The host's facts, read from a root directory: `/` on a live host, a recorded tree
//! (`tests/fixtures/<host>/proc/...`, `.../sys/...`) in the tests. This is the only module that
//! reads the files the checks judge (the examination itself reads `/proc/stat` and
//! `/proc/loadavg` around the measurements); the parsing is in [`crate::parse`].

use std::io::Read;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::Error;
use crate::parse::{self, Cmdline, Coalesce, IdleState, KernelBuild, KernelConfig, Limits};

/// How preemptible the kernel is, and how we know.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Preemption {
    /// `rt`, `full`, `lazy`, `voluntary`, `none`, or `unknown`.
    pub model: String,
    /// Where the model was read: `/sys/kernel/realtime`, `uname -v`, `preempt=`,
    /// `/sys/kernel/debug/sched/preempt`, or the kernel config's default.
    pub source: String,
    /// The kernel is PREEMPT_DYNAMIC (the model can change at boot without a new kernel).
    pub dynamic: bool,
}

/// One CPU as the scheduler sees it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Cpu {
    /// Its number.
    pub cpu: u32,
    /// `cpufreq/scaling_governor`, if a cpufreq driver is loaded.
    pub governor: Option<String>,
    /// Its cpuidle states, shallowest first (empty without a cpuidle driver).
    pub idle_states: Vec<IdleState>,
    /// `topology/thread_siblings_list`: itself and its SMT siblings.
    pub siblings: Option<Vec<u32>>,
}

/// One network interface with a device behind it (virtual ones, `lo` included, are skipped).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Nic {
    /// Interface name.
    pub name: String,
    /// Its driver (`device/driver` link), if visible.
    pub driver: Option<String>,
    /// Its interrupt coalescing, if visible (filled by [`crate::nic::read_coalesce`] on a live
    /// host, from `ethtool-c-<name>.txt` in a recorded tree).
    pub coalesce: Option<Coalesce>,
    /// How `coalesce` was read (`ETHTOOL_GCOALESCE ioctl`, `ethtool -c`), or why it was not.
    pub coalesce_source: String,
}

/// Everything the checks look at, parsed.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct HostFacts {
    /// `/proc/version`.
    pub kernel: KernelBuild,
    /// The kernel build config, when `/boot/config-<release>` or `/proc/config.gz` is there.
    pub kernel_config: Option<KernelConfig>,
    /// The preemption model in force.
    pub preemption: Preemption,
    /// `/proc/cmdline`.
    pub cmdline: Cmdline,
    /// `/sys/devices/system/cpu/isolated`.
    pub isolated: Vec<u32>,
    /// `/sys/devices/system/cpu/nohz_full` (absent without CONFIG_NO_HZ_FULL).
    pub nohz_full: Vec<u32>,
    /// Online CPUs, each with its frequency governor, idle states and siblings.
    pub cpus: Vec<Cpu>,
    /// `/sys/devices/system/cpu/cpuidle/current_driver` (`none`: the CPU idles with the
    /// architecture's default, a halt).
    pub cpuidle_driver: Option<String>,
    /// `/sys/devices/system/cpu/smt/active`.
    pub smt_active: Option<bool>,
    /// `/sys/devices/system/cpu/smt/control` (`on`, `off`, `forceoff`, `notsupported`, ...).
    pub smt_control: Option<String>,
    /// `/proc/self/limits` of the process that read it.
    pub limits: Limits,
    /// `CapEff` of `/proc/self/status`.
    pub cap_eff: Option<u64>,
    /// `/proc/sys/kernel/sched_rt_runtime_us`.
    pub rt_runtime_us: Option<i64>,
    /// Network interfaces with a device.
    pub nics: Vec<Nic>,
    /// `/proc/cpuinfo` has the `hypervisor` flag: a virtual machine.
    pub virtual_machine: bool,
}

impl HostFacts {
    /// True if CAP_SYS_NICE is effective.
    pub fn cap_sys_nice(&self) -> bool {
        self.cap_eff
            .is_some_and(|c| c & (1 << parse::CAP_SYS_NICE) != 0)
    }

    /// True if CAP_IPC_LOCK is effective.
    pub fn cap_ipc_lock(&self) -> bool {
        self.cap_eff
            .is_some_and(|c| c & (1 << parse::CAP_IPC_LOCK) != 0)
    }
}

/// Reads the facts under `root` (`/` for this host). Missing optional files are `None`/empty
/// (a VM has no cpufreq, a non-RT kernel no `/sys/kernel/realtime`); a missing
/// `/proc/version`, `/proc/cmdline` or `/proc/self/limits` is an error.
pub fn read(root: &Path) -> Result<HostFacts, Error> {
    let r = Root(root.to_path_buf());
    let version = r.required("proc/version")?;
    let kernel = parse::kernel_build(&version);
    let kernel_config = r.kernel_config(&kernel.release);
    let cmdline = parse::cmdline(&r.required("proc/cmdline")?)?;
    let preemption = preemption(
        &kernel,
        kernel_config.as_ref(),
        &cmdline,
        r.optional("sys/kernel/realtime").as_deref(),
        r.optional("sys/kernel/debug/sched/preempt").as_deref(),
    );
    let cpu_dir = "sys/devices/system/cpu";
    let list = |name: &str| -> Result<Vec<u32>, Error> {
        match r.optional(&format!("{cpu_dir}/{name}")) {
            Some(t) => parse::cpu_list(&t),
            None => Ok(Vec::new()),
        }
    };
    let online = list("online")?;
    let mut cpus = Vec::with_capacity(online.len());
    for &cpu in &online {
        cpus.push(r.cpu(cpu)?);
    }
    let limits = parse::limits(&r.required("proc/self/limits")?)?;
    Ok(HostFacts {
        kernel,
        kernel_config,
        preemption,
        cmdline,
        isolated: list("isolated")?,
        nohz_full: list("nohz_full")?,
        cpus,
        cpuidle_driver: r.trimmed(&format!("{cpu_dir}/cpuidle/current_driver")),
        smt_active: r
            .optional(&format!("{cpu_dir}/smt/active"))
            .and_then(|t| parse::smt_active(&t)),
        smt_control: r.trimmed(&format!("{cpu_dir}/smt/control")),
        limits,
        cap_eff: r
            .optional("proc/self/status")
            .and_then(|s| parse::cap_eff(&s)),
        rt_runtime_us: match r.optional("proc/sys/kernel/sched_rt_runtime_us") {
            Some(t) => Some(parse::rt_runtime_us(&t)?),
            None => None,
        },
        nics: r.nics(),
        virtual_machine: r
            .optional("proc/cpuinfo")
            .is_some_and(|t| parse::cpuinfo_hypervisor(&t)),
    })
}

/// The model in force, from the most direct evidence available.
pub fn preemption(
    kernel: &KernelBuild,
    config: Option<&KernelConfig>,
    cmdline: &Cmdline,
    realtime: Option<&str>,
    debug_preempt: Option<&str>,
) -> Preemption {
    let dynamic = kernel.preempt_dynamic || config.is_some_and(|c| c.preempt_dynamic);
    let (model, source) = if realtime.is_some_and(|t| t.trim() == "1") {
        ("rt".to_string(), "/sys/kernel/realtime".to_string())
    } else if kernel.preempt_rt || config.is_some_and(|c| c.preempt_rt) {
        ("rt".to_string(), "uname -v (PREEMPT_RT)".to_string())
    } else if let Some(m) = debug_preempt.and_then(parse::debug_preempt) {
        (m, "/sys/kernel/debug/sched/preempt".to_string())
    } else if let (true, Some(m)) = (dynamic, cmdline.preempt.as_ref()) {
        (m.clone(), "preempt= on the kernel command line".to_string())
    } else if let Some(m) = config.and_then(|c| c.default_model.clone()) {
        (
            m,
            "the kernel config's default (CONFIG_PREEMPT_*)".to_string(),
        )
    } else if kernel.preempt && !dynamic {
        ("full".to_string(), "uname -v (PREEMPT)".to_string())
    } else {
        (
            "unknown".to_string(),
            "no kernel config, debugfs or preempt= to read it from".to_string(),
        )
    };
    Preemption {
        model,
        source,
        dynamic,
    }
}

struct Root(PathBuf);

impl Root {
    fn path(&self, rel: &str) -> PathBuf {
        self.0.join(rel)
    }

    fn optional(&self, rel: &str) -> Option<String> {
        std::fs::read_to_string(self.path(rel)).ok()
    }

    fn trimmed(&self, rel: &str) -> Option<String> {
        self.optional(rel).map(|t| t.trim().to_string())
    }

    fn required(&self, rel: &str) -> Result<String, Error> {
        let path = self.path(rel);
        std::fs::read_to_string(&path).map_err(|source| Error::Read { path, source })
    }

    fn kernel_config(&self, release: &str) -> Option<KernelConfig> {
        if let Some(t) = self.optional(&format!("boot/config-{release}")) {
            return Some(parse::kernel_config(&t));
        }
        let file = std::fs::File::open(self.path("proc/config.gz")).ok()?;
        // The config is a few hundred KiB; a cap keeps a corrupt file from filling memory.
        let mut text = String::new();
        flate2::read::GzDecoder::new(file)
            .take(16 << 20)
            .read_to_string(&mut text)
            .ok()?;
        Some(parse::kernel_config(&text))
    }

    fn cpu(&self, cpu: u32) -> Result<Cpu, Error> {
        let dir = format!("sys/devices/system/cpu/cpu{cpu}");
        let mut idle_states = Vec::new();
        for k in 0.. {
            let s = format!("{dir}/cpuidle/state{k}");
            let Some(name) = self.optional(&format!("{s}/name")) else {
                break;
            };
            let latency = self.optional(&format!("{s}/latency")).unwrap_or_default();
            let disable = self.optional(&format!("{s}/disable")).unwrap_or_default();
            idle_states.push(parse::idle_state(&name, &latency, &disable)?);
        }
        let siblings = match self.optional(&format!("{dir}/topology/thread_siblings_list")) {
            Some(t) => Some(parse::cpu_list(&t)?),
            None => None,
        };
        Ok(Cpu {
            cpu,
            governor: self.trimmed(&format!("{dir}/cpufreq/scaling_governor")),
            idle_states,
            siblings,
        })
    }

    fn nics(&self) -> Vec<Nic> {
        let Ok(dir) = std::fs::read_dir(self.path("sys/class/net")) else {
            return Vec::new();
        };
        let mut names: Vec<String> = dir
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| self.path(&format!("sys/class/net/{n}/device")).exists())
            .collect();
        names.sort();
        names
            .into_iter()
            .map(|name| {
                let driver =
                    std::fs::read_link(self.path(&format!("sys/class/net/{name}/device/driver")))
                        .ok()
                        .and_then(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()));
                let recorded = self
                    .optional(&format!("ethtool-c-{name}.txt"))
                    .and_then(|t| parse::ethtool_coalesce(&t));
                let coalesce_source = if recorded.is_some() {
                    "ethtool -c (recorded)".to_string()
                } else {
                    "not read".to_string()
                };
                Nic {
                    name,
                    driver,
                    coalesce: recorded,
                    coalesce_source,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(
        version: &str,
        cmdline: &str,
        realtime: Option<&str>,
        debug: Option<&str>,
    ) -> (String, String) {
        let p = preemption(
            &parse::kernel_build(version),
            None,
            &parse::cmdline(cmdline).unwrap(),
            realtime,
            debug,
        );
        (p.model, p.source)
    }

    #[test]
    fn the_most_direct_evidence_wins() {
        let dynamic = "Linux version 6.8.0 (b@h) (gcc) #1 SMP PREEMPT_DYNAMIC Fri";
        assert_eq!(model(dynamic, "quiet", Some("1\n"), None).0, "rt");
        let (m, src) = model(
            dynamic,
            "preempt=voluntary",
            None,
            Some("none voluntary (full) lazy"),
        );
        assert_eq!((m.as_str(), src.contains("debug")), ("full", true));
        assert_eq!(model(dynamic, "preempt=full", None, None).0, "full");
        assert_eq!(model(dynamic, "quiet", None, None).0, "unknown");
        let classic = "Linux version 5.15.0 (b@h) (gcc) #1 SMP PREEMPT Tue";
        assert_eq!(model(classic, "quiet", None, None).0, "full");
        // preempt= means nothing to a kernel without PREEMPT_DYNAMIC.
        let plain = "Linux version 5.10.0 (b@h) (gcc) #1 SMP Debian";
        assert_eq!(model(plain, "preempt=full", None, None).0, "unknown");
        let rt = "Linux version 6.12.43+deb13-rt-amd64 (d@l) (gcc) #1 SMP PREEMPT_RT Debian";
        assert_eq!(model(rt, "", None, None).0, "rt");
    }
}
