//! `contactd-prior`: behaviour priors after seed 2 (Ali & Kolyubin, GMM/GMR from time and a
//! material label to pose, twist and wrench), trained from recorded runs and used live.
//!
//! # Contracts
//! - **Pipeline as the paper** ([`pipeline::preprocess_run`]): contact slicing by a force
//!   threshold, forward/backward fill, the linear-fit outlier filter on the position, twist by
//!   numeric differentiation of the pose, EMA on the wrench (span configurable); all steps come
//!   from `contactd_recording::preprocess` except the pose fill and the per-segment
//!   dominant-axis line filter, which that crate lacks (see [`pipeline`]).
//! - **Joint mixture** ([`train::train`]): columns `[time, material, px py pz, rx ry rz,
//!   vx vy vz wx wy wz, fx fy fz tx ty tz]` (pose columns only when every run has a pose; the
//!   material column only with several materials; see [`Layout`]), full covariances, fitted in
//!   standardised units, `M` chosen by leave-one-run-out cross-validated RMSE, the final fit's
//!   lower bound per EM iteration kept in the model ([`TrainingLog`]).
//! - **Model file**: versioned JSON (`format = "contactd-prior"`, `version = 1`), validated on
//!   load (shapes, materials, durations, reference rotation, the mixture itself and that it
//!   can be conditioned).
//! - **Evaluation** ([`eval::evaluate`]): the paper's table per material (RMSE of position,
//!   twist, power per axis and total, and as a percentage of the signal's range).
//! - **Live** ([`PriorPredictor`]): onset detection with hysteresis, expected wrench and a
//!   Mahalanobis deviation score per sample; `step` never allocates and never panics.
//! - Deterministic: same runs and config give the same model (seeded EM).

mod error;
pub mod eval;
mod model;
pub mod pipeline;
mod predict;
pub mod rotation;
pub mod train;

pub use error::PriorError;
pub use eval::{
    EvalReport, MaterialEval, Metric, Prediction, evaluate, evaluate_demos, predict_demo,
};
pub use model::{
    CvPoint, FORMAT, Layout, OnsetConfig, PriorModel, Regressor, TimeBase, TrainingLog, VERSION,
};
pub use pipeline::{Demo, PipelineConfig, PipelineReport, preprocess_run};
pub use predict::{PriorOutput, PriorPredictor, mahalanobis6};
pub use train::{RunSummary, TrainConfig, TrainReport, train, train_demos};
