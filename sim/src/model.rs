//! The physics: Cartesian-impedance robot, compliant peg with a massless quasi-static tip,
//! Coulomb contact with stick-slip on a plate with a chamfered press-fit hole, and the robot program.
//!
//! World (task) frame: origin on the plate surface above the robot's nominal hole position,
//! z up. The true hole axis is at `Params::hole`. The sensor frame is the flange frame
//! (z up when the tool is upright); the peg hangs along its −z axis.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use rand_chacha::ChaCha8Rng;

use crate::params::{self, CHAMFER, G, GRIPPER_LENGTH, PEG_LENGTH, PEG_RADIUS, Params};
use crate::sensor::Sensor;

/// Sensor origin to the peg's end face (m).
const REACH: f64 = GRIPPER_LENGTH + PEG_LENGTH;
/// Radius of the flat-contact pressure centroid on a tilted end face (m).
const CONTACT_RADIUS: f64 = 0.5 * PEG_RADIUS;
/// Tip speed below which a slipping contact sticks again (m/s).
const V_STICK: f64 = 2.0e-5;
/// Seat capture radius around the hole axis (m).
const SEAT_EPS: f64 = 2.0e-4;
/// Lateral stiffness of the chamfer ring holding a seated peg (N/m).
const K_SEAT: f64 = 3.0e4;

/// Rotation matrix of a rotation vector (Rodrigues).
pub(crate) fn rot(phi: &Vector3<f64>) -> Matrix3<f64> {
    let a = phi.norm();
    if a < 1e-12 {
        return Matrix3::identity();
    }
    let k = phi / a;
    let kx = Matrix3::new(0.0, -k.z, k.y, k.z, 0.0, -k.x, -k.y, k.x, 0.0);
    Matrix3::identity() + kx * a.sin() + kx * kx * (1.0 - a.cos())
}

/// Geometric contact regime of the peg's end face.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Regime {
    /// Over the flat plate.
    Flat,
    /// Rim on the 45° chamfer cone.
    Chamfer,
    /// Centred in the chamfer, resting on the bore entry.
    Seat,
    /// In the bore (press fit).
    Bore,
}

/// Robot program stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Stage {
    Idle,
    Transfer,
    Guard,
    Press,
    Slide,
    Align,
    Insert,
    Hold,
}

/// Program events (s) for the metadata.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Events {
    pub contact: Option<f64>,
    pub slide: Option<f64>,
    pub chamfer: Option<f64>,
    pub insert: Option<f64>,
    pub bore: Option<f64>,
    pub bottom: Option<f64>,
}

/// One fine-step sample of everything the output needs.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Sample {
    pub wrench: [f64; 6],
    pub pos: Vector3<f64>,
    pub r: Matrix3<f64>,
    pub label: u8,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Tip {
    Free,
    /// Contact point anchored (world).
    Stuck(Vector3<f64>),
    /// Sliding, last slip speed (m/s).
    Slip(f64),
}

pub(crate) struct World {
    p: Params,
    dt: f64,
    // Flange state.
    x: Vector3<f64>,
    v: Vector3<f64>,
    phi: Vector3<f64>,
    w: Vector3<f64>,
    acc: Vector3<f64>,
    // Peg deflection state (world frame).
    u: Vector3<f64>,
    sigma_m: Vector3<f64>,
    tip: Tip,
    regime: Regime,
    rho_dir: Vector3<f64>,
    // Program.
    stage: Stage,
    t_stage: f64,
    tip_cmd: Vector3<f64>,
    phi_cmd: Vector3<f64>,
    tilt_cmd: f64,
    f_target: f64,
    f_ramp_from: f64,
    slide_x0: f64,
    slide_dir: f64,
    lat_corr: Vector3<f64>,
    pending: Option<(f64, Stage)>,
    bottom_seen: bool,
    // Sensor and tare used by the robot's own force loop.
    sensor: Sensor,
    tare_acc: [f64; 6],
    tare_n: usize,
    tare: [f64; 6],
    last_meas: [f64; 6],
    pub(crate) label: u8,
    pub(crate) events: Events,
    lost_contact_time: f64,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("stage", &self.stage)
            .field("label", &self.label)
            .finish()
    }
}

fn tilt_vector(tilt: f64, axis_angle: f64) -> Vector3<f64> {
    // Tilt about the world y axis (tip trails the +x slide), the axis yawed by `axis_angle`.
    Vector3::new(-axis_angle.sin(), axis_angle.cos(), 0.0) * tilt
}

