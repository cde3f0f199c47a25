//! `contactd train`: fit one mixture per phase, choosing the configuration (tare, feature set,
//! M, covariance, `reg_covar`) and the filter by run-grouped cross-validation over the training
//! runs (or on `--val` runs), calibrate the posteriors, set the novelty threshold, and write the
//! model (and optionally the full report).

use anyhow::Context;
use contactd_classifier::train::{Search, SelectBy, Selection, TrainConfig, train_with_progress};
use contactd_classifier::{Covariance, FeatureSet, MixtureConfig, PriorKind};
use std::path::PathBuf;

/// Arguments of `contactd train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Labelled training runs: CSV or MCAP files, or folders of them.
    #[arg(long, required = true, num_args = 1..)]
    pub train: Vec<PathBuf>,
    /// Validation runs for the selection (default: leave-one-run-out over --train).
    #[arg(long, num_args = 1..)]
    pub val: Vec<PathBuf>,
    /// Where to write the model (JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// Where to write the training report (JSON: CV table, folds, timings).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Largest number of components M in the sweep.
    #[arg(long, default_value_t = 20)]
    pub m_max: usize,
    /// Fix M instead of sweeping (e.g. `--m 3 --covariance full`: the EM-GMM baseline).
    #[arg(long)]
    pub m: Option<usize>,
    /// Covariance type with --m (full or diag).
    #[arg(long, requires = "m", default_value = "full")]
    pub covariance: String,
    /// reg_covar with --m (standardised units).
    #[arg(long, requires = "m", default_value_t = 1e-4)]
    pub reg_covar: f64,
    /// Feature sets cross-validation chooses from: `wrench` (the paper's 6-D wrench),
    /// `axis-invariant` (its six invariants under rotation about the tool z axis), `no-twist`
    /// (those invariants with the twist torque tz, noise and drift on a round peg, replaced by
    /// |f|) and `context` (causal: smoothed levels, the axial force's trend, the lateral
    /// spreads over the last second); default wrench, no-twist, context. With --m, at most one
    /// (default wrench).
    #[arg(long, value_delimiter = ',')]
    pub features: Vec<FeatureSet>,
    /// Search the whole M × covariance × reg grid instead of the staged search.
    #[arg(long)]
    pub grid: bool,
    /// Staged search: how many of the best configurations to refine over reg_covar.
    #[arg(long, default_value_t = 3)]
    pub refine: usize,
    /// Staged search: values of M in a row without improvement before a series stops.
    #[arg(long, default_value_t = 3)]
    pub patience: usize,
    /// Selection rule: `one-se` (the simplest configuration within one standard error of the
    /// best mean fold CSR) or `best` (the best mean, today's argmax).
    #[arg(long, default_value = "one-se", value_parser = parse_selection)]
    pub select: Selection,
    /// At most this many run-grouped CV folds (leave-one-run-out up to this many runs).
    #[arg(long, default_value_t = 6)]
    pub folds: usize,
    /// Select the mixture configuration by the filtered CV CSR instead of the raw one.
    #[arg(long)]
    pub select_filtered: bool,
    /// Duration-chain stage caps the filter search tries (1 = geometric durations, the
    /// cheapest filter; each stage costs a few nanoseconds per sample).
    #[arg(long, value_delimiter = ',', default_value = "1,16,64,256")]
    pub stage_caps: Vec<u32>,
    /// Emission floors (nats) the filter search tries besides none, e.g. `20,10,5,2`: each
    /// phase's log-likelihood enters as at least the best phase's minus the floor, so a run
    /// that leaves the training range cannot veto a phase forever. Default: none tried (on the
    /// bundled runs cross-validation rejects every floor; docs/bench/classifier.md).
    #[arg(long, value_delimiter = ',')]
    pub floors: Vec<f64>,
    /// Use the training sample fractions as priors instead of equal priors.
    #[arg(long)]
    pub trained_priors: bool,
    /// Tare windows in s that cross-validation chooses from (0 = off; the same causal tare
    /// runs live in the daemon).
    #[arg(long, value_delimiter = ',', default_value = "0,0.5")]
    pub tare: Vec<f64>,
    /// Do not fit a temperature for the raw posteriors.
    #[arg(long)]
    pub no_calibrate: bool,
    /// Novelty threshold margin: a sample is unknown contact below median − margin ·
    /// (median − 0.1 % quantile) of the held-out best log-likelihoods.
    #[arg(long, default_value_t = 3.0)]
    pub novelty_margin: f64,
    /// No novelty threshold (the model never says unknown contact).
    #[arg(long)]
    pub no_novelty: bool,
    /// At most this many samples per phase and fit (0 = all).
    #[arg(long, default_value_t = 4000)]
    pub max_fit_samples: usize,
    /// EM iteration cap.
    #[arg(long, default_value_t = 100)]
    pub max_iter: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `contactd train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let train_files = expand(&args.train)?;
    let val_files = expand(&args.val)?;
    let train = contactd_recording::load_runs(&train_files).context("loading --train runs")?;
    let val = if val_files.is_empty() {
        None
    } else {
        Some(contactd_recording::load_runs(&val_files).context("loading --val runs")?)
    };
    let fixed = match args.m {
        Some(m) => {
            let features = match args.features[..] {
                [] => FeatureSet::Wrench,
                [f] => f,
                _ => anyhow::bail!("--m fixes the configuration: give one --features set"),
            };
            Some(MixtureConfig {
                n_components: m,
                covariance: args
                    .covariance
                    .parse::<Covariance>()
                    .map_err(anyhow::Error::msg)?,
                reg_covar: args.reg_covar,
                features,
            })
        }
        None => None,
    };
    let cfg = TrainConfig {
        m_max: args.m_max,
        fixed,
        search: if args.grid {
            Search::Grid
        } else {
            Search::Staged {
                refine: args.refine,
            }
        },
        select_by: if args.select_filtered {
            SelectBy::Filtered
        } else {
            SelectBy::Raw
        },
        priors: if args.trained_priors {
            PriorKind::Trained
        } else {
            PriorKind::Equal
        },
        stage_cap_grid: args.stage_caps,
        floor_grid: std::iter::once(None)
            .chain(args.floors.iter().map(|&c| Some(c)))
            .collect(),
        feature_sets: if args.features.is_empty() {
            FeatureSet::DEFAULT_SEARCH.to_vec()
        } else {
            args.features
        },
        patience: args.patience,
        selection: args.select,
        max_folds: args.folds,
        tare_grid: args.tare,
        calibrate: !args.no_calibrate,
        novelty_margin: (!args.no_novelty).then_some(args.novelty_margin),
        max_fit_samples: args.max_fit_samples,
        max_iter: args.max_iter,
        seed: args.seed,
        threads: args.threads,
        ..TrainConfig::default()
    };
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new(0);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} fitting {pos}/{len} mixtures planned so far [{elapsed_precise}] {wide_bar} eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    };
    let (model, report) = train_with_progress(&cfg, &train, val.as_deref(), &|p| {
        if bar.length() != Some(p.total as u64) {
            bar.set_length(p.total as u64);
        }
        bar.set_position(p.done as u64);
    })
    .context("training")?;
    bar.finish_and_clear();
    let mut model = model;
    let names = |v: &[PathBuf]| v.iter().map(|p| p.display().to_string()).collect();
    model.set_data_files(names(&train_files), names(&val_files));
    model
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(path) = &args.report {
        let text = serde_json::to_string_pretty(&report)?;
        contactd_recording::write_atomic(path, (text + "\n").as_bytes())?;
    }
    println!(
        "trained on {} runs ({}), phases {:?}",
        report.train_runs.len(),
        report.train_runs.join(", "),
        report.phases
    );
    let pct = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.2} %", 100.0 * v));
    let mut rows: Vec<_> = report
        .table
        .iter()
        .filter(|r| r.cv_csr_mean.is_some())
        .collect();
    rows.sort_by(|a, b| {
        b.cv_csr_mean
            .unwrap_or(0.0)
            .total_cmp(&a.cv_csr_mean.unwrap_or(0.0))
    });
    if !rows.is_empty() {
        println!(
            "best configurations by mean fold CSR ({} scored, {} folds):",
            report.table.len(),
            report.folds.len()
        );
        println!(
            "  {:<44} {:>6} {:>16} {:>7} {:>8}",
            "config", "tare", "CV CSR ± SE", "params", "fit s"
        );
        for r in rows.iter().take(8) {
            println!(
                "  {:<44} {:>6} {:>9} ± {:>4.2} {:>7} {:>8.2}",
                r.config.to_string(),
                format!("{} s", r.tare_s),
                pct(r.cv_csr_mean),
                100.0 * r.cv_csr_se.unwrap_or(0.0),
                r.n_params,
                r.fit_time_s
            );
        }
    }
    let failed = report.table.iter().filter(|r| r.error.is_some()).count();
    if failed > 0 {
        println!("{failed} configurations failed to fit (see the report)");
    }
    if let Some(b) = &report.best_by_mean
        && (b.config != report.selected || b.tare_s != report.selected_tare_s)
    {
        println!(
            "best mean fold CSR: {} (tare {} s) at {}; the {:?} rule picked a simpler one within one standard error",
            b.config,
            b.tare_s,
            pct(b.cv_csr_mean),
            "one-se"
        );
    }
    if let Some(c) = &report.confidence {
        println!(
            "calibration on the held-out folds: raw temperature {} (ECE {:.3} -> {:.3}), filtered ECE {:.3}; novelty threshold {} ({} of held-out samples below it)",
            c.raw_temperature,
            c.ece_raw_uncalibrated,
            c.ece_raw,
            c.ece_filtered,
            c.novelty_threshold
                .map_or("none".to_string(), |t| format!("{t:.2} nats")),
            c.novelty_false_alarm_cv
                .map_or("-".to_string(), |f| format!("{:.3} %", 100.0 * f)),
        );
    }
    println!(
        "selected {} with tare {} s: CV CSR {} raw, {} filtered (duration chains: cap {}, {} stages; leak {:e} {}, tempering {}, floor {})",
        report.selected,
        report.selected_tare_s,
        pct(report.selected_cv_csr),
        pct(report.selected_cv_csr_filtered),
        report.filter.stage_cap,
        report.filter.total_stages(),
        report.filter.leak,
        report.filter.leak_mode,
        report.filter.tempering,
        report.filter.floor_label()
    );
    for w in &report.warnings {
        println!("warning: {w}");
    }
    println!(
        "time: {:.1} s (CV search {:.1} s, final fit {:.1} s); model written to {}",
        report.time_total_s,
        report.time_cv_s,
        report.time_final_s,
        args.out.display()
    );
    Ok(())
}

fn parse_selection(s: &str) -> Result<Selection, String> {
    match s {
        "one-se" => Ok(Selection::OneSe),
        "best" => Ok(Selection::Best),
        _ => Err(format!("{s:?}: expected one-se or best")),
    }
}

/// Files and folders → the run files, in the order `load_runs` reads them.
fn expand(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let files = contactd_recording::run_files_in(p)
                .with_context(|| format!("listing {}", p.display()))?;
            anyhow::ensure!(!files.is_empty(), "{}: no .csv or .mcap runs", p.display());
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}
