//! The prior model: a joint mixture over `[time, material, outputs...]`, the column layout,
//! the pipeline and onset settings it was trained with, and its training log; versioned JSON,
//! validated on load.

use std::path::Path;

use contactd_gmm::{Gmm, Gmr};
use serde::{Deserialize, Serialize};

use crate::error::PriorError;
use crate::pipeline::{Demo, PipelineConfig};
use crate::rotation;

/// `format` tag of a model file.
pub const FORMAT: &str = "contactd-prior";
/// Model file version this build writes and reads.
pub const VERSION: u32 = 1;

/// The time input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeBase {
    /// Seconds since contact onset (what a live predictor knows).
    #[default]
    SinceContact,
    /// Phase time normalised to `[0, 1]` over the contact slice (offline; live use divides by
    /// the material's mean contact duration).
    Normalised,
}

/// Which columns the mixture has: `time`, `material` (when more than one), then the outputs
/// `px py pz` and `rx ry rz` (pose: position and rotation vector relative to the reference
/// rotation) and `vx vy vz wx wy wz` (twist) when the runs have a pose, then
/// `fx fy fz tx ty tz` (wrench).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    /// Whether the material code is an input column.
    pub material_input: bool,
    /// Whether pose (position + rotation vector) and twist are outputs.
    pub pose: bool,
}

impl Layout {
    /// Input columns (time, material).
    pub fn n_inputs(&self) -> usize {
        1 + usize::from(self.material_input)
    }
    /// Output columns.
    pub fn n_outputs(&self) -> usize {
        if self.pose { 18 } else { 6 }
    }
    /// All columns.
    pub fn dim(&self) -> usize {
        self.n_inputs() + self.n_outputs()
    }
    /// Offset of the position block within the outputs.
    pub fn position(&self) -> Option<usize> {
        self.pose.then_some(0)
    }
    /// Offset of the rotation-vector block within the outputs.
    pub fn orientation(&self) -> Option<usize> {
        self.pose.then_some(3)
    }
    /// Offset of the twist block within the outputs.
    pub fn twist(&self) -> Option<usize> {
        self.pose.then_some(6)
    }
    /// Offset of the wrench block within the outputs.
    pub fn wrench(&self) -> usize {
        if self.pose { 12 } else { 0 }
    }
    /// Column names, inputs first.
    pub fn column_names(&self) -> Vec<&'static str> {
        let mut v = vec!["time"];
        if self.material_input {
            v.push("material");
        }
        if self.pose {
            v.extend([
                "px", "py", "pz", "rx", "ry", "rz", "vx", "vy", "vz", "wx", "wy", "wz",
            ]);
        }
        v.extend(["fx", "fy", "fz", "tx", "ty", "tz"]);
        v
    }
}

/// Online contact-onset detector settings: contact starts when the force magnitude over `axes`
/// exceeds `threshold_on_n` and ends once it stays below `threshold_off_n` for `release_s`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnsetConfig {
    /// Onset threshold (N); the pipeline's slicing threshold.
    pub threshold_on_n: f64,
    /// Release threshold (N), `<= threshold_on_n` (the hysteresis).
    pub threshold_off_n: f64,
    /// Wrench indices (0..6) of the magnitude.
    pub axes: Vec<usize>,
    /// How long the force must stay below `threshold_off_n` to end contact (s).
    pub release_s: f64,
}

impl OnsetConfig {
    /// Onset at the slicing threshold, release at half of it after 0.25 s.
    pub fn from_pipeline(p: &PipelineConfig) -> OnsetConfig {
        OnsetConfig {
            threshold_on_n: p.contact_threshold_n,
            threshold_off_n: 0.5 * p.contact_threshold_n,
            axes: p.contact_axes.clone(),
            release_s: 0.25,
        }
    }

