//! From facts, probes and measurements to checks (ok / warn / fail / unknown, each with its
//! reason and its fix) and one overall verdict for the rate. Pure: the tests feed it fixtures.

use serde::Serialize;

use crate::facts::HostFacts;
use crate::measure::{Activity, Latency};
use crate::probe::Probes;

/// p99.9 wake-up latency up to this share of the period is `ok`: the wake-up is the part of a
/// cycle the OS takes before the FRI thread even starts; parsing, the session step and the
/// reply, the network and the KRC's own jitter share the rest, and 10 % leaves them 90 %.
pub const OK_PCT: f64 = 10.0;
/// Up to this share it is `warn` (usable: a quarter of the cycle gone once a second at 1 kHz);
/// beyond it `fail`.
pub const WARN_PCT: f64 = 25.0;
/// From this rate on (a period of 2 ms or less) a kernel without full preemption and a thread
/// without SCHED_FIFO are `fail`, below it `warn`: a millisecond-long kernel section or
/// time-sharing slice is a whole cycle at 1 kHz but a tenth of one at 100 Hz.
pub const STRICT_RATE_HZ: f64 = 500.0;

/// The result of one check.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Fit for the rate.
    Ok,
    /// Could not be seen on this host; says why; does not change the verdict.
    Unknown,
    /// Works, with a risk of late answers.
    Warn,
    /// Will cost answers at this rate.
    Fail,
}

impl Status {
    /// `ok`, `warn`, `fail`, `unknown`.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Warn => "warn",
            Status::Fail => "fail",
            Status::Unknown => "unknown",
        }
    }
}

/// One check.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Check {
    /// Stable identifier (`preemption`, `isolation`, ..., `nic:<iface>`,
    /// `latency:timer:SCHED_OTHER`).
    pub id: String,
    /// Its result.
    pub status: Status,
    /// What was found, in a line.
    pub found: String,
    /// Why that status.
    pub reason: String,
    /// What to change, exactly, when not `ok`.
    pub fix: Option<String>,
    /// Counts towards the overall verdict (a SCHED_OTHER measurement does not when SCHED_FIFO
    /// is permitted and measured: the daemon should then run with `[rt] sched_fifo_priority`).
    pub counted: bool,
}

/// The overall verdict for the rate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Overall {
    /// No counted check worse than `ok`.
    Ready,
    /// Some `warn`, no `fail`.
    UsableWithRisks,
    /// At least one `fail`.
    NotReady,
}

impl Overall {
    /// `ready`, `usable with risks`, `not ready`.
    pub fn as_str(self) -> &'static str {
        match self {
            Overall::Ready => "ready",
            Overall::UsableWithRisks => "usable with risks",
            Overall::NotReady => "not ready",
        }
    }

    /// The exit status `contactd doctor` ends with (1 is kept for errors, as in every
    /// subcommand).
    pub fn exit_code(self) -> u8 {
        match self {
            Overall::Ready => 0,
            Overall::UsableWithRisks => 2,
            Overall::NotReady => 3,
        }
    }
}

/// What the verdict is given.
#[derive(Clone, Copy, Debug)]
pub struct Inputs<'a> {
    /// The host.
    pub facts: &'a HostFacts,
    /// What was tried.
    pub probes: &'a Probes,
    /// What was measured (empty with `--no-measure`).
    pub measurements: &'a [Latency],
    /// What else the host did meanwhile.
    pub activity: Option<&'a Activity>,
    /// The FRI rate.
    pub rate_hz: f64,
    /// The SCHED_FIFO priority the probe asked for.
    pub fifo_priority: u8,
    /// The CPU the FRI thread will be pinned to (`[rt] cpu`), if chosen.
    pub cpu: Option<u32>,
}

/// The whole report (`contactd doctor --json` prints it).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    /// Version of this layout (`docs/realtime.md` documents it).
    pub schema: u32,
    /// The rate judged.
    pub rate_hz: f64,
    /// One cycle, µs.
    pub period_us: f64,
    /// p99.9 latency limit for `ok`, µs ([`OK_PCT`] of the period).
    pub ok_below_us: f64,
    /// p99.9 latency limit for `warn`, µs ([`WARN_PCT`] of the period).
    pub warn_below_us: f64,
    /// The verdict.
    pub overall: Overall,
    /// Every check.
    pub checks: Vec<Check>,
    /// The facts behind them.
    pub facts: HostFacts,
    /// The probes behind them.
    pub probes: Probes,
    /// The measurements behind them.
    pub measurements: Vec<Latency>,
    /// The host's load while measuring (`/proc/stat`, `/proc/loadavg`).
    pub activity: Option<Activity>,
}

