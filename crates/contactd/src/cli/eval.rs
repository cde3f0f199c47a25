//! `contactd eval`: score a model on labelled test runs (CSR raw and filtered, confusion
//! matrix, per-phase precision and recall) and optionally the baselines of the paper's Table 1.

use anyhow::Context;
use contactd_classifier::Model;
use contactd_classifier::eval::{EvalOptions, evaluate_with};
use std::path::PathBuf;

/// Arguments of `contactd eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file.
    #[arg(long)]
    pub model: PathBuf,
    /// Labelled test runs: CSV or MCAP files, or folders of them.
    #[arg(long, required = true, num_args = 1..)]
    pub test: Vec<PathBuf>,
    /// Also train and score the baselines (CFC, single Gaussian, EM-GMM M=3, the paper's DSM).
    #[arg(long)]
    pub baselines: bool,
    /// Training runs for the baselines (default: the model's provenance).
    #[arg(long, num_args = 1..)]
    pub train: Vec<PathBuf>,
    /// Largest M of the paper-style sweep.
    #[arg(long, default_value_t = 20)]
    pub paper_m_max: usize,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Runs `contactd eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let model = Model::load(&args.model)?;
    let test = contactd_recording::load_runs(&args.test).context("loading --test runs")?;
    let train = if args.train.is_empty() {
        None
    } else {
        Some(contactd_recording::load_runs(&args.train).context("loading --train runs")?)
    };
    let report = evaluate_with(
        &model,
        &test,
        &EvalOptions {
            baselines: args.baselines,
            train: train.as_deref(),
            paper_m_max: args.paper_m_max,
        },
    )
    .context("evaluating")?;
    println!(
        "model {} ({}), {} test runs",
        args.model.display(),
        report.config,
        test.len()
    );
    for r in &report.runs {
        println!(
            "  {:<16} {:>6} samples  CSR {:6.2} %  filtered {:6.2} %",
            r.name,
            r.samples,
            100.0 * r.csr,
            100.0 * r.csr_filtered
        );
    }
    println!(
        "CSR {:.2} % raw, {:.2} % filtered ({} samples)",
        100.0 * report.csr,
        100.0 * report.csr_filtered,
        report.samples
    );
    println!(
        "\nconfusion (raw; rows = truth):\n{}",
        report.confusion.to_table()
    );
    println!(
        "confusion (filtered):\n{}",
        report.confusion_filtered.to_table()
    );
    println!(
        "{:<12} {:>8} {:>10} {:>8} {:>12} {:>10}",
        "phase", "support", "precision", "recall", "prec filt", "rec filt"
    );
    for (a, b) in report.per_phase.iter().zip(&report.per_phase_filtered) {
        println!(
            "{:<12} {:>8} {:>9.1}% {:>7.1}% {:>11.1}% {:>9.1}%",
            a.phase,
            a.support,
            100.0 * a.precision,
            100.0 * a.recall,
            100.0 * b.precision,
            100.0 * b.recall
        );
    }
    if let Some(rows) = &report.baselines {
        println!(
            "\n{:<66} {:>8} {:>9} {:>9}",
            "approach", "CSR", "filtered", "CT (s)"
        );
        for r in rows {
            println!(
                "{:<66} {:>7.1}% {:>9} {:>9.3}",
                r.name,
                100.0 * r.csr,
                r.csr_filtered
                    .map_or("-".into(), |v| format!("{:.1}%", 100.0 * v)),
                r.train_time_s
            );
        }
    }
    for w in &report.warnings {
        println!("warning: {w}");
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        contactd_recording::write_atomic(path, (text + "\n").as_bytes())?;
        println!("report written to {}", path.display());
    }
    Ok(())
}
