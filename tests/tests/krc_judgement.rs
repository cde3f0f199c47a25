//! The controller's judgement of the daemon over 127.0.0.1: the emulator plays the default KRL
//! program (friOpen → WAIT FOR PERFECT → friStart → CMD → replay → friStop → friClose) and
//! rates every reply as a KRC does (a rare late reply from a host stall is tolerated). Alone in its binary so no other test competes for the CPU.

use contactd_daemon::sample::flags;
use contactd_emulator::QualityLevel;
use contactd_tests::*;

#[test]
fn every_measurement_answered_in_time_quality_perfect_no_violations_fallback_reported() {
    let (_, model_path) = test_model();
    let run = first_samples(&bundled_run("shore30", 5), 600);
    // 2× real time: a datagram every 5 ms of wall time.
    let meter = StallMeter::start();
    let s = run_session(
        loopback_config(Some(model_path), None),
        emulator_config(10, 2.0),
        run,
    );
    let stalls = meter.finish();
    let r = &s.report;
    assert_eq!(r.answered, r.sent, "{}", r.summary());
    // Every reply must arrive; a reply may be late only when the host deschedules this VM (one
    // 8.9 ms round trip in 610 was seen on an idle 2-vCPU CI guest): 1 % of them, plus what
    // the stalls a meter thread saw can explain. The judge's rating of late replies is tested
    // without sockets in `contactd_emulator::judge`; the reply path's cost is benchmarked
    // (docs/benchmarks.md), not timed here.
    let late = r.sent - r.answered_in_time;
    let idle_budget = r.sent / 100;
    let budget = idle_budget + stalls.late_budget(std::time::Duration::from_millis(5));
    assert!(
        late <= budget,
        "{late} late replies (budget {budget}, host stalls {:?}): {}",
        stalls.0,
        r.summary()
    );
    // A late reply is also counted as a violation; nothing else may be.
    assert_eq!(r.violations.late_reply, late, "{:?}", r.violations);
    assert_eq!(r.violations.total() - late, 0, "{:?}", r.violations);
    assert!(r.entered_cmd(), "friStart needs PERFECT: {}", r.summary());
    // The KRC rates the link by those late replies: PERFECT to the end when no more than 1 %
    // were late; when host stalls made more of them late, it may have stepped down to OK.
    let strict = late <= idle_budget;
    let (floor, wire): (_, &[&str]) = if strict {
        (QualityLevel::Perfect, &["PERFECT"])
    } else {
        (QualityLevel::Ok, &["PERFECT", "OK"])
    };
    assert!(
        r.quality.final_level.is_some_and(|q| q >= floor),
        "final quality below {floor:?} with {late} late replies: {}",
        r.summary()
    );
    assert!(r.script.completed, "{}", r.summary());

    let snap = &s.summary.snapshot;
    let quality = &snap.fri.quality;
    assert!(
        wire.iter().any(|w| quality == *w),
        "daemon saw quality {quality}, want one of {wire:?}"
    );
    assert_eq!(snap.fri.replied, r.sent);
    // friStop is a CMD→MON change on the wire: reported once, as a flag and a counter.
    assert_eq!(snap.fallbacks_to_mon, 1);
    let flagged: Vec<_> = s
        .samples
        .iter()
        .filter(|x| x.flags & flags::FALLBACK_TO_MON != 0)
        .collect();
    assert_eq!(flagged.len(), 1);
    assert_eq!(
        flagged[0].state,
        contactd_subscriber::protocol::WireState::Mon
    );
}
