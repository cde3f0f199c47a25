//! Cross-validation plans for model selection.
//!
//! Selection only ever sees training runs (and explicit validation runs): the test runs are not
//! an argument of [`crate::train::train`] at all. With two or more training runs and no
//! validation runs the plan is leave-one-run-out: fold `k` fits on every training run but `k`
//! and scores on run `k`. With validation runs there is one fold: fit on all training runs,
//! score on the validation runs.

use serde::{Deserialize, Serialize};

/// Which run a fold scores on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RunRef {
    /// Index into the training runs.
    Train(usize),
    /// Index into the validation runs.
    Val(usize),
}

/// One fold: fit on `fit` (training-run indices), score on `score`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fold {
    /// Training runs the fold's mixtures, scaling and durations are fitted on.
    pub fit: Vec<usize>,
    /// Runs the fold is scored on (never among `fit`).
    pub score: Vec<RunRef>,
}

/// The folds for `n_train` training and `n_val` validation runs, or `None` when there is
/// nothing to validate on (one training run and no validation runs).
pub fn plan(n_train: usize, n_val: usize) -> Option<Vec<Fold>> {
    if n_val > 0 {
        if n_train == 0 {
            return None;
        }
        return Some(vec![Fold {
            fit: (0..n_train).collect(),
            score: (0..n_val).map(RunRef::Val).collect(),
        }]);
    }
    if n_train < 2 {
        return None;
    }
    Some(
        (0..n_train)
            .map(|k| Fold {
                fit: (0..n_train).filter(|&i| i != k).collect(),
                score: vec![RunRef::Train(k)],
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leave_one_run_out_never_fits_on_the_scored_run() {
        let folds = plan(4, 0).unwrap();
        assert_eq!(folds.len(), 4);
        for (k, f) in folds.iter().enumerate() {
            assert_eq!(f.score, vec![RunRef::Train(k)]);
            assert!(!f.fit.contains(&k));
            assert_eq!(f.fit.len(), 3);
        }
    }

    #[test]
    fn validation_runs_make_one_fold() {
        let folds = plan(2, 3).unwrap();
        assert_eq!(folds.len(), 1);
        assert_eq!(folds[0].fit, vec![0, 1]);
        assert_eq!(folds[0].score.len(), 3);
        assert!(plan(1, 0).is_none());
        assert!(plan(0, 2).is_none());
    }
}
