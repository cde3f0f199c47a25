//! The behaviour prior live, end to end over 127.0.0.1: the real daemon with the bundled
//! classifier model and the bundled prior, the real emulator replaying the first 30 s of the
//! held-out bundled run `shore30/run_05` twice into it — first nominal, then with a
//! `wrench_offset` sensor fault (+15 N on Fz over 20..26 s of KRC time) — and two subscribers,
//! one on the binary encoding 2 (SAMPLE_PRIOR), one on JSON, reading concurrently.
//!
//! Checks: the deviation the subscribers see inside the offset window is clearly higher than in
//! the same window of the nominal replay (median ≥ 2×; measured 7.0 nominal vs 45.3 with the
//! offset, 6.4×; the numbers do not depend on machine load, see below), both encodings carry
//! the same prior values, and the recording holds one `/prior/expected` message per valid prior
//! output.
//!
//! Timing-independent: the emulator uses the `naive_sleep` schedule and stays in MON (datagram
//! k carries sample k, KRC time k × 10 ms), and the prior runs on the controller's timestamp,
//! so a 5× replay on a busy machine sees the same time axis as the model.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use contactd_daemon::Daemon;
use contactd_daemon::sample::flags;
use contactd_emulator::config::{Schedule, WrenchOffset};
use contactd_emulator::{Emulator, EmulatorConfig, Report, ScriptStep};
use contactd_recording::mcap::{TOPIC_PRIOR, TOPIC_WRENCH, read_mcap};
use contactd_subscriber::client::{Message, SubscribeOptions, Subscriber};
use contactd_subscriber::{Encoding, SampleRepr};
use contactd_tests::*;

/// Replayed samples (30 s at 100 Hz).
const N: usize = 3000;
/// The offset window, KRC time (s).
const WINDOW: (f64, f64) = (20.0, 26.0);
/// Where the medians are taken: the window minus 0.5 s at each end (the prior's EMA needs a
/// few samples to follow a step).
const MEASURE: (f32, f32) = (20.5, 25.5);

fn mon_replay(faults: Option<WrenchOffset>) -> EmulatorConfig {
    let mut e = emulator_config(10, 5.0);
    e.schedule = Schedule::NaiveSleep;
    e.script = vec![
        ScriptStep::FriOpen { seq: None },
        ScriptStep::WaitRunEnd { timeout_s: None },
        ScriptStep::FriClose,
    ];
    e.faults.wrench_offset = faults;
    e
}

/// Reads samples until `stop` is set and nothing arrived for 300 ms; also keeps the raw text of
/// the first datagram with a valid prior.
fn collector(
    mut sub: Subscriber,
    stop: Arc<AtomicBool>,
) -> JoinHandle<(Vec<SampleRepr>, Option<Vec<u8>>)> {
    std::thread::spawn(move || {
        let mut out = Vec::new();
        let mut raw = None;
        let mut last = Instant::now();
        loop {
            match sub.recv(Duration::from_millis(20)) {
                Ok(Some(Message::Sample(s))) => {
                    if raw.is_none() && s.prior.is_some_and(|p| p.valid()) {
                        raw = Some(sub.last_datagram().to_vec());
                    }
                    out.push(s);
                    last = Instant::now();
                }
                Ok(Some(_)) | Ok(None) => {}
                Err(e) => panic!("subscriber: {e}"),
            }
            if stop.load(Ordering::Relaxed) && last.elapsed() >= Duration::from_millis(300) {
                break;
            }
        }
        let _ = sub.close();
        (out, raw)
    })
}

fn replay(fri: std::net::SocketAddr, faults: Option<WrenchOffset>) -> Report {
    let run = first_samples(&bundled_run("shore30", 5), N);
    let em = Emulator::new(mon_replay(faults), run)
        .expect("emulator config")
        .spawn(fri, Duration::from_secs(120))
        .expect("spawning the emulator");
    let r = em.join().expect("emulator run");
    // Let the lost marker (friClose) reach the subscribers before the next session starts.
    std::thread::sleep(Duration::from_millis(400));
    r
}

/// Splits the stream at the first lost-controller marker: (nominal session, faulty session).
fn sessions(samples: &[SampleRepr]) -> (&[SampleRepr], &[SampleRepr]) {
    let cut = samples
        .iter()
        .position(|s| s.flags & flags::CONTROLLER_LOST != 0)
        .expect("the first replay ends with a lost marker");
    (&samples[..cut], &samples[cut + 1..])
}