/// Judges everything.
pub fn assess(i: Inputs<'_>) -> Report {
    let period_us = 1e6 / i.rate_hz;
    let mut checks = vec![
        preemption(&i),
        virtualisation(&i),
        isolation(&i),
        cpufreq(&i),
        cpuidle(&i, period_us),
        smt(&i),
        rtprio(&i),
        memlock(&i),
        rt_throttling(&i),
    ];
    checks.extend(nics(&i));
    checks.extend(latencies(&i));
    let worst = checks
        .iter()
        .filter(|c| c.counted)
        .map(|c| c.status)
        .max()
        .unwrap_or(Status::Ok);
    let overall = match worst {
        Status::Fail => Overall::NotReady,
        Status::Warn => Overall::UsableWithRisks,
        Status::Ok | Status::Unknown => Overall::Ready,
    };
    Report {
        schema: 1,
        rate_hz: i.rate_hz,
        period_us,
        ok_below_us: period_us * OK_PCT / 100.0,
        warn_below_us: period_us * WARN_PCT / 100.0,
        overall,
        checks,
        facts: i.facts.clone(),
        probes: i.probes.clone(),
        measurements: i.measurements.to_vec(),
        activity: i.activity.cloned(),
    }
}

fn check(id: &str, status: Status, found: String, reason: &str, fix: Option<String>) -> Check {
    Check {
        id: id.to_string(),
        status,
        found,
        reason: reason.to_string(),
        fix: if status == Status::Ok { None } else { fix },
        counted: true,
    }
}

fn strict(i: &Inputs<'_>) -> bool {
    i.rate_hz >= STRICT_RATE_HZ
}

const GRUB: &str = "GRUB_CMDLINE_LINUX in /etc/default/grub, then `update-grub` (or \
                    `grub2-mkconfig -o /boot/grub2/grub.cfg`) and reboot";

fn preemption(i: &Inputs<'_>) -> Check {
    let p = &i.facts.preemption;
    let found = format!(
        "{} ({}; kernel {}{})",
        p.model,
        p.source,
        i.facts.kernel.release,
        if p.dynamic { ", PREEMPT_DYNAMIC" } else { "" }
    );
    let rt_fix = "boot a PREEMPT_RT kernel: Debian `apt install linux-image-rt-amd64`, Ubuntu \
                  `pro enable realtime-kernel`, or any Linux >= 6.12 built with \
                  CONFIG_PREEMPT_RT=y";
    let (status, reason, fix) = match p.model.as_str() {
        "rt" => (
            Status::Ok,
            "PREEMPT_RT: interrupt handlers and almost all kernel code can be preempted by a \
             SCHED_FIFO thread, so the worst case stays in the tens of microseconds",
            None,
        ),
        "full" | "lazy" => (
            Status::Warn,
            "fully preemptible but not PREEMPT_RT: interrupt handlers, softirqs and \
             spinlocked sections still run ahead of the FRI thread, worst cases of hundreds of \
             microseconds under load",
            Some(rt_fix.to_string()),
        ),
        m => {
            let dyn_fix = if p.dynamic {
                format!("; at least add `preempt=full` to {GRUB}")
            } else {
                String::new()
            };
            (
                if strict(i) && m != "unknown" {
                    Status::Fail
                } else {
                    Status::Warn
                },
                if m == "unknown" {
                    "the preemption model could not be read"
                } else {
                    "no forced preemption in the kernel: a long system call or kernel section \
                     of another task on the FRI core runs to its end, milliseconds at worst, a \
                     whole cycle at 1 kHz"
                },
                Some(format!("{rt_fix}{dyn_fix}")),
            )
        }
    };
    check("preemption", status, found, reason, fix)
}

fn virtualisation(i: &Inputs<'_>) -> Check {
    let during = i.activity.map_or(String::new(), |a| {
        format!(
            "; while measuring: {:.1} % of CPU time stolen by the hypervisor, {:.0} % busy, \
             load average {}",
            a.steal_pct,
            a.busy_pct,
            a.loadavg_1m.map_or("n/a".into(), |l| format!("{l:.2}"))
        )
    });
    if i.facts.virtual_machine {
        check(
            "virtualisation",
            Status::Warn,
            format!("a virtual machine (the `hypervisor` CPU flag){during}"),
            "the hypervisor can stop this vCPU for milliseconds whenever the host is busy, and \
             nothing inside the guest can prevent it; the measurements below include that",
            Some(
                "run contactd on a bare-metal PC next to the KRC (or pin the vCPU to a \
                 dedicated host core and give the VM real-time priority on the host)"
                    .into(),
            ),
        )
    } else {
        check(
            "virtualisation",
            Status::Ok,
            format!("bare metal (no `hypervisor` CPU flag){during}"),
            "no hypervisor can take the CPU away",
            None,
        )
    }
}