impl World {
    pub(crate) fn new(p: Params, dt: f64) -> World {
        let tip_cmd = Vector3::new(-p.s0, 0.0, p.h0);
        let phi = Vector3::zeros();
        let x = tip_cmd + rot(&phi) * Vector3::new(0.0, 0.0, REACH);
        let sensor = Sensor::new(1.0 / dt, p.f_lp, p.sig_f, p.sig_t, p.drift_f, p.drift_t);
        World {
            dt,
            x,
            v: Vector3::zeros(),
            phi,
            w: Vector3::zeros(),
            acc: Vector3::zeros(),
            u: Vector3::zeros(),
            sigma_m: Vector3::zeros(),
            tip: Tip::Free,
            regime: Regime::Flat,
            rho_dir: Vector3::new(-1.0, 0.0, 0.0),
            stage: Stage::Idle,
            t_stage: 0.0,
            tip_cmd,
            phi_cmd: phi,
            tilt_cmd: 0.0,
            f_target: 0.0,
            f_ramp_from: 0.0,
            slide_x0: 0.0,
            slide_dir: 1.0,
            lat_corr: Vector3::zeros(),
            pending: None,
            bottom_seen: false,
            sensor,
            tare_acc: [0.0; 6],
            tare_n: 0,
            tare: [0.0; 6],
            last_meas: [0.0; 6],
            label: 1,
            events: Events::default(),
            lost_contact_time: 0.0,
            p,
        }
    }

    pub(crate) fn stage_is_hold(&self) -> bool {
        self.stage == Stage::Hold
    }

    pub(crate) fn bottom_time(&self) -> Option<f64> {
        self.events.bottom
    }

    /// Peg stiffness in the world frame for orientation `r`.
    fn peg_matrices(&self, r: &Matrix3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
        let d = Matrix3::from_diagonal(&Vector3::new(self.p.k_lat, self.p.k_lat, self.p.k_ax));
        let k = r * d * r.transpose();
        (k, k * self.p.relax_frac)
    }

    fn horiz(v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(v.x, v.y, 0.0)
    }

