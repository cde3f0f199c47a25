//! `contactd train`: fit one mixture per phase, choosing the configuration (feature set, M,
//! covariance, `reg_covar`) and the filter by leave-one-run-out cross-validation over the training runs
//! (or on `--val` runs), and write the model (and optionally the full report).

use anyhow::Context;
use contactd_classifier::train::{Search, SelectBy, TrainConfig, train_with_progress};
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
    /// Feature sets cross-validation chooses from: `wrench` (the paper's 6-D wrench) and
    /// `axis-invariant` (its six invariants under rotation about the tool z axis) and
    /// `no-twist` (those invariants with the twist torque tz, noise and drift on a round
    /// peg, replaced by |f|); default all. With --m, at most one (default wrench).
    #[arg(long, value_delimiter = ',')]
    pub features: Vec<FeatureSet>,
    /// Search the whole M × covariance × reg grid instead of the staged search.
    #[arg(long)]
    pub grid: bool,
    /// Staged search: how many of the best M values of each feature set to refine over
    /// covariance × reg.
    #[arg(long, default_value_t = 3)]
    pub refine: usize,
    /// Select the mixture configuration by the filtered CV CSR instead of the raw one.
    #[arg(long)]
    pub select_filtered: bool,
    /// Duration-chain stage caps the filter search tries (1 = geometric durations, the
    /// cheapest filter; each stage costs a few nanoseconds per sample).
    #[arg(long, value_delimiter = ',', default_value = "1,16,64,256,1024")]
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
    /// Tare window in s (0 = off; the bundled runs are already tared).
    #[arg(long, default_value_t = 0.0)]
    pub tare: f64,
    /// At most this many samples per phase and fit (0 = all).
    #[arg(long, default_value_t = 0)]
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
            FeatureSet::ALL.to_vec()
        } else {
            args.features
        },
        tare_s: args.tare,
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
                "{spinner} fitting {pos}/{len} mixtures [{elapsed_precise}] {wide_bar} eta {eta}",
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
    let mut rows: Vec<_> = report.table.iter().filter(|r| r.cv_csr.is_some()).collect();
    rows.sort_by(|a, b| {
        b.cv_csr
            .partial_cmp(&a.cv_csr)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    if !rows.is_empty() {
        println!(
            "best configurations by CV CSR ({} scored):",
            report.table.len()
        );
        println!(
            "  {:<36} {:>10} {:>12} {:>9}",
            "config", "CV CSR", "CV filtered", "fit s"
        );
        for r in rows.iter().take(8) {
            println!(
                "  {:<36} {:>10} {:>12} {:>9.2}",
                r.config.to_string(),
                pct(r.cv_csr),
                pct(r.cv_csr_filtered),
                r.fit_time_s
            );
        }
    }
    let failed = report.table.iter().filter(|r| r.error.is_some()).count();
    if failed > 0 {
        println!("{failed} configurations failed to fit (see the report)");
    }
    println!(
        "selected {}: CV CSR {} raw, {} filtered (duration chains: cap {}, {} stages; leak {:e} {}, tempering {}, floor {})",
        report.selected,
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