    /// Checks the fields.
    ///
    /// # Errors
    /// [`PriorError::Config`] naming the key, value and range.
    pub fn validate(&self) -> Result<(), PriorError> {
        let bad = |key, value: String, expected| {
            Err(PriorError::Config {
                key,
                value,
                expected,
            })
        };
        if !(self.threshold_on_n.is_finite() && self.threshold_on_n > 0.0) {
            return bad(
                "onset.threshold_on_n",
                self.threshold_on_n.to_string(),
                "a finite force > 0 N",
            );
        }
        if !(self.threshold_off_n.is_finite()
            && self.threshold_off_n >= 0.0
            && self.threshold_off_n <= self.threshold_on_n)
        {
            return bad(
                "onset.threshold_off_n",
                self.threshold_off_n.to_string(),
                "a force in [0, threshold_on_n] N",
            );
        }
        if self.axes.is_empty() || self.axes.iter().any(|&a| a >= 6) {
            return bad(
                "onset.axes",
                format!("{:?}", self.axes),
                "one or more wrench indices in 0..6",
            );
        }
        if !(self.release_s.is_finite() && self.release_s >= 0.0 && self.release_s <= 60.0) {
            return bad("onset.release_s", self.release_s.to_string(), "0..=60 s");
        }
        Ok(())
    }
}

/// One point of the cross-validation curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CvPoint {
    /// Components.
    pub n_components: usize,
    /// Leave-one-run-out RMSE over all outputs in standardised units (1 = predicting the mean);
    /// `null` when a fold failed.
    pub rmse: Option<f64>,
    /// Folds evaluated.
    pub folds: usize,
    /// The first fold error, if any.
    pub error: Option<String>,
}

/// How the final model was trained (Fig. 10 comes from `lower_bound_history`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingLog {
    /// Mean per-sample log-likelihood (standardised space) after each EM iteration.
    pub lower_bound_history: Vec<f64>,
    /// Whether EM met the tolerance.
    pub converged: bool,
    /// EM iterations.
    pub n_iter: usize,
    /// EM tolerance on the change of the lower bound.
    pub tol: f64,
    /// Training rows (after decimation).
    pub n_samples: usize,
    /// Training runs by name.
    pub runs: Vec<String>,
    /// Keep every `decimate`-th sample for training.
    pub decimate: usize,
    /// Cross-validation curve (empty when M was fixed).
    pub cv: Vec<CvPoint>,
    /// Wall-clock seconds of the final fit.
    pub seconds: f64,
}

/// A trained behaviour prior.
#[derive(Clone, Debug, Serialize)]
pub struct PriorModel {
    pub(crate) format: String,
    pub(crate) version: u32,
    pub(crate) materials: Vec<String>,
    pub(crate) time_base: TimeBase,
    pub(crate) layout: Layout,
    pub(crate) pipeline: PipelineConfig,
    pub(crate) onset: OnsetConfig,
    /// Orientation outputs are `log(R_refᵀ R)`, which keeps them away from the ±π wrap.
    pub(crate) reference_rotation: [f64; 9],
    /// Per material: mean and maximum contact duration of the training runs (s).
    pub(crate) mean_duration_s: Vec<f64>,
    pub(crate) max_duration_s: Vec<f64>,
    pub(crate) gmm: Gmm,
    pub(crate) log: TrainingLog,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PriorFile {
    format: String,
    version: u32,
    materials: Vec<String>,
    time_base: TimeBase,
    layout: Layout,
    pipeline: PipelineConfig,
    onset: OnsetConfig,
    reference_rotation: [f64; 9],
    mean_duration_s: Vec<f64>,
    max_duration_s: Vec<f64>,
    gmm: Gmm,
    log: TrainingLog,
}

impl<'de> Deserialize<'de> for PriorModel {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let f = PriorFile::deserialize(d)?;
        let m = PriorModel {
            format: f.format,
            version: f.version,
            materials: f.materials,
            time_base: f.time_base,
            layout: f.layout,
            pipeline: f.pipeline,
            onset: f.onset,
            reference_rotation: f.reference_rotation,
            mean_duration_s: f.mean_duration_s,
            max_duration_s: f.max_duration_s,
            gmm: f.gmm,
            log: f.log,
        };
        m.validate().map_err(serde::de::Error::custom)?;
        Ok(m)
    }
}

