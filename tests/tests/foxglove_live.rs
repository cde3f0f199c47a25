//! The live Foxglove view, end to end over 127.0.0.1, checked by an independent client: the
//! npm package `@foxglove/ws-protocol` (`tests/node/foxglove_client.mjs`, installed by
//! `scripts/test.sh` with `npm ci` from the pinned `tests/node/package-lock.json`).
//!
//! 1. The FRI emulator replays 2000 samples of a held-out bundled run into a daemon with a
//!    model, the bundled behaviour prior and `[foxglove]` on; the node client subscribes to every
//!    channel and a UDP subscriber runs beside it. The Foxglove stream must equal the UDP stream
//!    sample for sample (same seq set, decisions, log-likelihoods, posteriors, flags), the
//!    wrench must be the replayed run's, and every message's log time its receive time.
//! 2. A client that subscribes and then never reads again, and one that is killed mid-session,
//!    cost the FRI loop nothing: every measurement answered, nothing dropped on the UDP path or
//!    on the Foxglove ring.
//!
//! Timing-independent like `daemon_loopback.rs`: `naive_sleep` schedule, MON only.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use contactd_daemon::Daemon;
use contactd_daemon::config::RawConfig;
use contactd_daemon::sample::flags;
use contactd_emulator::Emulator;
use contactd_subscriber::SampleRepr;
use contactd_subscriber::protocol::NO_DECISION;
use contactd_tests::*;
use serde_json::Value;

const N: usize = 2000;
const ALL: &str = "/lwr/wrench,/classifier/output,/prior/expected,/link/health";

fn config(model: &Path) -> RawConfig {
    let mut raw = loopback_raw(Some(model), None);
    ride_out_host_stalls(&mut raw);
    raw.prior.model = Some(workspace_root().join("config/models/prior.json"));
    raw.prior.material = Some("shore30".into());
    raw.foxglove.enabled = Some(true);
    raw.foxglove.listen = Some("127.0.0.1:0".into());
    raw
}

/// A node client; its stdout's lines come through the channel.
struct Node {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Node {
    fn start(addr: std::net::SocketAddr, topics: &str, out: &Path, mode: &str) -> Node {
        let script = workspace_root().join("tests/node/foxglove_client.mjs");
        assert!(
            workspace_root()
                .join("tests/node/node_modules/@foxglove/ws-protocol")
                .exists(),
            "tests/node/node_modules is missing: run scripts/test.sh (it runs `npm ci` in tests/node)"
        );
        let mut child = Command::new("node")
            .arg(&script)
            .args(["--url", &format!("ws://{addr}")])
            .args(["--topics", topics])
            .arg("--out")
            .arg(out)
            .args(["--mode", mode, "--max-s", "180"])
            .stdout(Stdio::piped())
            .spawn()
            .expect("running node (node 20 is needed for the Foxglove client test)");
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        Node { child, lines }
    }

    /// Waits for `subscribed <n>` (not a deadline on the daemon: the client's own start-up).
    fn wait_subscribed(&self, n: usize) {
        let want = format!("subscribed {n}");
        loop {
            match self.lines.recv_timeout(Duration::from_secs(60)) {
                Ok(l) if l == want => return,
                Ok(_) => {}
                Err(e) => panic!("the node client never subscribed ({e})"),
            }
        }
    }

