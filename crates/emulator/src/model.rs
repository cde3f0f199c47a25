//! A plausible KUKA LWR 4+ for the fields a run does not carry: forward kinematics (standard DH
//! parameters of the LWR 4+, a = 0), the geometric Jacobian, a symmetric positive definite mass
//! matrix and per-joint gravity torques. These are *plausible*, not KUKA's identified dynamics:
//! the mass matrix is `diag(link inertias) + m_tcp · Jvᵀ Jv` and gravity comes from point masses
//! at the joint frames. Everything is in the robot base frame.

/// A static pose for runs without joints: elbow up, flange pointing down over a table.
pub const STATIC_JOINTS: [f64; 7] = [0.0, 0.45, 0.0, -1.55, 0.0, 1.15, 0.0];

const DH_D: [f64; 7] = [0.3105, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078];
const DH_ALPHA: [f64; 7] = [
    core::f64::consts::FRAC_PI_2,
    -core::f64::consts::FRAC_PI_2,
    -core::f64::consts::FRAC_PI_2,
    core::f64::consts::FRAC_PI_2,
    core::f64::consts::FRAC_PI_2,
    -core::f64::consts::FRAC_PI_2,
    0.0,
];
/// Point masses of the links (kg), placed at the origin of each link's frame.
const LINK_MASS: [f64; 7] = [2.7, 2.7, 2.7, 2.7, 1.7, 1.6, 0.3];
/// Rotor + link inertia on the diagonal (kg m²).
const DIAG_INERTIA: [f64; 7] = [0.6, 0.6, 0.25, 0.25, 0.06, 0.05, 0.012];
/// Effective mass at the TCP for the Cartesian part of the mass matrix (kg).
const TCP_MASS: f64 = 4.0;
const G: f64 = 9.81;

/// Robot quantities derived from a joint configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LwrState {
    /// Joint angles, rad.
    pub joints: [f64; 7],
    /// Flange frame, 3×4 row-major, m.
    pub pose: [f64; 12],
    /// Geometric Jacobian, 6×7 row-major, rows in **natural** order [X, Y, Z, RX, RY, RZ].
    pub jacobian: [[f64; 7]; 6],
    /// 7×7 mass matrix, row-major, symmetric positive definite.
    pub mass: [f64; 49],
    /// Torque per joint that holds the arm against gravity, Nm.
    pub gravity: [f64; 7],
}

type M4 = [[f64; 4]; 4];

