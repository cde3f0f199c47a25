//! Classification metrics: confusion matrix, classification success rate (CSR), per-phase
//! precision and recall, and calibration (reliability bins, expected calibration error).
//!
//! Rows of the confusion matrix are the true phase, columns the decided phase. Samples whose
//! label is 0 or outside `1..=N` are not scored (counted in `unlabelled`). Labelled samples for
//! which the classifier gave no decision (`valid == false`) are counted in `invalid` and score
//! as misclassified, so the CSR denominator is every labelled sample.

use serde::{Deserialize, Serialize};

/// A confusion matrix over named phases.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Confusion {
    /// Phase names (index i = label i + 1).
    pub phases: Vec<String>,
    /// `counts[truth][decided]`, both 0-based phase indices.
    pub counts: Vec<Vec<u64>>,
    /// Labelled samples without a decision, per true phase.
    pub invalid: Vec<u64>,
    /// Samples with label 0 or out of range (not scored).
    pub unlabelled: u64,
}

/// Precision and recall of one phase.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseMetrics {
    /// Phase name.
    pub phase: String,
    /// Labelled samples of this phase.
    pub support: u64,
    /// Samples decided as this phase.
    pub predicted: u64,
    /// Correct / decided as this phase (0 when nothing was decided as it).
    pub precision: f64,
    /// Correct / labelled as this phase (0 without support).
    pub recall: f64,
    /// Harmonic mean of precision and recall (0 when both are 0).
    pub f1: f64,
}

impl Confusion {
    /// An empty matrix for these phases.
    pub fn new(phases: &[String]) -> Confusion {
        let n = phases.len();
        Confusion {
            phases: phases.to_vec(),
            counts: vec![vec![0; n]; n],
            invalid: vec![0; n],
            unlabelled: 0,
        }
    }

    /// Number of phases.
    pub fn n(&self) -> usize {
        self.phases.len()
    }

    /// Adds one sample: `label` 1..=N (anything else is unlabelled), `decided` a 0-based phase
    /// index or `None` for no decision (an out-of-range index also counts as none).
    pub fn add(&mut self, label: u8, decided: Option<usize>) {
        let n = self.n();
        let t = label as usize;
        if t == 0 || t > n {
            self.unlabelled += 1;
            return;
        }
        match decided {
            Some(d) if d < n => self.counts[t - 1][d] += 1,
            _ => self.invalid[t - 1] += 1,
        }
    }

    /// Adds another matrix over the same phases (pooled CSR across runs or folds).
    pub fn merge(&mut self, other: &Confusion) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        for (x, y) in self.invalid.iter_mut().zip(&other.invalid) {
            *x += y;
        }
        self.unlabelled += other.unlabelled;
    }

    /// Labelled samples (the CSR denominator).
    pub fn total(&self) -> u64 {
        self.counts.iter().flatten().sum::<u64>() + self.invalid.iter().sum::<u64>()
    }

    /// Correctly classified samples.
    pub fn correct(&self) -> u64 {
        (0..self.n()).map(|i| self.counts[i][i]).sum()
    }

    /// Classification success rate in 0..=1 (0 for an empty matrix).
    pub fn csr(&self) -> f64 {
        let total = self.total();
        if total == 0 {
            0.0
        } else {
            self.correct() as f64 / total as f64
        }
    }

    /// Precision and recall for every phase.
    pub fn per_phase(&self) -> Vec<PhaseMetrics> {
        let n = self.n();
        (0..n)
            .map(|k| {
                let tp = self.counts[k][k];
                let support = self.counts[k].iter().sum::<u64>() + self.invalid[k];
                let predicted: u64 = (0..n).map(|t| self.counts[t][k]).sum();
                let precision = ratio(tp, predicted);
                let recall = ratio(tp, support);
                let f1 = if precision + recall > 0.0 {
                    2.0 * precision * recall / (precision + recall)
                } else {
                    0.0
                };
                PhaseMetrics {
                    phase: self.phases[k].clone(),
                    support,
                    predicted,
                    precision,
                    recall,
                    f1,
                }
            })
            .collect()
    }

    /// A fixed-width text table (rows true, columns decided), for the CLI.
    pub fn to_table(&self) -> String {
        let w = self
            .phases
            .iter()
            .map(|p| p.len())
            .max()
            .unwrap_or(4)
            .max(7);
        let mut s = format!("{:>w$} |", "truth\\dec");
        for p in &self.phases {
            s.push_str(&format!(" {p:>w$}"));
        }
        s.push_str(&format!(" {:>w$}\n", "none"));
        for (i, row) in self.counts.iter().enumerate() {
            s.push_str(&format!("{:>w$} |", self.phases[i]));
            for c in row {
                s.push_str(&format!(" {c:>w$}"));
            }
            s.push_str(&format!(" {:>w$}\n", self.invalid[i]));
        }
        s
    }
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: usize) -> Vec<String> {
        (1..=n).map(|i| format!("p{i}")).collect()
    }

    #[test]
    fn csr_precision_recall_by_hand() {
        let mut c = Confusion::new(&names(3));
        // truth 1: 3 right, 1 decided as 2; truth 2: 2 right; truth 3: 1 as 2, 1 invalid.
        for _ in 0..3 {
            c.add(1, Some(0));
        }
        c.add(1, Some(1));
        c.add(2, Some(1));
        c.add(2, Some(1));
        c.add(3, Some(1));
        c.add(3, None);
        c.add(0, Some(0));
        c.add(9, Some(0));
        assert_eq!(c.total(), 8);
        assert_eq!(c.correct(), 5);
        assert_eq!(c.unlabelled, 2);
        assert!((c.csr() - 5.0 / 8.0).abs() < 1e-15);
        let pp = c.per_phase();
        assert!((pp[0].precision - 1.0).abs() < 1e-15);
        assert!((pp[0].recall - 0.75).abs() < 1e-15);
        assert!((pp[1].precision - 0.5).abs() < 1e-15);
        assert!((pp[1].recall - 1.0).abs() < 1e-15);
        assert_eq!(pp[2].precision, 0.0);
        assert_eq!(pp[2].recall, 0.0);
        assert_eq!(pp[2].support, 2);
        assert_eq!(pp[2].f1, 0.0);
        let mut d = c.clone();
        d.merge(&c);
        assert_eq!(d.total(), 16);
        assert!((d.csr() - c.csr()).abs() < 1e-15);
        assert!(c.to_table().contains("p3"));
    }

    #[test]
    fn empty_is_zero() {
        let c = Confusion::new(&names(2));
        assert_eq!(c.csr(), 0.0);
        assert_eq!(c.per_phase()[0].recall, 0.0);
    }
}

