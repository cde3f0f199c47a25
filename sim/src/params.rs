//! Run parameters: material constants, robot, program, hole and sensor, sampled per seed.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

use crate::material::Material;

/// Peg radius (m).
pub const PEG_RADIUS: f64 = 0.012;
/// Peg free length (m).
pub const PEG_LENGTH: f64 = 0.035;
/// Sensor origin to the root of the peg's free length (gripper height), m.
pub const GRIPPER_LENGTH: f64 = 0.068;
/// Gripper mass (kg), without the peg.
pub const GRIPPER_MASS: f64 = 0.35;
/// Silicone rubber density (kg/m³).
pub const RUBBER_DENSITY: f64 = 1100.0;
/// Chamfer depth (m), 45°.
pub const CHAMFER: f64 = 0.003;
/// Depth of the straight bore below the chamfer (m).
pub const BORE_DEPTH: f64 = 0.022;
/// Gravity (m/s²).
pub const G: f64 = 9.81;

/// Young's modulus (Pa) from Shore A hardness, Gent's relation.
pub fn gent_modulus_pa(shore_a: f64) -> f64 {
    let mpa = 0.0981 * (56.0 + 7.62336 * shore_a) / (0.137505 * (254.0 - 2.54 * shore_a));
    mpa * 1e6
}

/// Second moment of area of the peg's circular cross-section (m⁴).
pub fn peg_area_moment() -> f64 {
    std::f64::consts::PI * PEG_RADIUS.powi(4) / 4.0
}

/// Cross-section area (m²).
pub fn peg_area() -> f64 {
    std::f64::consts::PI * PEG_RADIUS * PEG_RADIUS
}

/// Everything that varies from run to run, plus the derived stiffnesses.
#[derive(Clone, Debug)]
pub(crate) struct Params {
    pub material: Material,
    // Peg.
    pub e_mod: f64,
    pub k_lat: f64,
    pub k_ax: f64,
    pub tau_visc: f64,
    pub relax_frac: f64,
    pub tau_relax: f64,
    pub tool_mass: f64,
    pub com_offset: f64,
    // Contact.
    pub mu_k: f64,
    pub mu_s: f64,
    pub v_stribeck: f64,
    pub interference: f64,
    pub f_entry: f64,
    pub fit_slope: f64,
    pub k_wall: f64,
    pub hole: [f64; 2],
    // Robot impedance.
    pub k_trans: f64,
    pub d_trans: f64,
    pub k_rot: f64,
    pub d_rot: f64,
    pub m_app: f64,
    pub i_app: f64,
    // Program (already time-scaled).
    pub t_idle: f64,
    pub h0: f64,
    pub h_guard: f64,
    pub v_fast: f64,
    pub v_app: f64,
    pub tilt: f64,
    pub tilt_axis: f64,
    pub f_guard: f64,
    pub t_react: f64,
    pub press: f64,
    pub t_ramp: f64,
    pub t_press: f64,
    pub s0: f64,
    pub v_slide: f64,
    pub weave_amp: f64,
    pub weave_t: f64,
    pub t_align: f64,
    pub press4: f64,
    pub t_dwell4: f64,
    pub v_ins: f64,
    pub f_bottom: f64,
    pub t_hold5: f64,
    pub force_gain: f64,
    pub lat_gain: f64,
    pub lat_max: f64,
    // Sensor.
    pub sig_f: f64,
    pub sig_t: f64,
    pub f_lp: f64,
    pub drift_f: f64,
    pub drift_t: f64,
    pub time_scale: f64,
}

