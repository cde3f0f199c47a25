//! `contactd doctor` as a process: it runs on this host, prints JSON that parses, and its exit
//! status is its verdict (0 ready, 2 usable with risks, 3 not ready; 1 an error). The verdict
//! itself depends on the host and is not asserted.

use std::process::Command;

fn doctor(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_contactd"))
        .arg("doctor")
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn json_report_parses_and_the_exit_status_is_the_verdict() {
    let (code, stdout, stderr) = doctor(&["--duration", "1", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}\nstderr: {stderr}"));
    assert_eq!(v["schema"], 1);
    assert_eq!(v["rate_hz"], 1000.0);
    assert_eq!(v["period_us"], 1000.0);
    let expected = match v["overall"].as_str() {
        Some("ready") => 0,
        Some("usable_with_risks") => 2,
        Some("not_ready") => 3,
        other => panic!("overall {other:?}"),
    };
    assert_eq!(code, expected);
    let checks = v["checks"].as_array().unwrap();
    for id in [
        "preemption",
        "isolation",
        "cpufreq",
        "cpuidle",
        "smt",
        "sched_fifo",
        "memlock",
    ] {
        assert!(checks.iter().any(|c| c["id"] == id), "no {id} check");
    }
    for c in checks {
        assert!(["ok", "warn", "fail", "unknown"].contains(&c["status"].as_str().unwrap()));
        assert!(c["reason"].as_str().is_some_and(|r| !r.is_empty()));
    }
    // SCHED_OTHER timer and UDP always; SCHED_FIFO too when the probe succeeded.
    let m = v["measurements"].as_array().unwrap();
    let fifo = v["probes"]["sched_fifo"]["permitted"].as_bool().unwrap();
    assert_eq!(m.len(), if fifo { 4 } else { 2 });
    for x in m {
        assert!(x["samples"].as_u64().unwrap() > 0);
        assert!(x["p999_us"].as_f64().unwrap() >= x["p50_us"].as_f64().unwrap());
    }
}

#[test]
fn checks_only_prints_a_verdict_for_a_person() {
    let (code, stdout, _) = doctor(&["--no-measure", "--rate", "250"]);
    assert!([0, 2, 3].contains(&code), "exit {code}");
    assert!(stdout.contains("verdict for 250 Hz:"), "{stdout}");
    assert!(stdout.contains("preemption"));
}

#[test]
fn a_bad_rate_is_an_error() {
    let (code, _, stderr) = doctor(&["--rate", "0", "--no-measure"]);
    assert_eq!(code, 1);
    assert!(stderr.contains("--rate 0"), "{stderr}");
}
