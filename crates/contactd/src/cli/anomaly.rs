//! `contactd anomaly`: write a copy of a recorded run with one anomaly in it (a jam, a
//! collision, a lost peg, a sensor offset), its window recorded in the run's metadata.

use std::path::PathBuf;

use anyhow::Context;
use contactd_sim::anomaly::{AnomalyConfig, AnomalyKind, Onset, inject};

/// Arguments of `contactd anomaly`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run to start from (.mcap or .csv).
    #[arg(long)]
    pub run: PathBuf,
    /// sensor-offset (step on fz), jam (the peg stops, force builds up), collision (a decaying
    /// impulse) or lost-peg (the wrench drops to sensor noise).
    #[arg(long, value_parser = parse_kind)]
    pub kind: AnomalyKind,
    /// Start: seconds after the run's first sample (`12.5`) or a percentage of the run (`60%`).
    #[arg(long, value_parser = parse_onset)]
    pub at: Onset,
    /// Window length in s (default: 6, collision 0.3).
    #[arg(long)]
    pub duration: Option<f64>,
    /// N of the offset (default 15) or impulse (40), fz factor of a jam (4), noise factor of a
    /// lost peg (1).
    #[arg(long)]
    pub magnitude: Option<f64>,
    /// Seed of the noise and directions; the same seed gives the same file.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output file; the extension picks the format (.mcap or .csv).
    #[arg(long, short = 'o')]
    pub out: PathBuf,
}

fn parse_kind(s: &str) -> Result<AnomalyKind, String> {
    s.parse::<AnomalyKind>().map_err(|e| e.to_string())
}

fn parse_onset(s: &str) -> Result<Onset, String> {
    s.parse::<Onset>().map_err(|e| e.to_string())
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let input = contactd_recording::load_run(&args.run)
        .with_context(|| format!("reading {}", args.run.display()))?;
    let cfg = AnomalyConfig {
        kind: args.kind,
        at: args.at,
        duration_s: args.duration,
        magnitude: args.magnitude,
        seed: args.seed,
    };
    let (run, w) = inject(&input, &cfg)
        .with_context(|| format!("adding a {} to {}", args.kind, args.run.display()))?;
    contactd_recording::save_run(&run, &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let t0 = run.t.first().copied().unwrap_or(0.0);
    println!(
        "wrote {} ({} samples): {} magnitude {} from {:.2} s to {:.2} s of the run (samples {}..{})",
        args.out.display(),
        run.len(),
        args.kind,
        w.magnitude,
        w.start_s - t0,
        w.end_s - t0,
        w.start_index,
        w.end_index
    );
    Ok(())
}
