//! The nominal single-track model of the seed paper (Section III-B) and its optional
//! augmentations, generic over dual numbers so that Jacobians with respect to state, input and
//! parameters come from num-dual.
//!
//! State `x = [vx, vy, yaw_rate, e_psi, e_y, s]`, input `u = [steer, a_x]`:
//!
//! ```text
//! vx'       = a_x - (F_yf sin(delta) + R_x + F_xw) / m - g sin(theta) + yaw_rate vy
//! vy'       = (F_yf cos(delta) + F_yr) / m - yaw_rate vx
//! yaw_rate' = (l_f F_yf cos(delta) - l_r F_yr) / I_zz
//! e_psi'    = yaw_rate - kappa(s) s'
//! e_y'      = vx sin(e_psi) + vy cos(e_psi)
//! s'        = (vx cos(e_psi) - vy sin(e_psi)) / (1 - kappa(s) e_y)
//! ```
//!
//! with `F_xw = c_xw vx^2`, Pacejka lateral forces `F_y = D sin(C atan(B a - E (B a - atan(B a))))`,
//! `D = mu F_z` on static axle loads, slip angles `a_f = delta - atan((vy + l_f r)/vx)`,
//! `a_r = -atan((vy - l_r r)/vx)`, and the road grade `theta(s)` of the track (when the track has
//! elevation). The paper's model has no banking: the track's `bank_rad` reaches the model only
//! through the `road_bank` augmentation.
//!
//! Augmentations (present when the vehicle file has the `[effects.*]` table; names from
//! `../shared/spec/EFFECTS.md`) change the axle loads, the friction or the inputs:
//! `aero_downforce` adds `0.5 rho C_L A vx^2` split by `aero_balance_front`;
//! `load_transfer_longitudinal` moves `m a h_cg / L` from the front to the rear axle, with
//! `a = a_x - R_x/m` (the ground forces per mass: the pitch moment about the CoG comes from the
//! forces at the contact patches, while drag acts near the CoG's height and adds none, as in
//! the plant), quasi-static or, with `tau_susp > 0`, following `a_x` through the
//! suspension's first-order lag (as the plant's pitch does); `tire_load_sensitivity` splits each axle into two wheels with the lateral
//! transfer `m a_y h_cg / t_w` (shared by the axles like the static load, `a_y` the tyres'
//! lateral force per mass, a fixed point as in the plant's roll), lowers each wheel's friction
//! `mu = mu0 (1 - k (F_z - F_z0) / F_z0)` and adds the yaw moments of the uneven loads (the
//! steered front wheels' unequal lateral forces, the rolling resistance split by load); `combined_slip` scales
//! the lateral force by `(1 - (|F_x| / (mu F_z))^n)^(1/n)` with the drive force on the rear axle and
//! the brake force split by `brake_balance_front`, each axle's `F_x` capped at
//! [`FX_UTILISATION_MAX`] `mu F_z` (what is not delivered does not slow the car);
//! `power_limit` caps `a_x <= p_max / (m vx)`;
//! `steering_offset` adds to the recorded steer; `aero_drag` and `rolling_resistance` replace
//! `c_xw` and `R_x`; `road_grade` and `road_bank` supply `theta(s)` and the bank's gravity
//! `g sin(phi(s))` across the road, seen at the heading error (`sin e_psi` of it in `vx'`,
//! `cos e_psi` in `vy'`), the bank also the load `m (g cos phi + vx r tan phi)` (before
//! downforce). `steering_lag`, `tire_relaxation` and a suspension lag of the longitudinal load
//! transfer (`tau_susp`) act on signals over time (the steer history, the slip angles, the
//! acceleration history), so [`Model::derivatives_with`] takes [`RowSignals`] (relaxed slip
//! angles, the lagged acceleration of the load transfer) from the caller and
//! [`super::signals`] filters recorded series.

use num_dual::DualNum;

use super::params::{G_M_S2, Profile, Tire, VehicleParams};

