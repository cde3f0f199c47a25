//! `contactd demo`: the whole product in one process. The daemon starts on loopback ephemeral
//! ports with the bundled model, the FRI emulator replays a bundled held-out run into it, and a
//! subscriber prints the live phase against the ground truth with a running classification
//! success rate (CSR) and, with the bundled behaviour prior (`config/models/prior.json`, on by
//! default when present), the prior's deviation from the expected wrench. The session is
//! recorded to MCAP; a summary ends it.
//!
//! Bundled files are looked up relative to the current directory first, then relative to the
//! workspace this binary was built from, so `cargo run --release -p contactd -- demo` works
//! from a fresh clone.

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};

use contactd_daemon::Daemon;
use contactd_daemon::clock;
use contactd_daemon::config::{Config, RawConfig};
use contactd_emulator::QualityLevel;
use contactd_fri::wire::FriQuality;
use contactd_subscriber::Encoding;
use contactd_subscriber::client::{Message, SubscribeOptions, Subscriber};
use contactd_subscriber::protocol::flags;

/// Arguments of `contactd demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Peg material: which bundled run and model to use.
    #[arg(long, default_value = "shore30", value_parser = ["shore30", "shore6"])]
    pub material: String,
    /// Run to replay (default: the held-out `sim/runs/<material>/run_05.mcap`).
    #[arg(long, value_name = "PATH")]
    pub run: Option<PathBuf>,
    /// Model (default: the bundled `config/models/<material>.json`).
    #[arg(long, value_name = "PATH")]
    pub model: Option<PathBuf>,
    /// Behaviour prior (default: the bundled `config/models/prior.json`, if present).
    #[arg(long, value_name = "PATH", conflicts_with = "no_prior")]
    pub prior: Option<PathBuf>,
    /// Run without the behaviour prior.
    #[arg(long)]
    pub no_prior: bool,
    /// Material the prior is asked about (default: `--material`).
    #[arg(long, value_name = "NAME")]
    pub prior_material: Option<String>,
    /// Replay speed: N times faster than real time (0.1..=100).
    #[arg(long, default_value_t = 1.0, value_name = "N")]
    pub rate: f64,
    /// MCAP recording of the session.
    #[arg(long, default_value = "contactd-demo.mcap", value_name = "PATH")]
    pub record: PathBuf,
    /// Print only the summary.
    #[arg(long)]
    pub quiet: bool,
    /// Also serve the session live to Foxglove (`docs/foxglove.md`): prints the URL to open in
    /// the Foxglove app (Open connection → Foxglove WebSocket).
    #[arg(long)]
    pub foxglove: bool,
    /// Where the Foxglove server listens (with --foxglove).
    #[arg(
        long,
        value_name = "IP:PORT",
        default_value = "127.0.0.1:8765",
        requires = "foxglove"
    )]
    pub foxglove_listen: SocketAddr,
    /// Also publish on Zenoh (the fleet key space `contactd/demo/…` and the ROS 2 topics
    /// `/demo/wrench`, `/demo/contact_state`), listening on this endpoint.
    #[arg(long, value_name = "ENDPOINT", num_args = 0..=1, default_missing_value = "tcp/127.0.0.1:7447")]
    pub zenoh: Option<String>,
}

/// Candidate roots for bundled files: the current dir, then the source workspace.
fn roots() -> Vec<PathBuf> {
    let mut r = vec![PathBuf::from(".")];
    r.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."));
    r
}

/// Finds a bundled file (`rel` under one of [`roots`]); the error lists every place tried.
pub fn find_bundled(rel: &str) -> anyhow::Result<PathBuf> {
    let tried: Vec<PathBuf> = roots().into_iter().map(|r| r.join(rel)).collect();
    for p in &tried {
        if p.is_file() {
            return Ok(p.clone());
        }
    }
    let list: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
    bail!("bundled file {rel} not found (tried {})", list.join(", "))
}

/// What the subscriber side tallied.
#[derive(Debug, Default)]
struct Tally {
    samples: u64,
    scored: u64,
    raw_ok: u64,
    filtered_ok: u64,
    lost_markers: u64,
    gap_filled: u64,
}

impl Tally {
    fn csr(&self) -> (f64, f64) {
        if self.scored == 0 {
            return (f64::NAN, f64::NAN);
        }
        (
            self.raw_ok as f64 / self.scored as f64,
            self.filtered_ok as f64 / self.scored as f64,
        )
    }
}

fn name(phases: &[String], label: i32) -> &str {
    if label <= 0 {
        return "-";
    }
    phases
        .get(label as usize - 1)
        .map(String::as_str)
        .unwrap_or("?")
}

