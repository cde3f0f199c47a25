//! `contactd doctor`: is this host fit to answer FRI at `--rate`? Checks, probes and a measured
//! wake-up latency, then a verdict with the reason and the fix for each finding
//! (`docs/realtime.md`).

use std::io::Write;
use std::time::Duration;

use anyhow::Context;
use contactd_hostcheck::{Options, Report, Status};

/// Check this host for FRI at a rate: kernel, isolation, frequency, idle states, SMT, RT
/// limits, NIC coalescing, and measured wake-up latency. Exit status: 0 ready, 2 usable with
/// risks, 3 not ready, 1 error.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The FRI rate to judge for, Hz (the KRC's `friOpen(T)`: T = 1 ms is 1000 Hz).
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Length of each measurement, seconds (timer and UDP, under SCHED_OTHER and, when
    /// permitted, SCHED_FIFO: up to four of them).
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Print the report as JSON (schema in docs/realtime.md) instead of text.
    #[arg(long)]
    pub json: bool,
    /// Checks and probes only, no latency measurement.
    #[arg(long)]
    pub no_measure: bool,
    /// The CPU the FRI thread will run on (`[rt] cpu`): judged for isolation, and the
    /// measuring threads are pinned to it.
    #[arg(long)]
    pub cpu: Option<u32>,
    /// The SCHED_FIFO priority to try and measure with (`[rt] sched_fifo_priority`).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: u8,
}

/// Examines, prints, and exits with the verdict's status.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.rate.is_finite() && (1.0..=100_000.0).contains(&args.rate)) {
        anyhow::bail!("--rate {} is outside 1..=100000 Hz", args.rate);
    }
    if !(args.duration.is_finite() && (0.01..=600.0).contains(&args.duration)) {
        anyhow::bail!("--duration {} is outside 0.01..=600 s", args.duration);
    }
    let opts = Options {
        rate_hz: args.rate,
        duration: Duration::from_secs_f64(args.duration),
        measure: !args.no_measure,
        fifo_priority: args.priority,
        cpu: args.cpu,
    };
    if !args.json && opts.measure {
        eprintln!(
            "contactd doctor: measuring up to 4 × {:.1} s at {} Hz ...",
            args.duration, args.rate
        );
    }
    let report = contactd_hostcheck::examine(&opts).context("contactd doctor")?;
    let text = if args.json {
        let mut s = serde_json::to_string_pretty(&report)?;
        s.push('\n');
        s
    } else {
        human(&report)
    };
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    // The verdict is the exit status, so scripts can branch on it without parsing.
    std::process::exit(i32::from(report.overall.exit_code()));
}

/// The report for a person.
pub fn human(r: &Report) -> String {
    let mut s = String::new();
    let f = &r.facts;
    s.push_str(&format!(
        "contactd doctor: this host for FRI at {} Hz (one cycle = {:.0} µs; wake-up p99.9 ok up \
         to {:.0} µs, warn up to {:.0} µs)\n",
        r.rate_hz, r.period_us, r.ok_below_us, r.warn_below_us
    ));
    s.push_str(&format!(
        "kernel {}, {} CPU(s) online{}\n\n",
        f.kernel.release,
        f.cpus.len(),
        if f.virtual_machine {
            ", virtual machine"
        } else {
            ""
        }
    ));
    for c in &r.checks {
        let tag = match c.status {
            Status::Ok => "ok  ",
            Status::Warn => "WARN",
            Status::Fail => "FAIL",
            Status::Unknown => "??  ",
        };
        s.push_str(&format!("[{tag}] {:<28} {}\n", c.id, c.found));
        if c.status != Status::Ok || !c.counted {
            s.push_str(&format!("       why: {}\n", c.reason));
        }
        if let Some(fix) = &c.fix {
            s.push_str(&format!("       fix: {fix}\n"));
        }
    }
    if !r.measurements.is_empty() {
        s.push_str(
            "\nwake-up latency histograms (count of wake-ups by lateness, in % of one cycle):\n",
        );
        let mut header = format!("  {:<22}", "");
        if let Some(m) = r.measurements.first() {
            for b in &m.histogram {
                header.push_str(&match b.below_pct_of_period {
                    Some(p) => format!("{:>9}", format!("<{p}%")),
                    None => format!("{:>9}", ">=100%"),
                });
            }
        }
        s.push_str(&header);
        s.push_str("      p50      p99    p99.9      max (µs)\n");
        for m in &r.measurements {
            let mut line = format!("  {:<22}", format!("{} {}", m.kind, m.policy));
            for b in &m.histogram {
                line.push_str(&format!("{:>9}", b.count));
            }
            line.push_str(&format!(
                " {:>8.1} {:>8.1} {:>8.1} {:>8.1}\n",
                m.p50_us, m.p99_us, m.p999_us, m.max_us
            ));
            s.push_str(&line);
        }
    }
    if let Some(a) = &r.activity {
        s.push_str(&format!(
            "while measuring ({:.0} s): CPUs {:.0} % busy with other work, {:.1} % stolen by a \
             hypervisor, load average {}\n",
            a.seconds,
            a.busy_pct,
            a.steal_pct,
            a.loadavg_1m.map_or("n/a".into(), |l| format!("{l:.2}"))
        ));
    }
    let count = |st: Status| {
        r.checks
            .iter()
            .filter(|c| c.counted && c.status == st)
            .count()
    };
    s.push_str(&format!(
        "\nverdict for {} Hz: {} ({} fail, {} warn, {} ok, {} not visible)\n",
        r.rate_hz,
        r.overall.as_str().to_uppercase(),
        count(Status::Fail),
        count(Status::Warn),
        count(Status::Ok),
        count(Status::Unknown)
    ));
    s
}
