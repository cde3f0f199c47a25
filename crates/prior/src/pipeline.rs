//! Seed 2's pre-processing of one demonstration, built from `contactd_recording::preprocess`:
//! contact slicing by a force threshold → forward/backward fill → linear-fit outlier filter on
//! the position → twist by numeric differentiation of the pose → EMA on the wrench.
//!
//! Two pieces the recording crate lacks live here: [`fill_pose`] (forward/backward fill of
//! non-finite pose values, the MoCap dropouts the paper's imputation step repairs; the recording
//! crate fills only the wrench) and [`line_outliers_dominant`], which applies the paper's
//! "fit Y and Z against X" filter per straight segment with the segment's dominant axis as the
//! regressor (a peg-in-hole path is an L: sliding along X, inserting along Z, so a single fit
//! against X would "repair" the whole insertion).

use contactd_recording::Run;
use contactd_recording::preprocess::{self, OutlierAction};
use serde::{Deserialize, Serialize};

use crate::error::PriorError;
use crate::rotation;

/// Pre-processing settings (stored in the model so evaluation and live use repeat them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Contact slicing threshold on the force magnitude over `contact_axes` (N).
    pub contact_threshold_n: f64,
    /// Wrench indices (0..6) whose magnitude is compared to the threshold (seed 2: Fx, Fz).
    pub contact_axes: Vec<usize>,
    /// Outlier filter: residuals beyond `k σ` of the segment's line are replaced by the fitted
    /// value; `None` disables the filter.
    pub outlier_k: Option<f64>,
    /// EMA span `n_s` of the wrench filter (`α = 2 / (n_s + 1)`), >= 1.
    pub ema_span: f64,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            contact_threshold_n: 1.0,
            contact_axes: vec![0, 1, 2],
            outlier_k: Some(4.0),
            ema_span: 10.0,
        }
    }
}

impl PipelineConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`PriorError::Config`] naming the key, value and valid range.
    pub fn validate(&self) -> Result<(), PriorError> {
        let bad = |key, value: String, expected| {
            Err(PriorError::Config {
                key,
                value,
                expected,
            })
        };
        if !(self.contact_threshold_n.is_finite() && self.contact_threshold_n > 0.0) {
            return bad(
                "pipeline.contact_threshold_n",
                self.contact_threshold_n.to_string(),
                "a finite force > 0 N",
            );
        }
        if self.contact_axes.is_empty() || self.contact_axes.iter().any(|&a| a >= 6) {
            return bad(
                "pipeline.contact_axes",
                format!("{:?}", self.contact_axes),
                "one or more wrench indices in 0..6",
            );
        }
        if let Some(k) = self.outlier_k
            && !(k.is_finite() && k > 0.0)
        {
            return bad(
                "pipeline.outlier_k",
                k.to_string(),
                "a finite k > 0 or none",
            );
        }
        if !(self.ema_span.is_finite() && self.ema_span >= 1.0) {
            return bad(
                "pipeline.ema_span",
                self.ema_span.to_string(),
                "a finite span >= 1",
            );
        }
        Ok(())
    }
}

/// What the pipeline did to one run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PipelineReport {
    /// Samples in the raw run.
    pub samples_in: usize,
    /// First and last index of the contact slice in the raw run.
    pub contact: (usize, usize),
    /// Samples inserted into time gaps plus wrench values filled.
    pub wrench_filled: usize,
    /// Non-finite pose values filled.
    pub pose_filled: usize,
    /// Position values replaced by the outlier filter.
    pub outliers: usize,
}

/// One pre-processed demonstration: the contact slice, gap-free, filtered, with twist.
#[derive(Clone, Debug, PartialEq)]
pub struct Demo {
    /// Run name.
    pub name: String,
    /// Material label (from the run's metadata).
    pub material: String,
    /// Time since contact onset (s), from 0.
    pub t: Vec<f64>,
    /// Phase labels, when the run has them.
    pub phase: Option<Vec<u8>>,
    /// Rotation part of the pose (row-major 3x3), when the run has a pose.
    pub rot: Option<Vec<[f64; 9]>>,
    /// Position (m), outlier-filtered.
    pub position: Option<Vec<[f64; 3]>>,
    /// Twist `vx vy vz ωx ωy ωz` (m/s, rad/s; base frame) by numeric differentiation.
    pub twist: Option<Vec<[f64; 6]>>,
    /// EMA-filtered wrench (N, N m; sensor frame as recorded).
    pub wrench: Vec<[f64; 6]>,
    /// What was repaired.
    pub report: PipelineReport,
}

