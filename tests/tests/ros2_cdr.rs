//! Our ROS 2 payloads, decoded outside Rust: `tests/python/check_ros2_cdr.py` reads the CDR
//! bytes of `contactd-ros2`'s encoders with the PyPI `rosbags` type store (Jazzy's
//! `geometry_msgs/msg/WrenchStamped`; `ContactState` registered from our `.msg` file) and
//! compares every field with the values encoded here. Also checks that the `.msg` constants are
//! the FRI and subscriber-protocol numbers they mirror.
//!
//! Interpreter: as the other Python tests (`$CONTACTD_PYTHON`, else `<repo>/.venv/bin/python`).

use std::path::{Path, PathBuf};
use std::process::Command;

use contactd_fri::wire::{FriQuality, FriState};
use contactd_ros2::msgs::{ContactState, contact_state as cs};
use contactd_ros2::{Time, encode_contact_state, encode_wrench_stamped};
use contactd_subscriber::protocol::{NO_DECISION, flags};
use contactd_tests::python;
use serde_json::{Value, json};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Floats as Rust prints them: JSON has no infinities or NaN, Python's `float()` reads these.
fn f(v: f64) -> Value {
    Value::String(format!("{v:?}"))
}

fn fs(vs: &[f64]) -> Value {
    Value::Array(vs.iter().map(|&v| f(v)).collect())
}

fn header(t: Time, frame: &str) -> Value {
    json!({"stamp": {"sec": t.sec, "nanosec": t.nanosec}, "frame_id": frame})
}

fn wrench(w: &[f64; 6]) -> Value {
    json!({
        "force": {"x": f(w[0]), "y": f(w[1]), "z": f(w[2])},
        "torque": {"x": f(w[3]), "y": f(w[4]), "z": f(w[5])},
    })
}

fn contact_expect(m: &ContactState<'_>) -> Value {
    json!({
        "header": header(m.stamp, m.frame_id),
        "seq": m.seq,
        "fri_seq": m.fri_seq,
        "fri_state": m.fri_state,
        "fri_quality": m.fri_quality,
        "fri_timestamp": f(f64::from(m.fri_timestamp)),
        "flags": m.flags,
        "valid": m.valid,
        "unknown": m.unknown,
        "decision": m.decision,
        "decision_filtered": m.decision_filtered,
        "margin": f(m.margin),
        "margin_filtered": f(m.margin_filtered),
        "novelty": f(m.novelty),
        "phase": m.phase_name(m.decision),
        "phase_filtered": m.phase_name(m.decision_filtered),
        "phases": m.phases,
        "log_likelihood": fs(m.log_likelihood),
        "posterior": fs(m.posterior),
        "posterior_filtered": fs(m.posterior_filtered),
        "wrench": wrench(&m.wrench),
    })
}

#[test]
fn msg_constants_are_the_fri_and_protocol_numbers() {
    assert_eq!(u16::from(cs::FRI_STATE_OFF), FriState::Off.to_wire());
    assert_eq!(u16::from(cs::FRI_STATE_MON), FriState::Mon.to_wire());
    assert_eq!(u16::from(cs::FRI_STATE_CMD), FriState::Cmd.to_wire());
    assert_eq!(
        u16::from(cs::FRI_QUALITY_UNACCEPTABLE),
        FriQuality::Unacceptable.to_wire()
    );
    assert_eq!(u16::from(cs::FRI_QUALITY_BAD), FriQuality::Bad.to_wire());
    assert_eq!(u16::from(cs::FRI_QUALITY_OK), FriQuality::Ok.to_wire());
    assert_eq!(
        u16::from(cs::FRI_QUALITY_PERFECT),
        FriQuality::Perfect.to_wire()
    );
    assert_eq!(cs::NO_DECISION, NO_DECISION);
    let ours = [
        cs::FLAG_GAP_FILLED,
        cs::FLAG_CONTROLLER_LOST,
        cs::FLAG_NO_MODEL,
        cs::FLAG_INVALID_WRENCH,
        cs::FLAG_CONTROLLER_RESTARTED,
        cs::FLAG_FALLBACK_TO_MON,
        cs::FLAG_RING_OVERFLOW,
        cs::FLAG_UNKNOWN_CONTACT,
    ];
    let theirs: Vec<u32> = flags::NAMES.iter().map(|(b, _)| *b).collect();
    assert_eq!(ours.to_vec(), theirs);
}

