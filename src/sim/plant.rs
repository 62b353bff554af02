//! The two-track (four-wheel) chassis and the stateful plant around it.
//!
//! [`TwoTrack`] is the pure dynamics: state [`State`] (see [`sx`]), inputs (road-wheel angle,
//! acceleration demand), road (grade, bank, heading error) -> state derivative and wheel
//! forces. [`Plant`] adds time, the actuators ([`super::actuators`]), the sensors
//! ([`super::sensors`]), the road lookup on a [`Track`] and fixed-step RK4.
//!
//! # Equations
//!
//! Global position and heading, body velocities at the CoG:
//!
//! ```text
//! X' = vx cos psi - vy sin psi      Y' = vx sin psi + vy cos psi      psi' = r
//! vx' = (sum F_x,i - c_xw vx|vx|) / m + g_x + r vy
//! vy' = (sum F_y,i) / m + g_y - r vx
//! r'  = sum (x_i F_y,i - y_i F_x,i) / I_zz
//! ```
//!
//! with body-frame wheel forces `F_x,i, F_y,i` (the front pair rotated by the road-wheel angle
//! `delta`), wheel positions `x_i = l_f | -l_r`, `y_i = +-t/2` (FL, FR, RL, RR), and the in-plane
//! gravity of a road with grade `theta` and bank `phi` seen at heading error `e_psi`:
//! `g_x = g(-sin theta cos e_psi + sin phi cos theta sin e_psi)`,
//! `g_y = g( sin theta sin e_psi + sin phi cos theta cos e_psi)`.
//!
//! Per wheel: slip angle `alpha_i = delta_i - atan((vy + r x_i) / (vx - r y_i))` (wheel-position
//! velocities with `two_track_slip`; without it `y_i = 0` here, the axle centre, as in the
//! single-track model, while forces still act at `+-t/2`; `tire_relaxation` makes `alpha_i` a state, `alpha_i' = (alpha_ss - alpha_i) u_i /
//! sigma`), Magic Formula lateral force with the vehicle file's `B, C, E, mu` on the wheel load
//! ([`super::tire`]). Normal loads: `m (g cos theta cos phi + vx r tan phi)` (the bank term:
//! a corner's acceleration has a component into a banked road) split statically by `l_r/L`,
//! `l_f/L`, plus downforce `0.5 rho C_L A vx^2` split by `aero_balance_front`, minus/plus the
//! pitch transfer state `dF_x` (front/rear) and the roll transfer states `dF_yf, dF_yr`
//! (left/right). Each transfer follows its steady value through a first-order suspension lag:
//! `dF_x' = (h_cg sum F_x / L - dF_x) / tau_susp`,
//! `dF_y{f,r}' = (share_{f,r} h_cg sum F_y / t - dF_y{f,r}) / tau_susp` (sums of the ground
//! forces in body axes: moments about the CoG, where inertia, gravity and drag act).
//!
//! # Longitudinal force: a force demand, not a slip-ratio model
//!
//! The command `a_x` is the nominal model's input, a net tyre force `m a_x` (after `power_limit`
//! caps it at `p_max / vx` on throttle). Drive acts on the rear axle (split equally left/right,
//! an open differential); braking is split front/rear by `brake_balance` (without it all on the
//! rear, as the single-track model assumes: no `F_x sin(delta)` terms it lacks), equal left and
//! right. With `combined_slip` each wheel delivers at most `0.95 mu F_z` and its lateral force
//! shrinks on the friction ellipse. Why not wheel-spin dynamics with a slip-ratio tyre: a wheel's
//! spin mode has the eigenvalue `C_x R^2 / (I_w v)`, ~10^4 1/s at 5 m/s for a 200 kN slip
//! stiffness, far beyond what explicit RK4 at 500 Hz can integrate (it would need ~50 kHz or an
//! implicit solver); a race car with traction control and ABS holds the slip ratio near the
//! peak anyway, and what the controller and the nominal model see of the longitudinal tyre is
//! the force it delivers, which this model gives. Rolling resistance `R_x` is split over the
//! wheels by load and acts along each wheel.
//!
//! Not modelled (second order for this car): vertical curvature of the road (crests), roll and
//! pitch angles themselves, camber, Ackermann geometry, aligning moments, the `cos theta`
//! foreshortening of the plan-view position on slopes (< 0.2 % on the built-in track).

