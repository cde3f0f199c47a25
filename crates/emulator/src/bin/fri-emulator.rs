//! `fri-emulator`: a software KUKA KRC 2lr that replays a recorded (or simulated) peg-in-hole run
//! over FRI to a remote side, judges the remote like a KRC and prints a report.
//!
//! ```text
//! fri-emulator --sim shore30 --seed 7 --target 127.0.0.1:49938
//! fri-emulator --config config/emulator.toml --run sim/runs/shore30/run_00.csv --period-ms 1 \
//!              --faults loss=0.01,corrupt=0.01 --duration 30 --json report.json
//! fri-emulator --sim shore6 --period-ms 1 --self-test-remote --duration 60
//! ```
//! Exit status: 0 when the KRL program completed (or the duration ended), 2 when a script step
//! failed, 3 with `--strict` when the judge counted any violation (`docs/emulator.md`), 1 on
//! errors.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use contactd_emulator::config::Schedule;
use contactd_emulator::remote::{RemoteConfig, spawn_min_remote};
use contactd_emulator::{Emulator, EmulatorConfig};
use contactd_recording::Run;

#[derive(Parser, Debug)]
#[command(
    name = "fri-emulator",
    version,
    about = "Software KUKA KRC (FRI, LWR 4+) replaying recorded runs"
)]
struct Args {
    /// TOML config (see config/emulator.toml); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Recorded run to replay (.csv or .mcap).
    #[arg(long, conflicts_with = "sim")]
    run: Option<PathBuf>,
    /// Simulate a run instead: material shore30 | shore6.
    #[arg(long)]
    sim: Option<String>,
    /// Simulator seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Simulator rate in Hz (default: 1000 / period_ms, clamped to 100..=1000, for exact replay).
    #[arg(long)]
    sim_rate: Option<f64>,
    /// Remote address (the daemon's FRI port).
    #[arg(long, default_value = "127.0.0.1:49938")]
    target: SocketAddr,
    /// Local address of the KRC socket (overrides `bind`).
    #[arg(long)]
    bind: Option<SocketAddr>,
    /// FRI period T in ms, 1..=100 (overrides `period_ms`).
    #[arg(long)]
    period_ms: Option<u32>,
    /// Replay speed: send every T/speed but claim T (overrides `speed`).
    #[arg(long)]
    speed: Option<f64>,
    /// Faults, e.g. loss=0.1,dup=0.01,reorder=0.01,corrupt=0.02,truncate=0.01,jitter_ms=2,foreign=0.01;
    /// a sensor offset over a KRC-time window: wrench_offset=fz:15@20.0..26.0 (axes fx..tz, joined by /)
    #[arg(long)]
    faults: Option<String>,
    /// Stop after this many seconds even if the KRL program has not finished.
    #[arg(long)]
    duration: Option<f64>,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Scheduling: absolute (default) or naive_sleep (the drifting peer, for benchmarks).
    #[arg(long)]
    schedule: Option<String>,
    /// Start a minimal contactd-fri remote on 127.0.0.1 in this process and target it.
    #[arg(long)]
    self_test_remote: bool,
    /// Run the sender and receiver threads SCHED_FIFO at this priority (1..=99), so the
    /// emulator is not the noise when it measures a remote under load. A refusal is reported
    /// with its fix and the run goes on SCHED_OTHER.
    #[arg(long, value_name = "PRIO")]
    sched_fifo: Option<u8>,
    /// Only print the report (no progress line).
    #[arg(long)]
    quiet: bool,
    /// Exit with status 3 if the judge counted any violation (late replies included), for CI
    /// runs of a remote under test (rules: docs/emulator.md).
    #[arg(long)]
    strict: bool,
}

fn load_config(args: &Args) -> Result<EmulatorConfig> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            EmulatorConfig::from_toml(&text).with_context(|| format!("config {}", p.display()))?
        }
        None => EmulatorConfig::default(),
    };
    if let Some(b) = args.bind {
        cfg.bind = b;
    }
    if let Some(p) = args.period_ms {
        cfg.period_ms = p;
    }
    if let Some(s) = args.speed {
        cfg.speed = s;
    }
    if let Some(f) = &args.faults {
        cfg.faults.apply_spec(f).context("--faults")?;
    }
    if let Some(s) = &args.schedule {
        cfg.schedule = match s.as_str() {
            "absolute" => Schedule::Absolute,
            "naive_sleep" | "naive" => Schedule::NaiveSleep,
            other => bail!("--schedule {other:?}: valid values are absolute, naive_sleep"),
        };
    }
    if let Some(p) = args.sched_fifo {
        cfg.sched_fifo_priority = Some(p);
    }
    cfg.validate().context("configuration")?;
    Ok(cfg)
}

