//! numpy's legacy `RandomState` (MT19937), as far as the k-means++ initialisation draws from it,
//! so that a seed means what `random_state=seed` means to scikit-learn: the same initial centres,
//! hence (EM being step for step the same) the same local optimum.

use rand_mt::Mt;

/// The draws scikit-learn's `_kmeans_plusplus` makes, bit for bit as numpy 2 makes them.
pub(crate) struct RandomState(Mt);

impl RandomState {
    /// `RandomState(seed)`: MT19937's `init_genrand` for seeds below 2^32, as numpy does for an
    /// integer seed. numpy refuses larger seeds; here they seed by key (`init_by_array` of the
    /// low and high words), which is what numpy does for the array `[lo, hi]`.
    pub(crate) fn new(seed: u64) -> RandomState {
        match u32::try_from(seed) {
            Ok(s) => RandomState(Mt::new(s)),
            Err(_) => RandomState(Mt::new_with_key([seed as u32, (seed >> 32) as u32])),
        }
    }

    /// `random_sample()`: a double in [0, 1) from two 32-bit draws (27 + 26 bits).
    pub(crate) fn random_sample(&mut self) -> f64 {
        let a = self.0.next_u32() >> 5;
        let b = self.0.next_u32() >> 6;
        (f64::from(a) * 67_108_864.0 + f64::from(b)) / 9_007_199_254_740_992.0
    }

    /// `choice(n, p=ones(n) / n)`: numpy's cumulative distribution (a running sum of `1/n`,
    /// divided by its last value) searched for one uniform draw, side right. Not `floor(u n)`:
    /// the rounding of the running sum decides the boundaries.
    pub(crate) fn choice_uniform(&mut self, n: usize) -> usize {
        let p = 1.0 / n as f64;
        let mut total = 0.0;
        for _ in 0..n {
            total += p;
        }
        let u = self.random_sample();
        let mut cum = 0.0;
        for i in 0..n {
            cum += p;
            if cum / total > u {
                return i;
            }
        }
        n - 1
    }

    /// Skips what one k-means++ initialisation of `k` centres with `trials` local trials draws
    /// (one choice, then `trials` uniforms per further centre): restart `r` of a fit starts
    /// where scikit-learn's `n_init` loop would, after restarts `0..r`.
    pub(crate) fn skip_kmeans_init(&mut self, k: usize, trials: usize) {
        for _ in 0..1 + k.saturating_sub(1) * trials {
            self.random_sample();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::RandomState;

    /// Printed by numpy 2.4.6: `r = np.random.RandomState(s); r.random_sample(3),
    /// r.choice(1400, p=np.ones(1400) / 1400), r.uniform(size=2)`.
    #[test]
    fn draws_are_numpys() {
        let cases: [(u64, [f64; 3], usize, [f64; 2]); 3] = [
            (
                0,
                [0.5488135039273248, 0.7151893663724195, 0.6027633760716439],
                762,
                [0.4236547993389047, 0.6458941130666561],
            ),
            (
                12345,
                [0.9296160928171479, 0.3163755545817859, 0.18391881167709445],
                286,
                [0.5677250290816866, 0.5955447029792516],
            ),
            (
                4_294_967_295,
                [0.0976320289940138, 0.9123828453026218, 0.78903530185164],
                1092,
                [0.01793967398674523, 0.9695059322147525],
            ),
        ];
        for (seed, first, choice, after) in cases {
            let mut r = RandomState::new(seed);
            for v in first {
                assert_eq!(r.random_sample(), v, "seed {seed}");
            }
            assert_eq!(r.choice_uniform(1400), choice, "seed {seed}");
            for v in after {
                assert_eq!(r.random_sample(), v, "seed {seed}");
            }
        }
    }

    #[test]
    fn skipping_an_init_lands_where_drawing_it_would() {
        let mut a = RandomState::new(7);
        let mut b = RandomState::new(7);
        a.skip_kmeans_init(5, 3);
        b.choice_uniform(100);
        for _ in 0..4 * 3 {
            b.random_sample();
        }
        assert_eq!(a.random_sample(), b.random_sample());
        // Seeds past 32 bits are accepted and differ from their low word.
        let (mut lo, mut wide) = (RandomState::new(3), RandomState::new(3 + (1 << 32)));
        assert_ne!(lo.random_sample(), wide.random_sample());
    }
}