use super::SimError;
use super::actuators::{Actuators, Command};
use super::effects::EffectsConfig;
use super::sensors::{Measurement, Sensors};
use super::tire::{MagicFormula, combine};
use crate::track::{Frenet, Projector, Track};
use crate::vehicle::{G_M_S2, VehicleParams};

/// Indices of the plant state.
pub mod sx {
    /// Global x of the CoG (m).
    pub const X: usize = 0;
    /// Global y of the CoG (m).
    pub const Y: usize = 1;
    /// Heading (rad, continuous).
    pub const PSI: usize = 2;
    /// Longitudinal body velocity (m/s).
    pub const VX: usize = 3;
    /// Lateral body velocity (m/s).
    pub const VY: usize = 4;
    /// Yaw rate (rad/s).
    pub const R: usize = 5;
    /// Pitch load transfer, front to rear (N).
    pub const DFZ_X: usize = 6;
    /// Roll load transfer on the front axle, left to right (N).
    pub const DFZ_YF: usize = 7;
    /// Roll load transfer on the rear axle, left to right (N).
    pub const DFZ_YR: usize = 8;
    /// First of the four (relaxed) slip angles FL, FR, RL, RR (rad).
    pub const ALPHA: usize = 9;
}

/// Length of the plant state.
pub const N_STATE: usize = 13;

/// The plant state (see [`sx`]).
pub type State = [f64; N_STATE];

/// Wheel order: front left, front right, rear left, rear right.
pub const WHEELS: [&str; 4] = ["fl", "fr", "rl", "rr"];

/// The road under the car for one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadSample {
    /// Grade (rad, uphill positive); 0 when `road_grade` is off.
    pub grade_rad: f64,
    /// Bank (rad, left edge lower positive); 0 when `road_bank` is off.
    pub bank_rad: f64,
    /// Heading of the car relative to the road tangent (rad).
    pub e_psi_rad: f64,
}

/// Inputs at the chassis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// Road-wheel angle of both front wheels (rad).
    pub steer_rad: f64,
    /// Acceleration demand (m/s^2), before the power limit.
    pub accel_m_s2: f64,
}

/// Forces behind one derivative evaluation (wheel order [`WHEELS`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Forces {
    /// Normal loads (N).
    pub fz_n: [f64; 4],
    /// Longitudinal force in the wheel frame, rolling resistance included (N).
    pub fx_n: [f64; 4],
    /// Lateral force in the wheel frame (N).
    pub fy_n: [f64; 4],
    /// Slip angles acting (rad).
    pub alpha_rad: [f64; 4],
    /// Friction coefficients (1).
    pub mu: [f64; 4],
    /// Acceleration demand after the power limit (m/s^2).
    pub accel_eff_m_s2: f64,
    /// Sum of body-frame tyre forces along x and y (N).
    pub sum_f_n: [f64; 2],
}

/// The pure two-track dynamics of one vehicle with one set of effects.
#[derive(Debug, Clone)]
pub struct TwoTrack {
    m: f64,
    izz: f64,
    lf: f64,
    lr: f64,
    l: f64,
    half_track: f64,
    h_cg: f64,
    tire: [MagicFormula; 2],
    fz0_wheel: [f64; 2],
    cxw: f64,
    rx: f64,
    rho: f64,
    downforce: Option<(f64, f64)>,
    long_transfer: Option<(f64, f64)>,
    lat_transfer: Option<(f64, f64, f64, f64)>,
    ellipse: Option<f64>,
    p_max: Option<f64>,
    brake_front: f64,
    sigma: Option<f64>,
    two_track_slip: bool,
}

