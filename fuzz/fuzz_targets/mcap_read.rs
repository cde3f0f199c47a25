//! The MCAP reader (`read_mcap_bytes`) on hostile files. Never panics, in three modes:
//!
//! 0. Raw bytes (seeded with real recordings, which libFuzzer mutates).
//! 1. A real recording written in-process by `write_mcap_with` (small chunks), cut at any
//!    offset and then optionally damaged at a few offsets. A cut that is not damaged reads back
//!    as a **prefix** of the run (same `t` and wrench bits), or fails cleanly.
//! 2. A structurally valid MCAP (uncompressed chunks, so CRCs hold) carrying arbitrary payloads
//!    on contactd's topics and an arbitrary `"run"` metadata record: this reaches the CDR and
//!    JSON decoders and the run builder behind the CRC checks.
#![no_main]

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;
use std::sync::OnceLock;

use contactd_recording::Run;
use contactd_recording::mcap::read_mcap_bytes;
use libfuzzer_sys::fuzz_target;

#[path = "../../crates/recording/tests/support/mcap_fuzz_reference.rs"]
mod mcap_fuzz_reference;

/// The reference run as the complete file reads it back (`t` is exact on the nanosecond grid,
/// not bit-equal to the f64s written) and the file's bytes, made once per process.
fn real() -> &'static (Run, Vec<u8>) {
    static REAL: OnceLock<(Run, Vec<u8>)> = OnceLock::new();
    REAL.get_or_init(|| {
        let run = mcap_fuzz_reference::reference_run();
        let path = std::env::temp_dir().join(format!("contactd-fuzz-{}.mcap", std::process::id()));
        let bytes = mcap_fuzz_reference::reference_bytes(&run, &path);
        let (full, _) = read_mcap_bytes(&bytes, Path::new("reference.mcap")).expect("reference");
        assert_eq!(full.len(), run.len());
        (full, bytes)
    })
}

fn cut_and_damage(data: &[u8]) {
    let (run, bytes) = real();
    let Some((file, cut, damaged)) = mcap_fuzz_reference::cut_and_damage(bytes, data) else {
        return;
    };
    let path = Path::new("fuzz.mcap");
    if let Ok((got, report)) = read_mcap_bytes(&file, path) {
        if !damaged {
            assert!(got.len() <= run.len());
            let bits = |r: &Run| -> Vec<u64> { r.t.iter().map(|t| t.to_bits()).collect() };
            assert_eq!(
                bits(&got),
                bits(run)[..got.len()],
                "recovered t is not a prefix"
            );
            assert_eq!(
                got.wrench[..],
                run.wrench[..got.len()],
                "recovered wrench is not a prefix"
            );
            if cut < bytes.len() && got.len() < run.len() {
                assert!(
                    report.truncated,
                    "a cut file that lost samples is not reported truncated"
                );
            }
        }
    }
}

const TOPICS: [(&str, &str, &str, &str); 5] = [
    (
        "/lwr/wrench",
        "geometry_msgs/msg/WrenchStamped",
        "ros2msg",
        "cdr",
    ),
    ("/phase/label", "lwr.PhaseLabel", "jsonschema", "json"),
    (
        "/lwr/pose",
        "geometry_msgs/msg/PoseStamped",
        "ros2msg",
        "cdr",
    ),
    (
        "/lwr/joints",
        "sensor_msgs/msg/JointState",
        "ros2msg",
        "cdr",
    ),
    (
        "/classifier/decision",
        "lwr.PhaseDecision",
        "jsonschema",
        "json",
    ),
];
const META_KEYS: [&str; 6] = ["name", "rate_hz", "phase_names", "material", "source", "x"];

fn structured(mut data: &[u8]) -> Option<()> {
    let opts = mcap::WriteOptions::new()
        .compression(None)
        .chunk_size(Some(1024))
        .profile("ros2");
    let mut w = mcap::Writer::with_options(Cursor::new(Vec::new()), opts).ok()?;
    let mut channels = Vec::new();
    for (topic, schema, schema_enc, msg_enc) in TOPICS {
        let sid = w.add_schema(schema, schema_enc, b"").ok()?;
        channels.push(w.add_channel(sid, topic, msg_enc, &BTreeMap::new()).ok()?);
    }
    // A valid wrench message to start from: fuzz payloads are spliced into it or replace it.
    let mut log_time = 0u64;
    let mut seq = 0u32;
    // Each step: [op, len, dt] + len payload bytes.
    while let Some((h, rest)) = data.split_first_chunk::<3>() {
        let n = usize::from(h[1]).min(rest.len());
        let (payload, rest) = rest.split_at(n);
        data = rest;
        log_time = log_time.wrapping_add(u64::from(h[2]) * 1_000_000);
        if h[0] % 8 == 7 {
            // A "run" metadata record with one fuzzed value.
            let key = META_KEYS[usize::from(h[2]) % META_KEYS.len()];
            let value = String::from_utf8_lossy(payload).into_owned();
            let metadata = BTreeMap::from([(key.to_string(), value)]);
            w.write_metadata(&mcap::records::Metadata {
                name: "run".into(),
                metadata,
            })
            .ok()?;
            continue;
        }
        let mut owned = Vec::new();
        let (ch, payload) = match h[0] % 8 {
            // A well-formed wrench (XCDR1, empty frame_id) with fuzzed stamp and values.
            6 => {
                let mut b = [0u8; 56];
                b[..payload.len().min(56)].copy_from_slice(&payload[..payload.len().min(56)]);
                owned.extend_from_slice(&[0, 1, 0, 0]);
                owned.extend_from_slice(&b[..8]);
                owned.extend_from_slice(&[1, 0, 0, 0, 0, 0, 0, 0]);
                owned.extend_from_slice(&b[8..56]);
                (channels[0], &owned[..])
            }
            // A well-formed label with a fuzzed phase.
            5 => {
                let phase = payload.first().copied().unwrap_or(0);
                owned.extend_from_slice(format!("{{\"phase\":{phase}}}").as_bytes());
                (channels[1], &owned[..])
            }
            op => (channels[usize::from(op) % channels.len()], payload),
        };
        seq += 1;
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: seq,
            log_time,
            publish_time: log_time,
        };
        w.write_to_known_channel(&header, &Cow::Borrowed(payload))
            .ok()?;
    }
    w.finish().ok()?;
    let bytes = w.into_inner().into_inner();
    if let Ok((run, _)) = read_mcap_bytes(&bytes, Path::new("fuzz.mcap")) {
        run.validate().expect("a run the reader returns is valid");
    }
    Some(())
}

fuzz_target!(|data: &[u8]| {
    match data.split_first() {
        Some((&m, rest)) if m % 4 == 1 => cut_and_damage(rest),
        Some((&m, rest)) if m % 4 == 2 => {
            let _ = structured(rest);
        }
        _ => {
            let _ = read_mcap_bytes(data, Path::new("fuzz.mcap"));
        }
    }
});
