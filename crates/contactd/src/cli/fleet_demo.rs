//! `contactd fleet-demo`: a fleet on one machine. N emulated KRCs (in this process) drive N
//! `contactd run` daemons (child processes, so each one's CPU is its own), each publishing on
//! Zenoh under `contactd/<robot>/…`; one consumer in this process subscribes to
//! `contactd/*/state` and prints the fleet's live phases. The same consumer also holds a UDP
//! subscription to every daemon, so the summary compares the two paths in the same run:
//! samples delivered against produced, wrench received → consumer latency p50/p99 (both clocks
//! are this host's `CLOCK_REALTIME`), and CPU per daemon process (`/proc/<pid>/stat`).
//!
//! Loopback only: every daemon listens on its own `tcp/127.0.0.1:<port>`, the consumer
//! connects to all of them, multicast scouting is off.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write as _;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, bail};
use contactd_daemon::clock;
use contactd_daemon::config::RawConfig;
use contactd_subscriber::client::{Message, SubscribeOptions, Subscriber};
use contactd_subscriber::protocol::Encoding;
use hdrhistogram::Histogram;
use serde::Serialize;
use zenoh::Wait as _;

use super::demo::find_bundled;

/// Arguments of `contactd fleet-demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of robots (emulator + daemon pairs), 1..=64.
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// FRI rate of every robot, Hz (the bundled runs are 100 Hz; faster replays them faster).
    #[arg(long, default_value_t = 100.0)]
    pub rate_hz: f64,
    /// How long each robot runs, s.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Write the measured figures as JSON here.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Print only the summary.
    #[arg(long)]
    pub quiet: bool,
}

/// What one path (Zenoh or UDP) delivered for one robot.
#[derive(Debug, Serialize)]
pub struct PathFigures {
    /// Distinct samples received (markers excluded).
    pub delivered: u64,
    /// Wrench received by the daemon → received by the consumer, µs.
    pub latency_us_p50: f64,
    /// The same, 99th percentile.
    pub latency_us_p99: f64,
    /// The same, maximum.
    pub latency_us_max: f64,
}

/// One robot's figures.
#[derive(Debug, Serialize)]
pub struct RobotFigures {
    /// Its name (`contactd/<robot>/…`).
    pub robot: String,
    /// Measurements the emulator sent.
    pub sent: u64,
    /// Measurements the emulator saw answered.
    pub answered: u64,
    /// Measurements the daemon accepted (`fri.accepted` of its status query): each one is a
    /// classified sample, what both paths should deliver.
    pub produced: u64,
    /// On Zenoh.
    pub zenoh: PathFigures,
    /// On the UDP subscriber protocol.
    pub udp: PathFigures,
    /// CPU seconds (user + system) of its daemon process over the run.
    pub daemon_cpu_s: f64,
}

/// The whole run.
#[derive(Debug, Serialize)]
pub struct FleetFigures {
    /// Robots.
    pub robots: usize,
    /// FRI rate, Hz.
    pub rate_hz: f64,
    /// Seconds each robot ran.
    pub seconds: f64,
    /// Per robot.
    pub per_robot: Vec<RobotFigures>,
    /// Delivered / produced over the fleet, Zenoh.
    pub zenoh_delivered_ratio: f64,
    /// Delivered / produced over the fleet, UDP.
    pub udp_delivered_ratio: f64,
    /// Latency over every sample of the fleet, Zenoh, µs: p50, p99.
    pub zenoh_latency_us: (f64, f64),
    /// The same for UDP.
    pub udp_latency_us: (f64, f64),
    /// Mean daemon CPU per robot, % of one core.
    pub cpu_per_robot_pct: f64,
}

#[derive(Debug)]
struct PathTally {
    seqs: BTreeSet<u64>,
    latency: Histogram<u64>,
}

impl PathTally {
    fn new() -> PathTally {
        PathTally {
            seqs: BTreeSet::new(),
            latency: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("fixed bounds"),
        }
    }

