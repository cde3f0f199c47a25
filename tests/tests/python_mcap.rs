//! Our MCAP files, validated outside Rust: `tests/python/check_mcap.py` reads them with the PyPI
//! packages `mcap` (CRCs on), `mcap-ros2-support` (CDR decoding) and `jsonschema` (every JSON
//! message against the schema embedded in the file), and checks counts, metadata and
//! attachments against what we wrote.
//!
//! Interpreter: `$CONTACTD_PYTHON`, else `<repo>/.venv/bin/python` if present, else `python3`.
//! Without the packages this test fails and says to run `scripts/test.sh`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use contactd_recording::mcap::{
    PriorMsg, SessionWriter, WriterOptions, read_mcap, write_mcap, write_mcap_with,
};
use contactd_recording::{DEFAULT_PHASE_NAMES, Run};
use contactd_tests::{check_mcap as check, python};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn synthetic_run(n: usize) -> Run {
    let mut run = Run::default();
    run.meta.name = "synthetic".into();
    run.meta.source = "python_mcap test".into();
    run.meta.rate_hz = Some(1000.0);
    run.meta.robot = Some("kuka-lwr4+".into());
    run.meta.phase_names = DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect();
    for i in 0..n {
        let x = i as f64 / 1000.0;
        let a = 0.3 * x;
        run.t.push(x);
        run.wrench.push([x.sin(), x.cos(), 5.0 * x, 0.1, -0.2, 0.3]);
        run.pose.get_or_insert_with(Vec::new).push([
            a.cos(),
            -a.sin(),
            0.0,
            0.5,
            a.sin(),
            a.cos(),
            0.0,
            0.1 * x,
            0.0,
            0.0,
            1.0,
            0.3,
        ]);
        run.joints.get_or_insert_with(Vec::new).push([x; 7]);
        run.phase
            .get_or_insert_with(Vec::new)
            .push((1 + i * 5 / n) as u8);
    }
    run
}

