//! Causal temporal filter: a left-to-right forward recursion over the phases, with duration
//! chains.
//!
//! The phases of an assembly come in a known order (1 → 2 → … → N), and each lasts roughly as
//! long from run to run. The filter keeps a belief over *stages*: phase `j` is a chain of `r_j`
//! stages that the belief walks through left to right, so the time spent in the phase is a sum
//! of `r_j` geometric waits (a negative binomial duration) instead of one (a geometric
//! duration, whose most likely length is one sample). Per sample:
//!
//! ```text
//! pred_t(s) = (1 − ε) Σ_u α_{t-1}(u) L[u][s] + ε/N · [s is the first stage of a phase]
//! α_t(s)    ∝ pred_t(s) · p(x_t | phase(s))^τ                 (tempered emission)
//! L[u][u] = q_j, L[u][u+1] = 1 − q_j for the stages u of phase j (the last stage of phase j
//! leads to the first of phase j+1); the last stage of the last phase is absorbing.
//! ```
//!
//! * `q_j` ([`FilterParams::stay`]) is the per-stage stay probability. [`chain_from_durations`]
//!   derives `r_j` and `q_j` from the mean `μ_j` and variance `σ_j²` of the training durations (in
//!   samples, at the model's rate) by moments: `r_j = μ_j² / (σ_j² + μ_j)`, capped at the stage
//!   cap and at least 1, and `q_j = 1 − r_j / μ_j`. With one stage per phase this is the plain
//!   left-to-right filter with geometric durations (`q_j = 1 − 1/μ_j`).
//! * The leak `ε` lets the filter recover from a wrong belief (a phase it left too early, a run
//!   that starts in the middle): it re-enters any phase at its first stage
//!   ([`LeakMode::Any`], the formula above). With [`LeakMode::Forward`] it only re-enters
//!   *later* phases (`ε` of phase `i`'s mass spread evenly over phases `i+1..N`; the last phase
//!   keeps all of its mass): the filter can then catch up with a phase it missed but never goes
//!   back, which is what "every run goes through the phases in order" means.
//! * The tempering exponent `τ ∈ (0, 1]` flattens the emissions: successive wrench samples at
//!   100 Hz are strongly correlated, so treating them as independent evidence makes the
//!   filter over-confident. `τ < 1` compensates.
//! * The optional emission floor `C` ([`FilterParams::floor`], nats) caps how far one sample
//!   can rule a phase out: the log-likelihoods enter as `max(ll_j, max_k ll_k − C)`. Without it,
//!   a run whose wrench leaves the training range in a direction where the true phase's
//!   mixture is narrow (a larger lateral force, say) vetoes that phase on every sample, however
//!   long the duration chains say the previous phase has lasted; with it, such samples weigh at
//!   most `τ C` each and the durations decide. It is the likelihood of a contaminated model, a
//!   phase's mixture plus a small outlier density proportional to the best phase's.
//!
//! The stage cap, `ε`, `τ` and `C` are chosen by cross-validation (see [`crate::train`]). Emissions
//! enter in the log domain (`exp(τ (ll_j − max_k ll_k))`), and the belief is kept normalised
//! after every step (the scaled forward algorithm): the same recursion as the log-domain one
//! ([`log_forward`], kept as the reference the tests compare with). Because `ε > 0` every phase's
//! first stage has positive predicted mass and the best phase's emission factor is exactly 1,
//! so the normaliser is never zero.
//!
//! [`ForwardFilter::step`] and [`ForwardFilter::skip`] never allocate; the stage vectors are
//! allocated once in [`ForwardFilter::new`]. One step costs `O(Σ r_j)`.

use crate::MAX_PHASES;
use serde::{Deserialize, Serialize};

/// Valid range of the leak `ε`.
pub const LEAK_RANGE: (f64, f64) = (1e-12, 0.5);
/// Valid range of the tempering exponent `τ`.
pub const TEMPERING_RANGE: (f64, f64) = (1e-3, 1.0);
/// Valid range of the emission floor `C` (nats).
pub const FLOOR_RANGE: (f64, f64) = (1e-3, 1e4);
/// Most stages of one phase's duration chain.
pub const MAX_STAGES: u32 = 4096;
/// [`ForwardFilter::skip`] propagates at most this many missing samples one by one; a longer
/// gap is treated as this long (after 2^16 samples without evidence the belief has spread over
/// the chains anyway, and the next observations decide).
pub const SKIP_CAP: u32 = 1 << 16;

/// Where the leak re-enters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LeakMode {
    /// Any phase (`ε/N` into each first stage).
    #[default]
    Any,
    /// Only later phases.
    Forward,
}

impl std::fmt::Display for LeakMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LeakMode::Any => "any",
            LeakMode::Forward => "forward",
        })
    }
}

/// The filter's parameters, as stored in the model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterParams {
    /// Per-stage stay probability per phase and sample, each in `[0, 1)`; the last phase is
    /// absorbing (its value is kept for information but the recursion uses 1).
    pub stay: Vec<f64>,
    /// Stages per phase (each in `1..=MAX_STAGES`); empty means one stage per phase (model files
    /// written before duration chains).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stages: Vec<u32>,
    /// The cap the stage counts were derived with (1 = geometric durations); informational.
    #[serde(default = "one")]
    pub stage_cap: u32,
    /// Leak `ε` per sample, in [`LEAK_RANGE`].
    pub leak: f64,
    /// Where the leak re-enters (model files written before this field: any phase).
    #[serde(default)]
    pub leak_mode: LeakMode,
    /// Emission tempering exponent `τ`, in [`TEMPERING_RANGE`].
    pub tempering: f64,
    /// Emission floor `C` in nats, in [`FLOOR_RANGE`]: each phase's log-likelihood enters as
    /// at least the best phase's minus `C`. Absent (model files written before it): no floor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor: Option<f64>,
    /// Belief before the first sample (sums to 1), per phase (it starts at the first stage).
    pub initial: Vec<f64>,
}

fn one() -> u32 {
    1
}

impl FilterParams {
    /// Default parameters for `n` phases: start in the first phase, mean durations of `mean_len`
    /// samples, one stage per phase, leak 1e-4, tempering 0.2.
    pub fn default_for(n: usize, mean_len: f64) -> FilterParams {
        FilterParams {
            stay: vec![stay_from_duration(mean_len); n],
            stages: vec![1; n],
            stage_cap: 1,
            leak: 1e-4,
            leak_mode: LeakMode::Any,
            tempering: 0.2,
            floor: None,
            initial: start_in_first(n),
        }
    }

