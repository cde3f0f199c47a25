//! The live predictor: online contact-onset detection (threshold crossing with hysteresis),
//! the expected wrench (GMR conditional mean given time since contact and material) and a
//! deviation score (Mahalanobis distance of the measured, EMA-filtered wrench under the GMR
//! conditional covariance). `step` never allocates.

use contactd_gmm::{CovarianceType, Gmm, Gmr};

use crate::error::PriorError;
use crate::model::{PriorModel, TimeBase};

/// What [`PriorPredictor::step`] reports for one sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PriorOutput {
    /// True when `expected_wrench` and `deviation` hold a prediction (in contact, finite input).
    pub valid: bool,
    /// Whether the onset detector considers the tool in contact.
    pub in_contact: bool,
    /// True on the sample where contact began.
    pub onset: bool,
    /// Past the longest training contact of this material: the prior extrapolates.
    pub beyond_horizon: bool,
    /// Seconds since contact onset (0 when not in contact).
    pub time_since_contact_s: f64,
    /// GMR conditional mean of the wrench (N, N m).
    pub expected_wrench: [f64; 6],
    /// Square root of the conditional covariance's diagonal.
    pub expected_std: [f64; 6],
    /// The measured wrench after the model's EMA (what the prior was trained on).
    pub filtered_wrench: [f64; 6],
    /// `sqrt((w − μ)ᵀ Σ⁻¹ (w − μ))`; under the model about `sqrt(6)` on average.
    pub deviation: f64,
}

/// Hysteresis onset detector on the force magnitude.
#[derive(Clone, Debug)]
struct Onset {
    on: f64,
    off: f64,
    mask: [bool; 6],
    release_s: f64,
    in_contact: bool,
    t_onset: f64,
    below_since: Option<f64>,
    last_t: f64,
}

impl Onset {
    /// Updates with a sample; returns `(in_contact, onset_now)`.
    fn update(&mut self, t: f64, w: &[f64; 6]) -> (bool, bool) {
        // Time going backwards means a new run (or a restarted controller): start over.
        if t < self.last_t {
            self.in_contact = false;
            self.below_since = None;
        }
        self.last_t = t;
        let mut m2 = 0.0;
        for (on, v) in self.mask.iter().zip(w) {
            if *on {
                m2 += v * v;
            }
        }
        let mag = m2.sqrt();
        if !self.in_contact {
            if mag > self.on {
                self.in_contact = true;
                self.t_onset = t;
                self.below_since = None;
                return (true, true);
            }
            return (false, false);
        }
        if mag < self.off {
            let since = *self.below_since.get_or_insert(t);
            if t - since >= self.release_s {
                self.in_contact = false;
                self.below_since = None;
            }
        } else {
            self.below_since = None;
        }
        (self.in_contact, false)
    }
}

/// The live behaviour prior. `Send`; one per sample stream.
#[derive(Clone, Debug)]
pub struct PriorPredictor {
    gmr: Gmr,
    n_in: usize,
    n_materials: usize,
    time_base: TimeBase,
    mean_duration: [f64; 256],
    max_duration: [f64; 256],
    alpha: f64,
    ema: [f64; 6],
    ema_started: bool,
    onset: Onset,
    mean: [f64; 6],
    cov: [f64; 36],
}

