//! The parsers and the verdict on recorded `/proc` and `/sys` trees: `this-vm` is this
//! project's VM as it was, `rt-isolated` and `desktop-powersave` are hand-made hosts at the two
//! ends (see each tree's README.md).

use std::path::PathBuf;

use contactd_hostcheck::facts::{self, HostFacts};
use contactd_hostcheck::parse::{self, LimitValue};
use contactd_hostcheck::probe::{Probe, Probes};
use contactd_hostcheck::verdict::{self, Inputs, Overall, Report, Status};
use contactd_hostcheck::{Latency, measure::Bucket};

fn root(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn read(name: &str) -> HostFacts {
    facts::read(&root(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn probes(permitted: bool) -> Probes {
    let p = |what: &str| Probe {
        permitted,
        detail: format!("{what} (fixture)"),
    };
    Probes {
        sched_fifo: p("SCHED_FIFO"),
        mlock: p("mlock"),
    }
}

fn assess(f: &HostFacts, probes: &Probes, m: &[Latency], rate: f64, cpu: Option<u32>) -> Report {
    verdict::assess(Inputs {
        facts: f,
        probes,
        measurements: m,
        activity: None,
        rate_hz: rate,
        fifo_priority: 80,
        cpu,
    })
}

fn status(r: &Report, id: &str) -> Status {
    r.checks
        .iter()
        .find(|c| c.id == id)
        .unwrap_or_else(|| panic!("no check {id}"))
        .status
}

#[test]
fn this_vm_as_recorded() {
    let f = read("this-vm");
    assert_eq!(f.kernel.release, "6.18.44-fc-v4990");
    assert!(f.kernel.preempt_dynamic && !f.kernel.preempt_rt);
    // No debugfs, no preempt=: the model comes from the recorded /proc/config.gz.
    let cfg = f.kernel_config.as_ref().expect("config.gz decompressed");
    assert_eq!(cfg.default_model.as_deref(), Some("none"));
    assert_eq!(cfg.hz, Some(250));
    assert!(!cfg.no_hz_full);
    assert_eq!(f.preemption.model, "none");
    assert!(f.preemption.dynamic);
    assert_eq!(f.cmdline.isolcpus, None);
    assert_eq!(f.cmdline.preempt, None);
    // The VM's init arguments after "--" are not kernel parameters.
    assert!(!f.cmdline.threadirqs);
    assert!(f.isolated.is_empty() && f.nohz_full.is_empty());
    assert_eq!(f.cpus.len(), 2);
    assert!(
        f.cpus
            .iter()
            .all(|c| c.governor.is_none() && c.idle_states.is_empty())
    );
    assert_eq!(f.cpus[1].siblings, Some(vec![1]));
    assert_eq!(f.cpuidle_driver.as_deref(), Some("none"));
    assert_eq!(f.smt_active, Some(false));
    assert_eq!(f.smt_control.as_deref(), Some("notsupported"));
    assert_eq!(f.limits.rtprio.soft, LimitValue::Value(0));
    assert_eq!(f.limits.memlock.soft, LimitValue::Value(8 * 1024 * 1024));
    assert!(f.cap_sys_nice() && f.cap_ipc_lock(), "recorded as root");
    assert_eq!(f.rt_runtime_us, Some(950_000));
    assert!(f.virtual_machine);
    assert_eq!(f.nics.len(), 1, "lo has no device and is skipped");
    assert_eq!(f.nics[0].name, "eth0");
    assert_eq!(f.nics[0].driver.as_deref(), Some("virtio_net"));
    assert_eq!(f.nics[0].coalesce, None, "no ethtool output was recorded");

    let r = assess(&f, &probes(true), &[], 1000.0, None);
    assert_eq!(status(&r, "preemption"), Status::Fail);
    assert_eq!(status(&r, "virtualisation"), Status::Warn);
    assert_eq!(status(&r, "isolation"), Status::Warn);
    assert_eq!(status(&r, "cpufreq"), Status::Unknown);
    assert_eq!(status(&r, "sched_fifo"), Status::Ok);
    assert_eq!(
        status(&r, "memlock"),
        Status::Ok,
        "CAP_IPC_LOCK lifts the limit"
    );
    assert_eq!(status(&r, "nic:eth0"), Status::Unknown);
    assert_eq!(r.overall, Overall::NotReady);
    // At 100 Hz a non-preemptible kernel is a risk, not a certain loss.
    let slow = assess(&f, &probes(true), &[], 100.0, None);
    assert_eq!(status(&slow, "preemption"), Status::Warn);
    assert_eq!(slow.overall, Overall::UsableWithRisks);
}

#[test]
fn rt_host_with_an_isolated_core_is_ready() {
    let f = read("rt-isolated");
    assert!(f.kernel.preempt_rt);
    assert_eq!(f.kernel.release, "6.12.43+deb13-rt-amd64");
    assert_eq!(f.preemption.model, "rt");
    assert_eq!(f.preemption.source, "/sys/kernel/realtime");
    let c = &f.cmdline;
    assert_eq!(
        c.isolcpus,
        Some(vec![3]),
        "managed_irq,domain flags dropped"
    );
    assert_eq!(c.nohz_full, Some(vec![3]));
    assert_eq!(c.rcu_nocbs, Some(vec![3]));
    assert_eq!(c.irqaffinity, Some(vec![0, 1, 2]));
    assert!(c.threadirqs && c.nosmt);
    assert_eq!(c.intel_idle_max_cstate, Some(1));
    assert_eq!(c.processor_max_cstate, Some(1));
    assert_eq!(f.isolated, vec![3]);
    assert_eq!(f.nohz_full, vec![3]);
    assert_eq!(f.cpus.len(), 4);
    assert!(
        f.cpus
            .iter()
            .all(|c| c.governor.as_deref() == Some("performance"))
    );
    let states = &f.cpus[3].idle_states;
    assert_eq!(states.len(), 6);
    assert_eq!(states[4].name, "C6");
    assert_eq!(states[4].latency_us, 85);
    assert!(states[4].disabled && !states[1].disabled);
    assert_eq!(f.limits.rtprio.soft, LimitValue::Value(99));
    assert_eq!(f.limits.memlock.soft, LimitValue::Unlimited);
    assert!(!f.cap_sys_nice() && !f.cap_ipc_lock());
    assert!(!f.virtual_machine);
    let nic = &f.nics[0];
    assert_eq!(nic.driver.as_deref(), Some("e1000e"));
    let co = nic.coalesce.expect("recorded ethtool -c");
    assert_eq!(
        (co.adaptive_rx, co.rx_usecs, co.rx_frames),
        (Some(false), Some(0), None)
    );

    let r = assess(&f, &probes(true), &[], 1000.0, Some(3));
    for c in &r.checks {
        assert_eq!(c.status, Status::Ok, "{}: {} ({})", c.id, c.found, c.reason);
        assert!(c.fix.is_none());
    }
    assert_eq!(r.overall, Overall::Ready);
    assert_eq!(r.overall.exit_code(), 0);
    // The FRI thread pinned to a core that is not isolated: a warning that names the fix.
    let r = assess(&f, &probes(true), &[], 1000.0, Some(1));
    assert_eq!(status(&r, "isolation"), Status::Warn);
    assert_eq!(r.overall, Overall::UsableWithRisks);
}

#[test]
fn stock_desktop_is_not_ready_and_says_why() {
    let f = read("desktop-powersave");
    assert!(!f.kernel.preempt_rt && f.kernel.preempt_dynamic);
    assert_eq!(f.preemption.model, "voluntary");
    assert!(f.preemption.source.contains("kernel config"));
    assert_eq!(f.kernel_config.as_ref().and_then(|k| k.hz), Some(1000));
    assert!(f.nohz_full.is_empty(), "\"(null)\" is an empty mask");
    assert_eq!(f.cpus[0].siblings, Some(vec![0, 2]));
    assert_eq!(
        f.cpus[0].idle_states.last().map(|s| s.latency_us),
        Some(2600)
    );
    assert_eq!(f.limits.rtprio.soft, LimitValue::Value(0));
    let co = f.nics[0].coalesce.expect("recorded ethtool -c");
    assert_eq!((co.adaptive_rx, co.rx_usecs), (Some(true), Some(3)));

    let r = assess(&f, &probes(false), &[], 1000.0, None);
    let fix = |id: &str| {
        r.checks
            .iter()
            .find(|c| c.id == id)
            .and_then(|c| c.fix.clone())
            .unwrap_or_default()
    };
    assert_eq!(status(&r, "preemption"), Status::Fail);
    assert!(
        fix("preemption").contains("preempt=full"),
        "dynamic kernel: boot option"
    );
    assert_eq!(status(&r, "cpufreq"), Status::Warn);
    assert!(fix("cpufreq").contains("cpupower frequency-set -g performance"));
    assert_eq!(status(&r, "cpuidle"), Status::Warn);
    assert!(fix("cpuidle").contains("intel_idle.max_cstate=1"));
    assert_eq!(status(&r, "smt"), Status::Warn);
    assert_eq!(status(&r, "sched_fifo"), Status::Fail);
    assert!(fix("sched_fifo").contains("@realtime - rtprio 99"));
    assert!(fix("sched_fifo").contains("LimitRTPRIO=99"));
    assert!(fix("sched_fifo").contains("setcap cap_sys_nice,cap_ipc_lock+ep"));
    assert_eq!(status(&r, "memlock"), Status::Warn);
    assert!(fix("memlock").contains("memlock unlimited"));
    assert!(fix("memlock").contains("LimitMEMLOCK=infinity"));
    assert_eq!(status(&r, "nic:enp3s0"), Status::Warn);
    assert!(fix("nic:enp3s0").contains("ethtool -C enp3s0 adaptive-rx off rx-usecs 0"));
    assert!(fix("isolation").contains("isolcpus=3 nohz_full=3 rcu_nocbs=3 irqaffinity=0,1,2"));
    assert_eq!(r.overall, Overall::NotReady);
    assert_eq!(r.overall.exit_code(), 3);
    // The JSON form carries every check and the facts behind them.
    let v: serde_json::Value = serde_json::to_value(&r).unwrap();
    assert_eq!(v["overall"], "not_ready");
    assert_eq!(v["schema"], 1);
    assert!(v["checks"].as_array().is_some_and(|a| a.len() >= 10));
    assert_eq!(v["facts"]["limits"]["rtprio"]["soft"]["value"], 0);
}

fn latency(policy: &str, p999_us: f64, max_us: f64, missed: u64) -> Latency {
    Latency {
        kind: "timer".into(),
        policy: policy.into(),
        cpu: None,
        rate_hz: 1000.0,
        period_us: 1000.0,
        duration_s: 10.0,
        samples: 10_000,
        missed_cycles: missed,
        lost: 0,
        p50_us: 5.0,
        p99_us: p999_us / 2.0,
        p999_us,
        max_us,
        mean_us: 6.0,
        histogram: vec![Bucket {
            below_pct_of_period: None,
            below_us: None,
            count: 10_000,
        }],
    }
}

#[test]
fn latency_against_the_cycle_budget() {
    let f = read("rt-isolated");
    let p = probes(true);
    let judge = |m: Vec<Latency>| assess(&f, &p, &m, 1000.0, Some(3));
    let r = judge(vec![latency("SCHED_FIFO 80", 40.0, 90.0, 0)]);
    assert_eq!(r.overall, Overall::Ready);
    // p99.9 between 10 % and 25 % of the period: a risk.
    let r = judge(vec![latency("SCHED_FIFO 80", 180.0, 400.0, 0)]);
    assert_eq!(r.overall, Overall::UsableWithRisks);
    // Beyond a quarter of the period: not ready.
    let r = judge(vec![latency("SCHED_FIFO 80", 300.0, 900.0, 0)]);
    assert_eq!(r.overall, Overall::NotReady);
    // A good p99.9 but one wake-up a whole cycle late: an answer would have been missed.
    let r = judge(vec![latency("SCHED_FIFO 80", 40.0, 1500.0, 1)]);
    assert_eq!(r.overall, Overall::UsableWithRisks);
    // SCHED_OTHER is reported but not counted when SCHED_FIFO was measured too.
    let r = judge(vec![
        latency("SCHED_OTHER", 5000.0, 9000.0, 30),
        latency("SCHED_FIFO 80", 40.0, 90.0, 0),
    ]);
    let other = r
        .checks
        .iter()
        .find(|c| c.id == "latency:timer:SCHED_OTHER")
        .unwrap();
    assert_eq!(other.status, Status::Fail);
    assert!(!other.counted);
    assert_eq!(r.overall, Overall::Ready);
}

#[test]
fn bad_files_are_errors_not_panics() {
    assert!(parse::limits("Max realtime priority     x    0\nMax locked memory 1 1\n").is_err());
    assert!(parse::limits("Max locked memory 1 1\n").is_err());
    assert!(parse::cmdline("isolcpus=3-1").is_err());
    assert!(parse::rt_runtime_us("lots").is_err());
    assert!(parse::idle_state("C1", "", "0").is_err());
    assert!(facts::read(&root("no-such-host")).is_err());
}