/// The index of each sample in controller time from its 16-bit `fri_seq`, unwrapped across
/// the counter's wrap (each step forward is taken modulo 2^16 from the previous sample).
#[derive(Debug, Default)]
struct SeqClock {
    last: Option<u16>,
    index: u64,
}

impl SeqClock {
    fn index(&mut self, seq: u16) -> u64 {
        if let Some(last) = self.last {
            self.index += u64::from(seq.wrapping_sub(last));
        }
        self.last = Some(seq);
        self.index
    }
}

/// The KRC's final link quality for a person, in the FRI naming (`PERFECT`, ...).
fn quality_text(q: Option<QualityLevel>) -> &'static str {
    q.and_then(|q| FriQuality::from_wire(q.index() as u16))
        .map_or("none (no measurement was judged)", FriQuality::as_str)
}

/// Median of finite values (sorts in place); NaN for none.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// What a demo session produced (for tests and scripts).
#[derive(Debug)]
pub struct DemoOutcome {
    /// Measurements the emulator sent.
    pub sent: u64,
    /// Of those, answered (as the emulator counted them).
    pub answered: u64,
    /// Measurements the daemon accepted (and answered).
    pub accepted: u64,
    /// Samples the subscriber received (measurements and markers).
    pub received: u64,
    /// Of those, lost-controller markers: one when the emulator closes, one more for each time
    /// a host stall outlasted the watchdog (the controller was lost, then taken up again).
    pub lost_markers: u64,
    /// CSR (raw, filtered) over the labelled samples received.
    pub csr: (f64, f64),
    /// The prior that was loaded, if any.
    pub prior: Option<PathBuf>,
    /// Samples received with a valid prior output.
    pub prior_valid: u64,
    /// Median deviation over those samples (NaN without any).
    pub prior_deviation_median: f64,
    /// The finished recording and its sample count.
    pub recording: Option<(PathBuf, u64)>,
    /// The Foxglove server's address (with --foxglove).
    pub foxglove: Option<SocketAddr>,
}

/// Runs the demo.
pub fn run(args: Args) -> anyhow::Result<()> {
    run_demo(args).map(|_| ())
}

