//! The fleet key space read by software nobody here wrote: the PyPI `eclipse-zenoh` client
//! (`tests/python/zenoh_fleet.py`) subscribes to `contactd/*/…` on a loopback endpoint while
//! two daemons (two robots) classify replays, and the test compares what it decoded with what
//! the UDP subscriber protocol delivered, sample for sample. Also: queryables (latest state,
//! model card, config), liveliness (each robot comes and goes), and a consumer that connects
//! and never reads costs the FRI loop nothing.
//!
//! ROS 2 without a ROS install: `tests/python/ros2_zenoh.py` subscribes to the topics by
//! rmw_zenoh's key expressions, decodes the CDR with PyPI `rosbags` and reads the rmw_zenoh
//! attachment and liveliness graph; the test compares it with the UDP stream.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use contactd_daemon::Daemon;
use contactd_daemon::sample::flags;
use contactd_emulator::Emulator;
use contactd_tests::*;
use serde_json::Value;

const N: usize = 1500;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A loopback daemon config with the test model and `[zenoh]` on for `robot`,
/// listening on `listen`, scouting off (the tests connect explicitly).
fn zenoh_raw(robot: &str, listen: &str) -> contactd_daemon::config::RawConfig {
    let (_, model_path) = test_model();
    let mut raw = loopback_raw(Some(model_path), None);
    ride_out_host_stalls(&mut raw);
    raw.zenoh.enabled = Some(true);
    raw.zenoh.robot = Some(robot.to_owned());
    raw.zenoh.scouting = Some(false);
    raw.zenoh.listen = Some(vec![listen.to_owned()]);
    raw
}

struct Consumer {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Consumer {
    fn start(endpoint: &str) -> Consumer {
        Consumer::start_script("zenoh_fleet.py", &["--connect", endpoint])
    }

    fn start_script(script: &str, args: &[&str]) -> Consumer {
        let script = workspace_root().join("tests/python").join(script);
        let mut child = Command::new(python())
            .arg(script)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("starting the Python zenoh consumer (run scripts/test.sh for the venv)");
        let stdin = child.stdin.take().unwrap();
        let stdout = BufReader::new(child.stdout.take().unwrap());
        let mut c = Consumer {
            child,
            stdin,
            stdout,
        };
        let ready = c.line();
        assert_eq!(ready["ready"], true, "consumer said {ready}");
        c
    }

    fn line(&mut self) -> Value {
        let mut l = String::new();
        let n = self.stdout.read_line(&mut l).expect("reading the consumer");
        assert!(
            n > 0,
            "the Python consumer ended early (is eclipse-zenoh installed?)"
        );
        serde_json::from_str(&l).unwrap_or_else(|e| panic!("consumer line {l:?}: {e}"))
    }

    fn send(&mut self, cmd: &str) -> Value {
        writeln!(self.stdin, "{cmd}").unwrap();
        self.stdin.flush().unwrap();
        self.line()
    }
}

impl Drop for Consumer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn python_zenoh_client_sees_two_robots_sample_for_sample_and_their_coming_and_going() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let robots = ["lwr-a", "lwr-b"];
    let mut handles = Vec::new();
    for (i, robot) in robots.iter().enumerate() {
        // Robot a listens on the known endpoint; robot b connects to it: a two-peer fleet
        // the consumer joins through a.
        let mut raw = if i == 0 {
            zenoh_raw(robot, &endpoint)
        } else {
            let mut raw = zenoh_raw(robot, "tcp/127.0.0.1:0");
            raw.zenoh.connect = Some(vec![endpoint.clone()]);
            raw
        };
        raw.zenoh.ros2 = Some(false);
        handles.push(Daemon::start(valid(raw)).expect("daemon with [zenoh]"));
    }
    let mut consumer = Consumer::start(&endpoint);
    // Peers exchange their declarations asynchronously; give the routes a moment.
    std::thread::sleep(std::time::Duration::from_millis(1500));