/// Reliability of a probability: samples binned by the probability given to the decided
/// phase (10 equal bins), with how often that decision was right.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Per bin: samples.
    pub count: Vec<u64>,
    /// Per bin: summed confidence.
    pub confidence_sum: Vec<f64>,
    /// Per bin: correct decisions.
    pub correct: Vec<u64>,
}

/// Bins of [`Calibration`].
pub const CALIBRATION_BINS: usize = 10;

impl Calibration {
    /// Empty bins.
    pub fn new() -> Calibration {
        Calibration {
            count: vec![0; CALIBRATION_BINS],
            confidence_sum: vec![0.0; CALIBRATION_BINS],
            correct: vec![0; CALIBRATION_BINS],
        }
    }

    /// One decision with confidence `p` (the decided phase's probability), right or not.
    pub fn add(&mut self, p: f64, right: bool) {
        if self.count.len() != CALIBRATION_BINS {
            *self = Calibration::new();
        }
        if !p.is_finite() {
            return;
        }
        let p = p.clamp(0.0, 1.0);
        let b = ((p * CALIBRATION_BINS as f64) as usize).min(CALIBRATION_BINS - 1);
        self.count[b] += 1;
        self.confidence_sum[b] += p;
        self.correct[b] += u64::from(right);
    }

    /// Adds another's bins.
    pub fn merge(&mut self, o: &Calibration) {
        if self.count.len() != CALIBRATION_BINS {
            *self = Calibration::new();
        }
        for b in 0..CALIBRATION_BINS.min(o.count.len()) {
            self.count[b] += o.count[b];
            self.confidence_sum[b] += o.confidence_sum[b];
            self.correct[b] += o.correct[b];
        }
    }

    /// Expected calibration error: the sample-weighted mean |accuracy − confidence| over the
    /// bins (0 = calibrated; NaN without samples).
    pub fn ece(&self) -> f64 {
        let total: u64 = self.count.iter().sum();
        if total == 0 {
            return f64::NAN;
        }
        let mut e = 0.0;
        for b in 0..self.count.len() {
            // n_b · |acc_b − conf_b| = |correct_b − Σ conf|.
            e += (self.correct[b] as f64 - self.confidence_sum[b]).abs();
        }
        e / total as f64
    }

    /// Per non-empty bin: (mean confidence, accuracy, samples), for a reliability plot.
    pub fn reliability(&self) -> Vec<(f64, f64, u64)> {
        (0..self.count.len())
            .filter(|&b| self.count[b] > 0)
            .map(|b| {
                let n = self.count[b] as f64;
                (
                    self.confidence_sum[b] / n,
                    self.correct[b] as f64 / n,
                    self.count[b],
                )
            })
            .collect()
    }
}