/// Index of each state in `x`.
pub mod idx {
    /// Longitudinal body velocity (m/s).
    pub const VX: usize = 0;
    /// Lateral body velocity (m/s).
    pub const VY: usize = 1;
    /// Yaw rate (rad/s).
    pub const YAW_RATE: usize = 2;
    /// Heading error to the centre line (rad).
    pub const E_PSI: usize = 3;
    /// Lateral offset from the centre line (m, left positive).
    pub const E_Y: usize = 4;
    /// Arc length (m).
    pub const S: usize = 5;
    /// Steering input (rad).
    pub const STEER: usize = 0;
    /// Longitudinal acceleration input (m/s^2).
    pub const AX: usize = 1;
}

/// Share of an axle's grip its longitudinal force may use when the model has combined slip:
/// ABS and traction control hold the slip ratio just short of the peak, leaving
/// `(1 - 0.95^2)^(1/2) = 0.31` of the lateral capacity (n = 2). The plant uses the same limit.
pub const FX_UTILISATION_MAX: f64 = 0.95;

/// Names of the states, in order (as used in residual and GP column names).
pub const STATE_NAMES: [&str; 6] = ["vx", "vy", "yaw_rate", "e_psi", "e_y", "s"];

/// The road under the car as functions of arc length (evaluable on dual numbers).
pub trait Road {
    /// Curvature (1/m).
    fn curvature<T: DualNum<f64>>(&self, s: &T) -> T;
    /// Grade (rad, uphill positive).
    fn grade<T: DualNum<f64>>(&self, s: &T) -> T;
}

impl Road for crate::track::Track {
    fn curvature<T: DualNum<f64>>(&self, s: &T) -> T {
        self.curvature_dual(s.clone())
    }
    fn grade<T: DualNum<f64>>(&self, s: &T) -> T {
        self.grade_dual(s.clone())
    }
}

/// A road with constant curvature and grade (tests, stage-wise planning).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ConstantRoad {
    /// Curvature (1/m).
    pub kappa: f64,
    /// Grade (rad).
    pub grade: f64,
}

impl Road for ConstantRoad {
    fn curvature<T: DualNum<f64>>(&self, _s: &T) -> T {
        T::from(self.kappa)
    }
    fn grade<T: DualNum<f64>>(&self, _s: &T) -> T {
        T::from(self.grade)
    }
}

/// Pacejka coefficients of one axle in a differentiable type.
#[derive(Debug, Clone)]
pub struct TireParams<T> {
    /// B (1/rad).
    pub b: T,
    /// C (1).
    pub c: T,
    /// E (1).
    pub e: T,
    /// mu (1).
    pub mu: T,
}

/// The differentiable parameters of the model (system identification perturbs these).
#[derive(Debug, Clone)]
pub struct ModelParams<T> {
    /// Mass (kg).
    pub mass_kg: T,
    /// CoG to front axle (m).
    pub lf_m: T,
    /// CoG to rear axle (m).
    pub lr_m: T,
    /// Yaw inertia (kg m^2).
    pub izz_kg_m2: T,
    /// Drag coefficient (kg/m).
    pub cxw_kg_per_m: T,
    /// Rolling resistance (N).
    pub rx_n: T,
    /// Front tyre.
    pub front: TireParams<T>,
    /// Rear tyre.
    pub rear: TireParams<T>,
    /// CoG height for load transfer (m).
    pub h_cg_m: T,
    /// `aero_downforce`: (C_L A (m^2), front share (1)).
    pub downforce: Option<(T, T)>,
    /// `load_transfer_longitudinal`: CoG height (m).
    pub load_transfer_h_m: Option<T>,
    /// `tire_load_sensitivity`: (k (1), track width (m)).
    pub load_sensitivity: Option<(T, T)>,
    /// `combined_slip`: ellipse exponent (1).
    pub ellipse_exponent: Option<T>,
    /// `steering_offset` (rad).
    pub steer_offset_rad: Option<T>,
    /// `power_limit` (W).
    pub p_max_w: Option<T>,
}

