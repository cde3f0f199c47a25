//! `contactd watch`: a terminal subscriber.
//!
//! Prints the live phase (`unknown (nearest: <phase>)` for samples flagged unknown contact), a
//! posterior bar, the margin, flags and, when the daemon forwards a
//! ground-truth label, a running contact-state recognition rate (CSR, filtered decision vs.
//! truth) and, with `--prior`, the behaviour prior's deviation and time since contact. Lines
//! are throttled to `--interval-ms`; the CSR counts every sample received.
//! `--json` prints every sample's raw JSON text (one per line, for `jq`); `--status` prints the
//! daemon's status JSON and exits.
//! The link-health record (once a second, and at once when the daemon's warning rises) is
//! shown as a `health …` line, with `WARNING:` / `DEGRADED:` and the reasons in front when the
//! level is raised; `--no-health` turns it off. In `--json` mode the records are printed as
//! their JSON objects (`"type":"health"`) only with `--health`.

use std::io::Write;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use anyhow::Context;

use contactd_subscriber::client::{self, Message, SubscribeOptions, Subscriber};
use contactd_subscriber::health::{HealthLevel, HealthRepr, reasons};
use contactd_subscriber::protocol::{Encoding, NO_DECISION, SampleRepr, flags};

/// Arguments of `contactd watch`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The daemon's publish address (`publish.listen`).
    #[arg(long, default_value = "127.0.0.1:49950")]
    pub daemon: SocketAddr,
    /// Print each sample as raw JSON (subscribes with the JSON encoding; it carries a
    /// `"prior"` object when the daemon has a prior loaded).
    #[arg(long)]
    pub json: bool,
    /// Subscribe with the binary encoding that carries the behaviour prior (encoding 2) and
    /// show its deviation.
    #[arg(long)]
    pub prior: bool,
    /// Receive only every Nth sample.
    #[arg(long, default_value_t = 1)]
    pub decimate: u16,
    /// Print the daemon's status JSON and exit.
    #[arg(long)]
    pub status: bool,
    /// Shortest time between two status lines, ms (JSON mode prints every sample).
    #[arg(long, default_value_t = 100)]
    pub interval_ms: u64,
    /// Exit after this many samples (0 = run until interrupted).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
    /// Exit after this many seconds (0 = run until interrupted).
    #[arg(long, default_value_t = 0.0)]
    pub duration: f64,
    /// Do not ask for (or show) the link-health records.
    #[arg(long, conflicts_with = "health")]
    pub no_health: bool,
    /// In `--json` mode, also print the link-health records (JSON objects with
    /// `"type":"health"`, one per line); the human display shows them unless `--no-health`.
    #[arg(long)]
    pub health: bool,
}

/// Running CSR against the truth slot.
#[derive(Debug, Default)]
struct Score {
    scored: u64,
    correct: u64,
    correct_raw: u64,
}

impl Score {
    fn add(&mut self, s: &SampleRepr) {
        if s.truth_phase > 0 && s.valid {
            self.scored += 1;
            self.correct += u64::from(s.decision_filtered_label() == s.truth_phase);
            self.correct_raw += u64::from(s.decision_label() == s.truth_phase);
        }
    }
    fn csr(&self) -> Option<(f64, f64)> {
        (self.scored > 0).then(|| {
            (
                100.0 * self.correct as f64 / self.scored as f64,
                100.0 * self.correct_raw as f64 / self.scored as f64,
            )
        })
    }
}

fn name(phases: &[String], d: u8) -> &str {
    if d == NO_DECISION {
        "-"
    } else {
        phases.get(d as usize).map_or("?", String::as_str)
    }
}

