//! Shared helpers for the end-to-end tests: bundled runs, a quickly trained model, a daemon on
//! loopback ephemeral ports, the emulator replaying into it, and a subscriber collecting what
//! the daemon publishes.
//!
//! Everything is real: UDP over 127.0.0.1, files in temp dirs, the real daemon threads.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use contactd_classifier::{Covariance, MixtureConfig, Model};
use contactd_daemon::config::{Config, RawConfig};
use contactd_daemon::{Daemon, DaemonHandle, Summary};
use contactd_emulator::{Emulator, EmulatorConfig, Report};
use contactd_recording::Run;
use contactd_subscriber::SampleRepr;
use contactd_subscriber::client::{Message, SubscribeOptions, Subscriber};

/// The workspace root (where `sim/` and `config/` live).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// A bundled run, e.g. `bundled_run("shore30", 5)`.
pub fn bundled_run(material: &str, index: usize) -> Run {
    let path = workspace_root().join(format!("sim/runs/{material}/run_{index:02}.mcap"));
    contactd_recording::load_run(&path)
        .unwrap_or_else(|e| panic!("loading {}: {e}", path.display()))
}

/// The first `n` samples of a run.
pub fn first_samples(run: &Run, n: usize) -> Run {
    let n = n.min(run.len());
    Run {
        meta: run.meta.clone(),
        t: run.t[..n].to_vec(),
        wrench: run.wrench[..n].to_vec(),
        phase: run.phase.as_ref().map(|p| p[..n].to_vec()),
        pose: run.pose.as_ref().map(|p| p[..n].to_vec()),
        joints: run.joints.as_ref().map(|p| p[..n].to_vec()),
    }
}

/// The run as the daemon sees it over FRI: every wrench value rounded to f32 (the wire type).
pub fn as_on_wire(run: &Run) -> Run {
    let mut r = run.clone();
    for w in &mut r.wrench {
        *w = w.map(|v| f64::from(v as f32));
    }
    r
}

/// A small shore30 model trained once per test binary on two bundled runs (fixed M, no sweep:
/// a few seconds), saved to a temp file. Returns the model and its path.
pub fn test_model() -> &'static (Model, PathBuf) {
    static MODEL: OnceLock<(Model, PathBuf)> = OnceLock::new();
    MODEL.get_or_init(|| {
        let runs = vec![bundled_run("shore30", 0), bundled_run("shore30", 1)];
        let cfg = contactd_classifier::train::TrainConfig {
            fixed: Some(MixtureConfig::wrench(3, Covariance::Full, 1e-4)),
            leak_grid: vec![1e-3],
            tempering_grid: vec![0.1],
            max_fit_samples: 1500,
            ..Default::default()
        };
        let (model, _report) =
            contactd_classifier::train::train(&cfg, &runs, None).expect("training the test model");
        // One file per process, overwritten by the next run rather than accumulating.
        let path = std::env::temp_dir().join(format!(
            "contactd-tests-model-{}.json",
            std::process::id() % 64
        ));
        model.save(&path).expect("saving the test model");
        (model, path)
    })
}

/// A daemon config for tests: FRI and publisher on 127.0.0.1 ephemeral ports, no status line.
pub fn loopback_config(model: Option<&Path>, record: Option<&Path>) -> Config {
    valid(loopback_raw(model, record))
}

/// [`loopback_config`] before validation, for tests that change more keys.
pub fn loopback_raw(model: Option<&Path>, record: Option<&Path>) -> RawConfig {
    let mut raw = RawConfig::default();
    raw.fri.listen = Some("127.0.0.1:0".to_owned());
    raw.publish.listen = "127.0.0.1:0".parse().expect("addr");
    raw.classifier.model = model.map(Path::to_path_buf);
    raw.record.path = record.map(Path::to_path_buf);
    raw.telemetry.status_interval_s = Some(0.0);
    // The flight recorder stays on (as in production) but never writes into the source tree.
    raw.blackbox.dir =
        Some(std::env::temp_dir().join(format!("contactd-tests-blackbox-{}", std::process::id())));
    raw
}

