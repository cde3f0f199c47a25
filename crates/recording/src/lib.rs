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
pub mod mcap;
pub mod preprocess;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use error::{CsvProblem, RecordingError};

/// The phase names of the peg-in-hole task; label `i + 1` is `DEFAULT_PHASE_NAMES[i]`.
pub const DEFAULT_PHASE_NAMES: [&str; 5] =
    ["approach", "contact", "sliding", "chamfer", "insertion"];

/// Keys of the MCAP "run" metadata record that hold [`RunMeta`]'s own fields; `extra` may not use
/// them (they would collide when flattened).
pub const RESERVED_META_KEYS: [&str; 6] = [
    "name",
    "material",
    "rate_hz",
    "source",
    "robot",
    "phase_names",
];

/// Descriptive data of a run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunMeta {
    /// A short name, usually the file stem.
    pub name: String,
    /// Peg material, e.g. `shore30`.
    pub material: Option<String>,
    /// Nominal sample rate.
    pub rate_hz: Option<f64>,
    /// Where the data came from.
    pub source: String,
    /// The robot, e.g. `kuka-lwr4+`.
    pub robot: Option<String>,
    /// Phase names; index `i` is label `i + 1`.
    pub phase_names: Vec<String>,
    /// Anything else (run parameters, provenance), flattened to strings.
    pub extra: BTreeMap<String, String>,
}

/// One recorded run: per-sample arrays of equal length.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Run {
    /// Metadata.
    pub meta: RunMeta,
    /// Sample times in s, strictly increasing.
    pub t: Vec<f64>,
    /// `fx fy fz tx ty tz` in N / N m.
    pub wrench: Vec<[f64; 6]>,
    /// Phase labels `1..=meta.phase_names.len()`.
    pub phase: Option<Vec<u8>>,
    /// 3x4 row-major frame (rotation | translation in m).
    pub pose: Option<Vec<[f64; 12]>>,
    /// Joint positions in rad.
    pub joints: Option<Vec<[f64; 7]>>,
}

impl Run {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when the run has no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Checks the invariants listed in the crate doc; the error names the field, index and value.
    pub fn validate(&self) -> Result<(), RecordingError> {
        let bad = |problem: String| RecordingError::Invalid {
            name: self.meta.name.clone(),
            problem,
        };
        let n = self.t.len();
        if self.wrench.len() != n {
            return Err(bad(format!(
                "wrench has {} samples, t has {n}",
                self.wrench.len()
            )));
        }
        for (i, &t) in self.t.iter().enumerate() {
            if !t.is_finite() {
                return Err(bad(format!("t[{i}] = {t} is not finite")));
            }
            if i > 0 && t <= self.t[i - 1] {
                return Err(bad(format!(
                    "t[{i}] = {t} is not after t[{}] = {}",
                    i - 1,
                    self.t[i - 1]
                )));
            }
        }
        if let Some(phase) = &self.phase {
            if phase.len() != n {
                return Err(bad(format!("phase has {} samples, t has {n}", phase.len())));
            }
            let max = self.meta.phase_names.len();
            if let Some((i, &p)) = phase
                .iter()
                .enumerate()
                .find(|&(_, &p)| p == 0 || usize::from(p) > max)
            {
                return Err(bad(format!(
                    "phase[{i}] = {p} is outside 1..={max} (meta.phase_names has {max} names)"
                )));
            }
        }
        if let Some(pose) = &self.pose {
            if pose.len() != n {
                return Err(bad(format!("pose has {} samples, t has {n}", pose.len())));
            }
            if let Some(i) = pose.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
                return Err(bad(format!("pose[{i}] has a non-finite value")));
            }
        }
        if let Some(joints) = &self.joints {
            if joints.len() != n {
                return Err(bad(format!(
                    "joints has {} samples, t has {n}",
                    joints.len()
                )));
            }
            if let Some(i) = joints.iter().position(|q| q.iter().any(|v| !v.is_finite())) {
                return Err(bad(format!("joints[{i}] has a non-finite value")));
            }
        }
        if let Some(rate) = self.meta.rate_hz
            && !(rate.is_finite() && rate > 0.0)
        {
            return Err(bad(format!(
                "meta.rate_hz = {rate} is not a positive number"
            )));
        }
        if let Some(k) = RESERVED_META_KEYS
            .iter()
            .find(|k| self.meta.extra.contains_key(**k))
        {
            return Err(bad(format!(
                "meta.extra uses the reserved key {k:?} (one of {RESERVED_META_KEYS:?})"
            )));
        }
        Ok(())
    }

    /// The phase name of label `label` (1-based), if known.
    pub fn phase_name(&self, label: u8) -> Option<&str> {
        let i = usize::from(label).checked_sub(1)?;
        self.meta.phase_names.get(i).map(String::as_str)
    }
}

