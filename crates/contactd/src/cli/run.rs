//! `contactd run`: the daemon next to a KRC — answer FRI, classify, publish, record — until
//! SIGINT or SIGTERM, then finish the recording and print a summary.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;

use contactd_daemon::config::{Config, RawConfig};
use contactd_daemon::{Daemon, Summary};

/// Arguments of `contactd run`; flags override the config file.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Config file (TOML; see config/contactd.toml). Without it every key has its default.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// FRI address and port to bind (overrides fri.listen).
    #[arg(long, value_name = "ADDR:PORT")]
    pub fri_listen: Option<SocketAddr>,
    /// Subscriber control address and port (overrides publish.listen).
    #[arg(long, value_name = "ADDR:PORT")]
    pub publish_listen: Option<SocketAddr>,
    /// Contact-state model (overrides classifier.model).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Behaviour prior model (overrides prior.model).
    #[arg(long, value_name = "FILE")]
    pub prior: Option<PathBuf>,
    /// Material the prior is asked about (overrides prior.material).
    #[arg(long, value_name = "NAME")]
    pub prior_material: Option<String>,
    /// MCAP recording of the session (overrides record.path).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
}

/// Says at start-up what real-time setup the FRI thread got and, for each refusal, the exact
/// fix; with `rt.require`, a refusal stops the daemon.
fn report_rt(handle: &contactd_daemon::DaemonHandle, require: bool) -> anyhow::Result<()> {
    let Some(rt) = handle.rt_applied(Duration::from_secs(2)) else {
        tracing::warn!("real-time: the FRI thread has not reported its setup after 2 s");
        return Ok(());
    };
    if rt.complete() {
        tracing::info!("real-time: {}", rt.summary());
        return Ok(());
    }
    tracing::warn!("real-time: {}", rt.summary());
    for line in rt.advice() {
        tracing::warn!("{line}");
    }
    if require {
        anyhow::bail!(
            "rt.require = true and the real-time setup was refused: {}",
            rt.advice().join(" ")
        );
    }
    Ok(())
}

/// Makes SIGUSR1 increment the daemon's dump-request counter in the handler itself, so a
/// request reaches the flight recorder on its next drain without waiting for the supervision
/// loop; then drops the start-up flag handler and passes on a signal that came before.
#[allow(unsafe_code)]
fn count_dump_requests(
    handle: &contactd_daemon::DaemonHandle,
    early: signal_hook::SigId,
    early_flag: &AtomicBool,
) -> anyhow::Result<()> {
    let requests = handle.dump_requests();
    // SAFETY: the action only does an atomic add on memory the `Arc` keeps alive, which is
    // async-signal-safe: no allocation, no lock, no I/O.
    unsafe {
        signal_hook::low_level::register(signal_hook::consts::SIGUSR1, move || {
            requests.fetch_add(1, Ordering::Relaxed);
        })
    }
    .context("installing the handler for SIGUSR1")?;
    signal_hook::low_level::unregister(early);
    if early_flag.swap(false, Ordering::Relaxed) {
        handle.request_dump();
    }
    Ok(())
}

/// Loads the config, applies the flags, runs until a signal, prints the summary.
pub fn run(args: Args) -> anyhow::Result<()> {
    super::terminal::init_tracing();
    let cfg = load_config(&args)?;
    if cfg.fri().allow.is_empty() {
        tracing::warn!(
            listen = %cfg.fri().listen,
            "fri.allow is empty: any host that can reach the FRI port may send measurements \
             (the first source is taken up as the controller); list the controller's network in \
             fri.allow, or pin it with fri.controller = \"IP:PORT\""
        );
    }
    let shutdown = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&shutdown))
            .with_context(|| format!("installing the handler for signal {sig}"))?;
    }
    // SIGUSR1: a flight-recorder dump. Until the daemon runs, a flag keeps an early signal;
    // then the handler increments the daemon's request counter itself (`count_dump_requests`).
    let dump = Arc::new(AtomicBool::new(false));
    let early_dump = signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&dump))
        .context("installing the handler for SIGUSR1")?;
    let require_rt = cfg.rt().require;
    let zenoh = cfg.zenoh().clone();
    let mut handle = Daemon::start(cfg)?;
    count_dump_requests(&handle, early_dump, &dump)?;
    if let Err(e) = report_rt(&handle, require_rt) {
        handle.shutdown();
        return Err(e);
    }
    tracing::info!(
        fri = %handle.fri_addr(),
        publish = %handle.publish_addr(),
        "contactd running; SIGINT or SIGTERM to stop, SIGUSR1 for a flight-recorder dump"
    );
    if let Some(a) = handle.foxglove_addr() {
        tracing::info!("Foxglove live view: open ws://{a} (docs/foxglove.md)");
    }
    if let Some(z) = handle.telemetry().snapshot().zenoh {
        tracing::info!(
            robot = %z.robot,
            zid = %z.zid,
            listen = ?zenoh.listen,
            connect = ?zenoh.connect,
            ros2 = zenoh.ros2.then_some(zenoh.ros2_namespace.as_str()),
            "zenoh: publishing contactd/{}/{{state,wrench,health}} (docs/zenoh.md)",
            z.robot
        );
    }
    while !shutdown.load(Ordering::Relaxed) && !handle.is_failed() {
        // A failed recorder, publisher or telemetry thread is logged and counted here; the
        // daemon keeps answering the controller and the exit status reports it at the end.
        handle.poll_failures();
        // 200 ms: how soon SIGINT/SIGTERM or a failed thread is noticed (SIGUSR1 does not
        // wait for this loop). Shorter costs wake-ups for
        // nothing (at 50 ms this loop was a sixth of the daemon's CPU at 100 Hz, issue 20).
        std::thread::park_timeout(Duration::from_millis(200));
    }
    tracing::info!("shutting down");
    let summary = handle.shutdown();
    println!("{}", render_summary(&summary));
    if !summary.failures.is_empty() {
        anyhow::bail!(
            "the daemon stopped on an error: {}",
            summary.failures.join("; ")
        );
    }
    Ok(())
}

