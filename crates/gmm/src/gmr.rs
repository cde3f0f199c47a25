//! Gaussian mixture regression: the conditional of a joint mixture given some of its dimensions.
//!
//! For input block `I` and output block `O` of each component,
//! `p(o | i) = sum_k h_k(i) N(o; mu_O + A_k (i - mu_I), Sigma_OO - A_k Sigma_IO)` with
//! `A_k = Sigma_OI Sigma_II^-1` and `h_k(i) ∝ w_k N(i; mu_I, Sigma_II)`.
//! The predicted mean is `sum h_k m_k`, the covariance the mixture's total covariance
//! `sum h_k (C_k + m_k m_k^T) - m m^T`.

use nalgebra::DMatrix;

use crate::error::GmmError;
use crate::linalg::{self, exp_nonpos};
use crate::model::Gmm;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// A mixture conditioned on chosen input dimensions; `predict` does not allocate.
#[derive(Clone, Debug)]
pub struct Gmr {
    input_dims: Vec<usize>,
    output_dims: Vec<usize>,
    k: usize,
    mu_in: Vec<f64>,
    mu_out: Vec<f64>,
    /// `k x do x di` regression matrices.
    a: Vec<f64>,
    /// `k x do x do` conditional covariances.
    cond: Vec<f64>,
    /// `k x di x di` upper precision factors of the input blocks.
    u_in: Vec<f64>,
    log_norm: Vec<f64>,
    lp: Vec<f64>,
    m: Vec<f64>,
    diff: Vec<f64>,
}

impl Gmr {
    /// Conditions `model` on `input_dims` (distinct, in range, not all dimensions); the outputs
    /// are the remaining dimensions in increasing order.
    ///
    /// # Errors
    /// [`GmmError::InvalidParam`] for bad dimensions, [`GmmError::Conditioning`] if an input
    /// block is not positive definite.
    pub fn new(model: &Gmm, input_dims: &[usize]) -> Result<Gmr, GmmError> {
        let d = model.dim();
        let bad = |expected| GmmError::InvalidParam {
            name: "input_dims",
            value: format!("{input_dims:?}"),
            expected,
        };
        if input_dims.is_empty() || input_dims.len() >= d {
            return Err(bad("between 1 and dim - 1 input dimensions"));
        }
        for (i, &a) in input_dims.iter().enumerate() {
            if a >= d {
                return Err(bad("indices below the model dimension"));
            }
            if input_dims[..i].contains(&a) {
                return Err(bad("distinct indices"));
            }
        }
        let output_dims: Vec<usize> = (0..d).filter(|i| !input_dims.contains(i)).collect();
        let (di, dout, k) = (input_dims.len(), output_dims.len(), model.n_components());
        let mut g = Gmr {
            input_dims: input_dims.to_vec(),
            output_dims: output_dims.clone(),
            k,
            mu_in: Vec::with_capacity(k * di),
            mu_out: Vec::with_capacity(k * dout),
            a: Vec::with_capacity(k * dout * di),
            cond: Vec::with_capacity(k * dout * dout),
            u_in: Vec::with_capacity(k * di * di),
            log_norm: Vec::with_capacity(k),
            lp: vec![0.0; k],
            m: vec![0.0; k * dout],
            diff: vec![0.0; di],
        };
        for c in 0..k {
            let mu = model.component_mean(c);
            let s = model.component_covariance(c);
            let sub = |rows: &[usize], cols: &[usize]| {
                DMatrix::from_fn(rows.len(), cols.len(), |r, q| s[rows[r] * d + cols[q]])
            };
            let s_ii = sub(input_dims, input_dims);
            let s_io = sub(input_dims, &output_dims);
            let s_oo = sub(&output_dims, &output_dims);
            let chol = s_ii.clone().cholesky().ok_or(GmmError::Conditioning {
                component: c,
                problem: "input covariance block is not positive definite",
            })?;
            let at = chol.solve(&s_io); // Sigma_II^-1 Sigma_IO = A^T
            let cond = &s_oo - at.transpose() * &s_io;
            let flat: Vec<f64> = (0..di)
                .flat_map(|r| (0..di).map(move |q| (r, q)))
                .map(|(r, q)| s_ii[(r, q)])
                .collect();
            let u = linalg::prec_chol_from_cov(di, &flat).ok_or(GmmError::Conditioning {
                component: c,
                problem: "input covariance block is not positive definite",
            })?;
            let log_det: f64 = (0..di).map(|i| u[i * di + i].ln()).sum();
            g.mu_in.extend(input_dims.iter().map(|&i| mu[i]));
            g.mu_out.extend(output_dims.iter().map(|&i| mu[i]));
            for r in 0..dout {
                for q in 0..di {
                    g.a.push(at[(q, r)]);
                }
            }
            for r in 0..dout {
                for q in 0..dout {
                    g.cond.push(0.5 * (cond[(r, q)] + cond[(q, r)]));
                }
            }
            g.u_in.extend(u);
            g.log_norm
                .push(model.weights()[c].ln() - 0.5 * di as f64 * LN_2PI + log_det);
        }
        Ok(g)
    }