fn load_run(args: &Args, cfg: &EmulatorConfig) -> Result<Run> {
    match (&args.run, &args.sim) {
        (Some(path), None) => contactd_recording::load_run(path)
            .with_context(|| format!("loading run {}", path.display())),
        (None, Some(material)) => {
            let material: contactd_sim::Material = material
                .parse()
                .map_err(|e| anyhow::anyhow!("--sim {material:?}: {e}"))?;
            let rate = args
                .sim_rate
                .unwrap_or_else(|| (1000.0 / f64::from(cfg.period_ms)).clamp(100.0, 1000.0));
            let sim = contactd_sim::SimConfig {
                rate_hz: rate,
                ..contactd_sim::SimConfig::new(material, args.seed)
            };
            contactd_sim::simulate(&sim).map_err(|e| anyhow::anyhow!("simulating {material}: {e}"))
        }
        _ => bail!("give exactly one of --run PATH or --sim MATERIAL"),
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    let cfg = load_config(&args)?;
    let run = load_run(&args, &cfg)?;
    let remote = if args.self_test_remote {
        Some(spawn_min_remote(
            SocketAddr::from(([127, 0, 0, 1], 0)),
            RemoteConfig::default(),
        )?)
    } else {
        None
    };
    let target = remote.as_ref().map_or(args.target, |r| r.local_addr());
    let duration = args
        .duration
        .map(Duration::try_from_secs_f64)
        .transpose()
        .context("--duration must be a non-negative number of seconds")?
        .unwrap_or(Duration::MAX);
    if !args.quiet {
        eprintln!(
            "fri-emulator: run {:?} ({} samples) → {target}, T = {} ms, speed {}",
            run.meta.name,
            run.t.len(),
            cfg.period_ms,
            cfg.speed
        );
    }
    let emulator = Emulator::new(cfg, run)?;
    let interrupted = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&interrupted))?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&interrupted))?;
    let handle = emulator.spawn(target, duration)?;
    while !handle.is_finished() {
        if interrupted.load(Ordering::Relaxed) {
            handle.stop();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let report = handle.join()?;
    // Let the last replies arrive before the remote counts.
    let remote_stats = match remote {
        Some(r) => {
            std::thread::sleep(Duration::from_millis(20));
            Some(r.stop()?)
        }
        None => None,
    };
    println!("{}", report.summary());
    if let (Some(p), Some(r)) = (report.sched_fifo_requested, &report.sched_fifo_refused) {
        eprintln!(
            "fri-emulator: --sched-fifo {p} refused: {r}. Fix: {}",
            r.fix()
        );
    }
    if let Some(s) = &remote_stats {
        println!(
            "self-test remote: received {} accepted {} replies {} gaps {} missing {} duplicates {} reordered {} rejected {}",
            s.received,
            s.accepted,
            s.replies,
            s.gaps,
            s.missing,
            s.duplicates,
            s.reordered,
            s.rejected_total()
        );
    }
    if let Some(path) = &args.json {
        let value = serde_json::json!({ "report": report, "self_test_remote": remote_stats });
        let text = serde_json::to_string_pretty(&value)?;
        contactd_recording::write_atomic(path, text.as_bytes())?;
    }
    if report.script.failed.is_some() {
        std::process::exit(2);
    }
    if args.strict && report.violations.total() > 0 {
        let v = &report.violations;
        let kinds: Vec<String> = contactd_emulator::ViolationKind::ALL
            .iter()
            .filter(|k| v.get(**k) > 0)
            .map(|k| format!("{} {}", k.as_str(), v.get(*k)))
            .collect();
        eprintln!(
            "fri-emulator --strict: {} violations ({})",
            v.total(),
            kinds.join(", ")
        );
        std::process::exit(3);
    }
    Ok(())
}
