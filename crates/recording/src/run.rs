//! The [`Run`] type and its metadata: what every reader returns and every writer takes.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::RecordingError;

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
