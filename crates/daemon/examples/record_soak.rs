//! Recorder soak (issue 21): the daemon's classifier and recorder threads, fed a simulated 1 kHz
//! session (shore30, seed 7, looped, with the emulator's truth label), for a given span of
//! controller time. Reports the recording's bytes per sample, the number of files and chunks,
//! and the process's resident memory once a minute of log time and at the end.
//!
//! Usage: `record_soak [--seconds S] [--realtime] [--no-label] [--config FILE] [--keep DIR]`
//! - `--seconds S`: controller time to record (default 60).
//! - `--realtime`: pace the samples at 1 kHz of wall time (the daemon's own pace; a 10-minute soak
//!   takes 10 minutes). Without it the samples go as fast as the classifier and recorder take
//!   them; every time the recorder sees (log times, stamps, flush and split deadlines) is the
//!   simulated 1 kHz clock either way, so files, chunks and index sizes are the same, only the
//!   wall time differs.
//! - `--config FILE`: a contactd.toml whose `[record]` section is used (`record.path` is replaced
//!   by a file in the output folder).
//! - `--keep DIR`: write into DIR and keep the files (default: a temporary folder, removed).
//!
//! Run: `cargo run --release -p contactd-daemon --example record_soak -- --seconds 600 --realtime`.
// Benchmarks drive real threads and real time; clippy.toml's rules are for the daemon's own code.
#![allow(clippy::disallowed_methods)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use anyhow::Context;
use contactd_classifier::{Model, OnlineClassifier};
use contactd_daemon::classify::ClassifyLoop;
use contactd_daemon::config::{Config, RawConfig};
use contactd_daemon::record::{self, RecordLoop};
use contactd_daemon::telemetry::Telemetry;
use contactd_daemon::{WrenchSample, rt};
use contactd_fri::wire::{FriQuality, FriState};

fn vm_rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).map(str::to_owned))
        })
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn mcap_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|e| e == "mcap" || e == "partial"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn total_bytes(files: &[PathBuf]) -> u64 {
    files
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum()
}

