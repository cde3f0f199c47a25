//! Many random splits of one material's runs: train with the default procedure on `k` runs,
//! test on the others, with the baselines, calibration and unknown-contact false alarms.
//! `scripts/generalization.sh` drives it; its JSON lines are what docs/benchmarks.md reports.
//!
//! `cargo run --release -p contactd-classifier --example splits_study -- <runs dir>
//!   [--splits 20] [--train 4] [--seed 1] [--no-baselines] [--select best|one-se]
//!   [--tare 0,0.5] [--features wrench,no-twist,context] [--out splits.jsonl]`
//!
//! Splits are drawn with a seeded ChaCha RNG, so the same arguments give the same splits.

use contactd_classifier::FeatureSet;
use contactd_classifier::eval::{EvalOptions, evaluate_with};
use contactd_classifier::train::{Selection, TrainConfig, train};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use std::io::Write;
use std::path::PathBuf;

fn arg<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(
        args.first()
            .ok_or("usage: splits_study <runs dir> [options]")?,
    );
    let splits: usize = arg(&args, "--splits").unwrap_or("20").parse()?;
    let k: usize = arg(&args, "--train").unwrap_or("4").parse()?;
    let seed: u64 = arg(&args, "--seed").unwrap_or("1").parse()?;
    let baselines = !args.iter().any(|a| a == "--no-baselines");
    let mut cfg = TrainConfig::default();
    if let Some(s) = arg(&args, "--select") {
        cfg.selection = match s {
            "best" => Selection::Best,
            _ => Selection::OneSe,
        };
    }
    if let Some(t) = arg(&args, "--tare") {
        cfg.tare_grid = t.split(',').map(str::parse).collect::<Result<_, _>>()?;
    }
    if let Some(f) = arg(&args, "--features") {
        cfg.feature_sets = f
            .split(',')
            .map(str::parse::<FeatureSet>)
            .collect::<Result<_, _>>()?;
    }
    let mut out: Box<dyn Write> = match arg(&args, "--out") {
        Some(p) => Box::new(std::fs::File::create(p)?),
        None => Box::new(std::io::stdout()),
    };
    let runs = contactd_recording::load_runs(std::slice::from_ref(&dir))?;
    if runs.len() <= k {
        return Err(format!("{}: {} runs, need more than {k}", dir.display(), runs.len()).into());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for split in 0..splits {
        let mut idx: Vec<usize> = (0..runs.len()).collect();
        idx.shuffle(&mut rng);
        let (tr, te) = idx.split_at(k);
        let mut tr = tr.to_vec();
        tr.sort();
        let train_runs: Vec<_> = tr.iter().map(|&i| runs[i].clone()).collect();
        let test_runs: Vec<_> = te.iter().map(|&i| runs[i].clone()).collect();
        let (model, report) = train(&cfg, &train_runs, None)?;
        let ev = evaluate_with(
            &model,
            &test_runs,
            &EvalOptions {
                baselines,
                train: Some(&train_runs),
                paper_m_max: 20,
            },
        )?;
        let base: Vec<serde_json::Value> = ev
            .baselines
            .iter()
            .flatten()
            .map(|b| serde_json::json!({"name": b.name, "csr": b.csr, "csr_filtered": b.csr_filtered, "config": b.config}))
            .collect();
        let line = serde_json::json!({
            "split": split,
            "train": report.train_runs,
            "selected": model.config().to_string(),
            "tare_s": model.scaling().tare_s,
            "best_by_mean": report.best_by_mean.as_ref().map(|b| format!("{} tare {}", b.config, b.tare_s)),
            "cv_csr": report.selected_cv_csr,
            "csr": ev.csr,
            "csr_filtered": ev.csr_filtered,
            "ece": ev.calibration.ece(),
            "ece_filtered": ev.calibration_filtered.ece(),
            "unknown_rate": ev.unknown_rate,
            "train_time_s": report.time_total_s,
            "baselines": base,
        });
        writeln!(out, "{line}")?;
        out.flush()?;
        eprintln!(
            "split {split}: {} tare {} -> raw {:.2} % filtered {:.2} % ECE {:.3}/{:.3} unknown {:.3} % ({:.0} s)",
            model.config(),
            model.scaling().tare_s,
            100.0 * ev.csr,
            100.0 * ev.csr_filtered,
            ev.calibration.ece(),
            ev.calibration_filtered.ece(),
            100.0 * ev.unknown_rate,
            report.time_total_s
        );
    }
    Ok(())
}
