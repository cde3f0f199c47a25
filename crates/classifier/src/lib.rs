//! Contact-state classifier for peg-in-hole assembly (seed paper: DSM-GMM, Jasim et al.).
//!
//! One Gaussian mixture per phase over the 6-D wrench, Bayesian decision by maximum posterior,
//! the number of components chosen by classification success rate (CSR), and a causal
//! left-to-right forward filter over the phases on top.
//!
//! Contracts:
//! - **Training never sees test runs.** [`train::train`] takes training runs and optional
//!   validation runs; model selection is by run-grouped k-fold CV over the training runs (or the
//!   validation runs), each fold fitting scaling, mixtures and durations on its own fitting
//!   runs only; calibration and the novelty threshold come from the same held-out folds. The paper's own selection (M by test CSR) exists only as a labelled baseline in
//!   [`eval`].
//! - **Deterministic.** Same runs, configuration and seed → the same model, whatever the thread
//!   count; [`OnlineClassifier`] gives bit-identical outputs for identical inputs.
//! - **The online path never allocates** after [`OnlineClassifier::new`], never panics, and a
//!   non-finite wrench gives `Output::valid == false` without touching any state (tare and the
//!   causal feature state included).
//! - **Model files are validated on load** ([`Model::load`]); errors name the field, phase or
//!   mixture. [`classify_run`] is exactly the daemon's per-sample computation.
//! - Indices in [`Output`] are 0-based into [`Model::phases`]; phase label = index + 1.
//!
//! ```no_run
//! use contactd_classifier::{Model, OnlineClassifier, Output};
//! let model = Model::load(std::path::Path::new("config/models/shore30.json"))?;
//! let mut clf = OnlineClassifier::new(&model);
//! let mut out = Output::default();
//! clf.step(&[0.1, -0.2, 8.5, 0.01, 0.0, 0.0], &mut out);
//! println!("{} ({:.2})", model.phases()[out.decision_filtered as usize], out.margin_filtered);
//! # Ok::<(), contactd_classifier::ModelError>(())
//! ```
//!
//! See also: [`filter`] for the recursion, [`train`] for the selection, [`eval`] for the
//! comparison table, [`cfc`] for the fuzzy baseline.

// Index loops over the fixed per-phase and per-channel arrays mirror the formulas (and several
// arrays are indexed together); iterator chains would hide that.
#![allow(clippy::needless_range_loop)]

mod bank;
pub mod cfc;
pub mod cv;
mod data;
mod error;
pub mod eval;
pub mod features;
pub mod filter;
pub mod metrics;
pub mod model;
mod online;
pub mod train;

pub use error::{ClassifierError, ModelError};
pub use features::FeatureSet;
pub use model::{
    Confidence, Covariance, MixtureConfig, Model, ModelParts, PriorKind, Priors, Provenance,
};
pub use online::{MARGIN_CAP, OnlineClassifier, Output, classify_run};

/// Most phases a model can have (fixed-size per-sample outputs).
pub const MAX_PHASES: usize = 8;
// The per-sample softmax and filter take their exponentials four phases at a time.
const _: () = assert!(MAX_PHASES.is_multiple_of(4));
/// Feature dimension: the wrench fx fy fz tx ty tz, or six features computed from it (and, for
/// `context`, from its recent history).
pub const DIM: usize = 6;
