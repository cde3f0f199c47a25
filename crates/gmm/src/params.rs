//! Hyperparameters: an unchecked builder, validated before any EM work. The fit entry points
//! that run EM with them are in `fit.rs`, so this file knows nothing of the EM run.

use crate::covariance::CovarianceType;
use crate::error::GmmError;

/// Explicit initial covariance information, in scikit-learn's layout for the covariance type
/// (full `K x D x D`, diag `K x D`, spherical `K`, tied `D x D`, row-major).
#[derive(Clone, Debug, PartialEq)]
pub enum InitCovariance {
    /// Precision matrices (scikit-learn's `precisions_init`).
    Precisions(Vec<f64>),
    /// Covariance matrices.
    Covariances(Vec<f64>),
}

/// How EM starts.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Init {
    /// k-means++ seeding, then Lloyd's k-means; the hard labels become responsibilities and one
    /// M-step gives the initial mixture (scikit-learn's `init_params="kmeans"`).
    #[default]
    KMeansPlusPlus,
    /// Given parameters (scikit-learn's `weights_init`, `means_init`, `precisions_init`); any
    /// part left `None` comes from the k-means initialisation. Values are in raw data units even
    /// when standardising (they are transformed internally).
    Explicit {
        /// `K` weights summing to 1.
        weights: Option<Vec<f64>>,
        /// `K x D` means, row-major.
        means: Option<Vec<f64>>,
        /// Precisions or covariances.
        covariance: Option<InitCovariance>,
    },
}

/// EM hyperparameters. Setters consume and return the builder; [`GmmParams::fit`] validates
/// every field before touching the data.
#[derive(Clone, Debug, PartialEq)]
pub struct GmmParams {
    pub(crate) n_components: usize,
    pub(crate) covariance_type: CovarianceType,
    pub(crate) reg_covar: f64,
    pub(crate) tol: f64,
    pub(crate) max_iter: usize,
    pub(crate) n_init: usize,
    pub(crate) seed: u64,
    pub(crate) standardize: bool,
    pub(crate) init: Init,
    pub(crate) threads: usize,
}

impl GmmParams {
    /// Defaults as scikit-learn: full covariance, `reg_covar = 1e-6`, `tol = 1e-3`,
    /// `max_iter = 100`, `n_init = 1`, k-means init, seed 0, no standardisation, one thread.
    pub fn new(n_components: usize) -> Self {
        GmmParams {
            n_components,
            covariance_type: CovarianceType::Full,
            reg_covar: 1e-6,
            tol: 1e-3,
            max_iter: 100,
            n_init: 1,
            seed: 0,
            standardize: false,
            init: Init::KMeansPlusPlus,
            threads: 1,
        }
    }
    /// Covariance shape.
    pub fn covariance_type(mut self, t: CovarianceType) -> Self {
        self.covariance_type = t;
        self
    }
    /// Non-negative value added to the covariance diagonals (in standardised units when
    /// standardising).
    pub fn reg_covar(mut self, v: f64) -> Self {
        self.reg_covar = v;
        self
    }
    /// Convergence threshold on the change of the lower bound (mean log-likelihood per sample).
    pub fn tol(mut self, v: f64) -> Self {
        self.tol = v;
        self
    }
    /// EM iterations per restart (0 returns the initialisation, as scikit-learn).
    pub fn max_iter(mut self, v: usize) -> Self {
        self.max_iter = v;
        self
    }
    /// Restarts, each from its own seed; the best lower bound wins.
    pub fn n_init(mut self, v: usize) -> Self {
        self.n_init = v;
        self
    }
    /// Seed, as scikit-learn's `random_state`: numpy's MT19937 stream, restart `r` continuing
    /// it after restarts `0..r`.
    pub fn seed(mut self, v: u64) -> Self {
        self.seed = v;
        self
    }
    /// Standardise each channel (mean 0, unit variance) before EM; the model keeps the transform
    /// and scores raw input.
    pub fn standardize(mut self, v: bool) -> Self {
        self.standardize = v;
        self
    }
    /// Initialisation.
    pub fn init(mut self, v: Init) -> Self {
        self.init = v;
        self
    }
    /// Worker threads for restarts: 1 = strictly on the calling thread, 0 = all cores. A local
    /// rayon pool is used, never the global one.
    pub fn threads(mut self, v: usize) -> Self {
        self.threads = v;
        self
    }

    /// Number of components.
    pub fn n_components(&self) -> usize {
        self.n_components
    }

    /// Checks every hyperparameter, reporting the first one out of range.
    ///
    /// # Errors
    /// [`GmmError::InvalidParam`] naming the field, its value and the valid range.
    pub fn validate(&self) -> Result<(), GmmError> {
        let bad = |name, value: String, expected| {
            Err(GmmError::InvalidParam {
                name,
                value,
                expected,
            })
        };
        if self.n_components == 0 {
            return bad("n_components", "0".into(), "at least 1");
        }
        if !(self.reg_covar.is_finite() && self.reg_covar >= 0.0) {
            return bad(
                "reg_covar",
                self.reg_covar.to_string(),
                "a finite value >= 0",
            );
        }
        if !(self.tol.is_finite() && self.tol >= 0.0) {
            return bad("tol", self.tol.to_string(), "a finite value >= 0");
        }
        if self.n_init == 0 {
            return bad("n_init", "0".into(), "at least 1");
        }
        if self.max_iter > 1_000_000 {
            return bad(
                "max_iter",
                self.max_iter.to_string(),
                "at most 1000000 (0 = initialisation only)",
            );
        }
        if self.threads > 1024 {
            return bad(
                "threads",
                self.threads.to_string(),
                "0 (all cores) or 1..=1024",
            );
        }
        Ok(())
    }
}