fn u(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

impl Params {
    /// Draws one run's parameters. `time_scale` stretches every program duration (and
    /// divides every program speed) so a requested run length can be met.
    pub(crate) fn sample(material: Material, rng: &mut ChaCha8Rng, time_scale: f64) -> Params {
        let shore = material.shore_a();
        // Batch-to-batch hardness scatter of cast silicone, ±1.5 Shore A.
        let e_mod = gent_modulus_pa(shore + u(rng, -1.5, 1.5));
        let i = peg_area_moment();
        let l = PEG_LENGTH;
        // Euler–Bernoulli cantilever tip stiffness and axial bar stiffness.
        let k_lat = 3.0 * e_mod * i / (l * l * l);
        let k_ax = e_mod * peg_area() / l;
        let soft = matches!(material, Material::Shore6);
        let tool_mass = GRIPPER_MASS + RUBBER_DENSITY * peg_area() * l;
        // Effective sliding friction of the rubber end on the plate, chosen so the sliding force
        // matches the bundled runs' fx/fz (≈ 0.5–0.7); see docs/notes/sim.md.
        let mu_k = if soft {
            u(rng, 0.42, 0.55)
        } else {
            u(rng, 0.52, 0.64)
        };
        let press = if soft {
            u(rng, 4.8, 5.3)
        } else {
            u(rng, 8.6, 9.4)
        };
        let interference = if soft {
            u(rng, 1.8e-4, 2.2e-4)
        } else {
            u(rng, 1.0e-4, 1.3e-4)
        };
        let mu_wall = mu_k * 0.8;
        // Radial contact pressure of an interference fit on an incompressible rubber cylinder
        // ~ E·δ/r, times an effective contact-area factor (the rim is rounded and the rubber
        // bulges; the softer rubber conforms to the bore over more of its length).
        let area_factor = if soft { 0.6 } else { 0.3 };
        let fit_slope = mu_wall * e_mod * interference / PEG_RADIUS
            * 2.0
            * std::f64::consts::PI
            * PEG_RADIUS
            * area_factor;
        let k = time_scale;
        let f_bottom = if soft {
            u(rng, 8.6, 9.4)
        } else {
            u(rng, 14.2, 15.9)
        };
        let hole = [u(rng, -2.5e-3, 2.5e-3), u(rng, -1.5e-3, 1.5e-3)];
        Params {
            material,
            e_mod,
            k_lat,
            k_ax,
            tau_visc: if soft {
                u(rng, 0.008, 0.011)
            } else {
                u(rng, 0.003, 0.0045)
            },
            relax_frac: if soft { 0.4 } else { 0.3 },
            tau_relax: u(rng, 1.0, 2.0),
            tool_mass,
            com_offset: 0.045,
            mu_k,
            mu_s: mu_k * u(rng, 1.05, 1.15),
            v_stribeck: u(rng, 0.5e-3, 1.5e-3),
            interference,
            f_entry: press * u(rng, 0.86, 0.95),
            fit_slope,
            k_wall: 5.0e4,
            hole,
            k_trans: u(rng, 3800.0, 4200.0),
            d_trans: u(rng, 150.0, 161.0),
            k_rot: u(rng, 76.0, 84.0),
            d_rot: u(rng, 1.5, 1.6),
            m_app: 2.5,
            i_app: 0.02,
            t_idle: u(rng, 2.2, 3.8) * k,
            h0: u(rng, 0.095, 0.14),
            h_guard: u(rng, 0.011, 0.019),
            v_fast: u(rng, 0.016, 0.024) / k,
            v_app: u(rng, 0.003, 0.007) / k,
            tilt: u(rng, 0.105, 0.122),
            tilt_axis: u(rng, -0.045, 0.045),
            f_guard: 0.8,
            t_react: u(rng, 0.15, 0.35) * k.min(1.0),
            press,
            t_ramp: u(rng, 1.0, 1.6) * k,
            t_press: u(rng, 7.6, 10.3) * k,
            s0: u(rng, 0.072, 0.082),
            v_slide: u(rng, 0.0039, 0.0042) / k,
            weave_amp: u(rng, 1.2e-3, 2.0e-3),
            weave_t: u(rng, 3.8, 4.4) * k,
            t_align: u(rng, 5.4, 6.8) * k,
            press4: press * u(rng, 0.52, 0.6),
            t_dwell4: u(rng, 0.75, 1.35) * k,
            v_ins: if soft {
                u(rng, 2.0e-3, 2.4e-3)
            } else {
                u(rng, 2.4e-3, 2.9e-3)
            } / k,
            f_bottom,
            t_hold5: u(rng, 4.0, 6.0) * k,
            force_gain: 1.0e-3,
            lat_gain: 2.0e-4,
            lat_max: u(rng, 1.0e-3, 2.0e-3),
            sig_f: u(rng, 0.05, 0.07),
            sig_t: u(rng, 0.0022, 0.004),
            f_lp: u(rng, 20.0, 29.5),
            drift_f: u(rng, 0.002, 0.006),
            drift_t: u(rng, 1.0e-4, 3.0e-4),
            time_scale: k,
        }
    }

    /// Planned (not simulated) program length, used to scale the program to a requested duration.
    pub(crate) fn planned_length(&self) -> f64 {
        let transfer = (self.h0 - self.h_guard) / self.v_fast;
        let guard = (self.h_guard - 0.003) / self.v_app;
        let slide = self.s0 / self.v_slide;
        let insert = (BORE_DEPTH + 0.003) / self.v_ins;
        self.t_idle
            + transfer
            + guard
            + self.t_press
            + slide
            + self.t_react
            + self.t_align
            + self.t_dwell4
            + insert
            + 1.5 * self.time_scale
            + self.t_hold5
    }

    /// The sampled parameters as strings for the run's metadata.
    pub(crate) fn to_extra(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert(
            "shore_a".to_string(),
            format!("{}", self.material.shore_a()),
        );
        let mut put = |k: &str, v: f64| {
            m.insert(k.to_string(), format!("{v:.6e}"));
        };
        put("E_pa", self.e_mod);
        put("k_lat_n_per_m", self.k_lat);
        put("k_ax_n_per_m", self.k_ax);
        put("tau_visc_s", self.tau_visc);
        put("mu_k", self.mu_k);
        put("mu_s", self.mu_s);
        put("interference_m", self.interference);
        put("f_entry_n", self.f_entry);
        put("fit_slope_n_per_m", self.fit_slope);
        put("hole_x_m", self.hole[0]);
        put("hole_y_m", self.hole[1]);
        put("K_trans", self.k_trans);
        put("D_trans", self.d_trans);
        put("K_rot", self.k_rot);
        put("D_rot", self.d_rot);
        put("tilt_rad", self.tilt);
        put("press_n", self.press);
        put("press4_n", self.press4);
        put("f_bottom_n", self.f_bottom);
        put("v_app_m_s", self.v_app);
        put("v_slide_m_s", self.v_slide);
        put("v_ins_m_s", self.v_ins);
        put("s0_m", self.s0);
        put("weave_amp_m", self.weave_amp);
        put("weave_T_s", self.weave_t);
        put("sig_f_n", self.sig_f);
        put("sig_t_nm", self.sig_t);
        put("f_lp_hz", self.f_lp);
        put("time_scale", self.time_scale);
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gent_values_match_the_bundled_scene() {
        let e30 = gent_modulus_pa(30.0);
        let e6 = gent_modulus_pa(6.0);
        assert!((e30 - 1.142e6).abs() < 0.01e6, "{e30}");
        assert!((e6 - 0.304e6).abs() < 0.01e6, "{e6}");
        let k30 = 3.0 * e30 * peg_area_moment() / PEG_LENGTH.powi(3);
        assert!((k30 - 1300.0).abs() < 30.0, "{k30}");
    }
}
