//! Small numeric building blocks: a vectorisable `exp`, reductions with several accumulators
//! (so LLVM can use SIMD without fast-math), and the Cholesky factorisations EM needs.

use nalgebra::DMatrix;

/// `exp(x)` for `x <= 0` (accurate to a few ulp; returns 0 below -708, where `exp` underflows).
///
/// Written without branches or integer conversions so that loops over it vectorise; the libm
/// call would not. Inputs above 0 are clamped to 0 (callers pass `x - max`).
#[inline(always)]
pub(crate) fn exp_nonpos(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000); // fdlibm ln2_hi (32 significant bits)
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76); // ln2 - ln2_hi
    // 1.5 * 2^52: adding it rounds to an integer held in the low mantissa bits.
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    // Compare-and-select rather than `clamp`, so loops over this vectorise; a NaN fails both
    // tests and passes through, as with `clamp`.
    let lo = if x < -708.0 { -708.0 } else { x };
    let xc = if lo > 0.0 { 0.0 } else { lo };
    let t = xc * LOG2E + MAGIC;
    let k = t - MAGIC;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    // Taylor series of degree 12 on |r| <= ln2/2: truncation error below 2e-16.
    let mut p: f64 = 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    let ki = (t.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
    let scale = f64::from_bits((ki.wrapping_add(1023) as u64) << 52);
    let v = p * scale;
    if x < -708.0 { 0.0 } else { v }
}

/// `2^k p(r)` of [`exp_nonpos`] by Estrin's scheme instead of Horner's: the same range reduction
/// and degree-12 polynomial with about half the dependent steps, which is what a few
/// exponentials per sample wait on; the result may differ from [`exp_nonpos`] in the last bit.
/// Wrong below −708 (callers zero it there) and NaN for NaN.
#[inline(always)]
fn exp_estrin_core(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    // c[i] = 1 / i!
    const C: [f64; 13] = [
        1.0,
        1.0,
        0.5,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
    ];
    // Compare-and-select rather than `clamp` (whose NaN rule blocks vectorisation); a NaN
    // fails both tests and passes through, as with `clamp`.
    let v = if x < -708.0 { -708.0 } else { x };
    let xc = if v > 0.0 { 0.0 } else { v };
    let t = xc * LOG2E + MAGIC;
    let k = t - MAGIC;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let p0_3 = (C[0] + C[1] * r) + (C[2] + C[3] * r) * r2;
    let p4_7 = (C[4] + C[5] * r) + (C[6] + C[7] * r) * r2;
    let p8_12 = ((C[8] + C[9] * r) + (C[10] + C[11] * r) * r2) + C[12] * r4;
    let p = (p0_3 + p4_7 * r4) + p8_12 * r8;
    // `t`'s low 52 bits hold 2^51 + k, so adding 1023 and shifting left by 52 leaves exactly
    // the biased exponent k + 1023 (k >= -1021 here): 2^k without integer subtraction.
    p * f64::from_bits(t.to_bits().wrapping_add(1023) << 52)
}

/// [`exp_nonpos`] by Estrin's scheme, for a few values in straight-line code: below −708 a
/// branch skips the work (the padding lanes of a block are `-inf`), and independent calls
/// overlap in the pipeline.
#[inline(always)]
pub(crate) fn exp_nonpos_estrin(x: f64) -> f64 {
    if x < -708.0 { 0.0 } else { exp_estrin_core(x) }
}

/// [`exp_nonpos_estrin`] on four values at once, for loops over many: the "0 below −708" is a
/// bit mask instead of a branch, so the compiler vectorises the lanes (with the branch it kept
/// every lane scalar; the scorer at M = 20, 5 blocks, was about 20 % slower).
#[inline(always)]
pub(crate) fn exp_nonpos_lanes(x: [f64; 4]) -> [f64; 4] {
    // A plain loop, not `array::from_fn`: the closure is a separate function the inliner may
    // leave out of line, and then an AVX2 caller runs it in the baseline build.
    let mut out = [0.0; 4];
    for l in 0..4 {
        let keep = if x[l] < -708.0 { 0 } else { u64::MAX };
        out[l] = f64::from_bits(exp_estrin_core(x[l]).to_bits() & keep);
    }
    out
}

/// Sum with four accumulators (vectorises; order fixed, so results are deterministic).
#[inline]
pub(crate) fn sum(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = a.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..4 {
            acc[l] += c[l];
        }
    }
    let mut tail = 0.0;
    for v in rest {
        tail += v;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Dot product with four accumulators.
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * *y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Lower Cholesky factor `L` (row-major `d x d`) of a symmetric matrix, or `None` if it is not
/// positive definite.
pub(crate) fn cholesky_lower(d: usize, a: &[f64]) -> Option<Vec<f64>> {
    if a.len() != d * d || a.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let m = DMatrix::from_row_slice(d, d, a);
    let l = m.cholesky()?.l();
    let mut out = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..=i {
            out[i * d + j] = l[(i, j)];
        }
    }
    if out.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(out)
}