impl Demo {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// True for an empty demo (the pipeline never returns one).
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// Length of the contact slice (s).
    pub fn duration_s(&self) -> f64 {
        self.t.last().copied().unwrap_or(0.0)
    }
    /// Whether pose (and so twist) is present.
    pub fn has_pose(&self) -> bool {
        self.position.is_some()
    }
}

/// Sample rate of a run: its metadata, or the median time step.
pub fn run_rate_hz(run: &Run) -> Option<f64> {
    if let Some(r) = run.meta.rate_hz
        && r.is_finite()
        && r > 0.0
    {
        return Some(r);
    }
    let mut dts: Vec<f64> = run.t.windows(2).map(|w| w[1] - w[0]).collect();
    if dts.is_empty() {
        return None;
    }
    dts.sort_by(f64::total_cmp);
    let dt = dts[dts.len() / 2];
    (dt.is_finite() && dt > 0.0).then(|| 1.0 / dt)
}

/// Runs the whole pipeline on one run.
///
/// # Errors
/// A run without a material label, without any sample above the contact threshold, with fewer
/// than 3 contact samples, or whose data a pre-processing step rejects.
pub fn preprocess_run(run: &Run, cfg: &PipelineConfig) -> Result<Demo, PriorError> {
    cfg.validate()?;
    let name = run.meta.name.clone();
    let bad = |problem: String| PriorError::Run {
        run: name.clone(),
        problem,
    };
    let pre = |source| PriorError::Preprocess {
        run: name.clone(),
        source,
    };
    let material = run
        .meta
        .material
        .clone()
        .filter(|m| !m.is_empty())
        .ok_or_else(|| bad("no material label in the run's metadata".into()))?;
    let rate = run_rate_hz(run).ok_or_else(|| bad("cannot tell the sample rate".into()))?;
    // 1. Contact slicing.
    let range = preprocess::contact_range(run, cfg.contact_threshold_n, &cfg.contact_axes)
        .map_err(pre)?
        .ok_or_else(|| {
            bad(format!(
                "no sample exceeds the contact threshold {} N on axes {:?}",
                cfg.contact_threshold_n, cfg.contact_axes
            ))
        })?;
    let mut s =
        preprocess::slice_contact(run, cfg.contact_threshold_n, &cfg.contact_axes).map_err(pre)?;
    let mut report = PipelineReport {
        samples_in: run.len(),
        contact: (*range.start(), *range.end()),
        ..PipelineReport::default()
    };
    // 2. Imputation: time gaps and wrench values (recording crate), pose values (here).
    report.wrench_filled = preprocess::fill_forward_backward(&mut s)
        .map_err(pre)?
        .total();
    if let Some(p) = s.pose.as_mut() {
        report.pose_filled = fill_pose(p).map_err(|e| bad(e.to_string()))?;
    }
    if s.len() < 3 {
        return Err(bad(format!(
            "the contact slice has {} samples; at least 3 are needed",
            s.len()
        )));
    }
    // 3. Outlier filter on the position, per straight segment.
    if let (Some(k), Some(p)) = (cfg.outlier_k, s.pose.as_mut()) {
        let segments = segments_of(s.phase.as_deref(), p.len());
        for (a, b) in segments {
            report.outliers += line_outliers_dominant(&mut p[a..=b], k).map_err(pre)?;
        }
    }
    // 4. Twist by numeric differentiation.
    let twist = match &s.pose {
        Some(p) => Some(preprocess::twist_from_pose(p, rate).map_err(pre)?),
        None => None,
    };
    // 5. EMA on the wrench.
    preprocess::ema(&mut s, cfg.ema_span).map_err(pre)?;
    let t0 = s.t[0];
    let t: Vec<f64> = s.t.iter().map(|t| t - t0).collect();
    let (rot, position) = match &s.pose {
        Some(p) => {
            let rot: Vec<[f64; 9]> = p.iter().map(rotation::rot_of_pose).collect();
            if let Some(i) = rot.iter().position(|r| !rotation::is_rotation(r, 1e-3)) {
                return Err(bad(format!(
                    "pose {i} of the contact slice has a rotation part that is not orthonormal"
                )));
            }
            (
                Some(rot),
                Some(p.iter().map(|f| [f[3], f[7], f[11]]).collect()),
            )
        }
        None => (None, None),
    };
    Ok(Demo {
        name: run.meta.name.clone(),
        material,
        t,
        phase: s.phase,
        rot,
        position,
        twist,
        wrench: s.wrench,
        report,
    })
}

