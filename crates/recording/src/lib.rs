//! Recorded peg-in-hole runs: the [`Run`] type, its MCAP and CSV I/O, and the pre-processing
//! steps of seed 2 (plus a sensor tare).
//!
//! Contracts:
//! - A [`Run`] is a sequence of samples: strictly increasing finite times `t` (s), a wrench
//!   `[fx fy fz tx ty tz]` (N, N m) per sample, and optionally a phase label `1..=N`
//!   (`N = meta.phase_names.len()`), a 3x4 row-major pose (m) and 7 joint positions (rad).
//!   Wrench values may be non-finite (a missing sample); [`preprocess::fill_forward_backward`]
//!   repairs them. [`Run::validate`] checks all of this.
//! - Writers never leave a half-written or clobbered file behind: CSV goes to a temporary file in
//!   the target folder and is renamed; MCAP goes to `<path>.partial` and is renamed by
//!   [`mcap::SessionWriter::finish`].
//! - Readers never panic on any input; errors name the file and, for CSV, the line and column.
//! - CSV → MCAP → CSV keeps every wrench value bit for bit, and every time that lies on the
//!   nanosecond grid (any decimal time with at most 9 fractional digits, as every CSV has).
//! - `load_runs` is deterministic: folders are expanded to their `.csv`/`.mcap` files in sorted
//!   order.

pub mod csv;
mod error;
mod files;
pub mod mcap;
pub mod preprocess;
mod run;

use std::path::{Path, PathBuf};

pub use error::{CsvProblem, RecordingError};
pub use files::write_atomic;
pub use run::{DEFAULT_PHASE_NAMES, RESERVED_META_KEYS, Run, RunMeta};

/// Loads one run, choosing the format by extension (`.csv` or `.mcap`). A truncated MCAP file is
/// accepted with every complete chunk (see [`mcap::read_mcap`] for the report).
pub fn load_run(path: &Path) -> Result<Run, RecordingError> {
    match extension(path).as_deref() {
        Some("csv") => csv::read_csv(path),
        Some("mcap") => mcap::read_mcap(path).map(|(run, _)| run),
        _ => Err(RecordingError::Extension {
            path: path.to_path_buf(),
        }),
    }
}

/// Loads runs from files and folders; a folder contributes its `.csv` and `.mcap` files (not
/// recursively) in sorted order, and must hold at least one.
pub fn load_runs(paths: &[PathBuf]) -> Result<Vec<Run>, RecordingError> {
    let mut runs = Vec::new();
    for path in paths {
        if path.is_dir() {
            let files = run_files_in(path)?;
            if files.is_empty() {
                return Err(RecordingError::NoRuns { path: path.clone() });
            }
            for f in files {
                runs.push(load_run(&f)?);
            }
        } else {
            runs.push(load_run(path)?);
        }
    }
    Ok(runs)
}

