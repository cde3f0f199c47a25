//! `contactd import`: a CSV run (plus its parameter JSON) into MCAP.

use std::path::PathBuf;

use anyhow::Context as _;
use contactd_recording::csv::{CsvOptions, read_csv_with};
use contactd_recording::mcap::{Attachment, WriterOptions, write_mcap_with};

/// Convert a CSV run (`t,fx,fy,fz,tx,ty,tz[,phase]`) into an MCAP recording.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The CSV file.
    pub input: PathBuf,
    /// A JSON object of run parameters: flattened into the metadata and attached as a file.
    #[arg(long)]
    pub meta: Option<PathBuf>,
    /// Peg material (overrides a `material` field in `--meta`).
    #[arg(long)]
    pub material: Option<String>,
    /// Sample rate in Hz (default: estimated from the median time step).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Run name (default: the file stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Provenance text for the metadata (default: the CSV path).
    #[arg(long)]
    pub source: Option<String>,
    /// Robot name for the metadata.
    #[arg(long)]
    pub robot: Option<String>,
    /// Extra metadata entries `KEY=VALUE` (repeatable), e.g. provenance.
    #[arg(long = "extra", value_name = "KEY=VALUE")]
    pub extra: Vec<String>,
    /// `header.frame_id` of the wrench messages.
    #[arg(long, default_value = "lwr_flange")]
    pub frame_id: String,
    /// Receive-time epoch in Unix ns: `log_time = start + t` (default 0).
    #[arg(long, default_value_t = 0)]
    pub start_time_ns: u64,
    /// The MCAP file to write (written as `<out>.partial`, renamed when complete).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Reads, annotates and writes the run; prints one summary line.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut attachments = Vec::new();
    let mut params = None;
    if let Some(meta_path) = &args.meta {
        let bytes = std::fs::read(meta_path)
            .with_context(|| format!("reading run parameters {}", meta_path.display()))?;
        let json: serde_json::Value = serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not JSON", meta_path.display()))?;
        attachments.push(Attachment {
            name: meta_path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "params.json".into()),
            media_type: "application/json".into(),
            data: bytes,
        });
        params = Some(json);
    }
    let mut opts = CsvOptions::default();
    if let Some(names) = params
        .as_ref()
        .and_then(|p| p.get("phase_names"))
        .and_then(|v| serde_json::from_value::<Vec<String>>(v.clone()).ok())
    {
        opts.phase_names = names;
    }
    let mut run = read_csv_with(&args.input, &opts)?;
    if let (Some(json), Some(meta_path)) = (&params, &args.meta) {
        run.meta
            .merge_json(json)
            .map_err(|e| anyhow::anyhow!("{}: {e}", meta_path.display()))?;
    }
    if let Some(m) = args.material {
        run.meta.material = Some(m);
    }
    if let Some(n) = args.name {
        run.meta.name = n;
    }
    if let Some(s) = args.source {
        run.meta.source = s;
    }
    if let Some(r) = args.robot {
        run.meta.robot = Some(r);
    }
    for kv in &args.extra {
        let (k, v) = kv
            .split_once('=')
            .with_context(|| format!("--extra {kv:?}: expected KEY=VALUE"))?;
        run.meta.extra.insert(k.to_string(), v.to_string());
    }
    run.meta.rate_hz = args.rate_hz.or_else(|| estimate_rate(&run.t));
    if run.phase.is_none() {
        run.meta.phase_names.clear();
    }
    let wopts = WriterOptions {
        wrench_frame_id: args.frame_id,
        ..WriterOptions::default()
    };
    write_mcap_with(&run, &args.output, &wopts, args.start_time_ns, &attachments)?;
    println!(
        "{} -> {}: {} samples{}, {} attachment(s)",
        args.input.display(),
        args.output.display(),
        run.len(),
        if run.phase.is_some() {
            ", labelled"
        } else {
            ""
        },
        attachments.len()
    );
    Ok(())
}

/// `1 / median(dt)`, rounded to 0.001 Hz (CSV times are rounded, so the raw value is noisy).
fn estimate_rate(t: &[f64]) -> Option<f64> {
    let mut dts: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if dts.is_empty() {
        return None;
    }
    dts.sort_by(f64::total_cmp);
    let dt = dts[dts.len() / 2];
    (dt > 0.0).then(|| (1000.0 / dt).round() / 1000.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_estimate_uses_the_median_step() {
        assert_eq!(estimate_rate(&[0.0, 0.01, 0.02, 0.5, 0.51]), Some(100.0));
        assert_eq!(estimate_rate(&[1.0]), None);
    }
}
