//! The live link-health stream end to end: emulator (as a library) → daemon → subscriber
//! clients over 127.0.0.1, with a scripted rising jitter (`faults.jitter_ramp_ms_per_s`).
//!
//! The proof of issue 21: the daemon's warning comes before the emulator's quality model
//! downgrades the link from PERFECT. By construction, not by timing: the daemon warns when the
//! controller-reported jitter reaches half of the KRC's PERFECT limit (0.1 periods), the
//! emulator downgrades when the same reported figure passes the limit, and a ramp of 0.5 ms/s
//! at a 10 ms period needs about four seconds to climb from one to the other — the daemon looks
//! every 50 ms. Both sides are compared on the controller's own clock: the health record
//! carries the `intf.timestamp` of the newest measurement, the emulator's quality timeline the
//! KRC time of its change. The only host effect that could undo the order is a stall long
//! enough to lift the windowed jitter from below half the limit to above it at once (≈ 70 ms
//! with the 300-packet window used here); the answer-rate thresholds are lowered so that a
//! few late replies from a shorter stall cannot downgrade the link by themselves. When a
//! `StallMeter` saw a stall of 40 ms or more and the run went wrong in one of those two ways,
//! the ordering is not judged for that run (printed, not silently passed); on a host that runs
//! the test on time it always is.
//! Alone in its binary so no other test competes for the CPU.

use std::time::{Duration, Instant};

use contactd_daemon::Daemon;
use contactd_emulator::{Emulator, QualityLevel, ScriptStep};
use contactd_subscriber::client::{self, Message, SubscribeOptions, Subscriber};
use contactd_subscriber::health::{HealthLevel, HealthRepr, reasons};
use contactd_subscriber::protocol::Encoding;
use contactd_tests::*;

const PERFECT: u8 = 3;

fn connect(handle: &contactd_daemon::DaemonHandle, encoding: Encoding, health: bool) -> Subscriber {
    Subscriber::connect(
        handle.publish_addr(),
        SubscribeOptions {
            encoding: Some(encoding),
            health,
            decimation: 10,
            ..SubscribeOptions::default()
        },
    )
    .expect("subscribing")
}