    /// The emission floor for people: `none` or `5 nats`.
    pub fn floor_label(&self) -> String {
        self.floor.map_or("none".into(), |c| format!("{c} nats"))
    }

    /// Stages of phase `j` (1 when [`FilterParams::stages`] is empty).
    pub fn stages_of(&self, j: usize) -> u32 {
        self.stages.get(j).copied().unwrap_or(1)
    }

    /// Total number of stages (the per-sample cost of the filter).
    pub fn total_stages(&self) -> usize {
        (0..self.stay.len())
            .map(|j| self.stages_of(j) as usize)
            .sum()
    }

    /// Checks lengths and ranges; returns `(field, problem)` for the first violation.
    pub fn check(&self, n: usize) -> Result<(), (String, String)> {
        if self.stay.len() != n {
            return Err((
                "filter.stay".into(),
                format!(
                    "has {} entries, expected {n} (one per phase)",
                    self.stay.len()
                ),
            ));
        }
        for (i, &s) in self.stay.iter().enumerate() {
            if !(s.is_finite() && (0.0..1.0).contains(&s)) {
                return Err((
                    format!("filter.stay[{i}]"),
                    format!("{s} is outside [0, 1)"),
                ));
            }
        }
        if !self.stages.is_empty() && self.stages.len() != n {
            return Err((
                "filter.stages".into(),
                format!(
                    "has {} entries, expected {n} (one per phase) or none",
                    self.stages.len()
                ),
            ));
        }
        for (i, &r) in self.stages.iter().enumerate() {
            if !(1..=MAX_STAGES).contains(&r) {
                return Err((
                    format!("filter.stages[{i}]"),
                    format!("{r} is outside [1, {MAX_STAGES}]"),
                ));
            }
        }
        if !(1..=MAX_STAGES).contains(&self.stage_cap) {
            return Err((
                "filter.stage_cap".into(),
                format!("{} is outside [1, {MAX_STAGES}]", self.stage_cap),
            ));
        }
        if !(self.leak.is_finite() && self.leak >= LEAK_RANGE.0 && self.leak <= LEAK_RANGE.1) {
            return Err((
                "filter.leak".into(),
                format!(
                    "{} is outside [{:e}, {}]",
                    self.leak, LEAK_RANGE.0, LEAK_RANGE.1
                ),
            ));
        }
        if !(self.tempering.is_finite()
            && self.tempering >= TEMPERING_RANGE.0
            && self.tempering <= TEMPERING_RANGE.1)
        {
            return Err((
                "filter.tempering".into(),
                format!(
                    "{} is outside [{}, {}]",
                    self.tempering, TEMPERING_RANGE.0, TEMPERING_RANGE.1
                ),
            ));
        }
        if let Some(c) = self.floor
            && !(c.is_finite() && c >= FLOOR_RANGE.0 && c <= FLOOR_RANGE.1)
        {
            return Err((
                "filter.floor".into(),
                format!("{c} is outside [{}, {}]", FLOOR_RANGE.0, FLOOR_RANGE.1),
            ));
        }
        if self.initial.len() != n {
            return Err((
                "filter.initial".into(),
                format!("has {} entries, expected {n}", self.initial.len()),
            ));
        }
        let mut sum = 0.0;
        for (i, &p) in self.initial.iter().enumerate() {
            if !(p.is_finite() && p >= 0.0) {
                return Err((
                    format!("filter.initial[{i}]"),
                    format!("{p} is not a probability"),
                ));
            }
            sum += p;
        }
        if (sum - 1.0).abs() > 1e-6 {
            return Err((
                "filter.initial".into(),
                format!("sums to {sum}, expected 1"),
            ));
        }
        Ok(())
    }
}

/// Stay probability per sample for a mean duration of `mean_len` samples (geometric duration).
pub fn stay_from_duration(mean_len: f64) -> f64 {
    if mean_len.is_finite() && mean_len > 1.0 {
        1.0 - 1.0 / mean_len
    } else {
        0.0
    }
}

/// Stay probabilities from mean durations (samples) per phase.
pub fn stay_from_durations(mean_lens: &[f64]) -> Vec<f64> {
    mean_lens.iter().map(|&d| stay_from_duration(d)).collect()
}

/// Per phase `(stages, per-stage stay)` matching the mean and variance of its duration (samples)
/// by moments, with at most `cap` stages; the last phase (absorbing) gets one stage. Variances
/// are floored at `(mean / 20)²` so that three or four training runs that happen to agree do
/// not make the chain rigid.
pub fn chain_from_durations(mean: &[f64], var: &[f64], cap: u32) -> (Vec<u32>, Vec<f64>) {
    let n = mean.len();
    let cap = cap.clamp(1, MAX_STAGES);
    let mut stages = Vec::with_capacity(n);
    let mut stay = Vec::with_capacity(n);
    for j in 0..n {
        let mu = mean[j];
        if !(mu.is_finite() && mu > 1.0) || j + 1 == n {
            stages.push(1);
            stay.push(stay_from_duration(mu));
            continue;
        }
        let v = var.get(j).copied().unwrap_or(0.0);
        let v = if v.is_finite() { v } else { 0.0 }.max((mu / 20.0).powi(2));
        let r = (mu * mu / (v + mu))
            .round()
            .clamp(1.0, f64::from(cap).min(mu));
        stages.push(r as u32);
        stay.push((1.0 - r / mu).max(0.0));
    }
    (stages, stay)
}

/// The initial belief "in the first phase".
pub fn start_in_first(n: usize) -> Vec<f64> {
    let mut v = vec![0.0; n];
    if let Some(first) = v.first_mut() {
        *first = 1.0;
    }
    v
}

type Mat = [[f64; MAX_PHASES]; MAX_PHASES];

/// The phase-level transition matrix `A` of a filter with one stage per phase, in a fixed
/// array (what the naive peer of the benchmark and the brute-force test use).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    n: usize,
    a: Mat,
}