fn fmt_list(v: &[u32]) -> String {
    if v.is_empty() {
        return "none".into();
    }
    v.iter().map(u32::to_string).collect::<Vec<_>>().join(",")
}

fn isolation(i: &Inputs<'_>) -> Check {
    let f = i.facts;
    let c = &f.cmdline;
    let isolated: Vec<u32> = match &c.isolcpus {
        Some(v) if !v.is_empty() => v.clone(),
        _ => f.isolated.clone(),
    };
    let nohz = c.nohz_full.clone().unwrap_or_else(|| f.nohz_full.clone());
    let nocbs = c.rcu_nocbs.clone().unwrap_or_default();
    let found = format!(
        "isolcpus={} nohz_full={} rcu_nocbs={}{}",
        fmt_list(&isolated),
        fmt_list(&nohz),
        fmt_list(&nocbs),
        if c.threadirqs { " threadirqs" } else { "" }
    );
    let n = f.cpus.len();
    let core = i
        .cpu
        .or_else(|| isolated.last().copied())
        .or_else(|| f.cpus.last().map(|c| c.cpu))
        .unwrap_or(0);
    let others = if n > 1 {
        let o: Vec<u32> = f
            .cpus
            .iter()
            .map(|c| c.cpu)
            .filter(|&c| c != core)
            .collect();
        fmt_list(&o)
    } else {
        "0".into()
    };
    let fix = format!(
        "add `isolcpus={core} nohz_full={core} rcu_nocbs={core} irqaffinity={others}` to {GRUB}, \
         and set `[rt] cpu = {core}` in contactd.toml"
    );
    if n < 2 {
        return check(
            "isolation",
            Status::Warn,
            format!("{found}; {n} CPU online"),
            "one CPU cannot be isolated: every other task and interrupt shares it with the FRI \
             thread",
            Some("use a PC with at least two cores (four: two for the OS, one for FRI)".into()),
        );
    }
    let target: Option<u32> = i.cpu.or_else(|| isolated.last().copied());
    let Some(t) = target else {
        return check(
            "isolation",
            Status::Warn,
            found,
            "no CPU is isolated: the scheduler may put any task on the FRI thread's core and \
             its tick interrupts it every jiffy",
            Some(fix),
        );
    };
    let (iso, hz, cb) = (isolated.contains(&t), nohz.contains(&t), nocbs.contains(&t));
    let no_hz_full_built = f.kernel_config.as_ref().map(|k| k.no_hz_full);
    let missing: Vec<&str> = [(!iso, "isolcpus"), (!hz, "nohz_full"), (!cb, "rcu_nocbs")]
        .iter()
        .filter(|(m, _)| *m)
        .map(|(_, s)| *s)
        .collect();
    if missing.is_empty() {
        let mut reason =
            format!("CPU {t} is out of load balancing, tickless and free of RCU callbacks");
        if no_hz_full_built == Some(false) {
            reason.push_str(" (but the kernel lacks CONFIG_NO_HZ_FULL, so nohz_full does nothing)");
        }
        let status = if no_hz_full_built == Some(false) {
            Status::Warn
        } else {
            Status::Ok
        };
        let mut c = check("isolation", status, found, &reason, Some(fix));
        if i.cpu.is_none() {
            c.reason
                .push_str(&format!("; pin the FRI thread there: `[rt] cpu = {t}`"));
        }
        c
    } else {
        check(
            "isolation",
            Status::Warn,
            found,
            &format!(
                "CPU {t} (the FRI core) lacks {}: other tasks, the tick or RCU callbacks can \
                 run on it",
                missing.join(", ")
            ),
            Some(fix),
        )
    }
}