/// scikit-learn's precision Cholesky of a covariance: `U = L^-T` (upper triangular), so that
/// `(x - mu)^T Sigma^-1 (x - mu) = |U^T (x - mu)|^2`.
pub(crate) fn prec_chol_from_cov(d: usize, cov: &[f64]) -> Option<Vec<f64>> {
    let l = cholesky_lower(d, cov)?;
    let lm = DMatrix::from_row_slice(d, d, &l);
    let inv = lm.solve_lower_triangular(&DMatrix::identity(d, d))?;
    let mut u = vec![0.0; d * d];
    for i in 0..d {
        for j in i..d {
            // U = (L^-1)^T.
            u[i * d + j] = inv[(j, i)];
        }
    }
    if u.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(u)
}

/// An upper-triangular `U` with `U U^T = P` for a precision matrix `P`.
///
/// This is the Cholesky factor of `P` with rows and columns reversed (`U = J L J` where
/// `J P J = L L^T`), so the scorer keeps one triangular layout whether the model came from
/// covariances or from precisions.
pub(crate) fn upper_from_prec(d: usize, prec: &[f64]) -> Option<Vec<f64>> {
    if prec.len() != d * d {
        return None;
    }
    let mut rev = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            rev[i * d + j] = prec[(d - 1 - i) * d + (d - 1 - j)];
        }
    }
    let l = cholesky_lower(d, &rev)?;
    let mut u = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            u[i * d + j] = l[(d - 1 - i) * d + (d - 1 - j)];
        }
    }
    Some(u)
}

/// Covariance `(U U^T)^-1` from a precision factor: `Sigma = U^-T U^-1`.
pub(crate) fn cov_from_upper(d: usize, u: &[f64]) -> Option<Vec<f64>> {
    let um = DMatrix::from_row_slice(d, d, u);
    let inv = um.solve_upper_triangular(&DMatrix::identity(d, d))?; // U^-1
    let cov = inv.transpose() * &inv;
    let mut out = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            // Symmetrise exactly; the product is symmetric up to rounding.
            out[i * d + j] = 0.5 * (cov[(i, j)] + cov[(j, i)]);
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_lanes_match_libm_and_the_scalar_version() {
        let mut x: f64 = -750.0;
        while x <= 0.0 {
            let v = exp_nonpos_lanes([x, x * 0.5, x * 0.01, f64::NEG_INFINITY]);
            for (l, xl) in [x, x * 0.5, x * 0.01].into_iter().enumerate() {
                let (e, s) = (xl.exp(), exp_nonpos(xl));
                if xl < -708.0 {
                    assert_eq!(v[l], 0.0);
                } else {
                    assert!(
                        (v[l] - e).abs() <= 4.0 * f64::EPSILON * e,
                        "x={xl} {} {e}",
                        v[l]
                    );
                    assert!((v[l] - s).abs() <= 2.0 * f64::EPSILON * s, "x={xl}");
                }
            }
            assert_eq!(v[3], 0.0);
            x += 0.0137;
        }
        assert!(exp_nonpos_lanes([f64::NAN; 4]).iter().all(|v| v.is_nan()));
        assert_eq!(exp_nonpos_lanes([0.0; 4]), [1.0; 4]);
    }

    #[test]
    fn exp_matches_libm() {
        let mut x: f64 = -750.0;
        while x <= 0.0 {
            let e = x.exp();
            let f = exp_nonpos(x);
            if x < -708.0 {
                assert_eq!(f, 0.0);
            } else {
                assert!((f - e).abs() <= 4.0 * f64::EPSILON * e, "x={x} {f} {e}");
            }
            x += 0.0137;
        }
        assert_eq!(exp_nonpos(0.0), 1.0);
    }

    #[test]
    fn reversed_cholesky_reproduces_precision() {
        let p = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0];
        let u = upper_from_prec(3, &p).unwrap();
        for i in 0..3 {
            for j in 0..i {
                assert_eq!(u[i * 3 + j], 0.0);
            }
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| u[i * 3 + k] * u[j * 3 + k]).sum();
                assert!((v - p[i * 3 + j]).abs() < 1e-12);
            }
        }
        let c = cov_from_upper(3, &u).unwrap();
        let u2 = prec_chol_from_cov(3, &c).unwrap();
        let c2 = cov_from_upper(3, &u2).unwrap();
        for (a, b) in c.iter().zip(&c2) {
            assert!((a - b).abs() < 1e-12);
        }
    }

    #[test]
    fn reductions() {
        let a: Vec<f64> = (0..11).map(f64::from).collect();
        assert_eq!(sum(&a), 55.0);
        assert_eq!(dot(&a, &a), 385.0);
    }
}