/// The `.csv` and `.mcap` files directly inside `dir`, sorted.
pub fn run_files_in(dir: &Path) -> Result<Vec<PathBuf>, RecordingError> {
    let rd = std::fs::read_dir(dir).map_err(|e| RecordingError::io(dir, "read folder", e))?;
    let mut files = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| RecordingError::io(dir, "read folder", e))?;
        let p = entry.path();
        if p.is_file() && matches!(extension(&p).as_deref(), Some("csv" | "mcap")) {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

/// Saves a run, choosing the format by extension; validates first and never leaves a partial
/// file at `path`.
pub fn save_run(run: &Run, path: &Path) -> Result<(), RecordingError> {
    match extension(path).as_deref() {
        Some("csv") => csv::write_csv(run, path),
        Some("mcap") => mcap::write_mcap(run, path),
        _ => Err(RecordingError::Extension {
            path: path.to_path_buf(),
        }),
    }
}

fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    pub(crate) fn sample_run(n: usize) -> Run {
        Run {
            meta: RunMeta {
                name: "sample".into(),
                material: Some("shore30".into()),
                rate_hz: Some(100.0),
                source: "unit test".into(),
                robot: None,
                phase_names: DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect(),
                extra: BTreeMap::from([("mu".into(), "0.65".into())]),
            },
            t: (0..n).map(|i| i as f64 / 100.0).collect(),
            wrench: (0..n)
                .map(|i| {
                    let x = i as f64;
                    [
                        x.sin(),
                        0.1 * x,
                        -x / 3.0,
                        1e-7 * x,
                        (x * 0.37).cos(),
                        1.0 / (x + 3.0),
                    ]
                })
                .collect(),
            phase: Some((0..n).map(|i| (i * 5 / n.max(1)) as u8 + 1).collect()),
            pose: None,
            joints: None,
        }
    }

    #[test]
    fn validate_catches_each_invariant() {
        let ok = sample_run(20);
        ok.validate().unwrap();
        let mut r = ok.clone();
        r.t[5] = r.t[4];
        assert!(r.validate().unwrap_err().to_string().contains("t[5]"));
        let mut r = ok.clone();
        r.wrench.pop();
        assert!(
            r.validate()
                .unwrap_err()
                .to_string()
                .contains("wrench has 19")
        );
        let mut r = ok.clone();
        r.phase.as_mut().unwrap()[3] = 6;
        assert!(
            r.validate()
                .unwrap_err()
                .to_string()
                .contains("phase[3] = 6")
        );
        let mut r = ok.clone();
        r.meta.extra.insert("name".into(), "x".into());
        assert!(r.validate().unwrap_err().to_string().contains("reserved"));
        let mut r = ok.clone();
        r.t[0] = f64::NAN;
        assert!(r.validate().is_err());
        // Non-finite wrench values are allowed: they mark missing samples.
        let mut r = ok;
        r.wrench[2][1] = f64::NAN;
        r.validate().unwrap();
    }

    #[test]
    fn flat_meta_round_trips() {
        let meta = sample_run(1).meta;
        let back = RunMeta::from_flat(&meta.to_flat()).unwrap();
        assert_eq!(back, meta);
    }

    #[test]
    fn merge_json_flattens_nested_objects() {
        let mut meta = RunMeta::default();
        let v: serde_json::Value = serde_json::from_str(
            r#"{"mu":0.5,"material":"shore6","events_s":{"slide":22.1},"hole":[1,2],"name":"x"}"#,
        )
        .unwrap();
        meta.merge_json(&v).unwrap();
        assert_eq!(meta.material.as_deref(), Some("shore6"));
        assert_eq!(meta.extra["mu"], "0.5");
        assert_eq!(meta.extra["events_s.slide"], "22.1");
        assert_eq!(meta.extra["hole"], "[1,2]");
        assert_eq!(meta.extra["param.name"], "x");
        assert!(meta.merge_json(&serde_json::json!([1])).is_err());
    }

    #[test]
    fn unknown_extension_is_an_error() {
        let e = load_run(Path::new("/nonexistent/run.txt")).unwrap_err();
        assert!(matches!(e, RecordingError::Extension { .. }));
        let e = save_run(&sample_run(3), Path::new("/nonexistent/run.bin")).unwrap_err();
        assert!(matches!(e, RecordingError::Extension { .. }));
    }

    #[test]
    fn load_runs_expands_folders_sorted_and_rejects_empty_ones() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = sample_run(10);
        a.meta.name = "a".into();
        let mut b = sample_run(12);
        b.meta.name = "b".into();
        save_run(&b, &dir.path().join("b.mcap")).unwrap();
        save_run(&a, &dir.path().join("a.csv")).unwrap();
        std::fs::write(dir.path().join("notes.txt"), "ignored").unwrap();
        let runs = load_runs(&[dir.path().to_path_buf()]).unwrap();
        assert_eq!(runs.len(), 2);
        assert_eq!(runs[0].len(), 10);
        assert_eq!(runs[1].meta.name, "b");
        let empty = tempfile::tempdir().unwrap();
        assert!(matches!(
            load_runs(&[empty.path().to_path_buf()]),
            Err(RecordingError::NoRuns { .. })
        ));
    }
}