/// Median deviation over samples with a valid prior whose controller time is in `MEASURE`.
fn window_median(session: &[SampleRepr]) -> (f64, usize) {
    let mut d: Vec<f64> = session
        .iter()
        .filter(|s| (MEASURE.0..MEASURE.1).contains(&s.fri_timestamp))
        .filter_map(|s| s.prior.filter(|p| p.valid()))
        .map(|p| f64::from(p.deviation))
        .collect();
    d.sort_by(f64::total_cmp);
    let n = d.len();
    (if n == 0 { f64::NAN } else { d[n / 2] }, n)
}

#[test]
fn deviation_rises_under_a_wrench_offset_in_both_encodings_and_is_recorded() {
    let root = workspace_root();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("prior-session.mcap");
    let mut raw = loopback_raw(Some(&root.join("config/models/shore30.json")), Some(&rec));
    raw.prior.model = Some(root.join("config/models/prior.json"));
    raw.prior.material = Some("shore30".into());
    ride_out_host_stalls(&mut raw);
    let handle = Daemon::start(valid(raw)).expect("starting the daemon");
    let publish = handle.publish_addr();
    let connect = |encoding| {
        Subscriber::connect(
            publish,
            SubscribeOptions {
                encoding: Some(encoding),
                ..SubscribeOptions::default()
            },
        )
        .expect("subscribing")
    };
    let v2 = connect(Encoding::BinaryPrior);
    assert_eq!(v2.encoding(), Encoding::BinaryPrior);
    let json = connect(Encoding::Json);
    let stop = Arc::new(AtomicBool::new(false));
    let c2 = collector(v2, Arc::clone(&stop));
    let cj = collector(json, Arc::clone(&stop));

    let nominal = replay(handle.fri_addr(), None);
    let offset = WrenchOffset {
        offset: [0.0, 0.0, 15.0, 0.0, 0.0, 0.0],
        from_s: WINDOW.0,
        to_s: WINDOW.1,
    };
    let faulty = replay(handle.fri_addr(), Some(offset));
    stop.store(true, Ordering::Relaxed);
    let (bin, _) = c2.join().expect("binary collector");
    let (js, raw_json) = cj.join().expect("JSON collector");
    let summary = handle.shutdown();
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);

    // The emulator: every measurement answered; the fault hit exactly the window's ticks.
    for r in [&nominal, &faulty] {
        assert!(r.sent as usize >= N, "{}", r.summary());
        assert_eq!(r.answered, r.sent, "{}", r.summary());
    }
    assert_eq!(nominal.faults.wrench_offset, 0);
    let hit = faulty.faults.wrench_offset;
    assert!(
        (598..=602).contains(&hit),
        "{hit} offset measurements, expected 600"
    );
    assert!(summary.snapshot.prior.loaded);

    // The subscribers: the same stream in both encodings, every sample with a prior block.
    assert_eq!(bin.len(), js.len(), "both subscribers got every sample");
    assert_eq!(bin.len() as u64, nominal.sent + faulty.sent + 2);
    for (a, b) in bin.iter().zip(&js) {
        assert_eq!(a.seq, b.seq);
        let (pa, pb) = (
            a.prior.expect("binary v2 block"),
            b.prior.expect("JSON prior"),
        );
        assert!(pa.same_bits(&pb), "seq {}: {pa:?} vs {pb:?}", a.seq);
        if pa.valid() {
            assert!(pa.expected_wrench.iter().all(|v| v.is_finite()));
            assert!(pa.expected_std.iter().all(|v| v.is_finite() && *v > 0.0));
            assert!(pa.deviation.is_finite() && pa.deviation >= 0.0);
            assert!(pa.in_contact());
        }
    }
    let raw = String::from_utf8(raw_json.expect("a JSON sample with a valid prior")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&raw).unwrap();
    let p = &v["prior"];
    assert_eq!(p["valid"], true, "{raw}");
    assert_eq!(
        p["expected_wrench"].as_array().map(Vec::len),
        Some(6),
        "{raw}"
    );
    assert_eq!(p["expected_std"].as_array().map(Vec::len), Some(6), "{raw}");
    assert!(
        p["deviation"].is_number() && p["time_since_contact_s"].is_number(),
        "{raw}"
    );

    // The prior: the offset window stands out.
    let (s1, s2) = sessions(&bin);
    assert_eq!(s1.len() as u64, nominal.sent);
    assert_eq!(
        s2.len() as u64,
        faulty.sent + 1,
        "the faulty replay and its lost marker"
    );
    let (m_nominal, n1) = window_median(s1);
    let (m_offset, n2) = window_median(s2);
    eprintln!(
        "prior deviation median over {:?} s: nominal {m_nominal:.3} ({n1} samples), \
         with +15 N Fz {m_offset:.3} ({n2} samples), ratio {:.2}",
        MEASURE,
        m_offset / m_nominal
    );
    assert!(n1 >= 400 && n2 >= 400, "{n1} / {n2} samples in the window");
    // A held-out run is not the training mean: its nominal median is above √6 (measured
    // 7.0), but of the same order.
    assert!(
        m_nominal.is_finite() && m_nominal < 12.0,
        "nominal {m_nominal}"
    );
    assert!(
        m_offset >= 2.0 * m_nominal,
        "offset {m_offset} vs nominal {m_nominal}"
    );
    // Outside the window the faulty replay is as nominal as the first one (same data).
    let before = |s: &[SampleRepr]| {
        s.iter()
            .filter(|x| (15.0..19.5).contains(&x.fri_timestamp))
            .filter_map(|x| x.prior.filter(|p| p.valid()))
            .map(|p| p.deviation.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(
        before(s1),
        before(s2),
        "before the window both replays agree"
    );

    // The recording: one /prior/expected per valid prior output, the prior attached.
    let path = summary.recording.as_ref().expect("recording finished");
    let (_, report) = read_mcap(path).unwrap();
    let valid = bin
        .iter()
        .filter(|s| s.prior.is_some_and(|p| p.valid()))
        .count() as u64;
    assert!(valid > 2000, "{valid}");
    assert_eq!(report.messages_by_topic[TOPIC_PRIOR], valid);
    assert_eq!(
        report.messages_by_topic[TOPIC_WRENCH],
        nominal.sent + faulty.sent
    );
    assert!(report.attachments.iter().any(|a| a.name == "prior.json"));
    assert_eq!(
        report.metadata["contactd_session"]["prior_material"],
        "shore30"
    );
    // And outside Rust: the PyPI mcap reader, the embedded JSON Schema and the prior checks.
    let spec = serde_json::json!({
        "topics": {"/prior/expected": valid},
        "attachments": ["prior.json", "model.json"]
    });
    let out = check_mcap(&[path], &spec);
    assert!(out.starts_with("OK "), "{out}");
}

#[test]
fn a_bad_prior_config_is_a_clear_error_before_anything_starts() {
    let root = workspace_root();
    let dir = tempfile::tempdir().unwrap();
    let start = |model: std::path::PathBuf, material: Option<&str>| {
        let mut raw = loopback_raw(None, None);
        raw.prior.model = Some(model);
        raw.prior.material = material.map(str::to_owned);
        Daemon::start(valid(raw))
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let good = root.join("config/models/prior.json");
    let e = start(good.clone(), Some("shore99"));
    assert!(
        e.contains("prior.material") && e.contains("shore99") && e.contains("shore30, shore6"),
        "{e}"
    );
    let e = start(good, None);
    assert!(
        e.contains("prior.material") && e.contains("required"),
        "{e}"
    );
    let missing = dir.path().join("nope.json");
    let e = start(missing.clone(), None);
    assert!(
        e.contains("prior.model") && e.contains(&missing.display().to_string()),
        "{e}"
    );
    let corrupt = dir.path().join("corrupt.json");
    std::fs::write(&corrupt, b"{\"format\": \"contactd-prior\", \"version\": 1").unwrap();
    let e = start(corrupt.clone(), None);
    assert!(
        e.contains("prior.model") && e.contains("corrupt.json") && e.contains("prior model"),
        "{e}"
    );
    // A classifier model is not a prior.
    let e = start(root.join("config/models/shore30.json"), None);
    assert!(
        e.contains("prior.model") && e.contains("shore30.json"),
        "{e}"
    );
}