impl TwoTrack {
    /// The chassis of `vehicle` with `effects` (vehicle-file defaults filled in from `vehicle`).
    pub fn new(vehicle: &VehicleParams, effects: &EffectsConfig) -> Self {
        let e = effects.resolved(vehicle);
        let c = &vehicle.chassis;
        let l = c.lf_m + c.lr_m;
        let tire = |t: &crate::vehicle::Tire| MagicFormula {
            b: t.b,
            c: t.c,
            e: t.e,
            mu: t.mu,
        };
        let (fzf, fzr) = vehicle.static_axle_loads_n();
        Self {
            m: c.mass_kg,
            izz: c.izz_kg_m2,
            lf: c.lf_m,
            lr: c.lr_m,
            l,
            half_track: 0.5 * c.track_width_m,
            h_cg: c.h_cg_m,
            tire: [tire(&vehicle.tire.front), tire(&vehicle.tire.rear)],
            fz0_wheel: [0.5 * fzf, 0.5 * fzr],
            cxw: e.aero_drag.map_or(vehicle.aero.cxw_kg_per_m, |a| a.cxw),
            rx: e
                .rolling_resistance
                .map_or(vehicle.resistance.rx_n, |a| a.rx),
            rho: vehicle.aero.rho_kg_m3,
            downforce: e.aero_downforce.map(|a| (a.cl_a, a.aero_balance_front)),
            long_transfer: e
                .load_transfer_longitudinal
                .map(|a| (a.h_cg.unwrap_or(c.h_cg_m), a.tau_susp)),
            lat_transfer: e.tire_load_sensitivity.map(|a| {
                (
                    a.k_load,
                    a.track_width.unwrap_or(c.track_width_m),
                    a.roll_share_front,
                    a.tau_susp,
                )
            }),
            ellipse: e.combined_slip.map(|a| a.ellipse_exponent),
            p_max: e.power_limit.map(|a| a.p_max),
            brake_front: e
                .brake_balance
                .map_or(0.0, |b| b.front.unwrap_or(c.brake_balance_front)),
            sigma: e.tire_relaxation.map(|r| r.sigma).filter(|&s| s > 0.0),
            two_track_slip: e.two_track_slip.is_some(),
        }
    }

    /// Mass (kg).
    pub fn mass_kg(&self) -> f64 {
        self.m
    }

    /// Half the track width of the wheel positions (m).
    pub fn half_track_m(&self) -> f64 {
        self.half_track
    }

    /// Relaxation length in use (m), if any.
    pub fn relaxation_length_m(&self) -> Option<f64> {
        self.sigma
    }

    /// Drag coefficient in use (kg/m).
    pub fn cxw_kg_per_m(&self) -> f64 {
        self.cxw
    }

    /// Rolling resistance in use (N).
    pub fn rx_n(&self) -> f64 {
        self.rx
    }

    /// Wheel position `(x_i, y_i)` in body axes (m).
    #[inline]
    pub fn wheel_position_m(&self, i: usize) -> (f64, f64) {
        let x = if i < 2 { self.lf } else { -self.lr };
        let y = if i.is_multiple_of(2) {
            self.half_track
        } else {
            -self.half_track
        };
        (x, y)
    }

    /// Lateral position at which wheel `i`'s slip velocity is taken (m): its own with
    /// `two_track_slip`, else its axle's centre.
    #[inline]
    fn slip_y_m(&self, i: usize) -> f64 {
        if self.two_track_slip {
            self.wheel_position_m(i).1
        } else {
            0.0
        }
    }

    /// Steady-state slip angles of the four wheels.
    pub fn steady_slip_rad(&self, x: &State, steer_rad: f64) -> [f64; 4] {
        std::array::from_fn(|i| {
            let (xi, _) = self.wheel_position_m(i);
            let u = (x[sx::VX] - x[sx::R] * self.slip_y_m(i)).max(1.0);
            let w = x[sx::VY] + x[sx::R] * xi;
            let d = if i < 2 { steer_rad } else { 0.0 };
            d - (w / u).atan()
        })
    }

