//! `contactd fit`: one Gaussian mixture per phase of labelled runs, for a sweep of component
//! counts M, reporting per M and phase the mean log-likelihood per sample, EM iterations,
//! convergence and time. It is the command the scikit-learn comparison (`scripts/bench_fit.sh`)
//! runs.
//!
//! Input: labelled runs, CSV or MCAP, read by `contactd-recording` (so the same rules and error
//! messages as everywhere else); samples with a missing wrench value are skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use contactd_gmm::{CovarianceType, FitJob, GmmParams, fit_many};

/// Arguments of `contactd fit`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Labelled run(s), CSV (header `t,fx,fy,fz,tx,ty,tz,phase`) or MCAP; several are pooled.
    #[arg(long, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Component counts: `A..B` (inclusive), `A..=B`, a list `1,2,5`, or one number.
    #[arg(long, default_value = "1..20")]
    pub m: String,
    /// Covariance type: full, diag, spherical or tied.
    #[arg(long, default_value = "full")]
    pub covariance: String,
    /// Convergence threshold on the change of the mean log-likelihood per sample.
    #[arg(long, default_value_t = 1e-3)]
    pub tol: f64,
    /// EM iterations per restart.
    #[arg(long, default_value_t = 100)]
    pub max_iter: usize,
    /// Worker threads over the independent (M, phase) fits: 1 = single-threaded, 0 = all cores.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// RNG seed (restart r uses stream r).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Restarts per fit (best lower bound kept).
    #[arg(long, default_value_t = 1)]
    pub n_init: usize,
    /// Regularisation added to covariance diagonals.
    #[arg(long, default_value_t = 1e-6)]
    pub reg_covar: f64,
    /// Standardise each channel before EM (the model still scores raw input).
    #[arg(long)]
    pub standardize: bool,
}

/// Parses `1..20`, `1..=20`, `1,2,5` or `7`.
fn parse_m(s: &str) -> anyhow::Result<Vec<usize>> {
    let s = s.trim();
    let num = |t: &str| -> anyhow::Result<usize> {
        t.trim()
            .parse::<usize>()
            .with_context(|| format!("--m: {t:?} is not a positive integer (e.g. --m 1..20)"))
    };
    let ms: Vec<usize> = if let Some((a, b)) = s.split_once("..") {
        let b = b.strip_prefix('=').unwrap_or(b);
        let (a, b) = (num(a)?, num(b)?);
        if a > b {
            bail!("--m: empty range {s:?} (expected A..B with A <= B, inclusive)");
        }
        (a..=b).collect()
    } else {
        s.split(',').map(num).collect::<anyhow::Result<_>>()?
    };
    if ms.is_empty() || ms.contains(&0) {
        bail!("--m: {s:?} must list component counts >= 1 (e.g. 1..20)");
    }
    Ok(ms)
}

/// Samples grouped by phase label: label -> row-major `n x 6`.
type Phases = BTreeMap<u32, Vec<f64>>;

/// Adds the labelled samples of one run (CSV or MCAP, read and validated by
/// `contactd-recording`) to `phases`; samples with a missing (non-finite) wrench are skipped
/// and counted in the return value.
fn add_run(path: &Path, phases: &mut Phases) -> anyhow::Result<usize> {
    let run = contactd_recording::load_run(path)?;
    let Some(labels) = &run.phase else {
        bail!(
            "{}: the run has no phase labels (a `phase` column or /lwr/phase topic)",
            path.display()
        );
    };
    let mut skipped = 0;
    for (w, &label) in run.wrench.iter().zip(labels) {
        if w.iter().all(|v| v.is_finite()) {
            phases
                .entry(u32::from(label))
                .or_default()
                .extend_from_slice(w);
        } else {
            skipped += 1;
        }
    }
    Ok(skipped)
}