    /// Waits for the client to end after the daemon closed the connection.
    fn wait_closed(mut self) {
        for _ in 0..600 {
            if let Some(st) = self.child.try_wait().unwrap() {
                assert!(st.success(), "node client: {st}");
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        panic!("the node client did not end after the daemon stopped");
    }
}

/// Messages (log time, message) by topic.
type ByTopic = BTreeMap<String, Vec<(u64, Value)>>;

/// Messages by topic from the client's output file, plus the advertised channels.
fn read_out(path: &Path) -> (Vec<Value>, ByTopic) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut adv = Vec::new();
    let mut by = ByTopic::new();
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
        if let Some(a) = v.get("advertise") {
            adv.extend(a.as_array().unwrap().iter().cloned());
            continue;
        }
        let t: u64 = v["log_time"].as_str().unwrap().parse().unwrap();
        by.entry(v["topic"].as_str().unwrap().to_owned())
            .or_default()
            .push((t, v["msg"].clone()));
    }
    (adv, by)
}

fn stamp_ns(m: &Value) -> u64 {
    m["stamp"]["sec"].as_u64().unwrap() * 1_000_000_000 + m["stamp"]["nsec"].as_u64().unwrap()
}

fn opt_dec(v: &Value) -> u8 {
    v.as_u64().map_or(NO_DECISION, |d| d as u8)
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect()
}

#[test]
fn the_foxglove_stream_equals_the_udp_stream_sample_for_sample() {
    let (_model, model_path) = test_model();
    let run = first_samples(&bundled_run("shore30", 5), N);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("foxglove.jsonl");
    let handle = Daemon::start(valid(config(model_path))).expect("starting the daemon");
    let phases = handle.phases().to_vec();
    let fox = handle.foxglove_addr().expect("foxglove on");
    let node = Node::start(fox, ALL, &out, "read");
    node.wait_subscribed(4);
    let mut sub = subscribe(&handle);
    let em = Emulator::new(mon_replay(5.0), run.clone())
        .unwrap()
        .spawn(handle.fri_addr(), Duration::from_secs(120))
        .unwrap();
    let udp = collect_until(&mut sub, Duration::from_millis(300), || em.is_finished());
    let report = em.join().unwrap();
    // Let a link-health record (once a second) go out after the run, then stop.
    std::thread::sleep(Duration::from_millis(1200));
    let stats = handle.foxglove_stats().unwrap();
    let _ = sub.close();
    let summary = handle.shutdown();
    node.wait_closed();

    assert_eq!(report.answered, report.sent, "{}", report.summary());
    let rings = &summary.snapshot.rings;
    assert_eq!(rings.to_publisher_drops, 0);
    assert_eq!(rings.to_foxglove_drops, 0);
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);
    assert_eq!(stats.discarded, 0, "a client was connected all along");

    let (adv, by) = read_out(&out);
    for a in &adv {
        assert_eq!(a["encoding"], "json", "{a}");
        assert_eq!(a["schemaEncoding"], "jsonschema", "{a}");
        let schema: Value = serde_json::from_str(a["schema"].as_str().unwrap()).unwrap();
        assert_eq!(schema["type"], "object");
    }
    let topics: BTreeSet<&str> = adv.iter().map(|a| a["topic"].as_str().unwrap()).collect();
    assert_eq!(topics, ALL.split(',').collect());