    /// State derivative and wheel forces.
    pub fn rhs(&self, x: &State, inp: &Inputs, road: &RoadSample) -> (State, Forces) {
        let (vx, vy, r) = (x[sx::VX], x[sx::VY], x[sx::R]);
        let m = self.m;
        let (st, ct) = road.grade_rad.sin_cos();
        let (sp, cp) = road.bank_rad.sin_cos();
        let (se, ce) = road.e_psi_rad.sin_cos();
        let gx = G_M_S2 * (-st * ce + sp * ct * se);
        let gy = G_M_S2 * (st * se + sp * ct * ce);

        // Normal loads.
        let fz_total = m * (G_M_S2 * ct * cp + vx * r * sp / cp);
        let mut fz_f = fz_total * self.lr / self.l;
        let mut fz_r = fz_total * self.lf / self.l;
        if let Some((cla, bal)) = self.downforce {
            let lift = 0.5 * self.rho * cla * vx * vx;
            fz_f += bal * lift;
            fz_r += (1.0 - bal) * lift;
        }
        fz_f -= x[sx::DFZ_X];
        fz_r += x[sx::DFZ_X];
        let fz = [
            (0.5 * fz_f - x[sx::DFZ_YF]).max(0.0),
            (0.5 * fz_f + x[sx::DFZ_YF]).max(0.0),
            (0.5 * fz_r - x[sx::DFZ_YR]).max(0.0),
            (0.5 * fz_r + x[sx::DFZ_YR]).max(0.0),
        ];
        let fz_sum = fz[0] + fz[1] + fz[2] + fz[3];

        // Longitudinal demand.
        let mut a = inp.accel_m_s2;
        if let Some(p) = self.p_max
            && a > 0.0
        {
            a = a.min(p / (m * vx.max(1.0)));
        }
        let f_dem = m * a;
        let fx_dem = if a >= 0.0 {
            [0.0, 0.0, 0.5 * f_dem, 0.5 * f_dem]
        } else {
            let bf = self.brake_front;
            [
                0.5 * bf * f_dem,
                0.5 * bf * f_dem,
                0.5 * (1.0 - bf) * f_dem,
                0.5 * (1.0 - bf) * f_dem,
            ]
        };

        let (sd, cd) = inp.steer_rad.sin_cos();
        let k_load = self.lat_transfer.map_or(0.0, |t| t.0);
        let mut dx = [0.0; N_STATE];
        let mut f = Forces {
            fz_n: fz,
            accel_eff_m_s2: a,
            ..Forces::default()
        };
        let (mut sfx, mut sfy, mut mz) = (0.0, 0.0, 0.0);
        for i in 0..4 {
            let axle = i / 2;
            let (xi, yi) = self.wheel_position_m(i);
            let u = vx - r * self.slip_y_m(i);
            let w = vy + r * xi;
            let front = i < 2;
            let alpha_ss = if front { inp.steer_rad } else { 0.0 } - (w / u.max(1.0)).atan();
            // Forward speed of the wheel along its own heading.
            let u_wheel = if front { u * cd + w * sd } else { u };
            let alpha = match self.sigma {
                Some(sigma) => {
                    dx[sx::ALPHA + i] =
                        (alpha_ss - x[sx::ALPHA + i]) * u_wheel.abs().max(1.0) / sigma;
                    x[sx::ALPHA + i]
                }
                None => alpha_ss,
            };
            let t = &self.tire[axle];
            let mu = t.mu_at(fz[i], self.fz0_wheel[axle], k_load);
            let cap = mu * fz[i];
            let wf = combine(fx_dem[i], cap * t.shape(alpha), cap, self.ellipse);
            let rr = if fz_sum > 0.0 {
                self.rx * fz[i] / fz_sum * (u_wheel / 0.5).clamp(-1.0, 1.0)
            } else {
                0.0
            };
            let fxw = wf.fx_n - rr;
            let (fbx, fby) = if front {
                (fxw * cd - wf.fy_n * sd, fxw * sd + wf.fy_n * cd)
            } else {
                (fxw, wf.fy_n)
            };
            sfx += fbx;
            sfy += fby;
            mz += xi * fby - yi * fbx;
            f.fx_n[i] = fxw;
            f.fy_n[i] = wf.fy_n;
            f.alpha_rad[i] = alpha;
            f.mu[i] = mu;
        }
        f.sum_f_n = [sfx, sfy];

        let drag = self.cxw * vx * vx.abs();
        let (sps, cps) = x[sx::PSI].sin_cos();
        dx[sx::X] = vx * cps - vy * sps;
        dx[sx::Y] = vx * sps + vy * cps;
        dx[sx::PSI] = r;
        dx[sx::VX] = (sfx - drag) / m + gx + r * vy;
        dx[sx::VY] = sfy / m + gy - r * vx;
        dx[sx::R] = mz / self.izz;
        if let Some((h, tau)) = self.long_transfer {
            dx[sx::DFZ_X] = (h * sfx / self.l - x[sx::DFZ_X]) / tau;
        }
        if let Some((_, tw, share_f, tau)) = self.lat_transfer {
            let total = self.h_cg * sfy / tw;
            dx[sx::DFZ_YF] = (share_f * total - x[sx::DFZ_YF]) / tau;
            dx[sx::DFZ_YR] = ((1.0 - share_f) * total - x[sx::DFZ_YR]) / tau;
        }
        (dx, f)
    }

