//! Real-time by default (issue 20): a daemon with no `[rt]` section asks for SCHED_FIFO 80 on
//! its FRI thread and `mlockall`; where the process may, the kernel shows the thread running
//! SCHED_FIFO 80; where it may not, the status query names the cause and the fix. The opt-out
//! leaves the thread SCHED_OTHER.

use std::time::Duration;

use contactd_daemon::Daemon;
use contactd_realtime::{Privileges, Refusal};
use contactd_tests::{loopback_config, loopback_raw, valid};

/// (policy, rt_priority) of this process's thread named `name`, from `/proc/self/task/*/stat`
/// (fields 41 and 40, `proc(5)`).
fn thread_policy(name: &str) -> Option<(u32, u32)> {
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let path = task.ok()?.path();
        let Ok(comm) = std::fs::read_to_string(path.join("comm")) else {
            continue;
        };
        if comm.trim() != name {
            continue;
        }
        let stat = std::fs::read_to_string(path.join("stat")).ok()?;
        // Fields after the parenthesised comm start at field 3.
        let rest: Vec<&str> = stat[stat.rfind(')')? + 2..].split_whitespace().collect();
        let rt_priority = rest.get(40 - 3)?.parse().ok()?;
        let policy = rest.get(41 - 3)?.parse().ok()?;
        return Some((policy, rt_priority));
    }
    None
}

/// One test, so that no other daemon's `contactd-fri-rt` thread is in this process meanwhile.
#[test]
fn real_time_is_asked_for_by_default_and_the_opt_out_is_honoured() {
    the_default_config_asks_for_real_time_and_says_what_it_got();
    the_opt_out_leaves_the_fri_thread_sched_other();
}

fn the_default_config_asks_for_real_time_and_says_what_it_got() {
    let handle = Daemon::start(loopback_config(None, None)).unwrap();
    let rt = handle
        .rt_applied(Duration::from_secs(10))
        .expect("the FRI thread reports its setup");
    assert_eq!(rt.fifo_requested, Some(80));
    assert!(rt.mlock_requested);
    let p = Privileges::probe();
    // The comm name is truncated to 15 bytes by the kernel.
    let (policy, prio) = thread_policy("contactd-fri-rt").expect("the FRI thread exists");
    match (p.fifo_obstacle(80), rt.fifo_refused) {
        (None, None) => {
            assert_eq!(rt.fifo_priority, Some(80));
            assert_eq!((policy, prio), (libc::SCHED_FIFO as u32, 80));
        }
        (None, Some(r)) => assert!(matches!(r, Refusal::KernelRefused { .. }), "{r:?}"),
        (Some(predicted), got) => {
            assert_eq!(got, Some(predicted));
            assert_eq!(policy, libc::SCHED_OTHER as u32);
        }
    }
    assert_eq!(
        rt.memory_locked,
        p.mlock_obstacle().is_none() && rt.mlock_refused.is_none()
    );
    // The status query carries the same, with one line of advice per refusal.
    let status = contactd_subscriber::client::status(handle.publish_addr()).unwrap();
    let got: contactd_daemon::rtsetup::RtApplied =
        serde_json::from_value(status["rt"].clone()).unwrap();
    assert_eq!(got, rt);
    let advice = status["rt_advice"].as_array().unwrap();
    let refusals = [rt.fifo_refused, rt.mlock_refused, rt.cpu_refused]
        .iter()
        .flatten()
        .count();
    assert_eq!(advice.len(), refusals, "{advice:?}");
    for line in advice {
        assert!(line.as_str().unwrap().contains("Fix:"), "{line}");
    }
    handle.shutdown();
}

fn the_opt_out_leaves_the_fri_thread_sched_other() {
    let mut raw = loopback_raw(None, None);
    raw.rt.sched_fifo_priority = Some(0);
    raw.rt.mlockall = Some(false);
    let handle = Daemon::start(valid(raw)).unwrap();
    let rt = handle.rt_applied(Duration::from_secs(10)).unwrap();
    assert_eq!(rt, Default::default());
    assert!(rt.summary().contains("opted out"), "{}", rt.summary());
    let (policy, _) = thread_policy("contactd-fri-rt").unwrap();
    assert_eq!(policy, libc::SCHED_OTHER as u32);
    handle.shutdown();
}
