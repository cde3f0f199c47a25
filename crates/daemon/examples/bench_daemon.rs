//! Daemon benchmark (issue 7): `contactd run` as its own process, driven over loopback by the
//! FRI emulator at 1 kHz for N cycles while it classifies, publishes to 8 subscribers and
//! records. Figures: answered share, in-daemon reply time (received → reply sent), the
//! emulator's round trip, wrench received → subscriber datagram sent, resident memory and
//! CPU of the daemon process (per thread too).
//!
//! Run with `scripts/bench_daemon.sh` (builds `contactd` and this example in release first).
//! Usage: `bench_daemon [CYCLES] [SUBSCRIBERS]` (defaults 100000 and 8); `BENCH_RT=1` turns on
//! SCHED_FIFO, pinning and mlockall for the daemon's FRI thread.
// Tests and benchmarks drive real threads and real time; clippy.toml's rules are for the
// daemon's own code.
#![allow(clippy::disallowed_methods)]

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use contactd_emulator::{Emulator, EmulatorConfig, QualityLevel, ScriptStep};
use contactd_subscriber::client::{self, Message, SubscribeOptions, Subscriber};

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn clk_tck() -> f64 {
    // USER_HZ is 100 on every Linux configuration we target.
    100.0
}

/// (utime + stime) in seconds of /proc/<pid>/stat (or of a task).
fn cpu_s(stat_path: &Path) -> Option<(String, f64)> {
    let text = std::fs::read_to_string(stat_path).ok()?;
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let comm = text[open + 1..close].to_owned();
    let rest: Vec<&str> = text[close + 2..].split_whitespace().collect();
    let utime: f64 = rest.get(11)?.parse().ok()?;
    let stime: f64 = rest.get(12)?.parse().ok()?;
    Some((comm, (utime + stime) / clk_tck()))
}

fn threads_cpu(pid: u32) -> Vec<(String, f64)> {
    let mut v = Vec::new();
    if let Ok(rd) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for e in rd.flatten() {
            if let Some(x) = cpu_s(&e.path().join("stat")) {
                v.push(x);
            }
        }
    }
    v.sort_by(|a, b| b.1.total_cmp(&a.1));
    v
}