    /// One classical RK4 step of `dt_s` with inputs and road held.
    pub fn rk4(&self, x: &State, inp: &Inputs, road: &RoadSample, dt_s: f64) -> State {
        let add = |a: &State, b: &State, h: f64| -> State {
            let mut o = *a;
            for i in 0..N_STATE {
                o[i] += h * b[i];
            }
            o
        };
        let (k1, _) = self.rhs(x, inp, road);
        let (k2, _) = self.rhs(&add(x, &k1, 0.5 * dt_s), inp, road);
        let (k3, _) = self.rhs(&add(x, &k2, 0.5 * dt_s), inp, road);
        let (k4, _) = self.rhs(&add(x, &k3, dt_s), inp, road);
        let mut o = *x;
        for i in 0..N_STATE {
            o[i] += dt_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        o
    }
}

/// The true state of the car at one instant, with the inputs acting from then on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Time (s).
    pub t_s: f64,
    /// The full plant state.
    pub state: State,
    /// Its derivative.
    pub state_dot: State,
    /// Road-wheel angle acting (rad): command after latency, delay, lag, rate limit, offset.
    pub steer_rad: f64,
    /// Acceleration demand acting at the car (after latency) (m/s^2).
    pub accel_cmd_m_s2: f64,
    /// Frenet coordinates of the true position.
    pub frenet: Frenet,
    /// Heading error (rad).
    pub e_psi_rad: f64,
    /// Wheel forces.
    pub forces: Forces,
}

/// Settings of the plant integration.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlantConfig {
    /// Integration rate of the fixed-step RK4 (Hz, at least 500).
    pub rate_hz: f64,
    /// Seed of the sensor-noise and latency draws.
    pub seed: u64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            rate_hz: 500.0,
            seed: 0,
        }
    }
}

/// Fastest speed the relaxation check assumes (m/s): no car on these tracks goes faster.
const VX_MAX_ASSUMED_M_S: f64 = 100.0;

/// The car on a track: chassis, actuators, sensors, integrator.
#[derive(Debug, Clone)]
pub struct Plant<'a> {
    track: &'a Track,
    chassis: TwoTrack,
    effects: EffectsConfig,
    actuators: Actuators,
    sensors: Sensors,
    projector: Projector<'a>,
    sensor_projector: Projector<'a>,
    x: State,
    step: u64,
    rate_hz: f64,
    frenet: Frenet,
    road: RoadSample,
    /// Inputs acting over the last step taken (or set by `place`).
    inputs: Inputs,
    grade_on: bool,
    bank_on: bool,
}