#[test]
fn rising_jitter_warns_before_the_controller_downgrades() {
    let handle = Daemon::start(loopback_config(None, None)).expect("starting the daemon");
    let mut binary = connect(&handle, Encoding::Binary, true);
    let mut json = connect(&handle, Encoding::Json, true);
    // A client that never asks for health (as every client before it): samples only.
    let mut plain = connect(&handle, Encoding::Binary, false);

    let mut emu = emulator_config(10, 1.0);
    emu.faults.jitter_ramp_ms_per_s = 0.5;
    emu.quality.window = 300;
    emu.quality.perfect.min_answer_rate = 0.9;
    emu.quality.ok.min_answer_rate = 0.9;
    emu.script = vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::WaitQuality {
            level: QualityLevel::Perfect,
            timeout_s: Some(10.0),
        },
        ScriptStep::Wait { seconds: 13.0 },
        ScriptStep::FriClose,
    ];
    let run = first_samples(&bundled_run("shore30", 5), 200);
    let meter = StallMeter::start();
    let em = Emulator::new(emu, run)
        .expect("emulator config")
        .spawn(handle.fri_addr(), Duration::from_secs(120))
        .expect("spawning the emulator");

    let mut health_bin: Vec<HealthRepr> = Vec::new();
    let mut health_json: Vec<HealthRepr> = Vec::new();
    let (mut samples_plain, mut health_plain) = (0u64, 0u64);
    let mut status_health = None;
    // Bounded: the script takes ≈ 13.5 s; the budget only stops a hung run.
    let deadline = Instant::now() + Duration::from_secs(90);
    while !em.is_finished() && Instant::now() < deadline {
        for (sub, out) in [
            (&mut binary, &mut health_bin),
            (&mut json, &mut health_json),
        ] {
            while let Some(m) = sub.recv(Duration::from_millis(2)).expect("subscriber") {
                if let Message::Health(h) = m {
                    out.push(h);
                }
            }
        }
        while let Some(m) = plain.recv(Duration::from_millis(2)).expect("subscriber") {
            match m {
                Message::Sample(_) => samples_plain += 1,
                Message::Health(_) => health_plain += 1,
                _ => {}
            }
        }
        if status_health.is_none() && health_bin.len() >= 3 {
            let v = client::status(handle.publish_addr()).expect("status query");
            status_health = Some(v["health"].clone());
        }
    }
    let report = em.join().expect("emulator run");
    let stalls = meter.finish();
    let _ = (binary.close(), json.close(), plain.close());
    let summary = handle.shutdown();

    // The stream: about one record a second to each lease that asked, none to the other.
    assert!(
        health_bin.len() >= 8,
        "{} binary health records",
        health_bin.len()
    );
    assert!(
        health_json.len() >= 8,
        "{} JSON health records",
        health_json.len()
    );
    assert_eq!(
        health_plain, 0,
        "a lease without the health option got health records"
    );
    assert!(samples_plain > 100, "{samples_plain} samples");
    for w in health_bin.windows(2) {
        assert!(w[1].seq > w[0].seq, "seq must rise: {} then {}", w[0], w[1]);
    }
    let periodic = health_bin
        .iter()
        .find(|h| h.accepted > 50)
        .expect("a record with a full window");
    assert!((periodic.period_s - 0.01).abs() < 1e-6, "{periodic}");
    assert!(periodic.replied <= periodic.accepted, "{periodic}");
    // The status query carries the latest record in the same JSON form.
    let sh = status_health.expect("status queried");
    assert_eq!(sh["type"], "health", "{sh}");
    assert!(summary.snapshot.health.is_some());
    let stats = summary.publish.expect("publisher figures");
    assert!(stats.health_sent >= 16, "{stats:?}");

    // The proof: the emulator's first downgrade from PERFECT, on the KRC's clock ...
    let timeline = &report.quality.timeline;
    let downgrade = timeline
        .iter()
        .find(|c| c.from == QualityLevel::Perfect)
        .unwrap_or_else(|| panic!("the ramp must downgrade the link: {timeline:?}"));
    let limit = 0.1 * 0.01;
    // A host stall of tens of ms (another build on this VM) makes replies late on the KRC's
    // clock: that downgrade is the host's, not the ramp's, and proves nothing either way.
    // Without such a stall a downgrade by anything but the jitter is a failure.
    let host = stalls.worst() >= Duration::from_millis(40);
    if downgrade.jitter_s <= limit {
        assert!(
            host,
            "downgrade not by jitter and no host stall (worst {:?}): {downgrade:?}",
            stalls.worst()
        );
        eprintln!(
            "host stall {:?}: the first downgrade was by late replies ({downgrade:?}); \
             the ordering is not judged this run",
            stalls.worst()
        );
        return;
    }
    // ... and the daemon's first jitter warning, on the same clock, with the link still PERFECT.
    let jitter = reasons::JITTER_HIGH | reasons::JITTER_RISING;
    // Records before the link was first rated PERFECT are the start-up (the KRC's figures
    // over its first few packets, quality not yet rated): the warning that counts comes after.
    let rated = health_bin
        .iter()
        .position(|h| h.fri_quality == PERFECT)
        .expect("the daemon saw PERFECT");
    let warned = health_bin[rated..]
        .iter()
        .find(|h| h.reasons & jitter != 0)
        .unwrap_or_else(|| panic!("no jitter warning in {health_bin:#?}"));
    if f64::from(warned.fri_timestamp) >= downgrade.krc_time_s && host {
        // Only a stall long enough to lift the windowed jitter across the whole warning band
        // at once can do this (module doc).
        eprintln!(
            "host stall {:?}: warning at {} s, downgrade at {} s; not judged this run",
            stalls.worst(),
            warned.fri_timestamp,
            downgrade.krc_time_s
        );
        return;
    }
    assert!(
        f64::from(warned.fri_timestamp) < downgrade.krc_time_s,
        "warning at KRC time {} s, downgrade at {} s: {warned}",
        warned.fri_timestamp,
        downgrade.krc_time_s
    );
    assert_eq!(warned.fri_quality, PERFECT, "{warned}");
    assert!(warned.level >= HealthLevel::Warning, "{warned}");
    assert!(
        f64::from(warned.controller.jitter_s) < limit,
        "warned only at the limit: {warned}"
    );
    let lead = downgrade.krc_time_s - f64::from(warned.fri_timestamp);
    eprintln!(
        "warning {lead:.2} s before the downgrade (KRC time {:.2} s → {:.2} s): {warned}",
        warned.fri_timestamp, downgrade.krc_time_s
    );
    // After the downgrade the daemon says so.
    assert!(
        health_bin
            .iter()
            .any(|h| h.level == HealthLevel::Degraded && h.has(reasons::QUALITY_DROPPED)),
        "no degraded record after the downgrade"
    );
    // The JSON lease saw the same warning.
    assert!(health_json.iter().any(|h| h.reasons & jitter != 0));
}
