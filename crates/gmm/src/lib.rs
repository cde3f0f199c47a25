//! Gaussian mixtures for contactd: EM fitting that follows scikit-learn's `GaussianMixture`
//! step for step, an allocation-free scorer for the real-time path, Gaussian mixture regression
//! (GMR), model selection (BIC/AIC) and versioned JSON persistence.
//!
//! # Contracts
//! - **Validated before work.** [`GmmParams::fit`] checks every hyperparameter
//!   ([`GmmError::InvalidParam`]) and the data (shape, non-finite values with row and column,
//!   fewer samples or distinct rows than components, constant channels that would divide by zero)
//!   before EM starts.
//! - **scikit-learn semantics.** `tol` applies to the change of the lower bound (mean per-sample
//!   log-likelihood), `max_iter` bounds iterations per restart, not converging is
//!   `converged: false`, `reg_covar` is added to covariance diagonals, precision Cholesky factors
//!   and the k-means initialisation follow `sklearn.mixture.GaussianMixture` (checked against
//!   committed fixtures from scikit-learn 1.9 in `tests/sklearn_fixtures.rs`).
//! - **Deterministic, and seeded like scikit-learn.** The k-means++ initialisation draws from
//!   numpy's legacy `RandomState` (MT19937) exactly what scikit-learn draws, so `seed(s)` picks
//!   the initial centres `random_state=s` picks (restart `r` continues the stream after
//!   restarts `0..r`, as scikit-learn's `n_init` loop); the same inputs give the same model for
//!   any `threads` setting.
//! - **Numerically safe.** Log-domain E-step with log-sum-exp; a component that empties or whose
//!   covariance stops being positive definite is reseeded once from the worst-explained samples,
//!   and a second collapse is an error that suggests fewer components or more regularisation.
//! - **No allocation, no panic when scoring.** [`Scorer`] and [`Gmr::predict`] work in buffers
//!   allocated at construction; bad input gives `NaN` (scorer) or an error (GMR), documented on
//!   each type.
//! - **Validated on load.** [`Gmm::from_json`] (and any serde deserialisation of [`Gmm`]) checks
//!   format, version, shapes, weights (sum 1 within 1e-6) and positive definiteness, naming the
//!   component at fault.
//!
//! # Example
//! ```
//! use contactd_gmm::{GmmParams, CovarianceType};
//! // Two well-separated 2-D blobs.
//! let mut data = Vec::new();
//! for i in 0..50 {
//!     let t = i as f64 * 0.1;
//!     data.extend([t.sin() * 0.1, t.cos() * 0.1]);
//!     data.extend([5.0 + t.cos() * 0.1, 5.0 + t.sin() * 0.1]);
//! }
//! let fit = GmmParams::new(2).covariance_type(CovarianceType::Full).seed(7).fit(&data, 2)?;
//! let mut scorer = fit.model.scorer();
//! assert!(scorer.log_likelihood(&[0.0, 0.0]) > scorer.log_likelihood(&[2.5, 2.5]));
//! # Ok::<(), contactd_gmm::GmmError>(())
//! ```
//!
//! See also: [`fit_many`] for sweeps of independent fits on a local thread pool.

// Index loops mirror the formulas (and scikit-learn's code) line by line; iterator chains over
// several parallel arrays would hide that.
#![allow(clippy::needless_range_loop)]

mod covariance;
mod em;
mod error;
mod fit;
mod gmr;
mod kernels;
mod linalg;
mod model;
mod multi;
mod params;
mod random_state;
mod scorer;

pub use covariance::CovarianceType;
pub use error::{GmmError, ModelError};
pub use fit::{FitJob, FitResult, fit_many};
pub use gmr::Gmr;
pub use model::{Gmm, Standardization};
pub use multi::MultiScorer;
pub use params::{GmmParams, Init, InitCovariance};
pub use scorer::Scorer;

/// Largest dimension served by the unrolled fixed-size kernels (larger dimensions use the
/// general code path).
pub const MAX_FIXED_DIM: usize = kernels::MAX_FIXED;

/// `exp(x)` of four values `x <= 0` at once, vectorised (accurate to a few ulp; 0 below −708 and
/// for −inf; positive inputs are clamped to 0; NaN stays NaN): the exponentials of a per-sample
/// softmax over a handful of classes.
#[inline(always)]
pub fn exp_nonpos4(x: [f64; 4]) -> [f64; 4] {
    linalg::exp_nonpos_lanes(x)
}

/// `ln sum_i exp(xs_i)`, computed stably (shifted by the maximum).
///
/// Empty input gives `-inf`; any NaN gives NaN; `+inf` gives `+inf`; all `-inf` gives `-inf`.
pub fn log_sum_exp(xs: &[f64]) -> f64 {
    if xs.iter().any(|x| x.is_nan()) {
        return f64::NAN;
    }
    let m = xs.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
    if m.is_infinite() {
        return m;
    }
    let s: f64 = xs.iter().map(|x| (x - m).exp()).sum();
    m + s.ln()
}
