//! The `fri-emulator` binary end to end: a bundled MCAP run, replayed fast against the in-process
//! self-test remote, report written as JSON; bad flags fail with a message naming them.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fri-emulator"))
}

fn bundled_run() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../sim/runs/shore30/run_00.mcap")
}

#[test]
fn replays_a_bundled_run_and_writes_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("report.json");
    let out = bin()
        .args(["--run", bundled_run().to_str().unwrap()])
        .args([
            "--period-ms",
            "10",
            "--speed",
            "20",
            "--duration",
            "1.5",
            "--quiet",
        ])
        .arg("--self-test-remote")
        .args(["--faults", "seed=3,loss=0.02"])
        .args(["--json", json.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("answer rate"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let r = &v["report"];
    let sent = r["sent"].as_u64().unwrap();
    assert!(sent > 500, "{r}");
    assert!(r["faults"]["dropped"].as_u64().unwrap() > 0);
    for key in ["p50", "p99", "p999", "max"] {
        assert!(r["rtt_us"][key].as_f64().is_some(), "{key}");
    }
    let remote = &v["self_test_remote"];
    assert_eq!(
        remote["received"].as_u64().unwrap() + r["faults"]["dropped"].as_u64().unwrap(),
        sent
    );
}

#[test]
fn bad_flags_name_the_problem() {
    let out = bin()
        .args(["--sim", "shore30", "--period-ms", "0", "--duration", "0.1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("period_ms"));
    let out = bin()
        .args([
            "--sim",
            "shore30",
            "--faults",
            "lose=0.1",
            "--duration",
            "0.1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("lose=0.1"));
}