impl<T: DualNum<f64>> TireParams<T> {
    /// Lateral force for normal load `fz` and slip angle `alpha`, friction scaled by `mu_scale`.
    pub fn lateral_force(&self, fz: T, alpha: T) -> T {
        let ba = self.b.clone() * alpha;
        let arg = ba.clone() - self.e.clone() * (ba.clone() - ba.atan());
        self.mu.clone() * fz * (self.c.clone() * arg.atan()).sin()
    }
}

fn tire_from<T: DualNum<f64>>(t: &Tire) -> TireParams<T> {
    TireParams {
        b: T::from(t.b),
        c: T::from(t.c),
        e: T::from(t.e),
        mu: T::from(t.mu),
    }
}

impl ModelParams<f64> {
    /// The parameters of a vehicle file.
    pub fn from_vehicle(v: &VehicleParams) -> Self {
        let e = &v.effects;
        Self {
            mass_kg: v.chassis.mass_kg,
            lf_m: v.chassis.lf_m,
            lr_m: v.chassis.lr_m,
            izz_kg_m2: v.chassis.izz_kg_m2,
            cxw_kg_per_m: v.cxw_kg_per_m(),
            rx_n: v.rx_n(),
            front: tire_from(&v.tire.front),
            rear: tire_from(&v.tire.rear),
            h_cg_m: v.chassis.h_cg_m,
            downforce: e.aero_downforce.map(|a| (a.cl_a, a.aero_balance_front)),
            load_transfer_h_m: e.load_transfer_longitudinal.map(|a| a.h_cg),
            load_sensitivity: e.tire_load_sensitivity.map(|a| (a.k_load, a.track_width)),
            ellipse_exponent: e.combined_slip.map(|a| a.ellipse_exponent),
            steer_offset_rad: e.steering_offset.map(|a| a.steer_offset),
            p_max_w: e.power_limit.map(|a| a.p_max),
        }
    }

    /// The same parameters in another (dual) number type, all derivative parts zero.
    pub fn lift<T: DualNum<f64>>(&self) -> ModelParams<T> {
        let l = |v: f64| T::from(v);
        let tl = |t: &TireParams<f64>| TireParams {
            b: l(t.b),
            c: l(t.c),
            e: l(t.e),
            mu: l(t.mu),
        };
        ModelParams {
            mass_kg: l(self.mass_kg),
            lf_m: l(self.lf_m),
            lr_m: l(self.lr_m),
            izz_kg_m2: l(self.izz_kg_m2),
            cxw_kg_per_m: l(self.cxw_kg_per_m),
            rx_n: l(self.rx_n),
            front: tl(&self.front),
            rear: tl(&self.rear),
            h_cg_m: l(self.h_cg_m),
            downforce: self.downforce.map(|(a, b)| (l(a), l(b))),
            load_transfer_h_m: self.load_transfer_h_m.map(l),
            load_sensitivity: self.load_sensitivity.map(|(a, b)| (l(a), l(b))),
            ellipse_exponent: self.ellipse_exponent.map(l),
            steer_offset_rad: self.steer_offset_rad.map(l),
            p_max_w: self.p_max_w.map(l),
        }
    }
}

/// The values that augmentations acting over time give one evaluation (from
/// [`super::signals`], or states of a simulation); `None` where the model has no such
/// augmentation, and then the evaluation uses the instantaneous value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowSignals<T> {
    /// Relaxed slip angles `[front, rear]` (rad), replacing the steady-state ones
    /// (`tire_relaxation`).
    pub slip_rad: Option<[T; 2]>,
    /// Acceleration the longitudinal load transfer follows (m/s^2): the effective `a_x`
    /// through the suspension's lag (`load_transfer_longitudinal.tau_susp`).
    pub ax_load_m_s2: Option<T>,
}

impl<T> RowSignals<T> {
    /// No signals: every augmentation acts on the instantaneous values.
    pub const NONE: Self = Self {
        slip_rad: None,
        ax_load_m_s2: None,
    };
}