/// For tests that compare a whole session sample for sample: this VM's host takes a vCPU
/// away for up to ~100 ms at times (measured by [`StallMeter`] and `contactd doctor`), longer
/// than the shipped 16 KiB receive buffer (about 7 measurements) and the 3-period watchdog
/// cover at 500 Hz. Then the kernel drops measurements and the watchdog declares a live
/// controller lost: correct behaviour, tested in `controller_loss.rs` and `krc_judgement.rs`,
/// but it changes the classifier's input. A 1 MiB buffer and a 15-period watchdog let such a
/// test see every measurement, late, instead.
pub fn ride_out_host_stalls(raw: &mut RawConfig) {
    raw.fri.recv_buffer_bytes = Some(1 << 20);
    raw.fri.watchdog_cycles = Some(15);
}

/// Validates a test configuration (panics with the error: a test bug).
pub fn valid(raw: RawConfig) -> Config {
    Config::from_raw(raw).unwrap_or_else(|e| panic!("test config: {e}"))
}

/// An emulator config replaying at period `period_ms` and `speed`× real time, default script.
pub fn emulator_config(period_ms: u32, speed: f64) -> EmulatorConfig {
    EmulatorConfig {
        period_ms,
        speed,
        ..EmulatorConfig::default()
    }
}

/// Replays every sample once in MON, then closes, at `speed`× real time and the `naive_sleep`
/// schedule (it never skips a tick when the machine is busy, so datagram k always carries
/// sample k): timing-independent, for tests that compare streams sample for sample.
pub fn mon_replay(speed: f64) -> EmulatorConfig {
    let mut e = emulator_config(10, speed);
    e.schedule = contactd_emulator::config::Schedule::NaiveSleep;
    e.script = vec![
        contactd_emulator::ScriptStep::FriOpen { seq: None },
        contactd_emulator::ScriptStep::WaitRunEnd { timeout_s: None },
        contactd_emulator::ScriptStep::FriClose,
    ];
    e
}

/// Everything one emulator → daemon → subscriber session produced.
#[derive(Debug)]
pub struct Session {
    /// Samples the subscriber received, in arrival order.
    pub samples: Vec<SampleRepr>,
    /// The emulator's report.
    pub report: Report,
    /// The daemon's summary.
    pub summary: Summary,
    /// What a [`StallMeter`] saw while the emulator ran.
    pub stalls: Stalls,
}

/// Starts a subscriber on `handle`'s publisher.
pub fn subscribe(handle: &DaemonHandle) -> Subscriber {
    let addr = handle.publish_addr();
    Subscriber::connect(addr, SubscribeOptions::default()).expect("subscribing")
}

/// Receives every sample until `done()` holds and nothing arrived for `quiet`.
pub fn collect_until(
    sub: &mut Subscriber,
    quiet: Duration,
    done: impl Fn() -> bool,
) -> Vec<SampleRepr> {
    let mut out = Vec::new();
    let mut last = Instant::now();
    loop {
        match sub.recv(Duration::from_millis(20)) {
            Ok(Some(Message::Sample(s))) => {
                out.push(s);
                last = Instant::now();
            }
            Ok(Some(_)) | Ok(None) => {}
            Err(e) => panic!("subscriber: {e}"),
        }
        if done() && last.elapsed() >= quiet {
            return out;
        }
    }
}

/// Replays `run` with `emu` into a daemon started from `cfg`, collects what a subscriber gets,
/// shuts the daemon down. Panics (test failure) on any setup error.
pub fn run_session(cfg: Config, emu: EmulatorConfig, run: Run) -> Session {
    let handle = Daemon::start(cfg).expect("starting the daemon");
    let meter = StallMeter::start();
    let mut sub = subscribe(&handle);
    let emulator = Emulator::new(emu, run).expect("emulator config");
    let budget = Duration::from_secs(120);
    let em = emulator
        .spawn(handle.fri_addr(), budget)
        .expect("spawning the emulator");
    let samples = collect_until(&mut sub, Duration::from_millis(300), || em.is_finished());
    let report = em.join().expect("emulator run");
    let stalls = meter.finish();
    let _ = sub.close();
    let summary = handle.shutdown();
    Session {
        samples,
        report,
        summary,
        stalls,
    }
}

/// The index of the first sample in the subscriber stream that carries a measurement (not a
/// marker), and its FRI seq: datagram k after `friOpen` has seq `first + k` (wrapping).
pub fn replay_index(s: &SampleRepr, first_seq: u16) -> usize {
    usize::from(s.fri_seq.wrapping_sub(first_seq))
}

