//! Error types: every message says what went wrong, where, and (for fitting) how to fix it.

/// Errors from fitting, conditioning (GMR) and prediction.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GmmError {
    /// A hyperparameter is out of range; raised before EM starts.
    #[error("invalid parameter `{name}` = {value}: expected {expected}")]
    InvalidParam {
        /// Builder field, e.g. `reg_covar`.
        name: &'static str,
        /// The rejected value, formatted.
        value: String,
        /// The valid range or form.
        expected: &'static str,
    },
    /// The data slice does not hold whole rows of `dim` values.
    #[error("data has {len} values, which is not a multiple of dim = {dim}")]
    DataShape {
        /// Length of the data slice.
        len: usize,
        /// Requested dimension.
        dim: usize,
    },
    /// Fewer samples than components.
    #[error(
        "{n_samples} samples is fewer than the {n_components} components requested; use fewer components or more data"
    )]
    TooFewSamples {
        /// Rows in the data.
        n_samples: usize,
        /// Requested components.
        n_components: usize,
    },
    /// Duplicates leave fewer distinct points than components.
    #[error(
        "only {distinct} distinct samples for {n_components} components (duplicated rows); use fewer components"
    )]
    TooFewDistinct {
        /// Distinct rows found.
        distinct: usize,
        /// Requested components.
        n_components: usize,
    },
    /// A NaN or infinity in the data.
    #[error("non-finite value {value} at row {row}, column {col}")]
    NonFinite {
        /// Row (sample) index, 0-based.
        row: usize,
        /// Column (channel) index, 0-based.
        col: usize,
        /// The offending value.
        value: f64,
    },
    /// A channel is constant, so standardising divides by zero or (with `reg_covar = 0`) every
    /// covariance is singular.
    #[error(
        "column {col} is constant ({value}); {reason}; drop the channel or use reg_covar > 0 without standardisation"
    )]
    ConstantChannel {
        /// Column index, 0-based.
        col: usize,
        /// Its value.
        value: f64,
        /// Why this is fatal here.
        reason: &'static str,
    },
    /// A component lost (almost) all its samples or its covariance stopped being positive definite,
    /// even after it was reseeded once.
    #[error(
        "component {component} collapsed at EM iteration {iteration} ({problem}) after being reseeded once; try fewer components, a larger reg_covar, or standardize(true)"
    )]
    CollapsedComponent {
        /// Component index, 0-based.
        component: usize,
        /// EM iteration (1-based; 0 = initialisation).
        iteration: usize,
        /// `"empty"` or `"covariance not positive definite"`.
        problem: &'static str,
    },
    /// The explicit initial parameters have the wrong shape or values.
    #[error("explicit init `{field}`: {problem}")]
    InvalidInit {
        /// `weights`, `means`, `precisions` or `covariances`.
        field: &'static str,
        /// What is wrong (with the component where it applies).
        problem: String,
    },
    /// GMR or prediction was given a slice of the wrong length.
    #[error("{what} has length {got}, expected {expected}")]
    Length {
        /// Which argument.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// Mixtures scored together must share their dimension.
    #[error("mixture {index} has dimension {got}, expected {expected} (that of mixture 0)")]
    DimMismatch {
        /// Index of the offending mixture.
        index: usize,
        /// Dimension of mixture 0.
        expected: usize,
        /// Its dimension.
        got: usize,
    },
    /// GMR prediction input contains NaN or infinity.
    #[error("input value {index} is not finite")]
    NonFiniteInput {
        /// Position in the input slice.
        index: usize,
    },
    /// The conditional of a component could not be formed (input block not positive definite).
    #[error("GMR: component {component}: {problem}")]
    Conditioning {
        /// Component index.
        component: usize,
        /// What failed.
        problem: &'static str,
    },
    /// The thread pool could not be built.
    #[error("could not build a thread pool with {threads} threads: {message}")]
    ThreadPool {
        /// Requested threads.
        threads: usize,
        /// Reason from rayon.
        message: String,
    },
}

/// Errors from loading or constructing a model: each names the component and the problem.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The text is not valid JSON for a model file.
    #[error("model file is not valid JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The `format` tag is not `contactd-gmm`.
    #[error("model file format is {found:?}, expected \"contactd-gmm\"")]
    Format {
        /// The tag found.
        found: String,
    },
    /// Unsupported `version`.
    #[error("model file version {found} is not supported (this build reads version 1)")]
    Version {
        /// The version found.
        found: u64,
    },
    /// A dimension or length is wrong.
    #[error("model field `{field}` has length {got}, expected {expected}")]
    Shape {
        /// Field name.
        field: &'static str,
        /// Required length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// `dim` or `n_components` is zero.
    #[error("model field `{field}` must be at least 1")]
    Empty {
        /// Field name.
        field: &'static str,
    },
    /// A weight is negative, above one or not finite.
    #[error("component {component}: weight {value} is outside [0, 1]")]
    Weight {
        /// Component index.
        component: usize,
        /// The weight.
        value: f64,
    },
    /// Weights do not sum to one.
    #[error("weights sum to {sum}, expected 1 within 1e-6")]
    WeightSum {
        /// The sum.
        sum: f64,
    },
    /// A NaN or infinity in a parameter.
    #[error("component {component}: `{field}` contains a non-finite value")]
    NonFinite {
        /// Component index (0 for shared parameters).
        component: usize,
        /// Field name.
        field: &'static str,
    },
    /// A covariance is not symmetric.
    #[error("component {component}: covariance is not symmetric at ({row}, {col})")]
    NotSymmetric {
        /// Component index.
        component: usize,
        /// Row.
        row: usize,
        /// Column.
        col: usize,
    },
    /// A covariance is not symmetric positive definite (Cholesky failed).
    #[error("component {component}: covariance is not positive definite")]
    NotSpd {
        /// Component index (0 for a tied covariance).
        component: usize,
    },
    /// Standardisation scale is not positive.
    #[error("standardization: scale of channel {channel} is {value}, expected > 0 and finite")]
    Scale {
        /// Channel.
        channel: usize,
        /// The scale.
        value: f64,
    },
}
