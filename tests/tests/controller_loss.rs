//! Controller silence and restart, as the daemon sees them over 127.0.0.1. Timing-sensitive
//! (the watchdog bound), so it has its own test binary.

use contactd_daemon::sample::flags;
use contactd_emulator::ScriptStep;
use contactd_tests::*;

#[test]
fn silence_is_detected_within_three_cycles_and_a_restarted_controller_is_taken_up() {
    let run = first_samples(&bundled_run("shore30", 5), 400);
    let mut emu = emulator_config(10, 1.0);
    emu.script = vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::Wait { seconds: 0.3 },
        ScriptStep::FriClose,
        ScriptStep::Wait { seconds: 0.3 },
        // A controller restart: new counters far from the old ones.
        ScriptStep::FriOpen { seq: Some(30_000) },
        ScriptStep::Wait { seconds: 0.3 },
        ScriptStep::FriClose,
    ];
    let meter = StallMeter::start();
    let s = run_session(loopback_config(None, None), emu, run);
    let stalls = meter.finish();
    let r = &s.report;
    assert_eq!(r.answered, r.sent, "{}", r.summary());
    let snap = &s.summary.snapshot;
    assert_eq!(snap.controller_lost, 2);
    assert_eq!(snap.sequence.restarts, 1);

    // Find each lost marker and the measurement before it.
    let period_ns = 10_000_000u64;
    let mut lost = 0;
    for w in s.samples.windows(2) {
        if w[1].flags & flags::CONTROLLER_LOST != 0 {
            lost += 1;
            let silent = w[1].recv_realtime_ns.saturating_sub(w[0].recv_realtime_ns);
            eprintln!(
                "lost reported after {:.2} ms of silence; host stalls {:?}",
                silent as f64 / 1e6,
                stalls.0
            );
            // The watchdog's deadline is 3 cycles after the last measurement; what the wall
            // clock adds is the wake-up of a thread without SCHED_FIFO on a 2-core machine that
            // may be compiling at the same time (seen: 10.8 ms), so the slack is generous, plus
            // any stall of the host the meter saw. Never early is the strict side.
            let slack = 20_000_000 + stalls.worst().as_nanos() as u64;
            assert!(
                silent >= 3 * period_ns - 1_000_000 && silent < 3 * period_ns + slack,
                "lost reported after {:.1} ms of silence (3 cycles = 30 ms, slack {:.1} ms)",
                silent as f64 / 1e6,
                slack as f64 / 1e6
            );
        }
    }
    assert_eq!(lost, 2);
    let restarted: Vec<_> = s
        .samples
        .iter()
        .filter(|x| x.flags & flags::CONTROLLER_RESTARTED != 0)
        .collect();
    assert_eq!(restarted.len(), 1);
    assert_eq!(restarted[0].fri_seq, 30_000);
    // Answered after the restart too: every measurement of the second session was published.
    let second = s
        .samples
        .iter()
        .filter(|x| x.fri_seq >= 30_000 && x.flags & flags::CONTROLLER_LOST == 0);
    assert!(second.count() >= 25);
}