    let mut udp: Vec<_> = handles.iter().map(subscribe).collect();
    let runs = [
        first_samples(&bundled_run("shore30", 5), N),
        first_samples(&bundled_run("shore6", 5), N),
    ];
    let ems: Vec<_> = handles
        .iter()
        .zip(runs.iter())
        .map(|(h, run)| {
            Emulator::new(mon_replay(5.0), run.clone())
                .unwrap()
                .spawn(h.fri_addr(), std::time::Duration::from_secs(120))
                .unwrap()
        })
        .collect();
    // One receiving thread per subscriber: a socket left unread while the other is drained
    // would overflow its receive buffer.
    let udp_samples: Vec<_> = std::thread::scope(|sc| {
        let hs: Vec<_> = udp
            .iter_mut()
            .zip(ems.iter())
            .map(|(sub, em)| {
                sc.spawn(move || {
                    collect_until(sub, std::time::Duration::from_millis(500), || {
                        em.is_finished()
                    })
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let reports: Vec<_> = ems.into_iter().map(|e| e.join().unwrap()).collect();
    for r in &reports {
        assert_eq!(r.answered, r.sent, "{}", r.summary());
    }

    let q = consumer.send("query");
    for h in handles {
        let _ = h.shutdown();
    }
    let result = consumer.send("stop");
    let got = &result["result"];
    assert_eq!(
        got["errors"].as_array().unwrap().len(),
        0,
        "{}",
        got["errors"]
    );

    for (i, robot) in robots.iter().enumerate() {
        let udp: Vec<_> = udp_samples[i]
            .iter()
            .filter(|s| s.flags & flags::CONTROLLER_LOST == 0)
            .collect();
        assert!(udp.len() >= N, "robot {robot}: UDP got {}", udp.len());
        let states = got["state"][robot].as_array().unwrap_or_else(|| {
            panic!(
                "no state from {robot}: {}",
                &result.to_string()[..500.min(result.to_string().len())]
            )
        });
        let wrenches = got["wrench"][robot].as_array().unwrap();
        // Same sequence set, same decisions, same wrench (as f32 → JSON → f64).
        let by_seq: BTreeMap<u64, &Value> = states
            .iter()
            .map(|s| (s["v"]["seq"].as_u64().unwrap(), &s["v"]))
            .collect();
        let wr: BTreeMap<u64, &Value> = wrenches
            .iter()
            .map(|s| (s["v"]["seq"].as_u64().unwrap(), &s["v"]))
            .collect();
        assert_eq!(by_seq.len(), states.len(), "{robot}: no duplicates");
        assert_eq!(by_seq.len(), udp.len(), "{robot}: every sample on Zenoh");
        for s in &udp {
            let z = by_seq
                .get(&s.seq)
                .unwrap_or_else(|| panic!("{robot}: seq {} missing on Zenoh", s.seq));
            assert_eq!(z["fri_seq"].as_u64(), Some(u64::from(s.fri_seq)));
            // JSON writes "no decision" (255 on the binary wire) as null.
            let dec = |v: &Value| v.as_u64().unwrap_or(255);
            assert_eq!(
                dec(&z["decision"]),
                u64::from(s.decision),
                "{robot} seq {}",
                s.seq
            );
            assert_eq!(dec(&z["decision_filtered"]), u64::from(s.decision_filtered));
            let w = wr
                .get(&s.seq)
                .unwrap_or_else(|| panic!("{robot}: wrench seq {} missing", s.seq));
            assert_eq!(w["fri_seq"].as_u64(), Some(u64::from(s.fri_seq)));
        }
        assert_eq!(states[0]["enc"], "application/json");

        // Queryables: latest state, a model card with the model's phases, the config.
        let answers = &q["query"];
        let of = |sel: &str| -> Vec<Value> {
            answers[sel]
                .as_array()
                .unwrap()
                .iter()
                .filter(|a| a["key"].as_str().is_some_and(|k| k.contains(robot)))
                .cloned()
                .collect()
        };
        let latest = of("contactd/*/state");
        assert_eq!(latest.len(), 1, "{robot}: {answers}");
        assert_eq!(
            latest[0]["body"]["seq"].as_u64(),
            udp.last().map(|s| s.seq),
            "the latest state is the last sample"
        );
        let card = of("contactd/*/model");
        assert_eq!(card[0]["body"]["loaded"], true);
        assert_eq!(card[0]["body"]["phases"].as_array().unwrap().len(), 5);
        let conf = of("contactd/*/config");
        assert!(
            conf[0]["body"]
                .as_str()
                .unwrap()
                .contains(&format!("robot = \"{robot}\"")),
            "{conf:?}"
        );

        // Liveliness: the token came (PUT) and went (DELETE) with the daemon.
        let alive = &got["alive"][format!("contactd/{robot}")];
        let kinds: Vec<&str> = alive
            .as_array()
            .unwrap()
            .iter()
            .filter_map(Value::as_str)
            .collect();
        assert_eq!(kinds.first(), Some(&"SampleKind.PUT"), "{robot}: {kinds:?}");
        assert_eq!(
            kinds.last(),
            Some(&"SampleKind.DELETE"),
            "{robot}: {kinds:?}"
        );
    }
}

#[test]
fn a_zenoh_consumer_that_never_reads_costs_the_fri_loop_nothing() {
    // A raw TCP client that completes no Zenoh handshake and reads nothing, plus a Python
    // consumer that subscribes and is then frozen (SIGSTOP): the daemon must still answer every
    // measurement and deliver every sample to the UDP subscriber.
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let raw = zenoh_raw("lwr-stuck", &endpoint);
    let handle = Daemon::start(valid(raw)).expect("daemon with [zenoh]");
    let _silent = std::net::TcpStream::connect(("127.0.0.1", port)).expect("raw TCP client");
    let consumer = Consumer::start(&endpoint);
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let pid = consumer.child.id() as i32;
    // SAFETY: kill(2) on our own child's pid; no memory is involved.
    #[allow(unsafe_code)]
    unsafe {
        libc::kill(pid, libc::SIGSTOP);
    }
    let mut sub = subscribe(&handle);
    let run = first_samples(&bundled_run("shore30", 5), N);
    let em = Emulator::new(mon_replay(5.0), run)
        .unwrap()
        .spawn(handle.fri_addr(), std::time::Duration::from_secs(120))
        .unwrap();
    let samples = collect_until(&mut sub, std::time::Duration::from_millis(500), || {
        em.is_finished()
    });
    let report = em.join().unwrap();
    let summary = handle.shutdown();
    // SAFETY: as above.
    #[allow(unsafe_code)]
    unsafe {
        libc::kill(pid, libc::SIGCONT);
    }
    drop(consumer);
    assert_eq!(report.answered, report.sent, "{}", report.summary());
    let measured = samples
        .iter()
        .filter(|s| s.flags & flags::CONTROLLER_LOST == 0)
        .count();
    assert!(measured >= N, "UDP subscriber got {measured} of {N}");
    let snap = &summary.snapshot;
    assert_eq!(snap.rings.to_publisher_drops, 0);
    let z = snap.zenoh.as_ref().expect("zenoh in the snapshot");
    assert!(z.samples >= N as u64, "{z:?}");
}

#[test]
fn a_ros2_consumer_on_rmw_zenoh_keys_decodes_wrench_and_contact_state() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut raw = zenoh_raw("lwr-r", &endpoint);
    raw.zenoh.ros2_domain_id = Some(7);
    let handle = Daemon::start(valid(raw)).expect("daemon with [zenoh] ros2");
    let msg = workspace_root().join("ros2/contactd_msgs/msg/ContactState.msg");
    let mut ros = Consumer::start_script(
        "ros2_zenoh.py",
        &[
            "--connect",
            &endpoint,
            "--domain",
            "7",
            // The default namespace: "/" + the robot name with '-' as '_'.
            "--namespace",
            "/lwr_r",
            "--msg",
            msg.to_str().unwrap(),
        ],
    );
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let mut sub = subscribe(&handle);
    let run = first_samples(&bundled_run("shore6", 5), N);
    let em = Emulator::new(mon_replay(5.0), run)
        .unwrap()
        .spawn(handle.fri_addr(), std::time::Duration::from_secs(120))
        .unwrap();
    let udp: Vec<_> = collect_until(&mut sub, std::time::Duration::from_millis(500), || {
        em.is_finished()
    })
    .into_iter()
    .filter(|s| s.flags & flags::CONTROLLER_LOST == 0)
    .collect();
    let report = em.join().unwrap();
    assert_eq!(report.answered, report.sent, "{}", report.summary());
    let graph = ros.send("graph");
    let result = ros.send("stop");
    let _ = handle.shutdown();
    let got = &result["result"];
    assert_eq!(
        got["errors"].as_array().unwrap().len(),
        0,
        "{}",
        got["errors"]
    );

    // The data keys carry the type hashes docs/ros2.md gives (WrenchStamped's checked against
    // ROS 2's published one in contactd-ros2).
    let wrench = got["wrench"].as_array().unwrap();
    let states = got["contact_state"].as_array().unwrap();
    assert_eq!(wrench.len(), udp.len(), "one WrenchStamped per sample");
    assert_eq!(states.len(), udp.len(), "one ContactState per sample");
    assert_eq!(
        wrench[0]["key"],
        format!(
            "7/lwr_r/wrench/geometry_msgs::msg::dds_::WrenchStamped_/{}",
            contactd_ros2::rmw::WRENCH_STAMPED.hash
        )
    );
    assert_eq!(
        states[0]["key"],
        format!(
            "7/lwr_r/contact_state/contactd_msgs::msg::dds_::ContactState_/{}",
            contactd_ros2::rmw::CONTACT_STATE.hash
        )
    );
    for (topic, list) in [("wrench", wrench), ("contact_state", states)] {
        // rmw_zenoh's attachment: sequence numbers 1, 2, 3, ... and one GID per publisher.
        for (i, m) in list.iter().enumerate() {
            assert_eq!(m["att"]["seq"].as_u64(), Some(i as u64 + 1), "{topic} #{i}");
            assert_eq!(m["att"]["gid"], list[0]["att"]["gid"], "{topic} #{i}");
        }
    }
    assert_ne!(wrench[0]["att"]["gid"], states[0]["att"]["gid"]);
    for (i, s) in udp.iter().enumerate() {
        let w = &wrench[i]["msg"];
        assert_eq!(w["stamp_ns"].as_u64(), Some(s.recv_realtime_ns), "#{i}");
        assert_eq!(w["frame_id"], "lwr-r");
        let c = &states[i]["msg"];
        assert_eq!(c["seq"].as_u64(), Some(s.seq), "#{i}");
        assert_eq!(c["fri_seq"].as_u64(), Some(u64::from(s.fri_seq)));
        assert_eq!(c["decision"].as_u64(), Some(u64::from(s.decision)));
        assert_eq!(
            c["decision_filtered"].as_u64(),
            Some(u64::from(s.decision_filtered))
        );
        assert_eq!(c["phases"].as_array().unwrap().len(), 5);
        let phase = &c["phases"][usize::from(s.decision_filtered)];
        assert_eq!(&c["phase_filtered"], phase, "#{i}");
        assert_eq!(
            c["force"], w["force"],
            "#{i}: the same wrench in both messages"
        );
    }

    // rmw_zenoh's graph: the node and both publishers, with their types and hashes.
    let tokens: Vec<&str> = graph["graph"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    let node: Vec<_> = tokens.iter().filter(|t| t.contains("/NN/")).collect();
    assert_eq!(node.len(), 1, "{tokens:?}");
    assert!(node[0].ends_with("/NN/%/%lwr_r/contactd"), "{node:?}");
    let pubs: Vec<_> = tokens.iter().filter(|t| t.contains("/MP/")).collect();
    assert_eq!(pubs.len(), 2, "{tokens:?}");
    assert!(pubs.iter().any(|t| t.contains(
        "/MP/%/%lwr_r/contactd/%lwr_r%wrench/geometry_msgs::msg::dds_::WrenchStamped_/"
    )));
    assert!(pubs.iter().any(|t| t.contains(
        "/MP/%/%lwr_r/contactd/%lwr_r%contact_state/contactd_msgs::msg::dds_::ContactState_/"
    )));
}