impl Transition {
    /// Builds `A` for `stay.len()` phases (at most [`MAX_PHASES`]; extra entries are ignored).
    pub fn new(stay: &[f64], leak: f64) -> Transition {
        let n = stay.len().min(MAX_PHASES);
        let mut a = [[0.0; MAX_PHASES]; MAX_PHASES];
        if n == 0 {
            return Transition { n, a };
        }
        let spread = leak / n as f64;
        for (i, row) in a.iter_mut().enumerate().take(n) {
            let s = if i + 1 == n { 1.0 } else { stay[i] };
            for (j, cell) in row.iter_mut().enumerate().take(n) {
                let lr = if j == i {
                    s
                } else if j == i + 1 {
                    1.0 - s
                } else {
                    0.0
                };
                *cell = (1.0 - leak) * lr + spread;
            }
        }
        Transition { n, a }
    }

    /// Number of phases.
    pub fn n(&self) -> usize {
        self.n
    }

    /// `A[i][j]`.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.a[i][j]
    }
}

/// The running filter. `Clone + Send`; no allocation after [`ForwardFilter::new`].
///
/// The belief of stage `s` of phase `j` is `alpha[s] · scale[j]`: the update multiplies whole
/// phases by their emission, so it is kept as one factor per phase and folded into the next
/// prediction, and a step makes one pass over the stages.
#[derive(Clone, Debug)]
pub struct ForwardFilter {
    n: usize,
    /// First stage of each phase, and one past the last (`n + 1` entries).
    start: [usize; MAX_PHASES + 1],
    /// Per-stage stay probability of each phase (1 for the last phase: absorbing).
    stay: [f64; MAX_PHASES],
    leak: f64,
    leak_mode: LeakMode,
    /// Forward leak: `ε / (N − 1 − j)`, the share of phase j's mass each later phase receives
    /// (0 for the last phase).
    forward_share: [f64; MAX_PHASES],
    tempering: f64,
    /// `−C` of the emission floor, or `-inf` without one.
    neg_floor: f64,
    /// Initial belief over stages (each phase's mass in its first stage).
    initial: Vec<f64>,
    alpha: Vec<f64>,
    scale: [f64; MAX_PHASES],
    /// The prediction, written by [`ForwardFilter::predict`]; same length as `alpha`.
    next: Vec<f64>,
    /// Phase marginals of the belief (`Σ_s alpha[s] · scale[j]`).
    belief: [f64; MAX_PHASES],
    started: bool,
    /// Every phase has a single stage (then stage `j` is phase `j`).
    single_stages: bool,
}

impl ForwardFilter {
    /// A filter from checked parameters (see [`FilterParams::check`]); phases beyond
    /// [`MAX_PHASES`] are ignored.
    pub fn new(p: &FilterParams) -> ForwardFilter {
        let n = p.stay.len().min(MAX_PHASES);
        let mut start = [0usize; MAX_PHASES + 1];
        let mut stay = [1.0; MAX_PHASES];
        for j in 0..n {
            let r = (p.stages_of(j).clamp(1, MAX_STAGES)) as usize;
            start[j + 1] = start[j] + r;
            stay[j] = if j + 1 == n { 1.0 } else { p.stay[j] };
        }
        let total = start[n];
        let mut initial = vec![0.0; total];
        let mut phase_init = [0.0; MAX_PHASES];
        for (dst, &src) in phase_init.iter_mut().zip(&p.initial) {
            *dst = if src.is_finite() && src > 0.0 {
                src
            } else {
                0.0
            };
        }
        let s: f64 = phase_init[..n].iter().sum();
        for j in 0..n {
            initial[start[j]] = if s > 0.0 {
                phase_init[j] / s
            } else {
                1.0 / n as f64
            };
        }
        let mut f = ForwardFilter {
            n,
            start,
            stay,
            leak: p.leak,
            leak_mode: p.leak_mode,
            forward_share: std::array::from_fn(|j| {
                if j + 1 < n {
                    p.leak / (n - 1 - j) as f64
                } else {
                    0.0
                }
            }),
            tempering: p.tempering,
            neg_floor: p.floor.map_or(f64::NEG_INFINITY, |c| -c),
            alpha: initial.clone(),
            scale: [1.0; MAX_PHASES],
            next: vec![0.0; total],
            initial,
            belief: [0.0; MAX_PHASES],
            started: false,
            single_stages: total == n,
        };
        f.update_belief();
        f
    }

    /// Number of phases.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Total number of stages.
    pub fn n_stages(&self) -> usize {
        self.start[self.n]
    }

    /// Forgets the past: the next sample starts from the initial belief.
    pub fn reset(&mut self) {
        self.alpha.copy_from_slice(&self.initial);
        self.scale = [1.0; MAX_PHASES];
        self.started = false;
        self.update_belief();
    }

    /// The current belief per phase (posterior at the last processed sample, or the initial
    /// belief).
    pub fn belief(&self) -> &[f64] {
        &self.belief[..self.n]
    }

    /// [`ForwardFilter::belief`] padded with zeros to [`MAX_PHASES`]: a fixed-size copy, where
    /// copying `n` values would be a `memcpy` call per sample.
    #[inline(always)]
    pub fn belief_padded(&self) -> &[f64; MAX_PHASES] {
        &self.belief
    }

    fn update_belief(&mut self) {
        for j in 0..self.n {
            let s: f64 = self.alpha[self.start[j]..self.start[j + 1]].iter().sum();
            self.belief[j] = s * self.scale[j];
        }
    }

    /// `next = belief · A` (the chain moves, then the leak into first stages); returns the
    /// predicted mass of each phase. The masses follow from the phase beliefs without summing
    /// the stages: a phase keeps its mass except what its last stage passes on, and gains what
    /// the previous phase's last stage passes on.
    #[inline(always)]
    fn predict(&mut self) -> [f64; MAX_PHASES] {
        self.predict_n(self.n)
    }

