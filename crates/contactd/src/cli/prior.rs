//! `contactd prior`: behaviour priors after seed 2 (GMM/GMR from time since contact and the
//! material label to pose, twist and wrench).
//!
//! - `prior train --train PATH... | --sim SPEC | --sim-runs N --out prior.json`: pre-process,
//!   choose M by leave-one-run-out CV, fit, write the model (and `--report` JSON).
//! - `prior eval --model prior.json --test PATH... | --test-sim SPEC [--json out.json]`: the
//!   paper's table per material.
//! - `prior plot --model prior.json --test PATH... | --test-sim SPEC -o fig.png`: generated vs
//!   recorded trajectories and wrench per material (Figs. 6–9) and ΔL per EM iteration (Fig. 10).
//!
//! SPEC is `material:seeds[,material:seeds...]` with seeds `a..b` (exclusive), `a..=b` or `a`,
//! e.g. `shore30:0..5,shore6:0..5`; the runs come from `contactd-sim` and carry a pose.

use std::path::PathBuf;

use anyhow::{Context, bail};
use contactd_prior::{
    PipelineConfig, PriorModel, TimeBase, TrainConfig, evaluate_demos, predict_demo,
    preprocess_run, train,
};
use contactd_recording::{Run, load_runs};
use contactd_sim::{Material, SimConfig, simulate};

/// Arguments of `contactd prior`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

/// The `prior` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Train a prior and write the model.
    Train(TrainArgs),
    /// Evaluate a prior on test runs (the paper's RMSE table).
    Eval(EvalArgs),
    /// Plot generated vs recorded trajectories and wrench, and the EM convergence.
    Plot(PlotArgs),
}

/// Where runs come from (files and/or the simulator).
#[derive(Debug, clap::Args)]
pub struct Source {
    /// Simulated runs with pose: `shore30:0..5,shore6:0..5`.
    #[arg(long)]
    pub sim: Option<String>,
    /// Shorthand for `--sim shore30:0..N,shore6:0..N`.
    #[arg(long)]
    pub sim_runs: Option<u64>,
    /// Output rate of simulated runs (Hz).
    #[arg(long, default_value_t = 100.0)]
    pub sim_rate: f64,
}

