//! `contactd plot`: figures as PNG or SVG (by the output's extension), drawn with the bundled
//! font. The kind of figure comes from `--kind`, or from the input's extension when omitted.
//!
//! Adding a kind: a variant in [`Kind`], a line in [`infer_kind`] if it has a distinctive input,
//! and an arm in [`run`] calling a function in `crate::plot::<module>`.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};

use crate::plot;

/// What to plot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// A recorded run (`.mcap` or `.csv`): the six wrench channels over time in two panels
    /// (forces, torques) with the ground-truth phases shaded.
    Run,
    /// CSR versus M (the paper's Fig. 7) from a training report or model (`.json`); with
    /// `--eval` (a `contactd eval --baselines --json` file) the paper-style test curve too.
    CsrVsM,
    /// Per-phase model outputs over a run (the paper's Fig. 5); needs `--model`.
    Outputs,
    /// Confusion heat map (raw decisions) from an eval report (`.json`), or from a run with
    /// `--model`.
    Confusion,
    /// Same, for the filtered decisions.
    ConfusionFiltered,
}

/// Plot a run (and, with `--kind`, other figures) to PNG or SVG.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The input: a run (`.mcap`/`.csv`) or, for other kinds, their input file.
    pub input: PathBuf,
    /// The image to write: `.png` or `.svg`.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Figure title (default: derived from the input).
    #[arg(long)]
    pub title: Option<String>,
    /// The kind of figure (default: inferred from the input's extension).
    #[arg(long, value_enum)]
    pub kind: Option<Kind>,
    /// A trained model, for figures that show a model's outputs over a run.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// An evaluation report (`contactd eval --json`), for `--kind csr-vs-m`.
    #[arg(long)]
    pub eval: Option<PathBuf>,
}

/// The kind implied by the input when `--kind` is not given.
pub fn infer_kind(input: &Path) -> anyhow::Result<Kind> {
    match input
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("mcap" | "csv") => Ok(Kind::Run),
        _ => bail!(
            "{}: cannot tell what to plot from the extension; pass --kind",
            input.display()
        ),
    }
}

/// Draws the figure.
pub fn run(args: Args) -> anyhow::Result<()> {
    let kind = match args.kind {
        Some(k) => k,
        None => infer_kind(&args.input)?,
    };
    // Check the output format before reading anything.
    plot::Format::from_path(&args.output)?;
    match kind {
        Kind::Run => {
            if let Some(m) = &args.model {
                bail!(
                    "--model {}: --kind run plots the recorded wrench only; it takes no model",
                    m.display()
                );
            }
            let run = contactd_recording::load_run(&args.input)
                .with_context(|| format!("loading {}", args.input.display()))?;
            plot::run::plot_run(&run, args.title, &args.output)?;
        }
        Kind::CsrVsM | Kind::Outputs | Kind::Confusion | Kind::ConfusionFiltered => {
            plot::classifier::plot_kind(kind, &args)?;
        }
    }
    println!("{} -> {}", args.input.display(), args.output.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kind_is_inferred_from_the_extension() {
        assert_eq!(infer_kind(Path::new("a.MCAP")).unwrap(), Kind::Run);
        assert_eq!(infer_kind(Path::new("a.csv")).unwrap(), Kind::Run);
        assert!(infer_kind(Path::new("report.json")).is_err());
    }
}
