//! Config and start-up errors: each names the place (file:line:column or key), the value and
//! the valid range, and a daemon that cannot start leaves nothing half-running or half-written.

use std::net::UdpSocket;

use contactd_daemon::config::{Config, ConfigError};
use contactd_daemon::{Daemon, DaemonError};
use contactd_tests::{loopback_config, loopback_raw, valid};

fn err(text: &str) -> String {
    Config::from_toml_str(text, "contactd.toml")
        .expect_err(text)
        .to_string()
}

#[test]
fn unknown_keys_are_refused_in_every_section_with_their_position() {
    for (text, key, line) in [
        (
            "[fri]\nlisten = \"0.0.0.0:1\"\nwachdog_cycles = 3\n",
            "wachdog_cycles",
            3,
        ),
        ("[rt]\nmlock = true\n", "mlock", 2),
        ("[classifier]\nmodels = \"x\"\n", "models", 2),
        ("[record]\n\nflush_ms = 100\n", "flush_ms", 3),
        ("[telemetry]\ninterval = 1\n", "interval", 2),
        ("[publish]\nmax_subscriber = 3\n", "max_subscriber", 2),
        ("[fri]\n[gui]\n", "gui", 2),
        ("[foxglove]\nport = 8765\n", "port", 2),
    ] {
        let msg = err(text);
        assert!(msg.contains(key), "{msg}");
        assert!(msg.contains(&format!("contactd.toml:{line}:")), "{msg}");
    }
}

#[test]
fn bad_values_name_the_key_the_value_and_the_range() {
    for (text, needles) in [
        (
            "[fri]\nwatchdog_cycles = 0\n",
            &["fri.watchdog_cycles", "0", "1..=100"][..],
        ),
        (
            "[fri]\ntruth_phase_slot = 17\n",
            &["fri.truth_phase_slot", "17", "1..=16"],
        ),
        ("[fri]\ndscp = 64\n", &["fri.dscp", "64", "0..=63"]),
        (
            "[foxglove]\ndecimation = 0\n",
            &["foxglove.decimation", "0", "1..=10000"],
        ),
        (
            "[foxglove]\nchannels = [\"/lwr/wrench\", \"/wrench\"]\n",
            &["foxglove.channels[1]", "/wrench", "/classifier/output"],
        ),
        (
            "[foxglove]\nlisten = \"localhost\"\n",
            &["foxglove.listen", "localhost", "IP:PORT"],
        ),
        ("[fri]\npriority = 7\n", &["fri.priority", "7", "0..=6"]),
        (
            "[fri]\nlisten = \"localhost\"\n",
            &["fri.listen", "localhost", "IP:PORT"],
        ),
        (
            "[fri]\nallow = [\"10.0.0.300\"]\n",
            &["fri.allow[0]", "10.0.0.300"],
        ),
        (
            "[fri]\ncmd_flags = 2\n",
            &["fri.cmd_flags", "0x0002", "0x3535"],
        ),
        (
            "[fri]\nrecv_buffer_bytes = 10\n",
            &["fri.recv_buffer_bytes", "10", "1024..=1048576"],
        ),
        (
            "[rt]\nsched_fifo_priority = 100\n",
            &["rt.sched_fifo_priority", "100", "0..=99"],
        ),
        (
            "[rt]\nring_capacity = 8\n",
            &["rt.ring_capacity", "8", "64..=1048576"],
        ),
        (
            "[record]\nflush_interval_ms = 2000\n",
            &["record.flush_interval_ms", "2000", "10..=500"],
        ),
        (
            "[telemetry]\nstatus_interval_s = -1\n",
            &["telemetry.status_interval_s", "-1", "0.1..=3600"],
        ),
        (
            "[publish]\nmax_subscribers = 0\n",
            &["publish.max_subscribers", "0"],
        ),
    ] {
        let msg = err(text);
        for n in needles {
            assert!(msg.contains(n), "{text:?}: {msg:?} lacks {n:?}");
        }
    }
}

#[test]
fn wrong_types_and_syntax_give_line_and_column() {
    let msg = err("[fri]\nwatchdog_cycles = \"three\"\n");
    assert!(msg.contains("contactd.toml:2:"), "{msg}");
    let msg = err("[fri\nlisten = 1\n");
    assert!(msg.contains("contactd.toml:1:"), "{msg}");
}

#[test]
fn a_missing_config_file_is_named() {
    let e = Config::load(std::path::Path::new("/nonexistent/contactd.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/contactd.toml"));
}

#[test]
fn start_up_failures_are_errors_that_name_the_key_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("never.mcap");

    // A model file that does not exist.
    let missing = dir.path().join("no-model.json");
    let e = Daemon::start(loopback_config(Some(&missing), Some(&rec))).unwrap_err();
    assert!(matches!(e, DaemonError::Model { .. }), "{e}");
    assert!(e.to_string().contains("classifier.model") && e.to_string().contains("no-model.json"));

    // A model file that is not a model.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{\"version\": 1}").unwrap();
    let e = Daemon::start(loopback_config(Some(&bad), Some(&rec))).unwrap_err();
    assert!(matches!(e, DaemonError::Model { .. }), "{e}");

    // A prior material without a prior model: refused by validation, the one place that rule
    // lives (a validated Config cannot hold it, so the daemon never sees it).
    let mut raw = loopback_raw(None, Some(&rec));
    raw.prior.material = Some("shore30".into());
    let e = Config::from_raw(raw).unwrap_err();
    assert_eq!(e.key(), Some("prior.material"), "{e}");
    assert!(e.to_string().contains("prior.model"), "{e}");

    // The FRI port is taken.
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut raw = loopback_raw(None, Some(&rec));
    raw.fri.listen = Some(taken.local_addr().unwrap().to_string());
    let cfg = valid(raw);
    // SO_REUSEADDR does not let two UDP sockets share a unicast port on Linux unless both set it.
    let e = Daemon::start(cfg).unwrap_err();
    assert!(matches!(e, DaemonError::FriBind { .. }), "{e}");
    assert!(e.to_string().contains("fri.listen"));

    // The Foxglove port is taken (a TCP listener on it).
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let mut raw = loopback_raw(None, None);
    raw.foxglove.enabled = Some(true);
    raw.foxglove.listen = Some(taken.local_addr().unwrap().to_string());
    let e = Daemon::start(valid(raw)).unwrap_err();
    assert!(matches!(e, DaemonError::Foxglove(_)), "{e}");
    assert!(e.to_string().contains("foxglove.listen"), "{e}");

    // The recording directory does not exist.
    let cfg = loopback_config(None, Some(&dir.path().join("no/such/dir/x.mcap")));
    let e = Daemon::start(cfg).unwrap_err();
    assert!(matches!(e, DaemonError::Record { .. }), "{e}");

    // None of the failed starts left a recording behind.
    assert!(!rec.exists());
    assert!(!contactd_recording::mcap::partial_path(&rec).exists());
}

#[test]
fn the_shipped_config_file_is_valid_and_documents_every_key() {
    let path = contactd_tests::workspace_root().join("config/contactd.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let cfg = Config::from_toml_str(&text, "config/contactd.toml").unwrap();
    assert_eq!(cfg.fri().listen.port(), 49938);
    // Every key line has its comment directly above it.
    let mut prev_comment = false;
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('#') {
            prev_comment = true;
            continue;
        }
        if !t.is_empty() && !t.starts_with('[') {
            assert!(prev_comment, "undocumented key line: {line}");
        }
        prev_comment = false;
    }
}