/// Forces and slips behind one evaluation (for diagnostics and plots).
#[derive(Debug, Clone)]
pub struct ModelOutput<T> {
    /// State derivative.
    pub xdot: [T; 6],
    /// Front and rear lateral axle forces (N).
    pub fy_n: [T; 2],
    /// Front and rear slip angles used (rad).
    pub alpha_rad: [T; 2],
    /// Front and rear normal loads (N).
    pub fz_n: [T; 2],
    /// Effective inputs after offset and power limit: `[steer, a_x]`.
    pub u_eff: [T; 2],
}

/// Passes of the fixed point between the lateral load transfer and the tyres' lateral force.
const FIXED_POINT_PASSES: usize = 3;

/// Tyre forces of one evaluation.
struct TyreForces<T> {
    /// Front and rear lateral axle forces (N).
    fyf: T,
    fyr: T,
    /// Longitudinal acceleration the tyres deliver (m/s^2).
    ax_tyre: T,
    /// The front-left wheel's share of the front axle's force (1).
    left_share_front: T,
}

/// The nominal (possibly augmented) model of one vehicle.
#[derive(Debug, Clone)]
pub struct Model {
    /// Differentiable parameters.
    pub params: ModelParams<f64>,
    /// Air density (kg/m^3).
    pub rho_kg_m3: f64,
    /// Front share of braking (1), for the augmentations that split longitudinal force.
    pub brake_balance_front: f64,
    /// `road_grade` profile (overrides the road's grade).
    pub grade_profile: Option<Profile>,
    /// `road_bank` profile.
    pub bank_profile: Option<Profile>,
    /// `steering_lag` (tau (s), delay (s)), applied to signals by [`super::signals`].
    pub steering_lag: Option<(f64, f64)>,
    /// `tire_relaxation` length (m), applied to signals by [`super::signals`].
    pub relaxation_length_m: Option<f64>,
    /// `load_transfer_longitudinal.tau_susp` (s) when positive, applied to the acceleration
    /// signal by [`super::signals`].
    pub load_transfer_tau_s: Option<f64>,
}

impl Model {
    /// The model of a vehicle file.
    pub fn new(v: &VehicleParams) -> Self {
        Self {
            params: ModelParams::from_vehicle(v),
            rho_kg_m3: v.aero.rho_kg_m3,
            brake_balance_front: v.chassis.brake_balance_front,
            grade_profile: v.effects.road_grade.as_ref().map(|r| r.profile.clone()),
            bank_profile: v.effects.road_bank.as_ref().map(|r| r.profile.clone()),
            steering_lag: v.effects.steering_lag.map(|l| (l.tau_steer, l.delay)),
            relaxation_length_m: v.effects.tire_relaxation.map(|r| r.sigma),
            load_transfer_tau_s: v
                .effects
                .load_transfer_longitudinal
                .map(|l| l.tau_susp)
                .filter(|&t| t > 0.0),
        }
    }

    /// Steady-state slip angles `[front, rear]` of state `x` and steer `delta` (rad).
    pub fn slip_angles<T: DualNum<f64>>(p: &ModelParams<T>, x: &[T; 6], delta: &T) -> [T; 2] {
        let vx = x[0].clone();
        let vy = x[1].clone();
        let r = x[2].clone();
        [
            delta.clone() - ((vy.clone() + p.lf_m.clone() * r.clone()) / vx.clone()).atan(),
            -((vy - p.lr_m.clone() * r) / vx).atan(),
        ]
    }

    /// Effective inputs: steering offset and power limit applied.
    pub fn effective_inputs<T: DualNum<f64>>(p: &ModelParams<T>, x: &[T; 6], u: &[T; 2]) -> [T; 2] {
        let delta = match &p.steer_offset_rad {
            Some(o) => u[0].clone() + o.clone(),
            None => u[0].clone(),
        };
        let mut ax = u[1].clone();
        if let Some(pm) = &p.p_max_w {
            let vx = if x[0].re() > 1.0 {
                x[0].clone()
            } else {
                T::from(1.0)
            };
            let cap = pm.clone() / (p.mass_kg.clone() * vx);
            if ax.re() > cap.re() {
                ax = cap;
            }
        }
        [delta, ax]
    }