    // /classifier/output: the same samples as UDP, with the same values.
    let udp_by: BTreeMap<u64, &SampleRepr> = udp.iter().map(|s| (s.seq, s)).collect();
    let outs = &by["/classifier/output"];
    let fox_seqs: BTreeSet<u64> = outs
        .iter()
        .map(|(_, m)| m["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(fox_seqs.len(), outs.len(), "each sample once");
    assert_eq!(
        fox_seqs,
        udp_by.keys().copied().collect::<BTreeSet<_>>(),
        "same seq set"
    );
    let mut valid = 0;
    let mut last_t = 0;
    for (t, m) in outs {
        let s = udp_by[&m["seq"].as_u64().unwrap()];
        assert!(*t >= last_t, "log times in order");
        last_t = *t;
        assert_eq!(m["fri_seq"].as_u64().unwrap(), u64::from(s.fri_seq));
        assert_eq!(m["flags"].as_u64().unwrap(), u64::from(s.flags), "{m}");
        assert_eq!(m["valid"].as_bool().unwrap(), s.valid);
        assert_eq!(m["truth_phase"].as_i64().unwrap(), i64::from(s.truth_phase));
        if s.flags & flags::CONTROLLER_LOST == 0 {
            assert_eq!(*t, s.recv_realtime_ns, "log time = receive time");
            assert_eq!(stamp_ns(m), s.recv_realtime_ns);
        }
        if !s.valid {
            continue;
        }
        valid += 1;
        assert_eq!(opt_dec(&m["decision"]), s.decision);
        assert_eq!(opt_dec(&m["decision_filtered"]), s.decision_filtered);
        let name = m["decision_filtered_name"].as_str().unwrap();
        assert_eq!(name, phases[usize::from(s.decision_filtered)]);
        let n = usize::from(s.n_phases);
        assert_eq!(f64s(&m["log_likelihood"]), s.log_likelihood[..n].to_vec());
        assert_eq!(f64s(&m["posterior"]), s.posterior[..n].to_vec());
        assert_eq!(
            f64s(&m["posterior_filtered"]),
            s.posterior_filtered[..n].to_vec()
        );
        assert_eq!(m["margin"].as_f64().unwrap(), s.margin);
        assert_eq!(m["novelty"].as_f64(), s.novelty);
    }
    assert!(valid >= N, "{valid} valid outputs compared");

    // /lwr/wrench: every measurement, with the replayed run's values (f32 on the wire).
    let meas: Vec<&SampleRepr> = udp
        .iter()
        .filter(|s| s.flags & flags::CONTROLLER_LOST == 0)
        .collect();
    let wrench = &by["/lwr/wrench"];
    assert_eq!(wrench.len(), meas.len());
    let first = meas[0].fri_seq;
    let mut compared = 0;
    for (t, m) in wrench {
        let s = udp_by[&m["seq"].as_u64().unwrap()];
        assert_eq!(*t, s.recv_realtime_ns);
        let k = replay_index(s, first);
        if k >= N {
            continue;
        }
        let got: Vec<f32> = ["fx", "fy", "fz", "tx", "ty", "tz"]
            .iter()
            .map(|c| m[c].as_f64().unwrap() as f32)
            .collect();
        let want: Vec<f32> = run.wrench[k].iter().map(|&v| v as f32).collect();
        assert_eq!(got, want, "wrench of sample {k}");
        compared += 1;
    }
    assert_eq!(compared, N);

    // /prior/expected: one per measurement, valid ones with numbers.
    let prior = &by["/prior/expected"];
    assert_eq!(prior.len(), meas.len());
    let valid_prior = prior
        .iter()
        .filter(|(_, m)| m["valid"].as_bool().unwrap())
        .inspect(|(_, m)| assert!(m["expected"]["fz"].is_number() && m["deviation"].is_number()))
        .count();
    // Contact (and so a valid prior) starts about 10 s into these 20 s.
    assert!(valid_prior > N / 4, "{valid_prior} valid prior outputs");

    // /link/health: the once-a-second record, in order.
    let health = &by["/link/health"];
    assert!(!health.is_empty());
    for (t, m) in health {
        assert_eq!(m["type"], "health");
        assert_eq!(*t, m["realtime_ns"].as_u64().unwrap());
    }
    assert!(
        health
            .windows(2)
            .all(|w| w[1].1["seq"].as_u64() > w[0].1["seq"].as_u64())
    );
}

#[test]
fn a_blocked_and_a_vanished_client_cost_the_fri_loop_nothing() {
    let (_model, model_path) = test_model();
    let run = first_samples(&bundled_run("shore30", 5), N);
    let dir = tempfile::tempdir().unwrap();
    let handle = Daemon::start(valid(config(model_path))).expect("starting the daemon");
    let fox = handle.foxglove_addr().unwrap();
    let mut blocked = Node::start(fox, ALL, &dir.path().join("blocked.jsonl"), "block");
    blocked.wait_subscribed(4);
    let mut vanishing = Node::start(fox, ALL, &dir.path().join("vanish.jsonl"), "read");
    vanishing.wait_subscribed(4);
    let mut sub = subscribe(&handle);
    let em = Emulator::new(mon_replay(5.0), run)
        .unwrap()
        .spawn(handle.fri_addr(), Duration::from_secs(120))
        .unwrap();
    // Kill the second client once a quarter of the run went by (no close handshake).
    let mut udp = Vec::new();
    let mut killed = false;
    loop {
        if let Ok(Some(contactd_subscriber::client::Message::Sample(s))) =
            sub.recv(Duration::from_millis(20))
        {
            udp.push(s);
        }
        if !killed && udp.len() >= N / 4 {
            vanishing.child.kill().unwrap();
            let _ = vanishing.child.wait();
            killed = true;
        }
        if em.is_finished() {
            udp.extend(collect_until(&mut sub, Duration::from_millis(300), || true));
            break;
        }
    }
    let report = em.join().unwrap();
    let _ = sub.close();
    let summary = handle.shutdown();
    let _ = blocked.child.kill();
    let _ = blocked.child.wait();

    assert!(killed);
    let why = format!("{}\n{:?}", report.summary(), summary.snapshot.fri);
    assert!(report.sent as usize >= N, "{why}");
    assert_eq!(report.answered, report.sent, "{why}");
    let v = &report.violations;
    assert_eq!(v.total() - v.late_reply, 0, "{v:?}");
    let rings = &summary.snapshot.rings;
    assert_eq!(rings.fri_to_classifier_drops, 0);
    assert_eq!(rings.to_publisher_drops, 0);
    assert_eq!(
        rings.to_foxglove_drops, 0,
        "the server thread kept draining its ring"
    );
    let meas = udp
        .iter()
        .filter(|s| s.flags & flags::CONTROLLER_LOST == 0)
        .count();
    assert_eq!(meas as u64, report.sent, "every measurement reached UDP");
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);
}

/// The layout users import names only topics we serve and fields their schemas have (the
/// Foxglove app itself cannot run here; this is what can be checked without it).
#[test]
fn the_layout_file_names_only_served_topics_and_schema_fields() {
    use contactd_daemon::foxglove::{SCHEMA_HEALTH, SCHEMA_OUTPUT, SCHEMA_PRIOR, SCHEMA_WRENCH};
    let schemas: BTreeMap<&str, Value> = [
        ("/lwr/wrench", SCHEMA_WRENCH),
        ("/classifier/output", SCHEMA_OUTPUT),
        ("/prior/expected", SCHEMA_PRIOR),
        ("/link/health", SCHEMA_HEALTH),
    ]
    .into_iter()
    .map(|(t, s)| (t, serde_json::from_str(s).unwrap()))
    .collect();
    let text = std::fs::read_to_string(workspace_root().join("docs/foxglove/contactd-layout.json"))
        .unwrap();
    let layout: Value = serde_json::from_str(&text).unwrap();
    let panels = layout["configById"].as_object().unwrap();
    assert!(panels.keys().any(|k| k.starts_with("StateTransitions!")));
    assert!(panels.keys().filter(|k| k.starts_with("Plot!")).count() >= 3);
    let mut checked = 0;
    for cfg in panels.values() {
        let mut paths: Vec<&str> = cfg["paths"]
            .as_array()
            .map(|a| a.iter().map(|p| p["value"].as_str().unwrap()).collect())
            .unwrap_or_default();
        paths.extend(cfg["topicPath"].as_str());
        for p in paths {
            let (topic, fields) = p.split_once('.').unwrap_or((p, ""));
            let mut schema = &schemas[topic];
            for f in fields.split('.').filter(|f| !f.is_empty()) {
                let name = f.split('[').next().unwrap();
                schema = schema["properties"]
                    .get(name)
                    .unwrap_or_else(|| panic!("{p}: no field {name}"));
            }
            checked += 1;
        }
    }
    assert!(checked >= 15, "{checked} paths");
}