/// Arguments of `contactd prior train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Training runs (CSV/MCAP files or folders); runs with a pose give pose and twist outputs.
    #[arg(long, num_args = 1..)]
    pub train: Vec<PathBuf>,
    #[command(flatten)]
    pub source: Source,
    /// Where to write the model (JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// Where to write the training report (JSON: CV curve, runs).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Candidate component counts for the cross-validation.
    #[arg(long, value_delimiter = ',', default_value = "2,4,6,8,10,12")]
    pub m: Vec<usize>,
    /// Time input: `since-contact` (s) or `normalised` (phase time in [0, 1]).
    #[arg(long, default_value = "since-contact")]
    pub time_base: String,
    /// Keep every N-th sample for fitting.
    #[arg(long, default_value_t = 5)]
    pub decimate: usize,
    /// EMA span of the wrench filter.
    #[arg(long, default_value_t = 10.0)]
    pub ema_span: f64,
    /// Contact threshold on the force magnitude (N).
    #[arg(long, default_value_t = 1.0)]
    pub threshold: f64,
    /// Wrench axes of the contact magnitude (0..6, seed 2 uses 0,2).
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub axes: Vec<usize>,
    /// Outlier filter k (residuals beyond k σ are replaced); 0 = off.
    #[arg(long, default_value_t = 4.0)]
    pub outlier_k: f64,
    /// Ignore the pose even when the runs have one (wrench-only prior).
    #[arg(long)]
    pub no_pose: bool,
    /// EM tolerance (change of mean log-likelihood).
    #[arg(long, default_value_t = 1e-5)]
    pub tol: f64,
    /// EM iteration cap.
    #[arg(long, default_value_t = 300)]
    pub max_iter: usize,
    /// reg_covar (standardised units).
    #[arg(long, default_value_t = 1e-4)]
    pub reg_covar: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads for the CV fits (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// Arguments of `contactd prior eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The model.
    #[arg(long)]
    pub model: PathBuf,
    /// Test runs (CSV/MCAP files or folders).
    #[arg(long, num_args = 1..)]
    pub test: Vec<PathBuf>,
    /// Simulated test runs: `shore30:100..103,shore6:100..103`.
    #[arg(long)]
    pub test_sim: Option<String>,
    /// Output rate of simulated runs (Hz).
    #[arg(long, default_value_t = 100.0)]
    pub sim_rate: f64,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Arguments of `contactd prior plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// The model.
    #[arg(long)]
    pub model: PathBuf,
    /// Test runs to compare with (CSV/MCAP files or folders).
    #[arg(long, num_args = 1..)]
    pub test: Vec<PathBuf>,
    /// Simulated test runs: `shore30:100..102,shore6:100..102`.
    #[arg(long)]
    pub test_sim: Option<String>,
    /// Output rate of simulated runs (Hz).
    #[arg(long, default_value_t = 100.0)]
    pub sim_rate: f64,
    /// Output image (`.png` or `.svg`).
    #[arg(short, long)]
    pub out: PathBuf,
}

/// Runs `contactd prior`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Train(a) => run_train(a),
        Command::Eval(a) => run_eval(a),
        Command::Plot(a) => run_plot(a),
    }
}

/// Parses `material:seeds[,material:seeds...]`.
pub fn parse_sim_spec(spec: &str) -> anyhow::Result<Vec<(Material, u64)>> {
    let mut out = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (mat, seeds) = part
            .split_once(':')
            .with_context(|| format!("sim spec {part:?}: expected material:seeds"))?;
        let material: Material = mat
            .parse()
            .with_context(|| format!("sim spec {part:?}: material"))?;
        let num = |s: &str| -> anyhow::Result<u64> {
            s.trim()
                .parse()
                .with_context(|| format!("sim spec {part:?}: seed {s:?} is not a number"))
        };
        let (a, b) = if let Some((a, b)) = seeds.split_once("..=") {
            (num(a)?, num(b)?.saturating_add(1))
        } else if let Some((a, b)) = seeds.split_once("..") {
            (num(a)?, num(b)?)
        } else {
            let a = num(seeds)?;
            (a, a + 1)
        };
        if a >= b || b - a > 10_000 {
            bail!("sim spec {part:?}: seed range is empty or longer than 10000");
        }
        out.extend((a..b).map(|s| (material, s)));
    }
    if out.is_empty() {
        bail!("sim spec {spec:?} names no runs");
    }
    Ok(out)
}

/// Simulates the runs of a spec (in parallel; deterministic per seed).
pub fn sim_runs(spec: &[(Material, u64)], rate_hz: f64) -> anyhow::Result<Vec<Run>> {
    use rayon::prelude::*;
    spec.par_iter()
        .map(|&(material, seed)| {
            let cfg = SimConfig {
                material,
                seed,
                rate_hz,
                duration_s: None,
            };
            simulate(&cfg).with_context(|| format!("simulating {material} seed {seed}"))
        })
        .collect()
}

fn gather(paths: &[PathBuf], spec: Option<String>, rate: f64) -> anyhow::Result<Vec<Run>> {
    let mut runs = if paths.is_empty() {
        Vec::new()
    } else {
        load_runs(paths).context("loading runs")?
    };
    if let Some(s) = spec {
        runs.extend(sim_runs(&parse_sim_spec(&s)?, rate)?);
    }
    if runs.is_empty() {
        bail!("no runs: give files/folders or a simulator spec");
    }
    Ok(runs)
}

fn run_train(a: TrainArgs) -> anyhow::Result<()> {
    let spec = match (a.source.sim.clone(), a.source.sim_runs) {
        (Some(s), None) => Some(s),
        (None, Some(n)) => Some(format!("shore30:0..{n},shore6:0..{n}")),
        (Some(s), Some(n)) => Some(format!("{s},shore30:0..{n},shore6:0..{n}")),
        (None, None) => None,
    };
    let runs = gather(&a.train, spec, a.source.sim_rate)?;
    let time_base = match a.time_base.as_str() {
        "since-contact" | "since_contact" => TimeBase::SinceContact,
        "normalised" | "normalized" => TimeBase::Normalised,
        other => bail!("--time-base {other:?}: expected since-contact or normalised"),
    };
    let cfg = TrainConfig {
        candidates: a.m.clone(),
        time_base,
        decimate: a.decimate,
        reg_covar: a.reg_covar,
        tol: a.tol,
        max_iter: a.max_iter,
        n_init: 1,
        seed: a.seed,
        threads: a.threads,
        use_pose: !a.no_pose,
        pipeline: PipelineConfig {
            contact_threshold_n: a.threshold,
            contact_axes: a.axes.clone(),
            outlier_k: (a.outlier_k > 0.0).then_some(a.outlier_k),
            ema_span: a.ema_span,
        },
    };
    let started = contactd_daemon::clock::instant();
    let (model, report) = train(&runs, &cfg).context("training the prior")?;
    println!(
        "trained on {} runs ({}), outputs: {}",
        report.runs.len(),
        model.materials().join(", "),
        if report.pose {
            "pose, twist, wrench"
        } else {
            "wrench only (the runs have no pose)"
        }
    );
    for r in &report.runs {
        println!(
            "  {:<24} {:<8} {:>6} contact samples {:>7.2} s  filled {:>4}  outliers {:>4}",
            r.name, r.material, r.samples, r.duration_s, r.filled, r.outliers
        );
    }
    if !report.skipped_folds.is_empty() {
        println!(
            "  CV skipped folds (only run of their material): {:?}",
            report.skipped_folds
        );
    }
    if !report.cv.is_empty() {
        println!("leave-one-run-out CV (RMSE over all outputs, standardised units):");
        for p in &report.cv {
            match (p.rmse, &p.error) {
                (Some(r), _) => println!(
                    "  M = {:>3}  RMSE {:.4}  ({} folds)",
                    p.n_components, r, p.folds
                ),
                (None, Some(e)) => println!("  M = {:>3}  failed: {e}", p.n_components),
                (None, None) => println!("  M = {:>3}  no folds", p.n_components),
            }
        }
    }
    let log = model.log();
    println!(
        "final fit: M = {}, {} rows, {} EM iterations, converged {}, lower bound {:.4}",
        model.n_components(),
        log.n_samples,
        log.n_iter,
        log.converged,
        log.lower_bound_history.last().copied().unwrap_or(f64::NAN)
    );
    println!("EM log-likelihood per iteration (ΔL):");
    let h = &log.lower_bound_history;
    for (i, lb) in h.iter().enumerate() {
        let d = if i == 0 { f64::NAN } else { lb - h[i - 1] };
        if i < 5 || i + 3 >= h.len() || i % 10 == 0 {
            println!("  {:>4}  L {:>10.5}  ΔL {:>11.3e}", i + 1, lb, d);
        }
    }
    model
        .save(&a.out)
        .with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(p) = &a.report {
        contactd_recording::write_atomic(p, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    println!(
        "wrote {} in {:.1} s",
        a.out.display(),
        contactd_daemon::clock::since(started).as_secs_f64()
    );
    Ok(())
}

fn load_model(path: &std::path::Path) -> anyhow::Result<PriorModel> {
    PriorModel::load(path).with_context(|| format!("loading {}", path.display()))
}

fn run_eval(a: EvalArgs) -> anyhow::Result<()> {
    let model = load_model(&a.model)?;
    let runs = gather(&a.test, a.test_sim, a.sim_rate)?;
    let demos = runs
        .iter()
        .map(|r| preprocess_run(r, model.pipeline()))
        .collect::<Result<Vec<_>, _>>()
        .context("pre-processing the test runs")?;
    let report = evaluate_demos(&model, &demos).context("evaluating")?;
    println!(
        "prior {} (M = {}), {} test runs",
        a.model.display(),
        model.n_components(),
        runs.len()
    );
    print!("{}", report.table());
    if let Some(p) = &a.json {
        contactd_recording::write_atomic(p, serde_json::to_string_pretty(&report)?.as_bytes())?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn run_plot(a: PlotArgs) -> anyhow::Result<()> {
    let model = load_model(&a.model)?;
    let runs = gather(&a.test, a.test_sim, a.sim_rate)?;
    let mut demos = Vec::new();
    let mut preds = Vec::new();
    for r in &runs {
        let d = preprocess_run(r, model.pipeline())
            .with_context(|| format!("pre-processing {}", r.meta.name))?;
        preds.push(predict_demo(&model, &d).with_context(|| format!("predicting {}", d.name))?);
        demos.push(d);
    }
    crate::plot::prior::plot_prior(&model, &demos, &preds, &a.out)?;
    println!("wrote {}", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_spec_parses_ranges() {
        let s = parse_sim_spec("shore30:0..2, shore6:5..=6,shore30:9").unwrap();
        assert_eq!(
            s,
            vec![
                (Material::Shore30, 0),
                (Material::Shore30, 1),
                (Material::Shore6, 5),
                (Material::Shore6, 6),
                (Material::Shore30, 9)
            ]
        );
        assert!(parse_sim_spec("shore30").is_err());
        assert!(parse_sim_spec("wood:0..2").is_err());
        assert!(parse_sim_spec("shore30:3..3").is_err());
        assert!(parse_sim_spec("").is_err());
    }
}
