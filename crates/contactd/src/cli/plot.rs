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
    /// Reliability diagram (how often a decision given with probability p was right, raw and
    /// filtered, with the expected calibration error) from an eval report (`.json`), or from
    /// a run with `--model`.
    Calibration,
    /// A flight-recorder dump (`blackbox-*.mcap`): reply latency, arrival lateness, the
    /// controller's state and quality, gaps, rejections and lost markers, the classifier's
    /// decisions, and the trigger line, over time from the trigger.
    Blackbox,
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
        Kind::Blackbox => {
            let dump = contactd_daemon::blackbox::read_dump(&args.input)
                .with_context(|| format!("reading {}", args.input.display()))?;
            let title = args.title.clone().unwrap_or_else(|| {
                let name = args
                    .input
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
                let triggers = dump.meta.get("triggers").map_or("", String::as_str);
                let mut kinds: Vec<&str> = triggers.split(',').filter(|s| !s.is_empty()).collect();
                kinds.dedup();
                format!("{name}: {}", kinds.join(", "))
            });
            plot::blackbox::plot_blackbox(&dump, title, &args.output)?;
        }
        Kind::CsrVsM
        | Kind::Outputs
        | Kind::Confusion
        | Kind::ConfusionFiltered
        | Kind::Calibration => {
            classifier_figure(kind, &args)?;
        }
    }
    println!("{} -> {}", args.input.display(), args.output.display());
    Ok(())
}

/// The `contactd plot` arms for the classifier kinds: reads the inputs the flags name and
/// hands plain values to `crate::plot::classifier`.
///
/// # Errors
/// Missing `--model` where needed, unreadable inputs, drawing failures.
fn classifier_figure(kind: Kind, args: &Args) -> anyhow::Result<()> {
    use anyhow::anyhow;
    use contactd_classifier::Model;
    use contactd_classifier::train::TrainReport;
    let read_json = |p: &Path| -> anyhow::Result<serde_json::Value> {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
    };
    let is_json = args
        .input
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    match kind {
        Kind::CsrVsM => {
            let v = read_json(&args.input)?;
            // A model file carries its training report in the provenance.
            let rep = if v.get("format").is_some() {
                v["provenance"]["report"].clone()
            } else {
                v
            };
            let report: TrainReport = serde_json::from_value(rep)
                .with_context(|| format!("{}: not a training report", args.input.display()))?;
            let paper = match &args.eval {
                Some(e) => {
                    let ev: contactd_classifier::eval::EvalReport =
                        serde_json::from_value(read_json(e)?)
                            .with_context(|| format!("{}: not an eval report", e.display()))?;
                    ev.baselines
                        .unwrap_or_default()
                        .into_iter()
                        .find(|r| !r.curve.is_empty())
                        .map(|r| r.curve)
                }
                None => None,
            };
            plot::classifier::csr_vs_m(&report, paper.as_deref(), &args.output)
        }
        Kind::Outputs => {
            let m = args
                .model
                .as_ref()
                .ok_or_else(|| anyhow!("--kind outputs needs --model"))?;
            let model = Model::load(m)?;
            let run = contactd_recording::load_run(&args.input)
                .with_context(|| format!("loading {}", args.input.display()))?;
            plot::classifier::model_outputs(&model, &run, &args.output)
        }
        Kind::Confusion | Kind::ConfusionFiltered | Kind::Calibration => {
            let filtered = kind == Kind::ConfusionFiltered;
            let ev: contactd_classifier::eval::EvalReport = if is_json {
                serde_json::from_value(read_json(&args.input)?)
                    .with_context(|| format!("{}: not an eval report", args.input.display()))?
            } else {
                let m = args
                    .model
                    .as_ref()
                    .ok_or_else(|| anyhow!("--kind confusion on a run needs --model"))?;
                let model = Model::load(m)?;
                let run = contactd_recording::load_run(&args.input)
                    .with_context(|| format!("loading {}", args.input.display()))?;
                contactd_classifier::eval::evaluate(&model, std::slice::from_ref(&run), false)?
            };
            if kind == Kind::Calibration {
                let title = args.title.clone().unwrap_or_else(|| {
                    format!(
                        "reliability on {} samples: ECE raw {:.3}, filtered {:.3}",
                        ev.samples,
                        ev.calibration.ece(),
                        ev.calibration_filtered.ece()
                    )
                });
                return plot::classifier::reliability(
                    &ev.calibration,
                    &ev.calibration_filtered,
                    &title,
                    &args.output,
                );
            }
            let conf = if filtered {
                &ev.confusion_filtered
            } else {
                &ev.confusion
            };
            let title = args.title.clone().unwrap_or_else(|| {
                format!(
                    "confusion ({}): CSR {:.1} %",
                    if filtered { "filtered" } else { "raw" },
                    100.0 * conf.csr()
                )
            });
            plot::classifier::confusion_heatmap(conf, &title, &args.output)
        }
        Kind::Run | Kind::Blackbox => Err(anyhow!("--kind {kind:?} is not a classifier figure")),
    }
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
