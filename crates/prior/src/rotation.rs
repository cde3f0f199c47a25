//! Small rotation helpers: log map (rotation vector), exp map (Rodrigues), products.

/// The rotation part (row-major 3x3) of a 3x4 row-major frame.
pub fn rot_of_pose(p: &[f64; 12]) -> [f64; 9] {
    [p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]]
}

/// Whether `r` is orthonormal with determinant +1 within `tol`.
pub fn is_rotation(r: &[f64; 9], tol: f64) -> bool {
    if r.iter().any(|v| !v.is_finite()) {
        return false;
    }
    let rrt = mul(r, &transpose(r));
    let id = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
        + r[2] * (r[3] * r[7] - r[4] * r[6]);
    rrt.iter().zip(id).all(|(a, b)| (a - b).abs() < tol) && (det - 1.0).abs() < tol
}

/// `A B` for row-major 3x3 matrices.
pub fn mul(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    let mut o = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            o[i * 3 + j] = (0..3).map(|k| a[i * 3 + k] * b[k * 3 + j]).sum();
        }
    }
    o
}

/// `Aᵀ`.
pub fn transpose(a: &[f64; 9]) -> [f64; 9] {
    [a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]]
}

/// `R v`.
pub fn apply(r: &[f64; 9], v: &[f64]) -> [f64; 3] {
    [
        r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
        r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
        r[6] * v[0] + r[7] * v[1] + r[8] * v[2],
    ]
}

/// Rotation vector (axis · angle, angle in [0, π]) of a rotation matrix: the log map of
/// `contactd-recording`, which the twist pre-processing uses too.
pub fn log(r: &[f64; 9]) -> [f64; 3] {
    contactd_recording::preprocess::rotation_vector(r)
}

/// Rotation matrix of a rotation vector (Rodrigues' formula).
pub fn exp(w: &[f64; 3]) -> [f64; 9] {
    let th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    let th = th2.sqrt();
    // Series for small angles keeps the result exact to rounding.
    let (a, b) = if th < 1e-6 {
        (1.0 - th2 / 6.0, 0.5 - th2 / 24.0)
    } else {
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    let k = [0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0];
    let k2 = mul(&k, &k);
    let mut o = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    for i in 0..9 {
        o[i] += a * k[i] + b * k2[i];
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_and_log_are_inverse_and_match_hand_values() {
        // 90° about z: x -> y.
        let r = exp(&[0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let v = apply(&r, &[1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12, "{v:?}");
        for w in [[0.1, -0.2, 0.3], [1e-8, 0.0, 2e-8], [0.0, 3.0, 0.0]] {
            let back = log(&exp(&w));
            for i in 0..3 {
                assert!((back[i] - w[i]).abs() < 1e-9, "{w:?} -> {back:?}");
            }
            assert!(is_rotation(&exp(&w), 1e-9));
        }
        assert!(!is_rotation(
            &[2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            1e-3
        ));
    }
}
