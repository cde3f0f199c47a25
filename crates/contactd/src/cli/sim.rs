//! `contactd sim`: simulate one labelled peg-in-hole run and write it (`.mcap` or `.csv`).

use std::path::PathBuf;

use anyhow::Context;
use contactd_sim::{Material, SimConfig, simulate};

/// Arguments of `contactd sim`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Peg material: shore30 or shore6.
    #[arg(long, default_value = "shore30", value_parser = parse_material)]
    pub material: Material,
    /// RNG seed; the same seed gives the same run.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output rate in Hz (100..=1000).
    #[arg(long, default_value_t = 100.0)]
    pub rate: f64,
    /// Run length in s (20..=3600); omitted: the program's natural length (about 55–75 s).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Output file; the extension picks the format (.mcap or .csv).
    #[arg(long, short = 'o')]
    pub out: PathBuf,
}

fn parse_material(s: &str) -> Result<Material, String> {
    s.parse::<Material>().map_err(|e| e.to_string())
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = SimConfig {
        material: args.material,
        seed: args.seed,
        rate_hz: args.rate,
        duration_s: args.duration,
    };
    let run = simulate(&cfg)
        .with_context(|| format!("simulating {} seed {}", args.material, args.seed))?;
    contactd_recording::save_run(&run, &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let ph = run.phase.as_deref().unwrap_or(&[]);
    let counts: Vec<String> = (1..=5u8)
        .map(|l| {
            format!(
                "{}={:.1}s",
                l,
                ph.iter().filter(|&&p| p == l).count() as f64 / args.rate
            )
        })
        .collect();
    println!(
        "wrote {} ({} samples, {:.1} s at {} Hz, {}; phases {})",
        args.out.display(),
        run.len(),
        run.len() as f64 / args.rate,
        args.rate,
        run.meta.source,
        counts.join(" ")
    );
    Ok(())
}
