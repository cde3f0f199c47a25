//! The per-sample classifier the daemon runs.
//!
//! [`OnlineClassifier::step`] does, for one wrench sample and without allocating: causal tare
//! (if the model has one), standardisation, every phase's mixture log-likelihood in one pass
//! through a `contactd_gmm::MultiScorer`, Bayesian posteriors with the model's priors (log-sum-exp), the raw
//! decision (maximum posterior) with its margin, and one step of the left-to-right forward
//! filter ([`crate::filter`]) with its decision and margin. A non-finite wrench gives
//! `valid = false` and leaves all state (tare, filter) untouched. Deterministic: the same
//! samples give bit-identical outputs.

use crate::features::{FeatureState, Scaling, Tare, is_finite};
use crate::filter::ForwardFilter;
use crate::model::Model;
use crate::{DIM, MAX_PHASES};
use contactd_gmm::MultiScorer;
use contactd_recording::Run;

/// Margins are capped here, so they stay finite (and JSON-safe) when the runner-up has zero
/// probability.
pub const MARGIN_CAP: f64 = 1e6;

/// The classifier's answer for one sample. Indices are 0-based into [`Model::phases`]
/// (phase label = index + 1); entries beyond `n_phases` are zero.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Output {
    /// Number of phases in use.
    pub n_phases: u8,
    /// Per-phase mixture log-likelihood `ln p(x | phase)` (standardised units).
    pub log_likelihood: [f64; MAX_PHASES],
    /// Per-sample Bayesian posterior (sums to 1).
    pub posterior: [f64; MAX_PHASES],
    /// Posterior of the forward filter (sums to 1).
    pub posterior_filtered: [f64; MAX_PHASES],
    /// Index of the maximum posterior.
    pub decision: u8,
    /// Index of the maximum filtered posterior.
    pub decision_filtered: u8,
    /// `ln` posterior odds of the best against the second phase (log-likelihood difference for
    /// equal priors, divided by the model's raw temperature), ≥ 0, capped at [`MARGIN_CAP`].
    pub margin: f64,
    /// Same for the filtered posterior.
    pub margin_filtered: f64,
    /// The best phase's log-likelihood (nats, standardised feature units): how much the
    /// sample looks like anything the model was trained on.
    pub novelty: f64,
    /// `novelty` is below the model's novelty threshold: the wrench is unlike every trained
    /// phase (a jam, a collision, a sensor fault). The decisions still name the nearest phase.
    pub unknown: bool,
    /// False when the wrench was not finite (or no phase gave a finite likelihood); then the
    /// other fields are not meaningful and the state did not change.
    pub valid: bool,
}

/// Runs a [`Model`] sample by sample. `Clone + Send`; allocates only in [`OnlineClassifier::new`].
#[derive(Clone)]
pub struct OnlineClassifier {
    n: usize,
    /// `None` only for a model that failed validation (then every output is invalid).
    scorer: Option<MultiScorer>,
    log_prior: [f64; MAX_PHASES],
    /// `1 / Confidence::raw_temperature`.
    inv_temperature: f64,
    /// `Confidence::novelty_threshold`, `-inf` when the model has none.
    novelty_threshold: f64,
    scaling: Scaling,
    tare: Tare,
    features: FeatureState,
    filter: ForwardFilter,
}

impl std::fmt::Debug for OnlineClassifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnlineClassifier")
            .field("n_phases", &self.n)
            .field("scaling", &self.scaling)
            .field("filter", &self.filter)
            .finish_non_exhaustive()
    }
}

impl OnlineClassifier {
    /// Builds the scorers and the filter for `model`.
    pub fn new(model: &Model) -> OnlineClassifier {
        let n = model.n_phases().min(MAX_PHASES);
        let mut log_prior = [0.0; MAX_PHASES];
        for (dst, &p) in log_prior.iter_mut().zip(&model.priors().values) {
            *dst = p.ln();
        }
        OnlineClassifier {
            n,
            scorer: crate::bank::multi_scorer(&model.mixtures()[..n]),
            log_prior,
            inv_temperature: 1.0 / model.confidence().raw_temperature,
            novelty_threshold: model
                .confidence()
                .novelty_threshold
                .unwrap_or(f64::NEG_INFINITY),
            scaling: model.scaling().clone(),
            tare: Tare::new(model.scaling().tare_s, model.sample_rate_hz()),
            features: FeatureState::new(model.scaling().features, model.sample_rate_hz()),
            filter: ForwardFilter::new(model.filter()),
        }
    }

    /// Number of phases.
    pub fn n_phases(&self) -> usize {
        self.n
    }

