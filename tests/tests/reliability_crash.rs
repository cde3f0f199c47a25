//! Crash safety (issue 8, item 4), with the real `contactd` binary as a child process recording
//! a 1 kHz emulator session:
//!
//! * SIGKILL while recording: the recording (still `<out>.partial`) is recovered by `read_mcap`
//!   as truncated, with at most the last second missing; a good file already at `<out>` is
//!   untouched (outputs are written to a temporary name and renamed only when complete); a
//!   second recorder of the same output, live or after the kill, is refused and changes nothing.
//! * SIGTERM: the daemon finishes the recording cleanly (complete file, every measurement in
//!   it) and exits 0.

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use contactd_emulator::{Emulator, EmulatorConfig, ScriptStep};
use contactd_recording::mcap::{partial_path, read_mcap, write_mcap};
use contactd_tests::{bundled_run, contactd_binary, first_samples, test_model};

/// A free UDP port on 127.0.0.1 (bound and released; the daemon binds it right after).
fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free port")
        .port()
}

struct Daemon {
    child: Child,
    fri: SocketAddr,
    record: PathBuf,
}

/// Starts `contactd run` recording to `dir/session.mcap` and waits until it answers a status
/// query (the FRI socket is bound before the publisher starts).
fn start_daemon(dir: &Path) -> Daemon {
    let (fri_port, pub_port) = (free_port(), free_port());
    let cfg = dir.join("contactd.toml");
    std::fs::write(
        &cfg,
        format!(
            "[fri]\nlisten = \"127.0.0.1:{fri_port}\"\nrecv_buffer_bytes = 262144\n\
             [publish]\nlisten = \"127.0.0.1:{pub_port}\"\n\
             [record]\nflush_interval_ms = 250\n[telemetry]\nstatus_interval_s = 0\n"
        ),
    )
    .expect("config");
    let record = dir.join("session.mcap");
    let child = Command::new(contactd_binary())
        .current_dir(dir)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .arg("--model")
        .arg(&test_model().1)
        .arg("--record")
        .arg(&record)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawning contactd");
    let publish = SocketAddr::from(([127, 0, 0, 1], pub_port));
    let deadline = Instant::now() + Duration::from_secs(30);
    while contactd_subscriber::client::status(publish).is_err() {
        assert!(Instant::now() < deadline, "contactd did not come up");
        std::thread::sleep(Duration::from_millis(50));
    }
    Daemon {
        child,
        fri: SocketAddr::from(([127, 0, 0, 1], fri_port)),
        record,
    }
}

/// Runs a second `contactd run` recording to `record` (own ports) to completion and returns its
/// exit status and stderr: it must refuse at once, so a timeout is a failure.
fn second_recorder(dir: &Path, record: &Path) -> (std::process::ExitStatus, String) {
    let cfg = dir.join("second.toml");
    std::fs::write(
        &cfg,
        format!(
            "[fri]\nlisten = \"127.0.0.1:{}\"\n[publish]\nlisten = \"127.0.0.1:{}\"\n",
            free_port(),
            free_port()
        ),
    )
    .expect("config");
    let mut child = Command::new(contactd_binary())
        .current_dir(dir)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .arg("--record")
        .arg(record)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning the second contactd");
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("a second recorder of the same file kept running");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().expect("stderr"), &mut err)
        .expect("stderr");
    (status, err)
}

fn emulator(seconds: f64) -> Emulator {
    let cfg = EmulatorConfig {
        period_ms: 1,
        script: vec![
            ScriptStep::FriOpen { seq: None },
            ScriptStep::Wait { seconds },
            ScriptStep::FriClose,
        ],
        at_end: contactd_emulator::config::AtEnd::Loop,
        ..EmulatorConfig::default()
    };
    Emulator::new(cfg, first_samples(&bundled_run("shore30", 0), 2000)).expect("emulator")
}

#[test]
fn sigkill_while_recording_loses_at_most_the_last_second() {
    let dir = tempfile::tempdir().expect("tempdir");
    // A good recording already sits at the output path when the daemon starts.
    let out = dir.path().join("session.mcap");
    write_mcap(&first_samples(&bundled_run("shore6", 0), 100), &out).expect("good file");
    let good = std::fs::read(&out).expect("good bytes");
    let mut d = start_daemon(dir.path());

    let em = emulator(60.0)
        .spawn(d.fri, Duration::from_secs(90))
        .expect("emulator");
    std::thread::sleep(Duration::from_millis(1000));
    // A second recorder of the same output is refused and leaves the live recording alone
    // (reliability finding 2: the two used to share `<out>.partial`).
    let (status, err) = second_recorder(dir.path(), &out);
    assert!(!status.success(), "second recorder: {status:?}");
    assert!(err.contains("another process is writing"), "{err}");
    std::thread::sleep(Duration::from_millis(1500));
    em.stop();
    d.child.kill().expect("SIGKILL");
    let status = d.child.wait().expect("wait");
    let report = em.join().expect("emulator report");
    assert!(!status.success(), "killed, yet {status:?}");

    assert_eq!(
        std::fs::read(&d.record).expect("output"),
        good,
        "the good file was overwritten"
    );
    let partial = partial_path(&d.record);
    let (run, rr) = read_mcap(&partial).expect("recovering the killed recording");
    assert!(rr.truncated, "{rr:?}");
    let sent = report.sent;
    let recovered = run.len() as u64;
    let lost_s = (sent.saturating_sub(recovered)) as f64 * 1e-3;
    eprintln!(
        "SIGKILL at {sent} measurements: recovered {recovered} ({} chunks), lost {lost_s:.3} s",
        rr.chunks_recovered
    );
    assert!(recovered <= sent);
    assert!(lost_s <= 1.0, "lost {lost_s} s of recording");
    assert!(run.t.windows(2).all(|w| w[1] > w[0]));

    // Restarting on the same output does not destroy what the killed session left.
    let leftover = std::fs::read(&partial).expect("leftover");
    let (status, err) = second_recorder(dir.path(), &out);
    assert!(!status.success(), "restart over a leftover: {status:?}");
    assert!(err.contains("interrupted recording"), "{err}");
    assert_eq!(std::fs::read(&partial).expect("leftover"), leftover);
}

#[test]
fn sigterm_finishes_the_recording_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut d = start_daemon(dir.path());
    let report = emulator(1.0)
        .run_blocking(d.fri, Duration::from_secs(30))
        .expect("emulator run");
    let status = Command::new("kill")
        .args(["-TERM", &d.child.id().to_string()])
        .status()
        .expect("kill -TERM");
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let exit = loop {
        if let Some(s) = d.child.try_wait().expect("try_wait") {
            break s;
        }
        assert!(Instant::now() < deadline, "contactd ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(exit.success(), "{exit:?}");
    assert!(
        !partial_path(&d.record).exists(),
        "the temporary file was left behind"
    );
    let (_, rr) = read_mcap(&d.record).expect("the finished recording");
    assert!(!rr.truncated, "{rr:?}");
    assert_eq!(
        rr.messages_by_topic.get("/lwr/wrench").copied(),
        Some(report.answered),
        "every answered measurement recorded"
    );
    assert_eq!(report.answered, report.sent);
}
