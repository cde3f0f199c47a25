//! F/T sensor model: white noise, bias random walk, 2nd-order Butterworth low-pass, quantisation.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Force quantum (N) and torque quantum (N m), as in the bundled logs.
pub(crate) const QUANT_F: f64 = 1.0 / 160.0;
pub(crate) const QUANT_T: f64 = 1.0 / 8000.0;

/// Direct-form-II-transposed biquad, bilinear Butterworth low-pass.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Biquad {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
    z1: f64,
    z2: f64,
}

impl Biquad {
    pub(crate) fn lowpass(fc: f64, fs: f64) -> Biquad {
        let k = (std::f64::consts::PI * fc / fs).tan();
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let norm = 1.0 / (1.0 + k / q + k * k);
        let b0 = k * k * norm;
        Biquad {
            b0,
            b1: 2.0 * b0,
            b2: b0,
            a1: 2.0 * (k * k - 1.0) * norm,
            a2: (1.0 - k / q + k * k) * norm,
            z1: 0.0,
            z2: 0.0,
        }
    }

    /// Starts the filter in steady state at `x` (no start-up transient).
    pub(crate) fn prime(&mut self, x: f64) {
        // Steady state of DF-II-T with unity DC gain: y = x.
        self.z1 = x - self.b0 * x;
        self.z2 = self.b2 * x - self.a2 * x;
    }

    pub(crate) fn step(&mut self, x: f64) -> f64 {
        let y = self.b0 * x + self.z1;
        self.z1 = self.b1 * x - self.a1 * y + self.z2;
        self.z2 = self.b2 * x - self.a2 * y;
        y
    }
}

/// Six-channel sensor running at the physics rate.
#[derive(Clone, Debug)]
pub(crate) struct Sensor {
    filters: [Biquad; 6],
    bias: [f64; 6],
    sigma_fine: [f64; 6],
    drift_step: [f64; 6],
    primed: bool,
}

impl Sensor {
    /// `sig_f`, `sig_t`: white noise std as seen after the low-pass (N, N m).
    /// `drift_*`: random-walk intensity (unit/√s).
    pub(crate) fn new(
        fs: f64,
        f_lp: f64,
        sig_f: f64,
        sig_t: f64,
        drift_f: f64,
        drift_t: f64,
    ) -> Sensor {
        // Equivalent noise bandwidth of a 2nd-order Butterworth ≈ 1.11·fc; scale the fine-rate
        // white noise so the filtered std equals the requested one, whatever the rate.
        let enbw = 1.11 * f_lp;
        let gain = (0.5 * fs / enbw).sqrt();
        let dt = 1.0 / fs;
        let mut sigma_fine = [0.0; 6];
        let mut drift_step = [0.0; 6];
        for c in 0..6 {
            let (s, d) = if c < 3 {
                (sig_f, drift_f)
            } else {
                (sig_t, drift_t)
            };
            sigma_fine[c] = s * gain;
            drift_step[c] = d * dt.sqrt();
        }
        Sensor {
            filters: [Biquad::lowpass(f_lp, fs); 6],
            bias: [0.0; 6],
            sigma_fine,
            drift_step,
            primed: false,
        }
    }

    /// One physics step: true wrench in, filtered (unquantised) reading out.
    pub(crate) fn step(&mut self, w: &[f64; 6], rng: &mut ChaCha8Rng) -> [f64; 6] {
        if !self.primed {
            for (f, &x) in self.filters.iter_mut().zip(w) {
                f.prime(x);
            }
            self.primed = true;
        }
        let mut out = [0.0; 6];
        for c in 0..6 {
            let n: f64 = rng.sample(StandardNormal);
            let d: f64 = rng.sample(StandardNormal);
            self.bias[c] += self.drift_step[c] * d;
            out[c] = self.filters[c].step(w[c] + self.bias[c] + self.sigma_fine[c] * n);
        }
        out
    }
}

/// Rounds to the sensor's resolution.
pub(crate) fn quantise(w: &[f64; 6]) -> [f64; 6] {
    let mut o = [0.0; 6];
    for c in 0..6 {
        let q = if c < 3 { QUANT_F } else { QUANT_T };
        o[c] = (w[c] / q).round() * q;
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowpass_has_unity_dc_gain_and_attenuates() {
        let mut f = Biquad::lowpass(25.0, 2000.0);
        let mut y = 0.0;
        for _ in 0..4000 {
            y = f.step(1.0);
        }
        assert!((y - 1.0).abs() < 1e-9);
        let mut f = Biquad::lowpass(25.0, 2000.0);
        let mut peak: f64 = 0.0;
        for i in 0..4000 {
            let x = (2.0 * std::f64::consts::PI * 250.0 * i as f64 / 2000.0).sin();
            let y = f.step(x);
            if i > 2000 {
                peak = peak.max(y.abs());
            }
        }
        // 250 Hz is a decade above 25 Hz: −40 dB for a 2nd-order filter.
        assert!(peak < 0.012, "{peak}");
    }

    #[test]
    fn primed_filter_starts_in_steady_state() {
        let mut f = Biquad::lowpass(25.0, 2000.0);
        f.prime(3.0);
        assert!((f.step(3.0) - 3.0).abs() < 1e-12);
    }
}