/// Runs the sweep.
pub fn run(args: Args) -> anyhow::Result<()> {
    let ms = parse_m(&args.m)?;
    let covariance: CovarianceType = args
        .covariance
        .parse()
        .with_context(|| format!("--covariance {:?}", args.covariance))?;
    let mut phases = Phases::new();
    let mut skipped = 0;
    for p in &args.input {
        skipped += add_run(p, &mut phases)?;
    }
    if phases.is_empty() {
        bail!("no labelled samples in the input");
    }
    if skipped > 0 {
        eprintln!("skipped {skipped} samples with a missing wrench value");
    }
    let params: Vec<GmmParams> = ms
        .iter()
        .map(|&m| {
            GmmParams::new(m)
                .covariance_type(covariance)
                .tol(args.tol)
                .max_iter(args.max_iter)
                .seed(args.seed)
                .n_init(args.n_init)
                .reg_covar(args.reg_covar)
                .standardize(args.standardize)
        })
        .collect();
    for p in &params {
        p.validate()?;
    }
    let mut jobs = Vec::new();
    for p in &params {
        for data in phases.values() {
            jobs.push(FitJob {
                data,
                dim: 6,
                params: p,
            });
        }
    }
    let start = contactd_daemon::clock::instant();
    let results = fit_many(&jobs, args.threads);
    // Scoring is part of the sweep (scikit-learn's side calls `score` too).
    let scored: Vec<anyhow::Result<(f64, usize, bool, f64)>> = results
        .into_iter()
        .zip(&jobs)
        .map(|(r, j)| {
            let r = r?;
            let t = contactd_daemon::clock::instant();
            let ll = r.model.mean_log_likelihood(j.data);
            Ok((
                ll,
                r.n_iter,
                r.converged,
                r.seconds + contactd_daemon::clock::since(t).as_secs_f64(),
            ))
        })
        .collect();
    let total_seconds = contactd_daemon::clock::since(start).as_secs_f64();

    let mut sweep = Vec::new();
    let n_phases = phases.len();
    println!(
        "{:>3} {:>6} {:>8} {:>12} {:>5} {:>5} {:>9}",
        "M", "phase", "samples", "mean_ll", "iter", "conv", "seconds"
    );
    for (mi, &m) in ms.iter().enumerate() {
        let mut entries = Vec::new();
        let mut seconds = 0.0;
        for (pi, (&label, data)) in phases.iter().enumerate() {
            let (ll, iters, conv, secs) = match &scored[mi * n_phases + pi] {
                Ok(v) => *v,
                Err(e) => bail!("fit M = {m}, phase {label}: {e}"),
            };
            seconds += secs;
            let samples = data.len() / 6;
            println!(
                "{m:>3} {label:>6} {samples:>8} {ll:>12.5} {iters:>5} {:>5} {secs:>9.5}",
                if conv { "yes" } else { "no" }
            );
            entries.push(serde_json::json!({
                "phase": label,
                "name": contactd_recording::DEFAULT_PHASE_NAMES.get(label as usize - 1).copied().unwrap_or(""),
                "samples": samples,
                "mean_log_likelihood": ll,
                "iterations": iters,
                "converged": conv,
                "seconds": secs,
            }));
        }
        sweep.push(serde_json::json!({"m": m, "seconds": seconds, "phases": entries}));
    }
    println!(
        "total: {total_seconds:.4} s for {} fits ({} phases x {} values of M), threads = {}",
        jobs.len(),
        n_phases,
        ms.len(),
        args.threads
    );
    let report = serde_json::json!({
        "total_seconds": total_seconds,
        "threads": args.threads,
        "covariance": args.covariance,
        "tol": args.tol,
        "max_iter": args.max_iter,
        "seed": args.seed,
        "n_init": args.n_init,
        "reg_covar": args.reg_covar,
        "standardize": args.standardize,
        "sweep": sweep,
    });
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        contactd_recording::write_atomic(path, (text + "\n").as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::disallowed_methods)] // test fixtures, not outputs
mod tests {
    use super::*;

    #[test]
    fn m_ranges() {
        assert_eq!(parse_m("1..3").unwrap(), vec![1, 2, 3]);
        assert_eq!(parse_m("2..=4").unwrap(), vec![2, 3, 4]);
        assert_eq!(parse_m("1,5").unwrap(), vec![1, 5]);
        assert_eq!(parse_m("7").unwrap(), vec![7]);
        assert!(parse_m("0..3").is_err());
        assert!(parse_m("5..2").is_err());
        assert!(parse_m("x").is_err());
    }

    #[test]
    fn runs_in_any_column_order_grouped_by_phase_with_errors_naming_the_place() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.csv");
        std::fs::write(
            &p,
            "# a comment\nphase,tz,ty,tx,fz,fy,fx,t\n1,6,5,4,3,2,1,0.0\n\n1,1,1,1,,1,1,0.1\n2,1,2,3,4,5,6,0.2\n",
        )
        .unwrap();
        let mut ph = Phases::new();
        assert_eq!(add_run(&p, &mut ph).unwrap(), 1, "the row with a gap");
        assert_eq!(ph[&1], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(ph[&2], vec![6.0, 5.0, 4.0, 3.0, 2.0, 1.0]);
        std::fs::write(&p, "t,fx,fy,fz,tx,ty,tz,phase\n0,1,2,3,x,5,6,1\n").unwrap();
        let e = format!("{:#}", add_run(&p, &mut Phases::new()).unwrap_err());
        assert!(e.contains("r.csv:2:") && e.contains("column tx"), "{e}");
        std::fs::write(&p, "t,fx,fy,fz,tx,ty,tz\n0,1,2,3,4,5,6\n").unwrap();
        let e = add_run(&p, &mut Phases::new()).unwrap_err().to_string();
        assert!(e.contains("no phase labels"), "{e}");
    }
}