    /// Input dimensions (as given).
    pub fn input_dims(&self) -> &[usize] {
        &self.input_dims
    }

    /// Output dimensions (the rest, increasing).
    pub fn output_dims(&self) -> &[usize] {
        &self.output_dims
    }

    /// Conditional mean (and, if asked, the `do x do` row-major covariance) for `input`.
    ///
    /// # Errors
    /// [`GmmError::Length`] for a wrong slice length, [`GmmError::NonFiniteInput`] for NaN or
    /// infinite input. Neither allocates.
    pub fn predict(
        &mut self,
        input: &[f64],
        mean_out: &mut [f64],
        cov_out: Option<&mut [f64]>,
    ) -> Result<(), GmmError> {
        self.predict_with_density(input, mean_out, cov_out)
            .map(|_| ())
    }

    /// As [`Gmr::predict`], also returning the log marginal density of the input, `ln p(i)`.
    ///
    /// # Errors
    /// As [`Gmr::predict`].
    pub fn predict_with_density(
        &mut self,
        input: &[f64],
        mean_out: &mut [f64],
        cov_out: Option<&mut [f64]>,
    ) -> Result<f64, GmmError> {
        let (di, dout, k) = (self.input_dims.len(), self.output_dims.len(), self.k);
        if input.len() != di {
            return Err(GmmError::Length {
                what: "input",
                expected: di,
                got: input.len(),
            });
        }
        if mean_out.len() != dout {
            return Err(GmmError::Length {
                what: "mean_out",
                expected: dout,
                got: mean_out.len(),
            });
        }
        if let Some(c) = &cov_out
            && c.len() != dout * dout
        {
            return Err(GmmError::Length {
                what: "cov_out",
                expected: dout * dout,
                got: c.len(),
            });
        }
        if let Some(i) = input.iter().position(|v| !v.is_finite()) {
            return Err(GmmError::NonFiniteInput { index: i });
        }
        for c in 0..k {
            for i in 0..di {
                self.diff[i] = input[i] - self.mu_in[c * di + i];
            }
            let u = &self.u_in[c * di * di..(c + 1) * di * di];
            let mut q = 0.0;
            for j in 0..di {
                let mut y = 0.0;
                for i in 0..=j {
                    y += self.diff[i] * u[i * di + j];
                }
                q += y * y;
            }
            self.lp[c] = self.log_norm[c] - 0.5 * q;
            for r in 0..dout {
                let a = &self.a[(c * dout + r) * di..(c * dout + r + 1) * di];
                self.m[c * dout + r] = self.mu_out[c * dout + r] + linalg::dot(a, &self.diff);
            }
        }
        let mx = self.lp.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        let mut s = 0.0;
        for v in self.lp.iter_mut() {
            *v = exp_nonpos(*v - mx);
            s += *v;
        }
        let inv = 1.0 / s;
        self.lp.iter_mut().for_each(|v| *v *= inv);
        mean_out.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..k {
            let h = self.lp[c];
            for r in 0..dout {
                mean_out[r] += h * self.m[c * dout + r];
            }
        }
        if let Some(cov) = cov_out {
            cov.iter_mut().for_each(|v| *v = 0.0);
            for c in 0..k {
                let h = self.lp[c];
                for r in 0..dout {
                    let dr = self.m[c * dout + r] - mean_out[r];
                    for q in 0..dout {
                        let dq = self.m[c * dout + q] - mean_out[q];
                        cov[r * dout + q] += h * (self.cond[(c * dout + r) * dout + q] + dr * dq);
                    }
                }
            }
        }
        Ok(mx + s.ln())
    }
}