/// Contiguous equal-label segments `(first, last)`; the whole range without labels.
fn segments_of(phase: Option<&[u8]>, n: usize) -> Vec<(usize, usize)> {
    let Some(ph) = phase else {
        return if n == 0 { Vec::new() } else { vec![(0, n - 1)] };
    };
    let mut out: Vec<(usize, usize)> = Vec::new();
    for (i, l) in ph.iter().enumerate() {
        match out.last_mut() {
            Some(seg) if ph[seg.0] == *l => seg.1 = i,
            _ => out.push((i, i)),
        }
    }
    out
}

/// Error of [`fill_pose`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("pose entry {entry} has no finite value to fill from")]
pub struct PoseFillError {
    /// Index 0..12 of the frame entry.
    pub entry: usize,
}

/// Forward fill (last finite value) then backward fill (leading values) of every pose entry;
/// returns how many values were replaced.
///
/// # Errors
/// An entry that is non-finite in every sample.
pub fn fill_pose(pose: &mut [[f64; 12]]) -> Result<usize, PoseFillError> {
    let mut filled = 0;
    if pose.is_empty() {
        return Ok(0);
    }
    for k in 0..12 {
        let first = pose
            .iter()
            .position(|p| p[k].is_finite())
            .ok_or(PoseFillError { entry: k })?;
        let mut last = pose[first][k];
        for p in pose.iter_mut() {
            if p[k].is_finite() {
                last = p[k];
            } else {
                p[k] = last;
                filled += 1;
            }
        }
    }
    Ok(filled)
}

/// Seed 2's line filter on one straight segment: the position axis with the largest variance
/// is the regressor (X for the paper's cuts) and the other two are fitted against it with
/// [`preprocess::linear_fit_outliers`]; residuals beyond `k σ` are replaced by the line.
/// Segments shorter than 3 samples or without motion are left alone. Returns the number of
/// replaced values.
///
/// # Errors
/// `k` not finite and positive (from the recording crate).
pub fn line_outliers_dominant(
    pose: &mut [[f64; 12]],
    k: f64,
) -> Result<usize, contactd_recording::RecordingError> {
    if pose.len() < 3 {
        return Ok(0);
    }
    const IDX: [usize; 3] = [3, 7, 11];
    let n = pose.len() as f64;
    let var: Vec<f64> = IDX
        .iter()
        .map(|&i| {
            let m = pose.iter().map(|p| p[i]).sum::<f64>() / n;
            pose.iter().map(|p| (p[i] - m).powi(2)).sum::<f64>() / n
        })
        .collect();
    let a = (0..3)
        .max_by(|&x, &y| var[x].total_cmp(&var[y]))
        .unwrap_or(0);
    // No motion along any axis: nothing to fit (1e-12 m² = 1 µm standard deviation).
    if var[a] <= 1e-12 {
        return Ok(0);
    }
    let x: Vec<f64> = pose.iter().map(|p| p[IDX[a]]).collect();
    let mut replaced = 0;
    for b in (0..3).filter(|&b| b != a) {
        let mut y: Vec<f64> = pose.iter().map(|p| p[IDX[b]]).collect();
        let rep = preprocess::linear_fit_outliers(&x, &mut y, k, OutlierAction::Replace)?;
        replaced += rep.outliers.len();
        for &i in &rep.outliers {
            pose[i][IDX[b]] = y[i];
        }
    }
    Ok(replaced)
}