    /// Solves the massless tip for this step. Returns (contact force on the peg, contact point).
    fn solve_tip(&mut self, r: &Matrix3<f64>, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let p = &self.p;
        let dt = self.dt;
        let (k, k1) = self.peg_matrices(r);
        let c = k * p.tau_visc;
        let beta = 1.0 / (1.0 + dt / p.tau_relax);
        let a = k + c / dt + k1 * beta;
        let b = c / dt * self.u + (k1 * self.u - self.sigma_m) * beta;
        let p0 = self.x + r * Vector3::new(0.0, 0.0, -REACH);
        let hole = Vector3::new(p.hole[0], p.hole[1], 0.0);
        let p_prev = p0 + self.u;
        let rel = Self::horiz(&(p_prev - hole));
        let rho = rel.norm();
        if rho > 1e-9 {
            self.rho_dir = rel / rho;
        }
        let r_c = PEG_RADIUS - p.interference + CHAMFER;
        let seat_depth = r_c - PEG_RADIUS;
        // Regime transitions (the peg never leaves the bore once in).
        match self.regime {
            Regime::Flat if rho + PEG_RADIUS < r_c => self.regime = Regime::Chamfer,
            Regime::Chamfer if rho + PEG_RADIUS >= r_c => self.regime = Regime::Flat,
            Regime::Chamfer if rho < SEAT_EPS => self.regime = Regime::Seat,
            Regime::Seat if rho > 3.0 * SEAT_EPS => self.regime = Regime::Chamfer,
            _ => {}
        }
        if self.regime != Regime::Flat && self.events.chamfer.is_none() {
            self.events.chamfer = Some(t);
        }
        let (f, u_new, cpt) = match self.regime {
            Regime::Flat | Regime::Chamfer => {
                // Contact point offset (rigid with the tool) and plane.
                let (off, n, q0) = if self.regime == Regime::Flat {
                    // Pressure centroid of the tilted end face's contact patch: toward the lowest
                    // rim point, at CONTACT_RADIUS (the rim is rounded and the rubber spreads).
                    let down_t = r.transpose() * Vector3::new(0.0, 0.0, -1.0);
                    let h = Vector3::new(down_t.x, down_t.y, 0.0);
                    let off = if h.norm() > 1e-6 {
                        r * (h / h.norm() * CONTACT_RADIUS)
                    } else {
                        Vector3::zeros()
                    };
                    (off, Vector3::z(), Vector3::zeros())
                } else {
                    // Far rim point on the cone; configuration-space cone for the centre.
                    let dir_t = r.transpose() * self.rho_dir;
                    let h = Vector3::new(dir_t.x, dir_t.y, 0.0);
                    let oz = if h.norm() > 1e-6 {
                        (r * (h / h.norm() * PEG_RADIUS)).z
                    } else {
                        0.0
                    };
                    let n = (Vector3::new(-self.rho_dir.x, -self.rho_dir.y, 1.0)) / 2f64.sqrt();
                    let q0 = hole + self.rho_dir * seat_depth;
                    (Vector3::new(0.0, 0.0, oz), n, q0)
                };
                let cpt_off = if self.regime == Regime::Flat {
                    off
                } else {
                    self.rho_dir * PEG_RADIUS + off
                };
                let d = -n.dot(&(p0 + off - q0));
                self.plane_contact(&a, &b, &p0, &off, &n, d, cpt_off)
            }
            Regime::Seat => {
                // Vertical support at the bore entry, lateral ring spring, frictionless laterally.
                let z_seat = -seat_depth;
                let pi = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0));
                let a2 = a + pi * K_SEAT;
                let rhs = b - pi * (p0 - hole) * K_SEAT;
                let uf = a2.lu().solve(&rhs).unwrap_or_else(Vector3::zeros);
                let (u_new, f) = if p0.z + uf.z >= z_seat {
                    (uf, a * uf - b)
                } else {
                    let uz = z_seat - p0.z;
                    // Unknowns ux, uy, N.
                    let mut m = Matrix3::zeros();
                    let mut rr = Vector3::zeros();
                    for i in 0..3 {
                        m[(i, 0)] = a2[(i, 0)];
                        m[(i, 1)] = a2[(i, 1)];
                        m[(i, 2)] = if i == 2 { -1.0 } else { 0.0 };
                        rr[i] = rhs[i] - a2[(i, 2)] * uz;
                    }
                    let s = m.lu().solve(&rr).unwrap_or_else(Vector3::zeros);
                    let u_new = Vector3::new(s.x, s.y, uz);
                    let f = a * u_new - b;
                    if s.z > p.f_entry {
                        self.regime = Regime::Bore;
                        self.events.bore.get_or_insert(t);
                        self.tip = Tip::Stuck(p0 + u_new);
                    }
                    (u_new, f)
                };
                (f, u_new, Vector3::zeros())
            }
            Regime::Bore => {
                let z_seat = -seat_depth;
                let z_bottom = z_seat - params::BORE_DEPTH;
                let pi = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0));
                let a2 = a + pi * p.k_wall;
                let rhs = b - pi * (p0 - hole) * p.k_wall;
                // Stuck trial: tip z held.
                let z_hold = match self.tip {
                    Tip::Stuck(s) => s.z,
                    _ => p_prev.z,
                };
                let solve_z = |uz: f64| -> (Vector3<f64>, f64) {
                    // Rows 0,1 give ux, uy; row 2 gives the axial force needed.
                    let m2 = nalgebra::Matrix2::new(a2[(0, 0)], a2[(0, 1)], a2[(1, 0)], a2[(1, 1)]);
                    let r2 =
                        nalgebra::Vector2::new(rhs[0] - a2[(0, 2)] * uz, rhs[1] - a2[(1, 2)] * uz);
                    let s = m2.lu().solve(&r2).unwrap_or_else(nalgebra::Vector2::zeros);
                    let un = Vector3::new(s.x, s.y, uz);
                    let fz = (a2 * un - rhs).z;
                    (un, fz)
                };
                let depth = (z_seat - p_prev.z).max(0.0);
                let f_slide = 0.85 * p.f_entry + p.fit_slope * depth;
                let (u_s, fz_s) = solve_z(z_hold.max(z_bottom) - p0.z);
                let f_lat = Self::horiz(&(a * u_s - b)).norm();
                let cap_s = f_slide * p.mu_s / p.mu_k + p.mu_k * 0.8 * f_lat;
                let at_bottom = z_hold <= z_bottom + 1e-9;
                let (u_new, _) = if fz_s.abs() <= cap_s || (at_bottom && fz_s > 0.0) {
                    (u_s, fz_s)
                } else {
                    // Slip: kinetic friction opposing the motion (sign of the needed holding force).
                    let fk = fz_s.signum() * (f_slide + p.mu_k * 0.8 * f_lat);
                    let rr = rhs + Vector3::new(0.0, 0.0, fk);
                    let un = a2.lu().solve(&rr).unwrap_or_else(Vector3::zeros);
                    if p0.z + un.z < z_bottom {
                        solve_z(z_bottom - p0.z)
                    } else {
                        (un, fk)
                    }
                };
                let pos = p0 + u_new;
                self.tip = Tip::Stuck(pos);
                let f = a * u_new - b;
                (f, u_new, Vector3::zeros())
            }
        };
        // Maxwell branch and deflection update.
        self.sigma_m = (self.sigma_m + k1 * (u_new - self.u)) * beta;
        self.u = u_new;
        (f, p0 + u_new + cpt)
    }

    /// Unilateral plane contact with stick-slip. `off`: contact point offset from the tip centre
    /// for the plane test; `cpt_off`: offset of the force's point of application.
    #[allow(clippy::too_many_arguments)]
    fn plane_contact(
        &mut self,
        a: &Matrix3<f64>,
        b: &Vector3<f64>,
        p0: &Vector3<f64>,
        off: &Vector3<f64>,
        n: &Vector3<f64>,
        d: f64,
        cpt_off: Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let p = &self.p;
        let free = a.lu().solve(b).unwrap_or_else(Vector3::zeros);
        if n.dot(&free) >= d {
            self.tip = Tip::Free;
            return (Vector3::zeros(), free, cpt_off);
        }
        let c_prev = p0 + self.u + off;
        let anchor = match self.tip {
            Tip::Stuck(s) => s,
            Tip::Free => {
                // Touch-down: project the free position onto the plane.
                let c_free = p0 + free + off;
                c_free + n * (d - n.dot(&free))
            }
            Tip::Slip(_) => c_prev + n * (d - n.dot(&self.u)),
        };
        // Keep the anchor on the (possibly moved) plane.
        let u_stick0 = anchor - off - p0;
        let u_stick = u_stick0 + n * (d - n.dot(&u_stick0));
        let f_stick = a * u_stick - b;
        let normal = f_stick.dot(n);
        let ft = f_stick - n * normal;
        let slip_speed = match self.tip {
            Tip::Slip(s) => s,
            _ => 0.0,
        };
        let mu_static = p.mu_s;
        let stuck_ok = matches!(self.tip, Tip::Stuck(_) | Tip::Free);
        if normal > 0.0 && (ft.norm() <= mu_static * normal && stuck_ok || ft.norm() < 1e-12) {
            self.tip = Tip::Stuck(p0 + u_stick + off);
            return (f_stick, u_stick, cpt_off);
        }
        if normal <= 0.0 {
            self.tip = Tip::Free;
            return (Vector3::zeros(), free, cpt_off);
        }
        // Slip (or continued slip): friction along the holding-force direction, Stribeck μ.
        let s_hat = ft / ft.norm();
        let mu = p.mu_k + (p.mu_s - p.mu_k) * (-slip_speed / p.v_stribeck).exp();
        let g = n + s_hat * mu;
        let mut m = Matrix4::zeros();
        let mut rhs = Vector4::zeros();
        for i in 0..3 {
            for j in 0..3 {
                m[(i, j)] = a[(i, j)];
            }
            m[(i, 3)] = -g[i];
            m[(3, i)] = n[i];
            rhs[i] = b[i];
        }
        rhs[3] = d;
        let sol = m.lu().solve(&rhs).unwrap_or_else(Vector4::zeros);
        let u_new = Vector3::new(sol[0], sol[1], sol[2]);
        let n_force = sol[3];
        if n_force <= 0.0 {
            self.tip = Tip::Free;
            return (Vector3::zeros(), free, cpt_off);
        }
        let c_new = p0 + u_new + off;
        let vel = (c_new - c_prev) / self.dt;
        let vt = (vel - n * vel.dot(n)).norm();
        // Moving against the friction force means the contact would reverse: it sticks.
        let moving_back = (vel - n * vel.dot(n)).dot(&s_hat) > 0.0;
        if vt < V_STICK || moving_back && slip_speed > 0.0 {
            self.tip = Tip::Stuck(c_new);
        } else {
            self.tip = Tip::Slip(vt);
        }
        (a * u_new - b, u_new, cpt_off)
    }

    fn measured(&self) -> [f64; 6] {
        self.last_meas
    }

    fn meas_fz(&self) -> f64 {
        self.measured()[2]
    }

    fn meas_flat(&self) -> Vector3<f64> {
        let m = self.measured();
        let r = rot(&self.phi);
        let fw = r * Vector3::new(m[0], m[1], m[2]);
        Vector3::new(fw.x, fw.y, 0.0)
    }

    fn go(&mut self, stage: Stage) {
        self.stage = stage;
        self.t_stage = 0.0;
    }

    /// The robot program: updates the commanded tip point and orientation.
    fn program(&mut self, t: f64) {
        let p = self.p.clone();
        let dt = self.dt;
        self.t_stage += dt;
        if let Some((at, next)) = self.pending
            && t >= at
        {
            self.pending = None;
            self.enter(next, t);
        }
        let fz = self.meas_fz();
        let reg = |this: &mut World, target: f64| {
            // Force regulation in z: velocity proportional to the force error, clamped.
            let vz = (p.force_gain * (fz - target)).clamp(-0.006, 0.006);
            this.tip_cmd.z += vz * dt;
        };
        match self.stage {
            Stage::Idle => {
                if self.t_stage >= p.t_idle {
                    self.go(Stage::Transfer);
                }
            }
            Stage::Transfer => {
                let dur = (p.h0 - p.h_guard) / p.v_fast;
                let s = (self.t_stage / dur).min(1.0);
                let smooth = 0.5 - 0.5 * (std::f64::consts::PI * s).cos();
                self.tip_cmd.z = p.h0 - (p.h0 - p.h_guard) * smooth;
                self.tilt_cmd = p.tilt * smooth;
                if s >= 1.0 {
                    self.go(Stage::Guard);
                }
            }
            Stage::Guard => {
                if self.pending.is_none() {
                    let ramp = (self.t_stage / 0.5).min(1.0);
                    self.tip_cmd.z -= p.v_app * ramp * dt;
                    if fz > p.f_guard {
                        self.pending = Some((t + p.t_react, Stage::Press));
                    }
                }
            }
            Stage::Press => {
                let s = (self.t_stage / p.t_ramp).min(1.0);
                self.f_target = self.f_ramp_from + (p.press - self.f_ramp_from) * s;
                let ft = self.f_target;
                reg(self, ft);
                if self.t_stage >= p.t_press {
                    self.enter(Stage::Slide, t);
                }
            }
            Stage::Slide => {
                let ramp = (self.t_stage / 0.8).min(1.0);
                self.tip_cmd.x += self.slide_dir * p.v_slide * ramp * dt;
                let travelled = self.tip_cmd.x - self.slide_x0;
                // Reciprocate if the hole was missed (never reached with the sampled offsets
                // in practice, but the program must terminate).
                if self.slide_dir > 0.0 && travelled > p.s0 + 0.025 {
                    self.slide_dir = -1.0;
                } else if self.slide_dir < 0.0 && travelled < p.s0 - 0.025 {
                    self.slide_dir = 1.0;
                }
                self.tip_cmd.y =
                    p.weave_amp * (2.0 * std::f64::consts::PI * self.t_stage / p.weave_t).sin();
                reg(self, p.press);
                let lost = matches!(self.tip, Tip::Free);
                if lost {
                    self.lost_contact_time += dt;
                } else {
                    self.lost_contact_time = 0.0;
                }
                let found = self.regime != Regime::Flat || self.lost_contact_time > 0.02;
                if found && self.pending.is_none() {
                    self.events.chamfer.get_or_insert(t);
                    self.label = self.label.max(4);
                    self.pending = Some((t + p.t_react, Stage::Align));
                }
            }
            Stage::Align => {
                let s = (self.t_stage / p.t_align).min(1.0);
                let smooth = 0.5 + 0.5 * (std::f64::consts::PI * s).cos();
                self.tilt_cmd = p.tilt * smooth;
                reg(self, p.press4);
                self.lateral(dt);
                if self.t_stage >= p.t_align + p.t_dwell4 {
                    self.enter(Stage::Insert, t);
                }
            }
            Stage::Insert => {
                self.lateral(dt);
                if !self.bottom_seen {
                    let ramp = (self.t_stage / 0.5).min(1.0);
                    if fz < p.f_bottom {
                        self.tip_cmd.z -= p.v_ins * ramp * dt;
                    } else {
                        self.bottom_seen = true;
                        self.events.bottom = Some(t);
                        // The force guard acts in the motion controller, faster than the
                        // program's reactions.
                        self.pending = Some((t + 0.3 * p.t_react, Stage::Hold));
                    }
                } else {
                    // Reaction delay: keeps descending until the stop takes effect.
                    self.tip_cmd.z -= p.v_ins * dt;
                }
            }
            Stage::Hold => {}
        }
        self.phi_cmd = tilt_vector(self.tilt_cmd, p.tilt_axis);
    }

    /// Slow lateral force nulling with limited authority (the robot's centring).
    fn lateral(&mut self, dt: f64) {
        let f = self.meas_flat();
        self.lat_corr += f * (self.p.lat_gain * dt);
        let n = self.lat_corr.norm();
        if n > self.p.lat_max {
            self.lat_corr *= self.p.lat_max / n;
        }
    }

    fn enter(&mut self, stage: Stage, t: f64) {
        match stage {
            Stage::Press => {
                self.f_ramp_from = self.meas_fz().max(0.0);
            }
            Stage::Slide => {
                self.slide_x0 = self.tip_cmd.x;
                self.events.slide = Some(t);
                self.label = self.label.max(3);
            }
            Stage::Align => {
                // Re-plan about where the tip actually is: the rigid-tool tip estimate corrected
                // by the peg's bending, which the program estimates from the measured lateral
                // force and the nominal peg stiffness (85 %: the estimate is imperfect).
                let r = rot(&self.phi);
                let tip = self.x + r * Vector3::new(0.0, 0.0, -REACH) + self.u * 0.85;
                self.tip_cmd.x = tip.x;
                self.tip_cmd.y = tip.y;
            }
            Stage::Insert => {
                self.events.insert = Some(t);
                self.label = self.label.max(5);
            }
            _ => {}
        }
        self.go(stage);
    }

    /// Advances one fine step; returns the sample (true wrench through the sensor model).
    pub(crate) fn step(&mut self, t: f64, rng: &mut ChaCha8Rng) -> Sample {
        self.program(t);
        let p = self.p.clone();
        let dt = self.dt;
        let r = rot(&self.phi);
        let (fc, cpt) = self.solve_tip(&r, t);
        if fc.norm() > 0.02 && self.events.contact.is_none() {
            self.events.contact = Some(t);
            self.label = self.label.max(2);
        }
        // Impedance control of the flange about the commanded pose (gravity compensated).
        let r_cmd = rot(&self.phi_cmd);
        let x_cmd = self.tip_cmd + self.lat_corr + r_cmd * Vector3::new(0.0, 0.0, REACH);
        let torque = (cpt - self.x).cross(&fc);
        let a = (p.k_trans * (x_cmd - self.x) - p.d_trans * self.v + fc) / p.m_app;
        let mut tq = p.k_rot * (self.phi_cmd - self.phi) - p.d_rot * self.w + torque;
        tq.z = -p.k_rot * self.phi.z - p.d_rot * self.w.z;
        let alpha = tq / p.i_app;
        self.v += a * dt;
        self.x += self.v * dt;
        self.w += alpha * dt;
        self.phi += self.w * dt;
        self.acc = a;
        // Wrench the tool exerts on the flange, in the flange frame.
        let gvec = Vector3::new(0.0, 0.0, -G);
        let f_tool = (gvec - self.acc) * p.tool_mass;
        let com = r * Vector3::new(0.0, 0.0, -p.com_offset);
        let f_w = fc + f_tool;
        let t_w = torque + com.cross(&f_tool);
        let f_s = r.transpose() * f_w;
        let t_s = r.transpose() * t_w;
        let truth = [f_s.x, f_s.y, f_s.z, t_s.x, t_s.y, t_s.z];
        let meas = self.sensor.step(&truth, rng);
        // The robot tares its sensor on the first 0.5 s like the logs.
        if t < 0.5 {
            self.tare_n += 1;
            let n = self.tare_n as f64;
            for ((acc, tare), m) in self.tare_acc.iter_mut().zip(&mut self.tare).zip(&meas) {
                *acc += m;
                *tare = *acc / n;
            }
        }
        for ((out, m), tare) in self.last_meas.iter_mut().zip(&meas).zip(&self.tare) {
            *out = m - tare;
        }
        Sample {
            wrench: meas,
            pos: self.x,
            r,
            label: self.label,
        }
    }
}