impl<'a> Plant<'a> {
    /// A plant of `vehicle` with `effects` on `track`, standing at `s = 0`.
    pub fn new(
        track: &'a Track,
        vehicle: &VehicleParams,
        effects: &EffectsConfig,
        config: &PlantConfig,
    ) -> Result<Self, SimError> {
        // 100 kHz: 200 times the rate RK4 needs; above it a lap is hours of pure round-off.
        if !(config.rate_hz.is_finite() && (500.0..=100_000.0).contains(&config.rate_hz)) {
            return Err(SimError::InvalidConfig {
                field: "plant rate (--plant-rate-hz)".into(),
                value: config.rate_hz,
                need: "500 to 100000 Hz (RK4 resolves the fastest chassis modes from 500 Hz)"
                    .into(),
            });
        }
        let effects = effects.resolved(vehicle);
        effects.validate("effects")?;
        let dt = 1.0 / config.rate_hz;
        if let Some(r) = effects.tire_relaxation
            && r.sigma > 0.0
            && r.sigma < 0.5 * VX_MAX_ASSUMED_M_S * dt
        {
            return Err(SimError::InvalidEffect {
                source_name: "effects".into(),
                key: "tire_relaxation.sigma".into(),
                value: r.sigma,
                need: format!(
                    "at least {:.3} m at {} Hz (RK4 needs dt < 2 sigma / vx up to {} m/s); raise --plant-rate-hz to {:.0} or use sigma = 0 (no relaxation)",
                    0.5 * VX_MAX_ASSUMED_M_S * dt,
                    config.rate_hz,
                    VX_MAX_ASSUMED_M_S,
                    0.5 * VX_MAX_ASSUMED_M_S / r.sigma
                ),
            });
        }
        let chassis = TwoTrack::new(vehicle, &effects);
        let mut p = Self {
            track,
            chassis,
            actuators: Actuators::new(&effects, vehicle, config.seed),
            sensors: Sensors::new(&effects, config.seed),
            projector: track.projector(),
            sensor_projector: track.projector(),
            x: [0.0; N_STATE],
            step: 0,
            rate_hz: config.rate_hz,
            frenet: Frenet {
                s: 0.0,
                e_y: 0.0,
                psi_track: track.heading(0.0),
            },
            road: RoadSample::default(),
            inputs: Inputs::default(),
            grade_on: effects.road_grade.is_some(),
            bank_on: effects.road_bank.is_some(),
            effects,
        };
        p.place(0.0, 0.0, 20.0, Command::default());
        Ok(p)
    }

    /// Puts the car at `(s, e_y)` heading along the track at `vx`, turning with the track,
    /// with command `cmd` in steady state in the actuators; time restarts at 0.
    pub fn place(&mut self, s_m: f64, e_y_m: f64, vx_m_s: f64, cmd: Command) {
        let t = self.track;
        let [x, y] = t.frenet_to_xy(s_m, e_y_m);
        let mut st = [0.0; N_STATE];
        st[sx::X] = x;
        st[sx::Y] = y;
        st[sx::PSI] = t.heading(s_m);
        st[sx::VX] = vx_m_s;
        st[sx::R] = vx_m_s * t.curvature(s_m) / (1.0 - t.curvature(s_m) * e_y_m);
        self.actuators.settle(cmd);
        let delta = self.actuators.road_wheel_rad();
        let a = self.chassis.steady_slip_rad(&st, delta);
        st[sx::ALPHA..sx::ALPHA + 4].copy_from_slice(&a);
        self.step = 0;
        self.projector.reset();
        self.projector.seed(s_m);
        self.sensor_projector.reset();
        self.sensor_projector.seed(s_m);
        self.set_state(st);
        self.inputs = Inputs {
            steer_rad: delta,
            accel_m_s2: self.actuators.accel_m_s2(),
        };
    }