#[test]
fn rosbags_decodes_every_field_of_our_payloads() {
    let dir = tempfile::tempdir().unwrap();
    let mut messages = Vec::new();
    let mut buf = Vec::new();

    // WrenchStamped: an odd-length frame id (padding before the f64s) and a long one.
    for (i, (frame, stamp, w)) in [
        (
            "lwr",
            Time::from_ns(1_767_225_600_123_456_789),
            [1.5, -2.25, 3.0e3, 1e-9, -0.0, 7.125],
        ),
        (
            "kuka_lwr4plus_left_arm",
            Time { sec: 0, nanosec: 0 },
            [0.0; 6],
        ),
    ]
    .iter()
    .enumerate()
    {
        encode_wrench_stamped(&mut buf, *stamp, frame, w);
        let file = dir.path().join(format!("wrench_{i}.cdr"));
        std::fs::write(&file, &buf).unwrap();
        messages.push(json!({
            "file": file, "type": "geometry_msgs/msg/WrenchStamped",
            "expect": {"header": header(*stamp, frame), "wrench": wrench(w)},
        }));
    }

    // ContactState: a valid sample with special values, and an invalid one with empty arrays.
    let phases: Vec<String> = ["free", "contact", "chamfer", "insert", "seated"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let valid = ContactState {
        stamp: Time::from_ns(1_767_225_601_000_000_001),
        frame_id: "lwr",
        seq: u64::MAX - 3,
        fri_seq: 65_535,
        fri_state: cs::FRI_STATE_CMD,
        fri_quality: cs::FRI_QUALITY_PERFECT,
        fri_timestamp: 1234.5678,
        flags: cs::FLAG_UNKNOWN_CONTACT | cs::FLAG_GAP_FILLED,
        valid: true,
        unknown: true,
        decision: 3,
        decision_filtered: 2,
        margin: 0.75,
        margin_filtered: f64::INFINITY,
        novelty: -12.5,
        phases: &phases,
        log_likelihood: &[-1.0, f64::NEG_INFINITY, -3.5, -0.25, -1e300],
        posterior: &[0.1, 0.0, 0.2, 0.7, 0.0],
        posterior_filtered: &[0.05, 0.05, 0.6, 0.3, 0.0],
        wrench: [0.5, -1.5, -20.0, 0.01, 0.02, -0.03],
    };
    let invalid = ContactState {
        frame_id: "lwr_right",
        seq: 0,
        fri_seq: 0,
        fri_state: cs::FRI_STATE_MON,
        fri_quality: cs::FRI_QUALITY_BAD,
        flags: cs::FLAG_NO_MODEL | cs::FLAG_CONTROLLER_LOST,
        valid: false,
        unknown: false,
        decision: cs::NO_DECISION,
        decision_filtered: cs::NO_DECISION,
        margin: f64::NAN,
        margin_filtered: f64::NAN,
        novelty: f64::NAN,
        phases: &[],
        log_likelihood: &[],
        posterior: &[],
        posterior_filtered: &[],
        ..valid
    };
    for (i, m) in [valid, invalid].iter().enumerate() {
        encode_contact_state(&mut buf, m);
        let file = dir.path().join(format!("contact_{i}.cdr"));
        std::fs::write(&file, &buf).unwrap();
        messages.push(json!({
            "file": file, "type": "contactd_msgs/msg/ContactState", "expect": contact_expect(m),
        }));
    }

    let manifest = json!({
        "msg_files": {
            "contactd_msgs/msg/ContactState":
                repo().join("ros2/contactd_msgs/msg/ContactState.msg"),
        },
        "messages": messages,
        "constants": {"contactd_msgs/msg/ContactState": {
            "FRI_STATE_OFF": cs::FRI_STATE_OFF, "FRI_STATE_MON": cs::FRI_STATE_MON,
            "FRI_STATE_CMD": cs::FRI_STATE_CMD,
            "FRI_QUALITY_UNACCEPTABLE": cs::FRI_QUALITY_UNACCEPTABLE,
            "FRI_QUALITY_BAD": cs::FRI_QUALITY_BAD, "FRI_QUALITY_OK": cs::FRI_QUALITY_OK,
            "FRI_QUALITY_PERFECT": cs::FRI_QUALITY_PERFECT, "NO_DECISION": cs::NO_DECISION,
            "FLAG_GAP_FILLED": cs::FLAG_GAP_FILLED,
            "FLAG_CONTROLLER_LOST": cs::FLAG_CONTROLLER_LOST,
            "FLAG_NO_MODEL": cs::FLAG_NO_MODEL, "FLAG_INVALID_WRENCH": cs::FLAG_INVALID_WRENCH,
            "FLAG_CONTROLLER_RESTARTED": cs::FLAG_CONTROLLER_RESTARTED,
            "FLAG_FALLBACK_TO_MON": cs::FLAG_FALLBACK_TO_MON,
            "FLAG_RING_OVERFLOW": cs::FLAG_RING_OVERFLOW,
            "FLAG_UNKNOWN_CONTACT": cs::FLAG_UNKNOWN_CONTACT,
        }},
    });
    let manifest_path = dir.path().join("manifest.json");
    std::fs::write(&manifest_path, manifest.to_string()).unwrap();

    let py = python();
    let out = Command::new(&py)
        .args(["-c", "import rosbags"])
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{} cannot import rosbags: run scripts/test.sh, which installs \
         tests/python/requirements.txt into .venv (or set CONTACTD_PYTHON)",
        py.display()
    );
    let out = Command::new(&py)
        .arg(repo().join("tests/python/check_ros2_cdr.py"))
        .arg(&manifest_path)
        .output()
        .expect("run check_ros2_cdr.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "check_ros2_cdr.py failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("ok ")).count(),
        4,
        "{stdout}"
    );
}