impl PriorModel {
    /// Material names; index = material code.
    pub fn materials(&self) -> &[String] {
        &self.materials
    }
    /// Code of a material name (case-insensitive).
    pub fn material_code(&self, name: &str) -> Option<u8> {
        self.materials
            .iter()
            .position(|m| m.eq_ignore_ascii_case(name))
            .and_then(|i| u8::try_from(i).ok())
    }
    /// The time input.
    pub fn time_base(&self) -> TimeBase {
        self.time_base
    }
    /// The column layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }
    /// The pipeline the training runs went through (evaluation repeats it).
    pub fn pipeline(&self) -> &PipelineConfig {
        &self.pipeline
    }
    /// Online onset detector settings.
    pub fn onset(&self) -> &OnsetConfig {
        &self.onset
    }
    /// Reference rotation of the orientation outputs (row-major).
    pub fn reference_rotation(&self) -> &[f64; 9] {
        &self.reference_rotation
    }
    /// Mean contact duration per material (s).
    pub fn mean_duration_s(&self) -> &[f64] {
        &self.mean_duration_s
    }
    /// Longest training contact per material (s): beyond it the prior extrapolates.
    pub fn max_duration_s(&self) -> &[f64] {
        &self.max_duration_s
    }
    /// The joint mixture.
    pub fn gmm(&self) -> &Gmm {
        &self.gmm
    }
    /// The training log.
    pub fn log(&self) -> &TrainingLog {
        &self.log
    }
    /// Components.
    pub fn n_components(&self) -> usize {
        self.gmm.n_components()
    }

    /// Changes the onset detector settings (validated).
    ///
    /// # Errors
    /// [`PriorError::Config`] for a bad value.
    pub fn set_onset(&mut self, onset: OnsetConfig) -> Result<(), PriorError> {
        onset.validate()?;
        self.onset = onset;
        Ok(())
    }