fn cpufreq(i: &Inputs<'_>) -> Check {
    let govs: Vec<(u32, &str)> = i
        .facts
        .cpus
        .iter()
        .filter_map(|c| c.governor.as_deref().map(|g| (c.cpu, g)))
        .collect();
    if govs.is_empty() {
        return check(
            "cpufreq",
            Status::Unknown,
            "no cpufreq driver (no scaling_governor)".into(),
            "the frequency is set by firmware or the hypervisor; nothing to set from Linux",
            Some(
                "on bare metal, set the BIOS power profile to maximum performance (and \
                 disable C-states and turbo there if latency spikes persist)"
                    .into(),
            ),
        );
    }
    let slow: Vec<String> = govs
        .iter()
        .filter(|(_, g)| *g != "performance")
        .map(|(c, g)| format!("cpu{c}={g}"))
        .collect();
    let found = govs
        .iter()
        .map(|(c, g)| format!("cpu{c}={g}"))
        .collect::<Vec<_>>()
        .join(" ");
    if slow.is_empty() {
        check(
            "cpufreq",
            Status::Ok,
            found,
            "every CPU runs the performance governor: no ramp-up after an idle period",
            None,
        )
    } else {
        check(
            "cpufreq",
            Status::Warn,
            found,
            "a non-performance governor lowers the clock while the FRI core idles between \
             datagrams and takes time to raise it again: each cycle starts slow",
            Some(
                "`cpupower frequency-set -g performance` (kept across reboots by a systemd \
                 unit or tuned's `latency-performance` profile)"
                    .into(),
            ),
        )
    }
}

fn cpuidle(i: &Inputs<'_>, period_us: f64) -> Check {
    let f = i.facts;
    let limit_us = period_us / 100.0;
    if f.cmdline.idle.as_deref() == Some("poll") {
        return check(
            "cpuidle",
            Status::Ok,
            "idle=poll".into(),
            "the CPUs never sleep (at the cost of power and heat)",
            None,
        );
    }
    let mut deep: Vec<String> = Vec::new();
    let mut any = false;
    for c in &f.cpus {
        for s in &c.idle_states {
            any = true;
            if !s.disabled && f64::from(s.latency_us) > limit_us {
                let d = format!("{}({} µs)", s.name, s.latency_us);
                if !deep.contains(&d) {
                    deep.push(d);
                }
            }
        }
    }
    let driver = f.cpuidle_driver.clone().unwrap_or_else(|| "none".into());
    if !any {
        return check(
            "cpuidle",
            Status::Ok,
            format!("cpuidle driver {driver}, no idle states"),
            "no cpuidle states: the CPUs idle with the default halt, the shallowest sleep (in a \
             VM the host decides what the physical core does)",
            None,
        );
    }
    if deep.is_empty() {
        check(
            "cpuidle",
            Status::Ok,
            format!("cpuidle driver {driver}, no enabled state deeper than {limit_us:.0} µs"),
            "no enabled idle state takes more than 1 % of the period to leave",
            None,
        )
    } else {
        check(
            "cpuidle",
            Status::Warn,
            format!("cpuidle driver {driver}, enabled: {}", deep.join(" ")),
            &format!(
                "idle states whose exit latency exceeds 1 % of the period ({limit_us:.0} µs) \
                 are enabled; the FRI core sleeps between datagrams and pays that latency on \
                 each wake-up"
            ),
            Some(format!(
                "add `intel_idle.max_cstate=1 processor.max_cstate=1` to {GRUB} (AMD: \
                 `processor.max_cstate=1`), or at run time `cpupower idle-set -D {}`",
                limit_us.floor() as u64
            )),
        )
    }
}

fn smt(i: &Inputs<'_>) -> Check {
    let f = i.facts;
    let control = f.smt_control.clone().unwrap_or_else(|| "unknown".into());
    match f.smt_active {
        Some(false) => check(
            "smt",
            Status::Ok,
            format!("SMT inactive (control: {control})"),
            "no hyperthread sibling shares the FRI core's pipeline and caches",
            None,
        ),
        Some(true) => {
            let core = i
                .cpu
                .or_else(|| f.cmdline.isolcpus.as_ref().and_then(|v| v.last().copied()));
            let isolated = f.cmdline.isolcpus.clone().unwrap_or_default();
            let sib: Option<Vec<u32>> = core.and_then(|c| {
                f.cpus
                    .iter()
                    .find(|x| x.cpu == c)
                    .and_then(|x| x.siblings.clone())
                    .map(|s| s.into_iter().filter(|&s| s != c).collect())
            });
            if let (Some(c), Some(s)) = (core, &sib)
                && s.iter().all(|x| isolated.contains(x))
            {
                return check(
                    "smt",
                    Status::Ok,
                    format!(
                        "SMT active; CPU {c}'s siblings {} are isolated too",
                        fmt_list(s)
                    ),
                    "nothing runs on the FRI core's sibling",
                    None,
                );
            }
            check(
                "smt",
                Status::Warn,
                format!("SMT active (control: {control})"),
                "a task on the FRI core's hyperthread sibling slows it down unpredictably",
                Some(format!(
                    "`echo off > /sys/devices/system/cpu/smt/control` (lasting: `nosmt` in \
                     {GRUB}), or put the sibling in isolcpus too and leave it idle"
                )),
            )
        }
        None => check(
            "smt",
            Status::Unknown,
            "no /sys/devices/system/cpu/smt/active".into(),
            "SMT state not visible",
            None,
        ),
    }
}

