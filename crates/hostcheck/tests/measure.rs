//! Real measurements, short: they prove the threads run, count and stop, never how fast this
//! host is (a VM stalls for milliseconds; no latency value is asserted).

use std::time::Duration;

use contactd_hostcheck::{Options, Plan, Policy, measure, probe};

fn plan(policy: Policy) -> Plan {
    Plan {
        rate_hz: 1000.0,
        duration: Duration::from_millis(300),
        policy,
        cpu: None,
    }
}

fn assert_consistent(l: &contactd_hostcheck::Latency) {
    assert!(l.samples > 0, "{}: no wake-up recorded", l.kind);
    // 300 grid points; a stall folds several into one wake-up, never adds one.
    assert!(l.samples <= 301, "{}: {} samples", l.kind, l.samples);
    assert_eq!(l.histogram.iter().map(|b| b.count).sum::<u64>(), l.samples);
    assert_eq!(l.histogram.len(), 7);
    assert!(l.p50_us <= l.p99_us && l.p99_us <= l.p999_us && l.p999_us <= l.max_us);
    assert_eq!(l.period_us, 1000.0);
}

#[test]
fn timer_and_udp_count_their_wake_ups() {
    let t = measure::timer(&plan(Policy::Other)).unwrap();
    assert_eq!(t.kind, "timer");
    assert_eq!(t.lost, 0);
    assert_consistent(&t);
    let u = measure::udp(&plan(Policy::Other)).unwrap();
    assert_eq!(u.kind, "udp");
    assert_eq!(u.policy, "SCHED_OTHER");
    assert_consistent(&u);
}

#[test]
fn fifo_is_measured_when_permitted_and_refused_cleanly_otherwise() {
    let permitted = probe::run(10).sched_fifo.permitted;
    let r = measure::timer(&plan(Policy::Fifo(10)));
    if permitted {
        let t = r.unwrap();
        assert_eq!(t.policy, "SCHED_FIFO 10");
        assert_consistent(&t);
    } else {
        assert!(r.unwrap_err().to_string().contains("SCHED_FIFO"));
    }
}

#[test]
fn pinning_to_a_missing_cpu_is_an_error() {
    let mut p = plan(Policy::Other);
    p.cpu = Some(100_000);
    assert!(measure::timer(&p).is_err());
}

#[test]
fn checks_only_on_this_host() {
    let r = contactd_hostcheck::examine(&Options {
        rate_hz: 1000.0,
        duration: Duration::from_millis(10),
        measure: false,
        fifo_priority: 10,
        cpu: None,
    })
    .unwrap();
    assert!(r.measurements.is_empty());
    assert!(r.checks.iter().any(|c| c.id == "preemption"));
    assert!(
        r.checks
            .iter()
            .all(|c| c.status == contactd_hostcheck::Status::Ok || !c.reason.is_empty())
    );
}