    /// Overwrites the state (tests, restarts); the road is looked up again.
    pub fn set_state(&mut self, x: State) {
        self.x = x;
        self.update_road();
    }

    fn update_road(&mut self) {
        let f = self.projector.project(self.x[sx::X], self.x[sx::Y]);
        self.frenet = f;
        self.road = RoadSample {
            grade_rad: if self.grade_on {
                self.track.grade_rad(f.s)
            } else {
                0.0
            },
            bank_rad: if self.bank_on {
                self.track.bank_rad(f.s)
            } else {
                0.0
            },
            e_psi_rad: f.e_psi(self.x[sx::PSI]),
        };
    }

    /// Time of the current step (s).
    pub fn time_s(&self) -> f64 {
        self.step as f64 / self.rate_hz
    }

    /// Steps taken since [`Plant::place`].
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Integration step (s).
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// The current state.
    pub fn state(&self) -> &State {
        &self.x
    }

    /// Frenet coordinates of the true position.
    pub fn frenet(&self) -> Frenet {
        self.frenet
    }

    /// The track.
    pub fn track(&self) -> &'a Track {
        self.track
    }

    /// The effects in use (resolved against the vehicle).
    pub fn effects(&self) -> &EffectsConfig {
        &self.effects
    }

    /// The chassis dynamics.
    pub fn chassis(&self) -> &TwoTrack {
        &self.chassis
    }

    /// The actuators (latency draws, steering state).
    pub fn actuators(&self) -> &Actuators {
        &self.actuators
    }

    /// Sends a controller command now (it reaches the car after the latency).
    pub fn issue(&mut self, cmd: Command) {
        let t = self.time_s();
        self.actuators.issue(t, cmd);
    }

    /// What the sensors report now: the state plus noise, accelerations from the inputs of the
    /// step just finished (the sensor samples before the controller acts on it).
    pub fn measure(&mut self) -> Measurement {
        let (dx, _) = self.chassis.rhs(&self.x, &self.inputs, &self.road);
        let x = &self.x;
        let clean = [
            x[sx::X],
            x[sx::Y],
            x[sx::PSI],
            x[sx::VX],
            x[sx::VY],
            x[sx::R],
            dx[sx::VX] - x[sx::R] * x[sx::VY],
            dx[sx::VY] + x[sx::R] * x[sx::VX],
        ];
        let n = self.sensors.corrupt(clean);
        let f = self.sensor_projector.project(n[0], n[1]);
        Measurement {
            t_s: self.time_s(),
            x_m: n[0],
            y_m: n[1],
            psi_rad: super::wrap_angle(n[2]),
            vx_m_s: n[3],
            vy_m_s: n[4],
            yaw_rate_rad_s: n[5],
            ax_m_s2: n[6],
            ay_m_s2: n[7],
            s_m: f.s,
            e_y_m: f.e_y,
            e_psi_rad: f.e_psi(n[2]),
        }
    }

    /// Advances one step; returns the truth at the step's start (with the inputs acting over
    /// the step) when `want_truth`.
    pub fn step(&mut self, want_truth: bool) -> Option<Truth> {
        let dt = self.dt_s();
        let t = self.time_s();
        self.actuators.update(t, dt);
        self.inputs = Inputs {
            steer_rad: self.actuators.road_wheel_rad(),
            accel_m_s2: self.actuators.accel_m_s2(),
        };
        let truth = want_truth.then(|| {
            let (dx, forces) = self.chassis.rhs(&self.x, &self.inputs, &self.road);
            Truth {
                t_s: t,
                state: self.x,
                state_dot: dx,
                steer_rad: self.inputs.steer_rad,
                accel_cmd_m_s2: self.inputs.accel_m_s2,
                frenet: self.frenet,
                e_psi_rad: self.road.e_psi_rad,
                forces,
            }
        });
        self.x = self.chassis.rk4(&self.x, &self.inputs, &self.road, dt);
        self.step += 1;
        self.update_road();
        truth
    }
}