    /// [`ForwardFilter::predict`] with the phase count `n` (= `self.n`) passed in, so that a
    /// caller that knows it at compile time gets the per-phase loops unrolled.
    #[inline(always)]
    fn predict_n(&mut self, n: usize) -> [f64; MAX_PHASES] {
        debug_assert_eq!(n, self.n);
        // Per phase: the share that stays in the chain, and the leak flowing into its first
        // stage.
        let mut keep = [1.0 - self.leak; MAX_PHASES];
        let mut inflow = [self.leak / n as f64; MAX_PHASES];
        if self.leak_mode == LeakMode::Forward {
            keep[n - 1] = 1.0;
            let mut acc = 0.0;
            for j in 0..n {
                inflow[j] = acc;
                acc += self.forward_share[j] * self.belief[j];
            }
        }
        if self.single_stages {
            return self.predict_single_stages(n, &keep, &inflow);
        }
        let mut mass = [0.0; MAX_PHASES];
        let mut carry = 0.0;
        for j in 0..n {
            let (a, b) = (self.start[j], self.start[j + 1]);
            let go = 1.0 - self.stay[j];
            let (k_stay, k_go) = (
                keep[j] * self.stay[j] * self.scale[j],
                keep[j] * go * self.scale[j],
            );
            let src = &self.alpha[a..b];
            let dst = &mut self.next[a..b];
            let len = src.len();
            // `carry` already carries the previous phase's keep factor (its row of `A`).
            dst[0] = flush(k_stay * src[0] + carry + inflow[j]);
            // Equal-length slices and a compare-and-select, so the loop vectorises (an index
            // loop, not zipped iterators: see `OnlineClassifier::step_portable`).
            let (dst, here, before) = (&mut dst[1..], &src[1..], &src[..len - 1]);
            for s in 0..dst.len() {
                dst[s] = flush(k_stay * here[s] + k_go * before[s]);
            }
            let leaving = src[len - 1] * self.scale[j] * go;
            mass[j] = flush(keep[j] * (self.belief[j] - leaving) + carry + inflow[j]);
            carry = keep[j] * leaving;
        }
        mass
    }

    /// [`ForwardFilter::predict_n`] when every phase has a single stage (geometric durations:
    /// stage `j` is phase `j`), the same arithmetic without the per-phase slices and stage
    /// loops, which cost more than the arithmetic here (test `single_stages_match_the_chain_code`).
    #[inline(always)]
    fn predict_single_stages(
        &mut self,
        n: usize,
        keep: &[f64; MAX_PHASES],
        inflow: &[f64; MAX_PHASES],
    ) -> [f64; MAX_PHASES] {
        let (src, dst) = (&self.alpha[..n], &mut self.next[..n]);
        let mut mass = [0.0; MAX_PHASES];
        let mut carry = 0.0;
        for j in 0..n {
            let go = 1.0 - self.stay[j];
            let k_stay = keep[j] * self.stay[j] * self.scale[j];
            dst[j] = flush(k_stay * src[j] + carry + inflow[j]);
            let leaving = src[j] * self.scale[j] * go;
            mass[j] = flush(keep[j] * (self.belief[j] - leaving) + carry + inflow[j]);
            carry = keep[j] * leaving;
        }
        mass
    }

    /// One update with the per-phase log-likelihoods `log_lik` (length ≥ `n`); writes the
    /// filtered posterior per phase into `out[..n]`. Non-finite log-likelihoods count as `-inf`.
    /// If no phase has a finite log-likelihood the state is left untouched and `false` is
    /// returned.
    #[inline(always)] // into both builds of `OnlineClassifier::step`
    pub fn step(&mut self, log_lik: &[f64], out: &mut [f64]) -> bool {
        let n = self.n;
        if log_lik.len() < n || out.len() < n {
            return false;
        }
        let mut max = f64::NEG_INFINITY;
        for &l in &log_lik[..n] {
            if l > max {
                max = l;
            }
        }
        if !max.is_finite() {
            return false;
        }
        // Tempered emissions, four exponentials per call; NaN becomes -inf (compares false),
        // so it is a zero emission like -inf, as are the unused phases.
        let mut shifted = [f64::NEG_INFINITY; MAX_PHASES];
        for j in 0..n {
            shifted[j] = self.emission_exponent(log_lik[j], max);
        }
        let mut emis = [0.0; MAX_PHASES];
        for c in (0..MAX_PHASES).step_by(4) {
            let x = &shifted[c..c + 4];
            emis[c..c + 4].copy_from_slice(&contactd_gmm::exp_nonpos4([x[0], x[1], x[2], x[3]]));
        }
        if !self.step_emissions(&emis) {
            return false;
        }
        out[..n].copy_from_slice(&self.belief[..n]);
        true
    }

    /// The exponent of phase `j`'s tempered emission, `τ max(l_j − max_k l_k, −C)`, or `-inf` for a
    /// `-inf` or NaN log-likelihood; its exponential is what [`ForwardFilter::step_emissions`]
    /// takes.
    #[inline(always)]
    pub fn emission_exponent(&self, log_lik: f64, max: f64) -> f64 {
        if log_lik > f64::NEG_INFINITY {
            let d = log_lik - max;
            // Without a floor `neg_floor` is -inf and `d` passes unchanged.
            self.tempering
                * if d > self.neg_floor {
                    d
                } else {
                    self.neg_floor
                }
        } else {
            f64::NEG_INFINITY
        }
    }

    /// [`ForwardFilter::step`] from the emissions `exp(emission_exponent(l_j, max))` (length ≥
    /// `n`; the best phase's is 1), for a caller that takes these exponentials together with
    /// others; the posterior is then [`ForwardFilter::belief_padded`]. Returns `false` (state
    /// untouched) when the slice is too short or no emission is positive.
    #[inline(always)]
    pub fn step_emissions(&mut self, emis: &[f64]) -> bool {
        self.step_emissions_n(self.n, emis)
    }

    /// [`ForwardFilter::step_emissions`] with the phase count `n` (= `self.n`) passed in (see
    /// [`ForwardFilter::predict_n`]).
    #[inline(always)]
    pub(crate) fn step_emissions_n(&mut self, n: usize, emis: &[f64]) -> bool {
        if n != self.n || emis.len() < n || !emis[..n].iter().any(|&e| e > 0.0) {
            return false;
        }
        let mut mass = if self.started {
            self.predict_n(n)
        } else {
            // The initial belief sits in each phase's first stage.
            self.next.copy_from_slice(&self.initial);
            let mut mass = [0.0; MAX_PHASES];
            for j in 0..n {
                mass[j] = self.initial[self.start[j]];
            }
            mass
        };
        let mut z = 0.0;
        // NaN or negative emissions (a caller's bug) count as 0.
        let emis: [f64; MAX_PHASES] = {
            let mut e = [0.0; MAX_PHASES];
            for j in 0..n {
                e[j] = if emis[j] > 0.0 { emis[j] } else { 0.0 };
            }
            e
        };
        for j in 0..n {
            // Flushed like the stages, so a left phase's belief never turns subnormal either.
            mass[j] = flush(mass[j] * emis[j]);
            z += mass[j];
        }
        std::mem::swap(&mut self.alpha, &mut self.next);
        if z.is_finite() && z > 0.0 {
            let inv = 1.0 / z;
            for j in 0..n {
                self.scale[j] = emis[j] * inv;
                self.belief[j] = mass[j] * inv;
            }
        } else {
            // Only reachable when the prediction is zero where the evidence is (ε underflow):
            // trust the evidence alone, each phase from its first stage.
            let s: f64 = emis[..n].iter().sum();
            self.alpha.fill(0.0);
            for j in 0..n {
                self.belief[j] = emis[j] / s;
                self.alpha[self.start[j]] = self.belief[j];
                self.scale[j] = 1.0;
            }
        }
        self.started = true;
        true
    }