    /// Classifies one sample (natural order fx fy fz tx ty tz, N and N m) into `out`.
    #[allow(unsafe_code)] // one call, guarded by the runtime check of the feature it needs
    pub fn step(&mut self, wrench: &[f64; 6], out: &mut Output) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `step_avx2` requires nothing but AVX2, which this CPU has (checked just
            // above); its arguments are references.
            return unsafe { self.step_avx2(wrench, out) };
        }
        self.step_portable(wrench, out);
    }

    /// [`OnlineClassifier::step`] compiled for AVX2: the same operations in the same order on
    /// 4-wide registers. AVX2 alone, not FMA, and Rust never contracts `a * b + c`, so the
    /// outputs are bit for bit the baseline build's (test `avx2_build_matches_baseline`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2(&mut self, wrench: &[f64; 6], out: &mut Output) {
        self.step_portable(wrench, out);
    }

    /// The body of [`OnlineClassifier::step`]; inlined, with everything it calls, into both
    /// builds. Hence index loops rather than zipped iterators or `array::from_fn` here and in
    /// its callees: those are small functions the inliner may leave out of line, and the AVX2
    /// build would then run them in the baseline build.
    #[inline(always)]
    fn step_portable(&mut self, wrench: &[f64; 6], out: &mut Output) {
        // Five phases (the paper's, and the bundled runs') get a build with the count known at
        // compile time, so that the many small per-phase loops unroll: a quarter fewer
        // instructions per sample. Same operations in the same order either way.
        if self.n == 5 {
            self.step_n::<5>(wrench, out);
        } else {
            self.step_n::<0>(wrench, out);
        }
    }

    /// The step for `N` phases (`N = 0`: the count of the model, at run time).
    #[inline(always)]
    fn step_n<const N: usize>(&mut self, wrench: &[f64; 6], out: &mut Output) {
        let n = if N == 0 { self.n } else { N };
        out.n_phases = n as u8;
        if !is_finite(wrench) {
            out.valid = false;
            return;
        }
        let mut x = *wrench;
        // The tare is updated on a copy and committed only when the sample is used.
        let mut tare = self.tare;
        tare.apply(&mut x);
        let mut features = self.features;
        features.map(&mut x);
        self.scaling.standardize(&mut x);
        let mut ll = [f64::NEG_INFINITY; MAX_PHASES];
        let mut lp = [f64::NEG_INFINITY; MAX_PHASES];
        let mut max = f64::NEG_INFINITY;
        let Some(scorer) = self.scorer.as_mut() else {
            out.valid = false;
            return;
        };
        scorer.log_likelihoods(&x[..DIM], &mut ll[..n]);
        for k in 0..n {
            // NaN (should not happen for finite input) counts as impossible.
            let l = if ll[k].is_nan() {
                f64::NEG_INFINITY
            } else {
                ll[k]
            };
            ll[k] = l;
            lp[k] = l + self.log_prior[k];
            if lp[k] > max {
                max = lp[k];
            }
        }
        if !max.is_finite() {
            out.valid = false;
            return;
        }
        self.tare = tare;
        self.features = features;
        // The exponentials of both softmaxes in one pass, four per call (three calls for five
        // phases instead of four): the posterior's `exp(lp_k - max)` in `0..n`, the filter's
        // tempered emissions in `n..2n`; unused slots are -inf and give 0.
        let mut max_ll = f64::NEG_INFINITY;
        for &l in &ll[..n] {
            max_ll = if l > max_ll { l } else { max_ll };
        }
        let mut arg = [f64::NEG_INFINITY; 2 * MAX_PHASES];
        for k in 0..n {
            arg[k] = (lp[k] - max) * self.inv_temperature;
            arg[n + k] = self.filter.emission_exponent(ll[k], max_ll);
        }
        let mut e = [0.0; 2 * MAX_PHASES];
        for c in (0..2 * n).step_by(4) {
            let a = &arg[c..c + 4];
            e[c..c + 4].copy_from_slice(&contactd_gmm::exp_nonpos4([a[0], a[1], a[2], a[3]]));
        }
        let mut z = 0.0;
        for k in 0..n {
            z += e[k];
        }
        let inv = 1.0 / z;
        // Whole fixed-size arrays with selects: zeroing or copying `n` of them would be a
        // `memset` or `memcpy` call each.
        for k in 0..MAX_PHASES {
            let used = k < n;
            out.posterior[k] = if used { e[k] * inv } else { 0.0 };
            out.log_likelihood[k] = if used { ll[k] } else { 0.0 };
        }
        let (d, m) = best_two(&lp[..n]);
        out.decision = d as u8;
        out.margin = (m * self.inv_temperature).min(MARGIN_CAP);
        out.novelty = max_ll;
        out.unknown = max_ll < self.novelty_threshold;
        self.filter.step_emissions_n(n, &e[n..2 * n]);
        // Zero beyond `n`.
        out.posterior_filtered = *self.filter.belief_padded();
        let (df, mf) = best_two_of_ln(&out.posterior_filtered[..n]);
        out.decision_filtered = df as u8;
        out.margin_filtered = mf.min(MARGIN_CAP);
        out.valid = true;
    }

    /// Advances the filter over `missing` samples that never arrived (prediction only).
    pub fn skip(&mut self, missing: u32) {
        self.filter.skip(missing);
    }

    /// Starts over: filter back to its initial belief, tare window restarted.
    pub fn reset(&mut self) {
        self.filter.reset();
        self.tare.reset();
        self.features.reset();
    }
}