impl RunMeta {
    /// The metadata as flat key/value strings (the MCAP "run" record): own fields under
    /// [`RESERVED_META_KEYS`] (absent options are left out), `phase_names` as a JSON array, then
    /// `extra` as is.
    pub fn to_flat(&self) -> BTreeMap<String, String> {
        let mut kv = self.extra.clone();
        kv.insert("name".into(), self.name.clone());
        kv.insert("source".into(), self.source.clone());
        if let Some(m) = &self.material {
            kv.insert("material".into(), m.clone());
        }
        if let Some(r) = self.rate_hz {
            kv.insert("rate_hz".into(), format!("{r}"));
        }
        if let Some(r) = &self.robot {
            kv.insert("robot".into(), r.clone());
        }
        kv.insert(
            "phase_names".into(),
            serde_json::to_string(&self.phase_names).unwrap_or_else(|_| "[]".into()),
        );
        kv
    }

    /// Inverse of [`RunMeta::to_flat`]; unknown keys go to `extra`.
    pub fn from_flat(kv: &BTreeMap<String, String>) -> Result<RunMeta, String> {
        let mut meta = RunMeta::default();
        for (k, v) in kv {
            match k.as_str() {
                "name" => meta.name = v.clone(),
                "source" => meta.source = v.clone(),
                "material" => meta.material = Some(v.clone()),
                "robot" => meta.robot = Some(v.clone()),
                "rate_hz" => {
                    meta.rate_hz = Some(
                        v.parse::<f64>()
                            .map_err(|_| format!("key rate_hz: {v:?} is not a number"))?,
                    )
                }
                "phase_names" => {
                    meta.phase_names = serde_json::from_str(v).map_err(|e| {
                        format!("key phase_names: {v:?} is not a JSON array of strings: {e}")
                    })?
                }
                _ => {
                    meta.extra.insert(k.clone(), v.clone());
                }
            }
        }
        Ok(meta)
    }

    /// Adds a JSON object's fields to `extra`, flattened: nested objects become dotted keys
    /// (`events_s.slide`), strings are kept as they are and every other value is kept as JSON text.
    /// A top-level `material` string also sets [`RunMeta::material`] if that is unset, and
    /// `phase_names` (array of strings) sets the phase names. Keys that collide with
    /// [`RESERVED_META_KEYS`] are stored as `param.<key>`.
    pub fn merge_json(&mut self, json: &serde_json::Value) -> Result<(), String> {
        let obj = json
            .as_object()
            .ok_or_else(|| "top level is not a JSON object".to_string())?;
        for (k, v) in obj {
            match (k.as_str(), v) {
                ("material", serde_json::Value::String(s)) if self.material.is_none() => {
                    self.material = Some(s.clone())
                }
                ("phase_names", serde_json::Value::Array(_)) => {
                    self.phase_names = serde_json::from_value(v.clone())
                        .map_err(|e| format!("key phase_names: {e}"))?
                }
                _ => flatten_json(k, v, &mut self.extra),
            }
        }
        Ok(())
    }
}

fn flatten_json(key: &str, v: &serde_json::Value, out: &mut BTreeMap<String, String>) {
    match v {
        serde_json::Value::Object(map) if !map.is_empty() => {
            for (k, v) in map {
                flatten_json(&format!("{key}.{k}"), v, out);
            }
        }
        _ => {
            let key = if RESERVED_META_KEYS.contains(&key) {
                format!("param.{key}")
            } else {
                key.to_string()
            };
            let text = match v {
                serde_json::Value::String(s) => s.clone(),
                other => other.to_string(),
            };
            out.insert(key, text);
        }
    }
}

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

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so the
/// target is either the old file or the complete new one.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RecordingError> {
    let tmp = temp_sibling(path, "tmp");
    let result = (|| {
        let mut f =
            std::fs::File::create(&tmp).map_err(|e| RecordingError::io(&tmp, "create", e))?;
        f.write_all(bytes)
            .map_err(|e| RecordingError::io(&tmp, "write", e))?;
        f.sync_all()
            .map_err(|e| RecordingError::io(&tmp, "sync", e))?;
        std::fs::rename(&tmp, path).map_err(|e| RecordingError::io(path, "rename", e))
    })();
    if result.is_err() {
        // Best effort: the error that matters is the one we return.
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `<dir>/.<file name>.<pid>.<suffix>`: hidden, per process, in the same folder (same filesystem,
/// so the rename is atomic).
pub(crate) fn temp_sibling(path: &Path, suffix: &str) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let dir = path.parent().unwrap_or_else(|| Path::new(""));
    dir.join(format!(".{name}.{}.{suffix}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;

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