    /// Propagates the belief over `missing` samples without observations (lost in transit), so
    /// the next [`ForwardFilter::step`] predicts `missing + 1` transitions ahead. At most
    /// [`SKIP_CAP`] samples are propagated; no allocation.
    pub fn skip(&mut self, missing: u32) {
        if missing == 0 || self.n == 0 {
            return;
        }
        let mut k = missing.min(SKIP_CAP);
        if !self.started {
            // The first lost sample is distributed like the initial belief.
            self.alpha.copy_from_slice(&self.initial);
            self.scale = [1.0; MAX_PHASES];
            self.update_belief();
            self.started = true;
            k -= 1;
        }
        for _ in 0..k {
            let mass = self.predict();
            std::mem::swap(&mut self.alpha, &mut self.next);
            self.scale = [1.0; MAX_PHASES];
            self.belief = mass;
        }
        // Rows of `A` sum to 1, so the mass stays 1 up to rounding; renormalise anyway.
        let s: f64 = self.belief[..self.n].iter().sum();
        if s.is_finite() && s > 0.0 {
            let inv = 1.0 / s;
            for j in 0..self.n {
                self.scale[j] = inv;
                self.belief[j] *= inv;
            }
        }
    }
}

/// Predicted stage probabilities below this are set to 0. Without it, the stages of phases the
/// belief has left (which a forward leak never refills) decay into subnormal numbers, and
/// arithmetic on those is ~100× slower on x86: a 744-stage filter went from 0.4 to 10 µs per
/// sample. A probability of 1e-280 can never matter to a decision.
const FLUSH: f64 = 1e-280;

#[inline(always)]
fn flush(v: f64) -> f64 {
    if v < FLUSH { 0.0 } else { v }
}

/// The stage-level transition matrix `A` (dense, `S × S`; offline use and tests) and, per
/// stage, its phase.
pub fn stage_matrix(p: &FilterParams) -> (Vec<Vec<f64>>, Vec<usize>) {
    let n = p.stay.len();
    let owner: Vec<usize> = (0..n)
        .flat_map(|j| std::iter::repeat_n(j, p.stages_of(j) as usize))
        .collect();
    let total = owner.len();
    let firsts: Vec<usize> = (0..total)
        .filter(|&s| s == 0 || owner[s - 1] != owner[s])
        .collect();
    let mut a = vec![vec![0.0; total]; total];
    for u in 0..total {
        let j = owner[u];
        let q = if j + 1 == n { 1.0 } else { p.stay[j] };
        let forward = p.leak_mode == LeakMode::Forward;
        let keep = if forward && j + 1 == n {
            1.0
        } else {
            1.0 - p.leak
        };
        a[u][u] += keep * q;
        if u + 1 < total {
            a[u][u + 1] += keep * (1.0 - q);
        }
        for &f in &firsts {
            let target = owner[f];
            if !forward {
                a[u][f] += p.leak / n as f64;
            } else if target > j {
                a[u][f] += p.leak / (n - 1 - j) as f64;
            }
        }
    }
    (a, owner)
}

/// Reference implementation in the log domain over the stage chain (allocates; offline use
/// and tests): the filtered phase posteriors for a whole sequence of per-phase
/// log-likelihoods.
pub fn log_forward(p: &FilterParams, log_lik: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let n = p.stay.len();
    let (a, owner) = stage_matrix(p);
    let total = owner.len();
    let log_a: Vec<Vec<f64>> = a
        .iter()
        .map(|row| row.iter().map(|x| x.ln()).collect())
        .collect();
    let mut out = Vec::with_capacity(log_lik.len());
    let mut log_alpha: Vec<f64> = (0..total)
        .map(|s| {
            if s == 0 || owner[s - 1] != owner[s] {
                p.initial[owner[s]].ln()
            } else {
                f64::NEG_INFINITY
            }
        })
        .collect();
    for (t, ll) in log_lik.iter().enumerate() {
        let best = ll.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        let ll: Vec<f64> = ll
            .iter()
            .map(|&l| match p.floor {
                Some(c) if l > f64::NEG_INFINITY => l.max(best - c),
                _ => l,
            })
            .collect();
        let pred: Vec<f64> = if t == 0 {
            log_alpha.clone()
        } else {
            (0..total)
                .map(|v| {
                    let terms: Vec<f64> = (0..total).map(|u| log_alpha[u] + log_a[u][v]).collect();
                    log_sum_exp(&terms)
                })
                .collect()
        };
        let un: Vec<f64> = (0..total)
            .map(|s| pred[s] + p.tempering * ll[owner[s]])
            .collect();
        let z = log_sum_exp(&un);
        log_alpha = un.iter().map(|x| x - z).collect();
        let mut phase = vec![0.0; n];
        for s in 0..total {
            phase[owner[s]] += (log_alpha[s]).exp();
        }
        out.push(phase);
    }
    out
}