const LIMITS_FIX: &str = "/etc/security/limits.d/99-realtime.conf: `@realtime - rtprio 99` and \
                          `@realtime - memlock unlimited` (then `groupadd -f realtime; usermod \
                          -aG realtime $USER` and log in again); for a systemd unit \
                          `LimitRTPRIO=99` and `LimitMEMLOCK=infinity`; or `setcap \
                          cap_sys_nice,cap_ipc_lock+ep $(command -v contactd)`";

fn rtprio(i: &Inputs<'_>) -> Check {
    let f = i.facts;
    let l = f.limits.rtprio;
    let found = format!(
        "rtprio limit {}/{} (soft/hard), CAP_SYS_NICE {}; {}",
        l.soft,
        l.hard,
        if f.cap_sys_nice() {
            "effective"
        } else {
            "absent"
        },
        i.probes.sched_fifo.detail
    );
    if i.probes.sched_fifo.permitted {
        check(
            "sched_fifo",
            Status::Ok,
            found,
            "the FRI thread can run SCHED_FIFO (`[rt] sched_fifo_priority`) and then preempts \
             every time-shared task",
            None,
        )
    } else {
        check(
            "sched_fifo",
            if strict(i) {
                Status::Fail
            } else {
                Status::Warn
            },
            found,
            "SCHED_FIFO is refused, so the FRI thread time-shares its core with every other \
             task and waits behind them",
            Some(LIMITS_FIX.into()),
        )
    }
}

fn memlock(i: &Inputs<'_>) -> Check {
    let f = i.facts;
    let l = f.limits.memlock;
    let found = format!(
        "memlock limit {}/{} bytes (soft/hard), CAP_IPC_LOCK {}; {}",
        l.soft,
        l.hard,
        if f.cap_ipc_lock() {
            "effective"
        } else {
            "absent"
        },
        i.probes.mlock.detail
    );
    if f.cap_ipc_lock() || l.soft == crate::parse::LimitValue::Unlimited {
        check(
            "memlock",
            Status::Ok,
            found,
            "`mlockall` (`[rt] mlockall = true`) can lock the whole daemon, so no page fault \
             stalls the FRI loop",
            None,
        )
    } else {
        check(
            "memlock",
            Status::Warn,
            found,
            "`mlockall(MCL_CURRENT | MCL_FUTURE)` locks every mapping of the daemon (each \
             thread's stack included), more than a finite memlock limit allows; without it a \
             page fault can stall the FRI loop for milliseconds",
            Some(LIMITS_FIX.into()),
        )
    }
}

fn rt_throttling(i: &Inputs<'_>) -> Check {
    match i.facts.rt_runtime_us {
        Some(-1) => check(
            "rt_throttling",
            Status::Ok,
            "sched_rt_runtime_us = -1 (no throttling)".into(),
            "real-time threads are never throttled (a runaway one can starve its CPU)",
            None,
        ),
        Some(v) if v >= 900_000 => check(
            "rt_throttling",
            Status::Ok,
            format!("sched_rt_runtime_us = {v} per 1 s"),
            "real-time threads may use at least 90 % of each second; the FRI thread uses a few \
             percent",
            None,
        ),
        Some(v) => check(
            "rt_throttling",
            Status::Warn,
            format!("sched_rt_runtime_us = {v} per 1 s"),
            "real-time threads are throttled early; a busy second could stop the FRI thread",
            Some("`sysctl -w kernel.sched_rt_runtime_us=950000` (lasting: /etc/sysctl.d/)".into()),
        ),
        None => check(
            "rt_throttling",
            Status::Unknown,
            "no /proc/sys/kernel/sched_rt_runtime_us".into(),
            "RT throttling not visible",
            None,
        ),
    }
}

