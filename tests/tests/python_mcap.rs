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
    SessionWriter, WriterOptions, read_mcap, write_mcap, write_mcap_with,
};
use contactd_recording::{DEFAULT_PHASE_NAMES, Run};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("CONTACTD_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = repo().join(".venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

fn require_packages(py: &Path) {
    let out = Command::new(py)
        .args(["-c", "import mcap, mcap_ros2, jsonschema"])
        .output();
    match out {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "{} cannot import mcap / mcap_ros2 / jsonschema ({}): run scripts/test.sh, which creates \
             .venv from tests/python/requirements.txt (or set CONTACTD_PYTHON)",
            py.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => panic!(
            "cannot run {} ({e}): run scripts/test.sh, which creates .venv from \
             tests/python/requirements.txt (or set CONTACTD_PYTHON)",
            py.display()
        ),
    }
}

fn check(files: &[&Path], spec: &serde_json::Value) -> String {
    let py = python();
    require_packages(&py);
    let out = Command::new(&py)
        .arg(repo().join("tests/python/check_mcap.py"))
        .args(files)
        .arg("--expect-json")
        .arg(spec.to_string())
        .output()
        .expect("run check_mcap.py");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "check_mcap.py failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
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
                           "/classifier/likelihoods": 2000, "/classifier/decision": 2000},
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