#[test]
fn python_reads_bundled_synthetic_and_session_files() {
    let dir = tempfile::tempdir().unwrap();

    // 1. A bundled run, rewritten with an attachment and a realistic receive-time epoch.
    let (bundled, report) = read_mcap(&repo().join("sim/runs/shore30/run_00.mcap")).unwrap();
    let bundled_path = dir.path().join("bundled.mcap");
    let params = report.attachments[0].clone();
    write_mcap_with(
        &bundled,
        &bundled_path,
        &WriterOptions::default(),
        1_767_225_600_000_000_000,
        std::slice::from_ref(&params),
    )
    .unwrap();

    // 2. A synthetic run with pose and joints.
    let synth = synthetic_run(1500);
    let synth_path = dir.path().join("synthetic.mcap");
    write_mcap(&synth, &synth_path).unwrap();

    // 3. A live session as the daemon's recorder writes it.
    let session_path = dir.path().join("session.mcap");
    let phases: Vec<String> = DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect();
    let opts = WriterOptions {
        phase_names: phases.clone(),
        ..WriterOptions::default()
    };
    let mut w = SessionWriter::create(&session_path, opts).unwrap();
    let mut kv = BTreeMap::new();
    kv.insert("name".to_string(), "session".to_string());
    kv.insert("source".to_string(), "contactd run".to_string());
    kv.insert(
        "phase_names".to_string(),
        serde_json::to_string(&phases).unwrap(),
    );
    w.metadata("run", &kv).unwrap();
    w.attach(
        "contactd.toml",
        "application/toml",
        b"[fri]\nport = 49938\n",
    )
    .unwrap();
    w.attach("model.json", "application/json", b"{\"version\":1}")
        .unwrap();
    let t0 = 1_767_225_600_000_000_000u64;
    for i in 0..2000u64 {
        let log = t0 + i * 1_000_000 + 137_000; // receive time: 137 us after the sample
        let stamp = 5_000_000_000 + i * 1_000_000; // controller time
        w.write_wrench(log, stamp, &[0.1 * i as f64, 0.0, 9.0, 0.0, 0.01, 0.0])
            .unwrap();
        let truth = 1 + (i * 5 / 2000) as u8;
        w.write_label(log, truth).unwrap();
        let k = usize::from(truth - 1);
        let mut post = [0.025; 5];
        post[k] = 0.9;
        let ll = [-3.0, -2.5, f64::NEG_INFINITY, -7.0, -1.0];
        w.write_likelihoods(log, stamp, &phases, &ll, &post, &post)
            .unwrap();
        w.write_decision(
            log,
            stamp,
            k,
            &phases[k],
            k,
            0.9,
            if i == 7 { 1 } else { 0 },
        )
        .unwrap();
        // The behaviour prior, from the onset at sample 500 on.
        if i >= 500 {
            let tau = (i - 500) as f64 * 1e-3;
            let msg = PriorMsg {
                material: "shore30",
                time_since_contact_s: tau,
                onset: i == 500,
                beyond_horizon: i > 1900,
                expected_wrench: [-0.5 * tau, 0.0, 9.0, 0.0, 0.01, 0.0],
                expected_std: [0.5, 0.4, 1.2, 0.01, 0.01, 0.01],
                filtered_wrench: [0.1 * i as f64, 0.0, 9.0, 0.0, 0.01, 0.0],
                deviation: 2.0 + tau,
            };
            w.write_prior(log, stamp, &msg).unwrap();
        }
    }
    let finished = w.finish().unwrap();
    assert_eq!(finished, session_path);

    let spec = serde_json::json!({
        "files": {
            "bundled.mcap": {
                "topics": {"/lwr/wrench": bundled.len(), "/phase/label": bundled.len(), "/lwr/pose": null},
                "metadata": {"run": {"material": "shore30", "rate_hz": "100", "name": "shore30_run_00"}},
                "attachments": [params.name]
            },
            "synthetic.mcap": {
                "topics": {"/lwr/wrench": 1500, "/phase/label": 1500, "/lwr/pose": 1500, "/lwr/joints": 1500},
                "metadata": {"run": {"robot": "kuka-lwr4+", "rate_hz": "1000"}}
            },
            "session.mcap": {
                "topics": {"/lwr/wrench": 2000, "/phase/label": 2000,
                           "/classifier/likelihoods": 2000, "/classifier/decision": 2000,
                           "/prior/expected": 1500},
                "metadata": {"run": {"name": "session"}},
                "attachments": ["contactd.toml", "model.json"]
            }
        }
    });
    let out = check(&[&bundled_path, &synth_path, &session_path], &spec);
    assert_eq!(out.matches("OK ").count(), 3, "{out}");

    // The checker really checks: a wrong expectation fails.
    let py = python();
    let bad = Command::new(&py)
        .arg(repo().join("tests/python/check_mcap.py"))
        .arg(&synth_path)
        .arg("--expect-json")
        .arg(r#"{"topics": {"/lwr/wrench": 1499}}"#)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stdout).contains("expected 1499"));

    // And the prior check: a recorded prior output with a negative std is refused.
    let bad_prior = dir.path().join("bad_prior.mcap");
    let mut w = SessionWriter::create(&bad_prior, WriterOptions::default()).unwrap();
    let msg = PriorMsg {
        material: "shore30",
        time_since_contact_s: 0.5,
        onset: false,
        beyond_horizon: false,
        expected_wrench: [0.0, 0.0, 9.0, 0.0, 0.0, 0.0],
        expected_std: [0.5, -0.4, 1.2, 0.01, 0.01, 0.01],
        filtered_wrench: [0.0; 6],
        deviation: 2.0,
    };
    w.write_prior(t0, 5_000_000_000, &msg).unwrap();
    w.finish().unwrap();
    let bad = Command::new(&py)
        .arg(repo().join("tests/python/check_mcap.py"))
        .arg(&bad_prior)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stdout).contains("negative expected_std"),
        "{}",
        String::from_utf8_lossy(&bad.stdout)
    );

    // And so does a damaged file (CRC validation on).
    let mut bytes = std::fs::read(&synth_path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x55;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, bytes).unwrap();
    let bad = Command::new(&py)
        .arg(repo().join("tests/python/check_mcap.py"))
        .arg(&damaged)
        .output()
        .unwrap();
    assert!(
        !bad.status.success(),
        "{}",
        String::from_utf8_lossy(&bad.stdout)
    );
}