/// Runs the demo and returns what it measured.
pub fn run_demo(args: Args) -> anyhow::Result<DemoOutcome> {
    super::terminal::init_tracing_with_default("warn,zenoh=error");
    if !(args.rate.is_finite() && (0.1..=100.0).contains(&args.rate)) {
        bail!("--rate {}: expected a speed factor in 0.1..=100", args.rate);
    }
    let run_path = match &args.run {
        Some(p) => p.clone(),
        None => find_bundled(&format!("sim/runs/{}/run_05.mcap", args.material))?,
    };
    let model_path = match &args.model {
        Some(p) => p.clone(),
        None => find_bundled(&format!("config/models/{}.json", args.material)).context(
            "the demo needs a trained model: train one with `contactd train` or pass --model",
        )?,
    };
    let prior_path = match (&args.prior, args.no_prior) {
        (_, true) => None,
        (Some(p), false) => Some(p.clone()),
        // The bundled prior is optional: without it the demo runs as before.
        (None, false) => find_bundled("config/models/prior.json").ok(),
    };
    let run = contactd_recording::load_run(&run_path)
        .with_context(|| format!("loading the run {}", run_path.display()))?;
    if run.is_empty() {
        bail!("run {} has no samples", run_path.display());
    }
    let rate_hz = run.meta.rate_hz.unwrap_or(100.0);
    let period_ms = (1000.0 / rate_hz).round().clamp(1.0, 100.0) as u32;
    let n_run = run.len();

    let mut raw = RawConfig::default();
    raw.fri.listen = Some("127.0.0.1:0".to_owned());
    raw.publish.listen = SocketAddr::from(([127, 0, 0, 1], 0));
    raw.classifier.model = Some(model_path.clone());
    raw.prior.model = prior_path.clone();
    if prior_path.is_some() {
        raw.prior.material = Some(
            args.prior_material
                .clone()
                .unwrap_or_else(|| args.material.clone()),
        );
    }
    raw.record.path = Some(args.record.clone());
    raw.telemetry.status_interval_s = Some(0.0);
    if args.foxglove {
        raw.foxglove.enabled = Some(true);
        raw.foxglove.listen = Some(args.foxglove_listen.to_string());
    }
    if let Some(ep) = &args.zenoh {
        raw.zenoh.enabled = Some(true);
        raw.zenoh.robot = Some("demo".to_owned());
        raw.zenoh.listen = Some(vec![ep.clone()]);
        // A demo stays on this host: no multicast announcements on the LAN.
        raw.zenoh.scouting = Some(false);
    }
    let cfg = Config::from_raw(raw)?;
    let handle = Daemon::start(cfg)?;
    let foxglove = handle.foxglove_addr();
    if let Some(a) = foxglove {
        // Printed even with --quiet: it is what the user needs to act on.
        println!(
            "Foxglove: open ws://{a} (Foxglove app -> Open connection -> Foxglove WebSocket); \
             layout: docs/foxglove/contactd-layout.json"
        );
    }
    let phases = handle.phases().to_vec();
    let publish = handle.publish_addr();
    let opts = SubscribeOptions {
        encoding: Some(if prior_path.is_some() {
            Encoding::BinaryPrior
        } else {
            Encoding::Binary
        }),
        ..SubscribeOptions::default()
    };
    let mut sub = Subscriber::connect(publish, opts).context("subscribing to the daemon")?;

    let emu_cfg = contactd_emulator::EmulatorConfig {
        period_ms,
        speed: args.rate,
        ..contactd_emulator::EmulatorConfig::default()
    };
    let emulator = contactd_emulator::Emulator::new(emu_cfg, run).context("emulator")?;
    let duration = Duration::from_secs_f64(n_run as f64 / rate_hz / args.rate + 60.0);
    let em = emulator
        .spawn(handle.fri_addr(), duration)
        .context("starting the emulator")?;

    let mut out = std::io::stdout().lock();
    if !args.quiet {
        writeln!(
            out,
            "contactd demo: {} ({} samples at {} Hz, {}x) -> daemon FRI {} -> subscriber; model {}; prior {}",
            run_path.display(),
            n_run,
            rate_hz,
            args.rate,
            handle.fri_addr(),
            model_path.display(),
            prior_path
                .as_ref()
                .map_or_else(|| "none".to_owned(), |p| p.display().to_string())
        )?;
        if let Some(ep) = &args.zenoh {
            writeln!(
                out,
                "zenoh: contactd/demo/{{state,wrench,health}} and ROS 2 /demo/wrench, /demo/contact_state on {ep} \
                 (e.g. connect a Zenoh client there and subscribe to contactd/*/state; docs/zenoh.md)"
            )?;
        }
        writeln!(
            out,
            "{:>7}  {:<10} {:<10} {:<10} {:>6}  {:>7} {:>7} {:>7}",
            "t [s]", "truth", "live", "filtered", "p", "CSR raw", "filt", "dev"
        )?;
    }
    let mut tally = Tally::default();
    let mut deviations: Vec<f64> = Vec::new();
    // Controller time from the 16-bit counter, unwrapped: a run longer than 65 536 samples
    // (11 minutes at 100 Hz) keeps counting instead of starting again at 0.
    let mut seq_clock = SeqClock::default();
    let mut next_line_s = 0.0;
    let line_every = 0.5;
    let mut last_rx = clock::instant();
    loop {
        match sub.recv(Duration::from_millis(20)) {
            Ok(Some(Message::Sample(s))) => {
                last_rx = clock::instant();
                tally.samples += 1;
                if s.flags & flags::CONTROLLER_LOST != 0 {
                    tally.lost_markers += 1;
                    continue;
                }
                if s.flags & flags::GAP_FILLED != 0 {
                    tally.gap_filled += 1;
                }
                let k = seq_clock.index(s.fri_seq);
                let t = k as f64 * f64::from(period_ms) * 1e-3;
                let live = s.decision_label();
                let filt = s.decision_filtered_label();
                let dev = match &s.prior {
                    Some(p) if p.valid() => {
                        deviations.push(f64::from(p.deviation));
                        f64::from(p.deviation)
                    }
                    _ => f64::NAN,
                };
                if s.valid && s.truth_phase > 0 {
                    tally.scored += 1;
                    tally.raw_ok += u64::from(live == s.truth_phase);
                    tally.filtered_ok += u64::from(filt == s.truth_phase);
                }
                if !args.quiet && t >= next_line_s && k < n_run as u64 {
                    next_line_s += line_every;
                    let (raw, fil) = tally.csr();
                    let p = if s.valid && filt > 0 {
                        s.posterior_filtered[filt as usize - 1]
                    } else {
                        f64::NAN
                    };
                    let mark = if filt == s.truth_phase { ' ' } else { '*' };
                    writeln!(
                        out,
                        "{t:>7.1}  {:<10} {:<10} {:<10} {p:>6.3}{mark} {:>6.1}% {:>6.1}% {dev:>7.2}",
                        name(&phases, s.truth_phase),
                        name(&phases, live),
                        name(&phases, filt),
                        raw * 100.0,
                        fil * 100.0
                    )?;
                }
            }
            Ok(Some(_)) | Ok(None) => {}
            Err(e) => {
                tracing::warn!(error = %e, "subscriber");
                break;
            }
        }
        if em.is_finished() && contactd_daemon::clock::since(last_rx) > Duration::from_millis(300) {
            break;
        }
    }
    let report = em.join().context("emulator")?;
    let _ = sub.close();
    let summary = handle.shutdown();
    let (raw, fil) = tally.csr();
    let s = &summary.snapshot;
    writeln!(out)?;
    writeln!(out, "summary")?;
    writeln!(
        out,
        "  emulator: {} measurements sent, {} answered (answer rate {:.4}), {} in time, violations {}, final quality {}",
        report.sent,
        report.answered,
        report.answer_rate,
        report.answered_in_time,
        report.violations.total(),
        quality_text(report.quality.final_level)
    )?;
    writeln!(
        out,
        "  round trip (emulator): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs",
        report.rtt_us.p50, report.rtt_us.p99, report.rtt_us.p999
    )?;
    let l = s.latency_ns.reply;
    writeln!(
        out,
        "  in-daemon reply (received → sent): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs",
        l.p50 as f64 / 1e3,
        l.p99 as f64 / 1e3,
        l.p999 as f64 / 1e3
    )?;
    if let Some(p) = &summary.publish {
        writeln!(
            out,
            "  wrench received → subscriber datagram sent: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs",
            p.latency_ns.p50 as f64 / 1e3,
            p.latency_ns.p99 as f64 / 1e3,
            p.latency_ns.p999 as f64 / 1e3
        )?;
    }
    writeln!(
        out,
        "  CSR over {} labelled samples: raw {:.1} %, filtered {:.1} %",
        tally.scored,
        raw * 100.0,
        fil * 100.0
    )?;
    writeln!(
        out,
        "  counters: {} datagrams, {} rejected, {} gaps, {} duplicates, {} restarts, {} controller lost, {} fallbacks to MON, ring drops {}/{}/{}",
        s.fri.datagrams,
        s.fri.rejected,
        s.sequence.gaps,
        s.sequence.duplicates,
        s.sequence.restarts,
        s.controller_lost,
        s.fallbacks_to_mon,
        s.rings.fri_to_classifier_drops,
        s.rings.to_publisher_drops,
        s.rings.to_recorder_drops
    )?;
    let prior_median = median(&mut deviations);
    if prior_path.is_some() {
        writeln!(
            out,
            "  prior: {} samples with an expected wrench, median deviation {:.2} (≈ {:.2} = √6 is nominal)",
            deviations.len(),
            prior_median,
            6f64.sqrt()
        )?;
    }
    match &summary.recording {
        Some(p) => writeln!(
            out,
            "  recording: {} ({} samples)",
            p.display(),
            summary.recorded
        )?,
        None => writeln!(
            out,
            "  recording: failed: {}",
            summary.record_error.as_deref().unwrap_or("no reason given")
        )?,
    }
    if !summary.failures.is_empty() {
        bail!("the daemon failed: {}", summary.failures.join("; "));
    }
    let Some(path) = summary.recording.clone() else {
        bail!("the recording could not be finished");
    };
    Ok(DemoOutcome {
        sent: report.sent,
        answered: report.answered,
        accepted: summary.snapshot.fri.accepted,
        received: tally.samples,
        lost_markers: tally.lost_markers,
        csr: (raw, fil),
        prior: prior_path,
        prior_valid: deviations.len() as u64,
        prior_deviation_median: prior_median,
        recording: Some((path, summary.recorded)),
        foxglove,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controller_time_keeps_counting_across_the_16_bit_wrap() {
        let mut c = SeqClock::default();
        let start = 65_000u16;
        let mut last = 0;
        for i in 0..70_000u64 {
            last = c.index(start.wrapping_add(i as u16));
            assert_eq!(last, i, "sample {i}");
        }
        assert_eq!(last, 69_999);
        // A gap of 5 lost measurements across the wrap is 5 steps, not 65 531 back.
        let mut c = SeqClock::default();
        c.index(65_534);
        assert_eq!(c.index(3), 5);
    }

    #[test]
    fn final_quality_reads_as_a_word() {
        assert_eq!(quality_text(Some(QualityLevel::Perfect)), "PERFECT");
        assert!(!quality_text(None).contains("None"));
    }
}
