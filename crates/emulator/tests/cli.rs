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

/// `--strict`: a remote that answers every datagram twice fails the run with exit status 3 and
/// the kind named; the judge has judged every measurement sent (the last one after the final
/// wait), so `judged == sent`. No timing is asserted: a late reply on a loaded host would only
/// add a `late_reply`, which `--strict` reports too.
#[test]
fn strict_fails_a_remote_that_answers_twice() {
    use std::net::UdpSocket;
    let remote = UdpSocket::bind("127.0.0.1:0").unwrap();
    remote
        .set_read_timeout(Some(std::time::Duration::from_millis(50)))
        .unwrap();
    let target = remote.local_addr().unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop2 = stop.clone();
    let echo = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
            if let Ok((n, from)) = remote.recv_from(&mut buf) {
                let m = contactd_fri::wire::MsrRepr::parse(&buf[..n]).unwrap();
                let cmd = contactd_fri::wire::CmdRepr {
                    refl_seq: m.send_seq,
                    jnt_pos: m.mirrored_jnt_pos(),
                    cart_pos: m.mirrored_cart_pos(),
                    ..contactd_fri::wire::CmdRepr::default()
                };
                let mut out = [0u8; contactd_fri::wire::CMD_LEN];
                cmd.emit(&mut out);
                let _ = remote.send_to(&out, from);
                let _ = remote.send_to(&out, from);
            }
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("report.json");
    let out = bin()
        .args(["--sim", "shore30", "--period-ms", "10", "--duration", "0.5"])
        .args(["--target", &target.to_string(), "--quiet", "--strict"])
        .args(["--json", json.to_str().unwrap()])
        .output()
        .unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    echo.join().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("duplicate_reply"), "{stderr}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let r = &v["report"];
    assert_eq!(r["judged"], r["sent"], "{r}");
}