fn status_kib(pid: u32, key: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn find_model(root: &Path) -> PathBuf {
    let p = root.join("config/models/shore30.json");
    if p.is_file() {
        return p;
    }
    eprintln!(
        "bench: no bundled model at {}; training a small one",
        p.display()
    );
    let runs: Vec<_> = (0..2)
        .map(|i| {
            contactd_recording::load_run(&root.join(format!("sim/runs/shore30/run_{i:02}.mcap")))
                .expect("bundled run")
        })
        .collect();
    let cfg = contactd_classifier::train::TrainConfig {
        fixed: Some(contactd_classifier::MixtureConfig::wrench(
            3,
            contactd_classifier::Covariance::Full,
            1e-4,
        )),
        leak_grid: vec![1e-3],
        tempering_grid: vec![0.1],
        max_fit_samples: 1500,
        ..Default::default()
    };
    let (model, _) = contactd_classifier::train::train(&cfg, &runs, None).expect("training");
    let out = std::env::temp_dir().join("contactd-bench-model.json");
    model.save(&out).expect("saving the model");
    out
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let cycles: u64 = args.next().map_or(Ok(100_000), |s| s.parse())?;
    let n_subs: usize = args.next().map_or(Ok(8), |s| s.parse())?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let exe = std::env::current_exe()?;
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("contactd"))
        .filter(|p| p.is_file())
        .ok_or_else(|| {
            anyhow::anyhow!("build contactd first: cargo build --release -p contactd")
        })?;
    let model = find_model(&root);
    let dir = tempfile::tempdir()?;
    let rec = dir.path().join("bench.mcap");
    let cfg_path = dir.path().join("bench.toml");
    // BENCH_RT=1: the real-time options of `config/contactd.toml` (SCHED_FIFO 80 on the FRI
    // thread, pinned to the last core, mlockall), for a side-by-side run against the defaults.
    let rt = std::env::var("BENCH_RT").is_ok_and(|v| v == "1");
    let last_core = std::thread::available_parallelism().map_or(0, |n| n.get() - 1);
    let rt_section = if rt {
        format!("[rt]\nsched_fifo_priority = 80\ncpu = {last_core}\nmlockall = true\n")
    } else {
        String::new()
    };
    println!("rt options: {}", if rt { "on" } else { "off" });
    std::fs::write(
        &cfg_path,
        format!(
            "[telemetry]\nstatus_interval_s = 0\n[publish]\nmax_subscribers = 16\ndrain_interval_us = 1000\n{rt_section}"
        ),
    )?;
    let fri: SocketAddr = format!("127.0.0.1:{}", free_port()).parse()?;
    let publish: SocketAddr = format!("127.0.0.1:{}", free_port()).parse()?;
    let child = Command::new(&bin)
        .arg("run")
        .arg("--config")
        .arg(&cfg_path)
        .arg("--fri-listen")
        .arg(fri.to_string())
        .arg("--publish-listen")
        .arg(publish.to_string())
        .arg("--model")
        .arg(&model)
        .arg("--record")
        .arg(&rec)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let pid = child.id();

    // Wait for the publisher to answer, then subscribe.
    let t0 = Instant::now();
    while client::status(publish).is_err() {
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(10),
            "daemon did not come up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let received = Arc::new(AtomicU64::new(0));
    let mut subs = Vec::new();
    for _ in 0..n_subs {
        let mut s = Subscriber::connect(publish, SubscribeOptions::default())?;
        let stop = Arc::clone(&stop);
        let received = Arc::clone(&received);
        subs.push(std::thread::spawn(move || {
            let mut n = 0u64;
            while !stop.load(Ordering::Relaxed) {
                if let Ok(Some(Message::Sample(_))) = s.recv(Duration::from_millis(50)) {
                    n += 1;
                }
            }
            received.fetch_add(n, Ordering::Relaxed);
            let _ = s.close();
            n
        }));
    }

    // A 1 kHz simulated run, looped for `cycles` periods, in CMD after PERFECT.
    let run = contactd_sim::simulate(&contactd_sim::SimConfig {
        material: contactd_sim::Material::Shore30,
        seed: 7,
        rate_hz: 1000.0,
        duration_s: None,
    })?;
    let emu_cfg = EmulatorConfig {
        period_ms: 1,
        speed: 1.0,
        at_end: contactd_emulator::config::AtEnd::Loop,
        script: vec![
            ScriptStep::FriOpen { seq: None },
            ScriptStep::WaitQuality {
                level: QualityLevel::Perfect,
                timeout_s: Some(10.0),
            },
            ScriptStep::FriStart { safety: 1.0 },
            ScriptStep::Wait {
                seconds: cycles as f64 / 1000.0,
            },
            ScriptStep::FriStop,
            ScriptStep::FriClose,
        ],
        ..EmulatorConfig::default()
    };
    let cpu0 = cpu_s(Path::new(&format!("/proc/{pid}/stat"))).map_or(0.0, |x| x.1);
    let threads0 = threads_cpu(pid);
    let wall0 = Instant::now();
    let emulator = Emulator::new(emu_cfg, run)?;
    let report = emulator.run_blocking(fri, Duration::from_secs(cycles / 1000 + 60))?;
    let wall = wall0.elapsed().as_secs_f64();
    let cpu1 = cpu_s(Path::new(&format!("/proc/{pid}/stat"))).map_or(0.0, |x| x.1);
    let threads1 = threads_cpu(pid);
    let rss = status_kib(pid, "VmRSS:");
    let hwm = status_kib(pid, "VmHWM:");
    std::thread::sleep(Duration::from_millis(300));
    let status = client::status(publish)?;
    stop.store(true, Ordering::Relaxed);
    for s in subs {
        let _ = s.join();
    }
    Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()?;
    let out = child.wait_with_output()?;

    let reply = &status["latency_ns"]["reply"];
    let publ = &status["publish"]["stats"]["latency_ns"];
    let us = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN) / 1e3;
    println!("## contactd daemon benchmark");
    println!(
        "cycles requested {cycles}, sent {}, answered {} ({:.5}), in time {}, violations {}, quality {:?}",
        report.sent,
        report.answered,
        report.answer_rate,
        report.answered_in_time,
        report.violations.total(),
        report.quality.final_level
    );
    println!(
        "daemon: accepted {}, replied {}, rejected {}, ring drops {}/{}/{}",
        status["fri"]["accepted"],
        status["fri"]["replied"],
        status["fri"]["rejected"],
        status["rings"]["fri_to_classifier_drops"],
        status["rings"]["to_publisher_drops"],
        status["rings"]["to_recorder_drops"]
    );
    println!(
        "in-daemon reply (received → reply sent): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
        us(&reply["p50"]),
        us(&reply["p99"]),
        us(&reply["p999"]),
        us(&reply["max"])
    );
    println!(
        "emulator RTT: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
        report.rtt_us.p50, report.rtt_us.p99, report.rtt_us.p999, report.rtt_us.max
    );
    println!(
        "wrench received → subscriber datagram sent ({} subscribers, {} datagrams): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs",
        n_subs,
        publ["count"],
        us(&publ["p50"]),
        us(&publ["p99"]),
        us(&publ["p999"])
    );
    println!(
        "subscribers received {} samples in total",
        received.load(Ordering::Relaxed)
    );
    println!(
        "daemon VmRSS {} KiB, VmHWM {} KiB",
        rss.unwrap_or(0),
        hwm.unwrap_or(0)
    );
    println!(
        "daemon CPU: {:.1} % of one core over {:.1} s ({:.2} s)",
        (cpu1 - cpu0) / wall * 100.0,
        wall,
        cpu1 - cpu0
    );
    for (name, c1) in &threads1 {
        let c0 = threads0
            .iter()
            .find(|(n, _)| n == name)
            .map_or(0.0, |x| x.1);
        if c1 - c0 > 0.0 {
            println!(
                "  thread {name}: {:.2} % of one core",
                (c1 - c0) / wall * 100.0
            );
        }
    }
    println!(
        "emulator send jitter p99 {:.1} µs, overruns {}",
        report.send_jitter_us.p99, report.overruns
    );
    println!("daemon exit: {:?}", out.status);
    let (back, rr) = contactd_recording::mcap::read_mcap(&rec)?;
    println!(
        "recording: {} wrench samples, truncated {}",
        back.len(),
        rr.truncated
    );
    Ok(())
}