    fn add(&mut self, seq: u64, recv_realtime_ns: u64) {
        let lat = clock::realtime_ns().saturating_sub(recv_realtime_ns).max(1);
        let _ = self.latency.record(lat.min(60_000_000_000));
        self.seqs.insert(seq);
    }

    fn figures(&self) -> PathFigures {
        let q = |p: f64| self.latency.value_at_quantile(p) as f64 / 1e3;
        PathFigures {
            delivered: self.seqs.len() as u64,
            latency_us_p50: q(0.5),
            latency_us_p99: q(0.99),
            latency_us_max: self.latency.max() as f64 / 1e3,
        }
    }
}

#[derive(Debug, Default)]
struct Live {
    phase: String,
    posterior: f64,
    samples: u64,
}

fn free_tcp_port() -> anyhow::Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn free_udp_addr() -> anyhow::Result<SocketAddr> {
    Ok(UdpSocket::bind("127.0.0.1:0")?.local_addr()?)
}

/// utime + stime of a process, s.
fn cpu_seconds(pid: u32) -> f64 {
    let Ok(text) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return f64::NAN;
    };
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let Some(rest) = text.rfind(')').map(|i| &text[i + 2..]) else {
        return f64::NAN;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = 100.0; // USER_HZ on Linux
    let g = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (g(11) + g(12)) / tick
}

struct Robot {
    name: String,
    child: Child,
    fri: SocketAddr,
    publish: SocketAddr,
    zenoh: String,
}