fn bar(p: f64, width: usize) -> String {
    let p = if p.is_finite() {
        p.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let full = (p * width as f64).round() as usize;
    format!("{}{}", "#".repeat(full), ".".repeat(width - full))
}

/// One status line for a sample.
fn line(s: &SampleRepr, phases: &[String], score: &Score) -> String {
    let d = s.decision_filtered;
    let p = if d == NO_DECISION {
        0.0
    } else {
        s.posterior_filtered[d as usize]
    };
    let fl: Vec<&str> = flags::names(s.flags).collect();
    let truth = if s.truth_phase > 0 {
        let t = (s.truth_phase - 1) as u8;
        name(phases, t).to_owned()
    } else {
        "-".to_owned()
    };
    let csr = score.csr().map_or("CSR -".to_owned(), |(f, r)| {
        format!("CSR {f:5.1}% (raw {r:5.1}%, n={})", score.scored)
    });
    let prior = match &s.prior {
        Some(p) if p.valid() => format!(
            " prior dev {:6.2} at {:5.1} s{}",
            p.deviation,
            p.time_since_contact_s,
            if p.beyond_horizon() {
                " (beyond horizon)"
            } else {
                ""
            }
        ),
        Some(p) if p.flags & contactd_subscriber::protocol::prior_flags::NO_PRIOR != 0 => {
            " prior none".to_owned()
        }
        Some(_) => " prior -".to_owned(),
        None => String::new(),
    };
    // Unknown contact: the decision only names the nearest phase, so say that instead.
    let shown = if s.unknown() {
        format!("unknown (nearest: {})", name(phases, d))
    } else {
        name(phases, d).to_owned()
    };
    let fl: Vec<&str> = fl
        .into_iter()
        .filter(|&f| !(s.unknown() && f == "unknown_contact"))
        .collect();
    format!(
        "seq {:>8} {}/{:<7} {:<12} [{}] {:4.2} margin {:>8.2} raw {:<12} truth {:<12} {}{}{}",
        s.seq,
        s.state.name(),
        s.quality.name(),
        shown,
        bar(p, 20),
        p,
        s.margin_filtered,
        name(phases, s.decision),
        truth,
        csr,
        prior,
        if fl.is_empty() {
            String::new()
        } else {
            format!(" flags {}", fl.join(","))
        }
    )
}

/// One line for a link-health record: the warning first when the level is raised.
fn health_line(h: &HealthRepr) -> String {
    let lead = match h.level {
        HealthLevel::Ok => String::new(),
        HealthLevel::Warning | HealthLevel::Degraded => {
            let names: Vec<&str> = reasons::names(h.reasons).collect();
            format!(
                "{}: {} | ",
                if h.level == HealthLevel::Warning {
                    "WARNING"
                } else {
                    "DEGRADED"
                },
                names.join(", ")
            )
        }
    };
    format!("{lead}{h}")
}

/// Runs `contactd watch`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.status {
        let v = client::status(args.daemon)
            .with_context(|| format!("status query to {}", args.daemon))?;
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let opts = SubscribeOptions {
        encoding: Some(if args.json {
            Encoding::Json
        } else if args.prior {
            Encoding::BinaryPrior
        } else {
            Encoding::Binary
        }),
        decimation: args.decimate,
        health: if args.json {
            args.health
        } else {
            !args.no_health
        },
        ..Default::default()
    };
    let mut sub = Subscriber::connect(args.daemon, opts)
        .with_context(|| format!("subscribing to {}", args.daemon))?;
    let phases = sub.phases().to_vec();
    let out = std::io::stdout();
    let mut out = out.lock();
    if !args.json {
        writeln!(
            out,
            "subscribed to {} (lease {:?}, decimation {}, phases: {})",
            args.daemon,
            sub.lease(),
            sub.decimation(),
            if phases.is_empty() {
                "none (no model)".to_owned()
            } else {
                phases.join(", ")
            }
        )?;
    }
    let start = contactd_daemon::clock::instant();
    let interval = Duration::from_millis(args.interval_ms);
    let mut last_print: Option<Instant> = None;
    let mut last_decision = NO_DECISION;
    let mut last_unknown = false;
    let mut score = Score::default();
    let mut n = 0u64;
    loop {
        if args.duration > 0.0
            && contactd_daemon::clock::since(start).as_secs_f64() >= args.duration
        {
            break;
        }
        if args.count > 0 && n >= args.count {
            break;
        }
        match sub.recv(Duration::from_millis(200))? {
            Some(Message::Sample(s)) => {
                n += 1;
                score.add(&s);
                if args.json {
                    out.write_all(sub.last_datagram())?;
                    out.write_all(b"\n")?;
                    continue;
                }
                let due = last_print.is_none_or(|t| contactd_daemon::clock::since(t) >= interval);
                // Unknown contact lasts many samples: its start and end are printed, not
                // every sample of it (the other flags are rare events, printed each time).
                let events = s.flags & !flags::UNKNOWN_CONTACT != 0;
                if due
                    || s.decision_filtered != last_decision
                    || events
                    || s.unknown() != last_unknown
                {
                    writeln!(out, "{}", line(&s, &phases, &score))?;
                    last_print = Some(contactd_daemon::clock::instant());
                    last_decision = s.decision_filtered;
                    last_unknown = s.unknown();
                }
            }
            Some(Message::Health(h)) => {
                if args.json {
                    out.write_all(sub.last_datagram())?;
                    out.write_all(b"\n")?;
                } else {
                    writeln!(out, "{}", health_line(&h))?;
                }
            }
            Some(Message::Resubscribed { lease_id }) if !args.json => {
                writeln!(out, "lease lost; resubscribed (lease {lease_id:#x})")?;
            }
            // `Message` is non-exhaustive: kinds added later are skipped here.
            Some(_) | None => {}
        }
    }
    if !args.json {
        let csr = score.csr().map_or("no truth labels".to_owned(), |(f, r)| {
            format!(
                "CSR {f:.2}% filtered, {r:.2}% raw over {} samples",
                score.scored
            )
        });
        writeln!(out, "received {n} samples; {csr}")?;
    }
    sub.close().context("unsubscribing")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn health_line_leads_with_the_warning() {
        let mut h = HealthRepr {
            fri_state: 2,
            fri_quality: 3,
            accepted: 100,
            replied: 100,
            answer_rate: 1.0,
            ..Default::default()
        };
        h.controller.jitter_s = 0.000_6;
        let l = health_line(&h);
        assert!(l.starts_with("health ok"), "{l}");
        assert!(l.contains("CMD/PERFECT"), "{l}");
        assert!(l.contains("jitter 0.600 ms"), "{l}");
        h.level = HealthLevel::Warning;
        h.reasons = reasons::JITTER_HIGH | reasons::JITTER_RISING;
        h.trend.jitter_s_per_s = 0.000_1;
        h.trend.jitter_eta_s = 4.0;
        let l = health_line(&h);
        assert!(
            l.starts_with("WARNING: jitter_high, jitter_rising | health warning"),
            "{l}"
        );
        assert!(l.contains("(limit in 4.0 s)"), "{l}");
    }

    #[test]
    fn line_shows_phase_bar_truth_and_flags() {
        let phases: Vec<String> = vec!["approach".into(), "contact".into()];
        let mut s = SampleRepr {
            n_phases: 2,
            decision: 0,
            decision_filtered: 1,
            valid: true,
            truth_phase: 2,
            flags: flags::GAP_FILLED,
            ..Default::default()
        };
        s.posterior_filtered[1] = 0.5;
        let mut score = Score::default();
        score.add(&s);
        let l = line(&s, &phases, &score);
        assert!(l.contains("contact"), "{l}");
        assert!(l.contains("[##########..........] 0.50"), "{l}");
        assert!(l.contains("truth contact"), "{l}");
        assert!(l.contains("CSR 100.0% (raw   0.0%, n=1)"), "{l}");
        assert!(l.contains("flags gap_filled"), "{l}");
        assert!(!l.contains("prior"), "{l}");
        s.prior = Some(contactd_subscriber::protocol::PriorRepr {
            flags: 3,
            expected_wrench: [0.0; 6],
            expected_std: [1.0; 6],
            deviation: 4.5,
            time_since_contact_s: 12.3,
        });
        let l = line(&s, &phases, &score);
        assert!(l.contains("prior dev   4.50 at  12.3 s"), "{l}");
        assert!(!l.contains("unknown"), "{l}");
        // Unknown contact: the phase column says so and names the nearest phase.
        s.flags |= flags::UNKNOWN_CONTACT;
        let l = line(&s, &phases, &score);
        assert!(l.contains(" unknown (nearest: contact) ["), "{l}");
        assert!(
            l.contains("flags gap_filled") && !l.contains("unknown_contact"),
            "{l}"
        );
    }
}