fn mul(a: &M4, b: &M4) -> M4 {
    let mut c = [[0.0; 4]; 4];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn dh(theta: f64, d: f64, alpha: f64) -> M4 {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    [
        [ct, -st * ca, st * sa, 0.0],
        [st, ct * ca, -ct * sa, 0.0],
        [0.0, sa, ca, d],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Kinematics and plausible dynamics at `q`.
pub fn lwr_state(q: &[f64; 7]) -> LwrState {
    // frames[i] = base → frame i (frames[0] = identity).
    let mut frames = [[[0.0; 4]; 4]; 8];
    frames[0] = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for i in 0..7 {
        frames[i + 1] = mul(&frames[i], &dh(q[i], DH_D[i], DH_ALPHA[i]));
    }
    let origin = |f: &M4| [f[0][3], f[1][3], f[2][3]];
    let z_axis = |f: &M4| [f[0][2], f[1][2], f[2][2]];
    let pe = origin(&frames[7]);
    let mut jacobian = [[0.0; 7]; 6];
    for j in 0..7 {
        let z = z_axis(&frames[j]);
        let p = origin(&frames[j]);
        let v = cross(z, [pe[0] - p[0], pe[1] - p[1], pe[2] - p[2]]);
        for r in 0..3 {
            jacobian[r][j] = v[r];
            jacobian[3 + r][j] = z[r];
        }
    }
    let mut mass = [0.0; 49];
    for i in 0..7 {
        for j in 0..7 {
            let jv: f64 = (0..3).map(|r| jacobian[r][i] * jacobian[r][j]).sum();
            mass[i * 7 + j] = TCP_MASS * jv + if i == j { DIAG_INERTIA[i] } else { 0.0 };
        }
    }
    let mut gravity = [0.0; 7];
    for (j, g) in gravity.iter_mut().enumerate() {
        let z = z_axis(&frames[j]);
        let p = origin(&frames[j]);
        for k in j..7 {
            let pk = origin(&frames[k + 1]);
            let r = [pk[0] - p[0], pk[1] - p[1], pk[2] - p[2]];
            // Torque of the weight about axis j; the holding torque is its negative.
            let t = cross(r, [0.0, 0.0, -LINK_MASS[k] * G]);
            *g -= z[0] * t[0] + z[1] * t[1] + z[2] * t[2];
        }
    }
    let f = &frames[7];
    let pose = [
        f[0][0], f[0][1], f[0][2], f[0][3], f[1][0], f[1][1], f[1][2], f[1][3], f[2][0], f[2][1],
        f[2][2], f[2][3],
    ];
    LwrState {
        joints: *q,
        pose,
        jacobian,
        mass,
        gravity,
    }
}

impl LwrState {
    /// Jacobian in FRI wire order: rows [X, Y, Z, RZ, RY, RX], 6×7 row-major.
    pub fn jacobian_wire(&self) -> [f32; 42] {
        let order = [0usize, 1, 2, 5, 4, 3];
        let mut out = [0.0f32; 42];
        for (wr, &nr) in order.iter().enumerate() {
            for j in 0..7 {
                out[wr * 7 + j] = self.jacobian[nr][j] as f32;
            }
        }
        out
    }

    /// External joint torques caused by a TCP wrench (natural order): `Jᵀ F`.
    pub fn ext_joint_torque(&self, wrench: &[f64; 6]) -> [f64; 7] {
        let mut t = [0.0; 7];
        for (j, tj) in t.iter_mut().enumerate() {
            *tj = (0..6).map(|r| self.jacobian[r][j] * wrench[r]).sum();
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_pose_is_the_candle() {
        let s = lwr_state(&[0.0; 7]);
        // Straight up: 0.3105 + 0.4 + 0.39 + 0.078 m.
        assert!((s.pose[11] - 1.1785).abs() < 1e-9, "{:?}", s.pose);
        assert!(s.pose[3].abs() < 1e-9 && s.pose[7].abs() < 1e-9);
        // No gravity torque in the candle.
        assert!(s.gravity.iter().all(|g| g.abs() < 1e-9), "{:?}", s.gravity);
    }

    #[test]
    fn rotation_is_orthonormal_and_mass_matrix_spd() {
        let s = lwr_state(&STATIC_JOINTS);
        let r = |i: usize, j: usize| s.pose[i * 4 + j];
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..3).map(|k| r(k, a) * r(k, b)).sum();
                assert!((dot - if a == b { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        // Symmetric, and Cholesky succeeds (positive definite).
        let m = s.mass;
        let mut l = [0.0f64; 49];
        for i in 0..7 {
            for j in 0..7 {
                assert!((m[i * 7 + j] - m[j * 7 + i]).abs() < 1e-12);
            }
            for j in 0..=i {
                let sum: f64 = (0..j).map(|k| l[i * 7 + k] * l[j * 7 + k]).sum();
                if i == j {
                    let d = m[i * 7 + i] - sum;
                    assert!(d > 0.0);
                    l[i * 7 + j] = d.sqrt();
                } else {
                    l[i * 7 + j] = (m[i * 7 + j] - sum) / l[j * 7 + j];
                }
            }
        }
        // Flange over the table, pointing down-ish, shoulder loaded by gravity.
        assert!(s.pose[11] > 0.2 && s.pose[11] < 1.0, "{:?}", s.pose);
        assert!(s.pose[10] < -0.5, "{:?}", s.pose);
        assert!(s.gravity[1].abs() > 5.0, "{:?}", s.gravity);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let q = STATIC_JOINTS;
        let s = lwr_state(&q);
        for j in 0..7 {
            let mut q2 = q;
            q2[j] += 1e-7;
            let s2 = lwr_state(&q2);
            for r in 0..3 {
                let fd = (s2.pose[r * 4 + 3] - s.pose[r * 4 + 3]) / 1e-7;
                assert!((fd - s.jacobian[r][j]).abs() < 1e-5, "joint {j} row {r}");
            }
        }
        let w = s.jacobian_wire();
        assert_eq!(w[3 * 7 + 2], s.jacobian[5][2] as f32);
        assert_eq!(w[5 * 7 + 2], s.jacobian[3][2] as f32);
    }
}