/// `ln Σ exp(x_i)`, stable; `-inf` for an empty slice or all `-inf`.
pub fn log_sum_exp(xs: &[f64]) -> f64 {
    let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return max;
    }
    max + xs.iter().map(|x| (x - max).exp()).sum::<f64>().ln()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn params(n: usize, rng: &mut ChaCha8Rng) -> FilterParams {
        let stay: Vec<f64> = (0..n).map(|_| rng.random_range(0.3..0.95)).collect();
        let mut initial: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
        let s: f64 = initial.iter().sum();
        initial.iter_mut().for_each(|x| *x /= s);
        FilterParams {
            stay,
            stages: vec![],
            stage_cap: 1,
            leak_mode: LeakMode::Any,
            leak: rng.random_range(0.001..0.2),
            tempering: rng.random_range(0.1..1.0),
            // Half the cases with a floor that binds for some of the test log-likelihoods.
            floor: (rng.random_range(0..2) == 1).then(|| rng.random_range(0.5..6.0)),
            initial,
        }
    }

    /// The definition of the floor, for the brute forces: `max(l, best − C)` per sample.
    fn floored(p: &FilterParams, ll: &[Vec<f64>]) -> Vec<Vec<f64>> {
        ll.iter()
            .map(|row| {
                let best = row.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
                row.iter()
                    .map(|&l| p.floor.map_or(l, |c| l.max(best - c)))
                    .collect()
            })
            .collect()
    }

    fn staged(n: usize, max_stages: u32, rng: &mut ChaCha8Rng) -> FilterParams {
        let mut p = params(n, rng);
        p.stages = (0..n).map(|_| rng.random_range(1..=max_stages)).collect();
        p.stage_cap = max_stages;
        if rng.random_range(0..2) == 1 {
            p.leak_mode = LeakMode::Forward;
        }
        p
    }

    /// Filtered phase posteriors by summing over all S^T stage paths.
    fn brute_force_stages(p: &FilterParams, ll: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let ll = &floored(p, ll);
        let n = p.stay.len();
        let (a, owner) = stage_matrix(p);
        let total = owner.len();
        let init: Vec<f64> = (0..total)
            .map(|s| {
                if s == 0 || owner[s - 1] != owner[s] {
                    p.initial[owner[s]]
                } else {
                    0.0
                }
            })
            .collect();
        let mut out = Vec::new();
        for t in 0..ll.len() {
            let len = t + 1;
            let mut mass = vec![0.0; n];
            for code in 0..total.pow(len as u32) {
                let mut c = code;
                let path: Vec<usize> = (0..len)
                    .map(|_| {
                        let s = c % total;
                        c /= total;
                        s
                    })
                    .collect();
                let e = |k: usize, s: usize| (p.tempering * ll[k][owner[s]]).exp();
                let mut w = init[path[0]] * e(0, path[0]);
                for k in 1..len {
                    w *= a[path[k - 1]][path[k]] * e(k, path[k]);
                }
                mass[owner[path[len - 1]]] += w;
            }
            let z: f64 = mass.iter().sum();
            out.push(mass.iter().map(|m| m / z).collect());
        }
        out
    }

    /// Filtered posterior at every time by summing over all N^T state paths.
    fn brute_force(p: &FilterParams, ll: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let ll = &floored(p, ll);
        let n = p.stay.len();
        let tr = Transition::new(&p.stay, p.leak);
        let mut out = Vec::new();
        for t in 0..ll.len() {
            let len = t + 1;
            let mut mass = vec![0.0; n];
            let total_paths = n.pow(len as u32);
            for code in 0..total_paths {
                let mut c = code;
                let path: Vec<usize> = (0..len)
                    .map(|_| {
                        let s = c % n;
                        c /= n;
                        s
                    })
                    .collect();
                let mut w = p.initial[path[0]] * (p.tempering * ll[0][path[0]]).exp();
                for k in 1..len {
                    w *= tr.get(path[k - 1], path[k]) * (p.tempering * ll[k][path[k]]).exp();
                }
                mass[path[len - 1]] += w;
            }
            let z: f64 = mass.iter().sum();
            out.push(mass.iter().map(|m| m / z).collect());
        }
        out
    }

    #[test]
    fn stage_matrices_are_stochastic_and_forward_leaks_never_go_back() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        for _ in 0..20 {
            let p = staged(5, 4, &mut rng);
            let (a, owner) = stage_matrix(&p);
            for (u, row) in a.iter().enumerate() {
                let s: f64 = row.iter().sum();
                assert!((s - 1.0).abs() < 1e-12, "row {u} sums to {s}");
                if p.leak_mode == LeakMode::Forward {
                    for (v, &x) in row.iter().enumerate() {
                        assert!(owner[v] >= owner[u] || x == 0.0, "{u} -> {v}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_forward_leak_catches_up_but_never_goes_back() {
        for mode in [LeakMode::Forward, LeakMode::Any] {
            let mut p = FilterParams::default_for(3, 1e6);
            p.leak = 1e-3;
            p.leak_mode = mode;
            let mut f = ForwardFilter::new(&p);
            let mut out = [0.0; MAX_PHASES];
            // Phase 0 is ruled out (zero emission), the evidence is for the last phase: it is
            // reached through the leak, skipping phase 1.
            for _ in 0..20 {
                f.step(&[f64::NEG_INFINITY, -20.0, 0.0], &mut out);
            }
            assert!(out[2] > 0.99 && out[0] == 0.0, "{mode}: {out:?}");
            // Then evidence for phase 0: only the leak to any phase can go back there.
            for _ in 0..40 {
                f.step(&[0.0, -20.0, -20.0], &mut out);
            }
            match mode {
                LeakMode::Forward => assert!(out[2] > 0.99 && out[0] == 0.0, "{out:?}"),
                LeakMode::Any => assert!(out[0] > 0.99, "{out:?}"),
            }
        }
    }

    #[test]
    fn left_phases_decay_to_zero_not_into_subnormals() {
        let mut p = FilterParams::default_for(3, 100.0);
        p.stages = vec![4, 4, 1];
        p.leak = 1e-9;
        p.leak_mode = LeakMode::Forward;
        p.tempering = 1.0;
        let mut f = ForwardFilter::new(&p);
        let mut out = [0.0; MAX_PHASES];
        // Slow decay (e^-0.5 per sample), so without the flush the left phases would sit in
        // the subnormal range for tens of samples.
        for t in 0..3000 {
            f.step(&[-0.5, -0.5, 0.0], &mut out);
            assert!(
                f.alpha.iter().all(|&v| v == 0.0 || v.is_normal()),
                "t={t}: {:?}",
                f.alpha
            );
            assert!(
                f.belief.iter().all(|&v| v == 0.0 || v.is_normal()),
                "t={t}: {:?}",
                f.belief
            );
        }
        assert!(out[2] > 0.999);
        assert!(f.alpha[..8].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn transition_rows_sum_to_one() {
        let t = Transition::new(&[0.9, 0.5, 0.99], 0.01);
        for i in 0..3 {
            let s: f64 = (0..3).map(|j| t.get(i, j)).sum();
            assert!((s - 1.0).abs() < 1e-12, "row {i} sums to {s}");
        }
        // Left to right: going back only through the leak.
        assert!((t.get(1, 0) - 0.01 / 3.0).abs() < 1e-15);
        assert!((t.get(2, 2) - (0.99 + 0.01 / 3.0)).abs() < 1e-12);
    }

    #[test]
    fn recursion_matches_brute_force_over_all_paths() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for n in 2..=4 {
            for _ in 0..5 {
                let p = params(n, &mut rng);
                let ll: Vec<Vec<f64>> = (0..6)
                    .map(|_| (0..n).map(|_| rng.random_range(-8.0..0.0)).collect())
                    .collect();
                let bf = brute_force(&p, &ll);
                let lf = log_forward(&p, &ll);
                let mut f = ForwardFilter::new(&p);
                let mut out = [0.0; MAX_PHASES];
                for t in 0..ll.len() {
                    assert!(f.step(&ll[t], &mut out));
                    for j in 0..n {
                        assert!((out[j] - bf[t][j]).abs() < 1e-10, "n={n} t={t} j={j}");
                        assert!((lf[t][j] - bf[t][j]).abs() < 1e-10, "log n={n} t={t} j={j}");
                    }
                    let s: f64 = out[..n].iter().sum();
                    assert!((s - 1.0).abs() < 1e-12);
                }
            }
        }
    }

    /// With one stage per phase the filter takes its own prediction code; it gives the chain
    /// code's bits, with both leak modes, through missing samples and a reset.
    #[test]
    fn single_stages_match_the_chain_code() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        for n in 1..=MAX_PHASES {
            for mode in [LeakMode::Any, LeakMode::Forward] {
                let mut p = params(n, &mut rng);
                p.leak_mode = mode;
                let mut fast = ForwardFilter::new(&p);
                assert!(fast.single_stages);
                let mut chain = fast.clone();
                chain.single_stages = false;
                let (mut a, mut b) = ([0.0; MAX_PHASES], [0.0; MAX_PHASES]);
                for t in 0..400 {
                    let ll: Vec<f64> = (0..n).map(|_| rng.random_range(-30.0..0.0)).collect();
                    match t {
                        150 => {
                            fast.skip(7);
                            chain.skip(7);
                        }
                        300 => {
                            fast.reset();
                            chain.reset();
                        }
                        _ => {}
                    }
                    assert!(fast.step(&ll, &mut a));
                    assert!(chain.step(&ll, &mut b));
                    assert_eq!(
                        a.map(f64::to_bits),
                        b.map(f64::to_bits),
                        "n={n} {mode} t={t}"
                    );
                }
            }
        }
    }

    #[test]
    fn stage_chains_match_brute_force_and_the_log_domain_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        for n in 2..=3 {
            for _ in 0..6 {
                let mut p = staged(n, 3, &mut rng);
                // Keep the brute force small: at most 5 stages.
                while p.total_stages() > 5 {
                    p = staged(n, 3, &mut rng);
                }
                let ll: Vec<Vec<f64>> = (0..5)
                    .map(|_| (0..n).map(|_| rng.random_range(-8.0..0.0)).collect())
                    .collect();
                let bf = brute_force_stages(&p, &ll);
                let lf = log_forward(&p, &ll);
                let mut f = ForwardFilter::new(&p);
                assert_eq!(f.n_stages(), p.total_stages());
                let mut out = [0.0; MAX_PHASES];
                for t in 0..ll.len() {
                    assert!(f.step(&ll[t], &mut out));
                    for j in 0..n {
                        assert!((out[j] - bf[t][j]).abs() < 1e-10, "n={n} t={t} j={j}");
                        assert!((lf[t][j] - bf[t][j]).abs() < 1e-10, "log n={n} t={t} j={j}");
                    }
                }
            }
        }
        // Longer chains against the reference only.
        for _ in 0..4 {
            let p = staged(5, 12, &mut rng);
            let ll: Vec<Vec<f64>> = (0..40)
                .map(|_| (0..5).map(|_| rng.random_range(-30.0..0.0)).collect())
                .collect();
            let lf = log_forward(&p, &ll);
            let mut f = ForwardFilter::new(&p);
            let mut out = [0.0; MAX_PHASES];
            for t in 0..ll.len() {
                assert!(f.step(&ll[t], &mut out));
                let s: f64 = out[..5].iter().sum();
                assert!((s - 1.0).abs() < 1e-12);
                for j in 0..5 {
                    assert!((out[j] - lf[t][j]).abs() < 1e-9, "t={t} j={j}");
                }
            }
        }
    }

    #[test]
    fn chains_match_duration_moments_and_hold_a_phase_for_its_duration() {
        let (mean, var) = ([400.0, 200.0, 300.0], [1600.0, 900.0, 0.0]);
        let (stages, stay) = chain_from_durations(&mean, &var, 4096);
        // r = mu^2 / (var + mu); the last phase is absorbing with one stage.
        assert_eq!(stages, vec![80, 36, 1]);
        for j in 0..2 {
            let (r, q) = (f64::from(stages[j]), stay[j]);
            // A sum of r geometric waits: mean r / (1 - q), variance r q / (1 - q)^2.
            assert!((r / (1.0 - q) - mean[j]).abs() < 1e-9);
            let v = r * q / (1.0 - q).powi(2);
            assert!((v - var[j]).abs() / var[j] < 0.05, "phase {j}: {v}");
        }
        // The cap limits the stages; one stage is the geometric filter.
        let (capped, _) = chain_from_durations(&mean, &var, 8);
        assert_eq!(capped, vec![8, 8, 1]);
        let (geo, geo_stay) = chain_from_durations(&mean, &var, 1);
        assert_eq!(geo, vec![1, 1, 1]);
        assert_eq!(geo_stay, stay_from_durations(&mean));
        // Without evidence, a chain keeps the first phase for most of its duration; a
        // geometric duration has lost 40 % of the mass by half the mean.
        let belief_at = |stages: Vec<u32>, stay: Vec<f64>, t: usize| {
            let p = FilterParams {
                stay,
                stages,
                stage_cap: 4096,
                leak: 1e-9,
                leak_mode: LeakMode::Any,
                tempering: 1.0,
                floor: None,
                initial: start_in_first(3),
            };
            let mut f = ForwardFilter::new(&p);
            let mut out = [0.0; MAX_PHASES];
            for _ in 0..t {
                f.step(&[0.0; 3], &mut out);
            }
            out[0]
        };
        assert!(belief_at(stages.clone(), stay.clone(), 200) > 0.99);
        let g = belief_at(geo, geo_stay, 200);
        assert!((g - (1.0f64 - 1.0 / 400.0).powi(199)).abs() < 1e-6, "{g}");
        // ... and has left it well after.
        assert!(belief_at(stages, stay, 600) < 0.01);
    }

    #[test]
    fn skip_equals_steps_with_flat_evidence() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let p = params(5, &mut rng);
        let ll = [-1.0, -2.0, -0.5, -3.0, -1.5];
        let flat = [0.0; 5];
        let mut staged = p.clone();
        staged.stages = vec![3, 1, 5, 2, 4];
        staged.leak_mode = LeakMode::Forward;
        for (p, missing) in [1u32, 2, 3, 7, 64, 1000]
            .into_iter()
            .flat_map(|m| [(&p, m), (&staged, m)])
        {
            let mut a = ForwardFilter::new(p);
            let mut b = ForwardFilter::new(p);
            let mut oa = [0.0; MAX_PHASES];
            let mut ob = [0.0; MAX_PHASES];
            a.step(&ll, &mut oa);
            b.step(&ll, &mut ob);
            a.skip(missing);
            for _ in 0..missing {
                // Equal log-likelihoods carry no evidence: a pure prediction step.
                b.step(&flat, &mut ob);
            }
            a.step(&ll, &mut oa);
            b.step(&ll, &mut ob);
            for j in 0..5 {
                assert!((oa[j] - ob[j]).abs() < 1e-9, "missing={missing} j={j}");
            }
        }
        // Skipping before the first sample: the first lost sample is drawn from `initial`.
        let mut a = ForwardFilter::new(&p);
        let mut b = ForwardFilter::new(&p);
        let (mut oa, mut ob) = ([0.0; MAX_PHASES], [0.0; MAX_PHASES]);
        a.skip(3);
        for _ in 0..3 {
            b.step(&flat, &mut ob);
        }
        a.step(&ll, &mut oa);
        b.step(&ll, &mut ob);
        for j in 0..5 {
            assert!((oa[j] - ob[j]).abs() < 1e-12);
        }
    }

    #[test]
    fn non_finite_evidence_leaves_state_untouched() {
        let p = FilterParams::default_for(3, 50.0);
        let mut f = ForwardFilter::new(&p);
        let mut out = [0.0; MAX_PHASES];
        assert!(f.step(&[-1.0, -2.0, -3.0], &mut out));
        let before = f.belief().to_vec();
        assert!(!f.step(&[f64::NAN, f64::NEG_INFINITY, f64::NAN], &mut out));
        assert_eq!(f.belief(), &before[..]);
        // One NaN among finite values is a zero emission for that phase only.
        assert!(f.step(&[f64::NAN, -2.0, -3.0], &mut out));
        assert_eq!(out[0], 0.0);
    }

    /// The case the floor is for: the next phase's mixture rules out every sample by 390 nats
    /// (the run left its training range). Without a floor the filter never leaves the previous
    /// phase; with `C = 5` each sample weighs `τ C = 0.05` nats, less than what staying in the
    /// last stage of a chain long over costs (`−ln 0.9`), so the durations move it on. Evidence
    /// within the floor decides exactly as before.
    #[test]
    fn floor_lets_durations_overrule_a_persistent_veto() {
        let p = |floor| FilterParams {
            stay: vec![0.9, 0.9],
            stages: vec![4, 1],
            stage_cap: 4,
            leak: 1e-9,
            leak_mode: LeakMode::Forward,
            tempering: 0.01,
            floor,
            initial: start_in_first(2),
        };
        let last = |p: FilterParams, ll: [f64; 2]| {
            let mut f = ForwardFilter::new(&p);
            let mut out = [0.0; MAX_PHASES];
            for _ in 0..400 {
                assert!(f.step(&ll, &mut out));
            }
            out[1]
        };
        assert!(last(p(None), [-10.0, -400.0]) < 0.01);
        assert!(last(p(Some(5.0)), [-10.0, -400.0]) > 0.999);
        // Within the floor nothing changes.
        assert_eq!(
            last(p(None), [-10.0, -12.0]).to_bits(),
            last(p(Some(5.0)), [-10.0, -12.0]).to_bits()
        );
        let mut bad = p(Some(-1.0));
        assert_eq!(bad.check(2).unwrap_err().0, "filter.floor");
        bad.floor = Some(f64::NAN);
        assert_eq!(bad.check(2).unwrap_err().0, "filter.floor");
    }

    #[test]
    fn recovers_through_the_leak() {
        let p = FilterParams {
            stay: vec![0.99, 0.99, 0.99],
            stages: vec![],
            stage_cap: 1,
            leak: 1e-3,
            leak_mode: LeakMode::Any,
            tempering: 1.0,
            floor: None,
            initial: vec![0.0, 0.0, 1.0],
        };
        let mut f = ForwardFilter::new(&p);
        let mut out = [0.0; MAX_PHASES];
        // Strong evidence for phase 0 while the belief says "last phase" (absorbing).
        for _ in 0..20 {
            f.step(&[0.0, -20.0, -20.0], &mut out);
        }
        assert!(out[0] > 0.99, "{out:?}");
    }

    #[test]
    fn check_names_the_field() {
        let mut p = FilterParams::default_for(3, 10.0);
        p.leak = 0.9;
        assert_eq!(p.check(3).unwrap_err().0, "filter.leak");
        let mut p = FilterParams::default_for(3, 10.0);
        p.stay[1] = 1.0;
        assert_eq!(p.check(3).unwrap_err().0, "filter.stay[1]");
        let p = FilterParams::default_for(3, 10.0);
        assert_eq!(p.check(4).unwrap_err().0, "filter.stay");
        let mut p = FilterParams::default_for(3, 10.0);
        p.stages = vec![1, 0, 1];
        assert_eq!(p.check(3).unwrap_err().0, "filter.stages[1]");
        p.stages = vec![1, 2];
        assert_eq!(p.check(3).unwrap_err().0, "filter.stages");
        p.stages = vec![];
        assert!(p.check(3).is_ok(), "no stages: one per phase");
        assert!(FilterParams::default_for(4, 10.0).check(4).is_ok());
    }
}
