//! Plate placement in the robot base and an analytic joint solution for a KUKA LWR 4+.
//!
//! The joints are *illustrative*: the LWR's chain is solved exactly in its planar
//! configuration (q3 = 0: shoulder–elbow–wrist in the vertical plane at azimuth q1), the
//! tool's out-of-plane tilt is put on q5 and the flange yaw on q7. Positions of the wrist
//! are exact for that simplified chain; they are not the redundancy-resolved IK of a real
//! controller.

use nalgebra::{Matrix3, Vector3};

/// Plate origin (robot's nominal hole position on the plate surface) in the robot base (m).
pub const PLATE_IN_BASE: [f64; 3] = [0.56, 0.0, 0.05];
/// LWR 4+ link lengths (m): base–shoulder, shoulder–elbow, elbow–wrist, wrist–flange.
pub const LWR_D1: f64 = 0.3105;
pub const LWR_D3: f64 = 0.4;
pub const LWR_D5: f64 = 0.39;
pub const LWR_D7: f64 = 0.078;

fn wrap(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut x = a % two_pi;
    if x > std::f64::consts::PI {
        x -= two_pi;
    } else if x < -std::f64::consts::PI {
        x += two_pi;
    }
    x
}

/// Flange pose in the base as a 3×4 row-major frame.
pub(crate) fn pose_row_major(pos_world: &Vector3<f64>, r: &Matrix3<f64>) -> [f64; 12] {
    let p = pos_world + Vector3::from(PLATE_IN_BASE);
    [
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        p.x,
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        p.y,
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)],
        p.z,
    ]
}

/// Joint angles (rad) for the flange pose (base frame; sensor z is "up" along the arm).
pub(crate) fn joints(pos_world: &Vector3<f64>, r: &Matrix3<f64>) -> [f64; 7] {
    let p = pos_world + Vector3::from(PLATE_IN_BASE);
    let up = r.column(2).into_owned();
    let wc = p + up * LWR_D7;
    let q1 = wc.y.atan2(wc.x);
    let rr = wc.x.hypot(wc.y);
    let h = wc.z - LWR_D1;
    let d = rr.hypot(h).clamp(1e-6, LWR_D3 + LWR_D5 - 1e-6);
    let alpha = rr.atan2(h);
    let cos_e =
        ((LWR_D3 * LWR_D3 + LWR_D5 * LWR_D5 - d * d) / (2.0 * LWR_D3 * LWR_D5)).clamp(-1.0, 1.0);
    let bend = std::f64::consts::PI - cos_e.acos();
    let cos_b = ((LWR_D3 * LWR_D3 + d * d - LWR_D5 * LWR_D5) / (2.0 * LWR_D3 * d)).clamp(-1.0, 1.0);
    let q2 = alpha - cos_b.acos();
    let q4 = -bend;
    // Direction of the wrist–flange link (down along the tool) in the arm plane.
    let dvec = -up;
    let radial = Vector3::new(q1.cos(), q1.sin(), 0.0);
    let lateral = Vector3::new(-q1.sin(), q1.cos(), 0.0);
    let gamma = dvec.dot(&radial).atan2(dvec.z);
    let q6 = wrap(gamma - q2 - bend);
    let q5 = -dvec.dot(&lateral).clamp(-1.0, 1.0).asin();
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    let q7 = wrap(yaw - q1);
    [q1, q2, 0.0, q4, q5, q6, q7]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planar_chain_reaches_the_wrist_centre() {
        let pos = Vector3::new(-0.05, 0.01, 0.15);
        let r = Matrix3::identity();
        let q = joints(&pos, &r);
        // Forward kinematics of the planar chain.
        let a1 = q[1];
        let a2 = q[1] - q[3];
        let rr = LWR_D3 * a1.sin() + LWR_D5 * a2.sin();
        let z = LWR_D1 + LWR_D3 * a1.cos() + LWR_D5 * a2.cos();
        let p = pos + Vector3::from(PLATE_IN_BASE) + Vector3::new(0.0, 0.0, LWR_D7);
        assert!((rr - p.x.hypot(p.y)).abs() < 1e-9);
        assert!((z - p.z).abs() < 1e-9);
        // Tool straight down: the wrist link angle is π.
        assert!(
            (wrap(a2 + q[5]) - std::f64::consts::PI).abs() < 1e-9
                || (wrap(a2 + q[5]) + std::f64::consts::PI).abs() < 1e-9
        );
        for (i, lim) in [170.0f64, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0]
            .iter()
            .enumerate()
        {
            assert!(q[i].abs() < lim.to_radians(), "joint {i} = {}", q[i]);
        }
    }
}