/// The `contactd` binary next to this test's own (`target/<profile>/contactd`), built with cargo
/// if this test binary was built without it (`cargo test -p contactd-tests` alone).
pub fn contactd_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/<test>")
        .to_path_buf();
    let bin = profile_dir.join(format!("contactd{}", std::env::consts::EXE_SUFFIX));
    // Missing, or stale: older than the newest `contactd` library in deps/ (the one this test
    // links; cargo links the binary after it in the same build). Then let cargo build it. Not
    // "older than this test": `cargo test --workspace` links test binaries after the bin, and
    // a rebuild from here resolves features for `-p contactd` alone, which recompiles much of
    // the dependency tree (minutes, with Zenoh in it).
    let m = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let newest_lib = std::fs::read_dir(profile_dir.join("deps"))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            let n = e.file_name();
            let n = n.to_string_lossy();
            n.starts_with("libcontactd-") && n.ends_with(".rlib")
        })
        .filter_map(|e| m(&e.path()))
        .max();
    let stale = |b: &Path| -> bool {
        m(b).is_none_or(|t| {
            newest_lib.is_some_and(|l| t < l)
                || newest_lib.is_none() && m(&exe).is_some_and(|e| t < e)
        })
    };
    if stale(&bin) {
        let target_dir = profile_dir.parent().expect("target dir");
        let mut cmd =
            std::process::Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
        cmd.args(["build", "-p", "contactd", "--bin", "contactd"])
            .current_dir(workspace_root())
            .env("CARGO_TARGET_DIR", target_dir);
        if profile_dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("running cargo build");
        assert!(status.success(), "cargo build -p contactd failed");
    }
    bin
}

/// The Python interpreter for `tests/python/check_mcap.py`: `$CONTACTD_PYTHON`, else
/// `<repo>/.venv/bin/python` if present, else `python3`.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("CONTACTD_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = workspace_root().join(".venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

fn require_python_packages(py: &Path) {
    let out = std::process::Command::new(py)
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

/// Runs `tests/python/check_mcap.py` on `files` with the expectations `spec`; panics (test
/// failure) unless every file passes. Returns the script's stdout.
pub fn check_mcap(files: &[&Path], spec: &serde_json::Value) -> String {
    let py = python();
    require_python_packages(&py);
    let out = std::process::Command::new(&py)
        .arg(workspace_root().join("tests/python/check_mcap.py"))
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

/// Watches for the host not running this process on time (a VM's steal time, a machine busy
/// compiling): a thread sleeps 1 ms at a time and records every sleep that took more than
/// 1 ms longer. Timing assertions add what it saw to their slack, so that they fail on the
/// code's timing, not on the host's (a clean-clone CI run saw 25 watchdog expiries in a 5 s
/// soak).
#[derive(Debug)]
pub struct StallMeter {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Vec<Duration>>,
}

/// What a [`StallMeter`] saw: the excess of each late wake-up.
#[derive(Clone, Debug, Default)]
pub struct Stalls(pub Vec<Duration>);

impl StallMeter {
    /// Starts watching.
    pub fn start() -> StallMeter {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let tick = Duration::from_millis(1);
            let mut seen = Vec::new();
            while !flag.load(Ordering::Relaxed) {
                let t0 = Instant::now();
                std::thread::sleep(tick);
                let excess = t0.elapsed().saturating_sub(tick);
                if excess > Duration::from_millis(1) {
                    seen.push(excess);
                }
            }
            seen
        });
        StallMeter { stop, thread }
    }

    /// Stops watching and returns what was seen.
    pub fn finish(self) -> Stalls {
        self.stop.store(true, Ordering::Relaxed);
        Stalls(self.thread.join().unwrap_or_default())
    }
}

impl Stalls {
    /// The longest stall (zero if none).
    pub fn worst(&self) -> Duration {
        self.0.iter().copied().max().unwrap_or(Duration::ZERO)
    }

    /// How many replies these stalls can make late at `period`: each stall delays the
    /// measurements it covers and the one after it.
    pub fn late_budget(&self, period: Duration) -> u64 {
        self.0
            .iter()
            .map(|s| s.as_nanos().div_ceil(period.as_nanos().max(1)) as u64 + 1)
            .sum()
    }
}