    /// Checks every invariant (what loading checks).
    ///
    /// # Errors
    /// [`PriorError::Model`] naming the field and the problem.
    pub fn validate(&self) -> Result<(), PriorError> {
        let bad = |field, problem: String| Err(PriorError::Model { field, problem });
        if self.format != FORMAT {
            return bad("format", format!("{:?}, expected {FORMAT:?}", self.format));
        }
        if self.version != VERSION {
            return bad(
                "version",
                format!(
                    "{} is not supported (this build reads {VERSION})",
                    self.version
                ),
            );
        }
        if self.materials.is_empty() || self.materials.len() > 255 {
            return bad(
                "materials",
                format!("{} names, expected 1..=255", self.materials.len()),
            );
        }
        for (i, m) in self.materials.iter().enumerate() {
            if m.is_empty()
                || self.materials[..i]
                    .iter()
                    .any(|o| o.eq_ignore_ascii_case(m))
            {
                return bad("materials", format!("entry {i} {m:?} is empty or repeated"));
            }
        }
        if self.layout.material_input != (self.materials.len() > 1) {
            return bad(
                "layout.material_input",
                format!(
                    "{} with {} materials (an input exactly when there are several)",
                    self.layout.material_input,
                    self.materials.len()
                ),
            );
        }
        if self.gmm.dim() != self.layout.dim() {
            return bad(
                "gmm",
                format!(
                    "dimension {} does not match the layout's {} columns",
                    self.gmm.dim(),
                    self.layout.dim()
                ),
            );
        }
        for (field, v) in [
            ("mean_duration_s", &self.mean_duration_s),
            ("max_duration_s", &self.max_duration_s),
        ] {
            if v.len() != self.materials.len() {
                return bad(
                    field,
                    format!("{} values for {} materials", v.len(), self.materials.len()),
                );
            }
            if let Some(i) = v.iter().position(|d| !(d.is_finite() && *d > 0.0)) {
                return bad(
                    field,
                    format!("material {i}: {} is not a duration > 0", v[i]),
                );
            }
        }
        if !rotation::is_rotation(&self.reference_rotation, 1e-6) {
            return bad("reference_rotation", "not a rotation matrix".into());
        }
        self.pipeline.validate().map_err(|e| PriorError::Model {
            field: "pipeline",
            problem: e.to_string(),
        })?;
        self.onset.validate().map_err(|e| PriorError::Model {
            field: "onset",
            problem: e.to_string(),
        })?;
        let inputs: Vec<usize> = (0..self.layout.n_inputs()).collect();
        Gmr::new(&self.gmm, &inputs).map_err(|e| PriorError::Model {
            field: "gmm",
            problem: format!("cannot condition on the inputs: {e}"),
        })?;
        Ok(())
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        // A model holds only numbers, strings and plain structs: serialisation cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Parses and validates a model.
    ///
    /// # Errors
    /// [`PriorError::Model`] for bad JSON (with line and column) or a failed invariant.
    pub fn from_json(s: &str) -> Result<PriorModel, PriorError> {
        serde_json::from_str(s).map_err(|e| PriorError::Model {
            field: "file",
            problem: e.to_string(),
        })
    }

    /// Loads and validates a model file.
    ///
    /// # Errors
    /// I/O or [`PriorModel::from_json`] errors; the message names the file.
    pub fn load(path: &Path) -> Result<PriorModel, PriorError> {
        let s = std::fs::read_to_string(path).map_err(|source| PriorError::Io {
            path: path.to_path_buf(),
            op: "read",
            source,
        })?;
        PriorModel::from_json(&s).map_err(|e| match e {
            PriorError::Model { field, problem } => PriorError::Model {
                field,
                problem: format!("{}: {problem}", path.display()),
            },
            other => other,
        })
    }

    /// Writes the model through `contactd_recording::write_atomic` (a temporary file in the
    /// same folder, then a rename), so a reader never sees half a model.
    ///
    /// # Errors
    /// I/O errors naming the file.
    pub fn save(&self, path: &Path) -> Result<(), PriorError> {
        contactd_recording::write_atomic(path, self.to_json().as_bytes()).map_err(PriorError::Write)
    }

    /// The time input value for `tau` seconds since contact of a run lasting `duration_s`.
    pub(crate) fn time_input(&self, tau: f64, duration_s: f64) -> f64 {
        match self.time_base {
            TimeBase::SinceContact => tau,
            TimeBase::Normalised => tau / duration_s.max(1e-9),
        }
    }

    /// The model's output row for sample `i` of `demo` (what training fits).
    pub(crate) fn outputs_of(
        layout: Layout,
        ref_rot_t: &[f64; 9],
        demo: &Demo,
        i: usize,
    ) -> Vec<f64> {
        let mut v = Vec::with_capacity(layout.n_outputs());
        if layout.pose
            && let (Some(p), Some(r), Some(x)) = (&demo.position, &demo.rot, &demo.twist)
        {
            v.extend(p[i]);
            v.extend(rotation::log(&rotation::mul(ref_rot_t, &r[i])));
            v.extend(x[i]);
        }
        v.extend(demo.wrench[i]);
        v
    }

    /// A regressor over all outputs.
    ///
    /// # Errors
    /// Conditioning failure (cannot happen for a validated model).
    pub fn regressor(&self) -> Result<Regressor, PriorError> {
        let inputs: Vec<usize> = (0..self.layout.n_inputs()).collect();
        let gmr = Gmr::new(&self.gmm, &inputs).map_err(|source| PriorError::Gmm {
            context: "conditioning the prior on its inputs".into(),
            source,
        })?;
        Ok(Regressor {
            gmr,
            n_in: self.layout.n_inputs(),
            n_out: self.layout.n_outputs(),
        })
    }
}

/// GMR over all outputs, for offline prediction.
#[derive(Clone, Debug)]
pub struct Regressor {
    gmr: Gmr,
    n_in: usize,
    n_out: usize,
}

impl Regressor {
    /// Output values per prediction.
    pub fn n_outputs(&self) -> usize {
        self.n_out
    }

    /// Conditional mean (and optionally the covariance) of the outputs given the time input
    /// (already mapped by the time base) and the material code.
    ///
    /// # Errors
    /// Wrong lengths or non-finite inputs.
    pub fn predict(
        &mut self,
        time: f64,
        material: u8,
        mean: &mut [f64],
        cov: Option<&mut [f64]>,
    ) -> Result<(), PriorError> {
        let input = [time, f64::from(material)];
        self.gmr
            .predict(&input[..self.n_in], mean, cov)
            .map_err(|source| PriorError::Gmm {
                context: format!("GMR prediction at time {time}, material {material}"),
                source,
            })
    }
}