impl Drop for Robot {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_robot(i: usize, dir: &Path, material: &str) -> anyhow::Result<Robot> {
    let name = format!("lwr-{i:02}");
    let fri = free_udp_addr()?;
    let publish = free_udp_addr()?;
    let zenoh = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    let mut raw = RawConfig::default();
    raw.fri.listen = Some(fri.to_string());
    raw.fri.allow = Some(vec!["127.0.0.1".to_owned()]);
    raw.publish.listen = publish;
    raw.classifier.model = Some(find_bundled(&format!("config/models/{material}.json"))?);
    raw.telemetry.status_interval_s = Some(0.0);
    raw.blackbox.dir = Some(dir.join(format!("{name}-blackbox")));
    // The fleet shares two cores: a real-time FRI thread per daemon would starve the others.
    raw.rt.sched_fifo_priority = Some(0);
    raw.rt.mlockall = Some(false);
    raw.zenoh.enabled = Some(true);
    raw.zenoh.robot = Some(name.clone());
    raw.zenoh.listen = Some(vec![zenoh.clone()]);
    raw.zenoh.scouting = Some(false);
    raw.zenoh.ros2 = Some(false);
    let path = dir.join(format!("{name}.toml"));
    contactd_recording::write_atomic(&path, toml::to_string(&raw)?.as_bytes())?;
    let log = std::fs::File::create(dir.join(format!("{name}.log")))?;
    let child = Command::new(std::env::current_exe()?)
        .args(["run", "--config"])
        .arg(&path)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("starting `contactd run`")?;
    Ok(Robot {
        name,
        child,
        fri,
        publish,
        zenoh,
    })
}

fn subscribe_retrying(addr: SocketAddr) -> anyhow::Result<Subscriber> {
    let mut last = None;
    for _ in 0..100 {
        let opts = SubscribeOptions {
            encoding: Some(Encoding::Binary),
            ..SubscribeOptions::default()
        };
        match Subscriber::connect(addr, opts) {
            Ok(s) => return Ok(s),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!("daemon at {addr} never answered SUBSCRIBE: {last:?}")
}

#[derive(serde::Deserialize)]
struct StateHead {
    seq: u64,
    recv_realtime_ns: u64,
    #[serde(default)]
    flags: u32,
    #[serde(default)]
    decision_filtered_name: Option<String>,
    #[serde(default)]
    posterior_filtered: Vec<Option<f64>>,
    #[serde(default)]
    decision_filtered: Option<usize>,
}

/// Runs the fleet and returns its figures.
pub fn run_fleet(args: &Args) -> anyhow::Result<FleetFigures> {
    if !(1..=64).contains(&args.robots) {
        bail!("--robots {}: expected 1..=64", args.robots);
    }
    if !(args.rate_hz.is_finite() && (10.0..=2000.0).contains(&args.rate_hz)) {
        bail!("--rate-hz {}: expected 10..=2000", args.rate_hz);
    }
    if !(args.seconds.is_finite() && (1.0..=600.0).contains(&args.seconds)) {
        bail!("--seconds {}: expected 1..=600", args.seconds);
    }
    let dir = tempfile_dir()?;
    let materials = ["shore30", "shore6"];
    let mut robots = Vec::new();
    for i in 0..args.robots {
        robots.push(start_robot(i, &dir, materials[i % 2])?);
    }

    // The consumer: one Zenoh session connected to every daemon.
    let mut zc = zenoh::Config::default();
    let eps: Vec<&str> = robots.iter().map(|r| r.zenoh.as_str()).collect();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"))
    };
    set(&mut zc, "mode", "\"peer\"".into())?;
    set(&mut zc, "connect/endpoints", serde_json::to_string(&eps)?)?;
    set(&mut zc, "listen/endpoints", "[]".into())?;
    set(&mut zc, "scouting/multicast/enabled", "false".into())?;
    // Daemons start in parallel; keep retrying their endpoints until each is up.
    set(&mut zc, "connect/timeout_ms", "-1".into())?;
    set(&mut zc, "connect/exit_on_failure", "false".into())?;
    let session = zenoh::open(zc)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh session: {e}"))?;
    let names: Vec<String> = robots.iter().map(|r| r.name.clone()).collect();
    let tallies: Arc<Mutex<BTreeMap<String, PathTally>>> = Arc::new(Mutex::new(
        names
            .iter()
            .map(|n| (n.clone(), PathTally::new()))
            .collect(),
    ));
    let live: Arc<Mutex<BTreeMap<String, Live>>> = Arc::new(Mutex::new(BTreeMap::new()));
    let (t2, l2) = (Arc::clone(&tallies), Arc::clone(&live));
    let _sub = session
        .declare_subscriber("contactd/*/state")
        .callback(move |s| {
            let key = s.key_expr().as_str().to_owned();
            let robot = key.split('/').nth(1).unwrap_or("").to_owned();
            let Ok(h) = serde_json::from_slice::<StateHead>(&s.payload().to_bytes()) else {
                return;
            };
            if let Ok(mut t) = t2.lock()
                && let Some(t) = t.get_mut(&robot)
            {
                t.add(h.seq, h.recv_realtime_ns);
            }
            if let Ok(mut l) = l2.lock() {
                let e = l.entry(robot).or_default();
                e.samples += 1;
                e.phase = h.decision_filtered_name.unwrap_or_else(|| "-".into());
                e.posterior = h
                    .decision_filtered
                    .and_then(|d| h.posterior_filtered.get(d).copied().flatten())
                    .unwrap_or(f64::NAN);
                let _ = h.flags;
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;

    // Every daemon's liveliness token, then its UDP subscription.
    let deadline = clock::instant() + Duration::from_secs(30);
    loop {
        let replies = session
            .liveliness()
            .get("contactd/*")
            .timeout(Duration::from_secs(1))
            .wait()
            .map_err(|e| anyhow::anyhow!("liveliness get: {e}"))?;
        let mut up = BTreeSet::new();
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                up.insert(s.key_expr().as_str().to_owned());
            }
        }
        if names.iter().all(|n| up.contains(&format!("contactd/{n}"))) {
            break;
        }
        if clock::instant() > deadline {
            bail!(
                "only {} of {} daemons came up on Zenoh (logs in {})",
                up.len(),
                names.len(),
                dir.display()
            );
        }
    }
    let stop = AtomicBool::new(false);
    let mut subs = Vec::new();
    for r in &robots {
        subs.push(subscribe_retrying(r.publish)?);
    }
    let (reports, udp, cpu0, cpu1, accepted) = std::thread::scope(|sc| -> anyhow::Result<_> {
        let stop = &stop;
        let udp_threads: Vec<_> = subs
            .into_iter()
            .map(|mut sub| {
                sc.spawn(move || {
                    let mut t = PathTally::new();
                    while !stop.load(Relaxed) {
                        if let Ok(Some(Message::Sample(s))) = sub.recv(Duration::from_millis(50))
                            && s.flags & contactd_daemon::sample::flags::CONTROLLER_LOST == 0
                        {
                            t.add(s.seq, s.recv_realtime_ns);
                        }
                    }
                    let _ = sub.close();
                    t
                })
            })
            .collect();
        let result = drive(args, &robots, &materials, &live, &dir);
        // The last samples in flight.
        std::thread::sleep(Duration::from_millis(500));
        stop.store(true, Relaxed);
        let udp: Vec<PathTally> = udp_threads
            .into_iter()
            .map(|t| t.join().unwrap_or_else(|_| PathTally::new()))
            .collect();
        let (reports, cpu0, cpu1, accepted) = result?;
        Ok((reports, udp, cpu0, cpu1, accepted))
    })?;
    drop(_sub);
    let _ = session.close().wait();
    drop(robots);

    let z = tallies.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    let mut per_robot = Vec::new();
    let (mut zall, mut uall) = (PathTally::new(), PathTally::new());
    for (i, name) in names.iter().enumerate() {
        let zt = &z[name];
        let _ = zall.latency.add(&zt.latency);
        let _ = uall.latency.add(&udp[i].latency);
        per_robot.push(RobotFigures {
            robot: name.clone(),
            sent: reports[i].sent,
            answered: reports[i].answered,
            produced: accepted[i],
            zenoh: zt.figures(),
            udp: udp[i].figures(),
            daemon_cpu_s: cpu1[i] - cpu0[i],
        });
    }
    let produced: u64 = per_robot.iter().map(|r| r.produced).sum();
    let ratio = |f: &dyn Fn(&RobotFigures) -> u64| {
        per_robot.iter().map(f).sum::<u64>() as f64 / produced.max(1) as f64
    };
    let q = |t: &PathTally, p: f64| t.latency.value_at_quantile(p) as f64 / 1e3;
    let run_s = reports
        .iter()
        .map(|r| r.duration_s)
        .fold(0.0, f64::max)
        .max(1e-9);
    let figures = FleetFigures {
        robots: args.robots,
        rate_hz: args.rate_hz,
        seconds: args.seconds,
        zenoh_delivered_ratio: ratio(&|r| r.zenoh.delivered),
        udp_delivered_ratio: ratio(&|r| r.udp.delivered),
        zenoh_latency_us: (q(&zall, 0.5), q(&zall, 0.99)),
        udp_latency_us: (q(&uall, 0.5), q(&uall, 0.99)),
        cpu_per_robot_pct: per_robot.iter().map(|r| r.daemon_cpu_s).sum::<f64>()
            / args.robots as f64
            / run_s
            * 100.0,
        per_robot,
    };
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "fleet: {} robots x {} Hz, {} samples produced; delivered Zenoh {:.4} UDP {:.4}; \
         wrench->consumer p50/p99 Zenoh {:.0}/{:.0} us, UDP {:.0}/{:.0} us; daemon CPU {:.1} % of a core per robot",
        figures.robots,
        figures.rate_hz,
        produced,
        figures.zenoh_delivered_ratio,
        figures.udp_delivered_ratio,
        figures.zenoh_latency_us.0,
        figures.zenoh_latency_us.1,
        figures.udp_latency_us.0,
        figures.udp_latency_us.1,
        figures.cpu_per_robot_pct
    )?;
    if let Some(p) = &args.json {
        contactd_recording::write_atomic(p, serde_json::to_string_pretty(&figures)?.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(figures)
}

type Driven = (Vec<contactd_emulator::Report>, Vec<f64>, Vec<f64>, Vec<u64>);

/// Replays a bundled run into every daemon and prints the fleet's live phases until every
/// emulator is done; returns the reports and each daemon's CPU seconds before and after.
fn drive(
    args: &Args,
    robots: &[Robot],
    materials: &[&str; 2],
    live: &Mutex<BTreeMap<String, Live>>,
    dir: &Path,
) -> anyhow::Result<Driven> {
    // Routes settle before the first measurement, so both paths see the whole run.
    std::thread::sleep(Duration::from_millis(500));

    let cpu0: Vec<f64> = robots.iter().map(|r| cpu_seconds(r.child.id())).collect();
    let period_ms = (1000.0 / args.rate_hz).round().max(1.0) as u32;
    let mut ems = Vec::new();
    for (i, r) in robots.iter().enumerate() {
        let mut run = contactd_recording::load_run(&find_bundled(&format!(
            "sim/runs/{}/run_05.mcap",
            materials[i % 2]
        ))?)?;
        let rate = run.meta.rate_hz.unwrap_or(100.0);
        let n = ((args.seconds * rate) as usize).min(run.len());
        run.t.truncate(n);
        run.wrench.truncate(n);
        if let Some(v) = &mut run.pose {
            v.truncate(n);
        }
        if let Some(v) = &mut run.joints {
            v.truncate(n);
        }
        if let Some(p) = &mut run.phase {
            p.truncate(n);
        }
        let cfg = contactd_emulator::EmulatorConfig {
            period_ms,
            // True rate: datagrams every T, each claiming T (the run is resampled to it).
            speed: 1.0,
            ..contactd_emulator::EmulatorConfig::default()
        };
        let budget = Duration::from_secs_f64(args.seconds * 3.0 + 30.0);
        ems.push(
            contactd_emulator::Emulator::new(cfg, run)?
                .spawn(r.fri, budget)
                .context("emulator")?,
        );
    }
    let mut out = std::io::stdout().lock();
    if !args.quiet {
        writeln!(
            out,
            "contactd fleet-demo: {} robots at {} Hz for {} s; Zenoh consumer on contactd/*/state, UDP subscriber per daemon (logs in {})",
            args.robots,
            args.rate_hz,
            args.seconds,
            dir.display()
        )?;
    }
    while !ems.iter().all(|e| e.is_finished()) {
        std::thread::sleep(Duration::from_secs(2));
        if !args.quiet
            && let Ok(l) = live.lock()
        {
            let line: Vec<String> = l
                .iter()
                .map(|(r, v)| format!("{r} {:<9} {:.2}", v.phase, v.posterior))
                .collect();
            writeln!(out, "{}", line.join(" | "))?;
        }
    }
    let reports: Vec<contactd_emulator::Report> = ems
        .into_iter()
        .map(|e| e.join())
        .collect::<Result<_, _>>()?;
    let cpu1: Vec<f64> = robots.iter().map(|r| cpu_seconds(r.child.id())).collect();
    let mut accepted = Vec::new();
    for r in robots {
        let st = contactd_subscriber::client::status(r.publish)
            .with_context(|| format!("status query of {}", r.name))?;
        accepted.push(st["fri"]["accepted"].as_u64().unwrap_or(0));
    }
    Ok((reports, cpu0, cpu1, accepted))
}

fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!(
        "contactd-fleet-{}-{}",
        std::process::id(),
        clock::realtime_ns()
    ));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

/// Runs `contactd fleet-demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    super::terminal::init_tracing_with_default("warn,zenoh=error");
    run_fleet(&args).map(|_| ())
}