impl PriorPredictor {
    /// Builds the predictor: GMR of the wrench on the mixture's marginal over
    /// `[time, material, wrench]` (a Gaussian mixture's marginal keeps the weights and takes the
    /// sub-blocks), so a step costs `O(M · 6²)` whatever else the model predicts.
    ///
    /// # Errors
    /// A model whose marginal cannot be formed or conditioned (not for a validated model).
    pub fn new(model: &PriorModel) -> Result<PriorPredictor, PriorError> {
        let layout = model.layout();
        let g = model.gmm();
        let n_in = layout.n_inputs();
        let keep: Vec<usize> = (0..n_in)
            .chain((0..6).map(|k| n_in + layout.wrench() + k))
            .collect();
        let d = g.dim();
        let dk = keep.len();
        let mut means = Vec::with_capacity(g.n_components() * dk);
        let mut covs = Vec::with_capacity(g.n_components() * dk * dk);
        for c in 0..g.n_components() {
            let mu = g.component_mean(c);
            let s = g.component_covariance(c);
            means.extend(keep.iter().map(|&i| mu[i]));
            for &i in &keep {
                covs.extend(keep.iter().map(|&j| s[i * d + j]));
            }
        }
        let marginal = Gmm::new(
            CovarianceType::Full,
            dk,
            g.weights().to_vec(),
            means,
            covs,
            None,
        )
        .map_err(|e| PriorError::Model {
            field: "gmm",
            problem: format!("wrench marginal: {e}"),
        })?;
        let inputs: Vec<usize> = (0..n_in).collect();
        let gmr = Gmr::new(&marginal, &inputs).map_err(|source| PriorError::Gmm {
            context: "conditioning the wrench marginal".into(),
            source,
        })?;
        let mut mean_duration = [1.0; 256];
        let mut max_duration = [f64::INFINITY; 256];
        for (i, (m, x)) in model
            .mean_duration_s()
            .iter()
            .zip(model.max_duration_s())
            .enumerate()
            .take(256)
        {
            mean_duration[i] = *m;
            max_duration[i] = *x;
        }
        let o = model.onset();
        let mut mask = [false; 6];
        for &a in &o.axes {
            if a < 6 {
                mask[a] = true;
            }
        }
        Ok(PriorPredictor {
            gmr,
            n_in,
            n_materials: model.materials().len(),
            time_base: model.time_base(),
            mean_duration,
            max_duration,
            alpha: 2.0 / (model.pipeline().ema_span + 1.0),
            ema: [0.0; 6],
            ema_started: false,
            onset: Onset {
                on: o.threshold_on_n,
                off: o.threshold_off_n,
                mask,
                release_s: o.release_s,
                in_contact: false,
                t_onset: 0.0,
                below_since: None,
                last_t: f64::NEG_INFINITY,
            },
            mean: [0.0; 6],
            cov: [0.0; 36],
        })
    }

    /// Number of material codes the model knows.
    pub fn n_materials(&self) -> usize {
        self.n_materials
    }

    /// Forgets the contact state and the filter.
    pub fn reset(&mut self) {
        self.onset.in_contact = false;
        self.onset.below_since = None;
        self.onset.last_t = f64::NEG_INFINITY;
        self.ema_started = false;
    }

    /// One sample at time `time_s` (any monotonic clock, s): the onset detector decides whether
    /// the tool is in contact and since when, then [`PriorPredictor::step_since_contact`]
    /// predicts. Out of contact, `out.valid` is false and the filter restarts at the next onset
    /// (offline, the EMA also starts on the first contact sample). A non-finite time or wrench
    /// leaves every state untouched and gives `valid = false`. Never allocates.
    pub fn step(
        &mut self,
        time_s: f64,
        material_code: u8,
        wrench: &[f64; 6],
        out: &mut PriorOutput,
    ) {
        if !time_s.is_finite() || wrench.iter().any(|v| !v.is_finite()) {
            out.valid = false;
            out.onset = false;
            return;
        }
        let (in_contact, onset) = self.onset.update(time_s, wrench);
        out.in_contact = in_contact;
        out.onset = onset;
        if !in_contact {
            self.ema_started = false;
            out.valid = false;
            out.beyond_horizon = false;
            out.time_since_contact_s = 0.0;
            out.deviation = 0.0;
            out.filtered_wrench = *wrench;
            return;
        }
        if onset {
            self.ema_started = false;
        }
        let tau = time_s - self.onset.t_onset;
        self.step_since_contact(tau, material_code, wrench, out);
        out.in_contact = true;
        out.onset = onset;
    }

    /// One in-contact sample with the time since contact given by the caller (bypasses the
    /// onset detector; the EMA state carries over between calls). Never allocates.
    pub fn step_since_contact(
        &mut self,
        time_since_contact_s: f64,
        material_code: u8,
        wrench: &[f64; 6],
        out: &mut PriorOutput,
    ) {
        out.valid = false;
        out.in_contact = true;
        out.onset = false;
        let m = usize::from(material_code);
        if m >= self.n_materials
            || !time_since_contact_s.is_finite()
            || wrench.iter().any(|v| !v.is_finite())
        {
            return;
        }
        if self.ema_started {
            let a = self.alpha;
            for (e, x) in self.ema.iter_mut().zip(wrench) {
                *e = a * x + (1.0 - a) * *e;
            }
        } else {
            self.ema = *wrench;
            self.ema_started = true;
        }
        out.filtered_wrench = self.ema;
        out.time_since_contact_s = time_since_contact_s;
        out.beyond_horizon = time_since_contact_s > self.max_duration[m];
        let time = match self.time_base {
            TimeBase::SinceContact => time_since_contact_s,
            TimeBase::Normalised => time_since_contact_s / self.mean_duration[m],
        };
        let input = [time, f64::from(material_code)];
        if self
            .gmr
            .predict(&input[..self.n_in], &mut self.mean, Some(&mut self.cov))
            .is_err()
        {
            return;
        }
        out.expected_wrench = self.mean;
        for k in 0..6 {
            out.expected_std[k] = self.cov[k * 6 + k].max(0.0).sqrt();
        }
        let diff: [f64; 6] = std::array::from_fn(|k| self.ema[k] - self.mean[k]);
        match mahalanobis6(&self.cov, &diff) {
            Some(d) => {
                out.deviation = d;
                out.valid = true;
            }
            None => out.deviation = f64::NAN,
        }
    }
}