fn main() -> anyhow::Result<()> {
    let mut seconds = 60.0f64;
    let mut realtime = false;
    let mut label = true;
    let mut config: Option<PathBuf> = None;
    let mut keep: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => seconds = args.next().context("--seconds S")?.parse()?,
            "--realtime" => realtime = true,
            "--no-label" => label = false,
            "--config" => config = Some(args.next().context("--config FILE")?.into()),
            "--keep" => keep = Some(args.next().context("--keep DIR")?.into()),
            other => anyhow::bail!("unknown argument {other:?} (see the file's doc comment)"),
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model_path = root.join("config/models/shore30.json");
    let model_json = std::fs::read_to_string(&model_path)
        .with_context(|| format!("reading {}", model_path.display()))?;
    let model = Model::from_json(&model_json)?;
    let phases = model.phases().to_vec();

    let tmp = tempfile::tempdir()?;
    let dir = match &keep {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d.clone()
        }
        None => tmp.path().to_path_buf(),
    };
    let mut raw = match &config {
        Some(p) => RawConfig::load(p)?,
        None => RawConfig::default(),
    };
    raw.record.path = Some(dir.join("soak.mcap"));
    let cfg = Config::from_raw(raw)?;

    let run = contactd_sim::simulate(&contactd_sim::SimConfig {
        material: contactd_sim::Material::Shore30,
        seed: 7,
        rate_hz: 1000.0,
        duration_s: None,
    })?;
    let n_total = (seconds * 1000.0).round() as u64;

    let telemetry = Arc::new(Telemetry::new(rt::reject_names(), true, false));
    let (mut fri_tx, fri_rx) = rtrb::RingBuffer::<WrenchSample>::new(cfg.rt().ring_capacity);
    let (rec_tx, rec_rx) = rtrb::RingBuffer::new(cfg.rt().ring_capacity);
    let writer = record::create_recording(
        cfg.record().path.as_deref().context("record.path")?,
        &cfg,
        Some(&model_json),
        None,
        &phases,
    )?;
    let rec = RecordLoop::new(
        rec_rx,
        writer,
        phases.clone(),
        cfg.record(),
        Arc::clone(&telemetry),
    );
    let classify = ClassifyLoop::new(
        fri_rx,
        None,
        Some(rec_tx),
        Some(OnlineClassifier::new(&model)),
        Arc::clone(&telemetry),
    );
    let rec_thread = std::thread::spawn(move || rec.run());
    let cl_thread = std::thread::spawn(move || classify.run());

    println!(
        "record_soak: {seconds} s of 1 kHz controller time, {}, label {}, config {}",
        if realtime {
            "paced in real time"
        } else {
            "as fast as it goes"
        },
        if label { "on" } else { "off" },
        config
            .as_ref()
            .map_or_else(|| "defaults".to_owned(), |p| p.display().to_string())
    );
    println!("minute  samples  VmRSS_KiB  files  bytes_on_disk");
    let t0_real: u64 = 1_767_225_600_000_000_000; // 2026-01-01T00:00:00Z
    let wall0 = Instant::now();
    let mut rss_1min = None;
    let mut i = 0u64;
    while i < n_total {
        let k = (i as usize) % run.len();
        let mut wrench = [0f32; 6];
        for (d, s) in wrench.iter_mut().zip(run.wrench[k]) {
            *d = s as f32;
        }
        let s = WrenchSample {
            fri_seq: i as u16,
            fri_timestamp: (i as f64 * 1e-3) as f32,
            recv_realtime_ns: t0_real + i * 1_000_000 + 120_000,
            recv_mono_ns: i * 1_000_000,
            reply_mono_ns: i * 1_000_000 + 20_000,
            wrench,
            state: FriState::Cmd,
            quality: FriQuality::Perfect,
            truth_phase: if label {
                run.phase.as_ref().map_or(0, |p| i32::from(p[k]))
            } else {
                0
            },
            missing_before: 0,
            flags: 0,
        };
        match fri_tx.push(s) {
            Ok(()) => i += 1,
            // A full ring: the consumers are behind; give them the core.
            Err(_) => std::thread::sleep(Duration::from_micros(200)),
        }
        if i.is_multiple_of(1000) {
            cl_thread.thread().unpark();
            // Never run ahead of the recorder by more than half a ring: the classifier would
            // drop samples for it (counted), and a soak must record every one.
            let slack = cfg.rt().ring_capacity as u64 / 2;
            while i.saturating_sub(telemetry.pipe.recorded.load(Relaxed)) > slack {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        if realtime && i.is_multiple_of(10) {
            let due = Duration::from_micros(i * 1000);
            if let Some(wait) = due.checked_sub(wall0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        if i.is_multiple_of(60_000) {
            let rss = vm_rss_kib();
            if i == 60_000 {
                rss_1min = Some(rss);
            }
            let files = mcap_files(&dir);
            println!(
                "{:>6}  {:>7}  {:>9}  {:>5}  {:>13}",
                i / 60_000,
                i,
                rss,
                files.len(),
                total_bytes(&files)
            );
        }
    }
    drop(fri_tx);
    cl_thread.thread().unpark();
    let _ = cl_thread.join();
    let outcome = rec_thread
        .join()
        .map_err(|_| anyhow::anyhow!("recorder panicked"))?;
    let wall = wall0.elapsed().as_secs_f64();
    let rss_end = vm_rss_kib();
    let files = mcap_files(&dir);
    let bytes = total_bytes(&files);
    let snap = telemetry.snapshot();
    println!(
        "samples {n_total}, recorded {}, recorder ring drops {}, record errors {}, first error {:?}",
        outcome.samples, snap.rings.to_recorder_drops, snap.recorder.errors, outcome.first_error
    );
    println!(
        "files {}, bytes {bytes}, bytes per sample {:.1}, wall {wall:.1} s",
        files.len(),
        bytes as f64 / n_total.max(1) as f64
    );
    let mut chunks = 0usize;
    for f in &files {
        let (_, rep) = contactd_recording::mcap::read_mcap(f)?;
        chunks += rep.chunks_recovered;
        anyhow::ensure!(
            !rep.truncated,
            "{} reads back truncated: {rep:?}",
            f.display()
        );
    }
    println!("chunks {chunks}, every file reads back complete");
    match rss_1min {
        Some(r1) => println!(
            "VmRSS after 1 min {r1} KiB, at the end {rss_end} KiB, growth {:+} KiB",
            rss_end as i64 - r1 as i64
        ),
        None => println!("VmRSS at the end {rss_end} KiB"),
    }
    if keep.is_some() {
        for f in &files {
            println!("kept {}", f.display());
        }
    }
    Ok(())
}
