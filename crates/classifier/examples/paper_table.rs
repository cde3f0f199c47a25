//! The comparison table in the paper's form (Table 1/2) for one material: train on runs 00–03,
//! test on 04–05, baselines and ours, with training time.
//!
//! `cargo run --release -p contactd-classifier --example paper_table -- <runs dir> [out dir] [--grid] [--m-max N]`
//!
//! With an output folder it also writes `model.json`, `report.json` and `eval.json` there.

use contactd_classifier::eval::{EvalOptions, evaluate_with};
use contactd_classifier::train::{Search, TrainConfig, train_with_progress};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(
        args.first()
            .ok_or("usage: paper_table <runs dir> [out dir]")?,
    );
    let out = args
        .get(1)
        .filter(|a| !a.starts_with("--"))
        .map(PathBuf::from);
    let mut cfg = TrainConfig::default();
    if args.iter().any(|a| a == "--grid") {
        cfg.search = Search::Grid;
    }
    if let Some(i) = args.iter().position(|a| a == "--m-max") {
        cfg.m_max = args.get(i + 1).ok_or("--m-max N")?.parse()?;
    }
    if args.iter().any(|a| a == "--select-filtered") {
        cfg.select_by = contactd_classifier::train::SelectBy::Filtered;
    }
    let runs = contactd_recording::load_runs(std::slice::from_ref(&dir))?;
    if runs.len() < 6 {
        return Err(format!("{}: expected 6 runs, found {}", dir.display(), runs.len()).into());
    }
    let (train, test) = runs.split_at(4);
    let (model, report) = train_with_progress(&cfg, train, None, &|p| {
        if p.done % 50 == 0 {
            eprint!("\r{}/{} fits", p.done, p.total);
        }
    })?;
    eprintln!();
    let ev = evaluate_with(
        &model,
        test,
        &EvalOptions {
            baselines: true,
            train: Some(train),
            paper_m_max: 20,
        },
    )?;
    println!(
        "material {}: train {:?}, test {:?}",
        dir.display(),
        report.train_runs,
        ev.runs.iter().map(|r| &r.name).collect::<Vec<_>>()
    );
    println!(
        "selected {} (CV CSR {:.2} % raw, {:.2} % filtered; stage cap {} = {:?} stages, leak {:e} {}, tempering {}), {} configurations, {:.1} s",
        report.selected,
        100.0 * report.selected_cv_csr.unwrap_or(f64::NAN),
        100.0 * report.selected_cv_csr_filtered.unwrap_or(f64::NAN),
        report.filter.stage_cap,
        report.filter.stages,
        report.filter.leak,
        report.filter.leak_mode,
        report.filter.tempering,
        report.table.len(),
        report.time_total_s
    );
    println!("| approach | CSR (%) | with our filter (%) | CT (s) | configuration |");
    println!("|---|---:|---:|---:|---|");
    for r in ev.baselines.as_deref().unwrap_or_default() {
        println!(
            "| {} | {:.1} | {} | {:.3} | {} |",
            r.name,
            100.0 * r.csr,
            r.csr_filtered
                .map_or("–".into(), |v| format!("{:.1}", 100.0 * v)),
            r.train_time_s,
            r.config
        );
    }
    println!("\nper run: {:?}", ev.runs);
    println!("confusion raw:\n{}", ev.confusion.to_table());
    println!("confusion filtered:\n{}", ev.confusion_filtered.to_table());
    for w in &ev.warnings {
        println!("warning: {w}");
    }
    if let Some(o) = out {
        std::fs::create_dir_all(&o)?;
        // Record where the runs live (relative to the repository root) for `eval --baselines`.
        let mut model = model;
        let files = |r: std::ops::Range<usize>| {
            r.map(|i| format!("{}/run_{i:02}.mcap", dir.display()))
                .collect()
        };
        model.set_data_files(files(0..4), vec![]);
        model.save(&o.join("model.json"))?;
        std::fs::write(
            o.join("report.json"),
            serde_json::to_string_pretty(&report)?,
        )?;
        std::fs::write(o.join("eval.json"), serde_json::to_string_pretty(&ev)?)?;
    }
    Ok(())
}
