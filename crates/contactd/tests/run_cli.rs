//! `contactd run` as a process: flags override the config, FRI is answered without a model,
//! and SIGTERM finishes the recording cleanly (renamed from `.partial`, readable, complete).
// Tests and benchmarks drive real threads and real time; clippy.toml's rules are for the
// daemon's own code.
#![allow(clippy::disallowed_methods)]

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use contactd_fri::wire::{CMD_LEN, CmdRepr, MSR_LEN, MsrRepr};

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn run_answers_fri_and_sigterm_finishes_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let cfg = dir.path().join("contactd.toml");
    // The file says one port, the flag another: the flag wins.
    std::fs::write(
        &cfg,
        "[fri]\nlisten = \"127.0.0.1:9\"\n[telemetry]\nstatus_interval_s = 0\n",
    )
    .unwrap();
    let fri = free_port();
    let publish = free_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_contactd"))
        // Flight-recorder dumps (blackbox.dir is relative) land in the temp dir.
        .current_dir(dir.path())
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--fri-listen", &format!("127.0.0.1:{fri}")])
        .args(["--publish-listen", &format!("127.0.0.1:{publish}")])
        .arg("--record")
        .arg(&rec)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    let krc = UdpSocket::bind("127.0.0.1:0").unwrap();
    krc.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; MSR_LEN];
    let mut reply = [0u8; 1024];
    // The daemon needs a moment to bind; retry the first measurement until it answers.
    let start = Instant::now();
    let mut answered = 0u16;
    let mut seq = 0u16;
    while answered < 50 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "no answers from contactd run"
        );
        let m = MsrRepr {
            send_seq: seq,
            ..MsrRepr::default()
        };
        m.emit(&mut buf);
        krc.send_to(&buf, ("127.0.0.1", fri)).unwrap();
        if let Ok((n, _)) = krc.recv_from(&mut reply) {
            assert_eq!(n, CMD_LEN);
            assert_eq!(CmdRepr::parse(&reply[..n]).unwrap().refl_seq, seq);
            answered += 1;
            seq += 1;
        } else if answered > 0 {
            panic!("measurement {seq} was not answered");
        }
    }
    // Let the recorder catch up, then ask the daemon to stop.
    std::thread::sleep(Duration::from_millis(200));
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let exit = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "contactd run did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        exit.success(),
        "exit {exit:?}\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("answer rate 1.0000"), "{stdout}");

    assert!(rec.exists(), "recording renamed from .partial");
    let (run, report) = contactd_recording::mcap::read_mcap(&rec).unwrap();
    assert!(!report.truncated);
    assert_eq!(run.len(), usize::from(answered));
    assert!(report.attachments.iter().any(|a| a.name == "contactd.toml"));
}

/// SIGUSR1 asks the running daemon's flight recorder for a dump (`docs/blackbox.md`): the
/// file appears with the `request` trigger and holds the measurements answered before it.
#[test]
fn sigusr1_writes_a_flight_recorder_dump() {
    let dir = tempfile::tempdir().unwrap();
    let bb = dir.path().join("bb");
    let cfg = dir.path().join("contactd.toml");
    // Only the request trigger, so a late reply on a loaded host cannot take the dump first.
    std::fs::write(
        &cfg,
        format!(
            "[telemetry]\nstatus_interval_s = 0\n[blackbox]\ndir = {:?}\npost_s = 0.2\n\
             triggers = [\"request\"]\n",
            bb.display().to_string()
        ),
    )
    .unwrap();
    let fri = free_port();
    let child = Command::new(env!("CARGO_BIN_EXE_contactd"))
        .current_dir(dir.path())
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--fri-listen", &format!("127.0.0.1:{fri}")])
        .args(["--publish-listen", &format!("127.0.0.1:{}", free_port())])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let krc = UdpSocket::bind("127.0.0.1:0").unwrap();
    krc.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut buf = [0u8; MSR_LEN];
    let mut reply = [0u8; 1024];
    let mut seq = 0u16;
    let mut answered = Vec::new();
    // One measurement, answered or timed out; the daemon needs a moment to bind at first.
    let mut cycle = |seq: &mut u16| {
        MsrRepr {
            send_seq: *seq,
            ..MsrRepr::default()
        }
        .emit(&mut buf);
        krc.send_to(&buf, ("127.0.0.1", fri)).unwrap();
        *seq = seq.wrapping_add(1);
        krc.recv_from(&mut reply)
            .ok()
            .and_then(|(n, _)| CmdRepr::parse(&reply[..n]).ok())
            .map(|c| c.refl_seq)
    };
    let start = Instant::now();
    while answered.len() < 100 {
        assert!(start.elapsed() < Duration::from_secs(20), "no answers");
        answered.extend(cycle(&mut seq));
    }
    assert!(
        Command::new("kill")
            .args(["-USR1", &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    // Keep the controller talking while the dump's post window passes and the file is written,
    // at a controller's rate: the history holds (history_s + post_s) x rate_hz records, and an
    // unpaced loop on a fast host could push the first measurements out of it meanwhile.
    let dump = loop {
        std::thread::sleep(Duration::from_millis(1));
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "no dump in {}",
            bb.display()
        );
        cycle(&mut seq);
        let found = std::fs::read_dir(&bb).ok().and_then(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .find(|p| p.to_string_lossy().ends_with("-request.mcap"))
        });
        if let Some(p) = found {
            break p;
        }
    };
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let d = contactd_daemon::blackbox::read_dump(&dump).unwrap();
    assert_eq!(d.triggers[0].kind, "request");
    // The history holds the measurements answered before the request (10 s by default).
    let seqs: Vec<u16> = d.cycles.iter().map(|c| c.fri_seq).collect();
    for s in &answered {
        assert!(seqs.contains(s), "measurement {s} missing from the dump");
    }
}