/// `sqrt(dᵀ Σ⁻¹ d)` for a 6x6 row-major covariance by Cholesky (stack only). A covariance that
/// is not positive definite gets a jitter of 1e-9 of its mean variance once; `None` if that
/// fails too.
pub fn mahalanobis6(cov: &[f64; 36], d: &[f64; 6]) -> Option<f64> {
    let tr: f64 = (0..6).map(|k| cov[k * 7]).sum::<f64>() / 6.0;
    if !(tr.is_finite() && tr > 0.0) {
        return None;
    }
    for jitter in [0.0, 1e-9 * tr] {
        let mut l = [0.0f64; 36];
        let mut ok = true;
        'outer: for i in 0..6 {
            for j in 0..=i {
                let mut s = cov[i * 6 + j];
                if i == j {
                    s += jitter;
                }
                for k in 0..j {
                    s -= l[i * 6 + k] * l[j * 6 + k];
                }
                if i == j {
                    if !(s > 0.0 && s.is_finite()) {
                        ok = false;
                        break 'outer;
                    }
                    l[i * 6 + i] = s.sqrt();
                } else {
                    l[i * 6 + j] = s / l[j * 6 + j];
                }
            }
        }
        if !ok {
            continue;
        }
        let mut y = [0.0; 6];
        let mut q = 0.0;
        for i in 0..6 {
            let mut s = d[i];
            for k in 0..i {
                s -= l[i * 6 + k] * y[k];
            }
            y[i] = s / l[i * 6 + i];
            q += y[i] * y[i];
        }
        return Some(q.sqrt());
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mahalanobis_matches_hand_values() {
        // Diagonal variances 4 and 1: d = (2, 1, 0...) -> sqrt(1 + 1).
        let mut c = [0.0; 36];
        for k in 0..6 {
            c[k * 7] = 1.0;
        }
        c[0] = 4.0;
        let d = mahalanobis6(&c, &[2.0, 1.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
        assert!((d - 2f64.sqrt()).abs() < 1e-12);
        // Correlated 2x2 block [[1, .5], [.5, 1]]: d = (1, 1) -> sqrt(2 / 1.5).
        c[0] = 1.0;
        c[1] = 0.5;
        c[6] = 0.5;
        let d = mahalanobis6(&c, &[1.0, 1.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
        assert!((d - (2.0f64 / 1.5).sqrt()).abs() < 1e-12);
        assert!(mahalanobis6(&[0.0; 36], &[1.0; 6]).is_none());
    }

    #[test]
    fn onset_hysteresis() {
        let mut o = Onset {
            on: 2.0,
            off: 1.0,
            mask: [true, true, true, false, false, false],
            release_s: 0.02,
            in_contact: false,
            t_onset: 0.0,
            below_since: None,
            last_t: f64::NEG_INFINITY,
        };
        let w = |f: f64| [0.0, 0.0, f, 0.0, 0.0, 0.0];
        assert_eq!(o.update(0.00, &w(1.5)), (false, false));
        assert_eq!(o.update(0.01, &w(2.5)), (true, true));
        // Between the thresholds: stays in contact.
        assert_eq!(o.update(0.02, &w(1.5)), (true, false));
        // Below off, but not long enough.
        assert_eq!(o.update(0.03, &w(0.5)), (true, false));
        assert_eq!(o.update(0.04, &w(0.5)), (true, false));
        // 0.02 s below off: released.
        assert_eq!(o.update(0.05, &w(0.5)), (false, false));
        assert_eq!(o.update(0.06, &w(3.0)), (true, true));
        assert!((o.t_onset - 0.06).abs() < 1e-12);
        // Time going back: new run, new onset.
        assert_eq!(o.update(0.0, &w(3.0)), (true, true));
        // Torque is not in the mask.
        let mut o2 = o.clone();
        o2.in_contact = false;
        assert_eq!(
            o2.update(1.0, &[0.0, 0.0, 0.0, 9.0, 0.0, 0.0]),
            (false, false)
        );
    }
}
