//! `contactd run`: the daemon next to a KRC — answer FRI, classify, publish, record — until
//! SIGINT or SIGTERM, then finish the recording and print a summary.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;

use contactd_daemon::config::Config;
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

/// Loads the config, applies the flags, runs until a signal, prints the summary.
pub fn run(args: Args) -> anyhow::Result<()> {
    super::init_tracing();
    let cfg = load_config(&args)?;
    let shutdown = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&shutdown))
            .with_context(|| format!("installing the handler for signal {sig}"))?;
    }
    let handle = Daemon::start(cfg).context("starting the daemon")?;
    tracing::info!(
        fri = %handle.fri_addr(),
        publish = %handle
            .publish_addr()
            .map_or_else(|| "off".to_owned(), |a| a.to_string()),
        "contactd running; SIGINT or SIGTERM to stop"
    );
    while !shutdown.load(Ordering::Relaxed) && !handle.is_failed() {
        std::thread::sleep(Duration::from_millis(50));
    }
    tracing::info!("shutting down");
    let summary = handle.shutdown();
    println!("{}", render_summary(&summary));
    if let Some(err) = &summary.failure {
        anyhow::bail!("daemon stopped on an error: {err}");
    }
    Ok(())
}

/// The config file (or defaults) with the command-line overrides applied, validated.
pub fn load_config(args: &Args) -> anyhow::Result<Config> {
    let mut cfg = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    if let Some(a) = args.fri_listen {
        cfg.fri.listen = a;
    }
    if let Some(a) = args.publish_listen {
        cfg.set_publish_listen(a);
    }
    if let Some(m) = &args.model {
        cfg.classifier.model = Some(m.clone());
    }
    if let Some(p) = &args.prior {
        cfg.prior.model = Some(p.clone());
    }
    if let Some(m) = &args.prior_material {
        if m.trim().is_empty() {
            anyhow::bail!("--prior-material: expected a material name of the prior model");
        }
        cfg.prior.material = Some(m.clone());
    }
    if cfg.prior.material.is_some() && cfg.prior.model.is_none() {
        anyhow::bail!("--prior-material needs a prior model (--prior or prior.model)");
    }
    if let Some(r) = &args.record {
        cfg.record.path = Some(r.clone());
    }
    Ok(cfg)
}

/// The daemon's summary for a person: one line per area.
pub fn render_summary(summary: &Summary) -> String {
    let s = &summary.snapshot;
    let fri = &s["fri"];
    let seq = &s["sequence"];
    let mut out = String::new();
    out.push_str(&format!(
            "FRI: {} datagrams, {} measurements, {} answered (answer rate {:.4}), {} rejected, {} foreign\n",
            fri["datagrams"], fri["accepted"], fri["replied"],
            fri["answer_rate"].as_f64().unwrap_or(0.0), fri["rejected"], fri["foreign"]
        ));
    out.push_str(&format!(
            "sequence: {} gaps ({} missing), {} duplicates, {} reordered, {} restarts; {} controller lost, {} fallbacks to MON\n",
            seq["gaps"], seq["missing"], seq["duplicates"], seq["reordered"], seq["restarts"],
            s["controller_lost"], s["fallbacks_to_mon"]
        ));
    let l = summary.reply_latency;
    out.push_str(&format!(
            "reply latency (received → reply sent): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs ({} replies)\n",
            l.p50 as f64 / 1e3, l.p99 as f64 / 1e3, l.p999 as f64 / 1e3, l.max as f64 / 1e3, l.count
        ));
    let r = &s["rings"];
    out.push_str(&format!(
        "ring drops: FRI→classifier {}, →publisher {}, →recorder {}\n",
        r["fri_to_classifier_drops"], r["to_publisher_drops"], r["to_recorder_drops"]
    ));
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
    out
}