    /// State derivative `f(x, u)` with the model's own parameters.
    pub fn f<R: Road>(&self, road: &R, x: &[f64; 6], u: &[f64; 2]) -> [f64; 6] {
        self.derivatives(&self.params, road, x, u)
    }

    /// State derivative with parameters `p` (which may carry derivatives).
    pub fn derivatives<T: DualNum<f64>, R: Road>(
        &self,
        p: &ModelParams<T>,
        road: &R,
        x: &[T; 6],
        u: &[T; 2],
    ) -> [T; 6] {
        self.evaluate(p, road, x, u, RowSignals::NONE).xdot
    }

    /// State derivative with the signals of the augmentations that act over time (relaxed
    /// slip angles, the lagged acceleration of the load transfer).
    pub fn derivatives_with<T: DualNum<f64>, R: Road>(
        &self,
        p: &ModelParams<T>,
        road: &R,
        x: &[T; 6],
        u: &[T; 2],
        signals: RowSignals<T>,
    ) -> [T; 6] {
        self.evaluate(p, road, x, u, signals).xdot
    }

    /// Full evaluation: derivative, forces, slips and loads.
    pub fn evaluate<T: DualNum<f64>, R: Road>(
        &self,
        p: &ModelParams<T>,
        road: &R,
        x: &[T; 6],
        u: &[T; 2],
        signals: RowSignals<T>,
    ) -> ModelOutput<T> {
        let g = G_M_S2;
        let [vx, vy, r, epsi, ey, s] = x.clone();
        let [delta, ax] = Self::effective_inputs(p, x, u);
        let m = p.mass_kg.clone();
        let l = p.lf_m.clone() + p.lr_m.clone();
        let alpha = signals
            .slip_rad
            .unwrap_or_else(|| Self::slip_angles(p, x, &delta));

        // Axle normal loads.
        let fz_static_f = m.clone() * g * p.lr_m.clone() / l.clone();
        let fz_static_r = m.clone() * g * p.lf_m.clone() / l.clone();
        let mut fzf = fz_static_f.clone();
        let mut fzr = fz_static_r.clone();
        if let Some(pr) = &self.bank_profile {
            // On a banked road the load is `m (g cos phi + vx r tan phi)`: part of a corner's
            // acceleration presses the car into the road (as in the plant). Through the tyres'
            // grip this doubles the bank's lateral effect at 1 g of cornering.
            let phi = pr.eval_dual(s.clone());
            let k = phi.cos() + vx.clone() * r.clone() * phi.tan() / g;
            fzf *= k.clone();
            fzr *= k;
        }
        let drag = p.cxw_kg_per_m.clone() * vx.clone() * vx.clone();
        if let Some((cla, bal)) = &p.downforce {
            let lift = cla.clone() * (0.5 * self.rho_kg_m3) * vx.clone() * vx.clone();
            fzf += bal.clone() * lift.clone();
            fzr += (T::from(1.0) - bal.clone()) * lift;
        }
        if let Some(h) = &p.load_transfer_h_m {
            // Ground forces only: drag acts near the CoG's height, so it adds no pitch moment.
            // With a suspension lag the transfer follows the lagged acceleration (the lag of a
            // constant resistance is itself).
            let a = signals.ax_load_m_s2.unwrap_or_else(|| ax.clone());
            let a_ground = a - p.rx_n.clone() / m.clone();
            let dfz = m.clone() * a_ground * h.clone() / l.clone();
            fzf -= dfz.clone();
            fzr += dfz;
        }

        // The Pacejka shape of each axle's slip, outside the load-transfer fixed point (it
        // does not depend on the loads).
        let shape = |t: &TireParams<T>, a: &T| {
            let ba = t.b.clone() * a.clone();
            let arg = ba.clone() - t.e.clone() * (ba.clone() - ba.atan());
            (t.c.clone() * arg.atan()).sin()
        };
        let (shape_f, shape_r) = (shape(&p.front, &alpha[0]), shape(&p.rear, &alpha[1]));
        // Tyre forces for a lateral load transfer driven by the tyres' lateral acceleration
        // `ay_t` (m/s^2; only `tire_load_sensitivity` uses it).
        let tyres = |ay_t: &T| -> TyreForces<T> {
            // Peak forces per axle (friction times load, per wheel when loads differ left/right),
            // with the left wheel's share of it.
            let peak = |tire: &TireParams<T>, fz_axle: T, fz0_axle: T, share: T| -> (T, T) {
                match &p.load_sensitivity {
                    None => (tire.mu.clone() * fz_axle, T::from(0.5)),
                    Some((k, tw)) => {
                        // A leftward acceleration loads the right (outer) wheel.
                        let dfz = share * m.clone() * ay_t.clone() * p.h_cg_m.clone() / tw.clone();
                        let fz0 = fz0_axle * 0.5;
                        let half = fz_axle * 0.5;
                        let wheel = |fzi: T| {
                            let fzi = if fzi.re() > 0.0 { fzi } else { T::from(0.0) };
                            tire.mu.clone()
                                * (T::from(1.0)
                                    - k.clone() * (fzi.clone() - fz0.clone()) / fz0.clone())
                                * fzi
                        };
                        let left = wheel(half.clone() - dfz.clone());
                        let total = left.clone() + wheel(half + dfz);
                        let share_left = if total.re() > 0.0 {
                            left / total.clone()
                        } else {
                            T::from(0.5)
                        };
                        (total, share_left)
                    }
                }
            };
            let share_f = p.lr_m.clone() / l.clone();
            let share_r = p.lf_m.clone() / l.clone();
            let (df, left_f) = peak(&p.front, fzf.clone(), fz_static_f.clone(), share_f);
            let (dr, _) = peak(&p.rear, fzr.clone(), fz_static_r.clone(), share_r);
            let mut fyf = df.clone() * shape_f.clone();
            let mut fyr = dr.clone() * shape_r.clone();
            // Longitudinal acceleration the tyres deliver (the demand unless combined slip caps
            // it).
            let mut ax_tyre = ax.clone();
            if let Some(n) = &p.ellipse_exponent {
                let (fxf, fxr) = if ax.re() >= 0.0 {
                    (T::from(0.0), m.clone() * ax.clone())
                } else {
                    (
                        m.clone() * ax.clone() * self.brake_balance_front,
                        m.clone() * ax.clone() * (1.0 - self.brake_balance_front),
                    )
                };
                // An axle delivers at most FX_UTILISATION_MAX of its grip (ABS and traction
                // control); a demand beyond it (rear-biased braking) is not delivered, and the
                // lateral capacity left is that of the capped force, not zero.
                let cap = |fx: T, peak: &T| -> T {
                    let lim = peak.clone() * FX_UTILISATION_MAX;
                    if fx.re() > lim.re() {
                        lim
                    } else if fx.re() < -lim.re() {
                        -lim
                    } else {
                        fx
                    }
                };
                let (fxf_c, fxr_c) = (cap(fxf.clone(), &df), cap(fxr.clone(), &dr));
                ax_tyre += (fxf_c.clone() - fxf + fxr_c.clone() - fxr) / m.clone();
                let factor = |fx: T, peak: T| -> T {
                    if peak.re() <= 0.0 {
                        // An unloaded axle has no lateral capacity left (and 0/0 below).
                        return T::from(0.0);
                    }
                    let ratio = (fx / peak).abs();
                    if ratio.re() <= 1e-12 {
                        T::from(1.0)
                    } else {
                        // (1 - ratio^n)^(1/n), with n possibly a dual number; ratio <= 0.95.
                        let rn = (ratio.ln() * n.clone()).exp();
                        ((T::from(1.0) - rn).ln() / n.clone()).exp()
                    }
                };
                fyf *= factor(fxf_c, df.clone());
                fyr *= factor(fxr_c, dr.clone());
            }
            TyreForces {
                fyf,
                fyr,
                ax_tyre,
                left_share_front: left_f,
            }
        };
        let (sd, cd) = (delta.sin(), delta.cos());
        let mut ay_t = vx.clone() * r.clone();
        let mut tf = tyres(&ay_t);
        if p.load_sensitivity.is_some() {
            // The plant's roll transfer follows the tyres' own lateral force (`sum F_y / m`), not
            // `vx r`: in a drifting corner the two differ by a third and the grip lost goes with
            // the transfer's square. A fixed point: the transfer changes the force by a few per
            // cent, so the passes contract fast (and the derivatives follow); the physics test
            // against the plant's settled roll agrees to 0.1 % after three.
            for _ in 0..FIXED_POINT_PASSES {
                ay_t = (tf.fyf.clone() * cd.clone() + tf.fyr.clone()) / m.clone();
                tf = tyres(&ay_t);
            }
        }
        let TyreForces {
            fyf,
            fyr,
            ax_tyre,
            left_share_front,
        } = tf;

        let theta = match &self.grade_profile {
            Some(pr) => pr.eval_dual(s.clone()),
            None => road.grade(&s),
        };
        let kappa = road.curvature(&s);
        let mut dvx = ax_tyre.clone()
            - (fyf.clone() * sd.clone() + p.rx_n.clone() + drag) / m.clone()
            - theta.sin() * g
            + r.clone() * vy.clone();
        if vx.re() <= 0.0 {
            // Resistances do not push a stopped car backwards.
            dvx = ax_tyre.clone();
        }
        let mut dvy = (fyf.clone() * cd.clone() + fyr.clone()) / m.clone() - r.clone() * vx.clone();
        if let Some(pr) = &self.bank_profile {
            // The bank's gravity lies across the road; the body sees it at the heading error
            // `e_psi`: `g sin(phi) (sin e_psi, cos e_psi)`. (Without the `vx` part a fitted
            // bank leaves a drag-like `vx` error in the banked corners that a grade takes up.)
            let gb = pr.eval_dual(s.clone()).sin() * g;
            if vx.re() > 0.0 {
                dvx += gb.clone() * epsi.clone().sin();
            }
            dvy += gb * epsi.clone().cos();
        }
        let mut mz = p.lf_m.clone() * fyf.clone() * cd - p.lr_m.clone() * fyr.clone();
        if let Some((_, tw)) = &p.load_sensitivity {
            // Uneven left/right loads make two yaw moments a single track lacks (as in the
            // two-track plant): the steered front wheels' unequal lateral forces have unequal
            // components along the car, and the rolling resistance, split by wheel load, pulls
            // more on the outer side. The latter is `-R_x m a_y h / F_z,total` (the loads'
            // moment about the centre line is `-m a_y h`).
            let half = tw.clone() * 0.5;
            mz += half * sd * fyf.clone() * (left_share_front * 2.0 - 1.0);
            if vx.re() > 0.0 {
                mz -= p.rx_n.clone() * m.clone() * ay_t * p.h_cg_m.clone()
                    / (fzf.clone() + fzr.clone());
            }
        }
        let dr_ = mz / p.izz_kg_m2.clone();
        let (se, ce) = (epsi.sin(), epsi.cos());
        let sdot = (vx.clone() * ce.clone() - vy.clone() * se.clone())
            / (T::from(1.0) - kappa.clone() * ey);
        let depsi = r - kappa * sdot.clone();
        let dey = vx * se + vy * ce;
        ModelOutput {
            xdot: [dvx, dvy, dr_, depsi, dey, sdot],
            fy_n: [fyf, fyr],
            alpha_rad: alpha,
            fz_n: [fzf, fzr],
            u_eff: [delta, ax],
        }
    }
}
