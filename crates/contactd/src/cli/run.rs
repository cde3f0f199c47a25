//! `contactd run`: the daemon next to a KRC — answer FRI, classify, publish, record — until
//! SIGINT or SIGTERM, then finish the recording and print a summary.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;

use crate::config::Config;
use crate::daemon::Daemon;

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
    crate::daemon::init_tracing();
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
    println!("{}", summary.render());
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