/// Index of the largest value (first index wins ties) and the largest of the others, or
/// `floor` when there is none above it.
#[inline(always)]
fn best_and_second(v: &[f64], floor: f64) -> (usize, f64) {
    let mut best = 0;
    for k in 1..v.len() {
        if v[k] > v[best] {
            best = k;
        }
    }
    let mut second = floor;
    for (k, &x) in v.iter().enumerate() {
        if k != best && x > second {
            second = x;
        }
    }
    (best, second)
}

/// Index of the largest value and its lead over the second largest (first index wins ties).
#[inline(always)]
fn best_two(v: &[f64]) -> (usize, f64) {
    let (best, second) = best_and_second(v, f64::NEG_INFINITY);
    let m = v[best] - second;
    (best, if m.is_nan() { 0.0 } else { m })
}

/// [`best_two`] of `ln v` for probabilities `v`: the margin is `ln(v_best / v_second)`, one
/// logarithm per sample instead of one per phase (0 plays the role of ln 0 = -inf).
#[inline(always)]
fn best_two_of_ln(v: &[f64]) -> (usize, f64) {
    let (best, second) = best_and_second(v, 0.0);
    let m = (v[best] / second).ln();
    (best, if m.is_nan() { 0.0 } else { m })
}

/// Classifies a whole run exactly as the daemon would, sample by sample from a fresh
/// classifier.
pub fn classify_run(model: &Model, run: &Run) -> Vec<Output> {
    let mut c = OnlineClassifier::new(model);
    let mut out = Output::default();
    run.wrench
        .iter()
        .map(|w| {
            c.step(w, &mut out);
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(o: &Output) -> Vec<u64> {
        let mut v = vec![
            o.n_phases as u64,
            o.decision as u64,
            o.decision_filtered as u64,
        ];
        v.push(o.valid as u64);
        v.extend(o.log_likelihood.iter().map(|x| x.to_bits()));
        v.extend(o.posterior.iter().map(|x| x.to_bits()));
        v.extend(o.posterior_filtered.iter().map(|x| x.to_bits()));
        v.extend([
            o.margin.to_bits(),
            o.margin_filtered.to_bits(),
            o.novelty.to_bits(),
        ]);
        v.push(o.unknown as u64);
        v
    }

    /// Both bundled models (full covariances with duration chains, diagonal ones) over a test
    /// run with bad samples mixed in: the AVX2 build gives exactly the baseline build's bits,
    /// and so does the build for a phase count known only at run time.
    #[cfg(target_arch = "x86_64")]
    #[test]
    #[allow(unsafe_code)]
    fn avx2_build_matches_baseline() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: only the baseline build runs here");
            return;
        }
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        for material in ["shore30", "shore6"] {
            let model = Model::load(&root.join(format!("config/models/{material}.json")))
                .expect("bundled model");
            let path = root.join(format!("sim/runs/{material}/run_05.mcap"));
            let run = &contactd_recording::load_runs(&[path]).expect("bundled run")[0];
            assert!(run.wrench.len() > 5000, "{material}: a whole run");
            let mut base = OnlineClassifier::new(&model);
            assert_eq!(base.n_phases(), 5);
            let mut avx2 = base.clone();
            let mut any_n = base.clone();
            let (mut ob, mut oa, mut on) =
                (Output::default(), Output::default(), Output::default());
            for (i, w) in run.wrench.iter().enumerate() {
                let mut w = *w;
                if i % 997 == 500 {
                    w[i % 6] = f64::NAN;
                }
                base.step_portable(&w, &mut ob);
                // SAFETY: AVX2 is available (checked above).
                unsafe { avx2.step_avx2(&w, &mut oa) };
                // The build for a phase count known only at run time.
                any_n.step_n::<0>(&w, &mut on);
                assert_eq!(bits(&ob), bits(&oa), "{material} sample {i}");
                assert_eq!(bits(&ob), bits(&on), "{material} sample {i}, N = 0");
            }
        }
    }

    #[test]
    fn best_two_picks_first_on_ties_and_handles_inf() {
        assert_eq!(best_two(&[1.0, 3.0, 2.0]), (1, 1.0));
        assert_eq!(best_two(&[2.0, 2.0]), (0, 0.0));
        let (b, m) = best_two(&[0.0, f64::NEG_INFINITY]);
        assert_eq!(b, 0);
        assert!(m.is_infinite());
    }
}