fn nics(i: &Inputs<'_>) -> Vec<Check> {
    if i.facts.nics.is_empty() {
        return vec![check(
            "nic",
            Status::Unknown,
            "no network interface with a device".into(),
            "no NIC visible to judge",
            None,
        )];
    }
    i.facts
        .nics
        .iter()
        .map(|n| {
            let id = format!("nic:{}", n.name);
            let driver = n.driver.clone().unwrap_or_else(|| "unknown driver".into());
            let fix = format!(
                "`ethtool -C {} adaptive-rx off rx-usecs 0 rx-frames 1` (lasting: a \
                 NetworkManager `ethtool.coalesce-rx-usecs 0` setting or a udev rule), and \
                 point its IRQ away from the FRI core (`/proc/irq/N/smp_affinity_list`)",
                n.name
            );
            match n.coalesce {
                None => check(
                    &id,
                    Status::Unknown,
                    format!("{} ({driver}): coalescing {}", n.name, n.coalesce_source),
                    "interrupt coalescing not visible",
                    Some(fix),
                ),
                Some(c) => {
                    let found = format!(
                        "{} ({driver}): adaptive-rx {}, rx-usecs {}, rx-frames {} ({})",
                        n.name,
                        c.adaptive_rx
                            .map_or("n/a", |a| if a { "on" } else { "off" }),
                        c.rx_usecs.map_or("n/a".into(), |v| v.to_string()),
                        c.rx_frames.map_or("n/a".into(), |v| v.to_string()),
                        n.coalesce_source
                    );
                    if c.adaptive_rx == Some(true) || c.rx_usecs.is_some_and(|v| v > 0) {
                        check(
                            &id,
                            Status::Warn,
                            found,
                            "the NIC holds received frames back to batch interrupts: every \
                             FRI datagram waits up to rx-usecs before the FRI thread wakes",
                            Some(fix),
                        )
                    } else {
                        check(
                            &id,
                            Status::Ok,
                            found,
                            "each received frame interrupts at once",
                            None,
                        )
                    }
                }
            }
        })
        .collect()
}

fn latencies(i: &Inputs<'_>) -> Vec<Check> {
    let fifo_measured = i
        .measurements
        .iter()
        .any(|m| m.policy.starts_with("SCHED_FIFO"));
    i.measurements
        .iter()
        .map(|m| {
            let id = format!("latency:{}:{}", m.kind, m.policy.replace(' ', "_"));
            let what = if m.kind == "timer" {
                "timer wake-up (clock_nanosleep)"
            } else {
                "UDP receive on loopback"
            };
            let ok_us = m.period_us * OK_PCT / 100.0;
            let warn_us = m.period_us * WARN_PCT / 100.0;
            let found = format!(
                "{what}, {}: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs over {} \
                 wake-ups; {} missed cycles{}",
                m.policy,
                m.p50_us,
                m.p99_us,
                m.p999_us,
                m.max_us,
                m.samples,
                m.missed_cycles,
                if m.kind == "udp" {
                    format!(", {} lost", m.lost)
                } else {
                    String::new()
                }
            );
            let mut status = if m.samples == 0 {
                Status::Fail
            } else if m.p999_us <= ok_us {
                Status::Ok
            } else if m.p999_us <= warn_us {
                Status::Warn
            } else {
                Status::Fail
            };
            let late = m.max_us >= m.period_us || m.missed_cycles > 0 || m.lost > 0;
            if late && status == Status::Ok {
                status = Status::Warn;
            }
            let reason = format!(
                "p99.9 against the budget of one cycle ({:.0} µs): ok up to {OK_PCT} % \
                 ({ok_us:.0} µs), warn up to {WARN_PCT} % ({warn_us:.0} µs), fail beyond{}",
                m.period_us,
                if late {
                    "; at least one wake-up came a whole cycle late or never (an FRI answer \
                     would have been missed)"
                } else {
                    ""
                }
            );
            let fix = if m.policy == "SCHED_OTHER" {
                "run the FRI thread SCHED_FIFO (`[rt] sched_fifo_priority = 80`) and apply the \
                 fixes above"
            } else {
                "apply the fixes above (PREEMPT_RT, isolated core, no deep C-states, bare metal); \
                 re-run `contactd doctor`"
            };
            let mut c = check(&id, status, found, &reason, Some(fix.into()));
            if fifo_measured && m.policy == "SCHED_OTHER" {
                c.counted = false;
                c.reason.push_str(
                    "; for reference only: SCHED_FIFO is permitted here and measured too",
                );
            }
            c
        })
        .collect()
}