/// The config file (or defaults) with the command-line overrides applied to the raw values,
/// then validated once.
pub fn load_config(args: &Args) -> anyhow::Result<Config> {
    let mut raw = match &args.config {
        Some(path) => RawConfig::load(path)?,
        None => RawConfig::default(),
    };
    if let Some(a) = args.fri_listen {
        raw.fri.listen = Some(a.to_string());
    }
    if let Some(a) = args.publish_listen {
        raw.publish.listen = a;
    }
    if let Some(m) = &args.model {
        raw.classifier.model = Some(m.clone());
    }
    if let Some(p) = &args.prior {
        raw.prior.model = Some(p.clone());
    }
    if let Some(m) = &args.prior_material {
        raw.prior.material = Some(m.clone());
    }
    if let Some(r) = &args.record {
        raw.record.path = Some(r.clone());
    }
    Ok(Config::from_raw(raw)?)
}

/// The daemon's summary for a person: one line per area.
pub fn render_summary(summary: &Summary) -> String {
    let s = &summary.snapshot;
    let (fri, seq, r, l) = (&s.fri, &s.sequence, &s.rings, &s.latency_ns.reply);
    let mut out = String::new();
    out.push_str(&format!(
        "FRI: {} datagrams, {} measurements, {} answered (answer rate {:.4}), {} rejected, {} foreign, {} other source\n",
        fri.datagrams, fri.accepted, fri.replied, fri.answer_rate, fri.rejected, fri.foreign, fri.other_source
    ));
    out.push_str(&format!(
        "sequence: {} gaps ({} missing), {} duplicates, {} reordered, {} restarts; {} controller lost, {} fallbacks to MON\n",
        seq.gaps, seq.missing, seq.duplicates, seq.reordered, seq.restarts,
        s.controller_lost, s.fallbacks_to_mon
    ));
    out.push_str(&format!(
        "reply latency (received → reply sent): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs ({} replies)\n",
        l.p50 as f64 / 1e3, l.p99 as f64 / 1e3, l.p999 as f64 / 1e3, l.max as f64 / 1e3, l.count
    ));
    out.push_str(&format!(
        "ring drops: FRI→classifier {}, →publisher {}, →recorder {}\n",
        r.fri_to_classifier_drops, r.to_publisher_drops, r.to_recorder_drops
    ));
    let c = &s.classifier;
    if c.model_loaded {
        out.push_str(&format!(
            "classifier: {} samples, {} unknown contact, {} gap-filled, {} invalid wrench\n",
            c.classified, c.unknown_contact, c.gap_filled, c.invalid_wrench
        ));
    }
    match &summary.recording {
        Some(p) => out.push_str(&format!(
            "recording: {} ({} samples)\n",
            p.display(),
            summary.recorded
        )),
        None => out.push_str("recording: none\n"),
    }
    if let Some(e) = &summary.record_error {
        out.push_str(&format!("recorder error: {e}\n"));
    }
    let b = &s.blackbox;
    if b.enabled {
        out.push_str(&format!(
            "flight recorder: {} triggers, {} dumps written; lost: {} rate-limited, {} disk cap, {} write errors, {} records dropped\n",
            b.triggers, b.dumps_written, b.rate_limited, b.disk_cap, b.write_errors,
            b.ring_drops + b.decision_ring_drops
        ));
        for p in &summary.blackbox_dumps {
            out.push_str(&format!("flight recorder dump: {}\n", p.display()));
        }
    }
    for f in &summary.failures {
        out.push_str(&format!("failed: {f}\n"));
    }
    out
}
