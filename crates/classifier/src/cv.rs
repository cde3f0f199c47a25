//! Cross-validation plans for model selection.
//!
//! Selection only ever sees training runs (and explicit validation runs): the test runs are not
//! an argument of [`crate::train::train`] at all. With two or more training runs and no
//! validation runs the plan is run-grouped k-fold with `k = min(runs, max_folds)`: fold `j`
//! scores the runs `i` with `i mod k = j` and fits on all others, so with at most `max_folds`
//! runs it is leave-one-run-out. Whole runs are held out because samples within a run are
//! strongly correlated: a sample-level split would score a run's neighbours of the samples it
//! fitted on. With validation runs there is one fold: fit on all training runs, score on the
//! validation runs.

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

/// The folds for `n_train` training and `n_val` validation runs (at most `max_folds` ≥ 2
/// folds), or `None` when there is nothing to validate on (one training run and no
/// validation runs).
pub fn plan(n_train: usize, n_val: usize, max_folds: usize) -> Option<Vec<Fold>> {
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
    let k = n_train.min(max_folds.max(2));
    Some(
        (0..k)
            .map(|j| Fold {
                fit: (0..n_train).filter(|&i| i % k != j).collect(),
                score: (0..n_train)
                    .filter(|&i| i % k == j)
                    .map(RunRef::Train)
                    .collect(),
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leave_one_run_out_never_fits_on_the_scored_run() {
        let folds = plan(4, 0, 6).unwrap();
        assert_eq!(folds.len(), 4);
        for (k, f) in folds.iter().enumerate() {
            assert_eq!(f.score, vec![RunRef::Train(k)]);
            assert!(!f.fit.contains(&k));
            assert_eq!(f.fit.len(), 3);
        }
    }

    #[test]
    fn validation_runs_make_one_fold() {
        let folds = plan(2, 3, 6).unwrap();
        assert_eq!(folds.len(), 1);
        assert_eq!(folds[0].fit, vec![0, 1]);
        assert_eq!(folds[0].score.len(), 3);
        assert!(plan(1, 0, 6).is_none());
        assert!(plan(0, 2, 6).is_none());
    }

    #[test]
    fn many_runs_make_k_folds_that_score_every_run_once() {
        let folds = plan(24, 0, 6).unwrap();
        assert_eq!(folds.len(), 6);
        let mut scored = Vec::new();
        for f in &folds {
            assert_eq!(f.score.len(), 4);
            assert_eq!(f.fit.len(), 20);
            for r in &f.score {
                let RunRef::Train(i) = *r else { panic!() };
                assert!(!f.fit.contains(&i));
                scored.push(i);
            }
        }
        scored.sort();
        assert_eq!(scored, (0..24).collect::<Vec<_>>());
    }
}
